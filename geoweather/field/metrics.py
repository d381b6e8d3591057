"""How good a reconstruction is: image PSNR, Chamfer distance between meshes, plane tilt."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (dB) of images with values in [0, 1]; inf when equal."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform points on a triangle mesh -> points (n, 3), face index (n,)."""
    tri = vertices[faces].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], -1)
    return np.einsum("nk,nkd->nd", bary, tri[f]), f


@dataclass(frozen=True)
class Chamfer:
    """Chamfer-L1 = (accuracy + completeness) / 2, in metres."""

    accuracy: float  # mean distance from reconstructed points to the truth
    completeness: float  # mean distance from true points to the reconstruction
    accuracy_median: float
    completeness_median: float

    @property
    def l1(self) -> float:
        return 0.5 * (self.accuracy + self.completeness)


def chamfer(recon_points: np.ndarray, true_points: np.ndarray) -> Chamfer:
    """Nearest-neighbour distances both ways between point sets (N, 3) and (M, 3)."""
    from scipy.spatial import cKDTree

    d_acc, _ = cKDTree(true_points).query(recon_points, workers=-1)
    d_comp, _ = cKDTree(recon_points).query(true_points, workers=-1)
    return Chamfer(float(d_acc.mean()), float(d_comp.mean()), float(np.median(d_acc)), float(np.median(d_comp)))


def _distance_to(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    if len(faces) == 0:
        return np.full(len(points), np.inf)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.uint32))
    return scene.compute_distance(np.ascontiguousarray(points, np.float32)).numpy().astype(np.float64)


def chamfer_to_surfaces(recon: tuple[np.ndarray, np.ndarray], recon_points: np.ndarray,
                        truth: tuple[np.ndarray, np.ndarray], true_points: np.ndarray) -> Chamfer:
    """Chamfer between surfaces: accuracy is the distance from points sampled on the reconstruction
    to the true mesh's triangles, completeness from points on the truth to the reconstruction's.

    recon, truth: (vertices, faces). Nearest-neighbour distances between two point samplings
    (`chamfer`) do not vanish for equal surfaces: at 300k points over the street (~20 per m^2) their
    floor was ~0.11 m each way, twice the 5 cm being measured; distances to triangles have none.
    """
    d_acc = _distance_to(*truth, recon_points) if len(recon_points) else np.full(1, np.inf)  # nothing reconstructed
    d_comp = _distance_to(*recon, true_points) if len(true_points) else np.zeros(1)  # nothing to complete
    return Chamfer(float(d_acc.mean()), float(d_comp.mean()), float(np.median(d_acc)), float(np.median(d_comp)))


def visible_points(points: np.ndarray, caster, cameras, *, tol_m: float = 0.02) -> np.ndarray:
    """(N,) bool: a point on the mesh of `caster` that some camera sees (in frame, unoccluded).

    A point counts as seen when the camera's ray toward it first hits the mesh within `tol_m` of it.
    """
    seen = np.zeros(len(points), bool)
    for cam in cameras:
        uv, z = cam.project(points)
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        idx = np.flatnonzero(inside & ~seen)
        if len(idx) == 0:
            continue
        o = cam.origin.astype(np.float32)
        v = points[idx] - o
        dist = np.linalg.norm(v, axis=1)
        hits = caster.intersect(o, (v / dist[:, None]).astype(np.float32))
        seen[idx[np.abs(hits.t - dist) < tol_m]] = True
    return seen


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane n.x = d through points (N, 3): unit normal (with n_z >= 0) and d."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    n = n if n[2] >= 0 else -n
    return n, float(n @ c)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = abs(float(np.dot(a, b))) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, cos)))
