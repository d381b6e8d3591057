"""Reconstruction metrics on cases with known answers."""
import math

import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.field import metrics
from geoweather.rays import RayCaster


def _square(z=0.0, half=1.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_psnr_of_a_known_error():
    assert metrics.psnr(np.zeros(4), np.full(4, 0.1)) == pytest.approx(20.0)
    assert metrics.psnr(np.ones(3), np.ones(3)) == math.inf


def test_chamfer_of_a_shifted_plane_is_the_shift():
    rng = np.random.default_rng(0)
    a, _ = metrics.sample_surface(*_square(0.0), 20000, rng)
    b = a + [0.0, 0.0, 0.05]  # the same points 5 cm up: every nearest neighbour is 5 cm away
    c = metrics.chamfer(b, a)
    assert c.l1 == pytest.approx(0.05, rel=1e-6)
    assert metrics.chamfer(a, a).l1 == 0.0


def test_sample_surface_is_area_uniform():
    rng = np.random.default_rng(1)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [3, 2, 0], [5, 0, 0]], np.float32)
    f = np.array([[0, 1, 2], [3, 5, 4]])  # areas 0.5 and 2
    _, face = metrics.sample_surface(v, f, 40000, rng)
    assert (face == 1).mean() == pytest.approx(0.8, abs=0.01)


def test_fit_plane_recovers_a_tilt():
    rng = np.random.default_rng(2)
    xy = rng.uniform(-5, 5, (500, 2))
    tilt = math.radians(3.0)
    pts = np.column_stack([xy, xy[:, 0] * math.tan(tilt) + 1.0])
    n, d = metrics.fit_plane(pts)
    assert metrics.angle_deg(n, [0, 0, 1]) == pytest.approx(3.0, abs=1e-9)
    assert d == pytest.approx(math.cos(tilt), rel=1e-9)


def test_points_behind_a_wall_are_not_visible():
    floor_v, floor_f = _square(0.0, 3.0)
    wall_v = np.array([[1, -3, -1], [1, 3, -1], [1, 3, 3], [1, -3, 3]], np.float32)  # x = 1
    v = np.vstack([floor_v, wall_v])
    f = np.vstack([floor_f, np.array([[0, 1, 2], [0, 2, 3]]) + 4])
    cam = Camera.look_at([-2.5, 0.0, 1.0], [2.0, 0.0, 0.0], width=64, height=48, fov_y_deg=90)
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], np.float32)  # before / behind the wall
    assert metrics.visible_points(pts, RayCaster(v, f), [cam]).tolist() == [True, False]


def test_chamfer_to_surfaces_has_no_sampling_floor():
    """Equal surfaces are 0 apart, a plane shifted by 5 cm is 5 cm apart; the point-to-point
    distances of two samplings of the same square do not vanish (their floor is the spacing)."""
    rng = np.random.default_rng(0)
    a, b = _square(), _square(z=0.05)
    pa, _ = metrics.sample_surface(*a, 2000, rng)
    pb, _ = metrics.sample_surface(*b, 2000, rng)
    same = metrics.chamfer_to_surfaces(a, pa, a, metrics.sample_surface(*a, 2000, rng)[0])
    assert same.l1 < 1e-6
    shifted = metrics.chamfer_to_surfaces(a, pa, b, pb)
    assert shifted.accuracy == pytest.approx(0.05, abs=1e-5) and shifted.completeness == pytest.approx(0.05, abs=1e-5)
    assert metrics.chamfer(pa, metrics.sample_surface(*a, 2000, rng)[0]).l1 > 0.005  # ~0.5 / sqrt(500 per m^2)
    empty = metrics.chamfer_to_surfaces((np.zeros((0, 3)), np.zeros((0, 3), np.int64)), np.zeros((0, 3)), a, pa)
    assert empty.completeness == math.inf
