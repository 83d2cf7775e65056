"""benchmarks/tune_filter.py: the choice rule, the grid options and the package file it writes."""

import json

import pytest
from benchmarks import tune_filter

from lunanet.errors import ConfigError


def _row(p, m, err):
    return {"pixel_sigma_factor": p, "catalog_error_factor": m, "final_pos_err_m_mean": err}


def test_choose_takes_the_least_error_and_breaks_ties_towards_no_tuning():
    rows = [_row(1.0, 1.0, 150.0), _row(2.0, 0.5, 120.0), _row(1.5, 0.5, 130.0)]
    assert tune_filter.choose(rows) is rows[1]
    tie = [_row(2.0, 0.25, 100.0), _row(1.0, 0.25, 100.05), _row(3.0, 0.25, 99.99)]
    assert tune_filter.choose(tie) is tie[1]


@pytest.mark.parametrize("text", ["", "a,b", "0,1", "1,11", "-1", "nan"])
def test_bad_grid_options_are_refused(text):
    with pytest.raises(ConfigError, match="--pixel-factors"):
        tune_filter._floats(text, "--pixel-factors")


def test_first_seed_may_not_reach_the_monte_carlo_seeds(tmp_path):
    with pytest.raises(ConfigError, match="first-seed"):
        tune_filter.main(["--cache", str(tmp_path), "--first-seed", "0"])


def test_package_file_keeps_other_entries_and_records_provenance(tmp_path):
    path = tmp_path / "filter_tuning.json"
    path.write_text(json.dumps({"about": "x", "detectors": {"trinary": {"real": {
        "pixel_sigma_factor": 1.0, "catalog_error_factor": 0.25, "provenance": {}}}}}))
    chosen = dict(_row(2.0, 0.5, 120.0))
    result = {"command": "python -m benchmarks.tune_filter --world synthetic", "date": "d",
              "world": "synthetic", "seeds": [1003], "frames_per_trajectory": 120,
              "result": "r.json",
              "by_detector": {"lunanet": {"chosen": chosen, "untuned": _row(1, 1, 150.0),
                                          "weights_sha256": "abc"}}}
    tune_filter.write_package_data(path, result)
    table = json.loads(path.read_text())
    assert table["detectors"]["trinary"]["real"]["catalog_error_factor"] == 0.25
    e = table["detectors"]["lunanet"]["synthetic"]
    assert (e["pixel_sigma_factor"], e["catalog_error_factor"]) == (2.0, 0.5)
    assert e["provenance"]["weights_sha256"] == "abc" and e["provenance"]["seeds"] == [1003]
