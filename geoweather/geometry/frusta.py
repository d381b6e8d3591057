"""Which parts of a scene a camera path can see: spheres against the union of its frusta."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..cameras import Camera


def spheres_in_frusta(centres: np.ndarray, radius: float, cameras: Sequence[Camera], *, far_m: float = np.inf,
                      chunk: int = 65536) -> np.ndarray:
    """Whether each sphere (centre, radius) meets at least one camera's view frustum, cut at
    `far_m` metres from the camera (conservative: a sphere touching a side plane counts).

    centres: (N, 3); cameras: pinhole, OpenCV axes. -> (N,) bool. No cameras: all False.
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    out = np.zeros(len(centres), bool)
    for cam in cameras:
        r = cam.c2w[:3, :3]
        eye = cam.c2w[:3, 3]
        # Inward unit normals of the four side planes (through the eye), in camera axes:
        # x >= -(cx / fx) z etc., i.e. planes through the image borders.
        xl, xr = -cam.cx / cam.fx, (cam.width - cam.cx) / cam.fx
        yt, yb = -cam.cy / cam.fy, (cam.height - cam.cy) / cam.fy
        planes = np.array([[1.0, 0, -xl], [-1.0, 0, xr], [0, 1.0, -yt], [0, -1.0, yb]])
        planes /= np.linalg.norm(planes, axis=1, keepdims=True)
        for s in range(0, len(centres), chunk):
            todo = ~out[s:s + chunk]
            if not todo.any():
                continue
            idx = np.flatnonzero(todo) + s
            pc = (centres[idx] - eye) @ r  # camera coordinates
            ok = pc[:, 2] > -radius
            ok &= np.linalg.norm(pc, axis=1) <= far_m + radius
            ok &= (pc @ planes.T >= -radius).all(axis=1)
            out[idx[ok]] = True
    return out


def finest_pixel_angle(cameras: Sequence[Camera]) -> float:
    """Smallest angle one pixel subtends among the cameras, radians (inf with no camera)."""
    if not cameras:
        return np.inf
    return float(1.0 / max(max(c.fx, c.fy) for c in cameras))
