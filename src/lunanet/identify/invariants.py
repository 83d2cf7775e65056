"""Projective invariants of pairs of coplanar conics (crater rims).

Two coplanar conics ``A_i`` and ``A_j`` (3x3 symmetric matrices, defined up to scale) seen
through any homography ``H`` (a pinhole camera looking at their plane) become
``A'_k ~ H^-T A_k H^-1``. Scaled to unit determinant, ``Ā = A / cbrt(det A)``, the products
``Ā'_i^-1 Ā'_j = H Ā_i^-1 Ā_j H^-1`` are similar to the plane's, so their traces

    I_ij = tr(Ā_i^-1 Ā_j),    I_ji = tr(Ā_j^-1 Ā_i)

do not depend on the camera's position, attitude or focal length. For two circles of radii
``r_i``, ``r_j`` with centres ``d`` apart,
``I_ij = (r_i / r_j)^(2/3) (2 - (d^2 - r_j^2) / r_i^2)`` (:func:`circle_pair_invariants`).

Crater rims on the Moon are circles on the local horizontal, so two rims are coplanar only to
the curvature of the sphere (their planes are ``d / R`` apart in tilt: 3.3 deg at 100 km); the
catalog side (:func:`catalog_pair_invariants`) therefore draws both rims on the tangent plane at
the pair's midpoint, which keeps the invariants of a pair to the accuracy of that approximation.

References
----------
Christian, J. A., Derksen, H., Watkins, R. (2021), "Lunar crater identification in digital
images", J. Astronaut. Sci. 68, 1056-1144 (pair and triad invariants of coplanar conics).
Hartley, R., Zisserman, A. (2004), Multiple View Geometry, 2nd ed., sec. 2.2.3 (conics under a
homography).
"""

from __future__ import annotations

import numpy as np

from lunanet import moon
from lunanet.errors import GeometryError

__all__ = [
    "catalog_pair_invariants",
    "circle_conics",
    "circle_pair_invariants",
    "normalize_conics",
    "pair_invariants",
]


def _conic_array(conics: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(conics, dtype=float)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (3, 3):
        raise GeometryError(f"{name} must be 3x3 conic matrices, shape (N, 3, 3); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError(f"{name} must be finite (no NaN or inf)")
    return a


def normalize_conics(conics: np.ndarray) -> np.ndarray:
    """Conics scaled to unit determinant, ``A / cbrt(det A)``, shape ``(N, 3, 3)``.

    The real cube root keeps the sign, so ``A`` and ``-A`` (the same conic) give the same
    matrix. Degenerate conics (``det A = 0``: a pair of lines, a point) are refused.

    Raises
    ------
    GeometryError
        Not ``(N, 3, 3)`` finite matrices, or a degenerate conic.
    """
    a = _conic_array(conics, "conics")
    a = 0.5 * (a + np.transpose(a, (0, 2, 1)))
    det = np.linalg.det(a)
    # |det| against Hadamard's bound (the product of the row norms): unchanged when a row is
    # scaled, so badly scaled but sound conics (pixels against metres) pass.
    bound = np.prod(np.linalg.norm(a, axis=2), axis=1)
    bad = ~(np.abs(det) > 1e-13 * bound)
    if np.any(bad):
        raise GeometryError(
            f"conics {np.flatnonzero(bad)[:5].tolist()} are degenerate (determinant 0); "
            "give non-degenerate ellipse conics"
        )
    return a / np.cbrt(det)[:, None, None]


def pair_invariants(conics_i: np.ndarray, conics_j: np.ndarray) -> np.ndarray:
    """The two projective invariants ``(I_ij, I_ji)`` of each pair of coplanar conics.

    Parameters
    ----------
    conics_i, conics_j : array_like, shape (N, 3, 3) or (3, 3)
        Conic matrices of the first and second member of each pair (any scale; e.g. image
        conics in pixels from :func:`lunanet.camera.ellipse_to_conic`, or plane conics in m).

    Returns
    -------
    numpy.ndarray, shape (N, 2)
        ``I_ij = tr(Ā_i^-1 Ā_j)`` and ``I_ji = tr(Ā_j^-1 Ā_i)`` (dimensionless), unchanged under
        any homography of the common plane.
    """
    ai = normalize_conics(conics_i)
    aj = normalize_conics(conics_j)
    if ai.shape != aj.shape:
        raise GeometryError(f"conics_i and conics_j must have the same shape; got {ai.shape} "
                            f"and {aj.shape}")
    # tr(X^-1 Y) without forming the inverse: solve X Z = Y, then take the trace of Z.
    iij = np.trace(np.linalg.solve(ai, aj), axis1=1, axis2=2)
    iji = np.trace(np.linalg.solve(aj, ai), axis1=1, axis2=2)
    return np.stack([iij, iji], axis=-1)


def circle_conics(centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Conic matrices of circles in a plane, shape ``(N, 3, 3)``.

    ``centers`` (N, 2) and ``radii`` (N,) in the same unit (e.g. km on a tangent plane).
    """
    c = np.asarray(centers, dtype=float).reshape(-1, 2)
    r = np.asarray(radii, dtype=float).reshape(-1)
    if len(c) != len(r) or not np.all(r > 0):
        raise GeometryError("circle_conics needs one centre (x, y) per radius and radii > 0")
    out = np.zeros((len(r), 3, 3))
    out[:, 0, 0] = out[:, 1, 1] = 1.0
    out[:, 0, 2] = out[:, 2, 0] = -c[:, 0]
    out[:, 1, 2] = out[:, 2, 1] = -c[:, 1]
    out[:, 2, 2] = c[:, 0] ** 2 + c[:, 1] ** 2 - r**2
    return out


def circle_pair_invariants(distance: np.ndarray, r_i: np.ndarray, r_j: np.ndarray) -> np.ndarray:
    """Closed form of :func:`pair_invariants` for two coplanar circles, shape ``(N, 2)``.

    ``distance`` between the centres and radii ``r_i``, ``r_j`` in one unit:
    ``I_ij = (r_i / r_j)^(2/3) (2 - (d^2 - r_j^2) / r_i^2)`` and the same with ``i, j`` swapped.
    """
    d2 = np.asarray(distance, dtype=float) ** 2
    ri = np.asarray(r_i, dtype=float)
    rj = np.asarray(r_j, dtype=float)
    iij = np.cbrt((ri / rj) ** 2) * (2.0 - (d2 - rj**2) / ri**2)
    iji = np.cbrt((rj / ri) ** 2) * (2.0 - (d2 - ri**2) / rj**2)
    return np.stack([iij, iji], axis=-1)


def catalog_pair_invariants(positions_m: np.ndarray, radii_m: np.ndarray,
                            pairs: np.ndarray) -> np.ndarray:
    """Pair invariants of catalog rims, both drawn on the tangent plane at the pair's midpoint.

    Parameters
    ----------
    positions_m : numpy.ndarray, shape (N, 3)
        MCMF rim-circle centres, m.
    radii_m : numpy.ndarray, shape (N,)
        Rim radii, m.
    pairs : numpy.ndarray of int, shape (P, 2)
        Rows ``(i, j)`` of each pair.

    Returns
    -------
    numpy.ndarray, shape (P, 2)
        ``(I_ij, I_ji)``; the centres' distance is measured on the midpoint's tangent plane (the
        chord between them projected on it), the radii are the catalog radii.
    """
    p = np.asarray(pairs, dtype=int).reshape(-1, 2)
    ci = positions_m[p[:, 0]]
    cj = positions_m[p[:, 1]]
    mid = ci + cj
    up = mid / np.linalg.norm(mid, axis=1, keepdims=True)
    chord = cj - ci
    horiz = chord - np.einsum("ij,ij->i", chord, up)[:, None] * up
    d = np.linalg.norm(horiz, axis=1)
    scale = moon.RADIUS_M  # invariants are scale-free; a common scale keeps the numbers tame
    return circle_pair_invariants(d / scale, radii_m[p[:, 0]] / scale, radii_m[p[:, 1]] / scale)
