"""The record of one closed-loop trial and the statistics derived from it."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

__all__ = ["TrialResult"]


@dataclass(frozen=True, eq=False)
class TrialResult:
    """Per-frame history of one trajectory flown by one detector at one brightness.

    Errors are estimate minus truth in MCMF (m, m/s); sigmas are the filter's 1-sigma per axis.
    ``bound_*`` are the posterior Cramér-Rao bound RMS values for the same measurements.
    ``false_matches`` counts, per frame, accepted matches whose detection is not that catalog
    crater under the detector metric (centres within max(2 px, 0.25 r), radii within 25 %);
    ``wrong_identity_matches`` the part of those not even on the matched crater's rim under
    twice those tolerances (a different crater, a background crater or a false detection).
    ``track_lengths`` holds, per distinct catalog crater the filter used, the number of frames in
    which it was matched and accepted.
    """

    detector: str
    brightness: float
    seed: int
    init: str
    t: np.ndarray
    position_error_m: np.ndarray
    velocity_error_m_s: np.ndarray
    position_sigma_m: np.ndarray
    velocity_sigma_m_s: np.ndarray
    nees: np.ndarray
    craters_detected: np.ndarray
    craters_matched: np.ndarray
    false_matches: np.ndarray
    wrong_identity_matches: np.ndarray
    track_lengths: np.ndarray
    bound_position_rms_m: np.ndarray
    bound_velocity_rms_m_s: np.ndarray
    elapsed_s: float = 0.0
    meta: dict = field(default_factory=dict)

    ARRAY_FIELDS = (
        "t", "position_error_m", "velocity_error_m_s", "position_sigma_m", "velocity_sigma_m_s",
        "nees", "craters_detected", "craters_matched", "false_matches", "wrong_identity_matches",
        "track_lengths",
        "bound_position_rms_m", "bound_velocity_rms_m_s",
    )

    @property
    def frames(self) -> int:
        return len(self.t)

    @property
    def position_error_norm_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_error_m, axis=1)

    @property
    def velocity_error_norm_m_s(self) -> np.ndarray:
        return np.linalg.norm(self.velocity_error_m_s, axis=1)

    @property
    def final_position_error_m(self) -> float:
        return float(self.position_error_norm_m[-1])

    @property
    def final_velocity_error_m_s(self) -> float:
        return float(self.velocity_error_norm_m_s[-1])

    @property
    def mean_track_length(self) -> float:
        return float(np.mean(self.track_lengths)) if len(self.track_lengths) else 0.0

    @property
    def distinct_craters(self) -> int:
        return int(len(self.track_lengths))

    @property
    def craters_per_frame(self) -> float:
        return float(np.mean(self.craters_matched))

    @property
    def false_match_rate(self) -> float:
        total = int(np.sum(self.craters_matched))
        return float(np.sum(self.false_matches) / total) if total else 0.0

    @property
    def wrong_identity_rate(self) -> float:
        total = int(np.sum(self.craters_matched))
        return float(np.sum(self.wrong_identity_matches) / total) if total else 0.0

    @property
    def nees_mean(self) -> float:
        """Mean NEES over the frames with a state (a lost start has none, NaN, before it
        acquires; NaN when no frame has one)."""
        finite = np.isfinite(self.nees)
        if finite.all():
            return float(np.mean(self.nees))
        return float(np.mean(self.nees[finite])) if finite.any() else float("nan")

    def summary(self) -> dict:
        """Scalar figures of the trial (the ``lunanet navigate`` JSON keys)."""
        return {
            "detector": self.detector,
            "brightness": float(self.brightness),
            "seed": int(self.seed),
            "init": self.init,
            "frames": self.frames,
            "final_position_error_m": self.final_position_error_m,
            "final_velocity_error_m_s": self.final_velocity_error_m_s,
            "final_position_bound_m": float(self.bound_position_rms_m[-1]),
            "final_velocity_bound_m_s": float(self.bound_velocity_rms_m_s[-1]),
            "mean_track_length": self.mean_track_length,
            "craters_per_frame": self.craters_per_frame,
            "detections_per_frame": float(np.mean(self.craters_detected)),
            "distinct_craters": self.distinct_craters,
            "false_matches": int(np.sum(self.false_matches)),
            "false_match_rate": self.false_match_rate,
            "wrong_identity_matches": int(np.sum(self.wrong_identity_matches)),
            "wrong_identity_rate": self.wrong_identity_rate,
            "nees_mean": self.nees_mean,
            "elapsed_s": float(self.elapsed_s),
        }

    def scalars(self) -> dict:
        """Non-array fields, for serialisation."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name not in self.ARRAY_FIELDS
        }
