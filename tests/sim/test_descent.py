"""Issue 27: the descent trajectory, its coverage refusal, star-tracker attitude errors, and
the orbit scenario's defaults left as they were."""

from types import SimpleNamespace

import numpy as np
import pytest

from lunanet import moon
from lunanet.camera import Camera
from lunanet.catalog.maps import lu_coverage
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav.ekf import small_rotation
from lunanet.orbit import DescentConditions, descent_orbit_state, propagate
from lunanet.sim.descent import check_descent_coverage, draw_attitude_errors, plan_descent
from lunanet.sim.scenario import DESCENT_FRAMES, ScenarioConfig, load_config

# Measured on the commit before issue 27 (fb6ec76): the orbit scenario's digests and TOML.
ORBIT_DIGEST = "90b655c310ae2f40ec49ee2d6b2c5921c9700c08bbc4a4e3a4e6e7d6bb7ed360"
ORBIT_SYNTHETIC_DIGEST = "a91f861bbebf1c30c3fe44ceaface8a0edac52d8cc2d660ae49a7cd377047af1"
ORBIT_TRUTH_DIGEST = "ba3ce60b20acfc0339a09a362e103df3c8645b8ec36bfb9b64296a6841f11102"


def _alt_km(pos):
    return (np.linalg.norm(pos, axis=-1) - moon.RADIUS_M) / 1e3


# ----------------------------------------------------------------------------- the ellipse
def test_descent_ellipse_reaches_its_periapsis_at_the_last_frame():
    frames, dt = 240, 2.5
    dc = DescentConditions(100.0, 20.0, -7.5, -7.5, 300.0, (frames - 1) * dt)
    assert dc.eccentricity == pytest.approx(80e3 / (2 * moon.RADIUS_M + 120e3))
    r0, v0 = descent_orbit_state(dc)
    # fly on 20 frames past the periapsis: the lowest point is the planned one, in time and place
    tr = propagate(r0, v0, n_frames=frames + 20, dt=dt, j2=0.0)
    alt = _alt_km(tr.position)
    assert int(np.argmin(alt)) == frames - 1
    assert alt[frames - 1] == pytest.approx(20.0, abs=1e-3)
    radial = np.sum(tr.position[frames - 1] * tr.velocity[frames - 1]) / np.linalg.norm(
        tr.position[frames - 1])
    assert abs(radial) < 1e-3  # m/s: the periapsis, not merely near it
    lat, lon, _ = moon.vector_to_latlon(tr.position[frames - 1])
    assert np.degrees(lat) == pytest.approx(-7.5, abs=1e-6)
    assert np.degrees(lon) == pytest.approx(-7.5, abs=1e-6)
    # the start: Kepler's equation 597.5 s before periapsis (about 26 km)
    assert 25.0 < alt[0] < 27.0 and np.all(np.diff(alt[:frames]) < 0)
    # the whole half-orbit from the apoapsis: the burn's altitude at the start
    half = DescentConditions(100.0, 20.0, 0.0, 0.0, 0.0, 0.5 * dc.period_s)
    assert _alt_km(descent_orbit_state(half)[0]) == pytest.approx(100.0, abs=1e-3)
    assert half.insertion_delta_v_m_s == pytest.approx(18.3, abs=0.1)


def test_descent_elements_are_checked():
    with pytest.raises(GeometryError, match="periapsis_alt_km <= apoapsis_alt_km"):
        DescentConditions(20.0, 100.0, 0.0, 0.0, 0.0, 60.0)
    with pytest.raises(GeometryError, match="half an orbit"):
        DescentConditions(100.0, 20.0, 0.0, 0.0, 0.0, 5000.0)


# ----------------------------------------------------------------------------- settings
def test_toml_cli_and_python_give_the_same_descent_settings(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text('[trajectory]\nkind = "descent"\n[attitude]\nstar_tracker = true\n')
    from_toml = load_config(p)
    from_cli = load_config(trajectory="descent", attitude_noise_deg=0.01,
                           attitude_bias_deg=0.02)
    from_api = ScenarioConfig(trajectory="descent", attitude={"star_tracker": True})
    assert from_toml == from_cli == from_api
    assert from_toml.frames == DESCENT_FRAMES and from_toml.trajectory.kind == "descent"
    assert from_toml.digest() == from_cli.digest() == from_api.digest()
    assert load_config(p, frames=100).frames == 100  # frames given anywhere wins
    back = tmp_path / "back.toml"
    from_toml.save(back)
    assert load_config(back) == from_toml


def test_orbit_defaults_are_unchanged():
    cfg = ScenarioConfig()
    assert cfg.digest() == ORBIT_DIGEST
    assert load_config(world="synthetic").digest() == ORBIT_SYNTHETIC_DIGEST
    old = {"filter": {"pixel_sigma_px": 1.0}, "detectors": ("truth",), "world": "synthetic"}
    assert ScenarioConfig(**old).digest() == ORBIT_TRUTH_DIGEST
    toml = cfg.to_toml()
    assert "[trajectory]" not in toml and "[attitude]" not in toml
    assert cfg.trajectory.kind == "orbit" and not cfg.attitude.star_tracker
    assert cfg.attitude.noise_rad == cfg.attitude.bias_rad == 0.0
    assert cfg.frames == 120


@pytest.mark.parametrize("kw, where", [
    ({"trajectory": "sideways"}, "unknown trajectory"),
    ({"attitude_noise_deg": -0.1}, "attitude.noise_deg"),
    ({"trajectory": {"kind": "descent", "periapsis_alt_km": 200.0}}, "periapsis_alt_km"),
])
def test_bad_descent_settings_are_one_line_errors(kw, where):
    with pytest.raises(ConfigError) as exc:
        if isinstance(kw.get("trajectory"), dict):
            ScenarioConfig.from_dict(kw)
        else:
            load_config(**kw)
    assert where in str(exc.value) and "\n" not in str(exc.value)


# ----------------------------------------------------------------------------- attitude errors
def test_attitude_error_statistics():
    noise, bias = np.radians(0.01), np.radians(0.02)
    draws = [draw_attitude_errors([s, 9], 200, noise_rad=noise, bias_rad=bias)
             for s in range(400)]
    b = np.degrees(np.array([d.bias for d in draws]))  # (400, 3): one bias per trajectory
    n = np.degrees(np.concatenate([d.noise for d in draws]))  # (80000, 3)
    # 1-sigma of the sample std of 1200 normal draws is 2 %; of 240,000 draws 0.15 %
    assert np.std(b) == pytest.approx(0.02, rel=0.08)
    assert abs(np.mean(b)) < 4 * 0.02 / np.sqrt(b.size)
    assert np.std(n) == pytest.approx(0.01, rel=0.01)
    assert abs(np.mean(n)) < 4 * 0.01 / np.sqrt(n.size)
    # the bias is constant along a trajectory, the noise white (no frame-to-frame correlation)
    one = draws[0]
    corr = np.corrcoef(one.noise[:-1].ravel(), one.noise[1:].ravel())[0, 1]
    assert abs(corr) < 4 / np.sqrt(one.noise[:-1].size)
    # seeded: same key, same bits; another key, another bias
    again = draw_attitude_errors([0, 9], 200, noise_rad=noise, bias_rad=bias)
    assert np.array_equal(again.bias, one.bias) and np.array_equal(again.noise, one.noise)
    assert not np.array_equal(draws[1].bias, one.bias)


def test_told_attitude_is_off_by_the_error():
    err = draw_attitude_errors([3, 9], 5, noise_rad=np.radians(0.5), bias_rad=np.radians(1.0))
    rng = np.random.default_rng(0)
    true = small_rotation(rng.normal(size=3))
    told = err.told(2, true)
    np.testing.assert_allclose(small_rotation(err.error(2)) @ told, true, atol=1e-12)
    angle = np.degrees(np.arccos((np.trace(told @ true.T) - 1) / 2))
    assert angle == pytest.approx(np.degrees(np.linalg.norm(err.error(2))), rel=1e-6)


# ----------------------------------------------------------------------------- coverage refusal
def _lu_world():
    """A world whose dense map is LU1319381's present tiles (no files needed)."""
    cov = lu_coverage()
    return SimpleNamespace(kind="synthetic", catalog=SimpleNamespace(coverage=cov, complete=cov))


def _descent_config(**trajectory):
    return ScenarioConfig(trajectory={"kind": "descent", **trajectory}, world="synthetic",
                          frames=120)


def test_descent_over_a_missing_map_tile_is_refused():
    camera = Camera()
    # ends over the block, flying in from the east: across LU's missing tile 30S-0 N 0-30 E
    dc = DescentConditions(100.0, 20.0, -7.5, -1.5, 270.0, 119 * 2.5)
    r0, v0 = descent_orbit_state(dc)
    tr = propagate(r0, v0, n_frames=120, dt=2.5, j2=0.0)
    with pytest.raises(ConfigError) as exc:
        check_descent_coverage(_lu_world(), camera, tr)
    msg = str(exc.value)
    assert "descent frame 0" in msg and "no craters" in msg and "\n" not in msg
    # the same descent flown in from the north-west is covered all along
    dc = DescentConditions(100.0, 20.0, -7.5, -7.5, 135.0, 119 * 2.5)
    r0, v0 = descent_orbit_state(dc)
    check_descent_coverage(_lu_world(), camera,
                           propagate(r0, v0, n_frames=120, dt=2.5, j2=0.0))


def test_plan_descent_refuses_or_finds_a_covered_heading():
    camera, world = Camera(), _lu_world()
    rng = np.random.default_rng([0, 0])
    fixed = _descent_config(periapsis_lat_deg=-7.5, periapsis_lon_deg=-1.5, heading_deg=270.0)
    with pytest.raises(ConfigError, match="refused"):
        plan_descent(fixed, 0, rng, world, camera)
    # a periapsis inside the missing tile: no heading can help
    lost = _descent_config(periapsis_lat_deg=-10.0, periapsis_lon_deg=10.0)
    with pytest.raises(ConfigError, match="no heading"):
        plan_descent(lost, 0, np.random.default_rng([0, 0]), world, camera)
    # a drawn heading: the descent it returns is covered, the periapsis inside the block
    dc, tr = plan_descent(_descent_config(), 4, np.random.default_rng([4, 0]), world, camera)
    check_descent_coverage(world, camera, tr)
    assert -14.0 <= dc.periapsis_lat_deg <= -1.0 and -14.0 <= dc.periapsis_lon_deg <= -1.0
    assert _alt_km(tr.position[-1]) == pytest.approx(20.0, abs=1e-3)


# ----------------------------------------------------------------------------- command line
def _no_shared(monkeypatch):
    for v in ("LUNANET_DEM_DIR", "LUNANET_REAL_DIR", "LUNANET_DATA_DIR"):
        monkeypatch.delenv(v, raising=False)


def test_navigate_descent_json_records_trajectory_and_attitude(tmp_path, monkeypatch):
    import json

    from lunanet.cli import main

    _no_shared(monkeypatch)  # the LU extract shipped in the package covers the block
    js = tmp_path / "d.json"
    base = ["navigate", "--world", "synthetic", "--map", "lu1319381", "--trajectory", "descent",
            "--detector", "truth", "--frames", "8", "--seed", "2", "--json", str(js), "--quiet"]
    assert main(base) == 0
    known = json.loads(js.read_text())
    assert known["frames"] == 8 and known["final_altitude_km"] == pytest.approx(20.0, abs=1e-3)
    assert known["trajectory"]["kind"] == "descent" and "attitude" not in known
    assert known["final_position_3sigma_m"] > 0
    assert main(base + ["--attitude-noise-deg", "0.01", "--attitude-bias-deg", "0.02"]) == 0
    att = json.loads(js.read_text())["attitude"]
    assert att["assumed"] == {"noise_deg": 0.01, "bias_deg": 0.02, "estimated": True}
    assert len(att["true"]["bias_deg"]) == 3 and len(att["estimated_bias_deg"]) == 3


def test_navigate_descent_outside_the_map_is_a_one_line_refusal(tmp_path, monkeypatch, capsys):
    from lunanet.cli import main

    _no_shared(monkeypatch)
    p = tmp_path / "d.toml"
    # the periapsis in the tile missing from the LU copy (and outside the shipped extract)
    p.write_text('[trajectory]\nkind = "descent"\nperiapsis_lat_deg = -10.0\n'
                 'periapsis_lon_deg = 10.0\n')
    code = main(["navigate", "--world", "synthetic", "--map", "lu1319381", "--config", str(p),
                 "--detector", "truth", "--frames", "8", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err
    assert "refused" in err and "no craters" in err


def test_descent_figures_of_a_trial_without_an_estimate_are_null():
    import json

    from lunanet.cli import _descent_figures

    n = 8
    nan = np.full((n, 3), np.nan)
    result = SimpleNamespace(
        position_error_norm_m=np.full(n, np.nan), position_sigma_m=nan,
        bound_position_rms_m=np.full(n, 50.0), craters_matched=np.zeros(n, dtype=int),
        meta={"trajectory": {"last_alt_km": 20.0, "first_alt_km": 20.4}})
    out = _descent_figures(result)
    assert out["final_position_3sigma_m"] is None and out["last_quarter_rms_over_pcrb"] is None
    assert out["final_altitude_km"] == 20.0
    json.dumps(out, allow_nan=False)  # the --json writer refuses NaN
