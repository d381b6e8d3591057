"""Shelter: the first surface along a particle's fall line, from a map made once per scene.

A `FallMap` casts one ray per cell along the (mean) fall direction from a plane above the scene;
a point farther along its fall line than the first surface is sheltered: rain and snow do not
reach it and it stays dry. `_reference.sheltered_reference` asks Embree per point along each point's own
direction and defines correct.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...config import ConfigError, check_fits

SHELTER_CELL_M = 0.1
MAP_BYTES_PER_CELL = 128
"""Memory per cell of a fall or puddle map while it is cast: cell indices, centres, an origin,
the hit record — rounded up from the arrays it holds."""
"""Fall-map resolution: a shelter's edge is placed within half a cell (5 cm)."""
SHELTER_TOL_M = 0.05
"""A point within this of the first surface along its fall line counts as on it (exposed):
grid interpolation error of sloped surfaces at 10 cm cells, plus float32 rounding."""
PARTICLE_TOL_M = 0.0
"""Particles are not on a surface: no tolerance."""


MAP_REACH_M = 100.0
"""Fall and puddle maps cover the scene only this far (horizontally) from the cameras, plus the
spawn box's reach: beyond it a surface counts as open to the rain (wet, no shelter, no puddle).
There a 0.1 m cell subtends 1 mrad, under a pixel of a 640-px, 60-degree frame, so a shelter
edge or a puddle could not be placed within a pixel anyway. The street (120 m long) lies inside
it whole from any camera on it, so its maps are unchanged; a 1e6-m-wide mesh's whole map would
need ~11 PB, its neighbourhood's ~0.8 GB."""


def camera_neighbourhood(bounds: np.ndarray, cameras, *, up: np.ndarray, reach_m: float) -> np.ndarray:
    """The scene's `bounds` (2, 3) cut, along the horizontal axes, to the cameras' eyes +- reach_m
    (the vertical extent is kept: a tall occluder still shelters). No cameras: `bounds`."""
    bounds = np.asarray(bounds, np.float64)
    if not cameras:
        return bounds
    eyes = np.array([np.asarray(c.c2w, np.float64)[:3, 3] for c in cameras])
    lo, hi = bounds[0].copy(), bounds[1].copy()
    for a in np.flatnonzero(np.abs(np.asarray(up, np.float64)) < 0.5):  # horizontal axes
        lo[a] = min(max(lo[a], eyes[:, a].min() - reach_m), hi[a])
        hi[a] = max(min(hi[a], eyes[:, a].max() + reach_m), lo[a])
    return np.stack([lo, hi])


def dot3(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) . (3,) -> (N,), by columns: numpy's matmul takes a BLAS path ~10x slower here."""
    return p[:, 0] * v[0] + p[:, 1] * v[1] + p[:, 2] * v[2]


def plane_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to `up` (x and y for +Z up)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - up * (a @ up)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


@dataclass(frozen=True)
class FallMap:
    """Distance along the fall direction from a plane above the scene to the first surface.

    dist: (ny, nx) float32 metres on a grid of `cell_m` cells starting at `origin` (plane
    coordinates along e1, e2), inf where the fall line meets nothing. top: height (along up) of
    the plane; fall_dir: (3,) unit, pointing down-ish.
    """

    dist: np.ndarray
    origin: np.ndarray
    cell_m: float
    top: float
    fall_dir: np.ndarray
    up: np.ndarray
    e1: np.ndarray
    e2: np.ndarray

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points -> (distance of each point below the plane along fall_dir, distance
        of the first surface on its fall line) (N,), (N,); inf off the map."""
        p = np.asarray(points).reshape(-1, 3)
        s = (self.top - dot3(p, self.up)) / -(self.fall_dir @ self.up)
        # where the fall line crosses the plane, in plane coordinates
        qu = dot3(p, self.e1) - s * (self.fall_dir @ self.e1)
        qv = dot3(p, self.e2) - s * (self.fall_dir @ self.e2)
        i = np.floor((qv - self.origin[1]) / self.cell_m).astype(np.int64)
        j = np.floor((qu - self.origin[0]) / self.cell_m).astype(np.int64)
        ny, nx = self.dist.shape
        on = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        first = np.full(len(p), np.inf)
        first[on] = self.dist[i[on], j[on]]
        return s, first

    def sheltered(self, points: np.ndarray, *, tol_m: float = SHELTER_TOL_M) -> np.ndarray:
        """(N, 3) -> (N,) bool: more than tol_m below the first surface along the fall line
        (hence dry). Surface points need the tolerance to count as on their own surface;
        particles use 0 (`PARTICLE_TOL_M`): one just under the ground is sheltered by it."""
        s, first = self.lookup(points)
        return s > first + tol_m


def build_fall_map(caster, bounds: np.ndarray, *, up: np.ndarray, fall_dir: np.ndarray, cell_m: float = SHELTER_CELL_M,
                   where: str = "rain") -> FallMap:
    """Cast one ray per cell along `fall_dir` from a plane above `bounds` (2, 3)."""
    up = np.asarray(up, dtype=np.float64)
    d = np.asarray(fall_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    if d @ up > -0.05:
        raise ConfigError("fall direction must point downward (wind too strong for the fall speed?)")
    e1, e2 = plane_basis(up)
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]], np.float64)
    top = float((corners @ up).max()) + 1.0
    # fall lines through the scene cross the top plane at corners shifted back along -d
    s = (top - corners @ up) / -(d @ up)
    q = corners - s[:, None] * d[None, :]
    uv = np.concatenate([np.stack([corners @ e1, corners @ e2], 1), np.stack([q @ e1, q @ e2], 1)])
    lo = uv.min(0) - cell_m
    nf = np.ceil((uv.max(0) + cell_m - lo) / cell_m)
    check_fits(where, float(nf[0]) * float(nf[1]) * MAP_BYTES_PER_CELL,
               f"the shelter map of the scene ({nf[0]:.3g} x {nf[1]:.3g} cells of {cell_m:g} m)",
               hint="the scene is too wide for falling particles' shelter; crop the mesh")
    n = nf.astype(int)
    jj, ii = np.meshgrid(np.arange(n[0]), np.arange(n[1]))
    cu = lo[0] + (jj.ravel() + 0.5) * cell_m
    cv = lo[1] + (ii.ravel() + 0.5) * cell_m
    origins = cu[:, None] * e1 + cv[:, None] * e2 + top * up
    hits = caster.intersect(origins.astype(np.float32), np.broadcast_to(d.astype(np.float32), origins.shape))
    return FallMap(hits.t.reshape(n[1], n[0]).astype(np.float32), lo, float(cell_m), top, d, up, e1, e2)


