"""Scene-splat rasterizer: SH against the closed form, a footprint against its analytic
projection, the numba path against the numpy reference by value, the 3DGS rules' hard cases."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.io.splat import SplatData
from geoweather.raster.sh import sh_basis, sh_to_color
from geoweather.raster.splats import (
    SplatModel,
    SplatSettings,
    quat_multiply,
    rasterize_splats,
    rasterize_splats_reference,
    rasterize_splats_with_particles,
    rotmat_to_quat,
)

CAM = Camera.look_at([0.0, -4.0, 0.0], [0.0, 0.0, 0.0], width=40, height=30, fov_y_deg=60.0)
"""Looks along +Y: camera x = world +X, camera y = world -Z, camera z = world +Y."""


def random_model(n=200, degree=3, seed=0) -> SplatModel:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return SplatModel(rng.uniform(-1.2, 1.2, (n, 3)), np.exp(rng.uniform(-3.5, -1.2, (n, 3))), q,
                      rng.uniform(0.02, 1.0, n), 0.4 * rng.normal(size=(n, (degree + 1) ** 2, 3)))


# --- SH -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_sh_basis_is_the_real_sh_closed_form(degree):
    """3DGS's basis = real SH from the complex Y_l^m (Condon-Shortley phase, scipy):
    sqrt2 Im Y_l^|m| for m < 0, Y_l^0, sqrt2 Re Y_l^m for m > 0, ordered m = -l..l."""
    from scipy.special import sph_harm_y

    rng = np.random.default_rng(degree)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    theta, phi = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    want = []
    for l in range(degree + 1):
        for m in range(-l, l + 1):
            y = sph_harm_y(l, abs(m), theta, phi)
            want.append(np.sqrt(2) * y.imag if m < 0 else (y.real if m == 0 else np.sqrt(2) * y.real))
    np.testing.assert_allclose(sh_basis(d, degree), np.stack(want, 1), atol=1e-12)


def test_sh_colour_grazing_and_clamped():
    """Degree 0 is view-independent; a colour below 0 is clamped at 0 (3DGS)."""
    sh = np.zeros((2, 16, 3), np.float32)
    sh[0, 0] = [1.0, -4.0, 0.0]
    d = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    c = sh_to_color(sh, d)
    np.testing.assert_allclose(c[0], [0.5 + 0.28209479, 0.0, 0.5], rtol=1e-6)
    np.testing.assert_allclose(c[1], [0.5, 0.5, 0.5])


def test_kernel_sh_equals_reference_colours():
    """The colour the numba projection evaluates (one Gaussian filling the view) matches sh_to_color."""
    m = random_model(n=1, degree=3, seed=5)
    m = dataclasses.replace(m, means=np.array([[0.1, 0.0, -0.05]], np.float32), scales=np.full((1, 3), 3.0, np.float32),
                            opacities=np.array([0.5], np.float32))
    img = rasterize_splats(m, CAM)
    d = m.means[0] - CAM.c2w[:3, 3]
    want = sh_to_color(m.sh, (d / np.linalg.norm(d))[None])[0]
    np.testing.assert_allclose(img.rgb[15, 20] / img.alpha[15, 20], want, rtol=1e-5)


# --- footprint ------------------------------------------------------------------------------------
def test_single_gaussian_footprint_is_its_analytic_projection():
    """A flat disc facing the camera at depth z, off-axis and turned by 30 degrees in its plane,
    projects exactly to N(mu, (f/z)^2 R diag(a^2, b^2) R^T + 0.3 I) (no depth extent, so the
    Jacobian's off-axis term vanishes): alpha(p) = o exp(-1/2 d^T S^-1 d) at every pixel centre."""
    z, x0, y0, a, b, o, ang = 4.0, 0.3, -0.2, 0.15, 0.06, 0.8, np.deg2rad(30)
    # in-plane rotation about the disc's normal (local z = world +Y, the view axis)
    rz = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    to_world = np.stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]], 1).astype(float)  # local x, y, z in world
    r = to_world @ rz
    m = SplatModel([[x0, 0.0, y0]], [[a, b, 1e-7]], rotmat_to_quat(r)[None], [o], np.zeros((1, 1, 3)))
    cam = Camera.look_at([0.0, -z, 0.0], [0.0, 0.0, 0.0], width=48, height=36)
    img = rasterize_splats(m, cam, settings=SplatSettings(alpha_min=1e-9))
    f = cam.fx
    mu = np.array([f * x0 / z + cam.cx, f * (-y0) / z + cam.cy])  # camera y = world -Z
    # the disc's local x is world X = camera x, its local y world -Z = camera y: in the image its
    # axes are the in-plane rotation's columns
    ax_img = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    cov = (f / z) ** 2 * ax_img @ np.diag([a * a, b * b]) @ ax_img.T + 0.3 * np.eye(2)
    ys, xs = np.mgrid[0:36, 0:48] + 0.5
    d = np.stack([xs - mu[0], ys - mu[1]], -1)
    m2 = np.einsum("hwi,ij,hwj->hw", d, np.linalg.inv(cov), d)
    want = o * np.exp(-0.5 * m2)
    np.testing.assert_allclose(img.alpha, want, atol=2e-6)
    # the depth is the disc's own plane: distance along each ray to y = 0
    hit = want > 1e-3
    norms = np.sqrt(1 + ((xs - cam.cx) / f) ** 2 + ((ys - cam.cy) / f) ** 2)
    np.testing.assert_allclose(img.depth[hit], (z * norms)[hit], rtol=5e-5)  # float32 sums


# --- fast path against the reference --------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_numba_equals_reference_by_value(seed):
    m = random_model(n=300, degree=3, seed=seed)
    cam = Camera.look_at([0.5 * seed, -4.0, 1.0], [0.0, 0.0, 0.0], width=36, height=28, fov_y_deg=70)
    a = rasterize_splats(m, cam)
    b = rasterize_splats_reference(m, cam)
    np.testing.assert_allclose(a.rgb, b.rgb, atol=2e-5)
    np.testing.assert_allclose(a.alpha, b.alpha, atol=2e-5)
    for name in ("depth", "median_depth"):
        x, y = getattr(a, name), getattr(b, name)
        assert (np.isfinite(x) == np.isfinite(y)).all(), name
        np.testing.assert_allclose(x[np.isfinite(y)], y[np.isfinite(y)], rtol=2e-5, err_msg=name)


def test_cutoffs_against_the_exact_sum_are_small():
    """The 1/255 cut and the 0.9999 stop change a pixel by at most a few 1/255 against the exact
    per-pixel sum on a random scene (the error the benchmark reports at 1M Gaussians)."""
    m = random_model(n=300, degree=1, seed=3)
    a = rasterize_splats(m, CAM)
    e = rasterize_splats_reference(m, CAM, cutoffs=False)
    err = np.abs(a.rgb - e.rgb).max()
    assert 0 < err < 0.03


# --- hard cases -----------------------------------------------------------------------------------
def test_zero_gaussians_give_an_empty_image():
    m = SplatModel(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 1, 3)))
    img = rasterize_splats(m, CAM)
    assert not img.alpha.any() and not img.rgb.any() and np.isinf(img.depth).all() and np.isinf(img.median_depth).all()


def test_behind_camera_and_below_alpha_cut_are_invisible():
    m = SplatModel([[0, -5.0, 0], [0, 0, 0]], [[0.5] * 3, [0.5] * 3], [[1, 0, 0, 0]] * 2, [0.9, 0.5 / 255],
                   np.zeros((2, 1, 3)))
    img = rasterize_splats(m, CAM)
    assert not img.alpha.any()


def test_saturation_stops_before_the_gaussian_that_crosses_1e4():
    """Ten wide layers of alpha 0.95: T = 5e-2, 2.5e-3, 1.25e-4, then the fourth would give
    6.25e-6 < 1e-4: it and all behind are skipped (3DGS), so T ends at 1.25e-4."""
    n = 10
    m = SplatModel([[0, float(i) * 0.1, 0] for i in range(n)], [[5.0, 1e-3, 5.0]] * n, [[1, 0, 0, 0]] * n,
                   [0.95] * n, np.zeros((n, 1, 3)))
    img = rasterize_splats(m, CAM)
    t = 1.0 - img.alpha[15, 20].astype(np.float64)
    assert abs(t - 0.05**3) < 2e-6
    assert abs(img.median_depth[15, 20] - 4.0 * np.sqrt(1 + ((20.5 - CAM.cx) / CAM.fx) ** 2 + ((15.5 - CAM.cy) / CAM.fy) ** 2)) < 1e-4


def test_similarity_transform_renders_the_same_image():
    """A model taken into another frame by x' = s R x + t, seen by the camera moved the same
    way, renders the same colours (SH evaluated in the file's frame) with depths times s."""
    m0 = random_model(n=150, degree=3, seed=7)
    data = SplatData(m0.means, m0.sh, np.log(m0.opacities / (1 - m0.opacities)), np.log(m0.scales), m0.quats)
    ang = 0.7
    r = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]]) @ \
        np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    s, t = 2.5, np.array([1.0, -3.0, 0.5])
    tf = np.eye(4)
    tf[:3, :3] = s * r
    tf[:3, 3] = t
    a = rasterize_splats(SplatModel.from_data(data), CAM)
    c2w = CAM.c2w.copy()
    c2w[:3, :3] = r @ c2w[:3, :3]
    c2w[:3, 3] = s * r @ c2w[:3, 3] + t
    cam2 = dataclasses.replace(CAM, c2w=c2w)
    b = rasterize_splats(SplatModel.from_data(data, tf), cam2, settings=SplatSettings(near_m=0.2 * s))
    np.testing.assert_allclose(b.rgb, a.rgb, atol=3e-5)
    fin = np.isfinite(a.depth)
    np.testing.assert_allclose(b.depth[fin], s * a.depth[fin], rtol=1e-4)


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(0)
    from geoweather.raster.splats import quats_to_rotmats

    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = quats_to_rotmats(q)
    back = np.stack([rotmat_to_quat(x) for x in r])
    assert np.allclose(np.abs((back * q).sum(1)), 1, atol=1e-10)
    np.testing.assert_allclose(quats_to_rotmats(quat_multiply(q[:1], q[1:2]))[0], r[0] @ r[1], atol=1e-12)


def test_reference_window_and_depth_test_match_the_fast_path():
    """A window of the reference equals that crop of the fast image (same fov clamp), and the
    depth test against a scene depth agrees between the two."""
    m = random_model(n=200, degree=2, seed=4)
    depth = np.full((CAM.height, CAM.width), np.inf, np.float32)
    depth[:, :20] = 3.9  # a wall in front of the middle of the cloud on the left half
    a = rasterize_splats(m, CAM, scene_depth=depth)
    b = rasterize_splats_reference(m, CAM, scene_depth=depth, window=(10, 5, 20, 12))
    np.testing.assert_allclose(a.rgb[5:17, 10:30], b.rgb, atol=2e-5)
    np.testing.assert_allclose(a.alpha[5:17, 10:30], b.alpha, atol=2e-5)
    assert a.alpha[:, :20].mean() < rasterize_splats(m, CAM).alpha[:, :20].mean()


def _grazing_ground(n: int, seed: int = 0):
    """n flat discs (sigma 1 cm, a tenth of a pixel at 10 m) on the plane z = 0 over 12 x 30 m,
    and a camera 1.6 m up looking along +Y 6 degrees down: the ground at 8-30 m is seen at
    75-87 degrees from its normal."""
    rng = np.random.default_rng(seed)
    means = np.stack([rng.uniform(-6, 6, n), rng.uniform(0, 30, n), np.zeros(n)], 1)
    spin = rng.uniform(0, np.pi, n)
    quats = np.stack([np.cos(spin), np.zeros(n), np.zeros(n), np.sin(spin)], 1)  # about z: discs stay in the plane
    scales = np.stack([np.full(n, 0.01), np.full(n, 0.01), np.full(n, 0.001)], 1)
    sh = np.full((n, 1, 3), 0.5)
    cam = Camera.look_at([0.0, -1.0, 1.6], [0.0, 9.0, 0.55], width=80, height=40, fov_y_deg=30.0)
    return SplatModel(means, scales, quats, np.full(n, 0.95), sh), cam


def test_subpixel_discs_on_a_grazing_ground_give_its_depth():
    """Discs far smaller than a pixel, dilated to ~1.6 px, on a ground seen 70-85 degrees from
    its normal: each pixel's median depth is the ground's along its ray (within 0.5%). Before:
    with the depth plane clamped to the disc's own extent (3 sigma) the nearest discs of each
    dilated footprint won with their means' depth (4-16% short); with the peak of the density
    along the ray instead of the disc's plane, 0.2-3% short; with the plane linearised, up to 1%."""
    model, cam = _grazing_ground(150_000)
    img = rasterize_splats(model, cam)
    o, d = cam.rays()
    d = d.reshape(cam.height, cam.width, 3)
    t_true = np.where(d[..., 2] < 0, -o[2] / np.minimum(d[..., 2], -1e-12), np.inf)
    ok = (img.alpha >= 0.5) & (t_true < 18.0)  # 85 degrees (MAX_DEPTH_SLOPE caps steeper planes)
    assert ok.mean() > 0.3
    rel = img.median_depth[ok] / t_true[ok] - 1.0
    assert np.abs(np.median(rel)) < 0.001 and np.percentile(np.abs(rel), 99) < 0.005, np.percentile(rel, [1, 50, 99])
    exp_rel = img.depth[ok] / t_true[ok] - 1.0  # the expected depth too: every disc's plane is the ground
    assert np.percentile(np.abs(exp_rel), 99) < 0.005, np.percentile(exp_rel, [1, 50, 99])


# --- one sort: particles in the splat's own pass ----------------------------------------------------
def _disc(y: float, color, opacity: float) -> SplatModel:
    """One flat splat facing the camera (`CAM` looks along +Y), at world y, degree-0 colour."""
    sh = np.zeros((1, 1, 3), np.float32)
    sh[0, 0] = (np.asarray(color, np.float64) - 0.5) / 0.28209479177387814
    return SplatModel([[0.0, y, 0.0]], [[0.4, 0.001, 0.4]], [[1.0, 0, 0, 0]], [opacity], sh)


def _drop(y: float, color, opacity: float):
    from geoweather.raster.gaussians import Gaussians

    return Gaussians.from_numpy([[0.05, y, -0.03]], [[0.1, 0.1, 0.1]], [[1.0, 0, 0, 0]], [opacity], [color])


def _cat(a: SplatModel, b: SplatModel) -> SplatModel:
    return SplatModel(*(np.concatenate([getattr(a, k), getattr(b, k)]) for k in ("means", "scales", "quats", "opacities", "sh")))


@pytest.mark.parametrize("drop_y", [-2.0, 1.0, 3.0], ids=["drop_in_front", "drop_between_the_splats", "drop_behind_both"])
def test_a_drop_between_two_splats_is_composited_between_them(drop_y):
    """One sort over splats and particles: the pixel is the front-to-back sum in camera z of all
    three Gaussians, each with its own alpha (from rendering it alone), whatever the order; the
    layer + (1 - its alpha) x splat recomposes it, and the frame's median depth is the splat's own."""
    from geoweather.raster.gaussians import rasterize

    near, far = _disc(0.0, (0.9, 0.2, 0.1), 0.6), _disc(2.0, (0.1, 0.3, 0.9), 0.95)
    drop = _drop(drop_y, (0.5, 0.8, 0.4), 0.7)
    alone = [rasterize_splats(near, CAM), rasterize(drop, CAM, backend="numba"), rasterize_splats(far, CAM)]
    alphas = [alone[0].alpha, alone[1].alpha.numpy(), alone[2].alpha]
    colors = [alone[0].rgb, alone[1].color.numpy(), alone[2].rgb]
    zs = [4.0, 4.0 + drop_y, 6.0]  # camera z (CAM sits at y = -4)
    want, t = np.zeros((CAM.height, CAM.width, 3)), np.ones((CAM.height, CAM.width))
    for i in np.argsort(zs):
        want += t[..., None] * colors[i]  # each alone is premultiplied by its own alpha
        t = t * (1.0 - alphas[i])
    j = rasterize_splats_with_particles(_cat(near, far), CAM, drop)
    splat, layer = j.splat, j.layer
    got = layer.color + (1.0 - layer.alpha)[..., None] * splat.rgb
    assert (alphas[1] > 0.3).any()  # the drop covers pixels the splats cover
    np.testing.assert_allclose(got, want, atol=2e-6)
    np.testing.assert_allclose(1.0 - (1.0 - layer.alpha) * (1.0 - splat.alpha), 1.0 - t, atol=2e-6)
    t_front = 1.0 - alphas[0] if drop_y > 0 else 1.0
    np.testing.assert_allclose(layer.alpha, alphas[1] * t_front * (1.0 if drop_y < 2.0 else 1.0 - alphas[2]), atol=2e-6)
    alone_both = rasterize_splats(_cat(near, far), CAM)
    np.testing.assert_array_equal(splat.median_depth, alone_both.median_depth)


def test_zero_particles_in_the_splat_pass_leave_the_splat_as_it_is():
    """An empty particle set in the joint pass: the splat image of the pass without particles
    (colour and alpha exactly; depths to float rounding) and an empty layer."""
    from geoweather.raster.gaussians import Gaussians

    model = random_model(150, seed=3)
    j = rasterize_splats_with_particles(model, CAM, Gaussians.empty())
    splat, layer = j.splat, j.layer
    ref = rasterize_splats(model, CAM)
    np.testing.assert_array_equal(splat.rgb, ref.rgb)
    np.testing.assert_array_equal(splat.alpha, ref.alpha)
    np.testing.assert_array_equal(splat.median_depth, ref.median_depth)
    np.testing.assert_allclose(splat.depth, ref.depth, rtol=1e-6)
    assert not layer.alpha.any() and np.isinf(layer.depth).all()


def test_particles_alone_in_the_splat_pass_are_the_particles_own_image():
    """Zero splat Gaussians: the layer is the particles' own rasterization (same kernel, same
    rules; its alpha is the sum of the weights, not 1 - T: float rounding), the splat empty."""
    from geoweather.raster.gaussians import rasterize

    drop = _drop(0.0, (0.5, 0.8, 0.4), 0.7)
    empty = SplatModel(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 1, 3)))
    j = rasterize_splats_with_particles(empty, CAM, drop)
    splat, layer = j.splat, j.layer
    ref = rasterize(drop, CAM, backend="numba")
    np.testing.assert_array_equal(layer.color, ref.color.numpy())
    np.testing.assert_allclose(layer.alpha, ref.alpha.numpy(), atol=1e-7)
    assert not splat.alpha.any()


def test_a_drop_behind_a_faint_splat_leaves_the_splats_own_alpha_and_median():
    """A 0.3 disc in front of a 0.9 drop: the splat's colour share behind the layer is
    s / (1 - A), far above its own alpha (the drop takes the pixel's T down), but its own alpha
    and median depth are those of the splat rendered alone (what labels and fog read)."""
    disc, drop = _disc(0.0, (0.9, 0.2, 0.1), 0.3), _drop(1.0, (0.5, 0.8, 0.4), 0.9)
    alone = rasterize_splats(disc, CAM)
    j = rasterize_splats_with_particles(disc, CAM, drop)
    both = (alone.alpha > 0.25) & (j.layer.alpha > 0.4)
    assert both.any()
    assert (j.splat.alpha[both] > alone.alpha[both] + 0.1).all()  # the colour share, not the alpha
    np.testing.assert_allclose(j.own_alpha, alone.alpha, atol=1e-6)
    np.testing.assert_array_equal(j.splat.median_depth, alone.median_depth)


def test_three_opaque_drops_in_front_of_an_opaque_wall_keep_the_walls_alpha_and_median():
    """Particles that saturate a pixel stop its colour, not the splat behind them: three 0.99
    drops in front of a 0.99 disc leave the disc's own alpha and median depth those of the disc
    alone (the wall is still there: its label and fog depth), while the colour is the drops'."""
    wall = _disc(2.0, (0.9, 0.2, 0.1), 0.99)
    from geoweather.raster.gaussians import Gaussians

    drops = Gaussians.from_numpy([[0.05, y, -0.03] for y in (-1.0, -0.5, 0.0)], [[0.5, 0.5, 0.5]] * 3,
                                 [[1.0, 0, 0, 0]] * 3, [0.99] * 3, [(0.5, 0.8, 0.4)] * 3)
    alone = rasterize_splats(wall, CAM)
    j = rasterize_splats_with_particles(wall, CAM, drops)
    saturated = (j.layer.alpha > 1.0 - 1e-4) & (alone.alpha > 0.5)
    assert saturated.any()
    np.testing.assert_allclose(j.own_alpha, alone.alpha, atol=1e-6)
    np.testing.assert_array_equal(j.splat.median_depth, alone.median_depth)
    assert np.isfinite(j.splat.median_depth[saturated]).all()


def test_a_splat_behind_nearly_saturating_drops_keeps_its_share_and_no_splat_has_none():
    """Two 0.985 drops in front of a disc leave it 2e-4 of the pixel: its share behind them,
    s / (1 - A), is its own alpha (to float rounding, 1e-6: the share is summed, not 1 - T - A,
    which was off by 1e-4 here); where the disc is absent its share is exactly 0, depth inf."""
    from geoweather.raster.gaussians import Gaussians

    wall = _disc(2.0, (0.9, 0.2, 0.1), 0.99)
    drops = Gaussians.from_numpy([[0.05, -1.0, -0.03], [0.05, -0.5, -0.03]], [[2.0, 2.0, 2.0]] * 2,
                                 [[1.0, 0, 0, 0]] * 2, [0.985] * 2, [(0.5, 0.8, 0.4)] * 2)
    alone = rasterize_splats(wall, CAM)
    j = rasterize_splats_with_particles(wall, CAM, drops)
    on = alone.alpha > 0
    assert on.any() and (1.0 - j.layer.alpha[on] < 1e-3).any()
    np.testing.assert_allclose(j.splat.alpha, alone.alpha, atol=1e-6)
    assert (j.splat.alpha[~on] == 0).all() and np.isinf(j.splat.depth[~on]).all()
    np.testing.assert_allclose(j.splat.depth[on], alone.depth[on], rtol=1e-5)


# --- the joint pass: its reference and its memory bound ------------------------------------------
def _random_drops(n: int, seed: int):
    from geoweather.raster.gaussians import Gaussians

    rng = np.random.default_rng(seed)
    pos = rng.uniform([-1.5, -1.5, -1.2], [1.5, 1.5, 1.2], (n, 3))
    return Gaussians.from_numpy(pos, rng.uniform(0.01, 0.08, (n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)),
                                rng.uniform(0.2, 0.9, n), rng.uniform(0.1, 0.9, (n, 3)))


def test_joint_pass_equals_its_numpy_reference():
    """The compiled one-sort pass against the every-Gaussian-at-every-pixel float64 sum
    (`rasterize_splats_with_particles_reference`) on random splats with 80 drops among them,
    depth-tested against a wall half across the image: every output within the fast path's
    approximations (the 1/255 floor and 0.9999 stop of the splats, the particles' 3-sigma
    cut-off: a few 1/255), and nothing where the exact sum is all but empty."""
    from geoweather.raster.splats import rasterize_splats_with_particles_reference

    model = random_model(250, degree=2, seed=5)
    drops = _random_drops(80, seed=6)
    wall = np.full((CAM.height, CAM.width), np.inf, np.float32)
    wall[:, : CAM.width // 2] = 4.2  # in front of the far half of the scene on the left
    j = rasterize_splats_with_particles(model, CAM, drops, scene_depth=wall, particle_depth=wall)
    r = rasterize_splats_with_particles_reference(model, CAM, drops, scene_depth=wall, particle_depth=wall)
    assert (r.layer.alpha > 0.2).mean() > 0.05 and (r.own_alpha > 0.5).mean() > 0.2  # both sets are seen
    for name, a, b in [("layer.color", j.layer.color, r.layer.color), ("layer.alpha", j.layer.alpha, r.layer.alpha),
                       ("splat.rgb", j.splat.rgb, r.splat.rgb), ("splat.alpha", j.splat.alpha, r.splat.alpha),
                       ("own_alpha", j.own_alpha, r.own_alpha)]:
        err = np.abs(a - b)
        assert err.max() < 0.03 and err.mean() < 2e-3, (name, err.max(), err.mean())
    # the median is where T passes 1/2: the exact sum's faint tails (below the 1/255 floor) move
    # that to the Gaussian before on a few pixels, a jump of the splat's depth there
    both = (j.own_alpha > 0.9) & (r.own_alpha > 0.9) & np.isfinite(r.splat.median_depth)
    same = np.abs(j.splat.median_depth[both] - r.splat.median_depth[both]) <= 1e-3 * r.splat.median_depth[both]
    assert both.sum() > 100 and same.mean() > 0.9, same.mean()
    faint = (r.own_alpha < 1e-4) & (r.layer.alpha < 1e-4)  # the image's empty border
    assert faint.mean() > 0.05
    assert j.layer.alpha[faint].max() < 1e-3 and j.own_alpha[faint].max() < 1e-3


def test_joint_pass_with_many_particles_bins_at_most_max_pairs_at_once():
    """The joint pass's memory bound: 3000 drops over 200 splats binned in depth-ordered runs of
    at most `SplatSettings.max_pairs` tile pairs give the one-run image (to float32 summation
    order: none, the order is the same), and no run holds more than the bound (a single
    Gaussian over it excepted: none here)."""
    model = random_model(200, seed=7)
    drops = _random_drops(3000, seed=8)
    one_t, many_t = {}, {}
    one = rasterize_splats_with_particles(model, CAM, drops, timings=one_t)
    many = rasterize_splats_with_particles(model, CAM, drops, settings=SplatSettings(max_pairs=500), timings=many_t)
    assert one_t["chunks"] == 1 and many_t["chunks"] > 5
    assert many_t["most_pairs"] <= 500 and many_t["pairs"] == one_t["pairs"] > 3200
    for a, b in [(one.layer.color, many.layer.color), (one.layer.alpha, many.layer.alpha), (one.splat.rgb, many.splat.rgb),
                 (one.own_alpha, many.own_alpha), (one.splat.median_depth, many.splat.median_depth)]:
        np.testing.assert_array_equal(a, b)


def test_max_pairs_is_checked():
    with pytest.raises(Exception, match="SplatSettings.max_pairs"):
        SplatSettings(max_pairs=0)


def test_tiles_wholly_behind_the_scene_skip_their_gaussians_exactly():
    """A wall over whole tiles (16 px, the left one of CAM's 40 x 30 and more) at a random
    depth per pixel: the kernel skips a tile's remaining Gaussians once each is behind every
    open pixel's scene (`tiles._open_far`), in one run and in depth chunks (max_pairs=60,
    where a chunk's tile starts from the pixels the last one stopped): the same image as the
    every-Gaussian-at-every-pixel reference under the same wall, nothing behind the wall, and
    the image beside it is the wall-less one's bit for bit, where no pixel is in front of it."""
    model = random_model(n=300, degree=1, seed=7)
    rng = np.random.default_rng(8)
    wall = np.full((CAM.height, CAM.width), np.inf, np.float32)
    wall[:, :32] = rng.uniform(3.6, 4.4, (CAM.height, 32)).astype(np.float32)  # through the cloud
    wall[:16, 32:] = 0.5  # and a tile row's end in front of all of it
    ref = rasterize_splats_reference(model, CAM, scene_depth=wall)
    free = rasterize_splats(model, CAM)
    for settings in (SplatSettings(), SplatSettings(max_pairs=60)):
        got = rasterize_splats(model, CAM, scene_depth=wall, settings=settings)
        np.testing.assert_allclose(got.rgb, ref.rgb, atol=2e-5)
        np.testing.assert_allclose(got.alpha, ref.alpha, atol=2e-5)
        assert (got.alpha[:16, 32:] == 0).all()
        np.testing.assert_array_equal(got.rgb[16:, 32:], free.rgb[16:, 32:])
    assert 0.2 < got.alpha[:, :32].mean() < free.alpha[:, :32].mean()  # the wall hides some of it


def test_the_early_stop_fires_behind_walls_and_changes_no_bit():
    """`SplatSettings.early_out` on against off, under walls over whole tiles (a random depth
    per pixel through the cloud, a tile row's end in front of all of it), one set and joint
    (drops with a wall of their own), in one run and in depth chunks: every output the same
    bit for bit (a skipped Gaussian adds nothing at any pixel and the rest keep their order),
    and the pass reads fewer pairs (`timings["pairs_read"]`) with it on: it fires. Off reads
    every pair but those after a tile stopped."""
    from geoweather.raster.splats import JointImage

    model = random_model(n=300, degree=1, seed=7)
    drops = _random_drops(120, seed=3)
    rng = np.random.default_rng(8)
    wall = np.full((CAM.height, CAM.width), np.inf, np.float32)
    wall[:, :32] = rng.uniform(3.6, 4.4, (CAM.height, 32)).astype(np.float32)
    wall[:16, 32:] = 0.5
    drop_wall = np.where(np.isfinite(wall), wall - 0.3, np.inf).astype(np.float32)

    def arrays(img):
        if isinstance(img, JointImage):
            return [*arrays(img.splat), img.own_alpha, img.layer.color, img.layer.alpha, img.layer.depth]
        return [img.rgb, img.alpha, img.depth, img.median_depth]

    for max_pairs in (20_000_000, 60):
        for joint in (False, True):
            runs = {}
            for on in (True, False):
                t = {}
                s = SplatSettings(max_pairs=max_pairs, early_out=on)
                if joint:
                    img = rasterize_splats_with_particles(model, CAM, drops, scene_depth=wall, particle_depth=drop_wall,
                                                          settings=s, timings=t)
                else:
                    img = rasterize_splats(model, CAM, scene_depth=wall, settings=s, timings=t)
                runs[on] = (arrays(img), t)
            for a, b in zip(runs[True][0], runs[False][0]):
                np.testing.assert_array_equal(a, b)
            on_t, off_t = runs[True][1], runs[False][1]
            assert on_t["pairs"] == off_t["pairs"] and off_t["pairs_read"] <= off_t["pairs"]
            assert on_t["pairs_read"] < 0.8 * off_t["pairs_read"], (max_pairs, joint, on_t, off_t)
    assert on_t["chunks"] > 3


def test_early_out_is_checked():
    with pytest.raises(Exception, match="SplatSettings.early_out"):
        SplatSettings(early_out="yes")


def test_opaque_drops_over_a_far_wall_keep_the_splats_own_alpha_in_depth_chunks():
    """The joint pass's early stop (`tiles._open_far`, two sets): a pixel is open for the splat
    while the splat's OWN transmittance is (drops that saturate the colour stop it, not the
    splat's alpha and median behind them). Stacked opaque drops in front of a per-pixel wall,
    far (6 m) exactly where they saturate the colour and near (3.8 m) elsewhere, in one run and
    in depth chunks: the splat's own alpha and median are the splat-alone ones (the review's
    mutant deciding "open" by the colour's T is off by 0.1 in own_alpha)."""
    from geoweather.raster.gaussians import Gaussians

    model = random_model(n=300, degree=1, seed=7)
    wall = np.full((CAM.height, CAM.width), np.inf, np.float32)
    xs = (np.array([6.0, 10.0]) + 0.5 - CAM.cx) / CAM.fx * 1.5
    pos = [[x * (4 + y) / 1.5, y, 0.0] for x in xs for y in (-2.7, -2.6, -2.5, -2.4)]  # 4 stacked opaque drops x 2
    drops = Gaussians.from_numpy(pos, [[0.12, 0.05, 0.25]] * len(pos), [[1.0, 0, 0, 0]] * len(pos),
                                 [0.995] * len(pos), [(0.5, 0.8, 0.4)] * len(pos))
    free = rasterize_splats_with_particles(model, CAM, drops)
    wall[:, :32] = 3.8  # a near wall over the left tiles,
    wall[:, :32][free.layer.alpha[:, :32] > 0.9999] = 6.0  # far exactly where the drops saturate the colour
    alone = rasterize_splats(model, CAM, scene_depth=wall)
    for s in (SplatSettings(), SplatSettings(max_pairs=40)):
        t = {}
        j = rasterize_splats_with_particles(model, CAM, drops, scene_depth=wall, settings=s, timings=t)
        assert (j.layer.alpha > 0.9999)[wall == 6.0].all()
        np.testing.assert_allclose(j.own_alpha, alone.alpha, atol=1e-6)
        np.testing.assert_array_equal(j.splat.median_depth, alone.median_depth)
    assert t["chunks"] > 3


def test_drops_behind_the_splats_wall_but_before_their_own_scene_are_still_composited():
    """The joint pass's early stop needs BOTH sets behind their own scene depth: drops behind
    the splat's wall (3.3 m over the left tiles) and with no scene of their own
    (particle_depth None) are drawn as the every-Gaussian reference draws them (the review's
    mutant stopping on the splat's wall alone loses them: layer alpha off by 0.83)."""
    from geoweather.raster.gaussians import Gaussians
    from geoweather.raster.splats import rasterize_splats_with_particles_reference

    model = random_model(n=250, degree=1, seed=5)
    wall = np.full((CAM.height, CAM.width), np.inf, np.float32)
    wall[:, :32] = 3.3
    rng = np.random.default_rng(1)
    n = 40
    z, u, v = rng.uniform(4.5, 5.0, n), rng.uniform(2, 30, n), rng.uniform(2, 28, n)
    pos = np.stack([(u + 0.5 - CAM.cx) / CAM.fx * z, z - 4.0, -(v + 0.5 - CAM.cy) / CAM.fy * z], 1)
    drops = Gaussians.from_numpy(pos, np.full((n, 3), 0.06), np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.8),
                                 np.full((n, 3), 0.7))
    j = rasterize_splats_with_particles(model, CAM, drops, scene_depth=wall)
    r = rasterize_splats_with_particles_reference(model, CAM, drops, scene_depth=wall)
    assert r.layer.alpha[:, :32].max() > 0.1
    assert np.abs(j.layer.alpha - r.layer.alpha).max() < 0.03


def test_linear_color_unpremultiplies_and_decodes_and_is_zero_where_empty():
    """`SplatImage.linear_color`: the composite divided by alpha, clipped and decoded from sRGB
    (0.5 display at alpha 0.4 -> srgb_to_linear(0.5) = 0.214); nothing (alpha 0) gives zeros."""
    from geoweather.conventions import srgb_to_linear
    from geoweather.raster.splats import SplatImage

    rgb = np.array([[[0.2, 0.2, 0.2], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]], np.float32)
    alpha = np.array([[0.4, 0.0, 0.25]], np.float32)  # the last one over-bright: clipped to 1
    z = np.full((1, 3), np.inf, np.float32)
    got = SplatImage(rgb, alpha, z, z).linear_color()
    np.testing.assert_allclose(got[0, 0], srgb_to_linear(np.float32(0.5)), rtol=1e-6)
    assert (got[0, 1] == 0).all() and got[0, 2] == pytest.approx([1, 1, 1])


def test_packed_rows_are_cache_line_aligned_and_hold_the_footprints_values_unchanged():
    from geoweather.raster.tiles import P_CB, P_EY, P_OPAC, P_Z, PACK_COLS, Footprints, pack_footprints, packed_rows

    for n in (0, 1, 7, 1000):
        p = packed_rows(n)
        assert p.shape == (n, PACK_COLS) and p.dtype == np.float32 and (n == 0 or p.ctypes.data % 64 == 0)
        assert not p.any()
    rng = np.random.default_rng(0)
    f = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    fp = Footprints(f(5, 2), f(5, 3), f(5, 2), f(5), f(5, 3), f(5), f(5, 3), f(5))
    p = pack_footprints(fp)
    assert p.ctypes.data % 64 == 0
    want = np.column_stack([fp.means2d, fp.conics, fp.cut2, fp.opac, fp.zplane, fp.colors, fp.ext, fp.z])
    np.testing.assert_array_equal(p, want)  # the columns in P_* order
    assert (P_CB, P_OPAC, P_EY, P_Z) == (3, 6, 14, 15)


def test_reused_rows_after_another_model_of_the_same_size_give_the_fresh_buffers_image():
    # the projection's packed rows are kept between frames (`_reused_rows`): a model whose
    # Gaussians are culled (behind the camera) where the last one's were visible must not read
    # what the last projection left in their rows, and every column a visible row is read at is
    # written (the buffer poisoned with NaN before the second projection: any column left
    # unwritten shows)
    from geoweather.raster import splats as sp

    a, b = random_model(n=300, degree=1, seed=21), random_model(n=300, degree=1, seed=22)
    b = dataclasses.replace(b, means=np.where(np.arange(300)[:, None] % 3 == 0, b.means - [0.0, 9.0, 0.0], b.means))
    sp._ROWS.by_size = {}
    fresh = rasterize_splats(b, CAM)
    rasterize_splats(a, CAM)  # leaves its rows in the buffer b's projection reuses
    again = rasterize_splats(b, CAM)
    sp._reused_rows(300)[:] = np.nan
    poisoned = rasterize_splats(b, CAM)
    assert len(sp._ROWS.by_size) == 1
    for f in ("rgb", "alpha", "depth", "median_depth"):
        np.testing.assert_array_equal(getattr(again, f), getattr(fresh, f))
        np.testing.assert_array_equal(getattr(poisoned, f), getattr(fresh, f))
    for n in (5, 6, 7):
        sp._reused_rows(n)
    assert sorted(sp._ROWS.by_size) == [6, 7]


def test_projection_pair_counts_are_the_rectangles_tiles_and_zero_for_culled_gaussians():
    from geoweather.raster.splats import project_packed
    from geoweather.raster.tiles import pair_counts

    model = random_model(n=500, degree=0, seed=31)
    model = dataclasses.replace(model, means=model.means * 3.0)  # some off-image, some behind the camera
    _, rect, on, _, counts = project_packed(model, CAM, SplatSettings())
    assert 0 < on.sum() < len(on) and counts.dtype == np.int64
    np.testing.assert_array_equal(counts, pair_counts(rect[:, :2], rect[:, 2:], on))
    assert (counts[~on] == 0).all() and (counts[on] >= 1).all()


def test_unpremultiplied_linear_kernel_is_numpy_within_an_ulp_with_zero_nan_tiny_and_over_range_alpha():
    from geoweather.raster.splats import unpremultiplied_linear, unpremultiplied_linear_reference

    rng = np.random.default_rng(13)
    a = rng.random((37, 53)).astype(np.float32)
    a[a < 0.1] = 0.0  # alpha 0: zeros
    rgb = (rng.random((37, 53, 3)) * 1.3 * a[..., None]).astype(np.float32)  # over 1 after un-premultiplying: clipped
    rgb[0, 0] = np.nan
    a[0, 1], a[0, 2], a[0, 3], a[0, 4] = 1e-30, -0.5, np.nan, np.inf  # tiny, negative, NaN, inf alpha
    rgb[1, :5] = [[0.0, 0.04045, 0.0405], [1e-8, 0.5, 1.0], [0.2, 0.2, 0.2], [0.3, 0.6, 0.9], [0.04, 0.041, 0.04045]]
    a[1, :5] = 1.0  # the sRGB knee from both sides
    got, ref = unpremultiplied_linear(rgb, a), unpremultiplied_linear_reference(rgb, a)
    assert got.dtype == np.float32 and got.shape == rgb.shape
    # NaN where the reference has it, and within 1 ulp elsewhere: numpy's float32 power takes its
    # AVX-512 SIMD path where the CPU has one (1 ulp off libm's in 14 % of these values); bit for bit on AVX2
    assert (np.isnan(got) == np.isnan(ref)).all()
    np.testing.assert_array_max_ulp(got[~np.isnan(ref)], ref[~np.isnan(ref)], maxulp=1)
    assert np.isnan(got[0, 0]).all() and (got[0, 2:4] == 0).all() and (got[a == 0] == 0).all()
    pick = rng.integers(0, 37 * 53, 100)  # gathered rows (the sampler's 1-D use) and float64 input (the reference)
    np.testing.assert_array_max_ulp(unpremultiplied_linear(rgb.reshape(-1, 3)[pick], a.reshape(-1)[pick]),
                                    unpremultiplied_linear_reference(rgb.reshape(-1, 3)[pick], a.reshape(-1)[pick]), maxulp=1)
    np.testing.assert_array_equal(unpremultiplied_linear(rgb.astype(np.float64), a),
                                  unpremultiplied_linear_reference(rgb.astype(np.float64), a))
    assert unpremultiplied_linear(np.zeros((0, 3), np.float32), np.zeros(0, np.float32)).shape == (0, 3)
