"""The recipe of the shipped LunaNet weights `real3` (session 3), end to end.

Run from the repository root with the project's real data (`LUNANET_REAL_DIR` = the folder of
`wac_mosaic_1900m/`, `LUNANET_DEM_DIR` = the GLD100 band files). Writes under `.train/`.
What each data set is, and the protocol (nothing sees 75-105 E or 150-180 E; validation and the
threshold on the WAC validation region only): `src/lunanet/detect/weights/MODEL_CARD.md`.

The session ran these steps one by one (the data sets first, then the training, then
`lunanet train --export .train/real3/best.pt`); the frames of the synthetic and real-terrain
sets that touched the excluded bands were dropped after rendering (a conservative footprint
test), which `DatasetConfig(exclude_test_bands=True)` now does while drawing.
"""

import os

import numpy as np

from lunanet.catalog import load_catalog
from lunanet.detect.datasets import build_wac_dataset, concat_datasets
from lunanet.detect.train import DatasetConfig, TrainConfig, build_dataset, train

R = 1737.4e3
EXCLUDED = ((75.0, 105.0), (150.0, 180.0))


def keep_off_excluded(ds):
    """Drop frames whose footprint (nadir, 70 deg FOV, +1 deg) touches the excluded bands."""
    keep = []
    for i, s in enumerate(ds.meta["specs"]):
        lat, lon, alt = s["lat_deg"], s["lon_deg"], s["alt_m"]
        cos = max(np.cos(np.radians(abs(lat) + np.degrees(alt / R))), 0.2)
        half = np.degrees(alt / R) / cos + 1.0
        lo, hi = lon - half, lon + half
        if not any(lo <= b + k and hi >= a + k for a, b in EXCLUDED for k in (-360, 0, 360)):
            keep.append(i)
    sub = ds.subset(np.array(keep))
    sub.meta["specs"] = [ds.meta["specs"][i] for i in keep]
    return sub


def wac_and_synthetic_sets(real_dir: str):
    """The WAC train and validation frames and the synthetic frames of real3 (cached)."""
    cat = load_catalog()
    wac_train = build_wac_dataset("train", 1500, 8, catalog=cat, gsd_range_m=(1895.0, 3790.0),
                                  real_dir=real_dir, cache=".train/real2/wac_train.npz")
    wac_val = build_wac_dataset("val", 64, 9, catalog=cat, gsd_range_m=(1895.0, 3790.0),
                                real_dir=real_dir, cache=".train/real2/wac_val.npz")
    synthetic = keep_off_excluded(build_dataset(
        DatasetConfig(n_frames=800, seed=7, exclude_test_bands=False),
        cache=".train/synth_800.npz"))
    return wac_train, wac_val, synthetic


def main() -> None:
    wac_train, wac_val, synthetic = wac_and_synthetic_sets(os.environ["LUNANET_REAL_DIR"])
    realworld = keep_off_excluded(build_dataset(
        DatasetConfig(n_frames=800, seed=11, world="real", dem_dir=os.environ["LUNANET_DEM_DIR"]),
        cache=".train/realworld_800.npz"))
    ds = concat_datasets([wac_train, realworld, synthetic, wac_val])
    val_index = np.arange(len(ds) - len(wac_val), len(ds))
    cfg = TrainConfig(out_dir=".train/real3", steps=3500, batch_size=8, crop_px=128, lr=1e-3,
                      lr_min=1e-5, warmup_steps=200, val_every=500, val_frames=64, threads=2,
                      seed=3, augment=True, checkpoint_every_s=120.0)
    print(train(cfg, dataset=ds, val_index=val_index).to_dict())


if __name__ == "__main__":
    main()
