"""Scene Gaussians (a 3DGS splat) rasterized as their trainer renders them, on the CPU.

The image model is 3DGS's forward pass (Kerbl et al. 2023, and its CUDA rasterizer):
  colour   c_i = max(0, SH_i(d_i) + 0.5), d_i the unit direction camera -> mean (raster/sh.py),
           with d_i taken into the frame the SH was fitted in (`SplatModel.sh_rotation`)
  EWA      Sigma'_i = J W Sigma_i W^T J^T + 0.3 I, J at the mean with x/z and y/z clamped to
           1.3 tan(fov/2) (3DGS: Gaussians far off-screen do not blow up)
  alpha    a_i(p) = min(0.99, o_i exp(-1/2 d^T Sigma'^-1 d)), skipped if a_i < 1/255
  order    front to back in camera z (one global sort of the visible means)
  stop     a pixel stops before the Gaussian that would take T below 1e-4 (0.9999 saturation)
  C(p) = sum_i c_i a_i T_i, alpha(p) = 1 - T, expected depth sum_i z_i(p) a_i T_i / alpha,
  median depth z_i(p) of the Gaussian that takes T across 1/2, where z_i(p) is the Gaussian's
  depth at the pixel: where its density peaks along the pixel's ray, linearised over its
  footprint (a plane per Gaussian, as RaDe-GS renders depth; for a flat disc, its own plane),
  clamped to its footprint (`MAX_DEPTH_SLOPE`). The mean's z alone (3DGS)
  is off by up to the footprint's radius times the surface's slope: on box_under_roof's splat it
  put the fused mesh ~7 cm off the true surfaces (median), see tests/scene.
Depths come out as distance along each pixel's ray (metres), inf where nothing is there.

Two paths compute it:
* `rasterize_splats` (and `rasterize_splats_with_particles`, weather particles in the same sort) -- numba: fused projection + SH, one argsort of float32 z, counting-sort
  tile binning (16x16 tiles), a `parallel=True` kernel over tiles that visits, per Gaussian, only
  the rows and spans of its footprint. The footprint is where a_i >= 1/255 (Mahalanobis radius
  sqrt(2 ln(255 o_i))), so nothing the alpha cut-off keeps is left out: the fast path equals the
  reference up to float rounding.
* `rasterize_splats_reference` -- numpy: every Gaussian at every pixel, no tiles; with
  `cutoffs=False` also without the 1/255 cut and the saturation stop: the exact per-pixel sum.
"""
from __future__ import annotations

import math
import threading
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from ..cameras import Camera
from ..config import ConfigError, check_positive, check_range
from ..conventions import PIXEL_CENTER, srgb_to_linear
from ..jit import numba
from .sh import sh_color_one, sh_to_color
from .tiles import (P_B, P_CA, P_CB, P_CC, P_CUT2, P_EX, P_EY, P_GU, P_GV, P_MX, P_MY, P_OPAC, P_R, P_Z, P_ZR,
                    PLANE_MIN_DEN, TILE_PX, BinnedPairs, LayerState, TileRules, TileSet, TileState, bin_kernel,
                    composite_kernel, depth_chunks, empty_set, finish_kernel, no_layer, pack_footprints, packed_rows,
                    pair_counts, tile_order)

MAX_DEPTH_SLOPE = 11.4
"""A Gaussian's depth plane holds over its whole footprint, with its slope (z change per pixel)
taken at most this times z / f (a surface seen at 85 degrees from its normal: tan 85 = 11.4;
steeper planes are edge-on discs, not surfaces), and is clamped there, plus 3 of its largest
standard deviations around its mean's z. Clamped to those 3 standard deviations alone, a
Gaussian smaller than a pixel, which the 0.3 px^2 dilation spreads over ~1.6 px, lost its plane
beyond its own extent, and the nearest discs of each footprint won the front-to-back order with
their means' z: the street's corner as 600k Gaussians (1.7 cm discs) at 160x120 had 37% of
opaque pixels' median depth > 5 cm in front of the true surface, and its fused mesh sat 7 cm
off (median; bench splat)."""


# --- inputs and outputs -------------------------------------------------------------------------
@dataclass(frozen=True)
class SplatModel:
    """N scene Gaussians, numpy float32, in the scene frame.

    means: (N, 3) metres; scales: (N, 3) standard deviations, metres; quats: (N, 4) unit w x y z
    (local -> scene); opacities: (N,) in (0, 1); sh: (N, K, 3), K in 1, 4, 9, 16.
    sh_rotation: (3, 3) float64 taking a scene-frame direction into the frame the SH was fitted
    in (the source's; identity when they agree).
    """

    means: np.ndarray
    scales: np.ndarray
    quats: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    sh_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        n = len(self.means)
        f32 = lambda a: np.ascontiguousarray(a, np.float32)
        for name in ("means", "scales", "quats", "opacities", "sh"):
            object.__setattr__(self, name, f32(getattr(self, name)))
        object.__setattr__(self, "sh_rotation", np.asarray(self.sh_rotation, np.float64).reshape(3, 3))
        k = self.sh.shape[1] if self.sh.ndim == 3 else -1
        shapes = {"means": (n, 3), "scales": (n, 3), "quats": (n, 4), "opacities": (n,), "sh": (n, k, 3)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape or k not in (1, 4, 9, 16):
                raise ConfigError(f"SplatModel.{name}: expected shape {shape} (K in 1, 4, 9, 16), "
                                  f"got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return len(self.means)

    def __getstate__(self) -> dict:
        """Pickled without what is kept on it for later frames (`raster.splat_lod.splat_lod`'s
        cells, `scene.splat_mirror.clipped_above`'s Gaussians): rebuilt where they are asked for."""
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    @classmethod
    def from_data(cls, data, transform: np.ndarray | None = None) -> "SplatModel":
        """From an `io.splat.SplatData` (the file's parameters), activated, and taken into the
        scene frame by the similarity `transform` (4, 4): x_scene = s R x_file + t."""
        means = data.means.astype(np.float64)
        scales = data.scales.astype(np.float64)
        quats = data.unit_quats.astype(np.float64)
        rot = np.eye(3)
        if transform is not None:
            m = np.asarray(transform, np.float64)
            s = float(np.cbrt(np.linalg.det(m[:3, :3])))
            if not s > 0:
                raise ConfigError("splat transform: not a similarity with positive scale")
            rot = m[:3, :3] / s
            means = means @ m[:3, :3].T + m[:3, 3]
            scales = scales * s
            quats = quat_multiply(rotmat_to_quat(rot)[None], quats)
        return cls(means, scales, quats, data.opacities, data.sh, rot.T)


@dataclass(frozen=True)
class SplatSettings:
    """The 3DGS image model's constants (defaults are the trainer's)."""

    dilation_px2: float = 0.3
    """Low-pass variance added to every footprint (pixels^2); trained splats expect it."""
    alpha_min: float = 1.0 / 255.0
    """A Gaussian's alpha below this at a pixel is skipped there."""
    alpha_max: float = 0.99
    """Per-Gaussian alpha clamp."""
    t_min: float = 1e-4
    """A pixel stops before the Gaussian that would take its transmittance below this."""
    near_m: float = 0.2
    """Gaussians with camera z nearer than this are culled (3DGS's 0.2)."""
    fov_clamp: float = 1.3
    """J is evaluated with x/z and y/z clamped to this times tan(fov/2), as 3DGS does."""
    max_pairs: int = 20_000_000
    """Bound on the (tile, Gaussian) pairs binned at once, scene splats and weather particles
    together (a pair is one int32 id: 80 MB at the default); more are binned and composited in
    depth-ordered chunks, the tile state carried from one to the next (the same image: every
    tile still sees its Gaussians nearest first). A single Gaussian over the bound gets a chunk
    of its own."""
    lod_px: float = 0.0
    """The level of detail (`raster.splat_lod`): a cell of Gaussians whose side projects to less
    than this many pixels is drawn as one moment-matched Gaussian. 0: off, every Gaussian (exact)."""
    early_out: bool = True
    """A tile stops reading its depth-ordered Gaussians once each is behind the scene depth at
    every pixel still open (`raster.tiles`): exact, the same image bit for bit (off: every
    pair is read, for the test that says so); `timings["pairs_read"]` counts the pairs read."""

    def __post_init__(self) -> None:
        check_positive("SplatSettings.dilation_px2", self.dilation_px2, allow_zero=True)
        check_range("SplatSettings.alpha_min", self.alpha_min, 1e-9, 0.5)
        check_range("SplatSettings.alpha_max", self.alpha_max, 0.5, 0.999999)
        check_range("SplatSettings.t_min", self.t_min, 0.0, 0.5)
        check_positive("SplatSettings.near_m", self.near_m)
        check_positive("SplatSettings.fov_clamp", self.fov_clamp)
        check_positive("SplatSettings.lod_px", self.lod_px, allow_zero=True)
        if isinstance(self.max_pairs, bool) or int(self.max_pairs) != self.max_pairs or self.max_pairs < 1:
            raise ConfigError(f"SplatSettings.max_pairs: must be an integer >= 1, got {self.max_pairs!r}")
        if not isinstance(self.early_out, (bool, np.bool_)):
            raise ConfigError(f"SplatSettings.early_out: must be true or false, got {self.early_out!r}")


@dataclass(frozen=True)
class SplatImage:
    """rgb: (H, W, 3) float32 composite premultiplied by alpha, in the trainer's colour space
    (display-referred sRGB for an INRIA splat); alpha: (H, W); depth: (H, W) alpha-normalised
    expected distance along the ray, metres; median_depth: (H, W) where T crosses 1/2; both inf
    where there is nothing (alpha 0, or T never below 1/2)."""

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    median_depth: np.ndarray

    def linear_color(self) -> np.ndarray:
        """(H, W, 3) float32 linear radiance of the splat itself, not premultiplied (zeros where
        alpha is 0): 3DGS composites display-referred colours, so the composite is
        un-premultiplied, clipped to [0, 1] and decoded from sRGB (exact where the splat is
        opaque, which is where it is seen)."""
        return unpremultiplied_linear(self.rgb, self.alpha)


def unpremultiplied_linear(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Premultiplied display-referred colours rgb (..., 3) of alpha (...) -> linear radiance
    (..., 3) float32 of the colour itself (`SplatImage.linear_color`; zeros where alpha is 0).
    float32 rgb (the rasterizer's): one fused parallel pass (`_unpremultiplied_linear_kernel`,
    the numpy chain's divide, clip, sRGB decode and casts were ~14 ms CPU a 640x360 frame at one
    thread, cProfile /work/s13/splat/prof.log), bit-identical to `unpremultiplied_linear_reference`
    (the same float32 operations; tested); other dtypes go through the reference."""
    rgb, a = np.asarray(rgb), np.asarray(alpha, np.float32)
    if rgb.dtype != np.float32 or rgb.shape[-1:] != (3,) or rgb.shape[:-1] != a.shape:
        return unpremultiplied_linear_reference(rgb, alpha)
    out = np.empty(rgb.shape, np.float32)
    _unpremultiplied_linear_kernel(np.ascontiguousarray(rgb).reshape(-1, 3), np.ascontiguousarray(a).reshape(-1),
                                   out.reshape(-1, 3))
    return out


@numba.njit(parallel=True, cache=True)
def _unpremultiplied_linear_kernel(rgb, alpha, out):
    """`unpremultiplied_linear_reference` per pixel: rgb (N, 3), alpha (N,) float32 -> out (N, 3)."""
    lo, hi, knee = np.float32(0.0), np.float32(1.0), np.float32(0.04045)
    slope, off, scale, gamma = np.float32(12.92), np.float32(0.055), np.float32(1.055), np.float32(2.4)
    for i in numba.prange(rgb.shape[0]):
        a = alpha[i]
        for k in range(3):
            c = rgb[i, k] / a if a > 0 else lo
            c = lo if c < lo else (hi if c > hi else c)  # np.clip (NaN kept)
            out[i, k] = c / slope if c <= knee else ((c + off) / scale) ** gamma


def unpremultiplied_linear_reference(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """`unpremultiplied_linear` in numpy (the kernel's reference)."""
    a = np.asarray(alpha, np.float32)[..., None]
    un = np.divide(rgb, a, out=np.zeros(np.shape(rgb), np.float32), where=a > 0)
    return srgb_to_linear(np.clip(un, 0.0, 1.0)).astype(np.float32)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of w x y z quaternions (N, 4) (broadcasting)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) w x y z (Shepperd's method, the largest pivot: `rotmats_to_quats`)."""
    return rotmats_to_quats(np.asarray(r, np.float64)[None])[0]


def rotmats_to_quats(r: np.ndarray) -> np.ndarray:
    """(K, 3, 3) proper rotations -> (K, 4) unit w x y z (the inverse of `quats_to_rotmats`), each
    from its largest pivot of the trace and diagonal (Shepperd's method): the largest of 4w^2,
    4x^2, 4y^2, 4z^2, the other three from the symmetric or antisymmetric off-diagonal sums
    divided by it (stable at half turns, where w = 0 and the antisymmetric part that signs each
    component in the textbook formula vanishes). The one copy: splats, their level of detail and
    the rain's merged far drops (`weather.precipitation.merge`) use it."""
    r = np.asarray(r, np.float64)
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    piv = np.argmax(np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], -1), -1)
    q = np.zeros((len(r), 4))
    for i in range(4):
        m = piv == i
        a = r[m]
        if i == 0:
            w = np.sqrt(1 + tr[m]) / 2
            q[m] = np.stack([w, (a[:, 2, 1] - a[:, 1, 2]) / (4 * w), (a[:, 0, 2] - a[:, 2, 0]) / (4 * w),
                             (a[:, 1, 0] - a[:, 0, 1]) / (4 * w)], -1)
        else:
            j, k = (i % 3) + 1, ((i + 1) % 3) + 1
            x, y, z = i - 1, j - 1, k - 1
            s = np.sqrt(1 + a[:, x, x] - a[:, y, y] - a[:, z, z]) * 2
            q[m, 0] = (a[:, z, y] - a[:, y, z]) / s
            q[m, i] = s / 4
            q[m, j] = (a[:, y, x] + a[:, x, y]) / s
            q[m, k] = (a[:, z, x] + a[:, x, z]) / s
    return q / np.linalg.norm(q, axis=1, keepdims=True).clip(1e-30)


def quats_to_rotmats(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit w x y z -> (N, 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


# --- projection -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SplatProjection:
    """Screen-space Gaussians (numpy): means2d (N, 2) px; cov2d (N, 3) xx xy yy px^2 (dilated);
    conics (N, 3) its inverse; z (N,) camera z; colors (N, 3); cut2 (N,) squared Mahalanobis
    radius where alpha reaches alpha_min; zplane (N, 3) the Gaussian's depth plane dz/du, dz/dv and
    the half-range it is clamped to around z; valid (N,) in front of the near plane, with a
    footprint and an opacity above alpha_min."""

    means2d: np.ndarray
    cov2d: np.ndarray
    conics: np.ndarray
    z: np.ndarray
    colors: np.ndarray
    cut2: np.ndarray
    zplane: np.ndarray
    valid: np.ndarray


def _camera_args(camera: Camera, settings: SplatSettings):
    w2c = np.ascontiguousarray(camera.w2c[:3], np.float64)
    lim_x = settings.fov_clamp * 0.5 * camera.width / camera.fx
    lim_y = settings.fov_clamp * 0.5 * camera.height / camera.fy
    return w2c, np.asarray(camera.c2w[:3, 3], np.float64), lim_x, lim_y


def project_splats_reference(model: SplatModel, camera: Camera, settings: SplatSettings = SplatSettings()) -> SplatProjection:
    """The projection in numpy float64 (the definition the kernel is tested against)."""
    w2c, campos, lim_x, lim_y = _camera_args(camera, settings)
    p = model.means.astype(np.float64) @ w2c[:, :3].T + w2c[:, 3]
    x, y, z = p.T
    valid = z > settings.near_m
    zs = np.where(valid, z, 1.0)
    fx, fy = camera.fx, camera.fy
    means2d = np.stack([fx * x / zs + camera.cx, fy * y / zs + camera.cy], -1)
    tx = zs * np.clip(x / zs, -lim_x, lim_x)
    ty = zs * np.clip(y / zs, -lim_y, lim_y)
    jac = np.zeros((len(z), 2, 3))
    jac[:, 0, 0] = fx / zs
    jac[:, 0, 2] = -fx * tx / zs**2
    jac[:, 1, 1] = fy / zs
    jac[:, 1, 2] = -fy * ty / zs**2
    m = quats_to_rotmats(model.quats) * model.scales.astype(np.float64)[:, None, :]
    t = jac @ w2c[:, :3] @ m
    cov = t @ t.transpose(0, 2, 1)
    sxx = cov[:, 0, 0] + settings.dilation_px2
    sxy = cov[:, 0, 1]
    syy = cov[:, 1, 1] + settings.dilation_px2
    det = sxx * syy - sxy * sxy
    op = model.opacities.astype(np.float64)
    valid &= (det > 0) & (op >= settings.alpha_min)
    det = np.where(valid, det, 1.0)
    conics = np.stack([syy / det, -sxy / det, sxx / det], -1)
    dirs = model.means.astype(np.float64) - campos
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-30)
    colors = sh_to_color(model.sh, dirs @ model.sh_rotation.T)
    cut2 = 2.0 * np.log(np.maximum(op, 1e-30) / settings.alpha_min)
    # the depth plane (see `_project_kernel`): b = n (n . mu), grad_r z = -z b / (r0 . b), n the
    # shortest axis in camera coordinates (the first of equal ones)
    wr = w2c[:, :3] @ quats_to_rotmats(model.quats)  # (N, 3, 3) local -> camera
    shortest = np.argmin(np.maximum(model.scales.astype(np.float64), 1e-12), axis=1)
    nrm = wr[np.arange(len(wr)), :, shortest]
    b = nrm * (nrm * p).sum(1, keepdims=True)
    rb = (b * p).sum(1) / zs
    ok = rb > 0
    rbs = np.where(ok, rb, 1.0)
    gu, gv = np.where(ok, -zs * b[:, 0] / rbs / fx, 0.0), np.where(ok, -zs * b[:, 1] / rbs / fy, 0.0)
    slope = np.minimum(np.hypot(gu, gv), MAX_DEPTH_SLOPE * zs * (1.0 / fx + 1.0 / fy) * 0.5)
    reach = np.sqrt(np.maximum(cut2, 0.0) * np.maximum(sxx, syy))  # the footprint's half-extent, px
    zplane = np.stack([gu, gv, 3.0 * np.maximum(model.scales.astype(np.float64), 1e-12).max(1) + reach * slope], -1)
    return SplatProjection(means2d, np.stack([sxx, sxy, syy], -1), conics, z, colors, cut2, zplane, valid)


# --- the projection kernel's structured arguments (numba reads namedtuples as tuples) ---------
SplatArrays = namedtuple("SplatArrays", "means scales quats opac sh shrot")
"""A `SplatModel`'s arrays, float32 C-contiguous: means, scales (N, 3), quats (N, 4) wxyz, opac
(N,), sh (N, K, 3); shrot (3, 3) float64, scene direction -> the SH's frame."""
ProjectionView = namedtuple("ProjectionView", "w2c campos fx fy cx cy lim_x lim_y width height")
"""The camera as the projection reads it: w2c (3, 4) float64, campos (3,) float64, the pinhole's
fx fy cx cy, the fov clamp of J's x/z and y/z (lim_x, lim_y), the image's width and height."""
ProjectionRules = namedtuple("ProjectionRules", "dilation near alpha_min")
"""`SplatSettings`' projection rules: dilation px^2, near plane (camera z), alpha floor."""


def projection_args(model: SplatModel, camera: Camera, settings: SplatSettings):
    """(`SplatArrays`, `ProjectionView`, `ProjectionRules`) of `_project_kernel`."""
    w2c, campos, lim_x, lim_y = _camera_args(camera, settings)
    return (SplatArrays(model.means, model.scales, model.quats, model.opacities, model.sh,
                        np.ascontiguousarray(model.sh_rotation)),
            ProjectionView(w2c, campos, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                           lim_x, lim_y, camera.width, camera.height),
            ProjectionRules(float(settings.dilation_px2), float(settings.near_m), float(settings.alpha_min)))


def project_packed(model: SplatModel, camera: Camera, settings: SplatSettings, active: np.ndarray | None = None):
    """The fast path's projection -> (packed footprints (N, PACK_COLS) float32, the tile kernel's
    rows (`raster.tiles.pack_footprints`; a culled Gaussian's row holds its z and, the buffer being
    reused between frames (`_reused_rows`), what the last projection left there), rect (N, 4) int32
    inclusive tile x0, y0, x1, y1, on (N,) bool: in front, visible and touching the image, z (N,)
    float32 camera z, the packed column's values contiguous: the sort's keys, pairs (N,) int64 the
    tiles of each rectangle, 0 where not on). active: (N,) bool, the Gaussians drawn (the level of
    detail's, `raster.splat_lod.lod_active`); None: all."""
    packed = _reused_rows(len(model))
    act = np.ones(0, np.bool_) if active is None else np.ascontiguousarray(active, np.bool_)
    rect, on, z, pairs = _project_kernel(*projection_args(model, camera, settings), act, packed)
    return packed, rect, on, z, pairs


_ROWS = threading.local()


def _reused_rows(n: int) -> np.ndarray:
    """`packed_rows(n)` kept for this thread's next projection of n Gaussians: the rows of 1M
    are 64 MB, above glibc's mmap threshold, so a fresh buffer each frame came as new pages,
    each faulted in and zeroed on first write. 1M street splats, the bench's 3 views, 1 thread,
    one process interleaved (load 4.8): minor page faults a rasterize 296 -> 0, process CPU
    0.556 -> 0.470 s (0.85x, medians of 6; /work/s11/splatfix/reuse_rast.py, run with
    PYTHONPATH=WORKTREE NUMBA_NUM_THREADS=1).
    The projection writes every column a visible Gaussian's row is read at; a culled one's
    row keeps what it held (only its z is written) and is never binned. The buffer is dead
    once `_rasterize` returns (nothing it returns views it)."""
    kept = getattr(_ROWS, "by_size", None)
    if kept is None:
        kept = _ROWS.by_size = {}
    if n not in kept:
        if len(kept) >= REUSED_ROW_SIZES:
            kept.pop(next(iter(kept)))  # the oldest
        kept[n] = packed_rows(n)
    return kept[n]


REUSED_ROW_SIZES = 2
"""Buffers `_reused_rows` keeps a thread: the splat and its mirrored view's (`scene.splat_mirror`:
the Gaussians above the water, fewer) alternate in a calm flood's frames."""


@numba.njit(parallel=True, fastmath=False, cache=True)
def _project_kernel(splats, view, rules, active, out):
    """`project_splats_reference` per Gaussian (`SplatArrays` in `ProjectionView` by
    `ProjectionRules`), fused with the SH colour and the tile rectangle (float64 inside), written
    into out (N, PACK_COLS) float32 zeros, the tile kernel's packed rows (`raster.tiles`; a
    separate argument: numba drops prange writes into arrays unpacked from tuple arguments).
    Off-image or culled Gaussians, and those `active` (N,) bool leaves out (zero-sized: none),
    get on = False (and only their z). -> rect, on, z, pairs (N,)
    int64 the tiles of each rectangle, 0 where not on (`raster.tiles.pair_counts`, here in the
    same pass: numpy's took 9.4 ms of process CPU a call on 1M, 1 thread, load 5:
    /work/s11/splatfix/paircounts.py)."""
    means, scales, quats, opac, sh, shrot = splats
    w2c, campos, fx, fy, cx, cy, lim_x, lim_y, width, height = view
    dilation, near, alpha_min = rules
    n = means.shape[0]
    k = sh.shape[1]
    rect = np.zeros((n, 4), np.int32)  # tile x0, y0, x1, y1 (inclusive)
    on = np.zeros(n, np.bool_)
    zs = np.zeros(n, np.float32)
    pairs = np.zeros(n, np.int64)  # tiles of the rectangle (`raster.tiles.pair_counts`), 0 where not on
    col = out[:, P_R:P_B + 1]  # the colour columns, one view (not one per Gaussian in the loop)
    some = active.shape[0] > 0
    for i in numba.prange(n):
        if some and not active[i]:
            continue  # merged into a parent by the level of detail (never binned: pairs 0)
        px = means[i, 0] * 1.0
        py = means[i, 1] * 1.0
        pz = means[i, 2] * 1.0
        x = w2c[0, 0] * px + w2c[0, 1] * py + w2c[0, 2] * pz + w2c[0, 3]
        y = w2c[1, 0] * px + w2c[1, 1] * py + w2c[1, 2] * pz + w2c[1, 3]
        z = w2c[2, 0] * px + w2c[2, 1] * py + w2c[2, 2] * pz + w2c[2, 3]
        out[i, P_Z] = z
        zs[i] = z
        o = opac[i] * 1.0
        if not z > near or not o >= alpha_min:
            continue  # behind the near plane, or never visible through the alpha cut
        mx = fx * x / z + cx
        my = fy * y / z + cy
        qw, qx, qy, qz = quats[i, 0] * 1.0, quats[i, 1] * 1.0, quats[i, 2] * 1.0, quats[i, 3] * 1.0
        r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
        tx = z * min(lim_x, max(-lim_x, x / z))
        ty = z * min(lim_y, max(-lim_y, y / z))
        j00 = fx / z
        j02 = -fx * tx / (z * z)
        j11 = fy / z
        j12 = -fy * ty / (z * z)
        sxx = dilation
        sxy = 0.0
        syy = dilation
        for c in range(3):  # T = J W R S, column c; the footprint is T T^T
            if c == 0:
                rc0, rc1, rc2 = r00, r10, r20
            elif c == 1:
                rc0, rc1, rc2 = r01, r11, r21
            else:
                rc0, rc1, rc2 = r02, r12, r22
            wr0 = w2c[0, 0] * rc0 + w2c[0, 1] * rc1 + w2c[0, 2] * rc2
            wr1 = w2c[1, 0] * rc0 + w2c[1, 1] * rc1 + w2c[1, 2] * rc2
            wr2 = w2c[2, 0] * rc0 + w2c[2, 1] * rc1 + w2c[2, 2] * rc2
            sc = scales[i, c] * 1.0
            t0 = (j00 * wr0 + j02 * wr2) * sc
            t1 = (j11 * wr1 + j12 * wr2) * sc
            sxx += t0 * t0
            sxy += t0 * t1
            syy += t1 * t1
        det = sxx * syy - sxy * sxy
        if not det > 0:
            continue  # degenerate footprint (zero scales, no dilation)
        c2 = 2.0 * math.log(o / alpha_min)
        ex = math.sqrt(c2 * sxx)
        ey = math.sqrt(c2 * syy)
        bx0 = math.ceil(mx - ex - 0.5)
        bx1 = math.floor(mx + ex - 0.5)
        by0 = math.ceil(my - ey - 0.5)
        by1 = math.floor(my + ey - 0.5)
        if bx1 < 0 or by1 < 0 or bx0 > width - 1 or by0 > height - 1 or bx0 > bx1 or by0 > by1:
            continue  # footprint off the image
        on[i] = True
        out[i, P_MX] = mx
        out[i, P_MY] = my
        out[i, P_CA] = syy / det
        out[i, P_CB] = -sxy / det
        out[i, P_CC] = sxx / det
        out[i, P_EX] = ex
        out[i, P_EY] = ey
        out[i, P_CUT2] = c2
        out[i, P_OPAC] = opac[i]
        # The Gaussian's depth at a pixel: where the pixel's ray meets the plane through its mean
        # normal to its shortest axis n (a surface Gaussian is a disc: its own plane; PGSR's
        # planar depth), z(r) = (n.mu) / (n.r) for r = (x, y, 1), linearised at the mean:
        # grad_r z = -z b / (r0.b) with b = n (n.mu). Its mean's z alone is off by up to its
        # radius times the surface's slope; the peak of its density along the ray (RaDe-GS,
        # b = Sigma_cam^-1 mu) is pulled toward the mean's z at grazing incidence, where the
        # ray's path across the disc is long: on a ground of 1 cm x 1 mm discs seen at 83 degrees
        # from its normal that was 4% short (test_subpixel_discs_on_a_grazing_ground_...).
        l0 = 0.0
        l1 = 0.0
        l2 = 0.0
        smax = 0.0
        smin = 1e300
        for c in range(3):  # the shortest axis in camera coordinates, W R e_c
            if c == 0:
                rc0, rc1, rc2 = r00, r10, r20
            elif c == 1:
                rc0, rc1, rc2 = r01, r11, r21
            else:
                rc0, rc1, rc2 = r02, r12, r22
            sc = max(scales[i, c] * 1.0, 1e-12)
            smax = max(smax, sc)
            if sc < smin:
                smin = sc
                l0 = w2c[0, 0] * rc0 + w2c[0, 1] * rc1 + w2c[0, 2] * rc2
                l1 = w2c[1, 0] * rc0 + w2c[1, 1] * rc1 + w2c[1, 2] * rc2
                l2 = w2c[2, 0] * rc0 + w2c[2, 1] * rc1 + w2c[2, 2] * rc2
        nm = l0 * x + l1 * y + l2 * z  # n . mu
        l0 *= nm
        l1 *= nm
        l2 *= nm
        rb = (x * l0 + y * l1 + z * l2) / z  # r0 . b, r0 = mu / z
        gu = 0.0
        gv = 0.0
        if rb > 0:
            gu = -z * l0 / rb / fx
            gv = -z * l1 / rb / fy
        out[i, P_GU] = gu  # written either way: the rows are reused between frames (`_reused_rows`)
        out[i, P_GV] = gv
        # the plane over the whole footprint, its slope capped (an edge-on disc's plane is
        # steep), plus the disc's own extent (`MAX_DEPTH_SLOPE`)
        out[i, P_ZR] = 3.0 * smax + max(ex, ey) * min(math.sqrt(gu * gu + gv * gv),
                                                      MAX_DEPTH_SLOPE * z * (1.0 / fx + 1.0 / fy) * 0.5)
        rect[i, 0] = int(max(bx0, 0)) // 16
        rect[i, 1] = int(max(by0, 0)) // 16
        rect[i, 2] = int(min(bx1, width - 1)) // 16
        rect[i, 3] = int(min(by1, height - 1)) // 16
        pairs[i] = (rect[i, 2] - rect[i, 0] + 1) * (rect[i, 3] - rect[i, 1] + 1)
        dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dn > 0:
            dx, dy, dz = dx / dn, dy / dn, dz / dn
        sx_ = shrot[0, 0] * dx + shrot[0, 1] * dy + shrot[0, 2] * dz
        sy_ = shrot[1, 0] * dx + shrot[1, 1] * dy + shrot[1, 2] * dz
        sz_ = shrot[2, 0] * dx + shrot[2, 1] * dy + shrot[2, 2] * dz
        sh_color_one(sh, i, k, sx_, sy_, sz_, col, i)
    return rect, on, zs, pairs


def ray_norms(camera: Camera) -> np.ndarray:
    """(H, W) float32 |((u - cx)/fx, (v - cy)/fy, 1)|: distance along the ray = z * this."""
    u = (np.arange(camera.width) + PIXEL_CENTER - camera.cx) / camera.fx
    v = (np.arange(camera.height) + PIXEL_CENTER - camera.cy) / camera.fy
    return np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)


def _scene_z(scene_depth, camera: Camera) -> np.ndarray:
    """(H, W) ray distances (inf: nothing) -> camera z, float32; None -> all inf."""
    if scene_depth is None:
        return np.full((camera.height, camera.width), np.inf, np.float32)
    d = np.asarray(scene_depth, np.float32)
    if d.shape != (camera.height, camera.width) or np.isnan(d).any():
        raise ConfigError(f"scene_depth: expected ({camera.height}, {camera.width}) ray distances without NaN, got {d.shape}")
    return (d / ray_norms(camera)).astype(np.float32)


@dataclass(frozen=True)
class LayerImage:
    """The particles of a joint pass (`rasterize_splats_with_particles`), numpy: color (H, W, 3)
    premultiplied linear radiance, each particle weighted by the transmittance of everything in
    front of it, splats included; alpha (H, W) their share of the pixel; depth (H, W) their
    weighted mean distance along the ray, inf where alpha is 0. The pixel is color + (1 - alpha)
    x the splat image beside it (composited over its background): the one sort's composite."""

    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class JointImage:
    """A joint pass (`rasterize_splats_with_particles`). splat: the splat as seen behind the
    particles in front of it, its rgb and alpha the COLOUR SHARE (divided by 1 - layer.alpha,
    the pixel's share left to it: layer.color + (1 - layer.alpha) x (splat.rgb + (1 -
    splat.alpha) x background) is the pixel), its depths its own; own_alpha (H, W): the splat's
    OWN alpha, 1 - the product of its Gaussians' (1 - a), as if the particles were not there
    (what "is the splat opaque here?" asks: labels, surface layers, faint front layers; a drop
    behind a faint splat takes the colour share up, not this); layer: the particles."""

    splat: SplatImage
    own_alpha: np.ndarray
    layer: LayerImage


def rasterize_splats(model: SplatModel, camera: Camera, *, scene_depth: np.ndarray | None = None,
                     settings: SplatSettings = SplatSettings(), timings: dict | None = None) -> SplatImage:
    """The fast path (numba). scene_depth: optional (H, W) distance along each pixel's ray to
    something opaque in front of the splat (inf where nothing): Gaussians whose camera z is not
    in front of it are skipped there. timings: optional dict that receives per-stage seconds."""
    return _rasterize(model, camera, scene_depth, settings, timings, None, None)


def rasterize_splats_with_particles(model: SplatModel, camera: Camera, particles, *,
                                    scene_depth: np.ndarray | None = None, particle_depth: np.ndarray | None = None,
                                    settings: SplatSettings = SplatSettings(), timings: dict | None = None) -> JointImage:
    """The splat and weather particles (`raster.gaussians.Gaussians`, linear colour, the
    particles' default `RasterSettings`) sorted in ONE depth order and composited in the same
    pass, each by its own rules (`raster.tiles`); the particles depth-tested against
    particle_depth (like scene_depth; None: nothing in the way) -> `JointImage`."""
    return _rasterize(model, camera, scene_depth, settings, timings, particles, particle_depth)


def _rasterize(model: SplatModel, camera: Camera, scene_depth, settings: SplatSettings, timings, particles,
               particle_depth):
    """`rasterize_splats` (particles None) and `rasterize_splats_with_particles`: one code path."""
    import time

    h, w = camera.height, camera.width
    tiles_x, tiles_y = -(-w // TILE_PX), -(-h // TILE_PX)
    rgb = np.zeros((h, w, 3), np.float32)
    trans = np.ones((h, w), np.float32)
    zsum = np.zeros((h, w), np.float32)
    zmed = np.full((h, w), np.inf, np.float32)
    tm = {} if timings is None else timings
    joint = particles is not None
    t0 = time.perf_counter()
    splat_z = _scene_z(scene_depth, camera)
    active = None
    if settings.lod_px > 0 and len(model):
        from .splat_lod import lod_active, splat_lod

        lod = splat_lod(model)
        active = lod_active(lod, camera, float(settings.lod_px), float(settings.near_m))
        model = lod.merged
        tm["lod_drawn"] = int(active.sum())
    if len(model):
        fp, rect, on, z, counts = project_packed(model, camera, settings, active)
    else:  # zero Gaussians: an empty splat (particles alone, if any)
        if not joint:
            alpha, depth, med = finish_kernel(trans, zsum, zmed, ray_norms(camera))
            return SplatImage(rgb, alpha, depth, med)
        fp, z = packed_rows(0), np.zeros(0, np.float32)
        rect, on, counts = np.zeros((0, 4), np.int32), np.zeros(0, np.bool_), np.zeros(0, np.int64)
    # 3DGS's rules: the 1/255 footprint (no separate cut-off test), stop before saturating
    first = TileSet(fp, TileRules.splats(settings.alpha_min, settings.alpha_max, settings.t_min), splat_z)
    second, layer = empty_set(first), no_layer()
    if joint:
        from .gaussians import RasterSettings, particle_footprints

        ps = RasterSettings()
        pfp, prect, pon = particle_footprints(particles, camera, ps)
        # the particles' rules: the sigma_cutoff footprint tested per pixel, stop after
        second = TileSet(pack_footprints(pfp), TileRules.particles(ps.alpha_max, ps.t_min), _scene_z(particle_depth, camera))
        layer = LayerState(np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32), np.zeros((h, w), np.float32),
                           np.ones((h, w), np.float32), np.ones((h, w), np.float32), np.zeros((h, w), np.float32))
        z, rect, on = np.concatenate([z, pfp.z]), np.concatenate([rect, prect]), np.concatenate([on, pon])
        counts = np.concatenate([counts, pair_counts(prect[:, :2], prect[:, 2:], pon)])
    t1 = time.perf_counter()
    # one depth order over both sets (float32 keys; ties are arbitrary, as on the GPU), cut into runs of at most max_pairs
    # tile pairs: the memory of the binning is bounded however many particles fall
    chunks = depth_chunks(z, counts, int(settings.max_pairs), stable=False)
    t2 = time.perf_counter()
    tiles = tile_order(tiles_x * tiles_y, numba.get_num_threads())
    t_bin = t_comp = 0.0
    pairs = most = 0
    read = np.zeros(tiles_x * tiles_y, np.int64)
    for chunk in chunks:
        ta = time.perf_counter()
        offsets, ids = bin_kernel(chunk.astype(np.int64), rect, tiles_x, tiles_x * tiles_y)
        tb = time.perf_counter()
        # the kernel carries each pixel's state (its transmittances, stopped or not) into the next run
        composite_kernel(BinnedPairs(offsets, ids, tiles, tiles_x), first, second, TileState(rgb, trans, zsum, zmed), layer,
                         bool(settings.early_out), read)
        t_bin += tb - ta
        t_comp += time.perf_counter() - tb
        pairs += len(ids)
        most = max(most, len(ids))
    tm.update(project=t1 - t0, sort=t2 - t1, bin=t_bin, composite=t_comp, pairs=pairs, pairs_read=int(read.sum()),
              most_pairs=most, chunks=len(chunks), visible=int(sum(len(c) for c in chunks)))
    norms = ray_norms(camera)
    if not joint:
        alpha, depth, med = finish_kernel(trans, zsum, zmed, norms)
        return SplatImage(rgb, alpha, depth, med)
    return _split_joint(rgb, trans, zsum, zmed, layer, norms)


def _split_joint(rgb, trans, zsum, zmed, layer, norms) -> JointImage:
    """A joint pass's sums -> `JointImage`: the layer's weight A and the splat's share s (each
    summed in the kernel), the pixel's share left to the splat 1 - A = |T| + s (a sum, not a
    difference of two float32 sums near 1: no cancellation where the particles nearly saturate
    the pixel, and s is exactly 0 where no splat is; where no particle is, s = 1 - |T| and
    1 - A = 1, as in a one-set pass); the splat's rgb / (1 - A), alpha s / (1 - A), expected
    depth its sum of w z / s; its own alpha 1 - its own transmittance."""
    big_a = layer.weight
    under = big_a > 0  # pixels a particle reached (elsewhere the one-set pass: 1 - T, rest 1)
    s = np.where(under, layer.first_weight, np.float32(1.0) - np.abs(trans))
    rest = np.where(under, np.maximum(np.abs(trans) + s, np.float32(1e-30)), np.float32(1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(s > 0, zsum / s * norms, np.inf).astype(np.float32)
        ldepth = np.where(big_a > 0, layer.zsum / big_a * norms, np.inf).astype(np.float32)
    splat = SplatImage((rgb / rest[..., None]).astype(np.float32), (s / rest).astype(np.float32), depth,
                       (zmed * norms).astype(np.float32))
    own = (np.float32(1.0) - np.abs(layer.first_trans)).astype(np.float32)
    return JointImage(splat, own, LayerImage(layer.rgb, big_a.astype(np.float32), ldepth))


def rasterize_splats_reference(model: SplatModel, camera: Camera, *, scene_depth: np.ndarray | None = None,
                               settings: SplatSettings = SplatSettings(), cutoffs: bool = True,
                               window: tuple[int, int, int, int] | None = None, chunk_px: int = 4096) -> SplatImage:
    """Every Gaussian at every pixel (numpy float64). cutoffs=True applies the 3DGS rules the
    fast path applies (alpha < alpha_min skipped, the t_min stop); cutoffs=False is the exact
    sum sum_i c_i a_i prod_{j<i} (1 - a_j). O(N H W): tiny scenes only. window (x0, y0, w, h):
    only those pixels of the camera's image (the image model, fov clamp included, is the full
    camera's) -> a SplatImage of the window's size."""
    x0, y0, w, h = (0, 0, camera.width, camera.height) if window is None else window
    proj = project_splats_reference(model, camera, settings)
    idx = np.flatnonzero(proj.valid)
    idx = idx[np.argsort(proj.z[idx], kind="stable")]
    mu, con, z, zpl = proj.means2d[idx], proj.conics[idx], proj.z[idx], proj.zplane[idx]
    op, col = model.opacities[idx].astype(np.float64), proj.colors[idx].astype(np.float64)
    ys, xs = np.mgrid[y0 : y0 + h, x0 : x0 + w]
    pix = np.stack([xs.ravel(), ys.ravel()], -1) + PIXEL_CENTER
    sz = _scene_z(scene_depth, camera)[y0 : y0 + h, x0 : x0 + w].ravel().astype(np.float64)
    rgb = np.zeros((h * w, 3))
    alpha = np.zeros(h * w)
    zs = np.zeros(h * w)
    zmed = np.full(h * w, np.inf)
    for s in range(0, h * w, chunk_px):
        d = pix[s : s + chunk_px, None, :] - mu[None]  # (p, N, 2)
        m2 = con[:, 0] * d[..., 0] ** 2 + 2 * con[:, 1] * d[..., 0] * d[..., 1] + con[:, 2] * d[..., 1] ** 2
        a = np.minimum(settings.alpha_max, op * np.exp(-0.5 * m2))
        if cutoffs:
            a = np.where(a < settings.alpha_min, 0.0, a)
        a = np.where(z[None, :] < sz[s : s + chunk_px, None], a, 0.0)  # the depth test
        t_after = np.cumprod(1.0 - a, axis=1)
        t_before = np.concatenate([np.ones((len(a), 1)), t_after[:, :-1]], 1)
        wgt = a * t_before
        if cutoffs:  # stop before the first Gaussian that takes T below t_min
            wgt = np.where(t_after >= settings.t_min, wgt, 0.0)
            stopped = np.cumsum(t_after < settings.t_min, axis=1) > 0
            wgt = np.where(stopped, 0.0, wgt)
            t_after = np.where(stopped, np.inf, t_after)
        den = 1.0 - (zpl[:, 0] * d[..., 0] + zpl[:, 1] * d[..., 1]) / z  # the plane exactly (see the kernel)
        far = z + zpl[:, 2]
        with np.errstate(divide="ignore"):
            zp = np.where(den > PLANE_MIN_DEN, np.clip(z / np.where(den > PLANE_MIN_DEN, den, 1.0), z - zpl[:, 2], far), far)  # (p, N)
        rgb[s : s + chunk_px] = wgt @ col
        alpha[s : s + chunk_px] = wgt.sum(1)
        zs[s : s + chunk_px] = (wgt * zp).sum(1)
        cross = (t_before > 0.5) & (t_after <= 0.5)
        first = cross.argmax(1)
        has = cross.any(1)
        zmed[s : s + chunk_px] = np.where(has, zp[np.arange(len(zp)), first] if len(z) else np.inf, np.inf)
    norms = ray_norms(camera)[y0 : y0 + h, x0 : x0 + w].ravel().astype(np.float64)
    depth = np.where(alpha > 0, zs / np.where(alpha > 0, alpha, 1) * norms, np.inf)
    return SplatImage(rgb.reshape(h, w, 3).astype(np.float32), alpha.reshape(h, w).astype(np.float32),
                      depth.reshape(h, w).astype(np.float32), (zmed * norms).reshape(h, w).astype(np.float32))


def rasterize_splats_with_particles_reference(model: SplatModel, camera: Camera, particles, *,
                                              scene_depth: np.ndarray | None = None,
                                              particle_depth: np.ndarray | None = None,
                                              settings: SplatSettings = SplatSettings()) -> JointImage:
    """The definition of the joint pass (`rasterize_splats_with_particles`), numpy float64: every
    scene Gaussian (`project_splats_reference`) and every particle (`raster.gaussians.project`,
    the particles' default `RasterSettings`) at every pixel, in one order by camera z (stable,
    splats before particles at a tie), each with its own alpha clamp and depth test, composited
    by the one transmittance they share: w_i = a_i prod_{j<i} (1 - a_j). No cut-offs, alpha
    floor or early stop (the fast path's approximations, bounded in its test). O((N + P) H W):
    tiny scenes only. -> `JointImage` with the same meanings."""
    import torch

    from .gaussians import RasterSettings, project

    ps = RasterSettings()
    h, w = camera.height, camera.width
    sp = project_splats_reference(model, camera, settings)
    with torch.no_grad():
        pp = project(particles, camera, settings=ps)
    pv = pp.valid.numpy() & (pp.z.numpy() > ps.near_m)
    n_s = int(sp.valid.sum())
    mu = np.concatenate([sp.means2d[sp.valid], pp.means2d.numpy()[pv].astype(np.float64)])
    con = np.concatenate([sp.conics[sp.valid], pp.conics.numpy()[pv].astype(np.float64)])
    z = np.concatenate([sp.z[sp.valid], pp.z.numpy()[pv].astype(np.float64)])
    zpl = np.concatenate([sp.zplane[sp.valid], np.zeros((int(pv.sum()), 3))])
    op = np.concatenate([model.opacities[sp.valid].astype(np.float64), particles.opacities.numpy()[pv].astype(np.float64)])
    col = np.concatenate([sp.colors[sp.valid], particles.colors.numpy()[pv].astype(np.float64)])
    is_p = np.arange(len(z)) >= n_s
    amax = np.where(is_p, ps.alpha_max, settings.alpha_max)
    order = np.lexsort((is_p, z))  # by z, splats first at a tie
    mu, con, z, zpl, op, col, is_p, amax = (a[order] for a in (mu, con, z, zpl, op, col, is_p, amax))
    ys, xs = np.mgrid[0:h, 0:w]
    pix = np.stack([xs.ravel(), ys.ravel()], -1) + PIXEL_CENTER
    sz = _scene_z(scene_depth, camera).ravel().astype(np.float64)
    pz = _scene_z(particle_depth, camera).ravel().astype(np.float64)
    d = pix[:, None, :] - mu[None]  # (P, N, 2)
    m2 = con[:, 0] * d[..., 0] ** 2 + 2 * con[:, 1] * d[..., 0] * d[..., 1] + con[:, 2] * d[..., 1] ** 2
    a = np.minimum(amax, op * np.exp(-0.5 * m2))
    a = np.where(z[None, :] < np.where(is_p[None, :], pz[:, None], sz[:, None]), a, 0.0)  # each set's depth test
    t_after = np.cumprod(1.0 - a, axis=1)
    t_before = np.concatenate([np.ones((len(a), 1)), t_after[:, :-1]], 1)
    wgt = a * t_before
    den = 1.0 - (zpl[:, 0] * d[..., 0] + zpl[:, 1] * d[..., 1]) / z  # the splats' depth plane (see the kernel)
    far = z + zpl[:, 2]
    with np.errstate(divide="ignore"):
        zp = np.where(den > PLANE_MIN_DEN, np.clip(z / np.where(den > PLANE_MIN_DEN, den, 1.0), z - zpl[:, 2], far), far)
    ws, wp = np.where(is_p, 0.0, wgt), np.where(is_p, wgt, 0.0)
    big_a, s = wp.sum(1), ws.sum(1)
    rest = np.maximum(1.0 - big_a, 1e-30)
    own_after = np.cumprod(np.where(is_p, 1.0, 1.0 - a), axis=1)  # the splat's own transmittance
    own_before = np.concatenate([np.ones((len(a), 1)), own_after[:, :-1]], 1)
    cross = ~is_p[None, :] & (own_before > 0.5) & (own_after <= 0.5)
    zmed = np.where(cross.any(1), zp[np.arange(len(zp)), cross.argmax(1)] if len(z) else np.inf, np.inf)
    norms = ray_norms(camera).ravel().astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(s > 0, (ws * zp).sum(1) / s * norms, np.inf)
        ldepth = np.where(big_a > 0, (wp * z).sum(1) / big_a * norms, np.inf)
    own = 1.0 - (own_after[:, -1] if len(z) else np.ones(h * w))
    f32 = lambda x, *shape: np.asarray(x, np.float32).reshape(h, w, *shape)  # noqa: E731
    splat = SplatImage(f32((ws @ col) / rest[:, None], 3), f32(s / rest), f32(depth), f32(zmed * norms))
    return JointImage(splat, f32(own), LayerImage(f32(wp @ col, 3), f32(big_a), f32(ldepth)))
