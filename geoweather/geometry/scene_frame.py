"""The scene frame: which way is up, where the ground is, and how many metres a unit is.

Every source is brought into the scene frame (DESIGN.md: +Z up, metres, ground at z = 0) by one
similarity transform x_scene = s R x_source + t, estimated here from what the source has:

- up: from camera poses (the mean of their up vectors, nerfstudio's `orientation_method=up`),
  refined by the dominant support plane below the cameras (seeded RANSAC on surface points); from
  the mesh alone where there are no cameras (the largest plane that supports the rest of the
  scene and whose normal is consistent with the other large planes being walls or parallel to
  it), or the up a source's format conventionally has where no plane passes that rule's own tests
  (a 3DGS file with no cameras: its SfM frame's -y, `SFM_UP`). A support plane more than SUPPORT_MAX_TILT_DEG from the cameras' up is a wall, not a
  floor (the fox: a head on a wall): the cameras' up is kept, made to lie in the large planes
  within WALL_MAX_TILT_DEG of vertical (walls are vertical; a phone pitched at its subject tilts
  its up toward it), and the ground is the scene's lowest surface.
- scale: given, or from metric depth, or from the cameras' height above the floor below them
  (ASSUMED_EYE_HEIGHT_M), or from their distance to what they look at where there is no floor
  (ASSUMED_OBJECT_DISTANCE_M); a mesh with neither is taken to be in metres, a source whose unit
  is known to mean nothing (a splat without cameras) to be ASSUMED_SCENE_EXTENT_M across. Each
  assumption is stated in the estimate.

Each part carries a method name and a confidence in [0, 1]. Functions take plain arrays (points,
normals, camera-to-world matrices with OpenCV axes, in the source's own frame); a `caster` is any
object with `intersect(origins, dirs) -> hits` (t, normal, hit), built over the source's mesh.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

import numpy as np

from ..config import ConfigError
from .planes import Plane, fit_plane_lstsq, inside_convex
from .support_kind import FLOOR_SURE_COVER, TABLETOP_MAX_COVER, TABLETOP_MAX_WIDTH_HEIGHTS, support_kind

# An estimated up within this angle of one of the file's axes is that axis: meshes written by
# tools are usually gravity-aligned, and an estimate this close differs from the axis by noise.
SNAP_DEG = 1.0
# The level-camera up (perpendicular to every camera's x axis) replaces the mean of the cameras'
# image ups where the mean would have the cameras rolled by more than LEVEL_ROLL_MARGIN_DEG (rms)
# beyond the level up's own roll: cameras pitched down from one side of a subject (their mean up
# leans toward it; a real phone capture of a can on a table: 34 deg, 26 deg rms roll against 0.9)
# or looking straight down (a drone's: their image ups are horizontal). The level up is
# undetermined where the cameras' headings spread less than LEVEL_MIN_HEADING_DEG (rms) or their
# x axes leave a plane by more than LEVEL_MAX_RESIDUAL of that spread (rolled cameras).
LEVEL_ROLL_MARGIN_DEG = 10.0
LEVEL_MIN_HEADING_DEG = 8.0
LEVEL_MAX_RESIDUAL = 0.25
# The level up takes the sign of the cameras' mean image up unless that mean is within this
# (a cosine) of level: cameras pitched up to 87 deg (a tower shot from below) keep up pointing up.
LEVEL_SIGN_MIN = 0.05
# Cameras that all look one way (mean forward longer than cos NADIR_MAX_SPREAD_DEG) from centres
# spread over a plane (second extent at least NADIR_MIN_ASPECT of the first) within
# NADIR_MAX_SPREAD_DEG of perpendicular to that way are a survey grid looking down (a mapping
# drone flying alternate lines): up is the normal of that plane (a survey is flown level; the
# forward tilts with the gimbal), signed against their forward.
NADIR_MAX_SPREAD_DEG = 30.0
NADIR_MIN_ASPECT = 0.2
# Such a grid is taken for a survey only where the image ups' mean resultant is below this (alternate
# lines: their ups split two ways); with one heading it is as much a facade scanned on a grid, so
# their mean up is kept, with half its confidence and a note giving the survey's --up.
SURVEY_MAX_UP_AGREEMENT = 0.5
# A support plane whose normal is further than this from the cameras' up is a wall, not a floor.
SUPPORT_MAX_TILT_DEG = 30.0
# Surface points with normals within this angle of up count as candidate floor.
FLOOR_NORMAL_DEG = 30.0
# The final up is the mean normal of the support plane's inliers within this angle of its normal.
REFINE_NORMAL_DEG = 15.0
# A support plane holds at least this share of all surface samples (else it is a ledge).
SUPPORT_MIN_SHARE = 0.05
# ... and lies below at least this share of the cameras.
SUPPORT_BELOW_CAMERAS = 0.9
# RANSAC inlier distance, as a fraction of the candidate points' extent (the unit is unknown).
RANSAC_REL_DISTANCE = 0.003
# Triples RANSAC draws (`ransac_plane`): batches of RANSAC_ITERATIONS, until the chance that none of
# them was all inliers of the best plane so far is under 1 - RANSAC_CONFIDENCE (the usual stop,
# log(1 - p) / log(1 - w^3) at inlier share w), at most RANSAC_MAX_TRIPLES. A floor holding 30 %
# of the points stops after the first batch; a wall holding 6 % would need ~4.3e4 and one of 5 % ~7.1e4, so the
# fox's wall searches end at the cap (final read A5). 500
# triples left the fox's wall to the seed (3 of 10 seeds found none over its WALL_MIN_SHARE bar;
# review frame-1); 10 000 found it at all 10, 3.2-4.6 deg from the cameras' up; these 3.3-3.9
# (1207-1270 inliers: its mesh holds no crisper wall; the densest slab of 60 k samples: 3.5-4.0).
RANSAC_ITERATIONS = 500
RANSAC_CONFIDENCE = 0.9999
RANSAC_MAX_TRIPLES = 40000
# Triples are scored on a seeded sample of at most RANSAC_SCORE_POINTS of the points (a 5 % plane's
# share within ~6 %), and the RANSAC_FINALISTS best of them on all the points.
RANSAC_SCORE_POINTS = 5000
RANSAC_FINALISTS = 32
# Planes the mesh-only estimate extracts, and the angle within which two are parallel/perpendicular.
MESH_PLANES = 6
AXIS_TOL_DEG = 10.0
# With no floor below the cameras, a large plane within this angle of vertical (of the cameras'
# up lying in it) is a wall, and walls are vertical: up is made to lie in it. Phones tilt; papered
# and painted walls do not (the fox's cameras' mean up leans 5 degrees into its wall).
WALL_MAX_TILT_DEG = 10.0
# ... holding at least this share of all surface samples; at most this many walls are looked for.
WALL_MIN_SHARE = 0.05
WALL_PLANES = 4
# Where the first up-facing surface straight below the cameras stands above the support plane by
# more than this share of their height above it, it is a raised support they stand over (a table
# over a reconstructed floor), not the floor's own relief (a kerb, a step, a rug: under a quarter
# of an eye height): it is tested as a table top, and if it is none the heights stay those straight below (to it).
RAISED_SUPPORT_SHARE = 0.25
# A table top narrower than this many times the cameras' distance to what they look at fits inside
# their views (a phone's view is 0.9-1.3 distances across there): it may be the object's own top.
OBJECT_TOP_MAX_WIDTH_DISTANCES = 1.0
# The lowest surface of a scene without ground: this percentile of the heights (floaters aside).
LOWEST_PERCENTILE = 0.5
ASSUMED_EYE_HEIGHT_M = 1.6
"""Camera height above the floor assumed for handheld and street captures, metres."""
ASSUMED_OBJECT_DISTANCE_M = 1.0
"""Camera-to-subject distance assumed for a handheld capture of an object with no floor in view."""
ASSUMED_TABLETOP_DISTANCE_M = 0.5
"""Camera-to-subject distance assumed for a tabletop capture (`support_kind`): a phone held to frame
an object of 10-30 cm on a table (a book, a can, a toy) with a ~50-65 deg field of view stands
0.3-0.7 m from it. The cameras' height above the table is no measure: it is the pitch's share of
that distance, and a person seated or standing holds the phone anywhere from 0.2 to 0.8 m above it."""
ASSUMED_SCENE_EXTENT_M = 20.0
"""Extent (diagonal of the 1st-99th percentile box of its surface) assumed for a source whose unit
means nothing and which has no cameras: a 3D Gaussian splat's .ply alone (its unit is its SfM
run's, arbitrary). 20 m: a street corner, a garden, a courtyard (the scenes splats are trained on);
stated as an assumption with low confidence, overridden by metres_per_unit."""
SFM_UP = (0.0, -1.0, 0.0)
"""The up of a COLMAP world frame (`SFM_UP_CONFIDENCE`): a 3DGS training output keeps its SfM
run's frame (INRIA's convert.py runs COLMAP's mapper and trains in its world), and COLMAP's
world is its first registered image's camera frame (OpenCV: x right, y down, z forward;
normalisation moves and scales it, never turns it). For an upright handheld first photo its
image up, -y, is the world's up, off by that photo's pitch and roll. A convention, not a
measurement: a portrait photo, a tilted first view, or another pipeline's frame (nerfstudio's,
an editor's re-export) breaks it."""
PLANES_FAILED_FACTOR = 0.3
"""The mesh-plane rule's confidence is scaled by this when no plane both supports the scene and
squares with the other large planes (`up_from_planes`): it is then at most 0.3."""
SFM_UP_CONFIDENCE = 0.3
"""How much `SFM_UP` is worth where nothing measures up (a splat with no cameras): 0.3, no more
than a failed plane rule can claim (`PLANES_FAILED_FACTOR`), since it is a convention. It replaces the
mesh-plane rule's up only where that rule failed its own tests (no plane both supports the scene
and squares with its walls), a failure whose confidence is at most this; a plane that passed them
(a floor, a closed room's floor or ceiling) is a measurement and is kept however small its share.
On the three real camera-less splat files read (sessions 14-15) the rule failed on all three
(confidence 0.07, 0.08, 0.15); its ups stood two of them on their sides (fruit's lettering lay
flat, ghar's room on a wall) and put the third, a diffuse cloud no view reads, at +y (168 deg from -y)."""
# Poses this close count as identical: centres (relative to their norm) and orientations.
SAME_POSITION_REL = 1e-6
SAME_ROTATION_DEG = 0.05
# Centres this close to a line (second singular value over the first) count as collinear.
COLLINEAR_REL = 1e-3

# A table outline from the cells its points cover (`covered_outline`, opt-in: a flood's
# table_outline="covered"): gaps narrower than about twice TABLE_CLOSE_SPACINGS spacings (the
# spacing the points would have spread evenly over their hull) are table, wider bays are not (an
# L-shaped desk's notch). On a grid of TABLE_CELLS_PER_SPACING cells a spacing (the outline's
# resolution; its reference is a finer grid).
TABLE_CLOSE_SPACINGS = 5.0
TABLE_CELLS_PER_SPACING = 4
ASSUMED_SCALES = ("camera_height", "object_distance", "tabletop_distance", "assumed_extent")
"""`SceneFrame.scale_est` methods whose metres rest on an assumption (`ASSUMED_EYE_HEIGHT_M`,
`ASSUMED_OBJECT_DISTANCE_M`, `ASSUMED_TABLETOP_DISTANCE_M`, `ASSUMED_SCENE_EXTENT_M`), not on a given or
measured scale."""
# Surface samples the scene-frame estimate looks at (uniform by area): enough for RANSAC to find
# a floor holding 5% of the area, few enough to take ~0.1 s.
FRAME_SAMPLES = 20000
# A support plane the capture's own triangulated points show (`SeenPlane`) is the frame's ground
# only where it holds at least this many of them (`field.sparse.seen_support_box` asks as many)
# and lies within SUPPORT_MAX_TILT_DEG of the cameras' up, as the mesh's support plane must.
SEEN_MIN_POINTS = 30


@dataclass(frozen=True)
class SeenPlane:
    """The support the cameras look down at in the capture's own triangulated points (a COLMAP
    model's points3D; `field.sparse.seen_support_box`), in the source's frame: many views agree on
    each of its points, where the mesh's up-facing faces are the reconstruction's guess (on the
    bible its largest flat up-facing patch is the book's cover, not the table).

    plane: normal toward the cameras; points: (N, 3) the capture's points (or a seeded sample of
    them) it was found in, which measure the table's extent (`support_kind`); distance: RANSAC's
    inlier distance (points' units); inliers, total: points on it, of all the capture's points;
    stood_on: the cameras' look-at point lies above it (the object stands on it); source: where
    the record came from (field.json, or the dataset's points3D read at load)."""

    plane: Plane
    points: np.ndarray
    distance: float
    inliers: int
    total: int
    stood_on: bool = True
    source: str = ""


def seen_plane_refusal(seen: SeenPlane, up0: np.ndarray, centres: np.ndarray) -> str:
    """Why the frame does not take `seen` for its ground given the cameras' up0 and centres (M, 3),
    or "" where it does: too few points on it, a plane the look-at point only lies on (it may be
    the object's own top), one more than SUPPORT_MAX_TILT_DEG from the cameras' up (a wall, or
    poses that disagree with the points), one not below SUPPORT_BELOW_CAMERAS of them, or one with a
    floor the points show under it (`floor_under_seen`).
    `seen_support_box` already drops candidates past that angle from the training cameras' up, so
    a record train writes meets this angle only where the run's cameras' up differs from theirs,
    or where the record comes from elsewhere (review table-4); the bible's plane is 10.1 deg off."""
    if seen.inliers < SEEN_MIN_POINTS:
        return f"only {seen.inliers} points on it (fewer than {SEEN_MIN_POINTS})"
    if not seen.stood_on:
        return "the cameras' look-at point lies on it, not above it (it may be the object's own top)"
    tilt = seen.plane.angle_to(up0)
    if tilt > SUPPORT_MAX_TILT_DEG:
        return f"it is {tilt:.1f} deg from the cameras' up (more than {SUPPORT_MAX_TILT_DEG:g})"
    below = float(np.mean(seen.plane.signed_distance(centres) > 0))
    if below < SUPPORT_BELOW_CAMERAS:
        return f"it lies below only {below:.0%} of the cameras (fewer than {SUPPORT_BELOW_CAMERAS:.0%})"
    floor = floor_under_seen(seen, up0, centres)
    if floor:
        return floor
    return ""


def floor_under_seen(seen: SeenPlane, up0: np.ndarray, centres: np.ndarray) -> str:
    """Why a plane the cameras look at is not what water levels are relative to: the capture's own
    points show a floor under it (a plane of at least SEEN_MIN_POINTS and SUPPORT_MIN_SHARE of them,
    more than 2 inlier distances under it, within SUPPORT_MAX_TILT_DEG of up0 and below
    SUPPORT_BELOW_CAMERAS of the cameras) and most cameras do not stand over it (their centres,
    along its normal, outside the outline of its inliers): a table seen over a floor from round it
    (a garden table on its lawn), where `raised_support`'s rule keeps the floor, so the mesh's fit
    decides as before (review lead-1 of session 17). Cameras over the table (a desk they lean
    over) keep it, as `raised_support` does; so does a table with no floor in view (the bible: 7
    of its 699 points lie that far under it, and only 2 of its 6 training cameras stand over it).
    -> "" where it is what water levels are relative to."""
    h = seen.plane.signed_distance(seen.points)
    under = seen.points[h < -2.0 * seen.distance]
    need = max(float(SEEN_MIN_POINTS), SUPPORT_MIN_SHARE * len(seen.points))
    if len(under) < need:
        return ""
    e1, e2 = seen.plane.frame()
    on = seen.points[np.abs(h) <= seen.distance]
    hull = table_outline(np.stack([on @ e1, on @ e2, np.zeros(len(on))], 1))  # None: no footprint to stand over
    over = 0.0 if hull is None else float(np.mean(inside_convex(np.stack([centres @ e1, centres @ e2], 1), hull[:, :2])))
    if over >= 0.5:
        return ""
    for plane, idx, inl in sequential_planes(under, seen.distance, need):
        if plane.normal @ up0 < 0:
            plane = Plane(-plane.normal, -plane.offset)
        if plane.angle_to(up0) > SUPPORT_MAX_TILT_DEG or np.mean(plane.signed_distance(centres) > 0) < SUPPORT_BELOW_CAMERAS:
            continue  # a wall under the table, or a plane above some cameras
        depth = -float(np.median(seen.plane.signed_distance(under[idx[inl]])))
        return (f"the capture's points show a floor {depth:.4g} units under it ({int(inl.sum())} points) and "
                f"{over:.0%} of the cameras stand over it: a table seen over a floor from round it is not what "
                "water levels are relative to")
    return ""


# The mesh's open table (its up-facing samples over the SfM table's footprint, away from what the
# capture's points show standing on it) is taken to agree with the SfM plane where at least this
# share of it lies within the inlier tolerance of the plane; else the ground's confidence is halved
# and its note says how far the mesh's table lies from it (the field's fuzz, or the plane not the table).
MESH_AGREE_SHARE = 0.5


def mesh_on_plane(points: np.ndarray | None, normals: np.ndarray | None, seen: SeenPlane, plane: Plane,
                  tolerance: float) -> dict:
    """How the mesh's open table lies against `plane`, the SfM table: its up-facing samples (N, 3)
    over the support's footprint (its inliers' 1st-99th percentile rectangle along the plane) lower
    than half the median height of the capture's points standing on it (what stands on it, a
    book's cover, is left out; its lower half stays in, a small share) -> {"samples",
    "samples_over_it" (before the height cut: the share it keeps is said), "within" (share within `tolerance` of the
    plane), "under", "over", "median_height" (units, along its normal)}; {"samples": 0} where there
    are none, {} without a mesh."""
    if points is None or not len(points):
        return {}
    e1, e2 = plane.frame()
    h_seen = plane.signed_distance(seen.points)
    q = seen.points[np.abs(h_seen) <= seen.distance]
    if len(q) < 3:
        return {}
    lo, hi = np.percentile(np.stack([q @ e1, q @ e2], 1), [1, 99], axis=0)
    p = np.asarray(points, np.float64)
    p2 = np.stack([p @ e1, p @ e2], 1)
    keep = ((p2 >= lo) & (p2 <= hi)).all(1)
    if normals is not None:
        keep &= np.abs(np.asarray(normals, np.float64) @ plane.normal) >= np.cos(np.radians(FLOOR_NORMAL_DEG))
    over_it = int(keep.sum())
    standing = seen.points[h_seen > seen.distance]
    s2 = np.stack([standing @ e1, standing @ e2], 1)
    standing = standing[((s2 >= lo) & (s2 <= hi)).all(1)]
    if len(standing):
        keep &= plane.signed_distance(p) < 0.5 * float(np.median(plane.signed_distance(standing)))
    if not keep.any():
        return {"samples": 0, "samples_over_it": over_it}
    h = plane.signed_distance(p[keep])
    return {"samples": int(keep.sum()), "samples_over_it": over_it, "within": round(float(np.mean(np.abs(h) <= tolerance)), 4),
            "under": round(float(np.mean(h < -tolerance)), 4), "over": round(float(np.mean(h > tolerance)), 4),
            "median_height": float(np.median(h))}


AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass(frozen=True)
class Estimate:
    """One part of the frame and how it was obtained: method, confidence in [0, 1], and a note
    (the assumption it rests on, or what it fell back from)."""

    method: str
    confidence: float
    note: str = ""


@dataclass(frozen=True)
class SceneFrame:
    """x_scene = scale * rotation @ x_source + translation (a similarity transform).

    rotation: (3, 3) float64, proper; scale: metres per source unit; translation: (3,) metres.
    up_source: (3,) the up direction in the source's frame; ground_source: the ground plane in
    the source's frame (z = 0 in the scene frame); up, ground, scale_est: how each was obtained.
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    scale: float = 1.0
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    up_source: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    ground_source: Plane = field(default_factory=lambda: Plane(np.array([0.0, 0.0, 1.0]), 0.0))
    up: Estimate = Estimate("scene frame", 1.0)
    ground: Estimate = Estimate("scene frame", 1.0)
    scale_est: Estimate = Estimate("scene frame", 1.0)
    seen_support: dict | None = None
    """The capture's own support plane (`SeenPlane`) where it was offered: whether the ground was
    taken from it, why not, and how the mesh lies against it (the manifest's ground "seen_support")."""
    seen_table: np.ndarray | None = None
    """(K, 3) float64 the outline (convex hull, counter-clockwise) in the scene frame, at z = 0, of
    the table top the capture's own points show where the ground was taken from them and is a table
    top (`SeenPlane`); None otherwise. How far the table reaches where the mesh holds no faces of it."""
    seen_table_points: np.ndarray | None = None
    """(N, 3) float64 the points of that table top in the scene frame (near z = 0), those its outline
    was drawn round, where `seen_table` is set: a flood may outline them otherwise
    (`covered_outline`); None otherwise."""

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 scene-from-source."""
        m = np.eye(4)
        m[:3, :3] = self.scale * np.asarray(self.rotation)
        m[:3, 3] = self.translation
        return m

    @property
    def inverse_matrix(self) -> np.ndarray:
        """(4, 4) float64 source-from-scene."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(self.rotation).T / self.scale
        m[:3, 3] = -m[:3, :3] @ np.asarray(self.translation)
        return m

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.matrix, np.eye(4), atol=1e-12))

    def points_to_scene(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) source points -> (N, 3) float64 scene points."""
        return self.scale * (np.asarray(p, np.float64) @ np.asarray(self.rotation).T) + self.translation

    def points_to_source(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) scene points -> (N, 3) float64 source points."""
        return ((np.asarray(p, np.float64) - self.translation) / self.scale) @ np.asarray(self.rotation)

    def dirs_to_source(self, d: np.ndarray) -> np.ndarray:
        """(N, 3) scene directions -> (N, 3) float64 source directions (lengths kept)."""
        return np.asarray(d, np.float64) @ np.asarray(self.rotation)

    def c2w_to_scene(self, c2w: np.ndarray) -> np.ndarray:
        """(..., 4, 4) source camera-to-world -> scene camera-to-world (rotation kept orthonormal)."""
        c = np.array(c2w, np.float64)
        c[..., :3, :3] = np.asarray(self.rotation) @ c[..., :3, :3]
        c[..., :3, 3] = self.points_to_scene(c[..., :3, 3].reshape(-1, 3)).reshape(c[..., :3, 3].shape)
        return c

    def c2w_to_source(self, c2w: np.ndarray) -> np.ndarray:
        """(..., 4, 4) scene camera-to-world -> source camera-to-world."""
        c = np.array(c2w, np.float64)
        c[..., :3, :3] = np.asarray(self.rotation).T @ c[..., :3, :3]
        c[..., :3, 3] = self.points_to_source(c[..., :3, 3].reshape(-1, 3)).reshape(c[..., :3, 3].shape)
        return c

    def to_dict(self) -> dict:
        """What the manifest records: the transform and how each part was obtained."""
        up = np.asarray(self.up_source, np.float64)
        return {
            "scene_from_source": self.matrix.tolist(),
            "source_from_scene": self.inverse_matrix.tolist(),
            "up": {"source_frame": up.tolist(), "angle_to_file_axes_deg": angles_to_axes(up),
                   "method": self.up.method, "confidence": round(float(self.up.confidence), 4), "note": self.up.note},
            "ground": {"source_normal": self.ground_source.normal.tolist(), "source_offset": self.ground_source.offset,
                       "scene_z_m": 0.0, "method": self.ground.method, "confidence": round(float(self.ground.confidence), 4),
                       "note": self.ground.note, **({} if self.seen_support is None else {"seen_support": self.seen_support})},
            "scale": {"metres_per_unit": float(self.scale), "method": self.scale_est.method,
                      "confidence": round(float(self.scale_est.confidence), 4), "note": self.scale_est.note},
        }

    def summary(self) -> list[str]:
        """One line per part, for the command line."""
        a = angles_to_axes(self.up_source)
        nearest = min(a, key=a.get)
        lines = [f"scene frame: up = {np.round(self.up_source, 4).tolist()} in the file ({a[nearest]:.1f} deg from its "
                 f"{nearest}), by {self.up.method} (confidence {self.up.confidence:.2f})" + (f": {self.up.note}" if self.up.note else ""),
                 f"scene frame: ground (z = 0) by {self.ground.method} (confidence {self.ground.confidence:.2f})"
                 + (f": {self.ground.note}" if self.ground.note else ""),
                 f"scene frame: 1 unit = {self.scale:.4g} m by {self.scale_est.method} (confidence "
                 f"{self.scale_est.confidence:.2f})" + (f": {self.scale_est.note}" if self.scale_est.note else "")]
        return lines


def angles_to_axes(up) -> dict[str, float]:
    """Angle in degrees from up (3,) to each of the file's signed axes."""
    u = np.asarray(up, np.float64)
    u = u / np.linalg.norm(u)
    return {k: round(float(np.degrees(np.arccos(np.clip(u @ np.asarray(v, float), -1, 1)))), 4) for k, v in AXES.items()}


def parse_up(up) -> np.ndarray | None:
    """"auto" -> None; "+z", "-y", ... or (x, y, z) or "x,y,z" -> (3,) float64 unit. ConfigError otherwise."""
    if up is None or (isinstance(up, str) and up.strip().lower() == "auto"):
        return None
    if isinstance(up, str):
        s = up.strip().lower()
        if s in AXES:
            return np.asarray(AXES[s], np.float64)
        if s in ("x", "y", "z"):
            return np.asarray(AXES["+" + s], np.float64)
        try:
            up = [float(x) for x in s.split(",")]
        except ValueError:
            raise ConfigError(f"up: expected auto, +x/-x/+y/-y/+z/-z or x,y,z, got {up!r}") from None
    try:
        v = np.asarray(up, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"up: expected auto, an axis such as +z, or (x, y, z), got {up!r}") from None
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise ConfigError(f"up: expected a finite non-zero (x, y, z), got {up!r}")
    return v / np.linalg.norm(v)


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit up (3,) to +Z (Rodrigues; a half turn about x for -Z)."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c < -1 + 1e-12:  # antiparallel: any half turn about an axis perpendicular to z
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(u, z)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def snap_to_axis(up: np.ndarray, *, max_deg: float = SNAP_DEG) -> tuple[np.ndarray, str | None]:
    """The file axis within max_deg of up, if any -> (up, axis name or None)."""
    a = angles_to_axes(up)
    k = min(a, key=a.get)
    if a[k] <= max_deg:
        return np.asarray(AXES[k], np.float64), k
    return np.asarray(up, np.float64) / np.linalg.norm(up), None


# --- up from cameras ---------------------------------------------------------------------------
def camera_ups(c2w: np.ndarray) -> np.ndarray:
    """(M, 4, 4) camera-to-world, OpenCV axes (y down) -> (M, 3) unit up vectors."""
    return -np.asarray(c2w, np.float64)[:, :3, 1]


def check_cameras_fix_up(c2w: np.ndarray, *, where: str) -> None:
    """ConfigError when the poses cannot tell which way is up: none, all identical, or moving
    along a line with one orientation (the up of that one orientation is only the camera's roll)."""
    c2w = np.asarray(c2w, np.float64)
    hint = "give the up direction (up= in Python, --up on the command line, e.g. +z)"
    if len(c2w) == 0:
        raise ConfigError(f"{where}: no camera poses to estimate up from; {hint}")
    rot = c2w[:, :3, :3]
    # Angle of each orientation to the first: trace(R0^T Ri) = 1 + 2 cos(theta).
    tr = np.einsum("ij,nij->n", rot[0], rot)
    ang = np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))
    one_orientation = bool(ang.max() <= SAME_ROTATION_DEG)
    c = c2w[:, :3, 3]
    spread = np.linalg.svd(c - c.mean(0), compute_uv=False) if len(c) > 1 else np.zeros(3)
    scale = max(float(np.abs(c).max()), 1e-12)
    if one_orientation and spread[0] <= SAME_POSITION_REL * scale:
        raise ConfigError(f"{where}: all {len(c2w)} camera poses are identical, so they do not tell which way is up; {hint}")
    if one_orientation and spread[1] <= COLLINEAR_REL * spread[0]:
        raise ConfigError(f"{where}: the {len(c2w)} cameras lie on a line with one orientation, so they do not tell "
                          f"which way is up; {hint}")


def rms_roll_deg(c2w: np.ndarray, up: np.ndarray) -> float:
    """RMS angle of the cameras' horizontal axes (image x) out of the plane perpendicular to `up`."""
    x = np.asarray(c2w, np.float64)[:, :3, 0]
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    return float(np.degrees(np.sqrt(np.mean(np.arcsin(np.clip(x @ up, -1, 1)) ** 2))))


class LevelUp(NamedTuple):
    """The level-camera up (`up_from_level_cameras`): the unit direction and the cameras' RMS roll
    about it in degrees."""

    up: np.ndarray
    roll_deg: float


def up_from_level_cameras(c2w: np.ndarray) -> LevelUp | None:
    """Up as the direction perpendicular to every camera's horizontal axis (its image x): cameras
    held or gimballed without roll have x level whatever their pitch, so up is the least-squares
    normal of their x axes. Its sign is that of the cameras' mean image up, which lies in the upper
    hemisphere for any pitch short of straight up or down (a camera is rarely upside down) although
    its direction leans with the pitch; where that mean is level within LEVEL_SIGN_MIN (cameras
    looking straight down: horizontal image ups), the sign that has them look down.
    -> LevelUp, or None where it is undetermined: x axes nearly parallel (headings within
    LEVEL_MIN_HEADING_DEG, rms) or not near one plane (rolled cameras)."""
    c2w = np.asarray(c2w, np.float64)
    x = c2w[:, :3, 0] / np.linalg.norm(c2w[:, :3, 0], axis=1, keepdims=True)
    w, v = np.linalg.eigh(x.T @ x / len(x))
    if w[1] < np.sin(np.radians(LEVEL_MIN_HEADING_DEG)) ** 2 or w[0] > LEVEL_MAX_RESIDUAL * w[1]:
        return None
    up = v[:, 0]
    s = float(camera_ups(c2w).mean(0) @ up)
    if abs(s) > LEVEL_SIGN_MIN:
        up = up if s > 0 else -up
    elif float(c2w[:, :3, 2].mean(0) @ up) > 0:  # looking straight down: forward is against up
        up = -up
    return LevelUp(up, rms_roll_deg(c2w, up))


def up_from_cameras(c2w: np.ndarray, *, where: str = "cameras") -> tuple[np.ndarray, Estimate]:
    """nerfstudio's orientation_method=up: the mean of the cameras' up vectors -> (up (3,), how).
    Confidence: the mean resultant length of the unit ups (1 when they all agree).

    Where the cameras look steeply down (an aerial or drone capture), their image ups are
    horizontal and their mean is no up at all: when the level-camera rule (`up_from_level_cameras`)
    is determined and the mean would roll the cameras more than LEVEL_ROLL_MARGIN_DEG (rms) beyond
    it, it is used instead; where it is undetermined (parallel x axes) and the cameras look one way
    from a grid across it with image ups split two ways (a survey flying alternate lines),
    `up_from_survey_grid`; with one heading that grid is kept on the mean up, the note saying so."""
    check_cameras_fix_up(c2w, where=where)
    m = camera_ups(c2w).mean(0)
    r = float(np.linalg.norm(m))
    level = up_from_level_cameras(c2w)
    if level is not None:
        mean_roll = 90.0 if r < 1e-3 else rms_roll_deg(c2w, m / r)
        if mean_roll > level.roll_deg + LEVEL_ROLL_MARGIN_DEG:
            off = 90.0 if r < 1e-3 else float(np.degrees(np.arccos(np.clip(m @ level.up / r, -1, 1))))
            return level.up, Estimate("camera_level", float(max(0.0, 1.0 - level.roll_deg / 10.0)),
                                      f"perpendicular to every camera's horizontal axis ({level.roll_deg:.1f} deg rms roll); "
                                      f"the mean of their image ups is {off:.0f} deg off it and would roll them "
                                      f"{mean_roll:.0f} deg rms (cameras pitched up or down from one side, or looking down)")
        grid = None
    else:
        grid = up_from_survey_grid(c2w)
        if grid is not None and r < SURVEY_MAX_UP_AGREEMENT:
            return grid  # image ups split two ways: no facade is shot so, a survey flying alternate lines is
    if r < 1e-3:
        raise ConfigError(f"{where}: the cameras' up vectors cancel out; give the up direction (--up)")
    if grid is not None:  # one heading: a facade scanned on a grid, or a survey looking down; the poses cannot tell
        up_txt = ",".join(f"{x:.3f}" for x in grid[0])
        return m / r, Estimate("camera_up_mean", 0.5 * r,
                               "the cameras all look one way from a grid across it: taken as a facade scanned on a grid "
                               f"(their image ups); if it is a survey looking down, give --up {up_txt}")
    return m / r, Estimate("camera_up_mean", r)


def up_from_survey_grid(c2w: np.ndarray) -> tuple[np.ndarray, Estimate] | None:
    """Up as the normal of the plane of the camera centres, against their forward, where they all
    look one way from a grid across it (see NADIR_MAX_SPREAD_DEG), or None where they do not. Confidence: the mean resultant length of
    their forwards, halved (the same poses could be a facade scanned on a grid)."""
    c2w = np.asarray(c2w, np.float64)
    if len(c2w) < 3:
        return None
    fwd = c2w[:, :3, 2] / np.linalg.norm(c2w[:, :3, 2], axis=1, keepdims=True)
    f = fwd.mean(0)
    r = float(np.linalg.norm(f))
    cos_max = float(np.cos(np.radians(NADIR_MAX_SPREAD_DEG)))
    if r < cos_max:
        return None
    c = c2w[:, :3, 3]
    _, sv, vt = np.linalg.svd(c - c.mean(0), full_matrices=False)
    if not sv[0] > 0 or sv[1] < NADIR_MIN_ASPECT * sv[0] or abs(float(vt[2] @ f)) / r < cos_max:
        return None
    n = vt[2] if float(vt[2] @ f) < 0 else -vt[2]
    tilt = float(np.degrees(np.arccos(min(1.0, -float(n @ f) / r))))
    return n, Estimate("camera_survey_grid", 0.5 * r,
                       f"the normal of the plane of the camera centres, which all look down it ({tilt:.0f} deg "
                       f"from their mean forward) with image ups split two ways: a survey flying alternate lines, flown level")


# What each camera rule's up is called in the refined estimate's note.
CAMERA_UP_NAMES = {"camera_up_mean": "mean up", "camera_level": "level-camera up (perpendicular to their horizontal axes)",
                   "camera_survey_grid": "survey-grid up (the normal of the plane of their centres)"}


# --- planes ------------------------------------------------------------------------------------
def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform by area on a mesh -> (points (n, 3) float64, their face ids (n,) int64).
    A mesh of zero area gives none."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if len(tri) == 0 or not total > 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    f = rng.choice(len(tri), size=int(n), p=area / total)
    u, v = rng.random((2, int(n)))
    flip = u + v > 1  # fold the unit square onto the triangle: uniform barycentrics
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0]), f.astype(np.int64)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """`sample_surface` with the unit normals of the faces sampled -> points (n, 3) float64,
    normals (n, 3) float64 (None when there are no points), face ids (n,) int64."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    pts, fid = sample_surface(v, f, n, rng) if len(f) else (np.zeros((0, 3)), np.zeros(0, np.int64))
    if not len(pts):
        return pts, None, fid
    tri = v[f[fid]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return pts, nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300), fid


def extent(points: np.ndarray) -> float:
    """Diagonal of the 1st-99th percentile box of (N, 3) points (floaters aside)."""
    lo, hi = np.percentile(points, [1, 99], axis=0)
    return float(np.linalg.norm(hi - lo)) or 1.0


def ransac_plane(points: np.ndarray, distance: float, *, seed: int = 0) -> tuple[Plane, np.ndarray]:
    """Dominant plane of (N >= 3, 3) points -> (plane, inlier mask): RANSAC on batches of
    RANSAC_ITERATIONS triples drawn from a generator seeded `seed`, each triple's plane scored by
    the points within `distance` (`_plane_kernels.count_within`) of a seeded sample of at most
    RANSAC_SCORE_POINTS of them, until RANSAC_CONFIDENCE or RANSAC_MAX_TRIPLES; the
    RANSAC_FINALISTS best are scored on all the points, the most taken (the first drawn of equals;
    a collinear or repeated triple scores nothing), then total least squares on its inliers (the
    last step of Open3D's `segment_plane`, which this replaced). A function of (points, distance,
    seed): the same plane at every call and in every process on one machine (another CPU's numpy
    float paths may differ by ulps, tests/pins.py, and flip a count at the threshold). Open3D's was not: its threads share
    one sampler and stop early by its probability, so with two threads one 25 k-point cloud with a
    76 % plane gave 2-7 planes over 20 calls (1 with one thread), and a run's frame moved ~1e-4
    between loads (final read A3 of session 17)."""
    from ._plane_kernels import count_within
    from .planes import triple_planes

    p = np.ascontiguousarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"ransac_plane: need (N >= 3, 3) points, got shape {p.shape}")
    rng = np.random.default_rng(int(seed))
    sub = p if len(p) <= RANSAC_SCORE_POINTS else np.ascontiguousarray(
        p[np.sort(np.random.default_rng([int(seed), 1]).choice(len(p), RANSAC_SCORE_POINTS, replace=False))])
    keep_n = np.zeros(0, np.int64)  # the finalists: their sample scores, draw order, planes
    keep_i, keep_nrm, keep_off = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    score = np.zeros(RANSAC_ITERATIONS, np.int64)
    drawn = 0
    while True:
        nrm, off, ok = triple_planes(p, rng, RANSAC_ITERATIONS)
        count_within(sub, nrm, off, float(distance), score)
        score[~ok] = -1
        keep_n, keep_i = np.r_[keep_n, score], np.r_[keep_i, drawn + np.arange(RANSAC_ITERATIONS)]
        keep_nrm, keep_off = np.r_[keep_nrm, nrm], np.r_[keep_off, off]
        top = np.lexsort((keep_i, -keep_n))[:RANSAC_FINALISTS]  # most first, then first drawn
        keep_n, keep_i, keep_nrm, keep_off = keep_n[top], keep_i[top], keep_nrm[top], keep_off[top]
        drawn += RANSAC_ITERATIONS
        w3 = (max(int(keep_n[0]), 0) / len(sub)) ** 3
        if drawn >= RANSAC_MAX_TRIPLES or w3 >= 1.0 or drawn * -np.log1p(-w3) >= -np.log1p(-RANSAC_CONFIDENCE):
            break
    live = keep_n >= 0
    if not live.any():
        raise ValueError(f"ransac_plane: the {len(p)} points span no plane (all collinear or repeated)")
    keep_i, keep_nrm, keep_off = keep_i[live], keep_nrm[live], keep_off[live]
    full = np.zeros(len(keep_i), np.int64)
    count_within(p, keep_nrm, keep_off, float(distance), full)
    k = int(np.lexsort((keep_i, -full))[0])
    best = Plane(keep_nrm[k], float(keep_off[k]))
    inl = np.abs(best.signed_distance(p)) <= distance
    plane = fit_plane_lstsq(p[inl], up=best.normal) if inl.sum() >= 3 else best
    return plane, np.abs(plane.signed_distance(p)) <= distance


def refine_plane(points: np.ndarray, normals: np.ndarray | None, plane: Plane, distance: float,
                 orient: np.ndarray) -> tuple[Plane, np.ndarray]:
    """Least squares on the inliers with a shrinking distance (two levels such as a road and its
    sidewalk, merged by the first RANSAC pass, come apart), the normal then the mean of the
    inliers' own normals near it where they are known. -> (plane oriented to `orient`, inliers)."""
    p = np.asarray(points, np.float64)
    inl = np.abs(plane.signed_distance(p)) <= distance
    for d in (distance, distance / 2, distance / 4):
        cur = np.abs(plane.signed_distance(p)) <= d
        if cur.sum() < 10:
            break
        inl = cur
        plane = fit_plane_lstsq(p[inl], up=orient)
    n = plane.normal
    if normals is not None:
        nn = np.asarray(normals, np.float64)[inl]
        nn = nn * np.sign(nn @ n)[:, None]  # two-sided normals
        near = nn @ n >= np.cos(np.radians(REFINE_NORMAL_DEG))
        if near.sum() >= 10:
            n = nn[near].mean(0)
            n /= np.linalg.norm(n)
    if n @ orient < 0:
        n = -n
    return Plane.from_point_normal(p[inl].mean(0), n), inl


def support_plane(points: np.ndarray, normals: np.ndarray | None, up0: np.ndarray, *,
                  cameras: np.ndarray | None = None, ground_mask: np.ndarray | None = None,
                  seed: int = 0) -> tuple[Plane, float] | None:
    """The dominant floor below the cameras, near up0 (3,) -> (plane toward up0, share of all
    points on it), or None where there is none (a wall is not a floor).

    Candidates: ground-labelled points where there are enough, else points whose normal is
    within FLOOR_NORMAL_DEG of up0 and, with cameras (M, 3), below their median height."""
    p = np.asarray(points, np.float64)
    up0 = np.asarray(up0, np.float64)
    if len(p) < 30:
        return None
    cand = np.zeros(len(p), bool)
    if ground_mask is not None and np.count_nonzero(ground_mask) >= 30:
        cand = np.asarray(ground_mask, bool)
    else:
        cand[:] = True
        if normals is not None:
            cand &= np.abs(np.asarray(normals, np.float64) @ up0) >= np.cos(np.radians(FLOOR_NORMAL_DEG))
        if cameras is not None and len(cameras):
            cand &= p @ up0 < float(np.median(np.asarray(cameras) @ up0))
    if cand.sum() < 30:
        return None
    dist = RANSAC_REL_DISTANCE * extent(p)
    try:
        plane, _ = ransac_plane(p[cand], dist, seed=seed)
    except ValueError:
        return None  # the candidates span no plane (all on one line or point): no floor
    if plane.normal @ up0 < 0:
        plane = Plane(-plane.normal, -plane.offset)
    if plane.angle_to(up0) > SUPPORT_MAX_TILT_DEG:
        return None  # the dominant candidate plane is a wall
    plane, _ = refine_plane(p[cand], None if normals is None else np.asarray(normals)[cand], plane, dist, up0)
    share = float(np.mean(np.abs(plane.signed_distance(p)) <= dist))
    if share < SUPPORT_MIN_SHARE or plane.angle_to(up0) > SUPPORT_MAX_TILT_DEG:
        return None
    if cameras is not None and len(cameras) and np.mean(plane.signed_distance(cameras) > 0) < SUPPORT_BELOW_CAMERAS:
        return None  # not below the cameras: a table top seen from below, a ledge
    return plane, share


def wall_normals(points: np.ndarray, up0: np.ndarray, *, seed: int = 0) -> list[np.ndarray]:
    """Unit normals of the large planes of (N, 3) surface points within WALL_MAX_TILT_DEG of
    vertical (up0 (3,) within that angle of lying in them), each holding >= WALL_MIN_SHARE of the
    points: at most WALL_PLANES, by sequential RANSAC, largest first. Planes that are not walls
    (the floor of a table, a slope) are skipped, and the search stops at the first small plane."""
    p = np.asarray(points, np.float64)
    up0 = np.asarray(up0, np.float64)
    if len(p) < 30:
        return []
    dist = RANSAC_REL_DISTANCE * extent(p)
    walls: list[np.ndarray] = []
    for pl, idx, _ in sequential_planes(p, dist, max(30, WALL_MIN_SHARE * len(p)), seed=seed):
        if abs(float(pl.normal @ up0)) <= np.sin(np.radians(WALL_MAX_TILT_DEG)):
            pl, _ = refine_plane(p[idx], None, pl, dist, pl.normal)  # RANSAC's 3 points tilt it by degrees
            walls.append(pl.normal / np.linalg.norm(pl.normal))
            if len(walls) == WALL_PLANES:
                break
    return walls


def sequential_planes(p: np.ndarray, dist: float, min_points: float, *, seed: int = 0):
    """The largest planes of (N, 3) points first (sequential RANSAC, at most MESH_PLANES), each
    taken out of the points before the next is looked for: yields (plane, the indices of the
    points left before it, its inlier mask among them) while a plane holds >= min_points."""
    left = np.ones(len(p), bool)
    for k in range(MESH_PLANES):
        idx = np.flatnonzero(left)
        if len(idx) < min_points:
            return
        try:
            pl, inl = ransac_plane(p[idx], dist, seed=seed + k)
        except ValueError:
            return  # what is left spans no plane (on one line or point): no more planes
        if inl.sum() < min_points:
            return
        left[idx[inl]] = False
        yield pl, idx, inl


def up_in_walls(up0: np.ndarray, walls: list[np.ndarray]) -> np.ndarray:
    """The unit direction nearest up0 (3,) perpendicular to every wall normal (3,): up0 projected
    out of their span (two walls at an angle fix it as their common line, signed toward up0).
    Walls nearly parallel to each other constrain one direction; a degenerate span keeps up0."""
    n = np.asarray(walls, np.float64).reshape(-1, 3)
    if not len(n):
        return np.asarray(up0, np.float64)
    _, sv, vt = np.linalg.svd(n, full_matrices=True)
    rank = int(np.sum(sv > np.sin(np.radians(AXIS_TOL_DEG)) * sv[0]))
    basis = vt[:rank]
    up = np.asarray(up0, np.float64) - basis.T @ (basis @ up0)
    r = float(np.linalg.norm(up))
    return np.asarray(up0, np.float64) if rank >= 3 or r < 1e-6 else up / r


def up_from_planes(points: np.ndarray, normals: np.ndarray | None, *, seed: int = 0) -> tuple[np.ndarray, Estimate]:
    """Up from a mesh alone: of its largest planes (sequential RANSAC), the largest that supports
    the rest of the scene (almost nothing lies below it) and whose normal is parallel or
    perpendicular to every other large plane (they are walls, or floors at other heights).
    Its sign puts the scene above it. Confidence: its share of the valid planes' points, scaled
    down when no plane passes both tests (`planes_up`, which also says whether one did)."""
    found = planes_up(points, normals, seed=seed)
    return found.up, found.estimate


class PlanesUp(NamedTuple):
    """`planes_up`: the up, its Estimate, and whether a plane passed both tests (supports the
    scene, squares with the other large planes)."""

    up: np.ndarray
    estimate: Estimate
    passed: bool


def planes_up(points: np.ndarray, normals: np.ndarray | None, *, seed: int = 0) -> PlanesUp:
    """`up_from_planes`, with whether its plane passed its own tests."""
    p = np.asarray(points, np.float64)
    dist = RANSAC_REL_DISTANCE * extent(p)
    planes = [(pl, int(inl.sum())) for pl, _, inl in sequential_planes(p, dist, max(30, 0.02 * len(p)), seed=seed)]
    if not planes:
        raise ConfigError("scene: no planes found to estimate up from; give the up direction (--up)")
    cos_tol, sin_tol = np.cos(np.radians(AXIS_TOL_DEG)), np.sin(np.radians(AXIS_TOL_DEG))
    valid = []
    for i, (pl, n_in) in enumerate(planes):
        h = pl.signed_distance(p)
        below_pos, below_neg = np.mean(h < -dist), np.mean(h > dist)
        n = pl.normal if below_pos <= below_neg else -pl.normal
        if abs(below_pos - below_neg) <= 0.01 and normals is not None:
            # Nothing to either side (a lone plane): its faces' winding says which side is up.
            on = np.abs(h) <= dist
            n = pl.normal if float(np.sum(np.asarray(normals)[on] @ pl.normal)) >= 0 else -pl.normal
        below = min(below_pos, below_neg)
        consistent = all(abs(pl.normal @ q.normal) >= cos_tol or abs(pl.normal @ q.normal) <= sin_tol
                         for j, (q, m) in enumerate(planes) if j != i and m >= 0.25 * n_in)
        valid.append((below <= 0.05 and consistent, n_in, n))
    ok = [v for v in valid if v[0]]
    pool = ok or valid
    best = max(pool, key=lambda v: v[1])
    conf = best[1] / sum(v[1] for v in pool)
    note = "" if ok else "no plane both supports the scene and squares with its walls"
    return PlanesUp(best[2], Estimate("mesh_planes", conf * (1.0 if ok else PLANES_FAILED_FACTOR), note), bool(ok))


# --- scale -------------------------------------------------------------------------------------
def scale_from_depth(metric: np.ndarray, units: np.ndarray) -> tuple[float, Estimate] | None:
    """metres per unit from matching depths (N,): metric (the dataset's, metres) and units (the
    same pixels' depth in the source's units). Median ratio; confidence 1 - its relative MAD."""
    m, u = np.asarray(metric, np.float64), np.asarray(units, np.float64)
    ok = np.isfinite(m) & np.isfinite(u) & (m > 0) & (u > 0)
    if ok.sum() < 20:
        return None
    r = m[ok] / u[ok]
    med = float(np.median(r))
    mad = float(np.median(np.abs(r - med))) / med
    return med, Estimate("metric_depth", max(0.0, 1.0 - mad), f"median of {int(ok.sum())} depth ratios")


def heights_below(cameras: np.ndarray, up: np.ndarray, caster) -> np.ndarray:
    """Distance from each camera centre (M, 3) straight down (along -up) to the first surface
    that faces up (a floor) -> (M,) float64, NaN where there is none."""
    up = np.asarray(up, np.float64)
    d = np.broadcast_to(-up, (len(cameras), 3)).astype(np.float32)
    hits = caster.intersect(np.asarray(cameras, np.float32), d)
    t = np.asarray(hits.t, np.float64)
    floor = np.abs(np.asarray(hits.normal, np.float64) @ up) >= np.cos(np.radians(FLOOR_NORMAL_DEG))
    return np.where(hits.hit & floor, t, np.nan)


def object_distance(c2w: np.ndarray, caster=None) -> float:
    """Median distance from the cameras to what they look at: along each optical axis to the
    surface (with a caster), else to the point nearest all optical axes (least squares)."""
    c2w = np.asarray(c2w, np.float64)
    o, f = c2w[:, :3, 3], c2w[:, :3, 2]
    if caster is not None:
        t = np.asarray(caster.intersect(o.astype(np.float32), f.astype(np.float32)).t, np.float64)
        t = t[np.isfinite(t)]
        if len(t) >= max(1, len(o) // 4):
            return float(np.median(t))
    a = np.eye(3)[None] - f[:, :, None] * f[:, None, :]  # projectors orthogonal to each axis
    x = np.linalg.lstsq(a.sum(0), np.einsum("nij,nj->i", a, o), rcond=None)[0]
    return float(np.median(np.linalg.norm(o - x, axis=1)))


# Typical sizes (m) of what a unitless mesh may be, for the --metres-per-unit hint.
SCENE_KIND_SIZES_M = (("an object", 1.0), ("a room", 5.0), ("a street", 30.0))


def unit_assumed_note(size: float | None) -> str:
    """The note of a scale taken as 1 unit = 1 m with nothing to say so: the weathers' metric
    defaults then hold only if the file is in metres, and what to pass for the usual kinds of scene
    given its extent (`size`, in units)."""
    note = ("no cameras and no metric depth: the file's unit is taken as a metre, so the weathers' metric defaults "
            "(flood depth, snow depth, fog visibility, rain drop sizes) hold only if it is one; "
            "give --metres-per-unit (metres_per_unit=) if it is not")
    if size is not None and size > 0:
        kinds = ", ".join(f"{kind} of ~{m:g} m: {m / size:.3g}" for kind, m in SCENE_KIND_SIZES_M)
        note += f" (it is {size:.4g} units across; if it is {kinds})"
    return note


class HeightsTo(Enum):
    """What the cameras' heights (the eye-height scale's) are measured to; the value is the note's words."""

    FLOOR_BELOW = "the floor straight below them"
    """The first up-facing surface straight below each camera (`heights_below`)."""
    SUPPORT_PLANE = "the support plane (no surface straight below them)"
    """The support plane, where nothing lies straight below most cameras."""
    TABLE_BELOW = "the table top straight below them"
    """A raised table top straight below them (`raised_support`)."""
    SEEN_PLANE = "the support plane of the capture's own triangulated points"
    """The SfM support plane (`SeenPlane`), which lies below them by the frame's test."""


def raised_support(cams: np.ndarray, ground: Plane, kind, floor_h: np.ndarray, pts: np.ndarray,
                   normals: np.ndarray | None, up_vec: np.ndarray, caster) -> tuple[Plane, object, np.ndarray, HeightsTo]:
    """The support plane `ground` is a floor (`kind`), the heights floor_h (M,) to the first
    up-facing surface straight below each camera: where that surface stands well above the floor
    (RAISED_SUPPORT_SHARE of the cameras' height over it, median), the cameras stand over a raised
    support, and the kind and the heights must be of one plane. -> (ground, kind, heights, what they
    are to, `HeightsTo`): the raised plane and its kind where it is a table top (`support_kind`); else unchanged
    (a raised surface that is no table top may be what they stand on, a stage or a terrace, where
    their eye height is above it, or a desk they lean over, where it is above the floor: the
    geometry does not tell, and the heights stay those straight below, as where nothing is raised).
    Cameras ringed outside a small table's footprint see the floor straight below: their support
    stays the floor (the table they look at is then not what water levels are relative to)."""
    centres = cams[:, :3, 3]
    over = ground.signed_distance(centres)
    fin = np.isfinite(floor_h) & (over > 0)
    if not fin.any():
        return ground, kind, floor_h, HeightsTo.FLOOR_BELOW
    raised = over[fin] - floor_h[fin]
    if float(np.median(raised)) <= RAISED_SUPPORT_SHARE * float(np.median(over[fin])):
        return ground, kind, floor_h, HeightsTo.FLOOR_BELOW
    dist = RANSAC_REL_DISTANCE * extent(pts)
    level = float(np.median(centres[fin] @ up_vec - floor_h[fin]))
    on = np.abs(pts @ up_vec - level) <= dist
    table = Plane(up_vec, float(np.median(pts[on] @ up_vec)) if on.sum() >= 30 else level)
    table_kind = support_kind(cams, table, pts, inlier_distance=dist, caster=caster, normals=normals)
    if table_kind.kind == "tabletop":
        return table, table_kind, np.where(fin, table.signed_distance(centres), np.nan), HeightsTo.TABLE_BELOW
    return ground, kind, floor_h, HeightsTo.FLOOR_BELOW


def object_top_doubt(cams: np.ndarray, table: Plane, kind, caster) -> str:
    """A table top (`kind`) narrower than the cameras' distance to what they look at
    (OBJECT_TOP_MAX_WIDTH_DISTANCES) fits inside each of their views around the subject: a table
    under an object framed from close by reaches past the frame, the object's own flat top (a
    book's cover, a box's lid, in a reconstruction cropped to the object) does not. -> the
    doubt's note, or "" where the table is wider."""
    h = table.signed_distance(cams[:, :3, 3])
    if not (h > 0).any() or not np.isfinite(kind.width_heights):
        return ""
    width = kind.width_heights * float(np.median(h[h > 0]))
    dist = object_distance(cams, caster)
    if width >= OBJECT_TOP_MAX_WIDTH_DISTANCES * dist:
        return ""
    return (f"; but it is narrower ({width:.4g} units) than they are from what they look at ({dist:.4g}): it may be "
            "the flat top of the object itself (the reconstruction cropped to it), and then the flood's water "
            "stands on the object, not on the table; give the flood's ground_plane (the table's plane) if so")


# --- the whole frame ---------------------------------------------------------------------------
def estimate_scene_frame(points: np.ndarray | None, normals: np.ndarray | None = None, *,
                         cameras_c2w: np.ndarray | None = None, ground_mask: np.ndarray | None = None,
                         caster=None, up="auto", metres_per_unit: float | None = None,
                         depth_scale: tuple[float, Estimate] | None = None, where: str = "scene",
                         unitless: bool = False, up_convention=None, seen_support: SeenPlane | None = None,
                         seed: int = 0) -> SceneFrame:
    """The SceneFrame of a source (see the module docstring).

    points: (N, 3) surface samples in the source's frame (uniform by area), normals: (N, 3) their
    unit normals, or None; cameras_c2w: (M, 4, 4) OpenCV camera-to-world, or None; ground_mask:
    (N,) bool, the samples on ground-labelled faces; caster: ray queries over the source's mesh
    (for the camera heights); up: "auto" or a direction (`parse_up`); metres_per_unit: given, or
    None to estimate; depth_scale: the metric-depth estimate where the dataset has one;
    unitless: the source's unit means nothing (a 3DGS .ply: its SfM run's), so with no cameras
    and no metric depth its extent is taken as ASSUMED_SCENE_EXTENT_M instead of its unit as a metre;
    up_convention: (direction (3,), confidence, why) the source's format conventionally has for up
    (a 3DGS file: `SFM_UP`), taken without cameras where no plane passes the mesh-plane rule's own
    tests (`planes_up`; still refined by a floor near it), or None;
    seen_support: the support plane of the capture's own triangulated points (`SeenPlane`), or None.
    With cameras and up "auto" it is the frame's up, z = 0 and table (its extent and kind from its
    points, `support_kind`) unless `seen_plane_refusal` refuses it (said in the notes; the mesh's
    fit is then used as without it); the manifest says how the mesh lies on it (`mesh_on_plane`).
    """
    given_up = parse_up(up)
    pts = None if points is None or len(points) == 0 else np.asarray(points, np.float64)
    cams = None if cameras_c2w is None or len(cameras_c2w) == 0 else np.asarray(cameras_c2w, np.float64)
    centres = None if cams is None else cams[:, :3, 3]
    if metres_per_unit is not None and not (np.isfinite(metres_per_unit) and metres_per_unit > 0):
        raise ConfigError(f"metres_per_unit: must be a finite number > 0, got {metres_per_unit!r}")

    # up
    support = seen = None
    seen_record = None
    if given_up is not None:
        up_vec, up_est = given_up, Estimate("given", 1.0)
        if seen_support is not None:  # review table-6: said, not silent
            seen_record = {"used": False, "source": seen_support.source, "why_not": "the up direction is given"}
        if pts is not None:
            support = support_plane(pts, normals, up_vec, cameras=centres, ground_mask=ground_mask, seed=seed)
    elif cams is not None:
        up0, up_est = up_from_cameras(cams, where=where)
        up_vec = up0
        refused = None if seen_support is None else seen_plane_refusal(seen_support, up0, centres)
        if seen_support is not None:
            seen_record = {"used": not refused, "source": seen_support.source, "points_on_it": int(seen_support.inliers),
                           "points": int(seen_support.total), "normal_source": np.round(seen_support.plane.normal, 6).tolist(),
                           "offset_source": float(seen_support.plane.offset), "inlier_distance": float(seen_support.distance),
                           "tilt_to_cameras_up_deg": round(float(seen_support.plane.angle_to(up0)), 3)}
            if refused:
                seen_record["why_not"] = refused
        if refused == "":
            seen = seen_support
        elif pts is not None:
            support = support_plane(pts, normals, up0, cameras=centres, ground_mask=ground_mask, seed=seed)
        note_tail = f"; {up_est.note}" if up_est.note else ""
        if refused:
            note_tail += f"; the support plane of the capture's own points is not used: {refused}"
        if seen is not None:
            up_vec = seen.plane.normal
            up_est = Estimate(f"{up_est.method}+sfm_support", float(min(1.0, seen.inliers / seen.total / 0.2)) * up_est.confidence ** 0.25,
                              f"the support plane of the capture's own triangulated points ({seen.inliers} of {seen.total}), "
                              f"{seen.plane.angle_to(up0):.1f} deg from their {CAMERA_UP_NAMES[up_est.method]}" + note_tail)
        elif support is not None:
            up_vec = support[0].normal
            tilt = support[0].angle_to(up0)
            up_est = Estimate(f"{up_est.method}+support_plane", float(min(1.0, support[1] / 0.2)) * up_est.confidence ** 0.25,
                              f"the floor below the cameras, {tilt:.1f} deg from their {CAMERA_UP_NAMES[up_est.method]}" + note_tail)
        elif pts is not None:
            walls = wall_normals(pts, up0, seed=seed)
            if walls:
                up_vec = up_in_walls(up0, walls)
                up_est = Estimate(f"{up_est.method}+walls", up_est.confidence,
                                  f"no floor below the cameras; made vertical in {len(walls)} wall(s) "
                                  f"({Plane(up_vec, 0.0).angle_to(up0):.1f} deg from their {CAMERA_UP_NAMES[up_est.method]})" + note_tail)
            else:
                up_est = Estimate(up_est.method, up_est.confidence,
                                  "no floor below the cameras (the dominant plane is a wall or there is none)" + note_tail)
    elif pts is not None:
        try:
            found = planes_up(pts, normals, seed=seed)
        except ConfigError:  # no plane at all (a few scattered points)
            if up_convention is None:
                raise
            found = None
        if up_convention is not None and (found is None or not found.passed):
            conv = np.asarray(up_convention[0], np.float64) / np.linalg.norm(up_convention[0])
            if found is None:
                measured = "the mesh has no plane to measure up from"
            else:
                planes = float(np.degrees(np.arccos(np.clip(found.up @ conv, -1.0, 1.0))))
                measured = f"the mesh's planes gave an up {planes:.0f} deg from it at confidence {found.estimate.confidence:.2f}"
            up_vec = conv
            up_est = Estimate("convention", float(up_convention[1]),
                              f"{up_convention[2]}, not measured: {measured}; give --up if it is wrong")
        else:
            up_vec, up_est = found.up, found.estimate
        support = support_plane(pts, normals, up_vec, ground_mask=ground_mask, seed=seed)
        if support is not None:
            if up_est.method == "convention":
                up_est = Estimate("convention+support_plane", up_est.confidence,
                                  up_est.note + f"; levelled on the floor {support[0].angle_to(up_vec):.1f} deg from it")
            up_vec = support[0].normal
    else:
        raise ConfigError(f"{where}: neither geometry nor cameras to estimate up from; give the up direction (--up)")
    if given_up is None:
        snapped, axis = snap_to_axis(up_vec)
        if axis is not None and not np.array_equal(snapped, up_vec):  # an up on the axis already (a convention's) moves not
            up_est = Estimate(up_est.method, up_est.confidence,
                              (up_est.note + "; " if up_est.note else "") + f"snapped to the file's {axis} (within {SNAP_DEG:g} deg)")
            up_vec = snapped
    rot = rotation_to_z(up_vec)

    # ground (z = 0)
    floor_h, floor_from = None, HeightsTo.FLOOR_BELOW
    kind = None
    if seen is not None:
        # Its points, not the mesh, say where the table is and how far it reaches (`support_kind`'s
        # cover and width); the view rays stopped by the mesh before the plane are left out.
        seen_on = np.abs(seen.plane.signed_distance(seen.points)) <= seen.distance
        offset = float(np.median(seen.points[seen_on] @ up_vec))
        ground = Plane(up_vec, offset)
        floor_h = np.asarray(ground.signed_distance(centres), np.float64)
        floor_h, floor_from = np.where(floor_h > 0, floor_h, np.nan), HeightsTo.SEEN_PLANE
        kind = support_kind(cams, ground, seen.points, inlier_distance=seen.distance, caster=caster)
        tol = max(seen.distance, RANSAC_REL_DISTANCE * extent(pts)) if pts is not None else seen.distance
        mesh = mesh_on_plane(pts, normals, seen, ground, tol)
        seen_record["mesh_open_table"] = {**mesh, "tolerance": tol} if mesh else mesh
        seen_record["kind"] = kind.kind
    elif support is not None and cams is not None:
        h = heights_below(centres, up_vec, caster) if caster is not None else np.full(len(centres), np.nan)
        if np.isfinite(h).sum() >= max(1, len(h) // 4):
            floor_h = h
        else:
            # No surface straight below most cameras (a capture rarely sees the ground under its
            # own feet; a mesh fused from its views has none there): their height above the
            # support plane, which lies below them by construction.
            floor_h = np.asarray(support[0].signed_distance(centres), np.float64)
            floor_h = np.where(floor_h > 0, floor_h, np.nan)
            floor_from = HeightsTo.SUPPORT_PLANE
            if not np.isfinite(floor_h).any():
                floor_h = None
    if seen is not None:
        agrees = bool(mesh.get("samples")) and mesh["within"] >= MESH_AGREE_SHARE
        if not mesh.get("samples_over_it"):
            agree = "the mesh has no up-facing surface over it (not checked)"
        elif not mesh.get("samples"):
            agree = (f"none of the mesh's {mesh['samples_over_it']} up-facing samples over it lies lower than half what stands "
                     "on it: its table floats at the objects' height, or the plane is not the table (confidence halved)")
        else:
            agree = (f"of the mesh's {mesh['samples_over_it']} up-facing samples over it, the {mesh['samples']} lower than half "
                     f"what stands on it: {mesh['within']:.0%} lie within "
                     f"{tol:.3g} units of it, {mesh['over']:.0%} above, {mesh['under']:.0%} under (median "
                     f"{mesh['median_height']:+.3g} units)")
            if not agrees:
                agree += (f": under {MESH_AGREE_SHARE:.0%} agree, so the mesh's table is the field's fuzz or the plane is "
                          "not the table (confidence halved)")
        ground_est = Estimate("sfm_tabletop" if kind.kind == "tabletop" else "sfm_support",
                              float(min(1.0, seen.inliers / seen.total / 0.2)) * (1.0 if agrees or not mesh.get("samples_over_it") else 0.5),
                              f"the support plane of the capture's own triangulated points ({seen.inliers} of {seen.total} "
                              f"on it, from {seen.source}), a {'table top' if kind.kind == 'tabletop' else 'floor'} "
                              f"({kind.why}); {agree}" + ("; water levels are relative to it" if kind.kind == "tabletop" else ""))
    elif support is not None:
        on = np.abs(support[0].signed_distance(pts)) <= RANSAC_REL_DISTANCE * extent(pts) / 4
        offset = float(np.median(pts[on] @ up_vec)) if on.any() else float(support[0].offset)
        ground_est = Estimate("support_plane", float(min(1.0, support[1] / 0.2)),
                              "the dominant floor" + (" below the cameras" if cams is not None else " at the bottom of the scene"))
    elif pts is not None:
        offset = float(np.percentile(pts @ up_vec, LOWEST_PERCENTILE))
        ground_est = Estimate("lowest_surface", 0.5, "no ground in the scene: z = 0 is its lowest surface "
                              f"({LOWEST_PERCENTILE:g}th percentile of its heights); water levels are relative to it")
    else:
        offset = 0.0
        ground_est = Estimate("none", 0.0, "no geometry: z = 0 is the file's origin")
    ground = Plane(up_vec, offset)
    if support is not None and cams is not None:
        kind = support_kind(cams, ground, pts, inlier_distance=RANSAC_REL_DISTANCE * extent(pts), caster=caster,
                            normals=normals)
    if kind is not None and kind.kind == "floor" and floor_h is not None and floor_from is HeightsTo.FLOOR_BELOW:
        ground, kind, floor_h, floor_from = raised_support(cams, ground, kind, floor_h, pts, normals, up_vec, caster)
        offset = float(ground.offset)
    if seen is None and kind is not None and kind.kind == "tabletop":
        ground_est = Estimate("tabletop", ground_est.confidence,
                              f"a table top below the cameras ({kind.why}); water levels are relative to it")
        top = object_top_doubt(cams, ground, kind, caster)
        if top:
            ground_est = Estimate("tabletop", 0.5 * ground_est.confidence, ground_est.note + top)

    # scale
    if metres_per_unit is not None:
        s, scale_est = float(metres_per_unit), Estimate("given", 1.0)
    elif depth_scale is not None:
        s, scale_est = depth_scale
    elif kind is not None and kind.kind == "tabletop":
        dist = object_distance(cams, caster)
        s = ASSUMED_TABLETOP_DISTANCE_M / dist
        hs = floor_h[np.isfinite(floor_h)] if floor_h is not None else np.zeros(0)
        as_floor = f"; taken for a floor at {ASSUMED_EYE_HEIGHT_M:g} m eye height it would be {ASSUMED_EYE_HEIGHT_M / float(np.median(hs)):.4g}" if len(hs) else ""
        # Weaker the nearer the stronger of its two signs comes to a floor's: the cover (the
        # table's edge barely in view) or the width (a table nearly as wide as a floor seen so).
        strength = float(np.clip(max(1.0 - np.nan_to_num(kind.cover, nan=1.0) / TABLETOP_MAX_COVER,
                                     1.0 - kind.width_heights / TABLETOP_MAX_WIDTH_HEIGHTS), 0.2, 1.0))
        scale_est = Estimate("tabletop_distance", 0.3 * strength,
                             f"assumed: a tabletop capture (the cameras look down at a table top that ends inside their views), "
                             f"so they are taken to be {ASSUMED_TABLETOP_DISTANCE_M:g} m from what they look at; they are "
                             f"{dist:.4g} units from it{as_floor}; give --metres-per-unit (metres_per_unit=) if you know it")
    elif floor_h is not None:
        hs = floor_h[np.isfinite(floor_h)]
        med = float(np.median(hs))
        s = ASSUMED_EYE_HEIGHT_M / med
        spread = float(np.median(np.abs(hs - med))) / med
        doubt = ""
        if kind is not None and kind.rays and kind.cover < FLOOR_SURE_COVER:
            doubt = (f"; they look down at it and {kind.cover:.0%} of their view rays crossing its level meet it, so it may "
                     "be a table top filling their views (then give --metres-per-unit)")
        scale_est = Estimate("camera_height", 0.5 * max(0.0, 1.0 - spread) * (0.5 if doubt else 1.0),
                             f"assumed: the cameras are {ASSUMED_EYE_HEIGHT_M:g} m above the floor (a handheld or street "
                             f"capture); they are {med:.4g} units above {floor_from.value}" + doubt)
    elif cams is not None:
        dist = object_distance(cams, caster)
        s = ASSUMED_OBJECT_DISTANCE_M / dist
        scale_est = Estimate("object_distance", 0.25,
                             f"assumed: no floor below the cameras, so they are taken to be {ASSUMED_OBJECT_DISTANCE_M:g} m "
                             f"from what they look at (a handheld capture of an object); they are {dist:.4g} units from it")
    elif unitless and pts is not None:
        size = extent(pts)
        s = ASSUMED_SCENE_EXTENT_M / size
        scale_est = Estimate("assumed_extent", 0.1,
                             f"assumed: no cameras and no metric depth, and the file's unit means nothing, so the scene is "
                             f"taken to be {ASSUMED_SCENE_EXTENT_M:g} m across (it is {size:.4g} units); give "
                             "metres_per_unit (--metres-per-unit) if you know it")
    else:
        s, scale_est = 1.0, Estimate("assumed_metres", 0.0, unit_assumed_note(None if pts is None else extent(pts)))

    translation = np.array([0.0, 0.0, -s * offset])
    outline = on_table = None
    if seen is not None and seen_record["mesh_open_table"].get("samples"):
        seen_record["mesh_open_table"]["median_height_m"] = round(s * seen_record["mesh_open_table"]["median_height"], 5)
    if seen is not None and kind.kind == "tabletop":
        on_table = s * (seen.points[seen_on] @ rot.T) + translation
        outline = table_outline(on_table)
        seen_record["outline_vertices"] = 0 if outline is None else len(outline)
        if outline is None:
            on_table = None
    return SceneFrame(rot, s, translation, up_vec, ground, up_est, ground_est, scale_est, seen_record, outline, on_table)


def table_outline(points: np.ndarray) -> np.ndarray | None:
    """(K, 3) the convex hull (counter-clockwise, z = 0) of scene points (N, 3) on a table top at
    z = 0 across x, y, those outside their 1st-99th percentile rectangle left out (a stray point
    at the table's level, a reflection or a far floor's, would stretch the hull: review table-5);
    None for fewer than 3 points or points on a line."""
    from scipy.spatial import ConvexHull, QhullError

    xy = within_percentiles(np.asarray(points, np.float64)[:, :2])
    if len(xy) < 3:
        return None
    try:
        hull = xy[ConvexHull(xy).vertices]  # counter-clockwise in 2-D
    except QhullError:
        return None
    return np.c_[hull, np.zeros(len(hull))]


def within_percentiles(xy: np.ndarray) -> np.ndarray:
    """The rows of (N, 2) plane points inside their 1st-99th percentile rectangle (a stray point at
    the table's level stretches neither outline: review table-5)."""
    lo, hi = np.percentile(xy, [1, 99], axis=0)
    return xy[((xy >= lo) & (xy <= hi)).all(1)]


def covered_outline(xy: np.ndarray, *, close_spacings: float = TABLE_CLOSE_SPACINGS,
                    cells_per_spacing: int = TABLE_CELLS_PER_SPACING) -> np.ndarray | None:
    """(K, 2) a simple polygon (counter-clockwise, convex or not) round the cells points xy (N, 2)
    on a table top cover: those outside their 1st-99th percentile rectangle left out (as
    `table_outline`); the cells holding a point, closed by a disc of close_spacings spacings (the
    spacing the points would have if spread evenly over their hull: sparse points are not holes),
    holes filled (what stands on the table hides it), the largest piece kept, its boundary traced
    (marching squares) and simplified to within a cell. A notch wider than about twice the disc's
    radius stays out of it (an L-shaped desk's), the convex hull's straight side would cross it.
    None for fewer than 3 points or points on a line."""
    from scipy import ndimage
    from scipy.spatial import ConvexHull, QhullError
    from skimage import measure

    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if len(xy) < 3:
        return None
    xy = within_percentiles(xy)
    try:
        area = ConvexHull(xy).volume
    except (QhullError, ValueError):
        return None
    if len(xy) < 3 or not area > 0:
        return None
    spacing = float(np.sqrt(area / len(xy)))
    r, cell = close_spacings * spacing, spacing / int(cells_per_spacing)
    pad = r + 2 * cell
    origin = xy.min(0) - pad
    n = np.ceil((xy.max(0) + pad - origin) / cell).astype(np.int64) + 1
    occ = np.zeros(tuple(n), bool)
    ij = np.floor((xy - origin) / cell).astype(np.int64)
    occ[ij[:, 0], ij[:, 1]] = True
    grown = ndimage.distance_transform_edt(~occ) * cell <= r  # the cells within r of a point
    closed = ndimage.binary_fill_holes((ndimage.distance_transform_edt(grown) * cell > r) | occ)  # shrunk back by r
    lab, pieces = ndimage.label(closed)
    if pieces > 1:
        closed = lab == 1 + int(np.argmax(ndimage.sum(closed, lab, range(1, pieces + 1))))
    contours = measure.find_contours(np.pad(closed, 1).astype(np.float64), 0.5)
    if not contours:
        return None
    c = measure.approximate_polygon(max(contours, key=len) - 1.0, tolerance=1.0)[:-1]
    if len(c) < 3:
        return None
    poly = origin + (c + 0.5) * cell  # cell centres
    twice_area = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if twice_area > 0 else poly[::-1]
