"""Experiment `real7` (session 8): the shipped real6 weights fine-tuned on larger crops.

Why: on the 64 WAC validation frames real6 misses most catalog craters of radius >= 14 px
(single scale: 21 of 173 at 14-25 px, 1 of 75 above), and its validation loss rose after step
5,000 while the training loss kept falling (`.train/real6/log.jsonl`). Of the craters it
misses, most have almost no network response along their true rim (measured by sampling the
probability map on the rim: session-8 note), so the post-processing is not what loses them.
192 px crops hold rims up to ~90 px across whole, and give each step 2.25x the context of
real6's 128 px crops against the same frames; the learning rate is lower (3e-4) for a
fine-tune of a converged network.

Data, exactly real6's (none of it sees 75-105 E or 150-180 E): the 1,500 WAC train-region
frames (x2), 1,600 + 1,200 slope-albedo real-terrain renders, 698 synthetic renders.
Validation (best checkpoint, then threshold): the 64 WAC validation-region frames. The WAC test
strip and the NAC test images are not read.

Run from the repository root (`LUNANET_REAL_DIR`, `LUNANET_DEM_DIR` as for `train_real3.py`):
`OUT=.train/real7 python -m docs.recipes.train_real7 [--resume]`.
"""

import os
import sys

from docs.recipes.train_real6 import real6_mix

from lunanet.detect.train import TrainConfig, train

STEPS = int(os.environ.get("STEPS", "5000"))
CROP = int(os.environ.get("CROP", "192"))


def main() -> None:
    ds, val_index = real6_mix()
    cfg = TrainConfig(out_dir=os.environ.get("OUT", ".train/real7"), steps=STEPS, batch_size=8,
                      crop_px=CROP, lr=3e-4, lr_min=1e-5, warmup_steps=100,
                      val_every=int(os.environ.get("VAL_EVERY", "1000")), val_frames=64,
                      threads=2, seed=7, augment=True, checkpoint_every_s=120.0,
                      init_from=".train/real6/best.pt")
    print(train(cfg, dataset=ds, val_index=val_index, resume="--resume" in sys.argv,
                progress=False).to_dict())


if __name__ == "__main__":
    main()
