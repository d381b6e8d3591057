"""The benchmark registry: entries report time against error against a named reference."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable

import numpy as np


QUICK_SCENE = "synthetic:street?detail=0.25"


@dataclass
class BenchResult:
    """One row: `time_s` (median of repeats) of `name`, its `error` against `reference`."""

    name: str
    time_s: float
    error: float | None
    error_metric: str
    reference: str
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class BenchContext:
    """Shared by entries: `quick` shrinks sizes to a smoke run (a small scene, tiny frames, one
    repeat: every code path runs, no figure means anything), `repeats` for medians."""

    quick: bool = False
    repeats: int = 5
    width: int = 640
    height: int = 360
    scene_source: str = "synthetic:street"

    @classmethod
    def smoke(cls, repeats: int = 1) -> "BenchContext":
        """The --quick context: the box under its roof at 64x36, one repeat."""
        return cls(quick=True, repeats=min(repeats, 1), width=64, height=36, scene_source=QUICK_SCENE)

    @cached_property
    def street(self):
        """The bench's scene (the built-in street; the small QUICK_SCENE in a smoke run)."""
        from ..scene.sources import load_scene

        scene = load_scene(self.scene_source)
        scene.caster  # noqa: B018 - build once, outside any timing
        return scene

    def demo_cameras(self, n: int = 8):
        return self.street.default_cameras(n, width=self.width, height=self.height)

    def demo_rays(self):
        """Camera rays of one demo view: origin (3,) float32 and unit dirs (H*W, 3) float32."""
        o, d = self.demo_cameras(4)[1].rays()
        return o, d.reshape(-1, 3)


ENTRIES: list[tuple[str, Callable[[BenchContext], list[BenchResult]]]] = []

HARNESS_MODULES = ("geoweather.bench.core", "geoweather.bench.particles")
"""Entries that belong to no weather room, run first: the rays and whole frames (core), and the
particle rasterizer with rain (particles; rain's room is `precipitation`)."""
LATE_MODULES = ("geoweather.bench.field", "geoweather.bench.splats", "geoweather.bench.scale")
"""...and run after the rooms': the radiance field, splat scenes, distributed frames."""


def room_modules() -> list[str]:
    """The bench module of every weather room that has one, by the room's name: for each
    sub-package ROOM of `geoweather.weather` (flood, snow, ...), `geoweather.bench.ROOM` if it
    exists. A new weather's entries are found from its room's folder: no list to edit."""
    import importlib.util
    import pkgutil

    from .. import weather

    out = []
    for m in sorted(pkgutil.iter_modules(weather.__path__), key=lambda m: m.name):
        name = f"geoweather.bench.{m.name}"
        if m.ispkg and importlib.util.find_spec(name) is not None:
            out.append(name)
    return out


def entry_modules() -> list[str]:
    """Every module of entries, in the order they run: the harness's, the rooms', the late ones."""
    return [*HARNESS_MODULES, *room_modules(), *LATE_MODULES]


def entry(group: str):
    """Register `fn(ctx) -> list[BenchResult]` under `group` (selectable with --only)."""

    def deco(fn):
        ENTRIES.append((group, fn))
        return fn

    return deco


def all_weathers() -> list:
    """The four weathers of the all-in-one frame rows, the mesh bench's
    `frame/flood_snow_fog_rain_640x360` and the splat bench's `splat/street_640x360/all` (whose
    PSNR compares the two): flood + snow + fog + rain, each weather's defaults, fog at 80 m."""
    from ..weather import Flood, Fog, Rain, Snow

    return [Flood(), Snow(), Fog(visibility_m=80), Rain()]


def load_avg_1min() -> float | None:
    """The 1-minute load average (timings on a shared machine are read against it); None where
    the platform has none."""
    import os

    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def median_time(fn: Callable[[], Any], repeats: int, *, warmup: int = 1) -> tuple[float, Any]:
    """Median wall time of fn() over `repeats` runs after `warmup`; -> (seconds, last result)."""
    import time

    out = None
    for _ in range(warmup):
        out = fn()
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out
