"""The field's transmittance along rays (what a falling flake meets: `Snow.fall_test`): the numba
pass for a voxel grid against the torch reference, and the cases at the box's edges."""
import numpy as np
import pytest
import torch

from geoweather.field._march_kernels import transmittance_voxel
from geoweather.field.render import transmittance_reference
from tests.field.test_depth_render import _bundle

STEP = 0.02


def _rays(seed: int, n: int = 400):
    g = np.random.default_rng(seed)
    o = g.uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 1.3], (n, 3)).astype(np.float32)  # inside and outside the box
    d = g.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    start = g.uniform(0.0, 0.3, n).astype(np.float32)
    return torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(start)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_transmittance_matches_the_reference(seed):
    """Same transmittance to float rounding (float64 sums in both), on rays from inside and
    outside the box in every direction, occupancy cells known empty included; not vacuous:
    both clear and blocked rays."""
    bundle = _bundle(seed, mean=5.0)
    o, d, s = _rays(seed)
    ref = transmittance_reference(o, d, s, bundle, step=STEP).numpy()
    fast = transmittance_voxel(o, d, s, bundle, step=STEP)
    np.testing.assert_allclose(fast, ref, rtol=1e-5, atol=1e-6)
    assert (ref > 0.9).any() and (ref < 0.1).any() and ((ref > 0.1) & (ref < 0.9)).any()


def test_transmittance_stops_under_t_stop_with_the_same_decision():
    """t_stop: a ray may stop once under it; the decision T >= t_stop is the reference's, and
    above it the value too."""
    bundle = _bundle(3, mean=5.0)
    o, d, s = _rays(3)
    ref = transmittance_reference(o, d, s, bundle, step=STEP).numpy()
    fast = transmittance_voxel(o, d, s, bundle, step=STEP, t_stop=0.5)
    np.testing.assert_array_equal(fast >= 0.5, ref >= 0.5)
    np.testing.assert_allclose(fast[ref >= 0.5], ref[ref >= 0.5], rtol=1e-5, atol=1e-6)


def test_transmittance_of_rays_missing_the_box_or_starting_past_it_is_one():
    """A ray that never meets the box, or whose start lies past its exit, crosses no field."""
    bundle = _bundle(0, mean=60.0)  # opaque wherever occupied
    o = torch.tensor([[3.0, 0.0, 0.4], [0.0, 0.0, 0.4], [0.0, 0.0, 2.0]])
    d = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    s = torch.tensor([0.0, 5.0, 0.0])  # away from the box; start beyond the top; above the box looking up
    for fast in (transmittance_voxel(o, d, s, bundle, step=STEP), transmittance_reference(o, d, s, bundle, step=STEP).numpy()):
        np.testing.assert_array_equal(fast, [1.0, 1.0, 1.0])


def test_transmittance_of_an_empty_and_a_solid_field():
    """Transparent everywhere: 1; opaque everywhere and every cell occupied: 0 for a ray through
    the box; the same ray with every cell known empty: 1 (the occupancy grid's zero density)."""
    o, d, s = torch.tensor([[0.0, 0.0, 0.1]]), torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1)
    for mean, want in ((-60.0, 1.0), (60.0, 0.0)):
        bundle = _bundle(0, mean=mean)
        bundle.occupancy.mask.fill_(True)
        for got in (transmittance_voxel(o, d, s, bundle, step=STEP)[0], float(transmittance_reference(o, d, s, bundle, step=STEP)[0])):
            assert got == pytest.approx(want, abs=1e-6)
    bundle.occupancy.mask.fill_(False)
    assert transmittance_voxel(o, d, s, bundle, step=STEP)[0] == 1.0
    assert float(transmittance_reference(o, d, s, bundle, step=STEP)[0]) == 1.0


def test_transmittance_converges_with_the_step():
    """The midpoint rule's step against a fine reference, on a field whose density is continuous
    (every occupancy cell occupied: a known-empty cell is a step in density, which the rule
    places to within a step only): the step is a knob with a converged reference."""
    bundle = _bundle(4, mean=5.0)
    bundle.occupancy.mask.fill_(True)
    o, d, s = _rays(4)
    fine = transmittance_reference(o, d, s, bundle, step=0.0025).numpy()
    err = [np.abs(transmittance_voxel(o, d, s, bundle, step=step) - fine).max() for step in (0.04, 0.02, 0.01, 0.005)]
    assert err[1] < 0.03 and err[3] < 2e-3  # measured 0.048, 0.014, 0.0033, 0.00047: second order
    assert all(b < a / 2 for a, b in zip(err, err[1:]))


def test_transmittance_of_a_nan_ray_is_one_in_both_paths():
    """A NaN origin or direction (a degenerate face's centroid or normal) crosses no field: 1 in
    the compiled pass and the reference alike, without the pass looping forever (its steps are
    counted once from the ray's finite span) or the reference failing on a negative count."""
    bundle = _bundle(0, mean=60.0)
    nan = float("nan")
    o = torch.tensor([[nan, 0.0, 0.1], [0.0, 0.0, 0.1], [0.0, 0.0, 0.1]])
    d = torch.tensor([[0.0, 0.0, 1.0], [nan, 0.0, 1.0], [0.0, 0.0, 1.0]])
    s = torch.zeros(3)
    fast = transmittance_voxel(o, d, s, bundle, step=STEP)
    ref = transmittance_reference(o, d, s, bundle, step=STEP).numpy()
    np.testing.assert_array_equal(fast[:2], [1.0, 1.0])
    np.testing.assert_array_equal(ref[:2], [1.0, 1.0])
    assert fast[2] < 0.5 and ref[2] < 0.5  # the finite ray beside them is still blocked
