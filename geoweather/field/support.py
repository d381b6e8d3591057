"""Where the training cameras constrain the field: each point's share of the training frustums
that contain it and its distance to the nearest training camera, held on a grid over the box.

Density that few training frustums contain, close to a camera, is a classic floater (Mip-NeRF 360,
Barron et al. 2022, Sec. 5; Philip and Deschaintre 2023, "Floaters No More"; FreeNeRF's occlusion
term, Yang et al. 2023): the view it sits in front of explains its pixels with it, and hardly any
other view can contradict it. `losses.near_camera_loss` prices the weight rendered there.

The grid is the fast path: a point reads its cell (nearest cell centre). `frustum_support_reference`
projects every point into every camera and defines what the grid approximates; the grid holds the
reference's values at its cell centres, so the two differ only within a cell of a frustum's side
(or of a change in the nearest camera), and less as `cells` grows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..cameras import Camera
from ..config import ConfigError

_CHUNK = 1 << 16
"""Cell centres projected at a time (a chunk times the cameras of float64 coordinates)."""


@dataclass(frozen=True)
class Support:
    """What the training cameras give some points: torch tensors from the grid (`FrustumSupport.at`),
    numpy arrays from the reference (`frustum_support_reference`)."""

    share: torch.Tensor | np.ndarray  # (N,) share of the cameras whose frustum holds the point, in [0, 1]
    nearest_m: torch.Tensor | np.ndarray  # (N,) distance to the nearest camera centre


@dataclass(frozen=True)
class FrustumSupport:
    """Frustum share and nearest-camera distance on a grid of cells over a box."""

    share: torch.Tensor  # (nx, ny, nz) float32 in [0, 1]: share of the cameras whose frustum holds the cell centre
    nearest_m: torch.Tensor  # (nx, ny, nz) float32: distance of the cell centre to the nearest camera centre
    lo: torch.Tensor  # (3,) float32, the box's low corner
    cell_m: torch.Tensor  # (3,) float32, the cells' size along each axis

    def at(self, points: torch.Tensor) -> Support:
        """The support at world points (M, 3), each read from its cell; points outside the box
        read the nearest boundary cell."""
        res = torch.tensor(self.share.shape, device=points.device)
        idx = torch.floor((points - self.lo.to(points.device)) / self.cell_m.to(points.device)).long()
        idx = torch.minimum(idx.clamp_min(0), res - 1)
        flat = (idx[:, 0] * res[1] + idx[:, 1]) * res[2] + idx[:, 2]
        return Support(self.share.to(points.device).reshape(-1)[flat], self.nearest_m.to(points.device).reshape(-1)[flat])


def grid_cells(aabb: np.ndarray, cells: int) -> tuple[int, int, int]:
    """Cells along each axis: `cells` along the box's longest side, cubes (at least 1 a side)."""
    ext = np.asarray(aabb, np.float64).reshape(2, 3)
    size = ext[1] - ext[0]
    if not (size > 0).all():
        raise ConfigError(f"frustum support: the box {ext.tolist()} has no volume")
    return tuple(max(1, int(np.ceil(cells * s / size.max() - 1e-9))) for s in size)


def frustum_support_reference(cameras: list[Camera], points: np.ndarray) -> Support:
    """The support of world points (N, 3) (numpy, float64): the share of `cameras` that have the
    point in front of them (z > 0) and inside their image (pixel coordinates in [0, W) x [0, H)),
    and its distance to the nearest camera centre. float64 throughout."""
    if not cameras:
        raise ConfigError("frustum support: no cameras")
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    inside = np.zeros(len(pts))
    nearest = np.full(len(pts), np.inf)
    for cam in cameras:
        uv, z = cam.project(pts)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        inside += ok
        nearest = np.minimum(nearest, np.linalg.norm(pts - cam.origin, axis=1))
    return Support(inside / len(cameras), nearest)


def frustum_support(cameras: list[Camera], aabb: np.ndarray, *, cells: int, device=None) -> FrustumSupport:
    """The grid of `frustum_support_reference` at the cell centres of `cells` cubes along the
    box `aabb` (2, 3)'s longest side (`grid_cells`)."""
    if int(cells) < 1:
        raise ConfigError(f"frustum support: cells must be >= 1, got {cells}")
    ext = np.asarray(aabb, np.float64).reshape(2, 3)
    res = grid_cells(ext, int(cells))
    cell = (ext[1] - ext[0]) / np.asarray(res)
    axes = [ext[0, k] + (np.arange(res[k]) + 0.5) * cell[k] for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    share, nearest = np.empty(len(centres)), np.empty(len(centres))
    for s in range(0, len(centres), _CHUNK):
        part = frustum_support_reference(cameras, centres[s:s + _CHUNK])
        share[s:s + _CHUNK], nearest[s:s + _CHUNK] = part.share, part.nearest_m
    return FrustumSupport(*(torch.tensor(np.asarray(a, np.float32), device=device)
                            for a in (share.reshape(res), nearest.reshape(res), ext[0], cell)))


__all__ = ["FrustumSupport", "Support", "frustum_support", "frustum_support_reference", "grid_cells"]
