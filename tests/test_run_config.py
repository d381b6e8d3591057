"""RunConfig and the one typed check: every field of every config, from Python, TOML and flags,
is either taken with its declared type or refused in one line that names it (exit 2)."""
import dataclasses
import json
import math
import typing

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import geoweather as gw
import geoweather.cli as cli
from geoweather.config import ConfigError, check_type
from geoweather.run_config import MAX_FRAMES, RunConfig

CONFIGS = [*gw.WEATHERS.values(), RunConfig]
SWITCHES = {"overwrite", "resume", "video", "keep_frames", "progress"}
FIELDS = [(cls, f.name) for cls in CONFIGS for f in dataclasses.fields(cls) if f.init and f.name != "weather"]

text = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=6)
number = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**62, 2**62),
                   st.sampled_from([float("nan"), float("inf"), -float("inf"), -1, 0, -1e6, 1e30, 2.5]))
hostile = st.one_of(text, st.booleans(), number, st.none(),
                    st.lists(st.one_of(number, text, st.booleans()), max_size=5),
                    st.dictionaries(st.sampled_from(["a", "b"]), st.integers(0, 3), max_size=2))


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"


def _flag_text(v) -> str:
    return ",".join(str(x) for x in v) if isinstance(v, list) else str(v)


def _stays_normal(cls, name, value):
    """An accepted value already has its declared type: checking it again changes nothing."""
    tp = typing.get_type_hints(cls)[name]
    again = check_type(name, tp, value, allow_inf=name in getattr(cls, "infinite_ok", ()))
    assert again == value or (isinstance(value, float) and math.isinf(value))
    assert not isinstance(value, float) or not math.isnan(value)
    if tp is int or tp is float:
        assert type(value) is tp


_PARSER = []


@pytest.fixture
def captured(monkeypatch):
    """The CLI with its render replaced (what simulate would have run) and its parser built once."""
    seen = []
    monkeypatch.setattr(cli, "_simulate", lambda run: seen.append(run) or 0)
    if not _PARSER:
        _PARSER.append(cli.build_parser())
    monkeypatch.setattr(cli, "build_parser", lambda: _PARSER[0])
    return seen


@settings(derandomize=True, max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(field=st.sampled_from(FIELDS), value=hostile, route=st.sampled_from(["python", "toml", "flag"]))
def test_every_field_is_typed_or_named_in_one_line(tmp_path_factory, captured, capsys, field, value, route):
    cls, name = field
    if route == "python":
        try:
            obj = cls(**{name: value})
        except ConfigError as e:
            assert name in str(e) and "\n" not in str(e)
            return
        _stays_normal(cls, name, getattr(obj, name))
        return
    if route == "flag":
        assume(name not in SWITCHES and value is not None and not isinstance(value, dict))
        if cls is RunConfig:
            assume(name in cli.RUN_FLAG_FIELDS)
            flag = f"--{name}"
            args = [flag, _flag_text(value)] if name != "resolution" else [flag, "x".join(map(str, value)) if isinstance(value, list) else str(value)]
        else:
            flag = cli._flag(cls.name, name)
            args = [flag, _flag_text(value)]
        argv = ["simulate", "--out", str(tmp_path_factory.mktemp("o") / "r"), *args]
    else:
        assume(value is not None)
        cfg = tmp_path_factory.mktemp("t") / "c.toml"
        body = f"{name} = {_toml(value)}\n" if cls is RunConfig else f"[{cls.name}]\n{name} = {_toml(value)}\n"
        head = "" if (cls is RunConfig and name == "out") else f'out = "{cfg.parent / "r"}"\n'
        cfg.write_text(head + body)
        argv = ["simulate", str(cfg)]
        flag = name
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    if rc == 0:
        run = captured[-1]
        obj = run if cls is RunConfig else next(w for w in run.weather if w.name == cls.name)
        _stays_normal(cls, name, getattr(obj, name))
        assert run.keep_frames is False  # the command line never holds frames
        return
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert name in err or flag in err or "out:" in err, err


@pytest.mark.parametrize("kw, needle", [
    ({"resolution": "big"}, "resolution: expected 2 integers"),
    ({"resolution": [1]}, "resolution: expected 2 integers, got 1"),
    ({"resolution": [float("nan"), 90]}, "resolution[0]: expected an integer"),
    ({"resolution": [160.5, 90]}, "resolution[0]: expected an integer, got 160.5"),
    ({"frames": "ten"}, "frames: expected an integer"),
    ({"frames": 2.5}, "frames: expected an integer"),
    ({"frames": float("nan")}, "frames: expected an integer"),
    ({"fps": "fast"}, "fps: expected a number"),
    ({"fps": True}, "fps: expected a number, got True"),
    ({"seed": "lucky"}, "seed: expected an integer"),
    ({"seed": -1}, "seed: must be an integer in 0.."),
    ({"t0": [1, 2]}, "t0: expected a number"),
    ({"out": 3}, "out: expected a string"),
    ({"overwrite": "false"}, "overwrite: expected true or false"),
    ({"video": "no"}, "video: expected true or false"),
    ({"frames": MAX_FRAMES + 1}, "frames: must be in 1.."),
    ({"resolution": (8192, 8192)}, "resolution: a 8192x8192 frame at supersample 1 needs"),
    ({"supersample": 9}, "supersample: must be in 1..8"),
    ({"fps": 1e-320}, "fps: must be in [0.0001, 1000]"),
    ({"fps": 1e6}, "fps: must be in [0.0001, 1000]"),
])
def test_run_config_names_the_field_and_the_type(kw, needle):
    with pytest.raises(ConfigError) as e:
        RunConfig(**kw)
    assert needle in str(e.value)


def test_weather_fields_take_no_bool_for_a_number_and_no_string_from_toml():
    with pytest.raises(ConfigError, match=r"fog.visibility_m: expected a number or none, got True"):
        gw.Fog(visibility_m=True)
    with pytest.raises(ConfigError, match=r"flood.n_waves: expected an integer, got 2.5"):
        gw.Flood(n_waves=2.5)
    with pytest.raises(ConfigError, match=r"snow.wind_mps: expected 2 numbers, got 3"):
        gw.Snow(wind_mps=(1, 2, 3))
    assert gw.Flood(wind_dir=[1, 0]).wind_dir == (1.0, 0.0)  # lists from TOML become tuples
    assert gw.Flood(lobe_sharpness=float("inf")).lobe_sharpness == float("inf")  # a mirror: infinite_ok
    assert gw.Rain(count=np.int64(5), rate_mm_h=1).count == 5


def test_simulate_keeps_its_keyword_api_and_takes_a_run_config(tmp_path):
    scene = gw.load_scene("synthetic:plane")
    a = gw.simulate(scene, [gw.Fog(visibility_m=30)], resolution=(12, 8), n_frames=2, progress=False)
    run = gw.RunConfig(scene="synthetic:plane", weather=(gw.Fog(visibility_m=30),), resolution=(12, 8), frames=2, progress=False)
    b = gw.simulate(run)
    assert len(a) == len(b) == 2
    np.testing.assert_array_equal(a[1].rgb, b[1].rgb)
    with pytest.raises(ConfigError, match="frames: expected an integer"):
        gw.simulate(scene, n_frames=2.5, resolution=(12, 8), progress=False)
    with pytest.raises(TypeError, match="unexpected keyword"):
        gw.simulate(scene, n_frame=2)


def test_cli_keeps_no_frames_and_reads_negative_numbers(captured):
    assert cli.main(["simulate", "--out", "x", "--flood-level-m", "-1e6", "--t0", "-2.5"]) == 0
    run = captured[-1]
    assert run.keep_frames is False and run.t0 == -2.5 and run.weather[0].level_m == -1e6
    assert cli.join_negative_values(["--a", "-1e6", "--b", "-x", "-3"]) == ["--a=-1e6", "--b", "-x", "-3"]


def test_accepted_extremes_render_a_correct_frame():
    """Values at the edge of what is accepted give a finite frame in [0, 1], not a broken one."""
    scene = gw.load_scene("synthetic:plane")
    cam = [gw.Camera.look_at([0, -6, 1.0], [0, 0, 0.5], width=16, height=10)]
    for w in [gw.Fog(visibility_m=1e30), gw.Fog(density_per_m=0.0), gw.Flood(wave_frequency_per_m=100.0, wave_amplitude_m=0.0),
              gw.Flood(level_m=-1e6), gw.Flood(lobe_sharpness=float("inf"))]:
        f = gw.simulate(scene, [w], cam, resolution=(16, 10), progress=False)[0]
        assert np.isfinite(f.rgb).all() and f.rgb.min() >= 0 and f.rgb.max() <= 1.0 + 1e-6, w
