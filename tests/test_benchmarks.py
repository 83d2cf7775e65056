"""The benchmarks folder: thin wrappers over lunanet.bench, every JSON under results/."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

import benchmarks  # noqa: E402

BENCH = ROOT / "benchmarks"
WRAPPERS = sorted(p.stem for p in BENCH.glob("bench_*.py"))


def test_no_results_file_outside_the_results_folder():
    assert benchmarks.RESULTS_DIR == BENCH / "results"
    assert not sorted(p.name for p in BENCH.glob("*.json"))


@pytest.mark.parametrize("name", [*WRAPPERS, "__main__", "eval_real"])
def test_every_benchmark_writes_under_results(name):
    mod = importlib.import_module(f"benchmarks.{name}")
    assert mod.DEFAULT_OUT.resolve().parent == benchmarks.RESULTS_DIR, mod.DEFAULT_OUT
    text = (BENCH / f"{name}.py").read_text()
    assert not re.search(r"with_name\(\s*['\"]results_", text)


@pytest.mark.parametrize("name", ["bench_ekf", "bench_render", "bench_dem", "bench_match",
                                  "bench_detect_lunanet", "bench_detect_trinary"])
def test_timing_wrappers_keep_no_statistics_of_their_own(name):
    text = (BENCH / f"{name}.py").read_text()
    assert "np.percentile" not in text and "np.median" not in text
    assert "from lunanet.bench import" in text


def test_bench_catalog_end_to_end(tmp_path):
    from benchmarks import bench_catalog

    out = tmp_path / "catalog.json"
    res = bench_catalog.main(["--poses", "2", "--repeats", "3", "--out", str(out)])
    assert json.loads(out.read_text())["n"] == res["n"] == 3
    assert res["threads"]["opencv"] == 1 and res["catalog_size"] > 1000


def test_bench_ekf_end_to_end(tmp_path, monkeypatch):
    from benchmarks import bench_ekf

    monkeypatch.setattr(bench_ekf, "EKF_SIZES", (10,))
    res = bench_ekf.run(sizes=(10,), repeats=2, warmup=1)
    row = res["results"][0]
    assert row["features"] == 10 and row["state_dim"] == 36
    assert row["update_with_2_new_ms"]["new_per_update"] == 2
    assert row["update_ms"]["features_after"] == row["update_with_2_new_ms"]["features_after"]
    assert row["predict_ms"]["n"] == 2 and res["threads"]["blas"] in (1, None)
