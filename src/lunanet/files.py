"""Small file helpers used by every writer: atomic writes, PNG files, SHA-256 digests.

Every file the package writes (JSON results, PNG frames, data sets, checkpoints, weights, Monte
Carlo records) goes through :func:`atomic_write`: the content is written to a temporary file in
the same folder, flushed to disk and renamed over the final name (``os.replace`` is atomic on
POSIX and Windows), so a reader sees either the old file or the complete new one, never a partial
write, and an interrupted run leaves no truncated file behind.

A folder that one process at a time may write (a Monte Carlo run folder) is held with
:class:`FolderLock`: an exclusive ``flock`` on ``FOLDER/.lock`` that the kernel releases when
the holder exits, however it ends (``kill -9`` included).

Stage: none (the standard library and numpy; OpenCV only inside :func:`write_png`); any module
may import it.
"""

from __future__ import annotations

import errno
import hashlib
import os
import socket
import stat
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from lunanet.errors import ConfigError, OutputError

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock (documented in FolderLock)
    fcntl = None  # type: ignore[assignment]

__all__ = ["FolderLock", "atomic_write", "atomic_write_bytes", "atomic_write_text",
           "sha256_file", "write_png"]

LOCK_NAME = ".lock"
"""Name of the lock file inside a locked folder."""


# --- output targets: what a write must never replace (lunanet.outputs builds its checks on these)


def _label(option: str | None, path: Path) -> str:
    return f"{option} {path}" if option else str(path)


def _input_ids(inputs: Iterable[str | os.PathLike | None]) -> set[tuple[int, int]]:
    """(device, inode) of every input file (folders and missing paths are skipped)."""
    ids: set[tuple[int, int]] = set()
    for i in inputs:
        if i is None:
            continue
        try:
            st = os.stat(i)
        except OSError:
            continue  # a missing input is its reader's error, not the writer's
        if not stat.S_ISDIR(st.st_mode):
            ids.add((st.st_dev, st.st_ino))
    return ids


def check_target(
    path: str | os.PathLike,
    *,
    option: str | None = None,
    inputs: Iterable[str | os.PathLike | None] = (),
) -> Path:
    """Refuse a file target that must not be replaced; cheap (one ``lstat``), no write test.

    Refused: a symbolic link, a folder, a non-regular file (device, FIFO, socket) and an input
    file of the command (same device and inode; input folders in ``inputs`` are skipped: name
    their files with :func:`inputs_in`). A missing target, or an existing regular file that is
    no input, passes. This is what
    :func:`atomic_write` runs before every write of the package.

    Raises
    ------
    OutputError
        With a message naming the option, the path and what is accepted.
    """
    p = Path(path)
    label = _label(option, p)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise OutputError(f"{label}: not a file name")
    try:
        st = os.lstat(p)
    except (FileNotFoundError, NotADirectoryError):
        return p  # new file (a file on the way is the location check's or the write's error)
    except OSError as exc:
        raise OutputError(f"{label}: cannot inspect it ({exc.strerror or exc})") from None
    if stat.S_ISLNK(st.st_mode):
        raise OutputError(
            f"{label} is a symbolic link (to {os.readlink(p)}); outputs are never written "
            "through or over links: name the file itself or a new file"
        )
    if stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{label} is a folder; give a file name (e.g. {p / 'out'})")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(
            f"{label} is not a regular file (a device, FIFO or socket); outputs only create "
            "or replace regular files"
        )
    if (st.st_dev, st.st_ino) in _input_ids(inputs):
        raise OutputError(
            f"{label} is an input of this command (the same file); writing it would destroy "
            "the input: choose another output file"
        )
    return p


def write_error(path: str | os.PathLike, exc: OSError, option: str | None = None) -> OutputError:
    """The one-line :class:`OutputError` for an ``OSError`` met while writing ``path``."""
    what = exc.strerror or str(exc)
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
    return OutputError(f"{_label(option, Path(path))}: cannot write it: {what}{where}; nothing "
                       "was written")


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
        (:func:`check_target`: never replaced), or the folder cannot be made or
        written (disk full, read-only, a file in the way): the ``OSError`` as one line.
    Whatever else ``write`` raises; the temporary file is removed and ``path`` is left as it was.
    """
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


class FolderLock:
    """An exclusive lock on a folder, held by one process at a time (``flock`` on
    ``FOLDER/.lock``).

    The lock is taken with :meth:`acquire` (or ``with FolderLock(dir):``) and given back with
    :meth:`release`, or by the kernel when the holding process ends in any way (``kill -9``
    too): a lock never outlives its holder. The holder writes its pid, host and start time
    into the file, so that a refused second process can name it. The file itself stays (removing
    it would let two processes lock two different files of the same name). Advisory: only
    processes that take the lock are kept out. Where the OS or the file system has no
    ``flock`` (Windows; some network file systems), nothing is locked and :attr:`locked` is
    False.

    Parameters
    ----------
    folder : path
        The folder; made when missing.
    what : str
        What holds it, for the refusal message (e.g. ``"a Monte Carlo run"``).

    Attributes
    ----------
    acquired_at : float or None
        When :meth:`acquire` got the lock (POSIX time, s).
    locked : bool
        Whether the lock is held now.
    """

    def __init__(self, folder: str | os.PathLike, *, what: str = "another process") -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.what = what
        self.acquired_at: float | None = None
        self.locked = False
        self._fd: int | None = None

    def holder(self) -> str:
        """The holder's note written in the lock file (``"pid 123 on host since ..."``), or
        ``"unknown"``."""
        try:
            text = self.path.read_text(errors="replace").strip()
        except OSError:
            return "unknown"
        return " ".join(text.split()) or "unknown"

    def acquire(self) -> FolderLock:
        """Take the lock at once, or refuse.

        Raises
        ------
        OutputError
            Another process holds it (the message names its pid), or the folder cannot be
            made or the lock file opened (read-only location, a file in the way).
        """
        if self._fd is not None:
            return self
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise write_error(self.path, exc) from None
        self.acquired_at = time.time()
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                self.locked = True
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    self._fd = fd  # no flock here (ENOLCK, EOPNOTSUPP): go on unlocked
                    return self
                os.close(fd)
                raise OutputError(
                    f"{self.folder} is in use by {self.what} ({self.holder()}); wait for it to "
                    "finish or stop it, or use another --out folder"
                ) from None
        self._fd = fd
        note = (f"pid {os.getpid()} on {socket.gethostname()} since "
                f"{time.strftime('%Y-%m-%dT%H:%M:%S%z', time.localtime(self.acquired_at))}\n")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, note.encode(), 0)
        except OSError:  # the note is informative only
            pass
        return self

    def release(self) -> None:
        """Give the lock back (the kernel does it anyway when the process ends)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        if self.locked:
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
        os.close(fd)  # closing the descriptor releases the flock
        self.locked = False

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
