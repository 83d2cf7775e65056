"""Experiment `real5` (session 6, not shipped): a fine-tune of the shipped real3 weights on
real-terrain renders with the steep-slope albedo at the WAC's own scale.

Data (none of it sees 75-105 E or 150-180 E): the 1,500 WAC train-region frames and 698
synthetic frames of `train_real3.py`; 1,600 real-terrain renders at 150-1,000 m/px (seed 13) and
1,200 at 1,000-3,800 m/px with the sun at 15-45 deg (seed 17), both with the slope albedo
(`DatasetConfig(world="real", exclude_test_bands=True)`, built by `build_dataset` with the caches
named below: 476 s and 592 s on one core). Validation: the 64 WAC validation-region frames.
128 px crops, batch 8, Adam 5e-4 cosine over 2,000 steps, 100 warm-up steps, augmentation on.

Outcome: WAC validation F1 (best threshold) 0.528 at step 500 and 0.522 at step 1,000 against
0.543 for real3 itself; stopped at step ~1,000 (it shared the 2 cores with the Monte Carlo).
Session 4's warm restart on the session-3 data gave 0.535-0.553. On 2 CPU cores, more steps of
this 0.48 M-parameter network on more real-terrain data do not move the WAC figure: a wider
network trained for much longer (a GPU run) is what is left to try.

Run from the repository root (`LUNANET_REAL_DIR`, `LUNANET_DEM_DIR` as for `train_real3.py`):
`STEPS=2000 OUT=.train/real5 python -m docs.recipes.train_real5_experiment`.
"""
import os

import numpy as np
from docs.recipes.train_real3 import wac_and_synthetic_sets

from lunanet.detect.datasets import concat_datasets
from lunanet.detect.train import DatasetConfig, TrainConfig, build_dataset, train

STEPS = int(os.environ.get("STEPS", "2000"))
CROP = int(os.environ.get("CROP", "128"))


def slope_albedo_sets(dem: str):
    """The two real-terrain sets with the slope albedo (cached): 150-1,000 and 1,000-3,800 m/px."""
    fine = build_dataset(DatasetConfig(n_frames=1600, seed=13, world="real", dem_dir=dem,
                                       exclude_test_bands=True),
                         cache=".train/realworld_slope_1600.npz")
    coarse = build_dataset(DatasetConfig(n_frames=1200, seed=17, world="real",
                                         gsd_range_m=(1000.0, 3800.0),
                                         sun_el_range_deg=(15.0, 45.0), dem_dir=dem,
                                         exclude_test_bands=True),
                           cache=".train/realworld_coarse_1200.npz")
    return fine, coarse


def main() -> None:
    dem = os.environ["LUNANET_DEM_DIR"]
    wac_train, wac_val, synthetic = wac_and_synthetic_sets(os.environ["LUNANET_REAL_DIR"])
    fine, coarse = slope_albedo_sets(dem)
    parts = [wac_train, fine, synthetic, coarse]
    print("parts", [len(p) for p in parts], flush=True)
    ds = concat_datasets(parts + [wac_val])
    val_index = np.arange(len(ds) - len(wac_val), len(ds))
    cfg = TrainConfig(out_dir=os.environ.get("OUT", ".train/real5"), steps=STEPS, batch_size=8,
                      crop_px=CROP, lr=5e-4, lr_min=1e-5, warmup_steps=100, val_every=500,
                      val_frames=64, threads=2, seed=5, augment=True, checkpoint_every_s=120.0,
                      init_from=".train/real3/best.pt")
    print(train(cfg, dataset=ds, val_index=val_index).to_dict())


if __name__ == "__main__":
    main()
