"""The experiment protocol: where frames are drawn, which places are held out, which code made them.

Every experiment of the project (detector evaluation, matcher evaluation, training, tuning,
the real-image evaluation) draws its frames under the rules of this one module, so that no
training or tuning frame ever looks at a test place.

Held-out places
---------------
* **Simulated frames.** The held-out region is the band of east longitudes
  :data:`HELD_OUT_LON_DEG` (``[150, 180)`` deg, all latitudes; ground tracks stay within ±55°):
  :func:`is_held_out` says whether a place is in it. Evaluation frames (``region="held_out"``)
  are centred in the band; training and tuning frames (``region="train"``) are centred at least
  :data:`TRAIN_MARGIN_DEG` (10 deg) of longitude outside it, so that no training footprint
  overlaps an evaluation footprint (a 256 px, 70 deg frame from 120 km spans at most about ±7
  deg of longitude at ±55 deg latitude; a 1,000 m/px training frame spans 256 km: 4.2 deg each
  side at the equator, 7.3 deg at 55 deg latitude).
* **Real imagery.** The LROC WAC mosaic regions :data:`WAC_REGIONS` (train 50W-80E, validation
  80W-50W, test 80E-100E, all 35S-35N): nothing is trained or tuned on the test region, and no
  training frame (simulated on the real terrain, or cut from the WAC mosaic) may overlap
  :data:`TRAIN_EXCLUDED_LON_DEG`: the WAC test strip grown by :data:`WAC_TEST_MARGIN_DEG` (75-105
  E) and the simulator's held-out band (150-180 E).

Frame streams are separated by seed and region: the random stream of a region is seeded from
``(seed, region tag)``, so evaluation and training frames never share draws, and the same seed
gives the same poses and sun for every brightness (brightness comparisons are paired).

Two ways of drawing frames, one :class:`FrameSpec`
--------------------------------------------------
* :func:`sample_frame_specs` (evaluation, matcher, tuning): a near-circular orbit from
  :func:`lunanet.orbit.sample_initial_conditions` (altitude uniform in ``alt_km_range``, default
  80-120 km), its node rotated so that the sub-camera point falls at a longitude drawn uniformly
  in the region (rotating the node about the spin axis rotates the state rigidly, latitude
  unchanged), its epoch state from :func:`lunanet.orbit.circular_orbit_state`, a nadir pose
  (:func:`lunanet.camera.nadir_pose`), and a sun at elevation uniform in ``sun_elevation_deg``
  (default 15-45 deg) and azimuth uniform in [0, 360) deg; the renderer's sensor-noise seed is
  drawn from the same stream. With ``coverage`` (the real world's DEM) draws whose footprint
  leaves it, or touches ``exclude_lon_deg``, are drawn again (:func:`frame_limits` gives both
  for a world).
* :func:`sample_training_specs` (the U-Net's training data): places uniform on the sphere
  within ±``lat_max_deg``, a ground sample of 150 to 1,000 m/px (log-uniform) converted to an
  altitude with the camera's focal length, any heading, sun elevation 10 to 60 deg and any
  azimuth.

Renderer fingerprint
--------------------
:func:`renderer_sha256` hashes the simulator's sources that make the frames
(``lunanet/render/*.py`` and ``lunanet/world.py``); :func:`renderer_fingerprint` is its first 12
hex digits. Every evaluation and data set records it, so that figures made with different
renderer versions are not compared by mistake.

Stage: after :mod:`lunanet.camera`, :mod:`lunanet.orbit` and :mod:`lunanet.coverage`, before
:mod:`lunanet.render` (whose real-imagery module reads the WAC rules here); used by ``detect``,
``sim`` and the command line.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, nadir_pose
from lunanet.errors import ConfigError
from lunanet.orbit import (
    DEFAULT_ALT_KM,
    circular_orbit_state,
    inside_coverage,
    sample_initial_conditions,
)

__all__ = [
    "HELD_OUT_LON_DEG",
    "MAX_DRAWS_PER_FRAME",
    "REGIONS",
    "TRAINING_REGIONS",
    "TRAIN_EXCLUDED_LON_DEG",
    "TRAIN_MARGIN_DEG",
    "WAC_REGIONS",
    "WAC_TEST_MARGIN_DEG",
    "FrameSpec",
    "frame_limits",
    "is_held_out",
    "renderer_fingerprint",
    "renderer_sha256",
    "sample_frame_specs",
    "sample_training_specs",
    "wac_footprint_coverage",
    "wac_track_boxes",
]

HELD_OUT_LON_DEG: tuple[float, float] = (150.0, 180.0)
"""East longitudes (deg) held out of training and tuning of simulated frames, ``[lo, hi)``."""

TRAIN_MARGIN_DEG: float = 10.0
"""Longitude gap (deg) between training frame centres and the held-out band."""

#: WAC mosaic regions: split -> (file name, lon_min, lon_max, lat_min, lat_max), deg.
WAC_REGIONS: dict[str, tuple[str, float, float, float, float]] = {
    "train": ("wac_gmm_0.0625deg_train_W050_E080_S35_N35.tif", -50.0, 80.0, -35.0, 35.0),
    "val": ("wac_gmm_0.0625deg_val_W080_W050_S35_N35.tif", -80.0, -50.0, -35.0, 35.0),
    "test": ("wac_gmm_0.0625deg_test_E080_E100_S35_N35.tif", 80.0, 100.0, -35.0, 35.0),
}

WAC_TEST_MARGIN_DEG: float = 5.0
"""Longitude margin (deg) around the WAC test strip that no training frame may touch."""

#: East-longitude bands (deg) that no training frame may overlap: the WAC test strip with a
#: 5 deg margin (75-105 E), and the simulator's held-out band (150-180 E).
TRAIN_EXCLUDED_LON_DEG: tuple[tuple[float, float], ...] = (
    (WAC_REGIONS["test"][1] - WAC_TEST_MARGIN_DEG, WAC_REGIONS["test"][2] + WAC_TEST_MARGIN_DEG),
    HELD_OUT_LON_DEG,
)

MAX_DRAWS_PER_FRAME: int = 5000
"""Draws tried per frame before a region is declared outside the world's coverage."""

REGIONS = ("held_out", "train", "any")
"""Regions of :func:`sample_frame_specs`."""

TRAINING_REGIONS = ("train", "held_out")
"""Regions of :func:`sample_training_specs`."""

_REGION_TAG = {"held_out": 0x4E11, "train": 0x7A1E, "any": 0xA11}
# Stream tags of sample_training_specs (0 and 1: the split indices it had before).
_TRAINING_TAG = {"train": 0, "held_out": 1}


def _wrap_lon(lon_deg: Any) -> np.ndarray:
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
    """Everything needed to render one simulated frame: pose, sun and noise seed.

    Attributes
    ----------
    index : int
        Frame number within its set.
    lat_deg, lon_deg : float
        Sub-camera point, deg (planetocentric; east longitude in [-180, 180)).
    alt_m : float
        Camera altitude above the 1737.4 km sphere, m.
    heading_rad : float
        Direction of the camera's motion on the ground, which is the image ``x`` axis
        (:func:`lunanet.camera.nadir_attitude`), rad from east towards north.
    sun_elevation_deg, sun_azimuth_deg : float
        Sun above the local horizon, and its azimuth from local north, clockwise (as
        :class:`lunanet.render.Sun`), deg.
    render_seed : int
        Seed of the renderer (sensor noise).
    pose : Pose
        The nadir camera pose (MCMF) the frame is rendered from.

    Two specs are equal when every field is, the pose bit for bit.
    """

    index: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_rad: float
    sun_elevation_deg: float
    sun_azimuth_deg: float
    render_seed: int
    pose: Pose

    @property
    def alt_km(self) -> float:
        """Camera altitude above the sphere, km."""
        return self.alt_m / 1e3

    @classmethod
    def at(cls, lat_deg: float, lon_deg: float, alt_m: float, heading_rad: float = 0.0, *,
           sun_elevation_deg: float = 30.0, sun_azimuth_deg: float = 0.0, render_seed: int = 0,
           index: int = 0) -> FrameSpec:
        """The spec of a nadir frame above a place, moving along ``heading_rad``.

        Parameters
        ----------
        lat_deg, lon_deg : float
            Sub-camera point, deg.
        alt_m : float
            Altitude above the sphere, m.
        heading_rad : float
            Direction of motion on the ground, rad from east towards north.
        sun_elevation_deg, sun_azimuth_deg : float
            Sun, deg.
        render_seed, index : int
            Renderer seed and frame number.
        """
        lat, lon = np.radians(lat_deg), np.radians(lon_deg)
        r = moon.latlon_to_vector(lat, lon, alt_m)
        enu = moon.enu_frame(lat, lon)
        v = np.cos(heading_rad) * enu[0] + np.sin(heading_rad) * enu[1]
        return cls(int(index), float(lat_deg), float(lon_deg), float(alt_m), float(heading_rad),
                   float(sun_elevation_deg), float(sun_azimuth_deg), int(render_seed),
                   nadir_pose(r, v))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values: the scalar fields and ``position_m`` (MCMF, m)."""
        return {"index": self.index, "lat_deg": self.lat_deg, "lon_deg": self.lon_deg,
                "alt_m": self.alt_m, "heading_rad": self.heading_rad,
                "sun_elevation_deg": self.sun_elevation_deg,
                "sun_azimuth_deg": self.sun_azimuth_deg, "render_seed": self.render_seed,
                "position_m": [float(v) for v in self.pose.position]}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FrameSpec):
            return NotImplemented
        return (self.to_dict() == other.to_dict()
                and np.array_equal(self.pose.R, other.pose.R))

    __hash__ = None  # type: ignore[assignment]  # equal values, mutable-looking arrays


def _heading(position: np.ndarray, velocity: np.ndarray) -> float:
    """Ground direction of ``velocity`` at ``position``, rad from east towards north."""
    lat, lon, _ = moon.vector_to_latlon(position)
    east, north, _ = moon.enu_frame(lat, lon)
    return float(np.arctan2(velocity @ north, velocity @ east))


def _region_lon(region: str) -> tuple[float, float]:
    """``(start, length)`` of a region's east longitudes, deg: the held-out band, or its
    complement grown by the training margin (one interval starting after the band)."""
    lo, hi = HELD_OUT_LON_DEG
    if region == "held_out":
        return lo, hi - lo
    if region == "train":
        return hi + TRAIN_MARGIN_DEG, 360.0 - (hi - lo) - 2 * TRAIN_MARGIN_DEG
    return -180.0, 360.0


def _target_lon(rng: np.random.Generator, region: str) -> float | None:
    if region == "held_out":
        return float(rng.uniform(*HELD_OUT_LON_DEG))
    if region == "train":
        start, length = _region_lon(region)
        return float(_wrap_lon(start + rng.uniform(0.0, length)))
    return None


def _region_text(region: str) -> str:
    lo, hi = HELD_OUT_LON_DEG
    if region == "held_out":
        return f"east longitudes {lo:g}-{hi:g}"
    if region == "train":
        return f"east longitudes outside {lo - TRAIN_MARGIN_DEG:g}-{hi + TRAIN_MARGIN_DEG:g}"
    return "all longitudes"


def sample_frame_specs(
    n_frames: int,
    seed: int,
    *,
    region: str = "held_out",
    alt_km_range: tuple[float, float] = DEFAULT_ALT_KM,
    sun_elevation_deg: tuple[float, float] = (15.0, 45.0),
    coverage: Sequence[Sequence[float]] | None = None,
    margin_deg: float = 0.0,
    exclude_lon_deg: Sequence[tuple[float, float]] = (),
    centre_coverage: Sequence[Sequence[float]] | None = None,
) -> list[FrameSpec]:
    """Draw ``n_frames`` poses on random orbits and suns, deterministically from ``seed``.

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
    centre_coverage : sequence of (lat_min, lat_max, lon_min, lon_max), optional
        With ``coverage``: boxes (deg) the frame centres themselves must lie in, in place of
        the region's longitudes (the wac world's WAC test strip, whose footprints may reach
        into the rest of the mosaic; :func:`frame_limits`); the centre longitude is drawn
        uniformly over these boxes. ``None``: the region decides (the draws are unchanged).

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
    if centre_coverage is not None and coverage is None:
        raise ConfigError("centre_coverage needs coverage (where the footprints may go)")
    if coverage is not None and centre_coverage is None and not _region_meets(region, coverage):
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
            target = None if centre_coverage is not None else _target_lon(rng, region)
            if target is None and coverage is not None:
                target = _covered_lon(rng, coverage if centre_coverage is None
                                      else centre_coverage)
            if target is not None:
                _, lon, _ = moon.vector_to_latlon(r)
                ic = replace(ic, raan=float(np.mod(ic.raan + np.radians(target) - lon,
                                                   2 * np.pi)))
                r, v = circular_orbit_state(ic)
            lat, lon, alt = moon.vector_to_latlon(r)
            if not limited or _footprint_allowed(np.degrees(lat), np.degrees(lon), coverage,
                                                 margin_deg, exclude_lon_deg, centre_coverage):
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
        specs.append(FrameSpec(i, float(np.degrees(lat)), float(np.degrees(lon)), float(alt),
                               _heading(r, v), el, az, rseed, nadir_pose(r, v)))
    return specs


def sample_training_specs(
    n: int,
    seed: int,
    *,
    region: str = "train",
    camera: Camera | None = None,
    gsd_range_m: tuple[float, float] = (150.0, 1000.0),
    sun_elevation_deg: tuple[float, float] = (10.0, 60.0),
    lat_max_deg: float = 55.0,
) -> list[FrameSpec]:
    """Random places, altitudes, headings and suns for training data, deterministic for ``seed``.

    Parameters
    ----------
    n : int
        Number of frames (>= 0).
    seed : int
        Seed of everything random here.
    region : {"train", "held_out"}
        ``"train"`` keeps centres out of :data:`HELD_OUT_LON_DEG` grown by
        :data:`TRAIN_MARGIN_DEG`; ``"held_out"`` puts them inside :data:`HELD_OUT_LON_DEG`.
    camera : Camera, optional
        Sets the altitude of a ground sample (default ``Camera()``).
    gsd_range_m : (float, float)
        Ground sample at the image centre, m/px, drawn log-uniformly.
    sun_elevation_deg : (float, float)
        Sun elevation, deg, uniform; the azimuth is uniform in [0, 360).
    lat_max_deg : float
        Latitude limit, deg (both catalogs cover +-55 deg); latitudes are uniform on the
        sphere inside it.
    """
    if region not in TRAINING_REGIONS:
        raise ConfigError(f"region must be one of {TRAINING_REGIONS}; got {region!r}")
    if int(n) != n or n < 0:
        raise ConfigError(f"number of frames must be a whole number >= 0; got {n}")
    lo_g, hi_g = gsd_range_m
    if not 0 < lo_g <= hi_g:
        raise ConfigError(f"gsd_range_m must be 0 < low <= high; got {gsd_range_m}")
    lo_s, hi_s = sun_elevation_deg
    if not 0 < lo_s <= hi_s < 90:
        raise ConfigError(f"sun elevations must be 0 < low <= high < 90 deg; got "
                          f"{sun_elevation_deg}")
    cam = camera or Camera()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TRAINING_TAG[region]]))
    s_max = np.sin(np.radians(lat_max_deg))
    lat = np.degrees(np.arcsin(rng.uniform(-s_max, s_max, n)))
    if region == "held_out":
        lon = rng.uniform(HELD_OUT_LON_DEG[0], HELD_OUT_LON_DEG[1], n)
    else:
        start, length = _region_lon(region)
        lon = start + rng.uniform(0.0, length, n)
    lon = _wrap_lon(lon)
    gsd = np.exp(rng.uniform(np.log(lo_g), np.log(hi_g), n))
    alt = gsd * cam.focal_px
    heading = rng.uniform(0.0, 2 * np.pi, n)
    sun_el = rng.uniform(lo_s, hi_s, n)
    sun_az = rng.uniform(0.0, 360.0, n)
    seeds = rng.integers(0, 2**31 - 1, n)
    return [
        FrameSpec.at(float(lat[i]), float(lon[i]), float(alt[i]), float(heading[i]),
                     sun_elevation_deg=float(sun_el[i]), sun_azimuth_deg=float(sun_az[i]),
                     render_seed=int(seeds[i]), index=i)
        for i in range(n)
    ]


def _covered_lon(rng: np.random.Generator, coverage: Sequence[Sequence[float]]) -> float:
    """An east longitude (deg) uniform over the coverage boxes' longitude spans (region "any"
    in a world with coverage: the frame centre is moved there, its latitude kept)."""
    spans = np.array([float(b[3]) - float(b[2]) for b in coverage])
    k = int(rng.choice(len(spans), p=spans / spans.sum()))
    return float(_wrap_lon(float(coverage[k][2]) + rng.uniform(0.0, spans[k])))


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
                       exclude_lon_deg: Sequence[tuple[float, float]],
                       centre_coverage: Sequence[Sequence[float]] | None = None) -> bool:
    """Whether a footprint disc is inside the coverage and off the excluded longitudes (and
    its centre inside ``centre_coverage`` when given)."""
    if centre_coverage is not None and not bool(inside_coverage(lat_deg, lon_deg,
                                                                centre_coverage)):
        return False
    if coverage is not None and not bool(inside_coverage(lat_deg, lon_deg, coverage,
                                                         margin_deg=margin_deg)):
        return False
    if exclude_lon_deg:
        from lunanet.coverage import touches_lon_bands

        return not touches_lon_bands(lat_deg, lon_deg, margin_deg, exclude_lon_deg)
    return True


def frame_limits(world: Any, camera: Camera, alt_km_max: float, region: str
                 ) -> dict[str, Any]:
    """``coverage``, ``margin_deg`` and ``exclude_lon_deg`` for :func:`sample_frame_specs`
    in ``world`` (empty for the synthetic world: every place is allowed there).

    Real-world *training* frames (``region="train"``) also keep their footprint off
    :data:`TRAIN_EXCLUDED_LON_DEG`, since there the terrain is the test terrain.

    The wac world: frame centres in its track region (``world.track_region``:
    ``centre_coverage``), footprints on the mosaic and the DEM (:func:`wac_footprint_coverage`:
    off :data:`TRAIN_EXCLUDED_LON_DEG` too in the validation and training regions, and
    ``exclude_lon_deg`` set there). Over the WAC test strip (the default, evaluation only) or
    with no track region, ``region="train"`` (training or tuning frames) is refused.
    ``alt_km_max`` is the highest altitude drawn (the wac world's callers pass
    :data:`lunanet.world.WAC_ALT_KM`).

    Raises
    ------
    ConfigError
        ``region="train"`` in a wac world over the test strip.
    """
    from lunanet.coverage import footprint_margin_deg, world_coverage

    if getattr(world, "kind", None) == "wac":
        track_region = getattr(world, "track_region", None)
        held_out = track_region in (None, "test")
        if region == "train" and held_out:
            raise ConfigError(
                "the wac world flies over the WAC test strip, for evaluation only: no training "
                "or tuning frames (region 'train', calibration) are drawn on it; use --world "
                "real, or the wac world's training region ([world] track_region = \"train\")")
        out = {"coverage": wac_footprint_coverage(world),
               "margin_deg": footprint_margin_deg(camera, alt_km_max)}
        if not held_out:
            out["exclude_lon_deg"] = TRAIN_EXCLUDED_LON_DEG
        if track_region is not None:
            out["centre_coverage"] = wac_track_boxes(world)
        return out
    coverage = world_coverage(world)
    if coverage is None:
        return {}
    out: dict[str, Any] = {"coverage": coverage,
                           "margin_deg": footprint_margin_deg(camera, alt_km_max)}
    if region == "train":
        out["exclude_lon_deg"] = TRAIN_EXCLUDED_LON_DEG
    return out


def wac_track_boxes(world: Any) -> list[tuple[float, float, float, float]] | None:
    """The box ``(lat_min, lat_max, lon_min, lon_max)`` (deg) of a wac world's track region
    (:data:`WAC_REGIONS`), where its ground tracks and frame centres stay; None for other
    worlds and for a wac world with no track region."""
    region = getattr(world, "track_region", None) if getattr(world, "kind", None) == "wac" else None
    if region is None:
        return None
    _, lon0, lon1, lat0, lat1 = WAC_REGIONS[region]
    return [(lat0, lat1, lon0, lon1)]


def wac_footprint_coverage(world: Any) -> list[tuple[float, float, float, float]] | None:
    """Where a wac world's frame footprints may go: the mosaic and the DEM
    (:func:`lunanet.coverage.world_coverage`), less the longitudes no training frame may
    touch (:data:`TRAIN_EXCLUDED_LON_DEG`, 75-105 E and 150-180 E) when its track region is
    the validation or the training region, so that nothing measured or checked there ever
    sees the test strip. The coverage unchanged over the test strip and for other worlds."""
    from lunanet.coverage import world_coverage

    boxes = world_coverage(world)
    if boxes is None or getattr(world, "kind", None) != "wac" or getattr(
            world, "track_region", None) in (None, "test"):
        return boxes
    return _without_lon_bands(boxes, TRAIN_EXCLUDED_LON_DEG)


def _without_lon_bands(boxes: Sequence[Sequence[float]],
                       bands: Sequence[tuple[float, float]]
                       ) -> list[tuple[float, float, float, float]]:
    """Coverage boxes (deg) with the east-longitude bands ``[lo, hi)`` cut out (any wrapping of
    the bands; a box may be split in two)."""
    out = [tuple(float(v) for v in b) for b in boxes]
    for lo, hi in bands:
        nxt = []
        for la0, la1, lo0, lo1 in out:
            pieces = [(lo0, lo1)]
            for shift in (-360.0, 0.0, 360.0):
                b0, b1 = lo + shift, hi + shift
                pieces = [q for a0, a1 in pieces
                          for q in ((a0, min(a1, b0)), (max(a0, b1), a1)) if q[0] < q[1]]
            nxt += [(la0, la1, a0, a1) for a0, a1 in pieces]
        out = nxt
    return out


def renderer_sha256() -> str:
    """Hex SHA-256 of the simulator's sources that make the frames.

    Hashes the name and bytes of every ``lunanet/render/*.py`` (sorted) and of
    ``lunanet/world.py`` (the true craters).
    """
    pkg = Path(__file__).resolve().parent
    paths = sorted((pkg / "render").glob("*.py")) + [pkg / "world.py"]
    h = hashlib.sha256()
    for path in paths:
        if path.is_file():
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def renderer_fingerprint() -> str:
    """First 12 hex digits of :func:`renderer_sha256`: recorded with every evaluation and
    search, so that figures made with different renderer versions are not compared by
    mistake."""
    return renderer_sha256()[:12]
