"""Recall split by how much of each true rim the network covers (a diagnostic, not a timing).

    python benchmarks/rim_coverage.py CHECKPOINT DATASET.npz [THRESHOLD]

CHECKPOINT: a training checkpoint (``best.pt``); DATASET: a cached data set (``.npz`` of
``RimDataset.save``, e.g. WAC validation frames). Prints recall for rim-coverage bins and for
radius bins (every second frame).
"""

import sys

import cv2
import numpy as np
import torch

from lunanet.detect.metrics import match_detections
from lunanet.detect.postprocess import PostprocessConfig, probability_to_ellipses
from lunanet.detect.train import _load_checkpoint, load_dataset
from lunanet.detect.unet import UNet, UNetConfig
from lunanet.render.mask import draw_rings


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    ck = _load_checkpoint(argv[0])
    model = UNet(UNetConfig(**ck["unet_config"]))
    model.load_state_dict(ck["model"])
    model.eval()
    ds = load_dataset(argv[1])
    thr = float(argv[2]) if len(argv) > 2 else 0.5
    cov_all, found_all, rad_all = [], [], []
    for i in range(0, len(ds), 2):
        p = model.predict_proba(ds.images[i] / np.float32(255))
        t, cid = ds.frame_truth(i)
        det = probability_to_ellipses(p, PostprocessConfig(threshold=thr))
        arr = np.array([e.as_array() for e in det]).reshape(-1, 5)
        fm = match_detections(arr, t, cid, p.shape)
        hit = set(fm.truth_index.tolist())
        band = cv2.dilate((p > thr).astype(np.uint8), np.ones((3, 3), np.uint8))
        for j in np.flatnonzero(fm.eligible):
            ring = draw_rings(p.shape, t[j:j + 1], width_px=1) > 0
            cov_all.append(band[ring].mean())
            rad_all.append(t[j, 2])
            found_all.append(j in hit)
    cov, f, r = np.array(cov_all), np.array(found_all), np.array(rad_all)
    print("eligible", len(cov), "recall", f.mean())
    for lo, hi in ((0, .25), (.25, .5), (.5, .75), (.75, .9), (.9, 1.01)):
        s = (cov >= lo) & (cov < hi)
        print(f"coverage {lo}-{hi}: n {s.sum()} recall {f[s].mean() if s.any() else np.nan:.2f}")
    for lo, hi in ((4, 6), (6, 9), (9, 14), (14, 25), (25, 1e9)):
        s = (r >= lo) & (r < hi)
        print(f"radius {lo}-{hi} px: n {s.sum()} recall {f[s].mean() if s.any() else np.nan:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
