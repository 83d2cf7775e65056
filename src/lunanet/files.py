"""Small file helpers used by every writer: atomic writes, PNG files, SHA-256 digests.

Every file the package writes (JSON results, PNG frames, data sets, checkpoints, weights, Monte
Carlo records) goes through :func:`atomic_write`: the content is written to a temporary file in
the same folder, flushed to disk and renamed over the final name (``os.replace`` is atomic on
POSIX and Windows), so a reader sees either the old file or the complete new one, never a partial
write, and an interrupted run leaves no truncated file behind.

Stage: none (the standard library and numpy; OpenCV only inside :func:`write_png`); any module
may import it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lunanet.errors import ConfigError

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "sha256_file", "write_png"]


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any], *,
                 suffix: str = ".tmp", mode: int = 0o644, fsync: bool = True) -> Path:
    """Write a file atomically through a function that writes a path.

    Parameters
    ----------
    path : path
        The final file; its folder is made when missing.
    write : callable
        ``write(tmp)`` writes the whole content to the temporary file ``tmp`` (a
        :class:`~pathlib.Path` in the same folder), e.g. ``lambda p: torch.save(obj, p)``.
    suffix : str
        Ending of the temporary name (``.{name}.<random><suffix>``); writers that add their
        own ending unless it is there (``numpy.savez`` adds ``.npz``) pass it here.
    mode : int
        Permission bits of the file (``tempfile.mkstemp`` makes 0600; results, data sets and
        weights are meant to be shared).
    fsync : bool
        Flush the content to disk before the rename.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    OutputError
        ``path`` is a symbolic link, a folder or a non-regular file
        (:func:`lunanet.outputs.check_target`: never replaced), or the folder cannot be made or
        written (disk full, read-only, a file in the way): the ``OSError`` as one line.
    Whatever else ``write`` raises; the temporary file is removed and ``path`` is left as it was.
    """
    from lunanet.outputs import check_target, write_error

    path = check_target(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    except OSError as exc:
        raise write_error(path, exc) from None
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, mode)
        if fsync:
            fd = os.open(tmp, os.O_RDWR)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_error(path, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, **kwargs: Any) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_write`; same keyword options)."""
    return atomic_write(path, lambda p: p.write_bytes(data), **kwargs)


def atomic_write_text(path: str | os.PathLike, text: str, **kwargs: Any) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`)."""
    return atomic_write_bytes(path, text.encode("utf-8"), **kwargs)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_png(path: str | os.PathLike, image: np.ndarray, *, bgr: bool = False) -> Path:
    """Write an 8-bit grayscale or colour image as a PNG file, atomically.

    Parameters
    ----------
    path : path
        A ``.png`` file; its folder is made when missing.
    image : numpy.ndarray of uint8, shape (H, W) or (H, W, 3)
        The picture; colour channels in RGB order (``bgr=True``: OpenCV's BGR order, as
        drawn with ``cv2``).

    Raises
    ------
    ConfigError
        The name does not end in ``.png``, or the image is not uint8.
    """
    import cv2

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ConfigError(f"output image must be a .png file; got {path}")
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ConfigError(f"PNG images are written from uint8 arrays; got {img.dtype}")
    if img.ndim == 3 and not bgr:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ConfigError(f"could not encode {path} as PNG")
    return atomic_write_bytes(path, buf.tobytes())
