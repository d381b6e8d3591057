import numpy as np
import pytest

from geoweather.bench.cli import format_table, run_bench


def test_fog_entry_reports_analytic_against_quadrature():
    res = {r.name: r for r in run_bench(only=["fog"], quick=True, repeats=1)}
    # Midpoint quadrature converges to the closed form: more steps, smaller error.
    assert res["fog/quadrature_8"].error > res["fog/quadrature_64"].error > res["fog/quadrature_1024"].error
    # ... at midpoint's second order (16x the steps, ~256x smaller), so the limit is the closed form.
    assert res["fog/quadrature_64"].error / res["fog/quadrature_1024"].error > 100
    assert res["fog/analytic"].error < 1e-4
    assert "fog/analytic" in format_table(list(res.values()))


def test_flood_entry_reports_the_interface_against_its_embree_floor():
    from geoweather.bench.flood import bench_flooded_frame
    from geoweather.bench.registry import BenchContext

    rows = {r.name: r for r in bench_flooded_frame(BenchContext(quick=True, repeats=1, width=96, height=54))}
    row = rows["flood/interface/default_96x54"]
    # measured, not asserted: the interface's time, the floor of its own rays, their ratio
    assert row.time_s > 0 and row.extra["embree_floor_ms"] > 0 and row.extra["rays"] > 0
    assert row.extra["over_floor"] == row.time_s * 1e3 / row.extra["embree_floor_ms"]
    assert "over_floor" in format_table(list(rows.values()))


def test_interface_scale_rows_measure_the_full_rate_frame_and_scale_two_against_the_reference():
    """Review L4: the rows run, scale 2 is near the full-rate frame and its ray ratio is its own
    rays over the full rate's, and the reference's cost is recorded."""
    from geoweather.bench.flood import bench_interface_scale
    from geoweather.bench.registry import BenchContext

    rows = {r.name: r for r in bench_interface_scale(BenchContext(quick=True, repeats=1, width=48, height=27))}
    full = rows["flood/interface_scale/full_rate"]
    (coarse,) = [r for n, r in rows.items() if n != "flood/interface_scale/full_rate"]
    assert coarse.extra["rays_vs_full_rate"] == coarse.extra["rays"] / full.extra["rays"]
    assert coarse.extra["interface_scale"] == 2 and 0.0 < coarse.extra["rel_rmse_vs_full_rate"] < 0.1
    assert 0.0 < full.error < 0.2 and coarse.extra["rays"] > 0
    assert 0.0 < full.extra["reference_s"] < 60.0


def test_ripple_profile_smoke_rows_show_rings_and_converge_at_the_smoke_repeats():
    """The smoke run's ripple rows measure rings (the box's water shows none, so the unfiltered
    points stand in), each configuration timed the context's repeats, min and median."""
    from geoweather.bench.flood import bench_ripple_profile
    from geoweather.bench.registry import BenchContext

    rows = {r.name: r for r in bench_ripple_profile(BenchContext.smoke(repeats=1))}
    err = [rows[f"flood/ripple_profile/unfiltered/samples{n}"].error for n in (256, 1024, 4096)]
    assert err[0] > 10 * err[1] > 100 * err[2] > 0 and err[2] < 2e-4  # rings shown; samples^-2; the stated bound
    for r in rows.values():
        assert r.extra["shown"] > 0 and r.extra["repeats"] == 1 and 0 < r.extra["min_s"] <= r.time_s


def test_ripple_profile_case_showing_no_ring_is_its_error_row_and_the_other_rows_are_kept():
    """The box's water at 32 x 18 shows no ring: `water` is an error row (its group marked failed),
    the `unfiltered` rows measured before it are kept."""
    from geoweather.bench.flood import bench_ripple_profile
    from geoweather.bench.registry import QUICK_SCENE, BenchContext

    rows = {r.name: r for r in bench_ripple_profile(BenchContext(repeats=1, width=32, height=18, scene_source=QUICK_SCENE))}
    assert "no point" in rows["flood/ripple_profile/water/error"].extra["failed"]
    assert not any(n.startswith("flood/ripple_profile/water/") and not n.endswith("/error") for n in rows)
    assert rows["flood/ripple_profile/unfiltered/samples4096"].error < 2e-4


def test_demo_frame_entry_reports_its_floor_from_the_rays_it_casts():
    from geoweather.bench.core import bench_demo_frame
    from geoweather.bench.registry import BenchContext

    (row,) = bench_demo_frame(BenchContext(quick=True, repeats=1, width=48, height=27))
    assert row.name == "frame/demo_fog_48x27"
    assert row.extra["rays"]["primary"] == 48 * 27 and row.extra["rays"]["shadow"] > 0
    assert row.extra["frame_over_floor"] == row.time_s * 1e3 / row.extra["embree_floor_ms"]


def test_recorded_rays_are_the_frames_own_primary_and_shadow_batches():
    """The floor re-casts what the frame cast: W x H primary rays, then one shadow ray for each
    primary hit that faces the sun, each batch with the tmax it was cast with."""
    import numpy as np

    from geoweather.bench.floor import embree_floor_s, recorded_rays
    from geoweather.bench.registry import BenchContext
    from geoweather.render.tracer import Tracer

    ctx = BenchContext(quick=True, repeats=1, width=48, height=27)
    cam = ctx.demo_cameras(8)[2]
    tracer = Tracer(ctx.street, [])
    calls = recorded_rays(tracer, cam)
    kinds = [k for k, *_ in calls]
    assert kinds[0] == "intersect" and len(calls[0][2]) == 48 * 27
    o, d = cam.rays()
    hits = ctx.street.caster.intersect(o, d.reshape(-1, 3))
    shadow = sum(len(c[2]) for c in calls if c[0] == "occluded")
    assert 0 < shadow <= int(hits.hit.sum())
    assert all(np.shape(m) in ((), (len(dd),)) for _, _, dd, m in calls)
    assert embree_floor_s(tracer.caster, calls) > 0


# --- the plumbing: failures kept apart, JSON lines as rows arrive, the report from a recording ---
def _fake_entries():
    from geoweather.bench.registry import BenchResult

    def ok_a(ctx):
        return [BenchResult("alpha/fast", 0.001, 0.1, "err", "ref", {"note": 1}),
                BenchResult("alpha/slow", 0.01, 0.01, "err", "ref", {})]

    def boom(ctx):
        raise RuntimeError("this group is broken")

    def ok_b(ctx):
        return [BenchResult("beta/only", 0.002, None, "", "", {"stages_ms": {"primary": 1.0, "shade": 0.5}, "embree_floor_ms": 1.2})]

    return [("alpha", ok_a), ("broken", boom), ("beta", ok_b)]


def test_a_group_that_raises_is_its_error_row_and_the_others_are_kept(tmp_path):
    from geoweather.bench.cli import JsonLinesWriter, iter_bench, read_results

    path = tmp_path / "bench.json"
    w = JsonLinesWriter(path)
    seen = []
    for group, rows in iter_bench(quick=True, repeats=1, entries=_fake_entries()):
        w.add(rows)
        seen.append(group)
        # written as rows arrive: the file on disk already holds every row so far, and parses
        on_disk, summary = read_results(path)
        assert len(on_disk) == sum(1 for _ in w.lines) and summary == {}
    assert seen == ["alpha", "broken", "beta"]
    w.close({"groups": {"alpha": "ok", "broken": "error", "beta": "ok"}})
    rows, summary = read_results(path)
    names = [r.name for r in rows]
    assert names == ["alpha/fast", "alpha/slow", "broken/error", "beta/only"]
    err = rows[2]
    assert "RuntimeError: this group is broken" in err.extra["failed"] and "boom" in err.extra["traceback"]
    assert summary["groups"]["broken"] == "error"
    assert len(path.read_text().splitlines()) == 5  # one object per row, then the summary


def test_cli_keeps_rows_of_other_groups_and_exits_nonzero_when_one_fails(tmp_path, monkeypatch, capsys):
    import argparse

    from geoweather.bench import cli

    monkeypatch.setattr(cli, "ENTRIES", _fake_entries())
    monkeypatch.setattr(cli, "load_entries", lambda: None)
    path = tmp_path / "b.json"
    args = argparse.Namespace(from_json=None, report=str(tmp_path / "rep"), json=str(path), only=None, quick=True,
                              repeats=1, run_log=None)
    assert cli.cmd_bench(args) == 1
    rows, summary = cli.read_results(path)
    assert {r.name for r in rows} == {"alpha/fast", "alpha/slow", "broken/error", "beta/only"}
    assert summary["groups"] == {"alpha": "ok", "broken": "error", "beta": "ok"} and summary["commit"] is not None
    assert "group broken failed" in capsys.readouterr().out
    page = (tmp_path / "rep" / "report.md").read_text()
    assert "broken/error" in page and "RuntimeError" in page


def test_the_report_renders_from_a_recorded_json_without_measuring(tmp_path):
    """A recording of real rows (families with defaults, frames with stages and floors, a PSNR
    curve) re-renders into report.md + PNGs that name the default and the reference's cost."""
    import argparse
    import json

    from geoweather.bench import cli
    from geoweather.bench.registry import BenchResult

    rows = [BenchResult(f"snow/visibility_k{k}", 0.01 * k, 0.3 / k ** 0.4, "mean |V_k - V_ref|", "512 rays",
                        {"reference_s": 0.6}) for k in (1, 2, 4, 8, 16, 32, 64)]
    rows += [BenchResult("flood/reflection/mirror_1ray", 0.01, 0.2, "m", "mc", {"rel_rmse": 0.2}),
             BenchResult("flood/reflection/sigma_5rays", 0.05, 0.1, "m", "mc", {"rel_rmse": 0.1}),
             BenchResult("flood/reflection/sigma_5rays_interleaved_2x2", 0.02, 0.11, "m", "mc", {"rel_rmse": 0.11}),
             BenchResult("flood/reflection/reference_mc_4096rays", 40.0, None, "", "", {}),
             BenchResult("flood/frame/default_640x360", 0.25, None, "", "", {"stages_ms": {"primary": 50.0, "interface:flood": 150.0},
                                                                            "embree_floor_ms": 120.0, "frame_over_floor": 2.08}),
             BenchResult("field-recon/psnr_heldout", 600.0, 24.0, "dB", "images", {"psnr_vs_minutes": {"1.0min": 18.0, "5.0min": 22.5, "10.0min": 24.0}})]
    rows += [BenchResult(f"flood/interface_scale/{n}", 0.37, e, "relative RMSE", "every lobe point", {"reference_s": 2.9})
             for n, e in (("full_rate", 0.0506), ("scale2_tol0.007843", 0.0499), ("scale2_tol0.01569", 0.052))]
    from geoweather.physics.splashes import RippleField

    n_default = RippleField().profile_samples
    rows += [BenchResult(f"flood/ripple_profile/water/samples{n}", 0.01 * n / n_default, 1.0 / n, "deg", "exact", {})
             for n in sorted({256, 1024, 4096, n_default})]
    rows += [BenchResult("flood/ripple_profile/water/exact", 0.5, None, "", "", {})]
    rec = tmp_path / "bench.json"
    rec.write_text("".join(json.dumps(cli.row_to_dict(r)) + "\n" for r in rows)
                   + json.dumps({"summary": {"machine": {"cpu_count": 2, "load_avg_1_5_15": [3.0, 2.0, 1.0]},
                                             "versions": {"numpy": "x"}, "commit": "abc123", "groups": {"snow": "ok"}}}) + "\n")
    out = tmp_path / "report"
    args = argparse.Namespace(from_json=str(rec), report=str(out), json=None, only=None, quick=False, repeats=1, run_log=None)
    assert cli.cmd_bench(args) == 0
    page = (out / "report.md").read_text()
    for png in ("family_snow-visibility.png", "family_reflection.png", "family_interface-scale.png", "family_ripple-water.png", "frames.png", "field_psnr.png"):
        assert (out / png).stat().st_size > 5000 and f"({png})" in page
    assert "abc123" in page and "load average" in page
    assert "**visibility_k8** (default)" in page and "Reference cost: 600 ms" in page
    assert "**full_rate** (default)" in page and "Reference cost: 2900 ms" in page  # review L4: interface_scale's family
    assert f"**samples{n_default}** (default)" in page and "Reference cost: 500 ms" in page  # and the ripple profile's
    # the default (k = 8) sits on the curve: the page says where, with the neighbours' trade
    assert "Default: " in page and "elasticity" in page


def test_knee_verdict_names_a_dominated_default():
    from geoweather.bench.report import knee_verdict

    pts = [("cheap", 1.0, 0.1), ("default", 2.0, 0.2), ("dear", 4.0, 0.05)]
    assert knee_verdict(pts, "default").startswith("off its curve: cheap")
    pts = [("a", 1.0, 1.0), ("b", 2.0, 0.25), ("c", 4.0, 0.2)]  # a->b: x4 less error for x2 time; b->c: little
    assert knee_verdict(pts, "b").startswith("at the knee")
    assert knee_verdict(pts, "a").startswith("before the knee")
    assert knee_verdict(pts, "c").startswith("past the knee")


def test_quick_bench_of_a_real_group_finishes_and_records(tmp_path):
    from geoweather.bench.cli import JsonLinesWriter, iter_bench, read_results

    w = JsonLinesWriter(tmp_path / "q.json")
    for _, rows in iter_bench(only=["fog"], quick=True, repeats=1):
        w.add(rows)
    rows, _ = read_results(tmp_path / "q.json")
    assert {r.name for r in rows} >= {"fog/analytic", "fog/quadrature_8"} and not any(r.name.endswith("/error") for r in rows)


def test_bench_json_never_replaces_a_file_that_is_not_bench_results(tmp_path, monkeypatch):
    import argparse

    from geoweather.bench import cli
    from geoweather.config import ConfigError

    monkeypatch.setattr(cli, "ENTRIES", _fake_entries())
    monkeypatch.setattr(cli, "load_entries", lambda: None)
    mine = tmp_path / "mine.json"
    mine.write_text('{"my": "own data"}\n')
    args = argparse.Namespace(from_json=None, report=None, json=str(mine), only=None, quick=True, repeats=1, run_log=None)
    with pytest.raises(ConfigError, match="exists and is not a bench result file"):
        cli.cmd_bench(args)
    assert mine.read_text() == '{"my": "own data"}\n'
    with pytest.raises(ConfigError, match="--repeats: must be >= 1"):  # -1 ran every group with no timing
        cli.cmd_bench(argparse.Namespace(**{**vars(args), "json": None, "repeats": -1}))
    ours = tmp_path / "b.json"  # a bench's own results are rewritten
    cli.cmd_bench(argparse.Namespace(**{**vars(args), "json": str(ours)}))
    cli.cmd_bench(argparse.Namespace(**{**vars(args), "json": str(ours)}))
    assert cli.read_results(ours)[0]


def test_splat_weather_rows_time_the_smoke_repeats_under_quick_and_at_least_three_otherwise():
    # review L1: max(3, repeats) rendered 3 timed frames per row under --quick and 5 at the
    # default repeats (7 rows x 3 cameras of 1M splats)
    from geoweather.bench.registry import BenchContext
    from geoweather.bench.splats import weather_row_repeats

    assert weather_row_repeats(BenchContext.smoke()) == 1
    assert weather_row_repeats(BenchContext(repeats=1)) == 3
    assert weather_row_repeats(BenchContext(repeats=5)) == 3
    assert weather_row_repeats(BenchContext(repeats=9)) == 4


def test_dark_specks_counts_a_black_pixel_in_white_and_not_a_black_region():
    from geoweather.bench.splats import dark_specks

    img = np.ones((9, 9, 3), np.float32)
    img[4, 4] = 0.0
    assert dark_specks(img) == 1
    img[:, :5] = 0.0  # a dark half: its pixels have dark surroundings
    assert dark_specks(img) == 0
