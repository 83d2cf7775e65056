"""Where the catalog files live, in order: explicit path, ``LUNANET_DATA_DIR``, user cache, the
compressed copy shipped in the package, online fetch.

The files are public (distributed with the DeepMoon project, Silburt et al. 2019, folder
``catalogues/`` at commit 0bccc97; origin and licence in ``lunanet/catalog/shipped/README.md``,
next to the shipped copies).
Wherever they are found they are verified by the SHA-256 of their bytes as distributed: for the
shipped gzip copy, of the decompressed bytes.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import zlib
from dataclasses import dataclass
from pathlib import Path

from lunanet.errors import CatalogError, DataNotFoundError

__all__ = [
    "CATALOG_FILES",
    "DEFAULT_BASE_URL",
    "SHIPPED_DIR",
    "CatalogLocation",
    "cache_dir",
    "find_catalog_file",
    "locate_catalog_file",
    "read_catalog_bytes",
    "resolve_data_dir",
    "sha256_file",
]

CATALOG_FILES: dict[str, str] = {
    "HeadCraters.csv": "6bb968015a43d16874311aedfc43168c57bcc561f37afdc566870958f238e46a",
    "LROCCraters.csv": "f02a4fa45acdef537a68bceda16e595fc828849b246d999a5d5d98bdf382ee72",
}
"""File names and the SHA-256 checksums of their bytes as distributed."""

DEFAULT_BASE_URL = "https://github.com/silburt/DeepMoon/raw/0bccc97/catalogues/"
"""Public source of the two files; override with ``LUNANET_DATA_URL`` (ends with ``/``)."""

SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
"""Package folder holding the shipped copies, ``<name>.gz`` for each of :data:`CATALOG_FILES`."""

SHIPPED_SUFFIX = ".gz"

ENV_DATA_DIR = "LUNANET_DATA_DIR"
ENV_CACHE_DIR = "LUNANET_CACHE_DIR"
ENV_DATA_URL = "LUNANET_DATA_URL"
ENV_NO_FETCH = "LUNANET_NO_FETCH"

PLACE_EXPLICIT = "explicit path"
PLACE_ENV = f"${ENV_DATA_DIR}"
PLACE_CACHE = "user cache"
PLACE_SHIPPED = "shipped copy"
PLACE_FETCHED = "fetched into the user cache"

_GZIP_MAGIC = b"\x1f\x8b"


@dataclass(frozen=True)
class CatalogLocation:
    """A verified catalog file and the place it was found in.

    Attributes
    ----------
    path
        The file (plain CSV, or gzip-compressed CSV for the shipped copy).
    place
        One of ``"explicit path"``, ``"$LUNANET_DATA_DIR"``, ``"user cache"``,
        ``"shipped copy"``, ``"fetched into the user cache"``.
    """

    path: Path
    place: str


def read_catalog_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of a catalog file as distributed, decompressing a gzip file.

    A file is taken as gzip when it starts with the gzip magic bytes (``1f 8b``), whatever its
    name; a CSV file never starts with them.

    Raises
    ------
    CatalogError
        The file cannot be read, or is a damaged gzip file.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CatalogError(f"cannot read catalog file {path}: {exc.strerror}") from exc
    if raw[:2] != _GZIP_MAGIC:
        return raw
    try:
        return gzip.decompress(raw)
    except (OSError, EOFError, zlib.error) as exc:
        raise CatalogError(
            f"{path} is a damaged gzip file ({exc}); expected the gzip-compressed catalog CSV "
            "or the plain CSV as distributed"
        ) from None


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a catalog file's bytes as distributed (decompressed if gzip)."""
    return hashlib.sha256(read_catalog_bytes(path)).hexdigest()


def user_cache_dir(sub: str) -> Path:
    """The user cache's folder ``sub`` (``catalogs``, ``dem``, ``identify``, ``wac``):
    ``$LUNANET_CACHE_DIR/<sub>`` when that variable is set, else ``<platformdirs user cache
    dir>/lunanet/<sub>``. Every cached kind of data has its own folder, under either root."""
    env = os.environ.get(ENV_CACHE_DIR)
    if env:
        return Path(env).expanduser() / sub
    import platformdirs

    return Path(platformdirs.user_cache_dir("lunanet")) / sub


def cache_dir() -> Path:
    """Per-user cache folder for fetched catalogs: :func:`user_cache_dir` ``("catalogs")``."""
    return user_cache_dir("catalogs")


def legacy_cache_files(name: str) -> list[Path]:
    """Where a catalog cached under ``$LUNANET_CACHE_DIR`` was before each kind of data had
    its own folder (the variable's root itself): still read, never written."""
    env = os.environ.get(ENV_CACHE_DIR)
    return [Path(env).expanduser() / name] if env else []


def _candidates(data_dir: str | os.PathLike | None, name: str) -> list[tuple[str, Path]]:
    out: list[tuple[str, Path]] = []
    if data_dir is not None:
        out.append((PLACE_EXPLICIT, Path(data_dir).expanduser() / name))
    env = os.environ.get(ENV_DATA_DIR)
    if env:
        out.append((PLACE_ENV, Path(env).expanduser() / name))
    out.append((PLACE_CACHE, cache_dir() / name))
    out += [(PLACE_CACHE, p) for p in legacy_cache_files(name)]
    out.append((PLACE_SHIPPED, SHIPPED_DIR / (name + SHIPPED_SUFFIX)))
    return out


def _fetch(name: str, target: Path) -> Path:
    import pooch

    base = os.environ.get(ENV_DATA_URL, DEFAULT_BASE_URL)
    if not base.endswith("/"):
        base += "/"
    target.mkdir(parents=True, exist_ok=True)
    # pooch downloads to a temporary file and moves it only after the hash matches.
    return Path(
        pooch.retrieve(
            url=base + name,
            known_hash=f"sha256:{CATALOG_FILES[name]}",
            fname=name,
            path=target,
            progressbar=False,
        )
    )


def _verify(name: str, path: Path, place: str) -> None:
    digest = sha256_file(path)
    if digest == CATALOG_FILES[name]:
        return
    if place == PLACE_SHIPPED:
        fix = (
            "the package's shipped copy is damaged: reinstall lunanet-trn, or set "
            f"{ENV_DATA_DIR} to a folder holding the distributed files"
        )
    else:
        fix = (
            "the file is corrupt, truncated or a different version; replace it with the "
            "distributed file (or delete it to have it fetched again)"
        )
    what = f"the decompressed bytes of {path} have" if place == PLACE_SHIPPED else f"{path} has"
    raise CatalogError(f"{what} SHA-256 {digest}, expected {CATALOG_FILES[name]}: {fix}")


def locate_catalog_file(
    name: str,
    data_dir: str | os.PathLike | None = None,
    *,
    verify: bool = True,
    fetch: bool | None = None,
) -> CatalogLocation:
    """A verified catalog file and where it was found.

    Looks, in order, in ``data_dir``, ``$LUNANET_DATA_DIR``, the user cache and the compressed
    copy shipped in the package; when none has it (a package installed without its data), it
    fetches the file from the public source into the user cache, unless ``fetch`` is False or
    ``$LUNANET_NO_FETCH`` is set. An explicit ``data_dir`` is the only place looked in, since
    the caller said where the file is.

    Parameters
    ----------
    name
        One of :data:`CATALOG_FILES`.
    data_dir
        Folder holding the plain CSV files as distributed.
    verify
        Check the SHA-256 of the bytes as distributed (decompressed for the shipped copy).
    fetch
        Allow the download; ``None`` means "unless ``$LUNANET_NO_FETCH`` is set".

    Raises
    ------
    DataNotFoundError
        Nowhere had the file; the message lists every place looked in and how to fix it.
    CatalogError
        A file was found but its checksum is wrong (or the shipped copy is damaged).
    """
    if name not in CATALOG_FILES:
        raise DataNotFoundError(
            f"unknown catalog file {name!r}; known files: {', '.join(sorted(CATALOG_FILES))}"
        )
    looked: list[str] = []
    for place, path in _candidates(data_dir, name):
        looked.append(f"{place}: {path}")
        if path.is_file():
            if verify:
                _verify(name, path, place)
            return CatalogLocation(path, place)
        if place == PLACE_EXPLICIT:
            raise DataNotFoundError(
                f"{name} not found in the given data directory {path.parent}; "
                f"it must contain {', '.join(sorted(CATALOG_FILES))}"
            )
    if fetch is None:
        fetch = not os.environ.get(ENV_NO_FETCH)
    if fetch:
        base = os.environ.get(ENV_DATA_URL, DEFAULT_BASE_URL)
        try:
            return CatalogLocation(_fetch(name, cache_dir()), PLACE_FETCHED)
        except Exception as exc:  # network errors, HTTP errors, hash mismatch
            looked.append(f"download from {base}{name}: failed ({type(exc).__name__}: {exc})")
    raise DataNotFoundError(
        f"catalog file {name} not found. Looked in: " + "; ".join(looked) + ". Fix: set "
        f"{ENV_DATA_DIR} to a folder holding {' and '.join(sorted(CATALOG_FILES))}, pass "
        "--data-dir, reinstall the package (it ships a copy), or go online so it can be "
        "fetched into the user cache."
    )


def find_catalog_file(
    name: str,
    data_dir: str | os.PathLike | None = None,
    *,
    verify: bool = True,
    fetch: bool | None = None,
) -> Path:
    """Path of a verified catalog file: ``locate_catalog_file(...).path``.

    The path may be the shipped gzip copy (``<name>.gz``); read it with
    :func:`read_catalog_bytes` or the readers of :mod:`lunanet.catalog.readers`, which
    decompress it.
    """
    return locate_catalog_file(name, data_dir, verify=verify, fetch=fetch).path


def resolve_data_dir(
    data_dir: str | os.PathLike | None = None, *, fetch: bool | None = None
) -> Path:
    """Folder that holds the first catalog file found (fetching it if needed).

    For the shipped copy this is :data:`SHIPPED_DIR`, whose files are ``<name>.gz``.
    """
    paths = [find_catalog_file(n, data_dir, fetch=fetch) for n in sorted(CATALOG_FILES)]
    return paths[0].parent
