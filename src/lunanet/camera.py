"""Pinhole camera, nadir attitude, and projection of points and crater rims.

Frames
------
Camera frame: x to the right in the image, y down, z along the boresight (out of the lens).
Image coordinates: pixel centres at integers, origin at the centre of the top-left pixel.
A pose holds the camera position in MCMF (m) and the rotation ``R`` taking MCMF vectors into
the camera frame, ``x_cam = R @ (x_mcmf - position)``.

A crater rim is a circle of radius ``rho`` on the plane tangent to the sphere at its centre.
Its image is the conic ``A = H^-T C H^-1`` of the circle's conic ``C = diag(1, 1, -rho^2)``
under the plane-to-image homography ``H = K R [e, n, p - c]`` (Hartley & Zisserman, Multiple
View Geometry, 2nd ed., sec. 2.2.3 and 8.1; Christian, "Lunar crater identification in digital
images", J. Astronaut. Sci. 68, 2021), so its ellipse is exact, not a centre plus a radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lunanet import moon
from lunanet.errors import GeometryError

__all__ = [
    "Camera",
    "Ellipse",
    "MAX_OFF_NADIR_DEG",
    "Pose",
    "SurfaceView",
    "check_off_nadir",
    "conic_to_ellipse",
    "ellipse_to_conic",
    "ellipses_from_conics",
    "nadir_attitude",
    "nadir_in_camera",
    "nadir_pose",
    "oblique_attitude",
    "oblique_pose",
    "project_crater",
    "project_craters",
    "project_points",
    "rim_points",
]


@dataclass(frozen=True)
class Ellipse:
    """An ellipse in the image: centre ``(x, y)`` px, semi-axes ``a >= b`` px, ``theta`` rad.

    ``theta`` is the angle of the major axis from the image x axis towards +y (down), in
    ``[0, pi)``.
    """

    x: float
    y: float
    a: float
    b: float
    theta: float

    def __post_init__(self) -> None:
        vals = (self.x, self.y, self.a, self.b, self.theta)
        if not all(math.isfinite(v) for v in vals):  # math: 20x faster on scalars
            raise GeometryError(f"ellipse parameters must be finite; got {vals}")
        if not (self.a >= self.b > 0):
            raise GeometryError(f"ellipse needs a >= b > 0; got a={self.a}, b={self.b}")

    @property
    def radius(self) -> float:
        """Mean radius ``sqrt(a b)`` in pixels."""
        return math.sqrt(self.a * self.b)

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.a, self.b, self.theta])

    def to_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in ("x", "y", "a", "b", "theta")}

    @classmethod
    def from_array(cls, arr: np.ndarray) -> Ellipse:
        x, y, a, b, t = (float(v) for v in arr)
        return cls(x, y, a, b, t)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with square pixels and no distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fov_deg : float
        Horizontal field of view in degrees, in (0, 180).
    """

    width: int = 256
    height: int = 256
    fov_deg: float = 70.0

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height:
            raise GeometryError("camera width and height must be whole numbers of pixels")
        if self.width < 8 or self.height < 8:
            raise GeometryError(f"camera needs at least 8x8 pixels; got {self.width}x{self.height}")
        if not (0.0 < self.fov_deg < 179.0) or not np.isfinite(self.fov_deg):
            raise GeometryError(f"fov_deg must be in (0, 179); got {self.fov_deg}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.width / np.tan(np.radians(self.fov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the intrinsic matrix
        f = self.focal_px
        return np.array([[f, 0.0, self.cx], [0.0, f, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_inv(self) -> np.ndarray:  # noqa: N802
        f = self.focal_px
        return np.array([[1 / f, 0.0, -self.cx / f], [0.0, 1 / f, -self.cy / f], [0, 0, 1.0]])

    def ground_sample_m(self, altitude_m: float) -> float:
        """Metres per pixel at the image centre for a nadir view from ``altitude_m``."""
        return float(altitude_m) / self.focal_px

    def pixel_rays(self, xy: np.ndarray) -> np.ndarray:
        """Unit line-of-sight vectors in the camera frame for pixel coordinates ``(N, 2)``."""
        xy = np.asarray(xy, dtype=float)
        h = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.K_inv.T
        return h / np.linalg.norm(h, axis=-1, keepdims=True)


@dataclass(frozen=True, eq=False)
class Pose:
    """Camera position (MCMF, m) and attitude ``R`` (MCMF -> camera rotation)."""

    position: np.ndarray
    R: np.ndarray = field(repr=False)  # noqa: N815

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float).reshape(-1)
        r = np.asarray(self.R, dtype=float)
        if p.shape != (3,) or r.shape != (3, 3):
            raise GeometryError(
                f"pose needs a 3-vector position and a 3x3 rotation; got {p.shape}, {r.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
            raise GeometryError("pose position and attitude must be finite (no NaN or inf)")
        if np.linalg.norm(p) <= moon.RADIUS_M:
            raise GeometryError(
                f"camera is inside the Moon: |position| = {np.linalg.norm(p):.1f} m, "
                f"must exceed the radius {moon.RADIUS_M:.1f} m"
            )
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise GeometryError("pose attitude R must be a proper rotation matrix")
        p.setflags(write=False)
        r = r.copy()
        r.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "R", r)

    @property
    def altitude_m(self) -> float:
        return float(np.linalg.norm(self.position) - moon.RADIUS_M)

    @property
    def boresight(self) -> np.ndarray:
        """Boresight direction in MCMF (unit vector)."""
        return self.R[2]


def nadir_attitude(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """MCMF -> camera rotation for a nadir-pointing camera with image x along the ground track.

    Parameters
    ----------
    position, velocity : array_like, shape (3,)
        MCMF position (m) and velocity (m/s). The velocity must not be radial.
    """
    r = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    z = -r / np.linalg.norm(r)
    x = v - np.dot(v, z) * z
    nx = np.linalg.norm(x)
    if not np.isfinite(nx) or nx < 1e-9 * max(np.linalg.norm(v), 1.0):
        raise GeometryError("velocity is radial or zero: the along-track direction is undefined")
    x /= nx
    y = np.cross(z, x)
    return np.stack([x, y, z])


def nadir_pose(position: np.ndarray, velocity: np.ndarray) -> Pose:
    """:class:`Pose` of a nadir-pointing camera at ``position`` moving with ``velocity``."""
    return Pose(np.asarray(position, dtype=float), nadir_attitude(position, velocity))


MAX_OFF_NADIR_DEG = 45.0
"""Largest accepted tilt of the boresight from nadir, degrees (issue 27)."""


def check_off_nadir(off_nadir_deg: float, azimuth_deg: float = 0.0) -> tuple[float, float]:
    """Validated ``(off_nadir_deg, azimuth_deg)`` as floats; :class:`GeometryError` otherwise.

    ``off_nadir_deg`` must be a number in ``[0, MAX_OFF_NADIR_DEG]``, ``azimuth_deg`` any
    finite number (degrees, taken modulo 360).
    """
    vals = []
    for name, v in (("off_nadir_deg", off_nadir_deg), ("off_nadir_azimuth_deg", azimuth_deg)):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise GeometryError(f"{name} must be a number (degrees); got {v!r}")
        if not math.isfinite(float(v)):
            raise GeometryError(f"{name} must be finite; got {v!r}")
        vals.append(float(v))
    if not 0.0 <= vals[0] <= MAX_OFF_NADIR_DEG:
        raise GeometryError(f"off_nadir_deg must be in [0, {MAX_OFF_NADIR_DEG:g}] degrees; "
                            f"got {vals[0]:g}")
    return vals[0], vals[1]


def oblique_attitude(position: np.ndarray, velocity: np.ndarray, off_nadir_deg: float = 0.0,
                     azimuth_deg: float = 0.0) -> np.ndarray:
    """MCMF -> camera rotation of a camera tilted ``off_nadir_deg`` away from nadir.

    The nadir camera of :func:`nadir_attitude` (image x along the ground track, y = z x x) is
    rotated about the horizontal axis ``z x d`` by ``off_nadir_deg``, where ``d`` is the
    horizontal direction ``cos(az) x + sin(az) y`` (``az = azimuth_deg``: 0 tilts the
    boresight forward along the track, 90 towards the image +y side). The boresight then meets
    the ground ahead of (``az = 0``) the sub-camera point, and the image keeps no roll about
    it. ``off_nadir_deg = 0`` returns :func:`nadir_attitude` itself, bit for bit.

    Parameters
    ----------
    position, velocity : array_like, shape (3,)
        MCMF position (m) and velocity (m/s).
    off_nadir_deg : float
        Tilt of the boresight from nadir, degrees, in ``[0, 45]``.
    azimuth_deg : float
        Direction of the tilt from the along-track direction towards image +y, degrees.
    """
    tilt, az = check_off_nadir(off_nadir_deg, azimuth_deg)
    r0 = nadir_attitude(position, velocity)
    if tilt == 0.0:
        return r0
    a, b = math.radians(tilt), math.radians(az)
    # In the nadir camera's own axes the rotation is about k = z x d = (-sin b, cos b, 0).
    k = np.array([-math.sin(b), math.cos(b), 0.0])
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = np.eye(3) + math.sin(a) * kx + (1.0 - math.cos(a)) * (kx @ kx)  # Rodrigues
    # New camera axes, in MCMF, are the rotated nadir axes: rows of (rot @ axes_cam)^T R0.
    return rot.T @ r0


def nadir_in_camera(off_nadir_deg: float = 0.0, azimuth_deg: float = 0.0) -> np.ndarray:
    """The local vertical (down, unit) in the frame of a camera of :func:`oblique_attitude`:
    ``(-sin a cos b, -sin a sin b, cos a)``; ``(0, 0, 1)`` for nadir."""
    tilt, az = check_off_nadir(off_nadir_deg, azimuth_deg)
    a, b = math.radians(tilt), math.radians(az)
    return np.array([-math.sin(a) * math.cos(b), -math.sin(a) * math.sin(b), math.cos(a)])


def oblique_pose(position: np.ndarray, velocity: np.ndarray, off_nadir_deg: float = 0.0,
                 azimuth_deg: float = 0.0) -> Pose:
    """:class:`Pose` with :func:`oblique_attitude` (``off_nadir_deg = 0``: :func:`nadir_pose`)."""
    return Pose(np.asarray(position, dtype=float),
                oblique_attitude(position, velocity, off_nadir_deg, azimuth_deg))


def project_points(camera: Camera, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project MCMF points (m), shape ``(N, 3)``, to pixels.

    Returns
    -------
    xy : numpy.ndarray, shape (N, 2)
        Pixel coordinates (NaN for points behind the camera).
    depth : numpy.ndarray, shape (N,)
        Distance along the boresight, m (negative behind the camera).
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    pc = (pts - pose.position) @ pose.R.T
    depth = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = camera.focal_px
        x = np.where(depth > 0, f * pc[:, 0] / depth + camera.cx, np.nan)
        y = np.where(depth > 0, f * pc[:, 1] / depth + camera.cy, np.nan)
    return np.stack([x, y], axis=-1), depth


def ellipse_to_conic(e: Ellipse | np.ndarray) -> np.ndarray:
    """3x3 symmetric conic matrix ``A`` with ``[x, y, 1] A [x, y, 1]^T = 0`` on the ellipse.

    Normalised so that the value at the centre is -1 (inside negative).
    """
    x, y, a, b, t = e.as_array() if isinstance(e, Ellipse) else np.asarray(e, dtype=float)
    c, s = np.cos(t), np.sin(t)
    rot = np.array([[c, -s], [s, c]])
    m = rot @ np.diag([1 / a**2, 1 / b**2]) @ rot.T
    ctr = np.array([x, y])
    out = np.empty((3, 3))
    out[:2, :2] = m
    out[:2, 2] = out[2, :2] = -m @ ctr
    out[2, 2] = ctr @ m @ ctr - 1.0
    return out


def ellipses_from_conics(conics: np.ndarray) -> np.ndarray:
    """Vectorised conic -> ellipse: ``(N, 3, 3)`` conics to ``(N, 5)`` ``(x, y, a, b, theta)``.

    Rows whose conic is not a real ellipse are NaN.
    """
    A = np.asarray(conics, dtype=float)  # noqa: N806
    a11, a12, a22 = A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]
    b1, b2, c0 = A[:, 0, 2], A[:, 1, 2], A[:, 2, 2]
    det = a11 * a22 - a12 * a12
    out = np.full((A.shape[0], 5), np.nan)
    ok = det > 1e-300 * np.maximum(np.abs(a11 * a22), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = (-a22 * b1 + a12 * b2) / det
        yc = (a12 * b1 - a11 * b2) / det
        k = c0 + b1 * xc + b2 * yc  # conic value at the centre
        # Quadratic form (x - c)^T M (x - c) = -k; normalise so the right side is 1.
        m11, m12, m22 = -a11 / k, -a12 / k, -a22 / k
        tr = m11 + m22
        disc = np.sqrt(np.maximum(((m11 - m22) / 2) ** 2 + m12**2, 0.0))
        lmin = tr / 2 - disc
        lmax = tr / 2 + disc
        ok &= (lmin > 0) & np.isfinite(lmin) & np.isfinite(lmax)
        semi_a = 1 / np.sqrt(lmin)
        semi_b = 1 / np.sqrt(lmax)
        theta = 0.5 * np.arctan2(2 * m12, m11 - m22) + np.pi / 2  # major axis: smallest eigvalue
    theta = np.mod(theta, np.pi)
    out[ok] = np.stack([xc, yc, semi_a, semi_b, theta], axis=-1)[ok]
    return out


def conic_to_ellipse(conic: np.ndarray) -> Ellipse:
    """Ellipse parameters of a single 3x3 conic; raises :class:`GeometryError` if not an ellipse."""
    row = ellipses_from_conics(np.asarray(conic, dtype=float)[None])[0]
    if not np.all(np.isfinite(row)):
        raise GeometryError("the conic is not a real ellipse (hyperbola, parabola or empty)")
    return Ellipse.from_array(row)


def _tangent_axes(centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East and north unit vectors at MCMF points ``(N, 3)`` (:func:`lunanet.moon.tangent_axes`)."""
    return moon.tangent_axes(centers / np.linalg.norm(centers, axis=-1, keepdims=True))


def project_craters(
    camera: Camera, pose: Pose, centers: np.ndarray, radii_m: np.ndarray
) -> np.ndarray:
    """Image ellipses of crater rims, vectorised.

    Parameters
    ----------
    camera, pose : Camera, Pose
    centers : array_like, shape (N, 3)
        MCMF rim-circle centres, m (on or near the surface).
    radii_m : array_like, shape (N,)
        Rim radii, m.

    Returns
    -------
    numpy.ndarray, shape (N, 5)
        ``(x, y, a, b, theta)`` per crater; NaN rows for rims that do not image as an ellipse
        (behind the camera, or crossing the plane through the camera centre).
    """
    c = np.atleast_2d(np.asarray(centers, dtype=float))
    rho = np.asarray(radii_m, dtype=float).reshape(-1)
    if c.shape[0] == 0:
        return np.empty((0, 5))
    east, north = _tangent_axes(c)
    # H = K R [e, n, p - c]  (3x3 per crater), maps plane coordinates (s, t, 1) to the image.
    kr = camera.K @ pose.R
    H = np.empty((len(c), 3, 3))  # noqa: N806
    H[:, :, 0] = east @ kr.T
    H[:, :, 1] = north @ kr.T
    H[:, :, 2] = (c - pose.position) @ kr.T
    # Visible rims lie entirely in front of the camera: every rim point has positive depth.
    rel = (c - pose.position) @ pose.R[2]
    tilt = rho * np.hypot(east @ pose.R[2], north @ pose.R[2])
    front = rel - tilt > 0
    out = np.full((len(c), 5), np.nan)
    if not np.any(front):
        return out
    Hf = H[front]  # noqa: N806
    Hinv = np.linalg.inv(Hf)  # noqa: N806
    C = np.zeros((len(Hf), 3, 3))  # noqa: N806
    C[:, 0, 0] = 1.0
    C[:, 1, 1] = 1.0
    C[:, 2, 2] = -(rho[front] ** 2)
    A = np.transpose(Hinv, (0, 2, 1)) @ C @ Hinv  # noqa: N806
    out[front] = ellipses_from_conics(A)
    return out


def project_crater(
    camera: Camera, pose: Pose, center: np.ndarray, radius_m: float
) -> Ellipse | None:
    """Image ellipse of one crater rim, or ``None`` if it does not image as a full ellipse."""
    row = project_craters(camera, pose, np.asarray(center, dtype=float)[None], [radius_m])[0]
    return None if not np.all(np.isfinite(row)) else Ellipse.from_array(row)


def rim_points(center: np.ndarray, radius_m: float, n: int = 64) -> np.ndarray:
    """``n`` MCMF points (m) on the rim circle of a crater, on its local tangent plane."""
    c = np.asarray(center, dtype=float)[None]
    east, north = _tangent_axes(c)
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return c + radius_m * (np.cos(t)[:, None] * east + np.sin(t)[:, None] * north)


@dataclass(frozen=True, eq=False)
class SurfaceView:
    """What a known pose predicts about the local surface under each pixel.

    For a pixel ``(x, y)`` the ray meets the sphere of radius ``radius_m`` at ``g``; the plane
    tangent there is mapped to the image by ``H = S K R [e, n, g - p]`` (the homography of
    :func:`project_craters`, ``S = diag(sx, sy, 1)`` the pixel scale of an image pyramid
    level). A circle on that plane images as the conic ``H^-T C H^-1``, so an image conic
    ``A`` seen there is, on the ground, the conic ``H^T A H``: :meth:`ground_axis_difference`
    measures a detected ellipse's roundness on the ground rather than in the image
    (Hartley & Zisserman, Multiple View Geometry, 2nd ed., result 2.13; Christian 2021).

    Parameters
    ----------
    camera, pose : Camera, Pose
        The camera and its (known or estimated) pose.
    scale : (float, float)
        ``(sx, sy)``: pixels of the image the view is used on per pixel of ``camera``.
    radius_m : float
        Radius of the sphere the rays are cast on, m (default the Moon's).
    """

    camera: Camera
    pose: Pose
    scale: tuple[float, float] = (1.0, 1.0)
    radius_m: float = moon.RADIUS_M

    def scaled(self, sx: float, sy: float) -> SurfaceView:
        """The same view for an image resampled by ``(sx, sy)`` (pyramid levels)."""
        return SurfaceView(self.camera, self.pose,
                           (self.scale[0] * float(sx), self.scale[1] * float(sy)), self.radius_m)

    def homographies(self, xy: np.ndarray) -> np.ndarray:
        """Ground-plane -> image homographies ``(N, 3, 3)`` at pixels ``xy`` (N, 2) of the
        scaled image; NaN where the ray misses the sphere (sky)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float)).reshape(-1, 2)
        sx, sy = self.scale
        base = np.column_stack([xy[:, 0] / sx, xy[:, 1] / sy])
        rays = self.camera.pixel_rays(base) @ self.pose.R  # camera -> MCMF
        g, hit = moon.ray_sphere(self.pose.position, rays, self.radius_m)
        out = np.full((len(xy), 3, 3), np.nan)
        if not np.any(hit):
            return out
        gh = g[hit]
        east, north = _tangent_axes(gh)
        kr = np.diag([sx, sy, 1.0]) @ self.camera.K @ self.pose.R
        h = np.empty((len(gh), 3, 3))
        h[:, :, 0] = east @ kr.T
        h[:, :, 1] = north @ kr.T
        h[:, :, 2] = (gh - self.pose.position) @ kr.T
        out[hit] = h
        return out

    def ground_axis_difference(self, ellipses: np.ndarray) -> np.ndarray:
        """``(a - b) / a`` of image ellipses ``(N, 5)`` mapped onto the ground plane under
        their centres (0 for the image of a circle there); NaN where the centre sees no
        ground or the mapped conic is no ellipse."""
        ell = np.atleast_2d(np.asarray(ellipses, dtype=float)).reshape(-1, 5)
        out = np.full(len(ell), np.nan)
        if len(ell) == 0:
            return out
        h = self.homographies(ell[:, :2])
        ok = np.all(np.isfinite(h), axis=(1, 2))
        if not np.any(ok):
            return out
        a = np.stack([ellipse_to_conic(e) for e in ell[ok]])
        g = np.transpose(h[ok], (0, 2, 1)) @ a @ h[ok]
        ground = ellipses_from_conics(g)
        out[ok] = (ground[:, 2] - ground[:, 3]) / ground[:, 2]
        return out

    def predicted_axis_ratio(self, xy: np.ndarray) -> np.ndarray:
        """``b / a`` of the image of a small circle on the ground seen at pixels ``xy``
        (N, 2): the foreshortening the view predicts there (~cos of the emission angle for
        a distant camera; 1 for a nadir view); NaN for sky."""
        h = self.homographies(xy)
        w = h[:, 2, 2]
        # Jacobian of (s, t) -> image at the plane origin: (H[:2, :2] w - H[:2, 2] H[2, :2]) / w^2
        jac = (h[:, :2, :2] * w[:, None, None]
               - h[:, :2, 2][:, :, None] * h[:, 2, :2][:, None, :]) / (w * w)[:, None, None]
        sv = np.linalg.svd(np.nan_to_num(jac), compute_uv=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = sv[:, 1] / sv[:, 0]
        ratio[~np.all(np.isfinite(h), axis=(1, 2))] = np.nan
        return ratio
