"""geoweather `Camera` (OpenCV axes) <-> VTK camera, and camera frustums as line geometry.

VTK's perspective camera (vtkCamera::ComputeProjectionTransform) is a frustum at the near plane
n with half-height h = n tan(view_angle / 2) and half-width a h (a: the viewport's aspect, or
the explicit aspect ratio), shifted by the window centre (wx, wy):
x in [(wx - 1) a h, (wx + 1) a h]. So a point on the optical axis lands at NDC (-wx, -wy),
and NDC [-1, 1] spans the viewport's pixels [0, W] (x right) and [0, H] (y up from the bottom).
In OpenCV pixels (y down, pixel centres at +0.5, the same continuous coordinates):

    fy = (H / 2) / tan(view_angle / 2)      fx = (W / 2) / (a tan(view_angle / 2))
    cx = (1 - wx) W / 2                    cy = (1 + wy) H / 2

and the camera axes are x = down x forward, y = down = -view_up (made orthogonal to forward),
z = forward = unit(focal_point - position). Both ways are exact up to float64 rounding.

`vtk_camera` below is any vtkCamera (pyvista's Camera is one); this module imports no VTK.
"""
from __future__ import annotations

import math

import numpy as np

from geoweather.cameras import Camera
from geoweather.config import ConfigError

# A relative difference of fx and fy below this is a square pixel: VTK's own aspect is used
# instead of an explicit one, so that later window resizes keep the view undistorted.
_SQUARE_PIXEL_RTOL = 1e-12


def camera_to_vtk(cam: Camera, vtk_camera, viewport_size: tuple[int, int], *, focal_distance_m: float = 10.0) -> None:
    """Point `vtk_camera` so that a viewport of `viewport_size` (W, H) pixels shows exactly
    what `cam` sees (its intrinsics are rescaled to that size, as `Camera.resized` does).

    focal_distance_m: where the focal point goes along the view (VTK rotates about it).
    """
    vw, vh = (int(x) for x in viewport_size)
    c = cam.resized(vw, vh) if (vw, vh) != (cam.width, cam.height) else cam
    rot = c.c2w[:3, :3]
    eye = c.c2w[:3, 3]
    forward = rot[:, 2] / np.linalg.norm(rot[:, 2])
    down = rot[:, 1] / np.linalg.norm(rot[:, 1])
    vtk_camera.SetParallelProjection(False)
    vtk_camera.SetPosition(*eye)
    vtk_camera.SetFocalPoint(*(eye + focal_distance_m * forward))
    vtk_camera.SetViewUp(*(-down))
    vtk_camera.SetUseHorizontalViewAngle(False)
    vtk_camera.SetViewAngle(math.degrees(2.0 * math.atan(0.5 * vh / c.fy)))
    if abs(c.fx - c.fy) > _SQUARE_PIXEL_RTOL * c.fy:
        # Non-square pixels: VTK's half-width is a h, so a = (W / H) (fy / fx).
        vtk_camera.SetUseExplicitAspectRatio(True)
        vtk_camera.SetExplicitAspectRatio((vw / vh) * (c.fy / c.fx))
    else:
        vtk_camera.SetUseExplicitAspectRatio(False)
    vtk_camera.SetWindowCenter(1.0 - 2.0 * c.cx / vw, 2.0 * c.cy / vh - 1.0)


def camera_from_vtk(vtk_camera, viewport_size: tuple[int, int], *, size: tuple[int, int] | None = None) -> Camera:
    """The pinhole `Camera` that `vtk_camera` is in a viewport of `viewport_size` (W, H) pixels,
    rescaled to `size` (W, H) if given (same field of view)."""
    if vtk_camera.GetParallelProjection():
        raise ConfigError("viewer: a parallel projection is not a pinhole camera (switch it off to render)")
    if any(abs(s) > 0 for s in vtk_camera.GetViewShear()[:2]):  # (dx/dz, dy/dz, centre)
        raise ConfigError("viewer: a sheared VTK camera has no pinhole equivalent")
    vw, vh = (int(x) for x in viewport_size)
    eye = np.asarray(vtk_camera.GetPosition(), np.float64)
    forward = np.asarray(vtk_camera.GetFocalPoint(), np.float64) - eye
    n = np.linalg.norm(forward)
    if n == 0:
        raise ConfigError("viewer: camera position and focal point coincide")
    forward /= n
    up = np.asarray(vtk_camera.GetViewUp(), np.float64)
    up = up - (up @ forward) * forward  # VTK orthogonalizes the view-up the same way
    nu = np.linalg.norm(up)
    if nu < 1e-12:
        raise ConfigError("viewer: view-up is parallel to the view direction")
    down = -up / nu
    right = np.cross(down, forward)  # OpenCV: x = y x z
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, eye

    tan_half = math.tan(math.radians(vtk_camera.GetViewAngle()) / 2.0)
    aspect = vtk_camera.GetExplicitAspectRatio() if vtk_camera.GetUseExplicitAspectRatio() else vw / vh
    if vtk_camera.GetUseHorizontalViewAngle():
        # the angle spans the width: half-width = tan, half-height = tan / a
        fx = 0.5 * vw / tan_half
        fy = 0.5 * vh * aspect / tan_half
    else:
        fy = 0.5 * vh / tan_half
        fx = 0.5 * vw / (aspect * tan_half)
    wx, wy = vtk_camera.GetWindowCenter()
    cam = Camera(fx, fy, (1.0 - wx) * vw / 2.0, (1.0 + wy) * vh / 2.0, vw, vh, c2w)
    if size is not None and tuple(size) != (vw, vh):
        cam = cam.resized(int(size[0]), int(size[1]))
    return cam


def frustum_lines(cameras, depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Wire frustums: apex and image corners at camera-space depth `depth_m`, per camera.

    -> points (5N, 3) float32 (apex, then corners at pixels (0,0), (W,0), (W,H), (0,H)),
       lines (8N, 2) int64 point indices (4 apex-corner edges, 4 rectangle edges).
    """
    pts, lines = [], []
    for k, c in enumerate(cameras):
        u = np.array([0.0, c.width, c.width, 0.0])
        v = np.array([0.0, 0.0, c.height, c.height])
        d_cam = np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones(4)], -1) * depth_m
        corners = d_cam @ c.c2w[:3, :3].T + c.c2w[:3, 3]
        pts.append(np.vstack([c.c2w[:3, 3], corners]))
        b = 5 * k
        lines += [(b, b + 1), (b, b + 2), (b, b + 3), (b, b + 4),
                  (b + 1, b + 2), (b + 2, b + 3), (b + 3, b + 4), (b + 4, b + 1)]
    if not pts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 2), np.int64)
    return np.vstack(pts).astype(np.float32), np.asarray(lines, np.int64)
