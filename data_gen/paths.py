"""Camera paths over the synthetic scenes: drive-forward and orbit (OpenCV-axes cameras)."""
from __future__ import annotations

import numpy as np

from geoweather.cameras import Camera, orbit_path  # the orbit lives with the cameras (geoweather uses it)


def drive_path(n: int, *, width: int, height: int, x_start: float = -40.0, x_end: float = 30.0,
               lane_y: float = -2.2, eye_height_m: float = 1.6, fov_y_deg: float = 55.0) -> list[Camera]:
    """A car-mounted camera driving along +X in the right lane, with a slight weave."""
    cams = []
    for i in range(n):
        s = i / max(n - 1, 1)
        x = x_start + (x_end - x_start) * s
        y = lane_y + 0.15 * np.sin(2 * np.pi * s)
        eye = np.array([x, y, eye_height_m])
        target = eye + np.array([10.0, 0.25 * np.sin(np.pi * s), -1.2])
        cams.append(Camera.look_at(eye, target, width=width, height=height, fov_y_deg=fov_y_deg))
    return cams


PATHS = {"drive": drive_path, "orbit": orbit_path}
