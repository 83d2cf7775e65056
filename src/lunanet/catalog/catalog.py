"""The merged crater catalog (Head 2010 >= 20 km, Povilaitis 2018 5-20 km) and its queries."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from lunanet import moon
from lunanet.camera import Camera, Pose, project_craters
from lunanet.catalog.data import locate_catalog_file
from lunanet.catalog.readers import RawCatalog, read_head2010, read_povilaitis2018
from lunanet.errors import GeometryError

__all__ = ["SOURCES", "CraterCatalog", "load_catalog", "visible_craters"]

SOURCES = ("head2010", "povilaitis2018")
"""Source names; ``CraterCatalog.source`` holds indices into this tuple."""


@dataclass(frozen=True, eq=False)
class CraterCatalog:
    """Arrays of catalog craters, one row each, with a KD-tree over their unit vectors.

    Attributes
    ----------
    ids : numpy.ndarray of int
        Catalog crater id (row index in the merged catalog, stable for the same files).
    lat_deg, lon_deg, diameter_km : numpy.ndarray
        Planetocentric latitude, east longitude in [-180, 180] (degrees) and rim diameter (km).
    source : numpy.ndarray of int8
        Index into :data:`SOURCES`.
    tag : numpy.ndarray of str
        The Povilaitis ``tag`` column as distributed (``standard``, ``?``, ...); ``""`` for Head.
    data_dir : str or None
        Folder the files were read from (for the shipped copy, the package folder
        ``lunanet/catalog/shipped``, whose files are gzip-compressed).
    data_source : str or None
        Where that folder came from: ``"explicit path"``, ``"$LUNANET_DATA_DIR"``,
        ``"user cache"``, ``"shipped copy"`` or ``"fetched into the user cache"``.
    """

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    diameter_km: np.ndarray
    source: np.ndarray
    tag: np.ndarray
    data_dir: str | None = None
    data_source: str | None = None
    ids: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.lat_deg)
        for name in ("lon_deg", "diameter_km", "source", "tag"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"catalog column {name} has a different length from lat_deg")
        object.__setattr__(self, "ids", np.arange(n))

    def __len__(self) -> int:
        return len(self.lat_deg)

    @cached_property
    def unit_vectors(self) -> np.ndarray:
        """MCMF unit vectors of the crater centres, ``(N, 3)``."""
        return moon.unit_vector_from_latlon(np.radians(self.lat_deg), np.radians(self.lon_deg))

    @cached_property
    def positions_m(self) -> np.ndarray:
        """MCMF crater centres on the reference sphere, m, ``(N, 3)``."""
        return self.unit_vectors * moon.RADIUS_M

    @cached_property
    def radii_m(self) -> np.ndarray:
        return self.diameter_km * 500.0

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree over :attr:`unit_vectors` (chord distance = 2 sin(angle / 2))."""
        return cKDTree(self.unit_vectors)

    def count(self, source: str) -> int:
        return int(np.sum(self.source == SOURCES.index(source)))

    def subset(self, index: np.ndarray) -> CraterCatalog:
        """A catalog of the rows ``index`` (new ids: use the parent's ``ids[index]`` to map)."""
        index = np.asarray(index)
        return CraterCatalog(
            self.lat_deg[index],
            self.lon_deg[index],
            self.diameter_km[index],
            self.source[index],
            self.tag[index],
            self.data_dir,
            self.data_source,
        )

    @classmethod
    def from_raw(
        cls,
        parts: dict[str, RawCatalog],
        data_dir: str | None = None,
        data_source: str | None = None,
    ) -> CraterCatalog:
        lat, lon, d, src, tag = [], [], [], [], []
        for name, raw in parts.items():
            lat.append(raw.lat_deg)
            lon.append(raw.lon_deg)
            d.append(raw.diameter_km)
            src.append(np.full(len(raw), SOURCES.index(name), dtype=np.int8))
            tag.append(raw.tag)
        return cls(
            np.concatenate(lat),
            np.concatenate(lon),
            np.concatenate(d),
            np.concatenate(src),
            np.concatenate(tag).astype(str),
            data_dir,
            data_source,
        )

    def query_cone(self, direction: np.ndarray, half_angle_rad: float) -> np.ndarray:
        """Indices of craters within ``half_angle_rad`` of the MCMF ``direction``."""
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u)
        chord = 2.0 * np.sin(min(half_angle_rad, np.pi) / 2.0)
        return np.asarray(self.tree.query_ball_point(u, chord), dtype=int)


_CACHE: dict[tuple[str, str, str, str], CraterCatalog] = {}


def load_catalog(
    data_dir: str | os.PathLike | None = None, *, verify: bool = True
) -> CraterCatalog:
    """Load and merge both catalogs (see :mod:`lunanet.catalog.data` for where they are found).

    Without ``data_dir`` and ``$LUNANET_DATA_DIR``, and with an empty user cache, this reads the
    compressed copy shipped in the package, so it works offline on a fresh install.
    Results are cached per resolved file pair and place, so repeated calls are free.
    """
    head = locate_catalog_file("HeadCraters.csv", data_dir, verify=verify)
    lroc = locate_catalog_file("LROCCraters.csv", data_dir, verify=verify)
    # The places are in the key so that a catalog says truly where it came from.
    key = (str(head.path.resolve()), str(lroc.path.resolve()), head.place, lroc.place)
    if key not in _CACHE:
        parts = {
            "head2010": read_head2010(head.path),
            "povilaitis2018": read_povilaitis2018(lroc.path),
        }
        source = head.place
        if lroc.place != head.place:
            source = f"{head.place} (Head 2010), {lroc.place} (Povilaitis 2018)"
        _CACHE[key] = CraterCatalog.from_raw(parts, str(head.path.parent), source)
    return _CACHE[key]


def footprint_cone(
    camera: Camera, pose: Pose, *, relief_m: float = 0.0
) -> tuple[np.ndarray, float]:
    """A cone (centre direction, half-angle in rad) around the Moon that holds the footprint.

    The image corners and centre are cast onto the sphere (or, for rays that miss it, the
    horizon); the cone is centred on the sub-camera point and reaches the farthest of them.
    """
    d = float(np.linalg.norm(pose.position))
    rad = moon.RADIUS_M + relief_m
    if d <= rad:
        raise GeometryError("camera is below the terrain")
    horizon = float(np.arccos(rad / d))
    w, h = camera.width - 1, camera.height - 1
    px = np.array([[0, 0], [w, 0], [0, h], [w, h], [w / 2, h / 2]], dtype=float)
    rays = camera.pixel_rays(px) @ pose.R  # camera -> MCMF
    up = pose.position / d
    cos_off = -(rays @ up)  # cosine of the angle between each ray and nadir
    off = np.arccos(np.clip(cos_off, -1, 1))
    sin_hit = d * np.sin(off) / rad
    central = np.where(
        (cos_off > 0) & (sin_hit < 1), np.arcsin(np.clip(sin_hit, 0, 1)) - off, horizon
    )
    return up, float(min(np.max(central), horizon))


def visible_craters(
    catalog: CraterCatalog,
    camera: Camera,
    pose: Pose,
    *,
    min_diameter_px: float = 4.0,
    max_diameter_px: float | None = None,
    margin_px: float = 0.0,
    fully_inside: bool = False,
    max_incidence_deg: float = 80.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Catalog craters whose rims a camera at ``pose`` can see.

    A crater is visible when its rim centre faces the camera (angle between the local vertical
    and the line of sight below ``max_incidence_deg``), its projected ellipse centre lies in the
    image grown by ``margin_px`` (or, with ``fully_inside``, the whole ellipse lies in the
    image), and its projected diameter ``2a`` is at least ``min_diameter_px`` (and at most
    ``max_diameter_px``).

    Returns
    -------
    index : numpy.ndarray of int, shape (M,)
        Rows of ``catalog``.
    ellipses : numpy.ndarray, shape (M, 5)
        Their projected ellipses ``(x, y, a, b, theta)`` in pixels.
    """
    up, half = footprint_cone(camera, pose)
    # Grow the cone by the margin (in pixels at nadir scale) so centres just outside still count.
    margin_rad = max(margin_px, 0.0) * pose.altitude_m / camera.focal_px / moon.RADIUS_M
    cand = catalog.query_cone(up, half + margin_rad)
    if len(cand) == 0:
        return cand, np.empty((0, 5))
    centers = catalog.positions_m[cand]
    los = pose.position - centers
    dist = np.linalg.norm(los, axis=1)
    cos_inc = np.einsum("ij,ij->i", los, catalog.unit_vectors[cand]) / dist
    keep = cos_inc > np.cos(np.radians(max_incidence_deg))
    # Cheap size pre-filter before the exact conic: the diameter in pixels is at most f*D/range.
    approx_d = camera.focal_px * 2 * catalog.radii_m[cand] / dist
    keep &= approx_d >= 0.5 * min_diameter_px
    cand = cand[keep]
    ell = project_craters(camera, pose, catalog.positions_m[cand], catalog.radii_m[cand])
    x, y, a = ell[:, 0], ell[:, 1], ell[:, 2]
    ok = np.isfinite(x)
    with np.errstate(invalid="ignore"):
        ok &= 2 * a >= min_diameter_px
        if max_diameter_px is not None:
            ok &= 2 * a <= max_diameter_px
        if fully_inside:
            ok &= (x - a >= -0.5) & (x + a <= camera.width - 0.5)
            ok &= (y - a >= -0.5) & (y + a <= camera.height - 0.5)
        else:
            ok &= (x >= -0.5 - margin_px) & (x <= camera.width - 0.5 + margin_px)
            ok &= (y >= -0.5 - margin_px) & (y <= camera.height - 0.5 + margin_px)
    return cand[ok], ell[ok]
