"""The command line: bad input is one line on stderr and exit code 2; good input writes a run."""
import json

import pytest

from geoweather.cli import main


def _err_line(capsys):
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_simulate_from_flags_writes_a_run(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["simulate", "--scene", "synthetic:plane", "--resolution", "16x10", "--frames", "2",
               "--fog-visibility-m", "40", "--out", str(out), "--quiet"])
    assert rc == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["config"]["weather"] == [{"type": "fog", "visibility_m": 40.0, "density_per_m": None,
                                       "color": [0.8, 0.8, 0.85], "height_falloff_m": None, "base_height_m": 0.0,
                                       "top_m": 200.0, "clear_beyond_m": 5000.0}]


def test_simulate_from_toml(tmp_path):
    cfg = tmp_path / "c.toml"
    out = tmp_path / "r"
    cfg.write_text(f'scene = "synthetic:plane"\nresolution = [16, 10]\nframes = 2\nout = "{out}"\n[smog]\nvisibility_m = 30\n')
    assert main(["simulate", str(cfg), "--quiet"]) == 0
    assert json.loads((out / "manifest.json").read_text())["config"]["weather"][0]["type"] == "smog"


@pytest.mark.parametrize("args, needle", [
    (["--scene", "/no/such/scene.ply"], "/no/such/scene.ply"),
    (["--fog-visibility-m", "-3"], "fog.visibility_m"),
    (["--fog-visibility-m", "nan"], "fog.visibility_m"),
    (["--fog-density-per-m", "abc"], "fog.density_per_m"),
    (["--resolution", "12by4"], "--resolution"),
])
def test_bad_flags_exit_2_with_one_line(tmp_path, capsys, args, needle):
    out = tmp_path / "r"
    rc = main(["simulate", "--scene", "synthetic:plane", "--resolution", "16x10", "--frames", "1", "--out", str(out), "--quiet", *args])
    assert rc == 2
    assert needle in _err_line(capsys)
    assert not (out / "manifest.json").exists()


@pytest.mark.parametrize("toml, needle", [
    ('[fog]\nvisiblity_m = 3\n', "unknown key 'visiblity_m'"),
    ('[hail]\nsize = 3\n', "unknown weather table [hail]"),
    ('framez = 3\n', "unknown key 'framez'"),
    ('[fog\n', "malformed TOML"),
])
def test_bad_toml_exit_2_names_the_file_and_key(tmp_path, capsys, toml, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'out = "{tmp_path / "r"}"\n' + toml)
    assert main(["simulate", str(cfg), "--quiet"]) == 2
    err = _err_line(capsys)
    assert needle in err and str(cfg) in err


def test_malformed_transforms_json_scene_is_one_line(tmp_path, capsys):
    d = tmp_path / "ds"
    d.mkdir()
    (d / "transforms.json").write_text("{oops")
    assert main(["simulate", "--scene", str(d), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = _err_line(capsys)
    assert str(d) in err and "malformed JSON" in err


def test_gen_dataset_loads_back_as_a_scene(tmp_path):
    import numpy as np

    import geoweather as gw

    ds = tmp_path / "ds"
    assert main(["gen", str(ds), "--scene", "synthetic:box_under_roof", "--views", "4", "--resolution", "16x12", "--quiet"]) == 0
    assert len(list((ds / "images").iterdir())) == 4
    scene = gw.load_scene(ds)
    src = gw.load_scene("synthetic:box_under_roof")
    np.testing.assert_array_equal(scene.face_labels, src.face_labels)  # labels survive the PLY
    assert len(scene.default_cameras(4, width=16, height=12)) == 4
    assert main(["gen", str(ds), "--views", "4", "--quiet"]) == 2  # no silent overwrite


def test_cameras_from_orbit_and_from_a_transforms_json(tmp_path):
    from geoweather.cameras import Camera
    from geoweather.io.transforms import write_transforms

    assert main(["simulate", "--scene", "synthetic:plane", "--cameras", "orbit", "--frames", "2",
                 "--resolution", "16x10", "--out", str(tmp_path / "o"), "--quiet"]) == 0
    cam = Camera.look_at([0, -6, 3], [0, 0, 0], width=32, height=20)
    write_transforms(tmp_path / "t.json", [cam])
    assert main(["simulate", "--scene", "synthetic:plane", "--cameras", str(tmp_path / "t.json"), "--frames", "1",
                 "--resolution", "16x10", "--out", str(tmp_path / "t"), "--quiet"]) == 0
    m = json.loads((tmp_path / "t" / "manifest.json").read_text())
    assert m["config"]["cameras"][0]["width"] == 16  # resized to the run's resolution


@pytest.mark.parametrize("content, needle", [
    (b"\xff\xfe\x00garbage", "not UTF-8"),
    ("scene = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested deeper"),
    (b'out = "x"\noverwrite = "false"\n', "overwrite: expected true or false"),
    (b'out = "x"\nframes = 2.5\n', "frames: expected an integer"),
    (b'out = "x"\n[fog]\nvisibility_m = true\n', "fog.visibility_m: expected a number"),
])
def test_config_files_that_are_not_what_they_claim_are_one_line(tmp_path, capsys, content, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(content)
    assert main(["simulate", str(cfg), "--quiet"]) == 2
    err = _err_line(capsys)
    assert needle in err and str(cfg) in err


def test_a_folder_given_as_the_config_file_is_one_line(tmp_path, capsys):
    assert main(["simulate", str(tmp_path)]) == 2
    assert "is a folder, not a config file" in _err_line(capsys)


def test_a_config_file_that_is_a_fifo_or_a_device_is_one_line_not_a_hang(tmp_path, capsys):
    import os

    fifo = tmp_path / "c.toml"
    os.mkfifo(fifo)  # no writer: open() would block forever
    assert main(["simulate", str(fifo)]) == 2
    assert "named pipe (FIFO)" in _err_line(capsys)
    assert main(["simulate", "/dev/zero"]) == 2
    assert "is a device" in _err_line(capsys)


@pytest.mark.parametrize("faces, needle", [([[0, 1, 7]], "face 0 indexes vertex [0, 1, 7]"), ([[0, 1, -2]], "negative or out of range")])
def test_a_mesh_with_bad_face_indices_is_one_line(tmp_path, capsys, faces, needle):
    import numpy as np

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4")
    f = np.array(faces, "<i4")
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, f
    (tmp_path / "m.ply").write_bytes(head + v.tobytes() + rec.tobytes())
    assert main(["simulate", "--scene", str(tmp_path / "m.ply"), "--resolution", "8x6", "--frames", "1",
                 "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = _err_line(capsys)
    assert needle in err or "index" in err


@pytest.mark.parametrize("args, needle", [
    (["--frames", "1000000000"], "frames: must be in 1..100000"),
    (["--seed", "-1"], "seed: must be an integer in 0..4294967295"),
    (["--resolution", "8192x8192"], "needs ~"),
    (["--flood", "--flood-mode", "basin", "--flood-basin-cell-m", "1e-4"], "flood.basin_cell_m: a ground height map"),
    (["--snow-metaball-size-m", "1e-4", "--snow-depth-m", "5e-5"], "snow.metaball_size_m: the cover region"),
    (["--flood-wave-frequency-per-m", "1e9"], "flood.wave_frequency_per_m: must be in [0.0, 100.0]"),
    (["--snow", "--snow-export-mesh", "/no/such/folder/cover.ply"], "snow.export_mesh: the folder"),
    (["--snow", "--snow-export-mesh", "/proc/cover.ply"], "snow.export_mesh: '/proc/cover.ply' is under /proc, a virtual"),
])
def test_sizes_that_cannot_fit_are_refused_with_the_number(tmp_path, capsys, args, needle):
    out = tmp_path / "r"
    rc = main(["simulate", "--scene", "synthetic:plane", "--resolution", "16x10", "--frames", "1", "--out", str(out), "--quiet", *args])
    assert rc == 2
    assert needle in _err_line(capsys)


def test_gen_refuses_a_view_count_it_cannot_hold(tmp_path, capsys):
    assert main(["gen", str(tmp_path / "ds"), "--views", "1000000000", "--quiet"]) == 2
    assert "views: must be in 1..20000" in _err_line(capsys)
    assert not (tmp_path / "ds").exists()


def test_an_os_error_mid_run_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    import errno

    import geoweather.io.outputs as outputs

    def full(path, data):
        if path.suffix == ".png":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    real = outputs.atomic_write_bytes
    monkeypatch.setattr(outputs, "atomic_write_bytes", full)
    rc = main(["simulate", "--scene", "synthetic:plane", "--resolution", "8x6", "--frames", "1", "--out", str(tmp_path / "r"), "--quiet"])
    assert rc == 1
    err = _err_line(capsys)
    assert "No space left on device (disk full)" in err and "--resume" in err


@pytest.mark.parametrize("command", ["demo", "simulate", "gen", "bench", "view", "reconstruct", "sweep"])
def test_help_of_every_subcommand_prints(command, capsys):
    # a field doc with a bare "%" ("5 % relative RMSE") made argparse's --help itself a traceback
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert "usage: geoweather" in capsys.readouterr().out
