"""Depth fusion against exact depth maps of known shapes: where the zero level lies, and edge cases."""
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.geometry.tsdf import empty_grid, fuse_depths, incidence_cosine, integrate_numba, integrate_reference, tsdf_mesh
from geoweather.rays import RayCaster
from tests.field.synthetic import box_scene

GROUND = RayCaster(np.array([[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0]], np.float32),
                   np.array([[0, 1, 2], [0, 2, 3]], np.int64))
AABB = np.array([[-1.5, -1.5, -0.5], [1.5, 1.5, 1.5]])


def zdepth(caster: RayCaster, cam: Camera) -> np.ndarray:
    """Exact z-depth (H, W) of a mesh at pixel centres; inf where nothing is hit."""
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    h = caster.intersect(o, d)
    return (h.t * (d @ cam.forward)).reshape(cam.height, cam.width).astype(np.float64)


def ring(n, *, radius=3.0, height=2.0, width=48, h=36):
    return [Camera.look_at([radius * np.cos(a), radius * np.sin(a), height], [0, 0, 0.3], width=width, height=h, fov_y_deg=60.0)
            for a in np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.2]


@pytest.mark.parametrize("carve", [False, True])
def test_kernel_matches_reference_by_value(carve):
    """Numba kernel against the numpy reference: sky (inf), unknown depth (NaN) on every side of
    valid pixels (each corner of the bilinear read), incidence factors, with and without carving."""
    box = box_scene()
    caster = RayCaster(box.vertices, box.faces)
    cams = ring(3)
    a, b = empty_grid(AABB, 0.1, 0.3), empty_grid(AABB, 0.1, 0.3)
    for n, cam in enumerate(cams):
        z = zdepth(caster, cam)
        if n == 1:
            z[:, 30:] = np.nan  # NaN right of valid pixels
            z[20:, :] = np.nan  # and below them
        cos = incidence_cosine(cam, z)
        integrate_numba(a, cam, z, cosine=cos, carve=carve)
        integrate_reference(b, cam, z, cosine=cos, carve=carve)
    assert (a.weight > 0).sum() > 1000
    np.testing.assert_array_equal(a.weight, b.weight)
    np.testing.assert_allclose(a.values, b.values, atol=1e-5)


def test_faces_are_wound_up_the_distance_even_in_cubes_with_two_sheets():
    """Random distances on a small grid make many cubes hold two sheets (opposite corners below
    zero), where the gradient at the cube's centre says nothing: each face must still face up the
    trilinear distance at its own centroid."""
    from scipy.interpolate import RegularGridInterpolator

    from geoweather.geometry.tsdf import TsdfGrid

    rng = np.random.default_rng(3)
    vals = rng.uniform(-1, 1, (7, 7, 7)).astype(np.float32)
    grid = TsdfGrid(vals, np.ones_like(vals), np.zeros(3), 1.0, 1.0)
    v, f = tsdf_mesh(grid)
    assert len(f) > 200
    tri = v[f].astype(np.float64)
    c = tri.mean(1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lerp = RegularGridInterpolator([np.arange(7.0)] * 3, vals.astype(np.float64))
    eps = 1e-3
    up = lerp(np.clip(c + eps * n, 0, 6)) - lerp(np.clip(c - eps * n, 0, 6))
    assert (up > 0).mean() > 0.97  # the rest: faces whose centroid sits where two sheets nearly meet


@pytest.mark.parametrize("elevation_deg", [90.0, 45.0, 12.0])
def test_plane_lies_at_its_depth_from_normal_to_grazing_incidence(elevation_deg):
    """The zero level of a plane seen head-on, obliquely and at grazing incidence sits on it."""
    e = np.radians(elevation_deg)
    eye = np.array([-6.0 * np.cos(e), 0.0, 6.0 * np.sin(e)])
    cam = Camera.look_at(eye, [0, 0, 0], width=64, height=48, fov_y_deg=40.0,
                         up=(1, 0, 0) if elevation_deg == 90.0 else (0, 0, 1))
    grid = fuse_depths(AABB, 0.05, 0.15, [cam], [zdepth(GROUND, cam)])
    v, f = tsdf_mesh(grid)
    assert len(f) > 100
    assert np.abs(v[:, 2]).max() < 0.01  # sub-voxel: the distance is interpolated, not snapped
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (n[:, 2] > 0).all()  # wound toward free space (up)


def test_box_on_ground_lies_on_the_truth_but_at_its_edges():
    """Fused from views all round, the box and ground come out on the truth (the depth read
    bilinearly: at the nearest pixel the median was 7 mm, against 1 mm), and within the
    truncation distance at the box's edges, which projective distances round off."""
    import open3d as o3d

    box = box_scene()
    caster = RayCaster(box.vertices, box.faces)
    cams = ring(12)
    grid = fuse_depths(AABB, 0.05, 0.15, cams, [zdepth(caster, c) for c in cams])
    v, f = tsdf_mesh(grid)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(box.vertices.astype(np.float32), box.faces.astype(np.uint32))
    d = scene.compute_distance(v.astype(np.float32)).numpy()
    assert np.median(d) < 0.004 and np.percentile(d, 99) < 0.15  # measured 0.0011 and 0.079


def test_all_sky_gives_an_empty_mesh():
    cam = Camera.look_at([0, 0, 1], [0, 0, 5], width=16, height=12, fov_y_deg=40.0, up=(0, 1, 0))
    grid = fuse_depths(AABB, 0.1, 0.3, [cam], [np.full((12, 16), np.inf)])
    assert grid.weight.sum() == 0
    v, f = tsdf_mesh(grid)
    assert v.shape == (0, 3) and f.shape == (0, 3)


def test_unknown_depth_is_not_fused():
    cam = Camera.look_at([0, 0, 3], [0, 0, 0], width=16, height=12, fov_y_deg=40.0, up=(1, 0, 0))
    z = zdepth(GROUND, cam)
    z[:, :8] = np.nan
    z[:, 8:10] = 0.0
    a = fuse_depths(AABB, 0.1, 0.3, [cam], [z])
    b = fuse_depths(AABB, 0.1, 0.3, [cam], [np.where(np.arange(16) < 10, np.inf, z)])
    np.testing.assert_array_equal(a.weight, b.weight)


def test_voxels_behind_the_camera_are_untouched():
    """A camera inside the grid looking down: nothing above it (behind its image plane) is fused."""
    cam = Camera.look_at([0, 0, 1.0], [0, 0, 0], width=32, height=24, fov_y_deg=90.0, up=(1, 0, 0))
    grid = fuse_depths(AABB, 0.1, 0.3, [cam], [zdepth(GROUND, cam)])
    z = grid.origin[2] + np.arange(grid.values.shape[2]) * grid.voxel_m
    assert grid.weight[:, :, z >= 1.0].sum() == 0
    assert grid.weight[:, :, np.abs(z) < 0.3].sum() > 0


def test_depth_of_the_wrong_shape_is_an_error():
    cam = Camera.look_at([0, 0, 3], [0, 0, 0], width=16, height=12, fov_y_deg=40.0, up=(1, 0, 0))
    with pytest.raises(ValueError, match="16x12"):
        fuse_depths(AABB, 0.1, 0.3, [cam], [np.ones((16, 12))])


def test_block_culled_fusion_is_the_full_sweep_on_a_depth_ramp_read_bilinearly():
    """Each column 6 % deeper than the last (within EDGE: every voxel reads its depth bilinearly,
    between its pixel's and the next), voxels small against that step: a bound from each pixel's
    own depth alone misses 13,000 of the 67,800 voxels fused (8^3 blocks, one voxel of slack)."""
    box = np.array([[-1.0, -1.0, -0.5], [1.0, 1.0, 0.5]])
    cam = Camera.look_at([0, -3, 0.0], [0, 0, 0.0], width=12, height=9, fov_y_deg=30.0)
    z = 2.4 * 1.06 ** np.arange(12)[None, :] * np.ones((9, 1))
    a, b = empty_grid(box, 0.01, 0.02), empty_grid(box, 0.01, 0.02)
    integrate_numba(a, cam, z, cull=True)
    integrate_numba(b, cam, z, cull=False)
    assert (b.weight > 0).sum() > 60000
    np.testing.assert_array_equal(a.weight, b.weight)
    np.testing.assert_array_equal(a.values, b.values)


@pytest.mark.parametrize("case", ["ring", "inside_the_grid", "grazing", "depth_edges_and_holes", "cosine_at_its_floor",
                                  "a_tiny_cosine"])
def test_block_culled_fusion_is_the_full_sweep(case):
    """Fusing only the blocks a view's depth bands reach (`cull`, the default) gives the grid,
    value for value, of visiting every voxel: cameras around, inside the grid, grazing the ground,
    depth maps with sky and NaN holes and jumps, incidence factors all at their floor, one
    caller's factor of 1e-300 (its band reaches past the grid: the bound must not overflow)."""
    box = box_scene()
    caster = RayCaster(np.concatenate([box.vertices, GROUND.vertices]), np.concatenate([box.faces, GROUND.faces + len(box.vertices)]))
    if case == "inside_the_grid":
        cams = [Camera.look_at([0.3, 0.2, 1.2], [-1.0, -0.5, 0.0], width=40, height=30, fov_y_deg=100.0)]
    elif case == "grazing":
        cams = [Camera.look_at([-1.4, 0.0, 0.05], [1.5, 0.3, 0.0], width=48, height=12, fov_y_deg=20.0)]
    else:
        cams = ring(3)
    a, b = empty_grid(AABB, 0.07, 0.21), empty_grid(AABB, 0.07, 0.21)
    for n, cam in enumerate(cams):
        z = zdepth(caster, cam)
        if case == "depth_edges_and_holes":
            z[5:9, :] = np.nan
            z[:, 10:14] = np.inf
            z[20:, 20:] *= 1.5
        cos = incidence_cosine(cam, z)
        if case == "cosine_at_its_floor":
            cos[:] = 0.1
        if case == "a_tiny_cosine":
            cos[cam.height // 2, cam.width // 2] = 1e-300
        integrate_numba(a, cam, z, cosine=cos, cull=True)
        integrate_numba(b, cam, z, cosine=cos, cull=False)
    assert (a.weight > 0).sum() > 200
    np.testing.assert_array_equal(a.weight, b.weight)
    np.testing.assert_array_equal(a.values, b.values)


def test_a_view_without_any_depth_fuses_nothing():
    cam = ring(1)[0]
    a = empty_grid(AABB, 0.1, 0.3)
    integrate_numba(a, cam, np.full((cam.height, cam.width), np.inf))
    assert not a.weight.any() and (a.values == 1).all()
