"""One GPU training run of the LunaNet U-Net, sized for one call of the device tool.

Prepared on the CPU (session 7) for the first session that is lent a GPU; run it once there
and give the machine back. What it does:

1. Renders the synthetic-world frames of real3's recipe (800 frames, seed 7, footprints off
   75-105 E and 150-180 E) in 16 processes, and reads the frames `gpu_pack.py` carried in
   `.gpu/` (WAC train-region frames, real-terrain renders, the 64 WAC validation frames).
2. Trains one network per width in `WIDTHS` (default 16 and 24) at once, each in its own
   process on the one GPU: fresh weights, Adam, cosine schedule, photometric augmentation,
   crops of `CROP` px (default 256: whole frames, so the big craters are seen whole), batches
   of `BATCH`, batches drawn ahead by `LOADER` threads. Each first times `PROBE` steps, then
   runs as many steps as fill `MINUTES` of training; validation every quarter of the run on
   the WAC validation frames picks the best checkpoint, whose threshold is then calibrated on
   the same frames.
3. Writes per width, under `$OUT`: `w<W>.pt` (the exported weights, format `lunanet-unet/2`,
   CPU tensors) and `w<W>.json` (configuration, validation log, calibration, timings).

None of the frames sees the WAC test strip (80-100 E), 75-105 E or 150-180 E; nothing is chosen
on a test image. Back on the CPU: score each `w<W>.pt` on the WAC validation region with
`python benchmarks/eval_real.py --sets wac-val --weights PATH` and time it with `lunanet
bench` (<= 50 ms per 256x256 frame); ship only a network that beats the shipped one there.

Device call (about 8 minutes; the device has torch, numpy, OpenCV, scikit-image, joblib, but not
rasterio, pydantic or platformdirs, none of which this path imports):
`run(command="PYTHONPATH=src LUNANET_CACHE_DIR=/tmp/lc PYTHONUNBUFFERED=1 python3
docs/recipes/gpu_train.py 2>&1 | tee $OUT/run.log", carry=[".gpu"], timeout_s=600)`.
A run-through on the CPU with tiny sizes (what session 7 tested):
`SMOKE=1 OUT=/tmp/gpu_out python -m docs.recipes.gpu_train`.
"""

import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

SMOKE = os.environ.get("SMOKE") == "1"
OUT = Path(os.environ.get("OUT", "/tmp/gpu_out"))
PACK = Path(os.environ.get("PACK", ".gpu"))
WIDTHS = [int(w) for w in os.environ.get("WIDTHS", "4" if SMOKE else "16,24").split(",")]
MINUTES = float(os.environ.get("MINUTES", "0.1" if SMOKE else "5"))
CROP = int(os.environ.get("CROP", "64" if SMOKE else "256"))
BATCH = int(os.environ.get("BATCH", "2" if SMOKE else "32"))
LOADER = int(os.environ.get("LOADER", "2" if SMOKE else "6"))
PROBE = int(os.environ.get("PROBE", "3" if SMOKE else "40"))
N_SYNTH = int(os.environ.get("N_SYNTH", "6" if SMOKE else "800"))
LR = float(os.environ.get("LR", "1e-3"))
WORK = Path(os.environ.get("WORK", "/tmp/lunanet_gpu"))


def datasets():
    """The training frames (WAC x2, real terrain, synthetic) and the validation frames."""
    from lunanet.detect.datasets import concat_datasets, load_dataset

    synth = load_dataset(WORK / "synthetic.npz")
    wac, real, val = (load_dataset(PACK / f"{n}.npz") for n in ("wac_train", "realworld",
                                                                 "wac_val"))
    if SMOKE:
        wac, real, val = (d.subset(np.arange(min(len(d), 6))) for d in (wac, real, val))
    # The WAC frames twice: real imagery is about half the crops, as in real3.
    ds = concat_datasets([wac, wac, real, synth, val])
    return ds, np.arange(len(ds) - len(val), len(ds))


def train_width(width: int, device: str) -> dict:
    """Probe the speed, then train one width for MINUTES; export its best checkpoint."""
    import torch

    from lunanet.detect.train import TrainConfig, export_weights, train

    torch.manual_seed(width)
    ds, val_index = datasets()
    base = dict(width=width, batch_size=BATCH, crop_px=CROP, lr=LR, lr_min=1e-5,
                warmup_steps=min(200, 10 * PROBE), val_frames=64, threads=2, seed=40 + width,
                augment=True, checkpoint_every_s=60.0, device=device, loader_threads=LOADER)
    probe = train(TrainConfig(out_dir=str(WORK / f"probe{width}"), steps=PROBE,
                              val_every=PROBE, **base),
                  dataset=ds, val_index=val_index[:2], progress=False)
    steps = max(PROBE, int(60 * MINUTES / probe.seconds_per_step))
    cfg = TrainConfig(out_dir=str(WORK / f"w{width}"), steps=steps,
                      val_every=max(1, steps // 4), **base)
    t0 = time.perf_counter()
    res = train(cfg, dataset=ds, val_index=val_index, progress=False,
                max_minutes=1.6 * MINUTES + 1)
    wall = time.perf_counter() - t0
    tmp = WORK / f"export{width}"
    tmp.mkdir(parents=True, exist_ok=True)
    info = export_weights(res.best_checkpoint, tmp / "lunanet_unet.pt")
    shutil.copy(tmp / "lunanet_unet.pt", OUT / f"w{width}.pt")
    run_dir = Path(res.out_dir)
    log = [json.loads(x) for x in (run_dir / "log.jsonl").read_text().splitlines()]
    summary = {"width": width, "device": device, "probe_s_per_step": probe.seconds_per_step,
               "result": res.to_dict(), "wall_s": wall, "export": info, "log": log,
               "config": cfg.to_dict(),
               "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    (OUT / f"w{width}.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"width {width}: {res.step} steps, {res.seconds_per_step * 1e3:.1f} ms/step, best "
          f"WAC val F1 {res.best_val_f1:.3f}, threshold {info['threshold']}", flush=True)
    return summary


def main() -> None:
    import torch

    from lunanet.detect.train import DatasetConfig, build_dataset

    OUT.mkdir(parents=True, exist_ok=True)
    WORK.mkdir(parents=True, exist_ok=True)
    device = "auto" if SMOKE else "cuda"
    print("torch", torch.__version__, "cuda", torch.cuda.is_available(),
          torch.cuda.get_device_name(0) if torch.cuda.is_available() else "-", flush=True)
    t0 = time.perf_counter()
    synth = build_dataset(DatasetConfig(n_frames=N_SYNTH, seed=7, exclude_test_bands=True),
                          progress=False, n_jobs=max(1, min(16, os.cpu_count() or 1)))
    synth.save(WORK / "synthetic.npz")
    print(f"synthetic frames: {len(synth)} in {time.perf_counter() - t0:.0f} s", flush=True)
    ctx = mp.get_context("spawn")  # CUDA in forked children is not allowed
    with ctx.Pool(len(WIDTHS)) as pool:
        jobs = [pool.apply_async(train_width, (w, device)) for w in WIDTHS]
        failures = []
        for w, j in zip(WIDTHS, jobs, strict=True):
            try:
                j.get()
            except Exception as exc:  # report every width, then fail
                failures.append(f"width {w}: {type(exc).__name__}: {exc}")
    if failures:
        print("\n".join(failures), file=sys.stderr)
        raise SystemExit(1)
    print(f"done in {time.perf_counter() - t0:.0f} s; files: {sorted(os.listdir(OUT))}")


if __name__ == "__main__":
    main()
