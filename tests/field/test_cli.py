"""`geoweather reconstruct`: bad input is one line, a finished run holds mesh and points."""
import json

import numpy as np
import pytest
import trimesh

from geoweather.cli import main
from geoweather.field import metrics
from tests.field.synthetic import box_scene


def test_reconstruct_run_folder_contents(box_run):
    out, _ = box_run
    stats = json.loads((out / "extract.json").read_text())
    assert stats["faces"] > 100 and stats["voxel_m"] > 0
    pts = np.asarray(trimesh.load(out / "points.ply", process=False).vertices)
    assert len(pts) == 200_000
    # The surface points against the true box and ground: Chamfer-L1 measured 0.076 m after the
    # 250 steps (the tiny grid's finest cell is 3 cm; the field is still soft).
    gt, _ = metrics.sample_surface(box_scene().vertices, box_scene().faces, 100_000, np.random.default_rng(0))
    assert metrics.chamfer(pts, gt).l1 < 0.12


def test_both_extraction_methods_find_the_box(box_run, tmp_path):
    """--extract-method density (an iso-level) and the default tsdf (fused rendered depth) both
    give the box and ground; tsdf needs the training cameras."""
    import shutil

    from geoweather.config import ConfigError
    from geoweather.field.extract import ExtractConfig, extract_mesh
    from geoweather.field.train import load_run

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    assert main(["reconstruct", "unused", "--out", str(run), "--extract-only", "--extract-method", "density",
                 "--mesh-resolution", "96", "--quiet"]) == 0
    assert json.loads((run / "extract.json").read_text())["method"] == "density"
    assert json.loads((box_run[0] / "extract.json").read_text())["method"] == "tsdf"
    gt, _ = metrics.sample_surface(box_scene().vertices, box_scene().faces, 100_000, np.random.default_rng(0))
    for r in (run, box_run[0]):
        mesh = trimesh.load(r / "mesh.ply", process=False)
        pts, _ = metrics.sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), 100_000, np.random.default_rng(1))
        assert metrics.chamfer(pts, gt).l1 < 0.12
    bundle, _, _ = load_run(box_run[0])
    with pytest.raises(ConfigError, match="extract.method"):
        extract_mesh(bundle, ExtractConfig(method="tsdf", max_resolution=32), cameras=None)


def _box_chamfer(run):
    gt, _ = metrics.sample_surface(box_scene().vertices, box_scene().faces, 100_000, np.random.default_rng(0))
    mesh = trimesh.load(run / "mesh.ply", process=False)
    pts, _ = metrics.sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), 100_000, np.random.default_rng(1))
    return metrics.chamfer(pts, gt).l1


def test_the_sheet_cut_through_the_cli_keeps_the_box_and_records_its_rule(box_run, tmp_path):
    """--extract-sheet-support 0.3 on the box run (cameras around a box on the ground, nothing
    hanging near them), at the fixture's --mesh-resolution 96: under 1 % of the marching-cubes
    faces cut, the box found within 5 % of the uncut run's Chamfer, and extract.json says which
    rule made the mesh (review of s13-floaters, MEDIUM 5 and LOW 5)."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    assert main(["reconstruct", "unused", "--out", str(run), "--extract-only", "--mesh-resolution", "96",
                 "--extract-sheet-support", "0.3", "--quiet"]) == 0
    stats = json.loads((run / "extract.json").read_text())
    assert stats["sheet_faces_removed"] < 0.01 * stats["faces_mc"] and stats["seconds_sheets"] >= 0
    rule = stats["sheet_rule"]
    assert (rule["support_share"], rule["near_share"], rule["behind_ratio"]) == (0.3, 1.0, 2.0)
    assert rule["median_depth"] > 0 and rule["views"] == stats["views_fused"] and rule["candidates"] > 0
    assert "sheet_rule" not in json.loads((box_run[0] / "extract.json").read_text())  # off by default
    assert _box_chamfer(run) == pytest.approx(_box_chamfer(box_run[0]), rel=0.05)


def test_a_sheet_cut_that_removes_most_of_the_mesh_warns_and_off_is_the_old_mesh(box_run):
    """extract_mesh with a rule that calls every face fewer than all 4 views render a sheet (share
    1, no behind test): most faces go, the cleaning and decimation run on the rest, and a warning
    line says so; without the cut a near share alone changes nothing (this checks the knobs
    against each other, not against main: the guarded block in `_tsdf_surface` and the mesh-scene
    pins are what keep main's mesh)."""
    from dataclasses import replace

    from geoweather.cameras import Camera
    from geoweather.field.extract import ExtractConfig, extract_mesh
    from geoweather.field.train import load_run

    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    base = ExtractConfig(max_resolution=32, views=4, resolution=(48, 36))
    mesh, stats = extract_mesh(bundle, replace(base, sheet_support_share=1.0, sheet_behind_ratio=None), cameras=cams,
                               metres_per_unit=1.0, semantics=False)
    assert stats["sheet_faces_removed"] > 0.5 * stats["faces_mc"] and stats["sheet_rule"]["candidates"] > 0
    assert any(w.startswith("extraction: the sheet cut") for w in stats["warnings"])
    old, _ = extract_mesh(bundle, base, cameras=cams, metres_per_unit=1.0, semantics=False)
    assert len(mesh.faces) < 0.5 * len(old.faces)
    off, _ = extract_mesh(bundle, replace(base, sheet_support_share=None, sheet_near_share=0.1), cameras=cams,
                          metres_per_unit=1.0, semantics=False)
    assert len(old.faces) > 100 and np.array_equal(old.faces, off.faces) and np.array_equal(old.vertices, off.vertices)


def test_extract_views_and_resolution_bound_the_depth_renders(box_run, tmp_path):
    """--extract-views N --extract-resolution WxH: N views fused, each rendered within WxH; the
    mesh still finds the box (a coarser reading of the same field)."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    assert main(["reconstruct", "unused", "--out", str(run), "--extract-only", "--extract-views", "3",
                 "--extract-resolution", "20x16", "--mesh-resolution", "96", "--quiet"]) == 0
    stats = json.loads((run / "extract.json").read_text())
    full = json.loads((box_run[0] / "extract.json").read_text())
    assert stats["views_fused"] == stats["views_planned"] == 3 < full["views_fused"]
    assert stats["depth_size"][0] <= 20 and stats["depth_size"][1] <= 16
    gt, _ = metrics.sample_surface(box_scene().vertices, box_scene().faces, 100_000, np.random.default_rng(0))
    mesh = trimesh.load(run / "mesh.ply", process=False)
    pts, _ = metrics.sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), 50_000, np.random.default_rng(1))
    assert metrics.chamfer(pts, gt).l1 < 0.2


def test_extract_time_limit_still_fuses_min_views(box_run):
    """A depth-render time limit below one view's time fuses extract.min_views views, not one (a
    fusion of one view is no mesh), and says by how much it overran."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import ExtractConfig, extract_mesh
    from geoweather.field.train import load_run

    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    mesh, stats = extract_mesh(bundle, ExtractConfig(max_resolution=48, max_seconds=1e-9, min_views=3), cameras=cams)
    # the rate probe alone passes the limit: all three views are forced (the first is no longer free)
    assert stats["views_fused"] == 3 and stats["views_planned"] == len(cams) and stats["views_forced"] == 3
    assert len(stats["warnings"]) == 1 and "past their" in stats["warnings"][0] and "min_views" in stats["warnings"][0]
    assert len(mesh.faces) > 0


def test_floater_area_is_read_in_square_metres(box_run):
    """extract.min_component_area_m2 is square metres, turned into the field's units by its scale:
    the same field at 1 m a unit keeps its box and ground, at 1 mm a unit (0.5 m^2 is then 5e5
    square units) every part is a floater (cleaning stops at MAX_FLOATER_SHARE of the area), unless the
    share cap keeps what holds most of the area."""
    from dataclasses import replace

    from geoweather.cameras import Camera
    from geoweather.field.extract import MAX_FLOATER_SHARE, ExtractConfig, extract_mesh
    from geoweather.field.train import load_run

    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    cfg = ExtractConfig(max_resolution=48, views=6, min_component_share=1.0, floater_vote_voxels=None)  # size alone, no cap: the m^2
    metre, stats = extract_mesh(bundle, cfg, cameras=cams, metres_per_unit=1.0)
    assert len(metre.faces) > 100 and stats["min_component_area"] == pytest.approx(0.5)
    milli, stats = extract_mesh(bundle, cfg, cameras=cams, metres_per_unit=1e-3)
    # Every part is under the threshold: cleaning stops at MAX_FLOATER_SHARE of the area (the
    # smallest parts first) and says so, instead of emptying the mesh.
    assert len(milli.faces) > 0  # (one part holds more than half of the area: it stays whole)
    assert stats["floater_share_removed"] <= MAX_FLOATER_SHARE + 1e-9
    assert any("cleaning stopped" in w for w in stats["warnings"])
    # The share cap: a part is a floater only below that share of the whole mesh too, so the box
    # and its ground (nearly all of the area) stay whatever the scale says.
    capped, stats = extract_mesh(bundle, replace(cfg, min_component_share=0.01), cameras=cams, metres_per_unit=1e-3)
    assert len(capped.faces) > 0.9 * len(metre.faces) and stats["min_component_area"] < 1.0


def test_floaters_on_an_assumed_scale_are_read_by_the_share_alone(box_run):
    """Square metres through a guessed scale are no measure (cameras 50 m up taken as 1.6 m made
    0.5 m^2 a threshold of 488 real m^2): where the scale is assumed, the share of the mesh alone
    decides, whatever the guess; a given or measured scale keeps the smaller of both. The box run
    with its depth ignored (metres_per_unit=None) takes the fox's path: the scale from its cameras."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import ExtractConfig, extract_mesh, floater_area
    from geoweather.field.train import load_run

    cfg = ExtractConfig()
    assumed = {floater_area(cfg, 100.0, mpu, assumed=True) for mpu in (0.032, 1.0, 30.0)}
    assert len(assumed) == 1 and next(iter(assumed))[0] == pytest.approx(0.2) and "assumed" in next(iter(assumed))[1]
    assert floater_area(cfg, 100.0, 10.0, assumed=False)[0] == pytest.approx(0.005)  # 0.5 m^2 at 10 m a unit
    assert floater_area(cfg, 100.0, 0.032, assumed=False)[0] == pytest.approx(0.2)  # capped by the share
    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    _, stats = extract_mesh(bundle, ExtractConfig(max_resolution=48, views=6), cameras=cams, metres_per_unit=None)
    scale = stats["metres_per_unit"]
    assert np.isfinite(scale["value"]) and scale["value"] > 0 and scale["how"].split(":")[0] in (
        "camera_height", "object_distance", "tabletop_distance", "assumed_extent", "assumed", "given", "metric_depth")
    assert stats["min_component_rule"].startswith("share") == scale["assumed"]


def test_extraction_reports_each_phase(box_run):
    """extract.json times each phase apart (renders, fusion, marching cubes, cleaning, decimation,
    labels, points), and the run's scale (the box dataset has metric depth: 1 m a unit)."""
    stats = json.loads((box_run[0] / "extract.json").read_text())
    for k in ("seconds_depth", "seconds_fuse", "seconds_mc", "seconds_clean", "seconds_decimate", "seconds_label",
              "seconds_points"):
        assert stats[k] >= 0.0
    assert stats["metres_per_unit"]["value"] == 1.0 and stats["metres_per_unit"]["how"].startswith("metric depth")


def test_floater_votes_are_set_from_the_command_line_and_none_gives_size_alone():
    import argparse

    from pathlib import Path

    from geoweather.field.cli import _check_args, add_parser, extract_phases

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    base = ["reconstruct", "ds", "--out", "run"]

    def votes(*more):
        return _check_args(parser.parse_args(base + list(more)), Path("/nonexistent/run")).floater_vote_voxels

    assert votes() == 6.0  # the config's default
    assert votes("--extract-floater-votes", "3.5") == 3.5
    assert votes("--extract-floater-votes", "None") is None
    assert "floater votes 2.0 s" in extract_phases({"seconds_mc": 1.0, "seconds_votes": 2.0})


def test_spread_order_prefixes_cover_the_range():
    from geoweather.field.extract import spread_order

    order = spread_order(40)
    assert sorted(order) == list(range(40))
    head = sorted(order[:5])
    assert max(np.diff([0, *head, 40])) <= 13  # five of forty leave no gap over a third


@pytest.mark.parametrize("flag, value", [("--extract-resolution", "320"), ("--extract-resolution", "0x10"),
                                         ("--extract-views", "0"), ("--extract-seconds", "-1"),
                                         ("--extract-floater-votes", "0"), ("--extract-floater-votes", "many"),
                                         ("--extract-sheet-support", "0"), ("--extract-sheet-support", "1.5"),
                                         ("--extract-sheet-support", "nan")])
def test_bad_extract_knobs_are_one_line_errors(box_run, tmp_path, capsys, flag, value):
    assert main(["reconstruct", "unused", "--out", str(box_run[0]), "--extract-only", flag, value, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert flag in err and "\n" not in err


def test_missing_dataset_is_a_one_line_error(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nope"), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no dataset" in err and "\n" not in err


def test_refuses_to_overwrite_a_folder_that_is_not_a_run(box_dir, tmp_path, capsys):
    other = tmp_path / "precious"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    assert main(["reconstruct", str(box_dir), "--out", str(other), "--overwrite", "--quiet"]) == 2
    assert "not a reconstruct run" in capsys.readouterr().err
    assert (other / "notes.txt").exists()


def test_unknown_preset(box_dir, tmp_path, capsys):
    assert main(["reconstruct", str(box_dir), "--out", str(tmp_path / "r"), "--preset", "huge", "--quiet"]) == 2
    assert "--preset" in capsys.readouterr().err


def test_depth_only_render_equals_the_full_render(box_run):
    """The extraction's depth-only render (densities alone) gives render_camera's median depth."""
    from geoweather.cameras import Camera
    from geoweather.field.pipeline import render_camera, render_median_depth
    from geoweather.field.train import load_run

    bundle, info, _ = load_run(box_run[0])
    bundle.field.eval()
    cam = Camera(**info["cameras"][info["train"][0]])
    full = render_camera(bundle, cam)["median_depth"]
    fast = render_median_depth(bundle, cam)
    assert np.isfinite(full).mean() > 0.5
    assert np.array_equal(np.isinf(full), np.isinf(fast))
    ok = np.isfinite(full)
    np.testing.assert_allclose(fast[ok], full[ok], rtol=1e-5, atol=1e-6)


def test_extraction_without_semantic_labels_drops_no_face_as_sky(box_run, monkeypatch):
    """A head that calls the faces of one end of the box run sky: with semantics=True they go
    (faces_no_sky), with semantics=False none is dropped, the head is never asked, and every face
    is UNLABELLED_FACE, as stats['labels'] says."""
    import geoweather.field.extract as ex
    from geoweather.cameras import Camera
    from geoweather.field.train import load_run

    calls = []

    def sky_at_one_end(field, vertices, faces, *, inset_m):
        calls.append(len(faces))
        x = vertices[faces].mean(1)[:, 0]
        return np.where(x > np.quantile(x, 0.7), ex.SKY, ex.LABELS["road"]).astype(np.uint8)

    monkeypatch.setattr(ex, "label_faces", sky_at_one_end)
    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    cfg = ex.ExtractConfig(max_resolution=48, views=6)
    with_sky, s_with = ex.extract_mesh(bundle, cfg, cameras=cams, semantics=True)
    assert calls and s_with["faces_no_sky"] < 0.9 * s_with["faces_clean"]
    calls.clear()
    plain, s_plain = ex.extract_mesh(bundle, cfg, cameras=cams, semantics=False)
    assert calls == [] and "faces_no_sky" not in s_plain
    assert s_plain["faces_clean"] == s_with["faces_clean"]  # the same surface and cleaning before the sky
    assert len(plain.faces) > len(with_sky.faces)
    assert set(plain.face_labels.tolist()) == {ex.UNLABELLED_FACE} and "unlabelled" in s_plain["labels"]


def test_the_parts_the_votes_keep_survive_the_cleaning_after_the_sky_faces(box_run, monkeypatch):
    """Every face voted "seen at the field's depth" and no face labelled sky: at 1 mm a unit every
    part is under the area, yet the votes keep them all; with semantics on, the second cleaning
    pass (after the sky faces) must not remove them by size alone."""
    import geoweather.field.extract as ex
    from geoweather.cameras import Camera
    from geoweather.field.train import load_run

    monkeypatch.setattr(ex, "label_faces", lambda field, v, f, *, inset_m: np.full(len(f), ex.LABELS["road"], np.uint8))
    monkeypatch.setattr(ex, "depth_votes", lambda v, f, cams, depths, tol: (np.ones(len(f), np.int64), np.zeros(len(f), np.int64)))
    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    cfg = ex.ExtractConfig(max_resolution=48, views=6, min_component_share=1.0)
    for semantics in (False, True):
        mesh, stats = ex.extract_mesh(bundle, cfg, cameras=cams, metres_per_unit=1e-3, semantics=semantics)
        assert stats["floater_share_removed"] == 0.0
        if semantics:
            assert stats["floater_share_removed_after_sky"] == 0.0
            assert stats["faces_no_sky"] == stats["faces_clean"]


def test_cleaning_after_the_sky_faces_keeps_the_bound_on_the_whole_area(box_run, monkeypatch):
    """At 1 mm a unit every part is a floater (size alone); the sky cut off one end of the box run: the second
    cleaning pass removes only what is left of max_floater_share of the mesh before cleaning, says
    so in its stat, and warns when it stops there."""
    import geoweather.field.extract as ex
    from geoweather.cameras import Camera
    from geoweather.field.train import load_run

    def sky_at_one_end(field, vertices, faces, *, inset_m):
        x = vertices[faces].mean(1)[:, 0]
        return np.where(x > np.quantile(x, 0.7), ex.SKY, ex.LABELS["road"]).astype(np.uint8)

    monkeypatch.setattr(ex, "label_faces", sky_at_one_end)
    bundle, info, _ = load_run(box_run[0])
    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    for share in (0.5, 0.2):
        cfg = ex.ExtractConfig(max_resolution=48, views=6, min_component_share=1.0, max_floater_share=share,
                               floater_vote_voxels=None)  # size alone: the votes would keep the parts the views see
        mesh, stats = ex.extract_mesh(bundle, cfg, cameras=cams, metres_per_unit=1e-3)
        total = stats["floater_share_removed"] + stats["floater_share_removed_after_sky"]
        assert len(mesh.faces) > 0 and total <= share + 1e-4
        assert any(f"at most {share:.0%}" in w for w in stats["warnings"])
