"""Preview items and sliders of geoweather's weather rooms, one module per room, found by the
room's name: `viewers.previews.ROOM` for each sub-package ROOM of `geoweather.weather` that has
one (geoweather never imports viewers, so a room's preview lives here, under its name). Each
module registers its adapters in `viewers.preview`'s ITEM_ADAPTERS and CONTROL_ADAPTERS.

| room | layer | items at time t | controls |
|---|---|---|---|
| flood | FloodLayer | "water": the surface as a mesh, heights from `physics.waves.height` (the wave function the renderer's ray kernel solves) at t; in basin mode only the cells the flood fill marks wet. "ground_plane": the fitted ground, a translucent quad | level_m, wave_amplitude_m |
| snow | SnowLayer | "snow": the cover mesh, the very `ExtraGeometry` the renderer traces, in the cover's albedo | depth_m |
| precipitation | RainLayer | "drops": the drops as points, `physics.particles.particle_state` in the spawn box of the path camera rendered at t, less those the fall map shelters | rate_mm_h |
| precipitation | FallingLayer (snowfall) | "flakes": the same, for flakes | count |

What a slider recomputes is what it changes, and the heavy state of the layer it replaces is
reused: a new level is the stored ground plane shifted (and, in basin mode, the stored height map
flood-filled again, by the flood's own stages), never a new RANSAC fit or height map; a new
amplitude is a new wave field only; a new rain rate or flake count is a new population only, with
the shelter and puddle maps of the old layer, unless the mean fall direction changes (wind), where
the layer is made anew. The snow depth changes the whole cover (visibility, metaballs, marching
cubes): a new `prepare`. Fog and smog's slider is in `viewers.preview` itself.
"""
from __future__ import annotations

import importlib
import importlib.util
import pkgutil


def room_modules() -> list[str]:
    """`viewers.previews.ROOM` for every weather room ROOM that has one, sorted by name."""
    from geoweather import weather

    return [f"viewers.previews.{m.name}" for m in sorted(pkgutil.iter_modules(weather.__path__), key=lambda m: m.name)
            if m.ispkg and importlib.util.find_spec(f"viewers.previews.{m.name}") is not None]


def load() -> list[str]:
    """Import every room's preview module (each registers its adapters once). -> their names."""
    names = room_modules()
    for name in names:
        importlib.import_module(name)
    return names
