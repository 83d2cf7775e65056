"""Lunar heights from simple-cylindrical DEM GeoTIFFs: finding the files and sampling them fast.

A :class:`Dem` answers "how high is the ground here" (metres above the 1737.4 km reference
sphere) at any planetocentric latitude / east longitude, bilinearly interpolated between pixel
centres. It reads any set of equirectangular DEM GeoTIFFs (geographic lon/lat or ``+proj=eqc``
on the lunar sphere, pixel-is-area, checked by :func:`lunanet.render.mosaic.read_georef`): the
four GLD100 band files of ``shared/data/real/gld100_dem/``, the USGS GLD100 product, or a
user's own. Files on the same pixel grid are stitched into one *layer*, so interpolation runs
across file seams (e.g. at 0, +-90 and +-180 deg of longitude) without a step or a gap, and
across the antimeridian when a layer's grid closes around the Moon. Where several layers cover
a point the finest wins; where the finest has no value (outside its files, nodata) the next one
answers.

Several resolutions (a DEM folder holding, say, the 64 px/deg bands and 256 px/deg blocks of
``shared/data/real/``, directly or in subfolders): every layer is kept unless it is more than
``max_pixel_ratio`` (4) times coarser than the next finer kept one, which leaves the 8 px/deg
overview out. A finer layer is cross-faded into the coarser surface over a band of
``blend_px`` (16) of its pixels inside the edge of its coverage, so there is no step where a
block meets the bands. The GLD100 256 px/deg blocks (decoded from the jaanga tiles) lie one
or two of their pixels south-east of the 64 px/deg product; files recognised as that product
(:func:`is_gld100_256ppd`) are moved back by their measured offset
(:data:`GLD100_256PPD_BLOCK_SHIFT_PX`, else :data:`GLD100_256PPD_SHIFT_PX`; measured by
``benchmarks/dem_registration.py``; recorded in :meth:`Dem.info`). A folder holding one
block is a DEM of its own.

Heights are read in windows of ``512 x 512`` grid pixels (plus a one-pixel halo), kept in an LRU
cache, so repeated calls over the same area never touch the files again (the renderer calls
:meth:`Dem.heights_m` several times per frame).

Where the DEM is found (:func:`load_dem`), in order, as for the catalogs
(:mod:`lunanet.catalog.data`):

1. an explicit path (a GeoTIFF, or a folder of them, its immediate subfolders included; the
   ``dem_dir`` argument);
2. ``$LUNANET_DEM_DIR`` (a GeoTIFF or a folder);
3. the per-user cache, ``<user cache>/lunanet/dem`` (``$LUNANET_CACHE_DIR/dem`` when set),
   where :func:`fetch_dem` puts what it downloads;
4. the two small regions shipped in the package (:data:`SHIPPED_FILES`): the demo region
   (:data:`SHIPPED_REGION_BOUNDS_DEG`, around Copernicus: mare, highlands, rays), so that
   ``lunanet demo`` flies over real terrain on a fresh machine with no network, and a
   held-out region (:data:`SHIPPED_HELD_OUT_BOUNDS_DEG`, farside highlands inside the
   held-out band 150-180 E), so that the held-out evaluations have ground there too;
5. a download (:func:`fetch_dem`) when nothing else is there or ``fetch=True``, unless
   ``$LUNANET_NO_FETCH`` is set.

A place the user named (1, 2) that holds no GeoTIFF is an error, not skipped: falling back to
the small shipped region would hide the mistake. When nothing is found the error names every
place looked in and how to fix it, in one line.

Download sources (:func:`fetch_dem`; neither could be tried from the machine this was written
on, which has no internet access; both paths are tested against a local HTTP server):

* default: the official PDS product ``WAC_GLD100_E000N1800_064P.IMG`` (530,887,680 bytes,
  LROC PDS volume ``LROLRC_2001``, :data:`PDS_IMG_URL`), decoded (PDS3 label checked: 11520 x
  23040 LSB int16, equirectangular, 64 px/deg, pixel-is-area) and cut into the four
  ``gld100_64ppd_S50_N50_*.tif`` band files; the decoded pixels are checked against known
  SHA-256 digests of the band arrays (:data:`PDS_BAND_PIXEL_SHA256`, measured on the shared
  copy, which is bit-identical to the product per ``shared/data/real/README.md``). The IMG has
  no published checksum, so its size is checked and its content is what is verified.
* ``$LUNANET_DEM_URL`` (or ``base_url=``): a base URL of a mirror holding the four band
  GeoTIFFs under their names, each checked against its known file SHA-256
  (:data:`DEM_FILES`, from the README) by ``pooch`` before it is moved into the cache.

Downloads go to a staging folder and are moved into the cache only when every file passed its
check, so the cache never holds a partial or corrupt set.

References
----------
Scholten, F., et al. (2012), "GLD100: The near-global lunar 100 m raster DTM from LROC WAC
stereo image data", J. Geophys. Res. 117, E00H17. Data: NASA/GSFC/Arizona State University.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lunanet import moon
from lunanet.catalog.data import ENV_NO_FETCH
from lunanet.errors import ConfigError, DataNotFoundError, ImageError

__all__ = [
    "DEM_FILES",
    "ENV_DEM_DIR",
    "ENV_DEM_URL",
    "GLD100_256PPD_BLOCK_SHIFT_PX",
    "GLD100_256PPD_DETAIL_FACTOR",
    "GLD100_256PPD_FILES",
    "GLD100_256PPD_SHIFT_PX",
    "OVERVIEW_FILE",
    "PDS_BAND_PIXEL_SHA256",
    "PDS_IMG_BYTES",
    "PDS_IMG_URL",
    "PDS_PRODUCTS",
    "SHIPPED_FILES",
    "SHIPPED_HELD_OUT_BOUNDS_DEG",
    "SHIPPED_HELD_OUT_FILE",
    "SHIPPED_REGION_BOUNDS_DEG",
    "SHIPPED_REGION_FILE",
    "Dem",
    "convert_pds_img",
    "dem_cache_dir",
    "fetch_dem",
    "find_dem_files",
    "gld100_256ppd_shift_px",
    "is_gld100_256ppd",
    "load_dem",
    "shipped_region_path",
    "shipped_region_paths",
]

ENV_DEM_DIR = "LUNANET_DEM_DIR"
"""Environment variable: a DEM GeoTIFF or a folder of them."""

ENV_DEM_URL = "LUNANET_DEM_URL"
"""Environment variable: base URL (ending with ``/``) of a mirror of the :data:`DEM_FILES`."""

DEM_FILES: dict[str, tuple[int, str]] = {
    "gld100_64ppd_S50_N50_W180_W090.tif": (
        39_715_144, "db863db6573625da0b753f0777c8d92a1d8ed653350b6fea6c49c936830d9030"),
    "gld100_64ppd_S50_N50_W090_E000.tif": (
        34_107_891, "5ab2a6f9c41d21a86f631872caf027d16febf68f1104a92492537fac2506bb9a"),
    "gld100_64ppd_S50_N50_E000_E090.tif": (
        37_107_112, "f2b29efddc6aec2044cf84be43497d4c51f9ad5525a01e7015b1639abaea75e1"),
    "gld100_64ppd_S50_N50_E090_E180.tif": (
        39_762_996, "8ab5486690c181ff94f359846c8b85d8815a4ffedd175a0f5e02592264267770"),
}
"""The GLD100 band files (64 px/deg, 50S-50N, 90 deg of longitude each): bytes and SHA-256,
as listed in ``shared/data/real/README.md`` section 1."""

OVERVIEW_FILE: tuple[str, int, str] = (
    "gld100_8ppd_global.tif", 5_614_914,
    "43625b1ddbad764af712ab40151dd0dd0236a183294d814194c27a08799f9059",
)
"""The 8 px/deg global overview: name, bytes, SHA-256. Left out by default next to the band
files (see ``max_pixel_ratio`` of :class:`Dem`)."""

GLD100_256PPD_FILES: dict[str, str] = {
    "gld100_256ppd_N00_N15_W030_W015.tif":
        "6811698a2f33c6af52ede5f4f19e10f5b0b36353e6d6c27b8fef9d15c6b48525",
    "gld100_256ppd_S15_N00_W015_E000.tif":
        "00fcc751f7501bc3d3eb559d33ab358489b8060823297619052437acfd864e3a",
    "gld100_256ppd_S30_S15_W045_W030.tif":
        "65eb4faf3b6d62e173515ce5e4baa0b947366ed0207ead57b630a52a86de4cd4",
    "gld100_256ppd_S45_S30_W015_E000.tif":
        "95ba10ddd40d9698beeb5d6e388a977c7a0e7019f757fdcb4c25b19668be0a2b",
    "gld100_256ppd_S45_S30_W180_W165.tif":
        "5dc21fbcafabcf761dba943f094fb8c88ee4fdd53da242d00933f76b21a3ec76",
    "gld100_256ppd_S15_N00_W075_W060.tif":
        "6d28ed86a7fdf928bada655ffae0dd99a7ed871d372fb6cb9d32148ee28a3b05",
    "gld100_256ppd_N00_N15_E075_E090.tif":
        "937ca11ba9b30e26160a3159f27fc3943a55f5d73a7e3ad96c4da8d437d5d04a",
}
"""The seven GLD100 256 px/deg blocks of ``shared/data/real/gld100_dem_256ppd/`` (15 x 15 deg,
3840 x 3840 int16, decoded from the jaanga/moon-heightmaps-256p tiles): name and file SHA-256,
as listed in that folder's README (section 4; the last one is the held-out test block). The
files are checked against these with ``verify=True``."""

GLD100_256PPD_DETAIL_FACTOR = 4.0
"""How much coarser than its grid the finest relief of a GLD100 256 px/deg block is: the
blocks hold no more crater relief than the 64 px/deg bands they refine (measured on the
validation block S15_N00_W075_W060, 2 x 2 deg at 7 S 67 W: the 256 px/deg heights differ from
the bilinear 64 px/deg surface by 5.1 m rms, and LU1319381 craters of 1.5-4 km are 1.0-1.5
times as deep in them as in the bands, 11-204 m, far shallower than such craters are). A
crater is therefore "in the DEM" only from the same size as on the bands (10 of their pixels,
4.7 km), and smaller map craters are drawn from a profile there too
(:meth:`Dem.resolved_pixel_m_at`, ``lunanet.world.RealWorld.in_dem``)."""

GLD100_256PPD_SHIFT_PX: tuple[float, float] = (1.0, -1.0)
"""Registration correction of a GLD100 256 px/deg block not listed in
:data:`GLD100_256PPD_BLOCK_SHIFT_PX` (the held-out test block, or a block cut later from the
same source): ``(north, east)`` in pixels of 1/256 deg, the median of the measured blocks. The
block's data are moved that many pixels north and east (here one pixel, 118.5 m, north and one
west): its georeference is read as if its edges lay that much further north and east."""

GLD100_256PPD_BLOCK_SHIFT_PX: dict[str, tuple[float, float]] = {
    "gld100_256ppd_N00_N15_W030_W015.tif": (1.0, -1.0),
    "gld100_256ppd_S15_N00_W015_E000.tif": (1.0, -1.0),
    "gld100_256ppd_S15_N00_W075_W060.tif": (1.0, -1.0),
    "gld100_256ppd_S30_S15_W045_W030.tif": (1.0, -1.0),
    "gld100_256ppd_S45_S30_W015_E000.tif": (1.0, -1.0),
    "gld100_256ppd_S45_S30_W180_W165.tif": (2.0, -1.0),
}
"""Measured registration correction ``(north, east)`` (1/256 deg pixels) of each train and
validation GLD100 256 px/deg block against the 64 px/deg bands.

How (``python -m benchmarks.dem_registration``, ``benchmarks/results/dem_registration.json``):
per block, the shift of the 256 px/deg grid minimising the rms difference between its 4 x 4
block mean and the 64 px/deg GLD100 band heights (a whole-pixel search over +-3 px, then a
quadratic fit of the rms^2 on a 5 x 5 grid of cubic-spline shifts 0.25 px apart, on the whole
block and on each quadrant). Every block's fit lands on whole pixels (within 0.01 px, quadrant
spread under 0.01 px) and the rms falls from 11.6-28.8 m at the written georeference to
0.56-0.73 m (the int16 rounding of both products), so each offset is exact, a property of how
the product's 1-deg tiles were cut, not terrain noise. Five blocks are one pixel south-east of
the bands; ``S45_S30_W180_W165`` is two pixels south and one east. So the correction is per
block; the held-out test block (``N00_N15_E075_E090``, never opened by the benchmark) gets the
median, :data:`GLD100_256PPD_SHIFT_PX`, unmeasured.

Why the 256 px/deg blocks are moved and not the 64 px/deg bands: the band georeference was
verified three ways (``shared/data/real/README.md`` section 1: the official 16 px/deg product
is its 4 x 4 mean to 0.40 m rms; crater rims; seams), and the renderer joins the two products,
so they must agree: uncorrected, features would jump by 168 m where a frame crosses a block
edge or changes pyramid grid. (The README's crater-centroid check of the blocks against
LU1319381, 0.4 px south-east, is a weak estimator, recovering about 3/4 of a true shift; it
agrees in direction.)"""


def gld100_256ppd_shift_px(name: str) -> tuple[float, float]:
    """The registration correction ``(north, east)`` (px) applied to the GLD100 256 px/deg
    block called ``name``: its measured one, else :data:`GLD100_256PPD_SHIFT_PX`."""
    return GLD100_256PPD_BLOCK_SHIFT_PX.get(os.path.basename(name), GLD100_256PPD_SHIFT_PX)


PDS_IMG_URL = (
    "https://pds.lroc.asu.edu/data/LRO-L-LROC-5-RDR-V1.0/LROLRC_2001/DATA/SDP/WAC_GLD100/"
    "WAC_GLD100_E000N1800_064P.IMG"
)
"""Default public source: the official GLD100 64 px/deg product (PDS3, attached label)."""

PDS_IMG_BYTES = 530_887_680
"""Size of the IMG: 11521 records of 46080 bytes (one label record, 11520 image lines)."""

PDS_BAND_PIXEL_SHA256: dict[str, str] = {
    "W180_W090": "652d369bb6a643a479ef3182cee644e3f31845ca50c07fce3d31dfa8fa49e89b",
    "W090_E000": "40f710fc207120222cd8211919630a22650f134149d0cb43fc6f647bb1693ec0",
    "E000_E090": "4b877a409d0da9dcd7f050f71b79dc8ee3db52c71efe38393edcff1063aa15ec",
    "E090_E180": "8c59c976d2688d9b46fde9c0ba66b2818645bbb38dbff3d0e911f218d86ca746",
}
"""SHA-256 of each band's pixels (6400 x 5760 little-endian int16, row-major), 50S-50N."""

PDS_PRODUCTS: dict[int, tuple[int, dict[str, str]]] = {
    64: (PDS_IMG_BYTES, PDS_BAND_PIXEL_SHA256),
}
"""Known GLD100 PDS products by resolution (px/deg): IMG bytes and band pixel SHA-256."""

_BANDS: tuple[tuple[str, float], ...] = (
    ("W180_W090", -180.0), ("W090_E000", -90.0), ("E000_E090", 0.0), ("E090_E180", 90.0),
)

SHIPPED_REGION_FILE = "gld100_64ppd_S14_N18_W030_E002.tif"
"""The demo's DEM region shipped in the package (``lunanet/render/data/``)."""

SHIPPED_REGION_BOUNDS_DEG: tuple[float, float, float, float] = (-14.0, 18.0, -30.0, 2.0)
"""``(lat_min, lat_max, lon_min, lon_max)`` of the shipped demo region, deg: 32 x 32 deg (about
970 x 970 km) of GLD100 at 64 px/deg around Copernicus (9.6N, 20.1W): Oceanus Procellarum and
Mare Insularum, the Carpathian and Apennine fronts, Eratosthenes, Fra Mauro and the central
highlands (Ptolemaeus, Alphonsus). A 100 km orbit covers about 16 deg in a 120-frame, 300 s
trajectory; with a frame half-width of about 2.5 deg a track of that length fits in any
direction through the middle."""

SHIPPED_HELD_OUT_FILE = "gld100_64ppd_S10_N10_E155_E175.tif"
"""The held-out DEM region shipped in the package, next to :data:`SHIPPED_REGION_FILE`."""

SHIPPED_HELD_OUT_BOUNDS_DEG: tuple[float, float, float, float] = (-10.0, 10.0, 155.0, 175.0)
"""``(lat_min, lat_max, lon_min, lon_max)`` of the shipped held-out region, deg: 20 x 20 deg
(about 610 x 610 km) of GLD100 at 64 px/deg inside the held-out band 150-180 E
(:data:`lunanet.protocol.HELD_OUT_LON_DEG`; farside highlands), so that the held-out
evaluations (``evaluate-detector``, ``evaluate-matcher``, ``evaluate-identification``, region
``held_out``) have ground on a fresh install. With the footprint half-width of a 120 km frame
(4.4 deg, :func:`lunanet.coverage.footprint_margin_deg`) frame centres fit in about 11 x 11
deg. Closed-loop trajectories (``lunanet demo``, the Monte Carlo) are not drawn here on the
shipped DEM (:func:`lunanet.coverage.trajectory_coverage`)."""

SHIPPED_FILES: dict[str, tuple[tuple[float, float, float, float], str]] = {
    SHIPPED_REGION_FILE: (
        SHIPPED_REGION_BOUNDS_DEG,
        "b4094add7feb71ecc048b0052298bca8f261c4e75938b4398d27d922f6359f18"),
    SHIPPED_HELD_OUT_FILE: (
        SHIPPED_HELD_OUT_BOUNDS_DEG,
        "0ab27417d9018107a05cf4c3e985fd91824dbd19e0a9a4e609ae78598ff0731d"),
}
"""The files shipped in ``lunanet/render/data/``: name -> (bounds, SHA-256 of the int16 pixels,
little-endian, row-major; as :func:`lunanet.render.mosaic.pixel_sha256`). Both lie on the
GLD100 64 px/deg grid, disjoint, so :class:`Dem` joins them in one layer. ``verify=True``
checks a file of these names against its digest (``render/data/make_shipped_dem.py`` makes
them)."""

_WINDOW = 512
"""Side of the cached windows in grid pixels (each is read with a one-pixel halo)."""

_RES_TOL = 1e-9  # relative tolerance on pixel sizes for files to share a grid
_ALIGN_TOL = 1e-3  # px: offsets between files on one grid must be whole pixels to this

_GLD256_NAME = re.compile(
    r"^gld100_256ppd_([SN])(\d{2})_([SN])(\d{2})_([WE])(\d{3})_([WE])(\d{3})\.tiff?$",
    re.IGNORECASE,
)
_GLD256_SOURCE = "moon-heightmaps-256p"  # in the SOURCE_COPY tag of the blocks
_GLD256_PRODUCT = "GLD100 256 px/deg (jaanga moon-heightmaps-256p tiles)"


def dem_cache_dir() -> Path:
    """Per-user cache folder for downloaded DEM files.

    ``$LUNANET_CACHE_DIR/dem`` when that variable is set, else ``<platformdirs user cache
    dir>/lunanet/dem``.
    """
    from lunanet.catalog.data import user_cache_dir

    return user_cache_dir("dem")


def shipped_region_path() -> Path:
    """Path of the demo's DEM region shipped in the package (it may be missing from a broken
    install)."""
    return Path(__file__).resolve().parent / "data" / SHIPPED_REGION_FILE


def shipped_region_paths() -> list[Path]:
    """Paths of the DEM regions shipped in the package (:data:`SHIPPED_FILES`): the demo
    region, then the held-out one in the same folder (either may be missing from a broken
    install)."""
    demo = shipped_region_path()
    return [demo, demo.parent / SHIPPED_HELD_OUT_FILE]


# ---------------------------------------------------------------------------------------------
# Grid layers and the window cache
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Extent:
    """Where one file (or array) lies, deg (pixel-is-area edges)."""

    lat_south: float
    lat_north: float
    lon_west: float
    lon_span: float
    dlat: float
    dlon: float


class _ArrayReader:
    """In-memory stand-in for :class:`lunanet.render.mosaic.RasterReader`."""

    def __init__(self, heights: np.ndarray) -> None:
        self.heights = heights

    def read(self, row_off: int, col_off: int, height: int, width: int) -> np.ndarray:
        return self.heights[row_off:row_off + height, col_off:col_off + width]

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class _Part:
    reader: object
    row0: int
    col0: int
    height: int
    width: int


class _Layer:
    """Files on one pixel grid, addressed in grid pixels (row 0 at ``lat_top``)."""

    def __init__(self, dlat: float, dlon: float, lat_top: float, lon_left: float,
                 extents: list[_Extent], readers: list[object]) -> None:
        self.dlat = dlat
        self.dlon = dlon
        self.lat_top = lat_top
        n360 = 360.0 / dlon
        self.periodic = abs(n360 - round(n360)) < 1e-6
        self.n360 = int(round(n360)) if self.periodic else 0
        # Grid origin of a grid that closes around the Moon: its line nearest -180 deg (keeps
        # the wrap on the far side); otherwise the first file's west edge.
        self.lon_left = lon_left
        if self.periodic:
            self.lon_left = lon_left - np.floor((lon_left + 180.0) / dlon + 1e-9) * dlon
        parts = []
        for ext, reader in zip(extents, readers, strict=True):
            row0 = int(round((lat_top - ext.lat_north) / dlat))
            col0 = int(round(((ext.lon_west - self.lon_left) % 360.0) / dlon))
            h = int(round((ext.lat_north - ext.lat_south) / dlat))
            w = int(round(ext.lon_span / dlon))
            parts.append(_Part(reader, row0, col0, h, w))
        self.parts = parts
        self.height = max(p.row0 + p.height for p in parts)
        self.width = self.n360 if self.periodic else max(p.col0 + p.width for p in parts)
        self.blend_px = 0.0  # width of the band blended into the coarser layers, own pixels

    def aligned(self, ext: _Extent) -> bool:
        """Whether a file lies on this grid (same pixel size, whole-pixel offsets)."""
        if abs(ext.dlat - self.dlat) > _RES_TOL * self.dlat or \
                abs(ext.dlon - self.dlon) > _RES_TOL * self.dlon:
            return False
        r = (self.lat_top - ext.lat_north) / self.dlat
        c = ((ext.lon_west - self.lon_left) % 360.0) / self.dlon
        return abs(r - round(r)) < _ALIGN_TOL and min(c % 1.0, 1.0 - c % 1.0) < _ALIGN_TOL

    def window_bounds(self, wr: int, wc: int) -> tuple[int, int, int, int]:
        """Grid rows ``[r0, r1)`` and columns ``[c0, c1)`` of window ``(wr, wc)``: from
        ``wr*512`` / ``wc*512``, 513 long (a one-pixel halo), cut at the grid's end (columns
        go on past it on a grid that closes around the Moon)."""
        r0 = wr * _WINDOW
        r1 = min(r0 + _WINDOW + 1, self.height)
        c0 = wc * _WINDOW
        c1 = c0 + _WINDOW + 1 if self.periodic else min(c0 + _WINDOW + 1, self.width)
        return r0, r1, c0, c1

    def _shifts(self, c0: int, c1: int):
        if not self.periodic:
            return (0,)
        n = self.n360
        return range(int(np.floor(c0 / n)) * n - n, c1 + n, n)

    def _overlaps(self, r0: int, r1: int, c0: int, c1: int):
        """``(part, a0, a1, b0, b1, shift)`` for every file of the layer overlapping grid rows
        ``[r0, r1)``, columns ``[c0, c1)``: the overlap's rows ``[a0, a1)`` and columns
        ``[b0, b1)``, the file placed ``shift`` columns over (a multiple of the grid's width on
        a grid that closes around the Moon, else 0)."""
        for p in self.parts:
            a0, a1 = max(r0, p.row0), min(r1, p.row0 + p.height)
            if a1 <= a0:
                continue
            for s in self._shifts(c0, c1):
                b0, b1 = max(c0, p.col0 + s), min(c1, p.col0 + s + p.width)
                if b1 > b0:
                    yield p, a0, a1, b0, b1, s

    def read_region(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Grid rows ``[r0, r1)``, columns ``[c0, c1)`` (float32 m, NaN where no file has a
        value). The region may reach past the grid (NaN there); on a grid that closes around
        the Moon columns are taken modulo its width."""
        out = np.full((r1 - r0, c1 - c0), np.nan, dtype=np.float32)
        for p, a0, a1, b0, b1, s in self._overlaps(r0, r1, c0, c1):
            out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = p.reader.read(
                a0 - p.row0, b0 - p.col0 - s, a1 - a0, b1 - b0)
        return out

    def coverage_region(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Which pixels of grid rows ``[r0, r1)``, columns ``[c0, c1)`` lie inside one of the
        layer's files (bool; from the files' extents, nothing is read)."""
        out = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        for _, a0, a1, b0, b1, _ in self._overlaps(r0, r1, c0, c1):
            out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = True
        return out

    def read_window(self, wr: int, wc: int) -> tuple[np.ndarray, bool, np.ndarray | None]:
        """Window ``(wr, wc)`` (see :meth:`window_bounds`): heights, whether any is NaN, and
        the blend weights (``None``: 1 everywhere).

        The weight of a pixel is ``clip((d - 1) / blend_px, 0, 1)``, ``d`` its distance (px,
        between centres) to the nearest pixel of this grid outside the layer's files: 0 on
        the outermost pixels of the layer's coverage, rising linearly to 1 at ``blend_px + 1``
        pixels inside. Seams between files of the layer are not edges; nodata pixels inside a
        file are not either (the coarser surface fills them, as without a blend). Distances
        are taken on the window grown by ``blend_px + 1`` pixels, so they do not depend on
        the window's cut. A layer with ``blend_px = 0`` has weight 1 everywhere.
        """
        r0, r1, c0, c1 = self.window_bounds(wr, wc)
        out = self.read_region(r0, r1, c0, c1)
        has_nan = bool(np.isnan(out).any())
        if self.blend_px <= 0:
            return out, has_nan, None
        g = int(np.ceil(self.blend_px)) + 1
        inside = self.coverage_region(r0 - g, r1 + g, c0 - g, c1 + g)
        if inside.all() or not inside[g:-g, g:-g].any():
            return out, has_nan, None
        import cv2

        dist = cv2.distanceTransform(inside.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        wts = dist[g:-g, g:-g]
        wts -= 1.0
        wts *= np.float32(1.0 / self.blend_px)
        np.clip(wts, 0.0, 1.0, out=wts)
        if wts.min() >= 1.0:
            return out, has_nan, None
        return out, has_nan, np.ascontiguousarray(wts, dtype=np.float32)

    def fractional(self, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid coordinates (pixel centres at integers) of points, float64.

        Columns are wrapped into ``[-0.5, P - 0.5)`` for a grid of ``P`` columns per 360 deg,
        and into ``[0, N)`` on a grid that closes around the Moon (``N`` columns).
        """
        row = lat * (-1.0 / self.dlat)
        row += self.lat_top / self.dlat - 0.5
        col = lon * (1.0 / self.dlon)
        if self.periodic:
            col += -self.lon_left / self.dlon - 0.5
            n = self.n360
            if not (col.min() >= 0.0 and col.max() < n):  # (NaN lands here too)
                col -= n * np.floor(col / n)
        else:
            period = 360.0 / self.dlon
            col -= self.lon_left / self.dlon
            if not (col.min() >= 0.0 and col.max() < period):
                col -= period * np.floor(col / period)
            col -= 0.5
        return row, col


def _bilinear(win: np.ndarray, has_nan: bool, li: np.ndarray, lj: np.ndarray,
              fr: np.ndarray, fc: np.ndarray, rstep: int, cstep: int) -> np.ndarray:
    """Bilinear samples of a window at local pixel ``(li + fr, lj + fc)`` (centre coordinates).

    ``li``, ``lj`` are int32 top-left neighbours, ``fr``, ``fc`` float32 fractions in [0, 1];
    ``rstep``, ``cstep`` are 1, or 0 for a window one pixel high / wide. With NaN in the
    window: NaN where the pixel containing the point is NaN (on a pixel edge or corner: where
    all the pixels sharing it are), else the bilinear mean over the neighbours that have a
    value (weights renormalised), so a point in the outer half pixel of a file takes that
    file's edge value.
    """
    ww = win.shape[1]
    flat = win.reshape(-1)
    idx = li * np.int32(ww)
    idx += lj
    v00 = np.take(flat, idx)
    v01 = np.take(flat, idx + cstep) if cstep else v00.copy()
    if rstep:
        idx += ww
    v10 = np.take(flat, idx)
    v11 = np.take(flat, idx + cstep) if cstep else v10.copy()
    if not has_nan:
        v01 -= v00
        v01 *= fc
        v01 += v00  # top edge
        v11 -= v10
        v11 *= fc
        v11 += v10  # bottom edge
        v11 -= v01
        v11 *= fr
        v11 += v01
        return v11
    gc, gr = 1.0 - fc, 1.0 - fr
    vals = (v00, v01, v10, v11)
    wts = (gc * gr, fc * gr, gc * fr, fc * fr)
    num = np.zeros(idx.shape, np.float32)
    den = np.zeros(idx.shape, np.float32)
    for v, wt in zip(vals, wts, strict=True):
        ok = ~np.isnan(v)
        num += np.where(ok, v, 0.0).astype(np.float32) * wt
        den += ok * wt
    # The pixels whose (closed) area holds the point: one, or two or four on an edge / corner.
    r0, r1, c0, c1 = fr <= 0.5, fr >= 0.5, fc <= 0.5, fc >= 0.5
    good = ((r0 & c0 & ~np.isnan(v00)) | (r0 & c1 & ~np.isnan(v01))
            | (r1 & c0 & ~np.isnan(v10)) | (r1 & c1 & ~np.isnan(v11)))
    out = np.full(idx.shape, np.nan, np.float32)
    out[good] = num[good] / den[good]
    return out


def _extent_from_georef(g) -> _Extent:
    return _Extent(g.lat_south_deg, g.lat_north_deg, g.lon_west_deg, g.width * g.dlon_deg,
                   g.dlat_deg, g.dlon_deg)


def _check_blend(blend_px: float) -> None:
    if isinstance(blend_px, bool) or not (np.isfinite(blend_px) and blend_px >= 0):
        raise ConfigError(f"blend_px must be a finite number of pixels >= 0; got {blend_px!r}")


def _kept_resolutions(dlat: Sequence[float], max_pixel_ratio: float | None) -> list[bool]:
    """Which files to keep by pixel size (deg): walking from the finest to the coarsest, a file
    is kept when its pixel is at most ``max_pixel_ratio`` times that of the last kept one (the
    next finer kept layer); ``None`` keeps all."""
    keep = [False] * len(dlat)
    last = None
    for k in sorted(range(len(dlat)), key=lambda i: dlat[i]):
        if last is None or max_pixel_ratio is None or \
                dlat[k] <= max_pixel_ratio * last * (1 + 1e-9):
            keep[k] = True
            last = dlat[k]
    return keep


def is_gld100_256ppd(georef) -> bool:
    """Whether a checked raster (:class:`lunanet.render.mosaic.RasterGeoref`) is a block of the
    GLD100 256 px/deg product decoded from the jaanga tiles, whose registration :class:`Dem`
    corrects by :data:`GLD100_256PPD_SHIFT_PX`.

    All of: a file name ``gld100_256ppd_<S|N>dd_<S|N>dd_<W|E>ddd_<W|E>ddd.tif`` whose bounds
    are the raster's own (to 1e-6 deg), pixels of 1/256 deg in latitude and longitude, int16
    values, and either one of the :data:`GLD100_256PPD_FILES` names or a ``SOURCE_COPY`` tag
    naming ``jaanga/moon-heightmaps-256p`` (so a block cut later from the same source is
    corrected too, and a user's own 256 px/deg DEM is not).
    """
    name = os.path.basename(georef.path)
    m = _GLD256_NAME.match(name)
    if m is None:
        return False
    sign = {"S": -1.0, "N": 1.0, "W": -1.0, "E": 1.0}
    g = m.groups()
    lat_s, lat_n = (sign[g[i].upper()] * float(g[i + 1]) for i in (0, 2))
    lon_w, lon_e = (sign[g[i].upper()] * float(g[i + 1]) for i in (4, 6))
    step = 1.0 / 256.0
    return (
        abs(georef.dlat_deg - step) <= _RES_TOL * step
        and abs(georef.dlon_deg - step) <= _RES_TOL * step
        and str(georef.dtype) == "int16"
        and abs(georef.lat_north_deg - lat_n) < 1e-6
        and abs(georef.lat_south_deg - lat_s) < 1e-6
        and abs(georef.lon_west_deg - lon_w) < 1e-6
        and abs(georef.lon_east_deg - lon_e) < 1e-6
        and (name in GLD100_256PPD_FILES or _GLD256_SOURCE in georef.tag("SOURCE_COPY"))
    )


class Dem:
    """Heights (m above the 1737.4 km sphere) from one or more simple-cylindrical GeoTIFFs.

    Files of several resolutions join into one surface: files on one pixel grid form a
    *layer*; at each point the finest layer with a value answers, and a finer layer is blended
    into the coarser ones over a band at the edge of its coverage (``blend_px``), so the
    surface has no step where, e.g., a 256 px/deg block meets the 64 px/deg bands.

    Parameters
    ----------
    files : sequence of path-like
        DEM GeoTIFFs (each checked with :func:`lunanet.render.mosaic.read_georef`).
    source : str
        How they were found (see :func:`load_dem`).
    directory : path-like, optional
        Folder they were found in (for :meth:`info`).
    max_pixel_ratio : float or None
        Walking from the finest file to the coarsest, a file is left out (listed in
        ``info()["left_out"]``) when its pixel is more than this many times that of the next
        finer *kept* layer. The default 4 is one step of the GLD100 product ladder (256, 64,
        16 px/deg, each the 4 x 4 block mean of the one before): the 64 px/deg bands stay
        next to the 256 px/deg blocks (4x), while the 8 px/deg global overview is left out
        next to the bands (8x; and next to blocks alone, 32x): it is 7x coarser than a camera
        pixel at 100 km, so frames beyond the bands' 50 deg would be unrealistically smooth,
        its caps beyond 79 deg are interpolated fill, and it would make :meth:`covers` true
        everywhere, hiding "the ground track leaves the DEM" from the simulator. A chain of
        steps of at most 4 is kept whole (e.g. 256, 64 and 16 px/deg); ``None`` keeps every
        file (coarser ones answer only where no finer file has a value).
    cache_mb : float
        Size of the window cache, MB (each window is about 1 MB of float32).
    blend_px : float
        Width of the blend band, in pixels of the finer layer (>= 0; default 16: 1.9 km, four
        64 px/deg pixels, for a 256 px/deg block over the 64 px/deg bands). In the band the
        height is the cross-fade ``c + w (f - c)`` of the finer layer ``f`` and the coarser
        surface ``c``, the weight ``w`` falling linearly from 1 at the band's inner edge to 0
        on the outermost pixels of the finer layer's files (see ``_Layer.read_window``), so
        the surface is continuous across the edge. A plain cross-fade is right here because
        the layers are one product at two resolutions (the 4 x 4 mean of the 256 px/deg
        blocks matches the 64 px/deg bands to 0.6-0.7 m rms once registered): ``f - c`` is
        the relief finer than the coarse pixel, with no datum bias to remove first; fading it
        in over four coarse pixels leaves no step and no crease (the slope changes by at most
        ``|f - c|`` over 1.9 km, a few metres per km). Nodata holes inside a file are not
        blended: the coarser surface fills them, as it always did. Where the coarser surface
        has no value, the finer layer is used as it is. 0: no blend (the finest layer wins
        up to its edge).
    register : bool
        Correct the registration of files recognised as the GLD100 256 px/deg product
        (:func:`is_gld100_256ppd`) by :data:`GLD100_256PPD_SHIFT_PX` (recorded in
        ``info()["registration"]``). ``False`` reads every georeference as written.

    Attributes
    ----------
    files : tuple of str
        The files used.
    source : str
        ``"explicit path"``, ``"LUNANET_DEM_DIR"``, ``"user cache"``, ``"shipped region"``,
        ``"fetched"`` or ``"in memory"``.
    pixel_m : float
        Finest north-south pixel size on the ground, m.
    registered : tuple of str
        The files whose georeference was corrected (empty when none).

    Raises
    ------
    DataNotFoundError
        A file does not exist.
    ImageError
        A file is not a simple-cylindrical lunar DEM (see ``read_georef``), or no file given.
    ConfigError
        ``max_pixel_ratio`` below 1, or ``blend_px`` negative or not finite.
    """

    def __init__(
        self,
        files: Sequence[str | os.PathLike],
        *,
        source: str = "explicit path",
        directory: str | os.PathLike | None = None,
        max_pixel_ratio: float | None = 4.0,
        cache_mb: float = 128.0,
        blend_px: float = 16.0,
        register: bool = True,
    ) -> None:
        from lunanet.render import mosaic

        paths = [os.fspath(f) for f in files]
        if not paths:
            raise ImageError("a Dem needs at least one GeoTIFF file; none given")
        if max_pixel_ratio is not None and not (
                np.isfinite(max_pixel_ratio) and max_pixel_ratio >= 1.0):
            raise ConfigError(f"max_pixel_ratio must be a number >= 1 or None; got "
                              f"{max_pixel_ratio!r}")
        _check_blend(blend_px)
        georefs = [mosaic.read_georef(p) for p in paths]
        kept = _kept_resolutions([g.dlat_deg for g in georefs], max_pixel_ratio)
        keep = [g for g, k in zip(georefs, kept, strict=True) if k]
        self.left_out = tuple(g.path for g, k in zip(georefs, kept, strict=True) if not k)
        extents, registered, detail = [], [], []
        for g in keep:
            ext = _extent_from_georef(g)
            detail.append(GLD100_256PPD_DETAIL_FACTOR if is_gld100_256ppd(g) else 1.0)
            if register and is_gld100_256ppd(g):
                north, east = gld100_256ppd_shift_px(g.path)
                ext = _Extent(ext.lat_south + north * ext.dlat, ext.lat_north + north * ext.dlat,
                              ext.lon_west + east * ext.dlon, ext.lon_span, ext.dlat, ext.dlon)
                registered.append(g.path)
            extents.append(ext)
        self.registered = tuple(registered)
        readers = [mosaic.RasterReader(g) for g in keep]
        self._init(extents, readers, tuple(g.path for g in keep), source,
                   None if directory is None else os.fspath(directory), cache_mb, blend_px)
        self._detail = detail

    def _init(self, extents: list[_Extent], readers: list[object], files: tuple[str, ...],
              source: str, directory: str | None, cache_mb: float,
              blend_px: float = 0.0) -> None:
        self.files = files
        self.source = source
        self.directory = directory
        self.blend_px = float(blend_px)
        self._extents = extents
        self._readers = readers
        self.pixel_m = float(min(np.radians(e.dlat) for e in extents) * moon.RADIUS_M)
        # Group onto grids, finest first (stable in the given order within one resolution).
        order = sorted(range(len(extents)), key=lambda k: extents[k].dlat * extents[k].dlon)
        groups: list[list[int]] = []
        for k in order:
            e = extents[k]
            for grp in groups:
                first = extents[grp[0]]
                probe = _Layer(first.dlat, first.dlon, first.lat_north, first.lon_west,
                               [first], [None])
                if probe.aligned(e):
                    grp.append(k)
                    break
            else:
                groups.append([k])
        layers = []
        for grp in groups:
            e0 = extents[grp[0]]
            lat_top = max(extents[k].lat_north for k in grp)
            layers.append(_Layer(e0.dlat, e0.dlon, lat_top, e0.lon_west,
                                 [extents[k] for k in grp], [readers[k] for k in grp]))
        for k in range(len(layers) - 1):  # every layer but the coarsest blends into the next
            layers[k].blend_px = self.blend_px
        self._layers = layers
        self._layer_of = [0] * len(extents)  # file -> its layer
        for n, grp in enumerate(groups):
            for k in grp:
                self._layer_of[k] = n
        self._cache_max = max(1, int(cache_mb / (4.0 * (_WINDOW + 1) ** 2 / 2**20)))
        self._cache: OrderedDict = OrderedDict()
        self._composites: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        if not hasattr(self, "left_out"):
            self.left_out = ()
        if not hasattr(self, "registered"):
            self.registered = ()

    @classmethod
    def from_array(
        cls,
        heights_m: np.ndarray,
        *,
        lat_max_deg: float,
        lon_min_deg: float,
        deg_per_px: float,
    ) -> Dem:
        """An in-memory DEM (tests, synthetic terrain).

        Parameters
        ----------
        heights_m : numpy.ndarray, shape (H, W)
            Heights, m; row 0 north, columns west to east; NaN = no value.
        lat_max_deg, lon_min_deg : float
            North and west edges of the grid (pixel-is-area: pixel (0, 0) is centred at
            ``lat_max_deg - deg_per_px / 2``, ``lon_min_deg + deg_per_px / 2``), deg.
        deg_per_px : float
            Pixel size in latitude and longitude, deg.

        Raises
        ------
        ImageError
            Not a non-empty 2-D array, a non-positive pixel size, or outside the globe.
        """
        a = np.asarray(heights_m, dtype=np.float32)
        if a.ndim != 2 or a.size == 0:
            raise ImageError(f"heights_m must be a non-empty 2-D array; got shape {a.shape}")
        if not (np.isfinite(deg_per_px) and deg_per_px > 0):
            raise ImageError(f"deg_per_px must be > 0; got {deg_per_px}")
        h, w = a.shape
        if lat_max_deg > 90.0 + 1e-9 or lat_max_deg - h * deg_per_px < -90.0 - 1e-9 \
                or w * deg_per_px > 360.0 + 1e-9:
            raise ImageError(
                f"a {h} x {w} grid of {deg_per_px} deg from lat {lat_max_deg} does not fit the "
                "globe (latitudes in [-90, 90], at most 360 deg of longitude)"
            )
        ext = _Extent(lat_max_deg - h * deg_per_px, float(lat_max_deg), float(lon_min_deg),
                      w * deg_per_px, float(deg_per_px), float(deg_per_px))
        dem = cls.__new__(cls)
        dem._init([ext], [_ArrayReader(np.ascontiguousarray(a))], (), "in memory", None, 128.0)
        return dem

    # -- pickling: readers reopen their files; the cache is not carried -------------------
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()
        state["_composites"] = OrderedDict()
        del state["_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        names = ", ".join(os.path.basename(f) for f in self.files) or "array"
        return f"Dem({names}; {self.source}; {self.pixel_m:.0f} m/px)"

    def close(self) -> None:
        """Close the files and drop the cache (the next call reopens them)."""
        with self._lock:
            self._cache.clear()
            self._composites.clear()
        for r in self._readers:
            r.close()

    def _window(self, k: int, wr: int, wc: int) -> tuple[np.ndarray, bool, np.ndarray | None]:
        key = (k, wr, wc)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        win = self._layers[k].read_window(wr, wc)
        with self._lock:
            self._cache[key] = win
            while len(self._cache) > self._cache_max:
                self._cache.popitem(last=False)
        return win

    def _composite(self, k: int, a0: int, a1: int, b0: int, b1: int
                   ) -> tuple[np.ndarray, bool, np.ndarray | None]:
        """Windows ``a0..a1`` x ``b0..b1`` joined into one array (kept for the next call):
        heights, whether any is NaN, blend weights (``None``: all 1)."""
        if a0 == a1 and b0 == b1:
            return self._window(k, a0, b0)
        key = (k, a0, a1, b0, b1)
        with self._lock:
            hit = self._composites.get(key)
            if hit is not None:
                self._composites.move_to_end(key)
                return hit
        rows, wrows, any_w = [], [], False
        for a in range(a0, a1 + 1):
            cols, wcols = [], []
            for b in range(b0, b1 + 1):
                w, _, wt = self._window(k, a, b)
                cut = (slice(None if a == a1 else _WINDOW), slice(None if b == b1 else _WINDOW))
                cols.append(w[cut])
                wcols.append(None if wt is None else wt[cut])
                any_w |= wt is not None
            rows.append(cols)
            wrows.append(wcols)
        arr = np.block(rows)
        wts = None
        if any_w:
            wts = np.block([[np.ones(c.shape, np.float32) if wt is None else wt
                             for c, wt in zip(cols, wcols, strict=True)]
                            for cols, wcols in zip(rows, wrows, strict=True)])
        comp = (arr, bool(np.isnan(arr).any()), wts)
        with self._lock:
            self._composites[key] = comp
            while len(self._composites) > 4:
                self._composites.popitem(last=False)
        return comp

    def _sample_block(self, k: int, row: np.ndarray, col: np.ndarray,
                      a0: int, a1: int, b0: int, b1: int, want_w: bool
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """Bilinear samples (and blend weights, ``None``: all 1) of points whose clamped grid
        coordinates lie in windows ``a0..a1`` x ``b0..b1``."""
        comp, has_nan, wts = self._composite(k, a0, a1, b0, b1)
        lr = row - a0 * _WINDOW
        lc = col - b0 * _WINDOW
        li = lr.astype(np.int32)
        lj = lc.astype(np.int32)
        hh, ww = comp.shape
        if hh > 1 and li.max() > hh - 2:
            np.minimum(li, hh - 2, out=li)
        if ww > 1 and lj.max() > ww - 2:
            np.minimum(lj, ww - 2, out=lj)
        lr -= li
        lc -= lj
        fr, fc = lr.astype(np.float32), lc.astype(np.float32)
        rs, cs = int(hh > 1), int(ww > 1)
        w_out = None
        if want_w and wts is not None:
            w_out = _bilinear(wts, False, li, lj, fr, fc, rs, cs)
        return _bilinear(comp, has_nan, li, lj, fr, fc, rs, cs), w_out

    def _sample_layer(self, k: int, lat: np.ndarray, lon: np.ndarray, want_w: bool = False
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """Bilinear heights of layer ``k`` (NaN where it has none) and, with ``want_w``, its
        blend weights at the points (``None``: 1 at every point)."""
        layer = self._layers[k]
        h, w = layer.height, layer.width
        row, col = layer.fractional(lat, lon)
        if row.size == 0:
            return np.empty(0, np.float32), None
        if layer.periodic:
            cmin, cmax = col.min(), col.max()
            if cmax - cmin > layer.n360 / 2:  # straddles the grid's wrap: unwrap
                col = np.where(col < layer.n360 / 2, col + layer.n360, col)
        rmin, rmax, cmin, cmax = row.min(), row.max(), col.min(), col.max()
        every = bool(np.isfinite([rmin, rmax, cmin, cmax]).all()) and rmin >= -0.5 \
            and rmax <= h - 0.5 and (layer.periodic or cmax <= w - 0.5)
        if every:
            sel = None
        else:
            inside = np.isfinite(row) & np.isfinite(col) & (row >= -0.5) & (row <= h - 0.5)
            if not layer.periodic:
                inside &= col <= w - 0.5
            sel = np.flatnonzero(inside)
            out = np.full(row.shape, np.nan, np.float32)
            if sel.size == 0:
                return out, None
            row, col = row[sel], col[sel]
            rmin, rmax, cmin, cmax = row.min(), row.max(), col.min(), col.max()
        # Clamp to the outermost pixel centres: the outer half pixel takes the edge value.
        if rmin < 0.0 or rmax > h - 1.0:
            row = np.clip(row, 0.0, h - 1.0)
            rmin, rmax = max(rmin, 0.0), min(rmax, h - 1.0)
        if not layer.periodic and (cmin < 0.0 or cmax > w - 1.0):
            col = np.clip(col, 0.0, w - 1.0)
            cmin, cmax = max(cmin, 0.0), min(cmax, w - 1.0)
        top = max(h - 2, 0)
        right = max(w - 2, 0) if not layer.periodic else None
        a0, a1 = min(int(rmin), top) // _WINDOW, min(int(rmax), top) // _WINDOW
        b0 = (int(cmin) if right is None else min(int(cmin), right)) // _WINDOW
        b1 = (int(cmax) if right is None else min(int(cmax), right)) // _WINDOW
        wts = None
        if (a1 - a0 + 1) * (b1 - b0 + 1) <= 9:
            vals, wts = self._sample_block(k, row, col, a0, a1, b0, b1, want_w)
        else:  # spread-out points: one window at a time
            i0 = np.minimum(row.astype(np.int64), top)
            j0 = col.astype(np.int64) if right is None else np.minimum(col.astype(np.int64), right)
            wr, wc = i0 // _WINDOW, j0 // _WINDOW
            ncol = int(wc.max()) + 1
            keys, inverse = np.unique(wr * ncol + wc, return_inverse=True)
            order = np.argsort(inverse, kind="stable")
            bounds = np.searchsorted(inverse[order], np.arange(len(keys) + 1))
            vals = np.empty(row.shape, np.float32)
            for n, key in enumerate(keys):
                m = order[bounds[n]:bounds[n + 1]]
                a, b = int(key // ncol), int(key % ncol)
                vals[m], wm = self._sample_block(k, row[m], col[m], a, a, b, b, want_w)
                if wm is not None:
                    if wts is None:
                        wts = np.ones(row.shape, np.float32)
                    wts[m] = wm
        if sel is None:
            return vals, wts
        out[sel] = vals
        if wts is not None:
            w_all = np.ones(out.shape, np.float32)
            w_all[sel] = wts
            wts = w_all
        return out, wts

    def _heights(self, k: int, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """Heights from layers ``k, k+1, ...``: layer ``k`` where it has a value, cross-faded
        into the coarser surface over its blend band, the coarser surface elsewhere."""
        last = k + 1 >= len(self._layers)
        vals, wts = self._sample_layer(k, lat, lon, want_w=not last
                                       and self._layers[k].blend_px > 0)
        if last:
            return vals
        need = np.isnan(vals)
        if wts is not None:
            need |= wts < 1.0
        if not need.any():
            return vals
        idx = np.flatnonzero(need)
        low = self._heights(k + 1, lat[idx], lon[idx])
        fine = vals[idx]
        if wts is None:
            vals[idx] = low
        else:
            mixed = low + wts[idx] * (fine - low)
            vals[idx] = np.where(np.isnan(fine), low, np.where(np.isnan(low), fine, mixed))
        return vals

    def heights_m(self, lat_deg: np.ndarray, lon_deg: np.ndarray, *,
                  min_pixel_deg: float | None = None) -> np.ndarray:
        """Bilinear heights above the 1737.4 km sphere at ground points.

        At each point the finest layer with a value answers, cross-faded into the coarser
        surface over its blend band (see ``blend_px`` of :class:`Dem`).

        Parameters
        ----------
        lat_deg, lon_deg : array_like, same shape (any)
            Planetocentric latitude and east longitude, deg (longitudes in any convention,
            wrapped modulo 360).
        min_pixel_deg : float, optional
            Leave out layers with pixels finer than this (deg, north-south) wherever a layer
            at least this coarse has a value (the finer ones answer only where none of those
            has one): the DEM as seen at that resolution, for a block-mean pyramid built on a
            coarser grid (:mod:`lunanet.render.real`). ``None``: every layer.

        Returns
        -------
        numpy.ndarray of float32, same shape
            Heights, m; NaN where no file covers the point (or the covering pixel is nodata),
            and where an input is not finite.
        """
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        if lat.shape != lon.shape:
            lat, lon = np.broadcast_arrays(lat, lon)
        shape = lat.shape
        lat = lat.reshape(-1)
        lon = lon.reshape(-1)
        k0 = 0
        if min_pixel_deg is not None:
            k0 = next((k for k, lay in enumerate(self._layers)
                       if lay.dlat >= float(min_pixel_deg) * (1 - 1e-9)), len(self._layers))
        if k0 == 0:
            out = self._heights(0, lat, lon)  # NaN inputs give NaN
        else:
            out = (self._heights(k0, lat, lon) if k0 < len(self._layers)
                   else np.full(lat.shape, np.nan, np.float32))
            miss = np.flatnonzero(np.isnan(out) & np.isfinite(lat) & np.isfinite(lon))
            if miss.size:
                out[miss] = self._heights(0, lat[miss], lon[miss])
        return out.reshape(shape)

    def layers(self) -> list[dict]:
        """The layers, finest first: ``dlat_deg``, ``dlon_deg`` (pixel, deg), ``lat_max_deg``,
        ``lon_min_deg`` (grid origin: north edge of row 0, west edge of column 0, deg),
        ``pixel_m`` (north-south pixel, m), ``blend_px`` (blend band, own pixels) and
        ``files`` (indices into :attr:`files` and :meth:`bounds_deg`)."""
        out = []
        for n, lay in enumerate(self._layers):
            out.append({
                "dlat_deg": float(lay.dlat), "dlon_deg": float(lay.dlon),
                "lat_max_deg": float(lay.lat_top), "lon_min_deg": float(lay.lon_left),
                "pixel_m": float(np.radians(lay.dlat) * moon.RADIUS_M),
                "blend_px": float(lay.blend_px),
                "files": [k for k, m in enumerate(self._layer_of) if m == n],
            })
        return out

    def layers_in_box(self, lat_min: float, lat_max: float, lon_min: float,
                      lon_max: float) -> list[int]:
        """Indices (finest first, as :meth:`layers`) of the layers with a file overlapping a
        latitude-longitude box.

        Parameters
        ----------
        lat_min, lat_max : float
            Latitude range, deg.
        lon_min, lon_max : float
            East-longitude range, deg (``lon_max`` may exceed 180 for a box across the
            antimeridian; a span of 360 or more is every longitude).
        """
        span = float(lon_max) - float(lon_min)
        hit = set()
        for k, e in enumerate(self._extents):
            if e.lat_south > lat_max or e.lat_north < lat_min:
                continue
            if span < 360.0 and e.lon_span < 360.0 - 1e-9 and not (
                    (e.lon_west - lon_min) % 360.0 <= span
                    or (lon_min - e.lon_west) % 360.0 <= e.lon_span):
                continue
            hit.add(self._layer_of[k])
        return sorted(hit)

    def covers(self, lat_deg: np.ndarray, lon_deg: np.ndarray, *,
               layer: int | None = None) -> np.ndarray:
        """Whether some file's area (pixel edges included) contains each point.

        Parameters
        ----------
        lat_deg, lon_deg : array_like, same shape
            Planetocentric latitude and east longitude, deg.
        layer : int, optional
            Only the files of this layer (index into :meth:`layers`); default all files.

        Returns
        -------
        numpy.ndarray of bool, same shape
        """
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat, lon = np.broadcast_arrays(lat, lon)
        out = np.zeros(lat.shape, dtype=bool)
        with np.errstate(invalid="ignore"):
            for k, e in enumerate(self._extents):
                if layer is not None and self._layer_of[k] != layer:
                    continue
                inside = (lat >= e.lat_south) & (lat <= e.lat_north)
                if e.lon_span < 360.0 - 1e-9:
                    inside &= np.mod(lon - e.lon_west, 360.0) <= e.lon_span
                out |= inside & np.isfinite(lon)
        return out

    def resolved_pixel_m_at(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """Size (m) of the finest relief the DEM holds at each point: the north-south pixel
        of the finest file containing it, times that file's detail factor
        (:data:`GLD100_256PPD_DETAIL_FACTOR` for the GLD100 256 px/deg blocks, else 1).

        Where several resolutions join (256 px/deg blocks over 64 px/deg bands) the size of
        crater the DEM shows depends on the place, not on the finest file. Points that no file
        contains get the coarsest layer's value (they have no surface of their own).

        Parameters
        ----------
        lat_deg, lon_deg : array_like, same shape
            Planetocentric latitude and east longitude, deg.

        Returns
        -------
        numpy.ndarray of float, same shape
        """
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat, lon = np.broadcast_arrays(lat, lon)
        detail = getattr(self, "_detail", None) or [1.0] * len(self._extents)
        size = [float(np.radians(e.dlat) * moon.RADIUS_M) * f
                for e, f in zip(self._extents, detail, strict=True)]
        order = sorted(range(len(size)), key=lambda k: self._extents[k].dlat)  # finest first
        out = np.full(lat.shape, size[order[-1]])
        todo = np.ones(lat.shape, dtype=bool)
        with np.errstate(invalid="ignore"):
            for k in order:
                e = self._extents[k]
                here = todo & (lat >= e.lat_south) & (lat <= e.lat_north)
                if e.lon_span < 360.0 - 1e-9:
                    here &= np.mod(lon - e.lon_west, 360.0) <= e.lon_span
                out[here] = size[k]
                todo &= ~here
        return out

    def check_covers(self, lat_deg: np.ndarray, lon_deg: np.ndarray, *,
                     what: str = "the ground") -> None:
        """Raise a one-line :class:`~lunanet.errors.DataNotFoundError` unless every point is
        covered (:meth:`covers`); the message says what the DEM covers and how to get more.

        Parameters
        ----------
        lat_deg, lon_deg : array_like, same shape
            Planetocentric latitude and east longitude, deg.
        what : str
            What the points are, for the message (e.g. ``"the ground track"``).
        """
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        ok = self.covers(lat, lon)
        if ok.all():
            return
        lat_b, lon_b = np.broadcast_arrays(lat, lon)
        k = int(np.flatnonzero(~ok.reshape(-1))[0])
        boxes = "; ".join(f"lat {a:g}..{b:g}, lon {c:g}..{d:g}" for a, b, c, d in
                          self.bounds_deg()[:6])
        more = f" and {len(self._extents) - 6} more" if len(self._extents) > 6 else ""
        raise DataNotFoundError(
            f"the DEM ({self.source}: {boxes}{more} deg) does not cover {what}: "
            f"{int((~ok).sum())} of {ok.size} points outside, e.g. lat "
            f"{lat_b.reshape(-1)[k]:.3f}, lon {lon_b.reshape(-1)[k]:.3f} deg. " + _fix_hint()
        )

    def bounds_deg(self) -> list[tuple[float, float, float, float]]:
        """``(lat_min, lat_max, lon_min, lon_max)`` of each file, deg.

        ``lon_min`` is in [-180, 180); ``lon_max = lon_min + span`` may exceed 180 for a file
        that crosses the antimeridian.
        """
        out = []
        for e in self._extents:
            west = (e.lon_west + 180.0) % 360.0 - 180.0
            if abs(west - 180.0) < 1e-9:
                west = -180.0
            out.append((float(e.lat_south), float(e.lat_north), float(west),
                        float(west + e.lon_span)))
        return out

    def info(self) -> dict:
        """JSON-ready summary.

        Keys: ``source``, ``dir``, ``files`` (names), ``pixel_m`` (finest), ``bounds`` (list
        of ``[lat_min, lat_max, lon_min, lon_max]`` per file, deg, after any registration
        correction), ``left_out`` (names), ``layers`` (finest first: ``px_per_deg``,
        ``pixel_m``, ``blend_px`` (own pixels; 0 for the coarsest), ``files``), ``blend_px``
        (the setting) and ``registration``: ``None``, or for files recognised as the GLD100
        256 px/deg product (:func:`is_gld100_256ppd`) the ``product``, the ``files`` corrected, the
        ``shift_px`` applied per file (``north_px``, ``east_px`` in 1/256 deg pixels, the same
        in m, and whether it was ``measured`` for that block) and ``measured_by`` (how; see
        :data:`GLD100_256PPD_BLOCK_SHIFT_PX`).
        """
        names = [os.path.basename(f) for f in self.files]
        reg = None
        if self.registered:
            px_m = float(np.radians(1.0 / 256.0) * moon.RADIUS_M)
            shifts = {}
            for f in self.registered:
                north, east = gld100_256ppd_shift_px(f)
                shifts[os.path.basename(f)] = {
                    "north_px": north, "east_px": east,
                    "north_m": round(north * px_m, 1), "east_m": round(east * px_m, 1),
                    "measured": os.path.basename(f) in GLD100_256PPD_BLOCK_SHIFT_PX,
                }
            reg = {
                "product": _GLD256_PRODUCT,
                "files": [os.path.basename(f) for f in self.registered],
                "shift_px": shifts,
                "measured_by": (
                    "benchmarks/dem_registration.py: per train/validation block, the shift "
                    "minimising the rms between its 4x4 block mean and the 64 px/deg GLD100 "
                    "bands (whole pixels: five blocks +1 N -1 E, S45_S30_W180_W165 +2 N -1 E); "
                    "a block not measured (the held-out test block) gets the median, +1 N -1 E"
                ),
            }
        return {
            "source": self.source,
            "dir": self.directory,
            "files": names,
            "pixel_m": round(self.pixel_m, 3),
            "bounds": [list(b) for b in self.bounds_deg()],
            "left_out": [os.path.basename(f) for f in self.left_out],
            "layers": [{
                "px_per_deg": round(1.0 / lay["dlat_deg"], 6),
                "pixel_m": round(lay["pixel_m"], 3),
                "blend_px": round(lay["blend_px"], 3),
                "files": [names[k] if k < len(names) else "array" for k in lay["files"]],
            } for lay in self.layers()],
            "blend_px": self.blend_px,
            "registration": reg,
        }


# ---------------------------------------------------------------------------------------------
# Finding the files
# ---------------------------------------------------------------------------------------------


def _tifs(path: Path) -> list[Path]:
    """The GeoTIFFs of a path: the file itself, or those of a folder and of its immediate
    subfolders (one level; names starting with ``.`` skipped, e.g. download staging), sorted
    by their path relative to the folder."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        return []

    def tifs_in(folder: Path) -> list[Path]:
        return [p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                and p.suffix.lower() in (".tif", ".tiff")]

    out = tifs_in(path)
    for sub in path.iterdir():
        if sub.is_dir() and not sub.name.startswith("."):
            out.extend(tifs_in(sub))
    return sorted(out, key=lambda p: p.relative_to(path).as_posix())


def _named_dem(p: Path, source: str, verify: bool, problem: Callable[[Path, str], str]
               ) -> tuple[list[Path], str, Path]:
    """The GeoTIFFs at a path the user named (``files, source, folder``); ``problem(p, what)``
    is the error message when there are none."""
    files = _tifs(p)
    if not files:
        what = "does not exist" if not p.exists() else "holds no .tif/.tiff file"
        raise DataNotFoundError(problem(p, what))
    if verify:
        _verify_known(files)
    return files, source, p if p.is_dir() else p.parent


def _verify_known(files: list[Path]) -> None:
    """Check the pixels of files named like a GLD100 band file, and the bytes of files named
    like a GLD100 256 px/deg block, against their known SHA-256."""
    from lunanet.render import mosaic

    by_name = {_band_name(64, band): (f"band {band}", digest) for band, digest in
               PDS_BAND_PIXEL_SHA256.items()}
    by_name.update({name: ("region shipped in the package", digest)
                    for name, (_, digest) in SHIPPED_FILES.items()})
    for p in files:
        if p.name in GLD100_256PPD_FILES:
            want = GLD100_256PPD_FILES[p.name]
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
            if h.hexdigest() != want:
                raise ImageError(
                    f"{p}: its SHA-256 is {h.hexdigest()}, expected {want} for the GLD100 "
                    "256 px/deg block of that name (shared/data/real/README.md section 4): "
                    "the file is corrupt or a different product; replace it"
                )
        if p.name in by_name:
            band, digest = by_name[p.name]
            got = mosaic.pixel_sha256(p)
            if got != digest:
                raise ImageError(
                    f"{p}: its pixels have SHA-256 {got}, expected {digest} for GLD100 "
                    f"{band}: the file is corrupt or a different product; replace it (or "
                    "delete it to have it fetched again)"
                )


def _fix_hint() -> str:
    return (
        f"Fix: put the GLD100 band files ({', '.join(sorted(DEM_FILES))}) or any "
        f"simple-cylindrical lunar DEM GeoTIFF in a folder and set {ENV_DEM_DIR}=that folder "
        "(or pass it as the DEM path), or go online and run lunanet.render.dem.fetch_dem() to "
        f"download it into the user cache {dem_cache_dir()}."
    )


def find_dem_files(
    dem_dir: str | os.PathLike | None = None,
    *,
    fetch: bool | None = None,
    verify: bool = False,
) -> tuple[list[Path], str, Path]:
    """The DEM GeoTIFFs to use, how they were found, and their folder.

    Parameters
    ----------
    dem_dir : path-like, optional
        Explicit GeoTIFF or folder of GeoTIFFs (``*.tif``, ``*.tiff``). A folder's immediate
        subfolders are read too (one level, names starting with ``.`` skipped), so a DEM of
        several resolutions is one folder holding, e.g., ``gld100_dem/`` (the 64 px/deg bands;
        its 8 px/deg overview is left out by :class:`Dem`) and ``gld100_dem_256ppd/`` (the
        256 px/deg blocks), as links or copies; a folder of links to files works as well.
        (One path rather than a list, so that ``$LUNANET_DEM_DIR``, ``--dem-dir``, the user
        cache and the world cache keyed by folder all take a multi-resolution DEM as they
        are.)
    fetch : bool, optional
        ``True``: download the full DEM into the user cache (:func:`fetch_dem`) when neither
        an explicit path, ``$LUNANET_DEM_DIR`` nor the cache has one, before falling back to
        the shipped region. ``False``: never download. ``None`` (default): download only if
        not even the shipped region is there, and not when ``$LUNANET_NO_FETCH`` is set.
    verify : bool
        Also check the pixels of files named like the GLD100 band files against
        :data:`PDS_BAND_PIXEL_SHA256` (reads each whole file: about a second per band), those
        named like the shipped regions against :data:`SHIPPED_FILES`, and
        the bytes of files named like the GLD100 256 px/deg blocks against
        :data:`GLD100_256PPD_FILES`. The
        georeference of every file is always checked when the :class:`Dem` is made; a
        truncated file raises :class:`~lunanet.errors.ImageError` when read.

    Returns
    -------
    files : list of Path
    source : str
        ``"explicit path"``, ``"LUNANET_DEM_DIR"``, ``"user cache"``, ``"fetched"`` or
        ``"shipped region"``.
    folder : Path

    Raises
    ------
    DataNotFoundError
        An explicit path or ``$LUNANET_DEM_DIR`` holds no GeoTIFF, or nothing was found
        anywhere; the message names every place looked in and how to fix it.
    ImageError
        A file named like a GLD100 file has the wrong size (or hash).
    """
    looked: list[str] = []
    if dem_dir is not None:
        return _named_dem(Path(dem_dir).expanduser(), "explicit path", verify, lambda p, what: (
            f"the given DEM path {p} {what}; give a DEM GeoTIFF or a folder holding one "
            f"(e.g. the GLD100 band files gld100_64ppd_S50_N50_*.tif)"))
    env = os.environ.get(ENV_DEM_DIR)
    if env:
        return _named_dem(Path(env).expanduser(), ENV_DEM_DIR, verify, lambda p, what: (
            f"{ENV_DEM_DIR}={p} {what}; point it at a DEM GeoTIFF or a folder holding one "
            f"(e.g. the GLD100 band files gld100_64ppd_S50_N50_*.tif), or unset it to use "
            f"the user cache {dem_cache_dir()} or the shipped region"))
    looked.append(f"${ENV_DEM_DIR}: not set")
    cache = dem_cache_dir()
    files = _tifs(cache)
    if files:
        if verify:
            _verify_known(files)
        return files, "user cache", cache
    looked.append(f"user cache: {cache} (no .tif files)")
    no_fetch = bool(os.environ.get(ENV_NO_FETCH))
    if fetch:
        return fetch_dem(target=cache), "fetched", cache
    shipped = [p for p in shipped_region_paths() if p.is_file()]
    if shipped:
        if verify:
            _verify_known(shipped)
        return shipped, "shipped region", shipped[0].parent
    looked.append(f"shipped region: {', '.join(map(str, shipped_region_paths()))} (missing "
                  "from this installation)")
    if fetch is None and not no_fetch:
        try:
            return fetch_dem(target=cache), "fetched", cache
        except DataNotFoundError as exc:
            looked.append(f"download: {exc}")
    else:
        looked.append(f"download: disabled ({ENV_NO_FETCH} is set)" if fetch is None
                      else "download: disabled (fetch=False)")
    raise DataNotFoundError("no lunar DEM found. Looked in: " + "; ".join(looked) + ". "
                            + _fix_hint())


def load_dem(
    dem_dir: str | os.PathLike | None = None,
    *,
    fetch: bool | None = None,
    verify: bool = False,
    max_pixel_ratio: float | None = 4.0,
    cache_mb: float = 128.0,
    blend_px: float = 16.0,
    register: bool = True,
) -> Dem:
    """Find the DEM (see :func:`find_dem_files` for the order) and open it.

    A folder may hold GeoTIFFs of several resolutions, directly or in its immediate
    subfolders (e.g. the 64 px/deg bands and the 256 px/deg blocks): the finest covering one
    answers at each point, blended into the coarser one at its edge (:class:`Dem`). A folder
    holding a single block is a DEM of its own (:meth:`Dem.bounds_deg` is that block).

    Parameters
    ----------
    dem_dir : path-like, optional
        Explicit GeoTIFF or folder.
    fetch, verify : bool
        As :func:`find_dem_files`.
    max_pixel_ratio, cache_mb, blend_px : float
        As :class:`Dem`.
    register : bool
        As :class:`Dem` (correct the GLD100 256 px/deg blocks' registration).

    Returns
    -------
    Dem

    Raises
    ------
    DataNotFoundError
        Nothing found (the one-line message says where to put what).
    ImageError
        A file found is not a simple-cylindrical lunar DEM.
    ConfigError
        Bad ``max_pixel_ratio`` or ``blend_px``.
    """
    files, source, folder = find_dem_files(dem_dir, fetch=fetch, verify=verify)
    return Dem(files, source=source, directory=folder, max_pixel_ratio=max_pixel_ratio,
               cache_mb=cache_mb, blend_px=blend_px, register=register)


# ---------------------------------------------------------------------------------------------
# Downloading
# ---------------------------------------------------------------------------------------------


def _band_name(ppd: int, band: str) -> str:
    return f"gld100_{ppd}ppd_S50_N50_{band}.tif"


def fetch_dem(
    *,
    base_url: str | None = None,
    target: str | os.PathLike | None = None,
    progress: bool = False,
) -> list[Path]:
    """Download the GLD100 band files into the user cache, verified.

    Parameters
    ----------
    base_url : str, optional
        Mirror of the four :data:`DEM_FILES` GeoTIFFs (default ``$LUNANET_DEM_URL``); each is
        checked against its known SHA-256. Without a mirror, the official PDS product
        (:data:`PDS_IMG_URL`, 531 MB) is downloaded, its label and size checked, and it is
        decoded into the band files, whose pixels are checked against
        :data:`PDS_BAND_PIXEL_SHA256`.
    target : path-like, optional
        Destination folder (default :func:`dem_cache_dir`).
    progress : bool
        Show a download progress bar.

    Returns
    -------
    list of Path
        The band files in ``target``.

    Raises
    ------
    DataNotFoundError
        Download failed (network, HTTP error, wrong size, checksum or decoded content); the
        message says which file from where. Nothing is left in ``target`` then.
    """
    import pooch

    target = Path(target) if target is not None else dem_cache_dir()
    target.mkdir(parents=True, exist_ok=True)
    base = base_url or os.environ.get(ENV_DEM_URL)
    staging = Path(tempfile.mkdtemp(prefix=".download-", dir=target))
    try:
        if base:
            if not base.endswith("/"):
                base += "/"
            names = sorted(DEM_FILES)
            for name in names:
                url = base + name
                try:
                    # pooch downloads to a temporary file and keeps it only if the hash matches.
                    pooch.retrieve(url=url, known_hash=f"sha256:{DEM_FILES[name][1]}",
                                   fname=name, path=staging, progressbar=progress)
                except Exception as exc:
                    raise DataNotFoundError(
                        f"download of {name} from {url} failed ({type(exc).__name__}: {exc}); "
                        f"set {ENV_DEM_URL} to a base URL holding {', '.join(names)}"
                    ) from exc
        else:
            url = PDS_IMG_URL
            img_name = url.rsplit("/", 1)[-1]
            try:
                img = Path(pooch.retrieve(url=url, known_hash=None, fname=img_name, path=staging,
                                          progressbar=progress))
            except Exception as exc:
                raise DataNotFoundError(
                    f"download of {img_name} from {url} failed ({type(exc).__name__}: {exc}); "
                    f"or set {ENV_DEM_URL} to a mirror of the GLD100 band GeoTIFFs"
                ) from exc
            try:
                names = [p.name for p in convert_pds_img(img, staging)]
            except (ImageError, DataNotFoundError) as exc:
                raise DataNotFoundError(f"the download from {url} is not usable: {exc}") from exc
            img.unlink()
        out = []
        for name in names:
            os.replace(staging / name, target / name)
            out.append(target / name)
        return out
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _pds_label(path: Path) -> dict[str, str]:
    """KEY = VALUE pairs of a PDS3 attached label (first occurrence of each key; units and
    quotes stripped)."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16).decode("ascii", errors="replace")
    if not head.startswith("PDS_VERSION_ID"):
        raise ImageError(f"{path} does not start with a PDS3 label (PDS_VERSION_ID)")
    out: dict[str, str] = {}
    for line in head.splitlines():
        if line.strip() == "END":
            break
        m = re.match(r"\s*(\^?[A-Z][A-Z0-9_]*)\s*=\s*(.*?)\s*$", line)
        if m and m.group(1) not in out:
            out[m.group(1)] = re.sub(r"\s*<[^>]*>\s*$", "", m.group(2)).strip("\"'")
    return out


def convert_pds_img(
    img: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    band_pixel_sha256: dict[str, str] | None = None,
    img_bytes: int | None = None,
) -> list[Path]:
    """Decode a GLD100 PDS3 ``.IMG`` into the four 50S-50N band GeoTIFFs, verified.

    The product is a global equirectangular grid: image line ``k`` (0-based) is centred at
    latitude ``90 - (k + 0.5) / ppd``, sample ``s`` at east longitude ``(s + 0.5) / ppd``
    (``MAXIMUM_LATITUDE = 90``, ``WESTERNMOST_LONGITUDE = 0``, projection offsets
    ``90 ppd - 0.5`` lines and ``-0.5`` samples, the LROC November 2011 convention). The bands
    keep lines ``40 ppd ... 140 ppd - 1`` and re-order the longitudes to -180..180.

    Parameters
    ----------
    img : path-like
        The ``.IMG`` file (attached label).
    out_dir : path-like
        Folder for ``gld100_{ppd}ppd_S50_N50_{W180_W090,W090_E000,E000_E090,E090_E180}.tif``.
    band_pixel_sha256 : dict, optional
        Expected SHA-256 of each band's little-endian int16 pixels, keyed by band
        (``"W180_W090"``, ...); default from :data:`PDS_PRODUCTS` for the label's resolution.
    img_bytes : int, optional
        Expected file size; default from :data:`PDS_PRODUCTS`.

    Returns
    -------
    list of Path

    Raises
    ------
    ImageError
        The label is not that of an equirectangular 16-bit LSB global lunar grid, the file
        size is wrong, or a band's pixels fail their checksum (nothing is written then).
    """
    from lunanet.render import mosaic

    img = Path(img)
    lab = _pds_label(img)

    def num(key: str) -> float:
        try:
            return float(lab[key])
        except (KeyError, ValueError):
            raise ImageError(f"{img}: PDS label has no numeric {key}") from None

    rec = int(num("RECORD_BYTES"))
    lines, samples = int(num("LINES")), int(num("LINE_SAMPLES"))
    ppd = int(round(num("MAP_RESOLUTION")))
    checks = [
        (lab.get("SAMPLE_TYPE") in ("LSB_INTEGER", "PC_INTEGER"), "SAMPLE_TYPE LSB_INTEGER"),
        (num("SAMPLE_BITS") == 16, "SAMPLE_BITS 16"),
        (lab.get("MAP_PROJECTION_TYPE") == "EQUIRECTANGULAR", "EQUIRECTANGULAR"),
        (abs(num("A_AXIS_RADIUS") * 1000.0 - moon.RADIUS_M) < 1.0, "A_AXIS_RADIUS 1737.4 km"),
        (lines == 180 * ppd and samples == 360 * ppd, f"a global grid of {ppd} px/deg"),
        (num("MAXIMUM_LATITUDE") == 90.0 and num("WESTERNMOST_LONGITUDE") == 0.0,
         "MAXIMUM_LATITUDE 90, WESTERNMOST_LONGITUDE 0"),
        (abs(num("LINE_PROJECTION_OFFSET") - (90 * ppd - 0.5)) < 1e-6
         and abs(num("SAMPLE_PROJECTION_OFFSET") + 0.5) < 1e-6,
         "projection offsets 90 ppd - 0.5 and -0.5 px"),
        (ppd > 0, "a positive MAP_RESOLUTION"),
    ]
    for ok, what in checks:
        if not ok:
            raise ImageError(f"{img}: PDS label does not describe {what}; this is not the "
                             "GLD100 product this reader decodes")
    offset = (int(num("^IMAGE")) - 1) * rec
    known = PDS_PRODUCTS.get(ppd)
    if known is None and (band_pixel_sha256 is None or img_bytes is None):
        raise ImageError(f"{img}: no known checksums for a {ppd} px/deg GLD100 product "
                         f"(known: {sorted(PDS_PRODUCTS)} px/deg); its content cannot be verified")
    expect_bytes = img_bytes if img_bytes is not None else known[0]
    if band_pixel_sha256 is None:
        band_pixel_sha256 = known[1]
    if img.stat().st_size != expect_bytes or expect_bytes < offset + lines * samples * 2:
        raise ImageError(f"{img} has {img.stat().st_size} bytes, expected {expect_bytes}: the "
                         "download is truncated or a different product")
    data = np.memmap(img, dtype="<i2", mode="r", offset=offset, shape=(lines, samples))
    rows = slice(40 * ppd, 140 * ppd)
    cuts = {}
    for band, lon_w in _BANDS:
        s0 = int(round((lon_w % 360.0) * ppd))
        arr = np.ascontiguousarray(data[rows, s0:s0 + 90 * ppd])
        got = hashlib.sha256(arr.astype("<i2", copy=False).tobytes()).hexdigest()
        if got != band_pixel_sha256[band]:
            raise ImageError(f"{img}: decoded pixels of band {band} have SHA-256 {got}, "
                             f"expected {band_pixel_sha256[band]}: the download is corrupt")
        cuts[band] = (arr, lon_w)
    del data
    out_dir = Path(out_dir)
    out = []
    for band, (arr, lon_w) in cuts.items():
        path = out_dir / _band_name(ppd, band)
        mosaic.write_dem_geotiff(
            path, arr, lat_max_deg=50.0, lon_min_deg=lon_w, deg_per_px=1.0 / ppd,
            tags={"SOURCE_PRODUCT": lab.get("PRODUCT_ID", "GLD100"),
                  "HEIGHT_DATUM": "metres above a sphere of radius 1737400 m"},
        )
        out.append(path)
    return out
