"""Negative evidence: cluttered frames of craters that are in no catalog are refused."""

from __future__ import annotations

import numpy as np
import pytest
from identify_frames import frame_detections, make_catalog, nadir_pose_at

from lunanet import camera as cm
from lunanet.errors import ConfigError
from lunanet.identify import (
    IdentifyConfig,
    clutter_extra,
    identify_craters,
    load_index,
    prominent_needed,
)

CAMERA = cm.Camera()


@pytest.fixture(scope="module")
def dense_index(tmp_path_factory):
    # ~3 craters >= 5 km per deg^2: 60-80 rims per 100 km frame, the clutter where chance
    # agreements of a wrong pose reach the single-frame threshold.
    return load_index(make_catalog(7, n=2500), cache_dir=tmp_path_factory.mktemp("dense"))


def _places(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-10, 10), rng.uniform(24, 44), rng.uniform(-3, 3)) for _ in range(n)]


def test_cluttered_frame_of_uncatalogued_craters_refused(dense_index) -> None:
    other = make_catalog(99, n=2500)  # the same region and density, other craters
    old = IdentifyConfig(clutter_step_detections=0, min_prominent_fraction=0.0)  # before
    accepted_without = 0
    for k, (lat, lon, hd) in enumerate(_places(8, 0)):
        pose = nadir_pose_at(lat, lon, 100e3, hd)
        det, _ = frame_detections(other, CAMERA, pose, seed=k)
        assert len(det) >= 40
        ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R,
                                 index=dense_index)
        assert ident.refused, (k, ident.n_verified, ident.runner_up_verified)
        assert ident.position_m is None and ident.n_identified == 0
        accepted_without += not identify_craters(det, CAMERA, altitude_m=100e3,
                                                 attitude=pose.R, index=dense_index,
                                                 config=old).refused
    # The frames are hard: agreement counting alone accepts wrong poses on some of them.
    assert accepted_without >= 1


def test_cluttered_frame_of_catalogued_craters_identified(dense_index) -> None:
    cat = dense_index.catalog
    rng = np.random.default_rng(3)
    for k, (lat, lon, hd) in enumerate(_places(3, 1)):
        pose = nadir_pose_at(lat, lon, 100e3, hd)
        det, ids = frame_detections(cat, CAMERA, pose, seed=k)
        # The detector misses a third of the rims and adds uncatalogued ones.
        keep = rng.uniform(size=len(det)) > 0.33
        fake = np.column_stack([rng.uniform(5, 251, (20, 2)), rng.uniform(3, 12, (20, 1)),
                                np.zeros((20, 1)), np.zeros((20, 1))])
        fake[:, 3] = 0.9 * fake[:, 2]
        ident = identify_craters(np.vstack([det[keep], fake]), CAMERA, altitude_m=100e3,
                                 attitude=pose.R, index=dense_index)
        assert not ident.refused, ident.reason
        assert np.linalg.norm(ident.position_m - pose.position) < 1000.0
        truth = ids[keep]
        got = dict(zip(ident.detection_indices.tolist(), ident.catalog_ids.tolist(),
                       strict=True))
        right = sum(k2 < len(truth) and truth[k2] == v for k2, v in got.items())
        assert right >= 0.9 * len(got)


def test_prominent_rule() -> None:
    cfg = IdentifyConfig(min_prominent_fraction=0.4)
    assert prominent_needed(0, cfg) == 0
    assert prominent_needed(20, cfg) > 4  # 4 of 20 (a wrong pose seen in clutter) refuses
    assert prominent_needed(3, cfg) <= 1  # 1 of 3 (a right pose, a weak detector) accepts
    weak = IdentifyConfig(min_prominent_fraction=0.2)
    assert prominent_needed(16, weak) >= 1  # 0 of 16 refuses
    assert prominent_needed(8, weak) <= 1  # 1 of 8 (a right pose, real terrain) accepts
    assert prominent_needed(20, IdentifyConfig()) == 0  # off by default
    with pytest.raises(ConfigError):
        IdentifyConfig(min_prominent_fraction=1.5)
    with pytest.raises(ConfigError):
        IdentifyConfig(prominent_misses_allowed=-1)


def test_clutter_rule() -> None:
    cfg = IdentifyConfig()
    assert clutter_extra(10, cfg) == clutter_extra(20, cfg) == 0
    assert clutter_extra(32, cfg) == 2  # 4 agreeing among 32 detections (a wrong pose) refuses
    assert clutter_extra(53, cfg) == 6
    assert clutter_extra(53, IdentifyConfig(clutter_step_detections=0)) == 0
    with pytest.raises(ConfigError):
        IdentifyConfig(clutter_step_detections=-1)
