"""The weather plugin interface.

A weather is a frozen config dataclass (`WeatherConfig`) whose `prepare(scene, cameras, seed=)`
does the heavy once-per-scene work and returns a `WeatherLayer`, which the compositor applies to
every frame through these hooks, in this order (DESIGN.md, "Data flow of one frame"):

1. `geometry()`        extra meshes added to the frame's ray caster (snow cover), once.
2. `shade_surface()`   change how surface hits look (wetness, snow on faces) — every path,
                       primary and secondary.
3. `apply_interface()` replace what primary rays see where they cross an interface (water);
                       it traces and shades secondary rays through `ctx.tracer`.
4. `medium`            a participating medium applied to every path segment (fog, smog).
5. `particles()`       particles as 3D Gaussians (`ParticleSplats`), which render/ rasterizes
                       depth-tested against the frame and composites over it (rain, snow); or
                       an already rasterized `ParticleLayer`.

Every hook has a no-op default; a layer overrides what it needs. A layer holds the state its
`prepare` built (a water plane, a snow mesh); frames never mutate it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Sequence

import numpy as np

from ..config import typed

if TYPE_CHECKING:  # pragma: no cover
    from ..cameras import Camera
    from ..rays import Hits
    from ..render.frame import FrameBuffers
    from ..render.tracer import Tracer
    from ..scene import Scene


@dataclass(frozen=True)
class ExtraGeometry:
    """A mesh a weather adds to the scene for ray queries.

    vertices (V, 3) float32, faces (F, 3) int; label: class id of all its faces; shade(tracer,
    origins, dirs, hits) -> (N, 3) radiance for hits on these faces (hits.face is local to this
    geometry), and albedo(hits) -> (N, 3).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    label: int
    shade: Callable[..., np.ndarray]
    albedo: Callable[..., np.ndarray] | None = None


@dataclass(frozen=True)
class ParticleLayer:
    """Premultiplied colour (H, W, 3), alpha (H, W) and depth along the ray (H, W) of particles
    at the frame's (supersampled) resolution; already depth-tested against the scene."""

    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class ParticleSplats:
    """N particles as anisotropic 3D Gaussians in world metres, for render/ to rasterize.

    positions (N, 3) centres; scales (N, 3) standard deviations along the Gaussian's own axes;
    quats (N, 4) w-x-y-z rotations of those axes; opacity (N,) peak alpha; color (N, 3) linear.
    Particles nearer the camera than `PARTICLE_NEAR_M` are the rasterizer's to drop."""

    positions: np.ndarray
    scales: np.ndarray
    quats: np.ndarray
    opacity: np.ndarray
    color: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)


class Medium:
    """A participating medium: `attenuate` maps radiance arriving over each segment to what
    reaches the segment's start. origins (N, 3), dirs (N, 3) unit, dist (N,) metres (inf: sky)."""

    def optical_depth(self, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def attenuate(self, radiance: np.ndarray, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class WeatherLayer:
    """A weather prepared for one scene. Override the hooks you need."""

    name: str = "weather"
    medium: Medium | None = None

    def geometry(self) -> list[ExtraGeometry]:
        return []

    def shade_surface(self, tracer: "Tracer", origins: np.ndarray, dirs: np.ndarray, hits: "Hits", labels: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        return rgb

    def apply_interface(self, ctx: "FrameContext", buf: "FrameBuffers") -> None:
        return None

    def particles(self, ctx: "FrameContext", buf: "FrameBuffers") -> "ParticleSplats | ParticleLayer | None":
        return None

    def submerged(self, points: np.ndarray, t: float) -> np.ndarray | None:
        """(N,) bool: which world points (N, 3) lie inside this layer's water at time t (falling
        particles there are not drawn); None: the layer holds no water."""
        return None

    def describe(self) -> dict[str, Any]:
        """What the manifest records about this prepared layer (sizes, fitted values)."""
        return {}


@dataclass(frozen=True)
class FrameContext:
    """What a hook may ask about the frame being rendered."""

    tracer: "Tracer"
    camera: "Camera"  # at the supersampled resolution of `buf`
    t: float
    seed: int
    frame_index: int
    camera_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World velocity of the camera centre, m/s (motion blur of streaks relative to the camera);
    part of the frame's inputs, like the camera itself (simulate derives it from the path)."""


class WeatherConfig:
    """Mixin for weather config dataclasses: `name` keys the registry, the TOML and the CLI."""

    name: ClassVar[str] = ""

    def prepare(self, scene: "Scene", cameras: Sequence["Camera"], *, seed: int = 0) -> WeatherLayer:
        raise NotImplementedError


WEATHERS: dict[str, type] = {}
"""name -> config class, filled by `register`; the CLI and TOML loader read it."""


def register(cls: type) -> type:
    """Add a weather config to the registry; its fields get the one typed check of
    `config.typed` (bool is no number, NaN no value, lists of the declared length)."""
    if not cls.name:
        raise TypeError(f"{cls.__name__} has no name")
    typed(cls)
    WEATHERS[cls.name] = cls
    return cls
