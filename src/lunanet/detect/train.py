"""Training the LunaNet U-Net on simulated frames: data set, loss, loop, checkpoints, export.

Protocol (after Downes, Steiner & How 2020, who train at standard brightness and test at
+-30 %):

* **Data.** Frames from :func:`lunanet.render.render_frame` at random places (latitude within
  +-55 deg, uniform on the sphere), altitudes giving a ground sample of 150 to 1,000 m/px
  (log-uniform), random headings, sun elevation 10 to 60 deg and any azimuth, brightness 1.0
  only. Targets are the renderer's rim-ring masks (every true crater, catalog and background).
  The data set is rendered once to an ``.npz`` cache, so training never renders.
* **Held-out places.** Training and validation frames never look at the held-out longitude
  band (:data:`lunanet.protocol.HELD_OUT_LON_DEG`, plus a guard of
  :data:`lunanet.protocol.TRAIN_MARGIN_DEG` so no training footprint reaches it): the frames
  are :func:`lunanet.protocol.sample_training_specs` (region ``"train"``; region
  ``"held_out"`` draws frames inside the band for evaluation).
* **Training.** Random 128x128 crops with flips and 90-degree rotations, Adam, a cosine
  learning-rate schedule with a short warm-up, a loss for thin rings (positive-weighted binary
  cross-entropy plus soft Dice; Milletari et al. 2016), a validation split of whole frames,
  checkpoints every few minutes (model, optimiser, step, and random states, so a resumed run
  continues exactly as an uninterrupted one), a JSON-lines log, a tqdm bar, a fixed seed.
* **Export.** :func:`export_weights` turns a checkpoint into the shipped weights file and writes
  its SHA-256 beside it.

Files under ``out_dir``: ``dataset.npz`` (frames, masks, truth), ``checkpoint.pt`` (latest,
resumable), ``best.pt`` (best validation F1), ``log.jsonl``, ``config.json`` and, at the end,
``calibration.json`` (precision/recall/F1 against threshold on the validation frames).
The folder is claimed by the output-folder policy (:func:`claim_training_folder`): a new or
empty folder starts a run, one holding this run (same configuration) resumes it, anything else
is refused untouched; ``.lock`` keeps a second run out while one trains. An interrupted run
saves ``checkpoint.pt`` at the last whole step before it stops.

References
----------
Downes, L. M., Steiner, T. J. & How, J. P., "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", ACC 2020.
Silburt, A. et al., "Lunar crater identification via deep learning", Icarus 317, 2019.
Milletari, F., Navab, N. & Ahmadi, S.-A., "V-Net: fully convolutional neural networks for
volumetric medical image segmentation", 3DV 2016 (the Dice loss).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lunanet.detect.datasets import (
    DatasetConfig,
    RimDataset,
    build_dataset,
    build_wac_dataset,
    concat_datasets,
    load_dataset,
    make_synthetic_dataset,
)
from lunanet.detect.postprocess import PostprocessConfig, probability_to_ellipses
from lunanet.detect.unet import UNet, UNetConfig, count_parameters
from lunanet.errors import ConfigError, DataNotFoundError, ModelError
from lunanet.files import atomic_write, atomic_write_text, sha256_file

__all__ = [
    "DatasetConfig",
    "RimDataset",
    "TrainConfig",
    "TrainResult",
    "WEIGHTS_FORMAT",
    "build_dataset",
    "calibrate_threshold",
    "export_weights",
    "load_dataset",
    "make_synthetic_dataset",
    "rim_loss",
    "train",
]

#: Identifier written into exported weights files (it embeds its content digest; the
#: loader also reads the older ``lunanet-unet/1``: :data:`lunanet.detect.lunanet.WEIGHTS_FORMATS`).
WEIGHTS_FORMAT = "lunanet-unet/2"
_READABLE_WEIGHTS_FORMATS = ("lunanet-unet/1", WEIGHTS_FORMAT)
#: Why an export names its weights file: the shipped weights are never a default output.
WEIGHTS_OUT_REQUIRED = (
    "--export needs --weights-out FILE: the weights file to write (the package's shipped "
    "weights are never a default output; to replace them, name their file explicitly)")

# --------------------------------------------------------------------------------------------
# Loss and batches
# --------------------------------------------------------------------------------------------


def rim_loss(logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 3.0,
             dice_weight: float = 1.0, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Loss for thin rim rings: positive-weighted BCE plus ``dice_weight`` times soft Dice.

    Rim pixels are a few percent of a frame; ``pos_weight`` up-weights them in the
    cross-entropy, and the Dice term (1 - 2|P T| / (|P| + |T|), over the whole batch) scores the
    overlap of predicted and true rings independently of how rare they are.

    ``valid`` (same shape, 1 = labelled, 0 = unknown ground) leaves the unlabelled pixels out
    of both terms: the cross-entropy is their mean over labelled pixels, the Dice sums run
    over labelled pixels only. ``None``: every pixel counts (the same numbers as before).
    """
    pw = torch.tensor(pos_weight, dtype=logits.dtype)
    if valid is None:
        bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=pw)
        p = torch.sigmoid(logits)
    else:
        v = valid.to(logits.dtype)
        per_px = F.binary_cross_entropy_with_logits(logits, target, pos_weight=pw,
                                                    reduction="none")
        bce = (per_px * v).sum() / v.sum().clamp_min(1.0)
        p = torch.sigmoid(logits) * v
        target = target * v
    if dice_weight == 0:
        return bce
    if valid is None:
        p = torch.sigmoid(logits)
    inter = (p * target).sum()
    dice = 1.0 - (2.0 * inter + 1.0) / (p.sum() + target.sum() + 1.0)
    return bce + dice_weight * dice


def _augment_photometry(im: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """What real cameras and mosaics do to a frame: gamma, contrast, blur, noise, hot pixels.

    ``im`` is float32 in [0, 1]; the result is quantised back to 8-bit levels. Gamma
    0.6-1.6, contrast about the mean x0.6-1.5 (clipped), Gaussian blur sigma 0-1 px on a
    third of the crops, read noise 0-3 DN, and 0.2 % salt-and-pepper pixels on a tenth.
    Global gain alone is not applied: the network standardises each image, so brightness
    robustness is tested, not trained (the paper's protocol).
    """
    g = float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    out = np.power(np.clip(im, 0.0, 1.0), g)
    m = float(out.mean())
    out = m + (out - m) * float(rng.uniform(0.6, 1.5))
    if rng.random() < 1 / 3:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.3, 1.0)))
    out = out + rng.normal(0.0, rng.uniform(0.0, 3.0) / 255.0, out.shape).astype(np.float32)
    if rng.random() < 0.1:
        k = max(1, int(0.002 * out.size))
        idx = rng.integers(0, out.size, k)
        out.reshape(-1)[idx] = rng.integers(0, 2, k).astype(np.float32)
    return (np.round(np.clip(out, 0.0, 1.0) * 255.0) / 255.0).astype(np.float32)


def _sample_batch(ds: RimDataset, index: np.ndarray, rng: np.random.Generator, batch: int,
                  crop: int, *, augment: bool = False
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Random crops with random flips and quarter turns from frames ``index``: images,
    masks, and the crops of :attr:`RimDataset.valid` (``None`` when the set has none).

    With ``augment``, each crop also gets :func:`_augment_photometry`.
    """
    _, h, w = ds.images.shape
    frames = rng.choice(index, size=batch)
    y0 = rng.integers(0, h - crop + 1, batch)
    x0 = rng.integers(0, w - crop + 1, batch)
    turns = rng.integers(0, 4, batch)
    flips = rng.integers(0, 2, batch)
    xs = np.empty((batch, 1, crop, crop), np.float32)
    ys = np.empty_like(xs)
    vs = None if ds.valid is None else np.empty_like(xs)
    for j in range(batch):
        win = (frames[j], slice(y0[j], y0[j] + crop), slice(x0[j], x0[j] + crop))
        im, mk = np.rot90(ds.images[win], turns[j]), np.rot90(ds.masks[win], turns[j])
        if flips[j]:
            im, mk = im[:, ::-1], mk[:, ::-1]
        x = np.ascontiguousarray(im, dtype=np.float32) / np.float32(255.0)
        xs[j, 0] = _augment_photometry(x, rng) if augment else x
        ys[j, 0] = mk
        if vs is not None:  # same crop, turn and flip; no draw, so the stream is unchanged
            v = np.rot90(ds.valid[win], turns[j])
            vs[j, 0] = v[:, ::-1] if flips[j] else v
    return torch.from_numpy(xs), torch.from_numpy(ys), \
        None if vs is None else torch.from_numpy(vs)


# --------------------------------------------------------------------------------------------
# Evaluation on whole frames: validation and threshold calibration
# --------------------------------------------------------------------------------------------


def _predict_frames(model: UNet, ds: RimDataset, index: Sequence[int]) -> list[np.ndarray]:
    return [model.predict_proba(ds.images[i] / np.float32(255.0)) for i in index]


def _scores_at(probs: list[np.ndarray], ds: RimDataset, index: Sequence[int],
               thresholds: Sequence[float], post: PostprocessConfig) -> list[dict[str, float]]:
    from lunanet.detect.metrics import aggregate_matches, match_detections

    out = []
    for t in thresholds:
        cfg = PostprocessConfig(**{**post.to_dict(), "threshold": float(t)})
        matches = []
        for p, i in zip(probs, index, strict=True):
            dets = probability_to_ellipses(p, cfg)
            truth, cid = ds.frame_truth(i)
            matches.append(match_detections(dets, truth, cid, p.shape))
        s = aggregate_matches(matches)
        out.append({"threshold": float(t), "precision": s.precision, "recall": s.recall,
                    "f1": s.f1, "center_error_px": s.center_error_px,
                    "radius_error_frac": s.radius_error_frac, "n_detections": s.n_detections})
    return out


def calibrate_threshold(
    model: UNet,
    ds: RimDataset,
    index: Sequence[int] | None = None,
    *,
    thresholds: Sequence[float] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95),
    post: PostprocessConfig | None = None,
) -> dict[str, Any]:
    """Precision, recall and F1 against the rim threshold on frames of ``ds``.

    Returns ``{"table": [...], "best_threshold": t, "paper_threshold": 0.9, ...}``, where the
    best threshold maximises F1 (micro-averaged over the frames, matched as in
    :mod:`lunanet.detect.metrics`) and the rim-probability percentiles on true rim pixels say
    whether the network reaches the paper's 0.9.
    """
    idx = list(range(len(ds))) if index is None else [int(i) for i in index]
    post = post or PostprocessConfig()
    probs = _predict_frames(model, ds, idx)
    table = _scores_at(probs, ds, idx, thresholds, post)
    f1 = np.array([r["f1"] if np.isfinite(r["f1"]) else -1.0 for r in table])
    best = table[int(np.argmax(f1))]
    on_rim = np.concatenate([p[ds.masks[i] > 0] for p, i in zip(probs, idx, strict=True)])
    pct = (np.percentile(on_rim, [50, 90, 99]).tolist() if len(on_rim) else [np.nan] * 3)
    return {
        "table": table,
        "best_threshold": best["threshold"],
        "best_f1": best["f1"],
        "paper_threshold": 0.9,
        "rim_probability_percentiles": {"p50": pct[0], "p90": pct[1], "p99": pct[2]},
        "fraction_rim_pixels_above_0.9": float(np.mean(on_rim > 0.9)) if len(on_rim) else None,
        "n_frames": len(idx),
    }


# --------------------------------------------------------------------------------------------
# The training loop
# --------------------------------------------------------------------------------------------


#: Accepted range of every numeric setting: name -> (command-line option, lowest, highest,
#: whole number). Checked by :class:`TrainConfig` before any work; ``dataset.n_frames`` also
#: must leave a training frame after the validation split.
LIMITS: dict[str, tuple[str | None, float, float, bool]] = {
    "dataset.n_frames": ("--frames", 2, 1_000_000, True),
    "steps": ("--steps", 1, 100_000_000, True),
    "batch_size": ("--batch-size", 1, 4096, True),
    "crop_px": ("--crop-px", 32, 2048, True),
    "width": ("--width", 1, 512, True),
    "lr": ("--lr", 0.0, 1.0, False),  # exclusive low end (see _check_range)
    "warmup_steps": ("--warmup-steps", 0, 100_000_000, True),
    "pos_weight": ("--pos-weight", 0.0, 1000.0, False),  # exclusive low end
    "val_every": ("--val-every", 1, 100_000_000, True),
    "val_frames": (None, 1, 1_000_000, True),
    "checkpoint_every_s": ("--checkpoint-every-s", 0.0, 604_800.0, False),
    "threads": ("--threads", 1, 1024, True),
    "seed": ("--seed", 0, 2**63 - 1, True),
    "wac_frames": ("--wac-frames", 0, 1_000_000, True),
    "wac_val_frames": ("--wac-val-frames", 0, 1_000_000, True),
    "loader_threads": ("--loader-threads", 0, 64, True),
}
#: Settings whose low end is excluded (a learning rate or a weight of 0 trains nothing).
_EXCLUSIVE_LOW = ("lr", "pos_weight")
#: Largest ``batch_size * crop_px**2 * width`` a step may take: about 8 GB of activations and
#: gradients on the CPU (measured: ~1.9 kB a pixel at width 16), e.g. 64 crops of 256 px at
#: width 16. A crop of 4096 px would need over 200 GB and be killed without a word.
MAX_STEP_LOAD = 64 * 256 * 256 * 16


def _check_range(label: str, v: Any, low: float, high: float, whole: bool, *,
                 exclusive: bool = False) -> None:
    """Refuse ``v`` outside ``low..high`` (a whole number where ``whole``; ``low`` itself
    refused where ``exclusive``), in one line naming ``label`` and the range."""
    if whole:
        ok = isinstance(v, int | np.integer) and not isinstance(v, bool) and low <= v <= high
        if not ok and isinstance(v, float) and v.is_integer():
            ok = low <= v <= high
        if not ok:
            raise ConfigError(f"{label} must be a whole number in {low}..{high}; got {v}")
        return
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = math.nan
    if not ((low < x if exclusive else low <= x) and x <= high):
        lo = f"({low:g}" if exclusive else f"[{low:g}"
        raise ConfigError(f"{label} must be a number in {lo}, {high:g}]; got {v}")


def _n_val(n: int, val_fraction: float) -> int:
    """Validation frames of a data set of ``n`` frames (:func:`_split`)."""
    return max(1, int(round(val_fraction * n)))


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (saved to ``config.json``).

    Parameters
    ----------
    out_dir : str
        Folder of the data-set cache, checkpoints and logs.
    dataset : DatasetConfig
        What to render.
    width, dropout, batchnorm : int, float, bool
        :class:`~lunanet.detect.unet.UNetConfig` of the network.
    steps, batch_size, crop_px : int
        Optimiser steps, crops per step, crop side (px; a multiple of 8).
    lr, lr_min, warmup_steps : float, float, int
        Adam learning rate, cosine floor, linear warm-up.
    pos_weight, dice_weight : float
        See :func:`rim_loss`.
    val_fraction : float
        Fraction of the frames kept for validation (whole 256x256 frames).
    val_every, val_frames : int
        Validate every this many steps on at most this many validation frames.
    checkpoint_every_s : float
        Seconds between checkpoints (and one at the end).
    threads : int
        ``torch.set_num_threads`` during training.
    seed : int
        Seed of the weights, the split, the crops and dropout.
    synthetic : bool
        Train on :func:`make_synthetic_dataset` frames instead of rendered ones (smoke runs).
    init_from : str or None
        Fine-tuning: start from the weights of this checkpoint (``best.pt`` or
        ``checkpoint.pt`` of an earlier run with the same network), with a fresh optimiser and
        learning-rate schedule; None starts from random weights (seeded).
    augment : bool
        Photometric augmentation of the training crops (gamma, contrast, blur, noise, hot
        pixels; see ``_augment_photometry``), for real imagery.
    wac_frames, wac_val_frames : int
        Real LROC WAC frames of the train and validation regions
        (:func:`lunanet.detect.datasets.build_wac_dataset`, seeds ``seed + 1`` and
        ``seed + 2``) added to the rendered frames. With ``wac_val_frames`` the run validates
        (and calibrates its threshold) on those validation-region frames only.
    wac_gsd_range_m : (float, float)
        Ground samples of the WAC frames, m/px.
    extra_datasets : tuple of str
        Further cached data sets (``.npz`` of :meth:`RimDataset.save`, e.g. real-world
        renders) to train on.
    real_dir : str or None
        Folder of the real data set (:func:`lunanet.render.imagery.find_real_dir`).
    device : str
        Where the network trains: ``"cpu"``, ``"cuda"`` / ``"cuda:N"`` (an NVIDIA GPU; refused
        when this torch build sees none) or ``"auto"`` (CUDA when available, else CPU).
        Checkpoints hold CPU tensors either way, so a GPU run's weights load and resume on the
        CPU. Not part of a run's identity: a run may resume on another device (on CUDA the
        resumed run is not bit for bit the uninterrupted one: cuDNN kernels and the CUDA
        dropout generator are not the CPU's).
    loader_threads : int
        0: the training crops of each step are drawn on the training thread from one seeded
        stream (the CPU recipes' behaviour). N >= 1: N threads draw the batches ahead of the
        optimiser, batch ``k`` from its own generator seeded by ``(seed, k)``, so the batches
        are the same whatever the thread timing, and a resumed run draws the uninterrupted
        one's; for a GPU, which one thread cannot feed.
    """

    out_dir: str = ".train/run"
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    width: int = 16
    dropout: float = 0.15
    batchnorm: bool = True
    steps: int = 16000
    batch_size: int = 8
    crop_px: int = 128
    lr: float = 1e-3
    lr_min: float = 2e-5
    warmup_steps: int = 200
    pos_weight: float = 3.0
    dice_weight: float = 1.0
    val_fraction: float = 0.1
    val_every: int = 500
    val_frames: int = 64
    checkpoint_every_s: float = 180.0
    threads: int = 2
    seed: int = 0
    synthetic: bool = False
    init_from: str | None = None
    augment: bool = False
    wac_frames: int = 0
    wac_val_frames: int = 0
    wac_gsd_range_m: tuple[float, float] = (1895.0, 3790.0)
    extra_datasets: tuple[str, ...] = ()
    real_dir: str | None = None
    device: str = "cpu"
    loader_threads: int = 0

    def __post_init__(self) -> None:
        """Check every setting against its range (:data:`LIMITS`), before any work."""
        net = UNetConfig(width=self.width, dropout=self.dropout, batchnorm=self.batchnorm) \
            if isinstance(self.width, int) and 1 <= self.width <= 512 else UNetConfig()
        for name, (option, low, high, whole) in LIMITS.items():
            v = getattr(self.dataset, name[8:]) if name.startswith("dataset.") else \
                getattr(self, name)
            label = f"{option} ({name})" if option else name
            if name == "crop_px":  # also a multiple of what the network halves
                ok = isinstance(v, int) and low <= v <= high and v % net.multiple == 0
                if not ok:
                    raise ConfigError(f"{label} must be a multiple of {net.multiple} (the "
                                      f"network halves it {net.levels} times) in {low}..{high}; "
                                      f"got {v}")
                continue
            _check_range(label, v, low, high, whole, exclusive=name in _EXCLUSIVE_LOW)
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in (0, 1); got {self.val_fraction}")
        n = int(self.dataset.n_frames)
        if n - _n_val(n, self.val_fraction) < 1:
            raise ConfigError(
                f"--frames (dataset.n_frames) {n} leaves no training frame after the "
                f"validation split (val_fraction {self.val_fraction}); give more frames")
        if not 0 <= self.lr_min <= self.lr:
            raise ConfigError(f"need 0 <= lr_min <= lr; got lr {self.lr}, lr_min {self.lr_min}")
        UNetConfig(width=self.width, dropout=self.dropout, batchnorm=self.batchnorm)
        load = self.batch_size * self.crop_px ** 2 * self.width
        if load > MAX_STEP_LOAD:
            raise ConfigError(
                f"--batch-size x --crop-px^2 x --width = {self.batch_size} x {self.crop_px}^2 x "
                f"{self.width} = {load} is over the limit of {MAX_STEP_LOAD} (about 8 GB of "
                "training memory; e.g. batch 64 of 256 px crops at width 16): lower one of them")
        if self.synthetic:
            unused = [opt for opt, given in (
                ("--extra-dataset", bool(self.extra_datasets)),
                ("--wac-frames", bool(self.wac_frames)),
                ("--wac-val-frames", bool(self.wac_val_frames)),
                (f"--world {self.dataset.world}", self.dataset.world != "synthetic"),
                ("--dem-dir", self.dataset.dem_dir is not None)) if given]
            if unused:
                raise ConfigError(
                    f"{', '.join(unused)}: not used with --synthetic (which trains on generated "
                    f"frames only); leave {'it' if len(unused) == 1 else 'them'} out, or drop "
                    "--synthetic to train on rendered frames")
        _check_device_name(self.device)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        ds = dict(d.pop("dataset", {}))
        for k in ("gsd_range_m", "sun_el_range_deg"):
            if k in ds:
                ds[k] = tuple(ds[k])
        for k in ("wac_gsd_range_m", "extra_datasets"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(dataset=DatasetConfig(**ds), **d)


@dataclass(frozen=True)
class TrainResult:
    """What a finished (or stopped) run left behind."""

    out_dir: str
    step: int
    steps: int
    finished: bool
    elapsed_s: float
    train_loss: float
    best_val_f1: float
    checkpoint: str
    best_checkpoint: str
    calibration: dict | None
    n_parameters: int
    seconds_per_step: float

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON (``nan`` becomes ``None``)."""
        return _json_clean(asdict(self))


def _lr_at(cfg: TrainConfig, step: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1 + math.cos(math.pi * min(frac, 1.0)))


#: Fields added after runs were made: a checkpoint without them was made with these values.
_LATER_FIELDS: dict[str, Any] = {"device": "cpu", "loader_threads": 0}
#: Fields that do not change what a run computes (left out of the resume check).
_NOT_IDENTITY = ("steps", "device", "out_dir")
#: Side of the frames :func:`build_dataset` renders (``Camera()``), px.
RENDERED_FRAME_PX = 256
#: What a training run keeps in its folder besides its record (``config.json``, the marker of
#: :func:`claim_training_folder`): caches verified when read.
_RUN_CACHES = ("dataset.npz", "wac_train.npz", "wac_val.npz")


def _identity(train_config: dict[str, Any]) -> dict[str, Any]:
    """The settings that make a run (flattened, ``dataset.n_frames``), for comparisons: JSON
    values, fields added later at their old values, :data:`_NOT_IDENTITY` left out."""
    d = {**_LATER_FIELDS, **json.loads(json.dumps(train_config))}
    flat: dict[str, Any] = {}
    for k, v in d.items():
        if k in _NOT_IDENTITY:
            continue
        if isinstance(v, dict):
            flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            flat[k] = v
    return flat


def _folder_run_differs(folder: Path, cfg: TrainConfig) -> str | None:
    """None when ``folder`` holds a training run of ``cfg`` (its ``config.json``, else its
    ``checkpoint.pt``), else what differs, in a few words."""
    cj = folder / "config.json"
    try:
        if cj.exists():
            saved = json.loads(cj.read_text())
        else:
            saved = _load_checkpoint(folder / "checkpoint.pt")["train_config"]
    except (OSError, ValueError, UnicodeDecodeError, ModelError) as exc:
        return f"its {cj.name if cj.exists() else 'checkpoint.pt'} cannot be read: " \
               f"{' '.join(str(exc).split())[:120]}"
    if not isinstance(saved, dict) or not {"steps", "dataset", "lr"} <= set(saved):
        return f"its {cj.name} is no LunaNet training config"
    a, b = _identity(saved), _identity(cfg.to_dict())
    diffs = [f"{k} {b.get(k)!r} asked, {a.get(k)!r} in the folder"
             for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if not diffs:
        return None
    return "config differs: " + "; ".join(diffs[:4]) + ("; ..." if len(diffs) > 4 else "")


def claim_training_folder(cfg: TrainConfig) -> Any:
    """Claim ``cfg.out_dir`` for a training run: the output-folder policy
    (:func:`lunanet.outputs.claim_run_folder`) with ``config.json`` (or ``checkpoint.pt``) as
    the run's record and the data-set caches as its own files.

    Returns
    -------
    lunanet.outputs.RunFolder
        Locked (``existing``: it holds this run, to resume).

    Raises
    ------
    ConfigError
        The folder holds another training run (naming what differs).
    OutputError
        It holds another command's run or someone's files, or another process trains into
        it (naming its pid).
    """
    from lunanet.outputs import claim_run_folder

    return claim_run_folder(cfg.out_dir, kind="training run",
                            markers=("config.json", "checkpoint.pt"), own=_RUN_CACHES,
                            compare=lambda folder: _folder_run_differs(folder, cfg))


def _check_device_name(name: str) -> None:
    ok = name in ("cpu", "cuda", "auto") or (
        name.startswith("cuda:") and name[5:].isdigit())
    if not ok:
        raise ConfigError(f"device must be cpu, cuda, cuda:N or auto; got {name!r}")


def resolve_device(name: str) -> torch.device:
    """The torch device of a :class:`TrainConfig` ``device`` name.

    Raises
    ------
    ConfigError
        A CUDA device was asked for and this torch build sees none (or not that one).
    """
    _check_device_name(name)
    if name == "cpu":
        return torch.device("cpu")
    available = torch.cuda.is_available()
    if name == "auto":
        return torch.device("cuda" if available else "cpu")
    if not available:
        raise ConfigError(
            f"device {name!r}: this torch build ({torch.__version__}) sees no CUDA GPU; "
            "use --device cpu, or --device auto to take a GPU only when there is one")
    index = int(name[5:]) if ":" in name else 0
    if index >= torch.cuda.device_count():
        raise ConfigError(f"device {name!r}: only {torch.cuda.device_count()} CUDA device(s)")
    return torch.device(name)


def _step_batch(ds: RimDataset, index: np.ndarray, cfg: TrainConfig,
                step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The batch of ``step`` when batches are drawn ahead (``loader_threads`` >= 1)."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3, int(step)]))
    return _sample_batch(ds, index, rng, cfg.batch_size, cfg.crop_px, augment=cfg.augment)


class _BatchesAhead:
    """Batches of steps ``start, start + 1, ...`` drawn by a thread pool, kept in order."""

    def __init__(self, ds: RimDataset, index: np.ndarray, cfg: TrainConfig, start: int) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=cfg.loader_threads,
                                        thread_name_prefix="lunanet-batches")
        self._args = (ds, index, cfg)
        self._depth = 2 * cfg.loader_threads
        self._next = start
        self._queue: list = []
        self._fill(cfg.steps)

    def _fill(self, steps: int) -> None:
        while len(self._queue) < self._depth and self._next < steps:
            self._queue.append(self._pool.submit(_step_batch, *self._args, self._next))
            self._next += 1

    def take(self, steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        batch = self._queue.pop(0).result()
        self._fill(steps)
        return batch

    def close(self) -> None:
        for f in self._queue:
            f.cancel()
        self._pool.shutdown(wait=True)


def _atomic_torch_save(obj: Any, path: Path) -> None:
    atomic_write(path, lambda tmp: torch.save(obj, tmp))


def _load_checkpoint(path: Path) -> dict[str, Any]:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(ck, dict) or "model" not in ck or "train_config" not in ck:
        raise ModelError(f"{path} is not a LunaNet training checkpoint")
    return ck


def _load_initial_weights(path: Path) -> dict[str, Any]:
    """``model`` state and ``unet_config`` of a checkpoint or of an exported weights file."""
    if not path.is_file():
        raise DataNotFoundError(f"--init-from: no file at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelError(f"cannot read {path}: {exc}") from exc
    if isinstance(blob, dict) and blob.get("format") in _READABLE_WEIGHTS_FORMATS:
        return {"model": blob["state_dict"], "unet_config": blob["unet_config"]}
    return _load_checkpoint(path)


def _split(n: int, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
    perm = rng.permutation(n)
    n_val = _n_val(n, cfg.val_fraction)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _append_log(path: Path, row: dict[str, Any]) -> None:
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    with open(path, "a") as fh:
        fh.write(json.dumps({k: clean(v) for k, v in row.items()}) + "\n")


def _run_dataset(cfg: TrainConfig, *, progress: bool) -> RimDataset:
    """The frames a run trains on: synthetic, or rendered (cached in the run folder).

    With real-imagery sources configured (``wac_frames``, ``wac_val_frames``,
    ``extra_datasets``) they are appended after the rendered frames, the WAC validation
    frames last; ``meta["val_index"]`` then names those validation frames.
    """
    if cfg.synthetic:
        return make_synthetic_dataset(cfg.dataset.n_frames, cfg.dataset.seed, size=cfg.crop_px,
                                      max_craters=6)
    out = Path(cfg.out_dir)
    rendered = build_dataset(cfg.dataset, cache=out / "dataset.npz", progress=progress)
    if not (cfg.wac_frames or cfg.wac_val_frames or cfg.extra_datasets):
        return rendered
    from lunanet.catalog import load_catalog

    cat = load_catalog()
    parts = [rendered]
    if cfg.wac_frames:
        parts.append(build_wac_dataset("train", cfg.wac_frames, cfg.seed + 1, catalog=cat,
                                       gsd_range_m=cfg.wac_gsd_range_m, real_dir=cfg.real_dir,
                                       cache=out / "wac_train.npz", progress=progress))
    parts.extend(load_dataset(p) for p in cfg.extra_datasets)
    n_val = 0
    if cfg.wac_val_frames:
        val = build_wac_dataset("val", cfg.wac_val_frames, cfg.seed + 2, catalog=cat,
                                gsd_range_m=cfg.wac_gsd_range_m, real_dir=cfg.real_dir,
                                cache=out / "wac_val.npz", progress=progress)
        parts.append(val)
        n_val = len(val)
    ds = concat_datasets(parts)
    if n_val:
        ds.meta["val_index"] = list(range(len(ds) - n_val, len(ds)))
    return ds


def train(
    config: TrainConfig,
    *,
    resume: bool = False,
    progress: bool = True,
    dataset: RimDataset | None = None,
    val_index: np.ndarray | None = None,
    max_minutes: float | None = None,
    stop_at_step: int | None = None,
) -> TrainResult:
    """Train the U-Net; see the module docstring for the protocol and the files written.

    Parameters
    ----------
    config : TrainConfig
    resume : bool
        Continue from ``out_dir/checkpoint.pt`` (which must exist and have been made with the
        same configuration, ``steps`` aside). The resumed run is the uninterrupted one, step
        for step. Without it, a folder holding this run (same configuration) is resumed all
        the same, and a new or empty one starts a new run (:func:`claim_training_folder`).
    progress : bool
        Show tqdm bars.
    dataset : RimDataset, optional
        Use these frames instead of building/reading the data set.
    val_index : numpy.ndarray of int, optional
        Frames of ``dataset`` to validate on (e.g. frames of a validation region); all the
        others are trained on. Default: the seeded ``val_fraction`` split.
    max_minutes : float, optional
        Stop (with a checkpoint) after this much wall time; resume to go on.
    stop_at_step : int, optional
        Stop (with a checkpoint) once this step is reached; resume to go on.

    Raises
    ------
    ConfigError, OutputError
        ``out_dir`` holds another run or someone's files, or another process trains into it
        (:func:`claim_training_folder`: the folder is left as it was).
    KeyboardInterrupt
        A signal or Ctrl-C: the steps done so far are saved in ``checkpoint.pt`` first (at a
        step boundary, so the resumed run is the uninterrupted one).
    """
    from tqdm.auto import tqdm

    # Imported now, not at the first validation: a long run must not pick up half-edited files.
    import lunanet.detect.metrics  # noqa: F401
    from lunanet.interrupt import critical

    cfg = config
    out = Path(cfg.out_dir)
    if max_minutes is not None:
        _check_range("--max-minutes (max_minutes)", max_minutes, 0.0, 1e7, False, exclusive=True)
    if dataset is None and not cfg.synthetic and cfg.crop_px > RENDERED_FRAME_PX:
        raise ConfigError(f"--crop-px (crop_px) {cfg.crop_px} exceeds the rendered frames "
                          f"({RENDERED_FRAME_PX} px a side); give at most {RENDERED_FRAME_PX}")
    ck_path, best_path, log_path = out / "checkpoint.pt", out / "best.pt", out / "log.jsonl"
    if resume and not ck_path.is_file():  # before the folder is made or claimed
        raise DataNotFoundError(f"nothing to resume: no checkpoint at {ck_path}")
    folder = claim_training_folder(cfg)  # new, this run's (resumed) or refused; locked
    if folder.existing and not resume and ck_path.is_file():
        resume = True  # the folder holds this very run: go on from its checkpoint
        if progress:
            print(f"{out} holds this training run (same configuration): resuming it from "
                  f"{ck_path.name}", file=sys.stderr)
    if not folder.existing:  # claim the folder at once: a later run sees whose it is
        try:
            atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
        except BaseException:
            folder.release()
            raise
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        ds = dataset if dataset is not None else _run_dataset(cfg, progress=progress)
        if val_index is None and "val_index" in ds.meta:
            val_index = np.asarray(ds.meta["val_index"], dtype=int)
        if ds.images.shape[1] < cfg.crop_px or ds.images.shape[2] < cfg.crop_px:
            raise ConfigError(
                f"crop_px {cfg.crop_px} exceeds the frames ({ds.images.shape[1:]}) of the data set"
            )
        if val_index is None:
            train_idx, val_idx = _split(len(ds), cfg)
        else:
            val_idx = np.unique(np.asarray(val_index, dtype=int))
            if len(val_idx) == 0 or val_idx[0] < 0 or val_idx[-1] >= len(ds):
                raise ConfigError(f"val_index must name frames 0..{len(ds) - 1}")
            train_idx = np.setdiff1d(np.arange(len(ds)), val_idx)
        if len(train_idx) == 0:
            raise ConfigError(f"no training frame left: the {len(ds)} frames of the data set "
                              "are all validation frames; give more frames")
        val_idx = val_idx[: cfg.val_frames]

        device = resolve_device(cfg.device)
        if device.type == "cuda":  # TF32 convolutions: the usual speed-up, ample for a U-Net
            torch.backends.cudnn.benchmark = True
            torch.backends.cudnn.allow_tf32 = True
            torch.backends.cuda.matmul.allow_tf32 = True
        torch.manual_seed(cfg.seed)
        model = UNet(UNetConfig(width=cfg.width, dropout=cfg.dropout, batchnorm=cfg.batchnorm))
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2]))
        step, elapsed, best_f1 = 0, 0.0, -1.0
        if cfg.init_from is not None and not resume:
            init = _load_initial_weights(Path(cfg.init_from))
            if init.get("unet_config") != model.config.to_dict():
                raise ConfigError(
                    f"--init-from {cfg.init_from}: its network {init.get('unet_config')} is not "
                    f"the one configured here {model.config.to_dict()}"
                )
            model.load_state_dict(init["model"])
        model.to(device)
        # After the move: Adam keeps its state on the parameters' device.
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        if resume:
            if not ck_path.is_file():
                raise DataNotFoundError(f"nothing to resume: no checkpoint at {ck_path}")
            ck = _load_checkpoint(ck_path)
            saved = {**_LATER_FIELDS, **ck["train_config"]}
            saved = {k: v for k, v in saved.items() if k not in _NOT_IDENTITY}
            now = {k: v for k, v in json.loads(json.dumps(cfg.to_dict())).items()
                   if k not in _NOT_IDENTITY}
            if saved != now:
                diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
                raise ConfigError(
                    f"checkpoint {ck_path} was made with another configuration (differs in "
                    f"{', '.join(diff)}); resume with the same options or use a new --out"
                )
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            step, elapsed = int(ck["step"]), float(ck["elapsed_s"])
            best_f1 = float(ck.get("best_val_f1", -1.0))
            rng.bit_generator.state = json.loads(ck["numpy_rng"])
            torch.set_rng_state(ck["torch_rng"])
            if device.type == "cuda" and "cuda_rng" in ck:
                torch.cuda.set_rng_state(ck["cuda_rng"], device)
        else:
            log_path.unlink(missing_ok=True)
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")

        def save(path: Path, *, final: bool = False) -> None:
            extra = {"cuda_rng": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}
            _atomic_torch_save({
                **extra,
                "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                "optimizer": opt.state_dict(),
                "step": step,
                "elapsed_s": elapsed,
                "best_val_f1": best_f1,
                "numpy_rng": json.dumps(rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(),
                "train_config": json.loads(json.dumps(cfg.to_dict())),
                "unet_config": model.config.to_dict(),
                "n_parameters": count_parameters(model),
                "final": final,
            }, path)

        model.train()
        t_run = time.perf_counter()
        t_last = t_ck = time.perf_counter()
        loss_acc, n_acc, last_loss = 0.0, 0, float("nan")
        bar = tqdm(total=cfg.steps, initial=step, desc="training", disable=not progress)
        ahead = _BatchesAhead(ds, train_idx, cfg, step) if cfg.loader_threads else None
        try:
            while step < cfg.steps:
                # One whole step or none: a signal waits for its end (lunanet.interrupt), so the
                # checkpoint saved on interruption is at a step boundary.
                with critical():
                    for g in opt.param_groups:
                        g["lr"] = _lr_at(cfg, step)
                    if ahead is not None:
                        x, y, v = ahead.take(cfg.steps)
                    else:
                        x, y, v = _sample_batch(ds, train_idx, rng, cfg.batch_size,
                                                cfg.crop_px, augment=cfg.augment)
                    x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
                    if v is not None:
                        v = v.to(device, non_blocking=True)
                    opt.zero_grad(set_to_none=True)
                    loss = rim_loss(model(x), y, pos_weight=cfg.pos_weight,
                                    dice_weight=cfg.dice_weight, valid=v)
                    if not torch.isfinite(loss):
                        raise ModelError(f"training diverged at step {step} (loss {loss.item()})")
                    loss.backward()
                    opt.step()
                    step += 1
                    now_t = time.perf_counter()
                    elapsed += now_t - t_last
                    t_last = now_t
                    loss_acc += float(loss.item())
                    n_acc += 1
                    bar.update(1)
                if step % cfg.val_every == 0 or step == cfg.steps:
                    last_loss = loss_acc / max(n_acc, 1)
                    row = _validate(model, ds, val_idx, cfg)
                    model.train()
                    f1 = row["val_f1_best"]
                    row.update({"step": step, "train_loss": last_loss, "lr": _lr_at(cfg, step - 1),
                                "elapsed_s": elapsed, "s_per_step": elapsed / max(step, 1)})
                    _append_log(log_path, row)
                    bar.set_postfix(loss=f"{last_loss:.3f}", val_f1=f"{f1:.3f}")
                    loss_acc, n_acc = 0.0, 0
                    t_last = time.perf_counter()  # validation time is not training time
                    if math.isfinite(f1) and f1 > best_f1:
                        best_f1 = f1
                        save(best_path)
                if time.perf_counter() - t_ck >= cfg.checkpoint_every_s:
                    save(ck_path)
                    t_ck = time.perf_counter()
                if max_minutes is not None and time.perf_counter() - t_run > 60 * max_minutes:
                    break
                if stop_at_step is not None and step >= stop_at_step:
                    break
        except KeyboardInterrupt:
            bar.close()
            save(ck_path)  # nothing trained is lost: resuming goes on from this step
            raise
        finally:
            if ahead is not None:
                ahead.close()
        bar.close()
        done = step >= cfg.steps
        save(ck_path, final=done)
        if not best_path.is_file():
            save(best_path)
        # Threshold calibration of the best checkpoint on the validation frames (also after a
        # --max-minutes stop, so an unfinished run can still be exported with a calibration).
        best_model = UNet(UNetConfig(width=cfg.width, dropout=cfg.dropout, batchnorm=cfg.batchnorm))
        best_model.load_state_dict(_load_checkpoint(best_path)["model"])
        calibration = calibrate_threshold(best_model, ds, val_idx)
        calibration["checkpoint"] = str(best_path)
        calibration["step"] = int(_load_checkpoint(best_path)["step"])
        atomic_write_text(out / "calibration.json",
                          json.dumps(_json_clean(calibration), indent=2) + "\n")
        return TrainResult(
            out_dir=str(out), step=step, steps=cfg.steps, finished=done, elapsed_s=elapsed,
            train_loss=last_loss, best_val_f1=best_f1, checkpoint=str(ck_path),
            best_checkpoint=str(best_path), calibration=calibration,
            n_parameters=count_parameters(model), seconds_per_step=elapsed / max(step, 1),
        )
    finally:
        torch.set_num_threads(prev_threads)
        folder.release()


def _json_clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _validate(model: UNet, ds: RimDataset, val_idx: np.ndarray, cfg: TrainConfig) -> dict:
    model.eval()
    losses, probs = [], []
    m = model.config.multiple
    dev = next(model.parameters()).device
    with torch.inference_mode():
        for i in val_idx:
            if ds.images.shape[1] % m or ds.images.shape[2] % m:
                probs.append(model.predict_proba(ds.images[i] / np.float32(255.0)))
                continue
            x = torch.from_numpy(ds.images[i] / np.float32(255.0))[None, None].to(dev)
            y = torch.from_numpy(ds.masks[i].astype(np.float32))[None, None].to(dev)
            v = None if ds.valid is None else \
                torch.from_numpy(ds.valid[i].astype(np.float32))[None, None].to(dev)
            logits = model(x)
            losses.append(float(rim_loss(logits, y, pos_weight=cfg.pos_weight,
                                         dice_weight=cfg.dice_weight, valid=v)))
            probs.append(torch.sigmoid(logits)[0, 0].float().cpu().numpy().copy())
    table = _scores_at(probs, ds, val_idx, (0.5, 0.7, 0.9), PostprocessConfig())
    on_rim = np.concatenate([p[ds.masks[i] > 0] for p, i in zip(probs, val_idx, strict=True)])
    row: dict[str, Any] = {"val_loss": float(np.mean(losses)) if losses else float("nan")}
    for r in table:
        t = f"{r['threshold']:.1f}"
        row[f"val_p@{t}"] = r["precision"]
        row[f"val_r@{t}"] = r["recall"]
        row[f"val_f1@{t}"] = r["f1"]
    f1s = [r["f1"] for r in table if np.isfinite(r["f1"])]
    row["val_f1_best"] = max(f1s) if f1s else float("nan")
    row["val_rim_p90"] = float(np.percentile(on_rim, 90)) if len(on_rim) else float("nan")
    return row


# --------------------------------------------------------------------------------------------
# Export to the shipped weights file
# --------------------------------------------------------------------------------------------


def recalibrate(checkpoint: str | os.PathLike, *, n_frames: int | None = None,
                progress: bool = True) -> dict[str, Any]:
    """Redo the threshold calibration of a checkpoint with the current post-processing.

    The validation frames are those of the checkpoint's own run (its data-set cache in the
    checkpoint's folder, rendered again if it is missing, and its split); all of them by
    default, or the first ``n_frames``. Writes
    ``calibration.json`` beside the checkpoint (what :func:`export_weights` reads), with the
    post-processing settings it was made with, and returns it. Use it when the
    post-processing changes after training.
    """
    if n_frames is not None:  # before any frame is rendered
        _check_range("--calibrate-frames (n_frames)", n_frames, 1, 1_000_000, True)
    ck_path = Path(checkpoint)
    if not ck_path.is_file():
        raise DataNotFoundError(f"no checkpoint at {ck_path}")
    ck = _load_checkpoint(ck_path)
    # The run's own frames, from the cache beside the checkpoint (rendered again if missing).
    cfg = replace(TrainConfig.from_dict(ck["train_config"]), out_dir=str(ck_path.parent))
    ds = _run_dataset(cfg, progress=progress)
    if "val_index" in ds.meta:
        val_idx = np.asarray(ds.meta["val_index"], dtype=int)
    else:
        _, val_idx = _split(len(ds), cfg)
    if n_frames is not None:
        val_idx = val_idx[: int(n_frames)]
    model = UNet(UNetConfig(**ck["unet_config"]))
    model.load_state_dict(ck["model"])
    post = PostprocessConfig()
    calibration = calibrate_threshold(model, ds, val_idx, post=post)
    calibration.update({"checkpoint": str(ck_path), "step": int(ck["step"]),
                        "postprocess": {k: v for k, v in post.to_dict().items()
                                        if k != "threshold"}})
    calibration = _json_clean(calibration)  # undefined ratios (no detections) become None
    atomic_write_text(ck_path.parent / "calibration.json", json.dumps(calibration, indent=2) + "\n")
    return calibration


def export_weights(
    checkpoint: str | os.PathLike,
    out_path: str | os.PathLike | None = None,
    *,
    threshold: float | None = None,
) -> dict[str, Any]:
    """Turn a training checkpoint into a shipped weights file and write its SHA-256 beside it.

    Parameters
    ----------
    checkpoint : path
        ``checkpoint.pt`` or ``best.pt`` of a run.
    out_path : path
        Weights file to write; its digest goes to ``<stem>.sha256.json`` beside it
        (:func:`lunanet.detect.lunanet.checksum_path`). Required: the package's shipped
        weights are never a default target (name ``weights/lunanet_unet.pt`` itself to
        replace them).
    threshold : float, optional
        Rim threshold stored with the weights (the detector's default). When omitted it is
        the calibrated ``best_threshold`` of ``calibration.json`` beside the checkpoint, if
        any, else the paper's 0.9.

    Returns
    -------
    dict
        ``path``, ``sha256``, ``threshold``, ``step``, ``n_parameters``, ``size_bytes``,
        ``format`` and ``content_sha256`` (the digest embedded in the file,
        :func:`lunanet.detect.lunanet.weights_content_sha256`).
    """
    from lunanet.detect.lunanet import checksum_path, weights_content_sha256

    if out_path is None:
        raise ConfigError(WEIGHTS_OUT_REQUIRED)
    ck_path = Path(checkpoint)
    if not ck_path.is_file():
        raise DataNotFoundError(f"no checkpoint at {ck_path}")
    ck = _load_checkpoint(ck_path)
    calib_path = ck_path.parent / "calibration.json"
    threshold_source = "argument"
    if threshold is None:
        if calib_path.is_file():
            threshold = float(json.loads(calib_path.read_text())["best_threshold"])
            threshold_source = f"calibrated on validation frames ({calib_path.name})"
        else:
            threshold, threshold_source = 0.9, "paper default"
    PostprocessConfig(threshold=threshold)  # validates
    unet_cfg = UNetConfig(**ck["unet_config"])
    model = UNet(unet_cfg)
    model.load_state_dict(ck["model"])  # checks that the state fits the network
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tc = ck["train_config"]
    payload: dict[str, Any] = {
        "format": WEIGHTS_FORMAT,
        "unet_config": unet_cfg.to_dict(),
        "state_dict": {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()},
        "postprocess": {"threshold": float(threshold)},
        "meta": json.dumps({
            "step": int(ck["step"]),
            "steps": int(tc["steps"]),
            "elapsed_s": float(ck["elapsed_s"]),
            "best_val_f1": float(ck.get("best_val_f1", float("nan"))),
            "n_parameters": int(ck["n_parameters"]),
            "train_config": tc,
            "threshold_source": threshold_source,
            "checkpoint": ck_path.name,
        }),
    }
    # The file carries the digest of its own content, so it is verified on every load even
    # where the .sha256.json below does not travel with it.
    payload["content_sha256"] = weights_content_sha256(payload)
    _atomic_torch_save(payload, out)
    digest = sha256_file(out)
    sha_path = checksum_path(out)
    atomic_write_text(sha_path, json.dumps({"file": out.name, "sha256": digest,
                                            "size_bytes": out.stat().st_size}, indent=2) + "\n")
    return {"path": str(out), "sha256": digest, "sha256_file": str(sha_path),
            "threshold": float(threshold), "threshold_source": threshold_source,
            "step": int(ck["step"]), "n_parameters": int(ck["n_parameters"]),
            "size_bytes": out.stat().st_size, "format": WEIGHTS_FORMAT,
            "content_sha256": payload["content_sha256"]}
