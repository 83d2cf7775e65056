"""Benchmark: lost-in-space crater identification, quality and speed (issue 16 targets).

Run: ``python -m benchmarks.bench_identify`` (options: ``--frames``, ``--runs``, ``--seed``,
``--out``); for the one-core timing run it under ``taskset -c 0`` (numpy's BLAS, torch and
OpenCV are pinned to one thread here). Writes ``benchmarks/results/bench_identify.json`` and
prints a table.

Each run is ``detector:world:attitude`` (``attitude`` ``known``: the true attitude is given, a
star tracker; ``unknown``: a nadir camera of unknown rotation about its boresight) and calls
:func:`lunanet.sim.evaluate_identification.evaluate_identification` on ``--frames`` held-out
frames (150-180 E) at 100 km, with the altitude given to 1 km (1 sigma) and no position prior.
The truth detector's frames are synthetic (its true rims projected, no image; 0.75 px centre
noise, 20 % false detections); the others are rendered. The real world needs
``LUNANET_DEM_DIR`` (the full GLD100) to cover the held-out band.

The index is timed twice on the full catalog: built from nothing (pairs and KD-trees), and
loaded from its disk cache in a fresh folder (pairs read, KD-trees rebuilt). The load average
is recorded: the project's 2 cores are shared, so timings are upper bounds.

Targets (issue 16): on the eligible frames (>= 5 catalog craters among the detections), with
LunaNet detections at 100 km, correct identification >= 95 %, wrong <= 0.1 %, position error
<= 2 km (median; the 95th percentile is reported too); identification <= 200 ms per frame on
one core (median of the identify call's thread CPU time, ``cpu_ms_median``: the wall time
``median_ms`` is reported too, inflated by whatever else the shared cores run); index build
<= 2 min, cached.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from lunanet.bench import pinned_threads
from lunanet.errors import LunaNetError
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_identify.json"
DEFAULT_RUNS = "lunanet:real:known,truth:real:known,lunanet:synthetic:known,truth:synthetic:known"
TARGETS = {"correct_identification_rate_min": 0.95, "false_identification_rate_max": 0.001,
           "position_error_m_median_max": 2000.0, "median_ms_max": 200.0,
           "index_build_s_max": 120.0}


def _index_timing(catalog) -> dict:
    """Seconds to build the index from nothing and to load it from a fresh disk cache."""
    from lunanet.identify import index as index_mod
    from lunanet.identify import load_index

    index_mod._MEMO.clear()
    index_mod._BY_ID.clear()
    t0 = time.perf_counter()
    fresh = load_index(catalog, use_cache=False)
    pairs_s = time.perf_counter() - t0
    _ = fresh.baseline_tree, fresh.shape_tree, fresh.invariants
    build_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        index_mod._MEMO.clear()
        index_mod._BY_ID.clear()
        t0 = time.perf_counter()
        load_index(catalog, cache_dir=tmp)
        write_s = time.perf_counter() - t0
        index_mod._MEMO.clear()
        index_mod._BY_ID.clear()
        t0 = time.perf_counter()
        cached = load_index(catalog, cache_dir=tmp)
        read_s = time.perf_counter() - t0
        _ = cached.baseline_tree, cached.shape_tree, cached.invariants
        cached_s = time.perf_counter() - t0
        source = cached.source
    index_mod._MEMO.clear()
    index_mod._BY_ID.clear()
    return {"pairs": len(fresh), "catalog_sha256": fresh.catalog_sha256,
            "build_pairs_s": pairs_s, "build_s": build_s, "build_and_write_s": write_s,
            "cache_read_s": read_s, "cache_load_s": cached_s, "cached_source": source}


def run(frames: int, runs: list[str], seed: int) -> dict:
    from lunanet.catalog import load_catalog
    from lunanet.sim.evaluate_identification import evaluate_identification
    from lunanet.world import make_world

    load0 = os.getloadavg()
    t0 = time.time()
    with pinned_threads(1):
        index_timing = _index_timing(load_catalog())
        results, skipped = [], []
        for spec in runs:
            det, world, att = (spec.split(":") + ["real", "known"])[:3]
            t1 = time.time()
            try:
                r = evaluate_identification(
                    detector=det, frames=frames, seed=seed, world=make_world(world),
                    source="synthetic" if det == "truth" else "render",
                    attitude_known=att == "known", keep_frames=False)
            except LunaNetError as exc:  # e.g. the real world without the full DEM
                skipped.append({"run": spec, "error": str(exc)})
                print(f"skipped {spec}: {exc}")
                continue
            r.pop("terrain", None)
            r["run"] = spec
            r["seconds"] = time.time() - t1
            results.append(r)
    checks = []
    for r in results:
        if r["detector"] != "lunanet" or not r["attitude_known"]:
            continue
        ok = {
            "correct": (r["correct_identification_rate"] or 0.0)
            >= TARGETS["correct_identification_rate_min"],
            "wrong": r["false_identification_rate"] is not None
            and r["false_identification_rate"] <= TARGETS["false_identification_rate_max"],
            "position": r["position_error_m_median"] is not None
            and r["position_error_m_median"] <= TARGETS["position_error_m_median_max"],
            "time": r.get("cpu_ms_median", r["median_ms"]) <= TARGETS["median_ms_max"],
        }
        checks.append({"run": r["run"], **ok, "met": all(ok.values())})
    checks.append({"run": "index", "met": index_timing["build_s"] <= TARGETS[
        "index_build_s_max"]})
    return {
        "command": f"python -m benchmarks.bench_identify --frames {frames} --runs "
                   f"{','.join(runs)} --seed {seed}",
        "load_average_start": list(load0),
        "load_average_end": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
        else None,
        "seconds": time.time() - t0,
        "index": index_timing,
        "runs": results,
        "skipped": skipped,
        "targets": TARGETS,
        "checks": checks,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--runs", default=DEFAULT_RUNS,
                    help="comma-separated detector:world:attitude (attitude known|unknown)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    res = run(a.frames, [r.strip() for r in a.runs.split(",") if r.strip()], a.seed)
    out = atomic_write_text(a.out, json.dumps(res, indent=2) + "\n")

    def f(v, fmt=".3f"):
        return "-" if v is None else format(v, fmt)

    print(f"{'run':<28}{'elig':>6}{'correct':>9}{'wrong':>8}{'refused':>9}{'wrong all':>10}"
          f"{'err med m':>10}{'err p95 m':>10}{'ms med':>8}{'ms p90':>8}{'cpu med':>8}"
          f"{'cpu p90':>8}")
    for r in res["runs"]:
        print(f"{r['run']:<28}{r['frames_eligible']:>6}{f(r['correct_identification_rate']):>9}"
              f"{f(r['false_identification_rate']):>8}{f(r['refusal_rate']):>9}"
              f"{r['n_wrong_all']:>10}{f(r['position_error_m_median'], '.0f'):>10}"
              f"{f(r['position_error_m_p95'], '.0f'):>10}{r['median_ms']:>8.1f}"
              f"{r['p90_ms']:>8.1f}{r.get('cpu_ms_median', float('nan')):>8.1f}"
              f"{r.get('cpu_ms_p90', float('nan')):>8.1f}")
    ix = res["index"]
    print(f"index: {ix['pairs']} pairs; built in {ix['build_s']:.2f} s (pairs "
          f"{ix['build_pairs_s']:.2f} s), loaded from cache in {ix['cache_load_s']:.2f} s")
    met = sum(c["met"] for c in res["checks"])
    print(f"targets met: {met}/{len(res['checks'])}; load average "
          f"{res['load_average_start'][0]:.2f}; written {out}")
    return res


if __name__ == "__main__":
    main()
