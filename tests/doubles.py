"""Test doubles shared by the tests (not part of the library).

:func:`synthetic_trial` stands in for :func:`lunanet.sim.trial.run_trial` in the tests of the
Monte Carlo engine, of run persistence and of the report: it has the same signature and output
layout, runs no simulation and costs microseconds. :class:`FakeIdentification` is what a fake
lost-in-space identifier returns to the navigator (the fields it reads of
:class:`lunanet.identify.Identification`).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig

__all__ = ["FakeIdentification", "synthetic_trial"]


@dataclass
class FakeIdentification:
    """An identification result as the navigator reads it (refused, or a position fix)."""

    refused: bool
    reason: str = ""
    position_m: np.ndarray | None = None
    position_cov_m2: np.ndarray | None = None
    confidence: float = 0.9
    n_verified: int = 8
    hypotheses: tuple = ()

_SYNTHETIC = {
    # detector: (final per-axis position sigma m, velocity sigma m/s, mean track length,
    #            distinct craters per trajectory)
    "lunanet": (0.33, 0.055, 13.0, 18.0),
    "trinary": (0.83, 0.075, 6.0, 22.0),
    "truth": (0.20, 0.040, 20.0, 25.0),
}


def synthetic_trial(config: ScenarioConfig, detector: str, brightness: float, seed: int
                    ) -> TrialResult:
    """A cheap, deterministic stand-in for ``run_trial`` with the same output layout.

    It runs no simulation: errors, sigmas, crater counts and tracks are drawn from
    ``numpy.random.default_rng`` keyed on ``(seed, detector, brightness)``, with magnitudes
    near the paper's (so that reports made from it look like real ones). Used by the tests of
    the Monte Carlo engine, of the run folders and of the report. Its numbers mean nothing.

    Parameters
    ----------
    config
        Only ``frames``, ``dt_s`` and ``init`` are used.
    detector, brightness, seed
        The trial's identity; the same triple gives the same result, bit for bit.
    """
    frames, dt = config.frames, config.dt_s
    pos_final, vel_final, track_mean, n_craters = _SYNTHETIC.get(detector, _SYNTHETIC["truth"])
    # Shared by every detector and brightness of one trajectory: how hard the trajectory is.
    difficulty = float(np.exp(0.25 * np.random.default_rng([seed, 1]).standard_normal()))
    code = zlib.crc32(detector.encode())
    rng = np.random.default_rng([seed, code, int(round(float(brightness) * 1000))])
    off = abs(float(brightness) - 1.0)
    # The trinary detector suffers from brightness changes, LunaNet hardly.
    penalty = 1.0 + (2.0 if detector == "trinary" else 0.3) * off
    t = np.arange(frames, dtype=float) * dt
    start = 3.0 if config.init == "perturbed" else 1.5
    shape = 1.0 + (start - 1.0) * np.exp(-t / 40.0)
    pos_sigma = pos_final * difficulty * penalty * shape
    vel_sigma = vel_final * difficulty * penalty * shape
    pos_err = _smooth_noise(rng, frames) * pos_sigma[:, None]
    vel_err = _smooth_noise(rng, frames) * vel_sigma[:, None]
    position_sigma = np.repeat((1.1 * pos_sigma)[:, None], 3, axis=1)
    velocity_sigma = np.repeat((1.1 * vel_sigma)[:, None], 3, axis=1)
    nees = np.sum((pos_err / position_sigma) ** 2 + (vel_err / velocity_sigma) ** 2, axis=1)
    k = max(1, int(rng.poisson(n_craters * (1.0 + (0.3 * off if detector == "trinary" else 0)))))
    lengths = np.clip(rng.geometric(1.0 / (track_mean / penalty), size=k), 1, frames)
    starts = rng.integers(0, frames - lengths + 1)
    matched = np.zeros(frames, dtype=np.int64)
    for s, n in zip(starts, lengths, strict=True):
        matched[s:s + n] += 1
    detected = matched + rng.poisson(3.0 * penalty, size=frames)
    false = rng.binomial(matched, 0.01 * penalty)
    return TrialResult(
        detector=detector,
        brightness=float(brightness),
        seed=int(seed),
        init=config.init,
        t=t,
        position_error_m=pos_err,
        velocity_error_m_s=vel_err,
        position_sigma_m=position_sigma,
        velocity_sigma_m_s=velocity_sigma,
        nees=nees,
        craters_detected=detected,
        craters_matched=matched,
        false_matches=false,
        wrong_identity_matches=np.zeros_like(false),
        track_lengths=lengths.astype(np.int64),
        bound_position_rms_m=0.8 * np.sqrt(3.0) * pos_sigma / penalty,
        bound_velocity_rms_m_s=0.8 * np.sqrt(3.0) * vel_sigma / penalty,
        elapsed_s=0.0,
        meta={"synthetic": True},
    )


def _smooth_noise(rng: np.random.Generator, frames: int) -> np.ndarray:
    """(frames, 3) unit-variance AR(1) noise, correlation 0.9 frame to frame."""
    rho = 0.9
    e = rng.standard_normal((frames, 3))
    out = np.empty_like(e)
    out[0] = e[0]
    for i in range(1, frames):
        out[i] = rho * out[i - 1] + np.sqrt(1.0 - rho**2) * e[i]
    return out
