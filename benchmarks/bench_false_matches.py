"""Benchmark: what the closed loop's false matches are, and what a matcher change does to them.

Run: ``python -m benchmarks.bench_false_matches --cache DIR [--out PATH]`` (options below;
writes ``benchmarks/results/false_matches_train_shipped.json`` by default). Two stages:

1. **Record** (once per seed and detector, cached in ``--cache``): each frame of a trajectory of
   the default scenario (synthetic world unless ``--world real``) is rendered and detected as
   :func:`lunanet.sim.trial.run_trajectory_group` does it (same seeds, same sun-bias
   correction), and the detections, their true identities
   (:func:`lunanet.sim.truth.detection_truth_ids`) and the frame's true rims are stored. The
   detections do not depend on the navigator, so the closed loop can then be flown again in
   seconds.
2. **Replay**: a :class:`lunanet.nav.navigator.Navigator` configured as the trial's
   (``TrajectorySetup.navigator_config``), optionally with ``--match key=value`` overrides of
   :class:`lunanet.match.MatchConfig` (and ``--ekf key=value`` of
   :class:`lunanet.nav.ekf.EKFConfig`), flies the recorded frames; every accepted match is
   classified (:func:`classify_match`) and the false-match rate, correct matches per frame and
   final position error are printed per detector, with a table of the false matches by kind,
   by crater size and by frame (``--rows``: every classified match, JSON).

Seeds: ``--trajectories`` (the first trajectories from ``--first-seed`` whose ground track
keeps 3 deg off the held-out longitudes 75-105 E and 150-180 E,
:func:`benchmarks.bench_faults.clear_seeds`; default from 1000, away from the Monte Carlo's
seeds 0-99): training-region frames only, so that thresholds chosen here are not chosen on
the evaluation. ``--seeds`` names seeds explicitly (e.g. the Monte Carlo's, to classify its
false matches, not to tune on them).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lunanet.errors import ConfigError

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "false_matches_train_shipped.json"
KINDS = ("other_catalog", "background", "sloppy_radius", "sloppy_centre", "duplicate",
         "none")


def record(config, seed: int, detectors: list[str], cache: Path) -> dict[str, Path]:
    """Render and detect one trajectory for each detector (cached); the cache files."""
    from lunanet.detect.registry import run_detector
    from lunanet.nav.noise import remove_sun_bias
    from lunanet.render import apply_sensor, render_radiance
    from lunanet.sim.trial import TrajectorySetup, make_detector, sun_at
    from lunanet.sim.truth import MatchFrame, detection_truth_ids

    cache.mkdir(parents=True, exist_ok=True)
    tag = f"{config.world.kind}_f{config.frames}_s{seed}"
    paths = {d: cache / f"{tag}_{d}.pkl" for d in detectors}
    todo = [d for d in detectors if not paths[d].exists()]
    if not todo:
        return paths
    from lunanet.sim.trial import _TRUTH_DET

    setup = TrajectorySetup(config, seed)
    cam = setup.camera
    shape = (cam.height, cam.width)
    dets = {d: make_detector(d) for d in todo}
    sun_bias = {d: config.filter.noise_figures(d, setup.world_kind, config.match)
                .sun_bias_over_r for d in todo}
    frames: dict[str, list] = {d: [] for d in todo}
    for k, pose in enumerate(setup.poses):
        sun = sun_at(setup.sun_dir, pose.position)
        rs = setup.render_seed(k)
        rad = render_radiance(pose, cam, sun, world=setup.world, seed=rs)
        ft = MatchFrame(pose, np.asarray(rad.truth.ellipses).reshape(-1, 5),
                        np.asarray(rad.truth.catalog_id).reshape(-1), None)
        truth_seed = int(np.random.default_rng([seed, _TRUTH_DET, k]).integers(2**31))
        image = apply_sensor(rad, 1.0, seed=rs)
        for d in todo:
            found, origin = run_detector(
                dets[d], image, sun_azimuth_image_rad=rad.sun_azimuth_image_rad,
                truth_ellipses=ft.truth_ellipses, image_shape=shape, seed=truth_seed)
            found = remove_sun_bias(found, sun_bias[d], rad.sun_azimuth_image_rad)
            ids = detection_truth_ids(found, ft, shape, origin=origin)
            arr = np.array([e.as_array() for e in found], dtype=float).reshape(-1, 5)
            frames[d].append({"det": arr, "ids": ids, "truth_ell": ft.truth_ellipses,
                              "truth_id": ft.truth_catalog_id,
                              "origin": None if origin is None else np.asarray(origin)})
    for d in todo:
        with open(paths[d], "wb") as fh:
            pickle.dump({"seed": seed, "detector": d, "frames": frames[d]}, fh)
    return paths


def classify_match(m, det_row: np.ndarray, tid: int, frame: dict, all_ids: np.ndarray,
                   all_det: np.ndarray) -> dict:
    """The kind of one accepted match and its geometry.

    Kinds: ``correct``; ``other_catalog`` (the detection is another catalog crater: a swap);
    ``background`` (an uncatalogued crater); and, for a detection that is no true crater under
    the detector metric: ``sloppy_radius`` / ``sloppy_centre`` (on the matched crater's true rim
    under the loose rule, radius off by > 25 % / centre off by > max(2 px, 0.25 r)),
    ``duplicate`` (another detection of the frame is that crater under the metric: a second
    rim of one crater) or ``none`` (nothing there: a false detection or an arc).
    """
    from lunanet.sim.truth import MatchFrame, lies_on_crater_rim

    out = {"catalog_id": int(m.catalog_id), "r_det": float(np.sqrt(det_row[2] * det_row[3])),
           "r_exp": float(m.expected.radius), "tid": int(tid)}
    k = np.flatnonzero(frame["truth_id"] == m.catalog_id)
    if len(k):
        t = frame["truth_ell"][k[0]]
        rt = float(np.sqrt(t[2] * t[3]))
        out.update(r_true=rt, dc_px=float(np.hypot(det_row[0] - t[0], det_row[1] - t[1])),
                   dr_frac=float(out["r_det"] / rt - 1.0))
    else:
        out.update(r_true=None, dc_px=None, dr_frac=None)
    if tid == m.catalog_id:
        out["kind"] = "correct"
        return out
    if tid >= 0:
        out["kind"] = "other_catalog"
        return out
    if tid == -1:
        out["kind"] = "background"
        return out
    mf = MatchFrame(None, frame["truth_ell"], frame["truth_id"], None)
    if out["r_true"] is not None and lies_on_crater_rim(det_row, int(m.catalog_id), mf):
        out["kind"] = ("sloppy_radius" if abs(out["dr_frac"]) > 0.25 else "sloppy_centre")
        if np.any(all_ids == m.catalog_id):
            out["kind"] = "duplicate"
        return out
    out["kind"] = "duplicate" if np.any(all_ids == m.catalog_id) else "none"
    return out


def replay(config, seed: int, detector: str, path: Path, overrides: dict | None = None,
           nav_config=None, ekf_overrides: dict | None = None) -> dict:
    """Fly the recorded frames of one trajectory; per-frame figures and classified matches."""
    from lunanet.nav.navigator import Navigator
    from lunanet.sim.trial import _MATCH, TrajectorySetup, _Identifier, navigation_catalog

    with open(path, "rb") as fh:
        rec = pickle.load(fh)
    setup = TrajectorySetup(config, seed)
    cat = navigation_catalog(setup.world)
    cfg = setup.navigator_config(detector) if nav_config is None else nav_config
    if overrides:
        cfg = replace(cfg, match=replace(cfg.match, **overrides))
    if ekf_overrides:
        cfg = replace(cfg, ekf=replace(cfg.ekf, **ekf_overrides))
    nav = Navigator(setup.camera, cat, None, cfg, position=setup.x0_position,
                    velocity=setup.x0_velocity,
                    seed=int(np.random.default_rng([seed, _MATCH]).integers(2**31)),
                    identifier=_Identifier(cat))
    from lunanet.camera import Ellipse

    n = len(rec["frames"])
    pos_err = np.zeros(n)
    pos_sig = np.zeros(n)
    matched = np.zeros(n, int)
    correct = np.zeros(n, int)
    rows = []
    for k, fr in enumerate(rec["frames"]):
        accel = setup.accel_measured[k - 1] if k > 0 else np.zeros(3)
        dt = config.dt_s if k > 0 else 0.0
        found = [Ellipse.from_array(r) for r in fr["det"]]
        est = nav.step(None, accel, dt, setup.poses[k].R, detections=found,
                       altitude_m=setup.coarse_altitude_m(k))
        pos_err[k] = float(np.linalg.norm(est.position - setup.trajectory.position[k]))
        pos_sig[k] = float(np.sqrt(np.sum(est.position_sigma_m**2)))
        acc = set(est.accepted_ids)
        nis = {}
        if est.report is not None:
            nis = {i.catalog_id: i.nis for i in est.report.innovations}
        for m in est.matches:
            if int(m.catalog_id) not in acc:
                continue
            matched[k] += 1
            tid = int(fr["ids"][m.detection_index])
            row = classify_match(m, fr["det"][m.detection_index], tid, fr, fr["ids"], fr["det"])
            row.update(frame=k, seed=seed, method=est.match_result.method,
                       cost=float(m.cost), nis=float(nis.get(m.catalog_id, np.nan)),
                       residual_px=float(m.residual_px), pos_err_m=pos_err[k],
                       n_matches=len(est.matches),
                       off_x=float(m.detection.x - m.expected.x),
                       off_y=float(m.detection.y - m.expected.y))
            correct[k] += row["kind"] == "correct"
            rows.append(row)
    return {"seed": seed, "detector": detector, "pos_err": pos_err, "pos_sig": pos_sig,
            "matched": matched, "correct": correct, "rows": rows}


def summarise(runs: list[dict]) -> dict:
    """False-match rate, correct matches per frame, final position error, false kinds."""
    rows = [r for run in runs for r in run["rows"]]
    n_acc = len(rows)
    false = [r for r in rows if r["kind"] != "correct"]
    frames = sum(len(run["matched"]) for run in runs)
    kinds = {k: sum(r["kind"] == k for r in false) for k in KINDS}
    return {
        "trajectories": len(runs),
        "frames": frames,
        "accepted": n_acc,
        "false": len(false),
        "false_match_rate": len(false) / n_acc if n_acc else None,
        "correct_per_frame": (n_acc - len(false)) / frames if frames else 0.0,
        "final_pos_err_m_mean": float(np.mean([run["pos_err"][-1] for run in runs])),
        "pos_err_m_mean_over_frames": float(np.mean([run["pos_err"].mean() for run in runs])),
        "false_by_kind": kinds,
        "by_radius_px": _binned(rows, "r_exp", RADIUS_BINS_PX),
        "by_frame": _binned(rows, "frame", FRAME_BINS),
        "distinct_false_craters": len({(r["seed"], r["catalog_id"]) for r in false}),
        "per_trajectory": [
            {"seed": int(run["seed"]), "final_pos_err_m": float(run["pos_err"][-1]),
             "mean_pos_err_m": float(run["pos_err"].mean()),
             "accepted": int(run["matched"].sum()), "correct": int(run["correct"].sum())}
            for run in runs],
    }


RADIUS_BINS_PX = (0.0, 5.0, 8.0, 12.0, 20.0, 40.0, np.inf)
FRAME_BINS = (0, 10, 30, 60, 10**9)


def _binned(rows: list[dict], key: str, edges: tuple) -> list[dict]:
    """Accepted and false matches per bin of ``key`` (the predicted radius px, the frame)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = [r for r in rows if lo <= r[key] < hi]
        bad = [r for r in sel if r["kind"] != "correct"]
        out.append({"from": float(lo), "to": float(hi), "accepted": len(sel), "false": len(bad),
                    "false_by_kind": {k: sum(r["kind"] == k for r in bad) for k in KINDS
                                      if any(r["kind"] == k for r in bad)}})
    return out


def _parse_overrides(items: list[str], option: str = "--match") -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"{option} takes key=value; got {it!r}")
        k, v = it.split("=", 1)
        v = v.strip()
        out[k.strip()] = (v.lower() == "true") if v.lower() in ("true", "false") else (
            int(v) if v.lstrip("-").isdigit() else float(v))
    return out


def main(argv: list[str] | None = None) -> dict:
    from benchmarks.bench_faults import clear_seeds
    from lunanet.sim.scenario import ScenarioConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, required=True)
    ap.add_argument("--detectors", default="lunanet,trinary,truth")
    ap.add_argument("--trajectories", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--seeds", default="",
                    help="explicit comma-separated seeds instead of the training-region ones "
                         "(e.g. to classify, not to tune on, the Monte Carlo's 0-7)")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--world", default="synthetic")
    ap.add_argument("--match", nargs="*", default=[], help="MatchConfig overrides key=value")
    ap.add_argument("--ekf", nargs="*", default=[],
                    help="EKFConfig overrides key=value (e.g. gate_probability=0.99)")
    ap.add_argument("--rows", type=Path, help="write every classified match here (JSON)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    config = ScenarioConfig.from_dict(dict(frames=a.frames, world=a.world, init="perturbed"))
    seeds = ([int(x) for x in a.seeds.split(",") if x.strip()] if a.seeds
             else clear_seeds(config, a.first_seed, a.trajectories))
    detectors = [d.strip() for d in a.detectors.split(",") if d.strip()]
    overrides = _parse_overrides(a.match)
    ekf_overrides = _parse_overrides(a.ekf, "--ekf")
    t0 = time.time()
    res: dict = {"command": "python -m benchmarks.bench_false_matches "
                 + " ".join(sys.argv[1:] if argv is None else argv),
                 "seeds": seeds, "overrides": overrides, "ekf_overrides": ekf_overrides,
                 "world": a.world,
                 "frames_per_trajectory": a.frames, "by_detector": {}}
    all_rows = []
    paths = {s: record(config, s, detectors, a.cache) for s in seeds}
    for d in detectors:
        runs = [replay(config, s, d, paths[s][d], overrides, ekf_overrides=ekf_overrides)
                for s in seeds]
        res["by_detector"][d] = summarise(runs)
        all_rows.extend(dict(r, detector=d) for run in runs for r in run["rows"])
    res["seconds"] = time.time() - t0
    print(f"seeds {seeds} overrides {overrides} ekf {ekf_overrides}")
    print(f"{'detector':<9}{'frames':>7}{'acc':>6}{'false':>6}{'FMR':>8}{'ok/frame':>9}"
          f"{'final m':>9}{'mean m':>8}  false by kind")
    for d, s in res["by_detector"].items():
        fmr = "-" if s["false_match_rate"] is None else f"{s['false_match_rate']:.4f}"
        print(f"{d:<9}{s['frames']:>7}{s['accepted']:>6}{s['false']:>6}{fmr:>8}"
              f"{s['correct_per_frame']:>9.2f}{s['final_pos_err_m_mean']:>9.1f}"
              f"{s['pos_err_m_mean_over_frames']:>8.1f}  {s['false_by_kind']}")
        for key in ("by_radius_px", "by_frame"):
            cells = [f"{c['from']:g}-{c['to']:g}: {c['false']}/{c['accepted']}" for c in s[key]]
            print(f"{'':<9}false/accepted {key}: " + ", ".join(cells))
    from lunanet.files import atomic_write_text

    if a.rows:
        atomic_write_text(a.rows, json.dumps(all_rows, indent=1, default=float) + "\n")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out, json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
