"""COLMAP sparse models (`cameras` and `images`, text or binary) as OpenCV-axes `Camera`s, and
their triangulated points (`points3D`: what the cameras saw, in the same world frame).

COLMAP stores world-to-camera poses (qvec = (w, x, y, z), tvec) whose camera axes are already
OpenCV's (x right, y down, z forward), and pixel coordinates whose origin is the upper-left
corner of the upper-left pixel, so pixel centres sit at +0.5 as in `conventions`. The camera-to-
world matrix is the inverse of [R | t]; nothing else changes. Distorted models are returned with
their `undistort.Distortion` (undistorted at load by `io.dataset`): SIMPLE_RADIAL, RADIAL, OPENCV and
FULL_OPENCV are OpenCV's (rational) lens model, OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE and
RADIAL_FISHEYE OpenCV's fisheye (colmap/src/colmap/sensor/models.h has the same equations). FOV and
THIN_PRISM_FISHEYE are refused with a line naming the cameras file.

Format: https://colmap.github.io/format.html (text) and colmap/src/colmap/scene/reconstruction_io.cc
(binary, little-endian).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..config import ConfigError
from .lfs import check_not_lfs_pointer
from .undistort import Distortion

# model id -> (name, number of parameters), as in colmap/src/colmap/sensor/models.h
CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
}
MODEL_IDS = {name: i for i, (name, _) in CAMERA_MODELS.items()}
# Supported models: name -> ((fx, fy, cx, cy) as indices into params (fy = fx for the single-focal
# models), OpenCV lens model, and where each of its coefficients comes from (index or 0.0)).
_MODELS = {
    "SIMPLE_PINHOLE": ((0, 0, 1, 2), None, ()),
    "PINHOLE": ((0, 1, 2, 3), None, ()),
    "SIMPLE_RADIAL": ((0, 0, 1, 2), "OPENCV", (3,)),
    "RADIAL": ((0, 0, 1, 2), "OPENCV", (3, 4)),
    "OPENCV": ((0, 1, 2, 3), "OPENCV", (4, 5, 6, 7)),  # k1 k2 p1 p2
    "FULL_OPENCV": ((0, 1, 2, 3), "OPENCV", (4, 5, 6, 7, 8, 9, 10, 11)),  # k1 k2 p1 p2 k3 k4 k5 k6
    "OPENCV_FISHEYE": ((0, 1, 2, 3), "OPENCV_FISHEYE", (4, 5, 6, 7)),
    "SIMPLE_RADIAL_FISHEYE": ((0, 0, 1, 2), "OPENCV_FISHEYE", (3,)),
    "RADIAL_FISHEYE": ((0, 0, 1, 2), "OPENCV_FISHEYE", (3, 4)),
}


@dataclass(frozen=True)
class ColmapCamera:
    """One entry of `cameras`: an intrinsics model shared by images."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class ColmapImage:
    """One entry of `images`: a registered image's world-to-camera pose."""

    image_id: int
    qvec: tuple[float, float, float, float]  # (w, x, y, z), world-to-camera rotation
    tvec: tuple[float, float, float]  # world-to-camera translation
    camera_id: int
    name: str


# --- rotations ---------------------------------------------------------------------------------
def qvec_to_rotmat(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> (3, 3) rotation (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    cands = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(cands))
    if k == 0:
        w = 0.5 * np.sqrt(1 + tr)
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
        v = 0.5 * np.sqrt(1 + R[i, i] - R[j, j] - R[l, l])
        q = np.zeros(4)
        q[1 + i] = v
        q[1 + j] = (R[j, i] + R[i, j]) / (4 * v)
        q[1 + l] = (R[l, i] + R[i, l]) / (4 * v)
        q[0] = (R[l, j] - R[j, l]) / (4 * v)
    q = np.asarray(q)
    return q if q[0] >= 0 else -q


# --- reading -----------------------------------------------------------------------------------
def _read_text(path: Path) -> str:
    check_not_lfs_pointer(path, "COLMAP model file")
    try:
        return path.read_bytes().decode("utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
    except UnicodeDecodeError as e:
        line = path.read_bytes()[: e.start].count(b"\n") + 1
        raise ConfigError(f"{path}:{line}: not UTF-8 text (byte {e.start}); is it a COLMAP text model?") from None


def _data_lines(path: Path):
    text = _read_text(path)
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield n, s


def read_cameras_text(path: str | Path) -> dict[int, ColmapCamera]:
    path = Path(path)
    out = {}
    for n, line in _data_lines(path):
        f = line.split()
        try:
            cam = ColmapCamera(int(f[0]), f[1], int(f[2]), int(f[3]), tuple(float(v) for v in f[4:]))
        except (IndexError, ValueError):
            raise ConfigError(f"{path}:{n}: malformed camera line") from None
        if cam.model not in MODEL_IDS:
            raise ConfigError(f"{path}:{n}: unknown camera model {cam.model!r}")
        if len(cam.params) != CAMERA_MODELS[MODEL_IDS[cam.model]][1]:
            raise ConfigError(f"{path}:{n}: {cam.model} takes {CAMERA_MODELS[MODEL_IDS[cam.model]][1]} parameters")
        out[cam.camera_id] = cam
    return out


def read_images_text(path: str | Path) -> dict[int, ColmapImage]:
    """images.txt: two lines per image; the second (2D points) may be empty and is skipped."""
    path = Path(path)
    lines = _read_text(path).splitlines()
    out = {}
    n = 0
    while n < len(lines):
        s = lines[n].strip()
        n += 1
        if not s or s.startswith("#"):
            continue
        f = s.split(maxsplit=9)
        try:
            img = ColmapImage(
                int(f[0]), tuple(float(v) for v in f[1:5]), tuple(float(v) for v in f[5:8]), int(f[8]), f[9]
            )
        except (IndexError, ValueError):
            raise ConfigError(f"{path}:{n}: malformed image line") from None
        out[img.image_id] = img
        n += 1  # the POINTS2D line that follows every image line
    return out


class _Reader:
    def __init__(self, path: Path):
        self.path = path
        try:
            self.data = path.read_bytes()
        except OSError as e:
            raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
        check_not_lfs_pointer(path, "COLMAP model file")
        self.pos = 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)  # little-endian, no alignment padding
        if self.pos + size > len(self.data):
            raise ConfigError(f"{self.path}: truncated at byte {self.pos}")
        v = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return v

    def skip(self, n: int) -> None:
        if self.pos + n > len(self.data):
            raise ConfigError(f"{self.path}: truncated at byte {self.pos}")
        self.pos += n

    def cstring(self) -> str:
        end = self.data.find(b"\x00", self.pos)
        if end < 0:
            raise ConfigError(f"{self.path}: unterminated image name at byte {self.pos}")
        try:
            s = self.data[self.pos : end].decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(f"{self.path}: image name at byte {self.pos} is not UTF-8") from None
        self.pos = end + 1
        return s


def read_cameras_binary(path: str | Path) -> dict[int, ColmapCamera]:
    r = _Reader(Path(path))
    (count,) = r.read("Q")
    out = {}
    for _ in range(count):
        cam_id, model_id, w, h = r.read("iiQQ")
        if model_id not in CAMERA_MODELS:
            raise ConfigError(f"{path}: unknown camera model id {model_id}")
        name, n_params = CAMERA_MODELS[model_id]
        out[cam_id] = ColmapCamera(cam_id, name, w, h, r.read("d" * n_params))
    return out


def read_images_binary(path: str | Path) -> dict[int, ColmapImage]:
    r = _Reader(Path(path))
    (count,) = r.read("Q")
    out = {}
    for _ in range(count):
        image_id, qw, qx, qy, qz, tx, ty, tz, cam_id = r.read("idddddddi")
        name = r.cstring()
        (n_points,) = r.read("Q")
        r.skip(n_points * 24)  # (x, y) double and point3D id int64 per observation
        out[image_id] = ColmapImage(image_id, (qw, qx, qy, qz), (tx, ty, tz), cam_id, name)
    return out


def read_points3d_binary(path: str | Path) -> np.ndarray:
    """(N, 3) float64 xyz of a binary points3D file (colour, error and tracks skipped). Each record
    is id (uint64), xyz (3 double), rgb (3 uint8), error (double), the track's length (uint64) and
    its (image id, point2D index) int32 pairs: one pass finds the records, one gather reads xyz."""
    r = _Reader(Path(path))
    (count,) = r.read("Q")
    if count > len(r.data) // 51:  # 51 bytes a point at least: a count past that is a corrupt file
        raise ConfigError(f"{path}: states {count} points, more than its {len(r.data)} bytes hold")
    starts = np.empty(count, np.int64)
    data, pos, unpack = r.data, r.pos, struct.Struct("<Q").unpack_from
    for k in range(count):
        if pos + 51 > len(data):
            raise ConfigError(f"{path}: truncated at byte {pos}")
        starts[k] = pos
        pos += 51 + 8 * unpack(data, pos + 43)[0]
    if pos > len(data):
        raise ConfigError(f"{path}: truncated at byte {len(data)}")
    if count == 0:  # a model with no triangulated points (8 bytes: shorter than one window)
        return np.zeros((0, 3))
    # Rows of a 24-byte sliding view (no copy) gathered by a (count,) index: 24 bytes a point, not
    # the 192 of a (count, 24) int64 index (final read A5: ~1 GB at 5 M points).
    windows = np.lib.stride_tricks.sliding_window_view(np.frombuffer(data, np.uint8), 24)
    return windows[starts + 8].view("<f8").reshape(count, 3).astype(np.float64)


def read_points3d_text(path: str | Path) -> np.ndarray:
    """(N, 3) float64 xyz of a text points3D file (POINT3D_ID X Y Z R G B ERROR TRACK[])."""
    path = Path(path)
    out = []
    for n, line in _data_lines(path):
        parts = line.split()
        try:
            xyz = [float(v) for v in parts[1:4]] if len(parts) >= 4 else None
        except ValueError:
            xyz = None
        if xyz is None:  # too short, or not numbers: one message for both (final read A9)
            raise ConfigError(f"{path}:{n}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got {line[:60]!r}")
        out.append(xyz)
    return np.asarray(out, np.float64).reshape(-1, 3)


def find_model(root: str | Path) -> tuple[Path, str] | None:
    """The folder holding cameras/images under `root` (itself, sparse/0 or sparse) and its format."""
    root = Path(root)
    for d in (root, root / "sparse" / "0", root / "sparse"):
        for ext in ("bin", "txt"):
            if (d / f"cameras.{ext}").is_file() and (d / f"images.{ext}").is_file():
                return d, ext
    return None


def colmap_to_camera(cam: ColmapCamera, img: ColmapImage, *, where: str, cameras_file: str = "cameras") -> tuple[Camera, Distortion | None]:
    """An OpenCV-axes `Camera` (c2w = inverse of the world-to-camera [R | t]) with the distorted
    intrinsics, and its lens distortion (None for a pinhole). `where` names the images file,
    `cameras_file` the cameras file."""
    if cam.model not in _MODELS:
        raise ConfigError(
            f"{cameras_file}: camera {cam.camera_id} uses COLMAP's {cam.model} model, which geoweather cannot "
            f"undistort (supported: {', '.join(_MODELS)}); run colmap image_undistorter and use its output")
    (ifx, ify, icx, icy), lens, coeffs = _MODELS[cam.model]
    p = cam.params
    if not np.isfinite(p).all():
        raise ConfigError(f"{cameras_file}: camera {cam.camera_id} has non-finite parameters {list(p)}")
    distortion = None
    if lens is not None:
        d = Distortion(lens, tuple(p[k] for k in coeffs))
        distortion = None if d.is_identity else d
    q, t = np.asarray(img.qvec, np.float64), np.asarray(img.tvec, np.float64)
    if not (np.isfinite(q).all() and np.isfinite(t).all()):
        raise ConfigError(f"{where}: image {img.name!r} has a non-finite pose")
    if np.linalg.norm(q) < 1e-9:
        raise ConfigError(f"{where}: image {img.name!r} has a degenerate (zero) rotation quaternion")
    w2c = np.eye(4)
    w2c[:3, :3] = qvec_to_rotmat(q)
    w2c[:3, 3] = t
    try:
        camera = Camera(p[ifx], p[ify], p[icx], p[icy], cam.width, cam.height, np.linalg.inv(w2c))
    except ConfigError as e:
        raise ConfigError(f"{cameras_file}: camera {cam.camera_id} (image {img.name!r}): {e}") from None
    return camera, distortion


@dataclass(frozen=True)
class ColmapModel:
    """Registered images of a COLMAP model, sorted by name."""

    names: tuple[str, ...]
    cameras: tuple[Camera, ...]
    """Distorted intrinsics as the model states them; see `distortions`."""
    distortions: tuple[Distortion | None, ...] = ()
    points: np.ndarray | None = None
    """(N, 3) triangulated points (`points3D`, finite ones), None where the model has no points3D file."""


def read_model(root: str | Path) -> ColmapModel:
    """Read a COLMAP model under `root` (binary preferred when both exist)."""
    found = find_model(root)
    if found is None:
        raise ConfigError(f"{root}: no COLMAP model (cameras and images .bin or .txt) found")
    d, ext = found
    if ext == "bin":
        cams, imgs = read_cameras_binary(d / "cameras.bin"), read_images_binary(d / "images.bin")
    else:
        cams, imgs = read_cameras_text(d / "cameras.txt"), read_images_text(d / "images.txt")
    where, cameras_file = str(d / f"images.{ext}"), str(d / f"cameras.{ext}")
    if not imgs:
        raise ConfigError(f"{where}: no registered images")
    names, cameras, distortions = [], [], []
    for img in sorted(imgs.values(), key=lambda i: i.name):
        if img.camera_id not in cams:
            raise ConfigError(f"{where}: image {img.name!r} refers to camera {img.camera_id}, which {cameras_file} does not have")
        names.append(img.name)
        cam, dist = colmap_to_camera(cams[img.camera_id], img, where=where, cameras_file=cameras_file)
        cameras.append(cam)
        distortions.append(dist)
    points = None
    if (d / f"points3D.{ext}").is_file():
        try:
            points = (read_points3d_binary if ext == "bin" else read_points3d_text)(d / f"points3D.{ext}")
            points = points[np.isfinite(points).all(axis=1)]
        except ConfigError as e:  # only `--support-box` reads them: the cameras and images still load
            import sys

            print(f"geoweather: warning: {e}; the model's points are not used (only --support-box needs them)",
                  file=sys.stderr, flush=True)
    return ColmapModel(tuple(names), tuple(cameras), tuple(distortions), points)


# --- writing (exports and test fixtures) ------------------------------------------------------------
def camera_to_colmap(camera: Camera, camera_id: int, image_id: int, name: str) -> tuple[ColmapCamera, ColmapImage]:
    """The PINHOLE camera and image entries of an OpenCV-axes `Camera`."""
    w2c = np.linalg.inv(camera.c2w)
    cam = ColmapCamera(camera_id, "PINHOLE", camera.width, camera.height, (camera.fx, camera.fy, camera.cx, camera.cy))
    img = ColmapImage(image_id, tuple(rotmat_to_qvec(w2c[:3, :3])), tuple(w2c[:3, 3]), camera_id, name)
    return cam, img


def write_model(folder: str | Path, cameras: list[ColmapCamera], images: list[ColmapImage], *, binary: bool,
                points: np.ndarray | None = None, track_lengths=None) -> None:
    """Write cameras and images (with no 2D points) in COLMAP's text or binary format, and with
    `points` (N, 3) a points3D file of them (grey, error 0), point k's track `track_lengths[k]`
    (image id, point2D index) pairs long (default: empty tracks)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if points is not None:
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        tracks = [0] * len(pts) if track_lengths is None else [int(t) for t in track_lengths]
        if binary:
            with open(folder / "points3D.bin", "wb") as f:
                f.write(struct.pack("<Q", len(pts)))
                for k, (p, t) in enumerate(zip(pts, tracks), 1):
                    f.write(struct.pack("<QdddBBBdQ", k, *p, 128, 128, 128, 0.0, t))
                    f.write(struct.pack(f"<{2 * t}i", *[v for j in range(t) for v in ((j % 7) + 1, j)]))
        else:
            with open(folder / "points3D.txt", "w") as f:
                f.write("# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
                f.writelines(f"{k} {p[0]!r} {p[1]!r} {p[2]!r} 128 128 128 0.0"
                             + "".join(f" {(j % 7) + 1} {j}" for j in range(t)) + "\n"
                             for k, (p, t) in enumerate(zip(pts.tolist(), tracks), 1))
    if binary:
        with open(folder / "cameras.bin", "wb") as f:
            f.write(struct.pack("<Q", len(cameras)))
            for c in cameras:
                f.write(struct.pack("<iiQQ", c.camera_id, MODEL_IDS[c.model], c.width, c.height))
                f.write(struct.pack("<" + "d" * len(c.params), *c.params))
        with open(folder / "images.bin", "wb") as f:
            f.write(struct.pack("<Q", len(images)))
            for i in images:
                f.write(struct.pack("<idddddddi", i.image_id, *i.qvec, *i.tvec, i.camera_id))
                f.write(i.name.encode("utf-8") + b"\x00")
                f.write(struct.pack("<Q", 0))
        return
    with open(folder / "cameras.txt", "w") as f:
        f.write("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n")
        for c in cameras:
            f.write(f"{c.camera_id} {c.model} {c.width} {c.height} " + " ".join(repr(float(p)) for p in c.params) + "\n")
    with open(folder / "images.txt", "w") as f:
        f.write("# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n# POINTS2D[] as (X, Y, POINT3D_ID)\n")
        for i in images:
            vals = " ".join(repr(float(v)) for v in (*i.qvec, *i.tvec))
            f.write(f"{i.image_id} {vals} {i.camera_id} {i.name}\n\n")
