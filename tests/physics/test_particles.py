"""Particle motion: determinism in (seed, index, t), continuity, drop sizes, streak shapes."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from geoweather.config import ConfigError
from geoweather.physics.particles import (
    DROP_D_MAX_MM,
    MP_N0_PER_M3_MM,
    SpawnBox,
    camera_box,
    energy_streaks,
    marshall_palmer_density,
    marshall_palmer_slope,
    particle_state,
    particle_state_reference,
    rain_population,
    rain_terminal_velocity,
    sample_drop_diameters,
    snow_population,
    streak_energy_scale,
    streak_pieces,
    streak_shapes,
    uniforms,
)

BOX = SpawnBox((-10.0, -3.0, -2.0), (20.0, 18.0, 9.0))


# --- determinism ----------------------------------------------------------------------------
def test_frame_alone_equals_frame_in_a_sequence():
    pop = rain_population(7, 2000, rate_mm_h=10.0, wind=(1.5, 0.0, 0.0))
    times = np.arange(30) / 24.0
    sequence = [particle_state(pop, t, BOX).positions for t in times]
    k = 17
    alone = particle_state(rain_population(7, 2000, rate_mm_h=10.0, wind=(1.5, 0.0, 0.0)), times[k], BOX)
    assert np.array_equal(alone.positions, sequence[k])


def test_a_particle_does_not_depend_on_the_count_or_on_other_indices():
    small = snow_population(3, 100)
    big = snow_population(3, 5000)
    a, b = particle_state(small, 2.5, BOX), particle_state(big, 2.5, BOX)
    assert np.array_equal(a.positions, b.positions[:100])
    u = uniforms(3, np.arange(50), 4, stream="x")
    assert np.array_equal(uniforms(3, np.array([41, 7]), 4, stream="x"), u[[41, 7]])


def test_seeds_and_streams_differ():
    u = uniforms(1, np.arange(1000), 2, stream="a")
    assert not np.array_equal(u, uniforms(2, np.arange(1000), 2, stream="a"))
    assert not np.array_equal(u, uniforms(1, np.arange(1000), 2, stream="b"))


def test_uniforms_are_uniform_and_uncorrelated():
    u = uniforms(0, np.arange(200_000), 2, stream="test")
    assert u.min() >= 0.0 and u.max() < 1.0
    hist, _ = np.histogram(u[:, 0], bins=20, range=(0, 1))
    # chi-square with 19 dof: the 99.9% quantile is 43.8
    assert ((hist - 10_000) ** 2 / 10_000).sum() < 43.8
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.01
    assert abs(np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1]) < 0.01  # neighbouring indices


# --- continuity and motion ------------------------------------------------------------------
@settings(deadline=None, max_examples=25, derandomize=True)
@given(t=st.floats(0.0, 1e4), seed=st.integers(0, 2**31))
def test_positions_are_continuous_in_t_except_at_wraps(t, seed):
    pop = snow_population(seed, 300, wind=(2.0, -1.0, 0.0), turbulence_m=0.4)
    dt = 1e-4
    a, b = particle_state(pop, t, BOX), particle_state(pop, t + dt, BOX)
    step = b.positions - a.positions
    wrapped = np.any(np.abs(step) > 0.5 * np.asarray(BOX.size), axis=1)
    assert wrapped.mean() < 0.01
    # elsewhere the step is the velocity times dt, to first order
    expect = a.velocities[~wrapped] * dt
    np.testing.assert_allclose(step[~wrapped], expect, atol=1e-6)


def test_rain_falls_at_terminal_velocity_with_the_wind():
    pop = rain_population(1, 500, rate_mm_h=5.0, wind=(3.0, 1.0, 0.0))
    s = particle_state(pop, 0.0, BOX)
    np.testing.assert_allclose(s.velocities[:, :2], np.tile([3.0, 1.0], (500, 1)))
    np.testing.assert_allclose(-s.velocities[:, 2], rain_terminal_velocity(pop.diameter_mm))


def test_positions_stay_in_the_box_and_fill_it_uniformly():
    pop = rain_population(5, 20_000, rate_mm_h=5.0)
    p = particle_state(pop, 123.4, BOX).positions
    lo, size = np.asarray(BOX.lo), np.asarray(BOX.size)
    assert np.all(p >= lo) and np.all(p < lo + size)
    frac = (p - lo) / size
    np.testing.assert_allclose(frac.mean(0), 0.5, atol=0.01)


def test_a_moving_box_selects_a_period_of_the_same_field():
    # shifting the box by a whole period changes nothing; by part of one, particles that stay
    # inside both boxes keep their world positions
    pop = snow_population(2, 1000)
    p0 = particle_state(pop, 1.0, BOX).positions
    shifted = SpawnBox(tuple(np.add(BOX.lo, BOX.size)), BOX.size)
    np.testing.assert_allclose(particle_state(pop, 1.0, shifted).positions - np.asarray(BOX.size), p0, atol=1e-9)
    half = SpawnBox((BOX.lo[0] + 5.0, BOX.lo[1], BOX.lo[2]), BOX.size)
    p1 = particle_state(pop, 1.0, half).positions
    both = p0[:, 0] >= BOX.lo[0] + 5.0
    np.testing.assert_allclose(p1[both], p0[both], atol=1e-9)


def test_camera_box_is_ahead_of_and_above_the_eye():
    box = camera_box(np.array([1.0, 2.0, 1.5]), np.array([0.0, 1.0, -0.2]), size_m=(10, 10, 6), ahead_m=4.0, lift_m=1.0)
    centre = np.asarray(box.lo) + np.asarray(box.size) / 2
    np.testing.assert_allclose(centre, [1.0, 6.0, 2.5])


def test_camera_box_looking_straight_down_centres_over_the_eye():
    box = camera_box(np.array([0.0, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), size_m=(4, 4, 4), lift_m=0.0)
    np.testing.assert_allclose(np.asarray(box.lo) + 2.0, [0.0, 0.0, 10.0])


# --- bad input ----------------------------------------------------------------------------------
def test_nan_wind_is_a_config_error():
    with pytest.raises(ConfigError, match="wind"):
        rain_population(0, 10, rate_mm_h=5.0, wind=(float("nan"), 0.0, 0.0))
    with pytest.raises(ConfigError, match="wind"):
        snow_population(0, 10, wind=(0.0, float("inf"), 0.0))


def test_bad_counts_and_times_are_config_errors():
    with pytest.raises(ConfigError, match="count"):
        snow_population(0, -1)
    with pytest.raises(ConfigError, match="count"):
        snow_population(0, 2.5)
    with pytest.raises(ConfigError, match="t"):
        particle_state(snow_population(0, 3), float("nan"), BOX)
    with pytest.raises(ConfigError, match="size"):
        SpawnBox((0, 0, 0), (1, 0, 1))


def test_zero_particles():
    s = particle_state(rain_population(0, 0, rate_mm_h=5.0), 1.0, BOX)
    assert s.positions.shape == (0, 3) and s.velocities.shape == (0, 3)
    shapes = streak_shapes(s.velocities, exposure_s=0.01, radius_m=0.001)
    assert shapes.scales.shape == (0, 3) and shapes.quats.shape == (0, 4)
    fused, alpha = energy_streaks(s.positions, s.velocities, np.zeros(3), np.zeros(0), np.zeros(0), exposure_s=0.01,
                                  w2c=np.eye(4), fx=100.0, fy=100.0)
    assert fused.scales.shape == (0, 3) and alpha.shape == (0,)


@pytest.mark.parametrize("t", [0.0, 1.37, -3.0, 1234.5])
@pytest.mark.parametrize("kind", ["rain", "snow"])
def test_particle_state_kernel_equals_its_numpy_definition(kind, t):
    pop = (rain_population(3, 3000, rate_mm_h=5.0, wind=(1.5, 0.0, 0.0)) if kind == "rain"
           else snow_population(3, 3000, wind=(0.5, 0.2, 0.0)))
    a, b = particle_state(pop, t, BOX), particle_state_reference(pop, t, BOX)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.velocities, b.velocities, rtol=0, atol=1e-12)
    lo, hi = np.asarray(BOX.lo), np.asarray(BOX.lo) + np.asarray(BOX.size)
    assert (a.positions >= lo).all() and (a.positions < hi).all()


@pytest.mark.parametrize("cam_v", [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (70.0, 5.0, 0.0), (0.0, 0.0, -6.5)])
def test_energy_streaks_equal_their_definition(cam_v):
    """The fused kernel against streak_shapes and min(opacity x streak_energy_scale, 1),
    particles behind the camera and a camera moving with the drops (alpha clipped at 1) included."""
    rng = np.random.default_rng(0)
    pos = rng.uniform([-4, -4, -2], [4, 4, 12], (2000, 3))  # camera at the origin looking +z: some behind it
    vel = np.array([0.0, 0.0, -6.5]) + rng.normal(0, 0.5, (2000, 3))
    radius = rng.uniform(0.5e-3, 3e-3, 2000)
    opacity = rng.uniform(0.05, 0.9, 2000)
    w2c = np.eye(4)
    shapes, alpha = energy_streaks(pos, vel, cam_v, radius, opacity, exposure_s=1 / 60, w2c=w2c, fx=300.0, fy=300.0)
    v_rel = vel - np.asarray(cam_v)
    ref = streak_shapes(v_rel, exposure_s=1 / 60, radius_m=radius)
    scale = streak_energy_scale(pos, vel, v_rel, radius, exposure_s=1 / 60, w2c=w2c, fx=300.0, fy=300.0)
    np.testing.assert_allclose(shapes.scales, ref.scales, rtol=1e-12)
    np.testing.assert_allclose(shapes.quats, ref.quats, rtol=0, atol=1e-12)
    np.testing.assert_allclose(alpha, np.minimum(opacity * scale, 1.0).astype(np.float32), rtol=1e-6)


# --- drop sizes and fall speeds ----------------------------------------------------------------
@pytest.mark.parametrize("rate", [0.5, 5.0, 50.0])
def test_marshall_palmer_density_equals_the_integral_of_the_distribution(rate):
    lam = 4.1 * rate**-0.21
    for d_min, d_max in ((0.0, math.inf), (0.5, DROP_D_MAX_MM), (1.0, 2.0)):
        numeric, _ = quad(lambda d: MP_N0_PER_M3_MM * math.exp(-lam * d), d_min, d_max)
        assert marshall_palmer_density(rate, d_min_mm=d_min, d_max_mm=d_max) == pytest.approx(numeric, rel=1e-9)
    # the full integral in closed form: N0 / Lambda
    assert marshall_palmer_density(rate) == pytest.approx(MP_N0_PER_M3_MM / lam, rel=1e-12)


def test_zero_rain_rate_has_no_drops():
    assert marshall_palmer_density(0.0) == 0.0
    with pytest.raises(ConfigError, match="rate_mm_h"):
        marshall_palmer_slope(0.0)


@pytest.mark.parametrize("rate", [1.0, 5.0, 25.0, 100.0])
def test_marshall_palmer_with_terminal_velocity_returns_the_rain_rate(rate):
    # the water flux of the distribution, R = 6 pi 1e-4 int D^3 v(D) N(D) dD (mm/h; D in mm,
    # v in m/s), recovers the rate it was fitted for: measured within 18% over 1-100 mm/h
    lam = marshall_palmer_slope(rate)
    flux, _ = quad(lambda d: d**3 * rain_terminal_velocity(d) * MP_N0_PER_M3_MM * math.exp(-lam * d), 0, DROP_D_MAX_MM)
    assert 6 * math.pi * 1e-4 * flux == pytest.approx(rate, rel=0.2)


def test_sampled_diameters_follow_the_truncated_distribution():
    rate, d_min = 10.0, 0.5
    lam = marshall_palmer_slope(rate)
    d = sample_drop_diameters(uniforms(0, np.arange(100_000), 1, stream="t")[:, 0], rate, d_min_mm=d_min)
    assert d.min() >= d_min and d.max() <= DROP_D_MAX_MM
    # mean of an exponential truncated to [a, b]: a + 1/lam - (b - a) / (exp(lam (b - a)) - 1)
    width = DROP_D_MAX_MM - d_min
    expect = d_min + 1 / lam - width / math.expm1(lam * width)
    assert d.mean() == pytest.approx(expect, rel=0.01)


def test_terminal_velocity_against_gunn_kinzer():
    # Gunn & Kinzer (1949) measurements, m/s: 1 mm 4.03, 2 mm 6.49, 4 mm 8.83
    np.testing.assert_allclose(rain_terminal_velocity(np.array([1.0, 2.0, 4.0])), [4.03, 6.49, 8.83], rtol=0.03)
    assert rain_terminal_velocity(np.array([0.05]))[0] == 0.0  # drizzle: the fit's clip


# --- streaks ----------------------------------------------------------------------------------
def test_streak_length_is_speed_times_exposure():
    v = np.array([[0.0, 0.0, -6.0], [3.0, 4.0, 0.0]])
    s = streak_shapes(v, exposure_s=1 / 50, radius_m=0.001)
    length = np.array([6.0, 5.0]) / 50
    np.testing.assert_allclose(s.scales[:, 2], np.sqrt(0.001**2 + length**2 / 12))
    np.testing.assert_allclose(s.scales[:, :2], 0.001)


@settings(deadline=None, max_examples=50, derandomize=True)
@given(st.tuples(*[st.floats(-10, 10)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_streak_axis_is_along_the_velocity(v):
    from scipy.spatial.transform import Rotation

    s = streak_shapes(np.array([v]), exposure_s=0.02, radius_m=0.001)
    w, x, y, z = s.quats[0]
    axis = Rotation.from_quat([x, y, z, w]).apply([0.0, 0.0, 1.0])
    u = np.asarray(v) / np.linalg.norm(v)
    assert abs(abs(axis @ u) - 1.0) < 1e-9


def test_streak_falling_straight_down_and_at_rest():
    s = streak_shapes(np.array([[0.0, 0.0, -7.0], [0.0, 0.0, 0.0]]), exposure_s=0.02, radius_m=0.002)
    np.testing.assert_allclose(s.quats, [[1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    np.testing.assert_allclose(s.scales[1], [0.002] * 3)  # at rest: the particle itself


# --- streaks cut into pieces along a motion toward the camera --------------------------------------
def test_a_motion_at_constant_depth_is_one_piece():
    """The pinhole projection is linear along a motion at constant depth: no cut."""
    pos = np.array([[0.3, -0.2, 2.0], [1.0, 0.5, 0.5]])
    v = np.array([[5.0, 3.0, 0.0], [-40.0, 10.0, 0.0]])
    pc = streak_pieces(pos, v, exposure_s=1 / 60, w2c=np.eye(4), near_m=0.2)
    np.testing.assert_array_equal(pc.parent, [0, 1])
    np.testing.assert_array_equal(pc.positions, pos)
    np.testing.assert_array_equal(pc.fraction, [1.0, 1.0])


def test_pieces_split_the_exposure_evenly_along_the_relative_motion():
    pos = np.array([[0.0, 0.0, 5.0]])
    v = np.array([[0.0, 0.0, -60.0]])  # 1 m toward the camera over 1/60 s: 20 % of its depth
    pc = streak_pieces(pos, v, exposure_s=1 / 60, w2c=np.eye(4), near_m=0.2, depth_step=0.05)
    assert len(pc.parent) == 4 and (pc.parent == 0).all()
    np.testing.assert_allclose(pc.fraction.sum(), 1.0)
    np.testing.assert_allclose(pc.positions[:, 2], [5.375, 5.125, 4.875, 4.625])  # mid-times of the quarters
    assert pc.positions[:, 2].mean() == pytest.approx(5.0)


def test_pieces_behind_the_near_plane_are_dropped():
    """A drop 0.5 m ahead of a camera at 70 m/s passes it during the exposure: the pieces after
    it has passed (and any at the near plane) are not drawn; the ones before keep their share."""
    pc = streak_pieces(np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, -70.0]]), exposure_s=1 / 60, w2c=np.eye(4),
                       near_m=0.2)
    assert 0 < len(pc.parent) < 16 and (pc.positions[:, 2] > 0.2).all()
    assert pc.fraction.sum() < 1.0 and (pc.fraction == 1 / 16).all()  # capped at MOTION_MAX_PIECES


def test_zero_streaks_have_no_pieces():
    pc = streak_pieces(np.zeros((0, 3)), np.zeros((0, 3)), exposure_s=1 / 60, w2c=np.eye(4), near_m=0.2)
    assert pc.positions.shape == (0, 3) and len(pc.parent) == 0


def test_a_bad_depth_step_is_refused():
    with pytest.raises(ConfigError, match="depth_step"):
        streak_pieces(np.zeros((1, 3)), np.zeros((1, 3)), exposure_s=1 / 60, w2c=np.eye(4), near_m=0.2, depth_step=0.0)
