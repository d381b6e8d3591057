"""A clone without `git lfs` leaves pointer files where images, meshes, splats and COLMAP models
should be: every reader names the file and says what to do, in one line."""
import json
import shutil

import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.io import colmap
from geoweather.io.dataset import load_dataset
from geoweather.io.lfs import is_lfs_pointer
from tests.field.synthetic import write_box_dataset

POINTER = ("version https://git-lfs.github.com/spec/v1\n"
           "oid sha256:bfe14a190a873e9676a38fa7570e622087790254003e1b294d8c14010c81a230\nsize 202068211\n")


def _expect_lfs(fn, path):
    with pytest.raises(ConfigError, match=r"Git LFS pointer.*git lfs pull") as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg


@pytest.mark.parametrize("name", ["point_cloud.ply", "scene.glb", "model.obj"])
def test_an_lfs_pointer_given_as_a_scene_is_named_with_the_fix(tmp_path, name):
    p = tmp_path / name
    p.write_text(POINTER)
    _expect_lfs(lambda: gw.load_scene(p), p)


def test_a_dataset_whose_images_are_lfs_pointers_names_the_first(tmp_path):
    ds = write_box_dataset(tmp_path / "box", n_views=3)
    meta = json.loads((ds / "transforms.json").read_text())
    first = ds / meta["frames"][0]["file_path"]
    for fr in meta["frames"]:
        (ds / fr["file_path"]).write_text(POINTER)
    _expect_lfs(lambda: load_dataset(ds), first)


def test_a_colmap_model_file_that_is_an_lfs_pointer_is_named(tmp_path):
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        (tmp_path / name).write_text(POINTER)
    _expect_lfs(lambda: colmap.read_cameras_binary(tmp_path / "cameras.bin"), tmp_path / "cameras.bin")
    (tmp_path / "cameras.txt").write_text(POINTER)
    _expect_lfs(lambda: colmap.read_cameras_text(tmp_path / "cameras.txt"), tmp_path / "cameras.txt")


def test_a_small_text_file_that_is_not_a_pointer_is_not_taken_for_one(tmp_path):
    p = tmp_path / "note.txt"
    p.write_text("version 2 of the scan\n")
    assert not is_lfs_pointer(p) and not is_lfs_pointer(tmp_path / "absent.ply") and not is_lfs_pointer(tmp_path)
    big = tmp_path / "big.bin"
    big.write_bytes(POINTER.encode() + b"\0" * 2048)
    assert not is_lfs_pointer(big)


def _write_textured_obj(d, texture_bytes: bytes):
    (d / "tex.png").write_bytes(texture_bytes)
    (d / "m.mtl").write_text("newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    (d / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                             "usemtl mat\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    return d / "m.obj"


def test_an_obj_texture_that_is_an_lfs_pointer_is_named_not_rendered_grey(tmp_path):
    from geoweather.io.ply import read_mesh

    obj = _write_textured_obj(tmp_path, POINTER.encode())
    _expect_lfs(lambda: read_mesh(obj, colors=True, textures=True), tmp_path / "tex.png")
    assert read_mesh(obj, colors=True, textures=False).uv is None  # geometry alone needs no texture


def test_an_obj_texture_that_cannot_be_decoded_is_one_warning_line(tmp_path, capsys):
    from geoweather.io.ply import read_mesh

    obj = _write_textured_obj(tmp_path, b"not a png at all, and longer than a pointer " * 40)
    m = read_mesh(obj, colors=True, textures=True)
    err = capsys.readouterr().err
    assert m.texture is None and err.count("\n") == 1 and "tex.png" in err and "could not be applied" in err


def test_a_depth_map_and_a_transforms_json_that_are_lfs_pointers_are_named(tmp_path):
    from geoweather.io.dataset import read_depth
    from geoweather.io.transforms import parse_transforms

    (tmp_path / "depth.npy").write_text(POINTER)
    _expect_lfs(lambda: read_depth(tmp_path / "depth.npy", scale=1.0), tmp_path / "depth.npy")
    (tmp_path / "transforms.json").write_text(POINTER)
    _expect_lfs(lambda: parse_transforms(tmp_path), tmp_path / "transforms.json")


def test_an_image_is_checked_for_a_pointer_from_the_bytes_already_read(tmp_path, monkeypatch):
    """decode_file read the file, then the LFS check opened and read it again."""
    import cv2
    import numpy as np

    import geoweather.io.lfs as lfs
    from geoweather.io.images import decode_file

    def reread(path):
        raise AssertionError(f"{path} read a second time")

    monkeypatch.setattr(lfs, "is_lfs_pointer", reread)
    cv2.imwrite(str(tmp_path / "a.png"), np.full((4, 5, 3), 7, np.uint8))
    assert decode_file(tmp_path / "a.png").shape == (4, 5, 3)
    (tmp_path / "b.png").write_text(POINTER)
    _expect_lfs(lambda: decode_file(tmp_path / "b.png"), tmp_path / "b.png")
    (tmp_path / "c.png").write_bytes(POINTER.encode() + b" " * lfs.MAX_POINTER_BYTES)  # too long to be one
    with pytest.raises(ConfigError, match=r"c\.png: unreadable image$"):
        decode_file(tmp_path / "c.png")
