"""`geoweather reconstruct`: bad input is one line, a finished run holds mesh and points."""
import json

import numpy as np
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
