"""`MetaballGrid`: sigma_snow (ClimateNeRF supp. Eq. 17/22) evaluated locally through a hash grid.

Space is cut into cubic cells of side R_max (the largest radius); each cell lists every ball
whose sphere reaches into it (a ball meets at most 3 x 3 x 3 cells), so evaluating a point is
one binary search over the sorted occupied cells and a loop over that cell's list, whatever the
mix of radii. `physics.metaballs.field_reference` (a cKDTree) defines what "correct" is.

Three queries, all pure functions of the grid:
- `evaluate(points)`: the density, its gradient, the density-weighted height above the balls'
  surfaces ("side": negative under the surface the snow lies on) and a density-weighted mean of
  a per-ball attribute (the underlying albedo);
- `march(origins, dirs, tmax, tau, step=...)`: the dense volume-marching reference: fixed steps
  through every cell a ball can reach (empty cells are skipped whole), first crossing of tau
  refined by bisection;
- the same with `sphere=True`: sphere tracing, steps of (tau - sigma) / L with L the Lipschitz
  bound of the balls around the current cell.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from ..jit import numba

njit, prange = numba.njit, numba.prange

from .metaballs import POLY6_LIPSCHITZ

BISECTION_STEPS = 24  # step / 2^24: far below float32 resolution of any ray distance here
_CELL_EPS = 1e-6  # relative nudge past a cell face so a skipped cell is left, not re-entered


# --- the kernels' structured arguments (namedtuples of arrays and scalars, which numba reads as
# tuples: unpacked on entry, the loops compile as with separate arguments) ----------------------
GridIndex = namedtuple("GridIndex", "origin inv_cell cell dims keys start members")
"""The hash grid: origin (3,), 1 / cell and cell (float), dims (3,) int64, the sorted occupied
cell keys (C,), start (C + 1,) ranges into members (ball ids)."""
Balls = namedtuple("Balls", "centres radii sigmas normals attr")
"""The balls: centres (M, 3), radii, sigmas (M,), normals (M, 3), attr (M,), float64."""
RayMarch = namedtuple("RayMarch", "o d tmax tau step sphere")
"""`_march`'s rays and rule: o, d (N, 3), tmax (N,) float64, the threshold tau, the step and
whether to sphere-trace."""


@dataclass(frozen=True)
class MetaballGrid:
    """Balls and the cells they reach. centres (M, 3) f64, radii (M,), sigmas (M,), normals
    (M, 3), attr (M,) (any scalar to average, e.g. albedo); cell keys (C,) sorted int64 with
    [start[c], start[c + 1]) ranges into `members` (ball ids); origin (3,), cell size, dims."""

    centres: np.ndarray
    radii: np.ndarray
    sigmas: np.ndarray
    normals: np.ndarray
    attr: np.ndarray
    keys: np.ndarray
    start: np.ndarray
    members: np.ndarray
    origin: np.ndarray
    cell: float
    dims: np.ndarray

    @classmethod
    def build(cls, centres, radii, sigmas, normals=None, attr=None) -> "MetaballGrid":
        centres = np.asarray(centres, np.float64).reshape(-1, 3)
        m = len(centres)
        radii = np.asarray(radii, np.float64).reshape(m)
        sigmas = np.asarray(sigmas, np.float64).reshape(m)
        normals = np.zeros((m, 3)) if normals is None else np.asarray(normals, np.float64).reshape(m, 3)
        attr = np.zeros(m) if attr is None else np.asarray(attr, np.float64).reshape(m)
        cell = float(radii.max()) if m else 1.0
        lo = centres.min(0) - 2 * cell if m else np.zeros(3)
        hi = centres.max(0) + 2 * cell if m else np.ones(3)
        dims = np.floor((hi - lo) / cell).astype(np.int64) + 1
        home = np.floor((centres - lo) / cell).astype(np.int64)
        pairs_cell, pairs_ball = [], []
        ids = np.arange(m)
        for off in np.ndindex(3, 3, 3):
            c = home + (np.asarray(off) - 1)
            # the sphere reaches the cell if its centre is within R of the cell's box
            box_lo = lo + c * cell
            gap = np.maximum(np.maximum(box_lo - centres, centres - (box_lo + cell)), 0.0)
            ok = np.einsum("ij,ij->i", gap, gap) < radii**2
            pairs_cell.append((c[ok, 0] * dims[1] + c[ok, 1]) * dims[2] + c[ok, 2])
            pairs_ball.append(ids[ok])
        pc = np.concatenate(pairs_cell) if m else np.zeros(0, np.int64)
        pb = np.concatenate(pairs_ball) if m else np.zeros(0, np.int64)
        order = np.argsort(pc, kind="stable")
        pc, pb = pc[order], pb[order]
        keys, first = np.unique(pc, return_index=True)
        start = np.append(first, len(pc)).astype(np.int64)
        return cls(centres, radii, sigmas, normals, attr, keys.astype(np.int64), start, pb.astype(np.int64), lo, cell, dims)

    @property
    def n_balls(self) -> int:
        return len(self.radii)

    def _index(self) -> GridIndex:
        return GridIndex(self.origin, 1.0 / self.cell, self.cell, self.dims, self.keys, self.start, self.members)

    def _balls(self) -> Balls:
        return Balls(self.centres, self.radii, self.sigmas, self.normals, self.attr)

    def evaluate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """points (N, 3) -> field (N,), grad (N, 3), side (N,) metres, attr mean (N,); float64.

        side = sum_i K_i (x - x_i).n_i / sum_i K_i, 0 where no ball reaches; attr likewise.
        """
        p = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
        n = len(p)
        f, s, a = np.zeros(n), np.zeros(n), np.zeros(n)
        g = np.zeros((n, 3))
        if n and self.n_balls:
            _evaluate(p, self._index(), self._balls(), f, g, s, a)
        return f, g, s, a

    def march(self, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray, tau: float, *, step: float, sphere: bool = False) -> np.ndarray:
        """Distance to the first point where sigma_snow >= tau along each ray, inf if none
        before tmax. origins, dirs (N, 3) (dirs unit); tmax (N,) or scalar. -> (N,) float64.

        step: the fixed step (reference) or the smallest step (sphere tracing).
        """
        d = np.ascontiguousarray(np.asarray(dirs, np.float64).reshape(-1, 3))
        o = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), d.shape))
        tm = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, np.float64), (len(d),)))
        out = np.full(len(d), np.inf)
        if len(d) and self.n_balls:
            _march(RayMarch(o, d, tm, float(tau), float(step), bool(sphere)), self._index(), self._balls(), out)
        return out


@njit(cache=True, inline="always")
def _find(keys, key):
    k = np.searchsorted(keys, key)
    if k < keys.shape[0] and keys[k] == key:
        return k
    return -1


@njit(cache=True, inline="always")
def _cell_index(x, y, z, index):
    """Index into index.keys (`GridIndex`) of the cell holding (x, y, z), -1 if no ball reaches it."""
    origin, inv_cell, dims, keys = index.origin, index.inv_cell, index.dims, index.keys
    ix = int(np.floor((x - origin[0]) * inv_cell))
    iy = int(np.floor((y - origin[1]) * inv_cell))
    iz = int(np.floor((z - origin[2]) * inv_cell))
    if ix < 0 or iy < 0 or iz < 0 or ix >= dims[0] or iy >= dims[1] or iz >= dims[2]:
        return -1
    return _find(keys, (ix * dims[1] + iy) * dims[2] + iz)


@njit(parallel=True, cache=True)
def _evaluate(p, index, balls, f, g, s, a):
    """`MetaballGrid.evaluate` of points p (N, 3) over `GridIndex` and `Balls` into field f (N,),
    gradient g (N, 3), side s (N,) and attr mean a (N,), float64 (outputs stay separate
    arguments: `jit`)."""
    start, members = index.start, index.members
    centres, radii, sigmas, normals, attr = balls
    for i in prange(p.shape[0]):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        k = _cell_index(x, y, z, index)
        if k < 0:
            continue
        fi = 0.0
        gx = 0.0
        gy = 0.0
        gz = 0.0
        si = 0.0
        ai = 0.0
        for q in range(start[k], start[k + 1]):
            b = members[q]
            ox = x - centres[b, 0]
            oy = y - centres[b, 1]
            oz = z - centres[b, 2]
            r2 = ox * ox + oy * oy + oz * oz
            R2 = radii[b] * radii[b]
            if r2 >= R2:
                continue
            u = 1.0 - r2 / R2
            kv = sigmas[b] * u * u * u  # Eq. 17
            fi += kv
            dk = -6.0 * sigmas[b] * u * u / R2
            gx += dk * ox
            gy += dk * oy
            gz += dk * oz
            si += kv * (ox * normals[b, 0] + oy * normals[b, 1] + oz * normals[b, 2])
            ai += kv * attr[b]
        f[i] = fi
        g[i, 0] = gx
        g[i, 1] = gy
        g[i, 2] = gz
        if fi > 0.0:
            s[i] = si / fi
            a[i] = ai / fi


@njit(cache=True, inline="always")
def _field_at(x, y, z, k, index, balls):
    """sigma_snow at (x, y, z) in the cell index.keys[k] (Eq. 17)."""
    start, members = index.start, index.members
    centres, radii, sigmas = balls.centres, balls.radii, balls.sigmas
    fi = 0.0
    for q in range(start[k], start[k + 1]):
        b = members[q]
        ox = x - centres[b, 0]
        oy = y - centres[b, 1]
        oz = z - centres[b, 2]
        r2 = ox * ox + oy * oy + oz * oz
        R2 = radii[b] * radii[b]
        if r2 < R2:
            u = 1.0 - r2 / R2
            fi += sigmas[b] * u * u * u
    return fi


@njit(cache=True, inline="always")
def _cell_of(x, y, z, origin, inv_cell):
    return (int(np.floor((x - origin[0]) * inv_cell)), int(np.floor((y - origin[1]) * inv_cell)),
            int(np.floor((z - origin[2]) * inv_cell)))


@njit(parallel=True, cache=True)
def _march(rays, index, balls, out):
    """`MetaballGrid.march` of `RayMarch` over `GridIndex` and `Balls` into out (N,)."""
    o, d, tmax, tau, step, sphere = rays
    origin, inv_cell, cell = index.origin, index.inv_cell, index.cell
    start, members = index.start, index.members
    radii, sigmas = balls.radii, balls.sigmas
    for i in prange(o.shape[0]):
        t = 0.0
        tm = tmax[i]
        cur = -2  # index of the cell whose Lipschitz bound is in lip
        lip = 0.0
        t_prev = 0.0
        have_prev = False
        while t < tm:
            x = o[i, 0] + t * d[i, 0]
            y = o[i, 1] + t * d[i, 1]
            z = o[i, 2] + t * d[i, 2]
            ix, iy, iz = _cell_of(x, y, z, origin, inv_cell)
            # distance to the exit of the current cell along the ray
            t_exit = 1e300
            for ax in range(3):
                di = d[i, ax]
                if di != 0.0:
                    ia = ix if ax == 0 else (iy if ax == 1 else iz)
                    base = origin[ax] + ia * cell
                    face = base + cell if di > 0 else base
                    pos = x if ax == 0 else (y if ax == 1 else z)
                    te = (face - pos) / di
                    if te < t_exit:
                        t_exit = te
            t_exit = t + max(t_exit, 0.0) + _CELL_EPS * cell
            k = _cell_index(x, y, z, index)
            if k < 0:
                # No ball reaches this cell: the density is zero in all of it; skip it whole.
                t_prev = t
                have_prev = True
                t = t_exit
                continue
            if k != cur:
                cur = k
                lip = 0.0
                for q in range(start[k], start[k + 1]):
                    lip += POLY6_LIPSCHITZ * sigmas[members[q]] / radii[members[q]]
            fi = _field_at(x, y, z, k, index, balls)
            if fi >= tau:
                if not have_prev:
                    out[i] = t  # the ray starts inside the snow
                    break
                lo = t_prev
                hi = t
                for _ in range(BISECTION_STEPS):
                    mid = 0.5 * (lo + hi)
                    xm = o[i, 0] + mid * d[i, 0]
                    ym = o[i, 1] + mid * d[i, 1]
                    zm = o[i, 2] + mid * d[i, 2]
                    km = _cell_index(xm, ym, zm, index)
                    fm = _field_at(xm, ym, zm, km, index, balls) if km >= 0 else 0.0
                    if fm >= tau:
                        hi = mid
                    else:
                        lo = mid
                out[i] = hi
                break
            t_prev = t
            have_prev = True
            dt = step
            if sphere and lip > 0.0:
                # |sigma(x + s d) - sigma(x)| <= L s while inside this cell: no crossing before
                # (tau - sigma) / L; never step past the cell whose bound that is.
                dt = max(step, (tau - fi) / lip)
                if t + dt > t_exit:
                    dt = max(t_exit - t, step)
            t = t + dt
