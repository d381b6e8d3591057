"""`prepare()`: every weather prepared once for a scene and camera path, and the `Tracer` over them.

Below the orchestration (`api.simulate`) and the distribution of frames (`distribute/`), which
both call it: a worker that prepares its own weather runs exactly what a serial run does."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from ..cameras import Camera
from ..config import ConfigError
from ..io.atomic import atomic_write_bytes
from ..scene import Scene
from ..weather.base import WeatherConfig
from .tracer import Tracer


def prepare(scene: Scene, weather: Sequence[WeatherConfig], cameras: Sequence[Camera], *, seed: int = 0) -> tuple[Tracer, dict[str, float]]:
    """Prepare every weather once for the scene and camera path -> (tracer, prepare timings)."""
    layers, timings = [], {}
    for w in weather:
        if not isinstance(w, WeatherConfig):
            raise ConfigError(f"weather: expected a weather config such as gw.Fog(...), got {type(w).__name__}")
        t0 = time.perf_counter()
        layer = w.prepare(scene, cameras, seed=seed)
        write_files(layer.exports())
        layers.append(layer)
        timings[f"prepare:{w.name}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracer = Tracer(scene, layers)
    timings["prepare:tracer"] = time.perf_counter() - t0
    return tracer, timings


def write_files(files: Sequence[tuple[Path, bytes]]) -> list[Path]:
    """Write a layer's `exports()` (path, bytes), each atomically (temp file, then rename)."""
    for path, data in files:
        atomic_write_bytes(path, data)
    return [path for path, _ in files]
