"""`load_scene(source)`: a Scene from a built-in synthetic name, a mesh file, a dataset or a run folder.

The built-in sources register here, in the order their sniffers are asked (`scene.registry`
documents how another module adds one): synthetic, splat (the 3D Gaussian slot), point cloud,
mesh, capture (a posed-image dataset), run."""
from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from ..config import ConfigError
from ..conventions import LABELS, srgb_to_linear
from .appearance import MeshAppearance
from .registry import SOURCES, Spec, register_source
from .scene import Scene

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
SYNTHETIC = ("street", "plane", "box_under_roof", "empty")


def load_scene(source: str | Path, *, backend: str = "auto") -> Scene:
    """Build a Scene through the first registered source (`scene.registry`) that claims it.

    source: "synthetic:street" (options as a query: "synthetic:street?seed=1&detail=2"),
    "synthetic:plane", "synthetic:box_under_roof", "synthetic:empty"; a mesh file (face or
    vertex colours, optional per-face "label" attribute in PLY); a posed-image dataset folder
    (transforms.json, with its mesh.ply); or a reconstruction run folder.
    """
    s = str(source)
    for src in SOURCES:
        spec = Spec(s)
        if src.sniff(spec):
            return src.load(spec, backend=backend)
    path = Path(s)
    if not path.exists():
        raise ConfigError(f"{path}: no such scene (a mesh file, a run folder, or synthetic:{'|'.join(SYNTHETIC)})")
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
    from ..io.ply import read_mesh

    mesh = read_mesh(path, colors=True)
    if len(mesh.faces) == 0:
        raise ConfigError(f"{path}: no triangles in mesh")
    if not np.isfinite(mesh.vertices).all():
        raise ConfigError(f"{path}: non-finite vertex coordinates")
    faces = np.asarray(mesh.faces)
    if faces.min() < 0 or faces.max() >= len(mesh.vertices):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= len(mesh.vertices)).any(1))[0])
        raise ConfigError(f"{path}: face {bad} indexes vertex {faces[bad].tolist()} of {len(mesh.vertices)} vertices "
                          "(negative or out of range)")
    fc = mesh.face_colors if mesh.face_colors is not None else np.full((len(mesh.faces), 3), 0.7)  # no colour: grey
    labels = mesh.face_labels if mesh.face_labels is not None else np.full(len(mesh.faces), LABELS["building"], np.uint8)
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


# --- the built-in sources, in sniffing order ------------------------------------------------------
def _is_splat(spec: Spec) -> bool:
    """A 3D Gaussian splat .ply (the INRIA layout): per-vertex DC colour, opacity, scale, rotation."""
    return spec.ply_has("vertex", "f_dc_0", "opacity", "scale_0", "rot_0")


def _no_splat_source(spec: Spec, *, backend: str = "auto") -> Scene:
    raise ConfigError(f"{spec.text}: a 3D Gaussian splat; no splat scene source is registered yet "
                      "(scene.registry's 'splat' slot)")


def _is_point_cloud(spec: Spec) -> bool:
    """A PLY of points only (no face element), e.g. a reconstruct run's points.ply."""
    h = spec.ply_header
    return h is not None and "vertex" in h and "face" not in h


def _point_cloud(spec: Spec, *, backend: str = "auto") -> Scene:
    raise ConfigError(f"{spec.text}: a point cloud without faces; geoweather renders a mesh "
                      "(give the run's mesh.ply, or mesh the points first)")


register_source("synthetic", sniff=lambda spec: spec.text.startswith("synthetic:"),
                load=lambda spec, *, backend="auto": synthetic_scene(spec.text[len("synthetic:"):], backend=backend),
                describe="synthetic:" + "|".join(SYNTHETIC))
register_source("splat", sniff=_is_splat, load=_no_splat_source, describe="a 3D Gaussian splat .ply")
register_source("point_cloud", sniff=_is_point_cloud, load=_point_cloud, describe="a point-cloud .ply")
register_source("mesh", sniff=lambda spec: spec.is_file and spec.suffix in MESH_SUFFIXES,
                load=lambda spec, *, backend="auto": mesh_scene(spec.path, backend=backend),
                describe="a mesh file (" + ", ".join(MESH_SUFFIXES) + ")")
register_source("capture", sniff=lambda spec: spec.has("transforms.json"),
                load=lambda spec, *, backend="auto": dataset_scene(spec.path, backend=backend),
                describe="a posed-image dataset (transforms.json and mesh.ply)")


def _run(spec: Spec, *, backend: str = "auto") -> Scene:
    from . import run_sources  # run folders by marker file (field runs); lazily: torch

    return run_sources.load_run(spec.path, backend=backend)


register_source("run", sniff=lambda spec: spec.is_dir, load=_run, describe="a run folder")
