"""Post-processing: drawn rings of known centre and radius come back to 1 px; rules hold."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lunanet.camera import Ellipse
from lunanet.detect.postprocess import (
    PostprocessConfig,
    fit_ellipse,
    merge_duplicates,
    probability_to_ellipses,
)
from lunanet.errors import ConfigError, ImageError


def ellipse_points(x, y, a, b, t, n=400):
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    px = x + a * np.cos(s) * np.cos(t) - b * np.sin(s) * np.sin(t)
    py = y + a * np.cos(s) * np.sin(t) + b * np.sin(s) * np.cos(t)
    return np.stack([px, py], axis=-1)


def prob_map(rings, shape=(256, 256), *, width=2, peak=0.97, seed=0):
    """A rim-probability map: anti-aliased rings at ``peak`` over a noisy 0-0.05 floor."""
    img = np.zeros(shape, np.float32)
    for r in rings:
        pts = np.round(ellipse_points(*r) * 16).astype(np.int32)
        cv2.polylines(img, [pts], True, 1.0, thickness=width, lineType=cv2.LINE_AA, shift=4)
    rng = np.random.default_rng(seed)
    return np.clip(peak * img + 0.05 * rng.random(shape), 0, 1).astype(np.float32)


RINGS = [  # (x, y, a, b, theta): circles and mildly elliptic rims, small to large
    (60.3, 70.7, 20.0, 19.0, 0.3),
    (180.0, 60.0, 8.0, 8.0, 0.0),
    (128.4, 180.2, 40.0, 36.0, 1.2),
    (205.6, 200.1, 5.0, 5.0, 0.0),
    (30.0, 220.0, 12.0, 11.0, 2.5),
]


def _nearest(found, ring):
    d = [np.hypot(e.x - ring[0], e.y - ring[1]) for e in found]
    return found[int(np.argmin(d))], float(min(d))


def test_drawn_rings_are_recovered_to_one_pixel() -> None:
    found = probability_to_ellipses(prob_map(RINGS))
    assert len(found) == len(RINGS)
    for ring in RINGS:
        e, dist = _nearest(found, ring)
        assert dist <= 1.0
        assert abs(e.a - ring[2]) <= 1.0 and abs(e.b - ring[3]) <= 1.0
        assert abs(e.radius - np.sqrt(ring[2] * ring[3])) <= 1.0


def test_orientation_follows_the_image_convention() -> None:
    # theta from +x towards +y (down), in [0, pi)
    ring = (100.0, 90.0, 30.0, 27.0, 0.6)
    (e,) = probability_to_ellipses(prob_map([ring], (200, 200), seed=1))
    assert abs(e.theta - 0.6) < 0.1
    fit, res = fit_ellipse(ellipse_points(50, 40, 20, 10, 2.0))
    assert abs(fit.theta - 2.0) < 1e-3 and abs(fit.a - 20) < 1e-3 and abs(fit.b - 10) < 1e-3
    assert res < 1e-3


def test_eccentric_ellipses_are_rejected_by_the_15_percent_rule() -> None:
    ring = (100.0, 100.0, 30.0, 21.0, 0.4)  # axes differ by 30 %
    p = prob_map([ring], (200, 200))
    assert probability_to_ellipses(p) == []
    loose = probability_to_ellipses(p, PostprocessConfig(max_axis_difference=0.35))
    assert len(loose) == 1 and abs(loose[0].b - 21.0) <= 1.0


def test_threshold_is_applied() -> None:
    p = prob_map([(64.0, 64.0, 15.0, 15.0, 0.0)], (128, 128), peak=0.8)
    assert probability_to_ellipses(p) == []  # paper threshold 0.9: nothing above it
    assert len(probability_to_ellipses(p, PostprocessConfig(threshold=0.5))) == 1


def test_small_rings_are_dropped() -> None:
    p = prob_map([(64.0, 64.0, 4.0, 4.0, 0.0)], (128, 128), width=1)
    assert len(probability_to_ellipses(p, PostprocessConfig(min_radius_px=3.0))) == 1
    assert probability_to_ellipses(p, PostprocessConfig(min_radius_px=5.0)) == []


def test_touching_rims_are_both_found() -> None:
    rings = [(80.0, 100.0, 25.0, 25.0, 0.0), (130.0, 100.0, 25.0, 25.0, 0.0)]
    found = probability_to_ellipses(prob_map(rings, (200, 220)))
    assert len(found) == 2
    for ring in rings:
        e, dist = _nearest(found, ring)
        assert dist <= 1.0 and abs(e.radius - 25.0) <= 1.0


def test_a_broken_arc_still_fits_its_circle() -> None:
    ring = (100.0, 100.0, 30.0, 30.0, 0.0)
    p = prob_map([ring], (200, 200))
    p[:, :100] = 0.02  # only the right half of the rim survives
    (e,) = probability_to_ellipses(p)
    assert np.hypot(e.x - 100, e.y - 100) <= 1.5 and abs(e.radius - 30) <= 1.5


@pytest.mark.parametrize("thinning", ["erode", "none"])
def test_other_thinning_modes_find_a_thick_ring(thinning: str) -> None:
    ring = (100.0, 100.0, 30.0, 30.0, 0.0)
    found = probability_to_ellipses(prob_map([ring], (200, 200), width=4),
                                    PostprocessConfig(thinning=thinning))
    assert len(found) == 1 and abs(found[0].radius - 30) <= 1.5


def test_empty_and_blank_maps_give_nothing() -> None:
    assert probability_to_ellipses(np.zeros((64, 64), np.float32)) == []
    noise = np.random.default_rng(0).random((64, 64)).astype(np.float32) * 0.89
    assert probability_to_ellipses(noise) == []


def test_merge_duplicates_keeps_one_per_crater() -> None:
    e1 = Ellipse(50.0, 50.0, 10.0, 9.5, 0.0)
    e2 = Ellipse(50.5, 50.2, 10.4, 10.0, 0.1)  # same crater, other contour
    e3 = Ellipse(50.0, 50.0, 20.0, 19.0, 0.0)  # concentric but twice as large: another crater
    e4 = Ellipse(90.0, 50.0, 10.0, 10.0, 0.0)
    out = merge_duplicates([e1, e2, e3, e4], [1, 3, 1, 1])
    assert len(out) == 3
    merged = out[0]  # heaviest group first
    assert abs(merged.x - (50 * 1 + 50.5 * 3) / 4) < 1e-9
    assert merge_duplicates([]) == []
    with pytest.raises(ConfigError):
        merge_duplicates([e1, e2], [1.0])


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 0), np.float32), np.zeros((8, 8, 3), np.float32), np.zeros((8, 8), np.uint8),
     np.full((8, 8), np.nan, np.float32)],
)
def test_bad_maps_are_image_errors(bad: np.ndarray) -> None:
    with pytest.raises(ImageError):
        probability_to_ellipses(bad)


@pytest.mark.parametrize(
    "kwargs",
    [{"threshold": 1.0}, {"threshold": 0.0}, {"thinning": "blur"}, {"min_points": 4},
     {"max_axis_difference": 1.0}, {"min_radius_px": 5.0, "max_radius_px": 4.0},
     {"max_residual_px": 0.0}, {"erode_iterations": -1}],
)
def test_bad_config_is_rejected(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        PostprocessConfig(**kwargs)


def test_fit_ellipse_needs_five_points() -> None:
    assert fit_ellipse(np.zeros((4, 2))) is None


# --- Rims traced from crater floors and from skeleton arcs (beyond the paper's contours) ---


def _found(found, ring, tol=1.0):
    """Whether some detection has the ring's centre and mean radius to ``tol`` px."""
    r = np.sqrt(ring[2] * ring[3])
    return any(np.hypot(e.x - ring[0], e.y - ring[1]) <= tol and abs(e.radius - r) <= tol
               for e in found)


def test_overlapping_thick_rims_are_traced_to_half_a_pixel() -> None:
    # Thick, overlapping bands: the skeleton's cycles are pulled off the rims where they meet;
    # rays from each floor find the band midpoints.
    rings = [(80.0, 100.0, 14.0, 14.0, 0.0), (106.0, 100.0, 12.0, 12.0, 0.0),
             (95.0, 120.0, 8.0, 8.0, 0.0)]
    p = prob_map(rings, (200, 200), width=4)
    found = probability_to_ellipses(p)
    assert len(found) == 3 and all(_found(found, r, tol=0.5) for r in rings)


def test_small_thick_ring_passes_the_eccentricity_rule() -> None:
    ring = (40.3, 41.6, 4.6, 4.6, 0.0)
    found = probability_to_ellipses(prob_map([ring], (80, 80), width=3))
    assert len(found) == 1 and _found(found, ring, tol=0.6)


def test_small_craters_inside_a_floor_do_not_hide_the_big_rim() -> None:
    big = (100.0, 100.0, 30.0, 30.0, 0.0)
    inner = [(95.0, 92.0, 5.0, 5.0, 0.0), (108.0, 106.0, 6.0, 6.0, 0.0),
             (100.0, 100.0, 5.5, 5.5, 0.0)]
    found = probability_to_ellipses(prob_map([big, *inner], (200, 200), width=3))
    assert all(_found(found, r) for r in [big, *inner])


def test_a_big_rim_broken_by_gaps_is_found_from_its_arcs() -> None:
    ring = (100.0, 100.0, 32.0, 31.0, 0.4)
    p = prob_map([ring], (200, 200), width=3)
    yy, xx = np.mgrid[0:200, 0:200]
    ang = np.arctan2(yy - 100.0, xx - 100.0)
    for lo in (0.3, 2.4, 4.4):  # three gaps of 0.5 rad (30% of the rim missing in all)
        gap = (np.mod(ang - lo, 2 * np.pi) < 0.5) & (np.hypot(yy - 100, xx - 100) > 20)
        p[gap] = 0.02
    floor_only = PostprocessConfig(arc_fit=False, hole_close_px=())
    assert not _found(probability_to_ellipses(p, floor_only), ring)
    assert _found(probability_to_ellipses(p), ring)


def test_floor_and_arc_steps_add_no_false_rims_on_blobs_and_lines() -> None:
    p = np.full((200, 200), 0.02, np.float32)
    cv2.line(p, (10, 20), (190, 160), 0.97, 3)
    cv2.line(p, (10, 180), (190, 30), 0.97, 3)  # crossing lines
    tri = np.array([[40, 170], [160, 170], [100, 66]], np.int32)
    cv2.polylines(p, [tri], True, 0.97, 3)  # a triangular "floor"
    cv2.circle(p, (50, 60), 6, 0.97, -1)  # filled blob
    assert probability_to_ellipses(p) == []


def test_batched_fit_equals_the_opencv_fit() -> None:
    from lunanet.detect.postprocess import fit_ellipses_batched

    rng = np.random.default_rng(3)
    k, n = 30, 40
    sets = [ellipse_points(*rng.uniform(20, 200, 2), a, a * rng.uniform(0.6, 1.0),
                           rng.uniform(0, np.pi), n=n) for a in rng.uniform(4, 40, k)]
    pts = np.stack(sets) + rng.normal(0, 0.3, (k, n, 2))
    mask = rng.random((k, n)) > 0.3
    mask[0, 4:] = False  # 4 points: no fit
    ell, res = fit_ellipses_batched(pts, mask)
    assert np.all(np.isnan(ell[0])) and np.isnan(res[0])
    for i in range(1, k):
        e, r = fit_ellipse(pts[i, mask[i]])
        np.testing.assert_allclose(ell[i, :4], e.as_array()[:4], atol=1e-4)
        assert abs(np.angle(np.exp(2j * (ell[i, 4] - e.theta)))) < 1e-4
        assert abs(res[i] - r) < 1e-4


@pytest.mark.parametrize(
    "kwargs",
    [{"hole_extra_thresholds": (1.2,)}, {"hole_rays": 4}, {"hole_min_valid": 0.0},
     {"hole_max_band_px": 0.0}, {"hole_close_px": (0,)}, {"hole_close_px": (1.5,)},
     {"arc_min_length_px": 2}, {"arc_max_candidates": 0}, {"arc_min_radius_px": -1.0}],
)
def test_bad_floor_and_arc_config_is_rejected(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        PostprocessConfig(**kwargs)


def test_maps_with_thousands_of_floors_are_sampled_in_chunks() -> None:
    # 1,600 small rings: more rays than one OpenCV remap call may take (32,767 rows).
    rings = [(8.0 + 16 * i, 8.0 + 16 * j, 4.5, 4.5, 0.0) for i in range(40) for j in range(40)]
    found = probability_to_ellipses(prob_map(rings, (640, 640), width=2))
    assert len(found) >= 0.95 * len(rings)
