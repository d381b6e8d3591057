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
