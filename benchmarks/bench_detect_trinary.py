"""Speed of the trinary edge baseline on 256x256 rendered frames (a benchmark, not a test).

Renders ``--frames`` held-out frames at brightness 1.0 (seed ``--seed``; the frames of
``lunanet evaluate-detector``) and times ``TrinaryEdgeDetector().detect`` with
:func:`lunanet.bench.detect_speed` (the suite's ``detect_ms.trinary``), ``--repeat`` calls per
frame after one warm-up call, on ``--threads`` OpenCV threads: the median, percentiles and
mean wall time per call (``time.perf_counter``) and the process CPU time per call
(``time.process_time``, less affected by other jobs on a shared machine). The sun azimuth is
given, as in evaluation (``--estimate-sun`` to time the estimate too). Writes
``benchmarks/results/bench_detect_trinary.json`` (or ``--json``).

    python -m benchmarks.bench_detect_trinary --frames 20 --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from lunanet.bench import detect_speed, machine_info, pinned_threads
from lunanet.detect.evaluate import generate_frames
from lunanet.detect.trinary import TrinaryEdgeDetector
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_detect_trinary.json"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="OpenCV threads")
    ap.add_argument("--estimate-sun", action="store_true")
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)

    frames = generate_frames(args.frames, args.seed, 1.0, region="held_out")
    images = [fr.image for fr in frames]
    sun = None if args.estimate_sun else [fr.sun_azimuth_image_rad for fr in frames]
    det = TrinaryEdgeDetector()
    with pinned_threads(args.threads) as threads:
        timing = detect_speed(det, images, sun_azimuth_image_rad=sun, warmup=1,
                              repeats=args.repeat * len(images))
    res = {
        "detector": det.name,
        "frames": args.frames,
        "repeat": args.repeat,
        "seed": args.seed,
        "image_size": list(images[0].shape),
        "sun_given": not args.estimate_sun,
        "threads": threads,
        **timing,
        "load_average_1min": os.getloadavg()[0],
        "machine": machine_info(),
    }
    for k, v in res.items():
        if not isinstance(v, dict):
            print(f"{k:<28} {v:.4g}" if isinstance(v, float) else f"{k:<28} {v}")
    atomic_write_text(args.json, json.dumps(res, indent=2) + "\n")
    print(f"written {args.json}")
    return res


if __name__ == "__main__":
    main()
