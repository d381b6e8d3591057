"""Sparse multi-resolution marching cubes."""
import numpy as np

from geoweather.geometry.frusta import spheres_in_frusta
from geoweather.geometry.sparse_mc import sparse_marching_cubes
from geoweather.cameras import Camera
from geoweather.rays import RayCaster


def _sphere_field(p, c=np.array([1.0, 1.0, 1.0]), r=0.7):
    # 1 - |x - c| / r: level 0.5 is the sphere of radius r / 2
    return 1.0 - np.linalg.norm(p - c, axis=1) / r, np.ones(len(p), bool)


def test_sphere_area_within_bound():
    blocks = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T
    v, f = sparse_marching_cubes(_sphere_field, blocks, np.full(8, 16), origin=np.zeros(3), block_m=1.0, level=0.5)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    true = 4 * np.pi * 0.35**2
    assert true * 0.97 < area < true  # marching cubes underestimates a convex surface, by < 3 % here
    # outward winding: normals point away from the centre (toward lower field)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", n, tri.mean(1) - 1.0) > 0).all()


def test_no_cracks_between_blocks_of_different_resolution():
    # a tilted plane through 4 x 4 blocks with resolutions 4..32: vertical rays all hit it
    def plane(p):
        return 0.2 * p[:, 0] + 0.15 * p[:, 1] - p[:, 2] + 1.1, np.ones(len(p), bool)

    blocks = np.array([[i, j, k] for i in range(4) for j in range(4) for k in range(3)])
    rng = np.random.default_rng(0)
    cells = rng.choice([4, 8, 16, 32], len(blocks))
    v, f = sparse_marching_cubes(plane, blocks, cells, origin=np.zeros(3), block_m=1.0, level=0.0)
    rc = RayCaster(v, f)
    xy = rng.uniform(0.05, 3.95, (20000, 2))
    o = np.c_[xy, np.full(len(xy), 5.0)].astype(np.float32)
    h = rc.intersect(o, np.tile(np.float32([0, 0, -1]), (len(o), 1)))
    assert h.hit.all()
    np.testing.assert_allclose(h.point[:, 2], 0.2 * xy[:, 0] + 0.15 * xy[:, 1] + 1.1, atol=2e-3)


def test_keep_mask_drops_the_lower_sheet():
    # a slab |z - 0.5| < 0.2; keep only above z = 0.45: only the top sheet comes out
    def slab(p):
        return 0.2 - np.abs(p[:, 2] - 0.5), p[:, 2] > 0.45

    v, f = sparse_marching_cubes(slab, np.array([[0, 0, 0]]), np.array([16]), origin=np.zeros(3), block_m=1.0, level=0.0)
    assert len(f) and (v[:, 2] > 0.6).all()


def test_empty_when_the_field_never_reaches_the_level():
    v, f = sparse_marching_cubes(lambda p: (np.zeros(len(p)), np.ones(len(p), bool)), np.array([[0, 0, 0]]),
                                 np.array([8]), origin=np.zeros(3), block_m=1.0, level=0.5)
    assert v.shape == (0, 3) and f.shape == (0, 3)


def test_spheres_in_frusta():
    cam = Camera.look_at([0, 0, 0], [10, 0, 0], width=64, height=36, fov_y_deg=60)
    pts = np.array([[5, 0, 0], [-5, 0, 0], [5, 20, 0], [50, 0, 0], [5, 3.2, 0]])
    inside = spheres_in_frusta(pts, 0.1, [cam], far_m=20.0)
    # in front; behind; far off to the side; beyond far; just outside the side plane but
    # within the sphere's radius of it (the horizontal half-angle is atan(16/9 tan 30) = 45.8)
    assert inside.tolist() == [True, False, False, False, True]
    assert not spheres_in_frusta(pts, 0.1, []).any()
