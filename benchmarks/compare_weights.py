"""Which LunaNet weights to ship: candidates against the shipped file, on validation data only.

    LUNANET_DEM_DIR=../shared/data/real/gld100_dem python -m benchmarks.compare_weights \
        --real-dir ../shared/data/real --weights shipped,.train/real6/export.pt \
        --json benchmarks/results/compare_weights.json

The sets are those the image pyramid was chosen on (:mod:`benchmarks.choose_scales`): the WAC
validation region tiled every 64 px and training-region simulated frames of the real-terrain
and synthetic worlds; nothing of the WAC test strip, the NAC test images or the held-out
longitudes. Each weights file (``shipped`` = the package's) is scored with its own stored
threshold (with ``--flips``, at each flip count: rows ``<weights>@flips=N``), single-scale
and with the shipped pyramid (levels 1, 0.5, 0.25; merge radius 12 px).
Ranked by the mean F1 of the pyramid rows over the three sets (what real images get), the
single-scale WAC row beside it (what the navigation loop's noise models were measured with).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from benchmarks.choose_scales import _frames, detect_sets, score_setting
from lunanet.detect.lunanet import PYRAMID_SCALES, LunaNetDetector
from lunanet.errors import ConfigError
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "compare_weights.json"


def _detector(spec: str, flips: int) -> LunaNetDetector:
    if spec == "shipped":
        return LunaNetDetector(scales=PYRAMID_SCALES, flips=flips)
    if not Path(spec).is_file():
        raise ConfigError(f"--weights: no weights file at {spec} (or say 'shipped')")
    return LunaNetDetector(spec, scales=PYRAMID_SCALES, flips=flips)


def _flip_counts(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--flips: comma-separated whole numbers (1, 2, 4, 8); got {text!r}"
                          ) from None


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--weights", default="shipped",
                    help="comma-separated weights files; 'shipped' is the package's")
    ap.add_argument("--flips", default="1",
                    help="comma-separated flip counts to score each weights file with "
                         "(test-time flip averaging; 1 = none)")
    ap.add_argument("--wac-stride", type=int, default=64)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    counts = _flip_counts(a.flips)
    dets = {w if n == 1 else f"{w}@flips={n}": _detector(w, n)
            for w in a.weights.split(",") for n in counts}
    sets = _frames(a)
    rows = []
    for name, det in dets.items():
        levels = detect_sets(det, sets)
        row = {"weights": name, "threshold": det.threshold, "flips": det.flips, "single": {},
               "pyramid": {}}
        for set_name, recs in levels.items():
            rmax = det.scale_max_radius_px
            row["single"][set_name] = score_setting(recs, (1.0,), rmax, det.postprocess)
            row["pyramid"][set_name] = score_setting(recs, PYRAMID_SCALES, rmax, det.postprocess)
        for kind in ("single", "pyramid"):
            row[f"mean_f1_{kind}"] = float(np.mean([v["f1"] for v in row[kind].values()]))
        rows.append(row)
        print(f"{name}: done", flush=True)
    rows.sort(key=lambda r: -r["mean_f1_pyramid"])
    for r in rows:
        cells = " | ".join(f"{v['precision']:.3f}/{v['recall']:.3f}/{v['f1']:.3f}"
                           for v in r["pyramid"].values())
        wac = next(iter(r["single"].values()))
        print(f"{r['mean_f1_pyramid']:.4f} (single {r['mean_f1_single']:.4f}, WAC single "
              f"F1 {wac['f1']:.3f})  {r['weights']}  thr {r['threshold']}  pyramid: {cells}")
    atomic_write_text(a.json, json.dumps({"sets": list(sets), "rows": rows}, indent=1,
                                         allow_nan=False))


if __name__ == "__main__":
    from benchmarks import run_main

    run_main(main)
