"""One closed-loop trial: a trajectory flown by detectors at brightness levels.

A trial is a pure function of ``(config, detector, brightness, seed)``. The trajectory, the
sun, the world, the IMU noise, the filter's initial error and the sensor noise of every frame
are drawn from random streams keyed on the seed alone, so every detector and brightness flies
the same trajectory over the same world with the same IMU noise (the paper compares
detectors on the same trajectories), and a result does not depend on which other detectors or
brightness levels were run with it. :func:`run_trajectory_group` renders each frame's radiance
once and applies each brightness after, which is how the Monte Carlo runs.

The world is the config's (``config.world.kind``): the real world
(:func:`lunanet.world.make_world`, GLD100 terrain) or the synthetic one. In the real world the
whole ground track, grown by the frame's footprint half-width
(:func:`lunanet.coverage.footprint_margin_deg` at the highest altitude, plus 2 km), stays inside
the DEM's coverage (:func:`lunanet.orbit.sample_initial_conditions` with ``coverage``); where
no such orbit exists the error says so. The synthetic world's trajectories are those drawn
before the world switch, bit for bit.

The navigator's landmarks are the catalog craters as a navigation system that carries the
world's elevation model would place them (:func:`navigation_catalog`): in the real world each
catalog rim circle sits at its DEM rim height (:func:`lunanet.catalog.catalog.catalog_on_dem`,
the mean DEM height of 64 rim points, as the renderer places the truth rims), so the matcher's
predicted ellipses and the EKF's crater initialisation and prior use the terrain height (the
bound is evaluated at the frames' truth rims, already there); in the synthetic world the
catalog stays on the 1737.4 km sphere (heights 0, the world's true craters lie there), bit for
bit as before.

The sun direction is fixed in the Moon-fixed frame for the ~5 minute arc (the Moon turns by
0.04 degrees in that time): it is drawn as an elevation and azimuth at the middle of the
ground track, and each frame sees the local elevation and azimuth of that direction at its
own sub-camera point.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, nadir_pose
from lunanet.catalog import CraterCatalog, load_catalog
from lunanet.catalog.catalog import catalog_on_dem
from lunanet.coverage import footprint_margin_deg, world_coverage, world_info
from lunanet.detect.registry import get_detector, run_detector
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav.bounds import crater_pcrb
from lunanet.nav.ekf import EKFConfig, feature_prior_covariance
from lunanet.nav.navigator import Navigator, NavigatorConfig
from lunanet.orbit import Trajectory, circular_orbit_state, propagate, sample_initial_conditions
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig
from lunanet.sim.truth import MatchFrame, detection_truth_ids, lies_on_crater_rim

__all__ = [
    "TrajectorySetup",
    "make_detector",
    "navigation_catalog",
    "run_trajectory_group",
    "run_trial",
    "scenario_world",
    "sun_at",
    "trial_world_info",
]

# Random streams, keyed on [seed, stream]: a new stream never shifts an existing one.
_ORBIT, _SUN, _IMU, _INIT, _RENDER, _TRUTH_DET, _MATCH = range(7)


@lru_cache(maxsize=4)
def _world(kind: str, seed: int, position_sigma_m: float, diameter_sigma_frac: float,
           background: bool, dem_dir: str | None):
    from lunanet.world import World, make_world

    if kind == "real":
        world = make_world("real", seed=seed, dem_dir=dem_dir)
        if not background:
            from lunanet.world import RealWorld

            world = RealWorld(load_catalog(), dem=world.dem, dem_dir=dem_dir, seed=seed,
                              background=False)
        return world
    return World(
        load_catalog(),
        seed=seed,
        position_sigma_m=position_sigma_m,
        diameter_sigma_frac=diameter_sigma_frac,
        background=background,
    )


def scenario_world(config: ScenarioConfig):
    """The true world of a scenario (``config.world``), cached per process.

    Raises
    ------
    DataNotFoundError
        The real world and no DEM found (the message lists where it looked).
    """
    w = config.world
    return _world(w.kind, w.seed, w.position_sigma_m, w.diameter_sigma_frac, w.background,
                  w.dem_dir)


def navigation_catalog(world) -> CraterCatalog:
    """The catalog the navigator flies with in ``world``.

    Real world (``world.kind == "real"``): the world's catalog with every rim circle at its
    DEM rim height (:func:`lunanet.catalog.catalog.catalog_on_dem` on ``world.dem``, computed
    once per catalog and DEM in the process: measured 2.0 s for the 24,520 craters on the
    full GLD100 with its files in the OS cache, 1.2 s with the DEM's windows already read).
    Synthetic world: :func:`lunanet.catalog.load_catalog`
    unchanged (on the sphere, where that world's craters are).
    """
    if getattr(world, "kind", "synthetic") == "real":
        return catalog_on_dem(world.catalog, world.dem)
    return load_catalog()


_DETECTORS: dict[str, object] = {}


def make_detector(name: str):
    """The detector of the registry called ``name`` ("lunanet", "trinary", "truth"), one per
    process (:func:`lunanet.detect.get_detector`).

    The U-Net is pinned to one torch thread so that a trial gives the same bits in-process,
    in joblib workers and on a dask cluster.
    """
    if name not in _DETECTORS:
        # One torch thread: the detector's default of two oversubscribes the cores when the
        # Monte Carlo runs one worker per core (measured: ~240 ms instead of ~60 ms per frame).
        kwargs = {"threads": 1} if name == "lunanet" else {}
        _DETECTORS[name] = get_detector(name, **kwargs)
    return _DETECTORS[name]


def sun_at(sun_dir: np.ndarray, position: np.ndarray):
    """Local sun elevation/azimuth (a :class:`lunanet.render.Sun`) of an MCMF sun direction.

    Azimuth from local north, clockwise towards east; elevation above the local horizon at
    the sub-camera point of ``position``.
    """
    from lunanet.render import Sun

    lat, lon, _ = moon.vector_to_latlon(position)
    east, north, up = moon.enu_frame(lat, lon)
    el = np.degrees(np.arcsin(np.clip(sun_dir @ up, -1, 1)))
    az = np.degrees(np.arctan2(sun_dir @ east, sun_dir @ north)) % 360.0
    return Sun(float(el), float(az))


class TrajectorySetup:
    """Everything of a trial that depends only on the config and the seed."""

    def __init__(self, config: ScenarioConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        c = config
        duration = (c.frames - 1) * c.dt_s
        self.camera = Camera(c.camera.width, c.camera.height, c.camera.fov_deg)
        self.world = scenario_world(c)
        coverage = world_coverage(self.world)
        kwargs = {}
        if coverage is not None:
            # +2 km: J2 makes the near-circular orbit breathe by well under a kilometre.
            kwargs = {"coverage": coverage,
                      "margin_deg": footprint_margin_deg(self.camera, c.orbit.alt_km_max + 2.0)}
        try:
            ic = sample_initial_conditions(
                np.random.default_rng([seed, _ORBIT]),
                alt_km_range=(c.orbit.alt_km_min, c.orbit.alt_km_max),
                max_abs_lat_deg=c.orbit.max_abs_lat_deg,
                duration_s=duration,
                **kwargs,
            )
        except GeometryError as exc:
            if coverage is None:
                raise
            info = self.world.dem.info()
            raise ConfigError(
                f"the real world's DEM ({info['source']}, {len(info['files'])} file(s)) is too "
                f"small for this scenario: {exc}; use fewer frames, lower orbits, a DEM that "
                "covers more (LUNANET_DEM_DIR or dem_dir), or the synthetic world"
            ) from None
        r0, v0 = circular_orbit_state(ic)
        self.initial_conditions = ic
        self.trajectory: Trajectory = propagate(r0, v0, n_frames=c.frames, dt=c.dt_s)
        rs = np.random.default_rng([seed, _SUN])
        el = np.radians(rs.uniform(c.sun.elevation_deg_min, c.sun.elevation_deg_max))
        az = np.radians(rs.uniform(0.0, 360.0))
        mid = self.trajectory.position[c.frames // 2]
        lat, lon, _ = moon.vector_to_latlon(mid)
        east, north, up = moon.enu_frame(lat, lon)
        self.sun_dir = np.cos(el) * (np.sin(az) * east + np.cos(az) * north) + np.sin(el) * up
        self.poses = [
            nadir_pose(p, v)
            for p, v in zip(self.trajectory.position, self.trajectory.velocity, strict=True)
        ]
        ri = np.random.default_rng([seed, _IMU])
        self.accel_measured = self.trajectory.acceleration + ri.normal(
            0.0, c.filter.accel_sigma_m_s2, self.trajectory.acceleration.shape
        )
        rn = np.random.default_rng([seed, _INIT])
        f = c.filter
        if c.init == "perturbed":
            self.x0_position = self.trajectory.position[0] + rn.normal(
                0, f.init_position_sigma_m, 3
            )
            self.x0_velocity = self.trajectory.velocity[0] + rn.normal(
                0, f.init_velocity_sigma_m_s, 3
            )
        else:
            self.x0_position = self.trajectory.position[0].copy()
            self.x0_velocity = self.trajectory.velocity[0].copy()
        self.world_kind = c.world.kind

    def render_seed(self, k: int) -> int:
        return int(np.random.default_rng([self.seed, _RENDER, k]).integers(2**31))

    def navigator_config(self, detector: str | None = None) -> NavigatorConfig:
        """The navigator settings of ``detector`` in this trial: every noise figure from
        ``config.filter`` (:class:`lunanet.sim.scenario.FilterConfig`), the landmark error
        model by detector and world (:meth:`FilterConfig.catalog_error_model`), the matcher's
        other settings from ``config.match`` (:class:`lunanet.sim.scenario.MatchSection`)."""
        f = self.config.filter
        return NavigatorConfig(
            ekf=EKFConfig(
                accel_sigma_m_s2=f.accel_sigma_m_s2,
                pixel_sigma_px=f.pixel_sigma_px,
                feature_sigma_horizontal_m=f.feature_sigma_m,
                feature_sigma_vertical_m=f.feature_sigma_m,
            ),
            match=self.config.match.match_config(detection_sigma_px=f.pixel_sigma_px,
                                                 catalog_sigma_m=f.feature_sigma_m),
            init_position_sigma_m=f.init_position_sigma_m,
            init_velocity_sigma_m_s=f.init_velocity_sigma_m_s,
            catalog_error=f.catalog_error_model(detector, self.world_kind),
        )


class _Recorder:
    """Per-frame history of one navigator, then the bound and the TrialResult."""

    def __init__(self, setup: TrajectorySetup, detector: str, brightness: float) -> None:
        self.setup = setup
        self.detector = detector
        self.brightness = brightness
        n = setup.config.frames
        self.pos_err = np.zeros((n, 3))
        self.vel_err = np.zeros((n, 3))
        self.pos_sig = np.zeros((n, 3))
        self.vel_sig = np.zeros((n, 3))
        self.nees = np.zeros(n)
        self.detected = np.zeros(n, dtype=np.int64)
        self.matched = np.zeros(n, dtype=np.int64)
        self.false = np.zeros(n, dtype=np.int64)
        self.wrong = np.zeros(n, dtype=np.int64)
        self.tracks: dict[int, int] = {}
        self.bound_obs: list[list[tuple]] = []
        self.elapsed = 0.0
        # The bound's crater priors: the navigator's landmark error model (None: its default).
        cfg = setup.navigator_config(detector)
        self.sigma_h = (None if cfg.catalog_error is None
                        else cfg.catalog_error.catalog_sigma_m(setup.world.catalog))
        self.sigma_v = cfg.ekf.feature_sigma_vertical_m

    def record(self, k: int, est, true_ids: np.ndarray, truth, frame_truth) -> None:
        tr = self.setup.trajectory
        self.pos_err[k] = est.position - tr.position[k]
        self.vel_err[k] = est.velocity - tr.velocity[k]
        self.pos_sig[k] = est.position_sigma_m
        self.vel_sig[k] = est.velocity_sigma_m_s
        err = np.concatenate([self.vel_err[k], self.pos_err[k]])
        self.nees[k] = float(err @ np.linalg.solve(est.covariance, err))
        self.detected[k] = len(est.detections)
        accepted = set(est.accepted_ids)
        self.matched[k] = len(accepted)
        obs = []
        centers = {int(c): truth.center_m[i] for i, c in enumerate(truth.catalog_id) if c >= 0}
        for m in est.matches:
            if int(m.catalog_id) not in accepted:
                continue
            self.tracks[int(m.catalog_id)] = self.tracks.get(int(m.catalog_id), 0) + 1
            if true_ids[m.detection_index] != m.catalog_id:
                self.false[k] += 1
                d = m.detection
                det = np.array([d.x, d.y, d.a, d.b, d.theta])
                self.wrong[k] += not lies_on_crater_rim(det, int(m.catalog_id), frame_truth)
            elif int(m.catalog_id) in centers:
                c = centers[int(m.catalog_id)]
                prior = (None if self.sigma_h is None else
                         feature_prior_covariance(c, self.sigma_h[int(m.catalog_id)],
                                                  self.sigma_v))
                obs.append((int(m.catalog_id), c, prior))
        self.bound_obs.append(obs)

    def result(self) -> TrialResult:
        s = self.setup
        cfg = s.navigator_config(self.detector)
        bound = crater_pcrb(
            s.trajectory.position,
            np.stack([p.R for p in s.poses]),
            self.bound_obs,
            s.config.dt_s,
            cfg.initial_covariance(),
            s.camera,
            cfg.ekf,
        )
        return TrialResult(
            detector=self.detector,
            brightness=float(self.brightness),
            seed=s.seed,
            init=s.config.init,
            t=s.trajectory.t.copy(),
            position_error_m=self.pos_err,
            velocity_error_m_s=self.vel_err,
            position_sigma_m=self.pos_sig,
            velocity_sigma_m_s=self.vel_sig,
            nees=self.nees,
            craters_detected=self.detected,
            craters_matched=self.matched,
            false_matches=self.false,
            wrong_identity_matches=self.wrong,
            track_lengths=np.array(sorted(self.tracks.values()), dtype=np.int64),
            bound_position_rms_m=bound.position_rms_m.copy(),
            bound_velocity_rms_m_s=bound.velocity_rms_m_s.copy(),
            elapsed_s=self.elapsed,
            meta={
                "world": s.world_kind,
                "alt_km": float(s.initial_conditions.alt_km),
                "sun_elevation_deg_mid": float(
                    sun_at(s.sun_dir, s.trajectory.position[s.config.frames // 2]).elevation_deg
                ),
            },
        )


def run_trajectory_group(
    config: ScenarioConfig,
    seed: int,
    detectors: list[str] | tuple[str, ...],
    brightness_levels: list[float] | tuple[float, ...],
    *,
    progress: bool = False,
) -> list[TrialResult]:
    """Fly one trajectory with every detector at every brightness; one result per pair.

    Each frame's radiance is rendered once; each brightness level goes through the sensor model
    with the frame's own noise seed, and each (detector, brightness) pair runs its own
    :class:`~lunanet.nav.navigator.Navigator`. Results are ordered detector-major.
    BLAS runs on one thread here: the filter's small products lose more to thread hand-over
    than they gain (the EKF benchmark: 2.5 ms vs 48 ms per update at 300 craters), and one
    thread keeps results bit-identical across worker layouts.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        from lunanet.render import apply_sensor, render_radiance

        if not detectors or not brightness_levels:
            raise ConfigError("run_trajectory_group needs at least one detector and one brightness")
        setup = TrajectorySetup(config, seed)
        cat = navigation_catalog(setup.world)
        cam = setup.camera
        pairs = [(d, float(b)) for d in detectors for b in brightness_levels]
        dets = {d: make_detector(d) for d in detectors}
        navs, recs = {}, {}
        for d, b in pairs:
            navs[d, b] = Navigator(
                cam,
                cat,
                None,  # detections come from run_detector below
                setup.navigator_config(d),
                position=setup.x0_position,
                velocity=setup.x0_velocity,
                seed=int(np.random.default_rng([seed, _MATCH]).integers(2**31)),
            )
            recs[d, b] = _Recorder(setup, d, b)
        shape = (cam.height, cam.width)
        frames = enumerate(setup.poses)
        if progress:
            from tqdm import tqdm

            frames = tqdm(frames, total=len(setup.poses), desc=f"trajectory {seed}", unit="frame")
        for k, pose in frames:
            sun = sun_at(setup.sun_dir, pose.position)
            rs = setup.render_seed(k)
            rad = render_radiance(pose, cam, sun, world=setup.world, seed=rs)
            accel = setup.accel_measured[k - 1] if k > 0 else np.zeros(3)
            frame_truth = MatchFrame(
                pose,
                np.asarray(rad.truth.ellipses).reshape(-1, 5),
                np.asarray(rad.truth.catalog_id).reshape(-1),
                None,
            )
            truth_seed = int(np.random.default_rng([seed, _TRUTH_DET, k]).integers(2**31))
            for b in brightness_levels:
                b = float(b)
                image = apply_sensor(rad, b, seed=rs)
                for d in detectors:
                    t0 = time.perf_counter()
                    # A truth reader knows each detection's origin: exact identities (origin
                    # None for image detectors: identities by the detector-metric rule).
                    found, origin = run_detector(
                        dets[d], image, sun_azimuth_image_rad=rad.sun_azimuth_image_rad,
                        truth_ellipses=frame_truth.truth_ellipses, image_shape=shape,
                        seed=truth_seed,
                    )
                    est = navs[d, b].step(
                        image,
                        accel,
                        config.dt_s if k > 0 else 0.0,
                        pose.R,
                        detections=found,
                    )
                    recs[d, b].elapsed += time.perf_counter() - t0
                    ids = detection_truth_ids(est.detections, frame_truth, shape, origin=origin)
                    recs[d, b].record(k, est, ids, rad.truth, frame_truth)
        return [recs[p].result() for p in pairs]


def trial_world_info(config: ScenarioConfig) -> dict:
    """The JSON record of a scenario's world: ``world`` and, for the real world, ``terrain``
    (:func:`lunanet.coverage.world_info`)."""
    return world_info(scenario_world(config))


def run_trial(
    config: ScenarioConfig, detector: str, brightness: float, seed: int, *, progress: bool = False
) -> TrialResult:
    """One trajectory flown by one detector at one brightness (see the module docstring)."""
    return run_trajectory_group(config, seed, [detector], [brightness], progress=progress)[0]
