"""A new weather is one folder: written into a temporary directory outside geoweather, imported,
it is registered (WEATHERS), gets its CLI flags and TOML table, and renders — with no file of
geoweather edited. (A built-in weather adds one line to geoweather/weather/__init__.py, the
import that registers it.)"""
import sys
import textwrap

import numpy as np
import pytest

import geoweather as gw
from geoweather.weather import WEATHERS

ROOM = '''
"""Dim: a test weather that halves every path's radiance (a grey medium, no in-scatter)."""
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoweather.contracts import Medium
from geoweather.weather.base import WeatherConfig, WeatherLayer, register


class HalfMedium(Medium):
    def __init__(self, factor):
        self.factor = np.float32(factor)

    def attenuate(self, radiance, origins, dirs, dist):
        return radiance * self.factor


class DimLayer(WeatherLayer):
    name = "dim"

    def __init__(self, factor):
        self.medium = HalfMedium(factor)


@register
@dataclass(frozen=True)
class Dim(WeatherConfig):
    """Scales all radiance by a factor (a test weather)."""

    name: ClassVar[str] = "dim"
    factor: float = 0.5
    """Radiance scale, unitless."""

    def prepare(self, scene, cameras, *, seed=0):
        return DimLayer(self.factor)
'''


@pytest.fixture
def dim_room(tmp_path, monkeypatch):
    room = tmp_path / "dim_room"
    room.mkdir()
    (room / "__init__.py").write_text(textwrap.dedent(ROOM))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr("geoweather.weather.base.WEATHERS", dict(WEATHERS))
    import geoweather.weather.base as base

    monkeypatch.setattr("geoweather.weather.WEATHERS", base.WEATHERS)
    import dim_room

    yield dim_room, room
    sys.modules.pop("dim_room", None)


def test_a_weather_in_one_new_folder_registers_and_renders(dim_room, tmp_path):
    mod, room = dim_room
    assert [p.name for p in room.iterdir() if p.suffix == ".py"] == ["__init__.py"]  # the whole weather
    from geoweather.weather import WEATHERS as reg

    assert reg["dim"] is mod.Dim and "dim" not in WEATHERS
    from geoweather.cli import build_parser, weathers_from

    args = build_parser().parse_args(["simulate", "--dim-factor", "0.25", "--out", str(tmp_path / "r")])
    (cfg,) = weathers_from(args, {})
    assert cfg == mod.Dim(factor=0.25)
    clear = gw.simulate("synthetic:plane", [], resolution=(16, 12), n_frames=1, progress=False)[0]
    dim = gw.simulate("synthetic:plane", [mod.Dim()], resolution=(16, 12), n_frames=1, progress=False)[0]
    assert np.array_equal(dim.rgb, clear.rgb * np.float32(0.5))  # the medium halves every pixel, exactly
    assert np.array_equal(dim.depth, clear.depth) and np.array_equal(dim.labels, clear.labels)
