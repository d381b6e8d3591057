"""Occupancy carving by blocks against the plain every-cell, every-camera reference, by value."""
import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.field.carve import carve_unseen, seen_cells, seen_cells_reference
from geoweather.field.model import OccupancyConfig, OccupancyGrid, occupancy_resolution
from tests.field.synthetic import AABB, ring_cameras


def _cameras(rng, n):
    """Cameras around, inside and at the edge of the box, looking every way (some away from it)."""
    cams = []
    for _ in range(n):
        eye = rng.uniform(AABB[0] - 1.0, AABB[1] + 1.0)
        target = eye + rng.normal(size=3)
        cams.append(Camera.look_at(eye, target, width=int(rng.integers(8, 64)), height=int(rng.integers(8, 64)),
                                   fov_y_deg=float(rng.uniform(10, 50))))
    return cams


@pytest.mark.parametrize("resolution, block", [((37, 23, 19), 8), ((64, 64, 40), 8), ((16, 9, 30), 4), ((5, 5, 5), 8)])
def test_block_carving_matches_the_reference_by_value(resolution, block):
    rng = np.random.default_rng(sum(resolution))
    cams = _cameras(rng, 5)
    ref = seen_cells_reference(AABB, resolution, cams)
    got = seen_cells(AABB, resolution, cams, block=block)
    assert 0.0 < ref.mean() < 1.0  # some cells seen, some not: both branches matter
    np.testing.assert_array_equal(got, ref)


def test_a_camera_inside_a_cell_sees_it():
    """The camera's own plane (z = 0, depth clamped): blocks there are tested cell by cell."""
    res = (20, 20, 15)
    centre = AABB[0] + (np.array([10, 10, 7]) + 0.5) * (AABB[1] - AABB[0]) / np.array(res)
    cams = [Camera.look_at(centre, centre + [1.0, 0.0, 0.0], width=16, height=12, fov_y_deg=60.0)]
    got = seen_cells(AABB, res, cams)
    np.testing.assert_array_equal(got, seen_cells_reference(AABB, res, cams))
    assert got[10, 10, 7]


def test_no_camera_sees_nothing():
    assert not seen_cells(AABB, (8, 8, 8), []).any()


def test_carve_unseen_marks_the_unseen_empty_for_good():
    cams = ring_cameras(4, width=16, height=12)
    grid = OccupancyGrid(AABB, OccupancyConfig(max_resolution=24))
    carve_unseen(grid, cams)
    seen = seen_cells_reference(AABB, grid.resolution, cams)
    np.testing.assert_array_equal(grid.visible.numpy(), seen)
    assert not grid.mask.numpy()[~seen].any()


def test_a_cubic_box_gets_at_most_max_cells():
    cube = np.array([[0.0, 0, 0], [1, 1, 1]])
    assert occupancy_resolution(cube, 512, 1 << 24) == (256, 256, 256)
    # A long flat box keeps its resolution along the long axis (the street).
    street = np.array([[0.0, 0, 0], [115, 17, 17]])
    assert occupancy_resolution(street, 512, 1 << 24) == occupancy_resolution(street, 512)
    assert occupancy_resolution(street, 512)[0] == 512


def test_compact_occupancy_state_is_small_and_exact():
    cube = np.array([[0.0, 0, 0], [1, 1, 1]])
    grid = OccupancyGrid(cube, OccupancyConfig(max_resolution=128))
    cams = [Camera.look_at([0.5, -1.0, 0.5], [0.5, 0.5, 0.5], width=32, height=32, fov_y_deg=40.0)]
    carve_unseen(grid, cams)
    step0 = grid.compact_state()
    full = 128**3 * (4 + 3)
    assert sum(len(step0[k]) for k in ("density", "mask", "visible", "pinned", "density_where")) < full / 10
    # After updates and observations (some in carved cells), the round trip is exact.
    g = torch.Generator().manual_seed(0)
    grid.update(lambda x: 100.0 * torch.rand(len(x), generator=g), n_cells=50_000, generator=g)
    x = torch.rand(5000, 3, generator=g)
    grid.observe(x, 1e3 * torch.rand(5000, generator=g))
    again = OccupancyGrid(cube, OccupancyConfig(max_resolution=128))
    again.load_compact_state(grid.compact_state())
    for k in ("density", "mask", "visible", "pinned"):
        torch.testing.assert_close(getattr(again, k), getattr(grid, k), rtol=0, atol=0, msg=k)
    assert again.threshold_value == grid.threshold_value
