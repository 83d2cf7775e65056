"""Orthographic frames (render.ortho) and real-imagery loaders (render.imagery), on fixtures.

Nothing here reads /work/shared: GeoTIFFs, NAC-style label files and catalogs are generated in
``tmp_path``.
"""

import csv

import cv2
import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.crs import CRS

from lunanet import moon
from lunanet.catalog import CraterCatalog
from lunanet.errors import ConfigError, DataNotFoundError, GeometryError, ImageError
from lunanet.render.imagery import (
    TRAIN_EXCLUDED_LON_DEG,
    WAC_GSD_M,
    WAC_REGIONS,
    find_real_dir,
    frame_overlaps_excluded,
    geotiff_frames,
    nac_frames,
    raster_info,
    sample_wac_centres,
    tile_centres,
    wac_file,
    wac_tile_centres,
)
from lunanet.render.ortho import OrthoGrid, ortho_truth

MOON_LONLAT = CRS.from_proj4("+proj=longlat +R=1737400 +no_defs")


# -- helpers ---------------------------------------------------------------------------------


def _catalog(lat, lon, diameter_km):
    n = len(lat)
    return CraterCatalog(np.asarray(lat, float), np.asarray(lon, float),
                         np.asarray(diameter_km, float), np.zeros(n, np.int8),
                         np.array([""] * n))


def _fit_conic_ellipse(x, y):
    """(xc, yc, a, b, theta) of the conic through points (exact for exact ellipse points)."""
    mx, my, s = x.mean(), y.mean(), max(x.std(), y.std())
    u, v = (x - mx) / s, (y - my) / s
    d = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)
    A, B, C, D, E, F = np.linalg.svd(d)[2][-1]
    m = np.array([[A, B / 2], [B / 2, C]])
    cu, cv = np.linalg.solve(2 * m, [-D, -E])
    k = -(A * cu * cu + B * cu * cv + C * cv * cv + D * cu + E * cv + F)
    w, vec = np.linalg.eigh(m / k)
    a, b = 1 / np.sqrt(w[0]), 1 / np.sqrt(w[1])  # w[0] <= w[1]: a is the major semi-axis
    theta = np.mod(np.arctan2(vec[1, 0], vec[0, 0]), np.pi)
    return mx + s * cu, my + s * cv, s * a, s * b, theta


def _small_circle(lat_deg, lon_deg, radius_m, n=90):
    """Points (lat, lon, deg) of the rim circle of radius ``radius_m`` (arc) on the sphere."""
    c = moon.unit_vector_from_latlon(np.radians(lat_deg), np.radians(lon_deg))
    e = np.cross([0.0, 0.0, 1.0], c)
    e /= np.linalg.norm(e)
    nv = np.cross(c, e)
    rho = radius_m / moon.RADIUS_M
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    p = (np.cos(rho) * c[None, :]
         + np.sin(rho) * (np.cos(t)[:, None] * e[None, :] + np.sin(t)[:, None] * nv[None, :]))
    lat = np.degrees(np.arcsin(p[:, 2]))
    lon = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    return lat, lon, rho


def _write_lonlat(path, data, west, north, res_deg, dtype="uint8", nodata=None):
    with rasterio.open(path, "w", driver="GTiff", height=data.shape[0], width=data.shape[1],
                       count=1, dtype=dtype, crs=MOON_LONLAT, nodata=nodata,
                       transform=Affine(res_deg, 0.0, west, 0.0, -res_deg, north)) as ds:
        ds.write(data.astype(dtype), 1)


def _crater_raster(lat_c, lon_c, radius_m, west, north, res_deg, h, w):
    """A flat grey raster with one crater: dark sunward (west) half, bright east half, rim."""
    lat = north - (np.arange(h) + 0.5) * res_deg
    lon = west + (np.arange(w) + 0.5) * res_deg
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    # local metres from the crater centre
    dx = np.radians(lo - lon_c) * moon.RADIUS_M * np.cos(np.radians(lat_c))
    dy = np.radians(la - lat_c) * moon.RADIUS_M
    r = np.hypot(dx, dy) / radius_m
    img = np.full((h, w), 110.0)
    inside = r < 1.0
    img[inside & (dx < 0)] = 40.0
    img[inside & (dx >= 0)] = 180.0
    return img


# -- ortho -----------------------------------------------------------------------------------


@pytest.mark.parametrize("lat0,lon0", [(0.0, 0.0), (35.0, -120.0), (-62.5, 179.0), (89.0, 10.0)])
def test_projection_round_trip(lat0, lon0):
    grid = OrthoGrid(lat0, lon0, 256, 4000.0)
    rng = np.random.default_rng(3)
    xm = rng.uniform(-500e3, 500e3, 500)
    ym = rng.uniform(-500e3, 500e3, 500)
    lat, lon = grid.inverse(xm, ym)
    x_px, y_px, cos_c = grid.project(lat, lon)
    c = (grid.size_px - 1) / 2
    np.testing.assert_allclose((x_px - c) * grid.gsd_m, xm, atol=1e-6)  # m: 1e-9 relative
    np.testing.assert_allclose((c - y_px) * grid.gsd_m, ym, atol=1e-6)
    assert np.all(cos_c > 0)
    # And ground -> map -> ground, degrees.
    lat2, lon2 = grid.inverse((x_px - c) * grid.gsd_m, (c - y_px) * grid.gsd_m)
    np.testing.assert_allclose(lat2, lat, atol=1e-9)
    np.testing.assert_allclose(np.mod(lon2 - lon + 180, 360) - 180, 0.0, atol=1e-9)


def test_pixel_latlon_centre_and_axes():
    grid = OrthoGrid(10.0, 20.0, 65, 1000.0)
    lat, lon = grid.pixel_latlon()
    assert lat[32, 32] == pytest.approx(10.0, abs=1e-12)
    assert lon[32, 32] == pytest.approx(20.0, abs=1e-12)
    assert lat[0, 32] > lat[64, 32]  # north up
    assert lon[32, 64] > lon[32, 0]  # east right


def test_circle_on_the_sphere_projects_to_the_predicted_ellipse():
    grid = OrthoGrid(20.0, 30.0, 256, 8000.0)
    lat_c, lon_c, radius = 37.0, 52.0, 40e3
    lat, lon, rho = _small_circle(lat_c, lon_c, radius)
    x, y, cos_pts = grid.project(lat, lon)
    assert np.all(cos_pts > 0)
    xc, yc, a, b, theta = _fit_conic_ellipse(x, y)
    ell, idx = ortho_truth(grid, [lat_c], [lon_c], [radius])
    assert list(idx) == [0]
    ex, ey, ea, eb, et = ell[0]
    # Exact: the rim plane's centre R cos(rho) u projects to c + cos(rho) (x_u - c); semi-axes
    # R sin(rho) and R sin(rho) cos(c).
    cpx = (grid.size_px - 1) / 2
    assert xc == pytest.approx(cpx + np.cos(rho) * (ex - cpx), abs=1e-6)
    assert yc == pytest.approx(cpx + np.cos(rho) * (ey - cpx), abs=1e-6)
    _, _, cos_c = grid.project(np.array([lat_c]), np.array([lon_c]))
    s = moon.RADIUS_M * np.sin(rho) / grid.gsd_m
    assert a == pytest.approx(s, rel=1e-9)
    assert b == pytest.approx(s * cos_c[0], rel=1e-9)
    # ortho_truth (arc radius, surface centre) agrees to O(rho^2): far below a pixel.
    assert np.hypot(xc - ex, yc - ey) < 0.05
    assert ea == pytest.approx(a, rel=1e-3) and eb == pytest.approx(b, rel=1e-3)
    assert eb < 0.95 * ea  # the test has real foreshortening, so theta is meaningful
    d_theta = np.mod(theta - et + np.pi / 2, np.pi) - np.pi / 2
    assert abs(d_theta) < 1e-3


def test_ortho_truth_filters():
    grid = OrthoGrid(0.0, 0.0, 100, 1000.0)
    # centre inside, radius 30 px, near the edge: kept unless fully_inside
    lat = [0.0, 0.0, 0.0, 50.0]
    lon = [0.0, np.degrees(40e3 / moon.RADIUS_M), 0.0, 0.0]
    rad = [5e3, 30e3, 1e3, 5e3]  # 5 px, 30 px at the edge, 1 px (too small), far away
    ell, idx = ortho_truth(grid, lat, lon, rad, min_radius_px=1.5)
    assert list(idx) == [0, 1]
    _, idx2 = ortho_truth(grid, lat, lon, rad, fully_inside=True)
    assert list(idx2) == [0]
    with pytest.raises(ConfigError):
        ortho_truth(grid, [0.0], [0.0, 1.0], [1e3])


def test_orthogrid_rejects_bad_values():
    with pytest.raises(GeometryError):
        OrthoGrid(91.0, 0.0)
    with pytest.raises(ConfigError):
        OrthoGrid(0.0, 0.0, 4, 100.0)
    with pytest.raises(ConfigError):
        OrthoGrid(0.0, 0.0, 256, -1.0)
    with pytest.raises(GeometryError):
        OrthoGrid(0.0, 0.0, 256, 20000.0)  # wider than the visible hemisphere


# -- tilings ---------------------------------------------------------------------------------


def _footprint(grid):
    """(lat_min, lat_max, lon_min, lon_max) of the frame's outer pixel edges, deg."""
    h = 0.5 * grid.size_px * grid.gsd_m
    e = np.linspace(-h, h, 129)
    x = np.concatenate([e, e, np.full_like(e, -h), np.full_like(e, h)])
    y = np.concatenate([np.full_like(e, -h), np.full_like(e, h), e, e])
    lat, lon = grid.inverse(x, y)
    d = np.mod(lon - grid.lon0_deg + 180, 360) - 180
    return lat.min(), lat.max(), grid.lon0_deg + d.min(), grid.lon0_deg + d.max()


@pytest.mark.parametrize("split", list(WAC_REGIONS))
def test_wac_tiles_lie_inside_their_region(split):
    _, lon_min, lon_max, lat_min, lat_max = WAC_REGIONS[split]
    centres = wac_tile_centres(split)
    assert len(centres) >= 7
    assert centres == sorted(set(centres))
    for lat, lon in centres:
        la0, la1, lo0, lo1 = _footprint(OrthoGrid(lat, lon, 256, WAC_GSD_M))
        assert lat_min <= la0 and la1 <= lat_max and lon_min <= lo0 and lo1 <= lon_max
        assert abs(lat) <= 30.0 + 1e-9


def _overlaps_excluded(lo0, lo1):
    for b0, b1 in TRAIN_EXCLUDED_LON_DEG:
        for k in (-360.0, 0.0, 360.0):
            if lo0 <= b1 + k and lo1 >= b0 + k:
                return True
    return False


@pytest.mark.parametrize("stride", [64, 128])
def test_train_tiles_never_touch_the_excluded_bands(stride):
    centres = wac_tile_centres("train", stride_px=stride)
    lons = []
    for lat, lon in centres:
        _, _, lo0, lo1 = _footprint(OrthoGrid(lat, lon, 256, WAC_GSD_M))
        assert not _overlaps_excluded(lo0, lo1)
        lons.append(lo1)
    # The tiling reaches the margin of the test strip's exclusion (75 E) but stops before it.
    assert 60.0 < max(lons) <= 75.0


def test_sampled_training_frames_avoid_excluded_bands_and_test():
    for lat, lon, gsd in sample_wac_centres("train", 40, 7):
        grid = OrthoGrid(lat, lon, 256, gsd)
        assert not frame_overlaps_excluded(grid)
        _, _, lo0, lo1 = _footprint(grid)
        assert -50.0 <= lo0 and lo1 <= 75.0
    assert sample_wac_centres("val", 5, 1) == sample_wac_centres("val", 5, 1)
    with pytest.raises(ConfigError):
        sample_wac_centres("test", 1, 0)


def test_test_strip_tiling_is_the_fixed_one():
    # The fixed tiling: 7 tiles down the 80-100 E strip, one per 8 deg of latitude.
    centres = wac_tile_centres("test")
    assert len(centres) == 7
    np.testing.assert_allclose([c[0] for c in centres], np.arange(-24, 25, 8), atol=1e-9)
    np.testing.assert_allclose([c[1] for c in centres], 90.0, atol=1e-9)


def test_frame_overlaps_excluded():
    assert frame_overlaps_excluded(OrthoGrid(0.0, 72.0, 256, WAC_GSD_M))  # reaches 80 E
    assert not frame_overlaps_excluded(OrthoGrid(0.0, 40.0, 256, WAC_GSD_M))
    assert frame_overlaps_excluded(OrthoGrid(0.0, -175.0, 256, WAC_GSD_M))  # wraps to 180


def test_tile_centres_general_and_global_boxes():
    c = tile_centres((10.0, 20.0, -5.0, 5.0), gsd_m=1000.0, size_px=128, stride_px=64)
    assert len(c) > 4
    for lat, lon in c:
        la0, la1, lo0, lo1 = _footprint(OrthoGrid(lat, lon, 128, 1000.0))
        assert -5 <= la0 and la1 <= 5 and 10 <= lo0 and lo1 <= 20
    # a box given in 0..360 E works as well as -180..180
    c2 = tile_centres((190.0, 200.0, -5.0, 5.0), gsd_m=1000.0, size_px=128, stride_px=64)
    assert len(c2) == len(c)
    glob = tile_centres((-180.0, 180.0, -30.0, 30.0), gsd_m=5000.0, size_px=64, stride_px=64)
    lons = np.sort([lo for la, lo in glob if abs(la) < 1e-9])
    step = np.degrees(64 * 5000.0 / moon.RADIUS_M)
    assert len(lons) == int(360 // step)  # one turn, no duplicate at the seam
    assert np.all(np.diff(lons) == pytest.approx(step))
    with pytest.raises(ConfigError):
        tile_centres((20.0, 10.0, -5.0, 5.0), gsd_m=1000.0)


# -- data folder, WAC files ------------------------------------------------------------------


def test_find_real_dir(tmp_path, monkeypatch):
    monkeypatch.delenv("LUNANET_REAL_DIR", raising=False)
    with pytest.raises(DataNotFoundError, match="LUNANET_REAL_DIR"):
        find_real_dir()
    monkeypatch.setenv("LUNANET_REAL_DIR", str(tmp_path))
    assert find_real_dir() == tmp_path
    assert find_real_dir(tmp_path / ".") == tmp_path / "."
    with pytest.raises(DataNotFoundError, match="not a folder"):
        find_real_dir(tmp_path / "missing")
    with pytest.raises(DataNotFoundError, match="WAC val mosaic"):
        wac_file("val", tmp_path)
    with pytest.raises(ConfigError):
        wac_file("nowhere", tmp_path)


# -- NAC loader ------------------------------------------------------------------------------


def _nac_fixture(root):
    d = root / "nac_craters"
    (d / "images").mkdir(parents=True)
    rows = []
    for name, split, size in (("A_train.png", "train", 64), ("B_test.png", "test", 80),
                              ("C_test.png", "test", 80)):
        img = np.full((size, size), 120, np.uint8)
        cv2.circle(img, (30, 30), 8, 40, -1)
        cv2.imwrite(str(d / "images" / name), img)
        rows += [(name, split, 1, 30.0, 30.0, 16.0, 1), (name, split, 2, 10.5, 50.5, 7.0, 1),
                 (name, split, 3, size + 100.0, 5.0, 9.0, 0)]
    with open(d / "nac_craters.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "split", "crater_id", "x_px", "y_px", "diameter_px", "box_w_px",
                    "box_h_px", "centre_in_image"])
        for r in rows:
            w.writerow([*r[:6], r[5], r[5], r[6]])
    return root


def test_nac_frames_read_labels_and_images(tmp_path):
    root = _nac_fixture(tmp_path)
    test = nac_frames("test", root)
    assert [f.name for f in test] == ["nac-test/B_test", "nac-test/C_test"]
    f = test[0]
    assert f.image.shape == (80, 80) and f.image.dtype == np.uint8
    np.testing.assert_allclose(f.truth, [[30, 30, 8, 8, 0], [10.5, 50.5, 3.5, 3.5, 0]])
    assert list(f.catalog_id) == [1, 2]  # the out-of-image row is dropped
    assert f.gsd_m == 0.5 and f.grid is None
    assert len(nac_frames("train", root)) == 1
    with pytest.raises(ConfigError):
        nac_frames("val", root)
    with pytest.raises(DataNotFoundError):
        nac_frames("test", tmp_path / "nac_craters" / "images")


def test_nac_frames_missing_image(tmp_path):
    root = _nac_fixture(tmp_path)
    (root / "nac_craters" / "images" / "C_test.png").unlink()
    with pytest.raises(DataNotFoundError, match="C_test.png"):
        nac_frames("test", root)


# -- GeoTIFF folder loader -------------------------------------------------------------------


def test_geotiff_frames_cut_tiles_with_catalog_truth(tmp_path):
    res = 0.02  # deg/px: 606 m
    lat_c, lon_c, radius = 1.0, 11.2, 9000.0  # a 15 px crater
    h, w = 200, 300
    west, north = 10.0, 2.0
    img = _crater_raster(lat_c, lon_c, radius, west, north, res, h, w)
    folder = tmp_path / "mine"
    folder.mkdir()
    _write_lonlat(folder / "scene.tif", img, west, north, res)
    (folder / "notes.txt").write_text("not an image")
    cat = _catalog([lat_c, 30.0], [lon_c, 30.0], [2 * radius / 1e3, 10.0])
    frames = geotiff_frames(folder, catalog=cat, size_px=128, stride_px=64)
    assert len(frames) >= 2
    gsd = np.radians(res) * moon.RADIUS_M
    with_crater = [f for f in frames if len(f.truth)]
    assert with_crater
    for f in frames:
        assert f.image.shape == (128, 128) and f.image.dtype == np.uint8
        assert f.gsd_m == pytest.approx(gsd)
        assert f.name.startswith("scene/")
    checked = 0
    for f in with_crater:
        assert list(f.catalog_id) == [0]
        x, y, a, b, _ = f.truth[0]
        assert a == pytest.approx(radius / gsd, rel=1e-6)
        # The dark (west) half-disc and the bright half sit where the truth says.
        xi, yi = int(round(x)), int(round(y))
        r = int(a)
        if r + 3 <= xi < 128 - r - 3:
            assert f.image[yi, xi - r // 2] < 60 and f.image[yi, xi + r // 2] > 160
            assert abs(int(f.image[yi, xi - r - 3]) - 110) < 5
            assert abs(int(f.image[yi, xi + r + 3]) - 110) < 5
            checked += 1
    assert checked >= 1


def test_geotiff_frames_small_raster_gives_one_whole_frame(tmp_path):
    res = 0.05
    img = _crater_raster(0.0, 0.0, 10e3, -1.0, 1.0, res, 40, 40)
    folder = tmp_path / "small"
    folder.mkdir()
    _write_lonlat(folder / "tiny.TIF", img, -1.0, 1.0, res)
    frames = geotiff_frames(folder, catalog=_catalog([0.0], [0.0], [20.0]))
    assert len(frames) == 1
    f = frames[0]
    assert 30 <= f.image.shape[0] <= 40 and f.image.shape[0] == f.image.shape[1]
    np.testing.assert_allclose(f.truth[0, :2], (f.image.shape[0] - 1) / 2, atol=1e-6)


def test_geotiff_frames_stretch_16_bit(tmp_path):
    res = 0.05
    img = _crater_raster(0.0, 0.0, 10e3, -1.0, 1.0, res, 40, 40) * 100.0
    folder = tmp_path / "u16"
    folder.mkdir()
    _write_lonlat(folder / "deep.tif", img, -1.0, 1.0, res, dtype="uint16")
    f = geotiff_frames(folder, catalog=_catalog([0.0], [0.0], [20.0]))[0]
    assert f.image.dtype == np.uint8
    assert f.image.min() == 0 and f.image.max() == 255  # 4000..18000 stretched
    lo, hi = f.meta["stretch"]
    assert lo == pytest.approx(4000.0) and hi == pytest.approx(18000.0)


def test_geotiff_frames_skip_nodata_tiles(tmp_path):
    res = 0.02
    img = np.full((100, 200), 100.0)
    img[:, 100:] = 0  # nodata on the east half
    folder = tmp_path / "holes"
    folder.mkdir()
    _write_lonlat(folder / "half.tif", img, 0.0, 1.0, res, nodata=0)
    frames = geotiff_frames(folder, catalog=_catalog([0.5], [0.5], [5.0]), size_px=64,
                            stride_px=32)
    assert frames
    for f in frames:
        assert f.grid.lon0_deg < 2.0  # only tiles over the valid half
        assert (f.image == 100).all()


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_geotiff_loader_errors(tmp_path):
    cat = _catalog([0.0], [0.0], [10.0])
    with pytest.raises(DataNotFoundError, match="not found"):
        geotiff_frames(tmp_path / "nope", catalog=cat)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataNotFoundError, match="no GeoTIFF"):
        geotiff_frames(tmp_path / "empty", catalog=cat)
    bad = tmp_path / "bad"
    bad.mkdir()
    with rasterio.open(bad / "plain.tif", "w", driver="GTiff", height=32, width=32, count=1,
                       dtype="uint8") as ds:
        ds.write(np.zeros((32, 32), np.uint8), 1)
    with pytest.raises(ImageError, match="georeference"):
        geotiff_frames(bad, catalog=cat)


def test_raster_info_geographic_and_eqc(tmp_path):
    _write_lonlat(tmp_path / "g.tif", np.zeros((10, 20)), 5.0, 3.0, 0.1)
    info = raster_info(tmp_path / "g.tif")
    assert info.bounds_deg == pytest.approx((5.0, 7.0, 2.0, 3.0))
    assert info.pixel_m == pytest.approx(np.radians(0.1) * 1737400.0)
    assert (info.width, info.height, info.dtype) == (20, 10, "uint8")
    eqc = CRS.from_proj4("+proj=eqc +R=1737400 +lon_0=0 +lat_ts=0 +no_defs")
    px = 500.0
    with rasterio.open(tmp_path / "e.tif", "w", driver="GTiff", height=10, width=20, count=1,
                       dtype="uint8", crs=eqc,
                       transform=Affine(px, 0.0, 100e3, 0.0, -px, 50e3)) as ds:
        ds.write(np.zeros((10, 20), np.uint8), 1)
    info = raster_info(tmp_path / "e.tif")
    k = np.radians(1.0) * 1737400.0
    assert info.bounds_deg == pytest.approx((100e3 / k, 110e3 / k, 45e3 / k, 50e3 / k))
    assert info.pixel_m == pytest.approx(px)
