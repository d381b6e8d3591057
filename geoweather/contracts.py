"""Plain types and protocols shared by the weathers and the renderer; neither owns them.

`weather/` and `render/` both import this module and never each other's internals for a type:
a weather hook is typed against `RayQueries` (what it may ask of the frame's tracer) and
`FrameBuffers` / `FrameContext` (what it may read and edit of the frame), and `prepare` against
`SceneView` (what it may read of a scene), so no lower floor names an upper one, not even in a
type hint. `render.tracer.Tracer` is the one `RayQueries`; `scene.Scene` is the one `SceneView`;
`scene.appearance.MeshAppearance` and `scene.field_scene.FieldAppearance` are `Appearance`s.

Everything here is a frozen dataclass of arrays or a `typing.Protocol`: no behaviour beyond a
few accessors, and no import of geoweather at all (a leaf, as DESIGN.md draws it): the ray
queries' results and the camera are the protocols `HitsView` and `CameraView`, which
`rays.Hits` and `cameras.Camera` satisfy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np


# --- what the rays and the camera are, as far as a weather reads them -----------------------------
class HitsView(Protocol):
    """Closest hits of N rays (`rays.Hits`): misses have t = inf, face = -1, normal = 0.

    t (N,) float32; face (N,) int64; bary (N, 2) float32; normal (N, 3) float32 unit geometric
    normal; point (N, 3) float32; hit (N,) bool; take(idx) the hits at a mask or ids (a copy)."""

    t: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    point: np.ndarray

    @property
    def hit(self) -> np.ndarray: ...

    def __len__(self) -> int: ...

    def take(self, idx: np.ndarray) -> "HitsView": ...


class CameraView(Protocol):
    """A pinhole camera (`cameras.Camera`): OpenCV axes, camera-to-world c2w (4, 4), pixel centres
    at +0.5. rays() -> origin (3,) float32 and unit dirs (H, W, 3) float32; pixel_dirs(px, py)
    -> (N, 3) unit dirs through pixel coordinates px, py (N,)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    c2w: np.ndarray

    @property
    def origin(self) -> np.ndarray: ...

    def rays(self) -> tuple[np.ndarray, np.ndarray]: ...

    def pixel_dirs(self, px: np.ndarray, py: np.ndarray) -> np.ndarray: ...

    def resized(self, width: int, height: int) -> "CameraView": ...


# --- what a weather may ask of the rays --------------------------------------------------------
class Medium:
    """A participating medium: `attenuate` maps radiance arriving over each segment to what
    reaches the segment's start. origins (N, 3), dirs (N, 3) unit, dist (N,) metres (inf: sky)."""

    def optical_depth(self, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def attenuate(self, radiance: np.ndarray, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def breaks(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(N, k) distances along each ray where this medium's extinction changes abruptly (a
        layer's top, a clear-beyond distance), for compositing it with other media
        (`physics.media.composite_media`); inf where none. The medium also needs `color`."""
        return np.zeros((len(dirs), 0))


class Intersector(Protocol):
    """Closest-hit and occlusion queries over a mesh (`rays.RayCaster`, or a tracer)."""

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, *, tmax: float | np.ndarray = np.inf) -> HitsView:
        """origins (N, 3) or (3,), dirs (N, 3) unit float32 -> closest hits."""
        ...

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, *, tmax: float | np.ndarray = np.inf) -> np.ndarray:
        """-> (N,) bool: whether anything lies along each ray before tmax."""
        ...


class SunModel(Protocol):
    @property
    def dir(self) -> np.ndarray:
        """(3,) float32 unit vector toward the sun."""
        ...

    irradiance: tuple[float, float, float]
    angular_radius_deg: float


class SkyModel(Protocol):
    """The sky a scene is lit by (`scene.sky.Sky`)."""

    zenith: tuple[float, float, float]
    horizon: tuple[float, float, float]
    ground: tuple[float, float, float]
    sun: SunModel

    def radiance(self, dirs: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Sky radiance (N, 3) float32 along unit dirs (N, 3): the numpy reference."""
        ...

    def radiance_fast(self, dirs: np.ndarray, up: np.ndarray) -> np.ndarray:
        """`radiance` through the sky's own numba kernel (within float32 rounding of it)."""
        ...

    def ambient(self, normals: np.ndarray, up: np.ndarray) -> np.ndarray:
        ...


class Appearance(Protocol):
    """What colour a surface hit has, before any weather.

    `shade(tracer, origins, dirs, hits) -> (N, 3)` linear radiance toward each ray's origin and
    `albedo(hits) -> (N, 3)` the surface colour. `hits` may include misses (face -1): return
    finite values there (the tracer replaces them with sky) and cast no secondary rays for them.
    `fused_sky`: whether the appearance is also a `FusedAppearance` whose `shade_sky` serves
    every ray; False: the tracer shades through `shade` and fills misses with the sky itself.
    """

    @property
    def fused_sky(self) -> bool: ...

    def shade(self, tracer: "RayQueries", origins: np.ndarray, dirs: np.ndarray, hits: HitsView) -> np.ndarray: ...

    def albedo(self, hits: HitsView) -> np.ndarray: ...


class FusedAppearance(Appearance, Protocol):
    """An appearance with one fused pass (`scene.appearance.MeshAppearance`): `shade_sky` shades
    every hit, answers misses with the sky and leaves rays marked `known` (N,) bool as `out`
    (N, 3) float32 holds them. The tracer calls it only when `fused_sky` is True."""

    def shade_sky(self, tracer: "RayQueries", dirs: np.ndarray, hits: HitsView, *, out: np.ndarray | None = None,
                  known: np.ndarray | None = None) -> np.ndarray: ...


class MirroredAppearance(Appearance, Protocol):
    """An appearance that can render the scene from a camera mirrored in a plane (a splat:
    `scene.splat_scene.SplatAppearance`). Optional: a weather asks for it with
    `getattr(appearance, "mirrored_view", None)`.

    `mirrored_view(tracer, camera, normal, offset)` -> ray queries to trace the plane's
    reflection rays through: `tracer`'s, with the rays that leave the plane n.x = offset (normal
    (3,) unit, toward the open side) upward shaded from the scene seen by `camera` mirrored in
    it (for calm planar water the reflected view is exactly that render), the others as
    `tracer` shades them."""

    def mirrored_view(self, tracer: "RayQueries", camera: CameraView, normal: np.ndarray, offset: float) -> "RayQueries": ...


class SceneView(Protocol):
    """What a weather and the renderer read of a scene (`scene.Scene` builds it).

    vertices (V, 3) float32 metres; faces (F, 3) int64; face_labels (F,) uint8; bounds (2, 3);
    up (3,) unit; caster answers ray queries over the scene mesh alone; ground_reference: what
    z = 0 is ("floor", "tabletop" where it is a table top below the cameras, or "lowest_surface"
    where the scene has no ground below its cameras). A scene may also have `seen_table`: (K, 3)
    the outline at z = 0 of the table top its capture's own points show (convex), or None, and
    `seen_table_points`: (N, 3) those points (read both with getattr: a scene without them has none)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray
    appearance: Appearance
    sky: SkyModel
    up: np.ndarray
    backend: str

    @property
    def n_faces(self) -> int: ...

    @property
    def bounds(self) -> np.ndarray: ...

    @property
    def ground_reference(self) -> str: ...

    @property
    def caster(self) -> Intersector: ...


class RayQueries(Intersector, Protocol):
    """The ray questions a weather may ask of the frame: the scene plus every weather's
    geometry, surface layers and media (`render.tracer.Tracer`).

    intersect / occluded: Embree over the weathered scene; shade_hits: radiance leaving each hit
    toward its ray's origin (sky where it missed), no media; attenuate: radiance after every
    medium along segments; radiance: trace, shade and attenuate (the secondary-ray workhorse).
    """

    scene: SceneView
    media: list[Medium]

    def labels_of(self, hits: HitsView) -> np.ndarray: ...

    def sky(self, dirs: np.ndarray) -> np.ndarray: ...

    def albedo(self, hits: HitsView) -> np.ndarray: ...

    def shade_hits(self, origins: np.ndarray, dirs: np.ndarray, hits: HitsView, *,
                   known: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray: ...

    def attenuate(self, rgb: np.ndarray, origins: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray: ...

    def radiance(self, origins: np.ndarray, dirs: np.ndarray, *, tmax: float | np.ndarray = np.inf) -> tuple[np.ndarray, HitsView]: ...


# --- what a weather hands the renderer -----------------------------------------------------------
@dataclass(frozen=True)
class ExtraGeometry:
    """A mesh a weather adds to the scene for ray queries.

    vertices (V, 3) float32, faces (F, 3) int; label: class id of all its faces; shade(tracer,
    origins, dirs, hits) -> (N, 3) radiance for hits on these faces (hits.face is local to this
    geometry), and albedo(hits) -> (N, 3). origins (N, 3) may be a read-only broadcast view
    (stride 0: a camera's one origin, not gathered per ray): read it, never write it.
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


# --- the frame a hook reads and edits --------------------------------------------------------------
@dataclass(frozen=True)
class FrontLayer:
    """A translucent layer in front of what some pixels' rgb and depth show (a splat's faint
    Gaussians over the sky): idx (K,) pixel ids; color (K, 3) its premultiplied linear radiance,
    already inside those pixels' rgb (rgb = color + (1 - alpha) background); alpha (K,) in
    (0, 1/2); depth (K,) its distance along the ray. The media stage fogs it at its own depth and
    the background at the pixel's (`Tracer.attenuate_over`), instead of the whole pixel at the
    background's distance, which turned faint Gaussians into fog."""

    idx: np.ndarray
    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray


@dataclass
class FrameBuffers:
    """Flat per-ray buffers of the primary rays at the supersampled resolution (h, w).

    origins: (N, 3) float32 (a broadcast view when all rays share the camera centre); dirs:
    (N, 3) float32 unit; hits: closest hits on the (weathered) scene; rgb: (N, 3) radiance at
    the first surface/interface, before camera-segment media; depth: (N,) distance to what the
    pixel shows; labels: (N,) uint8; media_dist: (N,) length of the camera segment that the
    scene's media apply to (defaults to depth; an interface may shorten it, e.g. under water);
    masks: name -> (N,) float32 coverage.
    """

    h: int
    w: int
    origins: np.ndarray
    dirs: np.ndarray
    hits: HitsView
    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    media_dist: np.ndarray
    masks: dict[str, np.ndarray] = field(default_factory=dict)
    surface_rgb: np.ndarray | None = None
    """(N, 3) the radiance the primary shading gave: the array `rgb` was before any interface
    replaced it (an interface that edits `rgb` in place edits this too); secondary rays reuse it
    (the flood's `ScreenCache`). None: `rgb` is it."""
    front: FrontLayer | None = None
    """Pixels whose rgb holds a translucent layer in front of their depth (`FrontLayer`), as
    the primary view gave them; None: none."""

    @property
    def n(self) -> int:
        return self.h * self.w

    def mask(self, name: str) -> np.ndarray:
        """The named coverage mask, created (zeros) on first use."""
        if name not in self.masks:
            self.masks[name] = np.zeros(self.n, np.float32)
        return self.masks[name]


@dataclass(frozen=True)
class AARequest:
    """What an interface asks the compositor's anti-aliasing stage to resample (returned by
    `WeatherLayer.apply_interface`): score (N,) float32 per pixel of the frame's buffers (its
    need for more samples; 0: none), of which the up to `budget` highest above `min_score` get a
    regular k x k grid of sub-pixel rays, each traced through all of the frame's stages."""

    score: np.ndarray
    budget: int
    k: int
    min_score: float = 0.0


@dataclass(frozen=True)
class SubSamples:
    """The buffers being rendered are the k x k sub-samples of some pixels of `parent` (the
    compositor's anti-aliasing stage): pixels (M,) flat ids into `parent`; the buffers are an
    image of h = k rows by w = M k columns, pixel p's k x k tile at columns p k .. p k + k - 1
    (row-major: ray r (M k) + p k + c is sub-sample (r, c) of pixel p); each covers 1/k of a
    pixel on each axis."""

    pixels: np.ndarray
    k: int
    parent: FrameBuffers


@dataclass(frozen=True)
class FrameContext:
    """What a hook may ask about the frame being rendered."""

    tracer: RayQueries
    camera: CameraView  # at the supersampled resolution of `buf`
    t: float
    seed: int
    frame_index: int
    camera_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World velocity of the camera centre, m/s (motion blur of streaks relative to the camera);
    part of the frame's inputs, like the camera itself (simulate derives it from the path)."""
    subsamples: SubSamples | None = None
    """Set when the buffers are the anti-aliasing stage's sub-samples of the frame's pixels;
    None for the frame's own buffers."""


__all__ = [
    "AARequest", "Appearance", "CameraView", "ExtraGeometry", "FrameBuffers", "FrameContext", "FusedAppearance", "HitsView", "Intersector", "Medium", "MirroredAppearance", "ParticleLayer",
    "ParticleSplats", "RayQueries", "SceneView", "SkyModel", "SubSamples", "SunModel",
]
