"""LunaNet: the U-Net crater detector with its post-processing, loaded from shipped weights.

References
----------
Downes, L. M., Steiner, T. J. & How, J. P., "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", ACC 2020.
Silburt, A. et al., "Lunar crater identification via deep learning", Icarus 317, 2019.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from lunanet.camera import Ellipse, SurfaceView
from lunanet.detect.base import normalize_image
from lunanet.detect.postprocess import (
    PostprocessConfig,
    merge_scales,
    probability_to_ellipses,
    rescale_ellipses,
)
from lunanet.detect.unet import UNet, UNetConfig, count_parameters, fuse_batchnorm
from lunanet.errors import ConfigError, DataNotFoundError, ImageError, ModelError
from lunanet.files import sha256_file

__all__ = ["DEFAULT_FLIPS", "DEFAULT_WEIGHTS", "FLIP_COUNTS", "MIN_LEVEL_PX", "PYRAMID_SCALES",
           "SINGLE_SCALE", "WEIGHTS_FORMAT", "WEIGHTS_FORMATS", "LunaNetDetector",
           "check_level_sizes", "checksum_path", "cpu_has_bf16", "load_weights", "parse_scales",
           "weights_content_sha256"]

#: The weights shipped in the package; their SHA-256 is in ``lunanet_unet.sha256.json`` (a
#: ``.json`` name so that the package-data globs of pyproject.toml ship it with the weights).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "lunanet_unet.pt"
#: The format :func:`lunanet.detect.train.export_weights` writes: the file carries the SHA-256
#: of its own content (:func:`weights_content_sha256`), checked on every load.
WEIGHTS_FORMAT = "lunanet-unet/2"
#: Formats :func:`load_weights` reads. ``lunanet-unet/1`` has no embedded digest: it loads only
#: with its ``.sha256.json`` beside it (or ``expected_sha256=``).
WEIGHTS_FORMATS = ("lunanet-unet/1", WEIGHTS_FORMAT)
_FORMAT_V1 = WEIGHTS_FORMATS[0]

#: Single-scale inference, the default of :class:`LunaNetDetector` (and so of the navigation
#: loop): the network on the image as it is, what ``measured_noise.json`` was measured with.
SINGLE_SCALE: tuple[float, ...] = (1.0,)
#: The image pyramid (level size over the input's) chosen on the WAC validation region and
#: training-region simulated frames only (model card, section "Multi-scale inference"); the
#: default for real images (:func:`lunanet.detect.evaluate_real.build_detector`).
PYRAMID_SCALES: tuple[float, ...] = (1.0, 0.5, 0.25)
#: Smallest side of a pyramid level, px: levels that would be smaller are skipped.
MIN_LEVEL_PX = 16
#: Test-time flip averaging: how many flips of each image the network sees (1 = none), the
#: default of :class:`LunaNetDetector` (and so of the navigation loop); see its ``flips``
#: parameter. 2 (the image and its left-right mirror) was chosen with the real7 weights on
#: validation data only (``benchmarks/compare_weights.py --flips 1,2``; model card, "Flip
#: averaging"); 4 gained 0.002 more at twice the passes.
DEFAULT_FLIPS = 2
FLIP_COUNTS = (1, 2, 4, 8)


def checksum_path(weights: str | os.PathLike) -> Path:
    """The checksum file of a weights file: ``<stem>.sha256.json`` beside it."""
    w = Path(weights)
    return w.with_name(w.stem + ".sha256.json")


def weights_content_sha256(blob: dict[str, Any]) -> str:
    """SHA-256 of what a weights file means: format, network, post-processing, meta, tensors.

    The digest covers, in this order, the format string, ``unet_config`` and ``postprocess``
    (JSON with sorted keys), the ``meta`` string, and for every state tensor in name order its
    name, dtype, shape and raw bytes (native byte order, C order). It is independent of how
    ``torch.save`` lays out the zip archive, so it can be stored inside the file it checks
    (key ``content_sha256``) and recomputed after loading: any change to a weight, a shape or
    a setting changes it.

    Parameters
    ----------
    blob : dict
        A weights dictionary (``format``, ``unet_config``, ``state_dict``, ``postprocess``,
        ``meta``).

    Returns
    -------
    str
        64 lower-case hex digits.

    Raises
    ------
    ModelError
        ``blob`` lacks one of these keys or holds something other than tensors.
    """
    h = hashlib.sha256()
    try:
        h.update(str(blob["format"]).encode() + b"\n")
        h.update(json.dumps(blob["unet_config"], sort_keys=True).encode() + b"\n")
        h.update(json.dumps(blob.get("postprocess", {}), sort_keys=True).encode() + b"\n")
        h.update(str(blob.get("meta", "")).encode() + b"\n")
        state = blob["state_dict"]
        for name in sorted(state):
            t = state[name]
            if not isinstance(t, torch.Tensor):
                raise TypeError(f"state entry {name!r} is a {type(t).__name__}, not a tensor")
            t = t.detach().cpu().contiguous()
            h.update(f"{name}|{t.dtype}|{tuple(t.shape)}\n".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        raise ModelError(f"not a complete LunaNet weights dictionary: {exc}") from exc
    return h.hexdigest()


def _expected_digest(path: Path) -> str | None:
    sidecar = checksum_path(path)
    if not sidecar.is_file():
        return None
    try:
        record = json.loads(sidecar.read_text())
        digest = str(record["sha256"]).lower()
    except (ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"checksum file {sidecar} is not valid ({exc})") from exc
    if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise ModelError(f"checksum file {sidecar} does not hold a SHA-256 hex digest")
    return digest


def _torch_load_plain(p: Path) -> Any:
    """``torch.load(p, weights_only=True)`` with torch's own noise kept off stderr: its
    pickle-protocol warning, and its advice to load with ``weights_only=False`` (which would
    run whatever code the file holds) in the refusal; our one-line error instead."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        text = " ".join(str(exc).split())
        with open(p, "rb") as fh:
            head = fh.read(2)
        # A raw pickle (protocol marker 0x80) or, inside torch's zip, a pickled object that is
        # not a tensor ("Unsupported global"): code that is never run. Anything else is a file
        # that is not weights at all; torch's advice to load with weights_only=False is not
        # passed on in either case.
        if head[:1] == b"\x80" or "Unsupported global" in text:
            raise ModelError(
                f"{p} is not a LunaNet weights file: it holds pickled Python objects beyond "
                "tensors and plain data, and such files are never loaded (they can run code); "
                "LunaNet weights are written by `lunanet train --export CHECKPOINT`") from None
        why = text.split("WeightsUnpickler error:")[-1].split(" Check the documentation")[0]
        if "weights_only" in why:
            why = type(exc).__name__
        raise ModelError(f"{p} is not a readable LunaNet weights file: {why.strip()[:300]}"
                         ) from None


def load_weights(
    path: str | os.PathLike | None = None, *, expected_sha256: str | None = None
) -> tuple[UNet, dict[str, Any]]:
    """Load a weights file written by :func:`lunanet.detect.train.export_weights`.

    Every load is verified, with or without a checksum file beside the weights:

    * format ``lunanet-unet/2`` (written since the file-integrity fix): the digest of the
      file's content stored inside it (:func:`weights_content_sha256`) must match the content
      loaded; the ``.sha256.json`` beside it and ``expected_sha256`` are checked as well when
      present;
    * format ``lunanet-unet/1`` (older exports, e.g. the first shipped weights): no embedded
      digest, so the file's SHA-256 must match ``expected_sha256`` or the ``.sha256.json``
      beside it; without either the file is refused (it cannot be told from a corrupt copy).

    Parameters
    ----------
    path : path, optional
        Weights file (default: the shipped :data:`DEFAULT_WEIGHTS`).
    expected_sha256 : str, optional
        Required hex digest of the file's bytes. Without it, the digest in
        ``<stem>.sha256.json`` beside the file (:func:`checksum_path`) is required when that
        file exists, and always for the shipped weights.

    Returns
    -------
    (UNet, dict)
        The network in eval mode, and the file's ``postprocess`` settings and ``meta``, the
        ``format`` and how it was verified (``verified_by``: a list of ``"sha256.json"``,
        ``"expected_sha256"``, ``"embedded"``).

    Raises
    ------
    DataNotFoundError
        No file at ``path``.
    ModelError
        Checksum mismatch, not a weights file, an old-format file with no checksum to check
        it against, or weights that do not fit the network.
    """
    p = Path(path) if path is not None else DEFAULT_WEIGHTS
    if not p.is_file():
        raise DataNotFoundError(
            f"no LunaNet weights at {p}; pass the path of a file written by "
            "`lunanet train --export CHECKPOINT`"
        )
    verified: list[str] = []
    if expected_sha256:
        want, source = expected_sha256.lower(), "expected_sha256"
    else:
        want, source = _expected_digest(p), "sha256.json"
    if want is None and path is None:
        raise ModelError(
            f"the shipped weights have no checksum file {checksum_path(p).name} beside them"
        )
    if want is not None:
        got = sha256_file(p)
        if got != want:
            raise ModelError(
                f"checksum mismatch for {p}: SHA-256 is {got}, expected {want} "
                "(a corrupt or replaced file; re-export it with `lunanet train --export`)"
            )
        verified.append(source)
    blob = _torch_load_plain(p)
    if not isinstance(blob, dict) or blob.get("format") not in WEIGHTS_FORMATS:
        raise ModelError(
            f"{p} is not a LunaNet weights file (expected format "
            f"{' or '.join(map(repr, WEIGHTS_FORMATS))}; a training checkpoint must be "
            "exported first with `lunanet train --export CHECKPOINT`)"
        )
    if blob["format"] != _FORMAT_V1:
        stored = str(blob.get("content_sha256", ""))
        got = weights_content_sha256(blob)
        if got != stored:
            raise ModelError(
                f"checksum mismatch for {p}: its content hashes to {got[:16]}..., the digest "
                f"stored in the file is {stored[:16] or 'missing'}... (a corrupt or altered "
                "weights file; re-export it with `lunanet train --export CHECKPOINT`)"
            )
        verified.append("embedded")
    try:
        model = UNet(UNetConfig(**blob["unet_config"]))
        model.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, RuntimeError, ConfigError) as exc:
        raise ModelError(f"the weights in {p} do not fit the U-Net: {exc}") from exc
    if not verified:
        raise ModelError(
            f"cannot verify {p}: a {_FORMAT_V1} weights file carries no checksum of its own "
            f"and {checksum_path(p).name} is not beside it (put the .sha256.json it was "
            "exported with beside it, pass expected_sha256=, or re-export the checkpoint with "
            "`lunanet train --export`, which embeds the checksum)"
        )
    model.eval()
    info = {
        "path": str(p),
        "format": str(blob["format"]),
        "verified_by": verified,
        "postprocess": dict(blob.get("postprocess", {})),
        "meta": json.loads(blob.get("meta", "{}")),
        "n_parameters": count_parameters(model),
    }
    return model, info


_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (x86 ``avx512_bf16`` or ``amx_bf16``).

    Read from ``/proc/cpuinfo`` (Linux); False wherever that is not available. Without these
    instructions bfloat16 convolutions are emulated and slower than float32.
    """
    try:
        flags = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


class LunaNetDetector:
    """The LunaNet crater detector: U-Net rim probabilities, then ellipse post-processing.

    Parameters
    ----------
    weights : path, optional
        Weights file; default the shipped ``weights/lunanet_unet.pt`` (checksum verified).
    threshold : float, optional
        Rim-probability threshold; default the value stored with the weights (calibrated on
        validation frames when the export did so), else the paper's 0.9.
    postprocess : PostprocessConfig, optional
        All other post-processing parameters (its ``threshold`` is replaced by the one above
        when that is given or stored with the weights).
    threads : int or None
        Torch intra-op threads used while detecting (restored afterwards); None leaves
        torch's setting alone.
    tile_px : int
        Images up to ``tile_px`` on each side are run whole (the network is fully
        convolutional; the image is reflect-padded to a multiple of 8). Larger images are cut
        into ``tile_px`` tiles overlapping by ``overlap_px``, and each tile's probabilities are
        kept away from its seams, so memory stays bounded; the ellipse extraction then runs
        once on the stitched map. 256x256 is the native (training) size.
    overlap_px : int
        Overlap of neighbouring tiles, px.
    expected_sha256 : str, optional
        Required digest of ``weights``.
    scales : sequence of float, optional
        Image-pyramid levels (size of the resampled image over the input's, each in
        (0, 4]; default :data:`SINGLE_SCALE`; :data:`PYRAMID_SCALES` is the validated
        pyramid). The network and the post-processing run on
        each level (area averaging to shrink, bilinear to enlarge), the ellipses are mapped
        back to the input's pixels exactly (:func:`~lunanet.detect.postprocess.rescale_ellipses`)
        and a crater found at several levels is kept once
        (:func:`~lunanet.detect.postprocess.merge_scales`). The network was trained on
        128 px crops, so rims much larger than about 12 px radius are seen whole only on the
        shrunk levels. ``(1.0,)`` is plain single-scale inference, what the weights' noise
        model (``measured_noise.json``) was measured with. Levels smaller than
        :data:`MIN_LEVEL_PX` on a side are skipped.
    scale_max_radius_px : float
        Of a crater found at several levels, the finest level where its radius, in that
        level's pixels, is at most this is kept (see ``merge_scales``).
    flips : {1, 2, 4, 8}, optional
        Test-time flip averaging: the rim map is the mean of the network's maps of the image
        and of its flips, mapped back (2: left-right; 4: and up-down, and both; 8: and the
        four transposed), one network pass per flip; the ellipses are then extracted once.
        Default :data:`DEFAULT_FLIPS` (chosen on validation data with
        ``benchmarks/compare_weights.py --flips``; model card). Averaging damps responses that
        hold in one orientation of the frame only, which raises precision.
    dtype : {"auto", "float32", "bfloat16"}
        Arithmetic of the network. ``"auto"`` is bfloat16 on CPUs that compute it natively
        (:func:`cpu_has_bf16`), else float32. On the project's machine (AMD EPYC with
        avx512_bf16, 2 threads) bfloat16 halves the network's time per 256x256 frame (31 ms
        to 15 ms) for rim probabilities within 0.2 of float32, and the same detections:
        precision and recall equal to 0.005 on 100 training-region frames
        (``benchmarks/bench_postprocess.py`` and the detector tests).

    Notes
    -----
    Input: any 2-D ``uint8``, ``uint16`` or float-in-[0, 1] image of at least 16x16 px (see
    :func:`lunanet.detect.base.image_to_float`). The network standardises each image (or
    tile) to zero mean and unit variance, so 16-bit data of any range works alike. Output
    ellipses are in the input's pixel coordinates.
    """

    name = "lunanet"
    uses_sun = False
    uses_view = True
    #: With a view of an oblique frame (boresight ground more foreshortened than
    #: :data:`OBLIQUE_RATIO`), detect on the rectified view (:meth:`_detect_rectified`);
    #: False: on the frame itself with the view's foreshortening-aware ellipse limit.
    rectify_oblique = True
    #: The rectified canvas spans at most this many times the frame's size
    #: (:func:`lunanet.detect.rectify.rectification`).
    rectify_max_stretch = 1.5

    def __init__(
        self,
        weights: str | os.PathLike | None = None,
        *,
        threshold: float | None = None,
        postprocess: PostprocessConfig | None = None,
        threads: int | None = 2,
        tile_px: int = 1024,
        overlap_px: int = 64,
        expected_sha256: str | None = None,
        dtype: str = "auto",
        scales: Sequence[float] | None = None,
        scale_max_radius_px: float = 12.0,
        flips: int | None = None,
    ) -> None:
        self.model, self.info = load_weights(weights, expected_sha256=expected_sha256)
        # Hashed now, not when asked: the file may be overwritten while this detector lives.
        self._weights_sha256 = sha256_file(self.info["path"])
        base = postprocess or PostprocessConfig()
        stored = self.info["postprocess"].get("threshold")
        if threshold is None and postprocess is None and stored is not None:
            threshold = float(stored)
        if threshold is not None:
            base = PostprocessConfig(**{**base.to_dict(), "threshold": float(threshold)})
        self.postprocess = base
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ConfigError(f"threads must be a whole number >= 1 or None; got {threads}")
        m = self.model.config.multiple
        if int(tile_px) != tile_px or tile_px < 64 or tile_px % m:
            raise ConfigError(f"tile_px must be a multiple of {m} and >= 64; got {tile_px}")
        if int(overlap_px) != overlap_px or not 0 <= overlap_px < tile_px // 2:
            raise ConfigError(f"overlap_px must be in [0, tile_px / 2); got {overlap_px}")
        self.scales = _check_scales(SINGLE_SCALE if scales is None else scales)
        if not (np.isfinite(scale_max_radius_px) and scale_max_radius_px > 0):
            raise ConfigError(f"scale_max_radius_px must be a positive number of pixels; got "
                              f"{scale_max_radius_px}")
        self.scale_max_radius_px = float(scale_max_radius_px)
        flips = DEFAULT_FLIPS if flips is None else flips
        if flips not in FLIP_COUNTS or isinstance(flips, bool):
            raise ConfigError(f"flips must be one of {', '.join(map(str, FLIP_COUNTS))} (network "
                              f"passes per image); got {flips!r}")
        self.flips = int(flips)
        self.threads = threads
        self.tile_px = int(tile_px)
        self.overlap_px = int(overlap_px)
        #: Show a progress bar (tqdm, stderr) over the tiles of a tiled image (``lunanet detect``
        #: sets it for large images); off by default.
        self.progress = False
        # Inference only: fold batch norms into their convolutions and use the channels-last
        # layout (faster 3x3 convolutions on CPU); the output is unchanged up to rounding.
        self.model = fuse_batchnorm(self.model).to(memory_format=torch.channels_last)
        if dtype == "auto":
            dtype = "bfloat16" if cpu_has_bf16() else "float32"
        if dtype not in _DTYPES:
            raise ConfigError(f"dtype must be 'auto', 'float32' or 'bfloat16'; got {dtype!r}")
        self.dtype = dtype
        self.model = self.model.to(_DTYPES[dtype])

    @property
    def threshold(self) -> float:
        return self.postprocess.threshold

    @property
    def weights_path(self) -> Path:
        """The weights file this detector loaded."""
        return Path(self.info["path"])

    def fingerprint(self) -> str:
        """SHA-256 (hex) of the detector model: what its output depends on, except the
        arithmetic.

        Covers the SHA-256 of the weights file's bytes (network, stored threshold and
        post-processing), the effective post-processing settings (threshold included), the
        tiling and, for pyramid inference, the levels and their merge (``scales``,
        ``scale_max_radius_px``; left out for single-scale inference) and flip averaging
        (``flips``, left out when 1). Two detectors with the same fingerprint and the same
        :attr:`arithmetic` give the same detections; across arithmetics (bfloat16 on CPUs
        that compute it natively, float32 elsewhere) the probability maps differ in their
        last bits, so a rim at the threshold may come or go. The arithmetic is left out on
        purpose: a Monte Carlo run begun on one kind of CPU resumes on the other (each trial
        records the arithmetic that made it), instead of being refused as another model.
        """
        if getattr(self, "_fingerprint", None) is None:
            self._fingerprint = self._digest(None)
        return self._fingerprint

    @property
    def arithmetic(self) -> str:
        """The network's arithmetic, ``"float32"`` or ``"bfloat16"`` (see ``dtype``)."""
        return str(self.dtype)

    def legacy_fingerprints(self) -> tuple[str, ...]:
        """The fingerprints this model had when the arithmetic was part of them (one per
        arithmetic): a run folder written then is still this model's."""
        return tuple(self._digest(d) for d in _DTYPES)

    def _digest(self, dtype: str | None) -> str:
        payload = {
            "detector": self.name,
            "weights_sha256": self._weights_sha256,
            "postprocess": self.postprocess.to_dict(),
            "tile_px": self.tile_px,
            "overlap_px": self.overlap_px,
        }
        if dtype is not None:  # the older definition
            payload["dtype"] = dtype
        if self.scales != SINGLE_SCALE:
            payload["scales"] = list(self.scales)
            payload["scale_max_radius_px"] = self.scale_max_radius_px
        if self.flips != 1:
            payload["flips"] = self.flips
        text = json.dumps(payload, sort_keys=True, default=str).encode()
        return hashlib.sha256(text).hexdigest()

    def inputs_mtime(self) -> float:
        """Last modification time of the weights file (POSIX s): when its model last changed."""
        return self.weights_path.stat().st_mtime

    def __repr__(self) -> str:
        return (f"LunaNetDetector(weights={self.info['path']!r}, width="
                f"{self.model.config.width}, threshold={self.threshold}, dtype={self.dtype!r}, "
                f"scales={self.scales}, flips={self.flips})")

    def _run(self, img: np.ndarray) -> np.ndarray:
        from lunanet.detect.unet import pad_to_multiple

        padded, (h, w) = pad_to_multiple(img, self.model.config.multiple)
        x = torch.from_numpy(padded)[None, None].to(_DTYPES[self.dtype])
        total = None
        # One batch per orientation (the transposed flips change a non-square image's shape);
        # each output is flipped back before it is added.
        ks = range(self.flips)
        for kinds in ([k for k in ks if k < 4], [k for k in ks if k >= 4]):
            if not kinds:
                continue
            base = x.transpose(2, 3) if kinds[0] >= 4 else x
            batch = torch.cat([_flip_hw(base, k) for k in kinds])
            batch = batch.contiguous(memory_format=torch.channels_last)
            with torch.inference_mode():
                out = torch.sigmoid(self.model(batch).float())
            for i, k in enumerate(kinds):
                o = _flip_hw(out[i:i + 1], k)
                o = o.transpose(2, 3) if k >= 4 else o
                total = o if total is None else total + o
        p = (total / self.flips)[0, 0, :h, :w]
        return p.numpy().astype(np.float32, copy=True)

    def probability(self, image: np.ndarray) -> np.ndarray:
        """Rim probability map, float32 ``(H, W)`` in [0, 1], of a grayscale image.

        The image is first brought to the data's real range with isolated hot or dead pixels
        replaced (:func:`lunanet.detect.base.prepare_image`; clean frames are unchanged).
        """
        return self._probability(normalize_image(image))

    def _probability(self, img: np.ndarray) -> np.ndarray:
        """Rim probabilities of an already prepared float32 image (threads, tiling)."""
        prev = torch.get_num_threads()
        if self.threads is not None and prev != self.threads:
            torch.set_num_threads(self.threads)
        try:
            h, w = img.shape
            if h <= self.tile_px and w <= self.tile_px:
                return self._run(img)
            return self._tiled(img)
        finally:
            if self.threads is not None and prev != self.threads:
                torch.set_num_threads(prev)

    def _tiled(self, img: np.ndarray) -> np.ndarray:
        h, w = img.shape
        t, ov = self.tile_px, self.overlap_px
        stride = t - ov
        out = np.zeros((h, w), np.float32)

        def starts(n: int) -> list[int]:
            if n <= t:
                return [0]
            s = list(range(0, n - t, stride)) + [n - t]
            return sorted(set(s))

        corners: Any = [(y0, x0) for y0 in starts(h) for x0 in starts(w)]
        if self.progress:
            from tqdm.auto import tqdm

            corners = tqdm(corners, desc=f"lunanet {w}x{h} px", unit="tile", leave=False)
        for y0, x0 in corners:
            tile = img[y0:y0 + t, x0:x0 + t]
            p = self._run(tile)
            # Keep each tile's pixels from half the overlap inside its seams (all of it at
            # the image border), so every pixel comes from exactly one tile interior.
            ky0 = 0 if y0 == 0 else ov // 2
            kx0 = 0 if x0 == 0 else ov // 2
            ky1 = tile.shape[0] if y0 + t >= h else tile.shape[0] - ov // 2
            kx1 = tile.shape[1] if x0 + t >= w else tile.shape[1] - ov // 2
            out[y0 + ky0:y0 + ky1, x0 + kx0:x0 + kx1] = p[ky0:ky1, kx0:kx1]
        return out

    def detect(self, image: np.ndarray, *, sun_azimuth_image_rad: float | None = None,
               view: SurfaceView | None = None) -> list[Ellipse]:
        """Crater rims in a grayscale image, as ellipses in pixels (x right, y down).

        ``sun_azimuth_image_rad`` is accepted (the detector protocol) and ignored: the network
        finds rims under any sun. Raises :class:`~lunanet.errors.ImageError` for anything but
        a 2-D uint8, uint16 or float-in-[0, 1] image of at least 16x16 px. ``view``: the
        frame's known pose (:class:`lunanet.camera.SurfaceView` of the input's pixels), for
        the foreshortening-aware ellipse limit of an oblique frame
        (:func:`~lunanet.detect.postprocess.probability_to_ellipses`); None: the paper's rule.
        """
        if view is not None and self.rectify_oblique and _is_oblique(view, np.shape(image)):
            return self._detect_rectified(image, view)
        if self.scales == SINGLE_SCALE:
            return probability_to_ellipses(self.probability(image), self.postprocess, view=view)
        cfg = self.postprocess
        return merge_scales(self.detect_levels(image, view=view),
                            max_radius_px=self.scale_max_radius_px,
                            center_px=cfg.merge_center_px, center_frac=cfg.merge_center_frac,
                            radius_frac=cfg.merge_radius_frac)

    def _detect_rectified(self, image: np.ndarray, view: SurfaceView) -> list[Ellipse]:
        """An oblique frame's rims found on its rectified view (:mod:`lunanet.detect.rectify`)
        and mapped back to its pixels."""
        from lunanet.detect.rectify import rectification, rectify_image, unrectify_ellipses

        img = np.asarray(image)
        if img.ndim == 3 and img.shape[-1] == 1:
            img = img[..., 0]
        rect = rectification(view, img.shape[:2], max_stretch=self.rectify_max_stretch)
        warped, cover = rectify_image(img, rect)
        found = self.detect(warped)  # the rectified view is nadir-like: the image rule
        arr = np.array([e.as_array() for e in found]).reshape(-1, 5)
        back = unrectify_ellipses(arr, rect, cover)
        return [Ellipse.from_array(r) for r in back]

    def detect_levels(self, image: np.ndarray, *, view: SurfaceView | None = None
                      ) -> list[tuple[float, np.ndarray]]:
        """The detections of every pyramid level, before they are merged.

        Returns
        -------
        list of (float, numpy.ndarray)
            ``(scale, ellipses)`` per level run, in the order of :attr:`scales`; ellipses
            ``(N, 5)`` ``(x, y, a, b, theta)`` in the **input's** pixels (px, rad). Levels
            smaller than :data:`MIN_LEVEL_PX` on a side are left out.
        """
        img = normalize_image(image)
        h, w = img.shape
        if all(min(int(round(w * s)), int(round(h * s))) < MIN_LEVEL_PX for s in self.scales):
            check_level_sizes((h, w), self.scales)  # nothing would run: say so, not []
        out = []
        for s in self.scales:
            nw, nh = int(round(w * s)), int(round(h * s))
            if min(nw, nh) < MIN_LEVEL_PX:
                continue
            if (nw, nh) == (w, h):
                level, sx, sy = img, 1.0, 1.0
            else:
                interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
                level = cv2.resize(img, (nw, nh), interpolation=interp)
                sx, sy = nw / w, nh / h
            lv = None if view is None else view.scaled(sx, sy)
            found = probability_to_ellipses(self._probability(level), self.postprocess, view=lv)
            out.append((s, rescale_ellipses(found, sx, sy)))
        return out


OBLIQUE_RATIO = 0.95
"""Predicted axis ratio at the image centre below which a view counts as oblique."""


def _is_oblique(view: SurfaceView, shape: tuple[int, ...]) -> bool:
    h, w = int(shape[0]), int(shape[1])
    ratio = view.predicted_axis_ratio([[(w - 1) / 2.0, (h - 1) / 2.0]])[0]
    return bool(np.isfinite(ratio) and ratio < OBLIQUE_RATIO)


def _flip_hw(t: torch.Tensor, k: int) -> torch.Tensor:
    """Flip ``k`` of an (N, C, H, W) tensor: bit 0 left-right, bit 1 up-down (its own inverse)."""
    dims = [d for d, bit in ((3, 1), (2, 2)) if k & bit]
    return torch.flip(t, dims) if dims else t


def check_level_sizes(shape: tuple[int, ...], scales: Sequence[float]) -> None:
    """Refuse pyramid levels that would be under :data:`MIN_LEVEL_PX` on a side for an image
    of ``shape`` ``(H, W)`` (such a level is not run, and finds nothing).

    Raises
    ------
    ImageError
        Naming the level, its size and the smallest scale this image takes.
    """
    h, w = int(shape[0]), int(shape[1])
    side = max(min(h, w), 1)
    s_min = MIN_LEVEL_PX / side
    for s in scales:
        nw, nh = int(round(w * float(s))), int(round(h * float(s)))
        if min(nw, nh) < MIN_LEVEL_PX:
            hint = (f"the smallest scale for this image is {np.ceil(s_min * 1e3) / 1e3:g}"
                    if s_min <= 4.0 else "the image is too small for any level")
            raise ImageError(
                f"scale {float(s):g} makes a {nw}x{nh} px level of this {w}x{h} px image, under "
                f"the {MIN_LEVEL_PX} px the detector needs on a side (it would find nothing); "
                + hint)


def parse_scales(text: str) -> tuple[float, ...]:
    """Pyramid levels from text such as ``"1,0.5,0.25"`` (the ``--scales`` option).

    Returns the levels largest first; raises :class:`~lunanet.errors.ConfigError` for
    anything but comma-separated numbers in (0, 4] without repeats.
    """
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"scales must be comma-separated numbers such as 1,0.5,0.25; got "
                          f"{text!r}") from None
    return _check_scales(vals)


def _check_scales(scales: Sequence[float]) -> tuple[float, ...]:
    """Pyramid levels as a tuple, largest first; a ConfigError for anything else."""
    try:
        vals = [float(v) for v in scales]
    except (TypeError, ValueError):
        raise ConfigError(f"scales must be a sequence of numbers; got {scales!r}") from None
    if not vals:
        raise ConfigError("scales must hold at least one pyramid level (e.g. (1.0,))")
    if not all(np.isfinite(v) and 0 < v <= 4 for v in vals):
        raise ConfigError(f"scales must each be in (0, 4] (size of the level over the "
                          f"image's); got {tuple(vals)}")
    if len(set(vals)) != len(vals):
        raise ConfigError(f"scales must not repeat a level; got {tuple(vals)}")
    return tuple(sorted(vals, reverse=True))
