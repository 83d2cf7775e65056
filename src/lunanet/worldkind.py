"""The kinds of simulated world, as a type.

A world kind is spelled ``"real"``, ``"synthetic"`` or ``"wac"`` only at the edge (the command
line, the scenario TOML, JSON records); inside it is a :class:`WorldKind`. ``WorldKind`` is a
``StrEnum``, so a member compares, hashes, prints and serialises as its spelling: records and
digests written with the bare strings are unchanged.

This module imports nothing of the package, so every stage (the world, the scenario, the
detector registry, coverage) can name the kinds without importing the world itself.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from lunanet.errors import ConfigError

__all__ = ["REAL_SURFACE_KINDS", "WORLD_KINDS", "WorldKind", "is_real_surface", "world_kind_of"]


class WorldKind(StrEnum):
    """What a simulated world's frames are made of."""

    REAL = "real"
    """GLD100 terrain rendered with the map's craters as they are (``lunanet.world.RealWorld``)."""
    SYNTHETIC = "synthetic"
    """Morphometric craters with a simulated catalog error (``lunanet.world.World``)."""
    WAC = "wac"
    """Real LROC WAC pixels on the GLD100 terrain (``lunanet.world.WacWorld``)."""


WORLD_KINDS: tuple[str, ...] = tuple(k.value for k in WorldKind)
"""The spellings accepted at the edge (``--world``, the scenario's ``world``)."""

REAL_SURFACE_KINDS: tuple[WorldKind, ...] = (WorldKind.REAL, WorldKind.WAC)
"""World kinds whose surface is the real Moon (the GLD100 elevation model, the catalogs' real
errors): ``"real"`` renders the DEM, ``"wac"`` shows the LROC WAC mosaic's pixels on it."""


def world_kind_of(value: Any) -> WorldKind:
    """The :class:`WorldKind` of a spelling (any case, surrounding blanks ignored), of a kind,
    or of a world object (its ``kind``; ``"synthetic"`` for objects that have none, as worlds
    made before the switch).

    Raises
    ------
    ConfigError
        An unknown spelling; the message lists the accepted ones.
    """
    if not isinstance(value, str):
        value = getattr(value, "kind", WorldKind.SYNTHETIC)
    try:
        return WorldKind(str(value).strip().lower())
    except ValueError:
        raise ConfigError(f"unknown world kind {value!r}; accepted: "
                          f"{', '.join(WORLD_KINDS)}") from None


def is_real_surface(kind: Any) -> bool:
    """Whether a world kind (or a world object, by its ``kind``) has the real lunar surface:
    the GLD100 DEM under it, catalog craters unperturbed (:data:`REAL_SURFACE_KINDS`)."""
    if not isinstance(kind, str):
        kind = getattr(kind, "kind", WorldKind.SYNTHETIC)
    return kind in REAL_SURFACE_KINDS
