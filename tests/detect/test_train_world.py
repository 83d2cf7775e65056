"""The world of the training frames (``DatasetConfig.world``): cache keys and real-world specs."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

import numpy as np
import pytest

pytest.importorskip("torch")

from lunanet.detect import datasets as tr  # noqa: E402


def test_synthetic_key_is_the_key_from_before_the_world_switch():
    cfg = tr.DatasetConfig(n_frames=10, seed=4)
    old = {k: v for k, v in asdict(cfg).items() if k not in ("world", "dem_dir")}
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
