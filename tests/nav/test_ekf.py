"""Tests of the crater EKF (lunanet.nav.ekf).

Synthetic truth: a camera in a two-body orbit at 100 km, propagated with exactly the filter's
discrete kinematics (so the only model error is the measurement nonlinearity), a nadir camera,
and craters scattered along the ground track, measured with Gaussian pixel noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from nav_kinematics import discrete_orbit

from lunanet import moon
from lunanet.camera import Camera, Pose, project_points
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav import (
    CraterEKF,
    CraterObservation,
    EKFConfig,
    chi2_2dof_quantile,
    feature_prior_covariance,
    measurement_model,
    propagation_matrices,
)

CAM = Camera()


@dataclass
class Scenario:
    dt: float
    position: np.ndarray  # (K, 3) true camera positions, MCMF m
    velocity: np.ndarray  # (K, 3) m/s
    accel: np.ndarray  # (K - 1, 3) true acceleration over each interval, m/s^2
    attitude: np.ndarray  # (K, 3, 3)
    catalog: np.ndarray  # (N, 3) catalog crater positions
    truth: np.ndarray  # (N, 3) true crater positions
    visible: list[np.ndarray]  # per frame, indices of craters in view


def make_scenario(
    seed: int,
    *,
    n_frames: int = 30,
    dt: float = 2.5,
    alt: float = 100e3,
    per_frame: float = 15.0,
    catalog_sigma: float = 100.0,
) -> Scenario:
    rng = np.random.default_rng(seed)
    lat0, lon0 = 0.1, 0.3
    enu = moon.enu_frame(lat0, lon0)
    pos, vel, acc, att = discrete_orbit(n_frames, dt, alt, lat0, lon0, east_north=(1.0, 0.0))
    length = n_frames * dt * np.linalg.norm(vel[0]) * moon.RADIUS_M / np.linalg.norm(pos[0])
    half = alt * np.tan(np.radians(CAM.fov_deg / 2))
    along = (-half - 10e3, length + half + 10e3)
    cross = (-half - 10e3, half + 10e3)
    n = int(round(per_frame * (along[1] - along[0]) * (cross[1] - cross[0]) / (2 * half) ** 2))
    s = rng.uniform(*along, n)
    t = rng.uniform(*cross, n)
    base = moon.RADIUS_M * enu[2] + s[:, None] * enu[0] + t[:, None] * enu[1]
    catalog = base / np.linalg.norm(base, axis=1, keepdims=True) * moon.RADIUS_M
    truth = catalog + rng.normal(0.0, catalog_sigma, catalog.shape)
    visible = []
    for p, rot in zip(pos, att, strict=True):
        xy, depth = project_points(CAM, Pose(p, rot), truth)
        inside = (depth > 0) & np.all(np.isfinite(xy), axis=1)
        inside &= (xy[:, 0] > 3) & (xy[:, 0] < CAM.width - 4)
        inside &= (xy[:, 1] > 3) & (xy[:, 1] < CAM.height - 4)
        visible.append(np.flatnonzero(inside))
    return Scenario(dt, pos, vel, np.array(acc), att, catalog, truth, visible)


def measure(scn: Scenario, k: int, sigma_px: float, rng: np.random.Generator) -> list:
    idx = scn.visible[k]
    xy, _ = project_points(CAM, Pose(scn.position[k], scn.attitude[k]), scn.truth[idx])
    xy = xy + rng.normal(0.0, sigma_px, xy.shape)
    return [(int(i), xy[j], scn.catalog[i]) for j, i in enumerate(idx)]


def run_filter(scn, cfg, P0, *, seed, sigma_px, accel_sigma, start_error=None):  # noqa: N803
    """Run the EKF along the scenario; return position errors (K,), NEES (K,), reports."""
    rng = np.random.default_rng(seed)
    e0 = rng.multivariate_normal(np.zeros(6), P0) if start_error is None else start_error
    ekf = CraterEKF(scn.velocity[0] + e0[:3], scn.position[0] + e0[3:], P0, CAM, cfg)
    errs, nees, reports = [], [], []
    for k in range(len(scn.position)):
        if k:
            u = scn.accel[k - 1] + rng.normal(0.0, accel_sigma, 3)
            ekf.predict(u, scn.dt)
        reports.append(ekf.update(scn.attitude[k], measure(scn, k, sigma_px, rng)))
        errs.append(np.linalg.norm(ekf.position - scn.position[k]))
        nees.append(ekf.nees(scn.velocity[k], scn.position[k]))
    return np.array(errs), np.array(nees), reports, ekf


def perturbed_p0(sigma_v=1.0, sigma_x=1000.0):
    return np.diag([sigma_v**2] * 3 + [sigma_x**2] * 3)


# ------------------------------------------------------------------------------ config, input


@pytest.mark.parametrize(
    "kwargs",
    [
        {"accel_sigma_m_s2": -0.1},
        {"pixel_sigma_px": 0.0},
        {"feature_sigma_horizontal_m": -1.0},
        {"feature_sigma_vertical_m": float("nan")},
        {"gate_probability": 0.0},
        {"gate_probability": 1.5},
        {"max_features": 0},
        {"max_features": 2.5},
        {"marginalise_after_frames": 0},
        {"min_depth_m": 0.0},
        {"pixel_sigma_px": "1"},
    ],
)
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ConfigError):
        EKFConfig(**kwargs)


def test_config_gate_threshold_is_chi2_quantile():
    # chi2(2) quantiles: 0.95 -> 5.991, 0.999 -> 13.816 (standard tables)
    assert EKFConfig(gate_probability=0.95).gate_threshold == pytest.approx(5.9915, abs=1e-4)
    assert EKFConfig().gate_threshold == pytest.approx(13.8155, abs=1e-4)
    assert chi2_2dof_quantile(1.0) == np.inf


def test_constructor_rejects_bad_input():
    p = np.array([moon.RADIUS_M + 1e5, 0, 0])
    v = np.array([0, 1600.0, 0])
    with pytest.raises(GeometryError, match="inside the Moon"):
        CraterEKF(v, [1.0, 0, 0], np.eye(6), CAM)
    with pytest.raises(GeometryError, match="positive definite"):
        CraterEKF(v, p, -np.eye(6), CAM)
    with pytest.raises(GeometryError, match="6x6"):
        CraterEKF(v, p, np.eye(3), CAM)
    with pytest.raises(GeometryError, match="3 elements"):
        CraterEKF([1.0, 2.0], p, np.eye(6), CAM)
    with pytest.raises(GeometryError, match="symmetric"):
        CraterEKF(v, p, np.eye(6) + np.triu(np.ones((6, 6)), 1), CAM)
    with pytest.raises(ConfigError):
        CraterEKF(v, p, np.eye(6), CAM, config={"pixel_sigma_px": 1})
    ekf = CraterEKF(v, p, np.eye(6), CAM)
    with pytest.raises(GeometryError, match="dt"):
        ekf.predict(np.zeros(3), -1.0)
    with pytest.raises(GeometryError, match="finite"):
        ekf.predict([np.nan, 0, 0], 1.0)


def test_update_rejects_bad_observations():
    scn = make_scenario(1, n_frames=2)
    ekf = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(), CAM)
    obs = measure(scn, 0, 1.0, np.random.default_rng(0))
    with pytest.raises(GeometryError, match="once per frame"):
        ekf.update(scn.attitude[0], [obs[0], obs[0]])
    with pytest.raises(GeometryError, match="rotation"):
        ekf.update(2 * scn.attitude[0], obs)
    with pytest.raises(GeometryError, match="tuple"):
        ekf.update(scn.attitude[0], [(1, [0.0, 0.0])])
    with pytest.raises(GeometryError, match="pixel_xy"):
        ekf.update(scn.attitude[0], [(1, [0.0, np.inf], scn.catalog[0])])
    with pytest.raises(GeometryError, match="positive definite"):
        ekf.update(scn.attitude[0], [(1, [0.0, 0.0], scn.catalog[0], -np.eye(3))])
    with pytest.raises(GeometryError, match="not in the filter state"):
        ekf.feature_position(12345)
    assert ekf.frame == 0 and ekf.n_features == 0  # nothing half-done


# ------------------------------------------------------------------------------ model pieces


def test_propagation_matrices_are_the_dwna_model():
    dt, sa = 2.5, 0.1
    F, Q = propagation_matrices(dt, sa)  # noqa: N806
    G = np.vstack([dt * np.eye(3), 0.5 * dt**2 * np.eye(3)])  # noqa: N806
    np.testing.assert_array_equal(F[3:, :3], dt * np.eye(3))
    np.testing.assert_allclose(Q, sa**2 * G @ G.T, rtol=1e-15)
    assert Q[3, 3] == pytest.approx(sa**2 * dt**4 / 4)
    assert Q[0, 3] == pytest.approx(sa**2 * dt**3 / 2)


def test_feature_prior_covariance_horizontal_and_vertical():
    p = moon.latlon_to_vector(0.4, -1.0, 0.0)
    cov = feature_prior_covariance(p, 100.0, 300.0)
    enu = moon.enu_frame(0.4, -1.0)
    np.testing.assert_allclose(enu @ cov @ enu.T, np.diag([1e4, 1e4, 9e4]), atol=1e-8)
    pole = feature_prior_covariance([0.0, 0.0, moon.RADIUS_M], 100.0, 300.0)
    np.testing.assert_allclose(pole, np.diag([1e4, 1e4, 9e4]), atol=1e-8)


def test_measurement_model_agrees_with_camera_projection_and_complex_step_jacobian():
    scn = make_scenario(2, n_frames=1)
    R, xc = scn.attitude[0], scn.position[0]  # noqa: N806
    idx = scn.visible[0][:5]
    rel = scn.truth[idx] - xc
    z, A, depth = measurement_model(R, rel)  # noqa: N806
    xy, d2 = project_points(CAM, Pose(xc, R), scn.truth[idx])
    np.testing.assert_allclose(z * CAM.focal_px + [CAM.cx, CAM.cy], xy, atol=1e-9)
    np.testing.assert_allclose(depth, d2)
    for i in range(len(idx)):
        for j in range(3):
            step = np.zeros(3, dtype=complex)
            step[j] = 1e-30j
            r = R @ (rel[i] + step)
            dz = np.array([r[0] / r[2], r[1] / r[2]]).imag / 1e-30
            np.testing.assert_allclose(A[i, :, j], dz, rtol=1e-12)
    z_b, _, d_b = measurement_model(R, -rel[:1])
    assert d_b[0] < 0 and np.all(np.isnan(z_b))


# ------------------------------------------------------------------------------ exactness


def test_no_measurements_gives_pure_propagation():
    scn = make_scenario(3, n_frames=1)
    P0 = perturbed_p0()  # noqa: N806
    P0[:3, 3:] = P0[3:, :3] = 400.0 * np.eye(3)  # velocity-position correlation 0.4
    ekf = CraterEKF(scn.velocity[0], scn.position[0], P0, CAM)
    ekf.update(scn.attitude[0], measure(scn, 0, 1.0, np.random.default_rng(1)))
    assert ekf.n_features > 5
    x, P = ekf.state, ekf.full_covariance  # noqa: N806
    assert np.abs(P[6:, :3]).max() > 0.1  # features correlated with the velocity (m^2/s)
    c0 = ekf.covariance
    n = len(x)
    rng = np.random.default_rng(2)
    for _ in range(20):
        u, dt = rng.normal(0, 1.6, 3), rng.uniform(0.5, 5.0)
        f6, q6 = propagation_matrices(dt, 0.1)
        F, Q = np.eye(n), np.zeros((n, n))  # noqa: N806
        F[:6, :6], Q[:6, :6] = f6, q6
        bu = np.concatenate([u * dt, 0.5 * u * dt * dt, np.zeros(n - 6)])
        x, P = F @ x + bu, F @ P @ F.T + Q  # noqa: N806
        ekf.predict(u, dt)
        rep = ekf.update(scn.attitude[0], [])
        assert rep.dof == 0 and rep.nis == 0.0
        np.testing.assert_allclose(ekf.state, x, rtol=0, atol=1e-7)
        np.testing.assert_allclose(ekf.full_covariance, P, rtol=1e-12, atol=1e-12 * P.max())
    # the camera covariance really grew
    assert np.all(np.diag(ekf.covariance) > np.diag(c0))


def test_linear_toy_problem_equals_exact_kalman_filter():
    """Position fixes of a DWNA model: the EKF is the textbook Kalman filter, step by step."""
    rng = np.random.default_rng(4)
    dt, sa, sz = 1.0, 0.3, 5.0
    P0 = np.diag([4.0] * 3 + [400.0] * 3)  # noqa: N806
    x_true = np.concatenate([[10.0, -3.0, 1.0], [moon.RADIUS_M + 5e4, 0.0, 0.0]])
    x_hat = x_true + rng.multivariate_normal(np.zeros(6), P0)
    cfg = EKFConfig(accel_sigma_m_s2=sa)
    ekf = CraterEKF(x_hat[:3], x_hat[3:], P0, CAM, cfg)
    F, Q = propagation_matrices(dt, sa)  # noqa: N806
    H = np.hstack([np.zeros((3, 3)), np.eye(3)])  # noqa: N806
    R = sz**2 * np.eye(3)  # noqa: N806
    x, P = x_hat.copy(), P0.copy()  # noqa: N806
    for _ in range(50):
        u_true = rng.normal(0, 1.0, 3)
        x_true = F @ x_true + np.concatenate([u_true * dt, 0.5 * u_true * dt**2])
        u = u_true + rng.normal(0, sa, 3)
        z = H @ x_true + rng.normal(0, sz, 3)
        # textbook KF (Bar-Shalom et al. 2001, ch. 5), standard covariance update
        x = F @ x + np.concatenate([u * dt, 0.5 * u * dt**2])
        P = F @ P @ F.T + Q  # noqa: N806
        S = H @ P @ H.T + R  # noqa: N806
        K = P @ H.T @ np.linalg.inv(S)  # noqa: N806
        nis = (z - H @ x) @ np.linalg.solve(S, z - H @ x)
        x = x + K @ (z - H @ x)
        P = (np.eye(6) - K @ H) @ P  # noqa: N806
        ekf.predict(u, dt)
        assert ekf.update_linear(z, H, R) == pytest.approx(nis, rel=1e-9)
        np.testing.assert_allclose(ekf.velocity, x[:3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ekf.position, x[3:], rtol=0, atol=1e-8)
        np.testing.assert_allclose(ekf.covariance, 0.5 * (P + P.T), rtol=1e-9, atol=1e-12)


def test_crater_update_equals_dense_ekf_step():
    """Sparse batch Joseph update == dense EKF step (complex-step H, literal Joseph form)."""
    scn = make_scenario(5, n_frames=2)
    rng = np.random.default_rng(6)
    cfg = EKFConfig(gate_probability=1.0)
    ekf = CraterEKF(scn.velocity[0], scn.position[0] + 300.0, perturbed_p0(), CAM, cfg)
    first = measure(scn, 0, 1.0, rng)[:6]
    ekf.update(scn.attitude[0], first)
    ekf.predict(scn.accel[0], scn.dt)
    later = measure(scn, 1, 2.0, rng)
    known = [o for o in later if o[0] in ekf.feature_ids][:3]
    new = [o for o in later if o[0] not in ekf.feature_ids][:2]
    assert len(known) == 3 and len(new) == 2
    obs = known[:1] + new[:1] + known[1:] + new[1:]  # interleaved order
    # dense augmented prior
    x, P = ekf.state, ekf.full_covariance  # noqa: N806
    slot = {cid: k for k, cid in enumerate(ekf.feature_ids)}
    for cid, _, cat in new:
        n = len(x)
        x = np.concatenate([x, cat])
        Pn = np.zeros((n + 3, n + 3))  # noqa: N806
        Pn[:n, :n], Pn[n:, n:] = P, feature_prior_covariance(cat, 100.0, 100.0)
        P = Pn  # noqa: N806
        slot[cid] = (n - 6) // 3
    R_att = scn.attitude[1]  # noqa: N806

    def h(state):
        out = []
        for cid, _, _ in obs:
            k = slot[cid]
            r = R_att @ (state[6 + 3 * k : 9 + 3 * k] - state[3:6])
            out += [r[0] / r[2], r[1] / r[2]]
        return np.array(out)

    H = np.zeros((2 * len(obs), len(x)))  # noqa: N806
    for j in range(len(x)):
        xc = x.astype(complex)
        xc[j] += 1e-30j
        H[:, j] = h(xc).imag / 1e-30
    z = np.concatenate([(o[1] - [CAM.cx, CAM.cy]) / CAM.focal_px for o in obs])
    Rm = (1.0 / CAM.focal_px) ** 2 * np.eye(len(z))  # noqa: N806
    S = H @ P @ H.T + Rm  # noqa: N806
    K = P @ H.T @ np.linalg.inv(S)  # noqa: N806
    ikh = np.eye(len(x)) - K @ H
    P_ref = ikh @ P @ ikh.T + K @ Rm @ K.T  # noqa: N806
    x_ref = x + K @ (z - h(x))
    rep = ekf.update(R_att, obs)
    assert rep.accepted_ids == tuple(o[0] for o in obs)
    assert set(rep.added_ids) == {o[0] for o in new}
    y = z - h(x)
    assert rep.nis == pytest.approx(y @ np.linalg.solve(S, y), rel=1e-8)
    for i, inn in enumerate(rep.innovations):  # gate statistic: marginal 2x2 block of S
        blk = slice(2 * i, 2 * i + 2)
        assert inn.nis == pytest.approx(y[blk] @ np.linalg.solve(S[blk, blk], y[blk]), rel=1e-8)
        np.testing.assert_allclose(inn.innovation_px, y[blk] * CAM.focal_px, rtol=1e-9)
    np.testing.assert_allclose(ekf.state, x_ref, rtol=0, atol=1e-6)
    scale = np.sqrt(np.outer(np.diag(P_ref), np.diag(P_ref)))
    assert np.max(np.abs(ekf.full_covariance - P_ref) / scale) < 1e-9


# ------------------------------------------------------------------------------ behaviour


def test_error_falls_with_perfect_measurements():
    """Exact catalog, 0.001 px pixel noise, tiny IMU noise: the 170 m start error collapses.

    (The start error is kept at 100 m per axis: with 0.001 px noise the linearisation error of a
    1 km start, about 0.05 px, would dominate the measurement noise, the regime where any EKF
    becomes overconfident.)
    """
    scn = make_scenario(7, n_frames=20, catalog_sigma=0.0)
    cfg = EKFConfig(
        accel_sigma_m_s2=1e-4,
        pixel_sigma_px=1e-3,
        feature_sigma_horizontal_m=1.0,
        feature_sigma_vertical_m=1.0,
    )
    start = np.array([0.1, -0.1, 0.1, 100.0, -100.0, 100.0])
    errs, _, reports, ekf = run_filter(
        scn,
        cfg,
        perturbed_p0(0.1, 100.0),
        seed=8,
        sigma_px=1e-3,
        accel_sigma=1e-4,
        start_error=start,
    )
    assert all(len(r.rejected_ids) == 0 for r in reports)
    e0 = np.linalg.norm(start[3:])
    assert errs[0] < 0.01 * e0
    assert np.all(errs < 0.01 * e0)
    assert np.linalg.norm(ekf.velocity - scn.velocity[-1]) < 0.01
    # the same run with 1 px noise ends far less accurate: the noise level is what is tested
    noisy, _, _, _ = run_filter(
        scn,
        EKFConfig(feature_sigma_horizontal_m=1.0, feature_sigma_vertical_m=1.0),
        perturbed_p0(0.1, 100.0),
        seed=8,
        sigma_px=1.0,
        accel_sigma=1e-4,
        start_error=start,
    )
    assert np.mean(noisy) > 10 * np.mean(errs)


def test_planted_false_match_is_rejected_by_the_gate():
    scn = make_scenario(9, n_frames=6)
    rng = np.random.default_rng(10)
    errs = []
    for gate in (0.999, 1.0):
        ekf = CraterEKF(
            scn.velocity[0], scn.position[0], perturbed_p0(), CAM, EKFConfig(gate_probability=gate)
        )
        for k in range(5):
            if k:
                ekf.predict(scn.accel[k - 1], scn.dt)
            ekf.update(scn.attitude[k], measure(scn, k, 1.0, rng))
        ekf.predict(scn.accel[4], scn.dt)
        obs = measure(scn, 5, 1.0, rng)
        known = next(i for i, o in enumerate(obs) if o[0] in ekf.feature_ids)
        cid, xy, cat = obs[known]
        obs[known] = (cid, xy + [30.0, -40.0], cat)  # 50 px off
        unseen = next(i for i in range(len(scn.catalog)) if i not in ekf.feature_ids)
        xy_new, _ = project_points(
            CAM, Pose(scn.position[5], scn.attitude[5]), scn.catalog[[unseen]]
        )
        obs.append((unseen, xy_new[0] + [50.0, 0.0], scn.catalog[unseen]))  # false new crater
        rep = ekf.update(scn.attitude[5], obs)
        errs.append(np.linalg.norm(ekf.position - scn.position[5]))
        if gate < 1.0:
            assert set(rep.rejected_ids) == {cid, unseen}
            assert {i.reason for i in rep.innovations if not i.accepted} == {"gate"}
            assert rep.nis_by_id[cid] > 100 * rep.gate_threshold / 13.8
            assert unseen not in ekf.feature_ids
            assert len(rep.accepted_ids) == len(obs) - 2
        else:  # without the gate the false matches get in and pull the estimate off
            assert cid in rep.accepted_ids and unseen in ekf.feature_ids
    assert errs[1] > errs[0]


def test_covariance_stays_symmetric_positive_definite_over_many_random_updates():
    rng = np.random.default_rng(11)
    checked = 0
    for trial in range(4):
        scn = make_scenario(20 + trial, n_frames=25, per_frame=25)
        sigma_px = 10 ** rng.uniform(-3, 1)
        cfg = EKFConfig(
            pixel_sigma_px=sigma_px,
            accel_sigma_m_s2=10 ** rng.uniform(-4, 0),
            feature_sigma_horizontal_m=10 ** rng.uniform(0, 3),
            feature_sigma_vertical_m=10 ** rng.uniform(0, 3),
            gate_probability=1.0,
        )
        sx = 10 ** rng.uniform(0, 4)
        ekf = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(1.0, sx), CAM, cfg)
        for k in range(len(scn.position)):
            if k:
                ekf.predict(scn.accel[k - 1], scn.dt)
            obs = measure(scn, k, sigma_px, rng)
            keep = rng.random(len(obs)) < 0.7  # random subsets: tracks come and go
            ekf.update(scn.attitude[k], [o for o, f in zip(obs, keep, strict=True) if f])
            P = ekf.full_covariance  # noqa: N806
            assert np.array_equal(P, P.T)
            d = np.sqrt(np.diag(P))
            corr = P / np.outer(d, d)
            assert np.linalg.eigvalsh(corr).min() > 0
            np.linalg.cholesky(P)
            checked += 1
    assert checked == 100


def test_features_persist_out_of_view_and_are_updated_when_seen_again():
    scn = make_scenario(12, n_frames=6)
    rng = np.random.default_rng(13)
    ekf = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(), CAM)
    obs0 = measure(scn, 0, 1.0, rng)
    ekf.update(scn.attitude[0], obs0)
    cid = obs0[0][0]
    cov_before = ekf.feature_covariance(cid)
    for k in range(1, 4):  # not seen for three frames: stays, untouched in mean
        ekf.predict(scn.accel[k - 1], scn.dt)
        rep = ekf.update(scn.attitude[k], [o for o in measure(scn, k, 1.0, rng) if o[0] != cid])
        assert cid in ekf.feature_ids and cid not in rep.accepted_ids
    n_before = ekf.n_features
    ekf.predict(scn.accel[3], scn.dt)
    obs = [o for o in measure(scn, 4, 1.0, rng) if o[0] == cid]
    assert obs, "the crater should still be in view"
    rep = ekf.update(scn.attitude[4], obs)
    assert rep.accepted_ids == (cid,) and rep.added_ids == () and not rep.innovations[0].new
    assert ekf.n_features == n_before
    assert np.trace(ekf.feature_covariance(cid)) < np.trace(cov_before)
    assert ekf.track_lengths[cid] == 2


def test_marginalisation_after_frames_is_exact():
    scn = make_scenario(14, n_frames=4)
    rng = np.random.default_rng(15)
    cfg = EKFConfig(marginalise_after_frames=2)
    ekf = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(), CAM, cfg)
    obs0 = measure(scn, 0, 1.0, rng)
    ekf.update(scn.attitude[0], obs0)
    dropped = obs0[0][0]
    ekf.predict(scn.accel[0], scn.dt)
    rep = ekf.update(scn.attitude[1], [o for o in measure(scn, 1, 1.0, rng) if o[0] != dropped])
    assert dropped in ekf.feature_ids and rep.marginalised_ids == ()
    ekf.predict(scn.accel[1], scn.dt)
    obs2 = [o for o in measure(scn, 2, 1.0, rng) if o[0] != dropped]
    # what a filter that keeps everything would hold after the same update
    ref = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(), CAM)
    ref._x, ref._P, ref._n = ekf._x.copy(), ekf._P.copy(order="F"), ekf._n
    ref._ids, ref._index = list(ekf._ids), dict(ekf._index)
    ref._first_seen, ref._last_seen = list(ekf._first_seen), list(ekf._last_seen)
    ref._times_seen, ref._frame = list(ekf._times_seen), ekf._frame
    ref.update(scn.attitude[2], obs2)
    rep = ekf.update(scn.attitude[2], obs2)
    assert dropped in rep.marginalised_ids and dropped not in ekf.feature_ids
    keep = [ref.feature_ids.index(c) for c in ekf.feature_ids]
    idx = np.concatenate([np.arange(6)] + [6 + 3 * k + np.arange(3) for k in keep])
    np.testing.assert_array_equal(ekf.state, ref.state[idx])
    np.testing.assert_allclose(
        ekf.full_covariance, ref.full_covariance[np.ix_(idx, idx)], rtol=0, atol=0
    )


def test_max_features_marginalises_the_longest_unseen():
    scn = make_scenario(16, n_frames=3)
    rng = np.random.default_rng(17)
    ekf = CraterEKF(
        scn.velocity[0], scn.position[0], perturbed_p0(), CAM, EKFConfig(max_features=8)
    )
    obs0 = measure(scn, 0, 1.0, rng)
    assert len(obs0) > 8
    rep = ekf.update(scn.attitude[0], obs0)
    assert ekf.n_features == 8
    assert sum(i.reason == "state full" for i in rep.innovations) == len(obs0) - 8
    first = ekf.feature_ids
    ekf.predict(scn.accel[0], scn.dt)
    obs1 = [o for o in measure(scn, 1, 1.0, rng) if o[0] not in first][:3]
    rep = ekf.update(scn.attitude[1], obs1)
    assert ekf.n_features == 8 and len(rep.marginalised_ids) == 3
    assert set(rep.marginalised_ids) <= set(first)
    assert all(o[0] in ekf.feature_ids for o in obs1)


def test_crater_behind_the_camera_is_rejected_not_fused():
    scn = make_scenario(18, n_frames=1)
    ekf = CraterEKF(scn.velocity[0], scn.position[0], perturbed_p0(), CAM)
    behind = 2.0 * scn.position[0]
    rep = ekf.update(scn.attitude[0], [CraterObservation(999_999, [10.0, 10.0], behind)])
    assert rep.rejected_ids == (999_999,) and rep.innovations[0].reason == "behind camera"
    assert ekf.n_features == 0 and rep.nis == 0.0


def test_filter_is_consistent_nees_and_nis():
    """Mean NEES (6 dof) in its 99% chi-square interval at most frames; NIS averages 2."""
    from scipy.stats import chi2

    scn = make_scenario(19, n_frames=20)
    cfg = EKFConfig()
    nees_all, nis_all = [], []
    runs = 12
    for run in range(runs):
        _, nees, reports, _ = run_filter(
            scn, cfg, perturbed_p0(), seed=100 + run, sigma_px=1.0, accel_sigma=0.1
        )
        nees_all.append(nees)
        nis_all += [i.nis for r in reports for i in r.innovations if i.accepted]
    mean_nees = np.mean(nees_all, axis=0)  # per frame, over runs
    # Bar-Shalom et al. (2001), sec. 5.4: runs * mean NEES ~ chi2(6 runs) at each frame
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs
    inside = (mean_nees > lo) & (mean_nees < hi)
    assert inside.mean() >= 0.9, mean_nees
    assert 4.5 < mean_nees.mean() < 7.5
    nis_all = np.array(nis_all)
    assert 1.6 < nis_all.mean() < 2.5  # chi2(2) has mean 2
    assert np.mean(nis_all > EKFConfig().gate_threshold) < 0.01
