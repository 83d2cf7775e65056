"""Identification quality of :func:`lunanet.match.match_craters` on simulated frames.

Frames are those of detector evaluation (:func:`lunanet.protocol.sample_frame_specs`:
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

Frames come from the renderer (:func:`lunanet.render.render_frame`), or, for the ``truth``
detector, may be *synthetic*: the same world's true craters projected with the true pose,
without an image (fast; :func:`lunanet.sim.truth.make_frame`). The ``truth`` detector
(:class:`lunanet.detect.truth.TruthDetector`) reads the frame's true rim ellipses and adds
centre and axis noise, drops a share and injects false detections, so that matching can be
measured independently of detector quality. :func:`calibrate_match_config`
measures a detector's noise model for the matcher on training-region frames.

``world`` picks the true world: ``"synthetic"`` (the library default, the figures made before
the world switch) or ``"real"`` (GLD100 terrain; the catalogs' real errors; frames kept inside
the DEM's coverage, see :func:`lunanet.protocol.frame_limits`). The results record it
(``world``, and ``terrain`` for the real world). Without an explicit ``catalog`` the matcher
predicts from the world's navigation catalog (:func:`lunanet.sim.trial.navigation_catalog`): in
the real world the catalog rims at their DEM rim heights, where the real-terrain frames (and the
synthetic-source truth, :func:`lunanet.sim.truth.synthetic_truth`) place them.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lunanet import camera as cm
from lunanet.catalog import CraterCatalog
from lunanet.coverage import world_info
from lunanet.detect.registry import get_detector, reads_truth, run_detector
from lunanet.detect.truth import TRUTH_NOISE_PX
from lunanet.errors import ConfigError
from lunanet.match import MatchConfig, MatchResult, match_craters
from lunanet.orbit import DEFAULT_ALT_KM
from lunanet.protocol import frame_limits, sample_frame_specs
from lunanet.sim.truth import (
    MatchFrame,
    detection_truth_ids,
    lies_on_crater_rim,
    make_frame,
    perturb_position,
)

__all__ = [
    "FRAME_SOURCES",
    "calibrate_match_config",
    "evaluate_matcher",
    "evaluate_matcher_sweep",
    "score_matches",
]

FRAME_SOURCES = ("auto", "render", "synthetic")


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
    """``(name, detector)`` of a registry name or a detector object; the truth detector gets
    the ``truth_*`` options and the run's seed."""
    if not isinstance(detector, str):
        return str(getattr(detector, "name", type(detector).__name__)), detector
    kwargs: dict[str, Any] = {}
    if detector.strip().lower() == "truth":
        kwargs = {"noise_px": truth_noise_px, "false_fraction": truth_false_fraction,
                  "drop_fraction": truth_drop_fraction, "seed": seed}
    det = get_detector(detector, **kwargs)
    return det.name, det


def _resolve_source(source: str, name: str, truth_like: bool) -> str:
    if source not in FRAME_SOURCES:
        raise ConfigError(f"source must be one of {FRAME_SOURCES}; got {source!r}")
    if source == "auto":
        source = "render"
    if source == "synthetic" and not truth_like:
        raise ConfigError(
            f"detector {name!r} needs rendered images; synthetic frames (no image) only work "
            "with the truth detector"
        )
    return source


def _setup(detector: str | Any, source: str, world: str | Any, world_seed: int,
           catalog: CraterCatalog | None, **truth_options: Any
           ) -> tuple[str, Any, str, Any, CraterCatalog]:
    """The detector (name and object), frame source, world and catalog of a run.

    ``truth_options``: ``seed`` and the ``truth_*`` options of :func:`_resolve_detector`.
    Without a ``catalog``, the world's navigation catalog
    (:func:`lunanet.sim.trial.navigation_catalog`).
    """
    from lunanet.detect.evaluate import frame_world

    name, det_obj = _resolve_detector(detector, **truth_options)
    source = _resolve_source(source, name, reads_truth(det_obj))
    world = frame_world(world, seed=int(world_seed))
    if catalog is None:
        from lunanet.sim.trial import navigation_catalog  # lazy: trial loads the detectors

        catalog = navigation_catalog(world)
    return name, det_obj, source, world, catalog


def _detect(det_obj: Any, frame: MatchFrame, index: int,
            camera: cm.Camera) -> tuple[list[cm.Ellipse], np.ndarray | None]:
    """Run a detector on a frame (:func:`lunanet.detect.run_detector`): the detections and,
    for truth readers, each one's true rim row."""
    return run_detector(det_obj, frame.image, sun_azimuth_image_rad=frame.sun_azimuth_image_rad,
                        truth_ellipses=frame.truth_ellipses,
                        image_shape=(camera.height, camera.width), seed=index)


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
    truth_noise_px: float = TRUTH_NOISE_PX,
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
    if int(frames) != frames or frames < 1:
        raise ConfigError(f"calibration frames must be a whole number >= 1; got {frames}")
    camera = camera or cm.Camera()
    base = base or MatchConfig()
    name, det_obj, source, world, catalog = _setup(
        detector, source, world, world_seed, catalog, seed=seed, truth_noise_px=truth_noise_px,
        truth_false_fraction=truth_false_fraction, truth_drop_fraction=truth_drop_fraction)
    res_xy: list[np.ndarray] = []
    ratio: list[float] = []
    cat_px: list[float] = []
    f = camera.focal_px
    limits = frame_limits(world, camera, DEFAULT_ALT_KM[1], region)
    for spec in sample_frame_specs(int(frames), int(seed), region=region, **limits):
        frame = make_frame(spec, camera, source=source, brightness=brightness, world=world)
        dets, origin = _detect(det_obj, frame, spec.index, camera)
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
    truth_noise_px: float = TRUTH_NOISE_PX,
    truth_false_fraction: float = 0.2,
    truth_drop_fraction: float = 0.0,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the matcher on ``frames`` simulated frames and score it against the truth.

    Parameters
    ----------
    detector : str or Detector
        A name for :func:`lunanet.detect.get_detector` (``"truth"``, with the ``truth_*``
        options; ``"lunanet"``, ``"trinary"``), or a detector object (``detect(image)``, or,
        for a truth reader, ``reads_truth = True`` and ``detect_truth(truth_ellipses, *,
        seed, width, height)``; see :func:`lunanet.detect.run_detector`).
    frames : int
        Number of frames (>= 1).
    seed : int
        Seed of the poses and suns (:func:`lunanet.protocol.sample_frame_specs`), the
        pose errors and the truth detector.
    pose_error_m : float
        Size of the estimated-position error, m (>= 0); also the stated 1-sigma per axis.
    brightness : float
        Renderer brightness (1.0 standard; 0.7 dark, 1.3 bright).
    source : {"auto", "render", "synthetic"}
        Frame source; ``"auto"`` is ``"render"``; ``"synthetic"`` (no image) is for the truth
        detector only.
    region : {"held_out", "train", "any"}
        Where frame centres go (:func:`lunanet.protocol.sample_frame_specs`; the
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
    truth_noise_px: float = TRUTH_NOISE_PX,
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
    name, det_obj, source, world, catalog = _setup(
        detector, source, world, world_seed, catalog, seed=seed, truth_noise_px=truth_noise_px,
        truth_false_fraction=truth_false_fraction, truth_drop_fraction=truth_drop_fraction)
    calibration = None
    if config is None and calibrate_frames > 0:
        config, calibration = calibrate_match_config(
            det_obj, frames=int(calibrate_frames), seed=seed, brightness=brightness,
            source=source, world_seed=world_seed, world=world, camera=camera, catalog=catalog,
        )
    config = config or MatchConfig()
    if getattr(world, "kind", None) == "wac":  # real pixels: at the wac world's altitude
        from lunanet.world import WAC_ALT_KM

        specs = sample_frame_specs(int(frames), int(seed), region=region,
                                   alt_km_range=(WAC_ALT_KM, WAC_ALT_KM),
                                   **frame_limits(world, camera, WAC_ALT_KM + 2.0, region))
    else:
        specs = sample_frame_specs(int(frames), int(seed), region=region,
                                   **frame_limits(world, camera, DEFAULT_ALT_KM[1], region))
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
        dets, origin = _detect(det_obj, frame, i, camera)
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
