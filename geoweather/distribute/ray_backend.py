"""`RayBackend`: a run's frames as Ray tasks, on a local Ray or a cluster (`pip install geoweather[ray]`).

The same worker code as the local pool (`job.FrameRenderer`): each Ray actor unpickles the job
once (from the object store: the driver puts it there once), builds its tracer, and renders the
frames handed to it, two in flight per actor. Frames go where the run folder is seen: an actor
that finds the run's progress.json with the run's fingerprint writes into it ("shared"); when
any does not (a cluster without a shared file system), every frame comes back encoded and the
driver writes it ("driver"); the manifest says which. A dead actor stops the run as a dead local
worker does (`WorkerDied`; `--resume` renders what is missing).

Ray is imported only here, and only when a run asks for it.
"""
from __future__ import annotations

import errno
import os
import sys
import time
from collections import deque
from pathlib import Path
from typing import Callable, Sequence

from ..config import ConfigError
from .job import FrameRenderer, FrameResult, WorkerSetup
from .processes import IN_FLIGHT, THREAD_ENV, PoolRun, WorkerDied, WorkerFailed

SETUP_PATIENCE_S = 120.0
"""How long the driver waits for its actors to start before it says it is waiting."""
INSTALL_HINT = "pip install 'geoweather[ray]' (or pip install 'ray[default]')"
LOCAL = "local"


def import_ray():
    """Ray, or one line saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"ray: Ray is not installed; {INSTALL_HINT}") from None
    return ray


PROBE_TIMEOUT_S = 5.0
"""How long a HOST:PORT is given to accept a connection before --ray says it cannot be reached
(Ray's own client retried an unreachable address for over two minutes)."""


def probe_address(address: str) -> None:
    """A cluster address HOST:PORT that cannot take a TCP connection within PROBE_TIMEOUT_S is one
    line now. "auto" (or anything without a port) is left to Ray, which reads RAY_ADDRESS."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or address.startswith(("ray://", "auto")):
        return
    if not 1 <= int(port) <= 65535:
        raise ConfigError(f"ray: port {port} of {address!r} is not in 1..65535")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_TIMEOUT_S).close()
    except (OSError, UnicodeError) as e:
        raise ConfigError(f"ray: cannot reach the Ray cluster at {address!r} ({e.strerror or type(e).__name__}; "
                          f"waited {PROBE_TIMEOUT_S:g} s)") from None


class _FrameActor:
    """One Ray worker: its thread budget set at start, then a `job.FrameRenderer` per run
    (`load`), so a sweep's cells reuse the actors (and their imports)."""

    def __init__(self, threads: int):
        from ..jit import limit_threads

        limit_threads(threads)
        self.renderer = None

    def load(self, job_bytes: bytes) -> WorkerSetup:
        self.renderer = None  # the last run's state goes before the next is built
        self.renderer = FrameRenderer(job_bytes)
        return self.renderer.setup

    def render(self, i: int, output: str) -> FrameResult:
        self.renderer.output = output
        return self.renderer.render(i)


class RayBackend:
    """Ray as the engine of a run: `address` "local" starts a Ray on this machine (unless this
    process has one already, which is then used as it is), "auto" or HOST:PORT joins a cluster.
    workers: actors (None: one per CPU of the cluster), each of `threads` threads (one CPU);
    output: "shared", "driver" or "auto" (see the module)."""

    engine = "ray"
    prepare_on: str | None = None

    def __init__(self, address: str, *, workers: int | None = None, output: str = "auto", threads: int = 1):
        ray = import_ray()
        self._ray = ray
        self.address = address
        self.threads = int(threads)
        self.output_asked = output
        self.output = output
        self._started_here = False
        t0 = time.perf_counter()
        # Each actor's environment: its thread budget; on a local Ray also this very geoweather
        # on the path (a checkout that is not installed, too; a cluster's nodes have their own).
        self.env = {k: str(self.threads) for k in THREAD_ENV}
        if address == LOCAL:
            root = str(Path(__file__).resolve().parents[2])
            self.env["PYTHONPATH"] = root + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else "")
        if not ray.is_initialized():
            try:
                if address == LOCAL:
                    ray.init(include_dashboard=False, logging_level="WARNING")
                else:
                    probe_address(address)
                    ray.init(address=address, logging_level="WARNING")
            except ConnectionError as e:
                raise ConfigError(f"ray: cannot join the Ray cluster at {address!r} ({_first_line(e)})") from None
            self._started_here = True
        self.init_s = time.perf_counter() - t0
        # auto: the CPUs free now (actors held by another run keep theirs; asking for more than
        # are free would wait for them)
        cpus = int(ray.available_resources().get("CPU", 0) or ray.cluster_resources().get("CPU", 1))
        self.n = int(workers) if workers else max(1, cpus // self.threads)
        self._actors: list = []

    @property
    def size(self) -> int:
        return self.n

    def describe(self) -> dict:
        return {"engine": self.engine, "ray_address": self.address, "ray_init_s": round(self.init_s, 3),
                "workers_started": self.n, "threads_per_worker": self.threads, "output": self.output,
                "output_asked": self.output_asked}

    def run(self, job_bytes: bytes, indices: Sequence[int], on_result: Callable[[FrameResult], None], *,
            on_setup: Callable[[WorkerSetup], None] | None = None) -> PoolRun:
        ray = self._ray
        from ray.exceptions import RayActorError, RayTaskError

        t_start = time.perf_counter()
        job_ref = ray.put(job_bytes)
        if not self._actors:  # started at the first run, kept for the next (a sweep's cells)
            actor_cls = ray.remote(num_cpus=self.threads, max_restarts=0, runtime_env={"env_vars": self.env})(_FrameActor)
            self._actors = [actor_cls.remote(self.threads) for _ in range(self.n)]
        setups: list[WorkerSetup] = []
        started: list[float] = []
        try:
            loading = [a.load.remote(job_ref) for a in self._actors]
            waited = time.perf_counter()
            while True:  # an actor waits for a free CPU: say so once, keep waiting (a cluster may grow)
                ready, _ = ray.wait(loading, num_returns=len(loading), timeout=SETUP_PATIENCE_S)
                if len(ready) == len(loading):
                    break
                print(f"geoweather: ray: {len(loading) - len(ready)} of {self.n} workers not started after "
                      f"{time.perf_counter() - waited:.0f} s (free CPUs: {ray.available_resources().get('CPU', 0):g}); "
                      "waiting", file=sys.stderr, flush=True)
            for k, ref in enumerate(loading):
                setups.append(self._get(ref, k, RayActorError, RayTaskError))
                started.append(time.perf_counter() - t_start)
                if on_setup is not None:
                    on_setup(setups[-1])
            del job_ref, loading
            self.output = self._choose_output(setups)
            versions = {s.version for s in setups}
            if len(versions) > 1:
                raise ConfigError(f"ray: the workers run different geoweather versions ({', '.join(sorted(versions))}); "
                                  "install the same one on every node")
            pending = deque(indices)
            inflight: dict = {}
            done_by = [0] * self.n
            last_rss = [0] * self.n
            failure: BaseException | None = None
            t0 = time.perf_counter()

            def hand_out(k: int) -> None:
                while pending and sum(1 for kk, _ in inflight.values() if kk == k) < IN_FLIGHT:
                    i = pending.popleft()
                    inflight[self._actors[k].render.remote(i, self.output)] = (k, i)

            for k in range(self.n):
                hand_out(k)
            while inflight:
                ready, _ = ray.wait(list(inflight), num_returns=1)
                ref = ready[0]
                k, i = inflight.pop(ref)
                try:
                    res = self._get(ref, k, RayActorError, RayTaskError, frame=i)
                except BaseException as e:  # noqa: BLE001 - the others finish their frames first
                    failure = failure or e
                    pending.clear()
                    continue
                done_by[k] += 1
                last_rss[k] = res.rss_bytes
                if failure is None:
                    try:
                        on_result(res)
                    except BaseException as e:  # noqa: BLE001
                        failure = e
                        pending.clear()
                if failure is None:
                    hand_out(k)
            render_s = time.perf_counter() - t0
            if failure is not None:
                raise failure
        except BaseException:
            self._kill_actors()  # a failed run leaves no actor behind (a dead one cannot be reused)
            raise
        workers = [{"worker": k, "pid": s.pid, "host": s.host, "threads": self.threads, "start_s": started[k],
                    "setup_s": s.setup_s, "prepared_here": s.prepared_here, "sees_out": s.sees_out,
                    "frames": done_by[k], "rss_mb_last": last_rss[k] / 2**20} for k, s in enumerate(setups)]
        return PoolRun(workers=workers, render_s=render_s, frames=sum(done_by))

    def _choose_output(self, setups: list[WorkerSetup]) -> str:
        """"shared" where every actor sees the run folder (or asked so), else "driver"."""
        if self.output_asked == "driver":
            return "driver"
        sees = all(s.sees_out for s in setups)
        if self.output_asked == "shared" and not sees:
            blind = sorted({s.host for s in setups if not s.sees_out})
            raise ConfigError(f"ray_output: shared, but workers on {', '.join(blind)} do not see the run folder; "
                              "put it on a shared file system or use ray_output = driver")
        return "shared" if sees else "driver"

    def _get(self, ref, k: int, actor_error, task_error, *, frame: int | None = None):
        try:
            return self._ray.get(ref)
        except actor_error as e:
            held = f"; frame {frame} not written" if frame is not None else ""
            raise WorkerDied(errno.ECHILD, f"Ray worker {k} died ({_first_line(e)}){held}") from None
        except task_error as e:
            cause = getattr(e, "cause", None)
            if isinstance(cause, (ConfigError, OSError, MemoryError)):
                raise cause from None
            raise WorkerFailed(f"Ray worker {k} failed: {_first_line(cause or e)}", str(e)) from None

    def _kill_actors(self) -> None:
        for a in self._actors:
            try:
                self._ray.kill(a)
            except Exception:  # noqa: BLE001 - an actor that is gone already
                pass
        self._actors = []

    def close(self) -> None:
        self._kill_actors()
        if self._started_here:
            self._ray.shutdown()
            self._started_here = False


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:300]}" if text else type(e).__name__
