"""Snow sizes and the rain / snowfall spawn box on a scene whose metres are assumed (a capture in
arbitrary units): chosen at prepare from the distance its cameras see it from, said in the
layer's description; a scene with a known scale, and values given, keep theirs (the config keeps
None either way)."""
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.physics.particles import particle_state
from geoweather.config import ConfigError
from geoweather.geometry.scene_frame import Estimate, SceneFrame
from geoweather.scene.appearance import MeshAppearance
from geoweather.scene.scene import Scene
from geoweather.weather import Rain, Snow, Snowfall
from geoweather.weather.precipitation.rain import (AHEAD_VIEW_DISTANCES, BOX_VIEW_DISTANCES, DEFAULT_BOX_AHEAD_M,
                                                   DEFAULT_BOX_M, spawn_box)
from geoweather.weather.precipitation.snowfall import DEFAULT_FLAKES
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
    assert "assumed" in d["sizes"]
    assert d["depth_m"] == pytest.approx(d["metaball_size_m"] * DEFAULT_DEPTH_M / DEFAULT_METABALL_M, rel=1e-6)


def test_snow_of_no_depth_on_an_assumed_scale_is_still_no_snow():
    layer = Snow(depth_m=0.0).prepare(ledge_scene("object_distance"), [])
    assert layer.cover is None and layer.config.metaball_size_m > 0


def test_spawn_box_on_an_assumed_scale_follows_the_view_distance():
    scene = ledge_scene("object_distance", distance=1.5)
    box = spawn_box(scene)
    dist = scene.view_distance_m
    assert box.size_m == pytest.approx(tuple(dist * b for b in BOX_VIEW_DISTANCES), rel=1e-6)
    assert box.ahead_m == pytest.approx(AHEAD_VIEW_DISTANCES * dist, rel=1e-6)
    assert box.k == pytest.approx(box.size_m[0] / DEFAULT_BOX_M[0]) and "assumed" in box.how


def test_spawn_box_on_a_known_scale_or_without_a_scene_is_the_default():
    for scene in (ledge_scene("given"), None):
        box = spawn_box(scene)
        assert (box.size_m, box.ahead_m, box.k) == (DEFAULT_BOX_M, DEFAULT_BOX_AHEAD_M, 1.0)
    # Given values are kept wherever: a given box is no box chosen for the scene (k = 1).
    box = spawn_box(ledge_scene("object_distance"), box_m=(2.0, 2.0, 1.0), box_ahead_m=0.5)
    assert (box.size_m, box.ahead_m, box.k) == ((2.0, 2.0, 1.0), 0.5, 1.0)
    # Only the distance ahead chosen: the how says the box was given.
    assert "box_m as given" in spawn_box(ledge_scene("object_distance"), box_m=(2.0, 2.0, 1.0)).how


def test_rain_on_an_assumed_scale_keeps_the_streak_cover_of_the_default_box():
    scene = ledge_scene("object_distance", distance=1.0)
    rain = Rain(rate_mm_h=5.0)
    spawned = rain.spawn(scene)
    k = spawned.box.k
    # 1 / k the density in k^3 the volume
    assert spawned.count == pytest.approx(rain.drops_in(DEFAULT_BOX_M) * k * k, rel=0.01)
    assert "density" in spawned.how
    assert rain.drops_for(ledge_scene("given")) == rain.drops_in(DEFAULT_BOX_M)  # known scale: the rate's, as before
    assert Rain(rate_mm_h=5.0, count=123).drops_for(scene) == 123


def test_rain_and_snowfall_layers_use_the_chosen_box():
    scene = ledge_scene("object_distance", distance=1.0)
    cams = scene.overview_cameras(1, width=32, height=24)
    for cfg in (Rain(rate_mm_h=2.0, splashes=False), Snowfall(count=100)):
        layer = cfg.prepare(scene, cams)
        assert layer.box_m == pytest.approx(tuple(scene.view_distance_m * b for b in BOX_VIEW_DISTANCES), rel=1e-6)
        assert "assumed" in layer.describe()["box_from"]
        box = layer.box_for(cams[0])  # the box the frames use follows the chosen size
        assert tuple(box.size) == pytest.approx(layer.box_m)


def frame_cover(layer, camera, *, times=np.linspace(0.1, 4.0, 40), half_angle_deg=30.0, exposure_s=1 / 60) -> float:
    """The share of a cone about the view axis the particles cover, ignoring occlusion and
    overlap: the sum over particles of (diameter x (diameter + streak length)) / distance^2 over
    the cone's solid angle, averaged over times (the streak: the velocity across the line of
    sight over one exposure)."""
    cone = 2 * np.pi * (1 - np.cos(np.radians(half_angle_deg)))
    covers = []
    for t in times:
        st = particle_state(layer.pop, float(t), layer.box_for(camera))
        rel = st.positions - camera.origin
        dist = np.linalg.norm(rel, axis=1)
        sel = rel @ np.asarray(camera.forward) > dist * np.cos(np.radians(half_angle_deg))
        u = rel[sel] / dist[sel, None]
        v = st.velocities[sel]
        across = np.linalg.norm(v - (v * u).sum(1)[:, None] * u, axis=1)
        d = layer.pop.diameter_mm[sel] * 1e-3
        covers.append(float((d * (d + across * exposure_s) / dist[sel] ** 2).sum()) / cone)
    return float(np.mean(covers))


@pytest.mark.parametrize("cfg", [Rain(rate_mm_h=5.0, splashes=False, medium=False), Snowfall()], ids=["rain", "snowfall"])
def test_rain_and_snowfall_cover_of_the_frame_on_an_assumed_scale_is_the_known_scales(cfg):
    """1 / k the density in the box k times the default's: the frame's cover within 2x of the
    street-sized box's on a known scale (16,000 flakes kept in the small box covered ~150x)."""
    covers = {}
    for method in ("given", "object_distance"):
        scene = ledge_scene(method, 1.0)
        cams = scene.overview_cameras(1, width=32, height=24)
        covers[method] = frame_cover(cfg.prepare(scene, cams, seed=0), cams[0])
    assert covers["given"] > 0
    assert 0.5 < covers["object_distance"] / covers["given"] < 2.0


def test_snowfall_given_count_stays_on_an_assumed_scale_and_the_default_is_scaled():
    scene = ledge_scene("object_distance", 1.0)
    n, how = Snowfall().flakes_for(scene)
    k = spawn_box(scene).k
    assert n == round(DEFAULT_FLAKES * k * k) and "density" in how
    assert Snowfall(count=500).flakes_for(scene)[0] == 500
    assert Snowfall().flakes_for(ledge_scene("given"))[0] == DEFAULT_FLAKES


def test_rain_count_bound_on_an_assumed_scale_wide_scene():
    """Seen from 60 m, the box chosen for the scene holds ~4.6 million drops at 25 mm/h: refused at
    prepare in one line naming the rate, the view distance, the box and the count."""
    scene = ledge_scene("object_distance", distance=60.0)
    with pytest.raises(ConfigError) as e:
        Rain(rate_mm_h=25.0).prepare(scene, scene.overview_cameras(1, width=32, height=24))
    msg = str(e.value)
    assert msg.startswith("rain.rate_mm_h:") and "\n" not in msg
    assert "view distance of 6" in msg and " m box" in msg and "exceed the bound" in msg
    n = int(msg.split(": ")[1].split(" ")[0])
    assert n > 1_000_000
    assert Rain(rate_mm_h=5.0).drops_for(scene) < 1_000_000  # 5 mm/h there is under the bound
    # A rate whose drops in the default box exceed the bound, on a small assumed-scale scene: a few thousand.
    assert Rain(rate_mm_h=110.0).drops_for(ledge_scene("object_distance", 1.0)) < 20_000


def test_splashes_per_square_metre_on_an_assumed_scale_keep_the_rates_flux():
    """Surface events have no depth of air in them: the splash sites over the box's footprint are
    the known scale's, not 1 / k more."""
    per_m2 = {}
    for method in ("given", "object_distance"):
        scene = ledge_scene(method, 1.0)
        layer = Rain(rate_mm_h=5.0).prepare(scene, scene.overview_cameras(1, width=32, height=24))
        assert layer.splash_sites > 0
        per_m2[method] = layer.splash_sites / (layer.box_m[0] * layer.box_m[1])
    assert per_m2["object_distance"] == pytest.approx(per_m2["given"], rel=0.10)


def test_drizzle_with_no_drop_in_the_box_still_ripples_at_the_rates_flux():
    """0.01 mm/h: no drop in the 14 m box, but the ground is hit at the rate's flux (here under one
    splash site alive at once, and one ripple slot a cell); 0 mm/h: nothing."""
    scene = ledge_scene("given", 1.0)
    cams = scene.overview_cameras(1, width=32, height=24)
    layer = Rain(rate_mm_h=0.01).prepare(scene, cams)
    assert len(layer.pop) == 0 and layer.ripple_field is not None and layer.ripple_field.slots == 1
    assert Rain(rate_mm_h=0.0).prepare(scene, cams).ripple_field is None
