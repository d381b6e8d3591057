"""Loaders for run folders (e.g. a `geoweather reconstruct` run), registered by marker file.

A package that writes scene run folders registers `LOADERS[marker_filename] = loader`, where
loader(path, backend=, up=, metres_per_unit=, **run_opts) -> Scene (in the scene frame: `up` and
`metres_per_unit` as `load_scene` takes them; run_opts: `sources.run_options`, the options given,
each checked); `load_run` picks the first loader whose marker exists.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..config import ConfigError

LOADERS: dict[str, Callable] = {}


def _field_run(path: Path, *, backend: str = "auto", up="auto", metres_per_unit=None, **run_opts):
    """A `geoweather reconstruct` run (imported here, lazily: it needs torch); run_opts: its
    background, background_samples, shell_mesh, ground_from_points (`load_field_scene`)."""
    from .field_scene import load_field_scene

    return load_field_scene(path, backend=backend, up=up, metres_per_unit=metres_per_unit, **run_opts)


LOADERS["field.json"] = _field_run


def load_run(path: Path, *, backend: str = "auto", up="auto", metres_per_unit=None, **run_opts):
    for marker, loader in LOADERS.items():
        if (path / marker).exists():
            return loader(path, backend=backend, up=up, metres_per_unit=metres_per_unit, **run_opts)
    known = ", ".join(sorted(LOADERS)) or "none registered"
    raise ConfigError(f"{path}: not a scene run folder (looked for: {known})")
