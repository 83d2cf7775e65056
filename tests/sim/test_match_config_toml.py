"""The scenario TOML's ``[match]`` section reaches the navigator's MatchConfig (issue 17)."""

import dataclasses

import pytest

from lunanet.detect.truth import TruthDetector
from lunanet.errors import ConfigError
from lunanet.match import MatchConfig
from lunanet.sim.scenario import MatchSection, ScenarioConfig, load_config
from lunanet.sim.trial import TrajectorySetup, run_trial

# Measured before [match] existed (``ScenarioConfig().digest()`` and with world "synthetic"):
# run folders written then must keep these where they fly the same figures. Since issue 15 the
# default noise figures are the detectors' measured ones (part of the digest), so the
# defaults' digests moved; a config that gives every figure the old code used keeps its digest.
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
    # diameter_sigma_frac not given: the detector's measured figure (issue 15), else 0.10
    assert MatchSection().model_dump() == {k: (None if k == "diameter_sigma_frac" else v)
                                           for k, v in mc.items() if k not in noise}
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
    # Without [match] and [filter]: MatchConfig's defaults, the truth detector's own noise.
    base = TrajectorySetup(_toml(tmp_path, ""), 3).navigator_config("truth").match
    assert base == dataclasses.replace(MatchConfig(), detection_sigma_px=TruthDetector().noise_px)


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
    # Measured figures in use: the digest moved, and holds them.
    assert ScenarioConfig().digest() != DEFAULT_DIGEST
    assert "measured_noise" not in ScenarioConfig().to_toml()
    assert "match" not in ScenarioConfig().to_toml()
    # The old code's figures given in full (pixel 1 px, diameter 10 %, the constant landmark
    # error; the truth detector has no measured landmark term): the old digest's form.
    old = {"filter": {"pixel_sigma_px": 1.0}, "detectors": ("truth",), "world": "synthetic"}
    base = ScenarioConfig(**old)
    assert base.measured_noise_figures() == {}
    assert ScenarioConfig(**old, match=MatchSection()).digest() == base.digest()
    # A setting that differs changes the digest; one equal to the default does not.
    assert ScenarioConfig(**old, match={"gate_chi2": 20.0}).digest() != base.digest()
    assert ScenarioConfig(**old, match={"gate_chi2": 16.27}).digest() == base.digest()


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
