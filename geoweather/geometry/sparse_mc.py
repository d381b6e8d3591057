"""Marching cubes on a sparse set of blocks, each at its own resolution (scikit-image's Lewiner).

The world is tiled by cubic blocks of side `block_m`; only listed blocks are computed, each on a
lattice of n cells per side (n a power of two, h = block_m / n). Neighbouring blocks of the same
n share their boundary lattice exactly, so their surfaces join without cracks. Where the
resolution changes, each block extends one cell into its neighbour (the overlap hides the
crack: both surfaces approximate the same level set to well under a cell). Blocks of one n are
stacked along x into one volume, with the cells that would join two stacked blocks masked off,
so scikit-image runs once per resolution and chunk instead of once per block.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

PAD = 1  # cells of overlap toward a neighbour of another resolution
MAX_CHUNK_VERTICES = 2_000_000  # lattice vertices evaluated per call of the field


def sparse_marching_cubes(field_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], blocks: np.ndarray,
                          cells: np.ndarray, *, origin: np.ndarray, block_m: float, level: float,
                          progress=None) -> tuple[np.ndarray, np.ndarray]:
    """The level set {field = level} inside the listed blocks, with outward winding.

    field_fn(points (N, 3) float64) -> (values (N,), keep (N,) bool): keep False marks lattice
    vertices where no surface should be extracted (a cell is computed if any corner keeps).
    blocks: (B, 3) int block indices (block b spans origin + blocks[b] * block_m + [0, block_m]^3);
    cells: (B,) cells per side, powers of two. "Outward" means toward lower field values.
    -> vertices (V, 3) float32, faces (F, 3) int64 (vertices are not shared between blocks).
    """
    from skimage.measure import marching_cubes

    blocks = np.asarray(blocks, np.int64).reshape(-1, 3)
    cells = np.asarray(cells, np.int64).reshape(-1)
    origin = np.asarray(origin, np.float64)
    pad_tables = _pad_tables(blocks, cells)
    verts_out, faces_out, nv = [], [], 0
    for n in np.unique(cells):
        sel = np.flatnonzero(cells == n)
        h = block_m / n
        m = int(n) + 1 + 2 * PAD
        per_chunk = max(1, MAX_CHUNK_VERTICES // m**3)
        lattice = np.arange(m, dtype=np.float64) - PAD
        cell_region = np.full(m, 1, np.int64)
        cell_region[:PAD] = 0
        cell_region[PAD + n:] = 2
        for c0 in range(0, len(sel), per_chunk):
            idx = sel[c0:c0 + per_chunk]
            nb = len(idx)
            base = (blocks[idx] * n).astype(np.float64)  # lattice index of each block's corner
            gx = base[:, 0, None] + lattice[None]  # (nb, m)
            gy = base[:, 1, None] + lattice[None]
            gz = base[:, 2, None] + lattice[None]
            pts = np.empty((nb, m, m, m, 3))
            pts[..., 0] = gx[:, :, None, None]
            pts[..., 1] = gy[:, None, :, None]
            pts[..., 2] = gz[:, None, None, :]
            pts = origin + pts.reshape(-1, 3) * h
            val, keep = field_fn(pts)
            val = val.reshape(nb, m, m, m).astype(np.float32)
            keep = keep.reshape(nb, m, m, m)
            if progress is not None:
                progress.update(nb)
            if not (val.max() > level):
                continue
            # a cell is computed if it lies in the block (or in an overlap toward a neighbour of
            # another resolution) and one of its 8 corners keeps
            ck = np.zeros_like(keep)
            ck[:, :-1, :-1, :-1] = (keep[:, :-1, :-1, :-1] | keep[:, 1:, :-1, :-1] | keep[:, :-1, 1:, :-1]
                                    | keep[:, :-1, :-1, 1:] | keep[:, 1:, 1:, :-1] | keep[:, 1:, :-1, 1:]
                                    | keep[:, :-1, 1:, 1:] | keep[:, 1:, 1:, 1:])
            tab = pad_tables[idx]  # (nb, 3, 3, 3)
            reg = tab[:, cell_region[:, None, None], cell_region[None, :, None], cell_region[None, None, :]]
            cell_mask = ck & reg  # indexed by each cell's lowest corner
            if not cell_mask.any():
                continue
            # scikit-image reads a cell's mask at its highest corner; index 0 along the stacking
            # axis stays False, which masks the cells that would join two stacked blocks.
            mask = np.zeros_like(cell_mask)
            mask[:, 1:, 1:, 1:] = cell_mask[:, :-1, :-1, :-1]
            vol = val.reshape(nb * m, m, m)
            try:
                v, f, _, _ = marching_cubes(vol, level, mask=mask.reshape(vol.shape), allow_degenerate=False)
            except (ValueError, RuntimeError):  # no crossing inside the mask
                continue
            if len(f) == 0:
                continue
            v = v.astype(np.float64)
            b = np.floor((v[:, 0] + 0.5) / m).astype(np.int64)  # stacked block of each vertex
            v[:, 0] -= b * m
            world = origin + (base[b] - PAD + v) * h
            verts_out.append(world.astype(np.float32))
            # scikit-image winds toward increasing values; flip to wind outward
            faces_out.append(f[:, [0, 2, 1]].astype(np.int64) + nv)
            nv += len(v)
    if not verts_out:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    return np.concatenate(verts_out), np.concatenate(faces_out)


def _pad_tables(blocks: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(B, 3, 3, 3) bool: centre True; an outer entry True where the neighbour block at that
    offset exists with another resolution (the block then overlaps it by PAD cells)."""
    tab = np.zeros((len(blocks), 3, 3, 3), bool)
    tab[:, 1, 1, 1] = True
    if len(blocks) == 0:
        return tab
    lo = blocks.min(0) - 1
    dims = blocks.max(0) - lo + 2
    key = lambda b: ((b[:, 0] - lo[0]) * dims[1] + (b[:, 1] - lo[1])) * dims[2] + (b[:, 2] - lo[2])  # noqa: E731
    k = key(blocks)
    order = np.argsort(k)
    ks, cs = k[order], cells[order]
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if dx == dy == dz == 0:
                    continue
                nk = key(blocks + np.array([dx, dy, dz]))
                pos = np.minimum(np.searchsorted(ks, nk), len(ks) - 1)
                exists = ks[pos] == nk
                tab[:, dx + 1, dy + 1, dz + 1] = exists & (cs[pos] != cells)
    return tab
