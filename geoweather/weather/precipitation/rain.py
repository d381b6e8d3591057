"""Rain and falling snow: particles as depth-tested Gaussians, shelter, wet streets, puddles.

WeatherCity (supp. §1.1) renders rain and snow as Gaussian primitives; geoweather gives them
physical units. Its defaults, in its scene units, and ours in metres:

| | WeatherCity | geoweather |
|---|---|---|
| rain count | 40,000 | from the rate: Marshall-Palmer drops >= `min_drop_mm` in the spawn box (5 mm/h -> ~47,000), or `count` |
| rain colour, opacity | (0.7, 0.7, 0.8), 0.13 | the same |
| rain scale | (0.0025, 0.0025, 0.075) | across: the drop radius D/2 (0.75-3 mm); along: sqrt((D/2)^2 + L^2/12), L = speed x exposure (a 2 mm drop at 6.5 m/s over 1/60 s: 31 mm, aspect ~30:1 as WeatherCity's) |
| snow count | 16,000 (60,000 in its code) | 16,000 |
| snow colour, opacity | (0.9, 0.9, 0.95), 0.2 | the same |
| snow scale | (0.0064, 0.004, 0.004) | across: flake radius (1.5-4 mm); along: motion blur at ~1 m/s over 1/60 s (~5 mm) |

Shelter (`shelter.py`): a particle below the first surface along its fall line is not drawn;
the first surface comes from a `FallMap` made once per scene in `prepare`, along the mean fall
direction (wind included).

Wet streets (`wet.py`): upward-facing surfaces that the rain reaches (the same map) darken as a
water film traps light (on every path, `shade_surface`) and gain a Fresnel-weighted mirror
reflection (primary rays, `apply_interface`, where a rough film's neighbours can share rays);
puddles fill the ground's depressions and mirror sharply.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ...config import ConfigError, check_color, check_positive, check_range, check_vector, set_frozen
from ...physics.particles import (
    Population,
    SpawnBox,
    camera_box,
    marshall_palmer_density,
    particle_state,
    rain_population,
    snow_population,
    streak_shapes,
)
from ...conventions import PARTICLE_NEAR_M
from ..base import ParticleSplats, WeatherConfig, WeatherLayer, register
from .shelter import PARTICLE_TOL_M, FallMap, build_fall_map, dot3
from .wet import PUDDLE_MIN_DEPTH_M, build_puddle_map, shared_reflections, trace_reflections, wet_albedo_ratio, wet_weights

MAX_PARTICLES = 1_000_000
"""Particle state is ~220 bytes a particle (float64 motion constants): past a million the
population alone is >200 MB, so larger counts are refused with a clear message."""


# --- particle rendering (a pure function of the population, t, camera and scene depth) --------
@dataclass(frozen=True)
class ParticleLook:
    """How one kind of particle looks: linear RGB `color`, peak `opacity`, exposure time."""

    color: tuple[float, float, float]
    opacity: float
    exposure_s: float


RAIN_LOOK = ParticleLook((0.7, 0.7, 0.8), 0.13, 1.0 / 60.0)
SNOW_LOOK = ParticleLook((0.9, 0.9, 0.95), 0.2, 1.0 / 60.0)


def particle_splats(pop: Population, t: float, camera, *, box: SpawnBox, look: ParticleLook,
                    fall_map: FallMap | None = None, camera_velocity=(0.0, 0.0, 0.0)) -> tuple[ParticleSplats, dict]:
    """The particles of `pop` at time t that `camera` can see, as streak Gaussians.

    Particles behind the camera's near plane are dropped before anything else, then those the
    fall map shelters; streaks are stretched by the velocity relative to the camera.
    -> (splats, counts of particles {"total", "in_front", "sheltered"}).
    """
    state = particle_state(pop, t, box)
    w2c = np.linalg.inv(camera.c2w)
    z = dot3(state.positions, w2c[2, :3]) + w2c[2, 3]
    keep = np.flatnonzero(z > PARTICLE_NEAR_M)
    n_front = len(keep)
    if fall_map is not None and len(keep):
        keep = keep[~fall_map.sheltered(state.positions[keep], tol_m=PARTICLE_TOL_M)]
    counts = {"total": len(pop), "in_front": n_front, "sheltered": n_front - len(keep)}
    v_rel = state.velocities[keep] - np.asarray(camera_velocity, dtype=np.float64)
    shapes = streak_shapes(v_rel, exposure_s=look.exposure_s, radius_m=pop.diameter_mm[keep] * 5e-4)
    n = len(keep)
    splats = ParticleSplats(state.positions[keep], shapes.scales, shapes.quats, np.full(n, look.opacity, np.float32),
                            np.broadcast_to(np.asarray(look.color, np.float32), (n, 3)))
    return splats, counts


def drop_submerged(splats: ParticleSplats, layers, t: float) -> ParticleSplats:
    """The splats that are not under any layer's water at time t: rain and snow do not fall
    through a flood (a camera under the water sees none around it)."""
    if len(splats) == 0:
        return splats
    under = np.zeros(len(splats), bool)
    for layer in layers:
        m = layer.submerged(splats.positions, t)
        if m is not None:
            under |= m
    if not under.any():
        return splats
    keep = np.flatnonzero(~under)
    return ParticleSplats(splats.positions[keep], splats.scales[keep], splats.quats[keep], splats.opacity[keep],
                          splats.color[keep])


def _check_count(where: str, count) -> int | None:
    if count is None:
        return None
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ConfigError(f"{where}: expected an integer >= 0, got {count!r}")
    if count > MAX_PARTICLES:
        raise ConfigError(f"{where}: {count} particles exceed the bound of {MAX_PARTICLES} "
                          f"(~{count * 224 // 2**20} MB of particle state); lower it or shrink box_m")
    return int(count)


def _check_box(where: str, box_m) -> tuple[float, float, float]:
    box = check_vector(where, box_m, 3)
    for i, s in enumerate(box):
        check_positive(f"{where}[{i}]", s)
    return box


def _mean_fall_dir(pop: Population, up: np.ndarray) -> np.ndarray:
    """The population's mean fall direction (unit); straight down when it does not move."""
    if len(pop) == 0:
        return -np.asarray(up, np.float64)
    d = pop.drift.mean(0)
    n = np.linalg.norm(d)
    return d / n if n > 0 else -np.asarray(up, np.float64)


# --- configs ------------------------------------------------------------------------------------
@register
@dataclass(frozen=True)
class Rain(WeatherConfig):
    """Falling rain as streaks, wet streets and puddles."""

    name: ClassVar[str] = "rain"

    rate_mm_h: float = 5.0
    """Rain rate in mm/h: Marshall-Palmer drop sizes (so fall speeds and streaks) and, unless
    `count` is given, the number of drops. 0: no falling rain (streets may still be wet)."""
    count: int | None = None
    """Drops in the spawn box; None: the Marshall-Palmer density of drops >= min_drop_mm there."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Wind velocity, m/s, world axes: drops drift with it and their streaks and shelter tilt."""
    exposure_s: float = RAIN_LOOK.exposure_s
    """Camera exposure in seconds: streak length = speed x exposure."""
    wetness: float = 0.8
    """0 dry .. 1 soaked: darkening and gloss of upward-facing surfaces the rain reaches."""
    puddles: float = 0.5
    """0 none .. 1 full: the fraction of each ground depression's depth that holds water."""
    reflection_block_px: int = 2
    """Wet films (rough) share one reflection ray per block x block pixels on one surface;
    puddles trace every pixel. 1: every glossy pixel traces its own (the reference)."""
    min_drop_mm: float = 1.5
    """Smallest drawn drop diameter, mm: smaller drops are sub-pixel streaks beyond a metre or
    two and read as haze (add gw.Fog for it), so they are not particles."""
    color: tuple[float, float, float] = RAIN_LOOK.color
    """Linear RGB of a streak (WeatherCity's)."""
    opacity: float = RAIN_LOOK.opacity
    """Peak opacity of a streak (WeatherCity's)."""
    box_m: tuple[float, float, float] = (14.0, 14.0, 7.0)
    """Size of the spawn box that follows the camera, metres (x, y, up)."""
    box_ahead_m: float = 6.0
    """How far the box's centre sits in front of the camera, metres."""

    def __post_init__(self) -> None:
        rate = check_positive("rain.rate_mm_h", self.rate_mm_h, allow_zero=True)
        set_frozen(self, "wind", check_vector("rain.wind", self.wind, 3))
        check_positive("rain.exposure_s", self.exposure_s, allow_zero=True)
        check_range("rain.wetness", self.wetness, 0.0, 1.0)
        check_range("rain.puddles", self.puddles, 0.0, 1.0)
        check_range("rain.min_drop_mm", self.min_drop_mm, 0.1, 5.5)
        if isinstance(self.reflection_block_px, bool) or self.reflection_block_px not in range(1, 9):
            raise ConfigError(f"rain.reflection_block_px: must be an integer in 1..8, got {self.reflection_block_px!r}")
        set_frozen(self, "color", check_color("rain.color", self.color))
        check_range("rain.opacity", self.opacity, 0.0, 1.0)
        set_frozen(self, "box_m", _check_box("rain.box_m", self.box_m))
        check_positive("rain.box_ahead_m", self.box_ahead_m, allow_zero=True)
        if _check_count("rain.count", self.count) is None:
            n = marshall_palmer_density(rate, d_min_mm=self.min_drop_mm, d_max_mm=6.0) * float(np.prod(self.box_m))
            if n > MAX_PARTICLES:
                raise ConfigError(f"rain.rate_mm_h: {self.rate_mm_h} mm/h means {int(n)} drops in box_m, over the "
                                  f"bound of {MAX_PARTICLES}; give count, raise min_drop_mm or shrink box_m")
        elif self.count > 0 and rate == 0:
            raise ConfigError("rain.count: drops need a rain rate; rate_mm_h is 0")

    @property
    def n_drops(self) -> int:
        if self.count is not None:
            return int(self.count)
        return int(round(marshall_palmer_density(self.rate_mm_h, d_min_mm=self.min_drop_mm, d_max_mm=6.0) * np.prod(self.box_m)))

    def prepare(self, scene, cameras, *, seed: int = 0) -> "RainLayer":
        pop = rain_population(seed, self.n_drops, rate_mm_h=max(self.rate_mm_h, 1e-6), wind=self.wind,
                              d_min_mm=self.min_drop_mm, up=scene.up)
        return RainLayer(self, scene, pop)


@register
@dataclass(frozen=True)
class Snowfall(WeatherConfig):
    """Falling snow flakes (combine with gw.Snow for snow cover)."""

    name: ClassVar[str] = "snowfall"

    count: int = 16_000
    """Flakes in the spawn box (WeatherCity's 16,000)."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Wind velocity, m/s, world axes."""
    turbulence: float = 0.3
    """Sway of each flake about its drift, metres (a sum of slow sinusoids)."""
    fall_speed_m_s: float = 1.0
    """Mean fall speed of the flakes, m/s (aggregates fall at about 1 m/s)."""
    exposure_s: float = SNOW_LOOK.exposure_s
    """Camera exposure in seconds (motion blur of a flake)."""
    color: tuple[float, float, float] = SNOW_LOOK.color
    """Linear RGB of a flake (WeatherCity's)."""
    opacity: float = SNOW_LOOK.opacity
    """Peak opacity of a flake (WeatherCity's)."""
    box_m: tuple[float, float, float] = (14.0, 14.0, 7.0)
    """Size of the spawn box that follows the camera, metres (x, y, up)."""
    box_ahead_m: float = 6.0
    """How far the box's centre sits in front of the camera, metres."""

    def __post_init__(self) -> None:
        _check_count("snowfall.count", self.count)
        set_frozen(self, "wind", check_vector("snowfall.wind", self.wind, 3))
        check_positive("snowfall.turbulence", self.turbulence, allow_zero=True)
        check_positive("snowfall.fall_speed_m_s", self.fall_speed_m_s)
        check_positive("snowfall.exposure_s", self.exposure_s, allow_zero=True)
        set_frozen(self, "color", check_color("snowfall.color", self.color))
        check_range("snowfall.opacity", self.opacity, 0.0, 1.0)
        set_frozen(self, "box_m", _check_box("snowfall.box_m", self.box_m))
        check_positive("snowfall.box_ahead_m", self.box_ahead_m, allow_zero=True)

    def prepare(self, scene, cameras, *, seed: int = 0) -> "FallingLayer":
        pop = snow_population(seed, self.count, fall_speed_m_s=self.fall_speed_m_s, wind=self.wind,
                              turbulence_m=self.turbulence, up=scene.up)
        look = ParticleLook(self.color, self.opacity, self.exposure_s)
        return FallingLayer(self.name, scene, pop, look, self.box_m, self.box_ahead_m)


# --- layers ------------------------------------------------------------------------------------
class FallingLayer(WeatherLayer):
    """Falling particles over the frame, sheltered by the scene. Built by `prepare`."""

    def __init__(self, name: str, scene, pop: Population, look: ParticleLook, box_m, box_ahead_m: float):
        self.name = name
        self.pop = pop
        self.look = look
        self.box_m = box_m
        self.box_ahead_m = box_ahead_m
        self.up = np.asarray(scene.up, np.float64)
        # the fall map is also what decides which surfaces get wet, so it is made even for
        # zero particles; an empty scene shelters nothing
        self.fall_map = (build_fall_map(scene.caster, scene.bounds, up=self.up, fall_dir=_mean_fall_dir(pop, self.up),
                                        where=name)
                         if scene.n_faces else None)

    def box_for(self, camera) -> SpawnBox:
        return camera_box(camera.origin, camera.forward, size_m=self.box_m, ahead_m=self.box_ahead_m,
                          lift_m=self.box_m[2] / 4, up=self.up)

    def particles(self, ctx, buf) -> ParticleSplats | None:
        if len(self.pop) == 0:
            return None  # zero particles change nothing
        splats, _ = particle_splats(self.pop, ctx.t, ctx.camera, box=self.box_for(ctx.camera), look=self.look,
                                    fall_map=self.fall_map, camera_velocity=ctx.camera_velocity)
        return drop_submerged(splats, ctx.tracer.layers, ctx.t)

    def describe(self) -> dict:
        return {"particles": len(self.pop), "box_m": list(self.box_m),
                "fall_dir": None if self.fall_map is None else self.fall_map.fall_dir.tolist()}


class RainLayer(FallingLayer):
    """Rain: streaks, plus wet, glossy upward-facing surfaces and puddles."""

    def __init__(self, config: Rain, scene, pop: Population):
        look = ParticleLook(config.color, config.opacity, config.exposure_s)
        super().__init__(config.name, scene, pop, look, config.box_m, config.box_ahead_m)
        self.config = config
        self.puddle_map = (build_puddle_map(scene.caster, scene.face_labels, scene.bounds, up=self.up, fill=config.puddles)
                           if scene.n_faces and config.puddles > 0 else None)

    def describe(self) -> dict:
        d = super().describe()
        if self.puddle_map is not None:
            wet = self.puddle_map.depth > PUDDLE_MIN_DEPTH_M
            d["puddle_area_m2"] = float(wet.sum() * self.puddle_map.cell_m**2)
        return d

    def _weights(self, hits, dirs, labels):
        return wet_weights(hits.normal, dirs, hits.point, hits.hit, labels, up=self.up, wetness=self.config.wetness,
                           fall_map=self.fall_map, puddle_map=self.puddle_map)

    def shade_surface(self, tracer, origins, dirs, hits, labels, rgb):
        """Wet upward-facing surfaces the rain reaches are darker, on every path (primary and
        secondary); their mirror reflection is added to primary rays in `apply_interface`."""
        if self.config.wetness == 0 and self.puddle_map is None:
            return rgb
        ww = self._weights(hits, dirs, labels)
        sel = np.flatnonzero(ww.wet > 0)
        if len(sel) == 0:
            return rgb
        out = rgb.copy()
        w = ww.wet[sel, None]
        out[sel] = rgb[sel] * (1.0 - w + w * wet_albedo_ratio(tracer.albedo(hits.take(sel))))
        return out

    def apply_interface(self, ctx, buf) -> None:
        """The mirror reflection of wet films and puddles, for the frame's primary rays (where
        the pixel layout lets a rough film's neighbours share rays, `reflection_block_px`).
        Reflected rays go up and see only surfaces facing down, which are never reflected
        again: no recursion."""
        if self.config.wetness == 0 and self.puddle_map is None:
            return
        ww = self._weights(buf.hits, buf.dirs, buf.labels)
        glossy, source = shared_reflections(ww.gloss, ww.puddle, buf.labels, buf.depth, ww.mirror_normal,
                                            h=buf.h, w=buf.w, block=self.config.reflection_block_px)
        if len(glossy) == 0:
            return
        refl = trace_reflections(ctx.tracer, buf.dirs, buf.hits.point, ww, source)
        g = ww.gloss[glossy, None]
        buf.rgb[glossy] = buf.rgb[glossy] * (1.0 - g) + g * refl
