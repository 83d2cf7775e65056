"""The documented parameter search behind :class:`~lunanet.detect.trinary.TrinaryParams`.

Protocol (LunaNet's: tune once at standard brightness, test at ±30 % with the same settings):

* frames: ``n_frames`` (default 40) fresh training frames, ``region="train"`` (centres at least
  10 deg of longitude outside the held-out band, see :mod:`lunanet.detect.evaluate`), seed
  :data:`TUNE_SEED`, brightness 1.0, sun azimuth given to the detector (as in evaluation);
* objective: micro-averaged F1 of :mod:`lunanet.detect.metrics` (ties: higher precision),
  among configurations whose median CPU time per frame is within :data:`CPU_BUDGET_MS` (the
  speed requirement is part of the design);
* search: a full grid over what the thresholding and edge steps turn on (trinary threshold
  ``k``, smoothing, global or local statistics, Canny thresholds), :data:`STAGE1`; then, at
  the best of those, a grid over pairing distance and the acceptance tests (half-disc
  contrast, rim support, coverage, and coverage of each half), :data:`STAGE2`; 216
  configurations in all, run one at a
  time (the machine is shared). Everything not searched keeps its :class:`TrinaryParams`
  default.

Run it with ``lunanet tune-trinary --json PATH``; the table of every configuration and its
scores is written there, and the winner is what :class:`TrinaryParams` has as defaults.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from lunanet.detect.evaluate import evaluate_detector, generate_frames
from lunanet.detect.trinary import TrinaryEdgeDetector, TrinaryParams
from lunanet.protocol import renderer_fingerprint

__all__ = [
    "CPU_BUDGET_MS",
    "STAGE1",
    "STAGE2",
    "TUNE_SEED",
    "WAC_STAGE1",
    "WAC_TUNE_FRAMES",
    "run_grid",
    "tune",
    "tune_wac",
]

TUNE_SEED = 20240501
"""Seed of the tuning frames (region "train")."""

CPU_BUDGET_MS = 15.0
"""Largest median CPU time per frame a chosen configuration may take, ms. The requirement is a
median of at most 30 ms *wall* time per 256x256 frame on the shared 2-core machine, where the
wall time runs up to twice the CPU time while other jobs run: in a first run of this search one
3-window configuration measured 17-20 ms CPU and 25-31 ms wall in three repeats, so the budget
keeps a factor 2 of headroom."""


STAGE1: dict[str, list[Any]] = {
    "k": [1.2, 1.5, 1.8, 2.2],  # k_shadow = k_lit = k
    "smooth_sigma_px": [0.5, 0.7, 1.0],
    # one segmentation per window; 0: global statistics (the papers' choice)
    "local_windows_px": [(0,), (41,), (41, 0), (25, 81, 0)],
    "canny": [(25.0, 75.0), (40.0, 100.0), (60.0, 140.0)],  # (low, high) Sobel magnitudes
}
"""Stage 1, the thresholds, smoothing and edges: 4 x 3 x 4 x 3 = 144 configurations."""

STAGE2: dict[str, list[Any]] = {
    "pair_max_dist": [1.5, 2.0],
    "min_half_contrast": [0.5, 1.0, 1.5],
    "min_support": [0.25, 0.4],
    "min_coverage": [0.3, 0.45],
    "min_half_coverage": [0.0, 0.35, 0.5],
}
"""Stage 2, pairing and acceptance, at the stage-1 winner: 2 x 3 x 2 x 2 x 3 = 72
configurations."""


def _to_params(cfg: dict[str, Any], base: dict[str, Any] | None = None) -> dict[str, Any]:
    out = dict(base or {})
    for key, val in cfg.items():
        if key == "k":
            out["k_shadow"] = out["k_lit"] = float(val)
        elif key == "local_windows_px":
            out[key] = tuple(int(v) for v in val)
        elif key == "canny":
            out["canny_low"], out["canny_high"] = (float(v) for v in val)
        else:
            out[key] = val
    return out


def run_grid(
    frames: Sequence[Any],
    grid: dict[str, list[Any]],
    *,
    base: dict[str, Any] | None = None,
    stage: int = 1,
    progress: bool = False,
    evaluate: Any = None,
) -> list[dict[str, Any]]:
    """Score every configuration of ``grid`` (merged into ``base``) on ``frames``.

    ``evaluate(detector, frames)`` scores one configuration (default: the simulated frames'
    :func:`~lunanet.detect.evaluate.evaluate_detector` with the sun given); it returns an
    object with ``score``, ``ms_per_frame`` and ``cpu_ms_per_frame``.

    Returns one row per configuration: ``stage``, ``params`` (full parameter dict) and the
    scores ``precision``, ``recall``, ``f1``, ``n_detections``, ``ms_per_frame``.
    """
    keys = list(grid)
    combos = list(itertools.product(*(grid[k] for k in keys)))
    if progress:
        from tqdm import tqdm

        combos = tqdm(combos, desc=f"stage {stage}", unit="config", leave=False)
    rows = []
    for values in combos:
        params = _to_params(dict(zip(keys, values, strict=True)), base)
        det = TrinaryEdgeDetector(TrinaryParams(**params))
        ev = (evaluate_detector(det, frames, give_sun=True) if evaluate is None
              else evaluate(det, frames))
        s = ev.score
        rows.append(
            {
                "stage": stage,
                "params": det.params.model_dump(),
                "precision": _finite_or_none(s.precision),
                "recall": _finite_or_none(s.recall),
                "f1": _finite_or_none(s.f1),
                "n_detections": s.n_detections,
                "ms_per_frame": float(np.median(ev.ms_per_frame)),
                "cpu_ms_per_frame": float(np.median(ev.cpu_ms_per_frame)),
            }
        )
    return rows


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _best(rows: list[dict[str, Any]], max_cpu_ms: float | None = None) -> dict[str, Any]:
    """Highest F1 (ties: precision) among rows within the CPU-time budget (all if none is)."""
    def key(r):
        f1 = r["f1"] if r["f1"] is not None else -1.0
        p = r["precision"] if r["precision"] is not None else -1.0
        return (round(f1, 6), p)

    ok = [r for r in rows if max_cpu_ms is None or r["cpu_ms_per_frame"] <= max_cpu_ms]
    return max(ok or rows, key=key)


def tune(
    n_frames: int = 40,
    seed: int = TUNE_SEED,
    *,
    brightness: float = 1.0,
    stage1: dict[str, list[Any]] | None = None,
    stage2: dict[str, list[Any]] | None = None,
    max_cpu_ms: float | None = CPU_BUDGET_MS,
    progress: bool = False,
) -> dict[str, Any]:
    """Render the tuning frames and run both stages; returns the JSON-ready search record.

    Keys: ``frames``, ``seed``, ``brightness``, ``region``, ``stage1_grid``, ``stage2_grid``,
    ``rows`` (every configuration), ``best`` (the winning row), ``best_params``,
    ``defaults`` (the current :class:`TrinaryParams` defaults and their scores), ``seconds``.
    """
    t0 = time.perf_counter()
    renderer = renderer_fingerprint()
    g1 = STAGE1 if stage1 is None else stage1
    g2 = STAGE2 if stage2 is None else stage2
    frames = generate_frames(n_frames, seed, brightness, region="train", progress=progress)
    return {
        "frames": int(n_frames),
        "seed": int(seed),
        "brightness": float(brightness),
        "region": "train",
        "renderer": renderer,
        **_two_stages(frames, g1, g2, max_cpu_ms, progress=progress),
        "seconds": time.perf_counter() - t0,
    }


def _two_stages(frames: Sequence[Any], g1: dict[str, list[Any]], g2: dict[str, list[Any]],
                max_cpu_ms: float | None, *, progress: bool, evaluate: Any = None
                ) -> dict[str, Any]:
    """Stage 1 over ``g1``, stage 2 over ``g2`` around stage 1's best, and the defaults'
    scores: the search-record keys ``stage1_grid`` ... ``defaults`` (see :func:`tune`)."""
    rows = run_grid(frames, g1, stage=1, progress=progress, evaluate=evaluate)
    best1 = _best(rows, max_cpu_ms)
    rows2 = (run_grid(frames, g2, base=best1["params"], stage=2, progress=progress,
                      evaluate=evaluate) if g2 else [])
    best = _best(rows + rows2, max_cpu_ms)
    defaults = run_grid(frames, {}, base=TrinaryParams().model_dump(), stage=0,
                        evaluate=evaluate)[0]
    return {
        "stage1_grid": {k: [list(v) if isinstance(v, tuple) else v for v in vs]
                        for k, vs in g1.items()},
        "stage2_grid": {k: [list(v) if isinstance(v, tuple) else v for v in vs]
                        for k, vs in g2.items()},
        "n_configurations": len(rows) + len(rows2),
        "max_cpu_ms_per_frame": max_cpu_ms,
        "rows": rows + rows2,
        "best": best,
        "best_params": best["params"],
        "defaults": defaults,
    }


# -- re-tune on real imagery: LROC WAC training-region tiles -------------------------------------

WAC_STAGE1: dict[str, list[Any]] = {
    "k": [1.0, 1.2, 1.5, 1.8],
    "smooth_sigma_px": [0.5, 0.7, 1.0],
    "local_windows_px": [(0,), (41,), (41, 0), (25, 81, 0)],
    "canny": [(10.0, 30.0), (15.0, 45.0), (25.0, 75.0), (40.0, 100.0)],
}
"""Stage 1 on WAC tiles: :data:`STAGE1` with a lower trinary threshold and two lower Canny
pairs (the WAC tiles have about half the contrast of the rendered frames: median grey-level
std 16.8 on the 48 tuning tiles against 29.9 on 12 rendered training frames), the highest pair
dropped: 4 x 3 x 4 x 4 = 192 configurations."""

WAC_TUNE_FRAMES = 48
"""Tuning tiles drawn in the WAC training region."""


def _evaluate_real(det: Any, frames: Sequence[Any]) -> Any:
    from lunanet.detect.evaluate_real import evaluate_frames

    return evaluate_frames(det, frames, brightness=1.0)


def tune_wac(
    n_frames: int = WAC_TUNE_FRAMES,
    seed: int = TUNE_SEED,
    *,
    catalog: Any = None,
    real_dir: Any = None,
    stage1: dict[str, list[Any]] | None = None,
    stage2: dict[str, list[Any]] | None = None,
    max_cpu_ms: float | None = CPU_BUDGET_MS,
    progress: bool = False,
) -> dict[str, Any]:
    """The same two-stage search on real imagery: WAC training-region tiles, brightness 1.0.

    Frames: ``n_frames`` orthographic 256x256 tiles at the native 1,895 m/px, centres drawn by
    :func:`lunanet.render.imagery.sample_wac_centres` in the **train** region (50 W - 80 E;
    no tile overlaps 75-105 E or 150-180 E), seed ``seed``; catalog rims as truth; the sun
    direction is not given (the detector estimates it, as on every real image). Objective,
    CPU budget and stage 2 as :func:`tune`; stage 1 is :data:`WAC_STAGE1`. Nothing here
    reads the validation or test regions.

    Returns the JSON-ready search record (keys as :func:`tune`, ``region`` = ``"wac-train"``,
    plus ``centres``: the tiles' ``(lat, lon)``).
    """
    from lunanet.render.imagery import WAC_GSD_M, sample_wac_centres, wac_frame

    if catalog is None:
        from lunanet.catalog import load_catalog

        catalog = load_catalog()
    t0 = time.perf_counter()
    g1 = WAC_STAGE1 if stage1 is None else stage1
    g2 = STAGE2 if stage2 is None else stage2
    centres = sample_wac_centres("train", int(n_frames), int(seed),
                                 gsd_range_m=(WAC_GSD_M, WAC_GSD_M))
    frames = [wac_frame("train", lat, lon, catalog=catalog, gsd_m=gsd, real_dir=real_dir)
              for lat, lon, gsd in centres]
    return {
        "frames": int(n_frames),
        "seed": int(seed),
        "brightness": 1.0,
        "region": "wac-train",
        "gsd_m": WAC_GSD_M,
        "centres": [[float(a), float(b)] for a, b, _ in centres],
        **_two_stages(frames, g1, g2, max_cpu_ms, progress=progress, evaluate=_evaluate_real),
        "seconds": time.perf_counter() - t0,
    }
