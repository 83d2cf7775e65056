"""Benchmark: the catalog-plus-detection error of real detectors in the real world, measured.

Run: ``nice -n 10 python -m benchmarks.bench_noise_model [--world real|synthetic|wac]
[--wac-region train|val] [--tracks 80] [--per-track 5]
[--spacing 10] [--seed 0] [--detectors lunanet,trinary] [--weights PATH] [--dem-dir PATH]
[--observations] [--from-json PATH] [--out benchmarks/results/noise_model_real.json]``
(``--from-json`` redoes the analysis of a result written with ``--observations``). Needs the
GLD100 DEM (default ``$LUNANET_DEM_DIR``, else ``../shared/data/real/gld100_dem``) and the
catalogs. Writes the JSON and prints a table and the ``[filter.catalog_error]`` TOML of the
fitted model.

Frames
    Real world (:func:`lunanet.world.make_world` ``"real"``: GLD100 terrain, the catalogs with
    their real errors, seeded sub-DEM craters), brightness 1.0, true pose known. ``--tracks``
    short ground tracks start at training-region places
    (:func:`lunanet.detect.evaluate.sample_frame_specs` with ``region="train"``, 80-120 km, sun
    15-45 deg, footprints kept off 75-105 E and 150-180 E and inside the DEM, the margin
    grown by the track's length); each track is ``--per-track`` frames ``--spacing`` x 2.5 s
    apart along its orbit (two-body + J2 from a circular state), with the sun fixed in the
    Moon-fixed frame, so that a crater is seen several times in one pass, as the navigator
    sees it.

    Wac world (``--world wac``: real LROC WAC pixels on the GLD100 terrain,
    :class:`lunanet.world.WacWorld`, needs ``$LUNANET_WAC_DIR``): the same tracks at the wac
    world's 350 km (:data:`lunanet.world.WAC_ALT_KM`), their starts in the WAC training region
    (``--wac-region train``, 50 W-80 E; ``val``: the validation region, 80-50 W, for a
    cross-check) and every footprint, grown by the track's length, off 75-105 E and 150-180 E
    (:func:`lunanet.protocol.frame_limits`), so that the test strip is never looked at; the
    sun's azimuth is the mosaic's (:data:`lunanet.render.wac.WAC_SUN_AZIMUTH_DEG`; the
    elevation drawn only labels the frame). The static part then also holds the mosaic's
    misregistration against the catalogs (up to ~1 km, ``shared/data/real/README.md``).
Association
    Each detection is paired one to one (:func:`scipy.optimize.linear_sum_assignment` on the
    centre distance over the true radius) with a true rim of the frame (catalog or sub-DEM
    crater) whose centre lies within ``max(4 px, 0.5 r)`` and whose radius is within 50 % of
    ``r`` (twice the detector-metric tolerances, so that a 10 % of R catalog offset is not
    cut off); pairs with catalog craters are kept. The reference is the frame's truth ellipse:
    the catalog rim circle at its DEM rim height projected with the true pose, i.e. what the
    navigator predicts with a perfect pose.
Errors
    Centre error: detected minus truth ellipse centre (px); on the ground, both centres
    back-projected along their camera rays onto the local tangent plane at the catalog rim
    centre (east, north, m). Radius error: ``sqrt(a b)`` detected over truth, minus 1.
Model
    Per detector, source and crater, the mean ground offset over its observations is the
    static part (what a landmark prior must cover: catalog error plus the detector's view of
    the real rim); the scatter of each observation about its crater's mean, divided by the
    ground size of a pixel at that observation, is the per-frame pixel noise (pooled over
    craters seen at least twice, unbiased ``n - 1`` weights). The static part is fitted per
    source, by maximum likelihood of a 2-D isotropic Gaussian, with
    ``sigma_h(R)^2 = s0^2 + (k R)^2 + sigma_px^2 gsd^2 / n`` (the last term: the pixel noise
    left in a mean of ``n`` observations), after clipping craters beyond the chi-square(2)
    99.9 % quantile of the previous fit (three passes; the clipped share is reported). A
    robust cross-check per radius bin: the median radial offset over 1.1774 (its value for a
    2-D Gaussian). The bias: the mean offset along the ground direction towards the sun.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment, minimize  # noqa: E402

from lunanet import moon  # noqa: E402
from lunanet.bench import summarize  # noqa: E402
from lunanet.camera import Camera, nadir_pose  # noqa: E402
from lunanet.catalog import SOURCES  # noqa: E402
from lunanet.catalog.catalog import catalog_on_dem  # noqa: E402
from lunanet.catalog.maps import DEFAULT_MAP, MAP_NAMES  # noqa: E402
from lunanet.coverage import footprint_margin_deg, world_info  # noqa: E402
from lunanet.detect.registry import detector_fingerprint  # noqa: E402
from lunanet.orbit import propagate  # noqa: E402
from lunanet.protocol import (  # noqa: E402
    TRAIN_EXCLUDED_LON_DEG,
    frame_limits,
    renderer_fingerprint,
    sample_frame_specs,
)
from lunanet.render import Sun, render_frame  # noqa: E402
from lunanet.sim.trial import sun_at  # noqa: E402
from lunanet.world import make_world  # noqa: E402

_ROOT = Path(__file__).resolve().parents[1]
_DEFAULT_DEM = _ROOT.parent / "shared" / "data" / "real" / "gld100_dem"
DEFAULT_OUT = _ROOT / "benchmarks" / "results" / "noise_model_real.json"
DT_S = 2.5
GROUND_SPEED_KM_S = 1.7  # upper bound of the ground speed at 80-120 km (for the track margin)
RADIUS_BINS_KM = (2.5, 5.0, 10.0, 20.0, 40.0, 160.0)
CHI2_2_999 = -2.0 * math.log(1e-3)  # 13.82
MEDIAN_RADIAL_2D = math.sqrt(2.0 * math.log(2.0))  # median of a 2-D unit Gaussian's radius


# ------------------------------------------------------------------------------ frames


def _alt_range(text: str | None) -> tuple[float, float]:
    """``--alt-km LO,HI`` (km) as floats; ``None``: the default 80-120 km."""
    if text is None:
        return 80.0, 120.0
    try:
        lo, hi = (float(v) for v in str(text).split(","))
    except ValueError:
        raise SystemExit(f"--alt-km takes LO,HI in km; got {text!r}") from None
    if not (5.0 <= lo <= hi <= 5000.0):
        raise SystemExit(f"--alt-km must satisfy 5 <= LO <= HI <= 5000; got {text!r}")
    return lo, hi


def _track_frames(specs, per_track: int, spacing: int):
    """Poses, suns and render seeds of the tracks that start at ``specs``."""
    out = []
    for spec in specs:
        r0 = np.asarray(spec.pose.position, dtype=float)
        along = spec.pose.R[0]  # nadir pose: image x along the ground track
        v0 = math.sqrt(moon.GM_M3_S2 / np.linalg.norm(r0)) * along
        tr = propagate(r0, v0, n_frames=(per_track - 1) * spacing + 1, dt=DT_S)
        lat, lon = np.radians(spec.lat_deg), np.radians(spec.lon_deg)
        east, north, up = moon.enu_frame(lat, lon)
        el, az = np.radians(spec.sun_elevation_deg), np.radians(spec.sun_azimuth_deg)
        sun_dir = np.cos(el) * (np.sin(az) * east + np.cos(az) * north) + np.sin(el) * up
        for j in range(per_track):
            k = j * spacing
            pose = nadir_pose(tr.position[k], tr.velocity[k])
            out.append((spec.index, j, pose, sun_at(sun_dir, pose.position), sun_dir,
                        int(spec.render_seed) + 7919 * j))
    return out


# ------------------------------------------------------------------------------ geometry


def _ground_points(camera: Camera, pose, xy: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Pixels ``xy`` (N, 2) back-projected onto the tangent planes at ``centers`` (N, 3), MCMF."""
    rays = camera.pixel_rays(xy) @ pose.R  # camera frame -> MCMF (R is MCMF -> camera)
    n = centers / np.linalg.norm(centers, axis=1, keepdims=True)
    t = np.einsum("ij,ij->i", centers - pose.position, n) / np.einsum("ij,ij->i", rays, n)
    return pose.position + t[:, None] * rays


def _associate(det: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one detection -> truth rows under the loose rule (see the module docstring)."""
    if len(det) == 0 or len(truth) == 0:
        return np.empty(0, int), np.empty(0, int)
    rt = np.sqrt(truth[:, 2] * truth[:, 3])
    rd = np.sqrt(det[:, 2] * det[:, 3])
    d = np.hypot(det[:, None, 0] - truth[None, :, 0], det[:, None, 1] - truth[None, :, 1])
    ok = (d <= np.maximum(4.0, 0.5 * rt)[None, :]) & (np.abs(rd[:, None] - rt[None, :])
                                                      <= 0.5 * rt[None, :])
    cost = np.where(ok, d / rt[None, :], 1e6)
    i, j = linear_sum_assignment(cost)
    keep = ok[i, j]
    return i[keep], j[keep]


# ------------------------------------------------------------------------------ fitting


def _fit_static(e: np.ndarray, r_m: np.ndarray, noise_var: np.ndarray) -> dict:
    """ML fit of ``s0, k`` to 2-D offsets ``e`` (C, 2) m with known extra variance (C,)."""
    def nll(p, idx):
        s0, k = np.exp(p)
        v = s0**2 + (k * r_m[idx]) ** 2 + noise_var[idx]
        return float(np.sum(np.log(v) + np.sum(e[idx] ** 2, axis=1) / (2.0 * v)))

    idx = np.arange(len(e))
    p = np.log([max(np.median(np.hypot(*e.T)) / MEDIAN_RADIAL_2D, 10.0), 0.02])
    clipped = 0
    for _ in range(3):
        res = minimize(nll, p, args=(idx,), method="Nelder-Mead",
                       options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
        p = res.x
        s0, k = np.exp(p)
        v = s0**2 + (k * r_m) ** 2 + noise_var
        inside = np.sum(e**2, axis=1) / v <= CHI2_2_999
        idx = np.flatnonzero(inside)
        clipped = int(len(e) - len(idx))
        if len(idx) < 5:
            break
    s0, k = (float(x) for x in np.exp(p))
    # Curvature of the NLL in (s0, k) gives rough 1-sigma errors.
    h = _hessian(lambda q: nll(np.log(np.maximum(q, 1e-9)), idx), np.array([s0, k]))
    try:
        var = np.diag(np.linalg.inv(h))
        err = np.where(var > 0, np.sqrt(np.abs(var)), np.nan)
    except np.linalg.LinAlgError:
        err = np.array([np.nan, np.nan])
    return {"s0_m": s0, "k_radius": k, "s0_m_err": float(err[0]), "k_radius_err": float(err[1]),
            "craters": int(len(e)), "clipped": clipped,
            "clipped_fraction": clipped / max(len(e), 1)}


def _hessian(f, x: np.ndarray) -> np.ndarray:
    n = len(x)
    h = np.zeros((n, n))
    step = np.maximum(np.abs(x) * 1e-3, 1e-6)
    for i in range(n):
        for j in range(n):
            ei, ej = np.eye(n)[i] * step[i], np.eye(n)[j] * step[j]
            h[i, j] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (
                4 * step[i] * step[j])
    return 0.5 * (h + h.T)


def _q(x) -> dict:
    """:func:`lunanet.bench.summarize` of the finite values, no unit suffix (``{"n": 0}``)."""
    s = summarize(x, suffix="")
    return s if s["n"] else {"n": 0}


PIXEL_BINS_PX = (0.0, 5.0, 10.0, 20.0, 40.0, math.inf)
PIXEL_RMS_MAX_R_PX = 20.0  # the filter's per-frame figure: the RMS of craters up to this radius


def _pixel_noise(cid, off, gsd, r_px) -> tuple[dict, np.ndarray]:
    """Per-frame scatter about each crater's mean offset, px (craters seen at least twice).

    Returns the statistics and, for every observation, the robust per-axis sigma (px) of its
    radius bin (the overall robust value where a bin has fewer than 5 residuals).
    """
    ss, dof = 0.0, 0
    res, res_r = [], []
    for c in np.unique(cid):
        rows = np.flatnonzero(cid == c)
        if len(rows) < 2:
            continue
        d = (off[rows] - off[rows].mean(axis=0)) / gsd[rows, None]
        ss += float(np.sum(d**2))
        dof += 2 * (len(rows) - 1)
        res.append(d * np.sqrt(len(rows) / (len(rows) - 1)))
        res_r.append(r_px[rows])
    res = np.concatenate(res) if res else np.empty((0, 2))
    res_r = np.concatenate(res_r) if res_r else np.empty(0)
    radial = np.hypot(*res.T) if len(res) else np.empty(0)
    overall = float(np.median(radial) / MEDIAN_RADIAL_2D) if len(radial) else 1.0
    stats = {"sigma_px_per_axis_rms": math.sqrt(ss / dof) if dof else float("nan"),
             "sigma_px_robust": overall, "dof": dof, "by_radius_px": []}
    per_obs = np.full(len(r_px), overall)
    for lo, hi in zip(PIXEL_BINS_PX[:-1], PIXEL_BINS_PX[1:], strict=True):
        m = (res_r >= lo) & (res_r < hi)
        if m.sum() < 5:
            continue
        sig = float(np.median(radial[m]) / MEDIAN_RADIAL_2D)
        stats["by_radius_px"].append({"r_px": [lo, hi if math.isfinite(hi) else None],
                                      "n": int(m.sum()), "sigma_px_robust": sig,
                                      "sigma_px_rms": float(np.sqrt(np.mean(res[m] ** 2)))})
        per_obs[(r_px >= lo) & (r_px < hi)] = sig
    if len(res) >= 10:
        fit = _fit_static(res, res_r, np.zeros(len(res)))
        stats["fit"] = {"p0_px": fit["s0_m"], "q_radius": fit["k_radius"],
                        "clipped_fraction": fit["clipped_fraction"], "n": fit["craters"]}
    return stats, per_obs


SUN_EL_BINS_DEG = (15.0, 25.0, 35.0, 45.0)


def _robust_sigma_2d(d: np.ndarray) -> float:
    """Per-axis sigma (same units as ``d`` (N, 2)) from the median radius of 2-D residuals."""
    return float(np.median(np.hypot(*d.T)) / MEDIAN_RADIAL_2D) if len(d) else float("nan")


def _radius_vs_catalog(obs: list[dict]) -> dict | None:
    """``r_det / r_catalog - 1``: median (bias), robust spread, and their root sum square (the
    matcher's ``diameter_sigma_frac``)."""
    if not obs or not all("radius_ratio_catalog" in o for o in obs):
        return None
    q = np.array([o["radius_ratio_catalog"] for o in obs], dtype=float)
    med = float(np.median(q))
    spread = float(1.4826 * np.median(np.abs(q - med)))
    return {"bias_frac": med, "spread_frac": spread, "sigma_frac": math.hypot(med, spread)}


def _measurement_model(obs: list[dict]) -> dict:
    """The per-frame measurement model of a detector: what the filter's ``R`` must hold.

    * ``pixel_sigma_px``: per-frame centre scatter about each crater's own mean offset (craters
      seen at least twice; robust, from the median radius), the white part of the error;
    * ``static_px``: the crater means about the truth (per-crater offset, constant along a
      pass: a landmark error, not a measurement noise), robust per-axis sigma, px;
    * ``sun_bias``: the mean per-frame offset along the image direction towards the sun, px
      and as a fraction of the true radius (and across it, a check that should be ~0);
    * ``radius``: the per-frame scatter of ``r_det / r_true - 1`` about each crater's mean
      (robust), and its median (the bias);
    * ``tails``: the per-frame residuals normalised by the robust sigma: share beyond 3 and 5
      sigma per axis (a Gaussian: 0.0027 and 6e-7) and 2-D beyond the chi-square(2) 99.9 %
      quantile (0.001), and the excess kurtosis per axis (0);
    * ``by_sun_elevation``: the pixel sigma and the sun bias per sun-elevation bin.
    """
    if not obs:
        return {}
    cid = np.array([o["catalog_id"] for o in obs])
    off = np.array([o["offset_px"] for o in obs], dtype=float)
    r_px = np.array([o["radius_px"] for o in obs], dtype=float)
    rad = np.array([o["radius_ratio"] for o in obs], dtype=float)
    have_sun = all("sun_img" in o for o in obs)
    res = np.full_like(off, np.nan)
    res_r = np.full(len(obs), np.nan)
    means = np.zeros_like(off)
    for c in np.unique(cid):
        rows = np.flatnonzero(cid == c)
        means[rows] = off[rows].mean(axis=0)
        if len(rows) < 2:
            continue
        w = math.sqrt(len(rows) / (len(rows) - 1))
        res[rows] = (off[rows] - off[rows].mean(axis=0)) * w
        res_r[rows] = (rad[rows] - rad[rows].mean()) * w
    ok = np.isfinite(res[:, 0])
    sig = _robust_sigma_2d(res[ok])
    z = res[ok] / sig if ok.any() else np.empty((0, 2))
    first = np.unique(cid, return_index=True)[1]
    out: dict = {
        "observations": int(len(obs)),
        "pixel_sigma_px": sig,
        "pixel_sigma_px_rms": float(np.sqrt(np.mean(res[ok] ** 2))) if ok.any() else None,
        "total_sigma_px": _robust_sigma_2d(off),
        "static_px": {"sigma_px_robust": _robust_sigma_2d(means[first]),
                      "craters": int(len(first))},
        "radius": {"sigma_frac": float(1.4826 * np.median(np.abs(res_r[ok]))) if ok.any()
                   else None,
                   "bias_frac": float(np.median(rad)),
                   "total_sigma_frac": float(1.4826 * np.median(np.abs(rad - np.median(rad))))},
        "radius_vs_catalog": _radius_vs_catalog(obs),
        "tails": {
            "beyond_3_sigma_per_axis": float(np.mean(np.abs(z) > 3.0)) if len(z) else None,
            "beyond_5_sigma_per_axis": float(np.mean(np.abs(z) > 5.0)) if len(z) else None,
            "beyond_chi2_999": float(np.mean(np.sum(z**2, axis=1) > CHI2_2_999))
            if len(z) else None,
            "excess_kurtosis": float(np.mean(z**4) / np.mean(z**2) ** 2 - 3.0)
            if len(z) else None,
            "gaussian": {"beyond_3_sigma_per_axis": 0.0027, "beyond_5_sigma_per_axis": 5.7e-7,
                         "beyond_chi2_999": 0.001, "excess_kurtosis": 0.0},
        },
    }
    if have_sun:
        sun = np.array([o["sun_img"] for o in obs], dtype=float)
        along = np.einsum("ij,ij->i", off, sun)
        across = off[:, 0] * -sun[:, 1] + off[:, 1] * sun[:, 0]
        n = len(obs)
        out["sun_bias"] = {
            "along_px": float(along.mean()), "along_px_sem": float(along.std(ddof=1)
                                                                   / math.sqrt(n)),
            "across_px": float(across.mean()),
            "along_over_r": float(np.mean(along / r_px)),
            "along_over_r_sem": float(np.std(along / r_px, ddof=1) / math.sqrt(n)),
            "along_over_r_median": float(np.median(along / r_px)),
        }
        el = np.array([o["sun_el_deg"] for o in obs], dtype=float)
        bins = []
        for lo, hi in zip(SUN_EL_BINS_DEG[:-1], SUN_EL_BINS_DEG[1:], strict=True):
            m = (el >= lo) & (el < hi)
            if m.sum() < 10:
                continue
            bins.append({"sun_el_deg": [lo, hi], "n": int(m.sum()),
                         "pixel_sigma_px": _robust_sigma_2d(res[m & ok]),
                         "sun_bias_along_over_r": float(np.mean(along[m] / r_px[m]))})
        out["by_sun_elevation"] = bins
    by_r = []
    for lo, hi in zip(PIXEL_BINS_PX[:-1], PIXEL_BINS_PX[1:], strict=True):
        m = (r_px >= lo) & (r_px < hi)
        if m.sum() < 10:
            continue
        item = {"r_px": [lo, hi if math.isfinite(hi) else None], "n": int(m.sum()),
                "pixel_sigma_px": _robust_sigma_2d(res[m & ok]),
                "radius_sigma_frac": float(1.4826 * np.median(np.abs(res_r[m & ok])))
                if (m & ok).any() else None}
        if have_sun:
            item["sun_bias_along_px"] = float(np.mean(along[m]))
        by_r.append(item)
    out["by_radius_px"] = by_r
    out["structure_function"] = _structure_function(obs)
    return out


def _structure_function(obs: list[dict], max_lag: int = 9) -> list[dict]:
    """How the centre error of one crater decorrelates along a track: for each lag (in track
    frames), ``D = median(|e_j - e_i|^2) / (2 x 0.693 x 2)`` per axis (px^2; robust: the
    median of a chi-square(2) is 1.386), over pairs of observations of the same crater in
    the same track whose difference is under 1.5 px. White noise of sigma gives ``D =
    sigma^2`` at every lag; an error that drifts along the pass makes ``D`` grow with the
    lag."""
    by: dict = {}
    for o in obs:
        by.setdefault((o["track"], o["catalog_id"]), []).append(o)
    diffs: dict[int, list[float]] = {k: [] for k in range(1, max_lag + 1)}
    for rows in by.values():
        f = np.array([o["frame"] for o in rows])
        e = np.array([o["offset_px"] for o in rows], dtype=float)
        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                lag = abs(int(f[j] - f[i]))
                d2 = float(np.sum((e[j] - e[i]) ** 2))
                if lag in diffs and d2 < 1.5**2:
                    diffs[lag].append(d2)
    return [{"lag_frames": k, "pairs": len(v),
             "d_px2_per_axis": float(np.median(v) / (2.0 * 2.0 * math.log(2.0)))}
            for k, v in diffs.items() if len(v) >= 10]


FRAME_COMMON_MIN_CRATERS = 5


def _frame_common(obs: list[dict]) -> dict:
    """The part of the ground offsets common to the craters of one frame (m, per axis).

    Per frame with at least :data:`FRAME_COMMON_MIN_CRATERS` catalog craters, the mean of their
    ground offsets (east, north): its RMS over frames, and what independent per-crater errors
    alone would leave in such a mean (the robust per-axis scatter about the frame means over
    the square root of the frame's crater count, RMS over frames); ``excess_sigma_m`` is the
    root of the difference, the frame-common error (an image-to-map misregistration, a bias
    of the detector) that a filter treating each landmark as independent cannot average
    away. Informational: no filter uses it.
    """
    groups: dict = {}
    for o in obs:
        groups.setdefault((o["track"], o["frame"]), []).append(o["offset_en_m"])
    means, counts, resid = [], [], []
    for rows in groups.values():
        if len(rows) < FRAME_COMMON_MIN_CRATERS:
            continue
        e = np.array(rows, dtype=float)
        means.append(e.mean(axis=0))
        counts.append(len(e))
        resid.append(e - e.mean(axis=0))
    if not means:
        return {"frames": 0}
    means, counts = np.array(means), np.array(counts, dtype=float)
    sig = _robust_sigma_2d(np.concatenate(resid))
    rms = np.sqrt(np.mean(means**2, axis=0))
    indep = float(np.sqrt(np.mean(sig**2 / counts)))
    return {"frames": int(len(means)), "craters_per_frame_mean": float(counts.mean()),
            "mean_en_m": [float(x) for x in means.mean(axis=0)],
            "rms_en_m": [float(x) for x in rms],
            "independent_sigma_m": indep,
            "residual_sigma_m": sig,
            "excess_sigma_m": [float(math.sqrt(max(float(r) ** 2 - indep**2, 0.0)))
                               for r in rms]}


def _analyse(obs: list[dict]) -> dict:
    """Per source: static offsets fitted, pixel noise pooled, radius errors, bins, bias."""
    out: dict = {}
    if not obs:
        return out
    cid = np.array([o["catalog_id"] for o in obs])
    src = np.array([o["source"] for o in obs])
    r_m = np.array([o["radius_m"] for o in obs])
    gsd = np.array([o["gsd_m"] for o in obs])
    off = np.array([o["offset_en_m"] for o in obs])
    off_px = np.array([o["offset_px"] for o in obs])
    rad = np.array([o["radius_ratio"] for o in obs])
    r_px = np.array([o["radius_px"] for o in obs])
    sun_en = np.array([o["sun_en"] for o in obs])
    pix, sig_px_obs = _pixel_noise(cid, off, gsd, r_px)
    means, crater_rows = {}, {}
    for c in np.unique(cid):
        rows = np.flatnonzero(cid == c)
        means[int(c)] = off[rows].mean(axis=0)
        crater_rows[int(c)] = rows
    out["pixel_noise"] = pix
    out["frame_common"] = _frame_common(obs)
    out["all_offsets_px"] = _q(np.hypot(*off_px.T))
    for s_idx, s_name in enumerate(SOURCES):
        cs = [c for c in means if src[crater_rows[c][0]] == s_idx]
        if not cs:
            continue
        e = np.array([means[c] for c in cs])
        rr = np.array([r_m[crater_rows[c][0]] for c in cs])
        n = np.array([len(crater_rows[c]) for c in cs])
        # pixel noise left in the mean of a crater's n observations, m^2 per axis
        nv = np.array([np.mean((sig_px_obs[crater_rows[c]] * gsd[crater_rows[c]]) ** 2)
                       for c in cs]) / n
        fit = _fit_static(e, rr, nv)
        z = np.sum(e**2, axis=1) / (fit["s0_m"] ** 2 + (fit["k_radius"] * rr) ** 2 + nv)
        calib = {"mean_nis_over_2": float(np.mean(z) / 2.0),
                 "median_nis_over_2": float(np.median(z) / 2.0),
                 "fraction_beyond_95": float(np.mean(z > -2.0 * math.log(0.05))),
                 "fraction_beyond_99_9": float(np.mean(z > CHI2_2_999))}
        rows = np.flatnonzero(src == s_idx)
        bins = []
        for lo, hi in zip(RADIUS_BINS_KM[:-1], RADIUS_BINS_KM[1:], strict=True):
            m = (rr >= lo * 1e3) & (rr < hi * 1e3)
            if m.sum() < 3:
                continue
            radial = np.hypot(*e[m].T)
            rm = float(np.median(rr[m]))
            bins.append({
                "radius_km": [lo, hi], "craters": int(m.sum()), "median_radius_km": rm / 1e3,
                "median_offset_m": float(np.median(radial)),
                "sigma_robust_m": float(np.median(radial) / MEDIAN_RADIAL_2D),
                "sigma_rms_m": float(np.sqrt(np.mean(np.sum(e[m] ** 2, axis=1)) / 2.0)),
                "model_sigma_m": float(math.hypot(fit["s0_m"], fit["k_radius"] * rm)),
                "offset_over_R_median": float(np.median(radial / rr[m])),
            })
        sun_bias = np.einsum("ij,ij->i", off[rows], sun_en[rows])
        out[s_name] = {
            "observations": int(len(rows)),
            "fit": fit,
            "calibration": calib,
            "by_radius": bins,
            "offset_m": _q(np.hypot(*e.T)),
            "offset_over_R": _q(np.hypot(*e.T) / rr),
            "mean_offset_en_m": [float(x) for x in e.mean(axis=0)],
            "sun_bias_m": {"mean": float(sun_bias.mean()),
                           "sem": float(sun_bias.std(ddof=1) / math.sqrt(len(rows)))
                           if len(rows) > 1 else float("nan"),
                           "mean_over_R": float(np.mean(sun_bias / r_m[rows]))},
            "radius_ratio_minus_1": {
                "median": float(np.median(rad[rows])),
                "spread_mad": float(1.4826 * np.median(np.abs(rad[rows]
                                                              - np.median(rad[rows])))),
            },
        }
    return out


# ------------------------------------------------------------------------------ main


def _detectors(names: list[str], weights: str | None, trinary_params: str | None):
    from lunanet.detect import get_detector

    out = {}
    for name in names:
        if name == "lunanet":
            out[name] = get_detector("lunanet", weights=weights, threads=2)
        elif name == "trinary":
            out[name] = get_detector("trinary", params=trinary_params)
        else:
            raise SystemExit(f"unknown detector {name!r}; accepted: lunanet, trinary")
    return out


def run(args: argparse.Namespace) -> dict:
    cam = Camera()
    f = cam.focal_px
    alt_km = (80.0, 120.0)
    if args.world == "wac":
        from lunanet.world import WAC_ALT_KM

        dem_dir = args.dem_dir or os.environ.get("LUNANET_DEM_DIR") or str(_DEFAULT_DEM)
        world = make_world("wac", seed=args.world_seed, dem_dir=dem_dir,
                           map_name=getattr(args, "map", DEFAULT_MAP),
                           track_region=args.wac_region)
        nav_cat = catalog_on_dem(world.catalog, world.dem)
        alt_km = (WAC_ALT_KM, WAC_ALT_KM)
    elif args.world == "real":
        dem_dir = args.dem_dir or os.environ.get("LUNANET_DEM_DIR") or str(_DEFAULT_DEM)
        world = make_world("real", seed=args.world_seed, dem_dir=dem_dir,
                           map_name=getattr(args, "map", DEFAULT_MAP))
        nav_cat = catalog_on_dem(world.catalog, world.dem)
    else:
        world = make_world("synthetic", seed=args.world_seed)
        nav_cat = world.catalog
    if getattr(args, "alt_km", None) is not None:
        alt_km = _alt_range(args.alt_km)
    limits = frame_limits(world, cam, alt_km[1] + 2.0, "train")
    track_km = (args.per_track - 1) * args.spacing * DT_S * GROUND_SPEED_KM_S
    limits["margin_deg"] = (footprint_margin_deg(cam, alt_km[1] + 2.0)
                            + math.degrees(track_km * 1e3 / moon.RADIUS_M))
    # Training frames never touch the WAC test strip (75-105 E) nor the held-out band
    # (150-180 E), in any world (frame_limits sets it for the real and wac worlds only).
    limits["exclude_lon_deg"] = TRAIN_EXCLUDED_LON_DEG
    specs = sample_frame_specs(args.tracks, args.seed, region="train", alt_km_range=alt_km,
                               **limits)
    if args.world == "wac":  # the mosaic's fixed lighting (the frame's sun azimuth)
        from dataclasses import replace

        from lunanet.render.wac import WAC_SUN_AZIMUTH_DEG

        specs = [replace(sp, sun_azimuth_deg=WAC_SUN_AZIMUTH_DEG) for sp in specs]
    frames = _track_frames(specs, args.per_track, args.spacing)
    dets = _detectors(args.detectors, args.weights, args.trinary_params)
    obs: dict[str, list[dict]] = {d: [] for d in dets}
    n_det = {d: 0 for d in dets}
    n_truth_cat = 0
    ms = {"render": [], **{d: [] for d in dets}}
    t_start = time.perf_counter()
    for track, j, pose, sun, sun_dir, rseed in frames:
        t0 = time.perf_counter()
        fr = render_frame(pose, cam, Sun(sun.elevation_deg, sun.azimuth_deg), 1.0, rseed,
                          world=world)
        ms["render"].append((time.perf_counter() - t0) * 1e3)
        tru = fr.truth
        ell = np.asarray(tru.ellipses, float).reshape(-1, 5)
        ids = np.asarray(tru.catalog_id, int).reshape(-1)
        n_truth_cat += int(np.sum(ids >= 0))
        for name, det in dets.items():
            t0 = time.perf_counter()
            kw = {"sun_azimuth_image_rad": fr.sun_azimuth_image_rad} if name == "trinary" else {}
            found = det.detect(fr.image, **kw)
            ms[name].append((time.perf_counter() - t0) * 1e3)
            darr = np.array([e.as_array() for e in found], float).reshape(-1, 5)
            n_det[name] += len(darr)
            di, ti = _associate(darr, ell)
            cat = ids[ti] >= 0
            di, ti = di[cat], ti[cat]
            if len(di) == 0:
                continue
            centers = np.asarray(tru.center_m, float)[ti]
            g_det = _ground_points(cam, pose, darr[di, :2], centers)
            g_tru = _ground_points(cam, pose, ell[ti, :2], centers)
            for a, (i_d, i_t) in enumerate(zip(di, ti, strict=True)):
                c = int(ids[i_t])
                lat, lon = np.radians(nav_cat.lat_deg[c]), np.radians(nav_cat.lon_deg[c])
                east, north, up = moon.enu_frame(lat, lon)
                d = g_det[a] - g_tru[a]
                rng_m = float(np.linalg.norm(centers[a] - pose.position))
                s_h = sun_dir - (sun_dir @ up) * up
                s_h = s_h / max(np.linalg.norm(s_h), 1e-12)
                rt = float(np.sqrt(ell[i_t, 2] * ell[i_t, 3]))
                rd = float(np.sqrt(darr[i_d, 2] * darr[i_d, 3]))
                obs[name].append({
                    "track": int(track), "frame": int(j), "catalog_id": c,
                    "source": int(nav_cat.source[c]),
                    "radius_m": float(nav_cat.radii_m[c]),
                    "gsd_m": rng_m / f,
                    "offset_px": [float(darr[i_d, 0] - ell[i_t, 0]),
                                  float(darr[i_d, 1] - ell[i_t, 1])],
                    "offset_en_m": [float(d @ east), float(d @ north)],
                    "sun_en": [float(s_h @ east), float(s_h @ north)],
                    "radius_px": rt,
                    "radius_ratio": rd / rt - 1.0,
                    # against the catalog radius (what the matcher compares with): in the
                    # synthetic world the true radius is the catalog's x N(1, 0.05)
                    "radius_ratio_catalog": rd / rt * float(tru.radius_m[i_t])
                    / float(nav_cat.radii_m[c]) - 1.0,
                    "sun_img": [math.cos(fr.sun_azimuth_image_rad),
                                math.sin(fr.sun_azimuth_image_rad)],
                    "sun_el_deg": float(sun.elevation_deg),
                })
    elapsed = time.perf_counter() - t_start
    result = {
        "command": "python -m benchmarks.bench_noise_model " + " ".join(args.argv),
        "seed": args.seed, "world_seed": args.world_seed, "tracks": args.tracks,
        "per_track": args.per_track, "spacing_frames": args.spacing, "frames": len(frames),
        "brightness": 1.0,
        "region": f"wac-{args.wac_region}" if args.world == "wac" else "train",
        "alt_km": list(alt_km),
        "frame_centres": [{"lat_deg": s.lat_deg, "lon_deg": s.lon_deg, "alt_km": s.alt_km,
                           "sun_elevation_deg": s.sun_elevation_deg} for s in specs],
        "world": args.world,
        "weights": args.weights, "trinary_params": args.trinary_params,
        "detector_fingerprints": {k: detector_fingerprint(v) for k, v in dets.items()},
        "weights_sha256": (getattr(dets["lunanet"], "_weights_sha256", None)
                           if "lunanet" in dets else None),
        "renderer": renderer_fingerprint(),
        "catalog_craters_in_truth": n_truth_cat,
        "seconds": elapsed,
        "ms_per_frame": {k: float(np.median(v)) for k, v in ms.items() if v},
        **world_info(world),
        "detectors": {},
    }
    for name in dets:
        result["detectors"][name] = _summarise(obs[name], n_det[name])
    if args.observations:
        result["observations"] = obs
    return result


def _summarise(obs: list[dict], n_detections: int) -> dict:
    a = _analyse(obs)
    a["measurement"] = _measurement_model(obs)
    a["detections"] = n_detections
    a["associated_catalog"] = len(obs)
    a["distinct_craters"] = len({o["catalog_id"] for o in obs})
    return a


def reanalyse(result: dict) -> dict:
    """The analysis of a result that kept its observations (``--observations``), redone."""
    if "observations" not in result:
        raise SystemExit("--from-json needs a result written with --observations")
    out = dict(result)
    out["detectors"] = {name: _summarise(obs, result["detectors"][name]["detections"])
                        for name, obs in result["observations"].items()}
    return out


def _print(result: dict) -> None:
    print(f"{result['frames']} frames ({result['tracks']} tracks x {result['per_track']}), "
          f"{result['seconds']:.0f} s; ms/frame {result['ms_per_frame']}")
    hdr = (f"{'detector':8s} {'source':15s} {'craters':>7s} {'obs':>5s} {'s0 m':>7s} "
           f"{'k':>6s} {'clip':>5s} {'med |e| m':>9s} {'|e|/R':>6s} {'sun bias m':>10s} "
           f"{'dr/r':>6s} {'sd dr/r':>7s}")
    print(hdr)
    for name, a in result["detectors"].items():
        for s in SOURCES:
            if s not in a:
                continue
            b = a[s]
            fit = b["fit"]
            print(f"{name:8s} {s:15s} {fit['craters']:7d} {b['observations']:5d} "
                  f"{fit['s0_m']:7.0f} {fit['k_radius']:6.3f} {fit['clipped_fraction']:5.2f} "
                  f"{b['offset_m']['median']:9.0f} {b['offset_over_R']['median']:6.3f} "
                  f"{b['sun_bias_m']['mean']:10.0f} "
                  f"{b['radius_ratio_minus_1']['median']:6.3f} "
                  f"{b['radius_ratio_minus_1']['spread_mad']:7.3f}")
        p = a.get("pixel_noise", {})
        pf = p.get("fit", {})
        print(f"{name:8s} per-frame pixel noise per axis: robust "
              f"{p.get('sigma_px_robust', float('nan')):.2f} px, rms "
              f"{p.get('sigma_px_per_axis_rms', float('nan')):.2f} px (dof {p.get('dof', 0)}); "
              f"fit sqrt(p0^2 + (q r)^2): p0 {pf.get('p0_px', float('nan')):.2f} px, q "
              f"{pf.get('q_radius', float('nan')):.4f}; by radius robust "
              + ", ".join(f"{q['r_px'][0]}-{q['r_px'][1] or ''} px: {q['sigma_px_robust']:.2f}"
                          for q in p.get("by_radius_px", [])))
    for name, a in result["detectors"].items():
        fc = a.get("frame_common") or {}
        if fc.get("frames"):
            print(f"{name:8s} frame-common ground offset ({fc['frames']} frames, "
                  f"{fc['craters_per_frame_mean']:.1f} craters): mean E/N "
                  f"{fc['mean_en_m'][0]:.0f}/{fc['mean_en_m'][1]:.0f} m, rms "
                  f"{fc['rms_en_m'][0]:.0f}/{fc['rms_en_m'][1]:.0f} m, independent errors "
                  f"alone {fc['independent_sigma_m']:.0f} m: excess "
                  f"{fc['excess_sigma_m'][0]:.0f}/{fc['excess_sigma_m'][1]:.0f} m")
    print("\ncalibration of the fitted model on its craters (2-D NIS = |e|^2 / sigma^2; a "
          "Gaussian: mean/2 = 1, median/2 = 0.69, 5 % beyond the 95 % quantile, 0.1 % beyond "
          "99.9 %)")
    for name, a in result["detectors"].items():
        for s in SOURCES:
            if s in a:
                c = a[s]["calibration"]
                print(f"{name:8s} {s:15s} mean/2 {c['mean_nis_over_2']:5.2f}  median/2 "
                      f"{c['median_nis_over_2']:5.2f}  beyond 95 % {c['fraction_beyond_95']:5.3f}"
                      f"  beyond 99.9 % {c['fraction_beyond_99_9']:5.3f}")
    print("\nby radius (static offset sigma: robust | rms | model), m")
    for name, a in result["detectors"].items():
        for s in SOURCES:
            for b in a.get(s, {}).get("by_radius", []):
                print(f"{name:8s} {s:15s} R {b['radius_km'][0]:5.1f}-{b['radius_km'][1]:5.1f} km "
                      f"n {b['craters']:4d}: {b['sigma_robust_m']:6.0f} | {b['sigma_rms_m']:6.0f} "
                      f"| {b['model_sigma_m']:6.0f}   median |e|/R {b['offset_over_R_median']:.3f}")
    print("\n# fitted model, for a scenario TOML")
    for name, a in result["detectors"].items():
        print(f"# {name}")
        print("[filter.catalog_error]")
        for s in SOURCES:
            if s in a:
                fit = a[s]["fit"]
                print(f"{s} = {{ s0_m = {fit['s0_m']:.0f}, k_radius = {fit['k_radius']:.4f} }}")
        print(f"# per-frame centre noise: {a['pixel_noise']['sigma_px_robust']:.2f} px per axis "
              "(robust)")


def package_entries(result: dict, result_path: Path | None = None) -> dict:
    """The measured-noise entries of ``result`` for the package file, by detector.

    Each entry: ``pixel_sigma_px`` (per-frame centre noise: the RMS, tails included, of the
    craters up to 20 px radius; ``pixel_sigma_px_robust`` the robust core,
    ``pixel_sigma_px_rms`` the RMS of all, ``pixel_sigma_by_radius_px`` by radius bin),
    ``landmark`` (per source ``{s0_m, k_radius}``: the static per-crater
    offset fit, ``landmark_core``, scaled by ``landmark_scale`` to the second moment of all the
    craters, outliers included), ``diameter_sigma_frac``
    (detected over catalog radius, root sum square of bias and spread), ``radius_bias_frac``,
    ``radius_sigma_frac`` (per frame), ``sun_bias_over_r``, ``tails``, ``frame_common`` (the
    frame-common part of the ground offsets, :func:`_frame_common`; informational) and
    ``provenance``
    (command, frames, seed, world seed, weights SHA-256, detector fingerprint, renderer, date).
    """
    import datetime

    out = {}
    for name, a in result["detectors"].items():
        m = a.get("measurement") or {}
        present = [src for src in SOURCES if src in a]
        if not m or not present:
            continue
        rvc = m.get("radius_vs_catalog") or {}
        # The clipped ML fit describes the core; the offsets are heavier-tailed, and a Kalman
        # filter is consistent with the second moment of what it is fed: the landmark figures
        # are the fit scaled so that the mean 2-D NIS of all the craters is 2.
        scale = {src: math.sqrt(max(1.0, float(a[src]["calibration"]["mean_nis_over_2"])))
                 for src in present}
        # The filter's per-frame figure: the RMS (tails included) of craters under
        # PIXEL_RMS_MAX_R_PX: the robust core (pixel_sigma_px_robust) left the filter
        # overconfident in velocity (mean NEES 8.8 over 4 LunaNet trajectories against 6.3
        # with the RMS; runs/issue15); the few larger craters, noisier still, meet the gate.
        bins = [b for b in a.get("pixel_noise", {}).get("by_radius_px", [])
                if b["r_px"][1] is not None and b["r_px"][1] <= PIXEL_RMS_MAX_R_PX]
        n_b = sum(b["n"] for b in bins)
        rms_small = (math.sqrt(sum(b["n"] * b["sigma_px_rms"] ** 2 for b in bins) / n_b)
                     if n_b else float(m["pixel_sigma_px_rms"]))
        out[name] = {
            "pixel_sigma_px": round(rms_small, 4),
            "pixel_sigma_px_robust": round(float(m["pixel_sigma_px"]), 4),
            "pixel_sigma_px_rms": m.get("pixel_sigma_px_rms"),
            "pixel_sigma_by_radius_px": [
                {"r_px": b["r_px"], "n": b["n"], "rms": b["sigma_px_rms"],
                 "robust": b["sigma_px_robust"]}
                for b in a.get("pixel_noise", {}).get("by_radius_px", [])],
            "landmark": {src: {"s0_m": round(float(a[src]["fit"]["s0_m"]) * scale[src], 1),
                               "k_radius": round(float(a[src]["fit"]["k_radius"]) * scale[src],
                                                 4)}
                         for src in present},
            "landmark_core": {src: {"s0_m": round(float(a[src]["fit"]["s0_m"]), 1),
                                    "k_radius": round(float(a[src]["fit"]["k_radius"]), 4),
                                    "clipped_fraction": a[src]["fit"]["clipped_fraction"]}
                              for src in present},
            "landmark_scale": {src: round(scale[src], 3) for src in present},
            "diameter_sigma_frac": round(float(rvc["sigma_frac"]), 4) if rvc else None,
            "radius_bias_frac": round(float(m["radius"]["bias_frac"]), 4),
            "radius_sigma_frac": m["radius"]["sigma_frac"],
            "sun_bias_over_r": (m.get("sun_bias") or {}).get("along_over_r"),
            "sun_bias_over_r_sem": (m.get("sun_bias") or {}).get("along_over_r_sem"),
            "static_sigma_px": m["static_px"]["sigma_px_robust"],
            "tails": {k: v for k, v in m["tails"].items() if k != "gaussian"},
            "frame_common": a.get("frame_common"),
            "provenance": {
                "command": result["command"],
                "result": None if result_path is None else str(result_path),
                "world": result.get("world", "real"),
                "map": (result.get("map") or {}).get("source", DEFAULT_MAP),
                "frames": result["frames"], "tracks": result["tracks"],
                "per_track": result["per_track"], "spacing_frames": result["spacing_frames"],
                "seed": result["seed"], "world_seed": result["world_seed"],
                "region": result["region"], "brightness": result["brightness"],
                "observations": m["observations"],
                "weights_sha256": result.get("weights_sha256") if name == "lunanet" else None,
                "trinary_params": result.get("trinary_params") if name == "trinary" else None,
                "detector_fingerprint": (result.get("detector_fingerprints") or {}).get(name),
                "renderer": result.get("renderer"),
                "date": datetime.date.today().isoformat(),
            },
        }
    return out


def write_package_data(path: Path, result: dict, result_path: Path | None) -> None:
    """Merge the entries of ``result`` into the package JSON at ``path`` (by detector and
    world; other entries kept)."""
    from lunanet.files import atomic_write_text

    table = json.loads(path.read_text()) if path.is_file() else {}
    table.setdefault("format", "lunanet-measured-noise/1")
    table.setdefault("about", "Measured measurement models of the shipped detectors, per "
                     "world: written by python -m benchmarks.bench_noise_model --package-data; "
                     "read by lunanet.detect.registry.measured_noise.")
    dets = table.setdefault("detectors", {})
    world = result.get("world", "real")
    for name, entry in package_entries(result, result_path).items():
        base = dets.setdefault(name, {}).get(world)
        if entry["provenance"]["map"] == DEFAULT_MAP or base is None:
            dets[name][world] = entry
            continue
        # A run on another map (LU1319381) adds that map's landmark figures to the entry
        # measured on the default map; the per-frame figures stay the default map's.
        for src in entry["landmark"]:
            if src in _SOURCE_OF_MAP.get(entry["provenance"]["map"], ()):
                for key in ("landmark", "landmark_core", "landmark_scale"):
                    base.setdefault(key, {})[src] = entry[key][src]
                base.setdefault("landmark_provenance", {})[src] = entry["provenance"]
    atomic_write_text(path, json.dumps(_clean(table), indent=1, sort_keys=True) + "\n")


_SOURCE_OF_MAP = {"lu1319381": ("lu1319381",), "auto": ("lu1319381",)}
"""The landmark sources a run on a map other than the default contributes to the package."""


def _clean(value):
    """JSON-safe copy: non-finite floats become None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _relative(path: Path) -> Path:
    try:
        return path.resolve().relative_to(_ROOT)
    except ValueError:
        return path


def main(argv: list[str] | None = None) -> int:
    import sys

    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracks", type=int, default=80)
    ap.add_argument("--per-track", type=int, default=5)
    ap.add_argument("--spacing", type=int, default=10, help="frames (2.5 s) between track frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world-seed", type=int, default=0)
    ap.add_argument("--detectors", default="lunanet,trinary")
    ap.add_argument("--weights", default=None, help="LunaNet weights (default: shipped)")
    ap.add_argument("--trinary-params", default=None, help="trinary parameter set name")
    ap.add_argument("--dem-dir", default=None)
    ap.add_argument("--alt-km", default=None, help="frame altitude range LO,HI km (default "
                    "80,120, the wac world 350; e.g. 20,26 for the descent of issue 27)")
    ap.add_argument("--world", choices=("real", "synthetic", "wac"), default="real")
    ap.add_argument("--wac-region", choices=("train", "val"), default="train", help="wac "
                    "world: the WAC region the tracks start in (never the test strip)")
    ap.add_argument("--map", choices=MAP_NAMES, default=DEFAULT_MAP, help="crater map of the "
                    "real world (truth and navigation catalog); a run on lu1319381 adds its "
                    "landmark figures to the package entry measured on head-povilaitis")
    ap.add_argument("--package-data", type=Path, default=None, help="also write the fitted "
                    "measurement models into this package JSON (e.g. "
                    "src/lunanet/detect/weights/measured_noise.json), keyed by detector and "
                    "world, with their provenance")
    ap.add_argument("--observations", action="store_true", help="keep every observation in "
                    "the JSON")
    ap.add_argument("--from-json", type=Path, default=None, help="redo the analysis of a "
                    "result written with --observations (no rendering)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    args.argv = list(argv)
    args.detectors = [d.strip() for d in args.detectors.split(",") if d.strip()]
    if args.tracks < 1 or args.per_track < 1 or args.spacing < 1:
        raise SystemExit("--tracks, --per-track and --spacing must be >= 1")
    if args.from_json is not None and args.package_data is not None:
        # package the figures of an earlier result as they are (no reanalysis, no output)
        write_package_data(args.package_data, json.loads(args.from_json.read_text()),
                           _relative(args.from_json))
        print(f"wrote {args.package_data}")
        return 0
    if args.from_json is not None:
        result = reanalyse(json.loads(args.from_json.read_text()))
        result["command"] += " | reanalysed: python -m benchmarks.bench_noise_model " + " ".join(
            args.argv)
    else:
        result = run(args)
    if not args.observations:
        result.pop("observations", None)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_clean(result), indent=1, allow_nan=False))
    _print(result)
    print(f"\nwrote {args.out}")
    if args.package_data is not None:
        write_package_data(args.package_data, result, _relative(args.out))
        print(f"wrote {args.package_data}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
