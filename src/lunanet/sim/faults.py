"""Fault injection for closed-loop trials (the scenario's ``[faults]``, :class:`FaultsConfig`).

A :class:`FaultPlan` is drawn once per trajectory from the fault settings and the trial seed:
which frames never arrive, which images are saturated or blank, where the IMU spikes, which
catalog craters the navigator's catalog holds shifted, and when the attitude the navigator is
given is wrong. Spurious detections are drawn frame by frame (their number depends on the
frame's own detections). Every fault kind draws from its own stream
``numpy.random.default_rng([seed, FAULT_STREAM, kind, ...])``, so turning one fault on leaves
every other random draw of the trial (trajectory, sun, IMU noise, render and sensor noise,
the other faults) unchanged, and faults off leave the trial bit for bit as without this module.

:meth:`FaultPlan.record` gives the JSON record of the faults injected into one trial (which
frames, what), stored in the trial's ``meta["faults"]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Ellipse, Pose
from lunanet.catalog import CraterCatalog, visible_craters
from lunanet.sim.scenario import FaultsConfig

__all__ = [
    "FAULT_KINDS",
    "FAULT_STREAM",
    "CatalogShift",
    "FaultPlan",
    "SpuriousDraw",
    "corrupt_image",
    "draw_fault_plan",
    "rotation_about",
    "spurious_detections",
]

FAULT_STREAM = 7
"""Stream key of the faults in the trial's ``[seed, stream, ...]`` random streams (after the
trial's own seven: orbit, sun, IMU, init, render, truth detector, match)."""

FAULT_KINDS = ("spurious", "missed", "saturated", "blank", "imu_spike", "wrong_catalog",
               "attitude")
"""The fault kinds; a kind's index in this tuple is its random stream key."""

_KIND = {k: i for i, k in enumerate(FAULT_KINDS)}


def _rng(seed: int, kind: str, *more: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), FAULT_STREAM, _KIND[kind], *map(int, more)])


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """The rotation matrix of ``angle_rad`` about the unit ``axis`` (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


@dataclass(frozen=True)
class CatalogShift:
    """One wrong catalog entry: catalog row ``row`` (id ``catalog_id``) moved by ``shift_m``
    (MCMF, m, horizontal at the crater), ``distance_km`` along the surface."""

    catalog_id: int
    row: int
    distance_km: float
    azimuth_deg: float
    shift_m: np.ndarray


@dataclass(frozen=True)
class SpuriousDraw:
    """The spurious detections of one frame: ``n_random`` at random places, ``n_background``
    on uncatalogued craters of the world (``background_rows``: their rows in the frame's truth
    ellipses)."""

    frame: int
    detections: tuple[Ellipse, ...]
    n_random: int
    n_background: int
    background_rows: np.ndarray


@dataclass(frozen=True, eq=False)
class FaultPlan:
    """The faults of one trajectory (see the module docstring).

    Attributes
    ----------
    config : FaultsConfig
    seed : int
        The trial seed.
    missed, saturated, blank : numpy.ndarray of bool, shape (frames,)
        Frames that never arrive, and frames whose image is all white / all black (exclusive,
        in that order of precedence).
    imu_spike_m_s2 : numpy.ndarray, shape (frames, 3)
        Added to the acceleration measured over the interval ending at each frame (MCMF,
        m/s^2; zero where none).
    attitude_error : numpy.ndarray, shape (frames, 3, 3)
        Rotation applied (camera frame) to the attitude given to the navigator at each frame:
        ``R_given = attitude_error[k] @ R_true`` (identity where none).
    attitude_events : tuple of dict
        ``{"frame", "frames", "deg", "axis"}`` per attitude error event.
    catalog_shifts : tuple of CatalogShift
    """

    config: FaultsConfig
    seed: int
    missed: np.ndarray
    saturated: np.ndarray
    blank: np.ndarray
    imu_spike_m_s2: np.ndarray
    attitude_error: np.ndarray
    attitude_events: tuple[dict, ...]
    catalog_shifts: tuple[CatalogShift, ...]

    @property
    def enabled(self) -> bool:
        return self.config.enabled

    @property
    def frames(self) -> int:
        return len(self.missed)

    def image_fault(self, k: int) -> str:
        """``"saturated"``, ``"blank"`` or ``""`` for frame ``k``."""
        if self.saturated[k]:
            return "saturated"
        if self.blank[k]:
            return "blank"
        return ""

    def attitude(self, k: int, attitude_R: np.ndarray) -> np.ndarray:  # noqa: N803
        """The attitude (MCMF -> camera) the navigator is given at frame ``k``."""
        if np.array_equal(self.attitude_error[k], np.eye(3)):
            return attitude_R
        return self.attitude_error[k] @ attitude_R

    def accel(self, k: int, accel_m_s2: np.ndarray) -> np.ndarray:
        """The acceleration measured over the interval ending at frame ``k``, spike included."""
        if not self.imu_spike_m_s2[k].any():
            return accel_m_s2
        return accel_m_s2 + self.imu_spike_m_s2[k]

    def navigation_catalog(self, catalog: CraterCatalog) -> CraterCatalog:
        """``catalog`` with the wrong entries shifted (the same object when there are none)."""
        if not self.catalog_shifts:
            return catalog
        pos = catalog.positions_m.copy()
        for s in self.catalog_shifts:
            pos[s.row] = pos[s.row] + s.shift_m
        lat, lon, _ = moon.vector_to_latlon(pos[[s.row for s in self.catalog_shifts]])
        lat_deg = np.array(catalog.lat_deg, dtype=float, copy=True)
        lon_deg = np.array(catalog.lon_deg, dtype=float, copy=True)
        rows = [s.row for s in self.catalog_shifts]
        lat_deg[rows] = np.degrees(lat)
        lon_deg[rows] = np.degrees(lon)
        return replace(catalog, lat_deg=lat_deg, lon_deg=lon_deg)

    def record(self, spurious: list[SpuriousDraw] | None = None) -> dict:
        """The JSON record of the faults injected into one trial.

        Keys: ``spurious`` (``[frame, n_random, n_background]`` per frame with any),
        ``missed_frames``, ``saturated_frames``, ``blank_frames`` (frame indices),
        ``imu_spikes`` (``{"frame", "accel_m_s2"}``), ``wrong_catalog``
        (``{"catalog_id", "distance_km", "azimuth_deg", "shift_m"}``) and
        ``attitude_errors`` (``{"frame", "frames", "deg", "axis"}``).
        """
        spikes = np.flatnonzero(np.any(self.imu_spike_m_s2 != 0, axis=1))
        return {
            "spurious": [[int(s.frame), int(s.n_random), int(s.n_background)]
                         for s in (spurious or []) if s.n_random + s.n_background],
            "missed_frames": np.flatnonzero(self.missed).tolist(),
            "saturated_frames": np.flatnonzero(self.saturated).tolist(),
            "blank_frames": np.flatnonzero(self.blank).tolist(),
            "imu_spikes": [{"frame": int(k), "accel_m_s2": self.imu_spike_m_s2[k].tolist()}
                           for k in spikes],
            "wrong_catalog": [{"catalog_id": int(s.catalog_id), "distance_km": s.distance_km,
                               "azimuth_deg": s.azimuth_deg, "shift_m": s.shift_m.tolist()}
                              for s in self.catalog_shifts],
            "attitude_errors": [dict(e) for e in self.attitude_events],
        }


def draw_fault_plan(
    config: FaultsConfig,
    seed: int,
    frames: int,
    *,
    catalog: CraterCatalog | None = None,
    camera: Camera | None = None,
    poses: list[Pose] | None = None,
) -> FaultPlan:
    """Draw the faults of one trajectory.

    Parameters
    ----------
    config : FaultsConfig
        The scenario's ``[faults]``.
    seed : int
        The trial seed (each fault kind has its own stream keyed on it).
    frames : int
        Frames of the trajectory.
    catalog, camera, poses
        The navigator's catalog, the camera and the true poses of the frames: needed only
        for wrong catalog entries (chosen among the craters of at least 8 px seen along the
        trajectory).

    Returns
    -------
    FaultPlan
    """
    c = config
    n = int(frames)

    def draws(kind: str, rate: float) -> np.ndarray:
        if rate <= 0:
            return np.zeros(n, dtype=bool)
        return _rng(seed, kind).random(n) < rate

    missed = draws("missed", c.missed_frame_rate)
    saturated = draws("saturated", c.saturated_frame_rate) & ~missed
    blank = draws("blank", c.blank_frame_rate) & ~missed & ~saturated

    spikes = np.zeros((n, 3))
    if c.imu_spike_rate > 0:
        r = _rng(seed, "imu_spike")
        hit = r.random(n) < c.imu_spike_rate
        dirs = r.normal(size=(n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        hit[0] = False  # no interval ends at the first frame
        spikes[hit] = c.imu_spike_m_s2 * dirs[hit]

    att = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    events: list[dict] = []
    starts = {k for k in c.attitude_error_frames if k < n}
    if c.attitude_error_rate > 0:
        r = _rng(seed, "attitude", 0)
        starts |= set(np.flatnonzero(r.random(n) < c.attitude_error_rate).tolist())
    if starts:
        r = _rng(seed, "attitude", 1)
        for s in sorted(starts):
            axis = _unit(r)
            rot = rotation_about(axis, np.radians(c.attitude_error_deg))
            stop = min(n, s + c.attitude_error_duration_frames)
            for k in range(s, stop):
                att[k] = rot @ att[k]
            events.append({"frame": int(s), "frames": int(stop - s),
                           "deg": float(c.attitude_error_deg), "axis": axis.tolist()})

    shifts: list[CatalogShift] = []
    if c.wrong_catalog_entries > 0:
        if catalog is None or camera is None or not poses:
            raise ValueError("wrong catalog entries need the catalog, camera and poses")
        seen: set[int] = set()
        for pose in poses[:: max(1, len(poses) // 12)]:
            idx, _ = visible_craters(catalog, camera, pose, min_diameter_px=8.0)
            seen.update(int(i) for i in idx)
        rows = np.array(sorted(seen), dtype=np.int64)
        r = _rng(seed, "wrong_catalog")
        if len(rows):
            pick = r.choice(rows, size=min(len(rows), c.wrong_catalog_entries), replace=False)
            for row in sorted(int(x) for x in pick):
                az = float(r.uniform(0.0, 360.0))
                p = catalog.positions_m[row]
                lat, lon, _ = moon.vector_to_latlon(p)
                east, north, _up = moon.enu_frame(lat, lon)
                d = np.radians(az)
                direction = np.sin(d) * east + np.cos(d) * north
                shift = c.wrong_catalog_shift_km * 1e3 * direction
                shifts.append(CatalogShift(int(catalog.ids[row]), row,
                                           float(c.wrong_catalog_shift_km), az, shift))
    return FaultPlan(c, int(seed), missed, saturated, blank, spikes, att, tuple(events),
                     tuple(shifts))


def spurious_detections(
    plan: FaultPlan,
    frame: int,
    n_detections: int,
    truth_ellipses: np.ndarray,
    truth_catalog_id: np.ndarray,
    image_shape: tuple[int, int],
) -> SpuriousDraw:
    """The spurious detections added to one frame.

    Their number is Poisson with mean ``spurious_fraction * n_detections``; each lies, with
    probability ``spurious_on_background``, on an uncatalogued crater of the frame's truth
    (``truth_catalog_id < 0``, centre in the image, mean radius in ``spurious_radius_px``; a
    detector that misses such craters now "finds" them), else at a uniform random centre with
    a log-uniform radius in ``spurious_radius_px``, axis ratio 0.8-1 and a random angle.
    Drawn from the frame's own stream, so it does not depend on the other frames.

    Parameters
    ----------
    plan : FaultPlan
    frame : int
        Frame index.
    n_detections : int
        The frame's own detections.
    truth_ellipses : numpy.ndarray, shape (M, 5)
        The frame's true rims (px).
    truth_catalog_id : numpy.ndarray of int, shape (M,)
        Their catalog ids (negative: uncatalogued).
    image_shape : (int, int)
        ``(height, width)`` px.
    """
    c = plan.config
    empty = SpuriousDraw(int(frame), (), 0, 0, np.zeros(0, dtype=np.int64))
    if c.spurious_fraction <= 0 or n_detections <= 0:
        return empty
    r = _rng(plan.seed, "spurious", frame)
    n = int(r.poisson(c.spurious_fraction * n_detections))
    if n == 0:
        return empty
    h, w = int(image_shape[0]), int(image_shape[1])
    lo, hi = c.spurious_radius_px
    te = np.asarray(truth_ellipses, dtype=float).reshape(-1, 5)
    tid = np.asarray(truth_catalog_id).reshape(-1)
    rad = np.sqrt(te[:, 2] * te[:, 3]) if len(te) else np.zeros(0)
    bg = np.flatnonzero((tid < 0) & (te[:, 0] >= 0) & (te[:, 0] <= w - 1) & (te[:, 1] >= 0)
                        & (te[:, 1] <= h - 1) & (rad >= lo) & (rad <= hi)) if len(te) else []
    on_bg = r.random(n) < c.spurious_on_background
    if len(bg) == 0:
        on_bg[:] = False
    n_bg = int(on_bg.sum())
    rows = r.choice(bg, size=min(n_bg, len(bg)), replace=False) if n_bg else np.zeros(0, int)
    n_bg = len(rows)
    out: list[Ellipse] = []
    for row in rows:
        x, y, a, b, th = te[row]
        g = r.normal(0.0, 0.5, 4)
        a2 = max(a + g[2] * 0.5, 1.0)
        b2 = min(max(b + g[3] * 0.5, 0.8), a2)
        out.append(Ellipse(float(x + g[0]), float(y + g[1]), float(a2), float(b2),
                           float(th % np.pi)))
    for _ in range(n - n_bg):
        radius = float(np.exp(r.uniform(np.log(lo), np.log(hi))))
        ratio = float(r.uniform(0.8, 1.0))
        a = radius / np.sqrt(ratio)
        out.append(Ellipse(float(r.uniform(0, w - 1)), float(r.uniform(0, h - 1)), a,
                           a * ratio, float(r.uniform(0.0, np.pi))))
    return SpuriousDraw(int(frame), tuple(out), n - n_bg, n_bg, np.asarray(rows, dtype=np.int64))


def corrupt_image(image: np.ndarray, kind: str) -> np.ndarray:
    """The frame with an image fault: ``"saturated"`` (all at the dtype's full scale: 255
    for uint8, 65535 for uint16, 1.0 for float) or ``"blank"`` (all zero)."""
    if kind == "blank":
        return np.zeros_like(image)
    if kind == "saturated":
        a = np.asarray(image)
        top = np.iinfo(a.dtype).max if np.issubdtype(a.dtype, np.integer) else 1.0
        return np.full_like(a, top)
    raise ValueError(f"unknown image fault {kind!r}; accepted: saturated, blank")
