"""Compiled kernels for the per-ray bookkeeping around Embree (numba, parallel).

`finish_hits` turns Embree's raw (t, primitive id) into the `Hits` fields in one pass over the
rays; `finish_hits_numpy` is the plain reference that defines what it must return. Measured on
the demo frame (230k rays, 2 cores): see `geoweather bench --only rays` (`hits_kernel`).
"""
from __future__ import annotations

import numpy as np

from ..jit import numba


def finish_hits_numpy(t, prim, tmax, origins, dirs, face_normals):
    """t (N,) f32 (inf = miss), prim (N,) ids, tmax (N,) f32, origins/dirs (N, 3) f32.

    -> t (misses and t > tmax set to inf), face (N,) int64 (-1 on a miss), normal (N, 3)
    (0 on a miss), point (N, 3) = o + t d (o on a miss).
    """
    t = t.copy()
    face = prim.astype(np.int64)
    miss = ~(np.isfinite(t) & (t <= tmax))
    t[miss] = np.inf
    face[miss] = -1
    normal = face_normals[np.where(miss, 0, face)] if len(face_normals) else np.zeros((len(t), 3), np.float32)
    normal[miss] = 0.0
    point = origins + dirs * np.where(miss, np.float32(0), t)[:, None]
    return t, face, normal.astype(np.float32), point.astype(np.float32)


@numba.njit(parallel=True, cache=True, fastmath=False)
def _finish_hits_nb(t, prim, tmax, origins, dirs, face_normals, t_out, face, normal, point):
    n = t.shape[0]
    o_step = 1 if origins.shape[0] > 1 else 0  # one shared origin (a camera) or one per ray
    m_step = 1 if tmax.shape[0] > 1 else 0
    for i in numba.prange(n):
        ti = t[i]
        ob = origins[i * o_step]
        if np.isfinite(ti) and ti <= tmax[i * m_step]:
            f = np.int64(prim[i])
            t_out[i] = ti
            face[i] = f
            for k in range(3):
                normal[i, k] = face_normals[f, k]
                point[i, k] = ob[k] + ti * dirs[i, k]
        else:
            t_out[i] = np.inf
            face[i] = -1
            for k in range(3):
                normal[i, k] = 0.0
                point[i, k] = ob[k]


def finish_hits(t, prim, tmax, origins, dirs, face_normals):
    """As `finish_hits_numpy`; origins (N, 3) or (1, 3), tmax (N,) or (1,)."""
    if len(face_normals) == 0:
        o = np.broadcast_to(origins, dirs.shape)
        return finish_hits_numpy(t, prim, np.broadcast_to(tmax, t.shape), o, dirs, face_normals)
    n = t.shape[0]
    t_out = np.empty(n, np.float32)
    face = np.empty(n, np.int64)
    normal = np.empty((n, 3), np.float32)
    point = np.empty((n, 3), np.float32)
    _finish_hits_nb(
        np.ascontiguousarray(t, np.float32), np.ascontiguousarray(prim), np.ascontiguousarray(tmax, np.float32),
        np.ascontiguousarray(origins, np.float32), dirs, face_normals, t_out, face, normal, point,
    )
    return t_out, face, normal, point


def pack_rays_numpy(origins, dirs):
    """(N, 6) float32 rows (origin, direction), Open3D's ray layout; origins and dirs (N, 3) or
    (1, 3) (one shared row, broadcast). The reference of `pack_rays`."""
    n = max(len(origins), len(dirs))
    return np.concatenate([np.broadcast_to(origins, (n, 3)), np.broadcast_to(dirs, (n, 3))], axis=1).astype(np.float32)


@numba.njit(parallel=True, cache=True)
def _pack_rays_nb(origins, dirs, out):
    o_step = 1 if origins.shape[0] > 1 else 0
    d_step = 1 if dirs.shape[0] > 1 else 0
    for i in numba.prange(out.shape[0]):
        for k in range(3):
            out[i, k] = origins[i * o_step, k]
            out[i, 3 + k] = dirs[i * d_step, k]


def _rows(a: np.ndarray) -> np.ndarray:
    """(N, 3) float32 C-contiguous, or (1, 3) where `a` repeats one row (a broadcast view)."""
    a = np.asarray(a, np.float32).reshape(-1, 3)
    if a.shape[0] > 1 and a.strides[0] == 0:
        a = a[:1]
    return np.ascontiguousarray(a)


def pack_rays(origins, dirs):
    """As `pack_rays_numpy`, in one parallel pass (no broadcast row materialised first)."""
    o, d = _rows(origins), _rows(dirs)
    out = np.empty((max(len(o), len(d)), 6), np.float32)
    _pack_rays_nb(o, d, out)
    return out


def near_origin_numpy(origins, t, factor):
    """(N,) bool: hits closer than the spawn offset of their origin, t <= max(max |o|, 1) x
    factor (float32; origins (N, 3) or (1, 3) shared). The reference of `near_origin`."""
    scale = np.maximum(np.abs(origins).max(axis=1), 1.0) * np.float32(factor)
    return t <= (scale if len(scale) > 1 else scale[0])


@numba.njit(parallel=True, cache=True)
def _near_origin_nb(origins, t, factor, out):
    o_step = 1 if origins.shape[0] > 1 else 0
    for i in numba.prange(t.shape[0]):
        j = i * o_step
        a = max(max(abs(origins[j, 0]), abs(origins[j, 1])), abs(origins[j, 2]))
        out[i] = t[i] <= max(a, np.float32(1.0)) * factor


def near_origin(origins, t, factor):
    """As `near_origin_numpy`, in one parallel pass (no (N, 3) temporaries)."""
    out = np.empty(len(t), np.bool_)
    _near_origin_nb(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(t, np.float32),
                    np.float32(factor), out)
    return out


@numba.njit(inline="always")
def row_index(i, n):
    """Index i into n rows as numpy takes it (negative from the end) -> the row, or -1 when it is
    out of range: the gather kernels' one index rule."""
    if i < 0:
        i += n
    return i if 0 <= i < n else -1


@numba.njit(parallel=True, cache=True)
def _take_kernel(idx, t, face, bary, normal, point, t_o, face_o, bary_o, normal_o, point_o):
    n = t.shape[0]
    bad = 0
    for k in numba.prange(idx.shape[0]):
        i = row_index(idx[k], n)
        if i < 0:
            bad += 1
            continue
        t_o[k] = t[i]
        face_o[k] = face[i]
        bary_o[k, 0], bary_o[k, 1] = bary[i, 0], bary[i, 1]
        for c in range(3):
            normal_o[k, c] = normal[i, c]
            point_o[k, c] = point[i, c]
    return bad


def take_hits(idx: np.ndarray, t, face, bary, normal, point):
    """The rows idx (K,) int of the Hits fields t (N,), face (N,), bary (N, 2), normal (N, 3),
    point (N, 3), in one parallel pass (numpy's fancy indexing, `Hits.take`'s reference, gathers
    each field in its own pass, ~3x slower on a frame's 10^5 rows). Out-of-range ids raise
    IndexError as numpy does."""
    k = len(idx)
    out = (np.empty(k, t.dtype), np.empty(k, face.dtype), np.empty((k, 2), bary.dtype), np.empty((k, 3), normal.dtype),
           np.empty((k, 3), point.dtype))
    if _take_kernel(idx, t, face, bary, normal, point, *out):
        raise IndexError(f"Hits.take: index out of range for {len(t)} hits")
    return out
