"""Optics of the water surface against analytic values and properties."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.physics import optics

WATER = 1.33
DERANDOMIZED = settings(derandomize=True, max_examples=200, deadline=None)


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --- Fresnel --------------------------------------------------------------------------------
def test_fresnel_normal_incidence_is_n_minus_1_over_n_plus_1_squared():
    expected = ((WATER - 1) / (WATER + 1)) ** 2
    assert optics.fresnel_dielectric(np.array([1.0]), WATER)[0] == pytest.approx(expected, rel=1e-12)
    # from below (inside the water looking up) the same value: normal incidence is symmetric
    assert optics.fresnel_dielectric(np.array([-1.0]), WATER)[0] == pytest.approx(expected, rel=1e-12)


def test_fresnel_p_reflectance_vanishes_at_brewster():
    theta_b = np.arctan(WATER)
    rs, rp = optics.fresnel_dielectric_sp(np.array([np.cos(theta_b)]), WATER)
    assert rp[0] < 1e-20
    assert rs[0] > 0.05  # s-light still reflects
    # and from below, at the inside Brewster angle arctan(1 / n)
    rs, rp = optics.fresnel_dielectric_sp(np.array([-np.cos(np.arctan(1 / WATER))]), WATER)
    assert rp[0] < 1e-20


def test_fresnel_is_one_beyond_the_critical_angle_from_below():
    crit = np.arcsin(1 / WATER)
    theta = np.array([crit + 1e-6, crit + 0.1, 1.2, np.pi / 2 - 1e-9])
    r = optics.fresnel_dielectric(-np.cos(theta), WATER)
    np.testing.assert_array_equal(r, 1.0)
    # just inside Snell's window it transmits
    assert optics.fresnel_dielectric(np.array([-np.cos(crit - 0.05)]), WATER)[0] < 1.0


def test_fresnel_is_one_at_grazing_incidence():
    assert optics.fresnel_dielectric(np.array([0.0]), WATER)[0] == 1.0


def test_fresnel_index_matched_interface_reflects_nothing_even_at_grazing():
    r = optics.fresnel_dielectric(np.array([1.0, 0.5, 1e-9, 0.0, -0.3]), 1.0)
    np.testing.assert_array_equal(r, 0.0)


def test_fresnel_matches_the_sin_tan_form_of_eq15_away_from_its_singularities():
    theta = np.linspace(0.01, np.pi / 2 - 0.01, 500)
    np.testing.assert_allclose(optics.fresnel_dielectric(np.cos(theta), WATER), optics.fresnel_sin_tan(theta, WATER), rtol=1e-9, atol=1e-14)


@DERANDOMIZED
@given(cos_i=st.floats(-1.0, 1.0), eta=st.floats(1.0, 3.0))
def test_fresnel_is_a_probability(cos_i, eta):
    rs, rp = optics.fresnel_dielectric_sp(np.array([cos_i]), eta)
    r = optics.fresnel_dielectric(np.array([cos_i]), eta)
    for x in (rs, rp, r):
        assert np.isfinite(x).all() and 0.0 <= x[0] <= 1.0


@DERANDOMIZED
@given(theta=st.floats(0.0, np.pi / 2), eta=st.floats(1.0, 3.0))
def test_fresnel_is_symmetric_under_swapping_sides(theta, eta):
    """Light going air -> water at theta_i reflects as much as light going water -> air along the
    transmitted direction (Stokes reciprocity)."""
    cos_i = np.cos(theta)
    sin_t = np.sin(theta) / eta
    cos_t = np.sqrt(1 - sin_t**2)
    from_air = optics.fresnel_dielectric(np.array([cos_i]), eta)[0]
    from_water = optics.fresnel_dielectric(np.array([-cos_t]), eta)[0]
    # 1e-10, not 1e-12: near grazing (theta -> 90 deg, found by hypothesis at 1.5703125) cos_t from
    # sqrt(1 - sin_t^2) and the inverted side's own square root round differently in float64
    assert from_water == pytest.approx(from_air, abs=1e-10)


@DERANDOMIZED
@given(
    d=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3),
    n=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3),
)
def test_no_nan_for_any_unit_vectors(d, n):
    d, n = unit(d)[None].astype(np.float32), unit(n)[None].astype(np.float32)
    r = optics.reflect(d, n)
    t, tir = optics.refract(d, n, WATER)
    t2, tir2 = optics.refract(d, n, 1 / WATER)
    cos_i = -(d * n).sum(-1)
    rr = optics.fresnel_dielectric(cos_i, WATER)
    for x in (r, t, t2, rr):
        assert np.isfinite(x).all()
    for v in (r, t, t2):
        assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    assert not tir[0]  # air -> water never reflects totally


# --- reflect / refract ---------------------------------------------------------------------
def test_reflect_mirrors_about_the_normal():
    d = unit([[1.0, 0.0, -1.0]]).astype(np.float32)
    r = optics.reflect(d, np.float32([[0, 0, 1]]))
    np.testing.assert_allclose(r, unit([[1.0, 0.0, 1.0]]), atol=1e-7)


def test_refract_obeys_snell():
    theta = np.linspace(0.0, 1.5, 40)
    d = np.stack([np.sin(theta), np.zeros_like(theta), -np.cos(theta)], 1).astype(np.float32)
    n = np.tile(np.float32([0, 0, 1]), (len(theta), 1))
    t, tir = optics.refract(d, n, WATER)
    assert not tir.any()
    sin_t = np.hypot(t[:, 0], t[:, 1])
    np.testing.assert_allclose(np.sin(theta), WATER * sin_t, atol=1e-6)
    assert (t[:, 2] < 0).all()  # it continues downward into the water


def test_refract_total_internal_reflection_flag_and_mirror_fallback():
    crit = np.arcsin(1 / WATER)
    theta = np.array([crit - 0.01, crit + 0.01])
    d = np.stack([np.sin(theta), np.zeros(2), np.cos(theta)], 1).astype(np.float32)  # going up, from below
    n = np.tile(np.float32([0, 0, 1]), (2, 1))
    t, tir = optics.refract(d, n, 1 / WATER)
    assert list(tir) == [False, True]
    np.testing.assert_allclose(t[1], optics.reflect(d[1:], n[1:])[0], atol=1e-6)
    assert t[0, 2] > 0  # inside Snell's window: out into the air


def test_refract_normal_incidence_goes_straight_through():
    d = np.float32([[0, 0, -1]])
    t, tir = optics.refract(d, np.float32([[0, 0, 1]]), WATER)
    np.testing.assert_allclose(t, d, atol=1e-7)
    assert not tir[0]


# --- the SG lobe and its sigma points --------------------------------------------------------
@pytest.mark.parametrize("lam", [1e-6, 0.5, 3.0, 50.0, 1000.0, 1e5])
def test_sg_moments_match_numerical_integration(lam):
    u = np.linspace(0, min(2.0, 60.0 / lam), 400001)  # the lobe's support, finely resolved
    p = np.exp(-lam * u)
    z = np.trapezoid(p, u)
    m1, m2 = optics.sg_moments(lam)
    assert m1 == pytest.approx(np.trapezoid(u * p, u) / z, rel=1e-5)
    assert m2 == pytest.approx(np.trapezoid(u * u * p, u) / z, rel=1e-4)


def test_sigma_point_rule_of_a_sharp_lobe():
    theta, w = optics.sigma_point_rule(1e6)
    assert theta == pytest.approx(2.0 / np.sqrt(1e6), rel=1e-3)
    np.testing.assert_allclose(w, [0.5, 0.125, 0.125, 0.125, 0.125], rtol=1e-4)
    assert w.sum() == pytest.approx(1.0)


def test_infinitely_sharp_lobe_is_a_mirror():
    theta, w = optics.sigma_point_rule(np.inf)
    assert theta == 0.0 and w[0] == 1.0
    mu = unit([[0.3, 0.1, 0.8]]).astype(np.float32)
    d, w = optics.sigma_point_dirs(mu, np.inf, np.array([0, 0, 1.0]))
    np.testing.assert_allclose(d[0], np.repeat(mu, 5, 0), atol=1e-7)


@pytest.mark.parametrize("lam", [5.0, 100.0, 2000.0])
def test_sigma_points_reproduce_the_lobe_moments(lam):
    """The rule integrates u = 1 - cos and u^2 over the lobe exactly (the lobe well above the water)."""
    mu = np.float32([[0.0, 0.0, 1.0]])
    d, w = optics.sigma_point_dirs(mu, lam, np.array([0.0, 0.0, 1.0]))
    u = 1.0 - d[0] @ mu[0]
    m1, m2 = optics.sg_moments(lam)
    assert (w * u).sum() == pytest.approx(m1, rel=1e-4)
    assert (w * u * u).sum() == pytest.approx(m2, rel=1e-3)


def test_monte_carlo_samples_follow_the_lobe():
    rng = np.random.default_rng(0)
    mu = np.float32([[0.0, 0.0, 1.0]])
    lam = 40.0
    d = optics.sample_sg(mu, lam, 200000, rng, np.array([0.0, 0.0, 1.0]))[0]
    u = 1.0 - d @ mu[0]
    m1, m2 = optics.sg_moments(lam)
    assert u.mean() == pytest.approx(m1, rel=0.01)
    assert (u * u).mean() == pytest.approx(m2, rel=0.02)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)


def test_lobe_directions_that_would_go_below_the_water_are_folded_back_above():
    """A lobe around a grazing mirror direction: its lower sigma point and half its samples
    would go under the water; they come back above, mirrored about the plane."""
    up = np.array([0.0, 0.0, 1.0])
    mu = unit([[1.0, 0.0, 0.01]]).astype(np.float32)
    d, _ = optics.sigma_point_dirs(mu, 100.0, up)
    assert (d[0] @ up >= 0).all()
    theta, _ = optics.sigma_point_rule(100.0)
    # the one tilted down by theta lands at elevation theta - 0.01 rad above the water
    el = np.arcsin(np.clip(d[0] @ up, -1, 1))
    assert np.isclose(el, theta - np.arcsin(mu[0, 2]), atol=1e-4).any()
    s = optics.sample_sg(mu, 100.0, 5000, np.random.default_rng(1), up)
    assert (s[0] @ up >= 0).all()


def test_lobe_frame_straight_up_has_a_frame():
    t1, t2 = optics.lobe_frame(np.float32([[0, 0, 1]]), np.array([0, 0, 1.0]))
    assert np.isfinite(t1).all() and np.isfinite(t2).all()
    assert np.linalg.norm(t1) == pytest.approx(1) and abs(t1[0] @ t2[0]) < 1e-6


def test_schlick_is_within_a_hundredth_of_fresnel_for_water_up_to_70_degrees():
    from geoweather.physics.optics import schlick_fresnel

    f0 = ((1.333 - 1) / (1.333 + 1)) ** 2
    cos = np.cos(np.radians(np.arange(0.0, 70.5, 0.5)))
    assert np.abs(schlick_fresnel(cos, f0) - optics.fresnel_dielectric(cos, 1.333)).max() < 0.01
    assert schlick_fresnel(np.array([1.0, 0.0, -0.5, 1.5]), f0) == pytest.approx([f0, 1.0, 1.0, f0])


def test_lobe_rule_climatenerf_preset_is_the_5_sigma_points():
    mu = optics.normalize(np.array([[1.0, 0.2, 0.3], [0.0, 0.0, 1.0]], np.float32))  # one along up
    up = np.array([0.0, 0.0, 1.0])
    rule = optics.lobe_rule(300.0, points=5, rule="climatenerf")
    d, w = optics.sigma_point_dirs(mu, 300.0, up)
    np.testing.assert_allclose(optics.lobe_rule_dirs(mu, rule, up), d, atol=1e-6)
    np.testing.assert_allclose(rule.weights, w)


@pytest.mark.parametrize("lam", [30.0, 1000.0, 1e5])
@pytest.mark.parametrize("points", [5, 17, 65])
def test_stratified_lobe_rule_integrates_the_lobe_moments(lam, points):
    """Equal-mass strata of u = 1 - cos: weights sum to 1, and the rule's mean of u converges to
    the lobe's E[u] (`sg_moments`) as points grow (midpoint rule of the inverse CDF)."""
    rule = optics.lobe_rule(lam, points=points)
    assert rule.n_points == points and rule.weights.sum() == pytest.approx(1.0)
    mu = np.array([[0.0, 0.6, 0.8]], np.float32)
    d = optics.lobe_rule_dirs(mu, rule, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    u = 1.0 - rule.side[..., 0].ravel()  # the side points' own cosines (before any folding)
    m1 = (rule.weights[1:] * u).sum()
    assert m1 == pytest.approx(optics.sg_moments(lam)[0], rel=0.5 / np.sqrt(points))


def test_lobe_rule_of_a_mirror_is_the_centre_alone_and_bad_counts_are_refused():
    for lam in (np.inf, 1e13):
        rule = optics.lobe_rule(lam)
        assert rule.n_points == 1 and rule.weights.tolist() == [1.0]
    with pytest.raises(ValueError, match="1 \\+ 4P"):
        optics.lobe_rule(100.0, points=6)
    with pytest.raises(ValueError, match="climatenerf rule has 5"):
        optics.lobe_rule(100.0, points=9, rule="climatenerf")
