import json

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError


def _run(out, **kw):
    scene = gw.load_scene("synthetic:plane")
    return gw.simulate(scene, [gw.Fog(visibility_m=30)], resolution=(16, 10), n_frames=3, out=out, progress=False, **kw)


def test_run_folder_is_complete(tmp_path):
    out = tmp_path / "run"
    frames = _run(out)
    assert len(frames) == 3
    for sub in ("frames", "depth", "labels"):
        assert len(list((out / sub).iterdir())) == 3
    assert (out / "video.mp4").stat().st_size > 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["seed"] == 0 and m["config"]["weather"][0]["type"] == "fog"
    assert "numpy" in m["versions"] and "per_frame_median_s" in m["timings"]
    assert not (out / "progress.json").exists()
    assert not [p for p in out.rglob("*") if "partial" in p.name]
    np.testing.assert_array_equal(np.load(out / "depth" / "00001.npy"), frames[1].depth)


def test_existing_run_is_not_overwritten_unless_asked(tmp_path):
    out = tmp_path / "run"
    _run(out)
    before = (out / "manifest.json").read_text()
    with pytest.raises(ConfigError, match="--overwrite"):
        _run(out)
    assert (out / "manifest.json").read_text() == before
    _run(out, overwrite=True)


def test_a_folder_that_is_not_a_run_is_never_touched(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(ConfigError, match="not a geoweather run"):
        _run(out, overwrite=True)
    assert (out / "thesis.tex").read_text() == "precious"


def test_interrupted_run_resumes_with_only_missing_frames(tmp_path):
    out = tmp_path / "run"
    _run(out)
    # Simulate an interruption after frame 0: drop the manifest and two frames, restore progress.
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").unlink()
    from geoweather.io.outputs import fingerprint

    (out / "progress.json").write_text(json.dumps({"fingerprint": fingerprint(m["config"])}))
    for i in (1, 2):
        (out / "frames" / f"{i:05d}.png").unlink()
    with pytest.raises(ConfigError, match="--resume"):
        _run(out)
    frames = _run(out, resume=True)
    assert [f.index for f in frames] == [1, 2]
    assert (out / "manifest.json").exists() and (out / "frames" / "00002.png").exists()


def test_resume_refuses_a_different_config(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "progress.json").write_text(json.dumps({"fingerprint": "something-else"}))
    with pytest.raises(ConfigError, match="another config"):
        _run(out, resume=True)


def test_manifest_is_standard_json_even_with_infinite_values(tmp_path):
    from geoweather.io.outputs import strict_json

    assert strict_json({"a": [float("inf"), 1.0, float("nan")], "b": np.float32(2)}) == {"a": ["inf", 1.0, "nan"], "b": 2.0}
    out = tmp_path / "run"
    gw.simulate(gw.load_scene("synthetic:plane"), [gw.Fog(visibility_m=30)], resolution=(8, 6), n_frames=1, out=out, progress=False)
    json.loads((out / "manifest.json").read_text(), parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


# --- a run folder says it is one; overwrite deletes only geoweather's own files ---------------
def test_marker_is_written_first_and_a_foreign_folder_with_frames_is_refused(tmp_path):
    from geoweather.io.outputs import MARKER

    out = tmp_path / "run"
    _run(out)
    assert json.loads((out / MARKER).read_text()) == {"geoweather": "run", "format": 1}
    photos = tmp_path / "photos"
    (photos / "frames").mkdir(parents=True)
    (photos / "frames" / "00000.png").write_bytes(b"my holiday")
    for kw in ({}, {"overwrite": True}, {"resume": True}):
        with pytest.raises(ConfigError, match="not a geoweather run folder"):
            _run(photos, **kw)
    assert (photos / "frames" / "00000.png").read_bytes() == b"my holiday"


def test_overwrite_deletes_only_what_geoweather_made(tmp_path):
    out = tmp_path / "run"
    _run(out)
    (out / "frames" / "holiday.jpg").write_bytes(b"mine")
    (out / "notes.txt").write_text("mine too")
    _run(out, overwrite=True)
    assert (out / "frames" / "holiday.jpg").read_bytes() == b"mine" and (out / "notes.txt").read_text() == "mine too"
    assert len(list((out / "frames").glob("*.png"))) == 3 and (out / "manifest.json").exists()


def test_a_run_folder_is_locked_while_it_renders(tmp_path):
    from geoweather.io.outputs import RunFolder

    out = tmp_path / "run"
    held = RunFolder(out, {"a": 1})
    try:
        with pytest.raises(ConfigError, match="another geoweather process"):
            RunFolder(out, {"a": 2}, overwrite=True)
        assert (out / "progress.json").exists()  # the racing overwrite deleted nothing
    finally:
        held.close()
    RunFolder(out, {"a": 2}, overwrite=True).close()


def test_a_video_killed_mid_encoding_does_not_block_resume(tmp_path):
    from geoweather.io.outputs import VIDEO_TMP, fingerprint

    out = tmp_path / "run"
    _run(out)
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").unlink()
    (out / "video.mp4").unlink()
    (out / "progress.json").write_text(json.dumps({"fingerprint": fingerprint(m["config"])}))
    (out / VIDEO_TMP).write_bytes(b"half a video")  # what kill -9 during encoding leaves
    (out / "frames" / ".00001.png.abc.partial").write_bytes(b"half a frame")
    assert _run(out, resume=True) == []  # every frame was there
    assert (out / "video.mp4").stat().st_size > 0 and not [p for p in out.rglob("*") if "partial" in p.name]


@pytest.mark.parametrize("where", ["/proc/geoweather-run", "FILE/sub"])
def test_output_location_is_checked_before_any_work(tmp_path, where):
    f = tmp_path / "afile"
    f.write_text("x")
    out = where.replace("FILE", str(f))
    with pytest.raises(ConfigError, match="virtual file system|is a file, not a folder"):
        _run(out)


def test_a_full_disk_is_one_error_and_the_run_resumes(tmp_path, monkeypatch):
    import errno

    import geoweather.io.outputs as outputs

    out = tmp_path / "run"
    real = outputs.atomic_write_bytes
    calls = []

    def full(path, data):
        calls.append(path)
        if "frames" in str(path) and path.name == "00001.png":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(outputs, "atomic_write_bytes", full)
    with pytest.raises(OSError, match="No space left"):
        _run(out)
    assert (out / "frames" / "00000.png").exists() and not (out / "manifest.json").exists()
    monkeypatch.setattr(outputs, "atomic_write_bytes", real)
    frames = _run(out, resume=True)
    assert 1 in [f.index for f in frames] and (out / "manifest.json").exists()  # frame 2 may have been written
    assert len(list((out / "frames").glob("*.png"))) == 3


def test_a_read_only_location_is_refused_before_work(tmp_path, monkeypatch):
    import os

    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p).startswith(str(tmp_path)) else real(p, mode))
    with pytest.raises(ConfigError, match="not writable"):
        _run(tmp_path / "run")


def test_files_are_written_with_the_umask_mode(tmp_path):
    import os

    from geoweather.io.atomic import FILE_MODE

    out = tmp_path / "run"
    _run(out)
    umask = os.umask(0o022)
    os.umask(umask)
    assert FILE_MODE == 0o666 & ~umask
    for p in (out / "frames" / "00000.png", out / "depth" / "00000.npy", out / "manifest.json"):
        assert p.stat().st_mode & 0o777 == FILE_MODE, p


def test_resume_of_a_finished_run_is_nothing_to_do_and_another_config_is_refused(tmp_path, capsys):
    # a kill landing after the last write left a finished run: `--resume` again (a retry loop)
    # refused it for ever ("a finished run exists"); it is done, and says so
    import geoweather as gw
    from geoweather.config import ConfigError

    out = tmp_path / "run"
    kw = dict(resolution=(16, 9), n_frames=2, out=out, progress=False, video=False)
    gw.simulate("synthetic:plane", [gw.Fog(visibility_m=50)], **kw)
    before = {p.name: p.read_bytes() for p in (out / "frames").iterdir()}
    assert gw.simulate("synthetic:plane", [gw.Fog(visibility_m=50)], resume=True, **kw) == []
    assert "the run is complete; nothing to resume" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in (out / "frames").iterdir()} == before
    import pytest

    with pytest.raises(ConfigError, match="a finished run with another config exists"):
        gw.simulate("synthetic:plane", [gw.Fog(visibility_m=80)], resume=True, **kw)


def test_a_run_killed_while_writing_its_marker_resumes(tmp_path):
    # kill -9 in the first milliseconds left only the marker's temporary file; every later
    # --resume (or a plain run) was refused: "exists and is not a geoweather run folder"
    import geoweather as gw

    out = tmp_path / "run"
    out.mkdir()
    (out / "..geoweather-run.x1y2z3.partial").write_text('{"geoweather": "run"')
    gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, out=out, resume=True, progress=False, video=False)
    assert (out / "manifest.json").is_file() and not list(out.glob("*.partial"))
    other = tmp_path / "mine"
    other.mkdir()
    (other / ".notes.partial").write_text("a user's")  # any other temporary-looking file is still foreign
    import pytest

    from geoweather.config import ConfigError

    with pytest.raises(ConfigError, match="not a geoweather run folder"):
        gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, out=other, progress=False, video=False)
    (out / ".notes.partial").write_text("a user's")  # in a run folder: not taken for a killed write's leftover
    (out / "frames" / ".00000.png.k9.partial").write_bytes(b"half a png")
    gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, out=out, overwrite=True, progress=False, video=False)
    assert (out / ".notes.partial").read_text() == "a user's" and not (out / "frames" / ".00000.png.k9.partial").exists()


def test_a_racing_overwrite_is_refused_before_its_scene_loads(tmp_path, monkeypatch):
    import geoweather as gw
    import geoweather.api as api
    from geoweather.io.outputs import RunFolder

    out = tmp_path / "run"
    held = RunFolder(out, {"a": 1})  # a run rendering into `out`
    monkeypatch.setattr(api, "load_scene", lambda *a, **k: pytest.fail("the scene was loaded before the lock was seen"))
    try:
        with pytest.raises(ConfigError, match="another geoweather process"):
            gw.simulate("synthetic:street", resolution=(16, 9), n_frames=1, out=out, overwrite=True, progress=False)
    finally:
        held.close()


def test_a_run_folder_whose_frames_folder_is_a_link_is_refused(tmp_path):
    # o/frames linked to the user's photos/frames: --overwrite then wrote 00000.png over the user's
    import geoweather as gw

    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "00000.png").write_bytes(b"the user's photo")
    out = tmp_path / "run"
    gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, out=out, progress=False, video=False)
    import shutil

    shutil.rmtree(out / "frames")
    (out / "frames").symlink_to(photos)
    with pytest.raises(ConfigError, match="frames: is a link"):
        gw.simulate("synthetic:plane", resolution=(16, 9), n_frames=1, out=out, overwrite=True, progress=False, video=False)
    assert (photos / "00000.png").read_bytes() == b"the user's photo"


def test_resume_after_a_weather_config_gained_a_field(tmp_path, capsys):
    # a run started before a release that gave Fog a new field (at its old behaviour) resumes: its
    # progress.json has no such field, and the field at its default does not name the run
    from geoweather.io.outputs import fingerprint

    out = tmp_path / "run"
    _run(out)
    progress = {"config": json.loads((out / "manifest.json").read_text())["config"]}
    del progress["config"]["weather"][0]["height_falloff_m"]  # the field the old release did not have
    progress["fingerprint"] = fingerprint(progress["config"])
    (out / "manifest.json").unlink()
    (out / "progress.json").write_text(json.dumps(progress))
    (out / "frames" / "00002.png").unlink()
    assert [f.index for f in _run(out, resume=True)] == [2]
    # ... but a field away from its default is another run
    (out / "manifest.json").unlink()
    progress["config"]["weather"][0]["visibility_m"] = 12.5
    (out / "progress.json").write_text(json.dumps(progress))
    with pytest.raises(ConfigError, match="another config"):
        _run(out, resume=True)
