"""The flood room's preview (`viewers.previews`): the water surface as a mesh with the renderer's
own wave heights, the fitted ground plane, and the level and amplitude sliders, which rebuild the
layer through the flood's own stages (`geoweather.weather.flood.stages`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from geoweather.config import ConfigError
from geoweather.geometry.basin import HeightMap
from geoweather.geometry.planes import Plane
from geoweather.physics import waves
from geoweather.weather.flood import stages as flood_stages
from geoweather.weather.flood.flood import FloodLayer
from geoweather.weather.flood.water import WaterSurface
from geoweather.weather.flood.water import plane_extent as water_plane_extent

from ..preview import CONTROL_ADAPTERS, ITEM_ADAPTERS, Control, PreviewContext, PreviewItem, bind_context, slider_range

WATER_COLOR = (0.03, 0.20, 0.42)
"""Linear RGB of the water mesh: a deep blue that neither the street, its sky nor snow has (the
flood's own `color` is the water body's near-black radiance, unreadable in a raster view)."""
WATER_OPACITY = 0.85
GROUND_PLANE_COLOR = (1.0, 0.45, 0.05)
GROUND_PLANE_OPACITY = 0.3
MAX_WATER_VERTICES = 1 << 16
"""The plane-mode water grid over the scene's footprint has at most this many vertices (the
time slider re-evaluates the waves at every one)."""
WAVE_SAMPLES_PER_WAVELENGTH = 8
"""...and needs no more than this many per shortest wavelength."""
WAVE_CHUNK = 8192
"""Points per `waves.height` call: OpenBLAS spreads larger (N, 2) @ (2, K) products over
threads, ~4x slower than one thread on a busy 2-core machine (measured: 163k points, 42 ms in
chunks against 160 ms at once; the values are bitwise the same)."""
LEVEL_RANGE_M = (-0.5, 3.0)
"""Slider range of the water level above the fitted ground: a little below it to a storm surge."""
WAVE_AMPLITUDE_RANGE_M = (0.0, 0.3)
"""Highest crest: calm water to a rough, wind-driven surface in a street."""


# --- flood ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WaterGrid:
    """Where the water mesh has vertices: plane coordinates xy (V, 2) float64 (each exactly a
    float32 value, so a level plane's vertices carry them unrounded) and faces (F, 3) int64."""

    xy: np.ndarray
    faces: np.ndarray


def plane_extent(plane: Plane, bounds: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1): the footprint of the box `bounds` (2, 3) in `plane`'s (e1, e2) frame
    (the flood's own `water.plane_extent`, as a tuple)."""
    (x0, y0), (x1, y1) = water_plane_extent(plane, bounds)
    return float(x0), float(x1), float(y0), float(y1)


def quad_faces(nx: int, ny: int, cells: np.ndarray | None = None) -> np.ndarray:
    """Two triangles per cell of an nx x ny grid whose (nx + 1) x (ny + 1) corners are numbered
    i (ny + 1) + j; only the cells (K,) flat indices i ny + j if given. -> (2K, 3) int64,
    counter-clockwise seen from +e1 x e2 (the plane's normal)."""
    if cells is None:
        cells = np.arange(nx * ny)
    i, j = np.divmod(np.asarray(cells, np.int64), ny)
    a = i * (ny + 1) + j  # corner (i, j)
    b, c, d = a + (ny + 1), a + (ny + 2), a + 1  # (i+1, j), (i+1, j+1), (i, j+1)
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def plane_grid(surface: WaterSurface, bounds: np.ndarray) -> WaterGrid:
    """A regular grid over the scene's footprint for an unbounded water plane: as fine as the
    shortest wave needs (WAVE_SAMPLES_PER_WAVELENGTH), at most MAX_WATER_VERTICES; calm water
    is one quad."""
    x0, x1, y0, y1 = plane_extent(surface.level_plane, bounds)
    w, h = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    field = surface.field
    if field.max_height == 0.0:  # calm water: flat, two triangles cover it exactly
        nx = ny = 1
    else:
        need = 2.0 * np.pi / float(np.linalg.norm(field.k, axis=1).max()) / WAVE_SAMPLES_PER_WAVELENGTH
        cell = max(need, np.sqrt(w * h / MAX_WATER_VERTICES))
        nx, ny = max(int(np.ceil(w / cell)), 1), max(int(np.ceil(h / cell)), 1)
    xs = np.linspace(x0, x1, nx + 1).astype(np.float32).astype(np.float64)
    ys = np.linspace(y0, y1, ny + 1).astype(np.float32).astype(np.float64)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return WaterGrid(np.stack([X.ravel(), Y.ravel()], 1), quad_faces(nx, ny))


def basin_grid(wet_map: HeightMap, wet: np.ndarray) -> WaterGrid:
    """The cells of the flood's height map where water stands (`wet` (nx, ny) bool, as the
    renderer's `WaterSurface.is_wet` reads it), with their corners; corners no wet cell uses
    are left out."""
    nx, ny = wet.shape
    faces = quad_faces(nx, ny, np.flatnonzero(wet.ravel()))
    used = np.zeros((nx + 1) * (ny + 1), bool)
    used[faces.ravel()] = True
    corners = np.flatnonzero(used)
    local = np.cumsum(used) - 1  # corner id -> its index among the used corners
    i, j = np.divmod(corners, ny + 1)
    xy = np.stack([wet_map.x0 + i * wet_map.cell_m, wet_map.y0 + j * wet_map.cell_m], 1)
    return WaterGrid(xy.astype(np.float32).astype(np.float64), local[faces])


class HeightMemo:
    """The last few `waves.height(field, xy, t)`, found again by the identity of the field and
    equal (xy, t): a level change keeps its layer's wave field (`flood_with`), so moving the
    level slider translates the water without evaluating the waves again. A memo of a pure
    function: what it returns is what the function returns."""

    def __init__(self, size: int = 4):
        self.size = int(size)
        self.entries: list[tuple[waves.WaveField, np.ndarray, float, np.ndarray]] = []

    def height(self, field: waves.WaveField, xy: np.ndarray, t: float) -> np.ndarray:
        for f, x, tt, h in self.entries:
            if f is field and tt == t and x.shape == xy.shape and np.array_equal(x, xy):
                return h
        # In row chunks: the same function on fewer points at a time (its values do not depend
        # on the batch), where OpenBLAS keeps the (N, 2) @ (2, K) product on one thread.
        h = np.concatenate([waves.height(field, xy[i: i + WAVE_CHUNK], t) for i in range(0, len(xy), WAVE_CHUNK)]
                           or [np.zeros(0)])
        h.flags.writeable = False
        self.entries = [(field, xy, float(t), h)] + self.entries[: self.size - 1]
        return h


WAVE_HEIGHTS = HeightMemo()


def water_vertices(surface: WaterSurface, xy: np.ndarray, t: float) -> np.ndarray:
    """World points of the water surface over plane coordinates xy (N, 2) at time t: the mean
    plane's origin + x e1 + y e2 + h(x, y, t) n, h the renderer's wave height. -> (N, 3) float64."""
    e1, e2, n = surface.frame
    h = WAVE_HEIGHTS.height(surface.field, xy, t)
    return surface.level_plane.origin + xy[:, :1] * e1 + xy[:, 1:] * e2 + h[:, None] * n


def flood_grid(layer: FloodLayer, context: PreviewContext | None) -> tuple[WaterGrid, tuple[float, float, float, float]]:
    """The water grid of `layer` and the extent (x0, x1, y0, y1) of its ground-plane quad."""
    s = layer.surface
    if s.wet is not None:  # basin mode: the height map's wet cells (water beyond it is off the scene)
        m = s.wet_map
        nx, ny = m.heights.shape
        extent = (m.x0, m.x0 + nx * m.cell_m, m.y0, m.y0 + ny * m.cell_m)
        return basin_grid(m, s.wet), extent
    if context is None:
        raise ConfigError(f"{layer.name}: an unbounded water plane needs the scene's bounds to be previewed "
                          "(pass context=PreviewContext(scene) or call preview_controls first)")
    return plane_grid(s, context.scene.bounds), plane_extent(s.level_plane, context.scene.bounds)


def flood_items(layer: FloodLayer, t: float, context: PreviewContext | None) -> list[PreviewItem]:
    grid, (x0, x1, y0, y1) = flood_grid(layer, context)
    items = []
    if len(grid.faces):  # a basin with no wet cell shows no water
        items.append(PreviewItem("water", "mesh", water_vertices(layer.surface, grid.xy, t), grid.faces,
                                 WATER_COLOR, WATER_OPACITY))
    g = layer.ground
    e1, e2 = g.frame()
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    quad = g.origin + corners[:, :1] * e1 + corners[:, 1:] * e2
    items.append(PreviewItem("ground_plane", "mesh", quad, [[0, 1, 2], [0, 2, 3]], GROUND_PLANE_COLOR,
                             GROUND_PLANE_OPACITY))
    return items


def flood_with(layer: FloodLayer, *, seed: int, level_m: float | None = None,
               wave_amplitude_m: float | None = None) -> FloodLayer:
    """A new FloodLayer with another level and/or wave amplitude, reusing the old one's fitted
    ground (and fit record) and, in basin mode, its height map: the level is the ground shifted
    along its normal; the wave field is drawn again only if the amplitude changes. The stages are
`Flood.prepare`'s own (`weather.flood.stages`): the viewer never re-implements them."""
    cfg = layer.config
    changes = {k: float(v) for k, v in (("level_m", level_m), ("wave_amplitude_m", wave_amplitude_m)) if v is not None}
    new_cfg = dataclasses.replace(cfg, **changes)
    s = layer.surface
    level_plane = layer.ground.shifted(new_cfg.level_m)
    field = s.field if new_cfg.wave_amplitude_m == cfg.wave_amplitude_m else flood_stages.wave_field(new_cfg, level_plane, seed=seed)
    wet = s.wet
    if cfg.mode == "basin" and s.wet is not None and new_cfg.level_m != cfg.level_m:  # a table top's wet cells do not move with the level
        wet = flood_stages.basin_wet(s.wet_map, new_cfg.level_m, flood_stages.basin_sources(new_cfg.sources_xy, s.wet_map))
    surface = dataclasses.replace(s, level_plane=level_plane, field=field, wet=wet)
    return FloodLayer(new_cfg, surface, ground=layer.ground, fit=layer.fit, ground_from=layer.ground_from,
                      level_from=layer.level_from if new_cfg.level_m == cfg.level_m else "given")


def flood_controls(layer: FloodLayer, *, scene, cameras, seed: int) -> list[Control]:
    cfg = layer.config
    ctx = PreviewContext(scene, tuple(cameras), seed)

    def level(v: float) -> FloodLayer:
        return bind_context(flood_with(layer, seed=seed, level_m=v), ctx)

    def amplitude(v: float) -> FloodLayer:
        return bind_context(flood_with(layer, seed=seed, wave_amplitude_m=v), ctx)

    return [Control("level_m", *slider_range(*LEVEL_RANGE_M, cfg.level_m), cfg.level_m, level),
            Control("wave_amplitude_m", *slider_range(*WAVE_AMPLITUDE_RANGE_M, cfg.wave_amplitude_m), cfg.wave_amplitude_m,
                    amplitude)]


ITEM_ADAPTERS.append((FloodLayer, flood_items))
CONTROL_ADAPTERS.append((FloodLayer, flood_controls))
