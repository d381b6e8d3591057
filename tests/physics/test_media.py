import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from geoweather.physics.media import (
    KOSCHMIEDER,
    fog_blend,
    layer_blend,
    optical_depth_layer,
    optical_depth_exponential,
    optical_depth_homogeneous,
    sigma_from_visibility,
    transmittance,
)


def _quad(sigma0, h, z0, oz, dz, s, steps=20000):
    u = (np.arange(steps) + 0.5) / steps
    z = oz + s * u * dz
    return sigma0 * np.exp(-(z - z0) / h).sum() * s / steps


def test_visibility_gives_two_percent_contrast():
    sigma = sigma_from_visibility(250.0)
    assert transmittance(sigma * 250.0) == pytest.approx(0.02)
    assert KOSCHMIEDER == pytest.approx(3.912, abs=1e-3)


@given(st.floats(1e-6, 10), st.floats(0, 500), st.floats(0, 500))
def test_beer_lambert_is_multiplicative_homogeneous(sigma, a, b):
    t_ab = transmittance(optical_depth_homogeneous(sigma, np.array([a + b])))
    t_a = transmittance(optical_depth_homogeneous(sigma, np.array([a])))
    t_b = transmittance(optical_depth_homogeneous(sigma, np.array([b])))
    np.testing.assert_allclose(t_ab, t_a * t_b, rtol=1e-9, atol=1e-300)


@given(st.floats(0, 30), st.floats(-1, 1), st.floats(0.01, 200), st.floats(0.01, 200))
def test_beer_lambert_is_multiplicative_height_fog(oz, dz, a, b):
    """T over [0, a + b] = T over [0, a] x T over [a, a + b] starting from the split point."""
    sig, h = 0.05, 8.0
    tau_ab = optical_depth_exponential(sig, h, 0.0, np.array([oz]), np.array([dz]), np.array([a + b]))
    tau_a = optical_depth_exponential(sig, h, 0.0, np.array([oz]), np.array([dz]), np.array([a]))
    tau_b = optical_depth_exponential(sig, h, 0.0, np.array([oz + a * dz]), np.array([dz]), np.array([b]))
    np.testing.assert_allclose(tau_ab, tau_a + tau_b, rtol=1e-7)


@pytest.mark.parametrize("dz", [0.7, -0.4, 0.0, 1e-12, -1e-12, 0.05])
def test_height_fog_integral_matches_quadrature(dz):
    sig, h, z0, oz, s = 0.04, 6.0, 0.0, 3.0, 80.0
    tau = optical_depth_exponential(sig, h, z0, np.array([oz]), np.array([dz]), np.array([s]))[0]
    assert tau == pytest.approx(_quad(sig, h, z0, oz, dz, s), rel=1e-6)


def test_horizontal_ray_sees_the_density_at_its_height():
    sig, h = 0.1, 5.0
    tau = optical_depth_exponential(sig, h, 0.0, np.array([10.0]), np.array([0.0]), np.array([50.0]))[0]
    assert tau == pytest.approx(sig * np.exp(-2.0) * 50.0, rel=1e-12)


def test_ray_to_infinity_upward_converges_downward_is_opaque():
    sig, h = 0.1, 5.0
    tau = optical_depth_exponential(sig, h, 0.0, np.array([0.0, 0.0, 0.0]), np.array([0.5, -0.5, 0.0]), np.array([np.inf] * 3))
    assert tau[0] == pytest.approx(sig * h / 0.5)
    assert np.isinf(tau[1]) and np.isinf(tau[2])
    assert transmittance(tau[1]) == 0.0


def test_huge_densities_and_steep_descent_are_not_nan():
    tau = optical_depth_exponential(1e30, 0.01, 0.0, np.array([-50.0, 1e4, 0.0]), np.array([-1.0, -1.0, 1.0]), np.array([1e5, 2e4, 1e-30]))
    assert not np.isnan(tau).any() and (tau >= 0).all()
    out = fog_blend(np.ones((3, 3), np.float32), tau, np.array([0.5, 0.5, 0.5]))
    assert np.isfinite(out).all()


def test_zero_density_is_exactly_transparent_even_to_infinity():
    assert optical_depth_homogeneous(0.0, np.array([np.inf]))[0] == 0.0
    assert optical_depth_exponential(0.0, 5.0, 0.0, np.array([1.0]), np.array([-1.0]), np.array([np.inf]))[0] == 0.0


def test_fog_blend_limits():
    rgb = np.array([[0.2, 0.4, 0.6]], np.float32)
    c = np.array([0.8, 0.8, 0.85])
    np.testing.assert_allclose(fog_blend(rgb, np.array([0.0]), c), rgb)
    np.testing.assert_allclose(fog_blend(rgb, np.array([np.inf]), c), c[None], rtol=1e-6)


def test_layer_length_closed_forms():
    """Inside going up: to the top; inside level or down: the whole (capped) segment; above
    going down: from where it enters; above going up or level: nothing."""
    from geoweather.physics.media import layer_length

    oz = np.array([1.0, 1.0, 1.0, 1.0, 300.0, 300.0, 300.0, 300.0])
    dz = np.array([0.5, 0.0, -0.5, 0.5, -0.5, 0.5, 0.0, -1.0])
    s = np.array([np.inf, np.inf, 10.0, 100.0, np.inf, np.inf, np.inf, 50.0])
    got = layer_length(200.0, oz, dz, s, far_m=5000.0)
    np.testing.assert_allclose(got, [398.0, 5000.0, 10.0, 100.0, 5000.0 - 200.0, 0.0, 0.0, 0.0])


def test_layer_optical_depth_is_additive_along_a_ray():
    """Beer-Lambert through the layer: T(0, a + b) = T(0, a) T(a, a + b) for rays crossing the top."""
    from geoweather.physics.media import optical_depth_layer

    rng = np.random.default_rng(5)
    oz = rng.uniform(-5, 400, 500)
    dz = rng.uniform(-1, 1, 500)
    a, b = rng.uniform(0, 600, (2, 500))
    whole = optical_depth_layer(0.02, 200.0, oz, dz, a + b)
    split = optical_depth_layer(0.02, 200.0, oz, dz, a) + optical_depth_layer(0.02, 200.0, oz + a * dz, dz, b)
    np.testing.assert_allclose(whole, split, rtol=1e-9, atol=1e-9)


def _layer_rays(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:50, 2] = 0.0  # level rays: they never reach the top
    dist = rng.exponential(300.0, n)
    dist[::7] = np.inf  # rays to the sky
    oz = rng.uniform(-5.0, 3000.0, n)  # origins below and above the layer
    return rng.random((n, 3), dtype=np.float32), oz, d[:, 2], dist


@pytest.mark.parametrize("far_m", [np.inf, 5000.0])
@pytest.mark.parametrize("sigma", [2e-3, 5.0])
def test_layer_blend_equals_reference(far_m, sigma):
    rad, oz, dz, dist = _layer_rays()
    color = np.array([0.5, 0.6, 0.7], np.float32)
    ref = fog_blend(rad, optical_depth_layer(sigma, 1500.0, oz, dz, dist, far_m), color)
    np.testing.assert_allclose(layer_blend(rad, sigma, 1500.0, oz, dz, dist, color, far_m), ref, rtol=0, atol=1e-6)
    # one origin for every ray (a camera's primary rays) is the same as that origin repeated
    one = layer_blend(rad, sigma, 1500.0, oz[:1], dz, dist, color, far_m)
    ref1 = fog_blend(rad, optical_depth_layer(sigma, 1500.0, np.full_like(oz, oz[0]), dz, dist, far_m), color)
    np.testing.assert_allclose(one, ref1, rtol=0, atol=1e-6)


def test_layer_blend_reads_float32_strided_rays_as_their_float64_copies():
    """A camera's dirs[:, 2] (a float32 strided view) and float32 depths go in as they are:
    bit for bit what converting them to contiguous float64 first gives."""
    rad, oz, dz, dist = _layer_rays()
    dirs = np.stack([np.zeros_like(dz), np.zeros_like(dz), dz], 1).astype(np.float32)
    d32 = dist.astype(np.float32)
    color = np.array([0.5, 0.6, 0.7], np.float32)
    got = layer_blend(rad, 2e-3, 1500.0, oz[:1], dirs[:, 2], d32, color, 5000.0)
    want = layer_blend(rad, 2e-3, 1500.0, oz[:1], np.ascontiguousarray(dirs[:, 2], np.float64),
                       d32.astype(np.float64), color, 5000.0)
    np.testing.assert_array_equal(got, want)


def test_layer_blend_zero_density_is_exactly_transparent_even_to_infinity():
    rad, oz, dz, dist = _layer_rays(200)
    np.testing.assert_array_equal(layer_blend(rad, 0.0, 1500.0, oz, dz, dist, np.ones(3)), rad)


def test_layer_blend_opaque_layer_is_the_medium_colour():
    rad, _, _, _ = _layer_rays(10)
    out = layer_blend(rad, 1e6, 1500.0, np.zeros(1), np.zeros(10), np.full(10, np.inf), np.array([0.2, 0.3, 0.4]))
    np.testing.assert_allclose(out, np.broadcast_to([0.2, 0.3, 0.4], (10, 3)), atol=1e-7)
    assert np.isfinite(out).all()


def test_layer_blend_refuses_origins_that_do_not_match_the_rays():
    with pytest.raises(ValueError, match="origin_z"):
        layer_blend(np.zeros((4, 3)), 1.0, 10.0, np.zeros(3), np.zeros(4), np.ones(4), np.ones(3))
