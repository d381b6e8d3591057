"""Dataset files that are not what they claim: one ConfigError line naming the file and field."""
import json

import cv2
import numpy as np
import pytest

from geoweather.config import ConfigError
from geoweather.io.dataset import load_dataset
from geoweather.io.transforms import RIGID_TOL

W, H = 16, 12
EYE = np.eye(4).tolist()
MOVED = (np.eye(4) + np.eye(4, k=3)).tolist()  # moved by 1 along x


def _dataset(tmp_path, frames=None, **top):
    (tmp_path / "images").mkdir(exist_ok=True)
    img = np.zeros((H, W, 3), np.uint8)
    img[:, :, 1] = np.arange(W, dtype=np.uint8)[None] * 10
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(tmp_path / "images" / name), img)
    doc = {"fl_x": 20.0, "fl_y": 20.0, "cx": 8.0, "cy": 6.0, "w": W, "h": H,
           "frames": frames if frames is not None else [{"file_path": "images/a.png", "transform_matrix": EYE},
                                                         {"file_path": "images/b.png", "transform_matrix": MOVED}], **top}
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    return tmp_path


def _one_line(path, match, *, capfd=None):
    with pytest.raises(ConfigError, match=match) as e:
        load_dataset(path)
    msg = str(e.value)
    assert "\n" not in msg
    if capfd is not None:
        assert capfd.readouterr().err == ""  # nothing printed above the error (libjpeg's line)
    return msg


def test_good_fixture_loads(tmp_path):
    ds = load_dataset(_dataset(tmp_path))
    assert len(ds) == 2 and ds.images.codes[0].dtype == np.uint8


def test_transforms_json_that_is_a_list(tmp_path):
    (tmp_path / "transforms.json").write_text("[1, 2, 3]")
    assert "transforms.json" in _one_line(tmp_path, "expected a JSON object with a 'frames' list, got a list")


def test_frames_of_ints(tmp_path):
    _one_line(_dataset(tmp_path, frames=[1, 2]), r"transforms.json: frames\[0\] is not an object")


def test_file_path_that_is_a_number(tmp_path):
    _one_line(_dataset(tmp_path, frames=[{"file_path": 7, "transform_matrix": EYE}]),
              r"frames\[0\]\.file_path: expected a file path")


def test_distortion_that_is_not_a_number(tmp_path):
    _one_line(_dataset(tmp_path, k1="abc"), r"frames\[0\]\.k1: expected a number, got 'abc'")


def test_depth_map_that_is_1d(tmp_path):
    d = _dataset(tmp_path)
    np.save(d / "d.npy", np.ones(W * H, np.float32))
    doc = json.loads((d / "transforms.json").read_text())
    for fr in doc["frames"]:
        fr["depth_file_path"] = "d.npy"
    (d / "transforms.json").write_text(json.dumps(doc))
    _one_line(d, r"d.npy: depth must be a 2-D \(H, W\) map, got shape \(192,\)")


def test_semantics_beyond_the_label_table(tmp_path):
    d = _dataset(tmp_path)
    cv2.imwrite(str(d / "s.png"), np.full((H, W), 42, np.uint8))
    doc = json.loads((d / "transforms.json").read_text())
    for fr in doc["frames"]:
        fr["semantics_file_path"] = "s.png"
    (d / "transforms.json").write_text(json.dumps(doc))
    _one_line(d, r"s.png: class id 42 is beyond the label table")


def test_semantics_with_the_background_label_of_a_field_scene_read_as_unlabelled_and_train(tmp_path):
    """`gen` from a field scene writes LABELS["background"] (11) where a pixel shows the run's outer
    shell; the field's head has FIELD_CLASSES (11) classes: those pixels are unlabelled (-1), so the
    semantic loss takes the map (an id 11 used to crash it: index out of bounds)."""
    import torch

    from geoweather.conventions import FIELD_CLASSES, LABELS
    from geoweather.field.losses import semantic_ce

    d = _dataset(tmp_path)
    sem = np.full((H, W), LABELS["background"], np.uint8)
    sem[:, : W // 2] = LABELS["building"]
    cv2.imwrite(str(d / "s.png"), sem)
    np.save(d / "s.npy", sem.astype(np.int16))
    doc = json.loads((d / "transforms.json").read_text())
    doc["frames"][0]["semantics_file_path"] = "s.png"
    doc["frames"][1]["semantics_file_path"] = "s.npy"
    (d / "transforms.json").write_text(json.dumps(doc))
    for s in load_dataset(d).semantics:
        assert (s[:, W // 2:] == -1).all() and (s[:, : W // 2] == LABELS["building"]).all()
        labels = torch.from_numpy(s.reshape(-1).astype(np.int64))
        loss = semantic_ce(torch.full((len(labels), FIELD_CLASSES), 1.0 / FIELD_CLASSES), labels)
        assert torch.isclose(loss, torch.tensor(np.log(FIELD_CLASSES), dtype=loss.dtype))
    cv2.imwrite(str(d / "s.png"), np.full((H, W), LABELS["background"] + 1, np.uint8))
    _one_line(d, r"s.png: class id 12 is beyond the label table")


@pytest.mark.parametrize("name, linear, what", [
    ("scaled", np.diag([2.0, 2.0, 2.0]), "scaled"),
    ("scaled-by-a-little-more-than-the-tolerance", np.diag([1.0, 1.0 + 3 * RIGID_TOL, 1.0]), "scaled"),
    ("sheared", np.array([[1.0, 0.3, 0.0], [0.0, 0.954, 0.0], [0.0, 0.0, 1.0]]), "sheared"),
    ("mirrored", np.diag([1.0, 1.0, -1.0]), "mirrored"),
])
def test_pose_that_is_not_rigid_names_the_frame(tmp_path, name, linear, what):
    m = np.array(MOVED)
    m[:3, :3] = linear
    msg = _one_line(_dataset(tmp_path, frames=[{"file_path": "images/a.png", "transform_matrix": EYE},
                                               {"file_path": "images/b.png", "transform_matrix": m.tolist()}]),
                    r"frames\[1\]\.transform_matrix: degenerate pose: the rotation is " + what)
    if what != "mirrored":
        assert f"tolerance {RIGID_TOL}" in msg


def test_pose_within_the_tolerance_is_accepted(tmp_path):
    m = np.array(MOVED)
    m[:3, :3] *= 1 + 0.2 * RIGID_TOL  # single-precision files are off by ~1e-6
    ds = load_dataset(_dataset(tmp_path, frames=[{"file_path": "images/a.png", "transform_matrix": EYE},
                                                 {"file_path": "images/b.png", "transform_matrix": m.tolist()}]))
    assert len(ds) == 2


def test_all_poses_identical(tmp_path):
    _one_line(_dataset(tmp_path, frames=[{"file_path": "images/a.png", "transform_matrix": EYE},
                                         {"file_path": "images/b.png", "transform_matrix": EYE}]),
              "all 2 camera poses are identical")


def test_no_image_at_all(tmp_path):
    d = _dataset(tmp_path)
    for p in (d / "images").iterdir():
        p.unlink()
    _one_line(d, "none of the 2 frames' images exists")


def test_corrupt_jpeg_is_one_line_without_libjpegs_own(tmp_path, capfd):
    d = _dataset(tmp_path)
    ok, enc = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8))
    data = bytearray(enc.tobytes())
    data[len(data) // 2 : len(data) // 2 + 50] = bytes(50)  # zeroed mid-scan: OpenCV still returns a picture
    (d / "images" / "b.jpg").write_bytes(bytes(data))
    doc = json.loads((d / "transforms.json").read_text())
    doc["frames"][1]["file_path"] = "images/b.jpg"
    (d / "transforms.json").write_text(json.dumps(doc))
    capfd.readouterr()
    msg = _one_line(d, r"b.jpg: damaged JPEG image \(libjpeg: ", capfd=capfd)
    assert "Corrupt JPEG data" in msg


def test_truncated_jpeg(tmp_path, capfd):
    d = _dataset(tmp_path)
    ok, enc = cv2.imencode(".jpg", np.zeros((H, W, 3), np.uint8))
    (d / "images" / "b.jpg").write_bytes(enc.tobytes()[: len(enc) // 2])
    doc = json.loads((d / "transforms.json").read_text())
    doc["frames"][1]["file_path"] = "images/b.jpg"
    (d / "transforms.json").write_text(json.dumps(doc))
    capfd.readouterr()
    _one_line(d, r"b.jpg: (unreadable|damaged JPEG) image", capfd=capfd)


@pytest.mark.parametrize("text", ["0", "-2", "half", "1.5"])
def test_downscale_that_is_not_a_whole_factor(text):
    from geoweather.io.dataset import parse_downscale

    with pytest.raises(ConfigError, match="--downscale: a whole number >= 1 or 'auto'"):
        parse_downscale(text)


def test_downscaled_dataset_has_matching_cameras(tmp_path):
    ds = load_dataset(_dataset(tmp_path), downscale=2, cache=tmp_path / "cache")
    assert ds.downscale == 2 and ds.images.codes[0].shape == (6, 8, 3)
    assert (ds.cameras[0].fx, ds.cameras[0].cx, ds.cameras[0].width) == (10.0, 4.0, 8)


def test_a_downscale_that_leaves_images_of_a_few_pixels_is_refused_with_the_most_it_may_be():
    from geoweather.io.dataset import downscale_factor

    with pytest.raises(ConfigError, match=r"downscale: 1000000000 shrinks the 48x32 images under 2 px a side; at most 16 here"):
        downscale_factor(10**9, 48, 32)  # trained on 1 x 1 images before
    assert downscale_factor(4, 48, 32) == 4 and downscale_factor(1, 4, 4) == 1


def test_an_image_whose_header_claims_a_giant_size_is_one_line(tmp_path):
    import struct
    import zlib

    from geoweather.io.images import decode_file

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))

    p = tmp_path / "big.png"  # IHDR says 100000 x 100000: OpenCV's size assertion was a cv2.error traceback
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0))
                  + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))
    with pytest.raises(ConfigError, match="big.png: unreadable image"):
        decode_file(p, what="image")


def test_downscale_given_as_a_number_is_that_factor_not_checked_against_a_1x1_image():
    """parse_downscale(2) was checked against a 1 x 1 image and refused: a resumed run passes the
    stored factor as an int."""
    from geoweather.io.dataset import parse_downscale

    assert parse_downscale(2) == 2 and parse_downscale(np.int64(4)) == 4 and parse_downscale("auto") == "auto"
    for bad in (0, -1, True):
        with pytest.raises(ConfigError, match="--downscale"):
            parse_downscale(bad)
