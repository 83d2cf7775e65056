"""Simulated lunar camera: terrain, photometry, shadows, sensor, ring masks, real mosaics.

``render_frame(pose, camera, sun, brightness, seed)`` gives a :class:`Frame` (8-bit image, ring
mask, exact truth); ``render_radiance`` and ``apply_sensor`` split it at the sensor so the
radiance can be reused across brightness levels. With ``world=`` a real-terrain world
(:class:`lunanet.world.RealWorld`) both render the elevation model instead
(:mod:`lunanet.render.real`), with the same result types; a wac world
(:class:`lunanet.world.WacWorld`) resamples the LROC WAC mosaic onto the DEM instead
(:mod:`lunanet.render.wac`, imported lazily). :mod:`lunanet.render.mosaic` (rasterio) is
imported on its own, not from here.
"""

from lunanet.render.frame import (
    ALBEDO_HIGHLAND,
    ALBEDO_MARE,
    MASK_SOURCES,
    Frame,
    FrameTruth,
    Radiance,
    pose_over,
    render_frame,
    render_radiance,
)
from lunanet.render.io import draw_truth, frame_sheet, render_to_files, write_png
from lunanet.render.mask import draw_rings
from lunanet.render.photometry import Sun, cast_shadows, lunar_lambert, sun_vector
from lunanet.render.real import TerrainHits, render_real_radiance, terrain_hits
from lunanet.render.sensor import SensorModel, apply_sensor
from lunanet.render.terrain import Morphometry, crater_morphometry, crater_profile

__all__ = [
    "ALBEDO_HIGHLAND",
    "ALBEDO_MARE",
    "Frame",
    "FrameTruth",
    "MASK_SOURCES",
    "Morphometry",
    "Radiance",
    "SensorModel",
    "Sun",
    "TerrainHits",
    "apply_sensor",
    "cast_shadows",
    "crater_morphometry",
    "crater_profile",
    "draw_rings",
    "draw_truth",
    "frame_sheet",
    "lunar_lambert",
    "pose_over",
    "render_frame",
    "render_radiance",
    "render_real_radiance",
    "render_to_files",
    "sun_vector",
    "terrain_hits",
    "write_png",
]
