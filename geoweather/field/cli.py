"""`geoweather reconstruct DATASET --out RUN`: train a field, then extract its mesh and points.

The run folder resumes where it stopped (the last checkpoint) unless --overwrite; it ends with
mesh.ply (labelled faces), points.ply (surface points with normals and colours) and
extract.json, and `gw.load_scene(RUN)` then gives a field-shaded Scene.
"""
from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

from ..config import ConfigError


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from ..io.atomic import atomic_write_bytes, atomic_write_text
    from ..conventions import to_uint8_srgb
    from ..io.ply import labelled_mesh_bytes, labelled_points_bytes
    from .extract import ExtractConfig, extract_mesh, surface_points
    from .train import PRESETS, RUN_MARKER, load_run, train

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        if args.overwrite:
            if not (out / RUN_MARKER).exists():
                raise ConfigError(f"{out}: exists and is not a reconstruct run; refusing to replace it")
            shutil.rmtree(out)
        elif not (out / RUN_MARKER).exists():
            raise ConfigError(f"{out}: exists and is not a reconstruct run (use another --out)")
    if args.preset not in PRESETS:
        raise ConfigError(f"--preset: one of {', '.join(PRESETS)}, got {args.preset!r}")
    config = PRESETS[args.preset]
    changes = {}
    if args.minutes is not None:
        changes["max_minutes"] = float(args.minutes)
    if args.seed is not None:
        changes["seed"] = int(args.seed)
    if args.device is not None:
        changes["device"] = args.device
    config = replace(config, **changes)
    if not args.extract_only:
        from ..io.dataset import load_dataset, parse_downscale

        dataset = load_dataset(args.dataset, downscale=parse_downscale(args.downscale))
        result = train(dataset, out, config, steps=args.steps, progress=not args.quiet)
        psnr = "-" if result.psnr_heldout is None else f"{result.psnr_heldout:.2f} dB"
        print(f"trained {result.step} steps in {result.train_seconds / 60:.1f} min; held-out PSNR {psnr}")
    from ..cameras import Camera

    bundle, info, _ = load_run(out)
    ecfg = ExtractConfig(method=args.extract_method, max_resolution=args.mesh_resolution, max_faces=args.max_faces)
    cameras = [Camera(**info["cameras"][i]) for i in info["train"]] if "cameras" in info else None
    mesh, stats = extract_mesh(bundle, ecfg, cameras=cameras)
    if len(mesh.faces) == 0:
        raise ConfigError(f"{out}: no surface extracted ({stats['method']}: the field is nowhere opaque enough; train longer?)")
    atomic_write_bytes(out / "mesh.ply", labelled_mesh_bytes(mesh.vertices, mesh.faces, mesh.face_labels))
    pts = surface_points(bundle.field, mesh, ecfg.n_points, inset_m=0.5 * stats["voxel_m"])
    srgb8 = to_uint8_srgb(pts.colors.reshape(-1, 1, 3)).reshape(-1, 3)
    atomic_write_bytes(out / "points.ply", labelled_points_bytes(pts.points, pts.normals, srgb8, pts.labels))
    atomic_write_text(out / "extract.json", json.dumps(stats, indent=1))
    print(f"wrote {out}: mesh.ply ({stats['faces']} faces), points.ply ({len(pts.points)} points)")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("reconstruct", help="train a radiance field on posed images and extract its mesh")
    p.add_argument("dataset", help="transforms.json (or its folder) or a COLMAP folder")
    p.add_argument("--out", required=True, help="run folder (resumed if it holds a run)")
    p.add_argument("--preset", default="cpu", help="cpu (default, 2 cores), gpu (larger), tiny (tests)")
    p.add_argument("--steps", type=int, help="optimiser steps [default: the preset's]")
    p.add_argument("--minutes", type=float, help="stop after this much training time")
    p.add_argument("--downscale", default="auto", metavar="N|auto",
                   help="shrink the images by a whole factor N; auto (default): the longest side <= 1600 px")
    p.add_argument("--seed", type=int)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p.add_argument("--overwrite", action="store_true", help="start over, replacing the run folder")
    p.add_argument("--extract-only", action="store_true", help="only (re-)extract the mesh of a trained run")
    p.add_argument("--extract-method", choices=["tsdf", "density"], default="tsdf",
                   help="tsdf: fuse the depth the field renders at the training views (default); density: an iso-level")
    p.add_argument("--mesh-resolution", type=int, default=512, help="voxels along the box's longest side")
    p.add_argument("--max-faces", type=int, default=300_000, help="triangle budget of mesh.ply")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reconstruct)
