"""Crater extended Kalman filter: inertial propagation corrected by identified craters.

State and frames
----------------
The state is ``x = [V_c, X_c, X_F1, ..., X_FN]`` (the LunaNet paper's state): the camera velocity
(m/s) and position (m) in the Moon-fixed frame (MCMF), followed by the MCMF positions (m) of every
crater the filter tracks. The camera block of the covariance is ordered ``[V, X]`` too.

Propagation (discrete white-noise acceleration model, Bar-Shalom, Li & Kirubarajan 2001,
sec. 6.3.2) with the measured total acceleration ``U`` (m/s^2, MCMF) over ``dT`` (s)::

    V(k) = V(k-1) + U dT
    X(k) = X(k-1) + V(k-1) dT + U dT^2 / 2
    F = [[I, 0], [dT I, I]],   G = [[dT I], [dT^2/2 I]],   Q = sigma_a^2 G G^T

Craters are static (identity transition, no process noise).

Measurement: the paper's ``z_F = R (X_F - X_c) / |X_F - X_c|`` is the unit vector from the camera
to the crater in the camera frame (``R``: MCMF -> camera, known attitude). A unit vector is a 3-D
quantity with only two degrees of freedom, so a 3x3 measurement covariance would be singular. The
filter measures the same direction through its gnomonic (central) projection onto the image
plane ``z = 1`` of the camera frame, the normalised image coordinates::

    r = R (X_F - X_c),    h(x) = (r_x / r_z, r_y / r_z),    z = ((p_x - c_x) / f, (p_y - c_y) / f)

with ``p`` the detected crater centre (px), ``(c_x, c_y)`` the principal point and ``f`` the
focal length (px) of :class:`lunanet.camera.Camera`. This is a bijection of the unit vectors in
front of the camera, and for a pinhole camera it is exactly the affine image of the pixel
measurement, so an isotropic pixel error ``sigma_px`` gives the exact, full-rank 2x2 covariance
``R_z = (sigma_px / f)^2 I`` (no linearisation of the noise, and the correct shrinking of the
angular error towards the image corners). The Jacobian is ``dh/dr = [[1/r_z, 0, -r_x/r_z^2],
[0, 1/r_z, -r_y/r_z^2]]``; with ``A = dh/dr R``, ``dh/dX_F = A``, ``dh/dX_c = -A``,
``dh/dV_c = 0``.

A crater matched for the first time is added with its catalog position as the mean (over real
terrain, the catalog rim circle at its DEM rim height: see
:func:`lunanet.catalog.catalog.catalog_on_dem`) and the catalog uncertainty as its covariance
(no correlation with the rest of the state, since the catalog error is independent of the
navigation error), and its first measurement is used in the same frame. The uncertainty is the
observation's own covariance when it brings one (the navigator's per-crater landmark error
model, :mod:`lunanet.nav.noise`), else the constant sigmas of :class:`EKFConfig`. Features
stay in the state when they leave the view and are updated again when they are seen again; see
*Scale* for the optional marginalisation.

Update: each crater's innovation is gated on its own NIS against the chi-square(2) quantile at
``gate_probability`` (``-2 ln(1 - p)``, exact for two degrees of freedom), computed from the
prior covariance; the craters that pass are fused in one batch with the Joseph-form covariance
update ``P+ = (I - K H) P (I - K H)^T + K R K^T`` (Bucy & Joseph 1968; Bar-Shalom et al. 2001,
ch. 5).

Attitude knowledge errors
-------------------------
By default the attitude is known exactly (the paper's setting). With a star tracker
(:attr:`EKFConfig.attitude_bias_sigma_rad`, :attr:`EKFConfig.attitude_noise_sigma_rad`) the
attitude ``R_m`` the filter is told is off the true one by a small rotation of the camera frame,
``R = (I + [d]x) R_m`` with ``d = b + n_k`` (camera axes, rad): a slow bias ``b`` (constant over
a trajectory's minutes) and white noise ``n_k`` per frame. Then ``r = R (X_F - X_c) = r_m -
[r_m]x d``, so ``dz / dd = -(dh/dr) [r]x = -A R^T [r]x``.

*Why attitude states in the filter, and not a per-frame camera pose from the craters.* A
nadir camera's tilt and its horizontal position are almost the same measurement (a tilt of
``d`` moves every crater by about ``h d`` on the ground, like a horizontal shift of ``h d``), so
a per-frame pose fit (PnP) from a handful of craters over nearly flat ground separates them
badly, and one frame with 3-10 craters often cannot fit six pose parameters at all. A constant
bias, though, becomes separable over a trajectory: its ground shift ``h d`` scales with the
altitude, which a descent changes (26 -> 20 km over the default last 10 minutes, 100 -> 20 km
over the whole half orbit), while the position must follow the dynamics that the accelerometer
ties down; in the camera frame it stays constant while the nadir frame turns with the orbit;
and the wide field of view sees each crater at a different range and angle. The separation is
partial (measured on the real-terrain descent: the bias sigma falls from 0.020 deg to 0.017,
0.008 and 0.005 deg about the camera x, y and z axes over 240 frames), but it is what the
craters allow, and the states carry the bias's uncertainty into the position's. The filter
sees all this only if the bias is a state:

* the bias ``b`` is three states right after the camera block, ``x = [V, X, b, X_F...]``, a
  random constant (identity transition, no process noise; Bar-Shalom et al. 2001, sec. 6.2),
  prior ``N(0, sigma_b^2 I)``; the attitude used for every prediction is the told one
  corrected by the estimate, ``Rot(b_hat) R_m`` (Rodrigues' formula);
* the white part is not a state (it is new every frame), but it moves every crater of a frame
  together, so it enters the frame's measurement covariance as a shared term,
  ``R_frame = sigma_px^2/f^2 I + D sigma_n^2 D^T`` with ``D`` the stacked ``dz / dd``: the exact
  covariance of the linearised measurement, not an inflated diagonal (which would wrongly
  average the shared error down as ``1 / sqrt(m)``).

With both sigmas 0 the state, the arithmetic and the results are exactly those of the filter
without attitude errors.

Scale
-----
The state grows by three entries with every crater ever tracked (``n = 6 + 3 N``). One update of
``m`` craters touches only the camera position and the ``m`` observed craters in ``H``
(``3 + 3 m`` columns out of ``n``), so

* ``B = P H^T`` and ``S = H P H^T + R`` are formed from those columns only (``O(n m^2)``);
* the Joseph product is expanded without changing its value: with ``M = (I - K H) P =
  P - K B^T``, ``C = M H^T - K R`` (again from the active columns of ``M`` only), the exact
  Joseph result is ``P - K B^T - C K^T``, whose symmetric part is the rank-``2 (2 m)`` update
  ``P - (K E^T + E K^T) / 2`` with ``E = B + C`` (for the optimal gain ``C = 0`` and this is
  ``P - K S K^T``, but the evaluation keeps the Joseph form's validity for any gain);
* that update is done in place by the BLAS routine ``dsyr2k`` on the lower triangle of ``P``,
  which is the only triangle stored: symmetry holds by construction, and the cost is
  ``2 n^2 (2 m)`` flops with no ``n x n`` temporaries.

So an update is ``O(n^2 m)`` with a small constant (the unavoidable cost of keeping the full
cross-covariance of an EKF-SLAM state) and a prediction ``O(n)``. The storage grows in chunks,
so adding a crater does not copy the covariance every frame. Optionally
(:attr:`EKFConfig.marginalise_after_frames`) a crater not accepted for that many consecutive
update frames is marginalised out; for a Gaussian this is exact (delete its rows and columns) and
costs nothing in accuracy until the crater is seen again, when it re-enters from the catalog
prior and the information the filter had gathered about it (and its correlation with the
camera) is lost. A nadir camera in low orbit flies over a crater once per pass, so with the
default scenario almost nothing is lost; the default keeps every feature (the paper's setting)
up to :attr:`EKFConfig.max_features`, beyond which the longest-unseen craters are marginalised.

The matrices of one update are small (tens of columns), and a multi-threaded BLAS loses more
to thread hand-over than it gains, badly so on a loaded machine: run the filter with
``OPENBLAS_NUM_THREADS=1`` (``benchmarks/bench_ekf.py`` pins it with
:func:`lunanet.bench.pinned_threads`).

References
----------
Downes, L., Steiner, T. J., How, J. P. (2020). "Lunar terrain relative navigation using a
convolutional neural network for visual crater detection." American Control Conference.
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). *Estimation with Applications to Tracking
and Navigation*. Wiley. (Kalman filter and Joseph form, ch. 5; NEES/NIS consistency tests,
sec. 5.4; validation gates; discrete white-noise acceleration model, sec. 6.3.2.)
Bucy, R. S., Joseph, P. D. (1968). *Filtering for Stochastic Processes with Applications to
Guidance*. Interscience.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve
from scipy.linalg.blas import dsyr2k

from lunanet import moon
from lunanet.camera import Camera
from lunanet.errors import ConfigError, GeometryError

__all__ = [
    "CraterEKF",
    "CraterInnovation",
    "CraterObservation",
    "EKFConfig",
    "UpdateReport",
    "canonical_crater_id",
    "chi2_2dof_quantile",
    "feature_prior_covariance",
    "measurement_model",
    "attitude_jacobian",
    "propagation_matrices",
    "small_rotation",
]

_NC = 6  # camera states: velocity (0:3), position (3:6)
_POS = np.arange(3, 6)
_CAM = np.arange(_NC)
_CHUNK_FEATURES = 16  # covariance storage grows by at least this many craters at a time


# --------------------------------------------------------------------------------------------
# Configuration and domain values
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EKFConfig:
    """Noise levels, gate and feature management of :class:`CraterEKF`.

    Parameters
    ----------
    accel_sigma_m_s2 : float
        Standard deviation of the measured acceleration per MCMF axis (m/s^2), the process
        noise. ``0`` is accepted (no process noise).
    pixel_sigma_px : float
        Standard deviation of a detected crater centre per image axis (px).
    feature_sigma_horizontal_m : float
        Catalog position uncertainty per horizontal axis of the local tangent plane (m).
    feature_sigma_vertical_m : float
        Catalog position uncertainty along the local vertical (m). Over real terrain this is
        the error of the landmark's DEM rim height (GLD100 heights are good to some tens of
        metres, Scholten et al. 2012), which the default 100 m covers; a landmark left on the
        sphere is kilometres off vertically, far outside it.
    gate_probability : float
        Probability mass of the chi-square(2) validation gate on each crater's NIS, in
        ``(0, 1]``; ``1`` disables the gate.
    max_features : int
        Most craters kept in the state; when a new crater would exceed it, the craters unseen
        the longest are marginalised first.
    marginalise_after_frames : int or None
        Marginalise a crater once it has not been accepted for this many consecutive update
        frames; ``None`` keeps craters until ``max_features`` forces them out.
    min_depth_m : float
        A crater whose predicted depth along the boresight is below this (m) is rejected (it
        is behind the camera or too close for the projection to be linearised).
    attitude_noise_sigma_rad : float
        White attitude-knowledge error of the told attitude, 1-sigma per camera axis (rad),
        new every frame; a shared measurement error of the frame's craters (module docstring).
        0: none.
    attitude_bias_sigma_rad : float
        Prior 1-sigma per camera axis (rad) of a constant attitude bias, estimated as three
        states; 0: no bias states.
    """

    accel_sigma_m_s2: float = 0.1
    pixel_sigma_px: float = 1.0
    feature_sigma_horizontal_m: float = 100.0
    feature_sigma_vertical_m: float = 100.0
    gate_probability: float = 0.999
    max_features: int = 1000
    marginalise_after_frames: int | None = None
    min_depth_m: float = 1.0
    attitude_noise_sigma_rad: float = 0.0
    attitude_bias_sigma_rad: float = 0.0

    def __post_init__(self) -> None:
        def finite(name: str, v: float) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ConfigError(f"EKFConfig.{name} must be a number; got {v!r}")
            if not math.isfinite(float(v)):
                raise ConfigError(f"EKFConfig.{name} must be finite; got {v!r}")
            return float(v)

        if finite("accel_sigma_m_s2", self.accel_sigma_m_s2) < 0:
            raise ConfigError(f"accel_sigma_m_s2 must be >= 0 m/s^2; got {self.accel_sigma_m_s2}")
        for name in ("pixel_sigma_px", "feature_sigma_horizontal_m", "feature_sigma_vertical_m"):
            if finite(name, getattr(self, name)) <= 0:
                raise ConfigError(f"EKFConfig.{name} must be > 0; got {getattr(self, name)}")
        if not (0.0 < finite("gate_probability", self.gate_probability) <= 1.0):
            raise ConfigError(f"gate_probability must be in (0, 1]; got {self.gate_probability}")
        for name in ("attitude_noise_sigma_rad", "attitude_bias_sigma_rad"):
            if not (0.0 <= finite(name, getattr(self, name)) <= 0.2):
                raise ConfigError(f"EKFConfig.{name} must be in [0, 0.2] rad; got "
                                  f"{getattr(self, name)}")
        if finite("min_depth_m", self.min_depth_m) <= 0:
            raise ConfigError(f"min_depth_m must be > 0 m; got {self.min_depth_m}")
        if not _is_int(self.max_features) or self.max_features < 1:
            raise ConfigError(f"max_features must be a whole number >= 1; got {self.max_features}")
        m = self.marginalise_after_frames
        if m is not None and (not _is_int(m) or m < 1):
            raise ConfigError(
                f"marginalise_after_frames must be None or a whole number >= 1; got {m}"
            )

    @property
    def gate_threshold(self) -> float:
        """Per-crater NIS threshold: the chi-square(2) quantile at :attr:`gate_probability`."""
        return chi2_2dof_quantile(self.gate_probability)

    def measurement_sigma(self, camera: Camera) -> float:
        """Standard deviation of a normalised image coordinate, ``pixel_sigma_px / focal_px``."""
        return float(self.pixel_sigma_px) / camera.focal_px


@dataclass(frozen=True, eq=False)
class CraterObservation:
    """One identified crater in one frame.

    Parameters
    ----------
    catalog_id : int
        Identity of the catalog crater (the matcher's ``catalog_id``); an int, a numpy integer
        or a digit string, stored as an int (:func:`canonical_crater_id`).
    pixel_xy : array_like, shape (2,)
        Detected crater centre in the image (px; x right, y down, pixel centres at integers).
    catalog_position_m : array_like, shape (3,)
        Catalog position of the crater centre in MCMF (m); used only when the crater is new.
    covariance_m2 : array_like, shape (3, 3), optional
        Catalog covariance of that position in MCMF (m^2); defaults to the horizontal and
        vertical sigmas of :class:`EKFConfig` in the local tangent frame.
    """

    catalog_id: Hashable
    pixel_xy: np.ndarray
    catalog_position_m: np.ndarray
    covariance_m2: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "catalog_id", canonical_crater_id(self.catalog_id))
        object.__setattr__(self, "pixel_xy", _vec(self.pixel_xy, 2, "pixel_xy"))
        pos = _vec(self.catalog_position_m, 3, "catalog_position_m")
        if np.linalg.norm(pos) == 0:
            raise GeometryError("catalog_position_m is the centre of the Moon; expected a crater")
        object.__setattr__(self, "catalog_position_m", pos)
        if self.covariance_m2 is not None:
            object.__setattr__(self, "covariance_m2", _spd(self.covariance_m2, 3, "covariance_m2"))


@dataclass(frozen=True)
class CraterInnovation:
    """What the filter did with one observation.

    Attributes
    ----------
    catalog_id : hashable
    innovation_px : tuple of float
        Measured minus predicted crater centre (px), from the prior state.
    nis : float
        Normalised innovation squared ``y^T S^-1 y`` of this crater alone (chi-square(2) when
        the filter is consistent); ``inf`` when it could not be predicted.
    accepted : bool
        Whether it was fused.
    new : bool
        Whether the crater was not in the state before this frame (added if accepted).
    reason : str
        ``""`` if accepted, else ``"gate"``, ``"behind camera"`` or ``"state full"``.
    """

    catalog_id: Hashable
    innovation_px: tuple[float, float]
    nis: float
    accepted: bool
    new: bool
    reason: str = ""


@dataclass(frozen=True)
class UpdateReport:
    """Outcome of one :meth:`CraterEKF.update`.

    Attributes
    ----------
    frame : int
        Index of the update (1 for the first call).
    innovations : tuple of CraterInnovation
        One per observation, in the order given.
    nis : float
        Joint NIS of all accepted measurements (chi-square with :attr:`dof` degrees of freedom
        when consistent); 0 when none was accepted.
    dof : int
        ``2 x`` the number of accepted craters.
    gate_threshold : float
        Per-crater NIS threshold used.
    added_ids, marginalised_ids : tuple
        Craters added to and marginalised out of the state in this update.
    n_features : int
        Craters in the state after the update.
    """

    frame: int
    innovations: tuple[CraterInnovation, ...]
    nis: float
    dof: int
    gate_threshold: float
    added_ids: tuple[Hashable, ...]
    marginalised_ids: tuple[Hashable, ...]
    n_features: int

    @property
    def accepted_ids(self) -> tuple[Hashable, ...]:
        return tuple(i.catalog_id for i in self.innovations if i.accepted)

    @property
    def rejected_ids(self) -> tuple[Hashable, ...]:
        return tuple(i.catalog_id for i in self.innovations if not i.accepted)

    @property
    def nis_by_id(self) -> dict[Hashable, float]:
        return {i.catalog_id: i.nis for i in self.innovations}


# --------------------------------------------------------------------------------------------
# Model functions (shared with lunanet.nav.bounds)
# --------------------------------------------------------------------------------------------


def chi2_2dof_quantile(probability: float) -> float:
    """Quantile of the chi-square distribution with 2 degrees of freedom.

    The chi-square(2) CDF is ``1 - exp(-x / 2)``, so the quantile is ``-2 ln(1 - p)``
    (``inf`` for ``p = 1``).
    """
    p = float(probability)
    if not (0.0 < p <= 1.0):
        raise ConfigError(f"probability must be in (0, 1]; got {probability}")
    return math.inf if p == 1.0 else -2.0 * math.log1p(-p)


def propagation_matrices(dt: float, accel_sigma_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process noise ``Q`` of the camera block ``[V, X]`` over ``dt``.

    Parameters
    ----------
    dt : float
        Time step (s), ``>= 0``.
    accel_sigma_m_s2 : float
        Acceleration noise per MCMF axis (m/s^2).

    Returns
    -------
    F, Q : numpy.ndarray, shape (6, 6)
        ``F = [[I, 0], [dt I, I]]`` and ``Q = sigma^2 G G^T`` with ``G = [[dt I], [dt^2/2 I]]``
        (units m^2/s^2, m^2/s and m^2 in the velocity, cross and position blocks).
    """
    dt = float(dt)
    if not math.isfinite(dt) or dt < 0:
        raise GeometryError(f"time step dt must be finite and >= 0 s; got {dt}")
    eye = np.eye(3)
    F = np.eye(_NC)  # noqa: N806
    F[3:, :3] = dt * eye
    G = np.vstack([dt * eye, 0.5 * dt * dt * eye])  # noqa: N806
    return F, float(accel_sigma_m_s2) ** 2 * (G @ G.T)


def feature_prior_covariance(
    position_m: np.ndarray, sigma_horizontal_m: float, sigma_vertical_m: float
) -> np.ndarray:
    """Catalog covariance (m^2, MCMF) of a crater: ``sh^2 (I - u u^T) + sv^2 u u^T``.

    ``u`` is the local vertical at ``position_m`` (MCMF, m); ``I - u u^T`` projects onto the
    local tangent plane, so the horizontal sigma applies to any pair of horizontal axes (east
    and north included) and the form has no singularity at the poles.
    """
    p = _vec(position_m, 3, "position_m")
    norm = np.linalg.norm(p)
    if norm == 0:
        raise GeometryError("a crater position cannot be the centre of the Moon")
    u = p / norm
    uu = np.outer(u, u)
    return float(sigma_horizontal_m) ** 2 * (np.eye(3) - uu) + float(sigma_vertical_m) ** 2 * uu


def measurement_model(
    attitude_R: np.ndarray,  # noqa: N803
    relative_position_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised image coordinates of crater directions and their Jacobians.

    Parameters
    ----------
    attitude_R : array_like, shape (3, 3)
        MCMF -> camera rotation.
    relative_position_m : array_like, shape (M, 3)
        ``X_F - X_c`` in MCMF (m) for each crater.

    Returns
    -------
    z : numpy.ndarray, shape (M, 2)
        Predicted ``(r_x / r_z, r_y / r_z)`` with ``r = R (X_F - X_c)`` (dimensionless); rows
        with ``r_z <= 0`` hold NaN.
    A : numpy.ndarray, shape (M, 2, 3)
        ``dz / dX_F = -dz / dX_c`` (1/m); NaN where ``r_z <= 0``.
    depth : numpy.ndarray, shape (M,)
        ``r_z`` (m), the distance along the boresight.
    """
    R = np.asarray(attitude_R, dtype=float)  # noqa: N806
    rel = np.atleast_2d(np.asarray(relative_position_m, dtype=float))
    r = rel @ R.T
    depth = r[:, 2]
    front = depth > 0
    inv = np.divide(1.0, depth, out=np.full_like(depth, np.nan), where=front)
    z = r[:, :2] * inv[:, None]
    J = np.zeros((len(r), 2, 3))  # noqa: N806
    J[:, 0, 0] = inv
    J[:, 1, 1] = inv
    J[:, 0, 2] = -z[:, 0] * inv
    J[:, 1, 2] = -z[:, 1] * inv
    return z, J @ R, depth


def small_rotation(rotation_vector: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``phi`` (rad), Rodrigues' formula:
    ``I + sin t [u]x + (1 - cos t) [u]x^2``, ``t = |phi|``, ``u = phi / t``."""
    phi = np.asarray(rotation_vector, dtype=float).reshape(3)
    t = float(np.linalg.norm(phi))
    if t == 0.0:
        return np.eye(3)
    k = _skew(phi / t)
    return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * (k @ k)


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` (3x3) or a stack ``(M, 3, 3)`` of them."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def attitude_jacobian(
    attitude_R: np.ndarray,  # noqa: N803
    a_mat: np.ndarray,
    relative_position_m: np.ndarray,
) -> np.ndarray:
    """``dz / dd`` (M, 2, 3) of the normalised image coordinates with respect to a small
    rotation ``d`` of the camera frame (rad, camera axes; true attitude ``(I + [d]x) R``).

    ``r = R (X_F - X_c)`` moves by ``d x r = -[r]x d``, so ``dz / dd = -(dh / dr) [r]x`` with
    ``dh / dr = A R^T`` (``A`` from :func:`measurement_model`, ``R`` orthonormal).
    """
    R = np.asarray(attitude_R, dtype=float)  # noqa: N806
    rel = np.atleast_2d(np.asarray(relative_position_m, dtype=float))
    r = rel @ R.T
    return -np.einsum("mij,jk,mkl->mil", np.asarray(a_mat, dtype=float), R.T, _skew(r))


# --------------------------------------------------------------------------------------------
# The filter
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Gated:
    """Step 1 of :meth:`CraterEKF.update` for one frame's m observations."""

    innov_px: np.ndarray  # (m, 2) px, measured minus predicted centre (NaN behind the camera)
    nis: np.ndarray  # (m,) per-crater NIS (inf behind the camera)
    reasons: tuple[str, ...]  # "" passed the gate, else "gate" or "behind camera"
    prior_cov: dict[int, np.ndarray]  # new craters: their prior covariance (m^2, MCMF)
    a: np.ndarray  # (m, 2, 3) per m, measurement Jacobians A_i (0 behind the camera)
    y: np.ndarray  # (m, 2) innovations, normalised image coordinates
    d: np.ndarray | None = None  # (m, 2, 3) per rad, dz/d(attitude error); None: exact attitude


class CraterEKF:
    """Extended Kalman filter on ``[V_c, X_c, X_F1 ... X_FN]`` with crater direction updates.

    Parameters
    ----------
    x0_velocity : array_like, shape (3,)
        Initial camera velocity estimate, MCMF (m/s).
    x0_position : array_like, shape (3,)
        Initial camera position estimate, MCMF (m); must be outside the Moon.
    P0 : array_like, shape (6, 6)
        Initial covariance of ``[V, X]`` (m^2/s^2, m^2/s, m^2); symmetric positive definite.
    camera : Camera
        Pinhole model used to turn pixels into normalised image coordinates.
    config : EKFConfig, optional

    Notes
    -----
    Typical use per camera frame: :meth:`predict` with the measured acceleration over the time
    since the previous frame, then :meth:`update` with the frame's identified craters. See the
    module docstring for the model, the measurement parameterisation and the scaling choices.
    Only the lower triangle of the covariance is stored; the accessors return full symmetric
    copies.
    """

    def __init__(
        self,
        x0_velocity: np.ndarray,
        x0_position: np.ndarray,
        P0: np.ndarray,  # noqa: N803
        camera: Camera,
        config: EKFConfig | None = None,
    ) -> None:
        if not isinstance(camera, Camera):
            raise GeometryError(f"camera must be a lunanet.camera.Camera; got {type(camera)}")
        cfg = EKFConfig() if config is None else config
        if not isinstance(cfg, EKFConfig):
            raise ConfigError(f"config must be an EKFConfig; got {type(cfg)}")
        v = _vec(x0_velocity, 3, "x0_velocity")
        p = _vec(x0_position, 3, "x0_position")
        if np.linalg.norm(p) <= moon.RADIUS_M:
            raise GeometryError(
                f"x0_position is inside the Moon (|x| = {np.linalg.norm(p):.1f} m <= "
                f"{moon.RADIUS_M:.1f} m)"
            )
        p0 = _spd(P0, _NC, "P0")
        self._camera = camera
        self._config = cfg
        self._r_var = cfg.measurement_sigma(camera) ** 2
        # attitude-bias states at 6:9 when modelled; features start at self._f0
        self._att = cfg.attitude_bias_sigma_rad > 0
        self._att_noise = cfg.attitude_noise_sigma_rad > 0
        self._f0 = _NC + (3 if self._att else 0)
        cap = self._f0 + 3 * min(_CHUNK_FEATURES, cfg.max_features)
        self._x = np.zeros(cap)
        self._P = np.zeros((cap, cap), order="F")  # lower triangle is authoritative
        self._x[:3] = v
        self._x[3:6] = p
        self._P[:_NC, :_NC] = p0
        if self._att:
            self._P[_NC:_NC + 3, _NC:_NC + 3] = cfg.attitude_bias_sigma_rad ** 2 * np.eye(3)
        self._n = self._f0
        self._ids: list[Hashable] = []
        self._index: dict[Hashable, int] = {}
        self._first_seen: list[int] = []
        self._last_seen: list[int] = []
        self._times_seen: list[int] = []
        self._frame = 0
        self._last_report: UpdateReport | None = None

    # ---------------------------------------------------------------- accessors

    @property
    def camera(self) -> Camera:
        return self._camera

    @property
    def config(self) -> EKFConfig:
        return self._config

    @property
    def frame(self) -> int:
        """Number of :meth:`update` calls so far."""
        return self._frame

    @property
    def velocity(self) -> np.ndarray:
        """Camera velocity estimate, MCMF (m/s)."""
        return self._x[:3].copy()

    @property
    def position(self) -> np.ndarray:
        """Camera position estimate, MCMF (m)."""
        return self._x[3:6].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of ``[V, X]`` (6x6; m^2/s^2, m^2/s, m^2)."""
        return self._sym_outer(_CAM)

    @property
    def position_covariance(self) -> np.ndarray:
        """Camera position covariance (3x3, m^2, MCMF)."""
        return self._sym_outer(_POS)

    @property
    def velocity_covariance(self) -> np.ndarray:
        """Camera velocity covariance (3x3, m^2/s^2, MCMF)."""
        return self._sym_outer(np.arange(3))

    @property
    def attitude_bias(self) -> np.ndarray:
        """Estimated attitude bias ``b`` (rad, camera axes; true attitude ``Rot(b) R_told``);
        zeros when the filter has no bias states."""
        return self._x[_NC:_NC + 3].copy() if self._att else np.zeros(3)

    @property
    def attitude_bias_covariance(self) -> np.ndarray:
        """Covariance (3x3, rad^2) of :attr:`attitude_bias`; zeros without bias states."""
        return self._sym_outer(np.arange(_NC, _NC + 3)) if self._att else np.zeros((3, 3))

    def corrected_attitude(self, attitude_R: np.ndarray) -> np.ndarray:  # noqa: N803
        """The told attitude (MCMF -> camera) corrected by the estimated bias,
        ``Rot(b_hat) R_told`` (the told one itself without bias states)."""
        R = _rotation(attitude_R)  # noqa: N806
        return small_rotation(self._x[_NC:_NC + 3]) @ R if self._att else R

    @property
    def state(self) -> np.ndarray:
        """Full state vector ``[V, X, (b,) X_F1, ...]`` (copy)."""
        return self._x[: self._n].copy()

    @property
    def full_covariance(self) -> np.ndarray:
        """Full symmetric covariance of :attr:`state` (copy, ``n x n``)."""
        low = np.tril(self._P[: self._n, : self._n])
        return low + np.tril(low, -1).T

    @property
    def feature_ids(self) -> tuple[Hashable, ...]:
        """Catalog ids of the craters in the state, in state order."""
        return tuple(self._ids)

    @property
    def n_features(self) -> int:
        return len(self._ids)

    @property
    def track_lengths(self) -> dict[Hashable, int]:
        """Number of frames in which each crater in the state was accepted."""
        return dict(zip(self._ids, self._times_seen, strict=True))

    @property
    def last_report(self) -> UpdateReport | None:
        return self._last_report

    def has_feature(self, catalog_id: Hashable) -> bool:
        """Whether the crater ``catalog_id`` (see :func:`canonical_crater_id`) is in the state."""
        return canonical_crater_id(catalog_id) in self._index

    def feature_position(self, catalog_id: Hashable) -> np.ndarray:
        """Estimated MCMF position (m) of a tracked crater."""
        k = self._feature(catalog_id)
        return self._x[self._f0 + 3 * k : self._f0 + 3 * k + 3].copy()

    def feature_covariance(self, catalog_id: Hashable) -> np.ndarray:
        """Covariance (3x3, m^2, MCMF) of a tracked crater's position."""
        k = self._feature(catalog_id)
        return self._sym_outer(np.arange(self._f0 + 3 * k, self._f0 + 3 * k + 3))

    def nees(self, true_velocity: np.ndarray, true_position: np.ndarray) -> float:
        """Normalised estimation error squared of the camera state (6 degrees of freedom).

        ``e^T P_c^-1 e`` with ``e = [V_hat - V_true, X_hat - X_true]`` and ``P_c`` the ``[V, X]``
        covariance; chi-square(6) distributed for a consistent filter (Bar-Shalom et al. 2001,
        sec. 5.4).
        """
        e = np.concatenate(
            [
                self._x[:3] - _vec(true_velocity, 3, "true_velocity"),
                self._x[3:6] - _vec(true_position, 3, "true_position"),
            ]
        )
        return _mahalanobis(e, self.covariance)

    def nees_position(self, true_position: np.ndarray) -> float:
        """NEES of the camera position alone (3 degrees of freedom)."""
        e = self._x[3:6] - _vec(true_position, 3, "true_position")
        return _mahalanobis(e, self.position_covariance)

    # ---------------------------------------------------------------- propagation

    def predict(self, accel_m_s2: np.ndarray, dt: float) -> None:
        """Propagate the state and covariance over ``dt`` with the measured acceleration.

        Parameters
        ----------
        accel_m_s2 : array_like, shape (3,)
            Measured total acceleration of the camera in MCMF (m/s^2), the paper's ``U``.
        dt : float
            Time step (s), ``>= 0``.

        Notes
        -----
        ``P <- F P F^T + Q`` exploiting ``F = blockdiag([[I, 0], [dt I, I]], I)``: the camera
        block is recomputed and the camera-position/feature cross-covariance gets ``dt`` times
        the velocity/feature one; the feature block is untouched (``O(n)``).
        """
        u = _vec(accel_m_s2, 3, "accel_m_s2")
        F, Q = propagation_matrices(dt, self._config.accel_sigma_m_s2)  # noqa: N806
        dt = float(dt)
        x = self._x
        v = x[:3].copy()
        x[3:6] += v * dt + 0.5 * dt * dt * u
        x[:3] += u * dt
        pcc = self._sym_outer(_CAM)
        self._P[:_NC, :_NC] = F @ pcc @ F.T + Q
        n = self._n
        if n > _NC:
            self._P[_NC:n, 3:6] += dt * self._P[_NC:n, 0:3]

    # ---------------------------------------------------------------- measurement update

    def update(
        self,
        attitude_R: np.ndarray,  # noqa: N803
        observations: Iterable[CraterObservation | tuple[Any, ...]],
    ) -> UpdateReport:
        """Fuse the craters identified in one frame.

        Parameters
        ----------
        attitude_R : array_like, shape (3, 3)
            Told MCMF -> camera rotation at the frame (exact, or the star tracker's: the
            filter corrects it by its bias estimate, :meth:`corrected_attitude`).
        observations : iterable
            :class:`CraterObservation` or tuples ``(catalog_id, pixel_xy (2,) px,
            catalog_position_m (3,) MCMF m[, covariance_m2 (3, 3)])``. Each catalog id at most
            once per frame.

        Returns
        -------
        UpdateReport
            Per-crater innovation (px), NIS, accepted or rejected and why; craters added and
            marginalised.

        Notes
        -----
        Gating uses each crater's own innovation covariance ``S_i = A_i Sigma_i A_i^T + R_z``
        from the prior (``Sigma_i`` the covariance of ``X_Fi - X_c``; for a new crater its
        catalog covariance plus the camera position covariance). Accepted craters are fused
        jointly (one batch, so the order of the observations does not matter).

        The steps, one method each: :meth:`_gate_observations` (innovations, NIS, gate),
        :meth:`_make_room` (marginalise the longest-unseen craters for the new ones),
        :meth:`_add_features`, :meth:`_fuse` (the batch Joseph update) and
        :meth:`_marginalise_stale` (craters unseen for ``marginalise_after_frames``).
        """
        R = self.corrected_attitude(attitude_R)  # noqa: N806
        ids, pix, cat, covs = _parse_observations(observations)
        self._frame += 1
        frame = self._frame
        new = np.array([cid not in self._index for cid in ids], dtype=bool)
        gated = self._gate_observations(R, ids, pix, cat, covs, new)
        reasons = list(gated.reasons)

        new_ok = [i for i in range(len(ids)) if new[i] and not reasons[i]]
        new_ok, refused, marginalised = self._make_room(ids, new_ok)
        for i in refused:
            reasons[i] = "state full"
        if new_ok:
            self._add_features([(ids[i], cat[i], gated.prior_cov[i]) for i in new_ok], frame)

        acc = [i for i in range(len(ids)) if not reasons[i]]
        total_nis = self._fuse([ids[i] for i in acc], gated.a[acc], gated.y[acc], frame,
                               None if gated.d is None else gated.d[acc])
        marginalised.extend(self._marginalise_stale(frame))

        report = UpdateReport(
            frame=frame,
            innovations=tuple(
                CraterInnovation(
                    catalog_id=cid,
                    innovation_px=(float(gated.innov_px[i, 0]), float(gated.innov_px[i, 1])),
                    nis=float(gated.nis[i]),
                    accepted=not reasons[i],
                    new=bool(new[i]),
                    reason=reasons[i],
                )
                for i, cid in enumerate(ids)
            ),
            nis=float(total_nis),
            dof=2 * len(acc),
            gate_threshold=self._config.gate_threshold,
            added_ids=tuple(ids[i] for i in new_ok),
            marginalised_ids=tuple(marginalised),
            n_features=len(self._ids),
        )
        self._last_report = report
        return report

    def _gate_observations(
        self,
        R: np.ndarray,  # noqa: N803
        ids: list[Hashable],
        pix: np.ndarray,
        cat: np.ndarray,
        covs: list[np.ndarray | None],
        new: np.ndarray,
    ) -> _Gated:
        """Step 1 of :meth:`update`: predicted measurements, innovations, per-crater NIS, gate.

        ``R`` MCMF -> camera; ``ids``, ``pix`` (m, 2) px, ``cat`` (m, 3) MCMF m and ``covs``
        (catalog covariances, m^2, or ``None``) as parsed; ``new`` (m,) whether each crater is
        not yet in the state. A known crater is predicted from its state estimate, a new one
        from its catalog position with its covariance (the observation's, else the
        :class:`EKFConfig` sigmas). Craters behind ``min_depth_m`` get NIS ``inf`` and reason
        ``"behind camera"``, those with NIS above the gate threshold ``"gate"``.
        """
        cfg = self._config
        m = len(ids)
        innov_px = np.zeros((m, 2))
        nis = np.full(m, np.inf)
        reasons = [""] * m
        prior_cov: dict[int, np.ndarray] = {}
        a_all = np.zeros((m, 2, 3))
        y_all = np.zeros((m, 2))
        d_all = np.zeros((m, 2, 3)) if (self._att or self._att_noise) else None
        if m:
            means, sig, prior_cov = self._feature_priors(ids, cat, covs, new)
            rel = means - self._x[3:6]
            zhat, a_mat, depth = measurement_model(R, rel)
            front = depth >= cfg.min_depth_m
            f = self._camera.focal_px
            z = (pix - np.array([self._camera.cx, self._camera.cy])) / f
            a_all[front] = a_mat[front]
            y_all[front] = z[front] - zhat[front]
            # per-crater S_i = A_i Sigma_i A_i^T + R_z and NIS = y^T S_i^-1 y (2x2, closed form)
            s = np.einsum("mij,mjk,mlk->mil", a_all, sig, a_all)
            s[:, 0, 0] += self._r_var
            s[:, 1, 1] += self._r_var
            if d_all is not None:
                d_all[front] = attitude_jacobian(R, a_mat[front], rel[front])
                s += self._attitude_terms(ids, new, a_all, d_all)
            det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
            y0, y1 = y_all[:, 0], y_all[:, 1]
            quad = y0 * y0 * s[:, 1, 1] - y0 * y1 * (s[:, 0, 1] + s[:, 1, 0]) + y1 * y1 * s[:, 0, 0]
            nis = np.where(front, quad / det, np.inf)
            innov_px = np.where(front[:, None], y_all * f, np.nan)
            thr = cfg.gate_threshold
            for i in range(m):
                if not front[i]:
                    reasons[i] = "behind camera"
                elif not nis[i] <= thr:
                    reasons[i] = "gate"
        return _Gated(innov_px, nis, tuple(reasons), prior_cov, a_all, y_all, d_all)

    def _attitude_terms(self, ids: list[Hashable], new: np.ndarray, a: np.ndarray,
                        d: np.ndarray) -> np.ndarray:
        """Per-crater (m, 2, 2) part of ``S_i`` from the attitude error: the white noise's
        ``D_i sigma_n^2 D_i^T`` and, with bias states, ``D_i P_bb D_i^T`` plus the cross terms
        ``A_i C_i D_i^T + D_i C_i^T A_i^T``, ``C_i = cov(X_Fi - X_c, b)`` (a new crater is
        uncorrelated with the bias: ``C_i = -P_cb``)."""
        cfg = self._config
        out = cfg.attitude_noise_sigma_rad ** 2 * np.einsum("mij,mkj->mik", d, d)
        if self._att:
            bi = np.arange(_NC, _NC + 3)
            pbb = self._sym_outer(bi)
            pcb = self._sym(_POS[:, None], bi[None, :])
            c = np.broadcast_to(-pcb, (len(ids), 3, 3)).copy()
            known = np.flatnonzero(~new)
            if known.size:
                fc = np.array([self._f0 + 3 * self._index[ids[i]] for i in known])[:, None] \
                    + np.arange(3)
                c[known] += self._sym(fc[:, :, None], bi[None, None, :])
            ac = np.einsum("mij,mjk,mlk->mil", a, c, d)
            out += ac + np.transpose(ac, (0, 2, 1)) + np.einsum("mij,jk,mlk->mil", d, pbb, d)
        return out

    def _feature_priors(
        self,
        ids: list[Hashable],
        cat: np.ndarray,
        covs: list[np.ndarray | None],
        new: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        """Prior means of the observed craters and covariances of ``X_F - X_c``.

        Returns the means (m, 3) MCMF m, the covariances (m, 3, 3) m^2 and the new craters'
        own prior covariances by observation index. Known craters: their state estimate and
        joint covariance with the camera position. New craters: their catalog position and
        covariance (``covs[i]``, else the :class:`EKFConfig` sigmas in the local tangent
        frame) plus the camera position's.
        """
        cfg = self._config
        means = cat.copy()
        sig = np.empty((len(ids), 3, 3))  # covariance of X_F - X_c
        pcc = self._sym_outer(_POS)
        prior_cov: dict[int, np.ndarray] = {}
        known = np.flatnonzero(~new)
        if known.size:
            starts = np.array([self._f0 + 3 * self._index[ids[i]] for i in known])
            fc = starts[:, None] + np.arange(3)
            means[known] = self._x[fc]
            pff = self._sym(fc[:, :, None], fc[:, None, :])
            pfc = self._sym(fc[:, :, None], _POS[None, None, :])
            sig[known] = pff - pfc - np.transpose(pfc, (0, 2, 1)) + pcc
        for i in np.flatnonzero(new):
            pf = covs[i]
            if pf is None:
                pf = feature_prior_covariance(
                    cat[i], cfg.feature_sigma_horizontal_m, cfg.feature_sigma_vertical_m
                )
            prior_cov[i] = pf
            sig[i] = pf + pcc
        return means, sig, prior_cov

    def _make_room(
        self, ids: list[Hashable], new_ok: list[int]
    ) -> tuple[list[int], list[int], list[Hashable]]:
        """Step 2 of :meth:`update`: room in the state for the new craters that passed the gate.

        When they would exceed ``max_features``, the craters not observed in this frame and
        unseen the longest are marginalised first; new craters that still do not fit are
        refused. Returns the indices (into ``ids``) of the new craters to add, those refused
        (``"state full"``) and the catalog ids marginalised.
        """
        cfg = self._config
        marginalised: list[Hashable] = []
        refused: list[int] = []
        deficit = len(self._ids) + len(new_ok) - cfg.max_features
        if deficit > 0:
            observed_now = set(ids)
            candidates = sorted(
                (k for k, cid in enumerate(self._ids) if cid not in observed_now),
                key=lambda k: self._last_seen[k],
            )
            drop = [self._ids[k] for k in candidates[:deficit]]
            self.marginalise_features(drop)
            marginalised.extend(drop)
            room = max(cfg.max_features - len(self._ids), 0)
            refused = new_ok[room:]
            new_ok = new_ok[:room]
        return new_ok, refused, marginalised

    def _fuse(self, ids: list[Hashable], a: np.ndarray, y: np.ndarray, frame: int,
              d: np.ndarray | None = None) -> float:
        """Step 4 of :meth:`update`: the batch Joseph update with the accepted craters.

        ``ids`` the accepted craters (all in the state by now), ``a`` (k, 2, 3) their
        measurement Jacobians ``A_i`` (per m), ``y`` (k, 2) their innovations (normalised image
        coordinates). ``H`` has ``-A_i`` on the camera position and ``A_i`` on crater ``i``;
        only those ``3 + 3 k`` columns enter (:meth:`_joseph_update`). Marks the craters seen
        at ``frame``. Returns the joint NIS (0 when ``ids`` is empty).

        ``d`` (k, 2, 3): the Jacobians on the attitude error (module docstring), when it is
        modelled: the bias states' columns of ``H``, and the white noise's shared covariance
        ``D sigma_n^2 D^T`` added to the frame's ``R``.
        """
        if not ids:
            return 0.0
        na = len(ids)
        extra = 3 if (d is not None and self._att) else 0
        cols = np.empty(3 + 3 * na + extra, dtype=np.intp)
        cols[:3] = _POS
        ha = np.zeros((2 * na, 3 + 3 * na + extra))
        for j, cid in enumerate(ids):
            k = self._index[cid]
            cols[3 + 3 * j : 6 + 3 * j] = self._f0 + 3 * k + np.arange(3)
            ha[2 * j : 2 * j + 2, :3] = -a[j]
            ha[2 * j : 2 * j + 2, 3 + 3 * j : 6 + 3 * j] = a[j]
        r: float | np.ndarray = self._r_var
        if d is not None:
            dd = d.reshape(2 * na, 3)
            if extra:
                cols[3 + 3 * na:] = np.arange(_NC, _NC + 3)
                ha[:, 3 + 3 * na:] = dd
            if self._att_noise:
                r = (self._r_var * np.eye(2 * na)
                     + self._config.attitude_noise_sigma_rad ** 2 * (dd @ dd.T))
        total_nis = self._joseph_update(cols, ha, r, y.reshape(-1))
        for cid in ids:
            k = self._index[cid]
            self._last_seen[k] = frame
            self._times_seen[k] += 1
        return total_nis

    def _marginalise_stale(self, frame: int) -> list[Hashable]:
        """Step 5 of :meth:`update`: marginalise the craters unseen for too long; their ids.

        A crater goes when it has not been accepted for ``marginalise_after_frames`` update
        frames; with ``None``, none does.
        """
        after = self._config.marginalise_after_frames
        if after is None:
            return []
        stale = [cid for k, cid in enumerate(self._ids) if frame - self._last_seen[k] >= after]
        if stale:
            self.marginalise_features(stale)
        return stale

    def update_linear(
        self,
        z: np.ndarray,
        H: np.ndarray,  # noqa: N803
        R: np.ndarray,  # noqa: N803
    ) -> float:
        """Fuse a linear measurement of the camera state, ``z = H [V; X] + w``, ``w ~ N(0, R)``.

        For auxiliary sensors (a position fix, an altimeter linearised by the caller) and for
        checking the filter against the exact Kalman filter. Same Joseph-form update as
        :meth:`update`, no gate.

        Parameters
        ----------
        z : array_like, shape (k,)
            Measurement, in the units of ``H [V; X]``.
        H : array_like, shape (k, 6)
            Measurement matrix on ``[V (m/s), X (m)]``.
        R : array_like, shape (k, k)
            Measurement covariance, symmetric positive definite.

        Returns
        -------
        float
            NIS of the measurement (chi-square(k) when consistent).
        """
        zv = np.atleast_1d(np.asarray(z, dtype=float))
        if zv.ndim != 1 or not np.all(np.isfinite(zv)):
            raise GeometryError(f"z must be a finite 1-D vector; got shape {zv.shape}")
        k = zv.size
        h = np.asarray(H, dtype=float)
        if h.shape != (k, _NC) or not np.all(np.isfinite(h)):
            raise GeometryError(f"H must be a finite ({k}, 6) matrix; got shape {h.shape}")
        r = _spd(R, k, "R")
        y = zv - h @ self._x[:_NC]
        return self._joseph_update(_CAM.copy(), h, r, y)

    def marginalise_features(self, catalog_ids: Iterable[Hashable]) -> None:
        """Remove craters from the state (exact Gaussian marginalisation: drop rows/columns).

        Unknown ids are ignored.
        """
        wanted = {canonical_crater_id(c) for c in catalog_ids}
        drop = {self._index[c] for c in wanted if c in self._index}
        if not drop:
            return
        keep = [k for k in range(len(self._ids)) if k not in drop]
        head = np.arange(self._f0)  # the camera block and the attitude-bias states
        idx = np.concatenate([head] + [self._f0 + 3 * k + np.arange(3)
                                       for k in keep]).astype(np.intp)
        n = idx.size
        cap = self._capacity_for(n)
        p_new = np.zeros((cap, cap), order="F")
        # idx is increasing, so the stored lower triangle maps onto the new lower triangle
        p_new[:n, :n] = self._P[np.ix_(idx, idx)]
        x_new = np.zeros(cap)
        x_new[:n] = self._x[idx]
        self._P, self._x, self._n = p_new, x_new, n
        self._ids = [self._ids[k] for k in keep]
        self._first_seen = [self._first_seen[k] for k in keep]
        self._last_seen = [self._last_seen[k] for k in keep]
        self._times_seen = [self._times_seen[k] for k in keep]
        self._index = {cid: k for k, cid in enumerate(self._ids)}

    # ---------------------------------------------------------------- internals

    def _feature(self, catalog_id: Hashable) -> int:
        try:
            return self._index[canonical_crater_id(catalog_id)]
        except KeyError:
            raise GeometryError(f"crater {catalog_id!r} is not in the filter state") from None

    def _sym(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Entries ``P[rows, cols]`` of the symmetric covariance (lower triangle stored)."""
        return self._P[np.maximum(rows, cols), np.minimum(rows, cols)]

    def _sym_outer(self, idx: np.ndarray) -> np.ndarray:
        """The symmetric sub-matrix ``P[ix_(idx, idx)]``."""
        return self._sym(idx[:, None], idx[None, :])

    def _sym_columns(self, cols: np.ndarray) -> np.ndarray:
        """Full symmetric columns ``P[:, cols]`` over the whole storage (unused rows are 0)."""
        out = self._P[:, cols]  # right where row >= col (the stored lower triangle)
        for c, j in enumerate(cols):
            out[:j, c] = self._P[j, :j]  # above the diagonal: P[j, i] = P[i, j]
        return out

    def _capacity_for(self, n: int) -> int:
        """Storage size for ``n`` states: room for a few percent more craters (>= 16)."""
        max_n = self._f0 + 3 * self._config.max_features
        chunk = 3 * max(_CHUNK_FEATURES, (n - self._f0) // 96)
        return min(n + chunk, max_n)

    def _add_features(
        self, items: list[tuple[Hashable, np.ndarray, np.ndarray]], frame: int
    ) -> None:
        n0 = self._n
        n1 = n0 + 3 * len(items)
        if n1 > self._P.shape[0]:
            cap = self._capacity_for(n1)
            p_new = np.zeros((cap, cap), order="F")
            p_new[:n0, :n0] = self._P[:n0, :n0]
            x_new = np.zeros(cap)
            x_new[:n0] = self._x[:n0]
            self._P, self._x = p_new, x_new
        for j, (cid, pos, cov) in enumerate(items):
            s = n0 + 3 * j
            self._x[s : s + 3] = pos
            self._P[s : s + 3, :] = 0.0
            self._P[:, s : s + 3] = 0.0
            self._P[s : s + 3, s : s + 3] = cov
            self._index[cid] = len(self._ids)
            self._ids.append(cid)
            self._first_seen.append(frame)
            self._last_seen.append(frame)
            self._times_seen.append(0)
        self._n = n1

    def _joseph_update(
        self,
        cols: np.ndarray,
        ha: np.ndarray,
        r: float | np.ndarray,
        y: np.ndarray,
    ) -> float:
        """Joseph-form update for a measurement that touches only the state columns ``cols``.

        ``ha`` is ``H[:, cols]`` (``p x len(cols)``), ``r`` the measurement covariance (a scalar
        for ``r I``) and ``y`` the innovation. Returns the NIS ``y^T S^-1 y``.
        """
        pa = self._sym_columns(cols)  # P[:, a]
        b = pa @ ha.T  # P H^T
        hb = b[cols, :]  # (H P)^T restricted to the active rows
        r_mat = r * np.eye(len(y)) if np.ndim(r) == 0 else np.asarray(r)
        s = ha @ hb + r_mat
        s = 0.5 * (s + s.T)
        try:
            cf = cho_factor(s, lower=True, check_finite=False)
        except LinAlgError as exc:  # pragma: no cover - R > 0 makes S positive definite
            raise GeometryError("innovation covariance is not positive definite") from exc
        s_inv = cho_solve(cf, np.eye(len(y)), check_finite=False)
        k = (s_inv @ b.T).T  # K = P H^T S^-1 (Fortran order, as dsyr2k wants it)
        ma = pa - k @ hb.T  # ((I - K H) P)[:, a]
        c = ma @ ha.T  # (I - K H) P H^T
        c -= r * k if np.ndim(r) == 0 else k @ r_mat  # - K R
        e = np.asfortranarray(b + c)
        # Lower triangle of P - (K E^T + E K^T) / 2, the symmetric part of the Joseph product.
        self._P = dsyr2k(-0.5, k, e, beta=1.0, c=self._P, lower=1, overwrite_c=1)
        self._x += k @ y
        return float(y @ cho_solve(cf, y, check_finite=False))


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def canonical_crater_id(value: Any) -> int:
    """The one type of a crater id inside the filter: a Python ``int``.

    Accepted: ``int``, numpy integers and strings of decimal digits (``"11362"``), so that the
    same crater given as ``np.int64(11362)`` and as ``"11362"`` is one state entry, not two.
    Anything else (``bool``, float, other strings, ``None``) raises :class:`GeometryError`.
    """
    if _is_int(value):
        return int(value)
    if isinstance(value, str) and value.strip().isdecimal() and value.strip().isascii():
        return int(value.strip())
    raise GeometryError(f"catalog_id must be a whole number (int, numpy integer or a string of "
                        f"digits); got {value!r} ({type(value).__name__})")


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _vec(value: Any, n: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be {n} numbers; got {value!r}") from exc
    if arr.shape != (n,):
        raise GeometryError(f"{name} must have {n} elements; got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite (no NaN or inf); got {arr}")
    return arr


def _spd(value: Any, n: int, name: str) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a {n}x{n} matrix; got {value!r}") from exc
    if m.shape != (n, n):
        raise GeometryError(f"{name} must be {n}x{n}; got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise GeometryError(f"{name} must be finite (no NaN or inf)")
    if not np.allclose(m, m.T, rtol=1e-9, atol=1e-12 * max(np.max(np.abs(m)), 1e-300)):
        raise GeometryError(f"{name} must be symmetric")
    m = 0.5 * (m + m.T)
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError as exc:
        raise GeometryError(f"{name} must be positive definite") from exc
    return m


def _rotation(value: Any) -> np.ndarray:
    r = np.asarray(value, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise GeometryError(f"attitude_R must be a finite 3x3 matrix; got shape {r.shape}")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise GeometryError("attitude_R must be a proper rotation matrix (MCMF -> camera)")
    return r


def _parse_observations(
    observations: Iterable[Any],
) -> tuple[list[Hashable], np.ndarray, np.ndarray, list[np.ndarray | None]]:
    """Ids, pixels (m, 2), catalog positions (m, 3) and optional covariances, validated."""
    ids: list[Hashable] = []
    pix: list[Any] = []
    cat: list[Any] = []
    covs: list[np.ndarray | None] = []
    for o in observations:
        if isinstance(o, CraterObservation):
            ids.append(o.catalog_id)  # made canonical by CraterObservation
            pix.append(o.pixel_xy)
            cat.append(o.catalog_position_m)
            covs.append(o.covariance_m2)
            continue
        try:
            items = tuple(o)
        except TypeError:
            items = ()
        if len(items) not in (3, 4):
            raise GeometryError(
                "an observation must be a CraterObservation or a tuple (catalog_id, pixel_xy, "
                f"catalog_position_m[, covariance_m2]); got {o!r}"
            )
        ids.append(canonical_crater_id(items[0]))
        pix.append(items[1])
        cat.append(items[2])
        cov = items[3] if len(items) == 4 else None
        covs.append(None if cov is None else _spd(cov, 3, "covariance_m2"))
    m = len(ids)
    try:
        seen = set(ids)
    except TypeError as exc:
        raise GeometryError(f"catalog ids must be hashable; got {ids!r}") from exc
    if len(seen) != m:
        dup = sorted({repr(i) for i in ids if ids.count(i) > 1})
        raise GeometryError(f"each crater may be observed once per frame; repeated: {dup}")
    arrays = []
    for name, vals, k in (("pixel_xy", pix, 2), ("catalog_position_m", cat, 3)):
        try:
            arr = np.array(vals, dtype=float).reshape(m, k) if m else np.empty((0, k))
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"each {name} must be {k} numbers") from exc
        if not np.all(np.isfinite(arr)):
            raise GeometryError(f"{name} must be finite (no NaN or inf)")
        arrays.append(arr)
    if m and np.any(np.einsum("ij,ij->i", arrays[1], arrays[1]) == 0):
        raise GeometryError("catalog_position_m is the centre of the Moon; expected a crater")
    return ids, arrays[0], arrays[1], covs


def _mahalanobis(e: np.ndarray, cov: np.ndarray) -> float:
    cf = cho_factor(cov, lower=True, check_finite=False)
    return float(e @ cho_solve(cf, e, check_finite=False))
