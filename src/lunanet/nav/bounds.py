"""Posterior Cramér-Rao bound (PCRB) of crater navigation, in recursive information form.

For the discrete-time model ``x_{k+1} = F x_k + w_k``, ``w_k ~ N(0, Q)`` and measurements
``z_k = h_k(x_k) + v_k``, ``v_k ~ N(0, R_k)``, the information matrix ``J_k`` whose inverse
bounds the mean-square error of any estimator (``E[(x_hat - x)(x_hat - x)^T] >= J_k^-1``) obeys
(Tichavsky, Muravchik & Nehorai 1998: their recursion ``J_{k+1} = D22 - D21 (J_k + D11)^-1 D12``
with the ``D`` terms of linear dynamics and additive Gaussian noise, ``D11 = F^T Q^-1 F``,
``D12 = -F^T Q^-1``, ``D22 = Q^-1 + E[H^T R^-1 H]``, simplified by the matrix inversion lemma,
which also admits a singular ``Q``)::

    J_0     = P_0^-1 + E[H_0^T R_0^-1 H_0]
    J_{k+1} = (Q + F J_k^-1 F^T)^-1 + E[H_{k+1}^T R_{k+1}^-1 H_{k+1}]

with ``H_k = dh_k / dx``. Here the state, dynamics, measurement and noises are exactly those of
:class:`lunanet.nav.ekf.CraterEKF`: ``x = [V_c, X_c, X_F...]`` (MCMF, m/s and m), the discrete
white-noise acceleration model with the accelerometer noise, static craters whose catalog
covariance is their prior information, and each observed crater measured through its
normalised image coordinates with ``R = (sigma_px / f)^2 I_2``. The expectation over the state
is approximated, as usual for a given trajectory, by evaluating ``H`` at the true camera
positions and crater positions.

Attitude knowledge errors (``config.attitude_bias_sigma_rad``, ``attitude_noise_sigma_rad``)
enter the bound as they enter the filter (:mod:`lunanet.nav.ekf`, *Attitude knowledge
errors*): the bias as three static states after the camera block with prior information
``I / sigma_b^2``, the white noise as the shared term of each frame's measurement covariance,
``R_frame = (sigma_px / f)^2 I + D sigma_n^2 D^T``, whose information ``H^T R_frame^-1 H`` no
longer splits crater by crater; with both 0 the bound is computed exactly as before.

Bookkeeping that changes nothing in the bound but keeps it cheap: a crater enters the state at
its first observation with its prior information (being static and uncorrelated before then, it
is equivalent to carrying it from ``k = 0``), and leaves it (exact marginalisation, a Schur
complement of ``J``) after its last observation, since later measurements never involve it.

References
----------
Tichavsky, P., Muravchik, C. H., Nehorai, A. (1998). "Posterior Cramér-Rao bounds for
discrete-time nonlinear filtering." IEEE Trans. Signal Processing 46(5), 1386-1396.
Bar-Shalom, Y., Li, X. R., Kirubarajan, T. (2001). *Estimation with Applications to Tracking
and Navigation*. Wiley (the discrete white-noise acceleration model, sec. 6.3.2).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from lunanet.camera import Camera
from lunanet.errors import GeometryError
from lunanet.nav.ekf import (
    EKFConfig,
    attitude_jacobian,
    feature_prior_covariance,
    measurement_model,
    propagation_matrices,
)

__all__ = [
    "PCRBResult",
    "crater_pcrb",
    "pcrb_step",
    "recursive_pcrb",
]

_NC = 6


@dataclass(frozen=True, eq=False)
class PCRBResult:
    """Per-frame PCRB of the camera state.

    Attributes
    ----------
    covariance : numpy.ndarray, shape (K, 6, 6)
        Bound ``J_k^-1`` on the covariance of ``[V, X]`` (MCMF; m^2/s^2, m^2/s, m^2) after the
        measurements of frame ``k``.
    position_rms_m : numpy.ndarray, shape (K,)
        ``sqrt(trace)`` of the position block: the bound on the RMS 3-D position error (m).
    velocity_rms_m_s : numpy.ndarray, shape (K,)
        The same for the velocity (m/s).
    n_features : numpy.ndarray, shape (K,)
        Craters in the bound's state at each frame (after the update, before marginalising
        those seen for the last time).
    """

    covariance: np.ndarray
    position_rms_m: np.ndarray
    velocity_rms_m_s: np.ndarray
    n_features: np.ndarray

    def __len__(self) -> int:
        return len(self.position_rms_m)

    @property
    def position_sigma_m(self) -> np.ndarray:
        """Per-axis position standard deviation bound (K, 3), MCMF, m."""
        return np.sqrt(np.diagonal(self.covariance[:, 3:, 3:], axis1=1, axis2=2))

    @property
    def velocity_sigma_m_s(self) -> np.ndarray:
        """Per-axis velocity standard deviation bound (K, 3), MCMF, m/s."""
        return np.sqrt(np.diagonal(self.covariance[:, :3, :3], axis1=1, axis2=2))


def pcrb_step(
    J: np.ndarray,  # noqa: N803
    F: np.ndarray,  # noqa: N803
    Q: np.ndarray,  # noqa: N803
    information: np.ndarray | None = None,
) -> np.ndarray:
    """One step ``J_{k+1} = (Q + F J_k^-1 F^T)^-1 + I_{k+1}`` of the PCRB recursion.

    Parameters
    ----------
    J : array_like, shape (n, n)
        Information matrix at step ``k`` (symmetric positive definite).
    F, Q : array_like, shape (n, n)
        Transition and process-noise covariance (``Q`` may be singular).
    information : array_like, shape (n, n), optional
        Measurement information ``E[H^T R^-1 H]`` at step ``k + 1``; none if omitted.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        ``J_{k+1}``.
    """
    j = _square(J, "J")
    n = j.shape[0]
    f = _square(F, "F", n)
    q = _square(Q, "Q", n)
    out = _spd_inverse(q + f @ _spd_inverse(j, "J") @ f.T, "Q + F J^-1 F^T")
    if information is not None:
        out = out + _square(information, "information", n)
    return 0.5 * (out + out.T)


def recursive_pcrb(
    P0: np.ndarray,  # noqa: N803
    F: np.ndarray,  # noqa: N803
    Q: np.ndarray,  # noqa: N803
    informations: Sequence[np.ndarray | None],
) -> np.ndarray:
    """PCRB of a fixed-dimension model over ``K = len(informations)`` steps.

    ``J_0 = P0^-1 + I_0`` and ``J_k = (Q + F J_{k-1}^-1 F^T)^-1 + I_k``.

    Parameters
    ----------
    P0 : array_like, shape (n, n)
        Prior covariance of the state at step 0.
    F, Q : array_like, shape (n, n) or (K - 1, n, n)
        Transition and process noise, constant or per step (``F[k]`` maps step ``k`` to
        ``k + 1``).
    informations : sequence of array_like (n, n) or None
        Measurement information ``E[H_k^T R_k^-1 H_k]`` at each step (``None``: no
        measurement).

    Returns
    -------
    numpy.ndarray, shape (K, n, n)
        The bounds ``J_k^-1``.
    """
    p0 = _square(P0, "P0")
    n = p0.shape[0]
    k_steps = len(informations)
    f_all = np.asarray(F, dtype=float)
    q_all = np.asarray(Q, dtype=float)
    for name, arr in (("F", f_all), ("Q", q_all)):
        if arr.shape not in ((n, n), (max(k_steps - 1, 0), n, n)):
            raise GeometryError(
                f"{name} must be ({n}, {n}) or ({k_steps - 1}, {n}, {n}); got {arr.shape}"
            )
    out = np.empty((k_steps, n, n))
    j = _spd_inverse(p0, "P0")
    for k, info in enumerate(informations):
        if k == 0:
            if info is not None:
                j = j + _square(info, "information", n)
        else:
            f = f_all if f_all.ndim == 2 else f_all[k - 1]
            q = q_all if q_all.ndim == 2 else q_all[k - 1]
            j = pcrb_step(j, f, q, info)
        out[k] = _spd_inverse(j, "J")
    return out


def crater_pcrb(
    camera_positions_m: np.ndarray,
    attitudes: np.ndarray,
    observations: Sequence[Sequence[tuple[Any, ...]]],
    dt_s: float | np.ndarray,
    P0: np.ndarray,  # noqa: N803
    camera: Camera,
    config: EKFConfig | None = None,
) -> PCRBResult:
    """PCRB of the crater EKF's camera state along a true trajectory.

    Parameters
    ----------
    camera_positions_m : array_like, shape (K, 3)
        True camera positions at the frames, MCMF (m).
    attitudes : array_like, shape (K, 3, 3)
        MCMF -> camera rotations at the frames.
    observations : sequence of K sequences
        For each frame, the craters measured in it as tuples ``(catalog_id, true_position_m
        (3,) MCMF m[, prior_covariance_m2 (3, 3)])``. The prior covariance (the catalog
        uncertainty) defaults to ``config``'s horizontal and vertical sigmas; the one given at
        a crater's first observation is used.
    dt_s : float or array_like, shape (K - 1,)
        Time between consecutive frames (s).
    P0 : array_like, shape (6, 6)
        Covariance of the initial camera state ``[V, X]`` (the filter's ``P0``).
    camera : Camera
    config : EKFConfig, optional
        ``accel_sigma_m_s2``, ``pixel_sigma_px`` and the default feature sigmas are used.

    Returns
    -------
    PCRBResult
        Bound on the camera covariance after each frame's measurements.

    Notes
    -----
    A frame without measurements gives exactly ``F P F^T + Q`` (no inversion round trip).
    The attitudes are the true ones: the bound's attitude error is ``config``'s model.
    """
    cfg = EKFConfig() if config is None else config
    pos = np.asarray(camera_positions_m, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0 or not np.all(np.isfinite(pos)):
        raise GeometryError(
            f"camera_positions_m must be a finite (K, 3) array, K >= 1; got {pos.shape}"
        )
    k_frames = len(pos)
    att = np.asarray(attitudes, dtype=float)
    if att.shape != (k_frames, 3, 3) or not np.all(np.isfinite(att)):
        raise GeometryError(f"attitudes must be a finite ({k_frames}, 3, 3) array; got {att.shape}")
    if len(observations) != k_frames:
        raise GeometryError(
            f"observations must list the craters of each of the {k_frames} frames; "
            f"got {len(observations)}"
        )
    dts = np.broadcast_to(np.asarray(dt_s, dtype=float), (max(k_frames - 1, 0),))
    if not np.all(np.isfinite(dts)) or np.any(dts < 0):
        raise GeometryError("dt_s must be finite and >= 0 s")
    p0 = np.asarray(P0, dtype=float)
    if p0.shape != (_NC, _NC):
        raise GeometryError(f"P0 must be 6x6; got {p0.shape}")
    _spd_inverse(p0, "P0")
    r_var = cfg.measurement_sigma(camera) ** 2
    att_b = cfg.attitude_bias_sigma_rad > 0
    att_n = cfg.attitude_noise_sigma_rad > 0
    f0 = _NC + (3 if att_b else 0)  # first feature index (after the attitude-bias states)

    frames: list[list[tuple[Hashable, np.ndarray, np.ndarray | None]]] = []
    last: dict[Hashable, int] = {}
    for k, obs in enumerate(observations):
        items = []
        for o in obs:
            o = tuple(o)
            if len(o) not in (2, 3):
                raise GeometryError(
                    "each observation must be (catalog_id, true_position_m[, prior_cov]); "
                    f"got {o!r}"
                )
            cid = o[0]
            xf = np.asarray(o[1], dtype=float).reshape(-1)
            if xf.shape != (3,) or not np.all(np.isfinite(xf)):
                raise GeometryError(f"crater {cid!r}: true_position_m must be 3 finite numbers")
            cov = None if len(o) == 2 or o[2] is None else np.asarray(o[2], dtype=float)
            items.append((cid, xf, cov))
            last[cid] = k
        ids = [i[0] for i in items]
        if len(set(ids)) != len(ids):
            raise GeometryError(f"frame {k}: a crater is listed more than once")
        frames.append(items)

    cov_out = np.empty((k_frames, _NC, _NC))
    n_feat = np.zeros(k_frames, dtype=int)
    p = p0.copy()  # covariance J^-1 of the current state [V, X, (b,) features...]
    if att_b:
        p = np.zeros((f0, f0))
        p[:_NC, :_NC] = p0
        p[_NC:, _NC:] = cfg.attitude_bias_sigma_rad ** 2 * np.eye(3)
    slot: dict[Hashable, int] = {}  # crater -> feature number in the current state
    for k in range(k_frames):
        if k > 0:
            f, q = propagation_matrices(dts[k - 1], cfg.accel_sigma_m_s2)
            n = p.shape[0]
            f_full = np.eye(n)
            f_full[:_NC, :_NC] = f
            q_full = np.zeros((n, n))
            q_full[:_NC, :_NC] = q
            p = f_full @ p @ f_full.T + q_full  # = (Q + F J^-1 F^T)
            p = 0.5 * (p + p.T)
        items = frames[k]
        if items:
            j = _spd_inverse(p, "the predicted bound covariance")  # (Q + F J^-1 F^T)^-1
            for cid, xf, cov in items:
                if cid not in slot:
                    pf = (
                        cov
                        if cov is not None
                        else feature_prior_covariance(
                            xf, cfg.feature_sigma_horizontal_m, cfg.feature_sigma_vertical_m
                        )
                    )
                    n = j.shape[0]
                    j_new = np.zeros((n + 3, n + 3))
                    j_new[:n, :n] = j
                    j_new[n:, n:] = _spd_inverse(pf, f"prior covariance of crater {cid!r}")
                    j = j_new
                    slot[cid] = (n - f0) // 3
            xc = pos[k]
            rel = np.array([xf for _, xf, _ in items]) - xc
            _, a_mat, depth = measurement_model(att[k], rel)
            if np.any(depth <= 0):
                bad = [items[i][0] for i in np.flatnonzero(depth <= 0)]
                raise GeometryError(f"frame {k}: craters {bad!r} are behind the camera")
            if att_b or att_n:
                _add_frame_information(j, items, slot, a_mat,
                                       attitude_jacobian(att[k], a_mat, rel), r_var, cfg, f0)
            else:
                for (cid, _, _), a in zip(items, a_mat, strict=True):
                    info = a.T @ a / r_var  # 3x3 block of H^T R^-1 H for d = X_F - X_c
                    c = slice(3, 6)
                    fs = slice(_NC + 3 * slot[cid], _NC + 3 * slot[cid] + 3)
                    j[c, c] += info
                    j[fs, fs] += info
                    j[c, fs] -= info
                    j[fs, c] -= info
            p = _spd_inverse(j, "J")
        cov_out[k] = p[:_NC, :_NC]
        n_feat[k] = len(slot)
        gone = [cid for cid in slot if last[cid] == k]
        if gone:
            drop = {slot[c] for c in gone}
            order = sorted(slot, key=slot.get)
            keep = [c for c in order if slot[c] not in drop]
            idx = np.concatenate(
                [np.arange(f0)] + [f0 + 3 * slot[c] + np.arange(3) for c in keep]
            ).astype(np.intp)
            p = p[np.ix_(idx, idx)]
            slot = {c: i for i, c in enumerate(keep)}

    pos_var = np.trace(cov_out[:, 3:, 3:], axis1=1, axis2=2)
    vel_var = np.trace(cov_out[:, :3, :3], axis1=1, axis2=2)
    return PCRBResult(
        covariance=cov_out,
        position_rms_m=np.sqrt(pos_var),
        velocity_rms_m_s=np.sqrt(vel_var),
        n_features=n_feat,
    )


def _add_frame_information(j, items, slot, a_mat, d_mat, r_var, cfg, f0) -> None:
    """Add one frame's ``H^T R_frame^-1 H`` to ``j`` (in place) when the attitude is uncertain:
    ``H`` has ``-A_i`` on the camera position, ``A_i`` on crater ``i`` and (bias states)
    ``D_i`` on the bias; ``R_frame = r_var I + D sigma_n^2 D^T``."""
    m = len(items)
    cols = [np.arange(3, 6)] + [f0 + 3 * slot[cid] + np.arange(3) for cid, _, _ in items]
    if f0 > _NC:
        cols.append(np.arange(_NC, _NC + 3))
    cols = np.concatenate(cols)
    h = np.zeros((2 * m, len(cols)))
    for i in range(m):
        h[2 * i:2 * i + 2, :3] = -a_mat[i]
        h[2 * i:2 * i + 2, 3 + 3 * i:6 + 3 * i] = a_mat[i]
    dd = d_mat.reshape(2 * m, 3)
    if f0 > _NC:
        h[:, 3 + 3 * m:] = dd
    r = r_var * np.eye(2 * m) + cfg.attitude_noise_sigma_rad ** 2 * (dd @ dd.T)
    info = h.T @ _spd_inverse(r, "the frame's measurement covariance") @ h
    j[np.ix_(cols, cols)] += 0.5 * (info + info.T)


def _square(a: Any, name: str, n: int | None = None) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or (n is not None and m.shape[0] != n):
        want = f"({n}, {n})" if n is not None else "square"
        raise GeometryError(f"{name} must be {want}; got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise GeometryError(f"{name} must be finite (no NaN or inf)")
    return m


def _spd_inverse(a: np.ndarray, name: str) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix through its Cholesky factor."""
    m = 0.5 * (a + a.T)
    try:
        cf = cho_factor(m, lower=True, check_finite=False)
    except LinAlgError as exc:
        raise GeometryError(f"{name} must be symmetric positive definite") from exc
    inv = cho_solve(cf, np.eye(m.shape[0]), check_finite=False)
    return 0.5 * (inv + inv.T)
