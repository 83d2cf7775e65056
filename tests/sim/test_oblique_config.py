"""Issue 27 item 3: the ``[camera]`` tilt settings, their options, their refusals, and the
nadir defaults left as they were."""

import json

import numpy as np
import pytest

from lunanet.camera import nadir_pose
from lunanet.errors import ConfigError
from lunanet.sim.scenario import ScenarioConfig, load_config
from lunanet.sim.trial import OBLIQUE_SHAPE_DIFFERENCE, TrajectorySetup

# The digests pinned by tests/sim/test_descent.py (measured before issue 27).
ORBIT_DIGEST = "90b655c310ae2f40ec49ee2d6b2c5921c9700c08bbc4a4e3a4e6e7d6bb7ed360"


def test_nadir_default_leaves_the_digest_and_the_toml_unchanged():
    cfg = ScenarioConfig()
    assert cfg.camera.off_nadir_deg == 0.0 and cfg.camera.off_nadir_azimuth_deg == 0.0
    assert cfg.digest() == ORBIT_DIGEST
    assert ScenarioConfig(camera={"off_nadir_deg": 0.0}).digest() == ORBIT_DIGEST
    assert "off_nadir" not in cfg.to_toml()
    tilted = load_config(off_nadir_deg=30.0)
    assert tilted.digest() != ORBIT_DIGEST and "off_nadir_deg = 30.0" in tilted.to_toml()


def test_toml_cli_and_python_give_the_same_tilt(tmp_path):
    p = tmp_path / "o.toml"
    p.write_text("[camera]\noff_nadir_deg = 45.0\noff_nadir_azimuth_deg = 90.0\n")
    a = load_config(p)
    b = load_config(off_nadir_deg=45.0, off_nadir_azimuth_deg=90.0)
    c = ScenarioConfig(camera={"off_nadir_deg": 45, "off_nadir_azimuth_deg": 90})
    assert a == b == c and a.digest() == b.digest() == c.digest()
    assert load_config(p, off_nadir_deg=10.0).camera.off_nadir_azimuth_deg == 90.0
    back = tmp_path / "back.toml"
    a.save(back)
    assert load_config(back) == a


@pytest.mark.parametrize("value", [45.01, -5.0, "steep", float("nan")])
def test_bad_tilt_is_a_one_line_error(value):
    with pytest.raises(ConfigError) as exc:
        load_config(off_nadir_deg=value)
    msg = str(exc.value)
    assert "off_nadir_deg" in msg and "\n" not in msg


def test_cli_refuses_a_bad_tilt_in_one_line(capsys):
    from lunanet.cli import main

    for bad in ("50", "abc"):
        code = main(["navigate", "--world", "synthetic", "--detector", "truth", "--frames", "3",
                     "--off-nadir-deg", bad, "--quiet"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and "Traceback" not in err, err
        assert "off-nadir-deg" in err or "off_nadir_deg" in err, err


def test_montecarlo_takes_the_tilt_options(tmp_path, capsys):
    from lunanet.cli import main

    code = main(["montecarlo", "--world", "synthetic", "--trajectories", "1", "--frames", "3",
                 "--detectors", "truth", "--brightness", "1.0", "--off-nadir-deg", "46",
                 "--off-nadir-azimuth-deg", "10", "--out", str(tmp_path / "mc"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "off_nadir_deg" in err, err


def test_trial_setup_tilts_the_poses_and_the_matcher():
    nadir = TrajectorySetup(load_config(world="synthetic", frames=4), 3)
    for p, r, v in zip(nadir.poses, nadir.trajectory.position, nadir.trajectory.velocity,
                       strict=True):
        assert np.array_equal(p.R, nadir_pose(r, v).R)  # nadir: bit for bit
    assert nadir.navigator_config("truth").match.max_shape_difference == 0.0
    tilted = TrajectorySetup(load_config(world="synthetic", frames=4, off_nadir_deg=30.0), 3)
    ang = [np.degrees(np.arccos(np.clip(-p.R[2] @ p.position / np.linalg.norm(p.position),
                                        -1, 1))) for p in tilted.poses]
    np.testing.assert_allclose(ang, 30.0, atol=1e-9)
    assert tilted.navigator_config("truth").match.max_shape_difference == \
        OBLIQUE_SHAPE_DIFFERENCE


def test_navigate_oblique_records_the_tilt(tmp_path):
    from lunanet.cli import main

    js = tmp_path / "o.json"
    base = ["navigate", "--world", "synthetic", "--detector", "truth", "--frames", "4",
            "--seed", "1", "--json", str(js), "--quiet"]
    assert main(base) == 0
    assert "camera" not in json.loads(js.read_text())
    assert main(base + ["--off-nadir-deg", "30", "--off-nadir-azimuth-deg", "90"]) == 0
    rec = json.loads(js.read_text())
    assert rec["camera"]["off_nadir_deg"] == 30.0
    assert rec["camera"]["off_nadir_azimuth_deg"] == 90.0
    assert rec["camera"]["max_shape_difference"] == OBLIQUE_SHAPE_DIFFERENCE
    assert rec["craters_per_frame"] > 0


def test_footprint_margin_of_a_tilted_camera_reaches_farther():
    from lunanet.camera import Camera
    from lunanet.coverage import LOWEST_GROUND_M, footprint_margin_deg
    from lunanet.moon import RADIUS_M

    cam = Camera()
    nadir = footprint_margin_deg(cam, 100.0)
    assert footprint_margin_deg(cam, 100.0, 0.0) == nadir
    m15, m45 = footprint_margin_deg(cam, 100.0, 15.0), footprint_margin_deg(cam, 100.0, 45.0)
    horizon = np.degrees(np.arccos((RADIUS_M + LOWEST_GROUND_M) / (RADIUS_M + 100e3)))
    assert nadir < m15 < m45 <= horizon + 1e-9
