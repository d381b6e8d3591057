"""Geometry out of a trained field: a surface on a grid -> marching cubes -> a labelled mesh.

Two ways to the surface (`ExtractConfig.method`):
- 'tsdf' (default): the field's depth (where transmittance crosses 1/2) rendered at the training
  views, fused into a truncated signed distance grid (`tsdf.py`) whose zero level is meshed;
- 'density': `density_grid` samples density at voxel centres (only in cells the occupancy grid
  keeps; the rest are empty by construction) and `marching_cubes_mesh` runs scikit-image at an
  iso-level of density. It needs no cameras, but where the field is opaque without reaching the
  level at a voxel centre (a shell thinner than a voxel, a smear of low density) it leaves holes:
  on the street (the same 15-minute field, `bench field-recon`), training views 1 and 55 saw
  through the mesh to a surface more than 0.5 m behind the field's depth on 8.7% and 20% of
  their opaque pixels, against 2.8% and 5.6% with 'tsdf'.
Then `remove_floaters` keeps connected components above an area, `decimate` brings the mesh
under a triangle budget (Open3D's quadric decimation), `label_faces` reads the semantic head at
each face, and `surface_points` samples a point cloud with normals, colours and labels.
`extract_mesh` runs them in order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ..config import ConfigError, check_positive
from ..conventions import LABELS
from .pipeline import FieldBundle

SKY = LABELS["sky"]
UNLABELLED_FACE = LABELS["building"]
"""The label of every face of a run trained without semantic labels: a structure the weather
treats as any surface (not ground, water, snow or sky: the ground is then found by its geometry,
`geometry.planes.ground_faces`' "lowest_horizontal")."""
MAX_RESOLUTION = 2048
"""Voxels along the box's longest side at most: a cubic box at 2048 is 8.6e9 voxels (the TSDF keeps
8 bytes of each, 69 GB), beyond any machine this runs on; a flat box such as the street's fits."""


@dataclass(frozen=True)
class ExtractConfig:
    """How a field becomes a mesh."""

    method: str = "tsdf"
    """'tsdf' (fused rendered depth; needs the training cameras) or 'density' (an iso-level)."""
    max_resolution: int = 512
    """Voxels along the box's longest side (voxels are cubes)."""
    trunc_voxels: float = 3.0
    """'tsdf': the truncation distance, in voxels. Measured on the street at 0.22 m voxels (share
    of a training view's pixels whose mesh hit is > 0.5 m behind the truth): 1.5 voxels opened
    holes (a surface needs observations behind it too), 2 left 5.5%, 3 left 3.7%."""
    level_per_m: float | None = None
    """'density': the iso-level of density; None: the median density where training rays' transmittance
    crosses 1/2 (`level_from_renders`: the mesh then sits at the rendered depth), or ln 2 / voxel
    (a one-voxel slab half opaque) without cameras."""
    min_component_area_m2: float = 0.5
    """Connected components smaller than this many square metres (and than `min_component_share`
    of the mesh) are floaters and are removed; `extract_mesh` turns it into the field's units by
    the scene's metres per unit, where that is given or measured; on an assumed scale the share
    alone decides (`floater_area`)."""
    min_component_share: float = 0.002
    """... a component is a floater only below this share of the whole mesh's area, too: 0.5 m^2
    suits a street (0.002 of its ~19,000 m^2 is 39 m^2, so the cap changes nothing there), but a
    capture of a head on a wall is ~12 m^2 in all at its assumed 0.79 m a unit, and its fur breaks
    into pieces of that size. Measured on the quiet 15-minute fox (42 views fused; share of the
    field-opaque pixels of 4 training views the mesh misses): 1.2 % before cleaning, 3.9 % after
    removing parts under 0.5 square units, 8.9 % under 0.81 (0.5 m^2 converted), 2.4 % under this
    cap (0.04). 1: no cap (no part is more than the whole)."""
    max_floater_share: float = 0.5
    """Cleaning removes at most this share of the mesh's area in all, smallest parts first, the
    rest kept with a warning (`MAX_FLOATER_SHARE`, `remove_floaters`). 1: no bound."""
    floater_vote_voxels: float | None = 6.0
    """'tsdf': a part under the floater area is kept where the fused views' pixels meet it within
    this many voxels of the field's own depth more often than they meet it further in front
    (`depth_votes`, `remove_floaters`): a tuft of fur the field renders opaque is not a floater.
    None: size alone. The quiet 15-minute fox, 42 views fused at 167 x 296, bench field-mesh's
    4 views: the share of field-opaque pixels the mesh misses 1.5 % after marching cubes, 2.7 %
    after cleaning by size alone (16.5 % of the area removed, most of it in parts under 0.05 % of
    the mesh) and 1.9 % with the votes (9.4 % removed); 3.1 % and 2.5 % after decimation. A vote
    ray meeting only the first face (a floater in front hides the tuft behind it) left 2.0 %.
    Keeping more faces can only lower the misses; the other shares of bench field-mesh
    (/work/s10/fox/holes_votes2.log, holes_167.log), miss / in front of the field's depth / behind
    it / more than 5 voxels off: size alone 2.74 / 13.52 / 9.94 / 26.21 %, votes 1.87 / 14.37 /
    8.80 / 25.04 %, size alone removing less (max_floater_share 0.0005) 2.51 / 14.15 / - / 26.58 %:
    the votes beat removing less, but the surface in front of the field's depth rises 0.85
    points. The votes come from the very depth maps the mesh was fused from: a floater the field
    itself renders opaque in those views is met at its depth and kept (the rule removes TSDF
    disagreements, not the field's own floaters).
    Their time (`seconds_votes`: two ray casts a fused view against the marching-cubes mesh) is
    outside `max_seconds`, like the meshing and cleaning, and inside the whole extraction's
    (`reconstruct --extract-floater-votes`)."""
    max_faces: int = 300_000
    """Triangle budget after decimation."""
    precluster_voxels: float | None = 1.0
    """Before the quadric decimation, vertices within each cube of this many extraction voxels are
    merged (`decimate`'s precluster_m): the quadric pass is one thread and its time grows with its
    input. The fox's cleaned box mesh, 1.42M faces to 300k (`/work/s11/wall/decim.py`, process
    CPU, loaded): quadric alone 26.6 s, the result's distance to the input 0.220 / 0.395 / 1.11
    voxels (mean / 95th percentile / max); after clustering at 1 voxel (741k faces, 2.4 s) 11.3 s,
    0.222 / 0.398 / 0.89; at 1.5 (448k, 1.4 s) 4.8 s, 0.246 / 0.445 / 1.18; at 2 (301k) 1.8 s,
    0.300 / 0.604 / 7.39. None: quadric alone (the old rule)."""
    depth_pixels: int = 1 << 21
    """'tsdf': pixels of rendered depth over all training views (2.1M); views with more in all are
    rendered at a lower resolution (same field of view), which bounds the extraction's time: 42
    views of 1080 x 1920 are rendered at 167 x 297 (the street's 56 of 160 x 120 are not changed)."""
    views: int | None = None
    """'tsdf': fuse at most this many of the training views, spread over them (`spread_order`);
    None: all (`reconstruct --extract-views`)."""
    resolution: tuple[int, int] | None = None
    """'tsdf': render each view's depth within (width, height) pixels, its aspect kept; None: the
    `depth_pixels` budget alone decides (`reconstruct --extract-resolution WxH`)."""
    max_seconds: float | None = None
    """'tsdf': the time of the depth renders and their fusion: a view is not started when the rates
    measured on the views done so far (pixels a second of rendering, seconds a view of fusion) say
    it would pass this many seconds, except to reach `min_views`. The views are taken in
    `spread_order`, so that those fused cover the capture. None: no time limit (`reconstruct`
    sets it to a share of the training budget, `--extract-seconds`). Marching cubes, cleaning,
    decimation and labelling come after it and are timed apart (`extract.json`'s seconds_*)."""
    field_oversample: float | None = 2.0
    """Voxels per cell of an explicit (voxel-grid) field's own grid at most (`mesh_resolution`);
    None: `max_resolution` alone. The loaded 15-minute fox (its grid 138 vertices along the longest
    side) meshed at 512: 3.3M marching-cubes faces and 140 s of cleaning and decimation after the
    depth renders."""
    min_views: int = 16
    """'tsdf': fuse at least this many views (all of them when there are fewer, at most `views`),
    even where that takes the renders past `max_seconds` (`extract.json` and the log say by how
    much): spread views cover the surface, and one sharp view leaves the rest of it a hole (the
    loaded 15-minute fox fused 1 view of 167 x 297 and its mesh was mostly holes). Under
    `max_seconds` without `resolution`, the views are rendered smaller where that lets this many
    fit the time (the first one at the smallest size, to measure the rate cheaply)."""
    min_side_px: int = 96
    """'tsdf': the view shrink under `max_seconds` stops at this many pixels on a view's shorter
    side (a view already smaller keeps its size): a depth map of a few pixels fuses a blur. At 96
    on the fox (96 x 171 of its 540 x 960 views, 0.0061-unit voxels seen from 1.24 units) a pixel
    spans 1.6 voxels; the loaded extract-only run of the quiet 15-minute fox fused 16 views, 11 of
    them at that floor, in its 45 s."""
    outer_samples: int | None = None
    """'tsdf': where the box's field leaves a fused view's pixel transparent, the outer shell's depth
    there (`outer.outer_median_depth`, this many samples a ray, even in disparity out to the far
    end) is fused into a second, coarser grid over where those depths lie (`outer_resolution`,
    `outer_box_percentile`), and its surface outside the box joins the mesh: a real capture's
    box rarely holds everything the photos show (`reconstruct --extract-outer`: 32). On the
    loaded fox (`/work/s11/wall/diag1.py`, views 0, 21, 37 at 135 x 240) 6825 / 5803 / 7928 of
    the 7610 / 6582 / 8947 pixels the mesh missed were the shell's (the rose-papered wall past
    the box, at 1.2-2.5 times the box exit's distance), 785 / 779 / 1019 the box's, none
    neither's; with the shell's surface (28 views, 32 samples) 3669 / 4090 / 4001 missed at
    `outer_min_views` 1, 5209 / 5659 / 7174 at 2 (bench field-mesh's miss_shell: 90.4 % none,
    43.3 % at 1, 66.0 % at 2; `/work/s11/wall/fox2`, `fox3`).
    None (the default): the box's surface only. Not the default because the shell is trained
    for colour, not geometry: on the test box (250 steps, `tests/field/test_cli.py`) its surface
    put sheets up to 50 box sizes away and Chamfer accuracy went from < 0.12 to 21.6 (1.23 with
    `outer_min_views` 2)."""
    outer_depth_scale: float = 0.5
    """'tsdf': the shell's depth is rendered at this fraction of each fused view's width and height
    (the box's depth and exit transmittance rendered again at that size): the outer grid's voxels
    are coarse (`outer_resolution`), and a fox view at 167 x 297 put ~3 of its pixels in one at the
    wall; 1: the fused size."""
    outer_resolution: int = 192
    """'tsdf': voxels along the outer grid's longest side (never finer than the box's voxels); its
    truncation is `trunc_voxels` of its voxels. 192 over the fox's shell box (~5 x 4 x 6 units)
    is ~3 cm voxels, 4.5M voxels (36 MB)."""
    outer_box_percentile: float = 0.5
    """'tsdf': the outer grid spans the box and the [p, 100 - p] percentiles, per axis, of the
    points the outer depths put in the world (robust to a few far pixels; 0: all of them). At 2
    the fox's view 37 lost 1162 of its 8463 shell pixels outside the grid (`/work/s11/wall/diag3.py`)."""
    outer_min_views: int = 2
    """'tsdf': the outer grid's voxels fused from fewer views than this count as unobserved (no
    surface there): the shell is trained for colour, not geometry, and where it is barely
    trained (the test box's 250 steps) each view's shell depth lies somewhere else, up to 50
    box sizes away, and one view's guess meshed alone is a sheet in the sky. 1: every voxel a
    view observed."""
    outer_trunc_intervals: float = 1.0
    """'tsdf': the outer grid's truncation is at least this many of the shell's own training
    intervals (`OuterConfig.n_samples` even in disparity from the box exit; their median length
    at the crossings), and `trunc_voxels` of its voxels: the shell places a surface only to
    about an interval, and views whose depths of one wall differ by more than the truncation
    fuse no surface there. On the fox (16 intervals; the wall at ~1.7 times the exit's
    distance) ~0.2 units against 3 voxels' 0.10; at 3 voxels, 970 of view 0's 3222 lost shell
    pixels had fused views' depths that disagreed and 1319 none within the band. 0: voxels alone."""
    outer_max_distance: float = 10.0
    """'tsdf': shell depths farther along their rays than this many box sizes (the box's longest
    side) are dropped before the outer grid is sized and fused (review M1): the grid is uniform
    over where the depths lie, so a far background on part of the views (a window, a street)
    stretched it and its truncation with it until the near wall was a few voxels
    (`tests/field/test_extract_outer.py`: a background at 20 units, 10 box sizes, took the near
    wall from 727 vertices to 18), and a barely trained shell's sheets 50 box sizes out were
    meshed. 10 keeps every fox shell depth (1.2-3.5 times the box exit's distance, which is
    about a box size); what lies past it is still shown, as the scene's background
    (`scene.field_scene.FieldAppearance.background`). inf: every depth, as before the cap."""
    n_points: int = 200_000
    """Points in the surface point cloud."""
    drop_sky_faces: bool = True
    """Faces the semantic head calls sky are floaters in the sky: remove them."""
    sheet_support_share: float | None = None
    """'tsdf': cut sheets in front of the surface, before the floater cleaning. A face is a
    candidate where fewer than this share of the fused views render their depth at it
    (`sheet_votes`: its centre in frame and within `SHEET_DEPTH_TOL` of the view's depth there)
    and it lies near a camera (`sheet_near_share`); a candidate is cut only where, along
    the rays of at least half of the views that render it, the next meshed surface behind it is
    rendered by at least `sheet_behind_ratio` times as many fused views as it and faces the
    camera (not the back wall of the face's own solid) (`sheets_behind`).
    So a face with nothing meshed behind it (ground near a driving camera, the only surface
    there) is never cut and no hole opens along those rays. A floater near the cameras
    reproduces the few photos that see it, so its colour is right and only its depth is wrong.
    Measured on the quiet 15-minute fox (all 50 views' field depth at 135 x 240, each pixel's
    point against the 41 other training views, /work/s13/floaters/support.py): the blocky sheets
    in front of the fur of views 0 / 37 are met at their depth by a median of 6 / 1 other views
    (p10-p90 1-25 / 0-19: the rates overlap with the fur's), the fur behind them by 14 / 16; of
    the 41 views, 35 / 37 do not have the sheet in frame and the rest rarely see through it (free
    space carving would not remove it); normalising the support by the views that could see the
    face would call the sheet fully supported (6 of ~6), so the counts compared are of all the
    fused views, the same for both surfaces on the ray. The limitation that follows: a REAL
    surface that only nearby cameras have in frame, in front of a better-seen one (a plant in
    front of an orbit capture, a post beside a drive), is cut too; the depths cannot tell it from
    a sheet (tests/field/test_extract.py pins it). So it is opt-in.
    The fox at 0.2 (defaults near 1.0, ratio 2), against the control extraction of the same run
    copy with the same 28 views at 167 x 296 (both 1,614,246 marching-cubes faces; 74,349 cut,
    830,319 candidates; the sheet phase 45 s of 278 s, loaded); /work/s13/floaters/measure.py at
    135 x 240, views 0 / 21 / 37 / 39, the scene frame pinned to the base run's; control -> cut
    (the first rule, near 0.5 and no behind test, in brackets): depth jumps > 20 % between
    neighbouring mesh pixels 3.5 / 0.7 / 3.6 / 2.0 % -> 3.3 / 0.7 / 2.6 / 1.9 % (2.5 / 0.6 / 1.9 /
    1.8); pixels > 15 % in front of their surroundings 3611 / 941 / 3899 / 2631 -> 3111 / 898 /
    2852 / 2780 (2608 / 945 / 2692 / 2557); flood 0.7 m water hidden though its plane lies before
    the wall's 401 / 63 / 2064 / 2114 -> 246 / 56 / 1863 / 2085 (111 / 54 / 1850 / 2100), drawn
    behind the wall 89 / 74 / 339 / 303 -> 84 / 71 / 366 / 312 (85 / 70 / 356 / 336); mesh misses
    7509 / 6571 / 8918 / 7814 -> 7581 / 6602 / 9023 / 7859 (7978 / 6714 / 9178 / 7855), rays that
    hit the control and miss the cut mesh 114 / 59 / 134 / 79 (495 / 163 / 279 / 65)
    (/work/s13/floaters/holes_behind.py). So a quarter to a half of the first rule's new holes
    (view 39 more), by sheet pixels 50 % / 87 % of its gain in views 0 / 37 and a loss in view 39,
    views 37 / 39's false water worse: it does not beat the control on every view. Both
    constants (near 1.0, ratio 2) are set on two scenes only, the fox and the built-in street;
    on the fox the near gate passes 51 % of the faces (the fur too), the behind test does the
    work; nothing says they hold on a third capture. The metric scale the extraction estimates
    was unchanged here (0.8109 m a unit; the first rule moved it 2.2 %), but the scene frame's
    ground (the lowest surface) moves (offset -1.0993 -> -1.1056 units), so compare flood levels
    with the frame pinned. None (the default): no such cut, the old mesh."""
    sheet_near_share: float | None = 1.0
    """See `sheet_support_share`: a candidate must also lie nearer (Euclidean) to a fused camera
    than this share of the views' median z-depth. None: no such condition. On the built-in street
    (its true faces, exact depths from its 42 default cameras, share 0.2, ratio 2;
    /work/s13/floaters/street_behind.py, street_near.py) the behind test alone cuts 2.1 % of the
    seen area, real faces far from the cameras (median 26 m, the views' median depth 7.5 m) that
    hide a better-seen surface; nearer than 0.5 / 1.0 / 1.5 median depths: 0.01 / 0.10 / 0.29 %.
    1.0 takes the fox's sheets (median 0.64 / 0.43 units from a camera, the median depth ~1.2-1.35).
    The first rule (0.5, no behind test) flagged only 16-32 % of view 0's sheet pixels while
    cutting real ground near driving cameras (review of s13-floaters, MEDIUM 1 and 2)."""
    sheet_behind_ratio: float | None = 2.0
    """See `sheet_support_share`: how many times better rendered the surface behind a candidate
    must be. None: no behind test, every candidate is cut (with `sheet_near_share` 0.5, the first
    rule; it opened holes where nothing behind a cut face was meshed). 2: the fur behind view 0's
    sheet is met by 14 views against its 6. `sheet_support_share` has the fox's figures."""

    def __post_init__(self) -> None:
        if self.method not in ("tsdf", "density"):
            raise ConfigError(f"extract.method: 'tsdf' or 'density', got {self.method!r}")
        check_positive("extract.trunc_voxels", self.trunc_voxels)
        if not 8 <= int(self.max_resolution) <= MAX_RESOLUTION:
            raise ConfigError(f"extract.max_resolution (--mesh-resolution): must be in [8, {MAX_RESOLUTION}], got {self.max_resolution}")
        if int(self.depth_pixels) < 1:
            raise ConfigError(f"extract.depth_pixels: must be >= 1, got {self.depth_pixels}")
        if self.level_per_m is not None:
            check_positive("extract.level_per_m", self.level_per_m)
        check_positive("extract.min_component_area_m2", self.min_component_area_m2, allow_zero=True)
        if not 0 <= self.min_component_share <= 1:
            raise ConfigError(f"extract.min_component_share: must be in [0, 1], got {self.min_component_share}")
        if not 0 <= self.max_floater_share <= 1:
            raise ConfigError(f"extract.max_floater_share: must be in [0, 1], got {self.max_floater_share}")
        if int(self.max_faces) < 4:
            raise ConfigError(f"extract.max_faces (--max-faces): must be >= 4, got {self.max_faces}")
        if self.views is not None and int(self.views) < 1:
            raise ConfigError(f"extract.views (--extract-views): must be >= 1, got {self.views}")
        if self.resolution is not None and (len(self.resolution) != 2 or min(int(r) for r in self.resolution) < 1):
            raise ConfigError(f"extract.resolution (--extract-resolution): WIDTHxHEIGHT of at least 1x1, got {self.resolution}")
        if self.max_seconds is not None:
            check_positive("extract.max_seconds (--extract-seconds)", self.max_seconds)
        if self.floater_vote_voxels is not None:
            check_positive("extract.floater_vote_voxels", self.floater_vote_voxels)
        if self.precluster_voxels is not None:
            check_positive("extract.precluster_voxels", self.precluster_voxels)
        if self.field_oversample is not None:
            check_positive("extract.field_oversample", self.field_oversample)
        if int(self.min_views) < 1:
            raise ConfigError(f"extract.min_views: must be >= 1, got {self.min_views}")
        if self.sheet_support_share is not None and not 0 < self.sheet_support_share <= 1:
            raise ConfigError(f"extract.sheet_support_share (--extract-sheet-support): must be in (0, 1] or None, "
                              f"got {self.sheet_support_share}")
        if self.sheet_near_share is not None and not 0 < self.sheet_near_share:
            raise ConfigError(f"extract.sheet_near_share: must be > 0 or None, got {self.sheet_near_share}")
        if self.sheet_behind_ratio is not None and not 1 <= self.sheet_behind_ratio < math.inf:
            raise ConfigError(f"extract.sheet_behind_ratio: must be in [1, inf) or None, got {self.sheet_behind_ratio}")
        if self.sheet_support_share is not None and self.method != "tsdf":
            raise ConfigError("extract.sheet_support_share (--extract-sheet-support): only the 'tsdf' method fuses "
                              f"the views' depth it counts, got method {self.method!r}")
        if int(self.min_side_px) < 1:
            raise ConfigError(f"extract.min_side_px: must be >= 1, got {self.min_side_px}")
        if self.outer_samples is not None and int(self.outer_samples) < 1:
            raise ConfigError(f"extract.outer_samples: must be >= 1 or None, got {self.outer_samples}")
        if not 0 < self.outer_depth_scale <= 1:
            raise ConfigError(f"extract.outer_depth_scale: must be in (0, 1], got {self.outer_depth_scale}")
        if int(self.outer_resolution) < 8 or int(self.outer_resolution) > MAX_RESOLUTION:
            raise ConfigError(f"extract.outer_resolution: must be in [8, {MAX_RESOLUTION}], got {self.outer_resolution}")
        check_positive("extract.outer_trunc_intervals", self.outer_trunc_intervals, allow_zero=True)
        if not (self.outer_max_distance > 0):  # nan fails too; inf is allowed (no cap)
            raise ConfigError(f"extract.outer_max_distance: must be > 0 box sizes (inf: no cap), got {self.outer_max_distance}")
        if int(self.outer_min_views) < 1:
            raise ConfigError(f"extract.outer_min_views: must be >= 1, got {self.outer_min_views}")
        if not 0 <= self.outer_box_percentile < 50:
            raise ConfigError(f"extract.outer_box_percentile: must be in [0, 50), got {self.outer_box_percentile}")


@dataclass(frozen=True)
class DensityGrid:
    values: np.ndarray  # (nx, ny, nz) float32 density per metre at voxel centres
    origin: np.ndarray  # (3,) world position of voxel (0, 0, 0)'s centre
    voxel_m: float


@dataclass(frozen=True)
class LabelledMesh:
    vertices: np.ndarray  # (V, 3) float32 world metres
    faces: np.ndarray  # (F, 3) int64, winding gives normals toward free space
    face_labels: np.ndarray  # (F,) uint8, conventions.LABELS


@dataclass(frozen=True)
class SurfacePoints:
    points: np.ndarray  # (N, 3) float32
    normals: np.ndarray  # (N, 3) float32 unit, toward free space
    colors: np.ndarray  # (N, 3) float32 linear RGB, the field seen head-on
    labels: np.ndarray  # (N,) uint8


@torch.no_grad()
def density_grid(density, aabb, *, max_resolution: int, occupied=None, device=None, chunk: int = 1 << 18) -> DensityGrid:
    """Density at the centres of cubic voxels over the box `aabb` (2, 3).

    density: world points (N, 3) -> (N,) per metre; occupied: points -> (N,) bool, where False
    means known empty (density 0 there without asking the field), e.g. the occupancy grid.
    """
    lo, hi = (np.asarray(a, np.float64) for a in np.asarray(aabb, np.float64).reshape(2, 3))
    voxel = float((hi - lo).max()) / max_resolution
    shape = tuple(int(max(2, math.ceil((hi[a] - lo[a]) / voxel))) for a in range(3))
    origin = lo + 0.5 * voxel
    axes = [torch.arange(n, dtype=torch.float32, device=device) * voxel + float(origin[a]) for a, n in enumerate(shape)]
    out = torch.zeros(shape, dtype=torch.float32)
    for i in range(shape[0]):  # one slab of x at a time bounds memory
        pts = torch.stack(torch.meshgrid(axes[0][i : i + 1], axes[1], axes[2], indexing="ij"), -1).reshape(-1, 3)
        vals = torch.zeros(len(pts), device=device)
        idx = torch.nonzero(occupied(pts))[:, 0] if occupied is not None else torch.arange(len(pts), device=device)
        for s in range(0, len(idx), chunk):
            vals[idx[s : s + chunk]] = density(pts[idx[s : s + chunk]])
        out[i] = vals.reshape(shape[1], shape[2]).cpu()
    return DensityGrid(out.numpy(), origin, voxel)


def marching_cubes_mesh(grid: DensityGrid, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Iso-surface of density at `level` -> vertices (V, 3) float32 world, faces (F, 3) int64.

    Faces are wound so that their normals point toward lower density (free space), as the scene
    convention wants outward normals. No crossing of the level gives an empty mesh.
    """
    from skimage.measure import marching_cubes

    v = grid.values
    if not (v.min() < level < v.max()):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    verts, faces, normals, _ = marching_cubes(v, level=level, spacing=(grid.voxel_m,) * 3, gradient_direction="descent")
    verts = verts + grid.origin
    faces = faces.astype(np.int64)
    # skimage's winding is not documented against its normals: orient faces to agree with them.
    tri = verts[faces]
    wn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = normals[faces].sum(1)
    flip = np.einsum("ij,ij->i", wn, vn) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts.astype(np.float32), faces


MAX_FLOATER_SHARE = ExtractConfig.max_floater_share
"""`remove_floaters` (and `extract_mesh`, `ExtractConfig.max_floater_share`) never removes more than this share of a mesh's area: the smallest parts go
first, and past it the rest are kept (1,000 equal fragments, each under the threshold, were all
removed, and the extraction stopped with "no surface": a badly trained field, fur or foliage
breaks into exactly that)."""
AREA_RTOL = 1e-9
"""Relative slack of area comparisons: a running sum and a total add the same areas in another
order (half of 1,000 equal parts is exactly half the mesh, give or take rounding)."""


@dataclass(frozen=True)
class Cleaned:
    """What `remove_floaters` kept, and the shares of the area it removed and kept although they
    were under the threshold (`max_share` reached)."""

    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3) int64
    removed_share: float
    kept_small_share: float
    kept: np.ndarray  # (F,) bool over the input faces: those kept, in order (to carry per-face data along)


def remove_floaters(vertices: np.ndarray, faces: np.ndarray, *, min_area: float,
                    max_share: float = MAX_FLOATER_SHARE, votes: FaceVotes | None = None) -> Cleaned:
    """Keep the connected components (sharing an edge) whose area is at least `min_area` (in the
    mesh's own square units), removing the smaller ones smallest first up to `max_share` of the
    whole area at most.

    votes: (at, front), (F,) counts of the views' pixels whose ray meets each face at the field's
    own depth, and well in front of it (`depth_votes`); a small component with more pixels at the
    field's depth than in front of it is surface the views see (a tuft of fur), not a floater,
    and is kept. None: size alone."""
    import trimesh

    from ..geometry.sampling import face_areas

    if len(faces) == 0:
        return Cleaned(vertices, faces, 0.0, 0.0, np.ones(0, bool))
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    comp = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(faces))
    area = np.bincount(comp, weights=face_areas(vertices, faces))
    small = area < min_area
    if votes is not None:
        at, front = (np.bincount(comp, weights=np.asarray(x, np.float64), minlength=len(area)) for x in votes)
        small &= ~(at > front)
    small = np.flatnonzero(small)
    small = small[np.argsort(area[small], kind="stable")]  # smallest first
    fits = np.cumsum(area[small]) <= max_share * area.sum() * (1 + AREA_RTOL)
    drop = np.zeros(len(area), bool)
    drop[small[fits]] = True
    kept = ~drop[comp]
    v, f = _compact(vertices, faces[kept])
    total = max(float(area.sum()), 1e-300)
    return Cleaned(v, f, float(area[drop].sum()) / total, float(area[small[~fits]].sum()) / total, kept)


class FaceVotes(NamedTuple):
    """`depth_votes`: per face (F,) int64, the views' pixels meeting it at the field's depth / well in front of it."""

    at: np.ndarray
    front: np.ndarray


def depth_votes(vertices: np.ndarray, faces: np.ndarray, cameras, depths, tol: float) -> FaceVotes:
    """For each face (F,): how many of the views' pixels find it first within `tol` of the field's
    depth there (`at`: a ray started `tol` before that depth, so that a floater in front does not
    hide the surface behind it), and how many see it first, more than `tol` in front of that
    depth (`front`: the field is transparent where the face lies, a floater). cameras, depths:
    the fused views and their z-depth maps (inf: sky, where a face seen is neither)."""
    from ..rays import RayCaster

    at = np.zeros(len(faces), np.int64)
    front = np.zeros(len(faces), np.int64)
    if len(faces) == 0:
        return FaceVotes(at, front)
    caster = RayCaster(np.asarray(vertices, np.float32), np.asarray(faces, np.int64))
    for cam, z in zip(cameras, depths):
        o, d = cam.rays()
        d = d.reshape(-1, 3)
        t_field = np.asarray(z, np.float64).reshape(-1) / (d @ cam.forward)
        ok = np.flatnonzero(np.isfinite(t_field))
        d, t_field = d[ok], t_field[ok]
        first = caster.intersect(o, d)
        seen = (first.face >= 0) & (first.t < t_field - tol)
        front += np.bincount(first.face[seen], minlength=len(faces))
        start = np.maximum(t_field - tol, 0.0)
        band = caster.intersect((o + d * start[:, None]).astype(np.float32), d, tmax=(t_field + tol - start).astype(np.float32))
        at += np.bincount(band.face[band.face >= 0], minlength=len(faces))
    return FaceVotes(at, front)


SHEET_DEPTH_TOL = 0.03
"""`sheet_votes`: a view renders its depth at a face where the two z-depths differ by less than
this share of the face's z (or the TSDF's truncation, if that is more)."""


SHEET_WARN_SHARE = 0.05
"""`ExtractConfig.sheet_support_share`: a line in extract.json's warnings when the cut removes
more than this share of the marching-cubes faces."""


class SheetVotes(NamedTuple):
    """`sheet_votes`: per face (F,), the views meeting its centre at their depth, and its distance
    to the nearest camera; the views' median depth (the scene's scale seen from the cameras)."""

    support: np.ndarray
    nearest: np.ndarray
    median_depth: float


def _met(cam, z_map: np.ndarray, c: np.ndarray, trunc: float) -> np.ndarray:
    """Indices of the points c (N, 3) that cam's z-depth map renders at their depth: in frame,
    in front, the depth at the nearest pixel within `SHEET_DEPTH_TOL` of their z (at least trunc)."""
    uv, z = cam.project(c)
    with np.errstate(invalid="ignore"):
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    i = np.flatnonzero(ok)
    d = z_map[uv[i, 1].astype(np.int64), uv[i, 0].astype(np.int64)]
    with np.errstate(invalid="ignore"):
        met = np.abs(d - z[i]) < np.maximum(SHEET_DEPTH_TOL * z[i], trunc)
    return i[met]


def _centres(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    return np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)].mean(1) if len(faces) else np.zeros((0, 3))


def sheet_votes(vertices: np.ndarray, faces: np.ndarray, cameras, depths, trunc: float) -> SheetVotes:
    """For each face: how many of the views (`cameras`, their z-depth maps `depths`) have its
    centre in frame, in front, with their depth at the nearest pixel within `SHEET_DEPTH_TOL` of
    its z (at least `trunc`), and its distance to the nearest of their centres."""
    c = _centres(vertices, faces)
    support = np.zeros(len(c), np.int64)
    nearest = np.full(len(c), np.inf)
    finite = []
    for cam, z_map in zip(cameras, depths):
        z_map = np.asarray(z_map, np.float64)
        finite.append(z_map[np.isfinite(z_map)])
        nearest = np.minimum(nearest, np.linalg.norm(c - cam.origin, axis=1))
        support[_met(cam, z_map, c, trunc)] += 1
    all_d = np.concatenate(finite) if finite else np.zeros(0)
    return SheetVotes(support, nearest, float(np.median(all_d)) if len(all_d) else float("nan"))


def near_sheets(votes: SheetVotes, n_views: int, support_share: float, near_share: float | None) -> np.ndarray:
    """(F,) bool: the candidates of `ExtractConfig.sheet_support_share` (support under
    support_share of n_views; with near_share, nearer a camera than that share of the views'
    median depth)."""
    few = votes.support < support_share * n_views
    return few if near_share is None else few & (votes.nearest < near_share * votes.median_depth)


def sheets_behind(vertices: np.ndarray, faces: np.ndarray, votes: SheetVotes, candidates: np.ndarray, cameras,
                  depths, trunc: float, ratio: float) -> np.ndarray:
    """(F,) bool: the `candidates` that, along the rays of at least half of the views rendering
    them at their depth (`_met`), hide a meshed surface facing that camera (the first hit past
    2 x the depth tolerance behind the face's centre; faces are wound toward free space) whose
    support is at least `ratio` x theirs. A candidate no view renders, with nothing meshed behind
    it, or whose first hit behind faces away (the back wall of its own solid), is kept."""
    from ..rays import RayCaster

    out = np.zeros(len(faces), bool)
    idx = np.flatnonzero(np.asarray(candidates, bool) & (votes.support > 0))
    if len(idx) == 0:
        return out
    caster = RayCaster(np.asarray(vertices, np.float32), np.asarray(faces, np.int64))
    c = _centres(vertices, np.asarray(faces)[idx])
    renders = np.zeros(len(idx), np.int64)
    better = np.zeros(len(idx), np.int64)
    for cam, z_map in zip(cameras, depths):
        j = _met(cam, np.asarray(z_map, np.float64), c, trunc)
        if len(j) == 0:
            continue
        ray = c[j] - cam.origin
        dist = np.linalg.norm(ray, axis=1)
        dirs = ray / dist[:, None]
        gap = 2 * np.maximum(SHEET_DEPTH_TOL * dist, trunc)
        hit = caster.intersect(c[j] + dirs * gap[:, None], dirs)
        # A hit facing away from the camera is the inside of the face's own solid (its back wall,
        # seen by the views on the other side), not a surface the face hides: keep the face.
        front = (hit.face >= 0) & (np.einsum("ij,ij->i", hit.normal, dirs) < 0)
        behind = np.where(front, votes.support[np.maximum(hit.face, 0)], -1)
        renders[j] += 1
        better[j] += behind >= ratio * votes.support[idx[j]]
    out[idx] = 2 * better >= renders
    return out


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inv = np.unique(faces.reshape(-1), return_inverse=True)
    return vertices[used], inv.reshape(-1, 3).astype(np.int64)


def visible_faces(vertices: np.ndarray, faces: np.ndarray, cameras, *, margin_m: float) -> np.ndarray:
    """(F,) bool: faces some camera has in frame, sees from the front, and sees unoccluded.

    Marching cubes over a field whose empty cells read as zero density closes every solid with
    extra sheets where the occupied shell ends, and the untrained inside of a solid can cross the
    level again: those sheets face into the solid, or lie behind the visible surface, so no view
    sees them. Occlusion: the segment from the camera to the face centroid, stopped `margin_m`
    short (the face's own neighbours are no occluders), hits nothing. (Keeping only faces some
    pixel ray hits first was measured to drop distant faces smaller than a pixel's footprint.)
    """
    from ..rays import RayCaster

    keep = np.zeros(len(faces), bool)
    if len(faces) == 0:
        return keep
    caster = RayCaster(vertices, faces)
    tri = vertices[faces].astype(np.float64)
    c = tri.mean(1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    for cam in cameras:
        todo = np.flatnonzero(~keep)
        uv, z = cam.project(c[todo])
        o = cam.origin
        front = np.einsum("ij,ij->i", n[todo], o - c[todo]) > 0
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        cand = todo[front & inside]
        if len(cand) == 0:
            continue
        v = c[cand] - o
        dist = np.linalg.norm(v, axis=1)
        dirs = (v / dist[:, None]).astype(np.float32)
        blocked = caster.occluded(o.astype(np.float32), dirs, tmax=np.maximum(dist - margin_m, 0.0).astype(np.float32))
        keep[cand[~blocked]] = True
    return keep


def decimate(vertices: np.ndarray, faces: np.ndarray, *, max_faces: int,
             precluster_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation (Open3D) down to at most `max_faces` triangles; small meshes pass through.
    precluster_m: first merge the vertices within each cube of this side (Open3D's vertex
    clustering, their mean: linear time) when the mesh is over budget, so the quadric pass,
    one thread and the dearer part, starts from fewer faces (`ExtractConfig.precluster_voxels`)."""
    if len(faces) <= max_faces:
        return vertices, faces
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices.astype(np.float64)), o3d.utility.Vector3iVector(faces.astype(np.int32)))
    if precluster_m is not None:
        m = m.simplify_vertex_clustering(voxel_size=float(precluster_m), contraction=o3d.geometry.SimplificationContraction.Average)
        m.remove_degenerate_triangles()
    if len(m.triangles) > max_faces:
        m = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    m.remove_degenerate_triangles()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, np.float32), np.asarray(m.triangles, np.int64)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0).astype(np.float32)


@torch.no_grad()
def label_faces(field, vertices: np.ndarray, faces: np.ndarray, *, inset_m: float, chunk: int = 1 << 17) -> np.ndarray:
    """argmax of the semantic head at each face centroid, moved `inset_m` inside the surface.

    field: a RadianceField (called as field(points, dirs) -> FieldSamples; `field.aabb` is on the
    device to use); the same for `surface_points`.
    """
    if len(faces) == 0:
        return np.zeros(0, np.uint8)
    c = vertices[faces].mean(1) - inset_m * face_normals(vertices, faces)
    return query_field(field, c, -face_normals(vertices, faces), chunk, lambda s: s.logits.argmax(-1).to(torch.uint8)).numpy()


def query_field(field, points: np.ndarray, dirs: np.ndarray, chunk: int, pick) -> torch.Tensor:
    """`pick(field(points, dirs))` in chunks of `chunk` rays on the field's device -> a CPU tensor.

    points, dirs: (N, 3) float32 (dirs normalised here); pick maps the field's output to what is kept."""
    dev = field.aabb.device
    outs = []
    for s in range(0, len(points), chunk):
        p = torch.from_numpy(np.ascontiguousarray(points[s : s + chunk], np.float32)).to(dev)
        d = torch.from_numpy(np.ascontiguousarray(dirs[s : s + chunk], np.float32)).to(dev)
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        outs.append(pick(field(p, d)).cpu())
    return torch.cat(outs)


@torch.no_grad()
def surface_points(
    field, mesh: LabelledMesh, n: int, *, inset_m: float, seed: int = 0
) -> SurfacePoints:
    """n points on the mesh (area-uniform), normals of their faces, colour of the field seen
    head-on (view direction -normal, mean image embedding), labels of their faces."""
    if len(mesh.faces) == 0 or n == 0:
        z = np.zeros((0, 3), np.float32)
        return SurfacePoints(z, z, z, np.zeros(0, np.uint8))
    rng = np.random.default_rng(seed)
    tri = mesh.vertices[mesh.faces].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], -1)
    pts = np.einsum("nk,nkd->nd", bary, tri[f]).astype(np.float32)
    nrm = face_normals(mesh.vertices, mesh.faces)[f]
    rgb = query_field(field, pts - inset_m * nrm, -nrm, 1 << 17, lambda q: q.rgb).numpy()
    return SurfacePoints(pts, nrm, rgb.astype(np.float32), mesh.face_labels[f])


@torch.no_grad()
def level_from_renders(bundle: FieldBundle, cameras, *, n_rays: int = 16384, seed: int = 0) -> float | None:
    """Median density at the sample where each ray's transmittance first drops below 1/2, over
    random pixels of `cameras`; None when no ray gets that opaque."""
    from .pipeline import camera_rays, first_opaque, render_rays

    rng = np.random.default_rng(seed)
    per = max(1, n_rays // max(len(cameras), 1))
    os_, ds_ = [], []
    for cam in cameras:
        o, d, _ = camera_rays(cam, bundle.aabb.device)
        pick = torch.from_numpy(rng.choice(len(d), size=min(per, len(d)), replace=False)).to(bundle.aabb.device)
        os_.append(o[pick])
        ds_.append(d[pick])
    r = render_rays(bundle, torch.cat(os_), torch.cat(ds_))
    i = first_opaque(r, 0.5)
    return float(r.values.sigma[i].median()) if len(i) else None


@torch.no_grad()
def rendered_depths(bundle: FieldBundle, cameras, *, progress=None, exits: list | None = None):
    """z-depth (H, W) where each pixel's transmittance crosses 1/2 (`pipeline.median_depth`),
    inf where the field never gets that opaque (sky), for each camera, one at a time (a
    generator: the maps are fused as they come). progress: a tqdm-like bar advanced per view.
    exits: a list each view's (H, W) transmittance at the box exit is appended to (`outer_depths`)."""
    from .pipeline import camera_rays, render_median_depth

    was_training = bundle.field.training
    bundle.field.eval()  # no occupancy observations
    try:
        for cam in cameras:
            _, _, cos = camera_rays(cam)
            t = render_median_depth(bundle, cam, transmittance=exits is not None)
            if exits is not None:
                t, trans = t
                exits.append(trans)
            yield t * cos.numpy().reshape(t.shape)
            if progress is not None:
                progress.update(1)
    finally:
        bundle.field.train(was_training)


def spread_order(n: int) -> list[int]:
    """0 .. n-1 ordered so that every prefix is spread over the range (golden-ratio sequence):
    the views a time or count limit keeps are spread over the capture, not its first ones."""
    return [int(i) for i in np.argsort((np.arange(n) * 0.6180339887498949) % 1.0, kind="stable")]


def depth_cameras(cameras, max_pixels: int, *, views: int | None = None, resolution: tuple[int, int] | None = None) -> list:
    """The cameras to fuse: at most `views` of them (in `spread_order`, all when None), each
    within `resolution` (width, height; aspect kept) when given, then at one common downscale
    (same field of view) so that their pixels total at most `max_pixels`."""
    cameras = [cameras[i] for i in spread_order(len(cameras))][: len(cameras) if views is None else int(views)]
    if resolution is not None:
        w, h = int(resolution[0]), int(resolution[1])
        out = []
        for c in cameras:
            s = min(1.0, w / c.width, h / c.height)
            out.append(c if s >= 1.0 else c.resized(max(1, int(c.width * s)), max(1, int(c.height * s))))
        cameras = out
    total = sum(c.width * c.height for c in cameras)
    if total <= max_pixels:
        return list(cameras)
    s = math.sqrt(max_pixels / total)
    return [c.resized(max(1, int(c.width * s)), max(1, int(c.height * s))) for c in cameras]


def shrunk_to(camera, pixels: float, min_side_px: int):
    """`camera` rendered within `pixels` (aspect kept, never larger than it is), its shorter side
    not under `min_side_px` (nor under its own, when that is smaller): the view shrink's floor."""
    w, h = camera.width, camera.height
    s = math.sqrt(max(pixels, 0.0) / (w * h))
    floor = min_side_px / min(w, h)
    if s >= 1.0 or floor >= 1.0:
        return camera
    if s <= floor:  # the floor: the shorter side exactly min_side_px
        return camera.resized(*((min_side_px, max(1, round(h * floor))) if w <= h else (max(1, round(w * floor)), min_side_px)))
    return camera.resized(max(1, int(w * s)), max(1, int(h * s)))  # rounded down: within `pixels`


@dataclass(frozen=True)
class Fusion:
    """What `fuse_in_budget` did: the grid, the views fused (in order, at the size rendered) and
    where the time went."""

    grid: object  # geometry.tsdf.TsdfGrid
    cameras: list
    planned: int
    """Views the plan had before the time limit cut it."""
    depth_s: float
    """Seconds of depth renders."""
    fuse_s: float
    """Seconds of TSDF integration."""
    over_s: float
    """Seconds past `max_seconds`; 0 within it or without one."""
    forced: int
    """Views started although the rates said they would not fit, to reach `min_views`."""
    depths: list[np.ndarray]
    """The z-depth map (H, W) of each view fused, in order."""


def fuse_in_budget(bundle: FieldBundle, cameras, grid, max_seconds: float | None, bar=None, *, min_views: int = 1,
                   shrink: bool = False, min_side_px: int = 1, integrate=None, render=None, clock=None) -> Fusion:
    """Render each camera's depth (`rendered_depths`) and fuse it into `grid` (a TSDF, in place),
    in turn, within `max_seconds` for both: a view is not started when the rates measured on the
    views done so far (pixels a second of rendering, seconds a view of fusion, which visits every
    voxel whatever the view's size) say it would pass the limit, except that the first
    `min_views` always run. shrink: the views are rendered smaller (aspect kept, never larger
    than planned, not under `min_side_px` on the shorter side: `shrunk_to`) where that lets
    `min_views` fit the time left; a probe of the first view at the floor size then measures the
    render rate cheaply before any view is sized, and is not fused (the TSDF weighs every view
    alike: a 96-px depth averaged in with the sharp views blurs what it sees). `bar`'s total is
    the views that fit, so its ETA is the true one.
    integrate: (grid, camera, depth) -> None, default the TSDF's (`geometry.tsdf.integrate_view`);
    render: (bundle, camera) -> z-depth (H, W), default `rendered_depths`; clock: seconds, default
    `time.perf_counter` (tests give both a model of a machine's speed)."""
    import time

    from ..geometry.tsdf import integrate_view

    integrate = integrate_view if integrate is None else integrate
    render = (lambda b, c: next(rendered_depths(b, [c]))) if render is None else render
    clock = time.perf_counter if clock is None else clock
    plan = list(cameras)
    cams = list(plan)
    n_min = min(int(min_views), len(cams))
    timed = max_seconds is not None
    probe = timed and shrink and bool(cams)
    t0 = clock()
    depth_s = fuse_s = 0.0
    done_px, fused, forced, depths = 0, [], 0, []
    if probe:  # the render rate, measured on the first view at the floor size (its time counts)
        small = shrunk_to(plan[0], 0.0, min_side_px)
        t1 = clock()
        render(bundle, small)
        depth_s += clock() - t1
        done_px += small.width * small.height
    for k in range(len(cams)):
        if timed and (k or probe):
            left = max_seconds - (clock() - t0)
            px_rate = done_px / max(depth_s, 1e-9)
            per_view = fuse_s / k if k else 0.0
            if shrink and k < n_min:
                want = px_rate * max(left / (n_min - k) - per_view, 0.0)
                cams[k:] = [shrunk_to(c, want, min_side_px) for c in plan[k:]]
            fit, budget = k, left
            while fit < len(cams):
                cost = per_view + cams[fit].width * cams[fit].height / px_rate
                if cost > budget:
                    break
                budget -= cost
                fit += 1
            if k >= fit:
                forced += k < n_min
            fit = max(fit, n_min)
            if bar is not None and bar.total != fit:
                bar.total = fit
                bar.refresh()
            if k >= fit:
                break
        cam = cams[k]
        t1 = clock()
        depth = render(bundle, cam)
        t2 = clock()
        integrate(grid, cam, depth)
        depth_s += t2 - t1
        fuse_s += clock() - t2
        done_px += cam.width * cam.height
        fused.append(cam)
        depths.append(depth)
        if bar is not None:
            bar.update(1)
    over = max(0.0, depth_s + fuse_s - max_seconds) if timed else 0.0
    return Fusion(grid, fused, len(plan), depth_s, fuse_s, over, forced, depths)


def shell_start(bundle: FieldBundle, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """(R,) where rays (R, 3) start in the outer shell: their exit from the box, or their entry
    (at least the march's near distance) for rays that miss it."""
    from .render import ray_box, resolve_march

    near = resolve_march(bundle.march, bundle.aabb.cpu().numpy()).near_m
    t_near, t_far = ray_box(origins, dirs, bundle.aabb)
    t_near = t_near.clamp_min(near)
    return torch.where(t_far > t_near, t_far, t_near)


@torch.no_grad()
def outer_depths(bundle: FieldBundle, cameras, depths, exits, n_samples: int, *, widths: list | None = None,
                 max_distance: float = math.inf) -> list[np.ndarray]:
    """z-depth (H, W) of the outer shell (`outer.outer_median_depth`) at each view's pixels the
    box's field leaves transparent (inf in `depths`, seen through `exits`, the transmittance at
    the box exit), inf elsewhere, where the shell stays transparent too and where its crossing
    lies farther along the ray than `max_distance` (the field's units). widths: a list each
    view's (N,) lengths of the shell's training intervals (`OuterConfig.n_samples` even in
    disparity from the box exit: t^2 / (t_exit K)) at its crossings is appended to."""
    from .outer import outer_median_depth
    from .pipeline import camera_rays

    out = []
    for cam, z, trans in zip(cameras, depths, exits):
        o, d, cos = camera_rays(cam, bundle.aabb.device)
        sky = torch.from_numpy(~np.isfinite(np.asarray(z).reshape(-1))).to(o.device)
        zo = np.full(z.shape, np.inf, np.float32)
        idx = torch.nonzero(sky)[:, 0]
        if len(idx):
            oi, di = o[idx], d[idx]
            start = shell_start(bundle, oi, di)
            te = torch.from_numpy(np.asarray(trans, np.float32).reshape(-1)).to(o.device)[idx]
            t = outer_median_depth(bundle.outer, oi, di, bundle.field.view_code(di), start, te, n_samples=int(n_samples))
            t = torch.where(t <= max_distance, t, torch.full_like(t, math.inf))
            zo.reshape(-1)[idx.cpu().numpy()] = (t * cos[idx]).cpu().numpy()
            if widths is not None:
                ok = torch.isfinite(t)
                widths.append((t[ok] ** 2 / (start[ok].clamp_min(1e-6) * bundle.outer.config.n_samples)).cpu().numpy())
        out.append(zo)
    return out


def outer_box(aabb, cameras, depths, percentile: float) -> np.ndarray | None:
    """(2, 3): the box `aabb` and the [p, 100 - p] percentiles per axis of the world points the
    z-depths (inf: none) put along the cameras' rays; None where there are none."""
    pts = []
    for cam, z in zip(cameras, depths):
        o, d = cam.rays()
        d = d.reshape(-1, 3).astype(np.float64)
        z = np.asarray(z, np.float64).reshape(-1)
        ok = np.isfinite(z)
        if ok.any():
            pts.append(np.asarray(o, np.float64) + d[ok] * (z[ok] / (d[ok] @ cam.forward))[:, None])
    if not pts:
        return None
    pts = np.concatenate(pts)
    lo, hi = np.percentile(pts, [percentile, 100.0 - percentile], axis=0)
    aabb = np.asarray(aabb, np.float64).reshape(2, 3)
    return np.stack([np.minimum(lo, aabb[0]), np.maximum(hi, aabb[1])])


def _outer_surface(bundle: FieldBundle, config: ExtractConfig, cameras, voxel: float, *,
                   seconds_left: float | None = None, progress: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """The outer shell's surface outside the box: each fused view at `outer_depth_scale` of its
    size, the box's depth and exit transmittance rendered again there, the shell's depth where
    the box is transparent (`outer_depths`), fused into a grid over `outer_box` at
    `outer_resolution` (voxels at least `voxel`), meshed, the faces whose centre lies inside the
    box dropped (the box's own grid has that surface). seconds_left: what the extraction's
    budget (`max_seconds`) leaves after the box's fusion: the views are taken in turn while the
    rate measured on those before says the next one fits (at least `outer_min_views` of them),
    the rest skipped with a warning; None: every view. progress: a bar per view."""
    import time

    from tqdm import tqdm

    from ..geometry.tsdf import empty_grid, integrate_view, tsdf_mesh

    t0 = time.perf_counter()
    sc = float(config.outer_depth_scale)
    cams = [c if sc >= 1.0 else c.resized(max(1, round(c.width * sc)), max(1, round(c.height * sc))) for c in cameras]
    aabb = bundle.aabb.cpu().numpy().reshape(2, 3).astype(np.float64)
    far = float(config.outer_max_distance) * float((aabb[1] - aabb[0]).max())
    widths: list = []
    zs: list = []
    with tqdm(total=len(cams), desc="extract: shell", unit="view", disable=not progress, dynamic_ncols=True) as bar:
        for cam in cams:
            spent = time.perf_counter() - t0
            if (seconds_left is not None and len(zs) >= int(config.outer_min_views)
                    and spent + spent / len(zs) > seconds_left):
                break
            exits: list = []
            inner = list(rendered_depths(bundle, [cam], exits=exits))
            zs += outer_depths(bundle, [cam], inner, exits, config.outer_samples, widths=widths, max_distance=far)
            bar.update(1)
    cams = cams[: len(zs)]
    t1 = time.perf_counter()
    box = outer_box(aabb, cams, zs, config.outer_box_percentile)
    stats = {"outer_pixels": int(sum(np.isfinite(z).sum() for z in zs)), "seconds_outer_depth": round(t1 - t0, 3),
             "outer_views": len(zs), "outer_views_planned": len(cameras)}
    if len(zs) < len(cameras):
        stats["outer_warning"] = (f"extraction: the shell's surface from {len(zs)} of the {len(cameras)} fused views: "
                                  f"the rest did not fit the {config.max_seconds:.1f} s budget (--extract-seconds)")
    if box is None:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), stats
    ov = max(float((box[1] - box[0]).max()) / int(config.outer_resolution), voxel)
    width = float(np.median(np.concatenate(widths)))
    grid = empty_grid(box, ov, max(config.trunc_voxels * ov, config.outer_trunc_intervals * width))
    for cam, z in zip(cams, zs):
        integrate_view(grid, cam, z)
    grid.weight[grid.weight < config.outer_min_views] = 0.0  # seen by fewer views: unobserved
    v, f = tsdf_mesh(grid)
    if len(f):
        v, f = _compact(v, f[~inside_box(v, f, aabb)])
    stats.update(outer_box=box.round(4).tolist(), outer_voxel_m=ov, outer_trunc_m=grid.trunc_m,
                 outer_interval_m=round(width, 5), outer_grid=list(grid.values.shape),
                 outer_faces_mc=len(f), seconds_outer_fuse=round(time.perf_counter() - t1, 3))
    return v, f, stats


def inside_box(vertices: np.ndarray, faces: np.ndarray, aabb) -> np.ndarray:
    """(F,) bool: faces whose centre lies inside the box `aabb` (2, 3)."""
    aabb = np.asarray(aabb, np.float64).reshape(2, 3)
    c = vertices[faces].mean(1)
    return np.all((c >= aabb[0]) & (c <= aabb[1]), axis=1)


def _density_surface(bundle: FieldBundle, config: ExtractConfig, cameras, progress: bool = False) -> tuple[np.ndarray, np.ndarray, dict, None, None]:
    grid = density_grid(
        bundle.field.density,
        bundle.aabb.cpu().numpy(),
        max_resolution=config.max_resolution,
        occupied=bundle.occupancy.occupied,
        device=bundle.aabb.device,
    )
    level = config.level_per_m
    if level is None and cameras is not None:
        level = level_from_renders(bundle, cameras)
    if level is None:
        level = math.log(2.0) / grid.voxel_m
    v, f = marching_cubes_mesh(grid, level)
    stats = {"method": "density", "voxel_m": grid.voxel_m, "level_per_m": level, "grid": list(grid.values.shape), "faces_mc": len(f)}
    if cameras is not None and len(f):
        v, f = _compact(v, f[visible_faces(v, f, cameras, margin_m=grid.voxel_m)])
        stats["faces_visible"] = len(f)
    return v, f, stats, None, None


def mesh_resolution(bundle: FieldBundle, config: ExtractConfig) -> int:
    """Voxels along the box's longest side: `max_resolution`, and at most `field_oversample` per
    cell of an explicit field's own grid (`voxel.VoxelField.shape`): finer voxels only mesh the
    trilinear field's facets, with millions of faces to clean and decimate."""
    shape = getattr(bundle.field, "shape", None)
    if shape is None or config.field_oversample is None:
        return int(config.max_resolution)
    return int(max(8, min(config.max_resolution, round(config.field_oversample * (max(shape) - 1)))))


def _tsdf_surface(bundle: FieldBundle, config: ExtractConfig, cameras, progress: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, dict, FaceVotes | None, tuple[np.ndarray, np.ndarray] | None]:
    """The box's surface (vertices, faces), the stats, the floater votes and the outer shell's
    surface outside the box (`_outer_surface`; None without `outer_samples` or a shell)."""
    import time

    from tqdm import tqdm

    from ..geometry.tsdf import empty_grid, tsdf_mesh

    if not cameras:
        raise ConfigError("extract.method: 'tsdf' fuses the depth rendered at the training views, and none were given")
    aabb = bundle.aabb.cpu().numpy()
    voxel = float((aabb[1] - aabb[0]).max()) / mesh_resolution(bundle, config)
    cams = depth_cameras(cameras, config.depth_pixels, views=config.views, resolution=config.resolution)
    grid = empty_grid(aabb, voxel, config.trunc_voxels * voxel)
    with tqdm(total=len(cams), desc="extract: depth", unit="view", disable=not progress, dynamic_ncols=True) as bar:
        fusion = fuse_in_budget(bundle, cams, grid, config.max_seconds, bar, min_views=config.min_views,
                                shrink=config.resolution is None, min_side_px=config.min_side_px)
    t0 = time.perf_counter()
    v, f = tsdf_mesh(grid)
    fused = fusion.cameras
    # No `visible_faces` here: on the street it dropped faces the views do see at grazing angles
    # (the occlusion ray grazes the surface's own relief) and tripled the holes.
    stats = {"method": "tsdf", "voxel_m": voxel, "trunc_m": grid.trunc_m, "grid": list(grid.values.shape),
             "depth_size": [fused[-1].width, fused[-1].height], "depth_sizes": [[c.width, c.height] for c in fused],
             "views_fused": len(fused), "views_planned": len(cams), "voxels_observed": int((grid.weight > 0).sum()),
             "faces_mc": len(f), "seconds_depth": round(fusion.depth_s, 3), "seconds_fuse": round(fusion.fuse_s, 3),
             "seconds_mc": round(time.perf_counter() - t0, 3)}
    if fusion.over_s > 0:
        why = (f"{fusion.forced} of the {len(fused)} views only to reach extract.min_views ({config.min_views}; "
               f"rendered at {fused[-1].width}x{fused[-1].height})" if fusion.forced else
               f"{len(fused)} views, the last one slower than the rates measured before it")
        stats["warnings"] = [f"extraction: the depth renders and fusion took {fusion.over_s:.1f} s past their "
                             f"{config.max_seconds:.1f} s (--extract-seconds): {why}"]
    stats["views_forced"] = fusion.forced
    if config.sheet_support_share is not None and len(f):
        t1 = time.perf_counter()
        sv = sheet_votes(v, f, fused, fusion.depths, grid.trunc_m)
        sheets = near_sheets(sv, len(fused), config.sheet_support_share, config.sheet_near_share)
        n_candidates = int(sheets.sum())
        if config.sheet_behind_ratio is not None:
            sheets = sheets_behind(v, f, sv, sheets, fused, fusion.depths, grid.trunc_m, config.sheet_behind_ratio)
        stats["sheet_rule"] = {"support_share": config.sheet_support_share, "near_share": config.sheet_near_share,
                               "behind_ratio": config.sheet_behind_ratio, "median_depth": sv.median_depth,
                               "views": len(fused), "candidates": n_candidates}
        stats["sheet_faces_removed"] = int(sheets.sum())
        if sheets.mean() > SHEET_WARN_SHARE:
            stats.setdefault("warnings", []).append(
                f"extraction: the sheet cut (--extract-sheet-support {config.sheet_support_share}) removed "
                f"{sheets.mean():.1%} of the {len(f)} marching-cubes faces (more than {SHEET_WARN_SHARE:.0%}): "
                f"the field may be badly trained, or the share too high for the capture")
        v, f = _compact(v, f[~sheets])
        stats["seconds_sheets"] = round(time.perf_counter() - t1, 3)
    votes = None
    if config.floater_vote_voxels is not None:
        t1 = time.perf_counter()
        votes = depth_votes(v, f, fused, fusion.depths, config.floater_vote_voxels * voxel)
        stats["seconds_votes"] = round(time.perf_counter() - t1, 3)
    outer = None
    if config.outer_samples is not None and bundle.has_shell:
        left = None if config.max_seconds is None else config.max_seconds - fusion.depth_s - fusion.fuse_s
        ov, of, ostats = _outer_surface(bundle, config, fused, voxel, seconds_left=left, progress=progress)
        warning = ostats.pop("outer_warning", None)
        if warning is not None:
            stats["warnings"] = stats.get("warnings", []) + [warning]
        stats.update(ostats)
        outer = (ov, of)
    return v, f, stats, votes, outer


def metres_per_unit_of(vertices: np.ndarray, faces: np.ndarray, cameras, *, seed: int = 0) -> tuple[float, str, bool]:
    """The field's unit in metres as the scene frame estimates it from the run's cameras and a
    surface (`geometry.scene_frame.estimate_scene_frame`: camera height above the floor below
    them, else distance to what they look at), before its cleaning: what turns a floater area in
    square metres into the field's units. From the mesh alone: the load-time frame of a COLMAP run
    takes its ground and kind from the capture's own points too (`field_scene.run_seen_support`), so
    the scales can differ (the bible: 0.104 here, 0.052 at load); both are assumed there, and an
    assumed scale leaves the area rule to the share alone (`floater_area`), so nothing changes. -> (metres per unit, how, whether it is assumed:
    `scene_frame.ASSUMED_SCALES`). 1 (assumed, and why) where the cameras cannot say (no
    surface, no cameras, poses that fix no up)."""
    from ..geometry.scene_frame import ASSUMED_SCALES, FRAME_SAMPLES, estimate_scene_frame, surface_samples
    from ..rays import RayCaster

    if not cameras or len(faces) == 0:
        return 1.0, "assumed: 1 unit = 1 m (no surface or no cameras to estimate the scale from)", True
    pts, normals, _ = surface_samples(vertices, faces, FRAME_SAMPLES, np.random.default_rng([int(seed), 0x5CA1E]))
    caster = RayCaster(np.asarray(vertices, np.float32), np.asarray(faces, np.int64))
    try:
        frame = estimate_scene_frame(pts, normals, cameras_c2w=np.array([c.c2w for c in cameras]), caster=caster,
                                     seed=seed)
    except ConfigError as e:
        return 1.0, f"assumed: 1 unit = 1 m ({e})", True
    return float(frame.scale), f"{frame.scale_est.method}: {frame.scale_est.note}", frame.scale_est.method in ASSUMED_SCALES


def floater_area(config: ExtractConfig, area: float, metres_per_unit: float, *, assumed: bool) -> tuple[float, str]:
    """(the least area a part keeps, in the field's square units; the rule) for a mesh of `area`:
    `min_component_area_m2` in the field's units and `min_component_share` of the mesh, the
    smaller, where the scale is given or measured; the share alone where it is assumed, since
    square metres through a guessed scale are no measure (cameras 50 m up, taken as 1.6 m, made
    0.5 m^2 a threshold of 488 real m^2)."""
    share = config.min_component_share * area
    if assumed:
        return share, f"share: {config.min_component_share:g} of the mesh (the scale is assumed)"
    metric = config.min_component_area_m2 / metres_per_unit**2
    if metric <= share:
        return metric, f"area: {config.min_component_area_m2:g} m^2 (under {config.min_component_share:g} of the mesh)"
    return share, f"share: {config.min_component_share:g} of the mesh (under {config.min_component_area_m2:g} m^2)"


def extract_mesh(bundle: FieldBundle, config: ExtractConfig = ExtractConfig(), *, cameras=None, progress: bool = False,
                 metres_per_unit: float | None = 1.0, semantics: bool = True) -> tuple[LabelledMesh, dict]:
    """The labelled, cleaned, decimated mesh of a field, and counts and seconds of each step for
    the log (`stats['warnings']`: lines to show the user).

    cameras: the training views. 'tsdf' fuses the depth rendered at them; 'density' uses them, when
    given, to calibrate the iso-level (`level_from_renders`) and to remove the faces none of them
    sees (`visible_faces`). metres_per_unit: the field's unit in metres (the scene's scale), which
    turns `min_component_area_m2` into the field's units; None: estimated from the cameras and
    the surface before cleaning (`metres_per_unit_of`), as the scene frame will be.
    semantics: whether the field's semantic head was trained on labels (`train.run_has_semantics`).
    Without them its argmax is noise: no face is dropped as sky (`drop_sky_faces`) and every face
    is `UNLABELLED_FACE`. On the quiet 15-minute fox (no labels) the untrained head called 3.2-3.4 %
    of the faces sky, scattered over the fur and the wall. Bench row field-mesh (4 training views
    at 135x240, the mesh of runs/fox15q_new: 16 fused views at 96x171), the same mesh with and
    without those faces: the share of field-opaque pixels the mesh misses 5.65 % kept vs 6.95 %
    dropped, the share > 5 voxels off 25.58 % vs 26.72 % (the speckles of sky through the chest).
    The holes in the fur are not closed by this: most of that 26 % is surface in front of or
    behind the field's depth, not missing (the fur-holes target is not met).
    """
    import time

    if metres_per_unit is not None:
        check_positive("extract: metres_per_unit", metres_per_unit)
    surface = _tsdf_surface if config.method == "tsdf" else _density_surface
    v, f, stats, votes, outer = surface(bundle, config, cameras, progress)
    t0 = time.perf_counter()
    how, assumed = "given", False
    if metres_per_unit is None:
        metres_per_unit, how, assumed = metres_per_unit_of(v, f, cameras)
    stats["metres_per_unit"] = {"value": metres_per_unit, "how": how, "assumed": assumed}
    from ..geometry.sampling import face_areas

    area0 = float(face_areas(v, f).sum())
    min_area, rule = floater_area(config, area0, metres_per_unit, assumed=assumed)
    stats["min_component_area"] = min_area  # the field's square units
    stats["min_component_rule"] = rule

    def warn_if_stopped(clean: Cleaned, area: float, removed: float, when: str) -> None:
        if clean.kept_small_share > 0:
            stats.setdefault("warnings", []).append(
                f"extraction: cleaning{when} stopped after removing {removed:.1%} of the mesh's area (at most "
                f"{config.max_floater_share:.0%}, max_floater_share) and kept {clean.kept_small_share * area / area0:.1%} "
                f"of it in parts under {min_area:.3g} square units ({rule}): the field may be badly trained, or the "
                f"threshold wrong for the scene")

    clean = remove_floaters(v, f, min_area=min_area, max_share=config.max_floater_share, votes=votes)
    v, f = clean.vertices, clean.faces
    stats["faces_clean"] = len(f)
    stats["floater_share_removed"] = round(clean.removed_share, 4)
    warn_if_stopped(clean, area0, clean.removed_share, "")
    inset = 0.5 * stats["voxel_m"]
    if config.drop_sky_faces and semantics and len(f):
        labels = label_faces(bundle.field, v, f, inset_m=inset)
        v, f = _compact(v, f[labels != SKY])
        # parts cut off by the sky: cleaned again, within what is left of the bound on the whole,
        # with the same votes (else the parts the views see, kept above, go by size alone here)
        left_votes = None if votes is None else FaceVotes(*(np.asarray(x)[clean.kept][labels != SKY] for x in votes))
        area = float(face_areas(v, f).sum())
        left = max(config.max_floater_share * area0 - clean.removed_share * area0, 0.0)
        again = remove_floaters(v, f, min_area=min_area, max_share=min(left / max(area, 1e-300), 1.0), votes=left_votes)
        v, f = again.vertices, again.faces
        stats["faces_no_sky"] = len(f)
        removed = again.removed_share * area / max(area0, 1e-300)  # a share of the mesh before cleaning
        stats["floater_share_removed_after_sky"] = round(removed, 4)
        warn_if_stopped(again, area, clean.removed_share + removed, " after the sky faces")
    if outer is not None and len(outer[1]):
        # the shell's surface: cleaned by size alone against its own area (no votes: the views'
        # depth there is the shell's), then one mesh with the box's
        oarea = float(face_areas(*outer).sum())
        oclean = remove_floaters(*outer, min_area=config.min_component_share * oarea, max_share=config.max_floater_share)
        stats["outer_faces_clean"] = len(oclean.faces)
        stats["outer_share_removed"] = round(oclean.removed_share, 4)
        f = np.concatenate([f, oclean.faces + len(v)])
        v = np.concatenate([np.asarray(v, np.float32), np.asarray(oclean.vertices, np.float32)])
    t1 = time.perf_counter()
    v, f = decimate(v, f, max_faces=config.max_faces,
                    precluster_m=None if config.precluster_voxels is None else config.precluster_voxels * stats["voxel_m"])
    stats["faces"] = len(f)
    t2 = time.perf_counter()
    labels = (label_faces(bundle.field, v, f, inset_m=inset) if semantics else np.full(len(f), UNLABELLED_FACE, np.uint8))
    if outer is not None and semantics and len(f):  # the box's semantic head says nothing outside the box
        labels[~inside_box(v, f, bundle.aabb.cpu().numpy())] = UNLABELLED_FACE
    stats["labels"] = "the semantic head" if semantics else "none trained: every face unlabelled (building), no sky dropped"
    stats.update(seconds_clean=round(t1 - t0, 3), seconds_decimate=round(t2 - t1, 3),
                 seconds_label=round(time.perf_counter() - t2, 3))
    return LabelledMesh(v, f, labels), stats
