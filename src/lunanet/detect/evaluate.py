"""Fresh simulated frames for detector evaluation, and running a detector over them.

Held-out places
---------------
Detectors are trained and tuned on some places of the Moon and tested on others. The held-out
region is the band of east longitudes ``[150, 180)`` deg (all latitudes; the ground tracks stay
within ±55° latitude): :func:`is_held_out` says whether a place is in it.

* **Evaluation** frames (``region="held_out"``, the default) are centred (sub-camera point) in
  the band.
* **Training and tuning** frames (``region="train"``) are centred at least ``TRAIN_MARGIN_DEG``
  (10 deg) of longitude outside it, so that no training footprint overlaps an evaluation
  footprint (a 256 px, 70 deg frame from 120 km spans at most about ±7 deg of longitude at
  ±55 deg latitude). A training-set builder should keep only places where
  ``not is_held_out(lat_deg, lon_deg, margin_deg=TRAIN_MARGIN_DEG)``.

Frame streams are also separated by seed: the random stream of a region is seeded from
``(seed, region tag)``, so evaluation and training frames never share draws, and the same seed
gives the same poses and sun for every brightness (brightness comparisons are paired).

A frame is drawn as: a near-circular orbit from
:func:`lunanet.orbit.sample_initial_conditions` (altitude uniform in ``alt_km_range``, default
80-120 km), its node rotated so that the sub-camera point falls at a longitude drawn uniformly
in the region (rotating the node about the spin axis rotates the state rigidly, latitude
unchanged), its epoch state from :func:`lunanet.orbit.circular_orbit_state`, a nadir pose
(:func:`lunanet.camera.nadir_pose`), and a sun at elevation uniform in ``sun_elevation_deg``
(default 15-45 deg) and azimuth uniform in [0, 360) deg; the renderer's sensor-noise seed is
drawn from the same stream.

Worlds
------
Frames are rendered in the synthetic world (the default here, so that existing figures stay
reproducible) or, with ``world="real"``, on the GLD100 terrain
(:func:`lunanet.world.make_world`). In the real world every frame's footprint must lie inside
the DEM's coverage: draws whose footprint (:func:`lunanet.coverage.footprint_margin_deg` at the
highest altitude) leaves it are drawn again, and a region the DEM does not cover is a clear
error. Real-world *training* frames (``region="train"``) also keep their footprint off the
real-imagery test strips (:data:`lunanet.render.imagery.TRAIN_EXCLUDED_LON_DEG`: 75-105 E and
150-180 E), since there the terrain is the test terrain.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, nadir_pose
from lunanet.detect.metrics import (
    DetectionScore,
    FrameMatch,
    aggregate_matches,
    match_detections,
    recall_by_radius,
)
from lunanet.errors import ConfigError
from lunanet.orbit import circular_orbit_state, inside_coverage, sample_initial_conditions

__all__ = [
    "HELD_OUT_LON_DEG",
    "MAX_DRAWS_PER_FRAME",
    "REGIONS",
    "TRAIN_MARGIN_DEG",
    "DetectorEvaluation",
    "FrameSpec",
    "evaluate",
    "evaluate_detector",
    "frame_limits",
    "frame_world",
    "generate_frames",
    "is_held_out",
    "renderer_fingerprint",
    "resolve_detector",
    "sample_frame_specs",
]

HELD_OUT_LON_DEG: tuple[float, float] = (150.0, 180.0)
"""East longitudes (deg) held out of training and tuning, ``[lo, hi)``."""

TRAIN_MARGIN_DEG: float = 10.0
"""Longitude gap (deg) between training frame centres and the held-out band."""

MAX_DRAWS_PER_FRAME: int = 5000
"""Draws tried per frame before a region is declared outside the world's coverage."""

REGIONS = ("held_out", "train", "any")
_REGION_TAG = {"held_out": 0x4E11, "train": 0x7A1E, "any": 0xA11}


def _wrap_lon(lon_deg: np.ndarray) -> np.ndarray:
    """East longitude wrapped to [-180, 180) deg."""
    return np.mod(np.asarray(lon_deg, dtype=float) + 180.0, 360.0) - 180.0


def is_held_out(lat_deg: Any, lon_deg: Any, *, margin_deg: float = 0.0) -> np.ndarray | bool:
    """Whether places are in the held-out test region (grown by ``margin_deg``).

    Parameters
    ----------
    lat_deg : float or array_like
        Planetocentric latitude, **degrees** (unused by the current longitude band; kept so
        the region can change without changing callers).
    lon_deg : float or array_like
        East longitude, **degrees**, any wrapping (-30 and 330 are the same place).
    margin_deg : float
        Grow the band by this many degrees on both sides (use :data:`TRAIN_MARGIN_DEG` when
        deciding what a training set may use).

    Returns
    -------
    bool or numpy.ndarray of bool
        True where ``lon`` lies in ``[150 - margin, 180 + margin)`` deg east (modulo 360).
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = _wrap_lon(lon_deg)
    if margin_deg < 0 or not np.isfinite(margin_deg):
        raise ConfigError(f"margin_deg must be >= 0; got {margin_deg}")
    lo, hi = HELD_OUT_LON_DEG
    width = (hi - lo) + 2 * margin_deg
    rel = np.mod(lon - (lo - margin_deg), 360.0)
    out = (rel < width) & np.isfinite(lat)
    return bool(out) if out.ndim == 0 else out


@dataclass(frozen=True, eq=False)
class FrameSpec:
    """Everything needed to render one evaluation frame.

    Attributes
    ----------
    index : int
        Frame number within its set.
    pose : Pose
        Nadir camera pose (MCMF).
    lat_deg, lon_deg, alt_km : float
        Sub-camera point and altitude (edge units).
    sun_elevation_deg, sun_azimuth_deg : float
        Sun above the local horizon, and its azimuth from local north, clockwise.
    render_seed : int
        Seed of the renderer (sensor noise).
    """

    index: int
    pose: Pose
    lat_deg: float
    lon_deg: float
    alt_km: float
    sun_elevation_deg: float
    sun_azimuth_deg: float
    render_seed: int


def _target_lon(rng: np.random.Generator, region: str) -> float | None:
    lo, hi = HELD_OUT_LON_DEG
    if region == "held_out":
        return float(rng.uniform(lo, hi))
    if region == "train":
        # Complement of the band grown by the margin, as one interval starting after it.
        start = hi + TRAIN_MARGIN_DEG
        length = 360.0 - (hi - lo) - 2 * TRAIN_MARGIN_DEG
        return float(_wrap_lon(start + rng.uniform(0.0, length)))
    return None


def sample_frame_specs(
    n_frames: int,
    seed: int,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = (80.0, 120.0),
    sun_elevation_deg: tuple[float, float] = (15.0, 45.0),
    coverage: Sequence[Sequence[float]] | None = None,
    margin_deg: float = 0.0,
    exclude_lon_deg: Sequence[tuple[float, float]] = (),
) -> list[FrameSpec]:
    """Draw ``n_frames`` random poses and suns, deterministically from ``seed`` and ``region``.

    Parameters
    ----------
    n_frames : int
        Number of frames, >= 1.
    seed : int
        Seed; with ``region`` it fixes every draw.
    region : {"held_out", "train", "any"}
        Where frame centres go (see the module docstring).
    alt_km_range : (float, float)
        Altitude range, km.
    sun_elevation_deg : (float, float)
        Sun elevation range, deg.
    coverage : sequence of (lat_min, lat_max, lon_min, lon_max), optional
        Where the world has terrain (deg; ``Dem.bounds_deg()``): a frame whose footprint
        disc (``margin_deg``) leaves it is drawn again. ``None``: anywhere (the draws are
        then exactly those made before coverage existed).
    margin_deg : float
        Footprint radius, degrees of arc.
    exclude_lon_deg : sequence of (lon_lo, lon_hi)
        East-longitude bands (deg) no footprint may touch (drawn again otherwise).

    Raises
    ------
    ConfigError
        Bad options, or no frame of ``region`` fits the coverage (after
        :data:`MAX_DRAWS_PER_FRAME` draws).
    """
    if region not in REGIONS:
        raise ConfigError(f"region must be one of {REGIONS}; got {region!r}")
    if int(n_frames) != n_frames or n_frames < 1:
        raise ConfigError(f"the number of frames must be a whole number >= 1; got {n_frames}")
    el_lo, el_hi = sun_elevation_deg
    if not (0.0 < el_lo <= el_hi < 90.0):
        raise ConfigError(f"sun elevations must satisfy 0 < lo <= hi < 90 deg; got "
                          f"{sun_elevation_deg}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _REGION_TAG[region]]))
    specs = []
    limited = coverage is not None or len(exclude_lon_deg) > 0
    if coverage is not None and not _region_meets(region, coverage):
        raise ConfigError(
            f"the world's terrain coverage {_show_boxes(coverage)} (deg: lat min, lat max, lon "
            f"min, lon max) has no ground at the longitudes of region {region!r} "
            f"({_region_text(region)}); use another region (--region any), a DEM that covers "
            "it (LUNANET_DEM_DIR) or --world synthetic"
        )
    for i in range(int(n_frames)):
        for _ in range(MAX_DRAWS_PER_FRAME if limited else 1):
            ic = sample_initial_conditions(rng, alt_km_range=alt_km_range)
            r, v = circular_orbit_state(ic)
            target = _target_lon(rng, region)
            if target is None and coverage is not None:
                target = _covered_lon(rng, coverage)
            if target is not None:
                _, lon, _ = moon.vector_to_latlon(r)
                ic = replace(ic, raan=float(np.mod(ic.raan + np.radians(target) - lon,
                                                   2 * np.pi)))
                r, v = circular_orbit_state(ic)
            lat, lon, alt = moon.vector_to_latlon(r)
            if not limited or _footprint_allowed(np.degrees(lat), np.degrees(lon), coverage,
                                                 margin_deg, exclude_lon_deg):
                break
        else:
            raise ConfigError(
                f"no frame of region {region!r} at {alt_km_range[0]:g}-{alt_km_range[1]:g} km "
                f"fits the world's terrain coverage {_show_boxes(coverage)} (deg: lat min, lat "
                f"max, lon min, lon max) with its footprint radius of {margin_deg:.2f} deg"
                + (f", off the longitudes {list(exclude_lon_deg)}" if exclude_lon_deg else "")
                + f" ({MAX_DRAWS_PER_FRAME} draws); use another region (--region any), a DEM "
                "that covers it (LUNANET_DEM_DIR) or --world synthetic"
            )
        el = float(rng.uniform(el_lo, el_hi))
        az = float(rng.uniform(0.0, 360.0))
        rseed = int(rng.integers(0, 2**31 - 1))
        specs.append(
            FrameSpec(i, nadir_pose(r, v), float(np.degrees(lat)), float(np.degrees(lon)),
                      float(alt) / 1e3, el, az, rseed)
        )
    return specs


def _covered_lon(rng: np.random.Generator, coverage: Sequence[Sequence[float]]) -> float:
    """An east longitude (deg) uniform over the coverage boxes' longitude spans (region "any"
    in a world with coverage: the frame centre is moved there, its latitude kept)."""
    spans = np.array([float(b[3]) - float(b[2]) for b in coverage])
    k = int(rng.choice(len(spans), p=spans / spans.sum()))
    return float(_wrap_lon(float(coverage[k][2]) + rng.uniform(0.0, spans[k])))


def _region_lon(region: str) -> tuple[float, float]:
    """``(start, length)`` of a region's east longitudes, deg (as :func:`_target_lon`)."""
    lo, hi = HELD_OUT_LON_DEG
    if region == "held_out":
        return lo, hi - lo
    if region == "train":
        return hi + TRAIN_MARGIN_DEG, 360.0 - (hi - lo) - 2 * TRAIN_MARGIN_DEG
    return -180.0, 360.0


def _region_text(region: str) -> str:
    lo, hi = HELD_OUT_LON_DEG
    if region == "held_out":
        return f"east longitudes {lo:g}-{hi:g}"
    if region == "train":
        return f"east longitudes outside {lo - TRAIN_MARGIN_DEG:g}-{hi + TRAIN_MARGIN_DEG:g}"
    return "all longitudes"


def _region_meets(region: str, coverage: Sequence[Sequence[float]]) -> bool:
    """Whether some coverage box shares longitudes with the region (a quick first test)."""
    start, length = _region_lon(region)
    for b in coverage:
        lon0, span = float(b[2]), float(b[3]) - float(b[2])
        d = (lon0 - start) % 360.0
        if d < length or d + span > 360.0:
            return True
    return False


def _show_boxes(coverage: Sequence[Sequence[float]] | None) -> str:
    if coverage is None:
        return "(the whole Moon)"
    return str([[round(float(v), 3) for v in b] for b in coverage][:8])


def _footprint_allowed(lat_deg: float, lon_deg: float,
                       coverage: Sequence[Sequence[float]] | None, margin_deg: float,
                       exclude_lon_deg: Sequence[tuple[float, float]]) -> bool:
    """Whether a footprint disc is inside the coverage and off the excluded longitudes."""
    if coverage is not None and not bool(inside_coverage(lat_deg, lon_deg, coverage,
                                                         margin_deg=margin_deg)):
        return False
    if exclude_lon_deg:
        from lunanet.coverage import touches_lon_bands

        return not touches_lon_bands(lat_deg, lon_deg, margin_deg, exclude_lon_deg)
    return True


def frame_world(world: Any = "synthetic", *, seed: int = 0, dem_dir: Any = None) -> Any:
    """A world object from a kind (``"synthetic"``, ``"real"``) or a world itself.

    Kinds go through :func:`lunanet.world.make_world` (cached there).
    """
    if not isinstance(world, str):
        return world
    from lunanet.world import make_world

    return make_world(world, seed=seed, dem_dir=dem_dir)


def frame_limits(world: Any, camera: Camera, alt_km_max: float, region: str
                 ) -> dict[str, Any]:
    """``coverage``, ``margin_deg`` and ``exclude_lon_deg`` for :func:`sample_frame_specs`
    in ``world`` (empty for the synthetic world: every place is allowed there)."""
    from lunanet.coverage import footprint_margin_deg, world_coverage

    coverage = world_coverage(world)
    if coverage is None:
        return {}
    out: dict[str, Any] = {"coverage": coverage,
                           "margin_deg": footprint_margin_deg(camera, alt_km_max)}
    if region == "train":
        from lunanet.render.imagery import TRAIN_EXCLUDED_LON_DEG

        out["exclude_lon_deg"] = TRAIN_EXCLUDED_LON_DEG
    return out


def generate_frames(
    n_frames: int,
    seed: int,
    brightness: float = 1.0,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = (80.0, 120.0),
    sun_elevation_deg: tuple[float, float] = (15.0, 45.0),
    camera: Camera | None = None,
    progress: bool = False,
    world: Any = "synthetic",
) -> list[Any]:
    """Render the frames of :func:`sample_frame_specs` with :func:`lunanet.render.render_frame`.

    ``world`` is a kind (``"synthetic"``, ``"real"``) or a world object; in the real world
    the frames stay inside the DEM's coverage (see the module docstring).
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


def _progress(items: Sequence[Any], enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="frame", leave=False)


def renderer_fingerprint() -> str:
    """First 12 hex digits of the SHA-256 of the simulator's sources that make the frames.

    Hashes ``lunanet/render/*.py`` and ``lunanet/world.py`` (the true craters). Recorded with
    every evaluation and search, so that figures made with different renderer versions are not
    compared by mistake.
    """
    import hashlib
    from pathlib import Path

    import lunanet.render

    pkg = Path(lunanet.render.__file__).parent.parent
    paths = sorted((pkg / "render").glob("*.py")) + [pkg / "world.py"]
    h = hashlib.sha256()
    for path in paths:
        if path.is_file():
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:12]


def resolve_detector(name: str):
    """A detector by name: :func:`lunanet.detect.get_detector` when the registry exists.

    Until the registry is there, ``"trinary"`` is built directly (:class:`TrinaryEdgeDetector`).
    """
    try:
        from lunanet.detect import get_detector  # registry owned by the detect package
    except ImportError:
        get_detector = None
    if get_detector is not None:
        return get_detector(name)
    if name == "trinary":
        from lunanet.detect.trinary import TrinaryEdgeDetector

        return TrinaryEdgeDetector()
    raise ConfigError(f"unknown detector {name!r}; available here: 'trinary'")


def _takes_sun(detector: Any) -> bool:
    try:
        return "sun_azimuth_image_rad" in inspect.signature(detector.detect).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins without signatures
        return False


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
        Whether the true sun azimuth in the image was passed to the detector.
    settings : dict
        How the frames were made (seed, brightness, region, ...).
    """

    detector: str
    score: DetectionScore
    ms_per_frame: np.ndarray
    matches: list[FrameMatch] = field(repr=False)
    cpu_ms_per_frame: np.ndarray = field(default_factory=lambda: np.empty(0))
    sun_given: bool = False
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The ``evaluate-detector`` JSON: ``precision``, ``recall``, ``f1``, errors, timing."""
        ms = self.ms_per_frame
        out: dict[str, Any] = {"detector": self.detector}
        out.update(self.score.to_dict())
        out.update(
            {
                "ms_per_frame": float(np.median(ms)) if len(ms) else None,
                "ms_per_frame_mean": float(np.mean(ms)) if len(ms) else None,
                "ms_per_frame_p90": float(np.percentile(ms, 90)) if len(ms) else None,
                "cpu_ms_per_frame": (float(np.median(self.cpu_ms_per_frame))
                                     if len(self.cpu_ms_per_frame) else None),
                "sun_given": bool(self.sun_given),
                "recall_by_radius_px": recall_by_radius(self.matches),
            }
        )
        out.update(self.settings)
        return out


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
        Anything with ``detect(image) -> list[Ellipse]`` (and a ``name``).
    frames : sequence of lunanet.render.Frame
        Frames with ``image``, ``truth.ellipses``, ``truth.catalog_id`` and
        ``sun_azimuth_image_rad``.
    give_sun : bool
        Pass the frame's true sun azimuth in the image to detectors whose ``detect`` accepts
        ``sun_azimuth_image_rad`` (a navigation system knows the sun direction); with False
        they estimate it from the image.
    progress : bool
        Show a progress bar.
    settings : dict, optional
        Recorded in the result as they are.

    Notes
    -----
    Only the ``detect`` call is timed (``time.perf_counter`` and ``time.process_time``), not
    rendering or scoring.
    """
    takes_sun = give_sun and _takes_sun(detector)
    times, cpu = [], []
    matches = []
    for fr in _progress(frames, progress, getattr(detector, "name", "detect")):
        kw = {"sun_azimuth_image_rad": float(fr.sun_azimuth_image_rad)} if takes_sun else {}
        t0, c0 = time.perf_counter(), time.process_time()
        dets = detector.detect(fr.image, **kw)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        matches.append(
            match_detections(dets, fr.truth.ellipses, fr.truth.catalog_id, fr.image.shape[:2])
        )
    return DetectorEvaluation(
        detector=str(getattr(detector, "name", type(detector).__name__)),
        score=aggregate_matches(matches),
        ms_per_frame=np.asarray(times, dtype=float),
        matches=matches,
        cpu_ms_per_frame=np.asarray(cpu, dtype=float),
        sun_given=takes_sun,
        settings=dict(settings or {}),
    )


def evaluate(
    detector: str | Any,
    n_frames: int = 40,
    seed: int = 0,
    brightness: float = 1.0,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = (80.0, 120.0),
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

    det = resolve_detector(detector) if isinstance(detector, str) else detector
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
