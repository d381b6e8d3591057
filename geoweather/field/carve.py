"""Which cells of the occupancy grid any training camera can see (space outside every frustum is
empty for good).

A cell counts as seen by a camera when its centre p (camera coordinates x, y, z) passes
    z > -h,  u > -pad,  u < W + pad,  v > -pad,  v < H + pad,
with u = fx x / z' + cx, v = fy y / z' + cy, pad = h fx / z', z' = max(z, Z_FLOOR) and h the cell's
half-diagonal: the frustum widened by the cell's size at its depth, so that a cell any part of
which could be in view is kept.

`seen_cells_reference` tests every cell against every camera (numpy, float64): it defines what is
correct. `seen_cells` gives the same answer faster: for z' = z > Z_FLOOR the five tests are affine
in p after multiplying by z (fx x + cx z + h fx > 0, ...), so over a block of B^3 cell centres
each one's minimum and maximum are exact at the block's corners. A block that passes every test
of some camera with a margin is seen whole; a block that fails one test of a camera with a margin
is skipped for that camera; only blocks straddling a frustum's side (or the camera's plane) test
their cells one by one, against the cameras that left them undecided. On the fox's 309 x 512 x
392 grid and 42 cameras: measured in `bench` / the report (the reference's per-camera torch pass
took 10-13 minutes).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..jit import numba

Z_FLOOR = 1e-6
"""Depths are clamped to this before dividing (a cell centre on the camera's plane)."""
_MARGIN = 1e-9
"""Relative margin of a block decision, so that rounding never decides a cell the reference
decides the other way (such blocks are tested cell by cell instead)."""
BLOCK = 8
"""Cells per side of a block decided at once."""


def camera_table(cameras) -> np.ndarray:
    """(C, 18) float64 per camera: w2c rotation (9, row-major), translation (3), fx, fy, cx, cy, W, H."""
    rows = []
    for cam in cameras:
        w2c = np.asarray(cam.w2c, np.float64)
        rows.append(np.concatenate([w2c[:3, :3].reshape(-1), w2c[:3, 3], [cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height]]))
    return np.asarray(rows, np.float64).reshape(-1, 18)


def _cell_geometry(aabb, resolution):
    lo, hi = (np.asarray(a, np.float64) for a in np.asarray(aabb, np.float64).reshape(2, 3))
    res = np.asarray(resolution, np.int64)
    size = (hi - lo) / res
    half = 0.5 * float(np.linalg.norm(size))
    return lo, size, half


def seen_cells_reference(aabb, resolution, cameras) -> np.ndarray:
    """(nx, ny, nz) bool: cells some camera sees (module docstring), every cell against every camera."""
    lo, size, half = _cell_geometry(aabb, resolution)
    axes = [lo[a] + (np.arange(resolution[a]) + 0.5) * size[a] for a in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    seen = np.zeros(len(centres), bool)
    for row in camera_table(cameras):
        R, t = row[:9].reshape(3, 3), row[9:12]
        fx, fy, cx, cy, W, H = row[12:18]
        p = centres @ R.T + t
        z = p[:, 2]
        zc = np.maximum(z, Z_FLOOR)
        pad = half * fx / zc
        u = fx * p[:, 0] / zc + cx
        v = fy * p[:, 1] / zc + cy
        seen |= (z > -half) & (u > -pad) & (u < W + pad) & (v > -pad) & (v < H + pad)
    return seen.reshape(tuple(resolution))


@numba.njit(inline="always")
def _cell_seen(px, py, pz, cam, half):
    x = cam[0] * px + cam[1] * py + cam[2] * pz + cam[9]
    y = cam[3] * px + cam[4] * py + cam[5] * pz + cam[10]
    z = cam[6] * px + cam[7] * py + cam[8] * pz + cam[11]
    if not z > -half:
        return False
    zc = max(z, Z_FLOOR)
    fx, fy, cx, cy, W, H = cam[12], cam[13], cam[14], cam[15], cam[16], cam[17]
    pad = half * fx / zc
    u = fx * x / zc + cx
    v = fy * y / zc + cy
    return u > -pad and u < W + pad and v > -pad and v < H + pad


@numba.njit(inline="always")
def _affine_range(c0, g0, g1, g2, e0, e1, e2):
    """min and max over the box |p - centre| <= e of c0 + g . (p - centre)."""
    r = abs(g0) * e0 + abs(g1) * e1 + abs(g2) * e2
    return c0 - r, c0 + r


@numba.njit(inline="always")
def _block_state(bc, be, cam, half):
    """0: no cell of the block passes; 1: every cell passes; 2: undecided (test cells)."""
    R0, R1, R2, R3, R4, R5, R6, R7, R8 = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cam[8]
    x = R0 * bc[0] + R1 * bc[1] + R2 * bc[2] + cam[9]
    y = R3 * bc[0] + R4 * bc[1] + R5 * bc[2] + cam[10]
    z = R6 * bc[0] + R7 * bc[1] + R8 * bc[2] + cam[11]
    fx, fy, cx, cy, W, H = cam[12], cam[13], cam[14], cam[15], cam[16], cam[17]
    e0, e1, e2 = be[0], be[1], be[2]
    zlo, zhi = _affine_range(z, R6, R7, R8, e0, e1, e2)
    scale = abs(x) + abs(y) + abs(z) + half + e0 + e1 + e2
    m = _MARGIN * scale * (fx + fy + W + H + abs(cx) + abs(cy))
    if zhi < -half - _MARGIN * scale:
        return 0
    if zlo <= Z_FLOOR + _MARGIN * scale:
        return 2  # the block reaches the camera's plane, where the depth is clamped
    # Each test as an affine function g(p) > 0 (multiplied through by z > 0).
    state = 1
    # fx x + cx z + half fx > 0
    lo, hi = _affine_range(fx * x + cx * z + half * fx, fx * R0 + cx * R6, fx * R1 + cx * R7, fx * R2 + cx * R8, e0, e1, e2)
    if hi < -m:
        return 0
    if lo <= m:
        state = 2
    # (W - cx) z + half fx - fx x > 0
    lo, hi = _affine_range((W - cx) * z + half * fx - fx * x, (W - cx) * R6 - fx * R0, (W - cx) * R7 - fx * R1,
                           (W - cx) * R8 - fx * R2, e0, e1, e2)
    if hi < -m:
        return 0
    if lo <= m:
        state = 2
    # fy y + cy z + half fx > 0 (the pad is h fx / z on both axes, as the reference has it)
    lo, hi = _affine_range(fy * y + cy * z + half * fx, fy * R3 + cy * R6, fy * R4 + cy * R7, fy * R5 + cy * R8, e0, e1, e2)
    if hi < -m:
        return 0
    if lo <= m:
        state = 2
    # (H - cy) z + half fx - fy y > 0
    lo, hi = _affine_range((H - cy) * z + half * fx - fy * y, (H - cy) * R6 - fy * R3, (H - cy) * R7 - fy * R4,
                           (H - cy) * R8 - fy * R5, e0, e1, e2)
    if hi < -m:
        return 0
    if lo <= m:
        state = 2
    return state


@numba.njit(parallel=True, cache=True)
def _seen_blocks(lo, size, half, res, cams, block, out):
    nbx = (res[0] + block - 1) // block
    nby = (res[1] + block - 1) // block
    nbz = (res[2] + block - 1) // block
    C = cams.shape[0]
    for b in numba.prange(nbx * nby * nbz):
        bx = b // (nby * nbz)
        by = (b // nbz) % nby
        bz = b % nbz
        i0, j0, k0 = bx * block, by * block, bz * block
        i1, j1, k1 = min(i0 + block, res[0]), min(j0 + block, res[1]), min(k0 + block, res[2])
        # The box of the block's cell centres: centre and half-extent per axis.
        bc = np.empty(3)
        be = np.empty(3)
        bc[0] = lo[0] + (0.5 * (i0 + i1 - 1) + 0.5) * size[0]
        bc[1] = lo[1] + (0.5 * (j0 + j1 - 1) + 0.5) * size[1]
        bc[2] = lo[2] + (0.5 * (k0 + k1 - 1) + 0.5) * size[2]
        be[0] = 0.5 * (i1 - 1 - i0) * size[0]
        be[1] = 0.5 * (j1 - 1 - j0) * size[1]
        be[2] = 0.5 * (k1 - 1 - k0) * size[2]
        todo = np.empty(C, np.int64)
        n = 0
        whole = False
        for c in range(C):
            s = _block_state(bc, be, cams[c], half)
            if s == 1:
                whole = True
                break
            if s == 2:
                todo[n] = c
                n += 1
        if whole:
            for i in range(i0, i1):
                for j in range(j0, j1):
                    for k in range(k0, k1):
                        out[i, j, k] = True
            continue
        if n == 0:
            continue
        for i in range(i0, i1):
            px = lo[0] + (i + 0.5) * size[0]
            for j in range(j0, j1):
                py = lo[1] + (j + 0.5) * size[1]
                for k in range(k0, k1):
                    if out[i, j, k]:
                        continue  # an earlier chunk of cameras saw it
                    pz = lo[2] + (k + 0.5) * size[2]
                    for q in range(n):
                        if _cell_seen(px, py, pz, cams[todo[q]], half):
                            out[i, j, k] = True
                            break


def seen_cells(aabb, resolution, cameras, *, block: int = BLOCK, progress=None) -> np.ndarray:
    """`seen_cells_reference` by blocks (module docstring); the same (nx, ny, nz) bool.

    progress: an optional tqdm-like bar; it advances by one per camera chunk."""
    lo, size, half = _cell_geometry(aabb, resolution)
    res = np.asarray(resolution, np.int64)
    out = np.zeros(tuple(int(r) for r in res), bool)
    table = camera_table(cameras)
    if len(table) == 0:
        return out
    # Cameras in chunks, so that the bar moves; a cell an earlier chunk saw is not tested again.
    step = max(1, math.ceil(len(table) / 10))
    for s in range(0, len(table), step):
        _seen_blocks(lo, size, float(half), res, np.ascontiguousarray(table[s : s + step]), int(block), out)
        if progress is not None:
            progress.update(len(table[s : s + step]))
    return out


# --- the occupancy grid's start --------------------------------------------------------------
def carve_unseen(occupancy, cameras, *, progress=None) -> None:
    """Cells no training camera sees (`seen_cells`) are empty for good (`OccupancyGrid.carve`)."""
    seen = seen_cells(occupancy.aabb.cpu().numpy(), occupancy.resolution, cameras, progress=progress)
    occupancy.carve(torch.from_numpy(seen).to(occupancy.mask.device))


def carve_under(occupancy, normal: np.ndarray, offset: float, distance: float) -> int:
    """Cells lying wholly more than `distance` under the plane normal . x = offset (normal (3,)
    unit, toward the cameras) are empty for good -> how many were carved. Under the support a
    table-top capture looks down at nothing is seen; the axis-aligned box holds a wedge under a
    tilted table (the bible's: 23 % of its box, 1.04 units deep, review table-3 of session 16),
    which the field fills with fuzz where it is given room."""
    res = occupancy.resolution
    lo, size, _ = _cell_geometry(occupancy.aabb.cpu().numpy(), res)
    n = np.asarray(normal, np.float64)
    axes = [lo[a] + (np.arange(res[a]) + 0.5) * size[a] for a in range(3)]
    height = sum(n[a] * axes[a].reshape([-1 if k == a else 1 for k in range(3)]) for a in range(3)) - float(offset)
    keep = height + 0.5 * float(np.abs(n) @ size) >= -float(distance)  # a cell's highest corner
    before = int(occupancy.visible.sum())
    occupancy.carve(torch.from_numpy(np.ascontiguousarray(keep)).to(occupancy.mask.device))
    return before - int(occupancy.visible.sum())


def carve_with_depth(occupancy, cameras, depths: list[np.ndarray]) -> None:
    """Space carving: a cell whose centre a camera sees clearly in front of its depth is empty.

    depths: z-depth maps (H, W), NaN unknown, inf sky. The map is min-filtered over 3x3 pixels and a
    cell must lie more than its diagonal in front of it: thin things a pixel half covers, and
    cells a surface passes through, are kept. Cells holding back-projected depth points (the mask
    `seed_from_points` left) are never carved. Carving is for good (`OccupancyGrid.carve`).
    """
    import cv2

    res = occupancy.resolution
    lo, hi = occupancy.aabb[0].cpu(), occupancy.aabb[1].cpu()
    diag = float(((hi - lo) / torch.tensor(res)).norm())
    cand = torch.nonzero(occupancy.visible.cpu().reshape(-1))[:, 0]
    ijk = torch.stack(torch.unravel_index(cand, res), -1).float()
    centres = lo + (ijk + 0.5) / torch.tensor(res, dtype=torch.float32) * (hi - lo)
    free = torch.zeros(len(cand), dtype=torch.bool)
    for cam, depth in zip(cameras, depths):
        known = np.where(np.isnan(depth), -np.inf, depth).astype(np.float32)  # unknown: never carve
        near = torch.from_numpy(cv2.erode(known, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE))
        w2c = torch.from_numpy(cam.w2c).float()
        p = centres @ w2c[:3, :3].T + w2c[:3, 3]
        z = p[:, 2]
        u = cam.fx * p[:, 0] / z + cam.cx
        v = cam.fy * p[:, 1] / z + cam.cy
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        sel = torch.nonzero(inside)[:, 0]
        d = near[v[sel].long().clamp(0, cam.height - 1), u[sel].long().clamp(0, cam.width - 1)]
        free[sel[z[sel] + diag < d]] = True
    keep = torch.ones(res, dtype=torch.bool).reshape(-1)
    keep[cand[free]] = False
    # Cells holding depth points stay, whatever a view says.
    keep = keep.reshape(res) | occupancy.mask.cpu()
    occupancy.carve(keep.to(occupancy.mask.device))


def seed_occupancy(occupancy, bank, cameras, depths, *, progress=None) -> None:
    """Occupancy from depth: cells holding back-projected depth points are occupied, the rest
    measured empty. When every training pixel has a depth (or is sky), every visible surface
    left a point, so only cells within one cell of a point can ever be occupied (the rest are
    carved for good: inside buildings is never sampled); with gaps in the depth, only what depth
    proves empty is carved (`carve_with_depth`)."""
    ok = torch.isfinite(bank.depth)  # bank: the training rays (`train.RayBank`) with depth
    occupancy.seed_from_points(bank.origins[ok] + bank.dirs[ok] * bank.depth[ok, None], dilate=0)
    if not torch.isnan(bank.depth).any():
        shell = torch.nn.functional.max_pool3d(occupancy.mask.float()[None, None], 3, stride=1, padding=1)[0, 0] > 0
        occupancy.carve(shell)
    else:
        carve_unseen(occupancy, cameras, progress=progress)
        carve_with_depth(occupancy, cameras, depths)



__all__ = ["carve_unseen", "carve_with_depth", "seed_occupancy", "seen_cells", "seen_cells_reference", "camera_table", "Z_FLOOR"]
