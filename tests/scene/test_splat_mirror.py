"""A splat's reflection in a water plane from its own render from the mirrored camera
(`scene.splat_mirror`, `SplatAppearance.mirrored_view`, the flood's hook)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import data_gen
import geoweather as gw
from data_gen.splats import mesh_splats
from geoweather.api import prepare
from geoweather.cameras import Camera
from geoweather.io.splat import SplatData, write_inria_cameras, write_splat
from geoweather.rays import Hits
from geoweather.raster.splats import SplatModel, rasterize_splats
from geoweather.render.compositor import render_frame
from geoweather.scene.splat_mirror import (MirroredImage, MirroredTracer, mirror_lookup, mirrored_camera,
                                           mirrored_image, reflected_gaussians)
from geoweather.scene.splat_scene import SplatSceneConfig, load_splat_scene

W, H = 40, 30
UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def model():
    s = mesh_splats(data_gen.box_under_roof(), 6000, rng=np.random.default_rng(0))
    return SplatModel.from_data(SplatData(**s.file_fields()))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("mirror")
    s = mesh_splats(data_gen.box_under_roof(), 15_000, rng=np.random.default_rng(3))
    write_splat(d / "point_cloud.ply", SplatData(**s.file_fields()))
    write_inria_cameras(d / "cameras.json", data_gen.orbit_path(8, width=96, height=72, centre=(0, 0, 0.5), radius_m=7.0,
                                                                height_m=3.5))
    return load_splat_scene(d / "point_cloud.ply", config=SplatSceneConfig(fusion_width=96, voxel_m=0.08, up="+z",
                                                                         metres_per_unit=1.0))


def _cam(w=W, h=H):
    return Camera.look_at((0.3, -6.0, 2.0), (0.0, 0.0, 0.4), width=w, height=h, fov_y_deg=55.0)


def test_mirrored_cameras_rays_are_the_reflections_of_the_cameras_rays():
    cam = _cam()
    m = mirrored_camera(cam, UP, 0.25)
    o, d = cam.rays()
    om, dm = m.rays()
    np.testing.assert_allclose(om, [o[0], o[1], 0.5 - o[2]], atol=1e-6)
    want = d.reshape(-1, 3) * np.float32([1, 1, -1])
    np.testing.assert_allclose(dm.reshape(-1, 3), want, atol=1e-6)


def test_a_mirrored_cameras_render_is_the_flipped_render_of_a_proper_camera(model):
    """The rasterizer takes the mirror's improper rotation as it is: its image equals the render
    of the proper camera with the x axis turned back (cx -> W - cx), flipped left to right."""
    cam = _cam()
    m = mirrored_camera(cam, UP, 0.0)
    c2w = m.c2w.copy()
    c2w[:3, 0] *= -1
    proper = dataclasses.replace(m, c2w=c2w, cx=W - m.cx)
    assert np.linalg.det(m.c2w[:3, :3]) < 0 < np.linalg.det(proper.c2w[:3, :3])
    a, b = rasterize_splats(model, m), rasterize_splats(model, proper)
    assert a.alpha.max() > 0.5
    np.testing.assert_allclose(a.rgb, b.rgb[:, ::-1], atol=2e-5)
    np.testing.assert_allclose(a.alpha, b.alpha[:, ::-1], atol=2e-5)


def test_only_gaussians_above_the_plane_are_in_the_mirrored_view(model):
    from geoweather.scene.splat_mirror import clipped_above

    above = clipped_above(model, UP, 0.5)
    assert 0 < len(above) < len(model) and (above.means[:, 2] > 0.5).all()
    assert ((model.means[:, 2] > 0.5).sum()) == len(above)


def test_the_kept_clipped_model_follows_the_plane_asked_a_to_b_to_a(model):
    """`clipped_above` keeps the last plane's model: plane A, then B, then A again each give
    exactly the Gaussians above THAT plane (never the kept one of another), the same plane asked
    twice is the kept model itself, and a scaled normal is the same plane (its unit normal is
    the key), so it does not gather every Gaussian again."""
    from geoweather.scene.splat_mirror import clipped_above

    a = clipped_above(model, UP, 0.5)
    assert clipped_above(model, UP, 0.5) is a
    assert clipped_above(model, 2.0 * UP, 0.5) is a  # one plane, however its normal is scaled
    b = clipped_above(model, UP, -0.2)
    assert len(b) == (model.means[:, 2] > -0.2).sum() and len(b) > len(a)
    a2 = clipped_above(model, UP, 0.5)
    assert a2 is not a and len(a2) == len(a)
    np.testing.assert_array_equal(a2.means, a.means)
    tilted = clipped_above(model, np.array([0.0, 3.0, 4.0]), 0.1)
    np.testing.assert_array_equal(tilted.means, model.means[model.means.astype(np.float64) @ np.array([0.0, 0.6, 0.8]) > 0.1])


def test_a_plane_above_every_gaussian_mirrors_nothing(model):
    """Hard case: every Gaussian under the water: the mirrored view is empty (alpha 0, depth inf)."""
    view = mirrored_image(model, _cam(), UP, 100.0, settings=_settings(), tol_m=0.1)
    assert view.alpha.max() == 0 and np.isinf(view.depth).all()


def _settings():
    from geoweather.raster.splats import SplatSettings

    return SplatSettings()


def _view(depth_at: dict[int, float], tol_m=0.05):
    cam = _cam()
    m = mirrored_camera(cam, UP, 0.0)
    n = W * H
    color = np.random.default_rng(0).uniform(0.1, 0.9, (n, 3)).astype(np.float32)
    depth = np.full(n, np.inf, np.float32)
    for p, dd in depth_at.items():
        depth[p] = dd
    return MirroredImage(m, UP, 0.0, color, np.where(np.isfinite(depth), 1.0, 0.0).astype(np.float32), depth, tol_m)


def _hits(points, faces):
    points = np.asarray(points, np.float32).reshape(-1, 3)
    return Hits(np.ones(len(points), np.float32), np.asarray(faces), np.zeros((len(points), 2), np.float32),
                np.tile(np.float32([0, 0, 1]), (len(points), 1)), points)


def _sky(d):
    return np.full((len(d), 3), 0.7, np.float32)


def test_lookup_of_a_mirror_ray_is_its_pixel_and_of_a_tilted_ray_its_hit_where_the_depth_agrees():
    p = (2 * H // 3) * W + W // 2  # a pixel below the horizon: its mirrored ray goes up through the plane
    view = _view({p: 0.0})
    cam = view.camera
    px, py = np.array([p % W + 0.5]), np.array([p // W + 0.5])
    dp = cam.pixel_dirs(px, py)[0].astype(np.float64)
    c = cam.origin
    assert dp[2] > 0 and c[2] < 0
    s0 = -c[2] / dp[2]  # where the mirrored ray crosses the plane
    D = s0 + 3.0
    q = c + D * dp
    view = _view({p: D})
    on_plane = c + s0 * dp
    elsewhere = on_plane + np.array([0.4, 0.1, 0.0])
    tilt = (q - elsewhere) / np.linalg.norm(q - elsewhere)
    origins = np.stack([on_plane, elsewhere, elsewhere, elsewhere, on_plane])
    dirs = np.stack([dp, tilt, tilt, -tilt, dp])
    hit_pts = np.stack([q, q, q + 0.2 * tilt, q, q])
    ok, rgb, surface = mirror_lookup(view, origins, dirs, _hits(hit_pts, [0, 0, 0, 0, 7]), _sky, own_faces=5)
    # 0: calm water's mirror ray: its pixel, over the sky by its alpha (1 here)
    # 1: a tilted ray (a wave) to a point the mirrored camera sees at its depth: that pixel's colour
    # 2: ... its hit 0.2 m behind what the mirrored camera sees there (> tol): the tracer's
    # 3: a ray going down (into the water): the tracer's; 4: a hit on weather geometry: the tracer's
    assert ok.tolist() == [True, True, False, False, False]
    np.testing.assert_allclose(rgb[0], view.color[p], atol=1e-6)
    np.testing.assert_allclose(rgb[1], view.color[p], atol=1e-6)
    assert surface[:2].all()


def test_a_mirror_ray_the_fused_mesh_misses_takes_the_mirrored_pixel_over_the_sky():
    p = (2 * H // 3) * W + W // 2
    view = _view({})
    cam = view.camera
    alpha = np.zeros(W * H, np.float32)
    alpha[p] = 0.25
    view = dataclasses.replace(view, alpha=alpha)
    dp = cam.pixel_dirs(np.array([p % W + 0.5]), np.array([p // W + 0.5]))[0].astype(np.float64)
    o = cam.origin + (-cam.origin[2] / dp[2]) * dp
    miss = Hits(np.array([np.inf], np.float32), np.array([-1]), np.zeros((1, 2), np.float32), np.zeros((1, 3), np.float32),
                np.zeros((1, 3), np.float32))
    ok, rgb, surface = mirror_lookup(view, o[None], dp[None], miss, _sky, own_faces=5)
    assert ok[0] and not surface[0]
    np.testing.assert_allclose(rgb[0], 0.25 * view.color[p] + 0.75 * 0.7, atol=1e-6)


@pytest.mark.parametrize("reuse", [False, True], ids=["no_screen_reuse", "screen_reuse_default"])
def test_calm_water_on_a_splat_reflects_exactly_its_render_from_the_mirrored_camera(scene, reuse):
    """A calm mirror (no waves, lambda = inf, R forced to 1, no anti-aliasing): every water pixel
    is the reflection, the Gaussians above the water reflected in it (`reflected_gaussians`,
    not the mirrored camera the frame uses) seen from the camera, over the sky along the
    reflected ray; with the frame's screen cache on too (the default), which must
    leave the rays the mirrored view answers to it (the camera's own view of a splat is not the
    reflection's)."""
    cam = scene.default_cameras(1, width=W, height=H)[0]
    flood = gw.Flood(level_m=0.3, wave_amplitude_m=0.0, lobe_sharpness=float("inf"), reflectance=1.0, aa_budget=0.0,
                     reuse_frame_shading=reuse)
    tracer = prepare(scene, [flood], [cam])[0]
    fr = render_frame(tracer, cam)
    water = (fr.masks["water"] > 0).reshape(-1)
    assert water.mean() > 0.1
    plane = tracer.layers[0].surface.level_plane
    # the reference: the Gaussians above the water reflected in it, seen from the camera itself
    ref = rasterize_splats(reflected_gaussians(scene.appearance.model, plane.normal, plane.offset), cam,
                           settings=scene.appearance.settings)
    _, d = cam.rays()
    d = d.reshape(-1, 3)
    n = plane.normal.astype(np.float32)
    r = d - 2 * (d @ n)[:, None] * n
    a = ref.alpha.reshape(-1, 1)
    want = ref.linear_color().reshape(-1, 3) * a + (1 - a) * tracer.sky(np.ascontiguousarray(r, np.float32))
    got = fr.rgb.reshape(-1, 3)
    np.testing.assert_allclose(got[water], want[water], atol=1e-4)
    # ... which the baked colours were not (the knob off: the fused mesh's vertex colours)
    scene.appearance.mirrored_reflections = False
    try:
        baked = render_frame(prepare(scene, [flood], [cam])[0], cam).rgb.reshape(-1, 3)
    finally:
        scene.appearance.mirrored_reflections = True
    assert np.abs(baked[water] - want[water]).mean() > 3 * np.abs(got[water] - want[water]).mean() + 1e-3


def test_mirrored_view_is_rendered_once_per_camera_and_plane(scene):
    cam = _cam()
    tr = prepare(scene, [], [cam])[0]
    a = scene.appearance.mirrored_view(tr, cam, UP, 0.1)
    b = scene.appearance.mirrored_view(tr, cam, UP, 0.1)
    c = scene.appearance.mirrored_view(tr, cam, UP, 0.2)
    assert isinstance(a, MirroredTracer) and a.view is b.view and c.view is not a.view
    assert a.scene is tr.scene  # the rest is the tracer's


def test_a_change_of_settings_renders_the_mirrored_view_again(scene, monkeypatch):
    """The kept mirrored render is keyed on the appearance's settings too: the bench's level-of-
    detail rows switch SplatSettings between frames of one camera, and a render kept from the
    other setting would be reused."""
    import dataclasses

    calls = _count_mirrored_renders(monkeypatch)
    cam = _cam()
    tr = prepare(scene, [], [cam])[0]
    app = scene.appearance
    kept = app.settings
    try:
        app.mirrored_view(tr, cam, UP, 0.15).view
        app.mirrored_view(tr, cam, UP, 0.15).view
        assert len(calls) == 1
        app.settings = dataclasses.replace(kept, lod_px=2.0)
        app.mirrored_view(tr, cam, UP, 0.15).view
        assert len(calls) == 2
    finally:
        app.settings = kept


def _count_mirrored_renders(monkeypatch) -> list:
    import geoweather.scene.splat_mirror as sm

    calls = []
    real = sm.mirrored_image

    def counted(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(sm, "mirrored_image", counted)
    return calls


def test_camera_under_the_water_gets_no_mirrored_view(scene, monkeypatch):
    """A camera below the plane: its mirror image above the water is no reflection's viewpoint
    (the rays leaving the surface upward are refractions): the tracer itself, nothing rendered."""
    calls = _count_mirrored_renders(monkeypatch)
    cam = Camera.look_at((0.3, -6.0, 0.05), (0.0, 0.0, 0.4), width=W, height=H, fov_y_deg=55.0)
    tr = prepare(scene, [], [cam])[0]
    scene.appearance._mirror_memo = None
    assert scene.appearance.mirrored_view(tr, cam, UP, 0.3) is tr
    assert scene.appearance.mirrored_view(tr, cam, UP, 0.05) is tr  # on the plane too
    assert calls == []


def test_no_water_in_view_renders_no_mirrored_view(scene, monkeypatch):
    """The flood on a splat whose camera looks up, over the water: no upward reflection ray is
    ever shaded, so the second full-frame splat render is never made."""
    calls = _count_mirrored_renders(monkeypatch)
    cam = Camera.look_at((0.3, -6.0, 2.0), (0.0, 0.0, 6.0), width=W, height=H, fov_y_deg=40.0)
    scene.appearance._mirror_memo = None
    tracer, _ = prepare(scene, [gw.Flood(level_m=0.1)], [cam], seed=0)
    render_frame(tracer, cam, t=0.0)
    assert calls == []
    # and the lazy view is rendered when a batch does leave upward
    tr = prepare(scene, [], [_cam()])[0]
    mt = scene.appearance.mirrored_view(tr, _cam(), UP, 0.1)
    o, d = np.tile(np.float32([[0.0, -6.0, 2.0]]), (4, 1)), np.tile(np.float32([[0.0, 0.6, 0.8]]), (4, 1))
    mt.shade_hits(o, d, tr.intersect(o, d))
    assert calls == [1]


def test_wavy_water_on_a_splat_renders_no_mirrored_view(scene, monkeypatch):
    """The mirrored view is asked for calm water only: on waves it answers about half the rays at
    the baked colours' error (bench splat/reflection/waves/*), not worth a second splat render."""
    calls = _count_mirrored_renders(monkeypatch)
    cam = _cam()
    scene.appearance._mirror_memo = None
    tracer, _ = prepare(scene, [gw.Flood(level_m=0.3, wave_amplitude_m=0.01)], [cam], seed=0)
    fr = render_frame(tracer, cam, t=0.0)
    assert (fr.masks["water"] > 0).mean() > 0.05 and calls == []
    tracer, _ = prepare(scene, [gw.Flood(level_m=0.3, wave_amplitude_m=0.0)], [cam], seed=0)
    render_frame(tracer, cam, t=0.0)
    assert calls == [1]


def test_mirrored_render_equals_the_gaussians_reflected_in_the_plane(model):
    """The reference (review M4): the Gaussians above the plane, reflected in it themselves
    (`reflected_gaussians`: means, covariances, SH through the mirror), rendered from the frame
    camera, against the render from the mirrored camera (`mirrored_image`), with view-dependent
    colour (degree-2 SH added) and a tilted plane: the same image. A wrong mirror, clip side or
    offset moves one and not the other. The SH's own frame is turned (a random sh_rotation, as a
    real capture's is: with the identity the SH read in the wrong order, H sh_rotation, passes
    too, H being symmetric), and the second plane's normal is given at twice unit length (the
    clip, the mirror and the reference all take it as unit)."""
    from scipy.spatial.transform import Rotation

    from geoweather.raster.splats import SplatSettings

    rng = np.random.default_rng(2)
    sh = np.concatenate([model.sh, rng.normal(0, 0.2, (len(model), 8, 3)).astype(np.float32)], 1)
    turn = Rotation.from_euler("xyz", [30, -50, 70], degrees=True).as_matrix()
    m = SplatModel(model.means, model.scales, model.quats, model.opacities, sh, turn)
    n = np.array([0.05, -0.03, 1.0])
    n /= np.linalg.norm(n)
    cam = _cam(64, 48)
    for offset, n in ((0.1, n), (0.45, 2.0 * n)):
        view = mirrored_image(m, cam, n, offset, settings=SplatSettings(), tol_m=0.1)
        ref = rasterize_splats(reflected_gaussians(m, n, offset), cam)
        assert ref.alpha.mean() > 0.05
        np.testing.assert_allclose(view.alpha, ref.alpha.reshape(-1), atol=2e-4)
        seen = ref.alpha.reshape(-1) > 0.5
        np.testing.assert_allclose(view.color[seen], ref.linear_color().reshape(-1, 3)[seen], atol=2e-4)
        np.testing.assert_allclose(view.depth[seen], ref.median_depth.reshape(-1)[seen], rtol=1e-4)


def test_the_bench_s_lod_rows_are_interleaved_with_a_control_for_clear_and_all_four(scene):
    """`bench.splats._approximation_rows` (review M1, M4): a row per lod_px for the clear frame and
    the all-four frame, the exact at no error, the control row (the
    exact again, run in turn with the others) equal to it bit for bit, its spread the noise every
    ratio is read against, and the settings given back."""
    from geoweather.bench.registry import BenchContext, all_weathers
    from geoweather.bench.splats import LOD_KNOBS, _approximation_rows

    cam = _cam()
    kept = scene.appearance.settings
    tracers = {"clear": prepare(scene, [], [cam], seed=0)[0], "all": prepare(scene, all_weathers(), [cam], seed=0)[0]}
    rows = _approximation_rows(scene, tracers, [cam], BenchContext.smoke())
    assert scene.appearance.settings is kept
    names = [r.name for r in rows]
    assert names == [f"splat/street_640x360/{n}_lod{v:g}{'_control' if i == len(LOD_KNOBS) - 1 else ''}"
                     for n in ("clear", "all") for i, v in enumerate(LOD_KNOBS)]
    for control in (rows[len(LOD_KNOBS) - 1], rows[-1]):
        assert control.extra["max_err"] == 0  # the exact frame rendered again, in turn with the others
