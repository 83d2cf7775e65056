"""Speed of the LunaNet detector on 256x256 rendered frames (a benchmark, not a test).

Renders ``--frames`` held-out frames at brightness 1.0 (seed ``--seed``; the frames of
``lunanet evaluate-detector``), loads the shipped weights (or ``--weights``) and times, with
:func:`lunanet.bench.lunanet_stages` (the suite's ``detect_ms.lunanet_*``), ``--repeat`` calls
per frame after one warm-up call on ``--threads`` torch threads: the whole ``detect`` (input
validation, the U-Net and the post-processing), the network alone and the post-processing
alone; wall time per call (``time.perf_counter``) and process CPU time per call
(``time.process_time``, less affected by other jobs on a shared machine; with two torch
threads it can exceed the wall time). Target (issue 4): median <= 50 ms per 256x256 frame on
the 2 cores here. It also reports, on the same frames, recall against crater radius in pixels
(:func:`lunanet.detect.metrics.recall_by_radius`: eligible catalog craters, matched as in
:mod:`lunanet.detect.metrics`; bins ``--radius-bins``). Writes
``benchmarks/results/bench_detect_lunanet.json`` (or ``--json``).

    python -m benchmarks.bench_detect_lunanet --frames 20 --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from lunanet.bench import lunanet_stages, machine_info, pinned_threads
from lunanet.detect.evaluate import generate_frames
from lunanet.detect.metrics import match_detections, recall_by_radius
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_detect_lunanet.json"
_BINS = "4,6,8,12,16,24,32,64,1000"
TARGET_MEDIAN_MS = 50.0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--radius-bins", default=_BINS, help="edges of the radius bins, px")
    ap.add_argument("--alt-km-min", type=float, default=80.0)
    ap.add_argument("--alt-km-max", type=float, default=120.0)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    edges = [float(v) for v in args.radius_bins.split(",")]

    import torch

    from lunanet.detect.lunanet import LunaNetDetector

    frames = generate_frames(args.frames, args.seed, 1.0, region="held_out",
                             alt_km_range=(args.alt_km_min, args.alt_km_max))
    images = [fr.image for fr in frames]
    det = LunaNetDetector(args.weights, threads=None)
    with pinned_threads(args.threads) as threads:
        stages = lunanet_stages(det, images, warmup=1, repeats=args.repeat * len(images))
        matches = [match_detections(det.detect(fr.image), fr.truth.ellipses,
                                    fr.truth.catalog_id, fr.image.shape[:2]) for fr in frames]
    total = stages["lunanet_total"]
    result = {
        "detector": "lunanet",
        "weights": det.info["path"],
        "width": det.model.config.width,
        "n_parameters": det.info["n_parameters"],
        "threshold": det.threshold,
        "frames": args.frames,
        "repeat": args.repeat,
        "seed": args.seed,
        "threads": threads,
        "image_size": list(images[0].shape),
        "detect_ms": total,
        "network_ms": stages["lunanet_network"],
        "postprocess_ms": stages["lunanet_postprocess"],
        "detections_per_frame_mean": total["detections_per_frame_mean"],
        "alt_km_range": [args.alt_km_min, args.alt_km_max],
        "recall_by_radius_px": recall_by_radius(matches, edges),
        "target_median_ms": TARGET_MEDIAN_MS,
        "meets_target": bool(total["median_ms"] <= TARGET_MEDIAN_MS),
        "torch": torch.__version__,
        "load_average_1min": os.getloadavg()[0],
        "machine": machine_info(),
    }
    atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    rows = [
        ("detect ms (median / p90)", f"{total['median_ms']:.1f} / {total['p90_ms']:.1f}"),
        ("detect CPU ms (median)", f"{total['cpu_median_ms']:.1f}"),
        ("network ms (median)", f"{result['network_ms']['median_ms']:.1f}"),
        ("post-processing ms (median)", f"{result['postprocess_ms']['median_ms']:.2f}"),
        ("detections per frame", f"{result['detections_per_frame_mean']:.1f}"),
        ("load average (1 min)", f"{result['load_average_1min']:.2f}"),
        (f"meets <= {TARGET_MEDIAN_MS:g} ms", str(result["meets_target"])),
    ]
    for row in result["recall_by_radius_px"]:
        hi = "inf" if row["r_max_px"] is None else f"{row['r_max_px']:g}"
        rec = "-" if row["recall"] is None else f"{row['recall']:.2f}"
        rows.append((f"recall, radius {row['r_min_px']:g}-{hi} px",
                     f"{rec} ({row['n_found']}/{row['n_eligible']})"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print(f"written {args.json}")
    return result


if __name__ == "__main__":
    main()
