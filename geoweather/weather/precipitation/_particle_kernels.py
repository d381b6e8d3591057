"""numba kernels of the falling particles; `_reference.particle_splats_reference` defines them."""
from __future__ import annotations

import math
from collections import namedtuple

from ...jit import numba

BEHIND, SHELTERED, OUT_OF_VIEW, DRAWN = 0, 1, 2, 3
"""What `visibility_kernel` says of a particle, in the order the tests are made."""

# --- the kernel's structured arguments (numba reads namedtuples of arrays and scalars as tuples) ---
ParticleState = namedtuple("ParticleState", "pos vel")
"""The particles at the frame's time: positions and velocities (N, 3) float64."""
ViewTest = namedtuple("ViewTest", "w2c fx fy cx cy width height near exposure_s cam_v reach_m margin_px")
"""The camera and the in-view rule: w2c (4, 4) float64, the pinhole, the near plane (camera z),
the exposure (s) and the camera's velocity (3,) m/s that set a streak's length, its own reach
(m) and the margin (px) the image is widened by."""
FallMapArrays = namedtuple("FallMapArrays", "dist origin cell top dir up e1 e2 tol")
"""`FallMap` as the kernel reads it: dist (rows, cols) float32 (zero-sized: no map), origin (2,),
cell (m), top (m), fall dir, up, e1, e2 (3,) float64, tol (m)."""


@numba.njit(parallel=True, cache=True)
def visibility_kernel(state, view, fall_map, out):
    """One pass over the particles (`ParticleState`): in front of the near plane, not sheltered
    by the fall map (`FallMapArrays`; a zero-sized dist: no map), and inside the image widened
    by the streak's screen half-length bound (`ViewTest`, `rain._in_view`). out: (N,) uint8,
    one of BEHIND .. DRAWN."""
    pos, vel = state
    w2c, fx, fy, cx, cy, width, height, near, exposure_s, cam_v, reach_m, margin_px = view
    fm_dist, fm_origin, fm_cell, fm_top, fm_dir, fm_up, fm_e1, fm_e2, fm_tol = fall_map
    n = pos.shape[0]
    fd_up = fm_dir[0] * fm_up[0] + fm_dir[1] * fm_up[1] + fm_dir[2] * fm_up[2]
    fd_e1 = fm_dir[0] * fm_e1[0] + fm_dir[1] * fm_e1[1] + fm_dir[2] * fm_e1[2]
    fd_e2 = fm_dir[0] * fm_e2[0] + fm_dir[1] * fm_e2[1] + fm_dir[2] * fm_e2[2]
    f = max(fx, fy)
    for k in numba.prange(n):
        px, py, pz = pos[k, 0], pos[k, 1], pos[k, 2]
        z = px * w2c[2, 0] + py * w2c[2, 1] + pz * w2c[2, 2] + w2c[2, 3]
        if not z > near:
            out[k] = BEHIND
            continue
        if fm_dist.shape[0] > 0:  # FallMap.sheltered
            s = (fm_top - (px * fm_up[0] + py * fm_up[1] + pz * fm_up[2])) / -fd_up
            qu = px * fm_e1[0] + py * fm_e1[1] + pz * fm_e1[2] - s * fd_e1
            qv = px * fm_e2[0] + py * fm_e2[1] + pz * fm_e2[2] - s * fd_e2
            i = int(math.floor((qv - fm_origin[1]) / fm_cell))
            j = int(math.floor((qu - fm_origin[0]) / fm_cell))
            if 0 <= i < fm_dist.shape[0] and 0 <= j < fm_dist.shape[1] and s > fm_dist[i, j] + fm_tol:
                out[k] = SHELTERED
                continue
        x = px * w2c[0, 0] + py * w2c[0, 1] + pz * w2c[0, 2] + w2c[0, 3]
        y = px * w2c[1, 0] + py * w2c[1, 1] + pz * w2c[1, 2] + w2c[1, 3]
        xz, yz = x / z, y / z
        u = fx * xz + cx
        v = fy * yz + cy
        vx, vy, vz = vel[k, 0] - cam_v[0], vel[k, 1] - cam_v[1], vel[k, 2] - cam_v[2]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        reach = (0.5 * speed * exposure_s + reach_m) * f / z * (1.0 + abs(xz) + abs(yz)) + margin_px
        out[k] = DRAWN if (u > -reach and u < width + reach and v > -reach and v < height + reach) else OUT_OF_VIEW
