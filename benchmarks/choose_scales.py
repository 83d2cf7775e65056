"""How the LunaNet image pyramid was chosen: levels and merge rule, on validation data only.

    LUNANET_DEM_DIR=../shared/data/real/gld100_dem python -m benchmarks.choose_scales \
        --real-dir ../shared/data/real --json benchmarks/results/choose_scales.json

Sets (nothing of the WAC test strip, the NAC test images or the held-out longitudes):
``wac-val`` tiled with a stride of 64 px (the validation region 80-50 W; denser than the
fixed 128 px tiling so that more craters, and more of the large ones, are seen), and
training-region simulated frames (``region="train"``) of the real-terrain and synthetic
worlds. Every frame's detections are computed once per candidate level
(:meth:`LunaNetDetector.detect_levels`); each candidate setting merges a subset of them with
:func:`lunanet.detect.postprocess.merge_scales` (the code the detector runs) and is scored
as in the evaluations. Settings are ranked by the mean F1 over the three sets.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from lunanet.detect.lunanet import LunaNetDetector
from lunanet.detect.metrics import aggregate_matches, match_detections, recall_by_radius
from lunanet.detect.postprocess import merge_scales
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "choose_scales.json"
LEVELS = (1.0, 0.5, 0.35, 0.25)
CANDIDATES = ((1.0,), (1.0, 0.5), (1.0, 0.35), (1.0, 0.5, 0.25), (1.0, 0.5, 0.35, 0.25),
              (1.0, 0.35, 0.25))
MAX_RADII = (8.0, 12.0, 16.0, 24.0)


def _frames(a: argparse.Namespace) -> dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    from lunanet.catalog import load_catalog
    from lunanet.detect.evaluate import frame_world, generate_frames
    from lunanet.detect.evaluate_real import load_image_set

    sets = {}
    frames, _ = load_image_set("wac-val", real_dir=a.real_dir, catalog=load_catalog(),
                               stride_px=a.wac_stride)
    sets[f"wac-val/stride{a.wac_stride}"] = [(f.image, f.truth, f.catalog_id) for f in frames]
    for world in ("real", "synthetic"):
        frs = generate_frames(a.frames, a.seed, 1.0, region="train", world=frame_world(world))
        sets[f"{world}/train/seed{a.seed}"] = [(f.image, f.truth.ellipses, f.truth.catalog_id)
                                               for f in frs]
    return sets


def detect_sets(det: LunaNetDetector, sets: dict) -> dict[str, list]:
    """Per set, per frame: the detections of every level of ``det``, the truth and the shape."""
    return {name: [(dict(det.detect_levels(img)), truth, cid, img.shape[:2])
                   for img, truth, cid in items] for name, items in sets.items()}


def score_setting(recs: list, scales: tuple[float, ...], rmax: float, cfg) -> dict:
    """Scores of one set when the levels ``scales`` are merged with radius ``rmax``."""
    ms = []
    for lv, truth, cid, shape in recs:
        found = merge_scales([(s, lv[s]) for s in scales if s in lv],
                             max_radius_px=rmax, center_px=cfg.merge_center_px,
                             center_frac=cfg.merge_center_frac,
                             radius_frac=cfg.merge_radius_frac)
        ms.append(match_detections(found, truth, cid, shape))
    s = aggregate_matches(ms)
    return {**s.to_dict(), "recall_by_radius_px": recall_by_radius(ms)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--wac-stride", type=int, default=64)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    det = LunaNetDetector(scales=LEVELS)
    cfg = det.postprocess
    levels = detect_sets(det, _frames(a))
    for name, recs in levels.items():
        print(f"{name}: {len(recs)} frames", flush=True)
    rows = []
    for scales, rmax in itertools.product(CANDIDATES, MAX_RADII):
        if len(scales) == 1 and rmax != MAX_RADII[0]:
            continue  # the merge rule does nothing with one level
        row = {"scales": list(scales), "scale_max_radius_px": rmax,
               "sets": {name: score_setting(recs, scales, rmax, cfg)
                        for name, recs in levels.items()}}
        row["mean_f1"] = float(np.mean([v["f1"] for v in row["sets"].values()]))
        rows.append(row)
    rows.sort(key=lambda r: -r["mean_f1"])
    for r in rows:
        cells = " | ".join(f"{v['precision']:.3f}/{v['recall']:.3f}/{v['f1']:.3f}"
                           for v in r["sets"].values())
        print(f"{r['mean_f1']:.4f}  {','.join(f'{s:g}' for s in r['scales']):16s} "
              f"rmax {r['scale_max_radius_px']:4.0f}  {cells}")
    atomic_write_text(a.json, json.dumps({"sets": list(levels), "rows": rows}, indent=1,
                                         allow_nan=False))


if __name__ == "__main__":
    main()
