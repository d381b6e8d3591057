"""`over_through_layers`: a premultiplied layer over the frame, fogged at its own depth in one pass,
bit for bit the two-call form rgb (1 - a) + (M(C) - (1 - a) M(0)) it replaced."""
from __future__ import annotations

import numpy as np
import pytest

from geoweather.physics.media import composite_layers, layer_blend, over_through_layers

FOG = (1.0 / 40.0, 30.0, 5000.0, np.array([0.8, 0.82, 0.85], np.float32))
RAIN = (1.0 / 900.0, 1500.0, 5000.0, np.array([0.5, 0.55, 0.6], np.float32))


def _frame(n: int = 4000, seed: int = 0):
    rng = np.random.default_rng(seed)
    rgb = rng.random((n, 3), np.float32)
    alpha = np.where(rng.random(n) < 0.4, rng.random(n), 0.0).astype(np.float32)
    color = (rng.random((n, 3)) * alpha[:, None]).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = np.where(alpha > 0, rng.uniform(0.5, 400.0, n), np.inf)
    dist[:5] = np.inf  # particles at infinity (never drawn, but the kernel must not care)
    return rgb, color, alpha, np.array([1.6]), d[:, 2].copy(), dist


def _two_calls(rgb, color, alpha, oz, dz, dist, layers):
    if len(layers) == 1:
        s, top, far, c = layers[0]
        m = lambda x: layer_blend(x, s, top, oz, dz, dist, c, far)  # noqa: E731
    else:
        m = lambda x: composite_layers(x, oz, dz, dist, layers)  # noqa: E731
    keep = 1.0 - alpha[:, None]
    out = rgb * keep
    out += m(color) - keep * m(np.zeros_like(color))
    return out


@pytest.mark.parametrize("layers", [[FOG], [RAIN], [FOG, RAIN]], ids=["fog", "rain", "fog+rain"])
def test_over_through_layers_is_bit_identical_to_the_two_calls(layers):
    rgb, color, alpha, oz, dz, dist = _frame()
    want = _two_calls(rgb, color, alpha, oz, dz, dist, layers)
    got = rgb.copy()
    over_through_layers(got, color, alpha, oz, dz, dist, layers)
    np.testing.assert_array_equal(got, want)


def test_pixels_without_particles_are_left_exactly_as_they_were():
    rgb, color, alpha, oz, dz, dist = _frame()
    got = rgb.copy()
    over_through_layers(got, color, alpha, oz, dz, dist, [FOG, RAIN])
    np.testing.assert_array_equal(got[alpha == 0], rgb[alpha == 0])


def test_an_opaque_particle_is_a_fogged_surface():
    # alpha 1: the pixel is the particle's colour through the fog at its depth, T c + (1 - T) c_fog
    sigma, top, far, fog = FOG
    rgb = np.full((1, 3), 0.3, np.float32)
    c = np.array([[0.9, 0.1, 0.2]], np.float32)
    over_through_layers(rgb, c, np.ones(1, np.float32), np.array([1.0]), np.zeros(1), np.array([20.0]), [FOG])
    t = np.exp(-sigma * 20.0)
    np.testing.assert_allclose(rgb[0], t * c[0] + (1 - t) * fog, rtol=1e-6)


def test_zero_pixels_and_missing_layers():
    empty = np.zeros((0, 3), np.float32)
    over_through_layers(empty, empty, np.zeros(0, np.float32), np.array([0.0]), np.zeros(0), np.zeros(0), [FOG])
    with pytest.raises(ValueError, match="no layers"):
        over_through_layers(np.zeros((2, 3), np.float32), np.zeros((2, 3)), np.ones(2), np.zeros(1), np.zeros(2),
                            np.ones(2), [])
    with pytest.raises(ValueError, match="float32"):
        over_through_layers(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2), np.zeros(1), np.zeros(2), np.ones(2), [FOG])


def test_over_through_a_layer_of_clear_air_is_refused_not_nan():
    from geoweather.physics.media import over_through_layers

    rgb = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match="sigma > 0"):
        over_through_layers(rgb, np.ones((2, 3), np.float32), np.ones(2, np.float32), np.zeros(1), np.zeros(2),
                            np.full(2, np.inf), [(0.0, np.inf, np.inf, np.ones(3))])
