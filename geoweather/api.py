"""`simulate()`: orchestration only — prepare each weather once, render frames, write the run.

Writing a synthetic dataset (`geoweather gen`) lives in `gen.py`; file formats in `io/`."""
from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .cameras import Camera
from .config import ConfigError
from .render.compositor import render_frame
from .render.frame import Frame
from .render.tracer import Tracer
from .run_config import MAX_FRAMES, RunConfig
from .scene import Scene
from .scene.sources import load_scene
from .weather.base import WeatherConfig


def weather_to_dict(w: WeatherConfig) -> dict[str, Any]:
    return {"type": w.name, **dataclasses.asdict(w)}


def check_resolution(resolution, *, supersample: int = 1) -> tuple[int, int]:
    """(width, height) checked as a run's resolution is (types, >= 1, the frame fits in memory)."""
    return RunConfig(resolution=resolution, supersample=supersample).resolution


def prepare(scene: Scene, weather: Sequence[WeatherConfig], cameras: Sequence[Camera], *, seed: int = 0) -> tuple[Tracer, dict[str, float]]:
    """Prepare every weather once for the scene and camera path -> (tracer, prepare timings)."""
    layers, timings = [], {}
    for w in weather:
        if not isinstance(w, WeatherConfig):
            raise ConfigError(f"weather: expected a weather config such as gw.Fog(...), got {type(w).__name__}")
        t0 = time.perf_counter()
        layers.append(w.prepare(scene, cameras, seed=seed))
        timings[f"prepare:{w.name}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracer = Tracer(scene, layers)
    timings["prepare:tracer"] = time.perf_counter() - t0
    return tracer, timings


_LEGACY_KEYWORDS = {"n_frames": "frames"}
"""simulate's keyword for a RunConfig field of another name."""


def simulate(
    scene: Scene | str | RunConfig | None = None,
    weather: Sequence[WeatherConfig] | WeatherConfig = (),
    cameras: Sequence[Camera] | None = None,
    *,
    run: RunConfig | None = None,
    **settings: Any,
) -> list[Frame]:
    """Render `scene` under `weather` along `cameras` (default: the scene's path of `frames`).

    The run is described by one `RunConfig` (`run=`, or `scene` itself), or by its fields as
    keywords on top of it: resolution=(640, 360), n_frames (or frames)=30, fps=24.0, t0=0.0,
    seed=0, supersample=1, out=None, overwrite=False, resume=False, video=True, progress=True,
    keep_frames=True. Each is checked against its type ("frames: expected an integer, got 2.5").

    Frame i is at time t0 + i / fps and is a pure function of (scene, weather, camera, t, seed).
    With `out`, the run folder gets frames, depth, labels, masks, video.mp4 and manifest.json.
    Returns the rendered frames (those skipped on resume are not returned; none with keep_frames=False).
    """
    if isinstance(scene, RunConfig):
        run, scene = scene, None
    run = run if run is not None else RunConfig()
    if not isinstance(run, RunConfig):
        raise ConfigError(f"run: expected a gw.RunConfig, got {type(run).__name__}")
    changes = {_LEGACY_KEYWORDS.get(k, k): v for k, v in settings.items()}
    names = {f.name for f in dataclasses.fields(RunConfig)}
    for k in changes:
        if k not in names:
            raise TypeError(f"simulate() got an unexpected keyword argument {k!r}")
    if isinstance(weather, WeatherConfig):
        weather = [weather]
    if weather is None or isinstance(weather, (str, bytes)) or not hasattr(weather, "__iter__"):
        raise ConfigError(f"weather: expected a list of weather configs such as [gw.Fog(...)], got {weather!r}")
    weather = list(weather)
    if weather:
        changes["weather"] = tuple(weather)
    if isinstance(scene, (str, Path)):
        changes["scene"] = str(scene)
    run = run.replace(**changes) if changes else run
    return run_simulation(run, scene=scene if isinstance(scene, Scene) else None, cameras=cameras)


def run_simulation(run: RunConfig, *, scene: Scene | None = None, cameras: Sequence[Camera] | None = None) -> list[Frame]:
    """Render the run `run` describes (its scene unless `scene` is given, its camera spec
    unless `cameras` are given)."""
    t_start = time.perf_counter()
    width, height = run.resolution
    fps, t0, seed, supersample = run.fps, run.t0, run.seed, run.supersample
    weather = list(run.weather)
    if run.out is not None:
        from .io.outputs import check_output_location

        check_output_location(run.out, need_bytes=run.output_bytes())
    t_load = time.perf_counter()
    if scene is None:
        scene = load_scene(run.scene)
    load_s = time.perf_counter() - t_load
    if cameras is None:
        cameras = camera_path(scene, run)
    cameras = list(cameras)
    if not cameras:
        raise ConfigError("cameras: empty camera list")
    for i, c in enumerate(cameras):
        if not isinstance(c, Camera):
            raise ConfigError(f"cameras[{i}]: expected a gw.Camera, got {type(c).__name__}")
    if len(cameras) > MAX_FRAMES:
        raise ConfigError(f"cameras: {len(cameras)} cameras, over the limit of {MAX_FRAMES} frames per run")
    cameras = [c if (c.width, c.height) == (width, height) else c.resized(width, height) for c in cameras]

    config = {
        "scene": scene.name,
        "weather": [weather_to_dict(w) for w in weather],
        "resolution": [width, height],
        "n_frames": len(cameras),
        "fps": fps,
        "t0": t0,
        "seed": int(seed),
        "supersample": int(supersample),
        "cameras": [c.to_dict() for c in cameras],
    }
    folder = None
    if run.out is not None:
        from .io.outputs import RunFolder

        folder = RunFolder(run.out, config, overwrite=run.overwrite, resume=run.resume)
    try:
        return _render_run(run, scene, weather, cameras, config, folder, t_start=t_start, load_s=load_s, t_load=t_load)
    finally:
        if folder is not None:
            folder.close()


def _render_run(run: RunConfig, scene: Scene, weather: list, cameras: list, config: dict, folder, *,
                t_start: float, load_s: float, t_load: float) -> list[Frame]:
    fps, t0, seed, supersample = run.fps, run.t0, run.seed, run.supersample
    resume = run.resume

    scene.caster  # build the BVH now, so its time is reported on its own  # noqa: B018
    bvh_s = time.perf_counter() - t_load - load_s
    tracer, prep_timings = prepare(scene, weather, cameras, seed=int(seed))

    velocities = camera_velocities(cameras, fps)
    frames: list[Frame] = []
    stage_times: dict[str, list[float]] = {}
    write_s = 0.0
    it = range(len(cameras))
    if run.progress:
        from tqdm import tqdm

        it = tqdm(it, desc="render", unit="frame", leave=False)
    # Frames are written by one background thread (PNG encoding and file I/O release the GIL),
    # overlapping the next frame's render; at most two frames wait, so memory stays bounded.
    from concurrent.futures import ThreadPoolExecutor

    pending: list = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        for i in it:
            if folder is not None and resume and folder.has_frame(i):
                continue
            frame = render_frame(tracer, cameras[i], t=t0 + i / fps, seed=int(seed), supersample=int(supersample),
                                 frame_index=i, camera_velocity=velocities[i])
            for k, v in frame.timings.items():
                stage_times.setdefault(k, []).append(v)
            stage_times.setdefault("frame", []).append(sum(frame.timings.values()))
            if folder is not None:
                pending.append(pool.submit(_timed_write, folder, i, frame))
                while len(pending) > 2:
                    write_s += pending.pop(0).result()
            if run.keep_frames:
                frames.append(frame)
        for fut in pending:  # surface any write error here, before the manifest is written
            write_s += fut.result()

    if folder is not None:
        tv = time.perf_counter()
        if run.video:
            folder.write_video(len(cameras), fps)
        video_s = time.perf_counter() - tv
        manifest = {
            "config": config,
            "seed": int(seed),
            "versions": package_versions(),
            "timings": {
                "load_scene_s": load_s,
                "build_bvh_s": bvh_s,
                **{f"{k}_s": v for k, v in prep_timings.items()},
                "per_frame_median_s": {k: float(np.median(v)) for k, v in stage_times.items()},
                "write_frames_s": write_s,
                "video_s": video_s,
                "total_s": time.perf_counter() - t_start,
            },
            "rendered": {
                "frames": len(cameras),
                "scene_faces": scene.n_faces,
                "caster_backend": scene.caster.backend,
                "weather": {layer.name: layer.describe() for layer in tracer.layers},
                "outputs": ["frames", "depth", "labels", "masks"] + (["video.mp4"] if run.video else []),
            },
        }
        folder.finish(manifest)
    return frames


def camera_path(scene: Scene, run: RunConfig) -> list[Camera]:
    """The cameras `run.cameras` names: the scene's own path, an orbit, or a transforms.json
    (its first `run.frames` views), at the run's resolution."""
    w, h = run.resolution
    spec = run.cameras
    if spec == "default":
        return list(scene.default_cameras(run.frames, width=w, height=h))
    if spec == "orbit":
        from .scene.scene import orbit_cameras

        return list(orbit_cameras(scene.bounds, run.frames, width=w, height=h, up=scene.up))
    from .io.transforms import read_transforms

    cams, _, _ = read_transforms(spec)
    return list(cams[: run.frames])


def camera_velocities(cameras: Sequence[Camera], fps: float) -> list[tuple[float, float, float]]:
    """Velocity of each camera centre along the path, m/s: central differences at `fps`
    (one-sided at the ends; zero for a single camera)."""
    c = np.array([cam.origin for cam in cameras])
    if len(c) < 2:
        return [(0.0, 0.0, 0.0)] * len(c)
    v = np.gradient(c, axis=0) * fps
    return [tuple(float(x) for x in row) for row in v]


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
