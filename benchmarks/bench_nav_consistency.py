"""Benchmark: navigation accuracy against the Cramér-Rao bound, and filter consistency.

Issue 7's targets: over 20 perturbed-start trajectories with LunaNet at standard brightness,
the final position error (RMS over trajectories) within 1.5x the bound's RMS, the mean NEES
within the 95 % chi-square interval for the number of runs, and no divergence.

For ``N`` runs of a consistent filter the NEES of the 6-D camera state averaged over the runs
at one time is ``chi2(6 N) / N`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2), so its 95 %
interval is ``[chi2.ppf(0.025, 6N) / N, chi2.ppf(0.975, 6N) / N]``. The benchmark reports the
run-averaged NEES at the final time, its mean over time, and the share of frames inside the
interval.

Run: ``python -m benchmarks.bench_nav_consistency [--trajectories 20] [--frames 120]
[--detector lunanet] [--workers 2] [--out DIR] [--json PATH]``. Writes
``benchmarks/results/bench_nav_consistency.json`` (or ``--json``). The trials are stored in
``--out`` (default ``runs/nav-consistency-<detector>``) and resume.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from lunanet.files import atomic_write_text
from lunanet.sim.montecarlo import run_montecarlo
from lunanet.sim.scenario import load_config

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_nav_consistency.json"


def analyse(trials) -> dict:
    n = len(trials)
    final_err = np.array([t.final_position_error_m for t in trials])
    final_vel = np.array([t.final_velocity_error_m_s for t in trials])
    bound_p = np.array([t.bound_position_rms_m[-1] for t in trials])
    bound_v = np.array([t.bound_velocity_rms_m_s[-1] for t in trials])
    nees = np.stack([t.nees for t in trials])  # (N, F)
    nees_avg = nees.mean(axis=0)
    lo, hi = chi2.ppf(0.025, 6 * n) / n, chi2.ppf(0.975, 6 * n) / n
    sigma3 = np.array([3 * np.linalg.norm(t.position_sigma_m[-1]) for t in trials])
    rms_err = float(np.sqrt(np.mean(final_err**2)))
    rms_bound = float(np.sqrt(np.mean(bound_p**2)))
    return {
        "trajectories": n,
        "final_position_error_m_rms": rms_err,
        "final_position_bound_m_rms": rms_bound,
        "error_to_bound_ratio": rms_err / rms_bound,
        "final_velocity_error_m_s_rms": float(np.sqrt(np.mean(final_vel**2))),
        "final_velocity_bound_m_s_rms": float(np.sqrt(np.mean(bound_v**2))),
        "nees_final_run_mean": float(nees_avg[-1]),
        "nees_time_mean": float(nees_avg.mean()),
        "nees_interval_95": [float(lo), float(hi)],
        "nees_frames_inside_interval": float(np.mean((nees_avg >= lo) & (nees_avg <= hi))),
        "diverged": int(np.sum(final_err > np.maximum(sigma3, 1.0) * 3)),
        "craters_per_frame_mean": float(np.mean([t.craters_per_frame for t in trials])),
        "false_match_rate_mean": float(np.mean([t.false_match_rate for t in trials])),
        "targets": {
            "error_within_1.5x_bound": bool(rms_err <= 1.5 * rms_bound),
            "final_nees_in_95pct_interval": bool(lo <= nees_avg[-1] <= hi),
            "time_mean_nees_in_95pct_interval": bool(lo <= nees_avg.mean() <= hi),
        },
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--detector", default="lunanet")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    cfg = load_config(
        trajectories=args.trajectories, frames=args.frames, detectors=(args.detector,),
        brightness=(1.0,), init="perturbed", seed=args.seed,
    )
    out = args.out or Path("runs") / f"nav-consistency-{args.detector}"
    t0 = time.perf_counter()
    run = run_montecarlo(cfg, out, workers=args.workers, progress=True)
    res = analyse(run.trials)
    res.update(detector=args.detector, frames=args.frames, seed=args.seed,
               wall_s=time.perf_counter() - t0, run_dir=str(out))
    atomic_write_text(args.json, json.dumps(res, indent=2) + "\n")
    lo, hi = res["nees_interval_95"]
    print(f"{'figure':<40}{'value':>12}")
    for k in ("final_position_error_m_rms", "final_position_bound_m_rms", "error_to_bound_ratio",
              "final_velocity_error_m_s_rms", "final_velocity_bound_m_s_rms",
              "nees_final_run_mean", "nees_time_mean", "nees_frames_inside_interval",
              "diverged", "craters_per_frame_mean", "false_match_rate_mean"):
        print(f"{k:<40}{res[k]:>12.4g}")
    print(f"NEES 95% interval for {res['trajectories']} runs: [{lo:.3f}, {hi:.3f}]")
    print("targets:", json.dumps(res["targets"]))
    print(f"written {args.json}")


if __name__ == "__main__":
    main()
