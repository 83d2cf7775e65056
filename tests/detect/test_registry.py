"""The detector registry: names, factories, and running any detector on a frame."""

from __future__ import annotations

import numpy as np
import pytest

from lunanet.camera import Ellipse
from lunanet.detect import (
    DETECTOR_NAMES,
    Detector,
    get_detector,
    reads_truth,
    run_detector,
    uses_sun,
)
from lunanet.detect.trinary import TrinaryEdgeDetector
from lunanet.detect.truth import TruthDetector
from lunanet.errors import ConfigError


def test_one_list_of_names_and_factories() -> None:
    assert DETECTOR_NAMES == ("lunanet", "trinary", "truth")
    tri = get_detector(" Trinary ")
    assert isinstance(tri, TrinaryEdgeDetector) and isinstance(tri, Detector)
    assert uses_sun(tri) and not reads_truth(tri)
    truth = get_detector("truth", noise_px=0.0, false_fraction=0.0, seed=3)
    assert isinstance(truth, TruthDetector) and reads_truth(truth) and not uses_sun(truth)
    assert get_detector("trinary", params="wac").params_name == "wac"
    with pytest.raises(ConfigError, match="accepted: lunanet, trinary, truth"):
        get_detector("no-such-detector")


def test_the_scenario_accepts_the_registry_names() -> None:
    from lunanet.sim import scenario

    assert tuple(scenario.DETECTOR_NAMES) == DETECTOR_NAMES


class _Recorder:
    name = "recorder"

    def __init__(self, takes_sun: bool) -> None:
        self.uses_sun = takes_sun
        self.calls: list[float | None] = []

    def detect(self, image, *, sun_azimuth_image_rad=None):
        self.calls.append(sun_azimuth_image_rad)
        return [Ellipse(10.0, 10.0, 4.0, 3.0, 0.0)]


def test_run_detector_gives_the_sun_only_to_detectors_that_use_it() -> None:
    img = np.zeros((32, 32), np.uint8)
    with_sun, without = _Recorder(True), _Recorder(False)
    dets, origin = run_detector(with_sun, img, sun_azimuth_image_rad=1.25)
    assert origin is None and len(dets) == 1 and with_sun.calls == [1.25]
    run_detector(with_sun, img)
    assert with_sun.calls == [1.25, None]
    run_detector(without, img, sun_azimuth_image_rad=1.25)
    assert without.calls == [None]

    class Plain:  # an object that says nothing and takes no keyword
        name = "plain"

        def detect(self, image):
            return []

    assert run_detector(Plain(), img, sun_azimuth_image_rad=0.3) == ([], None)
    with pytest.raises(ConfigError, match="needs an image"):
        run_detector(Plain(), None)


def test_run_detector_feeds_truth_readers_the_true_rims() -> None:
    truth = np.array([[20.0, 20.0, 6.0, 6.0, 0.0], [40.0, 30.0, 8.0, 7.0, 0.3],
                      [300.0, 30.0, 8.0, 7.0, 0.3]])  # the last is off the 64 x 64 image
    det = get_detector("truth", noise_px=0.0, axis_noise_px=0.0, false_fraction=0.0,
                       min_radius_px=1.0)
    dets, origin = run_detector(det, None, truth_ellipses=truth, image_shape=(64, 64), seed=2)
    assert sorted(origin.tolist()) == [0, 1]
    for e, o in zip(dets, origin, strict=True):
        assert (e.x, e.y) == (truth[o, 0], truth[o, 1])
    again, _ = run_detector(det, np.zeros((64, 64), np.uint8), truth_ellipses=truth, seed=2)
    assert [e.to_dict() for e in again] == [e.to_dict() for e in dets]
    with pytest.raises(ConfigError, match="true rims"):
        run_detector(det, np.zeros((64, 64), np.uint8))
    with pytest.raises(ConfigError, match="true rims, not an image"):
        det.detect(np.zeros((64, 64), np.uint8))
