"""`load_scene(source)`: a Scene from a built-in synthetic name, a mesh file, or a run folder."""
from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from ..config import ConfigError
from ..conventions import LABELS, srgb_to_linear
from .appearance import MeshAppearance
from .scene import Scene

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
SYNTHETIC = ("street", "plane", "box_under_roof", "empty")


def load_scene(source: str | Path, *, backend: str = "auto") -> Scene:
    """Build a Scene.

    source: "synthetic:street" (options as a query: "synthetic:street?seed=1&detail=2"),
    "synthetic:plane", "synthetic:box_under_roof", "synthetic:empty"; a mesh file (face or
    vertex colours, optional per-face "label" attribute in PLY); or a reconstruction run folder.
    """
    s = str(source)
    if s.startswith("synthetic:"):
        return synthetic_scene(s[len("synthetic:"):], backend=backend)
    path = Path(s)
    if not path.exists():
        raise ConfigError(f"{path}: no such scene (a mesh file, a run folder, or synthetic:{'|'.join(SYNTHETIC)})")
    if path.is_file() and path.suffix.lower() in MESH_SUFFIXES:
        return mesh_scene(path, backend=backend)
    if path.is_dir() and (path / "transforms.json").exists():
        return dataset_scene(path, backend=backend)
    if path.is_dir():
        from . import run_sources  # scene sources that other packages register (field runs)

        return run_sources.load_run(path, backend=backend)
    raise ConfigError(f"{path}: not a mesh ({', '.join(MESH_SUFFIXES)}) or a run folder")


def synthetic_scene(spec: str, *, backend: str = "auto") -> Scene:
    import data_gen

    name, _, query = spec.partition("?")
    opts = dict(parse_qsl(query))
    if name not in SYNTHETIC:
        raise ConfigError(f"scene: unknown synthetic scene {name!r} (one of {', '.join(SYNTHETIC)})")
    if name == "street":
        try:
            seed = int(opts.pop("seed", 0))
            detail = float(opts.pop("detail", 1.0))
        except ValueError:
            raise ConfigError(f"scene: bad option value in {spec!r}") from None
        if opts:
            raise ConfigError(f"scene: unknown option {next(iter(opts))!r} for synthetic:street (seed, detail)")
        if not (np.isfinite(detail) and detail > 0):
            raise ConfigError(f"scene: detail must be > 0, got {detail}")
        mesh = data_gen.build_street(data_gen.StreetSpec(seed=seed, detail=detail))

        def path(n, width, height):
            return data_gen.drive_path(n, width=width, height=height)
    else:
        if opts:
            raise ConfigError(f"scene: synthetic:{name} takes no options")
        mesh = data_gen.HARD_CASES[name]()

        def path(n, width, height):
            return data_gen.orbit_path(n, width=width, height=height, centre=(0, 0, 0.5), radius_m=8.0, height_m=4.0)

    return Scene(
        name=f"synthetic:{spec}",
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_labels=mesh.face_labels,
        appearance=MeshAppearance(mesh.face_albedo),
        camera_path=path,
        backend=backend,
    )


def mesh_scene(path: Path, *, backend: str = "auto") -> Scene:
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise ConfigError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"{path}: no triangles in mesh")
    if not np.isfinite(mesh.vertices).all():
        raise ConfigError(f"{path}: non-finite vertex coordinates")
    faces = np.asarray(mesh.faces)
    if faces.min() < 0 or faces.max() >= len(mesh.vertices):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= len(mesh.vertices)).any(1))[0])
        raise ConfigError(f"{path}: face {bad} indexes vertex {faces[bad].tolist()} of {len(mesh.vertices)} vertices "
                          "(negative or out of range)")
    try:
        fc = np.asarray(mesh.visual.face_colors)[:, :3] / 255.0
    except Exception:  # no colour information: a neutral grey
        fc = np.full((len(mesh.faces), 3), 0.7)
    labels = np.full(len(mesh.faces), LABELS["building"], np.uint8)
    face_attrs = getattr(mesh, "metadata", {}).get("_ply_raw", {}).get("face", {}).get("data")
    if face_attrs is not None and "label" in getattr(face_attrs, "dtype", np.dtype([])).names:
        labels = np.asarray(face_attrs["label"], np.uint8).reshape(-1)
    return Scene(
        name=str(path),
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_labels=labels,
        appearance=MeshAppearance(srgb_to_linear(fc)),
        backend=backend,
    )


def dataset_scene(path: Path, *, backend: str = "auto") -> Scene:
    """A posed-image dataset: its cameras are the path; its geometry is its mesh.ply if it has
    one (a `geoweather gen` dataset carries its ground truth), else it must be reconstructed."""
    from ..io.transforms import read_transforms

    cams, _, _ = read_transforms(path / "transforms.json")  # validates: one-line errors
    mesh = path / "mesh.ply"
    if not mesh.exists():
        raise ConfigError(f"{path}: a dataset without a mesh; reconstruct it first (geoweather reconstruct {path} --out RUN)")
    scene = mesh_scene(mesh, backend=backend)
    scene.name = str(path)

    def camera_path(n, width, height):
        idx = np.linspace(0, len(cams) - 1, n).round().astype(int)
        return [cams[i].resized(width, height) for i in idx]

    scene.camera_path = camera_path
    return scene
