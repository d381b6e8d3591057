"""numba kernels of the voxel-grid field on CPU (see `voxel.py` for the maths; `voxel.trilinear`
is the torch reference they are tested against).

torch's own path on the 2-core CPU spends most of a step outside the arithmetic: `index_add_`
over 8 corners x C channels of every sample runs serially (0.5 s for 100k samples loaded), and a
sparse gradient (`F.embedding(sparse=True)`) is coalesced by a sort before SparseAdam can use it.
Here the forward gathers and blends the 8 corners in one parallel pass; the backward adds into a
persistent dense gradient buffer and marks the vertices it touched; `adam_rows` then updates only
the marked vertices (lazy Adam) and clears their buffer and mark, so a step costs what its samples
touch, whatever the grid's size.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import numba

njit, prange = numba.njit, numba.prange


@njit(inline="always")
def _axis(u, n):
    """Clamped vertex-unit coordinate -> (lower vertex, fraction) on an axis of n vertices."""
    if u < 0.0:
        u = 0.0
    top = np.float32(n - 1)
    if u > top:
        u = top
    i = np.int64(math.floor(u))
    if i > n - 2:
        i = n - 2
    return i, np.float32(u - np.float32(i))


@njit(parallel=True, cache=True)
def trilerp_forward(u, grid, nx, ny, nz, out):
    """out (N, C) = trilinear blend of grid (V, C) at u (N, 3) in vertex units (clamped)."""
    N, C = u.shape[0], grid.shape[1]
    syz = ny * nz
    for p in prange(N):
        i, fx = _axis(u[p, 0], nx)
        j, fy = _axis(u[p, 1], ny)
        k, fz = _axis(u[p, 2], nz)
        for c in range(C):
            out[p, c] = 0.0
        for b in range(8):
            di, dj, dk = (b >> 2) & 1, (b >> 1) & 1, b & 1
            w = (fx if di else 1.0 - fx) * (fy if dj else 1.0 - fy) * (fz if dk else 1.0 - fz)
            row = (i + di) * syz + (j + dj) * nz + (k + dk)
            for c in range(C):
                out[p, c] += w * grid[row, c]


@njit(cache=True)
def trilerp_backward(u, g_out, nx, ny, nz, buf, touched):
    """buf (V, C) += d(out)/d(grid)^T g_out (N, C); touched (V,) set where a corner was used.
    Serial: two samples may share a vertex (no float atomics on CPU)."""
    N, C = u.shape[0], g_out.shape[1]
    syz = ny * nz
    for p in range(N):
        i, fx = _axis(u[p, 0], nx)
        j, fy = _axis(u[p, 1], ny)
        k, fz = _axis(u[p, 2], nz)
        for b in range(8):
            di, dj, dk = (b >> 2) & 1, (b >> 1) & 1, b & 1
            w = (fx if di else 1.0 - fx) * (fy if dj else 1.0 - fy) * (fz if dk else 1.0 - fz)
            row = (i + di) * syz + (j + dj) * nz + (k + dk)
            touched[row] = True
            for c in range(C):
                buf[row, c] += w * g_out[p, c]


@njit(parallel=True, cache=True)
def adam_rows(param, buf, m1, m2, touched, lr, beta1, beta2, eps, bias1, bias2):
    """Adam on the rows `touched` marks (lazy Adam), then their gradient and mark cleared.
    bias1, bias2: 1 - beta^t of the optimiser's step t. -> rows updated."""
    V, C = param.shape
    count = 0
    for v in prange(V):
        if touched[v]:
            count += 1
            for c in range(C):
                g = buf[v, c]
                a = beta1 * m1[v, c] + (1.0 - beta1) * g
                b = beta2 * m2[v, c] + (1.0 - beta2) * g * g
                m1[v, c] = a
                m2[v, c] = b
                param[v, c] -= lr * (a / bias1) / (math.sqrt(b / bias2) + eps)
                buf[v, c] = 0.0
            touched[v] = False
    return count


@njit(cache=True)
def tv_add_grad(grid, idx, weight, buf, touched):
    """Total variation at vertices idx (K,) (each with its +x, +y, +z neighbours: idx (K, 4)):
    loss = weight * 3 * mean over K, 3, C of (v_nb - v_self)^2; its gradient added to buf,
    touched marked. -> the loss."""
    K, C = idx.shape[0], grid.shape[1]
    scale = weight * 3.0 / (K * 3.0 * C)
    total = 0.0
    for q in range(K):
        s = idx[q, 0]
        touched[s] = True
        for a in range(1, 4):
            t = idx[q, a]
            touched[t] = True
            for c in range(C):
                d = grid[t, c] - grid[s, c]
                total += d * d
                g = 2.0 * scale * d
                buf[t, c] += g
                buf[s, c] -= g
    return total * scale
