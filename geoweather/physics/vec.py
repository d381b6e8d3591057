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
