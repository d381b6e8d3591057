"""A Scene from a `geoweather reconstruct` run: the extracted mesh for rays, the field for colour.

Embree answers every ray question against the mesh the field was extracted into (`mesh.ply` of
the run, with its semantic labels); the colour of a hit is the field's, from a short volume render
in a narrow band around the hit (`field.pipeline.render_band`) instead of marching the whole ray.
Weathers see an ordinary Scene: fog, flood, snow and rain work on it unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..config import ConfigError, check_positive
from ..rays import Hits
from .scene import Scene

MESH_NAME = "mesh.ply"


@dataclass(frozen=True)
class BandConfig:
    """The narrow band a hit is shaded from."""

    half_width_m: float | None = None
    """Half the band's length along the ray, metres, around the mesh hit. None: two voxels of the
    run's extraction (`extract.json`), 0.25 m without one. The mesh lies within about a voxel of
    the field's surface (marching cubes on a voxel grid of a soft density), so a band narrower
    than that shades some hits from the wrong side of the surface."""
    n_samples: int = 8
    """Volume-rendering samples in the band."""
    fallback_opacity: float = 0.5
    """A hit whose band the field leaves more transparent than this lies off the field's surface
    (a sheet depth fusion left in front of it, seen from a view unlike the training views): that
    ray is volume-rendered whole instead. 0: never (the colour at the hit point where the band is
    empty)."""
    chunk: int = 1 << 15
    """Rays per field query (bounds memory)."""

    def __post_init__(self) -> None:
        if self.half_width_m is not None:
            check_positive("band.half_width_m", self.half_width_m)
        if int(self.n_samples) < 1:
            raise ConfigError(f"band.n_samples: must be >= 1, got {self.n_samples}")
        if not 0.0 <= self.fallback_opacity <= 1.0:
            raise ConfigError(f"band.fallback_opacity: must be in [0, 1], got {self.fallback_opacity}")


class FieldAppearance:
    """The Appearance protocol over a trained field: `shade` renders the band around each hit.

    The field's colour is radiance with the capture's lighting in it, so `shade` ignores the
    scene's sun and sky; `albedo` is the field's colour seen head-on (view along -normal), the
    closest thing it has to a surface colour.
    """

    fused_sky = False
    """No fused kernel: the tracer shades through `shade` and puts the sky where rays missed."""

    def __init__(self, bundle, band: BandConfig = BandConfig()):
        if band.half_width_m is None:  # no run to size it from (load_field_scene sizes it)
            band = replace(band, half_width_m=0.25)
        self.bundle = bundle
        self.band = band

    @torch.no_grad()
    def shade(self, tracer, origins: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
        from ..field.pipeline import render_band

        out = np.zeros((len(hits), 3), np.float32)
        idx = np.flatnonzero(hits.hit)  # misses: zeros (the tracer puts sky there), no queries
        if len(idx) == 0:
            return out
        o = np.broadcast_to(np.asarray(origins, np.float32), np.asarray(dirs).shape)
        dev = self.bundle.aabb.device
        for s in range(0, len(idx), self.band.chunk):
            sel = idx[s : s + self.band.chunk]
            rgb, _ = render_band(
                self.bundle,
                torch.from_numpy(np.ascontiguousarray(o[sel])).to(dev),
                torch.from_numpy(np.ascontiguousarray(dirs[sel], np.float32)).to(dev),
                torch.from_numpy(hits.t[sel].astype(np.float32)).to(dev),
                half_width_m=self.band.half_width_m,
                n_samples=self.band.n_samples,
                fallback_opacity=self.band.fallback_opacity,
            )
            out[sel] = rgb.cpu().numpy()
        return out

    @torch.no_grad()
    def albedo(self, hits: Hits) -> np.ndarray:
        from ..field.extract import query_field

        out = np.zeros((len(hits), 3), np.float32)
        idx = np.flatnonzero(hits.hit)
        if len(idx):
            n = hits.normal[idx]
            out[idx] = query_field(self.bundle.field, hits.point[idx], -n, self.band.chunk, lambda q: q.rgb).numpy()
        return out


def load_field_scene(path: str | Path, *, backend: str = "auto", band: BandConfig = BandConfig()) -> Scene:
    """The Scene of a reconstruct run folder (field.json, checkpoint.pt, mesh.ply)."""
    from ..io.ply import read_mesh
    from ..field.train import load_run

    path = Path(path)
    bundle, info, _ = load_run(path)
    mesh_path = path / MESH_NAME
    if not mesh_path.is_file():
        raise ConfigError(f"{mesh_path}: no extracted mesh; run `geoweather reconstruct` to the end (or --extract-only)")
    mesh = read_mesh(mesh_path)
    if mesh.face_labels is None:
        raise ConfigError(f"{mesh_path}: mesh has no per-face label")
    labels = mesh.face_labels
    cams = _dataset_cameras(info)
    if band.half_width_m is None:
        band = replace(band, half_width_m=_default_half_width(path))

    def camera_path(n, width, height):
        if not cams:
            from .scene import orbit_cameras

            return orbit_cameras(np.asarray(info["aabb"]), n, width=width, height=height)
        idx = np.linspace(0, len(cams) - 1, n).round().astype(int)
        return [cams[i].resized(width, height) for i in idx]

    return Scene(
        name=str(path),
        vertices=np.asarray(mesh.vertices, np.float32),
        faces=np.asarray(mesh.faces, np.int64),
        face_labels=labels,
        appearance=FieldAppearance(bundle, band),
        camera_path=camera_path,
        backend=backend,
    )


def _default_half_width(run: Path) -> float:
    """Two voxels of the run's extraction (extract.json's voxel_m); 0.25 m when it has none."""
    import json

    try:
        voxel = float(json.loads((run / "extract.json").read_text())["voxel_m"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.25
    return 2.0 * voxel if np.isfinite(voxel) and voxel > 0 else 0.25


def _dataset_cameras(info: dict) -> list:
    """The run's dataset cameras (field.json keeps them), for the default camera path."""
    from ..cameras import Camera

    return [Camera(**c) for c in info.get("cameras", [])]
