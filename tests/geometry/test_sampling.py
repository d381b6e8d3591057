"""Area-weighted sampling and nested voxel sampling of snow metaballs."""
import numpy as np
import pytest
import trimesh

from data_gen import MeshBuilder, single_plane
from geoweather.geometry.sampling import (
    RADIUS_PER_CELL,
    cone_directions,
    face_areas,
    nest_radii,
    nested_voxel_sampling,
    sample_faces,
)
from geoweather.physics.metaballs import slope_weight
from geoweather.rays import RayCaster

UP = np.array([0, 0, 1.0])


def _normals(mesh):
    return RayCaster(mesh.vertices, mesh.faces, backend="numpy").face_normals


def test_samples_estimate_area_and_lie_on_their_faces():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.3)
    fn = RayCaster(mesh.vertices, mesh.faces, backend="numpy").face_normals
    smp = sample_faces(mesh.vertices, mesh.faces, fn, 200.0, rng=np.random.default_rng(0))
    assert smp.area.sum() == pytest.approx(face_areas(mesh.vertices, mesh.faces).sum(), rel=1e-6)
    tri = mesh.vertices[mesh.faces[smp.face]]
    u, v = smp.bary[:, :1], smp.bary[:, 1:]
    np.testing.assert_allclose((1 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2], smp.points, atol=1e-5)
    assert (smp.bary >= -1e-6).all() and (smp.bary.sum(1) <= 1 + 1e-6).all()


def test_every_face_gets_a_sample_even_a_tiny_one():
    b = MeshBuilder()
    b.add_quad((0, 0, 0), (10, 0, 0), (0, 10, 0), "road", (0.5, 0.5, 0.5))
    b.add_quad((3, 3, 1), (0.01, 0, 0), (0, 0.01, 0), "pole", (0.5, 0.5, 0.5))
    m = b.build()
    smp = sample_faces(m.vertices, m.faces, _normals(m), 1.0, rng=np.random.default_rng(0))
    assert set(np.unique(smp.face)) == set(range(len(m.faces)))


def test_cone_directions_stay_in_the_cone():
    axis = np.array([0.2, 0.1, 1.0])
    axis /= np.linalg.norm(axis)
    d = cone_directions(axis, np.radians(5), 16, np.random.default_rng(0).uniform(0, 6.3, 30))
    assert d.shape == (30, 16, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    assert (d @ axis >= np.cos(np.radians(5)) - 1e-6).all()
    np.testing.assert_allclose(cone_directions(axis, np.radians(5), 1, np.zeros(2))[:, 0], [axis, axis], atol=1e-7)


def _place(mesh, *, nests=3, seed=0, w=None):
    fn = _normals(mesh)
    weight = w or (lambda smp: slope_weight(smp.normals, UP, 50.0))
    return nested_voxel_sampling(mesh.vertices, mesh.faces, fn, radii=nest_radii(0.5, nests, 0.5), up=UP,
                                 weight_fn=weight, rng=np.random.default_rng(seed))


def test_open_flat_ground_gets_a_lattice_of_the_largest_metaballs():
    m = single_plane(4.0)
    balls, stats = _place(m)
    inner = (np.abs(balls.centres[:, :2]) < 3.0).all(1)
    assert (balls.nest[inner] == 0).all()
    # one ball per column of side s_0 = R_0 / 1.5: the density tau_for_depth assumes
    s0 = 0.5 / RADIUS_PER_CELL
    assert inner.sum() == pytest.approx(36.0 / s0**2, rel=0.05)
    assert (np.abs(balls.centres[:, 2]) < 1e-5).all()  # on the surface
    # a broad surface's rim is carried by large balls too (its slivers are dropped), inside it
    assert (balls.nest == 0).all() and (np.abs(balls.centres[:, :2]) <= 4.0).all()
    c = balls.centres[inner, :2]
    frac = np.mod((c - c.min(0)) / s0 + 0.5, 1.0) - 0.5
    np.testing.assert_allclose(frac, 0.0, atol=1e-4)  # a regular lattice


def test_thin_pole_gets_only_small_metaballs():
    b = MeshBuilder()
    b.add_quad((-3, -3, 0), (6, 0, 0), (0, 6, 0), "road", (0.3, 0.3, 0.3), nu=6, nv=6)
    pole = trimesh.creation.cylinder(radius=0.07, height=6.0, sections=8)
    pole.apply_translation((0.3, 0.2, 3.0))
    b.add_trimesh(pole, "pole", (0.4, 0.4, 0.4))
    m = b.build()
    balls, _ = _place(m)
    on_top = balls.centres[:, 2] > 5.9
    assert on_top.any()  # the pole's cap holds snow...
    assert (balls.nest[on_top] > 0).all()  # ...in small metaballs only
    assert (balls.radii[on_top] <= 0.25).all()


def test_shelter_edge_keeps_balls_on_the_open_side():
    # half the plane sheltered (weight 0 for x < 0): no ball there, and the columns cut by the
    # edge carry a ball on their open part (not at the column's centre)
    m = single_plane(4.0)
    balls, _ = _place(m, w=lambda smp: (smp.points[:, 0] > 0).astype(float))
    assert (balls.centres[:, 0] > 0).all()
    assert (balls.centres[:, 0] < 0.1).any()


def test_partial_weight_thins_the_balls():
    # weight ramping 0 -> 1 over x in [0, 2]: amplitudes follow the mean weight of each column
    m = single_plane(4.0)
    balls, _ = _place(m, w=lambda smp: np.clip(smp.points[:, 0] / 2, 0, 1))
    inner = (np.abs(balls.centres[:, 1]) < 3) & (balls.centres[:, 0] > 0.3) & (balls.centres[:, 0] < 1.7)
    np.testing.assert_allclose(balls.sigmas[inner], balls.centres[inner, 0] / 2, atol=0.05)


def test_same_seed_same_metaballs_other_seed_other():
    m = single_plane(2.0)
    a, _ = _place(m, seed=3)
    b, _ = _place(m, seed=3)
    c, _ = _place(m, seed=4)
    np.testing.assert_array_equal(a.centres, b.centres)
    assert len(a.centres) != len(c.centres) or not np.array_equal(a.centres, c.centres)


def test_walls_and_ceilings_get_no_metaballs():
    b = MeshBuilder()
    b.add_quad((0, 0, 0), (0, 4, 0), (0, 0, 4), "building", (0.5, 0.5, 0.5))  # wall, normal +x
    b.add_quad((0, 0, 3), (0, 4, 0), (4, 0, 0), "building", (0.5, 0.5, 0.5))  # ceiling, normal -z
    balls, stats = _place(b.build())
    assert len(balls) == 0 and stats.balls[0] == 0


def test_samples_that_cannot_fit_are_refused_before_allocating(monkeypatch):
    """A 1 km square at 1000 samples/m^2 (a scene in large units taken as metres) would be 1e9
    samples: one line naming the setting, with the estimate, instead of a MemoryError."""
    from geoweather.config import ConfigError
    from geoweather.geometry.sampling import sample_faces

    monkeypatch.setenv("GEOWEATHER_MEMORY_GB", "1")
    v = np.array([[0, 0, 0], [1000, 0, 0], [1000, 1000, 0], [0, 1000, 0]], np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    n = np.tile([[0.0, 0.0, 1.0]], (2, 1))
    with pytest.raises(ConfigError, match=r"^snow\.metaball_size_m: 1e\+09 surface samples .* needs ~"):
        sample_faces(v, f, n, 1000.0, rng=np.random.default_rng(0), where="snow.metaball_size_m")
    assert len(sample_faces(v, f, n, 1e-3, rng=np.random.default_rng(0)).points) > 0  # a sane density still samples


def _noisy_plane(half: float, n: int, noise_m: float, seed: int = 0):
    """A flat square (side 2 half, n x n vertices) whose vertices are pushed up or down by up to
    noise_m (uniform): an extracted surface's voxel-scale bumps."""
    x, y = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n), indexing="ij")
    z = np.random.default_rng(seed).uniform(-noise_m, noise_m, x.shape)
    v = np.stack([x, y, z], -1).reshape(-1, 3)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    f = np.concatenate([np.stack([i, i + n, i + n + 1], -1).reshape(-1, 3), np.stack([i, i + n + 1, i + 1], -1).reshape(-1, 3)])
    return trimesh.Trimesh(v, f, process=False)


def test_a_rough_flat_surface_is_carried_by_the_largest_balls_within_its_roughness():
    """Bumps of +-6 cm every 10 cm (over the 2.3 cm rms tolerance of 0.5 m balls' columns) on a
    4 x 4 m plane: the plain test refuses layers for them and sends them to the finer nests;
    given the surface's roughness (`roughness_m`), the largest balls carry it as they carry a
    smooth plane."""
    m = _noisy_plane(2.0, 41, 0.06)
    fn = _normals(m)
    weight = lambda smp: np.ones(len(smp))  # every sample open and flat: the test is planarity alone
    out = {}
    for rough in (0.0, 0.06):
        balls, _ = nested_voxel_sampling(m.vertices, m.faces, fn, radii=nest_radii(0.5, 3, 0.5), up=UP,
                                         weight_fn=weight, rng=np.random.default_rng(0), roughness_m=rough)
        inner = (np.abs(balls.centres[:, :2]) < 1.5).all(1)
        out[rough] = float((balls.nest[inner] == 0).mean())
    assert out[0.0] < 0.8 and out[0.06] == 1.0, out
