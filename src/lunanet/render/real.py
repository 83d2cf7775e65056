"""Real-terrain frames: an elevation model seen through the camera, with height parallax.

The surface of a :class:`lunanet.world.RealWorld` is ``|p| = R + h(lat, lon)``, ``h`` the DEM
(GLD100: metres above the 1737.4 km sphere), plus seeded detail below what the DEM resolves.
The photometry (lunar-Lambert, cast shadows) and the sensor are those of the synthetic
renderer (:mod:`lunanet.render.frame`); only the surface and the truth differ.

Pipeline::

    draped grid: pixel rays -> sphere R + h_ref (h_ref: the frame's median DEM height)
    -> DEM heights + sub-DEM craters + sub-km roughness at those ground points
    -> normals, lunar-Lambert shading, cast shadows, all on the ground-fixed draped grid
    -> ray/terrain intersection of every camera pixel (height parallax)
    -> warp: each pixel takes the draped-grid value of the ground point its ray hits

Decisions
---------
*Parallax.* A pixel's ray ``o + t d`` meets the terrain where ``|o + t d| = R + H`` with ``H``
the surface height at that point. ``H`` is found per pixel by a safeguarded secant iteration
on ``g(H) = h(x'(H)) - H``, where ``x'(H)`` is the draped-grid position (the point's ground
location, as the sphere ``R + h_ref`` seen by the camera) of the ray's hit on the sphere
``R + H``, computed exactly in the camera frame; it starts with a fixed-point step from
``H = h_ref``. ``g`` is monotonic unless the terrain occludes itself, which needs slopes
steeper than ``90 deg`` minus the view angle (``> 45 deg`` in a 70 deg nadir frame, absent at
the DEM's scale). Iteration stops when the last height step moves no pixel's ground point by
more than 0.005 px (at most 5 steps, median 4 over random frames at 50-300 km; by then the
heights agree with 40 more steps to 3e-4 px, while Copernicus's relief shifts a 50 km frame by
up to 11 px). The surface the iteration meets is the DEM resampled on the draped grid; the
frame's height map (``Radiance.height_m``) is the DEM sampled once, bilinearly, at each
pixel's hit, and the two differ by a few metres (p99 10-20 m on crater walls, from the second
resampling and ``cv2.remap``'s 1/32 px), i.e. under 0.05 px of ground. The parallax margin is
capped at 48 px (enough for 12 km of relief down to ~45 km altitude).

*Why a draped grid.* Heights, detail, normals and shadows are computed on a grid fixed to the
ground (the pixel grid of the sphere ``R + h_ref``) rather than on the parallax-displaced
pixels, so the shadow sweep of :func:`lunanet.render.photometry.cast_shadows` runs along the
ground trace of the sun rays even where kilometres of relief displace the image by pixels, and
the sub-DEM craters can be stamped with the exact rim-plane homographies of
:mod:`lunanet.render.frame`. The surface points keep their true heights, so normals, the
view vector (from the camera to the true point) and the sun-ray heights ``b = P . m`` are those
of the real 3-D surface. The grid is grown on every side by the largest parallax the frame's
relief can cause, and on the sunward side by its longest shadow (relief / tan(elevation), up
to 128 px). The final warp is bicubic for the radiance, bilinear for the other maps.

*DEM resolution.* The DEM is read as a pyramid of block means (level ``L`` averages ``2^L x
2^L`` pixels, the way the 16 and 8 px/deg GLD100 products are made from the 64 px/deg one),
level ``L = floor(log2(gsd / DEM pixel))``, so a coarse frame does not alias DEM detail it
cannot resolve and stays fast; tiles of 128 x 128 are cached per DEM. Heights are bilinear in
the level's pixel-centre grid.

*Sub-DEM detail.* GLD100 at 64 px/deg (474 m) resolves craters poorly below ~5 km, so frames at
150-1000 m/px would look smoother than real images. Added, seeded and world-fixed:
background craters below ``world.subdem_max_diameter_m`` (4 km) from the per-tile generator of
:class:`lunanet.world.World` (same size-frequency law, mare thinning and young-host
superposition), drawn with the synthetic renderer's profiles on top of the DEM relief (not
inheriting it: a small crater does not flatten the DEM slope it sits on); and the roughness
octaves of 250 m to 1 km (the synthetic model's amplitudes), below the DEM's resolution (as in
the synthetic renderer an octave shorter than 2.5 px is not drawn, so above ~73 km altitude
in the default 256 px, 70 deg camera the sub-DEM craters are the only added detail). The
sub-DEM relief is part of the surface the rays intersect, so it has its parallax too. Catalog
craters are never redrawn: they are in the DEM. The Copernican-age catalog craters keep their
bright ejecta halo and rays (albedo only).

*Albedo.* The modelled mare/highland map (:func:`lunanet.world.mare_fraction`, with
low-frequency mottling) is kept. The only real imagery at hand, the WAC morphologic mosaic, is
a high-incidence shaded-relief product at 1.9 km whose brightness is dominated by topographic
shading, not albedo; dividing the shading out through a 474 m DEM would leave mostly DEM
artefacts. Modelled albedo also keeps WAC test regions out of the renderer. Steep slopes of the
rendered surface (DEM plus sub-DEM detail) are brighter
(:func:`lunanet.render.surface.slope_albedo`: immature regolith on slopes): without it the
WAC's brightness, binned by the GLD100 slope towards the sun, rises on sun-facing slopes as a
16 deg sun's would but falls on the far slopes only as a 30 deg sun's would, which no single
sun of a Lambert-like surface does, and the frames lacked the WAC's bright tail (skewness 0.45
against 2.2 over the likeness benchmark's places; ``benchmarks/bench_likeness.py``).

Truth
-----
Catalog craters (unperturbed) whose rim the DEM resolves (diameter >= ``world.truth_min_dem_px``
DEM pixels, i.e. all Head and Povilaitis craters on GLD100), with the rim circle (catalog
centre and radius) placed at the terrain height under it (the mean DEM height of 64 points on
the circle), so its projection has the parallax of where the rim actually lies; and the
sub-DEM craters (``catalog_id = -1``), their rim circle at the DEM height of their centre plus
their rim height. As in the synthetic world a crater is in the truth when the centre of its
ellipse is inside the image and its mean radius >= ``truth_min_radius_px``; the ring mask is
drawn from the same ellipses (``mask_source="catalog"``: catalog rims only).

*Masks follow the catalog rims* (as the paper's did), not the DEM crests, from
``benchmarks/bench_real_geometry.py`` over 240 Head craters of 20-120 km:

* the DEM crest lies at ``r0 / R`` = 1.086 (median; IQR 1.024-1.150) of the catalog radius, but
  the rim the frames *show*, their steepest shading change (azimuthal mean of the radial
  shading gradient), peaks at ``r / R`` = 0.997, as in WAC imagery (0.99-1.01, README): the
  crest sits outside the visible rim edge because of the asymmetric rim profile, so crest
  masks would be ~9 % larger than the edge a detector sees;
* the per-crater centre offset between catalog and DEM crest (median 1.9 km, 10 % of R; 3.5 px
  at 100 km) is mostly rim irregularity (crest-fit rms 9-12 % of R per crater) and has no
  common shift (medians +206 m east, -172 m north, < 0.4 px at 100 km), so a DEM-derived centre
  would trade one noise for another of the same size;
* the matcher and the filter predict catalog ellipses: a detector trained on catalog rims
  measures what they predict, and the catalogs' real errors stay what the filter's catalog
  uncertainty models.

Measured (``python -m benchmarks.bench_real_geometry``; 2-core machine under load): the DEM
crest of 240 craters appears in the frames' height maps within 0.08 px of its projection
through the camera model (registration shift; median 0.009 px), at 50-300 km altitude and
off-centre, where the crest's parallax reaches 21 px; a 256 x 256 frame takes 43 ms of CPU
(median, one thread, DEM reads cached; 43 ms wall; the synthetic world 40 ms on the same poses).

References
----------
Scholten, F. et al. (2012), GLD100: The near-global lunar 100 m raster DTM from LROC WAC stereo
image data, JGR 117, E00H17.
Hartley, R. and Zisserman, A. (2004), Multiple View Geometry, 2nd ed. (ray and plane
projection).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, project_craters, project_points
from lunanet.errors import ConfigError, GeometryError
from lunanet.render import surface as _sf
from lunanet.render.photometry import Sun, sun_vector
from lunanet.render.terrain import REACH, TriplanarSampler, crater_morphometry, noise_texture
from lunanet.world import RealWorld, TrueCraters, mare_fraction

__all__ = ["DemGrid", "TerrainHits", "dem_grid", "render_real_radiance", "terrain_hits"]

_TILE = 128  # DEM pyramid tile side, px of the level
_CACHE_TILES = 1024  # per DEM, all levels (64 KiB each)
_MAX_LEVEL = 6
_BASE_MARGIN_PX = 4
_MAX_PARALLAX_PX = 48
_MAX_SHADOW_MARGIN_PX = 128
_RELIEF_M = 12000.0  # no two points of a frame differ more (the Moon's range is 19.8 km)
_SUBDEM_OCTAVES_M = (250.0, 500.0, 1000.0)
_ITER_MAX = 5
_ITER_TOL_PX = 0.005  # stop when no pixel's ground point moves more
_RIM_POINTS = 64
_OFF = -1.0e5  # map value for rays that miss the Moon (outside any grid)


# ------------------------------------------------------------------------------ DEM access
@dataclass(frozen=True)
class DemGrid:
    """Pixel grid of a DEM: row 0 has its north edge at ``lat_max_deg``, column 0 its west
    edge at ``lon_min_deg``; pixels are ``dlat_deg`` x ``dlon_deg`` (pixel-is-area, centres
    at +0.5 px)."""

    lat_max_deg: float
    lon_min_deg: float
    dlat_deg: float
    dlon_deg: float


def dem_grid(dem, layer: int = 0) -> DemGrid:
    """The :class:`DemGrid` of one grid (layer) of a ``lunanet.render.dem.Dem``.

    Read from a public ``grid`` attribute when the DEM has one (any object with
    ``lat_max_deg``, ``lon_min_deg``, ``dlat_deg``, ``dlon_deg``; layer 0 only), else from
    the layer of :class:`lunanet.render.dem.Dem` (``_layers[layer]``: ``lat_top``,
    ``lon_left``, ``dlat``, ``dlon``; layer 0 is the finest).
    """
    g = getattr(dem, "grid", None)
    if g is not None and layer == 0 and all(
            hasattr(g, n) for n in ("lat_max_deg", "lon_min_deg", "dlat_deg", "dlon_deg")):
        vals = (g.lat_max_deg, g.lon_min_deg, g.dlat_deg, g.dlon_deg)
    else:
        layers = getattr(dem, "_layers", None)
        if not layers:
            raise ConfigError(
                f"cannot tell the pixel grid of {dem!r}: a real-terrain world needs a "
                "lunanet.render.dem.Dem (load_dem or Dem.from_array)"
            )
        if not 0 <= int(layer) < len(layers):
            raise ConfigError(f"DEM layer {layer} does not exist; the DEM has layers "
                              f"0..{len(layers) - 1}")
        lay = layers[int(layer)]
        vals = (lay.lat_top, lay.lon_left, lay.dlat, lay.dlon)
    vals = tuple(float(v) for v in vals)
    if not (np.all(np.isfinite(vals)) and vals[2] > 0 and vals[3] > 0):
        raise ConfigError(f"bad DEM grid {vals} (lat_max, lon_min, dlat, dlon); steps must be > 0")
    return DemGrid(*vals)


class _Pyramid:
    """Block-mean pyramid of a DEM on one of its grids, in cached tiles.

    Level 0 is read through ``dem.heights_m`` at the grid's pixel centres, so it holds the
    DEM's own values: on the finest grid (layer 0) the whole joined DEM (finer blocks,
    blended at their edges, and the coarser surface around them); on a coarser grid
    (``layer > 0``) the DEM as seen at that grid's resolution (``min_pixel_deg``: the finer
    layers only where no layer that coarse has a value).
    """

    def __init__(self, dem, layer: int = 0) -> None:
        self.dem = dem
        self.layer = int(layer)
        self.grid = dem_grid(dem, self.layer)
        self.tiles: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    @property
    def pixel_m(self) -> float:
        """North-south pixel of the grid (level 0), m."""
        return float(np.radians(self.grid.dlat_deg) * moon.RADIUS_M)

    def tile(self, level: int, ti: int, tj: int) -> np.ndarray:
        key = (level, ti, tj)
        with self._lock:
            hit = self.tiles.get(key)
            if hit is not None:
                self.tiles.move_to_end(key)
                return hit
        if level == 0:
            g = self.grid
            rows = ti * _TILE + np.arange(_TILE)
            cols = tj * _TILE + np.arange(_TILE)
            lat = g.lat_max_deg - (rows + 0.5) * g.dlat_deg
            lon = g.lon_min_deg + (cols + 0.5) * g.dlon_deg
            lon = (lon + 180.0) % 360.0 - 180.0
            out = np.full((_TILE, _TILE), np.nan, dtype=np.float32)
            ok = np.abs(lat) <= 90.0
            if np.any(ok):
                la, lo = np.meshgrid(lat[ok], lon, indexing="ij")
                if self.layer == 0:
                    hh = self.dem.heights_m(la, lo)
                else:
                    hh = self.dem.heights_m(la, lo, min_pixel_deg=g.dlat_deg)
                out[ok] = np.asarray(hh, dtype=np.float32)
        else:
            four = np.block([
                [self.tile(level - 1, 2 * ti, 2 * tj), self.tile(level - 1, 2 * ti, 2 * tj + 1)],
                [self.tile(level - 1, 2 * ti + 1, 2 * tj),
                 self.tile(level - 1, 2 * ti + 1, 2 * tj + 1)],
            ])
            out = four.reshape(_TILE, 2, _TILE, 2).mean(axis=(1, 3), dtype=np.float32)
        out.setflags(write=False)
        with self._lock:
            self.tiles[key] = out
            while len(self.tiles) > _CACHE_TILES:
                self.tiles.popitem(last=False)
        return out

    def patch(self, level: int, r0: int, r1: int, c0: int, c1: int, lon_ref: float) -> _Patch:
        """Level-``level`` rows ``[r0, r1]`` and columns ``[c0, c1]`` (inclusive), tile-aligned."""
        ti0, ti1 = r0 // _TILE, r1 // _TILE
        tj0, tj1 = c0 // _TILE, c1 // _TILE
        data = np.empty(((ti1 - ti0 + 1) * _TILE, (tj1 - tj0 + 1) * _TILE), dtype=np.float32)
        for a, ti in enumerate(range(ti0, ti1 + 1)):
            for b, tj in enumerate(range(tj0, tj1 + 1)):
                data[a * _TILE:(a + 1) * _TILE, b * _TILE:(b + 1) * _TILE] = self.tile(
                    level, ti, tj
                )
        return _Patch(level, data, ti0 * _TILE, tj0 * _TILE, self.grid, lon_ref)


@dataclass(frozen=True, eq=False)
class _Patch:
    level: int
    data: np.ndarray
    row0: int
    col0: int
    grid: DemGrid
    lon_ref: float

    def indices(self, lat_deg, lon_deg):
        """Fractional (row, col) in ``data`` of points (longitudes unwrapped near lon_ref)."""
        f = 1 << self.level
        g = self.grid
        dlon = np.asarray(lon_deg, dtype=float) - self.lon_ref
        if dlon.size and np.abs(dlon).max() > 180.0:
            dlon = (dlon + 180.0) % 360.0 - 180.0
        col = dlon * (1.0 / (g.dlon_deg * f))
        col += (self.lon_ref - g.lon_min_deg) / (g.dlon_deg * f) - 0.5 - self.col0
        row = np.asarray(lat_deg, dtype=float) * (-1.0 / (g.dlat_deg * f))
        row += g.lat_max_deg / (g.dlat_deg * f) - 0.5 - self.row0
        return row, col

    def sample(self, lat_deg, lon_deg) -> np.ndarray:
        """Bilinear heights (m, float32), NaN outside the DEM or the patch."""
        row, col = self.indices(lat_deg, lon_deg)
        shape = np.shape(row)
        n = int(np.prod(shape))
        if len(shape) == 2 and max(shape) < 32000:
            mx = np.ascontiguousarray(col, dtype=np.float32)
            my = np.ascontiguousarray(row, dtype=np.float32)
        else:  # cv2.remap wants a 2-D map with sides < 2^15
            cols = 1024 if n > 1024 else max(n, 1)
            rows = -(-max(n, 1) // cols)
            mx = np.full(rows * cols, _OFF, dtype=np.float32)
            my = np.full(rows * cols, _OFF, dtype=np.float32)
            mx[:n] = np.ravel(col)
            my[:n] = np.ravel(row)
            mx, my = mx.reshape(rows, cols), my.reshape(rows, cols)
        out = cv2.remap(
            self.data, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
            borderValue=float("nan"),
        )
        return out.ravel()[:n].reshape(shape)


_PYRAMIDS: OrderedDict[int, tuple[object, dict[int, _Pyramid]]] = OrderedDict()


_PYRAMIDS_LOCK = threading.Lock()


def _pyramid(dem, layer: int = 0) -> _Pyramid:
    """The (cached) tile pyramid of a DEM on its grid ``layer`` (0: the finest); the last four
    DEMs keep theirs."""
    with _PYRAMIDS_LOCK:
        hit = _PYRAMIDS.get(id(dem))
        if hit is not None and hit[0] is dem:
            _PYRAMIDS.move_to_end(id(dem))
            per = hit[1]
        else:
            per = {}
            _PYRAMIDS[id(dem)] = (dem, per)
            while len(_PYRAMIDS) > 4:
                _PYRAMIDS.popitem(last=False)
        pyr = per.get(int(layer))
        if pyr is None:
            pyr = per[int(layer)] = _Pyramid(dem, layer)
        return pyr


def _frame_layer(dem, gsd: float, lat: np.ndarray, lon: np.ndarray) -> int:
    """The DEM grid (layer index) a frame's pyramid is built on.

    ``lat``, ``lon`` (deg, longitudes unwrapped around the frame) outline the ground the
    frame can see. The finest layer with a file in their bounding box, unless a coarser layer
    has pixels no larger than the frame's (``gsd``, m) and covers every point: then the
    coarsest such layer. Its pyramid then starts at the level the finer grid would have used
    anyway (the GLD100 products are block means of one another: 4 x 4 of the 256 px/deg
    blocks is the 64 px/deg product), and a frame that sees no finer block reads the coarse
    grid alone, exactly as when the folder held nothing else.
    """
    layers = dem.layers() if callable(getattr(dem, "layers", None)) else None
    if not layers or len(layers) == 1 or lat.size == 0:
        return 0
    pad = 2.0 * layers[0]["dlat_deg"]
    touched = dem.layers_in_box(float(lat.min()) - pad, float(lat.max()) + pad,
                                float(lon.min()) - pad, float(lon.max()) + pad)
    if not touched:
        return 0
    finest = touched[0]
    for j in range(len(layers) - 1, finest, -1):
        if layers[j]["pixel_m"] <= gsd * (1 + 1e-6) and bool(np.all(dem.covers(lat, lon,
                                                                                layer=j))):
            return j
    return finest


def _latlon_deg(unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat = np.degrees(np.arcsin(np.clip(unit[..., 2], -1.0, 1.0)))
    lon = np.degrees(np.arctan2(unit[..., 1], unit[..., 0]))
    return lat, lon


# ---------------------------------------------------------------------------- geometry
@dataclass(frozen=True, eq=False)
class _Geometry:
    """Everything about a frame's draped grid that does not depend on the world's detail."""

    origin: np.ndarray
    g_unit: np.ndarray  # image centre direction (on the sphere R)
    h_ref: float
    rho: float  # R + h_ref
    gsd: float
    margins: tuple[int, int, int, int]  # mx0, mx1, my0, my1
    rays_cam: np.ndarray  # (hx, wx, 3) camera-frame unit rays of the draped grid
    rays32: np.ndarray  # (hx, wx, 3) float32 MCMF unit rays of the draped grid
    xs: np.ndarray
    ys: np.ndarray
    rel: np.ndarray  # float32, draped points minus g_unit * rho, m
    hit: np.ndarray
    unit: np.ndarray  # float32 unit vectors of the draped points
    h_dem: np.ndarray  # float32 DEM heights on the draped grid
    h_lo: float
    h_hi: float
    parallax_px_per_m: float  # largest image shift per metre of height (border, at the extremes)
    patch: _Patch
    sun_s: np.ndarray | None
    phi: float
    el: float

    @property
    def crop(self) -> tuple[slice, slice]:
        """The camera's own pixels in the draped grid."""
        mx0, mx1, my0, my1 = self.margins
        hx, wx = self.hit.shape
        return slice(my0, hx - my1), slice(mx0, wx - mx1)


@lru_cache(maxsize=64)
def _cam_rays32(camera: Camera, mx0: int, mx1: int, my0: int, my1: int):
    """float32 camera-frame rays of the grown grid, and the x, y, z components of the camera
    pixels' rays (contiguous), for :func:`_intersect`."""
    rays, _, _ = _sf.grid_rays(camera, mx0, mx1, my0, my1)
    r32 = rays.astype(np.float32)
    crop = r32[my0:my0 + camera.height, mx0:mx0 + camera.width]
    parts = tuple(np.ascontiguousarray(crop[..., k]) for k in range(3))
    for a in (r32, *parts):
        a.setflags(write=False)
    return r32, parts


def _ray_sphere32(origin: np.ndarray, rays: np.ndarray, radius: float, ref: np.ndarray):
    """Hits of float32 unit rays ``(..., 3)`` from ``origin`` on a sphere, relative to ``ref``.

    Float32 is enough with the cancellation-free root ``t = c / (s - b)`` (``b = d . o``,
    ``c = |o|^2 - r^2``, ``s = sqrt(b^2 - c)``): about 0.01 m at 100 km. Misses get their
    closest approach and ``hit = False``.
    """
    f32 = np.float32
    b = rays @ origin.astype(f32)
    c = float(origin @ origin) - radius * radius
    disc = b * b - f32(c)
    hit = (disc > 0) & (b < 0)
    s = np.sqrt(np.maximum(disc, f32(0.0)))
    den = s - b
    t = np.where(hit, f32(c) / np.where(hit, den, f32(1.0)), -b)
    rel = rays * t[..., None]
    rel += (origin - ref).astype(f32)
    return rel, hit


def _sun_image_direction(camera, pose, g_pt, s, dist) -> float:
    """Direction towards the sun in the image at the ground point ``g_pt`` (rad, from +x
    towards +y), as in :func:`lunanet.render.render_radiance`."""
    s_h = s - (s @ (g_pt / np.linalg.norm(g_pt))) * g_pt / np.linalg.norm(g_pt)
    if np.linalg.norm(s_h) <= 1e-9:
        return 0.0
    s_h = s_h / np.linalg.norm(s_h)
    xy, _ = project_points(camera, pose, np.stack([g_pt, g_pt + 0.01 * dist * s_h]))
    d = xy[1] - xy[0]
    return float(np.arctan2(d[1], d[0])) if np.all(np.isfinite(d)) else 0.0


def _draped_coords(o_cam: np.ndarray, d_cam: np.ndarray, b: np.ndarray, oo: float,
                   height, rho_ref: float, camera: Camera):
    """Draped-grid position of each ray's hit on the sphere ``R + height`` (exact).

    In the camera frame the hit is ``T = o + t d``; its ground point on the draped sphere is
    ``D = T rho_ref / |T|``, whose camera coordinates are ``(k - 1) o + t k d`` with
    ``k = rho_ref / (R + height)``. Rays that miss give NaN.
    """
    rho_h = moon.RADIUS_M + height
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(b * b - (oo - rho_h * rho_h))
    k = rho_ref / rho_h
    km1 = k - 1.0
    tk = t * k
    px = km1 * o_cam[0] + tk * d_cam[..., 0]
    py = km1 * o_cam[1] + tk * d_cam[..., 1]
    pz = km1 * o_cam[2] + tk * d_cam[..., 2]
    f = camera.focal_px
    with np.errstate(invalid="ignore", divide="ignore"):
        return f * px / pz + camera.cx, f * py / pz + camera.cy, t


def _geometry(pose: Pose, camera: Camera, sun: Sun | None, dem) -> _Geometry:
    """The frame's DEM patch, reference height, margins and draped grid (see the module
    docstring); ``sun=None``: no shadow margin (:func:`terrain_hits`)."""
    origin = pose.position
    dist = float(np.linalg.norm(origin))
    nadir_u = origin / dist
    r_m = moon.RADIUS_M
    g, g_hit = moon.ray_sphere(origin, pose.R[2][None], r_m)
    g_unit = g[0] / np.linalg.norm(g[0]) if g_hit[0] else nadir_u
    g_pt = g_unit * r_m
    gsd = float(np.linalg.norm(g_pt - origin)) / camera.focal_px
    if sun is not None:
        s = sun_vector(sun, g_unit)
        el = float(np.radians(sun.elevation_deg))
        phi = _sun_image_direction(camera, pose, g_pt, s, dist)
    else:
        s, el, phi = None, np.pi / 2, 0.0
    shadows = s is not None and el < np.radians(89.9)
    cph, sph = np.cos(phi), np.sin(phi)

    w, h = camera.width, camera.height
    o_cam = pose.R @ origin
    oo = float(o_cam @ o_cam)
    ex, ey = np.linspace(0.0, w - 1.0, 17), np.linspace(0.0, h - 1.0, 17)
    zero, one = np.zeros(17), np.ones(17)
    border = np.concatenate([
        np.stack([ex, zero], -1), np.stack([ex, one * (h - 1)], -1),
        np.stack([zero, ey], -1), np.stack([one * (w - 1), ey], -1),
    ])
    d_border = camera.pixel_rays(border)
    b_border = d_border @ o_cam

    def parallax(heights, rho_ref):
        """Largest image shift (px) at the border for terrain at ``heights`` (m)."""
        out = 0.0
        for hh in heights:
            xq, yq, _ = _draped_coords(o_cam, d_border, b_border, oo, hh, rho_ref, camera)
            dd = np.hypot(xq - border[:, 0], yq - border[:, 1])
            if np.any(np.isfinite(dd)):
                out = max(out, float(np.nanmax(dd)))
        return out

    # The DEM patch over the widest grid this frame can need: lunar relief stays within
    # +-_RELIEF_M of any reference, so that bounds the parallax and the shadows.
    par_cap = min(_MAX_PARALLAX_PX, int(np.ceil(parallax((-_RELIEF_M, _RELIEF_M), r_m))) + 2)
    sh_cap = 0 if not shadows else int(np.ceil(min(
        _MAX_SHADOW_MARGIN_PX, _RELIEF_M / (np.tan(el) * gsd)
    )))
    grow = _BASE_MARGIN_PX + par_cap
    ex0 = grow + int(np.ceil(sh_cap * max(0.0, -cph)))
    ex1 = grow + int(np.ceil(sh_cap * max(0.0, cph)))
    ey0 = grow + int(np.ceil(sh_cap * max(0.0, -sph)))
    ey1 = grow + int(np.ceil(sh_cap * max(0.0, sph)))
    bx = np.concatenate([np.linspace(-ex0, w - 1 + ex1, 33), np.full(33, -ex0),
                         np.full(33, w - 1 + ex1), np.linspace(-ex0, w - 1 + ex1, 33)])
    by = np.concatenate([np.full(33, -ey0), np.linspace(-ey0, h - 1 + ey1, 33),
                         np.linspace(-ey0, h - 1 + ey1, 33), np.full(33, h - 1 + ey1)])
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 17))
    probe = np.concatenate([np.stack([bx, by], -1), np.stack([gx.ravel(), gy.ravel()], -1)])
    pr = camera.pixel_rays(probe) @ pose.R
    pts, phit = moon.ray_sphere(origin, pr, r_m)
    if not np.all(phit):
        # Probes past the limb of the sphere R (oblique frames): the ground at the limb in
        # their direction joins the patch, which then holds all the ground the frame can see
        # up to the highest terrain (nadir: every probe hits R, nothing changes).
        # A missing probe's closest approach to the centre is the limb in its direction.
        lim_r = np.linalg.norm(pts, axis=-1)
        limb = ~phit & (lim_r < r_m + _RELIEF_M)
        # Near the limb a ray meets lower ground farther away: the probes' hits on the spheres
        # of the highest and the lowest terrain join the patch too.
        beyond = []
        for r_s in (r_m + _RELIEF_M, r_m - _RELIEF_M):
            q, q_hit = moon.ray_sphere(origin, pr, r_s)
            beyond.append(q[q_hit] * (r_m / r_s))
        # ... and, for the probes that graze or miss the lowest sphere, their tangent points.
        tang = q[~q_hit]
        beyond.append(tang * (r_m / np.linalg.norm(tang, axis=-1, keepdims=True)))
        beyond = np.concatenate(beyond)
        pts[limb] = pts[limb] * (r_m / lim_r[limb, None])
        phit = phit | limb
    else:
        beyond = np.empty((0, 3))
    inner = phit[len(bx):]
    if not np.any(inner):
        raise GeometryError("the camera does not see the Moon: no pixel ray meets the surface")
    lon_ref = float(np.degrees(np.arctan2(g_unit[1], g_unit[0])))
    # The grid: the finest DEM layer the frame may see, or a coarser one as fine as the frame.
    p_lat, p_lon = _latlon_deg(pts[phit] / r_m)
    layer = _frame_layer(dem, gsd, p_lat, lon_ref + (p_lon - lon_ref + 180.0) % 360.0 - 180.0)
    pyr = _pyramid(dem, layer)
    pix = float(dem.pixel_m) if layer == 0 else pyr.pixel_m
    if not (np.isfinite(pix) and pix > 0):
        raise ConfigError(f"the DEM pixel size must be > 0 m; got {pix}")
    level = int(np.clip(np.floor(np.log2(max(gsd / pix, 1.0))), 0, _MAX_LEVEL))
    grid = pyr.grid
    f_lev = 1 << level

    def patch_rc(points):
        la, lo = _latlon_deg(points / r_m)
        lo_u = lon_ref + (lo - lon_ref + 180.0) % 360.0 - 180.0
        return ((grid.lat_max_deg - la) / (grid.dlat_deg * f_lev) - 0.5,
                (lo_u - grid.lon_min_deg) / (grid.dlon_deg * f_lev) - 0.5)

    rows, cols = patch_rc(np.concatenate([pts[phit], beyond]))
    patch = pyr.patch(
        level, int(np.floor(rows.min())) - 2, int(np.ceil(rows.max())) + 2,
        int(np.floor(cols.min())) - 2, int(np.ceil(cols.max())) + 2, lon_ref,
    )
    foot = pts[len(bx):][inner]
    h_in = patch.sample(*_latlon_deg(foot / r_m))
    if not np.any(np.isfinite(h_in)):
        lat_c, lon_c = _latlon_deg(g_unit)
        raise GeometryError(
            f"the DEM does not cover this frame (image centre at {float(lat_c):.3f} N, "
            f"{float(lon_c):.3f} E); DEM bounds {_bounds_text(dem)}"
        )
    h_ref = float(np.round(np.nanmedian(h_in)))
    # Relief of the footprint, grown by the parallax cap (what the border pixels may see), and
    # the highest terrain anywhere in the patch (what may shade the frame from the sunward side).
    fr, fc = patch_rc(foot)
    pad = (par_cap + 2) * gsd / (pix * f_lev) + 2
    r0 = int(np.clip(np.floor(fr.min() - pad) - patch.row0, 0, patch.data.shape[0] - 1))
    r1 = int(np.clip(np.ceil(fr.max() + pad) - patch.row0, r0 + 1, patch.data.shape[0]))
    c0 = int(np.clip(np.floor(fc.min() - pad) - patch.col0, 0, patch.data.shape[1] - 1))
    c1 = int(np.clip(np.ceil(fc.max() + pad) - patch.col0, c0 + 1, patch.data.shape[1]))
    block = patch.data[r0:r1, c0:c1]
    finite = bool(np.isfinite(block).any())
    h_lo = min(float(np.nanmin(block)), h_ref) if finite else h_ref
    h_hi = max(float(np.nanmax(block)), h_ref) if finite else h_ref
    h_top = float(np.nanmax(patch.data)) if np.isfinite(patch.data).any() else h_hi
    rho = r_m + h_ref

    # Margins: the largest parallax of the footprint's relief at the image border, and the
    # longest shadow the patch's relief can cast into it.
    par = parallax((h_lo - 50.0, h_hi + 50.0), rho)
    par_rate = par / max(h_ref - h_lo + 50.0, h_hi + 50.0 - h_ref)
    par_px = int(min(np.ceil(par) + 2, par_cap))
    shadow_px = 0.0 if not shadows else min(
        float(sh_cap), (max(h_top, h_hi) - h_lo) / (np.tan(el) * gsd)
    )
    base = _BASE_MARGIN_PX + par_px
    mx0 = base + int(np.ceil(shadow_px * max(0.0, -cph)))
    mx1 = base + int(np.ceil(shadow_px * max(0.0, cph)))
    my0 = base + int(np.ceil(shadow_px * max(0.0, -sph)))
    my1 = base + int(np.ceil(shadow_px * max(0.0, sph)))

    # The draped grid: rays on the sphere R + h_ref, DEM heights at those ground points.
    rays_cam, xs, ys = _sf.grid_rays(camera, mx0, mx1, my0, my1)
    rays32 = _cam_rays32(camera, mx0, mx1, my0, my1)[0] @ pose.R.astype(np.float32)
    g_ref = g_unit * rho
    rel, hit = _ray_sphere32(origin, rays32, rho, g_ref)
    unit = (rel + g_ref.astype(np.float32)) * np.float32(1.0 / rho)
    row, col = patch.indices(*_latlon_deg(unit))
    h_dem = cv2.remap(
        patch.data, col.astype(np.float32), row.astype(np.float32), cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"),
    )
    sl = (slice(my0, my0 + h), slice(mx0, mx0 + w))
    bad = ~np.isfinite(h_dem[sl]) & hit[sl]
    if np.any(bad):
        iy, ix = np.nonzero(bad)
        lat_all, lon_all = _latlon_deg(unit[sl][iy, ix])
        inside = np.asarray(dem.covers(lat_all, lon_all), dtype=bool) if callable(
            getattr(dem, "covers", None)) else np.zeros(len(iy), dtype=bool)
        if inside.any():  # within the files' bounds: holes (nodata), not missing ground
            k = int(np.flatnonzero(inside)[len(np.flatnonzero(inside)) // 2])
            raise GeometryError(
                f"the DEM has no height at {int(inside.sum())} of the {w * h} pixels of this "
                f"frame, inside its bounds (nodata holes, e.g. {float(lat_all[k]):.3f} N, "
                f"{float(lon_all[k]):.3f} E): fill the holes (e.g. gdal_fillnodata.py) or use "
                "a DEM with heights there"
            )
        k = len(iy) // 2
        lat_b, lon_b = float(lat_all[k]), float(lon_all[k])
        raise GeometryError(
            f"the DEM does not cover this frame: {int(bad.sum())} of {w * h} pixels see ground "
            f"outside it (e.g. {float(lat_b):.3f} N, {float(lon_b):.3f} E); DEM bounds "
            f"{_bounds_text(dem)}"
        )
    h_dem = np.where(np.isfinite(h_dem) & hit, h_dem, np.float32(h_ref)).astype(np.float32)
    return _Geometry(
        origin=origin, g_unit=g_unit, h_ref=h_ref, rho=rho, gsd=gsd,
        margins=(mx0, mx1, my0, my1), rays_cam=rays_cam, rays32=rays32, xs=xs, ys=ys,
        rel=rel, hit=hit, unit=unit, h_dem=h_dem, h_lo=h_lo, h_hi=h_hi,
        parallax_px_per_m=1.05 * par_rate + 1e-6,
        patch=patch, sun_s=s, phi=phi, el=el,
    )


def _bounds_text(dem) -> str:
    """The DEM's ``bounds_deg()`` as text: ``[lat_min, lat_max, lon_min, lon_max]`` per file."""
    try:
        b = np.asarray(dem.bounds_deg(), dtype=float).reshape(-1, 4)
    except (AttributeError, TypeError, ValueError):
        return "(unknown)"
    return "; ".join(f"lat {r[0]:g}..{r[1]:g}, lon {r[2]:g}..{r[3]:g}" for r in b)


def _intersect(geo: _Geometry, pose: Pose, camera: Camera, h_surf: np.ndarray):
    """Ray/terrain intersection of every camera pixel against the draped height field.

    With ``H' = H - h_ref`` and ``t0`` the ray length to the draped sphere ``rho = R + h_ref``,
    the ray meets the sphere ``R + H`` at ``t = t0 - H' (2 rho + H') / (s0 + s)``, ``s0, s``
    the square roots of the discriminants (a cancellation-free form, float32 is ample), and
    the ground point of that hit has draped-grid coordinates ``f (t d - e o) / (t d - e o)_z``
    (``e = H' / rho``, camera frame; see :func:`_draped_coords`).

    Returns the draped-grid coordinates ``(mx, my)`` (float32, grown-grid pixels) of the
    ground point each pixel sees, its surface height (m), the ray length (m; NaN: no hit) and
    the last height step (m, the convergence residual).
    """
    mx0, _, my0, _ = geo.margins
    sl = geo.crop
    d_cam = geo.rays_cam[sl]
    o_cam = pose.R @ geo.origin
    rho = geo.rho
    b = d_cam @ o_cam  # float64: the discriminant below cancels
    disc0 = b * b - (float(o_cam @ o_cam) - rho * rho)
    miss = ~(disc0 > 0) | (b >= 0)
    s0 = np.sqrt(np.maximum(disc0, 0.0))
    t0 = (-b - s0).astype(np.float32)
    disc0 = disc0.astype(np.float32)
    s0 = s0.astype(np.float32)
    d0, d1, d2 = _cam_rays32(camera, *geo.margins)[1]
    f32 = np.float32
    o0, o1, o2 = (f32(v / rho) for v in o_cam)  # e o = H' (o / rho)
    two_rho = f32(2.0 * rho)
    fx, cx, cy = f32(camera.focal_px), f32(camera.cx + mx0), f32(camera.cy + my0)
    hs = np.ascontiguousarray(h_surf, dtype=np.float32)
    h_ref = f32(geo.h_ref)
    lo, hi = f32(geo.h_lo - 3000.0 - geo.h_ref), f32(geo.h_hi + 3000.0 - geo.h_ref)

    def surface(hp):
        disc = hp * (two_rho + hp)
        ss = np.sqrt(np.maximum(disc + disc0, f32(0.0)))
        with np.errstate(invalid="ignore", divide="ignore"):  # sky pixels of oblique frames
            t = t0 - disc / (s0 + ss)
            nz = t * d2 - hp * o2
            rz = fx / nz
            mx = (t * d0 - hp * o0) * rz + cx
            my = (t * d1 - hp * o1) * rz + cy
        mx[miss] = _OFF
        my[miss] = _OFF
        return cv2.remap(hs, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), \
            mx, my, t

    # Start: a fixed-point step from H = h_ref (whose draped point is the pixel itself).
    hp0 = np.zeros(t0.shape, dtype=np.float32)
    g0 = hs[sl] - h_ref
    hp1 = np.clip(g0, lo, hi)
    step = np.abs(hp1)
    for _ in range(_ITER_MAX):
        sh, _, _, _ = surface(hp1)
        g1 = sh - h_ref - hp1
        dh = hp1 - hp0
        big = np.abs(dh) > f32(1e-3)
        slope = np.full(dh.shape, f32(-1.0))
        np.divide(g1 - g0, dh, out=slope, where=big)
        np.clip(slope, f32(-10.0), f32(-0.1), out=slope)
        hp2 = np.clip(hp1 - g1 / slope, lo, hi)
        step = np.abs(hp2 - hp1)
        hp0, g0, hp1 = hp1, g1, hp2
        if float(step[~miss].max(initial=0.0)) * geo.parallax_px_per_m < _ITER_TOL_PX:
            break
    sh, mx, my, t = surface(hp1)
    t = np.where(miss, np.nan, t)
    return mx, my, sh, t, np.where(miss, np.nan, step)


def _hit_dem_heights(geo: _Geometry, t: np.ndarray) -> np.ndarray:
    """DEM height (m, float32) at each camera pixel's hit ``o + t d``, sampled once from the
    DEM (the iteration's surface is the DEM resampled on the draped grid, which smooths it
    slightly; the frame's height map is the DEM itself). NaN where ``t`` is NaN."""
    f32 = np.float32
    g_ref = (geo.g_unit * geo.rho).astype(f32)
    rel = geo.rays32[geo.crop] * np.nan_to_num(t, nan=0.0).astype(f32)[..., None]
    rel += (geo.origin - geo.g_unit * geo.rho).astype(f32)
    rel += g_ref
    out = geo.patch.sample(*_latlon_deg(rel / np.linalg.norm(rel, axis=-1, keepdims=True)))
    out[~np.isfinite(t)] = np.nan
    return out


# ----------------------------------------------------------------------- world's detail
def _lifted(craters: TrueCraters, height_m) -> TrueCraters:
    """The craters with their rim-circle centres moved radially to ``R + height_m``."""
    c = craters.center_m
    scale = (moon.RADIUS_M + np.asarray(height_m, dtype=float)) / np.linalg.norm(c, axis=1)
    return TrueCraters(
        c * scale[:, None] if len(c) else c.copy(), craters.radius_m, craters.catalog_id,
        craters.freshness, craters.uid,
    )


def _add_halos(imm, craters: TrueCraters, camera, pose, xs, ys) -> None:
    """Bright immature ejecta of fresh catalog craters (the synthetic renderer's halo,
    ``0.8 ((f - 0.6) / 0.4)^2 min(1, r^-2)`` out to ``REACH`` rim radii), albedo only."""
    if len(craters) == 0:
        return
    boost = 0.8 * np.clip((craters.freshness - 0.6) / 0.4, 0.0, 1.0) ** 2
    hinv, ok = _sf.crater_homographies(craters, camera, pose)
    ell = project_craters(camera, pose, craters.center_m, craters.radius_m * REACH)
    hx, wx = imm.shape
    for k in range(len(craters)):
        if not ok[k] or boost[k] <= 0:
            continue
        box = _sf.crater_window(ell[k], xs, ys, wx, hx)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        u, v, _ = _sf.plane_coords(
            hinv[k], xs[x0], ys[y0], np.arange(x1 - x0, dtype=np.float32)[None, :],
            np.arange(y1 - y0, dtype=np.float32)[:, None], craters.radius_m[k],
        )
        r2 = u * u + v * v
        halo = np.float32(boost[k]) * np.minimum(1.0, 1.0 / np.maximum(r2, 1e-6)) * (
            r2 < REACH * REACH
        )
        np.maximum(imm[y0:y1, x0:x1], halo.astype(np.float32), out=imm[y0:y1, x0:x1])


def _subdem_roughness(tri, mare, gsd, shape):
    return _sf.roughness_relief(tri, mare, gsd, shape, octaves_m=_SUBDEM_OCTAVES_M)


def _rim_heights(dem, craters: TrueCraters, fallback: float) -> np.ndarray:
    """Mean DEM height (m) of ``_RIM_POINTS`` points on each crater's rim circle."""
    n = len(craters)
    if n == 0:
        return np.empty(0)
    c = craters.center_m
    up = c / np.linalg.norm(c, axis=1, keepdims=True)
    east, north = moon.tangent_axes(up)
    t = np.linspace(0.0, 2 * np.pi, _RIM_POINTS, endpoint=False)
    q = (craters.radius_m / moon.RADIUS_M)[:, None, None] * (
        np.cos(t)[None, :, None] * east[:, None, :] + np.sin(t)[None, :, None] * north[:, None, :]
    )
    p = up[:, None, :] + q
    lat, lon = _latlon_deg(p / np.linalg.norm(p, axis=-1, keepdims=True))
    hh = np.asarray(dem.heights_m(lat, lon), dtype=float)
    with np.errstate(invalid="ignore"):
        cnt = np.isfinite(hh).sum(axis=1)
        mean = np.where(cnt > 0, np.nansum(hh, axis=1) / np.maximum(cnt, 1), fallback)
    return mean


def _centre_heights(dem, craters: TrueCraters, fallback: float) -> np.ndarray:
    if len(craters) == 0:
        return np.empty(0)
    lat, lon = _latlon_deg(craters.center_m / np.linalg.norm(craters.center_m, axis=1)[:, None])
    hh = np.asarray(dem.heights_m(lat, lon), dtype=float)
    return np.where(np.isfinite(hh), hh, fallback)


# ---------------------------------------------------------------------------- rendering
def render_real_radiance(
    pose: Pose,
    camera: Camera,
    sun: Sun,
    *,
    world: RealWorld,
    seed: int = 0,
    mask_width_px: int = 1,
    mask_min_radius_px: float = 2.0,
    mask_source: str = "all",
    truth_min_radius_px: float = _sf.TRUTH_MIN_RADIUS_PX,
    stray_light: float = 0.01,
    roughness: float = 1.0,
) -> _sf.Radiance:
    """Render the radiance of a real-terrain frame, with its truth and ring mask.

    Same options and result as :func:`lunanet.render.render_radiance` (which calls this for a
    real world); see the module docstring for the surface, parallax and truth.

    Parameters
    ----------
    pose : Pose
        Camera position (MCMF, m) and attitude.
    camera : Camera
    sun : Sun
        Sun elevation and azimuth at the image centre.
    world : RealWorld
        The real world (DEM, catalog, sub-DEM crater settings).
    seed, mask_width_px, mask_min_radius_px, mask_source, truth_min_radius_px, stray_light
        As for :func:`lunanet.render.render_radiance`.
    roughness : float
        Scale of the sub-DEM roughness (1 nominal, 0 none: DEM and sub-DEM craters only).

    Returns
    -------
    Radiance
        ``height_m`` is the height (m above the 1737.4 km sphere) of the surface point each
        pixel sees (DEM plus sub-DEM detail); ``truth.center_m`` are the rim-circle centres at
        their terrain height, so ``project_craters(camera, pose, truth.center_m,
        truth.radius_m)`` gives ``truth.ellipses``.

    Raises
    ------
    GeometryError
        The DEM does not cover the ground the frame sees (the message gives a place and the
        DEM's bounds), or the camera does not see the Moon.
    ConfigError
        Bad options, or ``world`` is not a real world.
    """
    _sf.validate_view(pose, camera, sun, mask_width_px, mask_min_radius_px, mask_source)
    _sf.check_render_options(stray_light, roughness, truth_min_radius_px, seed)
    if getattr(world, "kind", None) != "real":
        raise ConfigError(
            f"render_real_radiance needs a real-terrain world (lunanet.world.RealWorld); got "
            f"{type(world).__name__}"
        )
    dem = world.dem
    geo = _geometry(pose, camera, sun, dem)
    r_m = moon.RADIUS_M
    rho = geo.rho
    shape = geo.hit.shape
    hit = geo.hit
    mx0, mx1, my0, my1 = geo.margins
    origin = geo.origin
    nadir_u = origin / np.linalg.norm(origin)
    unit32 = geo.unit

    # Craters in view: catalog (truth only, they are in the DEM) and sub-DEM background.
    # The footprint's widest angle from nadir is on its border (the grid is convex).
    edge = np.concatenate([geo.unit[0], geo.unit[-1], geo.unit[:, 0], geo.unit[:, -1]])
    edge_hit = np.concatenate([hit[0], hit[-1], hit[:, 0], hit[:, -1]])
    if np.all(edge_hit):
        cos_off = edge @ nadir_u.astype(np.float32)
    else:
        cos_off = geo.unit[hit] @ nadir_u if np.any(hit) else np.ones(1)
    half = float(np.arccos(np.clip(float(cos_off.min()), -1.0, 1.0))) + 1e-6
    craters = world.craters_in_cone(
        nadir_u, half, min_radius_m=_sf.MIN_RENDER_RADIUS_PX * geo.gsd, reach=REACH
    )
    facing = np.einsum("ij,ij->i", origin - craters.center_m, craters.center_m) > 0
    craters = craters.subset(facing)
    # In the DEM: catalog craters it resolves (truth only). Drawn from a profile: background
    # craters and map craters below the DEM's resolution (the dense map's 1-4.7 km craters).
    is_cat = world.in_dem(craters)
    cat = craters.subset(is_cat)
    bg = craters.subset(~is_cat)

    # Sub-DEM detail and albedo on the draped grid (texture coordinates on the fixed sphere R,
    # so they are the same in every frame whatever h_ref).
    h_sub = np.zeros(shape, dtype=np.float32)
    imm = np.zeros(shape, dtype=np.float32)
    tex = noise_texture(world.seed)
    if len(bg):
        _sf.compose_craters(
            h_sub, imm, _lifted(bg, geo.h_ref), camera, pose, geo.xs, geo.ys, tex
        )
    young = cat.subset(np.isin(cat.catalog_id, world.copernican_ids))
    if len(young):
        lifted = _lifted(young, geo.h_ref)
        _sf.add_rays(imm, lifted, camera, pose, geo.xs, geo.ys, tex)
        _add_halos(imm, lifted, camera, pose, geo.xs, geo.ys)
    rel_r = geo.rel * np.float32(r_m / rho)
    g_r = geo.g_unit * r_m
    tri = TriplanarSampler(g_r, rel_r, unit32, world.seed)
    stride_m = 8 if shape[0] > 64 else 1
    mare_small = mare_fraction(geo.unit[::stride_m, ::stride_m].astype(float), seed=world.seed)
    mare = np.clip(_sf.upsample(mare_small, stride_m, shape), 0.0, 1.0)
    if roughness > 0:
        h_sub += np.float32(roughness) * _subdem_roughness(tri, mare, geo.gsd, shape)
    albedo = _sf.albedo_map(tri, mare, geo.gsd, shape)
    albedo *= 1.0 + np.minimum(imm, 1.0)
    h_tot = geo.h_dem + h_sub

    # Shading of the true surface points, indexed by their ground position.
    surf = geo.rel + unit32 * (h_tot - np.float32(geo.h_ref))[..., None]
    view = (origin - geo.g_unit * rho).astype(np.float32) - surf
    view *= (1.0 / np.sqrt(np.einsum("...i,...i->...", view, view)))[..., None]
    rad, lit = _sf.shade(surf, view, albedo, hit, geo.sun_s, geo.el, geo.phi, geo.g_unit,
                          unit32, world.slope_brightening)

    # Parallax: each camera pixel takes the draped value of the ground point its ray hits.
    mx, my, _, t_hit, _ = _intersect(geo, pose, camera, h_tot)
    radiance = cv2.remap(
        np.ascontiguousarray(rad, dtype=np.float32), mx, my, cv2.INTER_CUBIC,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    )
    np.maximum(radiance, 0.0, out=radiance)
    stack = np.ascontiguousarray(np.stack([lit, albedo, h_sub], axis=-1), dtype=np.float32)
    warped = cv2.remap(stack, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    lit_c = np.ascontiguousarray(warped[..., 0])
    albedo_c = np.ascontiguousarray(warped[..., 1])
    height = _hit_dem_heights(geo, t_hit) + warped[..., 2]
    h, w = camera.height, camera.width
    if stray_light > 0:
        rng = np.random.default_rng([int(seed), 11])
        gdir = rng.uniform(0, 2 * np.pi)
        u = (np.cos(gdir) * (geo.xs[mx0:mx0 + w] - camera.cx)[None, :]
             + np.sin(gdir) * (geo.ys[my0:my0 + h] - camera.cy)[:, None])
        u = u / max(w, h) + 0.5
        radiance += np.float32(stray_light * _sf.RADIANCE_REF) * np.clip(u, 0, 1).astype(
            np.float32
        )

    # Truth: catalog rims the DEM resolves at the terrain height under them; sub-DEM craters
    # at their centre's DEM height plus their rim height.
    cat_t = _lifted(cat, _rim_heights(dem, cat, geo.h_ref))
    if len(bg):
        rim = crater_morphometry(bg.radius_m, bg.freshness).rim_m
        bg_t = _lifted(bg, _centre_heights(dem, bg, geo.h_ref) + rim)
    else:
        bg_t = bg
    allc = TrueCraters.concatenate([cat_t, bg_t])
    truth, mask = _sf.truth_and_mask(
        allc, camera, pose, truth_min_radius_px=truth_min_radius_px,
        mask_min_radius_px=mask_min_radius_px, mask_source=mask_source,
        mask_width_px=mask_width_px)
    return _sf.Radiance(
        radiance=radiance,
        mask=mask,
        truth=truth,
        pose=pose,
        camera=camera,
        sun=sun,
        sun_azimuth_image_rad=geo.phi,
        height_m=height,
        albedo=albedo_c,
        lit=lit_c,
    )


# ------------------------------------------------------------------------- terrain hits
@dataclass(frozen=True, eq=False)
class TerrainHits:
    """Where each camera pixel's ray meets the DEM surface (no sub-DEM detail).

    Attributes
    ----------
    lat_deg, lon_deg : numpy.ndarray, shape (H, W)
        Planetocentric latitude and east longitude of the hit, degrees (NaN: no hit).
    height_m : numpy.ndarray, shape (H, W)
        DEM height at the hit above the 1737.4 km sphere, m (as ``Radiance.height_m``).
    point_m : numpy.ndarray, shape (H, W, 3)
        MCMF hit points, m (on the pixel's ray, at the height where the iteration met the
        surface; ``|point| - R`` differs from ``height_m`` by the DEM's resampling, p99
        10-20 m on crater walls).
    valid : numpy.ndarray of bool, shape (H, W)
        The ray meets the Moon.
    residual_m : numpy.ndarray, shape (H, W)
        Last height step of the iteration, m (its convergence).
    dem_level : int
        Pyramid level used (block means of ``2^level`` pixels of the grid below).
    dem_pixel_m : float
        North-south pixel of the DEM grid the pyramid is built on, m (level 0): the finest
        layer the frame sees, or a coarser one as fine as the frame's pixels.
    """

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    point_m: np.ndarray
    valid: np.ndarray
    residual_m: np.ndarray
    dem_level: int
    dem_pixel_m: float = float("nan")


def terrain_hits(pose: Pose, camera: Camera, dem) -> TerrainHits:
    """Intersect every pixel ray with the DEM surface, as the real-terrain renderer does.

    The same code path as :func:`render_real_radiance` (its surface without the sub-DEM
    detail), exposed for tests and benchmarks of the parallax geometry.

    Parameters
    ----------
    pose : Pose
    camera : Camera
    dem : lunanet.render.dem.Dem
        The elevation model (heights above the 1737.4 km sphere, m).

    Returns
    -------
    TerrainHits
    """
    if not isinstance(pose, Pose) or not isinstance(camera, Camera):
        raise GeometryError("terrain_hits needs a lunanet.camera.Pose and Camera")
    geo = _geometry(pose, camera, None, dem)
    _, _, _, t, step = _intersect(geo, pose, camera, geo.h_dem)
    height = _hit_dem_heights(geo, t)
    d = geo.rays_cam[geo.crop] @ pose.R
    valid = np.isfinite(t)
    pts = geo.origin + np.where(valid, t, np.nan)[..., None] * d
    lat, lon = _latlon_deg(pts / np.linalg.norm(pts, axis=-1, keepdims=True))
    return TerrainHits(
        lat_deg=lat, lon_deg=lon, height_m=np.where(valid, height, np.nan), point_m=pts,
        valid=valid, residual_m=step, dem_level=geo.patch.level,
        dem_pixel_m=float(np.radians(geo.patch.grid.dlat_deg) * moon.RADIUS_M),
    )
