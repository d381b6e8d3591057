"""Falling weather's room: rain (`rain`, with the falling-particle machinery) and snowfall
(`snowfall`) particles, what shelters a point from the
fall (`shelter`), the wet streets and puddles that rain leaves (`wet`) and heavy rain's far
drops merged (`merge`).

`mean_fall_dir(population, up)` is the room's public name for the fall direction its shelter map
is built along, for callers outside the room (the viewer's preview draws the same map).
The numba kernels' numpy twins are in `_reference`; `sheltered_reference` (the shelter map's
per-point definition) is public for the bench's shelter row."""
from .rain import FallingLayer, Rain, RainLayer
from .snowfall import Snowfall
from .rain import _mean_fall_dir as mean_fall_dir
from ._reference import sheltered_reference

__all__ = ["FallingLayer", "Rain", "RainLayer", "Snowfall", "mean_fall_dir", "sheltered_reference"]
