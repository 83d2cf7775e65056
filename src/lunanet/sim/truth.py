"""Simulated truth: what each frame really shows, and the true identity of each detection.

Used by every experiment that scores against the simulation (matcher evaluation, the closed
loop, the benchmarks):

* :class:`MatchFrame`: one frame's true pose, true rim ellipses and their catalog ids (and the
  image, when rendered);
* :func:`make_frame`: the frame of a :class:`lunanet.protocol.FrameSpec`, rendered
  (:func:`lunanet.render.render_frame`) or *synthetic* (:func:`synthetic_truth`: the world's
  true craters projected with the true pose, no image; fast, for the truth detector);
* :func:`detection_truth_ids`: each detection's true identity (a catalog id, -1 background,
  -2 false), exact for the truth detector (it knows each detection's origin) and by the
  detector-metric rule otherwise; :func:`lies_on_crater_rim`: the loose rule of a detection of
  the right crater found too imprecisely;
* :func:`perturb_position`: a position moved by an exact distance in a random direction (the
  estimated pose of matcher evaluation).

The truth *detector* itself (noisy true rims plus false detections) is
:class:`lunanet.detect.truth.TruthDetector`, registered as ``"truth"`` in the detector
registry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lunanet import camera as cm
from lunanet import moon
from lunanet.catalog import footprint_cone
from lunanet.catalog.catalog import rim_heights_m
from lunanet.worldkind import is_real_surface

__all__ = [
    "MatchFrame",
    "detection_truth_ids",
    "lies_on_crater_rim",
    "make_frame",
    "perturb_position",
    "synthetic_truth",
]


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
    if is_real_surface(world):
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


def make_frame(spec: Any, camera: cm.Camera, *, source: str, brightness: float,
               world: Any) -> MatchFrame:
    """The frame of a :class:`lunanet.protocol.FrameSpec`: ``source`` ``"render"``
    (:func:`lunanet.render.render_frame` in ``world`` at ``brightness``, with the image and
    the sun azimuth in it) or ``"synthetic"`` (:func:`synthetic_truth`, no image)."""
    pose = spec.pose
    if source == "synthetic":
        ell, cid = synthetic_truth(world, camera, pose)
        return MatchFrame(pose, ell, cid, None)
    from lunanet.render import Sun, render_frame

    sun = Sun(spec.sun_elevation_deg, spec.sun_azimuth_deg)
    if getattr(world, "kind", None) == "wac":  # real pixels: the mosaic's own sun
        from lunanet.render.wac import WAC_SUN_AZIMUTH_DEG

        sun = Sun(spec.sun_elevation_deg, WAC_SUN_AZIMUTH_DEG)
    fr = render_frame(pose, camera, sun, brightness, seed=spec.render_seed, world=world)
    return MatchFrame(
        pose,
        np.asarray(fr.truth.ellipses, dtype=float).reshape(-1, 5),
        np.asarray(fr.truth.catalog_id, dtype=int).reshape(-1),
        fr.image,
        getattr(fr, "sun_azimuth_image_rad", None),
    )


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
