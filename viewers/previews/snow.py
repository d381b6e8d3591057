"""The snow room's preview (`viewers.previews`): the cover mesh the renderer traces, in its albedo,
and the depth slider (a new prepare)."""
from __future__ import annotations

import dataclasses

import numpy as np

from geoweather.physics.snow_shading import snow_albedo
from geoweather.render.prepare import prepare_layer
from geoweather.weather.snow.snow import MAX_DEPTH_PER_RADIUS, SnowLayer

from ..preview import CONTROL_ADAPTERS, ITEM_ADAPTERS, Control, PreviewContext, PreviewItem

def snow_items(layer: SnowLayer, t: float, context: PreviewContext | None) -> list[PreviewItem]:
    """The cover mesh the renderer traces (none for no snow), in the cover's albedo at its
    vertices (`SnowLayer.cover_albedo` there: Eq. 19's (c + c0) / (1 + c0) x color; the viewer
    lights items itself, so the baked, sunlit radiance would be shaded twice)."""
    geo = [g for g in layer.geometry() if g.name == "snow"]
    if not geo:
        return []
    g = geo[0]
    cfg = layer.config
    rgb = snow_albedo(layer.cover.vertex_grey, cfg.c0)[:, None] * np.asarray(cfg.color, np.float32)
    return [PreviewItem("snow", "mesh", g.vertices, g.faces, np.clip(rgb, 0.0, 1.0), 1.0)]


def snow_controls(layer: SnowLayer, *, scene, cameras, seed: int) -> list[Control]:
    """depth_m: a new cover is a new prepare (seconds on the street: visibility, marching cubes)."""
    cfg = layer.config
    hi = MAX_DEPTH_PER_RADIUS * cfg.metaball_size_m

    def rebuild(v: float) -> SnowLayer:
        return prepare_layer(dataclasses.replace(cfg, depth_m=float(v)), scene, cameras, seed=seed)

    return [Control("depth_m", 0.0, hi, cfg.depth_m, rebuild)]


ITEM_ADAPTERS.append((SnowLayer, snow_items))
CONTROL_ADAPTERS.append((SnowLayer, snow_controls))
