"""Detector quality on real images (WAC val/test tiles, NAC images) at three brightness levels.

    python -m benchmarks.eval_real --real-dir ../shared/data/real \
        [--out benchmarks/results/real_eval.json]

Every row is what ``lunanet evaluate-detector --detector D [--trinary-params P] --images SET
--brightness B`` reports (the same library call, with the tiles cut once per set). Test-set
rows (wac-test, nac-test) are for reporting only: nothing is chosen on them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lunanet.catalog import load_catalog
from lunanet.detect.evaluate_real import build_detector, evaluate_on_images, load_image_set
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "real_eval.json"

DETECTORS = (("lunanet", None), ("trinary", "synthetic"), ("trinary", "wac"))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--sets", default="wac-val,wac-test,nac-train,nac-test")
    ap.add_argument("--brightness", default="0.7,1.0,1.3")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    cat = load_catalog(a.data_dir)
    dets = {(n, p): build_detector(n, trinary_params=p,
                                   weights=a.weights if n == "lunanet" else None)
            for n, p in DETECTORS}
    rows, sources = [], {}
    for images in a.sets.split(","):
        frames, info = load_image_set(images, real_dir=a.real_dir, catalog=cat)
        sources[images] = info
        for (name, params), det in dets.items():
            for b in (float(v) for v in a.brightness.split(",")):
                t0 = time.perf_counter()
                d = evaluate_on_images(det, images, brightness=b, real_dir=a.real_dir,
                                       catalog=cat, frames=frames).to_dict()
                d.pop("tiles")
                d["detector_params"] = params
                d["seconds"] = time.perf_counter() - t0
                rows.append(d)
                print(f"{images:9s} {name:8s} {params or '-':9s} B {b:.1f}  P {d['precision']:.3f}"
                      f"  R {d['recall']:.3f}  F1 {d['f1']:.3f}  n_true {d['n_true']:4d}  "
                      f"dets {d['n_detections']:5d}  ms {d['ms_per_frame']:.1f}", flush=True)
    atomic_write_text(a.out, json.dumps({"sources": sources, "rows": rows}, indent=1,
                                        allow_nan=False))


if __name__ == "__main__":
    main()
