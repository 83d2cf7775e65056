"""Pack the training frames a GPU run needs into `.gpu/` (git-ignored), within the device's limit.

The device machine gets the working tree and the paths named in `carry`, 64 MiB in all, and
has neither the GLD100 DEM (150 MB) nor rasterio (which cuts the WAC frames; its wheel is
36 MB). So the frames that need them are cut here and carried, losslessly
(`RimDataset.save`, about 45 KB per 256x256 frame); the synthetic frames, which need only the
shipped catalogs, are rendered there (`gpu_train.py`, 16 processes).

Writes `.gpu/wac_train.npz` (the first N_WAC of real3's 1,500 WAC train-region frames, seed 8),
`.gpu/wac_val.npz` (real3's 64 WAC validation-region frames, seed 9: what the run chooses its
checkpoint and threshold on), `.gpu/realworld.npz` (the first N_REAL / 2 of each of real5's
slope-albedo real-terrain sets: 150-1,000 m/px, seed 13, and 1,000-3,800 m/px, seed 17).
None of them sees 75-105 E or 150-180 E; the WAC test strip and the NAC images are not read.

Run from the repository root after `train_real3.py`'s and `train_real5_experiment.py`'s data
sets exist under `.train/` (`LUNANET_REAL_DIR`, `LUNANET_DEM_DIR` as there):
`N_WAC=440 N_REAL=240 python -m docs.recipes.gpu_pack`, then `du -sb .gpu` (with the tracked
files, about 25 MiB since session 7, and any untracked file it must stay under 64 MiB).
"""

import os
from pathlib import Path

import numpy as np
from docs.recipes.train_real3 import wac_and_synthetic_sets
from docs.recipes.train_real5_experiment import slope_albedo_sets

from lunanet.detect.datasets import concat_datasets


def _slim(ds, what: str):
    """The frames with a short provenance note instead of every frame's specification."""
    ds.meta.clear()
    ds.meta.update({"source": what})
    return ds


def main() -> None:
    n_wac, n_real = int(os.environ.get("N_WAC", "440")), int(os.environ.get("N_REAL", "240"))
    dem = os.environ["LUNANET_DEM_DIR"]
    wac_train, wac_val, _ = wac_and_synthetic_sets(os.environ["LUNANET_REAL_DIR"])
    fine, coarse = slope_albedo_sets(dem)
    out = Path(".gpu")
    out.mkdir(exist_ok=True)
    half = n_real // 2
    real = concat_datasets([fine.subset(np.arange(half)), coarse.subset(np.arange(half))])
    _slim(wac_train.subset(np.arange(n_wac)),
          f"WAC train region, first {n_wac} of 1,500 frames (seed 8)").save(out / "wac_train.npz")
    _slim(wac_val.subset(np.arange(len(wac_val))),
          "WAC validation region, 64 frames (seed 9)").save(out / "wac_val.npz")
    _slim(real, f"real-terrain renders with slope albedo: first {half} of seed 13 (150-1,000 "
                f"m/px) and first {half} of seed 17 (1,000-3,800 m/px)").save(out / "realworld.npz")
    for p in sorted(out.glob("*.npz")):
        print(f"{p}: {p.stat().st_size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
