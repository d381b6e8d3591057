"""The metric-scale estimate reads a dataset's depth as `load_dataset` does: every layout and key
io/ reads (the split layout, instant-ngp's depth_path, Windows separators, camera_angle_x only)
gives the scene its scale from the depth maps, not the camera-height assumption."""
import json
import shutil

import numpy as np
import pytest
import trimesh

import geoweather as gw
from geoweather.io.transforms import parse_transforms
from tests.field.synthetic import box_scene, write_box_dataset


@pytest.fixture(scope="module")
def box_with_mesh(tmp_path_factory):
    d = write_box_dataset(tmp_path_factory.mktemp("box") / "box", n_views=4)
    b = box_scene()
    trimesh.Trimesh(b.vertices, b.faces, process=False).export(d / "mesh.ply")
    return d


def _variant(src, tmp_path, edit):
    d = tmp_path / "ds"
    shutil.copytree(src, d)
    meta = json.loads((d / "transforms.json").read_text())
    edit(d, meta)
    return d


def _depth_path_key(d, meta):
    for fr in meta["frames"]:
        fr["depth_path"] = fr.pop("depth_file_path")
    (d / "transforms.json").write_text(json.dumps(meta))


def _backslashes(d, meta):
    for fr in meta["frames"]:
        for k in ("file_path", "depth_file_path", "semantics_file_path"):
            fr[k] = fr[k].replace("/", "\\")
    for k in ("train_filenames", "test_filenames"):
        meta[k] = [v.replace("/", "\\") for v in meta[k]]
    (d / "transforms.json").write_text(json.dumps(meta))


def _split(d, meta):
    (d / "transforms.json").unlink()
    top = {k: v for k, v in meta.items() if k not in ("frames", "train_filenames", "test_filenames")}
    (d / "transforms_train.json").write_text(json.dumps({**top, "frames": meta["frames"][1:]}))
    (d / "transforms_test.json").write_text(json.dumps({**top, "frames": meta["frames"][:1]}))


def _angle_only(d, meta):
    fx, w = meta.pop("fl_x"), meta.pop("w")
    for k in ("fl_y", "cx", "cy", "h"):
        meta.pop(k)
    meta["camera_angle_x"] = 2 * np.arctan(0.5 * w / fx)
    (d / "transforms.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("edit", [lambda d, m: None, _depth_path_key, _backslashes, _split, _angle_only],
                         ids=["as_written", "depth_path_key", "windows_separators", "split_layout", "camera_angle_x_only"])
def test_a_dataset_with_depth_gets_its_scale_from_the_depth_in_every_layout(box_with_mesh, tmp_path, edit):
    d = _variant(box_with_mesh, tmp_path, edit)
    scene = gw.load_scene(d)
    assert scene.frame.scale_est.method == "metric_depth" and scene.frame.scale == pytest.approx(1.0, rel=0.02)


def test_a_run_of_a_split_layout_dataset_gets_its_scale_from_the_datasets_depth(box_with_mesh, tmp_path):
    """field_scene._run_frame goes back to the dataset field.json names: a split-layout folder."""
    from geoweather.io.dataset import frame_camera
    from geoweather.scene.field_scene import _run_frame

    d = _variant(box_with_mesh, tmp_path, _split)
    t = parse_transforms(d)
    cams = [frame_camera(d, f) for f in t.frames]
    b = box_scene()
    fr = _run_frame(d, b.vertices.astype(np.float64), b.faces, None, cams, {"dataset": str(d)}, up="auto",
                    metres_per_unit=None, backend="auto")
    assert fr.scale_est.method == "metric_depth"
