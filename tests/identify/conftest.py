"""Fixtures of the identification tests: a small synthetic catalog and its index."""

from __future__ import annotations

import pytest
from identify_frames import make_catalog


@pytest.fixture(scope="module")
def small_catalog():
    return make_catalog(7)


@pytest.fixture(scope="module")
def small_index(small_catalog, tmp_path_factory):
    from lunanet.identify import load_index

    return load_index(small_catalog, cache_dir=tmp_path_factory.mktemp("identify-cache"))
