"""The outer shell: Mip-NeRF 360's contraction (identity inside, bounded outside, continuous), and a
background that learns the colour of rays that miss everything."""
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.field.outer import OuterConfig, OuterField, contract

finite = st.floats(-1e30, 1e30, allow_nan=False)
point = st.tuples(finite, finite, finite)


@given(st.tuples(*[st.floats(-1.0, 1.0, width=32)] * 3))
def test_contraction_is_the_identity_inside_the_unit_ball(p):
    x = torch.tensor([p], dtype=torch.float32)
    assert torch.equal(contract(x), x)


@given(point)
def test_contraction_is_bounded_outside(p):
    c = contract(torch.tensor([p], dtype=torch.float32))
    assert torch.isfinite(c).all() and float(c.abs().max()) <= 2.0
    if max(abs(v) for v in p) > 1.0:  # outside: the contracted point stays outside the unit ball
        assert float(c.abs().max()) >= 1.0


@given(point, st.floats(1e-9, 1e-3))
@settings(max_examples=200)
def test_contraction_is_continuous(p, eps):
    """A step d moves the contracted point by at most 2 |d| (L-infinity): no jump anywhere, the
    unit ball's surface included (its Jacobian is at most 1 inside and out, the norm's kinks add
    at most another)."""
    x = torch.tensor([p], dtype=torch.float64)
    d = torch.tensor([[1.0, -0.5, 0.25]], dtype=torch.float64) * eps * max(float(x.abs().max()), 1.0)
    jump = float((contract(x + d) - contract(x)).abs().max())
    assert jump <= 2.0 * float(d.abs().max()) * (1 + 1e-9) + 1e-15


def test_contraction_is_continuous_across_the_unit_ball():
    for u in (torch.tensor([[1.0, 0.3, -0.7]]), torch.tensor([[0.2, -1.0, 0.9]]), torch.tensor([[1.0, 1.0, 1.0]])):
        u = u.double()
        inside, outside = contract(u * (1 - 1e-9)), contract(u * (1 + 1e-9))
        assert float((inside - outside).abs().max()) < 1e-8


def test_contraction_is_exact_at_and_beyond_the_ball():
    x = torch.tensor([[1.0, 0.5, -0.25], [2.0, 0.0, 0.0], [0.0, -4.0, 2.0], [1e30, 0.0, 0.0]], dtype=torch.float64)
    want = torch.tensor([[1.0, 0.5, -0.25], [1.5, 0.0, 0.0], [0.0, -1.75, 0.875], [2.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(contract(x), want)


def test_outer_samples_are_even_in_disparity_from_the_box_exit():
    outer = OuterField(OuterConfig(n_samples=4, far_factor=10.0), np.array([[-1.0, -1, -1], [1, 1, 1]]))
    edges, mid = outer.sample_t(torch.tensor([1.0, 2.0]))
    far = 10.0 * 2.0
    torch.testing.assert_close(edges[:, 0], torch.tensor([1.0, 2.0]))
    torch.testing.assert_close(edges[:, -1], torch.tensor([far, far]))
    disparity = 1.0 / edges
    steps = disparity[:, 1:] - disparity[:, :-1]
    torch.testing.assert_close(steps, steps[:, :1].expand_as(steps))
    assert ((mid > edges[:, :-1]) & (mid < edges[:, 1:])).all()


@pytest.mark.parametrize("n_outer", [0, 8])
def test_background_learns_a_constant_colour_where_rays_miss_everything(n_outer):
    """Rays leaving a box that holds nothing, pointing away from it, target one colour: the
    background (with or without the outer shell in front of it) learns it, in every direction."""
    from dataclasses import replace

    from geoweather.field.pipeline import render_rays
    from geoweather.field.train import PRESETS, build_bundle

    cfg = PRESETS["tiny"]
    cfg = replace(cfg, outer=replace(cfg.outer, n_samples=n_outer))
    aabb = np.array([[-1.0, -1, -1], [1, 1, 1]])
    bundle = build_bundle(cfg, aabb, n_images=1)
    mods = [bundle.field, bundle.background] + ([bundle.outer] if bundle.outer is not None else [])
    opt = torch.optim.Adam([p for m in mods for p in m.parameters()], lr=1e-2)
    g = torch.Generator().manual_seed(0)
    target = torch.tensor([0.2, 0.5, 0.8])

    def rays(n):
        d = torch.randn(n, 3, generator=g)
        d = d / d.norm(dim=-1, keepdim=True)
        return torch.full((n, 3), 0.0) + 1.5 * d, d  # starting outside the unit box, leaving it

    for _ in range(150):
        o, d = rays(256)
        r = render_rays(bundle, o, d, jitter=True, generator=g)
        loss = ((r.rgb - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    o, d = rays(1000)
    with torch.no_grad():
        got = render_rays(bundle, o, d).rgb
    assert float((got - target).abs().max()) < 0.03


class _SlabShell(OuterField):
    """An outer shell whose density is a slab: `sigma` per unit between distances a and b along
    +x from the origin (the only thing `outer_median_depth` reads of it)."""

    def __init__(self, a: float, b: float, sigma: float):
        super().__init__(OuterConfig(), np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
        self.a, self.b, self.s = a, b, sigma

    def forward(self, x, view):
        inside = (x[:, 0] >= self.a) & (x[:, 0] <= self.b)
        return torch.where(inside, torch.full_like(x[:, 0], self.s), torch.zeros_like(x[:, 0])), torch.zeros_like(x)


def _slab_depth(n_samples: int, trans: float, a=3.0, b=6.0, sigma=2.0) -> float:
    from geoweather.field.outer import outer_median_depth

    shell = _SlabShell(a, b, sigma)
    o = torch.zeros(1, 3)
    d = torch.tensor([[1.0, 0.0, 0.0]])
    return float(outer_median_depth(shell, o, d, torch.zeros(1, 9), torch.tensor([1.0]), torch.tensor([trans]),
                                    n_samples=n_samples)[0])


@pytest.mark.parametrize("trans", [1.0, 0.7])
def test_outer_median_depth_converges_to_the_slabs_crossing(trans):
    """A slab of density 2 from x = 3 to 6, seen through `trans`: the crossing is at
    3 + ln(2 trans) / 2; the error shrinks with the samples and is within the spacing of the
    intervals (disparity from 1 to the far end) at the coarsest."""
    exact = 3.0 + math.log(2.0 * trans) / 2.0
    errs = [abs(_slab_depth(n, trans) - exact) for n in (16, 64, 256, 1024)]
    assert errs[-1] < 0.02 and errs[0] > errs[1] > errs[2]
    # at 16 within one interval's length there: 16 intervals even in disparity from 1 to 1/2000
    # are t^2 (1 - 1/2000) / 16 long at t (0.56 at x = 3; the error measured 0.197)
    assert errs[0] < exact**2 * (1.0 - 1.0 / 2000.0) / 16


def test_outer_median_depth_of_an_empty_shell_and_a_dim_start():
    """A shell with no density leaves every ray at inf; a ray already at 1/2 when it enters the
    shell crosses at its start."""
    assert math.isinf(_slab_depth(64, 1.0, sigma=0.0))
    assert _slab_depth(64, 0.5) == pytest.approx(1.0)
