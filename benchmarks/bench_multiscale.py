"""LunaNet single-scale against image-pyramid inference on the same simulated frames.

    LUNANET_DEM_DIR=../shared/data/real/gld100_dem python -m benchmarks.bench_multiscale \
        --world real --frames 100 --seed 1 --region held_out --brightness 1.0 \
        --json benchmarks/results/lunanet_multiscale_real_heldout_b1.0.json

The frames are rendered once and both detectors scored on them (what ``lunanet
evaluate-detector --world W --detector lunanet --scales S`` reports for each, without the
risk of two renders differing). ``--scales`` lists the settings to compare, separated by
``;`` (default ``1;1,0.5,0.25``). Choose settings on ``--region train`` frames only; the
held-out region is for reporting.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lunanet.detect.evaluate import evaluate_detector, frame_world, generate_frames
from lunanet.detect.lunanet import LunaNetDetector, parse_scales
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_multiscale.json"


def main(argv: list[str] | None = None) -> None:
    from lunanet.coverage import world_info
    from lunanet.protocol import renderer_fingerprint

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="real")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--region", default="held_out")
    ap.add_argument("--brightness", type=float, default=1.0)
    ap.add_argument("--scales", default="1;1,0.5,0.25")
    ap.add_argument("--json", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    renderer = renderer_fingerprint()
    w = frame_world(a.world)
    frames = generate_frames(a.frames, a.seed, a.brightness, region=a.region, world=w)
    rows = []
    for text in a.scales.split(";"):
        det = LunaNetDetector(scales=parse_scales(text))
        settings = {"frames": a.frames, "seed": a.seed, "brightness": a.brightness,
                    "region": a.region, "renderer": renderer, "scales": list(det.scales),
                    "detector_fingerprint": det.fingerprint(), **world_info(w)}
        d = evaluate_detector(det, frames, settings=settings).to_dict()
        rows.append(d)
        rbr = " ".join("-" if b["recall"] is None else f"{b['recall']:.2f}"
                       for b in d["recall_by_radius_px"])
        print(f"{a.world:9s} {text:12s} P {d['precision']:.3f}  R {d['recall']:.3f}  "
              f"F1 {d['f1']:.3f}  centre {d['center_error_px']:.3f} px  "
              f"ms {d['ms_per_frame']:.1f}  R by r [{rbr}]", flush=True)
    atomic_write_text(a.json, json.dumps({"rows": rows}, indent=1, allow_nan=False,
                                         default=str))


if __name__ == "__main__":
    main()
