"""The world of the training frames (``DatasetConfig.world``): cache keys and real-world specs."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from lunanet.detect import datasets as tr  # noqa: E402
from lunanet.errors import ConfigError  # noqa: E402


def test_synthetic_key_is_the_key_from_before_the_world_switch():
    cfg = tr.DatasetConfig(n_frames=10, seed=4)
    old = {k: v for k, v in asdict(cfg).items()
           if k not in ("world", "dem_dir", "map_name", "centre_boxes", "avoid_lon_deg")}
    legacy = hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:12]
    assert cfg.key() == legacy
    assert tr.DatasetConfig(n_frames=10, seed=4, world="real").key() != legacy


def test_real_world_specs_stay_on_the_dem_and_off_the_test_longitudes(monkeypatch):
    monkeypatch.delenv("LUNANET_DEM_DIR", raising=False)
    from lunanet.camera import Camera
    from lunanet.coverage import footprint_margin_deg, frame_covered, touches_lon_bands
    from lunanet.protocol import TRAIN_EXCLUDED_LON_DEG
    from lunanet.world import make_world

    cfg = tr.DatasetConfig(n_frames=6, seed=2, world="real")
    cam = Camera()
    world = make_world("real")
    specs = tr._covered_specs(cfg, cam, world)
    assert len(specs) == 6 and specs == tr._covered_specs(cfg, cam, world)
    for s in specs:
        assert frame_covered(world, s.pose, cam)
        assert not touches_lon_bands(s.lat_deg, s.lon_deg,
                                     footprint_margin_deg(cam, s.alt_m / 1e3),
                                     TRAIN_EXCLUDED_LON_DEG)
    # A DEM over the WAC test strip only leaves nothing to train on: a clear error.
    from lunanet.render.dem import Dem

    strip = Dem.from_array(np.zeros((64, 64), np.float32), lat_max_deg=5.0, lon_min_deg=80.0,
                           deg_per_px=0.25)
    with pytest.raises(Exception, match="no training frame fits"):
        tr._covered_specs(cfg, cam, make_world("real", dem=strip))


def test_synthetic_training_frames_keep_off_the_excluded_bands() -> None:
    """No training frame of any world may see the WAC test strip or the held-out band."""
    from lunanet.camera import Camera
    from lunanet.coverage import footprint_margin_deg, touches_lon_bands
    from lunanet.detect.datasets import DatasetConfig, _covered_specs
    from lunanet.protocol import TRAIN_EXCLUDED_LON_DEG
    from lunanet.world import make_world

    cam = Camera()
    cfg = DatasetConfig(n_frames=200, seed=5)
    specs = _covered_specs(cfg, cam, make_world("synthetic", seed=0))
    assert len(specs) == 200
    assert not any(touches_lon_bands(s.lat_deg, s.lon_deg, footprint_margin_deg(cam, s.alt_km),
                                     TRAIN_EXCLUDED_LON_DEG) for s in specs)
    # The legacy sampler (data sets of runs 1-4) did draw frames there.
    from lunanet.protocol import sample_training_specs

    old = sample_training_specs(200, 5, region="train", camera=cam)
    assert any(touches_lon_bands(s.lat_deg, s.lon_deg, footprint_margin_deg(cam, s.alt_km),
                                 TRAIN_EXCLUDED_LON_DEG) for s in old)


def _loky_children() -> list[int]:
    found = []
    for d in Path("/proc").iterdir():
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == os.getpid() and fields[0] not in "ZX" and b"popen_loky" in cmd:
            found.append(int(d.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_rendering_in_several_processes_gives_the_same_frames(tmp_path):
    cfg = tr.DatasetConfig(n_frames=5, seed=3, exclude_test_bands=True)
    one = tr.build_dataset(cfg, progress=False)
    two = tr.build_dataset(cfg, progress=False, n_jobs=2)
    np.testing.assert_array_equal(one.images, two.images)
    np.testing.assert_array_equal(one.masks, two.masks)
    np.testing.assert_array_equal(one.truth, two.truth)
    np.testing.assert_array_equal(one.offsets, two.offsets)
    assert one.meta == two.meta
    assert _loky_children() == []  # the workers went with the call
    with pytest.raises(ConfigError, match="n_jobs"):
        tr.build_dataset(cfg, progress=False, n_jobs=0)


def test_chunks_keep_order_and_cover_everything():
    from lunanet.detect.datasets import _chunks

    items = list(range(23))
    for n in (1, 2, 5, 40):
        parts = _chunks(items, n)
        assert [x for p in parts for x in p] == items and all(parts)
        assert len(parts) <= 4 * n
    assert _chunks([], 3) == []


@pytest.mark.skipif(not os.environ.get("LUNANET_REAL_DIR"), reason="needs the WAC mosaic")
def test_wac_frames_cut_in_several_processes_are_the_same():
    from lunanet.catalog import load_catalog
    from lunanet.detect.datasets import build_wac_dataset

    cat = load_catalog()
    one = build_wac_dataset("val", 6, 4, catalog=cat, progress=False)
    two = build_wac_dataset("val", 6, 4, catalog=cat, progress=False, n_jobs=2)
    np.testing.assert_array_equal(one.images, two.images)
    np.testing.assert_array_equal(one.masks, two.masks)
    np.testing.assert_array_equal(one.truth, two.truth)
    assert one.meta == two.meta
