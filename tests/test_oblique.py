"""Oblique views (issue 27 item 3): the tilted camera, its conics, the foreshortening-aware
ellipse limit and the conic (shape) gate of the matcher."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lunanet import camera as cm
from lunanet import moon, orbit
from lunanet.catalog import visible_craters
from lunanet.detect.postprocess import axis_difference, probability_to_ellipses
from lunanet.errors import GeometryError
from lunanet.match import MatchConfig, match_craters, shape_difference

CAM = cm.Camera()


def _state(lat=0.2, lon=0.6, alt=100e3, heading=0.4):
    r = moon.latlon_to_vector(lat, lon, alt)
    east, north, _ = moon.enu_frame(lat, lon)
    return r, 1600.0 * (np.cos(heading) * north + np.sin(heading) * east)


def _ground_under(pose: cm.Pose, xy) -> np.ndarray:
    """MCMF points of the sphere seen at pixels ``xy`` (N, 2)."""
    rays = CAM.pixel_rays(np.asarray(xy, dtype=float)) @ pose.R
    g, hit = moon.ray_sphere(pose.position, rays, moon.RADIUS_M)
    assert np.all(hit)
    return g


def _analytic_ellipse(pose: cm.Pose, center: np.ndarray, rho: float) -> np.ndarray:
    """Independent of lunanet.camera's projection: the conic ``H^-T Q H^-1`` of the circle
    ``Q = diag(1, 1, -rho^2)`` under ``H = K R [u1 u2 c - p]`` (any orthonormal basis of the
    tangent plane; Hartley & Zisserman 2nd ed. result 2.13), turned into ``(x, y, a, b,
    theta)`` by its own eigen-decomposition."""
    up = center / np.linalg.norm(center)
    u1 = np.cross([0.3, -0.5, 0.8], up)
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(up, u1)
    f = 0.5 * CAM.width / np.tan(np.radians(CAM.fov_deg) / 2)
    k = np.array([[f, 0, (CAM.width - 1) / 2], [0, f, (CAM.height - 1) / 2], [0, 0, 1]])
    h = k @ pose.R @ np.column_stack([u1, u2, center - pose.position])
    hi = np.linalg.inv(h)
    c = hi.T @ np.diag([1.0, 1.0, -rho**2]) @ hi
    m, v = c[:2, :2], c[:2, 2]
    ctr = -np.linalg.solve(m, v)
    k0 = c[2, 2] + v @ ctr  # conic value at the centre
    w, vec = np.linalg.eigh(-m / k0)  # ascending: the major axis first
    theta = np.mod(np.arctan2(vec[1, 0], vec[0, 0]), np.pi)
    return np.array([ctr[0], ctr[1], 1 / np.sqrt(w[0]), 1 / np.sqrt(w[1]), theta])


# ------------------------------------------------------------------------------ the attitude
def test_oblique_attitude_tilts_the_boresight_and_keeps_nadir_bit_for_bit():
    r, v = _state()
    r0 = cm.nadir_attitude(r, v)
    assert np.array_equal(cm.oblique_attitude(r, v), r0)
    assert np.array_equal(cm.oblique_pose(r, v, 0.0, 70.0).R, r0)
    for tilt, az in ((30.0, 0.0), (45.0, 90.0), (12.5, -130.0)):
        rt = cm.oblique_attitude(r, v, tilt, az)
        np.testing.assert_allclose(rt @ rt.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rt) == pytest.approx(1.0)
        assert np.degrees(np.arccos(rt[2] @ r0[2])) == pytest.approx(tilt, abs=1e-9)
        d = np.cos(np.radians(az)) * r0[0] + np.sin(np.radians(az)) * r0[1]
        horiz = rt[2] - (rt[2] @ r0[2]) * r0[2]
        np.testing.assert_allclose(horiz / np.linalg.norm(horiz), d, atol=1e-9)
        # The local vertical seen from the camera, as the lost-in-space identifier is told it.
        np.testing.assert_allclose(rt @ (-r / np.linalg.norm(r)), cm.nadir_in_camera(tilt, az),
                                   atol=1e-12)


@pytest.mark.parametrize("bad", [45.5, -1.0, float("nan"), float("inf"), "30", True, None])
def test_bad_tilt_is_refused_in_one_line(bad):
    r, v = _state()
    with pytest.raises(GeometryError, match="off_nadir_deg") as exc:
        cm.oblique_attitude(r, v, bad)
    assert "\n" not in str(exc.value)


# ----------------------------------------------------------------------- the projected conic
@pytest.mark.parametrize("tilt,az", [(30.0, 0.0), (45.0, 0.0), (45.0, 60.0)])
def test_tilted_projection_of_a_known_crater_is_its_analytic_ellipse(tilt, az):
    r, v = _state()
    pose = cm.oblique_pose(r, v, tilt, az)
    pix = [(128.0, 128.0), (30.0, 40.0), (170.0, 60.0), (60.0, 230.0), (175.0, 200.0)]
    centers = _ground_under(pose, pix)
    for rho in (1500.0, 6000.0):
        got = cm.project_craters(CAM, pose, centers, np.full(len(centers), rho))
        for c, row in zip(centers, got, strict=True):
            want = _analytic_ellipse(pose, c, rho)
            np.testing.assert_allclose(row[:4], want[:4], rtol=1e-7, atol=1e-7)
            dt = (row[4] - want[4] + np.pi / 2) % np.pi - np.pi / 2
            assert abs(dt) < 1e-6 or row[2] - row[3] < 1e-6 * row[2]
            # ... and the rim circle's points, projected one by one, lie on it.
            xy, _ = cm.project_points(CAM, pose, cm.rim_points(c, rho, 90))
            e = cm.Ellipse.from_array(row)
            val = np.einsum("ni,ij,nj->n", np.column_stack([xy, np.ones(len(xy))]),
                            cm.ellipse_to_conic(e), np.column_stack([xy, np.ones(len(xy))]))
            np.testing.assert_allclose(val, 0.0, atol=1e-8)
    # Foreshortening: far from round at 45 deg, and as the view predicts for a small rim.
    small = cm.project_craters(CAM, pose, centers, np.full(len(centers), 300.0))
    view = cm.SurfaceView(CAM, pose)
    np.testing.assert_allclose(small[:, 3] / small[:, 2], view.predicted_axis_ratio(pix),
                               atol=2e-3)
    if tilt == 45.0:
        assert (small[:, 3] / small[:, 2]).min() < 0.6


def test_nadir_view_predicts_round_rims():
    r, v = _state()
    view = cm.SurfaceView(CAM, cm.nadir_pose(r, v))
    xs, ys = np.meshgrid(np.linspace(0, 255, 9), np.linspace(0, 255, 9))
    ratio = view.predicted_axis_ratio(np.column_stack([xs.ravel(), ys.ravel()]))
    assert ratio.min() > 0.93 and ratio.max() <= 1.0  # sphere curvature at the corners
    tilted = cm.SurfaceView(CAM, cm.oblique_pose(r, v, 45.0))
    assert tilted.predicted_axis_ratio([[127.5, 127.5]])[0] == pytest.approx(
        np.cos(np.radians(45.0)), abs=0.06)  # ~cos of the emission angle (plus curvature)


def test_truth_of_a_tilted_frame_lies_on_its_rendered_rims():
    """The truth ellipses of a 45-deg frame are where the rendered rim crests are (bare
    relief of the synthetic world: the geometry is exact), so the renderer and the truth
    both handle the tilt."""
    from lunanet.render import Sun
    from lunanet.render.frame import render_radiance
    from lunanet.world import default_world

    world = default_world(0)
    r, v = _state(lat=np.radians(30.0), lon=np.radians(-150.0))
    pose = cm.oblique_pose(r, v, 45.0, 0.0)
    bare = render_radiance(pose, CAM, Sun(30, 90), world=world, roughness=0.0)
    ell = bare.truth.ellipses
    x, y, a, b = ell[:, 0], ell[:, 1], ell[:, 2], ell[:, 3]
    inside = (x - 1.6 * a >= 0) & (x + 1.6 * a <= 255) & (y - 1.6 * a >= 0) & (y + 1.6 * a <= 255)
    big = np.flatnonzero((b >= 5) & inside)
    h = bare.height_m.astype(np.float32)
    rho = np.linspace(0.75, 1.25, 201)
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    ok = oblique = 0
    for i in big:
        xi, yi, ai, bi, th = ell[i]
        ex, ey = ai * rho[None] * np.cos(ang)[:, None], bi * rho[None] * np.sin(ang)[:, None]
        px = (xi + ex * np.cos(th) - ey * np.sin(th)).astype(np.float32)
        py = (yi + ex * np.sin(th) + ey * np.cos(th)).astype(np.float32)
        prof = cv2.remap(h, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        rim = np.stack([px[:, 100], py[:, 100]], 1)
        keep = np.ones(len(ang), bool)
        for j in np.flatnonzero((ell[:, 2] > 0.25 * ai) & (np.arange(len(ell)) != i)):
            # rays whose rim point is within 1.6 radii of a comparable neighbour (in its own
            # ellipse's axes) are left out: its rim and ejecta tilt the profile
            xj, yj, aj, bj, tj = ell[j]
            du, dv = rim[:, 0] - xj, rim[:, 1] - yj
            u = du * np.cos(tj) + dv * np.sin(tj)
            w = -du * np.sin(tj) + dv * np.cos(tj)
            keep &= np.hypot(u / aj, w / bj) > 1.6
        if keep.sum() < 16:
            continue
        crest = float(np.median(rho[np.argmax(prof[keep], axis=1)]))
        assert abs(crest - 1.0) * bi <= 0.75, (i, ell[i], crest)
        ok += 1
        oblique += (ai - bi) / ai > 0.15  # foreshortened beyond the paper's 15 %
    assert ok >= 3 and oblique >= 2, (ok, oblique)


# -------------------------------------------------------------- the foreshortening-aware limit
def _oblique_case():
    """A 45-deg frame and, at a place where a ground circle images with axes ~30 % apart,
    the true rim (its projected ellipse) and its view."""
    r, v = _state()
    pose = cm.oblique_pose(r, v, 45.0, 0.0)
    c = _ground_under(pose, [(128.0, 128.0)])[0]  # the image centre: b/a ~ 0.66
    true = cm.project_craters(CAM, pose, c[None], [8000.0])[0]
    return pose, true, cm.SurfaceView(CAM, pose)


def _ring_map(ellipses) -> np.ndarray:
    p = np.zeros((256, 256), np.float32)
    for x, y, a, b, t in ellipses:
        cv2.ellipse(p, ((float(x), float(y)), (float(2 * a), float(2 * b)), float(np.degrees(t))),
                    1.0, 2)
    return cv2.GaussianBlur(p, (3, 3), 0.6) / max(p.max(), 1e-9) * 0.99


def test_limit_keeps_a_true_oblique_rim_that_the_plain_rule_drops():
    pose, true, view = _oblique_case()
    assert (true[2] - true[3]) / true[2] > 0.25  # far beyond the paper's 15 %
    assert axis_difference(cm.Ellipse.from_array(true), view) < 0.01  # a circle on the ground
    prob = _ring_map([true])
    assert probability_to_ellipses(prob) == []  # the plain 15 % rule drops it
    found = probability_to_ellipses(prob, view=view)
    assert len(found) == 1
    e = found[0]
    assert np.hypot(e.x - true[0], e.y - true[1]) < 1.0
    assert e.a == pytest.approx(true[2], rel=0.05) and e.b == pytest.approx(true[3], rel=0.05)


@pytest.mark.parametrize("kind", ["crossed", "round", "too_flat"])
def test_limit_still_drops_false_ellipses(kind):
    pose, true, view = _oblique_case()
    x, y, a, b, t = true
    false = {"crossed": (x, y, a, b, t + np.pi / 2),  # foreshortened the wrong way
             "round": (x, y, np.sqrt(a * b) * 1.03, np.sqrt(a * b), 0.0),  # round in the image
             "too_flat": (x, y, a, 0.55 * b, t)}[kind]
    fe = cm.Ellipse.from_array(np.array(false))
    assert axis_difference(fe, view) > 0.15
    prob = _ring_map([false])
    assert probability_to_ellipses(prob, view=view) == []
    if kind == "round":  # the plain rule would have kept it
        assert len(probability_to_ellipses(prob)) == 1


def test_nadir_view_keeps_the_plain_rule_detections():
    r, v = _state()
    pose = cm.nadir_pose(r, v)
    rings = [(60, 70, 14, 12.5, 0.3), (180, 90, 20, 18.0, 1.2), (120, 190, 10, 9.5, 2.0),
             (200, 200, 12, 9.0, 0.0)]  # the last 25 % apart: dropped by both
    prob = _ring_map(rings)
    plain = probability_to_ellipses(prob)
    viewed = probability_to_ellipses(prob, view=cm.SurfaceView(CAM, pose))
    assert len(plain) == len(viewed) == 3
    np.testing.assert_allclose([e.as_array() for e in plain], [e.as_array() for e in viewed])


# ---------------------------------------------------------------------- conic matching
def test_shape_difference_compares_axis_ratio_and_orientation():
    d = np.array([[0, 0, 10, 7, 0.3], [5, 5, 10, 10, 0.0], [0, 0, 10, 7, 0.3 + np.pi / 2]])
    e = np.array([[1, 1, 20, 14, 0.3], [0, 0, 5, 5, 0.0]])
    got = shape_difference(d, e)
    np.testing.assert_allclose(got[:, 1], [0.3, 0.0, 0.3], atol=1e-12)  # a circle expected
    np.testing.assert_allclose(got[:2, 0], [0.0, 0.3], atol=1e-12)
    assert got[2, 0] == pytest.approx(1 - 0.49, abs=1e-12)  # crossed: 0.7 * 0.7


def test_conic_matching_of_a_tilted_frame(catalog):
    """In a 45-deg frame the matcher predicts each crater's projected (foreshortened) ellipse;
    the shape gate then refuses a round false rim of the right size at a crater's place,
    which centre and diameter alone accept."""
    r, v = orbit.circular_orbit_state(orbit.sample_initial_conditions(1))
    pose = cm.oblique_pose(r, v, 45.0, 0.0)
    idx, ell = visible_craters(catalog, CAM, pose, min_diameter_px=8.0)
    inside = (ell[:, 0] > 10) & (ell[:, 0] < 245) & (ell[:, 1] > 10) & (ell[:, 1] < 245)
    idx, ell = idx[inside], ell[inside]
    assert len(idx) >= 8
    flat = (ell[:, 2] - ell[:, 3]) / ell[:, 2]
    assert flat.max() > 0.3  # the predictions are the foreshortened conics, not circles
    k = int(np.argmax(flat))
    det = ell.copy()
    x, y, a, b, _ = ell[k]
    det[k] = (x, y, np.sqrt(a * b), np.sqrt(a * b) * 0.999, 0.0)  # a round impostor
    rng = np.random.default_rng(5)
    det[:, :2] += rng.normal(0, 0.3, (len(det), 2))
    plain = match_craters(det, catalog, CAM, pose, position_sigma_m=200.0,
                          config=MatchConfig(), seed=0)
    gated = match_craters(det, catalog, CAM, pose, position_sigma_m=200.0,
                          config=MatchConfig(max_shape_difference=0.25), seed=0)
    cat_id = int(catalog.ids[idx[k]])
    assert cat_id in set(plain.catalog_ids.tolist())  # centre + size alone take the impostor
    assert cat_id not in set(gated.catalog_ids.tolist())
    others = {int(i) for j, i in enumerate(catalog.ids[idx]) if j != k}
    assert len(others & set(gated.catalog_ids.tolist())) >= 0.8 * len(others)
    assert set(gated.catalog_ids.tolist()) <= others


# ------------------------------------------------------------------ the rectified view
def test_rectified_view_makes_oblique_rims_round_and_maps_them_back_exactly():
    from lunanet.detect.rectify import rectification, rectify_image, unrectify_ellipses

    r, v = _state()
    pose = cm.oblique_pose(r, v, 45.0, 0.0)
    view = cm.SurfaceView(CAM, pose)
    rect = rectification(view, (256, 256))
    assert rect.gsd_m == pytest.approx(
        np.linalg.norm(_ground_under(pose, [(127.5, 127.5)])[0] - pose.position) / CAM.focal_px)
    pix = [(128.0, 128.0), (90.0, 60.0), (160.0, 200.0)]
    centers = _ground_under(pose, pix)
    ell = cm.project_craters(CAM, pose, centers, np.full(3, 5000.0))
    assert ((ell[:, 2] - ell[:, 3]) / ell[:, 2]).max() > 0.25
    # The frame's ellipses seen in the rectified image: round at the centre, and within the
    # paper's 15 % elsewhere (the plane is tangent at the centre: the sphere's curvature).
    m = rect.M
    rected = cm.ellipses_from_conics(np.stack([m.T @ cm.ellipse_to_conic(e) @ m for e in ell]))
    flat = (rected[:, 2] - rected[:, 3]) / rected[:, 2]
    assert flat[0] < 0.005 and flat.max() < 0.15
    # ... and back: exactly the frame's.
    np.testing.assert_allclose(unrectify_ellipses(rected, rect)[:, :4], ell[:, :4], rtol=1e-8)
    img = np.full((256, 256), 100, np.uint8)
    warped, cover = rectify_image(img, rect)
    assert warped.shape == rect.shape and cover.any() and not cover.all()
    # A rectified rim on canvas the frame does not cover is dropped.
    iy, ix = np.argwhere(~cover)[0]
    assert len(unrectify_ellipses([[ix, iy, 6.0, 6.0, 0.0]], rect, cover)) == 0


def test_detector_rectifies_an_oblique_frame_only(monkeypatch):
    from lunanet.detect.lunanet import LunaNetDetector, _is_oblique

    r, v = _state()
    assert not _is_oblique(cm.SurfaceView(CAM, cm.nadir_pose(r, v)), (256, 256))
    assert _is_oblique(cm.SurfaceView(CAM, cm.oblique_pose(r, v, 30.0)), (256, 256))
    calls = []
    monkeypatch.setattr(LunaNetDetector, "_detect_rectified",
                        lambda self, image, view: calls.append(view) or [])
    det = LunaNetDetector.__new__(LunaNetDetector)  # no weights needed for the dispatch
    det.rectify_oblique = True
    assert det.detect(np.zeros((256, 256), np.uint8),
                      view=cm.SurfaceView(CAM, cm.oblique_pose(r, v, 30.0))) == []
    assert len(calls) == 1
