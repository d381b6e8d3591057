"""Bench entries of the spine: Embree's ray rate, the demo frame's stages, analytic fog."""
from __future__ import annotations

import numpy as np

from ..physics.media import optical_depth_exponential
from ..rays import RayCaster, spawn_ray
from .floor import embree_floor_s, recorded_rays
from .registry import BenchContext, BenchResult, all_weathers, entry, median_time


def _incoherent_rays(scene, n: int, rng: np.random.Generator):
    """Rays from random points on the scene in random directions (like bounce rays)."""
    tri = scene.vertices[scene.faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = tri[f, 0] + u[:, None] * (tri[f, 1] - tri[f, 0]) + v[:, None] * (tri[f, 2] - tri[f, 0])
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n_f = scene.caster.face_normals[f]
    return spawn_ray(p.astype(np.float32), n_f, d), d


@entry("rays")
def bench_rays(ctx: BenchContext) -> list[BenchResult]:
    scene = ctx.street
    o, d = ctx.demo_rays()
    rng = np.random.default_rng(0)
    oi, di = _incoherent_rays(scene, len(d), rng)
    # Reference: the numpy backend on a subset; error = fraction of rays whose hit face differs.
    sub = rng.choice(len(d), size=300 if ctx.quick else 2000, replace=False)
    ref = RayCaster(scene.vertices, scene.faces, backend="numpy")
    ref_c = ref.intersect(np.broadcast_to(o, d.shape)[sub], d[sub])
    ref_i = ref.intersect(oi[sub], di[sub])
    out = []
    for backend in ("open3d", "embreex"):
        rc = RayCaster(scene.vertices, scene.faces, backend=backend)
        for kind, (oo, dd, rr) in {"coherent": (o, d, ref_c), "incoherent": (oi, di, ref_i)}.items():
            t, hits = median_time(lambda: rc.intersect(oo, dd), ctx.repeats)
            oo_sub = oo[sub] if oo.ndim == 2 else oo
            mism = float(np.mean(rc.intersect(oo_sub, dd[sub]).face != rr.face))
            out.append(BenchResult(f"rays/{backend}/{kind}", t, mism, "fraction of hit faces differing", "numpy Moller-Trumbore",
                                   {"rays": len(dd), "mrays_per_s": len(dd) / t / 1e6}))
        t_occ, _ = median_time(lambda: rc.occluded(oi, di, tmax=5.0), ctx.repeats)
        out.append(BenchResult(f"rays/{backend}/occlusion", t_occ, None, "", "", {"rays": len(di), "mrays_per_s": len(di) / t_occ / 1e6}))
    return out


@entry("frame")
def bench_demo_frame(ctx: BenchContext) -> list[BenchResult]:
    """The demo frame (street, fog, 640x360) by stage, against the Embree floor of its rays:
    every batch the frames cast (recorded: primary and shadow rays, of the same four cameras),
    re-cast by the bare backend, interleaved with the frames so both see the same load."""
    import time

    from ..render.compositor import render_frame
    from ..render.tracer import Tracer
    from ..weather import Fog

    scene = ctx.street
    cams = ctx.demo_cameras(8)
    tracer = Tracer(scene, [Fog(visibility_m=80).prepare(scene, cams)])
    frame_cams = cams[::2]
    calls = [recorded_rays(tracer, c) for c in frame_cams]
    frames = []

    def run():
        frames.clear()
        t0 = time.perf_counter()
        for c in frame_cams:
            frames.append(render_frame(tracer, c))
        return time.perf_counter() - t0

    run()  # warm
    embree_floor_s(tracer.caster, [b for c in calls for b in c])
    t_frames, t_floor = [], []
    for _ in range(max(2, ctx.repeats // 2)):
        t_frames.append(run())
        t_floor.append(sum(embree_floor_s(tracer.caster, c) for c in calls))
    per_frame = float(np.median(t_frames)) / len(frame_cams)
    floor = float(np.median(t_floor)) / len(frame_cams)
    stages = {k: float(np.median([f.timings[k] for f in frames])) for k in frames[0].timings}
    per_kind = {k: int(sum(len(d) for c in calls for kind, _, d, _ in c if kind == k)) // len(calls)
                for k in ("intersect", "occluded")}
    return [BenchResult(f"frame/demo_fog_{ctx.width}x{ctx.height}", per_frame, None, "", "Embree floor (primary + shadow rays)", {
        "fps": 1.0 / per_frame,
        "stages_ms": {k: v * 1e3 for k, v in stages.items()},
        "embree_floor_ms": floor * 1e3,
        "frame_over_floor": per_frame / floor,
        "rays": {"primary": per_kind["intersect"], "shadow": per_kind["occluded"], "cameras": len(frame_cams)},
    })]


@entry("fog")
def bench_fog(ctx: BenchContext) -> list[BenchResult]:
    """Closed-form fog optical depth against midpoint quadrature of the same medium."""
    rng = np.random.default_rng(1)
    n = 2000 if ctx.quick else 20000
    oz = rng.uniform(0, 30, n)
    dz = np.concatenate([rng.uniform(-1, 1, n - 3), [0.0, 1e-9, -1e-9]])
    s = rng.uniform(0.1, 300, n)
    sigma0, h, z0 = 0.05, 8.0, 0.0
    t_an, tau = median_time(lambda: optical_depth_exponential(sigma0, h, z0, oz, dz, s), ctx.repeats)
    out = []
    for steps in (8, 64, 1024):
        def quad():
            u = (np.arange(steps) + 0.5) / steps
            z = oz[:, None] + (s[:, None] * u[None]) * dz[:, None]
            return sigma0 * np.exp(-(z - z0) / h).sum(1) * s / steps

        t_q, tau_q = median_time(quad, ctx.repeats)
        err = float(np.max(np.abs(np.exp(-tau) - np.exp(-tau_q))))
        out.append(BenchResult(f"fog/quadrature_{steps}", t_q, err, "max |T_analytic - T_quad|", "closed form (exponential height fog)", {"rays": n}))
    ref = out[-1].error
    out.append(BenchResult("fog/analytic", t_an, ref, "max |T_analytic - T_quad1024|", "midpoint quadrature, 1024 steps", {"rays": n}))
    return out


@entry("rays")
def bench_hits_kernel(ctx: BenchContext) -> list[BenchResult]:
    """The numba kernel that finishes Embree's raw hits, against its numpy reference."""
    from ..rays.kernels import finish_hits, finish_hits_numpy

    scene = ctx.street
    o, d = ctx.demo_rays()
    t, prim, _ = scene.caster._impl.intersect(np.ascontiguousarray(np.broadcast_to(o, d.shape)), d)
    fn = scene.caster.face_normals
    inf1 = np.array([np.inf], np.float32)
    t_nb, a = median_time(lambda: finish_hits(t, prim, inf1, o[None], d, fn), ctx.repeats)
    ob = np.broadcast_to(o, d.shape)
    t_np, b = median_time(lambda: finish_hits_numpy(t, prim, np.full(len(t), np.inf, np.float32), ob, d, fn), ctx.repeats)
    err = max(float(np.max(np.abs(x - y)[np.isfinite(x)], initial=0.0)) for x, y in zip(a, b))
    return [
        BenchResult("rays/hits_kernel/numba", t_nb, err, "max abs difference", "numpy reference", {"speedup": t_np / t_nb}),
        BenchResult("rays/hits_kernel/numpy", t_np, 0.0, "", "(the reference)", {}),
    ]


@entry("frame")
def bench_weather_frames(ctx: BenchContext) -> list[BenchResult]:
    """Issue 16's other frame targets along the demo drive: fog at twice the bench size
    (1280x720 in a full run) and all four weathers in one frame (flood + snow + fog + rain), with
    the weathers' prepare time beside the per-frame time."""
    from ..render.compositor import render_frame
    from ..render.prepare import prepare
    from ..weather import Fog

    scene = ctx.street
    cams = ctx.demo_cameras(8)[::2]
    if ctx.quick:
        cams = cams[:2]
    out = []
    for name, weather, size in (
            ("fog", [Fog(visibility_m=80)], (2 * ctx.width, 2 * ctx.height)),
            ("flood_snow_fog_rain", all_weathers(), (ctx.width, ctx.height))):
        views = [c.resized(*size) for c in cams]
        tracer, prep = prepare(scene, weather, views)
        frames = []

        def run():
            frames.clear()
            for i, c in enumerate(views):
                frames.append(render_frame(tracer, c, t=c.time_s, frame_index=i))

        t, _ = median_time(run, max(2, ctx.repeats // 2))
        per_frame = t / len(views)
        stages = {k: float(np.median([f.timings.get(k, 0.0) for f in frames])) * 1e3 for k in frames[0].timings}
        out.append(BenchResult(f"frame/{name}_{size[0]}x{size[1]}", per_frame, None, "", "", {
            "fps": 1.0 / per_frame, "prepare_s": {k: round(v, 2) for k, v in prep.items()},
            "stages_ms": {k: round(v, 1) for k, v in stages.items()}}))
    return out
