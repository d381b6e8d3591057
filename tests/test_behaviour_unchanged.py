"""Behaviour pins: frames recorded on the code before issue 15's restructuring, re-rendered and
compared on rgb, depth and labels within float32 noise, on any machine (tests/pins.py: labels
exactly, floats within 1e-6 + 1e-6 |ref|; a change smaller than that passes).

The references in tests/data/frames_before_issue15.npz were written by running this file as a
script on the unchanged code (`PYTHONPATH=. python3 tests/test_behaviour_unchanged.py --record`): the demo's
first frame (the street's drive, fog at 80 m) and one frame per weather, and all of them together,
on synthetic:street at 96x54, supersample 1 (the default), seed 7, t = 0.5 s. A moved module, a
contract, a registry or a restructured kernel must leave every one of these frames unchanged; a
change that is meant to alter what a frame shows records new references in its own commit.

Re-recorded once, on d13ccba (main's other branches, none of issue 15's changes), after the
finite-extent fog (492a8b7) moved 1063 values of the "all" frame by at most 2.4e-7; the issue-15
tree merged with those branches renders all nine frames bit-identical to that recording.
Then the rain branch (merge 7322647: rain's motion in time) changed the rgb of rain, snowfall and
all (depth and labels unchanged); those three were re-pinned on the merged tree, where the other
six still matched. The cameras are written out (`_recorded_camera`) since the street's default
path was respaced by another branch. After main's issue-18 fixes (flood grazing crossings, basin
extent) and its own re-recording with the respaced path, all nine were re-pinned on the merged tree
with the written-out cameras (the frames now pin main's behaviour; issue 15's restructuring was
checked bit-identical at each step before).
Then "rain" and "all" were re-recorded when the rain medium got a cloud base and a far limit
(the sky had been painted the medium colour); the other seven stayed bit-identical.
Then "flood", "flood_basin" and "all" were re-recorded when the flood's default reflection lobe
quadrature became the stratified 17-point rule (issue 16: ClimateNeRF's 5 sigma points were 11 %
relative RMSE off a converged Monte Carlo of the lobe, the new default 4.3 %). With
`gw.Flood.climatenerf()` those three frames were checked bit-identical to the old recording
first; the other six stayed bit-identical (the camera-ray kernel changes no value).
Then "all" was re-recorded when media sharing the air (its fog and its rain's medium) began to be
composited together interval by interval (`physics.media.composite_media`) instead of one after
the other, which had painted the rain's far 1.5 km over the fog (max |diff| 0.033); the other
eight stayed bit-identical (one medium still goes through its own attenuate).
Then "flood", "flood_basin" and "all" were re-recorded when the flood's glossy lobe became shared
over pixel windows of up to 4 x 4 (`Flood.lobe_block`), a window spanning at most half a lobe
width (`flood.LOBE_BLOCK_MAX_SPREAD`): at these frames' 96 x 54 that is 1 x 1, all 17 points at
every pixel. Measured on the pinned camera's water (1500 pixels, relative RMSE of the reflected
radiance against a 4096-ray Monte Carlo of the same lobe): 3.8 %, where the recording's 17
points over 2 x 2 pixels were 8.7 %; at 640 x 360 on the same view (4 x 4 windows, 2 reflection
rays a pixel instead of 5) 4.5 % against 4.4 % (within issue 16's 5 %). The other six stayed
bit-identical (the faster composite of several media changes no value).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from geoweather.cameras import Camera
from tests.pins import assert_pinned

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
    (frame,) = gw.simulate(scene, weather, [_recorded_camera(index)], resolution=(WIDTH, HEIGHT), t0=t, seed=seed,
                           progress=False)
    return frame


def _recorded_camera(index: int):
    """Camera `index` of the street's 60-frame drive as it was when the frames were recorded
    (data_gen.drive_path at 42764d0), written out here so that a later change of the scene's
    default path does not move the pinned frames."""
    s = index / (PATH_FRAMES - 1)
    eye = np.array([-40.0 + 70.0 * s, -2.2 + 0.15 * np.sin(2 * np.pi * s), 1.6])
    target = eye + np.array([10.0, 0.25 * np.sin(np.pi * s), -1.2])
    return Camera.look_at(eye, target, width=WIDTH, height=HEIGHT, fov_y_deg=55.0)


@pytest.fixture(scope="module")
def street_full():
    return _street()


@pytest.fixture(scope="module")
def reference():
    return np.load(REF)


@pytest.mark.parametrize("name", list(_cases()) if REF.exists() else [])
def test_frame_is_the_recorded_one(street_full, reference, name):
    frame = render_case(street_full, name)
    for key in ("rgb", "depth", "labels"):
        assert_pinned(getattr(frame, key), reference[f"{name}/{key}"], f"{name}/{key}")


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
