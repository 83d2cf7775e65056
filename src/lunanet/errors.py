"""Exceptions raised on bad input.

Every message says what was wrong and what is accepted; the command line prints it in one line
and exits non-zero.
"""

__all__ = [
    "CatalogError",
    "ConfigError",
    "DataNotFoundError",
    "GeometryError",
    "ImageError",
    "LunaNetError",
    "ModelError",
    "OutputError",
]


class LunaNetError(Exception):
    """Base class of every error this package raises on purpose."""


class DataNotFoundError(LunaNetError):
    """A data file (catalog, weights) could not be found in any of the places looked in."""


class CatalogError(LunaNetError):
    """A catalog file is malformed, truncated or fails its checksum."""


class GeometryError(LunaNetError, ValueError):
    """A position, pose, orbit or camera parameter is outside what is physically accepted."""


class ImageError(LunaNetError, ValueError):
    """An image has the wrong shape, dtype or content for a detector."""


class ModelError(LunaNetError):
    """Detector weights are missing, corrupt or do not fit the network."""


class ConfigError(LunaNetError, ValueError):
    """A configuration value or command-line option is invalid."""


class OutputError(LunaNetError, OSError):
    """An output path cannot or must not be written (an input of the command, a link, a folder,
    a device, a read-only or full location); nothing was written. Also an ``OSError``, so code
    that handled the write's own ``OSError`` still does."""
