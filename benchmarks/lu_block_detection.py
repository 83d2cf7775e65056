"""Detection on a GLD100 256 px/deg block against complete LU1319381 truth.

    LUNANET_REAL_DIR=../shared/data/real python -m benchmarks.lu_block_detection \
        --dem-dir DIR --block S15_N00_W075_W060 --gsd 120,500 --sun 30 \
        --weights shipped,.train/lu8/export.pt --json benchmarks/results/lu_block_val.json

Frames are renders of the real-terrain world (``DIR`` holds the 64 px/deg bands and the block)
centred so that the whole footprint lies inside the block, on the ``auto`` map: the truth is
every LU crater of 1 km and more (complete there), so precision is measurable down to small
rims. LU craters smaller than the DEM shows (4.7 km: the blocks hold no more relief than the 64
px/deg bands, ``lunanet.render.dem.GLD100_256PPD_DETAIL_FACTOR``) are drawn by the renderer from
its crater profile at their catalog place; the larger ones are the DEM's own. Recall counts true
rims of at least ``--min-radius-px`` (4 px); a detection that matches any true rim is a true
positive. Each weights file is scored single-scale and with the shipped image pyramid, at its
own stored threshold.

The test block (``N00_N15_E075_E090``) is refused unless ``--test`` is given: it is read once,
after the choice (the model card says when).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lunanet.errors import ConfigError
from lunanet.files import atomic_write_text

TEST_BLOCK = "N00_N15_E075_E090"
SIGN = {"S": -1.0, "N": 1.0, "W": -1.0, "E": 1.0}


def block_bounds(name: str) -> tuple[float, float, float, float]:
    """``(lat_min, lat_max, lon_min, lon_max)`` of a block name such as ``S15_N00_W075_W060``."""
    try:
        a, b, c, d = name.split("_")
        lat0, lat1 = SIGN[a[0]] * float(a[1:]), SIGN[b[0]] * float(b[1:])
        lon0, lon1 = SIGN[c[0]] * float(c[1:]), SIGN[d[0]] * float(d[1:])
    except (ValueError, KeyError):
        raise ConfigError(f"--block: a name such as S15_N00_W075_W060; got {name!r}") from None
    return lat0, lat1, lon0, lon1


def block_frames(world, block: str, gsd_m: float, sun_el_deg: float, n: int, seed: int):
    """``n`` renders at ``gsd_m`` m/px whose footprints lie inside the block (seeded)."""
    from lunanet.camera import Camera
    from lunanet.coverage import footprint_margin_deg
    from lunanet.render import Sun, pose_over, render_frame

    cam = Camera()
    alt_km = gsd_m * cam.focal_px / 1e3
    lat0, lat1, lon0, lon1 = block_bounds(block)
    m = footprint_margin_deg(cam, alt_km) * 1.1
    if lat1 - lat0 <= 2 * m:
        raise ConfigError(f"--gsd {gsd_m}: a frame ({2 * m:.1f} deg) does not fit the block")
    rng = np.random.default_rng([int(seed), int(gsd_m), int(10 * sun_el_deg)])
    out = []
    for _ in range(n):
        lat = rng.uniform(lat0 + m, lat1 - m)
        ml = m / max(np.cos(np.radians(abs(lat) + m)), 0.1)
        lon = rng.uniform(lon0 + ml, lon1 - ml)
        pose = pose_over(lat, lon, alt_km, float(rng.uniform(0, 360)))
        f = render_frame(pose, cam, Sun(sun_el_deg, float(rng.uniform(0, 360))), 1.0,
                         int(rng.integers(0, 2**31 - 1)), world=world)
        out.append((f.image, f.truth.ellipses, f.truth.catalog_id))
    return out


def _detector(spec: str, scales):
    from lunanet.detect.lunanet import LunaNetDetector

    if spec == "shipped":
        return LunaNetDetector(scales=scales)
    if not Path(spec).is_file():
        raise ConfigError(f"--weights: no weights file at {spec} (or say 'shipped')")
    return LunaNetDetector(spec, scales=scales)


def main(argv: list[str] | None = None) -> None:
    from lunanet.detect.lunanet import PYRAMID_SCALES
    from lunanet.detect.metrics import aggregate_matches, match_detections
    from lunanet.world import make_world

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dem-dir", required=True)
    ap.add_argument("--block", default="S15_N00_W075_W060")
    ap.add_argument("--gsd", default="120,500", help="ground samples, m/px, comma-separated")
    ap.add_argument("--sun", default="30", help="sun elevations, deg, comma-separated")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--min-radius-px", type=float, default=4.0)
    ap.add_argument("--weights", default="shipped")
    ap.add_argument("--test", action="store_true", help="allow the test block (read once)")
    ap.add_argument("--json", type=Path, required=True)
    a = ap.parse_args(argv)
    if a.block == TEST_BLOCK and not a.test:
        raise ConfigError(f"{TEST_BLOCK} is the test block: pass --test to read it (once, "
                          "after the choice)")
    try:
        gsds = [float(v) for v in a.gsd.split(",")]
        suns = [float(v) for v in a.sun.split(",")]
    except ValueError:
        raise ConfigError("--gsd and --sun: comma-separated numbers") from None
    world = make_world("real", dem_dir=a.dem_dir, map_name="auto")
    sets = {f"{a.block}/{g:g}m/sun{s:g}": block_frames(world, a.block, g, s, a.frames, a.seed)
            for g in gsds for s in suns}
    rows = []
    for spec in a.weights.split(","):
        for label, scales in (("single", (1.0,)), ("pyramid", PYRAMID_SCALES)):
            det = _detector(spec, scales)
            row = {"weights": spec, "inference": label, "threshold": det.threshold, "sets": {}}
            for name, frames in sets.items():
                ms = [match_detections(det.detect(img), truth, cid, img.shape[:2],
                                       min_radius_px=a.min_radius_px)
                      for img, truth, cid in frames]
                row["sets"][name] = aggregate_matches(ms).to_dict()
            row["mean_f1"] = float(np.mean([v["f1"] for v in row["sets"].values()]))
            rows.append(row)
            cells = " | ".join(f"{k}: {v['precision']:.3f}/{v['recall']:.3f}/{v['f1']:.3f}"
                               for k, v in row["sets"].items())
            print(f"{spec} [{label}] mean F1 {row['mean_f1']:.3f}  P/R/F1  {cells}", flush=True)
    atomic_write_text(a.json, json.dumps({"block": a.block, "frames_per_set": a.frames,
                                          "seed": a.seed, "min_radius_px": a.min_radius_px,
                                          "rows": rows}, indent=1, allow_nan=False))


if __name__ == "__main__":
    from benchmarks import run_main

    run_main(main)
