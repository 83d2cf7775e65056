"""Benchmark: crater identification quality and speed (issue 6 targets).

Run: ``python -m benchmarks.bench_match`` (options: ``--frames``, ``--detectors``,
``--errors``, ``--seed``, ``--timing-frames``, ``--calibrate-frames``, ``--out``). Writes
``benchmarks/results/bench_match.json`` and prints a table.

Accuracy: :func:`lunanet.sim.evaluate_matcher.evaluate_matcher_sweep` on rendered frames of the
held-out region, every detector and pose error on the same frames. Each detector runs with the
default noise model and with one calibrated on training-region frames (``--calibrate-frames``).
Speed: :func:`lunanet.bench.match_stage` (the suite's ``match_ms``: ``match_craters``, catalog
query included, on truth detections with 0.75 px noise and 20 % false ones) on
``--timing-frames`` frames of a default-scenario trajectory, 5 timed calls per frame after a
warm-up, one thread. The load average of the machine is recorded: the project's 2 cores are
shared, so timings are upper bounds.

Targets: at 500 m false match rate <= 1 % and correct match rate >= 0.85; at 2 km false match
rate <= 2 %; median <= 5 ms per frame.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from lunanet.bench import make_scene, match_stage, pinned_threads
from lunanet.errors import LunaNetError
from lunanet.files import atomic_write_text
from lunanet.sim.evaluate_matcher import evaluate_matcher_sweep

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_match.json"
TARGETS = {
    "500": {"false_match_rate_max": 0.01, "correct_match_rate_min": 0.85},
    "2000": {"false_match_rate_max": 0.02},
    "match_ms_median_max": 5.0,
}


def _speed(n_frames: int, seed: int, errors: list[float], repeats: int = 5) -> dict:
    """:func:`lunanet.bench.match_stage` at each pose error, ``repeats`` calls per frame."""
    scene = make_scene(max(int(n_frames), 2), seed=seed)
    with pinned_threads(1):
        return {str(int(err)): match_stage(scene, pose_error_m=err, warmup=5,
                                           repeats=repeats * scene.n_frames, seed=seed)
                for err in errors}


def run(frames: int, detectors: list[str], errors: list[float], seed: int,
        timing_frames: int, calibrate_frames: int) -> dict:
    load0 = os.getloadavg()
    t0 = time.time()
    accuracy = []
    skipped: list[dict] = []
    for name in detectors:
        for cal in sorted({0, calibrate_frames}):
            t1 = time.time()
            try:
                rows = evaluate_matcher_sweep(pose_errors_m=errors, detector=name,
                                              frames=frames, seed=seed, source="render",
                                              calibrate_frames=cal)
            except LunaNetError as exc:  # e.g. a detector too weak to calibrate on
                skipped.append({"detector": name, "calibrate_frames": cal, "error": str(exc)})
                print(f"skipped {name} (calibrate_frames={cal}): {exc}")
                continue
            for r in rows:
                r["seconds"] = time.time() - t1
                r["calibrated"] = cal > 0
            accuracy.extend(rows)
    speed = _speed(timing_frames, seed, errors)
    checks = []
    for r in accuracy:
        tgt = TARGETS.get(str(int(r["pose_error_m"])))
        if not tgt:
            continue
        ok = r["false_match_rate"] is not None and r["false_match_rate"] <= tgt[
            "false_match_rate_max"]
        if "correct_match_rate_min" in tgt:
            ok = ok and (r["correct_match_rate"] or 0) >= tgt["correct_match_rate_min"]
        checks.append({"detector": r["detector"], "calibrated": r["calibrated"],
                       "pose_error_m": r["pose_error_m"], "target": tgt, "met": bool(ok)})
    for err, s in speed.items():
        checks.append({"timing": err, "target": {"median_ms_max": TARGETS["match_ms_median_max"]},
                       "met": bool(s["median_ms"] <= TARGETS["match_ms_median_max"])})
    return {
        "command": "python -m benchmarks.bench_match " + " ".join([
            f"--frames {frames}", f"--detectors {','.join(detectors)}",
            f"--errors {','.join(str(int(e)) for e in errors)}", f"--seed {seed}",
            f"--timing-frames {timing_frames}", f"--calibrate-frames {calibrate_frames}",
        ]),
        "load_average_start": list(load0),
        "load_average_end": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "seconds": time.time() - t0,
        "accuracy": accuracy,
        "skipped": skipped,
        "speed": speed,
        "targets": checks,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--detectors", default="truth,trinary,lunanet")
    ap.add_argument("--errors", default="500,2000")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timing-frames", type=int, default=100)
    ap.add_argument("--calibrate-frames", type=int, default=60,
                    help="also run each detector with the noise model calibrated on this many "
                         "training-region frames (0: defaults only)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    res = run(a.frames, [d.strip() for d in a.detectors.split(",") if d.strip()],
              [float(e) for e in a.errors.split(",")], a.seed, a.timing_frames,
              a.calibrate_frames)
    out = atomic_write_text(a.out, json.dumps(res, indent=2) + "\n")
    hdr = f"{'detector':<9}{'cal':>4}{'E m':>6}{'CMR':>8}{'FMR':>8}{'WIR':>8}{'m/frame':>9}" \
          f"{'true':>7}{'acc':>7}{'false':>7}{'ms med':>8}"
    print(hdr)
    for r in res["accuracy"]:
        def f(v):
            return "-" if v is None else f"{v:.4f}"
        cal = "yes" if r["calibrated"] else "no"
        print(f"{r['detector']:<9}{cal:>4}{r['pose_error_m']:>6.0f}{f(r['correct_match_rate']):>8}"
              f"{f(r['false_match_rate']):>8}{f(r['wrong_identity_rate']):>8}"
              f"{r['matches_per_frame']:>9.2f}{r['n_true_matches']:>7}{r['n_accepted']:>7}"
              f"{r['n_false']:>7}{r['match_ms_median']:>8.2f}")
    for err, s in res["speed"].items():
        print(f"speed E={err} m: median {s['median_ms']:.2f} ms, p10 {s['p10_ms']:.2f}, "
              f"p90 {s['p90_ms']:.2f}, max {s['max_ms']:.2f} ({s['n']} calls)")
    met = sum(c["met"] for c in res["targets"])
    print(f"targets met: {met}/{len(res['targets'])}; load average "
          f"{res['load_average_start'][0]:.2f}; written {out}")
    return res


if __name__ == "__main__":
    main()
