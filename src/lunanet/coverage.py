"""Where a simulated world has ground: coverage of the real world's DEM, footprint margins.

The synthetic world (:class:`lunanet.world.World`) covers the whole Moon. The real world
(:class:`lunanet.world.RealWorld`) has terrain only where its elevation model has files
(``Dem.bounds_deg()``); every frame it renders must lie inside them, footprint included. This
module answers the questions the simulator and the command line ask about that:

* :func:`world_coverage`: the coverage boxes of a world (``None``: everywhere);
* :func:`trajectory_coverage`: where closed-loop trajectories (the Monte Carlo, ``lunanet
  demo``) are drawn: the world's coverage, but only the demo region on the DEM shipped in the
  package;
* :func:`footprint_margin_deg`: the footprint half-width of a nadir frame at an altitude, the
  margin a ground track or a frame centre must keep from the coverage edge;
* :func:`frame_covered` / :func:`require_covered`: whether a frame (pose and camera) sees only
  covered ground, and a clear error when it does not;
* :func:`touches_lon_bands`: whether a footprint disc reaches into longitude bands kept out
  of training (the real-imagery test strips);
* :func:`world_info`: the JSON record every simulating command writes (``world`` and, for the
  real world, ``terrain`` = ``Dem.info()``: source, folder, files, bounds).

Stage: after :mod:`lunanet.camera` and :mod:`lunanet.world`; used by ``detect``, ``sim`` and
the command line.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, nadir_pose
from lunanet.errors import ConfigError
from lunanet.orbit import Box, inside_coverage
from lunanet.worldkind import is_real_surface

__all__ = [
    "LOWEST_GROUND_M",
    "footprint_margin_deg",
    "frame_covered",
    "frame_ground_latlon",
    "require_covered",
    "touches_lon_bands",
    "trajectory_coverage",
    "world_coverage",
    "world_info",
    "world_kind",
]

LOWEST_GROUND_M: float = -9100.0
"""Lowest ground on the Moon relative to the 1737.4 km sphere, m (GLD100: -9,064 m in
Antoniadi crater; ``shared/data/real/README.md``). Footprints are sized for ground this low,
where a frame sees the most."""


def world_kind(world: Any) -> str:
    """``"real"``, ``"synthetic"`` or ``"wac"``: the ``kind`` of a world object
    (``"synthetic"`` when it has none, as for worlds made before the switch)."""
    return str(getattr(world, "kind", "synthetic"))


def _is_real_surface(world: Any) -> bool:
    return is_real_surface(world_kind(world))


def _terrain_boxes(world: Any) -> list[Box] | None:
    if not _is_real_surface(world):
        return None
    boxes = [tuple(float(v) for v in b) for b in world.dem.bounds_deg()]
    if world_kind(world) == "wac":  # real pixels: the mosaic must cover too
        boxes = _intersect(boxes, _mosaic_boxes(world))
    return boxes


def _mosaic_boxes(world: Any) -> list[Box]:
    return [tuple(float(v) for v in b) for b in world.mosaic.bounds_deg()]


def _map_boxes(world: Any) -> list[Box] | None:
    cov = getattr(getattr(world, "catalog", None), "coverage", None)
    return None if cov is None else [tuple(float(v) for v in b) for b in cov.boxes]


def _intersect(a: list[Box], b: list[Box]) -> list[Box]:
    out = []
    for la0, la1, lo0, lo1 in a:
        for lb0, lb1, mb0, mb1 in b:
            for shift in (-360.0, 0.0, 360.0):  # boxes may run past +-180
                c = (max(la0, lb0), min(la1, lb1), max(lo0, mb0 + shift), min(lo1, mb1 + shift))
                if c[0] < c[1] and c[2] < c[3]:
                    out.append(c)
    return out


def world_coverage(world: Any) -> list[Box] | None:
    """Coverage boxes ``(lat_min, lat_max, lon_min, lon_max)`` (deg) where a world can fly:
    its terrain (the real world's DEM) and, for a map with a limited coverage (LU1319381
    alone), the map's boxes; the intersection when both limit it.

    ``None`` when nothing limits it (the synthetic world on a global map).
    """
    terrain, chart = _terrain_boxes(world), _map_boxes(world)
    if terrain is None or chart is None:
        return terrain if chart is None else chart
    return _intersect(terrain, chart)


def trajectory_coverage(world: Any) -> list[Box] | None:
    """Coverage boxes where the closed-loop trajectories of :mod:`lunanet.sim.trial` (the Monte
    Carlo, ``lunanet demo``) are drawn: :func:`world_coverage`, except on the DEM shipped in
    the package (``Dem.source == "shipped region"``), where it is the demo region alone
    (:data:`lunanet.render.dem.SHIPPED_REGION_BOUNDS_DEG`, intersected with the coverage).

    The held-out region shipped beside it (:data:`lunanet.render.dem.SHIPPED_HELD_OUT_BOUNDS_DEG`)
    is there for the held-out frame evaluations (:func:`lunanet.protocol.frame_limits` uses
    every box); keeping trajectories off it keeps the demo's trajectories those drawn before
    it was shipped, bit for bit, and a 20-deg box is too small for most 300 s tracks anyway.
    ``None`` when nothing limits the world (as :func:`world_coverage`).
    """
    boxes = world_coverage(world)
    if boxes is None or getattr(getattr(world, "dem", None), "source", None) != "shipped region":
        return boxes
    from lunanet.render.dem import SHIPPED_REGION_BOUNDS_DEG

    return _intersect(boxes, [SHIPPED_REGION_BOUNDS_DEG]) or boxes


def world_info(world: Any) -> dict[str, Any]:
    """JSON-ready ``{"world": kind, "map": ...}`` plus, for the real world, ``"terrain":
    Dem.info()`` (``source``, ``dir``, ``files``, ``pixel_m``, ``bounds``, ``left_out``).

    ``map`` is the crater map's record (:attr:`lunanet.catalog.CraterCatalog.map_info`:
    source, files with checksums and places, coverage)."""
    kind = world_kind(world)
    out: dict[str, Any] = {"world": kind}
    cat = getattr(world, "catalog", None)
    info = getattr(cat, "map_info", None)
    if info is None and cat is not None:
        info = {"source": getattr(cat, "map_name", None) or "custom catalog",
                "craters": len(cat), "data_dir": cat.data_dir, "data_source": cat.data_source}
    if info is not None:
        out["map"] = info
    if _is_real_surface(world):
        out["terrain"] = world.dem.info()
    if kind == "wac":
        out["imagery"] = {**world.mosaic.info(), "track_region": world.track_region}
    return out


def footprint_margin_deg(camera: Camera, alt_km: float, off_nadir_deg: float = 0.0) -> float:
    """Footprint half-width of a nadir frame, degrees of arc from the sub-camera point.

    The angle from the sub-camera point to the farthest image corner on ground at
    :data:`LOWEST_GROUND_M` (:func:`lunanet.catalog.footprint_cone`), for a camera at
    ``alt_km`` above the 1737.4 km sphere. Attitude about nadir does not change it. A camera
    tilted ``off_nadir_deg`` from nadir (:func:`lunanet.camera.oblique_attitude`) sees farther:
    the largest such angle over tilt directions every 15 deg (up to the horizon).

    Parameters
    ----------
    camera : Camera
        Image size and field of view.
    alt_km : float
        Altitude above the reference sphere, km (> 0).
    """
    from lunanet.catalog import footprint_cone

    if not (np.isfinite(alt_km) and alt_km > 0):
        raise ConfigError(f"altitude must be a finite number of km > 0; got {alt_km}")
    r = np.array([moon.RADIUS_M + float(alt_km) * 1e3, 0.0, 0.0])
    v = np.array([0.0, 1.0, 0.0])
    if off_nadir_deg == 0:
        pose = nadir_pose(r, v)
        _, half = footprint_cone(camera, pose, relief_m=LOWEST_GROUND_M)
        return float(np.degrees(half))
    from lunanet.camera import oblique_pose

    return float(np.degrees(max(
        footprint_cone(camera, oblique_pose(r, v, off_nadir_deg, az),
                       relief_m=LOWEST_GROUND_M)[1] for az in np.arange(0.0, 360.0, 15.0))))


def frame_ground_latlon(pose: Pose, camera: Camera, *, per_side: int = 8,
                        ground_m: float = LOWEST_GROUND_M) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and east longitude (deg) of the ground seen along a frame's border and centre.

    The rays of ``per_side`` pixels along each image edge (corners included) and of the
    centre pixel meet the sphere ``R + ground_m``; rays that miss it (above the horizon) are
    left out. Low ground is seen farthest from the sub-camera point, so this outlines the
    most ground the frame can see.
    """
    w, h = camera.width - 1.0, camera.height - 1.0
    t = np.linspace(0.0, 1.0, int(per_side))
    xy = np.concatenate([
        np.stack([t * w, np.zeros_like(t)], axis=1), np.stack([t * w, np.full_like(t, h)], axis=1),
        np.stack([np.zeros_like(t), t * h], axis=1), np.stack([np.full_like(t, w), t * h], axis=1),
        [[w / 2, h / 2]],
    ])
    d = camera.pixel_rays(xy) @ pose.R  # camera -> MCMF
    pts, hit = moon.ray_sphere(np.asarray(pose.position, dtype=float), d,
                               moon.RADIUS_M + float(ground_m))
    lat, lon, _ = moon.vector_to_latlon(pts[hit])
    return np.degrees(lat), np.degrees(lon)


def frame_covered(world: Any, pose: Pose, camera: Camera) -> bool:
    """Whether every ground point a frame sees lies in the world's terrain coverage.

    Always true for the synthetic world on a global map; otherwise the outline of
    :func:`frame_ground_latlon` must be inside :func:`world_coverage` (the DEM's bounds and
    the map's coverage).
    """
    boxes = world_coverage(world)
    if boxes is None:
        return True
    lat, lon = frame_ground_latlon(pose, camera)
    return bool(len(lat)) and bool(np.all(inside_coverage(lat, lon, boxes)))


def touches_lon_bands(lat_deg: float, lon_deg: float, margin_deg: float,
                      bands: Any) -> bool:
    """Whether a footprint disc (centre, radius ``margin_deg``) reaches into longitude bands.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Disc centre, deg.
    margin_deg : float
        Disc radius, degrees of arc.
    bands : sequence of (lon_lo, lon_hi)
        East-longitude bands, deg (any wrapping).
    """
    # Longitude half-width of the disc: wider than its radius away from the equator.
    c = max(float(np.cos(np.radians(min(abs(lat_deg) + margin_deg, 90.0)))), 1e-9)
    half = float(np.degrees(np.arcsin(min(1.0, np.sin(np.radians(margin_deg)) / c))))
    for lo, hi in bands:
        mid, width = 0.5 * (lo + hi), 0.5 * (hi - lo) + half
        if abs((lon_deg - mid + 180.0) % 360.0 - 180.0) < width:
            return True
    return False


def require_covered(world: Any, pose: Pose, camera: Camera) -> None:
    """Raise :class:`ConfigError` when a frame sees ground outside the world's terrain.

    Nothing to check for the synthetic world. For the real world every ground point of the
    frame (:func:`frame_covered`) must lie inside the DEM's coverage; the error names the
    place, the DEM's source, files and bounds, and what to do.
    """
    if frame_covered(world, pose, camera):
        return
    chart = getattr(getattr(world, "catalog", None), "coverage", None)
    if chart is not None:
        lat, lon = frame_ground_latlon(pose, camera)
        if len(lat) and not np.all(inside_coverage(lat, lon, _map_boxes(world))):
            bad = ~inside_coverage(lat, lon, _map_boxes(world))
            chart.require(lat[bad], lon[bad])
        if not _is_real_surface(world):
            return
    lat, lon, alt = moon.vector_to_latlon(np.asarray(pose.position, dtype=float))
    if world_kind(world) == "wac":
        glat, glon = frame_ground_latlon(pose, camera)
        if not np.all(inside_coverage(glat, glon, _mosaic_boxes(world))):
            m = world.mosaic
            shown = ", ".join(f"lat {b[0]:g}..{b[1]:g} lon {b[2]:g}..{b[3]:g}"
                              for b in _mosaic_boxes(world))
            raise ConfigError(
                f"the WAC mosaic ({m.source}: {m.directory}) does not cover the ground seen "
                f"from lat {float(np.degrees(lat)):.4g} deg, lon {float(np.degrees(lon)):.4g} "
                f"deg, {float(alt) / 1e3:.4g} km; it covers {shown} (deg); a frame leaving "
                "the mosaic is refused, not filled: choose a place (or a lower altitude) "
                "inside it, or point --wac-dir / LUNANET_WAC_DIR at a mosaic that covers it"
            )
    boxes = [tuple(float(v) for v in b) for b in world.dem.bounds_deg()]
    info = world.dem.info()
    shown = ", ".join(f"lat {b[0]:g}..{b[1]:g} lon {b[2]:g}..{b[3]:g}" for b in boxes[:6])
    if len(boxes) > 6:
        shown += ", ..."
    files = ", ".join(info["files"][:4]) + (", ..." if len(info["files"]) > 4 else "")
    raise ConfigError(
        f"the real world's DEM ({info['source']}: {files}) does not cover the ground seen "
        f"from lat {float(np.degrees(lat)):.4g} deg, lon {float(np.degrees(lon)):.4g} deg, "
        f"{float(alt) / 1e3:.4g} km; it covers {shown} (deg); choose a place (or a lower "
        "altitude) inside it, point LUNANET_DEM_DIR (or --dem-dir) at a DEM that covers this "
        "one, or use --world synthetic"
    )
