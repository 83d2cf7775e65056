"""Fault injection (``[faults]``), the lost start and recovery in trials (issue 16)."""

import json

import numpy as np
import pytest

from doubles import FakeIdentification as _Ident
from lunanet import moon
from lunanet.errors import ConfigError
from lunanet.sim import trial as trial_mod
from lunanet.sim.faults import (
    FAULT_KINDS,
    corrupt_image,
    draw_fault_plan,
    spurious_detections,
)
from lunanet.sim.persistence import RunStore, trials_equal
from lunanet.sim.scenario import FaultsConfig, ScenarioConfig, load_config
from lunanet.sim.trial import TrajectorySetup, navigation_catalog, run_trial

ALL_FAULTS = dict(spurious_fraction=0.3, missed_frame_rate=0.15, saturated_frame_rate=0.15,
                  blank_frame_rate=0.15, imu_spike_rate=0.3, imu_spike_m_s2=0.5,
                  wrong_catalog_entries=2, wrong_catalog_shift_km=3.0,
                  attitude_error_frames=[6], attitude_error_deg=0.3)


def _cfg(**kw):
    base = dict(frames=14, init="perturbed", detectors=["truth"], brightness=[1.0],
                world="synthetic")
    base.update(kw)
    return ScenarioConfig.from_dict(base)


class _NadirOracle:
    """A stand-in for lunanet.identify: the camera looks at nadir, so the position is the
    boresight times the distance from the centre (exact with the true attitude and altitude),
    plus seeded noise. Lets trial-level tests run without the real identifier."""

    def __init__(self, catalog, sigma_m=100.0, refuse=False):
        self.rng = np.random.default_rng(0)
        self.sigma = sigma_m
        self.refuse = refuse

    def __call__(self, detections, camera, *, altitude_m, attitude=None):
        if self.refuse or len(detections) < 3:
            return _Ident(True, "oracle: refused")
        p = -np.asarray(attitude)[2] * (moon.RADIUS_M + altitude_m)
        return _Ident(False, "", p + self.rng.normal(0, self.sigma, 3),
                      np.eye(3) * self.sigma**2)


@pytest.fixture
def oracle(monkeypatch):
    monkeypatch.setattr(trial_mod, "_Identifier", _NadirOracle)


def test_every_fault_kind_appears_in_the_trial_record_and_survives_the_run_folder(
        tmp_path, oracle):
    cfg = _cfg(faults=ALL_FAULTS)
    r = run_trial(cfg, "truth", 1.0, 3)
    rec = r.meta["faults"]
    for key in ("spurious", "missed_frames", "saturated_frames", "blank_frames", "imu_spikes",
                "wrong_catalog", "attitude_errors"):
        assert rec[key], f"no {key} in {rec}"
    assert len(FAULT_KINDS) == 7
    assert rec["attitude_errors"][0]["frame"] == 6 and rec["attitude_errors"][0]["deg"] == 0.3
    assert all(abs(np.linalg.norm(s["accel_m_s2"]) - 0.5) < 1e-12 for s in rec["imu_spikes"])
    assert {w["distance_km"] for w in rec["wrong_catalog"]} == {3.0}
    # Missed frames: the navigator coasted (no detections) and logged it.
    missed = set(rec["missed_frames"])
    assert all(r.craters_detected[k] == 0 for k in missed)
    assert missed == {e["frame"] for e in r.meta["nav_events"] if e["kind"] == "missed_frame"}
    # Saturated/blank frames: a truth reader sees nothing (spurious ones need detections).
    for k in rec["saturated_frames"] + rec["blank_frames"]:
        assert r.craters_detected[k] == 0
    # Spurious detections are on top of the frame's own.
    clean = run_trial(_cfg(), "truth", 1.0, 3)
    for k, n_rand, n_bg in rec["spurious"]:
        assert r.craters_detected[k] == clean.craters_detected[k] + n_rand + n_bg
    # The record is JSON and survives the run folder.
    json.dumps(r.meta, allow_nan=False)
    store = RunStore(tmp_path / "run", cfg)
    key = store.save(r)
    back = store.load(key)
    assert trials_equal(r, back) and back.meta == r.meta


def test_faults_off_is_bit_identical_and_hashes_as_before(oracle):
    plain = load_config(frames=8, init="perturbed", detectors=("truth",), brightness=(1.0,),
                        world="synthetic")
    zeros = plain.model_copy(update={"faults": FaultsConfig(spurious_fraction=0.0,
                                                            attitude_error_frames=())})
    assert zeros.digest() == plain.digest() and "[faults]" not in plain.to_toml()
    a = run_trial(plain, "truth", 1.0, 4)
    b = run_trial(ScenarioConfig.from_dict({**plain.model_dump(), "faults": {},
                                            "recovery": {"enabled": False}}), "truth", 1.0, 4)
    assert trials_equal(a, b)
    assert "faults" not in a.meta and "nav_events" not in a.meta
    # Recovery on with no fault and no divergence changes no number either.
    c = run_trial(ScenarioConfig.from_dict({**plain.model_dump(),
                                            "recovery": {"enabled": True}}), "truth", 1.0, 4)
    np.testing.assert_array_equal(a.position_error_m, c.position_error_m)
    assert c.meta["nav_events"] == []


def test_one_fault_does_not_move_the_draws_of_another():
    c1 = FaultsConfig(imu_spike_rate=0.3)
    c2 = FaultsConfig(imu_spike_rate=0.3, missed_frame_rate=0.2, spurious_fraction=0.5,
                      attitude_error_rate=0.2, blank_frame_rate=0.1)
    p1, p2 = draw_fault_plan(c1, 5, 40), draw_fault_plan(c2, 5, 40)
    np.testing.assert_array_equal(p1.imu_spike_m_s2, p2.imu_spike_m_s2)
    p3 = draw_fault_plan(FaultsConfig(missed_frame_rate=0.2), 5, 40)
    np.testing.assert_array_equal(p3.missed, p2.missed)
    assert p1.imu_spike_m_s2.any() and p2.missed.any() and p2.attitude_events
    assert not p1.imu_spike_m_s2[0].any()  # no interval ends at frame 0
    assert not draw_fault_plan(c1, 6, 40).imu_spike_m_s2.tolist() == p1.imu_spike_m_s2.tolist()


def test_an_imu_spike_leaves_the_frames_before_it_unchanged():
    off = _cfg(frames=12, recovery={"enabled": False})
    on = _cfg(frames=12, recovery={"enabled": False},
              faults={"imu_spike_rate": 0.2, "imu_spike_m_s2": 2.0})
    a, b = run_trial(off, "truth", 1.0, 2), run_trial(on, "truth", 1.0, 2)
    first = b.meta["faults"]["imu_spikes"][0]["frame"]
    assert first > 1
    np.testing.assert_array_equal(a.position_error_m[:first], b.position_error_m[:first])
    assert not np.array_equal(a.velocity_error_m_s[first], b.velocity_error_m_s[first])


def test_spurious_detections_wrong_catalog_and_attitude(catalog):
    cfg = _cfg(faults=dict(spurious_fraction=1.0, spurious_on_background=0.5,
                           wrong_catalog_entries=3, wrong_catalog_shift_km=2.5,
                           attitude_error_frames=[2], attitude_error_deg=1.0,
                           attitude_error_duration_frames=3))
    s = TrajectorySetup(cfg, 1)
    cat = navigation_catalog(s.world)
    plan = s.fault_plan(cat)
    # spurious: Poisson around n, inside the image, the background ones on uncatalogued rims
    te = np.array([[50.0, 60.0, 10.0, 9.0, 0.3], [200.0, 100.0, 8.0, 8.0, 0.0],
                   [120.0, 120.0, 6.0, 5.0, 1.0]])
    tid = np.array([-1, 17, -1])
    counts = []
    for k in range(30):
        d = spurious_detections(plan, k, 10, te, tid, (256, 256))
        counts.append(d.n_random + d.n_background)
        assert all(0 <= e.x <= 255 and 0 <= e.y <= 255 for e in d.detections)
        assert set(d.background_rows.tolist()) <= {0, 2}
        again = spurious_detections(plan, k, 10, te, tid, (256, 256))
        assert [e.as_array().tolist() for e in again.detections] == \
            [e.as_array().tolist() for e in d.detections]
    assert 6 < np.mean(counts) < 14
    # wrong catalog: exactly the chosen craters moved, by the distance
    nav = plan.navigation_catalog(cat)
    moved = np.flatnonzero(np.linalg.norm(nav.positions_m - cat.positions_m, axis=1) > 1.0)
    assert sorted(moved.tolist()) == sorted(sh.row for sh in plan.catalog_shifts)
    assert len(moved) == 3
    d = np.linalg.norm(nav.positions_m[moved] - cat.positions_m[moved], axis=1)
    np.testing.assert_allclose(d, 2500.0, rtol=1e-3)
    # attitude: rotated by the angle on frames 2-4 only
    r = s.poses[3].R
    given = plan.attitude(3, r)
    ang = np.degrees(np.arccos((np.trace(given @ r.T) - 1) / 2))
    assert abs(ang - 1.0) < 1e-9
    assert plan.attitude(5, s.poses[5].R) is s.poses[5].R
    # images
    img = np.full((4, 4), 77, np.uint8)
    assert corrupt_image(img, "saturated").max() == 255 and corrupt_image(img, "blank").max() == 0


def test_lost_start_trial_acquires_with_the_identifier(oracle):
    cfg = _cfg(frames=16, init="lost", recovery={"altitude_sigma_m": 0.0})
    r = run_trial(cfg, "truth", 1.0, 3)
    k0 = r.meta["acquired_frame"]
    assert k0 is not None and k0 <= 10
    assert np.all(np.isnan(r.position_error_m[:k0])) and np.all(np.isfinite(r.nees[k0:]))
    assert r.final_position_error_m < 500.0
    assert np.isfinite(r.nees_mean) and r.init == "lost"
    kinds = [e["kind"] for e in r.meta["nav_events"]]
    assert "acquired" in kinds and kinds.count("fix") >= 3
    json.dumps(r.summary(), allow_nan=False)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[faults]\nspurious_fraction = nan\n", "faults.spurious_fraction must be a finite"),
        ("[faults]\nmissed_frame_rate = 1.5\n", "faults.missed_frame_rate"),
        ("[faults]\nimu_spike_m_s2 = inf\n", "faults.imu_spike_m_s2 must be a finite"),
        ("[faults]\nspurious_radius_px = [10.0, 2.0]\n", "faults.spurious_radius_px"),
        ("[faults]\nattitude_error_frames = [-1]\n", "faults.attitude_error_frames"),
        ("[faults]\nwrong_catalog_entries = 1.5\n", "faults.wrong_catalog_entries"),
        ("[faults]\nbogus = 1\n", "faults.bogus"),
        ("[recovery]\nnis_window_frames = 0\n", "recovery.nis_window_frames"),
        ('init = "lots"\n', "init"),
    ],
)
def test_bad_fault_and_recovery_tables_are_one_line_errors(tmp_path, text, words):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words) as info:
        load_config(p)
    assert "\n" not in str(info.value)


def test_recovery_toml_reaches_the_navigator(tmp_path):
    """Every [recovery] setting of the TOML ends up in the navigator's RecoveryParams (the
    multi-frame acquisition switch included)."""
    from lunanet.sim.trial import TrajectorySetup

    p = tmp_path / "s.toml"
    p.write_text('init = "lost"\nframes = 8\n[recovery]\nacquire_multi_frame = false\n'
                 "acquire_window_frames = 7\nacquire_min_distinct = 5\nnis_window_frames = 9\n"
                 "reacquire_confirm_fixes = 3\n")
    params = TrajectorySetup(load_config(p), 1).recovery_params()
    assert params.acquire_multi_frame is False
    assert (params.acquire_window_frames, params.acquire_min_distinct) == (7, 5)
    assert params.nis_window_frames == 9 and params.reacquire_confirm_fixes == 3
    default = TrajectorySetup(load_config(init="lost", frames=8), 1).recovery_params()
    assert default.acquire_multi_frame is True and default.acquire_window_frames == 12
