"""Posed-image datasets: nerfstudio `transforms.json` or a COLMAP model beside an image folder.

Images are decoded from sRGB to linear float32 at load; nerfstudio poses (OpenGL camera axes)
are turned into OpenCV axes by right-multiplying with `OPENCV_TO_OPENGL`. Every bad input fails
with one line naming the file: a missing or unreadable image, an image whose size disagrees with
the intrinsics, a non-finite or degenerate pose, an empty dataset.

transforms.json keys read (nerfstudio's, https://docs.nerf.studio/quickstart/data_conventions.html):
  fl_x, fl_y, cx, cy, w, h           intrinsics, top level or per frame (per frame wins)
  camera_model, k1..k4, p1, p2       only undistorted pinholes (non-zero distortion is an error)
  frames[].file_path                 image, relative to the json's folder
  frames[].transform_matrix          camera-to-world, OpenGL axes (x right, y up, z back)
  frames[].depth_file_path           optional z-depth: .npy in metres, or 16-bit PNG scaled by
  depth_unit_scale_factor            (top level, default 1e-3: millimetres)
  frames[].mask_path                 optional, non-zero = use the pixel
  frames[].semantics_file_path       optional (geoweather's key, as `geoweather gen` writes it; also
                                     read as semantics_path): class ids of conventions.LABELS as a
                                     single-channel PNG or .npy; 255 / negative = unlabelled
  train_filenames, val_filenames, test_filenames   optional split, by file_path
  aabb                               optional (geoweather's key) [[xmin, ymin, zmin], [xmax, ...]]
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..config import ConfigError, check_finite
from ..conventions import OPENCV_TO_OPENGL, srgb_to_linear
from . import colmap

# A rotation whose columns are off orthonormal by more than this is a degenerate pose (a scaled
# or sheared matrix would bend every ray).
ORTHONORMAL_TOL = 1e-3
# Class id meaning "no label" in semantics images (uint8 PNGs cannot store -1).
UNLABELLED_PNG = 255


@dataclass(frozen=True)
class PosedImages:
    """N posed images with optional per-pixel depth, semantics and masks.

    images[i]: (H_i, W_i, 3) float32 linear RGB; depths[i]: (H_i, W_i) float32 z-depth in metres,
    +inf for sky, NaN where unknown; semantics[i]: (H_i, W_i) int16 class ids, -1 unlabelled; masks[i]: (H_i, W_i)
    bool, True = use the pixel. Each optional tuple is None when the dataset has none of it.
    Depth is +inf where nothing is there (sky).
    """

    cameras: tuple[Camera, ...]
    images: tuple[np.ndarray, ...]
    paths: tuple[Path, ...]
    depths: tuple[np.ndarray, ...] | None = None
    semantics: tuple[np.ndarray, ...] | None = None
    masks: tuple[np.ndarray, ...] | None = None
    split: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Named subsets ('train', 'val', 'test') of image indices, when the dataset names them."""
    aabb: np.ndarray | None = None
    """(2, 3) world box of the scene, when the dataset gives one."""

    def __len__(self) -> int:
        return len(self.cameras)


# --- image files ---------------------------------------------------------------------------------
def _imread(path: Path, *, what: str, flags=None) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise ConfigError(f"{path}: no such {what}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if flags is None else flags)
    if img is None:
        raise ConfigError(f"{path}: unreadable {what}")
    return img


def read_rgb_linear(path: str | Path) -> np.ndarray:
    """An 8- or 16-bit sRGB image file -> (H, W, 3) float32 linear RGB (alpha dropped)."""
    import cv2

    path = Path(path)
    img = _imread(path, what="image")
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    else:
        raise ConfigError(f"{path}: unsupported image type {img.dtype} (8- or 16-bit expected)")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return srgb_to_linear(img.astype(np.float32) / scale)


def read_depth(path: Path, *, scale: float) -> np.ndarray:
    """z-depth in metres (H, W) float32: +inf where the file says sky (inf), NaN where unknown
    (0, negative or NaN in the file)."""
    if path.suffix == ".npy":
        if not path.is_file():
            raise ConfigError(f"{path}: no such depth file")
        try:
            d = np.load(path).astype(np.float32)
        except (OSError, ValueError) as e:
            raise ConfigError(f"{path}: unreadable depth file ({e})") from None
    else:
        d = _imread(path, what="depth image").astype(np.float32) * scale
    if d.ndim == 3:
        d = d[..., 0]
    return np.where(np.isposinf(d) | (np.isfinite(d) & (d > 0)), d, np.nan).astype(np.float32)


def read_semantics(path: Path) -> np.ndarray:
    """Class ids (H, W) int16, -1 where unlabelled."""
    if path.suffix == ".npy":
        if not path.is_file():
            raise ConfigError(f"{path}: no such semantics file")
        s = np.load(path)
    else:
        s = _imread(path, what="semantics image")
        if s.ndim == 3:
            s = s[..., 0]
        s = np.where(s == UNLABELLED_PNG, -1, s.astype(np.int32))
    return np.where(s < 0, -1, s).astype(np.int16)


def read_mask(path: Path) -> np.ndarray:
    m = _imread(path, what="mask")
    if m.ndim == 3:
        m = m[..., 0]
    return m > 0


def _check_size(arr: np.ndarray, camera: Camera, path: Path, what: str) -> None:
    h, w = arr.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise ConfigError(f"{path}: {what} is {w}x{h} but the intrinsics say {camera.width}x{camera.height}")


# --- nerfstudio ------------------------------------------------------------------------------------
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def _intrinsic(frame: dict, meta: dict, key: str, where: str, default=None):
    v = frame.get(key, meta.get(key, default))
    if v is None:
        raise ConfigError(f"{where}: missing intrinsic {key!r}")
    return check_finite(f"{where}: intrinsic {key!r}", v)


def _pose_opencv(matrix, where: str) -> np.ndarray:
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: transform_matrix is not a matrix of numbers") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4):
        raise ConfigError(f"{where}: transform_matrix must be 4x4, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ConfigError(f"{where}: non-finite pose in transform_matrix")
    R = m[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > ORTHONORMAL_TOL or np.linalg.det(R) < 0:
        raise ConfigError(f"{where}: degenerate pose (rotation not orthonormal or mirrored)")
    return m @ OPENCV_TO_OPENGL


def load_transforms(path: str | Path) -> PosedImages:
    """Load a nerfstudio transforms.json (or the folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "transforms.json"
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: unreadable transforms.json ({e})") from None
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ConfigError(f"{path}: empty dataset (no frames)")
    root = path.parent
    depth_scale = float(meta.get("depth_unit_scale_factor", 1e-3))
    cams, imgs, paths, depths, sems, masks = [], [], [], [], [], []
    for n, fr in enumerate(frames):
        where = f"{path} frame {n}"
        if "file_path" not in fr or "transform_matrix" not in fr:
            raise ConfigError(f"{where}: needs file_path and transform_matrix")
        for k in _DISTORTION_KEYS:
            if abs(float(fr.get(k, meta.get(k, 0.0)))) > 0:
                raise ConfigError(f"{where}: non-zero distortion {k}; undistort the images first")
        img_path = root / fr["file_path"]
        rgb = read_rgb_linear(img_path)
        H, W = rgb.shape[:2]
        w = int(_intrinsic(fr, meta, "w", where, default=W))
        h = int(_intrinsic(fr, meta, "h", where, default=H))
        fx = _intrinsic(fr, meta, "fl_x", where)
        fy = _intrinsic(fr, meta, "fl_y", where, default=fx)
        cx = _intrinsic(fr, meta, "cx", where, default=w / 2)
        cy = _intrinsic(fr, meta, "cy", where, default=h / 2)
        try:
            cam = Camera(fx, fy, cx, cy, w, h, _pose_opencv(fr["transform_matrix"], where))
        except ConfigError as e:
            if str(e).startswith(where):
                raise
            raise ConfigError(f"{where}: {e}") from None
        _check_size(rgb, cam, img_path, "image")
        cams.append(cam)
        imgs.append(rgb)
        paths.append(img_path)
        if "semantics_path" in fr and "semantics_file_path" not in fr:
            fr = {**fr, "semantics_file_path": fr["semantics_path"]}
        for key, reader, out, what in (
            ("depth_file_path", lambda p: read_depth(p, scale=depth_scale), depths, "depth"),
            ("semantics_file_path", read_semantics, sems, "semantics"),
            ("mask_path", read_mask, masks, "mask"),
        ):
            if key in fr:
                p = root / fr[key]
                arr = reader(p)
                _check_size(arr, cam, p, what)
                out.append(arr)
            elif out:
                raise ConfigError(f"{where}: has no {key} though earlier frames do")
        for out, key in ((depths, "depth_file_path"), (sems, "semantics_file_path"), (masks, "mask_path")):
            if out and len(out) != n + 1:
                raise ConfigError(f"{where}: has {key} though earlier frames do not")
    split = {}
    index = {fr["file_path"]: i for i, fr in enumerate(frames)}
    for name in ("train", "val", "test"):
        names = meta.get(f"{name}_filenames")
        if names is not None:
            try:
                split[name] = tuple(index[f] for f in names)
            except KeyError as e:
                raise ConfigError(f"{path}: {name}_filenames names {e.args[0]!r}, which is no frame") from None
    aabb = None
    if "aabb" in meta:
        aabb = np.asarray(meta["aabb"], dtype=np.float64)
        if aabb.shape != (2, 3) or not np.isfinite(aabb).all() or not (aabb[1] > aabb[0]).all():
            raise ConfigError(f"{path}: aabb must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with min < max")
    return PosedImages(
        tuple(cams),
        tuple(imgs),
        tuple(paths),
        tuple(depths) or None,
        tuple(sems) or None,
        tuple(masks) or None,
        split,
        aabb,
    )


# --- COLMAP ----------------------------------------------------------------------------------------
def load_colmap(root: str | Path, *, images: str = "images") -> PosedImages:
    """A COLMAP model under `root` (root, root/sparse/0 or root/sparse) with images in root/images."""
    root = Path(root)
    model = colmap.read_model(root)
    imgs, paths = [], []
    for name, cam in zip(model.names, model.cameras):
        p = root / images / name
        rgb = read_rgb_linear(p)
        _check_size(rgb, cam, p, "image")
        imgs.append(rgb)
        paths.append(p)
    return PosedImages(model.cameras, tuple(imgs), tuple(paths))


def load_dataset(path: str | Path) -> PosedImages:
    """transforms.json (a file or a folder holding one) or a COLMAP folder."""
    path = Path(path)
    if path.is_file() or (path / "transforms.json").is_file():
        return load_transforms(path)
    if path.is_dir() and colmap.find_model(path) is not None:
        return load_colmap(path)
    raise ConfigError(f"{path}: no dataset (neither transforms.json nor a COLMAP model)")
