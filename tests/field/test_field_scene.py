"""A reconstruct run as a Scene: mesh for rays, the field's narrow band for colour, weather on top."""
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
    hit = clear.labels != LABELS["sky"]  # the mesh's; a miss has the shell's depth where it is opaque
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


def test_the_scene_frame_is_the_same_with_and_without_the_shell_s_surface(box_run, tmp_path):
    """Review H1: the shell's coarse surface (reconstruct --extract-outer) took part in the
    ground, up and scale estimates and moved the fox's ground 0.2-0.5 units: the frame comes
    from the box's surface alone, whether the shell's faces are kept as geometry or not."""
    run, n_box = _with_shell_sheet(box_run, tmp_path)
    base = load_field_scene(box_run[0])
    for keep in (False, True):
        s = load_field_scene(run, shell_mesh=keep)
        # Open3D's RANSAC (segment_plane, threaded) is not repeatable to the last digit: the same
        # run loaded twice in one process put its floor 9e-5 apart; the shell's sheet moved it
        # 2e-4 and took the floor's confidence from 1.0 to 0.39 (below)
        np.testing.assert_allclose(s.frame.rotation, base.frame.rotation, atol=1e-6)
        assert abs(s.frame.translation[2] - base.frame.translation[2]) < 1.5e-4
        assert s.frame.scale == pytest.approx(base.frame.scale, rel=1e-6)
        assert s.frame.ground.method == base.frame.ground.method
        assert s.frame.ground.confidence == pytest.approx(base.frame.ground.confidence, abs=0.05)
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
