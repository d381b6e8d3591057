"""The snow room's numpy twins: each fused kernel's plain definition, which the tests compare it
with (gsplat's `_torch_impl` habit). Nothing in the render path calls these.

| twin | the fast path it defines |
|---|---|
| `cone_rays` | `snow_cover.cone_rays` (`_snow_kernels.cone_rays_kernel`) |
| `interpolate_corners` | `snow._interpolate_corners` (`_snow_kernels.interpolate_corners_kernel`; float32 corners) |
| `scale_rows_by_face` | the restyle in `SnowLayer.shade_surface` (`_snow_kernels.scale_rows_by_face`; `Restyle.ratio`'s per-face ratio) |
"""
from __future__ import annotations

import numpy as np

from ...geometry.sampling import cone_directions
from ...rays import spawn_ray


def cone_rays(points, normals, axis, half_angle_rad, k, phase) -> tuple[np.ndarray, np.ndarray]:
    """`cone_rays` by its definition: `cone_directions`, each point repeated k times, `spawn_ray`."""
    d = cone_directions(axis, half_angle_rad, k, phase).reshape(-1, 3)
    p = np.repeat(np.asarray(points, np.float32), k, axis=0)
    nn = np.repeat(np.asarray(normals, np.float32), k, axis=0)
    return spawn_ray(p, nn, d), d


def interpolate_corners(corners: np.ndarray, hits) -> np.ndarray:
    """Barycentric interpolation of per-corner values (F, 3, C) at hits (local faces) -> (N, C):
    the definition of `_snow_kernels.interpolate_corners_kernel`, bit for bit for float32
    corners (the kernel's only input: it computes in float32, this in numpy's promotion)."""
    c = corners[np.maximum(hits.face, 0)]
    u, v = hits.bary[:, 0:1], hits.bary[:, 1:2]
    return (c[:, 0] + u * (c[:, 1] - c[:, 0]) + v * (c[:, 2] - c[:, 0])).astype(np.float32)


def scale_rows_by_face(rgb: np.ndarray, sel: np.ndarray, face: np.ndarray, table: np.ndarray) -> np.ndarray:
    """`_snow_kernels.scale_rows_by_face` by its definition: a copy of rgb with rows sel scaled by
    their face's row of table (gather, product, scatter)."""
    out = np.array(rgb, copy=True)
    out[sel] *= table[face[sel]]
    return out
