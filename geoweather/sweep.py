"""`geoweather sweep CONFIG.toml`: a grid of scenes x weathers x seeds, one run folder per cell.

The dataset maker's job: every scene under every weather with several seeds. The config is a
simulate config whose `scene`, `seed` and weather tables become lists:

    resolution = [320, 180]          # any run key, for every cell
    frames = 48
    out = "renders/sweep"            # cells go to OUT/<scene>/<weather>/seed-<k>
    workers = "auto"
    scenes = ["synthetic:street", { scene = "data/fox", name = "fox" }]
    seeds = [0, 1]
    [weathers.fog]                   # a named weather set: one table per weather, as in simulate
    fog = { visibility_m = 80 }
    [weathers.clear]                 # no weather

Cells render one after another on one engine (the local worker pool or Ray, started once); a
finished cell (its manifest.json) is skipped, an unfinished one resumed, so running the same
command again continues the sweep cell by cell. `OUT/sweep.json` lists the cells and their state.
Every key is checked before anything renders, each error one line naming the key.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import ConfigError, check_type, config_from_mapping, load_config_file
from .run_config import RunConfig

SWEEP_KEYS = ("scenes", "seeds", "weathers")
CELL_KEYS = ("scene", "seed", "weather")
"""Run keys a sweep sets per cell (given as the lists above instead)."""
INDEX = "sweep.json"
SWEEP_DEFAULTS = RunConfig(resolution=(640, 360), frames=30, fps=24.0, out=None)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
MAX_CELLS = 100_000


@dataclass(frozen=True)
class Cell:
    """One run of the grid: its scene (source and folder name), weather set, seed and folder."""

    scene: str
    scene_name: str
    weather_name: str
    weather: tuple
    seed: int
    folder: Path

    @property
    def label(self) -> str:
        return f"{self.scene_name}/{self.weather_name}/seed-{self.seed}"


@dataclass(frozen=True)
class Sweep:
    """A checked sweep: the run keys every cell shares, and the cells in order (scene, then
    weather, then seed)."""

    base: RunConfig
    cells: tuple[Cell, ...]
    root: Path

    def run_config(self, cell: Cell, *, overwrite: bool = False) -> RunConfig:
        return self.base.replace(scene=cell.scene, seed=cell.seed, weather=cell.weather, out=str(cell.folder),
                                 overwrite=overwrite, resume=not overwrite, keep_frames=False)


def scene_folder_name(source: str) -> str:
    """A folder name for a scene source: synthetic:street?detail=0.5 -> street-detail-0.5,
    data/fox/ -> fox, meshes/room.ply -> room."""
    if source.startswith("synthetic:"):
        name = source[len("synthetic:"):]
    else:
        p = Path(source.rstrip("/"))
        name = p.stem if p.suffix.lower() in (".ply", ".obj", ".glb", ".gltf", ".off", ".stl", ".json") else p.name
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.") or "scene"


def load_sweep(path: str | Path, *, overrides: dict[str, Any] | None = None) -> Sweep:
    """The sweep a config file describes, every key checked (one ConfigError line naming it)."""
    from .weather import WEATHERS

    path = Path(path)
    where = str(path)
    data = load_config_file(path)
    for k in CELL_KEYS:
        if k in data or (k == "weather" and any(name in WEATHERS for name in data)):
            plural = {"scene": "scenes = [...]", "seed": "seeds = [...]", "weather": "[weathers.NAME] tables"}[k]
            raise ConfigError(f"{where}: {k}: a sweep gives it per cell, as {plural}")
    for k in SWEEP_KEYS:
        if k not in data:
            raise ConfigError(f"{where}: {k}: missing (a sweep needs scenes, seeds and weathers)")
    run_keys = {k: v for k, v in data.items() if k not in SWEEP_KEYS}
    try:
        base = RunConfig.from_mapping(run_keys, where=where, strict=True, base=SWEEP_DEFAULTS)
    except ConfigError as e:
        raise ConfigError(str(e) if str(e).startswith(where) else f"{where}: {e}") from None
    if overrides:
        base = base.replace(**overrides)
    if not base.out:
        raise ConfigError(f"{where}: out: give the sweep's folder (out = \"...\"); each cell is a run folder in it")
    scenes = _scenes(where, data["scenes"])
    seeds = check_type(f"{where}: seeds", tuple[int, ...], data["seeds"])
    if not seeds:
        raise ConfigError(f"{where}: seeds: empty; give at least one seed, e.g. seeds = [0]")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{where}: seeds: {sorted(s for s in seeds if seeds.count(s) > 1)[0]} is given twice")
    for i, s in enumerate(seeds):
        try:
            base.replace(seed=s)
        except ConfigError as e:
            raise ConfigError(f"{where}: seeds[{i}]: {str(e).split(': ', 1)[-1]}") from None
    weathers = _weather_sets(where, data["weathers"], WEATHERS)
    n = len(scenes) * len(weathers) * len(seeds)
    if n > MAX_CELLS:
        raise ConfigError(f"{where}: {len(scenes)} scenes x {len(weathers)} weathers x {len(seeds)} seeds = {n} cells, "
                          f"over the limit of {MAX_CELLS}; split the sweep")
    root = Path(base.out)
    cells = tuple(Cell(src, name, wname, wset, int(seed), root / name / wname / f"seed-{seed}")
                  for src, name in scenes for wname, wset in weathers for seed in seeds)
    return Sweep(base, cells, root)


def _scenes(where: str, value: Any) -> list[tuple[str, str]]:
    """[(source, folder name)] from `scenes`: strings, or tables {scene = ..., name = ...}."""
    if isinstance(value, (str, bytes)) or not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: scenes: expected a non-empty list of scene sources, got {value!r}"[:200])
    out: list[tuple[str, str]] = []
    for i, item in enumerate(value):
        at = f"{where}: scenes[{i}]"
        if isinstance(item, dict):
            unknown = sorted(set(item) - {"scene", "name"})
            if unknown:
                raise ConfigError(f"{at}: unknown key {unknown[0]!r} (known: name, scene)")
            if "scene" not in item:
                raise ConfigError(f"{at}: scene: missing")
            src = check_type(f"{at}.scene", str, item["scene"])
            name = check_type(f"{at}.name", str, item.get("name", scene_folder_name(src)))
        else:
            src = check_type(at, str, item)
            name = scene_folder_name(src)
        if not src.strip():
            raise ConfigError(f"{at}: empty scene source")
        if not _NAME.match(name):
            raise ConfigError(f"{at}: name: {name!r} is not a folder name (letters, digits, . _ -)")
        for j, (other, other_name) in enumerate(out):
            if other_name == name:
                raise ConfigError(f"{at}: {src!r} has the folder name {name!r} of scenes[{j}] ({other!r}); "
                                  f"give one a name: {{ scene = {src!r}, name = \"...\" }}")
        out.append((src, name))
    return out


def _weather_sets(where: str, value: Any, registry: dict[str, type]) -> list[tuple[str, tuple]]:
    """[(set name, weather configs)] from `weathers`: NAME -> {weather: {field: value}}."""
    if not isinstance(value, dict) or not value:
        raise ConfigError(f"{where}: weathers: expected tables [weathers.NAME], one per weather set, got {value!r}"[:200])
    out = []
    for set_name, table in value.items():
        at = f"{where}: weathers.{set_name}"
        if not _NAME.match(set_name):
            raise ConfigError(f"{at}: {set_name!r} is not a folder name (letters, digits, . _ -)")
        if not isinstance(table, dict):
            raise ConfigError(f"{at}: expected a table of weather tables such as fog = {{ visibility_m = 80 }}, got {table!r}"[:200])
        configs = []
        for name, fields in table.items():
            if name not in registry:
                raise ConfigError(f"{at}: unknown weather {name!r} (known: {', '.join(registry)})")
            if not isinstance(fields, dict):
                raise ConfigError(f"{at}.{name}: expected a table of fields, got {fields!r}"[:200])
            try:
                configs.append(config_from_mapping(registry[name], fields, where=f"weathers.{set_name}.{name}", strict=True))
            except ConfigError as e:
                # a value the type check refused names its full key; one a weather's own check
                # refused names "fog.visibility_m": put the set in front
                msg = str(e) if str(e).startswith("weathers.") else f"weathers.{set_name}.{e}"
                raise ConfigError(f"{where}: {msg}") from None
        out.append((set_name, tuple(configs)))
    return out


# --- running ---------------------------------------------------------------------------------------
def run_sweep(sweep: Sweep, *, overwrite: bool = False, progress: bool = True, log=print) -> dict[str, str]:
    """Render every cell not finished yet (all of them with overwrite), on one engine started
    once; -> {cell label: "rendered" | "finished already"}. An error stops the sweep naming its
    cell; what was rendered stays, and the same call continues from there."""
    from .api import scene_options, simulate
    from .distribute import start_backend
    from .scene.sources import load_scene
    from .io.outputs import MANIFEST, check_writable_location, is_run_folder

    root = sweep.root
    check_writable_location(root)
    if root.is_dir() and is_run_folder(root):
        raise ConfigError(f"{root}: is a run folder; a sweep's out is a folder of run folders")
    state: dict[str, str] = {}
    todo = []
    for cell in sweep.cells:
        manifest = cell.folder / MANIFEST
        if manifest.is_file() and not overwrite:
            _check_finished(cell, sweep.run_config(cell), manifest)
            state[cell.label] = "finished already"
        else:
            todo.append(cell)
            state[cell.label] = "to render"
    _write_index(sweep, state)
    log(f"sweep: {len(sweep.cells)} cells, {len(sweep.cells) - len(todo)} finished, {len(todo)} to render into {root}")
    if not todo:
        return state
    base = sweep.base
    pool = start_backend(base.workers, ray=base.ray, ray_output=base.ray_output)
    loaded: tuple[str, Any] | None = None  # cells come scene by scene: each scene is loaded once
    try:
        for k, cell in enumerate(todo):
            t0 = time.perf_counter()
            rc = sweep.run_config(cell, overwrite=overwrite).replace(progress=progress)
            try:
                if loaded is None or loaded[0] != cell.scene:
                    loaded = None  # the last scene goes before the next loads
                    loaded = (cell.scene, load_scene(cell.scene, **scene_options(rc)))
                simulate(rc, pool=pool, loaded_scene=loaded[1])
            except ConfigError as e:
                raise ConfigError(f"sweep cell {cell.label}: {e}") from None
            except (OSError, RuntimeError, MemoryError) as e:
                _write_index(sweep, {**state, cell.label: f"stopped: {type(e).__name__}"})
                print(f"sweep: cell {cell.label} stopped; the same command continues the sweep from it", file=sys.stderr)
                raise
            state[cell.label] = "rendered"
            _write_index(sweep, state)
            log(f"sweep: [{k + 1}/{len(todo)}] {cell.label} in {time.perf_counter() - t0:.1f} s")
    finally:
        if pool is not None:
            pool.close()
    return state


def _check_finished(cell: Cell, rc: RunConfig, manifest: Path) -> None:
    """A finished cell must have been rendered with the sweep's settings of today: else one line
    naming what changed (rendering it again needs --overwrite)."""
    from .api import weather_to_dict

    try:
        old = json.loads(manifest.read_text())["config"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ConfigError(f"{manifest}: unreadable manifest; --overwrite renders the sweep's cells again") from None
    now = {"weather": [weather_to_dict(w) for w in rc.weather], "resolution": list(rc.resolution), "fps": rc.fps,
           "t0": rc.t0, "seed": rc.seed, "supersample": rc.supersample, "n_frames": rc.frames}
    for key, value in now.items():
        if json.loads(json.dumps(old.get(key))) != json.loads(json.dumps(value)):
            raise ConfigError(f"sweep cell {cell.label}: finished with {key} = {old.get(key)!r}, the sweep now asks "
                              f"{value!r}; --overwrite renders every cell again (or give the sweep another out)"[:400])


def _write_index(sweep: Sweep, state: dict[str, str]) -> None:
    from .io.atomic import atomic_write_text

    cells = [{"scene": c.scene, "weather": c.weather_name, "seed": c.seed, "folder": str(c.folder.relative_to(sweep.root)),
              "state": state.get(c.label, "")} for c in sweep.cells]
    sweep.root.mkdir(parents=True, exist_ok=True)
    atomic_write_text(sweep.root / INDEX, json.dumps({"cells": cells}, indent=1) + "\n")


# --- the command ---------------------------------------------------------------------------------
def cmd_sweep(args: argparse.Namespace) -> int:
    overrides: dict[str, Any] = {}
    if args.workers is not None:
        import typing

        from .config import parse_value

        overrides["workers"] = parse_value("--workers", typing.get_type_hints(RunConfig)["workers"], args.workers)
    if args.ray is not None:
        overrides["ray"] = args.ray
    if args.ray_output is not None:
        overrides["ray_output"] = args.ray_output
    sweep = load_sweep(args.config, overrides=overrides)
    if args.dry_run:
        for cell in sweep.cells:
            print(f"{cell.label}\t{cell.scene}\t{cell.folder}")
        return 0
    run_sweep(sweep, overwrite=args.overwrite, progress=not args.quiet)
    print(f"wrote {sweep.root}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="render a grid of scenes x weathers x seeds, one run folder per cell (resumable)")
    p.add_argument("config", help="TOML file: run keys, scenes = [...], seeds = [...], [weathers.NAME] tables")
    p.add_argument("--workers", metavar="N", help="worker processes per cell (a number or auto); wins over the file")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="render on Ray: alone, a Ray on this machine; auto or HOST:PORT, a cluster")
    p.add_argument("--ray-output", choices=("auto", "shared", "driver"), help="with --ray, where frames go")
    p.add_argument("--overwrite", action="store_true", help="render every cell again (only geoweather's files are deleted)")
    p.add_argument("--dry-run", action="store_true", help="list the cells and their folders, render nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_sweep)
