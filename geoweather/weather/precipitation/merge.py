"""Far drops merged: many sub-pixel streaks at depth become fewer Gaussians of the same energy.

A drop beyond a few metres is far thinner than a pixel: its footprint on the image is the
rasterizer's low-pass dilation plus its streak, and what it adds to the frame is its energy,
the integral of its alpha over the image, E = o 2 pi sqrt(det Sigma') (Sigma' its projected,
dilated covariance). Heavy rain puts ~250,000 of them through the rasterizer. `merge_far`
groups the drops beyond `beyond_m` by screen cell (`cell_px`) and depth bin (`depth_ratio`)
and replaces each group of two or more by one Gaussian that matches the group's moments: mean
and colour the energy-weighted means, covariance the energy-weighted sum of the members' own
covariances and their spread about the mean (3D, so the EWA projection of the merged Gaussian
is the moment match on the image to first order), and the opacity that gives it the group's
summed energy. A merged Gaussian denser than `max_opacity` is not made (its members stay):
there the members overlap, and alpha compositing saturates where a sum would not.

The knob is `beyond_m` (inf: nothing merged, the exact sum over every drop, which is the
reference); `geoweather bench --only rain` (rows rain/merge_far/*) gives time against error.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from ...contracts import ParticleSplats
from ...physics.particles import STREAK_DILATION_PX2
from ...raster.splats import rotmats_to_quats
from ...jit import numba

MAX_CELLS = 1 << 22
"""The fast path accumulates groups in a dense grid of cells (the image's, by depth bin); one
needing more than this many (a tiny cell on a huge image) is grouped by sorting instead."""
MIN_SCALE_M = 1e-6
"""A merged Gaussian's smallest axis is at least this (a group on a line has a zero eigenvalue)."""


@dataclass(frozen=True)
class MergeStats:
    """What `merge_far` did: particles in and out, members merged into `groups` Gaussians, and
    the summed energy (alpha integrated over the image, px^2) of the merged Gaussians and of
    their members (equal by construction, up to float rounding)."""

    n_in: int
    n_out: int
    members: int
    groups: int
    energy_members: float
    energy_merged: float


def screen_covariance(pc: np.ndarray, cov3: np.ndarray, rot_w2c: np.ndarray, fx: float, fy: float,
                      dilation_px2: float) -> np.ndarray:
    """EWA footprints (N, 2, 2) px^2 of Gaussians with camera-space means pc (N, 3) (z > 0) and
    world covariances cov3 (N, 3, 3): J W Sigma W^T J^T + dilation I, J the pinhole Jacobian at
    the mean (as `raster.gaussians.project`)."""
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    jac = np.zeros((len(pc), 2, 3))
    jac[:, 0, 0] = fx / z
    jac[:, 0, 2] = -fx * x / (z * z)
    jac[:, 1, 1] = fy / z
    jac[:, 1, 2] = -fy * y / (z * z)
    t = jac @ rot_w2c
    return t @ cov3 @ t.transpose(0, 2, 1) + dilation_px2 * np.eye(2)


def _energy(cov2: np.ndarray, opacity: np.ndarray) -> np.ndarray:
    det = cov2[:, 0, 0] * cov2[:, 1, 1] - cov2[:, 0, 1] * cov2[:, 1, 0]
    return opacity * 2.0 * math.pi * np.sqrt(np.maximum(det, 0.0))


# --- the fast path: keys and energies in one parallel pass, groups in a dense grid ---------------
# --- the member kernel's structured arguments (namedtuples of arrays and scalars, which numba
# reads as tuples: unpacked on entry, the loop compiles as with separate arguments) -------------
SplatArrays = namedtuple("SplatArrays", "pos scales quats opac")
"""The particles (`ParticleSplats`): positions, scales (N, 3), quats (N, 4) wxyz, opacity (N,), float64."""
MergeView = namedtuple("MergeView", "w2c fx fy cx cy width height")
"""The camera: w2c (3, 4) or (4, 4) float64, intrinsics fx, fy, cx, cy (float), width, height (int)."""
MergeGrid = namedtuple("MergeGrid", "beyond cell log_step dil")
"""How particles are grouped: beyond (camera z, m), the screen cell (px), log(1 + depth_ratio)
the depth bin, and the footprint's dilation (px^2)."""


@numba.njit(parallel=True, cache=True)
def _member_kernel(splats, view, grid, keys, energy, mom):
    """Per particle (`SplatArrays`) under `MergeView` and `MergeGrid`, into keys (N, 3) int64,
    energy (N,) and mom (N, 9) float64 (outputs stay separate arguments: `jit`): cell key (kx, ky, kz), or kx = -1 << 62 when not beyond `beyond` or not centred on the image
    (within a cell of it: off-image particles are not merged); its energy; and its moments
    relative to the camera centre, mom (N, 9): p (3), cov3 + p p^T (xx, xy, xz, yy, yz, zz),
    world axes."""
    pos, scales, quats, opac = splats
    w2c, fx, fy, cx, cy, width, height = view
    beyond, cell, log_step, dil = grid
    n = pos.shape[0]
    ox = -(w2c[0, 0] * w2c[0, 3] + w2c[1, 0] * w2c[1, 3] + w2c[2, 0] * w2c[2, 3])
    oy = -(w2c[0, 1] * w2c[0, 3] + w2c[1, 1] * w2c[1, 3] + w2c[2, 1] * w2c[2, 3])
    oz = -(w2c[0, 2] * w2c[0, 3] + w2c[1, 2] * w2c[1, 3] + w2c[2, 2] * w2c[2, 3])
    for i in numba.prange(n):
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        x = w2c[0, 0] * px + w2c[0, 1] * py + w2c[0, 2] * pz + w2c[0, 3]
        y = w2c[1, 0] * px + w2c[1, 1] * py + w2c[1, 2] * pz + w2c[1, 3]
        z = w2c[2, 0] * px + w2c[2, 1] * py + w2c[2, 2] * pz + w2c[2, 3]
        if not z > beyond:
            keys[i, 0] = -(1 << 62)
            continue
        u = fx * x / z + cx
        v = fy * y / z + cy
        if not (-cell <= u < width + cell and -cell <= v < height + cell):
            keys[i, 0] = -(1 << 62)
            continue
        keys[i, 0] = int(math.floor(u / cell))
        keys[i, 1] = int(math.floor(v / cell))
        keys[i, 2] = int(math.floor(math.log(z / beyond) / log_step))
        qw, qx, qy, qz = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
        s0, s1, s2 = scales[i, 0] ** 2, scales[i, 1] ** 2, scales[i, 2] ** 2
        # cov = R diag(s^2) R^T (symmetric: six entries)
        cxx = s0 * r00 * r00 + s1 * r01 * r01 + s2 * r02 * r02
        cxy = s0 * r00 * r10 + s1 * r01 * r11 + s2 * r02 * r12
        cxz = s0 * r00 * r20 + s1 * r01 * r21 + s2 * r02 * r22
        cyy = s0 * r10 * r10 + s1 * r11 * r11 + s2 * r12 * r12
        cyz = s0 * r10 * r20 + s1 * r11 * r21 + s2 * r12 * r22
        czz = s0 * r20 * r20 + s1 * r21 * r21 + s2 * r22 * r22
        # T = J W (2 x 3); the footprint T cov T^T + dil I, its area 2 pi sqrt(det)
        a0 = fx / z * w2c[0, 0] - fx * x / (z * z) * w2c[2, 0]
        a1 = fx / z * w2c[0, 1] - fx * x / (z * z) * w2c[2, 1]
        a2 = fx / z * w2c[0, 2] - fx * x / (z * z) * w2c[2, 2]
        b0 = fy / z * w2c[1, 0] - fy * y / (z * z) * w2c[2, 0]
        b1 = fy / z * w2c[1, 1] - fy * y / (z * z) * w2c[2, 1]
        b2 = fy / z * w2c[1, 2] - fy * y / (z * z) * w2c[2, 2]
        ca0, ca1, ca2 = cxx * a0 + cxy * a1 + cxz * a2, cxy * a0 + cyy * a1 + cyz * a2, cxz * a0 + cyz * a1 + czz * a2
        cb0, cb1, cb2 = cxx * b0 + cxy * b1 + cxz * b2, cxy * b0 + cyy * b1 + cyz * b2, cxz * b0 + cyz * b1 + czz * b2
        saa = a0 * ca0 + a1 * ca1 + a2 * ca2 + dil
        sab = b0 * ca0 + b1 * ca1 + b2 * ca2
        sbb = b0 * cb0 + b1 * cb1 + b2 * cb2 + dil
        energy[i] = opac[i] * 2.0 * math.pi * math.sqrt(max(saa * sbb - sab * sab, 0.0))
        dx, dy, dz = px - ox, py - oy, pz - oz
        mom[i, 0], mom[i, 1], mom[i, 2] = dx, dy, dz
        mom[i, 3] = cxx + dx * dx
        mom[i, 4] = cxy + dx * dy
        mom[i, 5] = cxz + dx * dz
        mom[i, 6] = cyy + dy * dy
        mom[i, 7] = cyz + dy * dz
        mom[i, 8] = czz + dz * dz


@numba.njit(cache=True)
def _accumulate(members, key, group_of, energy, mom, color, acc):
    """acc (G, 13): per group its energy and the energy-weighted sums of mom (9) and colour (3)."""
    for j in range(len(members)):
        i = members[j]
        g = group_of[key[j]]
        e = energy[i]
        acc[g, 0] += e
        for c in range(9):
            acc[g, 1 + c] += e * mom[i, c]
        for c in range(3):
            acc[g, 10 + c] += e * color[i, c]


JACOBI_SWEEPS = 12
"""Cyclic Jacobi sweeps for a 3x3 covariance (quadratic convergence: 4-6 reach float64
rounding; the loop stops once the off-diagonal is below 1e-30 of the trace)."""


@numba.njit(cache=True)
def _eigh3(cov, vals, vecs):
    """Eigen-decomposition of symmetric 3x3 matrices cov (G, 3, 3) by cyclic Jacobi rotations:
    vals (G, 3) ascending, vecs (G, 3, 3) their unit eigenvectors as columns (np.linalg.eigh's
    layout; signs may differ). No LAPACK call and no allocation per matrix."""
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    d = np.empty(3)
    for g in range(cov.shape[0]):
        for i in range(3):
            for j in range(3):
                a[i, j] = cov[g, i, j]
                v[i, j] = 1.0 if i == j else 0.0
        tr = abs(a[0, 0]) + abs(a[1, 1]) + abs(a[2, 2])
        for _ in range(JACOBI_SWEEPS):
            off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
            if off <= 1e-60 * tr * tr or off == 0.0:
                break
            for p in range(2):
                for q in range(p + 1, 3):
                    if a[p, q] == 0.0:
                        continue
                    theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
                    t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    c = 1.0 / math.sqrt(t * t + 1.0)
                    s = t * c
                    for k in range(3):  # A <- A J (columns p, q)
                        akp, akq = a[k, p], a[k, q]
                        a[k, p] = c * akp - s * akq
                        a[k, q] = s * akp + c * akq
                    for k in range(3):  # A <- J^T A (rows p, q)
                        apk, aqk = a[p, k], a[q, k]
                        a[p, k] = c * apk - s * aqk
                        a[q, k] = s * apk + c * aqk
                    for k in range(3):
                        vkp, vkq = v[k, p], v[k, q]
                        v[k, p] = c * vkp - s * vkq
                        v[k, q] = s * vkp + c * vkq
        d[0], d[1], d[2] = a[0, 0], a[1, 1], a[2, 2]
        # ascending order of the three (a sorting network)
        i0, i1, i2 = 0, 1, 2
        if d[i0] > d[i1]:
            i0, i1 = i1, i0
        if d[i1] > d[i2]:
            i1, i2 = i2, i1
        if d[i0] > d[i1]:
            i0, i1 = i1, i0
        for j, src in enumerate((i0, i1, i2)):
            vals[g, j] = d[src]
            for k in range(3):
                vecs[g, k, j] = v[k, src]


def merge_far(splats: ParticleSplats, camera, *, beyond_m: float, cell_px: float = 6.0, depth_ratio: float = 0.3,
              max_opacity: float = 0.5, dilation_px2: float = STREAK_DILATION_PX2) -> tuple[ParticleSplats, MergeStats]:
    """Particles beyond `beyond_m` (camera z, metres) grouped by cell_px x cell_px screen cells
    and depth bins of relative width depth_ratio, each group of two or more replaced by its
    moment-matched Gaussian of the same energy (module docstring). Nearer particles, lone ones
    and groups whose merged opacity would pass max_opacity are returned as they were, in their
    order; the merged Gaussians follow, by cell. beyond_m = inf: the input unchanged.
    One parallel numba pass for the members' keys, energies and moments, a dense grid for the
    groups; `_reference.merge_far_reference` is its numpy definition. -> (splats, MergeStats)."""
    n = len(splats)
    none = MergeStats(n, n, 0, 0, 0.0, 0.0)
    if not beyond_m < math.inf or n < 2:
        return splats, none  # nothing to merge: no knob, or no pair
    if not (beyond_m > 0 and cell_px > 0 and depth_ratio > 0 and max_opacity > 0):
        raise ValueError("merge_far: beyond_m, cell_px, depth_ratio and max_opacity must be > 0")
    w2c = np.ascontiguousarray(camera.w2c, np.float64)
    f64 = lambda a: np.ascontiguousarray(a, np.float64)  # noqa: E731
    keys = np.empty((n, 3), np.int64)
    energy = np.zeros(n)
    mom = np.empty((n, 9))
    _member_kernel(SplatArrays(f64(splats.positions), f64(splats.scales), f64(splats.quats), f64(splats.opacity)),
                   MergeView(w2c, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                             int(camera.width), int(camera.height)),
                   MergeGrid(float(beyond_m), float(cell_px), math.log1p(depth_ratio), float(dilation_px2)),
                   keys, energy, mom)
    far = np.flatnonzero(keys[:, 0] != -(1 << 62))
    if len(far) < 2:
        return splats, none
    k = keys[far]
    k -= k.min(0)
    nx, ny, nz = (k.max(0) + 1).tolist()
    if nx * ny * nz <= MAX_CELLS:
        key = (k[:, 2] * ny + k[:, 1]) * nx + k[:, 0]
        count = np.bincount(key, minlength=nx * ny * nz)
        cells = np.flatnonzero(count >= 2)  # ascending key: the reference's np.unique order
        group_of = np.full(nx * ny * nz, -1, np.int64)
    else:  # a huge spread of cells: group by sorting
        key = (k[:, 2] * ny + k[:, 1]) * nx + k[:, 0]
        uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        key, cells, count, group_of = inv, np.flatnonzero(cnt >= 2), cnt, np.full(len(uniq), -1, np.int64)
    if len(cells) == 0:
        return splats, none
    group_of[cells] = np.arange(len(cells))
    multi = np.flatnonzero(count[key] >= 2)
    members, mkey = far[multi], key[multi]
    g = len(cells)
    acc = np.zeros((g, 13))
    _accumulate(members, mkey, group_of, energy, mom, np.ascontiguousarray(splats.color, np.float32), acc)
    e_sum = acc[:, 0]
    w = 1.0 / np.maximum(e_sum, 1e-300)
    mean = acc[:, 1:4] * w[:, None]
    sec = acc[:, 4:10] * w[:, None]
    xx, xy, xz, yy, yz, zz = sec.T
    cov_m = np.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], 1).reshape(g, 3, 3) - mean[:, :, None] * mean[:, None, :]
    origin = np.asarray(camera.c2w, np.float64)[:3, 3]
    mu = origin + mean
    col = acc[:, 10:13] * w[:, None]
    rot, tr = w2c[:3, :3], w2c[:3, 3]
    pcm = mu @ rot.T + tr
    area = _energy(screen_covariance(pcm, cov_m, rot, camera.fx, camera.fy, dilation_px2), np.ones(g))
    ok = (e_sum / np.maximum(area, 1e-300) <= max_opacity) & (e_sum > 0)
    if not ok.any():
        return splats, none
    m = int(ok.sum())
    vals, vecs = np.empty((m, 3)), np.empty((m, 3, 3))
    _eigh3(np.ascontiguousarray(cov_m[ok]), vals, vecs)
    vecs[np.linalg.det(vecs) < 0, :, 2] *= -1.0  # a proper rotation
    merged_scales = np.sqrt(np.maximum(vals, MIN_SCALE_M**2))
    cov_ok = (vecs * (merged_scales**2)[:, None, :]) @ vecs.transpose(0, 2, 1)
    area_ok = _energy(screen_covariance(pcm[ok], cov_ok, rot, camera.fx, camera.fy, dilation_px2), np.ones(m))
    op_ok = e_sum[ok] / area_ok
    merged_member = ok[group_of[mkey]]
    gone = np.zeros(n, bool)
    gone[members[merged_member]] = True
    keep = np.flatnonzero(~gone)
    cat = lambda a, b, dt: np.concatenate([np.asarray(a, dt)[keep], b.astype(dt)])  # noqa: E731
    out = ParticleSplats(cat(splats.positions, mu[ok], np.float64), cat(splats.scales, merged_scales, np.float64),
                         cat(splats.quats, rotmats_to_quats(vecs), np.float64), cat(splats.opacity, op_ok, np.float32),
                         cat(splats.color, col[ok], np.float32))
    stats = MergeStats(n, len(out), int(merged_member.sum()), int(ok.sum()), float(energy[members[merged_member]].sum()),
                       float((op_ok * area_ok).sum()))
    return out, stats
