"""Training losses of the field (ClimateNeRF supp. Eq. 4-11), as pure functions.

Per-sample inputs are packed (`render.RaySamples`); per-ray inputs are (R,) or (R, C).
Distances handed to the regularisers (distortion, sky) are in the field's normalised units
(metres divided by the box's longest side), as the weights were tuned in instant-NGP's unit cube;
depth supervision compares metres with metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import ConfigError, check_positive
from .render import RaySamples, segment_exclusive_cumsum, segment_sum

# Opacity is clamped this far inside (0, 1) before the logs of the entropy: its value is exactly
# 0 at 0 and 1 (x log x -> 0), and the gradient stays finite there.
OPACITY_EPS = 1e-6


@dataclass(frozen=True)
class LossWeights:
    """lambda of each term (ClimateNeRF supp. Sec. 1); 0 switches a term off (it is not computed)."""

    color: float = 1.0
    """Colour MSE (Eq. 4)."""
    semantic: float = 4e-2
    """lambda_S, semantic cross-entropy with density detached (Eq. 5)."""
    normal: float = 7e-4
    """lambda_n, predicted normals against -grad sigma / |grad sigma| (Eq. 6)."""
    distortion: float = 3e-4
    """lambda_dist, Mip-NeRF 360 distortion (Eq. 7)."""
    sky: float = 1e-1
    """lambda_sky, e^-D on sky pixels (Eq. 8)."""
    empty: float = 1e-1
    """lambda_empty, ln(1 - ln T) on rays the dataset says are empty (an RGBA image's transparent
    pixels, `PosedImages.empty`): their optical depth through the box and the shell, pushed to 0
    (`empty_loss`). Weighted as the sky term, its counterpart for captures with no labels."""
    opacity: float = 2e-4
    """lambda_O, opacity entropy (Eq. 9)."""
    depth: float = 0.0
    """Depth supervision (Eq. 10-11); used only where the dataset has depth."""
    sightline: float = 0.0
    """Line of sight (after Rematas et al., Urban Radiance Fields, 2022): 1 - the weight a ray
    with given depth puts within `sightline_eps_m` of it. The expected-depth loss alone is met by
    weight spread evenly around the surface; this one asks for the surface to be thin and there.
    Metric depth only (with `depth_align` it compares with the aligned depth)."""
    sightline_eps_m: float = 0.1
    """Half-width of the band around the given depth where weight costs nothing."""
    depth_align: bool = True
    """Align the given depth to the rendered one by least-squares scale and shift (Eq. 11), as
    for monocular depth; turn off for metric depth."""
    near_camera: float = 0.0
    """Weight rendered where few training frustums reach, near a camera (`near_camera_loss`,
    `support.py`): the near-camera sheets of a capture. Off by default (the fox A/B decides)."""
    near_camera_share: float = 0.25
    """A point is poorly constrained when fewer than this share of the training cameras have it
    in frame (`support.frustum_support`)."""
    near_camera_ratio: float = 0.6
    """... and near a camera when its nearest training camera is closer than this times the
    batch's median surface distance (the rays' median depth, where they turn opaque)."""
    near_camera_cells: int = 128
    """Cells along the box's longest side of the grid holding each point's frustum share and
    nearest-camera distance (`support.frustum_support`; its reference projects every point). Its
    cost is setup time: cells x cameras projections, on the fox 67x77x128 cells x 42 cameras, ~76 s
    of one loaded thread (a run's setup 123 s with the term, 47 s without, load 10-15)."""

    def __post_init__(self) -> None:
        for name in ("color", "semantic", "normal", "distortion", "sky", "empty", "opacity", "depth", "sightline",
                     "near_camera"):
            check_positive(f"losses.{name}", getattr(self, name), allow_zero=True)
        check_positive("losses.sightline_eps_m", self.sightline_eps_m)
        check_positive("losses.near_camera_ratio", self.near_camera_ratio)
        if not 0.0 < self.near_camera_share <= 1.0:
            raise ConfigError(f"losses.near_camera_share: must be in (0, 1], got {self.near_camera_share}")
        cells = self.near_camera_cells
        if not (isinstance(cells, (int, float)) and float(cells).is_integer() and cells >= 1):
            raise ConfigError(f"losses.near_camera_cells: must be an integer >= 1, got {self.near_camera_cells!r}")


def color_mse(rgb: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. 4: mean squared error over rays and channels. rgb, target: (R, 3) linear."""
    return torch.mean((rgb - target) ** 2)


def render_semantics(weights: torch.Tensor, logits: torch.Tensor, samples: RaySamples, sky_class: int) -> torch.Tensor:
    """Class probabilities per ray (R, C), with density detached (Eq. 5).

    sum_i w_i softmax(s_i), with the weights detached so that labels never move geometry, plus
    the ray's leftover transmittance given to the sky class (what lies beyond the field is sky).
    """
    w = weights.detach()
    prob = segment_sum(w[:, None] * torch.softmax(logits, -1), samples.ray, samples.n_rays)
    rest = (1.0 - segment_sum(w, samples.ray, samples.n_rays)).clamp_min(0.0)
    sky = torch.zeros_like(prob)
    sky[:, sky_class] = rest
    return prob + sky


def semantic_ce(prob: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Eq. 5: mean -log p(label) over rays with a label. prob: (R, C); labels: (R,) int, -1 = none."""
    valid = labels >= 0
    if not valid.any():
        return prob.sum() * 0.0
    p = prob[valid].gather(1, labels[valid, None].long())[:, 0]
    return -torch.log(p.clamp_min(1e-8)).mean()


def normal_loss(
    weights: torch.Tensor, predicted: torch.Tensor, density_normals: torch.Tensor, samples: RaySamples
) -> torch.Tensor:
    """Eq. 6: sum_i w_i |n_hat_i - n_i|^2 per ray, mean over rays; weights and targets detached.

    predicted: (M, 3) unit normals of the appearance head; density_normals: (M, 3), -grad sigma.
    """
    err = ((predicted - density_normals.detach()) ** 2).sum(-1)
    per_ray = segment_sum(weights.detach() * err, samples.ray, samples.n_rays)
    return per_ray.mean() if samples.n_rays else err.sum() * 0.0


def distortion_loss(weights: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor, samples: RaySamples) -> torch.Tensor:
    """Eq. 7, Mip-NeRF 360's distortion in O(N) (their Eq. 15), mean over rays.

    L = sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 (t1_i - t0_i), with m the interval midpoints.
    Samples sorted by t: the double sum is 2 sum_i w_i (m_i W_<i - (w m)_<i) with exclusive prefix
    sums W_<i, (w m)_<i. t0, t1: (M,) in normalised units.
    """
    m = 0.5 * (t0 + t1)
    w_before = segment_exclusive_cumsum(weights, samples.ray, samples.n_rays)
    wm_before = segment_exclusive_cumsum(weights * m, samples.ray, samples.n_rays)
    inter = 2.0 * weights * (m * w_before - wm_before)
    intra = weights**2 * (t1 - t0) / 3.0
    per_ray = segment_sum(inter + intra, samples.ray, samples.n_rays)
    return per_ray.mean() if samples.n_rays else weights.sum() * 0.0


def distortion_loss_reference(weights: torch.Tensor, t0: torch.Tensor, t1: torch.Tensor, samples: RaySamples) -> torch.Tensor:
    """The O(N^2) double sum of `distortion_loss`, per ray."""
    m = 0.5 * (t0 + t1)
    total = []
    for r in range(samples.n_rays):
        sel = samples.ray == r
        w, mm, d = weights[sel], m[sel], (t1 - t0)[sel]
        pair = (w[:, None] * w[None, :] * (mm[:, None] - mm[None, :]).abs()).sum()
        total.append(pair + (w**2 * d).sum() / 3.0)
    return torch.stack(total).mean()


def sky_loss(depth: torch.Tensor, is_sky: torch.Tensor) -> torch.Tensor:
    """Eq. 8: mean e^{-D} over sky rays. depth: (R,) normalised units; is_sky: (R,) bool."""
    if not is_sky.any():
        return depth.sum() * 0.0
    return torch.exp(-depth[is_sky]).mean()


def empty_loss(optical_depth: torch.Tensor) -> torch.Tensor:
    """Mean ln(1 + tau) over rays that must be empty, tau = -ln T = sum sigma_i delta_i (R,) their
    optical depth (`RayRender.optical_depth`): tau itself near T = 1 (where the fog that is seen
    lies), 0 at T = 1. Summed from the densities, not read back from the opacity: at T = 0 in
    float32 -ln(1 - O) is inf and, floored, has no gradient (dO/dtau = T), so a ray the untrained
    field makes opaque would never clear. The log bounds what an opaque ray costs: the untrained
    outer shell of a street holds tau ~ 1e4 along a sky ray, which as tau itself outweighed the
    colour term 1e5 times on every parameter they share. R = 0 gives 0."""
    if optical_depth.numel() == 0:
        return optical_depth.sum() * 0.0
    return torch.log1p(optical_depth).mean()


def opacity_entropy(opacity: torch.Tensor) -> torch.Tensor:
    """Eq. 9: mean binary entropy -(O log O + (1 - O) log(1 - O)) of ray opacity (R,).

    Zero at O = 0 and O = 1, ln 2 at 1/2; never NaN (the logs see O clamped into
    [OPACITY_EPS, 1 - OPACITY_EPS], the products the clamped value too).
    """
    o = opacity.clamp(OPACITY_EPS, 1.0 - OPACITY_EPS)
    h = -(o * torch.log(o) + (1.0 - o) * torch.log1p(-o))
    # At the clamp the entropy is ~1.5e-5, not 0: report the exact limit where O is 0 or 1.
    exact = (opacity <= 0) | (opacity >= 1)
    return torch.where(exact, torch.zeros_like(h), h).mean()


def align_scale_shift(source: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Least squares s, t minimising sum (s source + t - target)^2 (Eq. 11). (K,), (K,) -> scalars.

    Fewer than two distinct source values leave the scale undetermined: s = 1, t = mean offset.
    """
    n = source.numel()
    ms, mt = source.mean(), target.mean()
    var = ((source - ms) ** 2).sum()
    if n < 2 or var <= 1e-12 * max(float(ms.abs()), 1.0) ** 2:
        return torch.ones_like(ms), mt - ms
    s = ((source - ms) * (target - mt)).sum() / var
    return s, mt - s * ms


def depth_loss(depth: torch.Tensor, given: torch.Tensor, *, align: bool) -> torch.Tensor:
    """Eq. 10: mean |D - (s D_given + t)|^2 over rays with given depth (finite, > 0).

    depth: (R,) rendered ray distance; given: (R,) ray distance, NaN or <= 0 where unknown. With
    `align` the given depth is first mapped by the least-squares (s, t) of Eq. 11, computed
    without gradient (it is a property of the target, not something to learn through).
    """
    valid = torch.isfinite(given) & (given > 0)
    if not valid.any():
        return depth.sum() * 0.0
    d, g = depth[valid], given[valid]
    if align:
        s, t = align_scale_shift(g, d.detach())
        g = s * g + t
    return torch.mean((d - g) ** 2)


def sightline_loss(weights: torch.Tensor, samples: RaySamples, given: torch.Tensor, eps_m: float) -> torch.Tensor:
    """Mean over rays with given depth D of 1 - sum_i w_i |[t0_i, t1_i] n [D - eps, D + eps]| / delta_i:
    what of the ray is not stopped within eps of its depth (weight in front of or behind the band,
    and transmittance left past it). Zero when the ray is opaque within the band and its weighted
    samples lie inside it (a sample straddling the band's edge counts by the part inside).

    weights: (M,); given: (R,) ray distance, NaN, inf or <= 0 where unknown (sky is the sky loss's).
    """
    valid = torch.isfinite(given) & (given > 0)
    if not valid.any():
        return weights.sum() * 0.0
    d = given[samples.ray]
    inside = (torch.minimum(samples.t1, d + eps_m) - torch.maximum(samples.t0, d - eps_m)).clamp_min(0.0)
    frac = (inside / samples.delta.clamp_min(1e-12)).clamp(0.0, 1.0)
    frac = torch.where(valid[samples.ray], frac, torch.zeros_like(frac))
    stopped = segment_sum(weights * frac, samples.ray, samples.n_rays)
    return (1.0 - stopped[valid]).mean()


def near_camera_region(share: torch.Tensor, nearest_m: torch.Tensor, surface_m: float, *, min_share: float,
                       ratio: float) -> torch.Tensor:
    """(M,) bool: samples in fewer than `min_share` of the training frustums (share (M,)) whose
    nearest training camera (nearest_m (M,), metres) is closer than `ratio` times `surface_m`,
    the scene's surface distance: where a near-camera sheet can stand that few views could have
    constrained (`support.py`)."""
    return (share < min_share) & (nearest_m < ratio * surface_m)


def surface_distance(median_depth: torch.Tensor) -> float | None:
    """The batch's median of the rays' median depths (R,) (where each turns opaque; inf where it
    never does, left out): the scene's surface distance `near_camera_region` measures nearness
    by; None while no ray is opaque (an untrained field)."""
    finite = median_depth[torch.isfinite(median_depth)]
    return float(finite.median()) if finite.numel() else None


def near_camera_loss(weights: torch.Tensor, samples: RaySamples, region: torch.Tensor) -> torch.Tensor:
    """Mean over rays of sum_i w_i [sample i in region]: the share of each pixel the field puts in
    the near-camera region (`near_camera_region`). weights: (M,); region: (M,) bool. Zero with no
    weight there. Its gradient lowers those samples' density, and through their transmittance it
    also pulls up the density of every sample before them on the ray (dL/dsigma_j = -delta_j
    sum_{i > j in region} w_i): a sample in front that is outside the region (in more frustums,
    or farther from every camera) is pushed to occlude the region. Only the colour loss holds
    that back; the A/B on the fox is what shows whether it builds a new occluder."""
    per_ray = segment_sum(torch.where(region, weights, torch.zeros_like(weights)), samples.ray, samples.n_rays)
    return per_ray.mean() if samples.n_rays else weights.sum() * 0.0
