"""Where snow lies on an extracted mesh: its facets turn at the voxel scale, so faces of a vertical
wall face up; the exposure reads normals smoothed over a neighbourhood there, and each face's own
on an authored mesh (the built-in street's behaviour pins)."""
from dataclasses import replace

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.conventions import LABELS
from geoweather.geometry.normals import smooth_face_normals
from geoweather.scene.appearance import MeshAppearance
from geoweather.scene.scene import Scene
from geoweather.weather.snow.snow import Snow
from geoweather.weather.snow.snow_cover import exposure_normals


def jagged_wall(extracted: bool) -> Scene:
    """A 2 x 2 m vertical wall (the x-z plane) on a 40 x 40 lattice, each vertex pushed out of it
    by +-0.04 m in a checkerboard: facets tilt by ~45 deg, up or down, as a TSDF wall's do."""
    n = 41
    x, z = np.meshgrid(np.linspace(-1, 1, n), np.linspace(0, 2, n), indexing="ij")
    y = 0.04 * (((np.arange(n)[:, None] + np.arange(n)[None, :]) % 2) * 2 - 1.0)
    v = np.stack([x, np.broadcast_to(y, x.shape), z], -1).reshape(-1, 3)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    f = np.concatenate([np.stack([i, i + 1, i + n + 1], -1).reshape(-1, 3), np.stack([i, i + n + 1, i + n], -1).reshape(-1, 3)])
    app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
    if extracted:
        app.extracted_surface = True
    return Scene("wall", v, f, np.full(len(f), 3, np.uint8), app)


def facing_up(normals: np.ndarray, max_slope_deg: float = 50.0) -> float:
    return float((normals @ np.array([0.0, 0.0, 1.0]) >= np.cos(np.radians(max_slope_deg))).mean())


def test_a_jagged_wall_of_an_extracted_mesh_does_not_face_up():
    wall = jagged_wall(extracted=True)
    own = facing_up(wall.caster.face_normals)
    assert own > 0.2  # the facets: many face up
    assert facing_up(exposure_normals(wall, Snow())) == 0.0  # smoothed (auto on an extracted mesh)
    assert facing_up(exposure_normals(wall, Snow(exposure_smoothing=0))) == own


def test_an_authored_mesh_keeps_each_faces_own_normal_by_default():
    wall = jagged_wall(extracted=False)
    assert exposure_normals(wall, Snow()) is wall.caster.face_normals
    assert facing_up(exposure_normals(wall, Snow(exposure_smoothing=8))) == 0.0


def test_smoothed_face_normals_of_a_flat_plane_are_its_normal_and_of_no_faces_empty():
    wall = jagged_wall(extracted=True)
    flat = wall.vertices.copy()
    flat[:, 1] = 0.0
    n = smooth_face_normals(flat, wall.faces, 4)
    np.testing.assert_allclose(np.abs(n[:, 1]), 1.0, atol=1e-6)
    assert smooth_face_normals(flat, np.zeros((0, 3), np.int64), 4).shape == (0, 3)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "8", 1000])
def test_a_bad_exposure_smoothing_is_refused(bad):
    with pytest.raises(ConfigError, match="snow.exposure_smoothing"):
        Snow(exposure_smoothing=bad)


def _floor_sheet_roof(extracted: bool, voxel_m: float | None = 0.004, roof_m: float = 1.0) -> Scene:
    """A 2 x 2 m floor at z = 0, a sliver sheet 5 mm above its left half (fur, a second sheet of a
    TSDF) and a roof `roof_m` above its right half; extracted: its appearance says so, with an
    extraction voxel of `voxel_m`."""
    def quad(x0, x1, z):
        return np.array([[x0, -1, z], [x1, -1, z], [x1, 1, z], [x0, 1, z]], float)

    v = np.concatenate([quad(-1, 1, 0.0), quad(-1, 0, 0.005), quad(0, 1, roof_m)])
    f = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k for k in range(3)]).astype(np.int64)
    app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
    if extracted:
        app.extracted_surface = True
        app.voxel_m = voxel_m
    return Scene("floor", v, f, np.full(len(f), 3, np.uint8), app)


def test_fall_clearance_ignores_a_sliver_above_the_surface_but_not_a_roof():
    """Points on the floor under the sliver see the sky with a clearance past it (not with the exact
    test, 0); under the roof 1 m up they do not, whatever the clearance below that."""
    from geoweather.weather.snow.snow_cover import fall_visibility

    scene = _floor_sheet_roof(extracted=True)
    pts = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]], np.float32)
    n = np.tile(np.array([0, 0, 1], np.float32), (2, 1))
    up = np.array([0.0, 0.0, 1.0])
    vis = {c: fall_visibility(scene.caster, pts, n, up, k=16, cone_rad=np.radians(5.0), rng=np.random.default_rng(0),
                              clearance_m=c) for c in (0.0, 0.02, 0.5)}
    assert vis[0.0].tolist() == [0.0, 0.0]
    assert vis[0.02].tolist() == [1.0, 0.0] and vis[0.5].tolist() == [1.0, 0.0]


def test_fall_clearance_defaults_to_voxels_of_the_extraction_capped_by_the_snow_depth_and_0_on_an_authored_mesh():
    from geoweather.weather.snow.snow_cover import fall_clearance

    cfg = Snow(metaball_size_m=0.04, depth_m=0.01)
    assert fall_clearance(_floor_sheet_roof(extracted=True), cfg) == pytest.approx(cfg.fall_clearance_voxels * 0.004)
    assert fall_clearance(_floor_sheet_roof(extracted=True, voxel_m=0.05), cfg) == 0.01  # at most the depth
    assert fall_clearance(_floor_sheet_roof(extracted=True, voxel_m=None), cfg) == 0.0  # no voxel known: exact
    assert fall_clearance(_floor_sheet_roof(extracted=True), replace(cfg, fall_clearance_voxels=0.0)) == 0.0
    assert fall_clearance(_floor_sheet_roof(extracted=False), cfg) == 0.0
    assert fall_clearance(_floor_sheet_roof(extracted=True), Snow(fall_clearance_m=0.0)) == 0.0
    assert fall_clearance(_floor_sheet_roof(extracted=False), Snow(fall_clearance_m=0.3)) == 0.3


@pytest.mark.parametrize("bad", [-0.1, float("inf"), float("nan")])
def test_a_bad_fall_clearance_is_refused(bad):
    with pytest.raises(ConfigError, match="snow.fall_clearance_m"):
        Snow(fall_clearance_m=bad)
    with pytest.raises(ConfigError, match="snow.fall_clearance_voxels"):
        Snow(fall_clearance_voxels=bad)


def test_a_ledge_10_cm_up_roofs_the_ground_of_a_mesh_extracted_at_2_cm_voxels():
    """15 cm of snow; with 2 cm voxels the default clearance is 3 cm: a ledge 10 cm up shelters the
    floor under it (the old default, the depth, let snow lie there), the 5 mm sliver does not. At
    the street's 0.22 m voxels the depth caps it (a 10 cm ledge is under one voxel there)."""
    from geoweather.weather.snow.snow_cover import fall_clearance, fall_visibility

    snow = Snow(depth_m=0.15, metaball_size_m=0.5)
    assert fall_clearance(_floor_sheet_roof(extracted=True, voxel_m=0.22, roof_m=0.10), snow) == 0.15
    scene = _floor_sheet_roof(extracted=True, voxel_m=0.02, roof_m=0.10)
    cl = fall_clearance(scene, snow)
    assert cl == pytest.approx(0.03)
    pts = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]], np.float32)
    n = np.tile(np.array([0, 0, 1], np.float32), (2, 1))
    vis = fall_visibility(scene.caster, pts, n, np.array([0.0, 0.0, 1.0]), k=16, cone_rad=np.radians(5.0),
                          rng=np.random.default_rng(0), clearance_m=cl)
    assert vis.tolist() == [1.0, 0.0]


def _bumpy_floor(shape=(20, 24, 28), seed=0):
    """A density on a vertex grid: a soft floor at z ~ 0.6 m with a 0.1 m sine bump, plus noise."""
    g = np.random.default_rng(seed)
    aabb = np.array([[0.0, 0.0, 0.0], [1.0, 1.2, 1.4]])
    x = np.stack(np.meshgrid(*[np.linspace(aabb[0][a], aabb[1][a], shape[a]) for a in range(3)], indexing="ij"), -1)
    sigma = 50.0 / (1 + np.exp((x[..., 2] - 0.6 - 0.1 * np.sin(6 * x[..., 0])) / 0.03)) + g.uniform(0, 5, shape)
    return sigma, aabb, g


def test_blurred_density_normals_match_their_definition_near_the_surface():
    """The grid convolution + central differences against the Gaussian sum at each point, within
    0.15 m of the floor, at a blur of 1.5 vertex spacings (the fox's: R_0 / 2 = 1.8 of its
    voxels): measured median 0.23, 99 % 2.2 deg; and they point up out of the floor."""
    from geoweather.scene.field_scene import blurred_density_normals, blurred_density_normals_reference

    sigma, aabb, g = _bumpy_floor()
    p = g.uniform([0.2, 0.2, 0.5], [0.8, 1.0, 0.7], (300, 3))
    a = blurred_density_normals(sigma, aabb, p, 0.075)
    b = blurred_density_normals_reference(sigma, aabb, p, 0.075)
    ang = np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))
    assert np.median(ang) < 1.0 and np.quantile(ang, 0.99) < 5.0
    assert np.median(a[:, 2]) > 0.8


def test_blurred_density_normals_of_a_flat_density_are_zero():
    """No surface within reach (a constant density): zero rows, which the exposure replaces by the mesh's."""
    from geoweather.scene.field_scene import blurred_density_normals

    out = blurred_density_normals(np.full((8, 8, 8), 3.0), np.array([[0.0] * 3, [1.0] * 3]), np.full((4, 3), 0.5), 0.1)
    np.testing.assert_array_equal(out, 0.0)


def test_exposure_from_the_field_is_refused_on_a_mesh_and_auto_keeps_the_mesh():
    wall = jagged_wall(extracted=True)
    np.testing.assert_array_equal(exposure_normals(wall, Snow()), exposure_normals(wall, Snow(exposure_from="mesh")))
    with pytest.raises(ConfigError, match="snow.exposure_from: 'field' needs"):
        exposure_normals(wall, Snow(exposure_from="field", metaball_size_m=0.5))
    with pytest.raises(ConfigError, match="snow.exposure_from"):
        Snow(exposure_from="up")
    with pytest.raises(ConfigError, match="snow.field_normal_radii"):
        Snow(field_normal_radii=0.0)


def test_surface_roughness_is_voxels_of_the_extraction_and_0_on_an_authored_mesh():
    from geoweather.weather.snow.snow_cover import surface_roughness

    cfg = Snow(metaball_size_m=0.04, depth_m=0.01)
    assert surface_roughness(_floor_sheet_roof(extracted=True), cfg) == pytest.approx(cfg.surface_roughness_voxels * 0.004)
    assert surface_roughness(_floor_sheet_roof(extracted=True), replace(cfg, surface_roughness_voxels=0.0)) == 0.0
    assert surface_roughness(_floor_sheet_roof(extracted=True, voxel_m=None), cfg) == 0.0  # no voxel known
    assert surface_roughness(_floor_sheet_roof(extracted=False), cfg) == 0.0


def test_depth_by_weight_auto_is_linear_on_an_extracted_mesh_only():
    from geoweather.weather.snow.snow_cover import linear_depth

    assert linear_depth(_floor_sheet_roof(extracted=True), Snow())
    assert not linear_depth(_floor_sheet_roof(extracted=False), Snow())
    assert linear_depth(_floor_sheet_roof(extracted=False), Snow(depth_by_weight="linear"))
    assert not linear_depth(_floor_sheet_roof(extracted=True), Snow(depth_by_weight="amplitude"))


def test_a_half_sheltered_floor_of_an_extracted_mesh_holds_half_the_snow_not_none(monkeypatch):
    """Half the flakes land (fall visibility 1/2 everywhere) on open flat ground: "amplitude"
    carries no snow (w = 0.5 under tau / peak = 0.69 at 0.3 radii deep), "linear" a cover half
    as deep."""
    import geoweather.weather.snow.snow_cover as sc

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), 0.5, np.float32))
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    app = MeshAppearance(np.full((2, 3), 0.5, np.float32))
    app.extracted_surface = True
    app.voxel_m = 0.01
    scene = Scene("floor", v, f, np.full(2, 3, np.uint8), app)
    normals = np.tile(np.array([0, 0, 1], np.float32), (2, 1))
    out = {}
    for mode in ("amplitude", "linear"):
        # knee 0.5: at the default 0.7 a lone layer of w = 0.5 holds none (under knee (1 - rho^2)^4 / a(knee) = 0.64)
        cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight=mode, depth_knee=0.5, style_strength=0.0)
        cover = sc.build_cover(scene, [], cfg, seed=0, face_normals=normals, clearance=0.0)
        z = cover.vertices[(np.abs(cover.vertices[:, :2]) < 0.5).all(1), 2]
        out[mode] = z[z > 0.001]  # the upper sheet (its lower one lies under the floor)
    assert len(out["amplitude"]) == 0
    assert len(out["linear"]) and np.median(out["linear"]) == pytest.approx(0.03, abs=0.006)


def test_the_amplitude_height_field_is_the_plain_one_at_amplitude_1_and_crosses_depth_where_the_field_is_tau():
    from geoweather.physics.metaballs import flat_layer_field, tau_for_depth
    from geoweather.weather.snow.snow_cover import amplitude_remap, height_field

    def amplitude_height_field(f, a, *, depth, **kw):  # what field_fn reads above the support
        d_a, d_tau = amplitude_remap(f, a, **kw)
        return d_a - d_tau + depth

    r, per = 0.2, (0.2 / 1.75) ** 2
    peak = float(flat_layer_field(0.0, radius=r, area_per_ball=per))
    tau = tau_for_depth(0.06, radius=r, area_per_ball=per)
    f = np.linspace(0.0, peak, 101)
    np.testing.assert_allclose(amplitude_height_field(f, np.ones_like(f), radius=r, peak=peak, tau=tau, depth=0.06),
                               height_field(f, radius=r, peak=peak), atol=1e-12)
    for a in (0.7, 0.75, 0.9):
        z = np.linspace(0.0, r, 2001)  # over a flat layer of amplitude a: linear in z, depth where sigma = tau
        h = amplitude_height_field(flat_layer_field(z, radius=r, area_per_ball=per, weight=a), np.full_like(z, a),
                                   radius=r, peak=peak, tau=tau, depth=0.06)
        zc = z[np.argmin(np.abs(flat_layer_field(z, radius=r, area_per_ball=per, weight=a) - tau))]
        live = flat_layer_field(z, radius=r, area_per_ball=per, weight=a) > 0
        np.testing.assert_allclose(np.diff(h[live]), z[1] - z[0], rtol=1e-6)  # slope 1: exact under linear interpolation
        assert np.interp(zc, z, h) == pytest.approx(0.06, abs=2 * (z[1] - z[0]))


@pytest.mark.parametrize("field, bad", [("surface_roughness_voxels", -1.0), ("surface_roughness_voxels", float("nan")),
                                        ("depth_by_weight", "steep"), ("depth_knee", 1.5), ("depth_knee", -0.1)])
def test_bad_roughness_and_depth_by_weight_are_refused(field, bad):
    with pytest.raises(ConfigError, match=f"snow.{field}"):
        Snow(**{field: bad})


def test_an_assumed_scale_s_depth_clears_the_extracted_surface_s_roughness():
    """Depth chosen for an assumed scale on an extracted mesh: at least min_depth_roughness x its
    roughness (the balls raised to hold it); given, known-scale or authored: as before."""
    import types

    def view(extracted, voxel):
        app = types.SimpleNamespace(extracted_surface=extracted, voxel_m=voxel)
        return types.SimpleNamespace(scale_is_assumed=True, view_distance_m=1.0, appearance=app)

    plain = Snow(min_depth_roughness=0.0).scene_sizes(view(True, 0.01))
    assert plain.depth_m == pytest.approx(0.3 * 0.0375) and plain.radius_m == pytest.approx(0.0375)
    raised = Snow().scene_sizes(view(True, 0.01))
    assert raised.depth_m == pytest.approx(0.04) and raised.radius_m == pytest.approx(0.04 / 0.3)  # the design's 0.3
    assert "min_depth_roughness" in raised.how
    assert Snow().scene_sizes(view(False, 0.01)).depth_m == pytest.approx(plain.depth_m)  # authored
    assert Snow().scene_sizes(view(True, 0.001)).depth_m == pytest.approx(plain.depth_m)  # rough under the depth
    assert Snow(depth_m=0.005).scene_sizes(view(True, 0.01)).depth_m == 0.005  # given
    with pytest.raises(ConfigError, match="snow.min_depth_roughness"):
        Snow(min_depth_roughness=-1.0)


def test_a_raised_depth_keeps_lone_balls_under_tau():
    """The depth raised for the roughness raises the balls with it (depth / radius stays 0.3): a
    lone ball of amplitude 1 (an edge layer, a fur tip) never clears tau and shows as a sphere
    (at 0.56 radii, as before, tau fell to 0.53)."""
    import types
    from geoweather.physics.metaballs import tau_for_depth

    app = types.SimpleNamespace(extracted_surface=True, voxel_m=0.005)
    view = types.SimpleNamespace(scale_is_assumed=True, view_distance_m=0.946, appearance=app)
    sz = Snow().scene_sizes(view)
    assert sz.depth_m == pytest.approx(0.02)
    tau = tau_for_depth(sz.depth_m, radius=sz.radius_m, area_per_ball=(sz.radius_m / 1.75) ** 2)
    assert tau > 1.0  # a lone ball's field peaks at its amplitude, 1


def test_a_given_metaball_size_keeps_the_design_depth_instead_of_refusing_it():
    """metaball_size_m given on an assumed-scale extracted mesh: the depth stays 0.3 of it (said in
    `how`), not a ConfigError about a depth the user did not give, nor a raise to 0.8 of it, where
    lone balls show as spheres (tau < 1)."""
    import types
    from geoweather.physics.metaballs import tau_for_depth

    app = types.SimpleNamespace(extracted_surface=True, voxel_m=0.01)
    view = types.SimpleNamespace(scale_is_assumed=True, view_distance_m=1.0, appearance=app)
    sz = Snow(metaball_size_m=0.02).scene_sizes(view)
    assert sz.radius_m == 0.02 and sz.depth_m == pytest.approx(0.006)
    assert "not raised" in sz.how
    assert tau_for_depth(sz.depth_m, radius=0.02, area_per_ball=(0.02 / 1.75) ** 2) > 1.0


def test_depth_by_weight_auto_keeps_splat_scenes_on_amplitude():
    """A splat scene's fused proxy is an `extracted_surface` but no field's extraction (no voxel_m):
    "auto" keeps its snow on "amplitude", as before."""
    import types
    from geoweather.scene.splat_scene import SplatAppearance
    from geoweather.weather.snow.snow_cover import linear_depth

    assert getattr(SplatAppearance, "extracted_surface", False)
    assert not linear_depth(types.SimpleNamespace(appearance=SplatAppearance), Snow())
    field_like = types.SimpleNamespace(appearance=types.SimpleNamespace(extracted_surface=True, voxel_m=0.005))
    assert linear_depth(field_like, Snow(depth_by_weight="auto")) == (Snow().depth_by_weight != "amplitude")


def _top_sheet(cov, z0: float) -> tuple[float, float]:
    """The cover's faces above the floor at z0 within the 1.2 m square: their plan area as a share of
    the square, and their median height above the floor."""
    t = cov.vertices.astype(np.float64)[cov.faces]
    cz, cxy = t[:, :, 2].mean(1), t[:, :, :2].mean(1)
    top = (cz > z0 + 1e-4) & (np.abs(cxy) < 0.6).all(1)
    e1, e2 = t[:, 1, :2] - t[:, 0, :2], t[:, 2, :2] - t[:, 0, :2]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return float(area[top].sum() / 1.44), float(np.median(cz[top]) - z0)


def _extracted_floor_with_a_sliver(z0: float):
    """A 2 x 2 m floor at z0 on an extracted surface (1 cm voxels) and a vertical sliver far off
    that sets the scene's bounds, so the marching cubes lattice does not start on the floor:
    -> (scene, face normals)."""
    v = np.array([[-1, -1, z0], [1, -1, z0], [1, 1, z0], [-1, 1, z0],
                  [1.5, 1.5, -0.137], [1.51, 1.5, -0.137], [1.5, 1.5, -0.13]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]], np.int64)
    app = MeshAppearance(np.full((3, 3), 0.5, np.float32))
    app.extracted_surface = True
    app.voxel_m = 0.01
    return Scene("floor", v, f, np.full(3, 3, np.uint8), app), np.array([[0, 0, 1], [0, 0, 1], [0, 1, 0]], np.float32)


@pytest.mark.parametrize("vis, knee", [(0.25, 0.0), (0.5, 0.5), (0.75, 0.5)])
def test_a_linear_cover_is_whole_at_every_lattice_phase(monkeypatch, vis, knee):
    """A floor with fall visibility vis under "linear": covered whole, w x depth deep, wherever the
    marching cubes lattice falls (a vertical sliver far off sets the bounds; the floor moves over
    one cell). Flipping the whole height under the support made a jump of 2 (1 - w) depth there:
    no cover at some phases, two sheets at others."""
    import geoweather.weather.snow.snow_cover as sc

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), vis, np.float32))
    for z0 in (0.0, 0.0125, 0.025, 0.0375):
        scene, nrm = _extracted_floor_with_a_sliver(z0)
        cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="linear", depth_knee=knee, style_strength=0.0)
        cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
        share, height = _top_sheet(cov, z0)
        assert share == pytest.approx(1.0, abs=0.03), z0
        assert height == pytest.approx(vis * 0.06, abs=0.003), z0


def test_a_linear_floor_that_holds_no_snow_gets_no_skin(monkeypatch):
    """Weights under the knee's threshold (w = 0.1, knee 0.5: a lone layer holds none): no cover at
    all, not a skin on the floor where the field's side changes sign."""
    import geoweather.weather.snow.snow_cover as sc

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), 0.1, np.float32))
    scene, nrm = _extracted_floor_with_a_sliver(0.01)
    cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="linear", depth_knee=0.5, style_strength=0.0)
    cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
    assert len(cov.balls) and len(cov.faces) == 0


def _sheets_field(layers, *, R=1.0):
    """Flat sheets of balls (the cover's column lattice, s = R / 1.75) at heights z with weights w
    [(z, w), ...], at amplitude 1, their weights as attribute: -> (grid, points on the z axis, z)."""
    from geoweather.physics.metaball_grid import MetaballGrid

    s = R / 1.75
    g = np.arange(-8, 9) * s
    X, Y = np.meshgrid(g, g, indexing="ij")
    c = np.concatenate([np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1) for z, _ in layers])
    w = np.concatenate([np.full(X.size, wt) for _, wt in layers])
    grid = MetaballGrid.build(c, np.full(len(c), R), np.ones(len(c)), np.tile([0, 0, 1.0], (len(c), 1)), w)
    z = np.linspace(-1.5, 1.0, 5001)
    return grid, np.stack([np.zeros_like(z), np.zeros_like(z), z], 1), z


def _column_top(layers, *, depth=0.3, fill=0.0):
    from geoweather.physics.metaballs import flat_layer_field
    from geoweather.weather.snow.snow_cover import column_height, column_inputs

    grid, p, z = _sheets_field(layers)
    peak = float(flat_layer_field(0.0, radius=1.0, area_per_ball=(1 / 1.75) ** 2))
    h = column_height(*column_inputs(grid, p), radius=1.0, peak=peak, depth=depth, fill=fill)
    inside = np.flatnonzero(h > 0)
    return (float(z[inside[-1]]) if len(inside) else None), h, z


@pytest.mark.parametrize("w", [0.05, 0.25, 0.5, 1.0])
@pytest.mark.parametrize("fill", [0.0, 0.02])
def test_a_column_cover_over_a_flat_layer_is_its_column_top_and_linear_through_the_support(w, fill):
    """Over one flat layer of weight w the "column" cover's signed distance is exactly
    top - z (top = w depth where that buries the fill, else 2 w depth - fill) from (about) 2 depth
    under its top up (slope -1: exact under the marching cubes' linear interpolation) for w < 1,
    so the top is continuous in w down to w = 0, with no step; at w = 1 the envelope (the full
    cover) meets it at the full depth, whatever the fill (review MEDIUM 2: it was depth - fill)."""
    top, h, z = _column_top([(0.0, w)], fill=fill)
    t = w * 0.3 if w * 0.3 >= fill else 2 * w * 0.3 - fill
    live = (z > t - 2 * 0.3 + 0.05) & (z < 0.5)  # (a lattice's sum is the closed form's integral to ~1e-3 R)
    if w < 1:  # at w = 1 the envelope (the plain cover, read from the lattice's sum) decides near the support
        np.testing.assert_allclose(h[live], t - z[live], atol=1e-9)
    assert (h[live] <= t - z[live] + 1e-9).all()
    assert top == pytest.approx(t, abs=3e-3 if w < 1 else 0.01)  # the plain cover: 0.292 R on this lattice


def test_a_column_top_is_continuous_in_the_weight_and_full_at_weight_one():
    from geoweather.weather.snow.snow_cover import column_top

    w = np.linspace(0.0, 1.0, 100001)
    t = column_top(w, depth=0.3, fill=0.02)
    assert t[0] == pytest.approx(-0.02) and t[-1] == pytest.approx(0.3)
    assert np.abs(np.diff(t)).max() <= 2 * 0.3 * 1e-5 + 1e-12 and (np.diff(t) > 0).all()


def test_two_stacked_weak_sheets_make_no_more_snow_than_their_weights_under_column():
    """Review HIGH 3's case: two sheets of w = 0.05, 0.3 R apart. "linear" without a knee made
    0.82 of the full depth (tests/physics/test_metaballs.py); "column" averages their weights:
    its top is under w x depth over the upper sheet. Two full sheets keep most of the depth
    (their mean surface is between them: 0.15 R lower)."""
    top, _, _ = _column_top([(0.0, 0.05), (-0.3, 0.05)])
    assert top is not None and top <= 0.05 * 0.3
    full, _, _ = _column_top([(0.0, 1.0), (-0.3, 1.0)])
    assert 0.5 * 0.3 <= full <= 0.3 + 1e-3


@pytest.mark.parametrize("w", [0.05, 0.2, 0.5, 1.0])
def test_a_lone_ball_holds_no_column_snow_at_any_weight(w):
    """A lone ball of amplitude 1 peaks at 1 < tau: the envelope term keeps it off (no sphere),
    and the flip under the support asks the density at the point's foot for a layer, so a weak
    one makes no lens under itself either (review HIGH 1: 7751 voxels of an 81^3 lattice at
    w = 0.2 from the plane down; MEDIUM 1: a detached one, 2377, under a D' + s gate)."""
    from geoweather.physics.metaball_grid import MetaballGrid
    from geoweather.physics.metaballs import flat_layer_field
    from geoweather.weather.snow.snow_cover import column_height, column_inputs

    grid = MetaballGrid.build(np.zeros((1, 3)), np.ones(1), np.ones(1), np.array([[0, 0, 1.0]]), np.full(1, w))
    g = np.linspace(-1, 1, 41)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    peak = float(flat_layer_field(0.0, radius=1.0, area_per_ball=(1 / 1.75) ** 2))
    assert not (column_height(*column_inputs(grid, p), radius=1.0, peak=peak, depth=0.3) > 0).any()


def test_a_column_cover_is_whole_over_a_curved_cap_at_every_lattice_phase(monkeypatch):
    """Review LOW 8: on a 0.3 m sphere (balls 0.2 m, depth 6 cm, w = 0.25) D' + s > 0 under the
    layer, so a tight flip gate (0.25 or 0.5 depths) thinned the solid and the cells stepped over
    it: 0.9-4.2 % of vertical rays over the cap missed the cover. Without a gate 0.0 / 0.0 / 0.2 /
    0.2 %, as now."""
    import trimesh

    import geoweather.weather.snow.snow_cover as sc
    from geoweather.rays.caster import RayCaster

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), 0.25, np.float32))
    g = np.linspace(-0.15, 0.15, 31)
    X, Y = np.meshgrid(g, g)
    o = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 2.0)], 1).astype(np.float32)
    d = np.tile(np.array([0, 0, -1], np.float32), (len(o), 1))
    sl = np.array([[1.5, 1.5, -0.337], [1.51, 1.5, -0.337], [1.5, 1.5, -0.33]])
    for z0 in (0.0, 0.0125, 0.025, 0.0375):
        ball = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
        ball.vertices[:, 2] += z0
        v = np.concatenate([ball.vertices, sl])
        f = np.concatenate([ball.faces, [[len(ball.vertices), len(ball.vertices) + 1, len(ball.vertices) + 2]]])
        app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
        app.extracted_surface = True
        app.voxel_m = 0.01
        scene = Scene("sphere", v, f, np.full(len(f), 3, np.uint8), app)
        nrm = np.concatenate([ball.face_normals, [[0, 1, 0]]]).astype(np.float32)
        cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="column", column_fill_roughness=0.0, style_strength=0.0)
        cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
        assert len(cov.faces) and RayCaster(cov.vertices, cov.faces).intersect(o, d).hit.mean() >= 0.995, z0


@pytest.mark.parametrize("vis", [0.25, 0.5, 1.0])
def test_a_column_cover_is_whole_at_every_lattice_phase(monkeypatch, vis):
    """As the "linear" test: a floor with fall visibility vis under "column", no fill: covered
    whole, vis x depth deep, wherever the marching cubes lattice falls."""
    import geoweather.weather.snow.snow_cover as sc

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), vis, np.float32))
    for z0 in (0.0, 0.0125, 0.025, 0.0375):
        scene, nrm = _extracted_floor_with_a_sliver(z0)
        cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="column", column_fill_roughness=0.0, style_strength=0.0)
        cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
        assert cov.depth_by_weight == cov.stats["depth_by_weight"] == "column" and cov.fill_m == 0.0
        share, height = _top_sheet(cov, z0)
        assert share == pytest.approx(1.0, abs=0.03), z0
        assert height == pytest.approx(vis * 0.06, abs=0.003), z0


def test_a_column_floor_whose_weight_does_not_fill_its_bumps_shows_no_snow_above_it(monkeypatch):
    """w x depth under the fill (2 x the roughness of 1 voxel, 2 cm; w = 0.1 of 6 cm: 2 w depth -
    fill = -0.8 cm, under the mean surface from w < fill / (2 depth) = 0.17): the top lies inside the
    floor, nothing above it (not a skin on its mean surface)."""
    import geoweather.weather.snow.snow_cover as sc

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), 0.1, np.float32))
    scene, nrm = _extracted_floor_with_a_sliver(0.01)
    cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="column", style_strength=0.0)
    cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
    assert len(cov.balls) and not (cov.vertices[:, 2] > 0.01 + 1e-4).any()


def _extracted_thin_plate(th: float):
    """A 0.8 m square plate th thick (top at z = 0) on an extracted surface (1 cm voxels), a sliver
    far off setting the bounds: -> (scene, face normals)."""
    import trimesh

    box = trimesh.creation.box(extents=(0.8, 0.8, th))
    box.vertices[:, 2] -= th / 2
    sl = np.array([[1.5, 1.5, -0.337], [1.51, 1.5, -0.337], [1.5, 1.5, -0.33]])
    v = np.concatenate([box.vertices, sl])
    f = np.concatenate([box.faces, [[len(box.vertices), len(box.vertices) + 1, len(box.vertices) + 2]]])
    app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
    app.extracted_surface = True
    app.voxel_m = 0.01
    nrm = np.concatenate([box.face_normals, [[0, 1, 0]]]).astype(np.float32)
    return Scene("plate", v, f, np.full(len(f), 3, np.uint8), app), nrm


def test_a_weak_column_cover_reaches_less_far_off_a_thin_edge(monkeypatch):
    """Review HIGH 1 / MEDIUM 1b's thin plate (1 cm, depth 6 cm, 10 cm cells): at w = 0.2 (a 4 mm
    coat) the envelope under the plane past the edge was the full cover's, whatever w: under the
    underside the cover reached 4.5 cm out of the edge (0d5869b), as far as a full coat's 5.3.
    Beside the support it now reaches down the coat's top only: 3.1 cm out, the rest is the
    lattice's rounding; a full coat still rounds over the edge by about its depth. (Its hang
    under the plate's own edge, the flip's end, is not bounded here: `COLUMN_FOOT_DENSITY`.)"""
    import geoweather.weather.snow.snow_cover as sc

    th = 0.01
    scene, nrm = _extracted_thin_plate(th)
    out = {}
    for w in (0.2, 1.0):
        monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, _w=w, **k: np.full(len(points), _w, np.float32))
        cfg = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="column", style_strength=0.0)
        cov = sc.build_cover(scene, [], cfg, seed=0, face_normals=nrm, clearance=0.0)
        assert cov.stats["cells_per_block"] == {8: 9}  # 10 cm cells
        v = cov.vertices.astype(np.float64)
        under = v[:, 2] < -th - 1e-4
        out[w] = float((np.abs(v[under, :2]).max(1) - 0.4).max())
    assert out[0.2] < 0.035 < 0.05 < out[1.0]


def test_a_huge_column_fill_paints_nothing_and_says_no_snow(monkeypatch):
    """A fill no weight can bury (1000 rms): no cover, nothing painted, and the layer says so
    (review LOW 6: it said nothing, as the painting's slopes alone were asked)."""
    import geoweather.weather.snow.snow_cover as sc
    from geoweather.cameras import Camera

    monkeypatch.setattr(sc, "fall_visibility", lambda caster, points, *a, **k: np.full(len(points), 1.0, np.float32))
    scene, _ = _extracted_floor_with_a_sliver(0.0)
    c = Camera.look_at([0, -3, 2], [0, 0, 0], width=48, height=27, fov_y_deg=60)
    with pytest.warns(UserWarning, match="no snow"):
        layer = Snow(metaball_size_m=0.2, depth_m=0.06, depth_by_weight="column", column_fill_roughness=1e3,
                     style_strength=0.0).prepare(scene, [c], seed=0)
    assert layer.w_cover == 1.0 and layer.geometry() == [] and "no snow" in layer.note


def test_depth_by_weight_resolves_per_scene_and_bad_fill_is_refused():
    from geoweather.weather.snow.snow_cover import depth_mode

    assert depth_mode(_floor_sheet_roof(extracted=True), Snow()) == "linear"
    assert depth_mode(_floor_sheet_roof(extracted=False), Snow(depth_by_weight="column")) == "column"
    assert depth_mode(_floor_sheet_roof(extracted=False), Snow()) == "amplitude"
    assert depth_mode(_floor_sheet_roof(extracted=True), Snow(depth_by_weight="linear")) == "linear"
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="snow.column_fill_roughness"):
            Snow(column_fill_roughness=bad)


# --- painting inside the cover's region (`Snow.paint_in_region`) -----------------------------
def _open_plane(extracted: bool) -> Scene:
    """A dark 6 x 6 m floor at z = 0, open to the sky; extracted: its appearance says so."""
    v = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    app = MeshAppearance(np.full((len(f), 3), 0.1, np.float32))
    if extracted:
        app.extracted_surface = True
    return Scene("floor", v, f, np.full(len(f), 3, np.uint8), app)


def _down_hits(scene, xy):
    o = np.c_[xy, np.full(len(xy), 1.0)].astype(np.float32)
    return scene.caster.intersect(o, np.broadcast_to(np.float32([0, 0, -1]), o.shape).copy())


def test_paint_in_region_on_paints_open_flat_hits_inside_the_region_and_off_does_not():
    """Hits inside the cover's region that the cover does not hide (the rays meet the scene first)
    are painted by the far rule under "on"; "off" paints only beyond the region, as before."""
    scene = _open_plane(extracted=False)
    c = Camera.look_at([0, -4, 1.6], [0, 0, 0], width=48, height=27, fov_y_deg=60)
    xy = np.c_[np.linspace(-1, 1, 9), np.zeros(9)]
    h = _down_hits(scene, xy)
    assert h.hit.all()
    kw = dict(depth_m=0.05, metaball_size_m=0.2, style_strength=0.0, far_m=100.0)
    off = Snow(**kw).prepare(scene, [c], seed=0)
    on = Snow(paint_in_region=True, **kw).prepare(scene, [c], seed=0)
    assert off.cover.region.contains(h.point).all()  # every hit lies in the region
    assert len(off._paint_candidates(h, np.arange(len(h)))) == 0
    cand = on._paint_candidates(h, np.arange(len(h)))
    assert cand.tolist() == list(range(len(h)))
    assert (on.far_coverage(scene.caster, h.take(cand)) > 0.99).all()  # open and flat: full paint


def test_paint_in_region_is_off_by_default_and_a_bad_value_is_refused():
    assert Snow().paint_in_region is False
    with pytest.raises(ConfigError, match="snow.paint_in_region"):
        Snow(paint_in_region="on")


def test_a_jagged_wall_of_an_extracted_mesh_gets_no_painted_snow_inside_the_region():
    """The painting inside the region asks the same exposure normals as the cover: a wall whose
    facets tilt up by ~45 deg (a TSDF wall's) is vertical to them, so none of it is painted."""
    from geoweather.render.compositor import render_frame
    from geoweather.render.tracer import Tracer

    wall = jagged_wall(extracted=True)
    c = Camera.look_at([0, -3, 1.0], [0, 0, 1.0], width=48, height=27, fov_y_deg=50)
    layer = Snow(paint_in_region=True, depth_m=0.05, metaball_size_m=0.2, far_m=100.0).prepare(wall, [c], seed=0)
    assert layer.cover.region.inside.any()
    f = render_frame(Tracer(wall, [layer]), c)
    on_wall = np.isfinite(f.depth)
    assert on_wall.mean() > 0.25
    assert f.masks["snow"][on_wall].max() < 0.5 and not (f.labels[on_wall] == LABELS["snow"]).any()


def test_paint_inside_the_region_takes_the_cover_s_cone_of_rays_not_one_ray_at_a_shelter_s_edge():
    """1 cm outside a roof 1 m up, the one ray straight up escapes but the 5 deg cone's rays that
    lean under the roof do not (V_g 4/8 or 5/8 at every cone rotation, under w_cover 0.686): no
    paint there, where the one-ray rule gave full paint (review snow-2); far from the roof, full
    paint. (At 2 cm a quarter of the rotations give 6/8 and paint: review snow-11.)"""
    scene = _floor_sheet_roof(extracted=False)
    c = Camera.look_at([-0.5, -3, 1.5], [-0.5, 0, 0], width=48, height=27, fov_y_deg=60)
    layer = Snow(paint_in_region=True, depth_m=0.05, metaball_size_m=0.2, style_strength=0.0, far_m=100.0).prepare(scene, [c], seed=0)
    h = _down_hits(scene, np.array([[-0.01, 0.0], [-0.6, 0.0]]))
    assert h.hit.all() and layer.cover.region.contains(h.point).all()
    one_ray = ~scene.caster.occluded(h.point + np.float32([0, 0, 1e-3]), np.broadcast_to(np.float32([0, 0, 1]), h.point.shape).copy())
    assert one_ray.all()  # the far rule's ray escapes at both
    a = layer.far_coverage(scene.caster, h)
    assert a[0] < 0.5 and a[1] > 0.99


def test_paint_inside_the_region_of_a_hit_does_not_depend_on_its_place_in_the_batch():
    """Hits near a roof's edge (on the sliver 5 mm above the floor's left half, two faces), where
    the cone's rays are partly blocked (V_g between 0 and 1), painted as one batch, in reverse and half by half: each hit's alpha is the same (its cone
    rotation is its cell's, not the batch index's: review snow-9, where a frame's mask pass and
    colour pass, or two frames, asked the same point in different batches and 13 of 834 street
    hits flipped across 0.5)."""
    scene = _floor_sheet_roof(extracted=False)
    c = Camera.look_at([-0.5, -3, 1.5], [-0.5, 0, 0], width=48, height=27, fov_y_deg=60)
    layer = Snow(paint_in_region=True, depth_m=0.05, metaball_size_m=0.2, style_strength=0.0, far_m=100.0).prepare(scene, [c], seed=0)
    rng = np.random.default_rng(5)
    xy = np.c_[rng.uniform(-0.12, -0.005, 200), rng.uniform(-0.9, 0.9, 200)]
    h = _down_hits(scene, xy)
    assert h.hit.all() and layer.cover.region.contains(h.point).all()
    a = layer.far_coverage(scene.caster, h)
    assert 0.05 < np.mean(a > 0.5) < 0.95  # the edge's partial shelter: some painted, some not
    rev = np.arange(len(h))[::-1]
    np.testing.assert_array_equal(layer.far_coverage(scene.caster, h.take(rev)), a[rev])
    half = np.arange(len(h) // 2, len(h))
    np.testing.assert_array_equal(layer.far_coverage(scene.caster, h.take(half)), a[half])


def test_paint_inside_the_region_is_dithered_along_a_shelter_s_edge_not_stepped_over_a_whole_face():
    """Points 4 cm outside a roof's edge 1 m up, spread 1.8 m along it on one large face: their V_g
    (5/8, 6/8 or 7/8 by the cone's rotation; only 7/8 clears this cover's w_cover, 0.77) changes cell by cell, so
    painted and bare points alternate along the edge, not one answer a face (review snow-14: a
    rotation per face stepped the painted edge along the whole face: no change here)."""
    scene = _floor_sheet_roof(extracted=False)
    c = Camera.look_at([-0.5, -3, 1.5], [-0.5, 0, 0], width=48, height=27, fov_y_deg=60)
    layer = Snow(paint_in_region=True, depth_m=0.05, metaball_size_m=0.2, style_strength=0.0, far_m=100.0).prepare(scene, [c], seed=0)
    h = _down_hits(scene, np.c_[np.full(200, -0.04), np.linspace(-0.9, 0.9, 200)])
    assert h.hit.all() and len(np.unique(h.face)) == 1  # one face of the sliver sheet
    a = layer.far_coverage(scene.caster, h)
    painted = a >= 0.5
    assert np.count_nonzero(painted[1:] != painted[:-1]) >= 3


def crumpled_wall(*, size: float = 0.3, step: float = 0.003, amp: float = 0.015, scale: float = 0.01, seed: int = 0,
                  shelf_m: float = 0.0) -> Scene:
    """A `size` m square vertical wall (the x-z plane, facing -y) on a lattice of `step`, crumpled
    by a smooth random height field of `scale` m bumps and `amp` m rms out of it (a
    reconstruction's fuzz: ~1 in 5 facets faces up); with `shelf_m`, a ledge that deep out of the
    wall along its middle height (a real shelf: flat top 2 cm thick)."""
    n = int(round(size / step)) + 1
    x, z = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n), indexing="ij")
    rng = np.random.default_rng(seed)
    y = np.zeros_like(x)
    for _ in range(int((size / scale) ** 2)):
        cx, cz, a = rng.random() * size, rng.random() * size, rng.normal()
        y += a * np.exp(-((x - cx) ** 2 + (z - cz) ** 2) / (2 * (0.5 * scale) ** 2))
    y = amp * y / y.std()
    if shelf_m:
        y = np.where((z >= 0.5 * size - 0.02) & (z <= 0.5 * size), shelf_m, y)  # the ledge amid the crumple
    v = np.stack([x, -y, z], -1).reshape(-1, 3)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    f = np.concatenate([np.stack([i, i + n + 1, i + 1], -1).reshape(-1, 3), np.stack([i, i + n, i + n + 1], -1).reshape(-1, 3)])
    app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
    app.extracted_surface = True
    return Scene("wall", v, f, np.full(len(f), 3, np.uint8), app)


def _inner(scene: Scene, margin: float = 0.06) -> np.ndarray:
    c = scene.vertices[scene.faces].mean(axis=1)
    hi = scene.vertices.max(axis=0)
    return (c[:, 0] > margin) & (c[:, 0] < hi[0] - margin) & (c[:, 2] > margin) & (c[:, 2] < hi[2] - margin)


SNOW_5CM = dict(metaball_size_m=0.05, depth_m=0.01)


def test_a_crumpled_layer_on_a_wall_reads_as_the_wall_at_the_snows_scale():
    """A height-field crumple of a wall (bumps smaller than the balls, no air behind them), whose
    ring-smoothed bump tops face up: summed over space at half a ball's radius it reads as the
    vertical wall, no face lets snow lie. (The fox's own case is the flap below.)"""
    wall = crumpled_wall()
    inner = _inner(wall)
    assert facing_up(wall.caster.face_normals[inner]) > 0.15  # the facets
    assert facing_up(exposure_normals(wall, Snow(**SNOW_5CM))[inner]) > 0.03  # today's 8 rings: bump tops still up
    n = exposure_normals(wall, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))
    assert facing_up(n[inner]) == 0.0
    assert float(np.percentile(np.abs(n[inner, 2]), 99)) < 0.4


def test_a_shelf_as_deep_as_the_snows_balls_still_faces_up():
    """What the Gaussian over space must keep: a ledge 10 cm deep and 2 cm thick amid the crumple
    (two of its balls' radii) still faces up on its top's middle at sigma 0.5 radii. Shallower or
    thinner ledges do not (the strict xfail below and `Snow.exposure_sigma_radii`)."""
    wall = crumpled_wall(shelf_m=0.10)
    n = exposure_normals(wall, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))
    c = wall.vertices[wall.faces].mean(axis=1)
    own_up = wall.caster.face_normals[:, 2] > 0.99
    top = own_up & _inner(wall) & (c[:, 1] < -0.03) & (c[:, 1] > -0.07)  # the top's middle, 3-7 cm out
    assert top.sum() > 50
    assert facing_up(n[top]) == 1.0


def test_metric_face_normals_converge_to_their_reference_with_finer_cells():
    from geoweather.geometry.normals import metric_face_normals, metric_face_normals_reference

    wall = crumpled_wall(size=0.2, step=0.004)
    which = np.random.default_rng(1).choice(len(wall.faces), 400, replace=False)
    ref = metric_face_normals_reference(wall.vertices, wall.faces, 0.025, which=which)
    err = {}
    for cps in (1.0, 2.0):
        n = metric_face_normals(wall.vertices, wall.faces, 0.025, cell_per_sigma=cps)[which]
        err[cps] = float(np.percentile(np.degrees(np.arccos(np.clip(np.sum(n * ref, axis=1), -1, 1))), 90))
    assert err[1.0] < 10.0 and err[2.0] < 0.6 * err[1.0]  # the fox's faces: p90 7.2 -> 2.9 deg (mconv.py)
    flat = wall.vertices.copy()
    flat[:, 1] = 0.0
    n = metric_face_normals(flat, wall.faces, 0.025)
    np.testing.assert_allclose(n[:, 1], -1.0, atol=1e-6)
    assert metric_face_normals(flat, np.zeros((0, 3), np.int64), 0.025).shape == (0, 3)


def test_metric_face_normals_of_a_thin_sheets_two_sides_cancel_to_the_rings():
    """Two coincident sheets of opposite winding (a thin piece's two sides within reach) sum to
    nothing: exposure_normals keeps the rings' there, never a zero normal."""
    wall = jagged_wall(extracted=True)
    v = np.concatenate([wall.vertices, wall.vertices])
    f = np.concatenate([wall.faces, wall.faces[:, ::-1] + len(wall.vertices)])
    app = MeshAppearance(np.full((len(f), 3), 0.5, np.float32))
    app.extracted_surface = True
    two = Scene("two", v, f, np.full(len(f), 3, np.uint8), app)
    n = exposure_normals(two, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("bad", [0.0, -0.5, float("nan")])
def test_a_bad_exposure_sigma_radii_is_refused(bad):
    with pytest.raises(ConfigError, match="snow.exposure_sigma_radii"):
        Snow(exposure_sigma_radii=bad)


def test_exposure_sigma_radii_and_exposure_smoothing_are_not_both_given():
    with pytest.raises(ConfigError, match="not both"):
        Snow(exposure_sigma_radii=0.5, exposure_smoothing=8)


def test_the_manifest_says_which_normals_snow_lay_by():
    from geoweather.weather.snow.snow_cover import exposure_record

    wall = crumpled_wall(size=0.1)
    assert exposure_record(wall, Snow(**SNOW_5CM))["mesh_normals"] == "rings"
    rec = exposure_record(wall, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))
    assert rec["mesh_normals"] == "space" and rec["sigma_m"] == pytest.approx(0.025)
    authored = jagged_wall(extracted=False)
    assert exposure_record(authored, Snow(**SNOW_5CM)) == {"mesh_normals": "own", "rings": 0, "exposure_from": "auto",
                                                           "field_normals": False}


def test_exposure_sigma_radii_without_a_metaball_size_is_a_one_line_error():
    with pytest.raises(ConfigError, match="snow.exposure_sigma_radii: needs the metaball size"):
        exposure_normals(crumpled_wall(size=0.1), Snow(exposure_sigma_radii=0.5))


@pytest.mark.parametrize("bad", [0.0, 0.25, 8.0])
def test_exposure_cells_per_sigma_is_checked_without_the_sigma_too(bad):
    with pytest.raises(ConfigError, match="snow.exposure_cells_per_sigma"):
        Snow(exposure_cells_per_sigma=bad)


def _boxes(*boxes) -> Scene:
    """Closed boxes ((extents, centre, subdivisions), ...) as one extracted scene (the review's
    fixtures, /work/s18/reviews/snow/flap.py, ledge.py)."""
    import trimesh

    parts = []
    for ext, centre, k in boxes:
        m = trimesh.creation.box(ext)
        for _ in range(k):
            m = m.subdivide()
        m.apply_translation(centre)
        parts.append(m)
    m = trimesh.util.concatenate(parts)
    app = MeshAppearance(np.full((len(m.faces), 3), 0.5, np.float32))
    app.extracted_surface = True
    return Scene("boxes", np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64), np.full(len(m.faces), 3, np.uint8), app)


WALL_SLAB = ((0.4, 0.05, 0.4), (0.0, 0.025, 0.0), 6)  # a closed wall slab, its face at y = 0 facing -y


def _top_middle(scene: Scene, x: float, y0: float, y1: float, z: float) -> np.ndarray:
    c = scene.vertices[scene.faces].mean(axis=1)
    return (scene.caster.face_normals[:, 2] > 0.99) & (np.abs(c[:, 0]) < x) & (c[:, 1] > y0) & (c[:, 1] < y1) & (np.abs(c[:, 2] - z) < 1e-3)


def test_a_flap_standing_off_a_wall_with_air_behind_it_does_not_face_up():
    """The fox's wall case as the review measured it (/work/s18/reviews/snow/sheet.py): the balls
    that snowed its wall sat on thin flaps 2-6 cm in front of the wall with air behind them. A flap
    6 cm wide, 1 cm thick and 4 cm tall, 4 cm in front of a wall: the rings keep its top facing up,
    the Gaussian over space at one ball's radius sums the wall behind and the flap's back face with
    it and does not (at half a radius it is borderline: 0.62 of its top up by the reference sum,
    0.29 by the fast path at 5 cm balls, 0.06 at the fox's 5.46 cm)."""
    scene = _boxes(WALL_SLAB, ((0.06, 0.01, 0.04), (0.0, -0.045, 0.0), 5))
    top = _top_middle(scene, 0.025, -0.05, -0.04, 0.02)
    assert top.sum() >= 4
    assert facing_up(exposure_normals(scene, Snow(**SNOW_5CM))[top]) >= 0.9
    assert facing_up(exposure_normals(scene, Snow(exposure_sigma_radii=1.0, **SNOW_5CM))[top]) <= 0.05


def test_a_thick_ledge_two_balls_deep_keeps_its_top_facing_up_at_half_a_radius():
    scene = _boxes(WALL_SLAB, ((0.2, 0.10, 0.06), (0.0, -0.05, 0.0), 5))
    top = _top_middle(scene, 0.08, -0.09, -0.01, 0.03)
    assert facing_up(exposure_normals(scene, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))[top]) >= 0.95


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="the Gaussian over space's cost: a ledge about one ball deep (5 cm, balls 5 cm) sums "
                                       "with the wall above it and its own underside and loses its top's up (review snow-6: "
                                       "0.00 of its top at sigma 1.0, at 0.5 too when 2 cm thick); the rings keep it")
@pytest.mark.parametrize("sigma_radii, thick", [(1.0, 0.06), (0.5, 0.02)])
def test_a_ledge_one_ball_deep_keeps_its_top_facing_up(sigma_radii, thick):
    scene = _boxes(WALL_SLAB, ((0.2, 0.05, thick), (0.0, -0.025, 0.0), 5))
    top = _top_middle(scene, 0.08, -0.04, -0.01, thick / 2)
    assert top.sum() >= 4
    assert facing_up(exposure_normals(scene, Snow(exposure_sigma_radii=sigma_radii, **SNOW_5CM))[top]) >= 0.9


def test_exposure_cells_per_sigma_reaches_the_fast_path_and_is_checked():
    wall = crumpled_wall(size=0.15, step=0.004)
    a = exposure_normals(wall, Snow(exposure_sigma_radii=0.5, **SNOW_5CM))
    b = exposure_normals(wall, Snow(exposure_sigma_radii=0.5, exposure_cells_per_sigma=2.0, **SNOW_5CM))
    assert not np.allclose(a, b)
    from geoweather.weather.snow.snow_cover import exposure_record

    assert exposure_record(wall, Snow(exposure_sigma_radii=0.5, exposure_cells_per_sigma=2.0, **SNOW_5CM))["cell_per_sigma"] == 2.0
    with pytest.raises(ConfigError, match="snow.exposure_cells_per_sigma"):
        Snow(exposure_sigma_radii=0.5, exposure_cells_per_sigma=0.0)


FIN_1CM = ((0.01, 0.06, 0.08), (0.0, 0.0, 0.04), 5)  # an ear-like fin, 1 cm thick


def test_the_rings_keep_a_thin_upright_fins_vertical_sides_vertical():
    scene = _boxes(FIN_1CM)
    side = np.abs(scene.caster.face_normals[:, 0]) > 0.99
    assert side.sum() > 0 and facing_up(exposure_normals(scene, Snow(**SNOW_5CM))[side]) == 0.0


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="the Gaussian over space's cost: near a thin upright piece's top its two sides cancel and "
                                       "the rim's up wins, so part of its vertical sides faces up (review snow-3: 12-25 % at 0.5 "
                                       "radii, 19-20 % at 1.0); the rings keep them vertical")
@pytest.mark.parametrize("sigma_radii", [0.5, 1.0])
def test_a_thin_upright_fins_vertical_sides_stay_vertical(sigma_radii):
    scene = _boxes(FIN_1CM)
    side = np.abs(scene.caster.face_normals[:, 0]) > 0.99
    assert facing_up(exposure_normals(scene, Snow(exposure_sigma_radii=sigma_radii, **SNOW_5CM))[side]) <= 0.02
