"""numba ray marching on CPU: the steps of `render.march_reference`, without the candidate arrays.

Each ray walks its own step ladder (linear, then geometric) and keeps the steps whose midpoint
lies in an occupied cell, in two passes (count, then fill) so the output is packed and sorted.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from numba import njit, prange

from ._voxel_kernels import _axis
from .render import RaySamples, leading_rays_within, ray_box


@njit(inline="always")
def _edge(k, start, n_lin, t_lin_end, dt0, growth):
    if k <= n_lin:
        return start + np.float32(k) * dt0
    return t_lin_end * np.float32(math.pow(growth, np.float32(k - n_lin)))


@njit(inline="always")
def _cell(o, d, tm, lo, hi, res, a):
    # As OccupancyGrid.cell_index, in float32: floor((x - lo) / (hi - lo) * res).
    u = (o[a] + d[a] * tm - lo[a]) / (hi[a] - lo[a])
    return np.int64(math.floor(u * np.float32(res[a])))


@njit(inline="always")
def _occupied(o, d, tm, lo, hi, res, mask):
    ix = _cell(o, d, tm, lo, hi, res, 0)
    iy = _cell(o, d, tm, lo, hi, res, 1)
    iz = _cell(o, d, tm, lo, hi, res, 2)
    if ix < 0 or iy < 0 or iz < 0 or ix >= res[0] or iy >= res[1] or iz >= res[2]:
        return False
    return mask[ix, iy, iz]


class Rays(NamedTuple):
    """Per-ray inputs of `_march` (R rows each): where each ray's step ladder starts and ends."""

    origins: np.ndarray  # (R, 3) float32
    dirs: np.ndarray  # (R, 3) float32
    t_near: np.ndarray  # (R,) float32
    t_far: np.ndarray  # (R,) float32
    starts: np.ndarray  # (R,) float32, the jittered first edge
    n_lins: np.ndarray  # (R,) int64, linear steps before the geometric ones

    def head(self, k: int) -> "Rays":
        return Rays(*(a[:k] for a in self))


class Grid(NamedTuple):
    """The occupancy grid `_march` keeps samples in (`use_mask` False: every step is kept)."""

    lo: np.ndarray  # (3,) float32
    hi: np.ndarray  # (3,) float32
    res: np.ndarray  # (3,) int64
    mask: np.ndarray  # (nx, ny, nz) bool
    use_mask: bool


class Ladder(NamedTuple):
    """The step ladder: dt0 for the linear steps, then x growth a step; at most max_samples."""

    dt0: np.float32
    growth: np.float32
    max_samples: int


@njit(parallel=True, cache=True)
def _march(rays, grid, ladder, counts, out_t0, out_t1, fill):
    """fill False: `counts` (R,) receives each ray's sample count. fill True: `counts` holds each
    ray's offset and the samples' edges are written to out_t0 / out_t1 (M,). The outputs stay
    plain arguments: numba's parallel loops lose writes into arrays held in a tuple argument
    (measured with numba 0.68: the counts came back all zero)."""
    origins, dirs, t_near, t_far, starts, n_lins = rays
    lo, hi, res, mask, use_mask = grid
    dt0, growth, max_samples = ladder
    R = origins.shape[0]
    for r in prange(R):
        if t_far[r] <= t_near[r]:
            if not fill:
                counts[r] = 0
            continue
        o = origins[r]
        d = dirs[r]
        start = starts[r]
        n_lin = n_lins[r]
        t_lin_end = start + np.float32(n_lin) * dt0
        n = 0
        base = counts[r] if fill else 0
        t0 = _edge(0, start, n_lin, t_lin_end, dt0, growth)
        for k in range(max_samples):
            if t0 >= t_far[r]:
                break
            t_next = _edge(k + 1, start, n_lin, t_lin_end, dt0, growth)  # one pow per step
            t1 = min(t_next, t_far[r])
            tm = np.float32(0.5) * (t0 + t1)
            if not use_mask or _occupied(o, d, tm, lo, hi, res, mask):
                if fill:
                    out_t0[base + n] = t0
                    out_t1[base + n] = t1
                n += 1
            t0 = t_next
        if not fill:
            counts[r] = n


def _ladders(origins, dirs, aabb, config, occupancy, u: torch.Tensor) -> tuple[Rays, Grid, Ladder, torch.Tensor]:
    """The kernels' inputs for rays (R, 3) through `aabb`: each ray's step ladder (`march_reference`'s
    steps), the occupancy grid, and where each ray's samples end (its box exit, or t_near when it
    misses the box)."""
    t_near, t_far = ray_box(origins, dirs, aabb)
    t_near = torch.maximum(t_near, torch.full_like(t_near, config.near_m))
    hit = t_far > t_near
    dt0 = np.float32(config.step_min_m)
    start = t_near + u * float(dt0)
    t_switch = config.step_min_m / config.cone_angle
    n_lin = torch.clamp(torch.ceil((t_switch - start) / float(dt0)), min=0).to(torch.int64)
    o = origins.detach().contiguous().numpy()
    d = dirs.detach().contiguous().numpy()
    lo, hi = aabb[0].numpy().astype(np.float32), aabb[1].numpy().astype(np.float32)
    if occupancy is not None:
        mask = occupancy.mask.numpy()
        glo, ghi = occupancy.aabb[0].numpy(), occupancy.aabb[1].numpy()
        res = np.array(occupancy.resolution, np.int64)
    else:
        mask, glo, ghi, res = np.ones((1, 1, 1), np.bool_), lo, hi, np.ones(3, np.int64)
    rays = Rays(o, d, t_near.numpy(), t_far.numpy(), start.numpy(), n_lin.numpy())
    grid = Grid(glo, ghi, res, mask, occupancy is not None)
    ladder = Ladder(dt0, np.float32(1.0 + config.cone_angle), int(config.max_samples))
    return rays, grid, ladder, torch.where(hit, t_far, t_near)


def march_numba(origins, dirs, aabb, config, occupancy, u: torch.Tensor, sample_budget: int | None = None) -> tuple[RaySamples, torch.Tensor]:
    """Same samples as `march_reference` (up to float32 rounding at cell faces), CPU only; with
    `sample_budget`, those of the leading rays that fit (`render.rays_within_budget`), the others
    counted but not filled."""
    rays, grid, ladder, t_end = _ladders(origins, dirs, aabb, config, occupancy, u)
    R = len(rays.origins)
    counts = np.zeros(R, np.int64)
    _march(rays, grid, ladder, counts, np.zeros(0, np.float32), np.zeros(0, np.float32), False)
    if sample_budget is not None:
        K = leading_rays_within(torch.from_numpy(counts), sample_budget)
        if K < R:
            rays, R, counts, t_end = rays.head(K), K, counts[:K], t_end[:K]
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    M = int(counts.sum())
    t0, t1 = np.empty(M, np.float32), np.empty(M, np.float32)
    _march(rays, grid, ladder, offsets, t0, t1, True)
    ray = torch.from_numpy(np.repeat(np.arange(R, dtype=np.int64), counts))
    samples = RaySamples(ray, torch.from_numpy(t0), torch.from_numpy(t1), R)
    return samples, t_end


class VoxelDensity(NamedTuple):
    """A voxel-grid field's density (`voxel.VoxelField`): softplus(trilinear(raw) + shift) / voxel_m."""

    raw: np.ndarray  # (V,) float32, the density grid's vertices, row-major over shape
    shape: np.ndarray  # (3,) int64 vertices a side
    lo: np.ndarray  # (3,) float32, the field's box
    hi: np.ndarray  # (3,) float32
    shift: np.float32
    voxel_m: np.float32  # the field's final voxel size


@njit(inline="always")
def _voxel_sigma(x0, x1, x2, f):
    raw, shape, lo, hi, shift, voxel_m = f
    nx, ny, nz = shape[0], shape[1], shape[2]
    i, fx = _axis((x0 - lo[0]) / (hi[0] - lo[0]) * np.float32(nx - 1), nx)
    j, fy = _axis((x1 - lo[1]) / (hi[1] - lo[1]) * np.float32(ny - 1), ny)
    k, fz = _axis((x2 - lo[2]) / (hi[2] - lo[2]) * np.float32(nz - 1), nz)
    syz = ny * nz
    v = np.float32(0.0)
    for b in range(8):
        di, dj, dk = (b >> 2) & 1, (b >> 1) & 1, b & 1
        w = (fx if di else np.float32(1.0) - fx) * (fy if dj else np.float32(1.0) - fy) * (fz if dk else np.float32(1.0) - fz)
        v += w * raw[(i + di) * syz + (j + dj) * nz + (k + dk)]
    a = v + shift
    sp = a if a > np.float32(20.0) else np.float32(math.log1p(math.exp(a)))  # torch's softplus
    return sp / voxel_m


@njit(parallel=True, cache=True)
def _median_depth(rays, grid, ladder, field, out, trans):
    """out (R,): the distance where each ray's transmittance crosses 1/2 (inf where it never does),
    over the samples `_march` keeps, each of constant density (`pipeline._median`'s rule); a ray
    stops at its crossing. trans (R,): the transmittance where the ray leaves the box, 1/2 where
    it crosses (what the outer shell behind it is seen through, `outer.outer_median_depth`)."""
    origins, dirs, t_near, t_far, starts, n_lins = rays
    lo, hi, res, mask, use_mask = grid
    dt0, growth, max_samples = ladder
    for r in prange(origins.shape[0]):
        out[r] = np.inf
        trans[r] = np.float32(1.0)
        if t_far[r] <= t_near[r]:
            continue
        o = origins[r]
        d = dirs[r]
        start = starts[r]
        n_lin = n_lins[r]
        t_lin_end = start + np.float32(n_lin) * dt0
        tau = 0.0  # float64, as `composite`'s running sum
        t0 = _edge(0, start, n_lin, t_lin_end, dt0, growth)
        for k in range(max_samples):
            if t0 >= t_far[r]:
                break
            t_next = _edge(k + 1, start, n_lin, t_lin_end, dt0, growth)
            t1 = min(t_next, t_far[r])
            tm = np.float32(0.5) * (t0 + t1)
            if not use_mask or _occupied(o, d, tm, lo, hi, res, mask):
                sigma = _voxel_sigma(o[0] + d[0] * tm, o[1] + d[1] * tm, o[2] + d[2] * tm, field)
                T = np.float32(math.exp(-tau))
                if T * np.float32(math.exp(-sigma * (t1 - t0))) < np.float32(0.5):
                    t = t0 + np.float32(math.log(max(np.float32(2.0) * T, np.float32(1.0)))) / max(sigma, np.float32(1e-12))
                    out[r] = min(t, t1)
                    break
                tau += sigma * (t1 - t0)
            t0 = t_next
        trans[r] = np.float32(0.5) if math.isfinite(out[r]) else np.float32(math.exp(-tau))


def median_depth_voxel(origins: torch.Tensor, dirs: torch.Tensor, bundle, *, transmittance: bool = False):
    """`pipeline.render_median_depth`'s (R,) ray distances for a voxel-grid field on CPU, in one
    pass a ray (`_median_depth`): the march's samples (`march_numba`'s, unjittered), the field's
    density at each, and a stop at the crossing, with no sample arrays. transmittance: also the
    (R,) transmittance at the box exit (1/2 on rays that cross), as a second array."""
    from .render import resolve_march

    f = bundle.field
    aabb = bundle.aabb
    config = resolve_march(bundle.march, aabb.cpu().numpy())
    rays, grid, ladder, _ = _ladders(origins, dirs, aabb, config, bundle.occupancy, torch.zeros(len(origins)))
    out = np.empty(len(rays.origins), np.float32)
    trans = np.empty(len(rays.origins), np.float32)
    _median_depth(rays, grid, ladder, voxel_density(f), out, trans)
    return (out, trans) if transmittance else out


def voxel_density(f) -> VoxelDensity:
    """The density grid of a `voxel.VoxelField` as the kernels read it."""
    return VoxelDensity(np.ascontiguousarray(f.density_grid.detach().cpu().numpy()[:, 0]), np.array(f.shape, np.int64),
                        f.aabb[0].cpu().numpy().astype(np.float32), f.aabb[1].cpu().numpy().astype(np.float32),
                        np.float32(f.shift), np.float32(f.final_voxel_m))


@njit(parallel=True, cache=True)
def _transmittance(origins, dirs, t_near, t_far, step, t_stop, grid, field, out):
    """out (R,): exp(-sum sigma dt) along each ray from t_near to t_far in equal steps of `step`
    (the last one cut at t_far), sigma the voxel field's at each step's midpoint, 0 in cells the
    occupancy grid knows empty; a ray stops once its transmittance falls under t_stop (what it has
    then, under t_stop, is written); a ray with a non-finite origin or direction crosses no field
    (1), as in the reference. `render.transmittance_reference` is its definition."""
    lo, hi, res, mask, use_mask = grid
    for r in prange(origins.shape[0]):
        o = origins[r]
        d = dirs[r]
        tau = 0.0  # float64, as the reference's sum
        tau_stop = -math.log(max(t_stop, 1e-30))
        span = t_far[r] - t_near[r]
        n_steps = int(math.ceil(span / step)) + 1 if span > 0 else 0  # NaN: none (T = 1), never an endless loop
        for k in range(n_steps):
            t0 = t_near[r] + np.float32(k) * step
            if t0 >= t_far[r]:
                break
            t1 = min(t_near[r] + np.float32(k + 1) * step, t_far[r])
            tm = np.float32(0.5) * (t0 + t1)
            if not use_mask or _occupied(o, d, tm, lo, hi, res, mask):
                sigma = _voxel_sigma(o[0] + d[0] * tm, o[1] + d[1] * tm, o[2] + d[2] * tm, field)
                tau += sigma * (t1 - t0)
                if tau > tau_stop:
                    break
        out[r] = math.exp(-tau)


def transmittance_voxel(origins: torch.Tensor, dirs: torch.Tensor, start: torch.Tensor, bundle, *, step: float,
                        t_stop: float = 0.0) -> np.ndarray:
    """`render.transmittance_reference` for a voxel-grid field on CPU in one pass a ray
    (`_transmittance`): (R,) float32 transmittance of the field from `start` (R,) along each ray
    to its exit from the box, in steps of `step` (the field's units); a ray stops once it falls
    under t_stop (then only `< t_stop` is exact)."""
    t_near, t_far = ray_box(origins, dirs, bundle.aabb)
    t_near = torch.maximum(t_near, start.to(t_near.dtype))
    occ = bundle.occupancy
    if occ is not None:
        grid = Grid(occ.aabb[0].numpy().astype(np.float32), occ.aabb[1].numpy().astype(np.float32),
                    np.array(occ.resolution, np.int64), occ.mask.numpy(), True)
    else:
        grid = Grid(np.zeros(3, np.float32), np.ones(3, np.float32), np.ones(3, np.int64), np.ones((1, 1, 1), np.bool_), False)
    out = np.empty(len(origins), np.float32)
    _transmittance(origins.detach().contiguous().numpy(), dirs.detach().contiguous().numpy(),
                   t_near.contiguous().numpy(), t_far.contiguous().numpy(), np.float32(step), float(t_stop), grid,
                   voxel_density(bundle.field), out)
    return out
