"""The wave height field and rays against it."""
import numpy as np
import pytest

from geoweather.physics import waves

SPEC = waves.WaveSpec(frequency_per_m=0.8, amplitude_m=0.05, wind_dir=(1.0, 0.5), n_waves=8)


def random_rays(n, rng, *, h_lo=-0.3, h_hi=2.0):
    oxy = rng.uniform(-10, 10, (n, 2))
    oh = rng.uniform(h_lo, h_hi, n)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return oxy, oh, d[:, :2], d[:, 2]


def test_deterministic_in_seed_and_time():
    a = waves.make_wave_field(SPEC, seed=3)
    b = waves.make_wave_field(SPEC, seed=3)
    c = waves.make_wave_field(SPEC, seed=4)
    xy = np.random.default_rng(0).uniform(-5, 5, (100, 2))
    np.testing.assert_array_equal(waves.height(a, xy, 1.5), waves.height(b, xy, 1.5))
    assert not np.allclose(waves.height(a, xy, 1.5), waves.height(c, xy, 1.5))
    assert not np.allclose(waves.height(a, xy, 1.5), waves.height(a, xy, 1.6))  # animated


def test_height_is_bounded_by_the_amplitude():
    f = waves.make_wave_field(SPEC, seed=0)
    assert f.max_height == pytest.approx(SPEC.amplitude_m)
    xy = np.random.default_rng(1).uniform(-50, 50, (20000, 2))
    assert np.abs(waves.height(f, xy, 0.3)).max() <= SPEC.amplitude_m + 1e-12


def test_a_single_wave_travels_downwind_at_the_deep_water_phase_speed():
    f = waves.make_wave_field(waves.WaveSpec(frequency_per_m=0.5, amplitude_m=0.1, wind_dir=(0.0, 1.0), n_waves=1), seed=0)
    k = np.linalg.norm(f.k[0])
    c = np.sqrt(waves.GRAVITY / k)  # omega / k with omega^2 = g k
    xy = np.random.default_rng(2).uniform(-5, 5, (50, 2))
    t = 1.7
    np.testing.assert_allclose(waves.height(f, xy + [0.0, c * t], t), waves.height(f, xy, 0.0), atol=1e-12)


def test_analytic_gradient_matches_finite_differences():
    f = waves.make_wave_field(SPEC, seed=5)
    xy = np.random.default_rng(3).uniform(-5, 5, (200, 2))
    h, g = waves.height_and_gradient(f, xy, 0.4)
    eps = 1e-6
    gx = (waves.height(f, xy + [eps, 0], 0.4) - waves.height(f, xy - [eps, 0], 0.4)) / (2 * eps)
    gy = (waves.height(f, xy + [0, eps], 0.4) - waves.height(f, xy - [0, eps], 0.4)) / (2 * eps)
    np.testing.assert_allclose(g, np.stack([gx, gy], 1), atol=1e-8)
    np.testing.assert_allclose(h, waves.height(f, xy, 0.4))


def test_fused_height_and_gradient_matches_numpy():
    f = waves.make_wave_field(SPEC, seed=6)
    xy = np.random.default_rng(4).uniform(-50, 50, (1000, 2))
    h0, g0 = waves.height_and_gradient(f, xy, 2.0)
    h1, g1 = waves.height_and_gradient_fast(f, xy, 2.0)
    np.testing.assert_allclose(h1, h0, atol=1e-13)
    np.testing.assert_allclose(g1, g0, atol=1e-13)


def test_normals_are_unit_upward_and_tilt_against_the_slope():
    f = waves.make_wave_field(SPEC, seed=0)
    xy = np.random.default_rng(5).uniform(-5, 5, (100, 2))
    _, g = waves.height_and_gradient(f, xy, 0.0)
    e1, e2, n = np.eye(3)
    nrm = waves.normals_from_gradient(g, e1, e2, n)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    assert (nrm[:, 2] > 0).all()
    # perpendicular to the surface's tangents (1, 0, h_x) and (0, 1, h_y)
    np.testing.assert_allclose(nrm[:, 0] + nrm[:, 2] * g[:, 0], 0, atol=1e-6)
    np.testing.assert_allclose(nrm[:, 1] + nrm[:, 2] * g[:, 1], 0, atol=1e-6)


def test_calm_water_has_the_plane_normal_and_a_closed_form_crossing():
    f = waves.make_wave_field(waves.WaveSpec(amplitude_m=0.0), seed=0)
    nrm = waves.normals_from_gradient(waves.height_and_gradient(f, np.zeros((3, 2)), 1.0)[1], *np.eye(3))
    np.testing.assert_array_equal(nrm, np.tile([0, 0, 1.0], (3, 1)).astype(np.float32))
    s, above = waves.intersect(f, np.zeros((2, 2)), np.array([2.0, -1.0]), np.zeros((2, 2)), np.array([-0.5, 0.25]), 0.0)
    np.testing.assert_array_equal(s, [4.0, 4.0])
    assert list(above) == [True, False]


def test_fused_intersect_matches_the_numpy_reference():
    f = waves.make_wave_field(SPEC, seed=1)
    rays = random_rays(3000, np.random.default_rng(0))
    s1, a1, g1 = waves.intersect(f, *rays, 0.7, with_gradient=True)
    s2, a2 = waves.intersect_numpy(f, *rays, 0.7)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(np.isfinite(s1), np.isfinite(s2))
    fin = np.isfinite(s1)
    assert fin.sum() > 1000
    # float32 phases along the ray (the kernel's precision boundary) and a 1e-6 m residual
    # tolerance over the residual's slope: ~1e-5 m along the ray
    np.testing.assert_allclose(s1[fin], s2[fin], atol=1e-4)
    oxy, oh, dxy, dh = rays
    p = oxy[fin] + s1[fin, None] * dxy[fin]
    np.testing.assert_allclose(oh[fin] + s1[fin] * dh[fin], waves.height(f, p, 0.7), atol=3e-6)
    # the gradient it returns is the surface's at the crossing
    np.testing.assert_allclose(g1[fin], waves.height_and_gradient(f, p, 0.7)[1], atol=1e-4)
    np.testing.assert_array_equal(g1[~fin], 0.0)


def test_intersect_finds_the_first_crossing_found_by_dense_marching():
    f = waves.make_wave_field(SPEC, seed=2)
    oxy, oh, dxy, dh = random_rays(150, np.random.default_rng(1))
    # crossings within the reference's march range
    s, _ = waves.intersect(f, oxy, oh, dxy, dh, 0.2)
    ref = waves.intersect_reference(f, oxy, oh, dxy, dh, 0.2, s_max=60.0)
    both = np.isfinite(ref) & (ref < 50)
    assert both.sum() > 40
    # residual tolerance 1e-6 m over a residual slope >= |d_h| -> metres along the ray
    np.testing.assert_allclose(s[both], ref[both], atol=2e-4)
    p = oxy[both] + s[both, None] * dxy[both]
    np.testing.assert_allclose(oh[both] + s[both] * dh[both], waves.height(f, p, 0.2), atol=2e-6)


def test_ray_parallel_to_the_plane_does_not_cross_and_does_not_crash():
    f = waves.make_wave_field(SPEC, seed=0)
    oxy = np.zeros((4, 2))
    oh = np.array([1.0, 0.01, -0.01, 0.0])  # above, inside the wave slab, below
    dxy = np.tile([1.0, 0.0], (4, 1))
    dh = np.array([0.0, 0.0, -0.0, 1e-12])
    for fn in (waves.intersect, waves.intersect_numpy):
        with np.errstate(all="raise"):
            s, _ = fn(f, oxy, oh, dxy, dh, 0.0)
        assert np.isinf(s).all()


def test_ray_from_below_meets_the_surface_going_up():
    f = waves.make_wave_field(SPEC, seed=0)
    s, above = waves.intersect(f, np.zeros((1, 2)), np.array([-1.0]), np.array([[0.6, 0.0]]), np.array([0.8]), 0.0)
    assert not above[0]
    assert 1.0 / 0.8 - 0.1 < s[0] < 1.0 / 0.8 + 0.1
    assert -1.0 + s[0] * 0.8 == pytest.approx(waves.height(f, np.array([[0.6 * s[0], 0.0]]), 0.0)[0], abs=1e-6)


def test_ray_moving_away_from_the_surface_has_no_crossing():
    f = waves.make_wave_field(SPEC, seed=0)
    s, _ = waves.intersect(f, np.zeros((2, 2)), np.array([1.0, -1.0]), np.zeros((2, 2)), np.array([0.5, -0.5]), 0.0)
    assert np.isinf(s).all()


def test_polynomial_sincos_matches_numpy_to_float32_rounding():
    from geoweather.physics.wave_kernels import sincos32_array

    # phases along rays: up to hundreds of radians, both signs, and the quadrant boundaries
    x = np.concatenate([np.linspace(-600.0, 600.0, 400_001), np.arange(-64, 65) * (np.pi / 4)]).astype(np.float32)
    s = np.empty_like(x)
    c = np.empty_like(x)
    sincos32_array(x, s, c)
    x64 = x.astype(np.float64)  # the float32 argument, exactly
    # np.sin of float32 (libm sinf) is within ~1 ulp of 1; the polynomial within ~1.5 ulp
    assert np.abs(s - np.sin(x64)).max() < 2e-7
    assert np.abs(c - np.cos(x64)).max() < 2e-7
    assert np.abs(s - np.sin(x)).max() < 3e-7


def _grazing_rays(n, rng):
    """Rays above the 5 cm slab at slopes 0.0005..0.003: slabs 30..500 m long along the ray."""
    oxy = rng.uniform(-10, 10, (n, 2))
    oh = rng.uniform(0.06, 0.3, n)
    dh = -rng.uniform(5e-4, 3e-3, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    dxy = np.sqrt(1 - dh**2)[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
    return oxy, oh, dxy, dh


def test_grazing_rays_find_the_first_crossing_within_a_centimetre():
    """Hard case: grazing incidence. Amplitude 0.05 m, slopes < 0.003: the first crossing lies
    anywhere in a slab tens to hundreds of metres long; both the fused kernel and its numpy
    reference find it within 1 cm of a float64 dense march + bisection over the whole slab."""
    f = waves.make_wave_field(SPEC, seed=5)
    oxy, oh, dxy, dh = _grazing_rays(24, np.random.default_rng(7))
    ref = np.array([waves.intersect_reference(f, oxy[i:i + 1], oh[i:i + 1], dxy[i:i + 1], dh[i:i + 1], 0.4,
                                              s_max=(oh[i] + 0.06) / -dh[i], n_march=int((oh[i] + 0.06) / -dh[i] / 0.004))[0]
                    for i in range(len(oh))])
    assert np.isfinite(ref).all()
    s_fast, _ = waves.intersect(f, oxy, oh, dxy, dh, 0.4)
    s_np, _ = waves.intersect_numpy(f, oxy, oh, dxy, dh, 0.4)
    np.testing.assert_allclose(s_np, ref, atol=0.01)
    np.testing.assert_allclose(s_fast, ref, atol=0.01)
