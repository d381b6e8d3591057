"""geoweather Camera <-> VTK camera: exact round trips, and VTK's own projection matrix puts
every point on the pixel `Camera.project` gives (the renderer's pinhole)."""
import math

import numpy as np
import pytest
import vtk
from hypothesis import given, settings
from hypothesis import strategies as st

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from viewers.camera import camera_from_vtk, camera_to_vtk, frustum_lines

DERANDOMIZED = settings(derandomize=True, max_examples=60, deadline=None)


def vtk_project(vtk_cam, size, points):
    """World points (N, 3) -> OpenCV pixel coordinates through VTK's composite projection
    matrix (what the GPU applies), NDC [-1, 1] -> pixels [0, W] x [H, 0]."""
    w, h = size
    m = np.array([[vtk_cam.GetCompositeProjectionTransformMatrix(w / h, -1, 1).GetElement(i, j)
                   for j in range(4)] for i in range(4)])
    p = np.c_[points, np.ones(len(points))] @ m.T
    ndc = p[:, :2] / p[:, 3:4]
    return np.stack([(ndc[:, 0] + 1) * w / 2, h - (ndc[:, 1] + 1) * h / 2], -1)


def scene_points(cam, rng, n=50):
    """Points in front of the camera, spread over (and past) its image."""
    uv = rng.uniform([-0.2 * cam.width, -0.2 * cam.height], [1.2 * cam.width, 1.2 * cam.height], (n, 2))
    z = rng.uniform(0.5, 80.0, n)
    d_cam = np.stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z], -1)
    return d_cam @ cam.c2w[:3, :3].T + cam.c2w[:3, 3]


poses = st.tuples(
    st.floats(-50, 50), st.floats(-50, 50), st.floats(0.1, 30),  # eye
    st.floats(-math.pi, math.pi),  # yaw
    st.floats(-1.45, 1.45),  # pitch, short of straight up/down
    st.floats(-math.pi, math.pi),  # roll
)


def posed_camera(pose, *, fx, fy, cx, cy, width, height):
    ex, ey, ez, yaw, pitch, roll = pose
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    look = Camera.look_at([ex, ey, ez], np.array([ex, ey, ez]) + fwd, width=width, height=height)
    r = look.c2w[:3, :3]
    c, s = math.cos(roll), math.sin(roll)
    roll_m = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # about the optical axis
    c2w = np.eye(4)
    c2w[:3, :3] = r @ roll_m
    c2w[:3, 3] = [ex, ey, ez]
    return Camera(fx, fy, cx, cy, width, height, c2w)


@DERANDOMIZED
@given(pose=poses, fov=st.floats(10, 120), aspect=st.floats(0.8, 1.25),
       cx=st.floats(0.3, 0.7), cy=st.floats(0.3, 0.7), size=st.sampled_from([(64, 48), (160, 90), (33, 77)]))
def test_camera_to_vtk_and_back_is_exact(pose, fov, aspect, cx, cy, size):
    w, h = size
    fy = 0.5 * h / math.tan(math.radians(fov) / 2)
    cam = posed_camera(pose, fx=fy * aspect, fy=fy, cx=cx * w, cy=cy * h, width=w, height=h)
    vc = vtk.vtkCamera()
    camera_to_vtk(cam, vc, (w, h))
    back = camera_from_vtk(vc, (w, h))
    np.testing.assert_allclose(back.c2w, cam.c2w, atol=1e-9)
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [cam.fx, cam.fy, cam.cx, cam.cy], rtol=1e-9)
    assert (back.width, back.height) == (w, h)


@DERANDOMIZED
@given(pose=poses, fov=st.floats(10, 120), aspect=st.floats(0.8, 1.25), cx=st.floats(0.3, 0.7), cy=st.floats(0.3, 0.7))
def test_vtk_projects_points_to_the_cameras_pixels(pose, fov, aspect, cx, cy):
    w, h = 160, 90
    fy = 0.5 * h / math.tan(math.radians(fov) / 2)
    cam = posed_camera(pose, fx=fy * aspect, fy=fy, cx=cx * w, cy=cy * h, width=w, height=h)
    vc = vtk.vtkCamera()
    camera_to_vtk(cam, vc, (w, h))
    vc.SetClippingRange(0.1, 1000.0)
    pts = scene_points(cam, np.random.default_rng(0))
    uv, _ = cam.project(pts)
    np.testing.assert_allclose(vtk_project(vc, (w, h), pts), uv, atol=1e-6)


def test_a_camera_shown_in_a_larger_viewport_keeps_its_view():
    """A 64x48 camera in a 128x96 viewport: the same point at twice the pixel coordinates."""
    cam = Camera.look_at([2, -6, 3], [0, 0, 1], width=64, height=48, fov_y_deg=50)
    vc = vtk.vtkCamera()
    camera_to_vtk(cam, vc, (128, 96))
    vc.SetClippingRange(0.1, 1000.0)
    pts = scene_points(cam, np.random.default_rng(1))
    np.testing.assert_allclose(vtk_project(vc, (128, 96), pts), 2 * cam.project(pts)[0], atol=1e-6)
    back = camera_from_vtk(vc, (128, 96), size=(64, 48))
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [cam.fx, cam.fy, cam.cx, cam.cy], rtol=1e-12)


@pytest.mark.parametrize("horizontal", [False, True])
def test_an_interactively_moved_vtk_camera_converts_to_the_pinhole_vtk_draws(horizontal):
    """Whatever a user did in VTK (orbit, zoom, shifted window centre, a horizontal view angle),
    the converted Camera projects like VTK."""
    w, h = 120, 80
    vc = vtk.vtkCamera()
    vc.SetPosition(10, -20, 8)
    vc.SetFocalPoint(0, 0, 1)
    vc.SetViewUp(0, 0, 1)
    vc.Azimuth(33)
    vc.Elevation(-12)
    vc.Roll(7)
    vc.Zoom(1.7)
    vc.SetWindowCenter(0.15, -0.2)
    vc.SetUseHorizontalViewAngle(horizontal)
    vc.SetClippingRange(0.1, 1000.0)
    cam = camera_from_vtk(vc, (w, h))
    pts = scene_points(cam, np.random.default_rng(2))
    np.testing.assert_allclose(cam.project(pts)[0], vtk_project(vc, (w, h), pts), atol=1e-6)
    # and back again: the same projection
    vc2 = vtk.vtkCamera()
    camera_to_vtk(cam, vc2, (w, h))
    vc2.SetClippingRange(0.1, 1000.0)
    np.testing.assert_allclose(vtk_project(vc2, (w, h), pts), vtk_project(vc, (w, h), pts), atol=1e-6)


def test_parallel_projection_has_no_pinhole():
    vc = vtk.vtkCamera()
    vc.SetParallelProjection(True)
    with pytest.raises(ConfigError, match="parallel"):
        camera_from_vtk(vc, (64, 48))


def test_view_up_along_the_view_direction_is_an_error():
    vc = vtk.vtkCamera()
    vc.SetPosition(0, 0, 10)
    vc.SetFocalPoint(0, 0, 0)
    vc.SetViewUp(0, 0, 1)  # VTK would orthogonalize this to nothing
    with pytest.raises(ConfigError, match="view-up"):
        camera_from_vtk(vc, (64, 48))


def test_frustum_corners_lie_on_the_image_corners_at_the_given_depth():
    cams = [Camera.look_at([0, 0, 2], [5, 1, 1], width=64, height=48),
            Camera(50, 60, 30, 20, 64, 48, Camera.look_at([3, 3, 3], [0, 0, 0], width=64, height=48).c2w)]
    pts, lines = frustum_lines(cams, 1.5)
    assert pts.shape == (10, 3) and lines.shape == (16, 2)
    for k, cam in enumerate(cams):
        np.testing.assert_allclose(pts[5 * k], cam.origin, atol=1e-5)
        uv, z = cam.project(pts[5 * k + 1: 5 * k + 5])
        np.testing.assert_allclose(uv, [[0, 0], [64, 0], [64, 48], [0, 48]], atol=1e-3)
        np.testing.assert_allclose(z, 1.5, atol=1e-5)
    assert frustum_lines([], 1.0)[0].shape == (0, 3)
