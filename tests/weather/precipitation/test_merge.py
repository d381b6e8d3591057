"""Far drops merged into Gaussians of the same energy (`weather.precipitation.merge`)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import geoweather as gw
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.contracts import ParticleSplats
from geoweather.raster.splats import quats_to_rotmats
from geoweather.render.compositor import rasterize_splats
from geoweather.weather.precipitation._reference import merge_far_reference
from geoweather.weather.precipitation.merge import _eigh3, merge_far, rotmats_to_quats

CAM = Camera.look_at(np.zeros(3), np.array([0.0, 1.0, 0.0]), width=96, height=64, fov_y_deg=50.0)


def _drops(n: int = 6000, seed: int = 0, near: float = 1.0, far: float = 14.0) -> ParticleSplats:
    """n rain streaks in front of CAM (looking along +y) between near and far metres."""
    rng = np.random.default_rng(seed)
    y = rng.uniform(near, far, n)
    x = rng.uniform(-0.6, 0.6, n) * y
    z = rng.uniform(-0.4, 0.4, n) * y
    r = rng.uniform(0.75e-3, 3e-3, n)
    scales = np.stack([r, r, rng.uniform(0.02, 0.05, n)], 1)  # streaks along world z
    return ParticleSplats(np.stack([x, y, z], 1), scales, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
                          np.full(n, 0.13, np.float32), np.tile(np.float32([0.7, 0.7, 0.8]), (n, 1)))


def _covs(sp: ParticleSplats) -> np.ndarray:
    r = quats_to_rotmats(np.asarray(sp.quats, np.float64))
    return (r * np.asarray(sp.scales, np.float64)[:, None, :] ** 2) @ r.transpose(0, 2, 1)


def test_the_merge_kernel_equals_its_numpy_definition():
    sp = _drops()
    a, sa = merge_far(sp, CAM, beyond_m=4.0)
    b, sb = merge_far_reference(sp, CAM, beyond_m=4.0)
    assert sa == pytest.approx(sb) and sa.groups > 100
    for name in ("positions", "opacity", "color"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-6, atol=1e-9)
    # the same covariance (a rotation's axes may come out with other signs or order)
    np.testing.assert_allclose(_covs(a), _covs(b), rtol=1e-6, atol=1e-14)


def test_merging_keeps_the_energy_and_the_image():
    sp = _drops(seed=1)
    merged, st = merge_far(sp, CAM, beyond_m=4.0)
    assert st.n_out < 0.75 * st.n_in
    depth = np.full((CAM.height, CAM.width), np.inf, np.float32)
    ref, got = rasterize_splats(sp, CAM, depth), rasterize_splats(merged, CAM, depth)
    # summed alpha within 3 % (the members' overlaps saturate a little; the merged do not)
    assert got.alpha.sum() == pytest.approx(ref.alpha.sum(), rel=0.03)
    # pixel by pixel the streaks become blobs; over 8 x 8 blocks (beyond a merge cell) the light stays
    blocks = lambda c: c.reshape(8, 8, 12, 8, 3).mean(axis=(1, 3))  # noqa: E731
    assert np.abs(blocks(got.color) - blocks(ref.color)).mean() < 0.05 * ref.color.mean()


def test_near_drops_and_lone_drops_are_left_as_they_were():
    sp = _drops(seed=2)
    merged, st = merge_far(sp, CAM, beyond_m=4.0)
    near = np.flatnonzero(np.asarray(sp.positions)[:, 1] <= 4.0)
    kept = {tuple(p) for p in np.asarray(merged.positions)[: st.n_out - st.groups]}
    assert all(tuple(p) in kept for p in np.asarray(sp.positions)[near])


def test_no_knob_no_far_drops_or_no_drops_change_nothing():
    sp = _drops(n=500, near=0.5, far=3.0)
    assert merge_far(sp, CAM, beyond_m=math.inf)[0] is sp
    assert merge_far(sp, CAM, beyond_m=5.0)[0] is sp  # every drop nearer than 5 m
    empty = _drops(n=0)
    assert merge_far(empty, CAM, beyond_m=1.0)[0] is empty
    with pytest.raises(ValueError, match="must be > 0"):
        merge_far(sp, CAM, beyond_m=1.0, cell_px=0.0)


def test_rotations_round_trip_through_quaternions():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = rotmats_to_quats(quats_to_rotmats(q))
    np.testing.assert_allclose(np.abs((back * q).sum(1)), 1.0, atol=1e-9)  # q and -q are one rotation


def test_half_turn_rotations_round_trip_through_quaternions():
    # w = 0: the antisymmetric part that signs x, y, z vanishes (a turn about (1, -1, 0) came back
    # as one about (1, 1, 0)); also the identity and quarter turns
    h = np.sqrt(0.5)
    q = np.array([[0, h, -h, 0], [0, h, h, 0], [0, 0, h, -h], [0, 1, 0, 0], [0, 0, 0, 1], [1, 0, 0, 0],
                  [h, 0, 0, h], [0, 0.6, -0.8, 0.0], [0, 0.48, -0.6, -0.64]], np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = quats_to_rotmats(q)
    np.testing.assert_allclose(np.asarray(quats_to_rotmats(rotmats_to_quats(r)), np.float64), r, atol=1e-6)


@pytest.mark.parametrize("case", ["random", "diagonal", "repeated", "zero"])
def test_the_jacobi_eigensolver_against_lapack(case):
    rng = np.random.default_rng(4)
    a = rng.normal(size=(200, 3, 3))
    cov = {"random": a @ a.transpose(0, 2, 1), "diagonal": np.eye(3)[None] * rng.random((200, 1, 3)),
           "repeated": np.tile(np.diag([2.0, 2.0, 1e-8]), (200, 1, 1)), "zero": np.zeros((200, 3, 3))}[case]
    vals, vecs = np.empty((200, 3)), np.empty((200, 3, 3))
    _eigh3(np.ascontiguousarray(cov), vals, vecs)
    np.testing.assert_allclose(vals, np.linalg.eigh(cov)[0], atol=1e-9 * max(1.0, np.abs(cov).max()))
    np.testing.assert_allclose((vecs * vals[:, None, :]) @ vecs.transpose(0, 2, 1), cov, atol=1e-9 * max(1.0, np.abs(cov).max()))


def test_merge_far_m_is_checked_and_off_by_default():
    with pytest.raises(ConfigError, match="rain.merge_far_m"):
        gw.Rain(merge_far_m=0.0)
    with pytest.raises(ConfigError, match="rain.merge_far_m"):
        gw.Rain(merge_far_m=-3.0)
    assert gw.Rain().merge_far_m == math.inf and gw.Rain(merge_far_m=5.0).merge_far_m == 5.0
