import math

import numpy as np
import pytest

from geoweather.config import ConfigError
from geoweather.weather import WEATHERS, Fog, Smog
from geoweather.weather.media._reference import fog_attenuate
from geoweather.weather.media.fog import FogMedium


def test_visibility_sets_extinction_by_koschmieder():
    assert Fog(visibility_m=100).sigma == pytest.approx(3.912 / 100, rel=1e-3)


def test_density_is_taken_as_given():
    assert Fog(density_per_m=0.02).sigma == 0.02


def test_default_is_a_finite_visibility():
    assert math.isfinite(Fog().sigma) and Fog().sigma > 0


@pytest.mark.parametrize("kw, field", [
    ({"visibility_m": -5}, "fog.visibility_m"),
    ({"visibility_m": float("nan")}, "fog.visibility_m"),
    ({"density_per_m": -0.1}, "fog.density_per_m"),
    ({"density_per_m": float("inf")}, "fog.density_per_m"),
    ({"color": (1.2, 0.5, 0.5)}, "fog.color"),
    ({"height_falloff_m": 0}, "fog.height_falloff_m"),
    ({"visibility_m": 10, "density_per_m": 0.1}, "fog"),
])
def test_bad_parameters_name_the_field(kw, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        Fog(**kw)


def test_smog_preset_is_coloured_and_denser_than_default_fog():
    s = Smog()
    assert s.sigma > Fog().sigma
    assert s.color != Fog().color
    assert Fog.smog().color == s.color


def test_registry_knows_fog_and_smog():
    assert WEATHERS["fog"] is Fog and WEATHERS["smog"] is Smog


@pytest.mark.parametrize("kw", [{}, {"height_falloff_m": 20.0}])
def test_fog_attenuate_equals_its_numpy_definition(kw):
    medium = FogMedium(Fog(visibility_m=80.0, **kw))
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = np.where(np.arange(500) % 4 == 0, np.inf, rng.exponential(60.0, 500))
    rgb = rng.random((500, 3), dtype=np.float32)
    for origins in (np.broadcast_to(np.array([0.0, 0.0, 1.6], np.float32), d.shape), rng.uniform(0, 40, (500, 3))):
        np.testing.assert_allclose(medium.attenuate(rgb, origins, d, dist),
                                   fog_attenuate(medium, rgb, origins, d, dist), rtol=0, atol=1e-6)
