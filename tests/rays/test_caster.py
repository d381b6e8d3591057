import numpy as np
import pytest
import trimesh
from hypothesis import given
from hypothesis import strategies as st

from geoweather.rays import BACKENDS, RayCaster, spawn_ray

FAST = [b for b in BACKENDS if b != "numpy"]


def _plane(z=0.0, h=10.0):
    v = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_plane_hit_matches_closed_form(backend, rng):
    v, f = _plane(z=1.5)
    rc = RayCaster(v, f, backend=backend)
    o = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200), rng.uniform(2, 8, 200)]).astype(np.float32)
    d = rng.normal(size=(200, 3)) * [0.3, 0.3, 0] + [0, 0, -1]
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    hits = rc.intersect(o, d)
    t_true = (1.5 - o[:, 2]) / d[:, 2]
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t, t_true, rtol=1e-5)
    np.testing.assert_allclose(hits.point[:, 2], 1.5, atol=1e-5)
    np.testing.assert_allclose(np.abs(hits.normal[:, 2]), 1.0, atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_sphere_hit_matches_closed_form(backend, rng):
    m = trimesh.creation.icosphere(subdivisions=5, radius=2.0)
    rc = RayCaster(m.vertices, m.faces, backend=backend)
    n = 100 if backend == "numpy" else 2000
    o = np.tile([0.0, 0.0, -10.0], (n, 1)).astype(np.float32)
    d = rng.normal(size=(n, 3)) * 0.1 + [0, 0, 1]
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    hits = rc.intersect(o, d)
    # |o + t d|^2 = r^2, nearest root; the icosphere's chords sit inside the sphere by <= r(1 - cos(edge/2r)).
    b = (o * d).sum(1)
    disc = b**2 - ((o * o).sum(1) - 4.0)
    ok = disc > 0.05
    t_true = -b[ok] - np.sqrt(disc[ok])
    assert hits.hit[ok].all()
    assert np.abs(hits.t[ok] - t_true).max() < 2.0 * 2e-3 * 5


def test_embree_backends_agree_with_numpy_reference(street, rng):
    sc = street
    cam = sc.overview_cameras(3, width=40, height=24)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    ref = RayCaster(sc.vertices, sc.faces, backend="numpy").intersect(o, d)
    for b in FAST:
        h = RayCaster(sc.vertices, sc.faces, backend=b).intersect(o, d)
        same = h.face == ref.face
        assert same.mean() > 0.995  # ties on shared edges may pick either triangle
        np.testing.assert_allclose(h.t[same & ref.hit], ref.t[same & ref.hit], rtol=1e-4)
        assert (h.hit == ref.hit).mean() > 0.995


@pytest.mark.parametrize("backend", BACKENDS)
def test_occlusion_respects_tmax(backend):
    v, f = _plane(z=0.0)
    rc = RayCaster(v, f, backend=backend)
    o = np.array([[0, 0, 2.0]] * 4, np.float32)
    d = np.array([[0, 0, -1.0]] * 4, np.float32)
    tmax = np.array([1.0, 1.99, 2.01, np.inf], np.float32)
    assert rc.occluded(o, d, tmax=tmax).tolist() == [False, False, True, True]
    assert rc.occluded(o, d, tmax=1.5).tolist() == [False] * 4


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_parallel_to_plane_misses_without_nan(backend):
    v, f = _plane(z=0.0)
    rc = RayCaster(v, f, backend=backend)
    hits = rc.intersect(np.array([[0, 0, 0.5]], np.float32), np.array([[1, 0, 0]], np.float32))
    assert not hits.hit[0] and np.isinf(hits.t[0]) and np.isfinite(hits.normal).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_degenerate_triangles_are_never_hit(backend):
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [-5, -5, 1], [5, -5, 1], [0, 5, 1]], np.float32)
    f = np.array([[0, 1, 2], [3, 4, 5]])  # a zero-area sliver, then a real triangle above it
    rc = RayCaster(v, f, backend=backend)
    assert np.isfinite(rc.face_normals).all() and (rc.face_normals[0] == 0).all()
    hits = rc.intersect(np.array([[1, 0, -1.0]], np.float32), np.array([[0, 0, 1.0]], np.float32))
    assert hits.face[0] == 1 and hits.t[0] == pytest.approx(2.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_scene_misses_everything(backend):
    rc = RayCaster(np.zeros((0, 3)), np.zeros((0, 3), int), backend=backend)
    h = rc.intersect(np.zeros((5, 3)), np.tile([0, 0, 1.0], (5, 1)))
    assert not h.hit.any() and np.isinf(h.t).all()
    assert not rc.occluded(np.zeros((5, 3)), np.tile([0, 0, 1.0], (5, 1))).any()


def test_zero_rays():
    v, f = _plane()
    h = RayCaster(v, f).intersect(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(h) == 0


unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: 0.05 < np.linalg.norm(v)).map(lambda v: np.array(v) / np.linalg.norm(v))


@given(unit, st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_spawned_ray_never_rehits_its_own_surface(direction, x, y):
    """pbrt's property: a ray leaving a hit point never re-hits the triangle it left."""
    v, f = _plane(z=0.0, h=2e3)
    rc = RayCaster(v, f)
    p = np.array([[x, y, 0.0]], np.float32)
    n = np.array([[0, 0, 1.0]], np.float32)
    d = direction.astype(np.float32)[None]
    if abs(d[0, 2]) < 1e-3:
        return  # tangent rays: both sides are legitimate
    o = spawn_ray(p, n, d)
    assert not rc.occluded(o, d)[0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_origin_exactly_on_a_surface_sees_past_it_when_leaving_its_front(backend):
    """Hard case: the camera at z = 0 on the road. Rays leaving the road's front side (up) see
    what is above (here: nothing, or a roof at 3 m), rays into it (down) hit it at 0, and
    rays from a camera on the edge shared by two triangles (the diagonal) leave too."""
    v, f = _plane(z=0.0)
    roof_v = np.array([[2, -1, 3], [4, -1, 3], [4, 1, 3], [2, 1, 3]], np.float32)
    rc = RayCaster(np.vstack([v, roof_v]), np.vstack([f, np.array([[4, 6, 5], [4, 7, 6]])]), backend=backend)
    for o in ([0.3, 0.2, 0.0], [1.0, 1.0, 0.0]):  # inside a triangle; on the shared diagonal
        up = np.array([[0.0, 0.0, 1.0], [-0.6, 0.0, 0.8], [1.0, 0.0, 1e-3], [0.8, 0.0, 0.6]], np.float32)
        up /= np.linalg.norm(up, axis=1, keepdims=True)
        h = rc.intersect(np.array(o, np.float32), up)
        roof_t = (3.0 - o[2]) / up[3, 2]
        assert not h.hit[:3].any(), (o, h.t)
        if 2 <= o[0] + roof_t * up[3, 0] <= 4:
            np.testing.assert_allclose(h.t[3], roof_t, rtol=1e-5)
        if backend != "numpy":  # Embree counts t = 0 (the numpy reference wants t > 0: a miss)
            down = rc.intersect(np.array(o, np.float32), np.array([[0.0, 0.6, -0.8]], np.float32))
            assert down.hit[0] and down.t[0] <= 1e-5


def test_camera_on_the_road_sees_the_sky_above_the_horizon(plane_scene):
    from geoweather.cameras import Camera
    from geoweather.conventions import LABELS
    from geoweather.render.compositor import render_frame
    from geoweather.render.tracer import Tracer

    cam = Camera.look_at([0, 0, 0], [10, 0, 0], width=16, height=12, fov_y_deg=60)
    f = render_frame(Tracer(plane_scene, []), cam)
    _, d = cam.rays()
    up = d[..., 2] > 1e-4
    assert up.any() and (f.labels[up] == LABELS["sky"]).all() and np.isinf(f.depth[up]).all()
