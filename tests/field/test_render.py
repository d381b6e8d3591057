"""Volume rendering on packed samples: against the per-ray reference and analytic slabs."""
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.field.model import OccupancyConfig, OccupancyGrid
from geoweather.field.render import (
    MarchConfig,
    RaySamples,
    composite,
    composite_reference,
    march,
    ray_box,
    rays_within_budget,
    rays_within_budget_reference,
    segment_exclusive_cumsum,
)

AABB = torch.tensor([[-1.0, -2.0, 0.0], [3.0, 2.0, 1.5]])


def _random_samples(n_rays=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    counts = torch.randint(0, 9, (n_rays,), generator=g)
    ray = torch.repeat_interleave(torch.arange(n_rays), counts)
    t0, t1 = [], []
    for c in counts.tolist():
        edges = torch.sort(torch.rand(c + 1, generator=g) * 5).values
        t0.append(edges[:-1])
        t1.append(edges[1:])
    s = RaySamples(ray, torch.cat(t0), torch.cat(t1), n_rays)
    sigma = torch.rand(len(s), generator=g) * 3
    return s, sigma, torch.full((n_rays,), 6.0)


def test_composite_matches_reference():
    s, sigma, t_far = _random_samples()
    fast, ref = composite(sigma, s, t_far), composite_reference(sigma, s, t_far)
    for name in ("weights", "transmittance", "opacity", "depth"):
        torch.testing.assert_close(getattr(fast, name), getattr(ref, name), rtol=1e-5, atol=1e-6)


def test_ray_without_samples_renders_background():
    s, sigma, t_far = _random_samples(n_rays=3)
    empty = RaySamples(s.ray[:0], s.t0[:0], s.t1[:0], 3)
    c = composite(sigma[:0], empty, t_far)
    torch.testing.assert_close(c.opacity, torch.zeros(3))
    torch.testing.assert_close(c.depth, t_far)


def test_prefix_sums_stay_exact_over_many_rays():
    # 20k rays of optical depth ~50 each: a float32 running sum would reach 1e6 and lose the
    # per-ray digits; the float64 cumsum keeps every ray's transmittance exact.
    n, k = 20000, 10
    ray = torch.arange(n).repeat_interleave(k)
    tau = torch.full((n * k,), 5.0)
    excl = segment_exclusive_cumsum(tau, ray, n)
    torch.testing.assert_close(excl.reshape(n, k)[-1], torch.arange(k, dtype=torch.float32) * 5.0)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(sigma=st.floats(0.0, 50.0), length=st.floats(0.01, 3.0), n=st.integers(1, 40))
def test_uniform_slab_opacity_is_beer_lambert(sigma, length, n):
    # A homogeneous slab of length L in any number of steps: opacity 1 - exp(-sigma L) exactly.
    edges = torch.linspace(1.0, 1.0 + length, n + 1, dtype=torch.float64).float()
    s = RaySamples(torch.zeros(n, dtype=torch.long), edges[:-1], edges[1:], 1)
    c = composite(torch.full((n,), sigma), s, torch.tensor([10.0]))
    assert math.isclose(float(c.opacity[0]), 1 - math.exp(-sigma * length), rel_tol=1e-4, abs_tol=1e-5)


def test_ray_box_slab_distances():
    o = torch.tensor([[-5.0, 0.0, 0.5], [1.0, 0.0, 0.5], [-5.0, 5.0, 0.5]])
    d = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    t_near, t_far = ray_box(o, d, AABB)
    torch.testing.assert_close(t_near[:2], torch.tensor([4.0, 0.0]))  # inside: enters at once
    torch.testing.assert_close(t_far[:2], torch.tensor([8.0, 1.0]))
    assert t_far[2] <= t_near[2]  # parallel to the y slab, outside it: a miss


@pytest.mark.parametrize("reference", [True, False], ids=["reference", "numba"])
def test_march_covers_the_box_contiguously_and_sorted(reference):
    g = torch.Generator().manual_seed(0)
    o = torch.tensor([[-4.0, 0.3, 0.7]]).repeat(64, 1)
    d = torch.nn.functional.normalize(torch.randn(64, 3, generator=g) * 0.2 + torch.tensor([1.0, 0, 0]), dim=-1)
    cfg = MarchConfig(step_min_m=0.01, cone_angle=1 / 64, max_samples=2048)
    s, t_far = march(o, d, AABB, cfg, jitter=True, generator=g, reference=reference)
    t_near, t_far_box = ray_box(o, d, AABB)
    for r in range(64):
        sel = s.ray == r
        if t_far_box[r] <= t_near[r]:
            assert not sel.any()
            continue
        t0, t1 = s.t0[sel], s.t1[sel]
        assert (t1 > t0).all() and torch.equal(t0[1:], t1[:-1])  # contiguous intervals
        assert t0[0] >= t_near[r] and t0[0] <= t_near[r] + cfg.step_min_m  # jitter < one step
        torch.testing.assert_close(t1[-1], t_far_box[r])  # reaches the exit
        # Step sizes are the larger of step_min and t * cone_angle (1e-3 for float32 rounding).
        expect = torch.clamp(t0 * cfg.cone_angle, min=cfg.step_min_m)
        assert torch.allclose((t1 - t0)[:-1], expect[:-1], rtol=2e-2, atol=1e-4)
    assert torch.all(s.ray[1:] >= s.ray[:-1])


def _half_occupied_grid():
    # Cells with x > 1 m occupied (x spans -1..3 m in 16 cells: the upper half).
    grid = OccupancyGrid(AABB.numpy(), OccupancyConfig(max_resolution=16))
    grid.mask[:] = False
    grid.mask[8:] = True
    return grid


@pytest.mark.parametrize("reference", [True, False], ids=["reference", "numba"])
def test_march_skips_unoccupied_space(reference):
    o = torch.tensor([[-4.0, 0.0, 0.5]])
    d = torch.tensor([[1.0, 0.0, 0.0]])
    cfg = MarchConfig(step_min_m=0.05, cone_angle=1 / 1000)
    s, _ = march(o, d, AABB, cfg, occupancy=_half_occupied_grid(), reference=reference)
    assert len(s) > 0 and (o[0, 0] + s.mid > 1.0).all()
    full, _ = march(o, d, AABB, cfg, reference=reference)
    assert len(s) == (full.mid + o[0, 0] > 1.0).sum().item()


def test_numba_march_matches_reference():
    g = torch.Generator().manual_seed(5)
    n = 300
    o = torch.rand(n, 3, generator=g) * torch.tensor([8.0, 8.0, 3.0]) - torch.tensor([3.0, 4.0, 0.5])
    d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    grid = OccupancyGrid(AABB.numpy(), OccupancyConfig(max_resolution=16))
    grid.mask[:] = torch.rand(grid.mask.shape, generator=g) < 0.4
    cfg = MarchConfig(step_min_m=0.01, cone_angle=1 / 100, max_samples=512)
    fast, tf_fast = march(o, d, AABB, cfg, occupancy=grid, jitter=True, generator=torch.Generator().manual_seed(1))
    ref, tf_ref = march(o, d, AABB, cfg, occupancy=grid, jitter=True, generator=torch.Generator().manual_seed(1),
                        reference=True)
    torch.testing.assert_close(tf_fast, tf_ref)
    assert len(ref) > 1000
    # Same steps; a midpoint within float32 rounding of a cell face may fall either side.
    assert abs(len(fast) - len(ref)) <= 0.001 * len(ref)
    if len(fast) == len(ref):
        assert torch.equal(fast.ray, ref.ray)
        torch.testing.assert_close(fast.t0, ref.t0, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(fast.t1, ref.t1, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("sigma", [0.3, 0.5, 2.0, 1e4])
def test_median_depth_is_where_transmittance_crosses_a_half(sigma):
    """Homogeneous slabs from t = 1 to 3 in two samples: T(t) = exp(-sigma (t - 1)) crosses 1/2 at
    1 + ln 2 / sigma (in the second sample for sigma = 0.5, where T < 1 before it), or never (a
    thin slab); a huge density puts it at the slab's front. A second ray, empty, has none."""
    from geoweather.field.model import FieldSamples
    from geoweather.field.pipeline import RayRender, median_depth

    edges = torch.tensor([1.0, 2.0, 3.0])
    s = RaySamples(torch.tensor([1, 1]), edges[:-1], edges[1:], 2)
    sig = torch.full((2,), sigma)
    c = composite(sig, s, torch.tensor([10.0, 10.0]))
    r = RayRender(None, c.depth, c.opacity, s, c, None, FieldSamples(sig, None, None, None))
    t = median_depth(r)
    assert float(t[0]) == math.inf
    if 1 - math.exp(-2 * sigma) < 0.5:
        assert float(t[1]) == math.inf
    else:
        assert float(t[1]) == pytest.approx(1.0 + math.log(2.0) / sigma, rel=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 60), st.integers(0, 10_000))
def test_sample_budget_keeps_the_longest_prefix_of_rays_that_fits(n_rays, budget, seed):
    s, _, _ = _random_samples(n_rays, seed)
    k = rays_within_budget(s, budget)
    assert k == rays_within_budget_reference(s, budget)
    head = s.head(k)
    assert head.n_rays == k and torch.equal(head.ray, s.ray[s.ray < k]) and torch.equal(head.t0, s.t0[s.ray < k])
    if k < n_rays:  # cut: the next ray would not fit, unless even the first alone does not
        assert len(head) <= budget or k == 1
        assert len(s.head(k + 1)) > budget


def test_sample_budget_hard_cases():
    s, _, _ = _random_samples(7, 3)
    assert rays_within_budget(s, len(s)) == 7  # exactly fits: every ray
    one = RaySamples(torch.zeros(50, dtype=torch.long), torch.arange(50.0), torch.arange(1.0, 51.0), 3)
    assert rays_within_budget(one, 10) == 1  # a first ray longer than the budget is kept whole
    empty = RaySamples(torch.zeros(0, dtype=torch.long), torch.zeros(0), torch.zeros(0), 0)
    assert rays_within_budget(empty, 5) == 0 and len(empty.head(0)) == 0
    with pytest.raises(ValueError, match="budget"):
        rays_within_budget(s, 0)


@pytest.mark.parametrize("budget", [1, 700, 5000, 10**9])
def test_numba_march_under_a_sample_budget_matches_the_reference(budget):
    # The numba path fills only the leading rays that fit; the reference marches all and cuts.
    g = torch.Generator().manual_seed(2)
    n = 200
    o = torch.rand(n, 3, generator=g) * torch.tensor([8.0, 8.0, 3.0]) - torch.tensor([3.0, 4.0, 0.5])
    d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    cfg = MarchConfig(step_min_m=0.02, cone_angle=1 / 100, max_samples=256)
    fast, tf_fast = march(o, d, AABB, cfg, sample_budget=budget)
    ref, tf_ref = march(o, d, AABB, cfg, sample_budget=budget, reference=True)
    whole, _ = march(o, d, AABB, cfg, reference=True)
    assert fast.n_rays == ref.n_rays == len(tf_fast) == rays_within_budget(whole, budget)
    assert len(fast) <= budget or fast.n_rays == 1
    assert torch.equal(fast.ray, ref.ray)
    torch.testing.assert_close(fast.t0, ref.t0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(tf_fast, tf_ref)


def test_step_cells_sets_the_smallest_step_from_the_box():
    from geoweather.config import ConfigError
    from geoweather.field.render import resolve_march

    # AABB's longest side is 4: the default ladder starts at 4 / 2048, step_cells=512 at 4 / 512.
    assert resolve_march(MarchConfig(), AABB.numpy()).step_min_m == pytest.approx(4 / 2048)
    assert resolve_march(MarchConfig(step_cells=512), AABB.numpy()).step_min_m == pytest.approx(4 / 512)
    assert resolve_march(MarchConfig(step_min_m=0.3, step_cells=512), AABB.numpy()).step_min_m == 0.3  # given wins
    with pytest.raises(ConfigError, match="march.step_cells"):
        MarchConfig(step_cells=0)


def test_a_coarser_step_ladder_marches_proportionally_fewer_samples():
    # Inside the step_min part of the ladder (no cone: 1e-6) a 4x coarser step is 4x fewer samples; the
    # cpu presets' rays on the fox are partly in the cone part, where the ratio is smaller (2.7x).
    o = torch.tensor([[-1.5, 0.1, 0.7]]).repeat(8, 1)
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.02, 0.01]]), dim=1).repeat(8, 1)
    fine, _ = march(o, d, AABB, MarchConfig(cone_angle=1e-6, near_m=0.0, max_samples=1 << 14))
    coarse, _ = march(o, d, AABB, MarchConfig(cone_angle=1e-6, near_m=0.0, max_samples=1 << 14, step_cells=512))
    assert len(fine) / len(coarse) == pytest.approx(4.0, rel=0.01)


@pytest.mark.parametrize("bad", [None, "x", 512.7, True, 0, -4])
def test_step_cells_that_is_no_positive_integer_is_a_config_error(bad):
    """A non-integer step_cells (None, text, 512.7, a bool) gave a traceback or was taken."""
    from geoweather.config import ConfigError

    with pytest.raises(ConfigError, match="march.step_cells: an integer >= 1"):
        MarchConfig(step_cells=bad)
