"""The navigator: the library API a GNC engineer puts on their own images.

``Navigator.step(image, accel, dt, attitude)`` runs one frame of the loop: propagate the
filter with the measured acceleration over ``dt``, detect crater rims in the image, identify
them against the catalog around the predicted pose (:func:`lunanet.match.match_craters`), and
fuse the identified craters in the EKF (:class:`lunanet.nav.ekf.CraterEKF`).

Recovery (``NavigatorConfig.recovery``, :class:`RecoveryParams`; off by default):

* **Lost start** (``position=None``): no state at all. Each frame the detections go to a
  lost-in-space identifier (``identifier=``, default :func:`lunanet.identify.identify_craters`)
  with a coarse altitude (``step(..., altitude_m=)``); every accepted identification is a
  position fix. The velocity (unless given) is the weighted least-squares fit of a constant
  velocity to the fixes, less the displacement the measured accelerations explain, once
  ``acquire_min_fixes`` fixes span ``acquire_baseline_frames`` frames; fixes inconsistent with
  the fit (chi-square, 3 dof, 0.999) are dropped. Then the EKF starts from that state and
  covariance and the loop runs as usual. Where frames show too few catalog craters for an
  identification (fewer than 4 agreeing), the multi-frame mode (``acquire_multi_frame``, on
  by default) keeps each frame's 3-crater pose hypotheses and acquires when one ballistic
  track through them names 4 distinct catalog craters with no ambiguity
  (:func:`lunanet.identify.confirm_track`; event ``acquired``, reason ``"confirmed over
  several frames"``).
* **Divergence detection**: the sum of the filter's accepted NIS over the last
  ``nis_window_frames`` frames with an update is tested against the chi-square bound of its
  degrees of freedom at false-alarm probability ``nis_false_alarm``; and the matches collapse
  when ``collapse_frames`` frames in a row have no accepted crater although the frame has at
  least ``min_detections`` detections and ``min_predicted_craters`` catalog craters are
  predicted in view.
* **Re-acquisition**: on divergence the navigator identifies each frame with the identifier
  (altitude from the estimate) until it succeeds, then resets the filter: position and its
  covariance from the identification (plus ``min_position_sigma_m`` squared per axis),
  velocity kept with its sigma inflated by ``reset_velocity_sigma_factor`` (at least
  ``reset_min_velocity_sigma_m_s``), crater states dropped; that frame's craters are not
  fused again. When the first identification is refused (too few craters in view, say) the
  covariance is inflated instead (``fallback_position_sigma_m``) and the navigator tracks with
  that wide prior while it keeps trying (with ``fallback_position_sigma_m = 0`` it coasts).
  After ``max_reacquire_frames`` frames without an identification it stops trying.

An IMU reasonableness check (``imu_gate_false_alarm``) replaces a measured acceleration far
from the gravity model at the estimate by the model (event ``imu_outlier``).

Every event (``divergence``, ``reset``, ``acquired``, ``fix``, ``refused``,
``reacquire_abandoned``, ``missed_frame``, ``imu_outlier``) is a :class:`NavEvent` in the frame's
:attr:`NavEstimate.events` and in :attr:`Navigator.events`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.special import chdtri  # inverse chi-square survival function

from lunanet import moon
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
    propagation_matrices,
)
from lunanet.nav.noise import CatalogErrorModel

__all__ = ["MAX_DT_S", "NavEstimate", "NavEvent", "Navigator", "NavigatorConfig",
           "RecoveryParams"]

MAX_DT_S = 60.0
"""Longest propagation step accepted by :meth:`Navigator.predict`, s. The filter holds the
measured acceleration constant over the step; in 60 s at 100 km the direction of gravity turns
by ~3 degrees (orbital period ~7,100 s) and the model's error grows quadratically beyond
(the scenario's ``dt_s`` has the same bound, :data:`lunanet.sim.scenario.MAX_DT_S`). Cover a
longer gap with several ``predict`` calls fed the accelerations measured along it."""


@dataclass(frozen=True)
class RecoveryParams:
    """Divergence detection, re-acquisition and lost-start settings (module docstring).

    Attributes
    ----------
    detect_divergence : bool
        Test for divergence and re-acquire (False: only a lost start's acquisition).
    nis_window_frames : int
        Frames with an update whose accepted NIS is summed.
    nis_false_alarm : float
        Probability that the window sum of a consistent filter exceeds the bound.
    collapse_frames : int
        Frames in a row with no accepted crater that make a collapse.
    min_predicted_craters, min_detections : int
        A frame counts towards a collapse only with at least these many catalog craters
        predicted in view and detections (a blank frame is no evidence of divergence).
    reset_velocity_sigma_factor : float
        Velocity sigma multiplier at a reset (>= 1).
    reset_min_velocity_sigma_m_s : float
        Least velocity sigma per axis after a reset, m/s.
    min_position_sigma_m : float
        Added (squared, per axis) to an identification's position covariance, m.
    acquire_baseline_frames : int
        Frames the fixes of a lost start must span before the velocity is fitted.
    acquire_min_fixes : int
        Fixes needed for a lost start's velocity fit (>= 2; 3 lets a wrong fix show).
    max_reacquire_frames : int
        Frames of failed identification before re-acquisition gives up.
    reacquire_confirm_fixes : int
        Identifications that must agree before a re-acquisition resets the filter (1: reset
        on the first one). A single-frame identification is wrong on about 0.4 % of frames
        that show no catalog crater (``benchmarks/bench_faults.py --catalog-shift-deg``); a
        wrong one that agrees with the next, after the filter's own motion between them, is
        far rarer. Until then the frame counts as refused (covariance inflated once).
    reacquire_gate_m : float
        Agreement of two identifications: their positions, each less the filter's position at
        its frame, differ by at most this (m) plus 3 sigma of both covariances and of the
        velocity uncertainty over the time between them.
    holdoff_frames : int
        Frames after a start or reset before divergence is tested again.
    imu_gate_false_alarm : float
        IMU reasonableness check (while tracking with divergence detection on): a measured
        acceleration whose difference from the gravity model at the estimate
        (:func:`lunanet.orbit.acceleration_mcmf`, two-body + J2 + the frame's terms) exceeds
        the chi-square (3 dof) bound of ``ekf.accel_sigma_m_s2`` at this false-alarm
        probability is an outlier: the step propagates with the model instead (event
        ``imu_outlier``). 0: off. Assumes coasting flight (no thrust), as in the scenario.
    acquire_multi_frame : bool
        A lost start also confirms tentative identifications over several frames
        (:func:`lunanet.identify.confirm_track`): every frame's verified pose hypotheses with
        at least 3 agreeing craters (the identifier's ``Identification.hypotheses``; an
        identifier that returns none leaves the single-frame rule alone) are kept for
        ``acquire_window_frames`` frames, and the navigator acquires when one ballistic track
        through them names at least ``acquire_min_distinct`` distinct catalog craters (the
        single-frame standard) with ``acquire_min_fixes`` consistent fixes spanning
        ``acquire_baseline_frames`` frames (:class:`lunanet.identify.SequenceConfig` for the
        other tests). False: acquisition only from single-frame identifications.
    acquire_window_frames : int
        Frames of hypotheses the multi-frame confirmation looks at.
    acquire_min_distinct : int
        Distinct catalog craters the confirmed track must name (>= 3).
    fallback_position_sigma_m : float
        When re-acquisition's first identification is refused: the position covariance is
        grown by this sigma squared per axis (m), the velocity's inflated as at a reset, the
        crater states dropped, and the navigator tracks with that wide prior (the matcher
        identifies craters from a prior good to a few km) while it keeps trying to identify.
        0: coast instead.
    """

    detect_divergence: bool = True
    nis_window_frames: int = 5
    nis_false_alarm: float = 1e-4
    collapse_frames: int = 3
    min_predicted_craters: int = 3
    min_detections: int = 3
    reset_velocity_sigma_factor: float = 3.0
    reset_min_velocity_sigma_m_s: float = 1.0
    min_position_sigma_m: float = 50.0
    acquire_baseline_frames: int = 6
    acquire_min_fixes: int = 3
    max_reacquire_frames: int = 20
    holdoff_frames: int = 3
    imu_gate_false_alarm: float = 1e-6
    fallback_position_sigma_m: float = 2000.0
    acquire_multi_frame: bool = True
    acquire_window_frames: int = 12
    acquire_min_distinct: int = 4
    reacquire_confirm_fixes: int = 2
    reacquire_gate_m: float = 1000.0

    def __post_init__(self) -> None:
        ints = {"nis_window_frames": 1, "collapse_frames": 1, "min_predicted_craters": 1,
                "min_detections": 1, "acquire_baseline_frames": 1, "acquire_min_fixes": 2,
                "max_reacquire_frames": 1, "holdoff_frames": 0, "acquire_window_frames": 2,
                "acquire_min_distinct": 3, "reacquire_confirm_fixes": 1}
        for name, lo in ints.items():
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= lo):
                raise ConfigError(f"RecoveryParams.{name} must be an integer >= {lo}; got {v!r}")
        if not (np.isfinite(self.imu_gate_false_alarm) and 0 <= self.imu_gate_false_alarm < 0.5):
            raise ConfigError("RecoveryParams.imu_gate_false_alarm must be in [0, 0.5) (0: "
                              f"off); got {self.imu_gate_false_alarm!r}")
        if not (np.isfinite(self.nis_false_alarm) and 0 < self.nis_false_alarm < 0.5):
            raise ConfigError("RecoveryParams.nis_false_alarm must be in (0, 0.5); got "
                              f"{self.nis_false_alarm!r}")
        if not (np.isfinite(self.fallback_position_sigma_m)
                and self.fallback_position_sigma_m >= 0):
            raise ConfigError("RecoveryParams.fallback_position_sigma_m must be a finite number "
                              f">= 0 (0: coast); got {self.fallback_position_sigma_m!r}")
        for name, lo in (("reset_velocity_sigma_factor", 1.0),
                         ("reset_min_velocity_sigma_m_s", 0.0), ("min_position_sigma_m", 0.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= lo and v > 0):
                raise ConfigError(f"RecoveryParams.{name} must be a finite number >= {lo} "
                                  f"and > 0; got {v!r}")


@dataclass(frozen=True)
class NavEvent:
    """One navigator event: at ``frame``, ``kind`` (``"divergence"``, ``"reset"``,
    ``"acquired"``, ``"fix"``, ``"refused"``, ``"reacquire_abandoned"``, ``"missed_frame"``,
    ``"imu_outlier"``) for ``reason``, with JSON-able ``detail``."""

    frame: int
    kind: str
    reason: str = ""
    detail: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """``{"frame", "kind", "reason", **detail}`` (JSON-able)."""
        return {"frame": int(self.frame), "kind": self.kind, "reason": self.reason,
                **self.detail}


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

    ``recovery`` (:class:`RecoveryParams`) turns on divergence detection and re-acquisition;
    ``None``: off (a lost start then uses the defaults of :class:`RecoveryParams` for its
    acquisition, without divergence detection).
    """

    ekf: EKFConfig = field(default_factory=EKFConfig)
    match: MatchConfig = field(default_factory=MatchConfig)
    init_position_sigma_m: float = 1000.0
    init_velocity_sigma_m_s: float = 1.0
    catalog_error: CatalogErrorModel | None = None
    recovery: RecoveryParams | None = None

    def __post_init__(self) -> None:
        if self.recovery is not None and not isinstance(self.recovery, RecoveryParams):
            raise ConfigError(f"NavigatorConfig.recovery must be a RecoveryParams or None; got "
                              f"{type(self.recovery).__name__}")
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
        Wall time of the ``detect``, ``match`` and ``update`` stages (and ``identify``).
    mode : str
        ``"tracking"``, ``"lost"`` (no state yet: position, velocity and covariance are NaN)
        or ``"reacquiring"`` (coasting after a divergence), after this frame.
    events : tuple of NavEvent
        What happened at this frame (divergence, reset, acquisition, ...).
    attitude_bias_rad, attitude_bias_sigma_rad : numpy.ndarray, shape (3,), or None
        The filter's attitude-bias estimate and its 1-sigma (rad, camera axes;
        :attr:`lunanet.nav.ekf.CraterEKF.attitude_bias`); None without bias states.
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
    mode: str = "tracking"
    events: tuple[NavEvent, ...] = ()
    attitude_bias_rad: np.ndarray | None = None
    attitude_bias_sigma_rad: np.ndarray | None = None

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
        Initial estimate of the camera position (m) and velocity (m/s) in MCMF. ``position``
        None: a lost start (module docstring); ``velocity`` may then be None too (fitted from
        the identification fixes), else it is used with ``config.init_velocity_sigma_m_s``.
    covariance : array_like, shape (6, 6), optional
        Initial covariance of ``[velocity, position]``; default from ``config``.
    seed : int
        Seed of the matcher's RANSAC (mixed with the frame index).
    identifier : callable, optional
        Lost-in-space identification, called as ``identifier(detections, camera, *,
        altitude_m=, attitude=)`` and returning an object with ``refused``, ``reason``,
        ``position_m`` (3,) MCMF m, ``position_cov_m2`` (3, 3) m^2 and optionally
        ``confidence`` and ``n_verified`` (:class:`lunanet.identify.Identification`).
        Default: :func:`lunanet.identify.identify_craters` on ``catalog`` (imported when
        first needed). Used by a lost start and by re-acquisition only.
    """

    def __init__(
        self,
        camera: Camera,
        catalog: CraterCatalog,
        detector: Detector | None,
        config: NavigatorConfig | None = None,
        *,
        position: np.ndarray | None,
        velocity: np.ndarray | None,
        covariance: np.ndarray | None = None,
        seed: int = 0,
        identifier: Callable[..., Any] | None = None,
    ) -> None:
        self.camera = camera
        self.catalog = catalog
        self.detector = detector
        self.config = NavigatorConfig() if config is None else config
        self.ekf: CraterEKF | None = None
        if position is None:
            self._mode = "lost"
            self._given_velocity = None if velocity is None else np.array(velocity, float)
            if self._given_velocity is not None and self._given_velocity.shape != (3,):
                raise GeometryError(f"velocity must have shape (3,); got "
                                    f"{self._given_velocity.shape}")
        else:
            if velocity is None:
                raise ConfigError("velocity is needed with a position (None only for a lost "
                                  "start, position=None)")
            self._mode = "tracking"
            p0 = self.config.initial_covariance() if covariance is None else covariance
            self.ekf = CraterEKF(velocity, position, p0, camera, self.config.ekf)
        self.seed = int(seed)
        self._identifier = identifier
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
        # recovery state
        self._rp = self.config.recovery if self.config.recovery is not None else RecoveryParams()
        self._detect = self.config.recovery is not None and self._rp.detect_divergence
        self._nis_window: deque[tuple[float, int]] = deque(maxlen=self._rp.nis_window_frames)
        self._collapse = 0
        self._holdoff = self._rp.holdoff_frames
        self._reacquire_tries = 0
        self._inflated = False  # re-acquisition fell back to an inflated covariance
        self._unconfirmed: tuple[np.ndarray, np.ndarray, float, int] | None = None
        self._fixes: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._tentative: list[Any] = []  # SequenceFix of a lost start (multi-frame mode)
        self._dr = np.zeros(6)  # accel-only [V, X] since the first fix (lost start)
        self._dr_cov = np.zeros((6, 6))
        self._last_ident: Any = None
        self.events: list[NavEvent] = []
        self._pending: list[NavEvent] = []  # logged by predict, returned with the next frame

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

    @property
    def mode(self) -> str:
        """``"tracking"``, ``"lost"`` or ``"reacquiring"``."""
        return self._mode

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
        ``0 <= dt <=`` :data:`MAX_DT_S` (lost: the dead reckoning since the first fix)."""
        if not (np.isfinite(dt) and 0 <= dt <= MAX_DT_S):
            raise GeometryError(f"dt must be a finite number of seconds in [0, {MAX_DT_S:g}]; "
                                f"got {dt}")
        if dt > 0:
            u = np.asarray(accel_m_s2, dtype=float)
            if self.ekf is not None:
                if self._detect and self._rp.imu_gate_false_alarm > 0 and self._mode == \
                        "tracking" and u.shape == (3,) and np.all(np.isfinite(u)):
                    u = self._gate_imu(u)
                self.ekf.predict(u, float(dt))
            elif self._fixes or self._tentative:
                f, q = propagation_matrices(float(dt), self.config.ekf.accel_sigma_m_s2)
                v = self._dr[:3].copy()
                self._dr[3:] += v * dt + 0.5 * dt * dt * u
                self._dr[:3] += u * dt
                self._dr_cov = f @ self._dr_cov @ f.T + q
            self._t += float(dt)

    def _gate_imu(self, u: np.ndarray) -> np.ndarray:
        """The IMU reasonableness check (:class:`RecoveryParams` ``imu_gate_false_alarm``)."""
        from lunanet.orbit import acceleration_mcmf

        model = acceleration_mcmf(self.ekf.position, self.ekf.velocity)
        sigma = self.config.ekf.accel_sigma_m_s2
        d2 = float(np.sum((u - model) ** 2)) / sigma**2
        if d2 <= float(chdtri(3, self._rp.imu_gate_false_alarm)):
            return u
        ev = NavEvent(self._frame + 1, "imu_outlier", "far from the gravity model",
                      {"residual_m_s2": float(np.sqrt(d2) * sigma)})
        self.events.append(ev)
        self._pending.append(ev)
        return model

    def coast(self, accel: np.ndarray, dt: float) -> NavEstimate:
        """A frame that never arrived: propagate only (``accel``, ``dt`` as in :meth:`step`).

        Counts as a frame (the index advances) but is no evidence for or against divergence.
        """
        if self._frame >= 0:
            self.predict(accel, dt)
        self._frame += 1
        ev = self._log("missed_frame", "no frame")
        return self._estimate((), (), (), None, None, {}, (ev,))

    def _log(self, kind: str, reason: str = "", **detail: Any) -> NavEvent:
        ev = NavEvent(self._frame, kind, reason, detail)
        self.events.append(ev)
        return ev

    def _estimate(self, dets, matches, accepted, report, result, timing, events) -> NavEstimate:
        if self._pending:
            events = (*self._pending, *events)
            self._pending = []
        if self.ekf is None:
            nan3 = np.full(3, np.nan)
            pos, vel, cov = nan3, nan3.copy(), np.full((6, 6), np.nan)
        else:
            pos = self.ekf.position.copy()
            vel = self.ekf.velocity.copy()
            cov = self.ekf.covariance.copy()
        bias = bias_sig = None
        if self.ekf is not None and self.config.ekf.attitude_bias_sigma_rad > 0:
            bias = self.ekf.attitude_bias
            bias_sig = np.sqrt(np.diag(self.ekf.attitude_bias_covariance))
        return NavEstimate(frame=self._frame, t=self._t, position=pos, velocity=vel,
                           covariance=cov, detections=tuple(dets), matches=tuple(matches),
                           accepted_ids=tuple(accepted), report=report, match_result=result,
                           timing_ms=timing, mode=self._mode, events=tuple(events),
                           attitude_bias_rad=bias, attitude_bias_sigma_rad=bias_sig)

    def step(
        self,
        image: np.ndarray | None,
        accel: np.ndarray,
        dt: float,
        attitude: np.ndarray,
        *,
        detections: Sequence[Ellipse] | None = None,
        detect_kwargs: dict | None = None,
        altitude_m: float | None = None,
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
        altitude_m : float, optional
            Coarse altitude above the 1737.4 km sphere (m), e.g. an altimeter's: what a lost
            start identifies with (no estimate yet). Ignored otherwise (re-acquisition takes
            the estimate's altitude).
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
        timing["detect"] = (t1 - t0) * 1e3
        if self._mode == "lost":
            events = self._acquire(dets, attitude, altitude_m, timing)
            return self._estimate(dets, (), (), None, None, timing, events)
        events: tuple[NavEvent, ...] = ()
        if self._mode == "reacquiring":
            events, track = self._reacquire(dets, attitude, timing)
            if not track:
                # reset from an identification (its craters are not fused again), or coasting
                return self._estimate(dets, (), (), None, None, timing, events)
            # identification refused, covariance inflated: track with the wide prior
        # the told attitude corrected by the filter's bias estimate (the told one itself when
        # the attitude is exact)
        pose = Pose(self.ekf.position, self.ekf.corrected_attitude(attitude))
        result: MatchResult | None = None
        matches: tuple[Match, ...] = ()
        sigma_h = self.catalog_sigma_m
        if dets:
            result = match_craters(
                dets,
                self.catalog,
                self.camera,
                pose,
                position_sigma_m=self._prediction_covariance(),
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
        timing.update(match=(t2 - t1) * 1e3, update=(t3 - t2) * 1e3)
        if self._detect and self._mode == "tracking" and not events:
            events = self._check_divergence(dets, result, report, accepted)
            if events:
                events = events + self._reacquire(dets, attitude, timing)[0]
        return self._estimate(dets, matches, accepted, report, result, timing, events)

    def _prediction_covariance(self) -> np.ndarray:
        """The camera position covariance the matcher predicts with (m^2, MCMF): the filter's,
        plus, when the attitude is uncertain, the ground shift of that uncertainty: a tilt
        ``d`` moves the ground seen at altitude ``h`` by ``h d`` horizontally, so
        ``h^2 (sigma_n^2 + tr(P_bb) / 3) (I - u u^T)`` is added (``u`` the local vertical)."""
        pc = self.ekf.position_covariance
        e = self.config.ekf
        if e.attitude_noise_sigma_rad == 0 and e.attitude_bias_sigma_rad == 0:
            return pc
        p = self.ekf.position
        h = max(float(np.linalg.norm(p)) - moon.RADIUS_M, 0.0)
        var = e.attitude_noise_sigma_rad ** 2 + np.trace(self.ekf.attitude_bias_covariance) / 3
        u = p / np.linalg.norm(p)
        return pc + h * h * var * (np.eye(3) - np.outer(u, u))

    # ------------------------------------------------------------------ recovery

    def _identify(self, dets: tuple[Ellipse, ...], attitude: np.ndarray, altitude_m: float,
                  timing: dict) -> tuple[Any, str]:
        """Run the identifier; ``((p, c, identification), "")`` or ``(None, why refused)``
        (the last identification result, refused or not: :attr:`_last_ident`)."""
        t0 = time.perf_counter()
        try:
            if self._identifier is None:
                from lunanet.identify import (
                    IdentifyConfig,
                    identify_craters,  # lazy: heavy index
                )

                keep = 3 if (self._mode == "lost" and self._rp.acquire_multi_frame) else 0
                ident = identify_craters(list(dets), self.camera, altitude_m=float(altitude_m),
                                         attitude=np.asarray(attitude, float),
                                         catalog=self.catalog,
                                         config=IdentifyConfig(keep_hypotheses_min_verified=keep))
            else:
                ident = self._identifier(list(dets), self.camera, altitude_m=float(altitude_m),
                                         attitude=np.asarray(attitude, float))
        finally:
            timing["identify"] = (time.perf_counter() - t0) * 1e3
        self._last_ident = ident
        if getattr(ident, "refused", True):
            return None, str(getattr(ident, "reason", "refused")) or "refused"
        p = getattr(ident, "position_m", None)
        c = getattr(ident, "position_cov_m2", None)
        if p is None or c is None:
            return None, "no position"
        p, c = np.asarray(p, float).reshape(-1), np.asarray(c, float)
        if p.shape != (3,) or c.shape != (3, 3) or not (np.all(np.isfinite(p))
                                                         and np.all(np.isfinite(c))):
            return None, "bad position or covariance"
        if np.linalg.norm(p) <= moon.RADIUS_M:
            return None, "position inside the Moon"
        c = 0.5 * (c + c.T) + self._rp.min_position_sigma_m ** 2 * np.eye(3)
        if np.min(np.linalg.eigvalsh(c)) <= 0:
            return None, "covariance not positive definite"
        return (p, c, ident), ""

    @staticmethod
    def _ident_detail(ident: Any) -> dict:
        d = {}
        for name in ("confidence", "n_verified", "elapsed_ms"):
            v = getattr(ident, name, None)
            if v is not None:
                d[name] = float(v) if name != "n_verified" else int(v)
        return d

    def _acquire(self, dets, attitude, altitude_m, timing) -> tuple[NavEvent, ...]:
        """One frame of a lost start: identify, collect the fix, start the EKF when ready."""
        if len(dets) == 0:
            return ()
        if altitude_m is None or not np.isfinite(altitude_m) or altitude_m <= 0:
            raise ConfigError("a lost start needs a coarse altitude: step(..., altitude_m=A) "
                              f"with A > 0 m above the 1737.4 km sphere; got {altitude_m!r}")
        self._last_ident = None
        got, why = self._identify(dets, attitude, altitude_m, timing)
        if got is None:
            ev = self._log("refused", why)
            confirmed = self._confirm_tentative()
            return (ev,) if confirmed is None else (ev, *confirmed)
        p, c, ident = got
        if not self._fixes and not self._tentative:
            self._dr[:] = 0.0
            self._dr_cov[:] = 0.0
        self._fixes.append((self._frame, self._t, p, c, self._dr.copy()))
        events = [self._log("fix", "identified", position_m=p.tolist(),
                            position_sigma_m=np.sqrt(np.diag(c)).tolist(),
                            **self._ident_detail(ident))]
        if self._given_velocity is not None:
            pv = np.zeros((6, 6))
            pv[:3, :3] = np.eye(3) * self.config.init_velocity_sigma_m_s ** 2
            pv[3:, 3:] = c
            self._start(self._given_velocity, p, pv)
            events.append(self._log("acquired", "identified, velocity given", fixes=1))
            return tuple(events)
        state = self._fit_velocity()
        if state is not None:
            v, x, cov, used = state
            self._start(v, x, cov)
            events.append(self._log("acquired", "identified, velocity fitted", fixes=used,
                                    velocity_sigma_m_s=np.sqrt(np.diag(cov)[:3]).tolist()))
            return tuple(events)
        confirmed = self._confirm_tentative()
        return tuple(events) if confirmed is None else (*events, *confirmed)

    def _confirm_tentative(self) -> tuple[NavEvent, ...] | None:
        """Multi-frame mode of a lost start (:class:`RecoveryParams` ``acquire_multi_frame``):
        keep this frame's pose hypotheses and acquire when :func:`lunanet.identify.
        confirm_track` confirms a track through them; the events, or None."""
        rp = self._rp
        hyps = tuple(getattr(self._last_ident, "hypotheses", ()) or ())
        if not rp.acquire_multi_frame or not hyps:
            return None
        from lunanet.identify import SequenceConfig, SequenceFix, confirm_track

        if not self._fixes and not self._tentative:
            self._dr[:] = 0.0
            self._dr_cov[:] = 0.0
        for h in hyps:
            self._tentative.append(SequenceFix(self._frame, self._t, self._dr[3:].copy(), h))
        first = self._frame - rp.acquire_window_frames + 1
        self._tentative = [f for f in self._tentative if f.frame >= first]
        conf = confirm_track(self._tentative, SequenceConfig(
            min_distinct=rp.acquire_min_distinct, min_fixes=rp.acquire_min_fixes,
            min_span_frames=rp.acquire_baseline_frames, window_frames=rp.acquire_window_frames,
            min_position_sigma_m=rp.min_position_sigma_m))
        if not conf.accepted:
            return None
        # The track's fixes replace the single-frame ones (dead reckoning from the same origin).
        fixes = []
        for f in conf.fixes:
            h = f.hypothesis
            c = 0.5 * (h.position_cov_m2 + h.position_cov_m2.T) + \
                rp.min_position_sigma_m ** 2 * np.eye(3)
            dr = np.zeros(6)
            dr[3:] = f.offset_m
            fixes.append((f.frame, f.t_s, np.asarray(h.position_m, float), c, dr))
        saved = self._fixes
        self._fixes = fixes
        state = self._fit_velocity()
        if state is None:
            self._fixes = saved
            return None
        v, x, cov, used = state
        self._start(v, x, cov)
        return (self._log("acquired", "confirmed over several frames", fixes=used,
                          velocity_sigma_m_s=np.sqrt(np.diag(cov)[:3]).tolist(),
                          **{k: v for k, v in conf.as_dict().items()
                             if k not in ("accepted", "reason")}),)

    def _fit_velocity(self):
        """Weighted least squares of ``p_i - D_i = p0 + v0 tau_i`` over the fixes; the state
        ``[V, X]`` now with its covariance, or None while the fixes are too few or too close."""
        rp = self._rp
        fixes = list(self._fixes)
        gate = float(chdtri(3, 0.001))
        while len(fixes) >= rp.acquire_min_fixes:
            if fixes[-1][0] - fixes[0][0] < rp.acquire_baseline_frames:
                return None
            t_ref = fixes[0][1]
            n_mat = np.zeros((6, 6))
            rhs = np.zeros(6)
            rows = []
            for _k, t, p, c, dr in fixes:
                a = np.hstack([np.eye(3), (t - t_ref) * np.eye(3)])
                w = np.linalg.inv(c)
                z = p - dr[3:]
                n_mat += a.T @ w @ a
                rhs += a.T @ w @ z
                rows.append((a, w, z))
            try:
                theta_cov = np.linalg.inv(n_mat)
            except np.linalg.LinAlgError:
                return None
            theta = theta_cov @ rhs
            m = [float((z - a @ theta) @ w @ (z - a @ theta)) for a, w, z in rows]
            worst = int(np.argmax(m))
            if m[worst] > gate:
                del fixes[worst]
                continue
            tau = self._t - t_ref
            j = np.zeros((6, 6))  # [V, X] now from [p0, v0]
            j[:3, 3:] = np.eye(3)
            j[3:, :3] = np.eye(3)
            j[3:, 3:] = tau * np.eye(3)
            v = theta[3:] + self._dr[:3]
            x = theta[:3] + theta[3:] * tau + self._dr[3:]
            cov = j @ theta_cov @ j.T + self._dr_cov
            self._fixes = fixes
            return v, x, 0.5 * (cov + cov.T), len(fixes)
        self._fixes = fixes
        return None

    def _start(self, velocity: np.ndarray, position: np.ndarray, cov: np.ndarray) -> None:
        self.ekf = CraterEKF(velocity, position, cov, self.camera, self.config.ekf)
        self._mode = "tracking"
        self._inflated = False
        self._fixes = []
        self._tentative = []
        self._nis_window.clear()
        self._collapse = 0
        self._holdoff = self._rp.holdoff_frames
        self._reacquire_tries = 0
        self._unconfirmed = None

    def _check_divergence(self, dets, result, report, accepted) -> tuple[NavEvent, ...]:
        """The divergence tests of one tracking frame; the divergence event, if any."""
        rp = self._rp
        if self._holdoff > 0:
            self._holdoff -= 1
            return ()
        if report is not None and report.dof > 0:
            self._nis_window.append((float(report.nis), int(report.dof)))
            if len(self._nis_window) == rp.nis_window_frames:
                nis = sum(n for n, _ in self._nis_window)
                dof = sum(d for _, d in self._nis_window)
                bound = float(chdtri(dof, rp.nis_false_alarm))
                if nis > bound:
                    return (self._diverged("nis", nis=nis, dof=dof, bound=bound),)
        evidence = (len(dets) >= rp.min_detections and result is not None
                    and result.n_expected >= rp.min_predicted_craters)
        if evidence:
            self._collapse = 0 if accepted else self._collapse + 1
            if self._collapse >= rp.collapse_frames:
                return (self._diverged("matches collapsed", frames=self._collapse,
                                       predicted=int(result.n_expected)),)
        return ()

    def _diverged(self, reason: str, **detail: Any) -> NavEvent:
        self._mode = "reacquiring"
        self._reacquire_tries = 0
        self._unconfirmed = None
        self._nis_window.clear()
        self._collapse = 0
        return self._log("divergence", reason, **detail)

    def _inflated_velocity_covariance(self) -> np.ndarray:
        rp = self._rp
        pv = rp.reset_velocity_sigma_factor ** 2 * self.ekf.velocity_covariance
        floor = rp.reset_min_velocity_sigma_m_s ** 2
        pv = pv + np.diag(np.maximum(floor - np.diag(pv), 0.0))
        return 0.5 * (pv + pv.T)

    def _confirmed(self, p: np.ndarray, c: np.ndarray) -> bool:
        """Whether this identification (position ``p``, covariance ``c``) completes
        ``reacquire_confirm_fixes`` agreeing ones; else it becomes the pending one.

        Two agree when their offsets from the filter's position at their frames differ by at
        most the gate: the filter's motion between the frames is trusted (a few frames of
        coasting or wide-prior tracking), not its absolute position."""
        rp = self._rp
        if rp.reacquire_confirm_fixes <= 1:
            return True
        d = np.asarray(p, dtype=float) - self.ekf.position
        if self._unconfirmed is not None:
            d0, c0, t0, n = self._unconfirmed
            dt = self._t - t0
            sv = np.sqrt(max(np.trace(self.ekf.velocity_covariance), 0.0))
            gate = rp.reacquire_gate_m + 3.0 * (np.sqrt(max(np.trace(c) + np.trace(c0), 0.0))
                                                + sv * dt)
            if np.linalg.norm(d - d0) <= gate:
                if n + 1 >= rp.reacquire_confirm_fixes:
                    self._unconfirmed = None
                    return True
                self._unconfirmed = (d, np.asarray(c, dtype=float), self._t, n + 1)
                return False
        self._unconfirmed = (d, np.asarray(c, dtype=float), self._t, 1)
        return False

    def _reacquire(self, dets, attitude, timing) -> tuple[tuple[NavEvent, ...], bool]:
        """One frame of re-acquisition: identify and reset; else (the first time) inflate the
        covariance and track with that wide prior, or coast; give up after
        ``max_reacquire_frames``. Returns the events and whether to track in this frame."""
        rp = self._rp
        self._reacquire_tries += 1
        got, why = (None, "too few detections") if len(dets) < rp.min_detections else \
            self._identify(dets, attitude, float(np.linalg.norm(self.ekf.position)
                                                 - moon.RADIUS_M), timing)
        if got is not None and not self._confirmed(got[0], got[1]):
            got, why = None, (f"identified, awaiting confirmation ({self._unconfirmed[3]} of "
                              f"{rp.reacquire_confirm_fixes} agreeing identifications)")
        if got is None:
            events = [self._log("refused", why)]
            if not self._inflated and rp.fallback_position_sigma_m > 0:
                cov = np.zeros((6, 6))
                cov[:3, :3] = self._inflated_velocity_covariance()
                pp = self.ekf.position_covariance
                cov[3:, 3:] = 0.5 * (pp + pp.T) + rp.fallback_position_sigma_m ** 2 * np.eye(3)
                self.ekf = CraterEKF(self.ekf.velocity.copy(), self.ekf.position.copy(), cov,
                                     self.camera, self.config.ekf)
                self._inflated = True
                events.append(self._log("reset", "covariance inflated (identification refused)",
                                        position_sigma_m=float(np.sqrt(cov[3, 3]))))
            track = self._inflated
            if self._reacquire_tries >= rp.max_reacquire_frames:
                self._mode = "tracking"
                self._holdoff = rp.holdoff_frames
                self._inflated = False  # a later divergence inflates again
                events.append(self._log("reacquire_abandoned", "identification kept failing",
                                        frames=self._reacquire_tries))
            return tuple(events), track
        p, c, ident = got
        old = self.ekf.position.copy()
        v = self.ekf.velocity.copy()
        cov = np.zeros((6, 6))
        # an inflated covariance was not the filter's belief: inflate the original again
        cov[:3, :3] = self._inflated_velocity_covariance() if not self._inflated else \
            self.ekf.velocity_covariance
        cov[3:, 3:] = c
        tries = self._reacquire_tries
        self._start(v, p, cov)
        return (self._log("reset", "identified", position_jump_m=float(np.linalg.norm(p - old)),
                          tries=tries, **self._ident_detail(ident)),), False
