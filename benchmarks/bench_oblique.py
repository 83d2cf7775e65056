"""Detection quality of oblique views: the same ground seen at 0, 30 and 45 deg off nadir.

    LUNANET_DEM_DIR=../shared/data/real/gld100_dem python -m benchmarks.bench_oblique \
        --world real --places 12 --seed 1 --tilts 0,30,45 \
        --json benchmarks/results/bench_oblique_real.json

For each of ``--places`` seeded places of the held-out band (east longitude 155-175 deg,
latitude -25..25 deg, heading within 30 deg of north or south so that the tilt looks along
the band) and a seeded sun (elevation 15-45 deg, any azimuth), the camera is put at
``--alt-km`` with its boresight on the place's ground point, tilted by each angle along its
track (``off_nadir_azimuth_deg = 0``), so every tilt looks at the same ground at the image
centre, in the same light. The frame (:func:`lunanet.render.render_frame`) is detected by
LunaNet three ways: ``rectified`` (with the frame's :class:`lunanet.camera.SurfaceView`: on
the rectified view of an oblique frame, :mod:`lunanet.detect.rectify`, what an oblique trial
runs; at nadir the same as ``view``), ``view`` (on the frame, with the view's
foreshortening-aware ellipse limit) and ``plain`` (no view: the paper's 15 % image rule, what
a nadir trial runs), all scored against the frame's truth
(:func:`lunanet.detect.metrics.match_detections`,
the rules of ``lunanet evaluate-detector``). At 45 deg the far side of a 70 deg frame reaches
the limb, ~19 deg of arc away, so part of it may lie outside the held-out band.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from lunanet import moon
from lunanet.camera import Camera, Pose, SurfaceView, oblique_pose
from lunanet.detect.metrics import aggregate_matches, match_detections
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_oblique.json"


def pose_looking_at(ground_unit: np.ndarray, heading_unit: np.ndarray, alt_m: float,
                    tilt_deg: float) -> Pose:
    """A camera ``alt_m`` above the sphere, behind ``ground_unit`` along ``-heading_unit``
    (a unit tangent there), tilted forward by ``tilt_deg`` so that its boresight meets the
    ground point."""
    rho = moon.RADIUS_M + alt_m
    g = ground_unit * moon.RADIUS_M

    def place(phi):
        p = rho * (np.cos(phi) * ground_unit - np.sin(phi) * heading_unit)
        v = np.cos(phi) * heading_unit + np.sin(phi) * ground_unit
        return p, v

    def off(phi):
        p, _ = place(phi)
        los = (g - p) / np.linalg.norm(g - p)
        return np.degrees(np.arccos(np.clip(los @ (-p / rho), -1, 1))) - tilt_deg

    phi = 0.0 if tilt_deg == 0 else brentq(off, 0.0, np.arccos(moon.RADIUS_M / rho) * 0.999)
    p, v = place(phi)
    return oblique_pose(p, v, tilt_deg, 0.0)


def draw_places(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng([seed, 0x0B1])
    out = []
    for _ in range(n):
        out.append({"lat_deg": float(rng.uniform(-25, 25)), "lon_deg": float(rng.uniform(155, 175)),
                    "heading_deg": float(rng.choice([0.0, 180.0]) + rng.uniform(-30, 30)),
                    "sun_el_deg": float(rng.uniform(15, 45)),
                    "sun_az_deg": float(rng.uniform(0, 360))})
    return out


def main(argv: list[str] | None = None) -> None:
    from lunanet.detect.registry import get_detector
    from lunanet.render import Sun, render_frame
    from lunanet.world import make_world

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="real")
    ap.add_argument("--places", type=int, default=12)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tilts", default="0,30,45")
    ap.add_argument("--alt-km", type=float, default=100.0)
    ap.add_argument("--max-stretch", type=float, default=1.5,
                    help="rectified canvas, at most this many times the frame's size")
    ap.add_argument("--modes", default="rectified,view,plain")
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    tilts = [float(t) for t in a.tilts.split(",")]
    world = make_world(a.world, seed=0)
    cam = Camera()
    det = get_detector("lunanet")
    det.rectify_max_stretch = a.max_stretch
    places = draw_places(a.places, a.seed)
    modes = tuple(m for m in ("rectified", "view", "plain") if m in a.modes.split(","))
    per = {t: {m: [] for m in modes} for t in tilts}
    rows = []
    for k, pl in enumerate(places):
        lat, lon = np.radians(pl["lat_deg"]), np.radians(pl["lon_deg"])
        east, north, up = moon.enu_frame(lat, lon)
        hd = np.radians(pl["heading_deg"])
        heading = np.sin(hd) * east + np.cos(hd) * north
        for t in tilts:
            pose = pose_looking_at(up, heading, a.alt_km * 1e3, t)
            t0 = time.perf_counter()
            fr = render_frame(pose, cam, Sun(pl["sun_el_deg"], pl["sun_az_deg"]), world=world,
                              seed=k)
            t_render = time.perf_counter() - t0
            view = SurfaceView(cam, pose)
            for mode, kw, rect in (("rectified", {"view": view}, True),
                                   ("view", {"view": view}, False), ("plain", {}, False)):
                if mode not in modes:
                    continue
                det.rectify_oblique = rect
                found = det.detect(fr.image, **kw)
                m = match_detections(found, fr.truth.ellipses, fr.truth.catalog_id,
                                     fr.image.shape[:2])
                per[t][mode].append(m)
                s = aggregate_matches([m])
                rows.append({"place": k, "tilt_deg": t, "mode": mode,
                             "truth": len(fr.truth.ellipses),
                             "detections": len(found), "precision": s.precision,
                             "recall": s.recall, "f1": s.f1, "render_s": t_render})
        print(f"place {k + 1}/{len(places)} done", flush=True)
    summary = {}
    for t in tilts:
        for mode in modes:
            s = aggregate_matches(per[t][mode])
            summary[f"{t:g}/{mode}"] = {"precision": s.precision, "recall": s.recall,
                                        "f1": s.f1}
    base = summary[f"{tilts[0]:g}/{modes[-1]}"]["f1"]
    print(f"{'tilt':>5} {'mode':>9} {'P':>6} {'R':>6} {'F1':>6} {'F1/nadir':>8}")
    for key, s in summary.items():
        t, mode = key.split("/")
        print(f"{t:>5} {mode:>9} {s['precision']:6.3f} {s['recall']:6.3f} {s['f1']:6.3f} "
              f"{s['f1'] / base if base else float('nan'):8.3f}")
    out = {"world": a.world, "max_stretch": a.max_stretch, "places": places,
           "tilts_deg": tilts, "alt_km": a.alt_km,
           "seed": a.seed, "summary": summary, "frames": rows}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.json, json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
