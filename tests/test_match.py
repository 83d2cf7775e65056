"""Tests of lunanet.match: prediction, gated assignment, shift vote, affine RANSAC, fallback."""

from __future__ import annotations

import numpy as np
import pytest

from lunanet import camera as cm
from lunanet import orbit
from lunanet.catalog import visible_craters
from lunanet.errors import ConfigError, GeometryError
from lunanet.match import (
    Match,
    MatchConfig,
    MatchResult,
    _gated_assignment,
    as_detection_array,
    match_craters,
    position_covariance,
    ransac_affine,
)

CAM = cm.Camera()


def _pose(seed: int) -> cm.Pose:
    r, v = orbit.circular_orbit_state(orbit.sample_initial_conditions(seed))
    return cm.nadir_pose(r, v)


def _truth(catalog, pose, min_d=8.0):
    """Exact synthetic detections: the catalog craters projected with the true pose."""
    idx, ell = visible_craters(catalog, CAM, pose, min_diameter_px=min_d)
    return idx, ell


def _horizontal(pose: cm.Pose, metres: float, angle_rad: float = 0.7) -> np.ndarray:
    """A horizontal displacement (MCMF, m) of ``metres`` at the camera's nadir."""
    x, y = pose.R[0], pose.R[1]  # image axes are horizontal for a nadir camera
    return metres * (np.cos(angle_rad) * x + np.sin(angle_rad) * y)


def _shifted(pose: cm.Pose, delta: np.ndarray) -> cm.Pose:
    return cm.Pose(pose.position + delta, pose.R)


def _ids(catalog, idx):
    return {int(i) for i in catalog.ids[idx]}


@pytest.fixture(scope="module")
def scene(catalog):
    pose = _pose(1)  # 28 catalog craters of >= 8 px, 100 km altitude
    idx, ell = _truth(catalog, pose)
    assert len(idx) >= 20
    return pose, idx, ell


# --------------------------------------------------------------------------------- correctness


def test_exact_detections_all_matched(catalog, scene):
    pose, idx, ell = scene
    res = match_craters(ell, catalog, CAM, pose, position_sigma_m=100.0)
    assert isinstance(res, MatchResult)
    assert res.method == "ransac" and not res.fallback_used
    assert res.n_matches == len(idx) == res.n_inliers
    for m in res.matches:
        assert isinstance(m, Match)
        assert m.catalog_id == int(catalog.ids[idx[m.detection_index]])
        assert m.residual_px < 0.05
        assert m.expected.x == pytest.approx(ell[m.detection_index, 0], abs=1e-6)
    # The expected list holds every truth crater, and the statistics are consistent.
    assert set(idx.tolist()) <= set(res.expected_index.tolist())
    assert res.n_candidates >= res.n_assigned >= res.n_inliers
    assert res.stats()["n_matches"] == len(idx)


def test_list_of_ellipses_and_array_agree(catalog, scene):
    pose, _, ell = scene
    a = match_craters(ell, catalog, CAM, pose, position_sigma_m=300.0)
    objs = [cm.Ellipse.from_array(r) for r in ell]
    b = match_craters(objs, catalog, CAM, pose, position_sigma_m=300.0)
    assert [(m.detection_index, m.catalog_id) for m in a.matches] == [
        (m.detection_index, m.catalog_id) for m in b.matches
    ]
    assert b.matches[0].detection is objs[b.matches[0].detection_index]


def test_noisy_detections(catalog, scene):
    pose, idx, ell = scene
    rng = np.random.default_rng(4)
    det = ell.copy()
    det[:, :2] += rng.normal(0, 1.0, (len(det), 2))
    det[:, 2:4] *= rng.normal(1, 0.05, (len(det), 1))
    det[:, 3] = np.minimum(det[:, 2], det[:, 3])
    res = match_craters(det, catalog, CAM, _shifted(pose, _horizontal(pose, 500)),
                        position_sigma_m=500.0)
    truth = catalog.ids[idx]
    wrong = [m for m in res.matches if m.catalog_id != truth[m.detection_index]]
    assert not wrong
    assert res.n_matches >= 0.9 * len(idx)


def test_injected_false_detections_rejected(catalog, scene):
    pose, idx, ell = scene
    rng = np.random.default_rng(7)
    n_true = len(ell)
    # Random false rims anywhere, sized like real ones.
    n_rand = 10
    rnd = np.column_stack([
        rng.uniform(0, 255, n_rand), rng.uniform(0, 255, n_rand),
        np.full(n_rand, 8.0), np.full(n_rand, 7.5), np.zeros(n_rand),
    ])
    # Planted wrong ones: a crater's own detection is removed and a look-alike put 7 px off
    # its expected centre (same size), where no catalog crater is.
    victims = [0, 5, 11]
    planted = ell[victims].copy()
    planted[:, 0] += 7.0
    keep = np.setdiff1d(np.arange(n_true), victims)
    det = np.concatenate([ell[keep], rnd, planted])
    res = match_craters(det, catalog, CAM, pose, position_sigma_m=200.0)
    got = {m.detection_index: m.catalog_id for m in res.matches}
    # Every kept true detection is matched to its crater ...
    for k, j in enumerate(keep):
        assert got.get(k) == int(catalog.ids[idx[j]])
    # ... and no false or planted detection is matched to anything.
    assert all(k < len(keep) for k in got)


def test_duplicate_detection_takes_no_second_crater(catalog, scene):
    pose, idx, ell = scene
    dup = ell[3].copy()
    dup[0] += 1.5  # a second, slightly worse detection of crater 3
    det = np.concatenate([ell, dup[None]])
    res = match_craters(det, catalog, CAM, pose, position_sigma_m=200.0)
    ids = res.catalog_ids
    assert len(ids) == len(set(ids.tolist())) == len(idx)
    assert 3 in res.detection_indices and len(ell) not in res.detection_indices


@pytest.mark.parametrize("error_m", [500.0, 2000.0, 5000.0])
def test_shifted_pose_right_pairs_kept(catalog, scene, error_m):
    pose, idx, ell = scene
    up = pose.position / np.linalg.norm(pose.position)
    delta = _horizontal(pose, error_m) + 0.3 * error_m * up  # mostly horizontal, some altitude
    est = _shifted(pose, delta)
    res = match_craters(ell, catalog, CAM, est, position_sigma_m=error_m)
    truth = catalog.ids[idx]
    assert res.n_matches == len(idx)
    assert all(m.catalog_id == truth[m.detection_index] for m in res.matches)
    # The voted position correction points back to the true position (m, MCMF).
    corr = res.position_shift_m
    assert np.linalg.norm(corr + delta) < 0.15 * error_m + 100.0


def test_shifted_pose_planted_pair_at_unshifted_place_rejected(catalog, scene):
    """A look-alike sits where a crater would be if the pose estimate were right.

    A matcher that ignores the common shift would accept it; the voted shift rejects it.
    """
    pose, idx, ell = scene
    delta = _horizontal(pose, 3000.0, angle_rad=0.2)
    est = _shifted(pose, delta)
    exp_idx, exp_ell = visible_craters(catalog, CAM, est, min_diameter_px=8)
    victim = int(np.flatnonzero(np.isin(idx, exp_idx))[7])
    planted = exp_ell[np.flatnonzero(exp_idx == idx[victim])[0]].copy()
    det = np.concatenate([np.delete(ell, victim, axis=0), planted[None]])
    res = match_craters(det, catalog, CAM, est, position_sigma_m=3000.0)
    got = {m.detection_index: m.catalog_id for m in res.matches}
    assert len(det) - 1 not in got  # the planted one
    kept_true = np.delete(catalog.ids[idx], victim)
    assert all(got[k] == kept_true[k] for k in got)
    assert len(got) == len(det) - 1


def test_three_consistent_pairs_use_cluster_rule(catalog, scene):
    pose, idx, ell = scene
    est = _shifted(pose, _horizontal(pose, 1500.0))
    sel = [0, 9, 17]
    res = match_craters(ell[sel], catalog, CAM, est, position_sigma_m=1500.0)
    assert res.fallback_used and res.method == "cluster"
    assert res.n_matches == 3
    assert all(m.catalog_id == catalog.ids[idx[sel[m.detection_index]]] for m in res.matches)


def test_empty_frame_and_no_catalog_craters(catalog, scene):
    pose, _, _ = scene
    for empty in ([], np.empty((0, 5)), ()):
        res = match_craters(empty, catalog, CAM, pose, position_sigma_m=500.0)
        assert res.n_matches == 0 and res.n_detections == 0 and res.method == "none"
        assert res.n_expected > 0
    bare = _pose(25)  # no catalog crater of >= 8 px below this pose
    res = match_craters([cm.Ellipse(100, 100, 10, 9, 0.0)], catalog, CAM, bare,
                        position_sigma_m=500.0, config=MatchConfig(min_diameter_px=8.0))
    assert res.n_expected == 0 and res.n_matches == 0


def test_detections_centred_outside_the_image_are_ignored(catalog, scene):
    pose, _, ell = scene
    # Catalog craters whose centre is up to 12 px outside the image, seen as detections.
    idx_m, ell_m = visible_craters(catalog, CAM, pose, min_diameter_px=8, margin_px=12)
    out = (ell_m[:, 0] < -0.5) | (ell_m[:, 0] > 255.5) | (ell_m[:, 1] < -0.5)
    out |= ell_m[:, 1] > 255.5
    assert out.sum() >= 3
    det = np.concatenate([ell, ell_m[out]])
    edge = set(range(len(ell), len(det)))
    res = match_craters(det, catalog, CAM, pose, position_sigma_m=2000.0)
    assert not edge & set(res.detection_indices.tolist())
    assert res.n_matches == len(ell)
    keep_all = match_craters(det, catalog, CAM, pose, position_sigma_m=2000.0,
                             config=MatchConfig(ignore_outside_image=False))
    assert edge & set(keep_all.detection_indices.tolist())
    ids = dict(zip(keep_all.detection_indices.tolist(), keep_all.catalog_ids.tolist(),
                   strict=True))
    want = dict(zip(range(len(ell), len(det)), catalog.ids[idx_m[out]].tolist(), strict=True))
    assert all(ids[k] == want[k] for k in edge & set(ids))


def test_one_detection(catalog, scene):
    pose, idx, ell = scene
    res = match_craters(ell[:1], catalog, CAM, pose, position_sigma_m=100.0)
    assert res.n_detections == 1 and res.fallback_used
    assert res.method == "single" and res.n_matches == 1
    assert res.matches[0].catalog_id == int(catalog.ids[idx[0]])
    # With single matches disallowed the lone pair is not accepted.
    res = match_craters(ell[:1], catalog, CAM, pose, position_sigma_m=100.0,
                        config=MatchConfig(allow_single=False))
    assert res.n_matches == 0
    # One false detection far from any crater: nothing, no error.
    res = match_craters([cm.Ellipse(3.0, 3.0, 4.0, 4.0, 0.0)], catalog, CAM, pose,
                        position_sigma_m=100.0)
    assert res.n_matches == 0


def test_diameter_gate_and_single_rule_need_agreement(catalog, scene):
    pose, idx, ell = scene
    # Perfect centre, half the diameter: not the same crater.
    half = ell[:1].copy()
    half[0, 2:4] *= 0.5
    res = match_craters(half, catalog, CAM, pose, position_sigma_m=100.0)
    assert res.n_candidates == 0 and res.n_matches == 0
    # A lone exact pair is not accepted when the pose is too uncertain to vouch for it.
    res = match_craters(ell[:1], catalog, CAM, pose, position_sigma_m=3000.0)
    assert res.n_assigned == 1 and res.n_matches == 0 and res.method == "none"


def test_deterministic(catalog, scene):
    pose, _, ell = scene
    rng = np.random.default_rng(1)
    det = np.concatenate([ell, np.column_stack([rng.uniform(0, 255, (30, 2)),
                                                np.full((30, 2), 6.0), np.zeros(30)])])
    est = _shifted(pose, _horizontal(pose, 2000.0))
    a = match_craters(det, catalog, CAM, est, position_sigma_m=2000.0, seed=3)
    b = match_craters(det, catalog, CAM, est, position_sigma_m=2000.0, seed=3)
    assert [(m.detection_index, m.catalog_id, m.residual_px) for m in a.matches] == [
        (m.detection_index, m.catalog_id, m.residual_px) for m in b.matches
    ]


def test_covariance_forms_agree(catalog, scene):
    pose, _, ell = scene
    est = _shifted(pose, _horizontal(pose, 800.0))
    r1 = match_craters(ell, catalog, CAM, est, position_sigma_m=800.0)
    r2 = match_craters(ell, catalog, CAM, est, position_sigma_m=[800.0, 800.0, 800.0])
    r3 = match_craters(ell, catalog, CAM, est, position_sigma_m=np.eye(3) * 800.0**2)
    assert r1.catalog_ids.tolist() == r2.catalog_ids.tolist() == r3.catalog_ids.tolist()
    assert r1.margin_px == pytest.approx(r3.margin_px)
    # A wider uncertainty grows the prediction margin (k sigma / GSD).
    wide = match_craters(ell, catalog, CAM, est, position_sigma_m=5000.0)
    assert wide.margin_px > r1.margin_px and wide.n_expected >= r1.n_expected


# --------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.array([[10.0, np.nan, 5, 5, 0]]), "finite"),
        (np.array([[10.0, 10, np.inf, 5, 0]]), "finite"),
        (np.zeros((3, 4)), "shape"),
        (np.zeros((2, 5, 1)), "shape"),
        (np.array([[10.0, 10, -5, 5, 0]]), "> 0"),
        ([cm.Ellipse(1, 1, 2, 2, 0), [1, 2, 3, 4, 5]], "mixes"),
        ("abc", "array"),
        (None, "None"),
    ],
)
def test_bad_detections_raise_clear_error(catalog, scene, bad, words):
    pose, _, _ = scene
    with pytest.raises(GeometryError, match=words):
        match_craters(bad, catalog, CAM, pose, position_sigma_m=100.0)


@pytest.mark.parametrize(
    "sigma, words",
    [
        (-1.0, ">= 0"),
        (float("nan"), "finite"),
        ([1.0, 2.0], "shape"),
        (np.array([[1.0, 2, 0], [0, 1, 0], [0, 0, 1]]), "symmetric"),
        (np.diag([1.0, -4.0, 1.0]), "positive semi-definite"),
        ("big", "number"),
    ],
)
def test_bad_position_sigma(catalog, scene, sigma, words):
    pose, _, ell = scene
    with pytest.raises(GeometryError, match=words):
        match_craters(ell, catalog, CAM, pose, position_sigma_m=sigma)


def test_bad_config_and_types(catalog, scene):
    pose, _, ell = scene
    with pytest.raises(ConfigError, match="gate_chi2"):
        MatchConfig(gate_chi2=-1.0)
    with pytest.raises(ConfigError, match="min_ransac_pairs"):
        MatchConfig(min_ransac_pairs=2)
    with pytest.raises(ConfigError, match="finite"):
        MatchConfig(detection_sigma_px=float("nan"))
    with pytest.raises(ConfigError, match="allow_single"):
        MatchConfig(allow_single="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown"):
        MatchConfig.from_dict({"gate": 3})
    assert MatchConfig.from_dict(MatchConfig().to_dict()) == MatchConfig()
    with pytest.raises(ConfigError, match="MatchConfig"):
        match_craters(ell, catalog, CAM, pose, position_sigma_m=1.0, config={"gate_chi2": 3})
    with pytest.raises(GeometryError, match="Pose"):
        match_craters(ell, catalog, CAM, pose.position, position_sigma_m=1.0)
    with pytest.raises(GeometryError, match="Camera"):
        match_craters(ell, catalog, None, pose, position_sigma_m=1.0)


# --------------------------------------------------------------------------------- components


def test_as_detection_array_and_covariance():
    assert as_detection_array([]).shape == (0, 5)
    assert as_detection_array(cm.Ellipse(1, 2, 3, 2, 0)).shape == (1, 5)
    assert as_detection_array([1, 2, 3, 2, 0]).shape == (1, 5)
    np.testing.assert_allclose(position_covariance(2.0), 4 * np.eye(3))
    np.testing.assert_allclose(position_covariance([1, 2, 3]), np.diag([1, 4, 9]))


def test_gated_assignment_is_global_and_gated():
    # Greedy would give row 0 column 0 (cost 1) and leave row 1 with 9 (above the gate);
    # the optimum pairs 0-1 and 1-0 (total 4 < 1 + gate).
    cost = np.array([[1.0, 2.0], [2.0, 9.0]])
    rows, cols = _gated_assignment(cost, gate=5.0)
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 1), (1, 0)]
    # A row whose every pair is above the gate stays unmatched.
    rows, cols = _gated_assignment(np.array([[1.0, 50.0], [40.0, 60.0]]), gate=5.0)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    rows, _ = _gated_assignment(np.empty((0, 3)), gate=5.0)
    assert len(rows) == 0


def _affine_data(seed: int, n: int = 25, n_out: int = 8):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 256, (n, 2))
    a = np.array([[1.01, 0.004], [-0.003, 0.995]])
    t = np.array([3.0, -2.0])
    dst = src @ a.T + t + rng.normal(0, 0.3, (n, 2))
    out = rng.choice(n, n_out, replace=False)
    dst[out] += rng.uniform(8, 30, (n_out, 2)) * rng.choice([-1, 1], (n_out, 2))
    truth = np.ones(n, bool)
    truth[out] = False
    return src, dst, truth, a, t


def test_ransac_affine_recovers_model_and_inliers():
    src, dst, truth, a, t = _affine_data(0)
    model, inl = ransac_affine(src, dst, threshold_px=2.0, max_trials=200, seed=0)
    assert np.array_equal(inl, truth)
    np.testing.assert_allclose(model[:, :2], a, atol=5e-3)
    np.testing.assert_allclose(model[:, 2], t, atol=0.5)
    # Same seed, same answer; the distortion bound rejects hypotheses far from the identity.
    m2, i2 = ransac_affine(src, dst, threshold_px=2.0, max_trials=200, seed=0)
    assert np.array_equal(i2, inl) and np.array_equal(m2, model)
    m3, i3 = ransac_affine(src, dst, threshold_px=2.0, max_distortion=0.001, seed=0)
    assert m3 is None or not np.array_equal(i3, truth)


def test_ransac_affine_agrees_with_scikit_image():
    skm = pytest.importorskip("skimage.measure")
    from skimage.transform import AffineTransform

    for seed in range(3):
        src, dst, truth, _, _ = _affine_data(seed)
        _, ours = ransac_affine(src, dst, threshold_px=2.0, max_trials=300, seed=seed)
        _, theirs = skm.ransac((src, dst), AffineTransform, min_samples=3, residual_threshold=2.0,
                               max_trials=300, rng=seed)
        assert np.array_equal(ours, theirs) and np.array_equal(ours, truth)


def test_ransac_affine_degenerate():
    model, inl = ransac_affine(np.zeros((2, 2)), np.zeros((2, 2)), threshold_px=1.0)
    assert model is None and not inl.any()
    line = np.column_stack([np.arange(6.0), np.arange(6.0)])
    model, inl = ransac_affine(line, line + 1, threshold_px=1.0)
    assert model is None and not inl.any()
    with pytest.raises(GeometryError, match="as many"):
        ransac_affine(np.zeros((4, 2)), np.zeros((3, 2)), threshold_px=1.0)


# ------------------------------------------------------------------- landmarks at their height


def test_prediction_uses_the_catalog_rim_heights(catalog):
    """Over raised terrain the rims a camera sees are where a catalog with heights predicts
    them; the catalog on the sphere predicts them smaller and displaced towards the centre."""
    pose = _pose(1)
    u = catalog.unit_vectors
    h = 3000.0 + 1500.0 * np.sin(40.0 * u[:, 0]) * np.cos(30.0 * u[:, 1])
    lifted = catalog.with_heights(h)
    idx, ell = _truth(lifted, pose)
    assert len(idx) >= 20
    res = match_craters(ell, lifted, CAM, pose, position_sigma_m=100.0)
    assert res.n_matches == len(idx)
    assert all(m.catalog_id == int(lifted.ids[idx[m.detection_index]]) for m in res.matches)
    off = np.array([m.offset_px for m in res.matches])
    np.testing.assert_allclose(off, 0.0, atol=1e-6)
    # The same detections against the sphere: the predicted rims are 2-3 % too small and
    # displaced by the parallax of 1.5-4.5 km at ~100 km range (here 0.7-4 px, 4 craters lost).
    flat = match_craters(ell, catalog, CAM, pose, position_sigma_m=100.0)
    off = np.hypot(*np.array([m.offset_px for m in flat.matches]).T)
    ratio = np.array([m.detection.radius / m.expected.radius for m in flat.matches])
    assert np.median(off) > 1.5 and np.all(ratio > 1.01)
    assert flat.n_matches < res.n_matches


# ------------------------------------------------------------------- per-crater catalog error


def test_constant_catalog_sigma_array_equals_the_config_constant(catalog, scene):
    pose, _, ell = scene
    rng = np.random.default_rng(4)
    det = ell.copy()
    det[:, :2] += rng.normal(0, 0.7, (len(det), 2))
    est = _shifted(pose, _horizontal(pose, 900.0))
    a = match_craters(det, catalog, CAM, est, position_sigma_m=900.0, seed=2)
    b = match_craters(det, catalog, CAM, est, position_sigma_m=900.0, seed=2,
                      catalog_sigma_m=np.full(len(catalog), MatchConfig().catalog_sigma_m))
    assert a.n_matches > 10
    assert [(m.detection_index, m.catalog_id, m.cost, m.residual_px) for m in a.matches] == [
        (m.detection_index, m.catalog_id, m.cost, m.residual_px) for m in b.matches]


def test_per_crater_catalog_sigma_widens_that_craters_gate(catalog, scene):
    from lunanet.match import predict_craters

    pose, idx, ell = scene
    cfg = MatchConfig(detection_sigma_px=0.3, catalog_sigma_m=0.0)
    # The crater's catalog error enters its predicted-centre noise at its own range.
    sigma = np.zeros(len(catalog))
    k = int(np.argmax(ell[:, 2]))  # the largest crater of the frame
    sigma[idx[k]] = 3000.0
    pred = predict_craters(catalog, CAM, pose, np.zeros((3, 3)), cfg, sigma)
    j = int(np.flatnonzero(pred.index == idx[k])[0])
    dist = np.linalg.norm(catalog.positions_m[idx[k]] - pose.position)
    assert pred.noise_var[j] == pytest.approx(0.3**2 + (3000.0 * CAM.focal_px / dist) ** 2)
    assert np.all(np.delete(pred.noise_var, j) == pytest.approx(0.3**2))
    # A detection 4 px off its prediction: rejected under 0.3 px noise, kept when the catalog
    # says that crater may be 3 km off.
    det = ell.copy()
    det[k, 0] += 4.0
    tight = match_craters(det, catalog, CAM, pose, position_sigma_m=0.0, config=cfg)
    wide = match_craters(det, catalog, CAM, pose, position_sigma_m=0.0, config=cfg,
                         catalog_sigma_m=sigma)
    cid = int(catalog.ids[idx[k]])
    assert cid not in tight.catalog_ids.tolist()
    assert cid in wide.catalog_ids.tolist()


@pytest.mark.parametrize(
    "sigma, words",
    [
        (np.full(3, 100.0), "one sigma"),
        ("big", "one sigma"),
        (None, None),
    ],
)
def test_bad_catalog_sigma(catalog, scene, sigma, words):
    pose, _, ell = scene
    if words is None:
        match_craters(ell, catalog, CAM, pose, position_sigma_m=1.0, catalog_sigma_m=sigma)
        return
    with pytest.raises(GeometryError, match=words):
        match_craters(ell, catalog, CAM, pose, position_sigma_m=1.0, catalog_sigma_m=sigma)


def test_negative_or_nan_catalog_sigma(catalog, scene):
    pose, _, ell = scene
    for v in (-1.0, np.nan):
        s = np.full(len(catalog), 100.0)
        s[5] = v
        with pytest.raises(GeometryError, match="finite and >= 0"):
            match_craters(ell, catalog, CAM, pose, position_sigma_m=1.0, catalog_sigma_m=s)


def test_ransac_affine_takes_one_threshold_per_pair():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 255, (12, 2))
    dst = src + [3.0, -2.0]
    dst[0, 0] += 4.0  # 4 px off the common shift
    _, inl = ransac_affine(src, dst, threshold_px=1.5)
    assert not inl[0] and inl[1:].all()
    _, inl = ransac_affine(src, dst, threshold_px=np.r_[5.0, np.full(11, 1.5)])
    assert inl.all()
    with pytest.raises(GeometryError, match="one per pair"):
        ransac_affine(src, dst, threshold_px=np.ones(3))
    with pytest.raises(GeometryError, match="positive"):
        ransac_affine(src, dst, threshold_px=0.0)
