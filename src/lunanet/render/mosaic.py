"""Real lunar mosaics and DEMs (GeoTIFF, simple cylindrical) resampled into a camera frame.

Global lunar products such as the LROC WAC global morphologic mosaic and the LOLA/Kaguya DEMs
are distributed in simple cylindrical (equirectangular) projection: either geographic
coordinates (``+proj=longlat`` on the lunar sphere, degrees) or ``+proj=eqc`` (metres on the
sphere, ``x = R (lon - lon_0) cos(lat_ts)``, ``y = R lat``; Snyder 1987, *Map Projections: A
Working Manual*, USGS Prof. Paper 1395, ch. 12). This module casts the camera's pixel rays onto
the reference sphere, converts the hits to raster coordinates, reads only the window that
covers them (``rasterio`` windowed reads, split at the antimeridian for global rasters) and
resamples bilinearly.

:func:`read_georef`, :class:`RasterReader` and :func:`write_dem_geotiff` are the raster side of
:mod:`lunanet.render.dem` (georeference checks, windowed reads, the shipped DEM region).

This is the only module of the package that imports ``rasterio``. It also knows where the WAC
mosaic lives (:func:`find_wac_dir`, :func:`load_wac_mosaic`), so that the world, which holds
the mosaic, needs only raster access and not the renderer.
"""

from __future__ import annotations

import os
import threading
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import rasterio
import rasterio.crs
from rasterio.errors import NotGeoreferencedWarning
from rasterio.windows import Window

from lunanet import moon
from lunanet.camera import Camera, Pose
from lunanet.errors import DataNotFoundError, ImageError

__all__ = [
    "ENV_WAC_DIR",
    "MOON_CRS_WKT",
    "MosaicFrame",
    "MosaicSet",
    "RADIUS_TOLERANCE_M",
    "RasterGeoref",
    "RasterReader",
    "mosaic_frame",
    "orthographic_crop",
    "pixel_sha256",
    "raster_pixel_m",
    "read_georef",
    "read_projection",
    "sample_latlon",
    "find_wac_dir",
    "load_wac_mosaic",
    "wac_cache_dir",
    "write_dem_geotiff",
]


@dataclass(frozen=True)
class _Projection:
    kind: str  # "longlat" or "eqc"
    radius_m: float
    lon_0_deg: float
    lat_ts_deg: float


@dataclass(frozen=True, eq=False)
class MosaicFrame:
    """A raster resampled into a camera frame.

    Attributes
    ----------
    values : numpy.ndarray of float32, shape (H, W)
        Raster values at each pixel's ground point (``fill`` where not valid).
    valid : numpy.ndarray of bool, shape (H, W)
        Pixel sees the Moon, lands inside the raster and is not nodata.
    lat_deg, lon_deg : numpy.ndarray, shape (H, W)
        Planetocentric latitude and east longitude of each pixel's ground point, degrees
        (NaN where the ray misses the Moon).
    window : tuple of int
        ``(row_off, col_off, height, width)`` of the raster window read (``col_off + width`` may
        exceed the raster width for a global raster read across the antimeridian).
    """

    values: np.ndarray
    valid: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    window: tuple[int, int, int, int]


def read_projection(ds) -> _Projection:
    """Check that an open rasterio dataset is a georeferenced simple-cylindrical raster.

    Raises
    ------
    ImageError
        No CRS or no geotransform, or a projection other than geographic / ``eqc``.
    """
    name = getattr(ds, "name", "raster")
    if ds.crs is None or ds.transform.is_identity:
        raise ImageError(
            f"{name} has no georeference (no CRS or no geotransform); a mosaic or DEM must be a "
            "GeoTIFF in simple cylindrical projection (geographic lon/lat, or +proj=eqc)"
        )
    if abs(ds.transform.b) > 0 or abs(ds.transform.d) > 0:
        raise ImageError(f"{name} has a rotated geotransform; only north-up rasters are accepted")
    crs = ds.crs
    try:
        params = crs.to_dict()
    except Exception:  # pragma: no cover - exotic WKT without a PROJ form
        params = {}
    radius = params.get("R") or params.get("a")
    if radius is None and crs.is_geographic:
        radius = _crs_sphere(crs)[0]
    if radius is not None and np.isfinite(float(radius)) and (
            abs(float(radius) - moon.RADIUS_M) > RADIUS_TOLERANCE_M):
        # An Earth datum (a ~ 6378 km) means the lunar CRS was lost on the way: the longitudes
        # and any eqc metres would be read on the wrong sphere.
        raise ImageError(
            f"{name} is georeferenced on a sphere or ellipsoid of radius {float(radius):.0f} m, "
            f"not the {moon.RADIUS_M:.0f} m lunar sphere; " + _FIX_CRS
        )
    if crs.is_geographic:
        return _Projection("longlat", moon.RADIUS_M if radius is None else float(radius),
                           0.0, 0.0)
    if params.get("proj") == "eqc":
        return _Projection(
            "eqc", float(radius or moon.RADIUS_M), float(params.get("lon_0", 0.0)),
            float(params.get("lat_ts", 0.0)),
        )
    raise ImageError(
        f"{name} is in projection {params.get('proj') or crs.to_string()!r}; only simple "
        "cylindrical (equirectangular) rasters are accepted: geographic lon/lat or +proj=eqc "
        "(reproject with e.g. gdalwarp -t_srs '+proj=eqc +R=1737400')"
    )


def _ground_latlon(camera: Camera, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ys, xs = np.mgrid[0:camera.height, 0:camera.width].astype(float)
    rays = camera.pixel_rays(np.stack([xs, ys], axis=-1)) @ pose.R
    pts, hit = moon.ray_sphere(pose.position, rays, moon.RADIUS_M)
    lat = np.degrees(np.arcsin(np.clip(pts[..., 2] / np.linalg.norm(pts, axis=-1), -1, 1)))
    lon = np.degrees(np.arctan2(pts[..., 1], pts[..., 0]))
    lat[~hit] = np.nan
    lon[~hit] = np.nan
    return lat, lon, hit


def _read_cols(ds, band: int, row0: int, row1: int, col0: int, col1: int) -> np.ndarray:
    """Read rows ``[row0, row1)`` and columns ``[col0, col1)``, wrapping columns modulo width."""
    w = ds.width
    pieces = []
    c = col0
    while c < col1:
        cm = c % w
        n = min(col1 - c, w - cm)
        pieces.append(ds.read(band, window=Window(cm, row0, n, row1 - row0)))
        c += n
    return np.concatenate(pieces, axis=1) if len(pieces) > 1 else pieces[0]


def mosaic_frame(
    path: str | os.PathLike,
    pose: Pose,
    camera: Camera,
    *,
    band: int = 1,
    fill: float = 0.0,
    ground: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    prefilter_px: float = 0.0,
) -> MosaicFrame:
    """Resample a simple-cylindrical GeoTIFF (mosaic or DEM) into the frame of a camera.

    Parameters
    ----------
    path : path-like or MosaicSet
        GeoTIFF file (geographic lon/lat or ``+proj=eqc`` on the lunar sphere), or a
        :class:`MosaicSet` of files on one grid.
    pose, camera : Pose, Camera
        The view. Each pixel takes the raster value at its ray's hit on the reference sphere,
        or at ``ground``.
    band : int
        Raster band (1-based).
    fill : float
        Value of pixels that are not valid.
    ground : (lat_deg, lon_deg, valid) arrays of shape (H, W), optional
        Where each pixel's ray meets the surface, when that is not the 1737.4 km sphere: e.g.
        the terrain, :func:`lunanet.render.real.terrain_hits` (height parallax); pixels not
        ``valid`` are not valid. The caller casts the rays, so this raster module does not
        depend on the renderer.
    prefilter_px : float
        Gaussian anti-aliasing sigma, raster pixels (see :func:`sample_latlon`).

    Returns
    -------
    MosaicFrame

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    ImageError
        Not georeferenced, not simple cylindrical, rotated, or no such band.
    """
    lat, lon, hit = _ground_latlon(camera, pose) if ground is None else ground
    values, valid, window = sample_latlon(path, lat, lon, hit, band=band, fill=fill,
                                          prefilter_px=prefilter_px)
    return MosaicFrame(values, valid, lat, lon, window)


def _open(path):
    if isinstance(path, MosaicSet):
        return path
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataNotFoundError(f"raster file {path} not found")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        try:
            return rasterio.open(path)
        except rasterio.errors.RasterioIOError as exc:
            raise ImageError(f"{path} is not a readable raster: {exc}") from exc


def sample_latlon(
    path: str | os.PathLike,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    hit: np.ndarray | None = None,
    *,
    band: int = 1,
    fill: float = 0.0,
    prefilter_px: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
    """Bilinear samples of a simple-cylindrical GeoTIFF at ground points.

    Parameters
    ----------
    path : path-like or MosaicSet
        GeoTIFF (geographic lon/lat or ``+proj=eqc`` on the lunar sphere), or a
        :class:`MosaicSet` (files on one grid, read as one raster: no seam between them).
    lat_deg, lon_deg : numpy.ndarray, shape (H, W)
        Planetocentric latitude and east longitude of each sample, deg.
    hit : numpy.ndarray of bool, optional
        Which samples exist (default: all finite ones).
    band : int
        Raster band (1-based).
    fill : float
        Value where not valid.
    prefilter_px : float
        Gaussian sigma (raster pixels) applied to the window before resampling: the
        anti-aliasing filter when the samples are sparser than the raster's pixels.

    Returns
    -------
    values : numpy.ndarray of float32, shape (H, W)
    valid : numpy.ndarray of bool, shape (H, W)
        Inside the raster and not nodata.
    window : (int, int, int, int)
        ``(row_off, col_off, height, width)`` read.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    if hit is None:
        hit = np.isfinite(lat) & np.isfinite(lon)
    h, w = lat.shape
    with _open(path) as ds:
        path = ds.name
        proj = read_projection(ds)
        if not (1 <= band <= ds.count):
            raise ImageError(f"{path} has {ds.count} band(s); band {band} does not exist")
        # Map coordinates of the ground points.
        lon_w = np.where(hit, lon, 0.0)
        lat_w = np.where(hit, lat, 0.0)
        if proj.kind == "longlat":
            mx, my = lon_w, lat_w
            period = 360.0
        else:
            k = np.radians(1.0) * proj.radius_m
            dlon = (lon_w - proj.lon_0_deg + 180.0) % 360.0 - 180.0
            mx = k * np.cos(np.radians(proj.lat_ts_deg)) * dlon
            my = k * lat_w
            period = 360.0 * k * np.cos(np.radians(proj.lat_ts_deg))
        inv = ~ds.transform
        # Put longitudes in the raster's range before the inverse transform.
        x_left = ds.transform.c
        mx = x_left + np.mod(mx - x_left, period) if ds.transform.a > 0 else mx
        col = (inv.a * mx + inv.b * my + inv.c) - 0.5  # pixel-centre coordinates
        row = (inv.d * mx + inv.e * my + inv.f) - 0.5
        cols_per_period = period / abs(ds.transform.a)
        is_global = abs(cols_per_period - ds.width) < 0.5
        if is_global and np.any(hit):
            # Footprint straddling the seam: unwrap the columns around their circular mean.
            c = col[hit]
            ang = c / ds.width * 2 * np.pi
            centre = np.arctan2(np.mean(np.sin(ang)), np.mean(np.cos(ang))) / (2 * np.pi)
            centre = (centre % 1.0) * ds.width
            col = centre + (col - centre + ds.width / 2) % ds.width - ds.width / 2
        ok = hit.copy()
        if np.any(ok):
            pad = 1 + int(np.ceil(3 * prefilter_px))
            r0 = int(np.floor(np.min(row[ok]))) - pad
            r1 = int(np.ceil(np.max(row[ok]))) + 1 + pad
            c0 = int(np.floor(np.min(col[ok]))) - pad
            c1 = int(np.ceil(np.max(col[ok]))) + 1 + pad
        else:
            r0 = r1 = c0 = c1 = 0
        rr0, rr1 = max(r0, 0), min(r1, ds.height)
        if is_global:
            cc0, cc1 = c0, c1
        else:
            cc0, cc1 = max(c0, 0), min(c1, ds.width)
        values = np.full((h, w), fill, dtype=np.float32)
        valid = np.zeros((h, w), dtype=bool)
        window = (rr0, cc0, max(rr1 - rr0, 0), max(cc1 - cc0, 0))
        if rr1 > rr0 and cc1 > cc0:
            data = _read_cols(ds, band, rr0, rr1, cc0, cc1).astype(np.float32)
            nodata = ds.nodatavals[band - 1]
            bad = ~np.isfinite(data)
            if nodata is not None and np.isfinite(nodata):
                bad |= data == np.float32(nodata)
            data_f = np.where(bad, 0.0, data).astype(np.float32)
            weight = (~bad).astype(np.float32)
            if prefilter_px > 0:
                data_f = cv2.GaussianBlur(data_f * weight, (0, 0), prefilter_px)
                wsum = cv2.GaussianBlur(weight, (0, 0), prefilter_px)
                data_f = np.where(wsum > 1e-6, data_f / np.maximum(wsum, 1e-6), 0.0)
                data_f = data_f.astype(np.float32)
            mapx = (col - cc0).astype(np.float32)
            mapy = (row - rr0).astype(np.float32)
            val = cv2.remap(data_f, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            wgt = cv2.remap(weight, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0.0)
            inside = (col >= -0.5) & (row >= -0.5) & (row <= ds.height - 0.5)
            if not is_global:
                inside &= col <= ds.width - 0.5
            valid = hit & inside & (wgt > 0.999)
            values = np.where(valid, val, np.float32(fill)).astype(np.float32)
    return values, valid, window


def raster_pixel_m(path: str | os.PathLike) -> float:
    """North-south size of one raster pixel on the ground, m."""
    with _open(path) as ds:
        proj = read_projection(ds)
        step = abs(ds.transform.e)
        return float(np.radians(step) * proj.radius_m) if proj.kind == "longlat" else float(step)


def orthographic_crop(
    path: str | os.PathLike,
    grid,
    *,
    band: int = 1,
    fill: float = 0.0,
    antialias: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Reproject a simple-cylindrical GeoTIFF into an orthographic frame.

    Parameters
    ----------
    path : path-like
        GeoTIFF (mosaic or DEM).
    grid : lunanet.render.ortho.OrthoGrid
        The frame.
    band, fill : int, float
        As :func:`sample_latlon`.
    antialias : bool
        When the frame's pixels are larger than the raster's, low-pass the raster first
        (Gaussian of sigma ``0.5 sqrt(f^2 - 1)`` raster px for a size ratio ``f``), so that a
        coarse frame averages the raster as a camera would instead of point-sampling it.

    Returns
    -------
    values : numpy.ndarray of float32, shape (size, size)
    valid : numpy.ndarray of bool, shape (size, size)
    """
    lat, lon = grid.pixel_latlon()
    sigma = 0.0
    if antialias:
        f = grid.gsd_m / raster_pixel_m(path)
        sigma = 0.5 * float(np.sqrt(max(f * f - 1.0, 0.0)))
    values, valid, _ = sample_latlon(path, lat, lon, band=band, fill=fill, prefilter_px=sigma)
    return values, valid


# --------------------------------------------------------------------------------------------
# Georeference check, windowed reader and writer for DEMs (used by lunanet.render.dem)
# --------------------------------------------------------------------------------------------

MOON_CRS_WKT = (
    'GEOGCS["Moon (2015) - Sphere / Ocentric",DATUM["Moon (2015) - Sphere",'
    'SPHEROID["Moon (2015) - Sphere",1737400,0]],PRIMEM["Reference Meridian",0],'
    'UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],'
    'AXIS["Latitude",NORTH],AXIS["Longitude",EAST]]'
)
"""``IAU_2015:30100`` (Moon 2015 sphere, planetocentric), as GeoTIFF can store it."""

RADIUS_TOLERANCE_M = 1.0
"""Largest accepted difference between a DEM's CRS sphere and :data:`lunanet.moon.RADIUS_M`, m.

DEM heights are read as metres above the 1737.4 km sphere; a raster on another sphere (e.g.
1737.15 km, or an Earth ellipsoid left by a tool that lost the lunar CRS) almost always means
heights on another datum, so it is refused rather than silently offset."""

_FIX_CRS = (
    "if the heights are metres above the 1737.4 km sphere, re-tag it with "
    "gdal_edit.py -a_srs '+proj=longlat +R=1737400 +no_defs' FILE (or +proj=eqc +R=1737400)"
)


@dataclass(frozen=True)
class RasterGeoref:
    """Where a simple-cylindrical raster lies on the Moon, in degrees (pixel-is-area).

    Pixel ``(row i, col j)`` covers longitudes ``lon_west_deg + j dlon_deg ... + (j+1) dlon_deg``
    and latitudes ``lat_north_deg - (i+1) dlat_deg ... - i dlat_deg``; its centre is at
    ``+0.5`` px. Rasters tagged pixel-is-point (``AREA_OR_POINT=Point``) are shifted to this
    convention by GDAL when read (``GTIFF_POINT_GEO_IGNORE`` left at its default).

    Attributes
    ----------
    path : str
        File.
    width, height : int
        Columns and rows, px.
    lon_west_deg, lat_north_deg : float
        West and north edges of the raster (planetocentric, east longitude), deg.
    dlon_deg, dlat_deg : float
        Pixel width in longitude and height in latitude, deg (both > 0).
    radius_m : float
        Sphere radius of the raster's CRS, m.
    projection : str
        ``"longlat"`` (geographic) or ``"eqc"`` (equirectangular in metres).
    band : int
        Band read (1-based).
    dtype : str
        Stored data type.
    nodata : float or None
        Stored nodata value.
    scale, offset : float
        Height in metres = stored value * scale + offset (GDAL scale/offset, unit ``km``
        folded in).
    block_shape : tuple of int
        Internal (rows, cols) block of the file.
    tags : tuple of (str, str)
        The dataset's metadata (GDAL default domain), sorted by key: e.g. ``SOURCE_COPY``,
        which :mod:`lunanet.render.dem` uses to recognise a product whose registration it
        corrects.
    """

    path: str
    width: int
    height: int
    lon_west_deg: float
    lat_north_deg: float
    dlon_deg: float
    dlat_deg: float
    radius_m: float
    projection: str
    band: int
    dtype: str
    nodata: float | None
    scale: float
    offset: float
    block_shape: tuple[int, int]
    tags: tuple[tuple[str, str], ...] = ()

    def tag(self, key: str, default: str = "") -> str:
        """The metadata value ``key`` (``default`` when the file has none)."""
        return dict(self.tags).get(key, default)

    @property
    def lat_south_deg(self) -> float:
        """South edge, deg."""
        return self.lat_north_deg - self.height * self.dlat_deg

    @property
    def lon_east_deg(self) -> float:
        """East edge, deg (``lon_west_deg`` + the raster's longitude span)."""
        return self.lon_west_deg + self.width * self.dlon_deg

    @property
    def pixel_m(self) -> float:
        """North-south pixel size on the ground, m."""
        return float(np.radians(self.dlat_deg) * self.radius_m)


def _value(x) -> float:
    """A PROJJSON number, plain or ``{"value": v, "unit": ...}`` (metres or degrees)."""
    return float(x["value"] if isinstance(x, dict) else x)


def _crs_sphere(crs) -> tuple[float, float, float, str]:
    """``(a_m, b_m, prime_meridian_deg, angular_unit)`` of a CRS, from its PROJJSON."""
    pj = crs.to_dict(projjson=True)
    geo = pj.get("base_crs", pj)
    datum = geo.get("datum") or geo.get("datum_ensemble") or {}
    ell = datum.get("ellipsoid", {})
    if "radius" in ell:
        a = b = _value(ell["radius"])
    elif "semi_major_axis" in ell:
        a = _value(ell["semi_major_axis"])
        if "semi_minor_axis" in ell:
            b = _value(ell["semi_minor_axis"])
        else:
            inv_f = _value(ell.get("inverse_flattening", 0.0))
            b = a * (1.0 - 1.0 / inv_f) if inv_f else a
    else:
        a = b = float("nan")
    pm = _value(datum.get("prime_meridian", {}).get("longitude", 0.0))
    axes = geo.get("coordinate_system", {}).get("axis", [])
    unit = axes[0].get("unit", "degree") if axes else "degree"
    return a, b, pm, _angular_unit(unit)


def _angular_unit(unit) -> str:
    """``"degree"`` when a PROJJSON angular unit is the degree by its value (radians per
    unit within 1e-6 relative: files write 0.0174532925 or 0.0174532925199433), whatever it is
    named (``"Decimal_Degree"``, ``"degree (supplier to define representation)"``); else the
    unit's name."""
    if isinstance(unit, dict):
        name = str(unit.get("name", "?"))
        factor = unit.get("conversion_factor")
        try:
            if factor is not None and abs(float(factor) / np.radians(1.0) - 1.0) < 1e-6:
                return "degree"
        except (TypeError, ValueError):
            pass
        return name
    return "degree" if str(unit).strip().lower() in ("degree", "deg", "degrees") else str(unit)


def read_georef(path: str | os.PathLike, *, band: int = 1) -> RasterGeoref:
    """Open a DEM or image GeoTIFF and check its georeference.

    Accepted: a north-up (no rotation, columns west to east, rows north to south) raster in
    geographic lon/lat degrees or ``+proj=eqc`` (any ``lat_ts``, ``lon_0``, false origin,
    linear unit) on a sphere within :data:`RADIUS_TOLERANCE_M` of 1737.4 km, inside
    latitudes [-90, 90] and at most 360 deg of longitude, with a numeric band.

    Parameters
    ----------
    path : path-like
        The raster file.
    band : int
        Band to read (1-based).

    Returns
    -------
    RasterGeoref

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    ImageError
        Not a readable raster, not georeferenced, rotated or flipped, not simple cylindrical,
        not on the 1737.4 km sphere, outside the globe, no such band, or not numeric.
    """
    with _open(path) as ds:
        name = ds.name
        if ds.crs is None or ds.transform.is_identity:
            raise ImageError(
                f"{name} has no georeference (no CRS or no geotransform); a DEM must be a "
                "GeoTIFF in simple cylindrical projection (geographic lon/lat, or +proj=eqc) "
                "on the 1737.4 km lunar sphere"
            )
        t = ds.transform
        if abs(t.b) > 0 or abs(t.d) > 0:
            raise ImageError(f"{name} has a rotated geotransform; only north-up rasters are "
                             "accepted (warp it with gdalwarp first)")
        if not (t.a > 0 and t.e < 0):
            raise ImageError(
                f"{name} is flipped (pixel size {t.a:g} x {t.e:g}); only north-up rasters with "
                "columns west to east and rows north to south are accepted"
            )
        if not (1 <= band <= ds.count):
            raise ImageError(f"{name} has {ds.count} band(s); band {band} does not exist")
        dtype = ds.dtypes[band - 1]
        if np.dtype(dtype).kind not in "iuf":
            raise ImageError(f"{name} band {band} is {dtype}; a DEM must be integer or float")
        crs = ds.crs
        a, b, pm, unit = _crs_sphere(crs)
        params = crs.to_dict()
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ImageError(f"{name}: its CRS {crs.to_string()!r} has no ellipsoid; "
                             + _FIX_CRS)
        if a > 6.0e6:
            raise ImageError(
                f"{name} is georeferenced on an Earth ellipsoid (a = {a:.0f} m): the lunar CRS "
                "was lost (heights must be metres above the 1737.4 km sphere); " + _FIX_CRS
            )
        if abs(a - b) > RADIUS_TOLERANCE_M:
            raise ImageError(
                f"{name} is on an ellipsoid (a = {a:.0f} m, b = {b:.0f} m), not a sphere; "
                "only rasters on the 1737.4 km lunar sphere are accepted; " + _FIX_CRS
            )
        if abs(a - moon.RADIUS_M) > RADIUS_TOLERANCE_M:
            raise ImageError(
                f"{name} is on a sphere of radius {a:.0f} m; heights must be metres "
                f"above the {moon.RADIUS_M:.0f} m lunar sphere; " + _FIX_CRS
            )
        if abs(pm) > 0:
            raise ImageError(f"{name}: prime meridian at {pm} deg; only 0 is accepted")
        if crs.is_geographic:
            if unit not in ("degree", "deg"):
                raise ImageError(f"{name}: geographic coordinates in {unit}; only degrees")
            lon_west, lat_north, dlon, dlat = t.c, t.f, t.a, -t.e
            kind = "longlat"
        elif params.get("proj") == "eqc":
            factor = float(crs.linear_units_factor[1])
            lat_ts = float(params.get("lat_ts", 0.0))
            kx = np.radians(1.0) * a * np.cos(np.radians(lat_ts))
            ky = np.radians(1.0) * a
            x0, y0 = float(params.get("x_0", 0.0)), float(params.get("y_0", 0.0))
            lon_west = float(params.get("lon_0", 0.0)) + (t.c * factor - x0) / kx
            lat_north = float(params.get("lat_0", 0.0)) + (t.f * factor - y0) / ky
            dlon, dlat = t.a * factor / kx, -t.e * factor / ky
            kind = "eqc"
        else:
            raise ImageError(
                f"{name} is in projection {params.get('proj') or crs.to_string()!r}; only "
                "simple cylindrical (equirectangular) rasters are accepted: geographic lon/lat "
                "or +proj=eqc (reproject with e.g. gdalwarp -t_srs '+proj=longlat +R=1737400')"
            )
        eps = 1e-6
        lat_south = lat_north - ds.height * dlat
        if lat_north > 90.0 + eps or lat_south < -90.0 - eps:
            raise ImageError(
                f"{name} spans latitudes {lat_south:.6g}..{lat_north:.6g} deg, beyond [-90, 90]: "
                "its geotransform or CRS is wrong (a projected raster tagged as geographic?)"
            )
        if ds.width * dlon > 360.0 + eps:
            raise ImageError(
                f"{name} spans {ds.width * dlon:.6g} deg of longitude, more than 360: its "
                "geotransform or CRS is wrong"
            )
        scale = float(ds.scales[band - 1]) if ds.scales else 1.0
        offset = float(ds.offsets[band - 1]) if ds.offsets else 0.0
        units = (ds.units[band - 1] or "").strip().lower() if ds.units else ""
        if units in ("km", "kilometre", "kilometres", "kilometer", "kilometers"):
            scale, offset = scale * 1000.0, offset * 1000.0
        elif units not in ("", "m", "metre", "metres", "meter", "meters"):
            raise ImageError(f"{name} band {band} has unit {units!r}; heights must be in m or km")
        nodata = ds.nodatavals[band - 1]
        return RasterGeoref(
            path=name, width=int(ds.width), height=int(ds.height),
            lon_west_deg=float(lon_west), lat_north_deg=float(lat_north),
            dlon_deg=float(dlon), dlat_deg=float(dlat), radius_m=float(a), projection=kind,
            band=band, dtype=str(dtype), nodata=None if nodata is None else float(nodata),
            scale=scale, offset=offset, block_shape=tuple(int(v) for v in ds.block_shapes[0]),
            tags=tuple(sorted((str(k), str(v)) for k, v in ds.tags().items())),
        )


class RasterReader:
    """Windowed reads of one band of a checked raster, in metres, nodata as NaN.

    The file is opened on the first read and kept open; a reader is thread-safe (one lock),
    can be pickled (the open file is not; it is reopened in the new process) and reopens the
    file after a fork.

    Parameters
    ----------
    georef : RasterGeoref
        From :func:`read_georef`.
    """

    def __init__(self, georef: RasterGeoref) -> None:
        self.georef = georef
        self._ds = None
        self._pid = None
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        return {"georef": self.georef}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["georef"])

    def read(self, row_off: int, col_off: int, height: int, width: int) -> np.ndarray:
        """Rows ``[row_off, row_off + height)``, columns ``[col_off, col_off + width)``.

        Returns
        -------
        numpy.ndarray of float32, shape (height, width)
            Heights (stored value * scale + offset), NaN at nodata.
        """
        g = self.georef
        with self._lock:
            if self._ds is None or self._pid != os.getpid():
                self._ds = _open(g.path)
                self._pid = os.getpid()
            try:
                raw = self._ds.read(g.band, window=Window(col_off, row_off, width, height))
            except rasterio.errors.RasterioIOError as exc:
                raise ImageError(
                    f"could not read rows {row_off}..{row_off + height - 1}, columns "
                    f"{col_off}..{col_off + width - 1} of {g.path} ({exc}): the file is truncated "
                    "or corrupt; replace it"
                ) from exc
        out = raw.astype(np.float32)
        if g.scale != 1.0 or g.offset != 0.0:
            out = (out * np.float32(g.scale) + np.float32(g.offset)).astype(np.float32)
        if g.nodata is not None:
            if np.isnan(g.nodata):
                pass  # already NaN
            else:
                out[raw == np.asarray(g.nodata).astype(raw.dtype)] = np.nan
        return out

    def close(self) -> None:
        """Close the file (it is reopened by the next read)."""
        with self._lock:
            if self._ds is not None:
                self._ds.close()
                self._ds = None


def pixel_sha256(path: str | os.PathLike, *, band: int = 1) -> str:
    """SHA-256 of a band's pixels (stored type, little-endian, row-major): a checksum of the
    content that does not depend on the compression or GDAL version that wrote the file."""
    import hashlib

    with _open(path) as ds:
        try:
            a = ds.read(band)
        except rasterio.errors.RasterioIOError as exc:
            raise ImageError(f"{path} could not be read ({exc}): it is truncated or corrupt") \
                from exc
    return hashlib.sha256(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()).hexdigest()


def write_dem_geotiff(
    path: str | os.PathLike,
    heights_m: np.ndarray,
    *,
    lat_max_deg: float,
    lon_min_deg: float,
    deg_per_px: float,
    block_px: int = 256,
    zstd_level: int = 19,
    tags: dict[str, str] | None = None,
) -> None:
    """Write a north-up geographic DEM GeoTIFF on the 1737.4 km sphere (ZSTD + predictor).

    Parameters
    ----------
    path : path-like
        Output file.
    heights_m : numpy.ndarray, shape (H, W), int16 or float32
        Heights above the 1737.4 km sphere, m; row 0 north.
    lat_max_deg, lon_min_deg : float
        North and west edges of the raster (pixel-is-area), deg.
    deg_per_px : float
        Pixel size in latitude and longitude, deg.
    block_px : int
        Internal tile side, px (a multiple of 16).
    zstd_level : int
        ZSTD compression level (1-22).
    tags : dict, optional
        Extra dataset metadata.
    """
    a = np.asarray(heights_m)
    if a.ndim != 2 or a.dtype.kind not in "iuf":
        raise ImageError(f"heights must be a 2-D numeric array; got {a.dtype} {a.shape}")
    predictor = 3 if a.dtype.kind == "f" else 2
    transform = rasterio.Affine(deg_per_px, 0.0, lon_min_deg, 0.0, -deg_per_px, lat_max_deg)
    with rasterio.open(
        os.fspath(path), "w", driver="GTiff", width=a.shape[1], height=a.shape[0], count=1,
        dtype=a.dtype, crs=rasterio.crs.CRS.from_wkt(MOON_CRS_WKT), transform=transform,
        tiled=True, blockxsize=block_px, blockysize=block_px, compress="zstd",
        zstd_level=zstd_level, predictor=predictor,
    ) as ds:
        ds.write(a, 1)
        ds.update_tags(AREA_OR_POINT="Area", UNITS="m", **(tags or {}))


class MosaicSet:
    """Geographic GeoTIFFs on one pixel grid (e.g. adjacent regions of a mosaic) read as one
    raster: :func:`sample_latlon`, :func:`mosaic_frame` and :func:`raster_pixel_m` accept it in
    place of a file path, so a footprint that straddles two files is resampled across their
    seam as one image, with no gap.

    Parameters
    ----------
    files : sequence of path-like
        GeoTIFFs, each checked with :func:`read_georef` (geographic lon/lat on the 1737.4 km
        sphere, north up); all with the same pixel size, their origins whole pixels apart.
    source : str
        How the files were found (for :meth:`info`).
    directory : path-like, optional
        Their folder (for :meth:`info`).

    Attributes
    ----------
    files : tuple of str
    transform : affine.Affine
        Geotransform of the union grid (north-west corner of its pixel (0, 0), pixel-is-area).
    width, height : int
        Size of the union grid, px; pixels no file covers read as NaN (not valid).

    Raises
    ------
    ImageError
        No file, a file that is not geographic, or files on different grids.
    DataNotFoundError
        A file does not exist.
    """

    count = 1
    nodatavals = (float("nan"),)

    def __init__(self, files, *, source: str = "explicit path", directory=None) -> None:
        paths = [os.fspath(f) for f in files]
        if not paths:
            raise ImageError("a MosaicSet needs at least one GeoTIFF file; none given")
        georefs = [read_georef(p) for p in paths]
        g0 = georefs[0]
        for g in georefs:
            if g.projection != "longlat":
                raise ImageError(f"{g.path} is in +proj=eqc; a mosaic set takes geographic "
                                 "(lon/lat) GeoTIFFs only (warp it with gdalwarp -t_srs "
                                 "'+proj=longlat +R=1737400')")
            same = (abs(g.dlat_deg / g0.dlat_deg - 1) < 1e-9
                    and abs(g.dlon_deg / g0.dlon_deg - 1) < 1e-9)
            dr = (g0.lat_north_deg - g.lat_north_deg) / g0.dlat_deg
            dc = (g.lon_west_deg - g0.lon_west_deg) / g0.dlon_deg
            if not same or abs(dr - round(dr)) > 1e-3 or abs(dc - round(dc)) > 1e-3:
                raise ImageError(
                    f"{g.path} is not on the pixel grid of {g0.path} (pixel {g.dlon_deg:g} x "
                    f"{g.dlat_deg:g} deg against {g0.dlon_deg:g} x {g0.dlat_deg:g}, or origins "
                    "not whole pixels apart); a mosaic set's files must share one grid"
                )
        self.files = tuple(g.path for g in georefs)
        self.source = source
        self.directory = None if directory is None else os.fspath(directory)
        self.name = self.directory or self.files[0]
        self._georefs = georefs
        self.dlat_deg, self.dlon_deg = g0.dlat_deg, g0.dlon_deg
        self.lat_north_deg = max(g.lat_north_deg for g in georefs)
        self.lon_west_deg = min(g.lon_west_deg for g in georefs)
        self._offsets = [(int(round((self.lat_north_deg - g.lat_north_deg) / g0.dlat_deg)),
                          int(round((g.lon_west_deg - self.lon_west_deg) / g0.dlon_deg)))
                         for g in georefs]
        self.height = max(r + g.height for (r, _), g in zip(self._offsets, georefs, strict=True))
        self.width = max(c + g.width for (_, c), g in zip(self._offsets, georefs, strict=True))
        self.transform = rasterio.Affine(self.dlon_deg, 0.0, self.lon_west_deg, 0.0,
                                         -self.dlat_deg, self.lat_north_deg)
        self.crs = rasterio.crs.CRS.from_wkt(MOON_CRS_WKT)
        self._readers = [RasterReader(g) for g in georefs]

    def __repr__(self) -> str:
        names = ", ".join(os.path.basename(f) for f in self.files)
        return f"MosaicSet({names}; {self.source})"

    # the dataset protocol sample_latlon uses ------------------------------------------------
    def __enter__(self) -> MosaicSet:
        return self

    def __exit__(self, *exc) -> None:
        return None  # the files stay open for the next frame (RasterReader reopens after fork)

    def read(self, band: int, window: Window) -> np.ndarray:
        """Rows and columns ``window`` of the union grid, float32, NaN where no file has a
        value."""
        r0, c0 = int(window.row_off), int(window.col_off)
        h, w = int(window.height), int(window.width)
        out = np.full((h, w), np.nan, dtype=np.float32)
        for (ro, co), g, reader in zip(self._offsets, self._georefs, self._readers,
                                       strict=True):
            a0, a1 = max(r0, ro), min(r0 + h, ro + g.height)
            b0, b1 = max(c0, co), min(c0 + w, co + g.width)
            if a1 > a0 and b1 > b0:
                out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = reader.read(a0 - ro, b0 - co,
                                                                      a1 - a0, b1 - b0)
        return out

    # coverage ---------------------------------------------------------------------------------
    def bounds_deg(self) -> list[tuple[float, float, float, float]]:
        """``(lat_min, lat_max, lon_min, lon_max)`` of each file, deg."""
        return [(g.lat_south_deg, g.lat_north_deg, g.lon_west_deg, g.lon_east_deg)
                for g in self._georefs]

    def covers(self, lat_deg, lon_deg) -> np.ndarray:
        """Whether some file's area (pixel edges included) contains each point (deg)."""
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, float), np.asarray(lon_deg, float))
        out = np.zeros(lat.shape, dtype=bool)
        with np.errstate(invalid="ignore"):
            for a, b, c, d in self.bounds_deg():
                out |= ((lat >= a) & (lat <= b)
                        & (np.mod(lon - c, 360.0) <= d - c) & np.isfinite(lon))
        return out

    def info(self) -> dict:
        """JSON-ready ``source``, ``dir``, ``files``, ``pixel_m``, ``bounds`` (deg)."""
        return {"source": self.source, "dir": self.directory, "files": list(self.files),
                "pixel_m": float(np.radians(self.dlat_deg) * moon.RADIUS_M),
                "bounds": [list(b) for b in self.bounds_deg()]}

    def close(self) -> None:
        """Close the files (the next read reopens them)."""
        for r in self._readers:
            r.close()


# ------------------------------------------------------------------ the WAC mosaic's place
ENV_WAC_DIR = "LUNANET_WAC_DIR"
"""Environment variable: a folder of WAC mosaic GeoTIFFs (e.g. ``shared/data/real/
wac_mosaic_1900m/``) or one such file."""

_SUFFIXES = (".tif", ".tiff")


def wac_cache_dir() -> Path:
    """Per-user cache folder of the WAC mosaic: ``$LUNANET_CACHE_DIR/wac`` when that variable
    is set, else ``<platformdirs user cache dir>/lunanet/wac``."""
    from lunanet.catalog.data import user_cache_dir

    return user_cache_dir("wac")


def _tifs(p: Path) -> list[Path]:
    if p.is_file():
        return [p]
    return sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in _SUFFIXES)


def find_wac_dir(wac_dir: str | os.PathLike | None = None) -> tuple[Path, str]:
    """The WAC mosaic: ``wac_dir``, else ``$LUNANET_WAC_DIR``, else the user cache.

    Returns
    -------
    (Path, str)
        The folder (or single GeoTIFF) and how it was found (``"explicit path"``,
        ``"LUNANET_WAC_DIR"``, ``"user cache"``).

    Raises
    ------
    DataNotFoundError
        None of them holds a GeoTIFF; an explicit path or variable that names no GeoTIFF is an
        error at once (the later places are not consulted behind a mistyped option). The
        one-line message names every option.
    """
    looked: list[str] = []
    for how, cand in (("explicit path", wac_dir), (ENV_WAC_DIR, os.environ.get(ENV_WAC_DIR)),
                      ("user cache", wac_cache_dir())):
        if cand is None or cand == "":
            looked.append(f"{'--wac-dir' if how == 'explicit path' else how}: not given")
            continue
        p = Path(cand).expanduser()
        if p.exists() and _tifs(p):
            return p, how
        what = "does not exist" if not p.exists() else "holds no .tif GeoTIFF"
        looked.append(f"{'--wac-dir' if how == 'explicit path' else how}: {p} {what}")
        if how != "user cache":
            break
    raise DataNotFoundError(
        "WAC mosaic not found (" + "; ".join(looked) + "). The wac world needs the LROC WAC "
        "mosaic GeoTIFFs: pass --wac-dir FOLDER (scenario [world] wac_dir), or set "
        f"{ENV_WAC_DIR}=FOLDER (the project's copy: shared/data/real/wac_mosaic_1900m/), or put "
        f"them in the user cache {wac_cache_dir()}"
    )


@lru_cache(maxsize=4)
def _load(path: str, source: str) -> MosaicSet:
    p = Path(path)
    return MosaicSet(_tifs(p), source=source, directory=p if p.is_dir() else p.parent)


def load_wac_mosaic(wac_dir: str | os.PathLike | None = None) -> MosaicSet:
    """The WAC mosaic found by :func:`find_wac_dir`, its files read as one raster (cached per
    folder)."""
    p, how = find_wac_dir(wac_dir)
    return _load(str(p.resolve()), how)
