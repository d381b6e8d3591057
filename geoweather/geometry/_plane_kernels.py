"""numba kernel of the scene frame's RANSAC (`scene_frame.ransac_plane`): how many points lie within
a distance of each candidate plane. Each plane's count is a serial sum over the points in their
order (the same count at every call, whatever the threads); its numpy twin is
`count_within_reference`, which the tests hold it to."""
from __future__ import annotations

import numpy as np

from ..jit import numba


@numba.njit(parallel=True, cache=True)
def count_within(points, normals, offsets, distance, out):
    """out[j] = #{i : |normals[j] . points[i] - offsets[j]| <= distance}; points (N, 3), normals
    (M, 3), offsets (M,) float64, out (M,) int64."""
    for j in numba.prange(normals.shape[0]):
        n0, n1, n2, o = normals[j, 0], normals[j, 1], normals[j, 2], offsets[j]
        c = 0
        for i in range(points.shape[0]):
            h = points[i, 0] * n0 + points[i, 1] * n1 + points[i, 2] * n2 - o
            if -distance <= h <= distance:
                c += 1
        out[j] = c


def count_within_reference(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray, distance: float) -> np.ndarray:
    """numpy twin of `count_within` (the same sums in the same order) -> (M,) int64."""
    h = points[:, 0:1] * normals[None, :, 0] + points[:, 1:2] * normals[None, :, 1] + points[:, 2:3] * normals[None, :, 2] - offsets[None]
    return np.count_nonzero((h >= -distance) & (h <= distance), axis=0).astype(np.int64)
