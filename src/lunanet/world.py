"""The "true" lunar surface of the simulation: which craters really exist, and where.

Two populations make the true crater set:

* **Catalog craters**, every row of the merged catalog, displaced by the catalog's own error:
  a horizontal offset drawn from ``N(0, position_sigma_m^2)`` per local east and north axis, and
  the diameter multiplied by ``N(1, diameter_sigma_frac^2)`` (the default scenario's catalog
  error; both may be zero).
* **Background craters**, the uncatalogued ones, drawn from a cumulative size-frequency
  distribution ``N(>D) = N_5 (D / 5 km)^-b`` with the equilibrium slope ``b = 2`` of lunar
  crater populations at kilometre sizes (Gault 1970; Melosh 1989, *Impact Cratering*, sec.
  10.3; Hartmann 1984, who found lunar surfaces near this equilibrium for D below a few km). The
  density ``N_5`` is calibrated on the catalog itself (7.5e-4 craters per km^2 above 5 km within
  the Povilaitis et al. 2018 coverage), so background and catalog join at 5 km. Maria, being
  younger (about 3.5 Ga against 4 Ga for the highlands; Neukum et al. 2001), carry a
  ``mare_density_factor`` of the highland density. Above 5 km only a ``uncatalogued_fraction``
  is added inside the Povilaitis latitude band (the catalog is nearly complete there), and the
  full density outside it; nothing is added above 20 km, where Head et al. 2010 is global.

Background craters are generated per surface tile, from ``(seed, size class, tile index)``
only, so a place looks the same from every frame of every trajectory, and a frame asks only for
the size classes it can resolve (``min_radius_m``), so coarse frames do not pay for invisible
craters while fine frames still see the same large ones.

Three worlds share this machinery (:func:`make_world` picks one by name):

* ``"synthetic"`` (:class:`World`): the catalog craters perturbed by the catalog error plus the
  background craters above; the renderer draws every crater from a morphometric profile. Fast,
  needs no elevation model, the default of the unit tests.
* ``"real"`` (:class:`RealWorld`): the surface is the GLD100 elevation model (Scholten et al.
  2012), so the catalog craters are the real ones, with the catalogs' real position and size
  errors and no artificial perturbation; only craters below what the DEM resolves (``D <
  subdem_max_diameter_m``, 4 km by default) are added from the same background generator, and
  :mod:`lunanet.render.real` renders them on top of the DEM relief.
* ``"wac"`` (:class:`WacWorld`): the real surface in real pixels, the LROC WAC mosaic seen
  through the camera on the GLD100 terrain (:mod:`lunanet.render.wac`); the catalog craters
  are the truth and nothing is added. For evaluation only, over the WAC test strip.

Tiles: size class ``k`` holds diameters ``[D0 2^k, D0 2^(k+1))`` with ``D0 = 250 m`` and lives on
a latitude-band grid of square-ish tiles of side ``~ 45 D0 2^k`` (about 30 craters per highland
tile); tile ``(i, j)`` is band ``i`` (equal latitude steps) and longitude cell ``j`` (equal
longitude steps, their number per band chosen from the band's widest latitude).

References
----------
Gault, D. E. (1970), Saturation and equilibrium conditions for impact cratering on the lunar
surface, Radio Science 5(2), 273-291.
Hartmann, W. K. (1984), Does crater "saturation equilibrium" occur in the solar system?,
Icarus 60, 56-74.
Head, J. W. et al. (2010), Global distribution of large lunar craters, Science 329, 1504-1507.
Povilaitis, R. Z. et al. (2018), Crater density differences: exploring regional resurfacing,
secondary crater populations, and crater saturation equilibrium on the Moon, PSS 162, 41-51.
Neukum, G., Ivanov, B. A., Hartmann, W. K. (2001), Cratering records in the inner solar system
in relation to the lunar reference system, Space Sci. Rev. 96, 55-86.
Wilhelms, D. E. (1987), The geologic history of the Moon, USGS Prof. Paper 1348 (maria).
Scholten, F. et al. (2012), GLD100: The near-global lunar 100 m raster DTM from LROC WAC stereo
image data, JGR 117, E00H17.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from lunanet import moon
from lunanet.catalog import DEFAULT_MAP, CraterCatalog, load_map
from lunanet.errors import ConfigError, GeometryError
from lunanet.worldkind import REAL_SURFACE_KINDS, WORLD_KINDS, WorldKind, is_real_surface

__all__ = [
    "MARIA",
    "REAL_SURFACE_KINDS",
    "WAC_ALT_KM",
    "WAC_TRACK_REGIONS",
    "WORLD_KINDS",
    "RealWorld",
    "TrueCraters",
    "WacWorld",
    "World",
    "default_world",
    "is_real_surface",
    "make_world",
    "mare_fraction",
    "noise_world_kind",
]


WAC_ALT_KM = 350.0
"""Default altitude of the wac world, km (the scenario's ``[orbit]`` when it names none, and
the matcher evaluation's frames): a 256 px, 70 deg frame then has ~1.9 km pixels, the WAC
mosaic's own (0.0625 deg = 1.895 km)."""

WAC_TRACK_REGIONS = ("test", "val", "train")
"""Regions of the WAC mosaic a wac world's tracks may be put in (``WacWorld.track_region``,
scenario ``[world] track_region``): the test strip (default, evaluation only), the validation
and the training region (:data:`lunanet.protocol.WAC_REGIONS` gives their bounds)."""

def noise_world_kind(kind: str) -> str:
    """The world kind whose measured noise figures and filter tuning a world of ``kind`` flies
    with: its own, for each of ``"real"``, ``"synthetic"`` and ``"wac"``.

    The wac world's figures (``measured_noise.json``, entry ``wac``) are measured on real WAC
    pixels in the WAC *training* region (``python -m benchmarks.bench_noise_model --world wac
    --wac-region train``: :class:`WacWorld` with ``track_region="train"``, footprints kept off
    75-105 E), never on the test strip the wac world evaluates over. Until issue 30 item 4 the
    wac world borrowed the real (rendered-terrain) world's figures, which left the filter
    overconfident on real pixels (mean NEES 17 LunaNet, 9 trinary).
    """
    return kind

# Major maria as (name, centre lat deg, centre lon deg, diameter km), after the IAU Gazetteer
# of Planetary Nomenclature; Oceanus Procellarum and Frigoris are irregular and are drawn as
# several overlapping discs. The map is a coarse albedo-unit map, not a geologic one.
MARIA: tuple[tuple[str, float, float, float], ...] = (
    ("Imbrium", 32.8, -15.6, 1120.0),
    ("Serenitatis", 28.0, 17.5, 650.0),
    ("Tranquillitatis", 8.5, 31.4, 820.0),
    ("Crisium", 17.0, 59.1, 520.0),
    ("Fecunditatis", -7.8, 51.3, 750.0),
    ("Nectaris", -15.2, 35.5, 330.0),
    ("Nubium", -21.3, -16.6, 680.0),
    ("Humorum", -24.4, -38.6, 380.0),
    ("Cognitum", -10.0, -23.1, 370.0),
    ("Insularum", 7.5, -30.9, 500.0),
    ("Vaporum", 13.3, 3.6, 240.0),
    ("Procellarum N", 30.0, -55.0, 900.0),
    ("Procellarum C", 12.0, -55.0, 1000.0),
    ("Procellarum S", -5.0, -45.0, 700.0),
    ("Procellarum W", 15.0, -70.0, 650.0),
    ("Frigoris W", 57.0, -30.0, 350.0),
    ("Frigoris C", 56.0, 0.0, 350.0),
    ("Frigoris E", 57.0, 30.0, 300.0),
    ("Orientale", -19.4, -92.8, 290.0),
    ("Moscoviense", 27.3, 147.9, 270.0),
    ("Smythii", 1.3, 87.5, 370.0),
    ("Marginis", 13.3, 86.1, 350.0),
    ("Australe", -38.9, 93.0, 550.0),
    ("Ingenii", -33.7, 163.5, 280.0),
)

_MARE_UNIT = moon.unit_vector_from_latlon(
    np.radians([m[1] for m in MARIA]), np.radians([m[2] for m in MARIA])
)
_MARE_HALF_ANGLE = np.array([m[3] for m in MARIA]) * 500.0 / moon.RADIUS_M
_MARE_EDGE_RAD = 40e3 / moon.RADIUS_M  # soft edge half-width, rad


def mare_fraction(unit_vectors: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """Fraction of mare (0 highland .. 1 mare) at MCMF unit vectors ``(..., 3)``.

    Each mare is a spherical cap with a soft 80 km edge whose boundary is made irregular by a
    low-frequency wobble (a fixed sum of sinusoids in the MCMF coordinates, ~ +-15% of the
    radius), so boundaries look like flooded basin margins rather than circles.

    Parameters
    ----------
    unit_vectors : array_like, shape (..., 3)
        MCMF unit vectors.
    seed : int
        Phase of the boundary wobble (the world seed).
    """
    u = np.asarray(unit_vectors, dtype=float)
    shape = u.shape[:-1]
    u = u.reshape(-1, 3)
    rng = np.random.default_rng([int(seed), 97])
    k = rng.normal(size=(4, 3)) * 9.0
    ph = rng.uniform(0, 2 * np.pi, 4)
    wob = np.zeros(len(u))
    for i in range(4):
        wob += np.sin(u @ k[i] + ph[i])
    wob *= 0.15 / 2.0
    out = np.zeros(len(u))
    cosang = u @ _MARE_UNIT.T  # (N, M)
    ang = np.arccos(np.clip(cosang, -1.0, 1.0))
    edge = (_MARE_HALF_ANGLE[None, :] * (1.0 + wob[:, None]) - ang) / _MARE_EDGE_RAD
    frac = np.clip(0.5 + 0.5 * edge, 0.0, 1.0)
    frac = frac * frac * (3 - 2 * frac)
    out = np.max(frac, axis=1) if frac.shape[1] else out
    return out.reshape(shape)


@dataclass(frozen=True, eq=False)
class TrueCraters:
    """A set of true craters (arrays, one row per crater).

    Attributes
    ----------
    center_m : numpy.ndarray, shape (N, 3)
        MCMF rim-circle centres on the reference sphere, m.
    radius_m : numpy.ndarray, shape (N,)
        Rim radii, m.
    catalog_id : numpy.ndarray of int, shape (N,)
        Catalog row id (:attr:`CraterCatalog.ids`), ``-1`` for background craters.
    freshness : numpy.ndarray, shape (N,)
        Degradation state, 1 fresh (sharp rim, bright ejecta) .. 0 heavily degraded.
    uid : numpy.ndarray of uint64, shape (N,)
        A stable per-crater key (same crater, same key, in every query) for per-crater texture
        phases.
    """

    center_m: np.ndarray
    radius_m: np.ndarray
    catalog_id: np.ndarray
    freshness: np.ndarray = field(default=None)  # type: ignore[assignment]
    uid: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = len(self.radius_m)
        if self.freshness is None:
            object.__setattr__(self, "freshness", np.ones(n))
        if self.uid is None:
            object.__setattr__(self, "uid", np.arange(n, dtype=np.uint64))
        for name in ("center_m", "catalog_id", "freshness", "uid"):
            if len(getattr(self, name)) != n:
                raise GeometryError(f"TrueCraters.{name} has a different length from radius_m")

    def __len__(self) -> int:
        return len(self.radius_m)

    def subset(self, index: np.ndarray) -> TrueCraters:
        """The rows ``index`` (boolean mask or integer indices)."""
        return TrueCraters(
            self.center_m[index], self.radius_m[index], self.catalog_id[index],
            self.freshness[index], self.uid[index],
        )

    @staticmethod
    def concatenate(parts: list[TrueCraters]) -> TrueCraters:
        if not parts:
            return TrueCraters(
                np.empty((0, 3)), np.empty(0), np.empty(0, dtype=np.int64),
                np.empty(0), np.empty(0, dtype=np.uint64),
            )
        return TrueCraters(
            np.concatenate([p.center_m for p in parts]).reshape(-1, 3),
            np.concatenate([p.radius_m for p in parts]),
            np.concatenate([p.catalog_id for p in parts]).astype(np.int64),
            np.concatenate([p.freshness for p in parts]),
            np.concatenate([p.uid for p in parts]).astype(np.uint64),
        )


_D0_M = 250.0  # smallest background diameter class edge, m
_N_CLASSES = 7  # 0.25 km .. 32 km
_TILE_FACTOR = 45.0  # tile side in units of the class's smallest diameter
_CACHE_TILES = 4096
_BIG_CATALOG_RADIUS_M = 30e3  # catalog craters above this are searched by brute force


def _freshness(rng: np.random.Generator, n: int) -> np.ndarray:
    """Degradation states, Beta(1.4, 1.8) (mean 0.44): a population in production-degradation
    equilibrium has craters of every state, more old than fresh (Fassett & Thomson 2014)."""
    return rng.beta(1.4, 1.8, size=n)


# Large craters of Copernican age (the youngest period, < ~1.1 Ga; Wilhelms 1987, table 13.1,
# and the IAU Gazetteer), as (lat deg, lon deg, diameter km): sharp rims, bright ejecta and
# rays in any true world, so they get freshness ~1 instead of a random state.
COPERNICAN_CRATERS: tuple[tuple[float, float, float], ...] = (
    (-43.3, -11.2, 85.0),  # Tycho
    (9.6, -20.1, 93.0),  # Copernicus
    (23.7, -47.4, 40.0),  # Aristarchus
    (8.1, -38.0, 31.0),  # Kepler
    (36.0, 102.9, 22.0),  # Giordano Bruno
    (22.4, -163.1, 71.0),  # Jackson
    (18.4, -113.5, 62.0),  # Ohm
    (-5.0, 123.1, 30.0),  # Necho
    (5.0, 120.5, 76.0),  # King
    (-10.3, -164.5, 49.0),  # Crookes
    (16.1, 46.8, 28.0),  # Proclus
    (8.1, -77.6, 43.0),  # Glushko (Olbers A)
    (61.8, 50.3, 31.0),  # Thales
    (73.4, -10.1, 51.0),  # Anaxagoras
    (-32.5, 54.2, 74.0),  # Stevinus
    (-8.9, 61.0, 132.0),  # Langrenus
    (-24.5, -63.7, 19.0),  # Byrgius A
)


class World:
    """The true craters of the simulated Moon (catalog + background), deterministic per seed.

    Parameters
    ----------
    catalog : CraterCatalog
        The known craters.
    seed : int
        World seed: catalog errors, background craters, degradation states, textures.
    position_sigma_m : float
        Catalog horizontal position error, 1-sigma per horizontal axis, m (>= 0).
    diameter_sigma_frac : float
        Catalog relative diameter error, 1-sigma (>= 0, < 0.5).
    background : bool
        Add uncatalogued background craters.
    background_n5_per_km2 : float
        Highland cumulative density of craters larger than 5 km, per km^2.
    sfd_slope : float
        Cumulative slope ``b`` of ``N(>D) ~ D^-b`` (1 < b < 4).
    mare_density_factor : float
        Background density on maria relative to highlands, in [0, 1].
    uncatalogued_fraction : float
        Fraction of the 5-20 km population missing from the catalog inside its latitude band.
    catalog_lat_limit_deg : float
        Latitude limit of the 5-20 km catalog's coverage, degrees.
    copernican : bool
        Give the large Copernican-age craters (:data:`COPERNICAN_CRATERS`) their fresh look.
    superposition : bool
        Thin background craters on young hosts (see Notes).
    background_max_diameter_m : float
        Background craters are only kept below this rim diameter, m (> 0; ``inf``: no limit
        beyond the generator's own 20 km). :class:`RealWorld` uses it to add only craters
        smaller than the elevation model resolves. The random draws do not depend on it, so a
        limit only removes craters, it never moves the others.
    slope_brightening : float or None
        Albedo gain of steep slopes per 20 deg of tilt (immature regolith; see
        :data:`lunanet.render.surface.SLOPE_BRIGHTENING`), >= 0; ``None``: the renderer's
        fitted value. The synthetic world defaults to 0, the photometry its shipped detector
        weights, trinary parameters, noise models and paper experiment were made with;
        :class:`RealWorld` defaults to ``None`` (the real Moon's slopes are brighter).

    Notes
    -----
    Superposition respects relative age: a background crater inside the rim of a catalog host
    at least four times larger survives with probability ``min(1, 1.3 (1 - f_host))``, with
    ``f_host`` the host's freshness, and on its ejecta (out to two radii) with a probability
    rising linearly to 1; so young craters such as Tycho have clean floors, old ones are
    peppered. Decided per tile, from the host and the tile's seed only.
    """

    kind = WorldKind.SYNTHETIC
    """World kind, one of :data:`WORLD_KINDS` (the renderer dispatches on it)."""

    def __init__(
        self,
        catalog: CraterCatalog,
        *,
        seed: int = 0,
        position_sigma_m: float = 100.0,
        diameter_sigma_frac: float = 0.05,
        background: bool = True,
        background_n5_per_km2: float = 8.4e-4,
        sfd_slope: float = 2.0,
        mare_density_factor: float = 0.4,
        uncatalogued_fraction: float = 0.05,
        catalog_lat_limit_deg: float = 60.0,
        copernican: bool = True,
        superposition: bool = True,
        background_max_diameter_m: float = np.inf,
        slope_brightening: float | None = 0.0,
    ) -> None:
        if slope_brightening is not None and not (
            isinstance(slope_brightening, (int, float, np.floating, np.integer))
            and not isinstance(slope_brightening, bool)
            and np.isfinite(slope_brightening) and slope_brightening >= 0
        ):
            raise ConfigError(
                f"World slope_brightening must be a finite number >= 0, or None for the "
                f"renderer's fitted value; got {slope_brightening!r}"
            )
        if not (background_max_diameter_m > 0):  # inf allowed, NaN refused
            raise ConfigError(
                f"World background_max_diameter_m must be > 0 m (inf: no limit); "
                f"got {background_max_diameter_m}"
            )
        checks = {
            "position_sigma_m": (position_sigma_m, 0.0, 1e5),
            "diameter_sigma_frac": (diameter_sigma_frac, 0.0, 0.499),
            "background_n5_per_km2": (background_n5_per_km2, 0.0, 1.0),
            "sfd_slope": (sfd_slope, 1.0, 4.0),
            "mare_density_factor": (mare_density_factor, 0.0, 1.0),
            "uncatalogued_fraction": (uncatalogued_fraction, 0.0, 1.0),
            "catalog_lat_limit_deg": (catalog_lat_limit_deg, 0.0, 90.0),
        }
        for name, (val, lo, hi) in checks.items():
            if not (np.isfinite(val) and lo <= val <= hi):
                raise ConfigError(f"World {name} must be in [{lo}, {hi}]; got {val}")
        if int(seed) != seed or seed < 0:
            raise ConfigError(f"World seed must be a non-negative integer; got {seed}")
        self.catalog = catalog
        self.seed = int(seed)
        self.position_sigma_m = float(position_sigma_m)
        self.diameter_sigma_frac = float(diameter_sigma_frac)
        self.background = bool(background)
        self.background_n5_per_km2 = float(background_n5_per_km2)
        self.sfd_slope = float(sfd_slope)
        self.mare_density_factor = float(mare_density_factor)
        self.uncatalogued_fraction = float(uncatalogued_fraction)
        self.catalog_lat_limit_deg = float(catalog_lat_limit_deg)
        self.copernican = bool(copernican)
        self.superposition = bool(superposition)
        self.background_max_diameter_m = float(background_max_diameter_m)
        self.slope_brightening = None if slope_brightening is None else float(slope_brightening)
        self._tiles: OrderedDict[tuple[int, int, int], TrueCraters] = OrderedDict()
        self._perturb_catalog()

    # ------------------------------------------------------------------ catalog craters
    def _perturb_catalog(self) -> None:
        cat = self.catalog
        rng = np.random.default_rng([self.seed, 1])
        n = len(cat)
        up = cat.unit_vectors
        east, north = moon.tangent_axes(up)
        de = rng.standard_normal(n) * self.position_sigma_m
        dn = rng.standard_normal(n) * self.position_sigma_m
        # Move along the sphere: tangent offset then renormalise (offsets << radius).
        p = up + (de[:, None] * east + dn[:, None] * north) / moon.RADIUS_M
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        scale = 1.0 + rng.standard_normal(n) * self.diameter_sigma_frac
        scale = np.clip(scale, 0.5, 1.5)
        fresh = _freshness(rng, n)
        copernican_rows = []
        if self.copernican:
            for lat, lon, d_km in COPERNICAN_CRATERS:
                dist = np.degrees(np.arccos(np.clip(up @ moon.unit_vector_from_latlon(
                    np.radians(lat), np.radians(lon)), -1, 1)))
                cand = np.nonzero((dist < 1.0) & (np.abs(cat.diameter_km / d_km - 1) < 0.3))[0]
                if len(cand):
                    row = int(cand[np.argmin(dist[cand])])
                    fresh[row] = 0.97
                    copernican_rows.append(row)
        self._copernican_ids = np.asarray(cat.ids, dtype=np.int64)[
            np.asarray(sorted(copernican_rows), dtype=np.int64)
        ]
        self._cat_unit = p
        self._cat = TrueCraters(
            p * moon.RADIUS_M,
            cat.radii_m * scale,
            np.asarray(cat.ids, dtype=np.int64),
            fresh,
            np.asarray(cat.ids, dtype=np.uint64) + np.uint64(1 << 62),
        )
        big = self._cat.radius_m > _BIG_CATALOG_RADIUS_M
        self._cat_big = np.nonzero(big)[0]
        self._cat_small = np.nonzero(~big)[0]
        self._cat_tree = cKDTree(p[self._cat_small])

    @property
    def catalog_craters(self) -> TrueCraters:
        """Every catalog crater at its true (perturbed) place and size."""
        return self._cat

    @property
    def copernican_ids(self) -> np.ndarray:
        """Catalog ids of the :data:`COPERNICAN_CRATERS` found in the catalog (sorted; empty
        when ``copernican`` is off)."""
        return self._copernican_ids

    # --------------------------------------------------------------- background craters
    def _density_per_m2(self, d_lo: float, d_hi: float) -> float:
        """Highland number density (per m^2) of craters with ``d_lo <= D < d_hi`` (m)."""
        b = self.sfd_slope
        n5 = self.background_n5_per_km2 * 1e-6
        return n5 * ((d_lo / 5e3) ** -b - (d_hi / 5e3) ** -b)

    @staticmethod
    def _class_grid(k: int) -> tuple[int, float]:
        side = _TILE_FACTOR * _D0_M * 2**k / moon.RADIUS_M  # rad
        n_lat = max(1, int(np.ceil(np.pi / side)))
        return n_lat, np.pi / n_lat

    @staticmethod
    def _n_lon(i: int, n_lat: int, dlat: float) -> int:
        lat1 = -np.pi / 2 + i * dlat
        lat2 = lat1 + dlat
        widest = 0.0 if lat1 < 0 < lat2 else min(abs(lat1), abs(lat2))
        return max(1, int(np.ceil(2 * np.pi * np.cos(widest) / dlat)))

    def _tile(self, k: int, i: int, j: int) -> TrueCraters:
        key = (k, i, j)
        hit = self._tiles.get(key)
        if hit is not None:
            self._tiles.move_to_end(key)
            return hit
        n_lat, dlat = self._class_grid(k)
        n_lon = self._n_lon(i, n_lat, dlat)
        dlon = 2 * np.pi / n_lon
        lat1 = -np.pi / 2 + i * dlat
        lat2 = lat1 + dlat
        lon1 = -np.pi + j * dlon
        area = dlon * (np.sin(lat2) - np.sin(lat1)) * moon.RADIUS_M**2
        d_lo, d_hi = _D0_M * 2**k, _D0_M * 2 ** (k + 1)
        rng = np.random.default_rng([self.seed, 2, k, i, j])
        n = rng.poisson(self._density_per_m2(d_lo, d_hi) * area)
        z = rng.uniform(np.sin(lat1), np.sin(lat2), n)
        lon = rng.uniform(lon1, lon1 + dlon, n)
        b = self.sfd_slope
        u = rng.uniform(0.0, 1.0, n)
        diam = (d_lo**-b - u * (d_lo**-b - d_hi**-b)) ** (-1.0 / b)
        keep_u = rng.uniform(0.0, 1.0, n)
        fresh = _freshness(rng, n)
        lat = np.arcsin(np.clip(z, -1, 1))
        unit = moon.unit_vector_from_latlon(lat, lon).reshape(-1, 3)
        # Thinning: maria are less cratered; the catalog already holds most 5-20 km craters.
        p_keep = 1.0 - (1.0 - self.mare_density_factor) * mare_fraction(unit, seed=self.seed)
        in_band = np.abs(np.degrees(lat)) <= self.catalog_lat_limit_deg
        big = diam >= 5e3
        p_keep = np.where(big & in_band, p_keep * self.uncatalogued_fraction, p_keep)
        p_keep = np.where((diam >= 20e3) | (diam >= self.background_max_diameter_m), 0.0, p_keep)
        complete = self.catalog.complete
        if n and complete is not None:
            # Where the map lists every crater down to its limit (LU1319381's tiles), those
            # sizes are the map's craters: none is added. Only removes, never moves, craters.
            lat_d, lon_d = np.degrees(lat), np.degrees(lon)
            full = complete.covers(lat_d, lon_d) & (diam >= complete.min_diameter_km * 1e3)
            p_keep = np.where(full, 0.0, p_keep)
        if n and self.superposition:
            p_keep = p_keep * self._host_survival(unit, diam / 2.0)
        keep = keep_u < p_keep
        idx = np.nonzero(keep)[0]
        uid = (
            (np.uint64(k) << np.uint64(56))
            ^ (np.uint64(i) << np.uint64(40))
            ^ (np.uint64(j) << np.uint64(16))
            ^ idx.astype(np.uint64)
        )
        out = TrueCraters(
            unit[keep] * moon.RADIUS_M,
            diam[keep] / 2.0,
            np.full(int(keep.sum()), -1, dtype=np.int64),
            fresh[keep],
            uid,
        )
        self._tiles[key] = out
        if len(self._tiles) > _CACHE_TILES:
            self._tiles.popitem(last=False)
        return out

    def _host_survival(self, unit: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
        """Survival probability of small craters superposed on younger catalog hosts."""
        out = np.ones(len(unit))

        def apply(rows: np.ndarray, cand: np.ndarray) -> None:
            d = np.arccos(np.clip(unit[rows] @ self._cat_unit[cand].T, -1.0, 1.0))
            d *= moon.RADIUS_M
            rh = self._cat.radius_m[cand][None, :]
            host = (d < 2.0 * rh) & (rh >= 4.0 * radius_m[rows, None])
            if not np.any(host):
                return
            p_in = np.minimum(1.0, 1.3 * (1.0 - self._cat.freshness[cand]))[None, :]
            x = d / rh
            p = np.where(x <= 1.0, p_in, 1.0 - (1.0 - p_in) * (2.0 - x))
            p = np.where(host, p, 1.0)
            out[rows] = np.minimum(out[rows], p.min(axis=1))

        if len(self._cat_big):
            apply(np.arange(len(unit)), self._cat_big)
        # Candidate hosts: one ball around the craters' centroid that holds every ball of
        # 2 x 30 km around each of them (a superset of the hosts; non-hosts give p = 1, so the
        # result is that of a per-crater query, in one KD-tree call instead of n).
        c = unit.sum(axis=0)
        c = c / np.linalg.norm(c)
        spread = float(np.arccos(np.clip(unit @ c, -1.0, 1.0)).max())
        reach = min(spread + 2 * _BIG_CATALOG_RADIUS_M / moon.RADIUS_M, np.pi)
        near = self._cat_tree.query_ball_point(c, 2.0 * np.sin(reach / 2.0) * (1 + 1e-9))
        if near:
            apply(np.arange(len(unit)), self._cat_small[np.sort(np.asarray(near, dtype=int))])
        return out

    def _tiles_in_cone(self, k: int, lat_c: float, lon_c: float, half: float):
        n_lat, dlat = self._class_grid(k)
        lat_lo, lat_hi = lat_c - half, lat_c + half
        i0 = max(0, int(np.floor((lat_lo + np.pi / 2) / dlat)))
        i1 = min(n_lat - 1, int(np.floor((lat_hi + np.pi / 2) / dlat)))
        for i in range(i0, i1 + 1):
            n_lon = self._n_lon(i, n_lat, dlat)
            b1 = -np.pi / 2 + i * dlat
            far = max(abs(b1), abs(b1 + dlat))
            if lat_hi >= np.pi / 2 or lat_lo <= -np.pi / 2 or np.cos(far) < np.sin(half) + 1e-9:
                js = range(n_lon)
            else:
                # Longitude half-width of the cone at the band's most poleward latitude.
                w = np.arcsin(min(1.0, np.sin(half) / np.cos(far)))
                dlon = 2 * np.pi / n_lon
                j0 = int(np.floor((lon_c - w + np.pi) / dlon))
                j1 = int(np.floor((lon_c + w + np.pi) / dlon))
                if j1 - j0 + 1 >= n_lon:
                    js = range(n_lon)
                else:
                    js = sorted({jj % n_lon for jj in range(j0, j1 + 1)})
            for j in js:
                yield i, j

    # ----------------------------------------------------------------------- queries
    def craters_in_cone(
        self,
        direction: np.ndarray,
        half_angle_rad: float,
        *,
        min_radius_m: float = 0.0,
        reach: float = 0.0,
    ) -> TrueCraters:
        """True craters whose centres lie within ``half_angle_rad`` of an MCMF ``direction``.

        Parameters
        ----------
        direction : array_like, shape (3,)
            MCMF direction of the cone axis (any length > 0).
        half_angle_rad : float
            Cone half-angle, rad, in [0, pi].
        min_radius_m : float
            Leave out craters with a true rim radius below this (m); background size classes
            entirely below it are not generated at all.
        reach : float
            Also return craters whose centres lie outside the cone but within ``reach`` rim
            radii of it (for a renderer: craters whose ejecta reach into the field), >= 0.

        Returns
        -------
        TrueCraters
            Catalog craters first (by catalog id), then background craters, each group in a
            fixed order, so the same query gives the same arrays.
        """
        u = np.asarray(direction, dtype=float).reshape(-1)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) == 0:
            raise GeometryError(f"cone direction must be a finite nonzero 3-vector; got {u}")
        if not (np.isfinite(half_angle_rad) and 0.0 <= half_angle_rad <= np.pi):
            raise GeometryError(f"cone half-angle must be in [0, pi] rad; got {half_angle_rad}")
        if not (np.isfinite(min_radius_m) and min_radius_m >= 0):
            raise GeometryError(f"min_radius_m must be a finite number >= 0; got {min_radius_m}")
        if not (np.isfinite(reach) and reach >= 0):
            raise GeometryError(f"reach must be a finite number >= 0; got {reach}")
        u = u / np.linalg.norm(u)
        grow = reach * _BIG_CATALOG_RADIUS_M / moon.RADIUS_M
        chord = 2.0 * np.sin(min(half_angle_rad + grow, np.pi) / 2.0)
        small = self._cat_small[
            np.asarray(self._cat_tree.query_ball_point(u, chord), dtype=int)
        ]
        idx = np.sort(np.concatenate([small, self._cat_big]))
        ang = np.arccos(np.clip(self._cat_unit[idx] @ u, -1.0, 1.0))
        rad = self._cat.radius_m[idx]
        ok = (ang <= half_angle_rad + reach * rad / moon.RADIUS_M) & (rad >= min_radius_m)
        parts = [self._cat.subset(idx[ok])]
        if self.background:
            lat_c, lon_c, _ = moon.vector_to_latlon(u)
            tiles = []
            for k in range(_N_CLASSES):
                if _D0_M * 2 ** (k + 1) / 2.0 < min_radius_m:
                    continue
                if _D0_M * 2**k >= self.background_max_diameter_m:
                    break
                half_k = min(half_angle_rad + reach * _D0_M * 2**k / moon.RADIUS_M, np.pi)
                for i, j in self._tiles_in_cone(k, float(lat_c), float(lon_c), half_k):
                    t = self._tile(k, i, j)
                    if len(t):
                        tiles.append(t)
            if tiles:
                bg = TrueCraters.concatenate(tiles)
                cosang = np.clip(bg.center_m @ u / moon.RADIUS_M, -1.0, 1.0)
                limit = half_angle_rad + reach * bg.radius_m / moon.RADIUS_M
                inside = np.arccos(cosang) <= limit
                inside &= bg.radius_m >= min_radius_m
                parts.append(bg.subset(inside))
        return TrueCraters.concatenate(parts)


@lru_cache(maxsize=8)
def default_world(seed: int = 0) -> World:
    """The default :class:`World` for ``seed`` on :func:`~lunanet.catalog.load_catalog` (cached)."""
    return World(load_map(DEFAULT_MAP), seed=seed)


class RealWorld(World):
    """The real Moon: surface from an elevation model, catalog craters as they really are.

    The catalog craters are the catalog rows unperturbed (``position_sigma_m = 0``,
    ``diameter_sigma_frac = 0``): the terrain is the DEM, so the difference between a catalog
    rim and the rim the terrain shows *is* the catalog's real error, and no artificial error is
    drawn. Below the DEM's resolution the background-crater generator of :class:`World` adds
    seeded craters smaller than ``subdem_max_diameter_m`` (the only craters the renderer draws
    from a profile; catalog craters are never redrawn, they are in the DEM).

    Parameters
    ----------
    catalog : CraterCatalog
        The known craters.
    dem : lunanet.render.dem.Dem, optional
        The elevation model (heights above the 1737.4 km sphere, m). ``None``: loaded on first
        use with ``lunanet.render.dem.load_dem(dem_dir)``.
    dem_dir : str or os.PathLike, optional
        Folder of the DEM files when ``dem`` is not given (``None``: the usual search,
        ``$LUNANET_DEM_DIR`` first).
    seed : int
        World seed: sub-DEM craters, their degradation states, textures, albedo pattern.
    background : bool
        Add the sub-DEM craters.
    subdem_max_diameter_m : float
        Largest sub-DEM crater diameter, m (> 0). The 64 px/deg GLD100 (474 m pixels) resolves
        craters poorly below ~5 km (10 px; see ``shared/data/real/README.md``), and the catalog
        starts at 5 km, so 4 km (8.4 DEM pixels) adds only craters the DEM cannot show while
        leaving a small margin below the catalog.
    truth_min_dem_px : float
        A catalog crater is in the frame truth only when the DEM resolves its rim: diameter
        at least this many DEM pixels (10 px = 4.7 km on GLD100, i.e. every catalog crater of
        the merged Head + Povilaitis catalog, which starts at 5 km).
    background_n5_per_km2, sfd_slope, mare_density_factor, superposition, copernican
        As for :class:`World` (the size-frequency law of the sub-DEM craters, their thinning on
        maria and on young hosts, and which catalog craters get rays).
    slope_brightening : float or None
        As for :class:`World`; default ``None``, the renderer's value fitted to the WAC
        (:data:`lunanet.render.surface.SLOPE_BRIGHTENING`).

    Notes
    -----
    The world is in the ``world`` stage, left of ``render``; it only *holds* the DEM handle.
    The DEM reader lives in :mod:`lunanet.render.dem` (it reads GeoTIFFs through
    :mod:`lunanet.render.mosaic`), so it is imported lazily, when no ``dem`` was given.
    """

    kind = WorldKind.REAL

    def __init__(
        self,
        catalog: CraterCatalog,
        *,
        dem=None,
        dem_dir=None,
        seed: int = 0,
        background: bool = True,
        subdem_max_diameter_m: float = 4000.0,
        truth_min_dem_px: float = 10.0,
        background_n5_per_km2: float = 8.4e-4,
        sfd_slope: float = 2.0,
        mare_density_factor: float = 0.4,
        superposition: bool = True,
        copernican: bool = True,
        slope_brightening: float | None = None,
    ) -> None:
        if not (np.isfinite(subdem_max_diameter_m) and subdem_max_diameter_m > 0):
            raise ConfigError(
                f"RealWorld subdem_max_diameter_m must be a finite number of metres > 0; "
                f"got {subdem_max_diameter_m}"
            )
        if not (np.isfinite(truth_min_dem_px) and truth_min_dem_px >= 0):
            raise ConfigError(
                f"RealWorld truth_min_dem_px must be a number of DEM pixels >= 0; "
                f"got {truth_min_dem_px}"
            )
        super().__init__(
            catalog,
            seed=seed,
            position_sigma_m=0.0,
            diameter_sigma_frac=0.0,
            background=background,
            background_n5_per_km2=background_n5_per_km2,
            sfd_slope=sfd_slope,
            mare_density_factor=mare_density_factor,
            copernican=copernican,
            superposition=superposition,
            background_max_diameter_m=subdem_max_diameter_m,
            slope_brightening=slope_brightening,
        )
        self.subdem_max_diameter_m = float(subdem_max_diameter_m)
        self.truth_min_dem_px = float(truth_min_dem_px)
        self.dem_dir = dem_dir
        self._dem = dem

    @property
    def dem(self):
        """The elevation model (loaded on first use when none was given)."""
        if self._dem is None:
            from lunanet.render.dem import load_dem  # render stage: see the class Notes

            self._dem = load_dem(self.dem_dir)
        return self._dem

    @property
    def truth_min_diameter_m(self) -> float:
        """Smallest catalog diameter (m) whose rim the DEM's finest grid resolves
        (``truth_min_dem_px``; where it matters per place, :meth:`in_dem` decides)."""
        return self.truth_min_dem_px * float(self.dem.pixel_m)

    def in_dem(self, craters: TrueCraters) -> np.ndarray:
        """Which of ``craters`` the DEM itself shows: catalog craters of at least
        :attr:`truth_min_diameter_m`. The others (background craters, and map craters below
        the DEM's resolution, such as LU1319381's 1-4.7 km craters on the 474 m GLD100) are
        drawn by the renderer from a crater profile at their place."""
        is_cat = craters.catalog_id >= 0
        dem = self.dem
        if not hasattr(dem, "resolved_pixel_m_at"):  # a stand-in DEM: one limit everywhere
            return is_cat & (2.0 * craters.radius_m >= self.truth_min_diameter_m)
        # The limit is the finest relief the DEM holds at the crater (its 256 px/deg blocks
        # hold no more than the 64 px/deg bands: render.dem.Dem.resolved_pixel_m_at), not
        # the finest grid anywhere: a crater the place's DEM cannot show is drawn from a
        # profile. On one plain grid this is the old limit, to the bit.
        lat, lon, _ = moon.vector_to_latlon(np.asarray(craters.center_m, float).reshape(-1, 3))
        limit = self.truth_min_dem_px * dem.resolved_pixel_m_at(np.degrees(lat), np.degrees(lon))
        return is_cat & (2.0 * craters.radius_m >= limit)


class WacWorld(RealWorld):
    """The real Moon seen in real pixels: the LROC WAC mosaic over the GLD100 terrain.

    As :class:`RealWorld` (the catalog craters unperturbed, the DEM the surface the camera's
    rays meet), but the frames are resampled from the WAC global morphologic mosaic
    (:mod:`lunanet.render.wac`) instead of rendered, so nothing is added below the DEM's
    resolution (no background craters: uncatalogued craters are simply in the pixels, as on
    the Moon) and the truth is the catalog's.

    Parameters
    ----------
    catalog : CraterCatalog
        The known craters (the crater map).
    dem, dem_dir
        As for :class:`RealWorld`.
    mosaic : lunanet.render.mosaic.MosaicSet, optional
        The WAC mosaic. ``None``: loaded on first use with
        ``lunanet.render.mosaic.load_wac_mosaic(wac_dir)``.
    wac_dir : str or os.PathLike, optional
        Folder of the WAC GeoTIFFs when ``mosaic`` is not given (``None``: the usual search,
        ``$LUNANET_WAC_DIR`` first, then the user cache).
    seed : int
        World seed (kept for the common interface; nothing random is drawn in this world).
    track_region : str or None
        The WAC region (:data:`lunanet.protocol.WAC_REGIONS`) the closed-loop ground tracks
        and frame centres stay inside (:data:`WAC_TRACK_REGIONS`): ``"test"`` (80-100 E,
        35 S-35 N; default: evaluation), ``"val"`` (80-50 W: consistency checks) or
        ``"train"`` (50 W-80 E: measuring the noise figures), or ``None``: anywhere the mosaic
        and the DEM cover. Frame footprints must in any case lie inside the mosaic; in the
        ``"val"`` and ``"train"`` regions they are also kept off the longitudes no training
        frame may touch (75-105 E, :func:`lunanet.protocol.wac_footprint_coverage`).

    Notes
    -----
    The mosaic reader lives in the render stage (it reads GeoTIFFs through
    :mod:`lunanet.render.mosaic`), so it is imported lazily, like the DEM's.
    """

    kind = WorldKind.WAC

    def __init__(self, catalog: CraterCatalog, *, dem=None, dem_dir=None, mosaic=None,
                 wac_dir=None, seed: int = 0, track_region: str | None = "test") -> None:
        if track_region is not None and track_region not in WAC_TRACK_REGIONS:
            raise ConfigError(f"unknown wac track_region {track_region!r}; accepted: "
                              f"{', '.join(WAC_TRACK_REGIONS)}")
        super().__init__(catalog, dem=dem, dem_dir=dem_dir, seed=seed, background=False,
                         copernican=False)
        self.wac_dir = wac_dir
        self.track_region = track_region
        self._mosaic = mosaic

    @property
    def mosaic(self):
        """The WAC mosaic (:class:`lunanet.render.mosaic.MosaicSet`; loaded on first use)."""
        if self._mosaic is None:
            from lunanet.render.mosaic import load_wac_mosaic  # raster access: see the class Notes

            self._mosaic = load_wac_mosaic(self.wac_dir)
        return self._mosaic


_REAL_WORLDS: OrderedDict[tuple, RealWorld] = OrderedDict()
"""Real worlds made by :func:`make_world` from a DEM folder, by (seed, folder)."""


def make_world(kind: str, *, seed: int = 0, dem_dir=None, dem=None,
               map_name: str = DEFAULT_MAP, data_dir=None, wac_dir=None,
               track_region: str = "test") -> World:
    """The true world of a simulation, by name, on the crater map ``map_name``.

    Parameters
    ----------
    kind : {"real", "synthetic", "wac"}
        ``"real"``: :class:`RealWorld` on the GLD100 DEM (the default scenario's world);
        ``"synthetic"``: :func:`default_world` (catalog perturbed by the catalog error plus
        background craters; needs no DEM, the fast default of unit tests); ``"wac"``:
        :class:`WacWorld` (the LROC WAC mosaic's pixels on the GLD100 DEM; needs both).
    seed : int
        World seed (>= 0).
    dem_dir : str or os.PathLike, optional
        DEM folder for ``"real"`` (``None``: ``$LUNANET_DEM_DIR``, then the usual places);
        ignored for ``"synthetic"``.
    dem : lunanet.render.dem.Dem, optional
        A DEM already loaded (e.g. ``Dem.from_array`` in tests); wins over ``dem_dir``.
    map_name : {"head-povilaitis", "lu1319381", "auto"}
        The crater map (:func:`lunanet.catalog.load_map`): the world's catalog craters are
        the map's, so the truth of a real-terrain frame is complete to the map's limit
        (LU1319381: 1 km) where the map covers.
    data_dir : path-like, optional
        Folder of the catalog and map files (``None``: the usual search).
    wac_dir : path-like, optional
        WAC mosaic folder for ``"wac"`` (``None``: ``$LUNANET_WAC_DIR``, then the user cache);
        ignored otherwise.
    track_region : {"test", "val", "train"}
        ``"wac"``: the WAC region its tracks and frames are put in (:class:`WacWorld`);
        ignored otherwise.

    Returns
    -------
    World
        Real worlds made from ``dem_dir`` are cached per ``(seed, dem_dir, map)``, so repeated
        calls share the DEM's read cache.

    Raises
    ------
    ConfigError
        Unknown ``kind``, bad seed or unknown ``track_region``.
    DataNotFoundError
        ``"real"`` or ``"wac"`` and no DEM found, or ``"wac"`` and no WAC mosaic found (the
        message lists where it looked).
    """
    name = kind.strip().lower() if isinstance(kind, str) else kind
    if name not in WORLD_KINDS:
        raise ConfigError(f"unknown world kind {kind!r}; accepted: {', '.join(WORLD_KINDS)}")
    if int(seed) != seed or seed < 0:
        raise ConfigError(f"world seed must be a non-negative integer; got {seed!r}")
    catalog = load_map(map_name, data_dir)
    if name == "synthetic":
        if catalog.map_name == DEFAULT_MAP and data_dir is None:
            return default_world(int(seed))
        return World(catalog, seed=int(seed))
    if name == "wac":
        if track_region not in WAC_TRACK_REGIONS:
            raise ConfigError(f"unknown wac track_region {track_region!r}; accepted: "
                              f"{', '.join(WAC_TRACK_REGIONS)}")
        from lunanet.render.mosaic import load_wac_mosaic  # raster access: see WacWorld's Notes

        mosaic = load_wac_mosaic(wac_dir)  # first: a missing mosaic is named before the DEM
    if dem is not None:
        if name == "wac":
            return WacWorld(catalog, dem=dem, mosaic=mosaic, wac_dir=wac_dir, seed=int(seed),
                            track_region=track_region)
        return RealWorld(catalog, dem=dem, seed=int(seed))
    # The DEM a None dem_dir means depends on $LUNANET_DEM_DIR at the time of the call.
    key = (int(seed), str(dem_dir) if dem_dir is not None else
           "$" + os.environ.get("LUNANET_DEM_DIR", ""), id(catalog))
    if name == "wac":
        key = (*key, "wac", id(mosaic), track_region)
    hit = _REAL_WORLDS.get(key)
    if hit is None or hit.catalog is not catalog:
        from lunanet.render.dem import load_dem  # render stage: see RealWorld's Notes

        if name == "wac":
            hit = WacWorld(catalog, dem=load_dem(dem_dir), dem_dir=dem_dir, mosaic=mosaic,
                           wac_dir=wac_dir, seed=int(seed), track_region=track_region)
        else:
            hit = RealWorld(catalog, dem=load_dem(dem_dir), dem_dir=dem_dir, seed=int(seed))
        _REAL_WORLDS[key] = hit
        if len(_REAL_WORLDS) > 4:
            _REAL_WORLDS.popitem(last=False)
    return hit
