"""The navigator: the library API a GNC engineer puts on their own images.

``Navigator.step(image, accel, dt, attitude)`` runs one frame of the loop: propagate the
filter with the measured acceleration over ``dt``, detect crater rims in the image, identify
them against the catalog around the predicted pose (:func:`lunanet.match.match_craters`), and
fuse the identified craters in the EKF (:class:`lunanet.nav.ekf.CraterEKF`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from lunanet.camera import Camera, Ellipse, Pose, project_points
from lunanet.catalog import CraterCatalog
from lunanet.detect.base import Detector
from lunanet.errors import ConfigError, GeometryError, ImageError
from lunanet.match import Match, MatchConfig, MatchResult, match_craters
from lunanet.nav.ekf import (
    CraterEKF,
    CraterObservation,
    EKFConfig,
    UpdateReport,
    feature_prior_covariance,
)
from lunanet.nav.noise import CatalogErrorModel

__all__ = ["MAX_DT_S", "NavEstimate", "Navigator", "NavigatorConfig"]

MAX_DT_S = 60.0
"""Longest propagation step accepted by :meth:`Navigator.predict`, s. The filter holds the
measured acceleration constant over the step; in 60 s at 100 km the direction of gravity turns
by ~3 degrees (orbital period ~7,100 s) and the model's error grows quadratically beyond
(the scenario's ``dt_s`` has the same bound, :data:`lunanet.sim.scenario.MAX_DT_S`). Cover a
longer gap with several ``predict`` calls fed the accelerations measured along it."""


@dataclass(frozen=True)
class NavigatorConfig:
    """Filter and matcher settings of a :class:`Navigator`.

    ``init_position_sigma_m`` and ``init_velocity_sigma_m_s`` give the default initial
    covariance (per MCMF axis) when none is passed.

    ``catalog_error`` is the horizontal error of each catalog landmark
    (:class:`lunanet.nav.noise.CatalogErrorModel`, per source and growing with the radius):
    the filter's prior of a new crater (``feature_prior_covariance`` with that horizontal
    sigma and ``ekf.feature_sigma_vertical_m``) and the matcher's catalog term of the
    predicted-centre covariance (a constant model replaces ``match.catalog_sigma_m``).
    ``None``: one constant sigma, ``ekf.feature_sigma_horizontal_m`` in the filter and
    ``match.catalog_sigma_m`` in the matcher.
    """

    ekf: EKFConfig = field(default_factory=EKFConfig)
    match: MatchConfig = field(default_factory=MatchConfig)
    init_position_sigma_m: float = 1000.0
    init_velocity_sigma_m_s: float = 1.0
    catalog_error: CatalogErrorModel | None = None

    def __post_init__(self) -> None:
        if self.catalog_error is not None and not isinstance(self.catalog_error,
                                                             CatalogErrorModel):
            raise ConfigError(f"NavigatorConfig.catalog_error must be a CatalogErrorModel or "
                              f"None; got {type(self.catalog_error).__name__}")
        for name in ("init_position_sigma_m", "init_velocity_sigma_m_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"NavigatorConfig.{name} must be a positive number; got {v}")

    def initial_covariance(self) -> np.ndarray:
        """``[V, X]`` covariance (6x6) from the initial sigmas."""
        return np.diag([self.init_velocity_sigma_m_s**2] * 3 + [self.init_position_sigma_m**2] * 3)


@dataclass(frozen=True, eq=False)
class NavEstimate:
    """The navigator's output for one frame.

    Attributes
    ----------
    frame : int
        Index of the frame (0 for the first ``step``).
    t : float
        Time since the first frame, s.
    position, velocity : numpy.ndarray, shape (3,)
        Estimated camera position (m) and velocity (m/s) in MCMF, after the update.
    covariance : numpy.ndarray, shape (6, 6)
        Covariance of ``[velocity, position]``.
    detections : tuple of Ellipse
        The detector's rims in this frame.
    matches : tuple of Match
        Detections identified by the matcher.
    accepted_ids : tuple of int
        Catalog ids the filter fused (matches that passed its gate).
    report : UpdateReport or None
        The filter's update report (None when no crater was identified).
    timing_ms : dict
        Wall time of the ``detect``, ``match`` and ``update`` stages.
    """

    frame: int
    t: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    detections: tuple[Ellipse, ...]
    matches: tuple[Match, ...]
    accepted_ids: tuple[int, ...]
    report: UpdateReport | None
    match_result: MatchResult | None
    timing_ms: dict

    @property
    def position_sigma_m(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[3:6])

    @property
    def velocity_sigma_m_s(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[0:3])


class Navigator:
    """Crater-based terrain relative navigation, frame by frame.

    Parameters
    ----------
    camera : Camera
        The camera model of the images.
    catalog : CraterCatalog
        Known craters, the landmarks: their :attr:`~lunanet.catalog.CraterCatalog.positions_m`
        are the matcher's predicted rims and the filter's crater priors. Over real terrain
        give them their terrain heights (``catalog_on_dem(load_catalog(), dem)``, see
        :func:`lunanet.catalog.catalog.catalog_on_dem`); left on the 1737.4 km sphere
        (:func:`lunanet.catalog.load_catalog`) they bias the altitude by the mean terrain
        height under the track (measured: 2.97 km off after 40 frames over ground averaging
        -3.3 km, against 33 m with DEM heights).
    detector : Detector
        Anything with ``detect(image) -> list[Ellipse]`` (``lunanet.detect.get_detector``).
    config : NavigatorConfig, optional
    position, velocity : array_like, shape (3,)
        Initial estimate of the camera position (m) and velocity (m/s) in MCMF.
    covariance : array_like, shape (6, 6), optional
        Initial covariance of ``[velocity, position]``; default from ``config``.
    seed : int
        Seed of the matcher's RANSAC (mixed with the frame index).
    """

    def __init__(
        self,
        camera: Camera,
        catalog: CraterCatalog,
        detector: Detector | None,
        config: NavigatorConfig | None = None,
        *,
        position: np.ndarray,
        velocity: np.ndarray,
        covariance: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.camera = camera
        self.catalog = catalog
        self.detector = detector
        self.config = NavigatorConfig() if config is None else config
        p0 = self.config.initial_covariance() if covariance is None else covariance
        self.ekf = CraterEKF(velocity, position, p0, camera, self.config.ekf)
        self.seed = int(seed)
        self._frame = -1
        self._t = 0.0
        self._catalog_sigma: np.ndarray | None = None
        # A constant landmark error is the matcher's own constant (per-crater sigmas also widen
        # the matcher's RANSAC threshold crater by crater, which a constant does not need).
        model = self.config.catalog_error
        self._constant_error = model is not None and model.is_constant
        self._match_config = (
            replace(self.config.match, catalog_sigma_m=model.head2010.s0_m)
            if self._constant_error else self.config.match
        )

    @property
    def catalog_sigma_m(self) -> np.ndarray | None:
        """Horizontal 1-sigma (m) of every catalog crater under ``config.catalog_error``
        (row order of :attr:`catalog`), or ``None`` without a model; computed once."""
        model = self.config.catalog_error
        if model is None:
            return None
        if self._catalog_sigma is None:
            self._catalog_sigma = model.catalog_sigma_m(self.catalog)
        return self._catalog_sigma

    @property
    def frame(self) -> int:
        """Index of the last processed frame (-1 before the first ``step``)."""
        return self._frame

    def _check_image_shape(self, image: np.ndarray) -> None:
        """Refuse an image whose size is not the camera's: the rims would be matched against
        a projection of the wrong geometry (other dtype/content problems: the detector's)."""
        shape = np.shape(image)
        want = (int(self.camera.height), int(self.camera.width))
        if len(shape) >= 2 and tuple(shape[:2]) != want:
            raise ImageError(
                f"image is {shape[1]}x{shape[0]} px (width x height) but the camera is "
                f"{want[1]}x{want[0]}; pass images of the camera's size (or a Camera of "
                "the images' size)")

    def predict(self, accel_m_s2: np.ndarray, dt: float) -> None:
        """Propagate with the measured acceleration (MCMF, m/s^2) over ``dt`` seconds,
        ``0 <= dt <=`` :data:`MAX_DT_S`."""
        if not (np.isfinite(dt) and 0 <= dt <= MAX_DT_S):
            raise GeometryError(f"dt must be a finite number of seconds in [0, {MAX_DT_S:g}]; "
                                f"got {dt}")
        if dt > 0:
            self.ekf.predict(np.asarray(accel_m_s2, dtype=float), float(dt))
            self._t += float(dt)

    def step(
        self,
        image: np.ndarray | None,
        accel: np.ndarray,
        dt: float,
        attitude: np.ndarray,
        *,
        detections: Sequence[Ellipse] | None = None,
        detect_kwargs: dict | None = None,
    ) -> NavEstimate:
        """Process one frame.

        Parameters
        ----------
        image : numpy.ndarray or None
            Grayscale frame (uint8, uint16 or float in [0, 1]) of the camera's size
            (``camera.height`` x ``camera.width``; else :class:`ImageError`); may be None
            when ``detections`` is given.
        accel : array_like, shape (3,)
            Measured total acceleration (MCMF, m/s^2) over the interval since the previous
            frame (ignored for the first frame, or when ``dt`` is 0).
        dt : float
            Time since the previous frame, s, in ``[0, MAX_DT_S]``.
        attitude : array_like, shape (3, 3)
            Known MCMF -> camera rotation at this frame.
        detections : sequence of Ellipse, optional
            Rims found elsewhere; skips the detector.
        detect_kwargs : dict, optional
            Extra keyword arguments for the detector (e.g. ``sun_azimuth_image_rad``).
        """
        timing: dict[str, float] = {}
        if self._frame >= 0:
            self.predict(accel, dt)
        self._frame += 1
        t0 = time.perf_counter()
        if detections is None:
            if self.detector is None or image is None:
                raise ConfigError("step needs an image and a detector, or detections")
            self._check_image_shape(image)
            detections = self.detector.detect(image, **(detect_kwargs or {}))
        dets = tuple(detections)
        t1 = time.perf_counter()
        pose = Pose(self.ekf.position, attitude)
        result: MatchResult | None = None
        matches: tuple[Match, ...] = ()
        sigma_h = self.catalog_sigma_m
        if dets:
            result = match_craters(
                dets,
                self.catalog,
                self.camera,
                pose,
                position_sigma_m=self.ekf.position_covariance,
                config=self._match_config,
                seed=self.seed * 1_000_003 + self._frame,
                catalog_sigma_m=None if self._constant_error else sigma_h,
            )
            matches = tuple(result.matches)
        t2 = time.perf_counter()
        report = None
        accepted: tuple[int, ...] = ()
        if matches:
            # The filter measures the image of the crater's centre point, but a detector
            # returns the centre of the rim ellipse, which perspective moves away from it
            # (by up to ~0.5 px for the largest craters here, the same way in every frame).
            # Remove that offset, predicted at the estimated pose from the catalog rim: left
            # in, it biased the filter (mean NEES 12.5 instead of 6.9 over 6 runs with exact
            # synthetic detections).
            rows = [m.catalog_index for m in matches]
            centers = self.catalog.positions_m[rows]
            center_px, _ = project_points(self.camera, pose, centers)
            sv = self.config.ekf.feature_sigma_vertical_m
            obs = []
            for j, (m, c_px, c_m) in enumerate(zip(matches, center_px, centers, strict=True)):
                shift = np.array([m.expected.x, m.expected.y]) - c_px
                if not np.all(np.isfinite(shift)):
                    shift = np.zeros(2)
                xy = np.array([m.detection.x, m.detection.y]) - shift
                cov = None
                if sigma_h is not None and not self.ekf.has_feature(int(m.catalog_id)):
                    cov = feature_prior_covariance(c_m, sigma_h[rows[j]], sv)
                obs.append(CraterObservation(int(m.catalog_id), xy, c_m, cov))
            report = self.ekf.update(pose.R, obs)
            accepted = tuple(int(i) for i in report.accepted_ids)
        t3 = time.perf_counter()
        timing.update(detect=(t1 - t0) * 1e3, match=(t2 - t1) * 1e3, update=(t3 - t2) * 1e3)
        return NavEstimate(
            frame=self._frame,
            t=self._t,
            position=self.ekf.position.copy(),
            velocity=self.ekf.velocity.copy(),
            covariance=self.ekf.covariance.copy(),
            detections=dets,
            matches=matches,
            accepted_ids=accepted,
            report=report,
            match_result=result,
            timing_ms=timing,
        )
