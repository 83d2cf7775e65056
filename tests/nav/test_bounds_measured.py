"""The PCRB with the measured noise figures: its limits, and that the trial's bound uses them."""

from __future__ import annotations

import numpy as np
import pytest
from nav_kinematics import discrete_orbit

from lunanet import moon
from lunanet.camera import Camera, Pose, project_points
from lunanet.nav import EKFConfig, crater_pcrb, propagation_matrices, recursive_pcrb

CAM = Camera()


def _observations(pos, att, rng, per_frame=12):
    up = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    half = 0.8 * (np.linalg.norm(pos[0]) - moon.RADIUS_M) * np.tan(np.radians(CAM.fov_deg / 2))
    n = int(per_frame * (1 + np.linalg.norm(pos[-1] - pos[0]) / (2 * half)))
    k = rng.integers(0, len(pos), n)
    off = rng.uniform(-half, half, (n, 2))
    pts = moon.RADIUS_M * up[k] + off[:, :1] * att[k, 0] + off[:, 1:] * att[k, 1]
    cat = pts / np.linalg.norm(pts, axis=1, keepdims=True) * moon.RADIUS_M
    obs = []
    for p, r in zip(pos, att, strict=True):
        xy, d = project_points(CAM, Pose(p, r), cat)
        ok = np.flatnonzero((d > 0) & np.all((xy > 2) & (xy < CAM.width - 3), axis=1))
        obs.append([(int(i), cat[i]) for i in ok])
    return obs


@pytest.mark.parametrize("accel_sigma", [0.1, 0.01])
def test_bound_with_zero_measurement_information_is_the_imu_only_bound(accel_sigma):
    """Pixel noise so large that the craters carry no information: the bound is the IMU's
    alone (``recursive_pcrb`` with no measurements, i.e. ``P_k = F P_{k-1} F^T + Q``)."""
    dt, frames = 2.5, 30
    pos, _, _, att = discrete_orbit(frames, dt)
    obs = _observations(pos, att, np.random.default_rng(3))
    assert sum(map(len, obs)) > 100
    p0 = np.diag([1.0] * 3 + [1e6] * 3)
    f, q = propagation_matrices(dt, accel_sigma)
    imu_only = recursive_pcrb(p0, f, q, [None] * frames)
    blind = crater_pcrb(pos, att, obs, dt, p0, CAM,
                        EKFConfig(accel_sigma_m_s2=accel_sigma, pixel_sigma_px=1e9))
    np.testing.assert_allclose(blind.covariance, imu_only, rtol=1e-6, atol=1e-9)
    # ... while measured pixel noise (0.13 px) gives a bound far below it, below 1 px's
    bounds = {s: crater_pcrb(pos, att, obs, dt, p0, CAM,
                             EKFConfig(accel_sigma_m_s2=accel_sigma, pixel_sigma_px=s))
              for s in (0.13, 1.0)}
    imu_rms = np.sqrt(np.trace(imu_only[-1, 3:, 3:]))
    assert bounds[0.13].position_rms_m[-1] < bounds[1.0].position_rms_m[-1] < 0.5 * imu_rms


def test_bound_falls_monotonically_with_the_pixel_noise():
    dt, frames = 2.5, 20
    pos, _, _, att = discrete_orbit(frames, dt)
    obs = _observations(pos, att, np.random.default_rng(5))
    p0 = np.diag([1.0] * 3 + [1e6] * 3)
    finals = [crater_pcrb(pos, att, obs, dt, p0, CAM, EKFConfig(pixel_sigma_px=s))
              .position_rms_m[-1] for s in (0.05, 0.13, 0.3, 1.0, 3.0)]
    assert np.all(np.diff(finals) > 0), finals


def test_trial_bound_uses_the_measured_pixel_noise(monkeypatch):
    """The trial evaluates the bound with the navigator's own figures: by default the
    detector's measured ones, and a TOML figure when one is given."""
    import lunanet.sim.trial as trial
    from lunanet.sim.scenario import load_config

    seen = []

    def spy(*args, **kwargs):
        seen.append(args[6].pixel_sigma_px)
        return real(*args, **kwargs)

    real = trial.crater_pcrb
    monkeypatch.setattr(trial, "crater_pcrb", spy)
    base = dict(world="synthetic", frames=3, detectors=("truth",), brightness=(1.0,))
    trial.run_trial(load_config(**base), "truth", 1.0, 4)
    trial.run_trial(load_config(**base, filter={"pixel_sigma_px": 0.42}), "truth", 1.0, 4)
    from lunanet.detect.truth import TruthDetector

    assert seen == [TruthDetector().noise_px, 0.42]
