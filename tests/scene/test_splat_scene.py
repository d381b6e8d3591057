"""A 3DGS splat as a Scene: loaded by header, primary pixels from the rasterizer, a fused mesh
for the ray questions, every weather on it."""
from __future__ import annotations

import numpy as np
import pytest

import data_gen
import geoweather as gw
from data_gen.splats import mesh_splats
from geoweather.api import prepare
from geoweather.conventions import srgb_to_linear
from geoweather.io.splat import SplatData, write_inria_cameras, write_splat
from geoweather.render.compositor import render_frame
from geoweather.scene.splat_scene import SplatAppearance, SplatSceneConfig, load_splat_scene
from geoweather.weather.base import WeatherLayer

W, H = 48, 36


def _cams(n, w=W, h=H):
    return data_gen.orbit_path(n, width=w, height=h, centre=(0, 0, 0.5), radius_m=7.0, height_m=3.5)


@pytest.fixture(scope="module")
def box_splat(tmp_path_factory):
    """box_under_roof as 40k flat Gaussians in albedo colours, with 12 training views."""
    d = tmp_path_factory.mktemp("splat")
    mesh = data_gen.box_under_roof()
    s = mesh_splats(mesh, 40_000, rng=np.random.default_rng(0))
    write_splat(d / "point_cloud.ply", SplatData(**s.file_fields()))
    write_inria_cameras(d / "cameras.json", _cams(12, 128, 96))
    return d / "point_cloud.ply", mesh


@pytest.fixture(scope="module")
def scene(box_splat):
    # the file is in metres, +Z up: said, so the fused mesh compares with the true one as it is
    return load_splat_scene(box_splat[0], config=SplatSceneConfig(fusion_width=128, voxel_m=0.06, up="+z", metres_per_unit=1.0))


def test_load_scene_picks_the_splat_loader_by_header(box_splat, tmp_path):
    import trimesh

    trimesh.creation.box().export(tmp_path / "mesh.ply")
    assert not isinstance(gw.load_scene(tmp_path / "mesh.ply").appearance, SplatAppearance)
    scene = gw.load_scene(box_splat[0])  # scene.registry's splat source, sniffed by header
    assert isinstance(scene.appearance, SplatAppearance) and scene.n_faces > 0
    assert scene.appearance.frame["fusion_cameras"] == "cameras.json"


def test_fused_mesh_matches_the_true_mesh(scene, box_splat):
    """Chamfer-L1 (point to triangle) of the fused mesh to box_under_roof: both ways within a
    voxel (0.06 m) on average."""
    from geoweather.field.metrics import chamfer_to_surfaces
    from geoweather.geometry.planes import sample_faces

    mesh = box_splat[1]
    rng = np.random.default_rng(1)
    rp = sample_faces(scene.vertices, scene.faces, 50_000, rng)
    tp = sample_faces(mesh.vertices, mesh.faces, 50_000, rng)
    ch = chamfer_to_surfaces((scene.vertices, scene.faces), rp, (mesh.vertices, mesh.faces), tp)
    assert ch.accuracy < 0.06 and ch.completeness < 0.06, ch


def test_clear_frame_is_the_rasterized_splat_over_the_sky(scene):
    """No weather: the frame is srgb_to_linear(the splat's colour) over the sky, its depth the
    splat's median depth."""
    cam = scene.default_cameras(1, width=W, height=H)[0]
    tracer, _ = prepare(scene, [], [cam])
    fr = render_frame(tracer, cam)
    img = scene.appearance.render(cam)
    a = img.alpha[..., None]
    un = np.where(a > 0, img.rgb / np.maximum(a, 1e-30), 0)
    _, dirs = cam.rays()
    want = srgb_to_linear(np.clip(un, 0, 1)) * a + (1 - a) * tracer.sky(dirs.reshape(-1, 3)).reshape(H, W, 3)
    np.testing.assert_allclose(fr.rgb, want, atol=1e-5)
    fin = np.isfinite(img.median_depth)
    np.testing.assert_array_equal(fr.depth[fin], img.median_depth[fin])


def test_fog_uses_the_splats_depth(scene):
    """Homogeneous fog: L' = T L + (1 - T) c with T = exp(-sigma d), d the splat's depth."""
    cam = scene.default_cameras(1, width=W, height=H)[0]
    clear = render_frame(prepare(scene, [], [cam])[0], cam)
    fog = gw.Fog(visibility_m=20.0)
    fr = render_frame(prepare(scene, [fog], [cam])[0], cam)
    fin = np.isfinite(clear.depth)
    t = np.exp(-(3.912 / 20.0) * clear.depth[fin])[:, None]
    want = clear.rgb[fin] * t + np.asarray(fog.color, np.float32) * (1 - t)
    np.testing.assert_allclose(fr.rgb[fin], want, atol=2e-5)


def test_fog_keeps_faint_gaussians_over_the_sky_at_their_own_depth(scene):
    """A pixel mostly sky behind a faint splat (alpha < 1/2) is the sky fogged at its distance
    with the splat over it fogged at the splat's depth: (1 - a) M(sky) + T C + a S, not the
    whole pixel fogged as sky, which turned every translucent Gaussian into fog."""
    cam = scene.default_cameras(1, width=W, height=H)[0]
    fog = gw.Fog(visibility_m=20.0)
    tracer = prepare(scene, [fog], [cam])[0]
    fr = render_frame(tracer, cam)
    o, dirs = cam.rays()
    dirs = dirs.reshape(-1, 3)
    origins = np.broadcast_to(o, dirs.shape)
    rgb, _, labels, front, _ = tracer.shade_primary(cam, origins, dirs, tracer.intersect(o, dirs))
    assert front is not None and len(front.idx) > 0
    i = front.idx[labels[front.idx] == gw.LABELS["sky"]]
    f = np.isin(front.idx, i)
    c, a, d = front.color[f], front.alpha[f], front.depth[f]
    oi, di = np.ascontiguousarray(origins[i]), np.ascontiguousarray(dirs[i])
    sky = tracer.attenuate(tracer.sky(di), oi, di, np.full(len(i), np.inf, np.float32))
    want = (1 - a)[:, None] * sky + tracer.attenuate(c, oi, di, d) - (1 - a)[:, None] * tracer.attenuate(0 * c, oi, di, d)
    np.testing.assert_allclose(fr.rgb.reshape(-1, 3)[i], want, atol=2e-5)
    whole = tracer.attenuate(rgb[i], oi, di, np.full(len(i), np.inf, np.float32))  # the old rule
    assert np.abs(whole - want).max() > 1e-2


@pytest.mark.parametrize("weather", [
    [gw.Flood(level_m=0.3)],
    [gw.Snow(depth_m=0.1)],
    [gw.Rain(count=2000)],
    [gw.Snow(depth_m=0.1), gw.Snowfall(count=2000), gw.Fog(visibility_m=60)],
], ids=["flood", "snow", "rain", "snow+snowfall+fog"])
def test_every_weather_renders_on_a_splat_scene(scene, weather):
    cam = scene.default_cameras(1, width=W, height=H)[0]
    clear = render_frame(prepare(scene, [], [cam])[0], cam)
    fr = render_frame(prepare(scene, weather, [cam], seed=0)[0], cam, t=0.5)
    assert np.isfinite(fr.rgb).all() and fr.rgb.min() >= 0
    assert np.abs(fr.rgb - clear.rgb).mean() > 1e-3  # the weather changed the frame
    name = type(weather[0]).__name__
    if name == "Flood":
        water = fr.masks["water"] > 0
        assert water.mean() > 0.1  # the ground around the box is under 0.3 m of water
        assert (fr.labels[water] == gw.LABELS["water"]).mean() > 0.9
    if name == "Snow":
        ground = (clear.labels == gw.LABELS["building"]) & (fr.masks.get("snow", np.zeros_like(clear.depth)) > 0.5)
        # snow cover (its geometry depth-tested in front of the Gaussians) brightens the ground
        assert ground.mean() > 0.05
        assert fr.rgb[ground].mean() > clear.rgb[ground].mean() + 0.05


# --- the scene frame of a splat (up, ground, metres per unit) ----------------------------------------
def _turned(data: SplatData, rot: np.ndarray, units_per_m: float, shift: np.ndarray) -> SplatData:
    """The splat as a file in another frame: x_file = units_per_m R x + shift."""
    from geoweather.raster.splats import quat_multiply, rotmat_to_quat

    q = quat_multiply(rotmat_to_quat(rot)[None], data.unit_quats.astype(np.float64))
    return SplatData(means=(units_per_m * data.means.astype(np.float64) @ rot.T + shift).astype(np.float32), sh=data.sh,
                     opacity_logit=data.opacity_logit, log_scales=(data.log_scales + np.log(units_per_m)).astype(np.float32),
                     quats=q.astype(np.float32), normals=data.normals)


def _turned_camera(cam, rot, units_per_m, shift):
    import dataclasses

    c2w = cam.c2w.copy()
    c2w[:3, :3] = rot @ c2w[:3, :3]
    c2w[:3, 3] = units_per_m * rot @ c2w[:3, 3] + shift
    return dataclasses.replace(cam, c2w=c2w)


@pytest.fixture(scope="module")
def box_data():
    s = mesh_splats(data_gen.box_under_roof(), 15_000, rng=np.random.default_rng(3))
    return SplatData(**s.file_fields())


FAST = dict(fusion_width=96, max_resolution=64, frame_views=12)


def test_turned_scaled_splat_with_cameras_comes_back_level_and_metric(box_data, tmp_path):
    """The box splat turned by a random rotation, in units of 1/7 m, with training cameras at
    a 1.6 m eye height (a walk around it): up within 0.5 degrees, metres per unit within 3%, the
    ground at z = 0 within 5 cm, all from the cameras and the Gaussians (no hand flags)."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(random_state=5).as_matrix()
    k, shift = 7.0, np.array([3.0, -2.0, 11.0])
    cams = [_turned_camera(c, rot, k, shift) for c in
            data_gen.orbit_path(12, width=128, height=96, centre=(0, 0, 0.5), radius_m=4.5, height_m=1.1)]
    write_splat(tmp_path / "point_cloud.ply", _turned(box_data, rot, k, shift))
    write_inria_cameras(tmp_path / "cameras.json", cams)
    scene = gw.load_scene(tmp_path / "point_cloud.ply")
    fr = scene.frame
    assert np.degrees(np.arccos(np.clip(fr.up_source @ (rot @ [0, 0, 1]), -1, 1))) < 0.5
    assert fr.scale == pytest.approx(1 / k, rel=0.03) and fr.scale_est.method == "camera_height"
    ground = fr.points_to_scene(_turned(box_data, rot, k, shift).means[np.abs(box_data.means[:, 2]) < 1e-6])
    assert abs(np.median(ground[:, 2])) < 0.05
    # the manifest's record says how
    assert scene.appearance.frame["scene_frame"]["scale"]["method"] == "camera_height"


def test_splat_without_cameras_is_stood_on_its_planes_and_assumed_20_m_across(box_data, tmp_path, capsys):
    """A .ply alone (no cameras.json) has no metric cue: up from the fused mesh's planes, and
    its size assumed (ASSUMED_SCENE_EXTENT_M), said on stderr; not its unit taken as a metre."""
    from geoweather.geometry.scene_frame import ASSUMED_SCENE_EXTENT_M
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_euler("x", -90, degrees=True).as_matrix()  # +Z up -> +Y up, as many exporters write
    write_splat(tmp_path / "point_cloud.ply", _turned(box_data, rot, 300.0, np.zeros(3)))
    scene = load_splat_scene(tmp_path / "point_cloud.ply", config=SplatSceneConfig(**FAST))
    fr = scene.frame
    assert np.degrees(np.arccos(np.clip(fr.up_source @ (rot @ [0, 0, 1]), -1, 1))) < 1.0
    assert fr.scale_est.method == "assumed_extent" and fr.scale_est.confidence <= 0.1
    size = np.linalg.norm(np.subtract(*np.percentile(scene.vertices, [99, 1], axis=0)))
    assert size == pytest.approx(ASSUMED_SCENE_EXTENT_M, rel=0.15)
    assert "taken to be 20 m across" in capsys.readouterr().err
    # no training cameras: the default path is an orbit in physical time, not a list of views
    # (two of which, 1/24 s apart, gave rain hundreds of m/s of motion blur)
    from geoweather.cameras import CameraPath

    path = scene.path()
    assert isinstance(path, CameraPath)
    a, b = scene.default_cameras(2, width=W, height=H, fps=24.0)
    step = np.linalg.norm(b.origin - a.origin) * 24.0
    assert step == pytest.approx(path.info["speed_m_s"], rel=0.01) and step < 10.0


def test_splat_up_and_metres_per_unit_given_are_used_as_given(box_data, tmp_path):
    rot = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # x_file = R x: up (R e_z) is the file's +y
    write_splat(tmp_path / "point_cloud.ply", _turned(box_data, rot, 4.0, np.zeros(3)))
    scene = gw.load_scene(tmp_path / "point_cloud.ply", up="+y", metres_per_unit=0.25)
    assert scene.frame.up.method == "given" and scene.frame.scale == 0.25
    np.testing.assert_allclose(scene.frame.up_source, [0, 1, 0])
    with pytest.raises(gw.ConfigError, match="up"):
        SplatSceneConfig(up="sideways")


def test_translucent_splat_pixels_have_the_depth_of_what_is_behind(scene):
    """Where the splat's alpha stays below 1/2 (its edges), the pixel is mostly sky: its depth is
    inf (as its label is sky), so fog treats it as the sky instead of fogging the whole pixel at
    a faint Gaussian's expected depth."""
    cam = scene.default_cameras(1, width=W, height=H)[0]
    fr = render_frame(prepare(scene, [], [cam])[0], cam)
    a = scene.appearance.render(cam).alpha
    faint = (a > 0.01) & (a < 0.5) & (fr.labels == gw.LABELS["sky"])
    assert faint.sum() >= 5
    assert np.isinf(fr.depth[faint]).all()


class _FixedDrops(WeatherLayer):
    """A weather layer whose particles are given Gaussians (a test's drops), nothing else."""

    name = "drops"

    def __init__(self, splats):
        self.splats = splats

    def particles(self, ctx, buf):
        return self.splats


def test_a_drop_behind_a_faint_splat_is_seen_through_it(scene):
    """Particles are sorted with the splat's Gaussians (one pass): a drop on the ray of a pixel
    the splat covers faintly (0 < alpha < 1/2), far behind it, is seen through it, (1 - a)
    a_d (c_d - sky) brighter, not pasted over it as when particles were composited over the
    finished frame (a_d (c_d - pixel))."""
    from geoweather.contracts import ParticleSplats
    from geoweather.raster.gaussians import Gaussians, rasterize
    from geoweather.render.tracer import Tracer

    cam = scene.default_cameras(1, width=W, height=H)[0]
    clear = render_frame(Tracer(scene), cam)
    img = scene.appearance.render(cam)
    faint = (img.alpha > 0.05) & (img.alpha < 0.45) & (clear.labels == gw.LABELS["sky"])
    assert faint.any()
    y, x = np.argwhere(faint)[0]
    _, dirs = cam.rays()
    pos = cam.origin + 2.0 * np.nan_to_num(img.depth[y, x], posinf=20.0) * dirs[y, x]
    drop = ParticleSplats(pos[None], np.full((1, 3), 0.05), np.array([[1.0, 0, 0, 0]]), np.array([0.9]),
                          np.array([[2.0, 2.0, 2.0]]))
    fr = render_frame(Tracer(scene, [_FixedDrops(drop)]), cam)
    a_d = rasterize(Gaussians.from_numpy(drop.positions, drop.scales, drop.quats, drop.opacity, drop.color), cam,
                    backend="numba").alpha.numpy()[y, x]
    assert a_d > 0.3
    sky = Tracer(scene).sky(dirs[y, x][None].astype(np.float32))[0]
    want = clear.rgb[y, x] + (1.0 - img.alpha[y, x]) * a_d * (2.0 - sky)
    np.testing.assert_allclose(fr.rgb[y, x], want, atol=1e-4)
    pasted = clear.rgb[y, x] + a_d * (2.0 - clear.rgb[y, x])  # the old order: over the finished pixel
    assert np.abs(pasted - want).max() > 0.05


def _noisy_plane(n=40, jitter=0.02, seed=0):
    """An n x n grid on z = 0 at 5 cm spacing, z jittered by `jitter` m."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * 0.05, np.arange(n) * 0.05)
    v = np.stack([x.ravel(), y.ravel(), rng.normal(0, jitter, n * n)], 1)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    i = i.ravel()
    f = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    return v, f


def test_smoothed_normals_of_a_noisy_plane_look_up():
    """The fused mesh's normals for the surface layers: on a plane with 2 cm noise at 5 cm
    spacing the facets tilt by tens of degrees; 8 passes of 1-ring averaging bring the vertex
    normals within a few degrees of up (interior vertices), each pass closer."""
    from geoweather.scene.splat_scene import smooth_vertex_normals

    v, f = _noisy_plane()
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    inner = (v[:, 0] > 0.3) & (v[:, 0] < 1.6) & (v[:, 1] > 0.3) & (v[:, 1] < 1.6)
    tilt = lambda n: np.degrees(np.arccos(np.clip(n[:, 2], -1, 1)))  # noqa: E731
    assert np.median(tilt(fn)) > 20
    med = [np.median(tilt(smooth_vertex_normals(v, f, k)[inner])) for k in (0, 2, 8)]
    assert med[0] > med[1] > med[2] and med[2] < 5, med
    flat = v.copy()
    flat[:, 2] = 0
    np.testing.assert_allclose(smooth_vertex_normals(flat, f, 0), np.tile([0, 0, 1.0], (len(v), 1)), atol=1e-6)


def test_smoothed_normals_of_no_faces_are_zero():
    from geoweather.scene.splat_scene import smooth_vertex_normals

    n = smooth_vertex_normals(np.zeros((3, 3)), np.zeros((0, 3), np.int64), 4)
    assert n.shape == (3, 3) and not n.any()


def test_normal_smoothing_config_is_checked():
    with pytest.raises(gw.ConfigError, match="splat.normal_smoothing"):
        SplatSceneConfig(normal_smoothing=-1)


def test_proxy_hits_behind_a_transparent_splat_are_misses_for_the_interfaces(scene):
    """`render.compositor._seen_hits`: a fused-mesh hit whose pixel the splat leaves showing the
    sky is a miss for the interfaces (the flood's water is seen there, not stopped at the
    proxy's silhouette); other hits keep their distance and take the proxy's smoothed normals."""
    from types import SimpleNamespace

    from geoweather.render.compositor import _seen_hits
    from geoweather.rays import Hits

    hits = Hits(np.array([3.0, 4.0, np.inf], np.float32), np.array([0, 1, -1]), np.full((3, 2), 0.25, np.float32),
                np.tile(np.float32([1, 0, 0]), (3, 1)), np.ones((3, 3), np.float32))
    hits.normal[2] = 0
    labels = np.array([gw.LABELS["sky"], gw.LABELS["building"], gw.LABELS["sky"]], np.uint8)
    seen = _seen_hits(SimpleNamespace(scene=SimpleNamespace(appearance=scene.appearance)), hits, labels)
    assert seen.hit.tolist() == [False, True, False] and np.isinf(seen.t[[0, 2]]).all() and seen.t[1] == 4.0
    vn = scene.appearance.vertex_normals[scene.appearance.faces[1]]
    want = 0.5 * vn[0] + 0.25 * vn[1] + 0.25 * vn[2]
    np.testing.assert_allclose(seen.normal[1], want / np.linalg.norm(want), atol=1e-6)
    mesh = SimpleNamespace(scene=SimpleNamespace(appearance=object()))  # a mesh frame: sky only where it misses
    assert _seen_hits(mesh, hits, np.array([1, 1, gw.LABELS["sky"]], np.uint8)) is hits


def test_fog_over_a_faint_splat_with_a_drop_behind_it_keeps_the_splats_sky_label_and_front_layer(scene):
    """A drop behind a faint splat (own alpha < 1/2) in fog: the drop takes the splat's colour
    share above 1/2, but what the pixel IS comes from the splat's own alpha: sky label, depth
    inf (the sky, fogged at its distance) and the splat a front layer at its own depth, as
    without the drop; the drop adds its layer, fogged at its depth."""
    from geoweather.contracts import ParticleSplats
    from geoweather.render.tracer import Tracer

    cam = scene.default_cameras(1, width=W, height=H)[0]
    fogged = prepare(scene, [gw.Fog(visibility_m=20.0)], [cam])[0]
    o, dirs = cam.rays()
    flat = dirs.reshape(-1, 3)
    origins = np.broadcast_to(o, flat.shape)
    hits = fogged.intersect(o, flat)
    img = scene.appearance.render(cam)
    clear = render_frame(fogged, cam)
    mesh_hit = (hits.hit & (hits.face < scene.n_faces)).reshape(H, W)
    faint = (img.alpha > 0.25) & (img.alpha < 0.45) & (clear.labels == gw.LABELS["sky"]) & mesh_hit
    assert faint.any()
    y, x = np.argwhere(faint)[0]
    pos = cam.origin + 2.0 * img.depth[y, x] * dirs[y, x]
    drop = ParticleSplats(pos[None], np.full((1, 3), 0.05), np.array([[1.0, 0, 0, 0]]), np.array([0.95]),
                          np.array([[2.0, 2.0, 2.0]]))
    tracer = Tracer(scene, fogged.layers + [_FixedDrops(drop)])
    share_img, own, _ = scene.appearance._render_joint(cam, None, [drop], np.full((H, W), np.inf, np.float32))
    assert share_img.alpha[y, x] > 0.5  # the colour share crossed the opacity rule; the splat did not
    np.testing.assert_allclose(own[y, x], img.alpha[y, x], atol=1e-6)
    _, depth, labels, front, part = tracer.shade_primary(cam, origins, flat, hits, particles=[drop])
    i = y * W + x
    assert labels[i] == gw.LABELS["sky"] and np.isinf(depth[i])
    assert front is not None and i in front.idx
    assert part.alpha[y, x] > 0.3
    fr = render_frame(tracer, cam)
    assert fr.labels[y, x] == gw.LABELS["sky"] and np.isinf(fr.depth[y, x])


def test_a_finished_particle_layer_on_a_splat_scene_is_refused(scene):
    """A layer that hands a rasterized ParticleLayer (no Gaussians to sort with the splat's, and
    no buffers to depth-test it against: buf is None before the primary pass) gets one clear
    error naming it, instead of being pasted over the splat."""
    from geoweather.contracts import ParticleLayer
    from geoweather.render.tracer import Tracer

    cam = scene.default_cameras(1, width=W, height=H)[0]
    z = np.zeros((H, W), np.float32)
    finished = ParticleLayer(np.zeros((H, W, 3), np.float32), z + 0.5, z + 1.0)
    with pytest.raises(TypeError, match="'drops'.*ParticleLayer.*ParticleSplats"):
        render_frame(Tracer(scene, [_FixedDrops(finished)]), cam)


# --- the surface a primary pixel's surface layers read: the splat's own ---------------------------
def _all_pixels(shape) -> np.ndarray:
    return np.arange(shape[0] * shape[1])


def test_depth_normals_of_a_tilted_plane_are_its_normal_and_of_nothing_zero():
    from geoweather.geometry.normals import depth_normals

    n = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    ys, xs = np.mgrid[0:20, 0:30].astype(np.float64)
    pts = np.stack([0.1 * xs, 0.1 * ys, -(n[0] * 0.1 * xs + n[1] * 0.1 * ys) / n[2]], -1)
    depth = np.linalg.norm(pts - [1.5, 1.0, 5.0], axis=-1)  # seen from a point 5 m above it
    depth[:, :4] = np.inf  # a border of nothing: its neighbours use the other side
    valid = np.isfinite(depth)
    got = depth_normals(pts, depth, _all_pixels(depth.shape), window_px=5).reshape(20, 30, 3)
    np.testing.assert_allclose(np.abs(got[valid] @ n), 1.0, atol=1e-6)
    assert not got[~valid].any()
    assert not depth_normals(pts, np.full_like(depth, np.inf), _all_pixels(depth.shape), window_px=5).any()


def _wall_over_a_far_plane():
    """A camera at 0 looking +z, 40 x 30, f = 40: columns < 20 see the wall z = 3 (normal -z),
    the rest a plane of normal (0, -0.8, -0.6) 15 m out (the review's M2 case)."""
    ys, xs = np.mgrid[0:30, 0:40].astype(np.float64)
    d = np.stack([(xs + 0.5 - 20) / 40, (ys + 0.5 - 15) / 40, np.ones_like(xs)], -1)
    n_far = np.array([0.0, -0.8, -0.6])
    t_far = -15.0 / (d @ n_far)  # n_far . x = -15 (a plane facing the camera)
    t = np.where(xs < 20, 3.0, t_far)
    pts = d * t[..., None]
    return pts, t * np.linalg.norm(d, axis=-1), n_far


def test_depth_normals_next_to_a_depth_edge_keep_their_own_surfaces_normal():
    """The pixels of a near wall beside a far plane get the wall's normal up to the edge (the
    far plane's few pixels in their box, whose cross products were 25x larger, gave them n_far
    . n_near = 0.6 at 2 px from it), and the far plane's pixels its own."""
    from geoweather.geometry.normals import depth_normals

    pts, depth, n_far = _wall_over_a_far_plane()
    got = depth_normals(pts, depth, _all_pixels(depth.shape), window_px=5).reshape(30, 40, 3)
    assert (np.abs(got[:, :20] @ [0.0, 0.0, -1.0]) > 0.99).all()
    assert (np.abs(got[:, 20:] @ n_far) > 0.99).all()


def _a_one_pixel_wide_pole():
    """`_wall_over_a_far_plane` with the wall cut down to column 10 alone, at 3 m (a pole, a post)."""
    pts, depth, n_far = _wall_over_a_far_plane()
    ys, xs = np.mgrid[0:30, 0:40].astype(np.float64)
    d = np.stack([(xs + 0.5 - 20) / 40, (ys + 0.5 - 15) / 40, np.ones_like(xs)], -1)
    t_far = -15.0 / (d @ n_far)
    t = np.where(xs == 10, 3.0, t_far)
    return d * t[..., None], t * np.linalg.norm(d, axis=-1)


def test_depth_normals_of_a_one_pixel_wide_pole_are_its_own_or_none():
    """A 1-px-wide pole before a far plane: both of its horizontal neighbours are the far
    surface, and the difference across that edge gave every pole pixel a normal 78 degrees off
    its own (|n . -z| 0.20). Now each pole pixel has its own normal or none (the proxy's then),
    in the compiled kernels and the reference, and the far plane keeps its own."""
    from geoweather.geometry.normals import depth_normals, depth_normals_reference

    pts, depth = _a_one_pixel_wide_pole()
    for fn in (depth_normals, depth_normals_reference):
        got = fn(pts, depth, _all_pixels(depth.shape), window_px=10).reshape(30, 40, 3)
        pole = got[:, 10]
        assert ((np.abs(pole @ [0.0, 0.0, -1.0]) > 0.99) | ~pole.any(axis=1)).all()
        far = got[:, 12:]
        assert (np.abs(far @ [0.0, -0.8, -0.6]) > 0.99).all()


def test_depth_normals_at_a_crease_where_a_wall_stands_on_the_floor_keep_each_ones_own_with_the_gate():
    """A wall (z = 4 m, normal -z) standing on a floor (1 m below the camera, normal -y) at
    window 10: depth is continuous across the crease, so the depth gate keeps both, and the floor
    rows next to the wall's base get |n . up| 0.49 and 0.73, the wall's bottom rows |n . -z|
    0.84-0.93 (where snow piles and puddles sit). The normal-agreement gate at 30 degrees
    (`CREASE_DEG`, off by default: see the noisy ground) keeps each on its own surface's
    (> 0.99), in the compiled kernels and the reference; 180 degrees (no gate) is the blend."""
    from geoweather.geometry.normals import depth_normals, depth_normals_reference

    ys, xs = np.mgrid[0:30, 0:40].astype(np.float64)
    d = np.stack([(xs + 0.5 - 20) / 40, (ys + 0.5 - 15) / 40, np.ones_like(xs)], -1)
    with np.errstate(divide="ignore"):
        t = np.minimum(np.where(d[..., 1] > 0, 1.0 / d[..., 1], np.inf), 4.0)  # the wall from row 25 up
    pts, depth = d * t[..., None], t * np.linalg.norm(d, axis=-1)
    wall, floor = (slice(0, 25), slice(None)), (slice(25, 30), slice(None))
    for fn in (depth_normals, depth_normals_reference):
        got = fn(pts, depth, _all_pixels(depth.shape), window_px=10, crease_deg=30.0).reshape(30, 40, 3)
        assert (np.abs(got[wall] @ [0.0, 0.0, -1.0]) > 0.99).all()
        assert (np.abs(got[floor] @ [0.0, -1.0, 0.0]) > 0.99).all()
        blend = fn(pts, depth, _all_pixels(depth.shape), window_px=10, crease_deg=180.0).reshape(30, 40, 3)
        assert np.abs(blend[25] @ [0.0, -1.0, 0.0]).min() < 0.6


@pytest.mark.xfail(strict=True, reason="the crease gate is keyed on the pixel's own noisy normal (review N1): off by "
                   "default (CREASE_DEG 180) until it has a robust reference; this passes when it does")
def test_depth_normals_on_a_noisy_ground_have_no_worse_tail_than_without_the_crease_gate():
    """A ground plane seen from a 1.6 m eye (640 x 360, fov 60, window 10) with 1 cm of noise on
    the depth, 2-8 m out: the crease gate at 30 degrees should leave the p90 angle error within
    5 % of no gate's. Keyed on each pixel's own noisy normal it is 73.7 against 41.7 degrees (a
    noisy pixel keeps only the neighbours that agree with its noise)."""
    from geoweather.cameras import Camera
    from geoweather.geometry.normals import depth_normals

    cam = Camera.look_at([0.0, 0.0, 1.6], [0.0, 10.0, 0.0], width=640, height=360, fov_y_deg=60.0)
    o, d = cam.rays()
    o, d = np.broadcast_to(o, d.shape).reshape(-1, 3).astype(np.float64), d.reshape(-1, 3).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < 0, -o[:, 2] / d[:, 2], np.inf)  # unit rays: t is the distance
    depth = np.where(np.isfinite(t), t + np.random.default_rng(0).normal(0, 0.01, t.shape), np.inf)
    pts = np.where(np.isfinite(depth)[:, None], o + np.where(np.isfinite(depth), depth, 0)[:, None] * d, 0.0)
    pix = np.flatnonzero((depth > 2.0) & (depth < 8.0))
    p90 = {}
    for gate in (30.0, 180.0):
        n = depth_normals(pts.reshape(360, 640, 3), depth.reshape(360, 640), pix, window_px=10, crease_deg=gate)
        ok = np.abs(n).sum(1) > 0
        assert ok.mean() > 0.99
        p90[gate] = np.percentile(np.degrees(np.arccos(np.clip(np.abs(n[ok, 2]), 0, 1))), 90)
    assert p90[30.0] <= 1.05 * p90[180.0], p90


def test_depth_normals_match_their_numpy_reference():
    """The compiled kernels against `depth_normals_reference` on a noisy depth edge with holes,
    at an even and an odd window, on a subset of the pixels."""
    from geoweather.geometry.normals import depth_normals, depth_normals_reference

    pts, depth, _ = _wall_over_a_far_plane()
    rng = np.random.default_rng(0)
    pts = pts + rng.normal(0, 0.01, pts.shape)
    depth = np.where(rng.random(depth.shape) < 0.1, np.inf, depth)
    pix = rng.choice(depth.size, 500, replace=False)
    for win in (4, 5):
        a = depth_normals(pts, depth, pix, window_px=win)
        b = depth_normals_reference(pts, depth, pix, window_px=win)
        np.testing.assert_allclose(a, b, atol=2e-5)
        assert (np.abs(a).sum(1) > 0).mean() > 0.8
    pts, depth = _a_one_pixel_wide_pole()  # a pixel with no same-surface neighbour on an axis
    pix = _all_pixels(depth.shape)
    np.testing.assert_allclose(depth_normals(pts, depth, pix, window_px=3),
                               depth_normals_reference(pts, depth, pix, window_px=3), atol=2e-5)


def test_rain_wets_a_splats_ground_evenly_where_its_proxy_normals_are_noise(scene):
    """The dark specks of rain on real splats: a fuzzy capture's fused proxy is stacked sheets,
    and the wet films asked each pixel's first proxy hit which way it faces. With the proxy's
    normals replaced by noise (any direction), the films on the open ground around the box
    follow the splat's own surface (`surface_from="splat"`): evenly darker; read from the
    proxy they speckle."""
    app = scene.appearance
    cam = scene.default_cameras(1, width=W, height=H)[0]
    rain = [gw.Rain(count=0, puddles=0.0)]
    clear = render_frame(prepare(scene, [], [cam])[0], cam)
    o, d = cam.rays()
    p = o + clear.depth[..., None] * d
    ground = np.isfinite(clear.depth) & (np.abs(p[..., 2]) < 0.1) & (np.abs(p[..., :2]).max(-1) > 2.6)  # not under the roof
    assert ground.mean() > 0.2
    lum = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    keep = app.vertex_normals, app.surface_from
    rng = np.random.default_rng(0)
    noise = rng.normal(size=app.vertex_normals.shape)
    app.vertex_normals = (noise / np.linalg.norm(noise, axis=1, keepdims=True)).astype(np.float32)
    try:
        ratio = {}
        for src in ("splat", "proxy"):
            app.surface_from = src
            fr = render_frame(prepare(scene, rain, [cam])[0], cam)
            ratio[src] = lum(fr.rgb)[ground] / lum(clear.rgb)[ground]
    finally:
        app.vertex_normals, app.surface_from = keep
    wet = ratio["splat"]
    assert np.median(wet) < 0.85 and (wet < 0.9).mean() > 0.95, (np.median(wet), (wet < 0.9).mean())  # all of it wet
    assert (ratio["proxy"] > 0.95).mean() > 0.2  # the noise left much of it dry: specks


def test_surface_from_is_checked():
    with pytest.raises(gw.ConfigError, match="splat.surface_from"):
        SplatSceneConfig(surface_from="mesh")
    with pytest.raises(gw.ConfigError, match="SplatAppearance.surface_from.*'mesh'"):
        SplatAppearance(None, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), surface_from="mesh")


def test_restyle_is_the_exact_per_hit_transfer_by_default_and_the_per_face_table_when_asked():
    # review M1: the per-face ratio table (the centroid's baked colour, as a mesh's) bought 3-4 % of
    # a frame for 14.7 % of the real capture's pixels off by > 1/255, so it is a knob; the default
    # transfers each hit's own interpolated colour (the reference)
    from types import SimpleNamespace

    from geoweather.physics.color_transfer import PRESETS, LabStats
    from geoweather.weather.snow.snow import Restyle

    rng = np.random.default_rng(5)
    colors = rng.uniform(0.05, 0.9, (6, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 0]])
    src = LabStats.of(colors)
    assert SplatSceneConfig().restyle_per_face is False
    assert SplatAppearance(None, colors, faces).face_albedo is None
    on = SplatAppearance(None, colors, faces, restyle_per_face=True)
    np.testing.assert_allclose(on.face_albedo, colors[faces].mean(1), rtol=1e-6)
    r = Restyle(SimpleNamespace(appearance=on, n_faces=3), src, PRESETS["winter"], 0.8)
    np.testing.assert_array_equal(r.face_ratio, r.ratio_of(on.face_albedo))
    off = SplatAppearance(None, colors, faces, restyle_per_face=False)
    assert off.face_albedo is None
    assert Restyle(SimpleNamespace(appearance=off, n_faces=3), src, PRESETS["winter"], 0.8).face_ratio is None
    with pytest.raises(gw.ConfigError, match="splat.restyle_per_face"):
        SplatSceneConfig(restyle_per_face="yes")


def test_appearance_pickles_its_faces_once_shared_by_its_interpolators():
    # review M2: each VertexInterpolator kept its own reshaped view of the faces, so the appearance
    # (sent to every frame worker) pickled them three times: 38.7 MB vs 18.4 MB on the real capture
    import pickle

    rng = np.random.default_rng(2)
    faces = rng.integers(0, 1000, (20_000, 3))
    app = SplatAppearance(None, rng.random((1000, 3), np.float32), faces,
                          vertex_normals=rng.random((1000, 3), np.float32))
    blob = pickle.dumps(app)
    assert len(blob) < faces.nbytes * 1.2 + 2 * 1000 * 3 * 4
    b = pickle.loads(blob)
    assert b.faces is b._colors_at.faces and b.faces is b._normals_at.faces


def test_frames_take_the_configs_level_of_detail_and_the_fusion_every_gaussian(box_splat):
    """SplatSceneConfig.lod_px reaches the frames' rasterizer settings; 0 renders every Gaussian,
    and the fused proxy (built before any frame) is the same mesh whatever the frames' setting."""
    from geoweather.scene.splat_scene import frame_settings

    assert frame_settings(SplatSceneConfig(lod_px=0.0)).lod_px == 0.0
    assert frame_settings(SplatSceneConfig(lod_px=3.0)).lod_px == 3.0
    with pytest.raises(gw.ConfigError, match="splat.lod_px"):
        SplatSceneConfig(lod_px=-1.0)
    cfg = dict(fusion_width=64, voxel_m=0.12, up="+z", metres_per_unit=1.0)
    a = load_splat_scene(box_splat[0], config=SplatSceneConfig(lod_px=0.0, **cfg))
    b = load_splat_scene(box_splat[0], config=SplatSceneConfig(lod_px=50.0, **cfg))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.appearance.settings.lod_px == 0.0 and b.appearance.settings.lod_px == 50.0


def test_over_background_kernel_equals_numpy_with_nan_inf_and_zero_alpha():
    from geoweather.scene.splat_scene import over_background, over_background_reference

    rng = np.random.default_rng(13)
    n = 5003
    a = rng.random(n).astype(np.float32)
    a[:300] = 0.0  # nothing of the splat
    a[300:600] = 1.0  # opaque
    a[600] = np.nan
    lin, bg = rng.random((n, 3)).astype(np.float32), rng.random((n, 3)).astype(np.float32)
    bg[700] = np.inf
    for got, ref in zip(over_background(lin, a, bg), over_background_reference(lin, a, bg)):
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32))  # bit for bit, NaN included


def test_median_points_kernel_equals_numpy_for_one_broadcast_origin_and_per_ray_origins_with_inf_nan():
    from geoweather.scene.splat_scene import median_points, median_points_reference

    rng = np.random.default_rng(7)
    n = 4001
    dirs = rng.normal(size=(n, 3)).astype(np.float32)
    med = np.where(rng.random(n) < 0.6, rng.uniform(0.1, 80, n), np.inf).astype(np.float32)
    med[:3] = [np.nan, -np.inf, 0.0]
    dirs[5] = [np.inf, 0, 1]
    for origins in (np.broadcast_to(np.float32([1.5, -2.0, 3.25]), (n, 3)), rng.normal(size=(n, 3)).astype(np.float32)):
        got, ref = median_points(origins, dirs, med), median_points_reference(origins, dirs, med)
        assert got.dtype == np.float32 and got.shape == (n, 3)
        np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32))
    assert (got[~np.isfinite(med)] == 0).all()
    np.testing.assert_array_equal(median_points(origins.astype(np.float64), dirs, med), median_points_reference(origins.astype(np.float64), dirs, med))


def test_an_antimatter_splat_without_cameras_loads_stands_up_and_renders_every_weather(box_data, tmp_path):
    """Review captures-10: the .splat path through `gw.load_scene` on its own (no cameras.json, so
    up, scale and cameras come from the Gaussians): the same turned box as the .ply above, written
    in antimatter15's format (8-bit colour and rotation), stands up the same way and renders."""
    from scipy.spatial.transform import Rotation

    from geoweather.io.splat import write_antimatter_splat

    rot = Rotation.from_euler("x", -90, degrees=True).as_matrix()
    turned = _turned(box_data, rot, 300.0, np.zeros(3))
    write_antimatter_splat(tmp_path / "box.splat", SplatData(turned.means, turned.sh[:, :1], turned.opacity_logit,
                                                             turned.log_scales, turned.quats))
    scene = gw.load_scene(tmp_path / "box.splat")  # the registry's splat source, by its suffix
    assert isinstance(scene.appearance, SplatAppearance) and scene.appearance.frame["fusion_cameras"] == "views around"
    assert np.degrees(np.arccos(np.clip(scene.frame.up_source @ (rot @ [0, 0, 1]), -1, 1))) < 1.0
    cam = scene.default_cameras(1, width=W, height=H)[0]
    for weather in ([], [gw.Flood()], [gw.Fog()]):
        f = gw.simulate(scene, weather=weather, cameras=[cam], resolution=(W, H), progress=False, video=False)[0]
        assert f.rgb.shape == (H, W, 3) and np.isfinite(f.rgb).all()


def test_a_splat_without_cameras_offers_its_sfm_frames_up_and_one_with_cameras_does_not(box_data, monkeypatch):
    """A camera-less 3DGS file's up is measured by its fused mesh's planes alone, and where they
    are unsure the file's SfM frame decides (COLMAP's -y, `geometry.scene_frame.SFM_UP`); a file
    with cameras is measured by them, so no convention is offered and its frame is unchanged."""
    from types import SimpleNamespace

    from geoweather.geometry.scene_frame import SFM_UP, SFM_UP_CONFIDENCE
    from geoweather.raster.splats import SplatModel
    from geoweather.scene import splat_scene as S

    asked = []
    monkeypatch.setattr(S, "fuse_splat_mesh", lambda *a, **k: SimpleNamespace(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2]])))
    monkeypatch.setattr(S, "source_frame", lambda *a, **k: asked.append(k.get("up_convention")))
    model = SplatModel.from_data(box_data)
    S.splat_frame(model, [], SplatSceneConfig(**FAST))
    cams = data_gen.orbit_path(3, width=32, height=24, centre=(0, 0, 0.5), radius_m=4.5, height_m=1.1)
    S.splat_frame(model, cams, SplatSceneConfig(**FAST))
    assert asked[0][:2] == (SFM_UP, SFM_UP_CONFIDENCE) and "-y" in asked[0][2]
    assert asked[1] is None
