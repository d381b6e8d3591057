"""The disentangled radiance field (ClimateNeRF supp. Eq. 1-2) and its occupancy grid.

Every hash-grid vertex holds F = F_geo + F_app features. The first F_geo per level are the
geometry code: a shallow MLP turns them into density (Eq. 1). The other F_app are the appearance
code: shallow heads turn them into colour (with the view direction and a per-image embedding),
semantic logits and a predicted normal (Eq. 2). Stylising or re-colouring for a weather can then
change the appearance code and heads while geometry stays fixed, as ClimateNeRF freezes it.

World points are mapped into the field's unit cube by the scene's axis-aligned box (`aabb`);
density is per metre in the world.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..config import ConfigError
from ..conventions import FIELD_CLASSES
from .encoding import HashGrid, HashGridSpec
from .sh import SH_DIM, sh_encode

# Density is exp(raw): the raw value is clamped before exp so that one bad step cannot overflow
# float32 (exp(15) ~ 3e6 per metre is opaque over a micrometre already).
MAX_LOG_DENSITY = 15.0


@dataclass(frozen=True)
class FieldConfig:
    """Sizes of the field's encoding and heads."""

    grid: HashGridSpec = field(default_factory=lambda: HashGridSpec(n_features=4))
    geometry_features: int = 2
    """F_geo: features per level that make the geometry code; the rest are appearance."""
    hidden: int = 64
    """Width of every hidden layer (one per head: the heads are shallow)."""
    appearance_dim: int = 15
    """Width of the appearance feature shared by the colour, semantic and normal heads."""
    embedding_dim: int = 8
    """Per-image appearance embedding (exposure, white balance); 0 turns it off."""
    n_classes: int = FIELD_CLASSES
    """Semantic classes, ids of `conventions.LABELS` below "background" (`FIELD_CLASSES`)."""
    density_bias: float = -1.0
    """Added to the density MLP's output before exp: an untrained field starts nearly empty."""
    cubic_cells: bool = True
    """Map the box into the hash grid's unit cube by its longest side, so every level's cells are
    cubes (instant-NGP's cubic box). False stretches each axis to [0, 1]: on a flat box, such as a
    street 115 m long and 17 m high, cells become 6.6 times finer in height than along the
    street, and a facade fills 6.6 times more of the finest levels' hashed entries."""

    def __post_init__(self) -> None:
        if not 1 <= self.geometry_features < self.grid.n_features:
            raise ConfigError(
                f"field.geometry_features: must be in [1, {self.grid.n_features - 1}] "
                f"(grid.n_features = {self.grid.n_features}), got {self.geometry_features}"
            )
        for name in ("hidden", "appearance_dim", "n_classes"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"field.{name}: must be >= 1")
        if self.embedding_dim < 0:
            raise ConfigError("field.embedding_dim: must be >= 0")


@dataclass(frozen=True)
class FieldSamples:
    """The field at N points."""

    sigma: torch.Tensor  # (N,) float32, density per metre, >= 0
    rgb: torch.Tensor  # (N, 3) float32, linear RGB in [0, 1]
    logits: torch.Tensor  # (N, C) float32, semantic logits
    normals: torch.Tensor  # (N, 3) float32, predicted unit normals (appearance head)


class _TruncExp(torch.autograd.Function):
    """exp with its gradient clamped (instant-NGP's trunc_exp): stable early in training."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        return g * torch.exp(x.clamp(-MAX_LOG_DENSITY, MAX_LOG_DENSITY))


def _init_linears(module: nn.Module, generator: torch.Generator) -> None:
    """torch's default Linear init, U(+-1/sqrt(fan_in)), drawn from `generator` (no global seed)."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.Linear):
                bound = 1.0 / np.sqrt(m.in_features)
                m.weight.uniform_(-bound, bound, generator=generator)
                m.bias.uniform_(-bound, bound, generator=generator)


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, n_out))


def image_embedding(embedding: torch.nn.Embedding | None, image: torch.Tensor | None, n: int, device) -> torch.Tensor:
    """Per-image appearance codes (n, E) of a field's colour head: none (E = 0) without an
    embedding; `image` None means the mean over training images (a novel view)."""
    if embedding is None:
        return torch.zeros(n, 0, device=device)
    if image is None:
        return embedding.weight.mean(0, keepdim=True).expand(n, -1)
    return embedding(image)

class RadianceField(nn.Module):
    """Density from the geometry code, colour / semantics / normals from the appearance code.

    aabb: (2, 3) world box the field covers; n_images: training images (for embeddings).
    """

    def __init__(self, config: FieldConfig, aabb: np.ndarray, n_images: int, *, seed: int = 0):
        super().__init__()
        aabb = np.asarray(aabb, dtype=np.float64).reshape(2, 3)
        if not np.isfinite(aabb).all() or not (aabb[1] > aabb[0]).all():
            raise ConfigError(f"field.aabb: need min < max on every axis, got {aabb.tolist()}")
        self.config = config
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("aabb", torch.tensor(aabb, dtype=torch.float32))
        self.grid = HashGrid(config.grid, generator=g)
        L = config.grid.n_levels
        self.n_geo = L * config.geometry_features
        self.n_app = L * (config.grid.n_features - config.geometry_features)
        self.density_net = _mlp(self.n_geo, config.hidden, 1)
        self.appearance_net = _mlp(self.n_app, config.hidden, config.appearance_dim)
        self.color_net = _mlp(config.appearance_dim + SH_DIM + config.embedding_dim, config.hidden, 3)
        self.semantic_net = nn.Linear(config.appearance_dim, config.n_classes)
        self.normal_net = nn.Linear(config.appearance_dim, 3)
        self.embedding = nn.Embedding(max(n_images, 1), config.embedding_dim) if config.embedding_dim else None
        _init_linears(self, g)
        if self.embedding is not None:
            nn.init.zeros_(self.embedding.weight)

    # --- coordinates ----------------------------------------------------------------------
    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> the field's unit cube (N, 3) (`FieldConfig.cubic_cells`)."""
        ext = self.aabb[1] - self.aabb[0]
        return (x - self.aabb[0]) / (ext.max() if self.config.cubic_cells else ext)

    def _split(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoded features (N, L*F) -> geometry code (N, L*F_geo), appearance code (N, L*F_app)."""
        F, Fg = self.config.grid.n_features, self.config.geometry_features
        feats = feats.reshape(feats.shape[0], self.config.grid.n_levels, F)
        return feats[..., :Fg].reshape(feats.shape[0], -1), feats[..., Fg:].reshape(feats.shape[0], -1)

    def _codes(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._split(self.grid(self.normalize(x)))

    def _sigma(self, geo: torch.Tensor) -> torch.Tensor:
        raw = self.density_net(geo)[:, 0] + self.config.density_bias
        return _TruncExp.apply(raw.clamp(max=MAX_LOG_DENSITY))

    # --- queries --------------------------------------------------------------------------
    def density(self, x: torch.Tensor) -> torch.Tensor:
        """Density per metre at world points x: (N, 3) -> (N,) (Eq. 1, geometry code only)."""
        geo, _ = self._codes(x)
        return self._sigma(geo)

    def embed(self, image: torch.Tensor | None, n: int, device) -> torch.Tensor:
        """Per-image embedding (n, E); `image` None means the mean over training images."""
        return image_embedding(self.embedding, image, n, device)

    def view_code(self, dirs: torch.Tensor) -> torch.Tensor:
        """View-direction encoding of unit dirs (N, 3) -> (N, SH_DIM): per ray, not per sample."""
        return sh_encode(dirs)

    def forward(self, x: torch.Tensor, dirs: torch.Tensor, image: torch.Tensor | None = None) -> FieldSamples:
        """The field at world points x (N, 3) seen along unit dirs (N, 3) in image ids (N,) int64."""
        return self.query(x, self.view_code(dirs), self.embed(image, x.shape[0], x.device))

    def query(self, x: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> FieldSamples:
        """The field at x (N, 3) given the view code (N, SH_DIM) and image embedding (N, E)
        (gathered from per-ray values: every sample of a ray shares them)."""
        geo, app = self._codes(x)
        sigma = self._sigma(geo)
        h = torch.relu(self.appearance_net(app))
        rgb = self._color(h, view, emb)
        n = self.normal_net(h)
        normals = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        return FieldSamples(sigma, rgb, self.semantic_net(h), normals)

    def query_color(self, x: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Density (N,) and colour (N, 3) only: `query` without the semantic and normal heads
        (what shading needs)."""
        geo, app = self._codes(x)
        return self._sigma(geo), self._color(torch.relu(self.appearance_net(app)), view, emb)

    def _color(self, h: torch.Tensor, view: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.color_net(torch.cat([h, view, emb], dim=-1)))

    def density_normals(self, x: torch.Tensor) -> torch.Tensor:
        """-grad sigma / |grad sigma| at world points x (N, 3) -> (N, 3), detached.

        The gradient comes from the encoding's analytic d/dx with the table detached, so it is a
        target for the normal head and never moves geometry. Zero gradient gives a zero vector.
        """
        with torch.enable_grad():
            xx = x.detach().requires_grad_(True)
            geo, _ = self._split(self.grid.forward_detached(self.normalize(xx)))
            (grad,) = torch.autograd.grad(self._sigma(geo).sum(), xx)
        n = -grad
        return (n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)).detach()


class Background(nn.Module):
    """Colour of what lies beyond the field's box (sky, far facades), from the direction alone."""

    def __init__(self, hidden: int = 32, *, seed: int = 0):
        super().__init__()
        self.net = _mlp(SH_DIM, hidden, 3)
        _init_linears(self, torch.Generator().manual_seed(seed))

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        """dirs: (R, 3) unit -> (R, 3) linear RGB in [0, 1]."""
        return torch.sigmoid(self.net(sh_encode(dirs)))


# --- occupancy grid ------------------------------------------------------------------------------
@dataclass(frozen=True)
class OccupancyConfig:
    """Empty-space skipping (instant-NGP Sec. 4 / App. E.2)."""

    max_resolution: int = 128
    """Cells along the box's longest axis; the others get as many as keep cells near-cubic."""
    max_cells: int = 1 << 24
    """Cells in all (16.8M, 256^3): a box near a cube at `max_resolution` 512 would have 134M, and
    every occupancy update, the grid's memory (5 bytes a cell) and its carving scale with them; such
    a box gets coarser cubic cells instead. A long flat box (the street: 512 x 76 x 77) keeps
    `max_resolution`."""
    threshold: float = 0.01
    """A cell whose density would make a step of one cell this opaque counts as occupied."""
    decay: float = 0.6
    """Each measurement of a cell keeps max(decay * old, new). instant-NGP's 0.95 suits tens of
    thousands of steps; a run of a few thousand measures each cell only tens of times, so stale
    density from the start must fade faster. Thin structures a jittered sample misses are kept by
    `observe` (the training samples' own densities)."""
    coarse_block: int = 4
    """Cells per side of the coarse level: every `update` measures each coarse block that holds a
    visible cell at one jittered point (all of them: a 64^3 sweep costs what 2^18 samples do), and
    a block whose density estimate (that point's EMA, and its cells' own measurements) is below
    the threshold closes all its cells. A capture without depth starts with every seen cell
    occupied, and the fine cells alone take thousands of steps to be measured once (the fox:
    10M of them, 2^17 per update). 1: no coarse level."""
    observe_decay: float = 0.97
    """The same per training step that samples a cell (`observe`): 0.97^16 ~ 0.6, one update's
    decay over the default 16 steps between updates; 1 keeps the largest density ever seen."""

    def __post_init__(self) -> None:
        if self.max_resolution < 2:
            raise ConfigError("occupancy.max_resolution: must be >= 2")
        if self.max_cells < 8:
            raise ConfigError("occupancy.max_cells: must be >= 8")
        if not 0 < self.threshold < 1:
            raise ConfigError("occupancy.threshold: must be in (0, 1)")
        if not 0 <= self.decay <= 1:
            raise ConfigError("occupancy.decay: must be in [0, 1]")
        if int(self.coarse_block) < 1:
            raise ConfigError(f"occupancy.coarse_block: must be >= 1, got {self.coarse_block}")
        if not 0 <= self.observe_decay <= 1:
            raise ConfigError("occupancy.observe_decay: must be in [0, 1]")


def occupancy_resolution(aabb: np.ndarray, max_resolution: int, max_cells: int | None = None) -> tuple[int, int, int]:
    """Cells per axis (nx, ny, nz) for `aabb` (2, 3), the longest axis getting `max_resolution`,
    or fewer (cells still near-cubic) where that would make more than `max_cells` cells."""
    ext = np.asarray(aabb, np.float64)[1] - np.asarray(aabb, np.float64)[0]

    def cells(n):
        return np.maximum(np.ceil(ext / ext.max() * n), 2).astype(int)

    n = int(max_resolution)
    if max_cells is not None and np.prod(cells(n).astype(np.float64)) > max_cells:
        # The largest n whose grid fits (the cell count grows with n, so bisect).
        lo, hi = 2, n
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if np.prod(cells(mid).astype(np.float64)) <= max_cells else (lo, mid - 1)
        n = lo
    return tuple(int(r) for r in cells(n))


class OccupancyGrid(nn.Module):
    """A per-cell density estimate (EMA of max) over the field's box and its occupied mask.

    Buffers are saved with the model: `density` (nx, ny, nz) float32 and `mask` (nx, ny, nz) bool.
    Until the first `update`, every cell is occupied.
    """

    def __init__(self, aabb: np.ndarray, config: OccupancyConfig = OccupancyConfig()):
        super().__init__()
        self.config = config
        res = occupancy_resolution(aabb, config.max_resolution, config.max_cells)
        aabb = torch.tensor(np.asarray(aabb, np.float64).reshape(2, 3), dtype=torch.float32)
        self.register_buffer("aabb", aabb)
        self.register_buffer("density", torch.full(res, -1.0))  # -1: never measured
        self.register_buffer("mask", torch.ones(res, dtype=torch.bool))
        self.register_buffer("visible", torch.ones(res, dtype=torch.bool))  # False: carved for good
        self.register_buffer("pinned", torch.zeros(res, dtype=torch.bool))  # True: occupied for good
        B = int(config.coarse_block)
        self.register_buffer("coarse_density", torch.full(tuple(-(-r // B) for r in res), -1.0))  # -1: never measured
        self.threshold_value = float("inf")  # density threshold of the last update
    @property
    def resolution(self) -> tuple[int, int, int]:
        return tuple(self.mask.shape)

    # --- compact state (checkpoints) -----------------------------------------------------------
    def compact_state(self) -> dict:
        """The grid's state in a few MB: the three masks as bits, and the density only where it is
        not 0 or can still change (carved cells are 0 but for what `observe` raised), zlib-compressed
        (unmeasured cells are all -1). `load_compact_state` restores it exactly; a 309 x 512 x 392
        grid in full was 434 MB of a step-0 checkpoint."""
        import zlib

        dens = self.density.cpu().numpy()
        where = self.visible.cpu().numpy() | (dens != 0)
        def bits(a: np.ndarray) -> bytes:
            return zlib.compress(np.packbits(a.reshape(-1)).tobytes(), 1)

        state = {k: bits(getattr(self, k).cpu().numpy()) for k in ("mask", "visible", "pinned")}
        state["density_where"] = bits(where)
        state["coarse_density"] = zlib.compress(self.coarse_density.cpu().numpy().astype(np.float32).tobytes(), 1)
        return {"compact": 1, "resolution": list(self.resolution), "aabb": self.aabb.cpu(), **state,
                "density": zlib.compress(dens[where].astype(np.float32).tobytes(), 1), "threshold_value": self.threshold_value}

    @torch.no_grad()
    def load_compact_state(self, state: dict) -> None:
        """Inverse of `compact_state`; a full `state_dict` (checkpoints written before) loads too."""
        import zlib

        if "compact" not in state:
            # Checkpoints from before the coarse level: its blocks start unmeasured.
            self.load_state_dict({"coarse_density": torch.full_like(self.coarse_density, -1.0), **state})
            return
        if tuple(state["resolution"]) != self.resolution:
            raise ValueError(f"occupancy grid {tuple(state['resolution'])} in the checkpoint, {self.resolution} expected")
        n = int(np.prod(self.resolution))
        dev = self.mask.device

        def bits(key):
            packed = np.frombuffer(zlib.decompress(state[key]), np.uint8)
            return np.unpackbits(packed, count=n).astype(bool).reshape(self.resolution)

        for k in ("mask", "visible", "pinned"):
            getattr(self, k).copy_(torch.from_numpy(bits(k)).to(dev))
        dens = np.zeros(self.resolution, np.float32)
        dens[bits("density_where")] = np.frombuffer(zlib.decompress(state["density"]), np.float32)
        self.density.copy_(torch.from_numpy(dens).to(dev))
        if "coarse_density" in state:
            coarse = np.frombuffer(zlib.decompress(state["coarse_density"]), np.float32).reshape(self.coarse_density.shape)
            self.coarse_density.copy_(torch.from_numpy(coarse.copy()).to(dev))
        else:
            self.coarse_density.fill_(-1.0)
        self.aabb.copy_(state["aabb"].to(dev))
        self.threshold_value = float(state["threshold_value"])

    @property
    def cell_size(self) -> torch.Tensor:
        """(3,) metres."""
        return (self.aabb[1] - self.aabb[0]) / torch.tensor(self.resolution, dtype=torch.float32)

    def cell_index(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> flat cell ids (N,) int64; points outside get -1."""
        res = torch.tensor(self.resolution, device=x.device)
        u = (x - self.aabb[0]) / (self.aabb[1] - self.aabb[0])
        ijk = torch.floor(u * res).long()
        inside = ((ijk >= 0) & (ijk < res)).all(-1)
        ijk = torch.minimum(ijk.clamp_min(0), res - 1)
        flat = (ijk[:, 0] * res[1] + ijk[:, 1]) * res[2] + ijk[:, 2]
        return torch.where(inside, flat, torch.full_like(flat, -1))

    def occupied(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> (N,) bool: inside the box and in an occupied cell."""
        idx = self.cell_index(x)
        return (idx >= 0) & self.mask.reshape(-1)[idx.clamp_min(0)]

    @torch.no_grad()
    def update(self, density_fn, *, n_cells: int | None = None, generator: torch.Generator | None = None) -> None:
        """Re-measure density at a jittered point in `n_cells` random visible cells (all when None),
        and in every coarse block holding a visible cell (`OccupancyConfig.coarse_block`).

        density_fn: world points (N, 3) -> (N,) density per metre. Threshold: a cell is occupied
        when one step of its size would be at least `threshold` opaque, i.e.
        sigma > -ln(1 - threshold) / cell_diagonal, or above the mean of measured visible cells if
        lower. A cell is closed too when its coarse block's estimate (the block's jittered point's EMA,
        and the largest measurement of its cells) is below the threshold.
        """
        res = self.resolution
        dev = self.density.device
        # Only cells still visible can change; carved ones are never measured again.
        live = torch.nonzero(self.visible.view(-1))[:, 0]
        if n_cells is None or n_cells >= len(live):
            cells = live
        else:
            cells = live[torch.randint(0, len(live), (n_cells,), generator=generator, device=dev)]
        flat = self.density.view(-1)
        flat[cells] = self._measure(density_fn, cells, res, 1, flat[cells], generator)
        B = int(self.config.coarse_block)
        if B > 1:
            blocks = torch.nonzero(self._pool(self.visible.float()).view(-1) > 0)[:, 0]
            cflat = self.coarse_density.view(-1)
            cflat[blocks] = self._measure(density_fn, blocks, self.coarse_density.shape, B, cflat[blocks], generator)
        # The mean over visible cells: carved ones hold 0 for good and, 37% of the fox's grid,
        # pulled the mean to ~0 so that every measured cell stayed above it.
        measured = flat[(flat >= 0) & self.visible.view(-1)]
        step_threshold = -np.log1p(-self.config.threshold) / float(self.cell_size.norm())
        thr = min(step_threshold, float(measured.mean())) if len(measured) else step_threshold
        self.threshold_value = thr
        # Cells never measured stay occupied (they may hold anything); carved cells stay empty,
        # pinned ones (known surface) occupied.
        occ = ((self.density > thr) | (self.density < 0)) & self.visible
        if B > 1:
            # A block is open while never measured, or where its point or any of its cells is dense.
            block = (self.coarse_density > thr) | (self.coarse_density < 0) | (self._pool(self.density) > thr)
            occ &= block.repeat_interleave(B, 0).repeat_interleave(B, 1).repeat_interleave(B, 2)[: res[0], : res[1], : res[2]]
        self.mask.copy_(occ | self.pinned)

    def _pool(self, grid: torch.Tensor) -> torch.Tensor:
        """The largest value of each coarse block of `grid` (nx, ny, nz) -> the coarse shape."""
        B = int(self.config.coarse_block)
        return torch.nn.functional.max_pool3d(grid[None, None], B, stride=B, ceil_mode=True)[0, 0]

    def _measure(self, density_fn, cells, res, block: int, old: torch.Tensor, generator) -> torch.Tensor:
        """The new estimate of flat `cells` (K,) of a grid of `res` cells of `block` fine cells a
        side: density at a jittered point of each (inside the box), folded into `old` (K,) as
        max(decay * old, new) (a never-measured cell, -1, takes the new value)."""
        dev = self.density.device
        k = cells % res[2]
        j = (cells // res[2]) % res[1]
        i = cells // (res[1] * res[2])
        jitter = torch.rand(len(cells), 3, generator=generator, device=dev)
        fine = torch.tensor(self.resolution, dtype=torch.float32, device=dev)
        u = (torch.stack([i, j, k], -1).float() + jitter) * block / fine
        if block > 1:
            u = u.clamp(max=1.0 - 1e-6)  # blocks at the far faces reach past the box
        x = self.aabb[0] + u * (self.aabb[1] - self.aabb[0])
        sigma = torch.cat([density_fn(c) for c in x.split(1 << 16)]) if len(x) else x[:, 0]
        return torch.where(old < 0, sigma, torch.maximum(old * self.config.decay, sigma))

    @torch.no_grad()
    def set_bound(self, bound: torch.Tensor, threshold: float, keep: float = 0.0) -> None:
        """Take an exact upper bound of the density in every cell (nx, ny, nz) per metre (an
        explicit field's, `voxel.VoxelField.occupancy_bound`): a visible cell is occupied where the
        bound exceeds `threshold`, or is among the densest `keep` share of the visible cells (ties
        kept: a field that has raised nothing yet keeps every cell); carved cells stay empty,
        pinned ones occupied."""
        if tuple(bound.shape) != self.resolution:
            raise ValueError(f"occupancy bound of shape {tuple(bound.shape)}, {self.resolution} expected")
        bound = bound.to(self.density.device, torch.float32)
        self.density.copy_(torch.where(self.visible, bound, torch.zeros_like(bound)))
        self.threshold_value = float(threshold)
        occ = bound > threshold
        seen = bound[self.visible]
        if keep > 0 and len(seen):
            k = max(1, int(round(keep * len(seen))))
            occ |= bound >= torch.topk(seen, k, sorted=False).values.min()
        self.mask.copy_((occ & self.visible) | self.pinned)

    @torch.no_grad()
    def observe(self, x: torch.Tensor, sigma: torch.Tensor) -> None:
        """Fold the densities sigma (N,) seen at world points x (N, 3) during a training step into
        the cells they fall in: each cell the step sampled keeps max(observe_decay * old, the
        step's largest density there) (a never-measured cell takes that largest density).

        The training samples are measurements too, free and exactly where the rays go: a capture
        without depth starts with every seen cell occupied, and `update`'s few random cells a
        step would take thousands of steps to measure each cell once (the fox: 2^17 of 10M cells
        every 16 steps), while every cell a training ray crosses is measured by it. Only
        `update` closes cells; a cell raised above the last update's threshold is opened at once,
        so a pole thinner than a cell, hit by training rays, stays occupied between updates.
        """
        idx = self.cell_index(x)
        ok = idx >= 0
        idx, sigma = idx[ok], sigma[ok].float()
        if not len(idx):
            return
        cells, inv = torch.unique(idx, return_inverse=True)
        top = torch.full((len(cells),), -1.0, device=sigma.device).scatter_reduce_(0, inv, sigma, reduce="amax")
        flat = self.density.view(-1)
        old = flat[cells]
        flat[cells] = torch.where(old < 0, top, torch.maximum(old * self.config.observe_decay, top))
        hot = cells[top > self.threshold_value]
        self.mask.view(-1)[hot[self.visible.view(-1)[hot]]] = True

    @torch.no_grad()
    def seed_from_points(self, x: torch.Tensor, *, dilate: int = 1, pin: bool = True) -> None:
        """Start from known surface points x (N, 3) (e.g. back-projected depth): cells within
        `dilate` cells of a point are occupied, every other cell is measured as empty.

        With `pin` the seeded cells stay occupied for good: a surface is a thin shell of density
        that a jittered sample in its cell mostly misses, so `update` would close such cells now
        and then, and a closed cell gets no training samples to reopen it (holes in the road at
        grazing angles, measured on the street). Without, they fade unless the field puts density
        there. Any other visible cell can still open later.
        """
        idx = self.cell_index(x)
        hit = torch.zeros(self.resolution, dtype=torch.float32, device=self.mask.device).view(-1)
        hit[idx[idx >= 0]] = 1.0
        hit = hit.view(1, 1, *self.resolution)
        if dilate > 0:
            hit = torch.nn.functional.max_pool3d(hit, 2 * dilate + 1, stride=1, padding=dilate)
        occ = hit[0, 0] > 0
        seed = 10.0 * -np.log1p(-self.config.threshold) / float(self.cell_size.norm())
        self.density.copy_(torch.where(occ, torch.full_like(self.density, seed), torch.zeros_like(self.density)))
        self.mask.copy_(occ & self.visible)
        if pin:
            self.pinned.copy_(occ & self.visible)

    @torch.no_grad()
    def carve(self, keep: torch.Tensor) -> None:
        """Mark cells outside `keep` (nx, ny, nz) bool (e.g. seen by no training camera) empty
        for good: later updates never re-open them."""
        self.visible &= keep
        self.density[~keep] = 0.0
        self.mask &= keep

