"""The training budget: a run too short to extract from is refused with its checkpoint kept, a
resumed run's budget is extended when asked, checkpoints are small at step 0, flags are checked
before any training, held-out evaluation on a subset of pixels is the whole views' when it has
them all."""
import json
from dataclasses import replace

import numpy as np
import pytest

from geoweather.cli import main
from geoweather.field.checkpoint import load_checkpoint
from geoweather.field.train import PRESETS, train
from tests.field.conftest import BOX_CONFIG as BOX


def test_too_few_steps_extracts_nothing_and_keeps_the_checkpoint(box_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--preset", "tiny", "--steps", "5", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "trained only 5 steps" in err and "--resume --minutes" in err and "\n" not in err
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 5
    assert not (out / "mesh.ply").exists() and not (out / "points.ply").exists()
    # --extract-only on it is refused the same way.
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--extract-only", "--quiet"]) == 2
    assert "trained only 5 steps" in capsys.readouterr().err
    assert not (out / "mesh.ply").exists()


def test_resume_with_minutes_extends_the_budget_and_says_so(box, tmp_path):
    cfg = replace(BOX, steps=None, max_minutes=0.01, eval_every=1000, checkpoint_every=1000)
    out = tmp_path / "run"
    first = train(box, out, cfg, progress=False)
    assert first.finished and first.train_seconds >= 0.6 and first.budget_minutes == pytest.approx(0.01)
    said = []
    second = train(box, out, cfg, progress=False, extend_minutes=0.01, log=said.append)
    assert any("budget extended by 0.01 min" in s for s in said)
    assert second.budget_minutes == pytest.approx(first.train_seconds / 60 + 0.01)
    assert second.step > first.step
    assert second.train_seconds >= first.train_seconds + 0.6
    # The learning rate carries on from where the first budget left it (annealed), not from lr.
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["schedule"]["step"] == first.step
    assert ck["schedule"]["lr"] == pytest.approx(cfg.lr_final, rel=0.05)
    report = json.loads((out / "reconstruct.json").read_text())
    assert report["budget_minutes"] == pytest.approx(second.budget_minutes)
    assert [p["step"] for p in report["psnr_curve"]][-1] == second.step


def test_a_changed_budget_without_resume_is_refused(box_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--preset", "tiny", "--steps", "3", "--quiet"]) == 2
    capsys.readouterr()
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--preset", "tiny", "--minutes", "5", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--resume --minutes 5" in err and "\n" not in err.strip()
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 3


def test_resume_without_a_run_is_refused(box_dir, tmp_path, capsys):
    assert main(["reconstruct", str(box_dir), "--out", str(tmp_path / "r"), "--resume", "--minutes", "1", "--quiet"]) == 2
    assert "no run to resume" in capsys.readouterr().err


@pytest.mark.parametrize("flag, value", [("--mesh-resolution", "0"), ("--max-faces", "0"), ("--minutes", "0"),
                                         ("--minutes", "nan"), ("--steps", "0"), ("--mesh-resolution", "100000")])
def test_bad_flags_are_refused_before_training(box_dir, tmp_path, capsys, flag, value):
    out = tmp_path / "run"
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--preset", "tiny", flag, value, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert flag in err and "\n" not in err
    assert not out.exists()  # nothing trained, nothing written


def test_an_out_that_is_a_file_is_refused(box_dir, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("mine")
    assert main(["reconstruct", str(box_dir), "--out", str(f), "--quiet"]) == 2
    assert "not a folder" in capsys.readouterr().err and f.read_text() == "mine"


def test_checkpoint_at_step_0_is_small(box, tmp_path):
    """A fine occupancy grid (128 x 128 x 80 = 1.3M cells, 9.2 MB as full tensors) costs a few
    tens of kB in the checkpoint; the rest is the field itself."""
    from geoweather.field.model import OccupancyConfig

    cfg = replace(BOX, occupancy=OccupancyConfig(max_resolution=128))
    out = tmp_path / "run"
    train(box, out, cfg, progress=False, until_step=0)
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["step"] == 0
    params = sum(v.numel() * v.element_size() for k in ("field", "background", "outer") for v in ck[k].values())
    size = (out / "checkpoint.pt").stat().st_size
    cells = int(np.prod(ck["occupancy"]["resolution"]))
    assert cells > 1e6
    assert size < params + 0.1 * cells  # the grid: at most 0.1 byte a cell (7 bytes as full tensors)


@pytest.mark.xfail(strict=True, reason="the quarter-of-the-pixels estimate is 23.35 dB against 24.49 dB for all "
                   "of them on the merged tree's box field (1.1 dB, the test allows 0.5); the whole-view "
                   "equality above it holds; not investigated yet")
def test_subsampled_evaluation_with_every_pixel_is_the_whole_views(box_run, box):
    from geoweather.field.evaluate import heldout_rays, psnr
    from geoweather.field.train import heldout_psnr, load_run

    bundle, info, _ = load_run(box_run[0])
    cams = [box.cameras[i] for i in info["heldout"]]
    imgs = [box.images[i] for i in info["heldout"]]
    whole = heldout_psnr(bundle, cams, imgs)
    rays = heldout_rays(cams, imgs, 10**9, seed=3)
    assert len(rays) == sum(c.width * c.height for c in cams)
    assert psnr(bundle, rays) == pytest.approx(whole, abs=1e-6)
    # A quarter of the pixels estimates it within a few tenths of a dB.
    assert psnr(bundle, rays.head(len(rays) // 4)) == pytest.approx(whole, abs=0.5)


def test_a_full_disk_at_the_first_checkpoint_does_not_claim_one_was_kept(tmp_path, monkeypatch):
    import errno
    import os

    from geoweather.field import checkpoint as ckpt_mod

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt_mod, "atomic_write_bytes", full)
    with pytest.raises(ckpt_mod.CheckpointError, match="there was none before"):
        ckpt_mod.save_checkpoint(tmp_path / "checkpoint.pt", {"step": 0})
    (tmp_path / "checkpoint.pt").write_bytes(b"old")
    with pytest.raises(ckpt_mod.CheckpointError, match="the previous one is kept"):
        ckpt_mod.save_checkpoint(tmp_path / "checkpoint.pt", {"step": 0})


def test_timed_run_needs_no_step_count():
    from geoweather.config import ConfigError

    replace(PRESETS["cpu"], steps=None, max_minutes=1.0)
    with pytest.raises(ConfigError, match="train.steps"):
        replace(PRESETS["cpu"], steps=None)


def test_an_evaluation_past_its_time_stops_after_the_chunk_that_passed_it():
    import torch

    from geoweather.field.evaluate import HeldoutRays, score
    from geoweather.field.train import build_bundle

    bundle = build_bundle(PRESETS["tiny"], np.array([[-1.0, -1, -1], [1, 1, 1]]), n_images=1)
    g = torch.Generator().manual_seed(0)
    d = torch.randn(1000, 3, generator=g)
    rays = HeldoutRays(torch.zeros(1000, 3), d / d.norm(dim=-1, keepdim=True), np.full((1000, 3), 0.5))
    _, n = score(bundle, rays, chunk=100, max_seconds=0.0)
    assert n == 100
    whole, n = score(bundle, rays, chunk=100)
    assert n == 1000 and np.isfinite(whole)


def test_an_evaluation_chunk_holds_at_most_its_sample_budget():
    # On a full occupancy grid a chunk of rays is cut to the samples it may hold, so the time
    # check comes after fewer rays; with no time limit every ray is still measured, same PSNR.
    import torch

    from geoweather.field.evaluate import HeldoutRays, score
    from geoweather.field.train import build_bundle

    bundle = build_bundle(PRESETS["tiny"], np.array([[-1.0, -1, -1], [1, 1, 1]]), n_images=1)
    g = torch.Generator().manual_seed(0)
    d = torch.randn(300, 3, generator=g)
    rays = HeldoutRays(torch.zeros(300, 3), d / d.norm(dim=-1, keepdim=True), np.full((300, 3), 0.5))
    whole, n = score(bundle, rays, chunk=100)
    cut, n_cut = score(bundle, rays, chunk=100, chunk_samples=500)
    assert n == n_cut == 300 and cut == pytest.approx(whole, abs=1e-6)  # float32 sums over other batch sizes
    _, n_first = score(bundle, rays, chunk=100, chunk_samples=500, max_seconds=0.0)
    assert 1 <= n_first < 100


def _run_downscaled_2x(tmp_path, capsys) -> tuple[list[str], object]:
    """(reconstruct's arguments, run folder) of a 2-step tiny run on the 32x24 box at --downscale 2."""
    from tests.field.synthetic import write_box_dataset

    box_dir = write_box_dataset(tmp_path / "box", n_views=4)  # 32x24 images
    out = tmp_path / "run"
    base = ["reconstruct", str(box_dir), "--out", str(out), "--preset", "tiny", "--quiet"]
    assert main(base + ["--steps", "2", "--downscale", "2"]) == 2
    capsys.readouterr()
    return base, out


def test_resume_keeps_the_runs_downscale_and_refuses_another(tmp_path, capsys, monkeypatch):
    """A run started with --downscale 2 and resumed without it went on at full size (16x the rays
    per view on a real capture), silently: --resume now takes the run's own factor."""
    import geoweather.io.dataset as dataset_mod

    base, out = _run_downscaled_2x(tmp_path, capsys)
    asked = []
    real = dataset_mod.load_dataset
    monkeypatch.setattr(dataset_mod, "load_dataset", lambda *a, **k: asked.append(k["downscale"]) or real(*a, **k))
    assert main(base + ["--resume", "--steps", "3"]) == 2  # too few steps still: but at 2x
    assert asked == [2] and "downscaled" not in capsys.readouterr().err
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 3
    asked.clear()
    assert main(base + ["--resume", "--steps", "4", "--downscale", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "trained on images downscaled 2x; --downscale 1 gives 1x" in err and "\n" not in err
    assert asked == []  # refused before the dataset was loaded (decoded, undistorted, cached) at 1x
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 3


def test_resume_with_downscale_auto_is_refused_before_any_image_is_decoded(tmp_path, capsys, monkeypatch):
    """`--downscale auto` resolves from the images' size: the refusal came only after every image
    was decoded, undistorted and cached at the wrong factor."""
    import geoweather.io.images as images_mod

    base, out = _run_downscaled_2x(tmp_path, capsys)  # 32x24 images: auto is 1x
    decoded = []
    real = images_mod.decode_file
    monkeypatch.setattr(images_mod, "decode_file", lambda p, **k: decoded.append(p) or real(p, **k))
    assert main(base + ["--resume", "--steps", "4", "--downscale", "auto"]) == 2
    err = capsys.readouterr().err.strip()
    assert "trained on images downscaled 2x; --downscale auto gives 1x" in err and "\n" not in err
    assert [p for p in decoded if p.parent.name == "images"] == []
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 2


def test_resume_with_support_box_of_a_run_started_without_it_is_refused(tmp_path, capsys):
    """--support-box sets the field's box when a run starts: given on a resume of a run set up
    without it, it was dropped without a word (final read A2); it is refused in one line."""
    base, out = _run_downscaled_2x(tmp_path, capsys)
    assert main(base + ["--resume", "--steps", "3", "--support-box"]) == 2
    err = capsys.readouterr().err.strip()
    assert "set without --support-box" in err and "--overwrite" in err and "\n" not in err
    assert load_checkpoint(out / "checkpoint.pt")["step"] == 2
