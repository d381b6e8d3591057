"""`geoweather reconstruct DATASET --out RUN`: train a field, then extract its mesh and points.

The run folder resumes where it stopped (the last checkpoint) unless --overwrite; it ends with
mesh.ply (labelled faces), points.ply (surface points with normals and colours) and
extract.json, and `gw.load_scene(RUN)` then gives a field-shaded Scene.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from ..config import ConfigError


def _check_args(args: argparse.Namespace, out: Path):
    """Every flag checked before any work (one line each); -> the extraction config."""
    import math

    from .extract import ExtractConfig
    from .train import PRESETS

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if args.preset not in PRESETS:
        raise ConfigError(f"--preset: one of {', '.join(PRESETS)}, got {args.preset!r}")
    if args.minutes is not None and not (math.isfinite(args.minutes) and args.minutes > 0):
        raise ConfigError(f"--minutes: must be a positive number of minutes, got {args.minutes}")
    if args.steps is not None and args.steps < 1:
        raise ConfigError(f"--steps: must be >= 1, got {args.steps}")
    near = getattr(args, "near_camera", None)
    if near is not None and not (math.isfinite(near) and near >= 0):
        raise ConfigError(f"--near-camera: must be a weight >= 0, got {near}")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:  # torch and numpy raised ValueError tracebacks
        raise ConfigError(f"--seed: must be in 0..{2**32 - 1}, got {args.seed}")
    args.resume = getattr(args, "resume", False)  # a Namespace built by hand (the bench) may lack it
    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite: choose one")
    res = getattr(args, "extract_resolution", None)
    if res is not None:
        parts = res.lower().split("x")
        if len(parts) != 2 or not all(p.isdigit() and int(p) >= 1 for p in parts):
            raise ConfigError(f"--extract-resolution: WIDTHxHEIGHT in pixels (e.g. 320x180), got {res!r}")
        res = (int(parts[0]), int(parts[1]))
    views, seconds = getattr(args, "extract_views", None), getattr(args, "extract_seconds", None)
    min_views = getattr(args, "extract_min_views", None)
    if views is not None and views < 1:
        raise ConfigError(f"--extract-views: must be >= 1, got {views}")
    if min_views is not None and min_views < 1:
        raise ConfigError(f"--extract-min-views: must be >= 1, got {min_views}")
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"--extract-seconds: must be a positive number of seconds, got {seconds}")
    more = {} if min_views is None else {"min_views": min_views}
    votes = getattr(args, "extract_floater_votes", None)
    if votes is not None:
        more["floater_vote_voxels"] = floater_votes_arg(votes)
    if getattr(args, "extract_outer", False):
        more["outer_samples"] = OUTER_SAMPLES
    sheets = getattr(args, "extract_sheet_support", None)
    if sheets is not None:
        more["sheet_support_share"] = sheets  # checked by ExtractConfig, whose message names the flag
    return ExtractConfig(method=args.extract_method, max_resolution=args.mesh_resolution, max_faces=args.max_faces,
                         views=views, resolution=res, max_seconds=seconds, **more)


def floater_votes_arg(text: str) -> float | None:
    """--extract-floater-votes: VOXELS (a positive number) or none (size alone)."""
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"--extract-floater-votes: a positive number of voxels or none, got {text!r}")
    return value


EXTRACT_SHARE = 0.05
"""Without --extract-seconds, the depth renders and fusion of the TSDF extraction stop at this
share of the training budget (the meshing and cleaning after them take the rest of the 10 % the
extraction is given, `EXTRACT_OVERALL`: on the loaded 15-minute fox, 69 s of depth renders at 7 %
and 37 s after)."""


EXTRACT_OVERALL = 2.0
"""The whole extraction (depth renders and fusion, then marching cubes, cleaning, decimation,
labels and the surface points) is given this many times its --extract-seconds: past it, a warning
line with the time of each phase (the renders and fusion stop at --extract-seconds themselves,
except to fuse extract.min_views views)."""


RUN_FILES = ("checkpoint.pt", "metrics.jsonl", "mesh.ply", "points.ply", "extract.json", "reconstruct.json")
"""What a reconstruct run writes besides its marker (train.RUN_MARKER, removed last)."""


def _remove_run_files(out: Path) -> None:
    """--overwrite: delete only the run's own files (and their temporary `.NAME.*.partial`); a
    file of the user's in the folder survives it (it went with the whole folder before)."""
    import re

    from .train import RUN_MARKER

    own = set(RUN_FILES)
    temp = re.compile(r"^\.(" + "|".join(re.escape(n) for n in (*RUN_FILES, RUN_MARKER)) + r")\..*\.partial$")
    for q in out.iterdir():
        if q.is_file() and (q.name in own or temp.match(q.name)):
            q.unlink()
    (out / RUN_MARKER).unlink(missing_ok=True)


def cmd_reconstruct(args: argparse.Namespace) -> int:
    import time

    from ..conventions import to_uint8_srgb
    from ..io.atomic import atomic_write_bytes, atomic_write_text
    from ..io.ply import labelled_mesh_bytes, labelled_points_bytes
    from .checkpoint import CHECKPOINT_NAME
    from .extract import extract_mesh, surface_points
    from .train import (PRESETS, REPORT_NAME, RUN_MARKER, load_run, read_run_info, require_trained, run_config,
                        run_has_metric_depth, run_has_semantics, train, with_model)

    out = Path(args.out)
    ecfg = _check_args(args, out)
    is_run = (out / RUN_MARKER).exists()
    if out.exists() and any(out.iterdir()):
        if args.overwrite:
            if not is_run:
                raise ConfigError(f"{out}: exists and is not a reconstruct run; refusing to replace it")
            _remove_run_files(out)
            is_run = False
        elif not is_run:
            raise ConfigError(f"{out}: exists and is not a reconstruct run (use another --out)")
    has_checkpoint = is_run and (out / CHECKPOINT_NAME).exists()
    if args.resume and not has_checkpoint and not args.extract_only:
        raise ConfigError(f"{out}: no run to resume (no {CHECKPOINT_NAME}); leave out --resume to start one")
    if has_checkpoint and not args.resume and not args.extract_only and args.minutes is not None:
        stored = run_config(read_run_info(out), out).max_minutes
        if stored is None or abs(stored - args.minutes) > 1e-9:
            had = "no time budget" if stored is None else f"a budget of {stored:g} min"
            raise ConfigError(f"{out}: holds a run with {had}; --resume --minutes {args.minutes:g} trains it "
                              f"{args.minutes:g} minutes more, --overwrite starts over")
    model = getattr(args, "model", None)
    if has_checkpoint and model is not None and run_config(read_run_info(out), out).field_model != model:
        raise ConfigError(f"{out}: holds a run of the {run_config(read_run_info(out), out).field_model!r} field; "
                          f"--model {model} needs another --out (or --overwrite)")
    if has_checkpoint and getattr(args, "support_box", False) and not run_config(read_run_info(out), out).support_box:
        raise ConfigError(f"{out}: holds a run whose box was set without --support-box (the box is fixed when a "
                          f"run starts); --support-box needs another --out (or --overwrite)")
    config = PRESETS[args.preset] if model is None else with_model(PRESETS[args.preset], model)
    changes = {}
    if args.minutes is not None:
        changes["max_minutes"] = float(args.minutes)
        if args.steps is None:
            changes["steps"] = None  # the budget decides how many
    if args.seed is not None:
        changes["seed"] = int(args.seed)
    if args.device is not None:
        changes["device"] = args.device
    if getattr(args, "support_box", False):
        changes["support_box"] = True
    config = replace(config, **changes)
    log = None if args.quiet else print
    report = {}
    if not args.extract_only:
        from ..io.dataset import load_dataset, parse_downscale

        t_load = time.perf_counter()
        stored = read_run_info(out).get("downscale") if has_checkpoint else None
        downscale = parse_downscale(args.downscale if args.downscale is not None else stored if stored is not None else "auto")
        def refused(got) -> ConfigError:
            return ConfigError(f"{out}: trained on images downscaled {stored}x; --downscale {args.downscale} gives "
                               f"{got}x; leave --downscale out to go on at {stored}x, or --overwrite")

        if stored is not None and downscale not in ("auto", stored):  # refused before any image is decoded
            raise refused(downscale)
        # A run written before F18 records no alpha: its transforms.json RGBA pixels were masks (its
        # COLMAP ones were trained as colour, which no mode repeats), so it goes on with "mask"
        # unless told, and nothing is refused; `train` then records the mode it went on with.
        stored_alpha = read_run_info(out).get("alpha") if has_checkpoint else None
        alpha = args.alpha or stored_alpha or "mask"
        if stored_alpha is not None and alpha != stored_alpha:
            raise ConfigError(f"{out}: trained with --alpha {stored_alpha}; leave --alpha out to go on with it, or --overwrite")

        def check_factor(factor: int) -> None:  # "auto" resolved from the first image's header, before decoding
            if stored is not None and factor != stored:
                raise refused(factor)

        dataset = load_dataset(args.dataset, downscale=downscale, alpha=alpha, check_factor=check_factor)
        near = getattr(args, "near_camera", None)
        result = train(dataset, out, config, steps=args.steps, progress=not args.quiet, log=log,
                       extend_minutes=args.minutes if args.resume else None, setup_started=t_load,
                       loss_changes=None if near is None else {"near_camera": near})
        psnr = "-" if result.psnr_heldout is None else f"{result.psnr_heldout:.2f} dB"
        print(f"trained {result.step} steps in {result.train_seconds / 60:.1f} min (setup {result.setup_seconds:.1f} s, "
              f"held-out evaluation {result.eval_seconds:.1f} s); held-out PSNR {psnr}")
        require_trained(out, result.step, run_config(read_run_info(out), out), history=result.history, dataset=args.dataset)
        report = json.loads((out / REPORT_NAME).read_text())
    from ..cameras import Camera

    t0 = time.perf_counter()
    bundle, info, ckpt = load_run(out)
    require_trained(out, int(ckpt["step"]), run_config(info, out), history=ckpt.get("history", []), dataset=args.dataset)
    cameras = [Camera(**info["cameras"][i]) for i in info["train"]] if "cameras" in info else None
    budget = run_config(info, out).max_minutes
    if ecfg.max_seconds is None and budget is not None:
        ecfg = replace(ecfg, max_seconds=EXTRACT_SHARE * 60.0 * budget)
    metric = run_has_metric_depth(info)
    mesh, stats = extract_mesh(bundle, ecfg, cameras=cameras, progress=not args.quiet,
                               metres_per_unit=1.0 if metric else None, semantics=run_has_semantics(info))
    if metric:
        stats["metres_per_unit"]["how"] = "metric depth: the field trained on the dataset's depth in metres"
    if len(mesh.faces) == 0:
        raise ConfigError(f"{out}: no surface extracted ({stats['method']}: the field is nowhere opaque enough; "
                          f"train longer with --resume --minutes M)")
    atomic_write_bytes(out / "mesh.ply", labelled_mesh_bytes(mesh.vertices, mesh.faces, mesh.face_labels))
    t_pts = time.perf_counter()
    pts = surface_points(bundle.field, mesh, ecfg.n_points, inset_m=0.5 * stats["voxel_m"])
    stats["seconds_points"] = round(time.perf_counter() - t_pts, 3)
    srgb8 = to_uint8_srgb(pts.colors.reshape(-1, 1, 3)).reshape(-1, 3)
    atomic_write_bytes(out / "points.ply", labelled_points_bytes(pts.points, pts.normals, srgb8, pts.labels))
    stats["seconds"] = round(time.perf_counter() - t0, 3)
    if ecfg.max_seconds is not None and stats["seconds"] > EXTRACT_OVERALL * ecfg.max_seconds:
        stats.setdefault("warnings", []).append(
            f"extraction took {stats['seconds']:.1f} s, past the {EXTRACT_OVERALL * ecfg.max_seconds:.1f} s it is given "
            f"({EXTRACT_OVERALL:g} x --extract-seconds): {extract_phases(stats)}")
    for w in stats.get("warnings", []):
        print(f"geoweather: warning: {w}", file=sys.stderr, flush=True)
    atomic_write_text(out / "extract.json", json.dumps(stats, indent=1))
    if report:
        report["extract_s"] = stats["seconds"]
        atomic_write_text(out / REPORT_NAME, json.dumps(report, indent=1))
    views = f", depth of {stats['views_fused']} of {stats['views_planned']} views at {stats['depth_size'][0]}x{stats['depth_size'][1]}" \
        if "views_fused" in stats else ""
    print(f"wrote {out}: mesh.ply ({stats['faces']} faces), points.ply ({len(pts.points)} points); extraction {stats['seconds']:.1f} s{views}")
    print(f"extraction: {extract_phases(stats)}")
    return 0


OUTER_SAMPLES = 32
"""--extract-outer: the outer shell's depth samples a ray (`ExtractConfig.outer_samples`)."""
PHASES = (("seconds_depth", "depth renders"), ("seconds_fuse", "fusion"), ("seconds_mc", "marching cubes"),
          ("seconds_sheets", "near-camera sheets"), ("seconds_votes", "floater votes"), ("seconds_outer_depth", "outer shell depth"),
          ("seconds_outer_fuse", "outer shell fusion"), ("seconds_clean", "cleaning"), ("seconds_decimate", "decimation"), ("seconds_label", "labels"),
          ("seconds_points", "surface points"))


def extract_phases(stats: dict) -> str:
    """'depth renders 12.1 s, fusion 3.0 s, ...' from an extraction's stats (the phases it has)."""
    return ", ".join(f"{name} {stats[k]:.1f} s" for k, name in PHASES if k in stats)


def add_parser(sub) -> None:
    p = sub.add_parser("reconstruct", help="train a radiance field on posed images and extract its mesh")
    p.add_argument("dataset", help="transforms.json (or its folder) or a COLMAP folder")
    p.add_argument("--out", required=True, help="run folder (resumed if it holds a run)")
    p.add_argument("--preset", default="cpu", help="cpu (default, 2 cores: finest hash level and march step at box/512, "
                        "for budgets of minutes), cpu-fine (the same at box/2048, the cpu preset before session 15), "
                        "gpu (larger), tiny (tests)")
    p.add_argument("--model", choices=["hash", "grid"],
                   help="the field: grid (explicit voxel grid, coarse to fine) or hash (hash grid + MLPs) [default: the preset's]")
    p.add_argument("--steps", type=int, help="optimiser steps [default: the preset's]")
    p.add_argument("--minutes", type=float,
                   help="the training budget in minutes (setup, evaluation and extraction are timed apart); "
                        "with --resume: this many minutes more")
    p.add_argument("--resume", action="store_true", help="continue the run in --out (with --minutes: extend its budget)")
    p.add_argument("--downscale", default=None, metavar="N|auto",
                   help="shrink the images by a whole factor N; auto (default): the longest side <= 1600 px; "
                        "with --resume: the run's own factor")
    p.add_argument("--near-camera", type=float, metavar="WEIGHT",
                   help="weight of the near-camera term (losses.near_camera): the weight rendered where few training "
                        "frustums reach, near a camera (sheets in front of the subject); with --resume: from here on "
                        "[default: the run's, off]")
    p.add_argument("--alpha", choices=["empty", "mask"], default=None,
                   help="RGBA images' transparent pixels: mask (default): left out of training; empty (opt-in, F18): "
                        "empty space the field is trained to leave empty; with --resume: the run's own")
    p.add_argument("--support-box", action="store_true",
                   help="grow the field's box to hold the support the cameras look down at in the dataset's own "
                        "points (a COLMAP model's points3D): a table top's flood stands on its faces (train.support_box)")
    p.add_argument("--seed", type=int)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p.add_argument("--overwrite", action="store_true", help="start over, replacing the run folder")
    p.add_argument("--extract-only", action="store_true", help="only (re-)extract the mesh of a trained run")
    p.add_argument("--extract-method", choices=["tsdf", "density"], default="tsdf",
                   help="tsdf: fuse the depth the field renders at the training views (default); density: an iso-level")
    p.add_argument("--mesh-resolution", type=int, default=512, help="voxels along the box's longest side")
    p.add_argument("--extract-views", type=int, metavar="N",
                   help="tsdf: fuse at most N training views, spread over the capture [default: all that fit the time]")
    p.add_argument("--extract-resolution", metavar="WxH", help="tsdf: render each view's depth within WxH pixels")
    p.add_argument("--extract-seconds", type=float, metavar="S",
                   help=f"tsdf: stop the depth renders and fusion after S seconds, but for --extract-min-views "
                        f"[default: {100 * EXTRACT_SHARE:g} %% of the training budget]")
    p.add_argument("--extract-min-views", type=int, metavar="N",
                   help="tsdf: fuse at least N views even past --extract-seconds (rendered smaller to fit, down to "
                        "extract.min_side_px a side; the log says by how much it overran) [default: extract.min_views]")
    p.add_argument("--extract-floater-votes", metavar="VOXELS|none",
                   help="tsdf: keep a small part the fused views meet within VOXELS of the field's depth more often "
                        "than in front of it; none: remove small parts by size alone [default: extract.floater_vote_voxels]")
    p.add_argument("--extract-outer", action="store_true",
                   help="tsdf: also mesh what only the outer shell renders past the box (a wall behind the subject), "
                        f"its depth at {OUTER_SAMPLES} samples a ray (extract.outer_samples) [default: the box's surface only]")
    p.add_argument("--extract-sheet-support", type=float, metavar="SHARE",
                   help="tsdf: remove faces near a camera that fewer than SHARE of the fused views render at their depth where, "
                        "along those views' rays, a surface rendered by extract.sheet_behind_ratio (2) times as many "
                        "views lies behind them: sheets in front of the surface [default: none removed]")
    p.add_argument("--max-faces", type=int, default=300_000, help="triangle budget of mesh.ply")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reconstruct)
