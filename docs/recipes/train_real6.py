"""Experiment `real6` (session 7): a long fine-tune of the shipped real3 weights on the CPU.

What is new against `real5` (session 6, 1,000 steps): length and the WAC share. Session 6
stopped real5 after 1,000 steps, when a 5e-4 fine-tune is still in its early dip; real6 runs a
cosine schedule over 14,000 steps (4x real3's 3,500), which the idle 2-core machine does in
about 80 minutes (0.24 s per 128 px batch of 8, measured), and samples the WAC train frames
twice as often as one data set of the mix (they are listed twice), so that real imagery is
about half of the crops as in real3.

Data (none of it sees 75-105 E or 150-180 E): the 1,500 WAC train-region frames (x2) and 698
synthetic frames of `train_real3.py`; the 1,600 slope-albedo real-terrain renders at 150-1,000
m/px (seed 13) and 1,200 at 1,000-3,800 m/px (seed 17) of `train_real5_experiment.py`.
Validation (best checkpoint, then threshold): the 64 WAC validation-region frames. The WAC test
strip and the NAC test images are not read.

Run from the repository root (`LUNANET_REAL_DIR`, `LUNANET_DEM_DIR` as for `train_real3.py`):
`STEPS=14000 OUT=.train/real6 python -m docs.recipes.train_real6 [--resume]`.
"""

import os
import sys

import numpy as np
from docs.recipes.train_real3 import wac_and_synthetic_sets
from docs.recipes.train_real5_experiment import slope_albedo_sets

from lunanet.detect.datasets import concat_datasets
from lunanet.detect.train import TrainConfig, train

STEPS = int(os.environ.get("STEPS", "14000"))


def real6_mix() -> tuple:
    """real6's training mix (cached sets) with the 64 WAC validation frames last, and their
    indices: ``(dataset, val_index)``."""
    wac_train, wac_val, synthetic = wac_and_synthetic_sets(os.environ["LUNANET_REAL_DIR"])
    fine, coarse = slope_albedo_sets(os.environ["LUNANET_DEM_DIR"])
    parts = [wac_train, wac_train, fine, synthetic, coarse]
    print("parts", [len(p) for p in parts], flush=True)
    ds = concat_datasets(parts + [wac_val])
    return ds, np.arange(len(ds) - len(wac_val), len(ds))


def main() -> None:
    ds, val_index = real6_mix()
    cfg = TrainConfig(out_dir=os.environ.get("OUT", ".train/real6"), steps=STEPS, batch_size=8,
                      crop_px=128, lr=5e-4, lr_min=1e-5, warmup_steps=200, val_every=1000,
                      val_frames=64, threads=2, seed=6, augment=True, checkpoint_every_s=120.0,
                      init_from=".train/real3/best.pt")
    print(train(cfg, dataset=ds, val_index=val_index, resume="--resume" in sys.argv,
                progress=False).to_dict())


if __name__ == "__main__":
    main()
