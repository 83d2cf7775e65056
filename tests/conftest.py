"""Shared fixtures. The tests need no data outside the repository: catalogs come from the copy
shipped in the package (or from ``$LUNANET_DATA_DIR`` when it is set), nothing is fetched, and
a per-user cache is not looked in unless ``$LUNANET_CACHE_DIR`` names one."""

from __future__ import annotations

import os
import tempfile

# The EKF's small dense products lose far more to BLAS thread hand-over than they gain on two
# shared cores (48 ms vs 2.5 ms per update at 300 craters): one BLAS thread, set before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("LUNANET_NO_FETCH", "1")
# A folder that is never created: the user's own cache must not decide what the tests read.
_NO_CACHE = os.path.join(tempfile.gettempdir(), f"lunanet-tests-no-cache-{os.getpid()}")
os.environ.setdefault("LUNANET_CACHE_DIR", _NO_CACHE)

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory) -> Path:
    """A folder holding the two catalog files as distributed (plain CSV), made from the copy
    shipped in the package."""
    from lunanet.catalog import CATALOG_FILES, SHIPPED_DIR, read_catalog_bytes

    folder = tmp_path_factory.mktemp("catalogs")
    for name in CATALOG_FILES:
        (folder / name).write_bytes(read_catalog_bytes(SHIPPED_DIR / f"{name}.gz"))
    return folder


@pytest.fixture(scope="session")
def catalog():
    from lunanet.catalog import load_catalog

    return load_catalog()
