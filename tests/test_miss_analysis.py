"""benchmarks/miss_analysis.py: the rim response tells a drawn rim from an unseen one."""

import cv2
import numpy as np
import pytest
from benchmarks import miss_analysis
from benchmarks.miss_analysis import rim_response

from lunanet.errors import ConfigError


def _ring_map(x, y, r, arc_deg=360):
    prob = np.zeros((128, 128), np.float32)
    cv2.ellipse(prob, (x, y), (r, r), 0, 0, arc_deg, 1.0, 2)
    return prob


def test_a_drawn_ring_responds_fully_a_blank_map_not_at_all():
    e = np.array([[64.0, 64.0, 20.0, 20.0, 0.0]])
    assert rim_response(_ring_map(64, 64, 20), e, 0.5)[0] == pytest.approx(1.0)
    assert rim_response(np.zeros((128, 128), np.float32), e, 0.5)[0] == 0.0


def test_half_a_ring_and_a_ring_of_another_size():
    e = np.array([[64.0, 64.0, 20.0, 20.0, 0.0], [64.0, 64.0, 40.0, 40.0, 0.0]])
    q = rim_response(_ring_map(64, 64, 20, arc_deg=180), e, 0.5)
    assert q[0] == pytest.approx(0.5, abs=0.05)
    assert q[1] == 0.0  # twice the radius: nothing drawn there


def test_samples_off_the_map_count_as_unmarked():
    prob = np.ones((64, 64), np.float32)
    q = rim_response(prob, np.array([[0.0, 32.0, 10.0, 10.0, 0.0]]), 0.5)
    assert q[0] == pytest.approx(0.5, abs=0.05)


def test_a_missing_weights_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no weights file"):
        miss_analysis.main(["--weights", str(tmp_path / "none.pt")])
