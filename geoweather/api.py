"""`simulate()`: orchestration only — prepare each weather once, render frames, write the run.

Writing a synthetic dataset (`geoweather gen`) lives in `gen.py`; file formats in `io/`."""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .cameras import Camera
from .config import ConfigError
from .render.compositor import render_frame
from .render.frame import Frame
from .render.prepare import describe_layers
from .render.prepare import prepare  # noqa: F401 - gw.api.prepare, as callers have always found it
from .run_config import MAX_FRAMES, RunConfig
from .scene import Scene
from .scene.sources import load_scene
from .weather.base import WEATHERS, WeatherConfig

DEFAULT_RESOLUTION = (640, 360)
"""Frame size of a run along the scene's own path (given cameras keep theirs)."""


def weather_to_dict(w: WeatherConfig) -> dict[str, Any]:
    return {"type": w.name, **dataclasses.asdict(w)}


def run_identity(config: dict[str, Any]) -> dict[str, Any]:
    """The part of a run's config that names the run (`RunFolder(identity=...)`): its weathers'
    fields at their defaults left out, so an unfinished run resumes after a release that gave a
    weather config a new field (with the old behaviour as its default)."""
    weathers = config.get("weather")
    if not isinstance(weathers, list):
        return config
    return {**config, "weather": [_without_defaults(w) for w in weathers]}


def _without_defaults(w: Any) -> Any:
    cls = WEATHERS.get(w.get("type")) if isinstance(w, dict) else None
    if cls is None:
        return w
    defaults = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return {k: v for k, v in w.items() if k not in defaults or _as_json(v) != _as_json(defaults[k])}


def _as_json(v: Any) -> Any:
    """A config value as its JSON record reads back (tuples as lists, dataclasses as dicts)."""
    from .io.outputs import strict_json

    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        v = dataclasses.asdict(v)
    return json.loads(json.dumps(strict_json(v), default=str))


def check_resolution(resolution, *, supersample: int = 1) -> tuple[int, int]:
    """(width, height) checked as a run's resolution is (types, >= 1, the frame fits in memory)."""
    return RunConfig(resolution=resolution, supersample=supersample).resolution


def simulate(
    scene: Scene | str | RunConfig,
    weather: Sequence[WeatherConfig] = (),
    cameras: Sequence[Camera] | None = None,
    *,
    resolution: tuple[int, int] | None = None,
    n_frames: int = 30,
    fps: float = 24.0,
    t0: float = 0.0,
    seed: int = 0,
    supersample: int = 1,
    out: str | Path | None = None,
    overwrite: bool = False,
    resume: bool = False,
    video: bool = True,
    progress: bool = True,
    keep_frames: bool = True,
    camera_velocity=None,
    export_splat: str | Path | None = None,
    workers: int | str | None = None,
    ray: str | None = None,
    ray_output: str = "auto",
    pool=None,
    loaded_scene: Scene | None = None,
) -> list[Frame]:
    """Render `scene` under `weather` along `cameras` (default: the scene's path, n_frames).

    Frame i is at time t0 + i / fps (or at its camera's own `time_s`, which a path's cameras
    carry) and is a pure function of (scene, weather, camera, t, seed). The camera's velocity
    (motion blur of rain and snow) is its path's derivative where the camera came from a path;
    for a list without it, from the cameras' timestamps; `camera_velocity` (3,) m/s, or one per
    camera, overrides both (`camera_motion`).
    `resolution` (width, height): every frame's size (cameras of another size are resized to it).
    None: the first given camera's own size, or 640 x 360 for the scene's path.
    With `out`, the run folder gets frames, depth, labels, masks, video.mp4 and manifest.json.
    With `export_splat` (a splat scene), the weathered scene is also written there as a 3DGS .ply.
    `workers` N or "auto" renders on N local processes (`distribute/`); `ray` on Ray ("local",
    "auto" or a cluster address), its frames written by the workers or sent back (`ray_output`);
    either way the frames are those of the serial run, bit for bit. `pool`: an engine started by
    `distribute.start_backend`, reused across runs (a sweep) and left open; `loaded_scene`: the
    Scene that `simulate(run)`'s run.scene names, loaded already (a sweep's cells share it).
    Returns the rendered frames (those skipped on resume are not returned; none with keep_frames=False).
    """
    t_start = time.perf_counter()
    if cameras is not None:
        cameras = list(cameras)  # a generator would be used up by the check, then seen as no cameras
    if isinstance(scene, RunConfig):  # simulate(run): the run describes itself
        rc = scene
        scene, weather = loaded_scene or rc.scene, list(weather) or list(rc.weather)
    else:
        if isinstance(weather, WeatherConfig):
            weather = [weather]
        if weather is None or isinstance(weather, (str, bytes)) or not hasattr(weather, "__iter__"):
            raise ConfigError(f"weather: expected a list of weather configs such as [gw.Fog(...)], got {weather!r}")
        weather = list(weather)
        if resolution is None:  # the given cameras' own size: a list of 216 x 384 views is not stretched to 640 x 360
            c0 = cameras[0] if cameras else None
            resolution = (c0.width, c0.height) if isinstance(c0, Camera) else DEFAULT_RESOLUTION
        # The one typed check of every run setting ("frames: expected an integer, got 2.5").
        rc = RunConfig(scene=scene.name if isinstance(scene, Scene) else scene, weather=tuple(weather),
                       resolution=resolution, frames=n_frames, fps=fps, t0=t0, seed=seed, supersample=supersample,
                       out=out, overwrite=overwrite, resume=resume, video=video, progress=progress,
                       keep_frames=keep_frames, export_splat=None if export_splat is None else str(export_splat),
                       workers=workers, ray=ray, ray_output=ray_output)
    if cameras is not None:
        check_rigid_cameras(cameras)
    if rc.out is not None:
        from .io.outputs import check_output_location

        check_output_location(rc.out, need_bytes=0 if rc.resume else rc.output_bytes())
    check_export_targets(rc, weather)
    own_pool = pool is None
    if own_pool:
        from .distribute import start_backend

        # Started before the scene loads: the workers' start-up (imports) overlaps the load.
        pool = start_backend(rc.workers, ray=rc.ray, ray_output=rc.ray_output)
    try:
        return _simulate(scene, weather, cameras, rc, pool, camera_velocity=camera_velocity, t_start=t_start)
    finally:
        if own_pool and pool is not None:
            pool.close()


def check_rigid_cameras(cameras) -> None:
    """Cameras given in Python are held to what a dataset's poses are (io.transforms.RIGID_TOL):
    a rotation scaled by 2, sheared or mirrored rendered as if it were fine."""
    from .io.transforms import RIGID_TOL

    for i, cam in enumerate(cameras):
        c2w = getattr(cam, "c2w", None)
        if c2w is None:
            raise ConfigError(f"cameras[{i}]: expected a gw.Camera, got {type(cam).__name__}")
        r = np.asarray(c2w, np.float64)[:3, :3]
        err = float(np.abs(r.T @ r - np.eye(3)).max()) if np.isfinite(r).all() else np.inf
        if not err <= RIGID_TOL or np.linalg.det(r) <= 0:
            raise ConfigError(f"cameras[{i}]: the rotation is not rigid (max |R^T R - I| = {err:.3g}, det {np.linalg.det(r):.3g}; "
                              f"tolerance {RIGID_TOL:g}, det > 0)")


RUN_OPTIONS = ("background", "background_samples", "background_depth_level", "shell_mesh")
"""`load_scene`'s options of a reconstruction run (`sources.run_options`), as RunConfig fields."""


def scene_options(rc: RunConfig) -> dict:
    """`load_scene`'s keywords from a run config: only those away from their defaults (a source
    that takes no run options is not handed any)."""
    opts: dict = {}
    if rc.up != "auto":
        opts["up"] = rc.up
    if rc.metres_per_unit:
        opts["metres_per_unit"] = rc.metres_per_unit
    for name in RUN_OPTIONS:  # None: not given; shell_mesh is a flag, given where True
        value = getattr(rc, name)
        if value is not None and value is not False:
            opts[name] = value
    return opts


def appearance_record(scene: Scene) -> dict:
    """{"appearance": what the scene's appearance uses, defaults resolved (a field run's
    background, its depth level, ...)}, or {} for an appearance that has nothing to say (mesh
    scenes): in a run's config, where it is part of the run's identity, and in its manifest."""
    describe = getattr(scene.appearance, "describe", None)
    return {} if describe is None else {"appearance": describe()}


def export_targets(rc: RunConfig, weather: Sequence[WeatherConfig]) -> list[tuple[str, str]]:
    """(field, path) of every file a run writes outside its run folder: `export_splat` and each
    weather's `*export*` path (snow's `export_mesh`)."""
    out = [("export_splat", rc.export_splat)] if rc.export_splat else []
    for w in weather:
        for f in dataclasses.fields(w):
            v = getattr(w, f.name)
            if "export" in f.name and isinstance(v, str):
                out.append((f"{w.name}.{f.name}", v))
    return out


def check_export_targets(rc: RunConfig, weather: Sequence[WeatherConfig]) -> None:
    """A file outside the run folder is replaced only with overwrite (or resume, the same run
    again): `--snow-export-mesh photos/m.ply` replaced the user's m.ply."""
    if rc.overwrite or rc.resume:
        return
    for where, path in export_targets(rc, weather):
        if Path(path).exists():
            raise ConfigError(f"{where}: {path} exists (use --overwrite to replace it, or give another path)")


def _simulate(scene, weather, cameras, rc: RunConfig, pool, *, camera_velocity, t_start: float) -> list[Frame]:
    (width, height), fps, t0, seed, supersample = rc.resolution, rc.fps, rc.t0, rc.seed, rc.supersample
    out, overwrite, resume = rc.out, rc.overwrite, rc.resume
    t_load = time.perf_counter()
    opts = scene_options(rc)
    if not isinstance(scene, Scene):
        scene = load_scene(scene, **opts)
    load_s = time.perf_counter() - t_load
    cameras_from_path = cameras is None
    if cameras is None:
        cameras = camera_path(scene, rc)
    cameras = list(cameras)
    if not cameras:
        raise ConfigError("cameras: empty camera list")
    for i, c in enumerate(cameras):
        if not isinstance(c, Camera):
            raise ConfigError(f"cameras[{i}]: expected a gw.Camera, got {type(c).__name__}")
    if len(cameras) > MAX_FRAMES:
        raise ConfigError(f"cameras: {len(cameras)} cameras, over the limit of {MAX_FRAMES} frames per run")
    cameras = [c if (c.width, c.height) == (width, height) else c.resized(width, height) for c in cameras]
    motion = camera_motion(cameras, fps=fps, t0=t0, camera_velocity=camera_velocity)
    if motion.warning:
        print(f"geoweather: warning: {motion.warning}", file=sys.stderr)

    config = {
        "scene": scene.name,
        **({"scene_options": {k: opts[k] for k in RUN_OPTIONS if k in opts}} if set(opts) & set(RUN_OPTIONS) else {}),
        # what the scene's appearance uses, defaults resolved (a field run's background, its depth
        # level, ...): part of the run's identity, so a run resumes only with the same, however the
        # scene was given (a Scene object carries no scene_options); mesh scenes have none
        **appearance_record(scene),
        "weather": [weather_to_dict(w) for w in weather],
        "resolution": [width, height],
        "n_frames": len(cameras),
        "fps": fps,
        "t0": t0,
        "seed": int(seed),
        "supersample": int(supersample),
        "cameras": [c.to_dict() for c in cameras],
        "camera_velocity": None if camera_velocity is None else np.asarray(camera_velocity, float).tolist(),
    }
    run = None
    if out is not None:
        from .io.outputs import RunFolder

        run = RunFolder(out, config, overwrite=overwrite, resume=resume, identity=run_identity)
        if run.complete:
            run.close()
            print(f"{out}: the run is complete; nothing to resume", file=sys.stderr)
            return []
    try:
        render = _render if pool is None else functools.partial(_render_distributed, pool=pool)
        return render(scene, weather, cameras, config, run, motion, rc, cameras_from_path=cameras_from_path,
                      t_start=t_start, t_load=t_load, load_s=load_s)
    finally:
        if run is not None:
            run.close()


def _render(scene, weather, cameras, config, run, motion, rc: RunConfig, *, cameras_from_path: bool,
            t_start: float, t_load: float, load_s: float) -> list[Frame]:
    from .distribute.job import MemoryTrace

    seed, supersample = rc.seed, rc.supersample
    resume, progress, keep_frames = rc.resume, rc.progress, rc.keep_frames

    scene.caster  # build the BVH now, so its time is reported on its own  # noqa: B018
    bvh_s = time.perf_counter() - t_load - load_s
    tracer, prep_timings = prepare(scene, weather, cameras, seed=int(seed))
    exported = None
    if rc.export_splat is not None:  # the weathered scene as a 3DGS .ply, before the frames
        from .render.export_splat import export_weathered_splat

        te = time.perf_counter()
        exported = export_weathered_splat(tracer, rc.export_splat, seed=int(seed))
        prep_timings["export_splat"] = time.perf_counter() - te

    frames: list[Frame] = []
    stage_times: dict[str, list[float]] = {}
    write_s = 0.0
    memory = MemoryTrace()
    it = range(len(cameras))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="render", unit="frame", leave=False)
    # Frames are written by one background thread (PNG encoding and file I/O release the GIL),
    # overlapping the next frame's render; at most two frames wait, so memory stays bounded.
    from concurrent.futures import ThreadPoolExecutor

    pending: list = []
    done, done_at = 0, []
    t_render = time.perf_counter()
    with ThreadPoolExecutor(max_workers=1) as pool:
        for i in it:
            if run is not None and resume and run.has_frame(i):
                continue
            frame = render_frame(tracer, cameras[i], t=motion.times[i], seed=int(seed), supersample=int(supersample),
                                 frame_index=i, camera_velocity=motion.velocities[i])
            _add_stage_times(stage_times, frame.timings)
            if run is not None:
                pending.append(pool.submit(_timed_write, run, i, frame))
                while len(pending) > 2:
                    write_s += pending.pop(0).result()
            if keep_frames:
                frames.append(frame)
            done += 1
            done_at.append(time.perf_counter())
            memory.note(done)
        for fut in pending:  # surface any write error here, before the manifest is written
            write_s += fut.result()
    render_s = time.perf_counter() - t_render

    if run is not None:
        _finish_run(run, scene, cameras, config, motion, rc, cameras_from_path=cameras_from_path, t_start=t_start,
                    timings={"load_scene_s": load_s, "build_bvh_s": bvh_s,
                             **{f"{k}_s": v for k, v in prep_timings.items()},
                             "per_frame_median_s": {k: float(np.median(v)) for k, v in stage_times.items()},
                             "render_s": render_s, "steady_fps": steady_fps(done_at), "write_frames_s": write_s},
                    caster_backend=scene.caster.backend,
                    weather_described=describe_layers(tracer.layers),
                    distribution={"engine": "serial", "frames_rendered": done},
                    memory={"driver_rss_mb": memory.as_dict()},
                    exported=exported)
    return frames


STEADY_SPAN = (0.1, 0.9)
"""The share of a run's frames whose completion times give its steady rate (start-up and the
last stragglers excluded)."""


def steady_fps(done_at: Sequence[float]) -> float | None:
    """Frames per second between the 10 % and 90 % completion marks of a run (perf_counter
    times at which each frame finished, in order); None under 10 frames."""
    n = len(done_at)
    if n < 10:
        return None
    a, b = int(STEADY_SPAN[0] * (n - 1)), int(STEADY_SPAN[1] * (n - 1))
    span = done_at[b] - done_at[a]
    return (b - a) / span if span > 0 else None


def _add_stage_times(stage_times: dict[str, list[float]], timings: dict[str, float]) -> None:
    for k, v in timings.items():
        stage_times.setdefault(k, []).append(v)
    stage_times.setdefault("frame", []).append(sum(timings.values()))


def _finish_run(run, scene, cameras, config, motion, rc: RunConfig, *, cameras_from_path: bool, t_start: float,
                timings: dict, caster_backend: str, weather_described: dict, distribution: dict, memory: dict,
                exported: dict | None = None) -> None:
    """The end of a run: the video from the frames on disk, then the manifest, last."""
    tv = time.perf_counter()
    if rc.video:
        run.write_video(len(cameras), rc.fps)
    video_s = time.perf_counter() - tv
    manifest = {
        "config": config,
        "seed": int(rc.seed),
        "versions": package_versions(),
        "timings": {**timings, "video_s": video_s, "total_s": time.perf_counter() - t_start},
        "scene_frame": {**scene.frame.to_dict(),
                        "cameras_source_frame": [scene.frame.c2w_to_source(c.c2w).tolist() for c in cameras]},
        "rendered": {
            "frames": len(cameras),
            "camera_motion": motion.describe(scene.path() if cameras_from_path else None),
            "scene_faces": scene.n_faces,
            **appearance_record(scene),
            "caster_backend": caster_backend,
            "weather": weather_described,
            "outputs": ["frames", "depth", "labels", "masks"] + (["video.mp4"] if rc.video else []),
            "distribution": distribution,
            "memory": memory,
            **({"export_splat": exported} if exported is not None else {}),
        },
    }
    run.finish(manifest)


def _render_distributed(scene, weather, cameras, config, run, motion, rc: RunConfig, *, cameras_from_path: bool,
                        t_start: float, t_load: float, load_s: float, pool) -> list[Frame]:
    """The frames of `_render`, rendered by `pool`'s workers (`distribute/`): the driver ships
    the job, hands out the frame indices not yet on disk, writes what workers send back, and
    writes the video and manifest last, as the serial run does."""
    from .distribute import PREPARE_ON, FrameJob, dumps_job
    from .distribute.job import MemoryTrace

    prepare_on = getattr(pool, "prepare_on", None) or PREPARE_ON
    prep_timings: dict[str, float] = {}
    bvh_s = 0.0
    layers = None
    describe = None
    exported = None
    if rc.export_splat is not None and prepare_on != "driver":
        raise ConfigError("export_splat: needs the weather prepared on the driver; the workers prepare their own "
                          f"here (prepare_on={prepare_on!r})")
    if prepare_on == "driver":
        scene.caster  # noqa: B018 - the preparation's ray queries need it
        bvh_s = time.perf_counter() - t_load - load_s
        tracer, prep_timings = prepare(scene, weather, cameras, seed=int(rc.seed))
        layers = tracer.layers
        describe = describe_layers(layers)
        if rc.export_splat is not None:  # as the serial run: the weathered scene, before the frames
            from .render.export_splat import export_weathered_splat

            te = time.perf_counter()
            exported = export_weathered_splat(tracer, rc.export_splat, seed=int(rc.seed))
            prep_timings["export_splat"] = time.perf_counter() - te
        del tracer  # the driver keeps no second copy of the weather while the workers render
    t_ship = time.perf_counter()
    job = FrameJob(scene=scene, weather=tuple(weather), cameras=list(cameras), times=list(motion.times),
                   velocities=list(motion.velocities), seed=int(rc.seed), supersample=int(rc.supersample), layers=layers,
                   # absolute: workers do not share the driver's working folder (local ones run in the
                   # package's, a Ray worker in its session's), and a relative `out` went there
                   out=str(Path(run.path).resolve()) if run is not None else None, fingerprint=run.fp if run is not None else None,
                   return_frames=rc.keep_frames)
    job_bytes = dumps_job(job)
    job_size = len(job_bytes)
    del job, layers
    pickle_s = time.perf_counter() - t_ship
    todo = [i for i in range(len(cameras)) if not (run is not None and rc.resume and run.has_frame(i))]

    frames: dict[int, Frame] = {}
    stage_times: dict[str, list[float]] = {}
    write_s = 0.0
    memory = MemoryTrace()
    worker_memory: dict[int, MemoryTrace] = {}
    worker_frames: dict[int, int] = {}
    bar = None
    if rc.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"render ({pool.size} workers)", unit="frame", leave=False)
    setups: list = []

    def on_result(res) -> None:
        nonlocal write_s
        if res.files is not None:  # frames sent back: the driver writes them
            from .io.outputs import write_frame_files

            tw = time.perf_counter()
            write_frame_files(run.path, res.files)
            write_s += time.perf_counter() - tw
        write_s += res.write_s
        _add_stage_times(stage_times, res.timings)
        if res.frame is not None and rc.keep_frames:
            frames[res.index] = res.frame
        memory.note(len(stage_times.get("frame", ())))
        n = worker_frames[res.pid] = worker_frames.get(res.pid, 0) + 1
        worker_memory.setdefault(res.pid, MemoryTrace()).note(n, res.rss_bytes)
        done_at.append(time.perf_counter())
        if bar is not None:
            bar.update(1)

    done_at: list[float] = []
    try:
        ran = pool.run(job_bytes, todo, on_result, on_setup=setups.append)
    finally:
        if bar is not None:
            bar.close()
    del job_bytes
    if run is not None:
        if describe is None:
            describe = setups[0].describe if setups else {}
        start = [w.get("start_s") for w in ran.workers if w.get("start_s") is not None]
        setup = [w.get("setup_s") for w in ran.workers if w.get("setup_s") is not None]
        distribution = {**pool.describe(), "prepare_on": prepare_on, "frames_rendered": ran.frames,
                        "job_mb": round(job_size / 2**20, 2), "workers": ran.workers}
        _finish_run(run, scene, cameras, config, motion, rc, cameras_from_path=cameras_from_path, t_start=t_start,
                    timings={"load_scene_s": load_s, "build_bvh_s": bvh_s,
                             **{f"{k}_s": v for k, v in prep_timings.items()},
                             "pickle_job_s": pickle_s,
                             "worker_start_s_max": max(start, default=None),
                             "worker_setup_s_max": max(setup, default=None),
                             "per_frame_median_s": {k: float(np.median(v)) for k, v in stage_times.items()},
                             "render_s": ran.render_s, "steady_fps": steady_fps(done_at), "write_frames_s": write_s},
                    caster_backend=setups[0].caster_backend if setups else "",
                    weather_described=describe, distribution=distribution,
                    memory={"driver_rss_mb": memory.as_dict(),
                            "worker_rss_mb": {str(pid): t.as_dict() for pid, t in worker_memory.items()}},
                    exported=exported)
    return [frames[i] for i in sorted(frames)]


def run_simulation(run: RunConfig) -> list[Frame]:
    """The run `run` describes, its scene and camera spec included (what the CLI runs)."""
    return simulate(run)


def camera_path(scene: Scene, run: RunConfig) -> list[Camera]:
    """The cameras `run.cameras` names: the scene's own path, an orbit, or a transforms.json
    (its first `run.frames` views), at the run's resolution."""
    w, h = run.resolution
    spec = run.cameras
    if spec == "default":
        return list(scene.default_cameras(run.frames, width=w, height=h, fps=run.fps, t0=run.t0))
    if spec == "orbit":
        from .scene.scene import orbit_cameras

        return list(orbit_cameras(scene.bounds, run.frames, width=w, height=h, up=scene.up, fps=run.fps, t0=run.t0))
    from .io.transforms import read_transforms
    from .scene.scene import camera_to_scene

    cams, _, _ = read_transforms(spec, size=(w, h))  # an angle-only file (the NeRF layout) at the run's size
    return [camera_to_scene(c, scene.frame) for c in cams[: run.frames]]


MAX_PLAUSIBLE_SPEED_M_S = 70.0
"""Consecutive cameras whose timestamps imply more than this (252 km/h) are almost surely
picked from a path without its time (a sparse list at the video's fps): simulate warns."""


@dataclass(frozen=True)
class CameraMotion:
    """When each frame is and how its camera moves. times (N,) seconds; velocities (N,) of
    (3,) m/s; sources (N,) where each velocity came from: "override", "path" (the derivative of
    the path the camera was sampled from) or "timestamps" (differences of the list's camera
    centres over their times; zero for a single camera); warning: one line, or None."""

    times: list[float]
    velocities: list[tuple[float, float, float]]
    sources: list[str]
    warning: str | None = None

    def describe(self, path=None) -> dict:
        """What the manifest records: the sources, the speeds, the path it came from."""
        speeds = [math.sqrt(sum(x * x for x in v)) for v in self.velocities]
        return {"velocity_source": sorted(set(self.sources)), "max_speed_m_s": max(speeds, default=0.0),
                "mean_speed_m_s": float(np.mean(speeds)) if speeds else 0.0,
                "t_first_s": self.times[0] if self.times else None, "t_last_s": self.times[-1] if self.times else None,
                "path": path.to_dict() if hasattr(path, "to_dict") else None, "warning": self.warning}


def camera_motion(cameras: Sequence[Camera], *, fps: float = 24.0, t0: float = 0.0, camera_velocity=None) -> CameraMotion:
    """Each camera's time and velocity: `time_s` where the camera carries it, else t0 + i / fps;
    velocity `camera_velocity` when given ((3,) for all, or (N, 3)), else the camera's own
    `velocity_m_s` (its path's derivative), else central differences of the camera centres over
    their times (one-sided at the ends, zero for a single camera)."""
    n = len(cameras)
    times = [float(c.time_s) if c.time_s is not None else float(t0 + i / fps) for i, c in enumerate(cameras)]
    if camera_velocity is not None:
        v = np.asarray(camera_velocity, dtype=np.float64)
        if v.shape == (3,):
            v = np.broadcast_to(v, (n, 3))
        if v.shape != (n, 3) or not np.isfinite(v).all():
            raise ConfigError(f"camera_velocity: expected 3 finite numbers (m/s) or one triple per camera ({n}), "
                              f"got shape {v.shape}")
        return CameraMotion(times, [tuple(float(x) for x in row) for row in v], ["override"] * n)
    diff = _timestamp_velocities(cameras, times)
    vel, src = [], []
    for i, c in enumerate(cameras):
        if c.velocity_m_s is not None:
            vel.append(tuple(c.velocity_m_s))
            src.append("path")
        else:
            vel.append(diff[i])
            src.append("timestamps")
    warning = None
    if n >= 2 and "timestamps" in src:
        c = np.array([cam.origin for cam in cameras])
        dt = np.diff(np.asarray(times))
        step = np.linalg.norm(np.diff(c, axis=0), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            implied = np.where(dt > 0, step / np.where(dt > 0, dt, 1.0), np.where(step > 0, np.inf, 0.0))
        k = int(np.argmax(implied))
        if implied[k] > MAX_PLAUSIBLE_SPEED_M_S:
            warning = (f"cameras {k} and {k + 1} are {step[k]:.2f} m apart {dt[k]:.4g} s apart: {implied[k]:.0f} m/s "
                       f"of motion blur; give cameras from a path, their time_s, fps, or camera_velocity=")
    return CameraMotion(times, vel, src, warning)


def _timestamp_velocities(cameras: Sequence[Camera], times: list[float]) -> list[tuple[float, float, float]]:
    c = np.array([cam.origin for cam in cameras], dtype=np.float64).reshape(-1, 3)
    if len(c) < 2:
        return [(0.0, 0.0, 0.0)] * len(c)
    t = np.asarray(times, dtype=np.float64)
    if np.any(np.diff(t) <= 0):
        raise ConfigError("cameras: their times must increase along the list (time_s, or t0 + i / fps)")
    v = np.gradient(c, t, axis=0)
    return [tuple(float(x) for x in row) for row in v]


def camera_velocities(cameras: Sequence[Camera], fps: float, *, t0: float = 0.0) -> list[tuple[float, float, float]]:
    """Velocity of each camera centre, m/s (`camera_motion`): its path's derivative where it
    carries one, else central differences over the timestamps at `fps`."""
    return camera_motion(cameras, fps=fps, t0=t0).velocities


def _timed_write(run, i: int, frame: Frame) -> float:
    t0 = time.perf_counter()
    run.write_frame(i, frame)
    return time.perf_counter() - t0


def package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("geoweather", "numpy", "torch", "open3d", "embreex", "trimesh", "opencv-contrib-python-headless", "imageio", "scikit-image", "pyvista"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out
