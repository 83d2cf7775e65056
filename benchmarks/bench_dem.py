"""Speed of ``Dem.heights_m`` on a camera-sized patch (a benchmark, not a test).

A 300 x 300 grid of ground points spanning 2.4 deg (about 73 km; a 256-px frame at 100 km
sees about 140 km) at random places inside the DEM:

* ``load_ms``: ``load_dem`` (finding the files, checking every georeference);
* ``cold_ms``: the first call at a new place on a fresh ``Dem`` (files opened, windows read and
  decompressed);
* ``warm_ms``: the same patch again (the renderer calls it several times per frame);
* ``step_ms``: the patch moved 0.13 deg, one 2.5 s frame step at 1.6 km/s.

Each figure is :func:`lunanet.bench.summarize` of the per-call wall times (ms). Writes
``benchmarks/results/bench_dem.json`` (or ``--json``).

    python -m benchmarks.bench_dem --dem-dir ../shared/data/real/gld100_dem
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from lunanet.bench import summarize
from lunanet.files import atomic_write_text
from lunanet.render.dem import load_dem

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_dem.json"


def _patch(lat0: float, lon0: float, n: int = 300, half_deg: float = 1.2):
    return np.meshgrid(lat0 + np.linspace(-half_deg, half_deg, n),
                       lon0 + np.linspace(-half_deg, half_deg, n), indexing="ij")


def run(dem_dir: str | None, places: int, repeats: int, seed: int) -> dict:
    t = time.perf_counter()
    dem = load_dem(dem_dir)
    load_s = time.perf_counter() - t
    boxes = dem.bounds_deg()
    rng = np.random.default_rng(seed)
    cold, warm, step = [], [], []
    for _ in range(places):
        lat_min, lat_max, lon_min, lon_max = boxes[rng.integers(len(boxes))]
        lat0 = rng.uniform(lat_min + 2, lat_max - 2)
        lon0 = rng.uniform(lon_min + 2, lon_max - 2)
        fresh = load_dem(dem_dir)
        la, lo = _patch(lat0, lon0)
        t = time.perf_counter()
        h = fresh.heights_m(la, lo)
        cold.append(time.perf_counter() - t)
        assert np.isfinite(h).all()
        for _ in range(repeats):
            t = time.perf_counter()
            fresh.heights_m(la, lo)
            warm.append(time.perf_counter() - t)
        for k in range(1, 4):
            la2, lo2 = _patch(lat0 + 0.13 * k * 0.6, lon0 + 0.13 * k * 0.8)
            t = time.perf_counter()
            fresh.heights_m(la2, lo2)
            step.append(time.perf_counter() - t)
        fresh.close()
    return {
        "dem": dem.info(),
        "points_per_call": 300 * 300,
        "places": places,
        "load_ms": round(1e3 * load_s, 1),
        "cold_ms": summarize(1e3 * np.asarray(cold)),
        "warm_ms": summarize(1e3 * np.asarray(warm)),
        "step_ms": summarize(1e3 * np.asarray(step)),
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpus": os.cpu_count(), "loadavg_1min": os.getloadavg()[0]},
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dem-dir", default=None, help="DEM folder (default: load_dem's search)")
    ap.add_argument("--places", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    res = run(args.dem_dir, args.places, args.repeats, args.seed)
    print(f"DEM: {res['dem']['source']} {res['dem']['dir']} ({len(res['dem']['files'])} files)")
    print(f"load_dem: {res['load_ms']} ms; 300 x 300 points per call; "
          f"load average {res['machine']['loadavg_1min']:.1f} on {res['machine']['cpus']} cpus")
    print(f"{'call':<8}{'median ms':>11}{'p10-p90 ms':>16}{'min ms':>9}")
    for key in ("cold_ms", "warm_ms", "step_ms"):
        r = res[key]
        print(f"{key[:-3]:<8}{r['median_ms']:>11.2f}{r['p10_ms']:>8.2f}-{r['p90_ms']:<7.2f}"
              f"{r['min_ms']:>9.2f}")
    atomic_write_text(args.json, json.dumps(res, indent=2) + "\n")
    print(f"written {args.json}")
    return res


if __name__ == "__main__":
    main()
