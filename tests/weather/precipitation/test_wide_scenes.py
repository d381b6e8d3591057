"""Sizes that cannot fit, made bounded: rain over a mesh far wider than any map could cover.

A fall map (and a puddle map) over the whole of a 1e6-m-wide mesh would need ~11 PB; the maps
cover the cameras' neighbourhood instead (`shelter.MAP_REACH_M`), where they agree with the map of
the whole scene, and a street lies inside that neighbourhood whole (its maps are unchanged)."""
from __future__ import annotations

import numpy as np

from geoweather.cameras import Camera
from geoweather.scene.sources import load_scene
from geoweather.weather import Rain
from geoweather.weather.precipitation._reference import sheltered_reference
from geoweather.weather.precipitation.shelter import MAP_REACH_M, build_fall_map, camera_neighbourhood
from geoweather.weather.precipitation.rain import DEFAULT_BOX_AHEAD_M, DEFAULT_BOX_M


def _wide_scene(tmp_path, half_width_m: float):
    from geoweather.io.ply import labelled_mesh_bytes

    s = half_width_m
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0],
                  [-2, -2, 2.5], [2, -2, 2.5], [2, 2, 2.5], [-2, 2, 2.5]], np.float32)  # ground and a 4 m roof
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int64)
    path = tmp_path / "wide.ply"
    path.write_bytes(labelled_mesh_bytes(v, f, np.array([1, 1, 4, 4], np.uint8)))
    return load_scene(path, up="+z", metres_per_unit=1.0)


def _camera():
    return Camera.look_at((0.0, -12.0, 3.0), (0.0, 0.0, 1.0), width=32, height=18)


def test_rain_over_a_mesh_too_wide_for_a_whole_map_is_bounded_by_the_cameras(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOWEATHER_MEMORY_GB", "1")
    scene = _wide_scene(tmp_path, 5e5)
    cam = _camera()
    for weather in (Rain(count=100, puddles=1.0),):  # Snowfall's FallingLayer: the same maps
        layer = weather.prepare(scene, [cam], seed=0)
        fmap = layer.fall_map
        extent = np.array(fmap.dist.shape) * fmap.cell_m
        assert extent.max() < 2 * (MAP_REACH_M + 40)  # the neighbourhood, not 1e6 m
        # under the roof, next to the camera: sheltered, as the exact per-point rays say
        p = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
        ref = sheltered_reference(scene.caster, p, np.tile(fmap.fall_dir, (2, 1)))
        assert ref.tolist() == [True, False]
        assert fmap.sheltered(p).tolist() == ref.tolist()


def test_maps_of_a_scene_inside_the_cameras_neighbourhood_are_those_of_the_whole_scene():
    street = load_scene("synthetic:street")
    from geoweather.api import camera_path
    from geoweather.run_config import RunConfig

    cams = camera_path(street, RunConfig(resolution=(32, 18), frames=8))
    reach = MAP_REACH_M + float(np.linalg.norm(DEFAULT_BOX_M)) + DEFAULT_BOX_AHEAD_M
    assert np.array_equal(camera_neighbourhood(street.bounds, cams, up=street.up, reach_m=reach), street.bounds)


def test_a_cut_map_agrees_with_the_whole_map_inside_the_neighbourhood():
    roof = load_scene("synthetic:box_under_roof")
    down = np.array([0.0, 0.0, -1.0])
    whole = build_fall_map(roof.caster, roof.bounds, up=roof.up, fall_dir=down)
    cam = Camera.look_at((1.0, -2.0, 2.0), (0.0, 0.0, 1.0), width=32, height=18)
    cut_bounds = camera_neighbourhood(roof.bounds, [cam], up=roof.up, reach_m=3.0)
    assert (cut_bounds[1, :2] - cut_bounds[0, :2] < roof.bounds[1, :2] - roof.bounds[0, :2]).any()
    cut = build_fall_map(roof.caster, cut_bounds, up=roof.up, fall_dir=down)
    rng = np.random.default_rng(1)
    p = rng.uniform(cut_bounds[0] + 0.2, cut_bounds[1] - 0.2, (5000, 3))
    assert (cut.sheltered(p) != whole.sheltered(p)).mean() < 0.002  # cell-edge placement only
