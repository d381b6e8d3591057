"""Participating media's room: fog and smog (`fog`), Beer–Lambert on every path segment."""
from .fog import Fog, FogLayer, Smog

__all__ = ["Fog", "FogLayer", "Smog"]
