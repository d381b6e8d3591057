"""The fall map against per-particle Embree rays: shelter under roofs, tilted by wind."""
from __future__ import annotations

import numpy as np
import pytest

from geoweather.scene.sources import load_scene
from geoweather.weather.precipitation._reference import sheltered_reference
from geoweather.weather.precipitation.shelter import build_fall_map


@pytest.fixture(scope="module")
def roof():
    """Ground, a 1 m box, and a 4.4 m roof slab at z 2.5-2.7 on four posts (data_gen hard case)."""
    return load_scene("synthetic:box_under_roof")


def test_fall_map_agrees_with_per_particle_rays(roof):
    fmap = build_fall_map(roof.caster, roof.bounds, up=roof.up, fall_dir=np.array([0.0, 0.0, -1.0]))
    rng = np.random.default_rng(0)
    p = rng.uniform([-4, -4, 0.02], [4, 4, 4], (20_000, 3))
    fast = fmap.sheltered(p)
    ref = sheltered_reference(roof.caster, p, np.tile([0.0, 0.0, -1.0], (len(p), 1)))
    assert ref.mean() > 0.1  # a fair share is under the roof or the box
    differ = fast != ref
    # they may only differ within a cell of a shelter's edge (roof +-2.2, posts, box +-0.5)
    # or within the tolerance of a surface below the point
    near_edge = np.min(np.abs(np.abs(p[:, :2])[:, :, None] - np.array([2.2, 0.5, 1.9, 1.7])), axis=(1, 2)) < 0.15
    near_top = (np.abs(p[:, 2] - 1.0) < 0.06) | (np.abs(p[:, 2] - 2.7) < 0.06) | (np.abs(p[:, 2] - 2.5) < 0.06)
    assert np.all(near_edge[differ] | near_top[differ])
    assert differ.mean() < 0.01


def test_wind_tilts_the_shelter_downwind(roof):
    # a drop 0.5 m beyond the roof's +x edge, 1 m up: with wind blowing +x at the fall speed,
    # it fell at 45 degrees through the roof, so it is sheltered; without wind it is not
    p = np.array([[2.7, 0.0, 1.5]])
    still = build_fall_map(roof.caster, roof.bounds, up=roof.up, fall_dir=np.array([0.0, 0.0, -1.0]))
    windy_dir = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    windy = build_fall_map(roof.caster, roof.bounds, up=roof.up, fall_dir=windy_dir)
    assert not still.sheltered(p)[0] and windy.sheltered(p)[0]
    assert sheltered_reference(roof.caster, p, windy_dir[None])[0]
