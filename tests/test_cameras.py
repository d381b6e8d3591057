import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError


def test_look_at_uses_opencv_axes():
    cam = Camera.look_at([0, 0, 0], [10, 0, 0], width=64, height=48)
    x, y, z = cam.c2w[:3, 0], cam.c2w[:3, 1], cam.c2w[:3, 2]
    np.testing.assert_allclose(z, [1, 0, 0], atol=1e-12)  # forward
    np.testing.assert_allclose(y, [0, 0, -1], atol=1e-12)  # down is -Z (world up is +Z)
    np.testing.assert_allclose(x, [0, -1, 0], atol=1e-12)  # right = forward x up
    assert np.linalg.det(cam.c2w[:3, :3]) == pytest.approx(1.0)


def test_centre_pixel_ray_is_forward_and_pixel_centres_at_half():
    cam = Camera.look_at([1, 2, 3], [1, 12, 3], width=4, height=2)
    _, d = cam.rays()
    mid = 0.5 * (d[0, 1] + d[1, 2])  # rays at (1.5, 0.5) and (2.5, 1.5) straddle the centre
    np.testing.assert_allclose(mid / np.linalg.norm(mid), cam.forward, atol=1e-6)


def test_project_inverts_rays():
    cam = Camera.look_at([0, -5, 2], [0, 5, 0], width=32, height=24, fov_y_deg=70)
    o, d = cam.rays()
    pts = o + d.reshape(-1, 3) * 7.5
    uv, z = cam.project(pts)
    ys, xs = np.mgrid[0:24, 0:32]
    np.testing.assert_allclose(uv[:, 0], xs.ravel() + 0.5, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], ys.ravel() + 0.5, atol=1e-3)
    assert (z > 0).all()


def test_resized_keeps_field_of_view():
    cam = Camera.look_at([0, 0, 0], [1, 0, 0], width=64, height=48)
    big = cam.resized(128, 96)
    _, d1 = cam.rays()
    _, d2 = big.rays()
    np.testing.assert_allclose(d1[0, 0], d2[:2, :2].reshape(-1, 3).mean(0) / np.linalg.norm(d2[:2, :2].reshape(-1, 3).mean(0)), atol=1e-4)


def test_supersampled_rays_subdivide_pixels():
    cam = Camera.look_at([0, 0, 0], [1, 0, 0], width=8, height=6)
    _, d = cam.rays(supersample=2)
    assert d.shape == (12, 16, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("bad", [np.full((4, 4), np.nan), np.zeros((4, 4)), np.eye(3)])
def test_degenerate_or_non_finite_pose_is_an_error(bad):
    with pytest.raises(ConfigError, match="camera.c2w"):
        Camera(50, 50, 16, 12, 32, 24, bad)


def test_non_positive_focal_is_an_error():
    with pytest.raises(ConfigError, match="camera.fx"):
        Camera(0, 50, 16, 12, 32, 24, np.eye(4))


@pytest.mark.parametrize("s", [1, 2, 3])
def test_rays_kernel_matches_numpy_einsum_bit_for_bit(s):
    """The parallel rotation of the cached camera-space rays gives einsum's float32 values."""
    c2w = np.eye(4)
    ang = 0.7
    c2w[:3, :3] = [[np.cos(ang), 0, np.sin(ang)], [0.1, 1, 0], [-np.sin(ang), 0, np.cos(ang)]]
    c2w[:3, :3] /= np.linalg.norm(c2w[:3, :3], axis=0)
    c2w[:3, 3] = [1.0, -2.0, 1.5]
    cam = Camera(fx=50.0, fy=50.0, cx=16.0, cy=9.0, width=32, height=18, c2w=c2w)
    (o1, d1), (o2, d2) = cam.rays(s), cam.rays_numpy(s)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(d1, d2)
