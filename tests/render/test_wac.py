"""The wac world's frames: WAC mosaic pixels on the DEM surface, with catalog truth.

Everything here is made in ``tmp_path`` (a synthetic mosaic split in two GeoTIFFs, an
in-memory DEM, a one-crater catalog), so the tests do not need ``shared/data``."""

import numpy as np
import pytest
import rasterio

from lunanet.camera import Camera
from lunanet.catalog import CraterCatalog
from lunanet.coverage import require_covered, world_coverage, world_info
from lunanet.errors import ConfigError, DataNotFoundError, GeometryError, ImageError
from lunanet.moon import RADIUS_M
from lunanet.render import Sun, pose_over, render_frame, render_radiance
from lunanet.render.dem import Dem
from lunanet.render.mosaic import MOON_CRS_WKT, MosaicSet, mosaic_frame
from lunanet.render.wac import find_wac_dir, load_wac_mosaic
from lunanet.world import WacWorld, is_real_surface, make_world, noise_world_kind

CAM = Camera(64, 64, 70.0)
MARK = (1.0, 90.05)  # lat, lon of the marker (and of the catalog crater), deg
STEP = 0.01  # mosaic pixel, deg
HEIGHT_M = 5000.0  # the DEM: a plateau 5 km above the sphere (strong parallax)
BACKGROUND = 40.0


def _write(path, data, west, north, step=STEP, dtype="uint8"):
    with rasterio.open(
        path, "w", driver="GTiff", height=data.shape[0], width=data.shape[1], count=1,
        dtype=dtype, crs=rasterio.crs.CRS.from_wkt(MOON_CRS_WKT),
        transform=rasterio.Affine(step, 0.0, west, 0.0, -step, north),
    ) as ds:
        ds.write(data.astype(dtype), 1)


def _mosaic(folder, west=84.0, east=96.0, south=-6.0, north=6.0, seam=90.0):
    """Two uint8 GeoTIFFs meeting at ``seam`` E, a Gaussian marker (sigma 3 px) at MARK."""
    folder.mkdir(parents=True, exist_ok=True)
    lat = north - (np.arange(round((north - south) / STEP)) + 0.5) * STEP
    lon = west + (np.arange(round((east - west) / STEP)) + 0.5) * STEP
    coslat = np.cos(np.radians(MARK[0]))
    d2 = (lat[:, None] - MARK[0]) ** 2 + ((lon[None, :] - MARK[1]) * coslat) ** 2
    img = np.rint(BACKGROUND + 200.0 * np.exp(-0.5 * d2 / (3 * STEP) ** 2))
    k = round((seam - west) / STEP)
    _write(folder / "a_west.tif", img[:, :k], west, north)
    _write(folder / "b_east.tif", img[:, k:], seam, north)
    return folder


def _dem():
    return Dem.from_array(np.full((400, 600), HEIGHT_M), lat_max_deg=10.0, lon_min_deg=70.0,
                          deg_per_px=0.05)


def _world(folder):
    cat = CraterCatalog(np.array([MARK[0]]), np.array([MARK[1]]), np.array([6.0]),
                        np.ones(1, dtype=np.int8), np.array([""]))
    return WacWorld(cat, dem=_dem(), mosaic=MosaicSet(sorted(folder.glob("*.tif"))))


def _centroid(img, x, y, half=5):
    x0, y0 = int(round(x)), int(round(y))
    win = img[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1]
    w = np.clip(win - BACKGROUND - 10.0, 0.0, None)
    ys, xs = np.mgrid[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1]
    return float((w * xs).sum() / w.sum()), float((w * ys).sum() / w.sum())


def test_wac_frame_puts_the_catalog_rim_where_the_camera_model_does(tmp_path):
    world = _world(_mosaic(tmp_path / "wac"))
    pose = pose_over(MARK[0] - 0.7, MARK[1] - 0.4, 60.0)  # marker ~20 px off the centre
    rad = render_radiance(pose, CAM, Sun(30.0, 270.0), world=world)
    assert rad.radiance.shape == (64, 64) and np.all(np.isfinite(rad.radiance))
    assert len(rad.truth) == 1 and rad.truth.catalog_id[0] == 0
    x, y = rad.truth.ellipses[0, :2]
    cx, cy = _centroid(rad.radiance * 255.0, x, y)
    assert np.hypot(cx - x, cy - y) <= 0.5, (cx, cy, x, y)
    # The rim circle sits at the DEM height; on the sphere the truth would be > 1 px away.
    assert np.linalg.norm(rad.truth.center_m[0]) == pytest.approx(RADIUS_M + HEIGHT_M, abs=1.0)
    sphere = mosaic_frame(world.mosaic, pose, CAM)
    sx, sy = _centroid(sphere.values, x, y)
    assert np.hypot(sx - x, sy - y) > 1.0  # rays onto the sphere miss by the parallax
    # Background pixels: the mosaic's own grey level (DN / 255), no seam gap at 90 E.
    assert np.median(rad.radiance) * 255.0 == pytest.approx(BACKGROUND, abs=0.5)
    # The sensor applies the experiment's brightness to the real pixels.
    dark = render_frame(pose, CAM, Sun(30.0, 270.0), 0.7, seed=3, world=world).image
    bright = render_frame(pose, CAM, Sun(30.0, 270.0), 1.3, seed=3, world=world).image
    assert np.median(dark) == pytest.approx(0.7 * BACKGROUND, abs=1.5)
    assert np.median(bright) == pytest.approx(1.3 * BACKGROUND, abs=1.5)


def test_wac_frame_off_the_mosaic_is_refused_not_filled(tmp_path):
    world = _world(_mosaic(tmp_path / "wac"))
    pose = pose_over(0.0, 95.8, 60.0)  # the footprint reaches past the east edge (96 E)
    with pytest.raises(GeometryError, match="outside the WAC mosaic"):
        render_radiance(pose, CAM, Sun(30.0, 270.0), world=world)
    with pytest.raises(ConfigError, match="WAC mosaic .* does not cover"):
        require_covered(world, pose, CAM)
    require_covered(world, pose_over(0.0, 90.0, 60.0), CAM)  # inside: no error
    # The world's coverage is the mosaic's and the DEM's together.
    lat0, lat1, lon0, lon1 = zip(*world_coverage(world), strict=True)
    assert min(lon0) == pytest.approx(84.0) and max(lon1) == pytest.approx(96.0)
    assert min(lat0) == pytest.approx(-6.0) and max(lat1) == pytest.approx(6.0)
    info = world_info(world)
    assert info["world"] == "wac" and "terrain" in info and len(info["imagery"]["files"]) == 2


def test_mosaic_set_refuses_files_on_other_grids(tmp_path):
    _write(tmp_path / "a.tif", np.zeros((10, 10)), 0.0, 10.0, step=0.01)
    _write(tmp_path / "b.tif", np.zeros((10, 10)), 0.1, 10.0, step=0.02)
    with pytest.raises(ImageError, match="not on the pixel grid"):
        MosaicSet([tmp_path / "a.tif", tmp_path / "b.tif"])
    _write(tmp_path / "c.tif", np.zeros((10, 10)), 0.105, 10.0, step=0.01)  # half a pixel off
    with pytest.raises(ImageError, match="not on the pixel grid"):
        MosaicSet([tmp_path / "a.tif", tmp_path / "c.tif"])


def test_the_mosaic_is_found_like_the_dem(tmp_path, monkeypatch):
    folder = _mosaic(tmp_path / "wac")
    monkeypatch.delenv("LUNANET_WAC_DIR", raising=False)
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(DataNotFoundError, match="--wac-dir.*LUNANET_WAC_DIR.*user cache"):
        find_wac_dir()
    with pytest.raises(DataNotFoundError, match="does not exist"):
        find_wac_dir(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataNotFoundError, match="holds no .tif"):
        find_wac_dir(tmp_path / "empty")
    assert find_wac_dir(folder) == (folder, "explicit path")
    monkeypatch.setenv("LUNANET_WAC_DIR", str(folder))
    assert find_wac_dir() == (folder, "LUNANET_WAC_DIR")
    assert load_wac_mosaic().files == tuple(str(p) for p in sorted(folder.glob("*.tif")))
    monkeypatch.delenv("LUNANET_WAC_DIR")
    cache = tmp_path / "cache" / "wac"
    _mosaic(cache)
    assert find_wac_dir() == (cache, "user cache")
    # make_world names a missing mosaic before anything else.
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache2"))
    with pytest.raises(DataNotFoundError, match="WAC mosaic not found"):
        make_world("wac", dem=_dem())
    w = make_world("wac", dem=_dem(), wac_dir=folder)
    assert w.kind == "wac" and len(w.mosaic.files) == 2


def test_world_kinds_and_their_noise_tables():
    assert is_real_surface("real") and is_real_surface("wac") and not is_real_surface("synthetic")
    assert noise_world_kind("wac") == "wac"  # its own figures (issue 30 item 4)
    assert noise_world_kind("real") == "real" and noise_world_kind("synthetic") == "synthetic"
