"""Experiment `lu8` (session 33): the shipped weights fine-tuned on complete labels (issue 30).

Why: the catalogs behind the earlier training renders stop at 5 km, so a render at 100-1,000
m/px showed many 1-5 km craters with no label while the same sizes in pixels were labelled at
1.9 km/px; the network was taught to ignore exactly the craters it misses. LU1319381 lists
every crater of 1 km and more (DEM-fitted rims) in 53 of its 72 tiles. Here the real-terrain
renders take their labels from the ``auto`` map (LU where it covers), and a frame's pixels on
a missing LU tile are left out of the loss (``RimDataset.valid``), not labelled "no crater".

Data (no footprint touches 75-105 E or 150-180 E, nor the WAC validation region 80-50 W):
* 1,000 renders centred in the five training GLD100 256 px/deg blocks (118 m terrain) at
  100-1,000 m/px, sun 5-60 deg (seed 81);
* 600 renders of the 64 px/deg terrain inside LU's coverage at 400-1,900 m/px, sun 5-60 deg
  (seed 82);
* 1,200 WAC train-region frames at 1.9-3.8 km/px with ``auto`` map labels (seed 83);
* 500 synthetic renders (seed 7, as before).
Validation (best checkpoint, then threshold): the 64 WAC validation-region frames of the
earlier runs (seed 9). The WAC test strip, the NAC test images and the test block are not read.

Ship rule, written before scoring: the new weights replace the shipped ones only when, on
validation data, (a) the WAC validation F1 at the calibrated threshold is at least the shipped
weights' minus 0.005, and (b) the mean F1 over the validation block (``S15_N00_W075_W060``,
LU truth, rims >= 4 px) rendered at 120 and 500 m/px is at least the shipped weights' + 0.03
(``benchmarks/compare_lu_labels.py``).

Run from the repository root: ``LUNANET_REAL_DIR=<shared>/data/real
DEM256=<folder with the 64 px/deg bands and the training 256 px/deg blocks>
OUT=.train/lu8 python -m docs.recipes.train_lu8 [--resume]``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from lunanet.catalog import load_map
from lunanet.detect.datasets import (
    DatasetConfig,
    build_dataset,
    build_wac_dataset,
    concat_datasets,
)
from lunanet.detect.train import TrainConfig, train

#: The five training 256 px/deg blocks (lat_min, lat_max, lon_min, lon_max), deg.
TRAIN_BLOCKS = ((0.0, 15.0, -30.0, -15.0), (-15.0, 0.0, -15.0, 0.0), (-30.0, -15.0, -45.0, -30.0),
                (-45.0, -30.0, -15.0, 0.0), (-45.0, -30.0, -180.0, -165.0))
#: 64 px/deg ground inside LU1319381's coverage and the training longitudes.
LU_64PPD_BOXES = ((0.0, 30.0, -30.0, 60.0), (-30.0, 0.0, -50.0, 0.0), (30.0, 55.0, -50.0, 60.0),
                  (-55.0, -30.0, -50.0, 0.0))
#: The WAC validation region: kept out of the training renders.
AVOID = ((-80.0, -50.0),)

STEPS = int(os.environ.get("STEPS", "6000"))
OUT = Path(os.environ.get("OUT", ".train/lu8"))
JOBS = int(os.environ.get("JOBS", "2"))


def lu8_sets() -> tuple:
    """The training parts and the WAC validation frames (cached under ``OUT``)."""
    real_dir = os.environ["LUNANET_REAL_DIR"]
    dem256 = os.environ["DEM256"]
    dem64 = os.path.join(real_dir, "gld100_dem")
    t = time.perf_counter()
    blocks = build_dataset(DatasetConfig(
        n_frames=1000, seed=81, world="real", dem_dir=dem256, map_name="auto",
        centre_boxes=TRAIN_BLOCKS, avoid_lon_deg=AVOID, gsd_range_m=(100.0, 1000.0),
        sun_el_range_deg=(5.0, 60.0)), cache=OUT / "blocks_1000.npz", n_jobs=JOBS,
        progress=False)
    print(f"blocks {len(blocks)} {time.perf_counter() - t:.0f} s", flush=True)
    bands = build_dataset(DatasetConfig(
        n_frames=600, seed=82, world="real", dem_dir=dem64, map_name="auto",
        centre_boxes=LU_64PPD_BOXES, avoid_lon_deg=AVOID, gsd_range_m=(400.0, 1900.0),
        sun_el_range_deg=(5.0, 60.0)), cache=OUT / "bands_600.npz", n_jobs=JOBS,
        progress=False)
    print(f"bands {len(bands)} {time.perf_counter() - t:.0f} s", flush=True)
    cat = load_map("auto")
    wac_train = build_wac_dataset("train", 1200, 83, catalog=cat, gsd_range_m=(1895.0, 3790.0),
                                  real_dir=real_dir, cache=OUT / "wac_train_1200.npz",
                                  progress=False, n_jobs=JOBS)
    wac_val = build_wac_dataset("val", 64, 9, catalog=cat, gsd_range_m=(1895.0, 3790.0),
                                real_dir=real_dir, cache=OUT / "wac_val_64.npz", n_jobs=JOBS,
                                progress=False)
    print(f"wac {len(wac_train)} + {len(wac_val)} {time.perf_counter() - t:.0f} s", flush=True)
    synthetic = build_dataset(DatasetConfig(n_frames=500, seed=7), cache=OUT / "synth_500.npz",
                              n_jobs=JOBS, progress=False)
    print(f"synthetic {len(synthetic)} {time.perf_counter() - t:.0f} s", flush=True)
    return [blocks, bands, wac_train, synthetic], wac_val


def main() -> None:
    parts, wac_val = lu8_sets()
    print("parts", [len(p) for p in parts], flush=True)
    ds = concat_datasets(parts + [wac_val])
    val_index = np.arange(len(ds) - len(wac_val), len(ds))
    weights = Path(__file__).resolve().parents[2] / "src/lunanet/detect/weights/lunanet_unet.pt"
    cfg = TrainConfig(out_dir=str(OUT / "run"), steps=STEPS, batch_size=8, crop_px=128,
                      lr=4e-4, lr_min=1e-5, warmup_steps=100,
                      val_every=int(os.environ.get("VAL_EVERY", "1000")), val_frames=64,
                      threads=2, seed=8, augment=True, checkpoint_every_s=120.0,
                      init_from=str(weights))
    print(train(cfg, dataset=ds, val_index=val_index, resume="--resume" in sys.argv,
                progress=False).to_dict(), flush=True)


if __name__ == "__main__":
    main()
