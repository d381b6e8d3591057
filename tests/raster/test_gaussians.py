"""The Gaussian rasterizer: fast paths against the exact sum, closed forms, depth test, grads."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.raster.gaussians import (
    Gaussians,
    RasterSettings,
    pixel_ray_norms,
    project,
    rasterize,
    rasterize_reference,
    ray_depth_to_z,
)

CAM = Camera.look_at([0.0, 0.0, 0.0], [0.0, 5.0, 0.0], width=64, height=48, fov_y_deg=60.0)
"""Looks along +Y from the origin: camera x = world +X, camera y = world -Z, camera z = +Y."""


def random_gaussians(n: int, seed: int, *, dtype=torch.float32) -> Gaussians:
    rng = np.random.default_rng(seed)
    g = Gaussians.from_numpy(
        rng.uniform([-2.5, 2.0, -1.8], [2.5, 8.0, 1.8], (n, 3)),
        rng.uniform(0.02, 0.25, (n, 3)),
        rng.normal(size=(n, 4)),
        rng.uniform(0.05, 0.95, n),
        rng.uniform(0.0, 1.0, (n, 3)),
    )
    return Gaussians(*(getattr(g, f).to(dtype) for f in ("means", "scales", "quats", "opacities", "colors")))


def one_gaussian(mean, sigma, opacity=0.8, color=(0.2, 0.5, 0.9), *, dtype=torch.float32) -> Gaussians:
    t = lambda a: torch.tensor(a, dtype=dtype)
    return Gaussians(t([mean]), t([[sigma] * 3]), t([[1.0, 0.0, 0.0, 0.0]]), t([opacity]), t([color]))


def pixel_centres(cam: Camera):
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
    return xs + 0.5, ys + 0.5


def truncation_bound(g: Gaussians, cam: Camera, settings: RasterSettings, fast_alpha, scene_depth=None) -> np.ndarray:
    """Per-pixel bound on |fast - exact|: the alpha of every Gaussian the cut-off drops there
    (the composite is 1-Lipschitz in each alpha for colours in [0, 1]), plus t_min where the
    fast path terminated early (what it skipped has transmittance < t_min). -> (H, W)."""
    p = project(g, cam, settings=settings)
    xs, ys = pixel_centres(cam)
    scene_z = np.full((cam.height, cam.width), np.inf) if scene_depth is None else ray_depth_to_z(scene_depth, cam)
    bound = np.where(fast_alpha.numpy() > 1 - settings.t_min, settings.t_min, 0.0)
    for i in range(len(g)):
        if not bool(p.valid[i]):
            continue
        (mx, my), (a, b, c) = p.means2d[i].tolist(), p.conics[i].tolist()
        dx, dy = xs - mx, ys - my
        m2 = a * dx * dx + 2 * b * dx * dy + c * dy * dy
        alpha = np.minimum(settings.alpha_max, float(g.opacities[i]) * np.exp(-0.5 * m2))
        dropped = (m2 > settings.sigma_cutoff**2) & (float(p.z[i]) < scene_z)
        bound += np.where(dropped, alpha, 0.0)
    return bound


# --- fast paths against each other and against the exact sum --------------------------------
def test_numba_equals_torch_tiles():
    g = random_gaussians(80, seed=1)
    a = rasterize(g, CAM, backend="numba")
    b = rasterize(g, CAM, backend="torch")
    assert torch.allclose(a.color, b.color, atol=2e-6)
    assert torch.allclose(a.alpha, b.alpha, atol=2e-6)
    fin = torch.isfinite(a.depth)
    assert torch.equal(fin, torch.isfinite(b.depth))
    assert torch.allclose(a.depth[fin], b.depth[fin], rtol=1e-4)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_fast_matches_reference_tight_inside_bounded_at_silhouettes(backend):
    g = random_gaussians(30, seed=2)
    s = RasterSettings()
    fast = rasterize(g, CAM, settings=s, backend=backend)
    ref = rasterize_reference(g, CAM, settings=s)
    err = (fast.color - ref.color).abs().amax(-1).numpy()
    err_a = (fast.alpha - ref.alpha).abs().numpy()
    bound = truncation_bound(g, CAM, s, fast.alpha)
    # everywhere: within what the cut-off and early termination may drop (+ float32 rounding)
    assert np.all(err <= bound + 2e-6) and np.all(err_a <= bound + 2e-6)
    # inside (no footprint edge and no termination at the pixel): tight
    inside = bound < 1e-6
    assert inside.mean() > 0.3  # the test has an inside to speak of
    assert err[inside].max() < 2e-6 and err_a[inside].max() < 2e-6
    # the band at the footprint edges is bounded by the cut-off: opacity * exp(-k^2 / 2) each
    assert err.max() < 0.05


def test_numba_projection_equals_torch():
    from geoweather.raster.gaussians import _project_numba, footprint_extents

    g = random_gaussians(200, seed=11)
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    # plus the hard cases: behind the camera, inside the near plane, a zero quaternion
    extra = Gaussians(t([[0.0, -1.0, 0.0], [0.0, 0.15, 0.0], [0.3, 4.0, 0.2]]), t([[0.1] * 3] * 3),
                      t([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [0.0, 0, 0, 0]]), t([0.5] * 3), t([[1.0] * 3] * 3))
    g = Gaussians(*(torch.cat([getattr(g, f), getattr(extra, f)]) for f in ("means", "scales", "quats", "opacities", "colors")))
    s = RasterSettings()
    ref = project(g, CAM, settings=s)
    means2d, cov2d, conics, z, ext, t0, t1, on = _project_numba(g, CAM, s)
    v = ref.valid.numpy()
    np.testing.assert_allclose(z, ref.z.numpy(), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(means2d[v], ref.means2d.numpy()[v], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(cov2d[v], ref.cov2d.numpy()[v], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(conics[v], ref.conics.numpy()[v], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ext[v], footprint_extents(ref.cov2d.numpy(), s.sigma_cutoff)[v], rtol=1e-4)
    assert not on[~v].any()
    assert not on[-3:-1].any() and on[-1]


def test_wider_cutoff_converges_to_reference():
    g = random_gaussians(40, seed=3)
    ref = rasterize_reference(g, CAM)
    errs = [float((rasterize(g, CAM, settings=RasterSettings(sigma_cutoff=k)).alpha - ref.alpha).abs().max())
            for k in (2.0, 3.0, 5.0)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 2e-4  # exp(-12.5) per Gaussian plus t_min


def test_footprint_partly_outside_image_matches_reference_in_band():
    # mean just left of the image: its tail inside the image is rasterized, within the bound
    g = one_gaussian([-2.5, 3.0, 0.0], 0.25)
    s = RasterSettings()
    assert float(project(g, CAM).means2d[0, 0]) < 0
    fast, ref = rasterize(g, CAM), rasterize_reference(g, CAM)
    assert float(fast.alpha.max()) > 0.05
    assert np.all((fast.alpha - ref.alpha).abs().numpy() <= truncation_bound(g, CAM, s, fast.alpha) + 1e-6)


def test_depth_chunks_equal_one_pass():
    g = random_gaussians(120, seed=4)
    one = rasterize(g, CAM, backend="numba")
    chunked = rasterize(g, CAM, backend="numba", settings=RasterSettings(max_pairs=7))
    assert torch.allclose(one.color, chunked.color, atol=1e-6)
    assert torch.allclose(one.alpha, chunked.alpha, atol=1e-6)


def test_early_termination_behind_an_opaque_stack():
    # 12 nearly opaque Gaussians on one line of sight: the pixel terminates, and what is
    # skipped is below t_min
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    n = 12
    g = Gaussians(t([[0.0, 3.0 + 0.1 * i, 0.0] for i in range(n)]), t([[0.3] * 3] * n),
                  t([[1.0, 0, 0, 0]] * n), t([0.99] * n), t([[i / n, 0.5, 1 - i / n] for i in range(n)]))
    s = RasterSettings()
    for backend in ("numba", "torch"):
        fast = rasterize(g, CAM, settings=s, backend=backend)
        ref = rasterize_reference(g, CAM, settings=s)
        c = (CAM.height // 2, CAM.width // 2)
        assert float(fast.alpha[c]) > 1 - s.t_min
        assert float((fast.color[c] - ref.color[c]).abs().max()) <= s.t_min


# --- closed forms ---------------------------------------------------------------------------
def test_isotropic_gaussian_footprint_closed_form():
    # on the optical axis the Jacobian is diag(f/z): the footprint is isotropic with
    # variance (f sigma / z)^2 plus the dilation
    z, sigma, opacity = 4.0, 0.05, 0.7
    color = (0.2, 0.5, 0.9)
    g = one_gaussian([0.0, z, 0.0], sigma, opacity, color)
    s = RasterSettings()
    var = (CAM.fy * sigma / z) ** 2 + s.dilation_px2
    xs, ys = pixel_centres(CAM)
    r2 = (xs - CAM.cx) ** 2 + (ys - CAM.cy) ** 2
    expect = opacity * np.exp(-0.5 * r2 / var)
    ref = rasterize_reference(g, CAM)
    np.testing.assert_allclose(ref.alpha.numpy(), expect, atol=1e-6)
    fast = rasterize(g, CAM)
    within = r2 <= s.sigma_cutoff**2 * var
    np.testing.assert_allclose(fast.alpha.numpy()[within], expect[within], atol=1e-6)
    assert np.all(fast.alpha.numpy()[~within] == 0)
    np.testing.assert_allclose(fast.color.numpy(), fast.alpha.numpy()[..., None] * np.array(color), atol=1e-6)
    # depth is the distance along each pixel's ray to the plane z = 4 of the mean
    hit = fast.alpha.numpy() > 0
    np.testing.assert_allclose(fast.depth.numpy()[hit], (z * pixel_ray_norms(CAM))[hit], rtol=1e-5)
    assert np.all(np.isinf(fast.depth.numpy()[~hit]))


def test_off_axis_jacobian_closed_form():
    # an isotropic Gaussian at camera (x, 0, z): J J^T sigma^2 = f^2 sigma^2 diag(1/z^2 + x^2/z^4, 1/z^2)
    x, z, sigma = 1.5, 3.0, 0.1
    g = one_gaussian([x, z, 0.0], sigma, dtype=torch.float64)
    p = project(g, CAM, settings=RasterSettings(dilation_px2=0.0))
    f = CAM.fx
    sxx, sxy, syy = p.cov2d[0].tolist()
    assert sxx == pytest.approx(f * f * sigma * sigma * (1 / z**2 + x**2 / z**4), rel=1e-9)
    assert syy == pytest.approx(f * f * sigma * sigma / z**2, rel=1e-9)
    assert sxy == pytest.approx(0.0, abs=1e-9)
    assert p.means2d[0].tolist() == pytest.approx([f * x / z + CAM.cx, CAM.cy])


def test_ewa_covariance_matches_projected_samples():
    # a small anisotropic Gaussian far away: the linearised projection (EWA) agrees with the
    # covariance of its projected samples to first order in sigma / z
    g = random_gaussians(1, seed=5, dtype=torch.float64)
    g = Gaussians(g.means, g.scales * 0.05, g.quats, g.opacities, g.colors)
    p = project(g, CAM, settings=RasterSettings(dilation_px2=0.0))
    from geoweather.raster.gaussians import quats_to_rotmats

    rot = quats_to_rotmats(g.quats)[0].numpy()
    rng = np.random.default_rng(0)
    pts = g.means[0].numpy() + (rng.standard_normal((200_000, 3)) * g.scales[0].numpy()) @ rot.T
    uv, _ = CAM.project(pts)
    cov = np.cov(uv.T)
    sxx, sxy, syy = p.cov2d[0].tolist()
    np.testing.assert_allclose([cov[0, 0], cov[0, 1], cov[1, 1]], [sxx, sxy, syy],
                               atol=0.02 * max(sxx, syy))


# --- depth test -------------------------------------------------------------------------------
def _offaxis_setup():
    """A Gaussian at camera z = 5 seen 3 m to the side, where ray distance is 6% above z."""
    g = one_gaussian([1.7, 5.0, 0.0], 0.08, opacity=0.9)
    u = float(project(g, CAM).means2d[0, 0])
    assert pixel_ray_norms(CAM)[CAM.height // 2, int(u)] > 1.05
    return g


@pytest.mark.parametrize("backend", ["numba", "torch", "reference"])
def test_gaussian_behind_scene_depth_is_invisible(backend):
    g = _offaxis_setup()
    # a wall at camera z = 4.8: in z it is in front of the Gaussian (z = 5), but its distance
    # along these off-axis rays (~5.1 m) exceeds 5, so comparing ray distance with z would fail
    wall = (4.8 * pixel_ray_norms(CAM)).astype(np.float32)
    run = rasterize_reference if backend == "reference" else lambda *a, **k: rasterize(*a, backend=backend, **k)
    assert float(run(g, CAM).alpha.max()) > 0.5
    hidden = run(g, CAM, scene_depth=wall)
    assert float(hidden.alpha.max()) == 0.0 and float(hidden.color.max()) == 0.0
    # a wall just behind it hides nothing
    behind = run(g, CAM, scene_depth=(5.2 * pixel_ray_norms(CAM)).astype(np.float32))
    assert torch.allclose(behind.alpha, run(g, CAM).alpha)


def test_sky_depth_hides_nothing():
    g = random_gaussians(20, seed=6)
    sky = np.full((CAM.height, CAM.width), np.inf, np.float32)
    assert torch.equal(rasterize(g, CAM, scene_depth=sky).alpha, rasterize(g, CAM).alpha)


def test_nan_scene_depth_is_an_error():
    bad = np.full((CAM.height, CAM.width), np.nan, np.float32)
    with pytest.raises(ConfigError, match="NaN"):
        rasterize(random_gaussians(3, seed=0), CAM, scene_depth=bad)


def test_scene_depth_of_wrong_shape_is_an_error():
    with pytest.raises(ConfigError, match="shape"):
        rasterize(random_gaussians(3, seed=0), CAM, scene_depth=np.ones((3, 3)))


# --- hard cases -------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["numba", "torch", "reference"])
def test_zero_gaussians_leave_the_image_empty(backend):
    g = Gaussians.empty()
    img = rasterize_reference(g, CAM) if backend == "reference" else rasterize(g, CAM, backend=backend)
    assert img.color.shape == (CAM.height, CAM.width, 3)
    assert float(img.color.abs().max()) == 0.0 and float(img.alpha.max()) == 0.0
    assert bool(torch.isinf(img.depth).all())


def test_gaussians_behind_the_camera_and_at_it_are_dropped():
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    g = Gaussians(t([[0.0, -2.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.1, 0.0]]), t([[0.5] * 3] * 3),
                  t([[1.0, 0, 0, 0]] * 3), t([0.9] * 3), t([[1.0, 1, 1]] * 3))
    for img in (rasterize(g, CAM), rasterize(g, CAM, backend="torch"), rasterize_reference(g, CAM)):
        assert float(img.alpha.max()) == 0.0
        assert bool(torch.isfinite(img.color).all())


def test_bad_shapes_are_an_error():
    with pytest.raises(ConfigError, match="scales"):
        Gaussians(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(2, 4), torch.zeros(2), torch.zeros(2, 3))


def test_dtype_follows_the_inputs():
    g = random_gaussians(5, seed=7, dtype=torch.float64)
    for backend in ("numba", "torch"):
        img = rasterize(g, CAM, backend=backend)
        assert img.color.dtype == torch.float64 and img.alpha.dtype == torch.float64


# --- gradients ----------------------------------------------------------------------------------
def test_auto_backend_keeps_the_graph_when_inputs_require_grad():
    g = random_gaussians(4, seed=8)
    g.means.requires_grad_(True)
    img = rasterize(g, CAM)
    img.color.sum().backward()
    assert g.means.grad is not None and bool(g.means.grad.abs().sum() > 0)


def test_gradients_match_finite_differences():
    cam = CAM.resized(16, 12)
    g = random_gaussians(3, seed=9, dtype=torch.float64)
    # a wide cut-off keeps the footprint edges (a step in alpha) away from the pixels
    s = RasterSettings(sigma_cutoff=8.0)
    leaves = [t.clone().requires_grad_(True) for t in (g.means, g.scales, g.quats, g.opacities * 0.8, g.colors)]

    def f(*args):
        img = rasterize(Gaussians(*args), cam, settings=s, backend="torch")
        return img.color, img.alpha

    assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-5, rtol=1e-3)


def test_torch_tiles_gradient_equals_reference_gradient():
    cam = CAM.resized(16, 12)
    g = random_gaussians(5, seed=10, dtype=torch.float64)
    s = RasterSettings(sigma_cutoff=12.0, t_min=0.0)  # no cut-off or termination in effect
    grads = []
    for run in (lambda gg: rasterize(gg, cam, settings=s, backend="torch"),
                lambda gg: rasterize_reference(gg, cam, settings=s)):
        m = g.means.clone().requires_grad_(True)
        img = run(Gaussians(m, g.scales, g.quats, g.opacities, g.colors))
        (img.color * torch.linspace(0, 1, 3, dtype=torch.float64)).sum().backward()
        grads.append(m.grad)
    assert torch.allclose(grads[0], grads[1], rtol=1e-6, atol=1e-9)
