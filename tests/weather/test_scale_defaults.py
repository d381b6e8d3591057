"""Snow sizes and the rain / snowfall spawn box on a scene whose metres are assumed (a capture in
arbitrary units): chosen at prepare from the distance its cameras see it from, said in the
layer's description; a scene with a known scale, and values given, keep theirs (the config keeps
None either way)."""
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.geometry.scene_frame import Estimate, SceneFrame
from geoweather.scene.appearance import MeshAppearance
from geoweather.scene.scene import Scene
from geoweather.weather import Rain, Snow, Snowfall
from geoweather.weather.precipitation.rain import (AHEAD_VIEW_DISTANCES, BOX_VIEW_DISTANCES, DEFAULT_BOX_AHEAD_M,
                                                   DEFAULT_BOX_M, spawn_box)
from geoweather.weather.snow.snow import DEFAULT_DEPTH_M, DEFAULT_METABALL_M, MAX_DEPTH_PER_RADIUS, METABALL_VIEW_DISTANCES


def ledge_scene(scale_method: str, distance: float = 1.0) -> Scene:
    """A 2 x 2 wall at y = distance with a 0.5-deep ledge at its foot (something for snow to lie
    on), seen by two cameras at the origin looking at the wall."""
    d = distance
    v = np.array([[-1, d, -1], [1, d, -1], [1, d, 1], [-1, d, 1],
                  [-1, d - 0.5, -1], [1, d - 0.5, -1]], np.float32)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 1, 0], [4, 5, 1]], np.int64)
    cams = [Camera.look_at((x, 0.0, 0.2), (x, d, -0.2), width=32, height=24) for x in (-0.3, 0.3)]
    frame = SceneFrame(scale_est=Estimate(scale_method, 0.25))
    return Scene("ledge", v, f, np.zeros(len(f), np.uint8), MeshAppearance(np.full((len(f), 3), 0.5, np.float32)),
                 camera_path=lambda n, w, h: [c.resized(w, h) for c in cams[:n]], frame=frame)


def test_snow_on_an_assumed_scale_is_sized_to_the_view_distance():
    scene = ledge_scene("object_distance", distance=2.0)
    dist = scene.view_distance_m
    assert scene.scale_is_assumed and 2.0 <= dist < 2.1  # the axes look a little down at the wall
    sizes = Snow().scene_sizes(scene)
    depth, size, how = sizes.depth_m, sizes.radius_m, sizes.how
    assert size == pytest.approx(METABALL_VIEW_DISTANCES * dist, rel=1e-6)
    assert depth == pytest.approx(size * DEFAULT_DEPTH_M / DEFAULT_METABALL_M, rel=1e-6)
    assert "assumed" in how


@pytest.mark.parametrize("method", ["given", "metric_depth", "synthetic"])
def test_snow_on_a_known_scale_keeps_the_metric_defaults(method):
    sizes = Snow().scene_sizes(ledge_scene(method))
    assert (sizes.depth_m, sizes.radius_m) == (DEFAULT_DEPTH_M, DEFAULT_METABALL_M)
    assert "known scale" in sizes.how


@pytest.mark.parametrize("kw, expected", [
    ({"metaball_size_m": 1.0}, (0.15, 1.0)), ({"depth_m": 0.3}, (0.3, 0.5)), ({}, (0.15, 0.5)),
])
def test_snow_on_a_known_scale_fills_a_missing_size_from_the_default_alone(kw, expected):
    """main's values: the missing one is its default, whatever the other is given as."""
    sizes = Snow(**kw).scene_sizes(ledge_scene("given"))
    assert (sizes.depth_m, sizes.radius_m) == expected
    for field in kw:
        assert f"{field} as given" in sizes.how


@pytest.mark.parametrize("kw", [{"depth_m": 0.45}, {"metaball_size_m": 0.1}])
def test_snow_depth_over_the_ball_on_a_known_scale_is_a_config_error(kw):
    """0.45 m over the default 0.5 m ball, or the default 0.15 m over a 0.1 m ball: refused as on
    main (only a ball chosen for an assumed scale is raised to depth / 0.8)."""
    with pytest.raises(ConfigError, match="snow.depth_m: at most 0.8 x metaball_size_m"):
        Snow(**kw).scene_sizes(ledge_scene("given"))
    sizes = Snow(**kw).scene_sizes(ledge_scene("object_distance"))
    assert sizes.depth_m <= MAX_DEPTH_PER_RADIUS * sizes.radius_m + 1e-12


def test_snow_given_sizes_are_kept_on_an_assumed_scale():
    scene = ledge_scene("camera_height")
    sizes = Snow(depth_m=0.2, metaball_size_m=0.4).scene_sizes(scene)
    assert (sizes.depth_m, sizes.radius_m) == (0.2, 0.4)
    # A depth alone: the ball chosen for the scene, but never under depth / 0.8.
    sizes = Snow(depth_m=0.3).scene_sizes(scene)
    assert sizes.depth_m == 0.3 and sizes.radius_m == pytest.approx(0.3 / MAX_DEPTH_PER_RADIUS)


def test_snow_layer_describes_the_sizes_it_built_with():
    scene = ledge_scene("object_distance", distance=1.0)
    layer = Snow(style_strength=0.0).prepare(scene, scene.overview_cameras(2, width=32, height=24))
    d = layer.describe()
    assert d["metaball_size_m"] == pytest.approx(METABALL_VIEW_DISTANCES * scene.view_distance_m, rel=1e-6)
    assert "assumed" in d["sizes"] and layer.config.depth_m == pytest.approx(d["depth_m"])


def test_snow_of_no_depth_on_an_assumed_scale_is_still_no_snow():
    layer = Snow(depth_m=0.0).prepare(ledge_scene("object_distance"), [])
    assert layer.cover is None and layer.config.metaball_size_m > 0


def test_spawn_box_on_an_assumed_scale_follows_the_view_distance():
    scene = ledge_scene("object_distance", distance=1.5)
    box, ahead, k, how = spawn_box(None, None, scene)
    dist = scene.view_distance_m
    assert box == pytest.approx(tuple(dist * b for b in BOX_VIEW_DISTANCES), rel=1e-6)
    assert ahead == pytest.approx(AHEAD_VIEW_DISTANCES * dist, rel=1e-6)
    assert k == pytest.approx(box[0] / DEFAULT_BOX_M[0]) and "assumed" in how


def test_spawn_box_on_a_known_scale_or_without_a_scene_is_the_default():
    assert spawn_box(None, None, ledge_scene("given"))[:3] == (DEFAULT_BOX_M, DEFAULT_BOX_AHEAD_M, 1.0)
    assert spawn_box(None, None, None)[:3] == (DEFAULT_BOX_M, DEFAULT_BOX_AHEAD_M, 1.0)
    # Given values are kept wherever: a given box is no box chosen for the scene (k = 1).
    assert spawn_box((2.0, 2.0, 1.0), 0.5, ledge_scene("object_distance"))[:3] == ((2.0, 2.0, 1.0), 0.5, 1.0)


def test_rain_on_an_assumed_scale_keeps_the_streak_cover_of_the_default_box():
    scene = ledge_scene("object_distance", distance=1.0)
    rain = Rain(rate_mm_h=5.0)
    box, _, n, how = rain.spawn(scene)
    k = box[0] / DEFAULT_BOX_M[0]
    assert n == pytest.approx(rain.drops_in(DEFAULT_BOX_M) * k * k, rel=0.01)  # 1 / k the density in k^3 the volume
    assert "density" in how
    assert rain.spawn(ledge_scene("given"))[2] == rain.n_drops  # known scale: the rate's, as before
    assert Rain(rate_mm_h=5.0, count=123).spawn(scene)[2] == 123


def test_rain_and_snowfall_layers_use_the_chosen_box():
    scene = ledge_scene("object_distance", distance=1.0)
    cams = scene.overview_cameras(1, width=32, height=24)
    for cfg in (Rain(rate_mm_h=2.0, splashes=False), Snowfall(count=100)):
        layer = cfg.prepare(scene, cams)
        assert layer.box_m == pytest.approx(tuple(scene.view_distance_m * b for b in BOX_VIEW_DISTANCES), rel=1e-6)
        assert "assumed" in layer.describe()["box_from"]
        box = layer.box_for(cams[0])
        assert max(box.size) < 2.0
