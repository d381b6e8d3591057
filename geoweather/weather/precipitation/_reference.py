"""The falling-weather room's numpy twins: each fused kernel's plain definition, which the tests
(and the bench's shelter row) compare it with (gsplat's `_torch_impl` habit). Nothing in the
render path calls these.

| twin | the fast path it defines |
|---|---|
| `particle_splats_reference` | `rain.particle_splats` (`_particle_kernels`: culling, state, streaks) |
| `moving_splats_reference` | `rain.moving_splats` (`rain.energy_streaks`) |
| `sheltered_reference` | `shelter.build_fall_map`'s per-point answer (Embree along each fall line) |
| `wet_weights_reference` | `wet.wet_weights` |
| `shared_reflections_reference` | `wet.shared_reflections` |
| `merge_far_reference` | `merge.merge_far` |
"""
from __future__ import annotations

import math

import numpy as np

from ...contracts import ParticleSplats
from ...conventions import PARTICLE_NEAR_M
from ...physics.particles import (STREAK_DILATION_PX2, Population, SpawnBox, particle_state, streak_energy_scale,
                                  streak_pieces, streak_shapes)
from ...raster.splats import quats_to_rotmats
from .merge import MIN_SCALE_M, MergeStats, _energy, rotmats_to_quats, screen_covariance
from .rain import ParticleLook, _in_view, _piece_colors, _streaks
from .shelter import PARTICLE_TOL_M, FallMap, dot3
from .wet import (MIN_GLOSS, PUDDLE_MIN_DEPTH_M, SHARE_DEPTH_REL, SHARE_NORMAL_COS, WET_FILM_GLOSS, WET_MIN_UP, PuddleMap,
                  WetWeights, _label_luts, water_schlick)


def merge_far_reference(splats: ParticleSplats, camera, *, beyond_m: float, cell_px: float = 6.0, depth_ratio: float = 0.3,
                        max_opacity: float = 0.5, dilation_px2: float = STREAK_DILATION_PX2) -> tuple[ParticleSplats, MergeStats]:
    """`merge_far` in numpy, group by group (np.unique of the cell keys): its definition. Particles beyond `beyond_m` (camera z, metres) grouped by cell_px x cell_px screen cells
    and depth bins of relative width depth_ratio, each group of two or more replaced by its
    moment-matched Gaussian of the same energy (module docstring). Nearer particles, lone ones
    and groups whose merged opacity would pass max_opacity are returned as they were.
    beyond_m = inf: the input unchanged. -> (splats, MergeStats)."""
    n = len(splats)
    none = MergeStats(n, n, 0, 0, 0.0, 0.0)
    if not beyond_m < math.inf or n < 2:
        return splats, none  # nothing to merge: no knob, or no pair
    if not (beyond_m > 0 and cell_px > 0 and depth_ratio > 0 and max_opacity > 0):
        raise ValueError("merge_far: beyond_m, cell_px, depth_ratio and max_opacity must be > 0")
    w2c = np.asarray(camera.w2c, np.float64)
    rot, tr = w2c[:3, :3], w2c[:3, 3]
    pos = np.asarray(splats.positions, np.float64)
    pc_all = pos @ rot.T + tr
    far = np.flatnonzero(pc_all[:, 2] > beyond_m)
    z = pc_all[far, 2]
    u = camera.fx * pc_all[far, 0] / z + camera.cx
    v = camera.fy * pc_all[far, 1] / z + camera.cy
    on = (u >= -cell_px) & (u < camera.width + cell_px) & (v >= -cell_px) & (v < camera.height + cell_px)
    far, z, u, v = far[on], z[on], u[on], v[on]  # off-image particles are not merged
    if len(far) < 2:
        return splats, none
    kx = np.floor(u / cell_px).astype(np.int64)
    ky = np.floor(v / cell_px).astype(np.int64)
    kz = np.floor(np.log(z / beyond_m) / math.log1p(depth_ratio)).astype(np.int64)
    kx -= kx.min()
    ky -= ky.min()
    key = (kz * (ky.max() + 1) + ky) * (kx.max() + 1) + kx
    _, inv, count = np.unique(key, return_inverse=True, return_counts=True)
    multi = np.flatnonzero(count[inv] >= 2)
    if len(multi) == 0:
        return splats, none
    idx = far[multi]
    _, inv = np.unique(inv[multi], return_inverse=True)
    g = int(inv.max()) + 1
    # the members' own covariances and energies
    scales = np.asarray(splats.scales, np.float64)[idx]
    r = quats_to_rotmats(np.asarray(splats.quats, np.float64)[idx])
    cov3 = (r * (scales**2)[:, None, :]) @ r.transpose(0, 2, 1)
    op = np.asarray(splats.opacity, np.float64)[idx]
    energy = _energy(screen_covariance(pc_all[idx], cov3, rot, camera.fx, camera.fy, dilation_px2), op)
    e_sum = np.bincount(inv, energy, minlength=g)
    wts = energy / np.maximum(e_sum[inv], 1e-300)
    mu = np.stack([np.bincount(inv, wts * pos[idx, c], minlength=g) for c in range(3)], 1)
    col = np.stack([np.bincount(inv, wts * np.asarray(splats.color, np.float64)[idx, c], minlength=g) for c in range(3)], 1)
    d = pos[idx] - mu[inv]
    second = (cov3 + d[:, :, None] * d[:, None, :]) * wts[:, None, None]
    cov_m = np.stack([np.bincount(inv, second[:, i, j], minlength=g) for i in range(3) for j in range(3)], 1).reshape(g, 3, 3)
    cov_m = 0.5 * (cov_m + cov_m.transpose(0, 2, 1))
    pcm = mu @ rot.T + tr
    area = _energy(screen_covariance(pcm, cov_m, rot, camera.fx, camera.fy, dilation_px2), np.ones(g))
    op_m = e_sum / np.maximum(area, 1e-300)
    ok = (op_m <= max_opacity) & (e_sum > 0)
    if not ok.any():
        return splats, none
    vals, vecs = np.linalg.eigh(cov_m[ok])
    vecs[np.linalg.det(vecs) < 0, :, 2] *= -1.0  # a proper rotation
    merged_scales = np.sqrt(np.maximum(vals, MIN_SCALE_M**2))
    # the merged Gaussian's energy with its floored scales (exact unless an axis was floored)
    cov_ok = (vecs * (merged_scales**2)[:, None, :]) @ vecs.transpose(0, 2, 1)
    area_ok = _energy(screen_covariance(pcm[ok], cov_ok, rot, camera.fx, camera.fy, dilation_px2), np.ones(int(ok.sum())))
    op_ok = e_sum[ok] / area_ok
    gone = np.zeros(n, bool)
    gone[idx[ok[inv]]] = True
    keep = np.flatnonzero(~gone)
    cat = lambda a, b, dt: np.concatenate([np.asarray(a, dt)[keep], b.astype(dt)])  # noqa: E731
    out = ParticleSplats(cat(splats.positions, mu[ok], np.float64), cat(splats.scales, merged_scales, np.float64),
                         cat(splats.quats, rotmats_to_quats(vecs), np.float64), cat(splats.opacity, op_ok, np.float32),
                         cat(splats.color, col[ok], np.float32))
    stats = MergeStats(n, len(out), int(ok[inv].sum()), int(ok.sum()), float(energy[ok[inv]].sum()),
                       float((op_ok * area_ok).sum()))
    return out, stats


def particle_splats_reference(pop: Population, t: float, camera, *, box: SpawnBox, look: ParticleLook,
                              fall_map: FallMap | None = None, camera_velocity=(0.0, 0.0, 0.0),
                              color: np.ndarray | None = None) -> tuple[ParticleSplats, dict]:
    """`particle_splats` in numpy, step by step: its definition."""
    state = particle_state(pop, t, box)
    w2c = np.linalg.inv(camera.c2w)
    z = dot3(state.positions, w2c[2, :3]) + w2c[2, 3]
    keep = np.flatnonzero(z > PARTICLE_NEAR_M)
    n_front = len(keep)
    if fall_map is not None and len(keep):
        keep = keep[~fall_map.sheltered(state.positions[keep], tol_m=PARTICLE_TOL_M)]
    counts = {"total": len(pop), "in_front": n_front, "sheltered": n_front - len(keep)}
    keep = keep[_in_view(state.positions[keep], state.velocities[keep], camera, w2c, look.exposure_s,
                         camera_velocity)]
    counts["in_view"] = len(keep)
    return _streaks(state, pop, keep, camera, w2c, look, camera_velocity, color), counts


def moving_splats_reference(pos: np.ndarray, v_world: np.ndarray, radius_m: np.ndarray, camera, *, w2c: np.ndarray,
                            look: ParticleLook, camera_velocity, color=None, opacity=None) -> ParticleSplats:
    """`moving_splats` from `streak_pieces`, `streak_shapes` and `streak_energy_scale` in
    numpy: its definition. A piece of fraction f of the exposure is a streak of f times the
    relative motion with f times the energy of the still camera's streak of the particle there."""
    base = np.full(len(pos), look.opacity) if opacity is None else np.asarray(opacity, np.float64)
    v_rel = np.asarray(v_world, np.float64) - np.asarray(camera_velocity, dtype=np.float64)
    pc = streak_pieces(pos, v_rel, exposure_s=look.exposure_s, w2c=w2c, near_m=PARTICLE_NEAR_M,
                       depth_step=look.depth_step)
    i, f = pc.parent, pc.fraction
    radius = np.broadcast_to(radius_m, (len(pos),))[i]
    shapes = streak_shapes(v_rel[i] * f[:, None], exposure_s=look.exposure_s, radius_m=radius)
    scale = streak_energy_scale(pc.positions, np.asarray(v_world, np.float64)[i], v_rel[i] * f[:, None], radius,
                                exposure_s=look.exposure_s, w2c=w2c, fx=float(camera.fx), fy=float(camera.fy))
    alpha = np.minimum(base[i] * f * scale, 1.0).astype(np.float32)
    return ParticleSplats(pc.positions, shapes.scales, shapes.quats, alpha, _piece_colors(look, color, i))


def sheltered_reference(caster, points: np.ndarray, fall_dirs: np.ndarray) -> np.ndarray:
    """Exact shelter per point: does anything lie on the way the particle came from (against
    its own fall direction, up to the scene's top)? points, fall_dirs: (N, 3). -> (N,) bool."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    back = -np.asarray(fall_dirs, dtype=np.float64).reshape(-1, 3)
    back = (back / np.linalg.norm(back, axis=1, keepdims=True)).astype(np.float32)
    return caster.occluded(p, back)


def wet_weights_reference(normals: np.ndarray, dirs: np.ndarray, points: np.ndarray, hit: np.ndarray,
                          labels: np.ndarray, *, up: np.ndarray, wetness: float, fall_map=None,
                          puddle_map: PuddleMap | None = None) -> WetWeights:
    """The plain numpy definition of `wet_weights`. normals, dirs, points: (N, 3) float32 (hit
    normals from winding, either side); hit: (N,) bool; labels: (N,) uint8."""
    n = len(dirs)
    up = np.asarray(up, np.float64)
    flip = np.where(np.einsum("ij,ij->i", normals, dirs) > 0, -1.0, 1.0)
    nf = normals * flip[:, None]  # facing the viewer
    n_up = dot3(nf, up)
    wettable, ground_lut = _label_luts()
    cand = hit & (n_up > WET_MIN_UP) & wettable[labels]
    exposed = np.ones(n, bool) if fall_map is None else ~fall_map.sheltered(points)
    # film: fades in between 60 and 45 degrees from up, only where the rain lands
    film = np.where(cand & exposed, wetness * np.clip((n_up - WET_MIN_UP) / 0.2, 0.0, 1.0), 0.0)
    pool = np.zeros(n)
    if puddle_map is not None:
        ground = cand & ground_lut[labels]
        pool = np.where(ground, np.clip(puddle_map.depth_at(points) / PUDDLE_MIN_DEPTH_M - 1.0, 0.0, 1.0), 0.0)
    wet = np.maximum(film, pool)
    mirror = np.where((pool > 0)[:, None], up[None, :], nf)
    cos_i = -np.einsum("ij,ij->i", dirs, mirror)
    r = dirs + 2.0 * cos_i[:, None] * mirror
    gloss = np.maximum(film * WET_FILM_GLOSS, pool) * water_schlick(cos_i)
    # only rays arriving from above are reflected, and only upward: a reflected ray then hits
    # surfaces that face down, which are never reflected again (recursion depth <= 1)
    go = (wet > 0) & (dot3(dirs, up) < 0) & (dot3(r, up) > 1e-3) & (gloss > MIN_GLOSS)
    return WetWeights(wet.astype(np.float32), np.where(go, gloss, 0.0).astype(np.float32), mirror.astype(np.float32),
                      pool > 0)


def shared_reflections_reference(gloss: np.ndarray, puddle: np.ndarray, labels: np.ndarray, depth: np.ndarray,
                       normals: np.ndarray, *, h: int, w: int, block: int) -> tuple[np.ndarray, np.ndarray]:
    """`shared_reflections` in numpy: its definition. Which pixels trace a reflection ray, and
    whose ray each glossy pixel uses.

    A rough film blurs its reflection over more than a pixel anyway, so within each block x
    block group of pixels a film pixel on the same surface as the group's corner pixel reuses
    the corner's ray (a box blur of the reflection at 1/block^2 of the rays). Puddles (sharp
    mirrors), surface changes and glossy pixels whose corner is not glossy trace their own.
    block = 1 is the reference: every glossy pixel traces. All inputs flat (h * w,).
    -> glossy (M,) pixel ids with gloss > 0, source (M,) the pixel id whose ray each one uses.
    """
    glossy = np.flatnonzero(gloss > 0)
    if block <= 1 or len(glossy) == 0:
        return glossy, glossy
    y, x = np.divmod(glossy, w)
    rep = (y - y % block) * w + (x - x % block)
    d0, d1 = depth[glossy], depth[rep]
    same = (
        (gloss[rep] > 0) & ~puddle[glossy] & ~puddle[rep] & (labels[glossy] == labels[rep])
        & (np.abs(d0 - d1) <= SHARE_DEPTH_REL * d0)
        & (np.einsum("ij,ij->i", normals[glossy], normals[rep]) > SHARE_NORMAL_COS)
    )
    return glossy, np.where(same, rep, glossy)
