"""The precipitation room's preview (`viewers.previews`): rain drops and snow flakes as points
where the renderer's particle function puts them at t, and the rain rate and flake count sliders."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np

from geoweather.config import ConfigError
from geoweather.physics.particles import Population, particle_state, rain_population
from geoweather.weather.precipitation import mean_fall_dir
from geoweather.weather.precipitation.rain import FallingLayer, RainLayer
from geoweather.weather.precipitation.shelter import PARTICLE_TOL_M

from ..preview import CONTROL_ADAPTERS, ITEM_ADAPTERS, Control, PreviewContext, PreviewItem, bind_context, slider_range

RAIN_RATE_RANGE_MM_H = (0.0, 25.0)
"""Drizzle to heavy rain (at 25 mm/h, ~230,000 drops of >= 1.5 mm in the default spawn box)."""
RAIN_RATE_MIN_WITH_COUNT_MM_H = 0.1
"""With an explicit drop count the rate cannot be 0 (drops need one): the slider starts here."""
PARTICLE_OPACITY = 0.6
"""Points stand in for streaks and flakes far larger on screen than a Gaussian's peak opacity
suggests; this keeps dense rain see-through in the raster view."""


def falling_points(layer: FallingLayer, t: float, context: PreviewContext | None) -> np.ndarray:
    """(N, 3) float64: the particles the renderer draws at time t for the path camera rendered
    at t (their spawn box follows it), less those the fall map shelters. Not cut at that camera's
    near plane: the viewer looks from anywhere. No path camera: none."""
    if context is None:
        raise ConfigError(f"{layer.name}: particles fill a camera's spawn box; previewing them needs the camera "
                          "path (pass context=PreviewContext(scene, cameras) or call preview_controls first)")
    k = context.path_index(t)
    if k is None or len(layer.pop) == 0:  # no camera to place the box, or zero particles
        return np.zeros((0, 3))
    p = particle_state(layer.pop, t, layer.box_for(context.cameras[k])).positions
    if layer.fall_map is not None:
        p = p[~layer.fall_map.sheltered(p, tol_m=PARTICLE_TOL_M)]
    return p


def falling_items(layer: FallingLayer, t: float, context: PreviewContext | None) -> list[PreviewItem]:
    p = falling_points(layer, t, context)
    if len(p) == 0:  # zero particles (or all sheltered): nothing to draw
        return []
    name = "drops" if isinstance(layer, RainLayer) else "flakes"
    return [PreviewItem(name, "points", p, None, layer.look.color, PARTICLE_OPACITY)]


def first_particles(pop: Population, n: int) -> Population:
    """The first n particles of `pop`: exactly the population of n (each particle's constants are
    a function of (seed, index) only, `physics.particles.uniforms`)."""
    return Population(*(getattr(pop, f.name)[:n] for f in dataclasses.fields(Population)))


def with_population(layer: FallingLayer, pop: Population, **attrs) -> FallingLayer | None:
    """A copy of `layer` with another population (and attrs), sharing its fall map (and puddle
    map) — or None where the new population's mean fall direction differs, so the fall map,
    which is made along it, would not be the one a new layer gets."""
    fm = layer.fall_map
    if fm is not None and not np.array_equal(mean_fall_dir(pop, layer.up), fm.fall_dir):
        return None
    new = copy.copy(layer)  # a new layer; the old one is not touched
    new.pop = pop
    for k, v in attrs.items():
        setattr(new, k, v)
    return new


def rain_controls(layer: RainLayer, *, scene, cameras, seed: int) -> list[Control]:
    """rate_mm_h: new drop sizes, speeds and (unless `count` is set) number, drawn as `Rain.prepare`
    draws them; the shelter and puddle maps are kept unless the fall direction changes (wind)."""
    cfg = layer.config
    ctx = PreviewContext(scene, tuple(cameras), seed)
    lo = RAIN_RATE_MIN_WITH_COUNT_MM_H if cfg.count else RAIN_RATE_RANGE_MM_H[0]

    def rebuild(v: float) -> RainLayer:
        new_cfg = dataclasses.replace(cfg, rate_mm_h=float(v))
        spawned = new_cfg.spawn(scene)  # the scene's count: 1 / k the density in a box chosen for its scale
        pop = rain_population(seed, spawned.count, rate_mm_h=max(new_cfg.rate_mm_h, 1e-6), wind=new_cfg.wind,
                              d_min_mm=new_cfg.min_drop_mm, up=scene.up)
        new = with_population(layer, pop, config=new_cfg, box_from=spawned.how)
        return bind_context(new if new is not None else new_cfg.prepare(scene, cameras, seed=seed), ctx)

    return [Control("rate_mm_h", *slider_range(lo, RAIN_RATE_RANGE_MM_H[1], cfg.rate_mm_h), cfg.rate_mm_h, rebuild)]


def snowfall_controls(layer: FallingLayer, *, scene, cameras, seed: int) -> list[Control]:
    """count: the first `count` flakes of the prepared population (0 .. its size; more would need
    the Snowfall config, which the layer does not keep)."""
    n = len(layer.pop)
    if n == 0:  # nothing to thin out
        return []
    ctx = PreviewContext(scene, tuple(cameras), seed)

    def rebuild(v: float) -> FallingLayer:
        pop = first_particles(layer.pop, int(round(v)))
        new = with_population(layer, pop)
        if new is None:  # the mean drift of fewer flakes points elsewhere: a new fall map
            new = FallingLayer(layer.name, scene, pop, layer.look, layer.box_m, layer.box_ahead_m)
        return bind_context(new, ctx)

    return [Control("count", 0.0, float(n), float(n), rebuild)]


ITEM_ADAPTERS.append((FallingLayer, falling_items))  # rain too (RainLayer is one)
CONTROL_ADAPTERS.extend([
    (RainLayer, rain_controls),  # before FallingLayer, which it is
    (FallingLayer, snowfall_controls),
])
