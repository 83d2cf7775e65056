"""Benchmark: the detectors on realistic sensor data (12-bit in 16-bit files, hot/dead pixels).

Run: ``nice -n 10 python -m benchmarks.bench_input_robustness [--frames 20] [--seed 0]
[--world synthetic] [--detectors trinary,lunanet] [--before] [--out PATH]``. Writes
``benchmarks/results/input_robustness.json`` (or ``--out``).

Frames: ``--frames`` rendered frames (brightness 1.0, 80-120 km, sun 15-45 deg, training-region
places: latitude -40..40, longitude -60..60 E, off the held-out bands). Each frame is given to
each detector as

* ``clean``: the 8-bit frame as rendered;
* ``12bit``: the same data as a 12-bit sensor stores it, ``round(DN * 4095 / 255)`` in uint16;
* ``16bit``: full-range 16-bit, ``DN * 257``;
* ``salt_pepper``: 0.5 % of the pixels set to 255 or 0 (half each; seeded per frame);
* ``12bit_salt_pepper``: both.

Scores are those of ``evaluate-detector`` (:func:`lunanet.detect.metrics.match_detections`
against the frame's true rims, micro-averaged), plus ``identical``: the share of frames whose
detections equal the clean frame's, bit for bit. ``--before`` replaces the input normalisation
(:func:`lunanet.detect.base.normalize_image`) by the plain scaling
(:func:`lunanet.detect.base.image_to_float`) in both detectors: the figures before the fix,
with everything else the same.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "input_robustness.json"
VARIANTS = ("clean", "12bit", "16bit", "salt_pepper", "12bit_salt_pepper")


def _variants(img8: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    sp = img8.copy()
    idx = rng.choice(sp.size, int(round(0.005 * sp.size)), replace=False)
    sp.reshape(-1)[idx[: len(idx) // 2]] = 255
    sp.reshape(-1)[idx[len(idx) // 2:]] = 0

    def to12(a: np.ndarray) -> np.ndarray:
        return np.round(a.astype(np.float64) * 4095 / 255).astype(np.uint16)

    return {"clean": img8, "12bit": to12(img8), "16bit": img8.astype(np.uint16) * 257,
            "salt_pepper": sp, "12bit_salt_pepper": to12(sp)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", default="synthetic")
    ap.add_argument("--detectors", default="trinary,lunanet")
    ap.add_argument("--before", action="store_true")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)

    import lunanet.detect.lunanet as ln
    import lunanet.detect.trinary as tri
    from lunanet.camera import Camera
    from lunanet.detect import get_detector, uses_sun
    from lunanet.detect.base import image_to_float
    from lunanet.detect.metrics import aggregate_matches, match_detections
    from lunanet.files import atomic_write_text
    from lunanet.render.frame import pose_over, render_frame
    from lunanet.render.photometry import Sun
    from lunanet.world import make_world

    if args.before:
        ln.normalize_image = image_to_float
        tri.normalize_image = image_to_float
    world = make_world(args.world)
    camera = Camera()
    rng = np.random.default_rng(args.seed)
    frames = []
    for i in range(args.frames):
        pose = pose_over(rng.uniform(-40, 40), rng.uniform(-60, 60), rng.uniform(80, 120),
                         rng.uniform(0, 360))
        sun = Sun(rng.uniform(15, 45), rng.uniform(0, 360))
        frames.append(render_frame(pose, camera, sun, 1.0, args.seed * 1000 + i, world=world))
    result: dict = {"frames": args.frames, "seed": args.seed, "world": args.world,
                    "before": args.before, "detectors": {}}
    for name in args.detectors.split(","):
        det = get_detector(name)
        rows: dict[str, dict] = {}
        clean: list[list] = []
        for v in VARIANTS:
            matches, n_det, same, t0 = [], 0, 0, time.perf_counter()
            for i, fr in enumerate(frames):
                img = _variants(fr.image, args.seed * 1000 + i)[v]
                kw = {"sun_azimuth_image_rad": fr.sun_azimuth_image_rad} if uses_sun(det) \
                    else {}
                found = det.detect(img, **kw)
                key = [tuple(map(float, (e.x, e.y, e.a, e.b, e.theta))) for e in found]
                if v == "clean":
                    clean.append(key)
                same += key == clean[i]
                n_det += len(found)
                matches.append(match_detections(found, fr.truth.ellipses, fr.truth.catalog_id,
                                                fr.image.shape))
            s = aggregate_matches(matches)
            rows[v] = {"detections": n_det, "precision": s.precision, "recall": s.recall,
                       "f1": s.f1, "identical_to_clean": same / len(frames),
                       "ms_per_frame": (time.perf_counter() - t0) * 1e3 / len(frames)}
            print(f"{name:<8} {v:<18} detections {n_det:>4}  P {s.precision:.3f}  "
                  f"R {s.recall:.3f}  F1 {s.f1:.3f}  identical {same}/{len(frames)}",
                  flush=True)
        result["detectors"][name] = rows
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
