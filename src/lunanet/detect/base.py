"""The detector protocol shared by every detector of the registry, and image validation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from lunanet.errors import ImageError

if TYPE_CHECKING:  # pragma: no cover - annotations only: importing detect stays light
    from lunanet.camera import Ellipse

__all__ = ["BIT_DEPTHS", "OUTLIER_FRACTION", "RAIL_OUTLIER_FRACTION", "Detector",
           "ImageNormalization", "image_to_float", "normalize_image", "prepare_image"]


@runtime_checkable
class Detector(Protocol):
    """Anything that finds crater rims in a grayscale image.

    ``detect`` takes a 2-D ``uint8`` or ``uint16`` (or float in [0, 1]) array and returns the
    rims as ellipses in pixel coordinates (x right, y down, pixel centres at integers). It
    accepts the keyword ``sun_azimuth_image_rad`` (direction towards the sun in the image, rad
    from +x towards +y; ``None``: unknown): detectors whose result depends on it say so with
    the class attribute ``uses_sun = True`` (the trinary baseline), the others accept and
    ignore it (LunaNet). Callers run detectors through
    :func:`lunanet.detect.registry.run_detector`, which gives the sun only where
    ``uses_sun`` is set and hands *truth readers* (``reads_truth = True``, e.g.
    :class:`lunanet.detect.truth.TruthDetector`) the frame's true rims instead of the image.
    """

    name: str

    def detect(self, image: np.ndarray, *,
               sun_azimuth_image_rad: float | None = None) -> list[Ellipse]: ...


def image_to_float(image: np.ndarray) -> np.ndarray:
    """Validate a grayscale image and scale it to float32 in [0, 1].

    Accepted: 2-D arrays of dtype uint8 (divided by 255), uint16 (divided by 65535), or
    float32/float64 already in [0, 1]; at least 16x16 pixels; a trailing singleton channel is
    squeezed. Anything else raises :class:`~lunanet.errors.ImageError` saying what was wrong.
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array; got {type(image).__name__}")
    img = image
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise ImageError(
            f"image must be 2-D grayscale (H, W); got shape {image.shape}"
            + (" (a colour image: convert it to grayscale first)" if image.ndim == 3 else "")
        )
    if img.shape[0] < 16 or img.shape[1] < 16:
        raise ImageError(f"image must be at least 16x16 pixels; got {img.shape[1]}x{img.shape[0]}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if img.dtype in (np.float32, np.float64):
        if not np.all(np.isfinite(img)):
            raise ImageError("image contains NaN or infinite values")
        if img.min() < 0.0 or img.max() > 1.0:
            raise ImageError(
                f"a float image must lie in [0, 1]; got [{img.min():.3g}, {img.max():.3g}]"
            )
        return img.astype(np.float32)
    raise ImageError(
        f"image dtype {img.dtype} is not accepted: use uint8, uint16, or float in [0, 1]"
    )


# --- input normalisation at the detectors' boundary ------------------------------------------

#: Bit depths of the sensors whose data come in 16-bit containers (most science cameras store
#: 10, 12 or 14-bit samples in a 16-bit PNG or TIFF).
BIT_DEPTHS = (8, 10, 12, 14, 16)
#: A pixel is an isolated outlier (hot or dead pixel, cosmic-ray hit) when it lies more than
#: this fraction of the full scale above the second-largest, or below the second-smallest, of
#: its 8 neighbours (so a pair of adjacent defects is caught too). On clean images the largest
#: such step measured is 66 DN of 255 on 40 synthetic-world frames, 53 DN on 20 real-world
#: frames (brightness 0.7-1.3, training-region places) and 75 DN (0.29) on the three WAC
#: validation tiles of ``tests/data``; 0.4 (102 DN) leaves all of them unchanged, bit for bit.
OUTLIER_FRACTION = 0.4
#: The same step for pixels stuck at 0 (dead pixels, as sensors make them): a smaller step
#: suffices, since a lit scene has no isolated black pixel. (Not for pixels at the full scale:
#: saturated single pixels and pairs are natural on bright crater walls, with steps up to 59 DN
#: of 255 measured at brightness 1.3; hot pixels are caught by :data:`OUTLIER_FRACTION`.)
#: On 150 synthetic-world and 45 real-world clean frames (brightness 0.7, 1.0, 1.3) no pixel
#: at 0 is flagged with 0.2 (51 DN).
RAIL_OUTLIER_FRACTION = 0.2


@dataclass(frozen=True)
class ImageNormalization:
    """What :func:`prepare_image` did to an image.

    Attributes
    ----------
    image : numpy.ndarray of float32, shape (H, W)
        The detector's input, in [0, 1] of the data's full scale.
    full_scale : float
        The value that became 1.0, in the input's units (255 for uint8; ``2**bits - 1`` for
        uint16, ``bits`` from :data:`BIT_DEPTHS`; 1.0 for float input).
    bits : int or None
        The bit depth found for integer input (None for float input).
    n_outliers : int
        Isolated extreme pixels replaced by the median of their 3x3 neighbourhood.
    """

    image: np.ndarray
    full_scale: float
    bits: int | None
    n_outliers: int


def _squeezed(image: np.ndarray) -> np.ndarray:
    return image[:, :, 0] if image.ndim == 3 and image.shape[2] == 1 else image


def prepare_image(image: np.ndarray, *, outlier_fraction: float = OUTLIER_FRACTION
                  ) -> ImageNormalization:
    """Validate a grayscale image and bring it to what both detectors expect (see below).

    1. **Real range.** uint16 data are divided by the full scale of the sensor bit depth they
       actually use (the smallest of :data:`BIT_DEPTHS` that holds the image's maximum after
       step 2), not by 65535: 12-bit data in a 16-bit PNG (values up to 4095) become the same
       [0, 1] image as the 8-bit frame of the same scene, and full-range 16-bit data are
       divided by 65535 exactly as before. Brightness is kept (no contrast stretch), so a dark
       scene stays dark. uint8 is divided by 255; float input in [0, 1] is kept.
    2. **Isolated outliers.** Pixels more than ``outlier_fraction`` of the full scale above the
       second-largest, or below the second-smallest, of their 8 neighbours (hot, dead or
       cosmic-ray pixels: no crater rim of >= 3 px radius makes such a spike), or below by
       more than :data:`RAIL_OUTLIER_FRACTION` when the pixel is 0 (a dead pixel), are
       replaced by the median of their 3x3 neighbourhood. Nothing else is touched: a clean
       frame comes out exactly as :func:`image_to_float` makes it.

    Parameters
    ----------
    image : numpy.ndarray
        2-D uint8, uint16, or float32/float64 in [0, 1], at least 16x16 px (the rules of
        :func:`image_to_float`, whose :class:`~lunanet.errors.ImageError` it raises).
    outlier_fraction : float
        Step that makes an isolated outlier, as a fraction of the full scale (> 0; ``inf``:
        no outlier replacement).

    Returns
    -------
    ImageNormalization
    """
    import cv2

    if not outlier_fraction > 0:
        raise ImageError(f"outlier_fraction must be > 0; got {outlier_fraction}")
    plain = image_to_float(image)  # validates; the answer for clean uint8 / 16-bit input
    raw = _squeezed(image)
    if raw.dtype == np.float64:
        raw = raw.astype(np.float32)
    med = cv2.medianBlur(np.ascontiguousarray(raw), 3)
    if raw.dtype == np.uint8:
        full, bits = 255.0, 8
    elif raw.dtype == np.uint16:
        top = int(med.max())  # the median ignores isolated hot pixels
        bits = next(b for b in BIT_DEPTHS if top <= (1 << b) - 1)
        full = float((1 << bits) - 1)
    else:
        full, bits = 1.0, None
    fixed, n = raw, 0
    if np.isfinite(outlier_fraction):
        thr = outlier_fraction * full
        rail = min(thr, RAIL_OUTLIER_FRACTION * full)
        work = raw.astype(np.float32)
        ys, xs = np.nonzero(np.abs(work - med.astype(np.float32)) > rail)
        if len(ys):
            pad = np.pad(work, 1, mode="reflect")  # mirror without the edge pixel
            nb = np.stack([pad[ys + 1 + dy, xs + 1 + dx] for dy in (-1, 0, 1)
                           for dx in (-1, 0, 1) if dy or dx], axis=1)
            nb.sort(axis=1)
            v = work[ys, xs]
            up, down = v - nb[:, 6], nb[:, 1] - v
            iso = (up > thr) | (down > thr)
            iso |= (v <= 0) & (down > rail)
            n = int(iso.sum())
            if n:
                fixed = raw.copy()
                fixed[ys[iso], xs[iso]] = med[ys[iso], xs[iso]]
    if n == 0 and (raw.dtype != np.uint16 or bits == 16):
        out = plain
    elif raw.dtype == np.uint8:
        out = fixed.astype(np.float32) / 255.0
    elif bits is None:
        out = fixed.astype(np.float32)
    else:
        out = fixed.astype(np.float32) / np.float32(full)
        if out.max() > 1.0:  # clustered values above the bit depth (saturated blocks)
            np.minimum(out, 1.0, out=out)
    return ImageNormalization(out, full, bits, n)


def normalize_image(image: np.ndarray) -> np.ndarray:
    """The detectors' input: :func:`prepare_image` ``(image).image`` (float32 in [0, 1])."""
    return prepare_image(image).image
