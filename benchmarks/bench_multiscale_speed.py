"""Time of one LunaNet ``detect`` call on a 256x256 frame: single scale against the pyramid.

    python -m benchmarks.bench_multiscale_speed [--threads 2] [--calls 30] [--json PATH]

Prints (and writes as JSON, default ``results/bench_multiscale_speed.json``) the median wall
time and process CPU time per call (ms) of each setting on a rendered synthetic-world frame
(a held-out place, 100 km). Wall times mean something only on an idle
machine; CPU time with ``--threads 1`` is the compute the call needs, whatever the load.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from lunanet.detect.lunanet import PYRAMID_SCALES, SINGLE_SCALE, LunaNetDetector
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_multiscale_speed.json"


def main(argv: list[str] | None = None) -> None:
    from lunanet import render
    from lunanet.camera import Camera
    from lunanet.protocol import FrameSpec

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--calls", type=int, default=30)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    rows = []
    spec = FrameSpec.at(5.0, 160.0, 100e3, 0.3)
    img = render.render_frame(spec.pose, Camera(), render.Sun(30.0, 120.0), 1.0, 1).image
    for name, sc in (("single", SINGLE_SCALE), ("pyramid", PYRAMID_SCALES)):
        det = LunaNetDetector(scales=sc, threads=a.threads)
        for _ in range(3):
            det.detect(img)
        wall, cpu = [], []
        for _ in range(a.calls):
            t0, c0 = time.perf_counter(), time.process_time()
            det.detect(img)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        print(f"{name:8s} scales {','.join(f'{s:g}' for s in sc):12s} threads {a.threads}  "
              f"wall {np.median(wall):6.1f} ms (min {np.min(wall):5.1f})  "
              f"cpu {np.median(cpu):6.1f} ms", flush=True)
        rows.append({"setting": name, "scales": list(sc), "threads": a.threads,
                     "calls": a.calls, "wall_ms_median": float(np.median(wall)),
                     "wall_ms_min": float(np.min(wall)), "cpu_ms_median": float(np.median(cpu))})
    atomic_write_text(a.json, json.dumps({"load_average": list(os.getloadavg()), "rows": rows},
                                         indent=1))


if __name__ == "__main__":
    main()
