"""The preview protocol: items and controls are validated; layers without it show nothing;
the spine's fog gets a visibility control whose rebuild is Koschmieder-exact."""
import dataclasses

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.physics.media import KOSCHMIEDER
from geoweather.weather.base import WeatherLayer
from viewers.preview import Control, PreviewItem, preview_controls, preview_items

TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)


def test_a_mesh_item_normalises_dtypes():
    it = PreviewItem("water", "mesh", TRI.astype(np.float64), [[0, 1, 2]], (0.1, 0.2, 0.3), 0.5)
    assert it.vertices.dtype == np.float32 and it.faces.dtype == np.int64 and it.color.dtype == np.float32
    assert not it.per_vertex_color
    assert PreviewItem("drops", "points", TRI, None, np.ones((3, 3)) * 0.5).per_vertex_color


@pytest.mark.parametrize("kwargs, match", [
    (dict(kind="glyphs"), "kind"),
    (dict(vertices=np.zeros((3, 2))), "vertices"),
    (dict(vertices=np.full((3, 3), np.nan)), "non-finite"),
    (dict(faces=None), "needs faces"),
    (dict(faces=[[0, 1, 3]]), "out of range"),
    (dict(color=(1.2, 0, 0)), "linear RGB"),
    (dict(color=np.zeros((2, 3))), "color must be"),
    (dict(opacity=1.5), "opacity"),
])
def test_bad_items_are_one_line_errors(kwargs, match):
    args = dict(name="w", kind="mesh", vertices=TRI, faces=[[0, 1, 2]], color=(0.5, 0.5, 0.5), opacity=1.0)
    with pytest.raises(ConfigError, match=match):
        PreviewItem(**{**args, **kwargs})


def test_points_take_no_faces():
    with pytest.raises(ConfigError, match="no faces"):
        PreviewItem("drops", "points", TRI, [[0, 1, 2]], (1, 1, 1))


@pytest.mark.parametrize("lo, hi, value", [(1, 1, 1), (0, 1, 2), (0, float("inf"), 0)])
def test_bad_controls(lo, hi, value):
    with pytest.raises(ConfigError):
        Control("level_m", lo, hi, value, rebuild=lambda v: None)


class _NoPreview(WeatherLayer):
    name = "plain"


class _Twice(WeatherLayer):
    name = "twice"

    def preview(self, t):
        return [PreviewItem("a", "points", TRI, None, (1, 1, 1))] * 2


def test_a_layer_without_preview_shows_nothing():
    assert preview_items(_NoPreview(), 0.0) == []
    assert preview_controls(_NoPreview(), scene=None, cameras=[], seed=0) == []


def test_duplicate_item_names_are_an_error():
    with pytest.raises(ConfigError, match="duplicate"):
        preview_items(_Twice(), 0.0)


@pytest.mark.parametrize("config", [gw.Fog(visibility_m=80.0), gw.Fog(density_per_m=0.05), gw.Smog()])
def test_fog_visibility_control_rebuilds_with_koschmieder_sigma(config):
    layer = config.prepare(None, [])
    (ctrl,) = preview_controls(layer, scene=None, cameras=[], seed=0)
    assert ctrl.name == "visibility_m"
    assert ctrl.value == pytest.approx(KOSCHMIEDER / config.sigma, rel=1e-12)
    new = ctrl.rebuild(42.0)
    assert new.medium.sigma == pytest.approx(KOSCHMIEDER / 42.0, rel=1e-12)
    # everything else about the fog is kept: colour (smog stays brown), height falloff
    assert dataclasses.replace(new.config, visibility_m=None, density_per_m=1.0) == \
        dataclasses.replace(config, visibility_m=None, density_per_m=1.0)
    assert type(new.config) is type(config)


def test_zero_density_fog_starts_its_slider_at_the_clearest():
    layer = gw.Fog(density_per_m=0.0).prepare(None, [])
    (ctrl,) = preview_controls(layer, scene=None, cameras=[], seed=0)
    assert ctrl.value == ctrl.hi
