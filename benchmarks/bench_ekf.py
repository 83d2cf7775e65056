"""Benchmark: crater EKF update time against the number of craters in the state.

Run: ``python -m benchmarks.bench_ekf [--repeats 60] [--warmup 10] [--out PATH]``. Writes
``benchmarks/results/bench_ekf.json`` and prints a table. For each state size (10, 100, 300,
1000 craters, i.e. 36 to 3006 states: :data:`lunanet.bench.EKF_SIZES`) the filter is filled
with craters through its own ``update`` calls, then timed over repeated frames of 15
identified craters already in the state (the usual frame: :func:`lunanet.bench.ekf_update`, the
suite's ``ekf_update_ms``), over frames of 13 known plus 2 new craters (the state grows; the 2
are marginalised again, untimed, to keep the size: ``new_per_update=2``) and over the 2.5 s
prediction (:func:`lunanet.bench.ekf_predict`). Median and spread after warm-up frames, of the
wall-clock time and of the process CPU time (the latter is what the update costs on a core of
its own when the machine is shared). BLAS runs on one thread
(:func:`lunanet.bench.pinned_threads`: the flight-computer setting, and stable on a shared
machine); the JSON records the settings.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lunanet.bench import EKF_SIZES, ekf_predict, ekf_update, machine_info, pinned_threads
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_ekf.json"
PER_FRAME = 15
NEW_PER_UPDATE = 2


def run(sizes=EKF_SIZES, repeats: int = 60, warmup: int = 10, seed: int = 0) -> dict:
    """Update (known craters, then 2 new ones) and prediction timings at each state size."""
    results = []
    with pinned_threads(1) as threads:
        for n in sizes:
            kw = {"warmup": warmup, "repeats": repeats, "per_frame": PER_FRAME, "seed": seed}
            results.append({
                "features": int(n),
                "state_dim": 6 + 3 * int(n),
                "update_ms": ekf_update(n, **kw),
                "update_with_2_new_ms": ekf_update(n, new_per_update=NEW_PER_UPDATE, **kw),
                "predict_ms": ekf_predict(n, **kw),
            })
    return {
        "benchmark": "CraterEKF.update, one frame of identified craters",
        "target": "<= 5 ms per update with 300 craters in the state",
        "repeats": repeats,
        "warmup": warmup,
        "seed": seed,
        "threads": threads,
        "machine": machine_info(),
        "results": results,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    res = run(repeats=a.repeats, warmup=a.warmup, seed=a.seed)
    atomic_write_text(a.out, json.dumps(res, indent=2) + "\n")
    print(f"BLAS threads: {res['threads']['blas']}")
    print(f"{'craters':>8}{'states':>8}{'update ms':>11}{'p10':>8}{'p90':>8}{'cpu ms':>8}"
          f"{'+2 new ms':>11}{'cpu ms':>8}{'predict ms':>12}")
    for r in res["results"]:
        u, w, p = r["update_ms"], r["update_with_2_new_ms"], r["predict_ms"]
        print(f"{r['features']:>8}{r['state_dim']:>8}{u['median_ms']:>11.3f}{u['p10_ms']:>8.3f}"
              f"{u['p90_ms']:>8.3f}{u['cpu_median_ms']:>8.3f}{w['median_ms']:>11.3f}"
              f"{w['cpu_median_ms']:>8.3f}{p['median_ms']:>12.4f}")
    print(f"{res['target']}; {res['repeats']} timed frames after {res['warmup']} warm-up; "
          f"written {a.out}")
    return res


if __name__ == "__main__":
    main()
