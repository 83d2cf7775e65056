"""The shared file helpers: atomic writes, PNG files, SHA-256."""

from __future__ import annotations

import hashlib
import os
import stat

import numpy as np
import pytest

from lunanet.errors import ConfigError
from lunanet.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    sha256_file,
    write_png,
)


def test_atomic_write_replaces_the_file_whole_and_shares_it(tmp_path) -> None:
    path = tmp_path / "sub" / "a.json"
    atomic_write_text(path, "old\n")
    assert path.read_text() == "old\n"
    atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    path = tmp_path / "w.pt"
    atomic_write_bytes(path, b"old")

    def half(p):
        p.write_bytes(b"par")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, half)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["w.pt"]


def test_writers_that_add_their_own_ending_get_it(tmp_path) -> None:
    path = tmp_path / "d.npz"
    atomic_write(path, lambda p: np.savez_compressed(p, x=np.arange(3)), suffix=".npz")
    with np.load(path) as z:
        np.testing.assert_array_equal(z["x"], np.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]


def test_sha256_file_is_hashlib_over_the_bytes(tmp_path) -> None:
    data = os.urandom(3 << 20 | 17)  # more than one 1 MiB chunk
    path = tmp_path / "blob"
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()


def test_write_png_round_trips_gray_rgb_and_bgr(tmp_path) -> None:
    import cv2

    gray = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
    write_png(tmp_path / "g.png", gray)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "g.png"), cv2.IMREAD_UNCHANGED), gray)
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[..., 0] = 200  # red
    write_png(tmp_path / "rgb.png", rgb)
    write_png(tmp_path / "bgr.png", rgb[..., ::-1].copy(), bgr=True)
    assert (tmp_path / "rgb.png").read_bytes() == (tmp_path / "bgr.png").read_bytes()
    assert cv2.imread(str(tmp_path / "rgb.png"))[0, 0].tolist() == [0, 0, 200]  # BGR on disk
    with pytest.raises(ConfigError, match=".png"):
        write_png(tmp_path / "x.jpg", gray)
    with pytest.raises(ConfigError, match="uint8"):
        write_png(tmp_path / "x.png", gray.astype(np.float32))
