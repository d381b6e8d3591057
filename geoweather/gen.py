"""`write_synthetic_dataset()`: a scene rendered with no weather into a nerfstudio dataset, the
ground truth `geoweather reconstruct` trains on and its bench measures against (`geoweather gen`).

Beside `api` (one floor: it renders through render/ and writes through io/), so that `api.py`
stays the orchestration of a weather run.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .api import check_resolution
from .cameras import Camera, orbit_path
from .config import ConfigError
from .render.compositor import render_frame
from .render.tracer import Tracer
from .scene import Scene
from .scene.sources import load_scene


MAX_VIEWS = 20_000
"""Views of one synthetic dataset: reconstruct holds every view's rays and pixels in memory."""


def write_synthetic_dataset(
    out: str | Path,
    *,
    scene: Scene | str = "synthetic:street",
    n_views: int = 56,
    width: int = 160,
    height: int = 120,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Render a scene with no weather into a nerfstudio dataset (the ground truth for training).

    Layout: transforms.json (OpenGL axes), images/NNNNN.png (sRGB), depth/NNNNN.npy (float32
    z-depth in metres, inf for sky — nerfstudio's depth convention, not the ray distance),
    semantics/NNNNN.png (uint8 class ids, `gw.LABELS`), mesh.ply (the ground-truth mesh with a
    per-face `label`). Views: an orbit at two heights plus a drive along the street.
    """
    import json
    import shutil

    from .conventions import LABELS, to_uint8_srgb
    from .io.atomic import atomic_save_npy, atomic_save_png, atomic_write_bytes
    from .io.ply import labelled_mesh_bytes
    from .io.transforms import write_transforms

    from .config import check_type
    from .io.outputs import check_writable_location

    out = Path(out)
    check_writable_location(out)
    if out.exists():
        if not overwrite:
            raise ConfigError(f"{out}: exists (use --overwrite to replace it)")
        if not (out / "transforms.json").exists() and any(out.iterdir()):
            raise ConfigError(f"{out}: exists and is not a dataset folder; refusing to replace it")
    n_views = check_type("views", int, n_views)
    if not 1 <= n_views <= MAX_VIEWS:
        raise ConfigError(f"views: must be in 1..{MAX_VIEWS} (reconstruct holds every view in memory), got {n_views}")
    width, height = check_resolution((width, height), supersample=2)
    check_writable_location(out.parent, need_bytes=n_views * (width * height * 8 + 4096))
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    cameras = dataset_cameras(scene, int(n_views), width=width, height=height)
    tracer = Tracer(scene, [])
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    extra = []
    it = range(len(cameras))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="gen", unit="view", leave=False)
    for i in it:
        cam = cameras[i]
        f = render_frame(tracer, cam, supersample=2)
        _, d = cam.rays()
        z = f.depth * np.einsum("hwk,k->hw", d, cam.forward.astype(np.float32))
        name = f"{i:05d}"
        atomic_save_png(tmp / "images" / f"{name}.png", to_uint8_srgb(f.rgb))
        atomic_save_npy(tmp / "depth" / f"{name}.npy", z.astype(np.float32))
        atomic_save_png(tmp / "semantics" / f"{name}.png", f.labels)
        extra.append({"file_path": f"images/{name}.png", "depth_file_path": f"depth/{name}.npy",
                      "semantics_file_path": f"semantics/{name}.png"})
    write_transforms(tmp / "transforms.json", cameras, extra, meta={
        "geoweather": {"scene": scene.name, "depth": "z-depth in metres, inf for sky", "labels": LABELS,
                       "axes": "transform_matrix in OpenGL axes (nerfstudio)"}})
    atomic_write_bytes(tmp / "mesh.ply", labelled_mesh_bytes(scene.vertices, scene.faces, scene.face_labels))
    atomic_write_bytes(tmp / "scene.json", json.dumps({"scene": scene.name, "faces": scene.n_faces}).encode())
    if out.exists():  # --overwrite of a dataset folder (checked above): replaced once the new one is whole
        shutil.rmtree(out)
    tmp.rename(out)  # the dataset appears complete or not at all
    return out


def dataset_cameras(scene: Scene, n: int, *, width: int, height: int) -> list[Camera]:
    """Views for a dataset: two orbits (high, low) and the scene's default path, interleaved."""
    lo, hi = scene.bounds
    centre = (0.5 * (lo + hi)) * [1, 1, 0] + [0, 0, 1.5]
    radius = max(float(np.linalg.norm((hi - lo)[:2])) * 0.25, 4.0)
    n_drive = n // 3
    n_orbit = n - n_drive
    high = orbit_path((n_orbit + 1) // 2, width=width, height=height, centre=centre, radius_m=radius, height_m=radius * 0.5)
    low = orbit_path(n_orbit // 2, width=width, height=height, centre=centre, radius_m=radius * 0.6, height_m=radius * 0.2)
    drive = scene.overview_cameras(n_drive, width=width, height=height) if n_drive else []  # the whole path
    cams = high + low + drive
    order = np.argsort(np.arange(len(cams)) % 7, kind="stable")  # spread the kinds through the list
    return [cams[i] for i in order]
