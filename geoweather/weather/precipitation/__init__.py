"""Falling weather's room: rain and snowfall particles (`rain`), what shelters a point from the
fall (`shelter`) and the wet streets and puddles that rain leaves (`wet`)."""
from .rain import FallingLayer, Rain, RainLayer, Snowfall

__all__ = ["FallingLayer", "Rain", "RainLayer", "Snowfall"]
