"""Checkpoints of a training run: written atomically, so the last good one always loads.

A checkpoint is one torch file: the step, the training clock, the run's config (as a plain dict),
the box, and the state of the field, background, occupancy grid, optimiser and random generator.
It is serialised in memory, written to a temporary file beside the target, fsync'd and renamed
over it (`io.atomic`); a write that fails (a full disk) removes the temporary file and leaves the
previous checkpoint as it was.
"""
from __future__ import annotations

import dataclasses
import io
import typing
from pathlib import Path
from typing import Any

import torch

from ..config import ConfigError
from ..io.atomic import atomic_write_bytes

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT_VERSION = 1


class CheckpointError(ConfigError):
    """A checkpoint could not be written or read: one line naming the file."""


def config_to_dict(config: Any) -> dict:
    """A (nested) frozen dataclass -> plain dict of numbers, strings and dicts."""
    return dataclasses.asdict(config)


def config_from_dict(cls: type, data: dict, *, where: str) -> Any:
    """Inverse of `config_to_dict` for dataclass `cls`; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}")
    kwargs = {}
    for k, v in data.items():
        tp = hints[k]
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            v = config_from_dict(tp, v, where=f"{where}.{k}")
        elif isinstance(v, list):
            v = tuple(v)
        kwargs[k] = v
    return cls(**kwargs)


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write `state` (tensors, numbers, dicts) atomically to `path`."""
    path = Path(path)
    buf = io.BytesIO()
    torch.save({"format": FORMAT_VERSION, **state}, buf)
    had_one = path.is_file()
    try:
        atomic_write_bytes(path, buf.getvalue())
    except OSError as e:
        kept = "the previous one is kept" if had_one else "there was none before"
        raise CheckpointError(f"{path}: could not write checkpoint ({e.strerror or e}); {kept}") from None


def load_checkpoint(path: str | Path, *, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # torch raises pickle, zip and runtime errors for damaged files
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: not a geoweather field checkpoint (format {FORMAT_VERSION})")
    return state
