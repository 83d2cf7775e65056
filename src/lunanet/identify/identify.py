"""Lost-in-space crater identification: which catalog craters a frame shows, with no pose prior.

Method (a geometric-hashing vote, Lamdan & Wolfson 1988, verified the way star trackers
verify a lost-in-space match, Mortari et al. 2004):

1. **Back-projection.** The detected rim centres are cast onto the sphere from a camera at
   the given altitude looking at the Moon's centre (a nadir camera: the default scenario),
   giving ground points ``g_i`` (km, camera frame) and diameters ``D_i = 2 a |g_i| / f`` (km).
2. **Lookup.** Every pair of the largest detections (both orders) is looked up in the catalog
   index (:mod:`lunanet.identify.index`: every catalog pair within a frame's reach):

   * attitude known (a star tracker; ``attitude`` = MCMF -> camera): by its 3-D baseline
     ``R^T (g_j - g_i)`` in MCMF, km, within a tolerance of a few pixels plus a scale term
     (altitude error and terrain relief, :attr:`IdentifyConfig.scale_tol`);
   * attitude unknown (``attitude=None``: a nadir camera of unknown rotation about its
     boresight): by the rotation-invariant shape ``(ln s, ln D_i, ln D_j)``, then kept only
     where the projective pair invariants of the two image conics agree with the catalog's
     (:mod:`lunanet.identify.invariants`; Christian et al. 2021);

   and the diameters of both craters must agree.
3. **Vote.** Each hit ``(i -> I, j -> J)`` gives a camera position (the catalog pair minus the
   back-projected offsets, scaled by the pair's length ratio) and, without attitude, the
   rotation about the boresight; with the attitude known, votes that would put the camera
   away from the given altitude (beyond the scale tolerance plus 10 km of relief) are dropped
   (a hit far from where the boresight meets the surface would put it there). The votes are
   clustered on the sphere and the best clusters (most distinct detection pairs) become pose
   hypotheses.
4. **Verification.** For each hypothesis the whole visible catalog is reprojected
   (:func:`lunanet.catalog.visible_craters`), detections are assigned one to one to the
   predicted rims inside a gate, the pose is refined by Gauss-Newton on the assigned centres
   (position, and the boresight rotation without attitude; a weak prior on the altitude), and
   the assignment is repeated with shrinking gates. The number of detections that finally
   agree (centre within ``max(gate_px, gate_frac r)``, radius within ``radius_tol``) is the
   hypothesis's support.
5. **Decision.** The best hypothesis is accepted when at least ``min_verified`` detections
   agree and it leads the best *different* pose (more than ``distinct_m`` away) by at least
   ``min_margin``. Agreement counting alone is fooled by clutter: among tens of uncatalogued
   craters, chance gives 4 to 5 agreements with some wrong pose (against a catalog rotated by
   53 deg, 4.75 % of frames were accepted), and chance agreements grow about in proportion to
   the detections, so the agreement needed grows with them too (one more per
   ``clutter_step_detections`` beyond ``clutter_free_detections``). Optionally (off by
   default: LunaNet misses too many large, degraded rims of real terrain) negative evidence
   refuses too: of the prominent catalog rims the pose predicts
   wholly inside the image (radius >= ``prominent_radius_px``), at least
   ``min_prominent_fraction`` (less ``prominent_misses_allowed``) must have an agreeing
   detection. Otherwise the call refuses rather than guesses. The position
   covariance is ``sigma^2 (J^T J)^-1`` of the final Gauss-Newton step (``sigma``: the larger of
   ``pixel_sigma_px`` and the residual RMS), and the confidence grows with the margin and the
   support (:func:`confidence_from_support`).

References
----------
Lamdan, Y., Wolfson, H. J. (1988), "Geometric hashing: a general and efficient model-based
recognition scheme", Proc. 2nd ICCV, 238-249.
Mortari, D., Samaan, M. A., Bruccoleri, C., Junkins, J. L. (2004), "The pyramid star
identification technique", Navigation 51(3), 171-183.
Christian, J. A., Derksen, H., Watkins, R. (2021), "Lunar crater identification in digital
images", J. Astronaut. Sci. 68, 1056-1144.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from lunanet import moon
from lunanet.camera import Camera, Pose, ellipse_to_conic, project_craters
from lunanet.catalog import CraterCatalog, visible_craters
from lunanet.errors import ConfigError, GeometryError
from lunanet.identify.index import (
    DEFAULT_MAX_DIAMETER_KM,
    DEFAULT_MAX_SEPARATION_KM,
    SHAPE_SCALE,
    CatalogIndex,
    band_catalog,
    catalog_sha256,
    load_index,
)
from lunanet.identify.invariants import pair_invariants
from lunanet.match import as_detection_array, position_covariance

__all__ = [
    "Identification",
    "IdentifyConfig",
    "chance_p_value",
    "clutter_extra",
    "confidence_from_support",
    "identify_craters",
    "nadir_heading_attitude",
    "prominent_needed",
]

_BIG = 1e9
_RELIEF_KM = 10.0  # terrain relief allowed on top of scale_tol in the vote's altitude check


@dataclass(frozen=True)
class IdentifyConfig:
    """Tuning of :func:`identify_craters` (pixels at the image centre, metres, fractions).

    Attributes
    ----------
    max_detections : int
        Largest detections whose pairs are looked up (all usable ones are verified).
    max_detections_unknown_attitude : int
        The same without attitude (the rotation-invariant lookup returns far more hits).
    max_expected_hits_unknown_attitude : float
        Without attitude, pairs are looked up most distinctive first (fewest expected hits,
        :meth:`lunanet.identify.CatalogIndex.expected_hits`) until their expected hits reach
        this budget ...
    min_pairs_unknown_attitude : int
        ... but at least this many pairs.
    min_radius_px : float
        Smallest detection radius ``sqrt(a b)`` used, px.
    min_separation_px : float
        Shortest detection pair looked up, px.
    pair_tol_px : float
        Baseline / separation tolerance, px (centre noise of both craters and catalog error).
    scale_tol : float
        Relative tolerance of baselines for the unknown scale: altitude error plus terrain
        relief over the altitude (0.07: 7 km at 100 km).
    diameter_tol_frac, diameter_tol_px : float
        A detected diameter agrees with a catalog one within ``frac D + px * gsd``.
    invariant_tol : float
        Without attitude: the pair invariants agree within ``tol (|I| + 2)``.
    vote_radius_m : float
        Votes this close on the ground (m) support the same position.
    heading_tol_deg : float
        Without attitude: votes agree on the boresight rotation within this, deg.
    max_hypotheses : int
        Vote clusters verified.
    min_support : int
        Distinct detection pairs a cluster needs to be verified.
    gate_wide_px, gate_px, gate_frac : float
        Assignment gates: the first assignment allows ``gate_wide_px``; the final one
        ``max(gate_px, gate_frac r)`` (``r`` the predicted radius, px).
    radius_tol : float
        An assigned detection's radius is within this fraction of the predicted one (log).
    pixel_sigma_px : float
        Floor of the centre sigma used for the covariance, px.
    altitude_sigma_m : float
        Uncertainty of the given altitude (1-sigma, m): its weight in the refinement, and a
        pose that ends more than 4 sigma from it is not accepted.
    min_verified : int
        Fewest agreeing detections to accept.
    min_verified_unknown_attitude : int
        The same without attitude (one more unknown, and far more lookup hits: chance
        agreements are likelier).
    min_margin : int
        Lead over the best different pose needed to accept.
    distinct_m : float
        Poses farther apart than this (m, on the ground) are different hypotheses.
    keep_hypotheses_min_verified : int
        0 (default): off. Else every verified hypothesis with at least this many agreeing
        detections (>= 3) is returned in :attr:`Identification.hypotheses`, accepted or not,
        for a multi-frame confirmation (:mod:`lunanet.identify.sequence`); the decision of
        the call does not change.
    prominent_radius_px : float
        A predicted catalog rim at least this large (px), wholly inside the image, is
        *prominent*: a detector should not miss it, so a hypothesis that predicts prominent
        rims with no detection has negative evidence against it
        (:attr:`Hypothesis.n_prominent`).
    min_prominent_fraction : float
        Negative evidence in the single-frame decision: the accepted pose must have an
        agreeing detection on at least this fraction of the prominent rims it predicts
        (0: off). A wrong pose that gathers its agreements by chance among many uncatalogued
        craters predicts prominent rims where the image has none (a catalog rotated by 53 deg,
        training-region frames: 0 of 6, 1 of 11, 2 of 26, 4 of 20 detected), while a right pose
        has most of them detected (LunaNet detections, training-region frames: at worst 1 of 3,
        2 of 6, 4 of 10; real terrain, where LunaNet misses many large degraded rims: 1 of 8).
        0.4 with one miss allowed, chosen on 25 eligible real training-region frames, cut
        LunaNet's correct identifications on the held-out real frames of ``bench_identify``
        from 48 to 33 of 50, and 0.2 (none of 88 right identifications of real
        training-region frames lost) from 48 to 46: real frames' prominent rims are too often
        missed for this test, so it is off by default (0) and the clutter rule below carries
        the decision (the option stays, e.g. for synthetic frames).
    prominent_misses_allowed : int
        ... less this many misses (a few small frames' detector misses never refuse).
    clutter_free_detections, clutter_step_detections : int
        Chance agreements grow with clutter (about in proportion to the usable detections
        ``N``, each one a chance of falling in some predicted rim's gate): beyond
        ``clutter_free_detections`` usable detections, one more agreeing detection is needed
        per ``clutter_step_detections`` (``min_verified + (N - free) // step``; step 0: off).
        Chosen on training-region frames only (20 and 5: no right identification of LunaNet
        or truth detections lost there; wrong poses of a rotated catalog had 4 to 5
        agreements among 27 to 53 detections).
    """

    max_detections: int = 24
    max_detections_unknown_attitude: int = 12
    max_expected_hits_unknown_attitude: float = 150_000.0
    min_pairs_unknown_attitude: int = 12
    min_radius_px: float = 2.5
    min_separation_px: float = 8.0
    pair_tol_px: float = 4.0
    scale_tol: float = 0.07
    diameter_tol_frac: float = 0.35
    diameter_tol_px: float = 1.5
    invariant_tol: float = 0.6
    vote_radius_m: float = 5000.0
    heading_tol_deg: float = 6.0
    max_hypotheses: int = 6
    min_support: int = 2
    gate_wide_px: float = 14.0
    gate_px: float = 3.0
    gate_frac: float = 0.3
    radius_tol: float = 0.35
    pixel_sigma_px: float = 1.0
    altitude_sigma_m: float = 3_000.0
    min_verified: int = 4
    min_verified_unknown_attitude: int = 6
    min_margin: int = 2
    distinct_m: float = 10_000.0
    keep_hypotheses_min_verified: int = 0
    prominent_radius_px: float = 6.0
    min_prominent_fraction: float = 0.0
    prominent_misses_allowed: int = 1
    clutter_free_detections: int = 20
    clutter_step_detections: int = 5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"IdentifyConfig.{f.name} must be a finite number >= 0; got "
                                  f"{v!r}")
        for name in ("max_detections", "max_detections_unknown_attitude",
                     "min_pairs_unknown_attitude", "max_hypotheses",
                     "min_support", "min_verified", "min_verified_unknown_attitude",
                     "min_margin", "keep_hypotheses_min_verified", "prominent_misses_allowed",
                     "clutter_free_detections", "clutter_step_detections"):
            v = getattr(self, name)
            if int(v) != v:
                raise ConfigError(f"IdentifyConfig.{name} must be a whole number; got {v!r}")
        if min(self.min_verified, self.min_verified_unknown_attitude) < 3:
            raise ConfigError("IdentifyConfig.min_verified and min_verified_unknown_attitude "
                              "must be >= 3 (a pose has 3 to 4 unknowns)")
        if not 0.0 <= self.min_prominent_fraction <= 1.0:
            raise ConfigError("IdentifyConfig.min_prominent_fraction must be in [0, 1]; got "
                              f"{self.min_prominent_fraction!r}")
        if min(self.clutter_free_detections, self.clutter_step_detections) < 0:
            raise ConfigError("IdentifyConfig.clutter_free_detections and "
                              "clutter_step_detections must be >= 0; got "
                              f"{self.clutter_free_detections!r}, "
                              f"{self.clutter_step_detections!r}")
        if self.prominent_misses_allowed < 0:
            raise ConfigError("IdentifyConfig.prominent_misses_allowed must be >= 0; got "
                              f"{self.prominent_misses_allowed!r}")
        if 0 < self.keep_hypotheses_min_verified < 3:
            raise ConfigError("IdentifyConfig.keep_hypotheses_min_verified must be 0 (off) or "
                              f">= 3; got {self.keep_hypotheses_min_verified!r}")
        if self.vote_radius_m < 500.0:
            raise ConfigError(f"IdentifyConfig.vote_radius_m must be >= 500 m; got "
                              f"{self.vote_radius_m}")
        if not 0.5 <= self.heading_tol_deg <= 90.0:
            raise ConfigError(f"IdentifyConfig.heading_tol_deg must be in [0.5, 90]; got "
                              f"{self.heading_tol_deg}")
        if self.gate_px <= 0 or self.gate_wide_px < self.gate_px:
            raise ConfigError("IdentifyConfig needs 0 < gate_px <= gate_wide_px")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """One verified pose hypothesis of a frame (accepted or not;
    :attr:`IdentifyConfig.keep_hypotheses_min_verified`).

    Attributes
    ----------
    position_m : numpy.ndarray, shape (3,)
        Refined camera position, MCMF, m.
    position_cov_m2 : numpy.ndarray, shape (3, 3), or None
        Its covariance, m^2 (``sigma^2 (J^T J)^-1`` of the refinement).
    attitude : numpy.ndarray, shape (3, 3)
        MCMF -> camera rotation (given or recovered).
    detection_indices, catalog_ids : numpy.ndarray of int, shape (n,)
        Detections that agree with the pose and their catalog ids.
    n_verified : int
        ``len(detection_indices)``.
    residual_rms_px : float or None
        RMS centre residual of the agreeing detections, px.
    n_prominent : int
        Catalog rims predicted at this pose with a radius of at least
        :attr:`IdentifyConfig.prominent_radius_px` wholly inside the image ...
    n_prominent_matched : int
        ... and how many of them have an agreeing detection.
    """

    position_m: np.ndarray = field(repr=False)
    position_cov_m2: np.ndarray | None = field(repr=False)
    attitude: np.ndarray = field(repr=False)
    detection_indices: np.ndarray = field(repr=False)
    catalog_ids: np.ndarray = field(repr=False)
    n_verified: int
    residual_rms_px: float | None
    n_prominent: int = 0
    n_prominent_matched: int = 0


@dataclass(frozen=True, eq=False)
class Identification:
    """Result of :func:`identify_craters`.

    Attributes
    ----------
    refused : bool
        True when the evidence was too weak to name the craters (then no identities, no pose).
    reason : str
        Why it refused (``""`` when it did not).
    detection_indices : numpy.ndarray of int, shape (n,)
        Rows of the input detections that were identified.
    catalog_ids : numpy.ndarray of int, shape (n,)
        Their catalog ids (:attr:`lunanet.catalog.CraterCatalog.ids`).
    position_m : numpy.ndarray, shape (3,), or None
        Camera position, MCMF, m.
    position_cov_m2 : numpy.ndarray, shape (3, 3), or None
        Its covariance, m^2.
    attitude : numpy.ndarray, shape (3, 3), or None
        MCMF -> camera rotation: the one given, or the recovered one (``attitude=None``).
    confidence : float
        In [0, 1] (:func:`confidence_from_support`).
    n_verified : int
        Detections that agree with the best pose (also when refused).
    elapsed_ms : float
        Wall time of the call, ms (index lookups included; loading the index not included
        when it was given).
    runner_up_verified : int
        Agreeing detections of the best pose more than ``distinct_m`` from the best.
    n_detections : int
        Detections given.
    n_hypotheses : int
        Pose hypotheses verified.
    attitude_known : bool
        Whether an attitude was given.
    residual_rms_px : float or None
        RMS centre residual of the identified detections, px.
    stats : dict
        Counts of the lookup and vote (for logs).
    hypotheses : tuple of Hypothesis
        With :attr:`IdentifyConfig.keep_hypotheses_min_verified` > 0: every verified pose
        with at least that many agreeing detections, best first (also when refused);
        otherwise empty.
    """

    refused: bool
    reason: str
    detection_indices: np.ndarray = field(repr=False)
    catalog_ids: np.ndarray = field(repr=False)
    position_m: np.ndarray | None = field(repr=False)
    position_cov_m2: np.ndarray | None = field(repr=False)
    attitude: np.ndarray | None = field(repr=False)
    confidence: float
    n_verified: int
    elapsed_ms: float
    runner_up_verified: int = 0
    n_detections: int = 0
    n_hypotheses: int = 0
    attitude_known: bool = True
    residual_rms_px: float | None = None
    detections: np.ndarray = field(default_factory=lambda: np.empty((0, 5)), repr=False)
    stats: dict = field(default_factory=dict, repr=False)
    hypotheses: tuple = field(default=(), repr=False)

    @property
    def n_identified(self) -> int:
        return len(self.detection_indices)

    @property
    def pose(self) -> Pose | None:
        """The recovered :class:`~lunanet.camera.Pose` (None when refused)."""
        if self.position_m is None or self.attitude is None:
            return None
        return Pose(self.position_m, self.attitude)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON: ``refused``, ``reason``, ``identified`` (list of ``{x, y, catalog_id,
        detection_index}``, px), ``position_m``, ``position_sigma_m``, ``position_cov_m2``,
        ``lat_deg``, ``lon_deg``, ``alt_km``, ``attitude``, ``confidence``, ``n_verified``,
        ``runner_up_verified``, ``n_detections``, ``n_hypotheses``, ``attitude_known``,
        ``residual_rms_px``, ``elapsed_ms``."""
        ident = []
        for k, cid in zip(self.detection_indices.tolist(), self.catalog_ids.tolist(),
                          strict=True):
            x, y = (float(v) for v in self.detections[k, :2]) if len(self.detections) else (
                None, None)
            ident.append({"x": x, "y": y, "catalog_id": int(cid), "detection_index": int(k)})
        out: dict[str, Any] = {
            "refused": bool(self.refused),
            "reason": self.reason,
            "identified": ident,
            "position_m": None if self.position_m is None else self.position_m.tolist(),
            "position_sigma_m": None if self.position_cov_m2 is None else
            np.sqrt(np.maximum(np.diag(self.position_cov_m2), 0.0)).tolist(),
            "position_cov_m2": None if self.position_cov_m2 is None else
            self.position_cov_m2.tolist(),
            "lat_deg": None, "lon_deg": None, "alt_km": None,
            "attitude": None if self.attitude is None else self.attitude.tolist(),
            "confidence": float(self.confidence),
            "n_verified": int(self.n_verified),
            "runner_up_verified": int(self.runner_up_verified),
            "n_detections": int(self.n_detections),
            "n_hypotheses": int(self.n_hypotheses),
            "attitude_known": bool(self.attitude_known),
            "residual_rms_px": self.residual_rms_px,
            "elapsed_ms": float(self.elapsed_ms),
        }
        if self.position_m is not None:
            lat, lon, alt = moon.vector_to_latlon(self.position_m)
            out.update(lat_deg=float(np.degrees(lat)), lon_deg=float(np.degrees(lon)),
                       alt_km=float(alt) / 1e3)
        return out


def confidence_from_support(n_verified: int, runner_up: int, min_verified: int) -> float:
    """Confidence in [0, 1] of an identification: ``(1 - 2^-(n1 - n2)) (1 - 2^-(n1 - m + 1))``.

    ``n1`` agreeing detections of the best pose, ``n2`` of the best different pose, ``m`` the
    fewest accepted. Zero below ``m`` or without a lead; a heuristic that grows with both the
    lead and the support (each extra agreeing detection halves the remaining doubt), not a
    calibrated probability.
    """
    n1, n2 = int(n_verified), int(runner_up)
    if n1 < min_verified or n1 <= n2:
        return 0.0
    return float((1.0 - 0.5 ** (n1 - n2)) * (1.0 - 0.5 ** (n1 - min_verified + 1)))


def nadir_heading_attitude(position_m: np.ndarray, heading_rad: float) -> np.ndarray:
    """MCMF -> camera rotation of a nadir camera at ``position_m`` (MCMF, m) whose image x axis
    points ``heading_rad`` from local east towards north (the convention of
    :func:`lunanet.camera.nadir_attitude`: x along, y = z x x, z down)."""
    p = np.asarray(position_m, dtype=float)
    up = p / np.linalg.norm(p)
    east, north = moon.tangent_axes(up[None])
    x = math.cos(heading_rad) * east[0] + math.sin(heading_rad) * north[0]
    z = -up
    y = np.cross(z, x)
    return np.stack([x, y, z])


# ------------------------------------------------------------------------------ validation


def _check_altitude(altitude_m: Any) -> float:
    try:
        h = float(altitude_m)
    except (TypeError, ValueError):
        raise GeometryError(f"altitude_m must be a number of metres; got {altitude_m!r}") from None
    if not (math.isfinite(h) and 1_000.0 <= h <= 2_000_000.0):
        raise GeometryError(f"altitude_m must be between 1 km and 2000 km (in metres); got {h}")
    return h


def _check_attitude(attitude: Any) -> np.ndarray | None:
    if attitude is None:
        return None
    if isinstance(attitude, Pose):
        return np.asarray(attitude.R, dtype=float)
    try:
        r = np.asarray(attitude, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError("attitude must be a 3x3 rotation matrix (MCMF -> camera) or None"
                            ) from None
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise GeometryError(f"attitude must be a finite 3x3 rotation matrix (MCMF -> camera); "
                            f"got shape {r.shape}")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise GeometryError("attitude must be a proper rotation matrix (R R^T = I, det +1)")
    return r


def _check_prior(prior_position_m: Any, prior_sigma_m: Any) -> tuple[np.ndarray, np.ndarray] | None:
    if prior_position_m is None and prior_sigma_m is None:
        return None
    if prior_position_m is None or prior_sigma_m is None:
        raise GeometryError("give both prior_position_m and prior_sigma_m, or neither")
    try:
        p = np.asarray(prior_position_m, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise GeometryError("prior_position_m must be an MCMF position (3 numbers, m)") from None
    if p.shape != (3,) or not np.all(np.isfinite(p)) or np.linalg.norm(p) <= moon.RADIUS_M:
        raise GeometryError("prior_position_m must be a finite MCMF position (3 numbers, m) "
                            "outside the Moon")
    cov = position_covariance(prior_sigma_m)
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise GeometryError("prior_sigma_m must be > 0 m (a zero sigma is a known position: "
                            "use lunanet.match.match_craters)")
    return p, cov


def _resolve_index(catalog: CraterCatalog | None, index: CatalogIndex | None) -> CatalogIndex:
    if index is not None:
        if not isinstance(index, CatalogIndex):
            raise ConfigError(f"index must be a CatalogIndex (lunanet.identify.load_index); got "
                              f"{type(index).__name__}")
        if catalog is not None and catalog is not index.catalog:
            sha = catalog_sha256(catalog, max_separation_km=index.max_separation_km,
                                 max_diameter_km=index.max_diameter_km)
            if sha != index.catalog_sha256:
                raise ConfigError("index was built for another catalog than the one given; "
                                  "pass only one of them or rebuild the index (load_index)")
        return index
    if catalog is not None and not isinstance(catalog, CraterCatalog):
        raise ConfigError(f"catalog must be a CraterCatalog; got {type(catalog).__name__}")
    return load_index(catalog, max_separation_km=DEFAULT_MAX_SEPARATION_KM,
                      max_diameter_km=DEFAULT_MAX_DIAMETER_KM)


# ---------------------------------------------------------------------------- geometry core


def _backproject(camera: Camera, xy: np.ndarray, altitude_m: float,
                 nadir_cam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground points (camera frame, km) of pixels seen by a camera at ``altitude_m`` above the
    sphere whose local vertical (down, unit, camera frame) is ``nadir_cam`` (None: the
    boresight, a nadir camera), and whether each ray meets it.

    The sphere's centre is at ``rho n`` from the camera (``rho = R + altitude``, ``n`` the
    nadir direction), so a ray ``t d`` meets it at ``t = b - sqrt(b^2 - (rho^2 - R^2))``,
    ``b = rho d . n``."""
    rays = camera.pixel_rays(xy)
    rho = moon.RADIUS_M + altitude_m
    b = (rays[:, 2] if nadir_cam is None else rays @ nadir_cam) * rho
    disc = b * b - (rho * rho - moon.RADIUS_M**2)
    hit = disc > 0
    t = b - np.sqrt(np.maximum(disc, 0.0))
    return rays * (t / 1e3)[:, None], hit & (t > 0)


def _check_nadir_cam(nadir_cam: Any) -> np.ndarray | None:
    """``nadir_cam`` as a unit 3-vector with a positive boresight component, or None."""
    if nadir_cam is None:
        return None
    try:
        n = np.asarray(nadir_cam, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        n = np.full(1, np.nan)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
        raise GeometryError(f"nadir_cam must be a finite, non-zero 3-vector; got {nadir_cam!r}")
    n = n / np.linalg.norm(n)
    if n[2] <= 0:
        raise GeometryError("nadir_cam must point into the image hemisphere (z > 0): the camera "
                            f"must see the ground under it; got {nadir_cam!r}")
    return n


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class _Hits:
    qi: np.ndarray  # detection rows of the first member
    qj: np.ndarray
    ci: np.ndarray  # catalog rows
    cj: np.ndarray
    pos_km: np.ndarray  # (H, 3) camera position votes, MCMF km
    heading: np.ndarray | None  # (H,) rad, at the vote position (attitude unknown)


def _lookup(index: CatalogIndex, g: np.ndarray, diam: np.ndarray, conics: np.ndarray,
            use: np.ndarray, attitude: np.ndarray | None, gsd_km: float, altitude_km: float,
            cfg: IdentifyConfig, stats: dict) -> _Hits:
    """Index hits of every pair of the detections ``use`` (both orders), filtered and turned
    into pose votes."""
    empty = _Hits(*(np.empty(0, int),) * 4, np.empty((0, 3)),
                  None if attitude is not None else np.empty(0))
    if len(use) < 2:
        return empty
    a, b = np.triu_indices(len(use), 1)
    i0, j0 = use[a], use[b]
    s0 = np.linalg.norm(g[j0] - g[i0], axis=1)
    ok = (s0 >= cfg.min_separation_px * gsd_km) & (
        s0 <= index.max_separation_km * (1.0 + cfg.scale_tol))
    i0, j0, s0 = i0[ok], j0[ok], s0[ok]
    if attitude is None and len(i0):
        # The rotation-invariant lookup is far less selective: look up the most distinctive
        # pairs (fewest expected hits: large craters, short baselines) within a hit budget.
        ts = np.log1p((cfg.pair_tol_px * gsd_km + cfg.scale_tol * s0) / s0)
        fi = cfg.diameter_tol_frac + cfg.diameter_tol_px * gsd_km / diam[i0]
        fj = cfg.diameter_tol_frac + cfg.diameter_tol_px * gsd_km / diam[j0]
        e_ij = index.expected_hits(s0 * np.exp(-ts), s0 * np.exp(ts), diam[i0] / (1 + fi),
                                   diam[i0] * (1 + fi), diam[j0] / (1 + fj), diam[j0] * (1 + fj))
        e_ji = index.expected_hits(s0 * np.exp(-ts), s0 * np.exp(ts), diam[j0] / (1 + fj),
                                   diam[j0] * (1 + fj), diam[i0] / (1 + fi), diam[i0] * (1 + fi))
        e = e_ij + e_ji
        order = np.argsort(e, kind="stable")
        within = np.cumsum(e[order]) <= cfg.max_expected_hits_unknown_attitude
        within[: min(len(order), int(cfg.min_pairs_unknown_attitude))] = True
        pick = np.sort(order[within])
        stats["expected_hits"] = float(e[pick].sum())
        i0, j0, s0 = i0[pick], j0[pick], s0[pick]
    qi = np.concatenate([i0, j0])
    qj = np.concatenate([j0, i0])
    s = np.concatenate([s0, s0])
    stats["pairs_looked_up"] = len(qi)
    if len(qi) == 0:
        return empty
    tol_s = cfg.pair_tol_px * gsd_km + cfg.scale_tol * s
    if attitude is not None:
        base = (g[qj] - g[qi]) @ attitude  # camera -> MCMF (row vectors: v @ R = R^T v)
        lists = index.baseline_tree.query_ball_point(base, tol_s, return_sorted=False)
    else:
        tau_s = np.log1p(tol_s / s)
        tau_i = np.log1p(cfg.diameter_tol_frac + cfg.diameter_tol_px * gsd_km / diam[qi])
        tau_j = np.log1p(cfg.diameter_tol_frac + cfg.diameter_tol_px * gsd_km / diam[qj])
        key = np.stack([np.log(s), np.log(diam[qi]), np.log(diam[qj])], axis=-1) / SHAPE_SCALE
        # The ellipsoid through the tolerance box's face centres (radius: the largest of the
        # three scaled tolerances); hits are then checked against the box itself.
        rad = np.maximum.reduce([tau_s / SHAPE_SCALE[0], tau_i / SHAPE_SCALE[1],
                                 tau_j / SHAPE_SCALE[2]])
        lists = index.shape_tree.query_ball_point(key, rad, return_sorted=False)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    stats["raw_hits"] = int(counts.sum())
    if counts.sum() == 0:
        return empty
    hq = np.repeat(np.arange(len(qi)), counts)
    hp = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64,
                     count=int(counts.sum()))
    cat = index.catalog
    ci = index.pairs[hp, 0].astype(int)
    cj = index.pairs[hp, 1].astype(int)
    dq_i, dq_j = diam[qi[hq]], diam[qj[hq]]
    dc_i, dc_j = cat.diameter_km[ci], cat.diameter_km[cj]
    slack = cfg.diameter_tol_px * gsd_km
    keep = (np.abs(dq_i - dc_i) <= cfg.diameter_tol_frac * dc_i + slack) & (
        np.abs(dq_j - dc_j) <= cfg.diameter_tol_frac * dc_j + slack)
    if attitude is None:
        keep &= np.abs(np.log(s[hq]) - np.log(index.separation_km[hp])) <= np.log1p(
            tol_s[hq] / s[hq])
    stats["hits_after_diameters"] = int(keep.sum())
    hq, hp, ci, cj = hq[keep], hp[keep], ci[keep], cj[keep]
    if attitude is None and len(hq):
        inv_d = pair_invariants(conics[qi], conics[qj])[hq]
        inv_c = index.invariants[hp]
        agree = np.all(np.abs(inv_d - inv_c) <= cfg.invariant_tol * (np.abs(inv_c) + 2.0),
                       axis=1)
        stats["hits_after_invariants"] = int(agree.sum())
        hq, hp, ci, cj = hq[agree], hp[agree], ci[agree], cj[agree]
    if len(hq) == 0:
        return empty
    pos = index.positions_km
    c_i, c_j = pos[ci], pos[cj]
    gi, gj = g[qi[hq]], g[qj[hq]]
    k = np.clip(index.separation_km[hp] / s[hq], 1.0 - cfg.scale_tol, 1.0 + cfg.scale_tol)
    if attitude is not None:
        p = 0.5 * ((c_i - k[:, None] * (gi @ attitude)) + (c_j - k[:, None] * (gj @ attitude)))
        # A camera at the wrong altitude (or below the ground) is impossible: with the attitude
        # known, a hit far from where the boresight meets the surface puts it there.
        alt_km = np.linalg.norm(p, axis=1) - moon.RADIUS_M / 1e3
        h_given = altitude_km
        ok_alt = np.abs(alt_km - h_given) <= cfg.scale_tol * h_given + _RELIEF_KM
        stats["hits_at_altitude"] = int(ok_alt.sum())
        return _Hits(qi[hq][ok_alt], qj[hq][ok_alt], ci[ok_alt], cj[ok_alt], p[ok_alt], None)
    # Unknown rotation about the boresight: a 2-D similarity on the tangent plane at c_I.
    up = c_i / np.linalg.norm(c_i, axis=1, keepdims=True)
    east, north = moon.tangent_axes(up)
    bc = c_j - c_i
    bc_e, bc_n = np.einsum("ij,ij->i", bc, east), np.einsum("ij,ij->i", bc, north)
    # camera (x, y) -> ground (e, n) = Rot(psi) (x, -y) (image y is down, z towards the Moon)
    vi = np.stack([gi[:, 0], -gi[:, 1]], axis=-1)
    vj = np.stack([gj[:, 0], -gj[:, 1]], axis=-1)
    dv = vj - vi
    psi = np.arctan2(bc_n, bc_e) - np.arctan2(dv[:, 1], dv[:, 0])
    cs, sn = np.cos(psi), np.sin(psi)

    def rot(v: np.ndarray) -> np.ndarray:
        return np.stack([cs * v[:, 0] - sn * v[:, 1], sn * v[:, 0] + cs * v[:, 1]], axis=-1)

    # The nadir point from each crater: offset -k Rot(psi) v (v: crater minus nadir).
    o = 0.5 * ((-k[:, None] * rot(vi)) + (np.stack([bc_e, bc_n], axis=-1)
                                          - k[:, None] * rot(vj)))
    q = c_i + o[:, :1] * east + o[:, 1:] * north
    q_up = q / np.linalg.norm(q, axis=1, keepdims=True)
    # Image x axis (heading psi at c_I), carried to the vote point by projection.
    x_dir = cs[:, None] * east + sn[:, None] * north
    e_q, n_q = moon.tangent_axes(q_up)
    heading = np.arctan2(np.einsum("ij,ij->i", x_dir, n_q), np.einsum("ij,ij->i", x_dir, e_q))
    return _Hits(qi[hq], qj[hq], ci, cj, q_up * moon.RADIUS_M / 1e3, heading)


@dataclass
class _Candidate:
    position_m: np.ndarray
    heading: float | None
    support: int


_NEIGHBOURS = np.array([(dx << 28) + (dy << 14) + dz for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                        for dz in (-1, 0, 1)], dtype=np.int64)


def _cell_keys(ijk: np.ndarray) -> np.ndarray:
    """One int64 per 3-D grid cell (14 bits per axis, offset to stay positive: cells of at
    least 500 m cover the Moon)."""
    o = ijk + (1 << 13)
    return (o[:, 0] << 28) + (o[:, 1] << 14) + o[:, 2]


def _cluster(hits: _Hits, cfg: IdentifyConfig, altitude_m: float) -> list[_Candidate]:
    """The best vote clusters as pose hypotheses (most distinct detection pairs first).

    Votes are binned in a 3-D grid of ``vote_radius_m`` cells over their ground points (and,
    without attitude, in bins of ``heading_tol_deg`` of the boresight rotation); a cell's score
    is the number of votes in it and its neighbours (26 in position, times 3 in heading); the
    best cells (at least ``distinct_m`` apart) give the hypotheses, each the median of the votes
    within ``1.5 vote_radius_m`` of the cell's vote centroid (and within ``1.5 heading_tol_deg``
    of their mean heading).
    """
    n = len(hits.qi)
    if n == 0:
        return []
    up = hits.pos_km / np.linalg.norm(hits.pos_km, axis=1, keepdims=True)
    ground = up * moon.RADIUS_M
    cell = float(cfg.vote_radius_m)
    ijk = np.floor(ground / cell).astype(np.int64)
    nbins = 1
    if hits.heading is not None:
        # Without attitude the votes are binned in heading too (bins of heading_tol_deg,
        # packed into the third axis: 3-D position cells x heading bins).
        nbins = max(int(round(360.0 / cfg.heading_tol_deg)), 1)
        hb = np.floor((hits.heading + np.pi) / (2 * np.pi) * nbins).astype(np.int64) % nbins
    keys = _cell_keys(ijk)
    if nbins > 1:
        keys = keys * nbins + hb
    uniq, cnt = np.unique(keys, return_counts=True)
    top = np.argsort(-cnt, kind="stable")[: 8 * int(cfg.max_hypotheses) + 16]
    nb = uniq[top][:, None] + _NEIGHBOURS[None, :]
    if nbins > 1:  # the 27 position neighbours times 3 heading bins (which wrap around)
        base = (uniq[top] // nbins)[:, None]
        hbin = (uniq[top] % nbins)[:, None] + np.tile(np.array([-1, 0, 1]), len(_NEIGHBOURS))[
            None, :]
        nb = (base + np.repeat(_NEIGHBOURS, 3)[None, :]) * nbins + hbin % nbins
    pos = np.searchsorted(uniq, nb)
    pos_c = np.minimum(pos, len(uniq) - 1)
    found = uniq[pos_c] == nb
    score = np.where(found, cnt[pos_c], 0).sum(axis=1)
    order = np.argsort(-score, kind="stable")
    pair_id = np.minimum(hits.qi, hits.qj) * 100_003 + np.maximum(hits.qi, hits.qj)
    tol_h = math.radians(cfg.heading_tol_deg)
    chosen: list[np.ndarray] = []
    out: list[_Candidate] = []
    for t in order:
        if score[t] < cfg.min_support or len(out) >= cfg.max_hypotheses:
            break
        cells = nb[t][found[t]]
        members = np.flatnonzero(np.isin(keys, cells))
        centre = ground[members].mean(axis=0)
        if any(np.linalg.norm(centre - c) < cfg.distinct_m for c in chosen):
            continue
        chosen.append(centre)
        members = members[np.linalg.norm(ground[members] - centre, axis=1)
                          <= 1.5 * cfg.vote_radius_m]
        heading = None
        if hits.heading is not None and len(members):
            hm = hits.heading[members]
            mode = float(np.arctan2(np.sin(hm).mean(), np.cos(hm).mean()))
            d = _wrap(hm - mode)
            keep = np.abs(d) <= 1.5 * tol_h
            members = members[keep]
            heading = float(mode + np.arctan2(np.mean(np.sin(d[keep])), np.mean(np.cos(d[keep]))))
        support = len(np.unique(pair_id[members]))
        if support < cfg.min_support:
            continue
        if hits.heading is None:
            p = np.median(hits.pos_km[members], axis=0) * 1e3
        else:
            u = np.median(up[members], axis=0)
            p = u / np.linalg.norm(u) * (moon.RADIUS_M + altitude_m)
        out.append(_Candidate(p, heading, support))
    out.sort(key=lambda c: -c.support)
    return out


@dataclass
class _Verified:
    n: int
    det_idx: np.ndarray
    cat_rows: np.ndarray
    position_m: np.ndarray
    attitude: np.ndarray
    cov: np.ndarray | None
    rms_px: float | None
    n_prominent: int = 0
    n_prominent_matched: int = 0
    chance_expected: float = 0.0


def _associate(det: np.ndarray, det_r: np.ndarray, pred: np.ndarray, gate_px: float,
               gate_frac: float, radius_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one assignment of detections to predicted rims inside the gates."""
    if len(det) == 0 or len(pred) == 0:
        return np.empty(0, int), np.empty(0, int)
    pr = np.sqrt(pred[:, 2] * pred[:, 3])
    d = np.hypot(det[:, None, 0] - pred[None, :, 0], det[:, None, 1] - pred[None, :, 1])
    gate = np.maximum(gate_px, gate_frac * pr)[None, :]
    ok = (d <= gate) & (np.abs(np.log(det_r[:, None] / pr[None, :])) <= np.log1p(radius_tol))
    if not np.any(ok):
        return np.empty(0, int), np.empty(0, int)
    rows = np.flatnonzero(ok.any(axis=1))
    cols = np.flatnonzero(ok.any(axis=0))
    cost = np.where(ok[np.ix_(rows, cols)], d[np.ix_(rows, cols)] / gate[0, cols], _BIG)
    r, c = linear_sum_assignment(cost)
    keep = cost[r, c] < _BIG
    return rows[r[keep]], cols[c[keep]]


class _LightPose:
    """Position and attitude without :class:`~lunanet.camera.Pose`'s checks (inner loops)."""

    __slots__ = ("R", "position")

    def __init__(self, position: np.ndarray, rot: np.ndarray) -> None:
        self.position = position
        self.R = rot

    @property
    def altitude_m(self) -> float:
        return float(np.linalg.norm(self.position) - moon.RADIUS_M)

    @property
    def boresight(self) -> np.ndarray:
        return self.R[2]


def _verify(cand: _Candidate, det: np.ndarray, det_r: np.ndarray, camera: Camera,
            catalog: CraterCatalog, attitude: np.ndarray | None, altitude_m: float,
            prior: tuple[np.ndarray, np.ndarray] | None, cfg: IdentifyConfig) -> _Verified | None:
    """Reproject the catalog from a hypothesis, assign, refine; the final support.

    Gauss-Newton on the camera position (and, without attitude, the rotation about the
    boresight of a nadir camera): residuals are detected minus predicted ellipse centres (px),
    the position Jacobian that of the projected rim centres, ``-(f / z) (R_0 - (x / z) R_2)``
    (the nadir frame's own turn with position, 0.1 px/km at 100 km, is left out), the heading
    column by a finite difference; a weak prior holds the given altitude.
    """
    fixed = attitude is not None
    x = np.concatenate([cand.position_m, [] if fixed else [cand.heading]]).astype(float)
    centers, radii = catalog.positions_m, catalog.radii_m
    min_d = 2.0 * cfg.min_radius_px / (1.0 + cfg.radius_tol)
    prior_w = None
    if prior is not None:
        prior_w = np.linalg.cholesky(np.linalg.inv(prior[1])).T  # W^T W = cov^-1
    r_nominal = moon.RADIUS_M + altitude_m
    f = camera.focal_px

    def pose_of(xv: np.ndarray) -> _LightPose | None:
        p = xv[:3]
        if not np.all(np.isfinite(xv)) or np.linalg.norm(p) <= moon.RADIUS_M + 500.0:
            return None
        rot = attitude if fixed else nadir_heading_attitude(p, float(xv[3]))
        return _LightPose(p, rot)

    def centres(pose: _LightPose, rows: np.ndarray) -> np.ndarray:
        return project_craters(camera, pose, centers[rows], radii[rows])[:, :2]

    def system(xv: np.ndarray, di: np.ndarray, rows: np.ndarray, sigma: float
               ) -> tuple[np.ndarray, np.ndarray] | None:
        pose = pose_of(xv)
        if pose is None:
            return None
        pred = centres(pose, rows)
        m = len(di)
        res = ((det[di, :2] - pred) / sigma).reshape(-1)
        if not np.all(np.isfinite(res)):
            return None
        pc = (centers[rows] - xv[:3]) @ pose.R.T
        z = pc[:, 2:3]
        r0, r1, r2 = pose.R
        jx = (f / z) * (r0[None, :] - (pc[:, :1] / z) * r2[None, :])
        jy = (f / z) * (r1[None, :] - (pc[:, 1:2] / z) * r2[None, :])
        jac = np.zeros((2 * m, len(xv)))
        jac[0::2, :3] = jx / sigma
        jac[1::2, :3] = jy / sigma
        if not fixed:
            xp = xv.copy()
            xp[3] += 1e-5
            pp = pose_of(xp)
            if pp is None:
                return None
            jac[:, 3] = -((centres(pp, rows) - pred) / sigma).reshape(-1) / 1e-5
        rn = float(np.linalg.norm(xv[:3]))
        rows_extra = [np.concatenate([xv[:3] / rn / cfg.altitude_sigma_m,
                                      np.zeros(len(xv) - 3)])]
        res_extra = [(rn - r_nominal) / cfg.altitude_sigma_m]
        if prior_w is not None:
            rows_extra.extend(np.concatenate([prior_w, np.zeros((3, len(xv) - 3))], axis=1))
            res_extra.extend(prior_w @ (xv[:3] - prior[0]))
        return (np.concatenate([res, res_extra]),
                np.concatenate([jac, np.asarray(rows_extra)], axis=0))

    gates = [cfg.gate_wide_px, 0.5 * (cfg.gate_wide_px + cfg.gate_px), cfg.gate_px, cfg.gate_px]
    di = rows = np.empty(0, int)
    for stage, gate in enumerate(gates):
        pose = pose_of(x)
        if pose is None:
            return None
        idx, ell = visible_craters(catalog, camera, pose, min_diameter_px=min_d,
                                   margin_px=gate)
        frac = cfg.gate_frac if stage >= 2 else max(cfg.gate_frac, 0.5)
        a, b = _associate(det, det_r, ell, gate, frac, cfg.radius_tol)
        di, rows = a, idx[b]
        if len(di) < 3:
            return _Verified(len(di), di, rows, x[:3].copy(), pose.R.copy(), None, None)
        if stage == len(gates) - 1:
            break
        for _ in range(3):
            sysm = system(x, di, rows, 1.0)
            if sysm is None:
                return None
            r0, jac = sysm
            # jac = d(residual)/dx: the Gauss-Newton step solves jac dx = -residual
            step, *_ = np.linalg.lstsq(jac, -r0, rcond=None)
            x = x + step
            if np.linalg.norm(step[:3]) < 1.0:
                break
    # Prominent predicted rims (negative evidence for a multi-frame confirmation).
    pr = np.sqrt(ell[:, 2] * ell[:, 3])
    big = (pr >= cfg.prominent_radius_px) & (ell[:, 0] - pr >= 0) & (ell[:, 1] - pr >= 0) & (
        ell[:, 0] + pr <= camera.width - 1) & (ell[:, 1] + pr <= camera.height - 1)
    n_big = int(big.sum())
    n_big_matched = int(big[b].sum())
    lam = _chance_agreements(det_r, pr, camera, cfg)
    pose = pose_of(x)
    if pose is None:
        return None
    res = det[di, :2] - centres(pose, rows)
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    sysm = system(x, di, rows, max(cfg.pixel_sigma_px, rms))
    cov = None
    if sysm is not None:
        try:
            cov_full = np.linalg.inv(sysm[1].T @ sysm[1])
            cov = 0.5 * (cov_full[:3, :3] + cov_full[:3, :3].T)
        except np.linalg.LinAlgError:
            cov = None
    return _Verified(len(di), di, rows, x[:3].copy(), np.array(pose.R), cov, rms, n_big,
                     n_big_matched, lam)


def _chance_agreements(det_r: np.ndarray, pred_r: np.ndarray, camera: Camera,
                       cfg: IdentifyConfig) -> float:
    """Expected number of detections that agree with the predicted rims by chance.

    A detection placed at random in the image (uniform density ``1 / (W H)``) falls inside the
    final gate of predicted rim ``j`` (radius ``g_j = max(gate_px, gate_frac r_j)``, px) with
    probability ``pi g_j^2 / (W H)``, and counts only if its radius is within ``radius_tol``
    of ``r_j``; summed over the rims and the detections of matching radius,
    ``lambda = sum_j pi g_j^2 / (W H) * #{i : |ln(r_i / r_j)| <= ln(1 + radius_tol)}``. The
    number of chance agreements of a wrong pose is then about Poisson(``lambda``) (clutter:
    many uncatalogued craters and many predicted rims give many chance agreements).

    Parameters
    ----------
    det_r : numpy.ndarray, shape (N,)
        Radii of the usable detections, px.
    pred_r : numpy.ndarray, shape (M,)
        Radii of the catalog rims predicted in view at the pose, px.
    camera : Camera
    cfg : IdentifyConfig

    Returns
    -------
    float
        ``lambda`` (detections).
    """
    if len(det_r) == 0 or len(pred_r) == 0:
        return 0.0
    gate = np.maximum(cfg.gate_px, cfg.gate_frac * pred_r)
    area = np.pi * gate**2 / float(camera.width * camera.height)
    ok = np.abs(np.log(det_r[:, None] / pred_r[None, :])) <= np.log1p(cfg.radius_tol)
    return float(np.sum(area * ok.sum(axis=0)))


def clutter_extra(n_usable: int, cfg: IdentifyConfig) -> int:
    """Agreeing detections needed on top of ``min_verified`` for ``n_usable`` usable
    detections (:attr:`IdentifyConfig.clutter_step_detections`).

    Parameters
    ----------
    n_usable : int
        Usable detections of the frame.
    cfg : IdentifyConfig

    Returns
    -------
    int
        ``max(0, (n_usable - clutter_free_detections) // clutter_step_detections)``; 0 when
        the step is 0.
    """
    step = int(cfg.clutter_step_detections)
    if step <= 0:
        return 0
    return max(0, (int(n_usable) - int(cfg.clutter_free_detections)) // step)


def prominent_needed(n_prominent: int, cfg: IdentifyConfig) -> int:
    """Detected prominent rims a pose needs to be accepted
    (:attr:`IdentifyConfig.min_prominent_fraction`).

    Parameters
    ----------
    n_prominent : int
        Prominent catalog rims predicted wholly inside the image at the pose.
    cfg : IdentifyConfig

    Returns
    -------
    int
        ``max(0, ceil(fraction * n_prominent) - misses_allowed)``.
    """
    if cfg.min_prominent_fraction <= 0.0:
        return 0
    need = math.ceil(cfg.min_prominent_fraction * int(n_prominent) - 1e-9)
    return max(0, need - int(cfg.prominent_misses_allowed))


def chance_p_value(n_verified: int, chance_expected: float) -> float:
    """Probability that chance alone gives at least ``n_verified`` agreeing detections.

    ``P(X >= n)`` for ``X ~ Poisson(chance_expected)`` (:func:`_chance_agreements`).

    Parameters
    ----------
    n_verified : int
        Agreeing detections of a pose.
    chance_expected : float
        Expected chance agreements at that pose (>= 0).

    Returns
    -------
    float
        The tail probability, in [0, 1].
    """
    from scipy.stats import poisson

    if n_verified <= 0:
        return 1.0
    return float(poisson.sf(int(n_verified) - 1, max(float(chance_expected), 1e-12)))


def _refusal(reason: str, t0: float, n_det: int, det: np.ndarray, attitude_known: bool,
             stats: dict, *, n_verified: int = 0, runner_up: int = 0, n_hyp: int = 0,
             hypotheses: tuple = ()) -> Identification:
    return Identification(True, reason, np.empty(0, int), np.empty(0, int), None, None, None,
                          0.0, int(n_verified), (time.perf_counter() - t0) * 1e3,
                          int(runner_up), n_det, n_hyp, attitude_known, None, det, stats,
                          hypotheses)


def _hypotheses(results: list[_Verified], catalog: CraterCatalog, cfg: IdentifyConfig
                ) -> tuple[Hypothesis, ...]:
    """The verified poses kept for a multi-frame confirmation (best first)."""
    k = int(cfg.keep_hypotheses_min_verified)
    if k <= 0:
        return ()
    out = []
    for v in results:
        if v.n < k:
            continue
        order = np.argsort(v.det_idx, kind="stable")
        out.append(Hypothesis(v.position_m.copy(), None if v.cov is None else v.cov.copy(),
                              v.attitude.copy(), v.det_idx[order].astype(int),
                              catalog.ids[v.cat_rows[order]].astype(int), int(v.n), v.rms_px,
                              int(v.n_prominent), int(v.n_prominent_matched)))
    return tuple(out)


def identify_craters(
    detections: Any,
    camera: Camera,
    *,
    altitude_m: float,
    attitude: Any = None,
    catalog: CraterCatalog | None = None,
    index: CatalogIndex | None = None,
    prior_position_m: Any = None,
    prior_sigma_m: Any = None,
    config: IdentifyConfig | None = None,
    nadir_cam: Any = None,
) -> Identification:
    """Identify detected craters against the whole catalog, with no pose prior.

    Parameters
    ----------
    detections : list of Ellipse or array_like, shape (N, 5)
        Detected rims ``(x, y, a, b, theta)``, px and rad
        (:func:`lunanet.match.as_detection_array`).
    camera : Camera
        The camera that took the frame.
    altitude_m : float
        Approximate camera altitude above the 1737.4 km sphere, m (1 km to 2000 km); errors of
        a few km (terrain relief, altimetry) are absorbed by ``config.scale_tol``.
    attitude : array_like (3, 3) or Pose, optional
        MCMF -> camera rotation (the :class:`lunanet.camera.Pose` convention), e.g. from a star
        tracker. ``None``: the camera is taken to point at nadir with an unknown rotation about
        its boresight, which is recovered.
    catalog : CraterCatalog, optional
        Default :func:`lunanet.catalog.load_catalog`; its index is loaded or built and cached
        (:func:`lunanet.identify.load_index`). A catalog given without an index is first cut
        to the scale band of ``altitude_m`` (:func:`lunanet.identify.band_catalog`: the
        craters a frame from there can show, so that a dense map such as LU1319381 gets an
        index of a few million pairs); the identities are ids of the catalog given.
    index : CatalogIndex, optional
        A loaded index (wins over ``catalog``; both given must agree).
    prior_position_m, prior_sigma_m : optional
        A coarse position (MCMF, m) and its 1-sigma (m: a number, 3 numbers or a 3x3
        covariance in m^2): votes farther than 4 sigma plus the vote radius are ignored and the
        refinement weighs it. Both or neither.
    config : IdentifyConfig, optional
    nadir_cam : array_like, shape (3,), optional
        The local vertical (downward, unit) in the camera frame, for a camera that points off
        nadir by a known law (``[camera] off_nadir_deg``: e.g. ``(-sin a cos b, -sin a sin b,
        cos a)`` for :func:`lunanet.camera.oblique_attitude`): the detections are cast onto
        the sphere along it. ``None``: the boresight (a nadir camera), as before.

    Returns
    -------
    Identification
        Refused (no identities, no pose) when fewer than ``config.min_verified`` detections
        agree with the best pose, its lead over the best different pose is below
        ``config.min_margin``, or too few of the prominent catalog rims it predicts were
        detected (:func:`prominent_needed`: negative evidence).

    Raises
    ------
    GeometryError
        Malformed detections, camera, altitude, attitude or prior.
    ConfigError
        A bad config, or a catalog and index that do not belong together.
    """
    rows = None
    full = catalog
    if index is None and isinstance(catalog, CraterCatalog) and isinstance(camera, Camera):
        try:
            alt = float(altitude_m)
        except (TypeError, ValueError):
            alt = float("nan")  # refused below, with the message of _check_altitude
        catalog, rows = band_catalog(catalog, camera.focal_px, alt)
    ident = _identify_craters(detections, camera, altitude_m=altitude_m, attitude=attitude,
                              catalog=catalog, index=index, prior_position_m=prior_position_m,
                              prior_sigma_m=prior_sigma_m, config=config, nadir_cam=nadir_cam)
    if rows is None:
        return ident
    # The band's ids are its rows: name the craters by the full catalog's ids.
    ids = full.ids[rows]
    hyps = tuple(replace(h, catalog_ids=ids[np.asarray(h.catalog_ids, dtype=int)])
                 for h in ident.hypotheses)
    return replace(ident, catalog_ids=ids[np.asarray(ident.catalog_ids, dtype=int)],
                   hypotheses=hyps, stats={**ident.stats, "band_craters": int(len(rows))})


def _identify_craters(
    detections: Any,
    camera: Camera,
    *,
    altitude_m: float,
    attitude: Any = None,
    catalog: CraterCatalog | None = None,
    index: CatalogIndex | None = None,
    prior_position_m: Any = None,
    prior_sigma_m: Any = None,
    config: IdentifyConfig | None = None,
    nadir_cam: Any = None,
) -> Identification:
    """:func:`identify_craters` on the given catalog or index as they are."""
    t0 = time.perf_counter()
    cfg = config if config is not None else IdentifyConfig()
    if not isinstance(cfg, IdentifyConfig):
        raise ConfigError(f"config must be an IdentifyConfig; got {type(cfg).__name__}")
    det = as_detection_array(detections)
    if not isinstance(camera, Camera):
        raise GeometryError(f"camera must be a lunanet.camera.Camera; got {type(camera).__name__}")
    h = _check_altitude(altitude_m)
    rot = _check_attitude(attitude)
    prior = _check_prior(prior_position_m, prior_sigma_m)
    index = _resolve_index(catalog, index)
    cat = index.catalog
    n_det = len(det)
    known = rot is not None
    min_ok = int(cfg.min_verified if known else cfg.min_verified_unknown_attitude)
    stats: dict[str, Any] = {}
    if n_det == 0:
        return _refusal("no detections", t0, n_det, det, known, stats)
    # a >= b > 0 is checked by as_detection_array; swap if a caller gave b > a.
    semi = np.maximum(det[:, 2], det[:, 3])
    radius = np.sqrt(det[:, 2] * det[:, 3])
    inside = ((det[:, 0] >= -0.5) & (det[:, 0] <= camera.width - 0.5)
              & (det[:, 1] >= -0.5) & (det[:, 1] <= camera.height - 0.5))
    usable = inside & (radius >= cfg.min_radius_px)
    down = _check_nadir_cam(nadir_cam)
    g, hit = _backproject(camera, det[:, :2], h, down)
    usable &= hit
    n_use = int(usable.sum())
    stats["usable_detections"] = n_use
    too_few = ""
    if n_use < min_ok:
        too_few = f"only {n_use} usable detections (need {min_ok})"
        # Kept hypotheses (multi-frame confirmation) may have fewer agreeing detections: look
        # for them, but refuse with the same reason whatever they show.
        if not 0 < cfg.keep_hypotheses_min_verified <= n_use:
            return _refusal(too_few, t0, n_det, det, known, stats)
    f = camera.focal_px
    diam = 2.0 * semi * np.linalg.norm(g, axis=1) / f  # km
    gsd_km = h / f / 1e3
    cand_rows = np.flatnonzero(usable)
    use = cand_rows[np.argsort(-radius[cand_rows], kind="stable")][: int(cfg.max_detections)]
    conics = None
    if not known:
        use = use[: int(cfg.max_detections_unknown_attitude)]
        # Image conics in normalised camera coordinates (K^T A K): well-scaled determinants.
        kmat = camera.K
        conics = np.zeros((n_det, 3, 3))
        conics[:] = np.eye(3)
        for k in use:
            conics[k] = kmat.T @ ellipse_to_conic(det[k]) @ kmat
    hits = _lookup(index, g, diam, conics, use, rot, gsd_km, h / 1e3, cfg, stats)
    if prior is not None and len(hits.qi):
        sig_h = float(np.sqrt(np.linalg.eigvalsh(prior[1]).max()))
        pu = prior[0] / np.linalg.norm(prior[0]) * moon.RADIUS_M
        vu = hits.pos_km / np.linalg.norm(hits.pos_km, axis=1, keepdims=True) * moon.RADIUS_M
        near = np.linalg.norm(vu - pu, axis=1) <= 4.0 * sig_h + cfg.vote_radius_m
        hits = _Hits(hits.qi[near], hits.qj[near], hits.ci[near], hits.cj[near],
                     hits.pos_km[near], None if hits.heading is None else hits.heading[near])
    stats["votes"] = len(hits.qi)
    cands = _cluster(hits, cfg, h)
    stats["hypotheses"] = len(cands)
    if not cands:
        return _refusal(too_few or "no consistent crater pair in the catalog index", t0,
                        n_det, det,
                        known, stats)
    det_u = det[usable]
    rows_u = np.flatnonzero(usable)
    results: list[_Verified] = []
    for c in cands:
        v = _verify(c, det_u, radius[usable], camera, cat, rot, h, prior, cfg)
        if v is not None:
            v.det_idx = rows_u[v.det_idx]
            results.append(v)
    if not results:
        return _refusal(too_few or "no hypothesis could be verified", t0, n_det, det, known,
                        stats,
                        n_hyp=len(cands))
    # A pose whose refined altitude left the given one by more than 4 sigma is not a camera
    # pose consistent with the inputs: it counts as unverified.
    for v in results:
        if abs(np.linalg.norm(v.position_m) - moon.RADIUS_M - h) > 4.0 * cfg.altitude_sigma_m:
            v.n = 0
    results.sort(key=lambda v: (-v.n, v.rms_px if v.rms_px is not None else 1e9))
    best = results[0]
    runner = 0
    bu = best.position_m / np.linalg.norm(best.position_m)
    for v in results[1:]:
        vu = v.position_m / np.linalg.norm(v.position_m)
        if np.linalg.norm(vu - bu) * moon.RADIUS_M > cfg.distinct_m:
            runner = max(runner, v.n)
    stats["verified"] = [int(v.n) for v in results]
    stats["chance_expected"] = [round(float(v.chance_expected), 4) for v in results]
    stats["prominent"] = [[int(v.n_prominent), int(v.n_prominent_matched)] for v in results]
    hyps = _hypotheses(results, cat, cfg)
    if too_few:
        return _refusal(too_few, t0, n_det, det, known, stats, hypotheses=hyps)
    need_n = min_ok + clutter_extra(n_use, cfg)
    if best.n < need_n:
        why = "" if need_n == min_ok else f": {n_use} usable detections, clutter"
        return _refusal(f"only {best.n} detections agree with the best pose (need "
                        f"{need_n}{why})", t0, n_det, det, known, stats,
                        n_verified=best.n, runner_up=runner, n_hyp=len(results),
                        hypotheses=hyps)
    if best.n - runner < cfg.min_margin:
        return _refusal(f"ambiguous: {best.n} detections agree with the best pose and {runner} "
                        f"with another more than {cfg.distinct_m / 1e3:g} km away", t0, n_det,
                        det, known, stats, n_verified=best.n, runner_up=runner,
                        n_hyp=len(results), hypotheses=hyps)
    need = prominent_needed(best.n_prominent, cfg)
    if best.n_prominent_matched < need:
        return _refusal(f"negative evidence: only {best.n_prominent_matched} of the "
                        f"{best.n_prominent} prominent catalog rims the best pose predicts were "
                        f"detected (need {need})", t0, n_det, det, known, stats,
                        n_verified=best.n, runner_up=runner, n_hyp=len(results),
                        hypotheses=hyps)
    order = np.argsort(best.det_idx, kind="stable")
    conf = confidence_from_support(best.n, runner, min_ok)
    return Identification(
        False, "", best.det_idx[order].astype(int), cat.ids[best.cat_rows[order]].astype(int),
        best.position_m, best.cov, best.attitude if not known else rot.copy(), conf, best.n,
        (time.perf_counter() - t0) * 1e3, runner, n_det, len(results), known, best.rms_px,
        det, stats, hyps,
    )
