"""numba kernels of the roof evidence (`field.shelter`): sightlines through a baked density
grid, the second pass behind their stops, the fall rays' optical depth. Inputs come as small
records (`Grid`, `Rays`, `March`); the numpy definitions are in `_reference.py`. Measured
(/work/s16/shelter/gain.py, 16 k rays of 3 fox cameras on its box/256 bake, one thread, loaded):
the sightlines 0.26 s against the reference's 6.5 s (25x), identical flags."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange


class Grid(NamedTuple):
    """A density grid: sigma (nx, ny, nz) float32 per unit length, cell i spanning lo + [i, i + 1) voxel."""

    sigma: np.ndarray
    lo: np.ndarray  # (3,) float64
    voxel: float


class Rays(NamedTuple):
    """Rays (R rows): origins, unit dirs (R, 3) float64, and the span [tn, tf) (R,) each marches."""

    o: np.ndarray
    d: np.ndarray
    tn: np.ndarray
    tf: np.ndarray


class March(NamedTuple):
    """The sightlines' step (half a cell), the optical depth they stop at, the seen-past distance,
    and the least |d . n| at which a pass counts as seen past (0: every pass; `ShelterConfig.cross_cos`)."""

    step: float
    reach_tau: float
    past: float
    cross_cos: float


@njit(inline="always")
def _crosses(normal, i, j, k, dx, dy, dz, cross_cos):
    # whether a sightline in (dx, dy, dz) crosses cell (i, j, k)'s surface steeply enough for its
    # pass to count: |d . n| >= cross_cos, n the cell's unit normal (3, nx, ny, nz); a zero normal
    # (no gradient: no surface to graze) always counts, and so does every pass at cross_cos 0
    if cross_cos <= 0.0:
        return True
    nx, ny, nz = normal[0, i, j, k], normal[1, i, j, k], normal[2, i, j, k]
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        return True
    return abs(dx * nx + dy * ny + dz * nz) >= cross_cos


@njit(inline="always")
def _cell(shape, lo, voxel, x, y, z):
    # the cell of a grid of `shape` holding (x, y, z); (-1, -1, -1) outside it
    i = int(math.floor((x - lo[0]) / voxel))
    j = int(math.floor((y - lo[1]) / voxel))
    k = int(math.floor((z - lo[2]) / voxel))
    if i < 0 or j < 0 or k < 0 or i >= shape[0] or j >= shape[1] or k >= shape[2]:
        return -1, -1, -1
    return i, j, k


@njit(inline="always")
def _cell_sigma(sigma, lo, voxel, x, y, z):
    # the cell holding (x, y, z) and its density; (-1, -1, -1, 0) outside the grid
    i, j, k = _cell(sigma.shape, lo, voxel, x, y, z)
    if i < 0:
        return -1, -1, -1, 0.0
    return i, j, k, float(sigma[i, j, k])


@njit(parallel=True, cache=True)
def sightlines_kernel(grid, normal, rays, march, reached, passed, stop):
    """One camera's rays (R, 3) from tn to tf (R,): stop (R,) where each ray's optical depth
    first exceeds reach_tau (inf: it leaves the box first); reached / passed (nx, ny, nz) uint8
    set to 1 at the cells of the steps [t0, t1) (the cell of their midpoint) the ray enters with
    T >= reach_t (t0 <= stop: the step the ray stops in is reached, however dense) / whose far
    end plus past it still has T >= reach_t (t1 + past <= stop) and that the ray crosses, not
    grazes (`_crosses`: normal (3, nx, ny, nz) float32 unit normals, read only where cross_cos
    > 0). The outputs stay plain arguments (numba's parallel loops lose writes into arrays held
    in a tuple: `_march_kernels`)."""
    sigma, lo, voxel = grid
    o, d, tn, tf = rays
    step, reach_tau, past, cross_cos = march
    R = o.shape[0]
    for r in prange(R):
        st = np.inf
        if tf[r] > tn[r]:
            n = int(math.ceil((tf[r] - tn[r]) / step))
            tau = 0.0
            for s in range(n):
                t0 = tn[r] + s * step
                t1 = min(tn[r] + (s + 1) * step, tf[r])
                tm = 0.5 * (t0 + t1)
                i, j, k, sg = _cell_sigma(sigma, lo, voxel, o[r, 0] + d[r, 0] * tm, o[r, 1] + d[r, 1] * tm, o[r, 2] + d[r, 2] * tm)
                dtau = sg * (t1 - t0)
                if tau + dtau > reach_tau:
                    st = t0 + (reach_tau - tau) / sg
                    break
                tau += dtau
            for s in range(n):
                t0 = tn[r] + s * step
                if t0 > st:
                    break
                t1 = min(tn[r] + (s + 1) * step, tf[r])
                tm = 0.5 * (t0 + t1)
                i, j, k, sg = _cell_sigma(sigma, lo, voxel, o[r, 0] + d[r, 0] * tm, o[r, 1] + d[r, 1] * tm, o[r, 2] + d[r, 2] * tm)
                if i >= 0:
                    reached[i, j, k] = 1
                    if t1 + past <= st and _crosses(normal, i, j, k, d[r, 0], d[r, 1], d[r, 2], cross_cos):
                        passed[i, j, k] = 1
        stop[r] = st


@njit(parallel=True, cache=True)
def hidden_kernel(attested, lo, voxel, rays, step, stop, hid_att, hid_un):
    """The second pass over one camera's rays (R, 3) with their stops (R,) from `sightlines_kernel`:
    the cells of the steps past each finite stop to the box exit (those the camera does not
    reach) set to 1 in hid_att where the cell the ray stopped in (its stop step's midpoint's, the
    one `sightlines_kernel` marked reached) is `attested` (nx, ny, nz)
    bool, else in hid_un (a camera that stopped in unattested density saw nothing behind it)."""
    o, d, tn, tf = rays
    for r in prange(o.shape[0]):
        st = stop[r]
        if not (st < np.inf) or tf[r] <= tn[r]:
            continue
        n = int(math.ceil((tf[r] - tn[r]) / step))
        s0 = min(max(0, int(math.floor((st - tn[r]) / step))), n - 1)  # the step the ray stopped in
        tm = 0.5 * (tn[r] + s0 * step + min(tn[r] + (s0 + 1) * step, tf[r]))  # its midpoint: the cell it marked reached
        i, j, k = _cell(attested.shape, lo, voxel, o[r, 0] + d[r, 0] * tm, o[r, 1] + d[r, 1] * tm, o[r, 2] + d[r, 2] * tm)
        att = i >= 0 and attested[i, j, k]
        for s in range(s0, n):
            t0 = tn[r] + s * step
            if t0 <= st:
                continue
            t1 = min(tn[r] + (s + 1) * step, tf[r])
            tm = 0.5 * (t0 + t1)
            i, j, k = _cell(attested.shape, lo, voxel, o[r, 0] + d[r, 0] * tm, o[r, 1] + d[r, 1] * tm, o[r, 2] + d[r, 2] * tm)
            if i >= 0:
                if att:
                    hid_att[i, j, k] = 1
                else:
                    hid_un[i, j, k] = 1


@njit(parallel=True, cache=True)
def add_flags_kernel(a, b, n_a, n_b):
    """n_a += a, n_b += b, the flags reset to 0; all (C,) flat views, cells split over threads."""
    for c in prange(a.shape[0]):
        if a[c]:
            n_a[c] += 1
            a[c] = 0
        if b[c]:
            n_b[c] += 1
            b[c] = 0


@njit(parallel=True, cache=True)
def fall_tau_kernel(grid, rays, step, tau_max, out):
    """Optical depth (R,) of rays through a density grid (nearest cell, midpoint steps), each
    stopped once it exceeds tau_max (beyond, only "> tau_max" is exact)."""
    sigma, lo, voxel = grid
    o, d, tn, tf = rays
    for r in prange(o.shape[0]):
        tau = 0.0
        if tf[r] > tn[r]:
            n = int(math.ceil((tf[r] - tn[r]) / step))
            for s in range(n):
                t0 = tn[r] + s * step
                t1 = min(tn[r] + (s + 1) * step, tf[r])
                tm = 0.5 * (t0 + t1)
                i, j, k, sg = _cell_sigma(sigma, lo, voxel, o[r, 0] + d[r, 0] * tm, o[r, 1] + d[r, 1] * tm, o[r, 2] + d[r, 2] * tm)
                tau += sg * (t1 - t0)
                if tau > tau_max:
                    break
        out[r] = tau
