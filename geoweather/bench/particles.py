"""Bench entries for falling weather: the Gaussian rasterizer against particle count and its
cut-off against the exact sum, the fall map against per-particle rays, and the demo street's
frame rate in rain and snow."""
from __future__ import annotations

import numpy as np

from .registry import BenchContext, BenchResult, entry, median_time


def _rain_gaussians(ctx: BenchContext, n: int, cam, *, t: float = 0.5):
    """n rain streaks (Rain's defaults) in the camera's spawn box, as the rain layer makes them."""
    from ..physics.particles import camera_box, particle_state, rain_population, streak_shapes
    from ..raster.gaussians import Gaussians
    from ..weather.precipitation.rain import DEFAULT_BOX_AHEAD_M, DEFAULT_BOX_M, RAIN_LOOK, Rain

    r = Rain(count=n)
    pop = rain_population(0, n, rate_mm_h=r.rate_mm_h, d_min_mm=r.min_drop_mm)
    box = camera_box(cam.origin, cam.forward, size_m=DEFAULT_BOX_M, ahead_m=DEFAULT_BOX_AHEAD_M, lift_m=DEFAULT_BOX_M[2] / 4)
    s = particle_state(pop, t, box)
    shapes = streak_shapes(s.velocities, exposure_s=RAIN_LOOK.exposure_s, radius_m=pop.diameter_mm * 5e-4)
    return Gaussians.from_numpy(s.positions, shapes.scales, shapes.quats, np.full(n, RAIN_LOOK.opacity),
                                np.broadcast_to(np.asarray(RAIN_LOOK.color, np.float32), (n, 3)))


def _window(cam, x0: int, y0: int, size: int):
    """The same camera cropped to a size x size window at pixel (x0, y0)."""
    import dataclasses

    return dataclasses.replace(cam, cx=cam.cx - x0, cy=cam.cy - y0, width=size, height=size)


@entry("particles")
def bench_rasterizer(ctx: BenchContext) -> list[BenchResult]:
    """Rasterizer time against streak count at 640x360, error against the exact sum in a window."""
    from ..raster.gaussians import RasterSettings, rasterize, rasterize_reference

    cam = ctx.demo_cameras(8)[2]
    o, d = cam.rays()
    depth = ctx.street.caster.intersect(o, d.reshape(-1, 3)).t.reshape(cam.height, cam.width)
    win = 24 if ctx.quick else 48
    x0, y0 = cam.width // 2 - win // 2, cam.height // 3  # above the horizon: rain over sky and facades
    wcam = _window(cam, x0, y0, win)
    wdepth = depth[y0 : y0 + win, x0 : x0 + win]
    counts = (1_000, 10_000) if ctx.quick else (1_000, 10_000, 40_000, 100_000)
    sweeps = {40_000: (2.0, 3.0, 4.0)} if not ctx.quick else {10_000: (2.0, 3.0)}
    out = []
    for n in counts:
        g = _rain_gaussians(ctx, n, cam)
        ref = rasterize_reference(g, wcam, scene_depth=wdepth)
        for k in sweeps.get(n, (3.0,)):
            s = RasterSettings(sigma_cutoff=k)
            t, img = median_time(lambda: rasterize(g, cam, scene_depth=depth, settings=s), ctx.repeats)
            crop = img.color[y0 : y0 + win, x0 : x0 + win]
            err = (crop - ref.color).abs()
            out.append(BenchResult(
                f"particles/rasterize/{n}/k{k:g}", t, float(err.max()), "max |colour - exact| (premultiplied)",
                f"exact per-pixel sum, {win}x{win} window", {
                    "streaks": n, "sigma_cutoff": k, "mean_abs_err": float(err.mean()),
                    "alpha_mean": float(img.alpha.mean()), "ms_per_10k": 1e4 * t * 1e3 / n}))
    return out


@entry("particles")
def bench_shelter(ctx: BenchContext) -> list[BenchResult]:
    """The fall map (one lookup a particle) against Embree rays along each particle's own fall
    direction: time per frame's worth of particles and the fraction judged differently."""
    from ..physics.particles import camera_box, particle_state
    from ..weather.precipitation.rain import Rain
    from ..weather.precipitation import sheltered_reference
    from ..weather.precipitation.shelter import PARTICLE_TOL_M

    scene = ctx.street
    cam = ctx.demo_cameras(8)[2]
    out = []
    for wind in ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)):
        r = Rain(count=10_000 if ctx.quick else 40_000, wind=wind)
        layer = r.prepare(scene, [], seed=0)
        box = layer.box_for(cam)
        s = particle_state(layer.pop, 0.5, box)
        dirs = s.velocities / np.linalg.norm(s.velocities, axis=1, keepdims=True)
        t_map, fast = median_time(lambda: layer.fall_map.sheltered(s.positions, tol_m=PARTICLE_TOL_M), ctx.repeats)
        t_ref, ref = median_time(lambda: sheltered_reference(scene.caster, s.positions, dirs), ctx.repeats)
        out.append(BenchResult(
            f"particles/shelter/wind{wind[0]:g}", t_map, float(np.mean(fast != ref)), "fraction judged differently",
            "Embree ray per particle along its own fall line",
            {"particles": len(layer.pop), "reference_ms": t_ref * 1e3, "sheltered_frac": float(ref.mean())}))
    return out


@entry("rain")
def bench_rain_frame(ctx: BenchContext) -> list[BenchResult]:
    """Frame rate of the demo street at 640x360 along its 10 m/s drive: clear, in rain (defaults:
    environment-lit streaks, splashes, ripples and the rain medium) at 5 and 50 mm/h, in
    WeatherCity's fixed look, in snowfall."""
    from ..api import prepare
    from ..render.compositor import render_frame
    from ..weather.precipitation import Rain, Snowfall

    scene = ctx.street
    cams = ctx.demo_cameras(8)[::2]
    if ctx.quick:
        cams = cams[:2]
    out = []
    for name, weather in (("clear", []), ("rain", [Rain()]), ("rain50", [Rain(rate_mm_h=50.0)]),
                          ("rain_weathercity", [Rain.weathercity()]), ("snowfall", [Snowfall()])):
        tracer, _ = prepare(scene, weather, cams)
        frames = []

        def run():
            frames.clear()
            for i, c in enumerate(cams):
                frames.append(render_frame(tracer, c, t=c.time_s, frame_index=i))

        t, _ = median_time(run, max(2, ctx.repeats // 2))
        per_frame = t / len(cams)
        stages = {k: float(np.median([f.timings.get(k, 0.0) for f in frames])) * 1e3 for k in frames[0].timings}
        out.append(BenchResult(f"rain/street_640x360/{name}", per_frame, None, "", "",
                               {"fps": 1.0 / per_frame, "stages_ms": {k: round(v, 1) for k, v in stages.items()},
                                **(tracer.layers[0].describe() if tracer.layers else {})}))
    return out


@entry("rain")
def bench_wet_reflections(ctx: BenchContext) -> list[BenchResult]:
    """Shared reflection rays on wet films (block x block) against one ray per glossy pixel."""
    from ..api import prepare
    from ..render.compositor import render_frame
    from ..weather.precipitation.rain import Rain

    scene = ctx.street
    cam = ctx.demo_cameras(8)[2]
    if ctx.quick:
        cam = cam.resized(320, 180)
    ref = None
    out = []
    for block in (1, 2, 3):
        tracer, _ = prepare(scene, [Rain(count=0, reflection_block_px=block)], [cam])
        t, f = median_time(lambda: render_frame(tracer, cam, t=0.5), max(2, ctx.repeats // 2))
        if block == 1:
            ref = f.rgb
        err = np.abs(f.rgb - ref)
        out.append(BenchResult(f"rain/wet_reflections/block{block}", f.timings.get("interface:rain", 0.0),
                               float(err.mean()), "mean |rgb - per-pixel rays|", "one reflection ray per glossy pixel",
                               {"p99_abs_err": float(np.percentile(err, 99)), "frame_ms": t * 1e3}))
    return out


@entry("rain")
def bench_motion_energy(ctx: BenchContext) -> list[BenchResult]:
    """Energy of rain and snow streaks against camera speed (Garg & Nayar): mean of
    masks["particles"] and mean |weather - clear| at 0, 10, 30, 70 m/s along the drive, relative
    to the still camera's (target: within 20 %)."""
    from ..api import prepare
    from ..render.compositor import render_frame
    from ..weather.precipitation import Rain, Snowfall

    scene = ctx.street
    w, h = (160, 90) if ctx.quick else (640, 360)
    cam = scene.default_cameras(1, width=w, height=h, t0=1.0)[0]
    fwd = np.asarray(cam.velocity_m_s) / np.linalg.norm(cam.velocity_m_s)
    clear = render_frame(prepare(scene, [], [cam])[0], cam, t=1.0).rgb
    out = []
    for name, weather in (("rain", Rain()), ("rain_weathercity", Rain.weathercity()), ("snowfall", Snowfall())):
        tracer, _ = prepare(scene, [weather], [cam])
        base = None
        for v in (0.0, 10.0, 30.0, 70.0):
            t, f = median_time(lambda: render_frame(tracer, cam, t=1.0, camera_velocity=tuple(v * fwd)), 1)
            m, d = float(f.masks["particles"].mean()), float(np.abs(f.rgb - clear).mean())
            base = base or (m, d)
            # a still camera with no visible streak (mask 0) has no ratio to speak of: no error then
            err = abs(m / base[0] - 1.0) if base[0] > 0 else None
            out.append(BenchResult(f"rain/motion_energy/{name}/{v:g}mps", t, err,
                                   "|mask mean / still - 1|", "the still camera's streaks",
                                   {"mask_mean": m, "mean_abs_diff": d,
                                    "diff_rel_still": d / base[1] if base[1] > 0 else None}))
    return out


@entry("rain")
def bench_motion_pieces(ctx: BenchContext) -> list[BenchResult]:
    """Streaks cut into pieces along a motion toward the camera (`streak_pieces`): the particle
    mask's change from the still camera's at 70 m/s against `depth_step`, with its frame time;
    1e9 is one centred Gaussian a streak (no cut), 0.025 the converged reference."""
    import dataclasses

    from ..api import prepare
    from ..render.compositor import render_frame
    from ..weather.precipitation import Rain, Snowfall

    scene = ctx.street
    w, h = (160, 90) if ctx.quick else (640, 360)
    cam = scene.default_cameras(1, width=w, height=h, t0=1.0)[0]
    fast = tuple(70.0 * np.asarray(cam.velocity_m_s) / np.linalg.norm(cam.velocity_m_s))
    out = []
    for name, weather in (("rain", Rain(medium=False)), ("snowfall", Snowfall())):
        tracer, _ = prepare(scene, [weather], [cam])
        layer = tracer.layers[0]
        look = layer.look
        still = float(render_frame(tracer, cam, t=1.0, camera_velocity=(0.0, 0.0, 0.0)).masks["particles"].mean())
        rel = {}
        steps = (1e9, 0.1, 0.025) if ctx.quick else (1e9, 0.2, 0.1, 0.05, 0.025)
        for step in steps:
            layer.look = dataclasses.replace(look, depth_step=step)
            t, f = median_time(lambda: render_frame(tracer, cam, t=1.0, camera_velocity=fast), 1)
            rel[step] = (t, float(f.masks["particles"].mean()) / still - 1.0)
        layer.look = look
        ref = rel[0.025][1]
        for step, (t, r) in rel.items():
            out.append(BenchResult(f"rain/motion_pieces/{name}/step{step:g}", t, abs(r - ref),
                                   "|mask change at 70 m/s - reference's|", "depth_step 0.025",
                                   {"mask_rel_still": r, "still_mask": still}))
    return out


@entry("rain")
def bench_merge_far(ctx: BenchContext) -> list[BenchResult]:
    """Far drops merged into Gaussians of the same energy (`Rain.merge_far_m`), at 5 and 50 mm/h
    along the drive: the frame's time and its particles stage against the particle layer's error
    to the exact per-pixel sum over every drop (`rasterize_reference`, in a window above the
    horizon), and the frame's mean |rgb - every drop drawn|. inf: nothing merged."""
    from ..api import prepare
    from ..contracts import FrameContext
    from ..raster.gaussians import Gaussians, rasterize_reference
    from ..render.compositor import rasterize_splats, render_frame
    from ..weather.precipitation import Rain
    from ..weather.precipitation.merge import merge_far

    scene = ctx.street
    cam = ctx.demo_cameras(8)[2]
    o, d = cam.rays()
    depth = scene.caster.intersect(o, d.reshape(-1, 3)).t.reshape(cam.height, cam.width).astype(np.float32)
    win = 24 if ctx.quick else 48
    x0, y0 = cam.width // 2 - win // 2, cam.height // 3
    wcam = _window(cam, x0, y0, win)
    rates = (5.0,) if ctx.quick else (5.0, 50.0)
    out = []
    for rate in rates:
        base = None
        for beyond in (np.inf, 12.0, 8.0, 5.0, 3.0):
            tracer, _ = prepare(scene, [Rain(rate_mm_h=rate, merge_far_m=beyond)], [cam])
            t, f = median_time(lambda: render_frame(tracer, cam, t=cam.time_s), max(2, ctx.repeats // 2))
            layer = tracer.layers[0]
            fctx = FrameContext(tracer=tracer, camera=cam, t=cam.time_s, seed=0, frame_index=0,
                                camera_velocity=cam.velocity_m_s)
            if base is None:  # every drop: the exact sum in the window, over the drops that can reach it
                base = f
                every = layer.particles(fctx, None)
                p = np.asarray(every.positions) @ cam.w2c[:3, :3].T + cam.w2c[:3, 3]
                z = np.maximum(p[:, 2], 1e-6)
                u, v = cam.fx * p[:, 0] / z + cam.cx, cam.fy * p[:, 1] / z + cam.cy
                reach = 0.1 * cam.fx / z + 4.0  # a streak's half-length bound (<= 0.1 m) and its footprint
                near = np.flatnonzero((u > x0 - reach) & (u < x0 + win + reach) & (v > y0 - reach) & (v < y0 + win + reach))
                g = Gaussians.from_numpy(*(np.asarray(getattr(every, k))[near] for k in
                                           ("positions", "scales", "quats", "opacity", "color")))
                exact = rasterize_reference(g, wcam, scene_depth=depth[y0 : y0 + win, x0 : x0 + win]).color.numpy()
            drops, st = merge_far(layer.particles(fctx, None) if beyond == np.inf else every, cam, beyond_m=beyond)
            part = rasterize_splats(drops, cam, depth)
            err = float(np.abs(part.color[y0 : y0 + win, x0 : x0 + win] - exact).mean())
            out.append(BenchResult(
                f"rain/merge_far/{rate:g}mmh/beyond{beyond:g}", t, err,
                "mean |particle colour - exact| (premultiplied, window)",
                f"exact per-pixel sum over every drop, {win}x{win} window", {
                    "fps": 1.0 / t, "particles_ms": f.timings.get("particles:rain", 0.0) * 1e3,
                    "splats_in": st.n_in, "splats_out": st.n_out, "merged_groups": st.groups,
                    "frame_mean_abs_diff_to_every_drop": float(np.abs(f.rgb - base.rgb).mean()),
                    "particle_mask_rel_every_drop": float(f.masks["particles"].mean() / max(base.masks["particles"].mean(), 1e-12))}))
    return out
