"""The weather plugin interface.

A weather is a frozen config dataclass (`WeatherConfig`) whose `prepare(scene, cameras, seed=)`
does the heavy once-per-scene work and returns a `WeatherLayer`, which the compositor applies to
every frame through these hooks, in this order (DESIGN.md, "Data flow of one frame"):

1. `geometry()`        extra meshes added to the frame's ray caster (snow cover), once.
2. `shade_surface()`   change how surface hits look (wetness, snow on faces) — every path,
                       primary and secondary.
3. `apply_interface()` replace what primary rays see where they cross an interface (water);
                       it traces and shades secondary rays through `ctx.tracer`, and may return
                       an `AARequest`: the pixels it wants resampled, which the compositor's
                       anti-aliasing stage re-renders at k x k through every stage (with
                       `ctx.subsamples` set: then the buffers are those sub-samples).
4. `medium`            a participating medium applied to every path segment (fog, smog).
5. `particles()`       particles as 3D Gaussians (`ParticleSplats`), which render/ rasterizes
                       depth-tested against the frame and composites over it (rain, snow); or
                       an already rasterized `ParticleLayer`.

Every hook has a no-op default; a layer overrides what it needs. A layer holds the state its
`prepare` built (a water plane, a snow mesh); frames never mutate it.

The types the hooks are written against (`RayQueries`, `FrameBuffers`, `FrameContext`,
`SceneView`, `ExtraGeometry`, `Medium`, `ParticleSplats`) live in `geoweather.contracts`, below
both this package and render/; they are re-exported here for weathers' convenience.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Mapping, Sequence

import numpy as np

from ..config import typed
from ..contracts import AARequest, ExtraGeometry, FrameBuffers, FrameContext, Medium, ParticleLayer, ParticleSplats, RayQueries, SceneView

if TYPE_CHECKING:  # pragma: no cover
    from ..cameras import Camera
    from ..rays import Hits


class WeatherLayer:
    """A weather prepared for one scene. Override the hooks you need."""

    name: str = "weather"
    medium: Medium | None = None

    def geometry(self) -> list[ExtraGeometry]:
        return []

    def shade_surface(self, tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, hits: "Hits", labels: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        return rgb

    def apply_interface(self, ctx: FrameContext, buf: FrameBuffers) -> AARequest | None:
        return None

    def replaced_rays(self, origins: np.ndarray, dirs: np.ndarray, hits, t: float) -> np.ndarray | None:
        """(N,) bool: primary rays whose scene colour this layer's interface replaces whole (the
        water surface seen from the air: its colour is the reflection and the refracted ray's),
        which the renderer then need not shade; None: it replaces none. Asked where shading is
        not reused (the anti-aliasing stage's sub-samples)."""
        return None

    def interface_depth_labels(self, ctx: FrameContext, buf: FrameBuffers) -> None:
        """What `apply_interface` does to buf.depth and buf.labels, alone (the colour may be left
        as it is): the renderer asks it for the centre rays of even supersampling, which give a
        pixel's depth and label only. The default runs `apply_interface`, which is exact; a
        weather whose interface colour is costly (the flood's reflections) overrides it."""
        self.apply_interface(ctx, buf)

    def particles(self, ctx: FrameContext, buf: FrameBuffers | None) -> ParticleSplats | ParticleLayer | None:
        """buf: the frame's buffers after media; None on a splat scene, where the layer is asked
        before the primary pass (which sorts its Gaussians with the splat's) and a finished
        `ParticleLayer` is refused (it could not be depth-tested in that pass)."""
        return None

    def submerged(self, points: np.ndarray, t: float) -> np.ndarray | None:
        """(N,) bool: which world points (N, 3) lie inside this layer's water at time t (falling
        particles there are not drawn); None: the layer holds no water."""
        return None

    def water_ripples(self, points: np.ndarray, t: float, footprint_m: np.ndarray) -> np.ndarray | None:
        """(N, 3) float64 world gradient of the height of the ripples this layer raises on open
        water (another layer's: the flood's) at surface points (N, 3) at time t, tangent to the
        ground (the water's normal tilts by it), as pixels of footprint footprint_m (N,) metres
        on the water show them; None: this layer raises none."""
        return None

    def describe(self) -> dict[str, Any]:
        """What the manifest records about this prepared layer (sizes, fitted values)."""
        return {}

    def exports(self) -> list[tuple[Path, bytes]]:
        """Files this prepared layer's config asks for (the snow's cover mesh), encoded: [(path,
        bytes)]. Weathers write no files (io/ owns that): `render.prepare` writes them atomically."""
        return []


class WeatherConfig:
    """Mixin for weather config dataclasses: `name` keys the registry, the TOML and the CLI."""

    name: ClassVar[str] = ""

    def images_read(self) -> tuple[str, ...]:
        """Paths of the image files this config's `prepare` needs (the snow's style image).
        Weathers read no files (io/ owns formats): `render.prepare` decodes each and passes
        them as prepare(..., images={path: (H, W, 3) linear float32}). Default: none."""
        return ()

    def prepare(self, scene: SceneView, cameras: Sequence["Camera"], *, seed: int = 0,
                images: Mapping[str, np.ndarray] | None = None) -> WeatherLayer:
        """images: the decoded `images_read()` files, passed only when that is not empty (so a
        weather that reads no files may leave the keyword out of its own signature)."""
        raise NotImplementedError


WEATHERS: dict[str, type] = {}
"""name -> config class, filled by `register`; the CLI and TOML loader read it."""


NO_SURFACE_TO_SIZE = "the scene's metres are assumed but its cameras see no surface to size it to"
"""Why a default in metres stays on a scene of assumed scale (`assumed_view_distance`: None)."""


def assumed_view_distance(scene) -> tuple[bool, float | None]:
    """The gate of every default in metres chosen for a scene: (whether the scene's scale is
    assumed, `Scene.view_distance_m` where it is and the cameras see a surface, else None). A
    scene of known scale (or None, or a view without these attributes) keeps the metric defaults."""
    if scene is None or not getattr(scene, "scale_is_assumed", False):
        return False, None
    dist = getattr(scene, "view_distance_m", None)
    return True, (float(dist) if dist is not None and dist > 0 else None)


def shade_seen(tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, h, **kw) -> tuple[np.ndarray, np.ndarray]:
    """`tracer.shade_hits` (a `RayQueries`) and how far each ray's radiance comes from: its hit's
    distance, or, where a miss shows something past the mesh at a finite depth
    (`Tracer.shows_past_mesh`: a field run's outer shell), that depth. -> (radiance (N, 3),
    distance (N,): h.t itself where nothing past the mesh is shown, so mesh and splat scenes are
    as before). The one rule for every secondary ray: `Tracer.radiance` and the flood's rays."""
    seen_distance = getattr(tracer, "seen_distance", None)
    seen = h.t if seen_distance is None else seen_distance(h)
    if seen is h.t:
        return tracer.shade_hits(origins, dirs, h, **kw), h.t
    return tracer.shade_hits(origins, dirs, h, depth=seen, **kw), seen


def register(cls: type) -> type:
    """Add a weather config to the registry; its fields get the one typed check of
    `config.typed` (bool is no number, NaN no value, lists of the declared length)."""
    if not cls.name:
        raise TypeError(f"{cls.__name__} has no name")
    typed(cls)
    WEATHERS[cls.name] = cls
    return cls


__all__ = [
    "WEATHERS", "AARequest", "ExtraGeometry", "FrameBuffers", "FrameContext", "Medium", "ParticleLayer", "ParticleSplats",
    "RayQueries", "SceneView", "WeatherConfig", "WeatherLayer", "register",
]
