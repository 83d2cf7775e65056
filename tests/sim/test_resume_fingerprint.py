"""A resumed Monte Carlo run never mixes two detector models (issue 18, item 1).

The reproduction of the issue with a tiny real run (synthetic world, 2 trajectories, 4
frames, the truth detector and LunaNet): finish the run, delete one LunaNet trial, replace the
weights, run the same thing again. Before the fix that said "1 trials run, 3 resumed" and mixed
two models in one summary; now it is refused, and nothing in the folder is touched.
"""

from __future__ import annotations

import json
import os
import shutil

import pytest
import torch

import lunanet.detect.lunanet as lunanet_mod
import lunanet.sim.trial as trial_mod
from doubles import synthetic_trial
from lunanet.detect.lunanet import DEFAULT_WEIGHTS, checksum_path, weights_content_sha256
from lunanet.detect.registry import detector_fingerprint
from lunanet.errors import ConfigError
from lunanet.files import sha256_file
from lunanet.sim.montecarlo import run_montecarlo
from lunanet.sim.persistence import RunStore, _canonical, _sha256
from lunanet.sim.scenario import load_config


def _config():
    return load_config(trajectories=2, frames=4, detectors=("truth", "lunanet"),
                       brightness=(1.0,), world="synthetic")


@pytest.fixture
def weights(tmp_path, monkeypatch):
    """A private copy of the shipped weights, loaded as the default by every new detector."""
    w = tmp_path / "weights" / DEFAULT_WEIGHTS.name
    w.parent.mkdir()
    shutil.copy2(DEFAULT_WEIGHTS, w)
    shutil.copy2(checksum_path(DEFAULT_WEIGHTS), checksum_path(w))
    monkeypatch.setattr(lunanet_mod, "DEFAULT_WEIGHTS", w)
    monkeypatch.setattr(trial_mod, "_DETECTORS", {})
    return w


def _reexport(w, threshold: float) -> None:
    """Re-save the weights with another stored threshold, as `lunanet train --export` does
    (new embedded digest and checksum file), then drop the per-process detector cache."""
    blob = torch.load(w, map_location="cpu", weights_only=True)
    blob["postprocess"] = {**blob.get("postprocess", {}), "threshold": float(threshold)}
    if "content_sha256" in blob:
        blob["content_sha256"] = weights_content_sha256(blob)
    torch.save(blob, w)
    checksum_path(w).write_text(json.dumps({"sha256": sha256_file(w)}))
    later = os.stat(w).st_mtime + 10.0
    os.utime(w, (later, later))
    trial_mod._DETECTORS.clear()


def _strip_fingerprints(out) -> int:
    """Make the folder look written before fingerprints were recorded."""
    n = 0
    for path in sorted((out / "trials").glob("*.json")):
        record = json.loads(path.read_text())
        record.pop("checksum")
        record.pop("detector_fingerprint")
        record["checksum"] = _sha256(_canonical(record))
        path.write_text(json.dumps(record, indent=1) + "\n")
        n += 1
    return n


def test_resume_after_new_weights_is_refused(tmp_path, weights):
    cfg, out = _config(), tmp_path / "run"
    first = run_montecarlo(cfg, out, progress=False)
    assert (first.ran, first.resumed) == (4, 0)
    records = [json.loads(p.read_text()) for p in (out / "trials").glob("*.json")]
    assert all(len(r["detector_fingerprint"]) == 64 for r in records)

    # Same detector: resumes silently.
    again = run_montecarlo(cfg, out, progress=False)
    assert (again.ran, again.resumed) == (0, 4)

    victim = next((out / "trials").glob("lunanet__*.json"))
    victim.unlink()
    _reexport(weights, threshold=0.5)
    before = sorted(p.name for p in (out / "trials").iterdir())
    with pytest.raises(ConfigError, match=r"detector 'lunanet' changed.*another --out") as err:
        run_montecarlo(cfg, out, progress=False)
    assert "\n" not in str(err.value) and "truth" not in str(err.value)
    assert sorted(p.name for p in (out / "trials").iterdir()) == before

    # A new folder with the new weights runs fine.
    fresh = run_montecarlo(cfg, tmp_path / "new", progress=False)
    assert (fresh.ran, fresh.resumed) == (4, 0)


def test_trials_without_fingerprint(tmp_path, weights):
    cfg, out = _config(), tmp_path / "run"
    run_montecarlo(cfg, out, progress=False)
    assert _strip_fingerprints(out) == 4
    (next((out / "trials").glob("lunanet__*.json"))).unlink()
    # Detector unchanged (weights older than the records): resumed.
    run = run_montecarlo(cfg, out, progress=False)
    assert (run.ran, run.resumed) == (1, 3)
    # Weights replaced after those records were written: refused for LunaNet only.
    (next((out / "trials").glob("lunanet__*.json"))).unlink()
    _reexport(weights, threshold=0.5)
    with pytest.raises(ConfigError, match=r"detector 'lunanet' changed since 1 of its trials"):
        run_montecarlo(cfg, out, progress=False)


def test_store_refuses_other_fingerprint(tmp_path):
    """The store-level check, without running a detector."""
    cfg = load_config(trajectories=2, frames=15, detectors=("lunanet", "trinary"),
                      brightness=(0.7, 1.0, 1.3), world="synthetic")
    trial = synthetic_trial(cfg, "lunanet", 0.7, 0)
    RunStore(tmp_path, cfg, fingerprints={"lunanet": "a" * 64}).save(trial)
    done, _ = RunStore(tmp_path, cfg, fingerprints={"lunanet": "a" * 64}).scan()
    assert len(done) == 1
    assert len(RunStore(tmp_path, cfg).scan()[0]) == 1  # reports: no check
    with pytest.raises(ConfigError, match="'lunanet' changed since 1 of its trials"):
        RunStore(tmp_path, cfg, fingerprints={"lunanet": "b" * 64}).scan()


def test_fingerprints_tell_settings_apart(weights):
    from lunanet.detect.registry import get_detector

    a = get_detector("lunanet", threads=1)
    assert detector_fingerprint(a) == detector_fingerprint(get_detector("lunanet", threads=1))
    assert detector_fingerprint(a) != detector_fingerprint(get_detector("lunanet", threshold=0.3))
    t = get_detector("trinary")
    assert detector_fingerprint(t) == detector_fingerprint(get_detector("trinary"))
    assert detector_fingerprint(t) != detector_fingerprint(get_detector("trinary", seed=1))
    assert detector_fingerprint(get_detector("truth")) != \
        detector_fingerprint(get_detector("truth", noise_px=2.0))


def test_a_run_resumes_on_another_kind_of_cpu(tmp_path):
    """The arithmetic (bfloat16 where the CPU has it, float32 elsewhere) is not part of the
    model's fingerprint: a folder begun on one kind of CPU resumes on the other, each trial
    recording its arithmetic; trials recorded under the older fingerprints (which named the
    arithmetic) are the same model's."""
    from lunanet.detect.lunanet import LunaNetDetector

    bf, f32 = LunaNetDetector(dtype="bfloat16"), LunaNetDetector(dtype="float32")
    assert bf.fingerprint() == f32.fingerprint()
    assert (bf.arithmetic, f32.arithmetic) == ("bfloat16", "float32")
    assert bf.legacy_fingerprints() == f32.legacy_fingerprints()
    assert bf.fingerprint() not in bf.legacy_fingerprints()

    cfg = load_config(trajectories=2, frames=15, detectors=("lunanet",), brightness=(1.0,),
                      world="synthetic")
    fp = {"lunanet": f32.fingerprint()}
    old = {"lunanet": f32.legacy_fingerprints()[1]}  # written by the older code on bf16
    RunStore(tmp_path, cfg, fingerprints=old).save(synthetic_trial(cfg, "lunanet", 1.0, 0))
    with pytest.raises(ConfigError, match="changed since 1 of its trials"):
        RunStore(tmp_path, cfg, fingerprints=fp).scan()
    ident = {"lunanet": {"aliases": f32.legacy_fingerprints(), "arithmetic": "float32"}}
    store = RunStore(tmp_path, cfg, fingerprints=fp, identities=ident)
    assert len(store.scan()[0]) == 1
    store.save(synthetic_trial(cfg, "lunanet", 1.0, 1))
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "trials").glob("*.json"))]
    assert [r.get("detector_arithmetic") for r in records] == [None, "float32"]
