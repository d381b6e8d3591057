"""Barycentric interpolation of per-vertex values at ray hits on a triangle mesh, one definition
for the per-vertex readers (a splat's fused proxy: its baked colours and smoothed normals; the
snow cover's greyscale): (1 - u - v) a + u b + v c at each hit on the mesh's faces, in the
values' float32. The snow cover's baked radiance keeps its own per-corner form
(`weather.snow._snow_kernels.interpolate_corners_kernel`, c0 + u (c1 - c0) + v (c2 - c0)): the
same value in exact arithmetic, other float32 roundings, so folding it here would move the snow
cover's pixels (review L4 of s11-splat).

`VertexInterpolator` checks the faces against the values once, when it is made (the compiled
pass then reads no index it has not checked), and interpolates in one compiled pass per call
(`_interpolate_kernel`: no (N, 3, C) gather); `interpolate_reference` is its numpy definition,
bit for bit (the same float32 operations in the same order: fastmath off). Rows whose face is not
one of the mesh's (a miss, -1, or another geometry's face numbered after them) are left as the
output holds them.
"""
from __future__ import annotations

import numpy as np

from ..jit import numba


class VertexInterpolator:
    """Per-vertex values (V, C) float32 of a mesh's faces (F, 3) (indices into the values,
    checked here, once), interpolated at hits on those faces (`__call__`)."""

    def __init__(self, values: np.ndarray, faces: np.ndarray, *, what: str = "VertexInterpolator"):
        values = np.asarray(values)
        if values.dtype != np.float32:
            raise TypeError(f"{what}: values must be float32, got {values.dtype}")
        if values.ndim != 2:
            raise ValueError(f"{what}: values must be (vertices, channels), got {values.shape}")
        # the caller's array itself when it is already contiguous int64: a scene that holds the
        # faces and interpolators over them pickles them once (pickle's memo is by object)
        faces = np.ascontiguousarray(faces, np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"{what}: faces must be (faces, 3) vertex indices, got {faces.shape}")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(values)):
            raise ValueError(f"{what}: faces index vertices {faces.min()}..{faces.max()}, values has {len(values)}")
        self.values = np.ascontiguousarray(values)
        self.faces = faces
        self.what = what

    @property
    def channels(self) -> int:
        return self.values.shape[1]

    def __call__(self, face: np.ndarray, bary: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Interpolate at hits given by face (N,) (the mesh's local face ids; others are left) and
        bary (N, 2) float32 (u, v of corners 1 and 2), into out (N, C) float32 in place -> the
        (N,) bool of the rows written."""
        if out.dtype != np.float32 or out.shape != (len(face), self.channels):
            raise ValueError(f"{self.what}: out must be float32 (hits, channels) = ({len(face)}, {self.channels}), "
                             f"got {out.dtype} {out.shape}")
        own = np.empty(len(face), np.bool_)
        _interpolate_kernel(self.values, self.faces, np.ascontiguousarray(face), np.ascontiguousarray(bary, np.float32),
                            out, own)
        return own

    def at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, C) float32 at the hits (zeros where the face is not the mesh's)."""
        out = np.zeros((len(face), self.channels), np.float32)
        self(face, bary, out)
        return out


def interpolate_reference(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray,
                          out: np.ndarray) -> np.ndarray:
    """`VertexInterpolator`'s definition in numpy: (1 - u - v) a + u b + v c at each hit whose face
    is one of faces (F, 3), written into out in place -> the (N,) bool of those rows."""
    own = (face >= 0) & (face < len(faces))
    idx = np.flatnonzero(own)
    if len(idx):
        f = faces[face[idx]]
        u, v = bary[idx, 0:1], bary[idx, 1:2]
        out[idx] = (1 - u - v) * values[f[:, 0]] + u * values[f[:, 1]] + v * values[f[:, 2]]
    return own


@numba.njit(parallel=True, cache=True)
def _interpolate_kernel(values, faces, face, bary, out, own):
    """`interpolate_reference` compiled: values (V, C) float32, faces (F, 3) int64 (checked),
    face (N,) integer, bary (N, 2) float32 -> out (N, C) float32 and own (N,) bool, in place."""
    n_faces = faces.shape[0]
    one = np.float32(1.0)
    for i in numba.prange(face.shape[0]):
        f = face[i]
        own[i] = 0 <= f < n_faces
        if not own[i]:
            continue
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        u, v = bary[i, 0], bary[i, 1]
        w = one - u - v
        for q in range(values.shape[1]):
            out[i, q] = w * values[a, q] + u * values[b, q] + v * values[c, q]
