"""Camera paths over the synthetic scenes, in physical time: a drive at a stated speed and an
orbit at a stated angular speed (OpenCV-axes cameras, `geoweather.cameras.CameraPath`).

`drive_camera_path` / `orbit_camera_path` are functions of t in seconds; `drive_path(n)` and
`orbit_path(n)` spread n cameras over the whole path (datasets, overviews), as they always did.
"""
from __future__ import annotations

import math

import numpy as np

from geoweather.cameras import ORBIT_SPEED_DEG_S, ORBIT_START_RAD, Camera, CameraPath, orbit_path
from geoweather.config import ConfigError
from geoweather.cameras import orbit_camera_path as _orbit

DRIVE_SPEED_M_S = 10.0
"""The street's drive: 10 m/s (36 km/h, a car in town); 70 m of street take 7 s."""


def drive_camera_path(*, speed_m_s: float = DRIVE_SPEED_M_S, x_start: float = -40.0, x_end: float = 30.0,
                      lane_y: float = -2.2, eye_height_m: float = 1.6, fov_y_deg: float = 55.0) -> CameraPath:
    """A car-mounted camera driving along +X in the right lane at `speed_m_s`, with a slight
    weave (one period over x_start..x_end). Past x_end it drives on."""
    v = float(speed_m_s)
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"drive: speed_m_s must be > 0, got {speed_m_s!r}")
    length = x_end - x_start
    if not (math.isfinite(length) and length > 0):
        raise ConfigError(f"drive: x_end must lie beyond x_start, got {x_start!r}..{x_end!r}")

    def eye_target(t: float):
        s = v * t / length  # fraction of the street driven
        eye = np.array([x_start + length * s, lane_y + 0.15 * np.sin(2 * np.pi * s), eye_height_m])
        return eye, eye + np.array([10.0, 0.25 * np.sin(np.pi * s), -1.2])

    return CameraPath(eye_target, span_s=length / v, periodic=False, fov_y_deg=fov_y_deg,
                      info={"kind": "drive", "speed_m_s": v, "length_m": float(length)})


def orbit_camera_path(*, centre=(0.0, 0.0, 2.0), radius_m: float = 32.0, height_m: float = 14.0,
                      fov_y_deg: float = 50.0, angular_speed_deg_s: float = ORBIT_SPEED_DEG_S) -> CameraPath:
    """A circle around `centre`, looking at it, starting at -90 degrees (south of it)."""
    return _orbit(centre, radius_m=radius_m, height_m=height_m, angular_speed_deg_s=angular_speed_deg_s,
                  start_angle_rad=ORBIT_START_RAD, fov_y_deg=fov_y_deg)


def drive_path(n: int, *, width: int, height: int, **kw) -> list[Camera]:
    """n cameras spread over the whole drive, both ends included (`drive_camera_path`)."""
    return drive_camera_path(**kw).spread(n, width=width, height=height)


PATHS = {"drive": drive_path, "orbit": orbit_path}
CAMERA_PATHS = {"drive": drive_camera_path, "orbit": orbit_camera_path}
