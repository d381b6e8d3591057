"""Lens distortion removed once, at load: distorted photo -> pinhole image and its intrinsics.

Two models, OpenCV's own (https://docs.opencv.org/4.x/d9/d0c/group__calib3d.html):
  OPENCV          x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + tangential (p1, p2); what COLMAP calls
                  SIMPLE_RADIAL (k1), RADIAL (k1, k2), OPENCV (k1, k2, p1, p2) and FULL_OPENCV
                  (k1 .. k6, rational) are all this model with the other coefficients zero.
  OPENCV_FISHEYE  theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8);
                  COLMAP's SIMPLE_RADIAL_FISHEYE / RADIAL_FISHEYE are its k1 / k1, k2 cases.
The new pinhole keeps the pixel grid's size and is then cropped to the pixels that saw the scene
(no black corners): `getOptimalNewCameraMatrix(alpha=0)` and its valid box for OPENCV,
`fisheye.estimateNewCameraMatrixForUndistortRectify(balance=0)` and a trimmed box for the fisheye.
Pixel centres at +0.5 (conventions.PIXEL_CENTER) map to OpenCV's integer pixel coordinates by a
half-pixel shift, applied on both sides of every call here.

Undistorted (and downscaled) images are cached as PNG, keyed by the source file's bytes and every
parameter, written atomically: next to the dataset when that folder is writable, else under
`cache_dir()` ($GEOWEATHER_CACHE, else $XDG_CACHE_HOME/geoweather, else ~/.cache/geoweather).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..config import ConfigError

MODELS = ("OPENCV", "OPENCV_FISHEYE")
CACHE_VERSION = 1
"""Bump when the undistortion or downscaling changes what a cached image holds."""
CACHE_FOLDER = ".geoweather_cache"


@dataclass(frozen=True)
class Distortion:
    """A lens model and its coefficients.

    OPENCV: coeffs = (k1, k2, p1, p2, k3, k4, k5, k6), OpenCV's order (k4..k6 the rational
    denominator). OPENCV_FISHEYE: coeffs = (k1, k2, k3, k4)."""

    model: str
    coeffs: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(f"distortion model {self.model!r}: one of {', '.join(MODELS)}")
        n = 8 if self.model == "OPENCV" else 4
        c = tuple(float(v) for v in self.coeffs) + (0.0,) * (n - len(self.coeffs))
        if len(c) != n or not all(np.isfinite(c)):
            raise ConfigError(f"distortion {self.model}: {n} finite coefficients expected, got {self.coeffs}")
        object.__setattr__(self, "coeffs", c)

    @property
    def is_identity(self) -> bool:
        return not any(self.coeffs)

    def key(self) -> list:
        return [self.model, *self.coeffs]


def _K(cam: Camera) -> np.ndarray:
    # OpenCV puts pixel centres at integers; geoweather at +0.5: cx_opencv = cx - 0.5.
    return np.array([[cam.fx, 0, cam.cx - 0.5], [0, cam.fy, cam.cy - 0.5], [0, 0, 1]], np.float64)


@dataclass(frozen=True)
class Undistorter:
    """The remap from a distorted camera to its pinhole, and the pinhole (before any pose)."""

    map_x: np.ndarray  # (H', W') float32, source x (OpenCV pixel coordinates) of each output pixel
    map_y: np.ndarray  # (H', W') float32
    fx: float
    fy: float
    cx: float  # geoweather convention (pixel centres at +0.5)
    cy: float

    @property
    def size(self) -> tuple[int, int]:
        return self.map_x.shape[1], self.map_x.shape[0]

    def camera(self, c2w: np.ndarray) -> Camera:
        w, h = self.size
        return Camera(self.fx, self.fy, self.cx, self.cy, w, h, c2w)

    def apply(self, image: np.ndarray) -> np.ndarray:
        """(H, W, C) distorted image -> (H', W', C) pinhole image, same dtype (bilinear)."""
        import cv2

        # Float maps, not convertMaps' fixed point: that was 15 % faster but up to 7 codes off.
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _trim_to_valid(valid: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of a box inside `valid` (H, W) bool, found by peeling off the border row or
    column with the most invalid pixels until none is left. Exact for the convex-ish valid regions
    undistortion makes (a barrel or pincushion outline)."""
    y0, x0, (y1, x1) = 0, 0, valid.shape
    while y1 > y0 and x1 > x0:
        box = valid[y0:y1, x0:x1]
        bad = {"top": (~box[0]).sum(), "bottom": (~box[-1]).sum(), "left": (~box[:, 0]).sum(), "right": (~box[:, -1]).sum()}
        side = max(bad, key=bad.get)
        if bad[side] == 0:
            return x0, y0, x1, y1
        if side == "top":
            y0 += 1
        elif side == "bottom":
            y1 -= 1
        elif side == "left":
            x0 += 1
        else:
            x1 -= 1
    raise ConfigError("distortion: no pixel of the undistorted image sees the scene (coefficients implausible)")


@lru_cache(maxsize=16)
def _undistorter(fx, fy, cx, cy, width, height, model, coeffs) -> Undistorter:
    import cv2

    cam = Camera(fx, fy, cx, cy, width, height, np.eye(4))
    K, size = _K(cam), (width, height)
    if model == "OPENCV":
        D = np.asarray(coeffs, np.float64)
        newK, roi = cv2.getOptimalNewCameraMatrix(K, D, size, 0.0, size)
        mx, my = cv2.initUndistortRectifyMap(K, D, None, newK, size, cv2.CV_32FC1)
    else:
        D = np.asarray(coeffs, np.float64).reshape(4, 1)
        newK = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, D, size, np.eye(3), balance=0.0)
        mx, my = cv2.fisheye.initUndistortRectifyMap(K, D, np.eye(3), newK, size, cv2.CV_32FC1)
    # Crop to the output pixels whose source lies inside the photo (alpha=0 / balance=0 already
    # zoom in so that almost all do; the trim removes the last slivers at the corners).
    valid = np.isfinite(mx) & np.isfinite(my) & (mx >= -0.5) & (mx <= width - 0.5) & (my >= -0.5) & (my <= height - 0.5)
    x0, y0, x1, y1 = _trim_to_valid(valid)
    mx, my = np.ascontiguousarray(mx[y0:y1, x0:x1]), np.ascontiguousarray(my[y0:y1, x0:x1])
    return Undistorter(
        mx, my, float(newK[0, 0]), float(newK[1, 1]), float(newK[0, 2]) + 0.5 - x0, float(newK[1, 2]) + 0.5 - y0,
    )


def undistorter(camera: Camera, distortion: Distortion) -> Undistorter:
    """The remap and pinhole for a distorted camera (cached per intrinsics: a capture's frames
    usually share one)."""
    return _undistorter(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height,
                        distortion.model, distortion.coeffs)


def distort_points(points_cam: np.ndarray, camera: Camera, distortion: Distortion) -> np.ndarray:
    """Camera-space points (N, 3), z > 0 -> pixel coordinates (N, 2) in the distorted photo
    (geoweather's +0.5 convention), by OpenCV's own projection (projectPoints)."""
    import cv2

    K, zero = _K(camera), np.zeros(3)
    p = np.asarray(points_cam, np.float64).reshape(-1, 1, 3)
    if distortion.model == "OPENCV":
        uv, _ = cv2.projectPoints(p, zero, zero, K, np.asarray(distortion.coeffs))
    else:
        uv, _ = cv2.fisheye.projectPoints(p, zero, zero, K, np.asarray(distortion.coeffs).reshape(4, 1))
    return uv.reshape(-1, 2) + 0.5


# --- the cache ------------------------------------------------------------------------------------
def cache_dir() -> Path:
    env = os.environ.get("GEOWEATHER_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "geoweather"


def _writable(folder: Path) -> bool:
    """Writable for us, and not marked read-only: root passes `os.access` on any folder, so the
    mode's write bits are checked too (a dataset shipped as r-x is left untouched)."""
    try:
        mode = folder.stat().st_mode
    except OSError:
        return False
    return folder.is_dir() and bool(mode & 0o222) and os.access(folder, os.W_OK | os.X_OK)


def cache_root(dataset_root: Path) -> Path:
    """Where the dataset's derived images go: beside it if writable, else the user cache."""
    return dataset_root / CACHE_FOLDER if _writable(dataset_root) else cache_dir()


def cache_key(source: Path, params: dict) -> str:
    """Content of the source file plus every parameter that shapes the result."""
    try:
        h = hashlib.sha1(source.read_bytes())
    except OSError as e:
        raise ConfigError(f"{source}: cannot read image ({e.strerror or e})") from None
    h.update(json.dumps({"v": CACHE_VERSION, **params}, sort_keys=True).encode())
    return h.hexdigest()[:24]


def _write_cache_file(path: Path, data: bytes) -> None:
    """Temporary file, then rename: a reader never sees half a file. No fsync (unlike
    `atomic.atomic_write_bytes`, which costs 40 ms a file here): a cache entry lost or cut short by
    a crash fails to decode and is remade."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def cached_png(root: Path, key: str, make) -> np.ndarray:
    """The cached (H, W, 3) RGB codes under `key`, or `make()`'s, written to the cache atomically.
    A cache that cannot be written (read-only, full) only costs the time to remake the image."""
    import cv2

    path = root / "images" / f"{key}.png"
    if path.is_file():
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is not None and img.ndim == 3:
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    img = make()
    ok, enc = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if ok:
        try:
            _write_cache_file(path, enc.tobytes())
        except OSError:
            pass  # no cache this time; the image itself is right
    return img
