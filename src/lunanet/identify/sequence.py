"""Multi-frame confirmation of lost-in-space identifications (acquisition on sparse tracks).

A frame with too few catalog craters for :func:`lunanet.identify.identify_craters` (it needs
``min_verified`` = 4 agreeing detections with the attitude known) may still show 3 of them.
One 3-crater pose is not trusted (chance agreements of 3 happen: on the synthetic world, a
wrong 3-agreement pose 262 km and one 1,043 km from the truth in the first 12 frames of 6
sparse trajectories), but the same camera seen in several frames must move on one ballistic
path, and as it moves new craters come into view. :func:`confirm_track` takes the verified
pose hypotheses of successive frames (:attr:`lunanet.identify.Identification.hypotheses`,
``keep_hypotheses_min_verified = 3``) with the displacement the measured accelerations explain
(dead reckoning from the first frame, up to the unknown initial velocity), and

1. seeds a track with every pair of hypotheses of two frames (the initial position and the
   velocity; a speed above the escape speed is no lunar orbit);
2. adds, per other frame, the hypothesis closest to the track, refits the position and
   velocity by weighted least squares, and drops the worst fix while it is inconsistent
   (chi-square, 3 dof, :attr:`SequenceConfig.gate_probability`);
3. keeps the tracks of at least :attr:`SequenceConfig.min_fixes` consistent fixes (two fixes
   always fit a line) and ranks them by their fixes, then by the *distinct* catalog craters
   the fixes identified (a chance 3-crater coincidence carried along by the motion keeps
   naming the same 3 craters; the true pose names new ones as they come into view);
4. accepts the best track when it reaches the single-frame standard over the window: at least
   :attr:`SequenceConfig.min_distinct` distinct catalog craters, fixes spanning
   :attr:`SequenceConfig.min_span_frames` frames, a lead of :attr:`SequenceConfig.min_margin`
   distinct craters over the best different track (more than ``distinct_m`` away), and
   negative evidence in check: at least :attr:`SequenceConfig.min_prominent_fraction` of the
   prominent catalog rims its poses predict were detected
   (:attr:`lunanet.identify.Hypothesis.n_prominent`); otherwise it refuses.

It cannot help where fewer than ``min_distinct`` catalog craters pass through the view: the
information is not in the images (``benchmarks/bench_faults.py`` counts them per trajectory).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from scipy.special import chdtri

from lunanet import moon
from lunanet.errors import ConfigError, GeometryError
from lunanet.identify.identify import Hypothesis

__all__ = ["SequenceConfig", "SequenceFix", "TrackConfirmation", "confirm_track"]


@dataclass(frozen=True)
class SequenceConfig:
    """Thresholds of :func:`confirm_track` (frames, metres, seconds).

    Attributes
    ----------
    min_distinct : int
        Distinct catalog craters the track's fixes must have identified (the single-frame
        standard, :attr:`lunanet.identify.IdentifyConfig.min_verified`).
    min_fixes : int
        Consistent fixes (one per frame) the track needs.
    min_span_frames : int
        Frames between its first and last fix.
    window_frames : int
        Only hypotheses of the last this many frames are used.
    min_margin : int
        Lead in distinct craters over the best different track (also of ``min_fixes``
        consistent fixes).
    distinct_m : float
        Tracks farther apart than this at the last fix's time (m) are different.
    gate_probability : float
        Chi-square (3 dof) probability of the consistency gate of each fix.
    min_position_sigma_m : float
        Added (squared, per axis) to every hypothesis covariance, m (unmodelled errors:
        catalog, terrain, dead reckoning).
    max_speed_m_s : float
        Fastest plausible camera speed, m/s; the escape speed at the hypotheses' distance
        from the Moon's centre (2,310 m/s at 100 km) plus 2 % is used when lower.
    min_prominent_fraction : float
        Of the prominent catalog rims the track's poses predict (summed over its fixes), the
        fraction that must have an agreeing detection.
    """

    min_distinct: int = 4
    min_fixes: int = 3
    min_span_frames: int = 6
    window_frames: int = 12
    min_margin: int = 2
    distinct_m: float = 10_000.0
    gate_probability: float = 0.999
    min_position_sigma_m: float = 50.0
    max_speed_m_s: float = 2_600.0
    min_prominent_fraction: float = 0.6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"SequenceConfig.{f.name} must be a finite number >= 0; got "
                                  f"{v!r}")
        for name, lo in (("min_distinct", 3), ("min_fixes", 2), ("min_span_frames", 1),
                         ("window_frames", 2), ("min_margin", 0)):
            v = getattr(self, name)
            if int(v) != v or v < lo:
                raise ConfigError(f"SequenceConfig.{name} must be a whole number >= {lo}; got "
                                  f"{v!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ConfigError(f"SequenceConfig.gate_probability must be in (0.5, 1); got "
                              f"{self.gate_probability!r}")
        if not 0.0 <= self.min_prominent_fraction <= 1.0:
            raise ConfigError(f"SequenceConfig.min_prominent_fraction must be in [0, 1]; got "
                              f"{self.min_prominent_fraction!r}")
        if self.max_speed_m_s <= 0:
            raise ConfigError("SequenceConfig.max_speed_m_s must be > 0 m/s")


@dataclass(frozen=True, eq=False)
class SequenceFix:
    """One pose hypothesis of one frame, for :func:`confirm_track`.

    Attributes
    ----------
    frame : int
        Frame index.
    t_s : float
        Frame time, s (any common origin).
    offset_m : numpy.ndarray, shape (3,)
        Displacement explained by the measured accelerations alone since a common reference
        (dead reckoning with zero initial velocity), MCMF, m.
    hypothesis : Hypothesis
        The frame's verified pose (:attr:`lunanet.identify.Identification.hypotheses`).
    """

    frame: int
    t_s: float
    offset_m: np.ndarray
    hypothesis: Hypothesis


@dataclass(frozen=True, eq=False)
class TrackConfirmation:
    """Result of :func:`confirm_track`.

    Attributes
    ----------
    accepted : bool
        The best track reached the standard (:class:`SequenceConfig`).
    reason : str
        Why not (``""`` when accepted).
    fixes : tuple of SequenceFix
        The best track's consistent fixes (one per frame, in frame order; also when refused).
    n_distinct : int
        Distinct catalog craters they identified.
    runner_up_distinct : int
        The same for the best different track of ``min_fixes`` fixes (0 if none).
    n_prominent, n_prominent_matched : int
        Prominent catalog rims the best track predicts, and those detected.
    velocity_m_s : numpy.ndarray, shape (3,), or None
        The fitted initial velocity less the accelerations (``v0`` of ``p = p0 + v0 t +
        offset``), MCMF, m/s.
    """

    accepted: bool
    reason: str
    fixes: tuple = ()
    n_distinct: int = 0
    runner_up_distinct: int = 0
    n_prominent: int = 0
    n_prominent_matched: int = 0
    velocity_m_s: np.ndarray | None = None

    @property
    def frames(self) -> list[int]:
        return [f.frame for f in self.fixes]

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary (no arrays but the velocity)."""
        return {"accepted": bool(self.accepted), "reason": self.reason,
                "frames": self.frames, "n_distinct": int(self.n_distinct),
                "runner_up_distinct": int(self.runner_up_distinct),
                "n_prominent": int(self.n_prominent),
                "n_prominent_matched": int(self.n_prominent_matched)}


@dataclass
class _Track:
    members: list[int]  # rows into the fix arrays, one per frame
    p0: np.ndarray
    v0: np.ndarray
    chi2: float
    distinct: int = 0
    prominent: int = 0
    matched: int = 0


def _fit(rows: list[int], z: np.ndarray, w: np.ndarray, tau: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Weighted least squares of ``z_k = p0 + v0 tau_k``; (p0, v0, Mahalanobis^2 per row)."""
    n_mat = np.zeros((6, 6))
    rhs = np.zeros(6)
    for k in rows:
        a = np.hstack([np.eye(3), tau[k] * np.eye(3)])
        n_mat += a.T @ w[k] @ a
        rhs += a.T @ w[k] @ z[k]
    try:
        theta = np.linalg.solve(n_mat, rhs)
    except np.linalg.LinAlgError:
        return None
    r = z[rows] - theta[None, :3] - tau[rows, None] * theta[None, 3:]
    m = np.einsum("ki,kij,kj->k", r, w[rows], r)
    return theta[:3], theta[3:], m


def confirm_track(fixes: Sequence[SequenceFix], config: SequenceConfig | None = None
                  ) -> TrackConfirmation:
    """Confirm a lost-in-space acquisition over several frames (module docstring).

    Parameters
    ----------
    fixes : sequence of SequenceFix
        Every kept hypothesis of the recent frames (several per frame allowed).
    config : SequenceConfig, optional

    Returns
    -------
    TrackConfirmation
        Accepted, with the track's fixes, or refused with the reason.

    Raises
    ------
    GeometryError
        A fix with a malformed time, offset or hypothesis.
    ConfigError
        A bad config.
    """
    cfg = config if config is not None else SequenceConfig()
    if not isinstance(cfg, SequenceConfig):
        raise ConfigError(f"config must be a SequenceConfig; got {type(cfg).__name__}")
    usable = []
    for f in fixes:
        if not isinstance(f, SequenceFix) or not isinstance(f.hypothesis, Hypothesis):
            raise GeometryError("fixes must be SequenceFix objects holding a "
                                "lunanet.identify.Hypothesis")
        off = np.asarray(f.offset_m, float)
        if off.shape != (3,) or not np.all(np.isfinite(off)) or not math.isfinite(f.t_s):
            raise GeometryError(f"SequenceFix of frame {f.frame}: offset_m must be 3 finite "
                                "numbers (m) and t_s a finite time (s)")
        if f.hypothesis.position_cov_m2 is not None:
            usable.append(f)
    if not usable:
        return TrackConfirmation(False, "no pose hypothesis with a covariance")
    last = max(f.frame for f in usable)
    usable = [f for f in usable if f.frame > last - int(cfg.window_frames)]
    frame = np.array([f.frame for f in usable])
    t = np.array([f.t_s for f in usable], float)
    tau = t - t.min()
    z = np.array([np.asarray(f.hypothesis.position_m, float) - np.asarray(f.offset_m, float)
                  for f in usable])
    s2 = cfg.min_position_sigma_m ** 2
    cov = np.array([0.5 * (f.hypothesis.position_cov_m2 + f.hypothesis.position_cov_m2.T)
                    + s2 * np.eye(3) for f in usable])
    try:
        w = np.linalg.inv(cov)
    except np.linalg.LinAlgError:
        return TrackConfirmation(False, "singular hypothesis covariance")
    gate = float(chdtri(3, 1.0 - cfg.gate_probability))
    r_min = float(np.min(np.linalg.norm(z + np.array([np.asarray(f.offset_m, float)
                                                         for f in usable]), axis=1)))
    v_max = min(cfg.max_speed_m_s, 1.02 * math.sqrt(2.0 * moon.GM_M3_S2 / max(r_min, 1.0)))
    sig = np.sqrt(np.max(np.linalg.eigvalsh(cov), axis=1))
    frames_u = np.unique(frame)
    tracks: list[_Track] = []
    for i, j in itertools.combinations(range(len(usable)), 2):
        if frame[i] == frame[j]:
            continue
        if frame[i] > frame[j]:
            i, j = j, i
        dt = tau[j] - tau[i]
        if dt <= 0:
            continue
        v = (z[j] - z[i]) / dt
        if np.linalg.norm(v) > v_max:
            continue
        # Seed line; per other frame the hypothesis nearest to it within a loose gate that
        # grows with the extrapolation.
        pred = z[i][None, :] + (tau - tau[i])[:, None] * v[None, :]
        dist = np.linalg.norm(z - pred, axis=1)
        lever = 1.0 + np.abs(tau - tau[i]) / dt + np.abs(tau - tau[j]) / dt
        loose = 4.0 * lever * np.maximum(sig, sig[i] + sig[j])
        members = [i, j]
        for fr in frames_u:
            if fr in (frame[i], frame[j]):
                continue
            cand = np.flatnonzero((frame == fr) & (dist <= loose))
            if len(cand):
                members.append(int(cand[np.argmin(dist[cand])]))
        for _ in range(len(members)):
            fit = _fit(members, z, w, tau)
            if fit is None:
                break
            p0, v0, m = fit
            worst = int(np.argmax(m))
            if m[worst] <= gate or len(members) <= 2:
                break
            del members[worst]
        fit = _fit(members, z, w, tau)
        if fit is None:
            continue
        p0, v0, m = fit
        if np.any(m > gate) or np.linalg.norm(v0) > v_max:
            continue
        members = sorted(members, key=lambda k: frame[k])
        tracks.append(_Track(members, p0, v0, float(m.sum())))
    # Two fixes always fit a line: only tracks of min_fixes consistent fixes are evidence (a
    # two-fix "track" may join unrelated poses and so add up their craters).
    tracks = [tr for tr in tracks if len(tr.members) >= cfg.min_fixes]
    if not tracks:
        return TrackConfirmation(False, f"no {cfg.min_fixes} hypotheses of different frames lie "
                                 "on one plausible path")
    for tr in tracks:
        ids: set[int] = set()
        for k in tr.members:
            h = usable[k].hypothesis
            ids.update(int(c) for c in h.catalog_ids)
            tr.prominent += int(h.n_prominent)
            tr.matched += int(h.n_prominent_matched)
        tr.distinct = len(ids)
    # Most consistent fixes first (the true pose is found in every frame that shows 3 of its
    # craters; a track that joins unrelated poses rarely finds more than a few), then the
    # most distinct craters.
    tracks.sort(key=lambda tr: (-len(tr.members), -tr.distinct, tr.chi2))
    best = tracks[0]
    t_end = tau.max()
    end_best = best.p0 + best.v0 * t_end
    runner = 0
    for tr in tracks[1:]:
        if np.linalg.norm(tr.p0 + tr.v0 * t_end - end_best) > cfg.distinct_m:
            runner = max(runner, tr.distinct)
    chosen = tuple(usable[k] for k in best.members)
    span = int(frame[best.members[-1]] - frame[best.members[0]])
    out = dict(fixes=chosen, n_distinct=best.distinct, runner_up_distinct=runner,
               n_prominent=best.prominent, n_prominent_matched=best.matched,
               velocity_m_s=best.v0.copy())
    if best.distinct < cfg.min_distinct:
        return TrackConfirmation(False, f"the best track names {best.distinct} distinct catalog "
                                 f"craters (need {cfg.min_distinct})", **out)
    if span < cfg.min_span_frames:
        return TrackConfirmation(False, f"the best track has {len(best.members)} fixes over "
                                 f"{span} frames (need {cfg.min_fixes} over "
                                 f"{cfg.min_span_frames})", **out)
    if best.distinct - runner < cfg.min_margin:
        return TrackConfirmation(False, f"ambiguous: {best.distinct} distinct craters on the "
                                 f"best track and {runner} on another", **out)
    if best.prominent and best.matched < cfg.min_prominent_fraction * best.prominent:
        return TrackConfirmation(False, f"the best track's poses predict {best.prominent} "
                                 f"prominent catalog rims and only {best.matched} were "
                                 "detected", **out)
    return TrackConfirmation(True, "", **out)
