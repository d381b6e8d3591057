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


def entry(group: str):
    """Register `fn(ctx) -> list[BenchResult]` under `group` (selectable with --only)."""

    def deco(fn):
        ENTRIES.append((group, fn))
        return fn

    return deco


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
