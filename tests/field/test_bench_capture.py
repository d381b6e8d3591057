"""The capture bench's PSNR-against-time reading (`bench.field.psnr_at`)."""
import pytest

from geoweather.bench.field import psnr_at


def test_psnr_between_points_is_interpolated():
    assert psnr_at([(10.0, 12.0), (20.0, 16.0)], 15.0) == pytest.approx(14.0)


def test_psnr_before_the_first_point_is_unknown_and_after_the_last_is_held():
    curve = [(10.0, 12.0), (20.0, 16.0)]
    assert psnr_at(curve, 5.0) is None
    assert psnr_at(curve, 99.0) == pytest.approx(16.0)


def test_empty_curve_has_no_psnr():
    assert psnr_at([], 1.0) is None
