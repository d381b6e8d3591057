"""Numba kernels of `weather.water`: the per-pixel optics of a water surface seen from the air
and the screen-space lookup, fused per ray (float32, all cores). Their plain references are the
numpy functions they replace, which the tests compare them with: `optics.fresnel_dielectric`,
`optics.reflect` + `optics.fold_above`, `optics.lobe_frame`, `optics.refract`, and
`_reference.screen_lookup`."""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from ...jit import numba as nb  # configured once for the package (the workqueue threading layer)
from ...physics.wave_kernels import CHUNK, FASTMATH, crossing, phases_at
from ...physics.waves import PARALLEL_DN


# --- the kernels' structured arguments (numba reads namedtuples of arrays and scalars as tuples:
# unpacked on entry, the loops compile exactly as with separate arguments) -----------------------
RayBatch = namedtuple("RayBatch", "origins dirs hit_t")
"""origins (1, 3) (one shared centre) or (N, 3) float32, dirs (N, 3) float32 unit, hit_t (N,)
float32 scene hit distances."""
PlaneFrame = namedtuple("PlaneFrame", "p0 e1 e2 n")
"""The mean water plane: its origin p0 and frame e1, e2, n (3,) float64."""
WaveArrays = namedtuple("WaveArrays", "k amp omega phase")
"""The wave field's components (`physics.waves.WaveField`): k (M, 2), amp, omega, phase (M,) float64."""
CrossingSolve = namedtuple("CrossingSolve", "h0_shared t steps a scan")
"""h0_shared (1,) float64: the height under a shared origin (0 rows: computed per ray); t the
time [s]; steps Newton steps; a the highest crest [m]; scan the bracketing step [m]."""
CrossingsOut = namedtuple("CrossingsOut", "cand s above meets normal point")
"""Outputs (`water.WaterCrossings`): cand, above, meets (N,) bool, s (N,) float64, normal and
point (N, 3) float32."""
HitQuery = namedtuple("HitQuery", "points normals hit")
"""Secondary hits to look up on screen: points, normals (M, 3) float32, hit (M,) bool."""
Pinhole = namedtuple("Pinhole", "rot origin fx fy cx cy width height")
"""The frame's camera: rot (3, 3) float32 camera-to-world rotation, origin (3,) float32,
intrinsics fx, fy, cx, cy (float) and the size width, height (int)."""
ScreenBuffers = namedtuple("ScreenBuffers", "points normals hit rgb")
"""The frame's primary hits (`water.ScreenCache`): points, normals (H W, 3) float32, hit (H W,)
bool, rgb (H W, 3) float32 (0 rows: radiance not wanted)."""
ReuseTest = namedtuple("ReuseTest", "footprints max_stretch min_cos")
"""When a pixel's hit is the same point (`water.REUSE_FOOTPRINTS`, `MAX_FOOTPRINT_STRETCH`,
`REUSE_MIN_NORMAL_COS`)."""
LookupOut = namedtuple("LookupOut", "ok pix rgb")
"""Outputs: ok (M,) bool, pix (M,) int64, rgb (M, 3) float32 (0 rows: not wanted)."""


@nb.njit(parallel=True, cache=True, fastmath=FASTMATH)
def water_crossings(rays, plane, wave, solve, out):
    """Every ray against the water surface in one pass: `water.water_candidates` (the slab
    |height| <= a in front of the scene hit, or an origin inside or below it), the plane frame
    (`WaterSurface.to_plane`, float64), the crossing (`physics.wave_kernels.crossing`), the
    normal there (`waves.normals_from_gradient`, float32) and the crossing point o + s d
    (float32; the origin where the surface is not met before the scene hit).

    rays `RayBatch`, plane `PlaneFrame`, wave `WaveArrays`, solve `CrossingSolve`, out
    `CrossingsOut`. Rays that are no candidates get cand False, s inf, above True (they start
    above the slab), meets False."""
    origins, dirs, hit_t = rays
    p0, e1, e2, nrm = plane
    k, amp, omega, phase = wave
    h0_shared, t, steps, a, scan = solve
    out_cand, out_s, out_above, out_meets, out_normal, out_point = out
    n = dirs.shape[0]
    m = amp.shape[0]
    o_step = 1 if origins.shape[0] > 1 else 0
    shared_h0 = h0_shared.shape[0] > 0
    amp32, kx, ky = amp.astype(np.float32), k[:, 0].astype(np.float32), k[:, 1].astype(np.float32)
    n32 = nrm.astype(np.float32)
    e1_32, e2_32 = e1.astype(np.float32), e2.astype(np.float32)
    al_shared = np.empty(m, np.float32)  # a shared origin's phases: once, not per ray
    if o_step == 0:
        rx = np.float64(origins[0, 0]) - p0[0]
        ry = np.float64(origins[0, 1]) - p0[1]
        rz = np.float64(origins[0, 2]) - p0[2]
        phases_at(k, omega, phase, rx * e1[0] + ry * e1[1] + rz * e1[2], rx * e2[0] + ry * e2[1] + rz * e2[2], t,
                  al_shared)
    for c in nb.prange((n + CHUNK - 1) // CHUNK):
        al = np.empty(m, np.float32)
        be = np.empty(m, np.float32)
        for i in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            j = i * o_step
            rx = np.float64(origins[j, 0]) - p0[0]
            ry = np.float64(origins[j, 1]) - p0[1]
            rz = np.float64(origins[j, 2]) - p0[2]
            ox = rx * e1[0] + ry * e1[1] + rz * e1[2]
            oy = rx * e2[0] + ry * e2[1] + rz * e2[2]
            oh = rx * nrm[0] + ry * nrm[1] + rz * nrm[2]
            d0, d1, d2 = np.float64(dirs[i, 0]), np.float64(dirs[i, 1]), np.float64(dirs[i, 2])
            dh = d0 * nrm[0] + d1 * nrm[1] + d2 * nrm[2]
            # cheap test first: at or below the highest crest (may be under water), or the slab's
            # top face in front of the scene hit
            cand = oh <= a or (dh < -PARALLEL_DN and (oh - a) / -dh < hit_t[i])
            out_cand[i] = cand
            out_meets[i] = False
            for q in range(3):
                out_point[i, q] = origins[j, q]
                out_normal[i, q] = 0.0
            if not cand:
                out_s[i] = np.inf
                out_above[i] = True
                continue
            dx = d0 * e1[0] + d1 * e1[1] + d2 * e1[2]
            dy = d0 * e2[0] + d1 * e2[1] + d2 * e2[2]
            if shared_h0:
                h0 = h0_shared[0]
            else:
                h0 = 0.0
                for q in range(m):
                    h0 += amp[q] * np.sin(k[q, 0] * ox + k[q, 1] * oy - omega[q] * t + phase[q])
            if o_step:
                phases_at(k, omega, phase, ox, oy, t, al)
            s, above, gx, gy = crossing(k, kx, ky, amp32, oh, h0, dx, dy, dh, steps, a, scan,
                                        al if o_step else al_shared, be)
            out_s[i] = s
            out_above[i] = above
            if a == 0.0:  # calm water: the plane's normal everywhere
                vx, vy, vz = n32[0], n32[1], n32[2]
            else:  # n - h_x e1 - h_y e2, normalised
                gx32, gy32 = np.float32(gx), np.float32(gy)
                vx = (-gx32 * e1_32[0] - gy32 * e2_32[0]) + n32[0]
                vy = (-gx32 * e1_32[1] - gy32 * e2_32[1]) + n32[1]
                vz = (-gx32 * e1_32[2] - gy32 * e2_32[2]) + n32[2]
                norm = np.sqrt(vx * vx + vy * vy + vz * vz)
                vx, vy, vz = vx / norm, vy / norm, vz / norm
            out_normal[i, 0], out_normal[i, 1], out_normal[i, 2] = vx, vy, vz
            if s < hit_t[i]:  # the surface lies in front of the scene hit
                out_meets[i] = True
                s32 = np.float32(s)
                for q in range(3):
                    out_point[i, q] = origins[j, q] + dirs[i, q] * s32


@nb.njit(cache=True, inline="always")
def _lobe_t1(mx, my, mz, up):
    """The lobe frame's first axis t1 = normalize(up x m) around the folded mirror m
    (`optics.lobe_frame`); where m lies along up, any perpendicular: the world x (or, for an up
    near x, y) axis crossed with m. -> (x, y, z); t2 = m x t1."""
    ax = up[1] * mz - up[2] * my
    ay = up[2] * mx - up[0] * mz
    az = up[0] * my - up[1] * mx
    norm = np.sqrt(ax * ax + ay * ay + az * az)
    if norm <= 1e-6:  # mirror along up: any perpendicular (the world x axis crossed in)
        if abs(up[0]) < 0.9:
            ax, ay, az = np.float32(0.0), -mz, my  # (1, 0, 0) x m
        else:
            ax, ay, az = mz, np.float32(0.0), -mx  # (0, 1, 0) x m
        norm = np.sqrt(ax * ax + ay * ay + az * az)
    return ax / norm, ay / norm, az / norm


@nb.njit(cache=True, inline="always")
def _from_above(dx, dy, dz, nx, ny, nz, up, ior, reflectance, c_t, s_t, par):
    """One surface point seen along d with normal n (toward the air): Fresnel R (ClimateNeRF supp.
    Eq. 15; `reflectance` >= 0 forces it), the mirror direction folded above the plane of normal
    `up`, the sigma point `par` in 0..3 at angle theta (cos c_t, sin s_t) around it (t1, -t1, t2,
    -t2 of `optics.lobe_frame`, folded) and the refracted direction (air -> water)
    -> (R, mx, my, mz, sx, sy, sz, tx, ty, tz)."""
    dn = dx * nx + dy * ny + dz * nz
    cos_i = max(-dn, np.float32(0.0))  # the back of a wave facet at grazing: R = 1
    if reflectance >= 0.0:
        r = reflectance
    else:
        eta = ior
        cos2_t = (eta * eta - 1.0 + cos_i * cos_i) / (eta * eta)  # > 0: no TIR from the air
        cos_t = np.sqrt(max(cos2_t, 0.0))
        den_s = cos_i + eta * cos_t
        den_p = eta * cos_i + cos_t
        rs = (cos_i - eta * cos_t) / den_s if den_s > 0 else 0.0
        rp = (eta * cos_i - cos_t) / den_p if den_p > 0 else 0.0
        r = min(max(0.5 * (rs * rs + rp * rp), 0.0), 1.0)
    # mirror, folded above the plane
    mx, my, mz = dx - 2 * dn * nx, dy - 2 * dn * ny, dz - 2 * dn * nz
    mu = mx * up[0] + my * up[1] + mz * up[2]
    if mu < 0:
        mx, my, mz = mx - 2 * mu * up[0], my - 2 * mu * up[1], mz - 2 * mu * up[2]
    # lobe frame: t1 = normalize(up x m), t2 = m x t1
    ax, ay, az = _lobe_t1(mx, my, mz, up)
    if par >= 2:  # t2 = m x t1
        ax, ay, az = my * az - mz * ay, mz * ax - mx * az, mx * ay - my * ax
    sgn = np.float32(1.0) if par % 2 == 0 else np.float32(-1.0)
    sx = c_t * mx + s_t * sgn * ax
    sy = c_t * my + s_t * sgn * ay
    sz = c_t * mz + s_t * sgn * az
    su = sx * up[0] + sy * up[1] + sz * up[2]
    if su < 0:
        sx, sy, sz = sx - 2 * su * up[0], sy - 2 * su * up[1], sz - 2 * su * up[2]
    # Snell refraction into the water (the normal faces the ray: cos_i >= 0)
    eta_r = 1.0 / ior
    cos2_t = 1.0 - eta_r * eta_r * (1.0 - cos_i * cos_i)
    cos_t = np.sqrt(max(cos2_t, 0.0))
    k = eta_r * cos_i - cos_t
    tx, ty, tz = eta_r * dx + k * nx, eta_r * dy + k * ny, eta_r * dz + k * nz
    tn = np.sqrt(tx * tx + ty * ty + tz * tz)
    return r, mx, my, mz, sx, sy, sz, tx / tn, ty / tn, tz / tn


@nb.njit(parallel=True, cache=True, fastmath=False)
def surface_from_above(d, n, up, ior, reflectance, theta, parity, out_r, out_mirror, out_side, out_refr):
    """`_from_above` for M surface points seen along d (M, 3) with normals n (M, 3) and sigma
    point parities (M,) -> out_r (M,), out_mirror, out_side, out_refr (M, 3)."""
    c_t = np.float32(np.cos(theta))
    s_t = np.float32(np.sin(theta))
    for i in nb.prange(d.shape[0]):
        r, mx, my, mz, sx, sy, sz, tx, ty, tz = _from_above(d[i, 0], d[i, 1], d[i, 2], n[i, 0], n[i, 1], n[i, 2],
                                                            up, ior, reflectance, c_t, s_t, parity[i])
        out_r[i] = r
        out_mirror[i, 0], out_mirror[i, 1], out_mirror[i, 2] = mx, my, mz
        out_side[i, 0], out_side[i, 1], out_side[i, 2] = sx, sy, sz
        out_refr[i, 0], out_refr[i, 1], out_refr[i, 2] = tx, ty, tz


@nb.njit(cache=True, inline="always")
def _spawn(p, nx, ny, nz, dx, dy, dz, offset, out, row):
    """`rays.spawn_ray` of one ray into out[row]: off the surface point p along the normal, to
    the side the ray leaves to, by offset x max(|p|_inf, 1)."""
    a = max(max(abs(p[0]), abs(p[1])), abs(p[2]))
    scale = max(a, np.float32(1.0)) * offset
    side = np.float32(-1.0) if nx * dx + ny * dy + nz * dz < 0 else np.float32(1.0)
    out[row, 0] = p[0] + nx * (side * scale)
    out[row, 1] = p[1] + ny * (side * scale)
    out[row, 2] = p[2] + nz * (side * scale)


@nb.njit(cache=True, inline="always")
def _lobe_point(mx, my, mz, up, a, b, c):
    """The direction a mu + b t1 + c t2 of the lobe around the (folded) mirror m, in the frame of
    `optics.lobe_frame` (t1 = normalize(up x m), t2 = m x t1; the world x or y axis crossed in
    when m lies along up), folded above the plane of normal up -> (x, y, z)."""
    ax, ay, az = _lobe_t1(mx, my, mz, up)
    bx, by, bz = my * az - mz * ay, mz * ax - mx * az, mx * ay - my * ax
    sx = a * mx + b * ax + c * bx
    sy = a * my + b * ay + c * by
    sz = a * mz + b * az + c * bz
    su = sx * up[0] + sy * up[1] + sz * up[2]
    if su < 0:
        sx, sy, sz = sx - 2 * su * up[0], sy - 2 * su * up[1], sz - 2 * su * up[2]
    return sx, sy, sz


@nb.njit(parallel=True, cache=True, fastmath=False)
def lobe_side_points(mirror, up, side, parity, out):
    """out (M, P, 3) <- the P side points of group parity[i] (side (G, P, 3) float32, the lobe
    rule's coefficients) around the folded mirror directions (M, 3) (`_lobe_point`)."""
    for i in nb.prange(mirror.shape[0]):
        q = parity[i]
        for j in range(side.shape[1]):
            out[i, j, 0], out[i, j, 1], out[i, j, 2] = _lobe_point(mirror[i, 0], mirror[i, 1], mirror[i, 2], up,
                                                                   side[q, j, 0], side[q, j, 1], side[q, j, 2])


@nb.njit(parallel=True, cache=True, fastmath=False)
def rays_from_above(points, d, n, up, ior, reflectance, side, parity, n_side, with_refr, offset,
                    out_r, out_o, out_d):
    """The secondary rays of M surface points seen from the air, written where Embree reads
    them: rows [0, M) the mirror rays, then for j < n_side rows [(1 + j) M, (2 + j) M) each
    point's own side point j of its `parity` (side (G, n_side, 3) float32: `optics.LobeRule.side`,
    the lobe-frame coefficients), then (with_refr) M refracted rays; origins spawned off the
    surface (`rays.spawn_ray`): out_o, out_d ((1 + n_side + with_refr) M, 3). out_r (M,) Fresnel R."""
    m = d.shape[0]
    r_row = (1 + n_side) * m
    one, zero = np.float32(1.0), np.float32(0.0)
    for i in nb.prange(m):
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        r, mx, my, mz, _, _, _, tx, ty, tz = _from_above(d[i, 0], d[i, 1], d[i, 2], nx, ny, nz,
                                                         up, ior, reflectance, one, zero, 0)
        out_r[i] = r
        out_d[i, 0], out_d[i, 1], out_d[i, 2] = mx, my, mz
        # the lobe's rays all leave on the air side: they share the mirror ray's origin
        _spawn(points[i], nx, ny, nz, mx, my, mz, offset, out_o, i)
        q = parity[i]
        for j in range(n_side):
            row = (1 + j) * m + i
            out_d[row, 0], out_d[row, 1], out_d[row, 2] = _lobe_point(mx, my, mz, up, side[q, j, 0], side[q, j, 1],
                                                                       side[q, j, 2])
            for k in range(3):
                out_o[row, k] = out_o[i, k]
        if with_refr:
            out_d[r_row + i, 0], out_d[r_row + i, 1], out_d[r_row + i, 2] = tx, ty, tz
            _spawn(points[i], nx, ny, nz, tx, ty, tz, offset, out_o, r_row + i)


@nb.njit(parallel=True, cache=True, fastmath=False)
def combine_from_above(r, lit, refr_t, n_side, with_refr, src, missing, w0, w1, beta, color, out):
    """R L_reflected + (1 - R) L_refracted per surface point (M,), from the radiance `lit` of
    the rays `rays_from_above` wrote: L_reflected the mirror ray's (n_side 0) or the lobe sum
    w0 L_centre + w1 sum_q sum_j L_side(q, j) (ClimateNeRF supp. Eq. 14 generalised to
    `optics.LobeRule`; src (M, G) as in `interleave_combine`: side point j of group q at row
    (1 + j) M + src, or missing[(-1 - src) n_side + j]); L_refracted the refracted ray's radiance
    attenuated over its underwater length refr_t (M,) (Eq. 16; t_c = exp(-beta D), 0 for an
    infinite path). The same arithmetic as the numpy path: float32 sums, float64 weights."""
    m = r.shape[0]
    r_row = (1 + n_side) * m
    for i in nb.prange(m):
        ri = r[i]
        tc = np.float32(0.0)
        if with_refr and np.isfinite(refr_t[i]):
            tc = np.float32(np.exp(-beta * np.float64(refr_t[i])))
        # the side points' sums, each channel in the same order as one channel at a time, but
        # each borrowed row read once (its 3 channels together: the rows are scattered)
        a0, a1, a2 = np.float32(0.0), np.float32(0.0), np.float32(0.0)
        if n_side:
            for q in range(src.shape[1]):
                s = src[i, q]
                for j in range(n_side):
                    if s >= 0:
                        row = (1 + j) * m + s
                        a0 += lit[row, 0]
                        a1 += lit[row, 1]
                        a2 += lit[row, 2]
                    else:
                        row = (-1 - s) * n_side + j
                        a0 += missing[row, 0]
                        a1 += missing[row, 1]
                        a2 += missing[row, 2]
        for ch in range(3):
            if n_side:
                acc = a0 if ch == 0 else (a1 if ch == 1 else a2)
                refl = np.float32(w0 * np.float64(lit[i, ch]) + w1 * np.float64(acc))
            else:
                refl = lit[i, ch]
            v = ri * refl
            if with_refr:
                under = lit[r_row + i, ch] * tc + color[ch] * (np.float32(1.0) - tc)
                v += (np.float32(1.0) - ri) * under
            out[i, ch] = v


@nb.njit(parallel=True, cache=True)
def screen_lookup(query, cam, screen, test, out):
    """`_reference.screen_lookup` per ray: project each hit (query `HitQuery`) into the camera
    (`Pinhole`), take its pixel, accept it when that pixel's primary hit (screen `ScreenBuffers`)
    is the same point (within `test.footprints` of the pixel footprint, stretched by 1/cos up to
    max_stretch) on a surface facing the same way (`ReuseTest`). With out.rgb (N, 3) (0 rows: not
    wanted), an accepted ray's out.rgb is its pixel's screen.rgb (out `LookupOut`)."""
    points, normals, hit = query
    rot, origin, fx, fy, cx, cy, width, height = cam
    scr_points, scr_normals, scr_hit, scr_rgb = screen
    footprints, max_stretch, min_cos = test
    out_ok, out_pix, out_rgb = out
    want_rgb = out_rgb.shape[0] > 0
    for i in nb.prange(points.shape[0]):
        out_ok[i] = False
        out_pix[i] = 0
        if not hit[i]:
            continue
        vx = points[i, 0] - origin[0]
        vy = points[i, 1] - origin[1]
        vz = points[i, 2] - origin[2]
        x = vx * rot[0, 0] + vy * rot[1, 0] + vz * rot[2, 0]
        y = vx * rot[0, 1] + vy * rot[1, 1] + vz * rot[2, 1]
        z = vx * rot[0, 2] + vy * rot[1, 2] + vz * rot[2, 2]
        if not z > 0:
            continue
        col = np.floor(fx * x / z + cx)
        row = np.floor(fy * y / z + cy)
        if col < 0 or col >= width or row < 0 or row >= height:
            continue
        p = int(row) * width + int(col)
        out_pix[i] = p
        if not scr_hit[p]:
            continue
        dist = np.sqrt(vx * vx + vy * vy + vz * vz)
        cos = abs(vx * normals[i, 0] + vy * normals[i, 1] + vz * normals[i, 2]) / max(dist, 1e-9)
        footprint = z / fx * min(1.0 / max(cos, 1e-9), max_stretch)
        gx = scr_points[p, 0] - points[i, 0]
        gy = scr_points[p, 1] - points[i, 1]
        gz = scr_points[p, 2] - points[i, 2]
        if np.sqrt(gx * gx + gy * gy + gz * gz) > footprints * footprint:
            continue
        same = abs(scr_normals[p, 0] * normals[i, 0] + scr_normals[p, 1] * normals[i, 1] + scr_normals[p, 2] * normals[i, 2])
        out_ok[i] = same >= min_cos
        if want_rgb and out_ok[i]:
            for k in range(3):
                out_rgb[i, k] = scr_rgb[p, k]


@nb.njit(cache=True, inline="always")
def _lum(rgb, r, c, wts):
    """Clipped luminance of pixel (r, c): the frame as it will be displayed; NaN where a channel
    is NaN (as numpy's clip and dot: the scores then ignore the pixel's pairs)."""
    acc = np.float32(0.0)
    for k in range(3):
        v = rgb[r, c, k]
        if v != v:
            return np.float32(np.nan)
        acc += min(max(v, np.float32(0.0)), np.float32(1.0)) * wts[k]
    return acc


@nb.njit(parallel=True, cache=True)
def aa_scores(rgb, water, normals, wts, gain, out):
    """`_reference.aa_scores` per pixel: rgb (h, w, 3) linear, water (h, w) bool, normals
    (h, w, 3) (0 off the surface), wts (3,) luminance weights -> out (h, w): max over the 4
    neighbours of the clipped-luminance step and gain x the normal step (between two surface
    pixels), on or next to water; 0 elsewhere; a step to or from NaN counts as none. Each pixel's luminance once (`_lum`, a first pass
    over the rows within 2 of a row with water: the score pass reads a pixel's 4 neighbours, and
    scores only pixels next to water), not once per neighbour."""
    h, w = water.shape
    wet_row = np.zeros(h, np.bool_)
    for r in nb.prange(h):
        for c in range(w):
            if water[r, c]:
                wet_row[r] = True
                break
    lum = np.empty((h, w), np.float32)  # rows left unset are never read
    for r in nb.prange(h):
        read = False
        for rr in range(max(r - 2, 0), min(r + 3, h)):
            read = read or wet_row[rr]
        if read:
            for c in range(w):
                lum[r, c] = _lum(rgb, r, c, wts)
    for r in nb.prange(h):
        for c in range(w):
            near = water[r, c] or (r > 0 and water[r - 1, c]) or (r < h - 1 and water[r + 1, c]) \
                or (c > 0 and water[r, c - 1]) or (c < w - 1 and water[r, c + 1])
            if not near:
                out[r, c] = 0.0
                continue
            lc = lum[r, c]
            on_c = normals[r, c, 0] != 0 or normals[r, c, 1] != 0 or normals[r, c, 2] != 0
            best = 0.0
            for k in range(4):
                rr = r + (-1 if k == 0 else 1 if k == 1 else 0)
                cc = c + (-1 if k == 2 else 1 if k == 3 else 0)
                if rr < 0 or rr >= h or cc < 0 or cc >= w:
                    continue
                d = abs(lc - lum[rr, cc])
                if d > best:  # a NaN step (a NaN pixel) is no contrast: `d > best` is False
                    best = d
                on_n = normals[rr, cc, 0] != 0 or normals[rr, cc, 1] != 0 or normals[rr, cc, 2] != 0
                if on_c and on_n:
                    dn = 0.0
                    for q in range(3):
                        a = abs(normals[r, c, q] - normals[rr, cc, q])
                        if a > dn:
                            dn = a
                    if gain * dn > best:
                        best = gain * dn
            out[r, c] = best


@nb.njit(cache=True)
def interleave_sources(block, parity, out_src):
    """`_reference.interleave_sources`: for M rays in B x B blocks (block (M,) int64 ids,
    dense after subtracting their minimum; parity (M,) in 0..G - 1, one ray per (block,
    parity)), out_src (M, G) int32 (`water.SOURCE_DTYPE`): which ray traced each side group of this ray's block (-1:
    none). Sequential: the table is a scatter, and the whole pass is a few ms."""
    m = block.shape[0]
    g = out_src.shape[1]
    if m == 0:
        return
    lo = block.min()
    hi = block.max()
    table = np.full((hi - lo + 1, g), -1, np.int64)
    for i in range(m):
        table[block[i] - lo, parity[i]] = i
    for i in range(m):
        b = block[i] - lo
        for q in range(g):
            out_src[i, q] = table[b, q]


@nb.njit(cache=True)
def _window_offsets(b, pitch):
    """(b, b, b^2, 4) int64: for a ray at row mod b = rm and column mod b = cm, the flat offsets
    (rows of `pitch`) of the 4 pixels it looks at for group q = qr b + qc, in search order: the
    pixel of that parity in the b x b window (offsets -(b - 1) // 2 .. b // 2 on each axis:
    (q - r) mod b, less b past b // 2), then the same parity b pixels the other way along the
    row offset, the column offset, and both. Every offset is at most b pixels on each axis."""
    half = b // 2
    near = np.empty((b, b), np.int64)
    far = np.empty((b, b), np.int64)
    for rm in range(b):
        for q in range(b):
            d = (q - rm) % b
            if d > half:
                d -= b
            near[rm, q] = d
            far[rm, q] = d - b if d > 0 else d + b
    offs = np.empty((b, b, b * b, 4), np.int64)
    for rm in range(b):
        for cm in range(b):
            for qr in range(b):
                for qc in range(b):
                    q = qr * b + qc
                    offs[rm, cm, q, 0] = near[rm, qr] * pitch + near[cm, qc]
                    offs[rm, cm, q, 1] = far[rm, qr] * pitch + near[cm, qc]
                    offs[rm, cm, q, 2] = near[rm, qr] * pitch + far[cm, qc]
                    offs[rm, cm, q, 3] = far[rm, qr] * pitch + far[cm, qc]
    return offs


@nb.njit(parallel=True, cache=True)
def interleave_window_sources(pixel, height, width, b, out_src):
    """`_reference.interleave_window_sources`: for M rays at pixels pixel (M,) int64 (row-major in
    a height x width image, at most one ray a pixel) whose parity is (row % b) b + col % b,
    out_src (M, b^2) int32 (`water.SOURCE_DTYPE`): the ray that traces side group q = qr b + qc for each ray, the one at
    the pixel of that parity in the b x b window around it (row offsets -(b - 1) // 2 .. b // 2,
    the same for columns); where that pixel has no ray, the one of the same parity b pixels the
    other way along the row offset, the column offset, then both; -1: none of them. The rays'
    table has a border of b pixels of -1 (no ray outside the image: no bounds tests), filled in
    ray order; the rays' rows in parallel, their offsets from `_window_offsets` by row and
    column mod b (no per-group modulo, no array views in the loop)."""
    m = pixel.shape[0]
    pitch = width + 2 * b
    table = np.full((height + 2 * b) * pitch, -1, np.int64)
    for i in range(m):
        r = pixel[i] // width
        c = pixel[i] - r * width
        table[(r + b) * pitch + c + b] = i
    offs = _window_offsets(b, pitch)
    g = b * b
    for i in nb.prange(m):
        r = pixel[i] // width
        c = pixel[i] - r * width
        rm = r % b
        cm = c % b
        at = (r + b) * pitch + c + b
        for q in range(g):
            found = table[at + offs[rm, cm, q, 0]]
            if found < 0:
                found = table[at + offs[rm, cm, q, 1]]
                if found < 0:
                    found = table[at + offs[rm, cm, q, 2]]
                    if found < 0:
                        found = table[at + offs[rm, cm, q, 3]]
            out_src[i, q] = found


@nb.njit(parallel=True, cache=True)
def _lacking_masks(src, out):
    """out (M,) uint64: bit q set where ray i has no source for group q (src[i, q] < 0), G <= 64."""
    for i in nb.prange(src.shape[0]):
        bits = np.uint64(0)
        for q in range(src.shape[1]):
            if src[i, q] < 0:
                bits |= np.uint64(1) << np.uint64(q)
        out[i] = bits


@nb.njit(cache=True)
def interleave_fill_missing(block, src):
    """`_reference.interleave_fill_missing`: the side groups some ray of a block found no source
    for (src < 0 in the (M, G) table of `interleave_sources` or `interleave_window_sources`) are
    traced once per block and group, by the block's members in turn (the block's k-th such group
    by member k mod n, in ray order): -> (rows, groups) (J,) int64, the ray that traces each and
    the group, blocks in order of their first ray; each member lacking that group gets src =
    -1 - j for the j-th of them. Each ray's lacking groups as one bit mask (`_lacking_masks`, one
    parallel pass over src; G <= 64, blocks of at most 8 x 8), OR-ed over its block: a block
    whose members all have every source (inside the water) is skipped without reading src again."""
    m, g = src.shape
    rows = np.empty(0, np.int64)
    groups = np.empty(0, np.int64)
    if m == 0:
        return rows, groups
    lack = np.empty(m, np.uint64)
    _lacking_masks(src, lack)
    lo = block.min()
    nb_ = block.max() - lo + 1
    count = np.zeros(nb_ + 1, np.int64)
    block_lack = np.zeros(nb_, np.uint64)
    for i in range(m):
        b = block[i] - lo
        count[b + 1] += 1
        block_lack[b] |= lack[i]
    start = np.cumsum(count)  # members of block b at start[b]:start[b + 1] of `members`
    fill = start[:-1].copy()
    members = np.empty(m, np.int64)
    order = np.empty(nb_, np.int64)  # blocks by their first ray
    seen = np.zeros(nb_, np.bool_)
    n_order = 0
    total = 0
    for i in range(m):
        b = block[i] - lo
        members[fill[b]] = i
        fill[b] += 1
        if not seen[b]:
            seen[b] = True
            order[n_order] = b
            n_order += 1
            bits = block_lack[b]
            while bits:  # the groups some member of this block lacks
                total += 1
                bits &= bits - np.uint64(1)
    rows = np.empty(total, np.int64)
    groups = np.empty(total, np.int64)
    j = 0
    for o in range(n_order):
        b = order[o]
        bits = block_lack[b]
        if bits == 0:  # every member has every group's source
            continue
        n = start[b + 1] - start[b]
        k = 0
        for q in range(g):
            bit = np.uint64(1) << np.uint64(q)
            if not (bits & bit):
                continue
            rows[j] = members[start[b] + k % n]
            groups[j] = q
            k += 1
            for e in range(start[b], start[b + 1]):
                if lack[members[e]] & bit:
                    src[members[e], q] = -1 - j
            j += 1
    return rows, groups


@nb.njit(parallel=True, cache=True, fastmath=False)
def interleave_combine(centre, own, src, missing, n_side, w0, w1, out):
    """`_reference.interleave_combine` per ray: out = w0 centre + w1 (sum of the G groups' side
    points), side point j of group q from own[j M + src] where src >= 0, else
    missing[(-1 - src) n_side + j] (own (n_side M, 3), M = len(centre); src (M, G)). The same
    arithmetic as numpy: the side points summed in float32 in order, the weights in float64."""
    m = centre.shape[0]
    g = src.shape[1]
    for i in nb.prange(m):
        for ch in range(3):
            acc = np.float32(0.0)
            for q in range(g):
                s = src[i, q]
                for j in range(n_side):
                    acc += own[j * m + s, ch] if s >= 0 else missing[(-1 - s) * n_side + j, ch]
            out[i, ch] = np.float32(w0 * np.float64(centre[i, ch]) + w1 * np.float64(acc))


@nb.njit(parallel=True, cache=True)
def gather_surface_rays(idx, point, dirs, normal, block, parity, out_p, out_d, out_n, out_block, out_parity):
    """Rows idx (M,) of the crossings' point and normal and of the rays' dirs (N, 3) float32, and
    of the interleave's block and parity (N,) int64 (0 rows: none), in one pass."""
    has_il = block.shape[0] > 0
    for j in nb.prange(idx.shape[0]):
        i = idx[j]
        for q in range(3):
            out_p[j, q] = point[i, q]
            out_d[j, q] = dirs[i, q]
            out_n[j, q] = normal[i, q]
        if has_il:
            out_block[j] = block[i]
            out_parity[j] = parity[i]


@nb.njit(parallel=True, cache=True)
def scatter_surface_rays(idx, rgb, s, normal, out_rgb, out_surface, out_through, out_depth, out_media, out_normals):
    """The water surface's radiance rgb (M, 3), distance s (N,) and normal (N, 3) into rows idx
    (M,) of the per-ray buffers (surface, through: True; depth and media: s), in one pass."""
    for j in nb.prange(idx.shape[0]):
        i = idx[j]
        out_surface[i] = True
        out_through[i] = True
        out_depth[i] = np.float32(s[i])
        out_media[i] = np.float32(s[i])
        for q in range(3):
            out_rgb[i, q] = rgb[j, q]
            out_normals[i, q] = normal[i, q]


@nb.njit(parallel=True, cache=True)
def inside_extent(rows, points, p0, e1, e2, lo, hi, out):
    """out (J,) bool <- whether points[rows] (J of (N, 3) float32) lie inside the plane
    rectangle lo..hi (2,) float64 in the plane's (e1, e2) coordinates around p0 (float64, the
    arithmetic of `WaterSurface.is_wet`'s extent test), without gathering the points."""
    for j in nb.prange(rows.shape[0]):
        i = rows[j]
        r0 = np.float64(points[i, 0]) - p0[0]
        r1 = np.float64(points[i, 1]) - p0[1]
        r2 = np.float64(points[i, 2]) - p0[2]
        x = r0 * e1[0] + r1 * e1[1] + r2 * e1[2]
        y = r0 * e2[0] + r1 * e2[1] + r2 * e2[2]
        out[j] = x >= lo[0] and x <= hi[0] and y >= lo[1] and y <= hi[1]


@nb.njit(parallel=True, cache=True)
def rippled_normals(normals, grad, out):
    """`_reference.rippled_normals` per row: out = normalize(n - g) in float64, rounded to
    float32, where the ripple gradient g (M, 3) float64 is not zero (any component, NaN too);
    the float32 normal (M, 3) as it is elsewhere."""
    for i in nb.prange(normals.shape[0]):
        g0, g1, g2 = grad[i, 0], grad[i, 1], grad[i, 2]
        if g0 != 0 or g1 != 0 or g2 != 0:
            a = np.float64(normals[i, 0]) - g0
            b = np.float64(normals[i, 1]) - g1
            c = np.float64(normals[i, 2]) - g2
            nn = np.sqrt(a * a + b * b + c * c)
            out[i, 0], out[i, 1], out[i, 2] = a / nn, b / nn, c / nn
        else:
            out[i, 0], out[i, 1], out[i, 2] = normals[i, 0], normals[i, 1], normals[i, 2]


@nb.njit(parallel=True, cache=True)
def coarse_fill(pix, fine, row_of, lit_c, disp_c, ci, normals, faces, h, w, s, tol, normal_cos, filled, rgb):
    """`_reference.coarse_fill` per ray: for the rays `fine` (J,) (rows of pix (M,)) between the
    grid, the bilinear mix of the up to 4 grid rays around (row_of (h w,) int64: a grid pixel's
    row in lit_c (C, 3) and in disp_c, their `conventions.linear_to_srgb`, -1: not water seen from the air; ci
    (C,): its row in normals (M, 3)),
    where all of them exist, their radiance is finite, their display-encoded radiance spans at
    most tol per channel, the ray's normal is within normal_cos of theirs and its mirror ray hit
    the same face as theirs (faces (M,) int64, -1 sky; an empty array: no such test): filled[row]
    True, rgb[row] the mix (float64 sums, as numpy's). Finite and <= 1 (where the display
    encoding clips, so the tolerance could not see a difference that camera fog or the AA's
    average would show) are tested per corner, not left to min/max, which drop a NaN in numba
    (session 9 L8)."""
    for j in nb.prange(fine.shape[0]):
        i = fine[j]
        r = pix[i] // w
        c = pix[i] - r * w
        fy = (r % s) / s
        fx = (c % s) / s
        r0 = r - r % s
        c0 = c - c % s
        ok = True
        a0, a1, a2 = 0.0, 0.0, 0.0
        lo0, lo1, lo2 = np.float32(np.inf), np.float32(np.inf), np.float32(np.inf)
        hi0, hi1, hi2 = -np.float32(np.inf), -np.float32(np.inf), -np.float32(np.inf)
        for q in range(4):
            dy = q // 2
            dx = q % 2
            wgt = (fy if dy else 1.0 - fy) * (fx if dx else 1.0 - fx)
            if wgt <= 0:
                continue
            rr = r0 + dy * s
            cc = c0 + dx * s
            if rr >= h or cc >= w:
                ok = False
                break
            k = row_of[rr * w + cc]
            if k < 0:
                ok = False
                break
            g = ci[k]
            dot = normals[i, 0] * normals[g, 0] + normals[i, 1] * normals[g, 1] + normals[i, 2] * normals[g, 2]
            if dot < normal_cos:
                ok = False
                break
            if faces.shape[0] and faces[i] != faces[g]:
                ok = False
                break
            l0, l1, l2 = lit_c[k, 0], lit_c[k, 1], lit_c[k, 2]
            if not (np.isfinite(l0) and np.isfinite(l1) and np.isfinite(l2)) or max(l0, max(l1, l2)) > 1.0:
                ok = False
                break
            a0 += wgt * lit_c[k, 0]
            a1 += wgt * lit_c[k, 1]
            a2 += wgt * lit_c[k, 2]
            d0, d1, d2 = disp_c[k, 0], disp_c[k, 1], disp_c[k, 2]
            lo0, lo1, lo2 = min(lo0, d0), min(lo1, d1), min(lo2, d2)
            hi0, hi1, hi2 = max(hi0, d0), max(hi1, d1), max(hi2, d2)
        if ok and max(hi0 - lo0, max(hi1 - lo1, hi2 - lo2)) <= tol:
            filled[i] = True
            rgb[i, 0] = np.float32(a0)
            rgb[i, 1] = np.float32(a1)
            rgb[i, 2] = np.float32(a2)
