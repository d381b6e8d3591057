"""Real spherical harmonics of degree 0-3 as 3DGS evaluates them (view-dependent colour).

The basis is the real SH with the Condon-Shortley phase, ordered m = -l..l within each degree
(Kerbl et al. 2023's `eval_sh`, from PlenOctrees); a colour is sum_k sh[k] Y_k(d) + 0.5,
clamped at 0, with d the unit direction from the camera centre to the Gaussian's mean.
`sh_basis` (numpy, float64) is the reference; `sh_color_one` is the same arithmetic for one
Gaussian inside numba kernels.
"""
from __future__ import annotations

import numpy as np

from ..jit import numba

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def n_coeffs(degree: int) -> int:
    return (int(degree) + 1) ** 2


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """Y_k(d) for unit dirs (N, 3) -> (N, (degree+1)^2) float64."""
    if not 0 <= degree <= 3:
        raise ValueError(f"sh_basis: degree must be 0..3, got {degree}")
    d = np.asarray(dirs, np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    cols = [np.full(len(d), C0)]
    if degree > 0:
        cols += [-C1 * y, C1 * z, -C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        cols += [C2[0] * x * y, C2[1] * y * z, C2[2] * (2 * zz - xx - yy), C2[3] * x * z, C2[4] * (xx - yy)]
    if degree > 2:
        cols += [C3[0] * y * (3 * xx - yy), C3[1] * x * y * z, C3[2] * y * (4 * zz - xx - yy),
                 C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
                 C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return np.stack(cols, 1)


def sh_to_color(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """3DGS colour of Gaussians with coefficients sh (N, K, 3) seen along unit dirs (N, 3):
    max(0, sum_k sh[:, k] Y_k + 0.5) -> (N, 3) float32 (the trainer's display-referred RGB)."""
    k = sh.shape[1]
    deg = int(round(np.sqrt(k))) - 1
    b = sh_basis(dirs, deg)
    return np.maximum(np.einsum("nk,nkc->nc", b, sh.astype(np.float64)) + 0.5, 0.0).astype(np.float32)


@numba.njit(inline="always", cache=True)
def sh_color_one(sh, i, k, x, y, z, out, o):
    """out[o, :] = max(0, sum_j sh[i, j, :] Y_j(x, y, z) + 0.5) for one Gaussian i; k coeffs."""
    for c in range(3):
        r = C0 * sh[i, 0, c]
        if k > 1:
            r += -C1 * y * sh[i, 1, c] + C1 * z * sh[i, 2, c] - C1 * x * sh[i, 3, c]
        if k > 4:
            xx, yy, zz = x * x, y * y, z * z
            r += (C2[0] * x * y * sh[i, 4, c] + C2[1] * y * z * sh[i, 5, c]
                  + C2[2] * (2.0 * zz - xx - yy) * sh[i, 6, c] + C2[3] * x * z * sh[i, 7, c]
                  + C2[4] * (xx - yy) * sh[i, 8, c])
            if k > 9:
                r += (C3[0] * y * (3.0 * xx - yy) * sh[i, 9, c] + C3[1] * x * y * z * sh[i, 10, c]
                      + C3[2] * y * (4.0 * zz - xx - yy) * sh[i, 11, c]
                      + C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[i, 12, c]
                      + C3[4] * x * (4.0 * zz - xx - yy) * sh[i, 13, c]
                      + C3[5] * z * (xx - yy) * sh[i, 14, c] + C3[6] * x * (xx - 3.0 * yy) * sh[i, 15, c])
        out[o, c] = max(r + 0.5, 0.0)
