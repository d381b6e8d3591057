"""Bench entries for 3DGS scenes: the scene-splat rasterizer at 1M Gaussians against the exact
per-pixel sum, the street as splats (fused mesh against the true mesh, holes against the splat's
own depth), and every weather on a splat scene against the street-as-mesh frames.

    geoweather bench --only splat            # all rows (minutes on 2 cores)
    geoweather bench --only splat --quick    # small sizes
"""
from __future__ import annotations

import time

import numpy as np

from ..conventions import LABELS
from .registry import BenchContext, BenchResult, all_weathers, entry, load_avg_1min, median_time

CROP = np.array([[-40.0, -12.0, -1.0], [-30.0, 0.0, 13.0]])
"""A corner of the street for the Chamfer row: facades, a tree, sidewalk and road (10 x 12 m)."""


def lit_street_splats(ctx: BenchContext, n: int, *, face_ids=None, seed: int = 0):
    """n flat Gaussians on the street's faces, coloured with the street-as-mesh's own shading
    at each point (sun, sky, shadows: what a splat trained on its frames would hold)."""
    import data_gen
    from data_gen.splats import sample_surface, splats_at

    from ..io.splat import SplatData
    from ..render.tracer import Tracer

    scene = ctx.street
    mesh = data_gen.build_street(data_gen.StreetSpec())
    rng = np.random.default_rng(seed)
    face, pts, nrm, spacing = sample_surface(mesh, n, rng=rng, face_ids=face_ids)
    tracer = Tracer(scene, [])
    # the lit colour of each point: a ray from just off the surface back onto it (Lambert: any
    # view gives the same radiance; the street's faces are two-sided in its shading)
    o = (pts + 0.05 * nrm).astype(np.float32)
    d = (-nrm).astype(np.float32)
    hits = tracer.intersect(o, d)
    colors = tracer.shade_hits(o, d, hits)
    miss = ~hits.hit
    colors[miss] = mesh.face_albedo[face[miss]]
    s = splats_at(pts, nrm, face, colors, spacing, rng=rng)
    return SplatData(**s.file_fields()), mesh, spacing


def _exact_window(model, cam, window, *, cutoffs: bool):
    """The reference in a small window of cam's image: only the Gaussians within 6 sigma of it
    (beyond, a Gaussian adds < exp(-18) of its opacity), every one at every pixel."""
    from ..raster.splats import SplatModel, SplatSettings, project_splats_reference, rasterize_splats_reference

    x0, y0, w, h = window
    proj = project_splats_reference(model, cam, SplatSettings())
    ex = 6.0 * np.sqrt(np.stack([proj.cov2d[:, 0], proj.cov2d[:, 2]], -1))
    lo, hi = proj.means2d - ex, proj.means2d + ex
    near = proj.valid & (hi[:, 0] >= x0) & (hi[:, 1] >= y0) & (lo[:, 0] <= x0 + w) & (lo[:, 1] <= y0 + h)
    idx = np.flatnonzero(near)
    sub = SplatModel(model.means[idx], model.scales[idx], model.quats[idx], model.opacities[idx], model.sh[idx],
                     model.sh_rotation)
    return rasterize_splats_reference(sub, cam, cutoffs=cutoffs, window=window, chunk_px=64), len(idx)


@entry("splat")
def bench_splat_rasterizer(ctx: BenchContext) -> list[BenchResult]:
    """1M scene Gaussians (the street as splats) at 640x360 on the demo drive: time per frame,
    stages, error against the exact per-pixel sum (no 1/255 cut, no 0.9999 stop) and against
    the 3DGS rules evaluated at every pixel (the fast path's own definition) in a window."""
    from ..raster.splats import SplatModel, rasterize_splats

    n = 100_000 if ctx.quick else 1_000_000
    data, _, _ = lit_street_splats(ctx, n)
    model = SplatModel.from_data(data)
    out = []
    cams = ctx.demo_cameras(8)
    for ci in (1, 5):
        cam = cams[ci]
        stages: dict = {}
        t, img = median_time(lambda: rasterize_splats(model, cam, timings=stages), max(3, ctx.repeats // 2))
        win = 16 if ctx.quick else 24
        # facade and road near the horizon (40 px right of centre at 640 wide), inside the image
        # at any size (--quick renders 64x36)
        x0 = max(min(cam.width // 2 + cam.width // 16, cam.width - win), 0)
        y0 = max(cam.height // 2 - win, 0)
        win = min(win, cam.width - x0, cam.height - y0)
        exact, n_near = _exact_window(model, cam, (x0, y0, win, win), cutoffs=False)
        rules, _ = _exact_window(model, cam, (x0, y0, win, win), cutoffs=True)
        crop = img.rgb[y0 : y0 + win, x0 : x0 + win]
        err = np.abs(crop - exact.rgb)
        out.append(BenchResult(
            f"splat/rasterize/{n}/view{ci}", t, float(err.max()), "max |rgb - exact| (premultiplied, display)",
            f"exact per-pixel sum over the {n_near} Gaussians within 6 sigma of a {win}x{win} window", {
                "gaussians": n, "mean_abs_err_exact": float(err.mean()),
                "max_abs_err_3dgs_rules": float(np.abs(crop - rules.rgb).max()),
                "alpha_mean": float(img.alpha.mean()),
                "stages_ms": {k: round(v * 1e3, 1) for k, v in stages.items() if isinstance(v, float)},
                "pairs": stages.get("pairs"), "visible": stages.get("visible")}))
    return out


def _crop_mesh(mesh, box):
    """A mesh (vertices, faces) clipped to the box (trimesh's slice_faces_plane, six planes, no caps)."""
    from trimesh.intersections import slice_faces_plane

    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    for axis in range(3):
        for sign, val in ((1.0, box[0][axis]), (-1.0, box[1][axis])):
            n = np.zeros(3)
            n[axis] = sign
            o = np.zeros(3)
            o[axis] = val
            v, f = slice_faces_plane(v, f, n, o)[:2]
    return np.asarray(v, np.float32), np.asarray(f, np.int64)


def crop_views(box, *, width: int, height: int, heights=(1.6, 4.0), n_dir: int = 8,
               aerial_heights=(12.0, 18.0)):
    """Views from a grid on the crop's open side (the road, y near its max), at two heights,
    in n_dir directions tilted 15 degrees down; then a high pass (a drone's, at
    `aerial_heights`, 2 m out over the road) looking down at the crop from three points per
    position, so that roofs are seen: street-level views alone saw 72% of the crop's true
    surface (nothing above 9 m), with the high pass 91% (the rest is ground under buildings,
    which no view can see)."""
    from ..cameras import Camera

    lo, hi = np.asarray(box, np.float64)
    centre = 0.5 * (lo + hi)
    cams = []
    for x in np.linspace(lo[0] + 1.5, hi[0] - 1.5, 3):
        for y in (hi[1] - 1.0, hi[1] - 4.0):
            for h in heights:
                eye = np.array([x, y, h])
                for k in range(n_dir):
                    a = 2 * np.pi * k / n_dir
                    tgt = eye + np.array([np.cos(a), np.sin(a), -np.tan(np.radians(15))])
                    cams.append(Camera.look_at(eye, tgt, width=width, height=height, fov_y_deg=70))
        for h in aerial_heights:
            eye = np.array([x, hi[1] + 2.0, h])
            for dx in (-3.0, 0.0, 3.0):
                tgt = np.array([x + dx, centre[1] - 2.0, 3.0])
                cams.append(Camera.look_at(eye, tgt, width=width, height=height, fov_y_deg=70))
    return cams


def holes_share(scene, model, cams) -> float:
    """Share of pixels where the splat is opaque (alpha >= 1/2) but the fused mesh has a hole:
    the mesh ray misses, or hits more than 0.25 m beyond the splat's median depth."""
    from ..raster.splats import rasterize_splats

    opaque, holes = 0, 0
    for cam in cams:
        img = rasterize_splats(model, cam)
        o, d = cam.rays()
        t = scene.caster.intersect(o, d.reshape(-1, 3)).t.reshape(cam.height, cam.width)
        op = img.alpha >= 0.5
        opaque += int(op.sum())
        holes += int((op & ~(t <= img.median_depth + 0.25)).sum())
    return holes / max(opaque, 1)


@entry("splat")
def bench_street_fused(ctx: BenchContext) -> list[BenchResult]:
    """The street as splats in a 10 x 12 m corner: the fused mesh's Chamfer-L1 (point to
    triangle) to the true mesh, both clipped to the same box, and the share of held-out pixels
    where the mesh has a hole where the splat is opaque.

    The target row (`chamfer_seen`) measures completeness on the true surface a fusion view
    sees, as the field's `field-recon/chamfer_seen` does (and DTU's observation masks): the
    splat has Gaussians on every face in the box, ground under the buildings included, which no
    view can see and no fusion can mesh. `chamfer_all` keeps the whole clipped truth.
    (Session 4's 0.258 m was that: a completeness of 0.49 m from surfaces no fusion view saw,
    28% of the truth, and accuracy counted over fused surface outside the clipped box.)"""

    from ..field.metrics import chamfer_to_surfaces, visible_points
    from ..geometry.planes import sample_faces
    from ..raster.splats import SplatModel
    from ..rays import RayCaster
    from ..scene.splat_scene import SplatSceneConfig, splat_scene

    import data_gen

    mesh = data_gen.build_street(data_gen.StreetSpec())
    c = mesh.vertices[mesh.faces].mean(1)
    inside = np.flatnonzero(np.all((c >= CROP[0]) & (c <= CROP[1]), axis=1))
    n = 100_000 if ctx.quick else 600_000
    data, _, spacing = lit_street_splats(ctx, n, face_ids=inside)
    model = SplatModel.from_data(data)
    tv, tf = _crop_mesh(mesh, CROP)
    true_caster = RayCaster(mesh.vertices.astype(np.float32), mesh.faces)
    out = []
    for voxel in ((0.08,) if ctx.quick else (0.08, 0.04)):
        t0 = time.perf_counter()
        cams = crop_views(CROP, width=160 if ctx.quick else 256, height=120 if ctx.quick else 192)
        scene = splat_scene(model, cams, name="street-splat-crop", config=SplatSceneConfig(voxel_m=voxel))
        t = time.perf_counter() - t0
        rv, rf = _crop_mesh(scene, CROP)
        rng = np.random.default_rng(0)
        rec_pts = sample_faces(rv, rf, 200_000, rng)
        true_pts = sample_faces(tv, tf, 200_000, rng)
        # occluders outside the box count: the full true mesh decides what a view sees
        seen = visible_points(true_pts.astype(np.float32), true_caster, cams)
        c_seen = chamfer_to_surfaces((rv, rf), rec_pts, (tv, tf), true_pts[seen])
        c_all = chamfer_to_surfaces((rv, rf), rec_pts, (tv, tf), true_pts)
        held = crop_views(CROP, width=96, height=72, heights=(2.5,), n_dir=5, aerial_heights=())
        common = {"gaussians": n, "spacing_m": spacing, "faces": scene.n_faces, **scene.appearance.frame["fusion"]}
        out.append(BenchResult(
            f"splat/street_crop/chamfer_seen/voxel{voxel:g}", t, float(c_seen.l1),
            "Chamfer-L1 (m), point to triangle, vs the true surface a fusion view sees",
            "the true street mesh clipped to the crop", {
                "accuracy_m": c_seen.accuracy, "completeness_m": c_seen.completeness,
                "accuracy_median_m": c_seen.accuracy_median, "completeness_median_m": c_seen.completeness_median,
                "true_seen_fraction": float(seen.mean()), "holes_share": holes_share(scene, model, held), **common}))
        out.append(BenchResult(
            f"splat/street_crop/chamfer_all/voxel{voxel:g}", t, float(c_all.l1),
            "Chamfer-L1 (m), point to triangle, vs the whole clipped true mesh",
            "the true street mesh clipped to the crop", {
                "accuracy_m": c_all.accuracy, "completeness_m": c_all.completeness, **common}))
    return out


def _psnr(a, b) -> float:
    mse = float(np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


WEATHER_ROW_WARMUP = 1
"""Untimed runs before each weather row's timed ones (their CPU time is left out of cpu_s too)."""


def weather_row_repeats(ctx: BenchContext) -> int:
    """Timed runs of a splat weather row: the context's in a smoke run (--quick: no figure means
    anything), else at least 3 (a median of 2 is their mean, which one run that waited for a core
    moved) and half the context's repeats (7 rows x 3 cameras of 1M splats each)."""
    return ctx.repeats if ctx.quick else max(3, ctx.repeats // 2)


def timed_frames(tracer, cams, ctx: BenchContext, faults: list | None = None) -> tuple[float, list, list[float]]:
    """A weather row's timed runs of every camera's frame -> (median seconds of a run, the last
    run's frames, each run's process CPU seconds, the warm-up's first). faults: a list that gets
    each run's minor page faults (the process's: new memory touched, not load-dependent)."""
    import resource

    from ..render.compositor import render_frame

    frames, cpu = [], []

    def run():
        frames.clear()
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        c0 = time.process_time()
        frames.extend(render_frame(tracer, c, t=0.5) for c in cams)
        cpu.append(time.process_time() - c0)
        if faults is not None:
            faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)

    t, _ = median_time(run, weather_row_repeats(ctx), warmup=WEATHER_ROW_WARMUP)
    return t, frames, cpu


@entry("splat")
def bench_splat_weather(ctx: BenchContext) -> list[BenchResult]:
    """Every weather on the whole street as 1M splats at 640x360 (fused at the drive's views):
    frame time, and PSNR against the same weather on the street-as-mesh; each weather alone,
    then `all`: flood + snow + fog + rain in one frame (the issue's >= 1 fps target), the
    mesh bench's `frame/flood_snow_fog_rain_640x360` weathers (their defaults, fog at 80 m);
    last, `snow_restyle_per_face`: the snow row again with the restyle's per-face table
    (`splat.restyle_per_face` True, the approximation) for its time and its error against the
    snow row (the per-hit transfer, the default and reference); then the clear and the all-four
    frames at each of LOD_KNOBS (`clear_lod*`, `all_lod*`: the level of detail against the exact
    frames, interleaved with them and with a control, `*_control`). minor_faults: the process's minor page faults a frame (load-independent:
    memory a frame touches for the first time)."""
    from ..api import prepare
    from ..raster.splats import SplatModel
    from ..render.compositor import render_frame
    from ..scene.splat_scene import SplatSceneConfig, splat_scene
    from ..weather import Flood, Fog, Rain, Snow, Snowfall

    n = 100_000 if ctx.quick else 1_000_000
    data, _, _ = lit_street_splats(ctx, n)
    model = SplatModel.from_data(data)
    drive = ctx.street.default_cameras(24, width=ctx.width, height=ctx.height)
    scene = splat_scene(model, drive, name="street-splat", config=SplatSceneConfig(max_resolution=384, fusion_width=256))
    cams = ctx.demo_cameras(8)[1::3]
    if ctx.quick:
        cams = cams[:1]
    out, tracers = [], {}
    for name, weather in (("clear", []), ("fog", [Fog(visibility_m=80)]), ("flood", [Flood(level_m=0.4)]),
                          ("snow", [Snow(depth_m=0.1)]), ("rain", [Rain()]), ("snowfall", [Snow(depth_m=0.1), Snowfall()]),
                          ("all", all_weathers())):
        tracer, _ = prepare(scene, weather, cams, seed=0)
        if name in ("clear", "all"):
            tracers[name] = tracer
        mesh_tracer, _ = prepare(ctx.street, weather, cams, seed=0)
        load = load_avg_1min()
        faults: list = []
        t, frames, cpu = timed_frames(tracer, cams, ctx, faults)
        ref = [render_frame(mesh_tracer, c, t=0.5) for c in cams]
        psnr = float(np.mean([_psnr(f.rgb, r.rgb) for f, r in zip(frames, ref)]))
        stages = {k: round(float(np.median([f.timings.get(k, 0.0) for f in frames])) * 1e3, 1) for k in frames[0].timings}
        out.append(BenchResult(f"splat/street_640x360/{name}", t / len(cams), psnr, "PSNR (dB) against the street-as-mesh",
                               "the same weather on the street's own mesh", {
                                   "fps": len(cams) / t, "gaussians": n, "stages_ms": stages,
                                   # the process's CPU seconds a frame (all its threads, the warm-up's left
                                   # out) and the 1-minute load when the row began. cpu_s counts a pool
                                   # thread spinning for work as busy, and a wall far above cpu_s / threads
                                   # says the process waited, not for whom: a quiet run's spread is not
                                   # explained by these two alone
                                   "cpu_s": float(np.median(cpu[WEATHER_ROW_WARMUP:])) / len(cams), "load_1min": load,
                                   "minor_faults": int(np.median(faults[WEATHER_ROW_WARMUP:])) // len(cams),
                                   "faces": scene.n_faces, "weathers": " + ".join(type(w).__name__ for w in weather) or "none",
                                   "snow_share": float(np.mean([(f.labels == LABELS["snow"]).mean() for f in frames])),
                                   "snow_share_mesh": float(np.mean([(r.labels == LABELS["snow"]).mean() for r in ref])),
                                   "specks": sum(dark_specks(f.rgb) for f in frames)}))
        if name == "snow":
            per_hit = [f.rgb for f in frames]
    out += _approximation_rows(scene, tracers, cams, ctx)
    # the snow restyle from the per-face table (splat.restyle_per_face True) against the per-hit
    # transfer the snow row above read: time, and this row's PSNR against that one
    app = scene.appearance
    app.restyle_per_face = True
    try:
        tracer, _ = prepare(scene, [Snow(depth_m=0.1)], cams, seed=0)
        t, frames, cpu = timed_frames(tracer, cams, ctx)
    finally:
        app.restyle_per_face = False
        app._face_albedo = None
    snow_row = next(r for r in out if r.name.endswith("/snow"))
    psnr = float(np.mean([_psnr(f.rgb, a) for a, f in zip(per_hit, frames)]))
    share = float(np.mean([(np.abs(f.rgb - a).max(-1) > 1 / 255).mean() for a, f in zip(per_hit, frames)]))
    out.append(BenchResult("splat/street_640x360/snow_restyle_per_face", t / len(cams), psnr,
                           "PSNR (dB) of this per-face restyle against the snow row (per-hit)",
                           "splat.restyle_per_face True: the per-face ratio table", {
                               "cpu_s": float(np.median(cpu[WEATHER_ROW_WARMUP:])) / len(cams),
                               "cpu_s_per_hit": snow_row.extra["cpu_s"], "share_over_1_255": share,
                               "load_1min": load_avg_1min()}))
    return out


LOD_KNOBS = (0.0, 2.0, 4.0, 0.0)
"""lod_px values (`raster.splats.SplatSettings.lod_px`) the bench's clear and all-four frames are
timed at, interleaved (each repeat runs each in turn): the exact first, the reference of the rest;
the level of detail at two sizes; the exact again, the control: its spread against the first is
the noise a ratio is read against (`within_noise`)."""


def _approximation_rows(scene, tracers: dict, cams, ctx: BenchContext) -> list[BenchResult]:
    """The frames of each tracer (name -> tracer: the clear one, where the level of detail's error
    shows, and the all-four one, where the weather hides some of it) at each of LOD_KNOBS, runs
    interleaved: time and process CPU against the exact's, PSNR, max error and share over 1/255
    against its frames; a ratio inside the control's spread is `within_noise`."""
    import dataclasses

    from ..render.compositor import render_frame

    app = scene.appearance
    kept = app.settings
    cpu = {(name, i): [] for name in tracers for i in range(len(LOD_KNOBS))}
    wall = {k: [] for k in cpu}
    frames = {}
    try:
        for rep in range(WEATHER_ROW_WARMUP + weather_row_repeats(ctx)):
            for name, tracer in tracers.items():
                for i, lod_px in enumerate(LOD_KNOBS):
                    app.settings = dataclasses.replace(kept, lod_px=lod_px)
                    c0, t0 = time.process_time(), time.perf_counter()
                    frames[name, i] = [render_frame(tracer, c, t=0.5) for c in cams]
                    if rep >= WEATHER_ROW_WARMUP:
                        cpu[name, i].append((time.process_time() - c0) / len(cams))
                        wall[name, i].append((time.perf_counter() - t0) / len(cams))
    finally:
        app.settings = kept
    rows = []
    for name in tracers:
        exact, control = np.array(cpu[name, 0]), np.array(cpu[name, len(LOD_KNOBS) - 1])
        noise = float(np.abs(control / exact - 1).max())  # paired by repeat: the same minutes
        for i, lod_px in enumerate(LOD_KNOBS):
            ratio = float(np.median(cpu[name, i]) / np.median(exact))
            err = [np.clip(f.rgb, 0, 1) - np.clip(e.rgb, 0, 1) for f, e in zip(frames[name, i], frames[name, 0])]
            tag = "_control" if i == len(LOD_KNOBS) - 1 else ""
            rows.append(BenchResult(f"splat/street_640x360/{name}_lod{lod_px:g}{tag}", float(np.median(wall[name, i])),
                                    float(np.mean([_psnr(f.rgb, e.rgb) for f, e in zip(frames[name, i], frames[name, 0])])),
                                    f"PSNR (dB) against the exact {name} frames (lod_px 0)",
                                    f"SplatSettings(lod_px={lod_px:g}), runs interleaved with the exact and a control", {
                                        "cpu_s": float(np.median(cpu[name, i])), "cpu_ratio": ratio,
                                        "noise": noise, "within_noise": bool(abs(ratio - 1) <= noise),
                                        "max_err": float(max(np.abs(e).max() for e in err)),
                                        "share_over_1_255": float(np.mean([(np.abs(e).max(-1) > 1 / 255).mean() for e in err])),
                                        "load_1min": load_avg_1min()}))
    return rows


SPECK_LUM, SPECK_AROUND = 0.02, 0.15
"""A near-black speck: a pixel of luminance below SPECK_LUM whose 3 x 3 median is above SPECK_AROUND."""


def dark_specks(rgb: np.ndarray) -> int:
    """Near-black pixels (H, W, 3) in bright surroundings (the specks snow on splats once showed)."""
    from scipy.ndimage import median_filter

    lum = np.asarray(rgb, np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    return int(((lum < SPECK_LUM) & (median_filter(lum, 3) > SPECK_AROUND)).sum())


REF_PX = 31
"""Side of the reference window of `_ray_reference`, pixels."""


def _ray_reference(model, cam, points: np.ndarray, normals: np.ndarray, rays_d: np.ndarray, sky) -> np.ndarray:
    """Radiance (M, 3) a mirror tangent to the water at each point (M, 3) with normal (M, 3)
    shows along its reflected ray rays_d (M, 3): the splat seen from `cam` mirrored in that
    plane (`scene.splat_mirror.mirrored_camera`), in a REF_PX-square window of that camera
    whose centre pixel is the ray (its principal point moved, its rotation, focal length and
    field-of-view clamp the frame's: the same 3DGS projection), the splat over the sky."""
    import dataclasses

    from ..raster.splats import SplatSettings, rasterize_splats, unpremultiplied_linear
    from ..scene.splat_mirror import mirrored_camera

    c = REF_PX // 2
    settings = SplatSettings(fov_clamp=SplatSettings().fov_clamp * max(cam.width, cam.height) / REF_PX)
    out = np.empty((len(points), 3), np.float32)
    for i, (p, n, d) in enumerate(zip(points.astype(np.float64), normals.astype(np.float64), rays_d.astype(np.float64))):
        m = mirrored_camera(cam, n, float(n @ p))
        rc = m.c2w[:3, :3].T @ d
        ref = dataclasses.replace(m, width=REF_PX, height=REF_PX, cx=c + 0.5 - m.fx * rc[0] / rc[2],
                                  cy=c + 0.5 - m.fy * rc[1] / rc[2])
        img = rasterize_splats(model, ref, settings=settings)
        a = float(img.alpha[c, c])
        out[i] = unpremultiplied_linear(img.rgb[c, c], a) * a + (1 - a) * sky(d[None].astype(np.float32))[0]
    return out


@entry("splat")
def bench_splat_reflections(ctx: BenchContext) -> list[BenchResult]:
    """The flood's reflected rays on the street as splats, coloured two ways: from the splat's
    render from the camera mirrored in the water plane (`scene.splat_mirror`: the mirrored
    camera's pixel for a mirror ray, else the pixel that sees the ray's fused-mesh hit at its
    depth, else the baked colour) against the colours baked onto the fused mesh (every other
    secondary ray's). Reference: what the wave shows along each reflected ray as a mirror does,
    the splat (Gaussians above the water, over the sky) seen from the camera mirrored in the
    wave's tangent plane at the ray's water point (`_ray_reference`): for calm water that is the
    mirrored render itself; on waves the global mirrored view sees each hit from a viewpoint
    off by the wave's tilt (3DGS's image depends on where it is seen from). Calm water and the
    default waves (1 cm crests, 0.8 /m), on up to 300 water pixels of the demo's second view.
    Calm water's reference is independent of the mirrored view (review M4: the mirrored camera's
    own render made that row 0 by construction): the Gaussians above the water reflected in it
    (`reflected_gaussians`) rendered from the camera itself.
    Value: RMSE of linear radiance over the rays; extra: relative RMSE and the share of rays the
    mirrored view answered (the rest took the baked colours)."""
    from ..api import prepare
    from ..physics.optics import reflect
    from ..raster.splats import SplatModel, rasterize_splats
    from ..rays import spawn_ray
    from ..scene.splat_mirror import clipped_above, mirror_lookup, reflected_gaussians
    from ..scene.splat_scene import SplatSceneConfig, splat_scene
    from ..weather import Flood
    from ..weather.flood.water import surface_depth

    n = 100_000 if ctx.quick else 300_000
    data, _, _ = lit_street_splats(ctx, n)
    model = SplatModel.from_data(data)
    drive = ctx.street.default_cameras(24, width=ctx.width, height=ctx.height)
    scene = splat_scene(model, drive, name="street-splat", config=SplatSceneConfig(max_resolution=384, fusion_width=256))
    cam = ctx.demo_cameras(8)[1]
    rng = np.random.default_rng(0)
    out = []
    for label, amp in (("calm", 0.0), ("waves", 0.01)):
        tracer, _ = prepare(scene, [Flood(level_m=0.4, wave_amplitude_m=amp)], [cam], seed=0)
        surf = tracer.layers[0].surface
        plane = surf.level_plane
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        ob = np.broadcast_to(o, d.shape)
        hits = tracer.intersect(o, d)
        shows, _ = surface_depth(surf, ob, d, hits.t, 0.5)
        x = surf.cross(ob, d, hits.t, 0.5)
        water = np.flatnonzero(shows & x.in_air)
        if len(water) == 0:
            continue
        pick = rng.choice(water, min(30 if ctx.quick else 300, len(water)), replace=False)
        nrm = x.normal[pick]
        r = reflect(d[pick], nrm).astype(np.float32)
        up = r @ plane.normal.astype(np.float32) > 1e-3
        pick, nrm, r = pick[up], nrm[up], r[up]
        org = spawn_ray(x.point[pick], nrm, r)
        scene.appearance._mirror_memo = None  # the mirrored render is part of what is timed
        t0 = time.perf_counter()
        view = scene.appearance.mirrored_view(tracer, cam, plane.normal, plane.offset)
        t_render = time.perf_counter() - t0
        mirrored, mh = view.radiance(org, r)
        t_mirror = time.perf_counter() - t0
        t0 = time.perf_counter()
        baked, _ = tracer.radiance(org, r)
        t_baked = time.perf_counter() - t0
        if amp == 0:  # calm: the Gaussians above the water reflected in it, seen from the camera (independent of the view)
            img = rasterize_splats(reflected_gaussians(model, plane.normal, plane.offset), cam, settings=scene.appearance.settings)
            a = img.alpha.reshape(-1)[pick, None]
            ref = img.linear_color().reshape(-1, 3)[pick] * a + (1 - a) * tracer.sky(r)
        else:
            ref = _ray_reference(clipped_above(model, plane.normal, plane.offset), cam, x.point[pick], nrm, r, tracer.sky)
        answered = mirror_lookup(view.view, np.ascontiguousarray(org), r, mh, tracer.sky, own_faces=scene.n_faces)[0]
        rms = float(np.sqrt(np.mean(ref**2)))
        for path, rgb, t in (("mirrored", mirrored, t_mirror), ("baked", baked, t_baked)):
            e = float(np.sqrt(np.mean((rgb - ref) ** 2)))
            out.append(BenchResult(
                f"splat/reflection/{label}/{path}", t, e, "RMSE of the reflected rays' linear radiance",
                "the splat seen along each ray from the camera mirrored in the wave's tangent plane there", {
                    "rays": int(len(r)), "relative_rmse": e / max(rms, 1e-12), "gaussians": n,
                    "wave_amplitude_m": amp, "mirrored_share": float(answered.mean()) if path == "mirrored" else None,
                    "mirror_render_s": t_render if path == "mirrored" else None}))
    return out
