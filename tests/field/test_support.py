"""The training cameras' frustum support and the near-camera term built on it."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.field.losses import LossWeights, color_mse, near_camera_loss, near_camera_region, surface_distance
from geoweather.field.render import RaySamples, accumulate, composite
from geoweather.field.support import frustum_support, frustum_support_reference, grid_cells

BOX = np.array([[-1.0, -1.0, -0.5], [1.0, 1.0, 1.0]])


def _ring(n=6, radius=3.0):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        cams.append(Camera.look_at(eye=(radius * np.cos(a), radius * np.sin(a), 0.8), target=(0.0, 0.0, 0.2),
                                   width=40, height=30, fov_y_deg=50.0))
    return cams


def test_the_grid_holds_the_reference_and_misses_it_only_near_a_frustum_side():
    cams = _ring()
    pts = np.random.default_rng(0).uniform(BOX[0], BOX[1], (4000, 3))
    ref = frustum_support_reference(cams, pts)
    ref_share, ref_near = ref.share, ref.nearest_m
    wrong = []
    for cells in (16, 64):
        sup = frustum_support(cams, BOX, cells=cells)
        at = sup.at(torch.tensor(pts, dtype=torch.float32))
        share, near = at.share.numpy(), at.nearest_m.numpy()
        cell = float(sup.cell_m.max())
        # The nearest-camera distance moves by at most the distance to the cell centre.
        assert np.all(np.abs(near - ref_near) <= 0.5 * np.sqrt(3) * cell + 1e-5)
        wrong.append(np.mean(np.abs(share - ref_share) > 1e-6))
    assert wrong[1] < wrong[0] and wrong[1] < 0.05
    # At the cell centres themselves the grid is the reference.
    sup = frustum_support(cams, BOX, cells=8)
    res = grid_cells(BOX, 8)
    axes = [BOX[0, k] + (np.arange(res[k]) + 0.5) * float(sup.cell_m[k]) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_allclose(sup.share.numpy().reshape(-1), frustum_support_reference(cams, centres).share, atol=1e-7)


def test_a_point_behind_every_camera_is_in_no_frustum_and_the_target_in_all():
    cams = _ring()
    ref = frustum_support_reference(cams, np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 40.0]]))
    assert ref.share.tolist() == [1.0, 0.0]
    assert ref.nearest_m[0] == pytest.approx(np.hypot(3.0, 0.6))


def test_a_box_without_volume_and_no_cameras_are_one_line_errors():
    with pytest.raises(ConfigError, match="no volume"):
        frustum_support(_ring(), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0]]), cells=8)
    with pytest.raises(ConfigError, match="no cameras"):
        frustum_support_reference([], np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="cells"):
        frustum_support(_ring(), BOX, cells=0)


def test_the_near_camera_loss_is_the_weight_in_the_region():
    s = RaySamples(torch.tensor([0, 0, 0, 1, 1]), torch.tensor([0.0, 1, 2, 0, 1]), torch.tensor([1.0, 2, 3, 1, 2]), 2)
    w = torch.tensor([0.2, 0.5, 0.3, 0.6, 0.1])
    region = torch.tensor([True, False, True, False, False])
    assert float(near_camera_loss(w, s, region)) == pytest.approx((0.2 + 0.3 + 0.0) / 2)
    assert float(near_camera_loss(w, s, torch.zeros(5, dtype=torch.bool))) == 0.0
    empty = RaySamples(torch.zeros(0, dtype=torch.long), torch.zeros(0), torch.zeros(0), 0)
    assert float(near_camera_loss(torch.zeros(0), empty, torch.zeros(0, dtype=torch.bool))) == 0.0


def test_the_near_camera_gradient_thins_the_region_and_leaves_the_surface_behind_alone():
    # One ray: a sheet (samples 0-1, in the region) in front of a surface (samples 3-4, outside).
    s = RaySamples(torch.zeros(5, dtype=torch.long), torch.arange(5.0) * 0.2, torch.arange(1.0, 6.0) * 0.2, 1)
    sigma = torch.tensor([2.0, 2.0, 0.0, 30.0, 30.0], requires_grad=True)
    region = torch.tensor([True, True, False, False, False])
    near_camera_loss(composite(sigma, s, torch.tensor([1.0])).weights, s, region).backward()
    assert (sigma.grad[:2] > 0).all()  # descent lowers the sheet's density
    assert (sigma.grad[3:] == 0).all()


def _fit_planted_sheet(weight, steps=60):
    """Fit 8 rays of 20 samples (t in [0, 2], 0.1 apart) whose pixels all show the surface colour.
    Every ray holds a surface at samples 14-15; rays 0-3 also hold a planted sheet at samples 4-5
    with the surface's own colour, so the colour cannot tell it from the surface (the few-view
    ambiguity a near-camera sheet lives on). Empty samples carry another colour. The region is
    samples 2-9: samples 0-1, nearer the camera, lie outside it. Returns the per-ray weight of the
    sheet, of the surface, and of samples 0-1 (an occluder the term could grow in front)."""
    rays, n = 8, 20
    ray = torch.arange(rays).repeat_interleave(n)
    k = torch.arange(n).repeat(rays)
    t0 = k * 0.1
    s = RaySamples(ray, t0.float(), (t0 + 0.1).float(), rays)
    surface, sheet = (k == 14) | (k == 15), ((k == 4) | (k == 5)) & (ray < 4)
    target = torch.tensor([0.6, 0.4, 0.2])
    colours = torch.tensor([0.05, 0.9, 0.9]).repeat(rays * n, 1)
    colours[surface | sheet] = target
    raw = torch.full((rays * n,), -4.0)
    raw[surface], raw[sheet] = 3.5, 3.0
    raw.requires_grad_(True)
    region = (k >= 2) & (k < 10)
    opt = torch.optim.Adam([raw], lr=0.1)
    for _ in range(steps):
        comp = composite(torch.nn.functional.softplus(raw), s, torch.full((rays,), 2.0))
        rgb = accumulate(comp.weights, colours, s)
        loss = color_mse(rgb, target.expand(rays, 3)) + weight * near_camera_loss(comp.weights, s, region)
        opt.zero_grad()
        loss.backward()
        opt.step()
    w = comp.weights.detach()
    per_ray = lambda m: torch.zeros(rays).index_add_(0, ray[m], w[m])  # noqa: E731
    return per_ray((k == 4) | (k == 5)), per_ray(surface), per_ray(k < 2)


def test_training_with_the_term_removes_a_planted_near_camera_sheet_and_keeps_the_surface_behind():
    sheet0, surface0, _ = _fit_planted_sheet(0.0)
    sheet, surface, front = _fit_planted_sheet(0.1)
    # Without the term the colour keeps the sheet: it shows the right colour.
    assert (sheet0[:4] > 0.5).all()
    # With it, the same steps thin the sheet, the surface behind takes its pixels as on the clean
    # rays 4-7, and nothing grows in front of the region (samples 0-1 stay empty).
    assert (sheet[:4] < 0.05).all()
    assert torch.allclose(surface[:4], surface[4:], atol=0.05) and (surface[:4] > surface0[:4] + 0.4).all()
    assert (front < 0.01).all()


def test_the_region_needs_both_few_frustums_and_a_near_camera():
    share = torch.tensor([0.1, 0.1, 0.5, 0.5])
    near = torch.tensor([0.3, 0.9, 0.3, 0.9])
    assert near_camera_region(share, near, 1.0, min_share=0.25, ratio=0.6).tolist() == [True, False, False, False]


def test_the_surface_distance_leaves_out_rays_that_never_turn_opaque():
    assert surface_distance(torch.tensor([float("inf")] * 3)) is None
    assert surface_distance(torch.tensor([1.0, float("inf"), 3.0, 2.0])) == pytest.approx(2.0)


@pytest.mark.parametrize("kw, name", [({"near_camera": -1.0}, "near_camera"), ({"near_camera_share": 0.0}, "near_camera_share"),
                                      ({"near_camera_share": 1.5}, "near_camera_share"), ({"near_camera_ratio": 0.0}, "near_camera_ratio"),
                                      ({"near_camera_cells": 0}, "near_camera_cells")])
def test_a_bad_near_camera_setting_is_a_one_line_error(kw, name):
    with pytest.raises(ConfigError, match=f"losses.{name}"):
        LossWeights(**kw)


def test_the_term_without_its_support_is_refused(box):
    from geoweather.field.train import PRESETS, batch_loss, build_bundle, ray_bank, scene_box, split_indices

    cfg = replace(PRESETS["tiny"], losses=replace(PRESETS["tiny"].losses, near_camera=0.1))
    train_idx, _ = split_indices(box, cfg.holdout_every)
    bundle = build_bundle(cfg, scene_box(box, train_idx), len(train_idx))
    batch = ray_bank(box, train_idx, "cpu").batch(torch.arange(64))
    with pytest.raises(ConfigError, match="near_camera"):
        batch_loss(bundle, batch, cfg, torch.Generator().manual_seed(0))


def test_a_run_resumed_with_the_term_trains_it_logs_it_and_records_it(box_run, box_dir, tmp_path):
    import shutil

    from geoweather.field.train import train

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    before = box_run[1].step
    result = train(box_dir, run, progress=False, steps=before + 5, loss_changes={"near_camera": 0.1})
    assert result.step == before + 5
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert "near_camera" in rows[-1] and np.isfinite(rows[-1]["near_camera"])
    assert json.loads((run / "field.json").read_text())["config"]["losses"]["near_camera"] == 0.1
    with pytest.raises(ConfigError, match="losses.no_such"):
        train(box_dir, run, progress=False, loss_changes={"no_such": 1.0})


def test_a_bad_near_camera_flag_exits_2_with_one_line(box_dir, tmp_path, capsys):
    from geoweather.cli import main

    assert main(["reconstruct", str(box_dir), "--out", str(tmp_path / "r"), "--near-camera", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--near-camera" in err[0]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("share, nearest_m, inside", [(0.0, 0.0, True), (0.0, 1e3, False), (1.0, 0.0, False)])
def test_batch_loss_prices_the_weight_of_samples_in_the_region_and_only_there(box_run, box, share, nearest_m, inside):
    # A trained field (its rays opaque at the box and the ground) read through a support grid that
    # puts every sample in the region, or fails it on one side (share or distance): the term is
    # then the rays' whole opacity, or zero.
    from geoweather.field.support import FrustumSupport
    from geoweather.field.train import batch_loss, load_run, ray_bank, run_config, read_run_info

    run = box_run[0]
    bundle, info, _ = load_run(run)
    cfg = run_config(read_run_info(run), run)
    cfg = replace(cfg, losses=replace(cfg.losses, near_camera=1.0))
    aabb = bundle.aabb.cpu()
    sup = FrustumSupport(torch.full((2, 2, 2), share), torch.full((2, 2, 2), nearest_m), aabb[0], (aabb[1] - aabb[0]) / 2)
    batch = ray_bank(box, info["train"], "cpu").batch(torch.arange(0, 4000, 16))
    _, terms = batch_loss(bundle, batch, replace(cfg, early_stop=0.0), torch.Generator().manual_seed(0), support=sup)
    if inside:
        from geoweather.field.pipeline import render_rays

        with torch.no_grad():
            opacity = render_rays(bundle, batch.origins, batch.dirs, image=batch.image, jitter=True, early_stop=0.0,
                                  generator=torch.Generator().manual_seed(0), sample_budget=cfg.samples_per_batch).opacity.mean()
        assert terms["near_camera"] == pytest.approx(float(opacity), rel=1e-4) and terms["near_camera"] > 0.05
    else:
        assert terms["near_camera"] == 0.0
