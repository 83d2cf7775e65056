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
the DEM's coverage (:func:`lunanet.orbit.sample_initial_conditions` with ``coverage``; on the
DEM shipped in the package, its demo region only: :func:`lunanet.coverage.trajectory_coverage`);
where no such orbit exists the error says so. The synthetic world's trajectories are those drawn
before the world switch, bit for bit. In the wac world (real WAC pixels,
:class:`lunanet.world.WacWorld`) the ground track itself stays inside the world's WAC region (the
test strip, ``track_coverage``), every frame's footprint on the mosaic and the DEM (each pose
checked with :func:`lunanet.coverage.require_covered` before anything is flown), and the sun
comes from the mosaic's azimuth (:data:`lunanet.render.wac.WAC_SUN_AZIMUTH_DEG`; its elevation
is drawn as in the other worlds).

The navigator's landmarks are the catalog craters as a navigation system that carries the
world's elevation model would place them (:func:`navigation_catalog`): in the real world each
catalog rim circle sits at its DEM rim height (:func:`lunanet.catalog.catalog.catalog_on_dem`,
the mean DEM height of 64 rim points, as the renderer places the truth rims), so the matcher's
predicted ellipses and the EKF's crater initialisation and prior use the terrain height (the
bound is evaluated at the frames' truth rims, already there); in the synthetic world the
catalog stays on the 1737.4 km sphere (heights 0, the world's true craters lie there), bit for
bit as before.

Faults (``config.faults``, :mod:`lunanet.sim.faults`) are drawn per trajectory from their own
streams and applied here: a missed frame makes the navigator coast, a saturated or blank frame
replaces the image (a truth reader then sees nothing), spurious detections are appended to the
detector's, IMU spikes are added to the measured acceleration, the navigator's catalog holds
the shifted entries, and the attitude it is given carries the attitude error. The record of
the faults is the trial's ``meta["faults"]``; the navigator's events (divergence, reset,
acquisition) are ``meta["nav_events"]`` (both only in trials with faults, recovery or a lost
start, so other trials are bit for bit as before).

A descent (``[trajectory] kind = "descent"``) replaces the drawn circular orbit by the descent
ellipse of :mod:`lunanet.sim.descent` (its periapsis over the configured block, its heading drawn
among those whose every frame the terrain and the dense map cover, else a one-line refusal) and
draws its sun over the periapsis. A star tracker (``[attitude] star_tracker = true``) makes the
attitude the navigator is told ``Rot(-(b + n_k)) R_k`` (stream 9: a bias per trajectory, white
noise per frame); the filter models it (:mod:`lunanet.nav.ekf`, bias states and shared noise)
unless ``[attitude] estimate = false``, and the bound always does. The trial's ``meta`` then
holds ``trajectory`` and ``attitude`` (assumed and true errors, the filter's final bias
estimate); orbit trials with the exact attitude are bit for bit as before.

A lost start (``init = "lost"``) gives the navigator no state: it identifies each frame with
:func:`lunanet.identify.identify_craters` (catalog: the navigation catalog without the
shifted entries, so the identifier's cached index stays valid) at a coarse altitude, the true
altitude of the frame above the sphere plus one ``N(0, recovery.altitude_sigma_m^2)`` bias per
trajectory; ``meta["acquired_frame"]`` is the frame the filter started (None: never).

The sun direction is fixed in the Moon-fixed frame for the ~5 minute arc (the Moon turns by
0.04 degrees in that time): it is drawn as an elevation and azimuth at the middle of the
ground track, and each frame sees the local elevation and azimuth of that direction at its
own sub-camera point.
"""

from __future__ import annotations

import time
from dataclasses import replace
from functools import lru_cache

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, SurfaceView, nadir_in_camera, oblique_pose
from lunanet.catalog import CraterCatalog, load_map
from lunanet.catalog.catalog import catalog_on_dem
from lunanet.coverage import footprint_margin_deg, trajectory_coverage, world_info
from lunanet.detect.registry import get_detector, reads_truth, run_detector
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav.bounds import crater_pcrb
from lunanet.nav.ekf import feature_prior_covariance
from lunanet.nav.navigator import Navigator, NavigatorConfig, RecoveryParams
from lunanet.nav.noise import remove_sun_bias
from lunanet.orbit import Trajectory, circular_orbit_state, propagate, sample_initial_conditions
from lunanet.sim.faults import FaultPlan, corrupt_image, draw_fault_plan, spurious_detections
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig
from lunanet.sim.truth import MatchFrame, detection_truth_ids, lies_on_crater_rim

__all__ = [
    "TrajectorySetup",
    "check_daylight",
    "daylight_frames",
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
# 7 is lunanet.sim.faults.FAULT_STREAM; 8: the coarse altitude of a lost start; 9: the
# star tracker's attitude errors.
_LOST_ALT = 8
_ATTITUDE = 9

OBLIQUE_SHAPE_DIFFERENCE = 0.25
"""``[match] max_shape_difference`` of an oblique trial (``[camera] off_nadir_deg > 0``) that
sets none: detected and projected conics must agree in shape to within this axis difference
(:func:`lunanet.match.shape_difference`; the detector keeps rims within 0.15 of a ground
circle, plus the shape error of small fits)."""


@lru_cache(maxsize=4)
def _world(kind: str, seed: int, position_sigma_m: float, diameter_sigma_frac: float,
           background: bool, dem_dir: str | None, map_source: str = "head-povilaitis",
           map_dir: str | None = None, env_dem_dir: str | None = None,
           wac_dir: str | None = None, env_wac_dir: str | None = None,
           track_region: str = "test"):
    """``env_dem_dir`` / ``env_wac_dir``: ``$LUNANET_DEM_DIR`` / ``$LUNANET_WAC_DIR`` when
    ``dem_dir`` / ``wac_dir`` is None, keys of the cache only (the searches read them);
    ``track_region``: the wac world's WAC region."""
    from lunanet.world import World, make_world

    catalog = load_map(map_source, map_dir)
    if kind == "wac":
        return make_world("wac", seed=seed, dem_dir=dem_dir, map_name=map_source,
                          data_dir=map_dir, wac_dir=wac_dir, track_region=track_region)
    if kind == "real":
        world = make_world("real", seed=seed, dem_dir=dem_dir, map_name=map_source,
                           data_dir=map_dir)
        if not background:
            from lunanet.world import RealWorld

            world = RealWorld(catalog, dem=world.dem, dem_dir=dem_dir, seed=seed,
                              background=False)
        return world
    return World(
        catalog,
        seed=seed,
        position_sigma_m=position_sigma_m,
        diameter_sigma_frac=diameter_sigma_frac,
        background=background,
    )


def _track_boxes(world) -> list[tuple[float, float, float, float]] | None:
    """The boxes a world's ground tracks themselves stay in: the wac world's WAC region
    (:func:`lunanet.protocol.wac_track_boxes`, ``world.track_region``); None for the others."""
    from lunanet.protocol import wac_track_boxes

    return wac_track_boxes(world)


def scenario_world(config: ScenarioConfig):
    """The true world of a scenario (``config.world``), cached per process.

    Raises
    ------
    DataNotFoundError
        The real world and no DEM found (the message lists where it looked).
    """
    import os

    from lunanet.render.dem import ENV_DEM_DIR

    w = config.world
    # The cache key names the DEM the world will be made of: a changed $LUNANET_DEM_DIR is
    # another world, not the one cached under "no dem_dir".
    env_dem = os.environ.get(ENV_DEM_DIR) if w.dem_dir is None else None
    if w.kind == "wac":
        from lunanet.render.wac import ENV_WAC_DIR

        env_wac = os.environ.get(ENV_WAC_DIR) if w.wac_dir is None else None
        return _world(w.kind, w.seed, w.position_sigma_m, w.diameter_sigma_frac, w.background,
                      w.dem_dir, config.map.source, config.map.data_dir, env_dem, w.wac_dir,
                      env_wac, w.track_region)
    return _world(w.kind, w.seed, w.position_sigma_m, w.diameter_sigma_frac, w.background,
                  w.dem_dir, config.map.source, config.map.data_dir, env_dem)


def navigation_catalog(world) -> CraterCatalog:
    """The catalog the navigator flies with in ``world``.

    Real world (``world.kind == "real"``, and the wac world on the same terrain): the world's
    catalog with every rim circle at its
    DEM rim height (:func:`lunanet.catalog.catalog.catalog_on_dem` on ``world.dem``, computed
    once per catalog and DEM in the process: measured 2.0 s for the 24,520 craters on the
    full GLD100 with its files in the OS cache, 1.2 s with the DEM's windows already read).
    Synthetic world: the world's map (:func:`lunanet.catalog.load_map`) unchanged (on the
    sphere, where that world's craters are).
    """
    from lunanet.world import is_real_surface

    if is_real_surface(world):
        return catalog_on_dem(world.catalog, world.dem)
    return world.catalog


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


def daylight_frames(config: ScenarioConfig) -> int:
    """The most frames every trajectory of ``config`` keeps the sun above the horizon, whatever
    its seed.

    The sun is drawn ``sun.elevation_deg_min`` to ``..._max`` above the track's middle frame
    (:class:`TrajectorySetup`); a point ``theta`` (orbit angle) along the track sees it at
    least ``el - theta`` high, with equality when the sun lies along the track. The ground
    track turns at most at the mean motion of the lowest orbit plus the Moon's rotation (2 %
    more for J2), so a trajectory whose half-length turns by less than the lowest drawn
    elevation stays in daylight for every seed.
    """
    from lunanet.orbit import MOON_ROTATION_RAD_S

    rate = np.sqrt(moon.GM_M3_S2 / (moon.RADIUS_M + config.orbit.alt_km_min * 1e3) ** 3)
    rate = 1.02 * (rate + MOON_ROTATION_RAD_S)
    half = np.radians(config.sun.elevation_deg_min) / (rate * float(config.dt_s))
    steps = max(int(np.ceil(half)) - 1, 0)  # frames from the middle to the far end, < half
    return max(2 * steps + 1, 2)


def _daylight_advice(config: ScenarioConfig) -> str:
    return (f"every trajectory of this orbit ({config.orbit.alt_km_min:g} km and up, frames "
            f"{config.dt_s:g} s apart, sun drawn {config.sun.elevation_deg_min:g}-"
            f"{config.sun.elevation_deg_max:g} deg high over its middle) stays in daylight "
            f"for up to {daylight_frames(config)} frames: use that many frames or fewer, a "
            "shorter dt_s or a higher [sun] elevation_deg_min")


def check_daylight(config: ScenarioConfig, positions: np.ndarray | None = None,
                   sun_dir: np.ndarray | None = None, *, seed: int | None = None) -> None:
    """Refuse a trajectory that reaches the night side, before it is flown.

    With ``positions`` (MCMF, ``(N, 3)``) and ``sun_dir``: the sun's elevation at every frame
    must be above 0 (the renderer's range). Without them: ``config.frames`` must not exceed
    :func:`daylight_frames` (every seed in daylight; a run of many seeds checks this once).

    Raises
    ------
    ConfigError
        Saying where the sun sets and how many frames are accepted.
    """
    if positions is None or sun_dir is None:
        if getattr(config.trajectory, "kind", "orbit") == "descent":
            return  # each descent draws its sun until all of it is in daylight
        if config.frames > daylight_frames(config):
            raise ConfigError(
                f"trajectories of {config.frames} frames can reach the night side (the sun "
                f"would set before their ends); {_daylight_advice(config)}")
        return
    pos = np.asarray(positions, dtype=float)
    up = pos / np.linalg.norm(pos, axis=-1, keepdims=True)
    el = np.degrees(np.arcsin(np.clip(up @ np.asarray(sun_dir, dtype=float), -1.0, 1.0)))
    night = np.flatnonzero(el <= 0.0)
    if len(night):
        k = int(night[0]) if el[0] > 0 else int(night[-1])  # where the sun sets (or rises)
        which = f"of seed {seed} " if seed is not None else ""
        raise ConfigError(
            f"the trajectory {which}reaches the night side: {len(night)} of its {len(el)} "
            f"frames have the sun below the horizon ({el[k]:.2f} deg at frame {k}; it must "
            f"stay above 0); {_daylight_advice(config)}")


class TrajectorySetup:
    """Everything of a trial that depends only on the config and the seed."""

    def __init__(self, config: ScenarioConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        c = config
        self.camera = Camera(c.camera.width, c.camera.height, c.camera.fov_deg)
        self.world = scenario_world(c)
        self.descent = None
        if c.trajectory.kind == "descent":
            self._setup_descent()
        else:
            self._setup_orbit()
        tilt = (c.camera.off_nadir_deg, c.camera.off_nadir_azimuth_deg)
        self.poses = [  # nadir (off_nadir_deg = 0): nadir_pose exactly
            oblique_pose(p, v, *tilt)
            for p, v in zip(self.trajectory.position, self.trajectory.velocity, strict=True)
        ]
        if getattr(self.world, "kind", None) == "wac":  # every footprint on the mosaic
            from lunanet.coverage import require_covered

            for pose in self.poses:
                require_covered(self.world, pose, self.camera)
        self.attitude_errors = None
        if c.attitude.star_tracker:
            from lunanet.sim.descent import draw_attitude_errors

            self.attitude_errors = draw_attitude_errors(
                [seed, _ATTITUDE], c.frames, noise_rad=c.attitude.noise_rad,
                bias_rad=c.attitude.bias_rad)
        self._setup_filter_start()

    def told_attitude(self, k: int) -> np.ndarray:
        """The attitude (MCMF -> camera) the navigator is told at frame ``k``: the true one,
        or the star tracker's (``[attitude]``; :class:`lunanet.sim.descent.AttitudeErrors`)."""
        r = self.poses[k].R
        return r if self.attitude_errors is None else self.attitude_errors.told(k, r)

    def _setup_descent(self) -> None:
        """The descent trajectory and its sun (:mod:`lunanet.sim.descent`)."""
        from lunanet.orbit import InitialConditions
        from lunanet.sim.descent import descent_sun, plan_descent

        c, seed = self.config, self.seed
        self.descent, self.trajectory = plan_descent(
            c, seed, np.random.default_rng([seed, _ORBIT]), self.world, self.camera)
        alt0 = (float(np.linalg.norm(self.trajectory.position[0])) - moon.RADIUS_M) / 1e3
        # the record's "alt_km": the altitude of the first frame (angles unused)
        self.initial_conditions = InitialConditions(max(alt0, 5.0), 0.0, 0.0, 0.0)
        self.sun_dir = descent_sun(c, np.random.default_rng([seed, _SUN]), self.trajectory)

    def _setup_orbit(self) -> None:
        c, seed = self.config, self.seed
        duration = (c.frames - 1) * c.dt_s
        coverage = trajectory_coverage(self.world)
        if getattr(self.world, "track_region", "test") not in ("test", None):
            from lunanet.protocol import wac_footprint_coverage

            # the wac world's validation / training region: footprints kept off 75-105 E and
            # 150-180 E as well
            coverage = wac_footprint_coverage(self.world)
        kwargs = {}
        if coverage is not None:
            # +2 km: J2 makes the near-circular orbit breathe by well under a kilometre.
            kwargs = {"coverage": coverage,
                      "margin_deg": footprint_margin_deg(self.camera, c.orbit.alt_km_max + 2.0,
                                                         c.camera.off_nadir_deg)}
        track = _track_boxes(self.world)
        if track is not None:
            kwargs["track_coverage"] = track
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
            if track is not None:
                raise ConfigError(
                    f"the wac world has no such trajectory: {exc}; its ground tracks stay "
                    f"inside the WAC {self.world.track_region} region and every frame inside "
                    "the mosaic: use fewer frames or a lower altitude ([orbit] alt_km_min / "
                    "alt_km_max)") from None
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
        if getattr(self.world, "kind", None) == "wac":  # the mosaic's lighting (az still drawn)
            from lunanet.render.wac import WAC_SUN_AZIMUTH_DEG

            az = np.radians(WAC_SUN_AZIMUTH_DEG)
        mid = self.trajectory.position[c.frames // 2]
        lat, lon, _ = moon.vector_to_latlon(mid)
        east, north, up = moon.enu_frame(lat, lon)
        self.sun_dir = np.cos(el) * (np.sin(az) * east + np.cos(az) * north) + np.sin(el) * up
        check_daylight(c, self.trajectory.position, self.sun_dir, seed=self.seed)

    def _setup_filter_start(self) -> None:
        c, seed = self.config, self.seed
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
        elif c.init == "lost":
            self.x0_position = None
            self.x0_velocity = None
        else:
            self.x0_position = self.trajectory.position[0].copy()
            self.x0_velocity = self.trajectory.velocity[0].copy()
        self.world_kind = c.world.kind
        self.lost_altitude_bias_m = 0.0
        if c.init == "lost":
            self.lost_altitude_bias_m = float(np.random.default_rng([seed, _LOST_ALT]).normal(
                0.0, c.recovery.altitude_sigma_m))

    def coarse_altitude_m(self, k: int) -> float | None:
        """The coarse altitude (m above the sphere) a lost start identifies frame ``k`` with
        (the true one plus the trajectory's bias); None for other starts."""
        if self.config.init != "lost":
            return None
        alt = float(np.linalg.norm(self.trajectory.position[k])) - moon.RADIUS_M
        return max(alt + self.lost_altitude_bias_m, 1000.0)

    def recovery_params(self) -> RecoveryParams | None:
        """The navigator's recovery settings (``config.recovery``): None when recovery is off
        and the start is not lost (the navigator as before)."""
        c = self.config
        if not (c.recovery_enabled or c.init == "lost"):
            return None
        r = c.recovery
        return RecoveryParams(
            detect_divergence=c.recovery_enabled,
            nis_window_frames=r.nis_window_frames,
            nis_false_alarm=r.nis_false_alarm,
            collapse_frames=r.collapse_frames,
            min_predicted_craters=r.min_predicted_craters,
            min_detections=r.min_detections,
            reset_velocity_sigma_factor=r.reset_velocity_sigma_factor,
            reset_min_velocity_sigma_m_s=r.reset_min_velocity_sigma_m_s,
            min_position_sigma_m=r.min_position_sigma_m,
            acquire_baseline_frames=r.acquire_baseline_frames,
            acquire_min_fixes=r.acquire_min_fixes,
            acquire_multi_frame=r.acquire_multi_frame,
            acquire_window_frames=r.acquire_window_frames,
            acquire_min_distinct=r.acquire_min_distinct,
            reacquire_confirm_fixes=r.reacquire_confirm_fixes,
            reacquire_gate_m=r.reacquire_gate_m,
            max_reacquire_frames=r.max_reacquire_frames,
            holdoff_frames=r.holdoff_frames,
            imu_gate_false_alarm=r.imu_gate_false_alarm,
            fallback_position_sigma_m=r.fallback_position_sigma_m,
        )

    def fault_plan(self, catalog: CraterCatalog) -> FaultPlan | None:
        """The trajectory's faults (:func:`lunanet.sim.faults.draw_fault_plan`), None when
        every fault is off."""
        if not self.config.faults.enabled:
            return None
        return draw_fault_plan(self.config.faults, self.seed, self.config.frames,
                               catalog=catalog, camera=self.camera, poses=self.poses)

    def render_seed(self, k: int) -> int:
        return int(np.random.default_rng([self.seed, _RENDER, k]).integers(2**31))

    def navigator_config(self, detector: str | None = None, *, tuned: bool = True
                         ) -> NavigatorConfig:
        """The navigator settings of ``detector`` in this trial: every noise figure from
        ``config.filter`` or, where it gives none, the detector's measured one
        (:meth:`lunanet.sim.scenario.FilterConfig.navigator_config`, which
        :meth:`~lunanet.sim.scenario.FilterConfig.noise_figures` explains), the matcher's
        other settings from ``config.match`` (:class:`lunanet.sim.scenario.MatchSection`).
        ``tuned=False``: without the filter's tuning factors (the figures the bound uses)."""
        cfg = self.config.filter.navigator_config(detector, self.world_kind, self.config.match,
                                                  tuned=tuned)
        att = self.config.attitude
        # the filter models the star tracker's errors when told to (``estimate``); the bound
        # (``tuned=False``) always has the true error model
        if att.star_tracker and (att.estimate or not tuned):
            cfg = replace(cfg, ekf=replace(cfg.ekf, attitude_noise_sigma_rad=att.noise_rad,
                                           attitude_bias_sigma_rad=att.bias_rad))
        if self.config.camera.off_nadir_deg > 0 and cfg.match.max_shape_difference == 0:
            cfg = replace(cfg, match=replace(cfg.match,
                                             max_shape_difference=OBLIQUE_SHAPE_DIFFERENCE))
        rp = self.recovery_params()
        return cfg if rp is None else replace(cfg, recovery=rp)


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
        self.events: list[dict] = []
        self.spurious: list = []
        self.plan: FaultPlan | None = None
        self.bias_est: tuple[np.ndarray, np.ndarray] | None = None
        # The bound's crater priors: the measured landmark error model (None: the constant
        # sigma), without the filter's tuning factors: the bound is of the noise the
        # detections have, not of what the filter assumes.
        cfg = setup.navigator_config(detector, tuned=False)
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
        self.nees[k] = (float(err @ np.linalg.solve(est.covariance, err))
                        if np.all(np.isfinite(est.covariance)) else np.nan)  # lost: no state
        self.events.extend(e.as_dict() for e in getattr(est, "events", ()))
        if getattr(est, "attitude_bias_rad", None) is not None:
            self.bias_est = (est.attitude_bias_rad, est.attitude_bias_sigma_rad)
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
        cfg = s.navigator_config(self.detector, tuned=False)  # the bound: measured noise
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
                **self._recovery_meta(),
                **self._descent_meta(),
            },
        )

    def _descent_meta(self) -> dict:
        """``trajectory`` (a descent: its elements, first and last altitude) and ``attitude``
        (a star tracker: the assumed error model, the true errors drawn, the filter's final
        bias estimate); empty for an orbit with the exact attitude (records as before)."""
        s = self.setup
        out: dict = {}
        if s.descent is not None:
            d = s.descent
            alt = (np.linalg.norm(s.trajectory.position, axis=1) - moon.RADIUS_M) / 1e3
            out["trajectory"] = {
                "kind": "descent", "apoapsis_alt_km": d.apoapsis_alt_km,
                "periapsis_alt_km": d.periapsis_alt_km,
                "periapsis_lat_deg": d.periapsis_lat_deg,
                "periapsis_lon_deg": d.periapsis_lon_deg, "heading_deg": d.heading_deg,
                "duration_s": d.duration_s, "first_alt_km": float(alt[0]),
                "last_alt_km": float(alt[-1]),
                "insertion_delta_v_m_s": d.insertion_delta_v_m_s,
                "two_body": not s.config.trajectory.j2}
        if s.attitude_errors is not None:
            a = s.config.attitude
            rec = {"assumed": {"noise_deg": a.noise_deg if a.estimate else 0.0,
                               "bias_deg": a.bias_deg if a.estimate else 0.0,
                               "estimated": a.estimate},
                   "true": {"noise_sigma_deg": a.noise_deg, "bias_sigma_deg": a.bias_deg,
                            **s.attitude_errors.record()}}
            if self.bias_est is not None:
                rec["estimated_bias_deg"] = np.degrees(self.bias_est[0]).tolist()
                rec["estimated_bias_sigma_deg"] = np.degrees(self.bias_est[1]).tolist()
            out["attitude"] = rec
        cam = s.config.camera
        if cam.off_nadir_deg > 0:  # oblique views (issue 27 item 3); nadir records as before
            out["camera"] = {"off_nadir_deg": cam.off_nadir_deg,
                             "off_nadir_azimuth_deg": cam.off_nadir_azimuth_deg,
                             "max_shape_difference": s.navigator_config(
                                 self.detector).match.max_shape_difference,
                             "foreshortening_aware_detection": True}
        return out

    def _recovery_meta(self) -> dict:
        """``faults``, ``nav_events`` and (lost start) ``acquired_frame`` and
        ``coarse_altitude_bias_m``; empty for trials without faults, recovery or a lost start
        (their records stay as before)."""
        c = self.setup.config
        out: dict = {}
        if self.plan is not None:
            out["faults"] = self.plan.record(self.spurious)
        if c.recovery_enabled or c.init == "lost" or self.plan is not None:
            out["nav_events"] = list(self.events)
        if c.init == "lost":
            acq = [e["frame"] for e in self.events if e["kind"] == "acquired"]
            out["acquired_frame"] = acq[0] if acq else None
            out["coarse_altitude_bias_m"] = self.setup.lost_altitude_bias_m
        return out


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
        plan = setup.fault_plan(cat)
        nav_cat = cat if plan is None else plan.navigation_catalog(cat)
        pairs = [(d, float(b)) for d in detectors for b in brightness_levels]
        dets = {d: make_detector(d) for d in detectors}
        sun_bias = {d: config.filter.noise_figures(d, setup.world_kind, config.match)
                    .sun_bias_over_r for d in detectors}
        tilt = config.camera.off_nadir_deg
        identifier = _Identifier(cat) if tilt <= 0 else _Identifier(
            cat, nadir_cam=nadir_in_camera(tilt, config.camera.off_nadir_azimuth_deg))
        navs, recs = {}, {}
        for d, b in pairs:
            navs[d, b] = Navigator(
                cam,
                nav_cat,
                None,  # detections come from run_detector below
                setup.navigator_config(d),
                position=setup.x0_position,
                velocity=setup.x0_velocity,
                seed=int(np.random.default_rng([seed, _MATCH]).integers(2**31)),
                identifier=identifier,
            )
            recs[d, b] = _Recorder(setup, d, b)
            recs[d, b].plan = plan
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
            dt = config.dt_s if k > 0 else 0.0
            attitude = setup.told_attitude(k)
            if plan is not None:
                accel = plan.accel(k, accel) if k > 0 else accel
                attitude = plan.attitude(k, attitude)
                if plan.missed[k]:
                    for p in pairs:
                        t0 = time.perf_counter()
                        est = navs[p].coast(accel, dt)
                        recs[p].elapsed += time.perf_counter() - t0
                        recs[p].record(k, est, np.zeros(0, dtype=int), rad.truth, None)
                    continue
            image_fault = "" if plan is None else plan.image_fault(k)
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
                if image_fault:
                    image = corrupt_image(image, image_fault)
                for d in detectors:
                    t0 = time.perf_counter()
                    view = _frame_view(setup, navs[d, b], cam, pose, attitude)
                    # A truth reader knows each detection's origin: exact identities (origin
                    # None for image detectors: identities by the detector-metric rule).
                    if image_fault and reads_truth(dets[d]):
                        found, origin = [], np.zeros(0, dtype=int)  # nothing to see
                    else:
                        found, origin = run_detector(
                            dets[d], image, sun_azimuth_image_rad=rad.sun_azimuth_image_rad,
                            truth_ellipses=frame_truth.truth_ellipses, image_shape=shape,
                            seed=truth_seed, view=view,
                        )
                        # the detector's measured sun-ward centre bias (issue 15)
                        found = remove_sun_bias(found, sun_bias[d], rad.sun_azimuth_image_rad)
                    if plan is not None and plan.config.spurious_fraction > 0:
                        extra = spurious_detections(plan, k, len(found),
                                                    frame_truth.truth_ellipses,
                                                    frame_truth.truth_catalog_id, shape)
                        recs[d, b].spurious.append(extra)
                        if extra.detections:
                            found = list(found) + list(extra.detections)
                            if origin is not None:
                                origin = np.concatenate([
                                    np.asarray(origin, dtype=int), extra.background_rows,
                                    np.full(extra.n_random, -1, dtype=int)])
                    est = navs[d, b].step(
                        image,
                        accel,
                        dt,
                        attitude,
                        detections=found,
                        altitude_m=setup.coarse_altitude_m(k),
                    )
                    recs[d, b].elapsed += time.perf_counter() - t0
                    ids = detection_truth_ids(est.detections, frame_truth, shape, origin=origin)
                    recs[d, b].record(k, est, ids, rad.truth, frame_truth)
        return [recs[p].result() for p in pairs]


def _frame_view(setup: TrajectorySetup, nav: Navigator, camera: Camera, pose: Pose,
                attitude: np.ndarray) -> SurfaceView | None:
    """The detector's view of an oblique frame: the attitude the navigator is told, at the
    filter's position estimate (the true position before the filter starts, e.g. lost in
    space: the pointing law keeps the tilt from the local vertical known). None for nadir
    trials: their detections stay those of the image rule, bit for bit."""
    if setup.config.camera.off_nadir_deg <= 0:
        return None
    pos = pose.position if nav.ekf is None else nav.ekf.position
    try:
        return SurfaceView(camera, Pose(pos, attitude))
    except GeometryError:  # an estimate inside the Moon: no view, the image rule
        return None


class _Identifier:
    """The lost-in-space identifier of a trial's navigators
    (:func:`lunanet.identify.identify_craters` on ``catalog``), imported when first called:
    trials that never identify do not load it."""

    def __init__(self, catalog: CraterCatalog, nadir_cam: np.ndarray | None = None) -> None:
        self.catalog = catalog
        self.nadir_cam = nadir_cam  # an oblique camera's local vertical (the pointing law)
        self._fn = None
        self._config = None

    def __call__(self, detections, camera, *, altitude_m, attitude=None):
        if self._fn is None:
            from lunanet.identify import IdentifyConfig, identify_craters

            self._fn = identify_craters
            # Keep the 3-crater pose hypotheses for the navigator's multi-frame acquisition
            # (RecoveryParams.acquire_multi_frame); the single-frame decision is unchanged.
            self._config = IdentifyConfig(keep_hypotheses_min_verified=3)
        kw = {} if self.nadir_cam is None else {"nadir_cam": self.nadir_cam}
        return self._fn(detections, camera, altitude_m=altitude_m, attitude=attitude,
                        catalog=self.catalog, config=self._config, **kw)


def trial_world_info(config: ScenarioConfig) -> dict:
    """The JSON record of a scenario's world: ``world`` and, for the real world, ``terrain``
    (:func:`lunanet.coverage.world_info`)."""
    return world_info(scenario_world(config))


def run_trial(
    config: ScenarioConfig, detector: str, brightness: float, seed: int, *, progress: bool = False
) -> TrialResult:
    """One trajectory flown by one detector at one brightness (see the module docstring)."""
    return run_trajectory_group(config, seed, [detector], [brightness], progress=progress)[0]
