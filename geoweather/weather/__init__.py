"""Weathers: each a frozen config whose `prepare` returns a per-frame `WeatherLayer`.

One room (sub-package) per weather: `flood/`, `snow/`, `precipitation/` (rain, snowfall),
`media/` (fog, smog).

Importing this package registers every built-in weather in `WEATHERS` (name -> config class).
"""
from .base import WEATHERS, ExtraGeometry, FrameContext, Medium, ParticleLayer, ParticleSplats, WeatherConfig, WeatherLayer, register
from .media import Fog, Smog
from .flood import Flood
from .precipitation import Rain, Snowfall
from .snow import Snow

__all__ = [
    "WEATHERS",
    "ExtraGeometry",
    "Flood",
    "Fog",
    "FrameContext",
    "Medium",
    "ParticleLayer",
    "ParticleSplats",
    "Rain",
    "Smog",
    "Snowfall",
    "Snow",
    "WeatherConfig",
    "WeatherLayer",
    "register",
]
