"""Falling weather's room: rain and snowfall particles (`rain`), what shelters a point from the
fall (`shelter`) and the wet streets and puddles that rain leaves (`wet`).

`mean_fall_dir(population, up)` is the room's public name for the fall direction its shelter map
is built along, for callers outside the room (the viewer's preview draws the same map)."""
from .rain import FallingLayer, Rain, RainLayer, Snowfall
from .rain import _mean_fall_dir as mean_fall_dir

__all__ = ["FallingLayer", "Rain", "RainLayer", "Snowfall", "mean_fall_dir"]
