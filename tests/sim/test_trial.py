import numpy as np
import pytest

from lunanet import moon
from lunanet.coverage import footprint_margin_deg
from lunanet.errors import ConfigError
from lunanet.orbit import inside_coverage
from lunanet.sim.persistence import trials_equal
from lunanet.sim.scenario import load_config
from lunanet.sim.trial import (
    TrajectorySetup,
    run_trajectory_group,
    run_trial,
    sun_at,
    trial_world_info,
)


@pytest.fixture(scope="module")
def cfg():
    return load_config(frames=5, init="perturbed", detectors=("truth",), brightness=(0.7, 1.0),
                       world="synthetic")


def test_trial_is_deterministic_and_group_equals_single(cfg):
    group = run_trajectory_group(cfg, 2, ["truth"], [0.7, 1.0])
    again = run_trial(cfg, "truth", 1.0, 2)
    assert trials_equal(group[1], again)
    assert group[0].brightness == 0.7 and group[1].brightness == 1.0
    # Same trajectory, IMU noise and initial error for every pair: the truth detector ignores
    # the image, so its two brightness levels must give the same numbers.
    np.testing.assert_array_equal(group[0].position_error_m, group[1].position_error_m)
    r = group[1]
    assert r.frames == 5 and r.position_error_m.shape == (5, 3)
    assert np.all(np.isfinite(r.nees)) and np.all(r.bound_position_rms_m > 0)
    assert r.craters_detected.sum() > 0 and r.craters_matched.sum() > 0
    s = r.summary()
    for key in (
        "final_position_error_m",
        "final_velocity_error_m_s",
        "mean_track_length",
        "craters_per_frame",
        "distinct_craters",
        "false_matches",
        "nees_mean",
    ):
        assert key in s


def test_different_seeds_fly_different_trajectories(cfg):
    a = TrajectorySetup(cfg, 1)
    b = TrajectorySetup(cfg, 2)
    assert not np.allclose(a.trajectory.position[0], b.trajectory.position[0])
    assert np.linalg.norm(a.x0_position - a.trajectory.position[0]) > 10.0


def test_sun_elevation_is_local_and_in_range(cfg):
    s = TrajectorySetup(cfg, 4)
    mid = sun_at(s.sun_dir, s.trajectory.position[cfg.frames // 2])
    assert cfg.sun.elevation_deg_min <= mid.elevation_deg <= cfg.sun.elevation_deg_max
    first = sun_at(s.sun_dir, s.trajectory.position[0])
    assert abs(first.elevation_deg - mid.elevation_deg) < 2.0  # 5 frames: ~0.3 deg of arc


# -- the world switch --------------------------------------------------------------------------


def test_toml_world_reaches_the_trial(tmp_path):
    from lunanet.render.dem import SHIPPED_HELD_OUT_BOUNDS_DEG, SHIPPED_REGION_BOUNDS_DEG

    p = tmp_path / "s.toml"
    p.write_text('frames = 4\ndetectors = ["truth"]\nbrightness = [1.0]\nworld = "synthetic"\n')
    syn = load_config(p)
    assert syn.world.kind == "synthetic"
    s = TrajectorySetup(syn, 3)
    assert s.world.kind == "synthetic" and s.world_kind == "synthetic"
    assert run_trial(syn, "truth", 1.0, 3).meta["world"] == "synthetic"
    # The table form keeps the other world settings; the default world is the real one.
    p.write_text('frames = 4\ndetectors = ["truth"]\nbrightness = [1.0]\n'
                 '[world]\nkind = "real"\nseed = 2\n')
    real = load_config(p)
    assert (real.world.kind, real.world.seed) == ("real", 2)
    assert load_config(frames=4).world.kind == "real"
    assert load_config(p, world="synthetic").world.seed == 2  # the CLI override keeps it
    setup = TrajectorySetup(real, 3)
    assert setup.world.kind == "real"
    lat, lon = np.degrees(moon.vector_to_latlon(setup.trajectory.position)[:2])
    margin = footprint_margin_deg(setup.camera, float(setup.initial_conditions.alt_km))
    assert np.all(inside_coverage(lat, lon, setup.world.dem.bounds_deg(), margin_deg=margin))
    info = trial_world_info(real)
    assert info["world"] == "real" and info["terrain"]["files"]
    if info["terrain"]["source"] == "shipped region":
        assert info["terrain"]["bounds"] == [list(SHIPPED_REGION_BOUNDS_DEG),
                                             list(SHIPPED_HELD_OUT_BOUNDS_DEG)]
        # Trajectories stay in the demo region (the held-out one is for frame evaluations).
        assert np.all(inside_coverage(lat, lon, [SHIPPED_REGION_BOUNDS_DEG], margin_deg=margin))


def test_real_trial_keeps_its_frames_on_the_dem(monkeypatch):
    monkeypatch.delenv("LUNANET_DEM_DIR", raising=False)
    cfg = load_config(frames=3, detectors=("truth",), brightness=(1.0,), world="real")
    r = run_trial(cfg, "truth", 1.0, 1)
    assert r.meta["world"] == "real" and r.frames == 3
    assert np.all(np.isfinite(r.position_error_m))
    setup = TrajectorySetup(cfg, 1)
    from lunanet.coverage import frame_covered

    assert all(frame_covered(setup.world, p, setup.camera) for p in setup.poses)


def test_unknown_world_and_a_dem_too_small(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="unknown world 'moon2'"):
        load_config(world="moon2")
    p = tmp_path / "s.toml"
    p.write_text('world = "mars"\n')
    with pytest.raises(ConfigError, match="world.kind"):
        load_config(p)
    # 40 minutes of orbit cannot stay over the shipped 32 x 32 deg region.
    monkeypatch.delenv("LUNANET_DEM_DIR", raising=False)
    cfg = load_config(frames=1000, detectors=("truth",), brightness=(1.0,), world="real")
    with pytest.raises(ConfigError, match="too small for this scenario"):
        TrajectorySetup(cfg, 0)


def test_digest_includes_the_world_kind_and_keeps_old_digests():
    import hashlib
    import json

    # Every noise figure in the config (issue 15: measured figures in use enter the digest).
    given = {"detectors": ("truth",), "filter": {"pixel_sigma_px": 1.0}}
    syn = load_config(world="synthetic", **given)
    real = load_config(world="real", **given)
    assert syn.digest() != real.digest()
    # A run folder written before the switch hashed the config without world.kind.
    old = syn.model_dump(mode="json", exclude_none=True)
    del old["world"]["kind"]
    del old["match"]  # a [match] at its defaults is not hashed either (issue 17)
    del old["faults"], old["recovery"]  # nor [faults] and [recovery] at theirs (issue 16)
    del old["map"]  # nor [map] at its default, the Head + Povilaitis map (issue 26)
    del old["trajectory"], old["attitude"]  # nor the orbit and the exact attitude (issue 27)
    del old["world"]["track_region"]  # nor the wac track region at its default (issue 30)
    del old["camera"]["off_nadir_deg"], old["camera"]["off_nadir_azimuth_deg"]  # nor nadir
    legacy = hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()
    assert syn.digest() == legacy
