"""End-to-end renders of tiny scenes where the answer is known pixel by pixel."""
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.render.compositor import render_frame
from geoweather.render.tracer import Tracer
from geoweather.weather import Fog
from geoweather.conventions import LABELS


def _tracer(scene, weather=()):
    return Tracer(scene, [w.prepare(scene, []) for w in weather])


def test_sky_pixel_in_homogeneous_fog_is_the_sky_seen_through_the_layer(plane_scene):
    """Above the horizon a ray leaves the fog at its top (200 m above the base by default):
    L = T L_sky + (1 - T) c, T = exp(-sigma (top - o_z) / d_z), the closed form."""
    cam = Camera.look_at([0, 0, 1], [100, 0, 80], width=16, height=12)  # every ray above the horizon
    fog = Fog(density_per_m=0.05, color=(0.3, 0.6, 0.9))
    clear = render_frame(_tracer(plane_scene), cam)
    f = render_frame(_tracer(plane_scene, [fog]), cam)
    assert (f.labels == LABELS["sky"]).all() and np.isinf(f.depth).all()
    _, d = cam.rays()
    T = np.exp(-0.05 * (fog.top_m - 1.0) / d[..., 2])[..., None]
    np.testing.assert_allclose(f.rgb, clear.rgb * T + np.array([0.3, 0.6, 0.9]) * (1 - T), rtol=1e-5, atol=1e-6)


def test_sky_is_continuous_as_fog_density_goes_to_zero(plane_scene):
    """Near the horizon too: clear beyond 5 km, a vanishing density leaves the sky unchanged
    (an infinite medium paints it the fog colour at 1e-12 /m or a visibility of 1e30 m)."""
    cam = Camera.look_at([0, 0, 1], [100, 0, 1.5], width=16, height=12, fov_y_deg=10)  # grazing the horizon
    clear = render_frame(_tracer(plane_scene), cam)
    for fog, tol in ((Fog(density_per_m=1e-12), 1e-7), (Fog(visibility_m=1e30), 1e-7), (Fog(visibility_m=1e6), 0.02)):
        f = render_frame(_tracer(plane_scene, [fog]), cam)
        sky = f.labels == LABELS["sky"]
        assert sky.any()
        assert np.abs(f.rgb - clear.rgb)[sky].max() <= tol, fog


def test_ground_pixel_matches_closed_form_lambert_with_fog(plane_scene):
    sc = plane_scene
    cam = Camera.look_at([0, 0, 5], [0, 0.001, 0], width=9, height=9, fov_y_deg=20)
    sigma, fog_c = 0.08, np.array([0.8, 0.8, 0.85])
    f = render_frame(_tracer(sc, [Fog(density_per_m=sigma, color=tuple(fog_c))]), cam)
    albedo = sc.appearance.face_albedo[0]
    sun = sc.sky.sun
    up = np.array([0, 0, 1.0])
    cos = float(np.dot(sun.dir, up))
    surface = albedo * (np.asarray(sun.irradiance) * cos + sc.sky.ambient(up[None].astype(np.float32), sc.up)[0])
    _, d = cam.rays()
    dist = 5.0 / -d[..., 2]
    T = np.exp(-sigma * dist)[..., None]
    expected = surface * T + fog_c * (1 - T)
    np.testing.assert_allclose(f.depth, dist, rtol=1e-5)
    np.testing.assert_allclose(f.rgb, expected, rtol=1e-4, atol=1e-5)
    assert (f.labels == LABELS["road"]).all()


def test_shadowed_ground_gets_only_ambient():
    """The box under its roof: a ground point under the roof sees no sun."""
    from geoweather.scene.sources import load_scene

    sc = load_scene("synthetic:box_under_roof")
    tr = _tracer(sc)
    o = np.array([[-1.0, 1.0, 0.0001]], np.float32)
    sun = sc.sky.sun.dir
    assert tr.occluded(o, sun[None])[0]  # the roof shades this spot (sun elevation ~55 deg)
    cam = Camera.look_at([-1.0, 1.0, 2.0], [-1.0, 1.0001, 0.0], width=3, height=3, fov_y_deg=2)
    f = render_frame(tr, cam)
    alb = sc.appearance.face_albedo[0]
    amb = sc.sky.ambient(np.array([[0, 0, 1.0]], np.float32), sc.up)[0]
    np.testing.assert_allclose(f.rgb[1, 1], alb * amb, rtol=1e-4)


def test_empty_scene_renders_sky():
    from geoweather.scene.sources import load_scene

    sc = load_scene("synthetic:empty")
    cam = Camera.look_at([0, 0, 1], [10, 0, 1], width=8, height=6)
    f = render_frame(_tracer(sc), cam)
    assert np.isinf(f.depth).all() and (f.labels == 0).all() and np.isfinite(f.rgb).all()


def test_zero_density_fog_changes_nothing(street):
    cam = street.default_cameras(2, width=32, height=18)[0]
    a = render_frame(_tracer(street), cam)
    b = render_frame(_tracer(street, [Fog(density_per_m=0.0)]), cam)
    np.testing.assert_array_equal(a.rgb, b.rgb)


def test_supersampling_is_the_mean_of_sub_samples(plane_scene):
    cam = Camera.look_at([0, 0, 5], [0, 0.001, 0], width=6, height=4, fov_y_deg=30)
    tr = _tracer(plane_scene, [Fog(density_per_m=0.1)])
    big = render_frame(tr, cam.resized(12, 8))
    ss = render_frame(tr, cam, supersample=2)
    np.testing.assert_allclose(ss.rgb, big.rgb.reshape(4, 2, 6, 2, 3).mean((1, 3)), rtol=1e-5)
    assert ss.rgb.shape == (4, 6, 3) and ss.depth.shape == (4, 6)


def test_frame_is_a_pure_function_of_its_inputs(street):
    cam = street.overview_cameras(3, width=24, height=16)[2]
    tr = _tracer(street, [Fog(visibility_m=50)])
    a = render_frame(tr, cam, t=1.0, seed=3)
    render_frame(tr, street.overview_cameras(3, width=24, height=16)[0])
    b = render_frame(tr, cam, t=1.0, seed=3)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.labels, b.labels)


@pytest.mark.parametrize("s", [2, 3, 4])
def test_supersampled_depth_is_the_pixel_centre_ray_closed_form(plane_scene, s):
    """Depth of a supersampled frame is the pixel-centre ray's distance to the ground plane,
    z = 0 seen from 5 m at a slant (h / -d_z), for even s as for odd: no 1/(2s) px shift."""
    cam = Camera.look_at([0, 0, 5], [3, 0.001, 0], width=12, height=8, fov_y_deg=40)  # all on the 20 m plane
    f = render_frame(_tracer(plane_scene), cam, supersample=s)
    _, d = cam.rays()
    expected = np.where(d[..., 2] < 0, 5.0 / np.maximum(-d[..., 2], 1e-30), np.inf)
    np.testing.assert_allclose(f.depth, expected, rtol=2e-5)


def test_even_supersampling_labels_and_depth_match_the_unsupersampled_frame(street):
    """At s = 2 (what `gen` writes datasets with) labels and depth are those of the plain frame,
    label edges included; colour is still the box filter of the 2 x 2 sub-samples."""
    cam = street.default_cameras(3, width=40, height=24)[1]
    tr = _tracer(street)
    one = render_frame(tr, cam)
    two = render_frame(tr, cam, supersample=2)
    np.testing.assert_array_equal(two.labels, one.labels)
    np.testing.assert_array_equal(two.depth, one.depth)
    big = render_frame(tr, cam.resized(80, 48))
    np.testing.assert_allclose(two.rgb, big.rgb.reshape(24, 2, 40, 2, 3).mean((1, 3)), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("camera_z", [1.6, 0.2], ids=["above_water", "submerged_camera"])
def test_even_supersampling_centre_rays_skip_shading_and_keep_depth_and_labels(street, camera_z):
    """The centre rays of even s are traced for depth and labels alone (no shading, the flood's
    `interface_depth_labels` instead of its reflections): the same depth and labels as the plain
    frame of a flooded, snowy street, from above the water and from a camera under it."""
    import dataclasses

    from geoweather.weather import Flood, Snow

    cam = street.default_cameras(3, width=40, height=24)[1]
    c2w = cam.c2w.copy()
    c2w[2, 3] = camera_z
    cam = dataclasses.replace(cam, c2w=c2w)
    tr = Tracer(street, [w.prepare(street, [cam]) for w in (Snow(depth_m=0.05), Flood(level_m=0.4, aa_budget=0.0))])
    one = render_frame(tr, cam)
    two = render_frame(tr, cam, supersample=2)
    assert (one.labels == LABELS["water"]).any()
    np.testing.assert_array_equal(two.labels, one.labels)
    np.testing.assert_array_equal(two.depth, one.depth)
