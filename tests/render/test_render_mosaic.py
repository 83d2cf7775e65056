import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.crs import CRS

from lunanet.camera import Camera
from lunanet.errors import DataNotFoundError, ImageError
from lunanet.render import pose_over
from lunanet.render.mosaic import mosaic_frame

CAM = Camera(64, 64, 70.0)


def from_origin(west, north, xres, yres):
    return Affine(xres, 0.0, west, 0.0, -yres, north)
MOON_LONLAT = CRS.from_proj4("+proj=longlat +R=1737400 +no_defs")


def _field(lat_deg, lon_deg):
    """A smooth test pattern (periodic in longitude)."""
    return 100.0 + 2.0 * lat_deg + 30.0 * np.sin(np.radians(lon_deg))


def _write(path, data, crs, transform, nodata=None):
    with rasterio.open(
        path, "w", driver="GTiff", height=data.shape[0], width=data.shape[1], count=1,
        dtype="float32", crs=crs, transform=transform, nodata=nodata,
    ) as ds:
        ds.write(data.astype(np.float32), 1)


def _global_lonlat(tmp_path, res_deg=0.5):
    h, w = int(180 / res_deg), int(360 / res_deg)
    lat = 90.0 - (np.arange(h) + 0.5) * res_deg
    lon = -180.0 + (np.arange(w) + 0.5) * res_deg
    data = _field(lat[:, None], lon[None, :])
    path = tmp_path / "global.tif"
    _write(path, data, MOON_LONLAT, from_origin(-180.0, 90.0, res_deg, res_deg))
    return path


def test_geographic_global_mosaic_resamples_to_ground_points(tmp_path):
    path = _global_lonlat(tmp_path)
    pose = pose_over(-20.0, 10.0, 100.0)
    mf = mosaic_frame(path, pose, CAM)
    assert mf.values.shape == (64, 64) and mf.valid.all()
    expect = _field(mf.lat_deg, mf.lon_deg)
    # Bilinear interpolation of a smooth field: error far below the field's variation.
    np.testing.assert_allclose(mf.values, expect, atol=0.05)
    # A windowed read: only a few raster rows and columns around the footprint.
    r0, c0, hh, ww = mf.window
    assert hh < 20 and ww < 20


def test_global_mosaic_across_the_antimeridian(tmp_path):
    path = _global_lonlat(tmp_path)
    mf = mosaic_frame(path, pose_over(5.0, 179.9, 100.0), CAM)
    assert mf.valid.all()
    assert mf.lon_deg.min() < -179 and mf.lon_deg.max() > 179  # the footprint straddles
    np.testing.assert_allclose(mf.values, _field(mf.lat_deg, mf.lon_deg), atol=0.05)
    assert mf.window[3] < 20


def test_eqc_regional_dem(tmp_path):
    r = 1737400.0
    res = 500.0  # m per pixel
    lat_ts = 0.0
    crs = CRS.from_proj4(f"+proj=eqc +lat_ts={lat_ts} +lon_0=0 +R={r} +units=m +no_defs")
    k = np.radians(1.0) * r
    x0, y0 = 5.0 * k, 5.0 * k  # upper-left corner at lon 5, lat 5
    h, w = 400, 400
    xs = x0 + (np.arange(w) + 0.5) * res
    ys = y0 - (np.arange(h) + 0.5) * res
    lon = xs / k
    lat = ys / k
    data = _field(lat[:, None], lon[None, :])
    path = tmp_path / "dem.tif"
    _write(path, data, crs, from_origin(x0, y0, res, res), nodata=-9999.0)
    mf = mosaic_frame(path, pose_over(0.5, 8.0, 60.0), CAM)
    assert mf.valid.mean() > 0.99
    np.testing.assert_allclose(
        mf.values[mf.valid], _field(mf.lat_deg, mf.lon_deg)[mf.valid], atol=0.01
    )
    # Outside the raster: nothing valid, fill value.
    out = mosaic_frame(path, pose_over(40.0, 8.0, 60.0), CAM, fill=-1.0)
    assert not out.valid.any() and np.all(out.values == -1.0)


def test_nodata_is_not_valid(tmp_path):
    data = np.full((90, 180), 5.0, dtype=np.float32)
    data[40:50, 85:95] = -9999.0
    path = tmp_path / "holes.tif"
    _write(path, data, MOON_LONLAT, from_origin(-180.0, 90.0, 2.0, 2.0), nodata=-9999.0)
    mf = mosaic_frame(path, pose_over(0.0, 0.0, 100.0), Camera(32, 32, 70.0))
    assert not mf.valid.any()
    mf2 = mosaic_frame(path, pose_over(30.0, 60.0, 100.0), Camera(32, 32, 70.0))
    assert mf2.valid.all() and np.allclose(mf2.values, 5.0)


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_not_georeferenced_is_refused(tmp_path):
    path = tmp_path / "plain.tif"
    with rasterio.open(
        path, "w", driver="GTiff", height=16, width=16, count=1, dtype="uint8"
    ) as ds:
        ds.write(np.zeros((16, 16), np.uint8), 1)
    with pytest.raises(ImageError, match="no georeference"):
        mosaic_frame(path, pose_over(0.0, 0.0, 100.0), CAM)


def test_other_projection_is_refused(tmp_path):
    path = tmp_path / "polar.tif"
    crs = CRS.from_proj4("+proj=stere +lat_0=-90 +lon_0=0 +R=1737400 +units=m +no_defs")
    _write(path, np.zeros((16, 16)), crs, from_origin(-8000.0, 8000.0, 1000.0, 1000.0))
    with pytest.raises(ImageError, match="simple cylindrical"):
        mosaic_frame(path, pose_over(-89.0, 0.0, 100.0), CAM)


def test_missing_file_and_bad_band(tmp_path):
    with pytest.raises(DataNotFoundError):
        mosaic_frame(tmp_path / "nope.tif", pose_over(0.0, 0.0, 100.0), CAM)
    path = _global_lonlat(tmp_path, res_deg=2.0)
    with pytest.raises(ImageError, match="band"):
        mosaic_frame(path, pose_over(0.0, 0.0, 100.0), CAM, band=2)
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff")
    with pytest.raises(ImageError, match="readable"):
        mosaic_frame(junk, pose_over(0.0, 0.0, 100.0), CAM)


@pytest.mark.parametrize("crs_text", ["EPSG:4326", "+proj=eqc +R=6371000 +units=m +no_defs"])
def test_earth_datum_is_refused(tmp_path, crs_text):
    """A mosaic whose lunar CRS was lost (re-tagged WGS84, or eqc on an Earth sphere) would be
    read on the wrong sphere: refused with the re-tag hint, not resampled."""
    path = tmp_path / "earth.tif"
    crs = CRS.from_user_input(crs_text)
    if crs.is_geographic:
        transform = from_origin(-180.0, 90.0, 2.0, 2.0)
        data = np.zeros((90, 180))
    else:
        transform = from_origin(-2.0e7, 1.0e7, 2.0e5, 2.0e5)
        data = np.zeros((100, 200))
    _write(path, data, crs, transform)
    with pytest.raises(ImageError, match="lunar sphere"):
        mosaic_frame(path, pose_over(0.0, 0.0, 100.0), CAM)
