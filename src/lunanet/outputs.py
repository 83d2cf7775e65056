"""The one way the package writes an output file: checked first, then written atomically.

Every file a command writes (``--json``, ``--overlay``, ``--out``, ``--plot``, ``--mask``,
``--sheet``, exported weights) goes through this module, which adds to the atomic write of
:func:`lunanet.files.atomic_write` (temporary file in the target folder, flushed, renamed over
the final name) the checks that keep a command from destroying anything:

* an output is never an **input** of the same command: the same file (same device and inode,
  so hard links, links and other spellings of the path count too); the files a command reads
  from a folder (the catalogs of ``--data-dir``, the GeoTIFFs of ``--dem-dir``) are named with
  :func:`inputs_in`;
* an output is never a **symbolic link** (replacing it would lose the link; writing through it
  would change a file the user did not name), a **folder**, or any **non-regular file** (a
  device, a FIFO, a socket): such a target is refused, not replaced;
* two outputs of one command never name the same file;
* the location can be written: the nearest existing folder accepts a new file (a real write
  test, so read-only mounts and permissions are caught for every user, root included), it is
  a folder and not a file, and its file system has at least :data:`MIN_FREE_BYTES` free.

:func:`preflight` runs all the checks for every output of a command before the command starts
its work (so ``navigate`` does not fly a trajectory to find it cannot write the plot); the
writers (:func:`write_bytes`, :func:`write_text`, :func:`write_json`, :func:`write_image`,
:func:`write_with`) run them again at write time and turn any ``OSError`` of the write (disk
full, permission) into :class:`~lunanet.errors.OutputError`, which the command line prints in
one line with exit status 2. A refused or failed write leaves the target as it was.

Stage: none (standard library, numpy and OpenCV only when an image is encoded); any module may
import it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from lunanet.errors import OutputError
from lunanet.files import _label, atomic_write, check_target, write_error

__all__ = [
    "IMAGE_SUFFIXES",
    "MIN_FREE_BYTES",
    "PLOT_SUFFIXES",
    "check_output_dir",
    "check_output_file",
    "check_target",
    "inputs_in",
    "preflight",
    "write_bytes",
    "write_error",
    "write_image",
    "write_json",
    "write_text",
    "write_with",
]

#: Free space (bytes) an output location must have before a command starts.
MIN_FREE_BYTES = 1 << 20
#: Suffixes of images OpenCV writes (``--overlay``).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: Suffixes of figures matplotlib writes (``--plot``).
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff")

PathLike = str | os.PathLike


def _nearest_existing(path: Path) -> Path:
    """``path`` itself or its nearest ancestor that exists (links followed)."""
    p = path
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_location(folder: Path, label: str, min_free_bytes: int) -> None:
    """The folder an output goes into (or its nearest existing ancestor) takes new files."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise OutputError(
            f"{label}: {base} is a file, not a folder, so nothing can be written under it; "
            "give a path in a folder (missing folders are made)"
        )
    try:
        fd, probe = tempfile.mkstemp(dir=base, prefix=".lunanet-write-test-")
    except OSError as exc:
        raise OutputError(
            f"{label}: cannot create files in {base} ({exc.strerror or exc}); give a writable "
            "location"
        ) from None
    os.close(fd)
    os.unlink(probe)
    if min_free_bytes > 0:
        try:
            st = os.statvfs(base)
        except (OSError, AttributeError):  # pragma: no cover - no statvfs (Windows)
            return
        free = st.f_bavail * st.f_frsize
        if free < min_free_bytes:
            raise OutputError(
                f"{label}: the file system of {base} is full ({free / 1024:.0f} KiB free, at "
                f"least {min_free_bytes / 1024:.0f} KiB needed); free space or write elsewhere"
            )


def inputs_in(folder: PathLike | None, *patterns: str) -> list[Path]:
    """The files of ``folder`` (not recursive) that match any of ``patterns`` (``"*.tif"``):
    what a command reads from an input folder. A file given instead of a folder is itself;
    None or a missing path gives nothing."""
    if folder is None:
        return []
    f = Path(folder)
    if f.is_file():
        return [f]
    if not f.is_dir():
        return []
    return sorted({p for pat in patterns for p in f.glob(pat) if p.is_file()})


def check_output_file(
    path: PathLike,
    *,
    option: str | None = None,
    inputs: Iterable[PathLike | None] = (),
    suffixes: tuple[str, ...] | None = None,
    min_free_bytes: int = MIN_FREE_BYTES,
) -> Path:
    """Check that a file may be written at ``path``; raise :class:`OutputError` if not.

    :func:`check_target`, then the location: the nearest existing folder is a folder, accepts
    a new file (a real write test) and has ``min_free_bytes`` free.

    Parameters
    ----------
    path : path
        The output file (it may exist: a regular file that is no input is replaced).
    option : str, optional
        The command-line option that named it (``"--json"``), for the message.
    inputs : iterable of path
        Files the command reads: the output must not be one of them.
    suffixes : tuple of str, optional
        Accepted file-name endings (lower case, with the dot); None: any.
    min_free_bytes : int
        Free space the file system must have, bytes (0: not checked).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    p = Path(path)
    label = _label(option, p)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise OutputError(f"{label}: the file name must end in {', '.join(suffixes)}")
    check_target(p, option=option, inputs=inputs)
    _check_location(p.parent, label, min_free_bytes)
    return p


def check_output_dir(
    path: PathLike,
    *,
    option: str | None = None,
    min_free_bytes: int = MIN_FREE_BYTES,
) -> Path:
    """Check that ``path`` is, or can be made as, a writable folder; raise :class:`OutputError`.

    An existing folder (or a link to one) is accepted; anything else that exists is refused.
    """
    p = Path(path)
    label = _label(option, p)
    if str(path) == "":
        raise OutputError(f"{label}: not a folder name")
    if os.path.lexists(p):
        if os.path.islink(p) and not p.exists():
            raise OutputError(f"{label} is a broken symbolic link (to {os.readlink(p)})")
        if not p.is_dir():
            raise OutputError(
                f"{label} is a file, not a folder; give a folder (it is made when missing)"
            )
        _check_location(p, label, min_free_bytes)
    else:
        _check_location(p.parent, label, min_free_bytes)
    return p


def _key(p: Path) -> str:
    return os.path.normcase(str(Path(os.path.abspath(p.parent)).resolve() / p.name))


def preflight(
    files: Mapping[str, PathLike | None] | None = None,
    *,
    dirs: Mapping[str, PathLike | None] | None = None,
    inputs: Iterable[PathLike | None] = (),
    suffixes: Mapping[str, tuple[str, ...]] | None = None,
    min_free_bytes: int = MIN_FREE_BYTES,
) -> None:
    """Check every output of a command before it starts its work.

    Parameters
    ----------
    files : mapping of option name to path or None
        Output files (``{"--json": path, "--overlay": None}``); None entries are skipped.
    dirs : mapping of option name to path or None
        Output folders (``{"--out": run_dir}``).
    inputs : iterable of path or None
        The files the command reads (see :func:`check_output_file` and :func:`inputs_in`).
    suffixes : mapping of option name to tuple of str, optional
        Accepted endings per output file option.
    min_free_bytes : int
        Free space each location must have, bytes.

    Raises
    ------
    OutputError
        The first output that may not be written, or two outputs that name the same file.
    """
    inputs = [i for i in inputs if i is not None]
    seen: dict[str, str] = {}
    for option, path in (files or {}).items():
        if path is None:
            continue
        p = check_output_file(path, option=option, inputs=inputs,
                              suffixes=(suffixes or {}).get(option),
                              min_free_bytes=min_free_bytes)
        k = _key(p)
        if k in seen:
            raise OutputError(f"{seen[k]} and {option} name the same file {p}; give each "
                              "output its own file")
        seen[k] = option
    for option, path in (dirs or {}).items():
        if path is None:
            continue
        p = check_output_dir(path, option=option, min_free_bytes=min_free_bytes)
        k = _key(p)
        if k in seen:
            raise OutputError(f"{seen[k]} and {option} name the same path {p}")


def write_with(
    path: PathLike,
    write: Callable[[Path], Any],
    *,
    option: str | None = None,
    inputs: Iterable[PathLike | None] = (),
    suffix: str = ".tmp",
    mode: int = 0o644,
) -> Path:
    """Check ``path`` (:func:`check_output_file`) and write it atomically through ``write``.

    ``write(tmp)`` writes the whole content to a temporary file in the same folder, which is
    then renamed over ``path`` (:func:`lunanet.files.atomic_write`; ``suffix`` is the ending of
    the temporary name, for writers that pick the format from it). An ``OSError`` of the write
    (disk full, permission, a file in the way) becomes :class:`OutputError`, and ``path`` is
    left as it was.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    p = check_target(path, option=option, inputs=inputs)
    try:
        return atomic_write(p, write, suffix=suffix, mode=mode)
    except OutputError as exc:
        if option is None or str(exc).startswith(option):
            raise
        raise OutputError(f"{option} {exc}") from None
    except OSError as exc:
        raise write_error(p, exc, option) from None


def write_bytes(path: PathLike, data: bytes, **kwargs: Any) -> Path:
    """Write ``data`` to ``path``, checked and atomic (:func:`write_with`; same keywords)."""
    return write_with(path, lambda t: t.write_bytes(data), **kwargs)


def write_text(path: PathLike, text: str, **kwargs: Any) -> Path:
    """Write ``text`` (UTF-8) to ``path``, checked and atomic (:func:`write_with`)."""
    return write_bytes(path, text.encode("utf-8"), **kwargs)


def write_json(path: PathLike, payload: Any, **kwargs: Any) -> Path:
    """Write ``payload`` as indented JSON (no NaN or infinity), checked and atomic."""
    return write_text(path, json.dumps(payload, indent=2, allow_nan=False) + "\n", **kwargs)


def write_image(path: PathLike, image: Any, **kwargs: Any) -> Path:
    """Encode an image array with OpenCV by the file's suffix and write it, checked and atomic.

    ``image`` is what ``cv2.imencode`` takes (uint8 or uint16 gray, or BGR). The suffix must be
    one of :data:`IMAGE_SUFFIXES`.
    """
    import cv2

    p = Path(path)
    label = _label(kwargs.get("option"), p)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise OutputError(f"{label}: an image file name must end in {', '.join(IMAGE_SUFFIXES)}")
    try:
        ok, buf = cv2.imencode(p.suffix.lower(), image)
    except cv2.error:
        ok = False
    if not ok:
        raise OutputError(f"{label}: OpenCV cannot encode this image as {p.suffix}")
    return write_bytes(p, buf.tobytes(), **kwargs)
