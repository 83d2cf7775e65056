"""Tests of lunanet.detect.evaluate: running a detector over frames (sampling: test_protocol)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from lunanet.camera import Ellipse
from lunanet.detect.evaluate import evaluate_detector
from lunanet.detect.trinary import TrinaryEdgeDetector


def _fake_frame(truth: np.ndarray, catalog_id: np.ndarray, az: float = 0.5,
                gsd_m: float = 1000.0):
    return SimpleNamespace(
        image=np.zeros((64, 64), np.uint8),
        truth=SimpleNamespace(ellipses=truth, catalog_id=catalog_id),
        sun_azimuth_image_rad=az,
        pose=SimpleNamespace(altitude_m=100e3),
        camera=SimpleNamespace(ground_sample_m=lambda alt: gsd_m * alt / 100e3),
    )


class _Oracle:
    """Returns the first k true rims; records the sun it was given."""

    name = "oracle"
    uses_sun = True

    def __init__(self, frames, k):
        self.frames, self.k, self.i, self.suns = frames, k, 0, []

    def detect(self, image, *, sun_azimuth_image_rad=None):
        self.suns.append(sun_azimuth_image_rad)
        t = self.frames[self.i].truth.ellipses[: self.k]
        self.i += 1
        return [Ellipse.from_array(r) for r in t]


def test_evaluate_detector_scores_and_passes_the_sun():
    truth = np.array([[20, 20, 6, 6, 0.0], [40, 40, 8, 8, 0.0]])
    frames = [_fake_frame(truth, np.array([0, 1]), az=0.1 * i) for i in range(3)]
    oracle = _Oracle(frames, 1)
    ev = evaluate_detector(oracle, frames, settings={"seed": 4})
    assert ev.score.precision == 1.0 and ev.score.recall == pytest.approx(0.5)
    assert ev.sun_given and oracle.suns == pytest.approx([0.0, 0.1, 0.2])
    assert len(ev.ms_per_frame) == 3 and np.all(ev.ms_per_frame >= 0)
    d = ev.to_dict()
    for key in ("precision", "recall", "f1", "center_error_px", "radius_error_frac",
                "ms_per_frame", "n_detections", "n_eligible", "seed"):
        assert key in d
    json.dumps(d, allow_nan=False)
    oracle2 = _Oracle(frames, 2)
    ev2 = evaluate_detector(oracle2, frames, give_sun=False)
    assert oracle2.suns == [None, None, None] and not ev2.sun_given
    assert ev2.score.f1 == 1.0


def test_catalog_sized_precision_leaves_out_detections_below_the_catalogs_floor():
    truth = np.array([[20, 20, 8, 8, 0.0]])  # 16 km across at 1 km/px
    found = [truth[0], [45, 45, 2, 2, 0.0], [45, 15, 10, 10, 0.0]]  # true, 4 km, 20 km false

    class Fixed:
        name = "fixed"

        def detect(self, image):
            return [Ellipse.from_array(np.asarray(r, float)) for r in found]

    d = evaluate_detector(Fixed(), [_fake_frame(truth, np.array([0]))]).to_dict()
    assert d["precision"] == pytest.approx(1 / 3)
    assert d["n_detections_catalog_sized"] == 2
    assert d["precision_catalog_sized"] == pytest.approx(1 / 2)
    assert d["catalog_sized_min_diameter_km"] == pytest.approx(6.25)
    coarse = evaluate_detector(Fixed(), [_fake_frame(truth, np.array([0]), gsd_m=2000.0)])
    assert coarse.to_dict()["n_detections_catalog_sized"] == 3  # the 2 px rim is 8 km there


def test_detector_without_sun_keyword_is_called_plainly():
    calls = []

    class Plain:
        name = "plain"

        def detect(self, image):
            calls.append(image.shape)
            return []

    frames = [_fake_frame(np.array([[20, 20, 6, 6, 0.0]]), np.array([0]))]
    ev = evaluate_detector(Plain(), frames)
    assert calls == [(64, 64)] and not ev.sun_given
    assert ev.score.recall == 0.0 and ev.to_dict()["precision"] is None


def test_rendered_frames_end_to_end(tmp_path):
    """Two held-out rendered frames through the CLI: JSON keys, sane numbers, determinism."""
    pytest.importorskip("lunanet.render")
    from lunanet.cli import main

    out = tmp_path / "ev.json"
    args = ["evaluate-detector", "--detector", "trinary", "--frames", "2", "--seed", "5",
            "--brightness", "1.0", "--world", "synthetic", "--json", str(out), "--quiet"]
    assert main(args) == 0
    d = json.loads(out.read_text())
    assert d["world"] == "synthetic" and "terrain" not in d
    for key in ("precision", "recall", "f1", "center_error_px", "radius_error_frac",
                "ms_per_frame", "n_detections", "n_true_positives", "n_eligible"):
        assert key in d
    assert d["n_eligible"] > 0 and d["n_detections"] > 0
    assert 0.3 < d["precision"] <= 1.0 and 0.2 < d["recall"] <= 1.0
    assert d["region"] == "held_out" and d["sun_given"] is True
    assert main(args) == 0
    again = json.loads(out.read_text())
    assert again["n_true_positives"] == d["n_true_positives"]
    assert main(["evaluate-detector", "--detector", "nope", "--frames", "1", "--quiet"]) == 2


# -- frames in the real world (the DEM's coverage) ----------------------------------------------


def test_real_world_frames_record_the_terrain(monkeypatch):
    pytest.importorskip("lunanet.render")
    monkeypatch.delenv("LUNANET_DEM_DIR", raising=False)
    from lunanet.detect.evaluate import evaluate

    ev = evaluate(TrinaryEdgeDetector(), 2, 4, region="any", world="real")
    d = ev.to_dict()
    assert d["world"] == "real" and d["terrain"]["source"] == "shipped region"
    assert d["n_eligible"] > 0 and d["frames"] == 2
    assert evaluate(TrinaryEdgeDetector(), 1, 4, region="any").to_dict()["world"] == "synthetic"
