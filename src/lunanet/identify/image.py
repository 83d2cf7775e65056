"""Lost-in-space identification of one image file (``lunanet identify IMAGE``).

The one function of :mod:`lunanet.identify` that runs a detector: it imports
:mod:`lunanet.detect` when called (and torch with it for the LunaNet detector), so importing
:mod:`lunanet.identify` stays numpy/scipy only.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from lunanet.camera import Camera
from lunanet.errors import GeometryError

__all__ = ["identify_image"]


def identify_image(
    path: str | os.PathLike,
    *,
    alt_km: float,
    detector: str = "lunanet",
    fov_deg: float = 70.0,
    attitude: Any = None,
    weights: str | os.PathLike | None = None,
    data_dir: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Detect the crater rims of an image and identify them against the whole catalog.

    Parameters
    ----------
    path : path
        An 8-bit or 16-bit grayscale image (PNG, TIFF) taken by a pinhole camera pointing at
        nadir (square pixels, no distortion).
    alt_km : float
        Approximate altitude of the camera above the 1737.4 km sphere, km.
    detector : {"lunanet", "trinary"}
        Crater detector.
    fov_deg : float
        Horizontal field of view of the camera, deg (the image size sets the pixel count).
    attitude : array_like (3, 3), optional
        MCMF -> camera rotation (e.g. a star tracker's); ``None``: a nadir camera whose rotation
        about the boresight is unknown (recovered).
    weights : path, optional
        LunaNet weights (default: the shipped ones).
    data_dir : path, optional
        Folder of the catalog files (default: the usual places,
        :func:`lunanet.catalog.load_catalog`).

    Returns
    -------
    dict
        ``image``, ``detector``, ``width``, ``height``, ``alt_km_given``, ``fov_deg``,
        ``n_detections``, ``detect_ms``, the fields of
        :meth:`lunanet.identify.Identification.to_dict` (``identified``, ``position_m``,
        ``confidence``, ``refused``, ``reason``, ...), ``index`` (its figures) and ``catalog``
        (``data_dir``, ``craters``).
    """
    from lunanet.catalog import load_catalog
    from lunanet.detect import get_detector, read_image
    from lunanet.identify.identify import identify_craters
    from lunanet.identify.index import load_index

    try:
        alt = float(alt_km)
    except (TypeError, ValueError):
        raise GeometryError(f"--alt-km must be a number of km; got {alt_km!r}") from None
    if not (np.isfinite(alt) and alt > 0):
        raise GeometryError(f"--alt-km must be a finite altitude > 0 km; got {alt_km}")
    img = read_image(path)
    camera = Camera(int(img.shape[1]), int(img.shape[0]), float(fov_deg))
    det = get_detector(detector, **({} if weights is None else {"weights": weights}))
    t0 = time.perf_counter()
    found = det.detect(img)
    detect_ms = (time.perf_counter() - t0) * 1e3
    catalog = load_catalog(data_dir)
    index = load_index(catalog)
    _ = index.baseline_tree if attitude is not None else index.shape_tree  # built, not timed
    ident = identify_craters(found, camera, altitude_m=alt * 1e3, attitude=attitude,
                             index=index)
    return {
        "image": str(path),
        "detector": det.name,
        "width": camera.width,
        "height": camera.height,
        "fov_deg": camera.fov_deg,
        "alt_km_given": alt,
        "n_detections": len(found),
        "detect_ms": detect_ms,
        **ident.to_dict(),
        "index": index.info(),
        "catalog": {"data_dir": catalog.data_dir, "craters": len(catalog)},
    }
