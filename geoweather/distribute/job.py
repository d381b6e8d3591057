"""`FrameJob`: one run's frames as a worker receives them, and `FrameRenderer`, the worker side.

Frame i of a run is a pure function of (scene, weather, camera i, t_i, seed): a worker given the
same scene, the same prepared weather and the same per-frame arguments renders the same bytes,
in any process and in any order. The job carries exactly those arguments (`render_frame`'s, as
the serial loop in `api` passes them) and is pickled once by the driver (`dumps_job`) and sent to
every worker, local or on a Ray cluster.

What pickle cannot carry is handled here, by name:
- a scene's camera path (often a closure) is dropped: a worker renders the cameras it is given;
- a `RayCaster` (an Embree BVH) travels as its mesh and is rebuilt where it lands
  (`RayCaster.__reduce__`), which is the worker's BVH build.
"""
from __future__ import annotations

import io
import os
import pickle
import time
from dataclasses import dataclass, field
from typing import Any

from ..cameras import Camera
from ..io.outputs import encode_frame, write_frame_files
from ..render.compositor import render_frame
from ..render.frame import Frame
from ..render.prepare import describe_layers, prepare
from ..render.tracer import Tracer
from ..scene import Scene
from ..weather.base import WeatherConfig, WeatherLayer

OUTPUT_MODES = ("shared", "driver")
"""Where a worker's frames go: "shared", written by the worker into the run folder (a file
system the workers share with the driver); "driver", sent back encoded and written there."""


@dataclass
class FrameJob:
    """The frames of one run, as every worker gets them.

    scene: the driver's Scene (its camera path dropped in transit); weather: the configs;
    layers: the driver's prepared layers, or None for each worker to prepare its own from
    `weather` over `cameras` with `seed` (the same call as the serial run's). cameras, times,
    velocities: per frame index, as `api.camera_motion` gave them. out: the run folder, or None
    (frames go back to the driver); fingerprint: the run's (a worker checks that it sees the
    same folder before writing into it); return_frames: send each rendered Frame back."""

    scene: Scene
    weather: tuple[WeatherConfig, ...]
    cameras: list[Camera]
    times: list[float]
    velocities: list[tuple[float, float, float]]
    seed: int = 0
    supersample: int = 1
    layers: list[WeatherLayer] | None = None
    out: str | None = None
    fingerprint: str | None = None
    return_frames: bool = False


@dataclass
class FrameResult:
    """What a worker sends back for frame `index`: its stage timings, the seconds spent encoding
    and writing it, the worker's resident memory after it, and (when asked) the frame itself or
    its encoded files for the driver to write."""

    index: int
    timings: dict[str, float]
    pid: int = 0
    write_s: float = 0.0
    rss_bytes: int = 0
    frame: Frame | None = None
    files: list[tuple[str, bytes]] | None = None


@dataclass
class WorkerSetup:
    """A worker's start, in seconds: `setup_s` unpickling the job and building its tracer (the
    BVH; the weather preparation too when `prepared_here`), `prepare` the preparation timings
    (only when prepared here), `sees_out` whether the run folder is visible from it."""

    pid: int
    host: str
    setup_s: float
    prepared_here: bool
    prepare: dict[str, float] = field(default_factory=dict)
    sees_out: bool = False
    rss_bytes: int = 0
    describe: dict[str, Any] = field(default_factory=dict)
    caster_backend: str = ""
    version: str = ""


# --- pickling ------------------------------------------------------------------------------------
class _JobPickler(pickle.Pickler):
    """Pickles a FrameJob, leaving out the scene's camera path (a worker renders given cameras)."""

    def __init__(self, f, scene: Scene):
        super().__init__(f, protocol=pickle.HIGHEST_PROTOCOL)
        self._path_id = id(scene.camera_path) if scene.camera_path is not None else None

    def persistent_id(self, obj):
        if self._path_id is not None and id(obj) == self._path_id:
            return "scene.camera_path"
        return None


class _JobUnpickler(pickle.Unpickler):
    def persistent_load(self, pid):
        if pid == "scene.camera_path":
            return None
        raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")


def dumps_job(job: FrameJob) -> bytes:
    """The job as bytes, once for every worker (the scene and prepared layers are shared inside
    one pickle, so a layer that holds the scene points at the same unpickled scene)."""
    buf = io.BytesIO()
    _JobPickler(buf, job.scene).dump(job)
    return buf.getvalue()


def loads_job(data: bytes) -> FrameJob:
    return _JobUnpickler(io.BytesIO(data)).load()


# --- the worker side -----------------------------------------------------------------------------
def rss_bytes() -> int:
    """This process's resident memory now (Linux /proc; elsewhere its peak, from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class FrameRenderer:
    """A worker's state for one job: the unpickled scene, the tracer over the (shipped or
    re-prepared) weather layers, and `render(i)`, which renders frame i exactly as the serial
    loop does and writes it (output "shared") or returns it."""

    def __init__(self, job_bytes: bytes, *, output: str = "shared"):
        import socket

        t0 = time.perf_counter()
        job = loads_job(job_bytes)
        self.job = job
        prep: dict[str, float] = {}
        if job.layers is None:
            self.tracer, prep = prepare(job.scene, job.weather, job.cameras, seed=int(job.seed))
        else:
            self.tracer = Tracer(job.scene, job.layers)
        self.tracer.caster  # noqa: B018 - the BVH is built in setup, not in the first frame
        self.output = output
        sees = bool(job.out) and sees_run_folder(job.out, job.fingerprint)
        self.setup = WorkerSetup(pid=os.getpid(), host=socket.gethostname(), setup_s=time.perf_counter() - t0,
                                 prepared_here=job.layers is None, prepare=prep, sees_out=sees, rss_bytes=rss_bytes(),
                                 describe=describe_layers(self.tracer.layers),
                                 caster_backend=job.scene.caster.backend, version=package_version())

    def render(self, i: int) -> FrameResult:
        job = self.job
        frame = render_frame(self.tracer, job.cameras[i], t=job.times[i], seed=int(job.seed),
                             supersample=int(job.supersample), frame_index=i, camera_velocity=job.velocities[i])
        res = FrameResult(index=i, timings=dict(frame.timings), pid=os.getpid())
        if job.out is not None:
            t0 = time.perf_counter()
            files = encode_frame(i, frame)
            if self.output == "shared":
                write_frame_files(job.out, files)
            else:
                res.files = files
            res.write_s = time.perf_counter() - t0
        if job.return_frames:
            res.frame = frame
        res.rss_bytes = rss_bytes()
        return res


def package_version() -> str:
    """geoweather's installed version (workers on a cluster must all run the same one)."""
    from importlib import metadata

    try:
        return metadata.version("geoweather")
    except metadata.PackageNotFoundError:
        return "not installed"


def sees_run_folder(out: str, fingerprint: str | None) -> bool:
    """Whether the run folder `out` the driver claimed is the one this process sees: its
    progress.json carries the run's fingerprint (no file is written to find out)."""
    import json
    from pathlib import Path

    from ..io.outputs import PROGRESS

    try:
        data = json.loads((Path(out) / PROGRESS).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and fingerprint is not None and data.get("fingerprint") == fingerprint


RSS_MARKS = (1, 10, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000)
"""Frame counts after which a run records a process's resident memory (the manifest's
`rendered.memory`): enough to see whether it stays flat over a long run."""


class MemoryTrace:
    """Resident memory of one process at the frame counts of RSS_MARKS and at the end, in MB:
    this process's own (`note(n)`), or a worker's as its results report it (`note(n, rss)`)."""

    def __init__(self):
        self.marks: dict[str, float] = {}
        self.peak_mb = 0.0
        self.last_mb: float | None = None

    def note(self, frames_done: int, rss: int | None = None) -> None:
        if frames_done in RSS_MARKS or rss is not None:
            mb = (rss_bytes() if rss is None else rss) / 2**20
            self.peak_mb = max(self.peak_mb, mb)
            if rss is not None:
                self.last_mb = mb
            if frames_done in RSS_MARKS:
                self.marks[f"after_{frames_done}"] = round(mb, 1)

    def as_dict(self) -> dict[str, float]:
        """{"after_N": MB, ..., "end": MB, "peak_sampled": MB}; end is the last reported value
        for a worker's trace, this process's memory now for its own."""
        end = self.last_mb if self.last_mb is not None else rss_bytes() / 2**20
        return {**self.marks, "end": round(end, 1), "peak_sampled": round(max(self.peak_mb, end), 1)}
