"""The benchmark suite: the timing helper against known work, the quick suite, the CLI."""

from __future__ import annotations

import json
import math
import time

import pytest

from lunanet import bench
from lunanet.bench import pinned_threads, run_benchmarks, time_stage
from lunanet.cli import main
from lunanet.errors import ConfigError

_STATS = ("median_ms", "p10_ms", "p90_ms", "min_ms", "max_ms", "mean_ms")


def test_time_stage_against_a_known_sleep():
    calls = []
    out = time_stage(lambda: (calls.append(1), time.sleep(0.02)), warmup=2, repeats=5)
    assert len(calls) == 7 and out["n"] == 5
    assert out["min_ms"] >= 19.9  # sleep never returns early
    assert out["median_ms"] < 60.0  # generous: the machine is shared
    assert out["min_ms"] <= out["p10_ms"] <= out["median_ms"] <= out["p90_ms"] <= out["max_ms"]
    assert out["cpu_median_ms"] < 5.0  # sleeping costs no CPU


def test_time_stage_cpu_clock_sees_busy_work():
    def burn():  # at least 15 ms of this process's CPU, however loaded the machine
        c0 = time.process_time()
        while time.process_time() - c0 < 0.015:
            pass

    out = time_stage(burn, warmup=0, repeats=3)
    assert out["cpu_median_ms"] >= 15.0
    assert out["median_ms"] >= out["cpu_median_ms"] - 1.0  # one thread: wall >= CPU


def test_time_stage_setup_is_untimed_and_feeds_fn():
    seen = []
    counter = iter(range(100))

    def setup():
        time.sleep(0.03)
        return next(counter)

    out = time_stage(seen.append, warmup=1, repeats=3, setup=setup)
    assert seen == [0, 1, 2, 3]
    assert out["median_ms"] < 10.0


@pytest.mark.parametrize("kw", [{"repeats": 0}, {"warmup": -1}, {"repeats": 1.5},
                                {"warmup": True}])
def test_time_stage_rejects_bad_counts(kw):
    with pytest.raises(ConfigError):
        time_stage(lambda: None, **kw)


def test_pinned_threads_sets_and_restores():
    import cv2

    cv2.setNumThreads(2)
    with pinned_threads(1) as used:
        assert cv2.getNumThreads() == 1 and used["opencv"] == 1 and used["blas"] == 1
    assert cv2.getNumThreads() == 2


def _fig(median, cpu=1.0):
    return {"median_ms": median, "cpu_median_ms": cpu, "threads": {"torch": 1}}


def test_budgets_judge_the_fastest_thread_count_and_can_fail():
    res = {
        "nav_step_ms": {"1": _fig(70.0), "2": _fig(55.0)},
        "ekf_update_ms": {"300": _fig(6.0)},
        "render_ms": _fig(10.0),
        "detect_ms": {"trinary": {"1": _fig(31.0)}, "lunanet_total": {"1": _fig(49.0)}},
        "match_ms": _fig(5.0),
    }
    b = bench._judge(res)
    assert b["nav_step"]["pass"] and b["nav_step"]["at_threads"] == 2
    assert b["nav_step"]["median_ms"] == 55.0
    assert not b["ekf_update_300"]["pass"] and not b["trinary"]["pass"]
    assert b["render"]["pass"] and b["lunanet_detect"]["pass"] and b["match"]["pass"]


@pytest.fixture(scope="module")
def quick():
    return run_benchmarks(quick=True, threads=(1,))


def _timings(node, path=""):
    """Every time_stage dict in the result, with its path."""
    if isinstance(node, dict):
        if "median_ms" in node and "n" in node:
            yield path, node
        for k, v in node.items():
            yield from _timings(v, f"{path}.{k}")


def test_quick_suite_keys(quick):
    for key in ("render_ms", "detect_ms", "match_ms", "ekf_update_ms", "nav_step_ms",
                "catalog_query_ms", "machine", "budgets", "lunanet_1024", "notes"):
        assert key in quick
    assert set(quick["detect_ms"]) == {"lunanet_network", "lunanet_postprocess",
                                       "lunanet_postprocess_ringmask", "lunanet_total",
                                       "trinary"}
    assert all(set(v) == {"1"} for v in quick["detect_ms"].values())
    assert set(quick["ekf_update_ms"]) == {"10", "100", "300", "1000"}
    assert [quick["ekf_update_ms"][k]["state_dim"] for k in ("10", "1000")] == [36, 3006]
    assert set(quick["nav_step_ms"]) == set(quick["nav_step_trinary_ms"]) == {"1"}
    assert set(quick["budgets"]) == set(bench.BUDGETS)
    m = quick["machine"]
    assert m["cpu_model"] and m["cores"] >= 1 and m["torch"] and m["numpy"]
    assert len(m["load_average_start"]) == 3 and len(m["load_average_end"]) == 3
    json.dumps(quick, allow_nan=False)  # the CLI writes it strictly


def test_quick_suite_numbers_positive_and_finite(quick):
    found = list(_timings(quick))
    assert len(found) >= 5 + 1 + 1 + 4 + 2 + 1 + 1  # every figure of the suite
    for path, t in found:
        for k in _STATS:
            assert math.isfinite(t[k]) and t[k] > 0, (path, k, t[k])
        assert math.isfinite(t["cpu_median_ms"]) and t["cpu_median_ms"] >= 0, path
        assert t["n"] >= 1
    for path, t in found:
        if path.startswith((".render_ms", ".match_ms", ".ekf_update_ms", ".detect_ms",
                            ".nav_step_ms", ".catalog_query_ms")):
            assert t["threads"]["blas"] == 1, path
    assert quick["nav_step_ms"]["1"]["threads"]["torch"] == 1
    ekf = quick["ekf_update_ms"]
    assert ekf["1000"]["median_ms"] > ekf["10"]["median_ms"]  # a bigger state costs more
    p = quick["lunanet_1024"]["1"]
    assert p["image"] == [1024, 1024] and p["s_per_megapixel"] > 0
    assert p["peak_rss_mb"] > p["peak_rss_delta_mb"] > 0
    for b in quick["budgets"].values():
        assert b["pass"] == (b["median_ms"] <= b["limit_ms"])


def test_quick_suite_table(quick):
    table = bench.format_table(quick)
    assert "nav step (LunaNet)" in table and "EKF update, 300 craters" in table
    assert table.count("PASS") + table.count("FAIL") >= len(bench.BUDGETS)
    assert "load average" in table


def test_cli_bench_calls_the_library(quick, tmp_path, monkeypatch, capsys):
    got = {}

    def fake(**kw):
        got.update(kw)
        return quick

    monkeypatch.setattr(bench, "run_benchmarks", fake)
    out = tmp_path / "b.json"
    assert main(["bench", "--quick", "--threads", "1,2", "--json", str(out), "--quiet"]) == 0
    assert got["threads"] == (1, 2) and got["quick"] is True and got["progress"] is False
    assert json.loads(out.read_text())["budgets"] == quick["budgets"]
    assert capsys.readouterr().out == ""
    assert main(["bench", "--quick", "--threads", "1"]) == 0
    assert "budget" in capsys.readouterr().out


@pytest.mark.parametrize("threads", ["0", "x", ""])
def test_cli_bench_bad_threads_is_one_line_error(threads, capsys):
    assert main(["bench", "--quick", "--threads", threads, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.strip().count("\n") == 0


# ------------------------------------------------------------------ the statistics helper


def test_summarize_known_sample_and_key_names():
    out = bench.summarize([4.0, 1.0, 3.0, 2.0, float("nan"), float("inf")])
    assert list(out) == ["median_ms", "p10_ms", "p90_ms", "min_ms", "max_ms", "mean_ms", "n"]
    assert out["n"] == 4  # the non-finite values are left out
    assert out["median_ms"] == 2.5 and out["min_ms"] == 1.0 and out["max_ms"] == 4.0
    assert out["mean_ms"] == 2.5
    assert out["p10_ms"] == pytest.approx(1.3) and out["p90_ms"] == pytest.approx(3.7)
    cpu = bench.summarize([1.0, 2.0], prefix="cpu_", suffix="", percentiles=(2.5, 50, 75))
    assert list(cpu) == ["cpu_median", "cpu_p2.5", "cpu_p75", "cpu_min", "cpu_max",
                         "cpu_mean", "n"]


def test_summarize_empty_sample_and_bad_percentiles():
    out = bench.summarize([], suffix="")
    assert out["n"] == 0 and out["median"] is None and out["max"] is None
    for bad in ((), (50, 101), (-1,)):
        with pytest.raises(ConfigError, match="percentiles"):
            bench.summarize([1.0], percentiles=bad)


def test_time_stage_keys_are_the_suites():
    out = time_stage(lambda: None, warmup=0, repeats=3)
    assert list(out) == [*_STATS, "cpu_median_ms", "cpu_p10_ms", "cpu_p90_ms", "n"]


# ------------------------------------------------------------------ stages the benchmarks wrap


def test_ekf_update_with_new_craters_keeps_the_state_size():
    out = bench.ekf_update(20, warmup=1, repeats=3, per_frame=6, new_per_update=2)
    assert out["features"] == out["features_after"] == 20
    assert out["measurements_per_update"] == 6 and out["new_per_update"] == 2
    plain = bench.ekf_update(20, warmup=1, repeats=3, per_frame=6)
    assert "new_per_update" not in plain and plain["measurements_per_update"] == 6
    for bad in (-1, 6, 1.5):
        with pytest.raises(ConfigError, match="new_per_update"):
            bench.ekf_update(20, warmup=0, repeats=1, per_frame=6, new_per_update=bad)


def test_ekf_predict_times_the_filled_filter():
    out = bench.ekf_predict(10, warmup=1, repeats=4)
    assert out["n"] == 4 and out["features"] == 10 and out["state_dim"] == 36
    assert out["median_ms"] > 0


def test_render_passes_first_visit_then_steady():
    from lunanet.camera import Camera
    from lunanet.render import Sun, pose_over
    from lunanet.world import make_world

    cam = Camera(64, 64, 70.0)
    world = make_world("synthetic")
    poses = [pose_over(5.0, 10.0 + 0.05 * i, 100.0) for i in range(3)]
    out = bench.render_passes([(poses, Sun(30.0, 90.0))], cam,
                              [("first", world), ("again", world)])
    assert set(out) == {"first", "again"}
    assert out["first"]["n"] == 2 and out["again"]["n"] == 3  # the very first frame is warm-up
    for fig in out.values():
        assert fig["median_ms"] > 0 and fig["radiance_ms"]["n"] == fig["n"]
        assert fig["truth_craters_per_frame_mean"] >= fig["catalog_craters_per_frame_mean"] >= 0
    with pytest.raises(ConfigError, match="distinct"):
        bench.render_passes([(poses, Sun(30.0, 90.0))], cam, [("a", world), ("a", world)])


class _SunCounter:
    """A stand-in detector that uses the sun: counts its calls and the azimuths given."""

    name = "counter"
    uses_sun = True

    def __init__(self):
        self.suns = []

    def detect(self, image, *, sun_azimuth_image_rad=None):
        self.suns.append(sun_azimuth_image_rad)
        return [None] * int(image[0, 0])


def test_detect_speed_gives_the_sun_and_counts_detections():
    import numpy as np

    det = _SunCounter()
    images = [np.full((4, 4), 2, np.uint8), np.full((4, 4), 4, np.uint8)]
    out = bench.detect_speed(det, images, sun_azimuth_image_rad=[0.1, 0.2], warmup=1, repeats=3)
    assert out["n"] == 3 and out["detections_per_frame_mean"] == 3.0
    assert det.suns == [0.1, 0.2, 0.1, 0.2, 0.1, 0.2]  # counted once each, then cycled
    det.uses_sun = False
    bench.detect_speed(det, images, sun_azimuth_image_rad=[0.1, 0.2], warmup=0, repeats=1)
    assert det.suns[-1] is None
    with pytest.raises(ConfigError, match="one sun azimuth per image"):
        bench.detect_speed(det, images, sun_azimuth_image_rad=[0.1])
