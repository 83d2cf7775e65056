"""Why LunaNet misses the craters it misses: the network drew no rim, or post-processing lost it.

    LUNANET_DEM_DIR=../shared/data/real/gld100_dem python -m benchmarks.miss_analysis \
        --real-dir ../shared/data/real --json benchmarks/results/miss_analysis.json

On the validation sets of :mod:`benchmarks.choose_scales` (WAC validation region tiled every
64 px, training-region frames of the real-terrain and synthetic worlds; nothing of the test
strip, the NAC test images or the held-out longitudes), single scale. For every crater that
recall counts, the **rim response** is the fraction of its true rim that the network marks:
the rim is sampled at ``N_ANGLES`` angles, each sample takes the largest probability over
radii 0.85-1.15 of the true one (the catalog's rim and the drawn band are not the same to a
pixel), and the response is the share of angles above the detector's threshold. A missed
crater with a response of at least ``DRAWN`` had its rim drawn (post-processing lost it); one
below ``FAINT`` had almost nothing drawn (the network did not see it). Per radius bin.
What the figures say goes into the detector issue's notes: which of the two stages to work on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lunanet.detect.lunanet import LunaNetDetector
from lunanet.detect.metrics import ellipse_array, match_detections
from lunanet.detect.postprocess import probability_to_ellipses
from lunanet.errors import ConfigError
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "miss_analysis.json"
N_ANGLES = 96
RADIAL_BAND = np.linspace(0.85, 1.15, 7)
DRAWN, FAINT = 0.7, 0.3
BINS_PX = (4.0, 6.0, 9.0, 14.0, 25.0, np.inf)


def rim_response(prob: np.ndarray, ellipses: np.ndarray, threshold: float) -> np.ndarray:
    """Share of each ellipse's rim (``(N, 5)`` x, y, a, b, theta in px) marked above threshold.

    Samples outside the map count as unmarked.
    """
    e = ellipse_array(ellipses)
    if not len(e):
        return np.empty(0)
    h, w = prob.shape
    t = np.linspace(0.0, 2.0 * np.pi, N_ANGLES, endpoint=False)
    x0, y0, a, b, th = (e[:, k, None, None] for k in range(5))
    f = RADIAL_BAND[None, :, None]
    u, v = f * a * np.cos(t), f * b * np.sin(t)
    xs = np.rint(x0 + u * np.cos(th) - v * np.sin(th)).astype(int)
    ys = np.rint(y0 + u * np.sin(th) + v * np.cos(th)).astype(int)
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    vals = np.where(inside, prob[np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)], 0.0)
    return np.mean(vals.max(axis=1) > threshold, axis=1)


def analyse(det: LunaNetDetector, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
            ) -> dict:
    """Found / missed-but-drawn / missed-partly / missed-unseen counts per radius bin."""
    radius, found, resp = [], [], []
    for img, truth, cid in frames:
        prob = det.probability(img)
        m = match_detections(probability_to_ellipses(prob, det.postprocess), truth, cid,
                             prob.shape)
        idx = np.flatnonzero(m.eligible)
        t = ellipse_array(truth)[idx]
        radius.append(np.sqrt(t[:, 2] * t[:, 3]))
        found.append(np.isin(idx, m.truth_index))
        resp.append(rim_response(prob, t, det.threshold))
    r, ok, q = (np.concatenate(v) if v else np.empty(0) for v in (radius, found, resp))
    ok = ok.astype(bool)
    rows = []
    for lo, hi in zip(BINS_PX[:-1], BINS_PX[1:], strict=True):
        s = (r >= lo) & (r < hi)
        miss = s & ~ok
        rows.append({"r_min_px": lo, "r_max_px": None if np.isinf(hi) else hi,
                     "n_eligible": int(s.sum()), "found": int((s & ok).sum()),
                     "missed_drawn": int((miss & (q >= DRAWN)).sum()),
                     "missed_partly": int((miss & (q >= FAINT) & (q < DRAWN)).sum()),
                     "missed_unseen": int((miss & (q < FAINT)).sum()),
                     "response_found_mean": float(q[s & ok].mean()) if (s & ok).any() else None,
                     "response_missed_mean": float(q[miss].mean()) if miss.any() else None})
    return {"n_eligible": int(len(r)), "found": int(ok.sum()),
            "missed_drawn": sum(x["missed_drawn"] for x in rows),
            "missed_partly": sum(x["missed_partly"] for x in rows),
            "missed_unseen": sum(x["missed_unseen"] for x in rows), "by_radius_px": rows}


def main(argv: list[str] | None = None) -> None:
    from benchmarks.choose_scales import _frames

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--weights", default=None, help="weights file (default: the package's)")
    ap.add_argument("--wac-stride", type=int, default=64)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    if a.weights is not None and not Path(a.weights).is_file():
        raise ConfigError(f"--weights: no weights file at {a.weights}")
    det = LunaNetDetector(a.weights) if a.weights else LunaNetDetector()
    sets = {name: analyse(det, frames) for name, frames in _frames(a).items()}
    print(f"weights {det.weights_path.name}, threshold {det.threshold}; rim response = share of "
          f"the true rim above it; drawn >= {DRAWN}, unseen < {FAINT}")
    print(f"{'set':28s} {'r px':>8s} {'n':>5s} {'found':>6s} {'drawn':>6s} {'partly':>6s} "
          f"{'unseen':>6s}")
    for name, res in sets.items():
        for x in res["by_radius_px"]:
            hi = "" if x["r_max_px"] is None else f"{x['r_max_px']:g}"
            print(f"{name:28s} {x['r_min_px']:g}-{hi:<4s} {x['n_eligible']:5d} {x['found']:6d} "
                  f"{x['missed_drawn']:6d} {x['missed_partly']:6d} {x['missed_unseen']:6d}")
    atomic_write_text(a.json, json.dumps(
        {"weights": str(det.weights_path), "threshold": det.threshold, "drawn": DRAWN,
         "faint": FAINT, "sets": sets}, indent=1, allow_nan=False))


if __name__ == "__main__":
    from benchmarks import run_main

    run_main(main)
