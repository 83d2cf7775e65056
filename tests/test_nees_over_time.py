"""benchmarks/nees_over_time.py on made-up run folders with known NEES."""

import numpy as np
import pytest
from benchmarks.nees_over_time import nees_over_time

from lunanet.errors import ConfigError


def _run(tmp_path, scale, n=20, frames=200, seed=0):
    rng = np.random.default_rng(seed)
    trials = tmp_path / "trials"
    trials.mkdir()
    for s in range(n):
        np.savez(trials / f"lunanet__b1p0__s{s:06d}.npz", nees=scale * rng.chisquare(6, frames))
    np.savez(trials / "lunanet__b1p0__s000099.npz", nees=np.full(frames, 1e6))  # beyond n
    return tmp_path


def test_a_consistent_filter_is_inside_on_most_frames(tmp_path):
    (row,) = nees_over_time(_run(tmp_path, 1.0), trajectories=20)
    assert row["trajectories"] == 20 and row["frames"] == 199
    assert row["inside_fraction"] > 0.9
    assert row["mean_nees"] == pytest.approx(6.0, rel=0.05)


def test_an_overconfident_filter_is_above(tmp_path):
    (row,) = nees_over_time(_run(tmp_path, 2.0), trajectories=20)
    assert row["above_fraction"] > 0.95 and row["inside_fraction"] < 0.05


def test_a_folder_without_trials_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="no Monte Carlo trials"):
        nees_over_time(tmp_path)
