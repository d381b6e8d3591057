"""The tile rasterizer's shared kernels (`raster.tiles`) against their one-pass references."""
from __future__ import annotations

import numpy as np

from geoweather.raster.tiles import BIN_BLOCK_MIN, bin_blocks, bin_kernel, bin_kernel_reference


def _rects(n: int, tiles_x: int, tiles_y: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0 = rng.integers(0, tiles_x, n), rng.integers(0, tiles_y, n)
    x1 = np.minimum(x0 + rng.integers(0, 4, n), tiles_x - 1)
    y1 = np.minimum(y0 + rng.integers(0, 3, n), tiles_y - 1)
    return np.stack([x0, y0, x1, y1], 1).astype(np.int32)


def test_parallel_binning_equals_the_one_pass_counting_sort_for_any_block_count():
    tiles_x, tiles_y, n = 7, 5, 3001
    rect = _rects(n, tiles_x, tiles_y, 0)
    order = np.random.default_rng(1).permutation(n)[:2500].astype(np.int64)  # a subset, in "depth" order
    ref_off, ref_ids = bin_kernel_reference(order, rect, tiles_x, tiles_x * tiles_y)
    for nb in (1, 2, 3, 5, 64):
        off, ids = bin_blocks(order, rect, tiles_x, tiles_x * tiles_y, nb)
        np.testing.assert_array_equal(off, ref_off)
        np.testing.assert_array_equal(ids, ref_ids)  # each tile's list keeps the depth order
    off, ids = bin_kernel(order, rect, tiles_x, tiles_x * tiles_y)
    np.testing.assert_array_equal(ids, ref_ids)


def test_parallel_binning_of_no_gaussians_and_of_fewer_than_blocks():
    rect = _rects(3, 4, 4, 2)
    for order in (np.zeros(0, np.int64), np.array([2, 0], np.int64)):
        ref_off, ref_ids = bin_kernel_reference(order, rect, 4, 16)
        off, ids = bin_blocks(order, rect, 4, 16, 8)  # more blocks than Gaussians: empty blocks
        np.testing.assert_array_equal(off, ref_off)
        np.testing.assert_array_equal(ids, ref_ids)
    assert BIN_BLOCK_MIN >= 1


def test_parallel_argsort_orders_like_numpy_with_ties_and_nan_free_keys():
    from geoweather.raster.tiles import parallel_argsort

    rng = np.random.default_rng(5)
    keys = rng.uniform(0.5, 40.0, 10007).astype(np.float32)
    keys[::7] = keys[3]  # many ties
    for parts in (1, 2, 3, 4):
        order = parallel_argsort(keys, parts)
        assert np.array_equal(np.sort(order), np.arange(len(keys)))  # a permutation
        np.testing.assert_array_equal(keys[order], np.sort(keys))  # sorted: equal to numpy's up to ties
    assert len(parallel_argsort(keys[:1], 4)) == 1


def test_depth_chunks_sorted_in_parts_give_the_same_runs_up_to_ties(monkeypatch):
    import geoweather.raster.tiles as tiles

    rng = np.random.default_rng(6)
    z = rng.uniform(1.0, 30.0, 5000).astype(np.float32)  # distinct keys: the order is unique
    counts = rng.integers(0, 4, 5000).astype(np.int64)
    one = tiles.depth_chunks(z, counts, 900, stable=False)
    monkeypatch.setattr(tiles, "PARALLEL_SORT_MIN", 1)
    parts = tiles.depth_chunks(z, counts, 900, stable=False, threads=3)
    assert len(one) == len(parts) and all(np.array_equal(a, b) for a, b in zip(one, parts))
