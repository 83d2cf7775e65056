"""Detectors on realistic sensor data: 12-bit samples in 16-bit files, hot and dead pixels.

Issue 18, item 4: before the input normalisation at the detectors' boundary
(:func:`lunanet.detect.base.prepare_image`) the trinary detector found nothing in 12-bit data
stored in 16 bits, and 0.5 % salt and pepper blinded LunaNet. Clean 8-bit frames must come
out bit for bit as before.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import crater_image  # noqa: E402

from lunanet.detect.base import (  # noqa: E402
    OUTLIER_FRACTION,
    image_to_float,
    normalize_image,
    prepare_image,
)
from lunanet.detect.metrics import match_detections  # noqa: E402
from lunanet.detect.trinary import TrinaryEdgeDetector  # noqa: E402
from lunanet.errors import ImageError  # noqa: E402

CRATERS = [(60, 60, 20), (180, 70, 12), (70, 180, 8), (190, 190, 30), (128, 128, 5),
           (40, 120, 6), (120, 40, 10), (222, 120, 15)]
TRUTH = np.array([[x, y, r, r, 0.0] for x, y, r in CRATERS])
AZ = np.radians(37.0)
WAC_TILES = Path(__file__).resolve().parents[1] / "data" / "wac_val_tiles.npz"


def to_12bit(img8: np.ndarray) -> np.ndarray:
    """The same scene as a 12-bit sensor stores it in a 16-bit file."""
    return np.round(img8.astype(np.float64) * 4095 / 255).astype(np.uint16)


def salt_and_pepper(img: np.ndarray, fraction: float = 0.005, seed: int = 0,
                    high: int = 255) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = img.copy()
    idx = rng.choice(out.size, int(round(fraction * out.size)), replace=False)
    out.reshape(-1)[idx[: len(idx) // 2]] = high
    out.reshape(-1)[idx[len(idx) // 2:]] = 0
    return out


@pytest.fixture(scope="module")
def img8() -> np.ndarray:
    return crater_image(CRATERS, AZ, seed=3)


# --- prepare_image ----------------------------------------------------------------------------


def test_clean_8bit_images_are_bit_identical_to_the_plain_scaling(img8):
    prep = prepare_image(img8)
    assert prep.n_outliers == 0 and prep.bits == 8 and prep.full_scale == 255.0
    assert np.array_equal(prep.image, image_to_float(img8))
    assert prep.image.dtype == np.float32


def test_real_wac_tiles_are_untouched():
    with np.load(WAC_TILES) as z:
        for tile in z["images"]:
            prep = prepare_image(tile)
            assert prep.n_outliers == 0
            assert np.array_equal(prep.image, image_to_float(tile))


def test_full_range_16bit_is_unchanged(img8):
    img16 = img8.astype(np.uint16) * 257
    prep = prepare_image(img16)
    assert prep.bits == 16 and prep.n_outliers == 0
    assert np.array_equal(prep.image, image_to_float(img16))


@pytest.mark.parametrize(("bits", "scale"), [(8, 1), (10, 1023 / 255), (12, 4095 / 255),
                                              (14, 16383 / 255)])
def test_16bit_containers_are_scaled_by_the_bit_depth_they_use(img8, bits, scale):
    img = np.round(img8.astype(np.float64) * scale).astype(np.uint16)
    prep = prepare_image(img)
    assert prep.bits == bits and prep.full_scale == 2**bits - 1
    # the same [0, 1] picture as the 8-bit frame, to the rounding of the 8-bit data
    assert np.max(np.abs(prep.image - image_to_float(img8))) <= 0.5 / 255 + 1e-6
    assert image_to_float(img).max() < 0.26  # what the detectors were given before the fix


def test_a_dark_12bit_frame_stays_dark(img8):
    dark = to_12bit((img8 * 0.7).astype(np.uint8))
    assert prepare_image(dark).bits == 12  # its maximum is below 4095 but above 2047
    assert abs(prepare_image(dark).image.mean() - 0.7 * image_to_float(img8).mean()) < 0.01


def test_isolated_hot_and_dead_pixels_are_replaced(img8):
    noisy = salt_and_pepper(img8)
    prep = prepare_image(noisy)
    changed = noisy != img8
    assert prep.n_outliers >= 0.8 * changed.sum()  # most are caught (not the ones on the rails)
    # where pixels were replaced, the result is near the clean image; elsewhere unchanged
    assert np.array_equal(prep.image[~changed], image_to_float(img8)[~changed])
    err = np.abs(prep.image - image_to_float(img8))
    assert np.percentile(err[changed], 90) < 0.1


def test_hot_pixels_above_the_bit_depth_do_not_change_it(img8):
    img = to_12bit(img8)
    img[10, 10] = img[100, 50] = 65535  # flagged defects at the container's maximum
    prep = prepare_image(img)
    assert prep.bits == 12 and prep.n_outliers == 2 and prep.image.max() <= 1.0


def test_adjacent_pairs_of_defects_are_caught(img8):
    img = img8.copy()
    img[100, 100] = img[100, 101] = 255
    img[30, 200] = img[31, 200] = 0
    assert prepare_image(img).n_outliers >= 2  # the pair on a mid-grey background


def test_float_images_and_bad_input():
    f = np.full((32, 32), 0.5, np.float32)
    f[5, 5] = 1.0
    prep = prepare_image(f)
    assert prep.bits is None and prep.n_outliers == 1 and prep.image[5, 5] == 0.5
    assert np.array_equal(normalize_image(np.full((32, 32), 0.5)), np.full((32, 32), 0.5,
                                                                           np.float32))
    with pytest.raises(ImageError, match="2-D"):
        prepare_image(np.zeros((4, 32, 32), np.uint8))
    with pytest.raises(ImageError, match="outlier_fraction"):
        prepare_image(f, outlier_fraction=0.0)
    assert prepare_image(f, outlier_fraction=np.inf).n_outliers == 0
    assert 0 < OUTLIER_FRACTION < 1


# --- the detectors ----------------------------------------------------------------------------


def _found(dets) -> int:
    return match_detections(dets, TRUTH).true_positives


@pytest.fixture(scope="module")
def trinary() -> TrinaryEdgeDetector:
    return TrinaryEdgeDetector()


def test_trinary_finds_the_craters_in_12bit_data(trinary, img8):
    clean = _found(trinary.detect(img8, sun_azimuth_image_rad=AZ))
    assert clean >= 6
    assert _found(trinary.detect(to_12bit(img8), sun_azimuth_image_rad=AZ)) >= clean - 1
    # the sun estimated from the image too
    assert _found(trinary.detect(to_12bit(img8))) >= clean - 2


def test_trinary_with_hot_and_dead_pixels(trinary, img8):
    clean = _found(trinary.detect(img8, sun_azimuth_image_rad=AZ))
    noisy = salt_and_pepper(img8)
    assert _found(trinary.detect(noisy, sun_azimuth_image_rad=AZ)) >= clean - 1
    assert _found(trinary.detect(to_12bit(noisy), sun_azimuth_image_rad=AZ)) >= clean - 1


def test_trinary_clean_detections_are_unchanged(trinary, img8):
    import lunanet.detect.trinary as tri

    now = trinary.detect(img8, sun_azimuth_image_rad=AZ)
    saved = tri.normalize_image
    try:
        tri.normalize_image = image_to_float  # the plain scaling of before the fix
        before = trinary.detect(img8, sun_azimuth_image_rad=AZ)
    finally:
        tri.normalize_image = saved
    assert now == before


def test_lunanet_with_hot_and_dead_pixels_and_12bit(img8):
    pytest.importorskip("torch")
    from lunanet.detect.lunanet import LunaNetDetector

    det = LunaNetDetector(threads=1)
    clean = det.detect(img8)
    assert _found(clean) >= 6
    noisy = salt_and_pepper(img8, seed=1)
    assert _found(det.detect(noisy)) >= _found(clean) - 1
    assert _found(det.detect(to_12bit(noisy))) >= _found(clean) - 1
    assert _found(det.detect(to_12bit(img8))) >= _found(clean) - 1
