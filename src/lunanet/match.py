"""Crater identification: detected rims matched to catalog craters around the estimated pose.

The navigator calls :func:`match_craters` once per frame with the detector's ellipses, the
catalog, the camera, the *estimated* camera pose and its position uncertainty. Four stages,
each a function of its own that :func:`match_craters` calls in turn:

1. **Prediction** (:func:`predict_craters`). The catalog craters that can be in the frame, given
   the estimated pose and its position uncertainty, are selected with the catalog's KD-tree
   (:func:`lunanet.catalog.visible_craters`) in an image grown by a margin of ``k sigma / GSD``
   pixels, and projected to their expected ellipses (exact conic projection). For each one the
   Jacobian ``J`` (px/m) of its image centre with respect to the camera position gives the
   predicted centre covariance ``J P J^T + R`` (``P`` the position covariance, ``R`` the
   detection and catalog-position noise) and the predicted diameter variance. The craters are
   where the catalog puts them (:attr:`lunanet.catalog.CraterCatalog.positions_m`): on the
   1737.4 km sphere, or, for a catalog placed on an elevation model
   (:func:`lunanet.catalog.catalog.catalog_on_dem`), each rim circle at its terrain height; over
   real terrain that moves and scales the predicted ellipses by the parallax of kilometres of
   relief (2-3 % of their size, up to a few px at 100 km).

2. **Assignment.** The paper's least-squares cost over centre position and diameter (Downes et
   al. 2020: squared centre distance plus weighted squared diameter difference), here normalised
   by the predicted uncertainties::

       J_ij = (c_i - c_j)^T S_j^-1 (c_i - c_j) + w (D_i - D_j)^2 / sigma_Dj^2

   with ``c`` image centres (px), ``D = 2 sqrt(a b)`` diameters (px), ``S_j`` the predicted
   centre covariance and ``w`` :attr:`MatchConfig.diameter_weight`. A pair with ``J_ij`` above
   :attr:`MatchConfig.gate_chi2` (a chi-square quantile, 3 degrees of freedom for ``w = 1``),
   or whose diameters alone differ by more than :attr:`MatchConfig.diameter_gate_sigma`
   sigma, is not admissible; nor are detections (and predicted craters) centred outside the
   image (:attr:`MatchConfig.ignore_outside_image`): the wide gate, ``_gate_candidates``.

   The prediction is each crater's projected conic, so in an oblique frame its ellipse is
   foreshortened as the detection's should be; the cost above compares only centres and
   mean diameters (a circle's figures), so with :attr:`MatchConfig.max_shape_difference` set
   (oblique trials) a pair is also inadmissible when the detected ellipse, seen in the axes
   where the predicted one is a circle, is not round to within it (:func:`shape_difference`:
   axis ratio and orientation of the two conics).

   A position error shifts the whole predicted pattern together, so the pairs admissible under
   the wide prior gate are first made to vote on a common shift: two candidate pairs agree when
   the difference of their offsets is explained by one camera-position error, i.e. is small
   under the covariance ``(J_k - J_l) P (J_k - J_l)^T + R_k + R_l`` (a pure translation cancels
   exactly, a scale change from an altitude error nearly). The pair with the most agreeing
   distinct detections wins; its supporters give a Kalman-style estimate of the position error
   ``dp`` and its posterior covariance ``P+`` (``_vote_shift``). Every expected crater is then
   moved by ``J dp``, its covariance shrunk to ``J P+ J^T + R``, and a global one-to-one assignment
   (:func:`scipy.optimize.linear_sum_assignment`, with a "no match" option at the gate cost for
   every detection) pairs detections with expected craters under that tight gate, so one
   expected crater never takes two detections (``_assign_pairs``).

3. **Outlier rejection.** The assigned pairs (expected centre -> detected centre) are checked
   with affine RANSAC (:func:`ransac_affine`, seeded; the linear part of a hypothesis must stay
   within the distortion a position error of the stated uncertainty can cause); only inliers
   are accepted (``_verify_ransac``). Frames with fewer than
   :attr:`MatchConfig.min_ransac_pairs` assigned pairs, or whose RANSAC finds fewer than
   :attr:`MatchConfig.min_inliers` inliers, use the fallback rule (``_fallback_rule``):

   * *cluster* -- at least two assigned pairs that voted for the same shift (an unambiguous
     vote: no disjoint shift with as many votes) are accepted if each lies within the tight
     gate after the shift is removed;
   * *single* -- otherwise one pair is accepted only when ``allow_single`` is set, it is the
     frame's only assigned pair and the only admissible candidate of its detection *and* of
     its expected crater under the wide gate, its prior cost is below
     :attr:`MatchConfig.single_gate_chi2`, and the pose is known well enough that the
     predicted centre's 1-sigma from the position uncertainty is at most
     :attr:`MatchConfig.single_max_sigma_px` (a lone pair cannot be cross-checked);
   * anything else: no match in this frame.

   Every pair so accepted then passes a consistency test (``_check_consistency``): its
   centre distance to the shift-corrected prediction under ``J P+ J^T + R`` plus its squared
   size z-score, the size measured against the frame's median diameter ratio, must stay below
   a chi-square (3 dof) quantile (:attr:`MatchConfig.accept_chi2`, 99 % by default; the wide
   gate is the 99.9 % one and RANSAC's inlier threshold bounds the centre alone), and its
   detected diameter must be at least :attr:`MatchConfig.min_size_ratio` (0.78) of the
   catalog's. The right crater found with a rim 25-35 % too small (an inner edge or partial
   arc), or 15-20 % too large with its centre a fifth of the radius off (a merged rim),
   passed the earlier stages: those were all of LunaNet's false matches in the closed loop
   (issue 15, ``benchmarks/bench_false_matches.py``, 24 training-region trajectories of the
   synthetic world: 3.9 % of the fused matches before, 0.37 % after, for 3.7 % fewer correct
   ones and a final position error 20 +- 11 m lower; trinary 0.34 % and 0.03 %, 1.2 % fewer).

4. **Result.** :class:`Match` records (``_match_records``) and per-frame statistics in
   :class:`MatchResult`.

The noise model (:attr:`MatchConfig.detection_sigma_px`, :attr:`MatchConfig.diameter_sigma_frac`)
should fit the detector; :func:`lunanet.sim.evaluate_matcher.calibrate_match_config` measures
it on training-region frames. The catalog term is one constant
(:attr:`MatchConfig.catalog_sigma_m`) or, with ``match_craters(..., catalog_sigma_m=...)``, one
horizontal sigma per catalog crater (the navigator's landmark error model,
:class:`lunanet.nav.noise.CatalogErrorModel`: over real terrain it grows with the crater, to
kilometres for the largest), projected at each crater's range; RANSAC then also gives each pair
an inlier threshold of its own noise. Cost: one KD-tree cone query and ``O(N M)`` costs for ``N``
detections and ``M`` predicted craters, ``O(K^2)`` for the vote over ``K`` candidate pairs,
one ``linear_sum_assignment`` and at most ``ransac_max_trials`` vectorised affine hypotheses;
about 1-3 ms per 256 px frame (``benchmarks/bench_match.py``).

References
----------
Downes, L. M., Steiner, T. J., How, J. P. (2020), "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", American Control Conference
(arXiv:2007.07702); and "Deep learning crater detection for lunar terrain relative
navigation", AIAA SciTech 2020: detections matched to catalog craters in the estimated image
footprint by a least-squares cost on position and diameter, with affine RANSAC outlier
rejection.
Fischler, M. A., Bolles, R. C. (1981), "Random sample consensus", Commun. ACM 24(6).
Kuhn, H. W. (1955), "The Hungarian method for the assignment problem"; solved here by scipy's
``linear_sum_assignment`` (Crouse 2016).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields, replace
from itertools import combinations
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from lunanet.camera import Camera, Ellipse, Pose
from lunanet.catalog import CraterCatalog, visible_craters
from lunanet.errors import ConfigError, GeometryError

__all__ = [
    "Match",
    "MatchConfig",
    "MatchResult",
    "as_detection_array",
    "match_craters",
    "position_covariance",
    "predict_craters",
    "ransac_affine",
    "shape_difference",
]

_BIG = 1e12


@dataclass(frozen=True)
class MatchConfig:
    """Tuning of :func:`match_craters`. Pixels are image pixels; sigmas are 1-sigma values.

    Attributes
    ----------
    detection_sigma_px : float
        Centre error of a detection, per image axis (px).
    diameter_sigma_frac : float
        Relative 1-sigma error of a detected diameter against the catalog diameter (catalog
        diameters carry ~5 %, a detector a few % more).
    diameter_sigma_px : float
        Absolute floor of the diameter error (px), for small craters.
    catalog_sigma_m : float
        Horizontal position error of catalog craters (m), projected at each crater's range.
    diameter_weight : float
        ``w`` in the cost ``J = |dc|^2_S + w dD^2 / sigma_D^2`` (dimensionless).
    gate_chi2 : float
        Gate on ``J``: pairs above it are not admissible. 16.27 is the 99.9 % quantile of a
        chi-square with 3 degrees of freedom.
    vote_chi2 : float
        Agreement threshold of two candidate pairs in the shift vote, and of a pair with the
        fitted shift (2 degrees of freedom; 13.8 is the 99.9 % quantile).
    single_gate_chi2 : float
        Prior cost below which a lone, unambiguous pair is accepted by the fallback (3 dof).
    single_max_sigma_px : float
        The fallback accepts a lone pair only when the position uncertainty moves the
        predicted centre by at most this 1-sigma (px, RMS per axis): a lone pair cannot be
        checked against others, so only a well-known pose may vouch for it.
    diameter_gate_sigma : float
        A pair whose diameters differ by more than this many sigma is not admissible, however
        well the centres agree (the summed cost alone would let a perfect centre excuse a
        rim of half the size).
    margin_sigma : float
        ``k`` in the prediction margin ``k sigma / GSD`` (px) around the image.
    edge_margin_px : float
        Constant margin (px) added to it: craters whose centre lies just outside the image.
    min_diameter_px : float
        Smallest expected diameter ``2a`` (px) predicted.
    min_ransac_pairs : int
        Assigned pairs needed for the affine RANSAC; fewer uses the fallback rule.
    min_inliers : int
        RANSAC inliers needed to accept its consensus set.
    ransac_threshold_sigma : float
        RANSAC inlier threshold on the centre residual, in units of the detection and catalog
        noise ``sqrt(detection_sigma_px^2 + catalog_px^2)`` (its median over the frame's
        predicted craters, floor 1.5 px; with per-crater catalog sigmas, a pair whose own
        noise is larger gets its own, larger threshold).
    ransac_max_trials : int
        Hypotheses drawn at most; when there are fewer triples, all are tried.
    max_affine_distortion : float
        Largest element of ``|A - I|`` (A the affine's linear part) beyond the distortion the
        position uncertainty explains (3 sigma of the scale change).
    allow_single : bool
        Whether the fallback may accept a frame's lone pair (see the module notes).
    ignore_outside_image : bool
        Leave detections whose centre lies outside the image (``[-0.5, W - 0.5]`` by
        ``[-0.5, H - 0.5]`` px), and catalog craters whose shift-corrected predicted centre
        does, unmatched: their rims are cut by the frame edge, so their ellipse fits are
        biased, and whether they are in the frame at all is uncertain.
    max_candidates : int
        Cap on the wide-gate candidate pairs kept for the vote (lowest cost first).
    accept_chi2 : float
        Consistency test of every accepted pair (:func:`_check_consistency`, after RANSAC or
        the fallback): its centre Mahalanobis distance to the shift-corrected prediction
        (2 dof) plus the squared size z-score, the size error measured from the frame's own
        median diameter ratio (the detector's common size bias and the altitude scale
        removed), must stay below this chi-square (3 dof) quantile; pairs above it are
        dropped. 0: off. Drops the right crater found with a rim of the wrong size or a
        displaced centre (a partial, merged or inner rim), which the wide gate admits. Default
        11.34, the 99 % quantile, chosen on 24 training-region trajectories of the synthetic
        world (``python -m benchmarks.bench_false_matches --trajectories 24 --detectors
        lunanet,trinary --match accept_chi2=X``): 9.35 (97.5 %) / 10.0 / 11.34 / 12.84 (99.5 %)
        / 16.27 (99.9 %) / off gave LunaNet false-match rates 0.25 / 0.28 / 0.41 / 0.51 / 0.60 /
        0.60 % (with ``min_size_ratio`` 0.78) and trinary 0.07 / 0.09 / 0.11 / 0.12 / 0.29 /
        0.30 %, but below 11.34 the trinary's final error rose from 149-156 m to 192 m (it drops
        its heavy-tailed but correct centres).
    min_size_ratio : float
        Part of the same test, one-sided: a pair whose detected diameter is below this fraction
        of the (shift-corrected) predicted catalog diameter is dropped: a rim that much
        smaller than the catalog's is an inner edge, a floor or a partial arc, whose centre is
        off too (LunaNet's correct rims are ~6 % smaller than the catalog's on median, 1 % of
        them below 0.78, and their error tail is on the small side, which the Gaussian test
        above does not bound; 0.78 chosen on training-region trajectories). In [0, 1); 0: off.
    max_shape_difference : float
        Shape gate of the wide gate (:func:`shape_difference`): a pair whose detected ellipse,
        seen in the axes where the predicted (projected) ellipse is a circle, has axes
        differing by more than this fraction is not admissible. It compares the projected
        conic's shape (axis ratio and orientation), which the centre-and-diameter cost does not
        see: in an oblique frame every rim is foreshortened along the tilt, and a round false
        rim is no crater's image there. In [0, 1); 0 (default): off, the nadir matcher as it was.
        Oblique trials turn it on (:data:`lunanet.sim.trial.OBLIQUE_SHAPE_DIFFERENCE`).
    """

    detection_sigma_px: float = 1.0
    diameter_sigma_frac: float = 0.10
    diameter_sigma_px: float = 1.0
    catalog_sigma_m: float = 100.0
    diameter_weight: float = 1.0
    gate_chi2: float = 16.27
    vote_chi2: float = 13.82
    single_gate_chi2: float = 11.34
    single_max_sigma_px: float = 2.0
    diameter_gate_sigma: float = 3.0
    margin_sigma: float = 3.0
    edge_margin_px: float = 2.0
    min_diameter_px: float = 4.0
    min_ransac_pairs: int = 4
    min_inliers: int = 3
    ransac_threshold_sigma: float = 3.0
    ransac_max_trials: int = 200
    max_affine_distortion: float = 0.03
    allow_single: bool = True
    ignore_outside_image: bool = True
    max_candidates: int = 300
    accept_chi2: float = 11.34
    min_size_ratio: float = 0.78
    max_shape_difference: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, bool | np.bool_):
                    raise ConfigError(f"MatchConfig.{f.name} must be true or false; got {v!r}")
                continue
            if isinstance(v, bool) or not np.isfinite(v):
                raise ConfigError(f"MatchConfig.{f.name} must be a finite number; got {v!r}")
        positive = (
            "detection_sigma_px", "diameter_sigma_frac", "diameter_sigma_px", "diameter_weight",
            "gate_chi2", "vote_chi2", "single_gate_chi2", "ransac_threshold_sigma",
            "single_max_sigma_px", "diameter_gate_sigma",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"MatchConfig.{name} must be > 0; got {getattr(self, name)}")
        for name in ("catalog_sigma_m", "margin_sigma", "edge_margin_px", "min_diameter_px",
                     "max_affine_distortion", "accept_chi2"):
            if getattr(self, name) < 0:
                raise ConfigError(f"MatchConfig.{name} must be >= 0; got {getattr(self, name)}")
        if not 0.0 <= self.max_shape_difference < 1.0:
            raise ConfigError(f"MatchConfig.max_shape_difference must be in [0, 1) (0: off); "
                              f"got {self.max_shape_difference}")
        if not 0.0 <= self.min_size_ratio < 1.0:
            raise ConfigError(f"MatchConfig.min_size_ratio must be in [0, 1) (0: off); got "
                              f"{self.min_size_ratio}")
        for name, lo in (("min_ransac_pairs", 3), ("min_inliers", 3), ("ransac_max_trials", 1),
                         ("max_candidates", 1)):
            v = getattr(self, name)
            if int(v) != v or v < lo:
                raise ConfigError(f"MatchConfig.{name} must be a whole number >= {lo}; got {v}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MatchConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"unknown MatchConfig keys {unknown}; accepted: {sorted(names)}")
        return cls(**values)


@dataclass(frozen=True)
class Match:
    """One identified crater: a detection paired with a catalog crater.

    Attributes
    ----------
    detection_index : int
        Row of the detection in the input.
    detection : Ellipse
        The detected rim (px).
    catalog_id : int
        ``CraterCatalog.ids`` of the catalog crater.
    expected : Ellipse
        The catalog crater's rim projected with the *estimated* pose (px), before any shift
        correction: ``detection - expected`` is the innovation the navigator sees.
    residual_px : float
        Distance (px) from the detected centre to the expected centre after the frame's fitted
        correction (affine from RANSAC, or the voted position shift in the fallback).
    cost : float
        The assignment cost ``J`` of the pair under the tight gate (dimensionless).
    catalog_index : int
        Row of the crater in the ``catalog`` passed in.
    """

    detection_index: int
    detection: Ellipse
    catalog_id: int
    expected: Ellipse
    residual_px: float
    cost: float
    catalog_index: int

    @property
    def offset_px(self) -> np.ndarray:
        """Detected minus expected centre (px), shape (2,)."""
        return np.array([self.detection.x - self.expected.x, self.detection.y - self.expected.y])


@dataclass(frozen=True, eq=False)
class MatchResult:
    """The matches of one frame and its statistics.

    Attributes
    ----------
    matches : tuple of Match
        Accepted matches, in detection order.
    n_detections, n_expected : int
        Detections given; catalog craters predicted in the (grown) image.
    n_candidates : int
        Detection-crater pairs admissible under the wide (prior) gate.
    n_assigned : int
        Pairs of the one-to-one assignment under the tight gate.
    n_inliers : int
        RANSAC inliers (0 when RANSAC did not run).
    vote_support : int
        Distinct detections that voted for the winning shift.
    vote_ambiguous : bool
        Whether a disjoint shift had as many votes (the shift was then not used).
    fallback_used : bool
        Whether the fallback rule decided the frame (too few pairs for RANSAC).
    method : str
        ``"ransac"``, ``"cluster"``, ``"single"`` or ``"none"``.
    position_shift_m : numpy.ndarray, shape (3,)
        Camera-position correction (MCMF, m) from the voted shift (zero when none).
    affine : numpy.ndarray or None, shape (2, 3)
        RANSAC affine ``[A | t]`` mapping expected to detected centres (px), when fitted.
    expected_index : numpy.ndarray of int
        Catalog rows of the predicted craters.
    expected_ellipses : numpy.ndarray, shape (n_expected, 5)
        Their predicted ellipses (px).
    margin_px : float
        Margin (px) the prediction grew the image by.
    elapsed_ms : float
        Wall time of the call (ms), catalog query included.
    n_inconsistent : int
        Pairs that RANSAC or the fallback accepted and the consistency test
        (:attr:`MatchConfig.accept_chi2`) then dropped.
    """

    matches: tuple[Match, ...]
    n_detections: int
    n_expected: int
    n_candidates: int
    n_assigned: int
    n_inliers: int
    vote_support: int
    vote_ambiguous: bool
    fallback_used: bool
    method: str
    position_shift_m: np.ndarray = field(repr=False)
    affine: np.ndarray | None = field(repr=False)
    expected_index: np.ndarray = field(repr=False)
    expected_ellipses: np.ndarray = field(repr=False)
    margin_px: float = 0.0
    elapsed_ms: float = 0.0
    n_inconsistent: int = 0

    @property
    def n_matches(self) -> int:
        return len(self.matches)

    @property
    def catalog_ids(self) -> np.ndarray:
        """Catalog ids of the accepted matches, shape (n_matches,)."""
        return np.array([m.catalog_id for m in self.matches], dtype=int)

    @property
    def detection_indices(self) -> np.ndarray:
        return np.array([m.detection_index for m in self.matches], dtype=int)

    def stats(self) -> dict[str, Any]:
        """Per-frame statistics as plain numbers (for logs and JSON)."""
        return {
            "n_detections": self.n_detections,
            "n_expected": self.n_expected,
            "n_candidates": self.n_candidates,
            "n_assigned": self.n_assigned,
            "n_inliers": self.n_inliers,
            "n_matches": self.n_matches,
            "vote_support": self.vote_support,
            "vote_ambiguous": self.vote_ambiguous,
            "fallback_used": self.fallback_used,
            "method": self.method,
            "margin_px": float(self.margin_px),
            "elapsed_ms": float(self.elapsed_ms),
            "n_inconsistent": int(self.n_inconsistent),
        }


# --------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------


def as_detection_array(detections: Any) -> np.ndarray:
    """Detections as a float array ``(N, 5)`` of ``(x, y, a, b, theta)`` (px, px, px, px, rad).

    Accepts a sequence of :class:`~lunanet.camera.Ellipse`, an array-like of shape ``(N, 5)``,
    or an empty sequence. Raises :class:`~lunanet.errors.GeometryError` for anything else, for
    non-finite values and for semi-axes that are not positive.
    """
    if detections is None:
        raise GeometryError("detections must be a list of Ellipse or an (N, 5) array; got None")
    if isinstance(detections, Ellipse):
        detections = [detections]
    if isinstance(detections, list | tuple) and any(isinstance(d, Ellipse) for d in detections):
        if not all(isinstance(d, Ellipse) for d in detections):
            raise GeometryError(
                "detections mixes Ellipse objects with other items; give all Ellipse or an "
                "(N, 5) array of (x, y, a, b, theta)"
            )
        arr = np.array([d.as_array() for d in detections], dtype=float).reshape(-1, 5)
    else:
        try:
            arr = np.asarray(detections, dtype=float)
        except (TypeError, ValueError) as exc:
            raise GeometryError(
                f"detections must be a list of Ellipse or an (N, 5) array of numbers: {exc}"
            ) from None
        if arr.size == 0:
            return np.empty((0, 5))
        if arr.ndim == 1 and arr.shape[0] == 5:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != 5:
            raise GeometryError(
                f"detections must have shape (N, 5) = (x, y, a, b, theta) per row; got shape "
                f"{arr.shape}"
            )
    bad = ~np.all(np.isfinite(arr), axis=1)
    if np.any(bad):
        rows = np.flatnonzero(bad)[:5].tolist()
        raise GeometryError(f"detections must be finite (no NaN or inf); bad rows {rows}")
    bad = (arr[:, 2] <= 0) | (arr[:, 3] <= 0)
    if np.any(bad):
        rows = np.flatnonzero(bad)[:5].tolist()
        raise GeometryError(f"detection semi-axes a, b must be > 0 px; bad rows {rows}")
    return arr


def position_covariance(position_sigma_m: Any) -> np.ndarray:
    """Camera-position covariance (MCMF, m^2), 3x3, from a sigma or a covariance.

    Parameters
    ----------
    position_sigma_m : float, array_like (3,) or (3, 3)
        A scalar 1-sigma per axis (m), three per-axis sigmas (m, MCMF axes), or a full
        symmetric positive semi-definite covariance (m^2).
    """
    try:
        s = np.asarray(position_sigma_m, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(
            f"position_sigma_m must be a number, 3 sigmas or a 3x3 covariance; got "
            f"{position_sigma_m!r}"
        ) from None
    if not np.all(np.isfinite(s)):
        raise GeometryError("position_sigma_m must be finite (no NaN or inf)")
    if s.ndim == 0 or s.shape == (1,):
        v = float(s.reshape(-1)[0])
        if v < 0:
            raise GeometryError(f"position_sigma_m must be >= 0 m; got {v}")
        return np.eye(3) * v * v
    if s.shape == (3,):
        if np.any(s < 0):
            raise GeometryError(f"position sigmas must be >= 0 m; got {s.tolist()}")
        return np.diag(s * s)
    if s.shape == (3, 3):
        if not np.allclose(s, s.T, rtol=1e-6, atol=1e-6 * max(1.0, float(np.abs(s).max()))):
            raise GeometryError("position covariance must be symmetric (to 1e-6 relative)")
        if np.linalg.eigvalsh(s).min() < -1e-9 * max(1.0, float(np.abs(s).max())):
            raise GeometryError("position covariance must be positive semi-definite")
        return 0.5 * (s + s.T)
    raise GeometryError(
        f"position_sigma_m must be a number, 3 sigmas or a 3x3 covariance; got shape {s.shape}"
    )


def _catalog_sigma(value: Any, n: int) -> np.ndarray | None:
    """Per-crater catalog sigmas (m) validated: ``(n,)`` finite, >= 0; ``None`` stays."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(
            f"catalog_sigma_m must be None or one sigma (m) per catalog crater; got {value!r}"
        ) from None
    if arr.shape != (n,):
        raise GeometryError(
            f"catalog_sigma_m must hold one sigma (m) per catalog crater, shape ({n},); got "
            f"shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise GeometryError("catalog_sigma_m must be finite and >= 0 m")
    return arr


# --------------------------------------------------------------------------------------------
# Prediction
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Prediction:
    index: np.ndarray  # catalog rows (M,)
    ellipses: np.ndarray  # (M, 5) px
    diameter_px: np.ndarray  # (M,)  2 sqrt(a b)
    jac: np.ndarray  # (M, 2, 3) px/m, d(centre)/d(camera position)
    djac: np.ndarray  # (M, 3) px/m, d(diameter)/d(camera position)
    noise_var: np.ndarray  # (M,) px^2, per-axis centre noise (detection + catalog)
    diam_var0: np.ndarray  # (M,) px^2, diameter variance without the position term
    margin_px: float


def _position_margin_px(camera: Camera, pose: Pose, cov: np.ndarray, cfg: MatchConfig) -> float:
    """Image margin (px) covering ``margin_sigma`` sigma of the horizontal position error."""
    gsd = camera.ground_sample_m(pose.altitude_m)
    b = pose.boresight
    horiz = np.eye(3) - np.outer(b, b)
    sigma_h = float(np.sqrt(max(np.linalg.eigvalsh(horiz @ cov @ horiz).max(), 0.0)))
    return cfg.margin_sigma * sigma_h / gsd + cfg.edge_margin_px


def predict_craters(
    catalog: CraterCatalog,
    camera: Camera,
    pose: Pose,
    cov: np.ndarray,
    cfg: MatchConfig,
    catalog_sigma_m: np.ndarray | None = None,
) -> _Prediction:
    """Expected ellipses and their centre Jacobians for the craters around the estimated pose.

    Parameters
    ----------
    catalog, camera : CraterCatalog, Camera
    pose : Pose
        Estimated camera pose (MCMF, m; attitude MCMF -> camera).
    cov : numpy.ndarray, shape (3, 3)
        Position covariance (m^2, MCMF).
    cfg : MatchConfig
    catalog_sigma_m : numpy.ndarray, shape (len(catalog),), optional
        Horizontal position error of each catalog crater (m, catalog row order), e.g. from
        :meth:`lunanet.nav.noise.CatalogErrorModel.catalog_sigma_m`; ``None``:
        ``cfg.catalog_sigma_m`` for every crater.
    """
    margin = _position_margin_px(camera, pose, cov, cfg)
    sigma_along = float(np.sqrt(max(pose.boresight @ cov @ pose.boresight, 0.0)))
    # Craters may look smaller than predicted when the camera is higher than estimated.
    scale_low = max(0.5, 1.0 - cfg.margin_sigma * sigma_along / max(pose.altitude_m, 1.0))
    idx, ell = visible_craters(
        catalog, camera, pose, min_diameter_px=cfg.min_diameter_px * scale_low, margin_px=margin
    )
    m = len(idx)
    f = camera.focal_px
    centers = catalog.positions_m[idx]
    rel = centers - pose.position  # (M, 3)
    pc = rel @ pose.R.T
    z = pc[:, 2]
    xz = pc[:, 0] / z
    yz = pc[:, 1] / z
    r0, r1, r2 = pose.R
    jac = np.empty((m, 2, 3))
    # d(u)/d(p) = -(f / z) (R0 - (x / z) R2): moving the camera moves the image the other way.
    jac[:, 0, :] = -(f / z)[:, None] * (r0[None, :] - xz[:, None] * r2[None, :])
    jac[:, 1, :] = -(f / z)[:, None] * (r1[None, :] - yz[:, None] * r2[None, :])
    dist = np.linalg.norm(rel, axis=1)
    diam = 2.0 * np.sqrt(ell[:, 2] * ell[:, 3])
    # D ~ f 2 rho / range: dD/dp = D (c - p) / range^2 (moving towards the crater enlarges it).
    djac = (diam / dist**2)[:, None] * rel
    sigma_cat = cfg.catalog_sigma_m if catalog_sigma_m is None else catalog_sigma_m[idx]
    cat_px = sigma_cat * f / dist
    noise_var = cfg.detection_sigma_px**2 + cat_px**2
    diam_var0 = (cfg.diameter_sigma_frac * diam) ** 2 + cfg.diameter_sigma_px**2
    return _Prediction(idx, ell, diam, jac, djac, noise_var, diam_var0, margin)


# --------------------------------------------------------------------------------------------
# Costs
# --------------------------------------------------------------------------------------------


def _centre_covariance(jac: np.ndarray, cov: np.ndarray, noise_var: np.ndarray) -> np.ndarray:
    """Covariance of predicted crater centres, ``J P J^T + R`` (px^2), shape (M, 2, 2).

    ``jac`` (M, 2, 3) px/m: d(centre)/d(camera position); ``cov`` (3, 3) m^2: the position
    covariance (prior or posterior); ``noise_var`` (M,) px^2: the detection-centre variance per
    axis (``R = noise_var I``).
    """
    s = np.einsum("mai,ij,mbj->mab", jac, cov, jac)
    s[:, 0, 0] += noise_var
    s[:, 1, 1] += noise_var
    return s


def _inv2(s: np.ndarray) -> np.ndarray:
    """Inverse of symmetric 2x2 matrices ``(..., 2, 2)``."""
    a, b, d = s[..., 0, 0], s[..., 0, 1], s[..., 1, 1]
    det = a * d - b * b
    out = np.empty_like(s)
    out[..., 0, 0] = d / det
    out[..., 1, 1] = a / det
    out[..., 0, 1] = out[..., 1, 0] = -b / det
    return out


def _cost_matrix(
    det: np.ndarray,
    det_diam: np.ndarray,
    centers: np.ndarray,
    diam: np.ndarray,
    s_inv: np.ndarray,
    diam_var: np.ndarray,
    weight: float,
    diameter_gate: float,
) -> np.ndarray:
    """``J_ij`` for detections ``i`` (N) and expected craters ``j`` (M): shape (N, M).

    Pairs whose normalised diameter difference exceeds ``diameter_gate`` get a prohibitive
    cost.
    """
    d = det[:, None, :2] - centers[None, :, :]  # (N, M, 2)
    maha = np.einsum("nmi,mij,nmj->nm", d, s_inv, d)
    dd = det_diam[:, None] - diam[None, :]
    z2 = dd * dd / diam_var[None, :]
    return np.where(z2 <= diameter_gate**2, maha + weight * z2, _BIG)


def _shape_matrices(ell: np.ndarray) -> np.ndarray:
    """``(K, 2, 2)`` matrices ``M`` with ``d^T M d = 1`` on ellipses ``(K, 5)`` (``d`` from the
    centre), scaled by ``a b`` so that only the shape is left."""
    c, s = np.cos(ell[:, 4]), np.sin(ell[:, 4])
    ia, ib = ell[:, 3] / ell[:, 2], ell[:, 2] / ell[:, 3]  # (ab) / a^2, (ab) / b^2
    m = np.empty((len(ell), 2, 2))
    m[:, 0, 0] = ia * c * c + ib * s * s
    m[:, 1, 1] = ia * s * s + ib * c * c
    m[:, 0, 1] = m[:, 1, 0] = (ia - ib) * c * s
    return m


def shape_difference(detections: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Axis difference ``1 - b'/a'`` of each detection in the axes where each expected ellipse
    is a circle: ``(N, M)`` for ellipses ``(N, 5)`` and ``(M, 5)`` (px, rad).

    With ``M_d``, ``M_e`` the shape matrices (:func:`_shape_matrices`), the detection seen
    through the map that makes the expected ellipse a unit circle has the squared inverse axes
    of the eigenvalues of ``M_e^-1 M_d``, so ``b'/a' = sqrt(l_min / l_max)``. 0 when the two
    have the same axis ratio and orientation, whatever their sizes and centres; for a circle
    expected it is the detection's own ``(a - b) / a``.
    """
    det = np.asarray(detections, dtype=float).reshape(-1, 5)
    exp = np.asarray(expected, dtype=float).reshape(-1, 5)
    md, me = _shape_matrices(det), _shape_matrices(exp)
    n = np.einsum("mij,njk->nmik", _inv2(me), md)  # (N, M, 2, 2): M_e^-1 M_d
    tr = n[..., 0, 0] + n[..., 1, 1]
    dt = n[..., 0, 0] * n[..., 1, 1] - n[..., 0, 1] * n[..., 1, 0]
    disc = np.sqrt(np.maximum(0.25 * tr * tr - dt, 0.0))
    lmax, lmin = 0.5 * tr + disc, np.maximum(0.5 * tr - disc, 0.0)
    return 1.0 - np.sqrt(lmin / lmax)


def _gated_assignment(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one assignment where each row may stay unmatched at cost ``gate``.

    Returns the row and column indices of the pairs that were assigned (cost below the gate).
    """
    n, m = cost.shape
    if n == 0 or m == 0:
        return np.empty(0, int), np.empty(0, int)
    c = np.where(cost < gate, cost, _BIG)
    aug = np.full((n, m + n), _BIG)
    aug[:, :m] = c
    aug[np.arange(n), m + np.arange(n)] = gate
    rows, cols = linear_sum_assignment(aug)
    keep = (cols < m) & (aug[rows, cols] < gate)
    return rows[keep], cols[keep]


# --------------------------------------------------------------------------------------------
# Shift vote and position-shift estimate
# --------------------------------------------------------------------------------------------


def _vote(
    offsets: np.ndarray,
    jac: np.ndarray,
    noise_var: np.ndarray,
    cov: np.ndarray,
    det_i: np.ndarray,
    exp_j: np.ndarray,
    vote_chi2: float,
) -> tuple[int, np.ndarray, int, bool]:
    """Pick the candidate pair whose shift most distinct detections agree with.

    Returns the winner, the agreement mask of its row, its support (distinct detections, itself
    included), and whether a disjoint shift had the same support (ambiguous).
    """
    k = len(offsets)
    dj = jac[:, None] - jac[None, :]  # (K, K, 2, 3)
    s = np.einsum("klai,ij,klbj->klab", dj, cov, dj)
    nv = noise_var[:, None] + noise_var[None, :]
    s[..., 0, 0] += nv
    s[..., 1, 1] += nv
    do = offsets[:, None, :] - offsets[None, :, :]
    m2 = np.einsum("kla,klab,klb->kl", do, _inv2(s), do)
    agree = m2 < vote_chi2
    clash = (det_i[:, None] == det_i[None, :]) | (exp_j[:, None] == exp_j[None, :])
    agree &= ~clash
    agree[np.arange(k), np.arange(k)] = True
    n_det = int(det_i.max()) + 1
    onehot = np.zeros((k, n_det), dtype=np.int32)
    onehot[np.arange(k), det_i] = 1
    support = ((agree.astype(np.int32) @ onehot) > 0).sum(axis=1)
    # Ties: prefer the shift closest to the prediction (smallest offset).
    order = np.lexsort((np.hypot(offsets[:, 0], offsets[:, 1]), -support))
    best = int(order[0])
    s1 = int(support[best])
    # A rival shift: one that shares no supporter with the winner and has as many votes.
    disjoint = ~(agree.astype(np.int32) @ agree[best].astype(np.int32)).astype(bool)
    rival = int(support[disjoint].max()) if np.any(disjoint) else 0
    return best, agree[best], s1, bool(s1 >= 1 and rival >= s1)


def _unique_pairs(score: np.ndarray, det_i: np.ndarray, exp_j: np.ndarray,
                  mask: np.ndarray) -> np.ndarray:
    """Greedy one-to-one subset of the masked pairs, lowest ``score`` first (indices)."""
    cand = np.flatnonzero(mask)
    cand = cand[np.argsort(score[cand], kind="stable")]
    used_d: set[int] = set()
    used_e: set[int] = set()
    out = []
    for c in cand:
        a, b = int(det_i[c]), int(exp_j[c])
        if a in used_d or b in used_e:
            continue
        used_d.add(a)
        used_e.add(b)
        out.append(c)
    return np.asarray(out, dtype=int)


def _fit_shift(
    offsets: np.ndarray, jac: np.ndarray, noise_var: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman estimate of the camera-position error from centre offsets (px).

    ``offset_k = J_k dp + noise``, prior ``dp ~ N(0, cov)``. Returns ``dp`` (m) and its
    posterior covariance (m^2).
    """
    if len(offsets) == 0:
        return np.zeros(3), cov.copy()
    h = jac.reshape(-1, 3)  # (2K, 3)
    r = np.repeat(noise_var, 2)
    s = h @ cov @ h.T + np.diag(r)
    gain = np.linalg.solve(s, h @ cov).T  # (3, 2K)
    dp = gain @ offsets.reshape(-1)
    post = cov - gain @ h @ cov
    post = 0.5 * (post + post.T)
    return dp, post


# --------------------------------------------------------------------------------------------
# Affine RANSAC
# --------------------------------------------------------------------------------------------


def _affine_lstsq(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Least-squares affine ``[A | t]`` (2, 3) mapping ``src`` to ``dst`` (both (n, 2))."""
    x = np.concatenate([src, np.ones((len(src), 1))], axis=1)
    sol, _, rank, _ = np.linalg.lstsq(x, dst, rcond=None)
    if rank < 3:
        return None
    return sol.T


def ransac_affine(
    src: np.ndarray,
    dst: np.ndarray,
    *,
    threshold_px: float | np.ndarray,
    max_trials: int = 200,
    max_distortion: float | None = None,
    seed: int | np.random.Generator = 0,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Affine RANSAC on point pairs: the consensus affine and its inlier mask.

    Hypotheses are affines through three pairs: every triple when there are at most
    ``max_trials`` of them, otherwise ``max_trials`` random triples drawn with ``seed``.
    Triples that are (nearly) collinear are skipped, and so are hypotheses whose linear part
    ``A`` has ``max|A - I| > max_distortion`` (when given). The hypothesis with the most pairs
    within ``threshold_px`` wins (ties: the smaller sum of squared inlier residuals); it is
    refitted by least squares on its inliers, twice.

    Parameters
    ----------
    src, dst : array_like, shape (n, 2)
        Expected and detected centres (px).
    threshold_px : float or array_like, shape (n,)
        Inlier threshold on the residual distance (px), one for all pairs or one per pair.
    max_trials : int
        Largest number of hypotheses.
    max_distortion : float or None
        Bound on the elements of ``A - I`` (dimensionless).
    seed : int or numpy.random.Generator

    Returns
    -------
    model : numpy.ndarray, shape (2, 3), or None
        ``[A | t]`` with ``dst ~ A src + t``; None when no admissible hypothesis exists.
    inliers : numpy.ndarray of bool, shape (n,)
    """
    src = np.asarray(src, dtype=float).reshape(-1, 2)
    dst = np.asarray(dst, dtype=float).reshape(-1, 2)
    n = len(src)
    if n != len(dst):
        raise GeometryError(f"ransac_affine needs as many src as dst points; got {n}, {len(dst)}")
    thr = np.asarray(threshold_px, dtype=float)
    if thr.shape not in ((), (n,)) or not np.all(np.isfinite(thr)) or np.any(thr <= 0):
        raise GeometryError(f"threshold_px must be one positive number or one per pair ({n}); "
                            f"got shape {thr.shape}")
    if n < 3:
        return None, np.zeros(n, dtype=bool)
    rng = np.random.default_rng(seed)
    n_triples = n * (n - 1) * (n - 2) // 6
    if n_triples <= max_trials:
        tri = np.array(list(combinations(range(n), 3)), dtype=int)
    else:
        # Three distinct indices per hypothesis: the 3 smallest of n uniform keys.
        tri = np.argpartition(rng.random((max_trials, n)), 3, axis=1)[:, :3]
    xs = np.concatenate([src[tri], np.ones(tri.shape + (1,))], axis=2)  # (T, 3, 3)
    # Collinear triples: the triangle area relative to its longest side squared is tiny.
    p = src[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    side2 = np.max(
        [np.sum((p[:, i] - p[:, j]) ** 2, axis=1) for i, j in ((0, 1), (1, 2), (0, 2))], axis=0
    )
    ok = area2 > 1e-3 * np.maximum(side2, 1e-12)
    if not np.any(ok):
        return None, np.zeros(n, dtype=bool)
    xs, tri = xs[ok], tri[ok]
    sol = np.linalg.solve(xs, dst[tri])  # (T, 3, 2): rows A^T (2) and t
    a_lin = np.transpose(sol[:, :2, :], (0, 2, 1))  # (T, 2, 2)
    t = sol[:, 2, :]
    if max_distortion is not None:
        dev = np.abs(a_lin - np.eye(2)).reshape(len(a_lin), -1).max(axis=1)
        good = dev <= max_distortion
        if not np.any(good):
            return None, np.zeros(n, dtype=bool)
        a_lin, t = a_lin[good], t[good]
    pred = np.einsum("tij,nj->tni", a_lin, src) + t[:, None, :]
    res2 = np.sum((pred - dst[None]) ** 2, axis=2)  # (T, n)
    thr2 = thr**2
    inl = res2 < thr2
    count = inl.sum(axis=1)
    sse = np.where(inl, res2, 0.0).sum(axis=1)
    best = int(np.lexsort((sse, -count))[0])
    model = np.concatenate([a_lin[best], t[best][:, None]], axis=1)
    mask = inl[best]
    for _ in range(2):
        refit = _affine_lstsq(src[mask], dst[mask])
        if refit is None:
            break
        if max_distortion is not None and np.abs(refit[:, :2] - np.eye(2)).max() > max_distortion:
            break
        new_mask = np.sum((src @ refit[:, :2].T + refit[:, 2] - dst) ** 2, axis=1) < thr2
        if new_mask.sum() < mask.sum():
            break
        model, mask = refit, new_mask
    return model, mask


# --------------------------------------------------------------------------------------------
# The matcher
# --------------------------------------------------------------------------------------------


def _empty_result(n_det: int, pred: _Prediction | None, t0: float, **kw: Any) -> MatchResult:
    base: dict[str, Any] = dict(
        matches=(), n_detections=n_det, n_expected=0 if pred is None else len(pred.index),
        n_candidates=0, n_assigned=0, n_inliers=0, vote_support=0, vote_ambiguous=False,
        fallback_used=False, method="none", position_shift_m=np.zeros(3), affine=None,
        expected_index=np.empty(0, int) if pred is None else pred.index,
        expected_ellipses=np.empty((0, 5)) if pred is None else pred.ellipses,
        margin_px=0.0 if pred is None else pred.margin_px,
    )
    base.update(kw)
    base["elapsed_ms"] = (time.perf_counter() - t0) * 1e3
    return MatchResult(**base)


@dataclass(frozen=True, eq=False)
class _Candidates:
    """Pairs admissible under the wide (prior) gate: stage 2a of :func:`match_craters`."""

    det_i: np.ndarray  # (K,) detection rows
    exp_j: np.ndarray  # (K,) predicted-crater rows
    offsets: np.ndarray  # (K, 2) px, detected minus predicted centre
    cost: np.ndarray  # (K,) prior cost of each pair
    c_prior: np.ndarray  # (N, M) prior cost matrix (outside-image detections at _BIG)
    s_prior: np.ndarray  # (M, 2, 2) px^2, prior predicted-centre covariance
    n_admissible: int  # admissible pairs before the max_candidates cut


@dataclass(frozen=True, eq=False)
class _Shift:
    """Outcome of the shift vote: the camera-position error estimate (stage 2b)."""

    dp: np.ndarray  # (3,) m, estimated position error (zero without a usable vote)
    post: np.ndarray  # (3, 3) m^2, its posterior covariance (the prior without one)
    supporters: np.ndarray  # candidate indices that support the winning shift
    support: int  # distinct detections that voted for it
    ambiguous: bool  # a disjoint shift had as many votes


@dataclass(frozen=True, eq=False)
class _Assignment:
    """The tight one-to-one assignment after the shift (stage 2c)."""

    shifted: np.ndarray  # (M, 2) px, predicted centres moved by J dp
    c_post: np.ndarray  # (N, M) posterior cost matrix (inadmissible pairs at _BIG)
    rows: np.ndarray  # (A,) assigned detection rows
    cols: np.ndarray  # (A,) their predicted-crater rows
    s_post: np.ndarray | None = None  # (M, 2, 2) px^2, posterior predicted-centre covariance
    diam_shift: np.ndarray | None = None  # (M,) px, predicted diameters after the shift
    dvar_post: np.ndarray | None = None  # (M,) px^2, their posterior variance


@dataclass(frozen=True, eq=False)
class _Verdict:
    """Accepted pairs and how they were accepted (stages 3 and the fallback)."""

    rows: np.ndarray  # accepted detection rows
    cols: np.ndarray  # their predicted-crater rows
    residual: np.ndarray  # px, detected centre minus mapped (affine) or shifted centre
    affine: np.ndarray | None  # (2, 3) RANSAC model, None unless method == "ransac"
    n_inliers: int  # RANSAC inliers (kept when the fallback takes over)
    method: str  # "ransac", "cluster", "single" or "none"
    fallback: bool = False

    @classmethod
    def none(cls, n_inliers: int = 0, fallback: bool = False) -> _Verdict:
        return cls(np.empty(0, int), np.empty(0, int), np.empty(0), None, n_inliers, "none",
                   fallback)


def _check_inputs(catalog: Any, camera: Any, pose_estimate: Any, config: Any) -> MatchConfig:
    """Type checks of :func:`match_craters`; returns the config (default when ``None``)."""
    cfg = MatchConfig() if config is None else config
    if not isinstance(cfg, MatchConfig):
        raise ConfigError(f"config must be a MatchConfig; got {type(cfg).__name__}")
    if not isinstance(camera, Camera):
        raise GeometryError(f"camera must be a lunanet.camera.Camera; got {type(camera).__name__}")
    if not isinstance(pose_estimate, Pose):
        raise GeometryError(
            f"pose_estimate must be a lunanet.camera.Pose; got {type(pose_estimate).__name__}"
        )
    if not isinstance(catalog, CraterCatalog):
        raise GeometryError(f"catalog must be a CraterCatalog; got {type(catalog).__name__}")
    return cfg


def _outside_image(xy: np.ndarray, camera: Camera) -> np.ndarray:
    """Whether each centre ``xy`` (n, 2) px lies off the image (beyond the outer pixel edges)."""
    out = (xy[:, 0] < -0.5) | (xy[:, 0] > camera.width - 0.5)
    out |= (xy[:, 1] < -0.5) | (xy[:, 1] > camera.height - 0.5)
    return out


def _gate_candidates(
    det: np.ndarray, det_diam: np.ndarray, pred: _Prediction, cov: np.ndarray,
    camera: Camera, cfg: MatchConfig,
) -> _Candidates:
    """Stage 2a, the wide gate: pairs admissible under the prior position covariance.

    Parameters
    ----------
    det : numpy.ndarray, shape (N, 5)
        Detections (px, rad). ``det_diam`` (N,) their diameters ``2 sqrt(a b)`` (px).
    pred : _Prediction
        The predicted craters (:func:`predict_craters`).
    cov : numpy.ndarray, shape (3, 3)
        Prior position covariance (m^2).
    camera : Camera
    cfg : MatchConfig

    Returns
    -------
    _Candidates
        Pairs whose prior cost is below ``cfg.gate_chi2`` (detections off the image excluded
        with ``cfg.ignore_outside_image``), at most ``cfg.max_candidates`` of the cheapest, in
        row-major order.
    """
    centers = pred.ellipses[:, :2]
    s_prior = _centre_covariance(pred.jac, cov, pred.noise_var)
    dvar_prior = pred.diam_var0 + np.einsum("mi,ij,mj->m", pred.djac, cov, pred.djac)
    c_prior = _cost_matrix(det, det_diam, centers, pred.diameter_px, _inv2(s_prior), dvar_prior,
                           cfg.diameter_weight, cfg.diameter_gate_sigma)
    if cfg.ignore_outside_image:
        c_prior[_outside_image(det, camera)] = _BIG
    if cfg.max_shape_difference > 0 and c_prior.size:
        c_prior[shape_difference(det, pred.ellipses) > cfg.max_shape_difference] = _BIG
    det_i, exp_j = np.nonzero(c_prior < cfg.gate_chi2)
    n_admissible = len(det_i)
    if n_admissible > cfg.max_candidates:
        keep = np.argsort(c_prior[det_i, exp_j], kind="stable")[: cfg.max_candidates]
        keep.sort()
        det_i, exp_j = det_i[keep], exp_j[keep]
    offsets = det[det_i, :2] - centers[exp_j]
    return _Candidates(det_i, exp_j, offsets, c_prior[det_i, exp_j], c_prior, s_prior,
                       n_admissible)


def _vote_shift(cands: _Candidates, pred: _Prediction, cov: np.ndarray,
               cfg: MatchConfig) -> _Shift:
    """Stage 2b: the candidates vote on one pattern shift; its supporters estimate ``dp``.

    The winning shift (:func:`_vote`), when at least two distinct detections support it and no
    disjoint shift has as many votes, gives a Kalman estimate of the camera-position error
    from a one-to-one subset of its supporters, refined twice by re-selecting the candidates
    within ``cfg.vote_chi2`` of the shift (:func:`_fit_shift`). Otherwise ``dp = 0`` and the
    prior covariance stands.
    """
    det_i, exp_j, offsets = cands.det_i, cands.exp_j, cands.offsets
    _, agree, support, ambiguous = _vote(
        offsets, pred.jac[exp_j], pred.noise_var[exp_j], cov, det_i, exp_j, cfg.vote_chi2
    )
    dp = np.zeros(3)
    post = cov
    supporters = np.empty(0, int)
    if support >= 2 and not ambiguous:
        sel = _unique_pairs(cands.cost, det_i, exp_j, agree)
        for _ in range(2):
            dp, post = _fit_shift(offsets[sel], pred.jac[exp_j[sel]], pred.noise_var[exp_j[sel]],
                                  cov)
            res = offsets - np.einsum("kai,i->ka", pred.jac[exp_j], dp)
            s_res = _centre_covariance(pred.jac[exp_j], post, pred.noise_var[exp_j])
            m2 = np.einsum("ka,kab,kb->k", res, _inv2(s_res), res)
            new_sel = _unique_pairs(m2, det_i, exp_j, m2 < cfg.vote_chi2)
            if len(new_sel) < 2 or np.array_equal(np.sort(new_sel), np.sort(sel)):
                break
            sel = new_sel
        supporters = sel
    return _Shift(dp, post, supporters, support, ambiguous)


def _assign_pairs(
    det: np.ndarray, det_diam: np.ndarray, pred: _Prediction, cands: _Candidates,
    shift: _Shift, camera: Camera, cfg: MatchConfig,
) -> _Assignment:
    """Stage 2c: one-to-one assignment under the tight gate, the predictions moved by ``J dp``.

    Costs use the posterior covariance ``J P+ J^T + R``; only pairs admissible under the wide
    gate may be assigned, and (with ``cfg.ignore_outside_image``) no crater whose shifted
    centre is off the image. :func:`_gated_assignment` with ``cfg.gate_chi2``.
    """
    dp, post = shift.dp, shift.post
    shifted = pred.ellipses[:, :2] + np.einsum("mai,i->ma", pred.jac, dp)
    s_post = _centre_covariance(pred.jac, post, pred.noise_var)
    diam_shift = pred.diameter_px + pred.djac @ dp
    dvar_post = pred.diam_var0 + np.einsum("mi,ij,mj->m", pred.djac, post, pred.djac)
    c_post = _cost_matrix(det, det_diam, shifted, diam_shift, _inv2(s_post), dvar_post,
                          cfg.diameter_weight, cfg.diameter_gate_sigma)
    # Only pairs admissible under the prior gate may be assigned.
    allowed = np.full(c_post.shape, False)
    allowed[cands.det_i, cands.exp_j] = True
    if cfg.ignore_outside_image:
        # ... and, like detections, craters whose (shift-corrected) centre is off the image.
        allowed[:, _outside_image(shifted, camera)] = False
    c_post = np.where(allowed, c_post, _BIG)
    rows, cols = _gated_assignment(c_post, cfg.gate_chi2)
    return _Assignment(shifted, c_post, rows, cols, s_post, diam_shift, dvar_post)


def _verify_ransac(
    det: np.ndarray, pred: _Prediction, assign: _Assignment, pose_estimate: Pose,
    cov: np.ndarray, cfg: MatchConfig, *, per_crater_noise: bool,
    seed: int | np.random.Generator,
) -> _Verdict:
    """Stage 3: affine RANSAC over the assigned pairs; its inliers are accepted.

    Needs ``cfg.min_ransac_pairs`` assigned pairs and ``cfg.min_inliers`` inliers; the
    hypotheses' distortion bound grows by ``3 sigma / altitude`` of the along-boresight
    position error; the inlier threshold is ``cfg.ransac_threshold_sigma`` times the frame's
    median centre noise (floor 1.5 px), per pair at least its own noise when
    ``per_crater_noise`` (per-crater catalog sigmas). Otherwise ``method == "none"``.
    """
    rows, cols = assign.rows, assign.cols
    if len(rows) < cfg.min_ransac_pairs:
        return _Verdict.none()
    centers = pred.ellipses[:, :2]
    sigma_scale = float(np.sqrt(max(pose_estimate.boresight @ cov @ pose_estimate.boresight,
                                    0.0))) / pose_estimate.altitude_m
    # Slack for perspective (non-affine) terms and noise over short baselines.
    max_dist = cfg.max_affine_distortion + 3.0 * sigma_scale
    thr = max(1.5, cfg.ransac_threshold_sigma * float(np.sqrt(np.median(pred.noise_var))))
    if per_crater_noise:
        # Per-crater catalog errors: a crater whose own noise is larger than the frame's
        # typical one gets its own, wider inlier threshold.
        thr = np.maximum(thr, cfg.ransac_threshold_sigma * np.sqrt(pred.noise_var[cols]))
    affine, inl = ransac_affine(
        centers[cols], det[rows, :2], threshold_px=thr,
        max_trials=cfg.ransac_max_trials, max_distortion=max_dist, seed=seed,
    )
    n_inliers = int(inl.sum())
    if affine is None or n_inliers < cfg.min_inliers:
        return _Verdict.none(n_inliers)
    acc_rows, acc_cols = rows[inl], cols[inl]
    mapped = centers[acc_cols] @ affine[:, :2].T + affine[:, 2]
    residual = np.hypot(*(det[acc_rows, :2] - mapped).T)
    return _Verdict(acc_rows, acc_cols, residual, affine, n_inliers, "ransac")


def _fallback_rule(
    det: np.ndarray, pred: _Prediction, cands: _Candidates, shift: _Shift,
    assign: _Assignment, cfg: MatchConfig, *, n_inliers: int,
) -> _Verdict:
    """The fallback when RANSAC accepted nothing: the *cluster* or the *single* rule.

    Cluster: the assigned pairs that supported the voted shift, when at least two. Single
    (``cfg.allow_single``): the frame's only assigned pair, the only wide-gate candidate of its
    detection and of its crater, prior cost below ``cfg.single_gate_chi2`` and position
    1-sigma at most ``cfg.single_max_sigma_px``. Residuals against the shifted predictions.
    ``n_inliers`` (RANSAC's) is carried into the verdict.
    """
    rows, cols = assign.rows, assign.cols
    acc_rows = acc_cols = None
    method = "none"
    if len(shift.supporters) >= 2:
        # Cluster rule: assigned pairs that belong to the voted shift's support.
        sup = set(zip(cands.det_i[shift.supporters].tolist(),
                      cands.exp_j[shift.supporters].tolist(), strict=True))
        keep = np.array([(int(r), int(c)) in sup for r, c in zip(rows, cols, strict=True)])
        if keep.sum() >= 2:
            acc_rows, acc_cols = rows[keep], cols[keep]
            method = "cluster"
    elif cfg.allow_single and len(rows) == 1:
        # Single rule: the only admissible pair of its detection and of its crater.
        r, c = int(rows[0]), int(cols[0])
        unique = np.sum(cands.det_i == r) == 1 and np.sum(cands.exp_j == c) == 1
        pose_sigma_px = float(np.sqrt(0.5 * np.trace(cands.s_prior[c]) - pred.noise_var[c]))
        if (unique and cands.c_prior[r, c] < cfg.single_gate_chi2
                and pose_sigma_px <= cfg.single_max_sigma_px):
            acc_rows, acc_cols = np.array([r]), np.array([c])
            method = "single"
    if acc_rows is None:
        return _Verdict.none(n_inliers, fallback=True)
    residual = np.hypot(*(det[acc_rows, :2] - assign.shifted[acc_cols]).T)
    return _Verdict(acc_rows, acc_cols, residual, None, n_inliers, method, fallback=True)


def _check_consistency(verdict: _Verdict, det: np.ndarray, det_diam: np.ndarray,
                       assign: _Assignment, cfg: MatchConfig) -> tuple[_Verdict, int]:
    """Stage 3b: drop accepted pairs whose rim disagrees with its prediction in size and place.

    For an accepted pair of detection ``i`` and predicted crater ``j``::

        m2 = (c_i - c'_j)^T S+_j^-1 (c_i - c'_j)            centre, 2 dof
        z  = (D_i / D'_j - 1 - b) D'_j / sigma_Dj            size, 1 dof

    with ``c'_j``, ``D'_j`` the prediction moved by the voted shift, ``S+_j = J P+ J^T + R``
    and ``sigma_Dj^2`` the diameter variance under the shift's posterior (the relative
    ``diameter_sigma_frac``, the ``diameter_sigma_px`` floor and the position term), as in
    the assignment cost; ``b`` is the median of ``D_i / D'_j - 1`` over the accepted pairs
    when there are at least ``cfg.min_inliers`` of them (else 0): the frame's common size
    ratio, which is no error of one pair (a detector that finds rims a few percent inside the
    catalog's, an altitude error). A pair is kept when ``m2 + z^2 < cfg.accept_chi2`` and
    ``D_i / D'_j >= cfg.min_size_ratio``: one-sided and against the catalog diameter itself, so
    that a region where the detector finds every rim too small cannot move the reference
    (either test off at 0). The assignment cost differs from ``m2 + z^2`` only by ``b``, and
    its gate is much wider. Measured with LunaNet on training-region trajectories
    (``benchmarks/bench_false_matches.py``), the pairs that pass the assignment and RANSAC but
    fail this test are mostly the right crater found with a rim 25-35 % too small (an inner
    edge or partial arc) or 15-20 % too large with its centre a fifth to a quarter of the
    radius off (a merged rim): the "false matches" of the loop's detector metric.

    Returns the verdict without the dropped pairs (``method == "none"`` when none is left)
    and the number dropped.
    """
    rows, cols = verdict.rows, verdict.cols
    if (cfg.accept_chi2 <= 0 and cfg.min_size_ratio <= 0) or len(rows) == 0 \
            or assign.s_post is None:
        return verdict, 0
    d = det[rows, :2] - assign.shifted[cols]
    m2 = np.einsum("ka,kab,kb->k", d, _inv2(assign.s_post[cols]), d)
    dpred = assign.diam_shift[cols]
    ratio = det_diam[rows] / dpred - 1.0
    b = float(np.median(ratio)) if len(rows) >= cfg.min_inliers else 0.0
    z = (ratio - b) * dpred / np.sqrt(assign.dvar_post[cols])
    keep = np.ones(len(rows), dtype=bool)
    if cfg.accept_chi2 > 0:
        keep &= m2 + z * z < cfg.accept_chi2
    if cfg.min_size_ratio > 0:
        keep &= 1.0 + ratio >= cfg.min_size_ratio
    n_drop = int(np.sum(~keep))
    if n_drop == 0:
        return verdict, 0
    if not np.any(keep):
        return _Verdict.none(verdict.n_inliers, verdict.fallback), n_drop
    return replace(verdict, rows=rows[keep], cols=cols[keep],
                   residual=verdict.residual[keep]), n_drop


def _match_records(
    verdict: _Verdict, det: np.ndarray, given: list[Any] | None, catalog: CraterCatalog,
    pred: _Prediction, c_post: np.ndarray,
) -> tuple[Match, ...]:
    """Stage 4: one :class:`Match` per accepted pair, in detection order."""
    order = np.argsort(verdict.rows, kind="stable")
    matches = []
    for k in order:
        r, c = int(verdict.rows[k]), int(verdict.cols[k])
        row = int(pred.index[c])
        matches.append(
            Match(
                detection_index=r,
                detection=given[r] if given is not None and isinstance(given[r], Ellipse)
                else Ellipse.from_array(det[r]),
                catalog_id=int(catalog.ids[row]),
                expected=Ellipse.from_array(pred.ellipses[c]),
                residual_px=float(verdict.residual[k]),
                cost=float(c_post[r, c]),
                catalog_index=row,
            )
        )
    return tuple(matches)


def match_craters(
    detections: Any,
    catalog: CraterCatalog,
    camera: Camera,
    pose_estimate: Pose,
    *,
    position_sigma_m: float | np.ndarray,
    config: MatchConfig | None = None,
    seed: int | np.random.Generator = 0,
    catalog_sigma_m: Any = None,
) -> MatchResult:
    """Identify detected crater rims as catalog craters, given the estimated camera pose.

    The stages of the module docstring, one function each: :func:`predict_craters`,
    ``_gate_candidates`` (wide gate), ``_vote_shift`` (shift vote and position-error
    estimate), ``_assign_pairs`` (tight one-to-one assignment), ``_verify_ransac`` (affine
    RANSAC) and, when it accepts nothing, ``_fallback_rule`` (cluster or single).

    Parameters
    ----------
    detections : sequence of Ellipse or array_like, shape (N, 5)
        Detected rims ``(x, y, a, b, theta)`` in pixels (x right, y down), theta in radians.
    catalog : CraterCatalog
        The crater catalog (MCMF positions, m; radii, m).
    camera : Camera
        Intrinsics of the camera that took the frame.
    pose_estimate : Pose
        Estimated camera pose: position (MCMF, m) and attitude (MCMF -> camera).
    position_sigma_m : float, array_like (3,) or (3, 3)
        Uncertainty of the estimated position: one 1-sigma per axis (m), three per-axis
        sigmas (m), or the full 3x3 covariance (m^2, MCMF).
    config : MatchConfig, optional
        Tuning; the defaults suit the 256 px, 70 degree camera at 80-120 km.
    seed : int or numpy.random.Generator
        Seed of the RANSAC sampling (used only when a frame has more triples than
        ``config.ransac_max_trials``). Same seed, same result.
    catalog_sigma_m : array_like, shape (len(catalog),), optional
        Horizontal position error (m) of each catalog crater, in catalog row order (a
        per-crater model such as :class:`lunanet.nav.noise.CatalogErrorModel`); it replaces
        ``config.catalog_sigma_m`` in the predicted-centre noise. ``None``: that constant.

    Returns
    -------
    MatchResult

    Raises
    ------
    GeometryError
        Detections that are not ``(N, 5)`` finite numbers with positive semi-axes, a bad
        position uncertainty, or a camera/pose of the wrong type.
    ConfigError
        ``config`` is not a :class:`MatchConfig`.
    """
    t0 = time.perf_counter()
    cfg = _check_inputs(catalog, camera, pose_estimate, config)
    given = list(detections) if isinstance(detections, list | tuple) else None
    det = as_detection_array(detections)
    cov = position_covariance(position_sigma_m)
    n_det = len(det)
    sigma_cat = _catalog_sigma(catalog_sigma_m, len(catalog))

    pred = predict_craters(catalog, camera, pose_estimate, cov, cfg, sigma_cat)
    if n_det == 0 or len(pred.index) == 0:
        return _empty_result(n_det, pred, t0)
    det_diam = 2.0 * np.sqrt(det[:, 2] * det[:, 3])
    cands = _gate_candidates(det, det_diam, pred, cov, camera, cfg)
    if cands.n_admissible == 0:
        return _empty_result(n_det, pred, t0)
    shift = _vote_shift(cands, pred, cov, cfg)
    assign = _assign_pairs(det, det_diam, pred, cands, shift, camera, cfg)
    verdict = _verify_ransac(det, pred, assign, pose_estimate, cov, cfg,
                            per_crater_noise=sigma_cat is not None, seed=seed)
    if verdict.method == "none" and len(assign.rows) > 0:
        verdict = _fallback_rule(det, pred, cands, shift, assign, cfg,
                                n_inliers=verdict.n_inliers)
    verdict, n_inconsistent = _check_consistency(verdict, det, det_diam, assign, cfg)
    return MatchResult(
        matches=_match_records(verdict, det, given, catalog, pred, assign.c_post),
        n_detections=n_det,
        n_expected=len(pred.index),
        n_candidates=cands.n_admissible,
        n_assigned=len(assign.rows),
        n_inliers=verdict.n_inliers,
        vote_support=shift.support,
        vote_ambiguous=shift.ambiguous,
        fallback_used=verdict.fallback,
        method=verdict.method,
        position_shift_m=shift.dp,
        affine=verdict.affine,
        expected_index=pred.index,
        expected_ellipses=pred.ellipses,
        margin_px=pred.margin_px,
        elapsed_ms=(time.perf_counter() - t0) * 1e3,
        n_inconsistent=n_inconsistent,
    )
