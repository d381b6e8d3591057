"""Falling snow: flakes as energy-conserving streak Gaussians lit by the sun and the sky,
sheltered by the scene (the falling-particle machinery is the rain's, `rain.FallingLayer`).

WeatherCity's snowfall (supp. §1.1): 16,000 flakes of colour (0.9, 0.9, 0.95), opacity 0.2;
geoweather's flakes are 3-8 mm at ~1 m/s with a sway, lit as small Lambertian spheres
(`rain.flake_radiance`), WeatherCity's fixed colour with look="fixed".
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import ClassVar

from ...config import ConfigError, check_color, check_positive, check_range, check_vector, set_frozen
from ...physics.particles import snow_population
from ..base import WeatherConfig, assumed_view_distance, register
from .rain import (DEFAULT_BOX_M, SNOW_LOOK, SNOW_LOOKS, FallingLayer, ParticleLook, _check_box, _check_count,
                   check_chosen_count, spawn_box)


DEFAULT_FLAKES = 16_000
"""Flakes in `DEFAULT_BOX_M` of a snowfall that gives no count (WeatherCity's)."""


@register
@dataclass(frozen=True)
class Snowfall(WeatherConfig):
    """Falling snow flakes (combine with gw.Snow for snow cover)."""

    name: ClassVar[str] = "snowfall"

    count: int | None = None
    """Flakes in the spawn box. None: `DEFAULT_FLAKES` (WeatherCity's 16,000) in the default box,
    k^2 of them in a box chosen k times the default's for a scene of assumed scale (rain's rule,
    `Rain.spawn`: a frame's cover is density x flake size x depth of air, the flakes keep their
    metres, so 1 / k the density in k^3 the volume). A given count stays as given."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Wind velocity, m/s, world axes."""
    turbulence: float = 0.3
    """Sway of each flake about its drift, metres (a sum of slow sinusoids)."""
    fall_speed_m_s: float = 1.0
    """Mean fall speed of the flakes, m/s (aggregates fall at about 1 m/s)."""
    exposure_s: float = SNOW_LOOK.exposure_s
    """Camera exposure in seconds (motion blur of a flake)."""
    look: str = "lit"
    """"lit": flakes of albedo 0.9 lit by the scene's sun (Lambert-sphere phase) and sky;
    "fixed": `color` (WeatherCity's)."""
    color: tuple[float, float, float] = SNOW_LOOK.color
    """Linear RGB of a flake with look="fixed" (WeatherCity's)."""
    opacity: float = SNOW_LOOK.opacity
    """Peak opacity of a flake (WeatherCity's)."""
    box_m: tuple[float, float, float] | None = None
    """Size of the spawn box that follows the camera, metres (x, y, up). None: the scene chooses,
    in `prepare` (`rain.spawn_box`): `DEFAULT_BOX_M`, or the street's box sized to the view
    distance of a scene whose scale is assumed (the default count then scaled as `count` says)."""
    box_ahead_m: float | None = None
    """How far the box's centre sits in front of the camera, metres. None: as box_m."""

    def __post_init__(self) -> None:
        _check_count("snowfall.count", self.count)
        if self.look not in SNOW_LOOKS:
            raise ConfigError(f"snowfall.look: one of {', '.join(SNOW_LOOKS)}, got {self.look!r}")
        set_frozen(self, "wind", check_vector("snowfall.wind", self.wind, 3))
        check_positive("snowfall.turbulence", self.turbulence, allow_zero=True)
        check_positive("snowfall.fall_speed_m_s", self.fall_speed_m_s)
        check_positive("snowfall.exposure_s", self.exposure_s, allow_zero=True)
        set_frozen(self, "color", check_color("snowfall.color", self.color))
        check_range("snowfall.opacity", self.opacity, 0.0, 1.0)
        if self.box_m is not None:
            set_frozen(self, "box_m", _check_box("snowfall.box_m", self.box_m))
        if self.box_ahead_m is not None:
            check_positive("snowfall.box_ahead_m", self.box_ahead_m, allow_zero=True)

    def flakes_for(self, scene) -> tuple[int, str]:
        """(count, how the box and it were chosen) on `scene` (None: a scene of known scale)."""
        return self._flakes_in(spawn_box(scene, box_m=self.box_m, box_ahead_m=self.box_ahead_m), scene)

    def _flakes_in(self, box, scene) -> tuple[int, str]:
        """`flakes_for` in the box `spawn_box` chose for `scene`."""
        if self.count is not None:
            return int(self.count), box.how
        if box.k == 1.0:
            return DEFAULT_FLAKES, box.how
        n = check_chosen_count("snowfall.count", int(round(DEFAULT_FLAKES * box.k * box.k)), box, scene)
        return n, (f"{box.how}; {n} flakes, {1 / box.k:.3g} x the default's density ({DEFAULT_FLAKES} in "
                   f"{' x '.join(f'{b:g}' for b in DEFAULT_BOX_M)} m): the flakes cover as much of the frame as "
                   f"the default's do over a street's depth of air")

    def prepare(self, scene, cameras, *, seed: int = 0) -> "FallingLayer":
        box = spawn_box(scene, box_m=self.box_m, box_ahead_m=self.box_ahead_m)
        count, how = self._flakes_in(box, scene)
        pop = snow_population(seed, count, fall_speed_m_s=self.fall_speed_m_s, wind=self.wind,
                              turbulence_m=self.turbulence, up=scene.up)
        look = ParticleLook(self.color, self.opacity, self.exposure_s)
        if assumed_view_distance(scene)[0] and (self.box_m is None or self.box_ahead_m is None):
            print(f"geoweather: snowfall: {how}", file=sys.stderr, flush=True)
        return FallingLayer(self.name, scene, pop, look, box.size_m, box.ahead_m, lit=self.look == "lit",
                            cameras=cameras, box_from=how)
