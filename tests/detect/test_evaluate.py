"""Tests of lunanet.detect.evaluate: held-out region, frame sampling, running a detector."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from lunanet.camera import Ellipse
from lunanet.detect.evaluate import (
    HELD_OUT_LON_DEG,
    TRAIN_MARGIN_DEG,
    evaluate_detector,
    is_held_out,
    resolve_detector,
    sample_frame_specs,
)
from lunanet.detect.trinary import TrinaryEdgeDetector
from lunanet.errors import ConfigError


def test_is_held_out_band_edges_and_wrapping():
    assert HELD_OUT_LON_DEG == (150.0, 180.0)
    lon = np.array([149.999, 150.0, 179.999, 180.0, -180.0, -179.0, 510.0, -210.0, 0.0])
    assert list(is_held_out(0.0, lon)) == [False, True, True, False, False, False, True, True,
                                           False]
    assert is_held_out(40.0, 160.0) is True
    # With the training margin the band grows on both sides (and wraps past 180).
    assert is_held_out(0.0, 141.0, margin_deg=TRAIN_MARGIN_DEG)
    assert is_held_out(0.0, -171.0, margin_deg=TRAIN_MARGIN_DEG)
    assert not is_held_out(0.0, -169.0, margin_deg=TRAIN_MARGIN_DEG)
    with pytest.raises(ConfigError):
        is_held_out(0.0, 0.0, margin_deg=-1.0)


def test_specs_are_deterministic_and_in_their_regions():
    a = sample_frame_specs(30, 11)
    b = sample_frame_specs(30, 11)
    assert [s.pose.position.tolist() for s in a] == [s.pose.position.tolist() for s in b]
    assert [(s.sun_elevation_deg, s.sun_azimuth_deg, s.render_seed) for s in a] == [
        (s.sun_elevation_deg, s.sun_azimuth_deg, s.render_seed) for s in b
    ]
    assert all(is_held_out(s.lat_deg, s.lon_deg) for s in a)
    train = sample_frame_specs(60, 11, region="train")
    assert not any(is_held_out(s.lat_deg, s.lon_deg, margin_deg=TRAIN_MARGIN_DEG) for s in train)
    for s in a + train:
        assert 80.0 <= s.alt_km <= 120.0
        assert abs(s.pose.altitude_m / 1e3 - s.alt_km) < 1e-6
        assert 15.0 <= s.sun_elevation_deg <= 45.0 and 0.0 <= s.sun_azimuth_deg < 360.0
        assert abs(s.lat_deg) <= 55.0
    # Other seeds and other regions draw other frames.
    c = sample_frame_specs(30, 12)
    assert a[0].pose.position.tolist() != c[0].pose.position.tolist()
    assert a[0].sun_azimuth_deg != train[0].sun_azimuth_deg


def test_spec_options_and_bad_values():
    s = sample_frame_specs(10, 3, alt_km_range=(50.0, 60.0), sun_elevation_deg=(20.0, 21.0))
    assert all(50.0 <= x.alt_km <= 60.0 and 20.0 <= x.sun_elevation_deg <= 21.0 for x in s)
    with pytest.raises(ConfigError):
        sample_frame_specs(0, 1)
    with pytest.raises(ConfigError):
        sample_frame_specs(3, 1, region="moon")
    with pytest.raises(ConfigError):
        sample_frame_specs(3, 1, sun_elevation_deg=(0.0, 10.0))


def _fake_frame(truth: np.ndarray, catalog_id: np.ndarray, az: float = 0.5):
    return SimpleNamespace(
        image=np.zeros((64, 64), np.uint8),
        truth=SimpleNamespace(ellipses=truth, catalog_id=catalog_id),
        sun_azimuth_image_rad=az,
    )


class _Oracle:
    """Returns the first k true rims; records the sun it was given."""

    name = "oracle"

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


def test_resolve_detector():
    assert isinstance(resolve_detector("trinary"), TrinaryEdgeDetector)
    with pytest.raises(ConfigError):
        resolve_detector("no-such-detector")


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


def test_frame_specs_stay_inside_the_coverage_and_off_excluded_longitudes(monkeypatch):
    from lunanet.detect import evaluate as ev
    from lunanet.orbit import inside_coverage

    box = [(-14.0, 18.0, -30.0, 2.0)]
    specs = sample_frame_specs(30, 3, region="any", coverage=box, margin_deg=4.0)
    lat = np.array([s.lat_deg for s in specs])
    lon = np.array([s.lon_deg for s in specs])
    assert np.all(inside_coverage(lat, lon, box, margin_deg=4.0))
    assert np.ptp(lon) > 10 and np.ptp(lat) > 10  # spread over the region
    again = sample_frame_specs(30, 3, region="any", coverage=box, margin_deg=4.0)
    assert [s.render_seed for s in again] == [s.render_seed for s in specs]
    # Without coverage the draws are those made before coverage existed.
    plain = sample_frame_specs(5, 3, region="any")
    assert [s.render_seed for s in plain] == [s.render_seed for s in
                                              sample_frame_specs(5, 3, region="any",
                                                                 exclude_lon_deg=())]
    band = [(-50.0, 50.0, 60.0, 120.0)]
    tr = sample_frame_specs(20, 1, region="train", coverage=band, margin_deg=4.0,
                            exclude_lon_deg=[(75.0, 105.0)])
    lons = np.array([s.lon_deg for s in tr])
    assert np.all((lons < 75.0 - 4.0) | (lons > 105.0 + 4.0))
    with pytest.raises(ConfigError, match="held_out"):
        sample_frame_specs(2, 0, region="held_out", coverage=box, margin_deg=4.0)
    monkeypatch.setattr(ev, "MAX_DRAWS_PER_FRAME", 100)
    with pytest.raises(ConfigError, match="fits the world"):
        sample_frame_specs(2, 0, region="any", coverage=[(0.0, 1.0, 0.0, 1.0)], margin_deg=4.0)


def test_real_world_frames_record_the_terrain(monkeypatch):
    pytest.importorskip("lunanet.render")
    monkeypatch.delenv("LUNANET_DEM_DIR", raising=False)
    from lunanet.detect.evaluate import evaluate

    ev = evaluate(TrinaryEdgeDetector(), 2, 4, region="any", world="real")
    d = ev.to_dict()
    assert d["world"] == "real" and d["terrain"]["source"] == "shipped region"
    assert d["n_eligible"] > 0 and d["frames"] == 2
    assert evaluate(TrinaryEdgeDetector(), 1, 4, region="any").to_dict()["world"] == "synthetic"
