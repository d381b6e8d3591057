"""The viewer off-screen: known items land on the pixels a known camera puts them at, sliders
change exactly what they own, fog tints by Beer–Lambert, and the frame beside the view is the
renderer's own frame of that view."""
import numpy as np
import pytest

import geoweather as gw
from geoweather.api import prepare
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.conventions import linear_to_srgb, to_uint8_srgb
from geoweather.physics.media import KOSCHMIEDER
from geoweather.render.compositor import render_frame
from geoweather.weather.base import WeatherLayer
from viewers.app import Viewer, ViewOptions, frustum_depth_m
from viewers.meshes import background_colors, face_centroids, scene_face_albedo
from viewers.preview import Control, PreviewItem

MAGENTA = (0.8, 0.0, 0.8)  # linear; a colour nothing in the plane scene or its sky has
GREEN = (0.0, 0.9, 0.0)
HALF_M = 3.0


def grid(level_m, half_m=HALF_M, n=4):
    """(n+1)^2 vertices of a square at height level_m, and its 2 n^2 faces (shared topology)."""
    xs = np.linspace(-half_m, half_m, n + 1, dtype=np.float32)
    x, y = np.meshgrid(xs, xs)
    verts = np.stack([x.ravel(), y.ravel(), np.full(x.size, level_m, np.float32)], -1)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n + 1, i.ravel() + n + 2
    return verts, np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)])


class StandInWater(WeatherLayer):
    """What a flood layer will do: a level slider whose rebuild only moves the plane, and an
    optional wave z = level + amp sin(omega t) from the time slider."""

    name = "water"
    _faces = grid(0.0)[1]

    def __init__(self, level_m, *, wave_m=0.0, omega=2.0, n=4):
        self.level_m, self.wave_m, self.omega, self.n = float(level_m), wave_m, omega, n
        self.preview_calls = []

    def preview(self, t):
        self.preview_calls.append(t)
        z = self.level_m + self.wave_m * np.sin(self.omega * t)
        verts, faces = grid(z, n=self.n)
        return [PreviewItem("water", "mesh", verts, self._faces if self.n == 4 else faces, MAGENTA, 1.0)]

    def preview_controls(self):
        return [Control("level_m", -1.0, 3.0, self.level_m,
                        rebuild=lambda v: StandInWater(v, wave_m=self.wave_m, omega=self.omega, n=self.n)),
                Control("cells", 1.0, 8.0, float(self.n),
                        rebuild=lambda v: StandInWater(self.level_m, n=int(v)))]


class StandInDrops(WeatherLayer):
    """What rain will do: particles as points."""

    name = "drops"

    def __init__(self, points):
        self.points = np.asarray(points, np.float32)

    def preview(self, t):
        return [PreviewItem("drops", "points", self.points, None, GREEN)]


@pytest.fixture(scope="module")
def plane():
    return gw.load_scene("synthetic:plane")


def overhead(w=96, h=64):
    return Camera.look_at([0.0, -7.0, 6.0], [0.0, 0.0, 0.0], width=w, height=h, fov_y_deg=55.0)


def viewer_for(scene, layers, *, cameras=(), **kw):
    opts = dict(window_size=(96, 64), frame_panel=False, off_screen=True, show_legend=False, show_path=False)
    opts.update(kw)
    return Viewer(scene, layers, cameras=cameras, options=ViewOptions(**opts))


def is_magenta(img):
    r, g, b = (img[..., k].astype(float) for k in range(3))
    return (r > 40) & (g < 0.2 * r) & (np.abs(r - b) < 0.15 * r)


def expected_plane_mask(cam, level_m, half_m=HALF_M):
    """Pixels whose centre ray hits the square |x|, |y| <= half_m at z = level_m."""
    _, dirs = cam.rays()
    o = cam.origin
    t = (level_m - o[2]) / dirs[..., 2]
    p = o + t[..., None] * dirs
    return (t > 0) & (np.abs(p[..., 0]) <= half_m) & (np.abs(p[..., 1]) <= half_m)


def dilate(mask, r=1):
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def test_the_water_colour_is_where_the_camera_sees_the_water(plane, tmp_path):
    cam = overhead()
    v = viewer_for(plane, [StandInWater(0.5)])
    try:
        v.view_camera(cam)
        img = v.save_screenshot(tmp_path / "water.png")
    finally:
        v.close()
    assert (tmp_path / "water.png").stat().st_size > 0 and img.shape == (64, 96, 3)
    seen, want = is_magenta(img), expected_plane_mask(cam, 0.5)
    assert want.sum() > 500  # the test sees a real area of water
    # the same pixels, up to a one-pixel band at the silhouette (rasterization rules)
    assert not (seen & ~dilate(want)).any()
    assert not (want & ~dilate(~want) & ~seen).any()
    # and the colour is the item's, up to VTK's (uniform, white) lighting: sRGB direction
    mean = img[want & ~dilate(~want)].mean(0)
    srgb = linear_to_srgb(np.array(MAGENTA))
    np.testing.assert_allclose(mean / np.linalg.norm(mean), srgb / np.linalg.norm(srgb), atol=0.02)


def test_points_are_drawn_at_their_projected_pixels(plane):
    cam = overhead()
    pts = np.array([[1.0, 0.5, 0.3], [-2.0, 1.0, 0.2]])
    v = viewer_for(plane, [StandInDrops(pts)], point_size_px=5.0)
    try:
        v.view_camera(cam)
        img = v.screenshot()
    finally:
        v.close()
    uv, _ = cam.project(pts)
    for u, w in uv:
        r, g, b = img[int(w), int(u)].astype(int)
        assert g > 100 and r < 0.3 * g and b < 0.3 * g


def test_the_level_slider_moves_the_water_mesh_by_exactly_the_change(plane):
    water = StandInWater(0.5)
    v = viewer_for(plane, [water, gw.Fog(visibility_m=50.0).prepare(plane, [])])
    try:
        v.view_camera(overhead())
        ia = v.item_actor(0, "water")
        before = np.array(ia.mesh.points)
        scene_rgb = np.array(v.scene_mesh.cell_data["rgb"])
        fog_layer = v.layers[1]
        v.set_control(0, "level_m", 1.25)
        after = v.item_actor(0, "water")
        assert after is ia and after.actor is ia.actor  # moved in place: no new actor
        moved = np.array(after.mesh.points)
        np.testing.assert_array_equal(moved[:, 2] - before[:, 2], np.float32(0.75))
        np.testing.assert_array_equal(moved[:, :2], before[:, :2])
        # what the slider does not own is untouched: the scene's colours, the fog layer
        np.testing.assert_array_equal(v.scene_mesh.cell_data["rgb"], scene_rgb)
        assert v.layers[1] is fog_layer and v.layers[0].level_m == 1.25
        assert v.controls(0)["level_m"].value == 1.25
        # the frame renders the new layers
        assert v.tracer.layers == v.layers
    finally:
        v.close()


def test_a_slider_past_its_range_is_clamped(plane):
    v = viewer_for(plane, [StandInWater(0.5)])
    try:
        v.set_control(0, "level_m", 99.0)
        assert v.layers[0].level_m == 3.0
    finally:
        v.close()


def test_changing_the_topology_replaces_the_actor(plane):
    v = viewer_for(plane, [StandInWater(0.5)])
    try:
        old = v.item_actor(0, "water")
        v.set_control(0, "cells", 2.0)
        new = v.item_actor(0, "water")
        assert new is not old and new.mesh.n_points == 9
        assert old.actor not in v.view.actors.values()
    finally:
        v.close()


def test_the_time_slider_reasks_preview_and_moves_the_wave(plane):
    water = StandInWater(0.5, wave_m=0.25, omega=2.0)
    v = viewer_for(plane, [water, gw.Fog().prepare(plane, [])])
    try:
        v.set_time(0.7)
        assert water.preview_calls[-1] == 0.7
        z = np.array(v.item_actor(0, "water").mesh.points)[:, 2]
        np.testing.assert_allclose(z, 0.5 + 0.25 * np.sin(1.4), rtol=1e-6)
    finally:
        v.close()


def test_the_fog_slider_tints_faces_by_beer_lambert(plane):
    cam = overhead()
    v = viewer_for(plane, [StandInWater(0.5), gw.Fog(visibility_m=200.0).prepare(plane, [])])
    try:
        v.view_camera(cam)
        water_pts = np.array(v.item_actor(0, "water").mesh.points)
        v.set_control(1, "visibility_m", 30.0)
        fog = np.float32(v.layers[1].config.color)
        sigma = KOSCHMIEDER / 30.0

        def reference(albedo, points):  # WeatherCity Eq. 1, homogeneous, from the eye
            t = np.exp(-sigma * np.linalg.norm(points - cam.origin, axis=1))[:, None]
            return to_uint8_srgb((t * albedo + (1 - t) * fog).reshape(-1, 1, 3).astype(np.float32)).reshape(-1, 3)

        want = reference(scene_face_albedo(plane), face_centroids(plane.vertices, plane.faces))
        got = np.asarray(v.scene_mesh.cell_data["rgb"]).astype(int)
        assert np.abs(got - want).max() <= 1  # the sRGB table's one code value
        ia = v.item_actor(0, "water")
        np.testing.assert_array_equal(ia.mesh.points, water_pts)  # fog retints, never moves
        got_w = np.asarray(ia.mesh.point_data["rgb"]).astype(int)
        assert np.abs(got_w - reference(np.float32(MAGENTA), water_pts)).max() <= 1
        # the sky behind everything is the fogged sky: the fog colour, for homogeneous fog
        bottom, top = background_colors(plane, cam.origin, v.media)
        np.testing.assert_allclose(bottom, linear_to_srgb(fog), atol=1 / 255)
        np.testing.assert_allclose(top, linear_to_srgb(fog), atol=1 / 255)
    finally:
        v.close()


def test_the_rendered_frame_is_the_renderers_frame_of_the_path_camera(tmp_path):
    scene = gw.load_scene("synthetic:box_under_roof")
    cams = scene.default_cameras(3, width=64, height=48)
    tracer, _ = prepare(scene, [gw.Fog(visibility_m=40.0)], cams)
    v = Viewer(scene, tracer.layers, cameras=cams, tracer=tracer, options=ViewOptions(
        window_size=(128, 48), off_screen=True, show_legend=False, render_height_px=48, fps=10.0))
    try:
        v.view_path_camera(2)
        assert v.t == pytest.approx(0.2)  # simulate's t0 + i / fps
        frame = v.render_current_view()
        cam = v.frame_camera
        np.testing.assert_allclose(cam.c2w, cams[2].c2w, atol=1e-9)
        np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [cams[2].fx, cams[2].fy, cams[2].cx, cams[2].cy],
                                   rtol=1e-9)
        ref = render_frame(tracer, cams[2], t=0.2, seed=0, frame_index=2)
        np.testing.assert_array_equal(frame.rgb, ref.rgb)
        shown = np.asarray(v.frame_image.point_data["rgb"]).reshape(48, 64, 3)[::-1]
        np.testing.assert_array_equal(shown, to_uint8_srgb(ref.rgb))
        img = v.save_screenshot(tmp_path / "side_by_side.png")
        right = img[:, 64:].astype(float)
        # the panel has the frame's aspect: it shows the frame pixel for pixel (bar the caption)
        rows = slice(16, 48)
        assert np.abs(right[rows] - to_uint8_srgb(ref.rgb)[rows]).mean() < 6.0
    finally:
        v.close()


def test_an_empty_scene_shows_only_the_sky(tmp_path):
    scene = gw.load_scene("synthetic:empty")
    v = viewer_for(scene, [])
    try:
        img = v.save_screenshot(tmp_path / "empty.png")
        bottom, top = background_colors(scene, v.eye, [])
        np.testing.assert_allclose(img[-1].mean(0) / 255, bottom, atol=0.03)
        np.testing.assert_allclose(img[0].mean(0) / 255, top, atol=0.03)
        with pytest.raises(ConfigError, match="exists"):
            v.save_screenshot(tmp_path / "empty.png")
    finally:
        v.close()


def test_scene_colours_switch_between_albedo_and_sunlit(plane):
    v = viewer_for(plane, [])
    try:
        albedo = np.array(v.scene_mesh.cell_data["rgb"])
        v.set_scene_colors("sunlit")
        sunlit = np.array(v.scene_mesh.cell_data["rgb"])
        assert not v.scene_actor.prop.lighting and v.scene_actor.prop.lighting is not None
        # an open plane under the sun: albedo x (sun n.l + sky ambient), as the renderer shades it
        tracer = gw.api.prepare(plane, [], [])[0]
        f = render_frame(tracer, overhead(16, 12))
        centre = to_uint8_srgb(f.rgb)[6, 8]
        assert np.abs(sunlit[0].astype(int) - centre.astype(int)).max() <= 2
        assert not np.array_equal(albedo, sunlit)
        with pytest.raises(ConfigError, match="albedo"):
            v.set_scene_colors("labels")
    finally:
        v.close()


def press(v, key):
    v.plotter.iren.interactor.SetKeySym(key)
    v.plotter.iren.interactor.InvokeEvent("KeyPressEvent")


def test_the_interactive_widgets_drive_the_same_callbacks(plane):
    """Off-screen, the window's sliders and keys are real VTK widgets and events: a slider moved
    to 2.0 sets the level, g renders the view, Right steps along the camera path."""
    cams = plane.default_cameras(3, width=64, height=48)
    v = viewer_for(plane, [StandInWater(0.5), gw.Fog().prepare(plane, [])], cameras=cams,
                   window_size=(256, 96), frame_panel=True, render_height_px=24)
    try:
        v.add_widgets()
        sliders = v.plotter.widgets.slider_widgets
        titles = [w.GetRepresentation().GetTitleText() for w in sliders]
        assert titles == ["t [s]", "water.level_m", "water.cells", "fog.visibility_m"]
        sliders[1].GetRepresentation().SetValue(2.0)
        sliders[1].InvokeEvent("InteractionEvent")
        assert v.layers[0].level_m == 2.0
        np.testing.assert_array_equal(np.array(v.item_actor(0, "water").mesh.points)[:, 2], np.float32(2.0))
        press(v, "Right")
        assert v.camera_index == 0
        press(v, "g")
        assert v.frame is not None and v.frame.rgb.shape == (24, 32, 3)
        np.testing.assert_allclose(v.frame_camera.c2w, cams[0].c2w, atol=1e-9)
    finally:
        v.close()


def test_a_key_that_cannot_render_says_why_and_keeps_the_window(plane, capsys):
    """A parallel projection has no pinhole camera: the key says so in one line; the window lives on."""
    v = viewer_for(plane, [], window_size=(128, 48), frame_panel=True)
    try:
        v.add_widgets()
        v.view.camera.SetParallelProjection(True)
        press(v, "g")
        assert v.frame is None
        assert "parallel projection" in capsys.readouterr().err
    finally:
        v.close()


def test_frustums_are_sized_by_the_path_step_within_the_scene_scale():
    bounds = np.array([[-50, -50, 0], [50, 50, 0]], float)  # diagonal 141.4 m
    drive = [Camera.look_at([x, 0, 1.6], [x + 10, 0, 1.0], width=64, height=48) for x in range(0, 20, 2)]
    assert frustum_depth_m(drive, bounds) == pytest.approx(1.2)  # 0.6 of a 2 m step
    dense = drive[:1] + [Camera.look_at([0.01, 0, 1.6], [10, 0, 1], width=64, height=48)]
    assert frustum_depth_m(dense, bounds) == pytest.approx(0.005 * np.sqrt(2) * 100)
    assert frustum_depth_m(drive[:1], bounds) == pytest.approx(0.02 * np.sqrt(2) * 100)


def test_an_empty_scene_renders_a_sky_frame():
    scene = gw.load_scene("synthetic:empty")
    v = viewer_for(scene, [], window_size=(64, 32), frame_panel=True, render_height_px=16)
    try:
        frame = v.render_current_view()
        assert np.isinf(frame.depth).all()
    finally:
        v.close()
