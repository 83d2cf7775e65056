import numpy as np
import pytest

from lunanet import moon, orbit
from lunanet.errors import GeometryError


def test_circular_state_is_circular_in_inertial_frame():
    ic = orbit.InitialConditions(100.0, 0.4, 1.0, 2.0)
    r, v = orbit.circular_orbit_state(ic)
    assert np.linalg.norm(r) == pytest.approx(moon.RADIUS_M + 100e3)
    v_in = v + np.cross([0, 0, orbit.MOON_ROTATION_RAD_S], r)
    assert np.linalg.norm(v_in) == pytest.approx(np.sqrt(moon.GM_M3_S2 / np.linalg.norm(r)))
    assert abs(np.dot(r, v_in)) < 1e-6 * np.linalg.norm(r) * np.linalg.norm(v_in)
    h = np.cross(r, v_in)
    assert np.degrees(np.arccos(h[2] / np.linalg.norm(h))) == pytest.approx(np.degrees(0.4))


def test_jacobi_integral_conserved_over_300s():
    rng = np.random.default_rng(0)
    for seed in range(3):
        ic = orbit.sample_initial_conditions(seed)
        r, v = orbit.circular_orbit_state(ic)
        r = r + rng.normal(0, 1e3, 3)  # not exactly circular
        tr = orbit.propagate(r, v, n_frames=121, dt=2.5)
        jac = orbit.jacobi_integral(tr.position, tr.velocity)
        assert np.max(np.abs(jac - jac[0])) / abs(jac[0]) < 1e-9


def test_two_body_matches_kepler_circular_motion():
    ic = orbit.InitialConditions(100.0, 0.0, 0.0, 0.0)
    r, v = orbit.circular_orbit_state(ic, omega=0.0)
    tr = orbit.propagate(r, v, n_frames=61, dt=5.0, j2=0.0, omega=0.0)
    n = np.sqrt(moon.GM_M3_S2 / np.linalg.norm(r) ** 3)
    ang = n * tr.t
    expect = np.linalg.norm(r) * np.stack([np.cos(ang), np.sin(ang), 0 * ang], axis=1)
    np.testing.assert_allclose(tr.position, expect, atol=1e-3)


def test_acceleration_is_second_derivative_of_position():
    ic = orbit.InitialConditions(90.0, 1.0, 0.2, 0.5)
    r, v = orbit.circular_orbit_state(ic)
    tr = orbit.propagate(r, v, n_frames=41, dt=0.5)
    fd = (tr.position[2:] - 2 * tr.position[1:-1] + tr.position[:-2]) / 0.25
    np.testing.assert_allclose(fd, tr.acceleration[1:-1], atol=2e-5)
    # J2 makes a measurable difference over the arc (hundreds of metres over 300 s? tens).
    tr0 = orbit.propagate(r, v, n_frames=121, dt=2.5, j2=0.0)
    tr1 = orbit.propagate(r, v, n_frames=121, dt=2.5)
    assert np.linalg.norm(tr0.position[-1] - tr1.position[-1]) > 1.0


def test_sampler_stays_in_latitude_band_and_is_deterministic():
    for seed in range(20):
        ic = orbit.sample_initial_conditions(seed)
        assert 80 <= ic.alt_km <= 120
        r, v = orbit.circular_orbit_state(ic)
        tr = orbit.propagate(r, v, n_frames=120, dt=2.5)
        lat, _, _ = moon.vector_to_latlon(tr.position)
        assert np.max(np.abs(np.degrees(lat))) <= 55.05
    assert orbit.sample_initial_conditions(5) == orbit.sample_initial_conditions(5)
    assert orbit.sample_initial_conditions(5) != orbit.sample_initial_conditions(6)


def test_bad_input():
    with pytest.raises(GeometryError, match="altitude"):
        orbit.InitialConditions(-10.0, 0, 0, 0)
    with pytest.raises(GeometryError, match="finite"):
        orbit.InitialConditions(np.nan, 0, 0, 0)
    with pytest.raises(GeometryError, match="inside the Moon"):
        orbit.propagate(np.array([1e5, 0, 0]), np.array([0, 1e3, 0]))
    with pytest.raises(GeometryError, match="dt"):
        orbit.propagate(np.array([2e6, 0, 0]), np.array([0, 1e3, 0]), dt=0)
    with pytest.raises(GeometryError, match="hits the Moon"):
        orbit.propagate(np.array([1.75e6, 0, 0]), np.array([-500.0, 0, 0]), n_frames=120)


# -- coverage-limited sampling (the real world's DEM) -----------------------------------------

SMALL = [(-14.0, 18.0, -30.0, 2.0)]  # the region shipped with the package
FULL = [(-50.0, 50.0, lo, lo + 90.0) for lo in (-180.0, -90.0, 0.0, 90.0)]  # four band files


def test_sampler_without_coverage_draws_what_it_drew_before():
    # Pinned from the sampler before coverage existed: synthetic-world trajectories unchanged.
    ic = orbit.sample_initial_conditions(5)
    assert (ic.alt_km, ic.inclination, ic.raan, ic.arg_latitude) == (
        112.20011694981521, 0.9072918643776061, 3.237885993554064, 1.7957430321414596)


@pytest.mark.parametrize("boxes,duration,margin", [(SMALL, 97.5, 4.0), (FULL, 297.5, 4.0)])
def test_sampler_keeps_propagated_ground_track_inside_coverage(boxes, duration, margin):
    n = int(duration / 2.5) + 1
    seen_lon = []
    for seed in range(12):
        ic = orbit.sample_initial_conditions(seed, coverage=boxes, margin_deg=margin,
                                             duration_s=duration)
        assert ic == orbit.sample_initial_conditions(seed, coverage=boxes, margin_deg=margin,
                                                     duration_s=duration)
        assert 80 <= ic.alt_km <= 120
        r, v = orbit.circular_orbit_state(ic)
        tr = orbit.propagate(r, v, n_frames=n, dt=2.5)
        lat, lon, _ = moon.vector_to_latlon(tr.position)
        lat, lon = np.degrees(lat), np.degrees(lon)
        # The J2 trajectory stays within 0.01 deg of the two-body track the sampler checks.
        assert np.all(orbit.inside_coverage(lat, lon, boxes, margin_deg=margin - 0.01))
        tl, tn = orbit.ground_track_latlon(ic, duration, n)
        assert np.max(np.abs(tl - lat)) < 0.01
        assert np.max(np.abs((tn - lon + 180) % 360 - 180)) < 0.01
        seen_lon.append(lon[0])
    if boxes is FULL:  # the whole band is used, not one corner of it
        assert np.ptp(seen_lon) > 180


def test_sampler_says_when_the_track_cannot_fit():
    with pytest.raises(GeometryError, match="terrain coverage"):
        orbit.sample_initial_conditions(0, coverage=SMALL, margin_deg=4.0, duration_s=1000.0)
    with pytest.raises(GeometryError, match="coverage"):
        orbit.sample_initial_conditions(0, coverage=[(10.0, 5.0, 0.0, 1.0)])
    with pytest.raises(GeometryError, match="margin"):
        orbit.sample_initial_conditions(0, coverage=SMALL, margin_deg=-1.0)


def test_inside_coverage_margins_seams_and_antimeridian():
    # A disc straddling the seam of two adjacent files is covered; one over an edge is not.
    assert orbit.inside_coverage(0.0, 0.0, FULL, margin_deg=5.0)
    assert not orbit.inside_coverage(46.0, 0.0, FULL, margin_deg=5.0)
    assert orbit.inside_coverage(44.9, 0.0, FULL, margin_deg=5.0)
    # The disc's east-west reach grows with latitude: 5 deg of arc at 60 N is 10 deg of lon.
    box = [(50.0, 70.0, 0.0, 30.0)]
    assert orbit.inside_coverage(60.0, 10.5, box, margin_deg=5.0)
    assert not orbit.inside_coverage(60.0, 9.0, box, margin_deg=5.0)
    # A box across the antimeridian (lon_max > 180), longitudes in any wrapping.
    wrap = [(-10.0, 10.0, 170.0, 190.0)]
    got = orbit.inside_coverage([0.0, 0.0, 0.0, 0.0], [175.0, -175.0, 185.0, 160.0], wrap)
    assert got.tolist() == [True, True, True, False]


def test_a_single_frame_trajectory_is_the_initial_state() -> None:
    from lunanet.orbit import propagate

    r0 = np.array([moon.RADIUS_M + 100e3, 0.0, 0.0])
    v0 = np.array([0.0, 1630.0, 0.0])
    tr = propagate(r0, v0, dt=2.5, n_frames=1)
    assert tr.position.shape == (1, 3) and tr.velocity.shape == (1, 3)
    np.testing.assert_array_equal(tr.position[0], r0)
    np.testing.assert_array_equal(tr.velocity[0], v0)
    two = propagate(r0, v0, dt=2.5, n_frames=2)
    np.testing.assert_allclose(tr.acceleration[0], two.acceleration[0], rtol=1e-12)
