"""A closed-loop trial without images: the truth detector on the world's projected rims.

:func:`fast_trial` flies the trajectory of :class:`lunanet.sim.trial.TrajectorySetup` (the same
orbit, IMU noise and filter start as :func:`lunanet.sim.trial.run_trial` for that seed) with
the truth detector (:class:`lunanet.detect.truth.TruthDetector`: the frame's true rim ellipses,
:func:`lunanet.sim.truth.synthetic_truth`-style, with injected Gaussian centre noise, dropped
rims and false detections), so no frame is rendered: a 120-frame trajectory costs about a
second instead of about a minute. It is what the error budget and the consistency benchmarks
vary one factor at a time (``benchmarks/bench_budget.py``, ``benchmarks/bench_nees.py``).

The navigator is configured exactly as a trial's (:meth:`TrajectorySetup.navigator_config`
with ``detector="truth"``: its noise figures from ``[filter]``, else the truth detector's own
noise), unless ``navigator_config`` is given. The bound
(:func:`lunanet.nav.bounds.crater_pcrb`) is evaluated at the true crater positions of the
correctly identified, fused craters, with the filter's own priors and noise, as in a trial.

``accel``: the IMU the filter is fed. ``"point"`` is the trial's (the true acceleration at
the start of each frame interval plus noise); ``"interval"`` is an integrating IMU's (the
mean acceleration over the interval, ``(v_k - v_{k-1}) / dt``, plus the same noise), for which
the filter's constant-acceleration propagation is exact in velocity.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lunanet import camera as cm
from lunanet.catalog import footprint_cone
from lunanet.detect.truth import TruthDetector
from lunanet.errors import ConfigError
from lunanet.nav.bounds import crater_pcrb
from lunanet.nav.ekf import feature_prior_covariance
from lunanet.nav.navigator import Navigator, NavigatorConfig
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig
from lunanet.sim.trial import TrajectorySetup, navigation_catalog

__all__ = ["ACCEL_MODELS", "fast_trial", "frame_truth"]

ACCEL_MODELS = ("point", "interval")
_MATCH, _TRUTH_DET = 6, 5  # the random streams of lunanet.sim.trial (same draws)


def frame_truth(world: Any, camera: cm.Camera, pose: cm.Pose, *, min_radius_px: float = 2.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True rim ellipses (M, 5) px, catalog ids (M,) and true centres (M, 3) MCMF m of the
    world's craters whose centre is in the image (no rendering; synthetic world)."""
    up, half = footprint_cone(camera, pose)
    gsd = camera.ground_sample_m(pose.altitude_m)
    tc = world.craters_in_cone(up, half * 1.05, min_radius_m=0.5 * min_radius_px * gsd)
    ell = cm.project_craters(camera, pose, tc.center_m, tc.radius_m)
    ok = np.isfinite(ell[:, 0])
    with np.errstate(invalid="ignore"):
        ok &= np.sqrt(ell[:, 2] * ell[:, 3]) >= min_radius_px
        ok &= (ell[:, 0] >= -0.5) & (ell[:, 0] <= camera.width - 0.5)
        ok &= (ell[:, 1] >= -0.5) & (ell[:, 1] <= camera.height - 0.5)
    return ell[ok], np.asarray(tc.catalog_id, dtype=int)[ok], np.asarray(tc.center_m)[ok]


def fast_trial(
    config: ScenarioConfig,
    seed: int,
    *,
    truth_kwargs: dict | None = None,
    navigator_config: NavigatorConfig | None = None,
    accel: str = "point",
    label: str = "truth",
) -> TrialResult:
    """One trajectory flown with the truth detector, no images (see the module docstring).

    Parameters
    ----------
    config : ScenarioConfig
        The scenario; its world must be ``"synthetic"``.
    seed : int
        Trajectory seed (the same trajectory as ``run_trial(config, ..., seed)``).
    truth_kwargs : dict, optional
        Options of :class:`TruthDetector` (``noise_px``, ``false_fraction``, ...).
    navigator_config : NavigatorConfig, optional
        Default: the trial's, ``TrajectorySetup.navigator_config("truth")``.
    accel : {"point", "interval"}
        The IMU model (module docstring).
    label : str
        The ``detector`` name recorded in the result.

    Raises
    ------
    ConfigError
        A real world, or an unknown ``accel``.
    """
    if config.world.kind != "synthetic":
        raise ConfigError("fast_trial runs in the synthetic world only (world = \"synthetic\")")
    if accel not in ACCEL_MODELS:
        raise ConfigError(f"accel must be one of {ACCEL_MODELS}; got {accel!r}")
    t_start = time.perf_counter()
    setup = TrajectorySetup(config, seed)
    cam, world, tr = setup.camera, setup.world, setup.trajectory
    cat = navigation_catalog(world)
    det = TruthDetector(**(truth_kwargs or {}))
    cfg = setup.navigator_config("truth") if navigator_config is None else navigator_config
    nav = Navigator(cam, cat, None, cfg, position=setup.x0_position,
                    velocity=setup.x0_velocity,
                    seed=int(np.random.default_rng([seed, _MATCH]).integers(2**31)))
    noise = setup.accel_measured - tr.acceleration
    n = config.frames
    pos_err, vel_err = np.zeros((n, 3)), np.zeros((n, 3))
    pos_sig, vel_sig = np.zeros((n, 3)), np.zeros((n, 3))
    nees = np.zeros(n)
    detected = np.zeros(n, dtype=np.int64)
    matched = np.zeros(n, dtype=np.int64)
    false = np.zeros(n, dtype=np.int64)
    tracks: dict[int, int] = {}
    bound_obs: list[list[tuple]] = []
    sigma_h = (None if cfg.catalog_error is None
               else cfg.catalog_error.catalog_sigma_m(world.catalog))
    sv = cfg.ekf.feature_sigma_vertical_m
    for k, pose in enumerate(setup.poses):
        if k == 0:
            u = np.zeros(3)
        elif accel == "interval":
            u = (tr.velocity[k] - tr.velocity[k - 1]) / config.dt_s + noise[k - 1]
        else:
            u = setup.accel_measured[k - 1]
        ell, cid, centers = frame_truth(world, cam, pose)
        tseed = int(np.random.default_rng([seed, _TRUTH_DET, k]).integers(2**31))
        found, origin = det.detect_truth(ell, seed=tseed, width=cam.width, height=cam.height)
        est = nav.step(None, u, config.dt_s if k > 0 else 0.0, pose.R, detections=found)
        pos_err[k] = est.position - tr.position[k]
        vel_err[k] = est.velocity - tr.velocity[k]
        pos_sig[k], vel_sig[k] = est.position_sigma_m, est.velocity_sigma_m_s
        e = np.concatenate([vel_err[k], pos_err[k]])
        nees[k] = float(e @ np.linalg.solve(est.covariance, e))
        detected[k] = len(found)
        accepted = set(est.accepted_ids)
        matched[k] = len(accepted)
        obs = []
        for m in est.matches:
            c = int(m.catalog_id)
            if c not in accepted:
                continue
            tracks[c] = tracks.get(c, 0) + 1
            o = int(origin[m.detection_index])
            if o < 0 or cid[o] != c:
                false[k] += 1
                continue
            prior = None if sigma_h is None else feature_prior_covariance(centers[o],
                                                                          sigma_h[c], sv)
            obs.append((c, centers[o], prior))
        bound_obs.append(obs)
    bound = crater_pcrb(tr.position, np.stack([p.R for p in setup.poses]), bound_obs,
                        config.dt_s, cfg.initial_covariance(), cam, cfg.ekf)
    return TrialResult(
        detector=label, brightness=1.0, seed=int(seed), init=config.init, t=tr.t.copy(),
        position_error_m=pos_err, velocity_error_m_s=vel_err, position_sigma_m=pos_sig,
        velocity_sigma_m_s=vel_sig, nees=nees, craters_detected=detected,
        craters_matched=matched, false_matches=false, wrong_identity_matches=false.copy(),
        track_lengths=np.array(sorted(tracks.values()), dtype=np.int64),
        bound_position_rms_m=bound.position_rms_m.copy(),
        bound_velocity_rms_m_s=bound.velocity_rms_m_s.copy(),
        elapsed_s=time.perf_counter() - t_start,
        meta={"world": "synthetic", "alt_km": float(setup.initial_conditions.alt_km),
              "accel": accel, "truth_detector": {k: getattr(det, k) for k in (
                  "noise_px", "axis_noise_px", "drop_fraction", "false_fraction")}},
    )
