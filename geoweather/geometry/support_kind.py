"""Whether a support plane below a capture's cameras is a floor people stand on or a table top.

A support plane is a table top where the cameras look down at it (median pitch of their optical
axes at least TABLETOP_MIN_PITCH_DEG below level) and either of two things shows it ends close by:
- cover: of the view rays that cross its level within TABLETOP_RANGE_HEIGHTS camera heights, where
  the reconstruction holds surface, fewer than TABLETOP_MAX_COVER meet surface of it there. A floor
  stops every ray that points down at it (what stands on it aside): people standing hold a camera
  near level, and where they look down at something on the floor, the floor around it fills the
  rest of the view. A table ends at its edge, a short way from an object framed from close by,
  and the rays past the edge fall to a floor the reconstruction holds lower down, or to none.
- width: the plane is narrower (its inliers' 1st-99th percentile diagonal) than
  TABLETOP_MAX_WIDTH_HEIGHTS times the cameras' height above it. A floor seen from where a person
  holds a camera (1.6 m) is reconstructed over metres around what they look at (more than 3.2 m
  across); a surface under twice as wide as the cameras are high above it is a table top (or
  the object's own top) seen from close by. This
  is what tells a reconstruction that holds the table alone (no rays past its edge meet anything,
  so its cover is 1) from a floor; a floor cropped by a reconstruction's box to less than the
  cameras' height is taken for a table (the price of the rule: its scale then comes out 3-5x small).
Both are ratios, the same at any scale. Functions take plain arrays in the source's frame
(`geometry.scene_frame`'s conventions); a `caster` is any object with `intersect(origins, dirs)
-> hits` (t, hit).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .planes import Plane

TABLETOP_MIN_PITCH_DEG = 30.0
TABLETOP_MAX_COVER = 0.8
TABLETOP_MAX_WIDTH_HEIGHTS = 2.0
# The view rays looked at: a TABLETOP_VIEW_RAYS x TABLETOP_VIEW_RAYS grid within
# TABLETOP_VIEW_HALF_ANGLE_DEG of each optical axis (the poses carry no intrinsics; a phone's view
# is 50-65 deg across its short side).
TABLETOP_VIEW_RAYS = 9
TABLETOP_VIEW_HALF_ANGLE_DEG = 25.0
TABLETOP_RANGE_HEIGHTS = 4.0
# A crossing meets the plane where one of its inlier samples lies within this many of their mean
# spacings (the samples are uniform by area, so the spacing is sqrt(area / count)).
TABLETOP_GAP_SPACINGS = 3.0
# A floor's cover below this, cameras looking down at it: the two readings are hard to tell apart
# there (a dining table filling the views reads 0.89), so the eye-height scale says so in its confidence.
FLOOR_SURE_COVER = 0.95
# A sample is on the plane only if its normal is within this of the plane's (where normals are given;
# the scene frame's FLOOR_NORMAL_DEG for a floor's candidates).
ON_PLANE_NORMAL_DEG = 30.0


class SupportKind(NamedTuple):
    """What a support plane below the cameras is (`support_kind`): "floor" or "tabletop", the
    cameras' median pitch (degrees, negative: looking down), the share of their view rays crossing
    its level that meet it (NaN where none cross), how many crossed, and the plane's width over
    the cameras' median height above it (NaN where it was not looked at)."""

    kind: str
    pitch_deg: float
    cover: float
    rays: int
    width_heights: float = float("nan")

    @property
    def why(self) -> str:
        """The evidence, for a note (each measure only where it was taken: no ray may cross the
        plane's level where the source holds surface, and a plane not looked at has no width)."""
        cover = (f"{self.cover:.0%} of {self.rays} view rays crossing its level meet it" if self.rays and np.isfinite(self.cover)
                 else "none of their view rays crosses its level where the source holds surface")
        width = (f"it is {self.width_heights:.2g}x as wide as they are high above it" if np.isfinite(self.width_heights)
                 else "its width was not measured")
        return f"they look down at it ({-self.pitch_deg:.0f} deg, median); {cover}; {width}"


def view_rays(c2w: np.ndarray) -> np.ndarray:
    """(M, 4, 4) camera-to-world, OpenCV axes -> (M, K*K, 3) float64 unit directions of a K x K
    grid (K = TABLETOP_VIEW_RAYS) within TABLETOP_VIEW_HALF_ANGLE_DEG of each optical axis."""
    c2w = np.asarray(c2w, np.float64)
    a = np.tan(np.radians(TABLETOP_VIEW_HALF_ANGLE_DEG)) * np.linspace(-1.0, 1.0, TABLETOP_VIEW_RAYS)
    u, v = (g.reshape(1, -1, 1) for g in np.meshgrid(a, a))
    d = c2w[:, None, :3, 2] + u * c2w[:, None, :3, 0] + v * c2w[:, None, :3, 1]
    return d / np.linalg.norm(d, axis=2, keepdims=True)


def support_kind(c2w: np.ndarray, plane: Plane, points: np.ndarray, *, inlier_distance: float,
                 caster=None, normals: np.ndarray | None = None) -> SupportKind:
    """Whether the support `plane` (toward the sky) below the cameras (M, 4, 4) is a floor or a
    table top (see the module docstring), from the surface samples (N, 3) uniform by area, those
    within inlier_distance of the plane being on it. With a caster, a view ray stopped by
    something standing on the plane before it reaches the plane's level (the object looked at)
    is left out: it says nothing of where the plane ends. With normals (N, 3), only samples facing
    along the plane's normal (within ON_PLANE_NORMAL_DEG) are on it: a wall crossing its level is not
    part of it (it would widen the plane to the room and close the gaps past a table's edge)."""
    c2w = np.asarray(c2w, np.float64)
    n = np.asarray(plane.normal, np.float64)
    pitch = float(np.degrees(np.median(np.arcsin(np.clip(c2w[:, :3, 2] @ n, -1.0, 1.0)))))
    p = np.asarray(points, np.float64)
    on = np.abs(plane.signed_distance(p)) <= inlier_distance
    if normals is not None:
        on &= np.abs(np.asarray(normals, np.float64) @ n) >= np.cos(np.radians(ON_PLANE_NORMAL_DEG))
    inl = p[on]
    o = c2w[:, :3, 3]
    h = plane.signed_distance(o)
    if pitch > -TABLETOP_MIN_PITCH_DEG or len(inl) < 30 or not (h > 0).any():
        return SupportKind("floor", pitch, float("nan"), 0)
    e1, e2 = plane.frame()
    q_in = np.stack([inl @ e1, inl @ e2], 1)
    lo, hi = np.percentile(q_in, [1, 99], axis=0)
    gap = TABLETOP_GAP_SPACINGS * float(np.sqrt(max(np.prod(hi - lo), 1e-300) / len(inl)))
    height = float(np.median(h[h > 0]))
    width = float(np.linalg.norm(hi - lo)) / height
    d = view_rays(c2w)
    dn = d @ n
    hh = np.broadcast_to(h[:, None], dn.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((dn < -1e-6) & (hh > 0), hh / -dn, np.inf)
    run = t * np.sqrt(np.clip(1.0 - dn**2, 0.0, 1.0))  # the crossing's distance across the plane
    ok = np.isfinite(t) & (run <= TABLETOP_RANGE_HEIGHTS * height)
    # Only where the source holds surface (its samples' 1st-99th percentile box across the plane):
    # past that nothing is known, and a floor cut by a reconstruction's box would look bounded.
    q_all = np.stack([p @ e1, p @ e2], 1)
    box_lo, box_hi = np.percentile(q_all, [1, 99], axis=0)
    x = o[:, None] + np.where(ok, t, 0.0)[..., None] * d
    q2 = np.stack([x @ e1, x @ e2], -1)
    ok &= ((q2 >= box_lo) & (q2 <= box_hi)).all(-1)
    rows, cols = np.nonzero(ok)
    q = o[rows] + t[rows, cols, None] * d[rows, cols]
    if caster is not None and len(rows):
        hits = caster.intersect(o[rows].astype(np.float32), d[rows, cols].astype(np.float32))
        th = np.asarray(hits.t, np.float64)
        stop = np.asarray(hits.hit, bool) & np.isfinite(th)
        stop &= plane.signed_distance(o[rows] + np.where(stop, th, 0.0)[:, None] * d[rows, cols]) > gap
        q = q[~stop]
    cover = float("nan")
    if len(q):
        from scipy.spatial import cKDTree

        near = np.isfinite(cKDTree(q_in).query(np.stack([q @ e1, q @ e2], 1), distance_upper_bound=gap)[0])
        cover = float(near.mean())
    table = cover < TABLETOP_MAX_COVER or width < TABLETOP_MAX_WIDTH_HEIGHTS
    return SupportKind("tabletop" if table else "floor", pitch, cover, int(len(q)), width)
