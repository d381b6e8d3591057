import numpy as np
import pytest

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


def test_ray_packing_kernel_matches_numpy_reference(rng):
    from geoweather.rays.kernels import pack_rays, pack_rays_numpy

    n = 3000
    o = rng.normal(size=(n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    shared_o = np.broadcast_to(o[0], (n, 3))  # a camera centre
    shared_d = np.broadcast_to(d[0], (n, 3))  # the sun's direction for shadow rays
    for a, b in [(o, d), (shared_o, d), (o, shared_d), (o[:1], d), (o[:, :].astype(np.float64), d)]:
        got = pack_rays(a, b)
        assert got.dtype == np.float32 and got.flags.c_contiguous and got.shape == (n, 6)
        np.testing.assert_array_equal(got, pack_rays_numpy(np.asarray(a, np.float32), b))


def test_near_origin_kernel_matches_numpy_shared_and_per_ray_origins():
    from geoweather.conventions import RAY_OFFSET_FACTOR
    from geoweather.rays.kernels import near_origin, near_origin_numpy

    rng = np.random.default_rng(3)
    o = rng.uniform(-3000, 3000, (500, 3)).astype(np.float32)
    o[:50] = rng.uniform(-0.5, 0.5, (50, 3))  # |o| < 1: the offset's floor of 1 m applies
    t = (rng.random(500) * 4e-3).astype(np.float32)
    t[::7] = np.inf  # misses
    for origins in (o, o[:1]):
        np.testing.assert_array_equal(near_origin(origins, t, RAY_OFFSET_FACTOR),
                                      near_origin_numpy(origins, t, RAY_OFFSET_FACTOR))
    assert near_origin(o, t, RAY_OFFSET_FACTOR).any() and not near_origin(o, t, RAY_OFFSET_FACTOR).all()
    assert near_origin(np.zeros((1, 3), np.float32), np.zeros(0, np.float32), RAY_OFFSET_FACTOR).shape == (0,)


def _hits(rng, n):
    from geoweather.rays import Hits

    return Hits(rng.random(n, dtype=np.float32), rng.integers(-1, 1000, n), rng.random((n, 2), dtype=np.float32),
                rng.random((n, 3), dtype=np.float32), rng.random((n, 3), dtype=np.float32))


def test_hits_take_kernel_matches_numpy_indexing(rng):
    h = _hits(rng, 3000)
    for idx in (np.flatnonzero(rng.random(3000) < 0.5), rng.random(3000) < 0.3, np.array([-1, 0, 5, 5]),
                np.arange(3000)[::3].astype(np.int32), slice(10, 20)):
        a, b = h.take(idx), h.take_reference(idx)
        for f in ("t", "face", "bary", "normal", "point"):
            assert getattr(a, f).dtype == getattr(b, f).dtype
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_hits_take_of_nothing_is_empty(rng):
    a = _hits(rng, 10).take(np.zeros(0, np.int64))
    assert len(a) == 0 and a.normal.shape == (0, 3) and a.bary.shape == (0, 2)


def test_hits_take_out_of_range_raises_as_numpy(rng):
    h = _hits(rng, 10)
    for bad in (np.array([10]), np.array([-11])):
        with pytest.raises(IndexError):
            h.take(bad)
