"""Undistortion at load, against OpenCV's own projection (cv2.projectPoints)."""
import json

import cv2
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.io.dataset import downscale_factor, load_transforms
from geoweather.io.undistort import Distortion, distort_points, undistorter

W, H = 80, 60
CASES = {
    # The fox's own lens (instant-ngp's published capture) plus a k3 term.
    "OPENCV": (Camera(70.0, 69.5, 41.3, 29.2, W, H, np.eye(4)), Distortion("OPENCV", (0.0578, -0.0805, -0.00098, 0.000156, 0.01))),
    "OPENCV_FISHEYE": (Camera(40.0, 40.5, 39.6, 30.4, W, H, np.eye(4)), Distortion("OPENCV_FISHEYE", (0.1, -0.02, 0.005, -0.001))),
}


def _pinhole_rays(u):
    """Camera-space points on the rays through every output pixel centre of the new pinhole."""
    w, h = u.size
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return np.stack([(px - u.cx) / u.fx, (py - u.cy) / u.fy, np.ones_like(px)], -1).reshape(-1, 3)


@pytest.mark.parametrize("model", CASES)
def test_remap_agrees_with_opencv_projection(model):
    """Each pinhole pixel centre samples the distorted photo where cv2.projectPoints puts its ray."""
    cam, dist = CASES[model]
    u = undistorter(cam, dist)
    want = distort_points(_pinhole_rays(u), cam, dist)  # +0.5 convention
    got = np.stack([u.map_x.ravel(), u.map_y.ravel()], -1) + 0.5  # OpenCV's integer centres -> +0.5
    assert np.abs(got - want).max() < 0.05


@pytest.mark.parametrize("model", CASES)
def test_crop_keeps_only_pixels_that_saw_the_scene(model):
    cam, dist = CASES[model]
    u = undistorter(cam, dist)
    w, h = u.size
    assert 0.5 * W < w <= W and 0.5 * H < h <= H  # cropped, not collapsed
    src = np.stack([u.map_x, u.map_y], -1)
    assert (src >= -0.5).all() and (src[..., 0] <= W - 0.5).all() and (src[..., 1] <= H - 0.5).all()


def _pattern(x, y):
    """A smooth test image over normalised pinhole coordinates, in [0.1, 0.9]."""
    return 0.5 + 0.4 * np.sin(3 * x + 0.5) * np.cos(2 * y - 0.3)


def _distorted_photo(cam, dist):
    """(H, W) the pattern as the distorted lens images it: each photo pixel shows the pattern at
    its undistorted coordinates (inverted by OpenCV, iterated to convergence)."""
    px, py = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))  # OpenCV centres
    pts = np.stack([px.ravel(), py.ravel()], -1).reshape(-1, 1, 2)
    K = np.array([[cam.fx, 0, cam.cx - 0.5], [0, cam.fy, cam.cy - 0.5], [0, 0, 1]])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    if dist.model == "OPENCV":
        n = cv2.undistortPoints(pts, K, np.asarray(dist.coeffs), R=None, P=None, criteria=crit)
    else:
        n = cv2.fisheye.undistortPoints(pts, K, np.asarray(dist.coeffs).reshape(4, 1), criteria=crit)
    n = n.reshape(H, W, 2)
    return _pattern(n[..., 0], n[..., 1])


@pytest.mark.parametrize("model", CASES)
def test_loaded_image_is_the_pinhole_view(model, tmp_path):
    """End to end: a distorted 16-bit photo in a transforms.json comes back as the pinhole image of
    the same pattern (bilinear resampling error of this smooth pattern: < 1e-3; a 0.1 px shift
    would be ~2e-3), with the new pinhole intrinsics, cached in the given cache folder."""
    cam, dist = CASES[model]
    photo = np.round(_distorted_photo(cam, dist) * 65535).astype(np.uint16)
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.repeat(photo[..., None], 3, -1))
    keys = dict(zip(("k1", "k2", "p1", "p2", "k3"), dist.coeffs)) if model == "OPENCV" else dict(zip(("k1", "k2", "k3", "k4"), dist.coeffs))
    doc = {"camera_model": model, "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx, "cy": cam.cy, "w": W, "h": H, **keys,
           "frames": [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist()},
                      {"file_path": "images/a.png", "transform_matrix": (np.eye(4) + np.eye(4, k=3) * 0.5).tolist()}]}
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    ds = load_transforms(tmp_path, cache=tmp_path / "cache")
    u = undistorter(cam, dist)
    pin = ds.cameras[0]
    assert (pin.fx, pin.fy, pin.cx, pin.cy, pin.width, pin.height) == (u.fx, u.fy, u.cx, u.cy, *u.size)
    codes = ds.images.codes[0][..., 0].astype(np.float64) / 65535
    rays = _pinhole_rays(u).reshape(pin.height, pin.width, 3)
    want = _pattern(rays[..., 0], rays[..., 1])
    assert np.abs(codes - want)[1:-1, 1:-1].max() < 1e-3
    assert len(list((tmp_path / "cache" / "images").glob("*.png"))) == 1  # both frames share one file
    again = load_transforms(tmp_path, cache=tmp_path / "cache")  # from the cache, identical
    np.testing.assert_array_equal(again.images.codes[0], ds.images.codes[0])


def test_downscale_auto_is_nerfstudios_power_of_two():
    assert downscale_factor("auto", 1080, 1920) == 2
    assert downscale_factor("auto", 1600, 900) == 1
    assert downscale_factor("auto", 4000, 3000) == 4
    assert downscale_factor(3, 10, 10) == 3
