"""benchmarks/map_vs_terrain.py: the rim fit on a synthetic DEM with a known crater (no data)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from benchmarks import map_vs_terrain as mt  # noqa: E402

from lunanet import moon  # noqa: E402
from lunanet.render.dem import Dem  # noqa: E402

LAT0, LON0 = 12.0, -20.0  # catalog centre, deg
R_CAT = 5_000.0  # catalog radius, m
PPD = 256


def _crater_dem(rim_m: float, east_m: float, north_m: float, depth_m: float = 900.0,
                rim_h_m: float = 150.0) -> Dem:
    """A paraboloid bowl with a raised rim of radius ``rim_m`` whose centre lies ``east_m``,
    ``north_m`` from the catalog centre, on a 256 px/deg grid (heights from great-circle
    distances)."""
    half = 0.6
    n = int(round(2 * half * PPD))
    lat_max, lon_min = LAT0 + half, LON0 - half
    lat = lat_max - (np.arange(n) + 0.5) / PPD
    lon = lon_min + (np.arange(n) + 0.5) / PPD
    lat_c = LAT0 + math.degrees(north_m / moon.RADIUS_M)
    lon_c = LON0 + math.degrees(east_m / (moon.RADIUS_M * math.cos(math.radians(LAT0))))
    la, lo = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    c = (np.sin(la) * math.sin(math.radians(lat_c))
         + np.cos(la) * math.cos(math.radians(lat_c)) * np.cos(lo - math.radians(lon_c)))
    r = np.arccos(np.clip(c, -1, 1)) * moon.RADIUS_M
    inner = rim_h_m - depth_m * (1.0 - (r / rim_m) ** 2)
    outer = rim_h_m * np.exp(-(r - rim_m) / (0.4 * rim_m))
    h = np.where(r < rim_m, inner, outer)
    return Dem.from_array(h, lat_max_deg=lat_max, lon_min_deg=lon_min, deg_per_px=1.0 / PPD)


def test_fit_recovers_a_displaced_crater():
    east, north, rim = 350.0, -250.0, 1.08 * R_CAT
    fit = mt.fit_rim(_crater_dem(rim, east, north), LAT0, LON0, R_CAT)
    assert fit["ok"], fit
    off = math.hypot(east, north)
    assert fit["east_m"] == pytest.approx(east, abs=0.03 * off)
    assert fit["north_m"] == pytest.approx(north, abs=0.03 * off)
    assert fit["offset_m"] == pytest.approx(off, rel=0.03)
    assert fit["offset_over_r"] == pytest.approx(off / R_CAT, rel=0.03)
    assert fit["radius_ratio"] == pytest.approx(1.08, rel=0.02)
    assert fit["n_used"] >= 0.9 * mt.N_AZ


def test_rim_outside_the_search_range_is_rejected():
    fit = mt.fit_rim(_crater_dem(1.8 * R_CAT, 0.0, 0.0), LAT0, LON0, R_CAT)
    assert not fit["ok"]
    assert fit["reason"] == "edge"
    assert fit["n_edge"] > mt.N_AZ / 2


def test_crater_off_the_dem_is_rejected_for_coverage():
    dem = _crater_dem(1.08 * R_CAT, 0.0, 0.0)
    fit = mt.fit_rim(dem, LAT0 + 0.6, LON0, R_CAT)  # centre on the north edge
    assert not fit["ok"] and fit["reason"] == "coverage"
    assert not mt.disc_inside(dem, np.array([LAT0 + 0.6]), np.array([LON0]),
                              np.array([R_CAT]))[0]
    assert mt.disc_inside(dem, np.array([LAT0]), np.array([LON0]), np.array([R_CAT]))[0]


def test_held_out_bands_and_size_classes():
    r = np.full(4, 40e3)  # 1.5 R = 60 km = 1.98 deg
    out = mt.held_out(np.zeros(4), np.array([74.0, 90.0, -179.9, 40.0]), r)
    assert out.tolist() == [True, True, True, False]  # 74 E: its 1.5 R disc reaches 75 E
    labels = [c[2] for c in mt.size_classes(4.74)]
    assert labels == ["3-5", "5-10", "10-20", "20-50", "50-100"]
    assert mt.size_classes(4.74)[0][0] == 4.74
