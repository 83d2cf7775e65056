"""The experiment protocol: frame sampling bit for bit as before the merge, held-out places."""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import pytest

from lunanet.errors import ConfigError
from lunanet.protocol import (
    HELD_OUT_LON_DEG,
    TRAIN_EXCLUDED_LON_DEG,
    TRAIN_MARGIN_DEG,
    WAC_REGIONS,
    FrameSpec,
    is_held_out,
    renderer_fingerprint,
    renderer_sha256,
    sample_frame_specs,
    sample_training_specs,
)


def _digest(specs: list[FrameSpec], alt: str) -> str:
    h = hashlib.sha256()
    for s in specs:
        h.update(struct.pack("<6dq", s.lat_deg, s.lon_deg, getattr(s, alt), s.sun_elevation_deg,
                             s.sun_azimuth_deg, 0.0, s.render_seed))
        h.update(np.ascontiguousarray(s.pose.position, "<f8").tobytes())
        h.update(np.ascontiguousarray(s.pose.R, "<f8").tobytes())
    return h.hexdigest()[:16]


# Digests of the frames drawn by the two samplers this module replaced
# (lunanet.detect.evaluate.sample_frame_specs and lunanet.detect.train.sample_frame_specs at
# commit 6c1319e, split "test" there is region "held_out" here): every float and the pose bit
# for bit, so figures made before the merge stay reproducible.
_ORBIT_DIGESTS = {
    (0, "held_out"): "59ef30aa55e6b084", (0, "train"): "68418817aa2a07ac",
    (0, "any"): "010a870be9a2115f", (7, "held_out"): "9600f764324bd7be",
    (7, "train"): "06e330715aebbe93", (7, "any"): "2225707218abd036",
}
_TRAINING_DIGESTS = {
    (0, "train"): "4dfd9e18161c8407", (0, "held_out"): "2834ac17e31bc714",
    (7, "train"): "31ed374c37a92e01", (7, "held_out"): "94ba8553bad17874",
}


@pytest.mark.parametrize(("seed", "region"), sorted(_ORBIT_DIGESTS))
def test_orbit_frames_are_those_drawn_before(seed: int, region: str) -> None:
    specs = sample_frame_specs(12, seed, region=region)
    assert _digest(specs, "alt_km") == _ORBIT_DIGESTS[seed, region]


def test_orbit_frames_with_coverage_and_excluded_bands_are_those_drawn_before() -> None:
    specs = sample_frame_specs(8, 3, region="any", coverage=[(-20.0, 20.0, -40.0, 10.0)],
                               margin_deg=4.0, exclude_lon_deg=((0.0, 5.0),))
    assert _digest(specs, "alt_km") == "572dd246e23bd6bf"
    first = sample_frame_specs(1, 0)[0]
    assert (first.lat_deg, first.lon_deg, first.alt_km, first.render_seed) == (
        -36.96608526262547, 154.16790308492705, 105.54294620782602, 1242246028)


@pytest.mark.parametrize(("seed", "region"), sorted(_TRAINING_DIGESTS))
def test_training_frames_are_those_drawn_before(seed: int, region: str) -> None:
    specs = sample_training_specs(12, seed, region=region)
    assert _digest(specs, "alt_m") == _TRAINING_DIGESTS[seed, region]


def test_training_frames_with_options_are_those_drawn_before() -> None:
    specs = sample_training_specs(9, 2, gsd_range_m=(200.0, 300.0),
                                  sun_elevation_deg=(20.0, 30.0), lat_max_deg=30.0)
    assert _digest(specs, "alt_m") == "bad9bf90e832bc52"
    first = sample_training_specs(1, 0)[0]
    assert (first.lat_deg, first.lon_deg, first.alt_m, first.heading_rad, first.render_seed) == (
        12.966710265271436, -86.36611873320021, 29636.907951719553, 0.10384619671527331,
        1081530686)


def test_one_frame_spec_for_both_samplers() -> None:
    orbit = sample_frame_specs(3, 1)[0]
    place = sample_training_specs(3, 1)[0]
    assert type(orbit) is type(place) is FrameSpec
    for s in (orbit, place):
        assert abs(s.pose.altitude_m - s.alt_m) < 1e-3
        assert s.alt_km == s.alt_m / 1e3
        again = FrameSpec.at(s.lat_deg, s.lon_deg, s.alt_m, s.heading_rad)
        # The heading is the ground direction of motion: the same attitude, to rounding.
        np.testing.assert_allclose(again.pose.R, s.pose.R, atol=1e-9)
        np.testing.assert_allclose(again.pose.position, s.pose.position, atol=1e-6)
    assert sample_training_specs(5, 2) == sample_training_specs(5, 2)
    assert sample_training_specs(5, 2) != sample_training_specs(5, 3)
    d = orbit.to_dict()
    assert d["render_seed"] == orbit.render_seed and len(d["position_m"]) == 3


def test_regions_keep_training_off_the_held_out_band() -> None:
    lon = np.array([s.lon_deg for s in sample_training_specs(2000, 5)])
    assert not np.any(is_held_out(np.zeros_like(lon), lon, margin_deg=TRAIN_MARGIN_DEG))
    held = np.array([s.lon_deg for s in sample_training_specs(200, 5, region="held_out")])
    assert np.all(is_held_out(np.zeros_like(held), held))
    train = sample_frame_specs(40, 11, region="train")
    assert not any(is_held_out(s.lat_deg, s.lon_deg, margin_deg=TRAIN_MARGIN_DEG) for s in train)


def test_excluded_bands_come_from_the_wac_test_strip_and_the_held_out_band() -> None:
    _, lo, hi, _, _ = WAC_REGIONS["test"]
    assert TRAIN_EXCLUDED_LON_DEG == ((lo - 5.0, hi + 5.0), HELD_OUT_LON_DEG)
    assert TRAIN_EXCLUDED_LON_DEG == ((75.0, 105.0), (150.0, 180.0))
    from lunanet.render import imagery

    assert imagery.TRAIN_EXCLUDED_LON_DEG is TRAIN_EXCLUDED_LON_DEG
    assert imagery.WAC_REGIONS is WAC_REGIONS


def test_bad_options_are_refused() -> None:
    with pytest.raises(ConfigError, match="region"):
        sample_training_specs(3, 0, region="validation")
    with pytest.raises(ConfigError, match="gsd_range_m"):
        sample_training_specs(3, 0, gsd_range_m=(500, 100))
    with pytest.raises(ConfigError, match="sun"):
        sample_training_specs(3, 0, sun_elevation_deg=(0.0, 10.0))
    with pytest.raises(ConfigError, match="region"):
        sample_frame_specs(3, 0, region="moon")


def test_renderer_fingerprint_is_the_head_of_the_digest() -> None:
    full = renderer_sha256()
    assert len(full) == 64 and renderer_fingerprint() == full[:12]


# -- held-out places and orbit frames (moved from tests/detect/test_evaluate.py) ---------------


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


def test_frame_specs_stay_inside_the_coverage_and_off_excluded_longitudes(monkeypatch):
    from lunanet import protocol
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
    monkeypatch.setattr(protocol, "MAX_DRAWS_PER_FRAME", 100)
    with pytest.raises(ConfigError, match="fits the world"):
        sample_frame_specs(2, 0, region="any", coverage=[(0.0, 1.0, 0.0, 1.0)], margin_deg=4.0)
