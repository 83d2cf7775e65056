"""Probes of issue 18 item 7: bad config and API values give one clear error, never a silent
wrong result (each probe failed before its fix)."""

import math

import numpy as np
import pytest

from lunanet.camera import Camera, nadir_pose
from lunanet.cli import main
from lunanet.errors import ConfigError, GeometryError, ImageError
from lunanet.nav.ekf import CraterEKF, CraterObservation
from lunanet.nav.navigator import Navigator
from lunanet.orbit import circular_orbit_state, propagate, sample_initial_conditions
from lunanet.sim.persistence import RunStore
from lunanet.sim.scenario import ScenarioConfig

SIGMAS = [
    {"filter": {"pixel_sigma_px": math.inf}},
    {"filter": {"feature_sigma_m": math.inf}},
    {"filter": {"accel_sigma_m_s2": math.inf}},
    {"filter": {"init_position_sigma_m": math.inf}},
    {"filter": {"init_velocity_sigma_m_s": math.inf}},
    {"world": {"position_sigma_m": math.inf}},
    {"filter": {"catalog_error": {"head2010": {"s0_m": math.inf},
                                  "povilaitis2018": {"s0_m": 50.0}}}},
]


@pytest.mark.parametrize("data", SIGMAS)
def test_infinite_sigmas_are_refused(data):
    with pytest.raises(ConfigError, match="must be a finite number"):
        ScenarioConfig.from_dict(data)


@pytest.mark.parametrize(("data", "field"), [
    ({"filter": {"accel_sigma_m_s2": math.nan}}, "filter.accel_sigma_m_s2"),
    ({"world": {"position_sigma_m": math.nan}}, "world.position_sigma_m"),
    ({"dt_s": math.nan}, "dt_s"),
    ({"camera": {"fov_deg": math.nan}}, "camera.fov_deg"),
    ({"orbit": {"alt_km_min": math.nan}}, "orbit.alt_km_min"),
    ({"sun": {"elevation_deg_max": math.nan}}, "sun.elevation_deg_max"),
    ({"match": {"gate_chi2": math.nan}}, "match.gate_chi2"),
    ({"brightness": [1.0, math.nan]}, "brightness"),
])
def test_nan_names_the_field_and_says_finite(data, field):
    with pytest.raises(ConfigError) as info:
        ScenarioConfig.from_dict(data)
    msg = str(info.value)
    assert f"{field} must be a finite number" in msg, msg
    assert "greater than" not in msg and "less than" not in msg


@pytest.mark.parametrize("dt", [1e9, 61.0, 0.0, -1.0])
def test_scenario_dt_out_of_range_is_refused(dt):
    with pytest.raises(ConfigError, match="dt_s"):
        ScenarioConfig.from_dict({"dt_s": dt})


def test_scenario_dt_in_range_is_accepted():
    assert ScenarioConfig.from_dict({"dt_s": 60.0}).dt_s == 60.0


def test_unvalidated_config_never_reaches_the_run_folder(tmp_path):
    bad = ScenarioConfig().model_copy(update={"dt_s": math.inf})  # skips validation
    with pytest.raises(ConfigError, match="dt_s"):
        RunStore(tmp_path / "run", bad)
    assert not (tmp_path / "run" / "config.toml").exists()
    RunStore(tmp_path / "run", ScenarioConfig())  # the corrected config takes the folder
    assert (tmp_path / "run" / "config.toml").is_file()


def _navigator(frames=2):
    ic = sample_initial_conditions(3)
    tr = propagate(*circular_orbit_state(ic), n_frames=frames, dt=2.5)

    class Blind:
        name = "blind"

        def detect(self, image):
            return []

    nav = Navigator(Camera(), None, Blind(), position=tr.position[0], velocity=tr.velocity[0])
    return nav, nadir_pose(tr.position[0], tr.velocity[0]).R


def test_navigator_refuses_a_huge_dt():
    nav, att = _navigator()
    nav.step(np.zeros((256, 256), np.uint8), np.zeros(3), 0.0, att)
    with pytest.raises(GeometryError, match="dt"):
        nav.step(np.zeros((256, 256), np.uint8), np.zeros(3), 1e9, att)


def test_navigator_refuses_an_image_not_of_the_camera():
    nav, att = _navigator()
    with pytest.raises(ImageError, match=r"300x200.*256x256"):
        nav.step(np.zeros((200, 300), np.uint8), np.zeros(3), 0.0, att)


def test_crater_ids_are_one_type_in_the_filter():
    ic = sample_initial_conditions(3)
    tr = propagate(*circular_orbit_state(ic), n_frames=2, dt=2.5)
    pose = nadir_pose(tr.position[0], tr.velocity[0])
    ground = tr.position[0] * (1.0 - 100e3 / np.linalg.norm(tr.position[0]))
    ekf = CraterEKF(tr.velocity[0], tr.position[0], np.diag([1.0] * 3 + [1e6] * 3), Camera())
    ekf.update(pose.R, [CraterObservation(np.int64(11362), [127.5, 127.5], ground)])
    ekf.update(pose.R, [("11362", [127.5, 127.5], ground)])
    assert ekf.feature_ids == (11362,) and type(ekf.feature_ids[0]) is int
    assert ekf.has_feature("11362") and ekf.has_feature(np.int32(11362))
    for bad in ("far side", 1.5, True, None):
        with pytest.raises(GeometryError, match="catalog_id"):
            CraterObservation(bad, [127.5, 127.5], ground)


@pytest.mark.parametrize(("option", "value", "expect"), [
    ("--scheduler", "notaurl", "--scheduler"),
    ("--scheduler", "tcp://host", "--scheduler"),
    ("--scheduler", "host:99999", "--scheduler"),
    ("--workers", "0", "--workers"),
    ("--workers", "-3", "--workers"),
])
def test_montecarlo_cli_refuses_bad_options_fast(tmp_path, capsys, option, value, expect):
    out = tmp_path / "run"
    argv = ["montecarlo", "--out", str(out), "--world", "synthetic", "--trajectories", "1",
            "--frames", "2", "--detectors", "truth", "--brightness", "1.0", "--quiet",
            option, value]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expect in err and value in err, err
    assert not out.exists()


def test_demo_cli_refuses_zero_workers(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--world", "synthetic", "--quiet",
                 "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err


def test_scenario_and_navigator_share_one_dt_bound():
    from lunanet.nav.navigator import MAX_DT_S as NAV_MAX
    from lunanet.sim.scenario import MAX_DT_S

    assert MAX_DT_S == NAV_MAX == 60.0
