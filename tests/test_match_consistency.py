"""Tests of the matcher's consistency test of accepted pairs (``MatchConfig.accept_chi2``).

The case it exists for (issue 15, measured with LunaNet in ``benchmarks/bench_false_matches.py``):
the right crater found with a rim ~20 % too large and its centre moved by a good part of the
radius (a merged or partial rim). The wide gate, the assignment and RANSAC accepted it; the
consistency test drops it, and keeps correct pairs, also when every rim of the frame is a few
percent smaller than the catalog's (a detector's common size bias); its one-sided part
(``MatchConfig.min_size_ratio``) drops a rim much smaller than the catalog's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lunanet import camera as cm
from lunanet import orbit
from lunanet.catalog import visible_craters
from lunanet.errors import ConfigError
from lunanet.match import MatchConfig, match_craters

CAM = cm.Camera()
# LunaNet's measured figures in the synthetic world (measured_noise.json): centre 0.23 px,
# diameter 9.6 %; the landmark error grows with the radius, sqrt(164^2 + (0.063 R)^2) m.
LUNANET_LIKE = MatchConfig(detection_sigma_px=0.23, diameter_sigma_frac=0.096)
OFF = dataclasses.replace(LUNANET_LIKE, accept_chi2=0.0, min_size_ratio=0.0)


def _pose(seed: int) -> cm.Pose:
    r, v = orbit.circular_orbit_state(orbit.sample_initial_conditions(seed))
    return cm.nadir_pose(r, v)


@pytest.fixture(scope="module")
def scene(catalog):
    pose = _pose(1)
    idx, ell = visible_craters(catalog, CAM, pose, min_diameter_px=8.0)
    inside = (ell[:, 0] > 5) & (ell[:, 0] < CAM.width - 5) & (ell[:, 1] > 5) & (
        ell[:, 1] < CAM.height - 5)
    idx, ell = idx[inside], ell[inside]
    assert len(idx) >= 15
    sigma = np.sqrt(164.0**2 + (0.063 * catalog.radii_m) ** 2)
    return pose, idx, ell, sigma


def _run(catalog, pose, det, sigma, cfg, *, position_sigma_m=300.0):
    est = cm.Pose(pose.position + np.array([150.0, -100.0, 50.0]), pose.R)
    return match_craters(det, catalog, CAM, est, position_sigma_m=position_sigma_m,
                         config=cfg, catalog_sigma_m=sigma, seed=0)


def _sloppy(ell: np.ndarray, k: int) -> np.ndarray:
    """Detection ``k`` replaced by a rim 20 % larger than the catalog's, its centre moved by
    r / 5 from the catalog's (like LunaNet's rims of catalog crater 20510 along training
    trajectory 1004, renders of 99db8eb: r 8.5 px, +15-22 %, centre 2.2-2.5 px from the true
    rim's, a false match under the loop's detector metric)."""
    det = ell.copy()
    r = float(np.sqrt(det[k, 2] * det[k, 3]))
    det[k, 0] += 0.2 * r * np.cos(0.4)
    det[k, 1] += 0.2 * r * np.sin(0.4)
    det[k, 2:4] *= 1.2
    return det


def test_default_turns_the_test_on():
    assert MatchConfig().accept_chi2 > 0 and 0 < MatchConfig().min_size_ratio < 1


def test_sloppy_rim_accepted_before_is_dropped(catalog, scene):
    pose, idx, ell, sigma = scene
    k = int(np.argmin(np.abs(np.sqrt(ell[:, 2] * ell[:, 3]) - 10.0)))  # a rim of r ~ 10 px
    det = _sloppy(ell, k)
    off = _run(catalog, pose, det, sigma, OFF)
    on = _run(catalog, pose, det, sigma, LUNANET_LIKE)
    # Without the test the sloppy rim is accepted as crater idx[k] ...
    assert k in off.detection_indices.tolist()
    assert off.n_inconsistent == 0
    # ... the consistency test drops it and only it.
    assert k not in on.detection_indices.tolist()
    assert on.n_inconsistent == 1 and on.stats()["n_inconsistent"] == 1
    assert on.n_matches == off.n_matches - 1
    for m in on.matches:
        assert m.catalog_id == int(catalog.ids[idx[m.detection_index]])


@pytest.mark.parametrize("r_px", [4.5, 6.0, 10.0])
def test_rim_much_smaller_than_the_catalog_is_dropped(catalog, scene, r_px):
    # The commonest LunaNet false match (training trajectories and the Monte Carlo's alike):
    # the right place, a rim 30 % smaller than the catalog's (an inner edge), the centre
    # within a pixel. The Gaussian test lets the small ones through (1 px diameter floor);
    # the one-sided size test does not.
    pose, idx, ell, sigma = scene
    k = int(np.argmin(np.abs(np.sqrt(ell[:, 2] * ell[:, 3]) - r_px)))
    det = ell.copy()
    det[k, 2:4] *= 0.7
    det[k, 0] += 0.5
    off = _run(catalog, pose, det, sigma, OFF)
    on = _run(catalog, pose, det, sigma, LUNANET_LIKE)
    assert k in off.detection_indices.tolist()
    assert k not in on.detection_indices.tolist()
    assert on.n_inconsistent == 1 and on.n_matches == off.n_matches - 1
    # 20 % smaller (inside the detector's measured spread) is kept.
    det[k, 2:4] *= 0.8 / 0.7
    assert k in _run(catalog, pose, det, sigma, LUNANET_LIKE).detection_indices.tolist()


def test_correct_detections_are_kept(catalog, scene):
    pose, idx, ell, sigma = scene
    rng = np.random.default_rng(7)
    det = ell.copy()
    det[:, :2] += rng.normal(0.0, 0.23, (len(det), 2))
    det[:, 2:4] *= (1.0 + rng.normal(0.0, 0.03, len(det)))[:, None]
    res = _run(catalog, pose, det, sigma, LUNANET_LIKE)
    assert res.n_inconsistent == 0
    assert res.n_matches == len(idx)
    assert {m.catalog_id for m in res.matches} == {int(i) for i in catalog.ids[idx]}


def test_a_common_size_bias_is_no_inconsistency(catalog, scene):
    # Every rim 12 % inside the catalog's (more than LunaNet's measured -4.7 %): the frame's
    # median ratio absorbs it, no pair is dropped.
    pose, idx, ell, sigma = scene
    det = ell.copy()
    det[:, 2:4] *= 0.88
    res = _run(catalog, pose, det, sigma, LUNANET_LIKE)
    assert res.n_inconsistent == 0 and res.n_matches == len(idx)


def test_the_test_can_be_turned_off_and_is_validated(catalog, scene):
    assert MatchConfig(accept_chi2=0.0).accept_chi2 == 0.0
    pose, idx, ell, sigma = scene
    det = _sloppy(ell, 0)
    det[1, 2:4] *= 0.6
    assert _run(catalog, pose, det, sigma, OFF).n_inconsistent == 0
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="min_size_ratio"):
            MatchConfig(min_size_ratio=bad)
    with pytest.raises(ConfigError, match="accept_chi2"):
        MatchConfig(accept_chi2=-1.0)
    with pytest.raises(ConfigError, match="accept_chi2"):
        MatchConfig(accept_chi2=float("inf"))
