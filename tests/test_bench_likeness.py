"""Helpers of benchmarks/bench_likeness.py that need no data: sun model, fine camera, places."""

from __future__ import annotations

import numpy as np
import pytest
from benchmarks import bench_likeness as bl  # noqa: E402

from lunanet.errors import GeometryError  # noqa: E402
from lunanet.render import pose_over  # noqa: E402
from lunanet.render.photometry import sun_vector  # noqa: E402


def test_wac_sun_comes_from_the_west_towards_the_equator():
    assert bl.wac_sun(0.0, 16.0).azimuth_deg == pytest.approx(270.0)
    north, south = bl.wac_sun(20.0, 12.0), bl.wac_sun(-20.0, 12.0)
    assert north.azimuth_deg == pytest.approx(265.6, abs=0.1)  # south-west
    assert south.azimuth_deg == pytest.approx(360.0 - 85.6, abs=0.1)  # north-west
    assert north.elevation_deg == 12.0


@pytest.mark.parametrize("lat", [-30.0, 0.0, 25.0])
def test_wac_sun_lies_on_the_equatorial_plane(lat):
    from lunanet import moon

    sun = bl.wac_sun(lat, 15.0)
    ground = moon.latlon_to_vector(np.radians(lat), np.radians(40.0), 0.0) / moon.RADIUS_M
    s = sun_vector(sun, ground)
    assert abs(s[2]) < 1e-12  # declination 0: no z component in the Moon-fixed frame


def test_wac_sun_refuses_an_elevation_out_of_reach():
    with pytest.raises(GeometryError):
        bl.wac_sun(60.0, 40.0)


def test_fine_camera_pixels_sit_on_the_coarse_crop_centres():
    cam = bl.fine_camera()
    assert cam.width == bl.FINE * bl.CROP_PX + 1
    assert cam.focal_px == pytest.approx(bl.FINE * bl.CAMERA.focal_px)
    pose = pose_over(10.0, 20.0, bl.ALT_KM)
    # Points along the rays of coarse crop pixels, projected into the fine camera.
    j = np.array([0, 37, bl.CROP_PX - 1], dtype=float)
    off = (bl.CAMERA.width - bl.CROP_PX) // 2
    xy_coarse = np.stack([j + off, j[::-1] + off], axis=-1)
    rays = bl.CAMERA.pixel_rays(xy_coarse) @ pose.R
    pts = pose.position + rays * 3.0e5
    uv = ((pts - pose.position) @ pose.R.T) @ cam.K.T  # pinhole projection, fine camera
    uv = uv[:, :2] / uv[:, 2:]
    expect = bl.FINE * np.stack([j, j[::-1]], axis=-1) + bl.FINE // 2
    np.testing.assert_allclose(uv, expect, atol=1e-6)


def test_downsample_point_and_area():
    n = bl.FINE * 8 + 1
    img = np.arange(n * n, dtype=float).reshape(n, n)
    pt = bl.downsample(img, how="point")
    assert pt.shape == (8, 8)
    assert pt[0, 0] == img[bl.FINE // 2, bl.FINE // 2]
    assert pt[1, 2] == img[bl.FINE + bl.FINE // 2, 2 * bl.FINE + bl.FINE // 2]
    ar = bl.downsample(img, how="area")
    assert ar[0, 0] == pytest.approx(img[: bl.FINE, : bl.FINE].mean())
    with pytest.raises(ValueError):
        bl.downsample(img, how="bicubic")


def test_places_stay_off_the_test_strip_and_refused_there():
    assert len(bl.PLACES) >= 12
    for split, lat, lon in bl.PLACES:
        assert split in ("train", "val")
        bl.check_place(split, lat, lon)  # raises if a footprint touches 75-105 E or 150-180 E
    with pytest.raises(GeometryError):
        bl.check_place("train", 0.0, 70.0)  # footprint reaches past 75 E
    with pytest.raises(GeometryError):
        bl.check_place("test", 0.0, 90.0)


def test_central_crop():
    img = np.arange(256 * 256).reshape(256, 256)
    c = bl.central(img)
    assert c.shape == (bl.CROP_PX, bl.CROP_PX)
    assert c[0, 0] == img[64, 64]
