"""The wac world's track region (issue 30 item 4): tracks and frames in the WAC test strip,
validation or training region, footprints of the last two kept off 75-105 E; unknown values
refused in one line; the wac world flying with its own measured noise figures while the real
and synthetic worlds keep theirs. The mosaic and the DEM are small GeoTIFFs written in
``tmp_path`` (a seeded texture; no ``shared/data`` needed)."""

import numpy as np
import pytest
import rasterio

from lunanet import moon
from lunanet.camera import Camera
from lunanet.cli import main
from lunanet.coverage import frame_ground_latlon
from lunanet.errors import ConfigError
from lunanet.protocol import WAC_REGIONS, frame_limits, sample_frame_specs
from lunanet.render.mosaic import MOON_CRS_WKT, write_dem_geotiff
from lunanet.sim.scenario import load_config
from lunanet.world import WacWorld, make_world, noise_world_kind


def _mosaic(folder, west=-80.0, east=100.0, south=-35.0, north=35.0, step=0.2, seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    h, w = round((north - south) / step), round((east - west) / step)
    img = np.random.default_rng(seed).integers(20, 200, (h, w)).astype(np.uint8)
    with rasterio.open(
        folder / "wac.tif", "w", driver="GTiff", height=h, width=w, count=1, dtype="uint8",
        crs=rasterio.crs.CRS.from_wkt(MOON_CRS_WKT),
        transform=rasterio.Affine(step, 0.0, west, 0.0, -step, north),
    ) as ds:
        ds.write(img, 1)
    return folder


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("wac_regions")
    (root / "dem").mkdir()
    # flat DEM over 90 W-110 E, 50 S-50 N; the mosaic over all three WAC regions (80 W-100 E)
    write_dem_geotiff(root / "dem" / "dem.tif", np.zeros((200, 400), dtype=np.int16),
                      lat_max_deg=50.0, lon_min_deg=-90.0, deg_per_px=0.5)
    return {"dem": root / "dem", "mosaic": _mosaic(root / "mosaic")}


def _inside(lat, lon, region):
    _, lon0, lon1, lat0, lat1 = WAC_REGIONS[region]
    return np.all((lon >= lon0) & (lon <= lon1) & (lat >= lat0) & (lat <= lat1))


def _off_test_band(glon):
    """Footprint longitudes clear of 75-105 E and 150-180 E (what no training frame touches)."""
    return not np.any((glon > 75.0) & (glon < 105.0)) and not np.any(glon > 150.0)


@pytest.mark.parametrize("region", ["val", "train", "test"])
def test_tracks_land_in_the_chosen_wac_region(data, region):
    from lunanet.sim.trial import TrajectorySetup

    cfg = load_config(None, world="wac", dem_dir=data["dem"], wac_dir=data["mosaic"],
                      frames=40, track_region=region)
    assert cfg.world.track_region == region
    for seed in (0, 1, 2):
        s = TrajectorySetup(cfg, seed)
        assert s.world.track_region == region
        lat, lon, _ = moon.vector_to_latlon(s.trajectory.position)
        assert _inside(np.degrees(lat), np.degrees(lon), region)
        for pose in s.poses[::9]:
            glat, glon = frame_ground_latlon(pose, s.camera)
            assert np.all((glon >= -80.0) & (glon <= 100.0) & (np.abs(glat) <= 35.0))
            if region != "test":
                assert _off_test_band(glon)


def test_training_region_tracks_next_to_the_strip_keep_their_footprints_off_it(data,
                                                                               tmp_path):
    from lunanet.protocol import wac_footprint_coverage
    from lunanet.sim.trial import TrajectorySetup

    # A mosaic of 40-100 E only: training-region tracks (50 W-80 E) all start near the strip.
    near = _mosaic(tmp_path / "near", west=40.0, east=100.0)
    cfg = load_config(None, world="wac", dem_dir=data["dem"], wac_dir=near, frames=40,
                      track_region="train")
    for seed in range(6):
        s = TrajectorySetup(cfg, seed)
        assert max(b[3] for b in wac_footprint_coverage(s.world)) == 75.0
        for pose in s.poses[::9]:
            assert _off_test_band(frame_ground_latlon(pose, s.camera)[1])


@pytest.mark.parametrize("region", ["val", "train"])
def test_measurement_frames_land_in_the_chosen_region_off_the_test_band(data, region):
    world = make_world("wac", dem_dir=data["dem"], wac_dir=data["mosaic"], track_region=region)
    cam = Camera()
    specs = sample_frame_specs(12, 3, region="train", alt_km_range=(350.0, 350.0),
                               **frame_limits(world, cam, 352.0, "train"))
    assert _inside(np.array([s.lat_deg for s in specs]), np.array([s.lon_deg for s in specs]),
                   region)
    for s in specs:
        assert _off_test_band(frame_ground_latlon(s.pose, cam)[1])


def test_no_training_frames_over_the_test_strip(data):
    world = make_world("wac", dem_dir=data["dem"], wac_dir=data["mosaic"])
    assert world.track_region == "test"
    with pytest.raises(ConfigError, match="evaluation only"):
        frame_limits(world, Camera(), 352.0, "train")


def test_track_region_in_the_scenario_toml(tmp_path):
    (tmp_path / "v.toml").write_text('[world]\nkind = "wac"\ntrack_region = "val"\n')
    val = load_config(tmp_path / "v.toml")
    test = load_config(None, world="wac")
    assert val.world.track_region == "val" and test.world.track_region == "test"
    assert 'track_region = "val"' in val.to_toml()
    assert "track_region" not in test.to_toml()  # the default: left out, digests kept
    assert val.digest() != test.digest()
    assert load_config(tmp_path / "v.toml", track_region="train").world.track_region == "train"


def test_unknown_track_region_is_refused(data, tmp_path, capsys):
    (tmp_path / "bad.toml").write_text('[world]\nkind = "wac"\ntrack_region = "moon"\n')
    with pytest.raises(ConfigError, match="unknown track_region 'moon'; accepted: test, val, "
                                          "train"):
        load_config(tmp_path / "bad.toml")
    (tmp_path / "real.toml").write_text('[world]\nkind = "real"\ntrack_region = "val"\n')
    with pytest.raises(ConfigError, match="wac world's setting"):
        load_config(tmp_path / "real.toml")
    with pytest.raises(ConfigError, match="unknown wac track_region"):
        make_world("wac", dem_dir=data["dem"], wac_dir=data["mosaic"], track_region="moon")
    with pytest.raises(ConfigError, match="unknown wac track_region"):
        WacWorld(make_world("synthetic").catalog, dem=None, track_region="validation")
    for args in (["montecarlo", "--config", str(tmp_path / "bad.toml"),
                  "--out", str(tmp_path / "mc")],
                 ["navigate", "--world", "wac", "--track-region", "moon", "--frames", "4"]):
        assert main([*args, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "Traceback" not in err and "moon" in err
        assert "test, val, train" in err


def test_the_wac_world_flies_with_its_own_measured_figures():
    from lunanet.detect.registry import measured_noise

    assert noise_world_kind("wac") == "wac"
    assert noise_world_kind("real") == "real" and noise_world_kind("synthetic") == "synthetic"
    wac, real = load_config(None, world="wac"), load_config(None, world="real")
    for det in ("lunanet", "trinary"):
        m = measured_noise(det, "wac")
        assert m is not None and m["provenance"]["world"] == "wac"
        assert m["provenance"]["region"] in ("wac-train", "wac-val")  # never the test strip
        n = wac.filter.noise_figures(det, "wac", wac.match)
        assert n.pixel_sigma_px == pytest.approx(m["pixel_sigma_px"])
        assert n.diameter_sigma_frac == pytest.approx(m["diameter_sigma_frac"])
        assert n.sun_bias_over_r == pytest.approx(m["sun_bias_over_r"])
        for src in ("head2010", "povilaitis2018"):
            e = n.catalog_error.to_dict()[src]
            assert e["s0_m"] == pytest.approx(m["landmark"][src]["s0_m"])
            assert e["k_radius"] == pytest.approx(m["landmark"][src]["k_radius"])
        assert n.sources["pixel_sigma_px"].startswith(f"measured {det}/wac")
        r = real.filter.noise_figures(det, "real", real.match)
        assert n.to_dict() != r.to_dict()


def test_the_real_and_synthetic_worlds_keep_their_figures_and_digests():
    shipped = {("lunanet", "real"): (0.2322, 0.0772, 0.1089),
               ("trinary", "real"): (0.4934, 0.0722, 0.1097),
               ("lunanet", "synthetic"): (0.2087, 0.0838, None),
               ("trinary", "synthetic"): (0.3426, 0.0839, None)}
    for (det, world), (px, dfrac, k_head) in shipped.items():
        cfg = load_config(None, world=world)
        n = cfg.filter.noise_figures(det, world, cfg.match)
        assert (n.pixel_sigma_px, n.diameter_sigma_frac) == (px, dfrac)
        assert n.sources["pixel_sigma_px"].startswith(f"measured {det}/{world}")
        if k_head is not None:
            assert n.catalog_error.to_dict()["head2010"]["k_radius"] == k_head
    # the digests of the default real and synthetic scenarios, as before the wac figures
    assert load_config(None).digest() == (
        "90b655c310ae2f40ec49ee2d6b2c5921c9700c08bbc4a4e3a4e6e7d6bb7ed360")
    assert load_config(None, world="synthetic").digest() == (
        "a91f861bbebf1c30c3fe44ceaface8a0edac52d8cc2d660ae49a7cd377047af1")
