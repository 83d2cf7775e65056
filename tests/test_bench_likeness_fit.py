"""Slope-response helpers of benchmarks/bench_likeness.py (the slope-albedo fit); no data."""

from __future__ import annotations

import numpy as np
import pytest
from benchmarks import bench_likeness as bl  # noqa: E402

from lunanet.errors import GeometryError  # noqa: E402


def test_fit_places_share_no_ground_with_the_measured_places():
    bl.check_fit_places()
    assert not set(bl.FIT_PLACES) & set(bl.PLACES)
    with pytest.raises(GeometryError, match="shares ground"):
        bl.check_fit_places((("train", 3.0, -8.0),))  # 3 deg from the place (0, -10)
    with pytest.raises(GeometryError):
        bl.check_fit_places((("train", 10.0, 72.0),))  # footprint reaches past 75 E


class _Ramp:
    """A DEM rising eastwards by ``grade`` m per m of ground (``heights_m`` as a Dem's)."""

    def __init__(self, grade: float) -> None:
        self.grade = grade

    def heights_m(self, lat, lon):
        x = np.radians(np.asarray(lon, float)) * 1737.4e3 * np.cos(np.radians(lat))
        return self.grade * x


def test_slope_towards_sun_is_positive_on_slopes_facing_the_sun():
    lat = np.zeros((4, 4))
    lon = np.linspace(0.0, 1.0, 16).reshape(4, 4)
    ramp = _Ramp(np.tan(np.radians(10.0)))  # rises to the east: faces west
    west = bl.slope_towards_sun_deg(ramp, lat, lon, 270.0)
    east = bl.slope_towards_sun_deg(ramp, lat, lon, 90.0)
    np.testing.assert_allclose(west, 10.0, atol=1e-6)
    np.testing.assert_allclose(east, -10.0, atol=1e-6)
    north = bl.slope_towards_sun_deg(ramp, lat, lon, 0.0)
    np.testing.assert_allclose(north, 0.0, atol=1e-6)


def test_slope_response_bins_brightness_over_the_median():
    slope = np.array([[-20.0, -5.0, 1.0, 5.0], [20.0, 1.0, 1.0, 1.0]])
    img = np.array([[1.0, 3.0, 4.0, 6.0], [8.0, 4.0, 4.0, 4.0]])  # median 4
    curve, counts = bl.slope_response([(img, slope)])
    edges = np.asarray(bl.SLOPE_BINS_DEG)
    k = lambda s: int(np.digitize(s, edges) - 1)  # noqa: E731
    assert counts.sum() == img.size
    assert curve[k(1.0)] == pytest.approx(1.0)
    assert curve[k(-20.0)] == pytest.approx(0.25)
    assert curve[k(20.0)] == pytest.approx(2.0)
    assert np.isnan(curve[k(-13.0)])  # empty bin
