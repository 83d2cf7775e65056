"""Error budget: final position and velocity error against each noise source, one at a time.

Around a default scenario (synthetic world, perturbed start 1 km / 1 m/s, 120 frames at
2.5 s, 80-120 km orbits, IMU 0.1 m/s^2, catalog error 100 m), each factor is moved alone
over a few levels and the same trajectories (seeds) are flown at each level, so that the
differences are not seed noise. The trajectories are flown without images
(:func:`lunanet.sim.fast_trial.fast_trial`: the truth detector on the world's projected rims,
with injected Gaussian centre noise and false detections), the filter told exactly the noise
the simulation draws; a "detector" is then its measured figures (per-frame centre noise, false
and missed detections, per-crater landmark error). Also flown: combinations of the factors
that matter, to find what the paper's sub-metre figures (0.53 m, 0.09 m/s final, Downes et
al. 2020) need.

Factors: pixel noise (px), catalog error (m: the world's true crater offsets and the filter's
prior), IMU noise (m/s^2: the simulated accelerometer and the filter's process noise), frame
interval (s, same 297.5 s duration), altitude (km), initial covariance (the start's error and
the filter's P0), the IMU model (the acceleration at the start of each interval, as the
trials feed it, or an integrating IMU's interval mean), and the detector (emulated).

Run: ``nice -n 10 python -m benchmarks.bench_budget [--trajectories 4] [--seed 2000]
[--figure docs/error_budget.png] [--out benchmarks/results/error_budget.json]``. Prints the
table, writes the JSON and the figure.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.fast_trial import fast_trial  # noqa: E402
from lunanet.files import atomic_write_text  # noqa: E402
from lunanet.sim.scenario import ScenarioConfig  # noqa: E402

_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = _ROOT / "benchmarks" / "results" / "error_budget.json"
DEFAULT_FIGURE = _ROOT / "docs" / "error_budget.png"
PAPER = {"final_position_error_m": 0.53, "final_velocity_error_m_s": 0.09}
DURATION_S = 297.5  # 120 frames at 2.5 s

#: The default point: the truth detector with LunaNet's measured per-frame centre noise
#: (0.23 px RMS, ``lunanet/detect/weights/measured_noise.json``, synthetic world), 5 % false
#: detections, no missed ones; every other figure the default scenario's.
BASE = {"pixel_px": 0.23, "catalog_m": 100.0, "imu_m_s2": 0.1, "dt_s": 2.5, "alt_km": None,
        "init_sigma": (1000.0, 1.0), "accel": "point", "false_fraction": 0.05,
        "drop_fraction": 0.0}

#: Detectors emulated by the truth detector: their measured per-frame centre noise and their
#: measured per-crater landmark error at a median 3.5 km radius folded into the catalog error
#: (measured_noise.json, synthetic world: LunaNet 0.23 px, s0 164 m, k 0.063; trinary 0.34 px,
#: 270 m, 0), and their published precision and recall on held-out synthetic frames (model
#: card: LunaNet 0.93 / 0.74, trinary 0.83 / 0.72; reported figures, nothing tuned on them).
DETECTORS = {
    "lunanet (emulated)": {"pixel_px": 0.23, "catalog_m": math.hypot(100.0, math.hypot(
        164.0, 0.063 * 3500.0)), "false_fraction": 0.07, "drop_fraction": 0.26},
    "trinary (emulated)": {"pixel_px": 0.34, "catalog_m": math.hypot(100.0, 270.0),
                           "false_fraction": 0.17, "drop_fraction": 0.28},
    "truth detector defaults": {"pixel_px": 0.75, "false_fraction": 0.2},
}

FACTORS: dict[str, tuple[str, list]] = {
    "pixel noise": ("pixel_px", [0.03, 0.1, 0.23, 0.5, 1.0]),
    "catalog error": ("catalog_m", [1.0, 10.0, 30.0, 100.0, 300.0]),
    "IMU noise": ("imu_m_s2", [0.001, 0.01, 0.1, 0.3]),
    "frame interval": ("dt_s", [1.25, 2.5, 5.0, 10.0]),
    "altitude": ("alt_km", [50.0, 100.0, 200.0]),
    "initial covariance": ("init_sigma", [(100.0, 0.1), (1000.0, 1.0), (10000.0, 10.0)]),
    "IMU model": ("accel", ["point", "interval"]),
}

COMBINATIONS: dict[str, dict] = {
    "catalog 1 m": {"catalog_m": 1.0},
    "catalog 1 m, pixel 0.03 px": {"catalog_m": 1.0, "pixel_px": 0.03},
    "catalog 1 m, IMU 0.01": {"catalog_m": 1.0, "imu_m_s2": 0.01},
    "catalog 1 m, pixel 0.03 px, IMU 0.01": {"catalog_m": 1.0, "pixel_px": 0.03,
                                             "imu_m_s2": 0.01},
    "catalog 1 m, pixel 0.03 px, IMU 0.001": {"catalog_m": 1.0, "pixel_px": 0.03,
                                              "imu_m_s2": 0.001},
    "catalog 10 m, pixel 0.03 px, IMU 0.001": {"catalog_m": 10.0, "pixel_px": 0.03,
                                               "imu_m_s2": 0.001},
    # below ~0.01 m/s^2 the trials' point-sampled IMU (the acceleration at the start of each
    # interval) is itself a model error larger than the noise: an integrating IMU
    "catalog 1 m, pixel 0.03 px, IMU 0.001, integrating": {
        "catalog_m": 1.0, "pixel_px": 0.03, "imu_m_s2": 0.001, "accel": "interval"},
    "catalog 0.1 m, pixel 0.01 px, IMU 0.001, integrating": {
        "catalog_m": 0.1, "pixel_px": 0.01, "imu_m_s2": 0.001, "accel": "interval"},
    "catalog 0.1 m, pixel 0.01 px, IMU 1e-4, integrating": {
        "catalog_m": 0.1, "pixel_px": 0.01, "imu_m_s2": 1e-4, "accel": "interval"},
}


def scenario(point: dict) -> tuple[ScenarioConfig, dict, str]:
    """The scenario, truth-detector options and IMU model of a budget point."""
    frames = int(round(DURATION_S / point["dt_s"])) + 1
    data = {
        "world": {"kind": "synthetic", "position_sigma_m": point["catalog_m"]},
        "init": "perturbed", "frames": frames, "dt_s": point["dt_s"],
        "detectors": ["truth"], "brightness": [1.0],
        "filter": {"pixel_sigma_px": point["pixel_px"], "feature_sigma_m": point["catalog_m"],
                   "accel_sigma_m_s2": point["imu_m_s2"],
                   "init_position_sigma_m": point["init_sigma"][0],
                   "init_velocity_sigma_m_s": point["init_sigma"][1]},
    }
    if point["alt_km"] is not None:
        data["orbit"] = {"alt_km_min": point["alt_km"], "alt_km_max": point["alt_km"]}
    truth = {"noise_px": point["pixel_px"], "false_fraction": point["false_fraction"],
             "drop_fraction": point["drop_fraction"]}
    return ScenarioConfig.from_dict(data), truth, point["accel"]


def fly(point: dict, seeds: list[int]) -> dict:
    cfg, truth, accel = scenario(point)
    t0 = time.perf_counter()
    trials = [fast_trial(cfg, s, truth_kwargs=truth, accel=accel) for s in seeds]
    fe = np.array([t.final_position_error_m for t in trials])
    fv = np.array([t.final_velocity_error_m_s for t in trials])
    bp = np.array([t.bound_position_rms_m[-1] for t in trials])
    bv = np.array([t.bound_velocity_rms_m_s[-1] for t in trials])
    nees = np.stack([t.nees for t in trials]).mean(axis=0)
    return {
        "point": {k: (list(v) if isinstance(v, tuple) else v) for k, v in point.items()},
        "frames": cfg.frames, "trajectories": len(trials),
        "final_position_error_m_mean": float(fe.mean()),
        "final_position_error_m_rms": float(np.sqrt(np.mean(fe**2))),
        "final_velocity_error_m_s_mean": float(fv.mean()),
        "final_velocity_error_m_s_rms": float(np.sqrt(np.mean(fv**2))),
        "final_position_bound_m_rms": float(np.sqrt(np.mean(bp**2))),
        "final_velocity_bound_m_s_rms": float(np.sqrt(np.mean(bv**2))),
        "nees_time_mean": float(nees.mean()),
        "craters_per_frame": float(np.mean([t.craters_per_frame for t in trials])),
        "seconds": time.perf_counter() - t0,
    }


def _label(value) -> str:
    if isinstance(value, (list, tuple)):
        return f"{value[0]:g} m / {value[1]:g} m/s"
    if value is None:
        return "80-120"
    return f"{value:g}" if isinstance(value, float) else str(value)


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["factors"]) + ["detector"]
    fig, axes = plt.subplots(2, len(names), figsize=(2.6 * len(names), 5.6), squeeze=False)
    for j, name in enumerate(names):
        rows = result["factors"][name] if name != "detector" else result["detector"]
        labels = [r["label"] for r in rows]
        x = np.arange(len(rows))
        for i, (key, bkey, unit) in enumerate((
                ("final_position_error_m_rms", "final_position_bound_m_rms", "m"),
                ("final_velocity_error_m_s_rms", "final_velocity_bound_m_s_rms", "m/s"))):
            ax = axes[i, j]
            ax.plot(x, [r[key] for r in rows], "o-", label="error (RMS)")
            ax.plot(x, [r[bkey] for r in rows], "s--", label="PCRB (RMS)", alpha=0.7)
            ax.axhline(PAPER["final_position_error_m" if i == 0 else "final_velocity_error_m_s"],
                       color="k", lw=0.8, ls=":", label="paper")
            ax.set_yscale("log")
            ax.set_xticks(x, labels, rotation=40, ha="right", fontsize=7)
            if j == 0:
                ax.set_ylabel(f"final {'position' if i == 0 else 'velocity'} error, {unit}")
            if i == 0:
                ax.set_title(name, fontsize=9)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Error budget: one factor at a time around the default scenario "
                 f"({result['trajectories']} trajectories each, synthetic world)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--figure", type=Path, default=DEFAULT_FIGURE)
    ap.add_argument("--no-combinations", action="store_true")
    ap.add_argument("--combinations-only", action="store_true", help="fly only the "
                    "combinations again, keep the rest of --out, redraw the figure")
    args = ap.parse_args(argv)
    seeds = list(range(args.seed, args.seed + args.trajectories))
    t0 = time.perf_counter()
    if args.combinations_only:
        res = json.loads(args.out.read_text())
        res["combinations"] = []
        res["command"] += " ; python -m benchmarks.bench_budget " + " ".join(argv)
        for name, over in COMBINATIONS.items():
            r = {**fly({**BASE, **over}, res["seeds"]), "label": name}
            res["combinations"].append(r)
            print(f"{name:55s} {r['final_position_error_m_rms']:9.3f} m "
                  f"(bound {r['final_position_bound_m_rms']:.3f}) "
                  f"{r['final_velocity_error_m_s_rms']:7.3f} m/s "
                  f"(bound {r['final_velocity_bound_m_s_rms']:.3f}) NEES "
                  f"{r['nees_time_mean']:.2f}", flush=True)
        atomic_write_text(args.out, json.dumps(res, indent=1) + "\n")
        plot(res, args.figure)
        return 0
    res: dict = {"command": "python -m benchmarks.bench_budget " + " ".join(argv),
                 "trajectories": args.trajectories, "seeds": seeds, "paper": PAPER,
                 "base": {k: (list(v) if isinstance(v, tuple) else v) for k, v in BASE.items()},
                 "factors": {}, "detector": [], "combinations": []}
    base = fly(BASE, seeds)
    res["baseline"] = base
    print(f"{'factor':20s} {'level':>18s} {'pos m':>9s} {'bound m':>9s} {'vel m/s':>8s} "
          f"{'bound':>7s} {'NEES':>6s}")

    def show(factor, label, r):
        print(f"{factor:20s} {label:>18s} {r['final_position_error_m_rms']:9.2f} "
              f"{r['final_position_bound_m_rms']:9.2f} {r['final_velocity_error_m_s_rms']:8.3f} "
              f"{r['final_velocity_bound_m_s_rms']:7.3f} {r['nees_time_mean']:6.2f}", flush=True)

    show("baseline", "", base)
    for name, (key, levels) in FACTORS.items():
        rows = []
        for v in levels:
            point = {**BASE, key: v}
            r = base if point == BASE else fly(point, seeds)
            r = {**r, "label": _label(v), "value": list(v) if isinstance(v, tuple) else v}
            rows.append(r)
            show(name, r["label"], r)
        res["factors"][name] = rows
        atomic_write_text(args.out, json.dumps(res, indent=1) + "\n")
    for name, over in DETECTORS.items():
        r = {**fly({**BASE, **over}, seeds), "label": name.replace(" (emulated)", "")}
        res["detector"].append(r)
        show("detector", r["label"], r)
    if not args.no_combinations:
        for name, over in COMBINATIONS.items():
            r = {**fly({**BASE, **over}, seeds), "label": name}
            res["combinations"].append(r)
            show("combination", name[:18], r)
    res["seconds"] = time.perf_counter() - t0
    atomic_write_text(args.out, json.dumps(res, indent=1) + "\n")
    plot(res, args.figure)
    print(f"wrote {args.out} and {args.figure} ({res['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
