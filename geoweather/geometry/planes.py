"""Planes in the scene: the ground a flood rises from, fitted from the scene's own geometry.

The ground is found by RANSAC (`ransac_plane_model`, numpy, its candidate triples drawn from the
caller's generator) on points sampled uniformly by area from the ground-labelled faces (road,
sidewalk, terrain); a scene without ground labels (a bare mesh) falls back to its lowest dominant
upward-facing horizontal surface. The RANSAC model is then refined by total least squares on its
inliers (`fit_plane_lstsq`, also the reference the tests hold the RANSAC path to) until its inlier
set stops changing. On a nearly planar ground most candidates lead to the same fixed point, so the
refit does not depend on which one RANSAC drew; on a noisy ground (a fused or reconstructed mesh) the inliers, and so the plane,
do: the draws come from the seed, so the same (points, seed) give the same plane in every process
(Open3D's `segment_plane` draws from its own unseeded global generator: a flood on a splat
proxy got another water plane in every process).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import ConfigError
from ..conventions import GROUND_LABELS, LABELS

# Faces whose normal is within this angle of up count as horizontal, upward-facing ground.
GROUND_MAX_TILT_DEG = 30.0
# The fallback (no ground labels) looks for near-flat faces only: floors and roads, not ramps.
FALLBACK_MAX_TILT_DEG = 15.0
# Height bins of the fallback's area histogram, and the share of all upward horizontal area a bin
# needs to count as "dominant" (so a few low faces, e.g. a pit, do not become the ground).
FALLBACK_BIN_M = 0.1
FALLBACK_MIN_SHARE = 0.1
# RANSAC inlier distance: a road's camber and float noise, well below a curb's 0.15 m.
RANSAC_DISTANCE_M = 0.03
# A fixed count, not the scene frame's stop rule (`scene_frame.ransac_plane`): the flood's ground is
# fitted to ground-labelled faces or to the lowest band of flat ones, which hold most of its points
# (1 in 8 triples is all inliers at a half share), and the refit below reaches the same fixed point.
RANSAC_ITERATIONS = 300
# Least-squares refits of the RANSAC plane on its inliers: repeated until the inlier set stops
# changing (a fixed point, which on a nearly planar ground several RANSAC candidates reach alike:
# the street's road ground gets the same plane from Open3D's candidate and from ours), at most this often.
REFIT_MAX_PASSES = 10
# Candidate planes scored per matrix product (memory: 8 bytes x points x chunk).
RANSAC_CHUNK = 32
N_SAMPLE_POINTS = 20000


@dataclass(frozen=True)
class Plane:
    """The plane n.x = offset; n (3,) float64 unit, pointing to the open side (the sky)."""

    normal: np.ndarray
    offset: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, np.float64).reshape(3)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm == 0:
            raise ValueError("Plane: zero or non-finite normal")
        object.__setattr__(self, "normal", n / norm)
        object.__setattr__(self, "offset", float(self.offset) / norm)

    @classmethod
    def from_point_normal(cls, point, normal) -> "Plane":
        n = np.asarray(normal, np.float64)
        n = n / np.linalg.norm(n)
        return cls(n, float(n @ np.asarray(point, np.float64)))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) float64 height above the plane along its normal."""
        return np.asarray(points, np.float64) @ self.normal - self.offset

    def shifted(self, dist_m: float) -> "Plane":
        """The parallel plane dist_m further along the normal."""
        return Plane(self.normal, self.offset + float(dist_m))

    @property
    def origin(self) -> np.ndarray:
        """(3,) the point of the plane closest to the world origin."""
        return self.normal * self.offset

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Orthonormal tangents (e1, e2) with e1 x e2 = normal; e1 follows world x where it can."""
        n = self.normal
        ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = ref - (ref @ n) * n
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def angle_to(self, other_normal) -> float:
        """Angle in degrees between this normal and `other_normal` (3,)."""
        o = np.asarray(other_normal, np.float64)
        c = abs(self.normal @ o) / np.linalg.norm(o)
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


@dataclass(frozen=True)
class PlaneFit:
    """A fitted ground plane with how it was found: method ("labels" | "lowest_horizontal"),
    the number of points sampled, and the fraction of them within the inlier distance."""

    plane: Plane
    method: str
    n_points: int
    inlier_fraction: float


def sample_faces(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points uniform by area on the triangles `faces` of `vertices` -> (n, 3) float64."""
    tri = np.asarray(vertices, np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if total <= 0:
        return np.zeros((0, 3))
    f = rng.choice(len(tri), size=n, p=area / total)
    u, v = rng.random((2, n))
    flip = u + v > 1  # fold the unit square onto the triangle: uniform barycentrics
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def inside_convex(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) bool: points q (N, 2) inside (or on) the convex polygon poly (K, 2), either winding."""
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0])[None] * (q[:, 1:2] - a[None, :, 1]) - (b[:, 1] - a[:, 1])[None] * (q[:, 0:1] - a[None, :, 0])
    return (cross >= 0).all(1) | (cross <= 0).all(1)


def inside_polygon(q: np.ndarray, poly: np.ndarray, *, chunk: int = 65536) -> np.ndarray:
    """(N,) bool: points q (N, 2) inside the simple polygon poly (K, 2), convex or not, either
    winding (the even-odd crossing rule; a point on a side may fall either way, where
    `inside_convex` counts it in). Chunked: memory ~ chunk x K."""
    q = np.asarray(q, np.float64).reshape(-1, 2)
    a = np.asarray(poly, np.float64)
    b = np.roll(a, -1, axis=0)
    dy = b[:, 1] - a[:, 1]
    slope = np.divide(b[:, 0] - a[:, 0], dy, out=np.zeros_like(dy), where=dy != 0)
    out = np.zeros(len(q), bool)
    for i in range(0, len(q), chunk):
        x, y = q[i:i + chunk, 0:1], q[i:i + chunk, 1:2]
        spans = (a[None, :, 1] > y) != (b[None, :, 1] > y)  # the side crosses the point's row (never a level side)
        xint = a[None, :, 0] + (y - a[None, :, 1]) * slope[None]
        out[i:i + chunk] = (np.count_nonzero(spans & (x < xint), axis=1) % 2) == 1
    return out


def fit_plane_lstsq(points: np.ndarray, *, up=(0.0, 0.0, 1.0)) -> Plane:
    """Total least-squares plane of (N >= 3, 3) points (SVD of the centred points): the
    reference. The normal is oriented toward `up`."""
    p = np.asarray(points, np.float64)
    c = p.mean(0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1]
    if n @ np.asarray(up, np.float64) < 0:
        n = -n
    return Plane.from_point_normal(c, n)


def triple_planes(points: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planes through n triples of (N, 3) float64 points drawn from `rng` (RANSAC's candidates,
    `ransac_plane_model` and `scene_frame.ransac_plane`) -> unit normals (n, 3), offsets (n,), and
    (n,) bool whether the triple spans a plane (a repeated or collinear one does not: zero normal)."""
    tri = points[rng.integers(0, len(points), (n, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1)
    ok = np.isfinite(length) & (length > 0)
    nrm = np.divide(nrm, length[:, None], out=np.zeros_like(nrm), where=ok[:, None])
    return nrm, np.einsum("ij,ij->i", nrm, tri[:, 0]), ok


def ransac_plane_model(points: np.ndarray, rng: np.random.Generator, *, distance_m: float = RANSAC_DISTANCE_M,
                       iterations: int = RANSAC_ITERATIONS) -> Plane:
    """The RANSAC plane of (N >= 3, 3) points: `iterations` planes through three points drawn from
    `rng`, the one with the most points within `distance_m` (the first drawn of equals). A triple
    drawn twice or collinear spans no plane and scores nothing. -> Plane (its normal's sign is the
    triple's)."""
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"ransac_plane_model: need (N >= 3, 3) points, got shape {p.shape}")
    if int(iterations) < 1:
        raise ValueError(f"ransac_plane_model: iterations must be >= 1, got {iterations}")
    nrm, off, ok = triple_planes(p, rng, int(iterations))
    score = np.full(len(nrm), -1, np.int64)
    for a in range(0, len(nrm), RANSAC_CHUNK):
        b = a + RANSAC_CHUNK
        score[a:b] = np.count_nonzero(np.abs(p @ nrm[a:b].T - off[a:b]) <= distance_m, axis=0)
    score[~ok] = -1
    best = int(np.argmax(score))
    if score[best] < 0:
        raise ValueError(f"ransac_plane_model: the {len(p)} points span no plane (all collinear or repeated)")
    return Plane(nrm[best], off[best])


def fit_plane_ransac(points: np.ndarray, *, up=(0.0, 0.0, 1.0), distance_m: float = RANSAC_DISTANCE_M,
                     iterations: int = RANSAC_ITERATIONS, rng: np.random.Generator | None = None) -> tuple[Plane, float]:
    """Dominant plane of (N >= 3, 3) points: RANSAC (`ransac_plane_model`, drawing from `rng`;
    None: a generator seeded 0, so a call is a function of its points), then least squares on
    its inliers, again on the refined plane's inliers until they stop changing (at most
    REFIT_MAX_PASSES fits). -> (plane, inlier fraction)."""
    p = np.asarray(points, np.float64)
    rng = np.random.default_rng(0) if rng is None else rng
    plane = ransac_plane_model(p, rng, distance_m=distance_m, iterations=iterations)
    if plane.normal @ np.asarray(up, np.float64) < 0:
        plane = Plane(-plane.normal, -plane.offset)
    prev = None
    for _ in range(REFIT_MAX_PASSES):
        inl = np.abs(plane.signed_distance(p)) <= distance_m
        if inl.sum() < 3 or (prev is not None and np.array_equal(inl, prev)):
            break
        plane = fit_plane_lstsq(p[inl], up=up)
        prev = inl
    frac = float(np.mean(np.abs(plane.signed_distance(p)) <= distance_m))
    return plane, frac


def _face_geometry(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray):
    tri = np.asarray(vertices, np.float64)[faces]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cr, axis=1)
    cos_up = np.divide(cr @ up, area2, out=np.zeros(len(cr)), where=area2 > 0)
    height = tri.mean(1) @ up
    return 0.5 * area2, cos_up, height


def ground_faces(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray, up) -> tuple[np.ndarray, str]:
    """Indices of the faces the ground is fitted to, and which rule chose them.

    "labels": road / sidewalk / terrain faces tilted at most GROUND_MAX_TILT_DEG (no curbs, no
    walls). "lowest_horizontal" (no ground labels): faces within FALLBACK_MAX_TILT_DEG of up, in
    the lowest height band that holds at least FALLBACK_MIN_SHARE of all such area.
    An empty array means the scene has no ground.
    """
    up = np.asarray(up, np.float64)
    if len(faces) == 0:
        return np.zeros(0, np.int64), "none"
    area, cos_up, height = _face_geometry(vertices, faces, up)
    ground_ids = np.array([LABELS[k] for k in GROUND_LABELS])
    labelled = np.isin(face_labels, ground_ids)
    sel = labelled & (cos_up >= np.cos(np.radians(GROUND_MAX_TILT_DEG))) & (area > 0)
    if sel.any():
        return np.flatnonzero(sel), "labels"
    flat = (cos_up >= np.cos(np.radians(FALLBACK_MAX_TILT_DEG))) & (area > 0)
    if not flat.any():
        return np.zeros(0, np.int64), "none"
    h, a = height[flat], area[flat]
    bins = np.floor((h - h.min()) / FALLBACK_BIN_M).astype(np.int64)
    share = np.bincount(bins, weights=a) / a.sum()
    enough = np.flatnonzero(share >= FALLBACK_MIN_SHARE)
    # No band holds that share when the flat area is spread over many bands (a scene in large
    # units, or terraced): the band holding the most of it is then the ground.
    lowest = int(enough[0]) if len(enough) else int(np.argmax(share))
    band = (bins >= lowest - 1) & (bins <= lowest + 1)
    return np.flatnonzero(flat)[band], "lowest_horizontal"


def fit_ground_plane(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray, *, up=(0.0, 0.0, 1.0),
                     seed: int = 0, n_points: int = N_SAMPLE_POINTS, where: str = "ground",
                     scene_name: str = "scene") -> PlaneFit:
    """Fit the ground plane of a labelled mesh (see the module docstring).

    vertices (V, 3), faces (F, 3), face_labels (F,) uint8; up (3,): which way the sky is.
    Raises ConfigError (naming `where`) when the scene has no ground to fit.
    """
    idx, method = ground_faces(vertices, faces, face_labels, up)
    if len(idx) == 0:
        raise ConfigError(
            f"{where}: scene {scene_name!r} has no ground to fit (no road/sidewalk/terrain faces and no "
            f"upward horizontal surface); give the plane explicitly as {where}=nx,ny,nz,d"
        )
    rng = np.random.default_rng([int(seed), 0x9A0D])
    pts = sample_faces(vertices, faces[idx], int(n_points), rng)
    plane, frac = fit_plane_ransac(pts, up=up, rng=rng)
    return PlaneFit(plane, method, len(pts), frac)
