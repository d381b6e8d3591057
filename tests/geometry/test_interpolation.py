"""geometry.interpolation: the compiled barycentric pass against its numpy definition, bit for bit."""
import numpy as np
import pytest

from geoweather.geometry.interpolation import VertexInterpolator, interpolate_reference


def test_compiled_pass_matches_its_numpy_definition_bit_for_bit_and_leaves_weather_faces_and_misses():
    rng = np.random.default_rng(3)
    values = rng.normal(size=(50, 3)).astype(np.float32)
    faces = rng.integers(0, 50, (40, 3))
    n = 500
    face = rng.integers(-1, 48, n)  # -1: misses; 40..47: weather geometry's faces
    bary = rng.dirichlet((1, 1, 1), n)[:, :2].astype(np.float32)
    a, b = np.full((n, 3), 7.0, np.float32), np.full((n, 3), 7.0, np.float32)
    own_a = VertexInterpolator(values, faces)(face, bary, a)
    own_b = interpolate_reference(values, faces, face, bary, b)
    assert np.array_equal(own_a, own_b) and own_a.sum() == ((face >= 0) & (face < 40)).sum()
    assert np.array_equal(a, b)
    assert (a[~own_a] == 7.0).all()
    at = VertexInterpolator(values, faces).at(face, bary)
    assert np.array_equal(at[own_a], a[own_a]) and (at[~own_a] == 0).all()


def test_one_channel_at_a_vertex_and_at_an_edge_midpoint():
    values = np.array([[1.0], [3.0], [7.0]], np.float32)
    interp = VertexInterpolator(values, np.array([[0, 1, 2]]))
    bary = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.5]], np.float32)
    np.testing.assert_array_equal(interp.at(np.zeros(4, np.int64), bary)[:, 0], [1.0, 3.0, 7.0, 5.0])


def test_no_hits_and_non_float32_values():
    interp = VertexInterpolator(np.zeros((3, 3), np.float32), np.zeros((1, 3), np.int64))
    assert interp(np.zeros(0, np.int64), np.zeros((0, 2), np.float32), np.zeros((0, 3), np.float32)).shape == (0,)
    with pytest.raises(TypeError, match="float32"):
        VertexInterpolator(np.zeros((3, 3)), np.zeros((1, 3), np.int64))


def test_a_face_past_the_vertices_is_refused_at_construction_and_a_short_out_per_call():
    # review L3 of session 10: the kernel read past values and wrote 10 rows into a (4, 3) out
    n = 10
    face, bary = np.zeros(n, np.int64), np.full((n, 2), 0.25, np.float32)
    values = np.ones((3, 3), np.float32)
    with pytest.raises(ValueError, match="faces index vertices 0..7, values has 3"):
        VertexInterpolator(values, np.array([[0, 1, 7]]))
    with pytest.raises(ValueError, match=r"out must be float32 \(hits, channels\) = \(10, 3\).*\(4, 3\)"):
        VertexInterpolator(values, np.array([[0, 1, 2]]))(face, bary, np.zeros((4, 3), np.float32))


def test_wrong_shaped_faces_are_refused_by_name_not_reinterpreted():
    # review M2: a (3, 4) faces array was reshaped into (4, 3) faces silently
    with pytest.raises(ValueError, match=r"normals: faces must be \(faces, 3\).*\(3, 4\)"):
        VertexInterpolator(np.zeros((12, 3), np.float32), np.zeros((3, 4), np.int64), what="normals")


def test_contiguous_int64_faces_are_kept_as_the_callers_array():
    faces = np.zeros((5, 3), np.int64)
    assert VertexInterpolator(np.zeros((3, 2), np.float32), faces).faces is faces
