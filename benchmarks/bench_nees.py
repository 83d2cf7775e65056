"""Benchmark: filter consistency over time (NEES at every frame), and what breaks it.

For ``N`` runs of a consistent filter the NEES of the 6-D camera state averaged over the runs
at one frame is ``chi2(6 N) / N`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4.2); the issue's
target is the run-mean inside its 95 % interval on at least 80 % of the frames over 20
trajectories of 120 frames (perturbed start, synthetic world).

The trajectories are flown without images (:func:`lunanet.sim.fast_trial.fast_trial`: the
truth detector on the world's projected rims, the trial's own orbits, IMU noise and filter
start), so that one factor at a time can be switched off to find what breaks consistency:

``as_flown``
    the default scenario with the truth detector (0.75 px centre noise, 0.5 px axis noise,
    20 % false detections), the filter told exactly that centre noise and the world's 100 m
    catalog error; the IMU fed as the trials feed it (the acceleration at the start of each
    interval);
``interval_imu``
    ... with an integrating IMU (the interval's mean acceleration);
``no_false``
    ... and no false detections;
``no_catalog_error``
    ... and catalog craters where the world has them (1 m);
``truth_start``
    ``as_flown`` with the truth start, which keeps the perturbed start's 1 km / 1 m/s
    covariance (the filter's P0 is not the start's error).

Run: ``nice -n 10 python -m benchmarks.bench_nees [--trajectories 20] [--frames 120]
[--seed 1000] [--variants as_flown,...] [--out benchmarks/results/bench_nees.json]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from benchmarks.fast_trial import fast_trial  # noqa: E402
from lunanet.files import atomic_write_text  # noqa: E402
from lunanet.sim.scenario import ScenarioConfig  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_nees.json"

# name -> (scenario overrides, truth detector options, IMU model)
VARIANTS: dict[str, tuple[dict, dict, str]] = {
    "as_flown": ({}, {}, "point"),
    "interval_imu": ({}, {}, "interval"),
    "no_false": ({}, {"false_fraction": 0.0}, "interval"),
    "no_catalog_error": ({"world": {"kind": "synthetic", "position_sigma_m": 1.0},
                          "filter": {"feature_sigma_m": 1.0}},
                         {"false_fraction": 0.0}, "interval"),
    "truth_start": ({"init": "truth"}, {}, "point"),
}


def consistency(trials) -> dict:
    """NEES over time, final errors against the bound, of a list of TrialResult."""
    n = len(trials)
    nees = np.stack([t.nees for t in trials])
    mean = nees.mean(axis=0)
    lo, hi = chi2.ppf(0.025, 6 * n) / n, chi2.ppf(0.975, 6 * n) / n
    fe = np.array([t.final_position_error_m for t in trials])
    fv = np.array([t.final_velocity_error_m_s for t in trials])
    bp = np.array([t.bound_position_rms_m[-1] for t in trials])
    bv = np.array([t.bound_velocity_rms_m_s[-1] for t in trials])
    return {
        "trajectories": n,
        "nees_interval_95": [float(lo), float(hi)],
        "nees_frames_inside_interval": float(np.mean((mean >= lo) & (mean <= hi))),
        "nees_frames_above_interval": float(np.mean(mean > hi)),
        "nees_frames_below_interval": float(np.mean(mean < lo)),
        "nees_time_mean": float(mean.mean()),
        "nees_first_10_frames_mean": float(mean[:10].mean()),
        "nees_final_run_mean": float(mean[-1]),
        "nees_run_mean_by_frame": [round(float(x), 3) for x in mean],
        "final_position_error_m_mean": float(fe.mean()),
        "final_position_error_m_rms": float(np.sqrt(np.mean(fe**2))),
        "final_position_bound_m_rms": float(np.sqrt(np.mean(bp**2))),
        "position_error_to_bound": float(np.sqrt(np.mean(fe**2)) / np.sqrt(np.mean(bp**2))),
        "final_velocity_error_m_s_rms": float(np.sqrt(np.mean(fv**2))),
        "final_velocity_bound_m_s_rms": float(np.sqrt(np.mean(bv**2))),
        "velocity_error_to_bound": float(np.sqrt(np.mean(fv**2)) / np.sqrt(np.mean(bv**2))),
        "craters_per_frame": float(np.mean([t.craters_per_frame for t in trials])),
        "false_match_rate": float(np.mean([t.false_match_rate for t in trials])),
    }


def run_variant(name: str, trajectories: int, frames: int, seed: int) -> dict:
    over, truth_kwargs, accel = VARIANTS[name]
    base = {"world": "synthetic", "init": "perturbed", "frames": frames,
            "detectors": ("truth",), "brightness": (1.0,)}
    cfg = ScenarioConfig.from_dict({**base, **over})
    t0 = time.perf_counter()
    trials = [fast_trial(cfg, seed + i, truth_kwargs=truth_kwargs, accel=accel)
              for i in range(trajectories)]
    out = consistency(trials)
    out.update(variant=name, overrides=over, truth_detector=truth_kwargs, accel=accel,
               seconds=time.perf_counter() - t0,
               noise=cfg.filter.noise_figures("truth", "synthetic", cfg.match).to_dict())
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"unknown variant(s) {bad}; accepted: {', '.join(VARIANTS)}")
    res = {"command": "python -m benchmarks.bench_nees " + " ".join(argv),
           "frames": args.frames, "seed": args.seed, "variants": {}}
    hdr = (f"{'variant':18s} {'inside':>6s} {'above':>6s} {'NEES t':>7s} {'first10':>7s} "
           f"{'final':>6s} {'pos m':>7s} {'bound':>7s} {'e/b':>5s} {'vel':>6s} {'vbound':>6s}")
    print(hdr)
    for name in names:
        r = run_variant(name, args.trajectories, args.frames, args.seed)
        res["variants"][name] = r
        print(f"{name:18s} {r['nees_frames_inside_interval']:6.2f} "
              f"{r['nees_frames_above_interval']:6.2f} {r['nees_time_mean']:7.2f} "
              f"{r['nees_first_10_frames_mean']:7.2f} {r['nees_final_run_mean']:6.2f} "
              f"{r['final_position_error_m_rms']:7.1f} {r['final_position_bound_m_rms']:7.1f} "
              f"{r['position_error_to_bound']:5.2f} {r['final_velocity_error_m_s_rms']:6.2f} "
              f"{r['final_velocity_bound_m_s_rms']:6.2f}", flush=True)
        atomic_write_text(args.out, json.dumps(res, indent=1) + "\n")
    lo, hi = next(iter(res["variants"].values()))["nees_interval_95"]
    print(f"95 % interval of the run-mean NEES ({args.trajectories} runs): [{lo:.2f}, {hi:.2f}]")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
