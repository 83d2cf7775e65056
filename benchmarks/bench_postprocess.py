"""LunaNet post-processing variants on the same probability maps (a study, not a test).

Renders ``--frames`` frames of the **training region** (``region="train"``: the post-processing
is tuned there, never on the held-out test places), runs the network once per frame, and scores
each post-processing variant on those maps against the truth (matching and recall rules of
:mod:`lunanet.detect.metrics`): the paper's pipeline alone (``paper``), the shipped default
(``default``), the default without each added pass, with the optional dilated-floor pass, and
any ``--set`` variant. It also reports, for the default, the recall of catalog craters split by
how much of their true rim the network covered (rim points within 1 px of a pixel above the
threshold): what the post-processing loses versus what the network never drew.

Writes ``benchmarks/results/bench_postprocess.json`` (or ``--json``).

    python -m benchmarks.bench_postprocess --frames 60 --seed 12 \
        --json benchmarks/results/bench_postprocess_s12.json
"""

from __future__ import annotations

import argparse
import ast
import json
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from lunanet.bench import summarize
from lunanet.detect.evaluate import generate_frames
from lunanet.detect.lunanet import LunaNetDetector
from lunanet.detect.metrics import aggregate_matches, match_detections, recall_by_radius
from lunanet.detect.postprocess import PostprocessConfig, probability_to_ellipses
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_postprocess.json"


def variants(base: PostprocessConfig) -> dict[str, PostprocessConfig]:
    return {
        "paper": replace(base, hole_fit=False),
        "default": base,
        "no_extra_thresholds": replace(base, hole_extra_thresholds=()),
        "no_arcs": replace(base, arc_fit=False),
        "plus_dilated_floors": replace(base, hole_close_px=(3,)),
    }


def rim_coverage(prob: np.ndarray, ellipses: np.ndarray, threshold: float) -> np.ndarray:
    """Fraction of 72 points on each true rim within 1 px of a pixel above ``threshold``."""
    near = cv2.dilate((prob > threshold).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    s = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
    out = np.empty(len(ellipses))
    h, w = prob.shape
    for i, (x, y, a, b, t) in enumerate(ellipses):
        px = x + a * np.cos(s) * np.cos(t) - b * np.sin(s) * np.sin(t)
        py = y + a * np.cos(s) * np.sin(t) + b * np.sin(s) * np.cos(t)
        ix = np.clip(np.round(px).astype(int), 0, w - 1)
        iy = np.clip(np.round(py).astype(int), 0, h - 1)
        out[i] = near[iy, ix].mean()
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--weights", default=None, help="LunaNet weights (default: shipped)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="score one more variant: the default with these PostprocessConfig "
                         "fields changed (repeatable), e.g. --set max_residual_px=1.0 "
                         "--set hole_extra_thresholds='(0.9,)'")
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    changes = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or key not in PostprocessConfig.__dataclass_fields__:
            ap.error(f"--set takes FIELD=VALUE with a PostprocessConfig field; got {item!r}")
        try:
            changes[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            ap.error(f"--set {key}: {value!r} is not a Python literal (number, tuple, bool)")

    det = LunaNetDetector(args.weights)
    frames = generate_frames(args.frames, args.seed, 1.0, region="train")
    probs = [det.probability(f.image) for f in frames]
    res: dict = {"frames": args.frames, "seed": args.seed, "region": "train",
                 "threshold": det.threshold, "variants": {}}
    rows = []
    todo = variants(det.postprocess)
    if changes:
        todo["custom"] = replace(det.postprocess, **changes)
        res["custom"] = changes
    for name, cfg in todo.items():
        matches, ms = [], []
        for f, p in zip(frames, probs, strict=True):
            t0 = time.perf_counter()
            found = probability_to_ellipses(p, cfg)
            ms.append((time.perf_counter() - t0) * 1e3)
            matches.append(match_detections(found, f.truth.ellipses, f.truth.catalog_id,
                                            f.image.shape[:2]))
        s = aggregate_matches(matches)
        ms_median = summarize(ms)["median_ms"]
        entry = {**s.to_dict(), "ms_median": ms_median,
                 "recall_by_radius_px": recall_by_radius(matches)}
        if name == "default":
            cov, hit = [], []
            for f, p, m in zip(frames, probs, matches, strict=True):
                el = np.flatnonzero(m.eligible)
                cov.append(rim_coverage(p, f.truth.ellipses[el], cfg.threshold))
                hit.append(np.isin(el, m.truth_index))
            c, h = np.concatenate(cov), np.concatenate(hit)
            entry["recall_by_rim_coverage"] = [
                {"coverage_min": lo, "coverage_max": hi, "n_eligible": int(sel.sum()),
                 "recall": float(h[sel].mean()) if sel.any() else None}
                for lo, hi in ((0.0, 0.5), (0.5, 0.9), (0.9, 1.01))
                for sel in [(c >= lo) & (c < hi)]
            ]
        res["variants"][name] = entry
        rows.append((name, s.precision, s.recall, s.f1, s.center_error_px, ms_median))
    print(f"{'variant':20s} {'P':>6s} {'R':>6s} {'F1':>6s} {'c_err':>6s} {'ms':>6s}")
    for name, p, r, f1, ce, t in rows:
        print(f"{name:20s} {p:6.3f} {r:6.3f} {f1:6.3f} {ce:6.2f} {t:6.1f}")
    for b in res["variants"]["default"]["recall_by_rim_coverage"]:
        print(f"rim covered {b['coverage_min']:.1f}-{min(b['coverage_max'], 1):.1f}: "
              f"{b['n_eligible']} craters, recall {b['recall']}")
    atomic_write_text(args.json, json.dumps(res, indent=2))
    print(f"written {args.json}")
    return res


if __name__ == "__main__":
    main()
