"""Report of a Monte Carlo run: summary.json, the paper's tables, figures, report.html."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from doubles import synthetic_trial
from lunanet.errors import ConfigError
from lunanet.report import (
    PAPER,
    build_summary,
    craters_table,
    summarize_runs,
    track_length_table,
    write_report,
)
from lunanet.sim.montecarlo import run_montecarlo
from lunanet.sim.persistence import RunStore
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import load_config

CONTRACT_KEYS = {"detector", "brightness", "trajectories", "final_position_error_m_mean",
                 "final_velocity_error_m_s_mean", "mean_track_length", "craters_per_trajectory",
                 "craters_per_frame", "false_match_rate"}
PNG = b"\x89PNG\r\n\x1a\n"


def _cfg(**kw):
    base = dict(trajectories=3, frames=20, detectors=("lunanet", "trinary"),
                brightness=(0.7, 1.0, 1.3))
    return load_config(**{**base, **kw})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    run = run_montecarlo(_cfg(), out, trial_fn=synthetic_trial, progress=False)
    report = write_report(out)
    return out, run, report


def _hand_trial(detector, seed, final_pos, final_vel, tracks, matched, false):
    """A 3-frame trial whose final errors lie along x with the given norms."""
    f = 3
    pos = np.zeros((f, 3))
    vel = np.zeros((f, 3))
    pos[-1, 0], vel[-1, 0] = final_pos, final_vel
    return TrialResult(
        detector=detector, brightness=1.0, seed=seed, init="truth",
        t=np.arange(f) * 2.5, position_error_m=pos, velocity_error_m_s=vel,
        position_sigma_m=np.ones((f, 3)), velocity_sigma_m_s=np.ones((f, 3)),
        nees=np.full(f, 2.0 + seed), craters_detected=np.array(matched) + 1,
        craters_matched=np.array(matched), false_matches=np.array(false),
        wrong_identity_matches=np.zeros(len(false), dtype=np.int64),
        track_lengths=np.array(tracks), bound_position_rms_m=np.full(f, 0.5),
        bound_velocity_rms_m_s=np.full(f, 0.05),
    )


def test_trials_without_an_estimate_are_counted_apart():
    """A lost start that never identified a frame has NaN errors: the means are None (as for a
    diverged trial), the trials without an estimate are counted, the means over the others
    are given apart, and the summary stays JSON-safe."""
    lost = _hand_trial("trinary", 2, np.nan, np.nan, [1], [0, 0, 0], [0, 0, 0])
    lost = TrialResult(**{**lost.__dict__, "nees": np.full(3, np.nan)})
    trials = [_hand_trial("trinary", 0, 1.0, 0.1, [2], [2, 2, 2], [0, 0, 0]),
              _hand_trial("trinary", 1, 3.0, 0.3, [6], [1, 2, 3], [0, 0, 0]), lost]
    (tr,) = summarize_runs(trials)
    assert tr["trajectories"] == 3 and tr["trajectories_without_estimate"] == 1
    assert tr["final_position_error_m_mean"] is None
    assert tr["final_position_error_m_mean_with_estimate"] == pytest.approx(2.0)
    assert tr["nees_mean"] == pytest.approx(2.5)
    json.dumps(tr, allow_nan=False)
    (none,) = summarize_runs([lost])
    assert none["trajectories_without_estimate"] == 1
    assert none["final_position_error_m_mean"] is None


def test_summary_numbers_by_hand():
    trials = [
        _hand_trial("trinary", 0, 1.0, 0.1, [2, 4], [2, 2, 2], [0, 1, 0]),
        _hand_trial("trinary", 1, 3.0, 0.3, [6], [1, 2, 3], [0, 0, 0]),
        _hand_trial("lunanet", 1, 0.5, 0.06, [10, 12, 14], [3, 3, 3], [0, 0, 0]),
        _hand_trial("lunanet", 0, 0.3, 0.04, [8], [1, 1, 1], [0, 0, 0]),
    ]
    runs = summarize_runs(trials)
    assert [(r["detector"], r["brightness"]) for r in runs] == [("lunanet", 1.0),
                                                                 ("trinary", 1.0)]
    ln, tr = runs
    assert CONTRACT_KEYS <= set(ln)
    assert tr["trajectories"] == 2
    assert tr["final_position_error_m_mean"] == pytest.approx(2.0)
    assert tr["final_position_error_m_std"] == pytest.approx(1.0)
    assert tr["final_position_error_m_rms"] == pytest.approx(np.sqrt(5.0))
    assert tr["final_velocity_error_m_s_mean"] == pytest.approx(0.2)
    assert tr["mean_track_length"] == pytest.approx((3.0 + 6.0) / 2)  # mean of per-trial means
    assert ln["mean_track_length"] == pytest.approx((12.0 + 8.0) / 2)
    assert tr["craters_per_trajectory"] == pytest.approx(1.5)
    assert ln["craters_per_trajectory"] == pytest.approx(2.0)
    assert tr["craters_per_frame"] == pytest.approx(2.0)
    assert tr["false_match_rate"] == pytest.approx(1 / 12)  # pooled: 1 false in 12 matches
    assert tr["nees_mean"] == pytest.approx(2.5)
    assert tr["final_position_bound_m_mean"] == pytest.approx(0.5)
    cfg = load_config(trajectories=2, frames=3, detectors=("lunanet", "trinary"),
                      brightness=(1.0,))
    summary = build_summary(cfg, trials)
    (cmp,) = summary["comparisons"]
    assert cmp["position_error_ratio"] == pytest.approx(0.4 / 2.0)
    assert cmp["velocity_error_ratio"] == pytest.approx(0.05 / 0.2)
    assert cmp["position_target_met"] is True and cmp["velocity_target_met"] is True
    json.dumps(summary, allow_nan=False)


def test_summary_json_contract(run_dir):
    out, run, report = run_dir
    data = json.loads((out / "summary.json").read_text())
    assert data == report.summary
    assert len(data["runs"]) == 2 * 3
    for r in data["runs"]:
        assert CONTRACT_KEYS <= set(r), CONTRACT_KEYS - set(r)
        assert r["trajectories"] == 3
    assert [(r["detector"], r["brightness"]) for r in data["runs"]] == [
        (d, b) for d in ("lunanet", "trinary") for b in (0.7, 1.0, 1.3)]
    assert data["config_digest"] == run.config.digest() and data["trials"] == 18
    assert data["paper"]["lunanet"]["final_position_error_m"] == 0.53
    assert [c["brightness"] for c in data["comparisons"]] == [0.7, 1.0, 1.3]
    # the numbers are those of the trials
    ln = [t for t in run.trials if t.detector == "lunanet" and t.brightness == 1.3]
    r = next(r for r in data["runs"] if r["detector"] == "lunanet" and r["brightness"] == 1.3)
    assert r["final_position_error_m_mean"] == pytest.approx(
        np.mean([t.final_position_error_m for t in ln]), rel=1e-12)
    assert r["craters_per_trajectory"] == pytest.approx(
        np.mean([t.distinct_craters for t in ln]))


def test_paper_tables(run_dir):
    _, _, report = run_dir
    runs = report.summary["runs"]
    tl = track_length_table(runs)
    assert tl.columns == ("detector", "brightness 0.7", "brightness 1.0", "brightness 1.3",
                          "paper")
    assert [row[0] for row in tl.rows] == ["lunanet", "trinary"]
    assert tl.rows[0][-1] == "13" and tl.rows[1][-1] == "5-7"
    r = next(r for r in runs if r["detector"] == "trinary" and r["brightness"] == 0.7)
    assert tl.rows[1][1] == f"{r['mean_track_length']:.1f} ± {r['mean_track_length_std']:.1f}"
    ct = craters_table(runs)
    assert ct.rows[0][-1] == "16-19" and ct.rows[1][-1] == "16-29"
    text = tl.to_text()
    assert "Average length of detection" in text and "5-7" in text
    md = (run_dir[0] / "tables.md").read_text()
    assert "Average number of craters detected" in md and "| lunanet |" in md


def test_figures_written_and_embedded(run_dir):
    out, _, report = run_dir
    names = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert names == ["brightness.png", "craters.png", "errors_lunanet.png", "errors_trinary.png",
                     "final_errors.png"]
    page = report.html_path.read_text()
    embedded = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(embedded) == len(names)
    on_disk = {(out / "figures" / n).read_bytes() for n in names}
    decoded = {base64.b64decode(e) for e in embedded}
    assert decoded == on_disk and all(d.startswith(PNG) for d in decoded)
    assert all(len(d) > 20_000 for d in decoded)  # real plots, not empty canvases


def test_html_is_self_contained_and_complete(run_dir):
    out, run, report = run_dir
    page = report.html_path.read_text()
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert not re.search(r"(src|href)=['\"]?(https?:|//|file:)", page)  # nothing external
    assert "<link" not in page and "<script" not in page
    for number in ("0.53", "1.33", "0.09", "0.12", "16-19", "16-29", "5-7"):
        assert number in page, number
    assert "Average length of detection" in page and "Average number of craters" in page
    assert "paper Fig. 3" in page and "paper Fig. 5" in page
    assert f"frames = {run.config.frames}" in page  # the config is shown
    assert "synthetic" in page  # made from synthetic trials, and says so


def test_summary_identical_after_interrupted_and_resumed_run(tmp_path, run_dir):
    ref_out = run_dir[0]
    calls = []

    def interrupting(cfg, detector, brightness, seed):
        if len(calls) == 8:
            raise KeyboardInterrupt
        calls.append(1)
        return synthetic_trial(cfg, detector, brightness, seed)

    with pytest.raises(KeyboardInterrupt):
        run_montecarlo(_cfg(), tmp_path, trial_fn=interrupting, progress=False)
    run = run_montecarlo(_cfg(), tmp_path, trial_fn=synthetic_trial, workers=2, progress=False)
    assert run.resumed == 6
    write_report(tmp_path, config=run.config, trials=run.trials)
    assert (tmp_path / "summary.json").read_bytes() == (ref_out / "summary.json").read_bytes()
    assert (tmp_path / "tables.md").read_bytes() == (ref_out / "tables.md").read_bytes()


def test_report_of_incomplete_or_foreign_folder(tmp_path):
    with pytest.raises(ConfigError, match="not a Monte Carlo run folder"):
        write_report(tmp_path)
    cfg = _cfg(trajectories=1, frames=5)
    store = RunStore(tmp_path / "r", cfg)
    store.save(synthetic_trial(cfg, "lunanet", 1.0, 0))
    with pytest.raises(ConfigError, match="incomplete"):
        write_report(tmp_path / "r")


def test_single_detector_single_brightness(tmp_path):
    cfg = _cfg(trajectories=2, frames=6, detectors=("trinary",), brightness=(1.3,))
    run = run_montecarlo(cfg, tmp_path, trial_fn=synthetic_trial, progress=False)
    report = write_report(tmp_path, config=cfg, trials=run.trials)
    names = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert "brightness.png" not in names and "errors_trinary.png" in names
    assert report.summary["standard_brightness"] == 1.3
    assert report.summary["comparisons"] == []
    assert PAPER["trinary"]["final_position_error_m"] == 1.33


def test_diverged_trial_gives_none_not_a_crash(tmp_path):
    good = _hand_trial("lunanet", 0, 0.3, 0.04, [8], [1, 1, 1], [0, 0, 0])
    bad = _hand_trial("lunanet", 1, np.nan, np.nan, [8], [1, 1, 1], [0, 0, 0])
    cfg = load_config(trajectories=2, frames=3, detectors=("lunanet",), brightness=(1.0,))
    report = write_report(tmp_path, config=cfg, trials=[good, bad])
    (run,) = report.summary["runs"]
    assert run["final_position_error_m_mean"] is None  # JSON null, not NaN
    assert json.loads((tmp_path / "summary.json").read_text())["runs"][0][
        "final_position_error_m_mean"] is None
    assert "n/a" in report.tables[0].to_text()
