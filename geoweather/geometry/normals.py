"""Normals of extracted meshes smoothed over a neighbourhood: a TSDF or marching-cubes mesh's
facets turn at the voxel scale, so a face of a vertical wall may face up; what asks which way a
surface faces (a wet film, where snow lies) reads these instead. And normals of a depth image's
surface (`depth_normals`: a splat's median depth, for its primary pixels' surface layers)."""
from __future__ import annotations

import numpy as np

from ..jit import numba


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


METRIC_CELL_PER_SIGMA = 1.0
"""`metric_face_normals`'s cells per Gaussian sigma: the faces' area-weighted normals are summed
into cubic cells of sigma / this, each cell standing at its faces' area centroid. The converged
reference is `metric_face_normals_reference` (every face at its own centroid)."""
METRIC_TRUNCATE = 2.0
"""`metric_face_normals`' Gaussian is cut at this many sigmas (the reference cuts it there too)."""


def metric_face_normals(vertices: np.ndarray, faces: np.ndarray, sigma_m: float, *,
                        cell_per_sigma: float = METRIC_CELL_PER_SIGMA, truncate: float = METRIC_TRUNCATE) -> np.ndarray:
    """(F, 3) float32 unit normals of each face from the surface around it in space, not along the
    mesh: sum_g a_g n_g exp(-|c_f - c_g|^2 / (2 sigma_m^2)) over every face g within `truncate`
    sigmas of f's centroid c_f (a_g n_g its area-weighted normal, winding order), renormalised.
    A crumpled layer on a wall (a reconstruction's fuzz, bumps smaller than sigma) sums with the
    wall behind it and reads as the wall: what a layer of snow whose balls are ~sigma wide rests
    on. A ring average (`smooth_face_normals`) follows the crumple's own sheet and keeps its tops
    facing up. A zero row where the sum cancels (a sheet's two sides within reach).
    Fast path: the faces summed per cubic cell of sigma / `cell_per_sigma` (the cell at its faces'
    area centroid), each face asks the cells within reach; the converged reference is
    `metric_face_normals_reference`."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    out = np.zeros((len(f), 3), np.float32)
    if len(f) == 0:
        return out
    sigma = float(sigma_m)
    tri = v[f]
    an = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |an| = area
    area = np.linalg.norm(an, axis=1)
    c = tri.mean(axis=1)
    h = sigma / float(cell_per_sigma)
    ijk = np.floor((c - c.min(axis=0)) / h).astype(np.int64)
    span = ijk.max(axis=0) + 2 * int(np.ceil(truncate * cell_per_sigma)) + 3
    base = ijk + int(np.ceil(truncate * cell_per_sigma)) + 1  # room for every offset asked below
    key = (base[:, 0] * span[1] + base[:, 1]) * span[2] + base[:, 2]
    cells, inv = np.unique(key, return_inverse=True)
    n_cells = len(cells)
    s_n = np.stack([np.bincount(inv, an[:, k], n_cells) for k in range(3)], axis=1)
    a_sum = np.bincount(inv, area, n_cells)
    cen = np.stack([np.bincount(inv, area * c[:, k], n_cells) for k in range(3)], axis=1) / np.maximum(a_sum, 1e-300)[:, None]
    reach = int(np.ceil(truncate * cell_per_sigma))
    r2 = (truncate * sigma) ** 2
    acc = np.zeros((len(f), 3))
    rng = np.arange(-reach, reach + 1)
    for dx in rng:
        for dy in rng:
            for dz in rng:
                gap = h * np.sqrt(sum(max(0, abs(int(d)) - 1) ** 2 for d in (dx, dy, dz)))
                if gap * gap > r2:  # no point of that cell is within reach of any point of this one
                    continue
                k2 = key + (dx * span[1] + dy) * span[2] + dz
                pos = np.minimum(np.searchsorted(cells, k2), n_cells - 1)
                hit = np.flatnonzero(cells[pos] == k2)
                if len(hit) == 0:
                    continue
                q = pos[hit]
                d2 = np.sum((c[hit] - cen[q]) ** 2, axis=1)
                w = np.where(d2 <= r2, np.exp(-0.5 * d2 / (sigma * sigma)), 0.0)
                acc[hit] += w[:, None] * s_n[q]
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    ok = norm[:, 0] > 1e-12 * max(float(area.max()), 1e-300)
    out[ok] = (acc[ok] / norm[ok]).astype(np.float32)
    return out


def metric_face_normals_reference(vertices: np.ndarray, faces: np.ndarray, sigma_m: float, *,
                                  truncate: float = METRIC_TRUNCATE, which: np.ndarray | None = None) -> np.ndarray:
    """The converged reference of `metric_face_normals`: the same Gaussian sum with every face at
    its own centroid (no cells), for the faces `which` (default all; (len(which), 3))."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    which = np.arange(len(f)) if which is None else np.asarray(which, np.int64)
    out = np.zeros((len(which), 3), np.float32)
    if len(f) == 0:
        return out
    tri = v[f]
    an = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    c = tri.mean(axis=1)
    tree = cKDTree(c)
    for j, nb in enumerate(tree.query_ball_point(c[which], truncate * float(sigma_m))):
        nb = np.asarray(nb, np.int64)
        d2 = np.sum((c[nb] - c[which[j]]) ** 2, axis=1)
        s = (np.exp(-0.5 * d2 / float(sigma_m) ** 2)[:, None] * an[nb]).sum(axis=0)
        n = np.linalg.norm(s)
        if n > 1e-12 * max(float(np.linalg.norm(an, axis=1).max()), 1e-300):
            out[j] = s / n
    return out


DEPTH_EDGE_REL = 0.2
"""A neighbour whose depth differs from the pixel's by more than this fraction of it is another
surface (across a depth edge) and is left out of the pixel's normal, both of its own differences
and of the box. A ground plane at grazing view changes depth by ~d^2 a / h a row (a the pixel's
angle, h the eye height: 4.5 % at 30 m, 640 x 360, 1.6 m): the window's rows within this of the
centre still average it; where adjacent rows differ by more, far enough out, the ground has no
normal of its own and takes the proxy's (the review's figures: from 142 m at fov 60 with a 1.6 m
eye, 45 m with a 0.5 m one, 226 m at fov 40; ~2 % of the ground pixels)."""
CREASE_DEG = 180.0
"""A neighbour whose own normal is more than this off the pixel's own is another surface met at
a crease and is left out of the box (a pixel without a normal of its own takes every neighbour
on its surface). Off by default (180): at 30 it keeps a wall on the floor apart (|n . up| 0.49
-> > 0.99 at the wall's base), but a noisy pixel's own normal then keeps only the neighbours
that agree with its noise, and on a noisy near ground (1 cm on the depth, 2-4 m) the p90 angle
error went 33.5 -> 77 degrees (review N1). A gate needs a robust reference, not the pixel's own
normal: not done."""


def depth_normals(points: np.ndarray, depth: np.ndarray, pixels: np.ndarray, *, window_px: int,
                  edge_rel: float = DEPTH_EDGE_REL, crease_deg: float = CREASE_DEG) -> np.ndarray:
    """(K, 3) float32 unit normals of the surface an image of points (H, W, 3) shows at `pixels`
    (K,) (row-major ids), where depth (H, W) (distance along the ray) is finite: each pixel's own
    normal (the cross product of its horizontal and vertical differences, each the shorter of
    the one-sided ones to a neighbour on its own surface: depth within edge_rel of its own, as
    the box's; a pixel with none on an axis, a 1-px-wide pole between two far neighbours, has
    no normal of its own), made unit, averaged over the window_px x
    window_px box around the pixel over the neighbours on its own surface (depth within
    edge_rel of its own: a near object's edge pixels keep the near normal, not the far
    surface's) and its own normal within crease_deg of the pixel's (`CREASE_DEG`), zero where
    there is none. The compiled path; `depth_normals_reference` is its
    definition."""
    h, w = depth.shape
    d = np.ascontiguousarray(np.where(np.isfinite(depth), depth, np.nan), np.float32)
    unit = np.zeros((h, w, 3), np.float32)
    _pixel_normals_kernel(np.ascontiguousarray(points, np.float32), d, np.float32(edge_rel), unit)
    out = np.zeros((len(pixels), 3), np.float32)
    _box_normals_kernel(unit, d, np.ascontiguousarray(pixels, np.int64), int(window_px), np.float32(edge_rel),
                        np.float32(np.cos(np.radians(crease_deg))), out)
    return out


@numba.njit(cache=True)
def _side(points, depth, y, x, dy, dx, edge_rel, s):
    """The shorter one-sided difference at (y, x) along (dy, dx) into s (3,) (none across the
    border, to nothing or across a depth edge: depth off by more than edge_rel of the pixel's)
    -> whether there is one."""
    h, w = depth.shape
    fy, fx, by, bx = y + dy, x + dx, y - dy, x - dx
    tol = edge_rel * depth[y, x]
    has_f = False
    if fy < h and fx < w:
        has_f = abs(depth[fy, fx] - depth[y, x]) <= tol  # NaN (nothing) fails too
    has_b = False
    if by >= 0 and bx >= 0:
        has_b = abs(depth[by, bx] - depth[y, x]) <= tol
    if not has_f and not has_b:
        return False
    nf = np.inf
    nb = np.inf
    if has_f:
        nf = 0.0
        for c in range(3):
            nf += (points[fy, fx, c] - points[y, x, c]) ** 2
    if has_b:
        nb = 0.0
        for c in range(3):
            nb += (points[y, x, c] - points[by, bx, c]) ** 2
    for c in range(3):
        s[c] = points[y, x, c] - points[by, bx, c] if nb < nf else points[fy, fx, c] - points[y, x, c]
    return True


@numba.njit(parallel=True, cache=True)
def _pixel_normals_kernel(points, depth, edge_rel, unit):
    """Each pixel's own unit normal into unit (H, W, 3) (zeros: none; depth NaN: nothing)."""
    h, w = depth.shape
    for y in numba.prange(h):
        sx = np.zeros(3, np.float64)
        sy = np.zeros(3, np.float64)
        for x in range(w):
            if np.isnan(depth[y, x]):
                continue
            if not _side(points, depth, y, x, 0, 1, edge_rel, sx) or not _side(points, depth, y, x, 1, 0, edge_rel, sy):
                continue
            nx = sx[1] * sy[2] - sx[2] * sy[1]
            ny = sx[2] * sy[0] - sx[0] * sy[2]
            nz = sx[0] * sy[1] - sx[1] * sy[0]
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            if norm > 1e-30:
                unit[y, x, 0] = nx / norm
                unit[y, x, 1] = ny / norm
                unit[y, x, 2] = nz / norm


@numba.njit(parallel=True, cache=True)
def _box_normals_kernel(unit, depth, pixels, window_px, edge_rel, agree_cos, out):
    """The mean of the unit normals over each pixel's box, its own surface's only (depth within
    edge_rel, normal within acos(agree_cos) of its own if it has one), made unit, into out (K, 3)."""
    h, w = depth.shape
    lo, hi = window_px // 2, (window_px - 1) // 2
    for i in numba.prange(pixels.shape[0]):
        y, x = pixels[i] // w, pixels[i] % w
        dc = depth[y, x]
        if np.isnan(dc):
            continue
        tol = edge_rel * dc
        ux, uy, uz = unit[y, x, 0], unit[y, x, 1], unit[y, x, 2]
        own = ux != 0 or uy != 0 or uz != 0
        ax = ay = az = 0.0
        for yy in range(max(0, y - lo), min(h, y + hi + 1)):
            for xx in range(max(0, x - lo), min(w, x + hi + 1)):
                if own and unit[yy, xx, 0] * ux + unit[yy, xx, 1] * uy + unit[yy, xx, 2] * uz < agree_cos:
                    continue  # across a crease
                if abs(depth[yy, xx] - dc) <= tol:  # NaN (nothing) fails too
                    ax += unit[yy, xx, 0]
                    ay += unit[yy, xx, 1]
                    az += unit[yy, xx, 2]
        norm = np.sqrt(ax * ax + ay * ay + az * az)
        if norm > 1e-12:
            out[i, 0] = ax / norm
            out[i, 1] = ay / norm
            out[i, 2] = az / norm


def depth_normals_reference(points: np.ndarray, depth: np.ndarray, pixels: np.ndarray, *, window_px: int,
                            edge_rel: float = DEPTH_EDGE_REL, crease_deg: float = CREASE_DEG) -> np.ndarray:
    """`depth_normals` in numpy, float64, the box as one shifted copy of the image per offset."""
    h, w = depth.shape
    valid = np.isfinite(depth)
    dd = np.where(valid, depth, np.nan).astype(np.float64)
    p = np.pad(np.where(valid[..., None], points, np.nan).astype(np.float64), ((1, 1), (1, 1), (0, 0)),
               constant_values=np.nan)  # no neighbour across the image's border
    pd = np.pad(dd, 1, constant_values=np.nan)

    def side(axis: int) -> np.ndarray:  # the shorter one-sided difference along an image axis
        c = p[1:-1, 1:-1]
        f, b = (np.s_[1:-1, 2:], np.s_[1:-1, :-2]) if axis == 1 else (np.s_[2:, 1:-1], np.s_[:-2, 1:-1])
        fwd = np.where((np.abs(pd[f] - dd) <= edge_rel * dd)[..., None], p[f] - c, np.nan)  # not across an edge
        bwd = np.where((np.abs(pd[b] - dd) <= edge_rel * dd)[..., None], c - p[b], np.nan)
        nf, nb = np.linalg.norm(fwd, axis=-1), np.linalg.norm(bwd, axis=-1)
        use_bwd = np.isnan(nf) | (nb < nf)
        return np.where(use_bwd[..., None], bwd, fwd)

    n = np.nan_to_num(np.cross(side(1), side(0)))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    unit = np.where(norm > 1e-30, n / np.maximum(norm, 1e-30), 0.0)
    own = np.abs(unit).sum(-1) > 0
    agree_cos = np.cos(np.radians(crease_deg))
    acc = np.zeros((h, w, 3))
    for oy in range(-(window_px // 2), (window_px - 1) // 2 + 1):
        for ox in range(-(window_px // 2), (window_px - 1) // 2 + 1):
            sh = np.full((h, w), np.nan)
            su = np.zeros((h, w, 3))
            ys, yd = slice(max(0, oy), h + min(0, oy)), slice(max(0, -oy), h + min(0, -oy))
            xs, xd = slice(max(0, ox), w + min(0, ox)), slice(max(0, -ox), w + min(0, -ox))
            sh[yd, xd], su[yd, xd] = dd[ys, xs], unit[ys, xs]
            same = (np.abs(sh - dd) <= edge_rel * dd) & (~own | ((su * unit).sum(-1) >= agree_cos))
            acc += np.where(same[..., None], su, 0.0)
    acc = acc.reshape(-1, 3)[pixels]
    norm = np.linalg.norm(acc, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, acc / np.maximum(norm, 1e-12), 0.0).astype(np.float32)
