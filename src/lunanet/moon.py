"""Lunar constants and Moon-fixed geometry.

The Moon is a sphere of radius :data:`RADIUS_M` in the Moon-centred Moon-fixed frame (MCMF,
"LCLF" in the LunaNet paper): z along the spin axis, x towards 0° longitude on the equator.
Everything is SI (metres, radians) unless a name says otherwise.

References
----------
Konopliv et al. (2013), "The JPL lunar gravity field to spherical harmonic degree 660 from the
GRAIL Primary Mission", J. Geophys. Res. Planets 118: GM = 4902.800 km^3/s^2, J2 ≈ 2.0330e-4
(unnormalised, from C20 = -9.0919e-5 normalised times sqrt(5)).
"""

from __future__ import annotations

import numpy as np

from lunanet.errors import GeometryError

__all__ = [
    "GM_M3_S2",
    "J2",
    "RADIUS_M",
    "enu_frame",
    "great_circle_distance",
    "latlon_to_vector",
    "ray_sphere",
    "tangent_axes",
    "unit_vector_from_latlon",
    "vector_to_latlon",
]

RADIUS_M: float = 1_737_400.0
"""Mean lunar radius used as the reference sphere (m)."""
GM_M3_S2: float = 4.902_800e12
"""Lunar gravitational parameter (m^3/s^2)."""
J2: float = 2.0330e-4
"""Unnormalised second zonal harmonic (dimensionless)."""


def _finite(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite numbers; got a NaN or infinity")
    return arr


def unit_vector_from_latlon(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Unit vectors in MCMF for latitudes and longitudes in radians, shape ``(..., 3)``."""
    lat = _finite("latitude", lat)
    lon = _finite("longitude", lon)
    cl = np.cos(lat)
    return np.stack([cl * np.cos(lon), cl * np.sin(lon), np.sin(lat)], axis=-1)


def latlon_to_vector(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray = 0.0) -> np.ndarray:
    """MCMF position (m) of points at latitude, longitude (rad) and altitude (m) above the sphere.

    Parameters
    ----------
    lat, lon : array_like
        Planetocentric latitude and east longitude, radians.
    alt : array_like, optional
        Height above the reference sphere of radius :data:`RADIUS_M`, metres.

    Returns
    -------
    numpy.ndarray
        Positions, shape ``broadcast(lat, lon, alt).shape + (3,)``, metres.
    """
    alt = _finite("altitude", alt)
    if np.any(alt <= -RADIUS_M):
        raise GeometryError("altitude must be above -RADIUS_M (the centre of the Moon)")
    return unit_vector_from_latlon(lat, lon) * (RADIUS_M + alt)[..., None]


def vector_to_latlon(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, east longitude (rad, longitude in (-pi, pi]) and altitude (m) of MCMF points.

    Parameters
    ----------
    r : array_like, shape (..., 3)
        MCMF positions, metres. The origin itself has no latitude and is refused.
    """
    r = _finite("position", r)
    if r.shape[-1] != 3:
        raise GeometryError(f"positions must have a last axis of length 3; got shape {r.shape}")
    norm = np.linalg.norm(r, axis=-1)
    if np.any(norm == 0):
        raise GeometryError("the centre of the Moon has no latitude or longitude")
    lat = np.arcsin(np.clip(r[..., 2] / norm, -1.0, 1.0))
    lon = np.arctan2(r[..., 1], r[..., 0])
    return lat, lon, norm - RADIUS_M


def enu_frame(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Local east-north-up axes at latitude/longitude (rad), as rows of ``(..., 3, 3)`` matrices.

    ``enu_frame(lat, lon) @ v`` expresses an MCMF vector ``v`` in east, north, up components.
    """
    lat = _finite("latitude", lat)
    lon = _finite("longitude", lon)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    east = np.stack([-so, co, np.zeros_like(so * cl)], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl], axis=-1)
    up = np.stack([cl * co, cl * so, sl], axis=-1)
    return np.stack([east, north, up], axis=-2)


def great_circle_distance(
    lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray
) -> np.ndarray:
    """Surface distance (m) on the reference sphere between points given in radians.

    Uses the haversine-free vector form ``atan2(|u1 x u2|, u1 . u2)``, accurate at all ranges.
    """
    u1 = unit_vector_from_latlon(lat1, lon1)
    u2 = unit_vector_from_latlon(lat2, lon2)
    cross = np.linalg.norm(np.cross(u1, u2), axis=-1)
    dot = np.sum(u1 * u2, axis=-1)
    return RADIUS_M * np.arctan2(cross, dot)


def tangent_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local east and north unit vectors at unit radial directions, robust at the poles.

    Parameters
    ----------
    up : numpy.ndarray, shape (N, 3)
        Unit vectors from the Moon's centre (MCMF).

    Returns
    -------
    east, north : numpy.ndarray, shape (N, 3)
        ``east = z x up`` normalised (``+y`` where ``up`` is on the spin axis) and
        ``north = up x east``; the same convention as :func:`enu_frame`.
    """
    east = np.stack([-up[:, 1], up[:, 0], np.zeros(len(up))], axis=-1)
    polar = np.linalg.norm(east, axis=-1) < 1e-12
    east[polar] = [0.0, 1.0, 0.0]
    east /= np.linalg.norm(east, axis=-1, keepdims=True)
    return east, np.cross(up, east)


def ray_sphere(origin: np.ndarray, rays: np.ndarray, radius: float,
               ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest intersections of unit rays from one origin with a sphere about the centre.

    Parameters
    ----------
    origin : numpy.ndarray, shape (3,)
        Where the rays start (MCMF, m), outside the sphere.
    rays : numpy.ndarray, shape (..., 3)
        Unit directions (MCMF).
    radius : float
        Sphere radius, m (e.g. :data:`RADIUS_M`, or that plus a ground height).
    ref : numpy.ndarray, shape (3,), optional
        Return the points relative to this point (default: the Moon's centre), which keeps
        the digits of nearby points when they are later rounded to float32.

    Returns
    -------
    points : numpy.ndarray, shape (..., 3)
        The hit points (m), less ``ref``; rays that miss get their point of closest approach.
    hit : numpy.ndarray of bool, shape (...)
        Rays that meet the sphere in front of the origin.
    """
    b = rays @ origin
    disc = b * b - (float(origin @ origin) - radius * radius)
    hit = (disc > 0) & (b < 0)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    t = np.where(hit, t, -b)  # closest approach for misses
    shift = origin if ref is None else origin - ref
    return rays * t[..., None] + shift, hit
