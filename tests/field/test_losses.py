"""Each loss on a case with a known value."""
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.config import ConfigError
from geoweather.field.losses import (
    LossWeights,
    align_scale_shift,
    color_mse,
    depth_loss,
    distortion_loss,
    distortion_loss_reference,
    normal_loss,
    opacity_entropy,
    render_semantics,
    semantic_ce,
    sightline_loss,
    sky_loss,
)
from geoweather.field.render import RaySamples, composite


def _one_ray(edges, weights=None):
    edges = torch.as_tensor(edges, dtype=torch.float32)
    n = len(edges) - 1
    s = RaySamples(torch.zeros(n, dtype=torch.long), edges[:-1], edges[1:], 1)
    return s


def test_default_weights_are_the_papers():
    w = LossWeights()
    assert (w.semantic, w.normal, w.distortion, w.sky, w.opacity) == (4e-2, 7e-4, 3e-4, 1e-1, 2e-4)
    with pytest.raises(ConfigError, match="losses.sky"):
        LossWeights(sky=-1.0)


def test_color_mse_value():
    assert float(color_mse(torch.zeros(2, 3), torch.full((2, 3), 0.5))) == pytest.approx(0.25)


def test_distortion_of_a_single_delta_is_zero():
    # All weight in one zero-width interval: no spread along the ray.
    s = _one_ray([1.0, 2.0, 2.0, 3.0])
    w = torch.tensor([0.0, 1.0, 0.0])
    assert float(distortion_loss(w, s.t0, s.t1, s)) == 0.0


def test_distortion_of_two_deltas():
    # Two zero-width spikes of weight 1/2 at distance a: sum_ij w_i w_j |m_i - m_j| = 2 * 1/4 * a.
    s = RaySamples(torch.zeros(2, dtype=torch.long), torch.tensor([1.0, 3.5]), torch.tensor([1.0, 3.5]), 1)
    w = torch.tensor([0.5, 0.5])
    assert float(distortion_loss(w, s.t0, s.t1, s)) == pytest.approx(0.5 * 2.5)


def test_distortion_of_one_uniform_interval_is_a_third_of_its_width():
    s = _one_ray([2.0, 2.6])
    assert float(distortion_loss(torch.ones(1), s.t0, s.t1, s)) == pytest.approx(0.6 / 3)


def test_distortion_matches_quadratic_reference():
    g = torch.Generator().manual_seed(0)
    counts = torch.tensor([5, 0, 9, 1])
    ray = torch.repeat_interleave(torch.arange(4), counts)
    t0, t1 = [], []
    for c in counts.tolist():
        e = torch.sort(torch.rand(c + 1, generator=g)).values
        t0.append(e[:-1])
        t1.append(e[1:])
    s = RaySamples(ray, torch.cat(t0), torch.cat(t1), 4)
    w = torch.rand(len(s), generator=g) / 5
    torch.testing.assert_close(distortion_loss(w, s.t0, s.t1, s), distortion_loss_reference(w, s.t0, s.t1, s))


def test_opacity_entropy_known_values_and_no_nan():
    o = torch.tensor([0.0, 1.0, 0.5], requires_grad=True)
    h = [float(opacity_entropy(o[i : i + 1]).detach()) for i in range(3)]
    assert h[0] == 0.0 and h[1] == 0.0
    assert h[2] == pytest.approx(math.log(2), rel=1e-6)
    opacity_entropy(o).backward()
    assert torch.isfinite(o.grad).all()


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.floats(0.0, 1.0))
def test_opacity_entropy_bounded_and_finite(o):
    x = torch.tensor([o], requires_grad=True)
    h = opacity_entropy(x)
    h.backward()
    assert 0.0 <= float(h.detach()) <= math.log(2) + 1e-6 and torch.isfinite(x.grad).all()


def test_sky_loss_value():
    depth = torch.tensor([0.0, 2.0, 5.0])
    is_sky = torch.tensor([False, True, True])
    assert float(sky_loss(depth, is_sky)) == pytest.approx((math.exp(-2) + math.exp(-5)) / 2)
    assert float(sky_loss(depth, torch.zeros(3, dtype=torch.bool))) == 0.0


def test_semantic_loss_does_not_move_density():
    s = _one_ray([1.0, 1.5, 2.0])
    sigma = torch.tensor([1.0, 2.0], requires_grad=True)
    logits = torch.tensor([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]], requires_grad=True)
    c = composite(sigma, s, torch.tensor([3.0]))
    prob = render_semantics(c.weights, logits, s, sky_class=0)
    torch.testing.assert_close(prob.sum(-1), torch.ones(1))  # leftover goes to sky
    loss = semantic_ce(prob, torch.tensor([1]))
    loss.backward()
    assert sigma.grad is None or (sigma.grad == 0).all()
    assert logits.grad.abs().sum() > 0
    # Value: -log(sum_i w_i softmax_i[1])
    w = c.weights.detach()
    p1 = (w * torch.softmax(logits.detach(), -1)[:, 1]).sum()
    assert float(loss.detach()) == pytest.approx(-math.log(float(p1)), rel=1e-6)


def test_semantic_ce_ignores_unlabelled_rays():
    prob = torch.tensor([[0.25, 0.75], [1.0, 0.0]])
    assert float(semantic_ce(prob, torch.tensor([1, -1]))) == pytest.approx(-math.log(0.75))


def test_normal_loss_is_weighted_squared_error_and_detaches_weights():
    s = _one_ray([0.0, 1.0, 2.0])
    w = torch.tensor([0.25, 0.5], requires_grad=True)
    pred = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], requires_grad=True)
    target = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    loss = normal_loss(w, pred, target, s)
    assert float(loss.detach()) == pytest.approx(0.5 * 2.0)  # |(1,-1,0)|^2 = 2, weighted by 0.5
    loss.backward()
    assert w.grad is None and pred.grad.abs().sum() > 0


def test_align_scale_shift_recovers_affine_map():
    src = torch.tensor([1.0, 2.0, 4.0, 7.0])
    s, t = align_scale_shift(src, 0.5 * src + 3.0)
    assert float(s) == pytest.approx(0.5) and float(t) == pytest.approx(3.0)
    s, t = align_scale_shift(torch.full((3,), 2.0), torch.tensor([1.0, 2.0, 3.0]))
    assert float(s) == 1.0 and float(t) == pytest.approx(0.0)


def test_depth_loss_aligned_is_zero_for_affine_depth_and_skips_unknown():
    d = torch.tensor([2.0, 3.0, 5.0, 1.0])
    given_ = torch.tensor([1.0, 1.5, 2.5, float("nan")])  # half the depth, last unknown
    assert float(depth_loss(d, given_, align=True)) == pytest.approx(0.0, abs=1e-10)
    assert float(depth_loss(d, given_, align=False)) == pytest.approx((1 + 1.5**2 + 2.5**2) / 3)


def test_sightline_is_what_the_band_around_the_depth_does_not_stop():
    s = _one_ray([0.0, 1.0, 1.8, 2.2, 3.0])
    w = torch.tensor([0.1, 0.2, 0.6, 0.1])
    # Depth 2.0, band [1.9, 2.1]: the third interval [1.8, 2.2] is half inside; the others outside.
    expected = 0.1 + 0.2 + 0.6 * 0.5 + 0.1
    assert float(sightline_loss(w, s, torch.tensor([2.0]), 0.1)) == pytest.approx(expected)
    # All weight inside a wide band: zero; half of it stopped nowhere: a half.
    assert float(sightline_loss(w, s, torch.tensor([1.5]), 5.0)) == pytest.approx(0.0, abs=1e-7)
    assert float(sightline_loss(0.5 * w, s, torch.tensor([1.5]), 5.0)) == pytest.approx(0.5)
    # A ray without depth (sky, unknown) is not counted.
    for unknown in (float("nan"), float("inf"), 0.0):
        assert float(sightline_loss(w, s, torch.tensor([unknown]), 0.1)) == 0.0


def test_sightline_gradient_moves_weight_into_the_band():
    s = _one_ray([0.0, 1.0, 2.0, 3.0])
    sigma = torch.tensor([0.5, 0.5, 0.5], requires_grad=True)
    c = composite(sigma, s, torch.tensor([10.0]))
    sightline_loss(c.weights, s, torch.tensor([2.5]), 0.5).backward()
    g = sigma.grad
    assert g[0] > 0 and g[1] > 0 and g[2] < 0  # less density in front, more in the band
