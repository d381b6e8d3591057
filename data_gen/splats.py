"""Splats of synthetic scenes: flat 3D Gaussians on a labelled mesh's surfaces, known colours.

Each Gaussian is a disc in its face's plane (two tangent standard deviations sized from the
sample spacing, a thin one along the normal), so the splat's rendered depth lies on the mesh and
the fused mesh can be compared with the true one. Colours are given per Gaussian (linear RGB;
by default the face's albedo) and stored as 3DGS stores them: degree-0 SH of the display-referred
(sRGB) colour, which is what a trainer fitting sRGB photographs would produce.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoweather.conventions import linear_to_srgb
from geoweather.physics.vec import frame_quats

from .meshbuild import LabelledMesh

SH_C0 = 0.28209479177387814
"""Y_0^0 = 1 / (2 sqrt(pi)) (3DGS: colour = 0.5 + SH_C0 f_dc)."""


@dataclass(frozen=True)
class MeshSplats:
    """Gaussians in the 3DGS file's parameterisation (the field names of `io.splat.SplatData`)
    plus where each came from. means (N, 3); sh (N, 1, 3); opacity_logit (N,); log_scales (N, 3);
    quats (N, 4) w x y z; normals (N, 3) unit face normals; face (N,) source face index."""

    means: np.ndarray
    sh: np.ndarray
    opacity_logit: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    normals: np.ndarray
    face: np.ndarray

    def file_fields(self) -> dict:
        """The arrays `io.splat.SplatData(**...)` takes."""
        return {k: getattr(self, k) for k in ("means", "sh", "opacity_logit", "log_scales", "quats", "normals")}


def mesh_splats(mesh: LabelledMesh, n: int, *, rng: np.random.Generator, colors: np.ndarray | None = None,
                face_ids: np.ndarray | None = None, tangent_sigma_spacing: float = 0.75,
                normal_sigma_m: float = 0.002, opacity: float = 0.95) -> MeshSplats:
    """n Gaussians on the mesh's faces, area-weighted (on `face_ids` only, when given).

    Spacing s = sqrt(area / n); tangent standard deviation `tangent_sigma_spacing` s (0.75: the
    discs overlap enough that random placement leaves no see-through gaps at opacity 0.95),
    normal standard deviation `normal_sigma_m`. colors: (n, 3) linear RGB per Gaussian, or None
    for the face albedo (a caller can pass lit colours after seeing `face` and `means`: call
    `sample_surface` first)."""
    face, pts, nrm, spacing = sample_surface(mesh, n, rng=rng, face_ids=face_ids)
    if colors is None:
        colors = mesh.face_albedo[face]
    return splats_at(pts, nrm, face, colors, spacing, rng=rng, tangent_sigma_spacing=tangent_sigma_spacing,
                     normal_sigma_m=normal_sigma_m, opacity=opacity)


def sample_surface(mesh: LabelledMesh, n: int, *, rng: np.random.Generator, face_ids: np.ndarray | None = None):
    """n area-weighted points on the faces -> (face (n,), points (n, 3), unit normals (n, 3),
    spacing sqrt(area / n) metres)."""
    v = mesh.vertices.astype(np.float64)
    ids = np.arange(len(mesh.faces)) if face_ids is None else np.asarray(face_ids)
    tri = v[mesh.faces[ids]]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cr, axis=1)
    keep = area2 > 0
    ids, tri, cr, area2 = ids[keep], tri[keep], cr[keep], area2[keep]
    pick = rng.choice(len(ids), size=n, p=area2 / area2.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    pts = np.einsum("nk,nkc->nc", b, tri[pick])
    nrm = cr[pick] / area2[pick, None]
    return ids[pick], pts, nrm, float(np.sqrt(0.5 * area2.sum() / n))


def splats_at(points, normals, face, colors, spacing: float, *, rng: np.random.Generator,
              tangent_sigma_spacing: float = 0.75, normal_sigma_m: float = 0.002, opacity: float = 0.95) -> MeshSplats:
    """Flat Gaussians at points (N, 3) with unit normals (N, 3) and linear colours (N, 3)."""
    n = len(points)
    st = np.log(tangent_sigma_spacing * spacing)
    log_scales = np.stack([np.full(n, st), np.full(n, st), np.full(n, np.log(normal_sigma_m))], 1)
    srgb = linear_to_srgb(np.asarray(colors, np.float32))
    sh = ((srgb - 0.5) / SH_C0)[:, None, :]
    logit = np.full(n, np.log(opacity / (1 - opacity)))
    return MeshSplats(np.asarray(points, np.float32), sh.astype(np.float32), logit.astype(np.float32),
                      log_scales.astype(np.float32), frame_quats(normals, rng.uniform(0, 2 * np.pi, n)).astype(np.float32),
                      np.asarray(normals, np.float32), np.asarray(face, np.int64))
