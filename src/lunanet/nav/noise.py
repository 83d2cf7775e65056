"""Measured noise models of the navigator: landmark error, centre noise, sun-ward bias.

The figures a navigator runs with (:class:`NoiseFigures`) come, one source each, from the
scenario's ``[filter]`` / ``[match]`` TOML where given, else from the detector's measured
measurement model shipped beside its weights (``lunanet/detect/weights/measured_noise.json``,
read by :func:`lunanet.detect.registry.measured_noise`; written by ``python -m
benchmarks.bench_noise_model --world synthetic|real --package-data ...`` on training-region
frames, with its provenance: command, frames, seed, weights SHA-256, renderer). Per detector
and world it holds the per-frame centre noise (the filter's ``R``), the per-crater static
offset of the detected centre (a landmark error: :func:`landmark_model`), the matcher's
diameter error, the radius bias, the sun-ward centre bias (:func:`remove_sun_bias`) and the
tail statistics. :meth:`lunanet.sim.scenario.FilterConfig.noise_figures` resolves them.

Catalog landmark error model: the horizontal uncertainty of each catalog crater.

A navigator that places a catalog crater as a landmark must say how far the crater it will
*see* may lie from where the catalog puts it. That error is the catalog's own position error
plus the difference between the catalog's rim circle and the rim a detector finds in the
image (the shading edge of an irregular real rim), and it grows with the crater: measured on
real-terrain frames (``benchmarks/bench_noise_model.py``), the offsets of a detector's
ellipse centres from the catalog rims at their DEM heights are a few percent of the radius.
The model is, per catalog source (:data:`lunanet.catalog.SOURCES`),

    sigma_h(R) = sqrt(s0^2 + (k R)^2)        (m, per horizontal axis)

with ``R`` the catalog rim radius (m). A constant sigma (the synthetic world's 100 m) is
``s0 = sigma, k = 0`` for every source (:meth:`CatalogErrorModel.constant`).

:class:`lunanet.nav.navigator.Navigator` evaluates it once per catalog and uses it for the
filter's prior of every new crater (:func:`lunanet.nav.ekf.feature_prior_covariance`, the
vertical sigma unchanged) and for the matcher's predicted-centre covariance
(``match_craters(..., catalog_sigma_m=...)``); :mod:`lunanet.sim.trial` gives the bound the same
priors.

:data:`MEASURED_REAL_CATALOG_ERROR` holds the figures measured for the shipped detectors in the
real world; the scenario config (``[filter.catalog_error]``, :mod:`lunanet.sim.scenario`)
selects or overrides them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lunanet.catalog import SOURCES
from lunanet.errors import ConfigError, GeometryError
from lunanet.worldkind import is_real_surface

__all__ = [
    "MEASURED_REAL_CATALOG_ERROR",
    "CatalogErrorModel",
    "NoiseFigures",
    "SourceError",
    "landmark_model",
    "remove_sun_bias",
]


@dataclass(frozen=True)
class SourceError:
    """Horizontal error of one catalog source: ``sqrt(s0_m^2 + (k_radius R)^2)`` (m).

    Parameters
    ----------
    s0_m : float
        Size-independent part, m (>= 0).
    k_radius : float
        Part proportional to the rim radius ``R``, dimensionless (in [0, 1)).
    """

    s0_m: float
    k_radius: float = 0.0

    def __post_init__(self) -> None:
        for name in ("s0_m", "k_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ConfigError(f"SourceError.{name} must be a number; got {v!r}")
            if not math.isfinite(float(v)) or float(v) < 0:
                raise ConfigError(f"SourceError.{name} must be finite and >= 0; got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.k_radius >= 1.0:
            raise ConfigError(f"SourceError.k_radius must be < 1 (a fraction of the radius); "
                              f"got {self.k_radius}")
        if self.s0_m == 0 and self.k_radius == 0:
            raise ConfigError("SourceError needs s0_m > 0 or k_radius > 0 (a zero sigma makes "
                              "the landmark prior singular)")

    def sigma_m(self, radius_m: Any) -> np.ndarray:
        """``sqrt(s0^2 + (k R)^2)`` (m) for rim radii ``radius_m`` (m, any shape)."""
        return np.hypot(self.s0_m, self.k_radius * np.asarray(radius_m, dtype=float))


@dataclass(frozen=True)
class CatalogErrorModel:
    """Horizontal 1-sigma position error of catalog craters, per source.

    Parameters
    ----------
    head2010, povilaitis2018 : SourceError
        The figures of the Head et al. (2010) and Povilaitis et al. (2018) craters.
    lu1319381 : SourceError or None
        The figure of the LU1319381 craters (the dense map); ``None``: not measured, and an LU
        crater takes the Povilaitis figure (:meth:`source_error`), the larger catalog error
        of the two (LU's rims are DEM-fitted; Povilaitis' centres lie a median 0.09 R from
        them), so the filter errs on the cautious side until a figure is measured.
    """

    head2010: SourceError
    povilaitis2018: SourceError
    lu1319381: SourceError | None = None

    def __post_init__(self) -> None:
        for name in SOURCES:
            v = getattr(self, name)
            if v is None and name == "lu1319381":
                continue
            if not isinstance(v, SourceError):
                raise ConfigError(f"CatalogErrorModel.{name} must be a SourceError; got "
                                  f"{v!r}")

    def source_error(self, name: str) -> SourceError:
        """The figure used for craters of source ``name`` (LU1319381 without its own figure:
        Povilaitis')."""
        v = getattr(self, name)
        return self.povilaitis2018 if v is None else v

    @classmethod
    def constant(cls, sigma_m: float) -> CatalogErrorModel:
        """The same ``sigma_m`` (m) for every crater of every source."""
        s = SourceError(float(sigma_m), 0.0)
        return cls(s, s, s)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> CatalogErrorModel:
        """From ``{"head2010": {"s0_m": .., "k_radius": ..}, "povilaitis2018": {...}}`` and,
        optionally, ``"lu1319381": {...}``."""
        need = {"head2010", "povilaitis2018"}
        if (not isinstance(values, dict) or not need <= set(values)
                or not set(values) <= set(SOURCES)):
            raise ConfigError(f"a catalog error model needs the sources head2010 and "
                              f"povilaitis2018 (and may have lu1319381); got "
                              f"{sorted(values) if isinstance(values, dict) else values!r}")
        try:
            return cls(**{s: SourceError(**dict(values[s])) for s in SOURCES if s in values})
        except TypeError as exc:
            raise ConfigError(f"bad catalog error model {values!r}: {exc}; each source takes "
                              "s0_m and k_radius") from None

    def to_dict(self) -> dict[str, dict[str, float]]:
        """The figures by source (``lu1319381`` only when it has its own)."""
        return {s: {"s0_m": getattr(self, s).s0_m, "k_radius": getattr(self, s).k_radius}
                for s in SOURCES if getattr(self, s) is not None}

    def scaled(self, factor: float) -> CatalogErrorModel:
        """Every sigma times ``factor`` (> 0): ``s0`` and ``k`` of each source scaled."""
        f = float(factor)
        if not (math.isfinite(f) and f > 0):
            raise ConfigError(f"a catalog error factor must be finite and > 0; got {factor!r}")
        return CatalogErrorModel(**{s: SourceError(getattr(self, s).s0_m * f,
                                                   getattr(self, s).k_radius * f)
                                    for s in SOURCES if getattr(self, s) is not None})

    @property
    def is_constant(self) -> bool:
        """Whether every crater gets the same sigma (no radius term, equal sources)."""
        return (self.head2010 == self.povilaitis2018 == self.source_error("lu1319381")
                and self.head2010.k_radius == 0.0)

    def horizontal_sigma_m(self, source: Any, radius_m: Any) -> np.ndarray:
        """Horizontal 1-sigma (m) of craters of ``source`` (indices into
        :data:`lunanet.catalog.SOURCES`) with rim radii ``radius_m`` (m); same shapes.

        Raises
        ------
        GeometryError
            Shapes differ, a source index is unknown, or a radius is negative or not finite.
        """
        src = np.asarray(source)
        r = np.asarray(radius_m, dtype=float)
        if src.shape != r.shape:
            raise GeometryError(f"source and radius_m must have the same shape; got "
                                f"{src.shape} and {r.shape}")
        if r.size and (not np.all(np.isfinite(r)) or np.any(r < 0)):
            raise GeometryError("crater radii must be finite and >= 0 m")
        out = np.empty(r.shape)
        known = np.zeros(r.shape, dtype=bool)
        for k, name in enumerate(SOURCES):
            sel = src == k
            out[sel] = self.source_error(name).sigma_m(r[sel])
            known |= sel
        if not np.all(known):
            bad = sorted({int(v) for v in np.unique(src[~known])})
            raise GeometryError(f"unknown catalog source index {bad}; accepted: 0.."
                                f"{len(SOURCES) - 1} ({', '.join(SOURCES)})")
        return out

    def catalog_sigma_m(self, catalog: Any) -> np.ndarray:
        """Horizontal 1-sigma (m) of every crater of a :class:`lunanet.catalog.CraterCatalog`,
        in its row order, shape ``(len(catalog),)``."""
        return self.horizontal_sigma_m(catalog.source, catalog.radii_m)


def landmark_model(measured: dict | None, world: str, catalog_sigma_m: float
                   ) -> CatalogErrorModel | None:
    """The landmark error model of a detector's measured entry
    (:func:`lunanet.detect.registry.measured_noise`) in ``world``, or None (no static term
    measured).

    Real and wac worlds: the measured ``landmark`` figures as they are (they hold the
    catalog's real error and the detector's view of the real rim; in the wac world also the
    WAC mosaic's misregistration against the catalogs). Synthetic world: the detector's static
    per-crater offset (``landmark``) added in quadrature to the world's catalog error that the
    filter assumes, ``catalog_sigma_m`` (m): ``s0 = hypot(catalog_sigma_m, s0_det)``, ``k =
    k_det``.
    """
    if not measured or not measured.get("landmark"):
        return None
    lm = measured["landmark"]
    if is_real_surface(world):
        return CatalogErrorModel.from_dict(lm)
    return CatalogErrorModel(**{
        s: SourceError(math.hypot(float(catalog_sigma_m), float(lm[s]["s0_m"])),
                       float(lm[s]["k_radius"]))
        for s in SOURCES if s in lm})


@dataclass(frozen=True)
class NoiseFigures:
    """The noise figures one navigator runs with, and where each came from.

    Parameters
    ----------
    pixel_sigma_px : float
        Per-frame detected-centre noise per image axis, px (the filter's ``R``, the matcher's
        ``detection_sigma_px``, the bound's measurement noise).
    catalog_error : CatalogErrorModel or None
        Horizontal landmark error per crater (filter prior, matcher, bound); None: the
        constant ``feature_sigma_m``.
    feature_sigma_m : float
        Vertical landmark error, and the horizontal one where ``catalog_error`` is None, m.
    diameter_sigma_frac : float
        The matcher's relative diameter error (detected against catalog).
    accel_sigma_m_s2 : float
        IMU noise per axis, m/s^2.
    sun_bias_over_r : float
        Mean offset of a detected centre towards the sun in the image, as a fraction of the
        crater's radius (measured: LunaNet +0.02, trinary -0.01); removed from each detection
        before matching (:func:`remove_sun_bias`). 0: none.
    sources : dict
        Per figure, where it came from (``"config [filter] pixel_sigma_px"``, ``"measured
        lunanet/synthetic (lunanet/detect/weights/measured_noise.json)"``, ``"default"``).
    provenance : dict or None
        The measured entry's provenance (command, frames, seed, weights SHA-256), if used.
    pixel_sigma_factor, catalog_error_factor : float
        The filter's tuning (:func:`lunanet.detect.registry.filter_tuning`): the filter and
        the matcher assume these multiples of the centre noise and of the horizontal landmark
        error; the bound keeps the figures themselves. :meth:`tuned` applies them.
    tuning_applied : bool
        Whether the figures above already include the factors (:meth:`tuned`).
    """

    pixel_sigma_px: float
    catalog_error: CatalogErrorModel | None
    feature_sigma_m: float
    diameter_sigma_frac: float
    accel_sigma_m_s2: float
    sources: dict
    provenance: dict | None = None
    sun_bias_over_r: float = 0.0
    pixel_sigma_factor: float = 1.0
    catalog_error_factor: float = 1.0
    tuning_applied: bool = False

    @property
    def feature_sigma_horizontal_m(self) -> float:
        """Horizontal landmark error where no ``catalog_error`` model applies, m."""
        return self.feature_sigma_m * (self.catalog_error_factor if self.tuning_applied else 1.0)

    def tuned(self) -> NoiseFigures:
        """The figures the filter and the matcher run with: the tuning factors applied."""
        if self.tuning_applied:
            return self
        ce = (None if self.catalog_error is None
              else self.catalog_error.scaled(self.catalog_error_factor))
        return replace(self, pixel_sigma_px=self.pixel_sigma_px * self.pixel_sigma_factor,
                       catalog_error=ce, tuning_applied=True)

    def to_dict(self) -> dict:
        """JSON form (what ``navigate`` and ``montecarlo`` record under ``noise``): the
        figures, the tuning factors, and under ``filter`` what the filter and the matcher
        assume with them."""
        t = self.tuned()
        return {
            "pixel_sigma_px": self.pixel_sigma_px,
            "catalog_error": None if self.catalog_error is None else self.catalog_error.to_dict(),
            "feature_sigma_m": self.feature_sigma_m,
            "diameter_sigma_frac": self.diameter_sigma_frac,
            "accel_sigma_m_s2": self.accel_sigma_m_s2,
            "sun_bias_over_r": self.sun_bias_over_r,
            "pixel_sigma_factor": self.pixel_sigma_factor,
            "catalog_error_factor": self.catalog_error_factor,
            "tuning_applied": self.tuning_applied,
            "filter": {"pixel_sigma_px": t.pixel_sigma_px,
                       "catalog_error": None if t.catalog_error is None
                       else t.catalog_error.to_dict(),
                       "feature_sigma_horizontal_m": t.feature_sigma_horizontal_m},
            "sources": dict(self.sources),
            "provenance": self.provenance,
        }


def remove_sun_bias(detections: Any, bias_over_r: float, sun_azimuth_image_rad: float | None
                    ) -> list:
    """Detections with their mean sun-ward centre offset removed.

    A detector that finds the lit or the shadowed side of a rim more strongly moves every
    centre along the sun direction by about the same fraction of the radius in a frame: a
    bias common to all the craters of a frame, which no per-crater noise can describe and
    which shifts the position fix along the sun (measured on training frames: LunaNet +0.025 R,
    trinary -0.012 R in the synthetic world, ``benchmarks/bench_noise_model.py``). Each centre
    moves by ``-bias_over_r * sqrt(a b)`` px along ``(cos phi, sin phi)``.

    Parameters
    ----------
    detections : sequence of lunanet.camera.Ellipse
    bias_over_r : float
        Mean offset towards the sun over the radius (dimensionless).
    sun_azimuth_image_rad : float or None
        Direction towards the sun in the image, rad from +x towards +y; None: unchanged.
    """
    from dataclasses import replace as _replace

    dets = list(detections)
    if not bias_over_r or sun_azimuth_image_rad is None or not dets:
        return dets
    c, s = math.cos(float(sun_azimuth_image_rad)), math.sin(float(sun_azimuth_image_rad))
    b = float(bias_over_r)
    return [_replace(d, x=d.x - b * d.radius * c, y=d.y - b * d.radius * s) for d in dets]


def _measured_real_catalog_error() -> dict[str, CatalogErrorModel]:
    from lunanet.detect.registry import measured_noise

    out = dict(_RUN4_REAL_CATALOG_ERROR)
    for det in ("lunanet", "trinary"):
        model = landmark_model(measured_noise(det, "real"), "real", 100.0)
        if model is not None:
            out[det] = model
    return out


_RUN4_REAL_CATALOG_ERROR: dict[str, CatalogErrorModel] = {
    "lunanet": CatalogErrorModel(SourceError(1000.0, 0.058), SourceError(140.0, 0.067)),
    "trinary": CatalogErrorModel(SourceError(0.0, 0.096), SourceError(180.0, 0.071)),
}
# The first fit (run4 LunaNet weights), kept only as the fallback of a package without its
# measured_noise.json; the shipped figures are that file's.

MEASURED_REAL_CATALOG_ERROR: dict[str, CatalogErrorModel] = _measured_real_catalog_error()
"""Landmark error of the shipped detectors in the real world (GLD100 terrain), by detector
name: catalog error plus the detector's view of the real rim, per source ``(s0_m, k_radius)``.

Read from the package's ``lunanet/detect/weights/measured_noise.json`` (the ``landmark``
figures of each detector's ``real`` entry, with its provenance: the shipped weights' SHA-256,
command, frames, seed). The first fit, with the earlier run4 weights, was
(``benchmarks/results/noise_model_real.json``: 400 training-region frames, 80-120 km,
brightness 1.0, the default trinary parameters; maximum likelihood with 99.9 % clipping, 2-5 %
of the craters clipped; 1-sigma fit errors in brackets):

========  ==============================  ===============================
detector  head2010 (77 / 127 craters)     povilaitis2018 (785 / 823)
========  ==============================  ===============================
lunanet   996 (160) m, k 0.058 (0.014)    138 (21) m, k 0.067 (0.003)
trinary   0 m, k 0.096 (0.005)            183 (18) m, k 0.071 (0.003)
========  ==============================  ===============================

About 10 % of R for Head craters (R 10-40 km: 1.2-2.3 km) and 7 % of R for Povilaitis craters
(R 2.5-10 km: 0.25-0.5 km). The offsets are heavier-tailed than a Gaussian (4-5 % of the
craters beyond the model's 99.9 % radius), which the filter's NIS gate meets. The detectors'
per-frame centre noise about a crater's own mean is small by comparison (0.19 px per axis,
robust; 0.6-3 px for craters above 20 px radius). Rerun the benchmark (``--weights`` for other
LunaNet weights) when a detector changes.
"""
