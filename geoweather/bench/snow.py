"""Bench entries of the snow cover: preparing the street, frames with snow, visibility from k
jittered rays against many, and the marching-cubes cover (and sphere tracing) against dense
volume marching of the same metaball density."""
from __future__ import annotations

import time
import warnings

import numpy as np

from .registry import BenchContext, BenchResult, entry, median_time

VIS_REFERENCE_RAYS = 512
MARCH_STEP_M = 0.004  # the dense reference's step: 1/37 of the 15 cm default depth


def _prepare(ctx: BenchContext, cams, **kw):
    from ..weather import Snow

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Snow(**kw).prepare(ctx.street, cams, seed=0)


@entry("snow")
def bench_snow_prepare_and_frames(ctx: BenchContext) -> list[BenchResult]:
    """Prepare the demo street's cover (60-frame drive) and render frames with it at 640x360."""
    from ..render.compositor import render_frame
    from ..render.tracer import Tracer

    scene = ctx.street
    cams = scene.default_cameras(12 if ctx.quick else 60, width=ctx.width, height=ctx.height)
    _prepare(ctx, cams[:2])  # compile the numba kernels outside the timing
    reps = 1 if ctx.quick else max(1, ctx.repeats // 2)
    t_prep, layer = median_time(lambda: _prepare(ctx, cams), reps, warmup=0)
    d = layer.describe()
    t0 = time.perf_counter()
    tracer = Tracer(scene, [layer])
    render_frame(tracer, cams[0])  # Embree builds its BVH on the first query
    t_tracer = time.perf_counter() - t0
    plain = Tracer(scene, [])
    render_frame(plain, cams[0])
    sel = cams[:: max(1, len(cams) // (3 if ctx.quick else 8))]

    def frames(tr):
        return [render_frame(tr, c) for c in sel]

    t_snow, fr = median_time(lambda: frames(tracer), max(1, ctx.repeats // 2))
    t_plain, _ = median_time(lambda: frames(plain), max(1, ctx.repeats // 2))
    per, per_plain = t_snow / len(sel), t_plain / len(sel)
    stages = {k: float(np.median([f.timings[k] for f in fr])) * 1e3 for k in fr[0].timings}
    return [
        BenchResult("snow/prepare_street", t_prep, None, "", "target <= 20 s on 2 cores", {
            "cameras": len(cams), "tracer_and_bvh_s": t_tracer, "stages_s": d["timings"],
            "balls_per_nest": str(d["balls_per_nest"]), "visibility_rays": d["visibility_rays"],
            "triangles": d["triangles"], "cells_per_block": str(d["cells_per_block"]), "far_m": d["far_m"]}),
        BenchResult(f"snow/frame_{ctx.width}x{ctx.height}", per, None, "", "target >= 5 fps", {
            "fps": 1.0 / per, "fps_without_snow": 1.0 / per_plain, "snow_pixels": float(np.mean([(f.labels == 10).mean() for f in fr])),
            "stages_ms": stages}),
    ]


def _street_points(ctx: BenchContext, n: int, rng: np.random.Generator):
    """Area-weighted points on the street's upward faces inside the demo path's view, with the
    shelter, the bridge and the balcony (partial shelter) over-represented."""
    from ..geometry.frusta import spheres_in_frusta
    from ..geometry.sampling import sample_faces
    from ..physics.metaballs import slope_weight

    scene = ctx.street
    fn = scene.caster.face_normals
    faces = np.flatnonzero(slope_weight(fn, scene.up, 50.0) > 0.5)
    smp = sample_faces(scene.vertices, scene.faces, fn, 40.0, rng=rng, face_ids=faces)
    keep = spheres_in_frusta(smp.points, 0.0, ctx.demo_cameras(8), far_m=50.0)
    smp = smp.take(np.flatnonzero(keep))
    return smp.take(rng.choice(len(smp), size=min(n, len(smp)), replace=False))


@entry("snow")
def bench_snow_visibility(ctx: BenchContext) -> list[BenchResult]:
    """V_g from k jittered occlusion rays against VIS_REFERENCE_RAYS rays per point."""
    from ..weather.snow.snow_cover import fall_visibility

    rng = np.random.default_rng(2)
    smp = _street_points(ctx, 3000 if ctx.quick else 20000, rng)
    caster = ctx.street.caster
    sky = np.array([0, 0, 1.0])
    cone = np.radians(5.0)
    t0 = time.perf_counter()
    ref = fall_visibility(caster, smp.points, smp.normals, sky, k=VIS_REFERENCE_RAYS, cone_rad=cone, rng=np.random.default_rng(9))
    t_ref = time.perf_counter() - t0
    partial = (ref > 0.02) & (ref < 0.98)
    out = []
    for k in (1, 2, 4, 8, 16, 32, 64):
        t, v = median_time(lambda: fall_visibility(caster, smp.points, smp.normals, sky, k=k, cone_rad=cone,
                                                   rng=np.random.default_rng(3)), ctx.repeats)
        err = np.abs(v - ref)
        out.append(BenchResult(f"snow/visibility_k{k}", t, float(err.mean()), "mean |V_k - V_ref|",
                               f"{VIS_REFERENCE_RAYS} rays per point", {
                                   "points": len(ref), "us_per_point": t / len(ref) * 1e6, "max_err": float(err.max()),
                                   "mean_err_partial": float(err[partial].mean()) if partial.any() else 0.0,
                                   "partial_points": int(partial.sum()), "reference_s": t_ref}))
    return out


@entry("snow")
def bench_snow_cover_vs_reference(ctx: BenchContext) -> list[BenchResult]:
    """The marching-cubes cover (the renderer's choice) and sphere tracing against dense volume
    marching of the same density, on one demo view's pixels."""
    from ..render.tracer import Tracer

    scene = ctx.street
    cams = scene.default_cameras(60, width=ctx.width, height=ctx.height)
    layer = _prepare(ctx, cams)
    cover = layer.cover
    tracer = Tracer(scene, [layer])
    cam = cams[20]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    rng = np.random.default_rng(4)
    sub = np.sort(rng.choice(len(d), size=min(len(d), 4000 if ctx.quick else 40000), replace=False))
    ds = np.ascontiguousarray(d[sub])
    scale = len(d) / len(sub)  # timings below are per full 640x360 frame
    t_scene, hs = median_time(lambda: scene.caster.intersect(o, ds), ctx.repeats)
    tmax = np.where(hs.hit, hs.t, 200.0).astype(np.float64)
    grid = cover.grid
    t_ref, ref = median_time(lambda: grid.march(o, ds, tmax, cover.tau, step=MARCH_STEP_M), 1)
    ref_snow = np.isfinite(ref)
    t_mesh, hm = median_time(lambda: tracer.intersect(o, ds), ctx.repeats)
    mesh_snow = tracer.labels_of(hm) == 10
    t_sph, sph = median_time(lambda: grid.march(o, ds, tmax, cover.tau, step=MARCH_STEP_M, sphere=True), 1)
    sph_snow = np.isfinite(sph)

    # Depth errors are measured along the surface normal (|dt| |d . n|): along the ray, a 1 cm
    # height error of the cover seen at a grazing 6 degrees is 10 cm.
    pref = o + np.where(ref_snow, ref, 0.0)[:, None] * ds
    _, g, _, _ = grid.evaluate(pref)
    cos = np.abs(np.einsum("ij,ij->i", ds, g)) / np.maximum(np.linalg.norm(g, axis=1), 1e-12)

    def row(name, t, snow, dist, extra):
        both = snow & ref_snow
        dt = np.abs(dist[both] - ref[both]) * cos[both]
        return BenchResult(name, t * scale, float(np.mean(snow != ref_snow)), "fraction of pixels whose snow / no snow differs",
                           f"dense volume marching, {MARCH_STEP_M * 1e3:g} mm steps", {
                               "median_normal_err_mm": float(np.median(dt) * 1e3) if len(dt) else 0.0,
                               "p95_normal_err_mm": float(np.percentile(dt, 95) * 1e3) if len(dt) else 0.0,
                               "snow_pixels_ref": float(ref_snow.mean()), **extra})

    return [
        row("snow/cover_marching_cubes", t_mesh, mesh_snow, hm.t.astype(np.float64), {
            "note": "Embree over scene + cover (per frame); the mesh is built once",
            "prepare_mc_s": cover.stats["timings"]["marching_cubes_s"], "triangles": cover.stats["triangles"]}),
        row("snow/cover_sphere_tracing", t_sph + t_scene, sph_snow, sph, {
            "note": "scene hit (Embree) + sphere trace to it, per frame; no shadows or reflections of snow"}),
        BenchResult("snow/cover_dense_reference", (t_ref + t_scene) * scale, 0.0, "", "itself", {}),
    ]


EVIDENCE_REFERENCE_CELLS = 512
"""The roof test's converged reference: the bake at the cpu preset's finest hash level (box /
512), every training pixel a sightline (stride 1)."""
EVIDENCE_FULL_RAYS = 1e9
"""`rays_per_cell` that never strides (each camera keeps its own pixels)."""


@entry("snow-evidence")
def bench_snow_evidence(ctx: BenchContext) -> list[BenchResult]:
    """The roof test's knobs (`Snow.evidence_cells`, `evidence_rays_per_cell`) on a reconstruct
    run (GEOWEATHER_FIELD_RUN, the fox included): bake + sightlines + fall rays straight up from
    points on the mesh's up-facing faces (slope weight > 0.5, area-weighted; 4,000, 800 quick),
    time against the share whose open / blocked answer differs from the reference's
    (`EVIDENCE_REFERENCE_CELLS`, stride 1; quick: 128 cells against 256, without the stride rows);
    every arm starts its fall rays at the same `Snow.evidence_start_voxels` of the field. The grid is
    `ShelterConfig`'s rule (cross_cos 0.7 since session 17), the roof grid alone: without
    `EvidenceFall`'s mesh check within `Snow.evidence_near_m`."""
    import os
    from pathlib import Path

    from ..field.shelter import ShelterConfig
    from ..geometry.sampling import sample_faces
    from ..physics.metaballs import slope_weight
    from ..scene.field_scene import Shelter
    from ..weather.snow.snow import Snow

    from .field import RUN_ENV

    env = os.environ.get(RUN_ENV)
    if not env:
        return [BenchResult("snow-evidence/skipped", 0.0, None, "", "", {"why": f"set {RUN_ENV} to a reconstruct run"})]
    from ..scene.field_scene import load_field_scene

    scene = load_field_scene(Path(env))
    app = scene.appearance
    cfg = Snow()
    rng = np.random.default_rng(5)
    fn = scene.caster.face_normals
    faces = np.flatnonzero(slope_weight(fn, scene.up, cfg.max_slope_deg) > 0.5)
    n = 800 if ctx.quick else 4000
    tri = scene.vertices[scene.faces[faces]].astype(np.float64)
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    smp = sample_faces(scene.vertices, scene.faces, fn, 4.0 * n / max(area, 1e-12), rng=rng, face_ids=faces, min_per_face=0)
    smp = smp.take(rng.choice(len(smp), size=min(n, len(smp)), replace=False))
    up = np.broadcast_to(np.asarray(scene.up, np.float64), smp.points.shape)

    start_m = cfg.evidence_start_voxels * app.field_voxel_m  # one start for every arm: the field's, not the bake's

    def answer(cells, rpc):
        t0 = time.perf_counter()
        sh = Shelter.build(app, ShelterConfig(cells=cells, rays_per_cell=rpc), cfg.evidence_past_m, progress=False)
        T = sh.transmittance(smp.points, up, start_m=start_m, t_min=cfg.field_transmittance_min)
        return time.perf_counter() - t0, T >= cfg.field_transmittance_min, sh.stats

    ref_cells = 256 if ctx.quick else EVIDENCE_REFERENCE_CELLS
    t_ref, ref, ref_stats = answer(ref_cells, 1.0 if ctx.quick else EVIDENCE_FULL_RAYS)
    arms = [(128, 1.0)] if ctx.quick else [(128, 1.0), (192, 1.0), (256, 1.0), (384, 1.0), (256, 0.5), (256, 2.0)]
    out = []
    for cells, rpc in arms:
        t, op, st = answer(cells, rpc)
        out.append(BenchResult(f"snow-evidence/cells{cells}_rays{rpc:g}", t, float(np.mean(op != ref)),
                               "share of up-facing points whose fall answer differs",
                               f"{ref_cells} cells, {'stride 1' if not ctx.quick else 'rays 1'}", {
                                   "points": len(ref), "open": float(op.mean()), "open_ref": float(ref.mean()),
                                   "bake_s": st["bake_s"], "evidence_s": st["evidence_s"], "rays": st["rays"],
                                   "dense_roof": st["dense_roof"], "dense_cells": st["dense_cells"]}))
    out.append(BenchResult("snow-evidence/reference", t_ref, 0.0, "", "itself", {
        "cells": ref_cells, "rays": ref_stats["rays"], "open": float(ref.mean()), "bake_s": ref_stats["bake_s"],
        "evidence_s": ref_stats["evidence_s"]}))
    return out
