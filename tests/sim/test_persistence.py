"""Run folders: atomic trial files, checksums, config refusal."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from doubles import synthetic_trial
from lunanet.errors import ConfigError
from lunanet.sim.persistence import (
    RunStore,
    atomic_write_bytes,
    trial_key,
    trial_stem,
    trials_equal,
)
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import load_config


@pytest.fixture
def config():
    return load_config(trajectories=2, frames=15, detectors=("lunanet", "trinary"),
                       brightness=(0.7, 1.0))


@pytest.fixture
def store(tmp_path, config):
    return RunStore(tmp_path / "run", config)


def _trial(config, detector="lunanet", brightness=0.7, seed=0, **changes) -> TrialResult:
    t = synthetic_trial(config, detector, brightness, seed)
    if not changes:
        return t
    fields = {**t.scalars(), **{n: getattr(t, n) for n in TrialResult.ARRAY_FIELDS}, **changes}
    return TrialResult(**fields)


def test_round_trip_is_bit_exact(store, config):
    t = _trial(config, meta={"n": np.int64(3), "x": np.float32(0.5), "v": np.arange(3),
                             "tag": ("a", "b")}, elapsed_s=1.25)
    store.save(t)
    back = store.load(trial_key(t))
    for name in TrialResult.ARRAY_FIELDS:
        a, b = getattr(t, name), getattr(back, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    assert back.track_lengths.dtype == np.int64 and back.t.dtype == np.float64
    assert back.detector == "lunanet" and back.brightness == 0.7 and back.seed == 0
    assert back.elapsed_s == 1.25
    assert back.meta == {"n": 3, "x": 0.5, "v": [0, 1, 2], "tag": ["a", "b"]}
    assert trials_equal(t, back)
    assert trials_equal(back, store.load(trial_key(t)))


def test_trials_equal_sees_one_ulp(config):
    a = _trial(config)
    err = a.position_error_m.copy()
    err[-1, 0] = np.nextafter(err[-1, 0], np.inf)
    assert not trials_equal(a, _trial(config, position_error_m=err))
    assert not trials_equal(a, _trial(config, init="perturbed"))
    assert trials_equal(a, _trial(config, elapsed_s=99.0))  # wall time is not a result
    assert not trials_equal(a, _trial(config, elapsed_s=99.0), ignore=())


def test_stems_are_distinct_and_stable():
    keys = [("lunanet", b, s) for b in (0.7, 0.07, 7.0, 1.0, 1.0000000001, 1e-05) for s in (0, 1)]
    stems = [trial_stem(k) for k in keys]
    assert len(set(stems)) == len(stems)
    assert trial_stem(("trinary", 1.3, 7)) == "trinary__b1p3__s000007"
    assert all("/" not in s and " " not in s for s in stems)


def test_layout_and_config_written(store, config, tmp_path):
    root = tmp_path / "run"
    text = (root / "config.toml").read_text()
    assert text.splitlines()[0] == f"# digest: {config.digest()}"
    assert RunStore.read_config(root) == config
    t = _trial(config, "trinary", 1.0, 1)
    store.save(t)
    json_path, npz_path = store.paths(trial_key(t))
    assert json_path.name == "trinary__b1p0__s000001.json" and npz_path.is_file()
    record = json.loads(json_path.read_text())
    assert record["config_digest"] == config.digest()
    assert record["key"] == {"detector": "trinary", "brightness": 1.0, "seed": 1}
    assert len(record["arrays_sha256"]) == 64 and len(record["checksum"]) == 64
    assert not list((root / "trials").glob(".*.tmp"))
    assert oct(json_path.stat().st_mode & 0o777) == oct(0o644)


def test_keys_cover_the_run(store):
    keys = store.keys()
    assert len(keys) == 2 * 2 * 2 and keys == sorted(keys)
    assert keys[0] == ("lunanet", 0.7, 0) and keys[-1] == ("trinary", 1.0, 1)


def test_foreign_trial_refused(store, config):
    with pytest.raises(ValueError, match="not part of this run"):
        store.save(_trial(config, "lunanet", 1.3, 0))
    with pytest.raises(ValueError, match="not part of this run"):
        store.save(_trial(config, "lunanet", 0.7, 5))


def _corrupt_npz_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [
    "flip_npz_byte", "truncate_npz", "delete_npz", "truncate_json", "edit_json_value",
    "empty_json", "swap_key",
])
def test_damaged_trial_is_detected(store, config, damage):
    good = _trial(config, "lunanet", 1.0, 1)
    other = _trial(config, "trinary", 0.7, 0)
    store.save(good)
    store.save(other)
    key = trial_key(good)
    json_path, npz_path = store.paths(key)
    if damage == "flip_npz_byte":
        _corrupt_npz_byte(npz_path)
    elif damage == "truncate_npz":
        npz_path.write_bytes(npz_path.read_bytes()[:-40])
    elif damage == "delete_npz":
        npz_path.unlink()
    elif damage == "truncate_json":
        json_path.write_bytes(json_path.read_bytes()[:50])
    elif damage == "edit_json_value":
        json_path.write_text(json_path.read_text().replace('"init": "truth"', '"init": "trut"'))
    elif damage == "empty_json":
        json_path.write_bytes(b"")
    elif damage == "swap_key":
        # another trial's (valid) record under this trial's name
        ojson, onpz = store.paths(trial_key(other))
        json_path.write_bytes(ojson.read_bytes())
        npz_path.write_bytes(onpz.read_bytes())
    done, damaged = store.scan()
    assert key in damaged and key not in done, damage
    assert trial_key(other) in done
    with pytest.raises(ValueError):
        store.load(key)
    store.discard(key)
    assert not json_path.exists() and not npz_path.exists()
    done_after, damaged_after = store.scan()
    assert list(done_after) == [trial_key(other)] and damaged_after == {}
    assert trials_equal(done_after[trial_key(other)], other)


def test_arrays_without_json_marker_are_unfinished(store, config):
    t = _trial(config)
    store.save(t)
    json_path, _ = store.paths(trial_key(t))
    json_path.unlink()  # the run was killed between the two renames
    done, damaged = store.scan()
    assert done == {} and damaged == {}
    with pytest.raises(FileNotFoundError):
        store.load(trial_key(t))


def test_other_runs_trial_is_not_accepted(tmp_path, config):
    other_cfg = load_config(trajectories=2, frames=16, detectors=("lunanet", "trinary"),
                            brightness=(0.7, 1.0))
    other = RunStore(tmp_path / "other", other_cfg)
    t = _trial(other_cfg)
    other.save(t)
    mine = RunStore(tmp_path / "mine", config)
    for src, dst in zip(other.paths(trial_key(t)), mine.paths(trial_key(t)), strict=True):
        dst.write_bytes(src.read_bytes())
    done, damaged = mine.scan()
    assert "another config" in damaged[trial_key(t)]


def test_changed_config_is_refused(tmp_path, config):
    root = tmp_path / "run"
    store = RunStore(root, config)
    store.save(_trial(config))
    before = sorted(p.name for p in (root / "trials").iterdir())
    changed = load_config(trajectories=2, frames=30, detectors=("lunanet", "trinary"),
                          brightness=(0.7, 1.0))
    with pytest.raises(ConfigError, match=r"different config.*frames: 15 -> 30"):
        RunStore(root, changed)
    nested = load_config(trajectories=2, frames=15, detectors=("lunanet", "trinary"),
                         brightness=(0.7, 1.0), camera={"fov_deg": 60.0})
    with pytest.raises(ConfigError, match=r"camera\.fov_deg: 70\.0 -> 60\.0"):
        RunStore(root, nested)
    assert sorted(p.name for p in (root / "trials").iterdir()) == before
    assert RunStore.read_config(root) == config
    RunStore(root, load_config(trajectories=2, frames=15, detectors=("lunanet", "trinary"),
                               brightness=(0.7, 1.0)))  # an equal config is welcome


def test_edited_or_broken_config_toml_is_refused(tmp_path, config):
    root = tmp_path / "run"
    RunStore(root, config)
    path = root / "config.toml"
    path.write_text(path.read_text().replace("frames = 15", "frames = 16"))
    with pytest.raises(ConfigError, match="edited after the run started"):
        RunStore(root, config)
    path.write_text("frames = [")
    with pytest.raises(ConfigError, match="cannot be read as a run config"):
        RunStore(root, config)


def test_open_existing_and_incomplete(tmp_path, config):
    with pytest.raises(ConfigError, match="not a Monte Carlo run folder"):
        RunStore.open_existing(tmp_path)
    store = RunStore(tmp_path / "run", config)
    store.save(_trial(config))
    reopened = RunStore.open_existing(tmp_path / "run")
    assert reopened.config == config
    with pytest.raises(ConfigError, match="incomplete: 7 of 8 trials"):
        reopened.load_all()
    for key in store.keys():
        store.save(synthetic_trial(config, *key))
    assert [trial_key(t) for t in reopened.load_all()] == store.keys()


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(path, b"new content")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_stale_temporaries_are_removed(tmp_path, config):
    store = RunStore(tmp_path / "run", config)
    stale = store.trials_dir / ".lunanet__b0p7__s000000.npz.abc.tmp"
    stale.write_bytes(b"half")
    old = stale.stat().st_mtime - 60
    os.utime(stale, (old, old))
    RunStore(tmp_path / "run", config).close()  # a reader (no lock) removes nothing
    assert stale.exists()
    RunStore(tmp_path / "run", config, lock=True).close()  # a run, under its lock, does
    assert not stale.exists()


def test_a_run_never_mixes_worlds(tmp_path):
    kw = {"trajectories": 2, "frames": 15, "detectors": ("lunanet",), "brightness": (1.0,)}
    real, syn = load_config(world="real", **kw), load_config(world="synthetic", **kw)
    root = tmp_path / "run"
    RunStore(root, syn).save(_trial(syn, brightness=1.0))
    assert 'kind = "synthetic"' in (root / "config.toml").read_text()
    with pytest.raises(ConfigError, match=r"synthetic world.*--world synthetic to resume"):
        RunStore(root, real)
    assert RunStore(root, syn).scan()[0]  # the same world resumes


def test_folder_from_before_the_world_switch_reads_as_synthetic(tmp_path):
    kw = {"trajectories": 2, "frames": 15, "detectors": ("lunanet",), "brightness": (1.0,)}
    syn = load_config(world="synthetic", **kw)
    root = tmp_path / "old"
    RunStore(root, syn).save(_trial(syn, brightness=1.0))
    # What an old folder holds: the same digest, and no world.kind in its TOML.
    path = root / "config.toml"
    path.write_text(path.read_text().replace('kind = "synthetic"\n', ""))
    assert "kind" not in path.read_text()
    old = RunStore.read_config(root)
    assert old.world.kind == "synthetic" and old.digest() == syn.digest()
    done, damaged = RunStore(root, syn).scan()
    assert len(done) == 1 and not damaged
    with pytest.raises(ConfigError, match="synthetic world"):
        RunStore(root, load_config(**kw))  # the default (real) world is refused
