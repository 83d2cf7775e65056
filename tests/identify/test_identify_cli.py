"""The ``identify`` and ``evaluate-identification`` commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lunanet.cli import main


def test_identify_bad_options_are_one_line_errors(tmp_path, capsys) -> None:
    img = tmp_path / "f.png"
    from lunanet.files import write_png

    write_png(img, np.zeros((64, 64), dtype=np.uint8))
    assert main(["identify", str(img), "--alt-km", "100", "--attitude", "1,2,3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "--attitude" in err and "\n" not in err
    assert main(["evaluate-identification", "--attitude", "sideways", "--frames", "1",
                 "--world", "synthetic"]) == 2
    assert "--attitude" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_identification_command_writes_the_contract_keys(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "e.json"
    assert main(["evaluate-identification", "--detector", "truth", "--source", "synthetic",
                 "--frames", "4", "--seed", "1", "--world", "synthetic", "--region", "train",
                 "--quiet", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    for key in ("correct_identification_rate", "false_identification_rate", "refusal_rate",
                "position_error_m_median", "median_ms", "frames_eligible", "n_correct",
                "n_wrong", "n_refused", "index_build_s", "world", "detector"):
        assert key in d
    assert d["world"] == "synthetic" and d["detector"] == "truth"
    assert d["n_wrong_all"] == 0


@pytest.mark.slow
def test_identify_command_on_a_rendered_frame(tmp_path, monkeypatch) -> None:
    from lunanet.render import pose_over

    monkeypatch.setenv("LUNANET_CACHE_DIR", str(tmp_path / "cache"))
    png = tmp_path / "f.png"
    assert main(["render", "--world", "synthetic", "--lat", "-8", "--lon", "15", "--alt-km", "100",
                 "--out", str(png), "--quiet"]) == 0
    rot = pose_over(-8, 15, 100, 90).R
    out = tmp_path / "id.json"
    assert main(["identify", str(png), "--alt-km", "100", "--detector", "trinary",
                 "--attitude", ",".join(f"{v:.15f}" for v in rot.reshape(-1)), "--quiet",
                 "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    for key in ("identified", "position_m", "confidence", "refused", "reason"):
        assert key in d
    if not d["refused"]:
        truth = pose_over(-8, 15, 100, 90).position
        assert np.linalg.norm(np.array(d["position_m"]) - truth) < 5000.0
        assert {"x", "y", "catalog_id"} <= set(d["identified"][0])
