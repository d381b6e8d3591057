"""`geoweather sweep`: a grid of scenes x weathers x seeds, one run folder per cell, resumable
cell by cell; its config checked with one line naming the key."""
import json

import pytest

import geoweather.api as api
from geoweather.cli import main
from geoweather.config import ConfigError
from geoweather.sweep import load_sweep, run_sweep, scene_folder_name

GRID = '''
resolution = [16, 10]
frames = 2
video = false
out = "{out}"
scenes = ["synthetic:plane", {{ scene = "synthetic:box_under_roof", name = "box" }}]
seeds = [0, 3]
[weathers.fog]
fog = {{ visibility_m = 80 }}
[weathers.clear]
'''


def _config(tmp_path, text=GRID):
    p = tmp_path / "sweep.toml"
    p.write_text(text.format(out=tmp_path / "out"))
    return p


def test_a_sweep_renders_one_run_per_cell_and_continues_cell_by_cell(tmp_path, monkeypatch, capsys):
    cfg = _config(tmp_path)
    sweep = load_sweep(cfg)
    assert [c.label for c in sweep.cells] == [
        "plane/fog/seed-0", "plane/fog/seed-3", "plane/clear/seed-0", "plane/clear/seed-3",
        "box/fog/seed-0", "box/fog/seed-3", "box/clear/seed-0", "box/clear/seed-3"]
    # the sweep stops inside its second cell (a full disk, say) ...
    real, calls = api.render_frame, []

    def failing(*a, **kw):
        calls.append(1)
        if len(calls) == 4:
            raise OSError(28, "No space left on device")
        return real(*a, **kw)

    monkeypatch.setattr(api, "render_frame", failing)
    assert main(["sweep", str(cfg), "--quiet"]) == 1
    out = tmp_path / "out"
    assert (out / "plane/fog/seed-0/manifest.json").is_file()
    second = out / "plane/fog/seed-3"
    assert not (second / "manifest.json").exists() and len(list((second / "frames").glob("*.png"))) == 1
    # ... and the same command continues it: the finished cell is kept, the second resumed
    monkeypatch.setattr(api, "render_frame", real)
    first_manifest = (out / "plane/fog/seed-0/manifest.json").read_bytes()
    assert main(["sweep", str(cfg), "--quiet"]) == 0
    assert (out / "plane/fog/seed-0/manifest.json").read_bytes() == first_manifest
    resumed = json.loads((second / "manifest.json").read_text())
    assert resumed["rendered"]["distribution"]["frames_rendered"] == 1 and resumed["seed"] == 3
    assert all((out / c.folder.relative_to(out) / "manifest.json").is_file() for c in sweep.cells)
    box = json.loads((out / "box/fog/seed-0/manifest.json").read_text())["config"]
    assert box["weather"][0]["type"] == "fog" and box["resolution"] == [16, 10]
    index = json.loads((out / "sweep.json").read_text())["cells"]
    assert len(index) == 8 and {c["state"] for c in index} == {"rendered", "finished already"}
    # a third run renders nothing
    assert run_sweep(load_sweep(cfg), progress=False) == {c.label: "finished already" for c in sweep.cells}
    capsys.readouterr()


def test_a_finished_cell_rendered_with_other_settings_is_named(tmp_path):
    cfg = _config(tmp_path, GRID.replace("seeds = [0, 3]", "seeds = [0]").replace('"synthetic:plane", ', ""))
    run_sweep(load_sweep(cfg), progress=False, log=lambda *a, **k: None)
    cfg.write_text(cfg.read_text().replace("resolution = [16, 10]", "resolution = [20, 10]"))
    with pytest.raises(ConfigError, match=r"box/fog/seed-0: finished with resolution = \[16, 10\].*--overwrite"):
        run_sweep(load_sweep(cfg), progress=False, log=lambda *a, **k: None)


PLANE_BOX = 'scenes = ["synthetic:plane", {{ scene = "synthetic:box_under_roof", name = "box" }}]'


@pytest.mark.parametrize("old, new, needle", [
    ("seeds = [0, 3]", 'seeds = [0, "3"]', "seeds[1]: expected an integer, got '3'"),
    ("seeds = [0, 3]", "seeds = [0, 0]", "seeds: 0 is given twice"),
    ("seeds = [0, 3]", "seeds = []", "seeds: empty"),
    ("seeds = [0, 3]", "seeds = [-1]", "seeds[0]: must be an integer in 0..4294967295, got -1"),
    ("seeds = [0, 3]\n", "", "seeds: missing"),
    (PLANE_BOX, 'scenes = ["synthetic:plane", "other/plane.ply"]', "scenes[1]: 'other/plane.ply' has the folder name 'plane' of scenes[0]"),
    (PLANE_BOX, 'scenes = "synthetic:plane"', "scenes: expected a non-empty list of scene sources"),
    (PLANE_BOX, 'scenes = [{{ name = "x" }}]', "scenes[0]: scene: missing"),
    ("frames = 2", 'frames = "two"', "frames: expected an integer, got 'two'"),
    ("frames = 2", 'scene = "synthetic:plane"', "scene: a sweep gives it per cell, as scenes = [...]"),
    ("[weathers.clear]", "[weathers.clear]\n[weathers.fog2]\nfgo = {{ visibility_m = 80 }}", "weathers.fog2: unknown weather 'fgo'"),
    ("visibility_m = 80", "visibility_m = -1", "weathers.fog.fog.visibility_m: must be > 0"),
    ("visibility_m = 80", 'visibility_m = "far"', "weathers.fog.fog.visibility_m: expected a number"),
    ("[weathers.clear]", '[weathers."a b"]', "weathers.a b: 'a b' is not a folder name"),
])
def test_a_bad_sweep_config_is_one_line_naming_the_key(tmp_path, capsys, old, new, needle):
    assert old in GRID
    cfg = _config(tmp_path, GRID.replace(old, new))
    assert main(["sweep", str(cfg), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and needle in err and str(cfg) in err, err
    assert not (tmp_path / "out").exists()


def test_scene_folder_names():
    assert scene_folder_name("synthetic:street?detail=0.5") == "street-detail-0.5"
    assert scene_folder_name("data/fox/") == "fox"
    assert scene_folder_name("meshes/room.ply") == "room"
