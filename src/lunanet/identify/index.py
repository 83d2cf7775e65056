"""The catalog index of lost-in-space identification: every catalog crater pair within reach.

A camera frame sees craters at most a frame's diagonal apart, so the index holds every pair of
catalog craters closer than :data:`DEFAULT_MAX_SEPARATION_KM` on the sphere (about 720,000 pairs
for the 24,520 craters of the merged catalog), each with

* its 3-D baseline ``c_J - c_I`` (km, MCMF), looked up by a KD-tree when the attitude is known
  (:attr:`CatalogIndex.baseline_tree`);
* its rotation-invariant shape ``(ln s, ln D_I, ln D_J)`` (separation and both diameters, km),
  looked up by a second KD-tree when it is not (:attr:`CatalogIndex.shape_tree`);
* the projective pair invariants of its two rims (:func:`lunanet.identify.invariants
  .catalog_pair_invariants`).

Building it (finding the pairs) takes a few seconds; the pairs are cached on disk under a hash
of the catalog (positions, diameters, rim heights) and of the index parameters, so a changed
catalog gets a new index and an unchanged one is loaded in well under a second (the KD-trees
are rebuilt in memory from the cached arrays). Each file also stores a checksum of its own
content (the pairs), checked on every read: a damaged or planted file is rebuilt, with a note
on stderr, and never used. The cache folder is
``$LUNANET_CACHE_DIR/identify`` when that variable is set, else ``<platformdirs user cache
dir>/lunanet/identify`` (as for the DEM, :func:`lunanet.render.dem.dem_cache_dir`).

This is the "geometric hashing" idea (Lamdan & Wolfson 1988): a table of every model feature
pair built once, looked up by the features measured in the image, each hit voting for a pose.

References
----------
Lamdan, Y., Wolfson, H. J. (1988), "Geometric hashing: a general and efficient model-based
recognition scheme", Proc. 2nd ICCV, 238-249.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lunanet.catalog import CraterCatalog, load_catalog
from lunanet.catalog.data import ENV_CACHE_DIR
from lunanet.errors import ConfigError
from lunanet.identify.invariants import catalog_pair_invariants

__all__ = [
    "BAND_MAX_PAIRS",
    "BAND_MIN_DIAMETER_PX",
    "DEFAULT_MAX_DIAMETER_KM",
    "DEFAULT_MAX_SEPARATION_KM",
    "INDEX_VERSION",
    "SHAPE_SCALE",
    "CatalogIndex",
    "band_catalog",
    "build_index",
    "catalog_sha256",
    "index_cache_dir",
    "load_index",
    "verify_cache",
]

INDEX_VERSION = 1
"""Version of the cached index layout (part of the hash: a new layout is a new file)."""

DEFAULT_MAX_SEPARATION_KM = 170.0
"""Longest pair kept, km on the sphere: a 256 px, 70 deg frame from 120 km spans 168 km
across (238 km corner to corner; the few longer pairs are not needed)."""

DEFAULT_MAX_DIAMETER_KM = 200.0
"""Largest crater kept, km: bigger rims do not fit in a frame from the default altitudes."""

SHAPE_SCALE = np.array([0.11, 0.36, 0.36])
"""Axis scale of :attr:`CatalogIndex.shape_tree` keys ``(ln s, ln D_I, ln D_J)``: a query
radius of 1 is the ellipsoid of the default tolerances of :class:`lunanet.identify
.IdentifyConfig` for a 50 km pair of 10 km craters (11 % in separation, 36 % in each
diameter)."""


BAND_MIN_DIAMETER_PX = 7.0
"""Smallest rim an altitude band's index keeps: its diameter in pixels from the band's top
altitude (:func:`band_catalog`). 7 px at 128 km is 4.9 km with the default camera (focal
182.8 px), so the whole Head + Povilaitis catalog (5 km and more) stays in the 64-128 km band,
its index unchanged; the detectors rarely find smaller rims at those heights."""

BAND_MAX_PAIRS = 5_000_000
"""Most pairs an index may hold (about 40 MB of pair rows, a few hundred MB with its trees
and invariants): where a band would hold more, its smallest craters are left out."""


_BANDS: dict[tuple, tuple[CraterCatalog, CraterCatalog, np.ndarray]] = {}
_BANDS_LOCK = threading.Lock()


def band_catalog(catalog: CraterCatalog, focal_px: float, altitude_m: float, *,
                 min_diameter_px: float = BAND_MIN_DIAMETER_PX,
                 max_pairs: int = BAND_MAX_PAIRS,
                 max_separation_km: float = DEFAULT_MAX_SEPARATION_KM
                 ) -> tuple[CraterCatalog, np.ndarray | None]:
    """The craters a lost-in-space index for frames at ``altitude_m`` keeps, by scale band.

    A dense map (LU1319381: 731,819 craters of 1 km and more) cannot hold every pair within a
    frame's reach (some 640 million). A frame sees its rims at a scale set by its altitude, so
    the index is built per altitude band (powers of two: ..., 32-64, 64-128, 128-256 km), each
    keeping the craters whose rim, seen from the band's top, spans at least
    ``min_diameter_px``; where that still makes more than ``max_pairs`` pairs (estimated from
    the crater count and the cap of ``max_separation_km``), the band keeps only its largest
    craters. Bands are memoised per catalog object, so each band's index is found once.

    Parameters
    ----------
    catalog : CraterCatalog
    focal_px : float
        Camera focal length, px.
    altitude_m : float
        Approximate altitude of the frame, m (> 0).
    min_diameter_px, max_pairs, max_separation_km
        As above.

    Returns
    -------
    (CraterCatalog, numpy.ndarray or None)
        The band's catalog and its rows in ``catalog`` (``ids`` of the band's catalog are
        positions in these rows); ``(catalog, None)`` when the band keeps every crater.
    """
    if not (math.isfinite(altitude_m) and altitude_m > 0 and math.isfinite(focal_px)
            and focal_px > 0):
        return catalog, None
    top_km = 2.0 ** math.ceil(math.log2(max(float(altitude_m) / 1e3, 1.0)))
    d_min = float(min_diameter_px) * top_km / float(focal_px)
    d = np.asarray(catalog.diameter_km, dtype=float)
    frac = (1.0 - math.cos(max_separation_km * 1e3 / 1_737_400.0)) / 2.0  # cap / sphere
    n_max = max(2, int(math.sqrt(2.0 * max_pairs / frac)))
    if np.count_nonzero(d >= d_min) > n_max:
        d_min = float(np.partition(d, len(d) - n_max)[len(d) - n_max])
    key = (id(catalog), round(d_min, 9))
    with _BANDS_LOCK:
        hit = _BANDS.get(key)
    if hit is not None and hit[0] is catalog:
        return hit[1], hit[2]
    rows = np.flatnonzero(d >= d_min)
    if len(rows) == len(d):
        return catalog, None
    band = catalog.subset(rows)
    with _BANDS_LOCK:
        _BANDS[key] = (catalog, band, rows)
        while len(_BANDS) > 8:
            _BANDS.pop(next(iter(_BANDS)))
    return band, rows


def index_cache_dir() -> Path:
    """Folder of cached indexes: ``$LUNANET_CACHE_DIR/identify``, else the user cache's
    ``lunanet/identify``."""
    from lunanet.catalog.data import user_cache_dir

    return user_cache_dir("identify")


def catalog_sha256(catalog: CraterCatalog, *, max_separation_km: float = DEFAULT_MAX_SEPARATION_KM,
                   max_diameter_km: float = DEFAULT_MAX_DIAMETER_KM) -> str:
    """Hex SHA-256 of what an index depends on: the craters' latitudes, longitudes, diameters
    and rim heights (float64 bytes), the index parameters and :data:`INDEX_VERSION`."""
    h = hashlib.sha256()
    h.update(f"lunanet-identify-index v{INDEX_VERSION} {float(max_separation_km)!r} "
             f"{float(max_diameter_km)!r} n={len(catalog)}".encode())
    for arr in (catalog.lat_deg, catalog.lon_deg, catalog.diameter_km):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    if catalog.heights_m is None:
        h.update(b"sphere")
    else:
        h.update(np.ascontiguousarray(catalog.heights_m, dtype=np.float64).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class CatalogIndex:
    """Every catalog crater pair within :attr:`max_separation_km`, with lookup trees.

    Attributes
    ----------
    catalog : CraterCatalog
        The catalog indexed (rows are its rows).
    pairs : numpy.ndarray of int32, shape (P, 2)
        Catalog rows ``(I, J)``, ``I < J``; each unordered pair once.
    catalog_sha256 : str
        :func:`catalog_sha256` of the catalog and parameters.
    max_separation_km, max_diameter_km : float
        Index parameters.
    build_s : float
        Seconds spent building (finding the pairs) or loading (reading the cache), trees not
        included.
    source : str
        ``"built"``, ``"built and cached"`` or ``"cache"``.
    path : str or None
        The cache file (``None`` when not cached).
    """

    catalog: CraterCatalog = field(repr=False)
    pairs: np.ndarray = field(repr=False)
    catalog_sha256: str
    max_separation_km: float
    max_diameter_km: float
    build_s: float
    source: str
    path: str | None = None

    def __len__(self) -> int:
        return len(self.pairs)

    @cached_property
    def positions_km(self) -> np.ndarray:
        """MCMF rim-circle centres of the catalog, km, ``(N, 3)``."""
        return self.catalog.positions_m / 1000.0

    @cached_property
    def baseline_km(self) -> np.ndarray:
        """``c_J - c_I`` per pair, km, MCMF, ``(P, 3)``."""
        pos = self.positions_km
        return pos[self.pairs[:, 1]] - pos[self.pairs[:, 0]]

    @cached_property
    def separation_km(self) -> np.ndarray:
        """Chord length per pair, km, ``(P,)``."""
        return np.linalg.norm(self.baseline_km, axis=1)

    @cached_property
    def shape_key(self) -> np.ndarray:
        """``(ln s, ln D_I, ln D_J)`` per pair (km inside the logs), ``(P, 3)``."""
        d = self.catalog.diameter_km
        return np.stack([np.log(self.separation_km), np.log(d[self.pairs[:, 0]]),
                         np.log(d[self.pairs[:, 1]])], axis=-1)

    @cached_property
    def sorted_columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sorted separations (km) and first / second diameters (km) of the pairs: the
        marginals behind :meth:`expected_hits`."""
        d = self.catalog.diameter_km
        return (np.sort(self.separation_km), np.sort(d[self.pairs[:, 0]]),
                np.sort(d[self.pairs[:, 1]]))

    def expected_hits(self, s_lo: np.ndarray, s_hi: np.ndarray, di_lo: np.ndarray,
                      di_hi: np.ndarray, dj_lo: np.ndarray, dj_hi: np.ndarray) -> np.ndarray:
        """Rough number of pairs in a box of separation and diameters (km), from the
        marginals taken as independent (to rank lookups by how distinctive they are)."""
        n = max(len(self), 1)
        out = np.full(np.shape(s_lo), float(n))
        for col, lo, hi in zip(self.sorted_columns, (s_lo, di_lo, dj_lo), (s_hi, di_hi, dj_hi),
                               strict=True):
            out *= (np.searchsorted(col, hi) - np.searchsorted(col, lo)) / n
        return out

    @cached_property
    def invariants(self) -> np.ndarray:
        """Projective pair invariants ``(I_IJ, I_JI)`` of the two rims, ``(P, 2)``."""
        return catalog_pair_invariants(self.catalog.positions_m, self.catalog.radii_m,
                                       self.pairs)

    @cached_property
    def baseline_tree(self) -> cKDTree:
        """KD-tree over :attr:`baseline_km`."""
        return cKDTree(self.baseline_km, balanced_tree=False, compact_nodes=False)

    @cached_property
    def shape_tree(self) -> cKDTree:
        """KD-tree over :attr:`shape_key` divided by :data:`SHAPE_SCALE`."""
        return cKDTree(self.shape_key / SHAPE_SCALE, balanced_tree=False, compact_nodes=False)

    def info(self) -> dict:
        """Plain numbers for logs and JSON."""
        return {"pairs": len(self), "craters": len(self.catalog),
                "catalog_sha256": self.catalog_sha256,
                "max_separation_km": self.max_separation_km,
                "max_diameter_km": self.max_diameter_km, "build_s": self.build_s,
                "source": self.source, "path": self.path}


def _find_pairs(catalog: CraterCatalog, max_separation_km: float,
                max_diameter_km: float) -> np.ndarray:
    """Rows ``(I, J)``, ``I < J``, of craters at most ``max_separation_km`` apart (great
    circle) whose diameters are at most ``max_diameter_km``."""
    keep = np.flatnonzero(np.asarray(catalog.diameter_km) <= max_diameter_km)
    if len(keep) < 2:
        return np.empty((0, 2), dtype=np.int32)
    u = catalog.unit_vectors[keep]
    chord = 2.0 * np.sin(max_separation_km * 1e3 / 1_737_400.0 / 2.0)
    pairs = cKDTree(u).query_pairs(chord, output_type="ndarray")
    pairs = keep[pairs].astype(np.int32)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.ascontiguousarray(pairs[order])


def _check_params(max_separation_km: float, max_diameter_km: float) -> None:
    if not (np.isfinite(max_separation_km) and 0 < max_separation_km <= 1000):
        raise ConfigError(f"max_separation_km must be in (0, 1000] km; got {max_separation_km}")
    if not (np.isfinite(max_diameter_km) and max_diameter_km > 0):
        raise ConfigError(f"max_diameter_km must be a finite number > 0 km; got "
                          f"{max_diameter_km}")


def build_index(catalog: CraterCatalog, *, max_separation_km: float = DEFAULT_MAX_SEPARATION_KM,
                max_diameter_km: float = DEFAULT_MAX_DIAMETER_KM) -> CatalogIndex:
    """Build the index of ``catalog`` in memory (no cache; see :func:`load_index`)."""
    _check_params(max_separation_km, max_diameter_km)
    if not isinstance(catalog, CraterCatalog):
        raise ConfigError(f"catalog must be a CraterCatalog; got {type(catalog).__name__}")
    t0 = time.perf_counter()
    pairs = _find_pairs(catalog, max_separation_km, max_diameter_km)
    sha = catalog_sha256(catalog, max_separation_km=max_separation_km,
                         max_diameter_km=max_diameter_km)
    return CatalogIndex(catalog, pairs, sha, float(max_separation_km), float(max_diameter_km),
                        time.perf_counter() - t0, "built")


_MEMO: dict[str, CatalogIndex] = {}
# id(catalog) -> (catalog, index): a catalog object already hashed is not hashed again (the
# navigator passes its catalog on every call). The entry holds the catalog, so its id cannot
# be reused while it is there.
_BY_ID: dict[tuple, tuple[CraterCatalog, CatalogIndex]] = {}
_MEMO_LOCK = threading.Lock()
_MEMO_MAX = 4


def _content_sha256(pairs: np.ndarray, sha: str) -> str:
    """Hex SHA-256 of a cache entry's own content: the catalog hash and the pair rows (int32
    bytes). Written beside the pairs and checked on every read, so a file whose pairs were
    changed, truncated or planted under the right catalog hash is not trusted."""
    h = hashlib.sha256(f"lunanet-identify-pairs {sha} {pairs.shape}".encode())
    h.update(np.ascontiguousarray(pairs, dtype=np.int32).tobytes())
    return h.hexdigest()


def _note(text: str) -> None:
    """One line on stderr (the cache is rebuilt or skipped; the result is unchanged)."""
    print(f"note: {text}", file=sys.stderr, flush=True)


def _read_cached(path: Path, sha: str, n_craters: int) -> np.ndarray | None:
    """The cached pairs at ``path`` if the file is there, readable, made for ``sha`` and
    intact (its content checksum, :func:`_content_sha256`, matches); else ``None``, with a
    one-line note on stderr when a file was there but is not trusted."""
    try:
        if not path.is_file():
            return None
    except OSError:  # a folder that cannot be searched: nothing cached there to read
        return None
    why = None
    pairs = None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["catalog_sha256"]) != sha:
                why = "made for another catalog"
            elif "content_sha256" not in z.files:
                why = "no content checksum (an older or foreign file)"
            else:
                pairs = np.asarray(z["pairs"], dtype=np.int32)
                if str(z["content_sha256"]) != _content_sha256(pairs, sha):
                    why, pairs = "its content does not match its checksum", None
    except (OSError, ValueError, KeyError, EOFError) as exc:
        why = f"unreadable ({type(exc).__name__})"
    if pairs is not None and (pairs.ndim != 2 or pairs.shape[1] != 2 or (len(pairs) and (
            pairs.min() < 0 or pairs.max() >= n_craters))):
        why, pairs = "pair rows out of range", None
    if pairs is None:
        _note(f"identification index cache {path} not used ({why}); rebuilding it")
    return pairs


def verify_cache(cache_dir: str | os.PathLike | None = None) -> tuple[int, list[str]]:
    """Check every cached index in ``cache_dir`` (default :func:`index_cache_dir`) against its
    own content checksum, without loading a catalog (``lunanet doctor``).

    Returns
    -------
    (int, list of str)
        The number of intact files and one ``"<name>: <why>"`` per file that is not (such a
        file is rebuilt on its next use).
    """
    folder = Path(cache_dir).expanduser() if cache_dir is not None else index_cache_dir()
    try:
        files = sorted(folder.glob(f"pairs-v{INDEX_VERSION}-*.npz"))
    except OSError:
        return 0, []
    n_ok, bad = 0, []
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as z:
                sha = str(z["catalog_sha256"])
                if "content_sha256" not in z.files:
                    why = "no content checksum"
                elif str(z["content_sha256"]) != _content_sha256(
                        np.asarray(z["pairs"], dtype=np.int32), sha):
                    why = "content does not match its checksum"
                elif not f.name.startswith(f"pairs-v{INDEX_VERSION}-{sha[:24]}"):
                    why = "named for another catalog"
                else:
                    why = None
        except (OSError, ValueError, KeyError, EOFError) as exc:
            why = f"unreadable ({type(exc).__name__})"
        if why is None:
            n_ok += 1
        else:
            bad.append(f"{f.name}: {why}")
    return n_ok, bad


def load_index(catalog: CraterCatalog | None = None, *, cache_dir: str | os.PathLike | None = None,
               use_cache: bool = True, rebuild: bool = False,
               max_separation_km: float = DEFAULT_MAX_SEPARATION_KM,
               max_diameter_km: float = DEFAULT_MAX_DIAMETER_KM) -> CatalogIndex:
    """The index of ``catalog``: from memory, from the disk cache, or built (and cached).

    Parameters
    ----------
    catalog : CraterCatalog, optional
        Default :func:`lunanet.catalog.load_catalog` (the merged catalog on the sphere).
    cache_dir : path, optional
        Cache folder (default :func:`index_cache_dir`). The file is
        ``pairs-v{INDEX_VERSION}-{sha[:24]}.npz``; it also stores the full hash, checked on load.
    use_cache : bool
        Read and write the disk cache (``False``: build in memory only).
    rebuild : bool
        Build even when a cached index exists (and replace it).
    max_separation_km, max_diameter_km : float
        Index parameters (part of the hash).

    Returns
    -------
    CatalogIndex
        Indexes of the same catalog content and parameters are shared within the process; a
        catalog object is hashed once per process (change a catalog by making a new one, not
        by writing into its arrays).

    Raises
    ------
    ConfigError
        Bad parameters or not a catalog.

    Notes
    -----
    A cache file that is unreadable, made for another catalog or whose content does not match
    its own checksum is rebuilt (and replaced) with a one-line note on stderr; a cache folder
    that cannot be written leaves the index built in memory, with a one-line note.
    """
    _check_params(max_separation_km, max_diameter_km)
    if catalog is None:
        catalog = load_catalog()
    if not isinstance(catalog, CraterCatalog):
        raise ConfigError(f"catalog must be a CraterCatalog; got {type(catalog).__name__}")
    folder = Path(cache_dir).expanduser() if cache_dir is not None else index_cache_dir()
    id_key = (id(catalog), float(max_separation_km), float(max_diameter_km), str(folder),
              bool(use_cache))
    if not rebuild:
        with _MEMO_LOCK:
            seen = _BY_ID.get(id_key)
        if seen is not None and seen[0] is catalog:  # this very object, hashed before
            return seen[1]
    sha = catalog_sha256(catalog, max_separation_km=max_separation_km,
                         max_diameter_km=max_diameter_km)
    path = folder / f"pairs-v{INDEX_VERSION}-{sha[:24]}.npz"
    key = f"{sha}|{path if use_cache else ''}"
    if not rebuild:
        with _MEMO_LOCK:
            hit = _MEMO.get(key)
        if hit is not None:  # same content and parameters (the hash): share its trees
            return _remember(id_key, catalog, hit)
    t0 = time.perf_counter()
    pairs = None
    if use_cache and not rebuild:
        pairs = _read_cached(path, sha, len(catalog))
    if pairs is not None:
        index = CatalogIndex(catalog, pairs, sha, float(max_separation_km),
                             float(max_diameter_km), time.perf_counter() - t0, "cache", str(path))
    else:
        index = build_index(catalog, max_separation_km=max_separation_km,
                            max_diameter_km=max_diameter_km)
        if use_cache:
            from lunanet.errors import OutputError
            from lunanet.files import atomic_write

            content = _content_sha256(index.pairs, sha)
            try:
                atomic_write(path, lambda p: np.savez(p, pairs=index.pairs,
                                                      catalog_sha256=np.array(sha),
                                                      content_sha256=np.array(content)),
                             suffix=".npz")
            except OutputError as exc:
                # the index is built: use it from memory (the next run builds it again)
                _note(f"cannot write the identification index cache {path} ({exc}); using "
                      f"the index built in memory (set ${ENV_CACHE_DIR} to a writable folder "
                      "to keep it)")
            else:
                index = CatalogIndex(catalog, index.pairs, sha, index.max_separation_km,
                                     index.max_diameter_km, index.build_s, "built and cached",
                                     str(path))
    with _MEMO_LOCK:
        _MEMO[key] = index
        while len(_MEMO) > _MEMO_MAX:
            _MEMO.pop(next(iter(_MEMO)))
    return _remember(id_key, catalog, index)


def _remember(id_key: tuple, catalog: CraterCatalog, index: CatalogIndex) -> CatalogIndex:
    with _MEMO_LOCK:
        _BY_ID[id_key] = (catalog, index)
        while len(_BY_ID) > _MEMO_MAX:
            _BY_ID.pop(next(iter(_BY_ID)))
    return index
