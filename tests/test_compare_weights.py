"""benchmarks/compare_weights.py: scoring of merged pyramid levels and its option errors."""

import numpy as np
import pytest
from benchmarks import compare_weights
from benchmarks.choose_scales import score_setting

from lunanet.detect.postprocess import PostprocessConfig
from lunanet.errors import ConfigError


def test_a_crater_found_only_on_a_coarse_level_counts_for_the_pyramid_alone():
    truth = np.array([[100.0, 100.0, 30.0, 30.0, 0.0], [40.0, 40.0, 6.0, 6.0, 0.0]])
    cid = np.array([1, 2])
    levels = {1.0: [truth[1]], 0.5: [truth[0]], 0.25: []}
    recs = [(levels, truth, cid, (256, 256))]
    cfg = PostprocessConfig()
    single = score_setting(recs, (1.0,), 12.0, cfg)
    pyramid = score_setting(recs, (1.0, 0.5, 0.25), 12.0, cfg)
    assert single["recall"] == pytest.approx(0.5) and single["precision"] == pytest.approx(1.0)
    assert pyramid["recall"] == pytest.approx(1.0) and pyramid["precision"] == pytest.approx(1.0)


def test_a_missing_weights_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no weights file"):
        compare_weights.main(["--weights", str(tmp_path / "none.pt")])


def test_bad_flip_counts_are_clear_errors():
    with pytest.raises(ConfigError, match="--flips: comma-separated whole numbers"):
        compare_weights.main(["--flips", "1,two"])
    with pytest.raises(ConfigError, match="flips must be one of"):
        compare_weights.main(["--flips", "3"])
