"""numpy definitions of the roof evidence's kernels (`_shelter_kernels`): all steps of all rays at
once, as the tests compare them (`field.shelter.build_evidence(reference=True)`)."""
from __future__ import annotations

import numpy as np


def hidden_reference(lo, voxel, attested, o, d, tn, tf, step, stop):
    """`_shelter_kernels.hidden_kernel` in numpy: -> (hid_att, hid_un) (nx, ny, nz) uint8."""
    shape = np.asarray(attested.shape)
    hid_att = np.zeros(attested.shape, np.uint8)
    hid_un = np.zeros(attested.shape, np.uint8)
    rows = np.flatnonzero(np.isfinite(stop) & (tf > tn))
    if len(rows) == 0:
        return hid_att, hid_un
    o, d, tn, tf, st = (np.asarray(a, np.float64)[rows] for a in (o, d, tn, tf, stop))
    n = np.ceil((tf - tn) / step).astype(np.int64)
    s0 = np.minimum(np.maximum(np.floor((st - tn) / step), 0), n - 1)
    tm = 0.5 * (tn + s0 * step + np.minimum(tn + (s0 + 1) * step, tf))
    c = np.floor((o + d * tm[:, None] - lo) / voxel).astype(np.int64)
    ok = ((c >= 0) & (c < shape)).all(1)
    att = np.zeros(len(rows), bool)
    att[ok] = attested[c[ok, 0], c[ok, 1], c[ok, 2]]
    s = np.arange(n.max())
    t0 = tn[:, None] + s[None, :] * step
    t1 = np.minimum(tn[:, None] + (s[None, :] + 1) * step, tf[:, None])
    x = o[:, None, :] + d[:, None, :] * (0.5 * (t0 + t1))[..., None]
    ijk = np.floor((x - lo) / voxel).astype(np.int64)
    m = (s[None, :] < n[:, None]) & (t0 > st[:, None]) & ((ijk >= 0) & (ijk < shape)).all(-1)
    for flag, grid in ((att, hid_att), (~att, hid_un)):
        sel = ijk[m & flag[:, None]]
        grid[sel[:, 0], sel[:, 1], sel[:, 2]] = 1
    return hid_att, hid_un


def sightlines_reference(sigma, lo, voxel, o, d, tn, tf, step, reach_tau, past, normal=None, cross_cos=0.0):
    """`_shelter_kernels.sightlines_kernel` in numpy (all steps of all rays at once): -> (reached, passed (nx, ny, nz)
    uint8, stop (R,)). normal (3, nx, ny, nz), cross_cos: a pass counts only where |d . n| >= cross_cos
    or n is zero (every pass at cross_cos 0)."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    reached = np.zeros(sigma.shape, np.uint8)
    passed = np.zeros(sigma.shape, np.uint8)
    R = len(o)
    stop = np.full(R, np.inf)
    span = np.where(tf > tn, tf - tn, 0.0)
    tn = np.where(tf > tn, tn, 0.0)  # a miss (t_near may be inf) takes no step
    n = np.ceil(span / step).astype(np.int64)
    if R == 0 or n.max(initial=0) == 0:
        return reached, passed, stop
    s = np.arange(n.max())
    valid = s[None, :] < n[:, None]
    t0 = tn[:, None] + s[None, :] * step
    t1 = np.minimum(tn[:, None] + (s[None, :] + 1) * step, tf[:, None])
    tm = 0.5 * (t0 + t1)
    x = o[:, None, :] + d[:, None, :] * tm[..., None]
    ijk = np.floor((x - lo) / voxel).astype(np.int64)
    inside = valid & ((ijk >= 0) & (ijk < np.asarray(sigma.shape))).all(-1)
    sg = np.zeros(tm.shape)
    sg[inside] = sigma[ijk[inside][:, 0], ijk[inside][:, 1], ijk[inside][:, 2]]
    dtau = np.where(valid, sg * (t1 - t0), 0.0)
    before = np.cumsum(dtau, axis=1) - dtau
    cross = valid & (before + dtau > reach_tau)
    # the first crossing step of each ray (cumulative: every later step crosses too)
    has = cross.any(axis=1)
    first = np.argmax(cross, axis=1)
    rows = np.flatnonzero(has)
    f = first[rows]
    stop[rows] = t0[rows, f] + (reach_tau - before[rows, f]) / sg[rows, f]
    mark = inside & (t0 <= stop[:, None])
    sel = ijk[mark]
    reached[sel[:, 0], sel[:, 1], sel[:, 2]] = 1
    pm = mark & (t1 + past <= stop[:, None])
    if cross_cos > 0:
        c = np.where(inside[..., None], ijk, 0)
        n = np.moveaxis(np.asarray(normal)[:, c[..., 0], c[..., 1], c[..., 2]], 0, -1)  # (R, S, 3)
        pm &= (np.abs((n * d[:, None, :]).sum(-1)) >= cross_cos) | (n == 0).all(-1)
    sel = ijk[pm]
    passed[sel[:, 0], sel[:, 1], sel[:, 2]] = 1
    return reached, passed, stop


def fall_tau_reference(grid, lo, voxel, o, d, tn, tf, step):
    """`_shelter_kernels.fall_tau_kernel` in numpy, unstopped: (R,) optical depth."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    span = np.where(tf > tn, tf - tn, 0.0)
    tn = np.where(tf > tn, tn, 0.0)  # a miss (t_near may be inf) takes no step
    n = np.ceil(span / step).astype(np.int64)
    if len(o) == 0 or n.max(initial=0) == 0:
        return np.zeros(len(o))
    s = np.arange(n.max())
    valid = s[None, :] < n[:, None]
    t0 = tn[:, None] + s[None, :] * step
    t1 = np.minimum(tn[:, None] + (s[None, :] + 1) * step, tf[:, None])
    x = o[:, None, :] + d[:, None, :] * (0.5 * (t0 + t1))[..., None]
    ijk = np.floor((x - lo) / voxel).astype(np.int64)
    inside = valid & ((ijk >= 0) & (ijk < np.asarray(grid.shape))).all(-1)
    sg = np.zeros(t0.shape)
    sg[inside] = grid[ijk[inside][:, 0], ijk[inside][:, 1], ijk[inside][:, 2]]
    return (sg * (t1 - t0)).sum(axis=1)
