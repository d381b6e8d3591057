"""Review F18: an RGBA image's transparent pixels are rays the field must leave empty (-ln T
pushed to 0), not pixels left out of training, nor colours to fit."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoweather.field import losses as L
from geoweather.field.pipeline import RayRender


def _render(sigma, delta, ray, n_rays, shell=None):
    from geoweather.field.model import FieldSamples
    from geoweather.field.render import RaySamples

    t1 = torch.cumsum(delta, 0)
    s = RaySamples(ray, t1 - delta, t1, n_rays)
    return RayRender(None, None, torch.zeros(n_rays), s, None, None, FieldSamples(sigma, None, None, None), 0, shell)


def test_the_optical_depth_is_minus_ln_t_through_box_and_shell():
    sigma = torch.tensor([1.0, 2.0, 0.5])
    r = _render(sigma, torch.tensor([0.1, 0.2, 0.4]), torch.tensor([0, 0, 1]), 3, shell=torch.tensor([0.0, 0.7, 0.0]))
    torch.testing.assert_close(r.optical_depth, torch.tensor([0.5, 0.2 + 0.7, 0.0]))
    assert float(L.empty_loss(r.optical_depth)) == pytest.approx((np.log1p(0.5) + np.log1p(0.9)) / 3, rel=1e-6)
    assert float(L.empty_loss(torch.zeros(4))) == 0.0


def test_a_fully_opaque_empty_ray_keeps_a_finite_gradient():
    """T = 0 in float32: -ln(1 - O) would be inf, floored it has no gradient; the summed optical
    depth keeps d tau / d sigma_i = delta_i."""
    sigma = torch.tensor([1e4, 1e4], requires_grad=True)
    r = _render(sigma, torch.tensor([0.1, 0.1]), torch.tensor([0, 0]), 1, shell=torch.tensor([50.0]))
    loss = L.empty_loss(r.optical_depth)
    assert torch.isfinite(loss) and float(loss.detach()) == pytest.approx(np.log1p(2050.0), rel=1e-6)
    loss.backward()
    torch.testing.assert_close(sigma.grad, torch.tensor([0.1, 0.1]) / 2051.0)  # d ln(1 + tau) / d sigma_i
    assert (sigma.grad > 0).all()


def test_empty_loss_of_no_rays_is_zero():
    assert float(L.empty_loss(torch.zeros(0))) == 0.0


def test_total_opacity_multiplies_the_box_and_shell_transmittance():
    o = torch.tensor([0.0, 0.5, 1.0])
    r = RayRender(None, None, o, None, None, None, None, 0, torch.tensor([np.log(2.0), np.log(2.0), 0.0], dtype=torch.float32))
    torch.testing.assert_close(r.total_opacity, torch.tensor([0.5, 0.75, 1.0]))
    assert RayRender(None, None, o, None, None, None, None).total_opacity is o


@pytest.fixture(scope="module")
def rgba_box(tmp_path_factory):
    from geoweather.io.dataset import load_dataset
    from tests.field.synthetic import write_rgba_box_dataset

    folder = write_rgba_box_dataset(tmp_path_factory.mktemp("rgba"), n_views=12)
    return load_dataset(folder, alpha="empty"), load_dataset(folder, alpha="mask")


def test_the_ray_bank_keeps_empty_pixels_and_flags_them(rgba_box, capsys):
    from geoweather.field.train import ray_bank

    empty, masked = rgba_box
    capsys.readouterr()
    idx = list(range(len(empty)))
    a, b = ray_bank(empty, idx, "cpu"), ray_bank(masked, idx, "cpu")
    n_empty = sum(int(e.sum()) for e in empty.empty)
    assert n_empty > 0 and len(a) == len(b) + n_empty == sum(c.width * c.height for c in empty.cameras)
    assert int(a.empty.sum()) == n_empty and b.empty is None
    # A given mask still drops pixels; the flags follow the pixels that are kept.
    m = tuple(np.ones(e.shape, bool) for e in empty.empty)
    m[0][:, :16] = False
    c = ray_bank(replace(empty, masks=m), idx, "cpu")
    assert len(c) == len(a) - 16 * empty.cameras[0].height
    assert int(c.empty.sum()) == n_empty - int(empty.empty[0][:, :16].sum())


def test_an_empty_ray_adds_no_colour_term_and_costs_its_opacity(rgba_box):
    from geoweather.field.train import PRESETS, batch_loss, build_bundle, ray_bank, scene_box

    ds = rgba_box[0]
    cfg = replace(PRESETS["tiny"], samples_per_batch=None)
    idx = list(range(len(ds)))
    bundle = build_bundle(cfg, scene_box(ds, idx), len(idx))
    bank = ray_bank(ds, idx, "cpu")
    flags = bank.empty.numpy()
    sky, seen = np.flatnonzero(flags)[:64], np.flatnonzero(~flags)[:64]
    g = torch.Generator().manual_seed(0)
    _, mixed = batch_loss(bundle, bank.batch(torch.from_numpy(np.concatenate([seen, sky]))), cfg, g)
    _, alone = batch_loss(bundle, bank.batch(torch.from_numpy(seen)), cfg, torch.Generator().manual_seed(0))
    assert mixed["color"] == pytest.approx(alone["color"], rel=1e-5)  # the black under alpha 0 is not fitted
    assert mixed["empty"] > 0 and alone["empty"] == 0.0
    loss, terms = batch_loss(bundle, bank.batch(torch.from_numpy(sky)), cfg, g)  # an untrained field is foggy
    assert terms["color"] == 0.0 and terms["empty"] > 0
    loss.backward()
    # These sky rays leave the box through empty cells; the untrained shell beyond it is opaque
    # (its opacity rounds to 1) and still gets a gradient from the summed optical depth.
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in bundle.outer.parameters())


def test_the_heldout_psnr_scores_only_pixels_that_show_the_scene(rgba_box, capsys):
    """An empty pixel's colour (the black under alpha 0) is no measurement: scored, the held-out
    PSNR of a field that leaves the background empty fell, and a run could be called untrained."""
    from geoweather.field.evaluate import heldout_rays
    from geoweather.field.train import scored_pixels

    ds = rgba_box[0]
    idx = [0, 6]
    keep = scored_pixels(ds, idx)
    cams, codes = [ds.cameras[i] for i in idx], [ds.images.codes[i] for i in idx]
    whole = heldout_rays(cams, codes, 10**9, seed=1)
    kept = heldout_rays(cams, codes, 10**9, seed=1, keep=keep)
    assert len(kept) == sum(int(k.sum()) for k in keep) < len(whole)
    assert (kept.target_srgb.max(axis=1) > 0).all()  # none of the black background
    assert scored_pixels(rgba_box[1], idx) == [m for m in (rgba_box[1].masks[i] for i in idx)]
    same = heldout_rays(cams, codes, 100, seed=1, keep=[None, None])
    torch.testing.assert_close(same.dirs, heldout_rays(cams, codes, 100, seed=1).dirs)  # no keep: the draw as before
    capsys.readouterr()


def test_resume_keeps_the_runs_alpha_and_refuses_another(tmp_path, capsys):
    """A run trained with transparent pixels as masks and resumed without --alpha would have
    switched to empty rays half-way, silently."""
    import json

    from geoweather.cli import main
    from tests.field.synthetic import write_rgba_box_dataset

    folder = write_rgba_box_dataset(tmp_path / "rgba", n_views=4)
    out = tmp_path / "run"
    base = ["reconstruct", str(folder), "--out", str(out), "--preset", "tiny", "--quiet"]
    assert main(base + ["--steps", "2", "--alpha", "mask"]) == 2  # too few steps: stops, keeps the checkpoint
    info = json.loads((out / "field.json").read_text())
    assert info["alpha"] == "mask" and info["empty_pixels"] == 0
    capsys.readouterr()
    assert main(base + ["--resume", "--steps", "3", "--alpha", "empty"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("trained with --alpha mask; leave --alpha out to go on with it, or --overwrite") and "\n" not in err
    assert main(base + ["--resume", "--steps", "3"]) == 2
    assert "trained with --alpha" not in capsys.readouterr().err
    fresh = tmp_path / "fresh"
    assert main(["reconstruct", str(folder), "--out", str(fresh), "--preset", "tiny", "--quiet", "--steps", "2",
                 "--alpha", "empty"]) == 2
    info = json.loads((fresh / "field.json").read_text())
    assert info["alpha"] == "empty" and info["empty_pixels"] > 0
    capsys.readouterr()


def test_a_run_from_before_f18_resumed_with_alpha_empty_keeps_empty_on_the_next_resume(tmp_path, capsys):
    """A run written before F18 records no alpha. Resumed with --alpha empty, field.json went on
    recording none, so the next resume without --alpha read the run as mask and switched half-way
    (the final reader's finding of session 14)."""
    import json

    from geoweather.cli import main
    from tests.field.synthetic import write_rgba_box_dataset

    folder = write_rgba_box_dataset(tmp_path / "rgba", n_views=4)
    out = tmp_path / "run"
    base = ["reconstruct", str(folder), "--out", str(out), "--preset", "tiny", "--quiet"]
    assert main(base + ["--steps", "1", "--alpha", "mask"]) == 2  # too few steps: stops, keeps the checkpoint
    info = json.loads((out / "field.json").read_text())
    del info["alpha"], info["empty_pixels"]  # as a run written before F18
    (out / "field.json").write_text(json.dumps(info))
    capsys.readouterr()
    assert main(base + ["--resume", "--steps", "2", "--alpha", "empty"]) == 2  # nothing recorded: nothing refused
    assert "trained with --alpha" not in capsys.readouterr().err
    info = json.loads((out / "field.json").read_text())
    assert info["alpha"] == "empty" and info["empty_pixels"] > 0
    assert main(base + ["--resume", "--steps", "3", "--alpha", "mask"]) == 2
    assert capsys.readouterr().err.strip().endswith("trained with --alpha empty; leave --alpha out to go on with it, or --overwrite")


def test_the_fog_is_measured_on_the_empty_pixels_a_mask_keeps(rgba_box):
    """An empty pixel that a given mask cuts away is no measurement of the field's fog either
    (it was counted)."""
    from geoweather.field.train import heldout_empty_rays

    ds, idx = rgba_box[0], [0, 6]
    assert len(heldout_empty_rays(ds, idx, 10**9, seed=1)) == sum(int(ds.empty[i].sum()) for i in idx)
    m = tuple(np.ones(e.shape, bool) for e in ds.empty)
    m[0][:, :16] = False
    masked = replace(ds, masks=m)
    kept = sum(int((ds.empty[i] & m[i]).sum()) for i in idx)
    assert 0 < kept < sum(int(ds.empty[i].sum()) for i in idx)
    assert len(heldout_empty_rays(masked, idx, 10**9, seed=1)) == kept
    assert heldout_empty_rays(rgba_box[1], idx, 10**9) is None  # --alpha mask: no empty pixels


def test_held_out_views_without_a_transparent_pixel_log_no_fog_not_nan(rgba_box, tmp_path):
    """An RGBA dataset whose held-out views are opaque everywhere: the fog of their empty pixels
    was the mean of nothing, NaN in every metrics row (and `NaN` is not JSON)."""
    import json

    from geoweather.field.train import PRESETS, heldout_empty_rays, split_indices, train

    ds = rgba_box[0]
    cfg = replace(PRESETS["tiny"], steps=2, min_steps=1, eval_every=2, checkpoint_every=100, eval_rays=64,
                  final_eval_rays=128, rays_per_batch=128)
    _, held = split_indices(ds, cfg.holdout_every)
    opaque = replace(ds, empty=tuple(np.zeros_like(e) if i in held else e for i, e in enumerate(ds.empty)))
    assert held and heldout_empty_rays(opaque, held, 100) is None
    train(opaque, tmp_path / "run", cfg, progress=False)
    rows = [json.loads(x, parse_constant=lambda c: pytest.fail(f"metrics.jsonl holds {c}"))
            for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    scored = [r for r in rows if "psnr_heldout" in r]
    assert scored and not any("heldout_empty_opacity" in r or "heldout_empty_rays" in r for r in scored)


def test_empty_opacity_stops_after_the_chunk_that_passes_max_seconds(rgba_box):
    """Review captures-6: the fog of the held-out empty pixels had no time bound; a trained field
    renders far slower than the one that sized the evaluation."""
    from geoweather.field.evaluate import empty_opacity, heldout_rays
    from geoweather.field.train import PRESETS, build_bundle, scene_box

    ds = rgba_box[0]
    idx = [0, 6]
    bundle = build_bundle(PRESETS["tiny"], scene_box(ds, idx), len(idx))
    rays = heldout_rays([ds.cameras[i] for i in idx], [ds.images.codes[i] for i in idx], 500, seed=0,
                        keep=[ds.empty[i] for i in idx])
    assert len(rays) > 100
    whole, n = empty_opacity(bundle, rays, chunk=64)
    assert n == len(rays) and 0.0 <= whole <= 1.0
    first, n = empty_opacity(bundle, rays, chunk=64, max_seconds=0.0)  # the first chunk always renders
    assert n == 64
    sixty_four, _ = empty_opacity(bundle, rays.head(64), chunk=64)
    assert first == pytest.approx(sixty_four, rel=1e-6)
    assert empty_opacity(bundle, rays.head(0)) == (pytest.approx(float("nan"), nan_ok=True), 0)


def test_the_fog_of_empty_pixels_is_timed_and_bounded_with_the_heldout_psnr(rgba_box, tmp_path, monkeypatch):
    """Review captures-6: `empty_opacity` ran beside `evaluate`, so its time was not in eval_s and
    eval_share did not bound an RGBA run's evaluations, and it had no max_seconds."""
    import json
    import time

    from geoweather.field import evaluate as E
    from geoweather.field.train import PRESETS, train

    real, calls = E.empty_opacity, []

    def slow(bundle, rays, **kw):
        calls.append(kw.get("max_seconds"))
        time.sleep(0.25)
        return real(bundle, rays, **kw)

    monkeypatch.setattr(E, "empty_opacity", slow)
    cfg = replace(PRESETS["tiny"], steps=4, min_steps=1, eval_every=2, checkpoint_every=100, eval_rays=256,
                  final_eval_rays=512, rays_per_batch=256)
    result = train(rgba_box[0], tmp_path / "run", cfg, progress=False)
    assert len(calls) >= 2  # step 2 and the final evaluation
    assert result.eval_seconds >= 0.25 * len(calls)
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    scored = [r for r in rows if "psnr_heldout" in r]
    assert scored and all(0.0 <= r["heldout_empty_opacity"] <= 1.0 and r["heldout_empty_rays"] > 0 for r in scored)
    assert scored[-1].get("final")
    budget = replace(cfg, steps=None, max_minutes=0.02, eval_points=2)
    calls.clear()
    train(rgba_box[0], tmp_path / "timed", budget, progress=False)
    assert calls and all(s is not None and s >= 0.0 for s in calls)  # a --minutes run bounds the fog too


def test_a_dataset_whose_every_pixel_is_masked_out_is_refused_in_one_line(rgba_box):
    """All transparent with --alpha mask (or every mask empty): a ConfigError naming the folder
    and the way out, not torch's 'random_ expects from < to' at the first batch."""
    from geoweather.config import ConfigError
    from geoweather.field.train import ray_bank

    _, masked = rgba_box
    none = tuple(np.zeros(m.shape, bool) for m in masked.masks)
    with pytest.raises(ConfigError, match="no training pixel is left.*--alpha empty") as e:
        ray_bank(replace(masked, masks=none), list(range(len(masked))), "cpu")
    assert "\n" not in str(e.value)
