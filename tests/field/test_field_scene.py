"""A reconstruct run as a Scene: mesh for rays, the field's narrow band for colour, weather on top."""
from dataclasses import replace

import numpy as np
import pytest
import torch

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.conventions import LABELS
from geoweather.field.pipeline import render_band, render_rays
from geoweather.field.render import MarchConfig
from geoweather.scene.field_scene import BandConfig, FieldAppearance, load_field_scene


@pytest.fixture(scope="module")
def scene(box_run):
    return gw.load_scene(str(box_run[0]))


def test_load_scene_gives_the_extracted_mesh_and_field_appearance(scene, box_run):
    assert isinstance(scene.appearance, FieldAppearance)
    assert scene.n_faces > 100
    lo, hi = scene.bounds
    # The box (1 m cube on the ground) and the ground are there, within a couple of voxels.
    assert lo[2] < 0.05 and 0.9 < hi[2] < 1.1
    assert {"building", "road"} <= scene.labels_present()
    # The box's side at x = 0.5, seen along a view direction from 3 m out: 2.5 m (the field's
    # rendered depth there measured 2.58 after 250 steps; the mesh is fused from that depth).
    side = scene.caster.intersect(np.array([3.0, 0.0, 0.5], np.float32), np.array([[-1.0, 0.0, 0.0]], np.float32))
    assert side.hit[0] and abs(float(side.t[0]) - 2.5) < 0.15
    assert len(scene.default_cameras(3, width=16, height=12)) == 3


def _hits(scene, width=32, height=24):
    cam = scene.default_cameras(4, width=width, height=height)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    return cam, o, d, scene.caster.intersect(o, d)


@pytest.fixture(scope="module")
def field_frame_scene(box_run):
    """The run in the field's own coordinates: the band and the full volume render it is compared
    with then march the same rays (the scene frame moves the box by its estimated similarity)."""
    return load_field_scene(box_run[0], scene_frame=False)


def test_band_shading_converges_to_full_volume_rendering(field_frame_scene):
    scene = field_frame_scene
    cam, o, d, hits = _hits(scene)
    idx = np.flatnonzero(hits.hit)
    b = scene.appearance.bundle
    ot = torch.from_numpy(np.broadcast_to(o, d.shape)[idx].copy())
    dt = torch.from_numpy(d[idx].copy())
    th = torch.from_numpy(hits.t[idx].copy())
    # The reference: the whole ray in steps of 2 mm.
    fine = type(b)(b.field, b.background, b.occupancy, MarchConfig(step_min_m=0.002, cone_angle=1 / 2048, max_samples=8192))
    with torch.no_grad():
        full = render_rays(fine, ot, dt)
        err = {n: ((render_band(b, ot, dt, th, half_width_m=0.25, n_samples=n)[0] - full.rgb) ** 2).mean(-1) for n in (2, 4, 16, 64)}
    # Where the field is opaque and its depth agrees with the mesh hit, the band converges as its
    # samples grow: RMSE measured 0.015 at 2 samples, 0.0079 at 4, 0.00081 at 16, 0.00070 at 64.
    # The mesh is fused from the field's rendered depth, so that is 94% of the hits (19% when it
    # was marching cubes at an iso-level of this soft 250-step field).
    agree = (full.opacity > 0.99) & ((full.depth - th).abs() < 0.2)
    assert agree.float().mean() > 0.7
    rmse = {n: float(e[agree].mean().sqrt()) for n, e in err.items()}
    assert rmse[2] > rmse[4] > rmse[16] and rmse[16] < 0.3 * rmse[2]
    assert abs(rmse[64] - rmse[16]) < 0.002  # converged by 16 samples
    assert rmse[16] < 0.005


def test_a_hit_off_the_fields_surface_is_volume_rendered_whole(scene):
    """A mesh sheet 1 m in front of the box's side, where the field is empty: the band there is
    transparent, so the ray is rendered whole and gets the colour the field itself shows."""
    b = scene.appearance.bundle
    o, d = torch.tensor([[3.0, 0.0, 0.5]]), torch.tensor([[-1.0, 0.0, 0.0]])
    with torch.no_grad():
        full = render_rays(b, o, d)
        rgb, acc = render_band(b, o, d, torch.tensor([1.5]), half_width_m=0.25, n_samples=8, fallback_opacity=0.5)
    assert float(full.opacity[0]) > 0.9 and float(acc[0]) < 0.5
    torch.testing.assert_close(rgb, full.rgb)


def test_shade_returns_finite_colour_and_casts_nothing_for_misses(scene):
    cam, o, d, hits = _hits(scene)
    rgb = scene.appearance.shade(None, o, d, hits)
    assert rgb.shape == (len(d), 3) and np.isfinite(rgb).all()
    assert (rgb[~hits.hit] == 0).all() and hits.hit.any() and (~hits.hit).any()
    alb = scene.appearance.albedo(hits)
    assert np.isfinite(alb).all() and ((alb >= 0) & (alb <= 1)).all()


def test_fog_works_on_a_field_scene_unchanged(scene):
    cam = scene.default_cameras(3, width=32, height=24)[1]
    clear = gw.simulate(scene, weather=[], cameras=[cam], resolution=(32, 24), n_frames=1)[0]
    foggy = gw.simulate(scene, weather=[gw.Fog(visibility_m=3.0)], cameras=[cam], resolution=(32, 24), n_frames=1)[0]
    hit = ~np.isin(clear.labels, [LABELS["sky"], LABELS["background"]])  # the mesh's (the shell's are background)
    assert hit.any() and np.isfinite(foggy.rgb).all()
    # Fog pulls far pixels toward its colour: the frames differ where there is geometry.
    assert np.abs(foggy.rgb[hit] - clear.rgb[hit]).mean() > 0.01
    assert np.isfinite(clear.depth[hit]).all()


@pytest.mark.parametrize(
    "weather",
    [gw.Flood(level_m=0.3), gw.Snow(depth_m=0.05), gw.Rain(), gw.Snowfall()],
    ids=["flood", "snow", "rain", "snowfall"],
)
def test_every_weather_works_on_a_field_scene_unchanged(scene, weather):
    # The box run's mesh (labelled from the semantic head) and its field appearance are all a
    # weather sees: each one renders a finite frame that differs from the clear one.
    cam = scene.default_cameras(3, width=32, height=24)[1]
    clear = gw.simulate(scene, weather=[], cameras=[cam], resolution=(32, 24), n_frames=1)[0]
    frame = gw.simulate(scene, weather=[weather], cameras=[cam], resolution=(32, 24), n_frames=1)[0]
    assert np.isfinite(frame.rgb).all() and frame.rgb.min() >= 0
    assert np.abs(frame.rgb - clear.rgb).mean() > 1e-3


def test_the_band_spans_two_extraction_voxels_unless_given(scene, box_run):
    import json

    voxel = json.loads((box_run[0] / "extract.json").read_text())["voxel_m"]
    assert scene.appearance.band.half_width_m == pytest.approx(2 * voxel)
    given = load_field_scene(box_run[0], band=BandConfig(half_width_m=0.1))
    assert given.appearance.band.half_width_m == 0.1


def test_the_extraction_voxel_is_given_to_the_snow_in_scene_metres(scene, box_run):
    """`FieldAppearance.voxel_m`: extract.json's voxel (the field's units) times the frame's metres
    a unit; the snow's default fall clearance is `fall_clearance_voxels` of it, at most its depth."""
    import json
    from dataclasses import replace

    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import fall_clearance

    voxel = json.loads((box_run[0] / "extract.json").read_text())["voxel_m"]
    assert scene.appearance.voxel_m == pytest.approx(voxel * scene.frame.scale)
    cfg = Snow(depth_m=1e3, metaball_size_m=2e3)
    assert fall_clearance(scene, cfg) == pytest.approx(cfg.fall_clearance_voxels * scene.appearance.voxel_m)
    assert fall_clearance(scene, replace(cfg, depth_m=1e-4)) == 1e-4
    assert FieldAppearance(scene.appearance.bundle).voxel_m is None


def test_band_config_is_validated():
    with pytest.raises(ConfigError, match="band.n_samples"):
        BandConfig(n_samples=0)
    with pytest.raises(ConfigError, match="band.fallback_opacity"):
        BandConfig(fallback_opacity=1.5)


def test_run_without_mesh_is_a_one_line_error(box_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    (run / "mesh.ply").unlink()
    with pytest.raises(ConfigError, match="mesh.ply: no extracted mesh"):
        load_field_scene(run)


def test_a_run_trained_without_semantics_labels_every_face_alike(box_run, tmp_path):
    """An untrained semantic head's argmax is noise (the fox's wall was "water" and "snow" in
    patches, left unrestyled by the snow and counted as snow): a run whose dataset had no
    semantics labels every face UNLABELLED_FACE; a run with them keeps the mesh's labels."""
    import json
    import shutil

    from geoweather.field.train import RUN_MARKER, run_has_semantics
    from geoweather.scene.field_scene import UNLABELLED_FACE

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    info = json.loads((run / RUN_MARKER).read_text())
    assert run_has_semantics(info) and run_has_semantics({k: v for k, v in info.items() if k != "semantics"})
    info["semantics"] = False
    (run / RUN_MARKER).write_text(json.dumps(info))
    plain = load_field_scene(run)
    assert set(np.unique(plain.face_labels)) == {UNLABELLED_FACE}
    assert not run_has_semantics({"dataset": str(tmp_path / "nowhere")})


def test_field_transmittance_is_the_same_in_the_scene_frame_and_the_fields(scene, field_frame_scene):
    """`FieldAppearance.transmittance` takes scene-frame rays (and metres) into the field's frame:
    the same rays given in the field's own coordinates read the same; straight up from beside the
    box the field is clear, from inside it blocked (a hash field: the reference; the compiled
    pass is compared with it in test_transmittance.py)."""
    a, b = scene.appearance, field_frame_scene.appearance
    src = np.array([[1.5, 0.0, 0.05], [0.0, 0.0, 0.5], [-1.2, 0.8, 0.05]])  # ground beside, inside the box, ground
    up = np.array([0.0, 0.0, 1.0])
    fr = a.frame
    p_scene = fr.points_to_scene(src).astype(np.float32)
    d_scene = np.broadcast_to((fr.points_to_scene(src + up) - fr.points_to_scene(src))[:1], (3, 3)).astype(np.float32)
    d_scene = np.ascontiguousarray(d_scene / np.linalg.norm(d_scene, axis=1, keepdims=True))
    vox = a.field_voxel_m
    t_scene = a.transmittance(p_scene, d_scene, start_m=vox, step_m=0.5 * vox)
    t_field = b.transmittance(src.astype(np.float32), np.broadcast_to(up, (3, 3)).astype(np.float32),
                              start_m=vox / fr.scale, step_m=0.5 * vox / fr.scale)
    np.testing.assert_allclose(t_scene, t_field, atol=2e-3)
    assert t_scene[0] > 0.9 and t_scene[2] > 0.9 and t_scene[1] < 0.1
    assert len(a.transmittance(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), start_m=0.0, step_m=vox)) == 0


def test_snow_on_a_field_scene_asks_the_field_and_elsewhere_the_mesh(scene):
    """`Snow.fall_test` "auto": the field on a voxel-grid reconstruct run, the mesh on a hash
    field's with `fall_evidence` off (the box run: its transmittance is the torch reference,
    minutes for a cover; on, the roof test: `test_snow_on_a_hash_field_asks_the_density_its_photos_attest`) and on
    a mesh scene; "field" takes any field (and on a mesh scene is a one-line error); the field
    test lets snow through above the open ground and stops it under the box's top."""
    from geoweather.config import ConfigError
    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import field_fall

    assert not scene.appearance.fast_transmittance
    assert field_fall(scene, Snow(depth_m=0.05, metaball_size_m=0.2, fall_evidence=False)) is None
    assert field_fall(_floor_field_scene(), Snow(depth_m=0.05, metaball_size_m=0.2)) is not None
    cfg = Snow(depth_m=0.05, metaball_size_m=0.2, fall_test="field")
    ff = field_fall(scene, cfg)
    assert ff is not None and ff.start_m == pytest.approx(cfg.field_start_voxels * scene.appearance.field_voxel_m)
    assert field_fall(scene, Snow(fall_test="mesh")) is None
    street = gw.load_scene("synthetic:plane")
    assert field_fall(street, Snow()) is None
    with pytest.raises(ConfigError, match="snow.fall_test: 'field' needs"):
        field_fall(street, Snow(fall_test="field"))
    with pytest.raises(ConfigError, match="snow.fall_test"):
        Snow(fall_test="sky")
    fr = scene.frame
    p = fr.points_to_scene(np.array([[1.5, 0.0, 0.02], [0.0, 0.0, 0.5]])).astype(np.float32)
    d = np.broadcast_to(np.asarray(scene.up, np.float32), p.shape)
    np.testing.assert_array_equal(ff.blocked(p, np.ascontiguousarray(d)), [False, True])



def _floor_field_scene():
    """A voxel-grid field that is a solid floor below z = 0.3 (the depth-render tests' small
    grid), as a Scene whose mesh is that floor's surface on a jagged 20 x 10 lattice (vertices
    +-0.04 m in a checkerboard: facets tilted ~30 deg, as an extraction's are)."""
    from geoweather.scene.scene import Scene
    from tests.field.test_depth_render import _bundle

    bundle = _bundle(0)
    f = bundle.field
    u = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in f.shape], indexing="ij"), -1).reshape(-1, 3)
    z = f.aabb[0, 2].item() + u[:, 2] * (f.aabb[1, 2] - f.aabb[0, 2]).item()
    with torch.no_grad():
        f.density_grid[:, 0] = torch.from_numpy(np.where(z < 0.3, 12.0, -30.0).astype(np.float32))
    bundle.occupancy.mask.fill_(True)
    nx, ny = 21, 11
    x, y = np.meshgrid(np.linspace(-0.9, 0.9, nx), np.linspace(-0.4, 0.4, ny), indexing="ij")
    zz = 0.3 + 0.04 * (((np.arange(nx)[:, None] + np.arange(ny)[None, :]) % 2) * 2 - 1.0)
    v = np.stack([x, y, zz], -1).reshape(-1, 3).astype(np.float32)
    i = np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]
    faces = np.concatenate([np.stack([i, i + ny, i + ny + 1], -1).reshape(-1, 3), np.stack([i, i + ny + 1, i + 1], -1).reshape(-1, 3)])
    return Scene("floor", v, faces, np.full(len(faces), 3, np.uint8), FieldAppearance(bundle))


def test_snow_exposure_on_a_voxel_field_scene_reads_the_fields_blurred_normals():
    """`Snow.exposure_from` "auto" on a voxel-grid field: the field's density gradient at R_0 / 2
    says the jagged floor faces up everywhere, where its facets (no smoothing) tilt; "mesh"
    keeps the facets, and so do faces turned down (the field's normal out of their hemisphere);
    the field's fall test lets the flakes through above the floor and not
    from inside it."""
    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import exposure_normals, field_fall

    sc = _floor_field_scene()
    cfg = Snow(depth_m=0.05, metaball_size_m=0.2, exposure_smoothing=0)
    n = exposure_normals(sc, cfg)
    mesh = exposure_normals(sc, replace(cfg, exposure_from="mesh"))
    inner = (np.abs(sc.vertices[sc.faces].mean(1)[:, :2]) < [0.6, 0.2]).all(1)
    assert inner.sum() > 20
    assert (n[inner, 2] > 0.95).all() and (mesh[inner, 2] < 0.95).mean() > 0.9
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    flipped = type(sc)("floor", sc.vertices, sc.faces[:, ::-1].copy(), sc.face_labels, sc.appearance)
    np.testing.assert_array_equal(exposure_normals(flipped, cfg), -mesh)  # facing down: out of the field's hemisphere
    ff = field_fall(sc, cfg)
    p = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.1]], np.float32)
    np.testing.assert_array_equal(ff.blocked(p, np.array([[0, 0, 1.0], [0, 0, 1.0]], np.float32)), [False, True])
    g = np.random.default_rng(1)
    q = g.uniform([-0.9, -0.4, 0.0], [0.9, 0.4, 0.8], (200, 3)).astype(np.float32)
    d = g.normal(size=(200, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = sc.appearance
    fast = a.transmittance(q, d, start_m=0.01, step_m=0.02)
    np.testing.assert_allclose(fast, a.transmittance(q, d, start_m=0.01, step_m=0.02, fast=False), atol=1e-5)
    assert (fast < 0.01).any() and (fast > 0.99).any()


def _floor_under_a_sheet():
    """`_floor_field_scene` with a downward quad 8 cm above the floor (x +-0.3, y +-0.2, z 0.38):
    an extraction sheet the field does not have."""
    from geoweather.scene.scene import Scene

    sc = _floor_field_scene()
    q = np.array([[-0.3, -0.2, 0.38], [0.3, -0.2, 0.38], [0.3, 0.2, 0.38], [-0.3, 0.2, 0.38]], np.float32)
    k = len(sc.vertices)
    faces = np.concatenate([sc.faces, np.array([[k, k + 2, k + 1], [k, k + 3, k + 2]])])  # winding: facing down
    return Scene("floor+sheet", np.concatenate([sc.vertices, q]), faces, np.full(len(faces), 3, np.uint8), sc.appearance)


def test_snow_under_an_extraction_sheet_the_field_lacks_lands_by_the_field_test():
    """The layer wires the field's fall test into the cover it builds and the snow it paints:
    under a sheet that is in the mesh but not in the field, "mesh" builds no ball and paints
    nothing, "auto" (a voxel-grid field: the field's test) builds thousands and paints the floor
    (a test that fails if `build_cover` or `far_coverage` stopped asking the field)."""
    from geoweather.cameras import Camera
    from geoweather.weather.snow.snow import Snow

    sc = _floor_under_a_sheet()
    cams = [Camera.look_at([0.0, -1.6, 0.7], [0.0, 0.0, 0.3], width=32, height=24, fov_y_deg=70.0),
            Camera.look_at([0.05, -0.6, 2.0], [0.0, 0.0, 0.3], width=32, height=24, fov_y_deg=70.0)]
    g = np.random.default_rng(0)
    o = np.concatenate([g.uniform([-0.25, -0.15], [0.25, 0.15], (200, 2)), np.full((200, 1), 0.36)], 1).astype(np.float32)
    down = np.broadcast_to(np.float32([0, 0, -1]), o.shape).copy()
    hits = sc.caster.intersect(o, down)
    assert hits.hit.all() and (hits.point[:, 2] < 0.35).all()  # the floor under the sheet
    under = {}
    painted = {}
    for test in ("mesh", "auto"):
        cfg = Snow(depth_m=0.02, metaball_size_m=0.05, fall_test=test, exposure_from="mesh", far_m=100.0)
        lay = cfg.prepare(sc, cams, seed=0)
        assert lay.describe()["fall_test"] == ("mesh" if test == "mesh" else "field")
        c = lay.cover.balls.centres
        under[test] = int(((np.abs(c[:, 0]) < 0.25) & (np.abs(c[:, 1]) < 0.15) & (c[:, 2] < 0.37)).sum())
        painted[test] = float((lay.far_coverage(sc.caster, hits) > 0).mean())
    assert under["mesh"] == 0 and under["auto"] > 1000, under
    assert painted["mesh"] == 0.0 and painted["auto"] > 0.5, painted


def test_snow_fall_clearance_under_the_field_test_is_refused_or_reported_unused(capsys):
    """`Snow.fall_clearance_m` is the mesh test's: with fall_test "field" a one-line error naming
    it; under "auto" on a voxel-grid field it is said on stderr and described as not used
    (None), where it had been dropped silently and described as 0."""
    from geoweather.cameras import Camera
    from geoweather.weather.snow.snow import Snow

    with pytest.raises(ConfigError, match="snow.fall_clearance_m: the mesh test's"):
        Snow(fall_test="field", fall_clearance_m=0.05)
    cams = [Camera.look_at([0.0, -1.6, 0.7], [0.0, 0.0, 0.3], width=16, height=12, fov_y_deg=70.0)]
    sc = _floor_field_scene()
    lay = Snow(depth_m=0.02, metaball_size_m=0.1, fall_clearance_m=0.05, far_m=100.0).prepare(sc, cams, seed=0)
    assert lay.describe()["fall_test"] == "field" and lay.describe()["fall_clearance_m"] is None
    assert "fall_clearance_m 0.05 not used" in capsys.readouterr().err
    lay = Snow(depth_m=0.02, metaball_size_m=0.1, fall_clearance_m=0.05, fall_test="mesh", far_m=100.0).prepare(sc, cams, seed=0)
    assert lay.describe()["fall_clearance_m"] == pytest.approx(0.05)


def test_field_voxel_of_a_run_stopped_before_its_last_upsample_is_its_current_spacing():
    """`FieldAppearance.field_voxel_m` (the field test's start and step): a voxel grid stopped at
    an earlier stage is coarser than its final stage says; the start must clear its own support."""
    from geoweather.field.train import build_bundle, with_model
    from tests.field.test_depth_render import AABB, BOX_CONFIG, SMALL

    bundle = build_bundle(replace(with_model(BOX_CONFIG, "grid"), voxel=SMALL), AABB, 3)
    f = bundle.field
    stage0 = float(f.voxel_m)
    assert stage0 > 1.2 * f.final_voxel_m  # not yet upsampled
    assert FieldAppearance(bundle).field_voxel_m == pytest.approx(stage0)
    f.upsample_to(len(SMALL.stages) - 1)
    assert FieldAppearance(bundle).field_voxel_m == pytest.approx(f.final_voxel_m)


def test_field_normals_of_a_rotated_and_scaled_scene_frame_turn_and_blur_with_it():
    """`FieldAppearance.smoothed_normals` in a scene frame rotated 30 deg about x and scaled 2:
    the floor's normal is R (0, 0, 1); by a step in the floor (where the blurred normal depends
    on the blur) sigma_m in scene metres equals sigma_m / 2 in the identity frame, turned by R."""
    from geoweather.geometry.scene_frame import SceneFrame

    sc = _floor_field_scene()
    a = sc.appearance
    t = np.radians(30.0)
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    fr = SceneFrame(rotation=rot, scale=2.0, translation=np.array([0.3, -0.2, 1.0]))
    b = FieldAppearance(a.bundle, frame=fr)
    flat = np.array([[-0.6, 0.0, 0.32], [-0.5, 0.1, 0.28], [-0.7, -0.1, 0.35]])
    np.testing.assert_allclose(b.smoothed_normals(fr.points_to_scene(flat), 0.1), np.broadcast_to(rot @ [0.0, 0.0, 1.0], (3, 3)), atol=1e-3)
    f = a.bundle.field
    u = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in f.shape], indexing="ij"), -1).reshape(-1, 3)
    lo, hi = f.aabb[0].numpy(), f.aabb[1].numpy()
    x, z = lo[0] + u[:, 0] * (hi[0] - lo[0]), lo[2] + u[:, 2] * (hi[2] - lo[2])
    with torch.no_grad():  # a step: the floor at 0.3 for x < 0, 0.5 beyond
        f.density_grid[:, 0] = torch.from_numpy(np.where(z < np.where(x < 0, 0.3, 0.5), 12.0, -30.0).astype(np.float32))
    step = np.array([[-0.05, 0.0, 0.35], [0.0, 0.1, 0.4], [0.1, -0.1, 0.45]])
    n_id = a.smoothed_normals(step, 0.1)
    assert np.abs(n_id - a.smoothed_normals(step, 0.2)).max() > 0.05  # the blur matters here
    np.testing.assert_allclose(b.smoothed_normals(fr.points_to_scene(step), 0.2), n_id @ rot.T, atol=1e-4)


def test_snow_underside_shading_auto_is_support_on_a_field_scene_only_not_on_splats_or_meshes():
    """`Snow.underside_shading` "auto" resolves to "support" on a reconstruct run's scene and to
    the cover's own normals on an authored mesh and on a splat scene (whose fused proxy is an
    `extracted_surface` too, but where it was not measured); the explicit values win."""
    from geoweather.scene.scene import Scene
    from geoweather.scene.splat_scene import SplatAppearance
    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import underside_by_support

    field = _floor_field_scene()
    splat = Scene("splat", field.vertices, field.faces, field.face_labels,
                  SplatAppearance(None, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), surface_from="proxy"))
    assert splat.appearance.extracted_surface
    street = gw.load_scene("synthetic:plane")
    assert underside_by_support(field, Snow()) and not underside_by_support(splat, Snow()) and not underside_by_support(street, Snow())
    assert underside_by_support(street, Snow(underside_shading="support")) and not underside_by_support(field, Snow(underside_shading="cover"))


def _with_shell_sheet(box_run, tmp_path):
    """A copy of the box run whose mesh.ply also holds a shell's surface as --extract-outer
    writes it (faces outside the field's box, extract.json's outer_faces_clean): a wide sheet
    1 unit below the box, 3 box sizes across, which would be the lowest surface and the floor."""
    import json
    import shutil

    from geoweather.field.train import load_run
    from geoweather.io.ply import labelled_mesh_bytes, read_mesh

    run = tmp_path / "run"
    shutil.copytree(box_run[0], run)
    mesh = read_mesh(run / "mesh.ply")
    aabb = load_run(run)[0].aabb.cpu().numpy()
    lo, hi = aabb
    c, r = 0.5 * (lo + hi), 1.5 * float((hi - lo).max())
    z = lo[2] - 1.0
    sheet = np.array([[c[0] - r, c[1] - r, z], [c[0] + r, c[1] - r, z], [c[0] + r, c[1] + r, z], [c[0] - r, c[1] + r, z]], np.float32)
    n = len(mesh.vertices)
    v = np.concatenate([np.asarray(mesh.vertices, np.float32), sheet])
    f = np.concatenate([np.asarray(mesh.faces, np.int64), np.array([[n, n + 1, n + 2], [n, n + 2, n + 3]])])
    labels = np.concatenate([mesh.face_labels, np.full(2, LABELS["building"], np.uint8)])
    (run / "mesh.ply").write_bytes(labelled_mesh_bytes(v, f, labels))
    info = json.loads((run / "extract.json").read_text())
    (run / "extract.json").write_text(json.dumps({**info, "outer_faces_clean": 2}))
    return run, len(mesh.faces)


def test_two_loads_of_one_run_give_the_same_frame_bit_for_bit_here_and_in_another_process(box_run):
    """Final read A3 of session 17: two loads of one run gave frames 6e-5 units apart (Open3D's
    threaded RANSAC); a load in this process, another after it, and one in a fresh process with two
    threads give the same scene-from-source matrix, to the last bit."""
    import os
    import subprocess
    import sys

    a, b = load_field_scene(box_run[0]), load_field_scene(box_run[0])
    assert np.array_equal(a.frame.matrix, b.frame.matrix)
    code = ("from geoweather.scene.field_scene import load_field_scene; "
            f"print(repr(load_field_scene({str(box_run[0])!r}).frame.matrix.tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "OMP_NUM_THREADS": "2", "NUMBA_NUM_THREADS": "2"}).stdout.strip()
    assert out == repr(a.frame.matrix.tolist())


def test_the_scene_frame_is_the_same_with_and_without_the_shell_s_surface(box_run, tmp_path):
    """Review H1: the shell's coarse surface (reconstruct --extract-outer) took part in the
    ground, up and scale estimates and moved the fox's ground 0.2-0.5 units: the frame comes
    from the box's surface alone, whether the shell's faces are kept as geometry or not."""
    run, n_box = _with_shell_sheet(box_run, tmp_path)
    base = load_field_scene(box_run[0])
    for keep in (False, True):
        s = load_field_scene(run, shell_mesh=keep)
        # the same frame bit for bit (while the scene frame's RANSAC was Open3D's threaded
        # segment_plane, the same run loaded twice put its floor 9e-5 apart); counted, the shell's
        # sheet moved it 2e-4 and took the floor's confidence from 1.0 to 0.39 (below)
        assert np.array_equal(s.frame.matrix, base.frame.matrix)
        assert s.frame.ground.method == base.frame.ground.method
        assert s.frame.ground.confidence == base.frame.ground.confidence
        assert s.n_faces == n_box + (2 if keep else 0)
    # counted, the sheet takes part in the floor's fit (on the box, whose road holds the support
    # plane, it lowers the ground's confidence from 1.0 to 0.39)
    from geoweather.scene.field_scene import _dataset_cameras, _run_frame
    from geoweather.field.train import load_run
    from geoweather.io.ply import read_mesh

    m = read_mesh(run / "mesh.ply")
    info = load_run(run)[1]
    whole = _run_frame(run, np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64), m.face_labels,
                       _dataset_cameras(info), info, up="auto", metres_per_unit=None, backend="auto")
    assert whole.ground.confidence < base.frame.ground.confidence - 0.3


def test_the_shell_s_faces_are_out_of_the_weather_s_geometry_by_default(box_run, tmp_path):
    """Review M3: the shell's faces are not geometry unless asked (shell_mesh=True): snow does not
    land on them and no ray hits them; the shell is shown as the background instead."""
    run, n_box = _with_shell_sheet(box_run, tmp_path)
    s = load_field_scene(run)
    assert s.n_faces == n_box and s.appearance.background == "shell"
    assert load_field_scene(run, shell_mesh=True).n_faces == n_box + 2


def test_snow_on_a_hash_field_asks_the_density_its_photos_attest(box_run):
    """`Snow.fall_evidence` (opt-in) under `fall_test` "auto" on a hash field's run: the roof test,
    built from the run's training cameras, once per setting; the open ground beside the box and
    the box's own top fall open (the top's fall rays start past its own skin,
    `evidence_start_voxels`), a point inside the box is blocked; the manifest's stats add up; off
    (the default): the mesh test, said in the note."""
    import json

    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import EvidenceFall, evidence_note, field_fall

    sc = gw.load_scene(str(box_run[0]))
    app = sc.appearance
    info = json.loads((box_run[0] / "field.json").read_text())
    assert len(app.training_cameras) == len(info["train"]) > 0
    cfg = Snow(depth_m=0.05, metaball_size_m=0.2, evidence_cells=64, fall_evidence=True)
    ff = field_fall(sc, cfg)
    assert isinstance(ff, EvidenceFall) and evidence_note(sc, cfg) == ""
    assert field_fall(sc, cfg).shelter is ff.shelter  # built once
    st = ff.describe()
    assert st["dense_roof"] > 0 and st["dense_roof"] + st["dense_unreached"] + st["dense_seen_past"] == st["dense_cells"]
    assert st["cameras"] == len(info["train"]) and st["bake_s"] >= 0
    assert st["start_m"] == pytest.approx(cfg.evidence_start_voxels * app.field_voxel_m)
    fr = sc.frame
    p = fr.points_to_scene(np.array([[1.5, 0.0, 0.02], [0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [-1.3, 0.9, 0.02]])).astype(np.float32)
    d = np.ascontiguousarray(np.broadcast_to(np.asarray(sc.up, np.float32), p.shape))
    np.testing.assert_array_equal(ff.blocked(p, d), [False, False, True, False])
    asked = []

    class Recorder:  # the start the roof test hands the shelter: its own, never the surface itself
        stats = {}

        def transmittance(self, o, d, *, start_m, t_min):
            asked.append(start_m)
            return np.ones(len(o))

    EvidenceFall(Recorder(), ff.start_m, ff.t_min).blocked(p, d)
    assert asked == [ff.start_m] and ff.start_m > 0
    assert field_fall(sc, replace(cfg, fall_evidence=False)) is None and field_fall(sc, Snow()) is None
    assert "fall_evidence false" in evidence_note(sc, Snow())
    with pytest.raises(ConfigError, match="snow.evidence_cells"):
        Snow(evidence_cells=0)
    with pytest.raises(ConfigError, match="snow.fall_evidence"):
        Snow(fall_evidence="yes")


def test_the_roof_tests_fall_rays_ask_the_mesh_within_a_skin_of_the_surface(box_run):
    """The fox's wall: up-facing bumps of an extracted wall, whose fall rays the wall's own crumpled
    sheets stop within a few cm, fell open through the coarser roof grid (3.1 / 3.9 % of the wall
    with snow). `evidence_near_m` (None: `evidence_past_m`, the skin's depth) lets the mesh stop
    a fall ray from `fall_clearance_m` to that distance; beyond it only the attested density
    does. Here the roof grid is made to let everything through, so the mesh alone decides: its box
    face 5 cm along the ray blocks, 30 cm along it does not, and with evidence_near_m 0 nothing does."""
    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import EvidenceFall, field_fall

    sc = gw.load_scene(str(box_run[0]))
    cfg = Snow(depth_m=0.05, metaball_size_m=0.2, evidence_cells=64, fall_evidence=True, fall_clearance_m=0.01)
    ff = field_fall(sc, cfg)
    assert ff.near_m == cfg.evidence_past_m == 0.1 and ff.clearance_m == 0.01 and ff.caster is sc.caster
    assert ff.describe()["mesh_near_m"] == 0.1
    lo, hi = np.asarray(sc.bounds, np.float64)
    o = np.array([[hi[0] + 1.0, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])]], np.float32)
    d = np.array([[-1.0, 0.0, 0.0]], np.float32)
    h = sc.caster.intersect(o, d)
    assert h.face[0] >= 0
    face = h.point[0].astype(np.float64)
    p = (face[None] + np.array([[0.05], [0.3]]) * np.array([1.0, 0.0, 0.0])).astype(np.float32)
    dd = np.ascontiguousarray(np.broadcast_to(d, p.shape))

    class Open:  # a roof grid that lets every ray through: only the mesh can block
        stats = {}

        def transmittance(self, o, d, *, start_m, t_min):
            return np.ones(len(o))

    near = EvidenceFall(Open(), ff.start_m, ff.t_min, caster=ff.caster, clearance_m=ff.clearance_m, near_m=ff.near_m)
    np.testing.assert_array_equal(near.blocked(p, dd), [True, False])
    none = field_fall(sc, replace(cfg, evidence_near_m=0.0))
    assert none.caster is None and none.describe()["mesh_near_m"] == 0.0
    np.testing.assert_array_equal(EvidenceFall(Open(), ff.start_m, ff.t_min).blocked(p, dd), [False, False])
    far = field_fall(sc, replace(cfg, fall_clearance_m=0.15))  # the street's clearance: past the 0.10 m
    assert far.caster is not None and not far.asks_mesh
    assert far.describe()["mesh_near_m"] == 0.0 and "not asked" in far.describe()["mesh_near_note"]
    with pytest.raises(ConfigError, match="snow.evidence_near_m"):
        Snow(evidence_near_m=-0.1)
    # the crossing rule's knobs reach the shelter (final read B2: their defaults are ShelterConfig's)
    other = field_fall(sc, replace(cfg, evidence_cross_cos=0.0, evidence_normal_blur=0.5)).describe()
    assert other["cross_cos"] == 0.0 and other["normal_blur"] == 0.5
    for bad in ({"evidence_cross_cos": 1.5}, {"evidence_normal_blur": -1.0}):
        with pytest.raises(ConfigError, match=f"snow.{next(iter(bad))}"):
            Snow(**bad)


def test_snow_on_a_hash_field_without_training_cameras_asks_the_mesh(box_run):
    """A run that lists no training cameras has no sightline that attests any density: the roof
    test does not apply, the mesh's is used, and the manifest's note says why."""
    from geoweather.weather.snow.snow import Snow
    from geoweather.weather.snow.snow_cover import evidence_note, field_fall

    sc = gw.load_scene(str(box_run[0]))
    sc.appearance.training_cameras = []
    cfg = Snow(depth_m=0.05, metaball_size_m=0.2, evidence_cells=64, fall_evidence=True)
    assert sc.appearance.shelter(past_m=0.1) is None
    assert field_fall(sc, cfg) is None
    assert "no training cameras" in evidence_note(sc, cfg)


def test_a_train_index_that_is_no_camera_is_a_one_line_error():
    """field.json's `train` names the training cameras the roof test marches: an index past its
    cameras (or not an integer) is refused naming the field, not dropped."""
    from geoweather.scene.field_scene import training_cameras

    cams = ["a", "b", "c"]
    assert training_cameras({"train": [0, 2]}, cams) == ["a", "c"] and training_cameras({}, cams) == cams
    for bad in ([0, 3], [1, -1], [0.5], [True]):
        with pytest.raises(ConfigError, match="field.json: train"):
            training_cameras({"train": bad}, cams)


def test_a_run_without_sfm_support_gets_its_datasets_points_and_a_bad_one_is_a_one_line_error(tmp_path, capsys):
    """field.json's sfm_support (written by train: a capture without points records why) is the
    scene frame's SfM support; a run recorded before it gets its dataset's points3D at load, the
    same plane; a dataset that moved gives none and says so; a record that is none is a one-line
    error naming field.json's sfm_support."""
    from geoweather.cameras import Camera
    from geoweather.field.sparse import support_record
    from geoweather.scene.field_scene import run_seen_support
    from tests.field.test_sparse import _book_on_table_points, _colmap_of

    points, c2w = _book_on_table_points()
    cams = [Camera(40.0, 40.0, 32.0, 24.0, 64, 48, m) for m in c2w]
    stored = run_seen_support({"sfm_support": support_record(points, c2w)}, cams)
    again = run_seen_support({"dataset": str(_colmap_of(tmp_path, c2w, points))}, cams)
    assert stored.source == "field.json" and "read at load" in again.source
    np.testing.assert_allclose(again.plane.normal, stored.plane.normal, atol=1e-9)
    assert again.plane.offset == pytest.approx(stored.plane.offset, abs=1e-9) and again.inliers == stored.inliers
    assert run_seen_support({"dataset": str(tmp_path / "gone")}, cams) is None
    assert "is not there" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"^run/field.json: sfm_support: [^\n]*$"):
        run_seen_support({"sfm_support": {"found": 1}}, cams, where="run/field.json")


def test_train_records_why_a_capture_without_points_has_no_sfm_support(box_run):
    import json

    info = json.loads((box_run[0] / "field.json").read_text())
    assert info["sfm_support"] == {"found": False, "why": "the dataset has no triangulated points (a COLMAP model's points3D)"}
