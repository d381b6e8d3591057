"""The tile rasterizer's depth sort (`raster.tiles.depth_chunks`): the frame must not depend on the thread count."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

_CHECK = r'''
import numba, numpy as np
from geoweather.raster.tiles import depth_chunks
rng = np.random.default_rng(13)
z = rng.integers(0, 5000, 300_000).astype(np.float32)
counts = rng.integers(0, 3, len(z)).astype(np.int64)
touching = np.flatnonzero(counts > 0)
want = touching[np.argsort(z[touching], kind="quicksort")]
assert numba.config.NUMBA_NUM_THREADS >= 2, numba.config.NUMBA_NUM_THREADS
for t in range(1, numba.config.NUMBA_NUM_THREADS + 1):
    numba.set_num_threads(t)
    chunks = depth_chunks(z, counts, 50_000, stable=False)
    np.testing.assert_array_equal(np.concatenate(chunks), want, err_msg=f"threads={t}")
    assert all(counts[c].sum() <= 50_000 for c in chunks)
print("ok")
'''


def test_depth_chunks_do_not_depend_on_the_thread_count():
    """Many tied depths, above the size where a split sort once ran (2^17 keys): the runs are exactly
    one numpy quicksort of the touching keys at 1, 2 and 3 numba threads (a sort split per thread and
    merged orders ties differently and changes which of two overlapping splats is in front). In a
    subprocess with NUMBA_NUM_THREADS=3, so that it checks more than one thread whatever this run has."""
    env = dict(os.environ, NUMBA_NUM_THREADS="3")
    r = subprocess.run([sys.executable, "-c", _CHECK], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]
