"""One off-screen screenshot of the street per registered weather, for the docs.

    python -m viewers.gallery [--out docs/viewer] [--camera-index 12] [--timings]

Each picture is the viewer's raster preview (left) beside geoweather's own frame of the same
view (right). Every weather in `geoweather.WEATHERS` whose config builds with its defaults gets
one, so a weather that lands later appears here, with whatever its layer's `preview(t)` (or its
adapter in its room's `viewers.previews.ROOM`) shows, without touching this script; a weather may bring
companions into its picture (`COMPANIONS`: snow cover with falling snow). Also writes `index.md`
listing the pictures. With --timings, prints milliseconds per slider update for every control
of every weather.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_OUT = Path("docs/viewer")
SCENE = "synthetic:street"
PATH_FRAMES = 30
CAMERA_INDEX = 12
WINDOW = (1280, 360)
RENDER_HEIGHT_PX = 180
MAX_PNG_BYTES = 300_000
"""Committed pictures stay small."""
COMPANIONS = {"snow": ("snowfall",)}
"""Weathers drawn in another's picture too, with their defaults: snow cover under falling snow."""


def weathers() -> list[tuple[str, tuple | None]]:
    """("clear", None) then (name, default configs) for every registered weather that has a
    default: its own config first, then its COMPANIONS' that build."""
    from geoweather.config import ConfigError
    from geoweather.weather import WEATHERS

    def default(name):
        try:
            return WEATHERS[name]()
        except (ConfigError, TypeError) as e:  # a weather with required fields: no default picture
            print(f"gallery: skipping {name} ({e})", file=sys.stderr)
            return None

    out: list[tuple[str, tuple | None]] = [("clear", None)]
    for name in WEATHERS:
        config = default(name)
        if config is None:
            continue
        extra = [default(c) for c in COMPANIONS.get(name, ()) if c in WEATHERS]
        out.append((name, (config, *[c for c in extra if c is not None])))
    return out


def make_viewer(scene, configs, cameras, *, seed: int = 0, window=WINDOW, off_screen: bool = True):
    """configs: None (no weather), one weather config, or a sequence of them."""
    from geoweather.api import prepare

    from .app import ViewOptions, Viewer

    if configs is None:
        configs = ()
    elif not isinstance(configs, (list, tuple)):
        configs = (configs,)
    tracer, _ = prepare(scene, list(configs), cameras, seed=seed)
    options = ViewOptions(window_size=window, off_screen=off_screen, show_path=False, scene_colors="sunlit",
                          render_height_px=RENDER_HEIGHT_PX)
    return Viewer(scene, tracer.layers, cameras=cameras, seed=seed, tracer=tracer, options=options)


def gallery(out: Path = DEFAULT_OUT, *, scene: str = SCENE, camera_index: int = CAMERA_INDEX,
            path_frames: int = PATH_FRAMES, window: tuple[int, int] = WINDOW, seed: int = 0) -> list[Path]:
    """Write out/<scene>_<weather>.png for each weather and out/index.md -> the PNG paths."""
    import geoweather as gw
    from geoweather.io.atomic import atomic_write_text

    scene_name = scene
    stem = scene_name.removeprefix("synthetic:").partition("?")[0]
    scene = gw.load_scene(scene_name)
    cameras = scene.default_cameras(path_frames, width=window[0] // 2, height=window[1])
    paths, rows = [], []
    for name, config in weathers():
        viewer = make_viewer(scene, config, cameras, seed=seed, window=window)
        try:
            viewer.view_path_camera(camera_index)
            viewer.render_current_view()
            path = Path(out) / f"{stem}_{name}.png"
            viewer.save_screenshot(path, overwrite=True)
            shown = _shown(viewer)
        finally:
            viewer.close()
        size = path.stat().st_size
        palette = ""
        if size > MAX_PNG_BYTES:  # particles and rain streaks are noise to PNG: a 256-colour palette
            size = _write_palette_png(path)
            palette = f"(a 256-colour palette PNG: as 24-bit colour it is over {MAX_PNG_BYTES // 1000} KB)\n\n"
        if size > MAX_PNG_BYTES:
            print(f"gallery: {path} is {size} bytes (> {MAX_PNG_BYTES})", file=sys.stderr)
        paths.append(path)
        flag = "".join(f" --{c.name}" for c in config or ())
        rows.append(f"## {name}\n\n`{_describe(config)}`; the same view: `geoweather view {scene_name}{flag} "
                    f"--camera-index {camera_index} --hide-path --scene-colors sunlit --screenshot PATH`\n\n"
                    f"{shown}{palette}![{name}]({path.name})\n")
        print(f"wrote {path} ({size // 1024} KiB)")
    atomic_write_text(Path(out) / "index.md", (
        f"# {scene_name} under each weather in the viewer\n\n"
        "Left: the viewer's raster preview (faces in their sunlit colours, weather preview items, media "
        "tint); right: geoweather's own frame of the same view, path camera "
        f"{camera_index} of {path_frames}. Made by `python -m viewers.gallery`. The configs below are the "
        "weathers' defaults as they print; a field left None is chosen for the scene when the weather is "
        "prepared (its frame's log line says the value).\n\n"
        "Flood, snow, rain and falling snow are drawn by the adapters in `viewers/previews/` (one module per weather room): "
        "the water as a mesh with the renderer's own wave heights at t (in basin mode only the cells the "
        "flood fill marks wet) above the fitted ground plane (orange, translucent); the snow cover mesh "
        "the renderer traces, in its albedo; drops and flakes as points where the renderer's particle "
        "function puts them at t, in the spawn box of the path camera rendered at t, less those sheltered. "
        "The viewer lights items with its headlight even with sunlit scene colours, so items lying on the "
        "ground (water, snow) seen at a grazing angle read darker than in the frame.\n\n" + "\n".join(rows)))
    return paths


def _shown(viewer) -> str:
    """Markdown lines: each layer's preview items and sliders (name [lo, hi] = value), as the
    viewer holds them."""
    lines = []
    for i, layer in enumerate(viewer.layers):
        items = ", ".join(f"{n} ({a.item.kind}, {len(a.item.vertices):,} vertices)" for n, a in viewer.items_of(i).items())
        ctrls = ", ".join(f"{n} [{c.lo:g}, {c.hi:g}] = {c.value:g}" for n, c in viewer.controls(i).items())
        lines.append(f"- {layer.name}: items {items or 'none'}; sliders {ctrls or 'none'}"
                     f"{'; medium (tints the view)' if getattr(layer, 'medium', None) is not None else ''}\n")
    return "".join(lines) + ("\n" if lines else "")


def _write_palette_png(path: Path) -> int:
    """Re-encode the PNG at `path` with an adaptive 256-colour palette (median cut, no dither),
    atomically -> its new size in bytes. Pillow comes with imageio."""
    import io

    from PIL import Image

    from geoweather.io.atomic import atomic_write_bytes

    with Image.open(path) as im:
        pal = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    buf = io.BytesIO()
    pal.save(buf, "PNG", optimize=True)
    atomic_write_bytes(path, buf.getvalue())
    return len(buf.getvalue())


def _describe(configs) -> str:
    if not configs:
        return "no weather"
    import dataclasses

    def one(config):
        fields = ", ".join(f"{f.name}={getattr(config, f.name)!r}" for f in dataclasses.fields(config) if f.init)
        return f"{type(config).__name__}({fields})"

    return " + ".join(one(c) for c in configs)


def slider_timings(*, repeats: int = 20, seed: int = 0) -> dict[str, dict[str, float]]:
    """Median milliseconds per update of every control (and the time slider) of every weather
    on the street: `update` is the callback alone, `update+draw` adds the off-screen redraw."""
    import geoweather as gw

    scene = gw.load_scene(SCENE)
    cameras = scene.default_cameras(PATH_FRAMES, width=WINDOW[0] // 2, height=WINDOW[1])
    out: dict[str, dict[str, float]] = {}
    for name, config in weathers():
        if config is None:
            continue
        viewer = make_viewer(scene, config, cameras, seed=seed)
        try:
            viewer.view_path_camera(CAMERA_INDEX)
            viewer.screenshot()  # the first draw builds GPU buffers: not an update
            sliders = {"t": (viewer.set_time, 0.0, 10.0)}
            for i in range(len(viewer.layers)):
                for cname, c in viewer.controls(i).items():
                    sliders[f"{viewer.layers[i].name}.{cname}"] = (
                        lambda v, i=i, cname=cname: viewer.set_control(i, cname, v), c.lo, c.hi)
            for sname, (fn, lo, hi) in sliders.items():
                values = np.linspace(lo, hi, repeats)
                bare, drawn = [], []
                for v in values:
                    t0 = time.perf_counter()
                    fn(float(v))
                    t1 = time.perf_counter()
                    viewer.plotter.render()
                    t2 = time.perf_counter()
                    bare.append((t1 - t0) * 1e3)
                    drawn.append((t2 - t0) * 1e3)
                out[f"{name}: {sname}"] = {"update_ms": statistics.median(bare), "update+draw_ms": statistics.median(drawn)}
        finally:
            viewer.close()
    return out


def main(argv=None) -> int:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    p = argparse.ArgumentParser(prog="python -m viewers.gallery", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--camera-index", type=int, default=CAMERA_INDEX)
    p.add_argument("--timings", action="store_true", help="print ms per slider update instead of writing pictures")
    args = p.parse_args(argv)
    if args.timings:
        for k, v in slider_timings().items():
            print(f"{k:32s} update {v['update_ms']:7.2f} ms   update+draw {v['update+draw_ms']:7.2f} ms")
        return 0
    gallery(args.out, camera_index=args.camera_index)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
