import json

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.io.transforms import read_transforms, write_transforms


def _cams():
    return [Camera.look_at([i, -5, 2], [0, 5, 0.5 * i], width=40, height=30, fov_y_deg=50 + i) for i in range(3)]


def test_round_trip_preserves_cameras(tmp_path):
    cams = _cams()
    write_transforms(tmp_path / "transforms.json", cams, [{"file_path": f"images/{i}.png"} for i in range(3)])
    back, frames, _ = read_transforms(tmp_path)
    for a, b in zip(cams, back):
        np.testing.assert_allclose(a.c2w, b.c2w, atol=1e-12)
        assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (b.fx, b.fy, b.cx, b.cy, b.width, b.height)
    assert frames[2]["file_path"] == "images/2.png"


def test_file_holds_opengl_axes(tmp_path):
    """nerfstudio's convention: the camera looks down its -Z and its +Y is up."""
    cam = Camera.look_at([0, 0, 0], [10, 0, 0], width=8, height=6)
    write_transforms(tmp_path / "transforms.json", [cam])
    m = np.array(json.loads((tmp_path / "transforms.json").read_text())["frames"][0]["transform_matrix"])
    np.testing.assert_allclose(-m[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m[:3, 1], [0, 0, 1], atol=1e-12)


def test_global_intrinsics_are_used(tmp_path):
    doc = {"fl_x": 20, "fl_y": 20, "cx": 8, "cy": 6, "w": 16, "h": 12, "frames": [{"transform_matrix": np.eye(4).tolist()}]}
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    cams, _, _ = read_transforms(tmp_path / "transforms.json")
    assert cams[0].fx == 20 and cams[0].width == 16


@pytest.mark.parametrize("doc, match", [
    ("{not json", "malformed JSON"),
    ('{"frames": []}', "'frames' is empty"),
    ('{"frames": [{"transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}', r"frames\[0\]\.fl_x missing"),
    ('{"fl_x": NaN, "fl_y": 1, "cx": 1, "cy": 1, "w": 2, "h": 2, "frames": [{"transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}', r"frames\[0\]\.fl_x: must be finite"),
    ('{"fl_x": 1, "fl_y": 1, "cx": 1, "cy": 1, "w": 2, "h": 2, "frames": [{"transform_matrix": [[1,0,0,NaN],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}', "transform_matrix is not finite"),
    ('{"fl_x": 1, "fl_y": 1, "cx": 1, "cy": 1, "w": 2, "h": 2, "frames": [{"transform_matrix": [[0,0,0,0],[0,0,0,0],[0,0,0,0],[0,0,0,1]]}]}', "degenerate rotation"),
])
def test_malformed_files_name_file_and_field(tmp_path, doc, match):
    p = tmp_path / "transforms.json"
    p.write_text(doc)
    with pytest.raises(ConfigError, match=match) as e:
        read_transforms(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        read_transforms(tmp_path / "nope.json")


def test_instant_ngp_scale_offset_and_aabb_scale_as_its_loader_reads_them(tmp_path):
    """instant-ngp puts centres at scale * p + offset (nerf_matrix_to_ngp) and its box is the
    aabb_scale cube centred on 0.5 there; the file's own frame is kept as file_to_world."""
    from geoweather.io.transforms import parse_transforms

    m = np.eye(4)
    m[:3, 3] = [2.0, -4.0, 1.0]
    doc = {"camera_angle_x": 1.0, "w": 20, "h": 10, "aabb_scale": 8, "scale": 0.5, "offset": [0.5, 0.25, 1.0],
           "frames": [{"file_path": "images/0001", "transform_matrix": m.tolist()}]}
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    t = parse_transforms(tmp_path)
    assert t.dialect == "instant-ngp"
    np.testing.assert_allclose(t.frames[0].c2w[:3, 3], [1.5, -1.75, 1.5])
    np.testing.assert_allclose(t.frames[0].c2w[:3, :3], np.diag([1.0, -1.0, -1.0]))  # OpenGL -> OpenCV only
    np.testing.assert_allclose(t.file_to_world @ [2.0, -4.0, 1.0, 1.0], [1.5, -1.75, 1.5, 1.0])
    np.testing.assert_allclose(t.aabb, [[-3.5] * 3, [4.5] * 3])
    assert t.frames[0].camera().fx == pytest.approx(10 / np.tan(0.5))


def test_instant_ngp_defaults_and_nerfstudio_identity(tmp_path):
    from geoweather.io.transforms import parse_transforms

    frame = {"file_path": "a.png", "transform_matrix": np.eye(4).tolist()}
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 5, "w": 4, "h": 4, "aabb_scale": 1, "frames": [frame]}))
    np.testing.assert_allclose(parse_transforms(tmp_path).file_to_world[:3, 3], [0.5, 0.5, 0.5])
    np.testing.assert_allclose(parse_transforms(tmp_path).file_to_world[0, 0], 0.33)
    (tmp_path / "transforms.json").write_text(json.dumps({"camera_model": "OPENCV", "fl_x": 5, "w": 4, "h": 4, "frames": [frame]}))
    t = parse_transforms(tmp_path)
    assert t.dialect == "nerfstudio" and t.aabb is None
    np.testing.assert_array_equal(t.file_to_world, np.eye(4))


def test_per_frame_intrinsics_and_fisheye_flag(tmp_path):
    from geoweather.io.transforms import parse_transforms

    frames = [{"file_path": "a.png", "fl_x": 7, "k1": 0.1, "transform_matrix": np.eye(4).tolist()},
              {"file_path": "b.png", "fl_x": 9, "is_fisheye": True, "k1": 0.2, "transform_matrix": np.eye(4).tolist()}]
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 5, "w": 4, "h": 4, "k2": 0.01, "frames": frames}))
    a, b = parse_transforms(tmp_path).frames
    assert (a.fx, b.fx) == (7, 9)
    assert a.distortion.model == "OPENCV" and a.distortion.coeffs[:2] == (0.1, 0.01)
    assert b.distortion.model == "OPENCV_FISHEYE" and b.distortion.coeffs[:2] == (0.2, 0.01)
