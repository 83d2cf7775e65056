import functools
import gzip
import hashlib
import http.server
import shutil
import threading

import numpy as np
import pytest

from lunanet import camera as cm
from lunanet import moon
from lunanet.catalog import (
    CATALOG_FILES,
    SHIPPED_DIR,
    find_catalog_file,
    load_catalog,
    locate_catalog_file,
    read_head2010,
    read_povilaitis2018,
    visible_craters,
)
from lunanet.catalog import data as catalog_data
from lunanet.errors import CatalogError, DataNotFoundError


@pytest.fixture
def no_shipped_copy(tmp_path, monkeypatch):
    """As if the package had been installed without its data (so the fetch is reached)."""
    monkeypatch.setattr(catalog_data, "SHIPPED_DIR", tmp_path / "no-shipped-copy")


def test_counts_and_quirks(catalog, data_dir):
    assert catalog.count("head2010") == 5185
    assert catalog.count("povilaitis2018") == 19335
    assert len(catalog) == 24520
    head = read_head2010(data_dir / "HeadCraters.csv")
    assert (data_dir / "HeadCraters.csv").read_bytes().count(b"\n") == 0  # CR-only file
    assert len(head) == 5185 and head.diameter_km.min() >= 20 and head.diameter_km.max() == 2050
    lroc = read_povilaitis2018(data_dir / "LROCCraters.csv")
    tags, counts = np.unique(lroc.tag, return_counts=True)
    tag_count = dict(zip(tags, counts, strict=True))
    assert tag_count["standard"] == 14914
    # 4,413 plain '?' plus one whose quoted field spans a line break ('"\n?"').
    assert tag_count["?"] == 4414
    assert {">", "/", "??", "s?"} <= set(tags)
    assert np.all((lroc.diameter_km >= 5) & (lroc.diameter_km <= 20))
    assert np.all(np.abs(lroc.lat_deg) <= 60)
    assert np.all(np.abs(catalog.lon_deg) <= 180)
    np.testing.assert_allclose(np.linalg.norm(catalog.unit_vectors, axis=1), 1.0)
    # First Head row as distributed: -177.9496497, -48.6039219, 76.8884964
    assert (head.lon_deg[0], head.lat_deg[0], head.diameter_km[0]) == (
        -177.9496497,
        -48.6039219,
        76.8884964,
    )


def test_kdtree_query_matches_brute_force(catalog):
    d = moon.unit_vector_from_latlon(0.2, -0.4)
    idx = np.sort(catalog.query_cone(d, np.radians(3.0)))
    ang = np.arccos(np.clip(catalog.unit_vectors @ d, -1, 1))
    np.testing.assert_array_equal(idx, np.flatnonzero(ang <= np.radians(3.0)))


def _pose(lat, lon, alt=100e3):
    r = moon.latlon_to_vector(np.radians(lat), np.radians(lon), alt)
    enu = moon.enu_frame(np.radians(lat), np.radians(lon))
    return cm.nadir_pose(r, 1600.0 * enu[0])


def test_visible_craters_against_brute_force(catalog):
    cam = cm.Camera()
    for lat, lon in [(0.0, 0.0), (20.0, -30.0), (-45.0, 120.0), (10.0, 179.9)]:
        pose = _pose(lat, lon)
        idx, ell = visible_craters(catalog, cam, pose, min_diameter_px=4.0)
        allell = cm.project_craters(cam, pose, catalog.positions_m, catalog.radii_m)
        facing = (
            np.einsum("ij,ij->i", pose.position - catalog.positions_m, catalog.unit_vectors) > 0
        )
        with np.errstate(invalid="ignore"):
            ok = facing & (2 * allell[:, 2] >= 4.0)
            ok &= (allell[:, 0] >= -0.5) & (allell[:, 0] <= 255.5)
            ok &= (allell[:, 1] >= -0.5) & (allell[:, 1] <= 255.5)
        np.testing.assert_array_equal(np.sort(idx), np.flatnonzero(ok))
        np.testing.assert_allclose(ell, allell[idx])


def test_visible_craters_size_limits(catalog):
    cam = cm.Camera()
    pose = _pose(5.0, 10.0)
    idx_all, ell_all = visible_craters(catalog, cam, pose, min_diameter_px=2.0)
    idx, ell = visible_craters(catalog, cam, pose, min_diameter_px=12.0, max_diameter_px=60.0)
    assert set(idx) <= set(idx_all)
    assert np.all((2 * ell[:, 2] >= 12) & (2 * ell[:, 2] <= 60))
    idx_in, ell_in = visible_craters(catalog, cam, pose, min_diameter_px=2.0, fully_inside=True)
    assert np.all(ell_in[:, 0] - ell_in[:, 2] >= -0.5) and np.all(
        ell_in[:, 0] + ell_in[:, 2] <= 255.5
    )
    assert len(idx_all) > 0


def test_far_side_and_limb_not_visible(catalog):
    cam = cm.Camera(fov_deg=120)
    pose = _pose(0.0, 0.0, alt=3000e3)
    idx, _ = visible_craters(catalog, cam, pose, min_diameter_px=0.5)
    assert len(idx) > 0
    assert np.all(catalog.unit_vectors[idx] @ (pose.position / np.linalg.norm(pose.position)) > 0)


def _copy(data_dir, tmp_path):
    for name in CATALOG_FILES:
        shutil.copy(data_dir / name, tmp_path / name)


def test_wrong_checksum(data_dir, tmp_path):
    _copy(data_dir, tmp_path)
    p = tmp_path / "LROCCraters.csv"
    p.write_bytes(p.read_bytes().replace(b"standard", b"standarD", 1))
    with pytest.raises(CatalogError, match="SHA-256"):
        load_catalog(tmp_path)


def test_truncated_csv(data_dir, tmp_path):
    raw = (data_dir / "LROCCraters.csv").read_bytes()
    p = tmp_path / "LROCCraters.csv"
    p.write_bytes(raw[: len(raw) // 2 - 7])
    with pytest.raises(CatalogError, match=r"line \d+: expected 6 fields"):
        read_povilaitis2018(p)
    with pytest.raises(CatalogError, match="SHA-256"):
        find_catalog_file("LROCCraters.csv", tmp_path)


def test_non_numeric_row(tmp_path):
    p = tmp_path / "HeadCraters.csv"
    p.write_bytes(b"Lon,Lat,Diam_km\r10.0,20.0,30.0\r11.0,abc,40.0\r")
    with pytest.raises(CatalogError, match=r"line 3: column 'Lat' must be a number, got 'abc'"):
        read_head2010(p)
    p.write_bytes(b"Lon,Lat,Diam_km\r10.0,95.0,30.0\r")
    with pytest.raises(CatalogError, match="latitude must be in"):
        read_head2010(p)
    p.write_bytes(b"Lon,Diam_km\r10.0,30.0\r")
    with pytest.raises(CatalogError, match="missing column 'Lat'"):
        read_head2010(p)
    p.write_bytes(b"")
    with pytest.raises(CatalogError, match="empty"):
        read_head2010(p)


def test_empty_directory_names_every_place(tmp_path, monkeypatch, no_shipped_copy):
    monkeypatch.setenv("LUNANET_DATA_DIR", str(tmp_path / "nothing"))
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("LUNANET_NO_FETCH", "1")
    with pytest.raises(DataNotFoundError) as info:
        find_catalog_file("HeadCraters.csv")
    msg = str(info.value)
    assert "LUNANET_DATA_DIR" in msg and str(tmp_path / "nothing") in msg
    assert "user cache" in msg and str(tmp_path / "cache") in msg and "Fix:" in msg
    assert "shipped copy" in msg and str(tmp_path / "no-shipped-copy") in msg
    with pytest.raises(DataNotFoundError, match="given data directory"):
        load_catalog(tmp_path)


@pytest.fixture
def http_server(data_dir):
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(data_dir))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()
    server.server_close()


def test_fetch_from_local_server(http_server, tmp_path, monkeypatch, no_shipped_copy):
    monkeypatch.delenv("LUNANET_DATA_DIR", raising=False)
    monkeypatch.delenv("LUNANET_NO_FETCH", raising=False)
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("LUNANET_DATA_URL", http_server)
    cat = load_catalog()
    assert len(cat) == 24520
    assert (tmp_path / "cache" / "catalogs" / "HeadCraters.csv").is_file()
    # Second time it is found in the cache (the server is not needed).
    cached = tmp_path / "cache" / "catalogs" / "HeadCraters.csv"
    assert find_catalog_file("HeadCraters.csv", fetch=False) == cached


def test_fetch_refuses_corrupt_download(tmp_path, monkeypatch, data_dir, no_shipped_copy):
    served = tmp_path / "served"
    served.mkdir()
    (served / "HeadCraters.csv").write_bytes((data_dir / "HeadCraters.csv").read_bytes()[:-10])
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(served))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        monkeypatch.delenv("LUNANET_DATA_DIR", raising=False)
        monkeypatch.delenv("LUNANET_NO_FETCH", raising=False)
        monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
        monkeypatch.setenv("LUNANET_DATA_URL", f"http://127.0.0.1:{server.server_address[1]}/")
        with pytest.raises(DataNotFoundError, match="download from .*failed"):
            find_catalog_file("HeadCraters.csv")
        assert not (tmp_path / "cache" / "catalogs" / "HeadCraters.csv").exists()
    finally:
        server.shutdown()
        server.server_close()


# -- the copy shipped in the package ---------------------------------------------------------


def test_shipped_copy_is_the_distributed_file(monkeypatch, tmp_path):
    monkeypatch.delenv("LUNANET_DATA_DIR", raising=False)
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("LUNANET_NO_FETCH", "1")
    assert (SHIPPED_DIR / "README.md").is_file()  # origin and licence travel with the data
    for name, digest in CATALOG_FILES.items():
        loc = locate_catalog_file(name)
        assert loc.place == "shipped copy" and loc.path == SHIPPED_DIR / f"{name}.gz"
        raw = gzip.decompress(loc.path.read_bytes())
        assert hashlib.sha256(raw).hexdigest() == digest
        assert len(raw) > 2 * loc.path.stat().st_size  # it is compressed
    cat = load_catalog()
    assert len(cat) == 24520 and cat.data_source == "shipped copy"
    assert cat.data_dir == str(SHIPPED_DIR)


def test_readers_read_the_gzip_copy_as_the_plain_file(data_dir):
    for reader, name in [(read_head2010, "HeadCraters.csv"), (read_povilaitis2018,
                                                               "LROCCraters.csv")]:
        a, b = reader(SHIPPED_DIR / f"{name}.gz"), reader(data_dir / name)
        for col in ("lat_deg", "lon_deg", "diameter_km", "tag"):
            np.testing.assert_array_equal(getattr(a, col), getattr(b, col))


def test_data_dir_env_and_cache_come_before_the_shipped_copy(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("LUNANET_NO_FETCH", "1")
    monkeypatch.setenv("LUNANET_DATA_DIR", str(data_dir))
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "empty-cache"))
    assert locate_catalog_file("HeadCraters.csv").place == "$LUNANET_DATA_DIR"
    cat = load_catalog()
    assert cat.data_source == "$LUNANET_DATA_DIR" and cat.data_dir == str(data_dir)
    monkeypatch.delenv("LUNANET_DATA_DIR")
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(data_dir))
    loc = locate_catalog_file("LROCCraters.csv")
    assert loc.place == "user cache" and loc.path == data_dir / "LROCCraters.csv"
    explicit = load_catalog(data_dir)
    assert explicit.data_source == "explicit path"


def test_damaged_shipped_copy_is_refused(data_dir, tmp_path, monkeypatch):
    monkeypatch.delenv("LUNANET_DATA_DIR", raising=False)
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("LUNANET_NO_FETCH", "1")
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    monkeypatch.setattr(catalog_data, "SHIPPED_DIR", shipped)
    raw = (data_dir / "HeadCraters.csv").read_bytes()
    gz = shipped / "HeadCraters.csv.gz"
    gz.write_bytes(gzip.compress(raw.replace(b"76.8884964", b"76.8884965", 1), mtime=0))
    with pytest.raises(CatalogError, match="decompressed bytes .* shipped copy is damaged"):
        find_catalog_file("HeadCraters.csv")
    good = gzip.compress(raw, mtime=0)
    gz.write_bytes(good[: len(good) // 2])
    with pytest.raises(CatalogError, match="damaged gzip file"):
        find_catalog_file("HeadCraters.csv")
    gz.write_bytes(good)
    assert find_catalog_file("HeadCraters.csv") == gz


# -- rim heights (catalog landmarks over real terrain) ---------------------------------------


def test_with_heights_moves_the_rims_radially(catalog):
    from lunanet.errors import GeometryError

    assert catalog.heights_m is None and catalog.min_height_m == 0.0
    _ = catalog.tree  # computed once, shared by the copies
    h = np.linspace(-5000.0, 7000.0, len(catalog))
    lifted = catalog.with_heights(h)
    assert lifted.tree is catalog.tree and lifted.unit_vectors is catalog.unit_vectors
    np.testing.assert_array_equal(lifted.ids, catalog.ids)
    np.testing.assert_allclose(np.linalg.norm(lifted.positions_m, axis=1), moon.RADIUS_M + h,
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(lifted.positions_m / np.linalg.norm(lifted.positions_m, axis=1,
                                                                   keepdims=True),
                               catalog.unit_vectors, atol=1e-15)
    assert lifted.min_height_m == -5000.0
    # No heights: the sphere, bit for bit.
    np.testing.assert_array_equal(catalog.with_heights(None).positions_m, catalog.positions_m)
    np.testing.assert_array_equal(catalog.positions_m, catalog.unit_vectors * moon.RADIUS_M)
    sub = lifted.subset(np.array([3, 10, 7]))
    np.testing.assert_array_equal(sub.heights_m, h[[3, 10, 7]])
    assert catalog.subset(np.array([1, 2])).heights_m is None
    with pytest.raises(GeometryError, match="one height"):
        catalog.with_heights(np.zeros(3))
    with pytest.raises(GeometryError, match="finite"):
        catalog.with_heights(np.full(len(catalog), np.nan))
    with pytest.raises(GeometryError, match="50 km"):
        catalog.with_heights(np.full(len(catalog), 80e3))


def _tilted_dem():
    """Heights 10 m per 0.01 deg of latitude plus 2 m per 0.01 deg of longitude over
    -10..10 deg latitude, -10..10 deg longitude (bilinear interpolation keeps it exact)."""
    from lunanet.render.dem import Dem

    step = 0.01
    lat = 10.0 - (np.arange(2000) + 0.5) * step
    lon = -10.0 + (np.arange(2000) + 0.5) * step
    h = 1000.0 * lat[:, None] + 200.0 * lon[None, :]
    return Dem.from_array(h, lat_max_deg=10.0, lon_min_deg=-10.0, deg_per_px=step)


def test_rim_heights_of_a_tilted_plane_and_outside_the_dem():
    from lunanet.catalog.catalog import CraterCatalog, catalog_on_dem, catalog_rim_heights

    dem = _tilted_dem()
    lat = np.array([0.0, 3.0, -6.5, 40.0, 9.9])
    lon = np.array([0.0, -2.0, 7.25, 0.0, 0.0])
    d_km = np.array([10.0, 30.0, 6.0, 20.0, 20.0])
    cat = CraterCatalog(lat, lon, d_km, np.ones(5, dtype=np.int8), np.array([""] * 5))
    h = catalog_rim_heights(cat, dem)
    # The rim's mean height on a plane is the plane's height at the centre (to the sphere's
    # curvature over one radius: < 1 m here).
    np.testing.assert_allclose(h[:3], 1000.0 * lat[:3] + 200.0 * lon[:3], atol=1.0)
    assert h[3] == 0.0  # no rim point on the DEM: the sphere
    # Half the rim off the DEM's north edge: the mean of the points on it (south half).
    assert h[4] < 1000.0 * 9.9 and h[4] > 1000.0 * 9.5
    assert catalog_rim_heights(cat, dem, fallback_m=-7.0)[3] == -7.0
    on = catalog_on_dem(cat, dem)
    assert on is catalog_on_dem(cat, dem)  # cached per (catalog, dem)
    np.testing.assert_array_equal(on.heights_m, h)
    assert catalog_on_dem(cat, _tilted_dem()) is not on  # another DEM, another catalog


def test_rim_heights_are_the_real_renderer_truth_heights(catalog):
    """The navigator's landmarks sit where the real-terrain frames put their truth rims."""
    from lunanet.catalog.catalog import rim_heights_m
    from lunanet.render.real import _rim_heights
    from lunanet.world import RealWorld

    dem = _tilted_dem()
    world = RealWorld(catalog, dem=dem, background=False)
    near = catalog.query_cone(moon.unit_vector_from_latlon(0.0, 0.0), np.radians(9.0))
    truth = world.catalog_craters.subset(near)
    ours = rim_heights_m(dem, catalog.unit_vectors[near], catalog.radii_m[near])
    np.testing.assert_allclose(ours, _rim_heights(dem, truth, 0.0), rtol=0, atol=1e-6)
    assert len(near) > 50 and np.ptp(ours) > 1000.0


def test_rim_heights_bad_input():
    from lunanet.catalog.catalog import rim_heights_m
    from lunanet.errors import GeometryError

    dem = _tilted_dem()
    up = np.array([[1.0, 0.0, 0.0]])
    with pytest.raises(GeometryError, match="radii"):
        rim_heights_m(dem, up, np.array([-1.0]))
    with pytest.raises(GeometryError, match=r"\(N, 3\)"):
        rim_heights_m(dem, up[:, :2], np.array([1.0]))
    with pytest.raises(GeometryError, match="points"):
        rim_heights_m(dem, up, np.array([1e3]), points=0)


def test_visible_craters_with_heights_against_brute_force(catalog):
    cam = cm.Camera()
    rng = np.random.default_rng(4)
    lifted = catalog.with_heights(rng.uniform(-8000.0, 8000.0, len(catalog)))
    for lat, lon in [(0.0, 0.0), (-20.0, 60.0)]:
        pose = _pose(lat, lon)
        idx, ell = visible_craters(lifted, cam, pose, min_diameter_px=4.0)
        allell = cm.project_craters(cam, pose, lifted.positions_m, lifted.radii_m)
        facing = np.einsum("ij,ij->i", pose.position - lifted.positions_m,
                           lifted.unit_vectors) > 0
        with np.errstate(invalid="ignore"):
            ok = facing & (2 * allell[:, 2] >= 4.0)
            ok &= (allell[:, 0] >= -0.5) & (allell[:, 0] <= 255.5)
            ok &= (allell[:, 1] >= -0.5) & (allell[:, 1] <= 255.5)
        np.testing.assert_array_equal(np.sort(idx), np.flatnonzero(ok))
        np.testing.assert_allclose(ell, allell[idx])


def test_a_low_crater_in_the_image_corner_is_visible():
    """A crater 8 km below the sphere seen in the corner lies outside the sphere's footprint
    cone; the cone is cast on the lowest rim's sphere instead."""
    from lunanet.catalog.catalog import CraterCatalog, footprint_cone

    cam = cm.Camera()
    pose = _pose(0.0, 0.0)
    d = (cam.pixel_rays(np.array([[3.0, 3.0]])) @ pose.R)[0]
    o, rho = pose.position, moon.RADIUS_M - 8000.0
    b = o @ d
    t = -b - np.sqrt(b * b - (o @ o - rho * rho))
    lat, lon, _ = moon.vector_to_latlon(o + t * d)
    cat = CraterCatalog(np.degrees([lat]), np.degrees([lon]), np.array([8.0]),
                        np.ones(1, dtype=np.int8), np.array([""]))
    up, half = footprint_cone(cam, pose)
    assert np.arccos(np.clip(cat.unit_vectors[0] @ up, -1, 1)) > half  # outside on the sphere
    idx, ell = visible_craters(cat.with_heights(np.array([-8000.0])), cam, pose,
                               min_diameter_px=4.0)
    assert list(idx) == [0]
    np.testing.assert_allclose(ell[0, :2], [3.0, 3.0], atol=0.5)


def test_every_cached_kind_has_its_folder_under_the_cache_variable(tmp_path, monkeypatch,
                                                                   data_dir):
    """Under $LUNANET_CACHE_DIR, as under the platform's cache, each kind of data has its own
    folder; a catalog cached at the variable's root (before) is still read."""
    from lunanet.catalog.data import cache_dir
    from lunanet.identify.index import index_cache_dir
    from lunanet.render.dem import dem_cache_dir
    from lunanet.render.mosaic import wac_cache_dir

    root = tmp_path / "cache"
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(root))
    monkeypatch.delenv("LUNANET_DATA_DIR", raising=False)
    assert [cache_dir(), dem_cache_dir(), index_cache_dir(), wac_cache_dir()] == [
        root / "catalogs", root / "dem", root / "identify", root / "wac"]
    (root / "catalogs").mkdir(parents=True)
    new = root / "catalogs" / "HeadCraters.csv"
    new.write_bytes((data_dir / "HeadCraters.csv").read_bytes())
    assert locate_catalog_file("HeadCraters.csv").path == new
    new.unlink()
    old = root / "HeadCraters.csv"
    old.write_bytes((data_dir / "HeadCraters.csv").read_bytes())
    loc = locate_catalog_file("HeadCraters.csv")
    assert loc.place == "user cache" and loc.path == old
