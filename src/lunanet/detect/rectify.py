"""Detection in oblique frames through a rectified (nadir-like) view of the ground.

A detector trained on nadir frames sees craters of an oblique frame foreshortened (axis ratio
~cos of the emission angle) and at a coarser, varying scale. With the pose known (star tracker
and filter prior: :class:`lunanet.camera.SurfaceView`), the frame is resampled onto the plane
tangent to the Moon where the boresight meets it, at the ground sample of the image centre
across the tilt (``range / f``): in that image a crater near the centre is round again and about
as large in pixels as at nadir. The detector runs there; each ellipse ``A_r`` (a conic) is mapped
back exactly, ``A = M^-T A_r M^-1`` with ``M`` the homography from the rectified image to the
frame (Hartley & Zisserman, Multiple View Geometry, 2nd ed., result 2.13), so the detections are
the foreshortened ellipses of the frame's own pixels. Rectified-image detections that touch the
part of the canvas the frame does not cover are dropped.

The canvas spans the frame's ground footprint up to ``max_stretch`` times the frame's size on
each side (far beyond the limb's grazing ground an oblique frame has nothing to rectify);
rectified detections are in its pixels, which :func:`lunanet.camera.ellipses_from_conics`
turns back into the frame's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lunanet import moon
from lunanet.camera import SurfaceView, ellipse_to_conic, ellipses_from_conics
from lunanet.errors import GeometryError

__all__ = ["Rectification", "rectification", "rectify_image", "unrectify_ellipses"]


@dataclass(frozen=True, eq=False)
class Rectification:
    """A rectified view: ``M`` (3, 3) maps rectified pixels to frame pixels, ``shape`` is the
    rectified canvas ``(height, width)``, ``gsd_m`` its ground sample (m/px)."""

    M: np.ndarray  # noqa: N815
    shape: tuple[int, int]
    gsd_m: float


def rectification(view: SurfaceView, image_shape: tuple[int, int], *,
                  max_stretch: float = 1.5) -> Rectification:
    """The rectified view of a frame of ``image_shape`` (its own pixels, ``view.scale``
    applied) about the ground point under the image centre.

    Parameters
    ----------
    view : SurfaceView
        The frame's known pose.
    image_shape : (int, int)
        ``(height, width)`` of the frame, px.
    max_stretch : float
        The canvas spans at most this many times the frame's width and height.

    Raises
    ------
    GeometryError
        When the image centre sees no ground.
    """
    h, w = int(image_shape[0]), int(image_shape[1])
    centre = np.array([[(w - 1) / 2.0, (h - 1) / 2.0]])
    hom = view.homographies(centre)[0]  # ground plane (m) -> frame px, about g0
    if not np.all(np.isfinite(hom)):
        raise GeometryError("the image centre sees no ground: nothing to rectify")
    # Plane axes: the frame's x and y directions on the ground, orthonormalised, so the
    # rectified image keeps the frame's orientation.
    jac = hom[:2, :2] * hom[2, 2] - np.outer(hom[:2, 2], hom[2, :2])  # d(px)/d(plane), scaled
    inv = np.linalg.inv(jac)  # columns: plane directions of frame x and y
    ex = inv[:, 0] / np.linalg.norm(inv[:, 0])
    ey = np.array([-ex[1], ex[0]])
    if ey @ inv[:, 1] < 0:
        ey = -ey
    rays = view.camera.pixel_rays(centre / np.array(view.scale))[0] @ view.pose.R
    g, _ = moon.ray_sphere(view.pose.position, rays[None], view.radius_m)
    rng = float(np.linalg.norm(g[0] - view.pose.position))
    gsd = rng / (view.camera.focal_px * float(np.sqrt(view.scale[0] * view.scale[1])))
    # Footprint: the frame's border on the plane, where it meets the ground in front.
    t = np.linspace(0.0, 1.0, 33)
    border = np.concatenate([
        np.stack([t * (w - 1), 0 * t], 1), np.stack([t * (w - 1), 0 * t + h - 1], 1),
        np.stack([0 * t, t * (h - 1)], 1), np.stack([0 * t + w - 1, t * (h - 1)], 1)])
    hinv = np.linalg.inv(hom)
    q = np.column_stack([border, np.ones(len(border))]) @ hinv.T
    front = q[:, 2] > 1e-12 * np.abs(q[:, :2]).max(axis=1)
    st = q[front, :2] / q[front, 2:3]
    uv = np.column_stack([st @ ex, st @ ey]) / gsd
    lim_x, lim_y = max_stretch * w / 2.0, max_stretch * h / 2.0
    if len(uv):
        x0, x1 = max(uv[:, 0].min(), -lim_x), min(uv[:, 0].max(), lim_x)
        y0, y1 = max(uv[:, 1].min(), -lim_y), min(uv[:, 1].max(), lim_y)
    else:
        x0, x1, y0, y1 = -lim_x, lim_x, -lim_y, lim_y
    x0, y0 = np.floor(x0), np.floor(y0)
    width, height = max(int(np.ceil(x1 - x0)) + 1, 16), max(int(np.ceil(y1 - y0)) + 1, 16)
    # rectified (u, v, 1) -> plane (s, t, 1) -> frame px
    to_plane = np.array([[gsd * ex[0], gsd * ey[0], gsd * (x0 * ex[0] + y0 * ey[0])],
                         [gsd * ex[1], gsd * ey[1], gsd * (x0 * ex[1] + y0 * ey[1])],
                         [0.0, 0.0, 1.0]])
    return Rectification(hom @ to_plane, (height, width), gsd)


def rectify_image(image: np.ndarray, rect: Rectification) -> tuple[np.ndarray, np.ndarray]:
    """The rectified image (bilinear, borders replicated) and the mask of canvas pixels the
    frame covers."""
    h, w = rect.shape
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    img = np.ascontiguousarray(image)
    out = cv2.warpPerspective(img, rect.M, (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    ones = np.ones(img.shape[:2], np.uint8)
    cover = cv2.warpPerspective(ones, rect.M, (w, h),
                                flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out, cover.astype(bool)


def unrectify_ellipses(ellipses: np.ndarray, rect: Rectification,
                       cover: np.ndarray | None = None) -> np.ndarray:
    """Rectified-image ellipses ``(N, 5)`` mapped to the frame's pixels (``A = M^-T A_r M^-1``).

    With ``cover``, ellipses whose centre or axis ends lie where the frame does not cover the
    canvas are dropped (their rims were drawn on replicated border pixels).
    """
    ell = np.asarray(ellipses, dtype=float).reshape(-1, 5)
    if len(ell) == 0:
        return np.empty((0, 5))
    if cover is not None:
        h, w = cover.shape
        ok = np.ones(len(ell), bool)
        c, s = np.cos(ell[:, 4]), np.sin(ell[:, 4])
        for du, dv in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
            px = ell[:, 0] + du * ell[:, 2] * c - dv * ell[:, 3] * s
            py = ell[:, 1] + du * ell[:, 2] * s + dv * ell[:, 3] * c
            ix, iy = np.rint(px).astype(int), np.rint(py).astype(int)
            inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
            ok &= inside
            ok[inside] &= cover[iy[inside], ix[inside]]
        ell = ell[ok]
    minv = np.linalg.inv(rect.M)
    conics = np.stack([minv.T @ ellipse_to_conic(e) @ minv for e in ell]) if len(ell) else \
        np.empty((0, 3, 3))
    out = ellipses_from_conics(conics) if len(ell) else np.empty((0, 5))
    return out[np.all(np.isfinite(out), axis=1)]
