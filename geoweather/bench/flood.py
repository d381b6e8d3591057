"""Bench entries of the flood: sigma points against Monte Carlo over the same lobe, adaptive
anti-aliasing against an 8x8 supersampled frame, the flooded demo frame against its Embree floor,
and the ground-plane fit against the street's known ground."""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..conventions import LABELS
from ..physics import optics
from ..rays import spawn_ray
from .floor import RecordingTracer, embree_floor_s, recorded_rays
from .registry import BenchContext, BenchResult, entry, load_avg_1min, median_time

LOBE_SHARPNESS = 1000.0  # the default Flood's lambda


def _flood(**kw):
    from ..weather import Flood

    return Flood(**kw)


def _water_points(scene, cam, surface, t: float):
    """Surface points, normals and mirror directions of a camera's water pixels."""
    from ..weather.flood.water import water_candidates

    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = scene.caster.intersect(o, d)
    cand = np.flatnonzero(water_candidates(surface, np.broadcast_to(o, d.shape), d, hits.t))
    ob = np.broadcast_to(o, (len(cand), 3))
    s, in_air, nrm = surface.crossings(ob, d[cand], t)
    ok = in_air & (s < hits.t[cand])
    idx = cand[ok]
    p = (o + d[idx] * s[ok, None]).astype(np.float32)
    n = nrm[ok]
    mirror = optics.fold_above(optics.reflect(d[idx], n), surface.level_plane.normal)
    cos_i = np.maximum(-np.einsum("ij,ij->i", d[idx], n), 0.0)
    return p, n, mirror, optics.fresnel_dielectric(cos_i, surface.optics.ior), idx


@entry("flood")
def bench_sigma_points(ctx: BenchContext) -> list[BenchResult]:
    """The reflected radiance of water pixels: 1 mirror ray, ClimateNeRF's 5 sigma points and the
    stratified lobe rule at 5-33 points (each at every pixel, 1 x 1, and interleaved over 2 x 2
    and, where 16 divides points - 1, 4 x 4 pixel blocks: 1 + (points - 1) / B^2 rays a pixel,
    plus the traced groups of missing sources; `rays_per_pixel` counts the pixel's own; the
    sources in a sliding window around each pixel, the default, or in fixed blocks),
    and Monte Carlo with a few ray counts, against Monte Carlo
    with thousands of rays over the same SG lobe, on a random subset of the demo frame's water
    pixels. The knob is `Flood.lobe_points` (and `lobe_rule`); the row marked default is the
    Flood's default."""
    from ..render.tracer import Tracer
    from ..weather.flood.water import Interleave, reflected_radiance

    scene = ctx.street
    cam = ctx.demo_cameras(8)[2]
    if ctx.quick:
        cam = cam.resized(cam.width // 2, cam.height // 2)
    layer = _flood(lobe_sharpness=LOBE_SHARPNESS).prepare(scene, [cam])
    tracer = Tracer(scene, [layer])
    surface = layer.surface
    p, n, mirror, R, idx = _water_points(scene, cam, surface, 0.5)
    rng = np.random.default_rng(0)
    m = 300 if ctx.quick else 2000
    sub = np.sort(rng.choice(len(p), size=min(m, len(p)), replace=False))
    Rs = R[sub].astype(np.float32)
    up = surface.level_plane.normal
    origin = spawn_ray(p[sub], n[sub], mirror[sub])
    n_ref = 128 if ctx.quick else 4096

    def monte_carlo(k: int, seed: int) -> np.ndarray:
        g = np.random.default_rng(seed)
        out = np.zeros((len(sub), 3), np.float64)
        chunk = max(1, 2_000_000 // max(len(sub), 1))  # rays per pass, to bound memory
        for a in range(0, k, chunk):
            kk = min(chunk, k - a)
            dirs = optics.sample_sg(mirror[sub], LOBE_SHARPNESS, kk, g, up).reshape(-1, 3)
            rgb, _ = tracer.radiance(np.repeat(origin, kk, axis=0), dirs)
            out += rgb.reshape(len(sub), kk, 3).sum(1)
        return (out / k).astype(np.float32)

    t0 = time.perf_counter()
    ref = monte_carlo(n_ref, 12345)
    t_ref = time.perf_counter() - t0

    def row(name, t, val, rays, pixels):
        e = np.abs(val - ref).mean(axis=1)
        # Relative RMSE of the reflected radiance (the issue-16 target: <= 5 %), and the share of
        # water pixels more than 5 % off.
        lum_ref = ref.mean(axis=1)
        rel_px = np.sqrt(((val - ref) ** 2).mean(axis=1)) / np.maximum(lum_ref, 1e-6)
        rel = float(np.sqrt(((val - ref) ** 2).mean()) / max(float(np.sqrt((ref ** 2).mean())), 1e-12))
        return BenchResult(f"flood/reflection/{name}", t, float(e.mean()), "mean |L - L_ref| (linear RGB)",
                           f"Monte Carlo, {n_ref} rays/pixel", {"pixels": pixels, "rays_per_pixel": rays,
                           "rel_rmse": rel, "pixels_over_5pct": float((rel_px > 0.05).mean()),
                           "pixel_error_after_fresnel": float((Rs * e).mean()), "us_per_pixel": t / pixels * 1e6})

    out = []

    def with_rule(**kw):
        return dataclasses.replace(surface, optics=dataclasses.replace(surface.optics, **kw))

    ils = {(b, win): Interleave.image(cam.height, cam.width, b, window=win).take(idx) for b in (2, 4) for win in (True, False)}
    default = _flood()
    # (name, surface, interleave block: None for every point at every pixel)
    rules = [("mirror_1ray", with_rule(lobe_sharpness=float("inf")), None),
             ("climatenerf_5pts", with_rule(lobe_rule="climatenerf", lobe_points=5), None),
             ("climatenerf_5pts_interleaved_2x2", with_rule(lobe_rule="climatenerf", lobe_points=5), 2)]
    for k in (5, 9, 13, 17, 25, 33):
        if ctx.quick and k not in (5, default.lobe_points):
            continue
        srf = with_rule(lobe_rule="stratified", lobe_points=k)
        blocks = [b for b in ((None, 2) if k < 33 else ()) + (4,) if b is None or (k - 1) % (b * b) == 0]
        rules += [(f"stratified_{k}pts" + ("" if b is None else f"_interleaved_{b}x{b}"), srf, b) for b in blocks]
        rules += [(f"stratified_{k}pts_interleaved_{b}x{b}_fixed_blocks", srf, -b) for b in blocks if b]
    for name, srf, block in rules:
        rule = srf.optics.rule
        il = None if block is None else ils[(abs(block), block > 0)]  # < 0: fixed blocks, not windows
        rays = rule.n_points if il is None else 1 + rule.grouped(il.groups).per_parity
        t, val = median_time(lambda: reflected_radiance(tracer, srf, p, n, mirror, interleave=il),
                             max(1, ctx.repeats // 2))
        out.append(row(name, t, val[sub], rays, len(p)))
        out[-1].extra["lobe_points"] = rule.n_points
        window = block is not None and block > 0
        out[-1].extra["block"] = 1 if block is None else abs(block)
        out[-1].extra["window"] = window
        out[-1].extra["default"] = ((block or 1) == (default.lobe_block if default.sigma_interleave else 1)
                                    and (block is None or window == default.lobe_window)
                                    and srf.optics.lobe_rule == default.lobe_rule and rule.n_points == default.lobe_points)
    for k in (5, 16) if ctx.quick else (5, 16, 64):
        t, val = median_time(lambda: monte_carlo(k, 7), max(1, ctx.repeats // 2))
        # timed on the subset: scaled to all water pixels, as the quadrature rows are timed
        out.append(row(f"monte_carlo_{k}rays", t * len(p) / len(sub), val, k, len(p)))
        out[-1].extra["timed_pixels"] = len(sub)
    out.append(BenchResult(f"flood/reflection/reference_mc_{n_ref}rays", t_ref * len(p) / len(sub), None, "", "",
                           {"pixels": len(p), "timed_pixels": len(sub), "rays_per_pixel": n_ref, "mean_fresnel_R": float(Rs.mean())}))
    return out


@entry("flood")
def bench_antialiasing(ctx: BenchContext) -> list[BenchResult]:
    """Adaptive anti-aliasing (budgets) and uniform supersampling against an 8x8 frame."""
    from ..render.compositor import render_frame
    from ..render.tracer import Tracer

    scene = ctx.street
    w, h = (32, 18) if ctx.quick else (240, 135)
    cam = ctx.demo_cameras(8)[2].resized(w, h)
    flood = dict(level_m=0.4, wave_amplitude_m=0.02, wave_frequency_per_m=1.5)

    def tracer_for(**kw):
        f = _flood(**flood, **kw)
        return Tracer(scene, [f.prepare(scene, [cam])])

    t0 = time.perf_counter()
    ref = render_frame(tracer_for(aa_budget=0.0), cam, t=0.5, supersample=8)
    t_ref = time.perf_counter() - t0
    near = ref.masks["water"] > 0
    edge = near & (ref.masks["water"] < 1)

    def run(tracer, s):
        return render_frame(tracer, cam, t=0.5, supersample=s)

    out = []
    cases = [("none", dict(aa_budget=0.0), 1)]
    budgets = ((0.05, 4),) if ctx.quick else ((0.005, 4), (0.02, 4), (0.05, 4), (0.1, 4), (0.25, 4))
    cases += [(f"adaptive_budget{b:g}_k{k}", dict(aa_budget=b, aa_samples=k), 1) for b, k in budgets]
    cases += [(f"uniform_{s}x{s}", dict(aa_budget=0.0), s) for s in ((2,) if ctx.quick else (2, 4))]
    for name, kw, s in cases:
        tr = tracer_for(**kw)
        t, f = median_time(lambda: run(tr, s), max(1, ctx.repeats // 2))
        e = np.abs(f.rgb - ref.rgb)
        out.append(BenchResult(f"flood/aa/{name}", t, float(e[near].mean()), "mean |rgb - ref| on pixels touching water", "8x8 supersampled frame",
                               {"resolution": f"{w}x{h}", "edge_error": float(e[edge].mean()), "max_error": float(e[near].max()),
                                "water_coverage_error": float(np.abs(f.masks.get("water", 0 * ref.masks["water"]) - ref.masks["water"])[edge].mean())}))
    out.append(BenchResult("flood/aa/reference_8x8", t_ref, None, "", "", {"resolution": f"{w}x{h}"}))
    return out


def _embree_only(caster, calls, repeats: int) -> float | None:
    """Median time of the backend's own queries on the recorded batches, packed beforehand: what
    Embree itself takes, without geoweather's packing and hit bookkeeping (Open3D only). -> s."""
    impl = caster._impl
    if not hasattr(impl, "scene") or not hasattr(impl.scene, "cast_rays"):
        return None
    from ..rays.kernels import pack_rays

    packed = [(kind, impl._o3c.Tensor(pack_rays(o, d))) for kind, o, d, _ in calls]
    total = 0.0
    for kind, rays in packed:
        fn = impl.scene.cast_rays if kind == "intersect" else impl.scene.test_occlusions
        total += median_time(lambda: fn(rays), repeats)[0]
    return total


def interface_against_floor(tracer, cam, *, repeats: int, t: float = 0.0) -> dict:
    """The water interface of one frame against the Embree floor of the rays it casts.

    The frame is rendered once through a recording tracer; every ray batch the interface casts
    (from its first secondary intersect on: reflected, refracted, their shadow rays, the
    anti-aliasing's sub-pixel rays and theirs) is kept. Then, interleaved `repeats` times: the
    frame again (its `interface:flood` and `aa` stages) and the kept batches re-cast by the bare caster
    (geoweather's RayCaster: packing, Embree, hit bookkeeping), so both see the same load.
    -> medians in ms, their ratio, the ray count and Embree's own time on the same batches."""
    from ..render.compositor import render_frame

    rec = RecordingTracer(tracer)
    render_frame(rec, cam, t=t)
    first = next((i for i, c in enumerate(rec.calls) if i > 0 and c[0] == "intersect"), len(rec.calls))
    calls = rec.calls[first:]
    caster = tracer.caster

    def floor():
        t0 = time.perf_counter()
        for kind, o, d, m in calls:
            (caster.intersect if kind == "intersect" else caster.occluded)(o, d, tmax=m)
        return time.perf_counter() - t0

    render_frame(tracer, cam, t=t)
    floor()  # warm
    t_if, t_floor = [], []
    for _ in range(max(1, repeats)):
        tim = render_frame(tracer, cam, t=t).timings
        t_if.append(tim["interface:flood"] + tim.get("aa", 0.0))  # the water's AA is the compositor's stage
        t_floor.append(floor())
    interface, fl = float(np.median(t_if)), float(np.median(t_floor))
    only = _embree_only(caster, calls, max(1, repeats // 2))
    out = {"interface_ms": interface * 1e3, "embree_floor_ms": fl * 1e3, "over_floor": interface / fl if fl > 0 else None,
           "rays": int(sum(len(c[2]) for c in calls)), "batches": len(calls)}
    if only is not None:
        out["embree_only_ms"] = only * 1e3
    return out


@entry("flood")
def bench_flooded_frame(ctx: BenchContext) -> list[BenchResult]:
    """The demo street flooded at 640x360: frame rate and stages of the default Flood, of the
    exact path (5 sigma rays at every pixel, every secondary hit shaded) it is measured against,
    and with fog; the Embree floor of every ray each frame casts (primary, shadow, reflected,
    refracted, their shadows), and the same frame with no weather, all in one run. Rows
    flood/interface/*: the water interface's time against the Embree floor of its own rays,
    measured interleaved (`interface_against_floor`)."""
    from ..render.compositor import render_frame
    from ..render.tracer import Tracer
    from ..weather import Fog

    scene = ctx.street
    cams = ctx.demo_cameras(8)
    res = f"{ctx.width}x{ctx.height}"
    frame_cams = cams[2:3] if ctx.quick else cams[::2]
    repeats = 1 if ctx.quick else max(2, ctx.repeats // 2)
    variants = [("default", [_flood()])]
    if not ctx.quick:
        variants += [("exact_shading", [_flood(sigma_interleave=False, reuse_frame_shading=False)]),
                     ("default_fog", [_flood(), Fog(visibility_m=80)])]
    bare = Tracer(scene, [])
    t_bare, _ = median_time(lambda: [render_frame(bare, c) for c in frame_cams], repeats)
    t_bare /= len(frame_cams)
    out, ref_frame, interface_rows = [], None, []
    for name, weathers in variants:
        t0 = time.perf_counter()
        layers = [w.prepare(scene, cams) for w in weathers]
        t_prep = time.perf_counter() - t0
        tracer = Tracer(scene, layers)
        frames = []

        def run():
            frames.clear()
            for i, c in enumerate(frame_cams):
                frames.append(render_frame(tracer, c, t=i / 24.0))

        t, _ = median_time(run, repeats)
        per_frame = t / len(frames)
        stages = {k: float(np.median([f.timings.get(k, 0.0) for f in frames])) for k in frames[0].timings}
        f2 = render_frame(tracer, cams[2], t=0.0)
        if name == "exact_shading":
            ref_frame = f2
        extra = {
            "fps": 1.0 / per_frame,
            "no_weather_frame_ms": t_bare * 1e3,
            "stages_ms": {k: v * 1e3 for k, v in stages.items()},
            "prepare_s": t_prep,
        }
        if not ctx.quick:  # the whole frame's Embree floor: its recorded batches re-cast by the bare backend
            calls = recorded_rays(tracer, cams[2])
            floor_all = float(np.median([embree_floor_s(tracer.caster, calls) for _ in range(max(1, repeats))]))
            rays_all = int(sum(len(c[2]) for c in calls))
            extra.update({
                "embree_floor_ms": floor_all * 1e3,
                "frame_over_floor": float(sum(f2.timings.values())) / floor_all,
                "rays": {"all": rays_all, "water_pixels": int((f2.labels == LABELS["water"]).sum())},
            })
        out.append(BenchResult(f"flood/frame/{name}_{res}", per_frame, None, "", "", extra))
        out[-1].extra["_frame"] = f2
        iv = interface_against_floor(tracer, cams[2], repeats=max(3, ctx.repeats) if not ctx.quick else 1)
        interface_rows.append(BenchResult(
            f"flood/interface/{name}_{res}", iv["interface_ms"] / 1e3, None, "", "",
            {**{k: v for k, v in iv.items() if k != "interface_ms"}, "load_avg_1min": load_avg_1min()}))
    # The default's approximations (interleaved sigma points, reused shading, its AA) against
    # the exact path, on the same frame.
    for r in out:
        f2 = r.extra.pop("_frame")
        if ref_frame is not None and r.name.startswith(f"flood/frame/default_{res}"):
            water = ref_frame.labels == LABELS["water"]
            r.error = float(np.abs(f2.rgb - ref_frame.rgb)[water].mean())
            r.error_metric = "mean |rgb - exact| on water pixels"
            r.reference = "exact_shading (same frame)"
    return out + interface_rows


@entry("flood")
def bench_ripple_profile(ctx: BenchContext) -> list[BenchResult]:
    """The rain's ripple rings: the ring profile tabulated at `RippleField.profile_samples`
    points against the exact per-ring evaluation (profile_samples 0, the reference), on two
    point sets: `water`, the demo frame's flood water seen through its pixels' footprints, as
    the frame asks them (5 mm/h's 3 slots a cell), and `unfiltered`, dense points with no
    footprint and 4 slots (a puddle's case, the table's worst: `RippleField.profile_samples`'s
    bound). Error: the largest angle between the rippled water normals, degrees. The
    configurations are timed interleaved (each repeat runs every one in turn), so a load that
    comes and goes is spread over all of them; time_s is the median, extra's min_s the minimum.
    A smoke run keeps only `unfiltered` (the box's water at 64 x 36 shows no ring); a case whose
    points show no ring is that case's error row, the other's rows kept."""
    import time

    from .cli import error_row

    from ..physics.splashes import RIPPLE_MIN_RESPONSE, RippleField, ripple_filter, ripple_slopes
    from ..weather.flood.flood import _pixel_rad
    from ..weather.flood.water import pixel_footprint
    from ..weather.precipitation.shelter import plane_basis

    cases = [("unfiltered", np.random.default_rng(0).uniform(-1, 1, (20_000 if ctx.quick else 200_000, 2)), None, 4)]
    if not ctx.quick:
        scene = ctx.street
        cam = ctx.demo_cameras(8)[2]
        surface = _flood().prepare(scene, [cam]).surface
        p, nrm, *_ = _water_points(scene, cam, surface, 0.0)
        o, _ = cam.rays()
        dist = np.linalg.norm(p - o, axis=1)
        footprint = pixel_footprint(dist, (p - o) / dist[:, None], nrm, _pixel_rad(cam))
        basis = np.stack(plane_basis(np.asarray(scene.up, np.float64)), 1)  # (3, 2), as `Rain.water_ripples`
        cases.append(("water", (p @ basis).astype(np.float64), footprint, 3))

    def normals(g):
        n = np.concatenate([-g, np.ones((len(g), 1))], 1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    reps = ctx.repeats if ctx.quick else max(3, ctx.repeats)
    default = RippleField().profile_samples
    out = []
    for case, uv, footprint, slots in cases:
        configs = [0, 64, 256, 1024, 4096, 16384]
        fields = {n: RippleField(slots=slots, profile_samples=n) for n in configs}
        shown = int(len(uv) if footprint is None else (ripple_filter(footprint, fields[0]) >= RIPPLE_MIN_RESPONSE).sum())
        if shown == 0:  # its rows would measure nothing
            out.append(error_row(f"flood/ripple_profile/{case}", "bench_ripple_profile",
                                 RuntimeError(f"no point of the {len(uv)} shows a ring"), 0.0))
            continue
        grads = {n: ripple_slopes(uv, 0.5, 7, fields[n], footprint) for n in configs}  # warm-up, and the results
        times = {n: [] for n in configs}
        for _ in range(max(1, reps)):
            for n in configs:
                t0 = time.perf_counter()
                ripple_slopes(uv, 0.5, 7, fields[n], footprint)
                times[n].append(time.perf_counter() - t0)
        n_exact = normals(grads[0])
        t_exact = float(np.median(times[0]))
        for n in configs:
            t = float(np.median(times[n]))
            cos = np.clip(np.einsum("ij,ij->i", normals(grads[n]), n_exact), -1.0, 1.0)
            extra = {"points": len(uv), "shown": shown, "slots": slots, "filtered": footprint is not None,
                     "min_s": float(np.min(times[n])), "repeats": len(times[n]), "default": n == default}
            if n == 0:
                out.append(BenchResult(f"flood/ripple_profile/{case}/exact", t, 0.0, "max normal angle (degrees)",
                                       "exact per-ring sum", extra))
            else:
                out.append(BenchResult(f"flood/ripple_profile/{case}/samples{n}", t,
                                       float(np.degrees(np.arccos(cos)).max()), "max normal angle (degrees)",
                                       "exact per-ring sum (profile_samples 0)", {**extra, "speedup_over_exact": t_exact / t}))
    return out


INTERFACE_TOLERANCES = (0.0, 0.004, 2.0 / 255.0, 0.016, 0.032, 1.0)
"""`Flood.interface_tolerance` values the interface_scale rows measure at interface_scale 2."""


@entry("flood")
def bench_interface_scale(ctx: BenchContext) -> list[BenchResult]:
    """The water's secondary rays on a coarser pixel grid (`Flood.interface_scale` 2, filled in
    between where the grid pixels agree within `interface_tolerance`) against the full-rate
    frame (interface_scale 1), both against the converged reference: every lobe point traced at
    every pixel (sigma_interleave False). One camera (the demo view, its default AA), frames
    timed interleaved (each repeat renders every configuration in turn; time_s the median).
    Error: relative RMSE of the frame's linear rgb over the reference's water pixels; extra: the
    share of water pixels more than 1/255 off in display sRGB (any channel), the same against
    the full-rate frame, and every ray the frame casts (primary, shadow, reflected, refracted,
    the AA's), which does not depend on load."""
    from ..conventions import linear_to_srgb
    from ..render.compositor import render_frame
    from ..render.tracer import Tracer

    scene = ctx.street
    cam = ctx.demo_cameras(8)[2]
    configs = [("full_rate", dict())] + [(f"scale2_tol{t:.4g}", dict(interface_scale=2, interface_tolerance=t))
                                         for t in (INTERFACE_TOLERANCES[2:3] if ctx.quick else INTERFACE_TOLERANCES)]
    tracers = {name: Tracer(scene, [_flood(**kw).prepare(scene, [cam])]) for name, kw in configs}
    ref_tracer = Tracer(scene, [_flood(sigma_interleave=False).prepare(scene, [cam])])
    ref = render_frame(ref_tracer, cam, t=0.0)  # untimed: its cold start is not the reference's cost
    frames, rays = {}, {}
    for name, tr in tracers.items():
        rec = RecordingTracer(tr)
        frames[name] = render_frame(rec, cam, t=0.0)
        rays[name] = int(sum(len(c[2]) for c in rec.calls))
    times = {name: [] for name in tracers}
    t_ref = []
    for _ in range(1 if ctx.quick else max(3, ctx.repeats)):
        t1 = time.perf_counter()
        render_frame(ref_tracer, cam, t=0.0)
        t_ref.append(time.perf_counter() - t1)
        for name, tr in tracers.items():
            t1 = time.perf_counter()
            render_frame(tr, cam, t=0.0)
            times[name].append(time.perf_counter() - t1)
    water = ref.labels == LABELS["water"]
    if not water.any():
        raise RuntimeError("the demo view shows no water")
    disp = lambda x: linear_to_srgb(np.clip(x, 0.0, 1.0))  # noqa: E731
    rel_rmse = lambda a, b: float(np.sqrt(((a - b)[water] ** 2).mean()) / max(float(np.sqrt((b[water] ** 2).mean())), 1e-12))  # noqa: E731
    full = frames["full_rate"]
    out = []
    for name, kw in configs:
        f = frames[name]
        rel = rel_rmse(f.rgb, ref.rgb)
        off = float((np.abs(disp(f.rgb) - disp(ref.rgb))[water].max(1) > 1.0 / 255.0).mean())
        off_full = float((np.abs(disp(f.rgb) - disp(full.rgb))[water].max(1) > 1.0 / 255.0).mean())
        rel_full = rel_rmse(f.rgb, full.rgb)
        out.append(BenchResult(f"flood/interface_scale/{name}", float(np.median(times[name])), rel,
                               "relative RMSE of rgb on water pixels", "every lobe point at every pixel (same frame)",
                               {"share_over_1_255": off, "rel_rmse_vs_full_rate": rel_full, "share_over_1_255_vs_full_rate": off_full,
                                "rays": rays[name], "rays_vs_full_rate": rays[name] / rays["full_rate"],
                                "water_pixels": int(water.sum()), "min_s": float(np.min(times[name])),
                                "reference_s": float(np.median(t_ref)), "load_avg_1min": load_avg_1min(), **kw}))
    return out


@entry("flood")
def bench_plane_fit(ctx: BenchContext) -> list[BenchResult]:
    """The fitted ground of the synthetic street against its truth: z = 0 road, normal +Z."""
    from ..geometry.planes import fit_ground_plane

    scene = ctx.street
    out = []
    labels_none = np.full(scene.n_faces, LABELS["building"], np.uint8)
    for name, labels in (("labels", scene.face_labels), ("unlabelled_fallback", labels_none)):
        t, fit = median_time(lambda: fit_ground_plane(scene.vertices, scene.faces, labels, up=scene.up, seed=0), max(1, ctx.repeats // 2))
        angle = fit.plane.angle_to([0.0, 0.0, 1.0])
        height = abs(fit.plane.offset)  # the plane's height at the origin; truth 0
        out.append(BenchResult(f"flood/plane_fit/{name}", t, angle, "angle to +Z (degrees)", "street truth: z = 0, normal +Z", {
            "height_error_m": height, "method": fit.method, "inlier_fraction": fit.inlier_fraction, "points": fit.n_points}))
    return out
