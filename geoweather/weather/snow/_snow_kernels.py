"""Numba kernel of the snow room: the fall-visibility rays (`snow_cover.cone_rays`; its plain
reference `_reference.cone_rays` is `geometry.sampling.cone_directions`, `np.repeat` and
`rays.spawn_ray`)."""
from __future__ import annotations

import numpy as np

from ...jit import numba


@numba.njit(parallel=True, cache=True)
def cone_rays_kernel(points, normals, axis, e1, e2, cos_t, sin_t, phase, golden, offset, on_axis, out_o, out_d):
    """Rows i k + j of out_o, out_d (N k, 3) float32: direction j of point i's cone, cos_t[j] axis
    + sin_t[j] (cos phi e1 + sin phi e2) with phi = j golden + phase[i], formed in float64 and
    rounded to float32 (as `cone_directions`), and its origin spawned off the point along the
    normal to the side the ray leaves (`spawn_ray`: offset x max(|p|_inf, 1)). on_axis: every
    direction is the axis (k = 1 or a zero half-angle)."""
    k = cos_t.shape[0]
    for i in numba.prange(points.shape[0]):
        a = max(max(abs(points[i, 0]), abs(points[i, 1])), abs(points[i, 2]))
        scale = max(a, np.float32(1.0)) * offset
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        for j in range(k):
            row = i * k + j
            if on_axis:
                dx, dy, dz = np.float32(axis[0]), np.float32(axis[1]), np.float32(axis[2])
            else:
                phi = j * golden + phase[i]
                c = sin_t[j] * np.cos(phi)
                s = sin_t[j] * np.sin(phi)
                dx = np.float32(cos_t[j] * axis[0] + c * e1[0] + s * e2[0])
                dy = np.float32(cos_t[j] * axis[1] + c * e1[1] + s * e2[1])
                dz = np.float32(cos_t[j] * axis[2] + c * e1[2] + s * e2[2])
            out_d[row, 0], out_d[row, 1], out_d[row, 2] = dx, dy, dz
            side = np.float32(-1.0) if nx * dx + ny * dy + nz * dz < 0 else np.float32(1.0)
            out_o[row, 0] = points[i, 0] + nx * (side * scale)
            out_o[row, 1] = points[i, 1] + ny * (side * scale)
            out_o[row, 2] = points[i, 2] + nz * (side * scale)


@numba.njit(parallel=True, cache=True)
def interpolate_corners_kernel(corners, face, bary, out):
    """out (N, C) float32: per-corner values corners (F, 3, C) float32 at hits (face (N,) local,
    -1 read as 0; bary (N, 2) float32), as `_reference.interpolate_corners` forms them:
    c0 + u (c1 - c0) + v (c2 - c0) in float32, one pass, no (N, 3, C) gather."""
    for i in numba.prange(face.shape[0]):
        f = max(face[i], 0)
        u, v = bary[i, 0], bary[i, 1]
        for q in range(corners.shape[2]):
            c0 = corners[f, 0, q]
            out[i, q] = c0 + u * (corners[f, 1, q] - c0) + v * (corners[f, 2, q] - c0)


@numba.njit(parallel=True, cache=True)
def scale_rows_by_face(rgb, sel, face, table):
    """rgb[sel[j]] *= table[face[sel[j]]] in place (float32; sel distinct rows): the restyle's
    per-face ratio without the gather, product and scatter of rgb[sel]."""
    for j in numba.prange(sel.shape[0]):
        i = sel[j]
        f = face[i]
        for q in range(rgb.shape[1]):
            rgb[i, q] = rgb[i, q] * table[f, q]
