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


@pytest.mark.parametrize("tilt_deg", [0.0, 5.7, 20.0], ids=["level", "bible_tilt", "steep"])
def test_the_wedge_under_a_tilted_table_is_carved_and_nothing_over_it(tilt_deg):
    """Review table-3 (session 16): the axis-aligned box of a tilted table holds a wedge under its
    higher side (the bible's: 23 % of the box, 1.04 units deep) that the field filled with fuzz.
    `carve_under` empties every cell lying wholly more than the inlier distance under the plane,
    on any tilt, and keeps every cell the plane or anything over it passes through."""
    from geoweather.field.carve import carve_under

    t = np.radians(tilt_deg)
    n = np.array([np.sin(t), 0.0, np.cos(t)])
    aabb = np.array([[-1.0, -0.8, -0.4], [1.0, 0.8, 0.3]])
    occ = OccupancyGrid(aabb, OccupancyConfig(max_resolution=40))
    dist = 0.01
    carved = carve_under(occ, n, 0.0, dist)
    res = np.array(occ.resolution)
    size = (aabb[1] - aabb[0]) / res
    ijk = np.stack(np.meshgrid(*[np.arange(r) for r in res], indexing="ij"), -1).reshape(-1, 3)
    centre = aabb[0] + (ijk + 0.5) * size
    top = centre @ n + 0.5 * np.abs(n) @ size  # each cell's highest corner over the plane
    bottom = centre @ n - 0.5 * np.abs(n) @ size
    visible = occ.visible.numpy().reshape(-1)
    assert carved == int((~visible).sum()) > 0
    assert not visible[top < -dist].any()  # nothing wholly under the table
    assert visible[top >= -dist].all() and visible[bottom > 0].all()  # the table's cells and everything over it


def test_no_carving_leaves_the_grid_as_it_was():
    from geoweather.field.carve import carve_under

    occ = OccupancyGrid(np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]]), OccupancyConfig(max_resolution=16))
    assert carve_under(occ, np.array([0.0, 0.0, 1.0]), -0.5, 0.01) == 0 and bool(occ.visible.all())
