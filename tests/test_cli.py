import json
import os
import subprocess
import sys

from lunanet.catalog import SHIPPED_DIR
from lunanet.cli import main


def test_catalog_info_json(tmp_path, capsys):
    out = tmp_path / "out.json"
    assert main(["catalog", "info", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["head2010"] == 5185 and data["povilaitis2018"] == 19335 and data["total"] == 24520
    if os.environ.get("LUNANET_DATA_DIR"):
        assert data["data_dir"] == os.environ["LUNANET_DATA_DIR"]
        assert data["data_source"] == "$LUNANET_DATA_DIR"
    else:
        assert data["data_source"] == "shipped copy" and data["data_dir"] == str(SHIPPED_DIR)
    assert "5185" in capsys.readouterr().out


def test_catalog_info_uses_the_data_dir_env(tmp_path, data_dir, monkeypatch):
    monkeypatch.setenv("LUNANET_DATA_DIR", str(data_dir))
    out = tmp_path / "out.json"
    assert main(["catalog", "info", "--quiet", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["data_dir"] == str(data_dir) and data["data_source"] == "$LUNANET_DATA_DIR"
    assert data["total"] == 24520


def test_quiet_prints_nothing(tmp_path, capsys):
    assert main(["catalog", "info", "--quiet", "--json", str(tmp_path / "o.json")]) == 0
    assert capsys.readouterr().out == ""


def test_errors_are_one_line_and_nonzero(tmp_path):
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-m", "lunanet.cli", "catalog", "info", "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "not found" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "lunanet.cli", "catalog", "info", "--bogus"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--bogus" in proc.stderr


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("lunanet ")
