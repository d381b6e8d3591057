"""Extraction against analytic shapes: a sphere's area and radius, floaters, budget, labels."""
import math

import numpy as np
import pytest
import torch

from geoweather.conventions import LABELS
from geoweather.field.extract import (
    LabelledMesh,
    decimate,
    density_grid,
    face_normals,
    label_faces,
    marching_cubes_mesh,
    remove_floaters,
    surface_points,
)
from geoweather.field.model import FieldSamples

AABB = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
R0 = 0.6


def ball(centre=(0.0, 0.0, 0.0), radius=R0, width=0.01):
    c = torch.tensor(centre)

    def density(x):
        # 200/m inside, 0 outside, a smooth step of ~width at the surface.
        return 200.0 * torch.sigmoid((radius - (x - c).norm(dim=-1)) / width)

    return density


def _sphere_mesh(res=64, density=None):
    grid = density_grid(density or ball(), AABB, max_resolution=res)
    return grid, marching_cubes_mesh(grid, 100.0)  # the level at the sigmoid's midpoint: |x| = R0


def test_marching_cubes_recovers_a_sphere():
    grid, (v, f) = _sphere_mesh()
    assert grid.voxel_m == pytest.approx(2 / 64)
    r = np.linalg.norm(v, axis=1)
    # Vertices lie on the iso-surface up to the linear interpolation of a sigmoid along voxel
    # edges: measured within 0.06 voxel at 64 voxels (0.14 at 32).
    assert np.abs(r - R0).max() < 0.1 * grid.voxel_m
    tri = v[f].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    truth = 4 * math.pi * R0**2
    # Measured +0.05% at 64 voxels (+0.5% at 32): facets tilt against the sphere as much as they
    # cut inside it.
    assert abs(area / truth - 1) < 0.005


def test_marching_cubes_normals_point_to_free_space():
    _, (v, f) = _sphere_mesh()
    n = face_normals(v, f)
    c = v[f].mean(1)
    assert (np.einsum("ij,ij->i", n, c / np.linalg.norm(c, axis=1, keepdims=True)) > 0.9).all()


def test_no_crossing_gives_an_empty_mesh():
    grid = density_grid(lambda x: torch.zeros(len(x)), AABB, max_resolution=16)
    v, f = marching_cubes_mesh(grid, 1.0)
    assert v.shape == (0, 3) and f.shape == (0, 3)


def test_occupied_cells_only_are_queried():
    asked = []

    def density(x):
        asked.append(len(x))
        return ball()(x)

    grid = density_grid(density, AABB, max_resolution=16, occupied=lambda x: x[:, 0] > 0)
    assert sum(asked) == 16**3 // 2
    assert (grid.values[:8] == 0).all() and grid.values[8:].max() > 100


def test_floaters_are_removed_and_the_body_kept():
    def two(x):
        return ball()(x) + ball(centre=(0.85, 0.85, 0.85), radius=0.06)(x)

    _, (v, f) = _sphere_mesh(density=two)
    c = remove_floaters(v, f, min_area=0.2)  # the small ball's area is 0.045 m^2
    v2, f2, removed = c.vertices, c.faces, c.removed_share
    assert 0 < len(f2) < len(f)
    assert np.linalg.norm(v2, axis=1).max() < R0 + 0.05
    assert 0 < removed < 0.1


def test_cleaning_a_mesh_of_equal_fragments_stops_at_its_share():
    """1,000 separate triangles of equal area, each under the threshold: the smallest first, up to
    MAX_FLOATER_SHARE of the area, the rest kept (all of them went before, and with them the mesh)."""
    from geoweather.field.extract import MAX_FLOATER_SHARE

    rng = np.random.default_rng(0)
    base = rng.uniform(-10, 10, (1000, 1, 3))
    v = (base + np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]])).reshape(-1, 3).astype(np.float32)
    f = np.arange(3000, dtype=np.int64).reshape(-1, 3)
    c = remove_floaters(v, f, min_area=1.0)
    assert len(c.faces) == 1000 - int(MAX_FLOATER_SHARE * 1000) and c.removed_share == pytest.approx(MAX_FLOATER_SHARE, rel=1e-3)
    assert len(c.vertices) == 3 * len(c.faces) and c.kept_small_share == pytest.approx(1 - MAX_FLOATER_SHARE, rel=1e-3)
    every = remove_floaters(v, f, min_area=1e-6)  # every part above the threshold
    assert len(every.faces) == 1000 and every.removed_share == 0.0 and every.kept_small_share == 0.0


def test_cleaning_an_empty_mesh_removes_nothing():
    c = remove_floaters(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), min_area=1.0)
    assert len(c.faces) == 0 and c.removed_share == 0.0


def test_decimation_respects_the_budget_and_the_shape():
    _, (v, f) = _sphere_mesh()
    v2, f2 = decimate(v, f, max_faces=2000)
    assert len(f2) <= 2000
    assert np.abs(np.linalg.norm(v2, axis=1) - R0).max() < 0.02
    same_v, same_f = decimate(v, f, max_faces=len(f))
    assert same_f is f


@pytest.mark.parametrize("cube", [0.5, 1.0, 2.0])
def test_decimation_after_vertex_clustering_keeps_the_budget_and_the_shape(cube):
    """Clustering within cubes of `cube` marching-cubes voxels first: within the budget, on the
    sphere as close as the quadric alone allows (+ half a cube at most), and a mesh under the
    budget passes through untouched."""
    grid, (v, f) = _sphere_mesh()
    v2, f2 = decimate(v, f, max_faces=2000, precluster_m=cube * grid.voxel_m)
    assert 0 < len(f2) <= 2000
    assert np.abs(np.linalg.norm(v2, axis=1) - R0).max() < 0.02 + 0.5 * cube * grid.voxel_m
    assert decimate(v, f, max_faces=len(f), precluster_m=cube * grid.voxel_m)[1] is f


def test_clustering_alone_can_meet_the_budget():
    """Cubes coarse enough bring the sphere under the budget by themselves: no quadric pass is
    needed, and the result still lies on the sphere within a cube."""
    grid, (v, f) = _sphere_mesh()
    v2, f2 = decimate(v, f, max_faces=len(f) - 1, precluster_m=4 * grid.voxel_m)
    assert len(f2) < len(f) // 4
    assert np.abs(np.linalg.norm(v2, axis=1) - R0).max() < 4 * grid.voxel_m


class HalfSpaceLabels(torch.nn.Module):
    """A test double of a field's semantic head: 'building' above z = 0, 'road' below; colour = position."""

    def __init__(self):
        super().__init__()
        self.register_buffer("aabb", torch.tensor(AABB, dtype=torch.float32))

    def forward(self, x, d):
        logits = torch.zeros(len(x), len(LABELS))
        logits[:, LABELS["building"]] = x[:, 2]
        logits[:, LABELS["road"]] = -x[:, 2]
        return FieldSamples(torch.zeros(len(x)), x.clamp(0, 1), logits, -d)


def test_face_labels_follow_the_semantic_head():
    _, (v, f) = _sphere_mesh()
    labels = label_faces(HalfSpaceLabels(), v, f, inset_m=0.01)
    cz = v[f].mean(1)[:, 2]
    far = np.abs(cz) > 0.05
    np.testing.assert_array_equal(labels[far], np.where(cz[far] > 0, LABELS["building"], LABELS["road"]))


def test_surface_points_lie_on_the_mesh_with_its_normals():
    _, (v, f) = _sphere_mesh()
    mesh = LabelledMesh(v, f, np.full(len(f), LABELS["building"], np.uint8))
    pts = surface_points(HalfSpaceLabels(), mesh, 5000, inset_m=0.0, seed=0)
    assert pts.points.shape == (5000, 3)
    assert np.abs(np.linalg.norm(pts.points, axis=1) - R0).max() < 0.01
    radial = pts.points / np.linalg.norm(pts.points, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", pts.normals, radial) > 0.9).all()
    np.testing.assert_allclose(pts.colors, np.clip(pts.points, 0, 1), atol=1e-6)
    # Area-uniform: the upper half holds half the points (binomial sd ~ 0.7%).
    assert abs((pts.points[:, 2] > 0).mean() - 0.5) < 0.03


def test_mesh_resolution_follows_an_explicit_field_grid():
    """A voxel field of 100 vertices along its longest side is meshed at 2 voxels a cell (198),
    not the 512 cap; a field without a grid of its own (hash) keeps the cap; None turns it off."""
    from types import SimpleNamespace

    from geoweather.field.extract import ExtractConfig, mesh_resolution

    grid = SimpleNamespace(field=SimpleNamespace(shape=(40, 60, 100)))
    hashed = SimpleNamespace(field=SimpleNamespace())
    assert mesh_resolution(grid, ExtractConfig()) == 198
    assert mesh_resolution(grid, ExtractConfig(max_resolution=64)) == 64
    assert mesh_resolution(hashed, ExtractConfig()) == 512
    assert mesh_resolution(grid, ExtractConfig(field_oversample=None)) == 512


def test_scale_of_an_extracted_mesh_without_metric_depth_is_estimated_and_said():
    """metres_per_unit_of (what extract_mesh(metres_per_unit=None) asks, test_cli's
    test_floaters_on_an_assumed_scale...): cameras 2 units from a wall with no floor below them are taken to be ASSUMED_OBJECT_DISTANCE_M from it (assumed, said)."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import metres_per_unit_of
    from geoweather.geometry.scene_frame import ASSUMED_OBJECT_DISTANCE_M

    n = 20
    g = np.linspace(-2, 2, n + 1)
    x, z = np.meshgrid(g, g, indexing="ij")
    v = np.stack([x.ravel(), np.full(x.size, 2.0), z.ravel()], 1).astype(np.float32)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    q = i.ravel()
    f = np.concatenate([np.stack([q, q + n + 1, q + 1], 1), np.stack([q + 1, q + n + 1, q + n + 2], 1)]).astype(np.int64)
    cams = [Camera.look_at((dx, 0.0, dz), (dx, 2.0, dz), width=32, height=24) for dx in (-0.5, 0.5) for dz in (-0.3, 0.3)]
    scale, how, assumed = metres_per_unit_of(v, f, cams)
    assert assumed and np.isfinite(scale) and scale > 0
    assert scale == pytest.approx(ASSUMED_OBJECT_DISTANCE_M / 2.0, rel=0.1) and "object_distance" in how


def test_scale_without_cameras_or_surface_is_one_assumed():
    from geoweather.field.extract import metres_per_unit_of

    v = np.zeros((3, 3), np.float32)
    for faces, cams in ((np.array([[0, 1, 2]]), None), (np.zeros((0, 3), np.int64), [])):
        scale, how, assumed = metres_per_unit_of(v, faces, cams)
        assert (scale, assumed) == (1.0, True)
        assert how.startswith("assumed: 1 unit = 1 m") and "no surface or no cameras" in how


def _quad(x0, y0, z, side):
    v = np.array([[x0, y0, z], [x0 + side, y0, z], [x0 + side, y0 + side, z], [x0, y0 + side, z]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _wall_tuft_floater():
    """A 2 x 2 wall at z = 0, a small tuft on it (z = 0.01) and a small floater in front (z = 1),
    seen by a camera at z = 3 looking down -z."""
    parts = [_quad(-1, -1, 0.0, 2.0), _quad(-0.3, -0.3, 0.01, 0.1), _quad(0.3, 0.3, 1.0, 0.1)]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    return v, f


def test_depth_votes_tell_the_surface_the_field_renders_from_a_floater_in_front_of_it():
    """The field's depth is the wall's and the tuft's (the tuft is opaque in the field): the wall
    and the tuft are met at the field's depth, the floater in front of it."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import depth_votes

    v, f = _wall_tuft_floater()
    cam = Camera.look_at([0, 0, 3.0], [0, 0, 0], width=64, height=64, fov_y_deg=40.0)
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    t = (0.0 - o[2]) / d[:, 2]  # the wall plane
    p = o + d * t[:, None]
    tuft = (np.abs(p[:, 0] + 0.25) <= 0.05) & (np.abs(p[:, 1] + 0.25) <= 0.05)
    t = np.where(tuft, (0.01 - o[2]) / d[:, 2], t)
    z = (t * (d @ cam.forward)).reshape(cam.height, cam.width)
    at, front = depth_votes(v, f, [cam], [z], tol=0.05)
    assert at[:2].sum() > 1000 and front[:2].sum() == 0  # the wall
    assert at[2:4].sum() > 5 and front[2:4].sum() == 0  # the tuft
    assert at[4:].sum() == 0 and front[4:].sum() > 5  # the floater


def test_cleaning_with_votes_keeps_the_small_parts_the_views_see_at_the_field_s_depth():
    """Both small parts are under the area: by size alone both go; with the votes the tuft (met at
    the field's depth) stays and the floater (met in front of it) goes; a small part no view sees
    goes as before."""
    v, f = _wall_tuft_floater()
    alone = remove_floaters(v, f, min_area=0.1)
    assert len(alone.faces) == 2
    at = np.array([500, 500, 20, 20, 0, 0])
    front = np.array([0, 0, 0, 0, 15, 15])
    voted = remove_floaters(v, f, min_area=0.1, votes=(at, front))
    assert len(voted.faces) == 4 and voted.vertices[:, 2].max() < 0.5
    unseen = remove_floaters(v, f, min_area=0.1, votes=(np.array([500, 500, 0, 0, 0, 0]), np.zeros(6, np.int64)))
    assert len(unseen.faces) == 2


def test_depth_votes_find_the_surface_behind_a_floater_that_hides_it():
    """A floater right in front of the tuft (between it and the camera): the tuft is still met at
    the field's depth (the band ray starts past the floater), the floater in front of it."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import depth_votes

    parts = [_quad(-1, -1, 0.0, 2.0), _quad(-0.1, -0.1, 0.01, 0.2), _quad(-0.15, -0.15, 1.0, 0.3)]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    cam = Camera.look_at([0, 0, 3.0], [0, 0, 0], width=64, height=64, fov_y_deg=40.0)
    _, d = cam.rays()
    z = np.full((cam.height, cam.width), 2.99)  # the tuft's depth under the floater, roughly
    at, front = depth_votes(v, f, [cam], [z], tol=0.05)
    assert at[2:4].sum() > 5 and front[4:].sum() > 5 and at[4:].sum() == 0


def _wall_views(n=8):
    """n cameras at z = 3 spread over x, y, looking down at the wall z = 0, and their z-depth maps
    of the wall alone."""
    from geoweather.cameras import Camera

    cams, maps = [], []
    for k in range(n):
        a = 2 * math.pi * k / n
        cam = Camera.look_at([0.6 * math.cos(a), 0.6 * math.sin(a), 3.0], [0, 0, 0], width=48, height=48, fov_y_deg=50.0)
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        t = (0.0 - o[2]) / d[:, 2]
        cams.append(cam)
        maps.append((t * (d @ cam.forward)).reshape(cam.height, cam.width))
    return cams, maps


def _sheet_depth(cam, z_map, height):
    """cam's z-depth map with the sheet (a 0.2-square at `height` over the origin) in front."""
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    t = (height - o[2]) / d[:, 2]
    p = o + d * t[:, None]
    on = (np.abs(p[:, 0]) <= 0.1) & (np.abs(p[:, 1]) <= 0.1)
    z = np.where(on, t * (d @ cam.forward), z_map.reshape(-1))
    return z.reshape(z_map.shape)


def test_a_sheet_near_one_camera_that_the_other_views_do_not_render_is_cut_and_the_wall_kept():
    """The sheet hangs 2 above the wall, 1.2 from the cameras (in all their frames); only camera 0's
    depth has it, the others see the wall through it. The sheet goes, the wall stays."""
    from geoweather.field.extract import near_sheets, sheet_votes

    cams, maps = _wall_views()
    h = 2.0
    maps[0] = _sheet_depth(cams[0], maps[0], h)
    parts = [_quad(-1, -1, 0.0, 2.0), _quad(-0.1, -0.1, h, 0.2)]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    assert (votes.support[:2] >= 7).all() and (votes.support[2:] == 1).all()
    assert votes.median_depth == pytest.approx(3.0, rel=0.05)
    cut = near_sheets(votes, len(cams), support_share=0.3, near_share=0.5)
    assert not cut[:2].any() and cut[2:].all()


def test_a_surface_near_the_cameras_that_most_views_render_is_kept():
    """The same sheet in every view's depth (a real object close to the cameras): not cut; nor is
    a sheet few views render but far from every camera (the wall's own low-support edge)."""
    from geoweather.field.extract import near_sheets, sheet_votes

    cams, maps = _wall_views()
    h = 2.0
    seen = [_sheet_depth(c, m, h) for c, m in zip(cams, maps)]
    parts = [_quad(-1, -1, 0.0, 2.0), _quad(-0.1, -0.1, h, 0.2)]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    votes = sheet_votes(v, f, cams, seen, trunc=0.01)
    assert not near_sheets(votes, len(cams), 0.3, 0.5).any()
    assert (votes.support[2:] == 8).all()
    unseen = votes._replace(support=np.zeros_like(votes.support))  # no view renders anything
    assert not near_sheets(unseen, len(cams), 0.3, 0.5)[:2].any() and near_sheets(unseen, len(cams), 0.3, 0.5)[2:].all()


def test_sheet_votes_of_an_empty_mesh_or_sky_views_are_empty_and_finite():
    """No faces: empty votes; a view that sees only sky (inf depth) supports nothing."""
    from geoweather.field.extract import near_sheets, sheet_votes

    cams, maps = _wall_views(2)
    empty = sheet_votes(np.zeros((0, 3)), np.zeros((0, 3), np.int64), cams, maps, trunc=0.01)
    assert len(empty.support) == 0 and len(near_sheets(empty, 2, 0.3, 0.5)) == 0
    v, f = _quad(-1, -1, 0.0, 2.0)
    sky = sheet_votes(v, f, cams, [np.full_like(m, np.inf) for m in maps], trunc=0.01)
    assert (sky.support == 0).all() and np.isnan(sky.median_depth)
    assert not near_sheets(sky, 2, 0.3, 0.5).any()  # nan scale: nothing is near


@pytest.mark.parametrize("share", [0.0, -0.1, 1.5, float("nan")])
def test_a_bad_sheet_support_share_is_a_one_line_error(share):
    from geoweather.config import ConfigError
    from geoweather.field.extract import ExtractConfig

    with pytest.raises(ConfigError, match="sheet_support_share"):
        ExtractConfig(sheet_support_share=share)


def _ground_drive(n=30):
    """n cameras 1 m apart along +x at height 1.6, looking ahead and down at the ground z = 0
    (a car's capture), the ground as 0.25-quads, and the exact z-depth maps of it."""
    from geoweather.cameras import Camera

    cams = [Camera.look_at([float(k), 0.0, 1.6], [k + 6.0, 0.0, 0.0], width=64, height=48, fov_y_deg=50.0)
            for k in range(n)]
    maps = []
    for cam in cams:
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[:, 2] < 0, -o[2] / d[:, 2], np.inf)
        maps.append((t * (d @ cam.forward)).reshape(cam.height, cam.width))
    xs, ys = np.meshgrid(np.arange(-2.0, n + 30.0, 0.25), np.arange(-8.0, 8.0, 0.25), indexing="ij")
    parts = [_quad(x, y, 0.0, 0.25) for x, y in zip(xs.ravel(), ys.ravel())]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    return cams, maps, v, f


def test_a_drive_over_a_ground_plane_with_exact_depths_keeps_every_ground_face():
    """Ground near each driving camera is in frame of only the few cameras behind it, so it has
    low support and is near a camera: the first rule (no behind test) cut it; with nothing meshed
    behind the ground, the behind test keeps every face (review of s13-floaters, MEDIUM 1)."""
    from geoweather.field.extract import near_sheets, sheet_votes, sheets_behind

    cams, maps, v, f = _ground_drive()
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    seen = votes.support > 0
    candidates = near_sheets(votes, len(cams), 0.3, None)
    old = near_sheets(votes, len(cams), 0.3, 0.5) & seen
    assert old.sum() > 0.02 * seen.sum() and candidates[seen].mean() > 0.1  # what the first rule cut
    assert not sheets_behind(v, f, votes, candidates, cams, maps, trunc=0.01, ratio=2.0).any()


def _sheet_and_wall(wall_behind=True, wall_faces_cameras=True):
    """A 4 x 4 wall of unit quads, and the 0.2-sheet 2 above it that only camera 0's depth has
    (the other views see the wall through it); camera 0's rays through the sheet meet the wall in
    the strip x < -1. Without wall_behind, that strip is not meshed: the sheet is the only
    surface on those rays."""
    cams, maps = _wall_views()
    h = 2.0
    maps[0] = _sheet_depth(cams[0], maps[0], h)
    wall = [_quad(x, y, 0.0, 1.0) for x in (-2, -1, 0, 1) for y in (-2, -1, 0, 1) if wall_behind or x > -2]
    if not wall_faces_cameras:  # wound away from the cameras: the inside of a solid
        wall = [(q, t[:, ::-1]) for q, t in wall]
    parts = wall + [_quad(-0.1, -0.1, h, 0.2)]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([p[1] + 4 * k for k, p in enumerate(parts)])
    return cams, maps, v, f


def test_a_sheet_in_front_of_a_better_supported_surface_is_cut():
    """Camera 0 renders the sheet (support 1); along its rays the wall behind is rendered by more
    views: the sheet is cut, the wall kept, without any 'near' condition."""
    from geoweather.field.extract import near_sheets, sheet_votes, sheets_behind

    cams, maps, v, f = _sheet_and_wall()
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    candidates = near_sheets(votes, len(cams), 0.3, None)
    assert candidates[-2:].all()
    cut = sheets_behind(v, f, votes, candidates, cams, maps, trunc=0.01, ratio=2.0)
    assert cut[-2:].all() and not cut[:-2].any()
    assert not sheets_behind(v, f, votes, candidates, cams, maps, trunc=0.01, ratio=10.0).any()  # wall 8 < 10 x 1


def test_a_sheet_with_nothing_meshed_behind_it_is_kept_so_no_hole_opens():
    """The same sheet, but the wall behind it (along camera 0's rays) was never meshed: cutting it
    would open a hole; it is kept (review of s13-floaters, MEDIUM 3)."""
    from geoweather.field.extract import near_sheets, sheet_votes, sheets_behind

    cams, maps, v, f = _sheet_and_wall(wall_behind=False)
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    candidates = near_sheets(votes, len(cams), 0.3, None)
    assert candidates[-2:].all()
    assert not sheets_behind(v, f, votes, candidates, cams, maps, trunc=0.01, ratio=2.0).any()


def test_a_face_whose_surface_behind_faces_away_is_kept_as_on_a_solid():
    """The same sheet and wall, the wall wound away from the cameras: camera 0's ray past the
    sheet meets the inside of a solid (as a ray past a building's front meets its back wall, seen
    by the views on the other side): not a surface the face hides, so it is kept."""
    from geoweather.field.extract import near_sheets, sheet_votes, sheets_behind

    cams, maps, v, f = _sheet_and_wall(wall_faces_cameras=False)
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    candidates = near_sheets(votes, len(cams), 0.3, None)
    assert candidates[-2:].all() and votes.support[:-2].max() >= 2
    assert not sheets_behind(v, f, votes, candidates, cams, maps, trunc=0.01, ratio=2.0).any()


def test_a_real_object_only_nearby_cameras_have_in_frame_is_cut_too_a_known_limitation():
    """A REAL 0.1-square object 0.4 below camera 0 of 16 wall views, in every view's depth
    wherever it is in frame (only camera 0 has it): support 1 against the wall's ~8, near a
    camera, a better-seen wall behind: the rule cuts it as it would a sheet. The depths cannot tell
    the two apart (the fox's sheets are rendered by every view that has them in frame too): this
    pins the limitation `ExtractConfig.sheet_support_share` states (review of s13-floaters, NEW-1)."""
    from geoweather.cameras import Camera
    from geoweather.field.extract import ExtractConfig, near_sheets, sheet_votes, sheets_behind

    h, half, cx = 2.6, 0.05, 0.6
    cams, maps = [], []
    for k in range(16):
        a = 2 * math.pi * k / 16
        cam = Camera.look_at([0.6 * math.cos(a), 0.6 * math.sin(a), 3.0], [0, 0, 0], width=48, height=48, fov_y_deg=50.0)
        o, d = cam.rays()
        d = d.reshape(-1, 3).astype(np.float64)
        t_obj = (h - o[2]) / d[:, 2]
        p = o + d * t_obj[:, None]
        on = (np.abs(p[:, 0] - cx) <= half) & (np.abs(p[:, 1]) <= half) & (t_obj > 0)
        cams.append(cam)
        maps.append((np.where(on, t_obj, -o[2] / d[:, 2]) * (d @ cam.forward)).reshape(48, 48))
    parts = [_quad(x, y, 0.0, 0.5) for x in np.arange(-2, 2, 0.5) for y in np.arange(-2, 2, 0.5)]
    parts += [_quad(cx - half, -half, h, 2 * half)]
    v = np.concatenate([q[0] for q in parts])
    f = np.concatenate([q[1] + 4 * k for k, q in enumerate(parts)])
    votes = sheet_votes(v, f, cams, maps, trunc=0.01)
    assert (votes.support[-2:] == 1).all() and np.median(votes.support[:-2]) >= 4
    d = ExtractConfig(sheet_support_share=0.2)
    cut = sheets_behind(v, f, votes, near_sheets(votes, 16, 0.2, d.sheet_near_share), cams, maps, trunc=0.01,
                        ratio=d.sheet_behind_ratio)
    assert cut[-2:].all() and not cut[:-2].any()


@pytest.mark.parametrize("knob, value", [("sheet_behind_ratio", 0.5), ("sheet_behind_ratio", float("inf")),
                                         ("sheet_near_share", 0.0)])
def test_bad_sheet_rule_knobs_are_one_line_errors(knob, value):
    from geoweather.config import ConfigError
    from geoweather.field.extract import ExtractConfig

    with pytest.raises(ConfigError, match=knob):
        ExtractConfig(sheet_support_share=0.2, **{knob: value})


def test_the_sheet_cut_with_the_density_method_is_refused():
    from geoweather.config import ConfigError
    from geoweather.field.extract import ExtractConfig

    with pytest.raises(ConfigError, match="only the 'tsdf' method"):
        ExtractConfig(method="density", sheet_support_share=0.2)
