"""Training data sets: rendered frames, real imagery, and joining data sets of several sources.

:class:`RimDataset` holds frames, rim-ring masks and truth (saved as one ``.npz``);
:func:`build_dataset` renders frames of a world at :func:`lunanet.protocol.sample_training_specs`
places (:class:`DatasetConfig`; never the held-out or test longitude bands);
:func:`build_wac_dataset` cuts orthographic frames from the LROC WAC mosaic (train or validation
region only, see :mod:`lunanet.render.imagery`) at several ground samples, with ring masks of
the Head + Povilaitis catalog rims, as the LunaNet paper and DeepMoon trained;
:func:`concat_datasets` joins data sets into one. No torch here: :mod:`lunanet.detect.train`
trains on them.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lunanet.camera import Camera
from lunanet.errors import ConfigError, DataNotFoundError
from lunanet.files import atomic_write
from lunanet.protocol import FrameSpec, renderer_sha256, sample_training_specs

__all__ = [
    "DatasetConfig",
    "RimDataset",
    "build_dataset",
    "build_wac_dataset",
    "concat_datasets",
    "load_dataset",
    "make_synthetic_dataset",
]


# --------------------------------------------------------------------------------------------
# Frame specifications and the data set
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetConfig:
    """What :func:`build_dataset` renders.

    Parameters
    ----------
    n_frames : int
        Frames in the data set (training plus validation).
    seed : int
        Seed of the frame specifications (and the world, unless ``world_seed`` is set).
    gsd_range_m, sun_el_range_deg : (float, float)
        Ground sample (m/px) and sun elevation (deg) ranges of
        :func:`lunanet.protocol.sample_training_specs`.
    brightness : float
        Renderer brightness (the protocol trains at 1.0 only).
    world_seed : int
        Seed of :func:`lunanet.world.default_world` (the true crater set).
    mask_width_px : int or None
        Rim-ring width of the target masks, px (None: the renderer's default of 1 px). Two
        pixels give the network a target it can localise at CPU-trainable widths; skeleton
        thinning in post-processing brings the ring back to its centre line.
    world : {"synthetic", "real"}
        The world the frames are rendered in (:func:`lunanet.world.make_world`). In the real
        world only frames that see covered DEM ground and keep their footprint off the
        real-imagery test strips (``lunanet.protocol.TRAIN_EXCLUDED_LON_DEG``) are kept
        (see :func:`build_dataset`).
    dem_dir : str or None
        The real world's DEM folder (``None``: the usual search, ``$LUNANET_DEM_DIR`` first).
    exclude_test_bands : bool
        Keep every frame's footprint off ``TRAIN_EXCLUDED_LON_DEG`` in the synthetic world too
        (the default: the data rule of the real-imagery protocol). ``False`` reproduces the
        data sets made before the rule (runs 1-4), whose synthetic frames could see 75-105 E.
    map_name : {"head-povilaitis", "lu1319381", "auto"}
        The world's crater map (:func:`lunanet.catalog.load_map`), hence the labels. With a
        map complete to a size somewhere (LU1319381's tiles), each frame also gets a
        :attr:`RimDataset.valid` mask: 0 where its ground lies outside that coverage.
    centre_boxes : tuple of (lat_min, lat_max, lon_min, lon_max) or None
        Keep only frames centred in one of these boxes (deg), e.g. the 256 px/deg DEM blocks.
    avoid_lon_deg : tuple of (lon_min, lon_max)
        Longitude bands (deg) no footprint may touch, besides ``TRAIN_EXCLUDED_LON_DEG``
        (e.g. the WAC validation region, to keep validation ground out of training).
    """

    n_frames: int = 3000
    seed: int = 0
    gsd_range_m: tuple[float, float] = (150.0, 1000.0)
    sun_el_range_deg: tuple[float, float] = (10.0, 60.0)
    brightness: float = 1.0
    world_seed: int = 0
    mask_width_px: int | None = 2
    world: str = "synthetic"
    dem_dir: str | None = None
    exclude_test_bands: bool = True
    map_name: str = "head-povilaitis"
    centre_boxes: tuple[tuple[float, float, float, float], ...] | None = None
    avoid_lon_deg: tuple[tuple[float, float], ...] = ()

    def key(self) -> str:
        """Short hash naming the cache of this configuration.

        ``world = "synthetic"``, ``dem_dir = None`` and the map, box and band settings at
        their defaults are left out of the hashed text, so older caches keep their keys.
        """
        d = asdict(self)
        for name, default in (("map_name", "head-povilaitis"), ("centre_boxes", None),
                              ("avoid_lon_deg", ())):
            if d[name] == default or d[name] == []:
                del d[name]
        if not d["exclude_test_bands"]:  # the frames of data sets made before the rule
            del d["exclude_test_bands"]
        if d["world"] == "synthetic":
            del d["world"]
        if d["dem_dir"] is None:
            del d["dem_dir"]
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


@dataclass(frozen=True, eq=False)
class RimDataset:
    """Frames, rim masks and true ellipses, in memory.

    Attributes
    ----------
    images : numpy.ndarray of uint8, shape (N, H, W)
    masks : numpy.ndarray of uint8 {0, 1}, shape (N, H, W)
    truth : numpy.ndarray, shape (K, 5)
        True ellipses of all frames, concatenated; frame ``i`` owns rows
        ``offsets[i]:offsets[i + 1]``.
    catalog_id : numpy.ndarray of int, shape (K,)
        Catalog row per true crater, -1 for background craters.
    offsets : numpy.ndarray of int, shape (N + 1,)
    meta : dict
        How the data set was made (configuration, frame specifications).
    valid : numpy.ndarray of uint8 {0, 1}, shape (N, H, W), or None
        Where the mask is a label: 1 on ground whose map lists every crater the frame can
        show, 0 on unknown ground (a missing LU1319381 tile), whose pixels the training loss
        leaves out (an unlisted crater there is not evidence of no crater). ``None``: every
        pixel is labelled.
    """

    images: np.ndarray
    masks: np.ndarray
    truth: np.ndarray
    catalog_id: np.ndarray
    offsets: np.ndarray
    meta: dict = field(default_factory=dict)
    valid: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.images.shape != self.masks.shape or self.images.ndim != 3:
            raise ConfigError(
                f"images and masks must both be (N, H, W); got {self.images.shape} and "
                f"{self.masks.shape}"
            )
        if self.valid is not None and self.valid.shape != self.masks.shape:
            raise ConfigError(f"valid must have the masks' shape {self.masks.shape}; got "
                              f"{self.valid.shape}")
        if len(self.offsets) != len(self.images) + 1 or self.offsets[-1] != len(self.truth):
            raise ConfigError("truth offsets do not fit the number of frames and ellipses")

    def __len__(self) -> int:
        return len(self.images)

    def frame_truth(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """True ellipses ``(M, 5)`` and catalog ids ``(M,)`` of frame ``i``."""
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        return self.truth[lo:hi], self.catalog_id[lo:hi]

    def subset(self, index: np.ndarray) -> RimDataset:
        """The frames ``index`` (in that order)."""
        idx = np.asarray(index, dtype=int)
        parts = [self.frame_truth(i) for i in idx]
        counts = np.array([len(t) for t, _ in parts], dtype=int)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        truth = np.concatenate([t for t, _ in parts]) if parts else np.empty((0, 5))
        cid = np.concatenate([c for _, c in parts]) if parts else np.empty(0, dtype=np.int64)
        return RimDataset(self.images[idx], self.masks[idx], truth.reshape(-1, 5),
                          cid.astype(np.int64), offsets, dict(self.meta),
                          None if self.valid is None else self.valid[idx])

    def content_sha256(self) -> str:
        """Hex SHA-256 of the data set's own content (every array's dtype, shape and bytes,
        and the metadata): stored by :meth:`save`, checked when a cache is read."""
        h = hashlib.sha256(b"lunanet-rim-dataset v1")
        arrays = [self.images, self.masks, self.truth, self.catalog_id, self.offsets]
        if self.valid is not None:  # left out when absent: older data sets keep their digest
            arrays.append(self.valid)
        for arr in arrays:
            a = np.ascontiguousarray(arr)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        h.update(json.dumps(self.meta, sort_keys=True).encode())
        return h.hexdigest()

    def save(self, path: str | os.PathLike) -> Path:
        """Write a compressed ``.npz`` atomically, with its :meth:`content_sha256`."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        digest = self.content_sha256()
        extra = {} if self.valid is None else {"valid": self.valid}
        return atomic_write(path, lambda tmp: np.savez_compressed(
            tmp, images=self.images, masks=self.masks, truth=self.truth,
            catalog_id=self.catalog_id, offsets=self.offsets,
            meta=np.array(json.dumps(self.meta)), content_sha256=np.array(digest), **extra,
        ), suffix=".npz")


def load_dataset(path: str | os.PathLike) -> RimDataset:
    """Read a data set written by :meth:`RimDataset.save`."""
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"no data set at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return RimDataset(z["images"], z["masks"], z["truth"], z["catalog_id"],
                              z["offsets"], json.loads(str(z["meta"])),
                              z["valid"] if "valid" in z.files else None)
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"{path} is not a LunaNet training data set ({exc})") from exc


def _read_cache(path: str | os.PathLike | None) -> RimDataset | None:
    """The data set cached at ``path`` when it is there and intact (its stored content
    checksum matches, :meth:`RimDataset.content_sha256`); else ``None`` (rendered again),
    with a one-line note on stderr when a file was there but is not trusted."""
    if path is None or not Path(path).is_file():
        return None
    import sys

    try:
        ds = load_dataset(path)
        with np.load(path, allow_pickle=False) as z:
            stored = str(z["content_sha256"]) if "content_sha256" in z.files else None
    except (ConfigError, OSError, ValueError) as exc:
        why = f"unreadable ({' '.join(str(exc).split())[:120]})"
    else:
        if stored is not None and stored == ds.content_sha256():
            return ds
        why = "no content checksum" if stored is None else "content does not match its checksum"
    print(f"note: data-set cache {path} not used ({why}); rendering it again", file=sys.stderr,
          flush=True)
    return None


def build_dataset(
    config: DatasetConfig,
    *,
    camera: Camera | None = None,
    cache: str | os.PathLike | None = None,
    progress: bool = True,
    n_jobs: int = 1,
) -> RimDataset:
    """Render the training data set, or read it from ``cache`` when made with this config.

    Each frame is :func:`lunanet.render.render_frame` at a :class:`lunanet.protocol.FrameSpec`
    from :func:`lunanet.protocol.sample_training_specs` (region ``"train"``); the target is
    its rim-ring mask.
    In the real world (``config.world``) the specifications are drawn in a larger set and the
    first ``n_frames`` that see only covered DEM ground
    (:func:`lunanet.coverage.frame_covered`) and keep their footprint off
    ``TRAIN_EXCLUDED_LON_DEG`` are kept, in order.

    ``n_jobs`` > 1 renders in that many processes (:func:`render_in_parallel`): the same
    frames, bit for bit (each frame is seeded by its specification).
    """
    from tqdm.auto import tqdm

    from lunanet.world import make_world

    ds = _read_cache(cache)
    if ds is not None and ds.meta.get("config_key") == config.key():
        return ds
    cam = camera or Camera()
    if config.world == "wac":
        raise ConfigError("the wac world (real WAC pixels over the WAC test strip) is for "
                          "evaluation only: no training data is rendered in it; use world "
                          "'real' or 'synthetic'")
    world = make_world(config.world, seed=config.world_seed, dem_dir=config.dem_dir,
                       map_name=config.map_name)
    if config.world == "synthetic" and not config.exclude_test_bands:
        specs = sample_training_specs(config.n_frames, config.seed, region="train", camera=cam,
                                      gsd_range_m=config.gsd_range_m,
                                      sun_elevation_deg=config.sun_el_range_deg)
    else:
        specs = _covered_specs(config, cam, world)
    frames = render_in_parallel(
        _render_specs, [(config, cam, chunk) for chunk in _chunks(specs, n_jobs)], n_jobs,
        first=lambda: _render_specs(config, cam, specs, world=world,
                                    bar=tqdm(desc="rendering", total=len(specs),
                                             disable=not progress)))
    images, masks, truths, cids = frames[:4]
    valid = frames[4] if len(frames) > 4 else None
    counts = np.array([len(t) for t in truths])
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    meta = {
        "config": asdict(config),
        "config_key": config.key(),
        "renderer_sha256": renderer_sha256(),
        "camera": {"width": cam.width, "height": cam.height, "fov_deg": cam.fov_deg},
        "specs": [s.to_dict() for s in specs],
        "source": "render_frame",
    }
    ds = RimDataset(images, masks, np.concatenate(truths).reshape(-1, 5),
                    np.concatenate(cids), offsets, meta, valid)
    if cache is not None:
        ds.save(cache)
    return ds


def _chunks(items: list, n_jobs: int) -> list[list]:
    """``items`` in at most ``4 n_jobs`` consecutive pieces (order kept)."""
    k = max(1, min(len(items), 4 * int(n_jobs)))
    bounds = np.linspace(0, len(items), k + 1).round().astype(int)
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def render_in_parallel(fn: Any, chunks: list[tuple], n_jobs: int, *, first: Any) -> tuple:
    """``fn(*chunk)`` for every chunk in ``n_jobs`` processes, results joined in order.

    Each call returns a tuple of per-frame fields, arrays (stacked) or lists (concatenated).
    ``n_jobs`` = 1 runs ``first()`` in this process instead (with its progress bar and already
    opened world).
    """
    if int(n_jobs) != n_jobs or n_jobs < 1:
        raise ConfigError(f"n_jobs must be a whole number >= 1; got {n_jobs}")
    if n_jobs == 1 or len(chunks) <= 1:
        return first()
    from joblib.externals.loky import ProcessPoolExecutor

    # An executor owned by this call (not joblib's reusable one): no worker outlives it.
    executor = ProcessPoolExecutor(max_workers=int(n_jobs))
    ok = False
    try:
        parts = list(executor.map(fn, *zip(*chunks, strict=True)))
        ok = True
    finally:
        executor.shutdown(wait=True, kill_workers=not ok)
    return tuple(np.concatenate(field) if isinstance(field[0], np.ndarray)
                 else [x for piece in field for x in piece] for field in zip(*parts, strict=True))


def _render_specs(config: DatasetConfig, cam: Camera, specs: list[FrameSpec], *,
                  world: Any = None, bar: Any = None) -> tuple:
    """Frames, masks and truth of ``specs`` (the world is opened here when not given)."""
    from lunanet.render import Sun, render_frame
    from lunanet.world import make_world

    if world is None:
        world = make_world(config.world, seed=config.world_seed, dem_dir=config.dem_dir,
                           map_name=config.map_name)
    kwargs: dict[str, Any] = {}
    if config.mask_width_px is not None:
        kwargs["mask_width_px"] = config.mask_width_px
    complete = getattr(world.catalog, "complete", None)
    images = np.empty((len(specs), cam.height, cam.width), np.uint8)
    masks = np.empty_like(images)
    valid = np.ones_like(images) if complete is not None else None
    truths, cids = [], []
    for i, spec in enumerate(specs):
        frame = render_frame(spec.pose, cam, Sun(spec.sun_elevation_deg, spec.sun_azimuth_deg),
                             config.brightness, spec.render_seed, world=world, **kwargs)
        images[i] = frame.image
        masks[i] = frame.mask
        if valid is not None:
            valid[i] = labelled_ground(complete, cam, spec.pose)
        truths.append(np.asarray(frame.truth.ellipses, dtype=float).reshape(-1, 5))
        cids.append(np.asarray(frame.truth.catalog_id, dtype=np.int64).reshape(-1))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if valid is None:
        return images, masks, truths, cids
    return images, masks, truths, cids, valid


def labelled_ground(complete: Any, camera: Camera, pose: Any) -> np.ndarray:
    """uint8 mask of the pixels whose ground (the ray's hit on the reference sphere) lies in
    ``complete``, a :class:`lunanet.catalog.MapCoverage`: where the map lists every crater
    it can, so the rim mask is a label; 0 elsewhere and off the limb.

    The sphere is close enough: the coverage is whole 30-degree tiles, and a few km of relief
    moves a hit by well under a pixel of the tile grid's edge at training altitudes.
    """
    from lunanet import moon

    ys, xs = np.mgrid[0:camera.height, 0:camera.width].astype(float)
    rays = camera.pixel_rays(np.stack([xs, ys], axis=-1)) @ pose.R
    pts, hit = moon.ray_sphere(pose.position, rays, moon.RADIUS_M)
    with np.errstate(invalid="ignore"):
        lat = np.degrees(np.arcsin(np.clip(pts[..., 2] / np.linalg.norm(pts, axis=-1), -1, 1)))
        lon = np.degrees(np.arctan2(pts[..., 1], pts[..., 0]))
    return (hit & complete.covers(lat, lon)).astype(np.uint8)


def _covered_specs(config: DatasetConfig, cam: Camera, world: Any) -> list[FrameSpec]:
    """The first ``config.n_frames`` training specifications allowed in the world.

    Allowed: the footprint keeps off ``TRAIN_EXCLUDED_LON_DEG`` (the real-imagery test strip
    and the held-out band: no training frame of any world may see them) and, in a real world,
    sees only covered DEM ground.

    Drawn from one larger set (its size from the share allowed in a probe set of 2,000), so
    the result depends on the configuration only.
    """
    from lunanet.coverage import (
        footprint_margin_deg,
        frame_covered,
        touches_lon_bands,
        world_coverage,
    )
    from lunanet.orbit import inside_coverage
    from lunanet.protocol import TRAIN_EXCLUDED_LON_DEG

    boxes = world_coverage(world)
    bands = tuple(TRAIN_EXCLUDED_LON_DEG) + tuple(tuple(b) for b in config.avoid_lon_deg)

    def allowed_all(specs: list[FrameSpec]) -> list[bool]:
        # The frame centre first (vectorised, cheap), then the whole footprint.
        lat = np.array([s.lat_deg for s in specs])
        lon = np.array([s.lon_deg for s in specs])
        if boxes is None:
            centre = np.ones(len(specs), bool)
        else:
            centre = inside_coverage(lat, lon, boxes) if len(specs) else np.zeros(0, bool)
        if config.centre_boxes is not None and len(specs):
            centre &= inside_coverage(lat, lon, [tuple(b) for b in config.centre_boxes])
        out = []
        for s, ok in zip(specs, centre, strict=True):
            if ok:
                margin = footprint_margin_deg(cam, s.alt_km)
                ok = (not touches_lon_bands(s.lat_deg, s.lon_deg, margin, bands)
                      and (boxes is None or frame_covered(world, s.pose, cam)))
            out.append(bool(ok))
        return out

    kw = {"region": "train", "camera": cam, "gsd_range_m": config.gsd_range_m,
          "sun_elevation_deg": config.sun_el_range_deg}
    n = int(config.n_frames)
    probe = sample_training_specs(2000, config.seed, **kw)
    share = sum(allowed_all(probe)) / len(probe)
    if n and share == 0:
        raise ConfigError(
            f"no training frame fits the real world's DEM ({world.dem.info()['source']}, "
            f"bounds {world.dem.bounds_deg()} deg) off the test longitudes "
            f"{list(TRAIN_EXCLUDED_LON_DEG)} (0 of 2000 drawn); point LUNANET_DEM_DIR at a "
            "larger DEM or use the synthetic world"
        )
    draw = sample_training_specs(int(np.ceil(1.3 * n / max(share, 1e-9))) + 64, config.seed,
                                 **kw)
    kept = [s for s, ok in zip(draw, allowed_all(draw), strict=True) if ok][:n]
    if len(kept) < n:  # pragma: no cover - 1.3x the expected share plus 64 spare draws
        raise ConfigError(f"only {len(kept)} of {n} training frames fit the real world's DEM; "
                          "ask for fewer frames")
    return kept


def _draw_ring(img: np.ndarray, e: np.ndarray, value: float, thickness: int) -> None:
    x, y, a, b, t = e
    tt = np.linspace(0.0, 2 * np.pi, max(32, int(8 * a)), endpoint=False)
    px = x + a * np.cos(tt) * np.cos(t) - b * np.sin(tt) * np.sin(t)
    py = y + a * np.cos(tt) * np.sin(t) + b * np.sin(tt) * np.cos(t)
    pts = np.round(np.stack([px, py], axis=-1) * 16).astype(np.int32)
    cv2.polylines(img, [pts], True, value, thickness=thickness, lineType=cv2.LINE_8, shift=4)


def make_synthetic_dataset(n: int, seed: int, *, size: int = 64, max_craters: int = 4,
                           ring_width_px: int = 2) -> RimDataset:
    """Tiny frames of shaded bowls and their rim masks, for tests and smoke runs (no renderer).

    Each crater is a bowl lit from a random azimuth (bright on one inner wall, dark on the
    other) with radius 4 to ``size / 5`` px; the mask is its rim ring, ``ring_width_px`` wide.
    Deterministic for ``seed``.
    """
    rng = np.random.default_rng(seed)
    images = np.empty((n, size, size), np.uint8)
    masks = np.zeros((n, size, size), np.uint8)
    truths, cids = [], []
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for i in range(n):
        img = np.full((size, size), 0.45, np.float32)
        az = rng.uniform(0, 2 * np.pi)
        k = int(rng.integers(1, max_craters + 1))
        rows = []
        for _ in range(k):
            r = rng.uniform(4.0, max(4.5, size / 5))
            cx, cy = rng.uniform(r, size - 1 - r, 2)
            d = np.hypot(xx - cx, yy - cy)
            inside = d < r
            shade = ((xx - cx) * np.cos(az) + (yy - cy) * np.sin(az)) / r
            img[inside] += 0.3 * shade[inside]
            rows.append([cx, cy, r, r, 0.0])
            _draw_ring(masks[i], np.array(rows[-1]), 1, ring_width_px)
        img += rng.normal(0.0, 0.02, img.shape).astype(np.float32)
        images[i] = np.clip(img * 255.0, 0, 255).astype(np.uint8)
        truths.append(np.array(rows, dtype=float))
        cids.append(np.arange(k, dtype=np.int64))
    offsets = np.concatenate([[0], np.cumsum([len(t) for t in truths])]).astype(np.int64)
    meta = {"source": "synthetic", "seed": int(seed), "size": int(size)}
    return RimDataset(images, masks, np.concatenate(truths), np.concatenate(cids), offsets, meta)


# --------------------------------------------------------------------------------------------
# Real imagery and joined data sets
# --------------------------------------------------------------------------------------------


def build_wac_dataset(
    split: str,
    n_frames: int,
    seed: int,
    *,
    catalog,
    gsd_range_m: tuple[float, float] | None = None,
    size_px: int = 256,
    mask_width_px: int = 2,
    mask_min_radius_px: float = 2.0,
    real_dir: str | os.PathLike | None = None,
    cache: str | os.PathLike | None = None,
    progress: bool = True,
    n_jobs: int = 1,
) -> RimDataset:
    """Random orthographic WAC frames of a region with catalog ring masks.

    Parameters
    ----------
    split : {"train", "val"}
        WAC region (the test region is refused).
    n_frames, seed : int
        Number of frames and the seed of their placement
        (:func:`lunanet.render.imagery.sample_wac_centres`).
    catalog : lunanet.catalog.CraterCatalog
        Truth source.
    gsd_range_m : (float, float), optional
        Ground samples, m/px, log-uniform (default: native 1,895 m to twice that).
    size_px, mask_width_px : int
        Frame side and ring width, px.
    mask_min_radius_px : float
        Smallest rim drawn in the mask, px (truth keeps rims from 1.5 px).
    real_dir : path, optional
        Folder of the real data set (:func:`lunanet.render.imagery.find_real_dir`).
    cache : path, optional
        ``.npz`` to read when it was made with the same settings, else to write.
    n_jobs : int
        Processes cutting the frames (the same frames whatever the number).
    """
    from tqdm.auto import tqdm

    from lunanet.render.imagery import WAC_GSD_M, sample_wac_centres

    gsd_range = tuple(gsd_range_m) if gsd_range_m is not None else (WAC_GSD_M, 2 * WAC_GSD_M)
    settings: dict[str, Any] = {
        "source": "wac", "split": split, "n_frames": int(n_frames), "seed": int(seed),
        "gsd_range_m": list(gsd_range), "size_px": int(size_px),
        "mask_width_px": int(mask_width_px), "mask_min_radius_px": float(mask_min_radius_px),
    }
    ds = _read_cache(cache)
    if ds is not None and ds.meta.get("settings") == settings:
        return ds
    centres = sample_wac_centres(split, int(n_frames), int(seed), gsd_range_m=gsd_range,
                                 size_px=size_px)
    centres = [tuple(c) for c in centres]
    opts = (split, catalog, size_px, mask_width_px, mask_min_radius_px, real_dir)
    images, masks, truths, cids, names = render_in_parallel(
        _cut_wac, [(opts, chunk) for chunk in _chunks(centres, n_jobs)], n_jobs,
        first=lambda: _cut_wac(opts, centres, bar=tqdm(desc=f"WAC {split}", total=len(centres),
                                                       disable=not progress)))
    offsets = np.concatenate([[0], np.cumsum([len(t) for t in truths])]).astype(np.int64)
    meta = {"settings": settings, "source": "wac", "names": names}
    ds = RimDataset(images, masks, np.concatenate(truths).reshape(-1, 5),
                    np.concatenate(cids).astype(np.int64), offsets, meta)
    if cache is not None:
        ds.save(cache)
    return ds


def _cut_wac(opts: tuple, centres: list[tuple], *, bar: Any = None) -> tuple:
    """WAC frames at ``centres``: images, masks, truth ellipses, catalog ids, frame names."""
    from lunanet.render.imagery import wac_frame

    split, catalog, size_px, mask_width_px, mask_min_radius_px, real_dir = opts
    images = np.empty((len(centres), size_px, size_px), np.uint8)
    masks = np.empty_like(images)
    truths, cids, names = [], [], []
    for i, (lat, lon, gsd) in enumerate(centres):
        fr = wac_frame(split, lat, lon, catalog=catalog, gsd_m=gsd, size_px=size_px,
                       real_dir=real_dir)
        images[i] = fr.image
        big = fr.truth[:, 2] >= mask_min_radius_px
        masks[i] = fr.grid.ring_mask(fr.truth[big], width_px=mask_width_px)
        truths.append(fr.truth)
        cids.append(fr.catalog_id)
        names.append(fr.name)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return images, masks, truths, cids, names


def concat_datasets(parts: list[RimDataset]) -> RimDataset:
    """One data set of several (same frame size), frames in order; ``meta['parts']`` says which.

    Raises
    ------
    ConfigError
        No parts, or frames of different sizes.
    """
    if not parts:
        raise ConfigError("concat_datasets needs at least one data set")
    shapes = {p.images.shape[1:] for p in parts}
    if len(shapes) != 1:
        raise ConfigError(f"data sets to join must have one frame size; got {sorted(shapes)}")
    truth = np.concatenate([p.truth for p in parts]).reshape(-1, 5)
    cid = np.concatenate([p.catalog_id for p in parts]).astype(np.int64)
    counts = np.concatenate([np.diff(p.offsets) for p in parts])
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    starts = np.cumsum([0] + [len(p) for p in parts]).tolist()
    meta = {"parts": [{"start": int(starts[i]), "n": len(p), "meta_source": p.meta.get("source")}
                      for i, p in enumerate(parts)]}
    valid = None
    if any(p.valid is not None for p in parts):  # a part without one is labelled everywhere
        valid = np.concatenate([np.ones_like(p.masks) if p.valid is None else p.valid
                                for p in parts])
    return RimDataset(np.concatenate([p.images for p in parts]),
                      np.concatenate([p.masks for p in parts]), truth, cid, offsets, meta,
                      valid)
