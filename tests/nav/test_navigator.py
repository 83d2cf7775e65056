import numpy as np
import pytest

from lunanet.camera import Camera, nadir_pose, project_craters
from lunanet.catalog import visible_craters
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav.ekf import propagation_matrices
from lunanet.nav.navigator import Navigator, NavigatorConfig
from lunanet.orbit import circular_orbit_state, propagate, sample_initial_conditions


class _Blind:
    name = "blind"

    def detect(self, image):
        return []


def _trajectory(seed=3, frames=30):
    ic = sample_initial_conditions(seed)
    r, v = circular_orbit_state(ic)
    return propagate(r, v, n_frames=frames, dt=2.5)


def test_blind_navigator_is_pure_inertial_propagation():
    tr = _trajectory(frames=12)
    cam = Camera()
    cfg = NavigatorConfig()
    nav = Navigator(cam, None, _Blind(), cfg, position=tr.position[0], velocity=tr.velocity[0])
    p = cfg.initial_covariance()
    f, q = propagation_matrices(2.5, cfg.ekf.accel_sigma_m_s2)
    img = np.zeros((256, 256), np.uint8)
    for k in range(len(tr)):
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        est = nav.step(img, tr.acceleration[k - 1] if k else np.zeros(3), 2.5, pose.R)
        if k:
            p = f @ p @ f.T + q
        np.testing.assert_allclose(est.covariance, p, rtol=1e-12, atol=1e-9)
        assert est.matches == () and est.report is None
    # Exact accelerations: the discrete model follows the truth closely over 30 s.
    assert np.linalg.norm(est.position - tr.position[-1]) < 5.0
    assert est.position_sigma_m[0] > np.sqrt(cfg.initial_covariance()[3, 3])


def test_navigator_with_projected_catalog_craters_converges(catalog):
    tr = _trajectory(seed=5, frames=30)
    cam = Camera()
    rng = np.random.default_rng(0)
    x0 = tr.position[0] + rng.normal(0, 1000.0, 3)
    v0 = tr.velocity[0] + rng.normal(0, 1.0, 3)
    nav = Navigator(cam, catalog, None, position=x0, velocity=v0, seed=1)
    errs, used = [], []
    for k in range(len(tr)):
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        idx, _ = visible_craters(catalog, cam, pose, min_diameter_px=8.0)
        ell = project_craters(cam, pose, catalog.positions_m[idx], catalog.radii_m[idx])
        ell[:, :2] += rng.normal(0, 0.5, (len(ell), 2))
        from lunanet.camera import Ellipse

        dets = [Ellipse.from_array(e) for e in ell]
        accel = tr.acceleration[k - 1] + rng.normal(0, 0.1, 3) if k else np.zeros(3)
        est = nav.step(None, accel, 2.5, pose.R, detections=dets)
        errs.append(np.linalg.norm(est.position - tr.position[k]))
        used.append(len(est.accepted_ids))
        # Every accepted match is the crater that was projected (no false identities).
        for m in est.matches:
            assert m.catalog_id == catalog.ids[idx[m.detection_index]]
    assert sum(used) > 30
    assert errs[-1] < 0.3 * errs[0]
    assert errs[-1] < 400.0


def test_bad_input(catalog):
    tr = _trajectory(frames=2)
    nav = Navigator(Camera(), catalog, None, position=tr.position[0], velocity=tr.velocity[0])
    pose = nadir_pose(tr.position[0], tr.velocity[0])
    with pytest.raises(ConfigError, match="needs an image and a detector"):
        nav.step(np.zeros((256, 256), np.uint8), np.zeros(3), 0.0, pose.R)
    nav.step(None, np.zeros(3), 0.0, pose.R, detections=[])
    with pytest.raises(GeometryError, match="dt"):
        nav.step(None, np.zeros(3), -1.0, pose.R, detections=[])
    with pytest.raises(ConfigError, match="positive"):
        NavigatorConfig(init_position_sigma_m=0.0)


def test_rim_ellipse_centres_are_corrected_to_crater_centres(catalog):
    """Exact rim ellipses seen from the true pose give zero innovations, big craters included.

    The ellipse centre is not the image of the crater centre (perspective); uncorrected, the
    largest craters here would show innovations of several tenths of a pixel.
    """
    from lunanet.camera import Ellipse, project_points
    from lunanet.render import pose_over

    cam = Camera()
    pose = pose_over(10.0, 20.0, 100.0)  # a frame with a large crater off the image centre
    idx, ell = visible_craters(catalog, cam, pose, min_diameter_px=8.0, fully_inside=True)
    xy, _ = project_points(cam, pose, catalog.positions_m[idx])
    assert np.max(np.hypot(*(xy - ell[:, :2]).T)) > 0.1  # the offset exists
    v = pose.R[0] * 1600.0  # along the image x axis
    nav = Navigator(cam, catalog, None, position=pose.position, velocity=v, seed=0)
    est = nav.step(None, np.zeros(3), 0.0, pose.R, detections=[Ellipse.from_array(e) for e in ell])
    assert len(est.report.innovations) >= 3
    worst = max(np.hypot(*i.innovation_px) for i in est.report.innovations)
    assert worst < 0.02


# -- the catalog landmark error model -----------------------------------------------------------


def _fly(catalog, config, frames=8, seed=5):
    """A few frames of exact-plus-noise projected catalog craters through a navigator."""
    from lunanet.camera import Ellipse

    tr = _trajectory(seed=seed, frames=frames)
    cam = Camera()
    rng = np.random.default_rng(0)
    x0 = tr.position[0] + rng.normal(0, 300.0, 3)
    nav = Navigator(cam, catalog, None, config, position=x0, velocity=tr.velocity[0], seed=1)
    out = []
    for k in range(len(tr)):
        pose = nadir_pose(tr.position[k], tr.velocity[k])
        idx, _ = visible_craters(catalog, cam, pose, min_diameter_px=8.0)
        ell = project_craters(cam, pose, catalog.positions_m[idx], catalog.radii_m[idx])
        ell[:, :2] += rng.normal(0, 0.5, (len(ell), 2))
        accel = tr.acceleration[k - 1] if k else np.zeros(3)
        out.append(nav.step(None, accel, 2.5, pose.R,
                            detections=[Ellipse.from_array(e) for e in ell]))
    return nav, out


def test_constant_catalog_error_model_changes_nothing(catalog):
    from lunanet.nav.noise import CatalogErrorModel

    _, plain = _fly(catalog, NavigatorConfig())
    nav, model = _fly(catalog, NavigatorConfig(catalog_error=CatalogErrorModel.constant(100.0)))
    assert nav.catalog_sigma_m.shape == (len(catalog),)
    assert sum(len(e.accepted_ids) for e in plain) > 10
    for a, b in zip(plain, model, strict=True):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.covariance, b.covariance)
        assert a.accepted_ids == b.accepted_ids


def test_catalog_error_model_sets_each_new_crater_prior(catalog, monkeypatch):
    from lunanet.nav.ekf import CraterEKF, feature_prior_covariance
    from lunanet.nav.noise import CatalogErrorModel, SourceError

    model = CatalogErrorModel(SourceError(50.0, 0.1), SourceError(20.0, 0.05))
    cfg = NavigatorConfig(catalog_error=model)
    seen: list = []
    real_update = CraterEKF.update

    def spy(self, attitude, observations):
        obs = list(observations)
        seen.append([(o.catalog_id, o.covariance_m2, self.has_feature(o.catalog_id))
                     for o in obs])
        return real_update(self, attitude, obs)

    monkeypatch.setattr(CraterEKF, "update", spy)
    nav, _ = _fly(catalog, cfg, frames=3)
    sig = model.catalog_sigma_m(catalog)
    new = [(c, cov) for frame in seen for c, cov, known in frame if not known]
    known = [cov for frame in seen for _, cov, k in frame if k]
    assert len(new) >= 3 and known  # craters first seen, and craters seen again
    assert all(cov is None for cov in known)  # a tracked crater needs no prior
    for c, cov in new:
        want = feature_prior_covariance(catalog.positions_m[c], sig[c],
                                        cfg.ekf.feature_sigma_vertical_m)
        np.testing.assert_array_equal(cov, want)
    assert len({round(float(sig[c])) for c, _ in new}) > 1  # several sizes, several priors
    # The filter's own crater covariances follow the priors: bigger prior, bigger posterior.
    ids = [c for c, _ in new if nav.ekf.has_feature(c)]
    h = [np.trace(nav.ekf.feature_covariance(c)) for c in ids]
    assert np.corrcoef(h, sig[ids] ** 2)[0, 1] > 0.9


def test_catalog_error_must_be_a_model():
    with pytest.raises(ConfigError, match="CatalogErrorModel"):
        NavigatorConfig(catalog_error={"head2010": {"s0_m": 1.0}})
