"""Frames on many processes: local worker processes by default, Ray for more than one machine.

A run's frames are pure functions of (scene, weather, camera, t, seed), so they distribute
without coordination: the driver (`api.simulate`) loads the scene, claims the run folder, ships
one `FrameJob` to every worker, hands out frame indices and writes the manifest last; each
worker renders its frames with the serial loop's own call and writes them into the run folder
(or sends them back). `job.py` is the worker side, shared by both engines; `processes.py` the
local pool; `ray_backend.py` the same over Ray actors (`pip install geoweather[ray]`).
"""
from __future__ import annotations

from .job import FrameJob, FrameRenderer, FrameResult, WorkerSetup, dumps_job, loads_job, rss_bytes
from .processes import ProcessPool, WorkerDied, WorkerFailed, available_cores, threads_per_worker

PREPARE_ON = "driver"
"""Who prepares the weather of a distributed run: "driver" (prepared once, shipped to every
worker inside the job) or "workers" (each prepares its own; deterministic, so the same). Chosen
by measurement (issue 17 report; `geoweather bench --only scale` measures both)."""


def local_workers(workers) -> int:
    """`workers` (None, N or "auto") as a number of local processes: None is 1, auto the cores."""
    if workers is None:
        return 1
    if workers == "auto":
        return available_cores()
    return int(workers)


def start_backend(workers, *, ray: str | None = None, ray_output: str = "auto"):
    """The engine of a distributed run, started now (so that its start-up overlaps the driver's
    scene load): a `ProcessPool` of `local_workers(workers)` processes, or with `ray` a
    `RayBackend` (workers None or auto: the cluster's CPUs). None when the run is serial."""
    if ray is not None:
        from .ray_backend import RayBackend

        return RayBackend(ray, workers=None if workers in (None, "auto") else int(workers), output=ray_output)
    n = local_workers(workers)
    return ProcessPool(n) if n > 1 else None


__all__ = [
    "FrameJob", "FrameRenderer", "FrameResult", "PREPARE_ON", "ProcessPool", "WorkerDied", "WorkerFailed",
    "WorkerSetup", "available_cores", "dumps_job", "loads_job", "local_workers", "rss_bytes", "start_backend",
    "threads_per_worker",
]
