import math

import pytest

from geoweather.config import ConfigError
from geoweather.weather import WEATHERS, Fog, Smog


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
