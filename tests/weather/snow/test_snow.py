"""Snow cover: where it lands (street hard cases), how deep, how it looks, and its edge cases."""
import warnings

import numpy as np
import pytest
import trimesh

import data_gen
from data_gen import MeshBuilder
from data_gen.street import BALCONY_Z, BRIDGE_X, BRIDGE_Z, SHELTER
from geoweather import ConfigError, Snow
from geoweather.cameras import Camera
from geoweather.conventions import LABELS
from geoweather.render.compositor import render_frame
from geoweather.render.prepare import prepare, write_files
from geoweather.render.tracer import Tracer
from geoweather.scene import MeshAppearance, Scene
from geoweather.scene.sources import load_scene
from geoweather.weather.snow.snow_cover import fall_direction, shade_points

SNOW = LABELS["snow"]
DOWN = np.float32([0, 0, -1])


def scene_of(mesh, name="test") -> Scene:
    return Scene(name, mesh.vertices, mesh.faces, mesh.face_labels, MeshAppearance(mesh.face_albedo))


def cam(eye, target, w=96, h=54):
    return Camera.look_at(eye, target, width=w, height=h, fov_y_deg=60)


def first_labels(tracer, origins, dirs=DOWN):
    o = np.asarray(origins, np.float32).reshape(-1, 3)
    d = np.broadcast_to(np.asarray(dirs, np.float32), o.shape).copy()
    h = tracer.intersect(o, d)
    return tracer.labels_of(h), h


def grid_xy(x0, x1, y0, y1, z, n=7):
    x, y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


# --- the street's hard cases, one cover prepared for a handful of views ----------------------
def _car_top(mesh):
    tri = mesh.vertices[mesh.faces]
    up = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0
    car = (mesh.face_labels == LABELS["car"]) & up & (tri[:, :, 2].min(1) > 1.4)
    c = tri[car].reshape(-1, 3)
    near = c[np.abs(c[:, 0] - c[np.argmin(np.abs(c[:, 0] + 10)), 0]) < 3]  # one car, near x = -10
    return near.mean(0)


@pytest.fixture(scope="module")
def street():
    scene = load_scene("synthetic:street")
    mesh = data_gen.build_street(data_gen.StreetSpec())
    car = _car_top(mesh)
    (sx0, sy0), (sx1, sy1), sz = SHELTER
    bx = 0.5 * sum(BRIDGE_X)
    cams = [
        cam([5, -2, 3], [5, 6.5, 0.5]),  # bus shelter
        cam([bx - 10, -2, 2.5], [bx, 0, 0]),  # footbridge
        cam([-2, -3, 3], [-2, 8, 2]),  # balcony and its facade
        cam([-7, 0, 26], [-7, -15, 14]),  # a flat roof
        cam(car + [0, -6, 3], car),  # a car
        cam([-5, -3, 7], [-5, 5.5, 6]),  # a street light
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        layer = Snow(far_m=30.0).prepare(scene, cams, seed=0)
    return scene, layer, Tracer(scene, [layer]), car


def test_snow_on_the_open_road(street):
    _, _, tr, _ = street
    lab, h = first_labels(tr, grid_xy(3, 7, 0.5, 2.5, 5.0))  # between the centre line and the parked cars
    assert (lab == SNOW).all()
    assert np.all(np.abs(h.point[:, 2] - 0.15) < 0.05)  # at the depth asked


def test_no_snow_under_the_bus_shelter(street):
    _, _, tr, _ = street
    (sx0, sy0), (sx1, sy1), sz = SHELTER
    # inside the roof's footprint, more than the cone's soft edge and a ball's reach from its rim
    lab, h = first_labels(tr, grid_xy(sx0 + 0.7, sx1 - 0.7, sy0 + 0.5, sy1 - 0.5, sz - 0.3))
    assert (lab != SNOW).all() and h.hit.all()
    lab_roof, _ = first_labels(tr, grid_xy(sx0 + 0.5, sx1 - 0.5, sy0 + 0.3, sy1 - 0.3, sz + 2.0))
    assert (lab_roof == SNOW).all()  # ...and the shelter's roof holds the snow


def test_no_snow_under_the_footbridge(street):
    _, _, tr, _ = street
    lab, h = first_labels(tr, grid_xy(BRIDGE_X[0] + 1.1, BRIDGE_X[1] - 1.1, -4, 4, BRIDGE_Z - 0.5))
    assert (lab != SNOW).all() and h.hit.all()


def test_no_snow_under_the_balcony(street):
    _, _, tr, _ = street
    lab, h = first_labels(tr, grid_xy(-6, 2, 8.3, 8.9, BALCONY_Z - 0.3))
    assert (lab != SNOW).all() and h.hit.all()


def test_snow_on_a_flat_roof(street):
    _, _, tr, _ = street
    lab, _ = first_labels(tr, grid_xy(-11, -3, -18, -12, 40.0))
    assert (lab == SNOW).all()


def test_snow_on_a_car_top(street):
    _, _, tr, car = street
    lab, h = first_labels(tr, [car + [0, 0, 3.0]])
    assert lab[0] == SNOW and h.point[0, 2] > car[2]


def test_no_snow_on_vertical_walls(street):
    _, _, tr, _ = street
    # horizontal rays into the balcony building's facade, below and above the balcony
    o = np.array([[x, 0.0, z] for x in (-6.5, -4.0, -3.0, -1.0, 0.5) for z in (2.0, 3.0, 6.5, 8.0)])  # misses x=-5's pole
    lab, h = first_labels(tr, o, [0, 1, 0])
    assert h.hit.all() and (lab == LABELS["building"]).all()


def test_street_light_cap_gets_only_small_metaballs(street):
    _, layer, _, _ = street
    b = layer.cover.balls
    near = (np.linalg.norm(b.centres[:, :2] - [-5, 5.5], axis=1) < 0.15) & (b.centres[:, 2] > 5.0)
    assert near.any() and (b.nest[near] > 0).all()


def test_street_cover_describes_itself(street):
    _, layer, _, _ = street
    d = layer.describe()
    assert d["triangles"] > 0 and d["tau_snow"] > 0 and len(d["balls_per_nest"]) == 3


# --- small scenes --------------------------------------------------------------------------
def _ground(b, half=4.0):
    b.add_quad((-half, -half, 0), (2 * half, 0, 0), (0, 2 * half, 0), "road", (0.2, 0.2, 0.2), nu=4, nv=4)


def _sloped_roof_scene(deg):
    b = MeshBuilder()
    _ground(b, 6.0)
    t = np.radians(deg)
    # a 3 m x 4 m roof plane rising along +y at `deg`, its low edge at z = 2
    b.add_quad((-1.5, -2.0, 2.0), (3.0, 0, 0), (0, 4 * np.cos(t), 4 * np.sin(t)), "roof", (0.4, 0.1, 0.1), nu=3, nv=4)
    return scene_of(b.build())


@pytest.mark.parametrize("theta0, snowy", [(50.0, True), (20.0, False)])
def test_sloped_roof_gets_snow_below_theta0_and_none_above(theta0, snowy):
    scene = _sloped_roof_scene(35.0)
    layer = Snow(max_slope_deg=theta0, far_m=20).prepare(scene, [cam([0, -9, 6], [0, 0, 2])], seed=0)
    tr = Tracer(scene, [layer])
    t = np.radians(35)
    mid = [[x, -2 + 2 * np.cos(t), 2 + 2 * np.sin(t) + 3] for x in np.linspace(-0.8, 0.8, 5)]
    lab, _ = first_labels(tr, mid)
    assert ((lab == SNOW).all() if snowy else (lab == LABELS["roof"]).all())
    lab_g, _ = first_labels(tr, grid_xy(-3, 3, -5, -3, 3.0, 3))
    assert (lab_g == SNOW).all()  # the flat ground gets snow either way


def _plane_scene():
    return scene_of(data_gen.single_plane(3.0, albedo=(0.3, 0.3, 0.3)))


PLANE_CAM = [cam([0, -6, 3], [0, 0, 0], 320, 180)]


def test_depth_grows_with_the_depth_knob_and_matches_it():
    scene = _plane_scene()
    heights = []
    for d in (0.05, 0.1, 0.2, 0.3):
        tr = Tracer(scene, [Snow(depth_m=d, far_m=20).prepare(scene, PLANE_CAM, seed=0)])
        lab, h = first_labels(tr, grid_xy(-1, 1, -1, 1, 2.0, 5))
        assert (lab == SNOW).all()
        heights.append(np.median(h.point[:, 2]))
    assert np.all(np.diff(heights) > 0)
    np.testing.assert_allclose(heights, [0.05, 0.1, 0.2, 0.3], atol=0.02)


def test_zero_depth_renders_exactly_the_scene_without_snow():
    scene = scene_of(data_gen.box_under_roof())
    c = cam([0, -7, 4], [0, 0, 1])
    layer = Snow(depth_m=0.0).prepare(scene, [c], seed=0)
    assert layer.geometry() == [] and "no snow" in layer.describe()["snow"]
    a = render_frame(Tracer(scene, []), c)
    b = render_frame(Tracer(scene, [layer]), c)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.depth, b.depth)


def test_box_under_roof_stays_dry_and_its_roof_is_white():
    scene = scene_of(data_gen.box_under_roof())
    c = cam([0, -7, 4], [0, 0, 1], 160, 90)
    layer = Snow(far_m=20).prepare(scene, [c], seed=0)
    tr = Tracer(scene, [layer])
    lab, h = first_labels(tr, grid_xy(-1.2, 1.2, -1.2, 1.2, 2.4))
    assert (lab != SNOW).all() and h.hit.all()  # the box top and the ground under the roof
    lab_roof, _ = first_labels(tr, grid_xy(-1.5, 1.5, -1.5, 1.5, 5.0))
    assert (lab_roof == SNOW).all()
    f = render_frame(tr, c)
    assert ((f.labels == SNOW) == (f.masks["snow"] == 1.0)).all()  # label and mask agree
    assert (f.labels == SNOW).mean() > 0.2


def test_same_seed_same_cover_other_seed_other():
    scene = _plane_scene()
    a = Snow(far_m=20).prepare(scene, PLANE_CAM, seed=7).cover
    b = Snow(far_m=20).prepare(scene, PLANE_CAM, seed=7).cover
    c = Snow(far_m=20).prepare(scene, PLANE_CAM, seed=8).cover
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.vertex_radiance, b.vertex_radiance)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_no_upward_surface_gets_no_snow_and_says_so():
    b = MeshBuilder()
    b.add_box((-1, -1, 0), (1, 1, 3), "building", (0.5, 0.5, 0.5))
    m = b.build()
    keep = np.cross(*(m.vertices[m.faces][:, i] - m.vertices[m.faces][:, 0] for i in (1, 2)))[:, 2] <= 0
    scene = Scene("walls", m.vertices, m.faces[keep], m.face_labels[keep], MeshAppearance(m.face_albedo[keep]))
    c = cam([0, -6, 2], [0, 0, 1.5])
    with pytest.warns(UserWarning, match="no snow"):
        layer = Snow().prepare(scene, [c], seed=0)
    assert "no snow" in layer.describe()["snow"] and layer.geometry() == []
    f = render_frame(Tracer(scene, [layer]), c)
    assert np.isfinite(f.rgb).all() and not (f.labels == SNOW).any()


def test_empty_scene_gets_no_snow_no_crash():
    scene = load_scene("synthetic:empty")
    with pytest.warns(UserWarning, match="no snow"):
        layer = Snow().prepare(scene, [cam([0, -6, 2], [0, 0, 0])], seed=0)
    assert layer.geometry() == [] and "empty" in layer.describe()["snow"]
    # (rendering an empty scene fails inside MeshAppearance with or without snow: a spine issue)


def test_baked_shading_matches_direct_shading():
    # the fast path (per-vertex radiance, interpolated) against Eq. 19 / 22 at each hit
    scene = scene_of(data_gen.box_under_roof())
    c = cam([0, -7, 4], [0, 0, 1], 160, 90)
    layer = Snow(far_m=20, style_strength=0.0).prepare(scene, [c], seed=0)
    tr = Tracer(scene, [layer])
    o, d = c.rays()
    d = d.reshape(-1, 3)
    h = tr.intersect(o, d)
    snow = tr.labels_of(h) == SNOW
    baked = tr.shade_hits(np.broadcast_to(o, d.shape), d, h)[snow]
    ref, _, _, vs = shade_points(layer.cover.grid, scene.caster, h.point[snow], layer.config, scene)
    err = np.abs(baked - ref).max(1)
    lit = np.abs(vs - 1) < 1e-6
    # away from shadow edges (where V_s is interpolated between vertices) they agree closely;
    # measured 0.009 median, 0.042 95th percentile (of radiance ~0.6) on 25 cm cells
    assert np.median(err) < 0.015 and np.percentile(err[lit], 95) < 0.06


def test_restyle_face_table_matches_the_plain_path():
    scene = scene_of(data_gen.box_under_roof())
    layer = Snow(far_m=20).prepare(scene, [cam([0, -7, 4], [0, 0, 1])], seed=0)
    rs = layer.restyle
    np.testing.assert_allclose(rs.face_ratio, rs.ratio_of(scene.appearance.face_albedo), rtol=1e-6)
    assert not np.allclose(rs.face_ratio, 1.0)  # it does change colours...
    assert layer.cover.vertices.shape == Snow(far_m=20, style_strength=0.0).prepare(
        scene, [cam([0, -7, 4], [0, 0, 1])], seed=0).cover.vertices.shape  # ...never geometry


@pytest.fixture(scope="module")
def far_painted():
    """A dark plane whose snow beyond 12 m is painted: (scene, camera, its snow layer)."""
    scene = scene_of(data_gen.single_plane(30.0, albedo=(0.1, 0.1, 0.1)))
    c = cam([0, -28, 1.6], [0, 0, 0.5], 160, 90)
    return scene, c, Snow(far_m=12.0).prepare(scene, [c], seed=0)


def test_snow_beyond_far_m_is_painted(far_painted):
    scene, c, layer = far_painted
    f = render_frame(Tracer(scene, [layer]), c)
    ground = np.isfinite(f.depth)
    assert ((f.labels == SNOW) | ~ground).all()  # near: the cover; far: painted, labelled snow
    far = ground & (f.depth > 25) & (f.masks["snow"] > 0.99)
    assert far.sum() > 20
    lum = f.rgb @ np.array([0.2126, 0.7152, 0.0722])
    assert lum[far].mean() > 0.3  # white, not the dark ground


def test_painted_snow_on_a_hit_whose_own_normal_faces_sideways_is_shaded_by_the_face_it_lies_on(far_painted):
    # A splat pixel's hit carries the splat's depth normal, sideways at a leaf or a car's edge
    # while its proxy face holds snow: coverage came from the face's exposure, the shading from
    # the sideways normal: full cover of near-black paint (the specks on the street splats).
    from geoweather.rays import Hits

    scene, c, layer = far_painted
    tracer = Tracer(scene, [layer])
    o = np.c_[np.linspace(-3, 3, 8), np.full(8, 10.0), np.full(8, 1.0)].astype(np.float32)
    h = tracer.intersect(o, np.broadcast_to(DOWN, o.shape).copy())
    assert h.hit.all()
    cand = layer._paint_candidates(h, np.arange(len(h)))
    assert len(cand) == len(h)  # beyond the cover: painted
    # the splat's surface point lies a little above its proxy (`splat_surface_hits`' lift)
    point = h.point + np.float32([0, 0, 0.05])
    up = Hits(h.t, h.face, h.bary, h.normal, point)
    side = Hits(h.t, h.face, h.bary, np.broadcast_to(np.float32([1, 0, 0]), h.normal.shape).copy(), point)
    a_up, rad_up = layer.far_snow(tracer, up)
    a_side, rad_side = layer.far_snow(tracer, side)
    assert (a_up > 0.99).all() and np.array_equal(a_up, a_side)
    np.testing.assert_array_equal(rad_side, rad_up)
    assert (rad_up @ np.float32([0.2126, 0.7152, 0.0722]) > 0.3).all()  # white, not black


def test_wind_tilts_the_fall_direction():
    d = fall_direction(Snow(wind_mps=(1.0, 0.0)), np.array([0, 0, 1.0]))
    np.testing.assert_allclose(d, np.array([1, 0, -1]) / np.sqrt(2))
    d = fall_direction(Snow(fall_dir=(0, 0, -5.0)), np.array([0, 0, 1.0]))
    np.testing.assert_allclose(d, [0, 0, -1])


def test_export_mesh_roundtrip(tmp_path):
    scene = _plane_scene()
    path = tmp_path / "cover.ply"
    # the run's prepare writes what the config asks for (a weather writes no file itself)
    tracer, _ = prepare(scene, [Snow(far_m=20, export_mesh=str(path))], PLANE_CAM, seed=0)
    layer = tracer.layers[0]
    m = trimesh.load(path, process=False)
    assert len(m.faces) == len(layer.cover.faces)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cover.ply"]  # no partial file left
    [glb] = write_files(layer.mesh_files(tmp_path / "cover.glb"))
    assert glb.stat().st_size > 0 and len(trimesh.load(glb, force="mesh", process=False).faces) == len(layer.cover.faces)


def test_export_mesh_of_no_snow_is_no_file_and_no_error(tmp_path):
    scene = _plane_scene()
    path = tmp_path / "cover.ply"
    tracer, _ = prepare(scene, [Snow(depth_m=0.0, export_mesh=str(path))], PLANE_CAM, seed=0)
    assert tracer.layers[0].exports() == [] and not path.exists()


@pytest.mark.parametrize("kw, field", [
    ({"depth_m": -0.1}, "snow.depth_m"), ({"depth_m": 0.45, "metaball_size_m": 0.5}, "snow.depth_m"), ({"depth_m": 0.45}, "snow.depth_m"), ({"max_slope_deg": 95}, "snow.max_slope_deg"),
    ({"nests": 0}, "snow.nests"), ({"fall_dir": (0, 0, 1.0)}, "snow.fall_dir"), ({"style": "summer"}, "snow.style"),
    ({"visibility_rays": 0}, "snow.visibility_rays"), ({"export_mesh": "x.obj"}, "snow.export_mesh"),
    ({"color": (2, 0, 0)}, "snow.color"), ({"evidence_reach_t": 0.0}, "snow.evidence_reach_t"),
])
def test_bad_config_fails_naming_the_field(kw, field):
    """At construction, or at prepare on a scene of known scale (a depth over the default ball)."""
    with pytest.raises(ConfigError, match=field):
        Snow(**kw).scene_sizes(_plane_scene())


def test_style_image_sets_the_restyle_target(tmp_path):
    import cv2

    from geoweather.physics.color_transfer import LabStats
    from geoweather.weather.snow.snow import style_stats

    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4] = (200, 120, 40)  # BGR: a blue-ish half and a grey half
    img[:, 4:] = (128, 128, 128)
    path = tmp_path / "style.png"
    cv2.imwrite(str(path), img)
    from geoweather.io.images import read_rgb
    from geoweather.render.prepare import read_images

    cfg = Snow(style=str(path))  # accepted as a config value
    assert cfg.images_read() == (str(path),)  # decoded by render.prepare (io), not by the weather
    got = style_stats(cfg.style, read_images(cfg.images_read()))
    want = LabStats.of(read_rgb(path))
    np.testing.assert_allclose(got.mean, want.mean)
    np.testing.assert_allclose(got.std, want.std)


def test_style_image_not_decoded_fails_naming_the_field(tmp_path):
    """Snow prepared directly (not through render.prepare) with an image style and no decoded
    image: a ConfigError naming snow.style, not a file read inside the weather."""
    import cv2

    from geoweather.weather.snow.snow import style_stats

    path = tmp_path / "style.png"
    cv2.imwrite(str(path), np.full((4, 4, 3), 90, np.uint8))
    with pytest.raises(ConfigError, match="snow.style"):
        style_stats(str(path))
    with pytest.raises(ConfigError, match="snow.style"):
        style_stats(str(path), {"other.png": np.zeros((1, 1, 3), np.float32)})


def test_preset_style_or_no_restyle_reads_no_image(tmp_path):
    import cv2

    path = tmp_path / "style.png"
    cv2.imwrite(str(path), np.full((4, 4, 3), 90, np.uint8))
    assert Snow().images_read() == ()
    assert Snow(style=str(path), style_strength=0.0).images_read() == ()
    assert Snow(style=str(path), depth_m=0.0).images_read() == ()  # no snow is never restyled


def test_no_snow_with_an_unreadable_style_file_prepares(tmp_path, street):
    """depth_m = 0 never restyles, so it neither opens nor needs its style file."""
    from geoweather.render.prepare import prepare_layer

    path = tmp_path / "broken.png"
    path.write_bytes(b"not an image")
    layer = prepare_layer(Snow(style=str(path), depth_m=0.0), street, [])
    assert "no snow" in layer.note


def test_prepare_layer_hands_the_decoded_images_to_prepare(tmp_path):
    """render.prepare decodes what a config's images_read names and passes it as images=; a file
    it cannot read is a ConfigError naming that file."""
    import cv2

    from geoweather.io.images import read_rgb
    from geoweather.render.prepare import prepare_layer
    from geoweather.weather.base import WeatherConfig, WeatherLayer

    good = tmp_path / "a.png"
    cv2.imwrite(str(good), np.full((3, 5, 3), (10, 200, 90), np.uint8))
    seen = {}

    class Reads(WeatherConfig):
        name = "reads"

        def __init__(self, paths):
            self.paths = paths

        def images_read(self):
            return self.paths

        def prepare(self, scene, cameras, *, seed=0, images=None):
            seen.update(images)
            return WeatherLayer()

    prepare_layer(Reads((str(good),)), None, [])
    np.testing.assert_array_equal(seen[str(good)], read_rgb(good))
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(ConfigError, match="broken.png"):
        prepare_layer(Reads((str(bad),)), None, [])


@pytest.mark.parametrize("k,half_angle_deg", [(8, 15.0), (1, 15.0), (4, 0.0)], ids=["cone", "one_ray", "zero_angle"])
def test_visibility_ray_kernel_matches_cone_directions_and_spawn_ray(k, half_angle_deg):
    """The fused fall-visibility rays against their numpy definition (`cone_directions`, repeat,
    `spawn_ray`): points far from the origin (the offset scales with |p|), normals facing both
    ways, a ray exactly along the axis."""
    from geoweather.weather.snow._reference import cone_rays as cone_rays_numpy
    from geoweather.weather.snow.snow_cover import cone_rays

    rng = np.random.default_rng(4)
    p = rng.uniform(-300, 300, (200, 3)).astype(np.float32)
    n = rng.normal(size=(200, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    axis = np.array([0.1, -0.2, 1.0])
    phase = rng.uniform(0, 2 * np.pi, 200)
    (o1, d1), (o2, d2) = cone_rays(p, n, axis, np.radians(half_angle_deg), k, phase), \
        cone_rays_numpy(p, n, axis, np.radians(half_angle_deg), k, phase)
    np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-7)
    np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-7 * 300)
    assert cone_rays(p[:0], n[:0], axis, 0.2, k, phase[:0])[0].shape == (0, 3)


def test_restyle_of_a_radiance_appearance_is_bounded_where_its_albedo_channel_is_near_zero():
    # a field's "albedo" is its radiance at the mesh point: on a noisy mesh that point can be
    # empty space with a channel ~0, and (T(a) + eps) / (a + eps) then multiplied the pixel's
    # channel by tens (green and red speckles on the real fox); it restyles the pixel
    from types import SimpleNamespace

    from geoweather.weather.snow.snow import PRESETS, Restyle
    from geoweather.physics.color_transfer import LabStats

    src = LabStats.of(np.random.default_rng(0).uniform(0.05, 0.9, (500, 3)).astype(np.float32))
    field_like = SimpleNamespace(appearance=SimpleNamespace(albedo_is_radiance=True), n_faces=0)
    mesh_like = SimpleNamespace(appearance=SimpleNamespace(), n_faces=0)
    shaded = np.array([[0.4, 0.35, 0.3], [0.2, 0.25, 0.2]], np.float32)
    dark = np.array([[0.5, 1e-6, 0.4], [1e-6, 0.3, 1e-6]], np.float32)  # what albedo() returns
    tracer = SimpleNamespace(scene=SimpleNamespace(appearance=SimpleNamespace(albedo=lambda h: dark)))
    hits = SimpleNamespace(take=lambda sel: sel)
    sel = np.arange(2)
    r_field = Restyle(field_like, src, PRESETS["winter"], 0.5).ratio(tracer, hits, sel, shaded)
    r_mesh = Restyle(mesh_like, src, PRESETS["winter"], 0.5).ratio(tracer, hits, sel, shaded)
    assert r_mesh.max() > 10  # the albedo ratio of a near-black channel: what the field used to get
    assert 0.2 < r_field.min() and r_field.max() < 3.0
    np.testing.assert_allclose(shaded * r_field, Restyle(field_like, src, PRESETS["winter"], 0.5).albedo(shaded), atol=2e-3)


def _random_hits(n, n_faces, rng):
    from geoweather.rays import Hits

    face = rng.integers(-1, n_faces, n)  # -1: a miss, read as face 0 as the numpy definition does
    bary = rng.random((n, 2), np.float32) * 0.5
    return Hits(np.zeros(n, np.float32), face, bary, np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32))


@pytest.mark.parametrize("n", [0, 1, 1000])
def test_corner_interpolation_kernel_equals_its_numpy_definition(n):
    """The cover's shading (`_interpolate_corners`) is bit for bit `_reference.interpolate_corners`,
    on no hits, one hit and many, misses (face -1) included."""
    from geoweather.weather.snow._reference import interpolate_corners
    from geoweather.weather.snow.snow import _interpolate_corners

    rng = np.random.default_rng(3)
    corners = rng.random((40, 3, 3), np.float32) * 4
    hits = _random_hits(n, 40, rng)
    got = _interpolate_corners(corners, hits)
    assert got.dtype == np.float32 and got.shape == (n, 3)
    np.testing.assert_array_equal(got, interpolate_corners(corners, hits))


def test_corner_interpolation_of_float64_corners_is_refused_not_cast_before_the_arithmetic():
    """The kernel agrees with its definition bit for bit only at float32 (it would cast float64
    corners first, the definition last): another dtype is a clear error."""
    from geoweather.weather.snow.snow import _interpolate_corners

    rng = np.random.default_rng(5)
    with pytest.raises(TypeError, match="float32"):
        _interpolate_corners(rng.random((4, 3, 3)), _random_hits(3, 4, rng))


def test_restyle_row_scaling_equals_the_gathered_product():
    """`scale_rows_by_face` is rgb[sel] *= table[face[sel]] bit for bit; rows outside sel keep
    their values, an empty sel changes nothing."""
    from geoweather.weather.snow._reference import scale_rows_by_face as definition
    from geoweather.weather.snow._snow_kernels import scale_rows_by_face

    rng = np.random.default_rng(4)
    rgb = rng.random((500, 3), np.float32)
    table = rng.random((30, 3), np.float32) * 2
    face = rng.integers(0, 30, 500)
    for sel in (np.flatnonzero(rng.random(500) < 0.4), np.zeros(0, np.int64)):
        want = definition(rgb, sel, face, table)
        got = rgb.copy()
        scale_rows_by_face(got, sel, face, table)
        np.testing.assert_array_equal(got, want)


def test_snow_hanging_under_a_thin_plate_is_shaded_by_its_support_not_black():
    """A thin floating plate (a floater of an extracted mesh): the cover's balls close their
    iso-surface below it, where nothing hides it. "cover" shades that underside by its own
    normal, facing down: Eq. 22's wrap is 0 there and it reads black (the fox's dark specks);
    "support" shades it by the plate's normal (sky-lit at least; the sun's ray from under the
    plate meets the plate); "auto" on an authored mesh is "cover"
    (the built-in street unchanged)."""
    plate = np.array([[-1, -1, 1.0], [1, -1, 1.0], [1, 1, 1.0], [-1, 1, 1.0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    scene = Scene("plate", plate, faces, np.full(2, LABELS["building"], np.uint8), MeshAppearance(np.full((2, 3), 0.5, np.float32)))
    c = cam([0, -4, 2.5], [0, 0, 1])
    out = {}
    for how in ("cover", "support", "auto"):
        cover = Snow(depth_m=0.05, metaball_size_m=0.15, far_m=100, style_strength=0.0,
                     underside_shading=how).prepare(scene, [c], seed=0).cover
        out[how] = cover
    cv = out["cover"]
    lum = cv.vertex_radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    below = cv.vertices[:, 2] < 1.0 - 0.01
    top = cv.vertices[:, 2] > 1.0 + 0.01
    assert below.sum() > 20 and top.sum() > 20
    assert np.median(lum[below]) < 0.1 * np.median(lum[top])  # black from below
    sup = out["support"].vertex_radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    np.testing.assert_array_equal(out["support"].vertices, cv.vertices)  # the geometry is the same
    np.testing.assert_array_equal(out["support"].vertex_normals, cv.vertex_normals)
    # lit as the plate's snow, by the sky at least (the sun's ray from under the plate meets it: in its shadow)
    assert np.median(sup[below]) > 0.25 * np.median(sup[top]) and np.median(sup[below]) > 5 * np.median(lum[below])
    np.testing.assert_array_equal(out["auto"].vertex_radiance, cv.vertex_radiance)
    with pytest.raises(ConfigError, match="snow.underside_shading"):
        Snow(underside_shading="below")



def test_fall_evidence_on_a_mesh_scene_is_said_to_be_ignored_in_the_manifest():
    """Final read B4: the roof test needs a reconstructed field's training photos; on a mesh (or
    under fall_test 'mesh') it was ignored without a word."""
    scene = _plane_scene()
    for cfg, why in ((Snow(far_m=20, fall_evidence=True), "not a reconstructed field"),
                     (Snow(far_m=20, fall_evidence=True, fall_test="mesh"), "fall_test 'mesh'")):
        tracer, _ = prepare(scene, [cfg], PLANE_CAM, seed=0)
        d = tracer.layers[0].describe()
        assert d["fall_test"] == "mesh" and why in d["fall_evidence"] and "ignored" in d["fall_evidence"]
    tracer, _ = prepare(scene, [Snow(far_m=20)], PLANE_CAM, seed=0)
    assert "fall_evidence" not in tracer.layers[0].describe()  # off, where it would not apply: nothing said
