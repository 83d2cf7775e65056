"""Lost start, divergence detection and re-acquisition of the Navigator, with a fake
identifier (so these tests do not depend on :mod:`lunanet.identify`)."""


import numpy as np
import pytest

from doubles import FakeIdentification as _Ident
from lunanet.camera import Camera, Ellipse, nadir_pose, project_craters
from lunanet.catalog import visible_craters
from lunanet.errors import ConfigError
from lunanet.nav.navigator import Navigator, NavigatorConfig, RecoveryParams
from lunanet.orbit import circular_orbit_state, propagate, sample_initial_conditions


class _FakeIdentifier:
    """Returns the true position of the current frame plus seeded noise (or refuses)."""

    def __init__(self, truth, sigma_m=150.0, refuse=False, seed=0):
        self.truth = truth  # list the test appends the frame's true position to
        self.sigma = sigma_m
        self.refuse = refuse
        self.rng = np.random.default_rng(seed)
        self.calls = []

    def __call__(self, detections, camera, *, altitude_m, attitude=None):
        self.calls.append(float(altitude_m))
        if self.refuse:
            return _Ident(True, "fake: weak evidence")
        p = self.truth[-1] + self.rng.normal(0.0, self.sigma, 3)
        return _Ident(False, "", p, np.eye(3) * self.sigma**2)


class _TentativeIdentifier:
    """Refuses every frame (3 craters agree, 4 needed) but returns the 3-crater pose
    hypothesis at the frame's true position plus seeded noise, naming ``ids_of(call)``."""

    def __init__(self, truth, ids_of, sigma_m=150.0, seed=0):
        self.truth = truth
        self.ids_of = ids_of
        self.sigma = sigma_m
        self.rng = np.random.default_rng(seed)
        self.calls = 0

    def __call__(self, detections, camera, *, altitude_m, attitude=None):
        from lunanet.identify import Hypothesis

        ids = np.asarray(self.ids_of(self.calls))
        self.calls += 1
        p = self.truth[-1] + self.rng.normal(0.0, self.sigma, 3)
        h = Hypothesis(p, np.eye(3) * self.sigma**2, np.eye(3), np.arange(3), ids, 3, 0.5, 2, 2)
        return _Ident(True, "only 3 detections agree with the best pose (need 4)",
                      hypotheses=(h,))


def _trajectory(seed=5, frames=30):
    ic = sample_initial_conditions(seed)
    r, v = circular_orbit_state(ic)
    return propagate(r, v, n_frames=frames, dt=2.5)


def _fly(catalog, nav, tr, truth, *, extra_noise_px=None, seed=0, missed=(), spikes=None):
    """Fly ``nav`` over ``tr`` with projected catalog craters (0.5 px noise);
    ``extra_noise_px(k)``: more centre noise in frame k (px, 1-sigma per axis)."""
    cam = nav.camera
    rng = np.random.default_rng(seed)
    out = []
    for k in range(len(tr)):
        truth.append(tr.position[k])
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        accel = tr.acceleration[k - 1] + rng.normal(0, 0.1, 3) if k else np.zeros(3)
        if spikes is not None and k in spikes:
            accel = accel + spikes[k]
        if k in missed:
            out.append(nav.coast(accel, 2.5))
            continue
        idx, _ = visible_craters(catalog, cam, pose, min_diameter_px=8.0)
        ell = project_craters(cam, pose, catalog.positions_m[idx], catalog.radii_m[idx])
        ell[:, :2] += rng.normal(0, 0.5, (len(ell), 2))
        if extra_noise_px is not None:
            ell[:, :2] += rng.normal(0, extra_noise_px(k), (len(ell), 2))
        dets = [Ellipse.from_array(e) for e in ell]
        alt = float(np.linalg.norm(tr.position[k]) - 1_737_400.0)
        out.append(nav.step(None, accel, 2.5, pose.R, detections=dets, altitude_m=alt))
    return out


def _kinds(nav):
    return [(e.frame, e.kind, e.reason) for e in nav.events]


def test_lost_start_acquires_then_tracks(catalog):
    tr = _trajectory(seed=8, frames=30)
    truth = []
    ident = _FakeIdentifier(truth, sigma_m=150.0)
    cfg = NavigatorConfig(recovery=RecoveryParams())
    nav = Navigator(Camera(), catalog, None, cfg, position=None, velocity=None, seed=1,
                    identifier=ident)
    assert nav.mode == "lost"
    out = _fly(catalog, nav, tr, truth)
    acquired = [e for e in nav.events if e.kind == "acquired"]
    assert len(acquired) == 1 and acquired[0].frame == 6  # 3+ fixes spanning 6 frames
    k0 = acquired[0].frame
    for e in out[:k0]:
        assert e.mode == "lost" and np.all(np.isnan(e.position)) and e.matches == ()
    assert all(e.mode == "tracking" for e in out[k0:])
    # The identifier got the coarse altitude while lost, and is not called once tracking.
    assert len(ident.calls) == k0 + 1 and 80e3 < ident.calls[0] < 130e3
    err = [np.linalg.norm(e.position - tr.position[k]) for k, e in enumerate(out)]
    verr = np.linalg.norm(out[-1].velocity - tr.velocity[-1])
    assert err[k0] < 600.0 and err[-1] < 200.0 and verr < 3.0
    assert not any(e.kind in ("divergence", "reset") for e in nav.events)


def test_lost_start_with_a_given_velocity_acquires_on_the_first_fix(catalog):
    tr = _trajectory(frames=6)
    truth = []
    nav = Navigator(Camera(), catalog, None, position=None, velocity=tr.velocity[0],
                    identifier=_FakeIdentifier(truth))
    out = _fly(catalog, nav, tr, truth)
    assert [e.kind for e in out[0].events] == ["fix", "acquired"] and out[0].mode == "tracking"


def test_lost_start_needs_an_altitude(catalog):
    tr = _trajectory(frames=2)
    nav = Navigator(Camera(), catalog, None, position=None, velocity=None,
                    identifier=_FakeIdentifier([tr.position[0]]))
    pose = nadir_pose(tr.position[0], tr.velocity[0])
    dets = [Ellipse(100.0, 100.0, 10.0, 9.0, 0.0)]
    with pytest.raises(ConfigError, match="altitude"):
        nav.step(None, np.zeros(3), 0.0, pose.R, detections=dets)


def test_forced_bad_state_is_detected_and_reset(catalog):
    """A 4 km error with a 20 m covariance: the matches collapse, the fake identifier is
    called, and the filter is reset at the identified position with the velocity kept (here
    on the first identification: ``reacquire_confirm_fixes=1``)."""
    tr = _trajectory(frames=20)
    truth = []
    ident = _FakeIdentifier(truth, sigma_m=150.0)
    cfg = NavigatorConfig(recovery=RecoveryParams(holdoff_frames=0, reacquire_confirm_fixes=1))
    p0 = np.diag([0.1**2] * 3 + [20.0**2] * 3)
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0] + [4000.0, 0, 0],
                    velocity=tr.velocity[0], covariance=p0, seed=1, identifier=ident)
    out = _fly(catalog, nav, tr, truth)
    kinds = _kinds(nav)
    div = [k for k in kinds if k[1] == "divergence"]
    reset = [k for k in kinds if k[1] == "reset"]
    assert div and reset, kinds
    assert div[0][2] in ("matches collapsed", "nis") and div[0][0] <= 3
    assert reset[0][0] == div[0][0]  # identified in the frame the divergence was found
    k = reset[0][0]
    ev = next(e for e in nav.events if e.kind == "reset")
    assert ev.detail["position_jump_m"] > 3000.0
    # Velocity kept, its sigma inflated (at least the floor), position from the identifier.
    before = out[k - 1]
    np.testing.assert_allclose(out[k].velocity, before.velocity + tr.acceleration[k - 1] * 2.5,
                               atol=0.5)
    assert np.all(out[k].velocity_sigma_m_s >= 1.0)
    assert np.linalg.norm(out[k].position - tr.position[k]) < 1000.0
    assert np.linalg.norm(out[-1].position - tr.position[-1]) < 300.0
    assert out[k].events and out[k].events[-1].kind == "reset"


class _JumpingIdentifier(_FakeIdentifier):
    """A wrong identifier: every answer is off by a different 20-60 km."""

    def __call__(self, detections, camera, *, altitude_m, attitude=None):
        ident = super().__call__(detections, camera, altitude_m=altitude_m, attitude=attitude)
        off = self.rng.uniform(-1.0, 1.0, 3)
        return _Ident(False, "", ident.position_m + 6.0e4 * off / np.linalg.norm(off)
                      * self.rng.uniform(0.33, 1.0), ident.position_cov_m2)


def test_reacquisition_waits_for_two_agreeing_identifications(catalog):
    """By default a reset needs two identifications that agree after the filter's own motion:
    the first only inflates the covariance, the second (next frame) resets."""
    tr = _trajectory(frames=20)
    truth = []
    cfg = NavigatorConfig(recovery=RecoveryParams(holdoff_frames=0))
    p0 = np.diag([0.1**2] * 3 + [20.0**2] * 3)
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0] + [4000.0, 0, 0],
                    velocity=tr.velocity[0], covariance=p0, seed=1,
                    identifier=_FakeIdentifier(truth, sigma_m=150.0))
    out = _fly(catalog, nav, tr, truth)
    div = next(e for e in nav.events if e.kind == "divergence")
    resets = [e for e in nav.events if e.kind == "reset"]
    assert "awaiting confirmation" in next(e for e in nav.events if e.kind == "refused").reason
    assert resets[0].reason.startswith("covariance inflated") and resets[0].frame == div.frame
    ok = next(e for e in resets if e.reason == "identified")
    assert ok.frame == div.frame + 1
    assert np.linalg.norm(out[-1].position - tr.position[-1]) < 300.0


def test_identifications_that_disagree_never_reset(catalog):
    """Identifications 20-60 km off in a new direction each frame never agree: no reset from
    them (with reacquire_confirm_fixes=1 the first would have been taken)."""
    tr = _trajectory(frames=14)
    truth = []
    cfg = NavigatorConfig(recovery=RecoveryParams(holdoff_frames=0, max_reacquire_frames=50))
    p0 = np.diag([0.1**2] * 3 + [20.0**2] * 3)
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0] + [4000.0, 0, 0],
                    velocity=tr.velocity[0], covariance=p0, seed=1,
                    identifier=_JumpingIdentifier(truth, sigma_m=150.0))
    _fly(catalog, nav, tr, truth)
    assert any(e.kind == "divergence" for e in nav.events)
    assert not [e for e in nav.events if e.kind == "reset" and e.reason == "identified"]


def test_nis_window_flags_inconsistent_measurements(catalog):
    """Centres 3x noisier than the filter believes for several frames: many pass the
    per-crater gate, but not the windowed NIS bound."""
    tr = _trajectory(seed=8, frames=26)
    truth = []
    cfg = NavigatorConfig(recovery=RecoveryParams(holdoff_frames=0))
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0],
                    velocity=tr.velocity[0], seed=1,
                    identifier=_FakeIdentifier(truth, sigma_m=100.0))
    _fly(catalog, nav, tr, truth, extra_noise_px=lambda k: 3.0 if 12 <= k < 18 else 0.0)
    div = [e for e in nav.events if e.kind == "divergence"]
    assert div and div[0].frame >= 12, _kinds(nav)
    assert div[0].reason == "nis" and div[0].detail["nis"] > div[0].detail["bound"]
    assert any(e.kind == "reset" for e in nav.events)


def test_clean_flight_raises_no_alarm_and_missed_frames_are_no_evidence(catalog):
    tr = _trajectory(frames=30)
    truth = []
    cfg = NavigatorConfig(recovery=RecoveryParams())
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0],
                    velocity=tr.velocity[0], seed=1, identifier=_FakeIdentifier(truth))
    out = _fly(catalog, nav, tr, truth, missed=(10, 11, 12, 13))
    assert [e.kind for e in nav.events] == ["missed_frame"] * 4
    assert out[11].mode == "tracking" and out[11].detections == ()


def test_imu_spike_is_caught_by_the_reasonableness_check(catalog):
    tr = _trajectory(seed=8, frames=12)
    spikes = {6: np.array([0.0, 3.0, 0.0])}
    errs = {}
    for gate in (1e-6, 0.0):
        truth = []
        cfg = NavigatorConfig(recovery=RecoveryParams(imu_gate_false_alarm=gate))
        nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0],
                        velocity=tr.velocity[0], seed=1, identifier=_FakeIdentifier(truth))
        out = _fly(catalog, nav, tr, truth, spikes=spikes)
        errs[gate] = np.linalg.norm(out[6].velocity - tr.velocity[6])
        kinds = [(e.frame, e.kind) for e in nav.events]
        assert ((6, "imu_outlier") in kinds) == (gate > 0)
        if gate:
            assert [e.kind for e in out[6].events] == ["imu_outlier"]
            assert abs(out[6].events[0].detail["residual_m_s2"] - 3.0) < 0.5
    assert errs[1e-6] < 2.5 and errs[0.0] > 5.0  # a 3 m/s^2 spike over 2.5 s: 7.5 m/s


def _refused_run(catalog, frames, **params):
    tr = _trajectory(frames=frames)
    truth = []
    cfg = NavigatorConfig(recovery=RecoveryParams(holdoff_frames=0, **params))
    p0 = np.diag([0.1**2] * 3 + [20.0**2] * 3)
    nav = Navigator(Camera(), catalog, None, cfg, position=tr.position[0] + [4000.0, 0, 0],
                    velocity=tr.velocity[0], covariance=p0, seed=1,
                    identifier=_FakeIdentifier(truth, refuse=True))
    return tr, nav, _fly(catalog, nav, tr, truth)


def test_refusing_identifier_coasts_then_gives_up(catalog):
    tr, nav, out = _refused_run(catalog, 16, max_reacquire_frames=3, fallback_position_sigma_m=0)
    kinds = [e.kind for e in nav.events]
    assert "divergence" in kinds and "reset" not in kinds
    i = kinds.index("divergence")
    assert kinds[i + 1:i + 5] == ["refused", "refused", "refused", "reacquire_abandoned"]
    first = nav.events[i].frame
    assert out[first + 1].mode == "reacquiring" and out[first + 1].accepted_ids == ()


def test_refused_identification_falls_back_to_an_inflated_covariance(catalog):
    """No identification: the covariance grows by 2 km per axis and the matcher, which
    works from a prior good to a few km, brings the filter back."""
    tr, nav, out = _refused_run(catalog, 24, max_reacquire_frames=4)
    kinds = [(e.frame, e.kind, e.reason) for e in nav.events]
    div = next(k for k in kinds if k[1] == "divergence")
    inflate = [k for k in kinds if k[1] == "reset"]
    assert len(inflate) == 1 and inflate[0][0] == div[0] and "inflated" in inflate[0][2]
    k = div[0]
    assert out[k].position_sigma_m.min() > 1900.0
    assert sum(len(e.accepted_ids) for e in out[k + 1:]) > 0  # tracks while re-acquiring
    assert np.linalg.norm(out[-1].position - tr.position[-1]) < 500.0
    assert (k + 3, "reacquire_abandoned") in [(f, kind) for f, kind, _ in kinds]
    assert out[-1].mode == "tracking"


def test_recovery_params_are_checked():
    with pytest.raises(ConfigError, match="nis_window_frames"):
        RecoveryParams(nis_window_frames=0)
    with pytest.raises(ConfigError, match="nis_false_alarm"):
        RecoveryParams(nis_false_alarm=0.7)
    with pytest.raises(ConfigError, match="recovery"):
        NavigatorConfig(recovery={"nis_window_frames": 3})
    with pytest.raises(ConfigError, match="velocity"):
        Navigator(Camera(), None, None, position=np.array([1.8e6, 0, 0]), velocity=None)


def test_sparse_lost_start_acquires_over_several_frames(catalog):
    # 3 catalog craters per frame (the single-frame identifier refuses), new ones coming into
    # view: the multi-frame confirmation acquires once 4 distinct craters lie on one track.
    tr = _trajectory(seed=8, frames=20)
    truth = []
    ident = _TentativeIdentifier(truth, lambda k: [10 + k // 3, 11 + k // 3, 12 + k // 3])
    nav = Navigator(Camera(), catalog, None, NavigatorConfig(recovery=RecoveryParams()),
                    position=None, velocity=None, seed=1, identifier=ident)
    out = _fly(catalog, nav, tr, truth)
    acquired = [e for e in nav.events if e.kind == "acquired"]
    assert len(acquired) == 1 and acquired[0].frame == 6, _kinds(nav)
    assert acquired[0].reason == "confirmed over several frames"
    assert acquired[0].detail["n_distinct"] >= 4 and acquired[0].detail["fixes"] >= 3
    assert all(e.mode == "tracking" for e in out[6:])
    err = [np.linalg.norm(e.position - tr.position[k]) for k, e in enumerate(out)]
    assert err[6] < 600.0 and err[-1] < 300.0


@pytest.mark.parametrize("multi", [True, False])
def test_sparse_lost_start_refused_without_new_craters_or_multi_frame(catalog, multi):
    # The same 3 craters in every frame (what a chance match carried along by the motion looks
    # like) never acquire; nor do new craters with the multi-frame mode off.
    tr = _trajectory(seed=8, frames=16)
    truth = []
    ids_of = (lambda k: [7, 8, 9]) if multi else (lambda k: [10 + k // 3, 11 + k // 3,
                                                               12 + k // 3])
    nav = Navigator(Camera(), catalog, None,
                    NavigatorConfig(recovery=RecoveryParams(acquire_multi_frame=multi)),
                    position=None, velocity=None, seed=1,
                    identifier=_TentativeIdentifier(truth, ids_of))
    out = _fly(catalog, nav, tr, truth)
    assert all(e.mode == "lost" for e in out)
    assert not any(e.kind == "acquired" for e in nav.events)
