"""The one output writer (lunanet.outputs): nothing lost, nothing written where it must not be.

Issue 18, item 2: outputs replaced their command's input, symbolic links and device nodes; and
item 6: unwritable locations were uncaught errors. Every refusal here leaves the target as it
was.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path

import pytest

from lunanet import outputs
from lunanet.errors import LunaNetError, OutputError
from lunanet.files import atomic_write_text
from lunanet.outputs import (
    check_output_dir,
    check_output_file,
    check_target,
    inputs_in,
    preflight,
    write_bytes,
    write_image,
    write_json,
    write_with,
)


@pytest.fixture()
def img(tmp_path: Path) -> Path:
    p = tmp_path / "v.png"
    p.write_bytes(b"\x89PNG not really")
    return p


def test_output_error_is_a_lunanet_error_and_an_os_error():
    assert issubclass(OutputError, LunaNetError) and issubclass(OutputError, OSError)


def test_new_files_and_plain_existing_files_pass(tmp_path: Path, img: Path):
    assert check_output_file(tmp_path / "new.json", inputs=[img]) == tmp_path / "new.json"
    old = tmp_path / "old.json"
    old.write_text("{}")
    check_output_file(old, inputs=[img])
    check_output_file(tmp_path / "a" / "b" / "c.json")  # missing folders are fine ...
    assert not (tmp_path / "a").exists()  # ... and the check makes none of them


def test_the_input_itself_is_refused(img: Path):
    with pytest.raises(OutputError, match="--json .* is an input of this command"):
        check_output_file(img, option="--json", inputs=[img])
    with pytest.raises(OutputError, match="input"):
        write_json(img, {"a": 1}, option="--json", inputs=[img])
    assert img.read_bytes() == b"\x89PNG not really"


def test_a_hard_link_to_an_input_is_refused(tmp_path: Path, img: Path):
    h = tmp_path / "h.json"
    os.link(img, h)
    with pytest.raises(OutputError, match="same file"):
        check_target(h, inputs=[img])


def test_an_input_reached_through_a_link_is_refused(tmp_path: Path, img: Path):
    alias = tmp_path / "alias.png"
    alias.symlink_to(img)
    with pytest.raises(OutputError, match="input"):
        check_target(img, inputs=[alias])


def test_symbolic_links_are_never_written_over_or_through(tmp_path: Path):
    keep = tmp_path / "keep.txt"
    keep.write_text("precious")
    link = tmp_path / "out.json"
    link.symlink_to(keep)
    with pytest.raises(OutputError, match="symbolic link"):
        write_json(link, {"a": 1}, option="--json")
    with pytest.raises(OutputError, match="symbolic link"):
        atomic_write_text(link, "x")  # the package's low-level writer refuses too
    assert link.is_symlink() and keep.read_text() == "precious"
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputError, match="symbolic link"):
        check_target(dangling)


def test_folders_fifos_and_devices_are_refused(tmp_path: Path):
    d = tmp_path / "d"
    d.mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        write_bytes(d, b"x", option="--json")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="not a regular file"):
        write_bytes(fifo, b"x")
    assert fifo.exists() and not fifo.is_file()
    if Path("/dev/null").exists():
        with pytest.raises(OutputError, match="not a regular file"):
            check_target("/dev/null")


def test_the_files_read_from_an_input_folder_are_refused(tmp_path: Path):
    data = tmp_path / "catalogs"
    data.mkdir()
    (data / "HeadCraters.csv").write_text("catalog")
    (data / "notes.txt").write_text("notes")
    inputs = inputs_in(data, "*.csv", "*.csv.gz")
    assert inputs == [data / "HeadCraters.csv"]
    with pytest.raises(OutputError, match="input of this command"):
        check_output_file(data / "HeadCraters.csv", option="--json", inputs=inputs)
    check_output_file(data / "new.json", inputs=inputs)  # a new file there is fine
    (data / "new.json").write_text("{}")
    check_output_file(data / "new.json", inputs=inputs)  # and so is writing it again
    check_output_file(data / "new.json", inputs=[data])  # a folder input protects nothing
    assert inputs_in(data / "HeadCraters.csv") == [data / "HeadCraters.csv"]
    assert inputs_in(None) == [] and inputs_in(tmp_path / "missing", "*") == []


def test_a_file_on_the_way_is_refused(tmp_path: Path):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_output_file(f / "sub" / "o.json", option="--json")
    with pytest.raises(OutputError, match="--json"):
        write_json(f / "o.json", {}, option="--json")
    assert f.read_text() == "x"


def test_output_folders(tmp_path: Path):
    f = tmp_path / "run.txt"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_output_dir(f, option="--out")
    check_output_dir(tmp_path / "new" / "run")
    d = tmp_path / "real"
    d.mkdir()
    (tmp_path / "linked").symlink_to(d)
    check_output_dir(tmp_path / "linked")  # a link to a folder is a folder
    (tmp_path / "broken").symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputError, match="broken"):
        check_output_dir(tmp_path / "broken")


def test_preflight_refuses_two_outputs_naming_one_file(tmp_path: Path):
    a = tmp_path / "f.png"
    with pytest.raises(OutputError, match="--out and --mask name the same file"):
        preflight({"--out": a, "--mask": tmp_path / "." / "f.png", "--sheet": None})
    preflight({"--out": a, "--mask": tmp_path / "m.png", "--sheet": None})
    with pytest.raises(OutputError, match="must end in .png"):
        preflight({"--out": tmp_path / "f.jpg"}, suffixes={"--out": (".png",)})
    with pytest.raises(OutputError, match="--out .* is a file"):
        a.write_text("x")
        preflight({}, dirs={"--out": a})


def test_a_location_that_takes_no_files_is_refused(tmp_path: Path, monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError, match="cannot create files .*Read-only"):
        check_output_file(tmp_path / "o.json", option="--json")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused(tmp_path: Path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="cannot create files"):
            check_output_file(ro / "o.json")
    finally:
        ro.chmod(0o755)


def test_a_full_file_system_is_refused_before_the_work(tmp_path: Path, monkeypatch):
    class Full:
        f_bavail, f_frsize = 3, 4096

    monkeypatch.setattr(outputs.os, "statvfs", lambda p: Full())
    with pytest.raises(OutputError, match="is full .*12 KiB free"):
        check_output_file(tmp_path / "o.json", option="--json")
    check_output_file(tmp_path / "o.json", min_free_bytes=0)


def test_a_failed_write_is_one_error_and_leaves_the_old_file(tmp_path: Path):
    target = tmp_path / "o.json"
    target.write_text("old")

    def disk_full(tmp: Path) -> None:
        tmp.write_bytes(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match="--json .*cannot write it: No space left"):
        write_with(target, disk_full, option="--json")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["o.json"]  # no temporary file left


def test_writes_are_atomic_and_complete(tmp_path: Path):
    p = write_json(tmp_path / "sub" / "o.json", {"a": [1, 2]})
    assert json.loads(p.read_text()) == {"a": [1, 2]}
    assert p.stat().st_mode & 0o777 == 0o644
    with pytest.raises(ValueError):  # NaN is not JSON; nothing is written
        write_json(tmp_path / "nan.json", {"a": float("nan")})
    assert not (tmp_path / "nan.json").exists()


def test_write_image(tmp_path: Path):
    import numpy as np

    p = write_image(tmp_path / "o.png", np.zeros((8, 8, 3), np.uint8))
    assert p.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(OutputError, match="must end in"):
        write_image(tmp_path / "o.txt", np.zeros((8, 8), np.uint8))


def test_the_write_test_leaves_nothing_behind(tmp_path: Path):
    before = set(os.listdir(tmp_path))
    check_output_file(tmp_path / "x.json")
    check_output_dir(tmp_path)
    assert set(os.listdir(tmp_path)) == before
    assert tempfile.gettempdir()  # (the probe file goes to the target folder, not /tmp)
