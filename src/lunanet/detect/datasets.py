"""Training data sets from real imagery, and joining data sets of several sources.

:func:`build_wac_dataset` cuts orthographic frames from the LROC WAC mosaic (train or validation
region only, see :mod:`lunanet.render.imagery`) at several ground samples, with ring masks of
the Head + Povilaitis catalog rims, as the LunaNet paper and DeepMoon trained;
:func:`concat_datasets` joins it with rendered frames (:func:`lunanet.detect.train.build_dataset`)
into one :class:`~lunanet.detect.train.RimDataset`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from lunanet.detect.train import RimDataset, load_dataset
from lunanet.errors import ConfigError

__all__ = ["build_wac_dataset", "concat_datasets"]


def build_wac_dataset(
    split: str,
    n_frames: int,
    seed: int,
    *,
    catalog,
    gsd_range_m: tuple[float, float] | None = None,
    size_px: int = 256,
    mask_width_px: int = 2,
    mask_min_radius_px: float = 2.0,
    real_dir: str | os.PathLike | None = None,
    cache: str | os.PathLike | None = None,
    progress: bool = True,
) -> RimDataset:
    """Random orthographic WAC frames of a region with catalog ring masks.

    Parameters
    ----------
    split : {"train", "val"}
        WAC region (the test region is refused).
    n_frames, seed : int
        Number of frames and the seed of their placement
        (:func:`lunanet.render.imagery.sample_wac_centres`).
    catalog : lunanet.catalog.CraterCatalog
        Truth source.
    gsd_range_m : (float, float), optional
        Ground samples, m/px, log-uniform (default: native 1,895 m to twice that).
    size_px, mask_width_px : int
        Frame side and ring width, px.
    mask_min_radius_px : float
        Smallest rim drawn in the mask, px (truth keeps rims from 1.5 px).
    real_dir : path, optional
        Folder of the real data set (:func:`lunanet.render.imagery.find_real_dir`).
    cache : path, optional
        ``.npz`` to read when it was made with the same settings, else to write.
    """
    from tqdm.auto import tqdm

    from lunanet.render.imagery import WAC_GSD_M, sample_wac_centres, wac_frame

    gsd_range = tuple(gsd_range_m) if gsd_range_m is not None else (WAC_GSD_M, 2 * WAC_GSD_M)
    settings: dict[str, Any] = {
        "source": "wac", "split": split, "n_frames": int(n_frames), "seed": int(seed),
        "gsd_range_m": list(gsd_range), "size_px": int(size_px),
        "mask_width_px": int(mask_width_px), "mask_min_radius_px": float(mask_min_radius_px),
    }
    if cache is not None and Path(cache).is_file():
        ds = load_dataset(cache)
        if ds.meta.get("settings") == settings:
            return ds
    centres = sample_wac_centres(split, int(n_frames), int(seed), gsd_range_m=gsd_range,
                                 size_px=size_px)
    images = np.empty((len(centres), size_px, size_px), np.uint8)
    masks = np.empty_like(images)
    truths, cids, names = [], [], []
    for i, (lat, lon, gsd) in enumerate(tqdm(centres, desc=f"WAC {split}", disable=not progress)):
        fr = wac_frame(split, lat, lon, catalog=catalog, gsd_m=gsd, size_px=size_px,
                       real_dir=real_dir)
        images[i] = fr.image
        big = fr.truth[:, 2] >= mask_min_radius_px
        masks[i] = fr.grid.ring_mask(fr.truth[big], width_px=mask_width_px)
        truths.append(fr.truth)
        cids.append(fr.catalog_id)
        names.append(fr.name)
    offsets = np.concatenate([[0], np.cumsum([len(t) for t in truths])]).astype(np.int64)
    meta = {"settings": settings, "source": "wac", "names": names}
    ds = RimDataset(images, masks, np.concatenate(truths).reshape(-1, 5),
                    np.concatenate(cids).astype(np.int64), offsets, meta)
    if cache is not None:
        ds.save(cache)
    return ds


def concat_datasets(parts: list[RimDataset]) -> RimDataset:
    """One data set of several (same frame size), frames in order; ``meta['parts']`` says which.

    Raises
    ------
    ConfigError
        No parts, or frames of different sizes.
    """
    if not parts:
        raise ConfigError("concat_datasets needs at least one data set")
    shapes = {p.images.shape[1:] for p in parts}
    if len(shapes) != 1:
        raise ConfigError(f"data sets to join must have one frame size; got {sorted(shapes)}")
    truth = np.concatenate([p.truth for p in parts]).reshape(-1, 5)
    cid = np.concatenate([p.catalog_id for p in parts]).astype(np.int64)
    counts = np.concatenate([np.diff(p.offsets) for p in parts])
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    starts = np.cumsum([0] + [len(p) for p in parts]).tolist()
    meta = {"parts": [{"start": int(starts[i]), "n": len(p), "meta_source": p.meta.get("source")}
                      for i, p in enumerate(parts)]}
    return RimDataset(np.concatenate([p.images for p in parts]),
                      np.concatenate([p.masks for p in parts]), truth, cid, offsets, meta)
