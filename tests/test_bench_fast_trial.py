"""The image-free closed loop (lunanet.sim.fast_trial) and its consistency with exact noise."""

from __future__ import annotations

import numpy as np
import pytest
from benchmarks.fast_trial import fast_trial
from scipy.stats import chi2

from lunanet.errors import ConfigError
from lunanet.sim.scenario import load_config
from lunanet.sim.trial import TrajectorySetup


def _cfg(**kw):
    return load_config(world="synthetic", init="perturbed", detectors=("truth",),
                       brightness=(1.0,), **kw)


def test_fast_trial_flies_the_trial_trajectory_deterministically():
    cfg = _cfg(frames=6)
    a, b = fast_trial(cfg, 3), fast_trial(cfg, 3)
    np.testing.assert_array_equal(a.position_error_m, b.position_error_m)
    setup = TrajectorySetup(cfg, 3)  # the trial's orbit, for the same seed
    np.testing.assert_array_equal(a.t, setup.trajectory.t)
    assert a.meta["alt_km"] == setup.initial_conditions.alt_km
    assert a.craters_matched.sum() > 0 and np.all(np.isfinite(a.nees))
    assert a.bound_position_rms_m[-1] < a.bound_position_rms_m[0]
    with pytest.raises(ConfigError, match="synthetic"):
        fast_trial(load_config(world="real", frames=3, detectors=("truth",)), 0)
    with pytest.raises(ConfigError, match="accel"):
        fast_trial(cfg, 0, accel="magic")


@pytest.mark.slow
def test_closed_loop_fed_the_noise_it_assumes_is_consistent_over_time():
    """Truth detector, its own centre noise told to the filter, catalog error drawn from the
    prior the filter is given: the run-mean NEES stays in its 95 % interval on most frames."""
    cfg = _cfg(frames=30)
    runs = 8
    nees = np.array([fast_trial(cfg, 100 + s, truth_kwargs={"false_fraction": 0.0}).nees
                     for s in range(runs)])
    mean = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    assert np.mean((mean >= lo) & (mean <= hi)) >= 0.8, np.round(mean, 2)
