"""Where water stands: the ground height map (the flood's `basin_height_map` stage) and its flood
fill (`geometry.basin`)."""
import numpy as np
import pytest

from data_gen import MeshBuilder
from geoweather.geometry.basin import NO_GROUND, flood_fill, flood_fill_reference
from geoweather.geometry.planes import Plane
from geoweather.weather.flood.stages import basin_height_map
from geoweather.rays import RayCaster


def bowl_with_plateau():
    """Ground at 0; a raised plateau (top 0.8) with a sealed depression (to 0.3) in it; a dip to
    -0.5 in the open ground; a roof slab at 3 m over part of the open ground."""
    b = MeshBuilder()

    def z(X, Y):
        plateau = (np.abs(X - 4) < 2.5) & (np.abs(Y) < 2.5)
        hollow = (np.abs(X - 4) < 1.0) & (np.abs(Y) < 1.0)
        dip = (np.hypot(X + 4, Y) < 1.5)
        return np.where(hollow, 0.3, np.where(plateau, 0.8, np.where(dip, -0.5, 0.0)))

    b.add_heightfield(-8, 8, -6, 6, 64, 48, z, "terrain", (0.3, 0.3, 0.3))
    b.add_box((-2, -6, 3.0), (0, 6, 3.2), "roof", (0.5, 0.5, 0.5))
    return b.build()


@pytest.fixture(scope="module")
def hmap():
    m = bowl_with_plateau()
    caster = RayCaster(m.vertices, m.faces)
    return basin_height_map(caster, m.face_labels, Plane(np.array([0, 0, 1.0]), 0.0), np.stack([m.vertices.min(0), m.vertices.max(0)]), cell_m=0.25)


def at(hm, x, y):
    i, j, inside = hm.cell_of(hm.plane_coords(np.array([[x, y, 0.0]])))
    assert inside[0]
    return i[0], j[0]


def test_height_map_sees_the_ground_through_the_roof(hmap):
    assert hmap.heights[at(hmap, -1.0, 0.0)] == pytest.approx(0.0, abs=1e-4)  # under the roof slab
    assert hmap.heights[at(hmap, 5.8, 0.0)] == pytest.approx(0.8, abs=1e-4)
    assert hmap.heights[at(hmap, 4.0, 0.0)] == pytest.approx(0.3, abs=1e-4)
    assert hmap.heights[at(hmap, -4.0, 0.0)] == pytest.approx(-0.5, abs=1e-4)


def test_flood_from_the_border_leaves_the_plateau_and_its_sealed_hollow_dry(hmap):
    wet = flood_fill(hmap.heights, 0.4)
    assert wet[at(hmap, -1.0, 0.0)] and wet[at(hmap, -4.0, 0.0)]
    assert not wet[at(hmap, 5.8, 0.0)]  # plateau top above the level
    assert not wet[at(hmap, 4.0, 0.0)]  # below the level, but sealed by the plateau's rim


def test_a_low_level_only_fills_the_dip_from_a_source_in_it(hmap):
    assert not flood_fill(hmap.heights, -0.2).any()  # the dip is not connected to the border
    src = np.array([at(hmap, -4.0, 0.0)])
    wet = flood_fill(hmap.heights, -0.2, sources=src)
    assert wet[at(hmap, -4.0, 0.0)] and not wet[at(hmap, 0.0, 0.0)]
    assert 0 < wet.sum() < 0.1 * wet.size


def test_water_does_not_leak_through_a_diagonal_corner():
    h = np.ones((3, 3))
    h[0, 0] = h[1, 1] = 0.0
    wet = flood_fill(h, 0.5, sources=np.array([[0, 0]]))
    assert wet[0, 0] and not wet[1, 1]


def test_flood_fill_matches_the_breadth_first_reference():
    rng = np.random.default_rng(0)
    h = rng.uniform(0, 1, (60, 50))
    h[rng.random(h.shape) < 0.05] = NO_GROUND
    for level in (0.3, 0.5, 0.7):
        np.testing.assert_array_equal(flood_fill(h, level), flood_fill_reference(h, level))
        src = np.array([[30, 25], [5, 40], [-1, 3]])  # one outside the map: ignored
        np.testing.assert_array_equal(flood_fill(h, level, sources=src), flood_fill_reference(h, level, sources=src))
