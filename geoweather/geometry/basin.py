"""Where water can stand: a 2D height map of the ground over a plane, and the flood fill of it.

The height map (`HeightMap`) is sampled by the flood's `weather.flood.stages.basin_height_map`
(geometry casts no rays) with downward Embree rays, one per cell, that pass through what is not
ground (roofs, bridges, cars, trees: water flows under them) until they reach a ground-labelled
face; a scene without ground labels takes the first upward-facing surface. The flood fill then
keeps the cells below the water level connected (4-neighbour: water does not leak through a
corner) to the chosen sources or to the border of the map: a raised plaza stays dry, a dip
connected to the flood becomes a pond, and a sealed depression stays dry unless a source lies in it.
The same map gives puddles: a low level with sources where rain collects.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .planes import Plane

# How many non-ground layers (roof, deck, car, canopy) a downward ray may pass through.
MAX_PEEL_LAYERS = 6
# A surface counts as facing up (ground-like) in unlabelled scenes above this n.up.
UPWARD_COS = 0.5
# Memory per cell of the height map while it is sampled: two coordinates, an origin, a height,
# the ray's hit record (t, face, normal, point) — 96 bytes, rounded up from what the arrays hold.
BYTES_PER_CELL = 96
# Heights of cells where no ground was found (off the mesh, holes): open to the water.
NO_GROUND = -np.inf


@dataclass(frozen=True)
class HeightMap:
    """Ground height above `plane` on a regular grid in the plane's (e1, e2) frame.

    heights: (nx, ny) float64 metres (NO_GROUND where no ground was found); cell (i, j) covers
    plane coordinates [x0 + i c, x0 + (i + 1) c) x [y0 + j c, ...) with c = cell_m.
    """

    plane: Plane
    x0: float
    y0: float
    cell_m: float
    heights: np.ndarray

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (i, j) of plane coordinates xy (N, 2) and whether each is inside the map."""
        ij = np.floor((np.asarray(xy, np.float64) - [self.x0, self.y0]) / self.cell_m).astype(np.int64)
        nx, ny = self.heights.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        return np.clip(ij[:, 0], 0, nx - 1), np.clip(ij[:, 1], 0, ny - 1), inside

    def plane_coords(self, points: np.ndarray) -> np.ndarray:
        e1, e2 = self.plane.frame()
        p = np.asarray(points, np.float64) - self.plane.origin
        return np.stack([p @ e1, p @ e2], axis=1)


def flood_fill(heights: np.ndarray, level: float, *, sources: np.ndarray | None = None) -> np.ndarray:
    """Cells under water: below `level` and 4-connected, through such cells, to a source.

    heights: (nx, ny); sources: (K, 2) int cell indices, or None for the map's border (the flood
    comes from outside the scene). -> (nx, ny) bool. scipy's connected-component labelling.
    """
    from scipy import ndimage

    below = heights < level
    comp, _ = ndimage.label(below)  # default structure: 4-connectivity in 2D
    seeds = _seed_mask(heights.shape, sources)
    keep = np.unique(comp[seeds & below])
    keep = keep[keep > 0]
    return np.isin(comp, keep)


def flood_fill_reference(heights: np.ndarray, level: float, *, sources: np.ndarray | None = None) -> np.ndarray:
    """Plain breadth-first flood fill, the reference for `flood_fill`."""
    from collections import deque

    below = heights < level
    nx, ny = heights.shape
    wet = np.zeros_like(below)
    q = deque((int(i), int(j)) for i, j in zip(*np.nonzero(_seed_mask(heights.shape, sources) & below)))
    for i, j in q:
        wet[i, j] = True
    while q:
        i, j = q.popleft()
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < nx and 0 <= b < ny and below[a, b] and not wet[a, b]:
                wet[a, b] = True
                q.append((a, b))
    return wet


def _seed_mask(shape: tuple[int, int], sources: np.ndarray | None) -> np.ndarray:
    seeds = np.zeros(shape, bool)
    if sources is None:
        seeds[0, :] = seeds[-1, :] = seeds[:, 0] = seeds[:, -1] = True
    else:
        s = np.asarray(sources, np.int64).reshape(-1, 2)
        ok = (s[:, 0] >= 0) & (s[:, 0] < shape[0]) & (s[:, 1] >= 0) & (s[:, 1] < shape[1])
        seeds[s[ok, 0], s[ok, 1]] = True
    return seeds
