"""Benchmark: filter consistency over time in a Monte Carlo run folder (NEES at every frame).

Run: ``python -m benchmarks.nees_over_time RUN_DIR [--trajectories 20] [--out PATH]``
(``RUN_DIR`` is the ``--out`` of ``lunanet montecarlo``). For each detector and brightness of
the run, the 6-D NEES of each trial (``trials/*.npz``, key ``nees``) is averaged over the first
``--trajectories`` trajectories (by seed) at every frame after the first; for ``N`` runs of a
consistent filter that mean is ``chi2(6 N) / N`` (Bar-Shalom, Li & Kirubarajan 2001, sec.
5.4.2), and issue 15's target is the mean inside its two-sided 95 % interval on at least 80 % of
the frames over 20 trajectories. Prints the share of frames inside, above and below, and writes
them as JSON (``--out``, default ``RUN_DIR/nees_over_time.json``), with the share of single
(trajectory, frame) NEES values inside the one-run ``chi2(6)`` 95 % interval.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from benchmarks import run_main
from lunanet.errors import ConfigError

_TRIAL = re.compile(r"^(?P<det>[a-z]+)__b(?P<b>\d+p\d+)__s(?P<seed>\d+)\.npz$")


def nees_over_time(run_dir: Path, trajectories: int = 20, dof: int = 6) -> list[dict]:
    """Per detector and brightness: the share of frames whose mean NEES is inside its 95 %
    interval, above it and below it, over the first ``trajectories`` seeds."""
    files = sorted((run_dir / "trials").glob("*.npz")) if (run_dir / "trials").is_dir() else []
    groups: dict[tuple[str, str], list[tuple[int, Path]]] = {}
    for f in files:
        m = _TRIAL.match(f.name)
        if m:
            groups.setdefault((m["det"], m["b"]), []).append((int(m["seed"]), f))
    if not groups:
        raise ConfigError(f"{run_dir} holds no Monte Carlo trials (trials/<detector>__b<b>__s"
                          "<seed>.npz); give the --out folder of lunanet montecarlo")
    rows = []
    for (det, b), items in sorted(groups.items()):
        chosen = [f for _, f in sorted(items)[:trajectories]]
        nees = np.array([np.load(f)["nees"] for f in chosen], dtype=float)
        n = len(chosen)
        mean = np.nanmean(nees, axis=0)[1:]  # frame 0: the start, before any update
        lo, hi = chi2.ppf(0.025, dof * n) / n, chi2.ppf(0.975, dof * n) / n
        ok = np.isfinite(mean)
        rows.append({
            "detector": det, "brightness": float(b.replace("p", ".")), "trajectories": n,
            "frames": int(ok.sum()), "interval": [float(lo), float(hi)],
            "mean_nees": float(np.mean(mean[ok])),
            "inside_fraction": float(np.mean((mean[ok] >= lo) & (mean[ok] <= hi))),
            "above_fraction": float(np.mean(mean[ok] > hi)),
            "below_fraction": float(np.mean(mean[ok] < lo)),
            # every (trajectory, frame) NEES against the single-run chi2(dof) 95 % interval
            "single_interval": [float(chi2.ppf(0.025, dof)), float(chi2.ppf(0.975, dof))],
            "single_inside_fraction": _inside(nees[:, 1:], chi2.ppf(0.025, dof),
                                              chi2.ppf(0.975, dof)),
        })
    return rows


def _inside(values: np.ndarray, lo: float, hi: float) -> float:
    v = values[np.isfinite(values)]
    return float(np.mean((v >= lo) & (v <= hi))) if len(v) else float("nan")


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.trajectories < 1:
        raise ConfigError(f"--trajectories must be >= 1; got {a.trajectories}")
    rows = nees_over_time(a.run_dir, a.trajectories)
    print(f"{'detector':<9}{'bright.':>8}{'traj':>6}{'mean NEES':>10}{'inside':>8}{'above':>7}"
          f"{'below':>7}  95 % interval  (single frames inside chi2(6) 95 %)")
    for r in rows:
        print(f"{r['detector']:<9}{r['brightness']:>8.1f}{r['trajectories']:>6}"
              f"{r['mean_nees']:>10.2f}{100 * r['inside_fraction']:>7.0f}%"
              f"{100 * r['above_fraction']:>6.0f}%{100 * r['below_fraction']:>6.0f}%"
              f"  [{r['interval'][0]:.2f}, {r['interval'][1]:.2f}]"
              f"  ({100 * r['single_inside_fraction']:.0f}%)")
    from lunanet.files import atomic_write_text

    out = a.out or a.run_dir / "nees_over_time.json"
    atomic_write_text(out, json.dumps({"run": str(a.run_dir), "rows": rows}, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    run_main(main)
