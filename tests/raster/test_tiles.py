"""The tile rasterizer's depth sort (`raster.tiles.depth_chunks`): the frame must not depend on the thread count."""
from __future__ import annotations

import numba
import numpy as np

from geoweather.raster.tiles import depth_chunks


def test_depth_chunks_do_not_depend_on_the_thread_count():
    """Many tied depths, above the size where a split sort once ran (2^17 keys): the runs are exactly
    one numpy quicksort of the touching keys at every thread count numba has (a split sort merged
    per thread count orders ties differently and changes which of two overlapping splats is in front)."""
    rng = np.random.default_rng(13)
    z = rng.integers(0, 5000, 300_000).astype(np.float32)
    counts = rng.integers(0, 3, len(z)).astype(np.int64)
    touching = np.flatnonzero(counts > 0)
    want = touching[np.argsort(z[touching], kind="quicksort")]
    before = numba.get_num_threads()
    try:
        for t in range(1, numba.config.NUMBA_NUM_THREADS + 1):
            numba.set_num_threads(t)
            chunks = depth_chunks(z, counts, 50_000, stable=False)
            np.testing.assert_array_equal(np.concatenate(chunks), want)
            assert all(counts[c].sum() <= 50_000 for c in chunks)
    finally:
        numba.set_num_threads(before)
