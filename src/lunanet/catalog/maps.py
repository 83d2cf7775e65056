"""The navigation map: which crater catalog a frame's landmarks come from, and where it is valid.

Three maps (``--map``, scenario ``[map] source``):

* ``"head-povilaitis"``: the merged Head et al. (2010) >= 20 km + Povilaitis et al. (2018)
  5-20 km catalog (:func:`lunanet.catalog.load_catalog`), global (Povilaitis within +-60 deg).
* ``"lu1319381"``: the LU1319381 catalog (Wang et al. 2021; Wu et al. 2022), craters >= 1 km
  with rims fitted on LOLA / SLDEM elevation. Valid only where the copy has its tiles: the
  copy we hold lacks the attribute tables of some of its 30 x 30 deg tiles
  (:data:`LU_MISSING_TILES`), so those tiles are *unknown ground*, never crater-free ground.
  A frame that sees such ground is refused (:func:`MapCoverage.require`).
* ``"auto"``: crater by crater, LU1319381 where it covers the ground and Head + Povilaitis
  elsewhere (a Head or Povilaitis crater whose centre lies in LU's coverage is left out: LU
  lists it, re-fitted to the DEM rim).

The LU file is found like the catalogs (:mod:`lunanet.catalog.data`): ``data_dir`` (the file,
or its ``lu1319381/`` subfolder as in the real-data folder), ``$LUNANET_DATA_DIR`` (likewise),
``$LUNANET_REAL_DIR/lu1319381/``, the user cache, then the regional extract shipped in the
package (:data:`SHIPPED_EXTRACT`: the shipped DEM region and a margin, with the papers'
references in ``shipped/README.md``). Unlike the two catalogs, a folder that lacks it is not an
error: the LU file is distributed in a different folder from them, so the search goes on; the
map records where it was found (:attr:`lunanet.catalog.CraterCatalog.map_info`) and the
coverage it has (the extract covers only its box).

References
----------
Wang, Y., Wu, B., Xue, H., Li, X., Ma, J. (2021), An improved global catalog of lunar impact
craters (>= 1 km) with 3D morphometric information and updates on global crater analysis, JGR
Planets 126, e2020JE006728.
Wu, B., Wang, Y., Werner, S. C., Prieur, N. C., Xiao, Z. (2022), A global analysis of crater
depth/diameter ratios on the Moon, GRL 49, e2022GL100886.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lunanet.catalog.catalog import SOURCES, CraterCatalog, load_catalog
from lunanet.catalog.data import (
    CATALOG_FILES,
    ENV_DATA_DIR,
    PLACE_CACHE,
    PLACE_ENV,
    PLACE_EXPLICIT,
    PLACE_SHIPPED,
    SHIPPED_DIR,
    cache_dir,
    legacy_cache_files,
    locate_catalog_file,
    read_catalog_bytes,
)
from lunanet.catalog.readers import read_lu1319381
from lunanet.errors import CatalogError, ConfigError, DataNotFoundError

__all__ = [
    "DEFAULT_MAP",
    "LU_FILE",
    "LU_MIN_DIAMETER_KM",
    "LU_MISSING_TILES",
    "LU_SHA256",
    "MAP_NAMES",
    "SHIPPED_EXTRACT",
    "MapCoverage",
    "check_map_name",
    "load_map",
    "locate_lu_file",
    "lu_coverage",
]

MAP_NAMES = ("head-povilaitis", "lu1319381", "auto")
"""Names accepted by :func:`load_map` (``--map``, scenario ``[map] source``)."""

DEFAULT_MAP = "head-povilaitis"
"""The map of a scenario that names none (the one every figure before the dense map used)."""

LU_FILE = "lu1319381_diameters.csv.gz"
"""File name of the LU1319381 catalog, as in ``shared/data/real/lu1319381/``."""

LU_SHA256 = "889598bb447b5a88f3ff07e4b6800482689504b7e5234acd9111aa45a22fd558"
"""SHA-256 of the bytes of :data:`LU_FILE` (the gzip file as distributed)."""

LU_MIN_DIAMETER_KM = 1.0
"""LU1319381 lists every crater of 1 km and more (its smallest is 0.99 km)."""

SHIPPED_EXTRACT = "lu1319381_extract.csv.gz"
"""The regional LU extract shipped in ``lunanet/catalog/shipped/`` (its box and checksum in
``lu1319381_extract.json`` beside it)."""

ENV_REAL_DIR = "LUNANET_REAL_DIR"
PLACE_REAL = f"${ENV_REAL_DIR}"

LU_MISSING_TILES: tuple[tuple[int, int], ...] = (
    (30, 120), (30, 150),
    (0, 90), (0, 120), (0, 150), (0, -180), (0, -150), (0, -120),
    (-30, 0), (-30, 30), (-30, 60), (-30, 90), (-30, 120), (-30, 150), (-30, -150),
    (-60, 0), (-60, 30), (-60, 60), (-60, 90),
)
"""South-west corners ``(lat, lon)`` (deg) of the 30 x 30 deg LU1319381 tiles absent from our
copy: no crater of these tiles is in the file (``shared/data/real/README.md`` section 5; the
file itself has 0 rows in exactly these 19 tiles and 5,808-24,496 in each of the other 53; the
README's text says 20 tiles but its table marks these 19)."""

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class MapCoverage:
    """Where a map is complete: boxes ``(lat_min, lat_max, lon_min, lon_max)`` (deg, east
    longitude in [-180, 180]) and the smallest crater it lists there.

    Outside the boxes the map knows nothing: absence of a crater there is not evidence of a
    crater-free surface.
    """

    boxes: tuple[Box, ...]
    min_diameter_km: float
    name: str = ""

    def covers(self, lat_deg: Any, lon_deg: Any) -> np.ndarray:
        """Whether each point (deg) lies in a box (edges included)."""
        lat = np.asarray(lat_deg, dtype=float)
        lon = (np.asarray(lon_deg, dtype=float) + 180.0) % 360.0 - 180.0
        out = np.zeros(np.broadcast(lat, lon).shape, dtype=bool)
        for la0, la1, lo0, lo1 in self.boxes:
            in_lat = (lat >= la0) & (lat <= la1)
            for shift in (0.0, 360.0):  # -180 and 180 are one meridian
                out |= in_lat & (lon + shift >= lo0) & (lon + shift <= lo1)
        return out

    def require(self, lat_deg: Any, lon_deg: Any, *, what: str = "the frame") -> None:
        """Raise :class:`ConfigError` when a point lies outside the coverage.

        The message names the first such place, the map and the choices.
        """
        lat = np.atleast_1d(np.asarray(lat_deg, dtype=float))
        lon = np.atleast_1d(np.asarray(lon_deg, dtype=float))
        ok = self.covers(lat, lon)
        if np.all(ok):
            return
        i = int(np.flatnonzero(~ok.reshape(-1))[0])
        la, lo = float(lat.reshape(-1)[i]), float(lon.reshape(-1)[i])
        tile = f"{_tile_text(la, lo)}"
        raise ConfigError(
            f"{what} sees ground at {la:.2f} deg, {lo:.2f} deg E where the map "
            f"{self.name or 'in use'} has no craters ({tile}: unknown ground, not crater-free); "
            f"choose --map auto (LU1319381 where it covers, Head 2010 + Povilaitis 2018 "
            f"elsewhere) or --map head-povilaitis, or fly over {self.name or 'the map'}'s "
            f"coverage ({self.describe()})"
        )

    def describe(self, max_boxes: int = 4) -> str:
        """A short text of the boxes."""
        parts = [f"{la0:g}..{la1:g} N, {lo0:g}..{lo1:g} E" for la0, la1, lo0, lo1 in self.boxes]
        more = f" and {len(parts) - max_boxes} more boxes" if len(parts) > max_boxes else ""
        return "; ".join(parts[:max_boxes]) + more

    def to_dict(self) -> dict[str, Any]:
        return {"boxes_deg": [list(b) for b in self.boxes],
                "min_diameter_km": self.min_diameter_km,
                "missing_tiles_sw_corner_deg": [list(t) for t in LU_MISSING_TILES]
                if self.name == "lu1319381" else []}


def _tile_text(lat: float, lon: float) -> str:
    la0 = int(np.floor(min(lat, 89.999) / 30.0) * 30)
    lo0 = int(np.floor(min(lon, 179.999) / 30.0) * 30)
    missing = (la0, lo0) in LU_MISSING_TILES
    state = "a tile missing from the LU1319381 copy" if missing else "outside the map's extent"
    return f"{state}, tile {la0}..{la0 + 30} N {lo0}..{lo0 + 30} E"


def _present_tiles() -> list[Box]:
    missing = set(LU_MISSING_TILES)
    out: list[Box] = []
    for la0 in range(-90, 90, 30):
        for lo0 in range(-180, 180, 30):
            if (la0, lo0) not in missing:
                out.append((float(la0), float(la0 + 30), float(lo0), float(lo0 + 30)))
    return out


def lu_coverage(extent: Box | None = None) -> MapCoverage:
    """Coverage of an LU1319381 file: its present tiles, within ``extent`` (deg) for an extract.

    Adjacent boxes are not merged (a point on a shared edge is covered by both).
    """
    boxes = _present_tiles()
    if extent is not None:
        la0, la1, lo0, lo1 = (float(v) for v in extent)
        clipped = []
        for b in boxes:
            c = (max(b[0], la0), min(b[1], la1), max(b[2], lo0), min(b[3], lo1))
            if c[0] < c[1] and c[2] < c[3]:
                clipped.append(c)
        boxes = clipped
    return MapCoverage(tuple(boxes), LU_MIN_DIAMETER_KM, "lu1319381")


# ----------------------------------------------------------------------------- locating
@dataclass(frozen=True)
class LuLocation:
    """A verified LU1319381 file, where it was found, its checksum and its extent (``None``:
    the whole catalog)."""

    path: Path
    place: str
    sha256: str
    extent: Box | None


def _extract_meta() -> dict[str, Any]:
    meta = SHIPPED_DIR / "lu1319381_extract.json"
    try:
        return json.loads(meta.read_text())
    except (OSError, ValueError) as exc:
        raise CatalogError(f"the package's LU1319381 extract description {meta} is missing or "
                           f"damaged ({exc}); reinstall lunanet-trn") from None


def _lu_candidates(data_dir: str | os.PathLike | None) -> list[tuple[str, Path]]:
    out: list[tuple[str, Path]] = []
    for place, base in ((PLACE_EXPLICIT, data_dir), (PLACE_ENV, os.environ.get(ENV_DATA_DIR)),
                        (PLACE_REAL, os.environ.get(ENV_REAL_DIR))):
        if base:
            b = Path(base).expanduser()
            if place != PLACE_REAL:
                out.append((place, b / LU_FILE))
            out.append((place, b / "lu1319381" / LU_FILE))
    out.append((PLACE_CACHE, cache_dir() / LU_FILE))
    out += [(PLACE_CACHE, p) for p in legacy_cache_files(LU_FILE)]
    out.append((PLACE_SHIPPED, SHIPPED_DIR / SHIPPED_EXTRACT))
    return out


def _sha256_bytes(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def locate_lu_file(data_dir: str | os.PathLike | None = None, *, verify: bool = True
                   ) -> LuLocation:
    """The LU1319381 file to use and where it was found (see the module docstring).

    Raises
    ------
    CatalogError
        A file was found but its SHA-256 is not the distributed file's (or the shipped
        extract's).
    DataNotFoundError
        None found, not even the shipped extract (a damaged install).
    """
    looked = []
    for place, path in _lu_candidates(data_dir):
        looked.append(f"{place}: {path}")
        if not path.is_file():
            continue
        digest = _sha256_bytes(path)
        if place == PLACE_SHIPPED:
            meta = _extract_meta()
            if verify and digest != meta.get("sha256"):
                raise CatalogError(
                    f"the package's LU1319381 extract {path} has SHA-256 {digest}, expected "
                    f"{meta.get('sha256')}: reinstall lunanet-trn"
                )
            return LuLocation(path, place, digest, tuple(float(v) for v in meta["extent_deg"]))
        if verify and digest != LU_SHA256:
            raise CatalogError(
                f"{path} has SHA-256 {digest}, expected {LU_SHA256} (the distributed "
                f"{LU_FILE}): the file is corrupt, truncated or another version; replace it"
            )
        return LuLocation(path, place, digest, None)
    raise DataNotFoundError(
        f"{LU_FILE} not found. Looked in: " + "; ".join(looked) + f". Fix: put the file in "
        f"the data folder (or its lu1319381/ subfolder), set {ENV_REAL_DIR} to the real-data "
        "folder, or reinstall the package (it ships a regional extract)"
    )


# ----------------------------------------------------------------------------- loading
def check_map_name(name: Any) -> str:
    """The map name, checked and normalised (``ConfigError`` naming the choices otherwise)."""
    if isinstance(name, str) and name.strip().lower() in MAP_NAMES:
        return name.strip().lower()
    raise ConfigError(f"unknown map {name!r}; accepted: {', '.join(MAP_NAMES)}")


_MAPS: dict[tuple, CraterCatalog] = {}
_MAPS_LOCK = threading.Lock()


def _lu_catalog(loc: LuLocation) -> CraterCatalog:
    raw = read_lu1319381(loc.path)
    cov = lu_coverage(loc.extent)
    # Only the craters inside the coverage (an extract's rows may reach a little beyond its
    # box; a copy's rows never lie in a missing tile).
    keep = cov.covers(raw.lat_deg, raw.lon_deg)
    n = int(keep.sum())
    return CraterCatalog(
        raw.lat_deg[keep], raw.lon_deg[keep], raw.diameter_km[keep],
        np.full(n, SOURCES.index("lu1319381"), dtype=np.int8), raw.tag[keep],
        str(loc.path.parent), loc.place,
    ), cov


def load_map(name: str = DEFAULT_MAP, data_dir: str | os.PathLike | None = None, *,
             verify: bool = True) -> CraterCatalog:
    """The crater map ``name`` (one of :data:`MAP_NAMES`), cached per file and place.

    Parameters
    ----------
    name : {"head-povilaitis", "lu1319381", "auto"}
        See the module docstring.
    data_dir : path-like, optional
        Folder of the catalog files (and of the LU file, or its ``lu1319381/`` subfolder).
    verify : bool
        Check the SHA-256 of every file read.

    Returns
    -------
    CraterCatalog
        With :attr:`~CraterCatalog.map_info` (name, files with their checksums and places,
        coverage) and, for ``"lu1319381"``, :attr:`~CraterCatalog.coverage` (``None``: the
        map answers everywhere).

    Raises
    ------
    ConfigError
        Unknown name.
    DataNotFoundError, CatalogError
        A file is missing or fails its checksum.
    """
    name = check_map_name(name)
    if name == "head-povilaitis":
        cat = load_catalog(data_dir, verify=verify)
        key = (name, id(cat), cat.data_dir, cat.data_source)
        with _MAPS_LOCK:
            hit = _MAPS.get(key)
        if hit is None or hit.lat_deg is not cat.lat_deg:
            hit = _with_map(cat, name, _old_files(data_dir, verify), None)
            with _MAPS_LOCK:
                _MAPS[key] = hit
        return hit
    loc = locate_lu_file(data_dir, verify=verify)
    key: tuple = (name, str(loc.path.resolve()), loc.place, loc.sha256)
    old = None
    if name == "auto":
        old = load_catalog(data_dir, verify=verify)
        key += (old.data_dir, old.data_source)
    with _MAPS_LOCK:
        hit = _MAPS.get(key)
    if hit is not None:
        return hit
    lu, cov = _lu_catalog(loc)
    lu_file = {"file": loc.path.name, "path": str(loc.path), "place": loc.place,
               "sha256": loc.sha256, "extent_deg": None if loc.extent is None
               else list(loc.extent)}
    if name == "lu1319381":
        out = _with_map(lu, name, {"lu1319381": lu_file}, cov)
    else:
        outside = ~cov.covers(old.lat_deg, old.lon_deg)
        parts = old.subset(np.flatnonzero(outside))
        merged = CraterCatalog(
            np.concatenate([parts.lat_deg, lu.lat_deg]),
            np.concatenate([parts.lon_deg, lu.lon_deg]),
            np.concatenate([parts.diameter_km, lu.diameter_km]),
            np.concatenate([parts.source, lu.source]),
            np.concatenate([parts.tag, lu.tag]).astype(str),
            lu.data_dir, f"{old.data_source} (Head 2010, Povilaitis 2018), {loc.place} "
                         "(LU1319381)",
        )
        files = {**_old_files(data_dir, verify), "lu1319381": lu_file}
        out = _with_map(merged, name, files, None, lu_coverage=cov)
    with _MAPS_LOCK:
        _MAPS[key] = out
    return out


def _old_files(data_dir, verify: bool) -> dict[str, dict[str, Any]]:
    out = {}
    for key, fname in (("head2010", "HeadCraters.csv"), ("povilaitis2018", "LROCCraters.csv")):
        loc = locate_catalog_file(fname, data_dir, verify=verify)
        digest = (CATALOG_FILES[fname] if verify
                  else hashlib.sha256(read_catalog_bytes(loc.path)).hexdigest())
        out[key] = {"file": fname, "path": str(loc.path), "place": loc.place, "sha256": digest}
    return out


def _with_map(cat: CraterCatalog, name: str, files: dict, coverage: MapCoverage | None, *,
              lu_coverage: MapCoverage | None = None) -> CraterCatalog:
    counts = {s: cat.count(s) for s in SOURCES if cat.count(s)}
    info: dict[str, Any] = {
        "source": name,
        "files": files,
        "craters": len(cat),
        "craters_by_source": counts,
        "coverage": "everywhere (Head 2010 global; Povilaitis 2018 within +-60 deg)"
        if coverage is None and lu_coverage is None else None,
    }
    if coverage is not None:
        info["coverage"] = coverage.to_dict()
    if lu_coverage is not None:
        info["coverage"] = {"lu1319381": lu_coverage.to_dict(),
                            "head2010_povilaitis2018": "everywhere outside LU1319381's boxes"}
    return cat.with_map(name, info, coverage, complete=lu_coverage or coverage)
