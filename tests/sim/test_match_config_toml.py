"""The scenario TOML's ``[match]`` section reaches the navigator's MatchConfig (issue 17)."""

import dataclasses

import pytest

from lunanet.errors import ConfigError
from lunanet.match import MatchConfig
from lunanet.sim.scenario import MatchSection, ScenarioConfig, load_config
from lunanet.sim.trial import TrajectorySetup, run_trial

# Measured before [match] existed (``ScenarioConfig().digest()`` and with world "synthetic"):
# run folders written then must keep these.
DEFAULT_DIGEST = "659c60ac53beadab0210b48ccd6ae6cccf92e72f7e6b79a8f83da5ef31b0a322"
SYNTHETIC_DIGEST = "7e7f2fd5d1b4ac64d9c4b74bdd49bed5c0711c715a0064d060dfea3a1300e049"

_HEAD = 'frames = 4\ndetectors = ["truth"]\nbrightness = [1.0]\nworld = "synthetic"\n'


def _toml(tmp_path, text: str):
    p = tmp_path / "s.toml"
    p.write_text(_HEAD + text)
    return load_config(p)


def test_section_mirrors_match_config_less_the_noise_figures():
    noise = {"detection_sigma_px", "catalog_sigma_m"}
    mc = {f.name: f.default for f in dataclasses.fields(MatchConfig)}
    assert set(MatchSection.model_fields) == set(mc) - noise
    assert MatchSection().model_dump() == {k: v for k, v in mc.items() if k not in noise}
    assert MatchSection().match_config() == MatchConfig()


def test_toml_match_value_reaches_the_navigator(tmp_path):
    cfg = _toml(tmp_path, "[filter]\npixel_sigma_px = 1.5\nfeature_sigma_m = 80.0\n"
                          "[match]\ngate_chi2 = 20.0\nransac_max_trials = 50\n"
                          "allow_single = false\n")
    m = TrajectorySetup(cfg, 3).navigator_config("truth").match
    assert (m.gate_chi2, m.ransac_max_trials, m.allow_single) == (20.0, 50, False)
    # The noise figures still come from [filter] only.
    assert (m.detection_sigma_px, m.catalog_sigma_m) == (1.5, 80.0)
    assert m.vote_chi2 == MatchConfig().vote_chi2
    # Without [match]: MatchConfig's defaults.
    base = TrajectorySetup(_toml(tmp_path, ""), 3).navigator_config("truth").match
    assert base == MatchConfig()


def test_flown_trial_uses_the_match_section(tmp_path):
    # Predicting no crater smaller than 10^4 px leaves nothing to match.
    base = run_trial(_toml(tmp_path, ""), "truth", 1.0, 3)
    none = run_trial(_toml(tmp_path, "[match]\nmin_diameter_px = 1e4\n"), "truth", 1.0, 3)
    assert base.craters_matched.sum() > 0
    assert none.craters_matched.sum() == 0


@pytest.mark.parametrize("text, where", [
    ("gate_chi2 = nan", "match.gate_chi2"),
    ("vote_chi2 = inf", "match.vote_chi2"),
    ("margin_sigma = -1.0", "match.margin_sigma"),
    ("min_inliers = 2", "match.min_inliers"),
    ("ransac_max_trials = 2.5", "match.ransac_max_trials"),
    ("allow_single = 1", "match.allow_single"),
    ("detection_sigma_px = 2.0", "match.detection_sigma_px"),  # noise: set in [filter]
    ("gate = 3.0", "match.gate"),
])
def test_bad_match_value_is_a_one_line_error(tmp_path, text, where):
    with pytest.raises(ConfigError) as exc:
        _toml(tmp_path, f"[match]\n{text}\n")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("invalid scenario config: ") and where in msg


def test_default_digest_and_toml_are_unchanged():
    assert ScenarioConfig().digest() == DEFAULT_DIGEST
    assert ScenarioConfig(world="synthetic").digest() == SYNTHETIC_DIGEST
    assert ScenarioConfig(match=MatchSection()).digest() == DEFAULT_DIGEST
    assert "match" not in ScenarioConfig().to_toml()
    # A setting that differs changes the digest; one equal to the default does not.
    assert ScenarioConfig(match={"gate_chi2": 20.0}).digest() != DEFAULT_DIGEST
    assert ScenarioConfig(match={"gate_chi2": 16.27}).digest() == DEFAULT_DIGEST


def test_save_load_round_trip(tmp_path):
    cfg = ScenarioConfig(match={"gate_chi2": 20.0, "min_ransac_pairs": 5,
                                "ignore_outside_image": False, "max_affine_distortion": 0.05})
    p = tmp_path / "c.toml"
    cfg.save(p)
    back = load_config(p)
    assert back == cfg and back.digest() == cfg.digest()
    assert back.match.match_config() == MatchConfig(gate_chi2=20.0, min_ransac_pairs=5,
                                                    ignore_outside_image=False,
                                                    max_affine_distortion=0.05)
