"""Issue 12's target "rain falling along the wall, vertical in the world": on a capture with no
floor (the fox's real poses around a head on a wall), with the phones pitched into the wall, the
rain's fall direction lies in the wall's plane and along the scene's -z."""
import numpy as np
import pytest

import geoweather as gw
from geoweather.cameras import Camera
from geoweather.io.transforms import write_transforms
from tests.geometry.test_scene_frame import FOX, angle_deg, fox_c2w, fox_wall, rotation_from
from tests.scene.test_scene_frame_sources import write_labelled_ply


def _leaning_wall_capture(folder, lean_deg: float):
    """The fox's poses turned arbitrarily, each camera pitched lean_deg about the wall's
    horizontal (their mean up leans into it, as the real phones' did by 5.2 degrees), and the
    wall as a mesh: -> (the wall's unit normal in the file's axes, the true up)."""
    import trimesh

    c2w = fox_c2w()
    pts, nrm = fox_wall(c2w, np.random.default_rng(0))
    true_up = -c2w[:, :3, 1].mean(0)
    true_up /= np.linalg.norm(true_up)
    side = np.cross(true_up, nrm[0])
    a = np.radians(lean_deg)
    k = np.array([[0, -side[2], side[1]], [side[2], 0, -side[0]], [-side[1], side[0], 0]])
    lean = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    rot = rotation_from((0.3, -0.5, 0.7, 0.2))
    c = c2w.copy()
    c[:, :3, :3] = rot @ lean @ c2w[:, :3, :3]
    c[:, :3, 3] = c2w[:, :3, 3] @ rot.T
    wall = trimesh.convex.convex_hull(pts[:19400] @ rot.T)
    write_labelled_ply(folder / "mesh.ply", wall.vertices, wall.faces, np.full(len(wall.faces), 3, np.uint8))
    write_transforms(folder / "transforms.json", [Camera(1375.5, 1374.5, 554.6, 965.3, 1080, 1920, m) for m in c])
    return rot @ nrm[0], rot @ true_up


@pytest.mark.skipif(not FOX.exists(), reason="the fox capture is not mounted")
@pytest.mark.parametrize("lean_deg", [0.0, 5.2, -6.0])
def test_rain_falls_along_the_wall_and_vertical_in_the_world(lean_deg, tmp_path):
    wall_n, true_up = _leaning_wall_capture(tmp_path, lean_deg)
    scene = gw.load_scene(tmp_path)
    layer = gw.Rain().prepare(scene, scene.default_cameras(2, width=16, height=28))
    fall = np.asarray(layer.describe()["fall_dir"], float)
    fall_src = scene.frame.dirs_to_source(fall[None])[0]
    # in the wall's plane (the phones' lean is not in it) and straight down the scene's z
    assert abs(90.0 - angle_deg(fall_src, wall_n)) < 0.05
    assert angle_deg(fall, [0.0, 0.0, -1.0]) < 1e-6
    assert angle_deg(-fall_src, true_up) < 0.05
