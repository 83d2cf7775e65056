"""Lunar crater catalogs: readers, data-directory resolution, merged catalog and queries."""

from lunanet.catalog.catalog import (
    SOURCES,
    CraterCatalog,
    footprint_cone,
    load_catalog,
    visible_craters,
)
from lunanet.catalog.data import (
    CATALOG_FILES,
    SHIPPED_DIR,
    CatalogLocation,
    cache_dir,
    find_catalog_file,
    locate_catalog_file,
    read_catalog_bytes,
    resolve_data_dir,
)
from lunanet.catalog.readers import RawCatalog, read_head2010, read_povilaitis2018

__all__ = [
    "CATALOG_FILES",
    "SHIPPED_DIR",
    "SOURCES",
    "CatalogLocation",
    "CraterCatalog",
    "RawCatalog",
    "cache_dir",
    "find_catalog_file",
    "footprint_cone",
    "load_catalog",
    "locate_catalog_file",
    "read_catalog_bytes",
    "read_head2010",
    "read_povilaitis2018",
    "resolve_data_dir",
    "visible_craters",
]
