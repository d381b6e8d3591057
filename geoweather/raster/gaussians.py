"""A CPU Gaussian rasterizer (3DGS-style EWA splatting) with a depth test against the scene.

Three paths compute the same image model:

* `rasterize(..., backend="numba")` -- the fast forward pass: tiles, cut-off, early termination,
  through the tile kernel shared with the scene splats (`raster.tiles`, the particles' rules),
  a numba `parallel=True` kernel over 16x16 tiles. No gradients.
* `rasterize(..., backend="torch")` -- the same tiled algorithm in vectorised torch, through
  autograd (3DGS training and appearance decoders use it). Device and dtype follow the inputs.
* `rasterize_reference(...)` -- the definition of "correct": every Gaussian at every pixel, no
  tiles, no cut-off, no early termination, in plain torch.

The image model (shared by all three; Kerbl et al. 2023, "3D Gaussian Splatting", Eqs. 2-6):
  Sigma = R S S^T R^T                      3D covariance from scales S and rotation R (quats)
  Sigma' = J W Sigma W^T J^T + s I         EWA: W world->camera, J the pinhole Jacobian at the
                                           mean (Zwicker et al. 2002), s = `dilation_px2` a
                                           low-pass filter of one pixel's footprint (3DGS's 0.3)
  alpha_i(p) = min(alpha_max, o_i exp(-1/2 d^T Sigma'^-1 d)),  d = p - mu'_i (pixel centres +0.5)
  C(p) = sum_i c_i alpha_i T_i,  T_i = prod_{j<i} (1 - alpha_j)  front to back in camera z
A Gaussian takes part at pixel p only if its mean's camera z is in front of the scene there
(`scene_depth` is distance along the ray; it is converted to camera z first) and beyond the near
plane. The fast paths add three approximations, measured against the reference by the tests and
`geoweather bench`: the `sigma_cutoff` footprint, culling of footprints outside the image, and
early termination once T falls below `t_min`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from ..jit import numba
import numpy as np
import torch


from ..cameras import Camera
from ..config import ConfigError, check_positive, check_range
from ..conventions import PARTICLE_NEAR_M, PIXEL_CENTER
from .tiles import (TILE_PX, BinnedPairs, Footprints, TileRules, TileSet, TileState, bin_kernel, composite_kernel, depth_chunks,
                    empty_set, finish_kernel, no_layer, pack_footprints, pair_counts, tile_grid, tile_order)



# --- inputs and outputs -------------------------------------------------------------------
@dataclass(frozen=True)
class Gaussians:
    """N 3D Gaussians; torch tensors on one device, one floating dtype.

    means: (N, 3) world positions, metres. scales: (N, 3) standard deviations along the local
    axes, metres. quats: (N, 4) rotations local->world, (w, x, y, z), normalised on use.
    opacities: (N,) peak opacity in [0, 1]. colors: (N, 3) linear RGB.
    """

    means: torch.Tensor
    scales: torch.Tensor
    quats: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor

    def __post_init__(self) -> None:
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expect = {"means": (n, 3), "scales": (n, 3), "quats": (n, 4), "opacities": (n,), "colors": (n, 3)}
        for name, shape in expect.items():
            v = getattr(self, name)
            if not isinstance(v, torch.Tensor):
                raise ConfigError(f"Gaussians.{name}: expected a torch tensor, got {type(v).__name__}")
            if tuple(v.shape) != shape or n < 0:
                raise ConfigError(f"Gaussians.{name}: expected shape {shape}, got {tuple(v.shape)}")
            if v.device != self.means.device or v.dtype != self.means.dtype:
                raise ConfigError(f"Gaussians.{name}: must share the device and dtype of means")

    def __len__(self) -> int:
        return self.means.shape[0]

    @classmethod
    def from_numpy(cls, means, scales, quats, opacities, colors, *, device="cpu") -> "Gaussians":
        """Build from numpy arrays (any float dtype) as float32 tensors on `device`."""
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32), device=device)
        return cls(t(means), t(scales), t(quats), t(opacities).reshape(-1), t(colors))

    @classmethod
    def empty(cls, *, device="cpu", dtype=torch.float32) -> "Gaussians":
        z = lambda *s: torch.zeros(s, device=device, dtype=dtype)
        return cls(z(0, 3), z(0, 3), z(0, 4), z(0), z(0, 3))


@dataclass(frozen=True)
class GaussianImage:
    """A rasterized layer. color: (H, W, 3) premultiplied by alpha; alpha: (H, W) in [0, 1];
    depth: (H, W) alpha-weighted mean distance ALONG THE RAY of what was composited, metres,
    inf where alpha == 0. Composite over a background b as color + (1 - alpha) * b."""

    color: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor


@dataclass(frozen=True)
class RasterSettings:
    """Knobs of the image model and of the fast paths' approximations."""

    sigma_cutoff: float = 3.0
    """Footprint radius in standard deviations (Mahalanobis distance); beyond it a Gaussian is
    not evaluated. 3 leaves at most opacity * exp(-4.5) ~ 1.1% of the peak uncovered."""
    dilation_px2: float = 0.3
    """Variance (pixels^2) added to every projected covariance: 3DGS's low-pass filter, so a
    Gaussian thinner than a pixel still covers about one pixel instead of aliasing away."""
    near_m: float = PARTICLE_NEAR_M
    """Gaussians whose mean is nearer than this (camera z, metres) are dropped: the EWA
    linearisation blows up at the camera (`conventions.PARTICLE_NEAR_M`)."""
    alpha_max: float = 0.99
    """Per-Gaussian alpha clamp (3DGS), so that 1 - alpha never reaches 0."""
    t_min: float = 1e-4
    """Early termination: a pixel stops after the Gaussian that takes its transmittance below
    this, so what it skips adds at most t_min (3DGS instead skips that last Gaussian too, which
    can lose up to t_min / (1 - alpha_max))."""
    max_pairs: int = 20_000_000
    """Bound on (tile, Gaussian) pairs held at once; more are rendered in depth-ordered chunks
    (the result is the same, the memory is bounded: a pair is one int32 id)."""

    def __post_init__(self) -> None:
        check_positive("RasterSettings.sigma_cutoff", self.sigma_cutoff)
        check_positive("RasterSettings.dilation_px2", self.dilation_px2, allow_zero=True)
        check_positive("RasterSettings.near_m", self.near_m)
        check_range("RasterSettings.alpha_max", self.alpha_max, 0.0, 0.999999)
        check_range("RasterSettings.t_min", self.t_min, 0.0, 1.0)
        if int(self.max_pairs) < 1:
            raise ConfigError(f"RasterSettings.max_pairs: must be >= 1, got {self.max_pairs!r}")


# --- projection (torch; shared by every path) ---------------------------------------------
@dataclass(frozen=True)
class Projected:
    """Gaussians in screen space. means2d: (N, 2) pixels; cov2d: (N, 3) (xx, xy, yy) pixels^2,
    dilation included; conics: (N, 3) its inverse (a, b, c) so m^2 = a dx^2 + 2 b dx dy + c dy^2;
    z: (N,) camera z of the mean, metres; valid: (N,) bool, in front of the near plane with a
    positive-definite footprint."""

    means2d: torch.Tensor
    cov2d: torch.Tensor
    conics: torch.Tensor
    z: torch.Tensor
    valid: torch.Tensor


def quats_to_rotmats(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) wxyz, any norm -> (N, 3, 3) rotation matrices. A zero quaternion gives identity."""
    norm = quats.norm(dim=-1, keepdim=True)
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=quats.dtype, device=quats.device)
    q = torch.where(norm > 0, quats / norm.clamp_min(1e-30), ident)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def project(gaussians: Gaussians, camera: Camera, *, settings: RasterSettings = RasterSettings()) -> Projected:
    """EWA projection of 3D Gaussians to 2D conics through the pinhole Jacobian at each mean."""
    dev, dt = gaussians.means.device, gaussians.means.dtype
    w2c = torch.as_tensor(camera.w2c, dtype=dt, device=dev)
    rot_w2c, t_w2c = w2c[:3, :3], w2c[:3, 3]
    p = gaussians.means @ rot_w2c.T + t_w2c
    x, y, z = p.unbind(-1)
    valid = z > settings.near_m
    # Behind the near plane: substitute a safe z so nothing below divides by ~0 (then dropped).
    zs = torch.where(valid, z, torch.ones_like(z))
    fx, fy = float(camera.fx), float(camera.fy)
    means2d = torch.stack([fx * x / zs + camera.cx, fy * y / zs + camera.cy], dim=-1)
    rot = quats_to_rotmats(gaussians.quats)
    m = rot * gaussians.scales[:, None, :]  # R S
    cov3 = m @ m.transpose(1, 2)  # R S S^T R^T
    zero = torch.zeros_like(zs)
    jac = torch.stack(
        [fx / zs, zero, -fx * x / (zs * zs), zero, fy / zs, -fy * y / (zs * zs)], dim=-1
    ).reshape(-1, 2, 3)
    t = jac @ rot_w2c  # J W
    cov = t @ cov3 @ t.transpose(1, 2)
    sxx = cov[:, 0, 0] + settings.dilation_px2
    sxy = cov[:, 0, 1]
    syy = cov[:, 1, 1] + settings.dilation_px2
    det = sxx * syy - sxy * sxy
    # A degenerate footprint (zero scales and no dilation) has no inverse: drop it.
    valid = valid & (det > 0)
    inv_det = torch.where(valid, 1.0 / torch.where(valid, det, torch.ones_like(det)), zero)
    conics = torch.stack([syy * inv_det, -sxy * inv_det, sxx * inv_det], dim=-1)
    return Projected(means2d, torch.stack([sxx, sxy, syy], -1), conics, z, valid)


# --- scene depth ---------------------------------------------------------------------------
def pixel_ray_norms(camera: Camera) -> np.ndarray:
    """|((u - cx)/fx, (v - cy)/fy, 1)| at every pixel centre: ray distance = camera z * this.
    -> (H, W) float64, read-only (cached per intrinsics: every frame of a path shares it)."""
    return _ray_norms(float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                      camera.width, camera.height)


@functools.lru_cache(maxsize=8)
def _ray_norms(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    u = (np.arange(width) + PIXEL_CENTER - cx) / fx
    v = (np.arange(height) + PIXEL_CENTER - cy) / fy
    norms = np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2)
    norms.flags.writeable = False
    return norms


def ray_depth_to_z(scene_depth: np.ndarray | torch.Tensor, camera: Camera) -> np.ndarray:
    """Distance along each pixel's ray (H, W) -> camera-space z (H, W) float32; inf stays inf."""
    d = scene_depth.detach().cpu().numpy() if isinstance(scene_depth, torch.Tensor) else np.asarray(scene_depth)
    if d.shape != (camera.height, camera.width):
        raise ConfigError(
            f"scene_depth: expected shape {(camera.height, camera.width)}, got {tuple(d.shape)}"
        )
    if np.isnan(d).any():
        raise ConfigError("scene_depth: contains NaN (use inf for sky)")
    return (d / pixel_ray_norms(camera)).astype(np.float32)


def _scene_z(scene_depth, camera: Camera) -> np.ndarray:
    if scene_depth is None:
        return np.full((camera.height, camera.width), np.inf, np.float32)
    return ray_depth_to_z(scene_depth, camera)


def _finish(color, alpha_sum, z_sum, camera: Camera) -> GaussianImage:
    """Accumulated sums -> GaussianImage; z-depth becomes distance along the ray."""
    norms = torch.tensor(pixel_ray_norms(camera), dtype=alpha_sum.dtype, device=alpha_sum.device)
    has = alpha_sum > 0
    mean_z = z_sum / torch.where(has, alpha_sum, torch.ones_like(alpha_sum))
    depth = torch.where(has, mean_z * norms, torch.full_like(alpha_sum, math.inf))
    return GaussianImage(color, alpha_sum, depth)


def _empty_image(camera: Camera, device, dtype) -> GaussianImage:
    h, w = camera.height, camera.width
    z = torch.zeros((h, w), device=device, dtype=dtype)
    return GaussianImage(torch.zeros((h, w, 3), device=device, dtype=dtype), z, z + math.inf)


# --- tile binning (numba; indices only, no gradients) --------------------------------------
@dataclass(frozen=True)
class TileBins:
    """(tile, Gaussian) pairs: Gaussians of tile k are ids[offsets[k]:offsets[k+1]], nearest
    first. ids index the projected Gaussians. tiles_x * tiles_y tiles of TILE_PX pixels."""

    offsets: np.ndarray  # (tiles + 1,) int64
    ids: np.ndarray  # (pairs,) int32
    tiles_x: int
    tiles_y: int


def footprint_extents(cov2d: np.ndarray, sigma_cutoff: float) -> np.ndarray:
    """Half-widths (N, 2) in pixels of the axis-aligned box around the cut-off ellipse
    (d^T Sigma'^-1 d = k^2 has |dx| <= k sqrt(Sigma'_xx), |dy| <= k sqrt(Sigma'_yy))."""
    return sigma_cutoff * np.sqrt(np.stack([cov2d[:, 0], cov2d[:, 2]], -1))


def _tile_rects(means2d: np.ndarray, ext: np.ndarray, valid: np.ndarray, width: int, height: int):
    """Tile index ranges [t0, t1] (inclusive) per Gaussian, and whether it touches the image."""
    # Pixels whose centre lies in [mu - e, mu + e]: ceil(mu - e - 0.5) .. floor(mu + e - 0.5).
    px0 = np.ceil(means2d - ext - PIXEL_CENTER)
    px1 = np.floor(means2d + ext - PIXEL_CENTER)
    lim = np.array([width - 1, height - 1], dtype=np.float64)
    on = valid & np.all(px1 >= 0, axis=1) & np.all(px0 <= lim, axis=1) & np.all(px0 <= px1, axis=1)
    px0 = np.clip(px0, 0, lim)
    px1 = np.clip(px1, 0, lim)
    return (px0 // TILE_PX).astype(np.int32), (px1 // TILE_PX).astype(np.int32), on


def bin_tiles(means2d: np.ndarray, cov2d: np.ndarray, z: np.ndarray, valid: np.ndarray, camera: Camera,
              *, settings: RasterSettings = RasterSettings(), subset: np.ndarray | None = None) -> TileBins:
    """Assign projected Gaussians (numpy, float) to the tiles their cut-off box overlaps.

    subset: optional (K,) ids to bin (a depth chunk); default all. Ties in z keep index order.
    """
    tiles_x = -(-camera.width // TILE_PX)
    tiles_y = -(-camera.height // TILE_PX)
    ext = footprint_extents(cov2d, settings.sigma_cutoff)
    t0, t1, on = _tile_rects(means2d, ext, valid, camera.width, camera.height)
    ids = np.arange(len(z)) if subset is None else np.asarray(subset)
    ids = ids[on[ids]]
    order = ids[np.argsort(z[ids], kind="stable")].astype(np.int64)
    offsets, pair_ids = bin_kernel(order, np.concatenate([t0, t1], 1), tiles_x, tiles_x * tiles_y)
    return TileBins(offsets, pair_ids, tiles_x, tiles_y)


# --- fast forward pass (numba) --------------------------------------------------------------
@numba.njit(parallel=True, cache=True)
def _project_kernel(means, scales, quats, w2c, fx, fy, cx, cy, dilation, near, k, width, height):
    """`project` + `footprint_extents` + `_tile_rects` per Gaussian, fused, float64 inside.
    The torch `project` is its reference (test_numba_projection_equals_torch)."""
    n = means.shape[0]
    means2d = np.zeros((n, 2), np.float32)
    cov2d = np.zeros((n, 3), np.float32)
    conics = np.zeros((n, 3), np.float32)
    zs = np.zeros(n, np.float32)
    ext = np.zeros((n, 2), np.float32)
    t0 = np.zeros((n, 2), np.int32)
    t1 = np.zeros((n, 2), np.int32)
    on = np.zeros(n, np.bool_)
    for i in numba.prange(n):
        px = means[i, 0] * 1.0
        py = means[i, 1] * 1.0
        pz = means[i, 2] * 1.0
        x = w2c[0, 0] * px + w2c[0, 1] * py + w2c[0, 2] * pz + w2c[0, 3]
        y = w2c[1, 0] * px + w2c[1, 1] * py + w2c[1, 2] * pz + w2c[1, 3]
        z = w2c[2, 0] * px + w2c[2, 1] * py + w2c[2, 2] * pz + w2c[2, 3]
        zs[i] = z
        if not z > near:
            continue  # behind the near plane: dropped
        # rotation from the normalised quaternion (a zero quaternion is the identity)
        qw, qx, qy, qz = quats[i, 0] * 1.0, quats[i, 1] * 1.0, quats[i, 2] * 1.0, quats[i, 3] * 1.0
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if qn > 0:
            qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        else:
            qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        r = np.empty((3, 3))
        r[0, 0] = 1 - 2 * (qy * qy + qz * qz); r[0, 1] = 2 * (qx * qy - qw * qz); r[0, 2] = 2 * (qx * qz + qw * qy)
        r[1, 0] = 2 * (qx * qy + qw * qz); r[1, 1] = 1 - 2 * (qx * qx + qz * qz); r[1, 2] = 2 * (qy * qz - qw * qx)
        r[2, 0] = 2 * (qx * qz - qw * qy); r[2, 1] = 2 * (qy * qz + qw * qx); r[2, 2] = 1 - 2 * (qx * qx + qy * qy)
        # T = J W R S (2 x 3): the footprint covariance is T T^T
        j00, j02 = fx / z, -fx * x / (z * z)
        j11, j12 = fy / z, -fy * y / (z * z)
        t = np.empty((2, 3))
        for c in range(3):
            wr0 = w2c[0, 0] * r[0, c] + w2c[0, 1] * r[1, c] + w2c[0, 2] * r[2, c]
            wr1 = w2c[1, 0] * r[0, c] + w2c[1, 1] * r[1, c] + w2c[1, 2] * r[2, c]
            wr2 = w2c[2, 0] * r[0, c] + w2c[2, 1] * r[1, c] + w2c[2, 2] * r[2, c]
            sc = scales[i, c] * 1.0
            t[0, c] = (j00 * wr0 + j02 * wr2) * sc
            t[1, c] = (j11 * wr1 + j12 * wr2) * sc
        sxx = t[0, 0] * t[0, 0] + t[0, 1] * t[0, 1] + t[0, 2] * t[0, 2] + dilation
        sxy = t[0, 0] * t[1, 0] + t[0, 1] * t[1, 1] + t[0, 2] * t[1, 2]
        syy = t[1, 0] * t[1, 0] + t[1, 1] * t[1, 1] + t[1, 2] * t[1, 2] + dilation
        det = sxx * syy - sxy * sxy
        if not det > 0:
            continue  # degenerate footprint
        mx = fx * x / z + cx
        my = fy * y / z + cy
        means2d[i, 0], means2d[i, 1] = mx, my
        cov2d[i, 0], cov2d[i, 1], cov2d[i, 2] = sxx, sxy, syy
        conics[i, 0], conics[i, 1], conics[i, 2] = syy / det, -sxy / det, sxx / det
        ex, ey = k * math.sqrt(sxx), k * math.sqrt(syy)
        ext[i, 0], ext[i, 1] = ex, ey
        bx0 = math.ceil(mx - ex - 0.5)
        bx1 = math.floor(mx + ex - 0.5)
        by0 = math.ceil(my - ey - 0.5)
        by1 = math.floor(my + ey - 0.5)
        if bx1 < 0 or by1 < 0 or bx0 > width - 1 or by0 > height - 1 or bx0 > bx1 or by0 > by1:
            continue  # footprint entirely off the image
        on[i] = True
        t0[i, 0] = int(max(bx0, 0)) // 16
        t0[i, 1] = int(max(by0, 0)) // 16
        t1[i, 0] = int(min(bx1, width - 1)) // 16
        t1[i, 1] = int(min(by1, height - 1)) // 16
    return means2d, cov2d, conics, zs, ext, t0, t1, on


def _project_numba(gaussians: Gaussians, camera: Camera, settings: RasterSettings):
    f32 = lambda t: np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)
    return _project_kernel(f32(gaussians.means), f32(gaussians.scales), f32(gaussians.quats),
                           np.ascontiguousarray(camera.w2c[:3], dtype=np.float64), float(camera.fx),
                           float(camera.fy), float(camera.cx), float(camera.cy), float(settings.dilation_px2),
                           float(settings.near_m), float(settings.sigma_cutoff), camera.width, camera.height)


def particle_footprints(gaussians: Gaussians, camera: Camera, settings: RasterSettings = RasterSettings()):
    """The particles projected into the tile kernel's terms, by their rules: the sigma_cutoff
    footprint (cut2 = k^2, tested per pixel), the mean's z as depth (zplane = 0). -> (Footprints,
    rect (N, 4) int32 inclusive tile x0, y0, x1, y1, on (N,) bool: in front and touching the
    image). Shared by the particles' own pass and the splat scene's one pass (`raster.splats`)."""
    means2d, cov2d, conics, z, ext, t0, t1, on = _project_numba(gaussians, camera, settings)
    f32 = lambda t: np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)
    cut2 = np.full(len(z), np.float32(settings.sigma_cutoff**2), np.float32)
    zplane = np.zeros((len(z), 3), np.float32)
    fp = Footprints(means2d, conics, ext, z, zplane, f32(gaussians.opacities), f32(gaussians.colors), cut2)
    return fp, np.concatenate([t0, t1], 1), on


def _rasterize_numba(gaussians: Gaussians, camera: Camera, scene_z: np.ndarray,
                     settings: RasterSettings) -> GaussianImage:
    fp, rect, on = particle_footprints(gaussians, camera, settings)
    h, w = camera.height, camera.width
    tiles_x, tiles_y = tile_grid(w, h)
    color_acc = np.zeros((h, w, 3), np.float32)
    trans = np.ones((h, w), np.float32)
    z_acc = np.zeros((h, w), np.float32)
    z_med = np.full((h, w), np.inf, np.float32)
    # the particles' rules in the shared tile kernel: the sigma_cutoff footprint tested per
    # pixel, no alpha floor, stop after the Gaussian that saturates, the mean's z as depth
    parts = TileSet(pack_footprints(fp), TileRules.particles(settings.alpha_max, settings.t_min), scene_z)
    order = tile_order(tiles_x * tiles_y, numba.get_num_threads())
    for chunk in depth_chunks(fp.z, pair_counts(rect[:, :2], rect[:, 2:], on), int(settings.max_pairs)):
        # chunks come nearest first, so binning them in order depth-sorts every tile's list
        offsets, ids = bin_kernel(chunk.astype(np.int64), rect, tiles_x, tiles_x * tiles_y)
        composite_kernel(BinnedPairs(offsets, ids, order, tiles_x), parts, empty_set(parts),
                         TileState(color_acc, trans, z_acc, z_med), no_layer(), True, np.zeros(len(order), np.int64))
    alpha, depth, _ = finish_kernel(trans, z_acc, z_med, pixel_ray_norms(camera))
    dev, dt = gaussians.means.device, gaussians.means.dtype

    def out(a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(a))
        # float32 on the CPU: hand the buffer over as is (torch's .to() costs ms even as a no-op copy)
        return t if (dev.type == "cpu" and dt == torch.float32) else t.to(device=dev, dtype=dt)

    return GaussianImage(out(color_acc), out(alpha), out(depth))


# --- the same tiled algorithm in torch, through autograd ------------------------------------
_TORCH_CHUNK_ELEMS = 1 << 22  # (tiles x Gaussians-per-tile x 256) entries per step, ~16 MB each


def _rasterize_torch(gaussians: Gaussians, camera: Camera, scene_z: np.ndarray,
                     settings: RasterSettings) -> GaussianImage:
    dev, dt = gaussians.means.device, gaussians.means.dtype
    proj = project(gaussians, camera, settings=settings)
    npy = lambda t: t.detach().cpu().numpy().astype(np.float64)
    cov2d_np = npy(proj.cov2d)
    bins = bin_tiles(npy(proj.means2d), cov2d_np, npy(proj.z), proj.valid.cpu().numpy(), camera,
                     settings=settings)
    if len(bins.ids) > settings.max_pairs:
        raise ConfigError(
            f"rasterize(backend='torch'): {len(bins.ids)} tile pairs exceed max_pairs="
            f"{settings.max_pairs}; autograd keeps every pair, use fewer or smaller Gaussians"
        )
    ext = settings.sigma_cutoff * torch.sqrt(torch.stack([proj.cov2d[:, 0], proj.cov2d[:, 2]], -1)).detach()
    n_tiles = bins.tiles_x * bins.tiles_y
    # pixel centres of every tile: (n_tiles, 256, 2), and whether they lie in the image
    ty, tx = np.divmod(np.arange(n_tiles), bins.tiles_x)
    ly, lx = np.divmod(np.arange(TILE_PX * TILE_PX), TILE_PX)
    px = tx[:, None] * TILE_PX + lx[None, :]
    py = ty[:, None] * TILE_PX + ly[None, :]
    inside = (px < camera.width) & (py < camera.height)
    sz = np.where(inside, scene_z[np.minimum(py, camera.height - 1), np.minimum(px, camera.width - 1)], -np.inf)
    pix = torch.as_tensor(np.stack([px, py], -1) + PIXEL_CENTER, dtype=dt, device=dev)
    sz = torch.as_tensor(sz, dtype=dt, device=dev)
    counts = np.diff(bins.offsets)
    colors, alphas, zs = [], [], []
    k0 = 0
    while k0 < n_tiles:
        k1, kmax = k0, 0
        while k1 < n_tiles and max(kmax, counts[k1]) * (k1 - k0 + 1) * 256 <= max(_TORCH_CHUNK_ELEMS, 256 * counts[k1]):
            kmax = max(kmax, int(counts[k1]))
            k1 += 1
        # gather the tiles' depth-ordered lists into a padded (tiles, kmax) table; -1 = padding
        table = np.full((k1 - k0, max(kmax, 1)), -1, np.int64)
        for r, k in enumerate(range(k0, k1)):
            table[r, : counts[k]] = bins.ids[bins.offsets[k] : bins.offsets[k + 1]]
        c, a, zz = _composite_tiles_torch(torch.as_tensor(table, device=dev), proj, ext, gaussians,
                                          pix[k0:k1], sz[k0:k1], settings)
        colors.append(c), alphas.append(a), zs.append(zz)
        k0 = k1

    def untile(parts, ch):
        x = torch.cat(parts, 0).reshape(bins.tiles_y, bins.tiles_x, TILE_PX, TILE_PX, ch)
        x = x.permute(0, 2, 1, 3, 4).reshape(bins.tiles_y * TILE_PX, bins.tiles_x * TILE_PX, ch)
        return x[: camera.height, : camera.width]

    return _finish(untile(colors, 3), untile(alphas, 1)[..., 0], untile(zs, 1)[..., 0], camera)


def _composite_tiles_torch(table, proj: Projected, ext, g: Gaussians, pix, scene_z, settings):
    """table: (T, K) ids, -1 padding; pix: (T, 256, 2) pixel centres; scene_z: (T, 256).
    -> premultiplied colour (T, 256, 3), alpha (T, 256, 1), sum of w z (T, 256, 1)."""
    pad = table < 0
    ids = table.clamp_min(0)
    mu = proj.means2d[ids]  # (T, K, 2)
    d = pix[:, None, :, :] - mu[:, :, None, :]  # (T, K, 256, 2)
    con = proj.conics[ids]
    dx, dy = d[..., 0], d[..., 1]
    m2 = con[..., 0, None] * dx * dx + 2 * con[..., 1, None] * dx * dy + con[..., 2, None] * dy * dy
    e = ext[ids]
    z = proj.z[ids]
    keep = (
        ~pad[..., None]
        & (m2 <= settings.sigma_cutoff**2)
        & (dx.abs() <= e[..., 0, None]) & (dy.abs() <= e[..., 1, None])  # the fast path's box
        & (z[..., None] < scene_z[:, None, :])  # depth test
    )
    alpha = torch.where(keep, (g.opacities[ids][..., None] * torch.exp(-0.5 * m2)).clamp(max=settings.alpha_max),
                        torch.zeros_like(m2))
    one_minus = 1.0 - alpha
    t_after = torch.cumprod(one_minus, dim=1)
    t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], dim=1)
    # early termination: a pixel stops after the Gaussian that takes T below t_min; T only
    # decreases along the list, so "T before >= t_min" is exactly "not yet terminated"
    w = torch.where(t_before >= settings.t_min, alpha * t_before, torch.zeros_like(alpha))
    color = (w[..., None] * g.colors[ids][:, :, None, :]).sum(1)
    return color, w.sum(1)[..., None], (w * z[..., None]).sum(1)[..., None]


# --- public entry points --------------------------------------------------------------------
BACKENDS = ("auto", "numba", "torch")


def rasterize(gaussians: Gaussians, camera: Camera, *, scene_depth=None,
              settings: RasterSettings = RasterSettings(), backend: str = "auto") -> GaussianImage:
    """Rasterize Gaussians into `camera`, depth-tested against the scene.

    scene_depth: (H, W) distance ALONG EACH PIXEL'S RAY to the scene, metres, inf for sky;
    None = nothing in the way. backend: "numba" (fast, forward only, CPU), "torch" (autograd,
    any device), "auto" = numba on the CPU when no input requires grad, else torch.
    -> GaussianImage on the inputs' device and dtype.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"rasterize: unknown backend {backend!r} (one of {BACKENDS})")
    scene_z = _scene_z(scene_depth, camera)
    dev, dt = gaussians.means.device, gaussians.means.dtype
    if len(gaussians) == 0:
        # zero Gaussians: an empty layer, nothing to project
        return _empty_image(camera, dev, dt)
    needs_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (gaussians.means, gaussians.scales, gaussians.quats,
                                  gaussians.opacities, gaussians.colors))
    if backend == "auto":
        backend = "numba" if dev.type == "cpu" and not needs_grad else "torch"
    if backend == "numba":
        return _rasterize_numba(gaussians, camera, scene_z, settings)
    return _rasterize_torch(gaussians, camera, scene_z, settings)


def rasterize_reference(gaussians: Gaussians, camera: Camera, *, scene_depth=None,
                        settings: RasterSettings = RasterSettings()) -> GaussianImage:
    """The definition of correct: every Gaussian in front of the near plane at every pixel,
    nearest first, no tiles, no cut-off, no early termination (only `dilation_px2`, `near_m`
    and `alpha_max` of `settings` apply: they are part of the image model). O(N x H x W)."""
    dev, dt = gaussians.means.device, gaussians.means.dtype
    scene_z = torch.as_tensor(_scene_z(scene_depth, camera), dtype=dt, device=dev).reshape(-1)
    if len(gaussians) == 0:
        return _empty_image(camera, dev, dt)
    proj = project(gaussians, camera, settings=settings)
    order = torch.argsort(proj.z.detach(), stable=True)
    order = order[proj.valid[order]]
    mu, con, z = proj.means2d[order], proj.conics[order], proj.z[order]
    opac, col = gaussians.opacities[order], gaussians.colors[order]
    ys, xs = torch.meshgrid(torch.arange(camera.height, device=dev, dtype=dt),
                            torch.arange(camera.width, device=dev, dtype=dt), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1) + PIXEL_CENTER  # (P, 2)
    step = max(1, _TORCH_CHUNK_ELEMS // max(len(order), 1))
    colors, alphas, zsum = [], [], []
    for s in range(0, pix.shape[0], step):
        d = pix[None, s : s + step] - mu[:, None]  # (N, p, 2)
        m2 = con[:, 0, None] * d[..., 0] ** 2 + 2 * con[:, 1, None] * d[..., 0] * d[..., 1] \
            + con[:, 2, None] * d[..., 1] ** 2
        alpha = (opac[:, None] * torch.exp(-0.5 * m2)).clamp(max=settings.alpha_max)
        alpha = torch.where(z[:, None] < scene_z[None, s : s + step], alpha, torch.zeros_like(alpha))
        t_after = torch.cumprod(1.0 - alpha, dim=0)
        w = alpha * torch.cat([torch.ones_like(t_after[:1]), t_after[:-1]], 0)
        colors.append(w.T @ col)
        alphas.append(w.sum(0))
        zsum.append(w.T @ z)
    h, wd = camera.height, camera.width
    return _finish(torch.cat(colors).reshape(h, wd, 3), torch.cat(alphas).reshape(h, wd),
                   torch.cat(zsum).reshape(h, wd), camera)
