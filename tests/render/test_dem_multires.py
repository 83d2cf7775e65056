"""A DEM of several resolutions: finest layer wins, blended at its edge, the ladder rule, the
GLD100 256 px/deg registration, a frame off the fine block reading the coarse grid alone, and
a folder holding one block as a world of its own.

Every GeoTIFF is generated here (small grids, smooth fields), so nothing needs ``../shared``.
"""

from __future__ import annotations

import numpy as np
import pytest

from lunanet import moon
from lunanet.camera import Camera
from lunanet.errors import ConfigError
from lunanet.render import Sun, pose_over, render_frame
from lunanet.render.dem import Dem, is_gld100_256ppd, load_dem
from lunanet.render.mosaic import read_georef, write_dem_geotiff
from lunanet.render.real import terrain_hits
from lunanet.world import RealWorld

JAANGA = {"SOURCE_COPY": "jaanga/moon-heightmaps-256p (test copy)"}


def _field(lat, lon):
    """Smooth terrain: long waves (what both resolutions hold)."""
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    return 300.0 * np.sin(np.radians(40 * lat)) + 200.0 * np.cos(np.radians(30 * lon))


def _relief(lat, lon):
    """Short waves only the fine grid holds (1/16 deg)."""
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    return 60.0 * np.sin(2 * np.pi * 16 * lat) * np.cos(2 * np.pi * 16 * lon)


def _centres(north, west, d, h, w):
    lat = north - (np.arange(h) + 0.5) * d
    lon = west + (np.arange(w) + 0.5) * d
    return np.meshgrid(lat, lon, indexing="ij")


def _write(path, north, west, ppd, h, w, fn, dtype=np.float32, tags=None):
    lat, lon = _centres(north, west, 1.0 / ppd, h, w)
    data = fn(lat, lon)
    data = np.round(data).astype(dtype) if np.dtype(dtype).kind == "i" else data.astype(dtype)
    write_dem_geotiff(path, data, lat_max_deg=north, lon_min_deg=west, deg_per_px=1.0 / ppd,
                      block_px=16, zstd_level=1, tags=tags)
    return path


@pytest.fixture()
def two_res(tmp_path):
    """A 16 px/deg "band" over 10 x 10 deg and a 64 px/deg "block" of 2 x 2 deg inside it
    whose heights carry short-wave relief and a 25 m datum step (the worst case for a join)."""
    band = tmp_path / "bands"
    blocks = tmp_path / "blocks"
    band.mkdir()
    blocks.mkdir()
    _write(band / "band.tif", 10.0, -25.0, 16, 160, 160, _field)
    _write(blocks / "block.tif", 6.0, -21.0, 64, 128, 128,
           lambda la, lo: _field(la, lo) + _relief(la, lo) + 25.0)
    return tmp_path


def test_finest_layer_answers_inside_and_coarse_outside(two_res):
    dem = load_dem(two_res)  # the folder's immediate subfolders are read
    assert [round(1 / lay["dlat_deg"]) for lay in dem.layers()] == [64, 16]
    assert dem.pixel_m == pytest.approx(np.radians(1 / 64) * moon.RADIUS_M)
    fine_only = Dem([two_res / "blocks" / "block.tif"], blend_px=0)
    coarse_only = Dem([two_res / "bands" / "band.tif"])
    # Deep inside the block (far more than 16 px from its edge): the block's own values.
    lat, lon = _centres(5.5, -20.5, 1 / 256, 200, 200)
    np.testing.assert_allclose(dem.heights_m(lat, lon), fine_only.heights_m(lat, lon),
                               atol=1e-3)
    # Outside it: the band alone.
    lat, lon = _centres(9.0, -24.0, 1 / 50, 50, 50)
    np.testing.assert_allclose(dem.heights_m(lat, lon), coarse_only.heights_m(lat, lon),
                               atol=1e-3)
    info = dem.info()
    assert [lay["px_per_deg"] for lay in info["layers"]] == [64.0, 16.0]
    assert info["layers"][0]["blend_px"] == 16.0 and info["layers"][1]["blend_px"] == 0.0
    assert info["registration"] is None  # not a GLD100 256 px/deg block


def test_no_step_where_the_block_meets_the_bands(two_res):
    blended = load_dem(two_res)
    hard = load_dem(two_res, blend_px=0)
    # A transect across the block's west edge (lon -21), at 1/1024 deg steps.
    lon = np.arange(-21.6, -20.4, 1 / 1024)
    lat = np.full_like(lon, 5.13)
    for dem, name in ((blended, "blended"), (hard, "hard")):
        h = dem.heights_m(lat, lon)
        assert np.all(np.isfinite(h)), name
    jump_hard = np.abs(np.diff(hard.heights_m(lat, lon))).max()
    jump_blend = np.abs(np.diff(blended.heights_m(lat, lon))).max()
    # Without a blend the 25 m datum step (plus relief) shows as one jump; with it the surface
    # changes no faster than the relief itself does inside the block.
    inside = np.abs(np.diff(hard.heights_m(lat, lon)[(lon > -20.9)]))
    assert jump_hard > 20.0
    assert jump_blend <= inside.max() * 1.2 + 1.0
    # The blend band lies inside the block: outside it the band answers unchanged.
    out = lon < -21.0 - 1 / 64
    np.testing.assert_allclose(blended.heights_m(lat[out], lon[out]),
                               hard.heights_m(lat[out], lon[out]), atol=1e-3)


def test_pixel_ladder_keeps_steps_of_four_and_leaves_the_overview_out(tmp_path):
    _write(tmp_path / "fine.tif", 6.0, -21.0, 64, 64, 64, _field)
    _write(tmp_path / "band.tif", 10.0, -25.0, 16, 160, 160, _field)
    _write(tmp_path / "overview.tif", 20.0, -30.0, 2, 40, 40, _field)  # 8x the band's pixel
    dem = Dem(sorted(tmp_path.glob("*.tif")))
    assert [p.split("/")[-1] for p in dem.files] == ["band.tif", "fine.tif"]
    assert dem.info()["left_out"] == ["overview.tif"]
    everything = Dem(sorted(tmp_path.glob("*.tif")), max_pixel_ratio=None)
    assert len(everything.layers()) == 3
    with pytest.raises(ConfigError, match="max_pixel_ratio"):
        Dem(sorted(tmp_path.glob("*.tif")), max_pixel_ratio=0.5)
    with pytest.raises(ConfigError, match="blend_px"):
        Dem(sorted(tmp_path.glob("*.tif")), blend_px=-1)


def test_gld100_256ppd_blocks_are_moved_one_pixel_north_west(tmp_path):
    # A 1-deg block named and tagged like the jaanga product; the same data under another name.
    name = "gld100_256ppd_N05_N06_W021_W020.tif"
    path = _write(tmp_path / name, 6.0, -21.0, 256, 256, 256, _field, np.int16, JAANGA)
    plain = tmp_path / "other" / "mine.tif"
    plain.parent.mkdir()
    _write(plain, 6.0, -21.0, 256, 256, 256, _field, np.int16)
    assert is_gld100_256ppd(read_georef(path)) and not is_gld100_256ppd(read_georef(plain))
    moved, as_written, mine = Dem([path]), Dem([path], register=False), Dem([plain])
    assert moved.registered == (str(path),) and as_written.registered == () == mine.registered
    lat, lon = _centres(5.8, -20.8, 1 / 256, 100, 100)
    step = 1 / 256
    # The value written at (lat, lon) is read one pixel north and one pixel west of it.
    np.testing.assert_allclose(moved.heights_m(lat + step, lon - step),
                               as_written.heights_m(lat, lon), atol=1e-3)
    np.testing.assert_allclose(mine.heights_m(lat, lon), as_written.heights_m(lat, lon))
    reg = moved.info()["registration"]
    assert reg["files"] == [name]
    got = reg["shift_px"][name]  # not a measured block: the median correction
    assert (got["north_px"], got["east_px"], got["measured"]) == (1.0, -1.0, False)
    assert got["north_m"] == pytest.approx(118.5, abs=0.1)
    b = moved.bounds_deg()[0]
    assert b[1] == pytest.approx(6.0 + step) and b[2] == pytest.approx(-21.0 - step)
    # A name whose bounds are not the raster's is not the product.
    liar = _write(tmp_path / "gld100_256ppd_N00_N01_W021_W020.tif", 6.0, -21.0, 256, 16, 16,
                  _field, np.int16, JAANGA)
    assert not is_gld100_256ppd(read_georef(liar))


def test_a_frame_off_the_block_reads_the_coarse_grid_alone(two_res):
    dem = load_dem(two_res)
    coarse = Dem([two_res / "bands" / "band.tif"])
    cam = Camera(64, 64, 20.0)

    far = pose_over(9.0, -24.0, 30.0)  # the block is 4 deg away
    a, b = terrain_hits(far, cam, dem), terrain_hits(far, cam, coarse)
    assert a.dem_pixel_m == pytest.approx(b.dem_pixel_m) == pytest.approx(coarse.pixel_m)
    np.testing.assert_array_equal(a.height_m, b.height_m)
    near = terrain_hits(pose_over(5.0, -20.0, 30.0), cam, dem)
    assert near.dem_pixel_m == pytest.approx(dem.pixel_m)


def test_a_folder_holding_one_block_is_a_world(tmp_path):
    from lunanet.catalog import CraterCatalog

    folder = tmp_path / "one"
    folder.mkdir()
    _write(folder / "block.tif", 6.0, -21.0, 64, 128, 128, _field)
    dem = load_dem(folder)
    assert dem.bounds_deg() == [(4.0, 6.0, -21.0, -19.0)]
    cat = CraterCatalog(np.array([5.0]), np.array([-20.0]), np.array([8.0]),
                        np.zeros(1, np.int8), np.full(1, ""))
    world = RealWorld(cat, dem=dem, background=False)

    f = render_frame(pose_over(5.0, -20.0, 30.0), Camera(64, 64, 20.0), Sun(30, 90),
                     world=world)
    assert f.image.shape == (64, 64) and np.isfinite(f.image).all()
    assert list(f.truth.catalog_id) == [0]


def test_trajectories_are_drawn_inside_a_single_block(tmp_path, monkeypatch):
    from lunanet.coverage import footprint_margin_deg
    from lunanet.orbit import inside_coverage
    from lunanet.sim.scenario import load_config
    from lunanet.sim.trial import TrajectorySetup

    folder = tmp_path / "block"
    folder.mkdir()
    # 14 x 14 deg: the footprint half-width alone is 4.5 deg at 122 km (a 15-deg block holds
    # about 65 frames of the default 2.5 s, not the default 120).
    _write(folder / "block.tif", 7.0, -27.0, 16, 224, 224, _field)
    monkeypatch.setenv("LUNANET_DEM_DIR", str(folder))
    cfg = load_config(frames=30, detectors=("truth",), brightness=(1.0,), world="real")
    for seed in (0, 1):
        setup = TrajectorySetup(cfg, seed)
        assert setup.world.dem.bounds_deg() == [(-7.0, 7.0, -27.0, -13.0)]
        lat, lon = np.degrees(moon.vector_to_latlon(setup.trajectory.position)[:2])
        margin = footprint_margin_deg(setup.camera, float(setup.initial_conditions.alt_km))
        assert np.all(inside_coverage(lat, lon, setup.world.dem.bounds_deg(), margin_deg=margin))


def test_measured_blocks_get_their_own_correction():
    from lunanet.render.dem import GLD100_256PPD_FILES, gld100_256ppd_shift_px

    assert gld100_256ppd_shift_px("x/gld100_256ppd_S45_S30_W180_W165.tif") == (2.0, -1.0)
    assert gld100_256ppd_shift_px("gld100_256ppd_S15_N00_W015_E000.tif") == (1.0, -1.0)
    # The held-out test block was never measured: it gets the median.
    assert gld100_256ppd_shift_px("gld100_256ppd_N00_N15_E075_E090.tif") == (1.0, -1.0)
    assert set(GLD100_256PPD_FILES) >= {"gld100_256ppd_S45_S30_W180_W165.tif"}


def test_resolved_crater_size_follows_the_local_layer(two_res):
    """Inside the fine block a crater of 5 fine pixels is in the DEM; the same crater outside
    it (coarse ground) is not, and is drawn from a profile instead."""
    from lunanet.catalog import CraterCatalog
    from lunanet.world import TrueCraters

    dem = Dem(sorted(str(p) for p in two_res.rglob("*.tif")))
    fine_m, coarse_m = (lay["pixel_m"] for lay in dem.layers())
    px = dem.resolved_pixel_m_at(np.array([5.0, 8.0, 5.0]), np.array([-20.0, -20.0, -23.0]))
    np.testing.assert_allclose(px, [fine_m, coarse_m, coarse_m])
    assert coarse_m == pytest.approx(4 * fine_m)

    cat = CraterCatalog(np.array([5.0]), np.array([-20.0]), np.array([8.0]),
                        np.zeros(1, np.int8), np.full(1, ""))
    world = RealWorld(cat, dem=dem, background=False, truth_min_dem_px=10.0)
    diameter = 12.0 * fine_m  # resolved by the fine layer, not by the coarse one (3 px)
    centres = np.stack([moon.unit_vector_from_latlon(np.radians(5.0), np.radians(-20.0)),
                        moon.unit_vector_from_latlon(np.radians(8.0), np.radians(-23.0))])
    craters = TrueCraters(centres * moon.RADIUS_M, np.full(2, diameter / 2), np.array([0, 0]))
    assert world.in_dem(craters).tolist() == [True, False]


def test_a_gld100_256ppd_block_resolves_no_more_craters_than_the_bands(tmp_path):
    """The GLD100 256 px/deg blocks hold no more crater relief than the 64 px/deg bands, so a
    crater is in their DEM only from the bands' size (the others are drawn from a profile)."""
    from lunanet.catalog import CraterCatalog
    from lunanet.render.dem import GLD100_256PPD_DETAIL_FACTOR
    from lunanet.world import TrueCraters

    folder = tmp_path / "dem"
    folder.mkdir()
    _write(folder / "gld100_256ppd_N00_N15_W030_W015.tif", 15.0, -30.0, 256, 3840, 3840,
           _field, dtype=np.int16, tags=JAANGA)
    dem = load_dem(folder)
    grid_m = dem.layers()[0]["pixel_m"]
    got = dem.resolved_pixel_m_at(np.array([5.0]), np.array([-20.0]))
    np.testing.assert_allclose(got, [GLD100_256PPD_DETAIL_FACTOR * grid_m])
    cat = CraterCatalog(np.array([5.0]), np.array([-20.0]), np.array([8.0]),
                        np.zeros(1, np.int8), np.full(1, ""))
    world = RealWorld(cat, dem=dem, background=False, truth_min_dem_px=10.0)
    unit = moon.unit_vector_from_latlon(np.radians([5.0, 5.0]), np.radians([-20.0, -20.0]))
    d = np.array([20.0 * grid_m, 60.0 * grid_m])  # 20 and 60 block pixels across
    craters = TrueCraters(unit * moon.RADIUS_M, d / 2, np.array([0, 0]))
    assert world.in_dem(craters).tolist() == [False, True]
