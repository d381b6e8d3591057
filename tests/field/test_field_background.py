"""What a field scene's rays that miss the mesh show (`FieldAppearance.background`): the run's
outer shell over the frame's sky, at the shell's depth ("shell"), or the sky alone ("sky")."""
from dataclasses import replace

import numpy as np
import pytest
import torch

import geoweather as gw
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.conventions import LABELS
from geoweather.field.outer import OuterConfig, OuterField, render_outer
from geoweather.render.tracer import Tracer
from geoweather.scene.field_scene import FieldAppearance
from geoweather.scene.scene import Scene
from tests.field.test_extract_outer import AABB, WALL_X, _bundle

WALL_RGB = (0.8, 0.3, 0.1)


class _ColouredWall(OuterField):
    """The shell opaque past x = WALL_X (density 200 a unit), of one colour, empty before it."""

    def forward(self, x, view):
        sigma = torch.where(x[:, 0] >= WALL_X, torch.full_like(x[:, 0], 200.0), torch.zeros_like(x[:, 0]))
        return sigma, torch.tensor(WALL_RGB, dtype=x.dtype).expand(len(x), 3)


# A small quad inside the box at x = 0.8, in front of the camera's centre: the rest of the view misses it.
QUAD_V = np.array([[0.8, -0.1, 0.3], [0.8, 0.1, 0.3], [0.8, 0.1, 0.5], [0.8, -0.1, 0.5]], np.float32)
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
CAM = Camera.look_at([0.0, 0.0, 0.4], [WALL_X, 0.0, 0.4], width=16, height=12, fov_y_deg=40.0)
AWAY = Camera.look_at([0.0, 0.0, 0.4], [-WALL_X, 0.0, 0.4], width=16, height=12, fov_y_deg=40.0)


def _scene(background="shell", outer=True, **kw):
    bundle = _bundle()
    bundle.outer = _ColouredWall(OuterConfig(), AABB) if outer else None
    app = FieldAppearance(bundle, background=background, **kw)
    return Scene(name="quad", vertices=QUAD_V, faces=QUAD_F, face_labels=np.full(2, LABELS["building"], np.uint8),
                 appearance=app, backend="numpy")


def _primary(scene, cam=CAM):
    tr = Tracer(scene)
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = tr.intersect(o, d)
    rgb, depth, labels, _, _ = tr.shade_primary(cam, np.broadcast_to(o, d.shape), d, hits)
    return tr, o, d, hits, rgb, depth, labels


def test_a_pixel_the_mesh_misses_where_the_shell_is_opaque_gets_the_shell_s_colour_and_depth():
    tr, o, d, hits, rgb, depth, labels = _primary(_scene())
    miss = ~hits.hit
    assert hits.hit.any() and miss.sum() > 100
    # Opaque wall of one colour: the pixel is the wall's colour (render_outer, the training renderer, agrees).
    np.testing.assert_allclose(rgb[miss], np.broadcast_to(WALL_RGB, (miss.sum(), 3)), atol=1e-5)
    b = tr.scene.appearance.bundle
    ot, dt = torch.from_numpy(np.broadcast_to(o, d.shape)[miss].copy()), torch.from_numpy(d[miss].copy())
    from geoweather.field.extract import shell_start

    ref, _, _ = render_outer(b.outer, ot, dt, b.field.view_code(dt), shell_start(b, ot, dt),
                             torch.from_numpy(tr.sky(d[miss])))
    np.testing.assert_allclose(rgb[miss], ref.numpy(), atol=1e-6)
    # Depth: the wall's distance along each ray, within the interval the crossing falls in (16
    # samples even in disparity from the box exit at x = 1: the interval past 2.5 ends < 3.3).
    wall_t = WALL_X / d[miss, 0]
    assert np.isfinite(depth[miss]).all()
    assert (depth[miss] >= wall_t - 1e-4).all() and (depth[miss] < 1.35 * wall_t).all()
    # Still no geometry: the pixel is a miss (the tracer's sky label; the frame's compositor
    # relabels it "background": tests/field/test_run_options.py), hits the frame keeps are the mesh's.
    assert (labels[miss] == LABELS["sky"]).all()
    np.testing.assert_array_equal(depth[hits.hit], hits.t[hits.hit])


def test_more_background_samples_converge_on_the_wall_s_distance():
    errs = []
    for n in (None, 64, 512):
        _, _, d, hits, _, depth, _ = _primary(_scene(background_samples=n))
        miss = ~hits.hit
        errs.append(float(np.abs(depth[miss] - WALL_X / d[miss, 0]).max()))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.02


def test_a_sky_pixel_where_the_shell_is_transparent_keeps_the_sky():
    tr, _, d, hits, rgb, depth, _ = _primary(_scene(), AWAY)  # looking away from the wall: no crossing
    assert not hits.hit.any()
    np.testing.assert_array_equal(rgb, tr.sky(d))
    assert np.isinf(depth).all()


def test_a_ray_that_leaves_the_mesh_after_a_reflection_sees_the_shell_without_a_depth():
    """Secondary rays (the flood's reflections and refractions) go through `shade_hits`: a miss
    shows the shell's colour there too."""
    scene = _scene()
    tr = Tracer(scene)
    o = np.array([[0.0, 0.3, 0.4]], np.float32)  # in the box beside the quad, toward the wall
    d = np.array([[1.0, 0.0, 0.0]], np.float32)
    hits = tr.intersect(o, d)
    assert not hits.hit.any()
    np.testing.assert_allclose(tr.shade_hits(o, d, hits), [WALL_RGB], atol=1e-5)


def test_background_sky_and_a_run_without_a_shell_keep_today_s_frames():
    """"sky", or a run with no shell, shows what the tracer's sky shows: no hook (bit-identical)."""
    for scene in (_scene("sky"), _scene(outer=False)):
        assert scene.appearance.shade_misses is None and scene.appearance.background == "sky"
        tr, _, d, hits, rgb, depth, _ = _primary(scene)
        miss = ~hits.hit
        np.testing.assert_array_equal(rgb[miss], tr.sky(d[miss]))
        np.testing.assert_array_equal(depth, hits.t)
    bundle = _bundle()
    bundle.outer = OuterField(replace(OuterConfig(), n_samples=0), AABB)  # a run trained without its shell
    assert FieldAppearance(bundle).background == "sky"


def test_fog_thickens_with_the_shell_s_depth_not_at_infinity():
    fog = [gw.Fog(visibility_m=20.0)]
    frames = {bg: gw.simulate(_scene(bg), weather=fog, cameras=[CAM], n_frames=1, progress=False)[0] for bg in ("shell", "sky")}
    clear = gw.simulate(_scene(), weather=[], cameras=[CAM], n_frames=1, progress=False)[0]
    miss = clear.labels == LABELS["background"]  # the shell's pixels
    assert miss.sum() > 100 and np.isfinite(clear.depth[miss]).all()
    # At ~2.5-3 m in 20 m of visibility the wall keeps most of its colour; the sky-background frame
    # is the fog's colour there (infinite depth).
    near_wall = np.abs(frames["shell"].rgb[miss] - clear.rgb[miss]).mean()
    far = np.abs(frames["sky"].rgb[miss] - clear.rgb[miss]).mean()
    assert near_wall < 0.5 * far
    assert not np.allclose(frames["shell"].rgb[miss], clear.rgb[miss])


def test_a_background_given_as_none_is_refused_not_read_as_sky():
    """Review small-3: the one check skips None (not given), so FieldAppearance took background=None
    and rendered the shell's pixels as sky."""
    from geoweather.scene.field_scene import FieldAppearance

    for name in ("background", "background_depth_level"):  # the message names the one given as None (final read B3)
        with pytest.raises(ConfigError, match=f"^{name}: needed here") as err:
            FieldAppearance(None, **{name: None})
        assert "," not in str(err.value).split(":")[0]


def test_a_bad_background_is_a_one_line_error():
    with pytest.raises(ConfigError, match="background: one of shell, sky"):
        _scene("wall")
    with pytest.raises(ConfigError, match="background_samples"):
        _scene(background_samples=0)


@pytest.mark.parametrize("aa_budget, supersample", [(0.0, 1), (1.0, 1), (0.0, 2)])
def test_the_flood_s_water_behind_a_wall_seen_only_as_the_shell_is_hidden_by_it(aa_budget, supersample):
    """Water crossing beyond the shell's wall (a ray just below the horizon meets the water plane
    past x = WALL_X) is behind what the pixel shows: a pixel whose every ray crosses the water
    behind the wall keeps the wall, colour and label; pixels whose rays cross it well in front
    show the water. Also in the anti-aliasing stage's sub-samples (every pixel asked) and with
    supersampling (its centre pass gives depth and labels)."""
    level, eye = 0.2, 0.4
    flood = [gw.Flood(level_m=level, far_field="infinite", wave_amplitude_m=0.0, ground_plane=(0.0, 0.0, 1.0, 0.0),
                      aa_budget=aa_budget)]
    kw = dict(cameras=[CAM], n_frames=1, progress=False, supersample=supersample)
    clear = gw.simulate(_scene(), weather=[], **kw)[0]
    wet = gw.simulate(_scene(), weather=flood, **kw)[0]
    o, d = CAM.rays()
    d = d.reshape(CAM.height, CAM.width, 3)
    below = np.arcsin(np.clip(-d[..., 2] / np.linalg.norm(d, axis=-1), -1, 1))  # angle below the horizon
    half_px = 0.5 * np.radians(40.0) / CAM.height
    s_near_edge = (eye - level) / np.tan(np.maximum(below + half_px, 1e-9))  # the pixel's steepest ray
    s_far_edge = (eye - level) / np.tan(np.maximum(below - half_px, 1e-9))
    shell = clear.labels == LABELS["background"]
    behind = shell & (below > 0) & (s_near_edge > clear.depth)
    front = shell & (below > half_px) & (s_far_edge < 0.8 * clear.depth)
    assert behind.sum() >= 8 and front.sum() >= 8
    assert (wet.labels[behind] == LABELS["background"]).all()
    np.testing.assert_allclose(wet.rgb[behind], clear.rgb[behind], atol=1e-5)
    assert (wet.labels[front] == LABELS["water"]).all()


def test_a_refracted_ray_that_misses_the_mesh_sees_the_shell_through_the_water_not_the_water_s_colour():
    """Under the fox's lake 96 % of the refracted rays missed the mesh: with an endless path the
    water showed only its own colour, and the few rays that struck the submerged wall were white
    blotches in it. A ray past the mesh shows the shell at its depth, attenuated over that path."""
    from geoweather.weather.flood.water import attenuate_in_water, refracted_radiance, shade_seen

    scene = _scene()
    flood = gw.Flood(level_m=0.2, far_field="infinite", wave_amplitude_m=0.0, ground_plane=(0.0, 0.0, 1.0, 0.0))
    layer = flood.prepare(scene, [CAM])
    tr = Tracer(scene)
    pts = np.array([[1.9, y, 0.2] for y in np.linspace(-0.3, 0.3, 5)], np.float32)  # on the water, before the wall
    dirs = np.array([[0.9, 0.0, -0.3]] * 5, np.float32)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    up = np.array([[0.0, 0.0, 1.0]] * 5, np.float32)
    got = refracted_radiance(tr, layer.surface, pts, dirs, up)
    from geoweather.physics import optics
    from geoweather.rays import spawn_ray

    td = optics.refract(dirs, up, layer.surface.optics.ior)[0]
    o = spawn_ray(pts, up, td)
    h = tr.intersect(o, td)
    lit, seen = shade_seen(tr, o, td, h)
    assert not h.hit.any() and np.isfinite(seen).all() and (seen > 0.5).all()  # the shell, ~0.6 past the points
    np.testing.assert_allclose(got, attenuate_in_water(lit, seen, layer.surface.optics), atol=1e-6)
    # Eq. 16 written out from the shell's own colour and depth (not through the water's code)
    shell, t = scene.appearance.shade_misses(o, td, tr.sky(td))
    opt = layer.surface.optics
    tc = np.exp(-np.asarray(opt.beta_c_per_m) * t[:, None])
    np.testing.assert_allclose(got, shell * tc + np.asarray(opt.color) * (1.0 - tc), atol=1e-5)
    assert np.abs(got - np.asarray(layer.surface.optics.color, np.float32)).max() > 0.05
    # a scene that shows only the sky past its mesh: the distance is the hit's own (inf), as before
    sky_tr = Tracer(_scene("sky"))
    h2 = sky_tr.intersect(o, td)
    _, seen2 = shade_seen(sky_tr, o, td, h2)
    assert seen2 is h2.t


def _flood_layer_and_tracer(weather):
    from geoweather.render.prepare import prepare

    tr, _ = prepare(_scene(), weather, [CAM])
    return tr, [l for l in tr.layers if hasattr(l, "surface")][0].surface


FLAT_FLOOD = dict(level_m=0.2, far_field="infinite", wave_amplitude_m=0.0, ground_plane=(0.0, 0.0, 1.0, 0.0))


def test_fused_and_plain_flood_shading_agree_under_fog_on_a_shell_scene():
    """The fused flood path and its plain reference attenuate a reflected ray that misses the mesh
    over the same distance (the shell's depth: `Tracer.seen_distance`), with fog in the air, one
    interleave block or two; fog changes the water's colour there, but less than fog to infinity."""
    from geoweather.weather.flood.water import Interleave, shade_from_above

    pts = np.array([[1.0, y, 0.2] for y in np.linspace(-0.3, 0.3, 5)], np.float32)
    d = np.array([[0.9, 0.0, -0.15]] * 5, np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.array([[0.0, 0.0, 1.0]] * 5, np.float32)
    out = {}
    for fog in (False, True):
        tr, surf = _flood_layer_and_tracer([gw.Flood(**FLAT_FLOOD)] + ([gw.Fog(visibility_m=20.0)] if fog else []))
        assert not tr.intersect(*_mirror_rays(pts, d, n)).hit.any()  # the mirror rays miss the mesh
        for b in (1, 2):
            il = Interleave.image(1, 5, b, window=False)
            fused = shade_from_above(tr, surf, pts, d, n, fused=True, interleave=il)
            plain = shade_from_above(tr, surf, pts, d, n, fused=False, interleave=il)
            np.testing.assert_allclose(fused, plain, atol=1e-5)
            out[fog, b] = fused
    np.testing.assert_allclose(out[True, 1], out[True, 2], atol=1e-5)
    assert np.abs(out[True, 1] - out[False, 1]).max() > 1e-3  # the fog is there


def _mirror_rays(pts, d, n):
    """The mirror rays leaving surface points (N, 3) hit along d (N, 3) with normals n: (origins, dirs)."""
    from geoweather.physics import optics
    from geoweather.rays import spawn_ray

    r = optics.reflect(d, n)
    return spawn_ray(pts, n, r), r


def test_a_camera_under_water_sees_the_shell_mirrored_at_its_depth_not_the_water_s_colour():
    """Seen from below at a grazing angle (total internal reflection: R = 1), the mirror rays leave
    the mesh toward the shell: what the submerged camera sees is the shell attenuated over the
    water between (Eq. 16, written out here from the shell's own colour and depth), not the
    water's flat colour of an endless path."""
    from geoweather.weather.flood.water import shade_from_below

    tr, surf = _flood_layer_and_tracer([gw.Flood(**FLAT_FLOOD)])
    pts = np.array([[1.0, y, 0.2] for y in np.linspace(-0.3, 0.3, 5)], np.float32)
    d = np.array([[0.995, 0.0, 0.1]] * 5, np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.array([[0.0, 0.0, 1.0]] * 5, np.float32)
    got = shade_from_below(tr, surf, pts, d, n)
    o, r = _mirror_rays(pts, d, n)
    assert not tr.intersect(o, r).hit.any()
    shell, t = tr.scene.appearance.shade_misses(o, r, tr.sky(r))
    assert np.isfinite(t).all()
    opt = surf.optics
    tc = np.exp(-np.asarray(opt.beta_c_per_m) * t[:, None])
    np.testing.assert_allclose(got, shell * tc + np.asarray(opt.color) * (1.0 - tc), atol=1e-5)
    assert np.abs(got - np.asarray(opt.color)).max() > 0.05
