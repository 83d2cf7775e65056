"""Fresh simulated frames for detector evaluation, and running a detector over them.

The frames follow the experiment protocol of :mod:`lunanet.protocol`: evaluation frames are
centred in the held-out longitudes (``region="held_out"``, the default), training and tuning
frames outside them (``region="train"``), each region with its own random stream, the same
seed giving the same poses and sun for every brightness
(:func:`lunanet.protocol.sample_frame_specs`). Every evaluation records the renderer
fingerprint (:func:`lunanet.protocol.renderer_fingerprint`).

Worlds
------
Frames are rendered in the synthetic world (the default here, so that existing figures stay
reproducible) or, with ``world="real"``, on the GLD100 terrain
(:func:`lunanet.world.make_world`). In the real world every frame's footprint must lie inside
the DEM's coverage and real-world training frames keep off the real-imagery test strips
(:func:`lunanet.protocol.frame_limits`); a region the DEM does not cover is a clear error.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lunanet.camera import Camera
from lunanet.detect.metrics import (
    DetectionScore,
    FrameMatch,
    aggregate_matches,
    ellipse_array,
    match_detections,
    precision_by_radius,
    recall_by_radius,
)
from lunanet.detect.registry import get_detector, run_detector, uses_sun
from lunanet.errors import ConfigError
from lunanet.orbit import DEFAULT_ALT_KM
from lunanet.protocol import frame_limits, renderer_fingerprint, sample_frame_specs

__all__ = [
    "CATALOG_SIZED_MIN_DIAMETER_KM",
    "DetectorEvaluation",
    "evaluate",
    "evaluate_detector",
    "frame_world",
    "generate_frames",
    "timing_summary",
]


def frame_world(world: Any = "synthetic", *, seed: int = 0, dem_dir: Any = None) -> Any:
    """A world object from a kind (``"synthetic"``, ``"real"``) or a world itself.

    Kinds go through :func:`lunanet.world.make_world` (cached there).
    """
    if not isinstance(world, str):
        return world
    from lunanet.world import make_world

    return make_world(world, seed=seed, dem_dir=dem_dir)


def generate_frames(
    n_frames: int,
    seed: int,
    brightness: float = 1.0,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = DEFAULT_ALT_KM,
    sun_elevation_deg: tuple[float, float] = (15.0, 45.0),
    camera: Camera | None = None,
    progress: bool = False,
    world: Any = "synthetic",
) -> list[Any]:
    """Render the frames of :func:`lunanet.protocol.sample_frame_specs` with
    :func:`lunanet.render.render_frame`.

    ``world`` is a kind (``"synthetic"``, ``"real"``) or a world object; in the real world
    the frames stay inside the DEM's coverage (:func:`lunanet.protocol.frame_limits`).
    Returns a list of :class:`lunanet.render.Frame` (image, truth, pose, sun, ...).
    """
    from lunanet.render import Sun, render_frame  # lazy: the renderer is a heavier stage

    if not (np.isfinite(brightness) and brightness > 0):
        raise ConfigError(f"brightness must be a positive number; got {brightness}")
    cam = camera if camera is not None else Camera()
    w = frame_world(world)
    specs = sample_frame_specs(
        n_frames, seed, region=region, alt_km_range=alt_km_range,
        sun_elevation_deg=sun_elevation_deg, **frame_limits(w, cam, alt_km_range[1], region),
    )
    frames = []
    for spec in _progress(specs, progress, "render"):
        sun = Sun(spec.sun_elevation_deg, spec.sun_azimuth_deg)
        frames.append(render_frame(spec.pose, cam, sun, brightness, spec.render_seed, world=w))
    return frames


CATALOG_SIZED_MIN_DIAMETER_KM = 5.0 * 1.25
"""Smallest detection diameter, km, that the catalog truth can confirm or refute: the catalogs
stop at 5 km (Povilaitis 2018: 5-20 km within +-60 deg; Head 2010: >= 20 km), and a match needs
radii within 25 %, so a detection below 6.25 km could only match a crater under 5 km, which the
truth of the real-terrain world does not hold (its DEM does show them).
``precision_catalog_sized`` counts only detections at least this large; in the synthetic world,
whose truth holds every crater drawn, it is the precision of those detections alone."""


def _progress(items: Sequence[Any], enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="frame", leave=False)


@dataclass(frozen=True, eq=False)
class DetectorEvaluation:
    """Scores of one detector over a set of frames.

    Attributes
    ----------
    detector : str
        Detector name.
    score : DetectionScore
        Micro-averaged precision, recall, F1 and median errors.
    ms_per_frame : numpy.ndarray
        Wall time of each ``detector.detect`` call, ms.
    cpu_ms_per_frame : numpy.ndarray
        Process CPU time of each call, ms (``time.process_time``: less sensitive than the wall
        time to other jobs on a shared machine; it counts all threads).
    matches : list of FrameMatch
        Per-frame matching.
    sun_given : bool
        Whether the true sun azimuth in the image was passed to the detector (only detectors
        that use it get it: ``uses_sun``).
    settings : dict
        How the frames were made (seed, brightness, region, ...).
    catalog_sized : (int, int)
        Detections of diameter >= :data:`CATALOG_SIZED_MIN_DIAMETER_KM` (at the frame's nadir
        ground sample) and how many of them match a true crater.
    """

    detector: str
    score: DetectionScore
    ms_per_frame: np.ndarray
    matches: list[FrameMatch] = field(repr=False)
    cpu_ms_per_frame: np.ndarray = field(default_factory=lambda: np.empty(0))
    sun_given: bool = False
    settings: dict[str, Any] = field(default_factory=dict)
    catalog_sized: tuple[int, int] = (0, 0)

    def to_dict(self) -> dict[str, Any]:
        """The ``evaluate-detector`` JSON: ``precision``, ``recall``, ``f1``, errors, timing."""
        ms = self.ms_per_frame
        out: dict[str, Any] = {"detector": self.detector}
        out.update(self.score.to_dict())
        out.update(
            {
                **timing_summary(ms, self.cpu_ms_per_frame),
                "sun_given": bool(self.sun_given),
                "recall_by_radius_px": recall_by_radius(self.matches),
                "precision_by_radius_px": precision_by_radius(self.matches),
            }
        )
        n, tp = self.catalog_sized
        out.update({"precision_catalog_sized": tp / n if n else None,
                    "n_detections_catalog_sized": int(n),
                    "catalog_sized_min_diameter_km": CATALOG_SIZED_MIN_DIAMETER_KM})
        out.update(self.settings)
        return out


def timing_summary(ms: np.ndarray, cpu_ms: np.ndarray) -> dict[str, float | None]:
    """The timing keys of the evaluation JSONs from per-call wall and CPU times (ms):
    ``ms_per_frame`` (median), ``ms_per_frame_mean``, ``ms_per_frame_p90`` and
    ``cpu_ms_per_frame`` (median); None where there are no calls."""
    ms, cpu_ms = np.asarray(ms, dtype=float), np.asarray(cpu_ms, dtype=float)
    return {
        "ms_per_frame": float(np.median(ms)) if len(ms) else None,
        "ms_per_frame_mean": float(np.mean(ms)) if len(ms) else None,
        "ms_per_frame_p90": float(np.percentile(ms, 90)) if len(ms) else None,
        "cpu_ms_per_frame": float(np.median(cpu_ms)) if len(cpu_ms) else None,
    }


def evaluate_detector(
    detector: Any,
    frames: Sequence[Any],
    *,
    give_sun: bool = True,
    progress: bool = False,
    settings: dict[str, Any] | None = None,
) -> DetectorEvaluation:
    """Run ``detector`` over rendered frames, time each call, and score it against the truth.

    Parameters
    ----------
    detector : Detector
        A detector of the registry (:func:`lunanet.detect.get_detector`), or anything with
        ``detect(image) -> list[Ellipse]`` (and a ``name``); run with
        :func:`lunanet.detect.run_detector` (a truth reader gets the frame's true rims).
    frames : sequence of lunanet.render.Frame
        Frames with ``image``, ``truth.ellipses``, ``truth.catalog_id`` and
        ``sun_azimuth_image_rad``.
    give_sun : bool
        Pass the frame's true sun azimuth in the image to detectors that use it
        (``uses_sun``; a navigation system knows the sun direction); with False they
        estimate it from the image.
    progress : bool
        Show a progress bar.
    settings : dict, optional
        Recorded in the result as they are.

    Notes
    -----
    Only the ``detect`` call is timed (``time.perf_counter`` and ``time.process_time``), not
    rendering or scoring.
    """
    takes_sun = give_sun and uses_sun(detector)
    times, cpu = [], []
    matches = []
    n_sized = tp_sized = 0
    for i, fr in enumerate(_progress(frames, progress, getattr(detector, "name", "detect"))):
        sun = fr.sun_azimuth_image_rad if give_sun else None
        t0, c0 = time.perf_counter(), time.process_time()
        dets, _ = run_detector(detector, fr.image, sun_azimuth_image_rad=sun,
                               truth_ellipses=fr.truth.ellipses, seed=i)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        m = match_detections(dets, fr.truth.ellipses, fr.truth.catalog_id, fr.image.shape[:2])
        matches.append(m)
        d = ellipse_array(dets)
        gsd_km = fr.camera.ground_sample_m(fr.pose.altitude_m) / 1e3
        sized = 2.0 * np.sqrt(np.abs(d[:, 2] * d[:, 3])) * gsd_km >= CATALOG_SIZED_MIN_DIAMETER_KM
        n_sized += int(sized.sum())
        tp_sized += int(sized[m.det_index].sum())
    return DetectorEvaluation(
        detector=str(getattr(detector, "name", type(detector).__name__)),
        score=aggregate_matches(matches),
        ms_per_frame=np.asarray(times, dtype=float),
        matches=matches,
        cpu_ms_per_frame=np.asarray(cpu, dtype=float),
        sun_given=takes_sun,
        settings=dict(settings or {}),
        catalog_sized=(n_sized, tp_sized),
    )


def evaluate(
    detector: str | Any,
    n_frames: int = 40,
    seed: int = 0,
    brightness: float = 1.0,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = DEFAULT_ALT_KM,
    give_sun: bool = True,
    progress: bool = False,
    world: Any = "synthetic",
) -> DetectorEvaluation:
    """Generate fresh frames and evaluate a detector (by name or object) on them.

    This is what ``lunanet evaluate-detector`` runs; see :func:`generate_frames` and
    :func:`evaluate_detector` for the parameters. The settings record the world
    (``world``, and for the real world ``terrain``: the DEM's source and files).
    """
    from lunanet.coverage import world_info

    det = get_detector(detector) if isinstance(detector, str) else detector
    renderer = renderer_fingerprint()  # before rendering: the code that renders these frames
    w = frame_world(world)
    frames = generate_frames(
        n_frames, seed, brightness, region=region, alt_km_range=alt_km_range, progress=progress,
        world=w,
    )
    settings = {
        "frames": int(n_frames),
        "seed": int(seed),
        "brightness": float(brightness),
        "region": region,
        "alt_km_range": [float(alt_km_range[0]), float(alt_km_range[1])],
        "renderer": renderer,
        **world_info(w),
    }
    return evaluate_detector(det, frames, give_sun=give_sun, progress=progress, settings=settings)
