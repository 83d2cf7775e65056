"""A crater EKF fed exactly the noise it assumes is consistent over time (NEES over seeds).

The truth follows the filter's own discrete kinematics (``nav_kinematics.discrete_orbit``);
each seed draws the filter start from ``P0``, the IMU noise, the catalog error of every crater
from the prior the filter is given, and per-frame centre noise of the assumed sigma. For a
consistent filter the NEES of the 6-D camera state averaged over ``N`` runs is ``chi2(6 N) /
N`` at every frame (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2): the mean must lie in its
95 % interval on most frames (the issue's target: 80 %), not only at the end.
"""

from __future__ import annotations

import numpy as np
import pytest
from nav_kinematics import discrete_orbit
from scipy.stats import chi2

from lunanet import moon
from lunanet.camera import Camera, Pose, project_points
from lunanet.nav import CraterEKF, EKFConfig, feature_prior_covariance

CAM = Camera()


def _craters(pos, att, rng, per_frame=10):
    up = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    half = 0.85 * (np.linalg.norm(pos[0]) - moon.RADIUS_M) * np.tan(np.radians(CAM.fov_deg / 2))
    n = int(per_frame * (1 + np.linalg.norm(pos[-1] - pos[0]) / (2 * half)))
    k = rng.integers(0, len(pos), n)
    off = rng.uniform(-half, half, (n, 2))
    pts = moon.RADIUS_M * up[k] + off[:, :1] * att[k, 0] + off[:, 1:] * att[k, 1]
    return pts / np.linalg.norm(pts, axis=1, keepdims=True) * moon.RADIUS_M


def _run(seed, pos, vel, acc, att, truth, *, sigma_px, sigma_h, sigma_v, sigma_a, dt):
    rng = np.random.default_rng(seed)
    p0 = np.diag([1.0] * 3 + [1000.0**2] * 3)
    cfg = EKFConfig(accel_sigma_m_s2=sigma_a, pixel_sigma_px=sigma_px,
                    feature_sigma_horizontal_m=sigma_h, feature_sigma_vertical_m=sigma_v)
    # the truth of this seed: the catalog is the true crater moved by a draw of its prior
    priors = [feature_prior_covariance(c, sigma_h, sigma_v) for c in truth]
    catalog = np.array([c + rng.multivariate_normal(np.zeros(3), p)
                        for c, p in zip(truth, priors, strict=True)])
    x0 = np.concatenate([vel[0], pos[0]]) + rng.multivariate_normal(np.zeros(6), p0)
    ekf = CraterEKF(x0[:3], x0[3:], p0, CAM, cfg)
    imu = acc + rng.normal(0.0, sigma_a, acc.shape)
    nees = np.zeros(len(pos))
    for k in range(len(pos)):
        if k:
            ekf.predict(imu[k - 1], dt)
        xy, depth = project_points(CAM, Pose(pos[k], att[k]), truth)
        seen = np.flatnonzero((depth > 0) & np.all((xy > 1) & (xy < CAM.width - 2), axis=1))
        z = xy[seen] + rng.normal(0.0, sigma_px, (len(seen), 2))
        ekf.update(att[k], [(int(i), z[j], catalog[i]) for j, i in enumerate(seen)])
        nees[k] = ekf.nees(vel[k], pos[k])
    return nees


@pytest.mark.parametrize(
    "sigma_px, sigma_h",
    [(1.0, 100.0),  # the filter's former assumption
     (0.13, 200.0)],  # about the measured LunaNet figures (per-frame centre noise, landmark)
)
def test_filter_fed_the_noise_it_assumes_is_consistent_at_most_frames(sigma_px, sigma_h):
    dt, frames, runs = 2.5, 40, 24
    pos, vel, acc, att = discrete_orbit(frames, dt)
    truth = _craters(pos, att, np.random.default_rng(7))
    nees = np.array([_run(100 + s, pos, vel, acc, att, truth, sigma_px=sigma_px,
                          sigma_h=sigma_h, sigma_v=100.0, sigma_a=0.1, dt=dt)
                     for s in range(runs)])
    mean = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    inside = (mean >= lo) & (mean <= hi)
    assert inside.mean() >= 0.8, (inside.mean(), np.round(mean, 2))
    assert lo < mean.mean() < hi, mean.mean()


def test_consistency_check_fails_for_a_filter_that_assumes_too_little_noise():
    """The same check catches an overconfident filter: fed 3x the centre noise it assumes."""
    dt, frames, runs = 2.5, 30, 16
    pos, vel, acc, att = discrete_orbit(frames, dt)
    truth = _craters(pos, att, np.random.default_rng(7))

    def run(seed):
        rng = np.random.default_rng(seed)
        cfg = EKFConfig(pixel_sigma_px=1.0, feature_sigma_horizontal_m=1.0,
                        feature_sigma_vertical_m=1.0)
        p0 = np.diag([1.0] * 3 + [1000.0**2] * 3)
        x0 = np.concatenate([vel[0], pos[0]]) + rng.multivariate_normal(np.zeros(6), p0)
        ekf = CraterEKF(x0[:3], x0[3:], p0, CAM, cfg)
        out = []
        for k in range(frames):
            if k:
                ekf.predict(acc[k - 1] + rng.normal(0, 0.1, 3), dt)
            xy, depth = project_points(CAM, Pose(pos[k], att[k]), truth)
            seen = np.flatnonzero((depth > 0) & np.all((xy > 1) & (xy < CAM.width - 2), axis=1))
            z = xy[seen] + rng.normal(0.0, 3.0, (len(seen), 2))
            ekf.update(att[k], [(int(i), z[j], truth[i]) for j, i in enumerate(seen)])
            out.append(ekf.nees(vel[k], pos[k]))
        return out

    mean = np.mean([run(200 + s) for s in range(runs)], axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    assert np.mean((mean >= lo) & (mean <= hi)) < 0.5
    assert mean[5:].mean() > hi
