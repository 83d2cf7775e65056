"""Projective pair invariants of coplanar conics (Christian et al. 2021)."""

from __future__ import annotations

import numpy as np
import pytest

from lunanet import camera as cm
from lunanet.errors import GeometryError
from lunanet.identify.invariants import (
    catalog_pair_invariants,
    circle_conics,
    circle_pair_invariants,
    normalize_conics,
    pair_invariants,
)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _image_conics(plane_conics: np.ndarray, camera: cm.Camera, rot: np.ndarray,
                  centre_m: np.ndarray) -> np.ndarray:
    """Conics of the plane z = 0 (x, y in m) seen by a camera at ``centre_m`` with rotation
    ``rot`` (world -> camera): ``A' = H^-T A H^-1``, ``H = K R [e1, e2, -c]``."""
    h = camera.K @ rot @ np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], -centre_m])
    hinv = np.linalg.inv(h)
    return np.einsum("ji,njk,kl->nil", hinv, plane_conics, hinv)


def test_closed_form_matches_general() -> None:
    c = circle_conics([[0.0, 0.0], [30.0, 40.0]], [4.0, 7.0])
    got = pair_invariants(c[:1], c[1:])[0]
    want = circle_pair_invariants(50.0, 4.0, 7.0)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_invariants_unchanged_under_random_camera_poses() -> None:
    rng = np.random.default_rng(42)
    camera = cm.Camera()
    for _ in range(25):
        centres = rng.uniform(-40e3, 40e3, (2, 2))
        radii = rng.uniform(2e3, 15e3, 2)
        plane = circle_conics(centres, radii)
        ref = pair_invariants(plane[:1], plane[1:])[0]
        # A camera above the plane looking roughly down, tilted up to 40 deg, any roll.
        down = np.diag([1.0, -1.0, -1.0])  # camera z towards -z of the plane
        angle = rng.uniform(0, np.radians(40))
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        small = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
        psi = rng.uniform(0, 2 * np.pi)
        rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        rot = small @ down @ rz
        centre = np.array([*rng.uniform(-20e3, 20e3, 2), rng.uniform(60e3, 200e3)])
        img = _image_conics(plane, camera, rot, centre)
        got = pair_invariants(img[:1], img[1:])[0]
        np.testing.assert_allclose(got, ref, rtol=1e-8)
        # The same through the ellipse parameters a detector reports (x, y, a, b, theta).
        ell = cm.ellipses_from_conics(img)
        assert np.all(np.isfinite(ell))
        back = np.stack([cm.ellipse_to_conic(e) for e in ell])
        np.testing.assert_allclose(pair_invariants(back[:1], back[1:])[0], ref, rtol=1e-6)


def test_scale_and_sign_do_not_matter() -> None:
    c = circle_conics([[0.0, 0.0], [10.0, 0.0]], [2.0, 3.0])
    ref = pair_invariants(c[:1], c[1:])
    np.testing.assert_allclose(pair_invariants(-5.0 * c[:1], 0.1 * c[1:]), ref, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.det(normalize_conics(-3.0 * c)), 1.0, rtol=1e-12)


def test_catalog_side_matches_plane_for_close_craters() -> None:
    from lunanet import moon

    lat = np.radians([0.0, 0.3])
    lon = np.radians([30.0, 30.4])
    pos = moon.latlon_to_vector(lat, lon)
    radii = np.array([5e3, 8e3])
    got = catalog_pair_invariants(pos, radii, np.array([[0, 1]]))[0]
    d = np.linalg.norm(pos[1] - pos[0])
    want = circle_pair_invariants(d, radii[0], radii[1])
    np.testing.assert_allclose(got, want, rtol=1e-4)


def test_bad_conics_raise() -> None:
    with pytest.raises(GeometryError):
        normalize_conics(np.zeros((1, 3, 3)))
    with pytest.raises(GeometryError):
        pair_invariants(np.eye(3)[None], np.full((1, 3, 3), np.nan))
    with pytest.raises(GeometryError):
        pair_invariants(np.eye(2), np.eye(2))
