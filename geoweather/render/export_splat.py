"""The weathered scene as a 3D Gaussian Splat (`geoweather simulate --export-splat PATH`).

What is written, in the standard INRIA layout (`io.splat.write_splat`) and in the source file's
own frame (the inverse of the scene frame, so it lines up with the capture's cameras.json in a
viewer: SuperSplat, the INRIA viewer, nerfstudio's):
* the scene's own Gaussians, exactly as loaded (the similarity undone: means, scales, rotations;
  SH untouched, it was fitted in that frame);
* every prepared weather's geometry (`WeatherLayer.geometry()`: the snow cover) as flat discs on
  its surface, `spacing_m` apart, each in the geometry's own albedo at its point (snow: white);
* the flood's water as discs on its mean level, where water stands over the scene's ground, in
  the water's colour at WATER_OPACITY.
A splat holds view-dependent colour only as SH fitted to images, so what the frames add by
tracing (the water's Fresnel reflection and refraction, fog, falling rain and snow, shadows on
the snow) is not in the export: it is the weathered geometry and its albedo. Snow a frame paints
onto surfaces too small or far for cover geometry (`Snow`'s painting) is not exported either.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..config import ConfigError, check_positive
from ..conventions import linear_to_srgb
from ..geometry.sampling import face_areas, sample_faces
from ..geometry.scene_frame import SceneFrame
from ..io.splat import SH_C0, SplatData, write_splat
from ..physics.vec import frame_quats
from ..raster.splats import quat_multiply, rotmat_to_quat
from ..rays import Hits
from ..weather.flood.flood import FloodLayer

EXPORT_SPACING_M = 0.05
"""Distance between the discs laid on weather geometry (snow cover), metres."""
WATER_SPACING_M = 0.2
"""... and on the water's level (flat and of one colour: coarser does not show)."""
TANGENT_SIGMA_SPACING = 0.75
"""A disc's two in-plane standard deviations, in units of the spacing: random placement at this
overlap leaves no see-through gaps at DISC_OPACITY (data_gen's splats of the street use the same)."""
NORMAL_SIGMA_SPACING = 0.05
"""... and its thickness along the normal."""
DISC_OPACITY = 0.95
WATER_OPACITY = 0.9
MAX_EXPORT_GAUSSIANS = 20_000_000
"""Weather discs beyond this many are laid coarser (and it is said on stderr)."""
_OPACITY_CLIP = 1e-6


def export_weathered_splat(tracer, path: str | Path, *, spacing_m: float = EXPORT_SPACING_M, seed: int = 0) -> dict:
    """Write the scene of `tracer` (a splat scene) with its prepared weather as a 3DGS .ply
    (atomically) -> a record of what was written, for the manifest."""
    from ..scene.splat_scene import SplatAppearance

    check_positive("export_splat.spacing_m", spacing_m)
    scene = tracer.scene
    if not isinstance(scene.appearance, SplatAppearance):
        raise ConfigError(f"export_splat: {scene.name} is not a 3D Gaussian splat scene; --export-splat writes a splat's "
                          "Gaussians with the weather added (load a 3DGS .ply)")
    rng = np.random.default_rng([int(seed), 0x5B1A7])
    frame = scene.frame
    model = scene.appearance.model
    k = model.sh.shape[1]
    parts = {"scene": model_to_source(model, frame)}
    for layer in tracer.layers:
        for g in layer.geometry():
            parts[g.name] = geometry_discs(g, spacing_m, rng=rng, frame=frame, sh_k=k)
        if isinstance(layer, FloodLayer):
            parts[layer.name] = water_discs(layer, scene, WATER_SPACING_M, rng=rng, frame=frame, sh_k=k)
    data = SplatData(**{f: np.concatenate([getattr(p, f) for p in parts.values()]) for f in
                        ("means", "sh", "opacity_logit", "log_scales", "quats")})
    out = write_splat(Path(path), data) or Path(path)
    return {"path": str(out), "frame": "source", "gaussians": {name: len(p) for name, p in parts.items()}}


def model_to_source(model, frame: SceneFrame) -> SplatData:
    """A `raster.splats.SplatModel` (scene frame) in its source file's frame and parameters."""
    rot_t = np.asarray(frame.rotation, np.float64).T
    q = quat_multiply(rotmat_to_quat(rot_t)[None], model.quats.astype(np.float64))
    o = np.clip(model.opacities.astype(np.float64), _OPACITY_CLIP, 1 - _OPACITY_CLIP)
    return SplatData(means=frame.points_to_source(model.means).astype(np.float32), sh=model.sh,
                     opacity_logit=np.log(o / (1 - o)).astype(np.float32),
                     log_scales=np.log(model.scales.astype(np.float64) / frame.scale).astype(np.float32),
                     quats=q.astype(np.float32))


def discs(points: np.ndarray, normals: np.ndarray, colors: np.ndarray, spacing_m: float, *, opacity: float,
          rng: np.random.Generator, frame: SceneFrame, sh_k: int) -> SplatData:
    """Flat Gaussians at scene-frame points (N, 3) with unit normals (N, 3) and linear colours
    (N, 3), in the source frame: degree-0 SH of the display (sRGB) colour, as a trainer fitting
    photographs stores it; higher SH bands zero (no view dependence)."""
    n = len(points)
    rot = np.asarray(frame.rotation, np.float64).T  # scene -> source directions
    nrm = np.asarray(normals, np.float64) @ rot.T
    s = spacing_m / frame.scale  # in source units
    log_scales = np.log(np.array([TANGENT_SIGMA_SPACING * s, TANGENT_SIGMA_SPACING * s, NORMAL_SIGMA_SPACING * s]))
    sh = np.zeros((n, sh_k, 3), np.float32)
    sh[:, 0] = (linear_to_srgb(np.clip(np.asarray(colors, np.float32), 0, 1)) - 0.5) / SH_C0
    return SplatData(means=frame.points_to_source(points).astype(np.float32), sh=sh,
                     opacity_logit=np.full(n, np.log(opacity / (1 - opacity)), np.float32),
                     log_scales=np.broadcast_to(log_scales, (n, 3)).astype(np.float32),
                     quats=frame_quats(nrm, rng.uniform(0, 2 * np.pi, n)).astype(np.float32))


def _coarsened(area_m2: float, spacing_m: float, what: str) -> float:
    """spacing_m, or coarser so that area / spacing^2 stays within MAX_EXPORT_GAUSSIANS (said)."""
    need = area_m2 / spacing_m**2
    if need <= MAX_EXPORT_GAUSSIANS:
        return spacing_m
    coarse = float(np.sqrt(area_m2 / MAX_EXPORT_GAUSSIANS))
    print(f"export_splat: {what}: {need:.3g} discs at {spacing_m:g} m; laid {coarse:.3g} m apart instead "
          f"(at most {MAX_EXPORT_GAUSSIANS:.3g})", file=sys.stderr)
    return coarse


def geometry_discs(g, spacing_m: float, *, rng: np.random.Generator, frame: SceneFrame, sh_k: int) -> SplatData:
    """Discs on an `contracts.ExtraGeometry` (the snow cover), in its albedo at each point."""
    v, f = np.asarray(g.vertices, np.float64), np.asarray(g.faces, np.int64)
    if len(f) == 0:
        return discs(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), spacing_m, opacity=DISC_OPACITY, rng=rng,
                     frame=frame, sh_k=sh_k)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn = cr / np.maximum(np.linalg.norm(cr, axis=1, keepdims=True), 1e-30)
    spacing_m = _coarsened(float(face_areas(v, f).sum()), spacing_m, g.name)
    smp = sample_faces(v, f, fn, 1.0 / spacing_m**2, rng=rng, min_per_face=0, where=f"export_splat: {g.name}")
    hits = Hits(np.zeros(len(smp), np.float32), smp.face, smp.bary, smp.normals, smp.points)
    colors = g.albedo(hits) if g.albedo is not None else np.ones((len(smp), 3), np.float32)
    return discs(smp.points, smp.normals, colors, spacing_m, opacity=DISC_OPACITY, rng=rng, frame=frame, sh_k=sh_k)


def water_discs(layer: FloodLayer, scene, spacing_m: float, *, rng: np.random.Generator, frame: SceneFrame,
                sh_k: int) -> SplatData:
    """Discs on the flood's mean level over the scene's extent, where water stands (`is_wet`)
    and the scene's surface lies below it (a ray down meets it): not over the void beyond."""
    s = layer.surface
    e1, e2, n = s.frame
    lo, hi = np.asarray(scene.bounds, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - s.level_plane.origin
    a0, a1 = (rel @ e1).min(), (rel @ e1).max()
    b0, b1 = (rel @ e2).min(), (rel @ e2).max()
    spacing_m = _coarsened(float((a1 - a0) * (b1 - b0)), spacing_m, "water")
    a, b = np.meshgrid(np.arange(a0, a1, spacing_m), np.arange(b0, b1, spacing_m), indexing="ij")
    jitter = rng.uniform(-0.5, 0.5, (2,) + a.shape) * spacing_m
    p = s.level_plane.origin + (a + jitter[0]).reshape(-1, 1) * e1 + (b + jitter[1]).reshape(-1, 1) * e2
    keep = s.is_wet(p)
    if keep.any():
        idx = np.flatnonzero(keep)
        down = scene.caster.intersect(p[idx].astype(np.float32), np.broadcast_to(-n, (len(idx), 3)).astype(np.float32))
        keep[idx[~down.hit]] = False
    p = p[keep]
    colors = np.broadcast_to(np.asarray(layer.config.color, np.float32), (len(p), 3))
    return discs(p, np.broadcast_to(n, (len(p), 3)), colors, spacing_m, opacity=WATER_OPACITY, rng=rng,
                 frame=frame, sh_k=sh_k)
