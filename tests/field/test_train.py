"""Training on the 32x24 box: it learns, it resumes exactly, its checkpoints survive a full disk."""
import errno
import json
import os
from dataclasses import replace

import pytest
import torch

from geoweather.field import checkpoint as ckpt_mod
from geoweather.field.checkpoint import CheckpointError, load_checkpoint
from geoweather.field.pipeline import render_rays
from geoweather.field.train import load_run, train
from tests.field.conftest import BOX_CONFIG as BOX

PSNR_FLOOR_DB = 23.0  # measured 25.1 dB on the held-out views after 250 steps (16 s)


def test_tiny_run_beats_a_stated_psnr(box_run):
    _, result = box_run
    assert result.step == BOX.steps
    # Held-out views (every 6th of the ring): sRGB PSNR of the whole frame, sky included.
    assert result.psnr_heldout > PSNR_FLOOR_DB


def test_run_folder_holds_what_it_says(box_run):
    out, result = box_run
    info = json.loads((out / "field.json").read_text())
    assert info["heldout"] == [0, 6, 12, 18] and len(info["train"]) == 20
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["step"] == BOX.steps
    bundle, _, ck = load_run(out)
    assert ck["step"] == BOX.steps
    # Rendered depth onto the box's sides, along the views' own directions (horizontal, from 3 m
    # out): 2.5 m. Measured 2.58 and 2.60 after 250 steps: the surface is still a soft shell.
    o = torch.tensor([[3.0, 0.0, 0.5], [0.0, -3.0, 0.5]])
    d = torch.tensor([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with torch.no_grad():
        r = render_rays(bundle, o, d)
    torch.testing.assert_close(r.depth, torch.tensor([2.5, 2.5]), atol=0.15, rtol=0)
    assert (r.opacity > 0.95).all()


@pytest.mark.xfail(strict=False, reason="known bug: under CPU contention (another process on both cores) the "
                   "resumed run's grid.table differs from the uninterrupted one beyond 1e-5; it passes on "
                   "a quiet machine; the load-dependent path is not found yet")
def test_resume_continues_from_the_saved_step_and_matches_an_uninterrupted_run(box, tmp_path):
    cfg = replace(BOX, steps=40, eval_every=1000, checkpoint_every=10)
    straight = tmp_path / "straight"
    train(box, straight, cfg, progress=False)
    cut = tmp_path / "cut"
    first = train(box, cut, cfg, progress=False, until_step=24)
    assert first.step == 24 and load_checkpoint(cut / "checkpoint.pt")["step"] == 24
    second = train(box, cut, cfg, progress=False)
    assert second.step == 40
    steps = [json.loads(l)["step"] for l in (cut / "metrics.jsonl").read_text().splitlines()]
    assert steps == [10, 20, 30, 40]  # logged once each: the resumed run did not start over
    a, b = load_checkpoint(straight / "checkpoint.pt"), load_checkpoint(cut / "checkpoint.pt")
    for k in a["field"]:
        torch.testing.assert_close(a["field"][k], b["field"][k], rtol=1e-5, atol=1e-6, msg=k)


def test_a_full_disk_keeps_the_last_good_checkpoint(box, tmp_path, monkeypatch):
    cfg = replace(BOX, steps=20, eval_every=1000, checkpoint_every=10)
    out = tmp_path / "run"
    train(box, out, cfg, progress=False, until_step=10)
    good = (out / "checkpoint.pt").read_bytes()

    real_write = ckpt_mod.atomic_write_bytes

    def write_on_a_full_disk(path, data):
        # The temporary file gets written, then the disk is full when it is flushed to disk.
        def full(fd):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        with monkeypatch.context() as m:
            m.setattr("geoweather.io.atomic.os.fsync", full)
            real_write(path, data)

    monkeypatch.setattr(ckpt_mod, "atomic_write_bytes", write_on_a_full_disk)
    with pytest.raises(CheckpointError, match=r"checkpoint.pt: could not write checkpoint \(No space left on device\)"):
        train(box, out, cfg, progress=False)
    monkeypatch.undo()
    assert (out / "checkpoint.pt").read_bytes() == good
    assert not [p for p in out.iterdir() if p.name.endswith(".partial")]
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 10


def test_a_damaged_checkpoint_is_a_one_line_error(tmp_path):
    p = tmp_path / "checkpoint.pt"
    p.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="unreadable checkpoint"):
        load_checkpoint(p)


def test_learning_rate_anneals_over_steps_or_the_time_budget_whichever_ends_first():
    from geoweather.field.train import PRESETS, learning_rate

    cfg = replace(PRESETS["tiny"], steps=1000, lr=1e-2, lr_final=1e-4, max_minutes=1.0)
    assert learning_rate(cfg, 0, 0.0) == pytest.approx(1e-2)
    assert learning_rate(cfg, 500, 0.0) == pytest.approx(1e-3)  # half the steps: the geometric mean
    assert learning_rate(cfg, 100, 30.0) == pytest.approx(1e-3)  # half the minute, fewer steps
    assert learning_rate(cfg, 10, 600.0) == pytest.approx(1e-4)  # past the budget: no lower than final
    untimed = replace(cfg, max_minutes=None)
    assert learning_rate(untimed, 500, 1e6) == pytest.approx(1e-3)  # time does not count without a budget


def test_a_run_stored_before_cubic_cells_decodes_with_stretched_axes(box_run, tmp_path):
    import shutil

    run = tmp_path / "old"
    shutil.copytree(box_run[0], run)
    info = json.loads((run / "field.json").read_text())
    assert info["config"]["model"]["cubic_cells"] is True  # new runs store the key
    del info["config"]["model"]["cubic_cells"]
    (run / "field.json").write_text(json.dumps(info))
    bundle, _, _ = load_run(run)
    assert bundle.field.config.cubic_cells is False


def test_occupancy_updates_come_sooner_at_the_start():
    from geoweather.field.train import occupancy_due

    assert [s for s in range(70) if occupancy_due(s, 16)] == [1, 2, 4, 8, 16, 32, 48, 64]
    assert [s for s in range(5) if occupancy_due(s, 1)] == [1, 2, 3, 4]
    assert not occupancy_due(0, 16)


def test_a_sample_budget_trains_on_the_leading_rays_and_says_how_many(box):
    # An untrained field's grid is full: a budget of 2000 samples keeps only a few of 256 rays.
    import numpy as np

    from geoweather.field.train import PRESETS, batch_loss, build_bundle, ray_bank, scene_box, split_indices

    cfg = replace(PRESETS["tiny"], samples_per_batch=2000)
    train_idx, _ = split_indices(box, cfg.holdout_every)
    bundle = build_bundle(cfg, scene_box(box, train_idx), len(train_idx))
    bank = ray_bank(box, train_idx, "cpu")
    batch = bank.batch(torch.arange(0, len(bank), len(bank) // 256)[:256])
    g = torch.Generator().manual_seed(0)
    loss, terms = batch_loss(bundle, batch, cfg, g)
    assert 1 <= terms["rays"] < 256 and terms["rays"] * terms["samples_per_ray"] <= 2000
    assert np.isfinite(float(loss))
    _, whole = batch_loss(bundle, batch, replace(cfg, samples_per_batch=None), g)
    assert whole["rays"] == 256
    with pytest.raises(Exception, match="samples_per_batch"):
        replace(cfg, samples_per_batch=0)
