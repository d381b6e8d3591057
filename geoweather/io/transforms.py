"""transforms.json, nerfstudio's and instant-ngp's: the one reader and the one writer.

Cameras are OpenGL axes on disk (x right, y up, z back) and OpenCV axes in memory. Both dialects
share the keys (https://docs.nerf.studio/quickstart/data_conventions.html,
instant-ngp docs/nerf_dataset_tips.md):
  fl_x, fl_y, cx, cy, w, h           intrinsics, top level or per frame (per frame wins); fl_x / fl_y
                                     may instead come from camera_angle_x / camera_angle_y (radians)
  camera_model                       PINHOLE, OPENCV or OPENCV_FISHEYE (nerfstudio); instant-ngp
                                     says `is_fisheye: true` for the latter
  k1, k2, k3, k4, p1, p2             distortion: OPENCV reads k1, k2, k3, p1, p2 (k4, nerfstudio's
                                     r^8 term, is not OpenCV's model and is refused when non-zero);
                                     OPENCV_FISHEYE reads k1 .. k4
  frames[].file_path                 image, relative to the json's folder (instant-ngp also finds
                                     it with .png / .jpg appended)
  frames[].transform_matrix          camera-to-world, OpenGL axes; must be rigid (see RIGID_TOL)
  frames[].depth_file_path           (instant-ngp: depth_path) z-depth, .npy metres or 16-bit PNG
  depth_unit_scale_factor            (instant-ngp: integer_depth_scale) PNG code -> metres
  frames[].mask_path, frames[].semantics_file_path (or semantics_path)
  train_filenames, val_filenames, test_filenames   split, by file_path
  transforms_{train,val,test}.json   a folder holding these and no transforms.json is read as one
                                     file with that split (NeRF-synthetic's, instant-ngp's layout)
  aabb                               geoweather's scene box [[xmin, ymin, zmin], [xmax, ...]]
  aabb_scale, scale, offset          instant-ngp's scene box and normalisation (below)

instant-ngp (the file has `aabb_scale`, `scale` or `offset` and no `camera_model`): its loader
puts camera centres at `scale * p + offset` (defaults 0.33 and (0.5, 0.5, 0.5); nerf_loader.h,
nerf_matrix_to_ngp) and its scene is the cube of side `aabb_scale` centred on (0.5, 0.5, 0.5) there.
geoweather does the same: the cameras it returns are in that normalised frame, the box is that cube,
and `Transforms.file_to_world` is the (4, 4) similarity from the file's coordinates to it (identity
for nerfstudio files), so a later scene-frame transform can undo or compose it. instant-ngp's axis
cycle (x, y, z <- y, z, x) is a relabelling for its renderer and is not applied.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..cameras import Camera
from ..config import ConfigError, check_finite
from ..conventions import OPENCV_TO_OPENGL
from .atomic import atomic_write_text
from .lfs import check_not_lfs_pointer
from .undistort import Distortion

RIGID_TOL = 1e-3
"""A pose's rotation block R must satisfy max |R^T R - I| <= RIGID_TOL and det R > 0: a scaled,
sheared or mirrored matrix would bend or flip every ray. 1e-3 passes poses written in single
precision (errors ~1e-6) and refuses any scale off by more than 0.05 %."""
NGP_SCALE, NGP_OFFSET = 0.33, (0.5, 0.5, 0.5)
"""instant-ngp's defaults when the file gives no `scale` / `offset` (nerf_loader.cpp)."""
_INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
SPLIT_FILES = ("transforms_train.json", "transforms_val.json", "transforms_test.json")
"""A folder with these and no transforms.json is one dataset (NeRF-synthetic's and instant-ngp's
split layout; `_merge_splits`)."""
_SCENE_KEYS = ("camera_model", "aabb", "aabb_scale", "scale", "offset", "depth_unit_scale_factor", "integer_depth_scale")


@dataclass(frozen=True)
class FrameEntry:
    """One frame as the file states it: intrinsics (None where the file leaves them to the image),
    camera-to-world in OpenCV axes in the returned world frame, distortion, and its files."""

    index: int
    fx: float | None
    fy: float | None
    cx: float | None
    cy: float | None
    width: int | None
    height: int | None
    c2w: np.ndarray  # (4, 4) float64
    distortion: Distortion | None
    file_path: str | None
    depth_path: str | None
    mask_path: str | None
    semantics_path: str | None
    raw: dict
    where: str
    """'<file>: frames[i]', the prefix of every message about this frame."""
    angle_x: float | None = None
    angle_y: float | None = None
    """camera_angle_x / _y (radians), kept for a file that gives them without w / h (the original
    NeRF layout): the focal length then comes from the image's size."""

    def camera(self, width: int | None = None, height: int | None = None) -> Camera:
        """The (distorted) camera; `width`/`height` (the image's) fill what the file leaves out."""
        w = self.width if self.width is not None else width
        h = self.height if self.height is not None else height
        if self.fx is None and self.angle_x is None:
            raise ConfigError(f"{self.where}.fl_x missing (and no global fl_x or camera_angle_x)")
        for k, v in (("w", w), ("h", h)):
            if v is None:
                raise ConfigError(f"{self.where}.{k} missing (and no global {k}, and no image to take it from)")
        fx = self.fx if self.fx is not None else _focal(self.angle_x, w)
        fy = self.fy if self.fy is not None else _focal(self.angle_y, h) if self.angle_y is not None else fx
        cx = self.cx if self.cx is not None else w / 2
        cy = self.cy if self.cy is not None else h / 2
        try:
            return Camera(fx, fy, cx, cy, w, h, self.c2w)
        except ConfigError as e:
            raise ConfigError(f"{self.where}: {e}") from None


@dataclass(frozen=True)
class Transforms:
    """A parsed transforms.json."""

    path: Path
    dialect: str  # "nerfstudio" | "instant-ngp"
    frames: tuple[FrameEntry, ...]
    doc: dict
    file_to_world: np.ndarray
    """(4, 4) similarity: file coordinates -> the frame `frames` are in (instant-ngp's scale and
    offset; identity for nerfstudio)."""
    aabb: np.ndarray | None  # (2, 3) in the world frame, from `aabb` or instant-ngp's `aabb_scale`
    depth_scale: float


def _focal(angle: float, size: float) -> float:
    """Focal length in pixels of a field of view `angle` (radians) across `size` pixels."""
    return 0.5 * size / math.tan(0.5 * angle)


def _number(where: str, value) -> float:
    if isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    return check_finite(where, value)


def _string(where: str, value) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a file path (a non-empty string), got {value!r}")
    return value


def rigid_pose(matrix, where: str) -> np.ndarray:
    """A camera-to-world matrix from a file -> (4, 4) float64, refused unless it is a rigid motion
    (rotation within RIGID_TOL, translation, last row 0 0 0 1). `where` names the field."""
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: not a matrix of numbers") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4):
        raise ConfigError(f"{where}: must be 4x4 (or 3x4), got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ConfigError(f"{where}: non-finite pose (transform_matrix is not finite)")
    if np.abs(m[3] - [0, 0, 0, 1]).max() > RIGID_TOL:
        raise ConfigError(f"{where}: last row is {m[3].tolist()}, not [0, 0, 0, 1] (a projective matrix is no pose)")
    R = m[:3, :3]
    lengths = np.linalg.norm(R, axis=0)
    det = np.linalg.det(R)
    if lengths.min() < 1e-6 or abs(det) < 1e-9:
        raise ConfigError(f"{where}: degenerate pose: degenerate rotation with a collapsed axis (column lengths {np.round(lengths, 4).tolist()})")
    if np.abs(lengths - 1).max() > RIGID_TOL:
        raise ConfigError(f"{where}: degenerate pose: the rotation is scaled (column lengths {np.round(lengths, 4).tolist()}, "
                          f"tolerance {RIGID_TOL}); poses must be rigid")
    if np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOL:
        cos = (R.T @ R)[np.triu_indices(3, 1)] / np.outer(lengths, lengths)[np.triu_indices(3, 1)]
        worst = math.degrees(math.acos(float(np.clip(np.abs(cos).max(), -1, 1))))
        raise ConfigError(f"{where}: degenerate pose: the rotation is sheared (axes {worst:.2f} deg apart, not 90; "
                          f"tolerance {RIGID_TOL}); poses must be rigid")
    if det < 0:
        raise ConfigError(f"{where}: degenerate pose: the rotation is mirrored (determinant {det:.3f}); poses must be rigid")
    return m


def _distortion(fr: dict, doc: dict, where: str) -> Distortion | None:
    def get(k):
        return fr.get(k, doc.get(k))

    model = get("camera_model")
    fisheye = get("is_fisheye")
    if fisheye is not None and not isinstance(fisheye, bool):
        raise ConfigError(f"{where}.is_fisheye: expected true or false, got {fisheye!r}")
    if model is None:
        model = "OPENCV_FISHEYE" if fisheye else "OPENCV"
    if not isinstance(model, str) or model not in ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV", "OPENCV_FISHEYE"):
        raise ConfigError(f"{where}.camera_model: one of PINHOLE, OPENCV, OPENCV_FISHEYE, got {model!r}")
    k = {}
    for name in ("k1", "k2", "k3", "k4", "p1", "p2"):
        v = get(name)
        k[name] = 0.0 if v is None else _number(f"{where}.{name}", v)
    if model in ("PINHOLE", "SIMPLE_PINHOLE"):
        if any(k.values()):
            raise ConfigError(f"{where}: camera_model {model} with non-zero distortion {k}")
        return None
    if model == "OPENCV_FISHEYE":
        if k["p1"] or k["p2"]:
            raise ConfigError(f"{where}: OPENCV_FISHEYE has no tangential terms, got p1={k['p1']}, p2={k['p2']}")
        d = Distortion("OPENCV_FISHEYE", (k["k1"], k["k2"], k["k3"], k["k4"]))
    else:
        if k["k4"]:
            raise ConfigError(f"{where}.k4: {k['k4']} for an OPENCV camera (nerfstudio's r^8 term) is not "
                              "OpenCV's lens model; undistort the images first")
        d = Distortion("OPENCV", (k["k1"], k["k2"], k["p1"], k["p2"], k["k3"]))
    return None if d.is_identity else d


def _frame_path(fr: dict, keys, where: str) -> str | None:
    for key in keys:
        if key in fr:
            return _string(f"{where}.{key}", fr[key])
    return None


def parse_transforms(path: str | Path) -> Transforms:
    """Read and check a transforms.json (or the folder holding one). Every missing, mistyped,
    non-finite or degenerate value is a ConfigError naming the file and the field."""
    path = Path(path)
    if path.is_dir():
        if not (path / "transforms.json").is_file() and (path / SPLIT_FILES[0]).is_file():
            return _parse_doc(path / SPLIT_FILES[0], *_merge_splits(path))
        path = path / "transforms.json"
    return _parse_doc(path, _read_doc(path))


def _read_doc(path: Path) -> dict:
    check_not_lfs_pointer(path, "camera file")
    try:
        doc = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a transforms.json") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise ConfigError(f"{path}: malformed JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a JSON object with a 'frames' list, got a {type(doc).__name__}")
    if not isinstance(doc.get("frames"), list):
        raise ConfigError(f"{path}: expected an object with a 'frames' list")
    if not doc["frames"]:
        raise ConfigError(f"{path}: 'frames' is empty (empty dataset)")
    return doc


def _merge_splits(folder: Path) -> tuple[dict, list[str]]:
    """The NeRF-synthetic / instant-ngp split layout, transforms_{train,val,test}.json in one folder
    and no transforms.json -> (one document, where each of its frames came from). Its frames are
    all the files' frames, each given its own file's top-level intrinsics and distortion (per-frame
    keys win, as in one file); its top level holds only the scene-wide keys (the dialect's and the
    box's), which must agree between the files (a mismatch is refused, naming both), and the
    {train,val,test}_filenames that say which file lists each frame. A frame two files list alike
    (val and test written from one list) is kept once, in both splits; the same file_path with
    another pose or intrinsics is refused, naming both files."""
    docs = {name: (folder / f, _read_doc(folder / f)) for name, f in zip(("train", "val", "test"), SPLIT_FILES)
            if (folder / f).is_file()}
    first_path, first = docs["train"]
    for p, d in docs.values():
        for key in _SCENE_KEYS:
            if d.get(key) != first.get(key):
                raise ConfigError(f"{p}: {key} is {d.get(key)!r} but {first_path.name} says {first.get(key)!r}; "
                                  "the split files must describe one scene")
    merged: dict[str, Any] = {k: first[k] for k in _SCENE_KEYS if k in first}
    merged["frames"] = []
    wheres: list[str] = []
    seen: dict[str, tuple[Path, dict]] = {}
    for name, (p, d) in docs.items():
        top = {k: v for k, v in d.items() if k != "frames" and k not in _SCENE_KEYS}
        names = []
        for i, fr in enumerate(d["frames"]):
            if not isinstance(fr, dict):
                raise ConfigError(f"{p}: frames[{i}] is not an object (got {type(fr).__name__} {fr!r:.40})")
            frame = {**top, **fr}
            fp = fr.get("file_path")
            if isinstance(fp, str):
                names.append(fp)
                if fp in seen:
                    if seen[fp][1] != frame:
                        raise ConfigError(f"{p}: frames[{i}].file_path {fp!r} is also a frame of {seen[fp][0].name} "
                                          "with another pose or intrinsics; one image has one camera")
                    continue
                seen[fp] = (p, frame)
            merged["frames"].append(frame)
            wheres.append(f"{p}: frames[{i}]")
        merged[f"{name}_filenames"] = names
    return merged, wheres


def _parse_doc(path: Path, doc: dict, wheres: list[str] | None = None) -> Transforms:
    """The checked Transforms of one document; wheres: each frame's origin for the messages
    (a merged split layout's), else `path: frames[i]`."""
    ngp = "camera_model" not in doc and any(k in doc for k in ("aabb_scale", "scale", "offset"))
    file_to_world = np.eye(4)
    if ngp:
        scale = _number(f"{path}: scale", doc.get("scale", NGP_SCALE))
        if scale <= 0:
            raise ConfigError(f"{path}: scale must be > 0, got {scale}")
        offset = doc.get("offset", list(NGP_OFFSET))
        if not isinstance(offset, list) or len(offset) != 3:
            raise ConfigError(f"{path}: offset must be [x, y, z], got {offset!r}")
        file_to_world[:3, :3] *= scale
        file_to_world[:3, 3] = [_number(f"{path}: offset[{i}]", v) for i, v in enumerate(offset)]
    frames = []
    for i, fr in enumerate(doc["frames"]):
        where = wheres[i] if wheres is not None else f"{path}: frames[{i}]"
        if not isinstance(fr, dict):
            raise ConfigError(f"{where} is not an object (got {type(fr).__name__} {fr!r:.40})")
        vals: dict[str, float | None] = {}
        for k in _INTRINSICS:
            raw = fr.get(k, doc.get(k))
            vals[k] = None if raw is None else _number(f"{where}.{k}", raw)
        for k in ("w", "h"):
            if vals[k] is not None and (vals[k] != int(vals[k]) or vals[k] < 1):
                raise ConfigError(f"{where}.{k}: must be a positive whole number of pixels, got {vals[k]}")
        angles: dict[str, float | None] = {}
        for k, angle, size in (("fl_x", "camera_angle_x", "w"), ("fl_y", "camera_angle_y", "h")):
            a = fr.get(angle, doc.get(angle))
            angles[angle] = None
            if vals[k] is None and a is not None:
                a = _number(f"{where}.{angle}", a)
                if not 0 < a < math.pi:
                    raise ConfigError(f"{where}.{angle}: must be in (0, pi) radians, got {a}")
                angles[angle] = a
                if vals[size] is not None:
                    vals[k] = _focal(a, vals[size])
        if "transform_matrix" not in fr:
            raise ConfigError(f"{where}.transform_matrix missing")
        m = rigid_pose(fr["transform_matrix"], f"{where}.transform_matrix")
        c2w = m @ OPENCV_TO_OPENGL
        c2w[:3, 3] = file_to_world[:3, :3] @ c2w[:3, 3] + file_to_world[:3, 3]
        frames.append(FrameEntry(
            i, vals["fl_x"], vals["fl_y"], vals["cx"], vals["cy"],
            None if vals["w"] is None else int(vals["w"]), None if vals["h"] is None else int(vals["h"]),
            c2w, _distortion(fr, doc, where),
            _frame_path(fr, ("file_path",), where), _frame_path(fr, ("depth_file_path", "depth_path"), where),
            _frame_path(fr, ("mask_path",), where), _frame_path(fr, ("semantics_file_path", "semantics_path"), where),
            fr, where, angles["camera_angle_x"], angles["camera_angle_y"],
        ))
    aabb = None
    if "aabb" in doc:
        try:
            aabb = np.asarray(doc["aabb"], dtype=np.float64)
        except (TypeError, ValueError):
            aabb = np.zeros(0)
        if aabb.shape != (2, 3) or not np.isfinite(aabb).all() or not (aabb[1] > aabb[0]).all():
            raise ConfigError(f"{path}: aabb must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with min < max")
    elif ngp and "aabb_scale" in doc:
        a = _number(f"{path}: aabb_scale", doc["aabb_scale"])
        if a <= 0:
            raise ConfigError(f"{path}: aabb_scale must be > 0, got {a}")
        # testbed.cpp: m_aabb = BoundingBox(vec3(0.5)); inflate(0.5 * aabb_scale)
        aabb = np.array([[0.5 - a / 2] * 3, [0.5 + a / 2] * 3])
    depth_key = "depth_unit_scale_factor" if "depth_unit_scale_factor" in doc else "integer_depth_scale"
    depth_scale = _number(f"{path}: {depth_key}", doc.get(depth_key, 1e-3))
    if depth_scale <= 0:
        raise ConfigError(f"{path}: {depth_key} must be > 0, got {depth_scale}")
    return Transforms(path, "instant-ngp" if ngp else "nerfstudio", tuple(frames), doc, file_to_world, aabb, depth_scale)


def camera_to_frame(cam: Camera) -> dict[str, Any]:
    """A transforms.json frame entry (per-frame intrinsics, OpenGL c2w) for one camera."""
    return {
        "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx, "cy": cam.cy, "w": cam.width, "h": cam.height,
        "transform_matrix": (cam.c2w @ OPENCV_TO_OPENGL).tolist(),
    }


def write_transforms(path: str | Path, cameras: Sequence[Camera], frames_extra: Sequence[dict] | None = None, *, meta: dict | None = None) -> None:
    """Write cameras (plus per-frame extra keys such as file_path) atomically."""
    frames = []
    for i, cam in enumerate(cameras):
        f = camera_to_frame(cam)
        if frames_extra is not None:
            f.update(frames_extra[i])
        frames.append(f)
    doc: dict[str, Any] = {"camera_model": "OPENCV", **(meta or {}), "frames": frames}
    atomic_write_text(Path(path), json.dumps(doc, indent=1))


def read_transforms(path: str | Path, size: tuple[int, int] | None = None) -> tuple[list[Camera], list[dict[str, Any]], dict[str, Any]]:
    """A camera file -> (cameras with OpenCV axes, raw frame dicts, top-level dict).

    Intrinsics come from the file alone, w and h included unless `size` (width, height) fills
    them where the file leaves them out and gives the focal length as camera_angle_x (the NeRF
    layout: the focal length follows at that width; an fl_x in pixels of an unstated size is still
    refused); distortion does not change the cameras (a camera file is a path to
    render, not photos to undistort).
    """
    t = parse_transforms(path)
    return ([f.camera(*size) if size is not None and f.fx is None else f.camera() for f in t.frames],
            list(t.doc["frames"]), t.doc)
