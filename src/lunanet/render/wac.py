"""Real-pixel frames: the LROC WAC mosaic seen through the camera, over the GLD100 terrain.

The world of kind ``"wac"`` (:class:`lunanet.world.WacWorld`) flies the closed loop over real
imagery instead of rendered terrain. Each camera pixel's ray is intersected with the GLD100
surface ``|p| = R + h(lat, lon)`` (:func:`lunanet.render.real.terrain_hits`, the real-terrain
renderer's own intersection, with height parallax) and takes the WAC mosaic's value at that
ground point, bilinearly (:func:`lunanet.render.mosaic.mosaic_frame` with ``ground=``; the files of
the mosaic folder are read as one raster, :class:`lunanet.render.mosaic.MosaicSet`, so there is
no seam between regions). When the frame's pixels are coarser than the mosaic's the mosaic is
low-passed first (Gaussian of sigma ``0.5 sqrt(f^2 - 1)`` mosaic px for a size ratio ``f``, as
:func:`lunanet.render.mosaic.orthographic_crop`); at the wac world's default 350 km (1.9 km/px
in the 256 px, 70 deg camera, the mosaic's own 1.9 km) this is nearly none.

Radiance = DN / 255, so that at brightness 1.0 the sensor (:func:`lunanet.render.apply_sensor`:
brightness scale, 0.6 px blur, shot and read noise, clipping, 8 bits) gives back the mosaic's
own grey levels; 0.7 and 1.3 scale the real pixels before the noise and the clipping (1.3
saturates the brightest slopes, as it does rendered frames). Nothing is drawn: no stray light,
no roughness, no sub-resolution craters (the pixels are the Moon's). A pixel whose ground point
the mosaic does not cover is never filled: the frame is refused
(:class:`~lunanet.errors.GeometryError`), and :mod:`lunanet.sim.trial` refuses such a track
before it is flown.

Truth: the map's catalog craters, unperturbed, their rim circles at the mean DEM height of the
rim (as in the real world, :mod:`lunanet.render.real`), projected through the camera model; a
crater is in the truth when its ellipse centre is inside the image and its mean radius is at
least ``truth_min_radius_px``. Head et al. 2010 and Povilaitis et al. 2018 are complete at the
frame's scale (5 km and up: >= 1.3 px radius at 1.9 km/px). The mosaic's illumination is fixed
(sun from the west, high incidence; ``shared/data/real/README.md``); the ``sun`` given sets only
the frame's ``sun_azimuth_image_rad`` (the simulator passes the mosaic's azimuth,
:data:`WAC_SUN_AZIMUTH_DEG`).

Caveat (README, "Local misregistration"): WAC features lie up to ~1 km (< 0.65 WAC px) from
their GLD100 / catalog positions, with a 1.5 km east-west step at exactly 90 E in the test strip;
the truth follows the catalogs, so that offset is part of what the detectors and the filter see.

Where the mosaic is found (:func:`find_wac_dir`): ``--wac-dir`` (a folder of WAC GeoTIFFs, or one
file), then ``$LUNANET_WAC_DIR``, then the user cache ``<cache>/wac``.
"""

from __future__ import annotations

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose
from lunanet.errors import ConfigError, GeometryError
from lunanet.render import surface as _sf
from lunanet.render.mosaic import (  # the mosaic's place: re-exported for this module's users
    ENV_WAC_DIR,
    MosaicSet,
    find_wac_dir,
    load_wac_mosaic,
    mosaic_frame,
    raster_pixel_m,
    wac_cache_dir,
)
from lunanet.render.photometry import Sun, sun_vector
from lunanet.render.real import _lifted, _rim_heights, _sun_image_direction, terrain_hits

__all__ = [
    "ENV_WAC_DIR",
    "WAC_SUN_AZIMUTH_DEG",
    "find_wac_dir",
    "load_wac_mosaic",
    "render_wac_radiance",
    "wac_cache_dir",
]

WAC_SUN_AZIMUTH_DEG = 270.0
"""Sun azimuth of the WAC morphologic mosaic (deg clockwise from north): from the west (README:
"sun from the west with an equator-ward component", from the shading-slope regression against
GLD100; the equator-ward part, a few degrees, is left out)."""

def _prefilter_px(gsd_m: float, mosaic: MosaicSet) -> float:
    f = gsd_m / raster_pixel_m(mosaic)
    return 0.5 * float(np.sqrt(max(f * f - 1.0, 0.0)))


def render_wac_radiance(
    pose: Pose,
    camera: Camera,
    sun: Sun,
    *,
    world,
    seed: int = 0,
    mask_width_px: int = 1,
    mask_min_radius_px: float = 2.0,
    mask_source: str = "all",
    truth_min_radius_px: float = _sf.TRUTH_MIN_RADIUS_PX,
    stray_light: float = 0.01,
    roughness: float = 1.0,
) -> _sf.Radiance:
    """The radiance of a real-pixel frame (WAC mosaic on the GLD100 terrain), with its truth.

    Same options and result as :func:`lunanet.render.render_radiance` (which calls this for a
    ``"wac"`` world); ``stray_light`` and ``roughness`` are checked but not used (nothing is
    drawn on real pixels), and ``seed`` does not change the radiance (only the sensor noise
    after it).

    Parameters
    ----------
    pose : Pose
        Camera position (MCMF, m) and attitude.
    camera : Camera
    sun : Sun
        Sets ``sun_azimuth_image_rad`` only (the mosaic's lighting is its own).
    world : lunanet.world.WacWorld
        The DEM (``world.dem``), the mosaic (``world.mosaic``) and the catalog.

    Returns
    -------
    Radiance
        ``radiance`` = DN / 255; ``height_m`` the DEM height of each pixel's ground point;
        ``albedo`` the mosaic's DN / 255 (the same image: the mosaic is not split into albedo
        and shading); ``lit`` ones.

    Raises
    ------
    GeometryError
        A pixel's ground point lies outside the mosaic (the message gives one and the
        mosaic's bounds), the DEM does not cover the frame, or the camera does not see the
        Moon everywhere.
    ConfigError
        Bad options, or ``world`` is not a wac world.
    """
    _sf.validate_view(pose, camera, sun, mask_width_px, mask_min_radius_px, mask_source)
    _sf.check_render_options(stray_light, roughness, truth_min_radius_px, seed)
    if getattr(world, "kind", None) != "wac":
        raise ConfigError(f"render_wac_radiance needs a wac world (lunanet.world.WacWorld); "
                          f"got {type(world).__name__}")
    dem, mosaic = world.dem, world.mosaic
    origin = np.asarray(pose.position, dtype=float)
    dist = float(np.linalg.norm(origin))
    nadir_u = origin / dist
    g, g_hit = moon.ray_sphere(origin, pose.R[2][None], moon.RADIUS_M)
    if not g_hit[0]:
        raise GeometryError("the camera's boresight misses the Moon; a wac frame needs a view "
                            "of the ground in every pixel")
    g_pt = g[0]
    g_unit = g_pt / np.linalg.norm(g_pt)
    gsd = float(np.linalg.norm(g_pt - origin)) / camera.focal_px
    th = terrain_hits(pose, camera, dem)  # rays onto the terrain, with height parallax
    mf = mosaic_frame(mosaic, pose, camera, ground=(th.lat_deg, th.lon_deg, th.valid),
                      prefilter_px=_prefilter_px(gsd, mosaic))
    if not np.all(mf.valid):
        bad = ~mf.valid
        seen = bad & np.isfinite(mf.lat_deg)
        if not np.any(seen):
            raise GeometryError(f"{int(bad.sum())} pixels of the frame see no ground (sky); a "
                                "wac frame must see the Moon in every pixel")
        k = np.flatnonzero(seen.reshape(-1))[0]
        boxes = "; ".join(f"lat {a:g}..{b:g}, lon {c:g}..{d:g}" for a, b, c, d in
                          mosaic.bounds_deg())
        raise GeometryError(
            f"the frame sees ground outside the WAC mosaic ({int(seen.sum())} of {bad.size} "
            f"pixels, e.g. lat {mf.lat_deg.reshape(-1)[k]:.3f}, lon "
            f"{mf.lon_deg.reshape(-1)[k]:.3f} deg); the mosaic ({mosaic.source}) covers "
            f"{boxes} deg; frames are refused there, never filled"
        )
    radiance = np.ascontiguousarray(mf.values * np.float32(1.0 / 255.0), dtype=np.float32)
    np.maximum(radiance, 0.0, out=radiance)
    height = np.asarray(dem.heights_m(mf.lat_deg, mf.lon_deg), dtype=np.float32)
    phi = _sun_image_direction(camera, pose, g_pt, sun_vector(sun, g_unit), dist)

    # Truth: catalog craters around the footprint, rims at their DEM rim height.
    lat = np.radians(mf.lat_deg[[0, 0, -1, -1, 0, -1, camera.height // 2, camera.height // 2],
                                [0, -1, 0, -1, camera.width // 2, camera.width // 2, 0, -1]])
    lon = np.radians(mf.lon_deg[[0, 0, -1, -1, 0, -1, camera.height // 2, camera.height // 2],
                                [0, -1, 0, -1, camera.width // 2, camera.width // 2, 0, -1]])
    border = moon.unit_vector_from_latlon(lat, lon)
    half = float(np.arccos(np.clip(float((border @ nadir_u).min()), -1.0, 1.0))) + 1e-3
    craters = world.craters_in_cone(nadir_u, half,
                                    min_radius_m=_sf.MIN_RENDER_RADIUS_PX * gsd)
    craters = craters.subset(craters.catalog_id >= 0)
    facing = np.einsum("ij,ij->i", origin - craters.center_m, craters.center_m) > 0
    craters = craters.subset(facing)
    h_ref = float(np.median(height))
    truth, mask = _sf.truth_and_mask(
        _lifted(craters, _rim_heights(dem, craters, h_ref)), camera, pose,
        truth_min_radius_px=truth_min_radius_px, mask_min_radius_px=mask_min_radius_px,
        mask_source=mask_source, mask_width_px=mask_width_px)
    return _sf.Radiance(
        radiance=radiance, mask=mask, truth=truth, pose=pose, camera=camera, sun=sun,
        sun_azimuth_image_rad=phi, height_m=height,
        albedo=radiance.copy(), lit=np.ones_like(radiance),
    )
