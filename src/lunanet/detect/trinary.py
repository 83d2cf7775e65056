"""The baseline crater detector: trinary thresholding, shadow/sunlit pairing, edges, ellipse fit.

Design
------
LunaNet (Downes, Steiner & How 2020) compares its U-Net with the crater detector of the lunar
navigation system it builds on, which it describes as *trinary thresholding and edge
detection*. That detector is not published in enough detail to re-implement line by line, so
this module follows the published family it belongs to and says where it had to choose:

1. **Smoothing**: a Gaussian of ``smooth_sigma_px`` (all papers smooth first).
2. **Trinary thresholding** (Maass, Krüger & Theil 2011, sec. 3.1; Cheng et al. 2003): every
   pixel of the smoothed image ``s`` is *shadow* when ``s < mean - k_shadow std``, *sunlit* when
   ``s > mean + k_lit std``, neutral otherwise. The papers use global image statistics
   (window 0); the rendered frames carry albedo variation (maria, ejecta, rays) at scales
   above the small craters, which global thresholds classify as shadow and sunlit, while local
   statistics over a window smaller than a large crater miss that crater. So the detector
   segments once per entry of ``local_windows_px`` (local mean and std over a square of that
   side, or global for 0; default ``(41, 0)``: local and global) and takes the hypotheses of
   all segmentations (our choice, made by the parameter search, which includes the global-only
   variant of the papers).
3. **Regions**: 8-connected components of the shadow and sunlit masks, at least
   ``min_region_px`` pixels.
4. **Pairing** (Maass et al. 2011, sec. 3.2; Clerc, Spigai & Simard-Bilodeau 2010): a crater is a
   depression, so its inner wall on the side *towards* the sun faces away from the sun and lies
   in shadow, and the opposite wall faces the sun and is lit. Seen from a shadow region, its
   partner sunlit region therefore lies *away from the sun*: with ``s_hat`` the unit vector
   towards the sun in the image, the centroid offset ``c_lit - c_shadow`` points along
   ``-s_hat`` (within ``pair_max_angle_deg``), its length is at most ``pair_max_dist`` times the
   sum of the regions' sizes (half their bounding-box diagonals: the shadow and the lit wall of
   a large crater are thin crescents, whose equivalent-disc radius ``sqrt(area / pi)`` would
   understate their reach; our choice), and their areas differ by at most a factor
   ``pair_max_area_ratio``. Every region keeps its ``pairs_per_region`` cheapest admissible
   partners (cost: distance / summed sizes + angle + log area ratio / 4); the rim fit and the
   duplicate merge of steps 7-8 then decide among competing hypotheses (our choice: a one-to-one
   assignment pairs a large crater's shadow crescent with small lit patches on its own floor).
5. **Hypothesis**: along ``s_hat`` the crater reaches from the far (anti-sun) end of the lit
   region to the sunward end of the shadow region (both rims), which gives a centre and a
   radius ``R0``; across ``s_hat`` the centre is the area-weighted mean of the two centroids.
   A hypothesis is kept only when the anti-sun half of its disc is brighter than the sunward
   half by at least ``min_half_contrast`` image standard deviations and ``min_noise_contrast``
   times the pixel noise (estimated as in Immerkær 1996): pure noise makes shadow/sunlit
   pairs by chance, but not with that contrast (our choice).
6. **Edges** (Cheng et al. 2003): Canny (``canny_low``, ``canny_high``, on the smoothed 8-bit
   image, L2 gradient) once per frame; the edge pixels of a hypothesis are those within
   ``ring_tol * R0`` of the circle ``(c, R0)``, whose gradient is radial (within
   ``grad_max_angle_deg``) and has the polarity of a rim: on the sunward half the gradient
   points outwards (lit outer slope, shadowed inner wall), on the other half inwards (lit
   inner wall, outer slope facing away). This rejects the shadow terminator on the crater
   floor, whose gradient has the opposite sign. (The polarity rule is our choice: it follows
   from the same shading geometry as step 4.)
7. **Robust fit** (our choice where the papers fit directly): RANSAC circles through three
   edge points (``ransac_iters`` samples, inliers within ``max(inlier_px, inlier_frac r)``),
   then, on the inliers, a direct least-squares ellipse (Fitzgibbon, Pilu & Fisher 1999,
   ``cv2.fitEllipseDirect``) when they cover at least ``ellipse_min_coverage`` of the rim's
   angle, else the circle. Rims lit obliquely show mostly two arcs (sunward and anti-sunward),
   on which a free ellipse is poorly conditioned and a circle is not: most lunar craters image
   as near-circles from a nadir camera.
8. **Limits** as LunaNet's post-processing: keep ``(a - b) / a <= max_axis_difference`` (0.15)
   and mean radius ``sqrt(a b) >= min_radius_px`` (3 px); drop fits whose inliers cover less
   than ``min_coverage`` of the rim's angle, less than ``min_half_coverage`` of the sunward or
   of the anti-sun half (a rim shows on both sides: the shadow edge sunward, the lit wall's
   edge opposite; our choice), or fewer than ``min_support`` inliers per pixel of
   circumference (hypotheses whose candidate edge points already fail these are not fitted);
   merge duplicates (centres within ``0.5 r``, radii within 25 %), best supported first.

**Sun direction.** The sun azimuth in the image is an input (a navigation system knows it from
the ephemeris and its attitude). When it is not given it is estimated from the image by the
same pairing geometry: every shadow region votes, with weight ``min(area)``, for the directions
of the sunlit regions within ``pair_max_dist`` region sizes of it; the peak of the smoothed
circular histogram of those offsets is the anti-sun direction (the sun is the opposite way).

**Brightness.** The thresholds of step 2 follow the image statistics, as in the papers; the
Canny thresholds are absolute grey levels, as in a classic Canny. Following the LunaNet
protocol the parameters are tuned once at standard brightness
(``lunanet tune-trinary``, :mod:`lunanet.detect.trinary_tune`) and held fixed. A second set,
``"wac"`` (:data:`PARAM_SETS`), was tuned the same way on real WAC training-region tiles, for
real imagery.

References
----------
Downes, L. M., Steiner, T. J. & How, J. P., "Deep learning crater detection for lunar terrain
relative navigation", AIAA SciTech Forum 2020, and "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", ACC 2020 (LunaNet).
Maass, B., Krüger, H. & Theil, S., "An edge-free, scale-, pose- and illumination-invariant
approach to crater detection for spacecraft navigation", ISPA 2011.
Cheng, Y., Johnson, A. E., Matthies, L. H. & Olson, C. F., "Optical landmark detection for
spacecraft navigation", AAS 03-101, 2003.
Clerc, S., Spigai, M. & Simard-Bilodeau, V., "A crater detection and identification algorithm
for autonomous lunar landing", IFAC ACA 2010.
Fitzgibbon, A., Pilu, M. & Fisher, R., "Direct least square fitting of ellipses", IEEE PAMI
21(5), 1999.
Immerkær, J., "Fast noise variance estimation", CVIU 64(2), 1996.
Fischler, M. A. & Bolles, R. C., "Random sample consensus", CACM 24(6), 1981.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from lunanet.camera import Ellipse
from lunanet.detect.base import normalize_image
from lunanet.errors import ConfigError, ImageError

__all__ = [
    "PARAM_SETS",
    "CraterHypothesis",
    "TrinaryEdgeDetector",
    "TrinaryParams",
    "TrinaryResult",
    "estimate_sun_azimuth",
    "named_params",
    "noise_sigma",
]

_BIG = 1e9


class TrinaryParams(BaseModel):
    """Parameters of :class:`TrinaryEdgeDetector` (pixels, radians or degrees as named).

    The defaults are the values chosen by the documented search
    (``lunanet tune-trinary``, see :mod:`lunanet.detect.trinary_tune`) on training frames at
    standard brightness; see the module docstring for what each step does.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    smooth_sigma_px: float = Field(0.5, ge=0.0, le=10.0)
    local_windows_px: tuple[int, ...] = Field((41, 0), min_length=1, description="one trinary "
                                              "segmentation per entry: 0 = global mean and std "
                                              "(the papers), > 0 = local mean and std over a "
                                              "square window of that side, px")
    k_shadow: float = Field(1.8, gt=0.0, le=5.0)
    k_lit: float = Field(1.8, gt=0.0, le=5.0)
    min_contrast: float = Field(0.01, ge=0.0, description="std of the smoothed image below "
                                "which the frame is featureless (no detections); [0, 1] units")
    min_region_px: int = Field(3, ge=1)
    pair_max_dist: float = Field(2.0, gt=0.0)
    pair_max_angle_deg: float = Field(45.0, gt=0.0, le=90.0)
    pair_max_area_ratio: float = Field(10.0, ge=1.0)
    pairs_per_region: int = Field(3, ge=1)
    canny_low: float = Field(40.0, gt=0.0)
    canny_high: float = Field(100.0, gt=0.0)
    min_half_contrast: float = Field(1.0, ge=0.0, description="anti-sun half-disc mean minus "
                                     "sunward half-disc mean, in image std units")
    min_noise_contrast: float = Field(1.0, ge=0.0, description="half-disc contrast needed, in "
                                      "units of the estimated pixel noise")
    ring_tol: float = Field(0.4, gt=0.0, lt=1.0)
    grad_max_angle_deg: float = Field(60.0, gt=0.0, le=90.0)
    use_polarity: bool = True
    ransac_iters: int = Field(48, ge=1)
    inlier_px: float = Field(1.0, gt=0.0)
    inlier_frac: float = Field(0.06, ge=0.0)
    min_coverage: float = Field(0.45, ge=0.0, le=1.0)
    min_half_coverage: float = Field(0.5, ge=0.0, le=1.0, description="coverage needed in the "
                                     "sunward and in the anti-sun half of the rim (each as a "
                                     "fraction of its half)")
    min_support: float = Field(0.4, ge=0.0)
    ellipse_min_coverage: float = Field(0.7, ge=0.0, le=1.0)
    max_axis_difference: float = Field(0.15, ge=0.0, lt=1.0)
    min_radius_px: float = Field(3.0, ge=0.0)
    max_radius_frac: float = Field(0.5, gt=0.0, description="largest radius, fraction of the "
                                   "smaller image side")

    @model_validator(mode="after")
    def _check(self) -> TrinaryParams:
        if any(int(w) < 0 for w in self.local_windows_px):
            raise ValueError(f"local_windows_px must be >= 0; got {self.local_windows_px}")
        if self.canny_high < self.canny_low:
            raise ValueError(
                f"canny_high ({self.canny_high}) must be >= canny_low ({self.canny_low})"
            )
        return self


#: Named parameter sets: what differs from the :class:`TrinaryParams` defaults.
#:
#: * ``"synthetic"``: the defaults, tuned on rendered training frames (``lunanet tune-trinary``);
#:   what ``TrinaryEdgeDetector()`` and ``get_detector("trinary")`` use.
#: * ``"wac"``: re-tuned on real LROC WAC tiles of the training region (50 W - 80 E, 48
#:   native-scale 256 px tiles, brightness 1.0, sun estimated) by the same two-stage search
#:   and CPU budget (:func:`lunanet.detect.trinary_tune.tune_wac`, every row in
#:   ``benchmarks/results/trinary_tune_wac.json``): F1 0.523 there against 0.481 for the
#:   synthetic set; three trinary segmentations (local 25 and 81 px, global) and looser
#:   pairing and coverage tests. The default for real imagery in
#:   :mod:`lunanet.detect.evaluate_real`.
PARAM_SETS: dict[str, dict[str, object]] = {
    "synthetic": {},
    "wac": {
        "local_windows_px": (25, 81, 0),
        "canny_low": 25.0,
        "canny_high": 75.0,
        "pair_max_dist": 1.5,
        "min_half_contrast": 0.5,
        "min_coverage": 0.3,
    },
}


def named_params(name: str) -> TrinaryParams:
    """The parameter set ``name`` of :data:`PARAM_SETS` as :class:`TrinaryParams`."""
    key = str(name).strip().lower()
    if key not in PARAM_SETS:
        raise ConfigError(f"unknown trinary parameter set {name!r}; accepted: "
                          f"{', '.join(PARAM_SETS)}")
    return TrinaryParams(**PARAM_SETS[key])


@dataclass(frozen=True)
class CraterHypothesis:
    """A shadow/sunlit region pair and the crater it suggests (px)."""

    shadow_label: int
    lit_label: int
    x: float
    y: float
    radius: float


@dataclass(frozen=True, eq=False)
class TrinaryResult:
    """Everything one run of the detector computed (for inspection and tests).

    Attributes
    ----------
    ellipses : list of Ellipse
        The detections.
    sun_azimuth_image_rad : float
        Sun direction used (given or estimated), angle from +x towards +y, in [0, 2 pi).
    sun_estimated : bool
        Whether it was estimated from the image.
    shadow, lit : numpy.ndarray of bool, shape (H, W)
        The trinary classes.
    hypotheses : list of CraterHypothesis
        The paired-region hypotheses, before edge fitting.
    """

    ellipses: list[Ellipse]
    sun_azimuth_image_rad: float
    sun_estimated: bool
    shadow: np.ndarray = field(repr=False)
    lit: np.ndarray = field(repr=False)
    hypotheses: list[CraterHypothesis] = field(default_factory=list, repr=False)


@dataclass(frozen=True)
class _Regions:
    """Connected components of one mask, with the statistics the pairing needs."""

    labels: np.ndarray  # label image (0 = background)
    index: np.ndarray  # kept labels
    area: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    bbox: np.ndarray  # (n, 4): x0, y0, width, height

    def take(self, rows: np.ndarray) -> _Regions:
        return _Regions(self.labels, self.index[rows], self.area[rows], self.cx[rows],
                        self.cy[rows], self.bbox[rows])

    @property
    def radius(self) -> np.ndarray:
        """Half the bounding-box diagonal, px: a size that suits thin crescents too."""
        return 0.5 * np.hypot(self.bbox[:, 2], self.bbox[:, 3])

    def __len__(self) -> int:
        return len(self.index)


def _regions(mask: np.ndarray, min_area: int) -> _Regions:
    n, labels, stats, cent = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    area = stats[1:, cv2.CC_STAT_AREA].astype(float)
    keep = np.flatnonzero(area >= min_area) + 1
    bbox = stats[keep, :4].astype(int)
    return _Regions(labels, keep, area[keep - 1], cent[keep, 0], cent[keep, 1], bbox)


def _extent(regions: _Regions, sx: float, sy: float) -> tuple[np.ndarray, np.ndarray]:
    """Min and max over each kept region's pixel centres of the projection ``x sx + y sy``."""
    n_lab = int(regions.labels.max()) + 1
    lo = np.full(n_lab, np.inf)
    hi = np.full(n_lab, -np.inf)
    ys, xs = np.nonzero(regions.labels)
    lab = regions.labels[ys, xs]
    proj = xs * sx + ys * sy
    np.minimum.at(lo, lab, proj)
    np.maximum.at(hi, lab, proj)
    return lo[regions.index], hi[regions.index]


def estimate_sun_azimuth(
    shadow: _Regions | np.ndarray,
    lit: _Regions | np.ndarray,
    *,
    max_dist: float = 2.0,
    min_area: int = 3,
    bins: int = 72,
) -> float | None:
    """Estimate the sun direction in the image from shadow and sunlit regions.

    Parameters
    ----------
    shadow, lit : numpy.ndarray of bool (H, W), or region sets
        Trinary masks.
    max_dist : float
        Sunlit regions within ``max_dist * (r_shadow + r_lit)`` of a shadow region vote
        (``r``: half the bounding-box diagonal).
    min_area : int
        Smallest region, px.
    bins : int
        Bins of the circular histogram of offsets (smoothed with a 3-bin circular kernel).

    Returns
    -------
    float or None
        Angle from +x towards +y (rad, in [0, 2 pi)) of the direction towards the sun, or
        ``None`` when no shadow region has a sunlit neighbour.

    Notes
    -----
    A crater's shadow lies on its sunward side and its lit wall on the other, so shadow ->
    sunlit offsets point away from the sun; neighbouring craters add votes in random
    directions, which the histogram peak ignores.
    """
    s = shadow if isinstance(shadow, _Regions) else _regions(shadow, min_area)
    li = lit if isinstance(lit, _Regions) else _regions(lit, min_area)
    if len(s) == 0 or len(li) == 0:
        return None
    dx = li.cx[None, :] - s.cx[:, None]
    dy = li.cy[None, :] - s.cy[:, None]
    dist = np.hypot(dx, dy)
    reach = max_dist * (s.radius[:, None] + li.radius[None, :])
    ok = (dist <= reach) & (dist > 0)
    if not np.any(ok):
        return None
    w = np.minimum(s.area[:, None], li.area[None, :]) * (1.0 - dist / (reach + 1e-9))
    ang = np.mod(np.arctan2(dy[ok], dx[ok]), 2 * np.pi)
    hist = np.bincount((ang / (2 * np.pi) * bins).astype(int) % bins, weights=w[ok], minlength=bins)
    smooth = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
    k = int(np.argmax(smooth))
    # Refine inside the peak: weighted circular mean of the votes within +-1.5 bins.
    centre = (k + 0.5) * 2 * np.pi / bins
    near = np.abs(np.angle(np.exp(1j * (ang - centre)))) <= 1.5 * 2 * np.pi / bins
    anti = np.angle(np.sum(w[ok][near] * np.exp(1j * ang[near])))
    return float(np.mod(anti + np.pi, 2 * np.pi))


def _circles_from_triples(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circumcircles of point triples ``(n, 3, 2)``: centres x, y and radii (NaN if collinear)."""
    ax, ay = p[:, 0, 0], p[:, 0, 1]
    bx, by = p[:, 1, 0], p[:, 1, 1]
    cx, cy = p[:, 2, 0], p[:, 2, 1]
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
        r = np.hypot(ax - ux, ay - uy)
    bad = np.abs(d) < 1e-9
    ux[bad] = uy[bad] = r[bad] = np.nan
    return ux, uy, r


def _fit_circle(pts: np.ndarray) -> tuple[float, float, float] | None:
    """Algebraic least-squares circle (Kasa): minimises ``sum (x^2 + y^2 + D x + E y + F)^2``.

    Points are centred first for conditioning; ``None`` when they are degenerate (collinear).
    """
    m = pts.mean(axis=0)
    u, v = pts[:, 0] - m[0], pts[:, 1] - m[1]
    z = u * u + v * v
    # Centred points: sum u = sum v = 0, so the normal equations decouple into a 2x2 system
    # for (D, E) and F = -mean(z).
    suu, suv, svv = float(u @ u), float(u @ v), float(v @ v)
    suz, svz = float(u @ z), float(v @ z)
    det = suu * svv - suv * suv
    if not det > 1e-12 * max(suu * svv, 1e-300):
        return None
    d = -(svv * suz - suv * svz) / det
    e = -(suu * svz - suv * suz) / det
    f = -float(z.mean())
    cx, cy = -d / 2, -e / 2
    r2 = cx * cx + cy * cy - f
    if not (np.isfinite(r2) and r2 > 0):
        return None
    return float(cx + m[0]), float(cy + m[1]), float(np.sqrt(r2))


def _fit_ellipse_direct(pts: np.ndarray) -> Ellipse | None:
    """Direct least-squares ellipse (Fitzgibbon et al. 1999 via ``cv2.fitEllipseDirect``)."""
    if len(pts) < 6:
        return None
    (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts.astype(np.float32))
    if not (np.all(np.isfinite([cx, cy, w, h, ang])) and w > 0 and h > 0):
        return None
    theta = np.radians(ang)  # RotatedRect: w is the full axis at `ang` deg from +x towards +y
    a, b = 0.5 * w, 0.5 * h
    if b > a:
        a, b = b, a
        theta += np.pi / 2
    return Ellipse(float(cx), float(cy), float(a), float(b), float(np.mod(theta, np.pi)))


def _coverage(angles: np.ndarray, az: float, bins: int = 24) -> tuple[float, float]:
    """Angular coverage of rim points seen from the centre: whole rim and the poorer half.

    The rim is cut into ``bins`` equal sectors aligned with the sun direction ``az``, so that
    the first half of them is the sunward half. Returns the fraction of sectors holding at
    least one point, and the smaller of that fraction in the sunward and in the anti-sun half.
    """
    if len(angles) == 0:
        return 0.0, 0.0
    k = (np.mod(angles - az + np.pi / 2, 2 * np.pi) * (bins / (2 * np.pi))).astype(int) % bins
    hit = np.bincount(k, minlength=bins) > 0
    half = bins // 2
    n_sun, n_anti = int(np.count_nonzero(hit[:half])), int(np.count_nonzero(hit[half:]))
    return (n_sun + n_anti) / bins, min(n_sun, n_anti) / half


class TrinaryEdgeDetector:
    """Crater detector by trinary thresholding, shadow/sunlit pairing and edge ellipse fits.

    Parameters
    ----------
    params : TrinaryParams or str, optional
        All parameters, or the name of a set of :data:`PARAM_SETS` (``"synthetic"``, the
        default, or ``"wac"``, tuned on real WAC imagery).
    seed : int
        Seed of the RANSAC sampling; the same image gives the same detections.
    **overrides
        Individual parameters, e.g. ``TrinaryEdgeDetector(k_shadow=1.2)``.

    See the module docstring for the design and the references.
    """

    name = "trinary"
    uses_sun = True

    def __init__(self, params: TrinaryParams | str | None = None, *, seed: int = 0,
                 **overrides):
        self.params_name: str | None = None
        if isinstance(params, str):
            self.params_name = str(params).strip().lower()
            params = named_params(params)
        elif params is None:
            self.params_name = "synthetic"
        try:
            base = params if params is not None else TrinaryParams()
            self.params = TrinaryParams(**{**base.model_dump(), **overrides}) if overrides else base
        except ValidationError as exc:
            raise ConfigError(f"invalid trinary detector parameter: {exc}") from None
        if overrides:
            self.params_name = None if self.params_name is None else \
                f"{self.params_name}+overrides"
        self.seed = int(seed)

    def __repr__(self) -> str:
        return f"TrinaryEdgeDetector({self.params!r}, seed={self.seed})"

    # -- public API ---------------------------------------------------------------------------

    def detect(
        self, image: np.ndarray, *, sun_azimuth_image_rad: float | None = None
    ) -> list[Ellipse]:
        """Crater rims in a grayscale image.

        Parameters
        ----------
        image : numpy.ndarray, shape (H, W)
            uint8, uint16, or float in [0, 1] (see :func:`lunanet.detect.base.image_to_float`);
            16-bit data are scaled by the bit depth they use and isolated hot or dead pixels
            are replaced first (:func:`lunanet.detect.base.prepare_image`).
        sun_azimuth_image_rad : float, optional
            Direction towards the sun in the image, angle from +x towards +y (rad). Estimated
            from the image when not given.

        Returns
        -------
        list of Ellipse
            Rim ellipses ``(x, y, a, b, theta)`` in pixels, best supported first.
        """
        return self.analyze(image, sun_azimuth_image_rad=sun_azimuth_image_rad).ellipses

    def analyze(
        self, image: np.ndarray, *, sun_azimuth_image_rad: float | None = None
    ) -> TrinaryResult:
        """Like :meth:`detect`, returning the intermediate products too."""
        # the data's real range, isolated hot/dead pixels replaced (detect.base.prepare_image)
        img = normalize_image(image)
        if sun_azimuth_image_rad is not None:
            az = float(sun_azimuth_image_rad)
            if not np.isfinite(az):
                raise ImageError(f"sun_azimuth_image_rad must be finite; got {az}")
        p = self.params
        smooth = (
            cv2.GaussianBlur(img, (0, 0), p.smooth_sigma_px, borderType=cv2.BORDER_REFLECT)
            if p.smooth_sigma_px > 0
            else img
        )
        mu, sd = float(smooth.mean()), float(smooth.std())
        empty_mask = np.zeros(img.shape, dtype=bool)
        if sd < p.min_contrast:
            return TrinaryResult([], float(np.mod(sun_azimuth_image_rad or 0.0, 2 * np.pi)),
                                 sun_azimuth_image_rad is None, empty_mask, empty_mask)
        # One trinary segmentation per window (scale); hypotheses from all of them.
        scales = []
        for win in p.local_windows_px:
            shadow_mask, lit_mask = self._trinary(smooth, mu, sd, int(win))
            scales.append((shadow_mask, lit_mask, _regions(shadow_mask, p.min_region_px),
                           _regions(lit_mask, p.min_region_px)))
        shadow_mask, lit_mask, shadow, lit = scales[0]

        estimated = sun_azimuth_image_rad is None
        if estimated:
            az_est = estimate_sun_azimuth(shadow, lit, max_dist=p.pair_max_dist)
            if az_est is None:
                return TrinaryResult([], 0.0, True, shadow_mask, lit_mask)
            az = az_est
        az = float(np.mod(az, 2 * np.pi))

        hyps = [h for _, _, s_reg, l_reg in scales for h in self._hypotheses(s_reg, l_reg, az)]
        if hyps:
            hx = np.array([h.x for h in hyps])
            hy = np.array([h.y for h in hyps])
            hr = np.array([h.radius for h in hyps])
            contrast = _half_contrasts(smooth, hx, hy, hr, az)
            need = max(p.min_half_contrast * sd, p.min_noise_contrast * noise_sigma(img))
            hyps = [h for h, c in zip(hyps, contrast, strict=True) if c >= need]
        if not hyps:
            return TrinaryResult([], az, estimated, shadow_mask, lit_mask, hyps)
        ellipses = self._fit_rims(smooth, hyps, az)
        return TrinaryResult(ellipses, az, estimated, shadow_mask, lit_mask, hyps)

    # -- steps --------------------------------------------------------------------------------

    def _trinary(
        self, smooth: np.ndarray, mu: float, sd: float, window: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Shadow and sunlit masks, with global (``window == 0``) or local statistics (step 2)."""
        p = self.params
        if window > 0:
            # Local mean and std over a square window (box filters: constant cost per pixel;
            # the std is floored at min_contrast so that flat patches do not amplify noise).
            win = (window, window)
            mu_loc = cv2.boxFilter(smooth, -1, win, borderType=cv2.BORDER_REFLECT)
            sq = cv2.boxFilter(smooth * smooth, -1, win, borderType=cv2.BORDER_REFLECT)
            dev = smooth - mu_loc
            sd_loc = np.sqrt(np.maximum(sq - mu_loc * mu_loc, p.min_contrast**2))
            return dev < -p.k_shadow * sd_loc, dev > p.k_lit * sd_loc
        return smooth < mu - p.k_shadow * sd, smooth > mu + p.k_lit * sd

    def _hypotheses(
        self, shadow: _Regions, lit: _Regions, az: float
    ) -> list[CraterHypothesis]:
        """Pair shadow regions with sunlit regions on their anti-sun side (steps 4 and 5)."""
        p = self.params
        if len(shadow) == 0 or len(lit) == 0:
            return []
        sx, sy = np.cos(az), np.sin(az)  # towards the sun
        dx = lit.cx[None, :] - shadow.cx[:, None]
        dy = lit.cy[None, :] - shadow.cy[:, None]
        rsum = shadow.radius[:, None] + lit.radius[None, :]
        si, li = np.nonzero(dx * dx + dy * dy <= (p.pair_max_dist * rsum) ** 2)
        if len(si) == 0:
            return []
        dx, dy, rs = dx[si, li], dy[si, li], rsum[si, li]
        dist = np.hypot(dx, dy)
        along = -(dx * sx + dy * sy)  # component away from the sun
        across = np.abs(-dx * sy + dy * sx)
        angle = np.arctan2(across, along)
        ratio = np.maximum(shadow.area[si], lit.area[li]) / np.minimum(shadow.area[si],
                                                                        lit.area[li])
        ok = (along > 0) & (angle <= np.radians(p.pair_max_angle_deg))
        ok &= ratio <= p.pair_max_area_ratio
        si, li = si[ok], li[ok]
        if len(si) == 0:
            return []
        # Candidate pairs: each region's n cheapest admissible partners, from either side (a
        # large crater's shadow crescent also neighbours small lit patches on its own floor,
        # so a strict one-to-one assignment would often pick the wrong partner).
        cost = (dist / rs + angle + 0.25 * np.log(ratio))[ok]
        n = p.pairs_per_region
        keep = (_rank_within(si, cost) < n) | (_rank_within(li, cost) < n)
        si, li = si[keep], li[keep]
        # Extents along the sun direction: sunward end of the shadow, anti-sun end of the lit
        # (pixel edges, half a pixel beyond the centres) are the two rims.
        _, s_hi = _extent(shadow, sx, sy)
        l_lo, _ = _extent(lit, sx, sy)
        top, bottom = s_hi[si] + 0.5, l_lo[li] - 0.5
        radius = 0.5 * (top - bottom)
        mid_along = 0.5 * (top + bottom)
        a_s, a_l = shadow.area[si], lit.area[li]
        cxm = (a_s * shadow.cx[si] + a_l * lit.cx[li]) / (a_s + a_l)
        cym = (a_s * shadow.cy[si] + a_l * lit.cy[li]) / (a_s + a_l)
        across_c = -cxm * sy + cym * sx
        x = mid_along * sx - across_c * sy
        y = mid_along * sy + across_c * sx
        return [
            CraterHypothesis(int(shadow.index[i]), int(lit.index[j]), float(xx), float(yy),
                             float(rr))
            for i, j, xx, yy, rr in zip(si, li, x, y, radius, strict=True)
            if rr > 0
        ]

    def _fit_rims(
        self, smooth: np.ndarray, hyps: list[CraterHypothesis], az: float
    ) -> list[Ellipse]:
        """Edges around each hypothesis, RANSAC circle, ellipse refinement, limits (6-8)."""
        p = self.params
        img8 = np.clip(smooth * 255.0 + 0.5, 0, 255).astype(np.uint8)
        edges = cv2.Canny(img8, p.canny_low, p.canny_high, L2gradient=True)
        if not edges.any():
            return []
        gx_img = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
        gy_img = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
        h, w = smooth.shape
        sx, sy = np.cos(az), np.sin(az)
        cos_grad = np.cos(np.radians(p.grad_max_angle_deg))
        rng = np.random.default_rng(self.seed)
        r_max = p.max_radius_frac * min(smooth.shape)
        found: list[tuple[float, Ellipse]] = []
        tried = np.empty((len(hyps), 3))
        n_tried = 0
        for hyp in hyps:
            r0 = hyp.radius
            # Near-identical hypotheses (shared regions) would fit the same rim: try once.
            t = tried[:n_tried]
            if n_tried and np.any((np.abs(t[:, 0] - hyp.x) <= 0.15 * t[:, 2])
                                  & (np.abs(t[:, 1] - hyp.y) <= 0.15 * t[:, 2])
                                  & (np.abs(t[:, 2] - r0) <= 0.15 * t[:, 2])):
                continue
            tried[n_tried] = (hyp.x, hyp.y, r0)
            n_tried += 1
            if r0 > r_max * (1 + p.ring_tol) or r0 < p.min_radius_px * (1 - p.ring_tol):
                continue
            reach = (1 + p.ring_tol) * r0
            x0, x1 = max(int(hyp.x - reach), 0), min(int(hyp.x + reach) + 2, w)
            y0, y1 = max(int(hyp.y - reach), 0), min(int(hyp.y + reach) + 2, h)
            if x1 <= x0 or y1 <= y0:
                continue
            ey, ex = np.nonzero(edges[y0:y1, x0:x1])
            ey, ex = ey + y0, ex + x0
            dx, dy = ex - hyp.x, ey - hyp.y
            d = np.hypot(dx, dy)
            sel = np.abs(d - r0) <= p.ring_tol * r0
            if np.count_nonzero(sel) < 3:
                continue
            ex, ey, dx, dy, d = ex[sel], ey[sel], dx[sel], dy[sel], np.maximum(d[sel], 1e-9)
            gx, gy = gx_img[ey, ex].astype(np.float64), gy_img[ey, ex].astype(np.float64)
            ux, uy = dx / d, dy / d
            radial = (gx * ux + gy * uy) / (np.hypot(gx, gy) + 1e-12)
            good = np.abs(radial) >= cos_grad
            if p.use_polarity:
                good &= radial * (ux * sx + uy * sy) >= 0.0
            n_good = np.count_nonzero(good)
            if n_good < max(3, p.min_support * 2 * np.pi * (1 - p.ring_tol) * r0):
                continue  # too few candidates for the support any fit needs
            # Inliers are a subset of the candidates: if these do not cover enough of the rim
            # (seen from the hypothesis), no fit will; skip the RANSAC.
            cover, half = _coverage(np.arctan2(dy[good], dx[good]), az)
            if cover < p.min_coverage or half < p.min_half_coverage:
                continue
            pts = np.stack([ex[good], ey[good]], axis=1).astype(np.float64)
            fit = self._ransac_circle(pts, hyp, rng, az)
            if fit is None:
                continue
            score, ell = fit
            if ell.radius < p.min_radius_px or ell.radius > r_max:
                continue
            if (ell.a - ell.b) / ell.a > p.max_axis_difference:
                continue
            found.append((score, ell))
        return _merge(found)

    def _ransac_circle(
        self, pts: np.ndarray, hyp: CraterHypothesis, rng: np.random.Generator, az: float
    ) -> tuple[float, Ellipse] | None:
        p = self.params
        n = len(pts)
        r0 = hyp.radius
        it = p.ransac_iters
        trip = rng.integers(0, n, size=(it, 3))  # repeated points give no circle (NaN)
        cx, cy, r = _circles_from_triples(pts[trip])
        # Plausible circles only: near the hypothesis in position and size.
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (np.abs(r - r0) <= p.ring_tol * r0)
            ok &= np.hypot(cx - hyp.x, cy - hyp.y) <= p.ring_tol * r0
        if not np.any(ok):
            return None
        cx, cy, r = cx[ok], cy[ok], r[ok]
        tol = np.maximum(p.inlier_px, p.inlier_frac * r)
        res = np.abs(np.hypot(pts[None, :, 0] - cx[:, None], pts[None, :, 1] - cy[:, None])
                     - r[:, None])
        inl = res <= tol[:, None]
        best = int(np.argmax(inl.sum(axis=1)))
        in_pts = pts[inl[best]]
        if len(in_pts) < 3:
            return None
        x, y, rr = cx[best], cy[best], r[best]
        for _ in range(2):  # refit on the inliers, re-select the inliers around the refit
            fit = _fit_circle(in_pts)
            if fit is None:
                return None
            x, y, rr = fit
            res = np.abs(np.hypot(pts[:, 0] - x, pts[:, 1] - y) - rr)
            in_pts = pts[res <= max(p.inlier_px, p.inlier_frac * rr)]
            if len(in_pts) < 3:
                return None
        cover, half = _coverage(np.arctan2(in_pts[:, 1] - y, in_pts[:, 0] - x), az)
        support = len(in_pts) / (2 * np.pi * rr)
        # A rim shows on both sides: the shadow edge sunward, the lit wall's edge opposite.
        if cover < p.min_coverage or support < p.min_support or half < p.min_half_coverage:
            return None
        ell: Ellipse | None = None
        if cover >= p.ellipse_min_coverage:
            e = _fit_ellipse_direct(in_pts)
            if (e is not None and (e.a - e.b) / e.a <= p.max_axis_difference
                    and np.hypot(e.x - x, e.y - y) <= 0.25 * rr
                    and abs(e.radius - rr) <= 0.25 * rr):
                ell = e
        if ell is None:
            ell = Ellipse(x, y, rr, rr, 0.0)
        return cover * min(support, 1.0), ell


_LAPLACE_PAIR = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float32)


def noise_sigma(img: np.ndarray) -> float:
    """Standard deviation of the pixel noise of an image (Immerkær 1996), same units as ``img``.

    ``sigma = sqrt(pi / 2) / (6 (W - 2) (H - 2)) * sum |img * N|`` with ``N`` the difference of
    two Laplacians, which cancels smooth image structure and keeps the noise.
    """
    resp = cv2.filter2D(img.astype(np.float32), -1, _LAPLACE_PAIR)[1:-1, 1:-1]
    h, w = img.shape
    return float(np.sqrt(np.pi / 2) * np.abs(resp).sum() / (6.0 * (w - 2) * (h - 2)))


def _rank_within(group: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Rank (0 = cheapest) of each element's ``cost`` among the elements of its ``group``."""
    order = np.lexsort((cost, group))
    g = group[order]
    start = np.r_[0, np.flatnonzero(np.diff(g)) + 1]
    first = np.repeat(start, np.diff(np.r_[start, len(g)]))
    rank = np.empty(len(group), dtype=int)
    rank[order] = np.arange(len(g)) - first
    return rank


def _half_disc_template(n_r: int = 4, n_a: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (unit disc of radius 0.9) in the half towards +x and the half towards -x."""
    rad = 0.9 * (np.arange(n_r) + 0.5) / n_r
    ang = (np.arange(n_a) + 0.5) / n_a * np.pi - np.pi / 2  # (-pi/2, pi/2): the +x half
    rr, aa = np.meshgrid(rad, ang, indexing="ij")
    w = rr.ravel()  # area weight of a polar sample ~ its radius
    pts = np.stack([rr.ravel() * np.cos(aa.ravel()), rr.ravel() * np.sin(aa.ravel())], axis=1)
    return pts, w / w.sum()


_TEMPLATE, _TEMPLATE_W = _half_disc_template()


def _half_contrasts(
    img: np.ndarray, x: np.ndarray, y: np.ndarray, r: np.ndarray, az: float
) -> np.ndarray:
    """Mean of the anti-sun half of the disc ``0.9 r`` minus the mean of its sunward half.

    Vectorised over hypotheses with a fixed polar sampling (4 radii x 12 angles per half,
    area-weighted, nearest pixel); samples outside the image are left out.
    """
    if len(x) == 0:
        return np.empty(0)
    h, w = img.shape
    c, s = np.cos(az), np.sin(az)
    rot = np.array([[c, -s], [s, c]])
    off = _TEMPLATE @ rot.T  # sunward half, unit radius
    out = []
    for sign in (-1.0, 1.0):  # anti-sun half first, then sunward
        px = x[:, None] + sign * r[:, None] * off[None, :, 0]
        py = y[:, None] + sign * r[:, None] * off[None, :, 1]
        ix, iy = np.rint(px).astype(int), np.rint(py).astype(int)
        ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        val = img[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)]
        wt = np.where(ok, _TEMPLATE_W[None, :], 0.0)
        tot = wt.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out.append(np.where(tot > 0, (wt * val).sum(axis=1) / tot, np.nan))
    diff = out[0] - out[1]
    return np.where(np.isfinite(diff), diff, -np.inf)


def _merge(found: list[tuple[float, Ellipse]]) -> list[Ellipse]:
    """Drop duplicates (centres within 0.5 r, radii within 25 %), best score first."""
    if not found:
        return []
    order = sorted(range(len(found)), key=lambda i: -found[i][0])
    arr = np.array([found[i][1].as_array() for i in order])
    r = np.sqrt(arr[:, 2] * arr[:, 3])
    kept: list[int] = []
    for i in range(len(arr)):
        if kept:
            k = np.asarray(kept)
            rm = np.maximum(r[k], r[i])
            dup = (np.hypot(arr[k, 0] - arr[i, 0], arr[k, 1] - arr[i, 1]) <= 0.5 * rm) & (
                np.abs(r[k] - r[i]) <= 0.25 * rm
            )
            if dup.any():
                continue
        kept.append(i)
    return [found[order[i]][1] for i in kept]
