"""Orthographic map frames: square ground areas resampled to a pixel grid, with catalog truth.

DeepMoon (Silburt et al. 2019) and the LunaNet paper trained on crops of the equirectangular
LROC WAC mosaic reprojected to an orthographic view, so that craters are circles whatever their
latitude. An :class:`OrthoGrid` is such a crop: the sphere seen from infinitely far above
``(lat0, lon0)``, sampled on a square grid of ``size_px`` pixels of ``gsd_m`` metres, north up.
The forward and inverse projection are Snyder (1987, *Map Projections: A Working Manual*,
USGS Prof. Paper 1395, ch. 20, eqs. 20-3, 20-4, 20-14, 20-15)::

    x = R cos(lat) sin(lon - lon0)
    y = R (cos(lat0) sin(lat) - sin(lat0) cos(lat) cos(lon - lon0))

A crater rim (a small circle of radius ``r`` on the sphere, angular distance ``c`` from the
frame centre) projects to an ellipse with semi-axis ``r`` across the radial direction and
``r cos(c)`` along it. This module is numpy only; the raster sampling that fills a grid from a
GeoTIFF lives in :mod:`lunanet.render.mosaic`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lunanet import moon
from lunanet.errors import ConfigError, GeometryError
from lunanet.render.mask import draw_rings

__all__ = ["OrthoGrid", "ortho_truth"]


@dataclass(frozen=True)
class OrthoGrid:
    """A square orthographic frame on the lunar sphere.

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Centre of the frame, deg (planetocentric, east longitude).
    size_px : int
        Frame side, px.
    gsd_m : float
        Ground sample at the centre, m/px.
    """

    lat0_deg: float
    lon0_deg: float
    size_px: int = 256
    gsd_m: float = 1895.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat0_deg) and -90.0 <= self.lat0_deg <= 90.0):
            raise GeometryError(f"lat0_deg must be in [-90, 90]; got {self.lat0_deg}")
        if not np.isfinite(self.lon0_deg):
            raise GeometryError(f"lon0_deg must be finite; got {self.lon0_deg}")
        if int(self.size_px) != self.size_px or self.size_px < 8:
            raise ConfigError(f"size_px must be a whole number >= 8; got {self.size_px}")
        if not (np.isfinite(self.gsd_m) and self.gsd_m > 0):
            raise ConfigError(f"gsd_m must be > 0; got {self.gsd_m}")
        if self.half_width_m >= 0.9 * moon.RADIUS_M:
            raise GeometryError(
                f"an orthographic frame of {self.size_px} px x {self.gsd_m} m spans more than "
                "the visible hemisphere; use a smaller frame or ground sample"
            )

    @property
    def half_width_m(self) -> float:
        """Distance from the centre to the edge of the outermost pixel, m."""
        return 0.5 * self.size_px * self.gsd_m

    @property
    def half_angle_deg(self) -> float:
        """Angular radius (deg) of the circle through the frame corners."""
        return float(np.degrees(np.arcsin(min(1.0, np.sqrt(2.0) * self.half_width_m
                                               / moon.RADIUS_M))))

    def pixel_latlon(self) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and east longitude (deg) of every pixel centre, each ``(size, size)``."""
        n = int(self.size_px)
        c = (n - 1) / 2.0
        j, i = np.mgrid[0:n, 0:n].astype(float)
        x = (i - c) * self.gsd_m
        y = (c - j) * self.gsd_m
        return self.inverse(x, y)

    def inverse(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map coordinates (m, x east, y north) to latitude and longitude, deg."""
        lat0, lon0 = np.radians(self.lat0_deg), np.radians(self.lon0_deg)
        rho = np.hypot(x_m, y_m)
        sc = np.clip(rho / moon.RADIUS_M, 0.0, 1.0)
        c = np.arcsin(sc)
        cc = np.cos(c)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(rho > 0, y_m * sc / np.where(rho > 0, rho, 1.0), 0.0)
        lat = np.arcsin(np.clip(cc * np.sin(lat0) + ratio * np.cos(lat0), -1.0, 1.0))
        lon = lon0 + np.arctan2(x_m * sc, rho * np.cos(lat0) * cc - y_m * np.sin(lat0) * sc)
        lon_deg = (np.degrees(lon) + 180.0) % 360.0 - 180.0
        return np.degrees(lat), lon_deg

    def project(self, lat_deg: np.ndarray, lon_deg: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates of ground points and the cosine of their angular distance.

        Returns
        -------
        x_px, y_px : numpy.ndarray
            Pixel coordinates (x right, y down, pixel centres at integers).
        cos_c : numpy.ndarray
            Cosine of the angle between the point and the frame centre (< 0: far side).
        """
        lat, lon = np.radians(lat_deg), np.radians(lon_deg)
        lat0, lon0 = np.radians(self.lat0_deg), np.radians(self.lon0_deg)
        dl = lon - lon0
        x = moon.RADIUS_M * np.cos(lat) * np.sin(dl)
        y = moon.RADIUS_M * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * np.cos(dl))
        cos_c = np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * np.cos(dl)
        c = (self.size_px - 1) / 2.0
        return c + x / self.gsd_m, c - y / self.gsd_m, cos_c

    def ring_mask(self, ellipses: np.ndarray, *, width_px: int = 2) -> np.ndarray:
        """Rim rings of ``ellipses`` drawn on this grid (``uint8`` 0/1)."""
        return draw_rings((self.size_px, self.size_px), ellipses, width_px=width_px)


def ortho_truth(
    grid: OrthoGrid,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    radius_m: np.ndarray,
    *,
    min_radius_px: float = 1.5,
    fully_inside: bool = False,
    x_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Projected rim ellipses of craters whose centre lies in an orthographic frame.

    Parameters
    ----------
    grid : OrthoGrid
    lat_deg, lon_deg, radius_m : numpy.ndarray, shape (N,)
        Crater centres (deg) and rim radii (m), e.g. from a catalog.
    min_radius_px : float
        Smallest semi-major axis kept, px.
    fully_inside : bool
        Keep only craters whose whole rim is inside the frame (else: centre inside).
    x_scale : float
        Ratio of the true to the catalog radius to draw (1: the catalog rim).

    Returns
    -------
    ellipses : numpy.ndarray, shape (M, 5)
        ``(x, y, a, b, theta)``, px.
    index : numpy.ndarray of int, shape (M,)
        Row of each kept crater in the inputs.
    """
    lat = np.asarray(lat_deg, dtype=float).ravel()
    lon = np.asarray(lon_deg, dtype=float).ravel()
    rad = np.asarray(radius_m, dtype=float).ravel() * float(x_scale)
    if not (len(lat) == len(lon) == len(rad)):
        raise ConfigError("lat_deg, lon_deg and radius_m must have the same length")
    x, y, cos_c = grid.project(lat, lon)
    a = rad / grid.gsd_m
    b = a * np.clip(cos_c, 0.0, 1.0)
    n = grid.size_px
    margin = a if fully_inside else np.zeros_like(a)
    keep = ((cos_c > 0.1) & (a >= min_radius_px)
            & (x - margin >= -0.5) & (x + margin <= n - 0.5)
            & (y - margin >= -0.5) & (y + margin <= n - 0.5))
    idx = np.flatnonzero(keep)
    c = (n - 1) / 2.0
    # The foreshortened (minor) axis points to the frame centre; the major axis across it.
    radial = np.arctan2(y[idx] - c, x[idx] - c)
    theta = np.mod(radial + np.pi / 2, np.pi)
    ell = np.stack([x[idx], y[idx], a[idx], b[idx], theta], axis=1) if len(idx) else \
        np.empty((0, 5))
    return ell.reshape(-1, 5), idx
