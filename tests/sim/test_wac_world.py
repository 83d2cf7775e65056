"""The wac world in the closed loop: scenario defaults, tracks over the WAC test strip, the
command line. The mosaic and the DEM are small GeoTIFFs written in ``tmp_path`` (a seeded
texture; no ``shared/data`` needed)."""

import json

import numpy as np
import pytest
import rasterio

from lunanet import moon
from lunanet.cli import main
from lunanet.errors import ConfigError
from lunanet.render.mosaic import MOON_CRS_WKT, write_dem_geotiff
from lunanet.sim.scenario import load_config


def _mosaic(folder, west, east, south=-35.0, north=35.0, step=0.1, seed=0):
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
    root = tmp_path_factory.mktemp("wac_world")
    (root / "dem").mkdir()
    write_dem_geotiff(root / "dem" / "dem.tif", np.zeros((400, 320), dtype=np.int16),
                      lat_max_deg=50.0, lon_min_deg=40.0, deg_per_px=0.25)
    return {"dem": root / "dem", "wide": _mosaic(root / "wide", 50.0, 100.0),
            "strip": _mosaic(root / "strip", 80.0, 100.0), "root": root}


def test_the_wac_world_flies_at_350_km_unless_told(tmp_path):
    cfg = load_config(None, world="wac")
    assert cfg.world.kind == "wac" and cfg.orbit.alt_km_min == cfg.orbit.alt_km_max == 350.0
    (tmp_path / "s.toml").write_text('world = "wac"\n[orbit]\nalt_km_min = 300.0\n')
    cfg = load_config(tmp_path / "s.toml")
    assert (cfg.orbit.alt_km_min, cfg.orbit.alt_km_max) == (300.0, 350.0)
    (tmp_path / "t.toml").write_text('[world]\nkind = "wac"\nwac_dir = "mosaic"\n')
    cfg = load_config(tmp_path / "t.toml")
    assert cfg.world.wac_dir == str(tmp_path / "mosaic")  # read against the file's folder
    # The other worlds keep their defaults.
    assert load_config(None).orbit.alt_km_min == 80.0
    assert load_config(None, world="synthetic").orbit.alt_km_max == 120.0
    with pytest.raises(ConfigError, match="unknown world"):
        load_config(None, world="wacky")


def test_the_wac_world_flies_with_its_own_measured_figures():
    # Since issue 30 item 4 (tests/sim/test_wac_track_region.py has the details): measured on
    # WAC training-region pixels, not borrowed from the rendered-terrain real world.
    wac, real = load_config(None, world="wac"), load_config(None, world="real")
    for det in ("lunanet", "trinary"):
        a = wac.filter.noise_figures(det, "wac", wac.match).to_dict()
        b = real.filter.noise_figures(det, "real", real.match).to_dict()
        assert a != b and a["sources"]["pixel_sigma_px"].startswith(f"measured {det}/wac")
    assert wac.digest() != real.digest()  # the world kind is part of the digest


def test_wac_tracks_stay_in_the_test_strip_with_footprints_on_the_mosaic(data):
    from lunanet.coverage import frame_ground_latlon
    from lunanet.sim.trial import TrajectorySetup, sun_at

    cfg = load_config(None, world="wac", dem_dir=data["dem"], wac_dir=data["wide"], frames=40)
    for seed in (0, 1):
        s = TrajectorySetup(cfg, seed)
        lat, lon, alt = moon.vector_to_latlon(s.trajectory.position)
        lat, lon = np.degrees(lat), np.degrees(lon)
        assert np.all((lon >= 80.0) & (lon <= 100.0) & (np.abs(lat) <= 35.0))
        assert np.allclose(alt / 1e3, 350.0, atol=3.0)
        for pose in s.poses[::13]:
            glat, glon = frame_ground_latlon(pose, s.camera)
            assert np.all((glon >= 50.0) & (glon <= 100.0) & (np.abs(glat) <= 35.0))
        mid = s.trajectory.position[cfg.frames // 2]
        assert sun_at(s.sun_dir, mid).azimuth_deg == pytest.approx(270.0, abs=1e-6)


def test_a_track_that_cannot_stay_on_the_mosaic_is_refused(data):
    from lunanet.sim.trial import TrajectorySetup

    # The mosaic is the test strip alone: a 350 km footprint (about +-12 deg) never fits.
    cfg = load_config(None, world="wac", dem_dir=data["dem"], wac_dir=data["strip"], frames=20)
    with pytest.raises(ConfigError, match="wac world has no such trajectory"):
        TrajectorySetup(cfg, 0)


def test_cli_navigate_in_the_wac_world(data, tmp_path, capsys):
    out = tmp_path / "nav.json"
    args = ["navigate", "--world", "wac", "--detector", "truth", "--frames", "4", "--quiet",
            "--dem-dir", str(data["dem"]), "--json", str(out)]
    assert main([*args, "--wac-dir", str(data["wide"])]) == 0
    payload = json.loads(out.read_text())
    assert payload["world"] == "wac" and payload["imagery"]["dir"] == str(data["wide"])
    assert payload["frames"] == 4 and payload["noise"]["sources"]["pixel_sigma_px"]
    assert payload["craters_per_frame"] > 0
    # Off the mosaic: refused in one line before anything is flown or written.
    out.unlink()
    capsys.readouterr()
    assert main([*args, "--wac-dir", str(data["strip"])]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err and "no such trajectory" in err
    assert not out.exists()


def test_cli_refuses_a_missing_mosaic_folder_in_one_line(data, tmp_path, capsys):
    missing = tmp_path / "no_such_mosaic"
    for cmd in (["navigate", "--frames", "4"], ["montecarlo", "--out", str(tmp_path / "mc")],
                ["evaluate-matcher", "--detector", "truth", "--frames", "2"]):
        assert main([*cmd, "--world", "wac", "--wac-dir", str(missing), "--quiet",
                     "--dem-dir", str(data["dem"])]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "Traceback" not in err
        assert "WAC mosaic not found" in err and str(missing) in err
        assert "LUNANET_WAC_DIR" in err and "--wac-dir" in err
    assert not (tmp_path / "mc").exists() or not any((tmp_path / "mc").iterdir())
    # --wac-dir without the wac world, and the wac world where a command does not take it.
    assert main(["navigate", "--world", "real", "--wac-dir", str(data["wide"]), "--quiet"]) == 2
    assert "--wac-dir is the wac world's" in capsys.readouterr().err
    assert main(["evaluate-detector", "--detector", "trinary", "--world", "wac",
                 "--frames", "1", "--quiet"]) == 2
    assert "is for evaluation" in capsys.readouterr().err


def test_cli_evaluate_matcher_in_the_wac_world(data, tmp_path):
    out = tmp_path / "m.json"
    assert main(["evaluate-matcher", "--detector", "truth", "--frames", "3", "--world", "wac",
                 "--wac-dir", str(data["wide"]), "--dem-dir", str(data["dem"]), "--quiet",
                 "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["world"] == "wac" and payload["matches_per_frame"] > 0
    assert main(["evaluate-matcher", "--detector", "truth", "--frames", "3", "--world", "wac",
                 "--wac-dir", str(data["wide"]), "--dem-dir", str(data["dem"]), "--quiet",
                 "--region", "train"]) == 2
