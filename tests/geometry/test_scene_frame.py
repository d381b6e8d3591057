"""Scene-frame estimation: up, ground and scale from cameras and surfaces, on the street turned
and scaled at random, on the fox's real poses (a head on a wall: no floor), and degenerate poses."""
import json
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.config import ConfigError
from geoweather.geometry.scene_frame import (
    ASSUMED_EYE_HEIGHT_M,
    RANSAC_REL_DISTANCE,
    SceneFrame,
    angles_to_axes,
    estimate_scene_frame,
    extent,
    parse_up,
    rotation_to_z,
    sample_surface,
    up_from_cameras,
    up_from_level_cameras,
)
from geoweather.geometry.planes import Plane
from geoweather.rays import RayCaster

FOX = Path("/work/shared/realdata/fox/transforms.json")


@lru_cache(maxsize=1)
def street():
    import data_gen

    mesh = data_gen.build_street(data_gen.StreetSpec(seed=0, detail=0.5))
    cams = np.array([c.c2w for c in data_gen.drive_path(12, width=32, height=24, eye_height_m=ASSUMED_EYE_HEIGHT_M)])
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), cams


def rotation_from(q) -> np.ndarray:
    """A rotation matrix from a non-zero quaternion (w, x, y, z), normalised."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def moved(rot, s, vertices, c2w):
    """The street's mesh and cameras under x -> s R x."""
    v = s * vertices @ rot.T
    c = c2w.copy()
    c[:, :3, :3] = rot @ c2w[:, :3, :3]
    c[:, :3, 3] = s * c2w[:, :3, 3] @ rot.T
    return v, c


def surface(vertices, faces, n=20000):
    pts, fid = sample_surface(vertices, faces, n, np.random.default_rng(0))
    tri = vertices[faces[fid]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


quaternions = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=5, derandomize=True, deadline=None)
@given(q=quaternions, log_s=st.floats(-1, 1))
def test_street_turned_and_scaled_at_random_gives_back_up_scale_and_ground(q, log_s):
    vertices, faces, c2w = street()
    rot, s = rotation_from(q), 10.0 ** log_s
    v, c = moved(rot, s, vertices, c2w)
    pts, nrm = surface(v, faces)
    caster = RayCaster(v.astype(np.float32), faces)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    assert angle_deg(fr.up_source, rot @ [0, 0, 1]) < 1.0
    assert fr.up.method == "camera_up_mean+support_plane" and fr.scale_est.method == "camera_height"
    # The drive's cameras are at the assumed eye height above the road: the scale comes back.
    assert abs(fr.scale * s - 1.0) < 0.1
    # The road (z = 0 in the street) is at z = 0 again, within a centimetre.
    road = fr.points_to_scene(s * np.array([[0.0, -2.2, 0.0]]) @ rot.T)
    assert abs(road[0, 2]) < 0.01
    # Cameras come back at their height above the road, and the source frame round-trips.
    np.testing.assert_allclose(fr.c2w_to_scene(c)[:, 2, 3], fr.scale * s * ASSUMED_EYE_HEIGHT_M, atol=0.01)
    np.testing.assert_allclose(fr.c2w_to_source(fr.c2w_to_scene(c)), c, atol=1e-9 * max(1.0, s * 50))


@settings(max_examples=4, derandomize=True, deadline=None)
@given(q=quaternions, log_s=st.floats(-1, 1))
def test_street_mesh_alone_gives_back_up_from_its_planes(q, log_s):
    """No cameras: the road is the largest plane that supports the rest and squares with the
    facades; the unit stays unknown (taken as a metre, and said so)."""
    vertices, faces, _ = street()
    rot, s = rotation_from(q), 10.0 ** log_s
    v = s * vertices @ rot.T
    pts, nrm = surface(v, faces)
    fr = estimate_scene_frame(pts, nrm)
    assert angle_deg(fr.up_source, rot @ [0, 0, 1]) < 1.0
    assert fr.up.method == "mesh_planes" and fr.scale_est.method == "assumed_metres" and fr.scale == 1.0


def test_metres_per_unit_and_up_given_are_used_as_given():
    vertices, faces, c2w = street()
    pts, nrm = surface(vertices, faces)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c2w, up="-y", metres_per_unit=0.5)
    np.testing.assert_array_equal(fr.up_source, [0, -1, 0])
    assert fr.scale == 0.5 and fr.up.method == "given" and fr.scale_est.method == "given"
    np.testing.assert_allclose(rotation_to_z(fr.up_source) @ [0, -1, 0], [0, 0, 1], atol=1e-12)


def test_identical_poses_are_one_clear_line():
    _, _, c2w = street()
    same = np.repeat(c2w[:1], 5, axis=0)
    with pytest.raises(ConfigError, match=r"all 5 camera poses are identical.*--up") as e:
        up_from_cameras(same, where="poses.json")
    assert "\n" not in str(e.value) and str(e.value).startswith("poses.json:")


def test_cameras_on_a_line_with_one_orientation_are_one_clear_line():
    _, _, c2w = street()
    line = np.repeat(c2w[:1], 6, axis=0)
    line[:, 0, 3] += np.arange(6) * 2.0  # a pure translation along x
    with pytest.raises(ConfigError, match=r"lie on a line with one orientation.*--up") as e:
        estimate_scene_frame(None, cameras_c2w=line, where="poses.json")
    assert "\n" not in str(e.value)
    # Turning while moving along the line fixes up again (the mean of different rolls).
    turned = line.copy()
    turned[1, :3, :3] = rotation_from((np.cos(0.1), 0, 0, np.sin(0.1))) @ line[1, :3, :3]
    up, est = up_from_cameras(turned)
    assert angle_deg(up, [0, 0, 1]) < 10 and est.method == "camera_up_mean"


def test_parse_up_accepts_axes_and_vectors_and_names_a_bad_value():
    assert parse_up("auto") is None and parse_up(None) is None
    np.testing.assert_array_equal(parse_up("+Z"), [0, 0, 1])
    np.testing.assert_array_equal(parse_up("-y"), [0, -1, 0])
    np.testing.assert_allclose(parse_up((0, 3, 4)), [0, 0.6, 0.8])
    np.testing.assert_allclose(parse_up("1,0,0"), [1, 0, 0])
    for bad in ("up", (0, 0, 0), (1, 2), "nan,0,1"):
        with pytest.raises(ConfigError, match="up:"):
            parse_up(bad)


def test_rotation_to_z_of_hard_cases():
    for up in ([0, 0, 1], [0, 0, -1], [1e-9, 0, -1], [0, 1, 0]):
        r = rotation_to_z(np.asarray(up, float) / np.linalg.norm(up))
        np.testing.assert_allclose(r @ (np.asarray(up) / np.linalg.norm(up)), [0, 0, 1], atol=1e-7)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_frame_round_trips_and_records_how():
    fr = SceneFrame(rotation_to_z(np.array([0.0, 1.0, 0.0])), 2.5, np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
    p = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_allclose(fr.points_to_source(fr.points_to_scene(p)), p, atol=1e-12)
    np.testing.assert_allclose(fr.inverse_matrix @ fr.matrix, np.eye(4), atol=1e-12)
    d = fr.to_dict()
    assert d["up"]["angle_to_file_axes_deg"]["+y"] == 0.0 and d["scale"]["metres_per_unit"] == 2.5
    json.dumps(d)  # the manifest can hold it
    assert angles_to_axes([1, 1, 0])["+x"] == pytest.approx(45.0)


# --- the fox: real poses, a head on a vertical wall, no floor ----------------------------------
def fox_c2w() -> np.ndarray:
    from geoweather.conventions import OPENCV_TO_OPENGL

    doc = json.loads(FOX.read_text())
    return np.array([np.asarray(f["transform_matrix"], float) @ OPENCV_TO_OPENGL for f in doc["frames"]])


def fox_wall(c2w: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """A wall behind what the fox's cameras look at, facing them, and a small ledge (a plaque's
    top, 3 % of the area) sticking out of it: the wall is the dominant plane, and vertical."""
    o, f = c2w[:, :3, 3], c2w[:, :3, 2]
    a = np.eye(3)[None] - f[:, :, None] * f[:, None, :]
    target = np.linalg.lstsq(a.sum(0), np.einsum("nij,nj->i", a, o), rcond=None)[0]
    up = -c2w[:, :3, 1].mean(0)
    up /= np.linalg.norm(up)
    toward = (o - target).mean(0)
    toward -= (toward @ up) * up
    toward /= np.linalg.norm(toward)
    side = np.cross(up, toward)
    d = float(np.median(np.linalg.norm(o - target, axis=1)))
    centre = target - 0.2 * d * toward
    uv = rng.uniform(-d, d, size=(19400, 2))
    wall = centre + uv[:, :1] * side + uv[:, 1:] * up
    lu = rng.uniform(0, 1, size=(600, 2))
    ledge = centre + (lu[:, :1] - 0.5) * 0.4 * d * side + lu[:, 1:] * 0.1 * d * toward - 0.3 * d * up
    pts = np.concatenate([wall, ledge])
    nrm = np.concatenate([np.broadcast_to(toward, wall.shape), np.broadcast_to(up, ledge.shape)])
    return pts, nrm


@pytest.mark.skipif(not FOX.exists(), reason="the fox capture is not mounted")
def test_fox_up_comes_from_its_cameras_not_from_its_wall():
    c2w = fox_c2w()
    # instant-ngp aligned the fox with the same mean-up rule: the estimate finds its +z.
    up, est = up_from_cameras(c2w)
    assert angle_deg(up, [0, 0, 1]) < 0.01 and est.confidence > 0.9
    # The same through the project's reader (instant-ngp's scale and offset applied: no rotation).
    from geoweather.io.transforms import read_transforms

    cams, _, _ = read_transforms(FOX)
    assert angle_deg(up_from_cameras(np.array([k.c2w for k in cams]))[0], [0, 0, 1]) < 0.01
    rng = np.random.default_rng(0)
    rot = rotation_from((0.3, -0.5, 0.7, 0.2))
    c = c2w.copy()
    c[:, :3, :3] = rot @ c2w[:, :3, :3]
    c[:, :3, 3] = 0.37 * c2w[:, :3, 3] @ rot.T
    pts, nrm = fox_wall(c, rng)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c)
    # The largest plane is the wall, 90 degrees from up: it is not taken for the floor.
    assert angle_deg(fr.up_source, rot @ [0, 0, 1]) < 0.01
    assert fr.up.method == "camera_up_mean+walls" and "wall" in fr.up.note
    assert fr.ground.method == "lowest_surface" and "relative to it" in fr.ground.note
    assert fr.scale_est.method == "object_distance" and "assumed" in fr.scale_est.note
    z = fr.points_to_scene(pts)[:, 2]
    assert abs(np.percentile(z, 0.5)) < 1e-9  # z = 0 at the lowest surface
    # The mesh-only rule on the same wall would be 90 degrees off: that is why cameras come first.
    alone = estimate_scene_frame(pts, nrm)
    assert angle_deg(alone.up_source, rot @ [0, 0, 1]) > 80


@pytest.mark.skipif(not FOX.exists(), reason="the fox capture is not mounted")
@pytest.mark.parametrize("lean_deg", [-6.0, 5.0, 9.0])
def test_cameras_leaning_into_a_wall_give_the_walls_vertical(lean_deg):
    """Phones pitched at a head on a wall: their mean up leans into the wall (the real fox's by
    5.2 degrees). With no floor below them, the dominant vertical plane fixes up: it lies in it."""
    c2w = fox_c2w()
    pts, nrm = fox_wall(c2w, np.random.default_rng(1))
    true_up = -c2w[:, :3, 1].mean(0)
    true_up /= np.linalg.norm(true_up)
    toward = nrm[0]
    side = np.cross(true_up, toward)
    a = np.radians(lean_deg)  # turn the cameras (not the wall) about the wall's horizontal
    k = np.array([[0, -side[2], side[1]], [side[2], 0, -side[0]], [-side[1], side[0], 0]])
    lean = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    c = c2w.copy()
    c[:, :3, :3] = lean @ c2w[:, :3, :3]
    assert angle_deg(up_from_cameras(c)[0], true_up) == pytest.approx(abs(lean_deg), abs=0.01)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c)
    assert angle_deg(fr.up_source, true_up) < 0.05
    assert fr.up.method == "camera_up_mean+walls" and f"{abs(lean_deg):.1f} deg" in fr.up.note


@pytest.mark.skipif(not FOX.exists(), reason="the fox capture is not mounted")
def test_a_plane_tilted_past_a_wall_does_not_move_the_cameras_up():
    """A large plane 20 degrees from vertical (a slope, a leaning board) is no wall: the cameras'
    mean up is kept as it is."""
    c2w = fox_c2w()
    pts, nrm = fox_wall(c2w, np.random.default_rng(2))
    up = -c2w[:, :3, 1].mean(0)
    up /= np.linalg.norm(up)
    side = np.cross(up, nrm[0])
    a = np.radians(20.0)
    k = np.array([[0, -side[2], side[1]], [side[2], 0, -side[0]], [-side[1], side[0], 0]])
    tilt = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    centre = pts.mean(0)
    fr = estimate_scene_frame((pts - centre) @ tilt.T + centre, nrm @ tilt.T, cameras_c2w=c2w)
    assert angle_deg(fr.up_source, up) < 0.01 and fr.up.method == "camera_up_mean"


def test_camera_height_above_the_support_plane_when_nothing_lies_straight_below():
    """The street with its road under the cameras cut away (a mesh fused from the cameras' own
    views has nothing under their feet): the height comes from the support plane the ground
    estimate found, so the scale is still the eye height's, not the object-distance guess."""
    v, f, c2w = street()
    rot, s = rotation_from((0.9, 0.2, -0.1, 0.3)), 0.25
    vm, cm = moved(rot, s, v, c2w)

    far_away = np.array([[1e6, 1e6, 1e6], [1e6 + 1, 1e6, 1e6], [1e6, 1e6 + 1, 1e6]], np.float32)
    nothing_below = RayCaster(far_away, np.array([[0, 1, 2]]))  # every ray down misses
    pts, nrm = surface(vm, f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=cm, caster=nothing_below)
    assert fr.scale_est.method == "camera_height" and "support plane" in fr.scale_est.note
    assert fr.scale == pytest.approx(1 / s, rel=0.02)


def test_a_unitless_source_without_cameras_is_assumed_its_size_not_metres():
    from geoweather.geometry.scene_frame import ASSUMED_SCENE_EXTENT_M, extent

    v, f, _ = street()
    pts, nrm = surface(v * 40.0, f)
    fr = estimate_scene_frame(pts, nrm, unitless=True)
    assert fr.scale_est.method == "assumed_extent" and fr.scale_est.confidence <= 0.1
    assert extent(fr.points_to_scene(pts)) == pytest.approx(ASSUMED_SCENE_EXTENT_M, rel=1e-6)
    assert estimate_scene_frame(pts, nrm).scale_est.method == "assumed_metres"  # a mesh: its unit is a metre


def look_at(centre, target, world_up=(0.0, 0.0, 1.0), roll_deg=0.0) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world at `centre` looking at `target`, x level (then rolled)."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, world_up)
    if np.linalg.norm(x) < 1e-9:  # looking straight down: any heading
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.radians(roll_deg)
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, z], axis=1)
    m[:3, 3] = centre
    return m


def turned(c2w, rot):
    c = c2w.copy()
    c[:, :3, :3] = rot @ c2w[:, :3, :3]
    c[:, :3, 3] = c2w[:, :3, 3] @ rot.T
    return c


@given(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1))
@settings(max_examples=20, deadline=None)
def test_cameras_pitched_down_from_one_side_give_up_from_their_level_axes(q):
    """A phone circling part of the way round a can on a table, pitched 57 degrees down: the mean
    of its image ups leans ~30 degrees toward the can; their level x axes give up."""
    rng = np.random.default_rng(0)
    az = np.radians(np.linspace(-50, 50, 40))
    c2w = np.array([look_at(np.array([np.cos(a), np.sin(a), 1.5]), (0, 0, 0),
                            roll_deg=rng.normal(0, 1.0)) for a in az])
    rot = rotation_from(q)
    c = turned(c2w, rot)
    mean_up = -c[:, :3, 1].mean(0)
    assert angle_deg(mean_up, rot @ [0, 0, 1]) > 20  # the old rule's error on this capture
    up, est = up_from_cameras(c)
    assert angle_deg(up, rot @ [0, 0, 1]) < 1.0 and est.method == "camera_level" and "roll" in est.note


@given(q=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1), pitch=st.floats(50, 70))
@settings(max_examples=20, deadline=None)
def test_cameras_pitched_up_from_one_side_keep_up_pointing_up(q, pitch):
    """The mirror of the can: a tower or facade shot from one side looking up 50-70 degrees. The
    level rule's normal must take the sign of the image ups, not "forward points down" (which
    turned the world upside down past 45 degrees)."""
    rng = np.random.default_rng(0)
    az = np.radians(np.linspace(-50, 50, 40))
    target = (0, 0, 1.5 + np.tan(np.radians(pitch)))
    c2w = np.array([look_at(np.array([np.cos(a), np.sin(a), 1.5]), target, roll_deg=rng.normal(0, 1.0)) for a in az])
    rot = rotation_from(q)
    up, est = up_from_cameras(turned(c2w, rot))
    assert est.method == "camera_level" and angle_deg(up, rot @ [0, 0, 1]) < 1.0


def test_a_drone_looking_straight_down_gets_up_from_its_level_axes_not_its_horizontal_image_ups():
    rng = np.random.default_rng(1)
    cams = []
    for i, (x, y) in enumerate(rng.uniform(-100, 100, (30, 2))):
        yaw = np.radians(rng.uniform(-60, 60))
        d = np.array([0.1 * np.cos(yaw), 0.1 * np.sin(yaw), -1.0])  # nadir, slightly forward
        cams.append(look_at(np.array([x, y, 120.0]), np.array([x, y, 120.0]) + d, roll_deg=rng.normal(0, 0.5)))
    rot = rotation_from((0.2, 0.9, -0.3, 0.1))
    c = turned(np.array(cams), rot)
    up, est = up_from_cameras(c)
    assert angle_deg(up, rot @ [0, 0, 1]) < 1.0 and est.method == "camera_level"


def nadir_grid(headings_deg, seed=0):
    """30 cameras at 120 m looking straight down (5 % forward) over a 200 m square, each at one of
    `headings_deg` in turn (a mapping drone's lines), and the flat ground below them."""
    rng = np.random.default_rng(seed)
    cams = []
    for i, (x, y) in enumerate(rng.uniform(-100, 100, (30, 2))):
        yaw = np.radians(headings_deg[i % len(headings_deg)] + rng.normal(0, 2))
        d = np.array([0.05 * np.cos(yaw), 0.05 * np.sin(yaw), -1.0])
        cams.append(look_at(np.array([x, y, 120.0]), np.array([x, y, 120.0]) + d, roll_deg=rng.normal(0, 0.5)))
    ground = np.c_[rng.uniform(-150, 150, (6000, 2)), rng.normal(0, 0.3, 6000)]
    return np.array(cams), ground, np.tile([0, 0, 1.0], (6000, 1))


def test_a_nadir_survey_flying_alternate_lines_gets_up_from_the_plane_of_its_centres():
    """Parallel x axes leave the level rule undetermined and the image ups split two ways (they
    nearly cancel): the grid of centres across the common forward gives up; the ground is the floor."""
    cams, g, gn = nadir_grid((0, 180))
    rot = rotation_from((0.2, 0.9, -0.3, 0.1))
    c = turned(cams, rot)
    assert up_from_level_cameras(c) is None
    up, est = up_from_cameras(c)
    assert est.method == "camera_survey_grid" and angle_deg(up, rot @ [0, 0, 1]) < 1.0
    fr = estimate_scene_frame(g @ rot.T, gn @ rot.T, cameras_c2w=c)
    assert fr.up.method == "camera_survey_grid+support_plane" and angle_deg(fr.up_source, rot @ [0, 0, 1]) < 1.0


def test_a_grid_looking_one_way_with_one_heading_keeps_its_mean_up_and_gives_the_surveys_up():
    """One heading: a nadir survey holding it and a facade scanned on a grid have the same poses.
    The mean up (the facade) is kept at half confidence; the note gives --up for the survey, and
    it says so through the refinement too."""
    cams, g, gn = nadir_grid((0,))
    rot = rotation_from((0.2, 0.9, -0.3, 0.1))
    c = turned(cams, rot)
    up, est = up_from_cameras(c)
    assert est.method == "camera_up_mean" and est.confidence <= 0.5 and "survey looking down, give --up" in est.note
    given = np.array([float(x) for x in est.note.split("--up ")[1].split(",")])
    assert angle_deg(given, rot @ [0, 0, 1]) < 1.0
    fr = estimate_scene_frame(g @ rot.T, gn @ rot.T, cameras_c2w=c)
    assert "--up" in fr.up.note
    fixed = estimate_scene_frame(g @ rot.T, gn @ rot.T, cameras_c2w=c, up=tuple(given))
    assert angle_deg(fixed.up_source, rot @ [0, 0, 1]) < 1.0


@pytest.mark.parametrize("patch_height_m", [0.5, 0.3])
def test_a_forward_facing_capture_keeps_its_image_up(patch_height_m):
    """An LLFF-style phone capture: 25 photos over a 1 m x h patch at 1.5 m, all looking at a scene
    3 m ahead, one heading. Its poses match a heading-held nadir grid, but its image ups agree, so
    it is never taken for a survey (which turned the back wall into the floor)."""
    rng = np.random.default_rng(0)
    cams = np.array([look_at(np.array([x, 0.0, 1.5 + z]), np.array([0.0, 3.0, 1.2]) + rng.normal(0, 0.05, 3),
                             roll_deg=rng.normal(0, 1.0))
                     for x, z in zip(rng.uniform(-0.5, 0.5, 25), rng.uniform(-patch_height_m / 2, patch_height_m / 2, 25))])
    up, est = up_from_cameras(cams)
    assert est.method == "camera_up_mean" and angle_deg(up, [0, 0, 1]) < 10
    floor = np.c_[rng.uniform(-3, 3, 3000), rng.uniform(0, 4, 3000), np.zeros(3000)]
    wall = np.c_[rng.uniform(-3, 3, 3000), np.full(3000, 4.0), rng.uniform(0, 3, 3000)]
    normals = np.r_[np.tile([0, 0, 1.0], (3000, 1)), np.tile([0, -1.0, 0], (3000, 1))]
    fr = estimate_scene_frame(np.r_[floor, wall], normals, cameras_c2w=cams)
    assert angle_deg(fr.up_source, [0, 0, 1]) < 1.0


def test_the_refined_up_still_names_the_level_camera_rule():
    """The support-plane refinement keeps the rule that gave the cameras' up in method and note."""
    rng = np.random.default_rng(0)
    az = np.radians(np.linspace(-50, 50, 40))
    c2w = np.array([look_at(np.array([np.cos(a), np.sin(a), 1.5]), (0, 0, 0), roll_deg=rng.normal(0, 1.0)) for a in az])
    table = np.c_[rng.uniform(-3, 3, (5000, 2)), np.zeros(5000)]
    fr = estimate_scene_frame(table, np.tile([0, 0, 1.0], (5000, 1)), cameras_c2w=c2w)
    assert fr.up.method == "camera_level+support_plane" and "level-camera up" in fr.up.note


def test_level_cameras_all_facing_one_way_keep_the_mean_up():
    """Headings within a few degrees leave the level rule undetermined: the mean of the ups is kept."""
    c2w = np.array([look_at(np.array([x, -5.0, 1.6]), (x + 0.01 * x, 0, 1.0)) for x in np.linspace(-3, 3, 10)])
    assert up_from_level_cameras(c2w) is None
    up, est = up_from_cameras(c2w)
    assert est.method == "camera_up_mean"


def object_on_support(support_half: tuple[float, float], cam_height: float, cam_radius: float, *,
                      object_half=(0.1, 0.06, 0.12), n_cams: int = 12, s: float = 1.0, room_half: float | None = None,
                      floor_half: float | None = None):
    """A box object on a horizontal support rectangle at z = 0 (half sizes in metres), seen by
    n_cams cameras on a ring of cam_radius at cam_height looking at the object's middle; room_half:
    a band of the walls of a square room of that half size around it, 0.75-0.45 m below the
    support (what a reconstruction holds past a table's edge, for the view rays past it to fall
    on); floor_half: a square floor of that half size 0.75 m below the support (a table's height);
    all in units of 1 / s metres,
    turned so the file's up is -y (a COLMAP-like frame). -> (vertices, faces, c2w, turn)."""
    import trimesh

    sx, sy = support_half
    support = trimesh.Trimesh([[-sx, -sy, 0], [sx, -sy, 0], [sx, sy, 0], [-sx, sy, 0]], [[0, 1, 2], [0, 2, 3]])
    parts = [support.subdivide().subdivide().subdivide()]
    box = trimesh.creation.box(extents=2 * np.asarray(object_half))
    box.apply_translation([0, 0, object_half[2]])
    parts.append(box)
    if room_half is not None:
        r = room_half
        for a in range(4):
            c, si = np.cos(a * np.pi / 2), np.sin(a * np.pi / 2)
            ends = [np.array([r * c - r * si, r * si + r * c]), np.array([r * c + r * si, r * si - r * c])]
            parts.append(trimesh.Trimesh([[*ends[0], -0.75], [*ends[1], -0.75], [*ends[1], -0.45], [*ends[0], -0.45]],
                                         [[0, 1, 2], [0, 2, 3]]))
    if floor_half is not None:
        r = floor_half
        floor = trimesh.Trimesh([[-r, -r, -0.75], [r, -r, -0.75], [r, r, -0.75], [-r, r, -0.75]], [[0, 1, 2], [0, 2, 3]])
        parts.append(floor.subdivide().subdivide().subdivide())
    mesh = trimesh.util.concatenate(parts)
    az = np.linspace(0, 2 * np.pi, n_cams, endpoint=False) + 0.3
    target = np.array([0.0, 0.0, object_half[2]])
    c2w = np.array([look_at(np.array([cam_radius * np.cos(a), cam_radius * np.sin(a), cam_height]), target) for a in az])
    turn = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # +z up -> -y up
    v = (np.asarray(mesh.vertices) / s) @ turn.T
    c = c2w.copy()
    c[:, :3, :3] = turn @ c2w[:, :3, :3]
    c[:, :3, 3] = (c2w[:, :3, 3] / s) @ turn.T
    return v, np.asarray(mesh.faces), c, turn


@pytest.mark.parametrize("s", [0.03, 1.0, 7.0])
def test_a_tabletop_capture_takes_its_scale_from_the_distance_to_the_object(s):
    """A phone ringed 0.45 m above a 0.6 x 0.5 m table top, 0.4 m out from a box on it, in a room
    whose floor is not reconstructed: the table ends inside the views, so the scale is the
    tabletop distance's (within 1.6x of the truth at any unit), not 1.6 m eye height above the
    table (3.6x too large), and z = 0 is the table top."""
    from geoweather.geometry.scene_frame import ASSUMED_TABLETOP_DISTANCE_M, object_distance

    v, f, c, turn = object_on_support((0.3, 0.25), 0.45, 0.4, s=s, room_half=0.8)
    pts, nrm = surface(v, f)
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    assert angle_deg(fr.up_source, turn @ [0, 0, 1]) < 1.0
    assert fr.ground.method == "tabletop" and fr.scale_est.method == "tabletop_distance"
    assert "--metres-per-unit" in fr.scale_est.note and "tabletop" in fr.scale_est.note
    assert fr.scale == pytest.approx(ASSUMED_TABLETOP_DISTANCE_M / object_distance(c, caster), rel=1e-9)
    assert 1 / 1.6 < fr.scale / s < 1.6
    np.testing.assert_allclose(fr.points_to_scene(v[:4])[:, 2], 0.0, atol=1e-6 * fr.scale / s)


def test_an_object_on_a_floor_seen_from_eye_height_keeps_the_eye_height_scale():
    """The same object and ring at 1.6 m above a 10 x 10 m floor: the floor fills the views
    around it, so it is a floor and the cameras' eye height gives the scale back."""
    v, f, c, _ = object_on_support((5.0, 5.0), 1.6, 1.0, s=0.2, room_half=5.0)
    pts, nrm = surface(v, f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert fr.ground.method == "support_plane" and fr.scale_est.method == "camera_height"
    assert fr.scale == pytest.approx(0.2, rel=0.02)


def test_level_cameras_over_a_small_floor_patch_are_not_a_tabletop():
    """Cameras held level (a room, a street) never make the support a table, however little of
    it was reconstructed: it is their pitch, not the patch, that says they look down at it."""
    from geoweather.geometry.planes import Plane
    from geoweather.geometry.support_kind import support_kind

    rng = np.random.default_rng(3)
    patch = np.c_[rng.uniform(-1, 1, (4000, 2)), np.zeros(4000)]
    c2w = np.array([look_at(np.array([x, -4.0, 1.6]), (x, 0.0, 1.4)) for x in np.linspace(-2, 2, 8)])
    kind = support_kind(c2w, Plane(np.array([0, 0, 1.0]), 0.0), patch, inlier_distance=0.01)
    assert kind.kind == "floor" and kind.pitch_deg > -10


def test_a_reconstruction_of_the_table_alone_is_a_tabletop_by_its_width():
    """Nothing past the table's edge (a mesh cropped to the subject): no view ray past it meets
    anything, so its cover is a floor's, but it is under twice as wide (0.78 m) as the cameras are
    high above it (0.45 m): a table top seen from close by, not a floor seen from eye height."""
    v, f, c, _ = object_on_support((0.3, 0.25), 0.45, 0.4)
    pts, nrm = surface(v, f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert fr.ground.method == "tabletop" and fr.scale_est.method == "tabletop_distance"
    assert "wide as they are high" in fr.ground.note


def test_a_dining_table_filling_the_views_keeps_eye_height_but_says_it_may_be_a_table():
    """A 1.6 x 0.9 m table, the phone 0.35 m above it and 0.3 m out: 80-95 % of the view rays
    meet it and it is 5x as wide as the cameras are high, so it reads as a floor (4.6x the true
    scale: where a table fills every view, the geometry cannot tell), but the eye-height scale
    says it may be a table top, with half the confidence and the --metres-per-unit hint."""
    from geoweather.geometry.support_kind import FLOOR_SURE_COVER, TABLETOP_MAX_COVER, support_kind

    v, f, c, _ = object_on_support((0.8, 0.45), 0.35, 0.3, room_half=1.2)
    pts, nrm = surface(v, f)
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    kind = support_kind(c, fr.ground_source, pts, inlier_distance=RANSAC_REL_DISTANCE * extent(pts), caster=caster)
    assert TABLETOP_MAX_COVER <= kind.cover < FLOOR_SURE_COVER
    assert fr.scale_est.method == "camera_height" and fr.scale_est.confidence <= 0.25
    assert "may be a table top" in fr.scale_est.note and "--metres-per-unit" in fr.scale_est.note


def test_a_table_over_a_reconstructed_floor_is_the_support_its_cameras_stand_over():
    """A 1.2 x 0.8 m table 0.75 m above a reconstructed 4 x 4 m floor, the phone 0.45 m above the
    table and 0.4 m out: the support plane is the floor (the most area), but the surface straight
    below the cameras is the table. Kind and heights must be of one plane: the table is a table top
    (the view rays past its edge fall to the floor), so z = 0 is the table and the scale the
    tabletop distance's, not 1.6 m eye height over the table (3.6x too large)."""
    v, f, c, _ = object_on_support((0.6, 0.4), 0.45, 0.4, room_half=2.0, floor_half=2.0)
    pts, nrm = surface(v, f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert fr.ground.method == "tabletop" and fr.scale_est.method == "tabletop_distance"
    assert 1 / 1.6 < fr.scale < 1.6
    np.testing.assert_allclose(fr.points_to_scene(v[:4])[:, 2], 0.0, atol=1e-3)


def cropped_book():
    """A 0.24 x 0.18 x 0.06 m book on a table, the reconstruction cropped to a 2 cm margin of table
    round it (the bible's: its field box holds the book), no table under the book (a fused mesh
    holds none there): (vertices, faces, c2w, samples, normals), file up +y."""
    v, f, c, _ = object_on_support((0.14, 0.11), 0.42, 0.25, object_half=(0.12, 0.09, 0.03))
    pts, nrm = surface(v, f)
    hidden = (np.abs(pts[:, 0]) < 0.12) & (np.abs(pts[:, 2]) < 0.09) & (np.abs(pts[:, 1]) < 1e-6)
    return v, f, c, pts[~hidden], nrm[~hidden]


def test_a_book_filling_a_reconstruction_cropped_to_it_is_taken_for_the_table_with_a_doubt(monkeypatch):
    """The book's cover is the largest up-facing plane, so it is taken for the table top, but it is
    narrower (0.3 m) than the cameras are from it (0.5 m): the ground's note says it may be the
    object's own top, at half the confidence it has without the doubt; a table wider than that
    distance has no such doubt."""
    from geoweather.geometry import scene_frame

    v, f, c, pts, nrm = cropped_book()
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    assert fr.ground.method == "tabletop" and "flat top of the object" in fr.ground.note
    with monkeypatch.context() as m:
        m.setattr(scene_frame, "OBJECT_TOP_MAX_WIDTH_DISTANCES", 0.0)
        undoubted = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    assert "flat top of the object" not in undoubted.ground.note
    assert fr.ground.confidence == pytest.approx(0.5 * undoubted.ground.confidence)
    wide = object_on_support((0.3, 0.25), 0.45, 0.4, room_half=0.8)
    wpts, wnrm = surface(wide[0], wide[1])
    fr_wide = estimate_scene_frame(wpts, wnrm, cameras_c2w=wide[2], caster=RayCaster(wide[0].astype(np.float32), wide[1]))
    assert fr_wide.ground.method == "tabletop" and "flat top of the object" not in fr_wide.ground.note


@pytest.mark.xfail(strict=True, reason="review scale-10, from the mesh alone: with the default box (the book and a 2 cm "
                   "margin of table) the book's cover is taken for the support. A run with the capture's own points "
                   "takes the table from them instead (test_a_book_cropped_to_its_box_has_z_0_on_the_table_its_"
                   "captures_own_points_show); a mesh with no such points still cannot tell the cover from a table")
def test_a_book_filling_a_reconstruction_cropped_to_it_has_z_0_on_the_table():
    """What a fix of scale-10 must give by default: z = 0 on the table under the book, not on its cover."""
    v, f, c, pts, nrm = cropped_book()
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert abs(fr.points_to_scene(np.array([[0.13, 0.0, 0.0]]))[0, 2]) < 0.005  # the table's margin


def test_the_grown_box_of_an_ideal_table_mesh_puts_z_0_on_the_table():
    """The box union alone, on ideal geometry (a perfect table mesh; not what a field trained in the
    grown box gives, see the xfail above): the same book, cropped to the box a capture's field gets:
    the box of the points matched on the book (a 2 cm margin of table round it, `cropped_book`)
    grown to the support the cameras look down at in the capture's own points
    (`field.sparse.seen_support_box`: the table as far as three views see it). The table is
    then the largest up-facing plane, so z = 0 is on the table, not on the book's cover 6 cm above
    it (with the book's box alone, the cover is taken for it: the water stood on the book)."""
    from geoweather.field.sparse import seen_support_box

    v, f, c, turn, pts, nrm, under, sfm = book_on_table()
    book = np.array([[-0.14, -0.01, -0.11], [0.14, 0.07, 0.11]])  # file frame (up -y): the book, 2 cm of table round it
    book = np.sort(book @ np.diag([1.0, -1.0, 1.0]), axis=0)
    seen = seen_support_box(sfm, c).box
    assert seen is not None
    box = np.stack([np.minimum(book[0], seen[0]), np.maximum(book[1], seen[1])])
    inside = np.all((pts >= box[0]) & (pts <= box[1]), 1) & ~under
    fr = estimate_scene_frame(pts[inside], nrm[inside], cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert fr.ground.method == "tabletop"
    assert abs(fr.points_to_scene(np.array([[0.2, 0.15, 0.0]]) @ turn.T)[0, 2]) < 0.005 * fr.scale  # the table
    assert fr.points_to_scene(np.array([[0.0, 0.0, 0.06]]) @ turn.T)[0, 2] > 0.05 * fr.scale  # the cover above it


def book_on_table(n=700, seed=0):
    """The bible's case in miniature: a 0.24 x 0.18 x 0.06 m book on a 1.0 x 0.8 m table, the
    cameras 0.42 m above it and 0.25 m out (`object_on_support`), its surface samples, and the
    capture's own points: up-facing surface seen by at least 3 of the views (a phone's 55 x 33 deg,
    the bible's), the table's and the cover's -> (vertices, faces, c2w, turn, samples, normals,
    the samples of the table under the book, points (n, 3)), file up +y."""
    v, f, c, turn = object_on_support((0.5, 0.4), 0.42, 0.25, object_half=(0.12, 0.09, 0.03))
    pts, nrm = surface(v, f, n=40000)
    up = np.abs(nrm @ turn @ [0, 0, 1.0]) > 0.99
    height = pts @ turn @ [0, 0, 1.0]
    under = (np.abs(pts[:, 0]) < 0.12) & (np.abs(pts[:, 2]) < 0.09) & (np.abs(height) < 1e-6)
    q = np.einsum("mij,mnj->mni", c[:, :3, :3].transpose(0, 2, 1), pts[None] - c[:, None, :3, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        seen_by = ((q[..., 2] > 0) & (np.abs(q[..., 0] / q[..., 2]) < np.tan(np.radians(27.6)))
                   & (np.abs(q[..., 1] / q[..., 2]) < np.tan(np.radians(16.4)))).sum(0)
    sfm = pts[~under & up & (seen_by >= 3)]
    return v, f, c, turn, pts, nrm, under, sfm[np.random.default_rng(seed).choice(len(sfm), n, replace=False)]


def sfm_of_book_on_table():
    """(c2w, the capture's own points, turn) of `book_on_table`."""
    _, _, c, turn, _, _, _, sfm = book_on_table()
    return c, sfm, turn


def seen_of(points, c2w, **change):
    """The scene frame's SeenPlane of the support `seen_support_box` finds in points for c2w, as
    field.json records it (`sparse.support_record`), with fields replaced by `change`."""
    from dataclasses import replace as dc_replace

    from geoweather.field.sparse import seen_plane, support_record

    seen = seen_plane(support_record(points, c2w), source="a test")
    assert seen is not None
    return dc_replace(seen, **change)


def test_a_book_cropped_to_its_box_has_z_0_on_the_table_its_captures_own_points_show():
    """Review scale-10 with the capture's own points: the mesh is the book and a 2 cm margin of
    table (`cropped_book`: its cover is the largest up-facing plane), but the points the views
    triangulated hold the table round it. The frame takes up, z = 0 and the table's kind from them:
    z = 0 on the table's margin, the cover 6 cm (in the assumed scale's units) above it, a table top
    (scale from the tabletop distance), and the manifest says where the mesh lies against it."""
    v, f, c, pts, nrm = cropped_book()
    c2, sfm, turn = sfm_of_book_on_table()
    np.testing.assert_allclose(c2, c)
    seen = seen_of(sfm, c)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f), seen_support=seen)
    assert fr.ground.method == "sfm_tabletop" and fr.up.method.endswith("+sfm_support")
    assert fr.scale_est.method == "tabletop_distance"
    assert abs(fr.points_to_scene(np.array([[0.13, 0.0, 0.0]]))[0, 2]) < 1e-3 * fr.scale  # the table's margin
    assert fr.points_to_scene(np.array([[0.0, 0.0, 0.06]]) @ turn.T)[0, 2] == pytest.approx(0.06 * fr.scale, rel=0.02)  # the cover
    d = fr.to_dict()["ground"]["seen_support"]
    assert d["used"] and d["kind"] == "tabletop" and d["source"] == "a test"
    assert d["mesh_open_table"]["samples"] > 0 and d["mesh_open_table"]["within"] > 0.8  # the margin, the book left out
    assert fr.ground.confidence == 1.0
    # the table's points the covered outline reads (final read A7), on z = 0, inside their own hull
    tp = fr.seen_table_points
    assert tp is not None and len(tp) >= 30 and np.abs(tp[:, 2]).max() < 1e-6 * fr.scale
    assert fr.seen_table is not None and np.isin(fr.seen_table, tp).all(axis=1).all()
    without = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert without.ground.method == "tabletop" and without.seen_support is None  # the cover, as on base


def test_a_mesh_whose_table_lies_off_the_seen_plane_halves_the_grounds_confidence_and_says_so():
    """The SfM plane 1 cm over the mesh's table (a field's fuzz, or a plane that is not the table):
    the ground is still the plane, but under MESH_AGREE_SHARE of the mesh's open table lies within
    the tolerance of it, so its confidence is halved and the note says how far the mesh lies."""
    v, f, c, pts, nrm = cropped_book()
    _, sfm, _ = sfm_of_book_on_table()
    seen = seen_of(sfm, c)
    off = replace(seen, plane=seen.plane.shifted(0.01), points=seen.points + 0.01 * seen.plane.normal)
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=off)
    ok = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=seen)
    mesh = fr.seen_support["mesh_open_table"]
    assert mesh["under"] > 0.8 and mesh["median_height"] == pytest.approx(-0.01, abs=1e-3)
    assert fr.ground.confidence == pytest.approx(0.5 * ok.ground.confidence) and "confidence halved" in fr.ground.note


def test_a_mesh_table_floating_at_the_objects_height_halves_the_confidence_too():
    """The SfM plane 8 cm under the mesh's table (the book 6 cm): every up-facing sample over it lies
    above half the standing points' height, so none is left to check; that is a disagreement (the
    mesh's table floats at the objects' height), not a pass: confidence halved, said."""
    v, f, c, pts, nrm = cropped_book()
    _, sfm, _ = sfm_of_book_on_table()
    seen = seen_of(sfm, c)
    low = replace(seen, plane=seen.plane.shifted(-0.08), points=seen.points - 0.08 * seen.plane.normal)
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=low)
    ok = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=seen)
    mesh = fr.seen_support["mesh_open_table"]
    assert mesh["samples"] == 0 < mesh["samples_over_it"]
    assert fr.ground.confidence == pytest.approx(0.5 * ok.ground.confidence) and "objects' height" in fr.ground.note


def test_a_given_up_ignores_the_seen_plane_and_says_so():
    v, f, c, pts, nrm = cropped_book()
    _, sfm, _ = sfm_of_book_on_table()
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f), up="+y",
                              seen_support=seen_of(sfm, c))
    assert fr.seen_support == {"used": False, "source": "a test", "why_not": "the up direction is given"}
    assert fr.up.method == "given"


def test_a_stray_point_at_the_tables_level_does_not_stretch_its_outline():
    from geoweather.geometry.scene_frame import table_outline

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, 300), rng.uniform(-0.25, 0.25, 300), np.zeros(300)]
    outline = table_outline(np.concatenate([table, [[5.0, 4.0, 0.0]]]))
    assert outline[:, 0].max() < 0.31 and outline[:, 1].max() < 0.26


def test_a_seen_table_that_disagrees_with_the_cameras_up_falls_back_to_the_mesh():
    """A support plane more than SUPPORT_MAX_TILT_DEG from the cameras' up (poses and points that
    disagree, or a wall) is not the ground: the mesh's fit is used as without it, and the up's note
    and the manifest say why."""
    from geoweather.geometry.scene_frame import SUPPORT_MAX_TILT_DEG

    v, f, c, pts, nrm = cropped_book()
    _, sfm, _ = sfm_of_book_on_table()
    seen = seen_of(sfm, c)
    a = np.radians(SUPPORT_MAX_TILT_DEG + 5.0)
    tilted = Plane(np.cos(a) * seen.plane.normal + np.sin(a) * np.array([1.0, 0.0, 0.0]), seen.plane.offset)
    caster = RayCaster(v.astype(np.float32), f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=replace(seen, plane=tilted))
    base = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    assert fr.ground.method == base.ground.method == "tabletop"
    np.testing.assert_allclose(fr.matrix, base.matrix, atol=1e-12)
    assert not fr.seen_support["used"] and "deg from the cameras' up" in fr.seen_support["why_not"]
    assert "is not used" in fr.up.note


def test_a_seen_table_over_a_seen_floor_is_kept_where_the_cameras_stand_over_it():
    """The book-on-table capture with a floor its points also show 0.75 m under the table: the
    cameras stand over the table (a desk they lean over), so it is still what water levels are
    relative to (`floor_under_seen`, as `raised_support` keeps a table the cameras stand over)."""
    v, f, c, pts, nrm = cropped_book()
    _, sfm, turn = sfm_of_book_on_table()
    rng = np.random.default_rng(3)
    up = turn @ np.array([0.0, 0.0, 1.0])
    e1, e2 = turn @ np.array([1.0, 0.0, 0.0]), turn @ np.array([0.0, 1.0, 0.0])
    a, b = rng.uniform(-2.5, 2.5, (2, 400))
    keep = (np.abs(a) > 0.5) | (np.abs(b) > 0.4)  # the table hides the floor under it
    floor = a[keep, None] * e1 + b[keep, None] * e2 - 0.75 * up
    seen = seen_of(np.concatenate([sfm, floor]), c)
    assert abs(seen.plane.offset) < 0.01  # the support is still the table (through the origin)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f), seen_support=seen)
    assert fr.ground.method == "sfm_tabletop" and fr.seen_support["used"]


def _garden(cameras_over: bool, floor: bool = True, wall: bool = True):
    """A 0.6 x 0.6 m table (z = 0) with what its capture's points show: its top, a floor 0.75 m
    under it seen all round, a wall under it with more points than the floor; cameras 1.6 m over
    the floor, ringed 1.5 m out (a garden table on its lawn) or 0.1 m round its middle."""
    from geoweather.geometry.scene_frame import SeenPlane

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (200, 2)), np.zeros(200)]
    parts = [table]
    if floor:
        xy = rng.uniform(-2.5, 2.5, (600, 2))
        parts.append(np.c_[xy[(np.abs(xy) > 0.3).any(1)][:300], np.full(300, -0.75)])
    if wall:
        parts.append(np.c_[np.full(900, 0.5), rng.uniform(-2.0, 2.0, 900), rng.uniform(-0.7, -0.1, 900)])
    points = np.concatenate(parts)
    az = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    r = 0.1 if cameras_over else 1.5
    centres = np.c_[r * np.cos(az), r * np.sin(az), np.full(12, 0.85)]
    return SeenPlane(Plane(np.array([0.0, 0.0, 1.0]), 0.0), points, 0.01, 200, len(points)), centres


def test_a_table_seen_over_a_floor_from_round_it_is_not_the_ground_a_wall_under_it_is_skipped():
    """Review lead-1 (Mip-NeRF 360's garden): the cameras ring a small table, the floor straight
    below them; its points show the floor under the table (and a wall under it with more points,
    final read A1: it is skipped, not an index error), so the table is refused and the mesh's fit
    decides. Cameras over the table, or no floor in view (the bible), keep it."""
    from geoweather.geometry.scene_frame import floor_under_seen, seen_plane_refusal

    up = np.array([0.0, 0.0, 1.0])
    seen, ring = _garden(cameras_over=False)
    why = seen_plane_refusal(seen, up, ring)
    assert "show a floor 0.75 units under it" in why and "0% of the cameras stand over it" in why
    for kept in (_garden(cameras_over=True), _garden(cameras_over=False, floor=False)):
        assert floor_under_seen(kept[0], up, kept[1]) == ""


def test_a_seen_plane_with_too_few_points_or_only_lain_on_falls_back_to_the_mesh():
    """Fewer than SEEN_MIN_POINTS points on the plane, or a plane the cameras' look-at point lies on
    rather than above (it may be the object's own top: a flat book's cover): the mesh's frame."""
    from geoweather.geometry.scene_frame import SEEN_MIN_POINTS

    v, f, c, pts, nrm = cropped_book()
    _, sfm, _ = sfm_of_book_on_table()
    caster = RayCaster(v.astype(np.float32), f)
    base = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster)
    for change, why in (({"inliers": SEEN_MIN_POINTS - 1}, "fewer than"), ({"stood_on": False}, "object's own top")):
        fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=caster, seen_support=seen_of(sfm, c, **change))
        np.testing.assert_allclose(fr.matrix, base.matrix, atol=1e-12)
        assert fr.ground.method == "tabletop" and why in fr.seen_support["why_not"]


def test_a_seen_floor_under_the_cameras_feet_is_a_floor_not_a_table_top():
    """Cameras 1.2 m over a 6 x 6 m floor, looking 50-60 deg down at a box on it: the capture's own
    points hold the floor all round (the view rays crossing its level meet it, and it is wider than
    twice their height), so z = 0 is the floor, its kind a floor's and the scale the eye height's
    over it (1.6 m / 1.2), not the tabletop distance's; a table top is `sfm_tabletop` (above)."""
    v, f, c, turn = object_on_support((3.0, 3.0), 1.2, 0.8, object_half=(0.2, 0.2, 0.2))
    pts, nrm = surface(v, f, n=40000)
    up = np.abs(nrm @ turn @ [0, 0, 1.0]) > 0.99
    sfm = pts[up][np.random.default_rng(1).choice(int(up.sum()), 1500, replace=False)]
    seen = seen_of(sfm, c)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f), seen_support=seen)
    assert fr.ground.method == "sfm_support" and fr.seen_support["kind"] == "floor"
    assert fr.scale_est.method == "camera_height" and "triangulated points" in fr.scale_est.note
    assert fr.scale == pytest.approx(ASSUMED_EYE_HEIGHT_M / 1.2, rel=0.01)
    np.testing.assert_allclose(fr.points_to_scene(v[:4])[:, 2], 0.0, atol=1e-3)


def test_cameras_over_a_wide_raised_platform_keep_their_height_above_it():
    """A 3 x 3 m platform 0.75 m above a reconstructed floor, the cameras 0.7 m above it and pitched
    26 deg down: the raised surface straight below is no table top (the pitch gate), so it may be
    what they stand on; the heights stay those straight below (to the platform), as on base."""
    v, f, c, _ = object_on_support((1.5, 1.5), 0.7, 1.2, room_half=2.5, floor_half=2.5)
    pts, nrm = surface(v, f)
    fr = estimate_scene_frame(pts, nrm, cameras_c2w=c, caster=RayCaster(v.astype(np.float32), f))
    assert fr.scale_est.method == "camera_height" and "floor straight below them" in fr.scale_est.note
    assert fr.scale == pytest.approx(ASSUMED_EYE_HEIGHT_M / 0.7, rel=0.02)


SFM = ((0.0, -1.0, 0.0), 0.3, "the file's -y (a test's convention)")


def blob_with_two_skew_patches(rng):
    """A noisy ball with two flat patches through it 45 degrees apart: planes that neither support
    the scene (points lie on both sides) nor square with each other, so the plane rule is unsure."""
    ball = rng.normal(size=(12000, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    ball *= rng.uniform(0.7, 1.0, size=(len(ball), 1))
    uv = rng.uniform(-0.8, 0.8, size=(4000, 2))
    a = np.stack([uv[:, 0], uv[:, 1], np.zeros(len(uv))], 1)  # z = 0
    c, s = np.cos(np.radians(45.0)), np.sin(np.radians(45.0))
    b = np.stack([uv[:, 0], c * uv[:, 1], s * uv[:, 1]], 1)  # turned 45 deg about x
    pts = np.concatenate([ball, a, b])
    nrm = np.concatenate([ball / np.linalg.norm(ball, axis=1, keepdims=True), np.tile([0, 0, 1.0], (len(a), 1)),
                          np.tile([0, -s, c], (len(b), 1))])
    return pts, nrm


def test_an_unsure_plane_rule_gives_way_to_the_sources_convention_and_says_so():
    """A camera-less 3DGS file: its planes measure up at a confidence of 0.07-0.15 on real files
    and stood them on their sides; the file's SfM frame (-y) is then taken, as a convention."""
    pts, nrm = blob_with_two_skew_patches(np.random.default_rng(0))
    plain = estimate_scene_frame(pts, nrm, unitless=True)
    assert plain.up.method == "mesh_planes" and plain.up.confidence < 0.3
    fr = estimate_scene_frame(pts, nrm, unitless=True, up_convention=SFM)
    np.testing.assert_allclose(fr.up_source, [0, -1, 0], atol=1e-9)
    assert fr.up.method == "convention" and fr.up.confidence == 0.3
    assert "not measured" in fr.up.note and f"confidence {plain.up.confidence:.2f}" in fr.up.note
    assert "snapped" not in fr.up.note  # on the axis already: nothing moved it
    assert any("by convention (confidence 0.30): the file's -y" in line for line in fr.summary())  # said on stderr


def test_a_sure_plane_rule_and_any_cameras_keep_their_up_over_the_convention():
    """The street's road (plane rule near 1) and cameras measure up: the convention is not asked."""
    vertices, faces, cams = street()
    rot = rotation_from((0.3, -0.5, 0.2, 0.7))
    v, c = moved(rot, 1.0, vertices, cams)
    pts, nrm = surface(v, faces)
    fr = estimate_scene_frame(pts, nrm, unitless=True, up_convention=SFM)
    assert fr.up.method == "mesh_planes" and angle_deg(fr.up_source, rot @ [0, 0, 1]) < 1.0
    with_cams = estimate_scene_frame(pts, nrm, cameras_c2w=c, unitless=True, up_convention=SFM,
                                     caster=RayCaster(v.astype(np.float32), faces))
    assert "convention" not in with_cams.up.method and angle_deg(with_cams.up_source, rot @ [0, 0, 1]) < 1.0


def test_a_closed_rooms_planes_pass_their_tests_and_are_kept_over_the_convention():
    """A room's floor, ceiling and walls each hold a fifth of its area (the plane rule's confidence
    ~0.2) but pass both of its tests: a measurement, which the convention does not replace (review
    small-1)."""
    rng = np.random.default_rng(1)
    sx, sy, sz = 4.0, 2.5, 3.0  # y up: floor and ceiling 4 x 3, walls 4 x 2.5 and 3 x 2.5
    pts, nrm = [], []
    for axis, size in ((0, sx), (1, sy), (2, sz)):
        others = [a for a in range(3) if a != axis]
        area = np.prod([(sx, sy, sz)[a] for a in others])
        for side in (0.0, size):
            p = np.zeros((int(400 * area), 3))
            for a in others:
                p[:, a] = rng.uniform(0, (sx, sy, sz)[a], len(p))
            p[:, axis] = side
            n = np.zeros_like(p)
            n[:, axis] = 1.0 if side == 0.0 else -1.0  # facing into the room
            pts.append(p)
            nrm.append(n)
    pts, nrm = np.concatenate(pts) @ rotation_from((1.0, 0.1, 0.2, 0.05)).T, np.concatenate(nrm) @ rotation_from((1.0, 0.1, 0.2, 0.05)).T
    plain = estimate_scene_frame(pts, nrm, unitless=True)
    assert plain.up.method.startswith("mesh_planes") and plain.up.confidence < 0.3 and not plain.up.note
    fr = estimate_scene_frame(pts, nrm, unitless=True, up_convention=SFM)
    assert fr.up.method == plain.up.method
    np.testing.assert_allclose(fr.up_source, plain.up_source, atol=1e-9)


def test_a_tabletop_with_no_view_ray_crossing_its_level_says_so_not_nan():
    """A table top by its width whose view rays are all stopped by the object (cover NaN, 0 rays):
    the note says none crossed, not "nan% of 0 view rays"."""
    from geoweather.geometry.planes import Plane
    from geoweather.geometry.support_kind import support_kind

    class Wall:  # stops every ray just in front of the camera, high above the plane
        def intersect(self, o, d):
            from types import SimpleNamespace

            return SimpleNamespace(t=np.full(len(o), 0.01, np.float32), hit=np.ones(len(o), bool))

    v, f, c, turn = object_on_support((0.3, 0.25), 0.45, 0.4)
    pts, nrm = surface(v, f)
    kind = support_kind(c, Plane(turn @ [0, 0, 1.0], 0.0), pts, inlier_distance=0.003, caster=Wall())
    assert kind.kind == "tabletop" and kind.rays == 0 and np.isnan(kind.cover)
    assert "nan" not in kind.why and "none of their view rays" in kind.why


def test_raised_support_says_what_the_heights_are_to_by_its_enum():
    """raised_support and the frame pick by HeightsTo, not by the note's words: the table over a
    floor gives TABLE_BELOW, and the scale note says the member's words."""
    from geoweather.geometry.scene_frame import HeightsTo, heights_below, raised_support, support_plane
    from geoweather.geometry.support_kind import support_kind

    v, f, c, turn = object_on_support((0.6, 0.4), 0.45, 0.4, room_half=2.0, floor_half=2.0)
    pts, nrm = surface(v, f)
    caster = RayCaster(v.astype(np.float32), f)
    up = turn @ [0, 0, 1.0]
    floor, _ = support_plane(pts, nrm, up, cameras=c[:, :3, 3])
    kind = support_kind(c, floor, pts, inlier_distance=RANSAC_REL_DISTANCE * extent(pts), caster=caster, normals=nrm)
    h = heights_below(c[:, :3, 3], up, caster)
    assert raised_support(c, floor, kind, h, pts, nrm, up, caster)[3] is HeightsTo.TABLE_BELOW
    flat = object_on_support((5.0, 5.0), 1.6, 1.0, s=0.2, room_half=5.0)
    fr = estimate_scene_frame(*surface(flat[0], flat[1]), cameras_c2w=flat[2], caster=RayCaster(flat[0].astype(np.float32), flat[1]))
    assert HeightsTo.FLOOR_BELOW.value in fr.scale_est.note


def test_a_camera_less_source_with_no_plane_at_all_takes_its_convention_not_an_error():
    """A few scattered points (a tiny splat file's fused mesh) hold no plane: with a convention
    offered the frame takes it and says the mesh had none (final read B2); without, the one-line
    error naming --up stays."""
    pts = np.random.default_rng(3).normal(size=(40, 3))
    fr = estimate_scene_frame(pts, None, unitless=True, up_convention=SFM)
    np.testing.assert_allclose(fr.up_source, [0, -1, 0], atol=1e-9)
    assert fr.up.method.startswith("convention") and "no plane" in fr.up.note
    with pytest.raises(ConfigError, match="--up"):
        estimate_scene_frame(pts, None, unitless=True)


# --- the same frame at every load: the scene frame's RANSAC is seeded -----------------------------
_DOMINANT_PLANE_CLOUD = (
    "import numpy as np; from geoweather.geometry import scene_frame as sf; "
    "rng = np.random.default_rng(0); n, k = 25000, 19000; "
    "p = np.r_[np.c_[rng.uniform(-1, 1, (k, 2)), rng.normal(0, 0.004, k)], rng.uniform(-1, 1, (n - k, 3))]; "
    "d = sf.RANSAC_REL_DISTANCE * sf.extent(p)")


def test_ransac_plane_of_a_cloud_with_a_dominant_plane_is_the_same_at_every_call_and_in_another_process():
    """Final read A3 of session 17: two loads of one run gave frames 6e-5 units apart. The cause
    was Open3D's `segment_plane`: its threads share one sampler and stop early by its probability,
    so on this cloud (25 k points, 76 % on a noisy plane) it gave 2 planes in 20 seeded calls with
    two threads (1 with one). The scene frame's RANSAC is a function of (points, distance, seed):
    20 calls in a process with two threads, and a call here, give one plane, bit for bit."""
    import os
    import subprocess
    import sys

    code = (_DOMINANT_PLANE_CLOUD + "; planes = {repr((*pl.normal.tolist(), pl.offset)) "
            "for pl in (sf.ransac_plane(p, d, seed=3)[0] for _ in range(20))}; print(len(planes)); print(*planes)")
    env = {**os.environ, "OMP_NUM_THREADS": "2", "NUMBA_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split("\n")
    scope: dict = {}
    exec(_DOMINANT_PLANE_CLOUD, scope)
    here, inliers = scope["sf"].ransac_plane(scope["p"], scope["d"], seed=3)
    assert out[0] == "1", f"{out[0]} planes from 20 calls"
    assert out[1] == repr((*here.normal.tolist(), here.offset))
    assert here.angle_to([0, 0, 1]) < 0.05 and inliers.sum() >= 18500


def test_ransac_plane_finds_a_wall_holding_5_percent_of_the_points_at_every_seed():
    """Review frame-1: the fox's wall holds ~5 % of its 20 000 frame samples (WALL_MIN_SHARE's bar),
    and 500 triples found it over the bar at 7 of 10 seeds (1 in 8000 triples is all inliers). Drawn
    until RANSAC_CONFIDENCE (at most RANSAC_MAX_TRIPLES), a 6 %-share plane in a cloud of clutter is
    found at every seed, holding its points."""
    from geoweather.geometry.scene_frame import ransac_plane

    rng = np.random.default_rng(0)
    n, k = 20000, 1200
    wall = np.c_[rng.normal(0, 0.002, k), rng.uniform(-1, 1, (k, 2))]
    p = np.r_[wall, rng.uniform(-1, 1, (n - k, 3))]
    d = RANSAC_REL_DISTANCE * extent(p)
    for seed in range(3):  # at 500 triples every one of them misses it (4.6-55 deg off, 2-41 % of it)
        pl, inl = ransac_plane(p, d, seed=seed)
        assert pl.angle_to([1, 0, 0]) < 1.0 or pl.angle_to([-1, 0, 0]) < 1.0
        assert inl[:k].mean() > 0.95


def test_the_ransac_count_kernel_equals_its_numpy_twin_at_the_threshold():
    """`_plane_kernels.count_within` (numba, threads over planes) against `count_within_reference`,
    on points placed at exactly the inlier distance from some planes (the boundary counts in)."""
    from geoweather.geometry._plane_kernels import count_within, count_within_reference

    rng = np.random.default_rng(4)
    p = rng.uniform(-1, 1, (3000, 3))
    nrm = rng.normal(size=(64, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    off = rng.uniform(-0.5, 0.5, 64)
    p[:10] = np.array([0.0, 0.0, 0.25])  # at 0.25 from the plane z = 0: the inlier distance
    nrm[0], off[0] = [0.0, 0.0, 1.0], 0.0
    out = np.zeros(64, np.int64)
    count_within(p, nrm, off, 0.25, out)
    np.testing.assert_array_equal(out, count_within_reference(p, nrm, off, 0.25))
    assert out[0] >= 10


def _two_fuzzy_walls():
    """The fox's hard case (review frame-14): two fuzzy walls 8 deg apart (noise 0.6 of the inlier
    distance) holding 6 % and 5.75 % of 20 000 points, the rest clutter -> (points, the first's count)."""
    rng = np.random.default_rng(0)
    n, k1, k2 = 20000, 1200, 1150
    a = np.c_[rng.normal(0, 0.0064, k1), rng.uniform(-1, 1, (k1, 2))]
    t = np.radians(8.0)
    turn = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    b = np.c_[rng.normal(0, 0.0064, k2), rng.uniform(-1, 1, (k2, 2))] @ turn.T
    return np.r_[a, b, rng.uniform(-1, 1, (n - k1 - k2, 3))], k1


def test_ransac_plane_s_sampled_scoring_finds_the_larger_of_two_fuzzy_walls_at_every_seed(monkeypatch):
    """Review frame-13/14: triples are scored on a seeded sample of RANSAC_SCORE_POINTS points and
    the RANSAC_FINALISTS best rescored on all. Of two fuzzy walls 8 deg apart holding 6 % and
    5.75 %, it takes the larger at seeds 0-5 (within 1 deg), as scoring every triple on every point
    does; with one finalist on a 300-point sample it takes the other at seed 4."""
    from geoweather.geometry.scene_frame import ransac_plane

    p, _ = _two_fuzzy_walls()
    d = RANSAC_REL_DISTANCE * extent(p)
    for seed in range(6):
        pl, _ = ransac_plane(p, d, seed=seed)
        assert min(pl.angle_to([1, 0, 0]), pl.angle_to([-1, 0, 0])) < 1.0, seed
    from geoweather.geometry import scene_frame as sf

    monkeypatch.setattr(sf, "RANSAC_SCORE_POINTS", len(p))  # the reference: every point scores
    for seed in (0, 4):
        pl, _ = ransac_plane(p, d, seed=seed)
        assert min(pl.angle_to([1, 0, 0]), pl.angle_to([-1, 0, 0])) < 1.0, seed


def test_points_on_one_line_hold_no_support_plane_and_no_walls():
    """Session 18's final read A7: the seeded RANSAC raises where every triple is collinear (Open3D's
    never did), so the scene frame's callers must read that as "no plane", not crash a load: 200
    points along one line (a pole's sparse points, a capture's track) give no floor, no walls and no
    sequential plane."""
    t = np.linspace(0.0, 1.0, 200)
    line = np.c_[t, 0.5 * t, 0.2 + 0.0 * t]
    up = np.array([0.0, 0.0, 1.0])
    from geoweather.geometry import scene_frame as sf

    assert sf.support_plane(line, None, up) is None
    assert sf.wall_normals(line, up) == []
    assert list(sf.sequential_planes(line, 0.01, 30)) == []
