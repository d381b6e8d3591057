"""Fused numba kernels for `MeshAppearance.shade` and the sky; `appearance.lambert` and
`Sky.radiance` (numpy) are their references.

One pass does what lambert's numpy steps do in six (facing flip, n.l, hemispherical ambient,
albedo gather, shadow-ray origins as `spawn_ray` makes them), and a second adds the visible sun.
Shadow rays themselves still go through the Tracer (Embree). The same first pass answers a ray
that missed with the sky (`Sky.radiance`, inlined) and leaves a ray whose radiance the caller
already knows (a secondary ray that reuses the frame's shading) as it is, so that secondary rays
need no gathers of their hits nor scatters of the sky. Measured in `geoweather bench --only
frame` (the demo frame's shade stage) and `--only flood` (flood/interface).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from ..conventions import RAY_OFFSET_FACTOR
from ..jit import numba

_OFFSET = np.float32(RAY_OFFSET_FACTOR)


# --- the kernels' structured arguments (namedtuples of arrays and scalars, which numba reads as
# tuples: unpacked on entry, the loops compile as with separate arguments) ----------------------
SkyConstants = namedtuple("SkyConstants", "up zen hor gnd sun cos_r sun_rgb")
"""A `Sky` as its kernels read it: the scene's up, the zenith, horizon and ground colours, the
sun's direction (3,) float32, the sun disk's cos(angular radius) float64 and its irradiance
(3,) float32."""
ShadeHits = namedtuple("ShadeHits", "face normal dirs points known")
"""The rays' hits: face (N,) int (< 0: a miss), normal, dirs, points (N, 3) float32, known (N,)
bool (or 0 rows: none) for rays whose radiance the caller already has."""
ShadeLight = namedtuple("ShadeLight", "face_albedo sun sky_avg ground")
"""Lambert's light: face_albedo (F, 3), the sun's direction, the sky's mean and the ground's
colour (3,) float32 (the hemispherical ambient)."""


def sky_constants(sky, up) -> SkyConstants:
    """`SkyConstants` for a `Sky` and the scene's up (3,): float32 colours and directions, and
    the sun disk's cos(angular radius) as float64 (as `Sky.radiance` forms it)."""
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    cos_r = float(np.cos(np.radians(sky.sun.angular_radius_deg)))
    return SkyConstants(f32(up), f32(sky.zenith), f32(sky.horizon), f32(sky.ground), f32(sky.sun.dir), cos_r,
                        f32(sky.sun.irradiance))


@numba.njit(cache=True, inline="always")
def _sky_one(dx, dy, dz, sky, out, i):
    """`Sky.radiance` of one unit direction into out[i] (sky: `SkyConstants`): the same float32
    gradient and ground blend, and the sun disk in float64 like numpy's promotion by the float64
    cos_r."""
    up, zen, hor, gnd, sun, cos_r, sun_rgb = sky
    e = dx * up[0] + dy * up[1] + dz * up[2]  # sine of the elevation
    a = np.sqrt(min(max(e, np.float32(0.0)), np.float32(1.0)))
    below = min(max(-e * np.float32(8.0), np.float32(0.0)), np.float32(1.0))
    cs = dx * sun[0] + dy * sun[1] + dz * sun[2]
    disk = min(max((np.float64(cs) - cos_r) / (1.0 - cos_r) * 4.0, 0.0), 1.0)  # soft-edged disk
    c = min(max(cs, np.float32(0.0)), np.float32(1.0))
    c2 = c * c
    c4 = c2 * c2
    c8 = c4 * c4
    c16 = c8 * c8
    c32 = c16 * c16
    glow = np.float32(0.25) * (c32 * c32)
    sun_w = disk * 8.0 + np.float64(glow) if e > 0 else 0.0
    for k in range(3):
        sky = hor[k] * (np.float32(1.0) - a) + zen[k] * a
        base = sky * (np.float32(1.0) - below) + gnd[k] * below
        out[i, k] = np.float32(np.float64(base) + sun_w * np.float64(sun_rgb[k]))


@numba.njit(parallel=True, cache=True)
def sky_radiance(dirs, sky, out):
    """`Sky.radiance` for unit dirs (N, 3) float32 and sky `SkyConstants` -> out (N, 3) float32."""
    for i in numba.prange(dirs.shape[0]):
        _sky_one(dirs[i, 0], dirs[i, 1], dirs[i, 2], sky, out, i)


@numba.njit(parallel=True, cache=True)
def lambert_prep(hits, light, sky, offset, cos_out, base_out, org_out):
    """Per ray (`ShadeHits`): n.l (of the facing normal), albedo x ambient (`ShadeLight`), and
    the shadow ray's origin (spawn_ray, offset factor `offset`); the sky (`SkyConstants`) for a
    miss (face < 0); nothing for a ray marked `known`. Into cos_out (N,) (-1: no shadow ray),
    base_out (N, 3) and org_out (N, 3), float32: outputs stay separate arguments (`jit`: numba
    0.68 drops a parallel loop's writes into arrays unpacked from a tuple). (Computing the
    origins in `shadow_origins` for the sun-facing rays only instead was measured no faster.)"""
    face, normal, dirs, points, known = hits
    face_albedo, sun, sky_avg, ground = light
    up = sky.up
    has_known = known.shape[0] > 0
    for i in numba.prange(face.shape[0]):
        if has_known and known[i]:  # the caller's radiance stands
            cos_out[i] = np.float32(-1.0)
            continue
        if face[i] < 0:  # a miss sees the sky, and casts no shadow ray
            _sky_one(dirs[i, 0], dirs[i, 1], dirs[i, 2], sky, base_out, i)
            cos_out[i] = np.float32(-1.0)
            continue
        s = normal[i, 0] * dirs[i, 0] + normal[i, 1] * dirs[i, 1] + normal[i, 2] * dirs[i, 2]
        flip = np.float32(-1.0) if s > 0 else np.float32(1.0)  # two-sided: face the ray
        nx, ny, nz = normal[i, 0] * flip, normal[i, 1] * flip, normal[i, 2] * flip
        c = nx * sun[0] + ny * sun[1] + nz * sun[2]
        cos_out[i] = c
        w = np.float32(0.5) + np.float32(0.5) * (nx * up[0] + ny * up[1] + nz * up[2])
        f = face[i]
        for k in range(3):
            base_out[i, k] = face_albedo[f, k] * (sky_avg[k] * w + ground[k] * (np.float32(1.0) - w))
        a = max(max(abs(points[i, 0]), abs(points[i, 1])), abs(points[i, 2]))
        scale = max(a, np.float32(1.0)) * offset
        side = np.float32(-1.0) if c < 0 else np.float32(1.0)
        org_out[i, 0] = points[i, 0] + nx * (side * scale)
        org_out[i, 1] = points[i, 1] + ny * (side * scale)
        org_out[i, 2] = points[i, 2] + nz * (side * scale)


@numba.njit(parallel=True, cache=True)
def shadow_origins(idx, org, out):
    """out (K, 3) <- org[idx]: the shadow rays' origins of the K rays facing the sun."""
    for j in numba.prange(idx.shape[0]):
        for k in range(3):
            out[j, k] = org[idx[j], k]


@numba.njit(parallel=True, cache=True)
def lambert_finish(base, face, face_albedo, cos, idx, occluded, irradiance):
    """base += albedo x irradiance x n.l at the rays idx (K,) that faced the sun and whose
    shadow ray was not occluded (K,) bool, in place (every other ray gets no sun)."""
    for j in numba.prange(idx.shape[0]):
        if occluded[j]:
            continue
        i = idx[j]
        c = cos[i]
        f = face[i]
        for k in range(3):
            base[i, k] += face_albedo[f, k] * (irradiance[k] * c)
