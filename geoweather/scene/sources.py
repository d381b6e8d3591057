"""`load_scene(source)`: a Scene from a built-in synthetic name, a mesh file, or a run folder.

Every source is brought into the scene frame (+Z up, metres, ground at z = 0) by one similarity
transform (`Scene.frame`, estimated by `scene.scene.source_frame` unless `up` and
`metres_per_unit` are given); the synthetic scenes are built in it.
"""
from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from ..config import ConfigError
from ..conventions import LABELS, srgb_to_linear
from ..geometry.scene_frame import Estimate, SceneFrame, parse_up
from .appearance import MeshAppearance, TexturedAppearance
from ..rays import RayCaster
from .scene import Scene, camera_to_scene, depth_scale_of, source_frame

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
SYNTHETIC = ("street", "plane", "box_under_roof", "empty")


def load_scene(source: str | Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None) -> Scene:
    """Build a Scene, in the scene frame.

    source: "synthetic:street" (options as a query: "synthetic:street?seed=1&detail=2"),
    "synthetic:plane", "synthetic:box_under_roof", "synthetic:empty"; a mesh file (texture,
    face or vertex colours, optional per-face "label" attribute in PLY); a posed dataset with a
    mesh.ply; or a reconstruction run folder.
    up: "auto" (estimated), "+z", "-y", ... or (x, y, z), the up direction in the file's axes;
    metres_per_unit: the file's unit in metres, None to estimate it. Both are recorded with how
    they were obtained in `Scene.frame`.
    """
    s = str(source)
    parse_up(up)  # a bad value is an error before anything is read
    if metres_per_unit is not None:
        try:
            metres_per_unit = float(metres_per_unit)
        except (TypeError, ValueError):
            raise ConfigError(f"metres_per_unit: expected a number, got {metres_per_unit!r}") from None
        if not (np.isfinite(metres_per_unit) and metres_per_unit > 0):
            raise ConfigError(f"metres_per_unit: must be a finite number > 0, got {metres_per_unit!r}")
    if s.startswith("synthetic:"):
        if parse_up(up) is not None or metres_per_unit is not None:
            raise ConfigError(f"{s}: synthetic scenes are built in the scene frame; up and metres_per_unit apply to files")
        return synthetic_scene(s[len("synthetic:"):], backend=backend)
    path = Path(s)
    frame_opts = {"up": up, "metres_per_unit": metres_per_unit}
    if not path.exists():
        raise ConfigError(f"{path}: no such scene (a mesh file, a run folder, or synthetic:{'|'.join(SYNTHETIC)})")
    if path.is_file() and path.suffix.lower() in MESH_SUFFIXES:
        return mesh_scene(path, backend=backend, **frame_opts)
    if path.is_dir() and (path / "transforms.json").exists():
        return dataset_scene(path, backend=backend, **frame_opts)
    if path.is_dir():
        from . import run_sources  # scene sources that other packages register (field runs)

        return run_sources.load_run(path, backend=backend, **frame_opts)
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
        frame=SYNTHETIC_FRAME,
    )


_BUILT = Estimate("synthetic", 1.0, "built in the scene frame")
SYNTHETIC_FRAME = SceneFrame(up=_BUILT, ground=_BUILT, scale_est=_BUILT)


def mesh_scene(path: Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None,
               cameras: list | None = None, depth_views: list | None = None) -> Scene:
    """A Scene from a mesh file, brought into the scene frame; `cameras` (source frame, OpenCV)
    and `depth_views` [(camera, metric z-depth (H, W))] where the mesh comes with a dataset."""
    mesh = read_mesh(path)
    labels = ply_face_labels(mesh)
    appearance = mesh_appearance(mesh, path)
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


def read_mesh(path: Path):
    """A trimesh.Trimesh with triangles and finite vertices, or one ConfigError line saying what
    the file is instead (a point cloud, a 3D Gaussian splat) or what it lacks (a texture file)."""
    import trimesh

    missing = missing_texture(path)
    if missing is not None:
        raise ConfigError(f"{path}: texture file {missing} not found; put it where the file names it, or remove the reference")
    if path.suffix.lower() == ".ply":
        kind = ply_kind(path)
        if kind is not None:
            raise ConfigError(f"{path}: {kind}, not a triangle mesh")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise ConfigError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"{path}: no triangles in mesh")
    if not np.isfinite(mesh.vertices).all():
        raise ConfigError(f"{path}: non-finite vertex coordinates")
    return mesh


# Vertex properties of a 3D Gaussian splat .ply (the INRIA 3DGS layout).
_SPLAT_PROPERTIES = {"f_dc_0", "opacity", "scale_0", "rot_0"}


def ply_kind(path: Path) -> str | None:
    """What a .ply without faces is, from its header: "a 3D Gaussian splat (N Gaussians) ..." or
    "a point cloud (N points) ...", or None when it has faces (or is not readable as PLY)."""
    counts, props = read_ply_header(path)
    if counts is None or counts.get("face", 0) > 0:
        return None
    n = counts.get("vertex", 0)
    props = props.get("vertex", set())
    if _SPLAT_PROPERTIES <= props:
        return (f"a 3D Gaussian splat ({n} Gaussians, no faces); load splat scenes as splats (not supported as "
                "a mesh)")
    return f"a point cloud ({n} points, no faces); reconstruct a surface from it first (e.g. Poisson in Open3D)"


def read_ply_header(path: Path) -> tuple[dict | None, dict]:
    """A PLY header's element counts and property names -> ({element: count}, {element: {names}}),
    (None, {}) when the file does not start like a PLY. Reads the header only (a splat is large)."""
    counts: dict[str, int] = {}
    props: dict[str, set] = {}
    try:
        with open(path, "rb") as fh:
            if fh.readline().strip() != b"ply":
                return None, {}
            cur = None
            for _ in range(10000):
                words = fh.readline().decode("ascii", "replace").split()
                if not words:
                    continue
                if words[0] == "end_header":
                    return counts, props
                if words[0] == "element" and len(words) >= 3:
                    cur = words[1]
                    counts[cur] = int(words[2])
                    props[cur] = set()
                elif words[0] == "property" and cur is not None:
                    props[cur].add(words[-1])
    except (OSError, ValueError):
        pass
    return None, {}


def missing_texture(path: Path) -> str | None:
    """The first texture an .obj's material library or a .gltf names that does not exist, else None."""
    import json
    import re

    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            for lib in re.findall(r"^mtllib\s+(.+?)\s*$", path.read_text(errors="replace"), re.M):
                mtl = path.parent / lib
                if not mtl.exists():
                    return str(mtl)
                for tex in re.findall(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl.read_text(errors="replace"), re.M):
                    if not (mtl.parent / tex).exists():
                        return f"{mtl.parent / tex} (named by {mtl.name})"
        elif suffix == ".gltf":
            doc = json.loads(path.read_text())
            for img in doc.get("images", []):
                uri = img.get("uri", "")
                if uri and not uri.startswith("data:") and not (path.parent / uri).exists():
                    return str(path.parent / uri)
    except (OSError, ValueError):
        return None  # unreadable: trimesh says what is wrong with it
    return None


def ply_face_labels(mesh) -> np.ndarray | None:
    """(F,) uint8 per-face `label` of a PLY, or None."""
    face_attrs = getattr(mesh, "metadata", {}).get("_ply_raw", {}).get("face", {}).get("data")
    if face_attrs is not None and "label" in (getattr(face_attrs, "dtype", np.dtype([])).names or ()):
        return np.asarray(face_attrs["label"], np.uint8).reshape(-1)
    return None


def mesh_appearance(mesh, path: Path):
    """TexturedAppearance where the mesh has UVs and a texture image, else face colours (vertex
    colours averaged per face by trimesh), else a neutral grey."""
    visual = mesh.visual
    uv = getattr(visual, "uv", None)
    mat = getattr(visual, "material", None)
    image = None if mat is None else (getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None))
    if uv is not None and image is not None and len(uv) == len(mesh.vertices):
        tex = np.asarray(image.convert("RGB"), np.float32) / 255.0
        return TexturedAppearance(np.asarray(uv, np.float32)[np.asarray(mesh.faces)], srgb_to_linear(tex))
    try:
        fc = np.asarray(visual.face_colors)[:, :3] / 255.0
    except Exception:  # no colour information: a neutral grey
        fc = np.full((len(mesh.faces), 3), 0.7)
    return MeshAppearance(srgb_to_linear(fc))


def dataset_scene(path: Path, *, backend: str = "auto", up="auto", metres_per_unit: float | None = None) -> Scene:
    """A posed-image dataset: its cameras are the path; its geometry is its mesh.ply if it has
    one (a `geoweather gen` dataset carries its ground truth), else it must be reconstructed.
    Its cameras (and its metric depth, where it has some) estimate the scene frame."""
    from ..io.transforms import read_transforms

    cams, frames, doc = read_transforms(path / "transforms.json")  # validates: one-line errors
    mesh = path / "mesh.ply"
    if not mesh.exists():
        raise ConfigError(f"{path}: a dataset without a mesh; reconstruct it first (geoweather reconstruct {path} --out RUN)")
    views = [] if metres_per_unit is not None else dataset_depth_views(path, cams, frames, doc)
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


def dataset_depth_views(path: Path, cams: list, frames: list[dict], doc: dict) -> list:
    """Up to DEPTH_VIEWS (camera, z-depth in metres (H, W)) pairs of a dataset with depth files."""
    from ..io.dataset import read_depth

    idx = [i for i, fr in enumerate(frames) if fr.get("depth_file_path")]
    if not idx:
        return []
    scale = float(doc.get("depth_unit_scale_factor", 1e-3))
    pick = [idx[int(k)] for k in np.unique(np.linspace(0, len(idx) - 1, min(DEPTH_VIEWS, len(idx))).round())]
    views = []
    for i in pick:
        d = read_depth(path / frames[i]["depth_file_path"], scale=scale)
        cam = cams[i] if d.shape == (cams[i].height, cams[i].width) else cams[i].resized(d.shape[1], d.shape[0])
        views.append((cam, d))
    return views
