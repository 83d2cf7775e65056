"""From a crater-rim probability map to crater ellipses.

The steps follow LunaNet (Downes, Steiner & How 2020): threshold the network output (paper:
0.9), thin the rims, find contours, drop detections that are too small (paper: 3 px), fit an
ellipse to each contour, and keep only near-circular ellipses (paper: major and minor axes
differ by at most 15%). Two steps are added and documented here because the paper's text leaves
them implicit, and two candidate sources are added because the paper's contours miss craters
that the network has drawn (measured in ``benchmarks/bench_postprocess.py``):

* **Thinning** is a morphological skeleton by default (``thinning="skeleton"``), so a closed
  rim becomes a one-pixel ring on its centre line; ``"erode"`` (the paper's word) erodes the
  binary rims with a 3x3 cross ``erode_iterations`` times instead, and ``"none"`` keeps them.
* **Duplicates are merged.** A closed ring gives two contours (its outer boundary and the
  boundary of its hole); after skeleton thinning both lie on the centre line and fit the same
  ellipse. Ellipses whose centres are within ``max(merge_center_px, merge_center_frac * r)``
  and whose mean radii differ by at most ``merge_radius_frac`` are one crater; the group is
  replaced by the point-count-weighted mean of its members.
* **Bad fits are dropped.** A contour that is not an ellipse (two touching rims traced as one,
  a ridge, a spur) still fits *some* ellipse; fits whose mean distance from the contour
  points exceeds ``max_residual_px`` are rejected.
* **Rims are also traced outward from crater floors** (``hole_fit``, on by default). The
  contour step fails where the network's rim bands are a few pixels thick: a small crater's
  skeleton is a jagged polygon whose fit is too eccentric, and touching rims (or a spur to a
  neighbour) join into one contour that no ellipse fits. A crater floor, though, is an
  enclosed region below the threshold. From each such region (4-connected, not touching the
  frame edge) ``hole_rays`` rays are cast from its centroid; on each ray the rim band is the
  first stretch above the threshold, its ends located to sub-pixel precision by linear
  interpolation, and its midpoint is a rim point. Rays whose band is wider than
  ``max(hole_max_band_px, hole_max_band_frac * r)`` (they ran along a touching rim) are
  dropped; with at least ``hole_min_valid`` of the rays kept, an ellipse is fitted to the
  midpoints and must pass the same residual, size and eccentricity tests as a contour fit.
  The floors are also found at the thresholds in
  ``hole_extra_thresholds`` (higher ones thin the bands, which opens the floors of small
  craters and separates touching rims) and, with ``hole_close_px``, after dilating the rim
  map (floors behind gaps in broken rims). A later pass skips floors an earlier one has
  already explained. Rays start from the last sample inside the floor, so the rings of small
  craters lying on a big crater's floor do not stop them.
* **Big broken rims are found from skeleton arcs** (``arc_fit``). Junctions are cut out of
  the skeleton; each remaining arc of at least ``arc_min_length_px`` pixels gets a circle
  fit, and circles of radius at least ``arc_min_radius_px`` are refined by rays that take
  the band nearest the circle, then fitted and tested as above.
* Floor and arc fits take precedence over contour fits of the same crater in the merge; a
  contour fit is kept only where neither explains it. ``hole_fit=False`` gives the paper's
  pipeline alone.

* **Oblique frames** (issue 27): with the frame's pose known (``view``, a
  :class:`lunanet.camera.SurfaceView` from the star tracker and the filter's prior), the
  ``max_axis_difference`` limit applies to each ellipse mapped onto the ground plane under its
  centre (``H^T A H``, ``H`` that plane's homography to the image): a true rim, a circle on
  the ground, passes however foreshortened it looks (up to ~cos of the emission angle), while
  an ellipse no ground circle makes there (round in the image, or flattened across the tilt)
  still fails. Without a view (every nadir run) the paper's image rule applies, bit for bit.
  LunaNet goes further for oblique frames: it detects on their rectified view
  (:mod:`lunanet.detect.rectify`).

All sizes are in pixels of the probability map; image coordinates have x to the right, y down
and pixel centres at integers.

References
----------
Downes, L. M., Steiner, T. J. & How, J. P., "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", ACC 2020.
Fitzgibbon, A., Pilu, M. & Fisher, R., "Direct least square fitting of ellipses", IEEE PAMI
21(5), 1999 (the fit behind ``cv2.fitEllipseDirect``).
Zhang, T. Y. & Suen, C. Y., "A fast parallel algorithm for thinning digital patterns",
CACM 27(3), 1984 (the skeleton of ``skimage.morphology.skeletonize``).
Halíř, R. & Flusser, J., "Numerically stable direct least squares fitting of ellipses",
WSCG 1998 (the batched fit of :func:`fit_ellipses_batched`).
Kåsa, I., "A circle fitting procedure and its error analysis", IEEE Trans. Instrum. Meas.
25(1), 1976 (the algebraic circle fit of the arcs).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from lunanet.camera import Ellipse, SurfaceView
from lunanet.errors import ConfigError, ImageError

__all__ = ["PostprocessConfig", "axis_difference", "fit_ellipse", "fit_ellipses_batched",
           "merge_duplicates", "merge_scales", "probability_to_ellipses", "rescale_ellipses"]

_THINNING = ("skeleton", "erode", "none")


@dataclass(frozen=True)
class PostprocessConfig:
    """Parameters of :func:`probability_to_ellipses`; defaults are the paper's where it has one.

    Parameters
    ----------
    threshold : float
        Rim probability above which a pixel is a rim pixel, in (0, 1) (paper: 0.9).
    thinning : {"skeleton", "erode", "none"}
        How rims are thinned before contours are traced (see the module docstring).
    erode_iterations : int
        3x3-cross erosions when ``thinning="erode"``.
    min_radius_px : float
        Detections with mean radius ``sqrt(a b)`` below this are dropped, px (paper: 3).
    max_radius_px : float or None
        Detections with mean radius above this are dropped, px (None: no limit).
    max_axis_difference : float
        Keep an ellipse only when ``(a - b) / a <= max_axis_difference`` (paper: 0.15).
    min_points : int
        Contours with fewer points are skipped (an ellipse fit needs at least 5).
    max_residual_px : float
        Largest accepted mean distance of the fitted points (contour pixels, or rim points
        of the floor and arc steps) from their ellipse, px.
    merge_center_px, merge_center_frac, merge_radius_frac : float
        Duplicate test: centres within ``max(merge_center_px, merge_center_frac * r)`` px and
        mean radii within ``merge_radius_frac`` (relative to the larger).
    hole_fit : bool
        Also trace rims outward from enclosed floors (module docstring; not in the paper).
        False gives the paper's contour pipeline alone.
    hole_extra_thresholds : tuple of float
        Further thresholds, each in (0, 1), at which floors are also found (one equal to
        ``threshold`` adds nothing).
    hole_rays : int
        Rays cast per floor (>= 8).
    hole_min_valid : float
        Fraction of the rays that must cross a clean rim band, in (0, 1].
    hole_max_band_px, hole_max_band_frac : float
        Widest accepted rim band on a ray: ``max(hole_max_band_px, hole_max_band_frac * r)``
        px, ``r`` the floor's equivalent radius.
    hole_close_px : tuple of int
        Further passes at ``threshold`` in which the rim map is first dilated by a disc of
        each radius (px), so that floors behind rims broken by gaps up to about twice that
        width are found too; the rays still read the undilated map.
    """

    threshold: float = 0.9
    thinning: str = "skeleton"
    erode_iterations: int = 1
    min_radius_px: float = 3.0
    max_radius_px: float | None = None
    max_axis_difference: float = 0.15
    min_points: int = 8
    max_residual_px: float = 1.5
    merge_center_px: float = 2.0
    merge_center_frac: float = 0.25
    merge_radius_frac: float = 0.25
    hole_fit: bool = True
    hole_extra_thresholds: tuple[float, ...] = (0.6, 0.8, 0.9)
    hole_rays: int = 48
    hole_min_valid: float = 0.6
    hole_max_band_px: float = 4.0
    hole_max_band_frac: float = 0.8
    hole_close_px: tuple[int, ...] = ()
    arc_fit: bool = True
    arc_min_radius_px: float = 8.0
    arc_min_length_px: int = 12
    arc_max_candidates: int = 64

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ConfigError(f"threshold must be in (0, 1); got {self.threshold}")
        if self.thinning not in _THINNING:
            raise ConfigError(f"thinning must be one of {_THINNING}; got {self.thinning!r}")
        if int(self.erode_iterations) != self.erode_iterations or self.erode_iterations < 0:
            raise ConfigError(f"erode_iterations must be >= 0; got {self.erode_iterations}")
        if not self.min_radius_px >= 0:
            raise ConfigError(f"min_radius_px must be >= 0; got {self.min_radius_px}")
        if self.max_radius_px is not None and not self.max_radius_px > self.min_radius_px:
            raise ConfigError(
                f"max_radius_px must exceed min_radius_px; got {self.max_radius_px}"
            )
        if not 0.0 <= self.max_axis_difference < 1.0:
            raise ConfigError(
                f"max_axis_difference must be in [0, 1); got {self.max_axis_difference}"
            )
        if int(self.min_points) != self.min_points or self.min_points < 5:
            raise ConfigError(f"min_points must be a whole number >= 5; got {self.min_points}")
        for name in ("max_residual_px", "merge_center_px", "merge_center_frac",
                     "merge_radius_frac"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0; got {getattr(self, name)}")
        extra = tuple(float(t) for t in self.hole_extra_thresholds)
        if not all(0.0 < t < 1.0 for t in extra):
            raise ConfigError(f"hole_extra_thresholds must each be in (0, 1); got {extra}")
        object.__setattr__(self, "hole_extra_thresholds", extra)  # lists from JSON
        close = tuple(int(c) for c in self.hole_close_px)
        if any(c != c0 or c < 1 for c, c0 in zip(close, self.hole_close_px, strict=True)):
            raise ConfigError(f"hole_close_px must be whole numbers >= 1; got "
                              f"{self.hole_close_px}")
        object.__setattr__(self, "hole_close_px", close)
        if int(self.arc_min_length_px) != self.arc_min_length_px or self.arc_min_length_px < 5:
            raise ConfigError(f"arc_min_length_px must be a whole number >= 5; got "
                              f"{self.arc_min_length_px}")
        if int(self.arc_max_candidates) != self.arc_max_candidates or self.arc_max_candidates < 1:
            raise ConfigError(f"arc_max_candidates must be a whole number >= 1; got "
                              f"{self.arc_max_candidates}")
        if not self.arc_min_radius_px > 0:
            raise ConfigError(f"arc_min_radius_px must be > 0; got {self.arc_min_radius_px}")
        if int(self.hole_rays) != self.hole_rays or self.hole_rays < 8:
            raise ConfigError(f"hole_rays must be a whole number >= 8; got {self.hole_rays}")
        if not 0.0 < self.hole_min_valid <= 1.0:
            raise ConfigError(f"hole_min_valid must be in (0, 1]; got {self.hole_min_valid}")
        for name in ("hole_max_band_px", "hole_max_band_frac"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0; got {getattr(self, name)}")

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def fit_ellipse(points: np.ndarray) -> tuple[Ellipse, float] | None:
    """Least-squares ellipse through pixel points and its mean geometric residual.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        ``(x, y)`` pixel coordinates, N >= 5.

    Returns
    -------
    (Ellipse, float) or None
        The ellipse ``(x, y, a, b, theta)`` (a >= b, theta in [0, pi) from +x towards +y) and
        the mean distance of the points from it in px (approximated by
        ``|sqrt(q) - 1| * sqrt(a b)`` with ``q`` the normalised quadratic form), or ``None``
        when the points do not determine a real ellipse.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    if len(pts) < 5:
        return None
    (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts)
    if not (np.isfinite(cx) and np.isfinite(cy) and np.isfinite(w) and np.isfinite(h)):
        return None
    if w <= 0 or h <= 0:
        return None
    # OpenCV's RotatedRect: `w` is the full axis along direction `ang` degrees from +x to +y.
    theta = np.radians(ang)
    a, b = 0.5 * w, 0.5 * h
    if b > a:
        a, b = b, a
        theta += np.pi / 2
    theta = float(np.mod(theta, np.pi))
    c, s = np.cos(theta), np.sin(theta)
    d = pts.astype(np.float64) - [cx, cy]
    u = d[:, 0] * c + d[:, 1] * s
    v = -d[:, 0] * s + d[:, 1] * c
    q = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    residual = float(np.mean(np.abs(q - 1.0)) * np.sqrt(a * b))
    try:
        ell = Ellipse(float(cx), float(cy), float(a), float(b), theta)
    except ValueError:
        return None
    return ell, residual


def fit_ellipses_batched(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direct least-squares ellipse fits of many point sets at once.

    The numerically stable form of Fitzgibbon's fit by Halír & Flusser (1998), batched with
    numpy; the same fit as :func:`fit_ellipse` (``cv2.fitEllipseDirect``) without a Python
    call per set.

    Parameters
    ----------
    points : numpy.ndarray, shape (K, N, 2)
        ``(x, y)`` pixel coordinates of K point sets of at most N points.
    mask : numpy.ndarray of bool, shape (K, N)
        Which points of each set count (at least 5 for a fit).

    Returns
    -------
    ellipses : numpy.ndarray, shape (K, 5)
        ``(x, y, a, b, theta)`` with ``a >= b``, NaN rows where no real ellipse was found.
    residual : numpy.ndarray, shape (K,)
        Mean distance of the counted points from each ellipse, px (as in :func:`fit_ellipse`).
    """
    from lunanet.camera import ellipses_from_conics

    pts = np.asarray(points, dtype=float)
    w = np.asarray(mask, dtype=float)
    k = pts.shape[0]
    n = w.sum(axis=1)
    out = np.full((k, 5), np.nan)
    res = np.full(k, np.nan)
    good = n >= 5
    if not good.any():
        return out, res
    pts, w, n = pts[good], w[good], n[good]
    # Normalise each set (centre, scale) for conditioning.
    mean = (pts * w[..., None]).sum(axis=1) / n[:, None]
    d = pts - mean[:, None, :]
    scale = np.sqrt((w * (d**2).sum(axis=2)).sum(axis=1) / n)
    scale = np.where(scale > 0, scale, 1.0)
    x, y = d[..., 0] / scale[:, None], d[..., 1] / scale[:, None]
    dm = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2) * np.sqrt(w)[..., None]
    scatter = np.matmul(np.swapaxes(dm, 1, 2), dm)  # (K, 6, 6); one batched product
    s1, s2, s3 = scatter[:, :3, :3], scatter[:, :3, 3:], scatter[:, 3:, 3:].copy()
    with np.errstate(all="ignore"):
        det3 = np.linalg.det(s3)
        ok = np.abs(det3) > 1e-12
        s3[~ok] = np.eye(3)
        t = -np.linalg.solve(s3, np.swapaxes(s2, 1, 2))          # (K, 3, 3)
        m = s1 + s2 @ t
        m = np.stack([m[:, 2] / 2, -m[:, 1], m[:, 0] / 2], axis=1)  # C1^-1 M
        _, vec = np.linalg.eig(m)
        vec = np.real(vec)                                         # (K, 3, 3), columns
        cond = 4 * vec[:, 0, :] * vec[:, 2, :] - vec[:, 1, :] ** 2
        pick = np.argmax(np.where(cond > 0, cond, -np.inf), axis=1)
        ok &= (cond > 0).any(axis=1)
        a1 = np.take_along_axis(vec, pick[:, None, None].repeat(3, axis=1), axis=2)[..., 0]
        a2 = (t @ a1[..., None])[..., 0]
    ca, cb, cc = a1[:, 0], a1[:, 1], a1[:, 2]
    cd, ce, cf = a2[:, 0], a2[:, 1], a2[:, 2]
    conic = np.stack([np.stack([ca, cb / 2, cd / 2], -1), np.stack([cb / 2, cc, ce / 2], -1),
                      np.stack([cd / 2, ce / 2, cf], -1)], axis=1)
    conic[~ok] = np.diag([1.0, 1.0, 1.0])  # no real ellipse: gives NaN below
    ell = ellipses_from_conics(conic)
    ell[:, :2] = ell[:, :2] * scale[:, None] + mean
    ell[:, 2:4] *= scale[:, None]
    ell[~ok] = np.nan
    # Mean distance from the ellipse, as fit_ellipse measures it.
    with np.errstate(all="ignore"):
        c, s_ = np.cos(ell[:, 4]), np.sin(ell[:, 4])
        dx, dy = pts[..., 0] - ell[:, None, 0], pts[..., 1] - ell[:, None, 1]
        u = dx * c[:, None] + dy * s_[:, None]
        v = -dx * s_[:, None] + dy * c[:, None]
        q = np.sqrt((u / ell[:, None, 2]) ** 2 + (v / ell[:, None, 3]) ** 2)
        r = (w * np.abs(q - 1.0)).sum(axis=1) / n * np.sqrt(ell[:, 2] * ell[:, 3])
    out[good] = ell
    res[good] = r
    return out, res


def _duplicate_groups(arr: np.ndarray, order: np.ndarray, center_px: float, center_frac: float,
                      radius_frac: float):
    """Greedy duplicate groups of ellipse rows ``arr`` (N, 5): in ``order``, each row not yet
    taken leads a group of itself and every untaken row whose centre is within
    ``max(center_px, center_frac * r)`` and whose mean radius is within ``radius_frac * r``
    (``r`` the larger mean radius of the two). Yields ``(leader, members)`` (a boolean mask)."""
    r = np.sqrt(arr[:, 2] * arr[:, 3])
    used = np.zeros(len(arr), dtype=bool)
    for i in order:
        if used[i]:
            continue
        rmax = np.maximum(r, r[i])
        dist = np.hypot(arr[:, 0] - arr[i, 0], arr[:, 1] - arr[i, 1])
        dup = (~used) & (dist <= np.maximum(center_px, center_frac * rmax))
        dup &= np.abs(r - r[i]) <= radius_frac * rmax
        dup[i] = True
        used |= dup
        yield int(i), dup


def merge_duplicates(
    ellipses: list[Ellipse],
    weights: list[float] | np.ndarray | None = None,
    *,
    center_px: float = 2.0,
    center_frac: float = 0.25,
    radius_frac: float = 0.25,
) -> list[Ellipse]:
    """Merge ellipses that describe the same crater.

    Two ellipses are duplicates when their centres are within
    ``max(center_px, center_frac * r)`` px (``r`` the larger mean radius) and their mean radii
    differ by at most ``radius_frac`` of the larger. Groups are built greedily from the
    heaviest member (``weights``, e.g. contour point counts; equal by default) and replaced by
    their weighted mean (centre, axes; the orientation of the heaviest member).

    Returns the merged ellipses, heaviest groups first.
    """
    n = len(ellipses)
    if n == 0:
        return []
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (n,):
        raise ConfigError(f"weights must have one value per ellipse ({n}); got {w.shape}")
    arr = np.array([e.as_array() for e in ellipses])
    out: list[Ellipse] = []
    for i, dup in _duplicate_groups(arr, np.argsort(-w, kind="stable"), center_px, center_frac,
                                    radius_frac):
        ww = w[dup] / w[dup].sum()
        x, y, a, b = (ww[:, None] * arr[dup, :4]).sum(axis=0)
        a, b = max(a, b), min(a, b)
        out.append(Ellipse(float(x), float(y), float(a), float(b), float(arr[i, 4])))
    return out


def rescale_ellipses(ellipses: np.ndarray | list[Ellipse], sx: float, sy: float) -> np.ndarray:
    """Ellipses found in a resampled image, in the pixel coordinates of the original image.

    The resampled image is the original resized by ``sx`` along x and ``sy`` along y with
    the pixel-area convention of ``cv2.resize`` (pixel centres at integers, pixel ``u`` of the
    resampled image covering ``[u / s, (u + 1) / s)`` of the original's pixel edges), so a
    point ``u`` maps back to ``x = (u + 0.5) / sx - 0.5`` (the same along y). With
    ``sx == sy`` the axes are divided by the factor and the orientation is kept; otherwise the
    ellipse's conic is mapped exactly (:func:`lunanet.camera.ellipse_to_conic`).

    Parameters
    ----------
    ellipses : array_like, shape (N, 5), or list of Ellipse
        ``(x, y, a, b, theta)`` in the resampled image, px and rad.
    sx, sy : float
        Resampled size over original size along x and y (> 0).

    Returns
    -------
    numpy.ndarray, shape (N, 5)
        The same ellipses in the original image, px and rad (``a >= b``).
    """
    if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and sy > 0):
        raise ConfigError(f"scale factors must be finite and > 0; got sx={sx}, sy={sy}")
    rows = [e.as_array() if isinstance(e, Ellipse) else np.asarray(e, dtype=float)
            for e in ellipses] if isinstance(ellipses, list) else ellipses
    arr = np.array(rows, dtype=float).reshape(-1, 5)
    if len(arr) == 0:
        return arr
    out = arr.copy()
    out[:, 0] = (arr[:, 0] + 0.5) / sx - 0.5
    out[:, 1] = (arr[:, 1] + 0.5) / sy - 0.5
    if sx == sy:
        out[:, 2:4] = arr[:, 2:4] / sx
        return out
    from lunanet.camera import ellipse_to_conic, ellipses_from_conics

    # x_orig = D u + c  <=>  u = H x_orig with H = [[sx, 0, 0.5 sx - 0.5], [0, sy, ...], ...].
    h = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    conics = np.stack([h.T @ ellipse_to_conic(row) @ h for row in arr])
    return ellipses_from_conics(conics)


def merge_scales(
    per_scale: list[tuple[float, np.ndarray | list[Ellipse]]],
    *,
    max_radius_px: float = 12.0,
    center_px: float = 2.0,
    center_frac: float = 0.25,
    radius_frac: float = 0.25,
) -> list[Ellipse]:
    """One list of craters from the detections of an image pyramid.

    Every detection comes with the scale of the image it was found in and is already in the
    full-resolution image's pixels (:func:`rescale_ellipses`). Detections of one crater at
    several scales (the duplicate test of :func:`merge_duplicates`: centres within
    ``max(center_px, center_frac * r)``, mean radii within ``radius_frac`` of the larger) are
    kept once, as the member found where the network sees the crater best: first those whose
    radius *in their own image* (``r * scale``) is at most ``max_radius_px`` (rims the network
    saw whole in its 128 px training crops), the finest scale first; then the others, the
    smallest radius in its own image first. The kept member is taken as it is (no averaging:
    a coarse scale's centre would only blur a finer one).

    Parameters
    ----------
    per_scale : list of (float, array_like (N, 5) or list of Ellipse)
        ``(scale, ellipses)`` per pyramid level; ``scale`` is the level's size over the full
        image's (e.g. 1.0, 0.5, 0.25); ellipses in full-resolution px.
    max_radius_px : float
        Largest radius, px of the level's own image, at which a level is preferred.
    center_px, center_frac, radius_frac : float
        The duplicate test (see :class:`PostprocessConfig`'s ``merge_*``).

    Returns
    -------
    list of Ellipse
        Full-resolution px; in order of the levels given, each level's order kept.
    """
    if not max_radius_px > 0:
        raise ConfigError(f"max_radius_px must be > 0; got {max_radius_px}")
    arrs, scales = [], []
    for scale, ell in per_scale:
        if not (np.isfinite(scale) and scale > 0):
            raise ConfigError(f"pyramid scales must be finite and > 0; got {scale}")
        a = np.array([e.as_array() if isinstance(e, Ellipse) else np.asarray(e, float)
                      for e in ell], dtype=float).reshape(-1, 5)
        arrs.append(a)
        scales.append(np.full(len(a), float(scale)))
    if not arrs or sum(len(a) for a in arrs) == 0:
        return []
    arr, sc = np.concatenate(arrs), np.concatenate(scales)
    r = np.sqrt(arr[:, 2] * arr[:, 3])
    r_own = r * sc
    # Rank: 0 for levels that see the rim whole (finest first), then by how far above.
    excess = np.where(r_own <= max_radius_px, 0.0, np.log(r_own / max_radius_px))
    order = np.lexsort((np.arange(len(arr)), -sc, excess))
    keep = np.zeros(len(arr), dtype=bool)
    for i, _ in _duplicate_groups(arr, order, center_px, center_frac, radius_frac):
        keep[i] = True
    return [Ellipse.from_array(row) for row in arr[keep]]


def _floors(binary: np.ndarray,
            max_radius_px: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Enclosed sub-threshold regions (4-connected, not touching the frame edge).

    Returns the label image (float32, for sampling), and per region its label, centroid
    ``(K, 2)`` and half the larger side of its bounding box ``(K,)`` (its outer radius:
    small craters inside a floor are islands in it and do not shrink this).
    """
    n, labels, stats, cents = cv2.connectedComponentsWithStats(1 - binary, connectivity=4)
    h, w = binary.shape
    x0, y0 = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    keep = (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h)
    keep &= stats[:, cv2.CC_STAT_AREA] >= 2
    r_out = 0.5 * np.maximum(bw, bh).astype(float)
    if max_radius_px is not None:
        keep &= r_out <= max_radius_px
    ids = np.flatnonzero(keep)
    return labels.astype(np.float32), ids, cents[ids].astype(float), r_out[ids]


def _remap(img: np.ndarray, x: np.ndarray, y: np.ndarray, interpolation: int,
           border: int, value: float = 0.0) -> np.ndarray:
    """``cv2.remap`` of sample grids ``(R, M)`` in chunks of rows (OpenCV needs < 32767).

    Bilinear sampling by ``cv2.remap`` is about 10x faster here than scipy's
    ``map_coordinates``.
    """
    out = np.empty(x.shape, np.float32)
    step = 16384
    for i in range(0, x.shape[0], step):
        out[i:i + step] = cv2.remap(img, x[i:i + step], y[i:i + step], interpolation,
                                    borderMode=border, borderValue=value)
    return out


def _band_midpoints(v: np.ndarray, i_in: np.ndarray, i_out: np.ndarray, valid: np.ndarray,
                    threshold: float, t0: np.ndarray, length: np.ndarray, band_max: np.ndarray,
                    centre: np.ndarray, ca: np.ndarray,
                    sa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints of rim bands on rays, from their first and one-past-last sample indices.

    ``v`` ``(K, N, M)`` holds samples at ``t0 + j * length / (M - 1)`` along ray n of set k;
    each band end is placed where ``v`` crosses ``threshold``, linearly between samples. Bands
    wider than ``band_max`` (per set) are invalid. Returns points ``(K, N, 2)`` and validity.
    """
    n_samp = v.shape[2]
    step = (length / (n_samp - 1))[:, None]

    def crossing(i: np.ndarray) -> np.ndarray:
        i = np.clip(i, 1, n_samp - 1)
        v0 = np.take_along_axis(v, (i - 1)[..., None], 2)[..., 0]
        v1 = np.take_along_axis(v, i[..., None], 2)[..., 0]
        frac = np.clip((threshold - v0) / np.where(v1 != v0, v1 - v0, 1.0), 0.0, 1.0)
        return t0[:, None] + (i - 1 + frac) * step

    t_in, t_out = crossing(i_in), crossing(i_out)
    valid = valid & ((t_out - t_in) <= band_max[:, None])
    rr = 0.5 * (t_in + t_out)
    pts = np.stack([centre[:, 0, None] + ca * rr, centre[:, 1, None] + sa * rr], axis=2)
    return pts.astype(float), valid


def _cast(prob: np.ndarray, labels: np.ndarray, ids: np.ndarray, threshold: float,
          centre: np.ndarray, r_out: np.ndarray,
          cfg: PostprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rim points on rays from each floor centre: ``(K, N, 2)`` points and ``(K, N)`` validity.

    On a ray the rim band is the first run above ``threshold`` after the ray's last sample in
    the floor (so rings of small craters inside the floor are passed over); its two ends are
    interpolated linearly between samples and the midpoint kept. Rays reach ``1.5 r + 6`` px
    for a floor of outer radius ``r``, sampled every 0.4 px (at most 128 samples a ray).
    """
    k, n_rays = len(centre), int(cfg.hole_rays)
    length = (1.5 * r_out + 6.0).astype(np.float32)
    n_samp = int(np.clip(np.ceil(length.max() / 0.4), 16, 128))
    ang = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
    ca, sa = np.cos(ang).astype(np.float32), np.sin(ang).astype(np.float32)
    t = np.linspace(0.0, 1.0, n_samp, dtype=np.float32)[None, :] * length[:, None]  # (K, M)
    cx, cy = centre[:, 0].astype(np.float32), centre[:, 1].astype(np.float32)
    x = (cx[:, None, None] + ca[None, :, None] * t[:, None, :]).reshape(k * n_rays, n_samp)
    y = (cy[:, None, None] + sa[None, :, None] * t[:, None, :]).reshape(k * n_rays, n_samp)
    v = _remap(prob, x, y, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE).reshape(k, n_rays, n_samp)
    lab = _remap(labels, x, y, cv2.INTER_NEAREST, cv2.BORDER_REPLICATE)
    lab = lab.reshape(k, n_rays, n_samp)
    in_floor = lab == ids.astype(np.float32)[:, None, None]
    idx = np.arange(n_samp)
    last_in = n_samp - 1 - np.argmax(in_floor[..., ::-1], axis=2)
    entering = (v > threshold) & (idx > last_in[..., None])
    i_in = np.argmax(entering, axis=2)                                    # first above
    leaving = (v <= threshold) & (idx > i_in[..., None])
    i_out = np.argmax(leaving, axis=2)                                    # first below after
    valid = in_floor.any(axis=2) & entering.any(axis=2) & leaving.any(axis=2)

    band_max = np.maximum(cfg.hole_max_band_px, cfg.hole_max_band_frac * r_out)
    return _band_midpoints(v, i_in, i_out, valid, threshold, np.zeros_like(length), length,
                           band_max, centre, ca, sa)


def _floor_ellipses(prob: np.ndarray, threshold: float, cfg: PostprocessConfig,
                    close_px: int = 0,
                    known: list[Ellipse] = (),
                    view: SurfaceView | None = None) -> tuple[list[Ellipse], list[float]]:
    """Ellipses traced outward from the floors at one threshold, with their ray counts.

    With ``close_px`` the rim map is dilated by a disc of that radius before the floors are
    found (a gap in a broken rim no longer joins the floor to the outside); the rays still
    read the undilated map. Floors already explained by a ``known`` ellipse (centroid within
    a quarter of its radius, and inside it) are not traced again: a later pass only adds.
    """
    binary = (prob > threshold).astype(np.uint8)
    if close_px > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1,) * 2)
        binary = cv2.dilate(binary, disc)
    labels, ids, centre, r_out = _floors(binary, cfg.max_radius_px)
    r_out = r_out + close_px
    if len(known) and len(centre):
        k = _circles(list(known))
        d = np.hypot(centre[:, None, 0] - k[None, :, 0], centre[:, None, 1] - k[None, :, 1])
        seen = ((d <= 0.25 * k[None, :, 2]) & (r_out[:, None] <= k[None, :, 2])).any(axis=1)
        ids, centre, r_out = ids[~seen], centre[~seen], r_out[~seen]
    prob = np.ascontiguousarray(prob, dtype=np.float32)
    # One cast from the floor centroid (a re-cast from the fitted centre was measured to add
    # nothing), in two size groups: small floors need short rays only.
    small = r_out <= 6.0
    pts = np.empty((len(centre), int(cfg.hole_rays), 2))
    valid = np.zeros((len(centre), int(cfg.hole_rays)), dtype=bool)
    for g in (small, ~small):
        if g.any():
            pts[g], valid[g] = _cast(prob, labels, ids[g], threshold, centre[g], r_out[g], cfg)
    return _accepted(*_fit_rays(pts, valid, cfg), cfg, view)


def _arc_circles(thin: np.ndarray, min_radius_px: float, min_length_px: int,
                 max_candidates: int) -> np.ndarray:
    """Circles ``(K, 3)`` ``(x, y, r)`` through the branches of a rim skeleton.

    Junction pixels (more than two 8-neighbours) are removed so that the skeleton falls apart
    into simple arcs; every arc of at least ``min_length_px`` pixels gets an algebraic
    least-squares circle (Kåsa 1976), and those of radius at least ``min_radius_px`` whose
    points lie within 1 px of their circle on average are kept, longest arcs first.
    """
    sk = (thin > 0).astype(np.uint8)
    nb = cv2.filter2D(sk, -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    arcs = sk & (nb <= 3)  # the pixel itself plus at most two neighbours
    n, lab = cv2.connectedComponents(arcs, connectivity=8)
    if n <= 1:
        return np.empty((0, 3))
    ys, xs = np.nonzero(lab)
    lab = lab[ys, xs]
    count = np.bincount(lab, minlength=n).astype(float)
    x, y = xs.astype(float), ys.astype(float)
    # Centre the coordinates per arc for conditioning.
    mx = np.bincount(lab, x, n) / np.maximum(count, 1)
    my = np.bincount(lab, y, n) / np.maximum(count, 1)
    u, v = x - mx[lab], y - my[lab]

    def s(w: np.ndarray) -> np.ndarray:
        return np.bincount(lab, w, n)

    suu, svv, suv = s(u * u), s(v * v), s(u * v)
    rhs_u, rhs_v = 0.5 * s(u * (u * u + v * v)), 0.5 * s(v * (u * u + v * v))
    det = suu * svv - suv * suv
    ok = (count >= min_length_px) & (np.abs(det) > 1e-9)
    det = np.where(ok, det, 1.0)
    uc = (svv * rhs_u - suv * rhs_v) / det
    vc = (suu * rhs_v - suv * rhs_u) / det
    r = np.sqrt(uc**2 + vc**2 + (suu + svv) / np.maximum(count, 1))
    dist = np.abs(np.hypot(u - uc[lab], v - vc[lab]) - r[lab])
    mean_dist = s(dist) / np.maximum(count, 1)
    ok &= (r >= min_radius_px) & (mean_dist <= 1.0)
    ok[0] = False
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(-count[idx], kind="stable")][:max_candidates]
    return np.stack([mx[idx] + uc[idx], my[idx] + vc[idx], r[idx]], axis=1)


def _ring_points(prob: np.ndarray, threshold: float, circles: np.ndarray,
                 cfg: PostprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rim points near given circles: ``(K, N, 2)`` points and ``(K, N)`` validity.

    On each ray from a circle's centre, within ``r +- (3 + 0.25 r)`` px, the run above
    ``threshold`` nearest to ``r`` is the rim band (a run cut by the window is refused); its
    ends are interpolated linearly and its midpoint kept, as in :func:`_cast`.
    """
    k, n_rays = len(circles), int(cfg.hole_rays)
    half = (3.0 + 0.25 * circles[:, 2]).astype(np.float32)
    t0 = np.maximum(circles[:, 2].astype(np.float32) - half, 0.0)
    length = (circles[:, 2].astype(np.float32) + half) - t0
    n_samp = int(np.clip(np.ceil(length.max() / 0.4), 16, 96))
    ang = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
    ca, sa = np.cos(ang).astype(np.float32), np.sin(ang).astype(np.float32)
    frac = np.linspace(0.0, 1.0, n_samp, dtype=np.float32)
    t = t0[:, None] + frac[None, :] * length[:, None]                          # (K, M)
    cx, cy = circles[:, 0].astype(np.float32), circles[:, 1].astype(np.float32)
    x = (cx[:, None, None] + ca[None, :, None] * t[:, None, :]).reshape(k * n_rays, n_samp)
    y = (cy[:, None, None] + sa[None, :, None] * t[:, None, :]).reshape(k * n_rays, n_samp)
    v = _remap(prob, x, y, cv2.INTER_LINEAR, cv2.BORDER_CONSTANT).reshape(k, n_rays, n_samp)
    above = v > threshold
    idx = np.arange(n_samp)
    gap = np.where(above, np.abs(t - circles[:, 2, None])[:, None, :], np.inf)
    i_c = np.argmin(gap, axis=2)
    valid = np.isfinite(np.min(gap, axis=2))
    below_before = ~above & (idx < i_c[..., None])
    i_in = np.where(below_before.any(axis=2),
                    n_samp - np.argmax(below_before[..., ::-1], axis=2), 0)  # first of the run
    below_after = ~above & (idx > i_c[..., None])
    i_out = np.argmax(below_after, axis=2)
    valid &= (i_in > 0) & below_after.any(axis=2)

    band_max = np.maximum(cfg.hole_max_band_px, cfg.hole_max_band_frac * circles[:, 2])
    return _band_midpoints(v, i_in, i_out, valid, threshold, t0, length, band_max,
                           circles[:, :2], ca, sa)


def _arc_ellipses(prob: np.ndarray, thin: np.ndarray, cfg: PostprocessConfig,
                  view: SurfaceView | None = None) -> tuple[list[Ellipse], list[float]]:
    """Large craters with broken rims: circles through skeleton arcs, refined on the map."""
    circles = _arc_circles(thin, cfg.arc_min_radius_px, cfg.arc_min_length_px,
                           cfg.arc_max_candidates)
    if len(circles) == 0:
        return [], []
    prob = np.ascontiguousarray(prob, dtype=np.float32)
    for _ in range(2):  # refine around the circle, then around the fitted ellipse
        pts, valid = _ring_points(prob, cfg.threshold, circles, cfg)
        ell, residual, n_valid = _fit_rays(pts, valid, cfg)
        if len(ell) == 0:
            return [], []
        circles = np.column_stack([ell[:, :2], np.sqrt(ell[:, 2] * ell[:, 3])])
    return _accepted(ell, residual, n_valid, cfg, view)


def _fit_rays(pts: np.ndarray, valid: np.ndarray,
              cfg: PostprocessConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit the rim points of each ray set with at least ``hole_min_valid`` valid rays.

    Returns the real ellipses ``(K', 5)``, their residuals and their valid-ray counts.
    """
    n_valid = valid.sum(axis=1)
    need = max(cfg.hole_min_valid * cfg.hole_rays, 5)
    ell, residual = fit_ellipses_batched(pts, valid & (n_valid >= need)[:, None])
    ok = np.all(np.isfinite(ell), axis=1) & (ell[:, 3] > 0)
    return ell[ok], residual[ok], n_valid[ok]


def _accepted(ell: np.ndarray, residual: np.ndarray, n_valid: np.ndarray,
              cfg: PostprocessConfig,
              view: SurfaceView | None = None) -> tuple[list[Ellipse], list[float]]:
    """The fits that pass :func:`_passes`, with their ray counts as merge weights."""
    found: list[Ellipse] = []
    weights: list[float] = []
    for row, res, nv in zip(ell, residual, n_valid, strict=True):
        e = Ellipse.from_array(row)
        if _passes(e, float(res), cfg, view):
            found.append(e)
            weights.append(float(nv))
    return found, weights


def axis_difference(ell: Ellipse, view: SurfaceView | None = None) -> float:
    """The axis difference :func:`_passes` limits: ``(a - b) / a`` in the image without a
    view (the paper's rule), else that of the ellipse mapped onto the ground plane under its
    centre (:meth:`lunanet.camera.SurfaceView.ground_axis_difference`: 0 for the image of a
    circle there, however oblique); the image's where the centre sees no ground."""
    if view is not None:
        d = float(view.ground_axis_difference(ell.as_array()[None])[0])
        if np.isfinite(d):
            return d
    return (ell.a - ell.b) / ell.a


def _passes(ell: Ellipse, residual: float, cfg: PostprocessConfig,
            view: SurfaceView | None = None) -> bool:
    """The residual, eccentricity and size tests every candidate ellipse must pass."""
    if residual > cfg.max_residual_px:
        return False
    if view is None:  # the paper's rule, exactly as before views existed
        if (ell.a - ell.b) / ell.a > cfg.max_axis_difference:
            return False
    elif axis_difference(ell, view) > cfg.max_axis_difference:
        return False
    r = ell.radius
    return r >= cfg.min_radius_px and (cfg.max_radius_px is None or r <= cfg.max_radius_px)


def _circles(ellipses: list[Ellipse]) -> np.ndarray:
    """``(K, 3)`` array of centre and mean radius ``(x, y, r)``."""
    return np.array([[e.x, e.y, e.radius] for e in ellipses]).reshape(-1, 3)


def _explained(a: np.ndarray, b: np.ndarray, cfg: PostprocessConfig) -> np.ndarray:
    """Which circles of ``a`` duplicate (the merge test) any of ``b``; both ``(K, 3)``."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(len(a), dtype=bool)
    rmax = np.maximum(a[:, None, 2], b[None, :, 2])
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    dup = dist <= np.maximum(cfg.merge_center_px, cfg.merge_center_frac * rmax)
    dup &= np.abs(a[:, None, 2] - b[None, :, 2]) <= cfg.merge_radius_frac * rmax
    return dup.any(axis=1)


def _thin(binary: np.ndarray, cfg: PostprocessConfig) -> np.ndarray:
    if cfg.thinning == "skeleton":
        from skimage.morphology import skeletonize

        return skeletonize(binary.astype(bool)).astype(np.uint8)
    if cfg.thinning == "erode" and cfg.erode_iterations > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        return cv2.erode(binary, kernel, iterations=int(cfg.erode_iterations))
    return binary


def probability_to_ellipses(
    prob: np.ndarray, config: PostprocessConfig | None = None, *,
    view: SurfaceView | None = None,
) -> list[Ellipse]:
    """Crater ellipses in a rim-probability map.

    Parameters
    ----------
    prob : numpy.ndarray, shape (H, W)
        Rim probability per pixel, float in [0, 1].
    config : PostprocessConfig, optional
        Thresholds and sizes (defaults: the paper's values).
    view : lunanet.camera.SurfaceView, optional
        The frame's known pose (star tracker, filter prior), for the pixel grid of ``prob``.
        Given, the ``max_axis_difference`` limit applies to each ellipse's shape on the
        ground under it (:func:`axis_difference`) rather than in the image, so the
        foreshortened rims of an oblique frame are kept while ellipses that no circle on the
        ground makes there still go. ``None`` (default): the paper's image rule, bit for bit.

    Returns
    -------
    list of Ellipse
        In pixel coordinates of ``prob``, most strongly supported (most contour points) first.
    """
    cfg = config or PostprocessConfig()
    p = np.asarray(prob)
    if p.ndim != 2 or p.size == 0:
        raise ImageError(f"probability map must be a non-empty 2-D array; got shape {p.shape}")
    if not np.issubdtype(p.dtype, np.floating):
        raise ImageError(f"probability map must be float in [0, 1]; got dtype {p.dtype}")
    if not np.all(np.isfinite(p)):
        raise ImageError("probability map contains NaN or infinite values")
    binary = (p > cfg.threshold).astype(np.uint8)
    if not binary.any():
        return []
    thin = _thin(binary, cfg)
    floor_found: list[Ellipse] = []
    floor_weights: list[float] = []
    if cfg.hole_fit:
        extra = [t for t in dict.fromkeys(cfg.hole_extra_thresholds) if t != cfg.threshold]
        passes = [(thr, 0) for thr in (cfg.threshold, *extra)]
        passes += [(cfg.threshold, int(c)) for c in cfg.hole_close_px]
        for thr, close in passes:
            f, w = _floor_ellipses(p, thr, cfg, close, floor_found, view)
            floor_found += f
            floor_weights += w
        if cfg.arc_fit:  # after the floors: where both trace a rim, the floor fit is finer
            skel = thin if cfg.thinning == "skeleton" else _thin(
                binary, replace(cfg, thinning="skeleton"))
            f, w = _arc_ellipses(p, skel, cfg, view)
            floor_found += f
            floor_weights += w
    contours, _ = cv2.findContours(thin, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    contours = [c for c in contours if len(c) >= cfg.min_points]
    if floor_found and contours:
        # A contour whose bounding box already matches a floor or arc fit (the merge test on
        # its centre and half-size) would only be merged into it: skip its fit.
        x, y, w, h = np.array([cv2.boundingRect(c) for c in contours], dtype=float).T
        boxes = np.stack([x + 0.5 * (w - 1), y + 0.5 * (h - 1),
                          np.maximum(0.25 * (w + h - 2), 0.5)], axis=1)
        skip = _explained(boxes, _circles(floor_found), cfg)
        contours = [c for c, sk in zip(contours, skip, strict=True) if not sk]
    found: list[Ellipse] = []
    weights: list[float] = []
    for cnt in contours:
        fit = fit_ellipse(cnt.reshape(-1, 2))
        if fit is None or not _passes(*fit, cfg, view):
            continue
        found.append(fit[0])
        weights.append(float(len(cnt)))
    if floor_found:
        keep = ~_explained(_circles(found), _circles(floor_found), cfg)
        # Floor fits outweigh any contour (ray counts are offset past the longest contour).
        offset = max(weights, default=0.0) + 1.0
        found = floor_found + [e for e, k in zip(found, keep, strict=True) if k]
        weights = [w + offset for w in floor_weights] + [
            w for w, k in zip(weights, keep, strict=True) if k]
    return merge_duplicates(
        found,
        weights,
        center_px=cfg.merge_center_px,
        center_frac=cfg.merge_center_frac,
        radius_frac=cfg.merge_radius_frac,
    )
