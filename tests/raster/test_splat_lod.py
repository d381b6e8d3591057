"""The scene splats' level of detail (`raster.splat_lod`): parents are the moments of their
cells, every Gaussian is drawn once (itself or in exactly one parent), the fast path with the
level of detail equals the same rasterizer on the drawn Gaussians gathered, and 0 is exact."""
from __future__ import annotations

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.raster.splat_lod import build_lod, lod_active
from geoweather.raster.splats import SplatModel, SplatSettings, quats_to_rotmats, rasterize_splats, rotmats_to_quats


def _ground(n: int, seed: int = 0, span: float = 6.0) -> SplatModel:
    """n flat discs (1 cm x 1 cm x 1 mm) on z = 0 over span x span m, random colours."""
    rng = np.random.default_rng(seed)
    means = np.c_[rng.uniform(-span / 2, span / 2, (n, 2)), np.zeros(n)]
    scales = np.tile([0.03, 0.03, 0.002], (n, 1))
    quats = np.tile([1.0, 0, 0, 0], (n, 1))
    return SplatModel(means, scales, quats, rng.uniform(0.5, 0.95, n), 0.5 * rng.normal(size=(n, 1, 3)))


FAR = Camera.look_at([0.0, -30.0, 4.0], [0.0, 0.0, 0.0], width=64, height=48, fov_y_deg=30.0)
"""A ground seen from 30 m: its cells project to well under a pixel."""


def _drawn(lod, active) -> SplatModel:
    m, idx = lod.merged, np.flatnonzero(active)
    return SplatModel(m.means[idx], m.scales[idx], m.quats[idx], m.opacities[idx], m.sh[idx], m.sh_rotation)


def test_a_cell_of_one_gaussian_has_that_gaussian_for_parent():
    m = _ground(1)
    lod = build_lod(m, cell_m=0.5, levels=2)
    p = lod.merged
    for k in range(1, 3):
        np.testing.assert_allclose(p.means[k], m.means[0], atol=1e-6)
        np.testing.assert_allclose(np.sort(p.scales[k]), np.sort(m.scales[0]), rtol=1e-5)
        np.testing.assert_allclose(p.opacities[k], m.opacities[0], rtol=1e-6)
        np.testing.assert_allclose(p.sh[k], m.sh[0], rtol=1e-6)


def test_two_gaussians_parent_is_their_weighted_moments():
    """Equal discs at x = -/+ d: mean between them, covariance the discs' plus d^2 along x."""
    d = 0.05
    m = SplatModel([[-d, 0, 0], [d, 0, 0]], [[0.01, 0.02, 0.001]] * 2, [[1.0, 0, 0, 0]] * 2, [0.6, 0.6],
                   np.array([[[0.2, 0.0, -0.2]], [[0.4, 0.2, 0.0]]]))
    lod = build_lod(m, cell_m=1.0, levels=1)
    p = lod.merged
    np.testing.assert_allclose(p.means[2], [0, 0, 0], atol=1e-7)
    r = quats_to_rotmats(p.quats[2:3])[0]
    cov = r @ np.diag(p.scales[2].astype(np.float64) ** 2) @ r.T
    np.testing.assert_allclose(cov, np.diag([0.01 ** 2 + d * d, 0.02 ** 2, 0.001 ** 2]), atol=1e-8)
    np.testing.assert_allclose(p.sh[2, 0], [0.3, 0.1, -0.1], atol=1e-6)
    # coverage 2 x 0.6 x 0.01 x 0.02 over sqrt(0.01^2 + d^2) x 0.02 -> 0.235, clamped up to the children's 0.6
    np.testing.assert_allclose(p.opacities[2], 0.6, rtol=1e-6)


def test_rotmats_to_quats_round_trips_every_pivot():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(400, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = quats_to_rotmats(q)
    np.testing.assert_allclose(quats_to_rotmats(rotmats_to_quats(r)), r, atol=1e-9)


@pytest.mark.parametrize("lod_px", [0.5, 2.0, 50.0])
def test_every_gaussian_is_drawn_once_itself_or_in_one_parent(lod_px):
    m = _ground(3000)
    lod = build_lod(m, cell_m=0.1)
    act = lod_active(lod, FAR, lod_px, 0.2)
    times = act[: lod.n_leaf].astype(int)
    for lvl in range(len(lod.cells)):
        s = lod.start[lvl]
        times += act[s : s + len(lod.centres[lvl])][lod.cells[lvl]]
    assert (times == 1).all()
    assert act[: lod.n_leaf].sum() < lod.n_leaf  # from 30 m some cells merge


def test_lod_off_and_tiny_lod_draw_every_gaussian_exactly():
    m = _ground(3000)
    exact = rasterize_splats(m, FAR)
    tiny = rasterize_splats(m, FAR, settings=SplatSettings(lod_px=1e-6))
    for a, b in ((exact.rgb, tiny.rgb), (exact.alpha, tiny.alpha), (exact.median_depth, tiny.median_depth)):
        np.testing.assert_array_equal(a, b)


def test_lod_fast_path_equals_the_rasterizer_on_the_drawn_gaussians():
    m = _ground(3000)
    st = SplatSettings(lod_px=2.0)
    got = rasterize_splats(m, FAR, settings=st, timings=(tm := {}))
    from geoweather.raster.splat_lod import splat_lod

    lod = splat_lod(m)
    act = lod_active(lod, FAR, 2.0, st.near_m)
    assert tm["lod_drawn"] == act.sum() < len(m)
    want = rasterize_splats(_drawn(lod, act), FAR)
    np.testing.assert_allclose(got.rgb, want.rgb, atol=1e-6)
    np.testing.assert_allclose(got.alpha, want.alpha, atol=1e-6)


def test_merged_far_ground_stays_close_to_the_exact_image():
    """30k touching discs from 30 m, cells merged below half a pixel: measured PSNR 31.0 dB and
    mean |alpha error| 0.0065 (the merged patch loses some of its stacked discs' soft edge)."""
    m = _ground(30000)
    exact = rasterize_splats(m, FAR)
    lod = rasterize_splats(m, FAR, settings=SplatSettings(lod_px=0.5), timings=(tm := {}))
    assert tm["lod_drawn"] < len(m) / 4
    assert np.abs(lod.alpha - exact.alpha).mean() < 0.01
    mse = float(np.mean((lod.rgb - exact.rgb) ** 2))
    assert 10 * np.log10(1 / mse) > 28


def test_cells_behind_the_camera_are_never_merged():
    m = _ground(500, span=1.0)
    behind = Camera.look_at([0.0, 5.0, 0.5], [0.0, 10.0, 0.5], width=32, height=24)
    lod = build_lod(m, cell_m=0.1)
    act = lod_active(lod, behind, 1e9, 0.2)
    assert act[: lod.n_leaf].all() and not act[lod.n_leaf :].any()


def test_empty_model_and_bad_lod_px():
    m = _ground(0)
    img = rasterize_splats(m, FAR, settings=SplatSettings(lod_px=1.0))
    assert float(img.alpha.max()) == 0.0
    with pytest.raises(ConfigError, match="lod_px"):
        SplatSettings(lod_px=-1.0)


def test_a_pickled_model_leaves_its_cells_behind_and_renders_the_same():
    import pickle

    from geoweather.raster.splat_lod import splat_lod

    m = _ground(2000)
    st = SplatSettings(lod_px=2.0)
    a = rasterize_splats(m, FAR, settings=st)
    assert splat_lod(m) is splat_lod(m)  # built once
    m2 = pickle.loads(pickle.dumps(m))
    assert "_lod" not in m2.__dict__
    np.testing.assert_array_equal(rasterize_splats(m2, FAR, settings=st).rgb, a.rgb)


def test_gaussians_more_than_two_to_the_21_cells_apart_are_never_one_cell():
    """Review L1: cell keys once packed (i 2^21 + j) 2^21 + k into one int64; (0, 1.5, 0) and
    (0, 0, 2^21 + 0.5) at cell_m 1 shared level 0's cell. Each (i, j, k) is its own cell now."""
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    m = SplatModel(np.array([[0.0, 1.5, 0.0], [0.0, 0.0, 2.0**21 + 0.5]]), np.full((2, 3), 0.1), q,
                   np.full(2, 0.5), np.zeros((2, 1, 3)))
    lod = build_lod(m, cell_m=1.0)
    assert lod.cells[0][0] != lod.cells[0][1]
    parents = lod.merged.means[2:]
    assert len(parents) == 6  # two cells a level, each one Gaussian's: its parent is itself
    for p in parents:
        assert np.abs(m.means - p).max(1).min() < 1e-6
    assert lod.merged.scales[2:].max() < 1.0  # no parent spread across the two


def test_a_model_of_zero_sized_gaussians_builds_cells_from_its_extent():
    """Review L2: a median largest sigma of 0 once failed every frame with lod_px > 0 (a cell side
    of 0 m). The cell comes from the splat's extent then, and the frame renders."""
    m = _ground(500)
    flat = SplatModel(m.means, np.zeros_like(m.scales), m.quats, m.opacities, m.sh)
    lod = build_lod(flat)
    assert lod.cell_m > 0
    img = rasterize_splats(flat, FAR, settings=SplatSettings(lod_px=2.0))
    assert np.isfinite(img.rgb).all()
    with pytest.raises(ValueError, match="cell side"):
        build_lod(m, cell_m=0.0)
