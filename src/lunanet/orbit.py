"""Lunar orbits: initial conditions, two-body + J2 propagation in the Moon-fixed frame.

The state is propagated in the rotating Moon-fixed frame (MCMF), where the equations of motion
carry the Coriolis and centrifugal terms of the Moon's rotation,
``a = g(r) - 2 w x v - w x (w x r)``, with ``g`` the two-body plus J2 gravity (Vallado,
"Fundamentals of Astrodynamics and Applications", 4th ed., eq. 8-27). Since J2 gravity is
axisymmetric about the spin axis, the Jacobi integral
``E = |v|^2 / 2 - U(r) - |w x r|^2 / 2`` is conserved, which the tests check.

The "total acceleration" of a trajectory sample is the MCMF second derivative of position:
what an ideal inertial navigation system with a known gravity model delivers to the filter
(the LunaNet paper's ``U``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from lunanet import moon
from lunanet.errors import GeometryError

__all__ = [
    "MOON_ROTATION_RAD_S",
    "Box",
    "DescentConditions",
    "InitialConditions",
    "Trajectory",
    "acceleration_mcmf",
    "circular_orbit_state",
    "descent_orbit_state",
    "ground_track_latlon",
    "inside_coverage",
    "jacobi_integral",
    "kepler_state",
    "propagate",
    "sample_initial_conditions",
]

MOON_ROTATION_RAD_S: float = 2.6617073e-6
"""Sidereal rotation rate of the Moon (27.321661 d), rad/s."""


@dataclass(frozen=True)
class InitialConditions:
    """A near-circular orbit: altitude (km, an edge unit), angles in radians."""

    alt_km: float
    inclination: float
    raan: float
    arg_latitude: float

    def __post_init__(self) -> None:
        vals = (self.alt_km, self.inclination, self.raan, self.arg_latitude)
        if not all(np.isfinite(v) for v in vals):
            raise GeometryError(f"orbit elements must be finite; got {vals}")
        if not (5.0 <= self.alt_km <= 10_000.0):
            raise GeometryError(f"orbit altitude must be in [5, 10000] km; got {self.alt_km} km")
        if not (0.0 <= self.inclination <= np.pi):
            raise GeometryError(f"inclination must be in [0, pi] rad; got {self.inclination}")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples of a trajectory in MCMF: ``t`` (s), position (m), velocity (m/s), acceleration."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class DescentConditions:
    """A descent orbit: the Keplerian ellipse left by a descent-orbit insertion burn.

    The burn lowers the periapsis of a circular orbit at ``apoapsis_alt_km`` to
    ``periapsis_alt_km``; the ellipse's periapsis lies over ``(periapsis_lat_deg,
    periapsis_lon_deg)`` (MCMF, planetocentric, east longitude, at the time of periapsis),
    crossed at ``heading_deg`` (degrees from north towards east, inertial). The trajectory is
    sampled over the ``duration_s`` seconds before periapsis, so its last frame is the
    periapsis. Altitudes above the 1737.4 km sphere, km (an edge unit).
    """

    apoapsis_alt_km: float
    periapsis_alt_km: float
    periapsis_lat_deg: float
    periapsis_lon_deg: float
    heading_deg: float
    duration_s: float

    def __post_init__(self) -> None:
        vals = (self.apoapsis_alt_km, self.periapsis_alt_km, self.periapsis_lat_deg,
                self.periapsis_lon_deg, self.heading_deg, self.duration_s)
        if not all(np.isfinite(v) for v in vals):
            raise GeometryError(f"descent elements must be finite; got {vals}")
        if not (1.0 <= self.periapsis_alt_km <= self.apoapsis_alt_km <= 10_000.0):
            raise GeometryError(
                "descent altitudes must satisfy 1 <= periapsis_alt_km <= apoapsis_alt_km <= "
                f"10000 km; got periapsis {self.periapsis_alt_km} km, apoapsis "
                f"{self.apoapsis_alt_km} km")
        if not (-90.0 <= self.periapsis_lat_deg <= 90.0):
            raise GeometryError(f"periapsis latitude must be in [-90, 90] deg; got "
                                f"{self.periapsis_lat_deg}")
        if self.duration_s < 0 or self.duration_s > 0.5 * self.period_s:
            raise GeometryError(
                f"the descent lasts at most half an orbit before periapsis "
                f"({0.5 * self.period_s:.0f} s, from the apoapsis); got {self.duration_s:g} s")

    @property
    def semi_major_axis_m(self) -> float:
        """``a = (r_a + r_p) / 2`` (m)."""
        return moon.RADIUS_M + 0.5e3 * (self.apoapsis_alt_km + self.periapsis_alt_km)

    @property
    def eccentricity(self) -> float:
        """``e = (r_a - r_p) / (r_a + r_p)``."""
        ra = moon.RADIUS_M + self.apoapsis_alt_km * 1e3
        rp = moon.RADIUS_M + self.periapsis_alt_km * 1e3
        return (ra - rp) / (ra + rp)

    @property
    def period_s(self) -> float:
        """Orbital period ``2 pi sqrt(a^3 / GM)`` (s)."""
        return 2 * np.pi * np.sqrt(self.semi_major_axis_m**3 / moon.GM_M3_S2)

    @property
    def insertion_delta_v_m_s(self) -> float:
        """Speed change of the descent-orbit insertion burn at the apoapsis (m/s, > 0 is a
        braking burn): circular speed minus the ellipse's apoapsis speed (vis-viva)."""
        ra = moon.RADIUS_M + self.apoapsis_alt_km * 1e3
        a = self.semi_major_axis_m
        return float(np.sqrt(moon.GM_M3_S2 / ra) - np.sqrt(moon.GM_M3_S2 * (2 / ra - 1 / a)))


def kepler_state(a_m: float, e: float, t_from_periapsis_s: float):
    """Position and velocity (m, m/s) in the perifocal frame of a Keplerian ellipse.

    The perifocal frame has ``x`` towards the periapsis and ``y`` along the velocity there.
    Kepler's equation ``M = E - e sin E`` (``M = n t``, ``n = sqrt(GM / a^3)``) is solved by
    Newton's method from ``E = M`` (converges for ``e < 1``; Vallado, "Fundamentals of
    Astrodynamics and Applications", 4th ed., algorithm 2), then ``r = a (cos E - e,
    sqrt(1 - e^2) sin E)`` and ``v = sqrt(GM a) / r (-sin E, sqrt(1 - e^2) cos E)``
    (Curtis, "Orbital Mechanics for Engineering Students", ch. 3).
    """
    if not (0.0 <= e < 1.0 and a_m > 0):
        raise GeometryError(f"an ellipse needs a > 0 and 0 <= e < 1; got a={a_m}, e={e}")
    mu = moon.GM_M3_S2
    m_anom = np.sqrt(mu / a_m**3) * float(t_from_periapsis_s)
    ecc_anom = m_anom
    for _ in range(50):
        step = (ecc_anom - e * np.sin(ecc_anom) - m_anom) / (1.0 - e * np.cos(ecc_anom))
        ecc_anom -= step
        if abs(step) < 1e-15:
            break
    ce, se = np.cos(ecc_anom), np.sin(ecc_anom)
    b = np.sqrt(1.0 - e * e)
    r = a_m * np.array([ce - e, b * se, 0.0])
    rn = a_m * (1.0 - e * ce)
    v = np.sqrt(mu * a_m) / rn * np.array([-se, b * ce, 0.0])
    return r, v


def descent_orbit_state(dc: DescentConditions, *, omega: float = MOON_ROTATION_RAD_S):
    """MCMF position (m) and velocity (m/s) at the start of a descent (``dc.duration_s``
    before periapsis).

    The inertial frame coincides with MCMF at the start (as :func:`circular_orbit_state`), so
    the periapsis, over ``(lat, lon)`` in MCMF at ``t_p = duration_s``, lies at inertial
    longitude ``lon + omega t_p``; the ellipse is placed there with its velocity along the
    heading, propagated back by ``t_p`` on the Kepler ellipse (:func:`kepler_state`) and
    returned in MCMF (velocity less ``w x r``).
    """
    t_p = float(dc.duration_s)
    lat = np.radians(dc.periapsis_lat_deg)
    lon_in = np.radians(dc.periapsis_lon_deg) + omega * t_p
    head = np.radians(dc.heading_deg)
    p_hat = np.array([np.cos(lat) * np.cos(lon_in), np.cos(lat) * np.sin(lon_in), np.sin(lat)])
    east = np.array([-np.sin(lon_in), np.cos(lon_in), 0.0])
    north = np.array([-np.sin(lat) * np.cos(lon_in), -np.sin(lat) * np.sin(lon_in),
                      np.cos(lat)])
    q_hat = np.cos(head) * north + np.sin(head) * east
    rp, vp = kepler_state(dc.semi_major_axis_m, dc.eccentricity, -t_p)
    r = rp[0] * p_hat + rp[1] * q_hat
    v = vp[0] * p_hat + vp[1] * q_hat
    w = np.array([0.0, 0.0, omega])
    return r, v - np.cross(w, r)


def gravity_mcmf(r: np.ndarray, *, j2: float = moon.J2) -> np.ndarray:
    """Two-body + J2 gravitational acceleration (m/s^2) at MCMF positions ``(..., 3)``."""
    r = np.asarray(r, dtype=float)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    rn2 = np.sum(r * r, axis=-1)
    rn = np.sqrt(rn2)
    mu = moon.GM_M3_S2
    k = 1.5 * j2 * (moon.RADIUS_M**2) / rn2
    zz = 5.0 * z * z / rn2
    common = -mu / rn**3
    ax = common * x * (1 + k * (1 - zz))
    ay = common * y * (1 + k * (1 - zz))
    az = common * z * (1 + k * (3 - zz))
    return np.stack([ax, ay, az], axis=-1)


def acceleration_mcmf(
    r: np.ndarray, v: np.ndarray, *, j2: float = moon.J2, omega: float = MOON_ROTATION_RAD_S
) -> np.ndarray:
    """Total MCMF acceleration: gravity plus Coriolis and centrifugal terms."""
    r = np.asarray(r, dtype=float)
    v = np.asarray(v, dtype=float)
    w = np.array([0.0, 0.0, omega])
    return gravity_mcmf(r, j2=j2) - 2 * np.cross(w, v) - np.cross(w, np.cross(w, r))


def jacobi_integral(
    r: np.ndarray, v: np.ndarray, *, j2: float = moon.J2, omega: float = MOON_ROTATION_RAD_S
) -> np.ndarray:
    """Jacobi integral (J/kg) in the rotating frame; constant along an exact trajectory."""
    r = np.asarray(r, dtype=float)
    v = np.asarray(v, dtype=float)
    rn2 = np.sum(r * r, axis=-1)
    rn = np.sqrt(rn2)
    sin2 = r[..., 2] ** 2 / rn2
    pot = moon.GM_M3_S2 / rn * (1 - j2 * (moon.RADIUS_M / rn) ** 2 * 0.5 * (3 * sin2 - 1))
    cent = 0.5 * omega**2 * (r[..., 0] ** 2 + r[..., 1] ** 2)
    return 0.5 * np.sum(v * v, axis=-1) - pot - cent


def circular_orbit_state(ic: InitialConditions, *, omega: float = MOON_ROTATION_RAD_S):
    """MCMF position (m) and velocity (m/s) of a circular orbit at epoch.

    The inertial frame coincides with MCMF at epoch; the velocity is the inertial circular speed
    ``sqrt(GM / r)`` minus the frame rotation ``w x r``.
    """
    rad = moon.RADIUS_M + ic.alt_km * 1e3
    i, o, u = ic.inclination, ic.raan, ic.arg_latitude
    # Perifocal-like frame: node vector n, and in-plane normal direction m.
    n = np.array([np.cos(o), np.sin(o), 0.0])
    m = np.array([-np.sin(o) * np.cos(i), np.cos(o) * np.cos(i), np.sin(i)])
    r = rad * (np.cos(u) * n + np.sin(u) * m)
    vdir = -np.sin(u) * n + np.cos(u) * m
    v_inertial = np.sqrt(moon.GM_M3_S2 / rad) * vdir
    w = np.array([0.0, 0.0, omega])
    return r, v_inertial - np.cross(w, r)


def propagate(
    r0: np.ndarray,
    v0: np.ndarray,
    *,
    n_frames: int = 120,
    dt: float = 2.5,
    j2: float = moon.J2,
    omega: float = MOON_ROTATION_RAD_S,
    rtol: float = 1e-12,
    atol_m: float = 1e-6,
) -> Trajectory:
    """Propagate an MCMF state and sample it every ``dt`` seconds (``n_frames`` samples).

    Integrated with scipy's DOP853 at ``rtol``; the default tolerances keep the relative
    Jacobi-integral error far below 1e-9 over a 300 s arc.
    """
    if n_frames < 1 or int(n_frames) != n_frames:
        raise GeometryError(f"n_frames must be a positive whole number; got {n_frames}")
    if not (np.isfinite(dt) and dt > 0):
        raise GeometryError(f"dt must be a positive number of seconds; got {dt}")
    r0 = np.asarray(r0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(v0))):
        raise GeometryError("initial position and velocity must be finite")
    if np.linalg.norm(r0) <= moon.RADIUS_M:
        raise GeometryError("initial position is inside the Moon")
    t_eval = np.arange(n_frames) * float(dt)

    def rhs(_t, s):
        return np.concatenate([s[3:], acceleration_mcmf(s[:3], s[3:], j2=j2, omega=omega)])

    if n_frames == 1:  # nothing to integrate (solve_ivp refuses an empty time span)
        pos, vel = r0[None, :].copy(), v0[None, :].copy()
        return Trajectory(t_eval, pos, vel, acceleration_mcmf(pos, vel, j2=j2, omega=omega))
    sol = solve_ivp(
        rhs,
        (0.0, float(t_eval[-1])),
        np.concatenate([r0, v0]),
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol_m,
    )
    if not sol.success:  # pragma: no cover - DOP853 does not fail on this smooth problem
        raise GeometryError(f"orbit propagation failed: {sol.message}")
    pos = sol.y[:3].T.copy()
    vel = sol.y[3:].T.copy()
    if np.any(np.linalg.norm(pos, axis=1) <= moon.RADIUS_M):
        raise GeometryError("the trajectory hits the Moon within the requested duration")
    acc = acceleration_mcmf(pos, vel, j2=j2, omega=omega)
    return Trajectory(t_eval, pos, vel, acc)


Box = tuple[float, float, float, float]
"""A coverage box ``(lat_min, lat_max, lon_min, lon_max)``, degrees (as ``Dem.bounds_deg()``).

Longitudes are east; ``lon_max`` may exceed 180 for a box crossing the antimeridian
(``lon_max - lon_min`` is the span, at most 360)."""

_RING = 16  # points on the footprint circle checked by inside_coverage
_TRACK_STEP_RAD = np.radians(0.25)  # spacing of the ground-track points checked
_BATCH = 64  # candidate orbits drawn at once by the coverage sampler
_MAX_BATCHES = 400  # 25,600 candidates before giving up


def _check_boxes(coverage: Sequence[Sequence[float]]) -> np.ndarray:
    boxes = np.asarray(coverage, dtype=float)
    if boxes.ndim != 2 or boxes.shape[1] != 4 or len(boxes) == 0:
        raise GeometryError(
            "coverage must be a non-empty list of (lat_min, lat_max, lon_min, lon_max) boxes in "
            f"degrees; got {coverage!r}"
        )
    lat0, lat1, lon0, lon1 = boxes.T
    span = lon1 - lon0
    if (not np.all(np.isfinite(boxes)) or np.any(lat0 < -90) or np.any(lat1 > 90)
            or np.any(lat0 >= lat1) or np.any(span <= 0) or np.any(span > 360 + 1e-9)):
        raise GeometryError(
            "each coverage box must have -90 <= lat_min < lat_max <= 90 and "
            f"0 < lon_max - lon_min <= 360 (degrees); got {boxes.tolist()}"
        )
    return boxes


def inside_coverage(
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    coverage: Sequence[Sequence[float]],
    *,
    margin_deg: float = 0.0,
) -> np.ndarray:
    """Whether the disc of angular radius ``margin_deg`` around each point lies in the coverage.

    A point passes when its centre and ``16`` points on the circle of radius ``margin_deg``
    (great-circle, on the sphere) each fall inside some box of ``coverage``; the circle is
    checked at ``margin / cos(pi / 16)``, the radius whose inscribed 16-gon contains the
    circle, so a disc that straddles two adjacent boxes (a file seam) passes and no part of the
    disc can leave the union between the checked points of a straight box edge.

    Parameters
    ----------
    lat_deg, lon_deg : array_like, same shape
        Planetocentric latitude and east longitude of the disc centres, degrees.
    coverage : sequence of (lat_min, lat_max, lon_min, lon_max)
        Boxes, degrees (see :data:`Box`), e.g. ``Dem.bounds_deg()``.
    margin_deg : float
        Disc radius, degrees of arc (>= 0): the frame's footprint half-width.

    Returns
    -------
    numpy.ndarray of bool, same shape as the inputs
    """
    boxes = _check_boxes(coverage)
    if not (np.isfinite(margin_deg) and margin_deg >= 0):
        raise GeometryError(f"margin_deg must be a finite number >= 0; got {margin_deg}")
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat, lon = np.broadcast_arrays(lat, lon)
    shape = lat.shape
    lat, lon = lat.reshape(-1, 1), lon.reshape(-1, 1)
    if margin_deg > 0:
        d = np.radians(margin_deg) / np.cos(np.pi / _RING)
        az = np.linspace(0.0, 2 * np.pi, _RING, endpoint=False)[None, :]
        lat2 = np.arcsin(np.clip(np.sin(lat) * np.cos(d)
                                 + np.cos(lat) * np.sin(d) * np.cos(az), -1.0, 1.0))
        lon2 = lon + np.arctan2(np.sin(az) * np.sin(d) * np.cos(lat),
                                np.cos(d) - np.sin(lat) * np.sin(lat2))
        lat = np.concatenate([lat, lat2], axis=1)
        lon = np.concatenate([lon, lon2], axis=1)
    plat, plon = np.degrees(lat), np.degrees(lon)
    ok = np.zeros(plat.shape, dtype=bool)
    for lat0, lat1, lon0, lon1 in boxes:
        inside = (plat >= lat0) & (plat <= lat1)
        if lon1 - lon0 < 360.0 - 1e-9:
            inside &= np.mod(plon - lon0, 360.0) <= lon1 - lon0
        ok |= inside
    return np.all(ok, axis=1).reshape(shape)


def ground_track_latlon(
    ic: InitialConditions,
    duration_s: float,
    n: int = 64,
    *,
    omega: float = MOON_ROTATION_RAD_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-satellite latitude and east longitude (deg) of a circular orbit over ``duration_s``.

    Two-body circular motion (the J2 drift over a few minutes is far below a frame's width),
    with the Moon turning under it at ``omega``: MCMF longitude = inertial longitude
    ``- omega t``, the inertial frame coinciding with MCMF at epoch
    (:func:`circular_orbit_state`).

    Parameters
    ----------
    ic : InitialConditions
        The orbit.
    duration_s : float
        Time span, s (>= 0).
    n : int
        Number of samples, evenly spaced from 0 to ``duration_s`` (>= 1).

    Returns
    -------
    lat_deg, lon_deg : numpy.ndarray, shape (n,)
        Latitude and east longitude in [-180, 180), degrees.
    """
    if not (np.isfinite(duration_s) and duration_s >= 0):
        raise GeometryError(f"duration_s must be a finite number >= 0 s; got {duration_s}")
    if int(n) != n or n < 1:
        raise GeometryError(f"n must be a whole number >= 1; got {n}")
    t = np.linspace(0.0, float(duration_s), int(n))
    lat, lon = _track(np.array([ic.alt_km]), np.array([ic.inclination]), np.array([ic.raan]),
                      np.array([ic.arg_latitude]), t, omega)
    return np.degrees(lat[0]), np.mod(np.degrees(lon[0]) + 180.0, 360.0) - 180.0


def _track(alt_km, inc, raan, u0, t, omega):
    """Sub-satellite (lat, lon) in rad, shape (len(alt_km), len(t)), of circular orbits."""
    rad = moon.RADIUS_M + alt_km[:, None] * 1e3
    u = u0[:, None] + np.sqrt(moon.GM_M3_S2 / rad**3) * t[None, :]
    ci, si = np.cos(inc)[:, None], np.sin(inc)[:, None]
    co, so = np.cos(raan)[:, None], np.sin(raan)[:, None]
    cu, su = np.cos(u), np.sin(u)
    x = cu * co - su * so * ci
    y = cu * so + su * co * ci
    z = su * si
    lat = np.arcsin(np.clip(z, -1.0, 1.0))
    lon = np.arctan2(y, x) - omega * t[None, :]
    return lat, lon


def _orbits_through(lat, lon, heading, alt_km, t_mid, omega):
    """Circular-orbit elements passing over (lat, lon) (rad, MCMF) at ``t_mid`` s, moving at
    ``heading`` (rad from north towards east, in the inertial frame)."""
    lon_in = lon + omega * t_mid  # MCMF = inertial turned by -omega t
    cl, sl = np.cos(lat), np.sin(lat)
    p = np.stack([cl * np.cos(lon_in), cl * np.sin(lon_in), sl], axis=-1)
    east = np.stack([-np.sin(lon_in), np.cos(lon_in), np.zeros_like(lat)], axis=-1)
    north = np.stack([-sl * np.cos(lon_in), -sl * np.sin(lon_in), cl], axis=-1)
    d = np.cos(heading)[:, None] * north + np.sin(heading)[:, None] * east
    h = np.cross(p, d)  # orbit normal (unit: p and d are orthonormal)
    inc = np.arccos(np.clip(h[:, 2], -1.0, 1.0))
    node = np.stack([-h[:, 1], h[:, 0], np.zeros(len(h))], axis=-1)
    nn = np.linalg.norm(node, axis=1)
    node = np.where(nn[:, None] > 1e-12, node / np.maximum(nn, 1e-300)[:, None], [1.0, 0, 0])
    raan = np.mod(np.arctan2(node[:, 1], node[:, 0]), 2 * np.pi)
    m = np.cross(h, node)
    u_mid = np.arctan2(np.sum(p * m, axis=1), np.sum(p * node, axis=1))
    n_mean = np.sqrt(moon.GM_M3_S2 / (moon.RADIUS_M + alt_km * 1e3) ** 3)
    u0 = np.mod(u_mid - n_mean * t_mid, 2 * np.pi)
    return inc, raan, u0


DEFAULT_ALT_KM: tuple[float, float] = (80.0, 120.0)
"""The default scenario's altitude range, km (ARCHITECTURE.md: a near-circular orbit at
80-120 km): the one place it is written; the scenario, the evaluations and the CLI take it
from here."""


def sample_initial_conditions(
    seed: int | np.random.Generator,
    *,
    alt_km_range: tuple[float, float] = DEFAULT_ALT_KM,
    max_abs_lat_deg: float = 55.0,
    duration_s: float = 300.0,
    coverage: Sequence[Sequence[float]] | None = None,
    margin_deg: float = 0.0,
    track_coverage: Sequence[Sequence[float]] | None = None,
) -> InitialConditions:
    """Random near-circular orbit whose ground track stays within ``±max_abs_lat_deg``.

    Altitude is uniform in ``alt_km_range``; inclination, node and argument of latitude are
    uniform, and draws whose sub-satellite latitude leaves the band during ``duration_s`` are
    rejected (the latitude of a circular orbit is ``asin(sin i sin u)``).

    With ``coverage`` (the boxes where the world has terrain, e.g. ``Dem.bounds_deg()``), the
    whole ground track over ``duration_s``, grown by ``margin_deg`` (the frame's footprint
    half-width), must also lie inside the boxes (:func:`inside_coverage`, checked every 0.25
    deg of arc). Such orbits are drawn by their middle: a sub-satellite point uniform on the
    sphere within the boxes at ``duration_s / 2`` and a uniform heading there (for isotropic
    orbits the sub-satellite point is uniform on the sphere and the heading uniform, so this
    is the same distribution restricted to tracks whose middle is covered), then rejection on
    the whole track. A small region is then as quick to sample as the whole Moon.

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Seed of every draw; same seed, same orbit.
    alt_km_range : (float, float)
        Altitude range, km.
    max_abs_lat_deg : float
        Latitude band the ground track stays in, degrees.
    duration_s : float
        Length of the ground track checked, s.
    coverage : sequence of (lat_min, lat_max, lon_min, lon_max), optional
        Coverage boxes, degrees; ``None``: anywhere (the draws are then those of the
        latitude-band sampler alone, unchanged).
    margin_deg : float
        Footprint half-width kept inside the coverage around every track point, degrees of arc.
    track_coverage : sequence of (lat_min, lat_max, lon_min, lon_max), optional
        With ``coverage``: boxes the ground track itself (no margin) must also stay in, e.g.
        the WAC test strip for the wac world, whose footprints may reach beyond it into the
        rest of the mosaic; the track middles are then drawn in these boxes. ``None``: no
        such limit (the draws are unchanged).

    Raises
    ------
    GeometryError
        Bad ranges, or no orbit found (the track plus margin does not fit the coverage).
    """
    rng = np.random.default_rng(seed)
    lo, hi = alt_km_range
    if not (5.0 <= lo <= hi):
        raise GeometryError(f"alt_km_range must be increasing and above 5 km; got {alt_km_range}")
    if coverage is not None:
        return _sample_covered(rng, lo, hi, max_abs_lat_deg, duration_s, coverage, margin_deg,
                               track_coverage)
    if track_coverage is not None:
        raise GeometryError("track_coverage needs coverage (the boxes the footprints stay in)")
    limit = np.radians(max_abs_lat_deg)
    for _ in range(10_000):
        alt = rng.uniform(lo, hi)
        inc = np.arccos(rng.uniform(-1.0, 1.0))  # isotropic orbit normals
        raan = rng.uniform(0.0, 2 * np.pi)
        u0 = rng.uniform(0.0, 2 * np.pi)
        rad = moon.RADIUS_M + alt * 1e3
        n_mean = np.sqrt(moon.GM_M3_S2 / rad**3)
        u = u0 + n_mean * np.linspace(0.0, duration_s, 64)
        lat = np.arcsin(np.sin(inc) * np.sin(u))
        if np.max(np.abs(lat)) <= limit:
            return InitialConditions(alt, inc, raan, u0)
    raise GeometryError(  # pragma: no cover - only for absurd limits
        f"could not sample an orbit staying within ±{max_abs_lat_deg}° latitude"
    )


def _sample_covered(rng, lo, hi, max_abs_lat_deg, duration_s, coverage, margin_deg,
                    track_coverage=None):
    boxes = _check_boxes(coverage)
    track = None if track_coverage is None else _check_boxes(track_coverage)
    if not (np.isfinite(margin_deg) and margin_deg >= 0):
        raise GeometryError(f"margin_deg must be a finite number >= 0; got {margin_deg}")
    if not (np.isfinite(duration_s) and duration_s >= 0):
        raise GeometryError(f"duration_s must be a finite number >= 0 s; got {duration_s}")
    band = float(max_abs_lat_deg)
    # Boxes clipped to the latitude band and shrunk by the margin in latitude: a track middle
    # outside them cannot pass, so none is drawn there.
    mid = boxes if track is None else track  # where the track middles are drawn
    s0 = np.sin(np.radians(np.clip(np.maximum(mid[:, 0] + margin_deg, -band), -90, 90)))
    s1 = np.sin(np.radians(np.clip(np.minimum(mid[:, 1] - margin_deg, band), -90, 90)))
    area = np.maximum(s1 - s0, 0.0) * (mid[:, 3] - mid[:, 2])
    n_mean_max = np.sqrt(moon.GM_M3_S2 / (moon.RADIUS_M + lo * 1e3) ** 3)
    n_track = max(16, int(np.ceil(n_mean_max * duration_s / _TRACK_STEP_RAD)) + 1)
    t = np.linspace(0.0, float(duration_s), n_track)
    arc_deg = np.degrees(n_mean_max * duration_s)
    if area.sum() > 0:
        p_box = area / area.sum()
        for _ in range(_MAX_BATCHES):
            k = rng.choice(len(mid), size=_BATCH, p=p_box)
            z = rng.uniform(s0[k], s1[k])
            lon = rng.uniform(np.radians(mid[k, 2]), np.radians(mid[k, 3]))
            heading = rng.uniform(0.0, 2 * np.pi, _BATCH)
            alt = rng.uniform(lo, hi, _BATCH)
            lat = np.arcsin(z)
            inc, raan, u0 = _orbits_through(lat, lon, heading, alt, 0.5 * duration_s,
                                            MOON_ROTATION_RAD_S)
            tl, tn = _track(alt, inc, raan, u0, t, MOON_ROTATION_RAD_S)
            ok = np.all(np.abs(np.degrees(tl)) <= band, axis=1)
            # The two ends first: most rejected tracks leave the coverage there (cheap).
            ends = np.degrees(tl[:, [0, -1]]), np.degrees(tn[:, [0, -1]])
            ok &= np.all(inside_coverage(*ends, boxes, margin_deg=margin_deg), axis=1)
            if track is not None:
                ok &= np.all(inside_coverage(*ends, track), axis=1)
            cand = np.flatnonzero(ok)
            if len(cand):
                inside = inside_coverage(np.degrees(tl[cand]), np.degrees(tn[cand]), boxes,
                                         margin_deg=margin_deg)
                if track is not None:
                    inside &= inside_coverage(np.degrees(tl[cand]), np.degrees(tn[cand]), track)
                good = cand[np.all(inside, axis=1)]
                if len(good):
                    i = int(good[0])
                    return InitialConditions(float(alt[i]), float(inc[i]), float(raan[i]),
                                             float(u0[i]))
    in_track = ("" if track is None else "with the track itself inside "
                f"{[[round(float(v), 3) for v in b] for b in track]} ")
    raise GeometryError(
        f"no orbit at {lo:g}-{hi:g} km keeps its ground track of {duration_s:g} s "
        f"({arc_deg:.1f} deg of arc) plus the frame half-width of {margin_deg:.2f} deg inside "
        f"the terrain coverage {[[round(float(v), 3) for v in b] for b in boxes]} (deg: lat "
        f"min, lat max, lon min, lon max) within ±{band:g} deg latitude {in_track}"
        f"({_BATCH * _MAX_BATCHES} draws); a shorter trajectory, a lower altitude or a DEM "
        "covering more ground is needed"
    )
