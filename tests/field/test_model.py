"""The field: SH basis, disentangled codes, density normals, occupancy grid."""
import math

import numpy as np
import pytest
import torch

from geoweather.config import ConfigError
from geoweather.field.encoding import HashGridSpec
from geoweather.field.model import (
    FieldConfig,
    OccupancyConfig,
    OccupancyGrid,
    RadianceField,
    occupancy_resolution,
)
from geoweather.field.sh import SH_DIM, sh_encode

AABB = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]])
SMALL = FieldConfig(
    grid=HashGridSpec(n_levels=4, n_features=4, log2_table_size=12, base_resolution=4, max_resolution=32),
    hidden=16,
    appearance_dim=7,
    embedding_dim=3,
)


def _fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    r = np.sqrt(1 - z**2)
    return torch.tensor(np.stack([r * np.cos(phi), r * np.sin(phi), z], -1), dtype=torch.float64)


def test_sh_basis_is_orthonormal_on_the_sphere():
    # Quadrature on 20k Fibonacci points: int Y_i Y_j dOmega = delta_ij.
    d = _fibonacci_sphere(20000)
    Y = sh_encode(d, degree=4)
    assert Y.shape == (20000, 25) and sh_encode(d).shape == (20000, SH_DIM)
    gram = Y.T @ Y * (4 * math.pi / len(d))
    torch.testing.assert_close(gram, torch.eye(25, dtype=torch.float64), atol=2e-3, rtol=0)


def test_field_outputs_ranges():
    f = RadianceField(SMALL, AABB, n_images=5, seed=1)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(100, 3, generator=g) * 2 - torch.tensor([1.0, 1.0, 0.0])
    d = torch.nn.functional.normalize(torch.randn(100, 3, generator=g), dim=-1)
    out = f(x, d, torch.randint(0, 5, (100,), generator=g))
    assert (out.sigma >= 0).all() and ((out.rgb >= 0) & (out.rgb <= 1)).all()
    assert out.logits.shape == (100, SMALL.n_classes)
    torch.testing.assert_close(out.normals.norm(dim=-1), torch.ones(100))
    torch.testing.assert_close(f.density(x), out.sigma)


def test_same_seed_same_field():
    a, b = RadianceField(SMALL, AABB, 2, seed=3), RadianceField(SMALL, AABB, 2, seed=3)
    for (na, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), na


def test_appearance_code_does_not_touch_geometry():
    # ClimateNeRF's disentanglement: rewriting every appearance feature and the appearance heads
    # (what a stylisation does) leaves density exactly as it was, and changes colour.
    f = RadianceField(SMALL, AABB, 2, seed=0)
    x = torch.rand(200, 3) * 2 - torch.tensor([1.0, 1.0, 0.0])
    d = torch.nn.functional.normalize(torch.randn(200, 3), dim=-1)
    before = f(x, d)
    with torch.no_grad():
        f.grid.table[:, SMALL.geometry_features :] = torch.randn_like(f.grid.table[:, SMALL.geometry_features :])
        for p in list(f.appearance_net.parameters()) + list(f.color_net.parameters()):
            p.add_(torch.randn_like(p))
    after = f(x, d)
    assert torch.equal(before.sigma, after.sigma)
    assert (before.rgb - after.rgb).abs().max() > 1e-2


def test_density_normals_match_finite_differences():
    f = RadianceField(SMALL, AABB, 1, seed=0)
    with torch.no_grad():
        f.grid.table.normal_(0, 0.5, generator=torch.Generator().manual_seed(1))
    # Points off the lattice planes of every level (there the derivative is one-sided).
    x = torch.tensor([[0.13, -0.27, 0.41], [-0.47, 0.33, 0.72], [0.61, 0.2, 0.15]])
    n = f.density_normals(x)
    h = 1e-4  # below the points' distance to every level's lattice planes (there it is one-sided)
    grad = torch.stack(
        [(f.density(x + h * e) - f.density(x - h * e)) / (2 * h) for e in torch.eye(3)], dim=-1
    )
    fd = -grad / grad.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(n, fd, atol=2e-3, rtol=0)


def test_config_rejects_all_geometry_features():
    with pytest.raises(ConfigError, match="geometry_features"):
        FieldConfig(geometry_features=4)


def test_occupancy_resolution_keeps_cells_cubic():
    assert occupancy_resolution(np.array([[0, 0, 0], [40, 20, 10]]), 128) == (128, 64, 32)


def test_occupancy_update_marks_a_ball():
    # density 100/m inside a ball of radius 0.4 around (0, 0, 0.5), 0 outside.
    grid = OccupancyGrid(AABB, OccupancyConfig(max_resolution=32, decay=0.9))
    assert grid.mask.all()  # never measured: everything may hold density

    def ball(p):
        return 100.0 * ((p - torch.tensor([0.0, 0.0, 0.5])).norm(dim=-1) < 0.4).float()

    grid.update(ball, generator=torch.Generator().manual_seed(0))
    res = torch.tensor(grid.resolution)
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r) for r in grid.resolution], indexing="ij"), -1)
    centres = grid.aabb[0] + (ijk + 0.5) / res * (grid.aabb[1] - grid.aabb[0])
    dist = (centres - torch.tensor([0.0, 0.0, 0.5])).norm(dim=-1)
    half_diag = 0.5 * grid.cell_size.norm()
    assert grid.mask[dist < 0.4 - half_diag].all()  # cells wholly inside: occupied
    assert not grid.mask[dist > 0.4 + half_diag].any()  # wholly outside: empty
    assert grid.occupied(torch.tensor([[0.0, 0.0, 0.5], [0.9, 0.9, 0.9], [5.0, 0.0, 0.0]])).tolist() == [
        True,
        False,
        False,
    ]
    # A later update that sees nothing keeps decay * old: still above the threshold.
    grid.update(lambda p: torch.zeros(len(p)))
    assert grid.mask[dist < 0.4 - half_diag].all()
    assert float(grid.density.max()) == pytest.approx(90.0)


def test_training_samples_measure_their_cells_with_decay():
    # observe folds each step's largest density per cell into the estimate with observe_decay,
    # so cells the training rays find empty close at the next update without being drawn by it.
    grid = OccupancyGrid(AABB, OccupancyConfig(max_resolution=8, observe_decay=0.5, coarse_block=1))
    x = torch.tensor([[0.0, 0.0, 0.5], [0.01, 0.0, 0.5], [0.9, 0.9, 0.9]])
    a, _, c = grid.cell_index(x).tolist()
    grid.observe(x, torch.tensor([40.0, 80.0, 3.0]))
    assert float(grid.density.view(-1)[a]) == 80.0  # never measured: the step's largest
    assert float(grid.density.view(-1)[c]) == 3.0
    grid.observe(x[:1], torch.tensor([1.0]))
    assert float(grid.density.view(-1)[a]) == 40.0  # max(0.5 * 80, 1)
    unseen = torch.ones(grid.resolution, dtype=torch.bool).view(-1)
    unseen[[a, c]] = False
    for _ in range(20):
        grid.observe(x[:1], torch.zeros(1))
    grid.update(lambda p: torch.zeros(len(p)), n_cells=1, generator=torch.Generator().manual_seed(0))
    assert not grid.mask.view(-1)[a]  # decayed below the threshold: closed
    assert grid.mask.view(-1)[unseen & (grid.density.view(-1) < 0)].all()  # never measured: still occupied
    # Points outside the box and an empty step change nothing.
    before = grid.density.clone()
    grid.observe(torch.tensor([[9.0, 9.0, 9.0]]), torch.tensor([1e6]))
    grid.observe(torch.zeros(0, 3), torch.zeros(0))
    assert torch.equal(before, grid.density)
    with pytest.raises(ConfigError, match="observe_decay"):
        OccupancyConfig(observe_decay=1.5)


def test_coarse_blocks_close_empty_space_the_fine_cells_never_measured():
    # One update with no fine cell measured: the coarse sweep alone closes every block away from
    # the ball (density 100 inside radius 0.3 around (0, 0, 0.5)); blocks holding the ball stay.
    grid = OccupancyGrid(AABB, OccupancyConfig(max_resolution=64, coarse_block=4, threshold=0.01))

    def ball(p):
        return 100.0 * ((p - torch.tensor([0.0, 0.0, 0.5])).norm(dim=-1) < 0.3).float()

    # The fine cells first see a few measurements (so the threshold is set), then the sweep.
    grid.update(ball, n_cells=1, generator=torch.Generator().manual_seed(0))
    res = torch.tensor(grid.resolution)
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r) for r in grid.resolution], indexing="ij"), -1)
    centres = grid.aabb[0] + (ijk + 0.5) / res * (grid.aabb[1] - grid.aabb[0])
    dist = (centres - torch.tensor([0.0, 0.0, 0.5])).norm(dim=-1)
    block_diag = float(4 * grid.cell_size.norm())
    assert not grid.mask[dist > 0.3 + block_diag].any()  # whole blocks outside: closed unmeasured
    assert grid.mask[dist < 0.3 - block_diag].all()  # whole blocks inside: open
    assert float(grid.mask.float().mean()) < 0.2
    # A fine cell measured dense keeps its block open even if the block's point missed.
    far = torch.tensor([[0.9, 0.9, 0.9]])
    grid.observe(far, torch.tensor([1e4]))
    grid.update(ball, n_cells=1, generator=torch.Generator().manual_seed(1))
    assert grid.occupied(far).item()
    # Round trip of the state, coarse level included.
    again = OccupancyGrid(AABB, OccupancyConfig(max_resolution=64, coarse_block=4, threshold=0.01))
    again.load_compact_state(grid.compact_state())
    assert torch.equal(again.coarse_density, grid.coarse_density) and torch.equal(again.mask, grid.mask)
    with pytest.raises(ConfigError, match="coarse_block"):
        OccupancyConfig(coarse_block=0)
