"""Likeness measures (render.likeness): histogram and radial power-spectrum distances.

Known truths on images drawn here: a gain and offset change nothing, white noise has a flat
unit spectrum, a sinusoid puts its power in its own ring, blurring changes the high band only.
"""

import numpy as np
import pytest
from benchmarks.likeness import (
    HistogramDistance,
    Likeness,
    histogram_distance,
    likeness,
    radial_power_spectrum,
    spectrum_distance_db,
    standardise,
)
from scipy.ndimage import gaussian_filter

from lunanet.errors import ImageError


def _noise(shape=(64, 64), seed=0):
    return np.random.default_rng(seed).normal(size=shape)


def test_standardise_zero_mean_unit_variance_any_dtype():
    img = (np.arange(64 * 64).reshape(64, 64) % 251).astype(np.uint8)
    z = standardise(img)
    assert z.dtype == np.float64
    assert abs(z.mean()) < 1e-12 and abs(z.std() - 1.0) < 1e-12


@pytest.mark.parametrize(
    "bad",
    [np.zeros((32, 32)), np.ones(32 * 32), np.ones((8, 64)), np.full((32, 32), np.nan),
     np.zeros((32, 32), dtype=complex)],
)
def test_standardise_refuses_bad_images(bad):
    with pytest.raises(ImageError):
        standardise(bad)


def test_histogram_distance_ignores_gain_and_offset_and_is_symmetric():
    a = _noise()
    same = histogram_distance(a, 3.0 * a + 40.0)
    assert isinstance(same, HistogramDistance)
    assert same.wasserstein < 1e-12 and same.jensen_shannon < 1e-12
    b = np.random.default_rng(1).uniform(size=(48, 80))  # sizes may differ
    ab, ba = histogram_distance(a, b), histogram_distance(b, a)
    assert ab.wasserstein == pytest.approx(ba.wasserstein)
    assert ab.jensen_shannon == pytest.approx(ba.jensen_shannon)


def test_histogram_distance_known_shapes():
    rng = np.random.default_rng(2)
    gauss = rng.normal(size=(256, 256))
    other = rng.normal(size=(256, 256))
    skewed = rng.exponential(size=(256, 256))  # skewness 2, as a sunlit-slope tail
    same = histogram_distance(gauss, other)
    diff = histogram_distance(gauss, skewed)
    assert same.wasserstein < 0.02 and same.jensen_shannon < 0.05
    # W1 between N(0, 1) and Exp(1) - 1 is int |Phi(x) - (1 - exp(-(x + 1)))| dx = 0.3144 sd.
    assert diff.wasserstein == pytest.approx(0.3144, abs=0.01) and diff.jensen_shannon > 0.1


def test_white_noise_has_a_flat_unit_spectrum():
    sp = radial_power_spectrum(_noise((128, 128), seed=3))
    assert sp.freq_cyc_px[0] == pytest.approx(1 / 128)
    assert sp.freq_cyc_px[-1] == pytest.approx(0.5)
    assert sp.freq_cyc_px.shape == sp.power.shape == (64,)
    assert np.mean(sp.power[1:]) == pytest.approx(1.0, rel=0.1)
    assert np.all(sp.power[8:] > 0.5) and np.all(sp.power[8:] < 2.0)


def test_sinusoid_puts_its_power_in_its_ring():
    n, k0 = 128, 20
    y, x = np.mgrid[0:n, 0:n]
    img = np.cos(2 * np.pi * (k0 * x + 0.3 * y) / n) + 0.01 * _noise((n, n), seed=4)
    sp = radial_power_spectrum(img)
    assert int(np.argmax(sp.power)) + 1 == k0


def test_spectrum_distance_zero_for_same_and_high_band_for_blur():
    # A red spectrum (most variance at low frequency, as terrain images) plus a little white
    # noise: blurring by 1 px removes the high band and leaves the variance, so the low band
    # of the standardised spectra stays put.
    w = _noise((128, 128), seed=5)
    a = gaussian_filter(w, 3.0) + 0.02 * _noise((128, 128), seed=6)
    assert spectrum_distance_db(a, 2.0 * a - 7.0) == pytest.approx(0.0, abs=1e-9)
    blurred = gaussian_filter(a, 1.0)
    low = spectrum_distance_db(blurred, a, f_max_cyc_px=0.05)
    high = spectrum_distance_db(blurred, a, f_min_cyc_px=0.25)
    assert low < 0.5 and high > 10.0  # a 1 px Gaussian costs >= 10.7 dB above 0.25 cycles/px
    assert spectrum_distance_db(blurred, a) == pytest.approx(spectrum_distance_db(a, blurred))


def test_spectrum_distance_different_sizes_use_the_coarser_rings():
    a, b = _noise((128, 128), seed=6), _noise((64, 96), seed=7)
    d = spectrum_distance_db(a, b)
    assert 0.0 < d < 3.0  # two white noises: same flat spectrum up to estimation noise


@pytest.mark.parametrize("band", [(0.0, 0.0), (0.3, 0.2), (-0.1, 0.5), (0.0, 0.6), (0.49, 0.495)])
def test_spectrum_distance_refuses_bad_bands(band):
    a = _noise((64, 64))
    with pytest.raises(ImageError):
        spectrum_distance_db(a, a, f_min_cyc_px=band[0], f_max_cyc_px=band[1])


def test_likeness_bundles_the_measures():
    a, b = _noise((64, 64), seed=8), np.random.default_rng(9).exponential(size=(64, 64))
    lk = likeness(a, b)
    hd = histogram_distance(a, b)
    assert isinstance(lk, Likeness)
    assert lk.wasserstein == hd.wasserstein and lk.jensen_shannon == hd.jensen_shannon
    assert lk.spectrum_db == spectrum_distance_db(a, b)
