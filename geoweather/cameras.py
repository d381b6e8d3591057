"""Pinhole cameras with OpenCV axes (x right, y down, z forward) and their rays."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from .config import ConfigError
from .conventions import PIXEL_CENTER, WORLD_UP
from .jit import numba


@lru_cache(maxsize=8)
def _camera_dirs(fx, fy, cx, cy, width, height, s) -> np.ndarray:
    """Unit camera-space directions of an s x s grid in every pixel, (H*s*W*s, 3) float32.

    Cached: a camera path shares its intrinsics, so only the rotation changes per frame."""
    xs = (np.arange(width * s, dtype=np.float64) + PIXEL_CENTER) / s
    ys = (np.arange(height * s, dtype=np.float64) + PIXEL_CENTER) / s
    px, py = np.meshgrid(xs, ys)
    d = np.stack([(px.ravel() - cx) / fx, (py.ravel() - cy) / fy, np.ones(px.size)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d = d.astype(np.float32)
    d.flags.writeable = False
    return d


@numba.njit(parallel=True, cache=True)
def _rotate_rows(d_cam, rot, out):
    """out[n] = rot @ d_cam[n] for (N, 3) float32 rows, accumulated in float32 in the order
    einsum("nj,kj->nk") sums (j = 0, 1, 2): the same values as the numpy form, on every core."""
    for n in numba.prange(d_cam.shape[0]):
        x, y, z = d_cam[n, 0], d_cam[n, 1], d_cam[n, 2]
        for k in range(3):
            out[n, k] = x * rot[k, 0] + y * rot[k, 1] + z * rot[k, 2]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. `c2w`: (4, 4) float64 camera-to-world, OpenCV axes."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    c2w: np.ndarray
    time_s: float | None = None
    """When this camera is on its path, seconds (a `CameraPath` sample); None: not known."""
    velocity_m_s: tuple[float, float, float] | None = None
    """World velocity of the camera centre, m/s (its path's derivative at `time_s`); None: not
    known (simulate then differentiates the list by its timestamps)."""

    def __post_init__(self) -> None:
        c2w = np.asarray(self.c2w, dtype=np.float64)
        if c2w.shape != (4, 4):
            raise ConfigError(f"camera.c2w: expected a 4x4 matrix, got shape {c2w.shape}")
        if not np.isfinite(c2w).all():
            raise ConfigError("camera.c2w: non-finite pose")
        rot = c2w[:3, :3]
        if abs(np.linalg.det(rot)) < 1e-6:
            raise ConfigError("camera.c2w: degenerate rotation (determinant ~ 0)")
        for name in ("fx", "fy"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ConfigError(f"camera.{name}: focal length must be finite and > 0, got {v}")
        for name in ("cx", "cy"):
            if not np.isfinite(float(getattr(self, name))):
                raise ConfigError(f"camera.{name}: must be finite")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ConfigError(f"camera: size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "c2w", c2w)
        if self.time_s is not None:
            t = float(self.time_s)
            if not math.isfinite(t):
                raise ConfigError(f"camera.time_s: must be finite, got {self.time_s!r}")
            object.__setattr__(self, "time_s", t)
        if self.velocity_m_s is not None:
            v = tuple(float(x) for x in np.asarray(self.velocity_m_s, dtype=np.float64).reshape(-1))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ConfigError(f"camera.velocity_m_s: expected 3 finite numbers, got {self.velocity_m_s!r}")
            object.__setattr__(self, "velocity_m_s", v)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def look_at(
        cls,
        eye,
        target,
        *,
        width: int,
        height: int,
        fov_y_deg: float = 60.0,
        up=WORLD_UP,
        time_s: float | None = None,
        velocity_m_s=None,
    ) -> "Camera":
        """A camera at `eye` looking at `target` with vertical field of view `fov_y_deg`."""
        eye = np.asarray(eye, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - eye
        n = np.linalg.norm(forward)
        if n == 0:
            raise ConfigError("camera.look_at: eye and target coincide")
        forward /= n
        up = np.asarray(up, dtype=np.float64)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick any right
            right = np.cross(forward, [1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        c2w = np.eye(4)
        c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, eye
        f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
        return cls(f, f, width / 2, height / 2, width, height, c2w, time_s, velocity_m_s)

    def resized(self, width: int, height: int) -> "Camera":
        """The same camera at another resolution (intrinsics scaled, same field of view)."""
        sx, sy = width / self.width, height / self.height
        return dataclasses.replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
            width=width,
            height=height,
        )

    # --- geometry -------------------------------------------------------------------------
    @property
    def origin(self) -> np.ndarray:
        """(3,) float64 camera centre in the world."""
        return self.c2w[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        return self.c2w[:3, 2].copy()

    @property
    def w2c(self) -> np.ndarray:
        return np.linalg.inv(self.c2w)

    def pixel_dirs(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Unit world directions through continuous pixel coordinates. -> (N, 3) float32."""
        d_cam = np.stack(
            [(px - self.cx) / self.fx, (py - self.cy) / self.fy, np.ones_like(px)], axis=-1
        )
        d = d_cam @ self.c2w[:3, :3].T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return d.astype(np.float32)

    def rays(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Rays through every pixel (or an s x s grid inside each pixel), row-major.

        -> origins (3,) float32 (shared by all rays), dirs (H*s, W*s, 3) float32 unit.
        """
        s = int(supersample)
        d_cam = _camera_dirs(self.fx, self.fy, self.cx, self.cy, self.width, self.height, s)
        # A parallel kernel, not @ (a (N, 3) x (3, 3) BLAS call threads badly on a loaded 2-core
        # machine) nor einsum (one core; ~10 % of the fog demo frame): `rays_numpy` is its reference.
        dirs = np.empty_like(d_cam)
        _rotate_rows(d_cam, np.ascontiguousarray(self.c2w[:3, :3], np.float32), dirs)  # unit: a rotation
        return self.origin.astype(np.float32), dirs.reshape(self.height * s, self.width * s, 3)

    def rays_numpy(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """`rays` by numpy's einsum: the reference of its kernel."""
        s = int(supersample)
        d_cam = _camera_dirs(self.fx, self.fy, self.cx, self.cy, self.width, self.height, s)
        dirs = np.einsum("nj,kj->nk", d_cam, self.c2w[:3, :3].astype(np.float32))
        return self.origin.astype(np.float32), dirs.reshape(self.height * s, self.width * s, 3)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixel coordinates (N, 2) and camera-space z (N,)."""
        w2c = self.w2c
        p = np.asarray(points, dtype=np.float64) @ w2c[:3, :3].T + w2c[:3, 3]
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], -1)
        return uv, z

    def to_dict(self) -> dict:
        d = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "c2w": self.c2w.tolist(),
        }
        if self.time_s is not None:
            d["time_s"] = self.time_s
        if self.velocity_m_s is not None:
            d["velocity_m_s"] = list(self.velocity_m_s)
        return d


# --- camera paths in physical time -------------------------------------------------------------
PATH_DERIVATIVE_DT_S = 1e-4
"""Step of the central difference that gives a path's velocity: the paths are smooth on the
scale of seconds, so the truncation error (dt^2 times the third derivative) is far below a
micrometre per second."""


@dataclass(frozen=True)
class CameraPath:
    """A camera path as a function of time in seconds, with physical speed.

    eye_target(t) -> (eye (3,), target (3,)) world metres. Sampling it at t = t0 + i / fps
    gives the frame at a given t the same camera whatever the number of frames. A camera from
    the path carries its time and its velocity (the derivative of the eye), so a frame
    rendered alone moves exactly as it does inside its sequence.

    span_s: the time the path takes to cover what it shows (an orbit's period, a drive's
    length over its speed); `spread(n)` samples that span evenly (datasets, overviews).
    periodic: the path repeats after span_s (an orbit). info: what the manifest records
    (kind, speed and its unit).
    """

    eye_target: Callable[[float], tuple[np.ndarray, np.ndarray]]
    span_s: float
    periodic: bool = False
    fov_y_deg: float = 60.0
    up: tuple[float, float, float] = tuple(float(x) for x in WORLD_UP)
    info: dict = field(default_factory=dict)

    def velocity(self, t: float) -> np.ndarray:
        """(3,) float64 m/s: the eye's derivative at t (central difference)."""
        h = PATH_DERIVATIVE_DT_S
        e1, _ = self.eye_target(t + h)
        e0, _ = self.eye_target(t - h)
        return (np.asarray(e1, np.float64) - np.asarray(e0, np.float64)) / (2 * h)

    def camera(self, t: float, *, width: int, height: int) -> Camera:
        """The camera at time t (seconds), carrying t and its velocity."""
        t = float(t)
        if not math.isfinite(t):
            raise ConfigError(f"camera path: time must be finite, got {t!r}")
        eye, target = self.eye_target(t)
        return Camera.look_at(eye, target, width=width, height=height, fov_y_deg=self.fov_y_deg,
                              up=np.asarray(self.up, np.float64), time_s=t, velocity_m_s=self.velocity(t))

    def sample(self, n: int, *, fps: float, t0: float = 0.0, width: int, height: int) -> list[Camera]:
        """n cameras at t = t0 + i / fps: n frames cover n / fps seconds."""
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ConfigError(f"fps: must be a finite number > 0, got {fps!r}")
        return [self.camera(t0 + i / fps, width=width, height=height) for i in range(int(n))]

    def spread(self, n: int, *, width: int, height: int) -> list[Camera]:
        """n cameras spread evenly over the path's span (a periodic path: one period, the
        first camera not repeated; an open path: both ends included)."""
        n = int(n)
        if self.periodic:
            ts = [self.span_s * i / max(n, 1) for i in range(n)]
        else:
            ts = [self.span_s * i / max(n - 1, 1) for i in range(n)]
        return [self.camera(t, width=width, height=height) for t in ts]

    def to_dict(self) -> dict:
        return {**self.info, "span_s": self.span_s, "periodic": self.periodic, "fov_y_deg": self.fov_y_deg}


def orbit_camera_path(centre, *, radius_m: float, height_m: float, angular_speed_deg_s: float,
                      start_angle_rad: float = 0.0, fov_y_deg: float = 60.0, up=WORLD_UP) -> CameraPath:
    """A circle of `radius_m` around `centre` (3,), `height_m` above it, looking at it, at
    `angular_speed_deg_s` counter-clockwise seen from above: a tangential speed omega r."""
    c = np.asarray(centre, np.float64)
    w = float(angular_speed_deg_s)
    if not (math.isfinite(w) and w > 0):
        raise ConfigError(f"orbit: angular_speed_deg_s must be > 0, got {angular_speed_deg_s!r}")
    omega = math.radians(w)

    def eye_target(t: float):
        a = omega * t + start_angle_rad
        return c + np.array([radius_m * math.cos(a), radius_m * math.sin(a), height_m]), c

    return CameraPath(eye_target, span_s=360.0 / w, periodic=True, fov_y_deg=fov_y_deg,
                      up=tuple(float(x) for x in up),
                      info={"kind": "orbit", "angular_speed_deg_s": w, "radius_m": float(radius_m),
                            "speed_m_s": omega * float(radius_m)})



ORBIT_SPEED_DEG_S = 10.0
"""Orbits turn at 10 degrees a second (a full turn in 36 s): 5.6 m/s on a 32 m circle."""
ORBIT_START_RAD = -math.pi / 2
"""`orbit_path` starts south of the centre (at -90 degrees), as it always has."""


def orbit_path(n: int, *, width: int, height: int, centre=(0.0, 0.0, 2.0), radius_m: float = 32.0,
               height_m: float = 14.0, fov_y_deg: float = 50.0) -> list[Camera]:
    """n cameras spread over one full circle around `centre`, looking at it
    (`orbit_camera_path(...).spread(n)`: a dataset's views, not frames in time)."""
    return orbit_camera_path(centre, radius_m=radius_m, height_m=height_m, angular_speed_deg_s=ORBIT_SPEED_DEG_S,
                             start_angle_rad=ORBIT_START_RAD, fov_y_deg=fov_y_deg).spread(n, width=width, height=height)
