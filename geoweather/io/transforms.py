"""nerfstudio `transforms.json`: cameras in OpenGL axes on disk, OpenCV axes in memory."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..cameras import Camera
from ..config import ConfigError, check_finite
from ..conventions import OPENCV_TO_OPENGL
from .atomic import atomic_write_text

_INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h")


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


def read_transforms(path: str | Path) -> tuple[list[Camera], list[dict[str, Any]], dict[str, Any]]:
    """Read a transforms.json -> (cameras with OpenCV axes, raw frame dicts, top-level dict).

    Intrinsics may be global or per frame; distortion is not modelled (a pinhole is assumed).
    Any missing, non-finite or degenerate value is a ConfigError naming the file and the field.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "transforms.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: malformed JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise ConfigError(f"{path}: expected an object with a 'frames' list")
    if not doc["frames"]:
        raise ConfigError(f"{path}: 'frames' is empty")
    cams = []
    for i, fr in enumerate(doc["frames"]):
        if not isinstance(fr, dict):
            raise ConfigError(f"{path}: frames[{i}] is not an object")
        vals = {}
        for k in _INTRINSICS:
            raw = fr.get(k, doc.get(k))
            if raw is None:
                raise ConfigError(f"{path}: frames[{i}].{k} missing (and no global {k})")
            vals[k] = check_finite(f"{path}: frames[{i}].{k}", raw)
        try:
            m = np.asarray(fr["transform_matrix"], dtype=np.float64)
        except KeyError:
            raise ConfigError(f"{path}: frames[{i}].transform_matrix missing") from None
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: frames[{i}].transform_matrix is not a numeric matrix") from None
        if m.shape == (3, 4):
            m = np.vstack([m, [0, 0, 0, 1]])
        if m.shape != (4, 4):
            raise ConfigError(f"{path}: frames[{i}].transform_matrix must be 4x4, got {m.shape}")
        if not np.isfinite(m).all():
            raise ConfigError(f"{path}: frames[{i}].transform_matrix is not finite")
        try:
            cam = Camera(vals["fl_x"], vals["fl_y"], vals["cx"], vals["cy"], int(vals["w"]), int(vals["h"]), m @ OPENCV_TO_OPENGL)
        except ConfigError as e:
            raise ConfigError(f"{path}: frames[{i}]: {e}") from None
        cams.append(cam)
    return cams, doc["frames"], doc
