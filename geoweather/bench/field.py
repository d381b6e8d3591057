"""Bench entries of the radiance field: the hash encoding's paths, narrow-band shading against full
volume rendering, and (given a trained street run) held-out PSNR against training time, the
extracted mesh's Chamfer-L1 and plane tilt.

A run to measure: `geoweather gen STREET --views 56 --resolution 160x120`, then
`geoweather reconstruct STREET --out RUN --minutes 15`, then
`GEOWEATHER_FIELD_RUN=RUN geoweather bench --only field-recon field-band`.
Without GEOWEATHER_FIELD_RUN, `field-band` trains a small run of synthetic:box_under_roof first.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from .registry import BenchContext, BenchResult, entry, median_time

RUN_ENV = "GEOWEATHER_FIELD_RUN"


@entry("field-encoding")
def bench_encoding(ctx: BenchContext) -> list[BenchResult]:
    """Forward + backward of the hash encoding (the CPU preset's grid) on random points."""
    from ..field.encoding import _encode_numba, _encode_torch, grid_layout, hash_encode_reference
    from ..field.train import PRESETS

    spec = PRESETS["cpu"].model.grid
    layout = grid_layout(spec)
    g = torch.Generator().manual_seed(0)
    n = 4096 if ctx.quick else 262144
    x = torch.rand(n, 3, generator=g)
    table = (torch.rand(layout.n_rows, spec.n_features, generator=g) - 0.5).requires_grad_()
    g_out = torch.randn(n, layout.out_dim, generator=g)

    def run(fn):
        table.grad = None
        out = fn(x, table, layout)
        out.backward(g_out)
        return out.detach(), table.grad.clone()

    # The reference is slow (seconds at full size): one timed run after one warm-up.
    ref_t, (ref_out, ref_grad) = median_time(lambda: run(hash_encode_reference), 1, warmup=1)
    rows = [BenchResult("field-encoding/reference", ref_t, 0.0, "max |value - reference|", "itself",
                        {"points": n, "levels": spec.n_levels, "features": spec.n_features, "log2_T": spec.log2_table_size})]
    for name, fn in (("numba", _encode_numba), ("torch-vectorised", _encode_torch)):
        t, (out, grad) = median_time(lambda: run(fn), max(1, ctx.repeats // 2))
        rows.append(BenchResult(f"field-encoding/{name}", t, float((out - ref_out).abs().max()), "max |value - reference|",
                                "plain torch per-level loop", {"points": n, "max_grad_err": float((grad - ref_grad).abs().max()),
                                                                "speedup": ref_t / t}))
    return rows


@entry("field-voxel")
def bench_voxel(ctx: BenchContext) -> list[BenchResult]:
    """Forward + backward of the voxel field's trilinear gather (the cpu preset's final grid, 12
    features) on random points: the numba kernels against torch's gathers with autograd and
    torch's grid_sample (the reference)."""
    from ..field.voxel import VoxelConfig, gather, grid_shape, trilinear, trilinear_reference

    cfg = VoxelConfig()
    shape = grid_shape(np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), cfg.stages[-1])
    V, C = int(np.prod(shape)), cfg.n_features
    g = torch.Generator().manual_seed(0)
    n = 4096 if ctx.quick else 262144
    u = torch.rand(n, 3, generator=g) * (torch.tensor(shape, dtype=torch.float32) - 1)
    grid = (torch.rand(V, C, generator=g) - 0.5).requires_grad_()
    g_out = torch.randn(n, C, generator=g)
    buf, touched = torch.zeros(V, C), torch.zeros(V, dtype=torch.bool)

    def run(fn):
        grid.grad = None
        buf.zero_()
        out = fn()
        out.backward(g_out)
        return out.detach(), (grid.grad if grid.grad is not None else buf).clone()

    ref_t, (ref_out, ref_grad) = median_time(lambda: run(lambda: trilinear_reference(u, grid, shape)), 1, warmup=1)
    rows = [BenchResult("field-voxel/grid_sample", ref_t, 0.0, "max |value - reference|", "itself",
                        {"points": n, "grid": list(shape), "features": C})]
    for name, fn in (("numba", lambda: gather(u, grid, shape, buf, touched)), ("torch-gather", lambda: trilinear(u, grid, shape))):
        t, (out, grad) = median_time(lambda: run(fn), max(1, ctx.repeats // 2))
        rows.append(BenchResult(f"field-voxel/{name}", t, float((out - ref_out).abs().max()), "max |value - reference|",
                                "torch grid_sample", {"points": n, "max_grad_err": float((grad - ref_grad).abs().max()),
                                                      "speedup": ref_t / t}))
    return rows


@entry("field-carve")
def bench_carve(ctx: BenchContext) -> list[BenchResult]:
    """Occupancy carving of the CPU preset's grid over a cubic box seen by 50 cameras (a capture's
    setup): the block kernel, and the every-cell reference on a coarser grid (by value)."""
    from ..cameras import Camera
    from ..field.carve import seen_cells, seen_cells_reference
    from ..field.model import occupancy_resolution
    from ..field.train import PRESETS

    aabb = np.array([[-4.0, -4.0, -2.0], [4.0, 4.0, 6.0]])
    rng = np.random.default_rng(0)
    cams = []
    for i in range(50):  # a hemisphere of views of the centre, 1080 x 1920 phone frames
        a, e = 2 * np.pi * i / 50, rng.uniform(-0.2, 0.8)
        eye = 3.0 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)]) + [0, 0, 1.0]
        cams.append(Camera.look_at(eye, rng.normal(0, 0.3, 3) + [0, 0, 1.0], width=1080, height=1920, fov_y_deg=70.0))
    occ = PRESETS["cpu"].occupancy
    res = occupancy_resolution(aabb, occ.max_resolution, occ.max_cells)
    seen_cells(aabb, (8, 8, 8), cams[:1])  # compile
    t, seen = median_time(lambda: seen_cells(aabb, res, cams), max(1, ctx.repeats // 2))
    coarse = (48, 48, 48) if ctx.quick else (96, 96, 96)
    t_ref, ref = median_time(lambda: seen_cells_reference(aabb, coarse, cams), 1, warmup=0)
    t_blk, blk = median_time(lambda: seen_cells(aabb, coarse, cams), 1, warmup=0)
    return [
        BenchResult("field-carve/blocks", t, None, "", "", {"grid": list(res), "cameras": len(cams), "seen": float(seen.mean())}),
        BenchResult("field-carve/blocks_vs_reference", t_blk, int((blk != ref).sum()), "cells decided otherwise",
                    "every cell against every camera (numpy)", {"grid": list(coarse), "reference_s": t_ref,
                                                                "reference_s_at_full_grid_est": t_ref * np.prod(res) / np.prod(coarse)}),
    ]


# --- a run to measure ------------------------------------------------------------------------------
def _quick_run(ctx: BenchContext) -> Path:
    """A small trained run of synthetic:box_under_roof (cached in the temp folder per session)."""
    from ..gen import write_synthetic_dataset
    from ..field.cli import cmd_reconstruct

    root = Path(tempfile.gettempdir()) / f"geoweather-bench-field-{os.getuid()}-{'q' if ctx.quick else 'f'}"
    run = root / "run"
    if (run / "mesh.ply").exists():
        return run
    w, h = (32, 24) if ctx.quick else (64, 48)
    ds = write_synthetic_dataset(root / "data", scene="synthetic:box_under_roof", n_views=24, width=w, height=h,
                                 overwrite=True, progress=False)
    # The command's own parser fills every option it has (a new flag cannot break the bench).
    import argparse

    from ..field.cli import add_parser

    parser = argparse.ArgumentParser(prog="geoweather")
    add_parser(parser.add_subparsers())
    # --quick's 160 steps: the reconstruct refuses to extract from a field under 3 dB above the mean
    # colour (train.UndertrainedError); measured on a fresh machine (no cached run), 40 steps gave
    # 19.31 dB against a gate of 22.13, 120 steps 22.58, 160 steps 23.98 (1.1 min)
    args = parser.parse_args(["reconstruct", str(ds), "--out", str(run), "--preset", "tiny", "--steps",
                              "160" if ctx.quick else "400", "--seed", "0", "--overwrite", "--mesh-resolution", "128",
                              "--max-faces", "100000", "--quiet"])
    cmd_reconstruct(args)
    return run


def _run_for(ctx: BenchContext) -> tuple[Path, bool]:
    env = os.environ.get(RUN_ENV)
    return (Path(env), True) if env else (_quick_run(ctx), False)


@entry("field-band")
def bench_band(ctx: BenchContext) -> list[BenchResult]:
    """Narrow-band shading of mesh hits against a full volume render with many samples per ray."""
    from ..field.pipeline import render_band, render_rays
    from ..field.render import MarchConfig
    from ..scene.field_scene import load_field_scene

    run, given = _run_for(ctx)
    scene = load_field_scene(run, scene_frame=False)  # the field and its mesh in one frame
    bundle = scene.appearance.bundle
    w, h = (160, 90) if ctx.quick else (320, 180)
    cam = scene.overview_cameras(3, width=w, height=h)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = scene.caster.intersect(o, d)
    idx = np.flatnonzero(hits.hit)
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(idx, size=min(len(idx), 1024 if ctx.quick else 4096), replace=False))
    ot = torch.from_numpy(np.broadcast_to(o, d.shape)[sub].copy())
    dt = torch.from_numpy(d[sub].copy())
    th = torch.from_numpy(hits.t[sub].copy())
    # Reference: the whole ray, no empty-space skipping, steps of 1/16 of the trained minimum.
    fine = MarchConfig(step_min_m=bundle.march.step_min_m / 16, cone_angle=bundle.march.cone_angle / 16, max_samples=1 << 15)
    ref_bundle = type(bundle)(bundle.field, bundle.background, bundle.occupancy, fine)

    def full():
        with torch.no_grad():
            out = []
            for s in range(0, len(ot), 512):
                r = render_rays(ref_bundle, ot[s : s + 512], dt[s : s + 512])
                out.append(r.rgb)
            return torch.cat(out)

    # Time the reference once (it is slow); shading times are for the same rays.
    t0 = time.perf_counter()
    ref = full()
    t_ref = time.perf_counter() - t0
    rows = [BenchResult("field-band/full-volume", t_ref, 0.0, "rgb RMSE (linear)", "itself",
                        {"rays": len(sub), "samples_per_ray": "~%d" % int(np.mean(_ref_samples(ref_bundle, ot[:64], dt[:64])))})]
    # The band the scene shades with (two extraction voxels), over sample counts; then its width.
    half = scene.appearance.band.half_width_m
    run_kind = "given" if given else "box_under_roof (tiny)"

    def band_row(name, half_m, n, fallback=0.0):
        def band():
            with torch.no_grad():
                return render_band(bundle, ot, dt, th, half_width_m=half_m, n_samples=n, fallback_opacity=fallback)

        t, (rgb, acc) = median_time(band, max(1, ctx.repeats // 2))
        err = float(torch.sqrt(((rgb - ref) ** 2).mean()))
        return BenchResult(name, t, err, "rgb RMSE (linear)", "full volume render, fine steps",
                           {"rays": len(sub), "half_width_m": round(half_m, 3), "samples": n, "speedup": t_ref / t,
                            "fallback_opacity": fallback, "rays_rendered_whole": float((acc < fallback).float().mean()),
                            "run": run_kind})

    default_n = scene.appearance.band.n_samples
    rows += [band_row(f"field-band/band_{n}", half, n) for n in (2, 4, 8, 16, 32)]
    rows += [band_row(f"field-band/width_x{k:g}_{default_n}", half * k, default_n) for k in (0.5, 2.0, 4.0)]
    # What the scene shades with: the default band, and whole rays where it is transparent.
    rows.append(band_row(f"field-band/band_{default_n}_fallback", half, default_n, scene.appearance.band.fallback_opacity))
    rows.append(_foggy_frame(scene, ctx))
    return rows


def _ref_samples(bundle, o, d):
    from ..field.render import march

    s, _ = march(o, d, bundle.aabb, bundle.march)
    return torch.bincount(s.ray, minlength=len(o)).float().numpy()


def _foggy_frame(scene, ctx) -> BenchResult:
    """A field-shaded frame in fog at 320x180 (160x90 quick): frames per second."""
    from ..api import prepare
    from ..render.compositor import render_frame
    from ..weather import Fog

    w, h = (160, 90) if ctx.quick else (320, 180)
    cam = scene.overview_cameras(3, width=w, height=h)[1]
    tracer, _ = prepare(scene, [Fog(visibility_m=80.0)], [cam], seed=0)
    t, _ = median_time(lambda: render_frame(tracer, cam), max(1, ctx.repeats // 2))
    return BenchResult(f"field-band/fog_frame_{w}x{h}", t, None, "", "", {"fps": 1.0 / t, "faces": scene.n_faces})


def _mesh_against_field(run: Path, info: dict, ctx: BenchContext) -> list[BenchResult]:
    """What a field-shaded frame shows, against the field itself: on two training and two held-out
    views, the share of pixels where the field is opaque but the mesh hit lies > 0.5 m behind its
    depth (a hole: the band then shades another surface), and the PSNR against the image of the
    mesh+band frame next to the field's full volume render."""
    from .. import api
    from ..conventions import linear_to_srgb
    from ..field import metrics
    from ..field.pipeline import render_camera
    from ..io.dataset import load_dataset
    from ..scene.field_scene import load_field_scene

    from ..field.train import scored_pixels

    ds = load_dataset(info["dataset"], alpha=info.get("alpha", "mask"))  # transparent pixels read as the run read them
    scene = load_field_scene(run, scene_frame=False)  # the field and its mesh in one frame
    bundle = scene.appearance.bundle
    views = {"train": info["train"][-1:] if ctx.quick else [info["train"][0], info["train"][-1]],
             "heldout": info["heldout"][:1] if ctx.quick else info["heldout"][:2]}
    rows = []
    for split, idx in views.items():
        holes, p_vol, p_band = [], [], []
        for i in idx:
            cam = ds.cameras[i]
            vol = render_camera(bundle, cam)
            o, d = cam.rays()
            hit = scene.caster.intersect(o, d.reshape(-1, 3)).t
            solid = np.isfinite(vol["median_depth"].reshape(-1))
            holes.append(float((hit[solid] > vol["median_depth"].reshape(-1)[solid] + 0.5).mean()) if solid.any() else 0.0)
            frame = api.simulate(scene, weather=[], cameras=[cam], resolution=(cam.width, cam.height), n_frames=1)[0]
            truth = linear_to_srgb(ds.images[i])
            keep = (scored_pixels(ds, [i]) or [None])[0]  # as the held-out PSNR: the pixels that show the scene
            keep = np.ones(truth.shape[:2], bool) if keep is None else keep
            p_vol.append(metrics.psnr(linear_to_srgb(vol["rgb"])[keep], truth[keep]))
            p_band.append(metrics.psnr(linear_to_srgb(frame.rgb)[keep], truth[keep]))
        rows.append(BenchResult(f"field-recon/mesh_holes_{split}", 0.0, float(np.mean(holes)),
                                "share of opaque pixels whose mesh hit is > 0.5 m behind the field's depth", "field's median depth",
                                {"views": idx, "per_view": [round(h, 4) for h in holes]}))
        rows.append(BenchResult(f"field-recon/mesh_band_psnr_{split}", 0.0, float(np.mean(p_band)),
                                "dB, mesh+band frame (no weather) vs the image", "dataset images",
                                {"views": idx, "per_view": [round(p, 2) for p in p_band],
                                 "volume_psnr": float(np.mean(p_vol)), "volume_per_view": [round(p, 2) for p in p_vol]}))
    return rows


MESH_OFF_VOXELS = 5.0
"""`field-mesh`: a mesh hit this many extraction voxels off the field's own depth is off its surface."""


def mesh_against_depth(caster, cameras, depths, voxel_m: float, *, off_voxels: float = MESH_OFF_VOXELS) -> dict:
    """Over the pixels where the field is opaque (finite `depths`: ray distances (H, W), one per
    camera), the shares where the mesh (`caster`) misses, lies more than `off_voxels` extraction
    voxels in front of the field's depth, or more than that behind it, and all three together."""
    tot = miss = front = behind = 0
    for cam, t_field in zip(cameras, depths):
        o, d = cam.rays()
        t_mesh = np.asarray(caster.intersect(o, d.reshape(-1, 3)).t, np.float64)
        t_field = np.asarray(t_field, np.float64).reshape(-1)
        solid = np.isfinite(t_field)
        diff = t_mesh[solid] - t_field[solid]
        tot += int(solid.sum())
        miss += int((~np.isfinite(diff)).sum())
        front += int((np.isfinite(diff) & (diff < -off_voxels * voxel_m)).sum())
        behind += int((np.isfinite(diff) & (diff > off_voxels * voxel_m)).sum())
    share = (lambda k: k / tot if tot else 0.0)
    return {"opaque_px": tot, "miss": share(miss), "front": share(front), "behind": share(behind),
            "off": share(miss + front + behind)}


def mesh_misses(caster, cameras, depths) -> dict:
    """Over the pixels with a finite depth (depths: (H, W) per camera, inf: none), how many there
    are and the share where the mesh (`caster`) has no hit at all."""
    tot = miss = 0
    for cam, z in zip(cameras, depths):
        o, d = cam.rays()
        solid = np.isfinite(np.asarray(z).reshape(-1))
        t_mesh = np.asarray(caster.intersect(o, d.reshape(-1, 3)[solid]).t, np.float64)
        tot += int(solid.sum())
        miss += int((~np.isfinite(t_mesh)).sum())
    return {"opaque_px": tot, "miss": miss / tot if tot else 0.0}


@entry("field-mesh")
def bench_mesh(ctx: BenchContext) -> list[BenchResult]:
    """The extracted mesh against the field's own depth (GEOWEATHER_FIELD_RUN: any reconstruct run,
    the fox included): on 4 training views spread over the capture (2 quick), at 135 px on the
    short side (68 quick), the share of field-opaque pixels where the mesh misses (sky shows
    through the subject) or lies more than `MESH_OFF_VOXELS` extraction voxels off its depth."""
    from ..cameras import Camera
    from ..field.cli import OUTER_SAMPLES
    from ..field.extract import outer_depths, spread_order
    from ..field.pipeline import render_median_depth
    from ..field.train import load_run
    from ..io.ply import read_mesh
    from ..rays import RayCaster

    env = os.environ.get(RUN_ENV)
    if not env:
        return [BenchResult("field-mesh/skipped", 0.0, None, "", "", {"why": f"set {RUN_ENV} to a reconstruct run"})]
    run = Path(env)
    bundle, info, _ = load_run(run)
    voxel = float(json.loads((run / "extract.json").read_text())["voxel_m"])
    mesh = read_mesh(run / "mesh.ply")
    train = [Camera(**info["cameras"][i]) for i in info["train"]]
    picks = sorted(spread_order(len(train))[: 2 if ctx.quick else 4])
    side = 68 if ctx.quick else 135
    cams = []
    for i in picks:
        c = train[i]
        s = side / min(c.width, c.height)
        cams.append(c.resized(max(1, round(c.width * s)), max(1, round(c.height * s))))
    t0 = time.perf_counter()
    renders = [render_median_depth(bundle, c, transmittance=True) for c in cams]
    depths = [r[0] for r in renders]
    t_depth = time.perf_counter() - t0
    caster = RayCaster(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64))
    m = mesh_against_depth(caster, cams, depths, voxel)
    extra = {"views": picks, "size": [cams[0].width, cams[0].height], "voxel": voxel, "off_voxels": MESH_OFF_VOXELS,
             "depth_s": round(t_depth, 2), "faces": len(mesh.faces), **{k: round(v, 4) if isinstance(v, float) else v
                                                                      for k, v in m.items()}}
    rows = [BenchResult("field-mesh/miss", 0.0, m["miss"], "share of field-opaque pixels the mesh misses",
                        "the field's median depth", extra),
            BenchResult("field-mesh/off", 0.0, m["off"],
                        f"share of field-opaque pixels the mesh misses or hits > {MESH_OFF_VOXELS:g} voxels off",
                        "the field's median depth", extra)]
    if bundle.has_shell:
        shell = outer_depths(bundle, cams, depths, [r[1] for r in renders], OUTER_SAMPLES)
        s = mesh_misses(caster, cams, shell)
        rows.append(BenchResult("field-mesh/miss_shell", 0.0, s["miss"],
                                "share of the pixels only the outer shell renders opaque (past the box) the mesh misses",
                                f"the shell's median depth ({OUTER_SAMPLES} samples a ray)", {**extra, "shell_px": s["opaque_px"]}))
    return rows


@entry("field-recon")
def bench_recon(ctx: BenchContext) -> list[BenchResult]:
    """Held-out PSNR against training time, Chamfer-L1 and road-plane tilt of a given street run."""
    from ..conventions import LABELS
    from ..field import metrics
    from ..field.train import read_run_info
    from ..rays import RayCaster
    from ..scene.sources import mesh_scene

    env = os.environ.get(RUN_ENV)
    if not env:
        return [BenchResult("field-recon/skipped", 0.0, None, "", "", {"why": f"set {RUN_ENV} to a reconstruct run"})]
    run = Path(env)
    info = read_run_info(run)
    rows = []
    curve = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        h = json.loads(line)
        if "psnr_heldout" in h:
            curve[f"{h['train_s'] / 60:.1f}min"] = round(h["psnr_heldout"], 2)
    last = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()][-1]
    phases = {}
    if (run / "reconstruct.json").exists():  # the last session's setup / training / evaluation / extraction seconds
        rep = json.loads((run / "reconstruct.json").read_text())
        phases = {k: rep.get(k) for k in ("setup_s", "train_s", "eval_s", "extract_s", "budget_minutes")}
    rows.append(BenchResult("field-recon/psnr_heldout", last["train_s"], last.get("psnr_heldout"), "dB, sRGB, held-out views",
                            "dataset images", {"steps": last["step"], "psnr_vs_minutes": curve, **phases}))
    gt_path = Path(info["dataset"]) / "mesh.ply"
    if not gt_path.exists():
        rows.append(BenchResult("field-recon/chamfer", 0.0, None, "", "", {"why": f"{gt_path} missing"}))
        return rows
    gt = mesh_scene(gt_path)
    rec = mesh_scene(run / "mesh.ply")
    from ..cameras import Camera

    cams = [Camera(**info["cameras"][i]) for i in info["train"]]
    rng = np.random.default_rng(0)
    n = 50_000 if ctx.quick else 300_000
    t0 = time.perf_counter()
    gt_pts, _ = metrics.sample_surface(gt.vertices, gt.faces, n, rng)
    seen = metrics.visible_points(gt_pts.astype(np.float32), RayCaster(gt.vertices, gt.faces), cams)
    rec_pts, _ = metrics.sample_surface(rec.vertices, rec.faces, n, rng)
    lo, hi = np.asarray(info["aabb"])
    inside = ((gt_pts >= lo) & (gt_pts <= hi)).all(1)
    c_seen = metrics.chamfer_to_surfaces((rec.vertices, rec.faces), rec_pts, (gt.vertices, gt.faces), gt_pts[seen & inside])
    c_all = metrics.chamfer_to_surfaces((rec.vertices, rec.faces), rec_pts, (gt.vertices, gt.faces), gt_pts)
    c_pts = metrics.chamfer(rec_pts, gt_pts[seen & inside])
    t_c = time.perf_counter() - t0
    rows.append(BenchResult("field-recon/chamfer_seen", t_c, c_seen.l1, "Chamfer-L1 (m), point to triangle, vs GT surface seen by a training view",
                            "dataset mesh.ply", {"accuracy_m": c_seen.accuracy, "completeness_m": c_seen.completeness,
                                                 "median_acc_m": c_seen.accuracy_median, "median_comp_m": c_seen.completeness_median,
                                                 "gt_seen_fraction": float(seen.mean()),
                                                 "point_to_point_l1_m": c_pts.l1, "points": n}))
    rows.append(BenchResult("field-recon/chamfer_all", t_c, c_all.l1, "Chamfer-L1 (m), point to triangle, vs the whole GT mesh",
                            "dataset mesh.ply", {"accuracy_m": c_all.accuracy, "completeness_m": c_all.completeness}))
    rows += _mesh_against_field(run, info, ctx)
    road = LABELS["road"]
    gt_road = gt.vertices[gt.faces[gt.face_labels == road].reshape(-1)]
    rec_road = rec.vertices[rec.faces[rec.face_labels == road].reshape(-1)]
    if len(rec_road) >= 3:
        n_gt, _ = metrics.fit_plane(gt_road)
        n_rec, _ = metrics.fit_plane(rec_road)
        rows.append(BenchResult("field-recon/road_plane", 0.0, metrics.angle_deg(n_gt, n_rec), "degrees between plane normals",
                                "plane fit to GT road faces", {"rec_road_faces": int((rec.face_labels == road).sum())}))
    return rows


CAPTURE_ENV = "GEOWEATHER_CAPTURE"
EVAL_RAYS = 4096
"""Held-out pixels of each PSNR point of the capture bench (the same draw every time)."""


@entry("field-capture")
def bench_capture(ctx: BenchContext) -> list[BenchResult]:
    """Training steps on a real capture without depth (GEOWEATHER_CAPTURE: a transforms.json
    folder, e.g. the fox): seconds per step, samples per ray and rays per step, occupied share of
    the grid, with the occupancy scheme of the cpu preset (coarse level, training samples as
    measurements, sample budget, early-termination pre-pass) and without it, interleaved in one
    process from the same start; and the voxel-grid field (`--model grid`) beside them: rays per
    second of training steps (`rays_per_s`), same rays, same machine, steps interleaved. Held-out
    PSNR of the hash and grid fields against training time (`*_psnr`) and against steps
    (`*_psnr_steps`: what a loaded machine does not change)."""
    from dataclasses import replace

    from ..field.train import PRESETS, with_model
    from ..io.dataset import load_dataset

    path = os.environ.get(CAPTURE_ENV)
    if not path:
        return [BenchResult("field-capture/skipped", 0.0, None, "", "", {"why": f"set {CAPTURE_ENV} to a capture folder"})]
    ds = load_dataset(path, downscale="auto")
    cpu = PRESETS["cpu"]
    schemes = {
        "preset": cpu,
        # Before: no coarse level, observations only raise cells, every ray's samples, no pre-pass.
        "without": replace(cpu, occupancy=replace(cpu.occupancy, coarse_block=1, observe_decay=1.0), samples_per_batch=None,
                           early_stop=0.0),
        "grid": with_model(cpu, "grid"),
    }
    n = 4 if ctx.quick else 48
    runs = {k: _CaptureSteps(ds, cfg, planned=n) for k, cfg in schemes.items()}
    rows = []
    every = max(1, n // 6)
    for step in range(n):
        for k, r in runs.items():
            if k == "without" and step >= (2 if ctx.quick else 6):
                continue  # hundreds of seconds a step: a few measure it
            r.step()
            if k != "without" and ((step + 1) % every == 0 or step == n - 1):
                r.evaluate()
    # Held-out PSNR at equal training time (the shorter of the hash and grid runs' times), and at
    # equal steps (both ran n): the time depends on the machine's load, the steps do not.
    common = min(sum(runs["preset"].times), sum(runs["grid"].times))
    for k in ("preset", "grid"):
        rows.append(BenchResult(f"field-capture/{k}_psnr", common, psnr_at(runs[k].curve, common), "held-out PSNR, dB (higher is better)",
                                "the held-out views' pixels, after the time of training steps both fields had",
                                {"curve_s_db": runs[k].curve, "common_s": round(common, 1), "eval_rays": EVAL_RAYS}))
        rows.append(BenchResult(f"field-capture/{k}_psnr_steps", float(sum(runs[k].times)), psnr_at(runs[k].curve_steps, float(n)),
                                "held-out PSNR, dB (higher is better), after n steps",
                                "the held-out views' pixels, after the same number of training steps (time: their training seconds)",
                                {"curve_step_db": runs[k].curve_steps, "steps": n, "eval_rays": EVAL_RAYS,
                                 "pruned_from": runs[k].pruned_from,
                                 "samples_per_step": round(float(np.mean([h["samples_per_ray"] * h["rays"] for h in runs[k].log])), 1)}))
    for k, r in runs.items():
        rays = [h["rays"] / t for h, t in zip(r.log, r.times)]
        rows.append(BenchResult(f"field-capture/{k}", float(np.median(r.times[1:] or r.times)), None, "", "",
                                {"steps": len(r.times), "rays_per_s": round(float(np.median(rays[1:] or rays)), 1),
                                 "color_mse_last": r.log[-1]["color"], "samples_per_ray_last": r.log[-1]["samples_per_ray"],
                                 "rays_last": r.log[-1]["rays"], "occupied_last": r.occupied[-1],
                                 "seconds_per_step": [round(t, 2) for t in r.times],
                                 "samples_per_ray": [round(h["samples_per_ray"], 1) for h in r.log],
                                 "grid": list(r.bundle.occupancy.resolution), "capture": path}))
    return rows


class _CaptureSteps:
    """Training steps of the cpu loop (occupancy updates, budget, pre-pass) on a dataset, one at a
    time; `planned` steps in all, which decide a voxel field's pruning as `reconstruct --steps`
    does (`train.prune_due`)."""

    def __init__(self, ds, config, *, planned: int):
        from dataclasses import replace

        from ..field.carve import carve_under, carve_unseen
        from ..field.train import (build_bundle, field_box, heldout_scene_rays, make_optimizer, near_camera_support, ray_bank,
                                   split_indices, warm_up)

        train_idx, held_idx = split_indices(ds, config.holdout_every)
        aabb, march, support = field_box(ds, train_idx, config)
        self.config = replace(config, march=march)
        # the pixels that show the scene, as training's held-out PSNR takes them (a mask's, not an
        # RGBA image's transparent ones)
        self.heldout = heldout_scene_rays(ds, held_idx, EVAL_RAYS, seed=0)
        self.curve = []  # (training seconds, held-out PSNR)
        self.curve_steps = []  # (steps, held-out PSNR): the same points against steps
        self.bundle = build_bundle(self.config, aabb, len(train_idx))
        carve_unseen(self.bundle.occupancy, [ds.cameras[i] for i in train_idx])
        if support is not None:  # as training's setup does (`support_box`)
            carve_under(self.bundle.occupancy, support.plane.normal, support.plane.offset, support.distance)
        self.bank = ray_bank(ds, train_idx, "cpu")
        self.opt = make_optimizer(self.bundle, config)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.support = near_camera_support(self.config, [ds.cameras[i] for i in train_idx], aabb)
        warm_up(self.bundle, self.bank, self.config, support=self.support)
        self.n, self.prepass, self.times, self.log, self.occupied = 0, False, [], [], []
        self.planned, self.pruned_from = int(planned), None

    def step(self) -> None:
        from ..field.train import batch_loss, occupancy_due, update_occupancy, upsample_due

        c, t0 = self.config, time.perf_counter()
        if upsample_due(self.bundle, self.opt, self.n) or occupancy_due(self.n, c.occupancy_every):
            if update_occupancy(self.bundle, c, self.n, self.gen, done=self.n / max(self.planned, 1), ends=self.planned,
                                started=self.pruned_from is not None) and self.pruned_from is None:
                self.pruned_from = self.n
        idx = torch.randint(0, len(self.bank), (c.rays_per_batch,), generator=self.gen)
        loss, terms = batch_loss(self.bundle, self.bank.batch(idx), c, self.gen, prepass=self.prepass, support=self.support)
        self.prepass = c.early_stop > 0 and terms["behind"] >= c.early_stop_share
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.n += 1
        self.times.append(time.perf_counter() - t0)
        self.log.append(terms)
        self.occupied.append(float(self.bundle.occupancy.mask.float().mean()))

    def evaluate(self) -> None:
        """Held-out PSNR now (not timed into the steps), appended to `curve` at the training time."""
        from ..field.evaluate import score

        if len(self.heldout):
            db = round(score(self.bundle, self.heldout)[0], 3)
            self.curve.append((round(float(sum(self.times)), 2), db))
            self.curve_steps.append((float(self.n), db))


def psnr_at(curve: list[tuple[float, float]], t: float) -> float | None:
    """Held-out PSNR of a (seconds, PSNR) curve at time t: linear between its points, the last
    point's beyond it; None before its first point."""
    if not curve or t < curve[0][0]:
        return None
    ts, ps = zip(*curve)
    return float(np.interp(t, ts, ps))

