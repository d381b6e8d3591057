"""Pinhole cameras with OpenCV axes (x right, y down, z forward) and their rays."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .config import ConfigError
from .conventions import PIXEL_CENTER, WORLD_UP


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
        return cls(f, f, width / 2, height / 2, width, height, c2w)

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
        # einsum, not @: a (N, 3) x (3, 3) BLAS call threads badly on a loaded 2-core machine
        dirs = np.einsum("nj,kj->nk", d_cam, self.c2w[:3, :3].astype(np.float32))  # unit: a rotation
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
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "c2w": self.c2w.tolist(),
        }


def orbit_path(n: int, *, width: int, height: int, centre=(0.0, 0.0, 2.0), radius_m: float = 32.0,
               height_m: float = 14.0, fov_y_deg: float = 50.0) -> list[Camera]:
    """Cameras on a circle around `centre`, looking at it."""
    c = np.asarray(centre, float)
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / max(n, 1) - np.pi / 2
        eye = c + np.array([radius_m * np.cos(a), radius_m * np.sin(a), height_m])
        cams.append(Camera.look_at(eye, c, width=width, height=height, fov_y_deg=fov_y_deg))
    return cams
