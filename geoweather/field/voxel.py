"""An explicit voxel-grid field, optimised directly (DVGO / Plenoxels style): the CPU-first model.

The hash grid (`model.RadianceField`) spends every sample on 8 hashed levels and an MLP: on the
2-core CPU it renders ~130 rays a second end to end, and an untrained density sits at the
occupancy threshold, so the grid cannot empty before hundreds of steps. Here the field is
explicit:
- density: one raw value per grid vertex, trilinearly interpolated, then
  sigma = softplus(raw + shift) / voxel_final (per metre; DVGO's post-activation), with `shift`
  such that raw = 0 is `alpha_init` over one voxel of the final grid: an untrained field is
  nearly transparent, and free space empties in tens of steps;
- colour: `n_features` per vertex, trilinear, then either a tiny MLP with the view direction and a
  per-image embedding (`color="mlp"`, DVGO's k0 + rgbnet) or spherical harmonics per vertex
  (`color="sh"`, Plenoxels: rgb = sigmoid(sum_k c_k Y_k(d)), no MLP); semantic logits and a
  predicted normal are linear heads on the same features;
- coarse to fine: the grid starts at `stages[0]` voxels and is trilinearly upsampled to each
  next stage at the schedule fractions `upsample_at` (what the coarse stage learnt is kept exactly:
  upsampling a trilinear function on a finer vertex grid that spans the same box);
- empty-space skipping from the grid itself (`occupancy_bound`): trilinear interpolation never
  exceeds the largest of its 8 corners and softplus is monotone, so the largest raw value over the
  vertices a cell touches bounds the density anywhere in it: pruning is exact, with no sampling;
- total variation on random vertices (`tv_add_grad`), and lazy Adam (`GridAdam`): a step's cost
  grows with the samples it takes, not with the grid.

On CPU the grids are read by numba kernels (`_voxel_kernels`): a parallel gather, a backward that
adds into a persistent gradient buffer and marks the vertices it touched, and Adam on the marked
rows only. `trilinear` (torch gathers, autograd) is the reference and the path on other devices;
`trilinear_reference` does the same through torch's `grid_sample` on the dense 5-D grid; tests
compare the three (values and gradients).
Points are world coordinates; the grid spans the field's box (`aabb`), vertices on its faces.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..config import ConfigError, check_positive
from ..conventions import FIELD_CLASSES
from .model import FieldSamples, _init_linears, _mlp, image_embedding
from .sh import SH_DIM, sh_encode


@dataclass(frozen=True)
class VoxelConfig:
    """The voxel-grid field (module docstring). Voxel counts are of the whole box's vertex grid."""

    stages: tuple[int, ...] = (64**3, 96**3, 128**3, 160**3)
    """Vertices of the grid at each stage of coarse-to-fine training (the box's aspect ratio kept,
    vertices near-cubic): a flat box gets finer voxels for the same count."""
    upsample_at: tuple[int, ...] = (60, 150, 300)
    """Steps at which the grid goes to the next stage (one fewer than `stages`; DVGO upsamples at
    fixed iterations too). Steps, not a share of the time budget: a loaded 8-minute fox run took
    8 steps to reach a third of its budget, and a share-of-time schedule put it on the final grid
    (310 samples a ray, 420 rays a step) before it had learnt anything on the coarse one."""
    n_features: int = 12
    """Features per vertex (`color="sh"`: 3 (sh_degree + 1)^2 are used as SH coefficients)."""
    color: str = "mlp"
    """'mlp': features + view SH + image embedding -> `hidden` -> rgb; 'sh': per-vertex SH."""
    sh_degree: int = 1
    """Bands of the per-vertex SH (`color="sh"`): 1 -> 4 coefficients a channel."""
    hidden: int = 64
    embedding_dim: int = 8
    """Per-image appearance embedding of the MLP colour head; 0 turns it off."""
    n_classes: int = FIELD_CLASSES
    alpha_init: float = 1e-3
    """Opacity of one final voxel at raw density 0 (the untrained field). On the fox (loaded, 60
    steps on the 65^3 grid) 1e-3 reached a training colour MSE of 0.014 (sRGB), 1e-5 0.046: a
    nearly empty start leaves the colours without gradient. It fills the box with haze (median
    raw +0.13 after 60 steps), which `prune_alpha` then skips."""
    grid_lr_scale: float = 50.0
    """The grids' learning rate over the run's (`TrainConfig.lr`): explicit values move by lr a
    step under Adam, and a density raw has to move by ~9 from `alpha_init` to opaque (DVGO: 0.1
    for grids over 20k steps). A CPU run has hundreds of steps: at 10 (0.1) the fox's field was
    still 80 % transparent after 3 minutes and the direction-only background took the images
    (training PSNR 13.2 dB, 23 steps, downscale 8, loaded); at 50 (0.5) 22.0 dB, opacity 0.67."""
    tv_density: float = 1e-4
    """Weight of the density's total variation (squared differences of raw values to the +x, +y,
    +z neighbours, mean over `tv_vertices` random vertices)."""
    tv_features: float = 1e-5
    tv_vertices: int = 1 << 15
    step_ratio: float = 0.5
    """March step over the current voxel size."""
    color_weight_threshold: float = 1e-5
    """Samples whose rendering weight is at most this get no colour query (DVGO's
    fast_color_thres): their colour would change the pixel by less than the weight. 0: every
    sample (the exact render)."""
    prune_alpha: float = 1e-2
    """A cell of the occupancy grid is empty when the density bound over it is below this opacity
    over one final voxel: the hash field's occupancy threshold (`OccupancyConfig.threshold`),
    10 x `alpha_init`, so what training did not raise is skipped."""
    prune_from_step: int = 150
    """No pruning before this step (the grid has not seen the images yet). At 32, 3 fox views
    (downscale 8, grid rate 10x) were pruned to the 5 % floor while the density was still rising
    and the field stayed at 4 % opacity (16.4 dB training PSNR); from 150 at the same rate, 16.5 dB
    (the density had not risen: the rate was the limit); from 150 at 50x, 85 % of the cells kept at
    step 151 and 18.0 dB in the same 2 minutes (loaded). Not measured apart at 50x."""
    prune_from_share: float = 0.2
    """... or, only on a run whose schedule is predicted to end before `prune_from_step`
    (`train.predicted_steps`: its steps, or its time budget at the rate it runs; a loaded
    15-minute fox made 137 steps and pruned never), from this share of the schedule on
    (`train.schedule_fraction`), and not before `prune_min_step`. A run that reaches
    `prune_from_step` keeps pruning from there: its first prune does not move. Measured at a fixed
    150 steps (fox, downscale 8, --model grid; steps and samples do not depend on load): pruning
    from step 30 (0.2) gave 20.21 dB held-out, 98.9 samples a ray at the end and 61 % of the cells
    occupied, against 19.80 dB, 155.3 and 97 % unpruned (from step 150). 1: by the step alone."""
    prune_min_step: int = 48
    """The share rule never prunes before this step: pruning at step 32 (3 fox views, grid rate
    10x) left the field at 4 % opacity (`prune_from_step`); 48 is the first occupancy update
    (`occupancy_every` 16) after it. At the current rate step 30 was measured harmless (above),
    so this floor is on the safe side; the steps between 32 and 48 were not measured apart."""
    prune_keep: float = 0.05
    """Pruning keeps at least this share of the visible cells, the densest (ties kept): a field
    that has not yet raised any density above `prune_alpha` is not emptied for good (an 8-minute
    fox run on the final grid pruned every cell at step 32 and learnt nothing after). 0: none."""
    occupancy_resolution: int = 160
    """Cells of the occupancy grid along the box's longest axis."""

    def __post_init__(self) -> None:
        st = tuple(int(s) for s in self.stages)
        if not st or any(s < 8 for s in st) or any(b < a for a, b in zip(st, st[1:])):
            raise ConfigError(f"voxel.stages: non-decreasing vertex counts >= 8, got {self.stages}")
        up = tuple(self.upsample_at)
        if len(up) != len(st) - 1 or any(int(u) != u or u < 0 for u in up) or any(b < a for a, b in zip(up, up[1:])):
            raise ConfigError(f"voxel.upsample_at: {len(st) - 1} non-decreasing step numbers >= 0, got {self.upsample_at}")
        if self.color not in ("mlp", "sh"):
            raise ConfigError(f"voxel.color: 'mlp' or 'sh', got {self.color!r}")
        if self.color == "sh" and 3 * (self.sh_degree + 1) ** 2 > self.n_features:
            raise ConfigError(f"voxel.n_features: 'sh' of degree {self.sh_degree} needs {3 * (self.sh_degree + 1) ** 2}")
        if not 0 <= self.sh_degree <= 4:
            raise ConfigError(f"voxel.sh_degree: 0..4, got {self.sh_degree}")
        for name in ("n_features", "hidden", "n_classes", "tv_vertices", "occupancy_resolution"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"voxel.{name}: must be >= 1, got {getattr(self, name)}")
        if self.embedding_dim < 0 or self.prune_from_step < 0 or self.prune_min_step < 0:
            raise ConfigError("voxel.embedding_dim, voxel.prune_from_step, voxel.prune_min_step: must be >= 0")
        if not 0 < self.prune_from_share <= 1:
            raise ConfigError(f"voxel.prune_from_share: must be in (0, 1], got {self.prune_from_share}")
        if not 0 <= self.prune_keep < 1:
            raise ConfigError(f"voxel.prune_keep: must be in [0, 1), got {self.prune_keep}")
        for name in ("alpha_init", "prune_alpha"):
            if not 0 < getattr(self, name) < 1:
                raise ConfigError(f"voxel.{name}: must be in (0, 1), got {getattr(self, name)}")
        check_positive("voxel.grid_lr_scale", self.grid_lr_scale)
        check_positive("voxel.step_ratio", self.step_ratio)
        for name in ("tv_density", "tv_features", "color_weight_threshold"):
            check_positive(f"voxel.{name}", getattr(self, name), allow_zero=True)


def grid_shape(aabb: np.ndarray, n_vertices: int) -> tuple[int, int, int]:
    """Vertices per axis (>= 2) of a near-cubic vertex grid over `aabb` (2, 3) with about
    `n_vertices` vertices in all (the box's aspect ratio kept)."""
    ext = np.asarray(aabb, np.float64).reshape(2, 3)
    ext = ext[1] - ext[0]
    h = (float(np.prod(ext)) / float(n_vertices)) ** (1.0 / 3.0)
    return tuple(int(max(2, round(e / h) + 1)) for e in ext)


def trilinear(points_unit: torch.Tensor, grid: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
    """Trilinear interpolation of a vertex grid at points (N, 3) in vertex units (0 .. n - 1 per
    axis; clamped to the grid): grid (V, C) row-major over `shape` -> (N, C). Differentiable in
    both (torch gathers)."""
    idx, w = corners(points_unit, shape)
    vals = grid[idx]  # (N, 8, C)
    return torch.einsum("nk,nkc->nc", w, vals)


class _Gather(torch.autograd.Function):
    """`trilinear` by the numba kernels: forward in parallel; backward into the field's gradient
    buffer and touched mask (the grid's .grad stays None; `GridAdam` reads the buffer)."""

    @staticmethod
    def forward(ctx, u, grid, shape, buf, touched):
        from ._voxel_kernels import trilerp_forward

        u = u.detach().contiguous()
        out = torch.empty(u.shape[0], grid.shape[1], dtype=torch.float32)
        trilerp_forward(u.numpy(), grid.detach().numpy(), *shape, out.numpy())
        ctx.save_for_backward(u)
        ctx.shape, ctx.buf, ctx.touched = shape, buf, touched
        return out

    @staticmethod
    def backward(ctx, g):
        from ._voxel_kernels import trilerp_backward

        (u,) = ctx.saved_tensors
        trilerp_backward(u.numpy(), g.contiguous().float().numpy(), *ctx.shape, ctx.buf.numpy(), ctx.touched.numpy())
        return None, None, None, None, None


def gather(u: torch.Tensor, grid: torch.Tensor, shape: tuple[int, int, int], buf: torch.Tensor | None = None,
           touched: torch.Tensor | None = None) -> torch.Tensor:
    """`trilinear` of grid (V, C) at u (N, 3), the numba way on CPU: with `buf` (V, C) and
    `touched` (V,) bool given and gradients on, the backward adds into them (no gradient to u);
    else a forward only (no gradient to either)."""
    if buf is not None and torch.is_grad_enabled() and grid.requires_grad:
        return _Gather.apply(u, grid, tuple(shape), buf, touched)
    from ._voxel_kernels import trilerp_forward

    u = u.detach().contiguous()
    out = torch.empty(u.shape[0], grid.shape[1], dtype=torch.float32)
    trilerp_forward(u.numpy(), grid.detach().numpy(), *shape, out.numpy())
    return out


_CORNER_BITS = torch.tensor([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)])


def corners(u: torch.Tensor, shape: tuple[int, int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat vertex ids (N, 8) int64 and trilinear weights (N, 8) (differentiable in u) of points
    u (N, 3) in vertex units, clamped into the grid."""
    n = torch.tensor(shape, device=u.device)
    u = torch.minimum(u.clamp_min(0.0), (n - 1).to(u.dtype))
    i0 = torch.minimum(torch.floor(u.detach()).long(), n - 2)
    f = u - i0.to(u.dtype)  # (N, 3) in [0, 1]
    bits = _CORNER_BITS.to(u.device)  # (8, 3)
    ijk = i0[:, None, :] + bits[None]  # (N, 8, 3)
    idx = (ijk[..., 0] * shape[1] + ijk[..., 1]) * shape[2] + ijk[..., 2]
    fb = torch.where(bits[None].bool(), f[:, None, :], 1.0 - f[:, None, :])  # (N, 8, 3)
    return idx, fb.prod(-1)


def trilinear_reference(points_unit: torch.Tensor, grid: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
    """`trilinear` through torch's `grid_sample` on the dense (1, C, nx, ny, nz) grid
    (align_corners: vertex i at normalised -1 + 2 i / (n - 1)); border clamping as `trilinear`."""
    C = grid.shape[1]
    vol = grid.t().reshape(1, C, *shape)
    n = torch.tensor(shape, dtype=points_unit.dtype, device=points_unit.device)
    g = (points_unit.clamp_min(0.0).minimum(n - 1) / (n - 1)) * 2.0 - 1.0
    # grid_sample's last coordinate indexes the first spatial axis after C from the end: (z, y, x) order.
    out = F.grid_sample(vol, g.flip(-1).reshape(1, -1, 1, 1, 3), mode="bilinear", padding_mode="border", align_corners=True)
    return out.reshape(C, -1).t()


def _upsample(grid: torch.Tensor, old: tuple[int, int, int], new: tuple[int, int, int]) -> torch.Tensor:
    """A vertex grid (V, C) over `old` resampled trilinearly at the vertices of `new` (same box)."""
    C = grid.shape[1]
    vol = grid.t().reshape(1, C, *old)
    out = F.interpolate(vol, size=new, mode="trilinear", align_corners=True)
    return out.reshape(C, -1).t().contiguous()


def _window_max(g: torch.Tensor, axis: int, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """max of g over index ranges [lo_o, hi_o] (O,) along `axis` -> the axis resized to O."""
    width = int((hi - lo).max()) + 1 if len(lo) else 1
    out = None
    for o in range(width):
        part = g.index_select(axis, torch.minimum(lo + o, hi))
        out = part if out is None else torch.maximum(out, part)
    return out


class VoxelField(nn.Module):
    """Density and colour on an explicit vertex grid over `aabb` (2, 3); `n_images` embeddings.

    The same queries as `model.RadianceField` (density, query, query_color, forward, view_code,
    embed, density_normals), so rendering, training, evaluation, extraction and field-shaded
    scenes take either."""

    exact_occupancy = True
    """The occupancy grid comes from `occupancy_bound`, not from sampled densities."""

    def __init__(self, config: VoxelConfig, aabb: np.ndarray, n_images: int, *, seed: int = 0):
        super().__init__()
        aabb = np.asarray(aabb, np.float64).reshape(2, 3)
        if not np.isfinite(aabb).all() or not (aabb[1] > aabb[0]).all():
            raise ConfigError(f"field.aabb: need min < max on every axis, got {aabb.tolist()}")
        self.config = config
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("aabb", torch.tensor(aabb, dtype=torch.float32))
        final = grid_shape(aabb, config.stages[-1])
        self.final_voxel_m = float(((aabb[1] - aabb[0]) / (np.asarray(final) - 1)).max())
        a = float(config.alpha_init)
        self.shift = math.log(a / (1.0 - a))  # softplus(shift) = -ln(1 - a)
        self.register_buffer("stage", torch.tensor(0))
        shape = grid_shape(aabb, config.stages[0])
        V = int(np.prod(shape))
        self.shape = shape
        self.density_grid = nn.Parameter(torch.zeros(V, 1))
        C = config.n_features
        self.feature_grid = nn.Parameter(0.1 * torch.randn(V, C, generator=g))
        self.sh_dim = (config.sh_degree + 1) ** 2
        if config.color == "mlp":
            self.color_net = _mlp(C + SH_DIM + config.embedding_dim, config.hidden, 3)
            self.embedding = nn.Embedding(max(n_images, 1), config.embedding_dim) if config.embedding_dim else None
        else:
            self.color_net, self.embedding = None, None
        self.semantic_net = nn.Linear(C, config.n_classes)
        self.normal_net = nn.Linear(C, 3)
        _init_linears(self, g)
        if self.embedding is not None:
            nn.init.zeros_(self.embedding.weight)
        self.fast = True
        """CPU: the numba kernels (False: the torch reference everywhere, gradients in .grad)."""
        self._grads: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self._alloc()

    def _alloc(self) -> None:
        """The gradient buffers (V, C) and touched masks (V,) of both grids (`_Gather`)."""
        self._grads = {n: (torch.zeros_like(getattr(self, n).data), torch.zeros(getattr(self, n).shape[0], dtype=torch.bool,
                                                                                    device=getattr(self, n).device))
                       for n in self.GRIDS}

    GRIDS = ("density_grid", "feature_grid")

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        self._alloc()  # .to(device): the buffers follow the grids
        return out

    def grad_buffers(self, name: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(gradient buffer (V, C), touched (V,) bool) of grid `name`, for `GridAdam`."""
        return self._grads[name]

    def _read(self, name: str, u: torch.Tensor) -> torch.Tensor:
        grid = getattr(self, name)
        if self.fast and u.device.type == "cpu":
            buf, touched = self._grads[name] if self.training else (None, None)
            return gather(u, grid, self.shape, buf, touched)
        return trilinear(u, grid, self.shape)

    # --- grid -----------------------------------------------------------------------------
    @property
    def voxel_m(self) -> float:
        """Largest vertex spacing of the current grid, metres."""
        ext = (self.aabb[1] - self.aabb[0]).cpu().numpy().astype(np.float64)
        return float((ext / (np.asarray(self.shape) - 1)).max())

    def grid_parameters(self) -> list[nn.Parameter]:
        """The grids (the optimiser's `GridAdam` part), in `GRIDS` order."""
        return [getattr(self, n) for n in self.GRIDS]

    def dense_parameters(self) -> list[nn.Parameter]:
        grid = {id(p) for p in self.grid_parameters()}
        return [p for p in self.parameters() if id(p) not in grid]

    def unit(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> vertex units (N, 3) of the current grid."""
        n = torch.tensor(self.shape, dtype=x.dtype, device=x.device)
        return (x - self.aabb[0]) / (self.aabb[1] - self.aabb[0]) * (n - 1)

    def stage_due(self, step: int) -> int:
        """The stage a run at `step` should be at (`upsample_at`)."""
        return sum(1 for u in self.config.upsample_at if step >= u)

    @torch.no_grad()
    def upsample_to(self, stage: int) -> bool:
        """Resample the grids to `stage` (never down); True when they changed (the optimiser of the
        grid parameters must then be rebuilt: they are new tensors)."""
        stage = min(int(stage), len(self.config.stages) - 1)
        if stage <= int(self.stage):
            return False
        new = grid_shape(self.aabb.cpu().numpy(), self.config.stages[stage])
        self.density_grid = nn.Parameter(_upsample(self.density_grid.data, self.shape, new))
        self.feature_grid = nn.Parameter(_upsample(self.feature_grid.data, self.shape, new))
        self.shape = new
        self.stage.fill_(stage)
        self._alloc()
        return True

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A checkpoint holds the grid at its stage: resize before the values are copied in.
        key = prefix + "stage"
        if key in state_dict:
            stage = int(state_dict[key])
            shape = grid_shape(self.aabb.cpu().numpy(), self.config.stages[stage])
            V, dev = int(np.prod(shape)), self.density_grid.device
            self.density_grid = nn.Parameter(torch.zeros(V, 1, device=dev))
            self.feature_grid = nn.Parameter(torch.zeros(V, self.config.n_features, device=dev))
            self.shape = shape
            self._alloc()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _raw(self, x: torch.Tensor) -> torch.Tensor:
        return self._read("density_grid", self.unit(x))[:, 0]

    def _activate(self, raw: torch.Tensor) -> torch.Tensor:
        return F.softplus(raw + self.shift) / self.final_voxel_m

    # --- queries (as RadianceField) ------------------------------------------------------
    def density(self, x: torch.Tensor) -> torch.Tensor:
        """Density per metre at world points (N, 3) -> (N,)."""
        return self._activate(self._raw(x))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self._read("feature_grid", self.unit(x))

    def embed(self, image: torch.Tensor | None, n: int, device) -> torch.Tensor:
        """Per-image embedding (n, E); `image` None means the mean over training images."""
        return image_embedding(self.embedding, image, n, device)

    def view_code(self, dirs: torch.Tensor) -> torch.Tensor:
        """Unit dirs (N, 3) -> the colour head's view code: SH of degree 3 (mlp) or `sh_degree` (sh)."""
        return sh_encode(dirs) if self.config.color == "mlp" else sh_encode(dirs, self.config.sh_degree)

    def _color(self, feats: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        if self.color_net is not None:
            return torch.sigmoid(self.color_net(torch.cat([feats, view, emb], -1)))
        k = self.sh_dim
        coef = feats[:, : 3 * k].reshape(-1, 3, k)
        return torch.sigmoid(torch.einsum("nck,nk->nc", coef, view))

    def _samples(self, sigma, feats, view, emb) -> FieldSamples:
        n = self.normal_net(feats)
        return FieldSamples(sigma, self._color(feats, view, emb), self.semantic_net(feats),
                            n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6))

    def forward(self, x: torch.Tensor, dirs: torch.Tensor, image: torch.Tensor | None = None) -> FieldSamples:
        return self.query(x, self.view_code(dirs), self.embed(image, x.shape[0], x.device))

    def query(self, x: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> FieldSamples:
        u = self.unit(x)  # once for both grids
        return self._samples(self._activate(self._read("density_grid", u)[:, 0]), self._read("feature_grid", u), view, emb)

    def query_color(self, x: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = self.unit(x)
        return self._activate(self._read("density_grid", u)[:, 0]), self._color(self._read("feature_grid", u), view, emb)

    def query_subset(self, x: torch.Tensor, sigma: torch.Tensor, keep: torch.Tensor, view: torch.Tensor,
                     emb: torch.Tensor) -> FieldSamples:
        """FieldSamples at all M points x (M, 3) with density `sigma` (M,) already computed, the
        rest only at the samples `keep` (K,) int64 (view (K, SH), emb (K, E) theirs): colour,
        logits and normals are zero elsewhere (`color_weight_threshold`)."""
        M = x.shape[0]
        sub = self._samples(sigma[keep], self.features(x[keep]), view, emb)

        def spread(v):
            return torch.zeros(M, v.shape[1], dtype=v.dtype, device=v.device).index_copy(0, keep, v)

        return FieldSamples(sigma, spread(sub.rgb), spread(sub.logits), spread(sub.normals))

    def density_normals(self, x: torch.Tensor) -> torch.Tensor:
        """-grad sigma / |grad sigma| (N, 3) at world points, the grid detached (a target only)."""
        with torch.enable_grad():
            xx = x.detach().requires_grad_(True)
            raw = trilinear(self.unit(xx), self.density_grid.detach(), self.shape)[:, 0]
            (grad,) = torch.autograd.grad(self._activate(raw).sum(), xx)
        n = -grad
        return (n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)).detach()

    # --- regularisation and pruning ------------------------------------------------------
    def tv_vertices(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """(K, 4) flat ids of `tv_vertices` random vertices and their +x, +y, +z neighbours."""
        dev = self.density_grid.device
        nx, ny, nz = self.shape
        K = int(self.config.tv_vertices)
        ijk = torch.stack([torch.randint(0, n - 1, (K,), generator=generator, device=dev) for n in (nx, ny, nz)], -1)
        base = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
        return torch.stack([base, base + ny * nz, base + nz, base + 1], -1)

    def tv_loss(self, idx: torch.Tensor) -> torch.Tensor:
        """Weighted total variation (`tv_density`, `tv_features`) at vertices idx (K, 4)
        (`tv_vertices`): 3 x the mean squared difference to the +x, +y, +z neighbours (an unbiased
        estimate of the whole grid's), differentiable (the reference of `tv_add_grad`)."""
        total = torch.zeros((), device=self.density_grid.device)
        for weight, name in ((self.config.tv_density, "density_grid"), (self.config.tv_features, "feature_grid")):
            if weight > 0:
                v = getattr(self, name)[idx]  # (K, 4, C)
                total = total + weight * ((v[:, 1:] - v[:, :1]) ** 2).mean() * 3.0
        return total

    def tv_add_grad(self, generator: torch.Generator | None = None) -> float:
        """`tv_loss` at fresh random vertices with its gradient applied at once (into the numba
        path's buffers on CPU, else into .grad): -> the loss, for the log."""
        idx = self.tv_vertices(generator)
        if not (self.fast and idx.device.type == "cpu"):
            loss = self.tv_loss(idx)
            if loss.requires_grad:
                loss.backward()
            return float(loss.detach())
        from ._voxel_kernels import tv_add_grad

        total = 0.0
        for weight, name in ((self.config.tv_density, "density_grid"), (self.config.tv_features, "feature_grid")):
            if weight > 0:
                buf, touched = self._grads[name]
                total += tv_add_grad(getattr(self, name).detach().numpy(), idx.numpy(), float(weight), buf.numpy(), touched.numpy())
        return total

    @torch.no_grad()
    def occupancy_bound(self, resolution: tuple[int, int, int]) -> torch.Tensor:
        """An upper bound (nx, ny, nz) of the density per metre in each cell of a grid of
        `resolution` cells over the box: softplus of the largest raw value over the vertices of
        every voxel the cell overlaps (exact as a bound: trilinear values never exceed their
        corners)."""
        raw = self.density_grid.detach()[:, 0].reshape(self.shape)
        # The largest corner of every voxel (n - 1 per axis).
        out = F.max_pool3d(raw[None, None], 2, stride=1)[0, 0]
        for axis in range(3):
            n_vox = self.shape[axis] - 1
            cells = int(resolution[axis])
            c = torch.arange(cells, dtype=torch.float64, device=raw.device)
            lo = torch.floor(c / cells * n_vox).long().clamp(0, n_vox - 1)
            hi = (torch.ceil((c + 1) / cells * n_vox).long() - 1).clamp(0, n_vox - 1)
            out = _window_max(out, axis, lo, torch.maximum(hi, lo))
        return self._activate(out)

    def prune_threshold(self) -> float:
        """Density per metre below which a cell is empty (`prune_alpha` over one final voxel)."""
        return -math.log1p(-self.config.prune_alpha) / self.final_voxel_m


class GridAdam:
    """Lazy Adam on a voxel field's grids: only the vertices a step touched are updated (their
    moments too); the step count t, and so the bias correction, is the optimiser's. Gradients come
    from the field's buffers (the numba path) and from .grad (the torch path), summed.
    `param_groups[0]["lr"]` is the grids' rate."""

    def __init__(self, f: "VoxelField", lr: float, betas: tuple[float, float] = (0.9, 0.99), eps: float = 1e-15):
        self.field = f
        self.betas, self.eps, self.t = betas, eps, 0
        self.param_groups = [{"params": f.grid_parameters(), "lr": lr}]
        self.moments = {n: (torch.zeros_like(p.data), torch.zeros_like(p.data)) for n, p in zip(f.GRIDS, f.grid_parameters())}

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.field.grid_parameters():
            p.grad = None  # the buffers are cleared by the step that used them

    @torch.no_grad()
    def step(self) -> int:
        """One update; -> vertices updated (both grids)."""
        self.t += 1
        b1, b2 = self.betas
        lr = float(self.param_groups[0]["lr"])
        bias1, bias2 = 1.0 - b1**self.t, 1.0 - b2**self.t
        n = 0
        for name, p in zip(self.field.GRIDS, self.field.grid_parameters()):
            buf, touched = self.field.grad_buffers(name)
            if p.grad is not None:  # the torch path's dense gradient
                buf += p.grad
                touched |= (p.grad != 0).any(-1)
                p.grad = None
            m1, m2 = self.moments[name]
            if p.device.type == "cpu":
                from ._voxel_kernels import adam_rows

                n += int(adam_rows(p.data.numpy(), buf.numpy(), m1.numpy(), m2.numpy(), touched.numpy(), lr, b1, b2, self.eps,
                                   bias1, bias2))
            else:
                n += adam_rows_reference(p.data, buf, m1, m2, touched, lr, b1, b2, self.eps, bias1, bias2)
        return n


def adam_rows_reference(param, buf, m1, m2, touched, lr, beta1, beta2, eps, bias1, bias2) -> int:
    """`_voxel_kernels.adam_rows` in torch (in place): -> rows updated."""
    rows = torch.nonzero(touched)[:, 0]
    g = buf[rows]
    a = beta1 * m1[rows] + (1.0 - beta1) * g
    b = beta2 * m2[rows] + (1.0 - beta2) * g * g
    m1[rows], m2[rows] = a, b
    param[rows] -= lr * (a / bias1) / (torch.sqrt(b / bias2) + eps)
    buf[rows] = 0.0
    touched[rows] = False
    return len(rows)


__all__ = ["GridAdam", "VoxelConfig", "VoxelField", "adam_rows_reference", "gather", "corners", "grid_shape", "trilinear", "trilinear_reference"]
