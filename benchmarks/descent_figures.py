"""Figures of the descent, for a user who must decide whether to trust it (issue 27 item 4).

Reads the outputs of the existing CLI (it changes nothing in the package) and writes PNGs and
one JSON of the plotted numbers to ``docs/results/descent/``:

1. ``descent_error_vs_altitude.png``: a ``lunanet montecarlo --trajectory descent`` run folder
   (``--run-dir``): per frame, the position error and the filter's 3-sigma
   (``3 sqrt(trace P_pos)``, as ``lunanet navigate`` reports it) against altitude, per
   detector, and the craters fused per frame (``craters_matched``) against altitude. The
   records hold no altitude; it is recomputed from the descent elements each trial records
   (``meta["trajectory"]``) with the same two-body propagation the trial flew
   (``lunanet.orbit.descent_orbit_state`` + ``propagate``), checked against the recorded
   first and last altitudes.
2. ``attitude_noise.png``: final position error against star-tracker white noise, from
   ``lunanet navigate --json`` files (``--attitude-dir``; ``--run-attitude`` flies them:
   ``lunanet navigate --world real --map auto --trajectory descent --init perturbed
   --detector lunanet --attitude-noise-deg N --attitude-bias-deg 0.02 --seed S``), with the
   PCRB (``final_position_bound_m``) and the filter's 3-sigma.
3. ``off_nadir.png``: final position error against off-nadir angle from
   ``benchmarks/results/bench_oblique_navigate.json`` (a colleague's runs, not re-flown).

Usage (from the repository root, the environment as in docs/results/descent/README.md)::

    PYTHONPATH=.:src python -m benchmarks.descent_figures --run-dir runs/descent-fig \\
        --attitude-dir docs/results/descent/attitude [--run-attitude --seeds 1,2 --frames N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "descent"
OBLIQUE_JSON = ROOT / "benchmarks" / "results" / "bench_oblique_navigate.json"
NOISES_DEG = (0.0, 0.01, 0.05, 0.1)
BIAS_DEG = 0.02
COLOURS = {"lunanet": "tab:blue", "trinary": "tab:orange", "truth": "tab:green"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# -- 1. the descent run ---------------------------------------------------------------------------

def descent_altitudes_km(result, config) -> np.ndarray:
    """Per-frame altitude (km above the 1737.4 km sphere) of a descent trial, re-flown from
    its recorded elements exactly as :func:`lunanet.sim.descent.plan_descent` flies them."""
    from lunanet import moon
    from lunanet.orbit import DescentConditions, descent_orbit_state, propagate

    tr = result.meta["trajectory"]
    dc = DescentConditions(tr["apoapsis_alt_km"], tr["periapsis_alt_km"],
                           tr["periapsis_lat_deg"], tr["periapsis_lon_deg"], tr["heading_deg"],
                           tr["duration_s"])
    r0, v0 = descent_orbit_state(dc)
    kw = {"j2": 0.0} if tr.get("two_body", True) else {}
    traj = propagate(r0, v0, n_frames=result.frames, dt=float(config.dt_s), **kw)
    alt = (np.linalg.norm(traj.position, axis=1) - moon.RADIUS_M) / 1e3
    if not (abs(alt[0] - tr["first_alt_km"]) < 1e-3 and abs(alt[-1] - tr["last_alt_km"]) < 1e-3):
        raise RuntimeError(f"re-flown altitudes {alt[0]:.4f} / {alt[-1]:.4f} km differ from the "
                           f"record's {tr['first_alt_km']:.4f} / {tr['last_alt_km']:.4f} km")
    return alt


def load_descent(run_dir: Path) -> tuple[list[dict], dict]:
    from lunanet.sim.persistence import RunStore

    store = RunStore.open_existing(run_dir)
    cfg = store.config
    done, damaged = store.scan()
    if damaged:
        print(f"warning: damaged trials left out: {sorted(damaged)}", file=sys.stderr)
    rows = []
    for key in sorted(done, key=str):
        r = done[key]
        alt = descent_altitudes_km(r, cfg)
        err = r.position_error_norm_m
        sig3 = 3.0 * np.sqrt(np.sum(r.position_sigma_m ** 2, axis=1))
        rows.append({"detector": r.detector, "seed": int(r.seed), "brightness": r.brightness,
                     "alt_km": alt, "err_m": err, "sig3_m": sig3,
                     "pcrb_m": np.asarray(r.bound_position_rms_m, dtype=float),
                     "matched": np.asarray(r.craters_matched, dtype=float),
                     "false": np.asarray(r.false_matches, dtype=float),
                     "trajectory": r.meta["trajectory"]})
    info = {"run_dir": str(run_dir), "frames": int(cfg.frames), "dt_s": float(cfg.dt_s),
            "map": str(getattr(getattr(cfg, "map", None), "source", "?")),
            "world": str(cfg.world.kind)}
    return rows, info


def _bands(alt_edges, rows, field):
    """Per altitude band: mean over trials of the per-frame value (NaNs skipped)."""
    out = []
    for lo, hi in zip(alt_edges[:-1], alt_edges[1:], strict=True):
        vals = np.concatenate([r[field][(r["alt_km"] >= lo) & (r["alt_km"] < hi)] for r in rows])
        vals = vals[np.isfinite(vals)]
        out.append(float(np.mean(vals)) if len(vals) else None)
    return out


def descent_summary(rows: list[dict]) -> dict:
    dets = sorted({r["detector"] for r in rows})
    lo = np.floor(min(float(np.min(r["alt_km"])) for r in rows))
    hi = np.floor(max(float(np.max(r["alt_km"])) for r in rows)) + 1.0
    edges = [float(e) for e in np.arange(lo, hi + 0.5, 1.0)]  # 1 km bands
    out: dict = {"altitude_bands_km": [[a, b] for a, b in zip(edges[:-1], edges[1:],
                                                                  strict=True)],
                 "detectors": {}}
    for d in dets:
        rs = [r for r in rows if r["detector"] == d]
        fin = [float(r["err_m"][-1]) for r in rs]
        out["detectors"][d] = {
            "trials": len(rs), "seeds": [r["seed"] for r in rs],
            "final_position_error_m": fin,
            "final_position_error_m_mean": float(np.mean(fin)),
            "final_position_3sigma_m": [float(r["sig3_m"][-1]) for r in rs],
            "final_pcrb_rms_m": [float(r["pcrb_m"][-1]) for r in rs],
            "final_error_inside_3sigma": [bool(r["err_m"][-1] <= r["sig3_m"][-1]) for r in rs],
            "share_of_frames_error_inside_3sigma": float(np.mean(np.concatenate(
                [r["err_m"] <= r["sig3_m"] for r in rs]))),
            "craters_per_frame_mean": float(np.mean(np.concatenate([r["matched"] for r in rs]))),
            "false_matches_total": int(sum(np.sum(r["false"]) for r in rs)),
            "band_error_m_mean": _bands(edges, rs, "err_m"),
            "band_3sigma_m_mean": _bands(edges, rs, "sig3_m"),
            "band_craters_per_frame_mean": _bands(edges, rs, "matched"),
            "first_alt_km": [r["trajectory"]["first_alt_km"] for r in rs],
            "last_alt_km": [r["trajectory"]["last_alt_km"] for r in rs],
            "periapsis_lat_lon_deg": [[r["trajectory"]["periapsis_lat_deg"],
                                       r["trajectory"]["periapsis_lon_deg"]] for r in rs],
        }
    return out


def plot_descent(rows: list[dict], info: dict, path: Path) -> None:
    """Per detector: every trajectory's error (solid) and 3-sigma (dashed), thin, with the RMS
    error and mean 3-sigma over the trajectories, thick (every descent flies the same altitude
    profile, frame by frame); then craters fused per frame, mean and min-max per detector."""
    plt = _plt()
    dets = sorted({r["detector"] for r in rows})
    n_traj = len({r["seed"] for r in rows})
    fig, axes = plt.subplots(len(dets) + 1, 1, figsize=(8, 3.3 * (len(dets) + 1)), sharex=True)
    for ax, d in zip(axes, dets, strict=False):
        rs = [r for r in rows if r["detector"] == d]
        c = COLOURS.get(d, "k")
        for i, r in enumerate(rs):
            ax.plot(r["alt_km"], r["err_m"], color=c, lw=0.6, alpha=0.45,
                    label="position error, one line per trajectory" if i == 0 else None)
            ax.plot(r["alt_km"], r["sig3_m"], color="0.4", lw=0.6, ls="--", alpha=0.45,
                    label="filter 3-sigma, one line per trajectory" if i == 0 else None)
        alt = rs[0]["alt_km"]
        if all(len(r["alt_km"]) == len(alt) and np.allclose(r["alt_km"], alt, atol=1e-3)
               for r in rs):
            err = np.array([r["err_m"] for r in rs])
            sig = np.array([r["sig3_m"] for r in rs])
            pcrb = np.array([r["pcrb_m"] for r in rs])
            ax.plot(alt, np.sqrt(np.nanmean(err ** 2, axis=0)), color=c, lw=2.0,
                    label=f"RMS error over the {len(rs)} trajectories")
            ax.plot(alt, np.nanmean(sig, axis=0), color="k", lw=1.6, ls="--",
                    label="mean filter 3-sigma")
            ax.plot(alt, np.sqrt(np.nanmean(pcrb ** 2, axis=0)), color="k", lw=1.2, ls=":",
                    label="PCRB (RMS over trajectories)")
        ax.set_yscale("log")
        ax.set_ylabel("position error / bound (m)")
        ax.set_title(f"{d}: position error and 3-sigma bound (n = {len(rs)} trajectories)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    ax = axes[-1]
    for d in dets:
        rs = [r for r in rows if r["detector"] == d]
        c = COLOURS.get(d, "k")
        alt = rs[0]["alt_km"]
        m = np.array([r["matched"] for r in rs])
        ax.fill_between(alt, m.min(axis=0), m.max(axis=0), color=c, alpha=0.2,
                        label=f"{d}: min-max over {len(rs)} trajectories")
        ax.plot(alt, m.mean(axis=0), color=c, lw=1.5, label=f"{d}: mean")
    ax.set_ylabel("craters fused per frame")
    ax.set_xlabel("altitude above the 1737.4 km sphere (km); the descent runs left to right")
    ax.set_title("craters fused per frame (all LU1319381: the descent is flown only "
                 "over its coverage)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.invert_xaxis()  # the descent runs left to right
    fig.suptitle(f"Descent, real terrain (GLD100), map {info['map']}, init perturbed, "
                 f"{info['frames']} frames x {info['dt_s']:g} s, n = {n_traj} trajectories "
                 "per detector", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- 2. attitude noise ----------------------------------------------------------------------------

def attitude_command(noise: float, seed: int, json_path: Path, frames: int | None) -> list[str]:
    cmd = [sys.executable, "-m", "lunanet", "navigate", "--world", "real", "--map", "auto",
           "--trajectory", "descent", "--init", "perturbed", "--detector", "lunanet",
           "--attitude-noise-deg", f"{noise:g}", "--attitude-bias-deg", f"{BIAS_DEG:g}",
           "--seed", str(seed), "--json", str(json_path), "--quiet"]
    if frames is not None:
        cmd += ["--frames", str(frames)]
    return cmd


def run_attitude(out_dir: Path, seeds: list[int], frames: int | None) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for noise in NOISES_DEG:
        for seed in seeds:
            p = out_dir / f"noise{noise:g}_seed{seed}.json"
            if p.exists():
                continue
            cmd = attitude_command(noise, seed, p, frames)
            print(" ".join(cmd[1:]), flush=True)
            subprocess.run(cmd, check=True, env=os.environ.copy())


def load_attitude(att_dir: Path) -> list[dict]:
    rows = []
    for p in sorted(att_dir.glob("noise*_seed*.json")):
        d = json.loads(p.read_text())
        rows.append({"noise_deg": float(d["attitude"]["true"]["noise_sigma_deg"]),
                     "bias_deg": float(d["attitude"]["true"]["bias_sigma_deg"]),
                     "seed": int(d["seed"]), "frames": int(d["frames"]),
                     "final_position_error_m": d["final_position_error_m"],
                     "final_position_bound_m": d["final_position_bound_m"],
                     "final_position_3sigma_m": d.get("final_position_3sigma_m"),
                     "craters_per_frame": d["craters_per_frame"],
                     "false_matches": d["false_matches"],
                     "final_altitude_km": d.get("final_altitude_km"),
                     "last_quarter_rms_over_pcrb": d.get("last_quarter_rms_over_pcrb"),
                     "nees_mean": d.get("nees_mean"),
                     "true_bias_deg": d["attitude"]["true"].get("bias_deg"),
                     "estimated_bias_deg": d["attitude"].get("estimated_bias_deg"),
                     "file": p.name})
    return rows


def plot_attitude(rows: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    noises = sorted({r["noise_deg"] for r in rows})
    x = {n: i for i, n in enumerate(noises)}
    seeds = sorted({r["seed"] for r in rows})
    for j, s in enumerate(seeds):
        rs = sorted((r for r in rows if r["seed"] == s), key=lambda r: r["noise_deg"])
        xs = [x[r["noise_deg"]] + (j - (len(seeds) - 1) / 2) * 0.08 for r in rs]
        ax.plot(xs, [r["final_position_error_m"] for r in rs], "o", color=plt.cm.tab10(j),
                label=f"seed {s}: final position error")
        ax.plot(xs, [r["final_position_bound_m"] for r in rs], "_", ms=14, mew=2,
                color=plt.cm.tab10(j), label=f"seed {s}: PCRB (RMS)")
        if all(r["final_position_3sigma_m"] is not None for r in rs):
            ax.plot(xs, [r["final_position_3sigma_m"] for r in rs], "v", mfc="none",
                    color=plt.cm.tab10(j), label=f"seed {s}: filter 3-sigma")
    means = [float(np.mean([r["final_position_error_m"] for r in rows if r["noise_deg"] == n]))
             for n in noises]
    ax.plot(range(len(noises)), means, "k-", lw=1, label="mean final error")
    ax.set_xticks(range(len(noises)), [f"{n:g}" for n in noises])
    ax.set_yscale("log")
    ax.set_xlabel(f"star-tracker white noise, 1-sigma per axis (deg); bias {BIAS_DEG:g} deg")
    ax.set_ylabel("final position error / bound (m)")
    frames = sorted({r["frames"] for r in rows})
    ax.set_title(f"Descent, LunaNet: final error vs attitude noise (n = {len(seeds)} seeds "
                 f"per setting, {'/'.join(map(str, frames))} frames)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi * 3.0)  # room for the legend above the points
    ax.legend(fontsize=7, ncol=3, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- 3. off-nadir ---------------------------------------------------------------------------------

def load_oblique(path: Path, extra_dir: Path | None) -> tuple[list[dict], str]:
    d = json.loads(path.read_text())
    rows = [dict(r, source=path.name) for r in d["runs"]]
    if extra_dir is not None and extra_dir.exists():
        for p in sorted(extra_dir.glob("*.json")):
            e = json.loads(p.read_text())
            rows.append({"detector": e["detector"], "seed": int(e["seed"]),
                         "off_nadir_deg": float(e.get("camera", {}).get("off_nadir_deg", 0.0)),
                         "final_position_error_m": e["final_position_error_m"],
                         "final_position_bound_m": e["final_position_bound_m"],
                         "craters_per_frame": e["craters_per_frame"],
                         "false_matches": e["false_matches"], "source": p.name})
    return rows, d.get("command", "")


def plot_oblique(rows: list[dict], path: Path) -> dict:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    summary: dict = {}
    dets = sorted({r["detector"] for r in rows})
    for k, det in enumerate(dets):
        rs = [r for r in rows if r["detector"] == det]
        tilts = sorted({float(r["off_nadir_deg"]) for r in rs})
        off = (k - (len(dets) - 1) / 2) * 1.2
        c = COLOURS.get(det, "k")
        for t in tilts:
            e = [r["final_position_error_m"] for r in rs if float(r["off_nadir_deg"]) == t]
            b = [r["final_position_bound_m"] for r in rs if float(r["off_nadir_deg"]) == t]
            ax.plot([t + off] * len(e), e, "o", color=c, alpha=0.45, ms=4)
            summary.setdefault(det, {})[f"{t:g}"] = {
                "n": len(e), "final_position_error_m_mean": float(np.mean(e)),
                "final_position_error_m_median": float(np.median(e)),
                "final_position_bound_m_mean": float(np.mean(b))}
        m = [summary[det][f"{t:g}"]["final_position_error_m_mean"] for t in tilts]
        bm = [summary[det][f"{t:g}"]["final_position_bound_m_mean"] for t in tilts]
        n = sorted({summary[det][f"{t:g}"]["n"] for t in tilts})
        ax.plot([t + off for t in tilts], m, "-s", color=c,
                label=f"{det}: mean final error (n = {'/'.join(map(str, n))} per tilt)")
        ax.plot([t + off for t in tilts], bm, ":", color=c, label=f"{det}: mean PCRB (RMS)")
    ax.set_xlabel("camera off-nadir angle (deg)")
    ax.set_yscale("log")
    ax.set_ylabel("final position error (m), log scale")
    ax.set_xticks(sorted({float(r["off_nadir_deg"]) for r in rows}))
    ns = ", ".join(f"{d}: {len({r['seed'] for r in rows if r['detector'] == d})}"
                   for d in dets)
    ax.set_title(f"80-frame orbit at <= 25 deg latitude, real terrain, init truth: final error "
                 f"vs tilt\n(n = seeds per tilt; {ns})", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", type=Path, default=None, help="montecarlo descent run folder")
    ap.add_argument("--attitude-dir", type=Path, default=OUT / "attitude")
    ap.add_argument("--run-attitude", action="store_true", help="fly the missing navigate runs")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--frames", type=int, default=None, help="navigate --frames (default 240)")
    ap.add_argument("--oblique-json", type=Path, default=OBLIQUE_JSON)
    ap.add_argument("--oblique-extra-dir", type=Path, default=OUT / "oblique")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    summary_path = a.out / "descent_figures.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if a.run_dir is not None:
        rows, info = load_descent(a.run_dir)
        plot_descent(rows, info, a.out / "descent_error_vs_altitude.png")
        summary["descent"] = {**info, **descent_summary(rows)}
    if a.run_attitude:
        run_attitude(a.attitude_dir, [int(s) for s in a.seeds.split(",")], a.frames)
    if a.attitude_dir.exists() and any(a.attitude_dir.glob("noise*_seed*.json")):
        att = load_attitude(a.attitude_dir)
        plot_attitude(att, a.out / "attitude_noise.png")
        summary["attitude_noise"] = att
    ob, cmd = load_oblique(a.oblique_json, a.oblique_extra_dir)
    summary["off_nadir"] = {"source": str(a.oblique_json.relative_to(ROOT)), "command": cmd,
                            "by_detector_and_tilt": plot_oblique(ob, a.out / "off_nadir.png")}
    summary_path.write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "attitude_noise"}, indent=1)[:6000])


if __name__ == "__main__":
    main()
