"""Benchmark: milliseconds per simulated 256 x 256 frame on one thread.

Run: ``python -m benchmarks.bench_render [--trajectories 3] [--frames 40] [--out PATH]``.
Writes ``benchmarks/results/bench_render.json`` and prints a table.

Frames follow random default-scenario trajectories (80-120 km, one frame per 2.5 s, sun 15-45
deg at a random azimuth). Each trajectory is rendered twice on a fresh world
(:func:`lunanet.bench.render_passes`): the first pass includes the one-time generation of
background-crater tiles along the track (what a Monte Carlo trajectory pays), the second pass
is the steady state (tiles cached; the suite's ``render_ms``). Wall time and process CPU time
are both recorded, since the machine may be shared; the first frame of the run is a warm-up
and is not counted.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from lunanet.bench import machine_info, pinned_threads, render_passes
from lunanet.camera import Camera, nadir_pose
from lunanet.catalog import load_catalog
from lunanet.files import atomic_write_text
from lunanet.orbit import circular_orbit_state, propagate, sample_initial_conditions
from lunanet.render import Sun
from lunanet.world import World

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_render.json"


def tracks(n_traj: int, n_frames: int, seed: int) -> list[tuple[list, Sun]]:
    """``n_traj`` default-scenario ground tracks of ``n_frames`` nadir poses, with their suns."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_traj):
        r0, v0 = circular_orbit_state(sample_initial_conditions(seed + 100 + k))
        traj = propagate(r0, v0, n_frames=n_frames, dt=2.5)
        sun = Sun(float(rng.uniform(15, 45)), float(rng.uniform(0, 360)))
        out.append(([nadir_pose(traj.position[i], traj.velocity[i]) for i in range(n_frames)],
                    sun))
    return out


def run(n_traj: int = 3, n_frames: int = 40, seed: int = 0) -> dict:
    cam = Camera()
    world = World(load_catalog(), seed=0)
    with pinned_threads(1) as threads:
        passes = render_passes(tracks(n_traj, n_frames, seed), cam,
                               [("first_visit", world), ("steady", world)])
    return {
        "camera": f"{cam.width}x{cam.height}, fov {cam.fov_deg} deg",
        "trajectories": n_traj,
        "frames_per_trajectory": n_frames,
        "seed": seed,
        "threads": threads,
        "load_average_1min_at_end": os.getloadavg()[0],
        "machine": machine_info(),
        **passes,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="ms per simulated frame, one thread")
    ap.add_argument("--trajectories", type=int, default=3)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    res = run(args.trajectories, args.frames, args.seed)
    atomic_write_text(args.out, json.dumps(res, indent=2) + "\n")
    print(f"{'pass':<12}{'clock':<6}{'median ms':>10}{'p10':>8}{'p90':>8}{'max':>8}{'n':>5}")
    for name in ("first_visit", "steady"):
        s = res[name]
        print(f"{name:<12}{'wall':<6}{s['median_ms']:>10.1f}{s['p10_ms']:>8.1f}"
              f"{s['p90_ms']:>8.1f}{s['max_ms']:>8.1f}{s['n']:>5}")
        print(f"{name:<12}{'cpu':<6}{s['cpu_median_ms']:>10.1f}{s['cpu_p10_ms']:>8.1f}"
              f"{s['cpu_p90_ms']:>8.1f}{'':>8}{s['n']:>5}")
    st = res["steady"]
    print(f"steady split (wall medians): render_radiance {st['radiance_ms']['median_ms']:.1f} ms, "
          f"apply_sensor {st['sensor_ms']['median_ms']:.1f} ms; "
          f"{st['truth_craters_per_frame_mean']:.0f} truth craters/frame "
          f"({st['catalog_craters_per_frame_mean']:.1f} catalogued); load average "
          f"{res['load_average_1min_at_end']:.1f} on {res['machine']['cores']} cores; "
          f"written {args.out}")
    return res


if __name__ == "__main__":
    main()
