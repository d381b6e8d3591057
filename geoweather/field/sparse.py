"""Sparse surface points of a posed capture without depth: ORB matches between neighbouring views,
triangulated with the dataset's own cameras (what COLMAP's sparse model gives nerfstudio for its
scene box).

A capture's stated box is a bound, not where its surfaces are: instant-ngp's `aabb_scale` cube
(side 4 on its published fox) holds the cameras themselves and three quarters empty space, so a
grid of 160^3 vertices over it puts ~24 voxels across the fox head. The box of the triangulated
points (robust percentiles, grown by a margin) is where the surfaces the photos agree on lie; the
outer shell (`outer.py`) and the background take what lies beyond it.

Measured on the fox (downscale 2, 5 neighbouring pairs): median reprojection error of the
triangulated matches 0.23-0.30 px with the loaded poses and undistorted intrinsics, i.e. the
poses, the instant-ngp scale/offset and the OpenGL -> OpenCV axes are consistent.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from ..conventions import PIXEL_CENTER


@dataclass(frozen=True)
class SparseConfig:
    """Knobs of the sparse triangulation (`sparse_points`)."""

    max_side: int = 640
    """Images are shrunk so their longest side is at most this many pixels before ORB."""
    features: int = 2000
    """ORB keypoints per image."""
    neighbours: int = 2
    """Each view is matched with this many nearest views (camera centres, facing within 60 deg)."""
    max_reprojection_px: float = 1.5
    """A triangulated point is kept when it reprojects within this many (shrunk) pixels in both views."""
    min_parallax_deg: float = 1.0
    """... and when its two rays meet at least at this angle (depth is undetermined below it)."""
    min_points: int = 200
    """Fewer points than this: no box is estimated (`points_box` returns None)."""
    lo_pct: float = 1.0
    hi_pct: float = 99.0
    """Percentiles of the points' coordinates that bound the box (strays and mismatches cut)."""
    margin: float = 0.1
    """The percentile box is grown by this share of its size on every side."""


def _gray(codes: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    import cv2

    img = codes if codes.dtype == np.uint8 else (codes >> 8).astype(np.uint8)
    g = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    s = min(1.0, max_side / max(g.shape))
    if s < 1.0:
        g = cv2.resize(g, (max(1, round(g.shape[1] * s)), max(1, round(g.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return g, s


def _projection(cam: Camera, s: float) -> np.ndarray:
    """(3, 4) world -> pixel projection of `cam` on an image shrunk by s (pixel centres at +0.5
    in both: the shrink keeps the image's corners)."""
    k = np.array([[cam.fx * s, 0, cam.cx * s], [0, cam.fy * s, cam.cy * s], [0, 0, 1.0]])
    return k @ np.linalg.inv(cam.c2w)[:3]


def neighbour_pairs(cameras: list[Camera], k: int) -> list[tuple[int, int]]:
    """(i, j), i < j: each camera with its k nearest others (by centre) that face within 60 deg."""
    c = np.stack([cam.origin for cam in cameras])
    f = np.stack([cam.forward for cam in cameras])
    pairs = set()
    for i in range(len(cameras)):
        d = np.linalg.norm(c - c[i], axis=1)
        d[i] = np.inf
        d[f @ f[i] < 0.5] = np.inf
        for j in np.argsort(d)[:k]:
            if np.isfinite(d[j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def sparse_points(cameras: list[Camera], codes: list[np.ndarray], config: SparseConfig = SparseConfig(),
                  progress=None) -> np.ndarray:
    """(N, 3) world points triangulated from ORB matches between neighbouring views of
    (undistorted, pinhole) `cameras` with their sRGB `codes` (H, W, 3); (0, 3) when none match.
    `progress`: a tqdm-like bar, its total set to the images plus the pairs and updated once per
    image (features) and once per pair (matching, triangulation)."""
    import cv2

    pairs = neighbour_pairs(cameras, config.neighbours)
    if progress is not None:
        progress.total = len(cameras) + len(pairs)
        progress.refresh()
    orb = cv2.ORB_create(config.features)
    feats = []
    for cam, img in zip(cameras, codes):
        g, s = _gray(img, config.max_side)
        kp, desc = orb.detectAndCompute(g, None)
        # OpenCV puts pixel centres at integers, the cameras at +0.5 (`conventions.PIXEL_CENTER`).
        pts = np.float64([p.pt for p in kp]).reshape(-1, 2) + PIXEL_CENTER
        feats.append((pts, desc, s))
        if progress is not None:
            progress.update(1)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    out = []
    cos_min = np.cos(np.radians(config.min_parallax_deg))
    for a, b in pairs:
        if progress is not None:
            progress.update(1)
        (pa, da, sa), (pb, db, sb) = feats[a], feats[b]
        if da is None or db is None or len(pa) < 8 or len(pb) < 8:
            continue
        m = matcher.match(da, db)
        if len(m) < 8:
            continue
        xa = pa[[x.queryIdx for x in m]]
        xb = pb[[x.trainIdx for x in m]]
        pa_, pb_ = _projection(cameras[a], sa), _projection(cameras[b], sb)
        x = cv2.triangulatePoints(pa_, pb_, xa.T, xb.T)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (x[:3] / x[3]).T
        ok = np.isfinite(x).all(axis=1)
        xh = np.c_[x, np.ones(len(x))]
        for p, obs in ((pa_, xa), (pb_, xb)):
            h = xh @ p.T
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.linalg.norm(h[:, :2] / h[:, 2:] - obs, axis=1)
            ok &= (h[:, 2] > 0) & (err < config.max_reprojection_px)
        ra = x - cameras[a].origin
        rb = x - cameras[b].origin
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = (ra * rb).sum(1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
        ok &= cos < cos_min
        out.append(x[ok])
    return np.concatenate(out) if out else np.zeros((0, 3))


def points_box(points: np.ndarray, config: SparseConfig = SparseConfig()) -> np.ndarray | None:
    """(2, 3) robust box of `points` (percentiles grown by the margin), None with too few points."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) < config.min_points:
        return None
    lo, hi = np.percentile(points, config.lo_pct, axis=0), np.percentile(points, config.hi_pct, axis=0)
    size = np.maximum(hi - lo, 1e-9)
    return np.stack([lo - config.margin * size, hi + config.margin * size])


# The cameras' own triangulated points (a COLMAP model's points3D) see the support around the subject
# where the ORB matches of a few neighbouring views (`sparse_points`, on the downscaled images) see the
# subject alone: on the bible (7 views of a book on a wooden table, downscale 4) 333 of the 363 ORB
# points lie on the book, and the box of them held 74 of the 343 SfM points on the table, so the
# mesh held the book's cover as its largest up-facing plane and the flood's water stood on it.


def seen_support_box(points: np.ndarray | None, c2w: np.ndarray, config: SparseConfig = SparseConfig()) -> np.ndarray | None:
    """(2, 3) box of the support the cameras (M, 4, 4) look down at, in the capture's own
    triangulated points (N, 3) -> None where there is none.

    A table-top capture needs the table in the field's box: its flood stands on the faces of the
    table (`weather.flood`'s far_field "support"), and the scene frame takes the largest up-facing
    plane of the mesh for the support, which in a box cropped to the object is the object's top.
    A support here is a plane of the points below the cameras (sequential RANSAC, largest first)
    that faces their up (`geometry.scene_frame`'s SUPPORT_MAX_TILT_DEG), lies below at least
    SUPPORT_BELOW_CAMERAS of them, holds SUPPORT_MIN_SHARE of the points (the scene frame's rules
    for a support plane of the mesh, `support_plane`) and is looked down at
    (median pitch at least `support_kind`'s TABLETOP_MIN_PITCH_DEG): the planes where the flood
    stands on faces. Cameras held near level (a street, the fox, a room) see their floor to the
    horizon, where the flood's water is a far-field plane that needs no faces: they get no box.
    The box holds every such plane's inliers (lo_pct-hi_pct percentiles), grown along its normal by
    `margin` of their largest side, so that a plane along a world axis lies inside it, not on its face."""
    from ..config import ConfigError
    from ..geometry import scene_frame as sf
    from ..geometry.planes import Plane
    from ..geometry.support_kind import TABLETOP_MIN_PITCH_DEG

    if points is None or len(points) < 30:
        return None
    p = np.asarray(points, np.float64).reshape(-1, 3)
    c2w = np.asarray(c2w, np.float64)
    try:
        up, _ = sf.up_from_cameras(c2w)
    except ConfigError:
        return None  # the poses do not tell up (the scene frame says so where it needs one)
    centres, forward = c2w[:, :3, 3], c2w[:, :3, 2]
    below = p[p @ up < float(np.median(centres @ up))]
    dist = sf.RANSAC_REL_DISTANCE * sf.extent(p)
    boxes = []
    for plane, idx, inl in sf.sequential_planes(below, dist, max(30.0, sf.SUPPORT_MIN_SHARE * len(p))):
        if plane.normal @ up < 0:
            plane = Plane(-plane.normal, -plane.offset)
        n = plane.normal
        if plane.angle_to(up) > sf.SUPPORT_MAX_TILT_DEG:
            continue  # a wall
        if np.mean(plane.signed_distance(centres) > 0) < sf.SUPPORT_BELOW_CAMERAS:
            continue
        pitch = float(np.degrees(np.median(np.arcsin(np.clip(forward @ n, -1.0, 1.0)))))
        if pitch > -TABLETOP_MIN_PITCH_DEG:
            continue
        q = below[idx][inl]
        lo, hi = np.percentile(q, config.lo_pct, axis=0), np.percentile(q, config.hi_pct, axis=0)
        # Grown along the plane's normal only: across it the box ends where the support was seen
        # (a margin there widens the table the scene frame measures, `support_kind`'s width sign).
        depth = config.margin * float((hi - lo).max()) * np.abs(n)
        boxes.append(np.stack([lo - depth, hi + depth]))
    if not boxes:
        return None
    return np.stack([np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)])


def nearest_point_depth(cameras: list[Camera], points: np.ndarray) -> float | None:
    """The 1st percentile over all cameras of the z-depth of the points in front of them (None
    without points): the near bound of the march for a capture without depth maps."""
    if len(points) == 0:
        return None
    z = []
    for cam in cameras:
        zc = (points - cam.origin) @ cam.forward
        zc = zc[zc > 0]
        if zc.size:
            z.append(np.percentile(zc, 1.0))
    return float(min(z)) if z else None
