"""The cross-machine pin comparison (tests/pins.py) passes float32 noise and nothing more."""
import numpy as np
import pytest

from tests.pins import assert_pinned


def _frame():
    rng = np.random.default_rng(3)
    return rng.random((20, 30, 3)).astype(np.float32)


def test_a_pin_passes_values_a_few_ulp_off():
    ref = _frame()
    got = np.nextafter(np.nextafter(ref, np.float32(2)), np.float32(2))  # 2 ulp up everywhere
    assert_pinned(got, ref, "rgb")


@pytest.mark.parametrize("change", [1e-4, -1e-3])
def test_a_pin_fails_where_one_value_moves_past_float_noise(change):
    ref = _frame()
    got = ref.copy()
    got[5, 7, 1] += np.float32(change)
    with pytest.raises(AssertionError, match="1 of 1800 values"):
        assert_pinned(got, ref, "rgb")


def test_a_pin_fails_where_a_nan_or_an_inf_moves_and_passes_where_both_have_it():
    ref = _frame()
    ref[0, 0, 0], ref[1, 1, 1] = np.nan, np.inf
    assert_pinned(ref.copy(), ref, "depth")
    for bad in (np.float32(0.5), np.float32(-np.inf)):
        got = ref.copy()
        got[1, 1, 1] = bad
        with pytest.raises(AssertionError, match="inf"):
            assert_pinned(got, ref, "depth")
    got = ref.copy()
    got[0, 0, 0] = 0.5
    with pytest.raises(AssertionError, match="NaN"):
        assert_pinned(got, ref, "depth")


def test_labels_must_match_exactly_and_dtypes_and_shapes_too():
    ref = np.zeros((4, 5), np.uint8)
    got = ref.copy()
    got[2, 3] = 1
    with pytest.raises(AssertionError, match="1 of 20"):
        assert_pinned(got, ref, "labels")
    with pytest.raises(AssertionError):
        assert_pinned(ref.astype(np.int32), ref, "labels")
    with pytest.raises(AssertionError):
        assert_pinned(ref[:3], ref, "labels")


def test_a_pin_allows_the_stated_share_of_outliers_and_not_one_more():
    ref = _frame()
    got = ref.copy()
    got.reshape(-1)[:18] += 0.01  # 1 % of 1800
    assert_pinned(got, ref, "rgb", outliers=0.01)
    got.reshape(-1)[18] += 0.01
    with pytest.raises(AssertionError, match="19 of 1800 values .*18 allowed"):
        assert_pinned(got, ref, "rgb", outliers=0.01)
