"""Small synthetic catalogs and frames for the identification tests (no data files)."""

from __future__ import annotations

import numpy as np

from lunanet import camera as cm
from lunanet import moon
from lunanet.catalog import CraterCatalog


def make_catalog(seed: int, *, n: int = 1200, lat_deg: tuple[float, float] = (-14.0, 14.0),
                 lon_deg: tuple[float, float] = (20.0, 48.0)) -> CraterCatalog:
    """``n`` craters uniform on the sphere within a lat/lon box, diameters 5-60 km with a
    power-law density (``N(>D) ~ D^-2``)."""
    rng = np.random.default_rng(seed)
    s0, s1 = np.sin(np.radians(lat_deg))
    lat = np.degrees(np.arcsin(rng.uniform(s0, s1, n)))
    lon = rng.uniform(*lon_deg, n)
    u = rng.uniform(0.0, 1.0, n)
    d = 5.0 / np.sqrt(1.0 - u * (1.0 - (5.0 / 60.0) ** 2))
    return CraterCatalog(lat, lon, d, np.ones(n, dtype=np.int8), np.array([""] * n))


def nadir_pose_at(lat_deg: float, lon_deg: float, alt_m: float, heading_rad: float) -> cm.Pose:
    """A nadir camera over a place, image x ``heading_rad`` from east towards north."""
    from lunanet.identify import nadir_heading_attitude

    p = moon.latlon_to_vector(np.radians(lat_deg), np.radians(lon_deg), alt_m)
    return cm.Pose(p, nadir_heading_attitude(p, heading_rad))


def frame_detections(catalog: CraterCatalog, camera: cm.Camera, pose: cm.Pose, *,
                     seed: int, noise_px: float = 0.5, min_radius_px: float = 3.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The catalog's visible rims as detections (centre noise ``noise_px``), and their
    catalog ids."""
    from lunanet.catalog import visible_craters

    idx, ell = visible_craters(catalog, camera, pose, min_diameter_px=2 * min_radius_px)
    rng = np.random.default_rng(seed)
    ell = ell.copy()
    ell[:, :2] += rng.normal(0.0, noise_px, (len(ell), 2))
    return ell, catalog.ids[idx]
