"""transforms.json loading: conventions converted, and one-line errors naming the file."""
import json
import shutil

import numpy as np
import pytest

from geoweather.config import ConfigError
from geoweather.conventions import LABELS, linear_to_srgb
from geoweather.io.dataset import load_dataset, load_transforms
from tests.field.synthetic import AABB, box_scene, render_views, ring_cameras, write_box_dataset


@pytest.fixture(scope="module")
def box_dir(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("box"), n_views=6)


def _copy(box_dir, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(box_dir, dst)
    return dst, json.loads((dst / "transforms.json").read_text())


def test_loads_cameras_in_opencv_axes_and_linear_images(box_dir):
    ds = load_dataset(box_dir)
    cams = ring_cameras(6)
    assert len(ds) == 6
    for got, want in zip(ds.cameras, cams):
        np.testing.assert_allclose(got.c2w, want.c2w, atol=1e-12)
        assert (got.fx, got.cx, got.width, got.height) == (want.fx, want.cx, want.width, want.height)
    # The box's centre projects inside every view, in front of the camera (OpenCV: z forward).
    for cam in ds.cameras:
        uv, z = cam.project(np.array([[0.0, 0.0, 0.4]]))
        assert z[0] > 0 and 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height
    views = render_views(box_scene(), cams)
    # 8-bit sRGB: conventions.to_uint8_srgb (a lookup table) is within one code value.
    err = np.abs(linear_to_srgb(np.stack(ds.images)) - linear_to_srgb(views.rgb)).max()
    assert err <= 1.0 / 255 + 1e-6
    np.testing.assert_allclose(np.stack(ds.depths), views.depth, equal_nan=True)
    np.testing.assert_array_equal(np.stack(ds.semantics), views.labels)
    assert (np.stack(ds.semantics) == LABELS["sky"]).any()
    assert ds.split["test"] == (0,) and ds.split["train"] == (1, 2, 3, 4, 5)
    np.testing.assert_array_equal(ds.aabb, AABB)
    assert ds.masks is None


def _expect_error(tmp_path, meta, match):
    (tmp_path / "ds" / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=match) as e:
        load_transforms(tmp_path / "ds")
    assert "\n" not in str(e.value)
    return str(e.value)


def test_missing_images_are_skipped_with_one_warning_line(box_dir, tmp_path, capsys):
    ds_dir, meta = _copy(box_dir, tmp_path)
    for name in ("003.png", "004.png"):
        (ds_dir / "images" / name).unlink()
    for fr in meta["frames"]:
        fr.pop("depth_file_path"), fr.pop("semantics_file_path")
    (ds_dir / "transforms.json").write_text(json.dumps(meta))
    ds = load_transforms(ds_dir)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 of 6 frames have no image" in err[0]
    assert len(ds) == 4 and ds.skipped == ("images/003.png", "images/004.png")
    # The split follows the frames that remain: test was (0,), train (1..5) minus the two skipped.
    assert ds.split["test"] == (0,) and ds.split["train"] == (1, 2, 3)


def test_no_image_at_all(box_dir, tmp_path):
    ds_dir, meta = _copy(box_dir, tmp_path)
    shutil.rmtree(ds_dir / "images")
    assert "none of the 6 frames' images exists" in _expect_error(tmp_path, meta, "none of the")


def test_unreadable_image_names_the_file(box_dir, tmp_path):
    ds, meta = _copy(box_dir, tmp_path)
    (ds / "images" / "002.png").write_bytes(b"not a png")
    assert "002.png" in _expect_error(tmp_path, meta, "unreadable image")


def test_image_size_disagreeing_with_intrinsics(box_dir, tmp_path):
    ds, meta = _copy(box_dir, tmp_path)
    meta["w"] = 40
    assert "000.png: image is 32x24 but the intrinsics say 40x24" in _expect_error(tmp_path, meta, "intrinsics")


def test_non_finite_pose(box_dir, tmp_path):
    _, meta = _copy(box_dir, tmp_path)
    meta["frames"][4]["transform_matrix"][0][3] = float("nan")
    assert "frames[4].transform_matrix" in _expect_error(tmp_path, meta, "non-finite pose")


def test_degenerate_pose(box_dir, tmp_path):
    _, meta = _copy(box_dir, tmp_path)
    m = np.array(meta["frames"][1]["transform_matrix"])
    m[:3, 1] = 0.0  # a collapsed axis
    meta["frames"][1]["transform_matrix"] = m.tolist()
    assert "frames[1].transform_matrix" in _expect_error(tmp_path, meta, "degenerate pose")


def test_empty_dataset(box_dir, tmp_path):
    _, meta = _copy(box_dir, tmp_path)
    meta["frames"] = []
    assert "transforms.json" in _expect_error(tmp_path, meta, "empty dataset")


def test_nerfstudio_k4_is_refused(box_dir, tmp_path):
    _, meta = _copy(box_dir, tmp_path)
    meta["k4"] = 0.01
    _expect_error(tmp_path, meta, r"frames\[0\]\.k4: .* not OpenCV's lens model")


def test_optional_channel_missing_on_one_frame(box_dir, tmp_path):
    _, meta = _copy(box_dir, tmp_path)
    del meta["frames"][2]["depth_file_path"]
    assert "frames[2]" in _expect_error(tmp_path, meta, "no depth_file_path")


def test_no_dataset_at_all(tmp_path):
    with pytest.raises(ConfigError, match="no dataset"):
        load_dataset(tmp_path)


def _split_into_files(ds_dir, meta):
    """The NeRF-synthetic layout: frame 0 in transforms_test.json, the rest in transforms_train.json."""
    (ds_dir / "transforms.json").unlink()
    top = {k: v for k, v in meta.items() if k not in ("frames", "train_filenames", "val_filenames", "test_filenames")}
    train, test = {**top, "frames": meta["frames"][1:]}, {**top, "frames": meta["frames"][:1]}
    return train, test


def test_split_files_without_transforms_json_load_as_one_dataset_with_their_split(box_dir, tmp_path):
    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    fx = meta["frames"][0].get("fl_x", meta.get("fl_x"))
    for fr in test["frames"]:  # the test file's own top-level focal length applies to its frames only
        fr.pop("fl_x", None)
    test["fl_x"] = fx * 1.25
    (ds_dir / "transforms_train.json").write_text(json.dumps(train))
    (ds_dir / "transforms_test.json").write_text(json.dumps(test))
    ds = load_dataset(ds_dir)
    whole = load_dataset(box_dir)
    assert len(ds) == 6 and ds.split == {"train": (0, 1, 2, 3, 4), "test": (5,)}
    for got, want in zip(ds.cameras, whole.cameras[1:] + whole.cameras[:1]):
        np.testing.assert_allclose(got.c2w, want.c2w, atol=1e-12)
    assert [c.fx for c in ds.cameras[:5]] == [c.fx for c in whole.cameras[1:]]
    assert ds.cameras[5].fx == pytest.approx(fx * 1.25)


def test_split_files_that_disagree_on_the_scene_box_name_the_file(box_dir, tmp_path):
    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    test["aabb"] = [[-9, -9, -9], [9, 9, 9]]
    (ds_dir / "transforms_train.json").write_text(json.dumps(train))
    (ds_dir / "transforms_test.json").write_text(json.dumps(test))
    with pytest.raises(ConfigError, match=r"transforms_test\.json: aabb .* transforms_train\.json says") as e:
        load_dataset(ds_dir)
    assert "\n" not in str(e.value)


def test_a_bad_frame_in_a_split_file_is_named_by_that_file(box_dir, tmp_path):
    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    test["frames"][0]["transform_matrix"][0][0] = float("nan")
    (ds_dir / "transforms_train.json").write_text(json.dumps(train))
    (ds_dir / "transforms_test.json").write_text(json.dumps(test))
    with pytest.raises(ConfigError, match=r"transforms_test\.json: frames\[0\]\.transform_matrix"):
        load_dataset(ds_dir)


def test_val_and_test_files_listing_the_same_frames_load_it_once_in_both_splits(box_dir, tmp_path):
    from geoweather.io.transforms import parse_transforms

    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    for name, doc in (("train", train), ("val", test), ("test", test)):
        (ds_dir / f"transforms_{name}.json").write_text(json.dumps(doc))
    ds = load_dataset(ds_dir)
    assert len(ds) == 6 and ds.split == {"train": (0, 1, 2, 3, 4), "val": (5,), "test": (5,)}
    assert all("_geoweather" not in k for fr in parse_transforms(ds_dir).doc["frames"] for k in fr)
    moved = json.loads(json.dumps(test))
    moved["frames"][0]["transform_matrix"][0][3] += 0.5
    (ds_dir / "transforms_test.json").write_text(json.dumps(moved))
    with pytest.raises(ConfigError, match=r"transforms_test\.json: frames\[0\]\.file_path .* also a frame of "
                                          r"transforms_val\.json with another pose"):
        load_dataset(ds_dir)


def test_a_test_file_with_only_camera_angle_x_does_not_take_the_train_files_focal_length(box_dir, tmp_path):
    """Each split file's top-level intrinsics and distortion apply to its own frames only: the
    train file's fl_x (and k1) must not beat the test file's own camera_angle_x."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    w = meta["w"]
    for k in ("fl_x", "fl_y", "cx", "cy"):
        test.pop(k, None)
        for fr in test["frames"]:
            fr.pop(k, None)
    test["camera_angle_x"] = 2 * np.arctan(0.5 * w / 38.60)
    train["k1"] = 0.1
    (ds_dir / "transforms_train.json").write_text(json.dumps(train))
    (ds_dir / "transforms_test.json").write_text(json.dumps(test))
    from geoweather.io.transforms import parse_transforms

    t = parse_transforms(ds_dir)
    assert t.frames[-1].fx == pytest.approx(38.60)
    assert t.frames[-1].distortion is None or not any(t.frames[-1].distortion.coeffs)
    assert t.frames[0].distortion.coeffs[0] == 0.1


def test_camera_angle_x_without_w_and_h_takes_the_size_from_the_image(box_dir, tmp_path):
    """The original NeRF layout: only camera_angle_x at the top; the image gives w and h."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    whole = load_dataset(box_dir)
    fx, w = meta.pop("fl_x"), meta.pop("w")
    for k in ("fl_y", "cx", "cy", "h"):
        meta.pop(k)
    meta["camera_angle_x"] = 2 * np.arctan(0.5 * w / fx)
    (ds_dir / "transforms.json").write_text(json.dumps(meta))
    ds = load_dataset(ds_dir)
    for got, want in zip(ds.cameras, whole.cameras):
        assert (got.width, got.height) == (want.width, want.height)
        assert got.fx == pytest.approx(want.fx) and got.fy == pytest.approx(want.fx)
        assert (got.cx, got.cy) == (want.width / 2, want.height / 2)


def test_camera_angle_x_with_no_size_anywhere_says_w_is_missing(box_dir, tmp_path):
    from geoweather.io.transforms import read_transforms

    ds_dir, meta = _copy(box_dir, tmp_path)
    for k in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        meta.pop(k)
    meta["camera_angle_x"] = 0.7
    (ds_dir / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"frames\[0\]\.w missing .*no image to take it from"):
        read_transforms(ds_dir / "transforms.json")


@pytest.mark.parametrize("sep", ["\\", "\\\\"], ids=["one_backslash", "two_backslashes"])
def test_windows_separators_in_file_paths_find_the_files(box_dir, tmp_path, sep):
    """colmap2nerf on Windows writes file_path "images\\\\000.png" in the JSON text: ONE backslash
    in the string (and depth paths alike); some writers double it."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    for fr in meta["frames"]:
        for key in ("file_path", "depth_file_path", "semantics_file_path"):
            fr[key] = fr[key].replace("/", sep)
    for name in ("train_filenames", "test_filenames"):
        meta[name] = [v.replace("/", sep) for v in meta[name]]
    (ds_dir / "transforms.json").write_text(json.dumps(meta))
    ds, whole = load_dataset(ds_dir), load_dataset(box_dir)
    assert len(ds) == len(whole) and ds.skipped == () and ds.split == whole.split
    np.testing.assert_array_equal(np.stack(ds.images), np.stack(whole.images))
    np.testing.assert_array_equal(np.stack(ds.depths), np.stack(whole.depths))


def _cut_border_to_alpha(ds_dir, meta, *, codes=np.uint8):
    """NeRF-synthetic / Blender exports: RGBA PNGs whose background is alpha 0 over black."""
    import cv2

    for fr in meta["frames"]:
        p = ds_dir / fr["file_path"]
        bgr = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        alpha = np.full(bgr.shape[:2], 255, np.uint8)
        alpha[:3], alpha[:, :2] = 0, 0
        bgr[alpha == 0] = 0
        cv2.imwrite(str(p), np.dstack([bgr, alpha]))


def test_rgba_images_with_a_transparent_border_become_empty_pixels_with_one_warning_line(box_dir, tmp_path, capsys):
    """Review F18: transparent pixels say nothing is there. They stay in the dataset as `empty`
    (rays the field is trained to leave empty), not as a mask that drops them."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    _cut_border_to_alpha(ds_dir, meta)
    ds, whole = load_dataset(ds_dir, alpha="empty"), load_dataset(box_dir)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "6 of 6 images have transparent pixels" in err and "000.png" in err
    assert "trained as empty space" in err
    assert whole.masks is None and whole.empty is None and ds.masks is None and ds.empty is not None
    for e in ds.empty:
        assert e[:3].all() and e[:, :2].all() and not e[3:, 2:].any()
    np.testing.assert_array_equal(ds.images[0][3:, 2:], whole.images[0][3:, 2:])


def test_rgba_images_with_alpha_mask_leave_the_transparent_pixels_out_as_masks(box_dir, tmp_path, capsys):
    """The behaviour before F18, kept reachable: alpha marks what was cut away, not empty space."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    _cut_border_to_alpha(ds_dir, meta)
    ds, whole = load_dataset(ds_dir), load_dataset(box_dir)  # the default
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "6 of 6 images have transparent pixels" in err and "left out of training as masks" in err
    assert whole.masks is None and ds.masks is not None and ds.empty is None
    for m in ds.masks:
        assert not m[:3].any() and not m[:, :2].any() and m[3:, 2:].all()
    np.testing.assert_array_equal(ds.images[0][3:, 2:], whole.images[0][3:, 2:])
    with pytest.raises(ConfigError, match=r"^alpha: one of empty, mask, got 'sky'$"):
        load_dataset(ds_dir, alpha="sky")


def test_an_rgba_image_is_decoded_once_with_and_without_undistortion(box_dir, tmp_path, capsys):
    """Its colour and alpha came from two decodes (and, undistorted, a third of the cached copy)."""
    import geoweather.io.images as images_mod

    ds_dir, meta = _copy(box_dir, tmp_path)
    _cut_border_to_alpha(ds_dir, meta)
    calls = []
    real = images_mod.decode_file

    def counting(path, **kw):
        if path.parent.name == "images":  # the photos, not the semantics maps beside them
            calls.append(path)
        return real(path, **kw)

    import geoweather.io.dataset as dataset_mod

    for k1 in (0.0, 0.01):
        meta_k = {**meta, "k1": k1, "k2": 0.0, "p1": 0.0, "p2": 0.0} if k1 else meta
        (ds_dir / "transforms.json").write_text(json.dumps(meta_k))
        for _ in range(2):  # again once the first load has written its undistort cache (read, if it were, by cv2.imread)
            calls.clear()
            mp = pytest.MonkeyPatch()
            mp.setattr(images_mod, "decode_file", counting)
            mp.setattr(dataset_mod, "decode_file", counting)
            try:
                ds = load_dataset(ds_dir, alpha="empty")
            finally:
                mp.undo()
            assert len(calls) == len(ds) == 6 and len(set(calls)) == 6
            assert ds.empty is not None
    capsys.readouterr()


def test_png_header_gives_size_and_alpha_from_one_read(tmp_path):
    import cv2

    from geoweather.io.dataset import image_size, png_has_alpha, png_header

    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((5, 7, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "rgba.png"), np.zeros((5, 7, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "grey16.png"), np.zeros((3, 2), np.uint16))
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((5, 7, 3), np.uint8))
    (tmp_path / "short.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    assert png_header(tmp_path / "rgb.png") == (7, 5, False)
    assert png_header(tmp_path / "rgba.png") == (7, 5, True)
    assert png_header(tmp_path / "grey16.png") == (2, 3, False)
    assert png_header(tmp_path / "a.jpg") is None and png_header(tmp_path / "short.png") is None
    assert png_header(tmp_path / "nothing.png") is None
    assert image_size(tmp_path / "rgba.png") == (7, 5) and image_size(tmp_path / "a.jpg") == (7, 5)
    assert png_has_alpha(tmp_path / "rgba.png") and not png_has_alpha(tmp_path / "rgb.png")


def test_the_downscale_factor_is_checked_before_any_image_is_decoded(box_dir, tmp_path, monkeypatch):
    """`--downscale auto` on resume was checked only after every image was loaded."""
    import geoweather.io.dataset as dataset_mod
    import geoweather.io.images as images_mod

    def no_decode(path, **kw):
        raise AssertionError(f"decoded {path}")

    monkeypatch.setattr(images_mod, "decode_file", no_decode)
    monkeypatch.setattr(dataset_mod, "decode_file", no_decode)
    seen = []

    def refuse(factor):
        seen.append(factor)
        raise ConfigError(f"refused {factor}x")

    with pytest.raises(ConfigError, match="refused 1x"):
        load_dataset(box_dir, downscale="auto", check_factor=refuse)
    assert seen == [1]


def test_a_run_on_a_dataset_with_missing_images_keeps_its_depth_views(box_dir, tmp_path, capsys):
    """The run's cameras are the frames whose image exists; comparing them with all listed frames
    gave a capture that lists frames it does not ship no metric depth views (no depth scale)."""
    from geoweather.io.dataset import frames_with_images
    from geoweather.io.transforms import parse_transforms
    from geoweather.scene.field_scene import dataset_depth_views

    ds_dir, meta = _copy(box_dir, tmp_path)
    (ds_dir / "images" / "003.png").unlink()
    t = parse_transforms(ds_dir)
    frames, missing = frames_with_images(t)
    assert len(frames) == 5 and missing == [meta["frames"][3]["file_path"]]
    views = dataset_depth_views({"dataset": str(ds_dir)}, n_cameras=len(load_dataset(ds_dir)))
    assert len(views) > 0 and all(np.isfinite(d).any() for _, d in views)
    assert dataset_depth_views({"dataset": str(ds_dir)}, n_cameras=6) == []  # another dataset than the run's
    capsys.readouterr()


def test_rgba_images_that_are_all_opaque_give_no_masks(box_dir, tmp_path, capsys):
    import cv2

    ds_dir, meta = _copy(box_dir, tmp_path)
    p = ds_dir / meta["frames"][0]["file_path"]
    bgr = cv2.imread(str(p))
    cv2.imwrite(str(p), np.dstack([bgr, np.full(bgr.shape[:2], 255, np.uint8)]))
    assert load_dataset(ds_dir).masks is None and capsys.readouterr().err == ""


def test_a_split_layout_whose_train_images_are_all_missing_names_the_train_file(box_dir, tmp_path):
    """Only test/ downloaded: 'dataset: no training images' named neither file nor folder."""
    ds_dir, meta = _copy(box_dir, tmp_path)
    train, test = _split_into_files(ds_dir, meta)
    (ds_dir / "transforms_train.json").write_text(json.dumps(train))
    (ds_dir / "transforms_test.json").write_text(json.dumps(test))
    for fr in train["frames"]:
        (ds_dir / fr["file_path"]).unlink()
    with pytest.raises(ConfigError, match=r"transforms_train\.json: none of the 5 training images transforms_train\.json "
                                          r"lists exists \(first: .*images/001\.png\)"):
        load_dataset(ds_dir)
