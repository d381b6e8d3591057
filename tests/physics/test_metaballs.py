"""Metaball snow density: kernel, closed-form depth map, fast grid against the KD-tree reference."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.physics.metaball_grid import MetaballGrid
from geoweather.physics.metaballs import (
    field_reference,
    flat_layer_field,
    gradient_normals,
    kernel,
    kernel_gradient,
    layer_depth,
    occupancy,
    slope_weight,
    tau_for_depth,
)

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None)
settings.load_profile("ci")


def test_kernel_reference_values():
    # K(0) = sigma, K(R) = 0, K(R/2) = sigma (3/4)^3, nothing outside R (compact support)
    assert kernel(0.0, 0.5, 2.0) == 2.0
    assert kernel(0.5, 0.5, 2.0) == 0.0
    assert kernel(0.25, 0.5, 2.0) == pytest.approx(2.0 * 0.75**3)
    assert kernel(0.7, 0.5, 2.0) == 0.0


def test_kernel_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    off = rng.uniform(-0.3, 0.3, (50, 3))
    g = kernel_gradient(off, 0.5, 1.3)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (kernel(np.linalg.norm(off + e, axis=1), 0.5, 1.3) - kernel(np.linalg.norm(off - e, axis=1), 0.5, 1.3)) / (2 * h)
        np.testing.assert_allclose(g[:, k], fd, atol=1e-6)


def _lattice(side: float, half: float = 4.0):
    g = np.arange(-half, half, side) + side / 2
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)


@pytest.mark.parametrize("z, rel", [(0.0, 0.01), (0.1, 0.01), (0.2, 0.01), (0.35, 0.03)])
def test_flat_layer_closed_form_matches_lattice_sum(z, rel):
    # The closed form pi R^2 / (4 A) (1 - z^2/R^2)^4 is the plane average of a lattice's field;
    # with R = 1.5 s the lattice's ripple is under 1 % up to z = 0.4 R, 3 % at 0.7 R (where the
    # kernel's footprint sqrt(R^2 - z^2) shrinks toward the lattice spacing).
    s, r = 1 / 3, 0.5
    c = _lattice(s)
    u = np.linspace(-s / 2, s / 2, 7)
    px, py = np.meshgrid(u, u)
    pts = np.stack([px.ravel(), py.ravel(), np.full(px.size, z)], 1)
    f, _ = field_reference(pts, c, np.full(len(c), r), np.ones(len(c)))
    assert f.mean() == pytest.approx(float(flat_layer_field(z, radius=r, area_per_ball=s * s)), rel=rel)


def test_tau_and_depth_are_inverse_and_depth_monotone():
    r, a = 0.5, (0.5 / 1.5) ** 2
    depths = np.array([0.01, 0.05, 0.15, 0.3, 0.39])
    taus = np.array([tau_for_depth(d, radius=r, area_per_ball=a) for d in depths])
    assert np.all(np.diff(taus) < 0)  # deeper snow: lower threshold
    np.testing.assert_allclose([layer_depth(t, radius=r, area_per_ball=a) for t in taus], depths, rtol=1e-9)
    # a half-weight layer (partial shelter) is thinner, and one below tau has no snow at all
    t = tau_for_depth(0.15, radius=r, area_per_ball=a)
    assert 0 < layer_depth(t, radius=r, area_per_ball=a, weight=0.9) < 0.15
    assert layer_depth(t, radius=r, area_per_ball=a, weight=0.3) == 0.0


def test_tau_for_depth_rejects_depth_beyond_the_balls():
    with pytest.raises(ValueError):
        tau_for_depth(0.5, radius=0.5, area_per_ball=0.1)


def test_occupancy_is_one_half_on_the_surface():
    assert occupancy(1.2, 1.2) == pytest.approx(0.5)
    assert occupancy(2.0, 1.2) > 0.99 and occupancy(0.0, 1.2) < 0.01


def test_slope_weight_flat_wall_and_threshold():
    up = np.array([0, 0, 1.0])
    th = np.radians(50)
    n = np.array([[0, 0, 1.0], [1, 0, 0], [np.sin(th), 0, np.cos(th)], [0, 0, -1.0]])
    w = slope_weight(n, up, 50.0)
    assert w[0] > 0.999 and w[1] < 1e-9 and w[2] == pytest.approx(0.5) and w[3] < 1e-9


def test_grid_matches_kdtree_reference_with_mixed_radii():
    rng = np.random.default_rng(3)
    c = rng.uniform(-2, 2, (400, 3)) * [1, 1, 0.2]
    r = rng.choice([0.5, 0.25, 0.125], 400)
    sig = rng.uniform(0.2, 1.0, 400)
    grid = MetaballGrid.build(c, r, sig, np.tile([0, 0, 1.0], (400, 1)), rng.uniform(0, 1, 400))
    p = rng.uniform(-2.5, 2.5, (3000, 3)) * [1, 1, 0.3]
    f, g, _, _ = grid.evaluate(p)
    fr, gr = field_reference(p, c, r, sig)
    np.testing.assert_allclose(f, fr, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, gr, rtol=1e-10, atol=1e-10)


def test_grid_side_and_attribute_are_density_weighted():
    grid = MetaballGrid.build([[0, 0, 0.0]], [0.5], [1.0], [[0, 0, 1.0]], [0.3])
    f, _, side, a = grid.evaluate([[0.1, 0, 0.2], [0, 0, -0.2], [3, 3, 3]])
    assert side[0] == pytest.approx(0.2) and side[1] == pytest.approx(-0.2)
    assert a[0] == pytest.approx(0.3)
    assert f[2] == 0 and side[2] == 0 and a[2] == 0  # no ball reaches: zeros, not NaN


def test_zero_gradient_falls_back_to_the_given_normal():
    # at a lone ball's centre the density is maximal and its gradient exactly zero
    grid = MetaballGrid.build([[0, 0, 0.0]], [0.5], [1.0])
    _, g, _, _ = grid.evaluate([[0, 0, 0.0], [0, 0, 0.3]])
    n = gradient_normals(g, np.array([0, 0, 1.0]), scale=2.0)
    np.testing.assert_allclose(n[0], [0, 0, 1])
    np.testing.assert_allclose(n[1], [0, 0, 1], atol=1e-6)  # above the ball: outward is up
    assert np.isfinite(n).all()


@given(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_gradient_normals_are_unit_for_any_gradient(v):
    n = gradient_normals(np.array([v]), np.array([0, 0, 1.0]), scale=1.0)
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-6)


def _single_ball_hit(d0, r, sig, tau):
    # sigma (1 - r^2/R^2)^3 = tau at r* = R sqrt(1 - (tau / sigma)^(1/3))
    return d0 - r * np.sqrt(1 - (tau / sig) ** (1 / 3))


@pytest.mark.parametrize("sphere", [False, True])
def test_march_finds_a_single_balls_level_set(sphere):
    grid = MetaballGrid.build([[0, 0, 0.0]], [0.5], [1.0])
    o = np.array([[0.0, 0, 3.0], [0.0, 0, -2.0], [2.0, 2.0, 2.0]])
    d = np.array([[0.0, 0, -1], [0.0, 0, 1], [0.0, 0, -1]])
    t = grid.march(o, d, np.full(3, 10.0), 0.4, step=0.005, sphere=sphere)
    assert t[0] == pytest.approx(_single_ball_hit(3.0, 0.5, 1.0, 0.4), abs=1e-6)
    assert t[1] == pytest.approx(_single_ball_hit(2.0, 0.5, 1.0, 0.4), abs=1e-6)
    assert t[2] == np.inf  # misses the ball


def test_march_stops_at_tmax():
    grid = MetaballGrid.build([[0, 0, 0.0]], [0.5], [1.0])
    t = grid.march(np.array([[0, 0, 3.0]]), np.array([[0, 0, -1.0]]), np.array([2.0]), 0.4, step=0.005)
    assert t[0] == np.inf  # the surface lies beyond tmax (behind the scene's own hit)


def test_sphere_tracing_agrees_with_dense_marching_on_a_layer():
    rng = np.random.default_rng(5)
    s, r = 1 / 3, 0.5
    c = _lattice(s, 3.0)
    grid = MetaballGrid.build(c, np.full(len(c), r), np.ones(len(c)))
    tau = tau_for_depth(0.15, radius=r, area_per_ball=s * s)
    o = np.tile([0.0, 0.0, 2.0], (500, 1))
    d = rng.normal(size=(500, 3)) * [0.4, 0.4, 0]  # land well inside the lattice
    d[:, 2] = -2.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ref = grid.march(o, d, np.full(500, 20.0), tau, step=0.002)
    st_ = grid.march(o, d, np.full(500, 20.0), tau, step=0.002, sphere=True)
    np.testing.assert_allclose(st_, ref, atol=1e-3)
    z = (o + ref[:, None] * d)[:, 2]
    assert np.all(np.abs(z - 0.15) < 0.03)  # the layer's surface is at the depth asked, +- ripple


def test_amplitude_for_weight_makes_a_flat_layer_s_depth_proportional_to_its_weight():
    """`amplitude_for_weight` is exact: the closed-form layer depth of its amplitude is w x the
    full depth, for every nest's radius (each carries rho R_k), 0 at w = 0, the full depth at 1."""
    from geoweather.physics.metaballs import amplitude_for_weight

    w = np.linspace(0.0, 1.0, 41)
    for rho in (0.1, 0.3, 0.8):
        for radius in (1.0, 0.25):
            a_per = (radius / 1.75) ** 2
            tau = tau_for_depth(rho * radius, radius=radius, area_per_ball=a_per)
            d = layer_depth(tau, radius=radius, area_per_ball=a_per, weight=amplitude_for_weight(w, depth_per_radius=rho))
            np.testing.assert_allclose(d, w * rho * radius, atol=1e-12)
    assert amplitude_for_weight(np.array([0.0]), depth_per_radius=0.3)[0] == 0.0
    assert amplitude_for_weight(np.array([1.0]), depth_per_radius=0.3)[0] == pytest.approx(1.0)
    # the plain amplitude (w) carries nothing below tau / peak: the step the mapping removes
    tau = tau_for_depth(0.3, radius=1.0, area_per_ball=1 / 1.75**2)
    assert layer_depth(tau, radius=1.0, area_per_ball=1 / 1.75**2, weight=0.6) == 0.0


def test_two_stacked_low_weight_sheets_make_no_more_snow_than_their_weights_under_the_knee():
    """Fields add: two sheets of w = 0.05 0.3 R apart (a fur's stacked sheets, a wall's bumps) under
    the exact linear amplitudes (knee 0: 0.69 each) make a cover 0.82 of the full depth; under the
    knee (0.5) none, and never deeper than (w1 + w2) x depth. At and over the knee the depth is
    still exactly w x depth; knee 1 is the plain amplitude w."""
    from geoweather.physics.metaball_grid import MetaballGrid
    from geoweather.physics.metaballs import amplitude_for_weight

    R, rho = 1.0, 0.3
    s = R / 1.75
    tau = tau_for_depth(rho * R, radius=R, area_per_ball=s * s)
    g = np.arange(-8, 9) * s
    X, Y = np.meshgrid(g, g, indexing="ij")

    def top(layers):
        c = np.concatenate([np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1) for z, _ in layers])
        sig = np.concatenate([np.full(X.size, a) for _, a in layers])
        grid = MetaballGrid.build(c, np.full(len(c), R), sig, np.tile([0, 0, 1.0], (len(c), 1)), sig)
        z = np.linspace(-1.5, 1.0, 5001)
        f = grid.evaluate(np.stack([np.zeros_like(z), np.zeros_like(z), z], 1))[0]
        inside = np.flatnonzero(f >= tau)
        return float(z[inside[-1]]) if len(inside) else 0.0

    w = 0.05
    exact = float(amplitude_for_weight(np.array([w]), depth_per_radius=rho)[0])
    kneed = float(amplitude_for_weight(np.array([w]), depth_per_radius=rho, knee=0.5)[0])
    assert top([(0.0, exact), (-0.3, exact)]) > 0.7 * rho * R  # the defect the knee removes
    assert top([(0.0, kneed), (-0.3, kneed)]) <= 2 * w * rho * R
    wk = np.array([0.5, 0.75, 1.0])
    a_per = s * s
    np.testing.assert_allclose(layer_depth(tau, radius=R, area_per_ball=a_per,
                                           weight=amplitude_for_weight(wk, depth_per_radius=rho, knee=0.5)), wk * rho * R, atol=1e-12)
    np.testing.assert_allclose(amplitude_for_weight(np.array([0.2, 0.6]), depth_per_radius=rho, knee=1.0), [0.2, 0.6])
