"""Interruptions of Monte Carlo runs (issue 18, item 3): signals, dead workers, kill -9 of the
main process, two runs into one folder, temporary files. Each test failed before the fix."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest

import lunanet
from doubles import synthetic_trial
from lunanet.errors import OutputError
from lunanet.files import FolderLock
from lunanet.interrupt import (
    Interrupted,
    RunProgress,
    WorkerLostError,
    guard_worker,
    handle_signals,
)
from lunanet.sim.montecarlo import run_montecarlo
from lunanet.sim.persistence import RunStore
from lunanet.sim.scenario import load_config

SRC = Path(lunanet.__file__).resolve().parents[1]  # the tree under test, for subprocesses
needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="reads process states from /proc (Linux)")


def config(n: int = 4):
    return load_config(trajectories=n, frames=6, detectors=("truth",), brightness=(1.0,),
                       seed=0, world="synthetic")


def alive(pid: int) -> bool:
    """Whether a process exists and is not a zombie (a killed child nobody reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def wait_until(cond, timeout_s: float, period_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(period_s)
    return cond()


def worker_children() -> list[int]:
    """Live pool workers (loky processes) whose parent is this process."""
    me, found = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == me and fields[0] not in "ZX" and b"popen_loky" in cmd:
            found.append(int(d.name))
    return found


def saved(out: Path) -> int:
    return len(list((out / "trials").glob("*.json")))


@dataclass(frozen=True)
class Slow:
    """Seeds below ``fast`` are ordinary; the others write their worker's pid to ``piddir``
    and sleep a minute (a trial in flight)."""

    piddir: str
    fast: int = 2
    kill_seed: int | None = None

    def __call__(self, cfg, detector, brightness, seed):
        Path(self.piddir, f"{os.getpid()}").touch()
        if seed == self.kill_seed:
            os.kill(os.getpid(), signal.SIGKILL)  # what the out-of-memory killer does
        if seed >= self.fast:
            time.sleep(60)
        return synthetic_trial(cfg, detector, brightness, seed)


def _pids(piddir: Path) -> list[int]:
    return [int(p.name) for p in piddir.iterdir()]


# -- signals ---------------------------------------------------------------------------------


@needs_proc
def test_sigterm_mid_run_stops_the_workers_and_says_what_is_saved(tmp_path):
    out, piddir = tmp_path / "run", tmp_path / "pids"
    piddir.mkdir()

    def send_sigterm():  # once the two fast trials are saved and two slow ones in flight
        if wait_until(lambda: saved(out) >= 2 and len(_pids(piddir)) >= 2, 60):
            time.sleep(0.3)
            os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=send_sigterm, daemon=True).start()
    t0 = time.monotonic()
    with handle_signals(), pytest.raises(KeyboardInterrupt) as info:
        run_montecarlo(config(4), out, trial_fn=Slow(str(piddir)), workers=2, progress=False)
    stopped_s = time.monotonic() - t0
    exc = info.value
    assert isinstance(exc, Interrupted) and exc.signum == signal.SIGTERM and exc.exit_status == 143
    assert exc.progress == RunProgress(saved=2, total=4, out_dir=out)
    assert str(exc).startswith(f"interrupted by SIGTERM: 2 of 4 trials saved in {out}; ")
    assert "out_dir" in str(exc) and "resume" in str(exc)
    assert stopped_s < 40  # the slow trials (60 s) were not waited for
    assert worker_children() == []  # gone when the exception reached the caller
    assert not any(alive(p) for p in _pids(piddir))
    assert not FolderLock(out).acquire().release()  # the lock was given back


@needs_proc
def test_a_signal_while_the_pool_starts_is_raised_once_it_is_whole(tmp_path, monkeypatch):
    """SIGHUP between the workers' start and their manager thread's: raised in the middle,
    it left the workers unmanaged (or 'cannot join thread before it is started')."""
    from joblib.externals.loky import process_executor as pe

    original = pe._ExecutorManagerThread.start
    sent = []

    def start_with_a_signal(self):
        if not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGHUP)  # the handler runs right here
        return original(self)

    monkeypatch.setattr(pe._ExecutorManagerThread, "start", start_with_a_signal)
    with handle_signals(), pytest.raises(KeyboardInterrupt) as info:
        run_montecarlo(config(4), tmp_path, trial_fn=synthetic_trial, workers=2,
                       progress=False)
    assert sent and isinstance(info.value, Interrupted) and info.value.signum == signal.SIGHUP
    assert info.value.progress.saved == 0
    assert wait_until(lambda: worker_children() == [], 2.0)


def test_keyboard_interrupt_in_process_says_what_is_saved(tmp_path):
    class Stop:
        def __init__(self):
            self.n = 0

        def __call__(self, cfg, detector, brightness, seed):
            self.n += 1
            if self.n == 3:
                raise KeyboardInterrupt
            return synthetic_trial(cfg, detector, brightness, seed)

    with pytest.raises(KeyboardInterrupt) as info:  # a KeyboardInterrupt, saying more
        run_montecarlo(config(4), tmp_path, trial_fn=Stop(), progress=False)
    assert isinstance(info.value, Interrupted) and info.value.exit_status == 130
    assert str(info.value).startswith(f"interrupted by SIGINT: 2 of 4 trials saved in {tmp_path}")


def test_signal_handlers_come_back_after_the_block():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    with handle_signals():
        assert signal.getsignal(signal.SIGTERM) is not before[signal.SIGTERM]
        with pytest.raises(Interrupted) as info:
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(5)  # the handler raises here
        assert info.value.signum == signal.SIGHUP and info.value.exit_status == 129
    assert {s: signal.getsignal(s) for s in before} == before


# -- worker death ----------------------------------------------------------------------------


@needs_proc
def test_a_killed_worker_is_a_clear_error_with_what_is_saved(tmp_path):
    out, piddir = tmp_path / "run", tmp_path / "pids"
    piddir.mkdir()
    fn = Slow(str(piddir), fast=10, kill_seed=2)
    with pytest.raises(WorkerLostError) as info:
        run_montecarlo(config(4), out, trial_fn=fn, workers=2, progress=False)
    msg = str(info.value)
    assert msg.startswith("a worker process was terminated abruptly (exit code SIGKILL(-9): "
                          "killed, often by the out-of-memory killer")
    n = saved(out)
    assert f": {n} of 4 trials saved in {out}; " in msg and "resume" in msg
    assert worker_children() == []
    # resumable: the same call with a healthy trial function finishes the run
    run = run_montecarlo(config(4), out, trial_fn=synthetic_trial, workers=2, progress=False)
    assert run.resumed == n and run.ran == 4 - n


def test_dask_killed_worker_is_a_clear_error(tmp_path):
    distributed = pytest.importorskip("distributed")
    from distributed.scheduler import KilledWorker

    def dies(cfg, detector, brightness, seed):
        raise KilledWorker("trial", SimpleNamespace(address="tcp://10.0.0.7:40000"), 3)

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            pytest.raises(WorkerLostError, match=r"the dask cluster gave up on a task whose "
                          r"workers kept dying .*: 0 of 2 trials saved in"):
        run_montecarlo(config(2), tmp_path, trial_fn=dies, scheduler=cluster.scheduler_address,
                       progress=False)


# -- no process outlives the run -------------------------------------------------------------


@needs_proc
def test_no_worker_outlives_a_finished_run(tmp_path):
    run_montecarlo(config(4), tmp_path, trial_fn=synthetic_trial, workers=2, progress=False)
    assert worker_children() == []  # joblib kept its workers 300 s


DRIVER = textwrap.dedent('''
    import os, sys, time
    from pathlib import Path
    from lunanet.sim.montecarlo import run_montecarlo
    from lunanet.sim.scenario import load_config

    def slow(cfg, detector, brightness, seed):
        Path(os.environ["PIDDIR"], str(os.getpid())).touch()
        time.sleep(60)

    cfg = load_config(trajectories=4, frames=6, detectors=("truth",), brightness=(1.0,),
                      seed=0, world="synthetic")
    run_montecarlo(cfg, sys.argv[1], trial_fn=slow, workers=2, progress=False)
''')


@needs_proc
def test_kill_9_of_the_main_process_leaves_no_worker(tmp_path):
    piddir = tmp_path / "pids"
    piddir.mkdir()
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    env = {**os.environ, "PIDDIR": str(piddir),
           "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    main = subprocess.Popen([sys.executable, str(script), str(tmp_path / "run")], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: len(_pids(piddir)) >= 2, 60), "workers did not start"
        workers = _pids(piddir)
        assert all(alive(p) for p in workers)
        main.kill()
        main.wait()
        t0 = time.monotonic()
        assert wait_until(lambda: not any(alive(p) for p in workers), 5.0), \
            f"workers {[p for p in workers if alive(p)]} outlived kill -9 of their parent"
        assert time.monotonic() - t0 < 5.0
    finally:
        main.kill()
        for p in _pids(piddir):
            if alive(p):
                os.kill(p, signal.SIGKILL)


@needs_proc
def test_guard_worker_ends_a_process_whose_parent_dies(tmp_path):
    """The watchdog alone (the parent-death signal is Linux only): a grandchild guarded on
    its parent's pid is gone within a second of that parent's kill -9."""
    pidfile = tmp_path / "pid"
    code = textwrap.dedent(f'''
        import os, subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c", """
        import os, time, lunanet.interrupt as i
        i._parent_death_signal = lambda s: False  # watchdog only
        i.guard_worker(os.getppid(), period_s=0.1)
        open({str(pidfile)!r}, "w").write(str(os.getpid()))
        time.sleep(60)
        """])
        time.sleep(60)
    ''')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC),
                                                        os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        assert wait_until(lambda: pidfile.exists() and pidfile.read_text(), 30)
        child = int(pidfile.read_text())
        parent.kill()
        parent.wait()
        assert wait_until(lambda: not alive(child), 3.0)
    finally:
        parent.kill()
        if pidfile.exists() and pidfile.read_text() and alive(int(pidfile.read_text())):
            os.kill(int(pidfile.read_text()), signal.SIGKILL)


def test_guard_worker_refuses_a_dead_parent():
    code = ("import lunanet.interrupt as i, os; i.guard_worker(os.getppid() + 10**6); "
            "print('still here')")
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1 and "still here" not in r.stdout
    assert guard_worker.__doc__ and "PR_SET_PDEATHSIG" in guard_worker.__doc__


# -- one run per folder ----------------------------------------------------------------------


def test_a_second_run_into_the_same_folder_is_refused_at_once(tmp_path):
    out = tmp_path / "run"
    started, release = threading.Event(), threading.Event()
    calls: list[int] = []

    def first_fn(cfg, detector, brightness, seed):
        started.set()
        release.wait(30)
        return synthetic_trial(cfg, detector, brightness, seed)

    def second_fn(cfg, detector, brightness, seed):
        calls.append(seed)
        return synthetic_trial(cfg, detector, brightness, seed)

    result = {}
    first = threading.Thread(target=lambda: result.setdefault(
        "run", run_montecarlo(config(2), out, trial_fn=first_fn, progress=False)))
    first.start()
    try:
        assert started.wait(30)
        t0 = time.monotonic()
        with pytest.raises(OutputError, match=rf"{out} is in use by another Monte Carlo run "
                           rf"\(pid {os.getpid()} on .*\); wait for it to finish"):
            run_montecarlo(config(2), out, trial_fn=second_fn, progress=False)
        assert time.monotonic() - t0 < 2.0 and calls == []
    finally:
        release.set()
        first.join(30)
    assert result["run"].ran == 2
    again = run_montecarlo(config(2), out, trial_fn=second_fn, progress=False)  # lock free
    assert again.resumed == 2 and calls == []


def test_the_lock_dies_with_its_holder(tmp_path):
    out = tmp_path / "run"
    code = ("import sys, time; from lunanet.files import FolderLock; "
            "FolderLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(60)")
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], env=env,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(OutputError, match=rf"in use by .*\(pid {holder.pid} on "):
            run_montecarlo(config(2), out, trial_fn=synthetic_trial, progress=False)
        assert not (out / "trials").exists()  # refused before anything was written
        holder.kill()
        holder.wait()
        assert run_montecarlo(config(2), out, trial_fn=synthetic_trial, progress=False).ran == 2
    finally:
        holder.kill()


def test_temporary_files_are_removed_only_under_the_lock_and_only_old_ones(tmp_path):
    out = tmp_path / "run"
    cfg = config(2)
    with RunStore(out, cfg, lock=True) as running:  # a run in progress, about to rename...
        assert running.locked
        busy = running.trials_dir / ".truth__b1p0__s000000.npz.x1.tmp"
        busy.write_bytes(b"half written")
        with pytest.raises(OutputError, match="in use by another Monte Carlo run"):
            RunStore(out, cfg, lock=True)  # ...a second run starting deletes nothing
        RunStore(out, cfg).close()  # a reader (the report) neither
        with pytest.raises(OutputError):
            run_montecarlo(cfg, out, trial_fn=synthetic_trial, progress=False)
        assert busy.exists()
    # the first run was killed: its temporary file is stale, the next run removes it...
    old = time.time() - 60
    os.utime(busy, (old, old))
    fresh = running.trials_dir / ".truth__b1p0__s000001.json.x2.tmp"
    with RunStore(out, cfg, lock=True):
        assert not busy.exists()
    # ...but never one newer than its own lock (a writer that takes no lock)
    fresh.write_bytes(b"being written")
    os.utime(fresh, (time.time() + 5, time.time() + 5))
    with RunStore(out, cfg, lock=True):
        assert fresh.exists()


def test_lock_file_names_its_holder_and_is_emptied_on_release(tmp_path):
    lock = FolderLock(tmp_path / "d", what="a test").acquire()
    try:
        assert lock.locked and lock.holder().startswith(f"pid {os.getpid()} on ")
    finally:
        lock.release()
    assert not lock.locked and (tmp_path / "d" / ".lock").read_text() == ""
    assert json.dumps(FolderLock(tmp_path / "d").holder()) == '"unknown"'
