"""The gallery has one picture per registered weather, and shows a new weather's preview items
without being told about it (as flood, snow and rain will register themselves)."""
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from geoweather.weather import WEATHERS
from geoweather.weather.base import WeatherConfig, WeatherLayer
from viewers.gallery import gallery, weathers
from viewers.preview import PreviewItem


class _PondLayer(WeatherLayer):
    name = "pond"

    def preview(self, t):
        s = 3.0
        verts = np.array([[-s, -s, 0.2], [s, -s, 0.2], [s, s, 0.2], [-s, s, 0.2]], np.float32)
        return [PreviewItem("water", "mesh", verts, [[0, 1, 2], [0, 2, 3]], (0.8, 0.0, 0.8))]


@dataclass(frozen=True)
class _Pond(WeatherConfig):
    name: ClassVar[str] = "pond"

    def prepare(self, scene, cameras, *, seed=0):
        return _PondLayer()


@dataclass(frozen=True)
class _NeedsLevel(WeatherConfig):
    name: ClassVar[str] = "needs_level"
    level_m: float

    def prepare(self, scene, cameras, *, seed=0):
        raise AssertionError("never prepared: it has no default")


def test_every_registered_weather_with_defaults_gets_a_picture(monkeypatch, tmp_path):
    monkeypatch.setitem(WEATHERS, "pond", _Pond)
    monkeypatch.setitem(WEATHERS, "needs_level", _NeedsLevel)
    assert [n for n, _ in weathers()] == ["clear", *[n for n in WEATHERS if n != "needs_level"]]
    paths = gallery(tmp_path, scene="synthetic:plane", camera_index=0, path_frames=2, window=(128, 48))
    assert [p.name for p in paths] == [f"plane_{n}.png" for n, _ in weathers()]
    pond = cv2.imread(str(tmp_path / "plane_pond.png"))[..., ::-1]
    left = pond[:, :64].astype(float)
    magenta = (left[..., 0] > 60) & (left[..., 1] < 0.2 * left[..., 0]) & (left[..., 2] > 0.5 * left[..., 0])
    assert magenta.sum() > 100  # the new weather's water is in its picture
    clear = cv2.imread(str(tmp_path / "plane_clear.png"))[..., ::-1]
    assert not ((clear[..., 1] < 0.2 * clear[..., 0]) & (clear[..., 0] > 60)).any()
    index = (tmp_path / "index.md").read_text()
    assert "![pond](plane_pond.png)" in index and "needs_level" not in index
