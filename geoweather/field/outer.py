"""What lies beyond the field's box, at any distance: a contracted outer shell (Mip-NeRF 360).

A real capture's box (from its cameras, or the dataset's) rarely holds everything the photos
show: the far wall, trees, buildings across the street, the sky. Colour from the direction alone
(`model.Background`) cannot place them at a distance, so what the views see of them disagrees
between views and the field pays for it inside the box (floaters, blur), and held-out PSNR drops.

Space outside the box is contracted into a shell (Mip-NeRF 360, Barron et al. 2022, Eq. 10, with
the L-infinity norm as MERF and Zip-NeRF use, so the box itself is the unit ball):
    x_n = (x - centre) / half_extent,  contract(x_n) = x_n                     if |x_n|_inf <= 1
                                                    (2 - 1 / |x_n|_inf) x_n / |x_n|_inf  otherwise,
which maps all of space into |.|_inf < 2, continuously, the box onto itself. A small hash grid over
the contracted cube holds the outer shell's density and colour; each ray takes `n_samples`
samples from where it leaves the box out to `far_factor` box sizes, evenly spaced in disparity
(1 / t, so that the far samples are as dense in the contracted shell as the near ones). What the
shell leaves transparent gets the direction-only background colour: the sky, learned without any
semantic label. Depth, opacity and the default mesh stay the inner field's: in training the
shell is appearance for rays that leave the box. Two places read it further: a field scene shows
it where rays miss the mesh, with its median crossing as the pixel's depth for fog and particles
(`scene.field_scene.FieldAppearance.shade_misses`: still no geometry, nothing lands on it or
hits it), and `reconstruct --extract-outer` meshes its surface past the box
(`extract.ExtractConfig.outer_samples`), as separate faces the scene frame does not use.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..config import ConfigError, check_positive
from .background import DEPTH_LEVELS, check_depth_level
from .encoding import HashGrid, HashGridSpec
from .model import _init_linears
from .sh import SH_DIM


@dataclass(frozen=True)
class OuterConfig:
    """The outer shell beyond the box (module docstring)."""

    n_samples: int = 16
    """Samples per ray between the box's exit and `far_factor` box sizes; 0 turns the shell off
    (the direction-only background then takes everything past the box, as runs before it did)."""
    far_factor: float = 1000.0
    """The last sample ends this many times the box's longest side along the ray."""
    grid: HashGridSpec = field(default_factory=lambda: HashGridSpec(n_levels=8, n_features=2, log2_table_size=16,
                                                                     base_resolution=8, max_resolution=256))
    hidden: int = 32
    density_bias: float = -2.0
    """Added before exp: the shell starts nearly empty (the background shows through)."""

    def __post_init__(self) -> None:
        if int(self.n_samples) != self.n_samples or self.n_samples < 0:
            raise ConfigError(f"outer.n_samples: must be an integer >= 0, got {self.n_samples!r}")
        check_positive("outer.far_factor", self.far_factor)
        if self.far_factor <= 1.0:
            raise ConfigError(f"outer.far_factor: must be > 1 (box sizes), got {self.far_factor}")
        if int(self.hidden) < 1:
            raise ConfigError("outer.hidden: must be >= 1")


def contract(x: torch.Tensor) -> torch.Tensor:
    """Mip-NeRF 360's contraction with the L-infinity norm: (N, 3) -> (N, 3), identity where
    |x|_inf <= 1, into |.|_inf < 2 outside, continuous (at |x|_inf = 1 both branches give x)."""
    n = x.abs().amax(-1, keepdim=True)
    safe = n.clamp_min(1.0)  # the outer branch only where n > 1; no division by a small norm
    return torch.where(n <= 1.0, x, (2.0 - 1.0 / safe) * (x / safe))


class OuterField(nn.Module):
    """Density (per metre) and colour of the contracted space around a box `aabb` (2, 3)."""

    def __init__(self, config: OuterConfig, aabb: np.ndarray, *, seed: int = 0):
        super().__init__()
        aabb = np.asarray(aabb, np.float64).reshape(2, 3)
        self.config = config
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("centre", torch.tensor(0.5 * (aabb[0] + aabb[1]), dtype=torch.float32))
        self.register_buffer("half_extent", torch.tensor(0.5 * (aabb[1] - aabb[0]), dtype=torch.float32))
        self.grid = HashGrid(config.grid, generator=g)
        n_feat = config.grid.n_levels * config.grid.n_features
        self.trunk = nn.Sequential(nn.Linear(n_feat, config.hidden), nn.ReLU(inplace=True), nn.Linear(config.hidden, 16))
        self.color = nn.Sequential(nn.Linear(15 + SH_DIM, config.hidden), nn.ReLU(inplace=True), nn.Linear(config.hidden, 3))
        _init_linears(self, g)

    def unit(self, x: torch.Tensor) -> torch.Tensor:
        """World points (N, 3) -> the grid's unit cube: contracted box coordinates / 4 + 1/2."""
        return contract((x - self.centre) / self.half_extent) * 0.25 + 0.5

    def forward(self, x: torch.Tensor, view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (N, 3) world points; view: (N, SH_DIM) view code -> sigma (N,) per metre, rgb (N, 3)."""
        from .model import MAX_LOG_DENSITY, _TruncExp

        h = self.trunk(self.grid(self.unit(x).clamp(0.0, 1.0)))
        sigma = _TruncExp.apply((h[:, 0] + self.config.density_bias).clamp(max=MAX_LOG_DENSITY))
        rgb = torch.sigmoid(self.color(torch.cat([torch.relu(h[:, 1:]), view], -1)))
        return sigma, rgb

    def sample_t(self, t_start: torch.Tensor, *, jitter: torch.Tensor | None = None,
                 n_samples: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Interval edges (R, K + 1) from t_start (R,) to the far end, even in 1 / t, and the sample
        distances (R, K) inside them (the disparity midpoints, or `jitter` (R, K) in [0, 1) of
        each interval's disparity). n_samples: K, default the config's."""
        K = int(self.config.n_samples if n_samples is None else n_samples)
        far = float(self.config.far_factor) * 2.0 * float(self.half_extent.max())
        start = t_start.clamp_min(1e-6)[:, None]
        s0, s1 = 1.0 / start, 1.0 / torch.maximum(start * 1.0001, torch.full_like(start, far))
        k = torch.arange(K + 1, device=t_start.device, dtype=torch.float32)[None, :] / K
        edges = 1.0 / (s0 + (s1 - s0) * k)
        frac = 0.5 if jitter is None else jitter
        mid = 1.0 / (s0 + (s1 - s0) * (k[:, :-1] + frac / K))
        return edges, mid


def render_outer(outer: OuterField, origins: torch.Tensor, dirs: torch.Tensor, view: torch.Tensor, t_start: torch.Tensor,
                 sky: torch.Tensor, *, jitter: bool = False, generator: torch.Generator | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Colour (R, 3) of what rays see past `t_start` (R,): the shell composited over `sky` (R, 3),
    the shell's opacity (R,) and its optical depth sum tau_k (R,) (-ln of its transmittance, with
    its gradient where the opacity has rounded to 1). origins, dirs: (R, 3); view: (R, SH_DIM)."""
    R, K = origins.shape[0], int(outer.config.n_samples)
    u = torch.rand(R, K, generator=generator, device=origins.device) if jitter else None
    sigma, rgb, edges = _shell_samples(outer, origins, dirs, view, t_start, u, K)
    return _composite(sigma, rgb, edges, sky)


def _shell_samples(outer: OuterField, origins, dirs, view, t_start, jitter, n_samples: int):
    """The shell at each ray's K = n_samples samples past t_start: sigma (R, K), rgb (R, K, 3),
    interval edges (R, K + 1)."""
    R, K = origins.shape[0], int(n_samples)
    edges, mid = outer.sample_t(t_start, jitter=jitter, n_samples=K)
    pts = origins[:, None, :] + dirs[:, None, :] * mid[..., None]
    sigma, rgb = outer(pts.reshape(-1, 3), view[:, None, :].expand(R, K, view.shape[-1]).reshape(-1, view.shape[-1]))
    return sigma.reshape(R, K), rgb.reshape(R, K, 3), edges


def _composite(sigma, rgb, edges, sky):
    """(colour (R, 3), opacity (R,), optical depth (R,)) of the samples (`_shell_samples`)
    composited over sky (R, 3)."""
    tau = sigma * (edges[:, 1:] - edges[:, :-1])
    # T_k = exp(-sum_{j<k} tau_j), w_k = T_k (1 - exp(-tau_k)) (NeRF Eq. 3), then the sky behind.
    trans = torch.exp(-(torch.cumsum(tau, 1) - tau))
    w = trans * (1.0 - torch.exp(-tau))
    opacity = w.sum(1)
    return (w[..., None] * rgb).sum(1) + (1.0 - opacity)[:, None] * sky, opacity, tau.sum(1)


@torch.no_grad()
def shell_view(outer: OuterField, origins: torch.Tensor, dirs: torch.Tensor, view: torch.Tensor, t_start: torch.Tensor,
               sky: torch.Tensor, *, n_samples: int | None = None,
               depth_level: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """What a ray past `t_start` (R,) sees of the shell, as a frame shows it: (colour (R, 3): the
    shell composited over `sky` (R, 3), as `render_outer` does without jitter; distance (R,):
    where its transmittance (1 at t_start) first falls to `depth_level` (`crossing_distance`;
    0.5: the median crossing), inf where the shell leaves more than half the light through,
    whatever the level (what is sky stays sky). n_samples: None, the shell's trained count
    (`render_outer`'s, the reference); more place the crossing finer (module docstring).

    The shell is trained for colour at 16 samples a ray: its density is smeared along the ray,
    so its median lies well past the surface it shows (on the fox, where the wall lies past the
    box, 1.16-1.37x the wall's distance, median over views 0/21/37/39) and an earlier level is
    nearer it (0.8: 0.91-1.02x; `FieldAppearance.background_depth_level`)."""
    depth_level = check_depth_level(depth_level, where="depth_level")
    K = int(outer.config.n_samples if n_samples is None else n_samples)
    sigma, rgb, edges = _shell_samples(outer, origins, dirs, view, t_start, None, K)
    colour, _, _ = _composite(sigma, rgb, edges, sky)
    one = torch.ones_like(t_start)
    passes = _transmittances(sigma, edges, one)
    t = _crossing(sigma, edges, one, passes, level=depth_level)
    if depth_level == 0.5:
        return colour, t
    # inf where the shell leaves more than half the light through (the median's own test, on the
    # transmittances computed once): what is sky stays sky at any level
    return colour, torch.where(_crosses(passes[1], one, 0.5), t, torch.full_like(t, float("inf")))


def crossing_distance(sigma: torch.Tensor, edges: torch.Tensor, trans_start: torch.Tensor, *,
                      level: float = 0.5) -> torch.Tensor:
    """(R,) distance where transmittance, `trans_start` (R,) at edges[:, 0], crosses `level`
    (1/2: the median) through intervals edges (R, K + 1) of constant density sigma (R, K)
    (`pipeline._median`'s rule: T exp(-sigma (t - t0)) = level inside the interval); inf where it
    stays above; edges[:, 0] where it starts at or below it."""
    return _crossing(sigma, edges, trans_start, _transmittances(sigma, edges, trans_start), level=level)


def _transmittances(sigma: torch.Tensor, edges: torch.Tensor, trans_start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(T_begin, T_end) (R, K): the transmittance before and after each interval."""
    tau = sigma * (edges[:, 1:] - edges[:, :-1])
    T_end = trans_start[:, None] * torch.exp(-torch.cumsum(tau, 1))  # after each interval
    return torch.cat([trans_start[:, None], T_end[:, :-1]], 1), T_end


def _crosses(T_end: torch.Tensor, trans_start: torch.Tensor, level: float) -> torch.Tensor:
    """(R,) bool: the transmittance starts above `level` and falls below it."""
    return (T_end < level).any(1) & (trans_start > level)


def _crossing(sigma: torch.Tensor, edges: torch.Tensor, trans_start: torch.Tensor,
              passes: tuple[torch.Tensor, torch.Tensor], *, level: float) -> torch.Tensor:
    """`crossing_distance` from the transmittances `passes` (`_transmittances`)."""
    T_begin, T_end = passes
    below = T_end < level
    crossed = _crosses(T_end, trans_start, level)
    k = below.float().argmax(1)
    r = torch.arange(len(sigma), device=sigma.device)
    T0, sg, t0, t1 = T_begin[r, k], sigma[r, k], edges[r, k], edges[r, k + 1]
    t = t0 + torch.log((T0 / level).clamp_min(1.0)) / sg.clamp_min(1e-12)
    t = torch.where(trans_start <= level, edges[:, 0], torch.minimum(t, t1))
    return torch.where(crossed | (trans_start <= level), t, torch.full_like(t, float("inf")))


@torch.no_grad()
def outer_median_depth(outer: OuterField, origins: torch.Tensor, dirs: torch.Tensor, view: torch.Tensor,
                       t_start: torch.Tensor, trans_start: torch.Tensor, *, n_samples: int,
                       chunk: int = 4096) -> torch.Tensor:
    """(R,) distance where each ray's transmittance crosses 1/2 in the outer shell, seen through
    `trans_start` (R,) left at `t_start` (R,) (the box exit), over `n_samples` intervals even in
    1 / t out to the far end (`sample_t`), the shell's density at each disparity midpoint; inf
    where it stays above. The shell is trained with `config.n_samples` jittered samples a ray, so
    its density is smooth at that spacing: more samples here place the crossing inside it (the
    converged reference is the limit of many; `tests/field/test_outer.py`). origins, dirs: (R, 3);
    view: (R, SH_DIM)."""
    out = []
    for s in range(0, len(origins), chunk):
        o, d, v = origins[s : s + chunk], dirs[s : s + chunk], view[s : s + chunk]
        sigma, _, edges = _shell_samples(outer, o, d, v, t_start[s : s + chunk], None, n_samples)
        out.append(crossing_distance(sigma, edges, trans_start[s : s + chunk]))
    return torch.cat(out) if out else torch.zeros(0, device=origins.device)


__all__ = ["DEPTH_LEVELS", "OuterConfig", "OuterField", "contract", "crossing_distance", "outer_median_depth", "render_outer", "shell_view"]
