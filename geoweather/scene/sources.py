"""`load_scene(source)`: a Scene from a built-in synthetic name, a mesh file, a dataset or a run folder.

The built-in sources register here, in the order their sniffers are asked (`scene.registry`
documents how another module adds one): synthetic, splat (the 3D Gaussian slot), point cloud,
mesh, capture (a posed-image dataset), run.

Every source is brought into the scene frame (+Z up, metres, ground at z = 0) by one similarity
transform (`Scene.frame`, estimated by `scene.scene.source_frame` unless `up` and
`metres_per_unit` are given); the synthetic scenes are built in it.
"""
from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from ..config import ConfigError, check_fits
from ..conventions import LABELS, srgb_to_linear
from ..field.background import BACKGROUNDS, DEPTH_LEVELS, check_background_options  # noqa: F401 (re-exported)
from ..geometry.scene_frame import Estimate, SceneFrame, parse_up
from ..rays import RayCaster
from .appearance import MeshAppearance, TexturedAppearance
from .registry import SOURCES, Spec, register_source
from .scene import Scene, camera_to_scene, depth_scale_of, source_frame

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
SYNTHETIC = ("street", "plane", "box_under_roof", "empty")


def load_scene(source: str | Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None,
               background: str | None = None, background_samples: int | None = None,
               background_depth_level: float | None = None, shell_mesh: bool | None = None,
               ground_from_points: bool | None = None) -> Scene:
    """Build a Scene, in the scene frame, through the first registered source (`scene.registry`)
    that claims it.

    source: "synthetic:street" (options as a query: "synthetic:street?seed=1&detail=2"),
    "synthetic:plane", "synthetic:box_under_roof", "synthetic:empty"; a mesh file (texture, face
    or vertex colours, optional per-face "label" attribute in PLY); a posed-image dataset folder
    (transforms.json, with its mesh.ply); or a reconstruction run folder.
    up: "auto" (estimated), "+z", "-y", ... or (x, y, z): the up direction in the file's axes;
    metres_per_unit: the file's unit in metres, None to estimate it. Both are recorded, with how
    they were obtained, in `Scene.frame`. A source's loader gets them as keywords only when they
    are not the defaults (its own estimate runs otherwise).
    background, background_samples, background_depth_level, shell_mesh: a reconstruction run's
    options (`field_scene.load_field_scene`): what rays that miss its mesh show ("shell": its
    outer shell, the run's default where it has one; "sky"), the samples they take through the
    shell, the shell's transmittance at which their depth is read (0.5: its median), and whether the shell's extracted faces (`reconstruct --extract-outer`) are geometry;
    ground_from_points: False takes the scene frame's ground from the mesh alone, not from the
    support plane of a COLMAP capture's own points (`field_scene.run_seen_support`). None:
    the run's default; given for any other source, an error.
    """
    from ..rays.caster import BACKENDS

    if backend != "auto" and backend not in BACKENDS:  # checked here: the caster is built at the first ray
        raise ConfigError(f"backend: one of auto, {', '.join(BACKENDS)}, got {backend!r}")
    s = str(source)
    frame_opts = frame_options(up, metres_per_unit)
    run_opts = run_options(background, background_samples, shell_mesh, background_depth_level, ground_from_points)
    for src in SOURCES:
        spec = Spec(s)
        if src.sniff(spec):
            if run_opts and src.name != "run":
                raise ConfigError(f"{', '.join(run_opts)}: an option of a reconstruction run folder (field.json); "
                                  f"{s} is read as {src.describe or src.name}")
            return src.load(spec, backend=backend, **frame_opts, **run_opts)
    path = Path(s)
    if not path.exists():
        raise ConfigError(f"{path}: no such scene (a mesh file, a run folder, or synthetic:{'|'.join(SYNTHETIC)})")
    raise ConfigError(f"{path}: not a mesh ({', '.join(MESH_SUFFIXES)}) or a run folder")


def frame_options(up="auto", metres_per_unit: float | None = None) -> dict:
    """The scene-frame keywords for a source's loader: {} for the defaults (estimate both), else
    the checked values (a bad one is an error before anything is read)."""
    opts: dict = {}
    if parse_up(up) is not None:
        opts["up"] = up
    if metres_per_unit is not None:
        try:
            mpu = float(metres_per_unit)
        except (TypeError, ValueError):
            raise ConfigError(f"metres_per_unit: expected a number, got {metres_per_unit!r}") from None
        if not (np.isfinite(mpu) and mpu > 0):
            raise ConfigError(f"metres_per_unit: must be a finite number > 0, got {metres_per_unit!r}")
        opts["metres_per_unit"] = mpu
    return opts


def run_options(background: str | None = None, background_samples: int | None = None,
                shell_mesh: bool | None = None, background_depth_level: float | None = None,
                ground_from_points: bool | None = None) -> dict:
    """A run folder loader's keywords for the options given (None: the run's default, left out),
    checked here, before anything is read (one line naming the option;
    `field.background.check_background_options`)."""
    opts = check_background_options(background, background_samples, background_depth_level)
    if shell_mesh is not None:
        if not isinstance(shell_mesh, (bool, np.bool_)):
            raise ConfigError(f"shell_mesh: true or false, got {shell_mesh!r}")
        opts["shell_mesh"] = bool(shell_mesh)
    if ground_from_points is not None:
        if not isinstance(ground_from_points, (bool, np.bool_)):
            raise ConfigError(f"ground_from_points: true or false, got {ground_from_points!r}")
        opts["ground_from_points"] = bool(ground_from_points)
    return opts


STREET_FACES_AT_DETAIL_1 = 21_000
"""Triangles of synthetic:street at detail 1 (20,976 measured); detail d gives ~d^2 as many."""
BYTES_PER_SCENE_FACE = 512
"""Peak memory per triangle while a scene is built: the builder's lists, vertices, faces, labels,
albedo, normals and the BVH, rounded up."""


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
        if not 0 <= seed <= 2**32 - 1:  # numpy's generator takes no negative seed (a ValueError traceback)
            raise ConfigError(f"scene: seed must be in 0..{2**32 - 1}, got {seed}")
        faces = STREET_FACES_AT_DETAIL_1 * max(detail, 0.1) ** 2  # tessellation counts scale with detail per axis
        check_fits("scene", faces * BYTES_PER_SCENE_FACE, f"synthetic:street at detail {detail:g} (~{faces:.3g} triangles)",
                   hint="lower detail")
        mesh = data_gen.build_street(data_gen.StreetSpec(seed=seed, detail=detail))
        path = data_gen.drive_camera_path()  # 10 m/s
    else:
        if opts:
            raise ConfigError(f"scene: synthetic:{name} takes no options")
        mesh = data_gen.HARD_CASES[name]()
        path = data_gen.orbit_camera_path(centre=(0, 0, 0.5), radius_m=8.0, height_m=4.0)

    return Scene(
        name=f"synthetic:{spec}",
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_labels=mesh.face_labels,
        appearance=MeshAppearance(mesh.face_albedo),
        camera_path=path,
        backend=backend,
        frame=SYNTHETIC_FRAME,
    )


_BUILT = Estimate("synthetic", 1.0, "built in the scene frame")
SYNTHETIC_FRAME = SceneFrame(up=_BUILT, ground=_BUILT, scale_est=_BUILT)


def _synthetic(spec: Spec, *, backend: str = "auto", **frame_opts) -> Scene:
    if frame_opts:
        raise ConfigError(f"{spec.text}: synthetic scenes are built in the scene frame; up and metres_per_unit apply to files")
    return synthetic_scene(spec.text[len("synthetic:"):], backend=backend)


def mesh_scene(path: Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None,
               cameras: list | None = None, depth_views: list | None = None) -> Scene:
    """A Scene from a mesh file, brought into the scene frame; `cameras` (source frame, OpenCV)
    and `depth_views` [(camera, metric z-depth (H, W))] where the mesh comes with a dataset."""
    from ..io.ply import read_mesh

    mesh = read_mesh(path, colors=True, textures=True)
    if len(mesh.faces) == 0:
        raise ConfigError(f"{path}: no triangles in mesh")
    if not np.isfinite(mesh.vertices).all():
        raise ConfigError(f"{path}: non-finite vertex coordinates")
    faces = np.asarray(mesh.faces)
    if faces.min() < 0 or faces.max() >= len(mesh.vertices):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= len(mesh.vertices)).any(1))[0])
        raise ConfigError(f"{path}: face {bad} indexes vertex {faces[bad].tolist()} of {len(mesh.vertices)} vertices "
                          "(negative or out of range)")
    labels = mesh.face_labels
    appearance = mesh_appearance(mesh)
    c2w = None if not cameras else np.array([c.c2w for c in cameras])
    caster = RayCaster(np.asarray(mesh.vertices, np.float32), mesh.faces, backend=backend) if cameras else None
    depth_scale = depth_scale_of(caster, depth_views) if depth_views else None
    frame = source_frame(mesh.vertices, mesh.faces, labels, cameras_c2w=c2w, up=up, metres_per_unit=metres_per_unit,
                         depth_scale=depth_scale, where=str(path), backend=backend, caster=caster)
    return Scene(
        name=str(path),
        vertices=frame.points_to_scene(mesh.vertices),
        faces=mesh.faces,
        face_labels=np.full(len(mesh.faces), LABELS["building"], np.uint8) if labels is None else labels,
        appearance=appearance,
        backend=backend,
        frame=frame,
    )


def mesh_appearance(mesh) -> MeshAppearance:
    """TexturedAppearance where the mesh has UVs and a texture image, else its face colours
    (vertex colours averaged per face), else a neutral grey. mesh: an `io.ply.MeshFile`."""
    if mesh.uv is not None and mesh.texture is not None:
        tex = srgb_to_linear(np.asarray(mesh.texture, np.float32) / 255.0)
        return TexturedAppearance(np.asarray(mesh.uv, np.float32)[np.asarray(mesh.faces)], tex)
    fc = mesh.face_colors if mesh.face_colors is not None else np.full((len(mesh.faces), 3), 0.7)  # no colour: grey
    return MeshAppearance(srgb_to_linear(fc))


def dataset_scene(path: Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None) -> Scene:
    """A posed-image dataset: its cameras are the path; its geometry is its mesh.ply if it has
    one (a `geoweather gen` dataset carries its ground truth), else it must be reconstructed.
    Its cameras (and its metric depth, where it has some) estimate the scene frame."""
    from ..io.dataset import depth_views, frame_camera
    from ..io.transforms import parse_transforms

    t = parse_transforms(path)  # validates: one-line errors (an angle-only file's size is no error yet)
    mesh = path / "mesh.ply"
    if not mesh.exists():
        raise ConfigError(f"{path}: a dataset without a mesh; reconstruct it first (geoweather reconstruct {path} --out RUN)")
    cams = [frame_camera(t.path.parent, f) for f in t.frames]
    views = [] if metres_per_unit is not None else depth_views(t, DEPTH_VIEWS)
    scene = mesh_scene(mesh, backend=backend, up=up, metres_per_unit=metres_per_unit, cameras=cams, depth_views=views)
    scene.name = str(path)
    scene_cams = [camera_to_scene(c, scene.frame) for c in cams]

    def camera_path(n, width, height):
        idx = np.linspace(0, len(scene_cams) - 1, n).round().astype(int)
        return [scene_cams[i].resized(width, height) for i in idx]

    scene.camera_path = camera_path
    return scene


# Views whose depth the metric-scale estimate compares with the mesh (spread over the dataset).
DEPTH_VIEWS = 6


# --- the built-in sources, in sniffing order ------------------------------------------------------
def _is_splat(spec: Spec) -> bool:
    """A 3D Gaussian splat .ply: INRIA's layout (per-vertex DC colour, opacity, scale, rotation)
    or SuperSplat's compressed one (a chunk element and packed vertices); the header decides."""
    from ..io.splat import is_antimatter_splat

    if spec.is_file and is_antimatter_splat(spec.path):  # antimatter15's .splat: no header, 32 bytes a Gaussian
        return True
    h = spec.ply_header
    if h is None:
        return False
    return spec.ply_has("vertex", "f_dc_0", "opacity", "scale_0", "rot_0") or (
        "chunk" in h and spec.ply_has("vertex", "packed_position"))


def _splat(spec: Spec, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None) -> Scene:
    """The splat source, brought into the scene frame by `scene.splat_scene.splat_frame` (up and
    metres_per_unit estimated, or as given)."""
    from .splat_scene import SplatSceneConfig, load_splat_scene

    up = up if isinstance(up, str) else tuple(float(x) for x in np.asarray(up, np.float64).reshape(-1))
    return load_splat_scene(spec.path, backend=backend, config=SplatSceneConfig(up=up, metres_per_unit=metres_per_unit))


def _is_point_cloud(spec: Spec) -> bool:
    """A PLY of points only (no face element), e.g. a reconstruct run's points.ply."""
    h = spec.ply_header
    return h is not None and "vertex" in h and "face" not in h


def _point_cloud(spec: Spec, *, backend: str = "auto", **frame_opts) -> Scene:
    raise ConfigError(f"{spec.text}: a point cloud without faces; geoweather renders a mesh "
                      "(give the run's mesh.ply, or mesh the points first)")


register_source("synthetic", sniff=lambda spec: spec.text.startswith("synthetic:"), load=_synthetic,
                describe="synthetic:" + "|".join(SYNTHETIC))
register_source("splat", sniff=_is_splat, load=_splat, describe="a 3D Gaussian splat (.ply: INRIA or compressed; antimatter15 .splat)")
register_source("point_cloud", sniff=_is_point_cloud, load=_point_cloud, describe="a point-cloud .ply")
register_source("mesh", sniff=lambda spec: spec.is_file and spec.suffix in MESH_SUFFIXES,
                load=lambda spec, *, backend="auto", **frame_opts: mesh_scene(spec.path, backend=backend, **frame_opts),
                describe="a mesh file (" + ", ".join(MESH_SUFFIXES) + ")")


def _is_capture(spec: Spec) -> bool:
    """A posed-image dataset with its mesh: transforms.json, or the split layout beside a mesh.ply."""
    from ..io.transforms import SPLIT_FILES

    return spec.has("transforms.json") or (spec.has(SPLIT_FILES[0]) and spec.has("mesh.ply"))


register_source("capture", sniff=_is_capture,
                load=lambda spec, *, backend="auto", **frame_opts: dataset_scene(spec.path, backend=backend, **frame_opts),
                describe="a posed-image dataset (transforms.json and mesh.ply)")


def _is_image_dataset(spec: Spec) -> bool:
    """A posed-image dataset that is not a `geoweather gen` one (those carry transforms.json and a
    mesh.ply): a COLMAP model or transforms_{train,val,test}.json, in a folder that is no run."""
    from ..io import colmap
    from ..io.transforms import SPLIT_FILES
    from .run_sources import LOADERS

    return (spec.is_dir and not any(spec.has(marker) for marker in LOADERS) and not spec.has("transforms.json")
            and (spec.has(SPLIT_FILES[0]) or colmap.find_model(spec.path) is not None))


def _image_dataset(spec: Spec, **opts) -> Scene:
    raise ConfigError(f"{spec.text}: posed images without a mesh; reconstruct them first "
                      f"(geoweather reconstruct {spec.text} --out RUN), then give RUN")


def _run(spec: Spec, *, backend: str = "auto", **opts) -> Scene:
    from . import run_sources  # run folders by marker file (field runs); lazily: torch

    return run_sources.load_run(spec.path, backend=backend, **opts)


register_source("image_dataset", sniff=_is_image_dataset, load=_image_dataset,
                describe="posed images to reconstruct (a COLMAP model, transforms_train.json)")
register_source("run", sniff=lambda spec: spec.is_dir, load=_run, describe="a run folder")
