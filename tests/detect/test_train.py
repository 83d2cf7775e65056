"""Training: data sets, loss, resume, export (frame sampling: tests/test_protocol.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lunanet.detect.lunanet import LunaNetDetector, load_weights
from lunanet.detect.train import (
    DatasetConfig,
    RimDataset,
    TrainConfig,
    export_weights,
    load_dataset,
    make_synthetic_dataset,
    rim_loss,
    train,
)
from lunanet.errors import ConfigError, DataNotFoundError, ModelError
from lunanet.files import sha256_file


def test_dataset_save_load_subset(tmp_path: Path) -> None:
    ds = make_synthetic_dataset(6, seed=1, size=48)
    assert ds.images.shape == ds.masks.shape == (6, 48, 48)
    assert set(np.unique(ds.masks)) <= {0, 1} and ds.masks.any()
    p = ds.save(tmp_path / "d.npz")
    back = load_dataset(p)
    np.testing.assert_array_equal(back.images, ds.images)
    np.testing.assert_array_equal(back.truth, ds.truth)
    sub = ds.subset(np.array([4, 1]))
    np.testing.assert_array_equal(sub.frame_truth(0)[0], ds.frame_truth(4)[0])
    np.testing.assert_array_equal(make_synthetic_dataset(6, seed=1, size=48).images, ds.images)
    with pytest.raises(DataNotFoundError):
        load_dataset(tmp_path / "none.npz")
    (tmp_path / "bad.npz").write_bytes(b"zzz")
    with pytest.raises(ConfigError):
        load_dataset(tmp_path / "bad.npz")
    with pytest.raises(ConfigError):
        RimDataset(ds.images, ds.masks[:3], ds.truth, ds.catalog_id, ds.offsets)


def test_rim_loss_prefers_the_true_rings() -> None:
    y = torch.zeros(1, 1, 32, 32)
    y[0, 0, 10, 5:25] = 1
    good = torch.where(y > 0, 6.0, -6.0)
    zero = torch.full_like(y, -6.0)  # predicts no rim at all: cheap in plain BCE
    assert rim_loss(good, y) < 0.1 * rim_loss(zero, y)
    assert rim_loss(zero, y, dice_weight=0) < rim_loss(zero, y)


def _cfg(tmp_path: Path, **kw) -> TrainConfig:
    base = dict(out_dir=str(tmp_path / "run"), dataset=DatasetConfig(n_frames=24, seed=0),
                width=4, steps=6, batch_size=2, crop_px=32, val_every=3, val_frames=3,
                warmup_steps=2, synthetic=True, val_fraction=0.2, threads=1)
    base.update(kw)
    return TrainConfig(**base)


def test_resumed_training_equals_uninterrupted(tmp_path: Path) -> None:
    a = train(_cfg(tmp_path / "a"), progress=False)
    cfg_b = _cfg(tmp_path / "b")
    part = train(cfg_b, progress=False, stop_at_step=4)
    assert part.step == 4 and not part.finished
    b = train(cfg_b, progress=False, resume=True)
    assert a.finished and b.finished and b.step == 6
    wa = torch.load(a.checkpoint, weights_only=True)["model"]
    wb = torch.load(b.checkpoint, weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    log = [json.loads(line) for line in Path(b.out_dir, "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [3, 6]
    assert {"val_loss", "val_f1@0.9", "train_loss", "val_rim_p90"} <= set(log[0])
    calib = json.loads(Path(b.out_dir, "calibration.json").read_text())
    assert calib["paper_threshold"] == 0.9 and len(calib["table"]) >= 5


def test_resume_needs_a_checkpoint_of_the_same_configuration(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="nothing to resume"):
        train(_cfg(tmp_path / "x"), progress=False, resume=True)
    train(_cfg(tmp_path / "y", steps=2), progress=False)
    with pytest.raises(ConfigError, match="width"):
        train(_cfg(tmp_path / "y", steps=2, width=8), progress=False, resume=True)


def test_export_makes_a_loadable_checked_weights_file(tmp_path: Path) -> None:
    r = train(_cfg(tmp_path, steps=3), progress=False)
    out = tmp_path / "w.pt"
    info = export_weights(r.best_checkpoint, out)
    assert info["sha256"] == sha256_file(out)
    assert json.loads((tmp_path / "w.sha256.json").read_text())["sha256"] == info["sha256"]
    calib = json.loads(Path(r.out_dir, "calibration.json").read_text())
    assert info["threshold"] == calib["best_threshold"]
    model, meta = load_weights(out)
    assert model.config.width == 4 and meta["meta"]["step"] == r.step
    det = LunaNetDetector(out)
    assert det.threshold == info["threshold"]
    det.detect(np.zeros((32, 32), np.uint8))
    fixed = export_weights(r.best_checkpoint, tmp_path / "w2.pt", threshold=0.9)
    assert LunaNetDetector(tmp_path / "w2.pt").threshold == 0.9 == fixed["threshold"]
    with pytest.raises(ModelError):
        export_weights(out, tmp_path / "w3.pt")  # a weights file is not a checkpoint
    with pytest.raises(ConfigError):
        export_weights(r.best_checkpoint, tmp_path / "w4.pt", threshold=1.5)


@pytest.mark.parametrize("kw", [{"crop_px": 30}, {"steps": 0}, {"val_fraction": 1.0},
                                {"lr": 0.0}, {"width": 0}])
def test_bad_training_config(kw: dict, tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        _cfg(tmp_path, **kw)


def test_fine_tuning_starts_from_the_given_weights(tmp_path: Path) -> None:
    first = train(_cfg(tmp_path / "a", steps=3), progress=False)
    start = torch.load(first.best_checkpoint, weights_only=True)["model"]
    # One step at a tiny learning rate: the weights stay next to the initial ones.
    tuned = train(_cfg(tmp_path / "b", steps=1, lr=1e-9, lr_min=0.0, warmup_steps=1,
                       init_from=first.best_checkpoint), progress=False)
    after = torch.load(tuned.checkpoint, weights_only=True)["model"]
    learned = [k for k in start if "running" not in k and "num_batches" not in k]  # not BN stats
    assert all(torch.allclose(start[k], after[k], atol=1e-5) for k in learned)
    fresh = torch.load(train(_cfg(tmp_path / "c", steps=1, lr=1e-9, lr_min=0.0,
                                  warmup_steps=1, seed=3), progress=False).checkpoint,
                       weights_only=True)["model"]
    assert not all(torch.allclose(start[k], fresh[k], atol=1e-5) for k in learned)
    with pytest.raises(ConfigError, match="init-from"):
        train(_cfg(tmp_path / "d", width=8, init_from=first.best_checkpoint), progress=False)


def test_recalibration_redoes_the_threshold_table_with_the_current_post_processing(
        tmp_path: Path) -> None:
    from lunanet.detect.train import recalibrate

    r = train(_cfg(tmp_path, steps=3), progress=False)
    calib_path = Path(r.out_dir, "calibration.json")
    calib_path.unlink()
    out = recalibrate(r.best_checkpoint, progress=False)
    saved = json.loads(calib_path.read_text())
    assert saved["best_threshold"] == out["best_threshold"]
    assert saved["n_frames"] == 5  # every validation frame of the 24 (val_fraction 0.2)
    assert saved["postprocess"]["hole_fit"] is True and len(saved["table"]) >= 5
    assert recalibrate(r.best_checkpoint, n_frames=2, progress=False)["n_frames"] == 2
    with pytest.raises(DataNotFoundError):
        recalibrate(tmp_path / "missing.pt", progress=False)


def test_train_calibrate_export_from_the_command_line(tmp_path: Path) -> None:
    from lunanet.cli import main

    run = tmp_path / "run"
    assert main(["train", "--out", str(run), "--synthetic", "--frames", "20", "--steps", "2",
                 "--width", "4", "--val-every", "2", "--threads", "1", "--quiet"]) == 0
    js = tmp_path / "cal.json"
    assert main(["train", "--calibrate", str(run / "best.pt"), "--calibrate-frames", "2",
                 "--json", str(js), "--quiet"]) == 0
    assert json.loads(js.read_text())["n_frames"] == 2
    assert main(["train", "--out", str(tmp_path / "ft"), "--synthetic", "--frames", "20",
                 "--steps", "1", "--width", "4", "--val-every", "1", "--threads", "1",
                 "--init-from", str(run / "best.pt"), "--warmup-steps", "1",
                 "--pos-weight", "1.5", "--device", "auto", "--loader-threads", "2",
                 "--quiet"]) == 0
    saved = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert saved["init_from"] == str(run / "best.pt") and saved["pos_weight"] == 1.5
    assert saved["device"] == "auto" and saved["loader_threads"] == 2
    assert main(["train", "--out", str(tmp_path / "bad"), "--synthetic", "--steps", "1",
                 "--device", "gpu", "--quiet"]) == 2
    weights = tmp_path / "w.pt"
    assert main(["train", "--export", str(run / "best.pt"), "--weights-out", str(weights),
                 "--quiet"]) == 0
    assert LunaNetDetector(weights).threshold == json.loads(js.read_text())["best_threshold"]
    assert main(["train", "--calibrate", str(tmp_path / "none.pt"), "--quiet"]) == 2


def test_batches_drawn_ahead_do_not_depend_on_the_threads_and_resume_exactly(
        tmp_path: Path) -> None:
    one = train(_cfg(tmp_path / "one", loader_threads=1), progress=False)
    three = train(_cfg(tmp_path / "three", loader_threads=3), progress=False)
    cfg = _cfg(tmp_path / "part", loader_threads=2)
    train(cfg, progress=False, stop_at_step=4)
    resumed = train(cfg, progress=False, resume=True)
    serial = train(_cfg(tmp_path / "serial"), progress=False)
    w = [torch.load(r.checkpoint, weights_only=True)["model"]
         for r in (one, three, resumed, serial)]
    assert all(torch.equal(w[0][k], w[1][k]) and torch.equal(w[0][k], w[2][k]) for k in w[0])
    # Drawn ahead, batch k has its own seeded generator: another stream than the serial one.
    assert not all(torch.equal(w[0][k], w[3][k]) for k in w[0])


def test_device_names_and_a_missing_gpu_are_refused_clearly(tmp_path: Path,
                                                            monkeypatch) -> None:
    from lunanet.detect.train import resolve_device

    for bad in ("gpu", "cuda:x", "CUDA"):
        with pytest.raises(ConfigError, match="cpu, cuda, cuda:N or auto"):
            _cfg(tmp_path, device=bad)
    with pytest.raises(ConfigError, match="loader_threads"):
        _cfg(tmp_path, loader_threads=-1)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="sees no CUDA GPU"):
        train(_cfg(tmp_path / "cuda", device="cuda"), progress=False)
    assert resolve_device("auto") == torch.device("cpu") == resolve_device("cpu")
    auto = train(_cfg(tmp_path / "auto", device="auto"), progress=False)
    plain = train(_cfg(tmp_path / "plain"), progress=False)
    wa = torch.load(auto.checkpoint, weights_only=True)["model"]
    wp = torch.load(plain.checkpoint, weights_only=True)["model"]
    assert all(torch.equal(wa[k], wp[k]) for k in wa)


def test_device_is_not_identity_and_old_checkpoints_resume(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path / "r")
    train(cfg, progress=False, stop_at_step=3)
    # A checkpoint written before `device` and `loader_threads` existed resumes as their defaults.
    ck_path = Path(cfg.out_dir, "checkpoint.pt")
    ck = torch.load(ck_path, weights_only=True)
    for k in ("device", "loader_threads"):
        del ck["train_config"][k]
    torch.save(ck, ck_path)
    r = train(_cfg(tmp_path / "r", device="auto"), progress=False, resume=True)
    assert r.finished
    with pytest.raises(ConfigError, match="loader_threads"):
        train(_cfg(tmp_path / "r", loader_threads=2, steps=8), progress=False, resume=True)


def test_unknown_ground_is_left_out_of_the_loss() -> None:
    """Pixels marked invalid (a missing LU tile) do not change the loss, whatever the network
    says there; with every pixel valid the loss is the unmasked one."""
    g = torch.Generator().manual_seed(0)
    y = (torch.rand(2, 1, 32, 32, generator=g) > 0.9).float()
    logits = torch.randn(2, 1, 32, 32, generator=g)
    valid = torch.ones_like(y)
    valid[:, :, :, 16:] = 0
    other = logits.clone()
    other[:, :, :, 16:] = 8.0  # confident rims on unknown ground
    a = rim_loss(logits, y, valid=valid)
    assert float(a) == pytest.approx(float(rim_loss(other, y, valid=valid)), rel=1e-6)
    assert float(rim_loss(other, y)) != pytest.approx(float(rim_loss(logits, y)), rel=1e-3)
    assert float(rim_loss(logits, y, valid=torch.ones_like(y))) == pytest.approx(
        float(rim_loss(logits, y)), rel=1e-5)


def test_valid_masks_travel_with_the_data_set(tmp_path: Path) -> None:
    from lunanet.detect.datasets import concat_datasets
    from lunanet.detect.train import _sample_batch

    ds = make_synthetic_dataset(4, seed=2, size=48)
    valid = np.ones_like(ds.masks)
    valid[1, :, :24] = 0
    part = RimDataset(ds.images, ds.masks, ds.truth, ds.catalog_id, ds.offsets, dict(ds.meta),
                      valid)
    assert part.content_sha256() != ds.content_sha256()
    back = load_dataset(part.save(tmp_path / "v.npz"))
    np.testing.assert_array_equal(back.valid, valid)
    assert load_dataset(ds.save(tmp_path / "plain.npz")).valid is None
    np.testing.assert_array_equal(part.subset(np.array([1])).valid[0], valid[1])
    both = concat_datasets([ds, part])
    assert both.valid.shape == both.masks.shape
    assert both.valid[:4].all() and not both.valid[5].all()
    with pytest.raises(ConfigError):
        RimDataset(ds.images, ds.masks, ds.truth, ds.catalog_id, ds.offsets, {}, valid[:2])
    # Crops: the valid crop turns and flips with its image; without one, the draws (and so
    # the batches) are those of a set without a valid mask.
    x1, y1, v1 = _sample_batch(part, np.array([1]), np.random.default_rng(5), 6, 32)
    x0, y0, v0 = _sample_batch(ds, np.array([1]), np.random.default_rng(5), 6, 32)
    assert v0 is None and torch.equal(x0, x1) and torch.equal(y0, y1)
    assert 0 < float(v1.mean()) < 1


def test_labelled_ground_marks_the_covered_tiles() -> None:
    from lunanet.camera import Camera
    from lunanet.catalog.maps import MapCoverage
    from lunanet.detect.datasets import labelled_ground
    from lunanet.render import pose_over

    cam = Camera(64, 64, 30.0)
    cov = MapCoverage(((0.0, 30.0, 0.0, 30.0),), 1.0, "test")
    inside = labelled_ground(cov, cam, pose_over(10.0, 10.0, 100.0))
    assert inside.dtype == np.uint8 and inside.all()
    edge = labelled_ground(cov, cam, pose_over(10.0, 0.0, 100.0))  # the tile's west edge
    assert 0.3 < edge.mean() < 0.7
    assert not labelled_ground(cov, cam, pose_over(-10.0, 10.0, 100.0)).any()
