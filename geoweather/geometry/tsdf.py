"""Depth maps fused into a truncated signed distance grid, and its zero level set as a mesh.

Why: the field's density can make a surface opaque without ever reaching a given iso-level at a
voxel centre (a shell thinner than a voxel between two centres, or a smear of low density over
half a metre), so marching cubes on density leaves holes there, and an Embree ray through a
hole finds the wrong surface. The depth the field renders (where transmittance crosses 1/2) is
where it is opaque, by definition; fusing those depths from the training views puts the mesh at
the rendered depth, with no holes where the views agree.

The signed distance starts projective (KinectFusion): the depth map's value at the voxel's
projection minus the voxel's own z-depth, positive in front of the surface. It is then scaled by
the incidence cosine the depth map shows there (`incidence_cosine`), which makes it the distance
across the surface rather than along the ray: a purely projective band is 1 / cos thicker at
grazing incidence in distance along the ray, and only a sliver of voxels thick across it.
Observations more than `trunc_m` in front are not used by default (`carve=False`: carving free
space let views that see a surface at grazing angles erode it, and opened holes: measured on the
street, 11% of a training view's pixels saw through the mesh with carving, 3.7% without), nor
those more than `trunc_m` behind (they are occluded). Each observation has weight 1 and the value
is their mean, in units of `trunc_m` (so within [-1, 1]). The depth map is read bilinearly where
its four pixels agree (within `edge` of each other, relative), else at the nearest pixel, so that
depth edges are not blended into surfaces that do not exist.

What it leaves: objects thinner than twice the truncation get a second sheet inside them (behind
each side's band), which no outside ray sees but which counts against Chamfer accuracy; and
space no training view saw as free (next to a held-out camera close to a wall) can hold sheets
the field has no density in. The field-shaded scene renders those rays whole
(`BandConfig.fallback_opacity`).

`integrate_numba` is the kernel, `integrate_reference` the plain numpy version it is tested
against by value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..conventions import PIXEL_CENTER
from ..jit import numba

EDGE = 0.1
"""Relative spread of the four pixels' depths above which the nearest pixel is read instead."""
MIN_COSINE = 0.1
"""Incidence factors are clamped to at least this (about 84 degrees from the normal)."""


@dataclass
class TsdfGrid:
    values: np.ndarray  # (nx, ny, nz) float32, signed distance / trunc in [-1, 1]; 1 where unobserved
    weight: np.ndarray  # (nx, ny, nz) float32, observations fused into each voxel
    origin: np.ndarray  # (3,) world position of voxel (0, 0, 0)'s centre
    voxel_m: float
    trunc_m: float


def empty_grid(aabb, voxel_m: float, trunc_m: float) -> TsdfGrid:
    lo, hi = (np.asarray(a, np.float64) for a in np.asarray(aabb, np.float64).reshape(2, 3))
    shape = tuple(int(max(2, math.ceil((hi[a] - lo[a]) / voxel_m))) for a in range(3))
    return TsdfGrid(np.ones(shape, np.float32), np.zeros(shape, np.float32), lo + 0.5 * voxel_m, float(voxel_m), float(trunc_m))


@numba.njit(inline="always")
def _window(depth, v0, u0, edge):
    """(smooth, lo, hi) of the 2 x 2 window of depth at rows v0, v0 + 1 and columns u0, u0 + 1:
    smooth where its four depths are finite, positive and agree within `edge` (relative), where
    `_depth_at` reads it bilinearly and `_mark_blocks` bounds a voxel's depth by [lo, hi]."""
    d00, d01 = depth[v0, u0], depth[v0, u0 + 1]
    d10, d11 = depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]
    hi = max(max(d00, d01), max(d10, d11))
    lo = min(min(d00, d01), min(d10, d11))
    # Each corner tested: numba's max/min drop a NaN in their second argument.
    finite = math.isfinite(d00) and math.isfinite(d01) and math.isfinite(d10) and math.isfinite(d11)
    return finite and lo > 0 and hi - lo <= edge * lo, lo, hi


@numba.njit(inline="always")
def _depth_at(depth, u, v, edge):
    """z-depth at continuous pixel coordinates (u, v) (pixel centres at +PIXEL_CENTER): bilinear
    where the four pixels are finite and agree within `edge`, else the nearest pixel's."""
    H, W = depth.shape
    uf, vf = u - PIXEL_CENTER, v - PIXEL_CENTER
    u0 = min(max(int(math.floor(uf)), 0), W - 2) if W > 1 else 0
    v0 = min(max(int(math.floor(vf)), 0), H - 2) if H > 1 else 0
    if W > 1 and H > 1 and _window(depth, v0, u0, edge)[0]:
        d00, d01 = depth[v0, u0], depth[v0, u0 + 1]
        d10, d11 = depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]
        a = min(max(uf - u0, 0.0), 1.0)
        b = min(max(vf - v0, 0.0), 1.0)
        return (d00 * (1 - a) + d01 * a) * (1 - b) + (d10 * (1 - a) + d11 * a) * b
    return depth[min(int(v), H - 1), min(int(u), W - 1)]


@numba.njit(inline="always")
def _fuse_voxel(values, weight, i, j, k, origin, voxel, w2c, fx, fy, cx, cy, depth, cosine, trunc, edge, carve):
    """Fuse one view's observation of voxel (i, j, k), if it has one (the kernels' common body)."""
    H, W = depth.shape
    x = origin[0] + i * voxel
    y = origin[1] + j * voxel
    z = origin[2] + k * voxel
    zc = w2c[2, 0] * x + w2c[2, 1] * y + w2c[2, 2] * z + w2c[2, 3]
    if zc <= 1e-6:
        return
    u = fx * (w2c[0, 0] * x + w2c[0, 1] * y + w2c[0, 2] * z + w2c[0, 3]) / zc + cx
    v = fy * (w2c[1, 0] * x + w2c[1, 1] * y + w2c[1, 2] * z + w2c[1, 3]) / zc + cy
    if not (u >= 0.0 and v >= 0.0 and u < W and v < H):
        return
    d = _depth_at(depth, u, v, edge)
    if not (d > 0.0 and math.isfinite(d)):
        return
    sdf = (d - zc) * cosine[min(int(v), H - 1), min(int(u), W - 1)]
    if sdf < -trunc:
        return
    if sdf > trunc:
        if not carve:
            return
        sdf = trunc
    w0 = weight[i, j, k]
    values[i, j, k] = (values[i, j, k] * w0 + sdf / trunc) / (w0 + 1.0)
    weight[i, j, k] = w0 + 1.0


@numba.njit(parallel=True, cache=True)
def _integrate(values, weight, origin, voxel, w2c, fx, fy, cx, cy, depth, cosine, trunc, edge, carve):
    nx, ny, nz = values.shape
    for i in numba.prange(nx):
        for j in range(ny):
            for k in range(nz):
                _fuse_voxel(values, weight, i, j, k, origin, voxel, w2c, fx, fy, cx, cy, depth, cosine, trunc, edge, carve)


@numba.njit(parallel=True, cache=True)
def _integrate_blocks(values, weight, blocks, block, origin, voxel, w2c, fx, fy, cx, cy, depth, cosine, trunc, edge):
    """`_integrate` (carve False) over the voxels of `blocks` (K, 3) only, each block x block x block."""
    nx, ny, nz = values.shape
    for b in numba.prange(blocks.shape[0]):
        i0, j0, k0 = blocks[b, 0] * block, blocks[b, 1] * block, blocks[b, 2] * block
        for i in range(i0, min(i0 + block, nx)):
            for j in range(j0, min(j0 + block, ny)):
                for k in range(k0, min(k0 + block, nz)):
                    _fuse_voxel(values, weight, i, j, k, origin, voxel, w2c, fx, fy, cx, cy, depth, cosine, trunc, edge, False)


@numba.njit(inline="always")
def _mark_band(mark, block, shape, origin, voxel, c2w, fx, fy, cx, cy, px, py, zlo, zhi):
    """mark |= the blocks of the box around pixel (px, py)'s frustum between z-depths zlo and zhi,
    one voxel of slack."""
    zlo = max(zlo, 1e-6)
    if zhi <= zlo:
        return
    lo0, lo1, lo2 = math.inf, math.inf, math.inf
    hi0, hi1, hi2 = -math.inf, -math.inf, -math.inf
    for zi in range(2):
        zc = zlo if zi == 0 else zhi
        for ui in range(2):
            xc = (px + ui - cx) / fx * zc
            for vi in range(2):
                yc = (py + vi - cy) / fy * zc
                g0 = (c2w[0, 0] * xc + c2w[0, 1] * yc + c2w[0, 2] * zc + c2w[0, 3] - origin[0]) / voxel
                g1 = (c2w[1, 0] * xc + c2w[1, 1] * yc + c2w[1, 2] * zc + c2w[1, 3] - origin[1]) / voxel
                g2 = (c2w[2, 0] * xc + c2w[2, 1] * yc + c2w[2, 2] * zc + c2w[2, 3] - origin[2]) / voxel
                lo0, hi0 = min(lo0, g0), max(hi0, g0)
                lo1, hi1 = min(lo1, g1), max(hi1, g1)
                lo2, hi2 = min(lo2, g2), max(hi2, g2)
    i0, i1 = max(int(math.floor(lo0)) - 1, 0), min(int(math.ceil(hi0)) + 1, shape[0] - 1)
    j0, j1 = max(int(math.floor(lo1)) - 1, 0), min(int(math.ceil(hi1)) + 1, shape[1] - 1)
    k0, k1 = max(int(math.floor(lo2)) - 1, 0), min(int(math.ceil(hi2)) + 1, shape[2] - 1)
    for bi in range(i0 // block, i1 // block + 1):
        for bj in range(j0 // block, j1 // block + 1):
            for bk in range(k0 // block, k1 // block + 1):
                mark[bi, bj, bk] = True


@numba.njit(cache=True)
def _mark_blocks(mark, block, shape, origin, voxel, c2w, fx, fy, cx, cy, depth, cosine, trunc, edge):
    """mark (bx, by, bz) |= the blocks that may hold a voxel this view fuses (carve False). A voxel
    projecting into pixel (px, py) (u in [px, px + 1), v likewise) reads its cosine c there and its
    depth d either bilinearly in one of the (up to) four 2 x 2 windows `_depth_at` can pick around
    the pixel, when that window is smooth (d then between its extremes), or at the pixel itself;
    it is used only where |d - z| c <= trunc. So its z-depth lies in one of those intervals
    widened by trunc / c, and the voxel in the box around the pixel's frustum over it. The
    intervals end at the grid's deepest corner (one voxel of slack): no voxel lies past it, and a
    tiny c (trunc / c ~ 1e298) would otherwise overflow the box's integer bounds."""
    H, W = depth.shape
    zmax = -math.inf
    for ci in range(8):
        z = 0.0
        for a in range(3):
            n = shape[a] if (ci >> a) & 1 else 0
            z += c2w[a, 2] * (origin[a] + n * voxel - c2w[a, 3])
        zmax = max(zmax, z)
    zmax += voxel
    for py in range(H):
        for px in range(W):
            c = cosine[py, px]
            pad = trunc / c
            d = depth[py, px]
            if d > 0.0 and math.isfinite(d):
                _mark_band(mark, block, shape, origin, voxel, c2w, fx, fy, cx, cy, px, py, d - pad, min(d + pad, zmax))
            if W < 2 or H < 2:
                continue
            for v0 in range(max(min(py - 1, H - 2), 0), min(py, H - 2) + 1):
                for u0 in range(max(min(px - 1, W - 2), 0), min(px, W - 2) + 1):
                    smooth, lo, hi = _window(depth, v0, u0, edge)
                    if smooth:
                        _mark_band(mark, block, shape, origin, voxel, c2w, fx, fy, cx, cy, px, py, lo - pad, min(hi + pad, zmax))


CULL_BLOCK = 8
"""Voxels a side of the blocks `integrate_numba` culls by (`_mark_blocks`)."""


def incidence_cosine(camera, depth: np.ndarray, *, edge: float = EDGE, floor: float = MIN_COSINE) -> np.ndarray:
    """(H, W) factor turning each pixel's difference of z-depths into a distance to the surface:
    |cos| between its ray and the normal its depth map shows (central differences of the
    back-projected points) over the ray's cosine to the optical axis, at least `floor`; 1 where a
    neighbour is missing or across a depth edge (relative jump > edge), where no normal can be read."""
    H, W = depth.shape
    o, d = camera.rays()
    d = d.reshape(H, W, 3).astype(np.float64)
    with np.errstate(invalid="ignore"):
        t = depth / (d @ camera.forward)
        p = o + d * t[..., None]
    out = np.ones((H, W))
    if H < 3 or W < 3:
        return out
    with np.errstate(invalid="ignore"):  # sky (inf) and unknown (NaN) pixels: masked by `ok`
        n = np.cross(p[1:-1, 2:] - p[1:-1, :-2], p[2:, 1:-1] - p[:-2, 1:-1])
        norm = np.linalg.norm(n, axis=-1)
    z = depth
    with np.errstate(invalid="ignore"):
        nb = np.stack([z[1:-1, 2:], z[1:-1, :-2], z[2:, 1:-1], z[:-2, 1:-1], z[1:-1, 1:-1]], -1)
        ok = np.isfinite(nb).all(-1) & (nb.min(-1) > 0) & (nb.max(-1) - nb.min(-1) <= edge * nb.min(-1)) & (norm > 0)
        c = np.abs(np.einsum("hwk,hwk->hw", n, d[1:-1, 1:-1])) / np.where(norm > 0, norm, 1.0)
    # The kernel's distance is a difference of z-depths, (t_s - t) (d . forward) along the ray:
    # the distance to the surface is (t_s - t) |n . d|.
    c = c / (d[1:-1, 1:-1] @ camera.forward)
    out[1:-1, 1:-1] = np.where(ok, np.maximum(c, floor), 1.0)
    return out


def integrate_numba(grid: TsdfGrid, camera, depth: np.ndarray, *, edge: float = EDGE, cosine: np.ndarray | None = None,
                    carve: bool = False, cull: bool = True) -> None:
    """Fuse one z-depth map (H, W) of `camera` (NaN/inf/<=0: no depth) into `grid`, in place.

    cosine: (H, W) factor turning the distance along the axis into the distance to the surface
    (`incidence_cosine`); None: 1 (purely projective). cull: only the blocks of `CULL_BLOCK`^3 voxels
    that a pixel's depth band can reach are visited (`_mark_blocks`; not with `carve`), the same
    grid as visiting every voxel (False)."""
    w2c = np.ascontiguousarray(camera.w2c, np.float64)
    cos = np.ones(depth.shape) if cosine is None else np.ascontiguousarray(cosine, np.float64)
    depth = np.ascontiguousarray(depth, np.float64)
    args = (np.asarray(grid.origin, np.float64), float(grid.voxel_m), w2c, float(camera.fx), float(camera.fy),
            float(camera.cx), float(camera.cy), depth, cos, float(grid.trunc_m), float(edge))
    # Culling bounds the distance along a ray by trunc / cos: only for positive finite factors.
    if cull and not carve and bool(np.all(np.isfinite(cos) & (cos > 0))):
        shape = np.array(grid.values.shape, np.int64)
        mark = np.zeros(tuple(-(-shape // CULL_BLOCK)), np.bool_)
        _mark_blocks(mark, CULL_BLOCK, shape, args[0], args[1], np.ascontiguousarray(camera.c2w, np.float64),
                     *args[3:7], depth, cos, args[9], args[10])
        blocks = np.argwhere(mark).astype(np.int64)
        if len(blocks):
            _integrate_blocks(grid.values, grid.weight, blocks, CULL_BLOCK, *args)
        return
    _integrate(grid.values, grid.weight, *args, bool(carve))


def integrate_reference(grid: TsdfGrid, camera, depth: np.ndarray, *, edge: float = EDGE, cosine: np.ndarray | None = None,
                        carve: bool = False) -> None:
    """The plain numpy version of `integrate_numba` (every voxel at once; small grids only)."""
    nx, ny, nz = grid.values.shape
    ijk = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    p = grid.origin + ijk * grid.voxel_m
    w2c = np.asarray(camera.w2c, np.float64)
    pc = p @ w2c[:3, :3].T + w2c[:3, 3]
    depth = np.asarray(depth, np.float64)
    H, W = depth.shape
    zc = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * pc[:, 0] / zc + camera.cx
        v = camera.fy * pc[:, 1] / zc + camera.cy
    ok = (zc > 1e-6) & (u >= 0) & (v >= 0) & (u < W) & (v < H)
    idx, u, v, zc = np.flatnonzero(ok), u[ok], v[ok], zc[ok]
    d = np.full(len(idx), np.nan)
    if W > 1 and H > 1:
        uf, vf = u - PIXEL_CENTER, v - PIXEL_CENTER
        u0 = np.clip(np.floor(uf).astype(np.int64), 0, W - 2)
        v0 = np.clip(np.floor(vf).astype(np.int64), 0, H - 2)
        q = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]], -1)
        hi, lo = q.max(-1), q.min(-1)
        with np.errstate(invalid="ignore"):
            smooth = np.isfinite(hi) & (lo > 0) & (hi - lo <= edge * lo)
        a = np.clip(uf - u0, 0, 1)
        b = np.clip(vf - v0, 0, 1)
        with np.errstate(invalid="ignore"):
            bil = (q[:, 0] * (1 - a) + q[:, 1] * a) * (1 - b) + (q[:, 2] * (1 - a) + q[:, 3] * a) * b
        d = np.where(smooth, bil, np.nan)
    near = np.isnan(d)
    d[near] = depth[np.minimum(v[near].astype(np.int64), H - 1), np.minimum(u[near].astype(np.int64), W - 1)]
    cos = np.ones(depth.shape) if cosine is None else np.asarray(cosine, np.float64)
    with np.errstate(invalid="ignore"):
        sdf = (d - zc) * cos[np.minimum(v.astype(np.int64), H - 1), np.minimum(u.astype(np.int64), W - 1)]
        use = (d > 0) & np.isfinite(d) & (sdf >= -grid.trunc_m) & (carve | (sdf <= grid.trunc_m))
        sdf = np.minimum(sdf, grid.trunc_m)
    flat_v, flat_w = grid.values.reshape(-1), grid.weight.reshape(-1)
    i = idx[use]
    w0 = flat_w[i]
    flat_v[i] = ((flat_v[i] * w0 + sdf[use] / grid.trunc_m) / (w0 + 1.0)).astype(np.float32)
    flat_w[i] = w0 + 1.0


def integrate_view(grid: TsdfGrid, camera, depth: np.ndarray, *, perpendicular: bool = True, carve: bool = False,
                   reference: bool = False) -> None:
    """Fuse one z-depth map (H, W) of `camera` into `grid` in place: the kernel (`reference`: the
    numpy version), distances across the surface by the incidence cosine (`perpendicular`, as
    `fuse_depths` explains), free space not carved unless `carve`."""
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth map of shape {depth.shape} for a {camera.width}x{camera.height} camera")
    step = integrate_reference if reference else integrate_numba
    step(grid, camera, depth, cosine=incidence_cosine(camera, depth) if perpendicular else None, carve=carve)


def fuse_depths(aabb, voxel_m: float, trunc_m: float, cameras, depths, *, perpendicular: bool = True,
                carve: bool = False, reference: bool = False) -> TsdfGrid:
    """A TSDF grid of cubic voxels over the box `aabb` (2, 3) from z-depth maps of `cameras`.

    perpendicular: scale each distance by the incidence cosine its depth map shows, so that the
    band of fused voxels is `trunc_m` thick across a surface whatever the angle it is seen at (a
    purely projective distance grows as 1 / cos: at grazing incidence only a sliver of voxels
    was fused, too thin for a cube with all corners observed, and far ground went missing)."""
    grid = empty_grid(aabb, voxel_m, trunc_m)
    for cam, depth in zip(cameras, depths):
        integrate_view(grid, cam, depth, perpendicular=perpendicular, carve=carve, reference=reference)
    return grid


def tsdf_mesh(grid: TsdfGrid, *, fill_voxels: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The zero level set of the observed voxels -> vertices (V, 3) float32, faces (F, 3) int64,
    wound with normals toward free space (positive distance). Cubes with an unknown corner are
    skipped; no observed zero crossing gives an empty mesh.

    fill_voxels: unobserved voxels this many steps from observed ones first take the mean of their
    observed neighbours (`_extend`), so that cubes at the edge of a thin band of fused voxels are
    meshed too. Measured on the street (rendered depth, 0.22 m voxels, truncation 3): one step
    cut the pixels of a training view whose mesh hit lies > 0.5 m behind the truth from 3.7% to
    0.6%, but raised those > 0.5 m in front of it from 9% to 21% (sheets at the band's lateral
    ends) and Chamfer accuracy from 0.16 to 0.23 m; so 0 by default."""
    from skimage.measure import marching_cubes

    seen = grid.weight > 0
    vals = grid.values
    if not seen.any() or not (vals[seen].min() < 0.0 < vals[seen].max()):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    vals, seen = _extend(vals, seen, fill_voxels)
    # A cube with an unknown corner holds no distance there (the 1 it reads would make a
    # crossing): faces are kept only in cubes whose 8 corners are known. (scikit-image's own
    # `mask` did not stop those faces, measured: it is not a per-cube test.)
    cubes = seen.copy()
    cubes[-1, :, :] = cubes[:, -1, :] = cubes[:, :, -1] = False
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cubes[:-1, :-1, :-1] &= seen[dx : dx + seen.shape[0] - 1, dy : dy + seen.shape[1] - 1, dz : dz + seen.shape[2] - 1]
    if not cubes.any():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    verts, faces, _, _ = marching_cubes(vals, level=0.0, spacing=(grid.voxel_m,) * 3)
    faces = faces.astype(np.int64)
    cube = np.floor(verts[faces].mean(1) / grid.voxel_m).astype(np.int64)  # each face lies in one cube
    cube = np.clip(cube, 0, np.array(vals.shape) - 2)
    keep = cubes[cube[:, 0], cube[:, 1], cube[:, 2]]
    faces, cube = faces[keep], cube[keep]
    if len(faces) == 0:
        return np.zeros((0, 3), np.float32), faces.reshape(0, 3)
    # Orient by the distance's gradient over the face's cube (all 8 corners observed): a face's
    # normal must point up the distance, to free space.
    tri = verts[faces]
    wn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    grad = _trilinear_gradient(vals, cube, tri.mean(1) / grid.voxel_m - cube)
    flip = np.einsum("ij,ij->i", wn, grad) < 0
    faces[flip] = faces[flip][:, ::-1]
    used, inv = np.unique(faces.reshape(-1), return_inverse=True)
    return (verts[used] + grid.origin).astype(np.float32), inv.reshape(-1, 3).astype(np.int64)


def _extend(vals: np.ndarray, known: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Grow the known voxels by `steps` layers: each new voxel takes the mean of its known
    6-neighbours (so the distance's sign carries on past the band's edge instead of flipping)."""
    if steps <= 0:
        return vals, known
    vals, known = vals.copy(), known.copy()
    for _ in range(steps):
        total = np.zeros(vals.shape, np.float32)
        count = np.zeros(vals.shape, np.float32)
        kv = np.where(known, vals, 0.0).astype(np.float32)
        kf = known.astype(np.float32)
        for a in range(3):
            for sh in (1, -1):
                src = [slice(None)] * 3
                dst = [slice(None)] * 3
                src[a] = slice(None, -1) if sh == 1 else slice(1, None)
                dst[a] = slice(1, None) if sh == 1 else slice(None, -1)
                total[tuple(dst)] += kv[tuple(src)]
                count[tuple(dst)] += kf[tuple(src)]
        new = ~known & (count > 0)
        vals[new] = total[new] / count[new]
        known |= new
    return vals, known


def _trilinear_gradient(vals: np.ndarray, cube: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Gradient (N, 3) of the trilinear interpolant of each cube (N, 3) of the grid at local
    coordinates (N, 3) in [0, 1]^3 (a face's centroid: a cube holding two sheets, as a thin wall
    does, has opposite gradients at them and none at its centre)."""
    i, j, k = cube[:, 0], cube[:, 1], cube[:, 2]
    x, y, z = (np.clip(local[:, a], 0.0, 1.0) for a in range(3))
    g = np.zeros((len(cube), 3))
    for a in (0, 1):
        wx, sx = (x if a else 1 - x), (1.0 if a else -1.0)
        for b in (0, 1):
            wy, sy = (y if b else 1 - y), (1.0 if b else -1.0)
            for d in (0, 1):
                wz, sz = (z if d else 1 - z), (1.0 if d else -1.0)
                v = vals[i + a, j + b, k + d]
                g[:, 0] += v * sx * wy * wz
                g[:, 1] += v * wx * sy * wz
                g[:, 2] += v * wx * wy * sz
    return g
