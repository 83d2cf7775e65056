"""Detector quality on real images (WAC val/test tiles, NAC images) at three brightness levels.

    python -m benchmarks.eval_real --real-dir ../shared/data/real \
        [--out benchmarks/results/real_eval.json] [--lunanet-scales "1;1,0.5,0.25"] \
        [--detectors lunanet,trinary:synthetic,trinary:wac]

Every row is what ``lunanet evaluate-detector --detector D [--trinary-params P] [--scales S]
--images SET --brightness B`` reports (the same library call, with the tiles cut once per
set). ``--lunanet-scales`` lists LunaNet image-pyramid settings separated by ``;`` (each a
comma-separated list of levels; ``default`` is the detector's default); one LunaNet row per
setting, with its ``scales``. Test-set rows (wac-test, nac-test) are for reporting only:
nothing is chosen on them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lunanet.catalog import load_catalog
from lunanet.detect.evaluate_real import build_detector, evaluate_on_images, load_image_set
from lunanet.errors import ConfigError
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "real_eval.json"

DETECTORS = "lunanet,trinary:synthetic,trinary:wac"


def _scales(text: str) -> tuple[float, ...] | None:
    from lunanet.detect.lunanet import parse_scales

    return None if text.strip().lower() == "default" else parse_scales(text)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--sets", default="wac-val,wac-test,nac-train,nac-test")
    ap.add_argument("--brightness", default="0.7,1.0,1.3")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--detectors", default=DETECTORS,
                    help="comma-separated: lunanet, trinary:PARAMS (default: %(default)s)")
    ap.add_argument("--lunanet-scales", default="default",
                    help="LunaNet pyramid settings separated by ';', e.g. '1;1,0.5,0.25'")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    cat = load_catalog(a.data_dir)
    dets = {}
    for item in a.detectors.split(","):
        name, _, params = item.strip().partition(":")
        if name == "lunanet":
            for text in a.lunanet_scales.split(";"):
                sc = _scales(text)
                dets[(name, None, text.strip())] = build_detector(name, weights=a.weights,
                                                                  scales=sc)
        elif name == "trinary":
            dets[(name, params or "wac", None)] = build_detector(name,
                                                                 trinary_params=params or "wac")
        else:
            raise ConfigError(f"unknown detector {item!r}; accepted: lunanet, trinary:PARAMS")
    rows, sources = [], {}
    for images in a.sets.split(","):
        frames, info = load_image_set(images, real_dir=a.real_dir, catalog=cat)
        sources[images] = info
        for (name, params, _), det in dets.items():
            for b in (float(v) for v in a.brightness.split(",")):
                t0 = time.perf_counter()
                d = evaluate_on_images(det, images, brightness=b, real_dir=a.real_dir,
                                       catalog=cat, frames=frames).to_dict()
                d.pop("tiles")
                d["detector_params"] = params
                d["seconds"] = time.perf_counter() - t0
                rows.append(d)
                sc = ",".join(f"{v:g}" for v in d.get("scales", [])) or "-"
                rbr = " ".join("-" if r["recall"] is None else f"{r['recall']:.2f}"
                               for r in d["recall_by_radius"])
                print(f"{images:9s} {name:8s} {params or '-':9s} {sc:12s} B {b:.1f}  "
                      f"P {d['precision']:.3f}  R {d['recall']:.3f}  F1 {d['f1']:.3f}  "
                      f"n_true {d['n_true']:4d}  dets {d['n_detections']:5d}  "
                      f"ms {d['ms_per_frame']:.1f}  R by r [{rbr}]", flush=True)
    atomic_write_text(a.out, json.dumps({"sources": sources, "rows": rows}, indent=1,
                                        allow_nan=False))


if __name__ == "__main__":
    main()
