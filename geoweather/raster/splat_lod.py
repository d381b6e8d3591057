"""A level of detail for scene splats: distant cells of many small Gaussians drawn as one.

Far from the camera a pixel holds many small, faint splats (1M street splats at 640x360: the
road and facades near the horizon), and the tile kernel composites each of them there. The
level of detail replaces a cell's Gaussians by one moment-matched parent where the cell projects
to less than `SplatSettings.lod_px` pixels:

* cells: a grid of side `cell_m` (level 0), 2 cell_m (level 1), ... over the splat, nested (each
  level's cell holds whole cells of the level below), built once per model (`splat_lod`);
* a parent: weights w_i = o_i s_a s_b (opacity times the disc's area, s_a s_b its two largest
  standard deviations), mean and covariance the weighted moments of its Gaussians (the children's
  own covariances plus their spread), SH the weighted mean (the colour, before 3DGS's clamp, is
  linear in it), opacity the children's summed coverage sum o_i s_a s_b over the parent's
  S_a S_b, clamped to [max child opacity, 0.99];
* per frame (`lod_active`): a level's cell is drawn as its parent where cell side * f / z of its
  centre < lod_px and no coarser cell that holds it is; a Gaussian is drawn where none of its
  cells is. Behind the camera (z at or under the near plane) a cell is never merged.

lod_px = 0 is off: every Gaussian, the exact image (`SplatSettings.lod_px`). The projection
kernel skips the Gaussians `lod_active` leaves out (`raster.splats`); the reference is the same
rasterizer on the drawn Gaussians gathered into a model of their own (tests/raster/test_splat_lod.py).
The bench rows `splat/street_640x360/clear_lod*` and `all_lod*` give time against error.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .splats import rotmats_to_quats

LOD_LEVELS = 3
"""Levels of cells: sides cell_m, 2 cell_m, 4 cell_m."""
LOD_CELL_SPREADS = 4.0
"""Level 0's cell side: this many times the median of the Gaussians' largest standard deviation
(a cell holds a few children across on a surface of touching discs)."""


@dataclass(frozen=True)
class SplatLOD:
    """A model's cells. merged: the `SplatModel` of its N Gaussians followed by every level's
    parents (level 0's first); n_leaf N; cell_m level 0's side; per level L: cells[L] (N,) int64
    each Gaussian's cell, centres[L] (K_L, 3) float64 the cells' parents' means, up[L] (K_L,)
    int64 the cell of level L + 1 holding it (empty for the top level), start[L] where its
    parents begin in merged."""

    merged: object
    n_leaf: int
    cell_m: float
    cells: tuple
    centres: tuple
    up: tuple
    start: tuple


def _moments(means, cov, w, cover, omax, sh, cell: np.ndarray, k: int):
    """The weighted moments of k cells (cell (N,) int64 in [0, k)) of Gaussians with means (N, 3),
    covariances (N, 3, 3), weights w (N,), coverage sums cover (N,), max opacities omax (N,) and sh
    (N, K, 3) -> the same of the cells' parents. Exact for cells of cells: a set's moments are its
    subsets' (their covariance plus their spread), so level L + 1 is built from level L's parents."""
    wsum = np.bincount(cell, w, k)
    mu = np.stack([np.bincount(cell, w * means[:, c], k) for c in range(3)], -1) / wsum[:, None]
    d = means - mu[cell]
    c_i = cov + d[:, :, None] * d[:, None, :]
    out = np.stack([np.bincount(cell, w * c_i[:, a, b], k) for a in range(3) for b in range(3)], -1)
    out = out.reshape(k, 3, 3) / wsum[:, None, None]
    om = np.zeros(k)
    np.maximum.at(om, cell, omax)
    kk = sh.shape[1]
    shp = np.stack([np.bincount(cell, w * sh[:, j, c], k) for j in range(kk) for c in range(3)], -1)
    return mu, out, wsum, np.bincount(cell, cover, k), om, (shp / wsum[:, None]).reshape(k, kk, 3)


def _gaussian(cov, cover, omax):
    """A parent's scales, quats and opacity from its covariance (K, 3, 3), coverage and children's
    max opacity (module docstring)."""
    ev, vec = np.linalg.eigh(cov)
    ev = np.maximum(ev, 1e-16)
    vec[np.linalg.det(vec) < 0, :, 0] *= -1  # a rotation, not a reflection
    scales = np.sqrt(ev)  # ascending
    return scales, rotmats_to_quats(vec), np.clip(cover / (scales[:, 1] * scales[:, 2]), omax, 0.99)


def build_lod(model, *, cell_m: float | None = None, levels: int = LOD_LEVELS) -> SplatLOD:
    """The cells and parents of `model` (`raster.splats.SplatModel`); cell_m None: LOD_CELL_SPREADS
    times the median largest standard deviation."""
    from .splats import SplatModel, quats_to_rotmats

    n = len(model)
    if cell_m is None:
        cell_m = LOD_CELL_SPREADS * float(np.median(model.scales.max(1))) if n else 1.0
        if not cell_m > 0:  # most Gaussians of zero size: a cell from the splat's extent instead
            extent = float(np.ptp(model.means.astype(np.float64), 0).max()) if n else 0.0
            cell_m = extent / 2**20 if extent > 0 else 1.0
    if not cell_m > 0:
        raise ValueError(f"splat level of detail: cell side must be > 0 m, got {cell_m!r}")
    means = model.means.astype(np.float64)
    origin = means.min(0) if n else np.zeros(3)
    ijk0 = np.floor((means - origin) / cell_m).astype(np.int64)
    o = model.opacities.astype(np.float64)
    s = np.sort(model.scales.astype(np.float64), axis=1)
    area = s[:, 1] * s[:, 2]
    m = quats_to_rotmats(model.quats) * model.scales.astype(np.float64)[:, None, :]
    state = (means, m @ m.transpose(0, 2, 1), np.maximum(o * area, 1e-30), o * area, o, model.sh.astype(np.float64))
    cells, centres, ups, starts, parts = [], [], [], [], []
    start = n
    member = np.arange(n)  # each Gaussian's entry in the level below's state
    for lvl in range(levels):
        ijk = ijk0 >> lvl  # nested: level L + 1's cell holds whole cells of level L
        # the cell of each: its (i, j, k) row itself (a key packed into one int64 collided past 2^21
        # cells an axis, merging far-apart Gaussians); the same lexicographic order
        _, cell = np.unique(ijk, axis=0, return_inverse=True)
        cell = cell.reshape(-1).astype(np.int64)
        k = int(cell.max()) + 1 if n else 0
        below = np.zeros(len(state[0]), np.int64)
        below[member] = cell  # the cell of each entry of the level below (its Gaussians share it)
        state = _moments(*state, below, k)
        if lvl:
            ups.append(below)  # the level below's cell -> its cell here
        cells.append(cell)
        centres.append(state[0])
        starts.append(start)
        start += k
        parts.append((state[0], *_gaussian(state[1], state[3], state[4]), state[5]))
        member = cell
    if levels:
        ups.append(np.zeros(0, np.int64))  # the top level has none above
    cat = lambda i, own: np.concatenate([own] + [p[i] for p in parts])  # noqa: E731
    merged = SplatModel(cat(0, model.means), cat(1, model.scales), cat(2, model.quats), cat(3, model.opacities),
                        cat(4, model.sh), model.sh_rotation)
    return SplatLOD(merged, n, float(cell_m), tuple(cells), tuple(centres), tuple(ups), tuple(starts))


def splat_lod(model) -> SplatLOD:
    """`build_lod(model)`, built once per model and kept on it."""
    lod = model.__dict__.get("_lod")
    if lod is None:
        lod = build_lod(model)
        object.__setattr__(model, "_lod", lod)
    return lod


def lod_active(lod: SplatLOD, camera, lod_px: float, near_m: float) -> np.ndarray:
    """(len(lod.merged),) bool: the Gaussians and parents drawn in `camera` at lod_px (module
    docstring)."""
    w2c = np.asarray(camera.w2c, np.float64)
    f = max(float(camera.fx), float(camera.fy))
    levels = len(lod.cells)
    active = np.zeros(len(lod.merged), np.bool_)
    covered = None  # per cell of the level above: it or a coarser cell holding it is drawn merged
    for lvl in range(levels - 1, -1, -1):
        c = lod.centres[lvl]
        z = c @ w2c[2, :3] + w2c[2, 3]
        side = lod.cell_m * 2 ** lvl
        use = (z > near_m) & (side * f < lod_px * z)
        above = np.zeros(len(c), np.bool_) if covered is None else covered[lod.up[lvl]]
        use &= ~above
        active[lod.start[lvl]: lod.start[lvl] + len(c)] = use
        covered = above | use
    active[: lod.n_leaf] = True if covered is None else ~covered[lod.cells[0]]
    return active
