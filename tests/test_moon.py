import numpy as np
import pytest

from lunanet import moon
from lunanet.errors import GeometryError


def test_roundtrip_latlon_alt():
    rng = np.random.default_rng(1)
    lat = rng.uniform(-np.pi / 2 + 1e-6, np.pi / 2 - 1e-6, 1000)
    lon = rng.uniform(-np.pi, np.pi, 1000)
    alt = rng.uniform(-5e3, 2e5, 1000)
    r = moon.latlon_to_vector(lat, lon, alt)
    lat2, lon2, alt2 = moon.vector_to_latlon(r)
    np.testing.assert_allclose(lat2, lat, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lon2, lon, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(alt2 + moon.RADIUS_M, alt + moon.RADIUS_M, rtol=1e-12)
    r2 = moon.latlon_to_vector(lat2, lon2, alt2)
    np.testing.assert_allclose(r2, r, rtol=1e-9)


def test_known_points():
    np.testing.assert_allclose(moon.latlon_to_vector(0.0, 0.0), [moon.RADIUS_M, 0, 0])
    np.testing.assert_allclose(
        moon.latlon_to_vector(np.pi / 2, 0.3, 1000.0), [0, 0, moon.RADIUS_M + 1000.0], atol=1e-6
    )
    lat, lon, alt = moon.vector_to_latlon([0.0, 2e6, 0.0])
    assert (
        lat == 0 and lon == pytest.approx(np.pi / 2) and alt == pytest.approx(2e6 - moon.RADIUS_M)
    )


def test_enu_is_rotation_and_up_is_radial():
    rng = np.random.default_rng(2)
    lat = rng.uniform(-1.5, 1.5, 50)
    lon = rng.uniform(-3, 3, 50)
    m = moon.enu_frame(lat, lon)
    eye = np.einsum("nij,nkj->nik", m, m)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    np.testing.assert_allclose(m[:, 2], moon.unit_vector_from_latlon(lat, lon), atol=1e-12)
    # North points towards increasing latitude.
    d = moon.unit_vector_from_latlon(lat + 1e-6, lon) - moon.unit_vector_from_latlon(lat, lon)
    np.testing.assert_allclose(np.einsum("ni,ni->n", d, m[:, 1]) / 1e-6, 1.0, rtol=1e-5)


def test_great_circle():
    assert moon.great_circle_distance(0, 0, 0, np.pi) == pytest.approx(np.pi * moon.RADIUS_M)
    assert moon.great_circle_distance(0, 0, np.pi / 2, 0) == pytest.approx(
        np.pi / 2 * moon.RADIUS_M
    )
    tiny = moon.great_circle_distance(0.1, 0.2, 0.1, 0.2 + 1e-9)
    assert tiny == pytest.approx(moon.RADIUS_M * 1e-9 * np.cos(0.1), rel=1e-6)


def test_bad_input():
    with pytest.raises(GeometryError, match="finite"):
        moon.latlon_to_vector(np.nan, 0.0)
    with pytest.raises(GeometryError, match="centre"):
        moon.vector_to_latlon([0.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="length 3"):
        moon.vector_to_latlon([1.0, 2.0])


def test_tangent_axes_are_east_and_north_also_at_the_poles() -> None:
    lat = np.radians([0.0, 30.0, -60.0])
    lon = np.radians([10.0, -100.0, 170.0])
    up = moon.unit_vector_from_latlon(lat, lon)
    east, north = moon.tangent_axes(up)
    for k in range(3):
        enu = moon.enu_frame(lat[k], lon[k])
        np.testing.assert_allclose(east[k], enu[0], atol=1e-12)
        np.testing.assert_allclose(north[k], enu[1], atol=1e-12)
    pe, pn = moon.tangent_axes(np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(pe[0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(pn[0], [-1.0, 0.0, 0.0])


def test_ray_sphere_hits_misses_and_reference_point() -> None:
    origin = np.array([moon.RADIUS_M + 100e3, 0.0, 0.0])
    rays = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    pts, hit = moon.ray_sphere(origin, rays, moon.RADIUS_M)
    assert hit.tolist() == [True, False, False]
    np.testing.assert_allclose(pts[0], [moon.RADIUS_M, 0.0, 0.0])
    np.testing.assert_allclose(pts[1], origin)  # closest approach of a tangent-going ray
    rel, _ = moon.ray_sphere(origin, rays[:1], moon.RADIUS_M, ref=pts[0])
    np.testing.assert_allclose(rel[0], 0.0, atol=1e-9)
