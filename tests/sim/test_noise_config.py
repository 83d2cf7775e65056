"""The navigator's noise figures in the scenario config: one source each, TOML-overridable."""

import numpy as np
import pytest

from lunanet.errors import ConfigError
from lunanet.nav.noise import MEASURED_REAL_CATALOG_ERROR, CatalogErrorModel, SourceError
from lunanet.sim.persistence import trials_equal
from lunanet.sim.scenario import ScenarioConfig, load_config
from lunanet.sim.trial import TrajectorySetup, run_trial

TABLE = "[filter.catalog_error]\nhead2010 = { s0_m = 1400.0, k_radius = 0.03 }\n" \
        "povilaitis2018 = { s0_m = 150.0, k_radius = 0.07 }\n"


def test_defaults_pick_the_measured_model_of_each_detector_and_world():
    f = ScenarioConfig().filter
    assert f.catalog_error is None
    assert f.catalog_error_model("lunanet", "real") is MEASURED_REAL_CATALOG_ERROR["lunanet"]
    assert f.catalog_error_model("trinary", "real") is MEASURED_REAL_CATALOG_ERROR["trinary"]
    # The truth detector reads the true rims themselves: the constant feature_sigma_m.
    assert f.catalog_error_model("truth", "real") is None
    assert f.catalog_error_model("truth", "synthetic") is None
    # Synthetic world: the world's catalog error (feature_sigma_m) plus the detector's own
    # measured per-crater offset, in quadrature.
    syn = f.catalog_error_model("lunanet", "synthetic")
    assert syn is not None and not syn.is_constant
    assert syn.head2010.s0_m >= f.feature_sigma_m and syn.povilaitis2018.s0_m >= f.feature_sigma_m


def test_toml_table_is_the_default_entry_and_detector_entries_win(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(TABLE)
    cfg = load_config(p)
    want = CatalogErrorModel(SourceError(1400.0, 0.03), SourceError(150.0, 0.07))
    for det in ("lunanet", "trinary", "truth"):
        for world in ("real", "synthetic"):
            assert cfg.filter.catalog_error_model(det, world) == want
    p.write_text("[filter.catalog_error.trinary]\nhead2010 = { s0_m = 10.0 }\n"
                 "povilaitis2018 = { s0_m = 20.0 }\n"
                 "[filter.catalog_error.default]\nhead2010 = { s0_m = 30.0 }\n"
                 "povilaitis2018 = { s0_m = 40.0 }\n")
    cfg = load_config(p)
    assert cfg.filter.catalog_error_model("trinary", "real").head2010.s0_m == 10.0
    assert cfg.filter.catalog_error_model("lunanet", "real").povilaitis2018.s0_m == 40.0
    # Round trip through TOML.
    q = tmp_path / "t.toml"
    cfg.save(q)
    assert load_config(q) == cfg


@pytest.mark.parametrize(
    "text, words",
    [
        ("[filter.catalog_error.hubble]\nhead2010 = { s0_m = 1.0 }\n"
         "povilaitis2018 = { s0_m = 1.0 }\n", "unknown catalog_error key"),
        ("[filter.catalog_error]\nhead2010 = { s0_m = 1.0 }\n", "povilaitis2018"),
        ("[filter.catalog_error]\nhead2010 = { s0_m = 0.0 }\npovilaitis2018 = { s0_m = 1.0 }\n",
         "s0_m or k_radius"),
        ("[filter.catalog_error]\nhead2010 = { s0_m = 1.0, k_radius = 2.0 }\n"
         "povilaitis2018 = { s0_m = 1.0 }\n", "k_radius"),
        ("[filter.catalog_error]\nhead2010 = { s0_m = 1.0, k = 0.1 }\n"
         "povilaitis2018 = { s0_m = 1.0 }\n", "k"),
    ],
)
def test_bad_catalog_error_tables(tmp_path, text, words):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words):
        load_config(p)


def test_digest_of_a_config_without_a_model_is_unchanged():
    import hashlib
    import json

    # The truth detector with its figures in the TOML: nothing measured enters the digest.
    cfg = load_config(world="synthetic", detectors=("truth",),
                      filter={"pixel_sigma_px": 1.0})
    data = cfg.model_dump(mode="json", exclude_none=True)
    assert "catalog_error" not in data["filter"]
    del data["world"]["kind"]
    del data["match"]  # a [match] at its defaults is not hashed either
    del data["faults"], data["recovery"]  # nor [faults] and [recovery] at theirs (issue 16)
    del data["map"]  # nor [map] at its default, the Head + Povilaitis map (issue 26)
    del data["trajectory"], data["attitude"]  # nor the orbit and the exact attitude (issue 27)
    del data["world"]["track_region"]  # nor the wac track region at its default (issue 30)
    del data["camera"]["off_nadir_deg"], data["camera"]["off_nadir_azimuth_deg"]  # nor nadir
    assert cfg.measured_noise_figures() == {}
    assert cfg.digest() == hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def test_digest_holds_the_measured_figures_it_uses():
    """A figure that comes from the package's measurement, not from the TOML, is part of the
    digest: a re-fit of the measured noise must not mix with older trials on resume."""
    cfg = load_config(world="synthetic", detectors=("lunanet",))
    figs = cfg.measured_noise_figures()
    assert set(figs) == {"lunanet"}
    assert figs["lunanet"]["pixel_sigma_px"] == cfg.filter.noise_figures(
        "lunanet", "synthetic").pixel_sigma_px
    given = load_config(world="synthetic", detectors=("lunanet",),
                        filter={"pixel_sigma_px": figs["lunanet"]["pixel_sigma_px"]})
    assert given.measured_noise_figures()["lunanet"].keys() == figs["lunanet"].keys()
    assert load_config(world="synthetic", detectors=("lunanet",),
                       filter={"pixel_sigma_px": 2.0}).digest() != cfg.digest()


def test_default_figures_are_the_detectors_measured_ones_and_toml_overrides_each(tmp_path):
    from lunanet.detect.registry import measured_noise

    head = 'frames = 3\ndetectors = ["lunanet"]\nbrightness = [1.0]\nworld = "synthetic"\n'
    p = tmp_path / "s.toml"
    p.write_text(head)
    # the figures themselves (what the bound uses; the filter's tuning: test_filter_tuning.py)
    nc = TrajectorySetup(load_config(p), 2).navigator_config("lunanet", tuned=False)
    want = measured_noise("lunanet", "synthetic")
    assert nc.ekf.pixel_sigma_px == nc.match.detection_sigma_px == want["pixel_sigma_px"]
    assert nc.match.diameter_sigma_frac == want["diameter_sigma_frac"]
    assert nc.catalog_error.povilaitis2018.k_radius == want["landmark"]["povilaitis2018"][
        "k_radius"]
    assert load_config(p).filter.noise_figures("lunanet", "synthetic").sun_bias_over_r == \
        want["sun_bias_over_r"]
    p.write_text(head + "[filter]\npixel_sigma_px = 0.31\nsun_bias_over_r = 0.0\n"
                 "pixel_sigma_factor = 1\ncatalog_error_factor = 1\n"
                 "[match]\ndiameter_sigma_frac = 0.2\n" + TABLE)
    cfg = load_config(p)
    nc = TrajectorySetup(cfg, 2).navigator_config("lunanet")
    assert nc.ekf.pixel_sigma_px == nc.match.detection_sigma_px == 0.31
    assert nc.match.diameter_sigma_frac == 0.2
    assert nc.catalog_error.head2010 == SourceError(1400.0, 0.03)
    fig = cfg.filter.noise_figures("lunanet", "synthetic", cfg.match)
    assert fig.sources["pixel_sigma_px"] == "config [filter]"
    assert fig.sources["diameter_sigma_frac"] == "config [match]"
    assert fig.sources["catalog_error"] == "config [filter.catalog_error]"
    assert fig.sources["sun_bias_over_r"] == "config [filter]" and fig.sun_bias_over_r == 0.0
    assert fig.provenance is None and cfg.measured_noise_figures() == {}
    # where a figure is measured, the record says so and carries the measurement's provenance
    fig = load_config(world="synthetic").filter.noise_figures("lunanet", "synthetic")
    assert fig.sources["pixel_sigma_px"].startswith("measured lunanet/synthetic")
    assert fig.provenance["weights_sha256"] and fig.provenance["command"]


def test_navigator_config_takes_every_noise_figure_from_the_filter_table(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('frames = 3\ndetectors = ["truth"]\nbrightness = [1.0]\nworld = "synthetic"\n'
                 "[filter]\npixel_sigma_px = 0.7\nfeature_sigma_m = 80.0\n")
    setup = TrajectorySetup(load_config(p), 2)
    nc = setup.navigator_config("truth")
    assert nc.ekf.pixel_sigma_px == nc.match.detection_sigma_px == 0.7
    assert (nc.ekf.feature_sigma_horizontal_m == nc.ekf.feature_sigma_vertical_m
            == nc.match.catalog_sigma_m == 80.0)
    assert nc.catalog_error is None
    p.write_text(p.read_text() + TABLE.replace("[filter.catalog_error]",
                                               "[filter.catalog_error.truth]"))
    nc = TrajectorySetup(load_config(p), 2).navigator_config("truth")
    assert nc.catalog_error.head2010 == SourceError(1400.0, 0.03)


def test_constant_model_flies_bit_for_bit_like_the_default_and_bigger_priors_loosen_the_bound(
        tmp_path):
    base = 'frames = 6\ndetectors = ["truth"]\nbrightness = [1.0]\nworld = "synthetic"\n'
    p = tmp_path / "s.toml"
    p.write_text(base)
    plain = run_trial(load_config(p), "truth", 1.0, 2)
    p.write_text(base + "[filter.catalog_error]\nhead2010 = { s0_m = 100.0 }\n"
                 "povilaitis2018 = { s0_m = 100.0 }\n")
    const = run_trial(load_config(p), "truth", 1.0, 2)
    assert trials_equal(plain, const)
    p.write_text(base + TABLE)
    loose = run_trial(load_config(p), "truth", 1.0, 2)
    assert loose.craters_matched.sum() > 0
    # The bound's crater priors are the filter's: wider priors, a looser bound.
    assert np.all(loose.bound_position_rms_m[1:] >= plain.bound_position_rms_m[1:] - 1e-9)
    assert loose.bound_position_rms_m[-1] > plain.bound_position_rms_m[-1]


def test_scenario_source_names_are_the_catalogs():
    from lunanet.catalog import SOURCES
    from lunanet.sim import scenario

    assert scenario._SOURCES == SOURCES
