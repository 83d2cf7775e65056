"""Steep slopes are brighter (immature regolith): the albedo factor and its use in shading."""

import numpy as np
import pytest

import lunanet.render.surface as fr
from lunanet.camera import Camera
from lunanet.errors import ConfigError
from lunanet.render import Sun, pose_over, render_radiance
from lunanet.render.surface import SLOPE_BRIGHTENING, slope_albedo
from lunanet.world import World


def test_slope_albedo_is_one_on_level_ground_and_linear_to_the_cap():
    deg = np.array([0.0, 10.0, 20.0, 35.0, 60.0, 90.0])
    f = slope_albedo(np.cos(np.radians(deg)), gain=0.4)
    assert f.dtype == np.float32
    np.testing.assert_allclose(f, [1.0, 1.2, 1.4, 1.7, 1.7, 1.7], rtol=1e-5)
    assert slope_albedo(np.array([1.0]))[0] == pytest.approx(1.0)
    assert slope_albedo(np.cos(np.radians([20.0])))[0] == pytest.approx(1.0 + SLOPE_BRIGHTENING)
    np.testing.assert_allclose(slope_albedo(np.cos(np.radians(deg)), gain=0.0), 1.0)


@pytest.mark.parametrize("gain", [-0.1, np.nan, np.inf])
def test_slope_albedo_rejects_bad_gain(gain):
    with pytest.raises(ConfigError, match="gain"):
        slope_albedo(np.ones(3), gain=gain)


def _plane(slope_deg: float, n: int = 24, d: float = 100.0) -> np.ndarray:
    """Surface points of a plane rising towards +x (camera frame: x right, y down, z into the
    ground, so height is -z)."""
    j, i = np.meshgrid(np.arange(n) * d, np.arange(n) * d)
    h = j * np.tan(np.radians(slope_deg))
    return np.stack([j, i, -h], axis=-1).astype(np.float32)


@pytest.mark.parametrize("slope_deg", [0.0, 12.0, -12.0, 25.0, -25.0])
def test_shade_brightens_both_flanks_alike(slope_deg):
    surf = _plane(slope_deg)
    n = surf.shape[0]
    up = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), surf.shape).copy()
    view = up.copy()
    el = np.radians(30.0)
    s = np.array([np.cos(el), 0.0, -np.sin(el)])  # sun towards +x, 30 deg up
    hit = np.ones((n, n), bool)
    base = np.full((n, n), 0.2, np.float32)
    a_on = base.copy()
    fr.shade(surf, view, a_on, hit, s, el, 0.0, up[0, 0].astype(float), up)
    expect = 0.2 * (1.0 + SLOPE_BRIGHTENING * abs(slope_deg) / 20.0)
    np.testing.assert_allclose(a_on[2:-2, 2:-2], expect, rtol=1e-4)
    # Without the local verticals the albedo is left as it is.
    a_off = base.copy()
    fr.shade(surf, view, a_off, hit, s, el, 0.0, up[0, 0].astype(float))
    np.testing.assert_array_equal(a_off, base)


def test_rendered_crater_walls_are_brighter_in_albedo(catalog):
    pose = pose_over(-12.0, 33.0, 60.0)
    sun = Sun(25.0, 270.0)
    on = render_radiance(pose, Camera(96, 96, 60.0), sun,
                         world=World(catalog, seed=3, slope_brightening=None))
    off = render_radiance(pose, Camera(96, 96, 60.0), sun, world=World(catalog, seed=3))
    ratio = on.albedo / off.albedo
    assert ratio.min() >= 1.0 - 1e-6
    assert ratio.max() > 1.05  # some slopes steeper than ~3 deg
    assert np.median(ratio) < 1.0 + SLOPE_BRIGHTENING  # most ground is gentler than 20 deg
    assert on.radiance.mean() > off.radiance.mean()


def test_synthetic_world_keeps_its_photometry_and_the_real_world_brightens_slopes(catalog):
    """The synthetic world renders as its shipped detectors were trained (gain 0); a real-
    terrain world takes the fitted gain; a gain given to a world reaches the renderer."""
    from lunanet.world import RealWorld

    assert World(catalog).slope_brightening == 0.0
    assert RealWorld(catalog, dem=object()).slope_brightening is None
    pose, sun, cam = pose_over(-12.0, 33.0, 60.0), Sun(25.0, 270.0), Camera(64, 64, 60.0)
    off = render_radiance(pose, cam, sun, world=World(catalog, seed=3))
    half = render_radiance(pose, cam, sun, world=World(catalog, seed=3, slope_brightening=0.2))
    full = render_radiance(pose, cam, sun, world=World(catalog, seed=3, slope_brightening=0.4))
    r_half, r_full = half.albedo / off.albedo - 1.0, full.albedo / off.albedo - 1.0
    steep = r_full > 0.05
    assert steep.any()
    np.testing.assert_allclose(r_half[steep], 0.5 * r_full[steep], rtol=1e-3)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.4"])
def test_world_rejects_a_bad_slope_brightening(catalog, bad):
    with pytest.raises(ConfigError, match="slope_brightening"):
        World(catalog, slope_brightening=bad)
