"""Monte Carlo runs of the closed loop: local (loky processes) or distributed (dask), resumable.

The unit of work is one trajectory seed with every (detector, brightness) combination of the
run still to do: the trajectory, the world and the rendered radiance are shared by all of them
(``lunanet.sim.trial.run_trajectory_group`` when it exists, otherwise ``run_trial`` called once
per combination). Workers only compute; the driver process writes each finished trial to the
run folder as soon as it arrives (:class:`lunanet.sim.persistence.RunStore`), so no shared file
system is needed for a dask cluster and an interruption loses only the trials in flight.

The result of a run is read back from the run folder, sorted by ``(detector, brightness,
seed)``: it is the same for any number of workers, any completion order, any scheduler, and
for a run interrupted and resumed any number of times. Every trial records the fingerprint of
the detector that made it (:func:`detector_fingerprints`); resuming a folder whose trials were
made by another detector model (e.g. after ``lunanet train --export`` replaced the weights) is
refused with a :class:`ConfigError`, never mixed.

Interruptions (:mod:`lunanet.interrupt`): the run holds its folder's lock
(``DIR/.lock``) while it runs, so a second run into the same folder is refused at once. Local
workers are the processes of a loky executor owned by the run: they die with the main process
even after ``kill -9`` (:func:`lunanet.interrupt.guard_worker`), and any way out of the run
other than success (a signal, an error, a dead worker) kills them before the exception goes on;
none outlives the call. A signal becomes :class:`lunanet.interrupt.Interrupted` and a dead worker
:class:`lunanet.interrupt.WorkerLostError`, both saying how many trials are saved and how to
resume.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lunanet.errors import ConfigError, LunaNetError
from lunanet.interrupt import Interrupted, RunProgress, WorkerLostError, received_signal
from lunanet.sim.persistence import RunStore, TrialKey, trial_key
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig, load_config

__all__ = [
    "DEMO_SETTINGS",
    "GroupFn",
    "MonteCarloRun",
    "TrialFn",
    "default_workers",
    "demo_config",
    "detector_fingerprints",
    "detector_identities",
    "group_from_trial_fn",
    "probe_scheduler",
    "run_montecarlo",
]

log = logging.getLogger(__name__)

CONNECT_TIMEOUT = "20s"
"""How long to wait for a dask scheduler given by address."""

SCHEDULER_PROBE_TIMEOUT_S = 10.0
"""How long :func:`probe_scheduler` waits for a connection and for the scheduler's greeting."""

_HANDSHAKE_MAX_BYTES = 1 << 20
"""Largest first message a dask scheduler sends (its handshake: a few hundred bytes)."""


def probe_scheduler(address: str, *, timeout_s: float | None = None,
                    label: str = "scheduler") -> None:
    """Check that a dask scheduler answers at ``address`` before a client is made.

    A dask server writes its handshake (a length-prefixed msgpack message) as soon as a
    connection is accepted; ``distributed`` itself waits for it with no time limit and reads
    any first 8 bytes as a length (an HTTP server's reply asks for exbibytes). Here the TCP
    connection and the greeting each get ``timeout_s`` (default
    :data:`SCHEDULER_PROBE_TIMEOUT_S`) and the greeting must look like a dask handshake. For
    ``tls://`` only the connection is checked (the TLS handshake comes first).

    Raises
    ------
    ConfigError
        ``"<label> <address>: no dask scheduler answered there (<why>)"``.
    """
    import socket
    import struct

    timeout = SCHEDULER_PROBE_TIMEOUT_S if timeout_s is None else float(timeout_s)
    text = str(address).strip()
    scheme, _, rest = text.rpartition("://")
    if scheme not in ("", "tcp", "tls"):  # inproc://, ucx://: left to distributed
        return
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")

    def refuse(why: str) -> ConfigError:
        return ConfigError(f"{label} {text}: no dask scheduler answered there ({why})")

    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout)
    except TimeoutError:
        raise refuse(f"no connection within {timeout:g} s") from None
    except (OSError, ValueError) as exc:
        raise refuse(getattr(exc, "strerror", None) or str(exc) or type(exc).__name__) from None
    with sock:
        if scheme == "tls":
            return
        deadline = time.monotonic() + timeout

        def read(n: int) -> bytes:
            buf = b""
            while len(buf) < n:
                sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = sock.recv(n - len(buf))
                if not chunk:
                    raise ConnectionError("the server closed the connection")
                buf += chunk
            return buf

        try:
            (n,) = struct.unpack("<Q", read(8))
            if not 0 < n <= _HANDSHAKE_MAX_BYTES:
                raise ValueError("its first message is not a dask handshake")
            body = read(n)
        except TimeoutError:
            raise refuse(f"the server sent no dask handshake within {timeout:g} s") from None
        except (OSError, ValueError) as exc:
            raise refuse(str(exc) or type(exc).__name__) from None
        if b"pickle-protocol" not in body:
            raise refuse("its first message is not a dask handshake")

TrialFn = Callable[[ScenarioConfig, str, float, int], TrialResult]
"""``run_trial(config, detector, brightness, seed) -> TrialResult``."""

GroupFn = Callable[[ScenarioConfig, int, Sequence[str], Sequence[float]], list[TrialResult]]
"""``run_trajectory_group(config, seed, detectors, brightness_levels) -> list[TrialResult]``:
one result per (detector, brightness) pair, each equal to ``run_trial`` of that pair."""

DEMO_SETTINGS: dict[str, Any] = {
    "trajectories": 3,
    "frames": 40,
    "detectors": ("lunanet", "trinary"),
    "brightness": (0.7, 1.0, 1.3),
}
"""What ``lunanet demo`` runs: a small version of the paper's experiment."""


def demo_config(**overrides: Any) -> ScenarioConfig:
    """The ``lunanet demo`` scenario (:data:`DEMO_SETTINGS` over the defaults, then overrides)."""
    return load_config(None, **{**DEMO_SETTINGS, **overrides})


def default_workers() -> int:
    """Number of local worker processes used when none is asked for: one per CPU core."""
    return max(1, os.cpu_count() or 1)


def group_from_trial_fn(trial_fn: TrialFn) -> GroupFn:
    """A group function that calls ``trial_fn`` once per (detector, brightness) pair."""
    return _TrialGroup(trial_fn)


@dataclass(frozen=True)
class _TrialGroup:
    trial_fn: TrialFn

    def __call__(self, config, seed, detectors, brightness_levels) -> list[TrialResult]:
        return [self.trial_fn(config, d, b, seed) for d in detectors for b in brightness_levels]


def detector_fingerprints(config: ScenarioConfig
                          ) -> tuple[dict[str, str], dict[str, float | None]]:
    """Fingerprint and input-file time of every detector of a run, as the trials build them.

    Returns
    -------
    fingerprints
        Detector name -> :func:`lunanet.detect.registry.detector_fingerprint` of
        :func:`lunanet.sim.trial.make_detector` (LunaNet: SHA-256 of the weights file it loads
        and its threshold / post-processing settings; trinary and truth: their parameters).
    changed_at
        Detector name -> mtime of its input files (POSIX s; None: it loads none).
    """
    fps, changed_at, _ = detector_identities(config)
    return fps, changed_at


def detector_identities(config: ScenarioConfig) -> tuple[dict, dict, dict]:
    """:func:`detector_fingerprints` and, per detector, what a run folder also records:
    ``{"aliases": older fingerprints of the same model, "arithmetic": float32 / bfloat16 or
    None}`` (:func:`lunanet.detect.registry.detector_fingerprint_aliases`,
    :func:`~lunanet.detect.registry.detector_arithmetic`)."""
    from lunanet.detect.registry import (
        detector_arithmetic,
        detector_fingerprint,
        detector_fingerprint_aliases,
        detector_inputs_mtime,
    )
    from lunanet.sim.trial import make_detector

    dets = {name: make_detector(name) for name in config.detectors}
    return ({n: detector_fingerprint(d) for n, d in dets.items()},
            {n: detector_inputs_mtime(d) for n, d in dets.items()},
            {n: {"aliases": detector_fingerprint_aliases(d),
                 "arithmetic": detector_arithmetic(d)} for n, d in dets.items()})


def _default_group_fn() -> GroupFn:
    """:func:`lunanet.sim.trial.run_trajectory_group` (imported on first use: the closed loop
    brings the renderer and the filter)."""
    from lunanet.sim.trial import run_trajectory_group

    return run_trajectory_group


@dataclass(frozen=True)
class MonteCarloRun:
    """A finished Monte Carlo run.

    Attributes
    ----------
    config
        Its configuration (also in ``out_dir/config.toml``).
    out_dir
        The run folder.
    trials
        Every trial, read back from ``out_dir/trials``, sorted by (detector, brightness, seed).
    ran
        Trials computed by this call.
    resumed
        Trials found finished in the folder and not run again.
    rerun
        Trials whose files were damaged, and were run again, with the reason.
    wall_s
        Wall time of this call (s).
    """

    config: ScenarioConfig
    out_dir: Path
    trials: tuple[TrialResult, ...]
    ran: int
    resumed: int
    rerun: dict[TrialKey, str] = field(default_factory=dict)
    wall_s: float = 0.0

    def select(self, detector: str | None = None, brightness: float | None = None
               ) -> list[TrialResult]:
        """Trials of one detector and/or one brightness level, in seed order."""
        return [
            t for t in self.trials
            if (detector is None or t.detector == detector)
            and (brightness is None or float(t.brightness) == float(brightness))
        ]


@dataclass(frozen=True)
class _Task:
    seed: int
    detectors: tuple[str, ...]
    brightness: tuple[float, ...]
    wanted: frozenset[TrialKey]


def _plan(config: ScenarioConfig, todo: Sequence[TrialKey]) -> list[_Task]:
    """One task per seed: the smallest detector x brightness product covering its missing
    trials (in config order)."""
    by_seed: dict[int, set[TrialKey]] = {}
    for key in todo:
        by_seed.setdefault(key[2], set()).add(key)
    tasks = []
    for seed in sorted(by_seed):
        keys = by_seed[seed]
        dets = tuple(d for d in config.detectors if any(k[0] == d for k in keys))
        levels = tuple(float(b) for b in config.brightness if any(k[1] == b for k in keys))
        tasks.append(_Task(seed, dets, levels, frozenset(keys)))
    return tasks


def _run_task(group_fn: GroupFn, config: ScenarioConfig, task: _Task
              ) -> tuple[int, list[TrialResult]]:
    """Worker side: compute one seed's trials. Top-level so that it pickles."""
    return task.seed, list(group_fn(config, task.seed, task.detectors, task.brightness))


def run_montecarlo(
    config: ScenarioConfig,
    out_dir: str | Path,
    *,
    workers: int = 1,
    scheduler: Any = None,
    trial_fn: TrialFn | None = None,
    group_fn: GroupFn | None = None,
    fingerprints: dict[str, str] | None = None,
    progress: bool = True,
) -> MonteCarloRun:
    """Run (or resume) every trial of ``config`` and save it in ``out_dir``.

    Parameters
    ----------
    config
        The scenario: trajectory seeds ``config.seed .. config.seed + trajectories - 1``, each
        flown with every detector in ``config.detectors`` at every level in
        ``config.brightness``.
    out_dir
        Run folder. Finished trials already in it are not run again; damaged ones (failed
        checksum, truncated) are run again. A folder holding another config is refused.
    workers
        Local worker processes (a loky executor owned by the call, the engine under joblib);
        1 runs in this process. Ignored with ``scheduler``.
    scheduler
        A dask.distributed scheduler address (``"tcp://host:8786"``) or a ``Client``; the
        trials then run on that cluster. A client passed in is left open.
    trial_fn, group_fn
        What computes the trials (at most one of the two): ``trial_fn(config, detector,
        brightness, seed)`` or ``group_fn(config, seed, detectors, brightness_levels)``. Both
        must be pure. Default: ``lunanet.sim.trial.run_trajectory_group`` (or ``run_trial``).
    fingerprints
        Detector name -> fingerprint of what computes its trials, recorded with each trial and
        checked on resume. Default: with the default trial function,
        :func:`detector_fingerprints` (the registry's detectors); with ``trial_fn`` or
        ``group_fn``, none (nothing recorded or checked: the caller vouches for them).
    progress
        Show a progress bar over trials (tqdm, on stderr).

    Returns
    -------
    MonteCarloRun
        All trials of the run, read back from the folder, sorted by (detector, brightness,
        seed).

    Raises
    ------
    ConfigError
        ``out_dir`` holds a run of another config or trials of another detector model (other
        weights or settings), ``workers < 1``, trajectories so long that the sun can set
        before their ends (:func:`lunanet.sim.trial.check_daylight`), or the scheduler cannot
        be reached.
    OutputError
        Another run holds ``out_dir`` (its lock; the message names the pid), or ``out_dir``
        holds files of no Monte Carlo run (``RunStore.claim_folder``: never overwritten).
    lunanet.interrupt.Interrupted
        A signal or ``KeyboardInterrupt`` stopped the run (a ``KeyboardInterrupt``, saying how
        many trials are saved). Trials finished before it are saved and a new call resumes
        after them; the local workers are gone before it is raised.
    lunanet.interrupt.WorkerLostError
        A worker process died (killed, out of memory, a native crash) or a dask cluster gave up
        on a task (``KilledWorker``); the same holds for the saved trials and the workers.
    """
    if trial_fn is not None and group_fn is not None:
        raise ValueError("give trial_fn or group_fn, not both")
    if int(workers) < 1:
        raise ConfigError(f"workers must be at least 1; got {workers}")
    start = time.perf_counter()
    RunStore.check_config(config)
    from lunanet.sim.trial import check_daylight

    check_daylight(config)  # every seed in daylight over its whole length, before any work
    # The output-folder policy: new, this config's run (resumed) or refused; a second run is
    # refused at the lock before any work.
    lock = RunStore.claim_folder(out_dir)
    try:
        changed_at: dict[str, float | None] = {}
        identities: dict[str, dict] = {}
        if fingerprints is None and trial_fn is None and group_fn is None:
            fingerprints, changed_at, identities = detector_identities(config)
        store = RunStore(out_dir, config, fingerprints=fingerprints, changed_at=changed_at,
                         identities=identities, lock=lock)
    except BaseException:
        lock.release()
        raise
    with store:
        done, damaged = store.scan()
        for key, reason in damaged.items():
            log.warning("trial %s is damaged (%s); running it again", key, reason)
            store.discard(key)
        all_keys = store.keys()
        todo = [k for k in all_keys if k not in done]
        if todo:
            if group_fn is None:
                group_fn = group_from_trial_fn(trial_fn) if trial_fn is not None else \
                    _default_group_fn()
            _run_tasks(store, group_fn, config, _plan(config, todo), all_keys, len(done),
                       int(workers), scheduler, progress)
        trials = tuple(store.load_all())
    return MonteCarloRun(
        config=config,
        out_dir=Path(out_dir),
        trials=trials,
        ran=len(todo),
        resumed=len(done),
        rerun=dict(damaged),
        wall_s=time.perf_counter() - start,
    )


def _run_tasks(store: RunStore, group_fn: GroupFn, config: ScenarioConfig, tasks: list[_Task],
               all_keys: list[TrialKey], n_done: int, workers: int, scheduler: Any,
               progress: bool) -> None:
    """Compute the tasks and save their trials; turn an interruption or a dead worker into
    :class:`Interrupted` / :class:`WorkerLostError` once the pool is shut down."""
    by_seed = {t.seed: t for t in tasks}
    bar = _progress(len(all_keys), n_done, enabled=progress)
    stream = _execute(group_fn, config, tasks, workers, scheduler)

    def state() -> RunProgress:  # trials committed (JSON marker written), counted on disk
        saved = sum(1 for k in all_keys if store.paths(k)[0].is_file())
        return RunProgress(saved=saved, total=len(all_keys), out_dir=store.out_dir)

    try:
        for seed, results in stream:
            _accept(store, by_seed[seed], results, all_keys, bar)
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else \
            (received_signal() or signal.SIGINT)
        raise Interrupted(signum, state()) from None
    except Exception as exc:
        what = _worker_loss(exc)
        if what is None:
            raise
        signum = received_signal()
        if signum is not None:  # the signal reached the workers too (timeout, SLURM, Ctrl-C)
            raise Interrupted(signum, state()) from None
        raise WorkerLostError(what, state()) from None
    finally:
        stream.close()  # kills the local workers / cancels the futures still pending
        bar.close()


_EXIT_CODES = re.compile(r"exit codes? of the workers (?:are|is) \{([^}]*)\}")


def _worker_loss(exc: BaseException) -> str | None:
    """What happened, when ``exc`` says that a worker process died; else None."""
    from concurrent.futures.process import BrokenProcessPool

    if isinstance(exc, BrokenProcessPool):
        m = _EXIT_CODES.search(str(exc))
        codes = m.group(1).strip() if m else ""
        why = f"exit code {codes}" if codes else "no exit code"
        if "SIGKILL" in codes or "-9" in codes:
            why += ": killed, often by the out-of-memory killer; fewer --workers use less memory"
        elif "SIGSEGV" in codes or "SIGBUS" in codes or "SIGABRT" in codes:
            why += ": a crash in native code"
        return f"a worker process was terminated abruptly ({why})"
    if type(exc).__name__ == "KilledWorker":  # dask.distributed
        detail = " ".join(str(exc).split())[:300]
        return f"the dask cluster gave up on a task whose workers kept dying ({detail})"
    return None


def _progress(total: int, initial: int, *, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc="trials", unit="trial",
                dynamic_ncols=True)


def _accept(store: RunStore, task: _Task, results: list[TrialResult], all_keys, bar) -> None:
    """Save the wanted results of one task; refuse results that are not the run's."""
    valid = set(all_keys)
    remaining = set(task.wanted)
    for result in results:
        key = trial_key(result)
        if key not in valid or key[2] != task.seed:
            raise LunaNetError(f"the trial function returned trial {key}, which was not asked for "
                               f"(seed {task.seed})")
        if key in remaining:
            store.save(result)
            remaining.discard(key)
            bar.update(1)
    if remaining:
        raise LunaNetError(f"the trial function returned no result for {sorted(remaining)}")


def _execute(group_fn: GroupFn, config: ScenarioConfig, tasks: list[_Task], workers: int,
             scheduler: Any):
    """Yield ``(seed, results)`` for every task, in completion order."""
    if scheduler is not None:
        yield from _execute_dask(group_fn, config, tasks, scheduler)
    elif workers == 1 or len(tasks) == 1:
        for task in tasks:
            yield _run_task(group_fn, config, task)
    else:
        yield from _execute_local(group_fn, config, tasks, min(workers, len(tasks)))


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
                "NUMEXPR_NUM_THREADS")
"""Thread-pool sizes set in the workers (cores / workers unless set here), as joblib does."""


def _start_quiet_resource_trackers() -> None:
    """Start loky's and multiprocessing's resource-tracker processes with their leak warnings
    off (no-op when they run already). They remove the semaphores of workers killed by an
    interruption, and would print a multi-line warning about it after the run's one-line
    message."""
    from multiprocessing import resource_tracker as mp_tracker

    from joblib.externals.loky.backend import resource_tracker as loky_tracker

    old = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(
        [w for w in (old, "ignore:resource_tracker:UserWarning") if w])
    try:
        loky_tracker.ensure_running()
        mp_tracker.ensure_running()
    finally:
        if old is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old


_LOKY_WORKER_STOPPED = "A worker stopped while some jobs were given to the executor"


def _quiet_loky_worker_warning() -> None:
    """Ignore loky's "A worker stopped while some jobs were given to the executor" warning
    (its manager thread, when a worker exits cleanly as the executor shuts down at the end of
    a normal run). Its workers here have no idle timeout and no task limit, so a clean exit
    is never lost work; a worker that dies is reported by the run (``WorkerLostError``)."""
    import warnings

    warnings.filterwarnings("ignore", message=re.escape(_LOKY_WORKER_STOPPED),
                            category=UserWarning)


def _execute_local(group_fn: GroupFn, config: ScenarioConfig, tasks: list[_Task], n: int):
    """The tasks on ``n`` local worker processes (a loky executor owned by this run).

    The workers run :func:`lunanet.interrupt.guard_worker` first (they die with this process,
    even after ``kill -9``). When the generator ends in any way but success (closed early, an
    exception, a signal), the workers are killed before it returns; after success they are
    joined: no worker outlives the run.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    from joblib.externals.loky import ProcessPoolExecutor, cpu_count

    from lunanet.interrupt import critical, guard_worker

    threads = str(max(1, cpu_count() // n))
    env = {v: os.environ.get(v, threads) for v in _THREAD_VARS}
    _quiet_loky_worker_warning()
    with critical():  # a signal here is raised once the pool is whole
        _start_quiet_resource_trackers()
        executor = ProcessPoolExecutor(max_workers=n, initializer=guard_worker,
                                       initargs=(os.getpid(),), env=env)
    queued = iter(tasks)
    running: set = set()

    def submit_next() -> None:
        task = next(queued, None)
        if task is not None:
            with critical():  # a submit may start workers and the manager thread
                running.add(executor.submit(_run_task, group_fn, config, task))

    # At most n tasks in flight: nothing waits in the executor's queue, so an interruption
    # loses only the tasks being computed (and loky's shutdown finds no queued work).
    finished = False
    try:
        for _ in range(n):
            submit_next()
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                running.discard(future)
                result = future.result()
                submit_next()
                yield result
        finished = True
    finally:
        with critical():
            executor.shutdown(wait=True, kill_workers=not finished)


def _execute_dask(group_fn: GroupFn, config: ScenarioConfig, tasks: list[_Task], scheduler: Any):
    from distributed import Client, as_completed

    own = not isinstance(scheduler, Client)
    if own:
        if isinstance(scheduler, str):
            probe_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError, MemoryError) as exc:
            msg = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise ConfigError(f"cannot reach the dask scheduler at {scheduler!r}: {msg}") from None
    else:
        client = scheduler
    futures = []
    try:
        futures = [client.submit(_run_task, group_fn, config, t, pure=False) for t in tasks]
        for future in as_completed(futures, loop=client.loop):
            yield future.result()
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        if own:
            client.close()
