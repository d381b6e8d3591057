"""io.ply: the one labelled-PLY writer and reader (meshes and point clouds), and the header sniff."""
import numpy as np
import pytest

from geoweather.config import ConfigError
from geoweather.io.ply import labelled_mesh_bytes, labelled_points_bytes, read_mesh, read_ply_header


def _tetra():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
    return v, f, np.array([3, 4, 5, 250], np.uint8)


def test_a_labelled_mesh_reads_back_exactly(tmp_path):
    v, f, lab = _tetra()
    p = tmp_path / "m.ply"
    p.write_bytes(labelled_mesh_bytes(v, f, lab))
    m = read_mesh(p)
    assert np.array_equal(np.asarray(m.vertices, np.float32), v)
    assert np.array_equal(m.faces, f)
    assert m.face_labels.dtype == np.uint8 and np.array_equal(m.face_labels, lab)
    assert read_ply_header(p) == {"vertex": ["x", "y", "z"], "face": ["vertex_indices", "label"]}


def test_a_mesh_without_labels_has_none(tmp_path):
    import trimesh

    v, f, _ = _tetra()
    p = tmp_path / "plain.ply"
    trimesh.Trimesh(v, f, process=False).export(p)
    assert read_mesh(p).face_labels is None


def test_points_header_and_zero_points(tmp_path):
    p = tmp_path / "pts.ply"
    p.write_bytes(labelled_points_bytes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.uint8)))
    assert read_ply_header(p) == {"vertex": ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "label"]}
    q = tmp_path / "pts2.ply"
    pts = np.array([[1, 2, 3]], np.float32)
    q.write_bytes(labelled_points_bytes(pts, [[0, 0, 1]], np.array([[10, 20, 30]], np.uint8), np.array([7], np.uint8)))
    rec = np.frombuffer(q.read_bytes().split(b"end_header\n", 1)[1],
                        dtype=[("p", "<f4", (3,)), ("n", "<f4", (3,)), ("c", "u1", (3,)), ("label", "u1")])
    assert rec["p"].tolist() == [[1, 2, 3]] and rec["c"].tolist() == [[10, 20, 30]] and rec["label"].tolist() == [7]


def test_not_a_ply_has_no_header(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"solid cube\n")
    (tmp_path / "y.ply").write_bytes(b"ply\nformat ascii 1.0\n" + b"comment x\n" * 10000)  # no end_header in 64 kB
    assert read_ply_header(tmp_path / "x.ply") is None
    assert read_ply_header(tmp_path / "y.ply") is None
    assert read_ply_header(tmp_path / "missing.ply") is None


QUAD_PLY = """ply
format ascii 1.0
element vertex 6
property float x
property float y
property float z
element face {n}
property list uchar int vertex_indices
property uchar label
end_header
0 0 0
1 0 0
1 1 0
0 1 0
2 0 0
2 1 0
{faces}
"""


def test_labelled_polygons_give_each_triangle_its_polygons_label(tmp_path):
    # a quad (label 5), a triangle (7) and a second quad (9): trimesh triangulates the quads
    path = tmp_path / "quads.ply"
    path.write_text(QUAD_PLY.format(n=3, faces="4 0 1 2 3 5\n3 1 4 5 7\n4 1 4 5 2 9"))
    mesh = read_mesh(path)
    assert len(mesh.faces) == 5
    polys = {5: {0, 1, 2, 3}, 7: {1, 4, 5}, 9: {1, 4, 5, 2}}
    for tri, label in zip(mesh.faces.tolist(), mesh.face_labels.tolist()):
        assert set(tri) <= polys[label]
    assert sorted(mesh.face_labels.tolist()) == [5, 5, 7, 9, 9]


def test_all_quad_mesh_labels_follow_both_halves(tmp_path):
    path = tmp_path / "quads.ply"
    path.write_text(QUAD_PLY.format(n=2, faces="4 0 1 2 3 5\n4 1 4 5 2 9"))
    mesh = read_mesh(path)
    for tri, label in zip(mesh.faces.tolist(), mesh.face_labels.tolist()):
        assert set(tri) <= {5: {0, 1, 2, 3}, 9: {1, 4, 5, 2}}[label]


def _ascii_ply(tmp_path, face_lines, extra_face_props=""):
    path = tmp_path / "m.ply"
    head = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(face_lines)}\nproperty list uchar int vertex_indices\n{extra_face_props}end_header\n")
    path.write_text(head + "0 0 0\n1 0 0\n0 1 0\n0 0 1\n" + "".join(f + "\n" for f in face_lines))
    return path


def test_ascii_ply_face_whose_count_does_not_match_its_indices_is_refused(tmp_path):
    # trimesh reads "255 0 1 2" as the triangle (0, 1, 2): a wrong success
    with pytest.raises(ConfigError, match=r"m\.ply: face 1: 4 values"):
        read_mesh(_ascii_ply(tmp_path, ["3 0 1 2", "255 0 1 2"]))
    with pytest.raises(ConfigError, match="face 0: 2 vertices"):
        read_mesh(_ascii_ply(tmp_path, ["2 0 1"]))


def test_ascii_ply_faces_with_labels_and_quads_still_read(tmp_path):
    m = read_mesh(_ascii_ply(tmp_path, ["3 0 1 2 5", "4 0 1 2 3 6"], "property uchar label\n"))
    assert len(m.faces) == 3 and m.face_labels.tolist().count(6) == 2
