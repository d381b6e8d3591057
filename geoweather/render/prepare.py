"""`prepare()`: every weather prepared once for a scene and camera path, and the `Tracer` over them.

Below the orchestration (`api.simulate`) and the distribution of frames (`distribute/`), which
both call it: a worker that prepares its own weather runs exactly what a serial run does."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..config import ConfigError
from ..io.atomic import atomic_write_bytes
from ..io.images import read_rgb
from ..scene import Scene
from ..weather.base import WeatherConfig, WeatherLayer
from .tracer import Tracer


def prepare(scene: Scene, weather: Sequence[WeatherConfig], cameras: Sequence[Camera], *, seed: int = 0) -> tuple[Tracer, dict[str, float]]:
    """Prepare every weather once for the scene and camera path -> (tracer, prepare timings)."""
    layers, timings = [], {}
    for w in weather:
        if not isinstance(w, WeatherConfig):
            raise ConfigError(f"weather: expected a weather config such as gw.Fog(...), got {type(w).__name__}")
        t0 = time.perf_counter()
        layer = prepare_layer(w, scene, cameras, seed=seed)
        write_files(layer.exports())
        layers.append(layer)
        timings[f"prepare:{w.name}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracer = Tracer(scene, layers)
    timings["prepare:tracer"] = time.perf_counter() - t0
    return tracer, timings


def prepare_layer(w: WeatherConfig, scene: Scene, cameras: Sequence[Camera], *, seed: int = 0) -> WeatherLayer:
    """One weather prepared, the image files its config reads (`WeatherConfig.images_read`)
    decoded first and handed to its prepare (weathers read no files)."""
    paths = w.images_read()
    if paths:
        return w.prepare(scene, cameras, seed=seed, images=read_images(paths))
    return w.prepare(scene, cameras, seed=seed)


def describe_layers(layers: Sequence[WeatherLayer]) -> dict[str, dict]:
    """Each prepared layer's `describe()` (what it resolved: the defaults a scene chose, the sizes
    it built) by its name: a run manifest's `rendered.weather`, from the driver's layers or a
    worker's."""
    return {layer.name: layer.describe() for layer in layers}


def read_images(paths: Sequence[str]) -> dict[str, np.ndarray]:
    """The image files a weather's config reads (`WeatherConfig.images_read`), decoded by io:
    {path: (H, W, 3) linear float32}. A file that cannot be read is a ConfigError naming it."""
    return {p: read_rgb(p) for p in paths}


def write_files(files: Sequence[tuple[Path, bytes]]) -> list[Path]:
    """Write a layer's `exports()` (path, bytes), each atomically (temp file, then rename)."""
    for path, data in files:
        atomic_write_bytes(path, data)
    return [path for path, _ in files]
