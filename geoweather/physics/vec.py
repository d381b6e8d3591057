"""Small vector helpers for (N, 3) arrays in hot loops.

Why not `a @ v`: a (N, 3) x (3,) product goes to BLAS, whose threads contend with Embree's for
two cores; measured here, `normals @ l` on 230k rows took 8 ms under load against 0.2 ms with
einsum's own loop. These never call BLAS.
"""
from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise a . v for a: (N, 3), v: (3,) -> (N,)."""
    return np.einsum("ij,j->i", a, np.asarray(v, dtype=a.dtype))


def dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a_i . b_i for a, b: (N, 3) -> (N,)."""
    return np.einsum("ij,ij->i", a, b)


def normalize(a: np.ndarray) -> np.ndarray:
    """Rows of a (N, 3) scaled to unit length; zero rows stay zero (no NaN)."""
    n = np.sqrt(dot_rows(a, a))[:, None]
    return np.divide(a, n, out=np.zeros_like(a), where=n > 0)


def frame_quats(normals: np.ndarray, spin: np.ndarray) -> np.ndarray:
    """(N, 4) w x y z unit quaternions of rotations whose local z axis is each unit normal (N, 3),
    turned by `spin` (N,) radians about it (a flat Gaussian's orientation: its thin axis along
    the normal). Shepperd's method, signs from the off-diagonal differences."""
    n = np.asarray(normals, np.float64)
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    phi = np.asarray(spin, np.float64)[:, None]
    u = np.cos(phi) * t1 + np.sin(phi) * t2
    v = np.cross(n, u)
    r = np.stack([u, v, n], axis=2)  # columns: local x, y, z in the world
    w = np.sqrt(np.maximum(0.0, 1 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2])) / 2
    x = np.sqrt(np.maximum(0.0, 1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])) / 2
    y = np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])) / 2
    z = np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])) / 2
    x = np.copysign(x, r[:, 2, 1] - r[:, 1, 2])
    y = np.copysign(y, r[:, 0, 2] - r[:, 2, 0])
    z = np.copysign(z, r[:, 1, 0] - r[:, 0, 1])
    return np.stack([w, x, y, z], 1)
