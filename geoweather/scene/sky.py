"""Sun and sky: a directional sun and a gradient sky with a sun disk (linear RGB)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import ConfigError, check_color, check_positive, check_vector, set_frozen
from ..physics.vec import dot


@dataclass(frozen=True)
class Sun:
    direction: tuple[float, float, float] = (0.45, -0.35, 0.82)
    """Unit vector from the scene toward the sun (normalised on construction)."""
    irradiance: tuple[float, float, float] = (1.0, 0.95, 0.88)
    """Linear RGB radiance scale of direct sunlight on a surface facing the sun."""
    angular_radius_deg: float = 0.8
    """Apparent radius of the sun disk in the sky (the real sun: 0.27; wider reads better)."""

    def __post_init__(self) -> None:
        d = np.asarray(check_vector("sun.direction", self.direction, 3))
        n = np.linalg.norm(d)
        if n == 0:
            raise ConfigError("sun.direction: zero vector")
        set_frozen(self, "direction", tuple(float(x) for x in d / n))
        check_vector("sun.irradiance", self.irradiance, 3)
        check_positive("sun.angular_radius_deg", self.angular_radius_deg)

    @property
    def dir(self) -> np.ndarray:
        return np.asarray(self.direction, dtype=np.float32)


@dataclass(frozen=True)
class Sky:
    zenith: tuple[float, float, float] = (0.18, 0.32, 0.62)
    horizon: tuple[float, float, float] = (0.62, 0.70, 0.80)
    ground: tuple[float, float, float] = (0.25, 0.23, 0.21)
    """Radiance seen below the horizon and the colour of light bounced off the ground."""
    sun: Sun = field(default_factory=Sun)

    def __post_init__(self) -> None:
        for name in ("zenith", "horizon", "ground"):
            check_color(f"sky.{name}", getattr(self, name))

    def radiance(self, dirs: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Sky radiance seen along unit dirs (N, 3) -> (N, 3) float32 linear RGB."""
        dirs = np.asarray(dirs, dtype=np.float32)
        e = dot(dirs, up)  # sine of the elevation
        zen, hor, gnd = (np.asarray(c, np.float32) for c in (self.zenith, self.horizon, self.ground))
        a = np.sqrt(np.clip(e, 0.0, 1.0))[:, None]  # horizon band narrower than linear
        sky = hor * (1 - a) + zen * a
        below = np.clip(-e * 8.0, 0.0, 1.0)[:, None]  # blend to ground just below the horizon
        out = sky * (1 - below) + gnd * below
        cos_sun = dot(dirs, self.sun.dir)
        cos_r = np.cos(np.radians(self.sun.angular_radius_deg))
        disk = np.clip((cos_sun - cos_r) / (1 - cos_r) * 4.0, 0.0, 1.0)  # soft-edged disk
        glow = 0.25 * np.clip(cos_sun, 0, 1) ** 64
        sun_rgb = np.asarray(self.sun.irradiance, np.float32)
        return (out + (disk * 8.0 + glow)[:, None] * sun_rgb * (e > 0)[:, None]).astype(np.float32)

    def radiance_fast(self, dirs: np.ndarray, up: np.ndarray) -> np.ndarray:
        """`radiance` through the sky's numba kernel (`_shade_kernels.sky_radiance`; the same
        arithmetic, within float32 rounding of `radiance`, its reference): dirs (N, 3) unit,
        up (3,) -> (N, 3) float32. What the renderer uses."""
        from ._shade_kernels import sky_constants, sky_radiance

        dirs = np.ascontiguousarray(dirs, np.float32)
        out = np.empty((len(dirs), 3), np.float32)
        sky_radiance(dirs, sky_constants(self, up), out)
        return out

    def ambient(self, normals: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Hemispherical ambient irradiance (/pi) for unit normals (N, 3) -> (N, 3).

        Sky light from above and ground-bounced light from below, blended by n.up: the closed
        form of a two-colour hemisphere integrated over a cosine lobe.
        """
        w = (0.5 + 0.5 * dot(np.asarray(normals, np.float32), up))[:, None]
        sky_avg = 0.5 * (np.asarray(self.zenith, np.float32) + np.asarray(self.horizon, np.float32))
        return (sky_avg * w + np.asarray(self.ground, np.float32) * (1 - w)).astype(np.float32)
