"""Which of a trained field's density the photos attest: the evidence that a roof is there.

A field is fitted to photos; density no training sightline reached, or that every sightline which
reached it saw past, is the fit's guess, not matter the photos show (the fox's haze 20-80 cm over
its head: a median of 2 of 50 cameras reach it, 38-46 % of it none; issue 12). A flake is stopped
by matter, so the snow's fall test on a reconstructed field asks only the density here:

1. the density is baked on a grid of cubic cells, `cells` along the box's longest side, at the
   cells' centres (`extract.density_grid`, known-empty occupancy cells skipped);
2. every training camera's sightlines (a pixel stride: about `rays_per_cell` rays a cell at the
   camera's median stop depth) march through the baked grid (nearest cell, steps of half a cell);
   each ray stops where its transmittance first falls under `reach_t`;
3. per cell, over cameras: reached = some ray of the camera had T >= reach_t at the cell;
   seen past = some ray of the camera still had T >= reach_t `past` further on (a surface's
   depth: the ray saw through the cell to beyond it) where the ray crossed the cell's surface
   (|d . n| >= `cross_cos`, n the unit gradient of the bake's optical depth blurred by
   `normal_blur` cells); a pass edge-on to it is not counted as seeing past, while the same
   sightline still counts as reaching the cell. So a cell seen only edge-on, even one every
   sightline that reached it saw past, is skin: density seen only edge-on (haze included) counts
   as roof. That is an empirical choice, measured, not a derivation (review shelter-8);
4. skin = reached by at least one camera and seen past by at most `share` of the cameras that
   reach it;
5. (`enclosed`) a second pass over the same rays: past each ray's stop, the cells it does not
   reach are hidden behind attested skin (the cell it stopped in is skin) or behind unattested
   density; a cell no camera reaches counts where some camera has it behind skin and none behind
   unattested density (the inside of what the photos show);
6. roof = skin or enclosed, not seen past; the roof density is the baked density there, 0 elsewhere.

Counts are per camera, not per ray: each camera's rays set flags (a race-free write of 1 from
the parallel loop), which are then added to the counts, so with a stride near one ray a cell the
count is about the rays. The kernels are in `_shelter_kernels`, their numpy definitions in
`_reference`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..config import ConfigError, check_positive, check_range
from ._reference import hidden_reference, sightlines_reference
from ._shelter_kernels import Grid, March, Rays, add_flags_kernel, fall_tau_kernel, hidden_kernel, sightlines_kernel

PROBE_PIXELS = 64
"""The long side, pixels, of the coarse pass that measures a camera's median stop depth (the
stride's scale)."""


@dataclass(frozen=True)
class ShelterConfig:
    """The evidence grid's knobs (`Snow.evidence_*` give them for the snow)."""

    cells: int = 256
    """Baked cells along the box's longest side. 256: half the cpu preset's finest hash level
    (box / 512, `train.CPU_FINEST`), cells of 0.8 cm on the fox (0.72 m a unit), a twelfth of
    `past`; 3.1 s to bake at 2 threads (the lead's measure), 38 s at 512 at one thread loaded
    (below). The bench entry `snow-evidence` measures it against 512 cells at stride 1; only its
    quick form was run (fox, loaded; session 16's rule, cross_cos 0): 128 cells change 8.8 % of 800 up-facing points' fall answer
    against 256, so 128 is not converged. 256 against 512 (session 17, /work/s17/shelter/cells512.py:
    the bench's 4,000 points, both at rays_per_cell 1, cross_cos 0.7, the roof grid alone; fox,
    one thread, load ~4): 4.4 % of the fall answers differ (open 0.240 / 0.247), 21 s against
    167 s (bake 7.9 / 38.3 s); `normal_blur` is in cells, so the 512 arm's normals are blurred
    over half the metres too: the 4.4 % mixes the grid's resolution with the normals' scale
    (review shelter-10). The bench entry itself (a stride-1 reference) is not run. 45 cm on
    the 116 m street box, over four times `past`."""
    rays_per_cell: float = 1.0
    """Rays a camera casts per baked cell's width at its median stop depth (the pixel stride:
    the camera is resized to fx' = depth x rays_per_cell / cell, never above its own pixels)."""
    reach_t: float = 0.5
    """A ray reaches a cell while its transmittance is at least this (the extraction's median
    depth: what the mesh calls the surface is where T falls to 1/2)."""
    share: float = 0.0
    """A reached cell is roof where at most this share of the cameras that reach it see past it;
    0: none does."""
    cross_cos: float = 0.7
    """A camera's pass through a cell counts as seen past only where its sightline crosses the
    cell's surface: |d . n| >= this (n: `normal_blur`; a cell with no gradient has no surface to
    graze, and every pass counts there); 0: every pass counts (session 16's rule). An edge-on
    sightline is evidence of reaching a cell, not of seeing past it: a cell seen only edge-on is
    skin even where every sightline that reached it saw past (the cost: such haze roofs too). A
    second cost (final read B1 of session 17, a strict xfail in tests/field/test_shelter.py): in a
    one-cell-thick sheet the gradient across it is zero by symmetry, so the normal lies in its plane
    and face-on passes count as edge-on: 0.08 of a thin haze sheet every camera sees through is roof
    (0.22-0.26 with 10 % noise); not measured on the fox; a further reason the test is opt-in.
    Measured through the public path (`snow_cover.field_fall`, /work/s17/shelter/pub.py, 256
    cells, straight-up fall rays from the up-facing recon-mesh hits, one thread), 0 -> 0.7:
    reconstructed box_under_roof truly sheltered open 0.469 -> 0.031 (truly open 0.986 -> 0.985);
    the reconstructed street's truly sheltered 0.216 -> 0.196 (open 0.991 -> 0.991); the fox's
    head top (view 37) 0.611 -> 0.499. The sweep 0.5 / 0.6 / 0.8 (a scratch twin of this
    kernel, /work/s17/shelter/v17.py, which gives the same figures at 0 and 0.7): roof box 0.130
    / 0.059 / 0.024, fox head 0.553 / 0.527 / 0.475, street at 0.5 0.198: 0.7 is the least of
    them that keeps the roof box under 0.05. Which part does it (the reviewer's scratch kernel,
    /work/s17/reviews/shelter/crossreach.py, roof box / fox head 37): dropping edge-on passes only
    where some crossing sightline reached the cell (the reading "a steep camera stopped in the
    cell the skim passed") 0.460 / 0.570, nothing like the fix; requiring also that some reaching
    camera did not see past 0.195 / 0.510; the rest of the fix (0.195 -> 0.031) rests on cells
    that every camera reaching them saw past, all edge-on: 4,577 of 67,828 dense skin cells on
    the roof box, 4,423 of 180,567 on the fox, 2,625 of 26,391 on the street."""
    normal_blur: float = 1.0
    """The cells' normals for `cross_cos` (`cell_normals`): the gradient of the bake's optical
    depth per cell (clipped at `NORMAL_TAU_CLIP`) blurred by a Gaussian of this many cells (0:
    not blurred), unit length; zero where it is under `NORMAL_FLAT_TAU` a cell."""
    enclosed: bool = True
    """Whether the unreached cells hidden only behind attested skin count too
    (`Evidence.roof_mask`): a camera's sightline stops where T falls to `reach_t`, so the skin a
    camera reaches holds at most -ln reach_t (+ one cell) of optical depth along it, and a fall ray
    at the same T threshold passes a soft roof on its skin alone (review shelter-1: a 20 cm slab
    of optical depth 1 lets the flake through, T 0.61). Measured (/work/s16/shelter/variants.py,
    start 1 cell, 512 cells on the street, before the stop cell was read at its step's midpoint):
    the reconstructed street's truth-sheltered pixels fall open 0.34 -> 0.29 (under the balcony
    0.59 -> 0.37; the mesh test 0.22, 0.32), the fox's head top 0.68 -> 0.62."""

    def __post_init__(self) -> None:
        if isinstance(self.cells, bool) or int(self.cells) != self.cells or self.cells < 2:
            raise ConfigError(f"evidence cells: must be an integer >= 2, got {self.cells!r}")
        check_positive("evidence rays_per_cell", self.rays_per_cell)
        check_range("evidence reach_t", self.reach_t, 0.0, 1.0)
        if self.reach_t <= 0:  # T never falls under 0: no sightline stops, nothing is reached as a surface
            raise ConfigError(f"evidence reach_t: must be above 0, got {self.reach_t!r}")
        check_range("evidence share", self.share, 0.0, 1.0)
        check_range("evidence cross_cos", self.cross_cos, 0.0, 1.0)
        check_positive("evidence normal_blur", self.normal_blur, allow_zero=True)


@dataclass
class Evidence:
    """The baked density (nx, ny, nz) float32 per unit length at cell centres, cell i spanning
    lo + [i, i + 1) voxel; per cell the number of cameras that reached it and that saw past it;
    the distance `past` (field units) and the config; stats and timings for the manifest."""

    sigma: np.ndarray
    lo: np.ndarray
    voxel: float
    reached: np.ndarray
    seen_past: np.ndarray
    past: float
    config: ShelterConfig
    stats: dict = field(default_factory=dict)
    hidden_attested: np.ndarray | None = None
    hidden_unattested: np.ndarray | None = None

    def skin_mask(self, share: float | None = None) -> np.ndarray:
        """(nx, ny, nz) bool: reached and seen past by at most `share` (the config's) of the
        cameras that reach it: the attested skin of what the photos show."""
        share = self.config.share if share is None else share
        return (self.reached > 0) & (self.seen_past <= share * self.reached)

    def roof_mask(self, share: float | None = None, enclosed: bool | None = None) -> np.ndarray:
        """(nx, ny, nz) bool: the skin (`skin_mask`, at `share`); enclosed (the config's): also
        the cells no camera reaches that every camera which has them past its stop has past an
        attested skin cell, none past unattested density (the inside of a seen object: a slab's
        core, a balcony's, whose skin alone holds about ln 2 along the sightlines)."""
        share = self.config.share if share is None else share
        enclosed = self.config.enclosed if enclosed is None else enclosed
        seen = self.reached > 0
        if enclosed and self.hidden_attested is not None:
            seen = seen | ((self.hidden_attested > 0) & (self.hidden_unattested == 0))
        return seen & (self.seen_past <= share * self.reached)

    def roof(self, share: float | None = None, enclosed: bool | None = None) -> np.ndarray:
        """The roof density: the baked sigma where `roof_mask`, 0 elsewhere. (nx, ny, nz) float32."""
        return np.where(self.roof_mask(share, enclosed), self.sigma, np.float32(0.0)).astype(np.float32)


def box_span(lo: np.ndarray, hi: np.ndarray, origins: np.ndarray, dirs: np.ndarray, near: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Slab test: (t_near, t_far) (N,) float64 of rays (N, 3) through the box [lo, hi], t_near at
    least `near`; t_far <= t_near where a ray misses it. A direction component of 0 (a ray
    parallel to a pair of the box's planes) is inside between them or misses."""
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a = (lo - o) * inv
        b = (hi - o) * inv
    par = d == 0
    inside = (o >= lo) & (o <= hi)
    a = np.where(par, np.where(inside, -np.inf, np.inf), a)
    b = np.where(par, np.inf, b)  # outside a pair of planes it is parallel to: t_near = inf, a miss
    tn = np.maximum(np.minimum(a, b).max(axis=1), near)
    tf = np.maximum(a, b).min(axis=1)
    return tn, tf


def grid_span(lo: np.ndarray, voxel: float, shape, o, d, near: float = 0.0):
    """`box_span` of a grid's box (lo + shape x voxel)."""
    return box_span(lo, lo + np.asarray(shape, np.float64) * voxel, o, d, near)


def fall_transmittance(grid: np.ndarray, lo: np.ndarray, voxel: float, origins: np.ndarray, dirs: np.ndarray, *,
                       start: float, t_min: float = 0.0) -> np.ndarray:
    """(N,) float64 transmittance of a density grid (cells of `voxel`, from lo) along rays (N, 3)
    (unit dirs) from `start` along each to the grid's box exit, steps of half a cell. A ray is
    stopped once it falls under t_min (under it only "< t_min" is exact)."""
    o = np.ascontiguousarray(origins, np.float64).reshape(-1, 3)
    d = np.ascontiguousarray(dirs, np.float64).reshape(-1, 3)
    tn, tf = grid_span(lo, voxel, grid.shape, o, d, near=start)
    out = np.zeros(len(o))
    if len(o):
        tau_max = -math.log(t_min) if t_min > 0 else np.inf
        fall_tau_kernel(Grid(np.ascontiguousarray(grid, np.float32), np.asarray(lo, np.float64), float(voxel)), Rays(o, d, tn, tf),
                        0.5 * voxel, float(tau_max), out)
    return np.exp(-out)


NORMAL_TAU_CLIP = 30.0
"""`cell_normals` reads the bake as optical depth per cell clipped here: a cell of optical depth
30 lets e^-30 through, nothing any sightline can tell from more, so what lies beyond is the same
wall to the normal (and one saturated cell, float32's largest, does not dwarf every other
gradient: review shelter-4)."""
NORMAL_FLAT_TAU = 1e-6
"""...and a cell is flat (a zero normal: every pass counts there) where the blurred optical depth
per cell changes by less than this per cell: an absolute threshold, not one relative to the grid's
steepest cell."""


def cell_normals(sigma: np.ndarray, blur: float, voxel: float = 1.0) -> np.ndarray:
    """(3, nx, ny, nz) float32 unit normals of a baked density (per unit length, cells of
    `voxel`): the gradient (central differences, one-sided at the grid's faces) of its optical
    depth per cell, clipped at `NORMAL_TAU_CLIP`, blurred by a Gaussian of `blur` cells (0: not
    blurred), normalised; zero where the gradient is under `NORMAL_FLAT_TAU` a cell (no surface).
    The sign is not used (`cross_cos` asks |d . n|). A known weak case (review shelter-9, not
    handled): inside near-uniform density (a haze blob, a soft interior) the blurred gradient is
    tiny but above the flat threshold, its direction noise, and about 70 % of the passes through
    such a cell are dropped whatever the sightlines; the reviewer's sweep of a relative flat test
    (|grad tau| >= f tau, /work/s17/reviews/shelter/localflat.py): f 0.3 gives the fox's head top
    0.499 -> 0.548 at roof box 0.031 -> 0.036, but f 0.5 unroofs the roof box (0.337), so it is
    not adopted without a finer sweep and the fox's frames. Memory: three times the bake (float32 x 3;
    63 MB on the fox at 256 cells, about 0.5 GB at 512), with the blurred copy and the norm (each
    the bake's size) alive while it runs; freed once the sightlines ran."""
    from scipy.ndimage import gaussian_filter

    s = np.nan_to_num(np.asarray(sigma, np.float32), nan=0.0, posinf=np.finfo(np.float32).max, neginf=0.0)
    if s.size == 0 or min(s.shape) < 2:
        return np.zeros((3,) + s.shape, np.float32)
    tau = np.minimum(np.maximum(s, 0.0) * np.float32(voxel), np.float32(NORMAL_TAU_CLIP))
    sm = gaussian_filter(tau, float(blur), mode="nearest") if blur > 0 else tau
    del tau
    out = np.empty((3,) + s.shape, np.float32)
    for a in range(3):
        out[a] = np.gradient(sm, axis=a)
    del sm
    norm = np.sqrt((out * out).sum(axis=0))
    flat = ~(norm >= NORMAL_FLAT_TAU)
    out /= np.where(flat, np.float32(1.0), norm)[None]
    out[:, flat] = 0.0
    return out


def camera_rays(cam, voxel: float, rays_per_cell: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """A camera's sightlines at the stride that puts about `rays_per_cell` rays across a cell of
    `voxel` at `depth`: the camera resized so its focal length is depth x rays_per_cell / voxel
    (at most its own). -> origins (R, 3), dirs (R, 3) float64."""
    f = max(cam.fx, cam.fy)
    k = min(1.0, depth * rays_per_cell / (voxel * f)) if np.isfinite(depth) and depth > 0 else 1.0
    w, h = max(1, int(round(cam.width * k))), max(1, int(round(cam.height * k)))
    c = cam.resized(w, h) if (w, h) != (cam.width, cam.height) else cam
    o, dd = c.rays()
    dd = dd.reshape(-1, 3).astype(np.float64)
    return np.broadcast_to(o.astype(np.float64), dd.shape), dd


def build_evidence(sigma: np.ndarray, lo: np.ndarray, voxel: float, cameras: Sequence, *, past: float,
                   config: ShelterConfig = ShelterConfig(), progress=None, reference: bool = False) -> Evidence:
    """Steps 2-5 of the module docstring on a baked density (nx, ny, nz) per unit length, cells of
    `voxel` from lo, for cameras in the grid's frame; past: the seen-past distance (grid units).
    reference: the numpy definitions instead of the kernels (tests)."""
    check_positive("evidence past", past, allow_zero=True)
    t0 = time.perf_counter()
    sigma = np.ascontiguousarray(sigma, np.float32)
    lo = np.asarray(lo, np.float64)
    shape = sigma.shape
    n_reached = np.zeros(sigma.size, np.uint16)
    n_passed = np.zeros(sigma.size, np.uint16)
    fr = np.zeros(sigma.size, np.uint8)
    fp = np.zeros(sigma.size, np.uint8)
    reach_tau = -math.log(config.reach_t)  # reach_t > 0 (ShelterConfig)
    step = 0.5 * voxel
    n_rays = 0
    kept = []
    grid = Grid(sigma, lo, float(voxel))
    cross = float(config.cross_cos)
    t_n = time.perf_counter()
    normal = cell_normals(sigma, config.normal_blur, voxel) if cross > 0 else np.zeros((3, 1, 1, 1), np.float32)
    normals_s = time.perf_counter() - t_n

    def march(o, d):
        tn, tf = grid_span(lo, voxel, shape, o, d)
        if reference:
            r, p, st = sightlines_reference(sigma, lo, voxel, o, d, tn, tf, step, reach_tau, past, normal, cross)
            return r.reshape(-1), p.reshape(-1), st
        st = np.empty(len(o))
        sightlines_kernel(grid, normal, Rays(np.ascontiguousarray(o), np.ascontiguousarray(d), tn, tf), March(step, float(reach_tau), float(past), cross),
                          fr.reshape(shape), fp.reshape(shape), st)
        return fr, fp, st

    for cam in cameras:
        probe = cam.resized(*_probe_size(cam))
        po, pd = probe.rays()
        pd = pd.reshape(-1, 3).astype(np.float64)
        _, _, st = march(np.broadcast_to(po.astype(np.float64), pd.shape), pd)
        if not reference:
            fr[:] = 0
            fp[:] = 0
        fin = st[np.isfinite(st)]
        o, d = camera_rays(cam, voxel, config.rays_per_cell, float(np.median(fin)) if len(fin) else np.inf)
        r, p, st = march(o, d)
        kept.append((o, d, st))
        n_rays += len(o)
        if reference:
            n_reached += r
            n_passed += p
        else:
            add_flags_kernel(fr, fp, n_reached, n_passed)
        if progress is not None:
            progress.update(1)
    del normal
    ev = Evidence(sigma, lo, float(voxel), n_reached.reshape(shape), n_passed.reshape(shape), float(past), config)
    # pass 2: behind whose surface each camera's unreached cells lie (attested by pass 1 or not)
    attested = ev.skin_mask()
    n_att = np.zeros(sigma.size, np.uint16)
    n_un = np.zeros(sigma.size, np.uint16)
    fa = np.zeros(sigma.size, np.uint8)
    fu = np.zeros(sigma.size, np.uint8)
    for o, d, st in kept:
        tn, tf = grid_span(lo, voxel, shape, o, d)
        if reference:
            a, u = hidden_reference(lo, voxel, attested, o, d, tn, tf, step, st)
            n_att += a.reshape(-1)
            n_un += u.reshape(-1)
        else:
            hidden_kernel(attested, lo, float(voxel), Rays(np.ascontiguousarray(o), np.ascontiguousarray(d), tn, tf), step, st,
                          fa.reshape(shape), fu.reshape(shape))
            add_flags_kernel(fa, fu, n_att, n_un)
    ev.hidden_attested = n_att.reshape(shape)
    ev.hidden_unattested = n_un.reshape(shape)
    if progress is not None:
        progress.update(1)
    ev.stats = evidence_stats(ev)
    ev.stats.update({"cameras": len(cameras), "rays": int(n_rays), "evidence_s": time.perf_counter() - t0, "normals_s": normals_s})
    return ev


def _probe_size(cam) -> tuple[int, int]:
    k = min(1.0, PROBE_PIXELS / max(cam.width, cam.height))
    return max(1, int(round(cam.width * k))), max(1, int(round(cam.height * k)))


DENSE_TAU_PER_CELL = 0.05
"""What `evidence_stats` counts as a dense cell: optical depth across one baked cell above this
(per cell, not per metre: the counts are the grid's, whatever its cell)."""


def evidence_stats(ev: Evidence) -> dict:
    """Cells reached; dense cells (`DENSE_TAU_PER_CELL`) counted as roof (of which enclosed:
    unreached, behind attested skin), dropped as unreached, dropped as seen past."""
    dense = ev.sigma * ev.voxel > DENSE_TAU_PER_CELL
    roof = ev.roof_mask()
    reached = ev.reached > 0
    return {"cells": [int(x) for x in ev.sigma.shape], "voxel": ev.voxel, "past": ev.past,
            "cells_reached": int(reached.sum()), "dense_cells": int(dense.sum()), "dense_roof": int((dense & roof).sum()),
            "dense_enclosed": int((dense & roof & ~reached).sum()), "dense_unreached": int((dense & ~reached & ~roof).sum()),
            "dense_seen_past": int((dense & reached & ~roof).sum())}


def bake_density(bundle, cells: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The field's density on `cells` cubic cells along its box's longest side (cell centres,
    `extract.density_grid`; the occupancy grid's empty cells read 0). -> (sigma (nx, ny, nz)
    float32 per unit length, lo (3,) the grid's corner, voxel)."""
    from .extract import density_grid

    occ = getattr(bundle, "occupancy", None)
    g = density_grid(bundle.field.density, bundle.aabb.cpu().numpy(), max_resolution=int(cells),  # under no_grad itself
                     occupied=None if occ is None else occ.occupied)
    v = np.nan_to_num(np.asarray(g.values, np.float32), nan=0.0, posinf=np.float32(np.finfo(np.float32).max), neginf=0.0)
    return np.maximum(v, 0.0), np.asarray(g.origin, np.float64) - 0.5 * g.voxel_m, float(g.voxel_m)
