"""The filter's tuning factors: TOML or shipped, in the filter and matcher, not in the bound."""

import json

import numpy as np
import pytest

from lunanet.detect import registry
from lunanet.errors import ConfigError
from lunanet.nav.noise import CatalogErrorModel, SourceError
from lunanet.sim.scenario import ScenarioConfig, load_config
from lunanet.sim.trial import TrajectorySetup, run_trial

HEAD = 'frames = 3\ndetectors = ["lunanet"]\nbrightness = [1.0]\nworld = "synthetic"\n'


def test_toml_factors_reach_the_filter_and_the_matcher_but_not_the_bound(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(HEAD + "[filter]\npixel_sigma_factor = 2.5\ncatalog_error_factor = 0.5\n")
    cfg = load_config(p)
    setup = TrajectorySetup(cfg, 2)
    measured = registry.measured_noise("lunanet", "synthetic")
    nav = setup.navigator_config("lunanet")
    bound = setup.navigator_config("lunanet", tuned=False)
    assert nav.ekf.pixel_sigma_px == nav.match.detection_sigma_px == pytest.approx(
        2.5 * measured["pixel_sigma_px"])
    assert bound.ekf.pixel_sigma_px == measured["pixel_sigma_px"]
    for src in ("head2010", "povilaitis2018"):
        a, b = getattr(nav.catalog_error, src), getattr(bound.catalog_error, src)
        assert a.s0_m == pytest.approx(0.5 * b.s0_m)
        assert a.k_radius == pytest.approx(0.5 * b.k_radius)
    fig = cfg.filter.noise_figures("lunanet", "synthetic", cfg.match)
    assert fig.sources["pixel_sigma_factor"] == fig.sources["catalog_error_factor"] == \
        "config [filter]"
    d = fig.to_dict()
    assert d["pixel_sigma_factor"] == 2.5 and d["catalog_error_factor"] == 0.5
    assert d["pixel_sigma_px"] == measured["pixel_sigma_px"]  # the measured figure ...
    assert d["filter"]["pixel_sigma_px"] == pytest.approx(2.5 * measured["pixel_sigma_px"])
    # ... and a different tuning is a different run (the digest holds the factors)
    p.write_text(HEAD + "[filter]\npixel_sigma_factor = 1.0\ncatalog_error_factor = 0.5\n")
    assert load_config(p).digest() != cfg.digest()


def test_factors_of_one_are_the_untuned_filter(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(HEAD + "[filter]\npixel_sigma_factor = 1\ncatalog_error_factor = 1\n")
    setup = TrajectorySetup(load_config(p), 2)
    assert setup.navigator_config("lunanet") == setup.navigator_config("lunanet", tuned=False)


def test_constant_landmark_error_is_scaled_horizontally_only(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(HEAD.replace('"lunanet"', '"truth"')
                 + "[filter]\nfeature_sigma_m = 80.0\ncatalog_error_factor = 0.5\n")
    nav = TrajectorySetup(load_config(p), 2).navigator_config("truth")
    assert nav.catalog_error is None
    assert nav.ekf.feature_sigma_horizontal_m == nav.match.catalog_sigma_m == 40.0
    assert nav.ekf.feature_sigma_vertical_m == 80.0


def test_shipped_tuning_is_the_default_and_the_truth_detector_is_untuned(monkeypatch):
    table = {"detectors": {"lunanet": {"synthetic": {
        "pixel_sigma_factor": 1.5, "catalog_error_factor": 0.7, "provenance": {}}}}}
    monkeypatch.setitem(registry._NOISE_CACHE, registry.FILTER_TUNING_FILE, table)
    f = ScenarioConfig().filter
    fig = f.noise_figures("lunanet", "synthetic")
    assert (fig.pixel_sigma_factor, fig.catalog_error_factor) == (1.5, 0.7)
    assert fig.sources["pixel_sigma_factor"].startswith("tuned lunanet/synthetic")
    # no entry for this pair: untuned
    assert f.noise_figures("lunanet", "real").pixel_sigma_factor == 1.0
    assert f.noise_figures("trinary", "synthetic").sources["catalog_error_factor"] == \
        "default (1: untuned)"
    truth = f.noise_figures("truth", "synthetic")
    assert (truth.pixel_sigma_factor, truth.catalog_error_factor) == (1.0, 1.0)
    # a TOML figure wins over the shipped one
    cfg = load_config(world="synthetic", filter={"pixel_sigma_factor": 3.0})
    assert cfg.filter.noise_figures("lunanet", "synthetic").pixel_sigma_factor == 3.0


def test_the_shipped_tuning_file_is_well_formed():
    from importlib.resources import files

    path = files("lunanet.detect").joinpath("weights", registry.FILTER_TUNING_FILE)
    table = json.loads(path.read_text())
    for det, worlds in table["detectors"].items():
        assert det in registry.DETECTOR_NAMES and det != "truth"
        for world, e in worlds.items():
            assert world in ("real", "synthetic")
            for k in ("pixel_sigma_factor", "catalog_error_factor"):
                assert 0 < e[k] <= 10
            prov = e["provenance"]
            assert prov["command"].startswith("python -m benchmarks.tune_filter")
            assert all(s >= 100 for s in prov["seeds"])  # never the Monte Carlo's seeds
            assert prov["chosen"]["final_pos_err_m_mean"] <= prov["untuned"][
                "final_pos_err_m_mean"] + 0.1


@pytest.mark.parametrize("value", [0, -1.0, 20.0, "nan"])
def test_bad_factors_are_refused_with_what_is_accepted(value):
    with pytest.raises(ConfigError, match="pixel_sigma_factor"):
        load_config(world="synthetic",
                    filter={"pixel_sigma_factor": float(value) if value == "nan" else value})
    with pytest.raises(ConfigError, match="catalog_error_factor"):
        load_config(world="synthetic",
                    filter={"catalog_error_factor": float(value) if value == "nan" else value})


def test_scaled_catalog_error_model():
    m = CatalogErrorModel(SourceError(100.0, 0.05), SourceError(200.0, 0.0))
    assert m.scaled(2.0) == CatalogErrorModel(SourceError(200.0, 0.1), SourceError(400.0, 0.0))
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ConfigError, match="factor"):
            m.scaled(bad)


def test_tuning_moves_the_filter_and_leaves_the_bound(tmp_path):
    """One short trial of the truth detector: a larger assumed noise changes the estimate and
    the filter's sigma but not the bound (the bound is of the noise the detections have)."""
    base = 'frames = 5\ndetectors = ["truth"]\nbrightness = [1.0]\nworld = "synthetic"\n'
    p = tmp_path / "s.toml"
    p.write_text(base)
    plain = run_trial(load_config(p), "truth", 1.0, 3)
    p.write_text(base + "[filter]\npixel_sigma_factor = 4.0\n")
    tuned = run_trial(load_config(p), "truth", 1.0, 3)
    assert tuned.craters_matched.sum() > 0
    np.testing.assert_allclose(tuned.bound_position_rms_m, plain.bound_position_rms_m)
    assert np.all(tuned.position_sigma_m[-1] > plain.position_sigma_m[-1])
    assert not np.allclose(tuned.position_error_m[-1], plain.position_error_m[-1])
