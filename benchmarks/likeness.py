"""Likeness of two grey images: intensity histograms and radially averaged power spectra.

Used to judge how close simulated frames are to real imagery (``benchmarks/bench_likeness.py``,
``docs/make_contact_sheet.py``). Both measures compare *standardised* images (zero mean, unit
variance), as the crater detectors see them, so a gain or offset between a radiometric render
and a normalised mosaic does not count; what counts is the shape of the brightness distribution
(shadows, highlights, skew) and how the contrast is spread over spatial scales.

* :func:`histogram_distance`: Wasserstein-1 (earth mover's) distance between the two empirical
  distributions of standardised intensity, in units of the standard deviation (exact, on all
  pixels; Villani 2009, *Optimal Transport*, ch. 6), and the Jensen-Shannon distance (base 2,
  in [0, 1]; the square root of the divergence, Endres and Schindelin 2003, IEEE Trans. Inf.
  Theory 49, 1858) of 64-bin histograms over -4..+4 standard deviations (values beyond go to
  the end bins).
* :func:`radial_power_spectrum` and :func:`spectrum_distance_db`: the standardised image times
  a 2-D Hann window (to stop the frame edges leaking power to all frequencies), its periodogram
  ``|FFT|^2 / sum(w^2)`` averaged over rings of width ``1 / N`` cycles/px, and the RMS over the
  common band of the two images' ring frequencies of the difference of the log spectra, in dB
  (``10 log10``). The lowest ring (``1 / N``) is left out: the window's own main lobe spans it.

Numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal.windows import hann
from scipy.spatial.distance import jensenshannon
from scipy.stats import wasserstein_distance

from lunanet.errors import ImageError

__all__ = [
    "HistogramDistance",
    "Likeness",
    "RadialSpectrum",
    "histogram_distance",
    "likeness",
    "radial_power_spectrum",
    "spectrum_distance_db",
    "standardise",
]

_MIN_SIDE_PX = 16
_JS_BINS = 64
_JS_RANGE_SIGMA = 4.0


def _as_image(image: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2 or min(a.shape) < _MIN_SIDE_PX:
        raise ImageError(
            f"{name} must be a 2-D grey image of at least {_MIN_SIDE_PX} x {_MIN_SIDE_PX} px; "
            f"got shape {a.shape}"
        )
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ImageError(f"{name} must hold real numbers; got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ImageError(f"{name} has NaN or infinite pixels; only finite values are accepted")
    return a


def standardise(image: np.ndarray) -> np.ndarray:
    """The image less its mean, over its standard deviation (float64).

    Parameters
    ----------
    image : numpy.ndarray, shape (H, W)
        Grey image, any real dtype (DN or radiance; units cancel).

    Raises
    ------
    ImageError
        Not 2-D, smaller than 16 x 16 px, not finite, or constant (no contrast to compare).
    """
    a = _as_image(image, "image")
    sd = float(a.std())
    if not sd > 1e-12 * max(1.0, float(np.abs(a).max())):
        raise ImageError("image is constant (zero variance): it has no contrast to compare")
    return (a - a.mean()) / sd


@dataclass(frozen=True)
class HistogramDistance:
    """Distance between two standardised intensity distributions.

    Attributes
    ----------
    wasserstein : float
        Earth mover's distance, standard deviations (0: same distribution).
    jensen_shannon : float
        Jensen-Shannon distance of the 64-bin histograms over -4..+4 sd, base 2, in [0, 1].
    """

    wasserstein: float
    jensen_shannon: float


def _histogram(z: np.ndarray) -> np.ndarray:
    edges = np.linspace(-_JS_RANGE_SIGMA, _JS_RANGE_SIGMA, _JS_BINS + 1)
    counts, _ = np.histogram(np.clip(z, edges[0], edges[-1]), bins=edges)
    return counts / counts.sum()


def histogram_distance(image: np.ndarray, reference: np.ndarray) -> HistogramDistance:
    """Wasserstein-1 and Jensen-Shannon distance of the standardised intensities.

    Parameters
    ----------
    image, reference : numpy.ndarray, shape (H, W) and (H', W')
        Grey images (sizes may differ: the distributions are compared, not the pixels).

    Raises
    ------
    ImageError
        As :func:`standardise`.
    """
    za = standardise(image).ravel()
    zb = standardise(reference).ravel()
    w1 = float(wasserstein_distance(za, zb))
    js = float(jensenshannon(_histogram(za), _histogram(zb), base=2.0))
    return HistogramDistance(w1, js)


@dataclass(frozen=True)
class RadialSpectrum:
    """Radially averaged power spectrum of a standardised, Hann-windowed image.

    Attributes
    ----------
    freq_cyc_px : numpy.ndarray, shape (K,)
        Ring centre frequencies, cycles/px: ``k / N`` for ``k = 1 .. N // 2``, ``N`` the
        shorter image side.
    power : numpy.ndarray, shape (K,)
        Mean periodogram in each ring, per unit variance (its sum over the 2-D frequency plane
        is about 1, the variance of a standardised image).
    """

    freq_cyc_px: np.ndarray
    power: np.ndarray


def radial_power_spectrum(image: np.ndarray) -> RadialSpectrum:
    """Radially averaged power spectrum (rings of ``1 / N`` cycles/px) of a grey image.

    Parameters
    ----------
    image : numpy.ndarray, shape (H, W)
        Grey image; it is standardised and multiplied by a separable Hann window first.

    Raises
    ------
    ImageError
        As :func:`standardise`.
    """
    z = standardise(image)
    h, w = z.shape
    win = np.outer(hann(h, sym=False), hann(w, sym=False))
    zw = (z - (z * win).sum() / win.sum()) * win  # windowed mean removed: no DC leakage
    pgram = np.abs(np.fft.fft2(zw)) ** 2 / (win**2).sum()
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    n = min(h, w)
    ring = np.rint(np.hypot(fy, fx) * n).astype(np.int64)
    k_max = n // 2
    sums = np.bincount(ring.ravel(), weights=pgram.ravel(), minlength=k_max + 1)[: k_max + 1]
    counts = np.bincount(ring.ravel(), minlength=k_max + 1)[: k_max + 1]
    k = np.arange(1, k_max + 1)
    return RadialSpectrum(k / n, sums[k] / counts[k])


def spectrum_distance_db(image: np.ndarray, reference: np.ndarray, *,
                         f_min_cyc_px: float = 0.0, f_max_cyc_px: float = 0.5) -> float:
    """RMS difference of the log radial power spectra over the common band, dB.

    Parameters
    ----------
    image, reference : numpy.ndarray, shape (H, W) and (H', W')
        Grey images at the same ground sample (the frequencies are per pixel).
    f_min_cyc_px, f_max_cyc_px : float
        Band compared, cycles/px, ``0 <= f_min < f_max <= 0.5`` (default: all rings from the
        second, ``2 / N``, to the Nyquist frequency).

    Returns
    -------
    float
        ``sqrt(mean_f (10 log10(P_image(f) / P_reference(f)))^2)`` over the rings of the
        coarser ring grid from its second ring (``2 / N``) in the band; the finer spectrum is
        interpolated (linearly in log power) onto those rings.

    Raises
    ------
    ImageError
        As :func:`standardise`, or a band outside [0, 0.5] or holding no ring.
    """
    if not (np.isfinite(f_min_cyc_px) and np.isfinite(f_max_cyc_px)
            and 0.0 <= f_min_cyc_px < f_max_cyc_px <= 0.5):
        raise ImageError(
            "the band must satisfy 0 <= f_min_cyc_px < f_max_cyc_px <= 0.5 cycles/px; got "
            f"{f_min_cyc_px}, {f_max_cyc_px}"
        )
    sa, sb = radial_power_spectrum(image), radial_power_spectrum(reference)
    coarse = sa if sa.freq_cyc_px[0] >= sb.freq_cyc_px[0] else sb
    f = coarse.freq_cyc_px[1:]
    f = f[(f >= f_min_cyc_px - 1e-12) & (f <= f_max_cyc_px + 1e-12)]
    if f.size == 0:
        raise ImageError(
            f"the band {f_min_cyc_px}..{f_max_cyc_px} cycles/px holds no ring of the spectrum "
            f"(rings from {coarse.freq_cyc_px[1]:.4f} in steps of {coarse.freq_cyc_px[0]:.4f})"
        )
    la = np.interp(f, sa.freq_cyc_px, np.log10(sa.power))
    lb = np.interp(f, sb.freq_cyc_px, np.log10(sb.power))
    return float(np.sqrt(np.mean((10.0 * (la - lb)) ** 2)))


@dataclass(frozen=True)
class Likeness:
    """How close an image is to a reference (0 everywhere: indistinguishable by these).

    Attributes
    ----------
    wasserstein : float
        Histogram earth mover's distance, sd (:func:`histogram_distance`).
    jensen_shannon : float
        Histogram Jensen-Shannon distance, base 2.
    spectrum_db : float
        RMS log-spectrum difference, dB (:func:`spectrum_distance_db`).
    """

    wasserstein: float
    jensen_shannon: float
    spectrum_db: float


def likeness(image: np.ndarray, reference: np.ndarray, *, f_max_cyc_px: float = 0.5) -> Likeness:
    """All the measures of this module for one image against a reference.

    Parameters
    ----------
    image, reference : numpy.ndarray, shape (H, W) and (H', W')
        Grey images at the same ground sample.
    f_max_cyc_px : float
        See :func:`spectrum_distance_db`.
    """
    hd = histogram_distance(image, reference)
    return Likeness(hd.wasserstein, hd.jensen_shannon,
                    spectrum_distance_db(image, reference, f_max_cyc_px=f_max_cyc_px))
