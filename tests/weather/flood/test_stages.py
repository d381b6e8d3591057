"""`Flood.prepare`'s stages (`weather.flood.stages`), each alone, and prepare as their composition."""
import dataclasses

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.geometry.basin import HeightMap
from geoweather.geometry.planes import Plane
from geoweather.weather.flood import stages


@pytest.fixture(scope="module")
def roof():
    return gw.load_scene("synthetic:box_under_roof")


def test_wind_on_a_level_plane_is_the_world_wind_in_its_frame():
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.3)
    e1, e2 = plane.frame()
    w = stages.wind_in_plane((1.0, 0.4), plane)
    # the plane's (e1, e2) coordinates of the world wind give the wind back
    np.testing.assert_allclose(w[0] * e1 + w[1] * e2, [1.0, 0.4, 0.0], atol=1e-12)


def test_wind_along_the_normal_of_a_tilted_plane_takes_any_direction():
    # a plane whose normal is the world +x (tilted 90 degrees): the wind (1, 0) has no
    # component in it
    plane = Plane(np.array([1.0, 0.0, 0.0]), 0.0)
    np.testing.assert_array_equal(stages.wind_in_plane((1.0, 0.0), plane), [1.0, 0.0])


def test_wave_field_is_seeded_and_its_amplitudes_sum_to_the_config():
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.4)
    cfg = gw.Flood(wave_amplitude_m=0.05, n_waves=6)
    a, b = stages.wave_field(cfg, plane, seed=3), stages.wave_field(cfg, plane, seed=3)
    np.testing.assert_array_equal(a.k, b.k)
    assert not np.array_equal(a.k, stages.wave_field(cfg, plane, seed=4).k)
    assert len(a.amplitude) == 6 and a.amplitude.sum() == pytest.approx(0.05)


def test_a_given_ground_plane_pointing_down_is_turned_toward_the_sky(roof):
    ground, fit, where = stages.ground_plane(gw.Flood(ground_plane=(0.0, 0.0, -1.0, -0.2)), roof, seed=0)
    np.testing.assert_allclose(ground.normal, [0, 0, 1])
    assert ground.offset == pytest.approx(0.2) and fit is None and where is None


def test_a_horizontal_ground_normal_is_a_config_error(roof):
    with pytest.raises(ConfigError, match="flood.ground_plane: the normal is horizontal"):
        stages.ground_plane(gw.Flood(ground_plane=(1.0, 0.0, 0.0, 0.0)), roof, seed=0)


def test_the_fitted_ground_of_the_roof_scene_is_its_terrain_at_z_0(roof):
    ground, fit, where = stages.ground_plane(gw.Flood(), roof, seed=0)
    assert fit is not None and where is None
    assert ground.angle_to([0.0, 0.0, 1.0]) < 0.5 and abs(ground.offset) < 0.02


def test_basin_sources_outside_the_map_name_the_field():
    m = HeightMap(Plane(np.array([0.0, 0.0, 1.0]), 0.0), -1.0, -1.0, 0.5, np.zeros((4, 4)))
    assert stages.basin_sources(None, m) is None
    np.testing.assert_array_equal(stages.basin_sources((0.1, -0.9), m), [[2, 0]])
    with pytest.raises(ConfigError, match=r"flood.sources_xy: \(5, 0\) lies outside"):
        stages.basin_sources((0.0, 0.0, 5.0, 0.0), m)


def test_basin_wet_is_the_connected_low_ground_grown_by_one_cell():
    h = np.full((7, 7), 1.0)
    h[3, 1:4] = 0.0  # a trench from the middle toward the left border, sealed from it by one cell
    m = HeightMap(Plane(np.array([0.0, 0.0, 1.0]), 0.0), 0.0, 0.0, 1.0, h)
    assert not stages.basin_wet(m, 0.5, None).any()  # sealed from the border: dry
    wet = stages.basin_wet(m, 0.5, np.array([[3, 2]]))
    grown = np.zeros_like(wet)
    grown[2:5, 1:4] = True
    grown[3, 0] = grown[3, 4] = True  # the trench and its 4-neighbours
    np.testing.assert_array_equal(wet, grown)


@pytest.mark.parametrize("mode", ["plane", "basin"])
def test_prepare_is_the_composition_of_its_stages(roof, mode):
    cfg = gw.Flood(mode=mode, wave_amplitude_m=0.03, sources_xy=(4.0, 4.0) if mode == "basin" else None)
    layer = cfg.prepare(roof, [], seed=2)
    ground, fit, _ = stages.ground_plane(cfg, roof, seed=2)
    level_m, how = stages.water_level(cfg, roof, ground, roof.ground_reference)
    assert (level_m, how) == (stages.DEFAULT_LEVEL_M, "default") and layer.config.level_m == level_m
    level = ground.shifted(level_m)
    field = stages.wave_field(cfg, level, seed=2)
    s = layer.surface
    assert s.level_plane.offset == level.offset
    np.testing.assert_array_equal(s.level_plane.normal, level.normal)
    for f in dataclasses.fields(field):
        np.testing.assert_array_equal(getattr(s.field, f.name), getattr(field, f.name))
    if mode == "basin":
        m = stages.basin_height_map(roof.caster, roof.face_labels, ground, roof.bounds, cell_m=cfg.basin_cell_m)
        np.testing.assert_array_equal(s.wet_map.heights, m.heights)
        np.testing.assert_array_equal(s.wet, stages.basin_wet(m, level_m, stages.basin_sources(cfg.sources_xy, m)))
    else:
        assert s.wet is None
