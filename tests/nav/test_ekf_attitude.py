"""Issue 27: the crater EKF's and the PCRB's attitude-error model (bias states, shared noise)."""

import numpy as np
import pytest

from lunanet import moon
from lunanet.camera import Camera, nadir_pose, project_points
from lunanet.errors import ConfigError
from lunanet.nav.bounds import crater_pcrb
from lunanet.nav.ekf import (
    CraterEKF,
    EKFConfig,
    attitude_jacobian,
    measurement_model,
    small_rotation,
)
from lunanet.orbit import DescentConditions, descent_orbit_state, propagate

FRAMES, DT = 120, 2.5
P0 = np.diag([1.0] * 3 + [100.0**2] * 3)


def _descent():
    dc = DescentConditions(100.0, 20.0, -7.5, -7.5, 45.0, (FRAMES - 1) * DT)
    r0, v0 = descent_orbit_state(dc)
    return propagate(r0, v0, n_frames=FRAMES, dt=DT, j2=0.0)


def _craters(tr, seed=0, n=4000):
    """Crater centres on the sphere scattered along the ground track."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, len(tr), n)
    up = tr.position[k] / np.linalg.norm(tr.position[k], axis=1, keepdims=True)
    pts = up * moon.RADIUS_M + rng.normal(0.0, 12e3, (n, 3))
    return moon.RADIUS_M * pts / np.linalg.norm(pts, axis=1, keepdims=True)


def _fly(cfg, bias_rad, noise_rad, seed=1):
    """The filter along the descent, told ``Rot(-(b + n_k)) R``; errors per frame."""
    tr, cam = _descent(), Camera()
    craters = _craters(tr)
    rng = np.random.default_rng(seed)
    ekf = CraterEKF(tr.velocity[0], tr.position[0] + rng.normal(0, 100.0, 3), P0, cam, cfg)
    err = []
    for k in range(FRAMES):
        if k:
            ekf.predict(tr.acceleration[k - 1], DT)
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        xy, depth = project_points(cam, pose, craters)
        seen = np.flatnonzero((depth > 0) & np.all((xy > 5) & (xy < 250), axis=1))[:30]
        told = small_rotation(-(bias_rad + rng.normal(0.0, 1.0, 3) * noise_rad)) @ pose.R
        obs = [(int(i), xy[i] + rng.normal(0, 0.5, 2), craters[i],
                np.eye(3) * 1.0) for i in seen]  # landmarks known to 1 m
        ekf.update(told, obs)
        err.append(ekf.position - tr.position[k])
    return ekf, np.array(err)


def test_attitude_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    R = small_rotation(rng.normal(size=3))  # noqa: N806
    rel = R.T @ np.array([3e3, -2e3, 25e3]) + rng.normal(0, 100.0, 3)
    z0, a, _ = measurement_model(R, rel[None])
    d = attitude_jacobian(R, a, rel[None])[0]
    eps = 1e-7
    num = np.stack([(measurement_model(small_rotation(eps * e) @ R, rel[None])[0][0] - z0[0])
                    / eps for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(d, num, rtol=1e-5, atol=1e-10)


def test_bias_states_estimate_the_star_tracker_bias():
    bias = np.radians(np.array([0.04, -0.03, 0.02]))
    cfg = EKFConfig(pixel_sigma_px=0.5, attitude_bias_sigma_rad=np.radians(0.02),
                    attitude_noise_sigma_rad=np.radians(0.01))
    ekf, err = _fly(cfg, bias, np.radians(0.01))
    est, sig = ekf.attitude_bias, np.sqrt(np.diag(ekf.attitude_bias_covariance))
    # it learnt the bias (a 20-26 km descent over 0.5 px craters: the tilts about the camera
    # x and y axes, which look like a horizontal shift, are the hard part), within its sigma
    prior = np.radians(0.02)
    assert np.all(sig[:2] < 0.7 * prior) and sig[2] < 0.5 * prior
    assert np.all(np.abs(est - bias) < 4 * sig)
    pos_sig = np.sqrt(np.diag(ekf.position_covariance))
    assert np.all(np.abs(err[-1]) < 4 * pos_sig)
    # unmodelled, the same errors cost metres and the filter claims a precision it lacks
    blind, err_blind = _fly(EKFConfig(pixel_sigma_px=0.5), bias, np.radians(0.01))
    mean = np.mean(np.linalg.norm(err, axis=1))
    assert mean < 0.85 * np.mean(np.linalg.norm(err_blind, axis=1))
    assert blind.nees_position(_descent().position[-1]) > 3 * ekf.nees_position(
        _descent().position[-1])


def test_exact_attitude_keeps_the_filter_as_it_was():
    a, err_a = _fly(EKFConfig(pixel_sigma_px=0.5), np.zeros(3), 0.0)
    b, err_b = _fly(EKFConfig(pixel_sigma_px=0.5, attitude_bias_sigma_rad=0.0,
                              attitude_noise_sigma_rad=0.0), np.zeros(3), 0.0)
    assert np.array_equal(err_a, err_b) and np.array_equal(a.full_covariance, b.full_covariance)
    assert a.state.shape == (6 + 3 * a.n_features,)
    assert np.array_equal(a.attitude_bias, np.zeros(3))


def test_attitude_sigmas_are_checked():
    with pytest.raises(ConfigError, match="attitude_bias_sigma_rad"):
        EKFConfig(attitude_bias_sigma_rad=-1e-4)
    with pytest.raises(ConfigError, match="attitude_noise_sigma_rad"):
        EKFConfig(attitude_noise_sigma_rad=float("nan"))


def test_pcrb_grows_with_the_attitude_error_and_reduces_to_the_exact_one():
    tr, cam = _descent(), Camera()
    craters = _craters(tr)
    att, obs = [], []
    for k in range(FRAMES):
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        xy, depth = project_points(cam, pose, craters)
        seen = np.flatnonzero((depth > 0) & np.all((xy > 5) & (xy < 250), axis=1))[:15]
        att.append(pose.R)
        obs.append([(int(i), craters[i], np.eye(3)) for i in seen])  # known to 1 m
    att = np.stack(att)

    def bound(**kw):
        return crater_pcrb(tr.position, att, obs, DT, P0, cam,
                           EKFConfig(pixel_sigma_px=0.5, **kw)).position_rms_m

    exact = bound()
    noisy = bound(attitude_noise_sigma_rad=np.radians(0.01))
    biased = bound(attitude_noise_sigma_rad=np.radians(0.01),
                   attitude_bias_sigma_rad=np.radians(0.02))
    assert np.all(noisy >= exact - 1e-9) and np.all(biased >= noisy - 1e-9)
    assert biased[-1] > 1.05 * exact[-1]
    tiny = bound(attitude_noise_sigma_rad=1e-12, attitude_bias_sigma_rad=1e-12)
    np.testing.assert_allclose(tiny, exact, rtol=1e-6)
