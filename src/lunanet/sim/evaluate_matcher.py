"""Identification quality of :func:`lunanet.match.match_craters` on simulated frames.

Frames are those of detector evaluation (:func:`lunanet.detect.evaluate.sample_frame_specs`:
random 80-120 km near-circular orbits, nadir camera, sun 15-45 deg, centred in the held-out
longitudes by default). The matcher gets the frame's detections, the catalog, the camera and
an *estimated* pose: the true attitude with the true position moved by ``pose_error_m``
metres in a random direction (seeded), and ``position_sigma_m = pose_error_m`` per axis as its
stated uncertainty (conservative: a 3-D error of exactly ``E`` is a ~1.7-sigma draw of that
covariance, so the gates are wide).

Scores, summed over frames and then divided (micro-averaged):

* ``correct_match_rate``: accepted matches whose catalog id is the detection's true one,
  divided by the *true matches*: detections that correspond to a catalog crater in the frame
  truth;
* ``false_match_rate``: accepted matches whose catalog id differs from the detection's true one
  (a background crater, a false detection, or another catalog crater), divided by all accepted
  matches;
* ``matches_per_frame``: accepted matches per frame;
* ``wrong_identity_rate``: like ``false_match_rate`` but not counting detections that fail the
  detector-metric rule while lying on the matched crater's true rim under a loose rule (twice
  its tolerances): the right crater, found too imprecisely to count as a detection.

A detection's true identity is, for real detectors, the catalog id of the true rim it matches
under the detector-metric rule (centres within ``max(2 px, 0.25 r)``, radii within 25 %, one
to one; :func:`lunanet.detect.metrics.match_detections`), ``-1`` for a background crater and
``-2`` for none; for the ``truth`` detector it is exact (the rim each detection was made from).
Undefined ratios (no true matches, no accepted match) are ``None`` in the results.

Frames come from the renderer (:func:`lunanet.render.render_frame` on
:func:`lunanet.world.default_world`), or, for the ``truth`` detector, may be *synthetic*: the
same world's true craters projected with the true pose, without an image (fast, and available
before the renderer). The ``truth`` detector (:class:`TruthDetector`) reads the frame's true rim
ellipses and adds centre and axis noise, drops a share and injects false detections, so that
matching can be measured independently of detector quality. :func:`calibrate_match_config`
measures a detector's noise model for the matcher on training-region frames.

``world`` picks the true world: ``"synthetic"`` (the library default, the figures made before
the world switch) or ``"real"`` (GLD100 terrain; the catalogs' real errors; frames kept inside
the DEM's coverage, see :mod:`lunanet.detect.evaluate`). The results record it (``world``, and
``terrain`` for the real world). Without an explicit ``catalog`` the matcher predicts from the
world's navigation catalog (:func:`lunanet.sim.trial.navigation_catalog`): in the real world the
catalog rims at their DEM rim heights, where the real-terrain frames (and the synthetic-source
truth, :func:`synthetic_truth`) place them.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lunanet import camera as cm
from lunanet import moon
from lunanet.catalog import CraterCatalog, footprint_cone
from lunanet.catalog.catalog import rim_heights_m
from lunanet.errors import ConfigError
from lunanet.match import MatchConfig, MatchResult, match_craters

__all__ = [
    "FRAME_SOURCES",
    "MatchFrame",
    "TruthDetector",
    "calibrate_match_config",
    "detection_truth_ids",
    "evaluate_matcher",
    "evaluate_matcher_sweep",
    "lies_on_crater_rim",
    "make_frame",
    "perturb_position",
    "score_matches",
    "synthetic_truth",
]

FRAME_SOURCES = ("auto", "render", "synthetic")


@dataclass(frozen=True, eq=False)
class MatchFrame:
    """One evaluation frame.

    Attributes
    ----------
    pose : Pose
        True camera pose (MCMF, m; MCMF -> camera).
    truth_ellipses : numpy.ndarray, shape (M, 5)
        True rim ellipses (px), catalog and background craters.
    truth_catalog_id : numpy.ndarray of int, shape (M,)
        Catalog id per true rim, ``-1`` for background craters.
    image : numpy.ndarray or None
        The rendered 8-bit image, None for synthetic frames.
    sun_azimuth_image_rad : float or None
        Sun azimuth in the image (rad), for detectors that take it; None for synthetic frames.
    """

    pose: cm.Pose
    truth_ellipses: np.ndarray
    truth_catalog_id: np.ndarray
    image: np.ndarray | None = field(default=None, repr=False)
    sun_azimuth_image_rad: float | None = None


def synthetic_truth(world: Any, camera: cm.Camera, pose: cm.Pose, *,
                    min_radius_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """True rim ellipses of a world's craters seen from ``pose``, without rendering.

    Parameters
    ----------
    world : lunanet.world.World
        The true craters (``craters_in_cone``).
    camera, pose : Camera, Pose
        True camera and pose.
    min_radius_px : float
        Smallest mean radius kept, px.

    Returns
    -------
    ellipses : numpy.ndarray, shape (M, 5)
        Rims whose centre lies in the image (px).
    catalog_id : numpy.ndarray of int, shape (M,)
    """
    up, half = footprint_cone(camera, pose)
    gsd = camera.ground_sample_m(pose.altitude_m)
    tc = world.craters_in_cone(up, half * 1.05, min_radius_m=0.5 * min_radius_px * gsd)
    if getattr(world, "kind", None) == "real":
        tc = _on_terrain(world, tc)
    ell = cm.project_craters(camera, pose, tc.center_m, tc.radius_m)
    ok = np.isfinite(ell[:, 0])
    with np.errstate(invalid="ignore"):
        ok &= np.sqrt(ell[:, 2] * ell[:, 3]) >= min_radius_px
        ok &= (ell[:, 0] >= -0.5) & (ell[:, 0] <= camera.width - 0.5)
        ok &= (ell[:, 1] >= -0.5) & (ell[:, 1] <= camera.height - 0.5)
    return ell[ok], np.asarray(tc.catalog_id, dtype=int)[ok]


def _on_terrain(world: Any, tc: Any) -> Any:
    """A real world's true craters at the terrain height, as :mod:`lunanet.render.real` places
    its truth: catalog rims at their DEM rim height (:func:`lunanet.catalog.catalog.rim_heights_m`),
    sub-DEM craters at the DEM height of their centre plus their rim height. Points the DEM
    does not cover count as height 0."""
    from lunanet.render.terrain import crater_morphometry
    from lunanet.world import TrueCraters

    if len(tc) == 0:
        return tc
    c = np.asarray(tc.center_m, dtype=float)
    unit = c / np.linalg.norm(c, axis=1, keepdims=True)
    is_cat = np.asarray(tc.catalog_id) >= 0
    h = np.zeros(len(tc))
    if np.any(is_cat):
        h[is_cat] = rim_heights_m(world.dem, unit[is_cat], tc.radius_m[is_cat])
    bg = ~is_cat
    if np.any(bg):
        lat = np.degrees(np.arcsin(np.clip(unit[bg, 2], -1.0, 1.0)))
        lon = np.degrees(np.arctan2(unit[bg, 1], unit[bg, 0]))
        hc = np.asarray(world.dem.heights_m(lat, lon), dtype=float)
        rim = crater_morphometry(tc.radius_m[bg], tc.freshness[bg]).rim_m
        h[bg] = np.where(np.isfinite(hc), hc, 0.0) + rim
    return TrueCraters(unit * (moon.RADIUS_M + h)[:, None], tc.radius_m, tc.catalog_id,
                       tc.freshness, tc.uid)


def perturb_position(position: np.ndarray, error_m: float, rng: np.random.Generator) -> np.ndarray:
    """``position`` (MCMF, m) moved by exactly ``error_m`` metres in a random direction."""
    d = rng.standard_normal(3)
    d /= np.linalg.norm(d)
    return np.asarray(position, dtype=float) + float(error_m) * d


class TruthDetector:
    """A stand-in detector that reads the frame's true rims (Detector-like).

    The true rims with mean radius at least ``min_radius_px`` and the centre in the image are
    returned with Gaussian centre noise ``noise_px`` (per axis) and semi-axis noise
    ``axis_noise_px``; a share ``drop_fraction`` of them is dropped, and false detections
    (uniform centres, log-uniform radii ``false_radius_px``, axis ratio 0.8-1) are injected so
    that they make up ``false_fraction`` of the output on average. The order is shuffled.

    Parameters
    ----------
    noise_px, axis_noise_px : float
        1-sigma centre noise per axis and semi-axis noise, px.
    drop_fraction : float
        Share of the true rims not returned, in [0, 1).
    false_fraction : float
        Expected share of false detections in the output, in [0, 1).
    min_radius_px : float
        Smallest true mean radius returned, px.
    false_radius_px : tuple of float
        Radius range of the false detections, px.
    seed : int
        Base seed; :meth:`detect_frame` mixes in the frame's own seed.
    """

    name = "truth"

    def __init__(self, *, noise_px: float = 0.75, axis_noise_px: float = 0.5,
                 drop_fraction: float = 0.0, false_fraction: float = 0.2,
                 min_radius_px: float = 4.0, false_radius_px: tuple[float, float] = (4.0, 20.0),
                 seed: int = 0) -> None:
        for nm, v in (("noise_px", noise_px), ("axis_noise_px", axis_noise_px),
                      ("min_radius_px", min_radius_px)):
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"TruthDetector {nm} must be a finite number >= 0; got {v}")
        for nm, v in (("drop_fraction", drop_fraction), ("false_fraction", false_fraction)):
            if not (np.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(f"TruthDetector {nm} must be in [0, 1); got {v}")
        lo, hi = false_radius_px
        if not (0 < lo <= hi):
            raise ConfigError(f"false_radius_px must be 0 < lo <= hi; got {false_radius_px}")
        self.noise_px = float(noise_px)
        self.axis_noise_px = float(axis_noise_px)
        self.drop_fraction = float(drop_fraction)
        self.false_fraction = float(false_fraction)
        self.min_radius_px = float(min_radius_px)
        self.false_radius_px = (float(lo), float(hi))
        self.seed = int(seed)

    def detect(self, image: np.ndarray) -> list[cm.Ellipse]:
        raise ConfigError(
            "the truth detector reads a frame's true rims, not an image: call "
            "detect_frame(frame) with a MatchFrame (or use a real detector)"
        )

    def detect_frame(self, frame: MatchFrame, *, seed: int = 0, width: int = 256,
                     height: int = 256) -> list[cm.Ellipse]:
        """Noisy true rims plus injected false detections for ``frame`` (px)."""
        return self.detect_frame_with_origin(frame, seed=seed, width=width, height=height)[0]

    def detect_frame_with_origin(
        self, frame: MatchFrame, *, seed: int = 0, width: int = 256, height: int = 256
    ) -> tuple[list[cm.Ellipse], np.ndarray]:
        """Like :meth:`detect_frame`, with each detection's true rim row (-1: injected)."""
        rng = np.random.default_rng([self.seed, int(seed), 11])
        t = np.asarray(frame.truth_ellipses, dtype=float).reshape(-1, 5)
        rows = np.arange(len(t))
        if len(t):
            keep = np.sqrt(t[:, 2] * t[:, 3]) >= self.min_radius_px
            keep &= (t[:, 0] >= -0.5) & (t[:, 0] <= width - 0.5)
            keep &= (t[:, 1] >= -0.5) & (t[:, 1] <= height - 0.5)
            keep &= rng.uniform(size=len(t)) >= self.drop_fraction
            t = t[keep].copy()
            rows = rows[keep]
        n = len(t)
        t[:, :2] += rng.normal(0.0, self.noise_px, (n, 2))
        t[:, 2:4] += rng.normal(0.0, self.axis_noise_px, (n, 2))
        t[:, 2:4] = np.maximum(t[:, 2:4], 0.5)
        n_false = 0
        if self.false_fraction > 0:
            n_false = int(rng.poisson(max(n, 1) * self.false_fraction / (1 - self.false_fraction)))
        lo, hi = self.false_radius_px
        r = np.exp(rng.uniform(np.log(lo), np.log(hi), n_false))
        q = rng.uniform(0.8, 1.0, n_false)
        f = np.stack([
            rng.uniform(0, width - 1, n_false), rng.uniform(0, height - 1, n_false),
            r / np.sqrt(q), r * np.sqrt(q), rng.uniform(0, np.pi, n_false),
        ], axis=1)
        allr = np.concatenate([t, f]).reshape(-1, 5)
        a = np.maximum(allr[:, 2], allr[:, 3])
        b = np.minimum(allr[:, 2], allr[:, 3])
        allr[:, 2], allr[:, 3] = a, b
        allr[:, 4] = np.mod(allr[:, 4], np.pi)
        origin = np.concatenate([rows, np.full(n_false, -1)]).astype(int)
        perm = rng.permutation(len(allr))
        return [cm.Ellipse.from_array(row) for row in allr[perm]], origin[perm]


def make_frame(spec: Any, camera: cm.Camera, *, source: str, brightness: float,
               world: Any) -> MatchFrame:
    """The frame of a :class:`lunanet.detect.evaluate.FrameSpec`, rendered or synthetic."""
    pose = spec.pose
    if source == "synthetic":
        ell, cid = synthetic_truth(world, camera, pose)
        return MatchFrame(pose, ell, cid, None)
    from lunanet.render import Sun, render_frame

    sun = Sun(spec.sun_elevation_deg, spec.sun_azimuth_deg)
    fr = render_frame(pose, camera, sun, brightness, seed=spec.render_seed, world=world)
    return MatchFrame(
        pose,
        np.asarray(fr.truth.ellipses, dtype=float).reshape(-1, 5),
        np.asarray(fr.truth.catalog_id, dtype=int).reshape(-1),
        fr.image,
        getattr(fr, "sun_azimuth_image_rad", None),
    )


def _takes_sun(detector: Any) -> bool:
    try:
        return "sun_azimuth_image_rad" in inspect.signature(detector.detect).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins without signatures
        return False


def detection_truth_ids(detections: Any, frame: MatchFrame, image_shape: tuple[int, int], *,
                        origin: np.ndarray | None = None) -> np.ndarray:
    """The true identity of each detection: a catalog id, -1 (background) or -2 (false).

    With ``origin`` (the true rim row of each detection, -1 for injected ones, as the truth
    detector knows it) the identity is exact; otherwise it is the catalog id of the true rim
    the detection matches under the detector-metric rule
    (:func:`lunanet.detect.metrics.match_detections`).
    """
    if origin is not None:
        origin = np.asarray(origin, dtype=int)
        out = np.full(len(origin), -2, dtype=int)
        real = origin >= 0
        out[real] = frame.truth_catalog_id[origin[real]]
        return out
    from lunanet.detect.metrics import match_detections

    fm = match_detections(detections, frame.truth_ellipses, frame.truth_catalog_id, image_shape)
    out = np.full(fm.n_detections, -2, dtype=int)
    out[fm.det_index] = frame.truth_catalog_id[fm.truth_index]
    return out


def lies_on_crater_rim(det: np.ndarray, catalog_id: int, frame: MatchFrame) -> bool:
    """Whether a detection lies on the true rim of ``catalog_id`` under a loose rule.

    Loose rule: centres within ``max(4 px, 0.5 r)`` and radii within 50 % of the true ``r``,
    twice the detector-metric tolerances.
    """
    k = np.flatnonzero(frame.truth_catalog_id == catalog_id)
    if len(k) == 0:
        return False
    t = frame.truth_ellipses[k[0]]
    rt = float(np.sqrt(t[2] * t[3]))
    rd = float(np.sqrt(det[2] * det[3]))
    return bool(np.hypot(det[0] - t[0], det[1] - t[1]) <= max(4.0, 0.5 * rt)
                and abs(rd - rt) <= 0.5 * rt)


def score_matches(result: MatchResult, truth_id: np.ndarray,
                  frame: MatchFrame | None = None) -> dict[str, int]:
    """Counts of one frame: true matches available, accepted, correct, false (by kind).

    ``truth_id`` is each detection's true identity (:func:`detection_truth_ids`). With
    ``frame``, false matches of detections without a true identity are also checked against
    the matched crater's true rim under a loose rule (twice the detector-metric tolerances):
    those are counted in ``n_false_sloppy`` (the right crater, found with too large an error
    for the detector metric), the rest are wrong identities.
    """
    truth_id = np.asarray(truth_id, dtype=int)
    n_det = len(truth_id)
    out = {
        "n_detections": n_det,
        "n_detections_catalog": int(np.sum(truth_id >= 0)),
        "n_detections_background": int(np.sum(truth_id == -1)),
        "n_detections_false": int(np.sum(truth_id == -2)),
        "n_accepted": result.n_matches,
        "n_correct": 0,
        "n_false": 0,
        "n_false_other_catalog": 0,
        "n_false_background": 0,
        "n_false_detection": 0,
        "n_false_sloppy": 0,
    }
    for m in result.matches:
        tid = int(truth_id[m.detection_index])
        if tid == m.catalog_id:
            out["n_correct"] += 1
            continue
        out["n_false"] += 1
        key = ("n_false_other_catalog" if tid >= 0 else
               "n_false_background" if tid == -1 else "n_false_detection")
        out[key] += 1
        if tid == -2 and frame is not None:
            d = m.detection
            arr = np.array([d.x, d.y, d.a, d.b, d.theta])
            out["n_false_sloppy"] += int(lies_on_crater_rim(arr, m.catalog_id, frame))
    return out


def _ratio(num: int, den: int) -> float | None:
    return float(num) / den if den else None


def _resolve_detector(detector: str | Any, *, seed: int, truth_noise_px: float,
                      truth_false_fraction: float, truth_drop_fraction: float) -> tuple[str, Any]:
    if not isinstance(detector, str):
        return str(getattr(detector, "name", type(detector).__name__)), detector
    if detector == "truth":
        return "truth", TruthDetector(noise_px=truth_noise_px,
                                      false_fraction=truth_false_fraction,
                                      drop_fraction=truth_drop_fraction, seed=seed)
    from lunanet.detect import DETECTOR_NAMES, get_detector

    if detector not in DETECTOR_NAMES:
        raise ConfigError(f"unknown detector {detector!r}; accepted: truth, "
                          f"{', '.join(DETECTOR_NAMES)}")
    return detector, get_detector(detector)


def _is_truth_like(det_obj: Any) -> bool:
    return hasattr(det_obj, "detect_frame") or hasattr(det_obj, "detect_frame_with_origin")


def _resolve_source(source: str, name: str, truth_like: bool) -> str:
    if source not in FRAME_SOURCES:
        raise ConfigError(f"source must be one of {FRAME_SOURCES}; got {source!r}")
    if source == "auto":
        try:
            import lunanet.render as _render

            source = "render" if hasattr(_render, "render_frame") else "synthetic"
        except ImportError:
            source = "synthetic"
    if source == "synthetic" and not truth_like:
        raise ConfigError(
            f"detector {name!r} needs rendered images; synthetic frames (no image) only work "
            "with the truth detector"
        )
    return source


def _detect(det_obj: Any, frame: MatchFrame, index: int, camera: cm.Camera,
            takes_sun: bool) -> tuple[Any, np.ndarray | None]:
    """Run a detector on a frame; returns the detections and, for truth-like ones, origins."""
    if hasattr(det_obj, "detect_frame_with_origin"):
        return det_obj.detect_frame_with_origin(frame, seed=index, width=camera.width,
                                                height=camera.height)
    if hasattr(det_obj, "detect_frame"):
        return det_obj.detect_frame(frame, seed=index, width=camera.width,
                                    height=camera.height), None
    if takes_sun and frame.sun_azimuth_image_rad is not None:
        return det_obj.detect(frame.image,
                              sun_azimuth_image_rad=float(frame.sun_azimuth_image_rad)), None
    return det_obj.detect(frame.image), None


def calibrate_match_config(
    detector: str | Any = "truth",
    *,
    frames: int = 60,
    seed: int = 0,
    region: str = "train",
    brightness: float = 1.0,
    source: str = "auto",
    world_seed: int = 0,
    world: str | Any = "synthetic",
    camera: cm.Camera | None = None,
    catalog: CraterCatalog | None = None,
    base: MatchConfig | None = None,
    truth_noise_px: float = 0.75,
    truth_false_fraction: float = 0.2,
    truth_drop_fraction: float = 0.0,
) -> tuple[MatchConfig, dict[str, Any]]:
    """The matcher's noise model measured for a detector on *training-region* frames.

    The detector runs on ``frames`` frames of ``region`` (default ``"train"``: places kept
    apart from the held-out evaluation longitudes), the matcher runs with the true pose and
    the ``base`` configuration (default :class:`MatchConfig`, whose gates are loose), and the
    correct matches (true identity from the simulation) give robust estimates of

    * the centre error per axis of detection minus predicted centre (px): the 90th percentile
      of the radial error divided by 2.146 (its value for a 2-D Gaussian, so that a heavy
      tail widens the estimate), less the catalog position error in quadrature (the matcher
      adds that itself): ``detection_sigma_px``;
    * the spread (1.4826 MAD) of ``D_detected / D_catalog - 1``, its median bias added in
      quadrature:
      ``diameter_sigma_frac`` (catalog diameter errors included).

    Returns the ``base`` configuration with those two values (floors 0.3 px and 0.03), and the
    statistics behind them.
    """
    camera = camera or cm.Camera()
    base = base or MatchConfig()
    name, det_obj = _resolve_detector(detector, seed=seed, truth_noise_px=truth_noise_px,
                                      truth_false_fraction=truth_false_fraction,
                                      truth_drop_fraction=truth_drop_fraction)
    truth_like = _is_truth_like(det_obj)
    source = _resolve_source(source, name, truth_like)
    if int(frames) != frames or frames < 1:
        raise ConfigError(f"calibration frames must be a whole number >= 1; got {frames}")
    from lunanet.coverage import world_info
    from lunanet.detect.evaluate import frame_limits, frame_world, sample_frame_specs

    world = frame_world(world, seed=int(world_seed))
    if catalog is None:
        from lunanet.sim.trial import navigation_catalog  # trial imports this module

        catalog = navigation_catalog(world)
    takes_sun = not truth_like and _takes_sun(det_obj)
    res_xy: list[np.ndarray] = []
    ratio: list[float] = []
    cat_px: list[float] = []
    f = camera.focal_px
    limits = frame_limits(world, camera, 120.0, region)
    for spec in sample_frame_specs(int(frames), int(seed), region=region, **limits):
        frame = make_frame(spec, camera, source=source, brightness=brightness, world=world)
        dets, origin = _detect(det_obj, frame, spec.index, camera, takes_sun)
        tid = detection_truth_ids(dets, frame, (camera.height, camera.width), origin=origin)
        res = match_craters(dets, catalog, camera, frame.pose, position_sigma_m=0.0,
                            config=base, seed=spec.index)
        for m in res.matches:
            if tid[m.detection_index] != m.catalog_id:
                continue
            res_xy.append(m.offset_px)
            ratio.append(m.detection.radius / m.expected.radius - 1.0)
            rng_m = np.linalg.norm(catalog.positions_m[m.catalog_index] - frame.pose.position)
            cat_px.append(base.catalog_sigma_m * f / rng_m)
    n = len(ratio)
    if n < 10:
        raise ConfigError(
            f"calibration found only {n} correct matches in {frames} frames; use more frames"
        )
    xy = np.asarray(res_xy)
    radial = np.hypot(*(xy - np.median(xy, axis=0)).T)
    sigma_c_total = float(np.percentile(radial, 90) / np.sqrt(2.0 * np.log(10.0)))
    sigma_cat = float(np.median(cat_px))
    sigma_c = float(np.sqrt(max(sigma_c_total**2 - sigma_cat**2, 0.0)))
    r = np.asarray(ratio)
    bias = float(np.median(r))
    spread = float(1.4826 * np.median(np.abs(r - bias)))
    sigma_d = float(np.hypot(spread, bias))
    cfg = MatchConfig.from_dict({**base.to_dict(), "detection_sigma_px": max(0.3, sigma_c),
                                 "diameter_sigma_frac": max(0.03, sigma_d)})
    stats = {
        "detector": name,
        "frames": int(frames),
        "seed": int(seed),
        "region": region,
        "frame_source": source,
        "matches_used": n,
        "center_sigma_px_total": sigma_c_total,
        "catalog_sigma_px": sigma_cat,
        "detection_sigma_px": cfg.detection_sigma_px,
        "diameter_ratio_bias": bias,
        "diameter_ratio_spread": spread,
        "diameter_sigma_frac": cfg.diameter_sigma_frac,
        **world_info(world),
    }
    return cfg, stats


def evaluate_matcher(
    *,
    detector: str | Any = "truth",
    frames: int = 20,
    seed: int = 0,
    pose_error_m: float = 500.0,
    brightness: float = 1.0,
    source: str = "auto",
    region: str = "held_out",
    world_seed: int = 0,
    world: str | Any = "synthetic",
    camera: cm.Camera | None = None,
    catalog: CraterCatalog | None = None,
    config: MatchConfig | None = None,
    calibrate_frames: int = 0,
    truth_noise_px: float = 0.75,
    truth_false_fraction: float = 0.2,
    truth_drop_fraction: float = 0.0,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the matcher on ``frames`` simulated frames and score it against the truth.

    Parameters
    ----------
    detector : str or Detector
        ``"truth"`` (:class:`TruthDetector`), a name for
        :func:`lunanet.detect.get_detector` (``"lunanet"``, ``"trinary"``), or a detector
        object (``detect(image)``, or ``detect_frame(frame, seed=...)`` for truth-like ones).
    frames : int
        Number of frames (>= 1).
    seed : int
        Seed of the poses and suns (:func:`lunanet.detect.evaluate.sample_frame_specs`), the
        pose errors and the truth detector.
    pose_error_m : float
        Size of the estimated-position error, m (>= 0); also the stated 1-sigma per axis.
    brightness : float
        Renderer brightness (1.0 standard; 0.7 dark, 1.3 bright).
    source : {"auto", "render", "synthetic"}
        Frame source; ``"auto"`` renders when the renderer is importable, else (truth detector
        only) uses synthetic frames.
    region : {"held_out", "train", "any"}
        Where frame centres go (:func:`lunanet.detect.evaluate.sample_frame_specs`; the
        held-out longitudes by default, as for detector evaluation).
    world_seed : int
        Seed of the true world (:func:`lunanet.world.make_world`; the renderer's default
        is 0).
    world : {"synthetic", "real"} or World
        The true world (see the module docstring).
    camera, catalog, config : optional
        Camera (default 256 px, 70 deg), catalog (default: the world's navigation catalog,
        :func:`lunanet.sim.trial.navigation_catalog`: on the DEM in the real world), matcher tuning
        (default :class:`MatchConfig`).
    calibrate_frames : int
        When > 0 (and no ``config`` is given), first measure the detector's noise model on that
        many *training-region* frames (:func:`calibrate_match_config`) and match with it.
    truth_noise_px, truth_false_fraction, truth_drop_fraction : float
        Options of the truth detector.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    dict
        ``correct_match_rate``, ``false_match_rate``, ``matches_per_frame``, the counts behind
        them, ``wrong_identity_rate`` (false matches less the sloppy detections of the right
        crater, see :func:`score_matches`), per-method frame counts, matcher timing
        (``match_ms_*``: ms per ``match_craters`` call, catalog query included), the matcher
        configuration used and, when calibrated, the calibration statistics.
    """
    return evaluate_matcher_sweep(
        pose_errors_m=[pose_error_m], detector=detector, frames=frames, seed=seed,
        brightness=brightness, source=source, region=region, world_seed=world_seed,
        world=world, camera=camera, catalog=catalog, config=config,
        calibrate_frames=calibrate_frames,
        truth_noise_px=truth_noise_px, truth_false_fraction=truth_false_fraction,
        truth_drop_fraction=truth_drop_fraction, progress=progress,
    )[0]


def evaluate_matcher_sweep(
    *,
    pose_errors_m: Any,
    detector: str | Any = "truth",
    frames: int = 20,
    seed: int = 0,
    brightness: float = 1.0,
    source: str = "auto",
    region: str = "held_out",
    world_seed: int = 0,
    world: str | Any = "synthetic",
    camera: cm.Camera | None = None,
    catalog: CraterCatalog | None = None,
    config: MatchConfig | None = None,
    calibrate_frames: int = 0,
    truth_noise_px: float = 0.75,
    truth_false_fraction: float = 0.2,
    truth_drop_fraction: float = 0.0,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """:func:`evaluate_matcher` for several pose errors on the same frames and detections.

    Each frame is rendered and detected once; the matcher runs once per pose error, with the
    same error direction for every size. Returns one result dict per entry of
    ``pose_errors_m`` (m), in order.
    """
    errors = [float(e) for e in np.atleast_1d(np.asarray(pose_errors_m, dtype=float))]
    if int(frames) != frames or frames < 1:
        raise ConfigError(f"frames must be a whole number >= 1; got {frames}")
    if not errors or not all(np.isfinite(e) and e >= 0 for e in errors):
        raise ConfigError(f"pose_error_m must be finite numbers >= 0 m; got {pose_errors_m}")
    if not (np.isfinite(brightness) and brightness > 0):
        raise ConfigError(f"brightness must be a finite number > 0; got {brightness}")
    if int(seed) != seed or seed < 0:
        raise ConfigError(f"seed must be a whole number >= 0; got {seed}")
    if int(calibrate_frames) != calibrate_frames or calibrate_frames < 0:
        raise ConfigError(f"calibrate_frames must be a whole number >= 0; got "
                          f"{calibrate_frames}")
    camera = camera or cm.Camera()
    name, det_obj = _resolve_detector(detector, seed=seed, truth_noise_px=truth_noise_px,
                                      truth_false_fraction=truth_false_fraction,
                                      truth_drop_fraction=truth_drop_fraction)
    truth_like = _is_truth_like(det_obj)
    source = _resolve_source(source, name, truth_like)
    from lunanet.coverage import world_info
    from lunanet.detect.evaluate import frame_limits, frame_world, sample_frame_specs

    world = frame_world(world, seed=int(world_seed))
    if catalog is None:
        from lunanet.sim.trial import navigation_catalog  # trial imports this module

        catalog = navigation_catalog(world)
    calibration = None
    if config is None and calibrate_frames > 0:
        config, calibration = calibrate_match_config(
            det_obj, frames=int(calibrate_frames), seed=seed, brightness=brightness,
            source=source, world_seed=world_seed, world=world, camera=camera, catalog=catalog,
        )
    config = config or MatchConfig()
    specs = sample_frame_specs(int(frames), int(seed), region=region,
                               **frame_limits(world, camera, 120.0, region))
    takes_sun = not truth_like and _takes_sun(det_obj)

    n_err = len(errors)
    totals: list[dict[str, int]] = [{} for _ in errors]
    methods = [{"ransac": 0, "cluster": 0, "single": 0, "none": 0} for _ in errors]
    times: list[list[float]] = [[] for _ in errors]
    n_expected = [0] * n_err
    detect_ms: list[float] = []
    identity = "metric"
    it: Any = specs
    if progress:
        from tqdm import tqdm

        it = tqdm(specs, desc=f"evaluate-matcher {name}", unit="frame")
    for spec in it:
        i = spec.index
        frame = make_frame(spec, camera, source=source, brightness=brightness, world=world)
        t0 = time.perf_counter()
        dets, origin = _detect(det_obj, frame, i, camera, takes_sun)
        detect_ms.append((time.perf_counter() - t0) * 1e3)
        identity = "metric" if origin is None else "origin"
        tid = detection_truth_ids(dets, frame, (camera.height, camera.width), origin=origin)
        direction = perturb_position(np.zeros(3), 1.0, np.random.default_rng([int(seed), i, 5]))
        for k, err in enumerate(errors):
            est = cm.Pose(frame.pose.position + err * direction, frame.pose.R)
            t0 = time.perf_counter()
            res = match_craters(dets, catalog, camera, est, position_sigma_m=err, config=config,
                                seed=i)
            times[k].append((time.perf_counter() - t0) * 1e3)
            n_expected[k] += res.n_expected
            methods[k][res.method] += 1
            for key, v in score_matches(res, tid, frame).items():
                totals[k][key] = totals[k].get(key, 0) + v
    out = []
    for k, err in enumerate(errors):
        tot = totals[k]
        t = np.asarray(times[k])
        out.append({
            "detector": name,
            "frames": int(frames),
            "seed": int(seed),
            "pose_error_m": err,
            "position_sigma_m": err,
            "brightness": float(brightness),
            "frame_source": source,
            "region": region,
            "world_seed": int(world_seed),
            **world_info(world),
            "identity": identity,
            "correct_match_rate": _ratio(tot["n_correct"], tot["n_detections_catalog"]),
            "false_match_rate": _ratio(tot["n_false"], tot["n_accepted"]),
            "matches_per_frame": tot["n_accepted"] / int(frames),
            "wrong_identity_rate": _ratio(tot["n_false"] - tot["n_false_sloppy"],
                                          tot["n_accepted"]),
            "n_true_matches": tot["n_detections_catalog"],
            **tot,
            "expected_per_frame": n_expected[k] / int(frames),
            "frames_by_method": methods[k],
            "match_ms_median": float(np.median(t)),
            "match_ms_p90": float(np.percentile(t, 90)),
            "match_ms_max": float(t.max()),
            "detect_ms_median": float(np.median(detect_ms)),
            "config": config.to_dict(),
            "calibration": calibration,
        })
    return out
