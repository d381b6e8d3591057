"""Splat-scene frame pins: a whole frame of a splat scene (the splat's primary view through
`SplatAppearance.shade_primary`, the tracer's shading of weather geometry behind it, the surface
layers on the splat's own surface, media, particles in the splat's sort), recorded on the code of
session 13's start (/work/wt/base13: main at 9d2beda) and compared within float32 noise
(tests/pins.py: labels exactly, floats within 1e-6 + 1e-6 |ref|, on any machine),
so "frames unchanged" claims on scene/splat_scene.py, render/tracer.py and raster/** are checked in
seconds (test_splat_pins pins the rasterizer's buffers only; test_behaviour_unchanged pins mesh
scenes; review of s13-splat).

The references in tests/data/splat_frame_pins.npz were written by running this file as a script
on that code: `PYTHONPATH=/work/wt/base13 python3 tests/scene/test_splat_frame_pins.py --record`
(box_under_roof as 15k Gaussians, one 61 x 37 camera (odd size), clear and Snow + Flood + Rain +
Snowfall + Fog at t = 0.5, seed 0). A change meant to alter these frames records new references
in its own commit, saying why."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.pins import assert_pinned

REF = Path(__file__).resolve().parents[1] / "data" / "splat_frame_pins.npz"


def render(workdir: Path) -> dict[str, np.ndarray]:
    import data_gen
    import geoweather as gw
    from data_gen.splats import mesh_splats
    from geoweather.api import prepare
    from geoweather.io.splat import SplatData, write_inria_cameras, write_splat
    from geoweather.render.compositor import render_frame
    from geoweather.scene.splat_scene import SplatSceneConfig, load_splat_scene

    s = mesh_splats(data_gen.box_under_roof(), 15_000, rng=np.random.default_rng(0))
    write_splat(workdir / "point_cloud.ply", SplatData(**s.file_fields()))
    write_inria_cameras(workdir / "cameras.json", data_gen.orbit_path(12, width=128, height=96, centre=(0, 0, 0.5),
                                                                       radius_m=7.0, height_m=3.5))
    scene = load_splat_scene(workdir / "point_cloud.ply",
                             config=SplatSceneConfig(fusion_width=96, voxel_m=0.08, up="+z", metres_per_unit=1.0))
    cam = scene.default_cameras(2, width=61, height=37)[1]
    out = {}
    for name, weather in (("clear", []), ("all", [gw.Snow(depth_m=0.1), gw.Flood(level_m=0.3), gw.Rain(count=2000),
                                                  gw.Snowfall(count=2000), gw.Fog(visibility_m=60)])):
        tracer, _ = prepare(scene, weather, [cam], seed=0)
        fr = render_frame(tracer, cam, t=0.5)
        out[f"{name}_rgb"], out[f"{name}_depth"], out[f"{name}_labels"] = fr.rgb, fr.depth, fr.labels
    return out


def test_splat_scene_frames_are_the_recorded_ones(tmp_path):
    ref = np.load(REF)
    got = render(tmp_path)
    assert set(ref.files) == set(got)
    for k in ref.files:
        # the all-weather frame amplifies another CPU's float32 noise (tests/pins.py: on an AVX-512
        # machine 48 of 2257 pixels by 1e-6 to 1e-5), and its snow on the splats has a threshold that
        # the noise flips at a few pixels (3): atol 3e-5 there, and 0.5 % of its values may move more
        tol = dict(atol=3e-5, outliers=0.005) if k == "all_rgb" else {}
        assert_pinned(got[k], ref[k], k, **tol)
    # something is pinned: the weathers change the frame, and both the splat and the sky are in it
    assert not np.array_equal(ref["clear_rgb"], ref["all_rgb"]) and len(np.unique(ref["clear_labels"])) > 1


if __name__ == "__main__" and "--record" in sys.argv:
    np.savez_compressed(REF, **render(Path(tempfile.mkdtemp(prefix="splat_frame_pins_"))))
    print("recorded", REF)
