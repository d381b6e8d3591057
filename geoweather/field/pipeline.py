"""A trained field rendered along rays: march, query, composite (what training and scenes share).

`FieldBundle` holds the three trained parts (field, background, occupancy grid) and how to
march; `render_rays` turns rays into colour, depth and opacity, and `camera_rays` turns a
`Camera` into the torch rays it uses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..cameras import Camera
from .model import Background, FieldSamples, OccupancyGrid, RadianceField
from .outer import OuterField
from .voxel import VoxelField
from .render import Composite, MarchConfig, RaySamples, accumulate, composite, march, segment_sum


@dataclass
class FieldBundle:
    """A field with what it needs to be rendered. Holds state; rendering is `render_rays`."""

    field: RadianceField | VoxelField
    background: Background
    occupancy: OccupancyGrid
    march: MarchConfig
    outer: OuterField | None = None
    """The contracted shell beyond the box (`outer.py`); None: the background takes all of it."""

    @property
    def aabb(self) -> torch.Tensor:
        return self.field.aabb

    @property
    def has_shell(self) -> bool:
        """Whether the run has a live outer shell (trained with samples) beyond its box."""
        return self.outer is not None and self.outer.config.n_samples > 0

    @property
    def scale(self) -> float:
        """Longest side of the box, metres: the unit of the regularisers' distances."""
        return float((self.field.aabb[1] - self.field.aabb[0]).max())

    def to(self, device) -> "FieldBundle":
        self.field.to(device)
        self.background.to(device)
        self.occupancy.to(device)
        if self.outer is not None:
            self.outer.to(device)
        return self

    def beyond_with_depth(self, origins: torch.Tensor, dirs: torch.Tensor, t_far: torch.Tensor, *, jitter: bool = False,
                          generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What rays (R, 3) see past the box exit t_far (R,): their (R, 3) linear colour (the outer
        shell over the direction-only background, or the background alone) and the shell's
        optical depth (R,) in front of the background (None without a shell: nothing but the
        background is there)."""
        sky = self.background(dirs)
        if not self.has_shell:
            return sky, None
        from .outer import render_outer

        colour, _, tau = render_outer(self.outer, origins, dirs, self.field.view_code(dirs), t_far, sky, jitter=jitter,
                                      generator=generator)
        return colour, tau


@dataclass(frozen=True)
class RayRender:
    """One volume render of R rays (M samples)."""

    rgb: torch.Tensor  # (R, 3) linear, background composited
    depth: torch.Tensor  # (R,) metres; background at the box exit
    opacity: torch.Tensor  # (R,)
    samples: RaySamples
    comp: Composite
    points: torch.Tensor  # (M, 3) world sample positions
    values: FieldSamples | None  # the field at the samples (None when there are none)
    marched: int = 0
    """Samples the march gave (within the budget), before the early-termination cut."""
    shell_depth: torch.Tensor | None = None
    """(R,) the outer shell's optical depth past the box (None without a shell)."""

    @property
    def total_opacity(self) -> torch.Tensor:
        """(R,) 1 - the transmittance to the background through the box and the shell."""
        if self.shell_depth is None:
            return self.opacity
        return 1.0 - (1.0 - self.opacity) * torch.exp(-self.shell_depth)

    @property
    def optical_depth(self) -> torch.Tensor:
        """(R,) -ln of the transmittance to the background: sum sigma_i delta_i over the box's
        samples plus the shell's, summed from the densities (exact, with its gradient at any
        density). Under the early-termination pre-pass the box's sum stops where T fell below the
        cut (-ln 1e-4 = 9.2): a lower bound, with the same gradient at the samples it keeps."""
        n = self.opacity.shape[0]
        tau = (segment_sum(self.values.sigma * self.samples.delta, self.samples.ray, n) if self.values is not None
               else torch.zeros_like(self.opacity))
        return tau if self.shell_depth is None else tau + self.shell_depth

    @property
    def n_rays(self) -> int:
        """Rays rendered: the first n_rays of those given (fewer under a sample budget)."""
        return self.rgb.shape[0]


def render_rays(
    bundle: FieldBundle,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    *,
    image: torch.Tensor | None = None,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    early_stop: float = 1e-4,
    sample_budget: int | None = None,
) -> RayRender:
    """Render rays (R, 3) through the bundle's field; `image` (R,) int64 picks embeddings.

    `sample_budget`: at most this many marched samples in all; only the leading rays that fit are
    rendered (`rays_within_budget`), so the result may hold fewer rays than were given: its
    `n_rays` says how many (the first ones, in order). None: every ray.

    Two passes when `early_stop` > 0: densities alone (no gradient) find where each ray's
    transmittance has dropped below `early_stop`, and only the samples before that are queried in
    full (instant-NGP stops marching there; here the cut is exact up to that transmittance).
    """
    samples, t_far = march(
        origins, dirs, bundle.aabb, bundle.march, occupancy=bundle.occupancy, jitter=jitter, generator=generator,
        sample_budget=sample_budget,
    )
    k = samples.n_rays  # fewer than given under the sample budget: the leading ones
    if k < origins.shape[0]:
        origins, dirs, image = origins[:k], dirs[:k], None if image is None else image[:k]
    marched = len(samples)
    f = bundle.field
    thr = float(getattr(getattr(f, "config", None), "color_weight_threshold", -1.0)) if getattr(f, "exact_occupancy", False) else -1.0
    if thr >= 0 and len(samples):
        return _render_two_pass(bundle, origins, dirs, image, samples, t_far, thr, marched, jitter, generator)
    if early_stop > 0 and len(samples):
        with torch.no_grad():
            pts = samples.points(origins, dirs)
            sigma = bundle.field.density(pts)
            trans = composite(sigma, samples, t_far).transmittance
        samples = samples.take(trans > early_stop)
    R = origins.shape[0]
    if len(samples) == 0:
        zero = torch.zeros(R, device=origins.device)
        comp = Composite(zero[:0], zero[:0], zero, t_far)
        bg, shell = bundle.beyond_with_depth(origins, dirs, t_far, jitter=jitter, generator=generator)
        return RayRender(bg, t_far, zero, samples, comp, origins[:0], None, marched, shell)
    pts = samples.points(origins, dirs)
    values = f.query(pts, f.view_code(dirs)[samples.ray], f.embed(image, R, origins.device)[samples.ray])
    if bundle.field.training:
        bundle.occupancy.observe(pts.detach(), values.sigma.detach())
    comp = composite(values.sigma, samples, t_far)
    beyond, shell = bundle.beyond_with_depth(origins, dirs, t_far, jitter=jitter, generator=generator)
    rgb = accumulate(comp.weights, values.rgb, samples) + (1.0 - comp.opacity)[:, None] * beyond
    return RayRender(rgb, comp.depth, comp.opacity, samples, comp, pts, values, marched, shell)


def _render_two_pass(bundle, origins, dirs, image, samples, t_far, threshold, marched, jitter, generator) -> RayRender:
    """`render_rays` for an explicit field (`voxel.VoxelField`): density at every sample (cheap:
    one value a vertex), the composite, then colour, logits and normals only at the samples
    whose weight is above `threshold` (their colour moves a pixel by less than that). The density
    is the field's own (no early-termination pre-pass: the weights are exact) and the occupancy
    grid comes from the grid itself, so no observations are folded in."""
    f = bundle.field
    R = origins.shape[0]
    pts = samples.points(origins, dirs)
    sigma = f.density(pts)
    comp = composite(sigma, samples, t_far)
    keep = torch.nonzero(comp.weights.detach() > threshold)[:, 0]
    ray = samples.ray[keep]
    values = f.query_subset(pts, sigma, keep, f.view_code(dirs)[ray], f.embed(image, R, origins.device)[ray])
    beyond, shell = bundle.beyond_with_depth(origins, dirs, t_far, jitter=jitter, generator=generator)
    rgb = accumulate(comp.weights, values.rgb, samples) + (1.0 - comp.opacity)[:, None] * beyond
    return RayRender(rgb, comp.depth, comp.opacity, samples, comp, pts, values, marched, shell)


def first_opaque(r: RayRender, level: float = 0.5) -> torch.Tensor:
    """Index (K,) of each ray's first sample after which its transmittance is below `level`
    (rays that never get that opaque have none); in ray order, as the samples are."""
    if r.values is None:
        return torch.zeros(0, dtype=torch.long, device=r.opacity.device)
    return _first_below(r.comp.transmittance, r.values.sigma, r.samples, level)


def _first_below(transmittance, sigma, samples: RaySamples, level: float) -> torch.Tensor:
    below = torch.nonzero(transmittance * torch.exp(-sigma * samples.delta) < level)[:, 0]
    ray = samples.ray[below]
    first = torch.ones_like(ray, dtype=torch.bool)
    first[1:] = ray[1:] != ray[:-1]  # samples are sorted by ray
    return below[first]


def median_depth(r: RayRender) -> torch.Tensor:
    """(R,) distance along each ray where its transmittance crosses 1/2 (inf where it never does):
    where the field is opaque, unlike the expected depth, which blends a foreground edge with
    what lies behind it. Exact within the sample (density is constant over it)."""
    if r.values is None:
        return torch.full_like(r.opacity, float("inf"))
    return _median(r.comp.transmittance, r.values.sigma, r.samples, r.opacity.shape[0])


def _median(transmittance, sigma, samples: RaySamples, n_rays: int) -> torch.Tensor:
    out = torch.full((n_rays,), float("inf"), device=sigma.device)
    i = _first_below(transmittance, sigma, samples, 0.5)
    if len(i):
        T, sg = transmittance[i], sigma[i]
        # T exp(-sigma (t - t0)) = 1/2  ->  t = t0 + ln(2 T) / sigma
        t = samples.t0[i] + torch.log((2.0 * T).clamp_min(1.0)) / sg.clamp_min(1e-12)
        out[samples.ray[i]] = torch.minimum(t, samples.t1[i])
    return out


def camera_rays(camera: Camera, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rays through every pixel, row-major: origins (H*W, 3), unit dirs (H*W, 3), and the
    cosine to the optical axis (H*W,), which turns z-depth into ray distance (t = z / cos)."""
    o, d = camera.rays()
    d = d.reshape(-1, 3)
    cos = d @ camera.forward.astype(np.float32)
    origins = torch.from_numpy(np.broadcast_to(o, d.shape).copy())
    return origins.to(device), torch.from_numpy(d).to(device), torch.from_numpy(cos.astype(np.float32)).to(device)


@torch.no_grad()
def render_camera(bundle: FieldBundle, camera: Camera, *, chunk: int = 8192, image: int | None = None) -> dict[str, np.ndarray]:
    """A whole image: {'rgb': (H, W, 3) linear, 'depth': (H, W) expected ray distance, 'opacity':
    (H, W), 'median_depth': (H, W) ray distance where transmittance crosses 1/2, inf where never}."""
    dev = bundle.aabb.device
    o, d, _ = camera_rays(camera, dev)
    img = None if image is None else torch.full((len(d),), image, dtype=torch.long, device=dev)
    rgb, depth, acc, med = [], [], [], []
    for s in range(0, len(d), chunk):
        r = render_rays(bundle, o[s : s + chunk], d[s : s + chunk], image=None if img is None else img[s : s + chunk])
        rgb.append(r.rgb)
        depth.append(r.depth)
        acc.append(r.opacity)
        med.append(median_depth(r))
    H, W = camera.height, camera.width
    return {
        "rgb": torch.cat(rgb).reshape(H, W, 3).cpu().numpy(),
        "depth": torch.cat(depth).reshape(H, W).cpu().numpy(),
        "opacity": torch.cat(acc).reshape(H, W).cpu().numpy(),
        "median_depth": torch.cat(med).reshape(H, W).cpu().numpy(),
    }


@torch.no_grad()
def render_median_depth(bundle: FieldBundle, camera: Camera, *, chunk: int = 8192, fused: bool = True,
                        transmittance: bool = False):
    """(H, W) ray distance where each pixel's transmittance crosses 1/2, inf where it never does:
    `render_camera`'s 'median_depth' from the densities alone (no colour, no outer shell, no
    background: what a TSDF extraction needs), equal to it to float rounding.

    fused: for a voxel-grid field on CPU (its `fast` on: off, the torch reference everywhere), one numba pass a ray marches, reads the grid and stops at
    the crossing (`_march_kernels.median_depth_voxel`: no sample arrays, nothing queried behind the
    crossing); False, or another field or device: march, query every sample, composite (the
    reference it is tested against). The quiet 15-minute fox, view 0 at 120 x 214, one thread,
    load ~3: 0.21-0.34 s of CPU fused vs 1.1-1.4 s (153 samples a ray marched, 84 of them before
    the crossing; the reference's time went to the march's two passes, the grid read and the
    sample arrays in about equal parts), the depths within 3e-6 relative."""
    dev = bundle.aabb.device
    o, d, _ = camera_rays(camera, dev)
    if fused and dev.type == "cpu" and isinstance(bundle.field, VoxelField) and bundle.field.fast:
        from ._march_kernels import median_depth_voxel

        depth, trans = median_depth_voxel(o, d, bundle, transmittance=True)
        depth = depth.reshape(camera.height, camera.width)
        return (depth, trans.reshape(depth.shape)) if transmittance else depth
    out, exit_t = [], []
    for s in range(0, len(d), chunk):
        oc, dc = o[s : s + chunk], d[s : s + chunk]
        samples, t_far = march(oc, dc, bundle.aabb, bundle.march, occupancy=bundle.occupancy)
        if len(samples):
            sigma = bundle.field.density(samples.points(oc, dc))
            med = _median(composite(sigma, samples, t_far).transmittance, sigma, samples, len(dc))
            tau = segment_sum((sigma * samples.delta).double(), samples.ray, len(dc))
            te = torch.exp(-tau).float()
        else:
            med = torch.full((len(dc),), float("inf"), device=dev)
            te = torch.ones(len(dc), device=dev)
        out.append(med)
        exit_t.append(torch.where(torch.isfinite(med), torch.full_like(te, 0.5), te))
    depth = torch.cat(out).reshape(camera.height, camera.width).cpu().numpy()
    return (depth, torch.cat(exit_t).reshape(depth.shape).cpu().numpy()) if transmittance else depth


def render_band(
    bundle: FieldBundle,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    t_hit: torch.Tensor,
    *,
    half_width_m: float,
    n_samples: int,
    image: torch.Tensor | None = None,
    fallback_opacity: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Volume render only [t_hit - w, t_hit + w] of each ray: the narrow band around a surface hit.

    origins, dirs: (N, 3); t_hit: (N,) distance of the mesh hit (Embree). n_samples equal
    intervals cover the band (clipped at the origin). The band's weights are normalised: the
    surface's colour is what the band renders, whatever opacity the field left outside it. Only
    samples in occupied cells query the field, and only density and colour (`query_color`).
    A ray whose band opacity is below `fallback_opacity` has its hit off the field's surface (the
    mesh has a sheet where the field has none): it is volume-rendered whole (`render_rays`). Below
    that, a band the field left nearly empty (opacity < 1e-3) takes the colour at the hit point.
    -> rgb (N, 3) linear, band opacity (N,) before normalisation.
    """
    N = origins.shape[0]
    dev = origins.device
    k = torch.arange(n_samples + 1, device=dev, dtype=torch.float32)
    lo = (t_hit - half_width_m).clamp_min(0.0)
    hi = t_hit + half_width_m
    edges = lo[:, None] + (hi - lo)[:, None] * (k / n_samples)[None, :]  # (N, S + 1)
    ray = torch.arange(N, device=dev).repeat_interleave(n_samples)
    samples = RaySamples(ray, edges[:, :-1].reshape(-1), edges[:, 1:].reshape(-1), N)
    f = bundle.field
    view = f.view_code(dirs)
    emb = f.embed(image, N, dev)
    pts = samples.points(origins, dirs)
    # Samples in cells the occupancy grid knows empty have zero density: not queried, as in
    # render_rays' march (their colour has zero weight).
    live = torch.nonzero(bundle.occupancy.occupied(pts))[:, 0]
    sigma = torch.zeros(len(pts), device=dev)
    color = torch.zeros(len(pts), 3, device=dev)
    if len(live):
        sigma[live], color[live] = f.query_color(pts[live], view[ray[live]], emb[ray[live]])
    comp = composite(sigma, samples, hi)
    rgb = accumulate(comp.weights, color, samples)
    acc = comp.opacity
    rgb = rgb / acc.clamp_min(1e-3)[:, None]
    whole = acc < fallback_opacity
    redo = torch.nonzero(whole)[:, 0]
    if len(redo):
        rgb[redo] = render_rays(bundle, origins[redo], dirs[redo], image=None if image is None else image[redo]).rgb
    empty = torch.nonzero((acc < 1e-3) & ~whole)[:, 0]  # only these need the colour at the hit point
    if len(empty):
        rgb[empty] = f.query_color(origins[empty] + dirs[empty] * t_hit[empty, None], view[empty], emb[empty])[1]
    return rgb, acc
