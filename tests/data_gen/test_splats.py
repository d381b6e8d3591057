"""Splats of synthetic meshes: flat Gaussians on the faces, in the 3DGS file's parameterisation."""
from __future__ import annotations

import numpy as np

import data_gen
from data_gen.splats import SH_C0, mesh_splats
from geoweather.conventions import linear_to_srgb
from geoweather.raster.splats import quats_to_rotmats


def test_gaussians_lie_flat_on_their_faces_with_the_face_colour():
    mesh = data_gen.box_under_roof()
    s = mesh_splats(mesh, 2000, rng=np.random.default_rng(0))
    v = mesh.vertices[mesh.faces[s.face]].astype(np.float64)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # on the face's plane
    np.testing.assert_allclose(((s.means - v[:, 0]) * n).sum(1), 0, atol=1e-5)
    # local z (the thin axis) along the face normal; tangent scales equal, normal scale 2 mm
    q = s.quats / np.linalg.norm(s.quats, axis=1, keepdims=True)
    z_axis = quats_to_rotmats(q)[:, :, 2]
    np.testing.assert_allclose(np.abs((z_axis * n).sum(1)), 1, atol=1e-6)
    np.testing.assert_allclose(np.exp(s.log_scales[:, 2]), 0.002, rtol=1e-6)
    assert np.all(s.log_scales[:, 0] == s.log_scales[:, 1])
    # degree-0 SH of the display-referred albedo
    np.testing.assert_allclose(0.5 + SH_C0 * s.sh[:, 0], linear_to_srgb(mesh.face_albedo[s.face]), atol=1e-6)
