"""`ProcessPool`: frames on local worker processes, each a fresh interpreter (`worker.py`).

Why fresh interpreters and not `multiprocessing`'s fork: the driver has numba's, torch's and
Embree's (TBB) thread pools running by the time it renders, and forking a process with threads
is unsafe; a spawned interpreter also never re-runs the caller's `__main__` (a script calling
`gw.simulate(workers=2)` needs no `if __name__ == "__main__"` guard). Each worker gets its thread
budget in its environment (numba, OpenMP, BLAS) and again through `jit.limit_threads` (numba,
torch, Embree), so N workers of T threads use N x T cores.

Frames are handed out one by one (two in flight per worker, so none waits for the next),
in order of index: a slow worker takes fewer. A worker that dies (killed, out of memory) loses
only the frames it held: the driver stops handing out frames, lets the others finish theirs, and
raises `WorkerDied`; every frame written is whole, and `--resume` renders the missing ones.
"""
from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Callable, Sequence

from ..config import ConfigError
from .job import FrameResult, WorkerSetup

IN_FLIGHT = 2
"""Frames handed to a worker ahead of its results: one rendering, one waiting."""
STOP_GRACE_S = 30.0
"""How long a stopping pool waits for its workers to finish the frame they are writing."""
THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class WorkerDied(ChildProcessError):
    """A worker process ended without being asked to (a signal, the OOM killer): one line naming
    it, how it ended and the frames it held."""


class WorkerFailed(RuntimeError):
    """A worker raised: its exception in one line, its traceback in `.worker_traceback`."""

    def __init__(self, message: str, worker_traceback: str = ""):
        super().__init__(message)
        self.worker_traceback = worker_traceback


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, which a container's cpuset limits)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Each of `workers` workers' share of the cores (at least one thread)."""
    cores = available_cores() if cores is None else cores
    return max(1, cores // max(1, workers))


@dataclass
class _Worker:
    k: int
    proc: subprocess.Popen
    conn: Connection
    spawned: float  # time.time() at spawn
    ready_s: float | None = None  # spawn -> imports done
    info: dict = field(default_factory=dict)
    setup: WorkerSetup | None = None
    held: deque = field(default_factory=deque)  # frame indices handed out, not yet returned
    alive: bool = True
    frames_done: int = 0
    peak_rss: int = 0
    last_rss: int = 0


@dataclass
class PoolRun:
    """What one `ProcessPool.run` measured: per worker, its start-up (spawn to imports done),
    setup (job to tracer ready), frames rendered, resident memory; and the render span."""

    workers: list[dict]
    render_s: float
    frames: int


class ProcessPool:
    """`workers` local worker processes of `threads` threads each, started now (their imports
    overlap whatever the driver does next) and reusable for several runs (a sweep's cells)."""

    def __init__(self, workers: int, *, threads: int | None = None):
        if workers < 1:
            raise ConfigError(f"workers: must be >= 1, got {workers}")
        self.threads = threads_per_worker(workers) if threads is None else int(threads)
        self._workers: list[_Worker] = []
        self._job = 0
        root = str(Path(__file__).resolve().parents[2])  # the folder holding the geoweather package
        env = dict(os.environ)
        for k in THREAD_ENV:
            env[k] = str(self.threads)
        # The workers import this very geoweather (a checkout that is not installed, too).
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            for k in range(workers):
                mine, theirs = socket.socketpair()
                env["GEOWEATHER_WORKER_STARTED"] = repr(time.time())
                proc = subprocess.Popen([sys.executable, "-m", "geoweather.distribute.worker", str(theirs.fileno()),
                                         str(self.threads)], env=env, pass_fds=(theirs.fileno(),), cwd=root,
                                        stdin=subprocess.DEVNULL)
                theirs.close()
                conn = Connection(mine.detach())
                self._workers.append(_Worker(k, proc, conn, spawned=float(env["GEOWEATHER_WORKER_STARTED"])))
        except BaseException:
            self.close()
            raise

    engine = "processes"
    prepare_on: str | None = None  # None: distribute.PREPARE_ON (the bench sets it to compare)

    @property
    def size(self) -> int:
        return len(self._workers)

    def describe(self) -> dict:
        """What the manifest records about the engine."""
        return {"engine": self.engine, "workers_started": self.size, "threads_per_worker": self.threads,
                "start_method": "fresh interpreter (python -m geoweather.distribute.worker)", "output": "shared"}

    # --- one run -------------------------------------------------------------------------------
    def run(self, job_bytes: bytes, indices: Sequence[int], on_result: Callable[[FrameResult], None], *,
            on_setup: Callable[[WorkerSetup], None] | None = None) -> PoolRun:
        """Render frames `indices` of the job on every worker; `on_result` gets each frame's
        result in the driver as it arrives (in completion order). Raises WorkerDied or
        WorkerFailed (after the other workers have finished and handed in their frames), or
        what on_result raised."""
        self._job += 1
        job = self._job
        pending = deque(indices)
        live = [w for w in self._workers if w.alive]
        if not live:
            raise WorkerDied(errno.ECHILD, "no live worker left in the pool")
        for w in live:
            w.setup, w.frames_done, w.peak_rss, w.last_rss = None, 0, 0, 0
            if w.ready_s is not None:
                try:
                    self._send_job(w, job, job_bytes)
                except OSError:  # gone since the last run: a dead worker stops the run
                    self.close()
                    raise self._died(w) from None
        failure: BaseException | None = None
        stopping = False  # no more frames handed out (a failure, or none left)
        t0 = time.perf_counter()
        while True:
            # Wait on workers that hold frames, and on those still starting while frames remain.
            busy = [w for w in live if w.alive and (w.held or (not stopping and pending and w.setup is None))]
            if not busy:
                break
            for conn in wait([w.conn for w in busy]):
                w = next(x for x in busy if x.conn is conn)
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    failure, stopping = failure or self._died(w), True
                    continue
                kind = msg[0]
                if kind == "ready":
                    w.ready_s, w.info = time.time() - w.spawned, msg[1]
                    try:
                        self._send_job(w, job, job_bytes)
                    except OSError:
                        failure, stopping = failure or self._died(w), True
                elif kind == "setup" and msg[1] == job:
                    w.setup = msg[2]
                    if on_setup is not None:
                        on_setup(w.setup)
                elif kind == "done" and msg[1] == job:
                    res: FrameResult = msg[2]
                    w.held.remove(res.index)
                    w.frames_done += 1
                    w.last_rss, w.peak_rss = res.rss_bytes, max(w.peak_rss, res.rss_bytes)
                    if not isinstance(failure, _ResultFailed):
                        try:
                            on_result(res)
                        except BaseException as e:  # noqa: BLE001 - stop the workers first, then raise it
                            failure, stopping = _ResultFailed(e), True
                elif kind == "error":
                    _, name, message, tb, err_no, filename = msg
                    failure = failure or _worker_error(w, name, message, tb, err_no, filename)
                    stopping = True
                    w.held.clear()
                    w.alive = False
                # (a "setup" or "done" of an earlier job, left by a run that ended first, is dropped)
                while not stopping and w.alive and w.setup is not None and pending and len(w.held) < IN_FLIGHT:
                    i = pending.popleft()
                    w.held.append(i)
                    try:
                        w.conn.send(("frame", i))
                    except OSError:
                        failure, stopping = failure or self._died(w), True
            if stopping:
                pending.clear()
        render_s = time.perf_counter() - t0
        if failure is not None:
            self.close()
            raise failure.error if isinstance(failure, _ResultFailed) else failure
        return PoolRun(workers=[self._describe(w) for w in live], render_s=render_s,
                       frames=sum(w.frames_done for w in live))

    def _send_job(self, w: _Worker, job: int, job_bytes: bytes) -> None:
        w.conn.send(("job", job, job_bytes))

    def _died(self, w: _Worker) -> WorkerDied:
        """Worker w's socket closed without a word: it is gone; say how and with which frames."""
        w.alive = False
        try:
            rc = w.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            rc = None
        how = (f"killed by {signal.Signals(-rc).name}" if rc is not None and rc < 0 and -rc in signal.valid_signals()
               else f"exit code {rc}" if rc is not None else "unresponsive")
        held = sorted(w.held)
        w.held.clear()
        frames = f"; frame{'s' if len(held) != 1 else ''} {', '.join(map(str, held))} not written" if held else ""
        return WorkerDied(errno.ECHILD, f"worker {w.k} (pid {w.proc.pid}) died ({how}){frames}")

    def _describe(self, w: _Worker) -> dict:
        s = w.setup
        return {"worker": w.k, "pid": w.proc.pid, "threads": self.threads,
                "start_s": w.ready_s, "import_s": w.info.get("import_s"),
                "setup_s": s.setup_s if s else None, "prepared_here": s.prepared_here if s else None,
                "frames": w.frames_done, "rss_mb_last": w.last_rss / 2**20, "rss_mb_peak": w.peak_rss / 2**20}

    # --- end -----------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop every worker: ask, wait for the frame each is writing, then kill what is left."""
        for w in self._workers:
            if w.proc.poll() is None:
                try:
                    w.conn.send(("stop",))
                except OSError:
                    pass
        deadline = time.time() + STOP_GRACE_S
        for w in self._workers:
            try:
                w.proc.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                w.proc.kill()
                w.proc.wait()
            try:
                w.conn.close()
            except OSError:
                pass
            w.alive = False

    def __enter__(self) -> "ProcessPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _ResultFailed(Exception):
    """What the driver's own on_result raised (writing a frame it was sent), carried to the end."""

    def __init__(self, error: BaseException):
        super().__init__(str(error))
        self.error = error


def _worker_error(w: _Worker, name: str, message: str, tb: str, err_no, filename) -> BaseException:
    """A worker's exception as the driver raises it: bad input stays a ConfigError, a full disk
    an OSError (one line, exit 1 on the command line), anything else a WorkerFailed."""
    if name == "ConfigError":
        return ConfigError(message)
    if name == "MemoryError":
        return MemoryError(f"worker {w.k}: {message}")
    if err_no is not None:  # an OSError (disk full, read-only folder) in the worker: the same here
        e = OSError(err_no, message.split("] ", 1)[-1] if message.startswith("[Errno") else message)
        e.filename = filename
        e.strerror = os.strerror(err_no) if err_no else message
        return e
    return WorkerFailed(f"worker {w.k} (pid {w.proc.pid}) failed: {name}: {message}", tb)
