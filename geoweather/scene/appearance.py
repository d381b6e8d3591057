"""Scene appearance models: what colour a surface hit has, before any weather.

An appearance (`contracts.Appearance`) has `shade(tracer, origins, dirs, hits) -> (N, 3)` linear radiance toward each
ray's origin and `albedo(hits) -> (N, 3)` for weathers that need the surface colour. `hits` may
include misses (face -1): return finite values there (the tracer replaces them with sky) and
cast no secondary rays for them.
"""
from __future__ import annotations

import numpy as np

from ..contracts import Appearance, RayQueries
from ..physics.vec import dot, dot_rows
from ..rays import Hits, spawn_ray

__all__ = ["Appearance", "MeshAppearance", "facing", "lambert"]


def facing(normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Flip unit normals (N, 3) to face against the rays dirs (N, 3): two-sided surfaces."""
    s = dot_rows(normals, dirs)
    return normals * np.where(s > 0, np.float32(-1), np.float32(1))[:, None]


class MeshAppearance:
    """Per-face albedo, lit by the sun (with Embree shadow rays) and a hemispherical sky.

    face_albedo: (F, 3) float32 linear RGB of the scene mesh's faces.
    """

    def __init__(self, face_albedo: np.ndarray, *, shadows: bool = True, fused: bool = True):
        self.face_albedo = np.ascontiguousarray(face_albedo, dtype=np.float32)
        self.shadows = shadows
        self.fused = fused
        """Use the fused numba kernels (scene/_shade_kernels.py); False: the numpy `lambert`."""

    def albedo(self, hits: Hits) -> np.ndarray:
        return self.face_albedo[np.maximum(hits.face, 0)]

    def shade(self, tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
        if self.fused_sky:
            return self.shade_sky(tracer, dirs, hits)
        n = facing(hits.normal, dirs)
        return lambert(tracer, hits.point, n, self.albedo(hits), shadows=self.shadows)

    @property
    def fused_sky(self) -> bool:
        """Whether `shade_sky` (the fused kernels) serves this appearance."""
        return self.fused and self.shadows and len(self.face_albedo) > 0

    def shade_sky(self, tracer: RayQueries, dirs: np.ndarray, hits: Hits, *, out: np.ndarray | None = None,
                  known: np.ndarray | None = None) -> np.ndarray:
        """`lambert` in two fused passes around the Embree shadow rays (same arithmetic), with
        the sky (`Sky.radiance`) where a ray missed, and rays marked `known` (N,) bool left as
        `out` (N, 3) float32 holds them (radiance the caller already has). -> out."""
        from ._shade_kernels import (_OFFSET, ShadeHits, ShadeLight, lambert_finish, lambert_prep,
                                     shadow_origins, sky_constants)

        sky = tracer.scene.sky
        n = len(hits)
        f32 = np.float32
        out = np.empty((n, 3), f32) if out is None else out
        cos = np.empty(n, f32)
        org = np.empty((n, 3), f32)
        sky_avg = (0.5 * (np.asarray(sky.zenith, f32) + np.asarray(sky.horizon, f32))).astype(f32)
        known = np.zeros(0, np.bool_) if known is None else np.ascontiguousarray(known, np.bool_)
        rays = ShadeHits(hits.face, hits.normal, np.ascontiguousarray(dirs, f32), hits.point, known)
        lambert_prep(rays, ShadeLight(self.face_albedo, sky.sun.dir, sky_avg, np.asarray(sky.ground, f32)),
                     sky_constants(sky, tracer.scene.up), _OFFSET, cos, out, org)
        idx = np.flatnonzero(cos > 0)  # only surfaces facing the sun cast shadow rays
        if len(idx):
            o_sh = np.empty((len(idx), 3), f32)
            shadow_origins(idx, org, o_sh)
            occ = tracer.occluded(o_sh, np.broadcast_to(sky.sun.dir, (len(idx), 3)))
            lambert_finish(out, hits.face, self.face_albedo, cos, idx, np.ascontiguousarray(occ, np.bool_),
                           np.asarray(sky.sun.irradiance, f32))
        return out


def lambert(tracer: RayQueries, points: np.ndarray, normals: np.ndarray, albedo: np.ndarray, *, shadows: bool = True) -> np.ndarray:
    """albedo x (sun x n.l x visibility + sky ambient). points, normals (facing), albedo: (N, 3)."""
    sky = tracer.scene.sky
    up = tracer.scene.up
    l = sky.sun.dir
    cos = dot(normals, l)
    lit = cos > 0  # only surfaces facing the sun cast shadow rays (misses have normal 0)
    vis = np.zeros(len(points), np.float32)
    if lit.any():
        if shadows:
            idx = np.flatnonzero(lit)
            ldir = np.broadcast_to(l, (len(idx), 3))
            o = spawn_ray(points[idx], normals[idx], ldir)
            vis[idx] = ~tracer.occluded(o, ldir)
        else:
            vis[lit] = 1.0
    direct = (np.maximum(cos, 0) * vis)[:, None] * np.asarray(sky.sun.irradiance, np.float32)
    return (albedo * (direct + sky.ambient(normals, up))).astype(np.float32)


class TexturedAppearance(MeshAppearance):
    """MeshAppearance whose albedo is a texture: each hit's UV is its face's vertex UVs mixed by
    the hit's barycentrics, and the texture is looked up bilinearly there (wrapping, as glTF's
    default sampler and OBJ viewers do). Shading is `lambert` on that albedo (the fused kernels
    read one albedo per face, so they do not serve textures).

    face_uv: (F, 3, 2) float32 UVs of each face's corners (v = 0 at the image's bottom row);
    texture: (H, W, 3) float32 linear RGB; face_albedo: (F, 3) per-face colour for weathers that
    ask per face (snow's restyle statistics) — default: the texture at each face's centroid UV.
    """

    def __init__(self, face_uv: np.ndarray, texture: np.ndarray, *, face_albedo: np.ndarray | None = None,
                 shadows: bool = True):
        self.face_uv = np.ascontiguousarray(face_uv, dtype=np.float32).reshape(-1, 3, 2)
        self.texture = np.ascontiguousarray(texture, dtype=np.float32)
        if face_albedo is None:
            face_albedo = sample_bilinear(self.texture, self.face_uv.mean(1))
        super().__init__(face_albedo, shadows=shadows, fused=False)

    @property
    def fused_sky(self) -> bool:
        return False

    def albedo(self, hits: Hits) -> np.ndarray:
        f = np.maximum(hits.face, 0)
        if len(self.face_uv) == 0:
            return np.zeros((len(f), 3), np.float32)
        uv = self.face_uv[f]
        b = np.asarray(hits.bary, np.float32)
        # Embree's barycentrics: point = (1 - u - v) p0 + u p1 + v p2.
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], 1).astype(np.float32)
        return sample_bilinear(self.texture, np.einsum("nk,nkc->nc", w, uv))


def sample_bilinear(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of texture (H, W, 3) at uv (N, 2) (u right, v up, both wrapping at 1)
    -> (N, 3) float32. Texel centres sit at ((i + 0.5) / W, 1 - (j + 0.5) / H)."""
    h, w = texture.shape[:2]
    uv = np.asarray(uv, np.float64)
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = np.mod(1.0 - uv[:, 1], 1.0) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    x1, y1 = np.mod(x0 + 1, w), np.mod(y0 + 1, h)
    x0, y0 = np.mod(x0, w), np.mod(y0, h)
    t = texture
    out = (t[y0, x0] * (1 - fx) * (1 - fy) + t[y0, x1] * fx * (1 - fy) + t[y1, x0] * (1 - fx) * fy + t[y1, x1] * fx * fy)
    return out.astype(np.float32)
