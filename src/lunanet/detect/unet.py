"""A U-Net that maps a lunar intensity image to a map of crater-rim probability.

The layout follows DeepMoon (Silburt et al. 2019), the network LunaNet builds on (Downes,
Steiner & How 2020): three down-sampling levels, two 3x3 convolutions per level, a bottleneck
of two 3x3 convolutions, up-sampling with skip connections (concatenation), dropout after each
merge, and a 1x1 convolution with a sigmoid at the end. DeepMoon uses 112-224-448 filters
(about 10 M parameters); here the width is a parameter, ``width`` filters at the first level
doubling at each level down (``width=16`` gives 16-32-64-128, about 0.47 M parameters).

The network is fully convolutional: any input whose height and width are multiples of 8
(``2**levels``) gives an output of the same size. :func:`pad_to_multiple` pads other sizes.

References
----------
Silburt, A. et al., "Lunar crater identification via deep learning", Icarus 317, 27-38, 2019.
Ronneberger, O., Fischer, P. & Brox, T., "U-Net: convolutional networks for biomedical image
segmentation", MICCAI 2015.
Downes, L. M., Steiner, T. J. & How, J. P., "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection", ACC 2020.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from lunanet.errors import ConfigError

__all__ = ["UNet", "UNetConfig", "count_parameters", "fuse_batchnorm", "pad_to_multiple"]

#: Floor of the standard deviation used to standardise an input (intensity in [0, 1]); keeps a
#: blank image from being amplified into noise.
_MIN_STD = 1e-3


@dataclass(frozen=True)
class UNetConfig:
    """Shape of a :class:`UNet`.

    Parameters
    ----------
    width : int
        Filters at the first level; level ``k`` has ``width * 2**k`` (DeepMoon: 112).
    levels : int
        Number of 2x down-sampling steps (DeepMoon: 3).
    dropout : float
        Dropout probability after each skip merge, in [0, 1) (DeepMoon: 0.15).
    standardize : bool
        Standardise each input image to zero mean and unit standard deviation inside the
        network (not in DeepMoon). A global brightness change then reaches the network only
        through noise, clipping and quantisation, which is what the brightness-robustness
        protocol (train at 1.0, test at 0.7 and 1.3) probes.
    batchnorm : bool
        Batch normalisation after each 3x3 convolution (not in DeepMoon; the usual remedy
        for slow starts of plain ReLU U-Nets, which matters for a one-hour CPU budget).
    """

    width: int = 16
    levels: int = 3
    dropout: float = 0.15
    standardize: bool = True
    batchnorm: bool = True

    def __post_init__(self) -> None:
        if int(self.width) != self.width or not 1 <= self.width <= 512:
            raise ConfigError(f"U-Net width must be a whole number in [1, 512]; got {self.width}")
        if int(self.levels) != self.levels or not 1 <= self.levels <= 6:
            raise ConfigError(f"U-Net levels must be a whole number in [1, 6]; got {self.levels}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"U-Net dropout must be in [0, 1); got {self.dropout}")

    @property
    def multiple(self) -> int:
        """Input height and width must be multiples of this (``2**levels``)."""
        return 2**self.levels

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _double_conv(c_in: int, c_out: int, batchnorm: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for c in (c_in, c_out):
        layers.append(nn.Conv2d(c, c_out, 3, padding=1, bias=not batchnorm))
        if batchnorm:
            layers.append(nn.BatchNorm2d(c_out))
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class UNet(nn.Module):
    """DeepMoon-style U-Net: ``(B, 1, H, W)`` intensity in [0, 1] -> rim logits ``(B, 1, H, W)``.

    ``forward`` returns logits (so the loss can use the numerically stable
    ``binary_cross_entropy_with_logits``); :meth:`predict_proba` applies the sigmoid.
    ``H`` and ``W`` must be multiples of ``2**levels``.
    """

    def __init__(self, config: UNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or UNetConfig()
        w, n = self.config.width, self.config.levels
        bn = self.config.batchnorm
        chans = [w * 2**k for k in range(n + 1)]
        self.down = nn.ModuleList()
        c_prev = 1
        for c in chans[:-1]:
            self.down.append(_double_conv(c_prev, c, bn))
            c_prev = c
        self.pool = nn.MaxPool2d(2)
        self.bottom = _double_conv(chans[-2], chans[-1], bn)
        self.up = nn.ModuleList()
        self.merge = nn.ModuleList()
        for k in range(n - 1, -1, -1):
            self.up.append(nn.ConvTranspose2d(chans[k + 1], chans[k], 2, stride=2))
            self.merge.append(_double_conv(2 * chans[k], chans[k], bn))
        self.drop = nn.Dropout2d(self.config.dropout)
        self.head = nn.Conv2d(chans[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = self.config.multiple
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[2] % m or x.shape[3] % m:
            raise ConfigError(
                f"U-Net input must be (B, 1, H, W) with H and W multiples of {m}; "
                f"got {tuple(x.shape)}"
            )
        if self.config.standardize:
            mean = x.mean(dim=(2, 3), keepdim=True)
            std = x.std(dim=(2, 3), keepdim=True).clamp_min(_MIN_STD)
            x = (x - mean) / std
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)
            x = self.pool(x)
        x = self.bottom(x)
        for up, merge, skip in zip(self.up, self.merge, reversed(skips), strict=True):
            x = torch.cat([up(x), skip], dim=1)
            x = merge(self.drop(x))
        return self.head(x)

    @torch.inference_mode()
    def predict_proba(self, image: np.ndarray) -> np.ndarray:
        """Rim probability map of one float image in [0, 1], shape ``(H, W)`` -> ``(H, W)``.

        The image is reflect-padded to a multiple of ``2**levels``, run whole (the network is
        fully convolutional), and the output cropped back. Runs in eval mode (no dropout).
        """
        was_training = self.training
        self.eval()
        try:
            padded, (h, w) = pad_to_multiple(np.asarray(image, dtype=np.float32),
                                             self.config.multiple)
            dev = next(self.parameters()).device
            t = torch.from_numpy(padded)[None, None].to(dev)
            p = torch.sigmoid(self(t))[0, 0, :h, :w]
            return p.float().cpu().numpy().astype(np.float32, copy=True)
        finally:
            self.train(was_training)


def fuse_batchnorm(model: UNet) -> UNet:
    """Fold every batch norm into the convolution before it, for inference (in place).

    In eval mode a batch norm is an affine map per channel, so ``BN(conv(x))`` is one
    convolution with rescaled weights and a new bias; folding removes a pass over every feature
    map. The model is put in eval mode; the output is unchanged up to float rounding. Do not
    train a fused model.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    model.eval()
    for seq in model.modules():
        if not isinstance(seq, nn.Sequential):
            continue
        for i in range(len(seq) - 1):
            if isinstance(seq[i], nn.Conv2d) and isinstance(seq[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(seq[i], seq[i + 1])
                seq[i + 1] = nn.Identity()
    return model


def pad_to_multiple(image: np.ndarray, multiple: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Reflect-pad a 2-D image at the bottom and right to multiples of ``multiple`` pixels.

    Returns the padded image and the original ``(height, width)``. Reflection (not zeros)
    keeps the border free of artificial edges that could look like rims.
    """
    h, w = image.shape
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph == 0 and pw == 0:
        return np.ascontiguousarray(image), (h, w)
    mode = "reflect" if (ph < h and pw < w) else "edge"
    return np.pad(image, ((0, ph), (0, pw)), mode=mode), (h, w)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
