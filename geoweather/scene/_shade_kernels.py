"""Fused numba kernels for `MeshAppearance.shade`; `appearance.lambert` (numpy) is their reference.

One pass does what lambert's numpy steps do in six (facing flip, n.l, hemispherical ambient,
albedo gather, shadow-ray origins as `spawn_ray` makes them), and a second adds the visible sun.
Shadow rays themselves still go through the Tracer (Embree). Measured in `geoweather bench
--only frame` (the demo frame's shade stage).
"""
from __future__ import annotations

import numpy as np

from ..conventions import RAY_OFFSET_FACTOR
from ..jit import numba

_OFFSET = np.float32(RAY_OFFSET_FACTOR)


@numba.njit(parallel=True, cache=True)
def lambert_prep(face, normal, dirs, points, face_albedo, sun, up, sky_avg, ground, offset,
                 n_out, cos_out, base_out, org_out):
    """Per ray: facing normal, n.l, albedo x ambient, and the shadow ray's origin (spawn_ray)."""
    for i in numba.prange(face.shape[0]):
        s = normal[i, 0] * dirs[i, 0] + normal[i, 1] * dirs[i, 1] + normal[i, 2] * dirs[i, 2]
        flip = np.float32(-1.0) if s > 0 else np.float32(1.0)
        nx, ny, nz = normal[i, 0] * flip, normal[i, 1] * flip, normal[i, 2] * flip
        n_out[i, 0], n_out[i, 1], n_out[i, 2] = nx, ny, nz
        c = nx * sun[0] + ny * sun[1] + nz * sun[2]
        cos_out[i] = c
        w = np.float32(0.5) + np.float32(0.5) * (nx * up[0] + ny * up[1] + nz * up[2])
        f = face[i] if face[i] >= 0 else 0
        for k in range(3):
            base_out[i, k] = face_albedo[f, k] * (sky_avg[k] * w + ground[k] * (np.float32(1.0) - w))
        a = max(max(abs(points[i, 0]), abs(points[i, 1])), abs(points[i, 2]))
        scale = max(a, np.float32(1.0)) * offset
        side = np.float32(-1.0) if c < 0 else np.float32(1.0)
        org_out[i, 0] = points[i, 0] + nx * (side * scale)
        org_out[i, 1] = points[i, 1] + ny * (side * scale)
        org_out[i, 2] = points[i, 2] + nz * (side * scale)


@numba.njit(parallel=True, cache=True)
def lambert_finish(base, face, face_albedo, cos, vis, irradiance):
    """base += albedo x irradiance x max(n.l, 0) x visibility, in place."""
    for i in numba.prange(base.shape[0]):
        c = cos[i] * vis[i]
        if c > 0:
            f = face[i] if face[i] >= 0 else 0
            for k in range(3):
                base[i, k] += face_albedo[f, k] * (irradiance[k] * c)
