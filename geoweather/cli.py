"""The `geoweather` command, built from the same config dataclasses as the Python API.

    geoweather demo                      the synthetic street, a 60-frame drive, fog -> renders/demo
    geoweather simulate [CONFIG.toml] [--scene S] [--fog --fog-visibility-m 80 ...] --out DIR
    geoweather gen OUT                   write a synthetic dataset (nerfstudio layout)
    geoweather bench [--json PATH]       time against error for every approximation

Each registered weather NAME gets `--NAME` (enable with defaults) and `--NAME-FIELD VALUE` for
each of its fields (which also enables it). Bad input: one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys
from pathlib import Path
from typing import Any, Sequence

from .config import ConfigError, config_from_mapping, field_docs, load_toml

# Subcommands beyond demo/simulate/gen register as entry points in the group below
# (pyproject.toml, [project.entry-points."geoweather.commands"]): NAME = "module:add_parser", where
# add_parser(subparsers) -> None adds a parser that sets `func` (args -> exit code). geoweather
# itself names none of them, so a package above it (the viewer) plugs in without a reverse import.
COMMAND_GROUP = "geoweather.commands"

DEMO_OUT = "renders/demo"
RUN_KEYS = ("scene", "cameras", "resolution", "frames", "fps", "t0", "seed", "supersample", "out", "overwrite", "resume", "video",
            "up", "metres_per_unit")


def _weathers() -> dict[str, type]:
    from .weather import WEATHERS

    return WEATHERS


def _flag(name: str, field: str) -> str:
    return f"--{name}-{field.replace('_', '-')}"


def add_weather_flags(p: argparse.ArgumentParser) -> None:
    for name, cls in _weathers().items():
        g = p.add_argument_group(f"weather: {name}", (cls.__doc__ or "").strip().splitlines()[0])
        g.add_argument(f"--{name}", action="store_true", help=f"enable {name} (with defaults for fields not given)")
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            default = f.default if f.default is not dataclasses.MISSING else "(computed)"
            g.add_argument(_flag(name, f.name), dest=f"w__{name}__{f.name}", metavar="V",
                           help=f"{docs.get(f.name, '')} [default: {default}]")


def weathers_from(args: argparse.Namespace, toml_weather: dict[str, dict]) -> list:
    """Weather configs from TOML tables (in file order) and flags (flags win)."""
    reg = _weathers()
    specs: dict[str, dict[str, Any]] = {k: dict(v) for k, v in toml_weather.items()}
    for name in reg:
        if getattr(args, name, False):
            specs.setdefault(name, {})
    for key, val in vars(args).items():
        if key.startswith("w__") and val is not None:
            _, name, field = key.split("__", 2)
            specs.setdefault(name, {})[field] = val
    out = []
    for name, fields in specs.items():
        if name not in reg:
            raise ConfigError(f"weather: unknown weather {name!r} (known: {', '.join(reg)})")
        out.append(config_from_mapping(reg[name], fields, where=name))
    return out


def _parse_resolution(s: str) -> tuple[int, int]:
    try:
        w, h = s.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise ConfigError(f"--resolution: expected WIDTHxHEIGHT, got {s!r}") from None


def add_run_flags(p: argparse.ArgumentParser, *, defaults: dict[str, Any]) -> None:
    p.add_argument("--scene", help=f"synthetic:street, a mesh file, or a run folder [default: {defaults['scene']}]")
    p.add_argument("--cameras", help="camera path: 'default' (the scene's own), 'orbit', or a transforms.json (in the "
                   "scene file's own frame, brought into the scene frame with it) [default: default]")
    p.add_argument("--up", help="the scene file's up direction: auto (estimated), +x/-x/+y/-y/+z/-z, or x,y,z [default: auto]")
    p.add_argument("--metres-per-unit", dest="metres_per_unit", type=float,
                   help="the scene file's unit in metres [default: estimated, and the estimate stated]")
    p.add_argument("--resolution", help=f"WIDTHxHEIGHT [default: {defaults['resolution'][0]}x{defaults['resolution'][1]}]")
    p.add_argument("--frames", type=int, help=f"number of frames along the scene's camera path [default: {defaults['frames']}]")
    p.add_argument("--fps", type=float, help=f"frames per second of scene time and video [default: {defaults['fps']}]")
    p.add_argument("--t0", type=float, help="scene time of the first frame, seconds [default: 0]")
    p.add_argument("--seed", type=int, help="seed of every random choice [default: 0]")
    p.add_argument("--supersample", type=int, help="s x s samples per pixel [default: 1]")
    p.add_argument("--out", help=f"run folder [default: {defaults.get('out')}]")
    p.add_argument("--overwrite", action="store_true", default=None, help="replace an existing run folder")
    p.add_argument("--resume", action="store_true", default=None, help="continue an interrupted run")
    p.add_argument("--no-video", dest="video", action="store_false", default=None, help="skip video.mp4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run_settings(args: argparse.Namespace, toml_run: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    s = dict(defaults)
    for k, v in toml_run.items():
        if k not in RUN_KEYS:
            raise ConfigError(f"config: unknown key {k!r} (known: {', '.join(RUN_KEYS)}, or a weather table)")
        s[k] = v
    for k in RUN_KEYS:
        v = getattr(args, k, None)
        if v is not None:
            s[k] = _parse_resolution(v) if k == "resolution" else v
    return s


def _simulate(settings: dict[str, Any], weather: list, *, quiet: bool) -> int:
    from .api import simulate

    if not settings.get("out"):
        raise ConfigError("out: give a run folder (--out DIR or out = \"...\" in the config file)")
    scene, cameras = _scene_and_cameras(settings)
    simulate(
        scene, weather, cameras,
        resolution=tuple(settings["resolution"]), n_frames=int(settings["frames"]), fps=float(settings["fps"]),
        t0=float(settings.get("t0", 0.0)), seed=int(settings.get("seed", 0)), supersample=int(settings.get("supersample", 1)),
        out=settings["out"], overwrite=bool(settings.get("overwrite")), resume=bool(settings.get("resume")),
        video=bool(settings.get("video", True)), progress=not quiet,
    )
    print(f"wrote {settings['out']}")
    return 0


def _scene_and_cameras(settings: dict[str, Any]):
    """The scene and, unless it is the scene's own path, the cameras the settings name."""
    from .scene.scene import orbit_cameras
    from .scene.sources import load_scene

    scene = load_scene(settings["scene"], up=settings.get("up") or "auto", metres_per_unit=settings.get("metres_per_unit"))
    spec = str(settings.get("cameras") or "default")
    w, h = (int(x) for x in settings["resolution"])
    n = int(settings["frames"])
    if n < 1:
        raise ConfigError(f"frames: must be >= 1, got {n}")
    if spec == "default":
        return scene, None
    if spec == "orbit":
        return scene, orbit_cameras(scene.bounds, n, width=w, height=h, up=scene.up, fps=float(settings["fps"]),
                                    t0=float(settings.get("t0") or 0.0))
    from .io.transforms import read_transforms

    from .scene.scene import camera_to_scene

    cams, _, _ = read_transforms(spec)
    return scene, [camera_to_scene(c, scene.frame) for c in cams[:n]]


DEMO_DEFAULTS = {"scene": "synthetic:street", "resolution": (640, 360), "frames": 60, "fps": 24.0, "out": DEMO_OUT}


def cmd_demo(args: argparse.Namespace) -> int:
    settings = run_settings(args, {}, DEMO_DEFAULTS)
    weather = weathers_from(args, {})
    if not weather:
        from .weather import Fog

        weather = [Fog(visibility_m=80.0)]
    if args.out is None and Path(settings["out"]).exists() and args.overwrite is None and args.resume is None:
        settings["overwrite"] = True  # the demo's own default folder is a scratch area
    return _simulate(settings, weather, quiet=args.quiet)


SIM_DEFAULTS = {"scene": "synthetic:street", "resolution": (640, 360), "frames": 30, "fps": 24.0, "out": None}


def cmd_simulate(args: argparse.Namespace) -> int:
    toml: dict[str, Any] = load_toml(args.config) if args.config else {}
    reg = _weathers()
    toml_weather = {k: v for k, v in toml.items() if isinstance(v, dict)}
    for k in toml_weather:
        if k not in reg:
            raise ConfigError(f"{args.config}: unknown weather table [{k}] (known: {', '.join(reg)})")
    toml_run = {k: v for k, v in toml.items() if not isinstance(v, dict)}
    where = str(args.config) if args.config else "flags"
    try:
        settings = run_settings(args, toml_run, SIM_DEFAULTS)
        weather = weathers_from(args, toml_weather)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    return _simulate(settings, weather, quiet=args.quiet)


def cmd_gen(args: argparse.Namespace) -> int:
    from .gen import write_synthetic_dataset

    w, h = _parse_resolution(args.resolution)
    write_synthetic_dataset(args.out, scene=args.scene, n_views=args.views, width=w, height=h,
                            overwrite=args.overwrite, progress=not args.quiet)
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="geoweather", description="Render a 3D scene under physically grounded weather.")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="render the built-in street in fog (60 frames, video) to renders/demo")
    add_run_flags(d, defaults=DEMO_DEFAULTS)
    add_weather_flags(d)
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="render a scene under weather from flags or a TOML file")
    s.add_argument("config", nargs="?", help="TOML file: run keys at the top, one [weather] table each")
    add_run_flags(s, defaults=SIM_DEFAULTS)
    add_weather_flags(s)
    s.set_defaults(func=cmd_simulate)

    g = sub.add_parser("gen", help="write a synthetic dataset (transforms.json, images, depth, semantics)")
    g.add_argument("out", help="dataset folder")
    g.add_argument("--scene", default="synthetic:street")
    g.add_argument("--views", type=int, default=56, help="number of posed views")
    g.add_argument("--resolution", default="160x120", help="WIDTHxHEIGHT")
    g.add_argument("--overwrite", action="store_true")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=cmd_gen)

    for name, target in registered_commands().items():
        module, _, func = target.partition(":")
        try:
            add = getattr(importlib.import_module(module), func or "add_parser")
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"entry point {COMMAND_GROUP}:{name} = {target!r} cannot be loaded ({e})") from None
        add(sub)
    return p


def registered_commands() -> dict[str, str]:
    """Subcommand name -> "module:function", from the installed distributions' entry points in
    `COMMAND_GROUP`, then (the fallback registry, so a checkout that was never pip-installed, or
    was installed before a command was added, still has every command) the same table in the
    pyproject.toml beside this package, which wins where both name a command."""
    from importlib import metadata

    found: dict[str, str] = {}
    try:
        for ep in metadata.entry_points(group=COMMAND_GROUP):
            found[ep.name] = ep.value
    except Exception:  # a broken distribution's metadata must not take the command line down
        pass
    found.update(_checkout_commands(Path(__file__).resolve().parents[1] / "pyproject.toml"))
    return found


def _checkout_commands(pyproject: Path) -> dict[str, str]:
    """The `[project.entry-points."geoweather.commands"]` table of a checkout's pyproject.toml
    ({} when there is none, e.g. an installed wheel)."""
    if not pyproject.is_file():
        return {}
    table = load_toml(pyproject).get("project", {}).get("entry-points", {}).get(COMMAND_GROUP, {})
    return {str(k): str(v) for k, v in table.items()}


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"geoweather: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("geoweather: interrupted (an unfinished run folder resumes with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
