"""Simulated camera frames of the true world: radiance, sensor image, exact truth and masks.

Pipeline (all on the camera's own pixel grid, grown by a margin on the sunward side so relief
just outside the frame still casts its shadows in)::

    pixel rays -> ray/sphere hits -> crater relief (exact rim-plane coordinates) + roughness
    -> surface normals -> lunar-Lambert shading x albedo (brighter on steep slopes)
    x cast shadows -> radiance
    -> sensor (brightness, blur, noise, saturation, 8 bits)

Each crater's relief is evaluated in its own rim plane: a pixel's rim-plane coordinates are
``H^-1 [x, y, 1]`` with ``H = K R [e, n, c - p]`` the plane-to-image homography used by
:func:`lunanet.camera.project_craters`, so the rendered rim crest lies exactly on the projected
truth ellipse. Heights are draped on the reference sphere (no height parallax), which keeps the
truth exact; at the default 100 km altitude the neglected parallax of a 1 km rim is under 2 px
at the image corners and zero at the centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lunanet import moon
from lunanet.camera import Camera, Pose, nadir_pose, project_points
from lunanet.errors import GeometryError
from lunanet.render.photometry import Sun, sun_vector
from lunanet.render.sensor import apply_sensor, check_brightness
from lunanet.render.surface import (
    ALBEDO_HIGHLAND,
    ALBEDO_MARE,
    MASK_SOURCES,
    MIN_RENDER_RADIUS_PX,
    RADIANCE_REF,
    TRUTH_MIN_RADIUS_PX,
    FrameTruth,
    Radiance,
    add_rays,
    albedo_map,
    check_render_options,
    compose_craters,
    grid_rays,
    roughness_relief,
    shade,
    truth_and_mask,
    upsample,
    validate_view,
)
from lunanet.render.terrain import REACH, TriplanarSampler, noise_texture
from lunanet.world import World, default_world, mare_fraction

__all__ = [
    "ALBEDO_HIGHLAND",
    "ALBEDO_MARE",
    "Frame",
    "FrameTruth",
    "MASK_SOURCES",
    "Radiance",
    "pose_over",
    "render_frame",
    "render_radiance",
]

_BASE_MARGIN_PX = 4
_MAX_SHADOW_MARGIN_PX = 64
_SHADOW_RELIEF_M = 4000.0


@dataclass(frozen=True, eq=False)
class Frame:
    """One simulated camera frame.

    Attributes
    ----------
    image : numpy.ndarray of uint8, shape (H, W)
    mask : numpy.ndarray of uint8, shape (H, W)
        Rim rings (0/1) for the detector to learn.
    truth : FrameTruth
    pose : Pose
    camera : Camera
    sun : Sun
    brightness : float
    sun_azimuth_image_rad : float
        Direction towards the sun in the image plane, angle from +x towards +y, rad.
    """

    image: np.ndarray
    mask: np.ndarray
    truth: FrameTruth
    pose: Pose
    camera: Camera
    sun: Sun
    brightness: float
    sun_azimuth_image_rad: float


# --------------------------------------------------------------------------- geometry
def pose_over(lat_deg: float, lon_deg: float, alt_km: float, heading_deg: float = 90.0) -> Pose:
    """Nadir-pointing pose above a place, image x along a heading.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Planetocentric latitude and east longitude of the sub-camera point, degrees.
    alt_km : float
        Altitude above the reference sphere, km (> 0).
    heading_deg : float
        Direction of the image +x axis on the ground, degrees clockwise from north (90: east).
    """
    vals = (lat_deg, lon_deg, alt_km, heading_deg)
    if not all(np.isfinite(v) for v in vals):
        raise GeometryError(f"latitude, longitude, altitude and heading must be finite; got {vals}")
    if not -90.0 <= lat_deg <= 90.0:
        raise GeometryError(f"latitude must be in [-90, 90] degrees; got {lat_deg}")
    if alt_km <= 0:
        raise GeometryError(f"altitude must be above the surface (> 0 km); got {alt_km} km")
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    east, north, _ = moon.enu_frame(lat, lon)
    hd = np.radians(heading_deg)
    return nadir_pose(
        moon.latlon_to_vector(lat, lon, alt_km * 1e3), np.sin(hd) * east + np.cos(hd) * north
    )


def render_radiance(
    pose: Pose,
    camera: Camera,
    sun: Sun,
    *,
    world: World | None = None,
    seed: int = 0,
    mask_width_px: int = 1,
    mask_min_radius_px: float = 2.0,
    mask_source: str = "all",
    truth_min_radius_px: float = TRUTH_MIN_RADIUS_PX,
    stray_light: float = 0.01,
    roughness: float = 1.0,
) -> Radiance:
    """Render the scene radiance of a frame, with its exact truth and ring mask.

    Parameters
    ----------
    pose : Pose
        Camera position (MCMF, m) and attitude (MCMF -> camera).
    camera : Camera
    sun : Sun
        Sun elevation and azimuth at the image centre (the sun is at infinity, so its local
        elevation varies across the frame with the Moon's curvature).
    world : World, optional
        The true world; ``None`` means ``default_world(0)``. A real-terrain world
        (:class:`lunanet.world.RealWorld`, ``world.kind == "real"``) is rendered by
        :func:`lunanet.render.real.render_real_radiance` with the same options and result;
        a real-pixel world (:class:`lunanet.world.WacWorld`, ``"wac"``) by
        :func:`lunanet.render.wac.render_wac_radiance` (the WAC mosaic on the DEM).
    seed : int
        Seed of the frame's stray-light gradient (veiling glare, up to ``stray_light`` of the
        reference radiance); the terrain itself depends only on the world and the pose.
    mask_width_px : int
        Width of the mask rings, px (1 as in DeepMoon).
    mask_min_radius_px : float
        Rings are drawn for rims whose mean radius ``sqrt(a b)`` is at least this, px.
    mask_source : {"all", "catalog"}
        Draw every true crater, or only catalogued ones.
    truth_min_radius_px : float
        Smallest mean radius (px) of a crater in the truth.
    stray_light : float
        Amplitude of the stray-light gradient relative to the reference radiance, >= 0.
    roughness : float
        Scale of the background roughness (1 nominal, 0 none: craters only), >= 0.

    Returns
    -------
    Radiance
    """
    validate_view(pose, camera, sun, mask_width_px, mask_min_radius_px, mask_source)
    check_render_options(stray_light, roughness, truth_min_radius_px, seed)
    world = default_world(0) if world is None else world
    if getattr(world, "kind", "synthetic") == "wac":
        from lunanet.render.wac import render_wac_radiance  # lazy: it reads the WAC mosaic

        return render_wac_radiance(
            pose, camera, sun, world=world, seed=seed, mask_width_px=mask_width_px,
            mask_min_radius_px=mask_min_radius_px, mask_source=mask_source,
            truth_min_radius_px=truth_min_radius_px, stray_light=stray_light,
            roughness=roughness,
        )
    if getattr(world, "kind", "synthetic") == "real":
        from lunanet.render.real import render_real_radiance  # lazy: only real worlds need it

        return render_real_radiance(
            pose, camera, sun, world=world, seed=seed, mask_width_px=mask_width_px,
            mask_min_radius_px=mask_min_radius_px, mask_source=mask_source,
            truth_min_radius_px=truth_min_radius_px, stray_light=stray_light,
            roughness=roughness,
        )
    origin = pose.position
    dist = float(np.linalg.norm(origin))
    nadir_u = origin / dist

    # Image centre on the ground, sun direction and its direction in the image.
    g, g_hit = moon.ray_sphere(origin, pose.R[2][None], moon.RADIUS_M)
    g_unit = g[0] / np.linalg.norm(g[0]) if g_hit[0] else nadir_u
    g_pt = g_unit * moon.RADIUS_M
    s = sun_vector(sun, g_unit)
    s_h = s - (s @ g_unit) * g_unit
    gsd = float(np.linalg.norm(g_pt - origin)) / camera.focal_px
    el = np.radians(sun.elevation_deg)
    if np.linalg.norm(s_h) > 1e-9:
        s_h /= np.linalg.norm(s_h)
        xy, _ = project_points(camera, pose, np.stack([g_pt, g_pt + 0.01 * dist * s_h]))
        d = xy[1] - xy[0]
        phi = float(np.arctan2(d[1], d[0])) if np.all(np.isfinite(d)) else 0.0
    else:
        phi = 0.0
    shadow_px = 0.0 if el >= np.radians(89.9) else min(
        _MAX_SHADOW_MARGIN_PX, _SHADOW_RELIEF_M / (np.tan(el) * gsd)
    )
    cph, sph = np.cos(phi), np.sin(phi)
    mx0 = _BASE_MARGIN_PX + int(np.ceil(shadow_px * max(0.0, -cph)))
    mx1 = _BASE_MARGIN_PX + int(np.ceil(shadow_px * max(0.0, cph)))
    my0 = _BASE_MARGIN_PX + int(np.ceil(shadow_px * max(0.0, -sph)))
    my1 = _BASE_MARGIN_PX + int(np.ceil(shadow_px * max(0.0, sph)))
    rays_cam, xs, ys = grid_rays(camera, mx0, mx1, my0, my1)
    rays = rays_cam @ pose.R  # camera -> MCMF
    rel, hit = moon.ray_sphere(origin, rays, moon.RADIUS_M, g_pt)
    rel = rel.astype(np.float32)  # ground points relative to the image centre, m
    shape = hit.shape
    hx, wx = shape
    unit = (rel + g_pt.astype(np.float32)) * np.float32(1.0 / moon.RADIUS_M)
    view = (-rays).astype(np.float32)
    del rays

    # True craters around the footprint.
    cos_off = unit[hit] @ nadir_u.astype(np.float32) if np.any(hit) else np.ones(1)
    half = float(np.arccos(np.clip(cos_off.min(), -1.0, 1.0)))
    craters = world.craters_in_cone(
        nadir_u, half, min_radius_m=MIN_RENDER_RADIUS_PX * gsd, reach=REACH
    )
    facing = np.einsum("ij,ij->i", origin - craters.center_m, craters.center_m) > 0
    craters = craters.subset(facing)

    # Relief and albedo.
    stride_m = 8 if hx > 64 else 1
    mare_small = mare_fraction(unit[::stride_m, ::stride_m].astype(float), seed=world.seed)
    mare = np.clip(upsample(mare_small, stride_m, shape), 0.0, 1.0)
    h = np.zeros(shape, dtype=np.float32)
    imm = np.zeros(shape, dtype=np.float32)
    tex = noise_texture(world.seed)
    compose_craters(h, imm, craters, camera, pose, xs, ys, tex)
    add_rays(imm, craters, camera, pose, xs, ys, tex)
    tri = TriplanarSampler(g_pt, rel, unit, world.seed)
    if roughness > 0:
        h += np.float32(roughness) * roughness_relief(tri, mare, gsd, shape)
    albedo = albedo_map(tri, mare, gsd, shape)
    albedo *= 1.0 + np.minimum(imm, 1.0)

    # Shading of the draped surface (float32 is ample for points relative to the image centre).
    rad, lit = shade(rel + unit * h[..., None], view, albedo, hit, s, el, phi, g_unit,
                      unit, getattr(world, "slope_brightening", 0.0))

    # Crop to the camera grid; stray light.
    sl = (slice(my0, my0 + camera.height), slice(mx0, mx0 + camera.width))
    radiance = np.ascontiguousarray(rad[sl])
    if stray_light > 0:
        rng = np.random.default_rng([int(seed), 11])
        gdir = rng.uniform(0, 2 * np.pi)
        u = (np.cos(gdir) * (xs[mx0:mx0 + camera.width] - camera.cx)[None, :]
             + np.sin(gdir) * (ys[my0:my0 + camera.height] - camera.cy)[:, None])
        u = u / max(camera.width, camera.height) + 0.5
        radiance += np.float32(stray_light * RADIANCE_REF) * np.clip(u, 0, 1).astype(np.float32)

    truth, mask = truth_and_mask(
        craters, camera, pose, truth_min_radius_px=truth_min_radius_px,
        mask_min_radius_px=mask_min_radius_px, mask_source=mask_source,
        mask_width_px=mask_width_px)
    return Radiance(
        radiance=radiance,
        mask=mask,
        truth=truth,
        pose=pose,
        camera=camera,
        sun=sun,
        sun_azimuth_image_rad=phi,
        height_m=np.ascontiguousarray(h[sl]),
        albedo=np.ascontiguousarray(albedo[sl]),
        lit=np.ascontiguousarray(lit[sl]),
    )


def render_frame(
    pose: Pose,
    camera: Camera,
    sun: Sun,
    brightness: float = 1.0,
    seed: int = 0,
    *,
    world: World | None = None,
    mask_width_px: int = 1,
    mask_min_radius_px: float = 2.0,
    mask_source: str = "all",
) -> Frame:
    """Render one 8-bit camera frame with exact truth and ring mask.

    Equal to ``apply_sensor(render_radiance(pose, camera, sun, world=world, seed=seed, ...),
    brightness, seed)`` wrapped in a :class:`Frame`; the same inputs give identical bits.

    Parameters
    ----------
    pose, camera, sun : Pose, Camera, Sun
    brightness : float
        Radiance scale before the sensor (1.0 standard, 0.7 dark, 1.3 bright), > 0.
    seed : int
        Sensor-noise (and stray-light) seed.
    world : World, optional
        ``None`` means ``default_world(0)``.
    mask_width_px, mask_min_radius_px, mask_source
        See :func:`render_radiance`.
    """
    b = check_brightness(brightness)
    rad = render_radiance(
        pose, camera, sun, world=world, seed=seed, mask_width_px=mask_width_px,
        mask_min_radius_px=mask_min_radius_px, mask_source=mask_source,
    )
    image = apply_sensor(rad, b, seed)
    return Frame(
        image=image, mask=rad.mask, truth=rad.truth, pose=pose, camera=camera, sun=sun,
        brightness=b, sun_azimuth_image_rad=rad.sun_azimuth_image_rad,
    )
