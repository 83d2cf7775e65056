"""The surface model shared by the synthetic and the real-terrain renderers.

Albedo (mare/highland units, low-frequency mottling, brighter steep slopes), background
roughness, crater relief stamped in each crater's rim plane (the exact plane-to-image
homographies of :func:`lunanet.camera.project_craters`), bright rays and halos of fresh
craters, lunar-Lambert shading with cast shadows and its calibration, the truth and radiance
records, and the checks of a render's options. :mod:`lunanet.render.frame` (the synthetic
world) and :mod:`lunanet.render.real` (the GLD100 terrain) both build on it; neither imports
the other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, project_craters
from lunanet.errors import ConfigError, GeometryError
from lunanet.render.photometry import Sun, cast_shadows, lunar_lambert
from lunanet.render.terrain import (
    REACH,
    TEXTURE_SIZE,
    TriplanarSampler,
    crater_morphometry,
    profile_tables,
)
from lunanet.world import TrueCraters

__all__ = [
    "ALBEDO_HIGHLAND",
    "ALBEDO_MARE",
    "ALBEDO_REF",
    "AMBIENT",
    "FrameTruth",
    "MASK_SOURCES",
    "MIN_RENDER_RADIUS_PX",
    "RADIANCE_REF",
    "Radiance",
    "SLOPE_BRIGHTENING",
    "SLOPE_CAP_DEG",
    "SLOPE_REF_DEG",
    "TRUTH_MIN_RADIUS_PX",
    "add_rays",
    "albedo_map",
    "check_render_options",
    "compose_craters",
    "crater_homographies",
    "crater_window",
    "grid_rays",
    "plane_coords",
    "roughness_relief",
    "shade",
    "slope_albedo",
    "truth_and_mask",
    "upsample",
    "validate_view",
]

ALBEDO_HIGHLAND = 0.24
"""Normal albedo of highland terrain (Clementine 750 nm scale, rounded)."""
ALBEDO_MARE = 0.13
"""Normal albedo of mare terrain."""
ALBEDO_REF = 0.19
"""Albedo the exposure is planned for (between mare and highland)."""
RADIANCE_REF = 0.35
"""Radiance (fraction of full well at brightness 1) of a flat ALBEDO_REF surface at the centre."""
AMBIENT = 0.012
"""Light in cast shadows (scattered from sunlit terrain), as a fraction of ``albedo``."""
SLOPE_BRIGHTENING = 0.4
"""Albedo gain of steep slopes per :data:`SLOPE_REF_DEG` of surface tilt (:func:`slope_albedo`).

Steep slopes shed their mature, space-weathered regolith downslope and keep exposing fresher,
brighter material (crater walls are optically immature: Lucey et al. 2000, JGR 105, 20377;
Pieters and Noble 2016, JGR Planets 121, 1865), so on the real Moon brightness rises with slope
on *both* sides of a crest, not only on sun-facing ones. Chosen from the WAC morphologic mosaic
on places outside the likeness benchmark's (lat -10 and +10, lon -22.5, 2.5, 27.5, 52 E; train
region): the mean WAC brightness (over its median) binned by the GLD100 slope towards the sun
is reproduced by real-terrain renders (474 m/px, point-sampled to 1.9 km) with a gain of 0.4
and a sun of 24 deg (RMS 0.05 over the bins; 0.16-0.22 without it at 16-28 deg, whose
sun-facing side fits 16 deg and far side 30 deg; neither a pure Lambert nor a pure
Lommel-Seeliger surface fits either, 0.17-0.27), also where the WAC and GLD100 are registered
to 0.1-0.3 km (2.5 and 27.5 E alone: 0.05); the renders' pixel correlation with the WAC rises
too (0.44 to 0.47 at 16 deg). ``python -m benchmarks.bench_likeness --fit-slope-albedo``.
The real-terrain world uses it by default; the synthetic world does not
(:attr:`lunanet.world.World.slope_brightening`, default 0: the photometry its shipped detector
weights, trinary parameters and noise models were made with). The slope is that of the
rendered surface at the frame's own ground sample. A gain of 0 renders exactly as without it."""
SLOPE_REF_DEG = 20.0
"""Slope (deg) at which the albedo gain is :data:`SLOPE_BRIGHTENING`."""
SLOPE_CAP_DEG = 35.0
"""Slopes steeper than this (about the angle of repose of lunar regolith) brighten no more."""
MASK_SOURCES = ("all", "catalog")
TRUTH_MIN_RADIUS_PX = 1.5

MIN_RENDER_RADIUS_PX = 0.8
_DETAIL_MIN_RADIUS_PX = 20.0  # craters this large (px) get irregular walls, ejecta and peaks
_BATCH_HALF = (3, 5, 8, 12, 18, 27, 40)  # half-sizes of the vectorised stamping boxes, px
_ROUGH_OCTAVES_M = tuple(250.0 * 2**k for k in range(9))  # 250 m .. 64 km
_ROUGH_HURST = 0.9
_ROUGH_SLOPE_HIGHLAND_DEG = 2.2  # RMS slope of one octave at 1 km wavelength
_ROUGH_SLOPE_MARE_DEG = 1.0


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """Every true crater visible in a frame (centre inside the image, radius >= 1.5 px).

    Attributes
    ----------
    ellipses : numpy.ndarray, shape (M, 5)
        True projected rim ellipses ``(x, y, a, b, theta)``, px.
    catalog_id : numpy.ndarray of int, shape (M,)
        Catalog row id, ``-1`` for background craters.
    center_m : numpy.ndarray, shape (M, 3)
        True MCMF rim-circle centres, m.
    radius_m : numpy.ndarray, shape (M,)
        True rim radii, m.
    """

    ellipses: np.ndarray
    catalog_id: np.ndarray
    center_m: np.ndarray
    radius_m: np.ndarray

    def __len__(self) -> int:
        return len(self.radius_m)

    @property
    def n_catalog(self) -> int:
        """Number of catalogued craters in the truth."""
        return int(np.sum(self.catalog_id >= 0))


@dataclass(frozen=True, eq=False)
class Radiance:
    """Scene radiance of a frame before the sensor, with its truth and mask.

    ``radiance`` is in full-scale units (1.0 fills the well at brightness 1); ``height_m`` is
    the rendered relief (m) above the reference sphere, ``albedo`` the normal albedo and ``lit``
    the cast-shadow lit fraction (1 lit, 0 shadowed) of each pixel.
    """

    radiance: np.ndarray
    mask: np.ndarray
    truth: FrameTruth
    pose: Pose
    camera: Camera
    sun: Sun
    sun_azimuth_image_rad: float
    height_m: np.ndarray
    albedo: np.ndarray
    lit: np.ndarray



@lru_cache(maxsize=64)
def grid_rays(camera: Camera, mx0: int, mx1: int, my0: int, my1: int):
    """Camera-frame unit rays of the grown pixel grid, and its pixel coordinates."""
    xs = np.arange(-mx0, camera.width + mx1, dtype=float)
    ys = np.arange(-my0, camera.height + my1, dtype=float)
    f = camera.focal_px
    rx = (xs - camera.cx) / f
    ry = (ys - camera.cy) / f
    rays = np.empty((len(ys), len(xs), 3))
    rays[..., 0] = rx[None, :]
    rays[..., 1] = ry[:, None]
    rays[..., 2] = 1.0
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays.setflags(write=False)
    xs.setflags(write=False)
    ys.setflags(write=False)
    return rays, xs, ys


def crater_window(e: np.ndarray, xs: np.ndarray, ys: np.ndarray, wx: int, hx: int
                   ) -> tuple[int, int, int, int] | None:
    """Pixel window ``(x0, y0, x1, y1)`` of the grid (``xs``, ``ys``: pixel coordinates of its
    columns and rows; ``wx`` x ``hx`` px) that a crater's image ellipse ``e`` can reach: its
    bounding square of half-side ``a``; the whole grid when the ellipse is not finite (the rim
    crosses the camera plane); None when the square misses the grid."""
    if not np.all(np.isfinite(e)):
        return 0, 0, wx, hx
    x0 = max(int(np.floor(e[0] - e[2] - xs[0])), 0)
    x1 = min(int(np.ceil(e[0] + e[2] - xs[0])) + 1, wx)
    y0 = max(int(np.floor(e[1] - e[2] - ys[0])), 0)
    y1 = min(int(np.ceil(e[1] + e[2] - ys[0])) + 1, hx)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def shade(surf: np.ndarray, view: np.ndarray, albedo: np.ndarray, hit: np.ndarray,
           s: np.ndarray, el: float, phi: float, g_unit: np.ndarray, up: np.ndarray | None = None,
           slope_gain: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Calibrated radiance and sunlit fraction of a grid of surface points (float32).

    Normals by central differences of ``surf`` (H, W, 3; m, relative to a point near the
    image centre), the lunar-Lambert reflectance towards ``view`` (unit vectors to the camera)
    under the sun ``s`` (MCMF unit vector, elevation ``el`` rad at the image centre
    ``g_unit``), cast shadows along the sun's image direction ``phi`` (rad), ambient light in
    the shadows, scaled so that a flat :data:`ALBEDO_REF` surface under this sun reads
    :data:`RADIANCE_REF`; points off the Moon (``~hit``) are 0. Shared by the synthetic and
    the real-terrain renderers. With ``up`` (H, W, 3: unit local verticals) the albedo is
    multiplied, in place, by :func:`slope_albedo` of each point's slope with gain ``slope_gain``
    (``None``: :data:`SLOPE_BRIGHTENING`; 0: no change).
    """
    dx = np.empty_like(surf)
    dy = np.empty_like(surf)
    dx[:, 1:-1] = surf[:, 2:] - surf[:, :-2]
    dx[:, 0], dx[:, -1] = dx[:, 1], dx[:, -2]
    dy[1:-1] = surf[2:] - surf[:-2]
    dy[0], dy[-1] = dy[1], dy[-2]
    # dy x dx points away from the Moon (image x right, y down, boresight into the ground).
    nx = dy[..., 1] * dx[..., 2] - dy[..., 2] * dx[..., 1]
    ny = dy[..., 2] * dx[..., 0] - dy[..., 0] * dx[..., 2]
    nz = dy[..., 0] * dx[..., 1] - dy[..., 1] * dx[..., 0]
    del dx, dy
    inv = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz + np.float32(1e-30))
    gain = SLOPE_BRIGHTENING if slope_gain is None else slope_gain
    if up is not None and gain > 0:
        cos_t = (nx * up[..., 0] + ny * up[..., 1] + nz * up[..., 2]) * inv
        cos_t[~hit] = 1.0
        albedo *= slope_albedo(cos_t, gain)
    s32 = s.astype(np.float32)
    mu0 = (nx * s32[0] + ny * s32[1] + nz * s32[2]) * inv
    mu = (nx * view[..., 0] + ny * view[..., 1] + nz * view[..., 2]) * inv
    phase = np.arccos(np.clip(view @ s32, -1.0, 1.0))
    refl = lunar_lambert(albedo, mu0, mu, phase)
    if el < np.radians(89.9):
        m = ((g_unit - np.sin(el) * s) / np.cos(el)).astype(np.float32)
        b = surf @ m
        b[~hit] = -1e9
        lit = cast_shadows(b, phi)
    else:
        lit = np.ones(hit.shape, dtype=np.float32)
    rad = refl * lit + np.float32(AMBIENT) * albedo * (1.0 - lit)
    ref = float(lunar_lambert(ALBEDO_REF, np.sin(el), 1.0, np.pi / 2 - el))
    rad *= np.float32(RADIANCE_REF / ref)
    rad[~hit] = 0.0
    return rad, lit


def slope_albedo(cos_slope: np.ndarray, gain: float | None = None) -> np.ndarray:
    """Albedo factor of regolith on a slope: ``1 + gain * min(slope, 35 deg) / 20 deg``.

    Parameters
    ----------
    cos_slope : numpy.ndarray
        Cosine of the angle between the surface normal and the local vertical.
    gain : float, optional
        Gain per 20 deg of slope (default :data:`SLOPE_BRIGHTENING`), >= 0.

    Returns
    -------
    numpy.ndarray of float32
        1 on level ground, rising linearly with the slope angle to ``1 + 1.75 gain`` at 35 deg
        and beyond (see :data:`SLOPE_BRIGHTENING`).

    Raises
    ------
    ConfigError
        ``gain`` is negative or not finite.
    """
    g = SLOPE_BRIGHTENING if gain is None else gain
    if not (np.isfinite(g) and g >= 0):
        raise ConfigError(f"slope albedo gain must be a finite number >= 0; got {g}")
    c = np.clip(np.asarray(cos_slope, dtype=np.float32), -1.0, 1.0)
    t = np.arccos(c) * np.float32(1.0 / np.radians(SLOPE_REF_DEG))
    np.minimum(t, np.float32(SLOPE_CAP_DEG / SLOPE_REF_DEG), out=t)
    t *= np.float32(g)
    t += np.float32(1.0)
    return t


@lru_cache(maxsize=256)
def _upsample_maps(stride: int, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    mx = np.ascontiguousarray(
        np.broadcast_to((np.arange(w, dtype=np.float32) / stride)[None, :], (h, w))
    )
    my = np.ascontiguousarray(
        np.broadcast_to((np.arange(h, dtype=np.float32) / stride)[:, None], (h, w))
    )
    mx.setflags(write=False)
    my.setflags(write=False)
    return mx, my


def upsample(small: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of samples taken at full-grid indices ``0, stride, 2 stride, ...``."""
    if stride == 1:
        return small
    mx, my = _upsample_maps(int(stride), int(shape[0]), int(shape[1]))
    return cv2.remap(
        np.ascontiguousarray(small, dtype=np.float32), mx, my, cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def validate_view(pose, camera, sun, mask_width_px, mask_min_radius_px, mask_source) -> None:
    if not isinstance(pose, Pose):
        raise GeometryError(f"pose must be a lunanet.camera.Pose; got {type(pose).__name__}")
    if not isinstance(camera, Camera):
        raise GeometryError(f"camera must be a lunanet.camera.Camera; got {type(camera).__name__}")
    if not isinstance(sun, Sun):
        raise ConfigError(f"sun must be a lunanet.render.Sun; got {type(sun).__name__}")
    if mask_source not in MASK_SOURCES:
        raise ConfigError(
            f"unknown mask_source {mask_source!r}; accepted: {', '.join(MASK_SOURCES)}"
        )
    side = min(camera.width, camera.height)
    if int(mask_width_px) != mask_width_px or not 1 <= mask_width_px <= side:
        raise ConfigError(f"mask_width_px must be a whole number from 1 to the frame's side "
                          f"({side} px); got {mask_width_px}")
    if not (np.isfinite(mask_min_radius_px) and mask_min_radius_px >= 0):
        raise ConfigError(f"mask_min_radius_px must be a number >= 0; got {mask_min_radius_px}")


def check_render_options(stray_light, roughness, truth_min_radius_px, seed) -> None:
    if not (np.isfinite(stray_light) and 0 <= stray_light <= 1):
        raise ConfigError(f"stray_light must be in [0, 1]; got {stray_light}")
    if not (np.isfinite(roughness) and roughness >= 0):
        raise ConfigError(f"roughness must be a finite number >= 0; got {roughness}")
    if not (np.isfinite(truth_min_radius_px) and truth_min_radius_px >= 0):
        raise ConfigError(f"truth_min_radius_px must be >= 0; got {truth_min_radius_px}")
    if int(seed) != seed or seed < 0:
        raise ConfigError(f"seed must be a whole number >= 0; got {seed!r}")


# ------------------------------------------------------------------------- rendering
def crater_homographies(craters: TrueCraters, camera: Camera, pose: Pose):
    """Inverse rim-plane homographies ``H^-1`` (N, 3, 3), up to scale, and a validity mask.

    ``H = K R [e, n, c - p]`` maps rim-plane coordinates (m) to pixels; its inverse is taken as
    the adjugate (the scale cancels in the plane coordinates).
    """
    c = craters.center_m
    n = len(c)
    up = c / np.linalg.norm(c, axis=1, keepdims=True)
    east, north = moon.tangent_axes(up)
    kr = camera.K @ pose.R
    cols = (east @ kr.T, north @ kr.T, (c - pose.position) @ kr.T)  # columns of H
    adj = np.empty((n, 3, 3))
    # Rows of adj(H) are cross products of pairs of columns: adj = [c1 x c2; c2 x c0; c0 x c1].
    adj[:, 0] = np.cross(cols[1], cols[2])
    adj[:, 1] = np.cross(cols[2], cols[0])
    adj[:, 2] = np.cross(cols[0], cols[1])
    det = np.einsum("ij,ij->i", cols[0], adj[:, 0])
    ok = np.isfinite(det) & (np.abs(det) > 0)
    return adj, ok


def plane_coords(hi, x0, y0, dx, dy, rad):
    """Rim-plane coordinates (east, north; in rim radii) of pixels ``(x0 + dx, y0 + dy)``.

    ``hi`` are adjugate homographies ``(..., 3, 3)``; the pixel offsets ``dx, dy`` are small
    float32 arrays around the reference pixel ``(x0, y0)``, so the arithmetic can be float32
    (the constant part is folded in float64).
    """
    x0 = np.asarray(x0, dtype=float)[..., None, None]
    y0 = np.asarray(y0, dtype=float)[..., None, None]
    col = [hi[..., :, k, None, None] for k in range(3)]  # (..., 3, 1, 1) each
    q = [col[0][..., j, :, :] * x0 + col[1][..., j, :, :] * y0 + col[2][..., j, :, :]
         for j in range(3)]
    # Scale rows 0, 1 by 1 / (q2 R) and row 2 by 1 / q2: then u = q0' / q2' is in rim radii.
    q2 = np.where(q[2] != 0, q[2], 1.0)
    r_m = np.asarray(rad, dtype=float)[..., None, None]
    out = []
    for j in range(3):
        scale = q2 * r_m if j < 2 else q2
        a = (col[0][..., j, :, :] / scale).astype(np.float32)
        b = (col[1][..., j, :, :] / scale).astype(np.float32)
        c = (q[j] / scale).astype(np.float32)
        out.append(a * dx + b * dy + c)
    q0, q1, w = out
    inv = np.float32(1.0) / w
    return q0 * inv, q1 * inv, w


def _plane_radius(hi, x0, y0, dx, dy, rad):
    """Rim-plane distance from the crater centre, in rim radii (see :func:`plane_coords`)."""
    u, v, _ = plane_coords(hi, x0, y0, dx, dy, rad)
    return np.sqrt(u * u + v * v)


def _crater_noise(tex, u, v, uid, octave, texels_per_radius):
    """World-fixed noise in a crater's own rim-plane frame (the same in every frame)."""
    rng = np.random.default_rng([int(uid) & 0x7FFFFFFFFFFFFFFF, 5, octave])
    ou, ov = rng.uniform(0.0, TEXTURE_SIZE, 2)
    k = np.float32(texels_per_radius)
    return cv2.remap(
        tex, u * k + np.float32(ou), v * k + np.float32(ov), cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )


def _polar_noise(tex, u, v, r, uid, octave, texels_per_radius):
    """World-fixed noise in polar coordinates of a crater: 32 lineations around, radially
    stretched (``texels_per_radius`` along r), seamless at azimuth +-pi."""
    rng = np.random.default_rng([int(uid) & 0x7FFFFFFFFFFFFFFF, 7, octave])
    ou, ov = rng.uniform(0.0, TEXTURE_SIZE, 2)
    phi = np.arctan2(v, u) * np.float32(TEXTURE_SIZE / (2 * np.pi))
    return cv2.remap(
        tex, phi + np.float32(ou), r * np.float32(texels_per_radius) + np.float32(ov),
        cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP,
    )


def _coarse(fn, u, v, r, stride):
    """Evaluate a smooth per-pixel field ``fn(u, v, r)`` on a ``stride`` grid and upsample."""
    h, w = u.shape
    if h < 6 * stride or w < 6 * stride:
        return fn(u, v, r)
    small = fn(u[::stride, ::stride], v[::stride, ::stride], r[::stride, ::stride])
    return upsample(small, stride, (h, w))


def _detailed_crater(tables, i, u, v, r, craters, morph, tex, want_fresh, px_per_radius):
    """Relief of a large crater with irregular walls, terraces, ejecta and peaks.

    The radial coordinate is warped by world-fixed noise inside the wall (up to 6% of the
    radius, so terraces and the floor edge wander as in real complex craters) and on the
    ejecta (10%, lobate), but not within 4% of the rim, so the rim crest stays on the true rim;
    the ejecta get radial lineations and hummocks, and the central peak breaks into massifs.
    The noise fields are smooth on the crater's scale and are evaluated on every 2nd (4th for
    rims above 40 px) pixel and upsampled.
    """
    if u.shape[0] * u.shape[1] < 16 or tex is None:
        return tables.lookup(r, i, fresh=want_fresh)
    f = float(craters.freshness[i])
    one = np.float32(1.0)
    uid = craters.uid[i]
    rim = np.float32(morph.rim_m[i])
    ej_amp = rim * np.float32(0.12 + 0.2 * f)

    def fields(uu, vv, rr):
        n1 = _crater_noise(tex, uu, vv, uid, 0, 8.0 / 0.4)
        w_in = _smooth01((np.float32(0.96) - rr) * np.float32(5.0))
        w_out = _smooth01((rr - np.float32(1.04)) * np.float32(3.3))
        warp = n1 * (np.float32(0.06) * w_in + np.float32(0.10) * w_out)
        lin = _polar_noise(tex, uu, vv, rr, uid, 0, 4.0)
        ej = ej_amp * w_out / np.maximum(rr * rr * rr, one) * (rr < REACH) * lin
        return np.stack([warp, ej], axis=-1)

    stride = 4 if px_per_radius >= 40 else 2
    det = _coarse(fields, u, v, r, stride)
    r_w = np.maximum(r + det[..., 0], 0.0)
    dh, alpha, fresh = tables.lookup(r_w, i, fresh=want_fresh)
    dh = dh + det[..., 1]
    if morph.peak_m[i] > 0:
        pr = r / np.float32(1.4 * morph.peak_frac[i])
        rows = np.nonzero(np.any(pr < 1.0, axis=1))[0]
        cols = np.nonzero(np.any(pr < 1.0, axis=0))[0]
        if len(rows) and len(cols):
            sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            n2 = _crater_noise(tex, u[sl], v[sl], uid, 1, 8.0 / 0.2)
            bump = np.maximum(one - pr[sl] * pr[sl], 0.0)
            massif = np.maximum(n2 + np.float32(0.2), 0.0)
            dh[sl] += np.float32(0.6 * morph.peak_m[i]) * bump * bump * massif
    return dh, alpha, fresh


def _smooth01(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def add_rays(imm, craters, camera, pose, xs, ys, tex):
    """Bright rays of very fresh craters (freshness >= 0.9, D >= 10 km), out to 8 radii.

    Rays are streaks of immature ejecta and secondaries (Melosh 1989, sec. 6.4); here a sparse
    azimuthal pattern (world-fixed noise along a circle, thresholded) that slowly wanders with
    distance, fading as ``(r / R)^-1.5``.
    """
    sel = np.nonzero((craters.freshness >= 0.9) & (craters.radius_m >= 5e3))[0]
    if len(sel) == 0 or tex is None:
        return
    sub = craters.subset(sel)
    hinv, ok = crater_homographies(sub, camera, pose)
    ell = project_craters(camera, pose, sub.center_m, sub.radius_m * 8.0)
    hx, wx = imm.shape
    for k in range(len(sel)):
        if not ok[k]:
            continue
        box = crater_window(ell[k], xs, ys, wx, hx)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        u, v, _ = plane_coords(
            hinv[k], xs[x0], ys[y0], np.arange(x1 - x0, dtype=np.float32)[None, :],
            np.arange(y1 - y0, dtype=np.float32)[:, None], sub.radius_m[k],
        )
        r = np.sqrt(u * u + v * v)
        # Thin rays: the polar pattern at 4x the azimuthal frequency (128 around), thresholded,
        # times a radially slow one that breaks them into filaments.
        phi = np.arctan2(v, u) * np.float32(4 * TEXTURE_SIZE / (2 * np.pi))
        rng = np.random.default_rng([int(sub.uid[k]) & 0x7FFFFFFFFFFFFFFF, 6])
        o1, o2 = rng.uniform(0.0, TEXTURE_SIZE, 2)
        streak = cv2.remap(
            tex, phi + np.float32(o1), r * np.float32(0.8) + np.float32(o2),
            cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP,
        )
        broad = _polar_noise(tex, u, v, r, sub.uid[k], 3, 3.0)
        amp = np.float32(0.9 * (float(sub.freshness[k]) - 0.85) / 0.15)
        fall = np.power(np.maximum(r, 1.0), np.float32(-1.2)) * _smooth01(
            (r - np.float32(1.0)) * np.float32(2.0)
        ) * (r < 8.0)
        ray = (
            np.maximum(streak - np.float32(0.6), 0.0)
            * np.maximum(broad + np.float32(0.2), 0.0) * fall * amp
        )
        np.maximum(imm[y0:y1, x0:x1], ray, out=imm[y0:y1, x0:x1])


def compose_craters(h, imm, craters: TrueCraters, camera, pose, xs, ys, tex=None):
    """Add crater relief (``h``, m) and immaturity brightening (``imm``) in place.

    Craters are applied largest first. Those whose ejecta reach spans more than
    ``2 * max(_BATCH_HALF)`` px are stamped one by one on their bounding boxes; the rest are
    stamped in vectorised batches of fixed box size (largest class first), with the
    inheritance term taken from the relief before the batch.
    """
    n = len(craters)
    if n == 0:
        return
    rad = craters.radius_m
    hinv, ok = crater_homographies(craters, camera, pose)
    reach_ell = project_craters(camera, pose, craters.center_m, rad * REACH)
    tables = profile_tables(rad, craters.freshness)
    morph = crater_morphometry(rad, craters.freshness)
    boost = (0.8 * np.clip((craters.freshness - 0.6) / 0.4, 0.0, 1.0) ** 2).astype(np.float32)
    hx, wx = h.shape
    x_first, y_first = xs[0], ys[0]
    a_reach = reach_ell[:, 2]
    finite = np.isfinite(a_reach)
    ascending = np.asarray(sorted(_BATCH_HALF))
    with np.errstate(invalid="ignore"):
        ea = np.where(finite, a_reach, np.inf)
        bx0 = np.floor(reach_ell[:, 0] - ea - x_first) - 1
        bx1 = np.ceil(reach_ell[:, 0] + ea - x_first) + 2
        by0 = np.floor(reach_ell[:, 1] - ea - y_first) - 1
        by1 = np.ceil(reach_ell[:, 1] + ea - y_first) + 2
        onscreen = ~finite | ((bx1 > 0) & (by1 > 0) & (bx0 < wx) & (by0 < hx))
    if not np.all(finite):
        # A reach that images as no ellipse crosses the camera's focal plane: stamped on the
        # whole frame, unless all of it is behind that plane (an oblique frame's craters
        # behind the camera; never the case in a nadir frame, whose ground is all in front).
        depth = (craters.center_m - pose.position) @ pose.R[2]
        onscreen &= finite | (depth + rad * REACH > 0)
    use = ok & onscreen
    cls = np.searchsorted(ascending, ea + 1.0, side="left")  # len(ascending): one by one
    single = np.nonzero(use & (cls == len(ascending)))[0]
    single = single[np.argsort(-rad[single], kind="stable")]
    for i in single:
        if finite[i]:
            x0, y0 = max(int(bx0[i]), 0), max(int(by0[i]), 0)
            x1, y1 = min(int(bx1[i]), wx), min(int(by1[i]), hx)
        else:
            x0, y0, x1, y1 = 0, 0, wx, hx
        u, v, _ = plane_coords(
            hinv[i], xs[x0], ys[y0], np.arange(x1 - x0, dtype=np.float32)[None, :],
            np.arange(y1 - y0, dtype=np.float32)[:, None], rad[i],
        )
        r = np.sqrt(u * u + v * v)
        if a_reach[i] >= _DETAIL_MIN_RADIUS_PX * REACH or not finite[i]:
            dh, alpha, fresh = _detailed_crater(
                tables, i, u, v, r, craters, morph, tex, bool(boost[i] > 0),
                a_reach[i] / REACH if finite[i] else np.inf,
            )
        else:
            dh, alpha, fresh = tables.lookup(r, i, fresh=bool(boost[i] > 0))
        box = h[y0:y1, x0:x1]
        cx_i = int(round(reach_ell[i, 0] - x_first)) if finite[i] else -1
        cy_i = int(round(reach_ell[i, 1] - y_first)) if finite[i] else -1
        if 0 <= cx_i < wx and 0 <= cy_i < hx:
            h_c = float(h[cy_i, cx_i])
        else:
            wsum = float(alpha.sum())
            h_c = float((box * alpha).sum() / wsum) if wsum > 0 else 0.0
        box += alpha * (np.float32(h_c) - box) + dh
        if boost[i] > 0:
            np.maximum(imm[y0:y1, x0:x1], boost[i] * fresh, out=imm[y0:y1, x0:x1])
    size = hx * wx
    h_flat = h.reshape(-1)
    imm_flat = imm.reshape(-1)
    for ci in range(len(ascending) - 1, -1, -1):
        idx = np.nonzero(use & (cls == ci))[0]
        if len(idx) == 0:
            continue
        half = int(ascending[ci])
        m = len(idx)
        k = 2 * half + 1
        off = np.arange(-half, half + 1)
        cxi = np.rint(reach_ell[idx, 0] - x_first).astype(np.int64)
        cyi = np.rint(reach_ell[idx, 1] - y_first).astype(np.int64)
        ix = cxi[:, None, None] + off[None, None, :]  # (m, 1, k)
        iy = cyi[:, None, None] + off[None, :, None]  # (m, k, 1)
        offf = off.astype(np.float32)
        r = _plane_radius(
            hinv[idx], cxi + x_first, cyi + y_first, offf[None, None, :], offf[None, :, None],
            rad[idx],
        )
        valid = (ix >= 0) & (ix < wx) & (iy >= 0) & (iy < hx)
        valid = np.broadcast_to(valid, (m, k, k))
        valid = valid & (r < REACH)
        flat_v = np.broadcast_to(iy * wx + ix, (m, k, k))[valid]
        sel = np.broadcast_to(idx[:, None, None], (m, k, k))[valid]
        b = boost[sel]
        any_fresh = bool(np.any(b > 0))
        dh, alpha, fresh = tables.lookup(r[valid], sel, fresh=any_fresh)
        h_c = h_flat[np.clip(cyi, 0, hx - 1) * wx + np.clip(cxi, 0, wx - 1)]
        h_c = np.broadcast_to(h_c[:, None, None], (m, k, k))[valid]
        delta = dh + alpha * (h_c - h_flat[flat_v])
        h_flat += np.bincount(flat_v, weights=delta, minlength=size).astype(np.float32)
        if any_fresh:
            imm_flat += np.bincount(flat_v, weights=b * fresh, minlength=size).astype(np.float32)


def roughness_relief(tri: TriplanarSampler, mare, gsd, shape, octaves_m=_ROUGH_OCTAVES_M):
    """Multi-octave self-affine roughness (m) on the grid, octaves coarser than 2.5 px.

    ``octaves_m`` are wavelengths (m) out of :data:`_ROUGH_OCTAVES_M` (each keeps its own
    texture phase, so a subset gives the same octaves as the full sum).
    """
    by_stride: dict[int, np.ndarray] = {}
    for k, lam in enumerate(_ROUGH_OCTAVES_M):
        if lam not in octaves_m:
            continue
        lam_px = lam / gsd
        if lam_px < 2.5:
            continue
        stride = _octave_stride(lam_px)
        amp = np.float32(lam / (2 * np.pi) * (lam / 1000.0) ** (_ROUGH_HURST - 1.0))
        sub = tri.sample(lam / 8.0, k, stride) * amp
        by_stride[stride] = sub if stride not in by_stride else by_stride[stride] + sub
    out = np.zeros(shape, dtype=np.float32)
    for stride, sub in by_stride.items():
        out += upsample(sub, stride, shape)
    slope_scale = (
        np.tan(np.radians(_ROUGH_SLOPE_HIGHLAND_DEG)) * (1.0 - mare)
        + np.tan(np.radians(_ROUGH_SLOPE_MARE_DEG)) * mare
    ).astype(np.float32)
    return out * slope_scale


def _octave_stride(lam_px: float) -> int:
    """Grid stride (power of 2, <= 16) that samples a wavelength of ``lam_px`` px 5 times."""
    return int(min(16, 2 ** int(np.floor(np.log2(max(lam_px / 5.0, 1.0))))))


def albedo_map(tri: TriplanarSampler, mare, gsd, shape):
    """Normal albedo: mare/highland units with low-frequency mottling."""
    by_stride: dict[int, np.ndarray] = {}
    for k, (lam, amp) in enumerate(((3e3, 0.05), (12e3, 0.07), (48e3, 0.08))):
        if lam / gsd < 2.5:
            continue
        stride = _octave_stride(lam / gsd)
        sub = tri.sample(lam / 8.0, 100 + k, stride) * np.float32(amp)
        by_stride[stride] = sub if stride not in by_stride else by_stride[stride] + sub
    var = np.ones(shape, dtype=np.float32)
    for stride, sub in by_stride.items():
        var += upsample(sub, stride, shape)
    base = (ALBEDO_HIGHLAND + (ALBEDO_MARE - ALBEDO_HIGHLAND) * mare).astype(np.float32)
    return base * var


def truth_and_mask(craters, camera: Camera, pose: Pose, *, truth_min_radius_px: float,
                   mask_min_radius_px: float, mask_source: str, mask_width_px: int
                   ) -> tuple[FrameTruth, np.ndarray]:
    """The truth and ring mask of a frame from its true rim circles (the real-terrain and
    WAC renderers; circles already at their terrain height).

    A crater is in the truth when the centre of its projected ellipse is inside the image and
    its mean radius ``sqrt(a b)`` is at least ``truth_min_radius_px``; rings are drawn for
    ellipses of mean radius at least ``mask_min_radius_px`` (catalog craters only with
    ``mask_source="catalog"``).

    Parameters
    ----------
    craters : lunanet.world.TrueCraters
        Rim circles (MCMF centres, m; radii, m).
    camera, pose : Camera, Pose
    truth_min_radius_px, mask_min_radius_px, mask_source, mask_width_px
        As for :func:`lunanet.render.render_radiance`.
    """
    from lunanet.render.mask import draw_rings

    h, w = camera.height, camera.width
    ell = project_craters(camera, pose, craters.center_m, craters.radius_m)
    with np.errstate(invalid="ignore"):
        mean_r = np.sqrt(ell[:, 2] * ell[:, 3])
        inside = (
            (ell[:, 0] >= -0.5) & (ell[:, 0] <= w - 0.5)
            & (ell[:, 1] >= -0.5) & (ell[:, 1] <= h - 0.5)
        )
        sel = np.isfinite(mean_r) & inside & (mean_r >= truth_min_radius_px)
        ring = np.isfinite(mean_r) & (mean_r >= mask_min_radius_px)
    if mask_source == "catalog":
        ring &= craters.catalog_id >= 0
    truth = FrameTruth(
        ell[sel], craters.catalog_id[sel].copy(), craters.center_m[sel].copy(),
        craters.radius_m[sel].copy(),
    )
    mask = draw_rings((h, w), ell[ring], width_px=int(mask_width_px))
    return truth, mask
