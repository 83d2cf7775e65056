"""Test-time flip averaging for LunaNet: does averaging the rim maps of flipped images help?

    python -m benchmarks.flip_averaging --real-dir ../shared/data/real \
        --json benchmarks/results/flip_averaging.json

On the WAC validation region tiled every 64 px (validation data only), single scale: the
probability map is the mean of the network's maps of the image and of its flips
(``LunaNetDetector(flips=N)``: 1, 2, 4 or 8 of the dihedral group), then post-processed at
several thresholds and scored as in the evaluations. It costs one network pass per flip.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from lunanet.detect.lunanet import FLIP_COUNTS, LunaNetDetector
from lunanet.detect.metrics import aggregate_matches, match_detections
from lunanet.detect.postprocess import probability_to_ellipses
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "flip_averaging.json"
THRESHOLDS = (0.4, 0.5, 0.6, 0.7, 0.8)


def main(argv: list[str] | None = None) -> None:
    from lunanet.catalog import load_catalog
    from lunanet.detect.evaluate_real import load_image_set

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--wac-stride", type=int, default=64)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    det = LunaNetDetector()
    frames, _ = load_image_set("wac-val", real_dir=a.real_dir, catalog=load_catalog(),
                               stride_px=a.wac_stride)
    rows = []
    for n in FLIP_COUNTS:
        tta = LunaNetDetector(flips=n)
        probs = [tta.probability(f.image) for f in frames]
        for thr in THRESHOLDS:
            cfg = replace(det.postprocess, threshold=thr)
            s = aggregate_matches(
                match_detections(probability_to_ellipses(p, cfg), f.truth, f.catalog_id,
                                 p.shape) for p, f in zip(probs, frames, strict=True))
            rows.append({"flips": n, "threshold": thr, **s.to_dict()})
            print(f"flips {n}  threshold {thr:.1f}  P {s.precision:.3f}  R {s.recall:.3f}  "
                  f"F1 {s.f1:.3f}", flush=True)
    atomic_write_text(a.json, json.dumps(
        {"set": f"wac-val/stride{a.wac_stride}", "n_tiles": len(frames),
         "weights": str(det.weights_path), "rows": rows}, indent=1, allow_nan=False))


if __name__ == "__main__":
    from benchmarks import run_main

    run_main(main)
