"""A tiny synthetic dataset for the field's tests: one box on a ground square, under a sky.

Rendered with the project's RayCaster: each face has a flat albedo (the box's sides differ),
Lambert-shaded by a fixed sun, so colour does not depend on the view; the sky is a vertical
gradient. Written as a nerfstudio dataset (sRGB PNGs, OpenGL c2w) with z-depth and semantics.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoweather.cameras import Camera
from geoweather.conventions import LABELS, OPENCV_TO_OPENGL, to_uint8_srgb
from geoweather.rays import RayCaster

SUN = np.array([0.4, 0.3, 0.866]) / np.linalg.norm([0.4, 0.3, 0.866])
BOX_MIN, BOX_MAX = np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])
GROUND_HALF = 2.0
# The box reaches 1 m below the ground: a half-transparent ground would then render too deep, so
# depth and colour cannot be explained by the background showing through it.
AABB = np.array([[-GROUND_HALF, -GROUND_HALF, -1.0], [GROUND_HALF, GROUND_HALF, 1.5]])


@dataclass(frozen=True)
class BoxScene:
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int64
    albedo: np.ndarray  # (F, 3) linear
    labels: np.ndarray  # (F,) int


def box_scene() -> BoxScene:
    lo, hi = BOX_MIN, BOX_MAX
    corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    # Quads (outward winding) of the box: -x, +x, -y, +y, +z (the bottom lies on the ground).
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (4, 5, 7, 6)]
    colours = [(0.8, 0.2, 0.1), (0.1, 0.6, 0.2), (0.2, 0.3, 0.8), (0.8, 0.7, 0.1), (0.7, 0.7, 0.7)]
    g = GROUND_HALF
    ground = np.array([[-g, -g, 0.0], [g, -g, 0.0], [g, g, 0.0], [-g, g, 0.0]])
    verts = np.vstack([corners, ground]).astype(np.float32)
    faces, albedo, labels = [], [], []
    for q, c in zip(quads, colours):
        faces += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
        albedo += [c, c]
        labels += [LABELS["building"]] * 2
    faces += [(8, 9, 10), (8, 10, 11)]
    albedo += [(0.35, 0.33, 0.3)] * 2
    labels += [LABELS["road"]] * 2
    return BoxScene(verts, np.array(faces, np.int64), np.array(albedo, np.float32), np.array(labels))


def ring_cameras(n: int, *, width: int = 32, height: int = 24, radius: float = 3.2, height_m: float = 1.6) -> list[Camera]:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        eye = [radius * np.cos(a), radius * np.sin(a), height_m + 0.3 * np.sin(3 * a)]
        cams.append(Camera.look_at(eye, [0.0, 0.0, 0.4], width=width, height=height, fov_y_deg=50.0))
    return cams


def sky_colour(dirs: np.ndarray) -> np.ndarray:
    up = np.clip(dirs[..., 2:3], 0.0, 1.0)
    return (np.array([0.55, 0.7, 0.9]) * (1 - up) + np.array([0.2, 0.35, 0.75]) * up).astype(np.float32)


@dataclass(frozen=True)
class Views:
    rgb: np.ndarray  # (N, H, W, 3) linear
    depth: np.ndarray  # (N, H, W) z-depth, inf on sky
    labels: np.ndarray  # (N, H, W) int


def render_views(scene: BoxScene, cameras: list[Camera]) -> Views:
    caster = RayCaster(scene.vertices, scene.faces)
    normals = caster.face_normals
    rgbs, depths, labels = [], [], []
    for cam in cameras:
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        hits = caster.intersect(o, d)
        hit = hits.hit
        f = np.where(hit, hits.face, 0)
        shade = 0.35 + 0.65 * np.clip(normals[f] @ SUN, 0.0, 1.0)
        rgb = np.where(hit[:, None], scene.albedo[f] * shade[:, None], sky_colour(d))
        z = np.where(hit, hits.t * (d @ cam.forward), np.inf)  # sky: inf, as `geoweather gen` writes
        lab = np.where(hit, scene.labels[f], LABELS["sky"])
        rgbs.append(rgb.reshape(cam.height, cam.width, 3))
        depths.append(z.reshape(cam.height, cam.width))
        labels.append(lab.reshape(cam.height, cam.width))
    return Views(np.stack(rgbs).astype(np.float32), np.stack(depths).astype(np.float32), np.stack(labels))


def write_box_dataset(folder: Path, n_views: int = 24, *, width: int = 32, height: int = 24, every_test: int = 6) -> Path:
    """Write the box scene as a nerfstudio dataset under `folder`; every `every_test`-th view is 'test'."""
    import cv2

    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    (folder / "semantics").mkdir(exist_ok=True)
    cams = ring_cameras(n_views, width=width, height=height)
    views = render_views(box_scene(), cams)
    frames = []
    for i, cam in enumerate(cams):
        name = f"images/{i:03d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(to_uint8_srgb(views.rgb[i]), cv2.COLOR_RGB2BGR))
        np.save(folder / f"depth/{i:03d}.npy", views.depth[i])
        cv2.imwrite(str(folder / f"semantics/{i:03d}.png"), views.labels[i].astype(np.uint8))
        frames.append(
            {
                "file_path": name,
                "depth_file_path": f"depth/{i:03d}.npy",
                "semantics_file_path": f"semantics/{i:03d}.png",
                "transform_matrix": (cam.c2w @ OPENCV_TO_OPENGL).tolist(),
            }
        )
    c = cams[0]
    names = [f["file_path"] for f in frames]
    meta = {
        "fl_x": c.fx,
        "fl_y": c.fy,
        "cx": c.cx,
        "cy": c.cy,
        "w": c.width,
        "h": c.height,
        "camera_model": "OPENCV",
        "aabb": AABB.tolist(),
        "frames": frames,
        "train_filenames": [n for i, n in enumerate(names) if i % every_test],
        "test_filenames": [n for i, n in enumerate(names) if not i % every_test],
    }
    (folder / "transforms.json").write_text(json.dumps(meta, indent=1))
    return folder


def write_rgba_box_dataset(folder: Path, n_views: int = 24, **kw) -> Path:
    """The box dataset as an object capture with its background removed: RGBA PNGs whose sky is
    alpha 0 over black (NeRF-synthetic's layout), no depth, no semantics."""
    import cv2

    folder = write_box_dataset(folder, n_views, **kw)
    meta = json.loads((folder / "transforms.json").read_text())
    for fr in meta["frames"]:
        p = folder / fr["file_path"]
        bgr = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        sky = cv2.imread(str(folder / fr.pop("semantics_file_path")), cv2.IMREAD_UNCHANGED) == LABELS["sky"]
        fr.pop("depth_file_path")
        bgr[sky] = 0
        cv2.imwrite(str(p), np.dstack([bgr, np.where(sky, 0, 255).astype(np.uint8)]))
    (folder / "transforms.json").write_text(json.dumps(meta, indent=1))
    return folder
