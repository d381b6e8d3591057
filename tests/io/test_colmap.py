"""COLMAP models, text and binary, against transforms.json for the same poses."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.config import ConfigError
from geoweather.io import colmap
from geoweather.io.dataset import load_dataset, load_transforms
from tests.field.synthetic import write_box_dataset


@pytest.fixture(scope="module")
def box_dir(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("box"), n_views=5)


def _write_colmap(ds, folder, binary):
    cams, imgs = [], []
    for i, (cam, path) in enumerate(zip(ds.cameras, ds.paths)):
        c, im = colmap.camera_to_colmap(cam, i + 1, i + 1, path.name)
        cams.append(c)
        imgs.append(im)
    colmap.write_model(folder, cams, imgs, binary=binary)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_and_transforms_agree_for_the_same_poses(box_dir, tmp_path, binary):
    ref = load_transforms(box_dir)
    root = tmp_path / "colmap"
    (root / "sparse" / "0").mkdir(parents=True)
    _write_colmap(ref, root / "sparse" / "0", binary)
    (root / "images").symlink_to(box_dir / "images")
    ds = load_dataset(root)
    assert [p.name for p in ds.paths] == [p.name for p in ref.paths]
    pts = np.array([[0.0, 0.0, 0.4], [0.5, -0.5, 1.0], [-1.5, 1.0, 0.0]])
    for a, b in zip(ds.cameras, ref.cameras):
        np.testing.assert_allclose(a.c2w, b.c2w, atol=1e-9)
        assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (b.fx, b.fy, b.cx, b.cy, b.width, b.height)
        np.testing.assert_allclose(a.project(pts)[0], b.project(pts)[0], atol=1e-7)
    for a, b in zip(ds.images, ref.images):
        np.testing.assert_array_equal(a, b)


def test_images_text_reference_pose(tmp_path):
    # A camera rotated 90 degrees about z (q = (cos 45, 0, 0, sin 45)) with t = (1, 2, 3):
    # centre = -R^T t, and its optical axis (camera +z) is world +z.
    (tmp_path / "cameras.txt").write_text("1 SIMPLE_RADIAL 40 30 50.0 20.0 15.0 0.0\n")
    s = np.sqrt(0.5)
    (tmp_path / "images.txt").write_text(f"# comment\n7 {s} 0 0 {s} 1 2 3 1 a.png\n10 20 -1\n")
    model = colmap.read_model(tmp_path)
    cam = model.cameras[0]
    assert model.names == ("a.png",) and (cam.fx, cam.fy, cam.cx, cam.cy) == (50.0, 50.0, 20.0, 15.0)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    np.testing.assert_allclose(cam.origin, -R.T @ [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(cam.forward, [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("line, model, coeffs", [
    ("SIMPLE_RADIAL 40 30 50 20 15 0.1", "OPENCV", (0.1, 0, 0, 0, 0, 0, 0, 0)),
    ("RADIAL 40 30 50 20 15 0.1 -0.02", "OPENCV", (0.1, -0.02, 0, 0, 0, 0, 0, 0)),
    ("OPENCV 40 30 50 51 20 15 0.1 -0.02 0.001 0.002", "OPENCV", (0.1, -0.02, 0.001, 0.002, 0, 0, 0, 0)),
    ("FULL_OPENCV 40 30 50 51 20 15 0.1 -0.02 0.001 0.002 0.01 0.02 0.03 0.04", "OPENCV", (0.1, -0.02, 0.001, 0.002, 0.01, 0.02, 0.03, 0.04)),
    ("OPENCV_FISHEYE 40 30 50 51 20 15 0.1 -0.02 0.01 0.001", "OPENCV_FISHEYE", (0.1, -0.02, 0.01, 0.001)),
    ("SIMPLE_RADIAL_FISHEYE 40 30 50 20 15 0.1", "OPENCV_FISHEYE", (0.1, 0, 0, 0)),
])
def test_distorted_colmap_models_map_to_opencv(tmp_path, line, model, coeffs):
    (tmp_path / "cameras.txt").write_text(f"1 {line}\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.png\n\n")
    m = colmap.read_model(tmp_path)
    d = m.distortions[0]
    assert d.model == model and d.coeffs == pytest.approx(coeffs)
    assert m.cameras[0].fx == 50 and m.cameras[0].cx == 20


def test_unsupported_colmap_model_names_the_cameras_file(tmp_path):
    (tmp_path / "cameras.txt").write_text("3 FOV 40 30 50 50 20 15 0.9\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 3 a.png\n\n")
    with pytest.raises(ConfigError, match="cameras.txt: camera 3 uses COLMAP's FOV model") as e:
        colmap.read_model(tmp_path)
    assert "images.txt" not in str(e.value) and "\n" not in str(e.value)


def test_bad_camera_is_reported_in_the_cameras_file(tmp_path):
    (tmp_path / "cameras.txt").write_text("2 PINHOLE 40 30 -5 50 20 15\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 2 a.png\n\n")
    with pytest.raises(ConfigError, match=r"cameras.txt: camera 2 \(image 'a.png'\).*focal length"):
        colmap.read_model(tmp_path)


@pytest.mark.parametrize("name", ["cameras.txt", "images.txt"])
def test_colmap_text_with_invalid_utf8(tmp_path, name):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 40 30 50 50 20 15\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.png\n\n")
    (tmp_path / name).write_bytes(b"# ok\n" + b"1 1 0 0 0 0 0 0 1 \xff\xfe.png\n\n")
    with pytest.raises(ConfigError, match=name + r":2: not UTF-8 text"):
        colmap.read_model(tmp_path)


def test_truncated_binary_names_the_file(box_dir, tmp_path):
    _write_colmap(load_transforms(box_dir), tmp_path, binary=True)
    data = (tmp_path / "images.bin").read_bytes()
    (tmp_path / "images.bin").write_bytes(data[:-30])
    with pytest.raises(ConfigError, match="images.bin: truncated"):
        colmap.read_model(tmp_path)


def test_zero_quaternion_is_a_degenerate_pose(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 40 30 50 50 20 15\n")
    (tmp_path / "images.txt").write_text("1 0 0 0 0 0 0 0 1 a.png\n\n")
    with pytest.raises(ConfigError, match="degenerate"):
        colmap.read_model(tmp_path)


@settings(max_examples=50, deadline=None, derandomize=True)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trip(q):
    R = colmap.qvec_to_rotmat(q)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(colmap.qvec_to_rotmat(colmap.rotmat_to_qvec(R)), R, atol=1e-10)


def test_a_colmap_root_whose_images_sit_in_dense_0_names_that_folder(box_dir, tmp_path):
    """COLMAP's project root with its sparse model, the images only in dense/0 (the undistorter's
    output, with its own model): the error names dense/0 as the dataset to give."""
    import shutil

    ref = load_transforms(box_dir)
    root = tmp_path / "project"
    (root / "sparse" / "0").mkdir(parents=True)
    _write_colmap(ref, root / "sparse" / "0", True)
    (root / "dense" / "0" / "sparse").mkdir(parents=True)
    _write_colmap(ref, root / "dense" / "0" / "sparse", True)
    shutil.copytree(box_dir / "images", root / "dense" / "0" / "images")
    with pytest.raises(ConfigError, match=r"project/images: none of the model's 5 images exists .*they are in "
                                          r".*dense/0/images: give .*dense/0 as the dataset") as e:
        load_dataset(root)
    assert "\n" not in str(e.value)
    assert len(load_dataset(root / "dense" / "0")) == 5
    # Images elsewhere with no model beside them: move them.
    shutil.rmtree(root / "dense")
    shutil.copytree(box_dir / "images", root / "photos")
    with pytest.raises(ConfigError, match=r"found in .*project/photos: if they are the originals .*move them to .*project/images"):
        load_dataset(root)


def test_an_unreadable_folder_under_a_colmap_root_keeps_the_error_one_line(box_dir, tmp_path, monkeypatch):
    """The missing-images hint looks under the root: a folder it may not read (another user's,
    lost+found) is skipped, not a PermissionError traceback from inside the error path."""
    import pathlib
    import shutil

    ref = load_transforms(box_dir)
    root = tmp_path / "project"
    (root / "sparse" / "0").mkdir(parents=True)
    _write_colmap(ref, root / "sparse" / "0", True)
    (root / "locked").mkdir()
    shutil.copytree(box_dir / "images", root / "photos")
    real = pathlib.Path.iterdir

    def iterdir(self):
        if self.name == "locked":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(pathlib.Path, "iterdir", iterdir)
    with pytest.raises(ConfigError, match=r"found in .*project/photos") as e:
        load_dataset(root)
    assert "\n" not in str(e.value)


def test_colmap_rgba_images_read_their_transparent_pixels_as_transforms_json_does(tmp_path, capsys):
    """A COLMAP model over RGBA PNGs dropped the alpha: the black background became scene."""
    from tests.field.synthetic import write_rgba_box_dataset

    rgba = write_rgba_box_dataset(tmp_path / "rgba", n_views=4)
    ref, ref_mask = load_transforms(rgba, alpha="empty"), load_transforms(rgba, alpha="mask")
    root = tmp_path / "colmap"
    (root / "sparse" / "0").mkdir(parents=True)
    _write_colmap(ref, root / "sparse" / "0", True)
    (root / "images").symlink_to(rgba / "images")
    ds, masked = load_dataset(root, alpha="empty"), load_dataset(root)
    assert "4 of 4 images have transparent pixels" in capsys.readouterr().err
    assert ds.masks is None and ds.alpha == "empty" and masked.empty is None and masked.alpha == "mask"
    for a, b in zip(ds.empty, ref.empty):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(masked.masks, ref_mask.masks):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("tracks", [False, True], ids=["empty_tracks", "tracks"])
@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_a_models_points3d_come_with_the_dataset_in_the_cameras_frame(box_dir, tmp_path, binary, tracks):
    """points3D (what the cameras saw) is read with the model and carried by the dataset, in the
    frame of its cameras; a model without one has no points (None), not an empty set. With tracks
    of 0-12 (image id, point2D index) pairs a point (final read A6), a reader skipping a pair in
    anything but its 8 bytes reads the next points' xyz from inside the tracks."""
    ref = load_transforms(box_dir)
    root = tmp_path / "colmap"
    _write_colmap(ref, root / "sparse" / "0", binary)
    (root / "images").symlink_to(box_dir / "images")
    assert load_dataset(root).points is None
    pts = np.random.default_rng(0).normal(size=(50, 3))
    cams, imgs = zip(*(colmap.camera_to_colmap(c, i + 1, i + 1, p.name) for i, (c, p) in enumerate(zip(ref.cameras, ref.paths))))
    lengths = [(3 * k) % 13 for k in range(len(pts))] if tracks else None
    colmap.write_model(root / "sparse" / "0", list(cams), list(imgs), binary=binary, points=pts, track_lengths=lengths)
    np.testing.assert_array_equal(load_dataset(root).points, pts)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_a_points3d_with_no_points_reads_as_none_of_them(box_dir, tmp_path, binary):
    """Review table-1 (session 16): what COLMAP writes for a model before triangulation, a count of
    0 (8 bytes), broke the binary read's 24-byte window with a ValueError and so the dataset's load."""
    ref = load_transforms(box_dir)
    cams, imgs = zip(*(colmap.camera_to_colmap(c, i + 1, i + 1, p.name) for i, (c, p) in enumerate(zip(ref.cameras, ref.paths))))
    colmap.write_model(tmp_path, list(cams), list(imgs), binary=binary, points=np.zeros((0, 3)))
    model = colmap.read_model(tmp_path)
    assert model.points.shape == (0, 3) and len(model.cameras) == len(ref.cameras)


def test_a_truncated_or_overstated_points3d_names_the_file(box_dir, tmp_path):
    ref = load_transforms(box_dir)
    cams, imgs = zip(*(colmap.camera_to_colmap(c, i + 1, i + 1, p.name) for i, (c, p) in enumerate(zip(ref.cameras, ref.paths))))
    colmap.write_model(tmp_path, list(cams), list(imgs), binary=True, points=np.zeros((10, 3)))
    data = (tmp_path / "points3D.bin").read_bytes()
    (tmp_path / "points3D.bin").write_bytes(data[:-5])
    with pytest.raises(ConfigError, match="points3D.bin: truncated"):
        colmap.read_points3d_binary(tmp_path / "points3D.bin")
    (tmp_path / "points3D.bin").write_bytes((10**12).to_bytes(8, "little") + data[8:])
    with pytest.raises(ConfigError, match="points3D.bin: states 1000000000000 points"):
        colmap.read_points3d_binary(tmp_path / "points3D.bin")


def test_a_model_whose_points3d_is_bad_still_loads_its_cameras_and_says_so(box_dir, tmp_path, capsys):
    """Only --support-box reads the points: a truncated points3D.bin (a model that loaded before
    points were read) gives one warning naming it and no points, not a refused dataset (final read A4)."""
    ref = load_transforms(box_dir)
    cams, imgs = zip(*(colmap.camera_to_colmap(c, i + 1, i + 1, p.name) for i, (c, p) in enumerate(zip(ref.cameras, ref.paths))))
    colmap.write_model(tmp_path, list(cams), list(imgs), binary=True, points=np.zeros((10, 3)))
    (tmp_path / "points3D.bin").write_bytes(b"")
    model = colmap.read_model(tmp_path)
    assert model.points is None and len(model.cameras) == len(ref.cameras)
    err = capsys.readouterr().err.strip()
    assert "points3D.bin" in err and "not used" in err and "\n" not in err


@pytest.mark.parametrize("bad", ["3 0.5 oops 1.0 128 128 128 0.0", "3 0.5 1.0"], ids=["not_a_number", "too_short"])
def test_a_bad_points3d_text_line_names_the_file_and_line(box_dir, tmp_path, bad):
    ref = load_transforms(box_dir)
    cams, imgs = zip(*(colmap.camera_to_colmap(c, i + 1, i + 1, p.name) for i, (c, p) in enumerate(zip(ref.cameras, ref.paths))))
    colmap.write_model(tmp_path, list(cams), list(imgs), binary=False, points=np.zeros((2, 3)))
    with open(tmp_path / "points3D.txt", "a") as f:
        f.write(bad + "\n")
    with pytest.raises(ConfigError, match=r"points3D.txt:4: expected POINT3D_ID X Y Z"):
        colmap.read_points3d_text(tmp_path / "points3D.txt")
