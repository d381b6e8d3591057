"""The voxel-grid field: its numba kernels against the torch references (values and gradients),
exact pruning bounds, coarse-to-fine upsampling, checkpoints of an upsampled grid, and a short
run on the box that learns more than the mean colour."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoweather.config import ConfigError
from geoweather.field.voxel import (
    GridAdam,
    VoxelConfig,
    VoxelField,
    adam_rows_reference,
    gather,
    grid_shape,
    trilinear,
    trilinear_reference,
)

SMALL = VoxelConfig(stages=(6**3, 9**3, 12**3), upsample_at=(3, 6), n_features=5, hidden=8, embedding_dim=2,
                    tv_vertices=256, occupancy_resolution=10)
AABB = np.array([[-1.0, -0.5, 0.0], [1.0, 0.5, 0.8]])


def _points(n, shape, seed=0, spill=0.2):
    g = torch.Generator().manual_seed(seed)
    ext = torch.tensor(shape, dtype=torch.float32) - 1
    return (torch.rand(n, 3, generator=g) * (1 + 2 * spill) - spill) * ext  # some outside: clamped


def test_numba_gather_matches_torch_and_grid_sample_in_values_and_gradients():
    shape = (5, 7, 4)
    V = int(np.prod(shape))
    g = torch.Generator().manual_seed(1)
    grid = torch.randn(V, 3, generator=g, requires_grad=True)
    u = _points(2000, shape)
    go = torch.randn(2000, 3, generator=g)
    ref = trilinear_reference(u, grid, shape)
    ref.backward(go)
    g_ref = grid.grad.clone()
    grid.grad = None
    tor = trilinear(u, grid, shape)
    tor.backward(go)
    buf, touched = torch.zeros(V, 3), torch.zeros(V, dtype=torch.bool)
    fast = gather(u, grid, shape, buf, touched)
    fast.backward(go)
    assert torch.allclose(tor, ref, atol=1e-5) and torch.allclose(fast, ref, atol=1e-5)
    assert torch.allclose(grid.grad, g_ref, atol=1e-4) and torch.allclose(buf, g_ref, atol=1e-4)
    assert torch.equal(touched, (g_ref != 0).any(-1))


def test_tv_gradient_applied_in_place_matches_autograd():
    f = VoxelField(SMALL, AABB, 3)
    with torch.no_grad():
        f.density_grid.normal_()
    idx = f.tv_vertices(torch.Generator().manual_seed(0))
    loss = f.tv_loss(idx)
    loss.backward()
    from geoweather.field._voxel_kernels import tv_add_grad

    for weight, name in ((SMALL.tv_density, "density_grid"), (SMALL.tv_features, "feature_grid")):
        buf, touched = torch.zeros_like(getattr(f, name).data), torch.zeros(len(getattr(f, name)), dtype=torch.bool)
        tv_add_grad(getattr(f, name).detach().numpy(), idx.numpy(), weight, buf.numpy(), touched.numpy())
        assert torch.allclose(buf, getattr(f, name).grad, atol=1e-9, rtol=1e-4)


def test_lazy_adam_kernel_matches_its_reference_and_leaves_untouched_rows():
    from geoweather.field._voxel_kernels import adam_rows

    g = torch.Generator().manual_seed(2)
    p = torch.randn(50, 4, generator=g)
    m1, m2 = torch.rand(50, 4, generator=g), torch.rand(50, 4, generator=g)
    buf = torch.randn(50, 4, generator=g)
    touched = torch.rand(50, generator=g) < 0.4
    args = (0.1, 0.9, 0.99, 1e-15, 1 - 0.9**3, 1 - 0.99**3)
    ref = [t.clone() for t in (p, buf, m1, m2, touched)]
    was, p0 = touched.clone(), p.clone()
    n_ref = adam_rows_reference(*ref, *args)
    n = adam_rows(p.numpy(), buf.numpy(), m1.numpy(), m2.numpy(), touched.numpy(), *args)
    assert n == n_ref > 0
    for a, b in zip((p, buf, m1, m2, touched), ref):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)
    assert not touched.any() and (buf[was] == 0).all() and torch.equal(p[~was], p0[~was])


def test_occupancy_bound_is_never_below_the_density_in_its_cell():
    f = VoxelField(SMALL, AABB, 1)
    with torch.no_grad():
        f.density_grid.normal_(0.0, 3.0)
    res = (7, 5, 3)  # cells not aligned with the 6-ish vertex grid
    bound = f.occupancy_bound(res)
    g = torch.Generator().manual_seed(3)
    lo, hi = torch.tensor(AABB[0], dtype=torch.float32), torch.tensor(AABB[1], dtype=torch.float32)
    x = lo + torch.rand(20000, 3, generator=g) * (hi - lo)
    with torch.no_grad():
        sigma = f.density(x)
    cell = torch.minimum(((x - lo) / (hi - lo) * torch.tensor(res)).long(), torch.tensor(res) - 1)
    b = bound[cell[:, 0], cell[:, 1], cell[:, 2]]
    assert (sigma <= b * (1 + 1e-5)).all()
    # and not vacuous (it takes the corners of voxels reaching past the cell, so it is not tight)
    assert float((sigma / b).max()) > 0.5


def test_an_empty_field_prunes_every_cell_and_a_dense_vertex_keeps_its_cells():
    from geoweather.field.model import OccupancyConfig, OccupancyGrid

    f = VoxelField(SMALL, AABB, 1)
    occ = OccupancyGrid(AABB, OccupancyConfig(max_resolution=10))
    occ.set_bound(f.occupancy_bound(occ.resolution), f.prune_threshold())
    assert not occ.mask.any()  # untrained: alpha_init is below prune_alpha
    occ.set_bound(f.occupancy_bound(occ.resolution), f.prune_threshold(), keep=0.05)
    assert occ.mask.all()  # ... unless a share is kept: nothing was raised, every cell ties
    with torch.no_grad():
        f.density_grid[len(f.density_grid) // 2] = 20.0
    occ.set_bound(f.occupancy_bound(occ.resolution), f.prune_threshold())
    assert 0 < int(occ.mask.sum()) <= 27


def test_upsampling_keeps_the_field_at_the_new_vertices_and_in_checkpoints():
    f = VoxelField(SMALL, AABB, 2)
    with torch.no_grad():
        f.density_grid.normal_()
    f.eval()
    old = f.shape
    new_shape = grid_shape(AABB, SMALL.stages[2])
    lo, hi = torch.tensor(AABB[0], dtype=torch.float32), torch.tensor(AABB[1], dtype=torch.float32)
    axes = [torch.linspace(0, 1, n) for n in new_shape]
    verts = lo + torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3) * (hi - lo)
    with torch.no_grad():
        before = f.density(verts)
        assert f.upsample_to(2) and f.shape == new_shape != old and not f.upsample_to(1)
        after = f.density(verts)
    assert torch.allclose(before, after, rtol=1e-4, atol=1e-7)
    g = VoxelField(SMALL, AABB, 2)
    g.load_state_dict(f.state_dict())
    g.eval()
    assert g.shape == new_shape and int(g.stage) == 2
    with torch.no_grad():
        assert torch.equal(g.density(verts), after)


def test_grid_adam_moves_only_the_vertices_a_step_touched():
    f = VoxelField(SMALL, AABB, 1)
    f.train()
    opt = GridAdam(f, 0.1)
    before = f.density_grid.detach().clone()
    x = torch.tensor([[0.013, 0.021, 0.377]])  # off every vertex plane: 8 corners of nonzero weight
    f.density(x).sum().backward()
    assert opt.step() >= 8
    moved = (f.density_grid.detach() != before)[:, 0]
    assert int(moved.sum()) == 8  # the one point's corners


def test_a_flat_box_gets_at_least_two_vertices_on_its_thin_axis():
    assert grid_shape(np.array([[0, 0, 0], [100.0, 100.0, 0.01]]), 64**3)[2] == 2


@pytest.mark.parametrize("kw", [dict(upsample_at=(5,)), dict(stages=(64, 32)), dict(color="rgb"),
                                dict(color="sh", n_features=4), dict(alpha_init=0.0)])
def test_bad_voxel_config_is_a_one_line_error(kw):
    with pytest.raises(ConfigError) as e:
        replace(SMALL, **kw)
    assert "voxel." in str(e.value) and "\n" not in str(e.value)


def test_a_short_grid_run_learns_more_than_the_mean_colour_and_extracts(box_dir, tmp_path):
    from geoweather.cli import main
    from geoweather.field.train import train, with_model
    from tests.field.conftest import BOX_CONFIG

    vox = VoxelConfig(stages=(16**3, 24**3, 32**3), upsample_at=(30, 60), occupancy_resolution=32, tv_vertices=4096,
                      prune_from_step=16)
    cfg = replace(with_model(BOX_CONFIG, "grid"), voxel=vox, steps=150)
    out = tmp_path / "grid"
    r = train(box_dir, out, cfg, progress=False)
    final = r.history[-1]
    aabb = np.asarray(json.loads((out / "field.json").read_text())["aabb"])
    assert final["grid"] == list(grid_shape(aabb, 32**3))  # upsampled to the last stage
    assert r.psnr_heldout > final["psnr_constant"] + cfg.min_gain_db
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--extract-only", "--mesh-resolution", "64", "--quiet"]) == 0
    assert (out / "mesh.ply").stat().st_size > 0


def test_constant_colour_psnr_is_that_of_the_mean_and_nan_without_pixels():
    from geoweather.field.train import constant_psnr

    t = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    assert constant_psnr(t) == pytest.approx(-10 * np.log10(0.25))
    assert np.isnan(constant_psnr(np.zeros((0, 3))))


def test_pruning_starts_at_a_share_of_a_budget_that_ends_before_prune_from_step():
    """A budget predicted to end before prune_from_step (a loaded 15-minute fox made 137 of 150)
    prunes once prune_from_share of it is done, not before prune_min_step; before that, and
    with neither reached, it does not. A grid opaque in one half only is then pruned to about that half."""
    from geoweather.field.train import build_bundle, prune_due, update_occupancy, with_model
    from tests.field.conftest import BOX_CONFIG

    cfg = replace(SMALL, prune_from_step=150, prune_from_share=0.2, prune_min_step=8)
    assert not prune_due(cfg, 10, 0.19, ends=137) and prune_due(cfg, 10, 0.2, ends=137) and prune_due(cfg, 150, 0.0)
    assert not prune_due(cfg, 7, 0.5, ends=137)  # the measured floor
    assert not prune_due(replace(cfg, prune_from_share=1.0), 149, 0.99, ends=137)
    train_cfg = replace(with_model(BOX_CONFIG, "grid"), voxel=cfg)
    bundle = build_bundle(train_cfg, AABB, 3)
    f, occ = bundle.field, bundle.occupancy
    with torch.no_grad():  # raw density 0 (nearly transparent) but one half along x made opaque
        f.density_grid.view(*f.shape, -1)[: f.shape[0] // 2] = 20.0
    before = occ.mask.clone()
    assert not update_occupancy(bundle, train_cfg, 10, torch.Generator(), done=0.1, ends=137)
    assert torch.equal(occ.mask, before)
    assert update_occupancy(bundle, train_cfg, 10, torch.Generator(), done=0.25, ends=137)
    kept = float(occ.mask[occ.visible].float().mean())
    assert float(before[occ.visible].float().mean()) == 1.0 and 0.3 < kept < 0.8


def test_a_normal_run_prunes_from_prune_from_step_whatever_share_of_it_is_done():
    """A run predicted to reach prune_from_step (the quiet 1.5-minute fox's 269 steps, --steps
    300) prunes from that step, as before the share rule: the share moves only short runs."""
    from geoweather.field.train import TrainConfig, predicted_steps, prune_due

    cfg = replace(SMALL, prune_from_step=150, prune_from_share=0.2, prune_min_step=48)
    assert not prune_due(cfg, 64, 0.43, ends=269) and not prune_due(cfg, 64, 0.21, ends=300)
    assert prune_due(cfg, 150, 0.56, ends=269)
    assert not prune_due(cfg, 32, 0.23, ends=137) and prune_due(cfg, 48, 0.35, ends=137)
    # 137 steps in 15 min: 30 steps in the first 197 s; 300 steps given; neither known yet.
    assert predicted_steps(TrainConfig(steps=None, max_minutes=15.0), 30, 197.0) == pytest.approx(137, abs=0.5)
    assert predicted_steps(TrainConfig(steps=300, max_minutes=None), 30, 1.0) == 300
    assert predicted_steps(TrainConfig(steps=None, max_minutes=15.0), 0, 0.0) == float("inf")


def test_a_resumed_extended_run_that_has_pruned_keeps_pruning(box, tmp_path, monkeypatch):
    """A short grid run prunes by the share; resumed with a longer schedule (which lowers the
    share done and is no longer predicted to end before prune_from_step) it still prunes at every
    occupancy update: the step it started at is in the checkpoint, so its mask does not freeze."""
    from geoweather.field.model import OccupancyGrid
    from geoweather.field.checkpoint import CHECKPOINT_NAME, load_checkpoint
    from geoweather.field.train import train, with_model
    from tests.field.conftest import BOX_CONFIG

    pruned = []
    set_bound = OccupancyGrid.set_bound
    monkeypatch.setattr(OccupancyGrid, "set_bound", lambda self, *a, **k: (pruned.append(1), set_bound(self, *a, **k))[1])
    grid = with_model(BOX_CONFIG, "grid")
    cfg = replace(grid, steps=20, voxel=replace(grid.voxel, prune_from_step=150, prune_from_share=0.2, prune_min_step=8))
    out = tmp_path / "run"
    train(box, out, cfg, progress=False)
    first = load_checkpoint(out / CHECKPOINT_NAME, map_location="cpu")["pruned_from"]
    assert first == 8 and len(pruned) == 2  # steps 8 and 16
    pruned.clear()
    train(box, out, cfg, resume=True, steps=400, until_step=40, progress=False)
    assert len(pruned) == 1  # step 32: 32/400 of the schedule, predicted to end at 400 >= 150
