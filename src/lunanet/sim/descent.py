"""Descent trajectories and star-tracker attitude errors of a trial (issue 27).

A descent (``[trajectory] kind = "descent"``, :class:`lunanet.sim.scenario.TrajectoryConfig`)
is the Keplerian ellipse of :class:`lunanet.orbit.DescentConditions`: a descent-orbit
insertion burn on a circular orbit at ``apoapsis_alt_km`` lowers the periapsis to
``periapsis_alt_km``; the trial's frames are the last ``frames`` before periapsis, ``dt_s``
apart, the last at periapsis. The periapsis (the end of the ground track) lies over the
configured box (default: the GLD100 256 px/deg training block S15_N00_W015_E000), drawn per
trajectory seed, and the heading there is drawn among those whose every frame sees only ground
the world has terrain for and the map lists densely (:func:`check_descent_coverage`): a
descent is never flown blind. Where no heading works (or the fixed one does not), the
trajectory is refused with a one-line :class:`~lunanet.errors.ConfigError`.

The map's dense coverage is LU1319381's (``--map lu1319381`` or ``auto``; at 20-30 km the
Head 2010 + Povilaitis 2018 craters, 5 km and up, are a few per frame at best, so ``auto``'s
fall-back to them is refused too); with ``--map head-povilaitis`` only the terrain limits the
descent (that map is global).

The sun is drawn over the periapsis (the landing site's light), elevation uniform in the
``[sun]`` range and azimuth uniform, redrawn (same stream) until every frame of the descent is
in daylight.

Attitude errors (``[attitude] star_tracker = true``): the navigator is told
``Rot(-d_k) R_k`` for the true attitude ``R_k`` (MCMF -> camera), ``d_k = b + n_k`` a small
rotation of the camera frame (camera axes, rad), ``b ~ N(0, bias^2 I)`` once per trajectory
and ``n_k ~ N(0, noise^2 I)`` per frame, from their own random stream keyed on the seed
(:func:`draw_attitude_errors`).
"""

from __future__ import annotations

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, nadir_pose
from lunanet.coverage import frame_ground_latlon, world_coverage
from lunanet.errors import ConfigError, GeometryError
from lunanet.nav.ekf import small_rotation
from lunanet.orbit import (
    DescentConditions,
    Trajectory,
    descent_orbit_state,
    inside_coverage,
    propagate,
)

__all__ = [
    "AttitudeErrors",
    "check_descent_coverage",
    "descent_sun",
    "draw_attitude_errors",
    "plan_descent",
]

_HEADING_TRIES = 72  # headings drawn before a descent is refused


def _fly(dc: DescentConditions, frames: int, dt_s: float, j2: bool) -> Trajectory:
    r0, v0 = descent_orbit_state(dc)
    kw = {} if j2 else {"j2": 0.0}
    return propagate(r0, v0, n_frames=frames, dt=dt_s, **kw)


def check_descent_coverage(world, camera: Camera, trajectory: Trajectory) -> None:
    """Refuse a descent whose frames see ground without terrain or without the dense map.

    Every frame's outline (:func:`lunanet.coverage.frame_ground_latlon`, nadir camera) must
    lie inside :func:`lunanet.coverage.world_coverage` (the real world's DEM; LU1319381's
    boxes for that map) and inside the map's dense coverage (``catalog.complete``:
    LU1319381's present tiles for ``lu1319381`` and ``auto``).

    Raises
    ------
    ConfigError
        One line: the first frame, its place and altitude, and what does not cover it.
    """
    boxes = world_coverage(world)
    complete = getattr(getattr(world, "catalog", None), "complete", None)
    for k, (p, v) in enumerate(zip(trajectory.position, trajectory.velocity, strict=True)):
        lat, lon = frame_ground_latlon(nadir_pose(p, v), camera)
        la, lo, alt = moon.vector_to_latlon(p)
        where = (f"descent frame {k} (sub-camera point {np.degrees(la):.2f} deg, "
                 f"{np.degrees(lo):.2f} deg E, {alt / 1e3:.1f} km)")
        if complete is not None:  # first: its message names the map's missing tile
            ok = complete.covers(lat, lon)
            if not np.all(ok):
                from lunanet.catalog.maps import _tile_text

                i = int(np.flatnonzero(~ok)[0])
                raise ConfigError(
                    f"{where} sees ground at {lat[i]:.2f} deg, {lon[i]:.2f} deg E where the "
                    f"dense map ({complete.name or 'LU1319381'}) has no craters "
                    f"({_tile_text(float(lat[i]), float(lon[i]))}: unknown ground); a descent "
                    "is not flown without it: choose another periapsis or heading "
                    "([trajectory] periapsis_lat_deg, periapsis_lon_deg, heading_deg) or fewer "
                    f"frames, over its coverage ({complete.describe()})")
        if boxes is not None and not np.all(inside_coverage(lat, lon, boxes)):
            shown = ", ".join(f"lat {b[0]:g}..{b[1]:g} lon {b[2]:g}..{b[3]:g}" for b in boxes[:6])
            raise ConfigError(
                f"{where} sees ground outside the world's terrain and map coverage ({shown}"
                f"{', ...' if len(boxes) > 6 else ''} deg); choose another periapsis or "
                "heading ([trajectory] periapsis_lat_deg, periapsis_lon_deg, heading_deg), "
                "fewer frames, or a DEM / map that covers it")


def plan_descent(config, seed: int, rng: np.random.Generator, world, camera: Camera
                 ) -> tuple[DescentConditions, Trajectory]:
    """The descent of trajectory ``seed``: conditions and the sampled truth trajectory.

    The periapsis is ``[trajectory] periapsis_lat_deg / _lon_deg`` or a point uniform on the
    sphere inside ``periapsis_box_deg`` less ``periapsis_margin_deg``; the heading is
    ``heading_deg`` or drawn uniformly, up to 72 times, until :func:`check_descent_coverage`
    passes. ``rng`` is the trial's orbit stream.

    Raises
    ------
    ConfigError
        The descent (or every heading tried) leaves the coverage; bad descent elements.
    """
    t = config.trajectory
    duration = (config.frames - 1) * float(config.dt_s)
    if t.periapsis_lat_deg is not None:
        lat, lon = float(t.periapsis_lat_deg), float(t.periapsis_lon_deg)
    else:
        la0, la1, lo0, lo1 = t.periapsis_box_deg
        m = t.periapsis_margin_deg
        la0, la1, lo0, lo1 = la0 + m, la1 - m, lo0 + m, lo1 - m
        if la0 >= la1 or lo0 >= lo1:
            raise ConfigError(f"[trajectory] periapsis_margin_deg {m:g} leaves nothing of "
                              f"periapsis_box_deg {list(t.periapsis_box_deg)}")
        z = rng.uniform(np.sin(np.radians(la0)), np.sin(np.radians(la1)))
        lat, lon = float(np.degrees(np.arcsin(z))), float(rng.uniform(lo0, lo1))
    fixed = t.heading_deg is not None
    headings = [float(t.heading_deg)] if fixed else rng.uniform(0.0, 360.0, _HEADING_TRIES)
    last: ConfigError | None = None
    for h in headings:
        try:
            dc = DescentConditions(t.apoapsis_alt_km, t.periapsis_alt_km, lat, lon, float(h),
                                   duration)
            tr = _fly(dc, config.frames, config.dt_s, t.j2)
        except GeometryError as exc:
            raise ConfigError(f"descent of seed {seed}: {exc}") from None
        try:
            check_descent_coverage(world, camera, tr)
        except ConfigError as exc:
            last = exc
            continue
        return dc, tr
    if fixed:
        raise ConfigError(f"descent of seed {seed} refused: {last}") from None
    raise ConfigError(
        f"descent of seed {seed} refused: no heading of {_HEADING_TRIES} drawn keeps the "
        f"{duration:g} s descent to the periapsis at {lat:.2f} deg, {lon:.2f} deg E over "
        f"covered ground; the last: {last}") from None


def descent_sun(config, rng: np.random.Generator, trajectory: Trajectory) -> np.ndarray:
    """MCMF unit sun direction of a descent: elevation uniform in the ``[sun]`` range and
    azimuth uniform over the periapsis (last frame), redrawn until every frame sees the sun
    above the horizon (100 draws, then :class:`ConfigError`)."""
    end = trajectory.position[-1]
    lat, lon, _ = moon.vector_to_latlon(end)
    east, north, up = moon.enu_frame(lat, lon)
    ups = trajectory.position / np.linalg.norm(trajectory.position, axis=1, keepdims=True)
    for _ in range(100):
        el = np.radians(rng.uniform(config.sun.elevation_deg_min, config.sun.elevation_deg_max))
        az = np.radians(rng.uniform(0.0, 360.0))
        sun = np.cos(el) * (np.sin(az) * east + np.cos(az) * north) + np.sin(el) * up
        if np.all(ups @ sun > 0.0):
            return sun
    raise ConfigError(
        f"no sun of elevation {config.sun.elevation_deg_min:g}-"
        f"{config.sun.elevation_deg_max:g} deg over the periapsis keeps the whole descent in "
        "daylight (100 draws); use fewer frames or a higher [sun] elevation_deg_min")


class AttitudeErrors:
    """One trajectory's star-tracker errors (rad, camera axes): ``bias`` (3,) and ``noise``
    (frames, 3); the told attitude of frame ``k`` is :meth:`told`."""

    def __init__(self, bias_rad: np.ndarray, noise_rad: np.ndarray) -> None:
        self.bias = np.asarray(bias_rad, dtype=float).reshape(3)
        self.noise = np.asarray(noise_rad, dtype=float).reshape(-1, 3)

    def error(self, k: int) -> np.ndarray:
        """``d_k = b + n_k`` (rad): true attitude ``Rot(d_k) R_told``."""
        return self.bias + self.noise[k]

    def told(self, k: int, attitude_R: np.ndarray) -> np.ndarray:  # noqa: N803
        """The attitude the star tracker reports for the true ``attitude_R`` at frame ``k``:
        ``Rot(-d_k) R``."""
        return small_rotation(-self.error(k)) @ np.asarray(attitude_R, dtype=float)

    def record(self) -> dict:
        """The true errors, degrees: the bias and the white noise's per-axis mean and std."""
        n = np.degrees(self.noise)
        return {"bias_deg": np.degrees(self.bias).tolist(),
                "noise_mean_deg": n.mean(axis=0).tolist(),
                "noise_std_deg": n.std(axis=0).tolist()}


def draw_attitude_errors(seed_key, frames: int, *, noise_rad: float, bias_rad: float
                         ) -> AttitudeErrors:
    """Star-tracker errors of one trajectory, from the stream ``numpy.random.default_rng(
    seed_key)``: the bias first (3 normal draws), then the noise (``frames x 3``)."""
    rng = np.random.default_rng(seed_key)
    bias = rng.normal(0.0, 1.0, 3) * bias_rad
    noise = rng.normal(0.0, 1.0, (int(frames), 3)) * noise_rad
    return AttitudeErrors(bias, noise)
