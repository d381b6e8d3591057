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
from typing import TYPE_CHECKING

import numpy as np

from ..cameras import Camera
from ..conventions import PIXEL_CENTER

if TYPE_CHECKING:
    from ..geometry.planes import Plane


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
    support_max_growth: float = 0.5
    """The support the cameras look down at (`seen_support_box`) grows the box by at most this share
    of its longest side on each face, so its longest side grows at most 1 + 2 x this (2x: every
    cell and march step over the subject at most twice as coarse). The bible's table grows it by
    0.04-0.39 of it on each face; a plane farther out (a floor seen all round) is cut there, said
    in the log."""

    def __post_init__(self) -> None:
        from ..config import ConfigError

        g = self.support_max_growth
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not np.isfinite(g) or g < 0:
            raise ConfigError(f"sparse.support_max_growth: a share of the box's longest side >= 0, got {g!r}")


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

LOOK_AT_POINTS = 10
"""A camera's look-at point is at the median depth, along its view axis, of this many of the
capture's points nearest that axis in angle (on the bible they lie within 1.7-6.7 deg of it)."""


@dataclass(frozen=True)
class SeenSupport:
    """What `seen_support_box` found: the support the cameras look down at, or why there is none."""

    box: np.ndarray | None
    """(2, 3) the support's box (None: no support), in the points' frame."""
    plane: "Plane | None"
    """The support plane, its normal toward the cameras (their up); None without a support."""
    inliers: int
    """Points on the support plane (0 without one)."""
    why: str
    """One phrase: which plane was taken, or why none was."""
    distance: float = 0.0
    """RANSAC's inlier distance the plane was found with (points' units)."""
    stood_on: bool = False
    """The cameras' look-at point lies above the plane (the object stands on it); False where it
    lies on it (a flat object, or an object's own flat top where nothing lies under it)."""

    @property
    def normal(self) -> np.ndarray | None:
        """(3,) unit, the support plane's normal toward the cameras; None without a support."""
        return None if self.plane is None else self.plane.normal


def look_at_points(points: np.ndarray, c2w: np.ndarray, k: int = LOOK_AT_POINTS) -> np.ndarray:
    """(M, 3) each camera's (c2w (M, 4, 4), OpenCV axes: z forward) look-at point: on its view axis
    at the median depth of the k points (N, 3) nearest that axis in angle, of those in front of it."""
    out = []
    for m in np.asarray(c2w, np.float64):
        o, f = m[:3, 3], m[:3, 2]
        d = points - o
        depth = d @ f
        ahead = depth > 0
        if not ahead.any():
            out.append(np.full(3, np.nan))
            continue
        cos = depth[ahead] / np.maximum(np.linalg.norm(d[ahead], axis=1), 1e-300)
        near = np.argsort(-cos)[:k]
        out.append(o + float(np.median(depth[ahead][near])) * f)
    return np.stack(out)


def seen_support_box(points: np.ndarray | None, c2w: np.ndarray, config: SparseConfig = SparseConfig()) -> SeenSupport:
    """The support the cameras (M, 4, 4) look down at, in the capture's own triangulated points
    (N, 3): its box, or why there is none (`SeenSupport`).

    A table-top capture needs the table in the field's box: its flood stands on the faces of the
    table (`weather.flood`'s far_field "support"), and the scene frame takes the largest up-facing
    plane of the mesh for the support, which in a box cropped to the object is the object's top.
    A candidate is a plane of the points below the cameras (sequential RANSAC, largest first)
    that faces their up (`geometry.scene_frame`'s SUPPORT_MAX_TILT_DEG), lies below at least
    SUPPORT_BELOW_CAMERAS of them, holds SUPPORT_MIN_SHARE of the points (the scene frame's rules
    for a support plane of the mesh, `support_plane`) and is looked down at (median pitch at least
    `support_kind`'s TABLETOP_MIN_PITCH_DEG). Cameras held near level (a street, the fox, a room)
    see their floor to the horizon, where the flood's water is a far-field plane that needs no
    faces: they get no box.

    Of the candidates, one is the support: what a table-top capture frames is the object on it, so
    the cameras' view axes meet at the object, which stands on the table. The support is the
    nearest candidate under the cameras' median look-at point (`look_at_points`), the one the
    object stands on; where none lies under it, the one it lies on (within RANSAC's inlier
    distance: a flat object, part of the table's plane). A floor seen round the table lies under
    the table, farther from that point. The object's own flat top (the book's cover) is the plane
    the look-at point lies on where the views aim at it, and lies over it where they aim at the
    object's middle (the bible's point is 0.27 units under its cover, 0.74 over its table): it is
    taken only where nothing lies under it, and it is inside the sparse box anyway.
    A limit (final read X3, not fixed): a flat object (a sheet of paper, a map) on a table over a
    seen floor puts the look-at point on the table's plane, so the floor, which lies under it, is
    taken: the box grows to the floor, cut at `support_max_growth`.

    The box holds its inliers (lo_pct-hi_pct percentiles) and grows along its normal toward the
    cameras only, by `margin` of their largest side: under the table nothing is seen, and a field
    given room there fills it with fuzz (review table-4: half the mesh of a box grown both ways
    lay under the bible's table). Under the plane it ends at its inliers, within the inlier
    distance of it where the plane lies along a world axis; a tilted plane's axis-aligned box
    holds a wedge under its higher side, as wide as the plane's own rise across the box."""
    from ..config import ConfigError
    from ..geometry import scene_frame as sf
    from ..geometry.planes import Plane
    from ..geometry.support_kind import TABLETOP_MIN_PITCH_DEG

    if points is None or len(points) < 30:
        return SeenSupport(None, None, 0, "the dataset has no triangulated points (a COLMAP model's points3D)"
                           if points is None else f"only {len(points)} triangulated points")
    p = np.asarray(points, np.float64).reshape(-1, 3)
    c2w = np.asarray(c2w, np.float64)
    try:
        up, _ = sf.up_from_cameras(c2w)
    except ConfigError:  # the poses do not tell up (the scene frame says so where it needs one)
        return SeenSupport(None, None, 0, "the cameras' poses do not tell up")
    centres, forward = c2w[:, :3, 3], c2w[:, :3, 2]
    below = p[p @ up < float(np.median(centres @ up))]
    dist = sf.RANSAC_REL_DISTANCE * sf.extent(p)
    look = look_at_points(p, c2w)
    look = look[np.isfinite(look).all(1)]
    candidates = []  # (the look-at point's median height over it, plane, its inlier points)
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
        candidates.append((float(np.median(plane.signed_distance(look))) if len(look) else np.nan, plane))
    if not candidates:
        return SeenSupport(None, None, 0, "no plane of its points below the cameras faces their up and is looked down at")
    # Stood on (the look-at point above it) before lain on (within the inlier distance of it).
    under = [c for c in candidates if c[0] > dist] or [c for c in candidates if abs(c[0]) <= dist]
    if not under:
        return SeenSupport(None, None, 0, f"none of the {len(candidates)} planes the cameras look down at lies under "
                                          f"the point their view axes meet")
    height, plane = min(under, key=lambda c: c[0])
    n = plane.normal
    # Its points are all those near it, not those left to it: a plane found before it can take a
    # strip of it (a plane tilted through the book's cover and the table's far side, where the
    # inlier distance is a third of the book's height).
    q = below[np.abs(plane.signed_distance(below)) <= dist]
    lo, hi = np.percentile(q, config.lo_pct, axis=0), np.percentile(q, config.hi_pct, axis=0)
    # Grown along the normal, toward the cameras only: across it the box ends where the support
    # was seen (a margin there widens the table the scene frame measures, `support_kind`'s width sign).
    grow = config.margin * float((hi - lo).max()) * n
    lo, hi = lo + np.minimum(grow, 0.0), hi + np.maximum(grow, 0.0)
    stood_on = height > dist
    return SeenSupport(np.stack([lo, hi]), plane, len(q),
                       f"the plane of {len(q)} points {height:.3g} under the cameras' look-at point "
                       f"(of {len(candidates)} they look down at)", dist, stood_on)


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


# --- the support as the scene frame takes it (field.json's "sfm_support") ------------------------
SEEN_RECORD_POINTS = 4000
"""field.json keeps at most this many of the capture's points (a seeded sample) with its support
plane: what the scene frame measures the table's extent and kind from (`support_kind`'s cover and
width adapt their gap to the points' density, so a uniform sample measures as the whole does).
The bible has 699; 4000 points are ~150 kB of JSON."""
SEEN_CAMERA_TOL = 1e-6
"""A run's cameras are its dataset's (so the dataset's points3D can stand for a run recorded before
field.json kept the support) where each camera's pose is one of the model's within this, relative
to the cameras' extent."""


def support_record(points: np.ndarray | None, c2w: np.ndarray, config: SparseConfig = SparseConfig()) -> dict:
    """field.json's "sfm_support": the support `seen_support_box` finds in the capture's points
    (N, 3) for the training cameras (M, 4, 4) (plane, inlier distance, counts, whether the object
    stands on it, a sample of the points), or why there is none ({"found": False, "why": ...})."""
    seen = seen_support_box(points, c2w, config)
    if seen.plane is None:
        return {"found": False, "why": seen.why}
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) > SEEN_RECORD_POINTS:
        p = p[np.sort(np.random.default_rng(0).choice(len(p), SEEN_RECORD_POINTS, replace=False))]
    return {"found": True, "why": seen.why, "normal": [float(x) for x in seen.plane.normal], "offset": float(seen.plane.offset),
            "distance": float(seen.distance), "inliers": int(seen.inliers), "points": int(len(points)),
            "stood_on": bool(seen.stood_on), "sample": np.round(p, 6).tolist()}


def seen_plane(record, *, source: str = "field.json", where: str = "field.json: sfm_support"):
    """The scene frame's `SeenPlane` of a `support_record` (None where it found none); a record
    that is not one is a one-line ConfigError naming `where`."""
    from ..config import ConfigError
    from ..geometry.planes import Plane
    from ..geometry.scene_frame import SEEN_MIN_POINTS, SeenPlane

    if not isinstance(record, dict) or not isinstance(record.get("found"), bool):
        raise ConfigError(f"{where}: must be an object with a boolean 'found'")
    if not record["found"]:
        return None
    try:
        normal = np.asarray(record["normal"], np.float64).reshape(3)
        sample = np.asarray(record["sample"], np.float64).reshape(-1, 3)
        offset, distance = float(record["offset"]), float(record["distance"])
        inliers, total = int(record["inliers"]), int(record["points"])
        stood_on = record["stood_on"]
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e.__class__.__name__}: {e} (normal, offset, distance, inliers, points, stood_on, sample)") from None
    if not (np.isfinite(normal).all() and np.linalg.norm(normal) > 0 and np.isfinite(sample).all() and np.isfinite(offset)
            and np.isfinite(distance) and distance > 0 and 0 <= inliers <= total and isinstance(stood_on, bool)):
        raise ConfigError(f"{where}: a plane with a finite non-zero normal, a distance > 0, 0 <= inliers <= points, "
                          "finite sample points and a boolean stood_on is needed")
    plane = Plane(normal, offset)
    on = int((np.abs(plane.signed_distance(sample)) <= distance).sum())
    if on < min(SEEN_MIN_POINTS, inliers):  # its z = 0 would be the median of no points (review table-12)
        raise ConfigError(f"{where}: its sample holds {on} points within its distance of its plane ({inliers} "
                          "recorded on it): it is not that plane's record")
    return SeenPlane(plane, sample, distance, inliers, total, stood_on, source)


def dataset_support_record(dataset: str, cameras_c2w: np.ndarray, train_c2w: np.ndarray) -> tuple[dict | None, str]:
    """For a run recorded before field.json kept its support: the `support_record` of its dataset
    (a COLMAP folder) read now -> (record, "") or (None, why not): the dataset moved, or its poses are no longer the run's cameras (`SEEN_CAMERA_TOL`), so its points need not
    be where the run's field is."""
    from pathlib import Path

    from ..config import ConfigError
    from ..io import colmap

    if not dataset or not Path(dataset).exists():
        return None, f"its dataset {dataset or '(none recorded)'} is not there"
    if colmap.find_model(Path(dataset)) is None:  # a transforms.json capture: no triangulated points
        return {"found": False, "why": "the dataset is no COLMAP model: it has no triangulated points"}, ""
    try:
        model = colmap.read_model(Path(dataset))
    except ConfigError as e:
        return None, f"its dataset could not be read ({e})"
    if model.points is None:
        return {"found": False, "why": "the dataset has no triangulated points (a COLMAP model's points3D)"}, ""
    run = np.asarray(cameras_c2w, np.float64)[:, :3, :]
    ours = np.stack([c.c2w for c in model.cameras])[:, :3, :]
    span = max(float(np.ptp(run[:, :, 3], axis=0).max()), 1e-12)
    err = np.abs(run[:, None] - ours[None]).reshape(len(run), len(ours), -1)
    err[..., 3::4] /= span  # translations relative to the cameras' extent, rotations as they are
    worst = float(err.max(-1).min(1).max())
    if worst > SEEN_CAMERA_TOL:
        return None, f"its dataset's poses are not the run's cameras (off by {worst:.3g}): the dataset changed"
    return support_record(model.points, train_c2w), ""
