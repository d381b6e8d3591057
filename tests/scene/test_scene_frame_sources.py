"""Every source in the scene frame: a street turned and scaled on disk comes back level and metric
and floods like the original; meshes as they come (textures, point clouds, splats, y-up files)."""
import json

import numpy as np
import pytest

import geoweather as gw
from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.io.transforms import write_transforms
from geoweather.render.compositor import render_frame
from geoweather.render.tracer import Tracer
from geoweather.scene.appearance import TexturedAppearance, sample_bilinear
from tests.geometry.test_scene_frame import FOX, angle_deg, fox_c2w, fox_wall, rotation_from

RES = (64, 36)
N_CAMS = 3


def write_labelled_ply(path, vertices, faces, labels):
    from plyfile import PlyData, PlyElement

    v = np.zeros(len(vertices), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    v["x"], v["y"], v["z"] = np.asarray(vertices, np.float32).T
    f = np.zeros(len(faces), dtype=[("vertex_indices", "i4", (3,)), ("label", "u1")])
    f["vertex_indices"], f["label"] = faces, labels
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")]).write(str(path))


@pytest.fixture(scope="module")
def turned_street(tmp_path_factory, street):
    """The street (detail 0.5) and its drive as a dataset on disk, under x -> s R x."""
    import data_gen

    rot, s = rotation_from((0.2, 0.9, -0.3, 0.4)), 3.7
    folder = tmp_path_factory.mktemp("turned")
    write_labelled_ply(folder / "mesh.ply", s * street.vertices.astype(np.float64) @ rot.T, street.faces, street.face_labels)
    cams = []
    for c in data_gen.drive_path(N_CAMS, width=RES[0], height=RES[1]):
        m = c.c2w.copy()
        m[:3, :3] = rot @ m[:3, :3]
        m[:3, 3] = s * rot @ m[:3, 3]
        cams.append(Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, m))
    write_transforms(folder / "transforms.json", cams)
    return folder, rot, s


def water(scene, cams):
    tracer, _ = gw.api.prepare(scene, [gw.Flood(aa_budget=0.0)], cams)
    return [render_frame(tracer, c).masks["water"] > 0.5 for c in cams]


def test_turned_street_comes_back_level_metric_and_floods_the_same(turned_street, street):
    import data_gen

    folder, rot, s = turned_street
    scene = gw.load_scene(folder)
    fr = scene.frame
    assert angle_deg(fr.up_source, rot @ [0, 0, 1]) < 1.0
    assert abs(fr.scale * s - 1.0) < 0.1 and fr.scale_est.method == "camera_height"
    lo, hi = scene.bounds
    assert abs(np.percentile(scene.vertices[:, 2], 1)) < 0.05 and hi[2] > 5  # ground at 0, buildings up
    # The drive comes back at 1.6 m above the road, in the recovered ground frame.
    cams = scene.default_cameras(N_CAMS, width=RES[0], height=RES[1])
    np.testing.assert_allclose([c.origin[2] for c in cams], 1.6 * fr.scale * s, atol=0.02)
    ref = water(street, data_gen.drive_path(N_CAMS, width=RES[0], height=RES[1]))
    got = water(scene, cams)
    for a, b in zip(ref, got):
        assert a.mean() > 0.05  # there is water in view
        iou = (a & b).sum() / (a | b).sum()
        assert iou >= 0.95, iou


def test_manifest_records_the_scene_frame_and_cameras_in_the_source_frame(turned_street, tmp_path):
    folder, rot, s = turned_street
    scene = gw.load_scene(folder)
    out = tmp_path / "run"
    gw.simulate(scene, [], resolution=(16, 9), n_frames=2, out=out, video=False, progress=False)
    m = json.loads((out / "manifest.json").read_text())["scene_frame"]
    assert m["up"]["method"] == "camera_up_mean+support_plane" and m["scale"]["method"] == "camera_height"
    assert "1.6 m" in m["scale"]["note"] and m["ground"]["method"] == "support_plane"
    src = json.loads((folder / "transforms.json").read_text())["frames"]
    from geoweather.conventions import OPENCV_TO_OPENGL

    # Camera 0 of the path is the dataset's first: in the source frame it is the file's pose.
    np.testing.assert_allclose(np.asarray(m["cameras_source_frame"][0]) @ OPENCV_TO_OPENGL,
                               src[0]["transform_matrix"], atol=1e-5 * s * 50)


def test_up_and_metres_per_unit_given_to_load_scene(turned_street):
    folder, rot, s = turned_street
    up = rot @ [0, 0, 1]
    scene = gw.load_scene(folder, up=tuple(up), metres_per_unit=1 / s)
    assert scene.frame.up.method == "given" and scene.frame.scale == pytest.approx(1 / s)
    assert angle_deg(scene.frame.up_source, up) < 1e-6
    with pytest.raises(ConfigError, match="metres_per_unit"):
        gw.load_scene(folder, metres_per_unit=-1)
    with pytest.raises(ConfigError, match="up:"):
        gw.load_scene(folder, up="sideways")
    with pytest.raises(ConfigError, match="synthetic scenes are built in the scene frame"):
        gw.load_scene("synthetic:plane", up="+y")


def test_cli_up_and_metres_per_unit(turned_street, tmp_path, capsys):
    from geoweather.cli import main

    folder, rot, s = turned_street
    up = ",".join(f"{x:.9f}" for x in rot @ [0, 0, 1])
    out = tmp_path / "cli"
    assert main(["simulate", "--scene", str(folder), "--up", up, "--metres-per-unit", str(1 / s), "--frames", "1",
                 "--resolution", "8x6", "--out", str(out), "--no-video", "--quiet"]) == 0
    m = json.loads((out / "manifest.json").read_text())["scene_frame"]
    assert m["up"]["method"] == "given" and m["scale"]["metres_per_unit"] == pytest.approx(1 / s)
    assert main(["simulate", "--scene", str(folder), "--up", "diagonal", "--out", str(tmp_path / "x")]) == 2
    assert "up:" in capsys.readouterr().err


# --- meshes as they come ------------------------------------------------------------------------
TEXELS = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
"""Quadrant colours: red, green on the top row; blue, white on the bottom row (sRGB)."""
TEXTURE = np.kron(TEXELS, np.ones((4, 4, 1), np.uint8))
"""8x8 texels, 4x4 per quadrant: bilinear lookups within a texel of a quadrant's centre are exact."""


def write_textured_quad(folder, *, texture=True):
    """The unit square in z = 0 with UVs (0, 0)..(1, 1), an .mtl naming tex.png."""
    import imageio.v3 as iio

    (folder / "quad.obj").write_text("mtllib quad.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                                     "usemtl m\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    (folder / "quad.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd tex.png\n")
    if texture:
        iio.imwrite(folder / "tex.png", TEXTURE)
    return folder / "quad.obj"


def test_textured_obj_shows_its_texture_at_known_pixels(tmp_path):
    scene = gw.load_scene(write_textured_quad(tmp_path))
    assert isinstance(scene.appearance, TexturedAppearance)
    assert scene.frame.up.method == "mesh_planes"
    np.testing.assert_allclose(scene.frame.up_source, [0, 0, 1])  # the quad's winding faces +z
    cam = Camera.look_at([0.5, -0.6, 1.6], [0.5, 0.5, 0.0], width=48, height=36, fov_y_deg=70)
    frame = render_frame(Tracer(scene, []), cam)
    # Quadrant centres: u, v in {0.25, 0.75}; v = 0.75 is the image's top half (red, green).
    texel_of = {(0.25, 0.75): (0, 0), (0.75, 0.75): (0, 1), (0.25, 0.25): (1, 0), (0.75, 0.25): (1, 1)}
    pts = scene.frame.points_to_scene(np.array([[u, v, 0.0] for u, v in texel_of]))
    px, py = cam.project(pts)[0].T
    rgb = frame.rgb[py.astype(int), px.astype(int)]
    lin = gw.conventions.srgb_to_linear(TEXELS / 255.0)
    albedo = np.array([lin[texel_of[k]] for k in texel_of])
    # A flat quad is lit the same everywhere: each pixel is its texel's albedo times one light.
    light = rgb[3] / albedo[3]  # the white texel
    np.testing.assert_allclose(rgb, albedo * light, atol=2e-3)
    assert rgb[0, 0] > 5 * rgb[0, 1] and rgb[1, 1] > 5 * rgb[1, 0] and rgb[2, 2] > 5 * rgb[2, 0]


def test_bilinear_lookup_against_texel_centres_and_midpoints():
    tex = np.arange(12, dtype=np.float32).reshape(2, 2, 3)
    uv = np.array([[0.25, 0.75], [0.75, 0.25], [0.5, 0.75], [1.25, 0.75]])
    got = sample_bilinear(tex, uv)
    np.testing.assert_allclose(got[0], tex[0, 0])
    np.testing.assert_allclose(got[1], tex[1, 1])
    np.testing.assert_allclose(got[2], 0.5 * (tex[0, 0] + tex[0, 1]))  # halfway between two texels
    np.testing.assert_allclose(got[3], tex[0, 0])  # wraps at u = 1


def test_missing_texture_is_one_clear_line(tmp_path):
    with pytest.raises(ConfigError, match=r"texture file .*tex.png \(named by quad.mtl\) not found") as e:
        gw.load_scene(write_textured_quad(tmp_path, texture=False))
    assert "\n" not in str(e.value)


def write_points_ply(path, props):
    from plyfile import PlyData, PlyElement

    v = np.zeros(5, dtype=[(p, "f4") for p in props])
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))
    return path


def test_point_cloud_ply_is_recognised_by_its_header(tmp_path):
    p = write_points_ply(tmp_path / "pts.ply", ["x", "y", "z", "nx", "ny", "nz"])
    with pytest.raises(ConfigError, match=r"pts.ply: a point cloud without faces"):
        gw.load_scene(p)


def test_gaussian_splat_ply_is_recognised_by_its_header(tmp_path):
    props = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]
    p = write_points_ply(tmp_path / "splat.ply", props)
    # routed to the 3DGS reader by its header (not "no triangles in mesh"): its all-zero
    # quaternions are that reader's one-line error
    with pytest.raises(ConfigError, match=r"splat.ply: rot_0\.\.3: zero-norm quaternion"):
        gw.load_scene(p)


def test_a_y_up_mesh_is_stood_upright(tmp_path, street):
    """A y-up export (glTF's convention) of the street: up is found from its planes alone."""
    import trimesh

    v = street.vertices.astype(np.float64) @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # z-up -> y-up
    trimesh.Trimesh(v, street.faces, process=False).export(tmp_path / "street.glb")
    scene = gw.load_scene(tmp_path / "street.glb")
    np.testing.assert_allclose(scene.frame.up_source, [0, 1, 0], atol=1e-12)  # snapped to the file's +y
    assert "snapped to the file's +y" in scene.frame.up.note and scene.frame.scale_est.method == "assumed_metres"
    np.testing.assert_allclose(np.sort(scene.vertices[:, 2])[[0, -1]], np.sort(street.vertices[:, 2])[[0, -1]], atol=1e-4)


def test_a_mesh_in_unknown_units_says_in_one_line_that_the_weather_defaults_assume_metres(tmp_path, street, capsys):
    """A photogrammetry scan in arbitrary units (Meshroom's: ~2 units across) is taken as metres
    with confidence 0: the scale line names --metres-per-unit and what to pass for an object, a
    room or a street at its size; the manifest's note says the same. Nothing is rescaled."""
    import trimesh

    v = street.vertices.astype(np.float64) * (2.0 / np.ptp(street.vertices, axis=0).max())
    trimesh.Trimesh(v, street.faces, process=False).export(tmp_path / "scan.ply")
    scene = gw.load_scene(tmp_path / "scan.ply")
    err = [line for line in capsys.readouterr().err.splitlines() if "1 unit =" in line]
    assert scene.frame.scale == 1.0 and scene.frame.scale_est.confidence == 0.0
    assert len(err) == 1 and "--metres-per-unit" in err[0] and "flood depth" in err[0] and "fog visibility" in err[0]
    note = scene.frame.to_dict()["scale"]["note"]
    size = float(note.split("(it is ")[1].split(" units")[0])
    assert 1.5 < size < 3.0 and f"an object of ~1 m: {1 / size:.3g}" in note and f"a street of ~30 m: {30 / size:.3g}" in note


# --- the fox's poses around a head on a wall: no floor -------------------------------------------
@pytest.mark.skipif(not FOX.exists(), reason="the fox capture is not mounted")
def test_fox_poses_on_a_wall_flood_from_the_lowest_surface_and_say_so(tmp_path):
    """The fox's real poses (turned), a wall behind what they look at and a head on it: up comes
    from the cameras (the wall is the largest plane), z = 0 is the lowest surface, and the flood
    stands level there and says where its level is measured from."""
    import trimesh

    c2w = fox_c2w()
    rot = rotation_from((0.3, -0.5, 0.7, 0.2))
    c = c2w.copy()
    c[:, :3, :3] = rot @ c2w[:, :3, :3]
    c[:, :3, 3] = 0.37 * c2w[:, :3, 3] @ rot.T
    pts, _ = fox_wall(c, np.random.default_rng(0))
    up = rot @ [0, 0, 1]
    lo, hi = pts.min(0), pts.max(0)
    wall = trimesh.convex.convex_hull(pts[:19400])  # the wall's sheet as a (flat) hull
    head = trimesh.creation.box(extents=[0.3 * np.linalg.norm(hi - lo) / 4] * 3)
    head.apply_translation(pts[:19400].mean(0))  # half in the wall, half out: a head on it
    mesh = trimesh.util.concatenate([wall, head])
    write_labelled_ply(tmp_path / "mesh.ply", mesh.vertices, mesh.faces, np.full(len(mesh.faces), 3, np.uint8))
    write_transforms(tmp_path / "transforms.json", [Camera(1375.5, 1374.5, 554.6, 965.3, 1080, 1920, m) for m in c])
    scene = gw.load_scene(tmp_path)
    assert angle_deg(scene.frame.up_source, up) < 0.01 and scene.frame.up.method.startswith("camera_up_mean")
    assert scene.ground_reference == "lowest_surface"
    assert abs(np.percentile(scene.vertices[:, 2], 0.5)) < 0.02 * (scene.bounds[1, 2] - scene.bounds[0, 2])
    layer = gw.Flood(level_m=0.2).prepare(scene, scene.default_cameras(2, width=16, height=28))
    d = layer.describe()
    assert d["ground_from"] == "scene frame: z = 0 is the scene's lowest surface"
    np.testing.assert_allclose(d["ground_normal"], [0, 0, 1])  # level in the world: perpendicular to up
    assert d["water_level_offset_m"] == pytest.approx(0.2)
    # No ground to end at: the water reaches the cameras in front of the wall (it ended at the
    # subject's box, an edge across every view with the wall dry below the level in front of it).
    assert layer.surface.extent is None and d["water_extent"] == "to the horizon"
    cam = scene.default_cameras(1, width=16, height=28)[0]
    below = cam.origin - np.array([0.0, 0.0, cam.origin[2] - 0.1])  # under the camera, at z = 0.1 < 0.2
    assert layer.surface.is_wet(below[None].astype(np.float32))[0]
