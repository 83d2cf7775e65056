"""Benchmark: how much do simulated frames look like real LROC WAC imagery?

Run: ``python -m benchmarks.bench_likeness [--real-dir PATH] [--dem-dir PATH] [--out PATH]``
(70-90 s on one core). Needs the catalogs (``LUNANET_DATA_DIR``), the GLD100 DEM and the WAC
mosaic of ``shared/data/real`` (default ``../shared/data/real``). Writes
``benchmarks/results/likeness.json`` and prints a table. ``--fit-slope-albedo`` runs the
slope-response fit instead (below; about 3 minutes).

Places
    18 places on a 20 x 25 deg grid: lat -20, 0, 20 and lon -35, -10, 15, 40, 60 E in the WAC
    train region, -65 E in the validation region. No two frames overlap, and every frame's
    footprint stays west of 75 E (:func:`check_place`), so nothing touches the WAC test strip
    (80-100 E) or its margin.
Frames (same view, scale and sun)
    A nadir camera, north up (``pose_over(..., heading_deg=90)``: image +x east, +y south), at
    the altitude where the default 256 px, 70 deg camera's centre ground sample is the mosaic's
    1,895 m/px (346 km). The measures use the central 128 x 128 px (243 km; at most 19 deg off
    nadir, ground sample within 12 % of the centre's), so every spatial frequency is at one
    scale and the perspective of the camera does not matter against the map:

    * **WAC**: the mosaic at each crop pixel's ground point, *nearest neighbour* (the mosaic's
      pixels as they are; bilinear interpolation would low-pass them);
    * **real** and **synthetic**: :func:`lunanet.render.render_frame` of the real-terrain world
      (GLD100) and of the synthetic world (world seed 0, sensor seed 0, brightness 1) through a
      camera :data:`FINE` = 4 times finer over the crop (474 m/px, the DEM's own pixel;
      :func:`fine_camera`), then **point-sampled** at the crop's pixel centres
      (:func:`downsample`).

    Why point-sampled renders (the headline): the mosaic was resampled from the 100 m product to
    1.9 km by point sampling (``shared/data/real`` README), so its pixel-scale texture is
    aliased sub-kilometre detail: its mean spectrum (per unit variance) is still -3.1 dB at
    0.25 cycles/px and -6.5 dB at 0.5. A frame rendered directly at 1.9 km/px carries the 0.6 px
    optics blur and no such aliasing and falls to -7.6 and -21.7 dB there, in both worlds
    alike (sun 16 deg), so the high-band spectrum distance is 12 dB for either world and hides
    the world difference; the point-sampled fine renders give -3.2 and -6.8 dB.
    Two other modes are reported too: the same fine render **area**-averaged (4 x 4 block
    means, an ideal camera at 1.9 km) and the **camera** mode (the 256 px camera
    rendered directly at 1.9 km/px, central crop).
Sun
    The mosaic's sun is from the west with an equator-ward component (``shared/data/real``
    README). :func:`wac_sun` models it as the afternoon sun at declination 0 with a given local
    elevation (at 20 deg N and 12 deg the azimuth is 265.6 deg; an exploratory azimuth scan of
    the real-terrain renders against the mosaic at eight places, 230-305 deg in 15 deg steps,
    not part of this benchmark, found 260 deg best at all three northern places and 275 deg at
    all three southern ones). The elevation is scanned over :data:`ELEVATIONS_DEG` for both
    worlds alike. The WAC elevation is estimated independently of the likeness measures, as
    the elevation at which the real-terrain renders correlate best, pixel for pixel, with the
    mosaic (:func:`structure_correlation`, mean over the places); the headline compares both
    worlds there. As a fairness check each world is also taken at the elevation that suits it
    best on each measure (the same search for both). For comparison, the documented geometry:
    the 100 m mosaic's equatorial tiles were imaged from LRO's polar orbit at beta angles
    60-66 deg (0-90 E) and 53-61 deg (90-0 W), i.e. a sun 24-30 and 29-37 deg high at the
    equator (``sin el = cos(lat) cos(beta)``; PDS ``LROLRC_2001/DATA/BDR/WAC_GLOBAL`` README and
    its tile table in Int. Arch. Photogramm. Remote Sens. Spatial Inf. Sci. XXXIX-B4, 2012,
    Table 1; "the Sun 15 to 35 deg above the horizon" in the product's metadata), and the
    slope-response fit below gives 24 deg; the correlation estimate, 20 deg with the
    steep-slope albedo (16 deg without), sits at the low end.
Measures (:mod:`lunanet.render.likeness`; lower is closer to the WAC)
    Of standardised intensities: Wasserstein-1 distance (sd) and Jensen-Shannon distance of
    64-bin histograms; the RMS difference of the radially averaged log power spectra
    (standardised, Hann-windowed; rings of 1/128 cycles/px from 2/128 to 0.5), dB, also split
    at 0.25 cycles/px (7.6 km wavelength). Diagnostics: the Wasserstein distance of the images
    less their 8 px Gaussian low-pass (slope shading without albedo pattern and large-scale
    shading), the structure correlation, the skewness of each image. The target is met when
    the real-terrain frames are closer to the WAC than the synthetic ones on both the
    Wasserstein and the spectrum distance, in the mean over the places.
Slope response (``--fit-slope-albedo``; the renderer's steep-slope albedo gain)
    On :data:`FIT_PLACES` (train region, lat -10 and +10; their crops share no ground with the
    measured places' crops, :func:`check_fit_places`), the mean brightness over the frame's
    median, binned by the GLD100 slope towards the sun (:func:`slope_towards_sun_deg`, over
    +-474 m) of each crop pixel's ground point, for the WAC and for point-sampled real-terrain
    renders at a grid of gains :data:`lunanet.render.surface.SLOPE_BRIGHTENING` and sun
    elevations; the RMS difference of the curves (bins with >= 30 pixels, all but the most
    sunward-away one, where shadows make the mean unstable) picks the gain. Without the gain
    the WAC curve rises towards the sun like a 16 deg render's but falls away from it like a
    30 deg render's (steep slopes are brighter on both sides); the gain 0.4 at 24 deg fits
    both sides (``benchmarks/results/likeness_slope_fit.json``). The measured places are not
    used for this choice.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.ndimage import gaussian_filter  # noqa: E402
from scipy.stats import skew  # noqa: E402

from benchmarks.likeness import (  # noqa: E402
    histogram_distance,
    radial_power_spectrum,
    spectrum_distance_db,
)
from lunanet.camera import Camera, Pose  # noqa: E402
from lunanet.errors import GeometryError  # noqa: E402
from lunanet.files import atomic_write_text  # noqa: E402
from lunanet.render import Sun, pose_over, render_frame  # noqa: E402
from lunanet.render import surface as _fr  # noqa: E402
from lunanet.render.imagery import TRAIN_EXCLUDED_LON_DEG, WAC_GSD_M, wac_file  # noqa: E402
from lunanet.render.mosaic import mosaic_frame, sample_latlon  # noqa: E402
from lunanet.world import World, make_world  # noqa: E402

_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_REAL_DIR = _ROOT.parent / "shared" / "data" / "real"
DEFAULT_OUT = Path(__file__).with_name("results") / "likeness.json"

CAMERA = Camera()
ALT_KM = WAC_GSD_M * CAMERA.focal_px / 1e3
"""Altitude (km) at which the default camera's centre ground sample is the WAC's 1,895 m/px."""
CROP_PX = 128
"""Side of the central crop the measures use, px."""
WAC_PIXEL_DEG = 0.0625
FINE = 4
"""Rendering is this many times finer than the WAC pixel (474 m/px: the DEM's own pixel)."""
ELEVATIONS_DEG = (8.0, 12.0, 16.0, 20.0, 30.0)
SUN_ELEVATION_DEG = 20.0
"""The WAC sun elevation estimated by this benchmark (``wac_sun_elevation_deg`` in its JSON;
16 deg before the renderer's steep-slope albedo); the contact sheet uses it."""
SPLIT_F_CYC_PX = 0.25
DARK_DN = 8
"""A pixel at or below this DN counts as black (shadow)."""
WORLDS = ("real", "synthetic")

#: (split, lat, lon) of the measured places, deg.
PLACES: tuple[tuple[str, float, float], ...] = tuple(
    [("train", la, lo) for la in (-20.0, 0.0, 20.0) for lo in (-35.0, -10.0, 15.0, 40.0, 60.0)]
    + [("val", la, -65.0) for la in (-20.0, 0.0, 20.0)]
)


#: (split, lat, lon) of the places the renderer's slope-albedo gain is chosen on, deg: the
#: crops (8 deg a side) of these and of :data:`PLACES` share no ground.
FIT_PLACES: tuple[tuple[str, float, float], ...] = tuple(
    ("train", la, lo) for la in (-10.0, 10.0) for lo in (-22.5, 2.5, 27.5, 52.0)
)
SLOPE_BINS_DEG = (-30.0, -16.0, -12.0, -8.0, -4.0, -2.0, 0.0, 2.0, 4.0, 8.0, 12.0, 16.0, 30.0)
"""Edges of the bins of slope towards the sun (deg, + facing the sun) of the slope response."""
FIT_GAINS = (0.0, 0.2, 0.3, 0.4, 0.5)
FIT_ELEVATIONS_DEG = (16.0, 20.0, 24.0, 28.0)
DEFAULT_FIT_OUT = Path(__file__).with_name("results") / "likeness_slope_fit.json"


def wac_sun(lat_deg: float, elevation_deg: float) -> Sun:
    """A WAC-mosaic-like sun: from the west (afternoon), on the equatorial plane.

    Parameters
    ----------
    lat_deg : float
        Latitude of the image centre, deg.
    elevation_deg : float
        Sun elevation there, deg (at most ``90 - |lat|``).

    Returns
    -------
    Sun
        Elevation as given; azimuth of a sun at declination 0 and the hour angle ``H > 0``
        that gives that elevation (``sin el = cos(lat) cos H``): local east, north, up
        components ``(-sin H, -sin(lat) cos H, cos(lat) cos H)``, so the sun comes from the
        west with an equator-ward component.

    Raises
    ------
    GeometryError
        The elevation cannot be reached at that latitude (above ``90 - |lat|``).
    """
    phi, el = np.radians(lat_deg), np.radians(elevation_deg)
    cos_h = np.sin(el) / np.cos(phi)
    if not (0.0 < cos_h <= 1.0):
        raise GeometryError(
            f"a sun on the equatorial plane cannot stand {elevation_deg} deg high at latitude "
            f"{lat_deg} deg; accepted: 0 < elevation <= {90.0 - abs(lat_deg):.1f} deg"
        )
    sin_h = np.sqrt(1.0 - cos_h * cos_h)
    az = np.degrees(np.arctan2(-sin_h, -np.sin(phi) * cos_h)) % 360.0
    return Sun(float(elevation_deg), float(az))


def footprint_lon_deg(pose: Pose, camera: Camera = CAMERA) -> tuple[float, float]:
    """East-longitude span (deg, unwrapped about the centre) of a frame's ground points."""
    from lunanet import moon

    lat0, lon0, _ = moon.vector_to_latlon(pose.position)
    ys, xs = np.mgrid[0:camera.height:camera.height - 1, 0:camera.width:8].astype(float)
    edge = np.concatenate([np.stack([xs.ravel(), ys.ravel()], -1),
                           np.stack([ys.ravel(), xs.ravel()], -1)])
    rays = camera.pixel_rays(edge) @ pose.R
    o = pose.position
    b = rays @ o
    t = -b - np.sqrt(np.maximum(b * b - (o @ o - moon.RADIUS_M**2), 0.0))
    p = o + t[:, None] * rays
    lon = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    d = (lon - np.degrees(lon0) + 180.0) % 360.0 - 180.0
    return float(np.degrees(lon0) + d.min()), float(np.degrees(lon0) + d.max())


def check_place(split: str, lat_deg: float, lon_deg: float, *, for_measures: bool = True) -> None:
    """Refuse a measured place whose frame touches an excluded longitude band.

    Raises
    ------
    GeometryError
        ``for_measures`` and the frame's footprint overlaps :data:`TRAIN_EXCLUDED_LON_DEG`
        (the WAC test strip with its margin, the held-out band), or ``split`` is ``test``.
    """
    if not for_measures:
        return
    if split == "test":
        raise GeometryError("likeness measures stay off the WAC test strip; use train or val")
    lo, hi = footprint_lon_deg(pose_over(lat_deg, lon_deg, ALT_KM, 90.0))
    for b_lo, b_hi in TRAIN_EXCLUDED_LON_DEG:
        for k in (-360.0, 0.0, 360.0):
            if lo <= b_hi + k and hi >= b_lo + k:
                raise GeometryError(
                    f"frame at ({lat_deg}, {lon_deg}) spans lon {lo:.1f}..{hi:.1f} E, touching "
                    f"the excluded band {b_lo:g}..{b_hi:g} E"
                )


def wac_camera_frame(split: str, pose: Pose, camera: Camera = CAMERA, *, real_dir=None,
                     nearest: bool = True) -> np.ndarray:
    """The WAC mosaic seen by a camera: each pixel takes the mosaic at its ground point.

    Parameters
    ----------
    split : {"train", "val", "test"}
        WAC region; every pixel must land in it.
    pose, camera : Pose, Camera
    real_dir : path, optional
        Folder of the real data set (see :func:`lunanet.render.imagery.find_real_dir`).
    nearest : bool
        Nearest-neighbour (point) sampling of the 0.0625 deg pixels; ``False``: bilinear.

    Returns
    -------
    numpy.ndarray of float32, shape (H, W)
        Mosaic DN (0-254).

    Raises
    ------
    GeometryError
        Some pixel lands outside the region's mosaic.
    """
    path = wac_file(split, real_dir)
    m = mosaic_frame(path, pose, camera)
    values, valid = m.values, m.valid
    if nearest and valid.all():
        snap = lambda a: (np.floor(a / WAC_PIXEL_DEG) + 0.5) * WAC_PIXEL_DEG  # noqa: E731
        values, valid, _ = sample_latlon(path, snap(m.lat_deg), snap(m.lon_deg))
    if not valid.all():
        raise GeometryError(f"the frame leaves the WAC {split} mosaic ({(~valid).sum()} px)")
    return values


def central(image: np.ndarray, side_px: int = CROP_PX) -> np.ndarray:
    """The central ``side_px`` x ``side_px`` crop of an image."""
    h, w = image.shape
    r, c = (h - side_px) // 2, (w - side_px) // 2
    return image[r:r + side_px, c:c + side_px]


def structure_correlation(image: np.ndarray, reference: np.ndarray, *,
                          sigma_px: float = 8.0) -> float:
    """Pearson correlation of two same-view images less their Gaussian low-pass (sigma px)."""
    a = np.asarray(image, float)
    b = np.asarray(reference, float)
    a = a - gaussian_filter(a, sigma_px)
    b = b - gaussian_filter(b, sigma_px)
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def fine_camera(factor: int = FINE, crop_px: int = CROP_PX, camera: Camera = CAMERA) -> Camera:
    """A camera whose pixels are ``factor`` times finer than ``camera``'s, over its central crop.

    It has ``factor * crop_px + 1`` pixels a side and ``factor`` times the focal length, so its
    pixel ``factor * j + factor // 2`` looks along the ray of the coarse crop's pixel ``j``
    (the coarse crop's pixel centres fall on fine pixel centres).
    """
    n = factor * crop_px + 1
    f = factor * camera.focal_px
    return Camera(n, n, float(np.degrees(2.0 * np.arctan(0.5 * n / f))))


def downsample(image: np.ndarray, factor: int = FINE, how: str = "point") -> np.ndarray:
    """A :func:`fine_camera` frame at the coarse scale: ``point`` samples or ``area`` means.

    ``point`` takes the fine pixel on each coarse pixel centre (as the WAC mosaic was made
    from the 100 m product); ``area`` averages each ``factor x factor`` block (an ideal camera
    at the coarse scale; the blocks are centred half a fine pixel from the coarse centres).
    """
    n = (image.shape[0] - 1) // factor
    if how == "point":
        h = factor // 2
        return image[h::factor, h::factor][:n, :n].astype(np.float32)
    if how == "area":
        a = image[: n * factor, : n * factor].astype(np.float32)
        return a.reshape(n, factor, n, factor).mean(axis=(1, 3))
    raise ValueError(f"how must be 'point' or 'area'; got {how!r}")


@dataclass(frozen=True)
class PlaceFrames:
    """The frames of one place and sun: central crops at the WAC scale (``CROP_PX`` a side).

    Attributes
    ----------
    wac : numpy.ndarray
        WAC mosaic, nearest-neighbour at each pixel's ground point.
    real, synthetic : numpy.ndarray
        Renders of each world at ``FINE`` times the scale, point-sampled (the headline mode).
    real_area, synthetic_area : numpy.ndarray
        The same renders block-averaged.
    sun : Sun
    """

    wac: np.ndarray
    real: np.ndarray
    synthetic: np.ndarray
    real_area: np.ndarray
    synthetic_area: np.ndarray
    sun: Sun


def place_frames(split: str, lat_deg: float, lon_deg: float, elevation_deg: float, worlds: dict,
                 *, real_dir=None, seed: int = 0) -> PlaceFrames:
    """WAC, real-terrain and synthetic frames of one place, same view and sun."""
    pose = pose_over(lat_deg, lon_deg, ALT_KM, 90.0)
    sun = wac_sun(lat_deg, elevation_deg)
    wac = central(wac_camera_frame(split, pose, real_dir=real_dir))
    cam = fine_camera()
    out = {}
    for w in WORLDS:
        img = render_frame(pose, cam, sun, 1.0, seed, world=worlds[w]).image
        out[w] = downsample(img, how="point")
        out[f"{w}_area"] = downsample(img, how="area")
    return PlaceFrames(wac=wac, sun=sun, **out)


def camera_frames(split: str, lat_deg: float, lon_deg: float, elevation_deg: float,
                  worlds: dict, *, real_dir=None, seed: int = 0) -> dict[str, np.ndarray]:
    """Central crops of frames rendered directly by the 256 px camera at 1.9 km/px."""
    pose = pose_over(lat_deg, lon_deg, ALT_KM, 90.0)
    sun = wac_sun(lat_deg, elevation_deg)
    out = {"wac": central(wac_camera_frame(split, pose, real_dir=real_dir))}
    for w in WORLDS:
        out[w] = central(render_frame(pose, CAMERA, sun, 1.0, seed, world=worlds[w]).image)
    return out


def measures(image: np.ndarray, wac: np.ndarray) -> dict:
    """Likeness of a frame to its WAC frame, same crop (JSON-ready dict).

    Besides the measures of :mod:`lunanet.render.likeness` (``wasserstein_sd``,
    ``jensen_shannon``, ``spectrum_db`` and its two bands) it holds diagnostics: the
    Wasserstein distance of the images less their 8 px Gaussian low-pass (``highpass``: the
    shading of slopes, without the albedo pattern and large-scale shading), the
    :func:`structure_correlation` with the WAC, the skewness of the frame and of the WAC,
    the share of pixels at or below :data:`DARK_DN` in each (black shadow) and the share of
    the frame's pixels at 255 (saturated).
    """
    hd = histogram_distance(image, wac)
    hp = lambda a: np.asarray(a, float) - gaussian_filter(np.asarray(a, float), 8.0)  # noqa: E731
    return {
        "wasserstein_sd": hd.wasserstein,
        "jensen_shannon": hd.jensen_shannon,
        "spectrum_db": spectrum_distance_db(image, wac),
        "spectrum_low_db": spectrum_distance_db(image, wac, f_max_cyc_px=SPLIT_F_CYC_PX),
        "spectrum_high_db": spectrum_distance_db(image, wac, f_min_cyc_px=SPLIT_F_CYC_PX + 1e-9),
        "wasserstein_highpass_sd": histogram_distance(hp(image), hp(wac)).wasserstein,
        "correlation": structure_correlation(image, wac),
        "skewness": float(skew(np.asarray(image, float).ravel())),
        "wac_skewness": float(skew(np.asarray(wac, float).ravel())),
        "dark_frac": float(np.mean(np.asarray(image) <= DARK_DN)),
        "wac_dark_frac": float(np.mean(np.asarray(wac) <= DARK_DN)),
        "saturated_frac": float(np.mean(np.asarray(image) >= 255)),
    }


_KEYS = ("wasserstein_sd", "jensen_shannon", "spectrum_db", "spectrum_low_db",
         "spectrum_high_db", "wasserstein_highpass_sd", "correlation", "skewness")
_DISTANCES = _KEYS[:6]
_TARGET_KEYS = ("wasserstein_sd", "spectrum_db")


def _summary(rows: list[dict]) -> dict:
    out = {}
    for k in (*_KEYS, "wac_skewness", "dark_frac", "wac_dark_frac", "saturated_frac"):
        v = np.array([r[k] for r in rows])
        out[k] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1)),
                  "median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}
    return out


def _paired(a: list[dict], b: list[dict], key: str) -> dict:
    d = np.array([x[key] - y[key] for x, y in zip(a, b, strict=True)])
    return {"mean_diff": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(d.size)),
            "real_lower_places": int((d < 0).sum()), "places": int(d.size)}


def _compare(rows: dict[str, list[dict]]) -> dict:
    s = {w: _summary(rows[w]) for w in WORLDS}
    return {
        "summary": s,
        "paired_real_minus_synthetic": {k: _paired(rows["real"], rows["synthetic"], k)
                                        for k in (*_KEYS, "dark_frac", "saturated_frac")},
        "real_closer": {k: bool(s["real"][k]["mean"] < s["synthetic"][k]["mean"])
                        for k in _DISTANCES},
    }


def run(real_dir=None, dem_dir=None, *, elevations=ELEVATIONS_DEG, places=PLACES,
        progress: bool = True, same_photometry: bool = False) -> dict:
    """Measure every place at every elevation; the JSON document of the benchmark.

    Both worlds as shipped (the synthetic world without the steep-slope albedo, the
    real-terrain world with it); ``same_photometry``: the synthetic world rendered with the
    real-terrain world's slope albedo too, so that only the terrain differs."""
    for split, lat, lon in places:
        check_place(split, lat, lon)
    t0 = time.perf_counter()
    synthetic = make_world("synthetic", seed=0)
    if same_photometry:
        synthetic = World(synthetic.catalog, seed=0, slope_brightening=None)
    worlds = {"real": make_world("real", seed=0, dem_dir=dem_dir), "synthetic": synthetic}
    modes = ("point", "area")
    per = {m: {el: {w: [] for w in WORLDS} for el in elevations} for m in modes}
    spectra: dict[float, dict[str, list]] = {el: {"wac": [], **{w: [] for w in WORLDS}}
                                             for el in elevations}
    meta = [{"place": f"{s} {la:+.0f} {lo:+.0f}", "split": s, "lat_deg": la, "lon_deg": lo}
            for s, la, lo in places]
    for i, (split, lat, lon) in enumerate(places):
        for el in elevations:
            fr = place_frames(split, lat, lon, el, worlds, real_dir=real_dir)
            for w in WORLDS:
                for m, img in (("point", getattr(fr, w)), ("area", getattr(fr, f"{w}_area"))):
                    d = measures(img, fr.wac)
                    d.update(meta[i], sun_elevation_deg=el, sun_azimuth_deg=fr.sun.azimuth_deg)
                    per[m][el][w].append(d)
            for k in spectra[el]:
                spectra[el][k].append(radial_power_spectrum(getattr(fr, k)).power)
        if progress:
            print(f"  place {i + 1}/{len(places)} ({meta[i]['place']}) "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    scan = {f"{el:g}": {w: _summary(per["point"][el][w]) for w in WORLDS} for el in elevations}
    corr = {el: scan[f"{el:g}"]["real"]["correlation"]["mean"] for el in elevations}
    el_star = max(corr, key=corr.get)
    # Direct 256 px camera renders at the estimated sun, for comparison.
    direct = {w: [] for w in WORLDS}
    direct_spectra: dict[str, list] = {"wac": [], **{w: [] for w in WORLDS}}
    for i, (split, lat, lon) in enumerate(places):
        cf = camera_frames(split, lat, lon, el_star, worlds, real_dir=real_dir)
        for w in WORLDS:
            direct[w].append({**measures(cf[w], cf["wac"]), **meta[i]})
        for k in direct_spectra:
            direct_spectra[k].append(radial_power_spectrum(cf[k]).power)
    best_el = {w: {k: min(elevations, key=lambda e, w=w, k=k: scan[f"{e:g}"][w][k]["mean"])
                   for k in ("wasserstein_sd", "jensen_shannon", "spectrum_db")} for w in WORLDS}
    fair = {k: {w: scan[f"{best_el[w][k]:g}"][w][k]["mean"] for w in WORLDS}
            for k in ("wasserstein_sd", "jensen_shannon", "spectrum_db")}
    head = _compare(per["point"][el_star])
    met_head = all(head["real_closer"][k] for k in _TARGET_KEYS)
    met_fair = all(fair[k]["real"] < fair[k]["synthetic"] for k in _TARGET_KEYS)
    freq = radial_power_spectrum(np.ones((CROP_PX, CROP_PX)) + np.eye(CROP_PX)).freq_cyc_px
    def geo_mean(groups: dict) -> dict:
        return {k: np.exp(np.mean(np.log(v), axis=0)).tolist() for k, v in groups.items()}

    return {
        "benchmark": "likeness of simulated frames to the LROC WAC morphologic mosaic",
        "command": "python -m benchmarks.bench_likeness"
                   + (" --same-photometry" if same_photometry else ""),
        "camera": {"width_px": CAMERA.width, "fov_deg": CAMERA.fov_deg, "alt_km": ALT_KM,
                   "centre_gsd_m": CAMERA.ground_sample_m(ALT_KM * 1e3), "heading_deg": 90.0,
                   "crop_px": CROP_PX, "fine_factor": FINE, "brightness": 1.0,
                   "sensor_seed": 0, "world_seed": 0},
        "modes": {
            "point": f"{FINE}x finer render over the crop, point-sampled (headline)",
            "area": f"the same render, {FINE}x{FINE} block means",
            "camera": "256 px camera rendered directly at 1.9 km/px, central crop",
        },
        "wac_resampling": "nearest neighbour at each pixel's ground point",
        "renderer": {"slope_brightening": _fr.SLOPE_BRIGHTENING,
                     "world_slope_brightening": {
                         w: (_fr.SLOPE_BRIGHTENING if worlds[w].slope_brightening is None
                             else worlds[w].slope_brightening) for w in WORLDS},
                     "slope_ref_deg": _fr.SLOPE_REF_DEG, "slope_cap_deg": _fr.SLOPE_CAP_DEG,
                     "slope_brightening_chosen_on": "FIT_PLACES (--fit-slope-albedo)"},
        "places": meta,
        "elevations_deg": list(elevations),
        "wac_sun_elevation_deg": el_star,
        "wac_sun_elevation_by": "max mean correlation of real-terrain renders with the WAC",
        "correlation_by_elevation": {f"{e:g}": corr[e] for e in elevations},
        "headline": {"mode": "point", "sun_elevation_deg": el_star, **head,
                     "per_place": {w: per["point"][el_star][w] for w in WORLDS}},
        "area_mode": {"sun_elevation_deg": el_star, **_compare(per["area"][el_star])},
        "camera_mode": {"sun_elevation_deg": el_star, **_compare(direct)},
        "best_elevation_per_world": best_el,
        "best_elevation_means": fair,
        "scan": scan,
        "mean_spectra": {"sun_elevation_deg": el_star, "freq_cyc_px": freq.tolist(),
                         "note": "geometric mean over the places, per unit variance",
                         **geo_mean(spectra[el_star]),
                         "camera_mode": geo_mean(direct_spectra)},
        "target": "real-terrain closer to the WAC than synthetic on the histogram "
                  "(Wasserstein-1) and the spectrum distance, mean over the places",
        "target_met_at_wac_sun": bool(met_head),
        "target_met_at_each_worlds_best_sun": bool(met_fair),
        "elapsed_s": time.perf_counter() - t0,
    }


def check_fit_places(fit=FIT_PLACES, measured=PLACES) -> None:
    """Refuse fit places whose central crop overlaps a measured place's (or the excluded bands).

    Raises
    ------
    GeometryError
        Two crops closer than a crop side (8 deg of latitude or longitude at the equator), or a
        fit frame touching an excluded band (:func:`check_place`).
    """
    side = CROP_PX * WAC_GSD_M / 1737.4e3 * 180.0 / np.pi
    for split, la, lo in fit:
        check_place(split, la, lo)
        for _, mla, mlo in measured:
            if abs(la - mla) < side and abs(lo - mlo) * np.cos(np.radians(la)) < side:
                raise GeometryError(
                    f"fit place ({la}, {lo}) shares ground with the measured place ({mla}, {mlo})"
                )


def slope_towards_sun_deg(dem, lat_deg: np.ndarray, lon_deg: np.ndarray, azimuth_deg: float,
                          baseline_m: float = 474.0) -> np.ndarray:
    """DEM slope (deg) of each ground point towards the sun's azimuth: + faces the sun.

    Central difference of the DEM heights ``baseline_m`` either side along the azimuth.
    """
    az = np.radians(azimuth_deg)
    r = 1737.4e3
    dlat = np.degrees(baseline_m * np.cos(az) / r)
    dlon = np.degrees(baseline_m * np.sin(az) / (r * np.cos(np.radians(lat_deg))))
    rise = (np.asarray(dem.heights_m(lat_deg + dlat, lon_deg + dlon), float)
            - np.asarray(dem.heights_m(lat_deg - dlat, lon_deg - dlon), float))
    return -np.degrees(np.arctan(rise / (2.0 * baseline_m)))


def slope_response(frames: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``image / median(image)`` in each :data:`SLOPE_BINS_DEG` bin, pooled over frames.

    ``frames`` are ``(image, slope_deg)`` pairs of the same shape. Returns the means (NaN for
    an empty bin) and the pixel counts.
    """
    edges = np.asarray(SLOPE_BINS_DEG)
    sums = np.zeros(len(edges) - 1)
    counts = np.zeros(len(edges) - 1, dtype=np.int64)
    for img, slope in frames:
        rel = np.asarray(img, float) / float(np.median(img))
        k = np.digitize(slope, edges) - 1
        ok = (k >= 0) & (k < len(edges) - 1)
        sums += np.bincount(k[ok], weights=rel[ok], minlength=len(sums))
        counts += np.bincount(k[ok], minlength=len(sums))
    with np.errstate(invalid="ignore"):
        return sums / counts, counts


def fit_slope_albedo(real_dir=None, dem_dir=None, *, gains=FIT_GAINS,
                     elevations=FIT_ELEVATIONS_DEG, places=FIT_PLACES,
                     progress: bool = True) -> dict:
    """Slope response of the WAC and of real-terrain renders on the fit places (JSON-ready)."""
    fr = _fr
    check_fit_places(places)
    world = make_world("real", seed=0, dem_dir=dem_dir)
    pre = []
    for split, lat, lon in places:
        pose = pose_over(lat, lon, ALT_KM, 90.0)
        m = mosaic_frame(wac_file(split, real_dir), pose, CAMERA)
        slope = slope_towards_sun_deg(world.dem, central(m.lat_deg), central(m.lon_deg),
                                      wac_sun(lat, 20.0).azimuth_deg)
        wac = central(wac_camera_frame(split, pose, real_dir=real_dir))
        pre.append((lat, pose, wac, slope))
    wac_curve, counts = slope_response([(w, sl) for _, _, w, sl in pre])
    use = counts >= 30
    use[0] = False  # the most sunward-away bin: shadows make its mean unstable
    rows = []
    saved = fr.SLOPE_BRIGHTENING
    try:
        for g in gains:
            fr.SLOPE_BRIGHTENING = float(g)
            for el in elevations:
                frames, w1 = [], []
                for lat, pose, wac, slope in pre:
                    img = downsample(render_frame(pose, fine_camera(), wac_sun(lat, el), 1.0, 0,
                                                  world=world).image)
                    frames.append((img, slope))
                    w1.append(histogram_distance(img, wac).wasserstein)
                curve, _ = slope_response(frames)
                rms = float(np.sqrt(np.mean((curve[use] - wac_curve[use]) ** 2)))
                rows.append({"gain": float(g), "sun_elevation_deg": float(el),
                             "curve": curve.tolist(), "rms": rms,
                             "wasserstein_sd_mean": float(np.mean(w1)),
                             "skewness_mean": float(np.mean([skew(f.ravel()) for f, _ in frames]))})
                if progress:
                    print(f"  gain {g:.2f} el {el:4.1f}: rms {rms:.3f}", flush=True)
    finally:
        fr.SLOPE_BRIGHTENING = saved
    best = min(rows, key=lambda r: r["rms"])
    return {
        "benchmark": "slope response of the WAC and of real-terrain renders (slope-albedo fit)",
        "command": "python -m benchmarks.bench_likeness --fit-slope-albedo",
        "places": [{"split": s_, "lat_deg": la, "lon_deg": lo} for s_, la, lo in places],
        "slope_bins_deg": list(SLOPE_BINS_DEG), "bin_pixels": counts.tolist(),
        "bins_compared": use.tolist(), "wac_curve": wac_curve.tolist(),
        "wac_skewness_mean": float(np.mean([skew(w.ravel().astype(float)) for _, _, w, _ in pre])),
        "rows": rows, "best": {"gain": best["gain"], "sun_elevation_deg": best["sun_elevation_deg"],
                               "rms": best["rms"]},
    }


def format_fit(res: dict) -> str:
    """Human table of a :func:`fit_slope_albedo` result."""
    e = res["slope_bins_deg"]
    lines = ["slope response: mean brightness / median per bin of slope towards the sun (deg)",
             "bins " + " ".join(f"{a:+.0f}..{b:+.0f}" for a, b in zip(e[:-1], e[1:], strict=True)),
             f"WAC            {' '.join(f'{v:.2f}' for v in res['wac_curve'])}  "
             f"(skewness {res['wac_skewness_mean']:.2f})"]
    for r in res["rows"]:
        lines.append(f"gain {r['gain']:.2f} el {r['sun_elevation_deg']:4.1f} "
                     f"{' '.join(f'{v:.2f}' for v in r['curve'])}  rms {r['rms']:.3f}  "
                     f"W1 {r['wasserstein_sd_mean']:.3f}  skewness {r['skewness_mean']:.2f}")
    b = res["best"]
    lines.append(f"best: gain {b['gain']:g} at {b['sun_elevation_deg']:g} deg (rms {b['rms']:.3f})")
    return "\n".join(lines)


def format_table(res: dict) -> str:
    """Human table of a :func:`run` result."""
    h = res["headline"]
    el = h["sun_elevation_deg"]
    lines = [f"Likeness to the WAC mosaic, {res['camera']['crop_px']} px at "
             f"{res['camera']['centre_gsd_m']:.0f} m/px, sun {el:g} deg from the west (WAC "
             f"estimate), renders {res['camera']['fine_factor']}x finer point-sampled; lower is "
             "closer", "",
             f"{'place':<16} {'W1 real':>8} {'W1 syn':>8} {'JS real':>8} {'JS syn':>8} "
             f"{'spec real':>10} {'spec syn':>10} {'corr real':>10} {'corr syn':>9}"]
    for r, s in zip(h["per_place"]["real"], h["per_place"]["synthetic"], strict=True):
        lines.append(f"{r['place']:<16} {r['wasserstein_sd']:8.3f} {s['wasserstein_sd']:8.3f} "
                     f"{r['jensen_shannon']:8.3f} {s['jensen_shannon']:8.3f} "
                     f"{r['spectrum_db']:10.2f} {s['spectrum_db']:10.2f} "
                     f"{r['correlation']:10.3f} {s['correlation']:9.3f}")
    names = (("wasserstein_sd", "Wasserstein-1, sd"), ("jensen_shannon", "Jensen-Shannon"),
             ("spectrum_db", "spectrum RMS, dB"), ("spectrum_low_db", "  f <= 0.25 cyc/px"),
             ("spectrum_high_db", "  f > 0.25 cyc/px"),
             ("wasserstein_highpass_sd", "W1 of high-pass"), ("correlation", "correlation"),
             ("skewness", "skewness"), ("dark_frac", "share <= 8 DN"),
             ("saturated_frac", "share at 255"))
    for title, block in (("point-sampled (headline)", h), ("area-averaged", res["area_mode"]),
                         ("direct 256 px camera", res["camera_mode"])):
        sm = block["summary"]
        lines += ["", f"{title}: mean +- sd over places; real - synthetic mean +- s.e. "
                  f"(WAC skewness {sm['real']['wac_skewness']['mean']:.2f}, share <= 8 DN "
                  f"{sm['real']['wac_dark_frac']['mean']:.4f})"]
        for k, name in names:
            p = block["paired_real_minus_synthetic"][k]
            closer = (f", real closer at {p['real_lower_places']}/{p['places']}"
                      if k in _DISTANCES else "")
            lines.append(
                f"  {name:<19} real {sm['real'][k]['mean']:6.3f} +- {sm['real'][k]['sd']:.3f}  "
                f"synthetic {sm['synthetic'][k]['mean']:6.3f} +- {sm['synthetic'][k]['sd']:.3f}"
                f"  diff {p['mean_diff']:+.3f} +- {p['se']:.3f}{closer}")
    lines += ["", "elevation scan (point-sampled, mean over places): el | W1 real / syn | "
              "JS real / syn | spectrum dB real / syn | correlation real / syn"]
    for e, s in res["scan"].items():
        r, y = s["real"], s["synthetic"]
        lines.append(f"  {float(e):4.0f} | {r['wasserstein_sd']['mean']:.3f} / "
                     f"{y['wasserstein_sd']['mean']:.3f} | {r['jensen_shannon']['mean']:.3f} / "
                     f"{y['jensen_shannon']['mean']:.3f} | {r['spectrum_db']['mean']:.2f} / "
                     f"{y['spectrum_db']['mean']:.2f} | {r['correlation']['mean']:.3f} / "
                     f"{y['correlation']['mean']:.3f}")
    be, bm = res["best_elevation_per_world"], res["best_elevation_means"]
    for k in ("wasserstein_sd", "jensen_shannon", "spectrum_db"):
        lines.append(f"each world at its own best elevation, {k}: real {bm[k]['real']:.3f} "
                     f"(el {be['real'][k]:g}), synthetic {bm[k]['synthetic']:.3f} "
                     f"(el {be['synthetic'][k]:g})")
    lines.append(f"target (real closer on Wasserstein and spectrum): at the WAC sun "
                 f"{res['target_met_at_wac_sun']}, each world at its best sun "
                 f"{res['target_met_at_each_worlds_best_sun']}; {res['elapsed_s']:.0f} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", type=Path, default=DEFAULT_REAL_DIR)
    ap.add_argument("--dem-dir", type=Path, default=None,
                    help="GLD100 folder (default: REAL_DIR/gld100_dem)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--same-photometry", action="store_true",
                    help="render the synthetic world with the real-terrain world's slope "
                         "albedo too (only the terrain differs)")
    ap.add_argument("--fit-slope-albedo", action="store_true",
                    help="run the slope-response fit on FIT_PLACES instead (writes "
                         "results/likeness_slope_fit.json unless --out is given)")
    a = ap.parse_args(argv)
    dem_dir = a.dem_dir or a.real_dir / "gld100_dem"
    if a.fit_slope_albedo:
        out = a.out if a.out != DEFAULT_OUT else DEFAULT_FIT_OUT
        res = fit_slope_albedo(a.real_dir, dem_dir, progress=not a.quiet)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(res, indent=1, allow_nan=False) + "\n")
        if not a.quiet:
            print(format_fit(res))
            print(f"written {out}")
        return res
    res = run(a.real_dir, dem_dir, progress=not a.quiet, same_photometry=a.same_photometry)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=1, allow_nan=False) + "\n")
    if not a.quiet:
        print(format_table(res))
        print(f"written {a.out}")
    return res


if __name__ == "__main__":
    main()
