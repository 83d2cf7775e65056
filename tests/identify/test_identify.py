"""Lost-in-space identification on frames made from a small synthetic catalog."""

from __future__ import annotations

import numpy as np
import pytest
from identify_frames import frame_detections, make_catalog, nadir_pose_at

from lunanet import camera as cm
from lunanet.errors import ConfigError, GeometryError
from lunanet.identify import (
    Identification,
    IdentifyConfig,
    confidence_from_support,
    identify_craters,
    load_index,
)

CAMERA = cm.Camera()


def _frame(catalog, lat, lon, heading, seed, alt_m=100e3):
    pose = nadir_pose_at(lat, lon, alt_m, heading)
    det, ids = frame_detections(catalog, CAMERA, pose, seed=seed)
    return pose, det, ids


@pytest.mark.parametrize("place", [(0.0, 34.0, 0.3), (-6.0, 27.0, 2.0), (7.5, 41.0, -1.2)])
def test_known_craters_identified_with_no_prior(small_catalog, small_index, place) -> None:
    pose, det, ids = _frame(small_catalog, *place, seed=1)
    assert len(det) >= 6
    # Spurious detections that are in no catalog.
    rng = np.random.default_rng(5)
    spurious = np.column_stack([rng.uniform(10, 246, (6, 2)), np.full(6, 6.0), np.full(6, 5.0),
                                np.zeros(6)])
    all_det = np.vstack([det, spurious])
    ident = identify_craters(all_det, CAMERA, altitude_m=101.5e3, attitude=pose.R,
                             index=small_index)
    assert isinstance(ident, Identification)
    assert not ident.refused, ident.reason
    truth = dict(enumerate(ids.tolist()))
    got = dict(zip(ident.detection_indices.tolist(), ident.catalog_ids.tolist(), strict=True))
    assert all(truth.get(k) == v for k, v in got.items())  # no spurious one identified
    assert len(got) >= 0.8 * len(det)
    assert np.linalg.norm(ident.position_m - pose.position) < 500.0
    sig = np.sqrt(np.diag(ident.position_cov_m2))
    assert np.all(sig > 0) and np.all(sig < 2000.0)
    assert 0.5 < ident.confidence <= 1.0
    d = ident.to_dict()
    assert d["refused"] is False and len(d["identified"]) == ident.n_identified
    assert {"x", "y", "catalog_id"} <= set(d["identified"][0])
    assert len(d["position_m"]) == 3


def test_unknown_rotation_about_the_boresight_recovered(small_catalog, small_index) -> None:
    pose, det, ids = _frame(small_catalog, 2.0, 30.0, 2.4, seed=2)
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=None, index=small_index)
    assert not ident.refused, ident.reason
    assert not ident.attitude_known
    assert np.linalg.norm(ident.position_m - pose.position) < 1000.0
    # The recovered attitude is the true one to a fraction of a degree.
    r_err = ident.attitude @ pose.R.T
    angle = np.degrees(np.arccos(np.clip((np.trace(r_err) - 1) / 2, -1, 1)))
    assert angle < 0.5
    truth = dict(enumerate(ids.tolist()))
    assert all(truth[k] == v for k, v in zip(ident.detection_indices.tolist(),
                                             ident.catalog_ids.tolist(), strict=True))


def test_frame_of_craters_not_in_the_catalog_is_refused(small_catalog, small_index) -> None:
    other = make_catalog(99)  # same region, other craters
    for k, place in enumerate([(0.0, 34.0, 0.3), (-6.0, 27.0, 2.0), (7.5, 41.0, -1.2)]):
        pose, det, _ = _frame(other, *place, seed=k)
        assert len(det) >= 6
        ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R,
                                 index=small_index)
        assert ident.refused, (ident.n_verified, ident.runner_up_verified)
        assert ident.position_m is None and ident.n_identified == 0
        assert ident.confidence == 0.0 and ident.reason


def test_prior_limits_the_search(small_catalog, small_index) -> None:
    pose, det, ids = _frame(small_catalog, 0.0, 34.0, 0.3, seed=3)
    far = pose.position + np.array([0.0, 300e3, 0.0])
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R, index=small_index,
                             prior_position_m=far, prior_sigma_m=5e3)
    assert ident.refused  # the truth is 60 sigma away from the prior
    ok = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R, index=small_index,
                          prior_position_m=pose.position + 3e3, prior_sigma_m=5e3)
    assert not ok.refused


def test_too_few_detections_refused(small_index) -> None:
    ident = identify_craters(np.array([[100, 100, 5, 5, 0], [50, 60, 4, 4, 0]]), CAMERA,
                             altitude_m=100e3, attitude=np.eye(3), index=small_index)
    assert ident.refused and "usable" in ident.reason
    empty = identify_craters([], CAMERA, altitude_m=100e3, index=small_index)
    assert empty.refused


def test_bad_input_raises(small_catalog, small_index) -> None:
    det = np.array([[100, 100, 5, 5, 0]] * 5, dtype=float)
    with pytest.raises(GeometryError):
        identify_craters(np.ones((3, 4)), CAMERA, altitude_m=100e3, index=small_index)
    with pytest.raises(GeometryError):
        identify_craters(det, CAMERA, altitude_m=-5.0, index=small_index)
    with pytest.raises(GeometryError):
        identify_craters(det, CAMERA, altitude_m=float("nan"), index=small_index)
    with pytest.raises(GeometryError):
        identify_craters(det, CAMERA, altitude_m=100e3, attitude=np.ones((3, 3)),
                         index=small_index)
    with pytest.raises(GeometryError):
        identify_craters(det, "camera", altitude_m=100e3, index=small_index)  # type: ignore
    with pytest.raises(GeometryError):
        identify_craters(det, CAMERA, altitude_m=100e3, index=small_index,
                         prior_position_m=[2e6, 0, 0])
    with pytest.raises(ConfigError):
        identify_craters(det, CAMERA, altitude_m=100e3, index=small_index,
                         config=IdentifyConfig(min_verified=2))
    with pytest.raises(ConfigError):
        identify_craters(det, CAMERA, altitude_m=100e3, index=small_index,
                         catalog=make_catalog(8, n=50))
    with pytest.raises(ConfigError):
        identify_craters(det, CAMERA, altitude_m=100e3, index="index")  # type: ignore


def test_catalog_without_index_loads_one(small_catalog, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path))
    pose, det, _ = _frame(small_catalog, -6.0, 27.0, 2.0, seed=4)
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R,
                             catalog=small_catalog)
    assert not ident.refused
    assert list((tmp_path / "identify").glob("pairs-*.npz"))
    assert load_index(small_catalog, cache_dir=tmp_path / "identify").source in (
        "cache", "built and cached")


def test_confidence_rule() -> None:
    assert confidence_from_support(3, 0, 4) == 0.0
    assert confidence_from_support(6, 6, 4) == 0.0
    assert confidence_from_support(10, 2, 4) > confidence_from_support(6, 2, 4) > 0.5


def test_off_nadir_camera_position_comes_from_the_craters(small_catalog, small_index) -> None:
    # 3 deg off nadir: the boresight meets the ground 5 km from the sub-camera point; the
    # identified position must be the camera's, not the point under the boresight.
    base = nadir_pose_at(-3.0, 31.0, 100e3, 0.7)
    ang = np.radians(3.0)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(ang), -np.sin(ang)],
                     [0.0, np.sin(ang), np.cos(ang)]])
    pose = cm.Pose(base.position, tilt @ base.R)
    det, ids = frame_detections(small_catalog, CAMERA, pose, seed=6)
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R, index=small_index)
    assert not ident.refused, ident.reason
    assert np.linalg.norm(ident.position_m - pose.position) < 500.0
    under_boresight = -pose.R[2] * np.linalg.norm(pose.position)
    assert np.linalg.norm(under_boresight - pose.position) > 4000.0


def test_a_dense_map_is_identified_on_its_altitude_band(small_catalog, tmp_path, monkeypatch):
    from lunanet.catalog import CraterCatalog
    from lunanet.identify import band_catalog

    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path))
    # The small catalog (5-60 km) with 6000 craters of 1-4 km among its rows: a dense map.
    rng = np.random.default_rng(3)
    n = 6000
    lat = np.degrees(np.arcsin(rng.uniform(*np.sin(np.radians([-14.0, 14.0])), n)))
    small = CraterCatalog(lat, rng.uniform(20.0, 48.0, n), rng.uniform(1.0, 4.0, n),
                          np.full(n, 2, np.int8), np.array([""] * n))
    order = rng.permutation(len(small_catalog) + n)
    dense = CraterCatalog(
        *(np.concatenate([getattr(small_catalog, k), getattr(small, k)])[order]
          for k in ("lat_deg", "lon_deg", "diameter_km", "source", "tag")))
    band, rows = band_catalog(dense, CAMERA.focal_px, 100e3)
    assert len(band) == len(small_catalog)  # 64-128 km band: rims of 4.9 km and more
    assert np.all(dense.diameter_km[rows] >= 5.0)
    assert band_catalog(dense, CAMERA.focal_px, 100e3)[0] is band  # memoised
    assert band_catalog(small_catalog, CAMERA.focal_px, 100e3) == (small_catalog, None)
    # Lower down the band keeps smaller craters; a pair budget cuts the smallest.
    low, _ = band_catalog(dense, CAMERA.focal_px, 20e3)
    assert len(low) > len(band)
    capped, _ = band_catalog(dense, CAMERA.focal_px, 20e3, max_pairs=20_000)
    assert len(capped) < len(low) and capped.diameter_km.min() >= low.diameter_km.min()
    # A frame of the dense map: its ids are the dense catalog's, and right.
    pose = nadir_pose_at(-6.0, 27.0, 100e3, 2.0)
    det, ids = frame_detections(dense, CAMERA, pose, seed=2)
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R, catalog=dense)
    assert not ident.refused, ident.reason
    truth = dict(enumerate(ids.tolist()))
    got = dict(zip(ident.detection_indices.tolist(), ident.catalog_ids.tolist(), strict=True))
    assert got and all(truth[k] == v for k, v in got.items())
    assert ident.stats["band_craters"] == len(band)
    assert np.linalg.norm(ident.position_m - pose.position) < 500.0


@pytest.mark.parametrize("tilt", [30.0, 45.0])
@pytest.mark.parametrize("place", [(0.0, 34.0, 0.3), (7.5, 41.0, -1.2)])
def test_lost_in_space_with_a_known_oblique_attitude(small_catalog, small_index, tilt, place):
    # Issue 27: the star tracker gives the attitude of a camera tilted 30-45 deg off nadir, and
    # the pointing law the local vertical in the camera frame (nadir_cam): the detections are
    # cast onto the sphere along it, and the position comes out.
    base = nadir_pose_at(*place[:2], 100e3, place[2])
    pose = cm.Pose(base.position, cm.oblique_attitude(base.position, base.R[0], tilt, 30.0))
    det, ids = frame_detections(small_catalog, CAMERA, pose, seed=1)
    down = cm.nadir_in_camera(tilt, 30.0)
    np.testing.assert_allclose(pose.R @ (-pose.position / np.linalg.norm(pose.position)), down,
                               atol=1e-12)
    ident = identify_craters(det, CAMERA, altitude_m=100e3, attitude=pose.R, index=small_index,
                             nadir_cam=down)
    assert not ident.refused, ident.reason
    assert np.linalg.norm(ident.position_m - pose.position) < 500.0
    truth = dict(enumerate(ids.tolist()))
    got = [(int(q), int(c)) for q, c in zip(ident.detection_indices, ident.catalog_ids,
                                            strict=True)]
    assert got and all(truth[q] == c for q, c in got)


def test_nadir_cam_is_checked(small_index) -> None:
    det = np.array([[100.0, 100.0, 10.0, 9.0, 0.0]] * 3)
    for bad in ([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [1.0, 2.0], "down"):
        with pytest.raises(GeometryError, match="nadir_cam"):
            identify_craters(det, CAMERA, altitude_m=100e3, attitude=np.eye(3),
                             index=small_index, nadir_cam=bad)
