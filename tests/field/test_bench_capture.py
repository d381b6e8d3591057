"""The capture bench's PSNR-against-time reading (`bench.field.psnr_at`)."""
import pytest

from geoweather.bench.field import psnr_at


def test_psnr_between_points_is_interpolated():
    assert psnr_at([(10.0, 12.0), (20.0, 16.0)], 15.0) == pytest.approx(14.0)


def test_psnr_before_the_first_point_is_unknown_and_after_the_last_is_held():
    curve = [(10.0, 12.0), (20.0, 16.0)]
    assert psnr_at(curve, 5.0) is None
    assert psnr_at(curve, 99.0) == pytest.approx(16.0)


def test_empty_curve_has_no_psnr():
    assert psnr_at([], 1.0) is None


def test_capture_bench_reports_psnr_against_steps(box_dir, monkeypatch):
    """The capture bench (on the box's dataset, at its smoke size) gives each field's held-out
    PSNR after the steps both ran, as well as after the time both had: the one a loaded machine
    does not move."""
    from geoweather.bench.field import CAPTURE_ENV, bench_capture
    from geoweather.bench.registry import BenchContext

    monkeypatch.setenv(CAPTURE_ENV, str(box_dir))
    rows = {r.name: r for r in bench_capture(BenchContext.smoke())}
    for k in ("preset", "grid"):
        row = rows[f"field-capture/{k}_psnr_steps"]
        steps = row.extra["steps"]
        by_time = rows[f"field-capture/{k}_psnr"].extra["curve_s_db"]
        # time_s: the training seconds of those steps (a step count there read as 48000 ms).
        assert row.time_s == pytest.approx(by_time[-1][0], abs=0.01) and row.time_s != steps
        every = max(1, steps // 6)
        assert [s for s, _ in row.extra["curve_step_db"]] == [float(s) for s in range(every, steps + 1, every)]
        assert [db for _, db in row.extra["curve_step_db"]] == [db for _, db in by_time]
        assert row.error == pytest.approx(row.extra["curve_step_db"][-1][1])
        assert row.extra["samples_per_step"] > 0
        assert f"field-capture/{k}_psnr" in rows
    # The grid prunes as `reconstruct --steps n` would: not at all at the smoke size (4 steps,
    # before voxel.prune_min_step), recorded as such.
    assert rows["field-capture/grid_psnr_steps"].extra["pruned_from"] is None


def test_the_capture_benchs_grid_prunes_as_reconstruct_steps_does(box):
    """A planned 20 steps end before voxel.prune_from_step: the bench's grid prunes by the share
    from prune_min_step, as `reconstruct --steps 20` does (it never pruned: done was always 0)."""
    from dataclasses import replace

    from geoweather.bench.field import _CaptureSteps
    from geoweather.field.train import with_model
    from tests.field.conftest import BOX_CONFIG

    grid = with_model(BOX_CONFIG, "grid")
    cfg = replace(grid, voxel=replace(grid.voxel, prune_from_step=150, prune_from_share=0.2, prune_min_step=8))
    run = _CaptureSteps(box, cfg, planned=20)
    for _ in range(20):
        run.step()
    assert run.pruned_from == 8


def test_the_capture_benchs_heldout_psnr_takes_the_pixels_training_takes(tmp_path):
    """Training's held-out PSNR is taken on the pixels that show the scene (`train.scored_pixels`);
    the capture bench's took every pixel, an RGBA capture's transparent black included, so the
    two did not agree on the same field."""
    from dataclasses import replace

    import numpy as np

    from geoweather.bench.field import EVAL_RAYS, _CaptureSteps
    from geoweather.field.train import PRESETS, heldout_scene_rays, split_indices
    from geoweather.io.dataset import load_dataset
    from tests.field.synthetic import write_rgba_box_dataset

    ds = load_dataset(write_rgba_box_dataset(tmp_path / "rgba", n_views=8), alpha="mask")  # the bench's default
    cfg = replace(PRESETS["tiny"], holdout_every=4)
    _, held = split_indices(ds, cfg.holdout_every)
    assert any((~m).any() for m in (ds.masks[i] for i in held))  # the held-out views have transparent pixels
    bench = _CaptureSteps(ds, cfg, planned=1).heldout
    ref = heldout_scene_rays(ds, held, EVAL_RAYS, seed=0)
    assert len(bench) == len(ref) == sum(int(ds.masks[i].sum()) for i in held)
    np.testing.assert_array_equal(bench.target_srgb, ref.target_srgb)
    assert (bench.target_srgb.max(axis=1) > 0).all()  # none of the black under alpha 0
