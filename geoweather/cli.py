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
import errno
import importlib
import os
import re
import sys
import typing
from pathlib import Path
from typing import Any, Sequence

from .config import MEMORY_ENV, ConfigError, config_from_mapping, field_docs, load_config_file, load_toml, parse_text, parse_value
from .run_config import RunConfig

# Subcommands beyond demo/simulate/gen register as entry points in the group below
# (pyproject.toml, [project.entry-points."geoweather.commands"]): NAME = "module:add_parser", where
# add_parser(subparsers) -> None adds a parser that sets `func` (args -> exit code). geoweather
# itself names none of them, so a package above it (the viewer) plugs in without a reverse import.
COMMAND_GROUP = "geoweather.commands"

DEMO_OUT = "renders/demo"
RUN_FLAG_FIELDS = ("scene", "up", "metres_per_unit", "background", "background_samples",
                   "background_depth_level", "cameras", "resolution", "frames", "fps", "t0", "seed", "supersample", "out",
                   "export_splat", "workers", "ray_output")
"""RunConfig fields given as `--FIELD VALUE`; overwrite, resume, video (--no-video) and
progress (--quiet) are switches, `--ray [ADDRESS]` a switch with an optional value; weather
comes from the weather flags, keep_frames is off."""
RAY_LOCAL = "local"
"""`--ray` alone: start a Ray on this machine."""


def _weathers() -> dict[str, type]:
    from .weather import WEATHERS

    return WEATHERS


def _help(text: str) -> str:
    """A help string as argparse wants it: its own `%` is a format directive there, so a field doc
    that says "5 % relative RMSE" must reach it as "5 %% ..." (or --help itself is a traceback)."""
    return text.replace("%", "%%")


def _flag(name: str, field: str) -> str:
    return f"--{name}-{field.replace('_', '-')}"


def add_weather_flags(p: argparse.ArgumentParser) -> None:
    for name, cls in _weathers().items():
        g = p.add_argument_group(f"weather: {name}", _help((cls.__doc__ or "").strip().splitlines()[0]))
        g.add_argument(f"--{name}", action="store_true", help=f"enable {name} (with defaults for fields not given)")
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            default = f.default if f.default is not dataclasses.MISSING else "(computed)"
            g.add_argument(_flag(name, f.name), dest=f"w__{name}__{f.name}", metavar="V",
                           help=_help(f"{docs.get(f.name, '')} [default: {default}]"))


def weathers_from(args: argparse.Namespace, toml_weather: dict[str, dict]) -> list:
    """Weather configs from TOML tables (in file order; values must have their field's type)
    and flags (strings parsed as the field's type; flags win)."""
    reg = _weathers()
    specs: dict[str, dict[str, Any]] = {}
    for name, table in toml_weather.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{name}: expected a table of keys, got {table!r}")
        specs[name] = dict(table)
    for name in reg:
        if getattr(args, name, False):
            specs.setdefault(name, {})
    for key, val in vars(args).items():
        if key.startswith("w__") and val is not None:
            _, name, field = key.split("__", 2)
            cls = reg[name]
            hint = typing.get_type_hints(cls)[field]
            specs.setdefault(name, {})[field] = parse_text(f"{name}.{field}", hint, val) if isinstance(val, str) else val
    out = []
    for name, fields in specs.items():
        if name not in reg:
            raise ConfigError(f"weather: unknown weather {name!r} (known: {', '.join(reg)})")
        out.append(config_from_mapping(reg[name], fields, where=name, strict=True))
    return out


def _parse_resolution(s: str) -> tuple[int, int]:
    try:
        w, h = s.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise ConfigError(f"--resolution: expected WIDTHxHEIGHT, got {s!r}") from None


def add_run_flags(p: argparse.ArgumentParser, *, defaults: RunConfig) -> None:
    """`--FIELD VALUE` for the RunConfig fields of RUN_FLAG_FIELDS (help from its field docs),
    and the switches; every value is parsed and checked as RunConfig's field, not by argparse."""
    docs = field_docs(RunConfig)
    for name in RUN_FLAG_FIELDS:
        d = getattr(defaults, name)
        shown = f"{d[0]}x{d[1]}" if name == "resolution" else d
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, metavar="WxH" if name == "resolution" else "V",
                       help=_help(f"{docs.get(name, '')} [default: {shown}]"))
    p.add_argument("--ray", nargs="?", const=RAY_LOCAL, default=None, metavar="ADDRESS",
                   help="render on Ray: --ray alone starts one on this machine; --ray auto joins the cluster "
                        "`ray start` or RAY_ADDRESS names; --ray HOST:PORT that cluster (pip install 'geoweather[ray]')")
    p.add_argument("--overwrite", action="store_true", default=None, help=_help(docs["overwrite"]))
    p.add_argument("--resume", action="store_true", default=None, help=_help(docs["resume"]))
    p.add_argument("--shell-mesh", dest="shell_mesh", action="store_true", default=None, help=_help(docs["shell_mesh"]))
    p.add_argument("--no-video", dest="video", action="store_false", default=None, help="skip video.mp4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run_config_from(args: argparse.Namespace, toml_run: dict[str, Any], defaults: RunConfig, *, where: str = "config") -> RunConfig:
    """The run: `defaults`, then the config file's top-level keys (typed: `frames = "ten"` and
    `overwrite = "false"` are errors), then the flags (text parsed as each field's type)."""
    run = RunConfig.from_mapping(toml_run, where=where, strict=True, base=defaults) if toml_run else defaults
    hints = typing.get_type_hints(RunConfig)
    changes: dict[str, Any] = {}
    for name in RUN_FLAG_FIELDS:
        v = getattr(args, name, None)
        if v is None:
            continue
        flag = f"--{name.replace('_', '-')}"
        changes[name] = _parse_resolution(v) if name == "resolution" else parse_value(flag, hints[name], v)
    for name in ("overwrite", "resume", "video", "shell_mesh"):
        v = getattr(args, name, None)
        if v is not None:
            changes[name] = bool(v)
    ray = getattr(args, "ray", None)
    if ray is not None:
        if ray != RAY_LOCAL and Path(ray).is_file():  # `--ray config.toml`: the file was taken as the address
            raise ConfigError(f"--ray: {ray!r} is a file, not a Ray address; give the config first or --ray=ADDRESS")
        changes["ray"] = ray
    if getattr(args, "quiet", False):
        changes["progress"] = False
    return run.replace(keep_frames=False, **changes)


def _simulate(run: RunConfig) -> int:
    from .api import run_simulation

    if not run.out:
        raise ConfigError("out: give a run folder (--out DIR or out = \"...\" in the config file)")
    run_simulation(run)
    print(f"wrote {run.out}")
    return 0


DEMO_DEFAULTS = RunConfig(scene="synthetic:street", resolution=(640, 360), frames=60, fps=24.0, out=DEMO_OUT)


def cmd_demo(args: argparse.Namespace) -> int:
    run = run_config_from(args, {}, DEMO_DEFAULTS, where="flags")
    weather = weathers_from(args, {})
    if not weather:
        from .weather import Fog

        weather = [Fog(visibility_m=80.0)]
    if args.out is None and Path(run.out).exists() and args.overwrite is None and args.resume is None:
        run = run.replace(overwrite=True)  # the demo's own default folder is a scratch area
    return _simulate(run.replace(weather=tuple(weather)))


SIM_DEFAULTS = RunConfig(scene="synthetic:street", resolution=(640, 360), frames=30, fps=24.0, out=None)


def cmd_simulate(args: argparse.Namespace) -> int:
    toml: dict[str, Any] = load_config_file(args.config) if args.config else {}
    reg = _weathers()
    toml_weather = {k: v for k, v in toml.items() if isinstance(v, dict)}
    for k in toml_weather:
        if k not in reg:
            raise ConfigError(f"{args.config}: unknown weather table [{k}] (known: {', '.join(reg)})")
    toml_run = {k: v for k, v in toml.items() if not isinstance(v, dict)}
    where = str(args.config) if args.config else "flags"
    try:
        run = run_config_from(args, toml_run, SIM_DEFAULTS, where=where)
        weather = weathers_from(args, toml_weather)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}" if not str(e).startswith(where) else str(e)) from None
    return _simulate(run.replace(weather=tuple(weather)))


def cmd_gen(args: argparse.Namespace) -> int:
    from .gen import write_synthetic_dataset

    w, h = _parse_resolution(args.resolution)
    write_synthetic_dataset(args.out, scene=args.scene, n_views=args.views, width=w, height=h,
                            overwrite=args.overwrite, progress=not args.quiet)
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="geoweather", description="Render a 3D scene under physically grounded weather.")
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


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one ConfigError line (exit 2), like every bad input."""

    def error(self, message: str):  # type: ignore[override]
        raise ConfigError(f"{self.prog}: {message}")


_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """`--flood-level-m -1e6` -> `--flood-level-m=-1e6`: argparse reads a value that starts
    with '-' as a flag unless it looks like a plain negative integer or decimal."""
    out: list[str] = []
    for tok in argv:
        prev = out[-1] if out else ""
        if _NUMBER.match(tok) and prev.startswith("--") and "=" not in prev and prev != "--":
            out[-1] = f"{prev}={tok}"
        else:
            out.append(tok)
    return out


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
    local = _checkout_commands(Path(__file__).resolve().parents[1] / "pyproject.toml")
    # The checkout's table first, in its order (so --help lists commands as pyproject.toml does
    # whatever order the installed metadata keeps), then commands only other distributions add.
    return {**local, **{k: v for k, v in found.items() if k not in local}}


def _checkout_commands(pyproject: Path) -> dict[str, str]:
    """The `[project.entry-points."geoweather.commands"]` table of a checkout's pyproject.toml
    ({} when there is none, e.g. an installed wheel)."""
    if not pyproject.is_file():
        return {}
    table = load_toml(pyproject).get("project", {}).get("entry-points", {}).get(COMMAND_GROUP, {})
    return {str(k): str(v) for k, v in table.items()}


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    argv = join_negative_values(sys.argv[1:] if argv is None else list(argv))
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"geoweather: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("geoweather: interrupted (an unfinished run folder resumes with --resume)", file=sys.stderr)
        return 130
    except OSError as e:
        # The disk filled, the folder became read-only, a device failed: nothing written is
        # damaged (every file is atomic), so the run resumes once the cause is gone.
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        full = " (disk full)" if e.errno == errno.ENOSPC else ""
        print(f"geoweather: error: {where}{e.strerror or _one_line(e)}{full}; "
              "an unfinished run folder resumes with --resume", file=sys.stderr)
        return 1
    except MemoryError:
        print("geoweather: error: out of memory; lower the resolution, frames or the weather's sizes "
              f"(or set ${MEMORY_ENV})", file=sys.stderr)
        return 1


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
