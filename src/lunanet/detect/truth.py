"""The truth pseudo-detector: a frame's true rims with a chosen noise model, no image needed.

It stands in for a detector where matching or navigation must be measured independently of
detector quality (``lunanet evaluate-matcher --detector truth``, ``lunanet navigate
--detector truth``). It is registered as ``"truth"`` in :mod:`lunanet.detect.registry` and,
being a *truth reader* (``reads_truth = True``), is run through
:func:`lunanet.detect.registry.run_detector` with the frame's true rim ellipses (the
renderer's, or :func:`lunanet.sim.truth.synthetic_truth`) instead of an image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lunanet.camera import Ellipse
from lunanet.errors import ConfigError

TRUTH_NOISE_PX = 0.75
"""The truth detector's default centre noise, px (1 sigma per axis): the one place it is
written; the matcher and identification evaluations and the CLI take it from here."""

__all__ = ["TruthDetector"]


class TruthDetector:
    """A stand-in detector that reads the frame's true rims (a truth reader).

    The true rims with mean radius at least ``min_radius_px`` and the centre in the image are
    returned with Gaussian centre noise ``noise_px`` (per axis) and semi-axis noise
    ``axis_noise_px``; a share ``drop_fraction`` of them is dropped, and false detections
    (uniform centres, log-uniform radii ``false_radius_px``, axis ratio 0.8-1) are injected so
    that they make up ``false_fraction`` of the output on average. The order is shuffled.

    Parameters
    ----------
    noise_px, axis_noise_px : float
        1-sigma centre noise per axis and semi-axis noise, px.
    drop_fraction : float
        Share of the true rims not returned, in [0, 1).
    false_fraction : float
        Expected share of false detections in the output, in [0, 1).
    min_radius_px : float
        Smallest true mean radius returned, px.
    false_radius_px : tuple of float
        Radius range of the false detections, px.
    seed : int
        Base seed; :meth:`detect_truth` mixes in the frame's own seed.
    """

    name = "truth"
    uses_sun = False
    reads_truth = True

    def __init__(self, *, noise_px: float = TRUTH_NOISE_PX, axis_noise_px: float = 0.5,
                 drop_fraction: float = 0.0, false_fraction: float = 0.2,
                 min_radius_px: float = 4.0, false_radius_px: tuple[float, float] = (4.0, 20.0),
                 seed: int = 0) -> None:
        for nm, v in (("noise_px", noise_px), ("axis_noise_px", axis_noise_px),
                      ("min_radius_px", min_radius_px)):
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"TruthDetector {nm} must be a finite number >= 0; got {v}")
        for nm, v in (("drop_fraction", drop_fraction), ("false_fraction", false_fraction)):
            if not (np.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(f"TruthDetector {nm} must be in [0, 1); got {v}")
        lo, hi = false_radius_px
        if not (0 < lo <= hi):
            raise ConfigError(f"false_radius_px must be 0 < lo <= hi; got {false_radius_px}")
        self.noise_px = float(noise_px)
        self.axis_noise_px = float(axis_noise_px)
        self.drop_fraction = float(drop_fraction)
        self.false_fraction = float(false_fraction)
        self.min_radius_px = float(min_radius_px)
        self.false_radius_px = (float(lo), float(hi))
        self.seed = int(seed)

    def detect(self, image: np.ndarray, *,
               sun_azimuth_image_rad: float | None = None) -> list[Ellipse]:
        """Refused: the truth detector reads a frame's true rims, not an image.

        Raises
        ------
        ConfigError
            Always (use :func:`lunanet.detect.registry.run_detector` with ``truth_ellipses``,
            or :meth:`detect_truth`).
        """
        raise ConfigError(
            "the truth detector reads a frame's true rims, not an image: run it with the "
            "frame's truth (lunanet.detect.run_detector(..., truth_ellipses=...)), or use a "
            "real detector (lunanet, trinary)"
        )

    def detect_truth(self, truth_ellipses: Any, *, seed: int = 0, width: int = 256,
                     height: int = 256) -> tuple[list[Ellipse], np.ndarray]:
        """Noisy true rims plus injected false detections (px), and each one's origin.

        Parameters
        ----------
        truth_ellipses : array_like, shape (M, 5)
            The frame's true rim ellipses ``(x, y, a, b, theta)``, px.
        seed : int
            The frame's seed (mixed with the detector's own).
        width, height : int
            Image size, px.

        Returns
        -------
        detections : list of Ellipse
        origin : numpy.ndarray of int
            The row of ``truth_ellipses`` each detection was made from, ``-1`` for injected
            false detections.
        """
        rng = np.random.default_rng([self.seed, int(seed), 11])
        t = np.asarray(truth_ellipses, dtype=float).reshape(-1, 5)
        rows = np.arange(len(t))
        if len(t):
            keep = np.sqrt(t[:, 2] * t[:, 3]) >= self.min_radius_px
            keep &= (t[:, 0] >= -0.5) & (t[:, 0] <= width - 0.5)
            keep &= (t[:, 1] >= -0.5) & (t[:, 1] <= height - 0.5)
            keep &= rng.uniform(size=len(t)) >= self.drop_fraction
            t = t[keep].copy()
            rows = rows[keep]
        n = len(t)
        t[:, :2] += rng.normal(0.0, self.noise_px, (n, 2))
        t[:, 2:4] += rng.normal(0.0, self.axis_noise_px, (n, 2))
        t[:, 2:4] = np.maximum(t[:, 2:4], 0.5)
        n_false = 0
        if self.false_fraction > 0:
            n_false = int(rng.poisson(max(n, 1) * self.false_fraction / (1 - self.false_fraction)))
        lo, hi = self.false_radius_px
        r = np.exp(rng.uniform(np.log(lo), np.log(hi), n_false))
        q = rng.uniform(0.8, 1.0, n_false)
        f = np.stack([
            rng.uniform(0, width - 1, n_false), rng.uniform(0, height - 1, n_false),
            r / np.sqrt(q), r * np.sqrt(q), rng.uniform(0, np.pi, n_false),
        ], axis=1)
        allr = np.concatenate([t, f]).reshape(-1, 5)
        a = np.maximum(allr[:, 2], allr[:, 3])
        b = np.minimum(allr[:, 2], allr[:, 3])
        allr[:, 2], allr[:, 3] = a, b
        allr[:, 4] = np.mod(allr[:, 4], np.pi)
        origin = np.concatenate([rows, np.full(n_false, -1)]).astype(int)
        perm = rng.permutation(len(allr))
        return [Ellipse.from_array(row) for row in allr[perm]], origin[perm]

    def detect_frame(self, frame: Any, *, seed: int = 0, width: int = 256,
                     height: int = 256) -> list[Ellipse]:
        """:meth:`detect_truth` of a frame with ``truth_ellipses`` (e.g.
        :class:`lunanet.sim.truth.MatchFrame`), the detections only."""
        return self.detect_truth(frame.truth_ellipses, seed=seed, width=width, height=height)[0]

    def detect_frame_with_origin(self, frame: Any, *, seed: int = 0, width: int = 256,
                                 height: int = 256) -> tuple[list[Ellipse], np.ndarray]:
        """:meth:`detect_truth` of a frame with ``truth_ellipses``, with the origins."""
        return self.detect_truth(frame.truth_ellipses, seed=seed, width=width, height=height)
