"""Comparing a re-rendered frame with a pinned one, across machines.

A pin is recorded on one machine and checked on others, whose CPUs take different SIMD paths
through numpy's float32 exp/log/power (numpy dispatches AVX-512 kernels where the CPU has them).
Measured on an AVX-512 EPYC against recordings made on an AVX2 machine: the street's snow and
all-weather frames differ in 732 / 880 rgb values by 1-4 ulp (max 1.8e-7), the splat scene's
clear frame in 3180 rgb values by up to 4.8e-7 and in its depth by up to 1.9e-6 m at 13 m; labels
and the street's depth are unchanged. In the splat scene's all-weather frame the noise is
amplified: 48 of its 2257 pixels move by 1e-6 to 1e-5, and three snow pixels by 0.004-0.012 (the
snow there depends on a threshold that a 1-ulp difference upstream flips).

So integers (labels) and the positions of NaN and +-inf must match exactly, finite floats within
PIN_ATOL + PIN_RTOL |ref|; a pin may widen atol and allow a stated share of values past it
(`outliers`), saying why.
Every behaviour change these pins have caught moved values by 1e-3 or more (the re-recordings in
test_behaviour_unchanged's docstring), except one (the finite-extent fog: 1063 values by at most
2.4e-7), which this tolerance would not catch; such a change needs its own test."""
from __future__ import annotations

import numpy as np

PIN_ATOL = 1e-6
"""Absolute tolerance of a finite float value (linear rgb ~ [0, 1]; depth in metres)."""
PIN_RTOL = 1e-6
"""Relative tolerance: ~8 float32 ulp (depth at 100 m: 1e-4 m)."""


def assert_pinned(got: np.ndarray, ref: np.ndarray, what: str, *, atol: float = PIN_ATOL,
                  outliers: float = 0.0) -> None:
    """got equals the pinned ref: the same dtype and shape; integers, NaN and infinities exactly;
    finite floats within atol + PIN_RTOL |ref|, except at most a share `outliers` of them."""
    got, ref = np.asarray(got), np.asarray(ref)
    assert got.dtype == ref.dtype and got.shape == ref.shape, f"{what}: {got.dtype}{got.shape} vs {ref.dtype}{ref.shape}"
    if not np.issubdtype(ref.dtype, np.floating):
        assert np.array_equal(got, ref), f"{what}: {int(np.sum(got != ref))} of {got.size} values differ"
        return
    for name, test in (("NaN", np.isnan), ("+inf", np.isposinf), ("-inf", np.isneginf)):
        moved = test(got) != test(ref)
        assert not moved.any(), f"{what}: {int(moved.sum())} values are {name} in one and not the other"
    fin = np.isfinite(ref)
    g, r = got[fin].astype(np.float64), ref[fin].astype(np.float64)
    diff = np.abs(g - r)
    off = int(np.sum(diff > atol + PIN_RTOL * np.abs(r)))
    allowed = int(np.floor(outliers * got.size))
    assert off <= allowed, (f"{what}: {off} of {got.size} values differ by more than {atol:g} + {PIN_RTOL:g} |ref| "
                            f"({allowed} allowed; max |diff| {float(diff.max()):.3g})")
