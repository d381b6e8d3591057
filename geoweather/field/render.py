"""Volume rendering of a field along rays, on packed samples.

Samples of all rays live in flat arrays sorted by ray and then by distance (`RaySamples`), so
that only occupied space is evaluated and no ray pays for another's length. Per-ray prefix sums
(transmittance, distortion) are global cumulative sums minus each ray's start, done in float64:
a float32 running sum over thousands of rays would lose the digits one ray needs.

Quadrature (Max 1995; NeRF Eq. 3): with delta_i = t1_i - t0_i and alpha_i = 1 - exp(-sigma_i delta_i),
    T_i = exp(-sum_{j<i} sigma_j delta_j),  w_i = T_i alpha_i,
    C = sum w_i c_i + (1 - sum w_i) c_background,  D = sum w_i tmid_i + (1 - sum w_i) t_far.
`composite_reference` is the same per ray with explicit products; tests compare the two.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from ..config import ConfigError

# A ray parallel to a slab of the box never crosses it; 1/0 is handled as +-inf by this floor.
_DIR_EPS = 1e-12


@dataclass(frozen=True)
class RaySamples:
    """M samples of R rays, sorted by (ray, t)."""

    ray: torch.Tensor  # (M,) int64, the ray each sample belongs to
    t0: torch.Tensor  # (M,) float32, start of the sample's interval along the (unit) ray, metres
    t1: torch.Tensor  # (M,) float32, end of the interval
    n_rays: int

    @property
    def mid(self) -> torch.Tensor:
        return 0.5 * (self.t0 + self.t1)

    @property
    def delta(self) -> torch.Tensor:
        return self.t1 - self.t0

    def __len__(self) -> int:
        return self.ray.shape[0]

    def points(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """World positions of the interval midpoints (M, 3); origins, dirs: (R, 3)."""
        return origins[self.ray] + dirs[self.ray] * self.mid[:, None]

    def take(self, keep: torch.Tensor) -> "RaySamples":
        """The subset `keep` (M,) bool; order is preserved so the result stays sorted."""
        return RaySamples(self.ray[keep], self.t0[keep], self.t1[keep], self.n_rays)

    def head(self, n_rays: int) -> "RaySamples":
        """The samples of the first `n_rays` rays (a prefix: samples are sorted by ray)."""
        m = int(torch.searchsorted(self.ray, torch.tensor(n_rays, dtype=self.ray.dtype, device=self.ray.device)))
        return RaySamples(self.ray[:m], self.t0[:m], self.t1[:m], int(n_rays))


def rays_within_budget(samples: RaySamples, budget: int) -> int:
    """How many leading rays keep the sample count within `budget`: the largest K with
    sum_{r < K} n_r <= budget, at least 1 (a single ray longer than the budget is kept whole), and
    every ray when they fit. instant-NGP's constant-samples batches: while the occupancy grid is
    still full a batch trains on fewer rays instead of paying for all of their samples. The rays of
    a batch are drawn in random order, so the kept ones are still a uniform draw."""
    return leading_rays_within(torch.bincount(samples.ray, minlength=samples.n_rays), budget)


def leading_rays_within(counts: torch.Tensor, budget: int) -> int:
    """`rays_within_budget` from the per-ray sample counts (R,)."""
    if budget < 1:
        raise ValueError(f"sample budget must be >= 1, got {budget}")
    if int(counts.sum()) <= budget:
        return len(counts)
    k = int(torch.searchsorted(torch.cumsum(counts, 0), torch.tensor(budget, dtype=counts.dtype), right=True))
    return max(k, 1)


def rays_within_budget_reference(samples: RaySamples, budget: int) -> int:
    """`rays_within_budget` one ray at a time."""
    total, k = 0, 0
    for r in range(samples.n_rays):
        total += int((samples.ray == r).sum())
        if total > budget:
            break
        k += 1
    return max(k, 1) if samples.n_rays else 0


@dataclass(frozen=True)
class Composite:
    """Per-sample weights and per-ray totals of one volume render."""

    weights: torch.Tensor  # (M,) w_i
    transmittance: torch.Tensor  # (M,) T_i, before the sample
    opacity: torch.Tensor  # (R,) sum of w_i (accumulation)
    depth: torch.Tensor  # (R,) sum w_i tmid_i + (1 - opacity) t_far


def ray_box(origins: torch.Tensor, dirs: torch.Tensor, aabb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test. origins, dirs: (R, 3); aabb: (2, 3). -> t_near, t_far (R,); t_far <= t_near: miss.

    t_near is clamped at 0: a ray starting inside the box enters it at once.
    """
    inv = 1.0 / torch.where(dirs.abs() < _DIR_EPS, torch.full_like(dirs, _DIR_EPS), dirs)
    ta = (aabb[0] - origins) * inv
    tb = (aabb[1] - origins) * inv
    t_near = torch.minimum(ta, tb).amax(-1).clamp_min(0.0)
    t_far = torch.maximum(ta, tb).amin(-1)
    return t_near, t_far


def segment_starts(ray: torch.Tensor, n_rays: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-ray sample counts (R,) and index of each ray's first sample (R,) in sorted `ray`."""
    counts = torch.bincount(ray, minlength=n_rays)
    starts = torch.cumsum(counts, 0) - counts
    return counts, starts


def segment_exclusive_cumsum(values: torch.Tensor, ray: torch.Tensor, n_rays: int) -> torch.Tensor:
    """sum_{j < i, same ray} values_j for sorted `ray`. values: (M,) or (M, C) -> same shape."""
    v64 = values.double()
    incl = torch.cumsum(v64, 0)
    excl = incl - v64
    if len(ray) == 0:
        return values.clone()
    _, starts = segment_starts(ray, n_rays)
    # The running total before each ray's first sample, subtracted from all of its samples.
    base = excl[starts.clamp(max=len(ray) - 1)]
    return (excl - base[ray]).to(values.dtype)


def segment_sum(values: torch.Tensor, ray: torch.Tensor, n_rays: int) -> torch.Tensor:
    """Per-ray sums of values (M,) or (M, C) -> (R,) or (R, C)."""
    out = torch.zeros((n_rays,) + values.shape[1:], dtype=values.dtype, device=values.device)
    return out.index_add_(0, ray, values)


def composite(sigma: torch.Tensor, samples: RaySamples, t_far: torch.Tensor) -> Composite:
    """Weights of packed samples. sigma: (M,) per metre; t_far: (R,) where the background sits."""
    tau = sigma * samples.delta
    # T_i = exp(-optical depth before i); w_i = T_i (1 - exp(-tau_i)).
    transmittance = torch.exp(-segment_exclusive_cumsum(tau, samples.ray, samples.n_rays))
    weights = transmittance * (1.0 - torch.exp(-tau))
    opacity = segment_sum(weights, samples.ray, samples.n_rays)
    depth = segment_sum(weights * samples.mid, samples.ray, samples.n_rays) + (1.0 - opacity) * t_far
    return Composite(weights, transmittance, opacity, depth)


def accumulate(weights: torch.Tensor, values: torch.Tensor, samples: RaySamples) -> torch.Tensor:
    """sum_i w_i v_i per ray. weights: (M,); values: (M, C) -> (R, C)."""
    return segment_sum(weights[:, None] * values, samples.ray, samples.n_rays)


def composite_reference(sigma: torch.Tensor, samples: RaySamples, t_far: torch.Tensor) -> Composite:
    """The same as `composite`, one ray at a time with T_i = prod_{j<i} (1 - alpha_j), float64."""
    w = torch.zeros(len(samples), dtype=torch.float64)
    T = torch.zeros(len(samples), dtype=torch.float64)
    acc = torch.zeros(samples.n_rays, dtype=torch.float64)
    depth = t_far.double().clone()
    for r in range(samples.n_rays):
        idx = torch.nonzero(samples.ray == r)[:, 0]
        trans = 1.0
        for i in idx.tolist():
            alpha = 1.0 - torch.exp(-sigma[i].double() * samples.delta[i].double())
            T[i] = trans
            w[i] = trans * alpha
            trans = trans * (1.0 - alpha)
        acc[r] = w[idx].sum()
        depth[r] = (w[idx] * samples.mid[idx].double()).sum() + (1.0 - acc[r]) * t_far[r].double()
    return Composite(w.float(), T.float(), acc.float(), depth.float())


# --- sampling --------------------------------------------------------------------------------
@dataclass(frozen=True)
class MarchConfig:
    """Where along a ray the field is sampled (instant-NGP's cone-angle stepping)."""

    step_min_m: float | None = None
    """Smallest step, near the camera; None: the box's longest side / `step_cells` (`resolve_march`)."""
    cone_angle: float | None = None
    """Steps grow as t * cone_angle past step_min_m / cone_angle; None: 1 / focal length in
    pixels of the training cameras, one pixel's footprint (`resolve_march`)."""
    near_m: float | None = None
    """No sample closer than this to the camera; None: half the nearest training depth when the
    data has depth (free space right at a camera is seen by no other view, and a held-out camera
    there would see whatever the field put in it), else 0.05 m."""
    max_samples: int = 1024
    """Candidate steps per ray before empty-space skipping; the far end is cut beyond it."""
    step_cells: int = 2048
    """`step_min_m` left None is the box's longest side / this: the cells of a hash level of this
    resolution (`HashGridSpec.max_resolution` on the cubic box). A preset whose finest level is
    coarser sets it to that level (the cpu preset, `train.PRESETS`): a step finer
    than the finest cell samples no detail the field can hold, and costs samples that could be
    other rays."""

    def __post_init__(self) -> None:
        c = self.step_cells
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1:
            raise ConfigError(f"march.step_cells: an integer >= 1, got {c!r}")


def resolve_march(config: MarchConfig, aabb, focal_px: float | None = None, nearest_m: float | None = None) -> MarchConfig:
    """`config` with None fields filled: step_min_m = the box's longest side / step_cells, cone_angle
    = 1 / focal_px (1/256 when no focal length is known), near_m = nearest_m / 2 (0.05 m when
    not known)."""
    ext = np.asarray(aabb, dtype=np.float64).reshape(2, 3)
    if config.near_m is None:
        config = replace(config, near_m=0.5 * nearest_m if nearest_m else 0.05)
    if config.step_min_m is None:
        config = replace(config, step_min_m=float((ext[1] - ext[0]).max()) / int(config.step_cells))
    if config.cone_angle is None:
        config = replace(config, cone_angle=1.0 / focal_px if focal_px else 1.0 / 256)
    return config


def march(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    aabb: torch.Tensor,
    config: MarchConfig,
    *,
    occupancy=None,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    reference: bool = False,
    sample_budget: int | None = None,
) -> tuple[RaySamples, torch.Tensor]:
    """Samples of rays (R, 3) inside `aabb`, skipping cells `occupancy` (an OccupancyGrid) marks empty.

    sample_budget: only the leading rays whose samples fit (`rays_within_budget`) are returned:
    the samples' `n_rays` and t_far's length say how many. The numba path fills only those.

    Steps are dt = step_min until t = step_min / cone_angle, then dt = t * cone_angle (constant
    in log t), each ray starting where it enters the box; `jitter` shifts a ray's steps by a
    uniform fraction of the first one (stratified). -> samples, t_far (R,) the box exit.
    On CPU a numba kernel walks the steps (`_march_kernels`); `reference=True`, or another
    device, uses the plain torch version, which builds every candidate step of every ray.
    """
    config = resolve_march(config, aabb.cpu().numpy())  # fields left None get their defaults
    R = origins.shape[0]
    u = torch.rand(R, generator=generator, device=origins.device) if jitter else torch.zeros(R, device=origins.device)
    if origins.device.type == "cpu" and not reference and R:
        from ._march_kernels import march_numba

        return march_numba(origins, dirs, aabb, config, occupancy, u, sample_budget)
    samples, t_far = march_reference(origins, dirs, aabb, config, occupancy, u)
    if sample_budget is not None:
        k = rays_within_budget(samples, sample_budget)
        samples, t_far = samples.head(k), t_far[:k]
    return samples, t_far


def march_reference(origins, dirs, aabb, config: MarchConfig, occupancy, u: torch.Tensor) -> tuple[RaySamples, torch.Tensor]:
    """`march` in plain torch: all (R, max_samples) candidates, then the occupied ones.

    u: (R,) jitter in [0, 1) as a fraction of step_min.
    """
    R = origins.shape[0]
    dev = origins.device
    t_near, t_far = ray_box(origins, dirs, aabb)
    t_near = torch.maximum(t_near, torch.full_like(t_near, config.near_m))
    hit = t_far > t_near
    dt0, c = config.step_min_m, config.cone_angle
    t_switch = dt0 / c
    k = torch.arange(config.max_samples + 1, device=dev, dtype=torch.float32)[None, :]
    start = (t_near + u * dt0)[:, None]
    # Linear part: t = start + k dt0 while t < t_switch; then geometric with ratio (1 + c).
    n_lin = torch.clamp(torch.ceil((t_switch - start) / dt0), min=0)  # steps before the switch
    t_lin = start + k * dt0
    t_lin_end = start + n_lin * dt0
    t_geo = t_lin_end * torch.pow(1.0 + c, k - n_lin)
    edges = torch.where(k <= n_lin, t_lin, t_geo)  # (R, S + 1), increasing
    t0, t1 = edges[:, :-1], edges[:, 1:].clone()
    t1 = torch.minimum(t1, t_far[:, None])  # the last interval ends at the box exit
    valid = hit[:, None] & (t0 < t_far[:, None])
    ray = torch.arange(R, device=dev)[:, None].expand_as(t0)
    samples = RaySamples(ray[valid], t0[valid], t1[valid], R)
    if occupancy is not None and len(samples):
        samples = samples.take(occupancy.occupied(samples.points(origins, dirs)))
    return samples, torch.where(hit, t_far, t_near)


@torch.no_grad()
def transmittance_reference(origins: torch.Tensor, dirs: torch.Tensor, start: torch.Tensor, bundle, *, step: float,
                            chunk: int = 1 << 16) -> torch.Tensor:
    """(R,) transmittance exp(-sum sigma_i delta_i) of the field along rays (R, 3) (unit dirs) from
    `start` (R,) to their exit from the field's box, in equal steps of `step` (the last one cut at
    the exit), sigma the field's density at each step's midpoint and 0 in cells the occupancy grid
    knows empty (as `render_band` and the march read them); 1 for a ray that misses the box,
    starts past its exit or has a non-finite origin or direction. Any field; `_march_kernels.transmittance_voxel` is the voxel grid's fast
    path. What a flake falling along -dirs meets of the scene before reaching the points
    (`Snow.field_transmittance_min`)."""
    t_near, t_far = ray_box(origins, dirs, bundle.aabb)
    t_near = torch.maximum(t_near, start.to(t_near.dtype))
    tau = torch.zeros(len(origins), dtype=torch.float64, device=origins.device)
    span = torch.nan_to_num(t_far - t_near, nan=0.0, posinf=0.0, neginf=0.0)  # a non-finite ray crosses no field
    n_steps = torch.clamp(torch.ceil(span / step), min=0).to(torch.int64)
    ray = torch.repeat_interleave(torch.arange(len(origins), device=origins.device), n_steps)
    if len(ray) == 0:
        return torch.exp(-tau).float()
    first = torch.repeat_interleave(torch.cumsum(n_steps, 0) - n_steps, n_steps)
    k = (torch.arange(len(ray), device=origins.device) - first).to(torch.float32)
    for s in range(0, len(ray), chunk):
        r, kk = ray[s:s + chunk], k[s:s + chunk]
        t0 = t_near[r] + kk * np.float32(step)
        t1 = torch.minimum(t_near[r] + (kk + 1) * np.float32(step), t_far[r])
        tm = 0.5 * (t0 + t1)
        pts = origins[r] + dirs[r] * tm[:, None]
        sigma = torch.zeros(len(r), device=origins.device)
        live = (torch.nonzero(bundle.occupancy.occupied(pts))[:, 0] if bundle.occupancy is not None
                else torch.arange(len(r), device=origins.device))
        if len(live):
            sigma[live] = bundle.field.density(pts[live])
        tau.index_add_(0, r, (sigma * (t1 - t0)).double())
    return torch.exp(-tau).float()


def has_fused_transmittance(bundle) -> bool:
    """Whether `transmittance` has a compiled pass for this field: a voxel grid on CPU with its
    `fast` on (another field runs the reference: every sample a network query)."""
    from .voxel import VoxelField

    f = bundle.field
    return isinstance(f, VoxelField) and bool(f.fast) and bundle.aabb.device.type == "cpu"


def transmittance(origins: torch.Tensor, dirs: torch.Tensor, start: torch.Tensor, bundle, *, step: float, t_stop: float = 0.0,
                  fused: bool = True) -> np.ndarray:
    """`transmittance_reference` as (R,) float32, through the compiled pass for a voxel-grid
    field on CPU with its `fast` on (`_march_kernels.transmittance_voxel`: a ray may stop once
    under t_stop, below which only `< t_stop` is exact); fused False, or another field: the
    reference."""
    if fused and has_fused_transmittance(bundle) and origins.device.type == "cpu":
        from ._march_kernels import transmittance_voxel

        return transmittance_voxel(origins, dirs, start, bundle, step=step, t_stop=t_stop)
    return transmittance_reference(origins, dirs, start, bundle, step=step).cpu().numpy()
