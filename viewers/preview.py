"""The preview protocol: what a prepared weather layer MAY offer the viewer, duck-typed.

A `WeatherLayer` (geoweather/weather/base.py) knows nothing about the viewer. To be seen in it, a
layer may define either or both of

    preview(t: float) -> list[PreviewItem]
        Raster stand-ins of what the layer adds at scene time t (seconds): the water surface
        with the renderer's own wave function, the snow cover mesh, particles as points.
        Cheap (milliseconds): it runs on every time-slider move. Items keep their `name`
        across calls; an item whose vertex count and faces are unchanged is updated in place.

    preview_controls() -> list[Control]
        Sliders. `Control.rebuild(value)` returns a NEW prepared layer with that value and
        must reuse the heavy state the old layer holds (a fitted plane, a visibility field):
        moving a water-level slider is a translation of the water mesh, not a new `prepare`.

Neither is required; a layer without them is rendered but not previewed. Any layer with a
`medium` tints the raster view by that medium's own Beer–Lambert `attenuate`.

Adapters. geoweather never imports viewers, so its layers cannot build `PreviewItem`s or
`Control`s themselves. For a layer without its own methods, `ITEM_ADAPTERS` (items) and
`CONTROL_ADAPTERS` (controls), lists of (layer type, function) consulted in order, stand in:
fog and smog here, flood, snow, rain and falling snow in their rooms' `viewers.previews.ROOM`.

Context. What a layer holds is not always enough to draw it: an infinite water plane needs the
scene's bounds to become a finite mesh, and falling particles need the path camera whose spawn
box they fill. An item adapter is therefore called as fn(layer, t, context), with the
`PreviewContext` (scene, camera path, seed, path timing) the layer was prepared for. The
viewer hands that context to `preview_controls(layer, scene=, cameras=, seed=)`, which records
it for the layer (`bind_context`, a weak reference: it dies with the layer); `preview_items`
takes an explicit `context=` before the recorded one. A layer that an adapter's `rebuild`
makes is bound to the same context as the layer it replaces.
"""
from __future__ import annotations

import dataclasses
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from geoweather.config import ConfigError
from geoweather.physics.media import KOSCHMIEDER
from geoweather.weather.media.fog import FogLayer

KINDS = ("mesh", "points")


@dataclass(frozen=True, eq=False)
class PreviewItem:
    """One raster stand-in for what a weather adds to the scene.

    name: unique within its layer, stable across `preview(t)` calls ("water", "snow", "drops").
    kind: "mesh" (triangles) or "points".
    vertices: (V, 3) float32 world metres.
    faces: (F, 3) int64 vertex indices for a mesh; None for points.
    color: (3,) or (V, 3) float32 linear RGB in [0, 1] (one colour, or one per vertex).
    opacity: in [0, 1].
    """

    name: str
    kind: str
    vertices: np.ndarray
    faces: np.ndarray | None
    color: np.ndarray
    opacity: float = 1.0

    def __post_init__(self) -> None:
        where = f"preview item {self.name!r}"
        if self.kind not in KINDS:
            raise ConfigError(f"{where}: kind must be one of {KINDS}, got {self.kind!r}")
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ConfigError(f"{where}: vertices must be (V, 3), got shape {v.shape}")
        if not np.isfinite(v).all():
            raise ConfigError(f"{where}: non-finite vertices")
        faces = self.faces
        if self.kind == "mesh":
            if faces is None:
                raise ConfigError(f"{where}: a mesh needs faces (F, 3)")
            faces = np.ascontiguousarray(faces, dtype=np.int64)
            if faces.ndim != 2 or faces.shape[1] != 3:
                raise ConfigError(f"{where}: faces must be (F, 3), got shape {faces.shape}")
            if faces.size and (faces.min() < 0 or faces.max() >= len(v)):
                raise ConfigError(f"{where}: face index out of range of the {len(v)} vertices")
        elif faces is not None:
            raise ConfigError(f"{where}: points take no faces")
        c = np.asarray(self.color, dtype=np.float32)
        if c.shape != (3,) and c.shape != (len(v), 3):
            raise ConfigError(f"{where}: color must be (3,) or ({len(v)}, 3), got shape {c.shape}")
        if not (np.isfinite(c).all() and c.min(initial=0) >= 0 and c.max(initial=0) <= 1):
            raise ConfigError(f"{where}: color must be linear RGB in [0, 1]")
        op = float(self.opacity)
        if not 0.0 <= op <= 1.0:
            raise ConfigError(f"{where}: opacity must be in [0, 1], got {self.opacity!r}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "color", c)
        object.__setattr__(self, "opacity", op)

    @property
    def per_vertex_color(self) -> bool:
        return self.color.ndim == 2


@dataclass(frozen=True)
class Control:
    """A slider over one physical value of a layer: `rebuild(value)` -> a new prepared layer.

    name: the slider's title, with its unit ("level_m", "visibility_m"); lo <= value <= hi.
    """

    name: str
    lo: float
    hi: float
    value: float
    rebuild: Callable[[float], Any]

    def __post_init__(self) -> None:
        lo, hi, v = float(self.lo), float(self.hi), float(self.value)
        if not (np.isfinite([lo, hi, v]).all() and lo < hi):
            raise ConfigError(f"control {self.name!r}: needs finite lo < hi, got [{self.lo}, {self.hi}]")
        if not lo <= v <= hi:
            raise ConfigError(f"control {self.name!r}: value {v} outside [{lo}, {hi}]")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "value", v)


@dataclass(frozen=True)
class PreviewContext:
    """What a layer was prepared for, as item adapters need it.

    scene: the Scene; cameras: the camera path (path camera i is rendered at t0 + i / fps, as
    `geoweather.simulate` does; fps and t0 default to its defaults); seed: the preparation's.
    """

    scene: Any
    cameras: tuple = ()
    seed: int = 0
    fps: float = 24.0
    t0: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "seed", int(self.seed))
        if not (np.isfinite(self.fps) and self.fps > 0 and np.isfinite(self.t0)):
            raise ConfigError(f"preview context: needs finite fps > 0 and t0, got fps={self.fps}, t0={self.t0}")

    def path_index(self, t: float) -> int | None:
        """The path camera rendered at time t (the nearest frame, clamped to the path); None
        without a path."""
        if not self.cameras:
            return None
        return int(np.clip(round((float(t) - self.t0) * self.fps), 0, len(self.cameras) - 1))


_CONTEXTS: "weakref.WeakKeyDictionary[Any, PreviewContext]" = weakref.WeakKeyDictionary()


def bind_context(layer: Any, context: PreviewContext) -> Any:
    """Record the context `layer` is previewed in (weakly: it goes with the layer) -> layer."""
    _CONTEXTS[layer] = context
    return layer


def context_of(layer: Any) -> PreviewContext | None:
    """The context recorded for `layer` (by `preview_controls` or `bind_context`), if any."""
    try:
        return _CONTEXTS.get(layer)
    except TypeError:  # a layer that cannot be weakly referenced was never bound
        return None


ItemAdapter = Callable[[Any, float, "PreviewContext | None"], list]

ITEM_ADAPTERS: list[tuple[type, ItemAdapter]] = []
"""(layer type, items(layer, t, context) -> [PreviewItem]) for layers without preview();
filled by the rooms' `viewers.previews.ROOM` (loaded at the end of this module)."""


def _item_adapter(layer: Any) -> ItemAdapter | None:
    for cls, adapter in ITEM_ADAPTERS:
        if isinstance(layer, cls):
            return adapter
    return None


def preview_items(layer: Any, t: float, *, context: PreviewContext | None = None) -> list[PreviewItem]:
    """What `layer` shows at time t: its `preview(t)` if it has one, else an adapter's, else nothing.

    context: for adapters, before the one recorded for the layer (`context_of`)."""
    name = getattr(layer, "name", type(layer).__name__)
    fn = getattr(layer, "preview", None)
    if fn is not None:
        items = list(fn(float(t)))
    else:
        adapter = _item_adapter(layer)
        if adapter is None:
            return []
        items = list(adapter(layer, float(t), context if context is not None else context_of(layer)))
    names = [it.name for it in items]
    if len(set(names)) != len(names):
        raise ConfigError(f"{name}.preview: duplicate item names {names}")
    for it in items:
        if not isinstance(it, PreviewItem):
            raise ConfigError(f"{name}.preview: expected PreviewItem, got {type(it).__name__}")
    return items


def has_preview(layer: Any) -> bool:
    """Whether `layer` shows items: its own preview(t), or an item adapter for its type."""
    return callable(getattr(layer, "preview", None)) or _item_adapter(layer) is not None


# --- controls for spine layers that predate the protocol -------------------------------------
FOG_VISIBILITY_RANGE_M = (5.0, 500.0)
"""Slider range of fog visibility: from a pea-souper to a light haze over a street."""


def fog_controls(layer: FogLayer, *, scene, cameras: Sequence, seed: int) -> list[Control]:
    """Visibility slider for fog and smog: rebuilding is a new (cheap) FogLayer."""
    cfg = layer.config
    sigma = layer.medium.sigma
    lo, hi = FOG_VISIBILITY_RANGE_M
    vis = KOSCHMIEDER / sigma if sigma > 0 else hi  # zero density: the clearest the slider offers
    hi = max(hi, vis)
    lo = min(lo, vis)

    def rebuild(v: float):
        return dataclasses.replace(cfg, visibility_m=float(v), density_per_m=None).prepare(scene, cameras, seed=seed)

    return [Control("visibility_m", lo, hi, vis, rebuild)]


CONTROL_ADAPTERS: list[tuple[type, Callable[..., list[Control]]]] = [
    (FogLayer, fog_controls),
]
"""(layer type, controls(layer, scene=, cameras=, seed=)) for layers without preview_controls."""


def preview_controls(layer: Any, *, scene, cameras: Sequence, seed: int) -> list[Control]:
    """The layer's own `preview_controls()`, else an adapter's, else none. Records the context
    (scene, cameras, seed) for the layer's item adapter (`bind_context`)."""
    if _item_adapter(layer) is not None and getattr(layer, "preview", None) is None:
        bind_context(layer, PreviewContext(scene, tuple(cameras), seed))
    fn = getattr(layer, "preview_controls", None)
    if fn is not None:
        controls = list(fn())
    else:
        controls = []
        for cls, adapter in CONTROL_ADAPTERS:
            if isinstance(layer, cls):
                controls = adapter(layer, scene=scene, cameras=cameras, seed=seed)
                break
    names = [c.name for c in controls]
    if len(set(names)) != len(names):
        raise ConfigError(f"{getattr(layer, 'name', '?')}.preview_controls: duplicate names {names}")
    return controls


def slider_range(lo: float, hi: float, value: float) -> tuple[float, float]:
    """A slider range that holds the layer's current value."""
    return min(lo, value), max(hi, value)


# The weather rooms' adapters (`viewers.previews.ROOM`) register themselves in ITEM_ADAPTERS and
# CONTROL_ADAPTERS. Last, because they build PreviewItems and Controls from this module.
from . import previews  # noqa: E402

previews.load()
