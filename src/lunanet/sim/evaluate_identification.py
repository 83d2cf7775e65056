"""Quality of lost-in-space identification (:func:`lunanet.identify.identify_craters`) on
simulated frames.

Frames are those of detector and matcher evaluation (:func:`lunanet.protocol.sample_frame_specs`,
held-out longitudes 150-180 E by default), at ``alt_km_range`` (default 100 km exactly, the
issue's target altitude). Each frame is rendered (or, for the truth detector, may be synthetic),
detected, and identified with **no position prior**: the identifier gets the detections, the
camera, the altitude with a seeded error (``altitude_sigma_m``) and, by default, the true
attitude (a star tracker; ``attitude_known=False``: a nadir camera of unknown rotation about
its boresight).

A detection's true identity is that of :func:`lunanet.sim.truth.detection_truth_ids` (exact for
the truth detector, the detector-metric rule otherwise); an identified detection is *right*
when its catalog id is its true one, or when it has no true identity but lies on that crater's
true rim under the loose rule of :func:`lunanet.sim.truth.lies_on_crater_rim` (the right crater,
found too imprecisely for the detector metric).

A frame's identification is

* **correct**: accepted, position within ``correct_position_m`` (default 5 km) of the truth, and
  at least half of its identities right;
* **wrong**: accepted and not correct;
* **refused**: the identifier declined.

Rates are over the *eligible* frames, those with at least ``min_catalog_detections`` (5)
distinct catalog craters among the detections (the issue's target population):
``correct_identification_rate``, ``false_identification_rate``, ``refusal_rate``; the same over
every frame carry ``_all``. ``position_error_m_median`` is over the correct eligible frames
(``position_error_m_p95`` too), ``median_ms`` over every frame's :func:`identify_craters`
call (wall time; ``cpu_ms_*``: the calling thread's CPU time, which a loaded machine
inflates far less).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lunanet import camera as cm
from lunanet.catalog import CraterCatalog
from lunanet.coverage import world_info
from lunanet.detect.truth import TRUTH_NOISE_PX
from lunanet.errors import ConfigError
from lunanet.protocol import frame_limits, sample_frame_specs
from lunanet.sim.evaluate_matcher import _detect, _setup
from lunanet.sim.truth import detection_truth_ids, lies_on_crater_rim, make_frame

__all__ = ["evaluate_identification", "score_identification"]


def score_identification(ident: Any, truth_id: np.ndarray, frame: Any, *,
                         correct_position_m: float = 5000.0) -> dict[str, Any]:
    """One frame's outcome: ``refused``, ``correct``, ``wrong``, ``position_error_m``, and the
    identity counts (``n_identified``, ``n_identity_right``)."""
    truth_id = np.asarray(truth_id, dtype=int)
    out: dict[str, Any] = {"refused": bool(ident.refused), "correct": False, "wrong": False,
                           "position_error_m": None, "n_identified": int(ident.n_identified),
                           "n_identity_right": 0}
    if ident.refused:
        return out
    right = 0
    for k, cid in zip(ident.detection_indices.tolist(), ident.catalog_ids.tolist(), strict=True):
        tid = int(truth_id[k])
        if tid == cid or (tid == -2 and lies_on_crater_rim(ident.detections[k], cid, frame)):
            right += 1
    err = float(np.linalg.norm(ident.position_m - frame.pose.position))
    out["n_identity_right"] = right
    out["position_error_m"] = err
    out["correct"] = bool(err <= correct_position_m and 2 * right >= ident.n_identified)
    out["wrong"] = not out["correct"]
    return out


def _rate(num: int, den: int) -> float | None:
    return float(num) / den if den else None


def evaluate_identification(
    *,
    detector: str | Any = "lunanet",
    frames: int = 100,
    seed: int = 0,
    world: str | Any = "real",
    brightness: float = 1.0,
    source: str = "auto",
    region: str = "held_out",
    alt_km_range: tuple[float, float] = (100.0, 100.0),
    attitude_known: bool = True,
    altitude_sigma_m: float = 1000.0,
    min_catalog_detections: int = 5,
    correct_position_m: float = 5000.0,
    world_seed: int = 0,
    camera: cm.Camera | None = None,
    catalog: CraterCatalog | None = None,
    index: Any = None,
    config: Any = None,
    truth_noise_px: float = TRUTH_NOISE_PX,
    truth_false_fraction: float = 0.2,
    truth_drop_fraction: float = 0.0,
    keep_frames: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Run lost-in-space identification on ``frames`` simulated frames and score it.

    Parameters
    ----------
    detector : str or Detector
        ``"lunanet"`` (shipped weights), ``"trinary"``, ``"truth"`` (with the ``truth_*``
        options), or a detector object (see :func:`lunanet.sim.evaluate_matcher.evaluate_matcher`).
    frames, seed : int
        Number of frames (>= 1) and the seed of the poses, suns, altitude errors and truth noise.
    world : {"real", "synthetic"} or World
        The true world (real: GLD100 terrain, needs the DEM to cover the frames).
    brightness : float
        Renderer brightness.
    source : {"auto", "render", "synthetic"}
        Frame source (``"synthetic"``: no image, truth detector only).
    region : {"held_out", "train", "any"}
        Where frame centres go.
    alt_km_range : (float, float)
        Altitude range of the frames, km.
    attitude_known : bool
        Give the true attitude to the identifier (default), or ``None``.
    altitude_sigma_m : float
        1-sigma error of the altitude given to the identifier, m (seeded per frame).
    min_catalog_detections : int
        Catalog craters among the detections that make a frame eligible.
    correct_position_m : float
        Largest position error of a correct identification, m.
    world_seed : int
        Seed of the true world.
    camera, catalog, index, config : optional
        Camera (default 256 px, 70 deg), catalog (default: the world's navigation catalog, on the
        DEM in the real world), a loaded :class:`lunanet.identify.CatalogIndex` of it, an
        :class:`lunanet.identify.IdentifyConfig`.
    keep_frames : bool
        Return the per-frame records under ``"per_frame"``.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    dict
        The rates of the module docstring, their counts, ``position_error_m_median`` /
        ``_p95`` / ``_max``, ``median_ms`` / ``p90_ms`` / ``max_ms`` (identify only),
        ``detect_ms_median``, ``frames_eligible``, the index's load and build figures, the
        world and detector.
    """
    from lunanet.identify import IdentifyConfig, band_catalog, identify_craters, load_index

    if int(frames) != frames or frames < 1:
        raise ConfigError(f"frames must be a whole number >= 1; got {frames}")
    if int(seed) != seed or seed < 0:
        raise ConfigError(f"seed must be a whole number >= 0; got {seed}")
    if not (np.isfinite(brightness) and brightness > 0):
        raise ConfigError(f"brightness must be a finite number > 0; got {brightness}")
    if not (np.isfinite(altitude_sigma_m) and altitude_sigma_m >= 0):
        raise ConfigError(f"altitude_sigma_m must be a finite number >= 0 m; got "
                          f"{altitude_sigma_m}")
    if int(min_catalog_detections) != min_catalog_detections or min_catalog_detections < 0:
        raise ConfigError(f"min_catalog_detections must be a whole number >= 0; got "
                          f"{min_catalog_detections}")
    if not (np.isfinite(correct_position_m) and correct_position_m > 0):
        raise ConfigError(f"correct_position_m must be a number > 0 m; got {correct_position_m}")
    camera = camera or cm.Camera()
    config = config or IdentifyConfig()
    name, det_obj, source, world, catalog = _setup(
        detector, source, world, world_seed, catalog, seed=seed, truth_noise_px=truth_noise_px,
        truth_false_fraction=truth_false_fraction, truth_drop_fraction=truth_drop_fraction)
    t0 = time.perf_counter()
    given_index = index
    if index is None:
        # One index per altitude band the frames can fall in (lunanet.identify.band_catalog:
        # a dense map gets the craters a frame from there can show), made before the frames.
        bands = {}
        for alt_km in np.linspace(min(alt_km_range), max(alt_km_range), 9):
            band, _ = band_catalog(catalog, camera.focal_px, float(alt_km) * 1e3)
            bands[id(band)] = band
        indexes = [load_index(band) for band in bands.values()]
        for idx in indexes:
            _ = idx.baseline_tree if attitude_known else idx.shape_tree
        index = max(indexes, key=len)  # its figures are reported
    else:
        _ = index.baseline_tree if attitude_known else index.shape_tree
    index_ready_s = time.perf_counter() - t0
    specs = sample_frame_specs(int(frames), int(seed), region=region,
                               alt_km_range=tuple(alt_km_range),
                               **frame_limits(world, camera, float(max(alt_km_range)), region))
    it: Any = specs
    if progress:
        from tqdm import tqdm

        it = tqdm(specs, desc=f"evaluate-identification {name}", unit="frame")
    records: list[dict[str, Any]] = []
    ms: list[float] = []
    cpu_ms: list[float] = []
    detect_ms: list[float] = []
    identity = "metric"
    for spec in it:
        i = spec.index
        frame = make_frame(spec, camera, source=source, brightness=brightness, world=world)
        t1 = time.perf_counter()
        dets, origin = _detect(det_obj, frame, i, camera)
        detect_ms.append((time.perf_counter() - t1) * 1e3)
        identity = "metric" if origin is None else "origin"
        tid = detection_truth_ids(dets, frame, (camera.height, camera.width), origin=origin)
        rng = np.random.default_rng([int(seed), int(i), 11])
        alt_given = frame.pose.altitude_m + float(altitude_sigma_m) * float(rng.standard_normal())
        c0 = time.thread_time()
        ident = identify_craters(dets, camera, altitude_m=alt_given,
                                 attitude=frame.pose.R if attitude_known else None,
                                 index=given_index,
                                 catalog=None if given_index is not None else catalog,
                                 config=config)
        cpu_ms.append((time.thread_time() - c0) * 1e3)
        ms.append(ident.elapsed_ms)
        sc = score_identification(ident, tid, frame, correct_position_m=correct_position_m)
        n_cat = int(len(np.unique(tid[tid >= 0])))
        records.append({
            "index": int(i), "lat_deg": spec.lat_deg, "lon_deg": spec.lon_deg,
            "alt_km": frame.pose.altitude_m / 1e3,
            "altitude_given_km": alt_given / 1e3,
            "n_detections": len(tid), "n_detected_catalog": n_cat,
            "eligible": n_cat >= int(min_catalog_detections),
            **sc, "reason": ident.reason, "n_verified": ident.n_verified,
            "runner_up_verified": ident.runner_up_verified,
            "confidence": ident.confidence, "ms": ident.elapsed_ms,
        })
    elig = [r for r in records if r["eligible"]]
    n_el = len(elig)
    n_all = len(records)

    def count(rows: list[dict], key: str) -> int:
        return sum(1 for r in rows if r[key])

    errs = np.array([r["position_error_m"] for r in elig if r["correct"]], dtype=float)
    errs_acc = np.array([r["position_error_m"] for r in records if not r["refused"]],
                        dtype=float)
    t = np.asarray(ms)
    out: dict[str, Any] = {
        "detector": name,
        "frames": int(frames),
        "seed": int(seed),
        "brightness": float(brightness),
        "frame_source": source,
        "region": region,
        "alt_km_range": [float(a) for a in alt_km_range],
        "attitude_known": bool(attitude_known),
        "altitude_sigma_m": float(altitude_sigma_m),
        "world_seed": int(world_seed),
        **world_info(world),
        "identity": identity,
        "min_catalog_detections": int(min_catalog_detections),
        "correct_position_m": float(correct_position_m),
        "frames_eligible": n_el,
        "correct_identification_rate": _rate(count(elig, "correct"), n_el),
        "false_identification_rate": _rate(count(elig, "wrong"), n_el),
        "refusal_rate": _rate(count(elig, "refused"), n_el),
        "n_correct": count(elig, "correct"),
        "n_wrong": count(elig, "wrong"),
        "n_refused": count(elig, "refused"),
        "correct_identification_rate_all": _rate(count(records, "correct"), n_all),
        "false_identification_rate_all": _rate(count(records, "wrong"), n_all),
        "refusal_rate_all": _rate(count(records, "refused"), n_all),
        "n_correct_all": count(records, "correct"),
        "n_wrong_all": count(records, "wrong"),
        "n_refused_all": count(records, "refused"),
        "position_error_m_median": float(np.median(errs)) if len(errs) else None,
        "position_error_m_p95": float(np.percentile(errs, 95)) if len(errs) else None,
        "position_error_m_max": float(errs.max()) if len(errs) else None,
        "position_error_m_median_accepted": float(np.median(errs_acc)) if len(errs_acc)
        else None,
        "identities_right_fraction": _rate(sum(r["n_identity_right"] for r in records),
                                           sum(r["n_identified"] for r in records
                                               if not r["refused"])),
        "detected_catalog_per_frame": float(np.mean([r["n_detected_catalog"]
                                                     for r in records])),
        "detections_per_frame": float(np.mean([r["n_detections"] for r in records])),
        "median_ms": float(np.median(t)),
        "p90_ms": float(np.percentile(t, 90)),
        "max_ms": float(t.max()),
        "cpu_ms_median": float(np.median(cpu_ms)),
        "cpu_ms_p90": float(np.percentile(cpu_ms, 90)),
        "cpu_ms_max": float(np.max(cpu_ms)),
        "detect_ms_median": float(np.median(detect_ms)),
        "index_pairs": len(index),
        "index_craters": len(index.catalog),
        "index_source": index.source,
        "index_build_s": float(index.build_s),
        "index_ready_s": float(index_ready_s),
        "index_catalog_sha256": index.catalog_sha256,
        "config": config.to_dict(),
    }
    if keep_frames:
        out["per_frame"] = records
    return out
