"""`geoweather view`: off-screen screenshots from the command line, run folders, bad input; and
the layering rule: geoweather never imports viewers, and its CLI loads no VTK for other commands."""
import ast
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import geoweather as gw
from geoweather.api import prepare
from geoweather.cli import main
from geoweather.conventions import to_uint8_srgb
from geoweather.render.compositor import render_frame
from viewers.cli import load_view_source, merged_weather

ROOT = Path(__file__).resolve().parents[2]


def test_view_writes_a_screenshot_with_the_frame_beside(tmp_path):
    out = tmp_path / "shot.png"
    rc = main(["view", "synthetic:box_under_roof", "--fog-visibility-m", "30", "--frames", "4", "--resolution", "64x48",
               "--camera-index", "1", "--window-size", "128x48", "--render-height", "24", "--screenshot", str(out)])
    assert rc == 0
    img = cv2.imread(str(out))
    assert img.shape == (48, 128, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # a picture, not a blank window
    # the right half is geoweather's frame of path camera 1 (32x24, shown at 2x), below the caption
    scene = gw.load_scene("synthetic:box_under_roof")
    cams = scene.default_cameras(4, width=64, height=48)
    tracer, _ = prepare(scene, [gw.Fog(visibility_m=30.0)], cams)
    ref = to_uint8_srgb(render_frame(tracer, cams[1].resized(32, 24), t=1 / 24, frame_index=1).rgb)
    ref = np.repeat(np.repeat(ref, 2, 0), 2, 1)
    rows = slice(16, 48)
    assert np.abs(img[rows, 64:, ::-1].astype(int) - ref[rows]).mean() < 6.0


def test_view_refuses_to_overwrite_and_bad_indices(tmp_path, capsys):
    out = tmp_path / "shot.png"
    out.write_bytes(b"not yours")
    args = ["view", "synthetic:plane", "--frames", "2", "--window-size", "64x32", "--no-frame"]
    assert main(args + ["--screenshot", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == b"not yours"
    assert main(args + ["--screenshot", str(tmp_path / "b.png"), "--camera-index", "5"]) == 2
    assert "--camera-index" in capsys.readouterr().err
    assert main(args + ["--screenshot", str(tmp_path / "c.png"), "--window-size", "0x3"]) == 2
    assert main(args[:-3] + ["--screenshot", str(tmp_path / "c.png"), "--window-size", "100000x100000", "--no-frame"]) == 2
    assert "at most 16384 pixels a side" in capsys.readouterr().err  # VTK aborted (std::bad_alloc) before
    capsys.readouterr()
    assert main(args + ["--screenshot", str(tmp_path / "d.png"), "--time", "nan"]) == 2  # was a screenshot at t = nan
    assert "--time: must be a finite" in capsys.readouterr().err and not (tmp_path / "d.png").exists()
    assert main(args + ["--screenshot", str(tmp_path / "s.txt")]) == 2  # was a PNG named .txt
    assert "name it .png" in capsys.readouterr().err and not (tmp_path / "s.txt").exists()


def test_interactive_view_without_a_display_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", "synthetic:plane"]) == 2
    err = capsys.readouterr().err
    assert "--screenshot" in err and err.count("\n") == 1


def test_a_simulate_run_folder_views_with_its_scene_weather_and_cameras(tmp_path):
    run = tmp_path / "run"
    gw.simulate("synthetic:plane", [gw.Fog(visibility_m=33.0)], resolution=(32, 24), n_frames=3, fps=12.0, seed=5,
                out=run, video=False, progress=False)
    src = load_view_source(str(run))
    assert src.scene.name == "synthetic:plane" and src.seed == 5 and src.fps == 12.0
    assert [type(w) for w in src.weather] == [gw.Fog] and src.weather[0].visibility_m == 33.0
    manifest = json.loads((run / "manifest.json").read_text())["config"]["cameras"]
    assert [c.to_dict() for c in src.cameras] == manifest
    # flags replace the run's weather of the same name, and add others
    merged = merged_weather(src.weather, [gw.Fog(visibility_m=90.0), gw.Smog()])
    assert [(w.name, w.visibility_m) for w in merged] == [("fog", 90.0), ("smog", None)]  # smog: the scene's default
    assert merged[1].sigma == pytest.approx(-np.log(0.02) / 60.0)
    out = tmp_path / "run.png"
    assert main(["view", str(run), "--camera-index", "2", "--window-size", "64x24", "--render-height", "12",
                 "--screenshot", str(out)]) == 0
    assert cv2.imread(str(out)).shape == (24, 64, 3)


def test_geoweather_source_never_names_viewers():
    """Not by import, and not by a module name in a string either (the old SUBCOMMAND_MODULES
    list loaded "viewers.cli" by import_module): the viewer registers itself as an entry point."""
    offenders = []
    for path in (ROOT / "geoweather").rglob("*.py"):
        text = path.read_text()
        if "import viewers" in text or "from viewers" in text or "viewers." in text:
            offenders.append(str(path))
        for node in ast.walk(ast.parse(text)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            offenders += [f"{path}: {n}" for n in names if n == "viewers" or n.startswith("viewers.")]
    assert offenders == []


def test_the_view_subcommand_comes_from_the_entry_point_table():
    from geoweather.cli import COMMAND_GROUP, _checkout_commands, build_parser, registered_commands

    table = _checkout_commands(ROOT / "pyproject.toml")
    assert table == {"bench": "geoweather.bench.cli:add_parser", "view": "viewers.cli:add_parser",
                     "reconstruct": "geoweather.field.cli:add_parser", "sweep": "geoweather.sweep:add_parser"}
    assert registered_commands()["view"] == "viewers.cli:add_parser" and COMMAND_GROUP == "geoweather.commands"
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert list(sub.choices) == ["demo", "simulate", "gen", "bench", "view", "reconstruct", "sweep"]


def test_a_checkout_without_a_pyproject_registers_no_extra_commands(tmp_path):
    from geoweather.cli import _checkout_commands

    assert _checkout_commands(tmp_path / "pyproject.toml") == {}
    (tmp_path / "pyproject.toml").write_text('[project.entry-points."geoweather.commands"]\nhail = "hail.cli:add_parser"\n')
    assert _checkout_commands(tmp_path / "pyproject.toml") == {"hail": "hail.cli:add_parser"}


def test_geoweather_and_its_parser_load_no_viewer_and_no_vtk():
    """Importing geoweather loads nothing of viewers; building the CLI (for any command)
    loads only the registered viewers.cli, which imports neither pyvista nor VTK."""
    code = (
        "import sys, json\n"
        "import geoweather\n"
        "a = sorted(m for m in sys.modules if m.split('.')[0] in ('viewers', 'pyvista', 'vtk', 'vtkmodules'))\n"
        "import geoweather.cli as c\n"
        "c.build_parser().parse_args(['gen', 'out'])\n"
        "b = sorted(m for m in sys.modules if m.split('.')[0] in ('viewers', 'pyvista', 'vtk', 'vtkmodules'))\n"
        "print(json.dumps([a, b]))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    after_import, after_parser = json.loads(res.stdout.strip().splitlines()[-1])
    assert after_import == []
    assert after_parser == ["viewers", "viewers.cli"]
