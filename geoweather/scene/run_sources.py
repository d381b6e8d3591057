"""Loaders for run folders (e.g. a `geoweather reconstruct` run), registered by marker file.

A package that writes scene run folders registers `LOADERS[marker_filename] = loader`, where
loader(path, backend=, up=, metres_per_unit=) -> Scene (in the scene frame: `up` and
`metres_per_unit` as `load_scene` takes them); `load_run` picks the first loader whose marker exists.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..config import ConfigError

LOADERS: dict[str, Callable] = {}


def _field_run(path: Path, *, backend: str = "auto", up="auto", metres_per_unit=None):
    """A `geoweather reconstruct` run (imported here, lazily: it needs torch)."""
    from .field_scene import load_field_scene

    return load_field_scene(path, backend=backend, up=up, metres_per_unit=metres_per_unit)


LOADERS["field.json"] = _field_run


def load_run(path: Path, *, backend: str = "auto", up="auto", metres_per_unit=None):
    for marker, loader in LOADERS.items():
        if (path / marker).exists():
            return loader(path, backend=backend, up=up, metres_per_unit=metres_per_unit)
    known = ", ".join(sorted(LOADERS)) or "none registered"
    raise ConfigError(f"{path}: not a scene run folder (looked for: {known})")
