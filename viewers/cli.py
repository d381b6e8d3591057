"""`geoweather view SCENE_OR_RUN`: the interactive viewer, or an off-screen PNG with --screenshot.

    geoweather view synthetic:street --fog-visibility-m 60
    geoweather view renders/demo                      a finished run: its scene, weather, cameras
    geoweather view synthetic:street --fog --camera-index 12 --screenshot fog.png

Registered as the `view` entry point of the "geoweather.commands" group in pyproject.toml. This module is imported
whenever the `geoweather` parser is built, so it imports neither pyvista nor VTK: the viewer
(viewers.app) is imported inside the command.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoweather.cli import add_weather_flags, weathers_from
from geoweather.config import ConfigError, config_from_mapping

RUN_FILES = ("manifest.json", "progress.json")
"""A `geoweather simulate` run folder: the finished manifest, or an unfinished run's progress."""
DEFAULT_PATH_FRAMES = 30
DEFAULT_RESOLUTION = (640, 360)
VIEW_HEIGHT_PX = 360
EGL_WINDOW = "vtkEGLRenderWindow"


@dataclass(frozen=True)
class ViewSource:
    """What to view: a scene, the weather configs on it, a camera path and its timing."""

    scene: Any
    weather: list
    cameras: list
    seed: int = 0
    fps: float = 24.0
    t0: float = 0.0


def load_view_source(source: str, *, n_frames: int = DEFAULT_PATH_FRAMES,
                     resolution: tuple[int, int] = DEFAULT_RESOLUTION) -> ViewSource:
    """A scene (synthetic name, mesh, reconstruction run) with its default path of n_frames at
    `resolution`, or a simulate run folder with the scene, weather and cameras it rendered."""
    from geoweather.scene.sources import load_scene

    path = Path(source)
    run_file = next((path / f for f in RUN_FILES if (path / f).is_file()), None) if path.is_dir() else None
    if run_file is None:
        scene = load_scene(source)
        return ViewSource(scene, [], scene.default_cameras(n_frames, width=resolution[0], height=resolution[1]))
    return _run_source(run_file)


def _run_source(run_file: Path) -> ViewSource:
    from geoweather.cameras import Camera
    from geoweather.scene.sources import load_scene
    from geoweather.weather import WEATHERS

    try:
        config = json.loads(run_file.read_text())["config"]
        scene = load_scene(config["scene"])
        weather = []
        for w in config.get("weather", []):
            w = dict(w)
            name = w.pop("type")
            if name not in WEATHERS:
                raise ConfigError(f"{run_file}: weather {name!r} is not available here (known: {', '.join(WEATHERS)})")
            cls = WEATHERS[name]
            init = {f.name for f in dataclasses.fields(cls) if f.init}
            weather.append(config_from_mapping(cls, {k: v for k, v in w.items() if k in init}, where=f"{run_file}: {name}"))
        cameras = [Camera(**c) for c in config["cameras"]]
        return ViewSource(scene, weather, cameras, seed=int(config.get("seed", 0)), fps=float(config.get("fps", 24.0)),
                          t0=float(config.get("t0", 0.0)))
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{run_file}: not a readable geoweather run config ({type(e).__name__}: {e})") from None


def merged_weather(base: list, flags: list) -> list:
    """The run's weather with the flags' configs replacing those of the same name, others added."""
    by_name = {w.name: w for w in base}
    for w in flags:
        by_name[w.name] = w
    return list(by_name.values())


def _size(s: str, flag: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise ConfigError(f"{flag}: expected WIDTHxHEIGHT, got {s!r}") from None
    if w <= 0 or h <= 0:
        raise ConfigError(f"{flag}: must be positive, got {s!r}")
    if max(w, h) > MAX_WINDOW_SIDE:  # 100000x100000 aborted VTK with std::bad_alloc
        raise ConfigError(f"{flag}: at most {MAX_WINDOW_SIDE} pixels a side (the GPU's largest render target), got {s!r}")
    return w, h


MAX_WINDOW_SIDE = 16384


def _has_display() -> bool:
    return sys.platform in ("win32", "darwin") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def cmd_view(args: argparse.Namespace) -> int:
    screenshot = Path(args.screenshot) if args.screenshot else None
    if screenshot is not None and screenshot.suffix.lower() != ".png":
        raise ConfigError(f"--screenshot: {screenshot}: the screenshot is a PNG; name it .png")
    if screenshot is not None and screenshot.exists() and not args.overwrite:
        raise ConfigError(f"{screenshot}: exists (use --overwrite to replace it)")
    if screenshot is None:
        if not _has_display():
            raise ConfigError("view: no display for an interactive window (write a PNG with --screenshot PATH)")
        if os.environ.get("VTK_DEFAULT_OPENGL_WINDOW") == EGL_WINDOW:
            # `geoweather` defaults to EGL for off-screen work; an on-screen window needs the
            # platform's own (X / Wayland) render window, chosen when VTK makes its first one.
            del os.environ["VTK_DEFAULT_OPENGL_WINDOW"]
    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames: must be >= 1, got {args.frames}")
    if args.time is not None and not math.isfinite(args.time):
        raise ConfigError(f"--time: must be a finite number of seconds, got {args.time}")
    resolution = _size(args.resolution, "--resolution") if args.resolution else DEFAULT_RESOLUTION
    src = load_view_source(args.source, n_frames=args.frames or DEFAULT_PATH_FRAMES, resolution=resolution)
    weather = merged_weather(src.weather, weathers_from(args, {}))
    seed = src.seed if args.seed is None else int(args.seed)
    cams = src.cameras
    if args.camera_index is not None and not 0 <= args.camera_index < len(cams):
        raise ConfigError(f"--camera-index: {args.camera_index} outside the path's 0..{len(cams) - 1}")

    from geoweather.api import prepare

    tracer, _ = prepare(src.scene, weather, cams, seed=seed)
    from .app import ViewOptions, Viewer  # pyvista and VTK load here, for this command only

    frame_panel = not args.no_frame
    if args.window_size:
        window = _size(args.window_size, "--window-size")
    else:
        aspect = cams[0].width / cams[0].height if cams else 16 / 9
        vw = round(VIEW_HEIGHT_PX * aspect)
        window = (2 * vw if frame_panel else vw, VIEW_HEIGHT_PX)
    options = ViewOptions(window_size=window, frame_panel=frame_panel, render_height_px=args.render_height,
                          off_screen=screenshot is not None, show_path=not args.hide_path, scene_colors=args.scene_colors,
                          fps=src.fps, t0=src.t0)
    viewer = Viewer(src.scene, tracer.layers, cameras=cams, seed=seed, tracer=tracer, options=options)
    try:
        if args.camera_index is not None:
            viewer.view_path_camera(args.camera_index)
        if args.time is not None:
            viewer.set_time(args.time)
        if screenshot is None:
            viewer.show()
            return 0
        if frame_panel:
            viewer.render_current_view()
        viewer.save_screenshot(screenshot, overwrite=args.overwrite)
    finally:
        viewer.close()
    print(f"wrote {screenshot}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("view", help="inspect a scene and its weather in 3D (pyvista); --screenshot writes a PNG")
    p.add_argument("source", metavar="SCENE_OR_RUN",
                   help="synthetic:street, a mesh file, a reconstruction run, or a simulate run folder")
    p.add_argument("--screenshot", metavar="PATH", help="render off-screen to this PNG instead of opening a window")
    p.add_argument("--overwrite", action="store_true", help="replace an existing screenshot")
    p.add_argument("--camera-index", type=int, metavar="I",
                   help="look through camera I of the path, at its time t0 + I / fps (as simulate renders it)")
    p.add_argument("--time", type=float, metavar="T", help="scene time in seconds [default: the camera's, or t0]")
    p.add_argument("--frames", type=int, help=f"cameras on the scene's default path [default: {DEFAULT_PATH_FRAMES}; a run: its own]")
    p.add_argument("--resolution", help=f"WIDTHxHEIGHT of the path cameras [default: {DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}]")
    p.add_argument("--seed", type=int, help="seed of every random choice [default: 0, or the run's]")
    p.add_argument("--window-size", help="WIDTHxHEIGHT of the whole window [default: the path's aspect, 360 high]")
    p.add_argument("--render-height", type=int, default=180, help="height in pixels of the frame geoweather renders")
    p.add_argument("--no-frame", action="store_true", help="no panel with geoweather's own frame of the view")
    p.add_argument("--hide-path", action="store_true", help="do not draw the camera path's frustums")
    p.add_argument("--scene-colors", choices=("albedo", "sunlit"), default="albedo",
                   help="albedo: face colours lit by VTK; sunlit: the scene's own sun, sky and shadows per face")
    add_weather_flags(p)
    p.set_defaults(func=cmd_view)
