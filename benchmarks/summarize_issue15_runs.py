"""Summarise the issue-15 before/after Monte Carlo runs (``runs/issue15/mc-*``).

Run: ``python -m benchmarks.summarize_issue15_runs`` after the ``lunanet montecarlo`` runs of
:data:`RUNS` (``lunanet montecarlo --config benchmarks/configs/issue15/<config>.toml
--trajectories N --frames 120 --detectors D --brightness 1.0 --workers 1 --out
runs/issue15/mc-<name>``);
writes ``benchmarks/results/issue15_mc_before_after.json`` and prints a table (final errors,
bounds, NEES mean and the share of frames whose run-mean NEES lies in its 95 % interval).
"""

from __future__ import annotations

import glob
import json
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "issue15_mc_before_after.json"

#: run folder name -> (config TOML under runs/issue15, trajectories, detectors, what it is)
RUNS = {
    "before": ("before", 4, "lunanet", "1 px, constant 100 m landmark, diameter 10 %"),
    "before-trinary": ("before", 4, "trinary", "as 'before'"),
    "after": ("after", 4, "lunanet", "robust core 0.13 px, landmark core fit, sun bias"),
    "after2": ("after", 4, "lunanet", "robust 0.13 px, landmark scaled to its 2nd moment"),
    "rms_scaled": ("rms_scaled", 4, "lunanet", "0.267 px RMS, landmark scaled"),
    "rms_core": ("rms_core", 4, "lunanet", "0.267 px RMS, landmark core fit"),
    "final": ("after", 4, "lunanet,trinary", "the shipped defaults"),
    "before_real": ("before_real", 3, "lunanet,trinary", "real world, before"),
    "after_real": ("after_real", 3, "lunanet,trinary", "real world, shipped defaults"),
}
KEYS = ("final_position_error_m_mean", "final_position_error_m_rms",
        "final_position_bound_m_mean", "final_velocity_error_m_s_mean",
        "final_velocity_error_m_s_rms", "final_velocity_bound_m_s_mean", "nees_mean",
        "false_match_rate", "craters_per_frame")


def main() -> int:
    out: dict = {"runs": {}}
    for name, (toml, n_traj, dets, what) in RUNS.items():
        path = ROOT / "runs" / "issue15" / f"mc-{name}" / "summary.json"
        if not path.is_file():
            continue
        summary = json.loads(path.read_text())
        command = (f"lunanet montecarlo --config benchmarks/configs/issue15/{toml}.toml "
                   f"--trajectories {n_traj} --frames 120 --detectors {dets} --brightness 1.0 "
                   f"--workers 1 --out runs/issue15/mc-{name}")
        for r in summary["runs"]:
            det = r["detector"]
            files = sorted(glob.glob(str(path.parent / "trials" / f"{det}__*.npz")))
            nees = np.array([np.load(f)["nees"] for f in files])
            n = len(nees)
            mean = nees.mean(axis=0)
            lo, hi = chi2.ppf([0.025, 0.975], 6 * n) / n
            rec = {k: r[k] for k in KEYS}
            rec.update(what=what, command=command, trajectories=n,
                       nees_frames_inside_95=float(np.mean((mean >= lo) & (mean <= hi))),
                       noise=summary.get("noise", {}).get(det))
            out["runs"][f"{name}/{det}"] = rec
            print(f"{name + '/' + det:24s} pos {rec['final_position_error_m_mean']:6.1f} "
                  f"(bound {rec['final_position_bound_m_mean']:6.1f})  vel "
                  f"{rec['final_velocity_error_m_s_mean']:5.2f} "
                  f"(bound {rec['final_velocity_bound_m_s_mean']:4.2f})  NEES "
                  f"{rec['nees_mean']:5.2f} inside {rec['nees_frames_inside_95']:.2f}  false "
                  f"{rec['false_match_rate']:.4f}")
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
