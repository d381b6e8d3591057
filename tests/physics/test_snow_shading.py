"""Snow shading (ClimateNeRF supp. Eq. 19 / 22) and the Reinhard colour transfer."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from geoweather.physics.color_transfer import PRESETS, LabStats, lab_to_rgb, rgb_to_lab, transfer
from geoweather.physics.snow_shading import greyscale, shadow_term, snow_albedo, snow_radiance, wrap_lighting


def test_snow_albedo_reference_values():
    assert snow_albedo(1.0, 2.0) == pytest.approx(1.0)  # over white: white
    assert snow_albedo(0.0, 2.0) == pytest.approx(2.0 / 3.0)  # over black: c0 / (1 + c0)
    assert snow_albedo(0.0, 0.0) == 0.0  # c0 = 0: the surface shows through fully


def test_wrap_lighting_reference_values():
    l = np.array([0, 0, 1.0])
    n = np.array([[0, 0, 1.0], [1, 0, 0], [0, 0, -1.0]])
    phi = wrap_lighting(n, l, 0.5)
    np.testing.assert_allclose(phi, [1.0, 0.5 / 1.5, 0.0], atol=1e-7)  # facing, terminator, away
    assert wrap_lighting(n[1:2], l, 0.0)[0] == 0.0  # gamma = 0 is Lambert's max(n.l, 0)


def test_shadow_term_and_grey_radiance():
    assert shadow_term(1.0, 0.7, 0.3) == pytest.approx(1.0)
    assert shadow_term(0.0, 0.7, 0.3) == pytest.approx(0.3)
    # white light, white snow over white, facing the sun, unshadowed: L = beta_s + V_s0
    L = snow_radiance(np.array([1.0]), np.array([[0, 0, 1.0]]), np.array([1.0]), color=(1, 1, 1), c0=2.0, beta_s=0.7,
                      v_s0=0.3, gamma=0.4, sun_dir=np.array([0, 0, 1.0]), sun_rgb=(1, 1, 1), sky_rgb=np.ones(3))
    np.testing.assert_allclose(L, [[1.0, 1.0, 1.0]], atol=1e-6)
    assert greyscale(np.array([1.0, 1.0, 1.0])) == pytest.approx(1.0)


@given(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3))
def test_lab_roundtrip(c):
    rgb = np.maximum(np.array([c]), 1e-3)
    np.testing.assert_allclose(lab_to_rgb(rgb_to_lab(rgb)), rgb, rtol=1e-6, atol=1e-9)


def test_transfer_strength_zero_is_identity_and_one_matches_target_statistics():
    rng = np.random.default_rng(0)
    src_rgb = rng.uniform(0.02, 0.6, (4000, 3)) * [0.6, 1.0, 0.5]  # greenish scene
    src = LabStats.of(src_rgb)
    dst = PRESETS["winter"]
    np.testing.assert_array_equal(transfer(src_rgb, src, dst, 0.0), src_rgb.astype(np.float32))
    out = transfer(src_rgb, src, dst, 1.0)
    got = LabStats.of(out)
    # exact in lab before clipping to [0, 1]; the few clipped colours move the stats slightly
    np.testing.assert_allclose(got.mean, dst.mean, atol=0.02)
    np.testing.assert_allclose(got.std, dst.std, rtol=0.05, atol=0.01)


def test_transfer_flat_source_channel_does_not_divide_by_zero():
    grey = np.full((10, 3), 0.3)
    out = transfer(grey, LabStats.of(grey), PRESETS["winter"], 1.0)
    assert np.isfinite(out).all()


def test_transfer_kernel_matches_numpy_reference():
    from geoweather.physics.color_transfer import transfer_reference

    rng = np.random.default_rng(3)
    rgb = rng.uniform(-0.1, 1.3, (4000, 3))  # negatives and over-range: the floor and the clip
    rgb[:50] = 0.0  # black: LMS at its floor
    rgb[50:60] = 1.0
    src, dst = LabStats.of(np.clip(rgb, 0, 1)), PRESETS["winter"]
    for strength in (0.3, 1.0):
        got, ref = transfer(rgb, src, dst, strength), transfer_reference(rgb, src, dst, strength)
        assert got.dtype == np.float32 and got.shape == rgb.shape
        np.testing.assert_array_equal(got, ref)  # the same float64 arithmetic: bit-identical
    img = rgb[:3600].astype(np.float32).reshape(60, 60, 3)  # an image keeps its shape
    np.testing.assert_array_equal(transfer(img, src, dst, 0.7), transfer_reference(img, src, dst, 0.7))
    assert transfer(np.zeros((0, 3)), src, dst, 1.0).shape == (0, 3)


def test_transfer_of_colours_not_three_wide_raises():
    import pytest

    src, dst = LabStats.of(np.full((4, 3), 0.3)), PRESETS["winter"]
    with pytest.raises(ValueError, match=r"rgb must be \(\.\.\., 3\), got shape \(3, 4\)"):
        transfer(np.random.default_rng(0).random((3, 4)), src, dst, 0.5)


def test_transfer_kernel_keeps_nan_as_the_reference_does():
    from geoweather.physics.color_transfer import transfer_reference

    rgb = np.array([[np.nan, 0.2, 0.3], [0.1, 0.2, 0.3]])
    src, dst = LabStats.of(rgb[1:]), PRESETS["winter"]
    got, ref = transfer(rgb, src, dst, 1.0), transfer_reference(rgb, src, dst, 1.0)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    assert np.isnan(got[0]).all() and np.isfinite(got[1]).all()
