import numpy as np

from geoweather.rays.kernels import finish_hits, finish_hits_numpy


def test_numba_hits_kernel_matches_numpy_reference(rng):
    n, f = 5000, 50
    t = rng.uniform(0, 20, n).astype(np.float32)
    t[rng.random(n) < 0.3] = np.inf  # misses
    prim = rng.integers(0, f, n).astype(np.uint32)
    fn = rng.normal(size=(f, 3)).astype(np.float32)
    dirs = rng.normal(size=(n, 3)).astype(np.float32)
    for origins, tmax in [
        (rng.normal(size=(1, 3)).astype(np.float32), np.array([np.inf], np.float32)),
        (rng.normal(size=(n, 3)).astype(np.float32), rng.uniform(0, 25, n).astype(np.float32)),
    ]:
        a = finish_hits(t, prim, tmax, origins, dirs, fn)
        b = finish_hits_numpy(t, prim, np.broadcast_to(tmax, t.shape), np.broadcast_to(origins, dirs.shape), dirs, fn)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        assert (a[1][np.isinf(a[0])] == -1).all()
