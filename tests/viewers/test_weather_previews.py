"""The weather layers in the viewer (`viewers.previews.ROOM`, one module per weather room): the water mesh is the renderer's
wave surface, the level slider translates it without a new ground fit, the snow item is the
cover the renderer traces, rain and flakes are the renderer's particles at t, and a flood's
water is drawn on the pixels where the renderer's frame has water."""
import dataclasses

import numpy as np
import pytest

import geoweather as gw
import geoweather.weather.flood.stages as stages_mod
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.conventions import linear_to_srgb
from geoweather.physics import waves
from geoweather.physics.particles import particle_state
from geoweather.render.compositor import render_frame
from geoweather.render.tracer import Tracer
from geoweather.weather.precipitation.shelter import PARTICLE_TOL_M
from geoweather.weather.snow.snow import MAX_DEPTH_PER_RADIUS
from viewers.previews import flood as wp
from viewers.app import Viewer, ViewOptions
from viewers.preview import PreviewContext, context_of, has_preview, preview_controls, preview_items

SEED = 0


@pytest.fixture(scope="module")
def roof():
    """Flat terrain at z = 0, a 1 m box, a roof on four posts over it (200 faces)."""
    return gw.load_scene("synthetic:box_under_roof")


@pytest.fixture(scope="module")
def cams(roof):
    return roof.default_cameras(6, width=96, height=64)


def ctx(scene, cameras=()):
    return PreviewContext(scene, tuple(cameras), SEED)


def controls(layer, scene, cameras):
    return {c.name: c for c in preview_controls(layer, scene=scene, cameras=cameras, seed=SEED)}


def items(layer, t, context=None):
    return {it.name: it for it in preview_items(layer, t, context=context)}


def viewer_for(scene, layers, *, cameras=(), size=(96, 64)):
    opts = ViewOptions(window_size=size, frame_panel=False, off_screen=True, show_legend=False, show_path=False)
    return Viewer(scene, layers, cameras=cameras, seed=SEED, options=opts)


# --- flood ---------------------------------------------------------------------------------------
def test_water_heights_are_the_renderers_wave_function_exactly(roof):
    # A level ground plane: e1, e2, n are the world axes, so a vertex's x, y are its plane
    # coordinates exactly and its z is the level plus the wave height, rounded once to float32.
    layer = gw.Flood(ground_plane=(0.0, 0.0, 1.0, 0.0), wave_amplitude_m=0.05).prepare(roof, [], seed=SEED)
    s = layer.surface
    for t in (0.0, 0.37, 5.0):
        water = items(layer, t, ctx(roof))["water"]
        v = water.vertices
        xy = v[:, :2].astype(np.float64)
        h = waves.height(s.field, xy, t)
        np.testing.assert_array_equal(v[:, 2], (s.level_plane.offset + h).astype(np.float32))
        assert np.ptp(h) > 0.05  # real waves, not a flat plane
        # the fused kernel the renderer's normals use gives the same heights
        np.testing.assert_allclose(waves.height_and_gradient_fast(s.field, xy, t)[0], h, rtol=0, atol=1e-12)
    # and a ray straight down onto a vertex meets the renderer's surface there (its Newton kernel
    # stops within NEWTON_TOL_M; float32 vertices add ~3e-8 m)
    sel = np.arange(0, len(v), 97)
    o = (v[sel] + [0.0, 0.0, 2.0]).astype(np.float32)
    d = np.tile(np.float32([0, 0, -1]), (len(sel), 1))
    dist, above, _ = s.crossings(o, d, 5.0)
    assert above.all()
    np.testing.assert_allclose(o[:, 2] - dist, v[sel, 2], rtol=0, atol=waves.NEWTON_TOL_M + 1e-7)


def test_water_on_a_fitted_plane_follows_the_waves_in_its_frame(roof, cams):
    layer = gw.Flood(wave_amplitude_m=0.05).prepare(roof, cams, seed=SEED)
    s = layer.surface
    v = items(layer, 1.5, ctx(roof))["water"].vertices.astype(np.float64)
    e1, e2, n = s.frame
    rel = v - s.level_plane.origin
    h = waves.height(s.field, np.stack([rel @ e1, rel @ e2], 1), 1.5)
    np.testing.assert_allclose(rel @ n, h, rtol=0, atol=2e-7)  # float32 vertices a few metres out
    # the grid covers the scene's footprint, the ground quad lies on the fitted plane
    lo, hi = roof.bounds
    np.testing.assert_allclose(v[:, :2].min(0), lo[:2], atol=1e-5)
    np.testing.assert_allclose(v[:, :2].max(0), hi[:2], atol=1e-5)
    quad = items(layer, 1.5, ctx(roof))["ground_plane"]
    np.testing.assert_allclose(layer.ground.signed_distance(quad.vertices), 0.0, atol=1e-6)
    assert quad.opacity == wp.GROUND_PLANE_OPACITY < 1


def test_calm_water_is_one_quad_and_a_plane_needs_the_scene(roof):
    layer = gw.Flood(wave_amplitude_m=0.0, ground_plane=(0, 0, 1, 0)).prepare(roof, [], seed=SEED)
    water = items(layer, 0.0, ctx(roof))["water"]
    assert water.vertices.shape == (4, 3) and water.faces.shape == (2, 3)
    np.testing.assert_array_equal(water.vertices[:, 2], np.float32(0.4))
    with pytest.raises(ConfigError, match="scene's bounds"):
        preview_items(layer, 0.0)  # never bound, no context given


def test_basin_water_stands_only_on_the_cells_the_flood_fill_marks_wet(roof):
    # a source on the terrain, a level below the ground: nothing is wet, only the quad shows
    dry = gw.Flood(mode="basin", level_m=-0.1, sources_xy=(4.0, 4.0)).prepare(roof, [], seed=SEED)
    assert not dry.surface.wet.any() and set(items(dry, 0.0)) == {"ground_plane"}
    layer = gw.Flood(mode="basin", level_m=0.3, sources_xy=(4.0, 4.0)).prepare(roof, [], seed=SEED)
    s = layer.surface
    water = items(layer, 0.0)["water"]  # basin mode needs no context: the height map bounds it
    tri = water.vertices[water.faces].astype(np.float64)
    centres = tri.mean(1)
    assert s.is_wet(centres).all()
    nx, ny = s.wet.shape
    assert len(water.faces) == 2 * int(s.wet.sum()) and s.wet.sum() == nx * ny  # flat terrain: all wet
    # wet cells only: shrink the wet map to one cell and the mesh to its two triangles
    one = np.zeros_like(s.wet)
    one[3, 5] = True
    grid = wp.basin_grid(s.wet_map, one)
    assert len(grid.faces) == 2 and len(grid.xy) == 4
    m = s.wet_map
    np.testing.assert_allclose(grid.xy.min(0), [m.x0 + 3 * m.cell_m, m.y0 + 5 * m.cell_m], atol=1e-6)
    np.testing.assert_allclose(grid.xy.max(0), [m.x0 + 4 * m.cell_m, m.y0 + 6 * m.cell_m], atol=1e-6)


def test_the_level_slider_moves_the_water_by_exactly_delta_without_refitting(roof, cams, monkeypatch):
    layer = gw.Flood(wave_amplitude_m=0.05).prepare(roof, cams, seed=SEED)
    v = viewer_for(roof, [layer], cameras=cams)
    try:
        v.set_time(0.8)
        ia = v.item_actor(0, "water")
        before = np.array(ia.mesh.points, np.float64)

        def no_refit(*a, **k):
            raise AssertionError("the level slider must not fit the ground again")

        monkeypatch.setattr(stages_mod, "fit_ground_plane", no_refit)
        monkeypatch.setattr(stages_mod, "basin_height_map", no_refit)
        # nor evaluate the waves again: the same field at the same t is a translation
        monkeypatch.setattr(waves, "height", lambda *a, **k: pytest.fail("waves evaluated again for a level change"))
        delta = 0.75
        v.set_control(0, "level_m", layer.config.level_m + delta)
        new = v.layers[0]
        after = v.item_actor(0, "water")
        assert after is ia and after.actor is ia.actor  # the same mesh, moved in place
        moved = np.array(after.mesh.points, np.float64)
        n = new.ground.normal
        # exactly delta along the plane's normal (z here), to the float32 rounding of each vertex
        ulp = np.spacing(np.abs(np.maximum(np.abs(moved), np.abs(before))).astype(np.float32)).astype(np.float64)
        assert (np.abs(moved - before - delta * n) <= ulp).all()
        assert np.abs(n - [0, 0, 1]).max() < 1e-12
        np.testing.assert_array_equal(moved[:, :2], before[:, :2])
        # the fitted ground, the fit record and the wave field are the old layer's objects
        assert new.ground is layer.ground and new.fit is layer.fit and new.surface.field is layer.surface.field
        assert new.config.level_m == layer.config.level_m + delta and v.controls(0)["level_m"].value == new.config.level_m
        assert context_of(new) is not None and v.tracer.layers == v.layers
    finally:
        v.close()


@pytest.mark.parametrize("mode", ["plane", "basin"])
def test_a_rebuilt_flood_is_the_flood_prepare_would_make(roof, cams, mode):
    base = gw.Flood(mode=mode, sources_xy=(4.0, 4.0) if mode == "basin" else None)
    layer = base.prepare(roof, cams, seed=SEED)
    c = controls(layer, roof, cams)
    assert (c["level_m"].lo, c["level_m"].hi, c["level_m"].value) == (-0.5, 3.0, 0.4)
    assert (c["wave_amplitude_m"].lo, c["wave_amplitude_m"].hi, c["wave_amplitude_m"].value) == (0.0, 0.3, 0.01)
    for name, value in (("level_m", -0.2), ("level_m", 1.3), ("wave_amplitude_m", 0.12), ("wave_amplitude_m", 0.0)):
        got = c[name].rebuild(value)
        want = dataclasses.replace(base, **{name: value}).prepare(roof, cams, seed=SEED)
        assert got.config == want.config
        assert got.surface.level_plane.offset == want.surface.level_plane.offset
        np.testing.assert_array_equal(got.surface.level_plane.normal, want.surface.level_plane.normal)
        for f in ("k", "amplitude", "omega", "phase"):
            np.testing.assert_array_equal(getattr(got.surface.field, f), getattr(want.surface.field, f))
        if mode == "basin":
            np.testing.assert_array_equal(got.surface.wet, want.surface.wet)
            assert got.surface.wet_map is layer.surface.wet_map  # the height map is sampled once
        assert got.describe() == want.describe()


def test_basin_level_changes_the_wet_cells_from_the_stored_height_map(roof, cams, monkeypatch):
    layer = gw.Flood(mode="basin", level_m=0.3, sources_xy=(4.0, 4.0)).prepare(roof, cams, seed=SEED)
    c = controls(layer, roof, cams)
    monkeypatch.setattr(stages_mod, "basin_height_map", lambda *a, **k: pytest.fail("height map sampled again"))
    assert not c["level_m"].rebuild(-0.1).surface.wet.any()
    assert c["level_m"].rebuild(0.5).surface.wet.all()


# --- snow ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def snow(roof, cams):
    return gw.Snow(far_m=20.0).prepare(roof, cams, seed=SEED)


def test_the_snow_item_is_the_covers_extra_geometry(roof, cams, snow):
    (geo,) = snow.geometry()
    item = items(snow, 0.0)["snow"]  # the cover needs no context
    np.testing.assert_array_equal(item.vertices, geo.vertices)
    np.testing.assert_array_equal(item.faces, geo.faces)
    assert len(item.faces) > 100
    # coloured by the cover's albedo at its vertices (Eq. 19), which the renderer's cover_albedo interpolates
    c0, color = snow.config.c0, np.asarray(snow.config.color, np.float32)
    np.testing.assert_allclose(item.color, (snow.cover.vertex_grey[:, None] + c0) / (1 + c0) * color, rtol=1e-6)
    v = viewer_for(roof, [snow], cameras=cams)
    try:
        np.testing.assert_array_equal(np.asarray(v.item_actor(0, "snow").mesh.points), geo.vertices)
    finally:
        v.close()
    c = controls(snow, roof, cams)["depth_m"]
    assert (c.lo, c.hi, c.value) == (0.0, MAX_DEPTH_PER_RADIUS * snow.config.metaball_size_m, 0.15)
    assert items(c.rebuild(0.0), 0.0) == {}  # no snow: no cover, no item


# --- rain and falling snow -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def rain(roof, cams):
    # a box tall enough to reach under the roof from the orbit's 4.5 m (its floor: 1.5 m)
    return gw.Rain(box_m=(14.0, 14.0, 12.0), count=20000).prepare(roof, cams, seed=SEED)


def expected_particles(layer, t, cameras, k):
    p = particle_state(layer.pop, t, layer.box_for(cameras[k])).positions
    return p[~layer.fall_map.sheltered(p, tol_m=PARTICLE_TOL_M)]


@pytest.mark.parametrize("t", [0.0, 0.1, 0.62])
def test_rain_points_at_t_are_the_particle_functions_positions(roof, cams, rain, t):
    c = ctx(roof, cams)
    k = c.path_index(t)
    assert k == min(round(t * 24), len(cams) - 1)  # the path camera simulate renders at t
    drops = items(rain, t, c)["drops"]
    want = expected_particles(rain, t, cams, k)
    np.testing.assert_array_equal(drops.vertices, want.astype(np.float32))
    under_roof = (np.abs(want[:, 0]) < 2.2) & (np.abs(want[:, 1]) < 2.2) & (want[:, 2] < 2.5)
    assert 0 < len(want) < len(rain.pop) and not under_roof.any()  # drops under the roof are not drawn
    assert drops.kind == "points" and tuple(drops.color) == pytest.approx(rain.look.color)


def test_flakes_follow_the_same_particle_function(roof, cams):
    layer = gw.Snowfall(count=3000, turbulence=0.3).prepare(roof, cams, seed=SEED)
    c = ctx(roof, cams)
    flakes = items(layer, 0.2, c)["flakes"]
    np.testing.assert_array_equal(flakes.vertices, expected_particles(layer, 0.2, cams, c.path_index(0.2)).astype(np.float32))
    with pytest.raises(ConfigError, match="camera path"):
        preview_items(gw.Snowfall(count=10).prepare(roof, cams, seed=SEED), 0.0)
    assert preview_items(layer, 0.0, context=ctx(roof)) == []  # no path camera: no box to fill


def test_the_rain_rate_slider_draws_new_drops_and_keeps_the_maps(roof, cams):
    layer = gw.Rain().prepare(roof, cams, seed=SEED)
    c = controls(layer, roof, cams)["rate_mm_h"]
    assert (c.lo, c.hi, c.value) == (0.0, 25.0, 5.0)
    new = c.rebuild(12.0)
    want = gw.Rain(rate_mm_h=12.0).prepare(roof, cams, seed=SEED)
    assert new.config == want.config and len(new.pop) == len(want.pop) > len(layer.pop)
    for f in dataclasses.fields(want.pop):
        np.testing.assert_array_equal(getattr(new.pop, f.name), getattr(want.pop, f.name))
    assert new.fall_map is layer.fall_map and new.puddle_map is layer.puddle_map  # no wind: the same maps
    np.testing.assert_array_equal(new.fall_map.dist, want.fall_map.dist)
    assert layer.config.rate_mm_h == 5.0 and len(layer.pop) < len(new.pop)  # the old layer is untouched
    assert set(items(c.rebuild(0.0), 0.0, ctx(roof, cams))) == set()  # no rain: no drops


def test_the_rain_rate_slider_on_an_assumed_scale_draws_the_scenes_count():
    """The ledge's box is chosen for its assumed scale (1 / k the rate's density): the slider at the
    same rate draws as many drops as prepare did, not the default 14 m box's."""
    from tests.weather.test_scale_defaults import ledge_scene

    scene = ledge_scene("object_distance", 1.0)
    cams = scene.overview_cameras(1, width=32, height=24)
    layer = gw.Rain(rate_mm_h=5.0, splashes=False).prepare(scene, cams, seed=SEED)
    c = controls(layer, scene, cams)["rate_mm_h"]
    new = c.rebuild(layer.config.rate_mm_h)
    assert len(new.pop) == len(layer.pop) == layer.config.drops_for(scene) > 0
    assert new.box_m == layer.box_m and new.box_from == layer.box_from
    assert len(c.rebuild(10.0).pop) == gw.Rain(rate_mm_h=10.0).drops_for(scene) > len(layer.pop)


def test_windy_rain_at_another_rate_gets_a_new_fall_map(roof, cams):
    layer = gw.Rain(wind=(3.0, 0.0, 0.0), count=2000).prepare(roof, cams, seed=SEED)
    new = controls(layer, roof, cams)["rate_mm_h"].rebuild(20.0)
    want = gw.Rain(wind=(3.0, 0.0, 0.0), count=2000, rate_mm_h=20.0).prepare(roof, cams, seed=SEED)
    assert new.fall_map is not layer.fall_map
    np.testing.assert_array_equal(new.fall_map.fall_dir, want.fall_map.fall_dir)
    np.testing.assert_array_equal(new.fall_map.dist, want.fall_map.dist)


def test_the_flake_count_slider_keeps_the_first_flakes(roof, cams):
    layer = gw.Snowfall(count=4000).prepare(roof, cams, seed=SEED)
    c = controls(layer, roof, cams)["count"]
    assert (c.lo, c.hi, c.value) == (0.0, 4000.0, 4000.0)
    new = c.rebuild(1234.4)
    want = gw.Snowfall(count=1234).prepare(roof, cams, seed=SEED)
    for f in dataclasses.fields(want.pop):
        np.testing.assert_array_equal(getattr(new.pop, f.name), getattr(want.pop, f.name))
    assert new.fall_map is layer.fall_map and len(layer.pop) == 4000


def test_every_weather_layer_has_a_preview(roof, cams, rain, snow):
    flood = gw.Flood().prepare(roof, cams, seed=SEED)
    for layer in (flood, rain, snow, gw.Snowfall(count=10).prepare(roof, cams, seed=SEED)):
        assert has_preview(layer)
    assert not has_preview(gw.Fog().prepare(roof, cams))
    assert [n for n, _ in controls(flood, roof, cams).items()] == ["level_m", "wave_amplitude_m"]


# --- on screen -----------------------------------------------------------------------------------
def test_the_flood_screenshot_has_water_where_the_renderers_frame_has_water(roof):
    """The viewer's water pixels (those the water mesh turns blue) against the renderer's water
    mask for the same camera, where the renderer's water lies over the scene's footprint (the
    preview's mesh stops there; the renderer's plane does not). Tolerance: every pixel outside a
    one-pixel band at the mask's silhouette agrees (rasterization rules against pixel-centre rays,
    the mesh's cells against the exact surface), and the band's disagreements are < 2 % of the
    water pixels."""
    w, h = 96, 64
    cam = Camera.look_at([5.0, -7.0, 4.0], [0.0, 0.0, 0.6], width=w, height=h, fov_y_deg=55.0)
    layer = gw.Flood(wave_amplitude_m=0.02, aa_budget=0.0).prepare(roof, [cam], seed=SEED)
    frame = render_frame(Tracer(roof, [layer]), cam, t=0.3, seed=SEED)
    _, dirs = cam.rays()
    p = cam.origin + frame.depth.reshape(h, w, 1) * dirs.reshape(h, w, 3)
    lo, hi = roof.bounds
    over_scene = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0]) & (p[..., 1] >= lo[1]) & (p[..., 1] <= hi[1])
    want = (frame.masks["water"].reshape(h, w) > 0.5) & over_scene
    assert 0.3 * want.size < want.sum() < 0.9 * want.size  # water, and the box and posts rising out of it

    v = viewer_for(roof, [layer], cameras=[cam], size=(w, h))
    try:
        v.view_camera(cam)
        v.set_time(0.3)
        with_water = v.screenshot().astype(float)
        v.item_actor(0, "water").actor.SetVisibility(False)
        without = v.screenshot().astype(float)
    finally:
        v.close()
    r, g, b = (with_water[..., k] for k in range(3))
    seen = (b > r + 30) & (np.abs(with_water - without).max(-1) > 8)
    band = dilate(want) & dilate(~want)
    assert not ((seen != want) & ~band).any()
    assert (seen != want).sum() < 0.02 * want.sum()
    # and what is drawn there is the water's colour, up to the headlight's shading (sRGB direction)
    mean = with_water[want & ~band].mean(0)
    srgb = linear_to_srgb(np.array(wp.WATER_COLOR)) * 255
    assert np.arccos(mean @ srgb / np.linalg.norm(mean) / np.linalg.norm(srgb)) < 0.1  # rad: blended with the ground


def dilate(mask, r=1):
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def test_the_gallery_pairs_snow_with_snowfall_and_shows_the_water():
    from viewers.gallery import make_viewer, weathers

    entries = dict(weathers())
    assert [c.name for c in entries["snow"]] == ["snow", "snowfall"]
    assert [c.name for c in entries["flood"]] == ["flood"] and entries["clear"] is None
    scene = gw.load_scene("synthetic:plane")
    cameras = scene.default_cameras(2, width=64, height=48)
    v = make_viewer(scene, entries["flood"], cameras, window=(128, 48))
    try:
        assert set(v.items_of(0)) == {"water", "ground_plane"}
        assert [c for c in v.controls(0)] == ["level_m", "wave_amplitude_m"]
    finally:
        v.close()


# --- one preview module per room, found by the room's name -----------------------------------------
def test_every_room_with_a_preview_module_is_loaded_by_name():
    from viewers import previews

    names = previews.room_modules()
    assert names == ["viewers.previews.flood", "viewers.previews.precipitation", "viewers.previews.snow"]
    import geoweather.weather.flood.flood as fl
    from viewers.preview import ITEM_ADAPTERS

    assert any(cls is fl.FloodLayer for cls, _ in ITEM_ADAPTERS)
    assert len(ITEM_ADAPTERS) == len({cls for cls, _ in ITEM_ADAPTERS})  # each registered once
