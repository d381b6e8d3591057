"""Normals of extracted meshes smoothed over a neighbourhood: a TSDF or marching-cubes mesh's
facets turn at the voxel scale, so a face of a vertical wall may face up; what asks which way a
surface faces (a wet film, where snow lies) reads these instead."""
from __future__ import annotations

import numpy as np


def smooth_vertex_normals(vertices: np.ndarray, faces: np.ndarray, passes: int) -> np.ndarray:
    """(V, 3) float32 unit vertex normals of a mesh: area-weighted face normals (winding
    order), then `passes` rounds of averaging each vertex's with its 1-ring neighbours'
    (renormalised). A vertex on no face has a zero normal."""
    from scipy.sparse import coo_matrix

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    n = np.zeros_like(v)
    if len(f):
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |fn| = 2 x area
        for k in range(3):
            np.add.at(n, f[:, k], fn)
    unit = lambda x: x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-30)  # noqa: E731
    n = unit(n)
    if passes > 0 and len(f):
        i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0], np.arange(len(v))])
        j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2], np.arange(len(v))])
        ring = coo_matrix((np.ones(len(i)), (i, j)), shape=(len(v), len(v))).tocsr()
        ring.data[:] = 1.0  # duplicate edges (two faces share one) count once
        for _ in range(int(passes)):
            n = unit(ring @ n)
    return n.astype(np.float32)


def smooth_face_normals(vertices: np.ndarray, faces: np.ndarray, passes: int) -> np.ndarray:
    """(F, 3) float32 unit normals of each face from its vertices' `smooth_vertex_normals` (their
    mean, renormalised): a face's orientation over `passes` rings around it, not its own facet's.
    passes 0: the mean of the area-weighted vertex normals (still not the facet's own)."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    vn = smooth_vertex_normals(vertices, f, passes).astype(np.float64)
    n = vn[f].sum(axis=1) if len(f) else np.zeros((0, 3))
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)).astype(np.float32)
