"""Scene and preview geometry as pyvista data, and the media tint of the raster view.

Colours: geoweather keeps linear RGB; VTK draws what it is given as display (sRGB) values, so
colours are encoded to sRGB uint8 here, after any tint. The tint is the layers' own media:
`medium.attenuate(albedo, eye, dirs, distance)` per face centroid (scene) or vertex (items),
Beer–Lambert with the same formulas the renderer applies to a camera segment.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pyvista as pv

from geoweather.conventions import to_uint8_srgb
from geoweather.rays import Hits
from geoweather.scene import Scene

from .preview import PreviewItem

FALLBACK_ALBEDO = 0.7
"""Grey of faces whose appearance has no albedo (an appearance without `albedo`)."""


def scene_face_albedo(scene: Scene) -> np.ndarray:
    """(F, 3) float32 linear albedo of every scene face, asked of the appearance at centroids."""
    hits = _centroid_hits(scene)
    if hits is None:
        return np.zeros((0, 3), np.float32)
    albedo = getattr(scene.appearance, "albedo", None)
    if albedo is None:
        return np.full((scene.n_faces, 3), FALLBACK_ALBEDO, np.float32)
    return np.clip(np.asarray(albedo(hits), np.float32), 0.0, 1.0)


def scene_face_radiance(scene: Scene) -> np.ndarray:
    """(F, 3) float32 linear radiance of every scene face under the scene's own sun and sky, as
    the renderer shades it (shadow rays included), seen head-on from the side its normal faces.

    Exact for view-independent appearances (mesh colours); for a radiance field, the colour of
    the face seen along its normal. Weather geometry casts no shadows here."""
    from geoweather.render.tracer import Tracer

    hits = _centroid_hits(scene)
    if hits is None:
        return np.zeros((0, 3), np.float32)
    dirs = -hits.normal
    origins = hits.point + hits.normal  # 1 m in front of the face; only the direction matters
    return np.asarray(scene.appearance.shade(Tracer(scene, []), origins, dirs, hits), np.float32)


def _centroid_hits(scene: Scene) -> Hits | None:
    """A hit at the centroid of every scene face (None for an empty scene)."""
    f = scene.n_faces
    if f == 0:
        return None
    return Hits(
        t=np.ones(f, np.float32),
        face=np.arange(f, dtype=np.int64),
        bary=np.full((f, 2), 1.0 / 3.0, np.float32),
        normal=scene.caster.face_normals,
        point=face_centroids(scene.vertices, scene.faces),
    )


def face_centroids(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float32."""
    return vertices[faces].mean(axis=1).astype(np.float32)


def triangles_polydata(vertices: np.ndarray, faces: np.ndarray) -> pv.PolyData:
    return pv.PolyData.from_regular_faces(np.asarray(vertices, np.float32), np.asarray(faces, np.int64))


def points_polydata(vertices: np.ndarray) -> pv.PolyData:
    return pv.PolyData(np.asarray(vertices, np.float32))


def item_polydata(item: PreviewItem) -> pv.PolyData:
    if item.kind == "mesh":
        return triangles_polydata(item.vertices, item.faces)
    return points_polydata(item.vertices)


def polyline(points: np.ndarray, lines: np.ndarray) -> pv.PolyData:
    """Line segments (L, 2) over points (P, 3) as PolyData."""
    cells = np.hstack([np.full((len(lines), 1), 2), lines]).ravel() if len(lines) else None
    return pv.PolyData(np.asarray(points, np.float32), lines=cells)  # no vertex cells, only lines


def tinted(albedo: np.ndarray, points: np.ndarray, eye: np.ndarray, media: Sequence) -> np.ndarray:
    """Linear colours (N, 3) seen from `eye` through every medium, -> sRGB uint8 (N, 3).

    albedo: (N, 3) linear; points: (N, 3) world positions the colours sit at; media: objects
    with attenuate(rgb, origins, dirs, dist) (geoweather.weather.base.Medium)."""
    rgb = np.asarray(albedo, np.float32)
    if media and len(points):
        d = np.asarray(points, np.float32) - np.asarray(eye, np.float32)
        dist = np.linalg.norm(d, axis=1)
        # a point at the eye has no direction; any unit vector will do for a zero-length segment
        dirs = np.divide(d, dist[:, None], out=np.tile(np.float32([0, 0, 1]), (len(d), 1)), where=dist[:, None] > 0)
        origins = np.broadcast_to(np.asarray(eye, np.float32), d.shape)
        for m in media:
            rgb = m.attenuate(rgb, origins, dirs, dist)
    return to_uint8_srgb(np.asarray(rgb, np.float32).reshape(-1, 1, 3)).reshape(-1, 3)


def background_colors(scene: Scene, eye: np.ndarray, media: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """sRGB floats (3,) of the sky at the horizon and the zenith, through the media to infinity.

    The 3D view's background gradient (bottom, top): what a sky pixel of the frame shows there."""
    up = np.asarray(scene.up, np.float32)
    horizontal = np.cross(up, [1.0, 0.0, 0.0]).astype(np.float32)
    if np.linalg.norm(horizontal) < 1e-6:  # up along x: any other horizontal direction
        horizontal = np.cross(up, [0.0, 1.0, 0.0]).astype(np.float32)
    horizontal /= np.linalg.norm(horizontal)
    dirs = np.stack([horizontal, up]).astype(np.float32)
    rgb = scene.sky.radiance(dirs, scene.up).astype(np.float32)
    origins = np.broadcast_to(np.asarray(eye, np.float32), dirs.shape)
    for m in media:
        rgb = m.attenuate(rgb, origins, dirs, np.full(2, np.inf, np.float32))
    srgb = to_uint8_srgb(rgb.reshape(1, 2, 3)).reshape(2, 3) / 255.0
    return srgb[0], srgb[1]
