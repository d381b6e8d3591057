"""Rain and falling snow: shelter, wet streets, puddles, bad input, frame-level invariants."""
from __future__ import annotations

import numpy as np
import pytest

import geoweather as gw
from geoweather.api import prepare
from geoweather.cameras import Camera
from geoweather.config import ConfigError, config_from_mapping
from geoweather.physics.particles import SpawnBox, particle_state, rain_population
from geoweather.render.compositor import render_frame
from geoweather.scene.sources import load_scene
from geoweather.weather.precipitation.wet import MIN_GLOSS, water_schlick, wet_albedo_ratio
from geoweather.render.compositor import rasterize_splats
from geoweather.weather.precipitation.rain import MAX_PARTICLES, RAIN_LOOK, Rain, particle_splats
from geoweather.weather.precipitation.snowfall import Snowfall


@pytest.fixture(scope="module")
def roof():
    """Ground, a box, and a 4.4 m roof slab at z 2.5-2.7 over the origin (data_gen hard case)."""
    return load_scene("synthetic:box_under_roof")


@pytest.fixture(scope="module")
def plane():
    return load_scene("synthetic:plane")


def _cam(eye, target, w=48, h=32):
    return Camera.look_at(eye, target, width=w, height=h, fov_y_deg=70.0)


def render_particles(pop, t, cam, scene_depth, **kw):
    """What the compositor does with a falling layer's splats: rasterize them depth-tested."""
    splats, counts = particle_splats(pop, t, cam, **kw)
    return rasterize_splats(splats, cam, scene_depth), counts


# --- shelter ------------------------------------------------------------------------------------
def test_no_particles_under_a_shelter(roof):
    # a spawn box entirely under the roof, seen from under it: nothing may be drawn
    layer = Rain(count=4000).prepare(roof, [], seed=1)
    cam = _cam([0.0, -1.9, 1.2], [0.0, 2.0, 1.2])
    box = SpawnBox((-2.0, -2.0, 0.05), (4.0, 4.0, 2.4))
    sky = np.full((cam.height, cam.width), np.inf, np.float32)
    kw = dict(box=box, look=RAIN_LOOK)
    sheltered, counts = render_particles(layer.pop, 0.3, cam, sky, fall_map=layer.fall_map, **kw)
    open_sky, _ = render_particles(layer.pop, 0.3, cam, sky, fall_map=None, **kw)
    assert counts["in_front"] > 1000 and counts["sheltered"] == counts["in_front"]
    assert float(sheltered.alpha.max()) == 0.0
    assert float(open_sky.alpha.max()) > 0.05  # the same particles without the roof are seen


def test_the_rain_layer_uses_the_mean_fall_direction_with_wind(roof):
    layer = Rain(count=500, wind=(3.0, 0.0, 0.0)).prepare(roof, [], seed=0)
    d = layer.fall_map.fall_dir
    assert d[0] > 0.2 and d[2] < -0.5 and abs(d[1]) < 1e-9


# --- wet streets ----------------------------------------------------------------------------------
def _shade(scene, weather, cam):
    tracer, _ = prepare(scene, weather, [cam])
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    oo = np.broadcast_to(o, d.shape)
    hits = tracer.intersect(o, d)
    return tracer, oo, d, hits


def test_wet_plane_darkens_by_the_film_ratio_seen_from_above(plane):
    # looking straight down: Fresnel is F0 ~ 0.02, the film's gloss is below MIN_GLOSS, so the
    # wet colour is the dry one scaled by 1 - w + w * ratio(albedo) exactly
    cam = _cam([0.3, 0.2, 3.0], [0.3, 0.2, 0.0], 16, 12)
    rain = Rain(count=0, wetness=0.8, puddles=0.0)
    assert 0.8 * 0.35 * water_schlick(np.array(0.8)) < MIN_GLOSS
    tracer, o, d, hits = _shade(plane, [rain], cam)
    dry = plane.appearance.shade(tracer, o, d, hits)
    wet = tracer.shade_hits(o, d, hits)
    ratio = wet_albedo_ratio(plane.appearance.albedo(hits))
    np.testing.assert_allclose(wet, dry * (1 - 0.8 + 0.8 * ratio), rtol=1e-5)


def test_wet_plane_reflects_the_sky_at_grazing_incidence(plane):
    cam = _cam([0.0, -9.0, 0.4], [0.0, 0.0, 0.0], 24, 16)
    rain = Rain(count=0, wetness=1.0, puddles=0.0, reflection_block_px=1)
    tracer, o, d, hits = _shade(plane, [rain], cam)
    sel = np.flatnonzero(hits.hit)
    dry = plane.appearance.shade(tracer, o, d, hits)[sel]
    dark = dry * wet_albedo_ratio(plane.appearance.albedo(hits))[sel]
    dd = d[sel].astype(np.float64)
    r = dd * np.array([1.0, 1.0, -1.0])  # mirror in the horizontal plane
    g = 0.35 * water_schlick(-dd[:, 2])[:, None]
    expect = np.where(g > MIN_GLOSS, dark * (1 - g) + g * tracer.sky(r.astype(np.float32)), dark)
    assert (g > MIN_GLOSS).mean() > 0.5
    # darkening on every path; the reflection on the frame's primary rays
    np.testing.assert_allclose(tracer.shade_hits(o, d, hits)[sel], dark, rtol=1e-5, atol=1e-7)
    frame = render_frame(tracer, cam)
    np.testing.assert_allclose(frame.rgb.reshape(-1, 3)[sel], expect, rtol=1e-4, atol=1e-6)


def test_shared_reflection_rays_stay_close_to_per_pixel_ones(plane):
    cam = _cam([0.0, -9.0, 0.6], [0.0, 0.0, 0.0], 48, 32)
    frames = {}
    for block in (1, 2):
        tracer, _ = prepare(plane, [Rain(count=0, wetness=1.0, puddles=0.0, reflection_block_px=block)], [cam])
        frames[block] = render_frame(tracer, cam).rgb
    diff = np.abs(frames[2] - frames[1])
    # a 2x2 box blur of the sky's reflection: the sky gradient is smooth, the weight <= 0.35
    assert 0 < diff.max() < 0.01

def test_ground_under_a_shelter_stays_dry(roof):
    cam = _cam([0.0, -5.5, 3.5], [0.0, 0.0, 0.0], 64, 48)
    tracer, o, d, hits = _shade(roof, [Rain(count=0, wetness=1.0, puddles=0.0)], cam)
    dry = roof.appearance.shade(tracer, o, d, hits)
    wet = tracer.shade_hits(o, d, hits)
    labels = tracer.labels_of(hits)
    ground = hits.hit & (labels == gw.LABELS["terrain"])
    under = ground & (np.abs(hits.point[:, :2]).max(1) < 2.0)
    outside = ground & (np.abs(hits.point[:, :2]).max(1) > 2.5)
    assert under.sum() > 10 and outside.sum() > 10
    np.testing.assert_array_equal(wet[under], dry[under])
    assert np.all(wet[outside].sum(1) < dry[outside].sum(1))


def test_zero_wetness_and_no_puddles_leave_surfaces_alone(plane):
    cam = _cam([0.0, -9.0, 1.5], [0.0, 0.0, 0.0], 16, 12)
    tracer, o, d, hits = _shade(plane, [Rain(count=0, wetness=0.0, puddles=0.0)], cam)
    np.testing.assert_array_equal(tracer.shade_hits(o, d, hits)[hits.hit], plane.appearance.shade(tracer, o, d, hits)[hits.hit])


# --- puddles --------------------------------------------------------------------------------------
def test_street_dip_holds_a_puddle_and_the_plaza_stays_dry():
    from data_gen.street import DIP_CENTRE, DIP_DEPTH_M, PLAZA

    street = load_scene("synthetic:street")
    layer = Rain(count=0, puddles=0.5).prepare(street, [], seed=0)
    (px0, px1), (py0, py1) = PLAZA
    depth = layer.puddle_map.depth_at(np.array([[DIP_CENTRE[0], DIP_CENTRE[1], 0.0], [(px0 + px1) / 2, (py0 + py1) / 2, 0.8]]))
    assert depth[0] == pytest.approx(0.5 * DIP_DEPTH_M, abs=0.02)
    assert depth[1] == 0.0


# --- frames ---------------------------------------------------------------------------------------
def test_zero_particles_change_nothing(roof):
    cam = _cam([0.0, -5.5, 1.5], [0.0, 0.0, 1.0])
    clear = render_frame(prepare(roof, [], [cam])[0], cam, t=0.4)
    for w in (Rain(count=0, wetness=0.0, puddles=0.0), Rain(rate_mm_h=0.0, wetness=0.0, puddles=0.0), Snowfall(count=0)):
        f = render_frame(prepare(roof, [w], [cam])[0], cam, t=0.4)
        np.testing.assert_array_equal(f.rgb, clear.rgb)
        np.testing.assert_array_equal(f.depth, clear.depth)
        assert "particles" not in f.masks


def test_rain_frame_alone_equals_the_frame_in_a_sequence(plane):
    cams = [_cam([0.0, -6.0 + 0.2 * i, 1.6], [0.0, 4.0, 1.0]) for i in range(4)]
    rain = Rain(count=3000, wind=(1.0, 0.5, 0.0))
    tracer, _ = prepare(plane, [rain], cams, seed=3)
    seq = [render_frame(tracer, c, t=i / 24, seed=3, frame_index=i) for i, c in enumerate(cams)]
    alone = render_frame(prepare(plane, [rain], cams, seed=3)[0], cams[2], t=2 / 24, seed=3, frame_index=2)
    np.testing.assert_array_equal(alone.rgb, seq[2].rgb)
    assert seq[2].masks["particles"].max() > 0.05  # there is rain to compare
    assert not np.array_equal(seq[1].rgb, seq[2].rgb)  # and it moves


def test_particles_behind_a_wall_are_hidden(roof):
    # looking at the box from 3 m: drops beyond it (behind the box's face) are not drawn there
    cam = _cam([0.0, -3.0, 0.5], [0.0, 0.0, 0.5], 32, 24)
    layer = Snowfall(count=3000).prepare(roof, [], seed=2)
    box = SpawnBox((-0.4, 0.6, 0.1), (0.8, 1.0, 0.8))  # behind the 1 m box, from this camera
    tracer, o, d, hits = _shade(roof, [], cam)
    depth = hits.t.reshape(cam.height, cam.width)
    hidden, counts = render_particles(layer.pop, 0.0, cam, depth, box=box, look=layer.look)
    visible, _ = render_particles(layer.pop, 0.0, cam, np.full_like(depth, np.inf), box=box, look=layer.look)
    face = (tracer.labels_of(hits) == gw.LABELS["car"]).reshape(cam.height, cam.width)
    assert counts["in_front"] > 1000 and visible.alpha[face].max() > 0.1
    assert hidden.alpha[face].max() == 0.0


# --- bad input ------------------------------------------------------------------------------------
def test_nan_wind_is_a_one_line_config_error():
    for cls in (Rain, Snowfall):
        with pytest.raises(ConfigError, match=r"wind\[0\]: must be finite") as e:
            cls(wind=(float("nan"), 0.0, 0.0))
        assert "\n" not in str(e.value)


def test_huge_counts_are_refused_with_a_clear_message():
    with pytest.raises(ConfigError, match="exceed the bound"):
        Rain(count=10**9)
    with pytest.raises(ConfigError, match="exceed the bound"):
        Snowfall(count=MAX_PARTICLES + 1)
    with pytest.raises(ConfigError, match="rate_mm_h"):
        Rain(rate_mm_h=500.0, box_m=(14.0, 14.0, 7.0))  # a given box: at once (~1.8 million drops >= 1.5 mm)
    with pytest.raises(ConfigError, match="rain.rate_mm_h"):
        Rain(rate_mm_h=500.0).drops_for(None)  # the default box: on the count prepare chooses
    assert Rain(rate_mm_h=500.0, count=40_000).drops_for(None) == 40_000


def test_other_bad_values_are_config_errors():
    for kw in ({"rate_mm_h": -1.0}, {"wetness": 1.5}, {"count": -3}, {"count": 2.5}, {"box_m": (1.0, 0.0, 1.0)},
               {"exposure_s": float("inf")}, {"rate_mm_h": 0.0, "count": 100}):
        with pytest.raises(ConfigError):
            Rain(**kw)


def test_count_from_the_rate_follows_marshall_palmer():
    from geoweather.physics.particles import marshall_palmer_density

    for rate in (2.0, 10.0):
        r = Rain(rate_mm_h=rate)
        expect = marshall_palmer_density(rate, d_min_mm=1.5, d_max_mm=6.0) * 14 * 14 * 7
        assert r.drops_for(None) == round(expect)
    assert Rain(rate_mm_h=10.0).drops_for(None) > Rain(rate_mm_h=2.0).drops_for(None)
    assert Rain(rate_mm_h=0.0).drops_for(None) == 0


def test_configs_come_from_toml_and_cli_mappings():
    r = config_from_mapping(Rain, {"rate_mm_h": "12", "wind": "1,0,0", "count": "5000"}, where="rain")
    assert r == gw.Rain(rate_mm_h=12.0, wind=(1.0, 0.0, 0.0), count=5000)
    assert gw.WEATHERS["rain"] is Rain and gw.WEATHERS["snowfall"] is Snowfall
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_mapping(Snowfall, {"flakes": 3}, where="snowfall")


def test_population_does_not_depend_on_the_scene_or_camera(roof, plane):
    a = Rain(count=100).prepare(roof, [], seed=5).pop
    b = Rain(count=100).prepare(plane, [], seed=5).pop
    box = SpawnBox((0, 0, 0), (5, 5, 5))
    np.testing.assert_array_equal(particle_state(a, 1.0, box).positions, particle_state(b, 1.0, box).positions)
    assert not np.array_equal(rain_population(6, 100, rate_mm_h=5.0).home, a.home)


def test_no_rain_is_drawn_under_the_flood_water():
    """A camera under the water sees no rain around it: particles below the surface are dropped."""
    from geoweather.contracts import ParticleSplats
    from geoweather.weather.precipitation.rain import drop_submerged

    scene = load_scene("synthetic:plane")
    cfg = gw.Flood(level_m=1.0, ground_plane=(0.0, 0.0, 1.0, 0.0), wave_amplitude_m=0.0)
    flood = cfg.prepare(scene, [])
    pts = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5], [3.0, 2.0, 0.999]])
    np.testing.assert_array_equal(flood.submerged(pts, 0.0), [True, False, True])
    n = len(pts)
    splats = ParticleSplats(pts.astype(np.float32), np.ones((n, 3), np.float32), np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                            np.ones(n, np.float32), np.ones((n, 3), np.float32))
    kept = drop_submerged(splats, [flood], 0.0)
    np.testing.assert_array_equal(kept.positions, pts[1:2].astype(np.float32))
    cam = Camera.look_at([0, -4, 0.5], [0, 0, 0.5], width=24, height=16)  # under the water
    tracer, _ = prepare(scene, [gw.Rain(count=4000, rate_mm_h=20.0, wetness=0.0, puddles=0.0), cfg], [cam])
    from geoweather.contracts import FrameContext

    ctx = FrameContext(tracer=tracer, camera=cam, t=0.0, seed=0, frame_index=0)
    drawn = tracer.layers[0].particles(ctx, None)
    everything = drop_submerged(drawn, [], 0.0)
    assert len(drawn) > 0 and (drawn.positions[:, 2] >= 1.0).all()  # those above the surface stay
    no_flood, _ = prepare(scene, [gw.Rain(count=4000, rate_mm_h=20.0, wetness=0.0, puddles=0.0)], [cam])
    dry = FrameContext(tracer=no_flood, camera=cam, t=0.0, seed=0, frame_index=0)
    assert (no_flood.layers[0].particles(dry, None).positions[:, 2] < 1.0).any() and len(everything) == len(drawn)
