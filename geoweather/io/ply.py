"""Labelled PLY: the one reader and the one writer of geoweather's meshes and point clouds.

Layout written (binary little-endian): a mesh is `vertex` (float x, y, z) and `face` (uchar-int
list `vertex_indices`, uchar `label` — the class id of `conventions.LABELS`); a point cloud is
`vertex` with float x, y, z, nx, ny, nz, uchar red, green, blue (sRGB) and uchar label. `geoweather
gen` writes a dataset's ground-truth mesh this way and `geoweather reconstruct` its mesh.ply and
points.ply. `read_mesh` reads any mesh trimesh reads (PLY, OBJ, glTF, OFF, STL) and picks up the
per-face `label` of a PLY that has one.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError
from .lfs import check_not_lfs_pointer

_PLY_HEADER = "ply\nformat binary_little_endian 1.0\n"


def labelled_mesh_bytes(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray) -> bytes:
    """Binary PLY of a triangle mesh with a uchar `label` per face.

    vertices (V, 3) float (written float32), faces (F, 3) int (written int32), face_labels (F,) uint8."""
    v = np.asarray(vertices).astype("<f4")
    header = (
        _PLY_HEADER
        + f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nproperty uchar label\nend_header\n"
    ).encode()
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,)), ("label", "u1")])
    rec["n"], rec["idx"], rec["label"] = 3, faces, face_labels
    return header + v.tobytes() + rec.tobytes()


def labelled_points_bytes(points: np.ndarray, normals: np.ndarray, colors_srgb8: np.ndarray, labels: np.ndarray) -> bytes:
    """Binary PLY of a point cloud: points (N, 3), unit normals (N, 3), sRGB colours (N, 3)
    uint8 and labels (N,) uint8."""
    n = len(points)
    header = (
        _PLY_HEADER
        + f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar label\nend_header\n"
    ).encode()
    rec = np.zeros(n, dtype=[("p", "<f4", (3,)), ("n", "<f4", (3,)), ("c", "u1", (3,)), ("label", "u1")])
    rec["p"], rec["n"], rec["label"] = points, normals, labels
    if n:
        rec["c"] = colors_srgb8
    return header + rec.tobytes()


@dataclass(frozen=True)
class MeshFile:
    """A mesh as read from a file.

    vertices (V, 3) and faces (F, 3) as the file holds them (trimesh's float64 / int64);
    face_labels (F,) uint8 where the file is a PLY with a per-face `label`, else None;
    face_colors (F, 3) float64 sRGB in [0, 1] where asked for and the mesh has colours, else None;
    uv (V, 2) float64 texture coordinates (v = 0 at the image's bottom row) and texture
    (H, W, 3) uint8 sRGB, where asked for and the mesh has a texture image (OBJ's map_Kd, glTF's
    baseColorTexture), else None."""

    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray | None
    face_colors: np.ndarray | None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None


def read_mesh(path: str | Path, *, colors: bool = False, textures: bool = False) -> MeshFile:
    """Read a mesh file (one clear ConfigError line when it cannot be read).

    colors: also read per-face colours (vertex colours are averaged onto faces by trimesh);
    textures: also read UVs and the texture image (a texture the file names but that is missing
    is a ConfigError naming it)."""
    import trimesh

    path = Path(path)
    check_not_lfs_pointer(path, "mesh")
    named = check_textures(path) if textures else []
    check_ascii_ply_faces(path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise ConfigError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise ConfigError(f"{path}: no triangles in mesh")
    labels = None
    face_attrs = getattr(mesh, "metadata", {}).get("_ply_raw", {}).get("face", {}).get("data")
    if face_attrs is not None and "label" in _field_names(face_attrs):
        labels = np.asarray(face_attrs["label"], np.uint8).reshape(-1)
        if len(labels) != len(mesh.faces):  # polygons (quads ...) triangulated by trimesh
            labels = _labels_per_triangle(labels, face_attrs, np.asarray(mesh.faces), path)
    fc = None
    if colors:
        try:
            fc = np.asarray(mesh.visual.face_colors)[:, :3] / 255.0
        except Exception:  # no colour information
            fc = None
    uv = tex = None
    if textures:
        uv = getattr(mesh.visual, "uv", None)
        mat = getattr(mesh.visual, "material", None)
        image = None if mat is None else (getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None))
        if uv is not None and image is not None and len(uv) == len(mesh.vertices):
            uv, tex = np.asarray(uv, np.float64), np.asarray(image.convert("RGB"), np.uint8)
        else:
            uv = None
            if named:
                print(f"geoweather: warning: {path}: texture {named[0]} is named but could not be applied "
                      f"({'no texture coordinates' if getattr(mesh.visual, 'uv', None) is None else 'not decoded'}); "
                      "the mesh is shaded with its colours instead", file=sys.stderr, flush=True)
    return MeshFile(vertices=mesh.vertices, faces=mesh.faces, face_labels=labels, face_colors=fc, uv=uv, texture=tex)


def named_textures(path: Path) -> list[tuple[Path, str]]:
    """The files an .obj's material libraries (and their map_Kd textures) or a .gltf's images name
    -> [(file, what names it)], in order; [] where the file cannot be read (trimesh then says what
    is wrong with it). A material library that is missing is listed but not looked into."""
    import json
    import re

    suffix = path.suffix.lower()
    out: list[tuple[Path, str]] = []
    try:
        if suffix == ".obj":
            for lib in re.findall(r"^mtllib\s+(.+?)\s*$", path.read_text(errors="replace"), re.M):
                mtl = path.parent / lib
                out.append((mtl, path.name))
                if mtl.is_file():
                    for tex in re.findall(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl.read_text(errors="replace"), re.M):
                        out.append((mtl.parent / tex, mtl.name))
        elif suffix == ".gltf":
            doc = json.loads(path.read_text())
            for img in doc.get("images", []):
                uri = img.get("uri", "")
                if uri and not uri.startswith("data:"):
                    out.append((path.parent / uri, path.name))
    except (OSError, ValueError):
        return []
    return out


def check_textures(path: Path) -> list[Path]:
    """ConfigError naming the first texture (or material library) `path` names that is missing or
    a Git LFS pointer; else the texture files it names."""
    found = []
    for f, by in named_textures(path):
        if not f.exists():
            raise ConfigError(f"{path}: texture file {f} (named by {by}) not found; put it where the file names it, "
                              "or remove the reference")
        check_not_lfs_pointer(f, f"texture named by {by}")
        if f.suffix.lower() != ".mtl":
            found.append(f)
    return found


_HEADER_MAX_BYTES = 1 << 16
"""A PLY header longer than this is not one geoweather writes or reads (3DGS headers are ~2 kB)."""


def check_ascii_ply_faces(path: Path) -> None:
    """An ASCII PLY's face lines must hold what the header declares: a list's count (>= 3 for a
    face) and that many indices, then the face's other properties. trimesh reads "255 0 1 2" as a
    triangle (it takes the first three indices); that file is refused, naming the face. Binary
    PLYs and other formats are left to the reader."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEADER_MAX_BYTES)
    except OSError:
        return
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return
    lines = head[:end].decode("ascii", "replace").splitlines()
    if not any(ln.split()[:2] == ["format", "ascii"] for ln in lines if ln.strip()):
        return
    elements: list[tuple[str, int, list[bool]]] = []  # (name, count, is_list per property)
    for ln in lines:
        w = ln.split()
        if len(w) >= 3 and w[0] == "element":
            try:
                elements.append((w[1], int(w[2]), []))
            except ValueError:
                raise ConfigError(f"{path}: element {w[1]}: count {w[2]!r} is not a whole number") from None
        elif len(w) >= 3 and w[0] == "property" and elements:
            elements[-1][2].append(w[1] == "list")
    if not any(name == "face" for name, _, _ in elements):
        return
    with open(path, "rb") as f:
        f.seek(end)
        f.readline()  # the rest of the end_header line
        for name, count, props in elements:
            for k in range(count):
                raw = f.readline()
                if name != "face":
                    continue
                tokens = raw.split()
                i = 0
                for is_list in props:
                    if i >= len(tokens):
                        break
                    if is_list:
                        try:
                            n = int(tokens[i])
                        except ValueError:
                            raise ConfigError(f"{path}: face {k}: vertex count {tokens[i].decode(errors='replace')!r} "
                                              "is not a whole number") from None
                        if n < 3:
                            raise ConfigError(f"{path}: face {k}: {n} vertices (a face needs at least 3)")
                        i += 1 + n
                    else:
                        i += 1
                if i != len(tokens):
                    raise ConfigError(f"{path}: face {k}: {len(tokens)} values on its line, the header's properties "
                                      f"need {i} (a vertex count that does not match its indices?)")
            if name == "face":
                return


def read_ply_header(path: str | Path) -> dict[str, list[str]] | None:
    """element name -> its property names, in file order, from a PLY's header; None when the
    file does not start with the PLY magic or its header does not end within 64 kB (not a PLY).
    Reads only the header: cheap enough for a scene source's sniffer."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEADER_MAX_BYTES)
    except OSError:
        return None
    if not head.startswith(b"ply\n") and not head.startswith(b"ply\r\n"):
        return None
    end = head.find(b"end_header")
    if end < 0:
        return None
    elements: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if len(words) >= 2 and words[0] == "element":
            current = elements.setdefault(words[1], [])
        elif len(words) >= 3 and words[0] == "property" and current is not None:
            current.append(words[-1])
    return elements


def _labels_per_triangle(labels: np.ndarray, face_attrs, triangles: np.ndarray, path: Path) -> np.ndarray:
    """Face labels (P,) of a PLY's polygons -> labels (F,) of the triangles trimesh made of them.

    trimesh (`geometry.triangulate_quads`) emits the triangles first, then each quad's (0, 1, 2)
    halves, then its (2, 3, 0) halves, then fans of larger polygons, polygon by polygon; the
    result is checked (every triangle's corners are corners of its polygon) rather than trusted."""
    names = _field_names(face_attrs)
    key = next((k for k in ("vertex_indices", "vertex_index") if k in names), None)
    if key is None:
        raise ConfigError(f"{path}: {len(labels)} face labels for {len(triangles)} triangles")
    polys = [np.asarray(p, np.int64).reshape(-1) for p in face_attrs[key]]
    sizes = np.array([len(p) for p in polys], np.int64)
    if len(polys) != len(labels) or (sizes < 3).any() or int((sizes - 2).sum()) != len(triangles):
        raise ConfigError(f"{path}: {len(labels)} face labels for {len(triangles)} triangles")
    tri, quad, big = (np.flatnonzero(sizes == 3), np.flatnonzero(sizes == 4), np.flatnonzero(sizes > 4))
    owner = np.concatenate([tri, quad, quad, np.repeat(big, sizes[big] - 2)])
    for t, p in zip(triangles, owner):
        if not np.isin(t, polys[p]).all():
            raise ConfigError(f"{path}: cannot match the triangles of polygon face {p} to its label")
    return labels[owner]


def _field_names(attrs) -> tuple[str, ...]:
    """Property names of a PLY element as trimesh keeps it: a structured array (triangles only)
    or a dict of arrays (ragged polygon lists)."""
    if isinstance(attrs, dict):
        return tuple(attrs)
    return getattr(getattr(attrs, "dtype", None), "names", None) or ()
