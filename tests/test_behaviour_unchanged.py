"""Behaviour pins: frames recorded on the code before issue 15's restructuring, re-rendered and
compared bit for bit (np.array_equal on rgb, depth and labels).

The references in tests/data/frames_before_issue15.npz were written by running this file as a
script on the unchanged code (`PYTHONPATH=. python3 tests/test_behaviour_unchanged.py --record`): the demo's
first frame (the street's drive, fog at 80 m) and one frame per weather, and all of them together,
on synthetic:street at 96x54, supersample 1 (the default), seed 7, t = 0.5 s. A moved module, a
contract, a registry or a restructured kernel must leave every one of these frames unchanged; a
change that is meant to alter what a frame shows records new references in its own commit.

Re-recorded once, on d13ccba (main's other branches, none of issue 15's changes), after the
finite-extent fog (492a8b7) moved 1063 values of the "all" frame by at most 2.4e-7; the issue-15
tree merged with those branches renders all nine frames bit-identical to that recording.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REF = Path(__file__).resolve().parent / "data" / "frames_before_issue15.npz"
WIDTH, HEIGHT = 96, 54
SEED = 7
T = 0.5
PATH_FRAMES = 60  # the demo's drive
CAMERA_INDEX = 6  # a camera a little way into the drive, with the street ahead


def _cases():
    import geoweather as gw

    return {
        "demo": (0, 0.0, 0, [gw.Fog(visibility_m=80.0)]),
        "fog": (CAMERA_INDEX, T, SEED, [gw.Fog(visibility_m=60.0, height_falloff_m=8.0)]),
        "smog": (CAMERA_INDEX, T, SEED, [gw.Smog()]),
        "flood": (CAMERA_INDEX, T, SEED, [gw.Flood()]),
        "flood_basin": (CAMERA_INDEX, T, SEED, [gw.Flood(mode="basin", level_m=0.3)]),
        "snow": (CAMERA_INDEX, T, SEED, [gw.Snow(depth_m=0.1)]),
        "rain": (CAMERA_INDEX, T, SEED, [gw.Rain(count=3000)]),
        "snowfall": (CAMERA_INDEX, T, SEED, [gw.Snowfall(count=3000)]),
        "all": (CAMERA_INDEX, T, SEED, [gw.Snow(depth_m=0.1), gw.Flood(), gw.Rain(count=2000),
                                          gw.Snowfall(count=2000), gw.Fog(visibility_m=120.0)]),
    }


def _street():
    import geoweather as gw

    return gw.load_scene("synthetic:street")


def render_case(scene, name: str):
    import geoweather as gw

    index, t, seed, weather = _cases()[name]
    cams = scene.default_cameras(PATH_FRAMES, width=WIDTH, height=HEIGHT)
    (frame,) = gw.simulate(scene, weather, [cams[index]], resolution=(WIDTH, HEIGHT), t0=t, seed=seed,
                           progress=False)
    return frame


@pytest.fixture(scope="module")
def street_full():
    return _street()


@pytest.fixture(scope="module")
def reference():
    return np.load(REF)


@pytest.mark.parametrize("name", list(_cases()) if REF.exists() else [])
def test_frame_is_bit_identical_to_the_recorded_one(street_full, reference, name):
    frame = render_case(street_full, name)
    for key in ("rgb", "depth", "labels"):
        ref = reference[f"{name}/{key}"]
        got = getattr(frame, key)
        assert got.dtype == ref.dtype and got.shape == ref.shape, (name, key)
        assert np.array_equal(got, ref, equal_nan=True), (
            f"{name}/{key}: {int(np.sum(got != ref))} of {got.size} values differ "
            f"(max |diff| {np.nanmax(np.abs(got.astype(np.float64) - ref)):.3g})")


def test_every_case_has_a_reference(reference):
    assert sorted({k.split('/')[0] for k in reference.files}) == sorted(_cases())


def _record() -> None:
    scene = _street()
    arrays = {}
    for name in _cases():
        f = render_case(scene, name)
        again = render_case(scene, name)  # a frame is a pure function of its inputs: check before pinning it
        for key in ("rgb", "depth", "labels"):
            assert np.array_equal(getattr(f, key), getattr(again, key), equal_nan=True), (name, key)
            arrays[f"{name}/{key}"] = getattr(f, key)
        print(name, "ok", flush=True)
    REF.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REF, **arrays)
    print("wrote", REF, REF.stat().st_size, "bytes")


if __name__ == "__main__":
    if "--record" in sys.argv:
        _record()
