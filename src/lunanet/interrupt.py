"""One signal and worker-failure policy for long runs (issue 18).

* **Signals.** The command line (:func:`lunanet.cli.main`) runs every command inside
  :func:`handle_signals`: SIGINT (Ctrl-C), SIGTERM (what ``timeout``, SLURM, ``docker stop`` and
  ``kill`` send) and SIGHUP (the terminal closed) raise :class:`Interrupted` in the main
  thread, a :class:`KeyboardInterrupt`, so that every ``finally`` runs: the Monte Carlo worker
  pool is shut down, the run folder's lock is released, temporary files are removed. The
  command then prints one line saying what was saved and how to resume, and exits with the
  conventional status 128 + signal number (130 SIGINT, 143 SIGTERM, 129 SIGHUP). A second
  signal during that clean-up ends the process at once (the workers still go, see below).
* **Workers die with their parent.** Every local worker process runs :func:`guard_worker`
  first: on Linux the kernel sends it SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``), and on every system a watchdog thread ends it within
  :data:`WATCHDOG_PERIOD_S` of the parent's death; a ``kill -9`` of the main process leaves
  no worker behind. Workers ignore SIGINT: Ctrl-C reaches the whole process group, and the
  parent decides.
* **A dead worker is not a bug.** A worker killed (out of memory, a signal, a crash in native
  code) ends the run with :class:`WorkerLostError`: one line naming what happened, how many
  trials are saved, and how to resume.

Stage: none (standard library only); any module may import it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from lunanet.errors import LunaNetError

__all__ = [
    "HANDLED_SIGNALS",
    "WATCHDOG_PERIOD_S",
    "Interrupted",
    "RunProgress",
    "WorkerLostError",
    "critical",
    "exit_status",
    "guard_worker",
    "handle_signals",
    "received_signal",
    "signal_name",
]

HANDLED_SIGNALS: tuple[str, ...] = ("SIGINT", "SIGTERM", "SIGHUP")
"""Signals turned into :class:`Interrupted` by :func:`handle_signals` (those this OS has)."""

WATCHDOG_PERIOD_S = 0.5
"""How often a worker's watchdog thread checks that its parent is alive (s)."""

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

_received: int | None = None  # the first signal received inside handle_signals()
_deferred: list[int] = []  # signals received inside critical(), raised when it ends
_critical_depth = 0


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for 15, etc. (``"signal N"`` for a number this OS does not name)."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_status(signum: int) -> int:
    """The conventional exit status of a command stopped by a signal: 128 + its number."""
    return 128 + int(signum)


def received_signal() -> int | None:
    """The signal that interrupted the current :func:`handle_signals` block, or None."""
    return _received


@dataclass(frozen=True)
class RunProgress:
    """What an interrupted run leaves behind.

    Attributes
    ----------
    saved
        Trials finished and saved in the run folder (counting those resumed).
    total
        Trials of the whole run.
    out_dir
        The run folder.
    """

    saved: int
    total: int
    out_dir: Path

    def describe(self) -> str:
        """``"5 of 12 trials saved in runs/a"``."""
        return f"{self.saved} of {self.total} trials saved in {self.out_dir}"

    def api_resume(self) -> str:
        """How to resume from Python."""
        return (f"call run_montecarlo again with the same config and out_dir {self.out_dir} "
                "to resume")


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) stopped the work; raised in the main thread.

    A :class:`KeyboardInterrupt`, so that ``except Exception`` never swallows it and every
    ``finally`` runs.

    Parameters
    ----------
    signum
        The signal's number (default SIGINT: a plain ``KeyboardInterrupt``).
    progress
        For a Monte Carlo run: what is saved (:class:`RunProgress`), else None.
    """

    def __init__(self, signum: int = signal.SIGINT, progress: RunProgress | None = None
                 ) -> None:
        self.signum = int(signum)
        self.progress = progress
        super().__init__(self.message())

    @property
    def exit_status(self) -> int:
        """128 + the signal number (130 SIGINT, 143 SIGTERM, 129 SIGHUP)."""
        return exit_status(self.signum)

    def message(self, resume: str | None = None) -> str:
        """One line: what stopped, what is saved, how to resume (``resume`` replaces the
        Python-side hint, e.g. with the command line to run again)."""
        head = f"interrupted by {signal_name(self.signum)}"
        if self.progress is None:
            return head
        return f"{head}: {self.progress.describe()}; {resume or self.progress.api_resume()}"

    def __str__(self) -> str:
        return self.message()

    def __reduce__(self):
        return (type(self), (self.signum, self.progress))


class WorkerLostError(LunaNetError):
    """A worker process of a Monte Carlo run died (killed, out of memory, a native crash), or
    a dask cluster gave up on a task whose workers kept dying.

    Parameters
    ----------
    what
        What happened, e.g. ``"a worker process was terminated abruptly (exit code
        SIGKILL(-9): killed, often by the out-of-memory killer)"``.
    progress
        What is saved (:class:`RunProgress`).
    """

    def __init__(self, what: str, progress: RunProgress) -> None:
        self.what = what
        self.progress = progress
        super().__init__(self.message())

    def message(self, resume: str | None = None) -> str:
        """One line; ``resume`` replaces the Python-side hint (see :class:`Interrupted`)."""
        return f"{self.what}: {self.progress.describe()}; " \
               f"{resume or self.progress.api_resume()}"

    def __str__(self) -> str:
        return self.message()

    def __reduce__(self):
        return (type(self), (self.what, self.progress))


@contextlib.contextmanager
def handle_signals(signals: tuple[str, ...] = HANDLED_SIGNALS) -> Iterator[None]:
    """Turn SIGINT, SIGTERM and SIGHUP into :class:`Interrupted` inside the block.

    The first signal raises :class:`Interrupted` in the main thread (its number is kept:
    :func:`received_signal`); a second one, while the first is being cleaned up after, ends
    the process at once with 128 + its number (worker processes still die with it:
    :func:`guard_worker`). The previous handlers come back when the block ends. Outside the
    main thread (where Python cannot set handlers) nothing is changed.
    """
    global _received
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: dict[int, object] = {}

    def handler(signum: int, frame: object) -> None:
        global _received
        if _received is not None:
            os.write(2, f"\n{signal_name(signum)} again: stopping now\n".encode())
            os._exit(exit_status(signum))
        _received = signum
        if _critical_depth:
            _deferred.append(signum)
            return
        raise Interrupted(signum)

    _received = None
    _deferred.clear()
    try:
        for name in signals:
            num = getattr(signal, name, None)
            if num is not None:
                previous[num] = signal.signal(num, handler)
        yield
    finally:
        for num, old in previous.items():
            signal.signal(num, old)  # type: ignore[arg-type]
        _received = None
        _deferred.clear()


@contextlib.contextmanager
def critical() -> Iterator[None]:
    """A block that a signal must not cut in half (starting or stopping a worker pool).

    A signal handled by :func:`handle_signals` that arrives inside is raised as
    :class:`Interrupted` when the block ends, not inside it (an exception in the middle of a
    pool's start leaves threads half made). SIGINT is also blocked for the thread, so that
    processes started inside inherit it blocked: a Ctrl-C during their start-up cannot print
    a traceback from them (:func:`guard_worker` then ignores and unblocks it); a SIGINT that
    arrives meanwhile is delivered when the block ends.
    """
    global _critical_depth
    masked = hasattr(signal, "pthread_sigmask") and \
        threading.current_thread() is threading.main_thread()
    if masked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    _critical_depth += 1
    try:
        yield
    finally:
        _critical_depth -= 1
        if masked and _critical_depth == 0:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        if _critical_depth == 0 and _deferred:
            signum = _deferred[0]
            _deferred.clear()
            raise Interrupted(signum)


# -- worker side ---------------------------------------------------------------------------------


def _parent_death_signal(signum: int) -> bool:
    """Ask the Linux kernel to send ``signum`` to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - no libc prctl
        return False


def _watch_parent(parent_pid: int, period_s: float) -> None:
    import time

    while True:
        time.sleep(period_s)
        if os.getppid() != parent_pid:
            os._exit(1)


def guard_worker(parent_pid: int, *, period_s: float = WATCHDOG_PERIOD_S) -> None:
    """Make this (worker) process die with its parent ``parent_pid``.

    Run first in every local worker process (the pool's initializer). On Linux the kernel
    sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``; immediate, even while the
    worker is busy in native code); everywhere a daemon thread checks ``os.getppid()`` every
    ``period_s`` seconds and ends the process once it is not ``parent_pid`` (the parent died
    and the worker was handed to init). SIGINT is ignored: the parent stops the pool.

    Parameters
    ----------
    parent_pid
        Process id of the process that started the pool (``os.getpid()`` there).
    period_s
        Watchdog period (s).
    """
    with contextlib.suppress(ValueError, OSError):  # not the main thread: leave it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if hasattr(signal, "pthread_sigmask"):  # blocked by critical() in the parent
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:  # died before prctl took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(int(parent_pid), float(period_s)),
                     name="lunanet-parent-watchdog", daemon=True).start()
