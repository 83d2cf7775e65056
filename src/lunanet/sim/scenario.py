"""Scenario configuration: one pydantic model for everything a trial or Monte Carlo run needs.

Defaults are the architecture's default scenario (``ARCHITECTURE.md``): 80-120 km near-circular
orbits, 120 frames at 2.5 s, a 256x256 70-degree nadir camera, sun elevation 15-45 degrees,
IMU noise 0.1 m/s^2 per axis, catalog error 100 m / 5 %, and both filter starts.
Loaded from and saved to TOML. The navigator's noise figures (detection pixel noise, catalog
landmark error, sun-ward centre bias; the matcher's diameter error in ``[match]``) each come
from one field of ``[filter]`` (:class:`FilterConfig`) where given, else from the detector's
measured model shipped with it (:meth:`FilterConfig.noise_figures` says which and where from;
figures taken from the measurement are part of :meth:`ScenarioConfig.digest`).

The world is the real one by default (``[world] kind = "real"``, or the shorthand
``world = "real"``): the GLD100 terrain of :func:`lunanet.render.dem.load_dem` (``dem_dir``,
else ``$LUNANET_DEM_DIR``, the user cache, the region shipped in the package), ground tracks
kept inside the DEM's coverage; ``"synthetic"`` is the catalog-perturbation world (fast, the
one unit tests use). The catalog-error fields of ``[world]`` apply to the synthetic world only:
the real world carries the catalogs' real errors.

Run folders written before the world switch hold no ``world.kind``; they were synthetic, and
:meth:`ScenarioConfig.digest` leaves ``kind = "synthetic"`` out so that their digests still
match (``load_config(..., missing_world_kind="synthetic")`` reads them).

``[faults]`` (:class:`FaultsConfig`) injects faults into the loop (spurious detections, missed
frames, saturated or blank images, IMU spikes, shifted catalog entries, attitude errors;
:mod:`lunanet.sim.faults`), and ``[recovery]`` (:class:`RecoveryConfig`) sets the navigator's
divergence detection, re-acquisition and lost-in-space start (``init = "lost"``). Like
``[match]``, both are left out of the digest and of the saved TOML at their defaults (faults
off; recovery on only for a lost start or with faults), so older configs keep their digests
and their results bit for bit.

``[trajectory]`` (:class:`TrajectoryConfig`) picks the orbit (the default) or the descent
(issue 27: the 100 x 20 km descent ellipse's last :data:`DESCENT_FRAMES` frames before
periapsis, when ``frames`` is not set), and ``[attitude]`` (:class:`AttitudeConfig`) the
attitude the filter is told: exact (the default) or a star tracker's, with a bias per
trajectory and white noise per frame. Both are left out of the digest and of the saved TOML at
their defaults, so every orbit config keeps its digest and its results bit for bit.

``[match]`` (:class:`MatchSection`) holds the crater matcher's non-noise settings (gates,
RANSAC, prediction margins; :class:`lunanet.match.MatchConfig`); its noise figures come from
``[filter]``. A ``[match]`` left at its defaults is left out of :meth:`ScenarioConfig.digest`
and of the saved TOML, so configs that do not set it keep their digests and files.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from lunanet.detect.registry import DETECTOR_NAMES  # the one list of detector names
from lunanet.errors import ConfigError
from lunanet.orbit import DEFAULT_ALT_KM
from lunanet.worldkind import WORLD_KINDS, WorldKind  # the one list of world kinds

if TYPE_CHECKING:
    from lunanet.match import MatchConfig
    from lunanet.nav.navigator import NavigatorConfig
    from lunanet.nav.noise import CatalogErrorModel, NoiseFigures

__all__ = [
    "CameraConfig",
    "CatalogErrorConfig",
    "FaultsConfig",
    "FilterConfig",
    "INIT_KINDS",
    "MapConfig",
    "MatchSection",
    "OrbitConfig",
    "RecoveryConfig",
    "ScenarioConfig",
    "SourceErrorConfig",
    "SunConfig",
    "AttitudeConfig",
    "DESCENT_FRAMES",
    "TRAJECTORY_KINDS",
    "TrajectoryConfig",
    "MAX_DT_S",
    "WORLD_KINDS",
    "WorldConfig",
    "load_config",
]

TRAJECTORY_KINDS = ("orbit", "descent")
DESCENT_FRAMES = 240
"""Frames of a descent scenario that sets none: the last 10 minutes before periapsis at the
default 2.5 s (240 frames; ``frames`` set anywhere wins)."""
INIT_KINDS = ("truth", "perturbed", "lost")

MAX_DT_S = 60.0
"""Longest accepted time between frames, s (``dt_s``; the navigator's own limit,
:data:`lunanet.nav.navigator.MAX_DT_S`). Two reasons: the filter propagates with the
acceleration measured over the interval held constant, and in 60 s at 100 km the direction of
gravity turns by ~3 degrees (orbital period ~7,100 s), beyond which that model's error grows
quadratically; and at the lowest default altitude (80 km, 70-degree camera: ~112 km footprint,
~1.57 km/s ground speed) 60 s (~94 km) is about the most for consecutive frames to share ground,
which the crater states of the filter need."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _finite(default=..., **kw):
    """A ``Field`` that refuses NaN and infinities (TOML has ``nan`` and ``inf`` literals).

    Every float field of the scenario uses it: an ``inf`` sigma would pass a ``gt=0`` bound
    and fail only inside the first trial, a NaN would fail a bound with a misleading message.
    """
    return Field(default, allow_inf_nan=False, **kw)


class OrbitConfig(_Model):
    """Random near-circular orbits; ground tracks stay within ``max_abs_lat_deg``."""

    alt_km_min: float = _finite(DEFAULT_ALT_KM[0], ge=10.0, le=5000.0)
    alt_km_max: float = _finite(DEFAULT_ALT_KM[1], ge=10.0, le=5000.0)
    max_abs_lat_deg: float = _finite(55.0, gt=0.0, le=90.0)

    @model_validator(mode="after")
    def _ordered(self) -> OrbitConfig:
        if self.alt_km_min > self.alt_km_max:
            raise ValueError("alt_km_min must not exceed alt_km_max")
        return self


class TrajectoryConfig(_Model):
    """Which trajectory a trial flies (``[trajectory]``; CLI ``--trajectory``).

    ``kind = "orbit"`` (the default): the near-circular orbits of ``[orbit]``, as before.
    ``kind = "descent"``: a descent orbit (:class:`lunanet.orbit.DescentConditions`), the
    Keplerian ellipse left by a descent-orbit insertion burn at ``apoapsis_alt_km`` that
    lowers the periapsis to ``periapsis_alt_km``; the trial's ``frames`` (``dt_s`` apart; a
    descent scenario that sets no ``frames`` gets :data:`DESCENT_FRAMES`) are the last ones
    before periapsis, the last frame at periapsis. The periapsis lies over the box
    ``periapsis_box_deg`` (``[lat_min, lat_max, lon_min, lon_max]``, deg; default the GLD100
    256 px/deg training block S15_N00_W015_E000), drawn uniformly inside it (less
    ``periapsis_margin_deg``) per trajectory seed, or exactly at ``periapsis_lat_deg`` /
    ``periapsis_lon_deg`` when both are given; the heading there is ``heading_deg`` (deg from
    north towards east) or, when not given, drawn uniformly among the headings whose whole
    descent (every frame's footprint) lies inside the terrain and the map's dense coverage.
    Truth dynamics of the descent are two-body (``j2 = false``, the Keplerian ellipse itself)
    or two-body + J2 (``j2 = true``). Left out of the TOML and the digest at its defaults.
    """

    kind: Literal["orbit", "descent"] = "orbit"
    apoapsis_alt_km: float = _finite(100.0, ge=10.0, le=5000.0)
    periapsis_alt_km: float = _finite(20.0, ge=5.0, le=5000.0)
    periapsis_box_deg: tuple[float, float, float, float] = (-15.0, 0.0, -15.0, 0.0)
    periapsis_margin_deg: float = _finite(1.0, ge=0.0, le=30.0)
    periapsis_lat_deg: float | None = _finite(None, ge=-90.0, le=90.0)
    periapsis_lon_deg: float | None = _finite(None, ge=-360.0, le=360.0)
    heading_deg: float | None = _finite(None, ge=-360.0, le=360.0)
    j2: bool = False

    @model_validator(mode="after")
    def _consistent(self) -> TrajectoryConfig:
        if self.periapsis_alt_km > self.apoapsis_alt_km:
            raise ValueError("periapsis_alt_km must not exceed apoapsis_alt_km")
        la0, la1, lo0, lo1 = self.periapsis_box_deg
        if not (all(math.isfinite(v) for v in self.periapsis_box_deg) and -90 <= la0 < la1 <= 90
                and lo0 < lo1 <= lo0 + 360):
            raise ValueError(f"periapsis_box_deg must be [lat_min, lat_max, lon_min, lon_max] "
                             f"deg with lat_min < lat_max and lon_min < lon_max; got "
                             f"{list(self.periapsis_box_deg)}")
        if (self.periapsis_lat_deg is None) != (self.periapsis_lon_deg is None):
            raise ValueError("give both periapsis_lat_deg and periapsis_lon_deg, or neither")
        return self


STAR_TRACKER_NOISE_DEG = 0.01
"""Star tracker white noise, 1-sigma per axis (deg): the figure of issue 27."""
STAR_TRACKER_BIAS_DEG = 0.02
"""Star tracker slow bias, 1-sigma per axis (deg), one draw per trajectory."""


class AttitudeConfig(_Model):
    """Attitude knowledge (``[attitude]``): what the navigation filter is told.

    ``star_tracker = false`` (the default): the exact attitude, as every run before it (the
    section is then left out of the TOML and the digest). ``star_tracker = true``: the
    attitude comes from a star tracker whose error, a small rotation of the camera frame
    (camera axes), is ``b + n_k``: a bias ``b ~ N(0, bias_deg^2 I)`` drawn once per trajectory
    (seeded; constant over the few minutes of a trajectory: the "slow" bias) plus white noise
    ``n_k ~ N(0, noise_deg^2 I)`` per frame. ``estimate``: whether the filter carries the bias
    as states and the noise as a shared per-frame measurement error
    (:class:`lunanet.nav.ekf.EKFConfig`); false: it is told nothing (the errors go unmodelled,
    to measure what they cost).
    """

    star_tracker: bool = False
    noise_deg: float = _finite(STAR_TRACKER_NOISE_DEG, ge=0.0, le=10.0)
    bias_deg: float = _finite(STAR_TRACKER_BIAS_DEG, ge=0.0, le=10.0)
    estimate: bool = True

    @property
    def noise_rad(self) -> float:
        return math.radians(self.noise_deg) if self.star_tracker else 0.0

    @property
    def bias_rad(self) -> float:
        return math.radians(self.bias_deg) if self.star_tracker else 0.0


class CameraConfig(_Model):
    """The camera (``[camera]``). ``off_nadir_deg`` (0 to 45, default 0: nadir) tilts the
    boresight from nadir towards ``off_nadir_azimuth_deg`` (degrees from the along-track
    direction towards image +y; :func:`lunanet.camera.oblique_attitude`); the tilt is known
    to the navigator (it comes with the attitude). At their defaults the two are left out of
    the saved TOML and of the digest (runs made before them keep theirs)."""

    width: int = Field(256, ge=16, le=8192)
    height: int = Field(256, ge=16, le=8192)
    fov_deg: float = _finite(70.0, gt=0.0, lt=179.0)
    off_nadir_deg: float = _finite(0.0, ge=0.0, le=45.0)
    off_nadir_azimuth_deg: float = _finite(0.0, ge=-360.0, le=360.0)


class SunConfig(_Model):
    """Sun elevation drawn uniformly in [min, max] degrees; azimuth uniform in [0, 360)."""

    elevation_deg_min: float = _finite(15.0, gt=0.0, le=90.0)
    elevation_deg_max: float = _finite(45.0, gt=0.0, le=90.0)

    @model_validator(mode="after")
    def _ordered(self) -> SunConfig:
        if self.elevation_deg_min > self.elevation_deg_max:
            raise ValueError("elevation_deg_min must not exceed elevation_deg_max")
        return self


class WorldConfig(_Model):
    """The simulated true world: which one, and (synthetic) catalog error and background.

    ``kind`` is ``"real"`` (GLD100 terrain; ``dem_dir`` names the DEM folder, ``None`` the
    usual search), ``"synthetic"``, or ``"wac"`` (real pixels: the LROC WAC mosaic on the
    GLD100 terrain, :class:`lunanet.world.WacWorld`; ``wac_dir`` names the mosaic folder,
    ``None`` the usual search: ``$LUNANET_WAC_DIR``, then the user cache; its ground tracks
    stay inside the WAC test strip and, when ``[orbit]`` names no altitude, it flies at
    :data:`lunanet.world.WAC_ALT_KM`, 350 km); ``seed`` seeds the world's random parts (the
    sub-DEM craters of the real world). ``position_sigma_m``, ``diameter_sigma_frac`` and
    ``background`` shape the synthetic world; the real world uses ``background`` only, the
    wac world none of them. ``track_region`` (wac world only) is the WAC region its tracks
    stay in (:data:`lunanet.world.WAC_TRACK_REGIONS`): ``"test"`` (the default, the test strip
    80-100 E: evaluation only), ``"val"`` (80-50 W) or ``"train"`` (50 W-80 E); in the last
    two the frame footprints are kept off 75-105 E. Left out of the TOML and the digest at its
    default, so earlier runs keep theirs.
    """

    kind: WorldKind = WorldKind.REAL
    dem_dir: str | None = None
    wac_dir: str | None = None
    seed: int = Field(0, ge=0)
    position_sigma_m: float = _finite(100.0, ge=0.0)
    diameter_sigma_frac: float = _finite(0.05, ge=0.0, lt=0.5)
    background: bool = True
    track_region: str = "test"

    @field_validator("track_region", mode="before")
    @classmethod
    def _known_track_region(cls, v):
        regions = ("test", "val", "train")  # lunanet.world.WAC_TRACK_REGIONS (light module)
        if not isinstance(v, str) or v.strip().lower() not in regions:
            raise ValueError(f"unknown track_region {v!r}; accepted: {', '.join(regions)} "
                             "(the WAC test strip, validation or training region)")
        return v.strip().lower()

    @model_validator(mode="after")
    def _track_region_wac_only(self) -> WorldConfig:
        if self.track_region != "test" and self.kind != "wac":
            raise ValueError(f"track_region {self.track_region!r} is the wac world's setting "
                             f"(WAC mosaic regions); this world is {self.kind!r}")
        return self


class MapConfig(_Model):
    """The crater map the navigator flies with and the world's craters come from
    (:func:`lunanet.catalog.load_map`): ``source`` is ``"head-povilaitis"`` (the default, the
    map of every run before the dense map), ``"lu1319381"`` (the dense DEM-fitted catalog,
    only where its copy has tiles: a frame seeing a missing tile is refused) or ``"auto"``
    (LU1319381 where it covers, Head + Povilaitis elsewhere, crater by crater);
    ``data_dir`` names the folder of the catalog and map files (``None``: the usual search).
    Left out of the TOML and the digest when at its defaults, so earlier runs keep theirs."""

    source: Literal["head-povilaitis", "lu1319381", "auto"] = "head-povilaitis"
    data_dir: str | None = None


class SourceErrorConfig(_Model):
    """Horizontal landmark error of one catalog source: ``sqrt(s0_m^2 + (k_radius R)^2)`` m."""

    s0_m: float = _finite(ge=0.0)
    k_radius: float = _finite(0.0, ge=0.0, lt=1.0)

    @model_validator(mode="after")
    def _not_zero(self) -> SourceErrorConfig:
        if self.s0_m == 0 and self.k_radius == 0:
            raise ValueError("s0_m or k_radius must be > 0 (a zero sigma makes the landmark "
                             "prior singular)")
        return self


class CatalogErrorConfig(_Model):
    """Per-source horizontal error of catalog landmarks (:class:`CatalogErrorModel`)."""

    head2010: SourceErrorConfig
    povilaitis2018: SourceErrorConfig
    lu1319381: SourceErrorConfig | None = None

    def model(self) -> CatalogErrorModel:
        from lunanet.nav.noise import CatalogErrorModel  # lazy: lunanet.sim imports lightly

        return CatalogErrorModel.from_dict(self.model_dump(exclude_none=True))


CATALOG_ERROR_KEYS = (*DETECTOR_NAMES, "default")
_SOURCES = ("head2010", "povilaitis2018", "lu1319381")  # lunanet.catalog.SOURCES (light module)


class FilterConfig(_Model):
    """EKF noises and start. ``perturbed`` starts 1 km and 1 m/s per axis off (1-sigma draws).

    One source for each noise figure of the navigator (filter, matcher and bound); a figure
    not given here is the detector's measured one (:func:`lunanet.detect.registry.
    measured_noise`, shipped with its weights), and :meth:`noise_figures` says which was used
    and where it came from:

    * ``pixel_sigma_px``: a detected centre's per-frame error per image axis (the filter's
      measurement noise, the matcher's ``detection_sigma_px``, the bound's); ``None`` (not
      given): the detector's measured figure, else 1 px;
    * ``feature_sigma_m``: a catalog landmark's vertical error, and its horizontal error
      wherever no ``catalog_error`` model applies (the filter's prior and the matcher's
      ``catalog_sigma_m``);
    * ``catalog_error``: per-crater horizontal landmark error models
      (:class:`lunanet.nav.noise.CatalogErrorModel`, ``sqrt(s0^2 + (k R)^2)`` per source),
      keyed by detector name or ``"default"`` (any other detector). A table with the source
      names directly (``[filter.catalog_error] head2010 = {s0_m = .., k_radius = ..}``) is
      the ``"default"`` entry. ``None`` (not given): the detector's measured landmark error
      (:func:`lunanet.nav.noise.landmark_model`): in the real world the measured figures of
      :data:`lunanet.nav.noise.MEASURED_REAL_CATALOG_ERROR`, in the synthetic world the
      detector's own per-crater offset added to ``feature_sigma_m``; for a detector with none
      measured (the truth detector) the constant ``feature_sigma_m``.

    * ``sun_bias_over_r``: the detector's mean centre offset towards the sun, as a fraction of
      the radius, removed from every detection before matching
      (:func:`lunanet.nav.noise.remove_sun_bias`); ``None``: the measured figure; 0: none.

    The matcher's diameter error is ``[match] diameter_sigma_frac`` (:class:`MatchSection`),
    likewise the detector's measured figure when not given.

    Filter tuning (what the filter and the matcher assume, not what the bound uses):

    * ``pixel_sigma_factor``, ``catalog_error_factor``: the filter's and the matcher's centre
      noise and landmark error are these multiples of the figures above (a landmark model's
      ``s0`` and ``k`` both, or the constant horizontal ``feature_sigma_m``); the posterior
      Cramer-Rao bound keeps the figures themselves, the noise the detections have.
      ``None`` (not given): the detector's shipped tuning
      (:func:`lunanet.detect.registry.filter_tuning`, chosen by closed-loop replays of
      training-region trajectories), else 1 (untuned); 1 turns the tuning off.
    """

    accel_sigma_m_s2: float = _finite(0.1, gt=0.0)
    pixel_sigma_px: float | None = _finite(None, gt=0.0)
    feature_sigma_m: float = _finite(100.0, gt=0.0)
    init_position_sigma_m: float = _finite(1000.0, gt=0.0)
    init_velocity_sigma_m_s: float = _finite(1.0, gt=0.0)
    catalog_error: dict[str, CatalogErrorConfig] | None = None
    sun_bias_over_r: float | None = _finite(None, ge=-0.5, le=0.5)
    pixel_sigma_factor: float | None = _finite(None, gt=0.0, le=10.0)
    catalog_error_factor: float | None = _finite(None, gt=0.0, le=10.0)

    @field_validator("catalog_error", mode="before")
    @classmethod
    def _catalog_error_default(cls, v):
        # A bare per-source table is the "default" entry.
        if isinstance(v, dict) and v and set(v) <= set(_SOURCES):
            return {"default": v}
        return v

    @field_validator("catalog_error")
    @classmethod
    def _catalog_error_keys(cls, v):
        if v is not None:
            bad = sorted(set(v) - set(CATALOG_ERROR_KEYS))
            if bad:
                raise ValueError(f"unknown catalog_error key(s) {bad}; accepted: "
                                 f"{', '.join(CATALOG_ERROR_KEYS)} (or the source names "
                                 f"{', '.join(_SOURCES)} for one model)")
        return v

    def catalog_error_model(self, detector: str | None, world_kind: str
                            ) -> CatalogErrorModel | None:
        """The landmark error model of ``detector`` in a world of ``world_kind``, or ``None``
        for the constant ``feature_sigma_m`` (see the class docstring for the order)."""
        if self.catalog_error is not None:
            entry = self.catalog_error.get(detector or "", self.catalog_error.get("default"))
            if entry is not None:
                return entry.model()
        from lunanet.nav.noise import MEASURED_REAL_CATALOG_ERROR, landmark_model

        world_kind = _noise_kind(world_kind)
        if world_kind == "real" and detector in MEASURED_REAL_CATALOG_ERROR:
            return MEASURED_REAL_CATALOG_ERROR[detector]
        if world_kind == "wac" and detector in DETECTOR_NAMES:
            # as measured (catalog error, WAC misregistration and the detector's view of the
            # rim in real pixels), like the real world's
            return landmark_model(_measured(detector, world_kind), world_kind,
                                  self.feature_sigma_m)
        if world_kind == "synthetic" and detector in DETECTOR_NAMES:
            return landmark_model(_measured(detector, world_kind), world_kind,
                                  self.feature_sigma_m)
        return None

    def noise_figures(self, detector: str | None, world_kind: str,
                      match: MatchSection | None = None) -> NoiseFigures:
        """Every noise figure the navigator of ``detector`` uses in a world of ``world_kind``,
        with where each came from (:class:`lunanet.nav.noise.NoiseFigures`; see the class
        docstring for the order: this table, else the detector's measured figure, else the
        built-in default). ``match``: the ``[match]`` section (its ``diameter_sigma_frac``)."""
        from lunanet.nav.noise import NoiseFigures

        world_kind = _noise_kind(world_kind)
        measured = _measured(detector, world_kind) if detector in DETECTOR_NAMES else None
        where = f"measured {detector}/{world_kind} (lunanet/detect/weights/measured_noise.json)"
        if detector == "truth":
            where = "the truth detector's own injected noise (TruthDetector defaults)"
        sources = {}
        if self.pixel_sigma_px is not None:
            pixel, sources["pixel_sigma_px"] = self.pixel_sigma_px, "config [filter]"
        elif measured and measured.get("pixel_sigma_px"):
            pixel, sources["pixel_sigma_px"] = float(measured["pixel_sigma_px"]), where
        else:
            pixel, sources["pixel_sigma_px"] = 1.0, "default (1 px; nothing measured)"
        model = self.catalog_error_model(detector, world_kind)
        if self.catalog_error is not None and model is not None:
            sources["catalog_error"] = "config [filter.catalog_error]"
        elif model is not None:
            sources["catalog_error"] = where + (" + [filter] feature_sigma_m"
                                                if world_kind == "synthetic" else "")
        else:
            sources["catalog_error"] = "constant [filter] feature_sigma_m"
        sources["feature_sigma_m"] = sources["accel_sigma_m_s2"] = "[filter]"
        dfrac = None if match is None else match.diameter_sigma_frac
        if dfrac is not None:
            sources["diameter_sigma_frac"] = "config [match]"
        elif measured and measured.get("diameter_sigma_frac"):
            dfrac, sources["diameter_sigma_frac"] = float(measured["diameter_sigma_frac"]), where
        else:
            dfrac, sources["diameter_sigma_frac"] = DEFAULT_DIAMETER_SIGMA_FRAC, "default"
        if self.sun_bias_over_r is not None:
            sun, sources["sun_bias_over_r"] = self.sun_bias_over_r, "config [filter]"
        elif measured and measured.get("sun_bias_over_r") is not None:
            sun, sources["sun_bias_over_r"] = float(measured["sun_bias_over_r"]), where
        else:
            sun, sources["sun_bias_over_r"] = 0.0, "default (none)"
        factors = self._tuning_factors(detector, world_kind, sources)
        used = any(v.startswith(where) for v in sources.values())
        return NoiseFigures(pixel_sigma_px=float(pixel), catalog_error=model,
                            sun_bias_over_r=float(sun), **factors,
                            feature_sigma_m=self.feature_sigma_m,
                            diameter_sigma_frac=float(dfrac),
                            accel_sigma_m_s2=self.accel_sigma_m_s2, sources=sources,
                            provenance=(measured or {}).get("provenance") if used else None)

    def _tuning_factors(self, detector: str | None, world_kind: str, sources: dict
                        ) -> dict[str, float]:
        """The filter tuning factors of ``detector`` (this table, else its shipped tuning,
        else 1); records where each came from in ``sources``."""
        from lunanet.detect.registry import filter_tuning

        world_kind = _noise_kind(world_kind)
        tuned = filter_tuning(detector, world_kind) if detector in DETECTOR_NAMES else None
        out = {}
        for name in ("pixel_sigma_factor", "catalog_error_factor"):
            given = getattr(self, name)
            if given is not None:
                out[name], sources[name] = float(given), "config [filter]"
            elif tuned and tuned.get(name) is not None:
                out[name] = float(tuned[name])
                sources[name] = (f"tuned {detector}/{world_kind} "
                                 "(lunanet/detect/weights/filter_tuning.json)")
            else:
                out[name], sources[name] = 1.0, "default (1: untuned)"
        return out

    def navigator_config(self, detector: str | None, world_kind: str,
                         match: MatchSection | None = None, *, tuned: bool = True
                         ) -> NavigatorConfig:
        """The :class:`lunanet.nav.navigator.NavigatorConfig` of ``detector``: every noise
        figure from :meth:`noise_figures`, the matcher's other settings from ``match``
        (``[match]``). ``tuned``: the filter's and matcher's figures with the tuning factors
        (what the navigator runs); ``False``: the figures themselves (what the bound uses)."""
        from lunanet.nav.ekf import EKFConfig
        from lunanet.nav.navigator import NavigatorConfig

        n = self.noise_figures(detector, world_kind, match)
        if tuned:
            n = n.tuned()
        match = MatchSection() if match is None else match
        return NavigatorConfig(
            ekf=EKFConfig(accel_sigma_m_s2=n.accel_sigma_m_s2, pixel_sigma_px=n.pixel_sigma_px,
                          feature_sigma_horizontal_m=n.feature_sigma_horizontal_m,
                          feature_sigma_vertical_m=n.feature_sigma_m),
            match=match.match_config(detection_sigma_px=n.pixel_sigma_px,
                                     catalog_sigma_m=n.feature_sigma_horizontal_m,
                                     diameter_sigma_frac=n.diameter_sigma_frac),
            init_position_sigma_m=self.init_position_sigma_m,
            init_velocity_sigma_m_s=self.init_velocity_sigma_m_s,
            catalog_error=n.catalog_error,
        )


DEFAULT_DIAMETER_SIGMA_FRAC = 0.10
"""The matcher's relative diameter error where neither ``[match]`` nor a measurement gives one."""


def _noise_kind(world_kind: str) -> str:
    """The world kind whose measured figures a world flies with
    (:func:`lunanet.world.noise_world_kind`: each world its own); imported lazily, as
    importing :mod:`lunanet.world` here would pull the catalog into ``import
    lunanet.sim.scenario``."""
    if world_kind == "wac":
        from lunanet.world import noise_world_kind

        return noise_world_kind(world_kind)
    return world_kind


def _measured(detector: str | None, world_kind: str) -> dict | None:
    from lunanet.detect.registry import measured_noise

    return measured_noise(detector, world_kind) if detector in DETECTOR_NAMES else None


class MatchSection(_Model):
    """The crater matcher's settings other than its noise figures (``[match]``).

    Mirrors :class:`lunanet.match.MatchConfig` (see it for each field's meaning and unit),
    with its defaults and its checks, less ``detection_sigma_px`` and ``catalog_sigma_m``:
    those come from ``[filter]`` (``pixel_sigma_px``, ``feature_sigma_m``), the one source of
    every noise figure of the navigator. ``diameter_sigma_frac`` not given (``None``): the
    detector's measured figure (:meth:`FilterConfig.noise_figures`), else 0.10.
    :meth:`match_config` builds the MatchConfig.
    """

    diameter_sigma_frac: float | None = _finite(default=None, gt=0.0)
    diameter_sigma_px: float = _finite(default=1.0, gt=0.0)
    diameter_weight: float = _finite(default=1.0, gt=0.0)
    gate_chi2: float = _finite(default=16.27, gt=0.0)
    vote_chi2: float = _finite(default=13.82, gt=0.0)
    single_gate_chi2: float = _finite(default=11.34, gt=0.0)
    single_max_sigma_px: float = _finite(default=2.0, gt=0.0)
    diameter_gate_sigma: float = _finite(default=3.0, gt=0.0)
    margin_sigma: float = _finite(default=3.0, ge=0.0)
    edge_margin_px: float = _finite(default=2.0, ge=0.0)
    min_diameter_px: float = _finite(default=4.0, ge=0.0)
    min_ransac_pairs: int = Field(4, ge=3, strict=True)
    min_inliers: int = Field(3, ge=3, strict=True)
    ransac_threshold_sigma: float = _finite(default=3.0, gt=0.0)
    ransac_max_trials: int = Field(200, ge=1, strict=True)
    max_affine_distortion: float = _finite(default=0.03, ge=0.0)
    allow_single: bool = Field(True, strict=True)
    ignore_outside_image: bool = Field(True, strict=True)
    max_candidates: int = Field(300, ge=1, strict=True)
    accept_chi2: float = _finite(default=11.34, ge=0.0)
    min_size_ratio: float = _finite(default=0.78, ge=0.0, lt=1.0)
    max_shape_difference: float = _finite(default=0.0, ge=0.0, lt=1.0)

    @model_validator(mode="after")
    def _valid_match_config(self) -> MatchSection:
        # MatchConfig's own checks, so that the two can never disagree (skipped for the
        # defaults, which are MatchConfig's: importing lunanet.match here would make every
        # import of lunanet.sim heavy).
        if not self.model_fields_set:
            return self
        try:
            self.match_config()
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return self

    def match_config(self, detection_sigma_px: float = 1.0,
                     catalog_sigma_m: float = 100.0,
                     diameter_sigma_frac: float | None = None) -> MatchConfig:
        """The :class:`lunanet.match.MatchConfig` of these settings and the given noises.

        Parameters
        ----------
        detection_sigma_px : float
            A detected centre's error per image axis (px); ``[filter] pixel_sigma_px``.
        catalog_sigma_m : float
            A catalog landmark's horizontal error (m); ``[filter] feature_sigma_m``.
        diameter_sigma_frac : float, optional
            Used when this section gives none (the detector's measured figure); else 0.10.
        """
        from lunanet.match import MatchConfig  # lazy: lunanet.sim imports lightly

        values = self.model_dump()
        if values["diameter_sigma_frac"] is None:
            values["diameter_sigma_frac"] = (DEFAULT_DIAMETER_SIGMA_FRAC
                                             if diameter_sigma_frac is None
                                             else float(diameter_sigma_frac))
        return MatchConfig(detection_sigma_px=detection_sigma_px,
                           catalog_sigma_m=catalog_sigma_m, **values)


class FaultsConfig(_Model):
    """Faults injected into a trial (``[faults]``); every one is off by default.

    Each fault kind draws from its own random stream keyed on the trial seed
    (:mod:`lunanet.sim.faults`), so turning one on changes no other random draw, and every
    injected fault is recorded in the trial's ``meta["faults"]``.

    * ``spurious_fraction``: spurious detections added to each frame, on average this
      fraction of the frame's own detections (Poisson count); a share
      ``spurious_on_background`` of them lies on uncatalogued craters of the world seen in
      the frame (where there are any), the rest at uniform random places with log-uniform radii
      in ``spurious_radius_px``.
    * ``missed_frame_rate``: probability that a frame never arrives (the filter coasts).
    * ``saturated_frame_rate``, ``blank_frame_rate``: probability that a frame's image is all
      white (255) or all black (0); a truth reader then detects nothing. Each of the three
      frame faults has its own draw; a missed frame takes precedence over a saturated one,
      a saturated over a blank one.
    * ``imu_spike_rate``, ``imu_spike_m_s2``: probability per frame interval of an IMU spike,
      and its size: the measured acceleration over the interval is off by that magnitude
      (m/s^2) in a random direction.
    * ``wrong_catalog_entries``, ``wrong_catalog_shift_km``: that many catalog craters seen
      along the trajectory are shifted by that distance (km, random horizontal direction) in
      the navigator's catalog (the world keeps the true ones).
    * ``attitude_error_frames`` (frame indices), ``attitude_error_rate`` (probability per
      frame), ``attitude_error_deg``, ``attitude_error_duration_frames``: a sudden attitude
      knowledge error: from such a frame on, for the duration, the attitude the navigator is
      given is rotated by ``attitude_error_deg`` about a random axis.
    """

    spurious_fraction: float = _finite(0.0, ge=0.0, le=10.0)
    spurious_on_background: float = _finite(0.5, ge=0.0, le=1.0)
    spurious_radius_px: tuple[float, float] = (4.0, 30.0)
    missed_frame_rate: float = _finite(0.0, ge=0.0, le=1.0)
    saturated_frame_rate: float = _finite(0.0, ge=0.0, le=1.0)
    blank_frame_rate: float = _finite(0.0, ge=0.0, le=1.0)
    imu_spike_rate: float = _finite(0.0, ge=0.0, le=1.0)
    imu_spike_m_s2: float = _finite(1.0, gt=0.0, le=1000.0)
    wrong_catalog_entries: int = Field(0, ge=0, le=1000, strict=True)
    wrong_catalog_shift_km: float = _finite(2.0, gt=0.0, le=1000.0)
    attitude_error_frames: tuple[int, ...] = ()
    attitude_error_rate: float = _finite(0.0, ge=0.0, le=1.0)
    attitude_error_deg: float = _finite(0.5, gt=0.0, le=180.0)
    attitude_error_duration_frames: int = Field(1, ge=1, le=100_000, strict=True)

    @field_validator("spurious_radius_px")
    @classmethod
    def _radius_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        lo, hi = v
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.5 <= lo <= hi <= 1000.0):
            raise ValueError(f"must be [lo, hi] px with 0.5 <= lo <= hi <= 1000; got {list(v)}")
        return v

    @field_validator("attitude_error_frames")
    @classmethod
    def _frames(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if any(k < 0 for k in v):
            raise ValueError(f"frame indices must be >= 0; got {list(v)}")
        return tuple(sorted(set(v)))

    @property
    def enabled(self) -> bool:
        """Whether any fault is on."""
        return bool(self.spurious_fraction or self.missed_frame_rate
                    or self.saturated_frame_rate or self.blank_frame_rate or self.imu_spike_rate
                    or self.wrong_catalog_entries or self.attitude_error_frames
                    or self.attitude_error_rate)


class RecoveryConfig(_Model):
    """Divergence detection, re-acquisition and the lost-in-space start (``[recovery]``).

    See :class:`lunanet.nav.navigator.RecoveryParams` for each setting's meaning.
    ``enabled``: divergence detection and re-acquisition on or off; not given (``None``): on
    for a lost start (``init = "lost"``) or when a fault is on, else off (so trials of older
    configs stay bit for bit). A lost start always acquires by identification.
    ``altitude_sigma_m``: the coarse altitude a lost start identifies with is the true
    altitude of each frame plus one ``N(0, altitude_sigma_m^2)`` bias per trajectory (an
    altimeter's, or a nominal-orbit figure's, error); once the filter runs, the altitude
    comes from its estimate.
    """

    enabled: bool | None = None
    altitude_sigma_m: float = _finite(1000.0, ge=0.0, le=100_000.0)
    nis_window_frames: int = Field(5, ge=1, le=1000, strict=True)
    nis_false_alarm: float = _finite(1e-4, gt=0.0, lt=0.5)
    collapse_frames: int = Field(3, ge=1, le=1000, strict=True)
    min_predicted_craters: int = Field(3, ge=1, le=10_000, strict=True)
    min_detections: int = Field(3, ge=1, le=10_000, strict=True)
    reset_velocity_sigma_factor: float = _finite(3.0, ge=1.0, le=1e6)
    reset_min_velocity_sigma_m_s: float = _finite(1.0, gt=0.0, le=1e5)
    min_position_sigma_m: float = _finite(50.0, gt=0.0, le=1e6)
    acquire_baseline_frames: int = Field(6, ge=1, le=1000, strict=True)
    acquire_min_fixes: int = Field(3, ge=2, le=1000, strict=True)
    acquire_multi_frame: bool = True
    acquire_window_frames: int = Field(12, ge=2, le=1000, strict=True)
    acquire_min_distinct: int = Field(4, ge=3, le=1000, strict=True)
    reacquire_confirm_fixes: int = Field(2, ge=1, le=100, strict=True)
    reacquire_gate_m: float = _finite(1000.0, ge=0.0, le=1e6)
    max_reacquire_frames: int = Field(20, ge=1, le=100_000, strict=True)
    holdoff_frames: int = Field(3, ge=0, le=1000, strict=True)
    imu_gate_false_alarm: float = _finite(1e-6, ge=0.0, lt=0.5)
    fallback_position_sigma_m: float = _finite(2000.0, ge=0.0, le=1e6)


class ScenarioConfig(_Model):
    """Everything a trial or a Monte Carlo run needs; see the module docstring for defaults.

    ``dt_s`` (time between frames, s) lies in ``(0, MAX_DT_S]`` (60 s; :data:`MAX_DT_S` says
    why). Every float field refuses NaN and infinities. ``init`` is the filter start:
    ``"truth"``, ``"perturbed"`` (``[filter] init_position_sigma_m`` and
    ``init_velocity_sigma_m_s``) or ``"lost"`` (no state: lost-in-space identification, then
    the EKF; :class:`RecoveryConfig`).
    """

    frames: int = Field(120, ge=2, le=100_000)
    dt_s: float = _finite(2.5, gt=0.0, le=MAX_DT_S)
    trajectories: int = Field(4, ge=1, le=100_000)
    seed: int = Field(0, ge=0, description="Trajectory seeds are seed, seed+1, ...")
    detectors: tuple[str, ...] = ("lunanet", "trinary")
    brightness: tuple[float, ...] = (0.7, 1.0, 1.3)
    init: Literal["truth", "perturbed", "lost"] = "truth"
    other_brightness_trajectories: int | None = Field(
        None, ge=1,
        description="Fly brightness levels other than 1.0 only on the first N trajectories "
        "(the paper: 100 trajectories at standard brightness, 20 at 0.7 and 1.3); None: all.",
    )
    orbit: OrbitConfig = OrbitConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    camera: CameraConfig = CameraConfig()
    sun: SunConfig = SunConfig()
    world: WorldConfig = WorldConfig()
    map: MapConfig = MapConfig()
    filter: FilterConfig = FilterConfig()
    match: MatchSection = MatchSection()
    faults: FaultsConfig = FaultsConfig()
    recovery: RecoveryConfig = RecoveryConfig()

    @property
    def recovery_enabled(self) -> bool:
        """Whether the navigator detects divergence and re-acquires (``[recovery] enabled``;
        not given: on for a lost start or when a fault is on)."""
        if self.recovery.enabled is not None:
            return self.recovery.enabled
        return self.init == "lost" or self.faults.enabled

    @model_validator(mode="before")
    @classmethod
    def _wac_altitude(cls, data):
        # The wac world's default altitude (lunanet.world.WAC_ALT_KM) where [orbit] names none.
        if not isinstance(data, dict):
            return data
        w = data.get("world")
        kind = (w.strip().lower() if isinstance(w, str) else
                w.get("kind") if isinstance(w, dict) else getattr(w, "kind", None))
        orbit = data.get("orbit", {})
        if kind == "wac" and isinstance(orbit, dict):
            from lunanet.world import WAC_ALT_KM  # lazy: see _noise_kind

            orbit = {"alt_km_min": WAC_ALT_KM, "alt_km_max": WAC_ALT_KM, **orbit}
            data = {**data, "orbit": orbit}
        return data

    @model_validator(mode="before")
    @classmethod
    def _descent_frames(cls, data):
        # A descent scenario that sets no frames flies DESCENT_FRAMES (the last 10 minutes
        # before periapsis at 2.5 s), whether it comes from TOML, the CLI or Python.
        if isinstance(data, dict) and "frames" not in data:
            t = data.get("trajectory")
            kind = t if isinstance(t, str) else (t.get("kind") if isinstance(t, dict)
                                                 else getattr(t, "kind", None))
            if isinstance(kind, str) and kind.strip().lower() == "descent":
                data = {**data, "frames": DESCENT_FRAMES}
        return data

    @field_validator("trajectory", mode="before")
    @classmethod
    def _trajectory_shorthand(cls, v):
        # ``trajectory = "descent"`` names the kind only.
        if isinstance(v, str):
            return {"kind": v.strip().lower()}
        return v

    @field_validator("world", mode="before")
    @classmethod
    def _world_shorthand(cls, v):
        # ``world = "real"`` in TOML (or a CLI override) names the kind only.
        if isinstance(v, str):
            return {"kind": v.strip().lower()}
        return v

    @field_validator("detectors")
    @classmethod
    def _known_detectors(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v:
            raise ValueError("at least one detector is needed")
        bad = [d for d in v if d not in DETECTOR_NAMES]
        if bad:
            raise ValueError(f"unknown detector(s) {bad}; accepted: {', '.join(DETECTOR_NAMES)}")
        if len(set(v)) != len(v):
            raise ValueError("detectors must not repeat")
        return v

    @field_validator("brightness")
    @classmethod
    def _positive_brightness(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v:
            raise ValueError("at least one brightness level is needed")
        if not all(math.isfinite(b) for b in v):
            raise ValueError(f"must be a finite number in every level; got {list(v)}")
        if any(not (0.0 < b <= 10.0) for b in v):
            raise ValueError(f"brightness levels must be in (0, 10]; got {list(v)}")
        if len(set(v)) != len(v):
            raise ValueError("brightness levels must not repeat")
        return v

    def trial_keys(self) -> list[tuple[str, float, int]]:
        """Every ``(detector, brightness, seed)`` of the run, sorted."""
        seeds = range(self.seed, self.seed + self.trajectories)
        n_other = self.other_brightness_trajectories
        keys = []
        for d in self.detectors:
            for b in self.brightness:
                for s in seeds:
                    if n_other is not None and b != 1.0 and s >= self.seed + n_other:
                        continue
                    keys.append((d, float(b), int(s)))
        return sorted(keys)

    def digest(self) -> str:
        """Stable SHA-256 of the configuration (used to refuse mixing runs in one folder).

        The world kind is part of it, so a resumed run never mixes worlds; ``kind =
        "synthetic"`` is left out of the hashed text, so that runs made before the world switch
        (all synthetic) keep their digests. Likewise ``[match]``, ``[faults]`` and ``[recovery]``
        hold only their settings that differ from the defaults, and are left out when none
        does (configs made before them).
        """
        data = self._dump()
        if data["world"].get("kind") == "synthetic":
            del data["world"]["kind"]
        for name in ("match", "faults", "recovery", "trajectory", "attitude"):
            section = getattr(self, name).model_dump(mode="json", exclude_defaults=True)
            if section:
                data[name] = section
        noise = self.measured_noise_figures()
        if noise:  # figures the TOML does not hold: a re-fit must not mix with older trials
            data["measured_noise"] = noise
        blob = json.dumps(data, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()

    def measured_noise_figures(self) -> dict:
        """Per detector of the run, its noise figures (:meth:`FilterConfig.noise_figures`)
        when any of them is a measured one or a shipped tuning factor (not in the TOML);
        empty when all come from the config or the defaults. Part of :meth:`digest`."""
        out = {}
        for d in self.detectors:
            n = self.filter.noise_figures(d, self.world.kind, self.match)
            if any(v.startswith(("measured", "tuned")) for v in n.sources.values()):
                skip = {"provenance", "sources"}
                if n.pixel_sigma_factor == n.catalog_error_factor == 1.0:
                    # untuned: the digest of the runs made before the tuning existed
                    skip |= {"pixel_sigma_factor", "catalog_error_factor", "tuning_applied",
                             "filter"}
                out[d] = {k: v for k, v in n.to_dict().items() if k not in skip}
        return out

    def _dump(self) -> dict:
        """The JSON-able settings, less ``None`` values and a ``[match]``, ``[faults]`` or
        ``[recovery]`` at its defaults."""
        data = self.model_dump(mode="json", exclude_none=True)
        for name, default in (("match", MatchSection()), ("faults", FaultsConfig()),
                              ("recovery", RecoveryConfig()), ("map", MapConfig()),
                              ("trajectory", TrajectoryConfig()),
                              ("attitude", AttitudeConfig())):
            if getattr(self, name) == default:
                del data[name]
        if data["world"].get("track_region") == "test":  # the default: earlier digests kept
            del data["world"]["track_region"]
        for key in ("off_nadir_deg", "off_nadir_azimuth_deg"):  # nadir: as before the tilt
            if data["camera"].get(key) == 0.0:
                del data["camera"][key]
        return data

    def to_toml(self) -> str:
        """The TOML text of the configuration (``[match]`` only when it is not the default)."""
        return tomli_w.dumps(self._dump())

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml())

    @classmethod
    def from_dict(cls, data: dict) -> ScenarioConfig:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(_format_validation(exc)) from None


def _format_validation(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "config"
        if err["type"] == "finite_number":
            parts.append(f"{loc} must be a finite number; got {err['input']!r}")
        elif err["msg"].startswith("Value error, must be a finite number"):
            parts.append(f"{loc} {err['msg'].removeprefix('Value error, ')}")
        else:
            parts.append(f"{loc}: {err['msg']}")
    return "invalid scenario config: " + "; ".join(parts)


_RUN_CONFIG_MARK = "# digest: "
"""First line of a run folder's ``config.toml`` (:mod:`lunanet.sim.persistence`): its paths
are kept as the run used them, so that its digest still matches."""


def _paths_from_file(data: dict, path: Path) -> None:
    """Resolve the relative folders of a TOML (``[world] dem_dir``, ``[map] data_dir``)
    against the TOML's own folder, as a config file's paths are meant (``~`` expanded), not
    against the current directory."""
    base = path.expanduser().absolute().parent
    for section, key in (("world", "dem_dir"), ("world", "wac_dir"), ("map", "data_dir")):
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get(key), str) and table[key].strip():
            q = Path(table[key]).expanduser()
            table[key] = str(q if q.is_absolute() else base / q)


def load_config(path: str | Path | None = None, *, missing_world_kind: str | None = None,
                **overrides) -> ScenarioConfig:
    """Load a :class:`ScenarioConfig` from TOML (or defaults), then apply non-None overrides.

    Overrides use top-level field names (``frames=60``, ``detectors=("lunanet",)``), plus
    ``world="real" | "synthetic" | "wac"`` (the world kind, kept with the file's other
    ``[world]`` settings), ``dem_dir`` (the real and wac worlds' DEM folder), ``wac_dir`` (the
    wac world's mosaic folder), ``track_region`` (the wac world's WAC region),
    ``trajectory="orbit" | "descent"`` (the ``[trajectory]`` kind, kept with the file's other
    settings), ``attitude_noise_deg``, ``attitude_bias_deg`` (either turns ``[attitude]
    star_tracker`` on), ``star_tracker``, ``off_nadir_deg`` and ``off_nadir_azimuth_deg``
    (``[camera]``, kept with its other settings).
    ``missing_world_kind`` is the world kind of a file that names none (``"synthetic"`` for
    run folders written before the world switch); ``None``: the default, ``"real"``.
    Relative ``[world] dem_dir`` and ``[map] data_dir`` in the file are read against the
    file's folder (the ``dem_dir`` override, a command-line option, against the current one).
    Any problem (missing file, bad TOML, invalid value) raises :class:`ConfigError`.
    """
    data: dict = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file {p} does not exist")
        try:
            text = p.read_text()
            data = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
        if not text.startswith(_RUN_CONFIG_MARK):  # a run folder's copy keeps its paths
            _paths_from_file(data, p)
    world = data.get("world", {})
    if isinstance(world, str):
        world = {"kind": world}
    elif not isinstance(world, dict):
        raise ConfigError(f"world must be a table or one of {', '.join(WORLD_KINDS)}; "
                          f"got {world!r}")
    else:
        world = dict(world)
    if missing_world_kind is not None and "kind" not in world:
        world["kind"] = missing_world_kind
    kind = overrides.pop("world", None)
    track_region = overrides.pop("track_region", None)
    dem_dir = overrides.pop("dem_dir", None)
    wac_dir = overrides.pop("wac_dir", None)
    map_source = overrides.pop("map", None)
    if map_source is not None:
        from lunanet.catalog.maps import check_map_name

        section = data.get("map", {})
        if not isinstance(section, dict):
            raise ConfigError(f"map must be a table with source = one of head-povilaitis, "
                              f"lu1319381, auto; got {section!r}")
        data["map"] = {**section, "source": check_map_name(map_source)}
    trajectory = overrides.pop("trajectory", None)
    if trajectory is not None:
        if not isinstance(trajectory, str) or trajectory.strip().lower() not in TRAJECTORY_KINDS:
            raise ConfigError(f"unknown trajectory {trajectory!r}; accepted: "
                              f"{', '.join(TRAJECTORY_KINDS)}")
        section = data.get("trajectory", {})
        section = {"kind": section} if isinstance(section, str) else section
        if not isinstance(section, dict):
            raise ConfigError(f"trajectory must be a table or one of "
                              f"{', '.join(TRAJECTORY_KINDS)}; got {section!r}")
        data["trajectory"] = {**section, "kind": trajectory.strip().lower()}
    att = {k: overrides.pop(f"attitude_{k}", None) for k in ("noise_deg", "bias_deg")}
    star = overrides.pop("star_tracker", None)
    if star is not None or any(v is not None for v in att.values()):
        section = data.get("attitude", {})
        if not isinstance(section, dict):
            raise ConfigError(f"attitude must be a table (star_tracker, noise_deg, bias_deg); "
                              f"got {section!r}")
        # An attitude error given on its own turns the star tracker on.
        section = {**section, **{k: v for k, v in att.items() if v is not None},
                   "star_tracker": True if star is None else bool(star)}
        data["attitude"] = section
    tilt = {k: overrides.pop(k, None) for k in ("off_nadir_deg", "off_nadir_azimuth_deg")}
    if any(v is not None for v in tilt.values()):
        section = data.get("camera", {})
        if not isinstance(section, dict):
            raise ConfigError(f"camera must be a table (width, height, fov_deg, off_nadir_deg, "
                              f"off_nadir_azimuth_deg); got {section!r}")
        data["camera"] = {**section, **{k: v for k, v in tilt.items() if v is not None}}
    if kind is not None:
        if not isinstance(kind, str) or kind.strip().lower() not in WORLD_KINDS:
            raise ConfigError(f"unknown world {kind!r}; accepted: {', '.join(WORLD_KINDS)}")
        world["kind"] = kind.strip().lower()
    if dem_dir is not None:
        world["dem_dir"] = str(dem_dir)
    if wac_dir is not None:
        world["wac_dir"] = str(wac_dir)
    if track_region is not None:
        world["track_region"] = track_region
    if world:
        data["world"] = world
    data.update({k: v for k, v in overrides.items() if v is not None})
    return ScenarioConfig.from_dict(data)
