"""Snow cover: metaball snow where the falling snow reaches, with ClimateNeRF's snow shading.

ClimateNeRF supp. §1.2-1.3 (Eq. 17-22), with Embree answering visibility exactly instead of a
trained network; on a scene reconstructed as a field, the field itself answers where its
extracted mesh would mislead (`fall_test`, `exposure_from`: the mesh's fur is a stack of sheets). `Snow.prepare` builds the cover once (`snow_cover.build_cover`): its mesh joins
the ray caster as `ExtraGeometry` labelled `snow`, so primary, shadow and reflected rays all see
it. Beyond the distance where the cover's depth spans under a pixel (`far_m`), the same weights
(slope x fall visibility, one ray) paint snow onto the scene's surfaces instead. A colour-only
Reinhard transfer toward a winter style restyles what is not snow.

Depth. `depth_m` is the height of the cover above open, flat, fully exposed ground. It sets
tau_snow = pi R_0^2 / (4 s_0^2) (1 - depth^2 / R_0^2)^4 (`physics.metaballs.tau_for_depth`,
R_0 = metaball_size_m, s_0 = R_0 / 1.75 the largest nest's column). Surfaces carried by nest k
(radius R_0 q^k) get depth_m q^k; partly sheltered or sloped ones less, by their weight.
`depth_m = 0` is no snow at all: the frame is exactly the scene's (no restyle either).

Why a mesh. Measured on the demo street (`geoweather bench --only snow`, 2 cores): against dense
volume marching of the same density (4 mm steps), the sparse marching-cubes cover puts 0.7 % of
pixels on the other side of snow / no snow, with a median 1.7 mm (95 %: 11 mm) error along the
normal, for ~2 s of marching cubes once and Embree's usual cost per frame; sphere tracing the
density is exact but takes ~14 s a frame (the Lipschitz bound of ~40 overlapping balls forces
centimetre steps), and it would hide the snow from shadow and reflection rays, which the mesh,
inside the ray caster, gets for free.
"""
from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from ...config import (ConfigError, check_color, check_export_path, check_finite, check_positive, check_range, check_vector,
                      set_frozen)
from ...conventions import LABELS
from ...geometry.interpolation import VertexInterpolator
from ...geometry.sampling import RADIUS_PER_CELL, W_MIN
from ...physics.color_transfer import PRESETS, LabStats, transfer
from ...physics.metaballs import SLOPE_SHARPNESS, flat_layer_field, slope_weight
from ...physics.snow_shading import greyscale, snow_radiance, snow_albedo
from ...rays import Hits, spawn_ray
from ...cameras import Camera
from ...contracts import RayQueries, SceneView
from ..base import NO_SURFACE_TO_SIZE, ExtraGeometry, FrameContext, WeatherConfig, WeatherLayer, assumed_view_distance, register
from ._snow_kernels import interpolate_corners_kernel, scale_rows_by_face
from .snow_cover import (SnowCover, build_cover, cell_phase, exposure_normals, fall_clearance, fall_direction, fall_visibility,
                         evidence_note, exposure_record, field_fall, sky_tint, surface_roughness)

SNOW = LABELS["snow"]
NOT_RESTYLED = (LABELS["snow"], LABELS["water"], LABELS["sky"])
MAX_DEPTH_PER_RADIUS = 0.8
"""depth_m <= 0.8 metaball_size_m: the cover cannot be thicker than its largest balls reach."""
RATIO_EPS = 1e-3
"""Restyle scales radiance by (T(a) + eps) / (a + eps): black albedo keeps its (zero) light."""
PAINT_RAMP = 4.0
"""Painted snow goes from none to full over the first quarter of weights above the cover's."""
STYLE_SAMPLES = 20000
FALL_CLEARANCE_VOXELS = 1.5
"""`Snow.fall_clearance_voxels`: see there (the knee measured on the fox)."""
DEFAULT_DEPTH_M = 0.15
"""Snow depth of a config that gives none, on a scene whose metres are known (a given or
measured scale, the built-in scenes)."""
DEFAULT_METABALL_M = 0.5
"""Largest metaball radius of a config that gives none, on a scene whose metres are known."""
METABALL_VIEW_DISTANCES = 0.0375
"""... and on a scene whose metres rest on an assumption (`Scene.scale_is_assumed`), this many
times the distance its cameras see it from (`Scene.view_distance_m`), the depth in the known
defaults' ratio (0.3 of it): the street's 0.5 m at its 13.4 m view distance. Fixed metres on the
fox (its cameras ~1 m from a head of ~0.4 m at an assumed scale) made a few balls as big as the
head, grey-black lumps shaded from below."""


@dataclass(frozen=True)
class SnowSizes:
    """What `Snow.scene_sizes` chose for one scene."""

    depth_m: float
    """Snow depth on open flat ground, metres."""
    radius_m: float
    """Radius of the largest metaballs, metres."""
    how: str
    """How they were chosen, for describe() and the geoweather: line."""


@register
@dataclass(frozen=True)
class Snow(WeatherConfig):
    """Snow cover: metaballs where falling snow lands, ClimateNeRF's shading, a winter restyle."""

    name: ClassVar[str] = "snow"

    depth_m: float | None = None
    """Snow depth on open flat ground, metres (0: no snow). At most 0.8 x metaball_size_m: checked
    at construction when both are given, else at prepare (`scene_sizes`: whether a missing one is
    a metric default or chosen for an assumed scale depends on the scene). None:
    the scene chooses, in `prepare` (`scene_sizes`): 0.15 m (`DEFAULT_DEPTH_M`), or on a scene
    whose scale is assumed 0.3 of the metaball size chosen for it, raised on an extracted mesh
    to `min_depth_roughness` x its roughness (the balls with it)."""
    max_slope_deg: float = 50.0
    """theta0: surfaces steeper than this get (almost) no snow (sigmoid of supp. §1.3)."""
    exposure_smoothing: int | None = None
    """Passes of 1-ring averaging of the normals that decide where snow lies, by slope and fall
    visibility, in the cover and the painting (`snow_cover.exposure_normals`,
    `geometry.normals.smooth_face_normals`; each pass reaches one more ring of the mesh). None:
    `EXTRACTED_EXPOSURE_PASSES` on a mesh extracted from a field (its appearance says
    `extracted_surface`: its facets turn at the voxel scale, so faces of a vertical wall face up),
    0 on an authored mesh (the built-in street: each face's own normal, as before). 0: each face's
    own normal."""
    exposure_sigma_radii: float | None = None
    """Where set, the mesh's normals that decide where snow lies are summed over space, not along
    the mesh: each face's from the area-weighted normals of every face within reach, weighted by a
    Gaussian of this many largest-metaball radii (`geometry.normals.metric_face_normals`), in
    place of `exposure_smoothing`'s rings (give one of the two). What it answers: the fox's wall
    snow (roof test) came from balls on thin flaps of its extracted mesh standing 2-6 cm off the
    wall with air behind them, fused to it at their edges (/work/s18/snow/wallballs.py; the review's
    /work/s18/reviews/snow/sheet.py), whose ring-smoothed tops face up; summed over space the wall
    behind and the flap's back face outvote its top. This is not "what lies under a ball": the
    sum also counts surfaces that hold no snow, so it has costs, each a test:
    - a ledge about one ball deep loses its top (the wall above it and its underside outvote it):
      the share of a 5 cm ledge's top facing up (balls 5.46 cm, review snow-6) is 0.85 / 0.80 at
      0.5 when 6 / 15 cm thick, 0.00 at 0.75 and 1.0; a 2 cm thick one 0.00 at every value; a 10
      cm ledge 0.28 (2 cm) / 1.00 (6 cm) at 0.5, 0.00 (2 and 6 cm) / 0.59 (15 cm) at 1.0 (strict xfail
      `test_a_ledge_one_ball_deep_keeps_its_top_facing_up`; the plaque's upper edge is of that
      kind, not measured in frames);
    - a thin upright piece (a fin 0.5-4 cm thick, an ear) turns 12-25 % of its vertical sides up
      at 0.5, 19-20 % at 1.0 (its two sides cancel, its rim wins; review snow-3; strict xfail
      `test_a_thin_upright_fins_vertical_sides_stay_vertical`: 27 / 28 % of a 1 cm fin's sides); on
      the roof box's frames the roof slab's vertical front edge takes snow at 1.0, truth included;
    - the flap itself is borderline at 0.5 (0.06-0.62 of its top up with the ball size and the
      fast path's cells), none at 0.75 or 1.0 (`test_a_flap_standing_off_a_wall...`).
    - on the fox it strips the ear that points right from the head top in views 37 / 39 (review
      snow-7; snow pixels in y 150-280, x >= 210 of 270 x 480: mesh test 914 / 571, roof test 749 /
      552, roof test + 1.0 **0 / 0**; at 135 x 240 over three seeds 0 at 1.0, 84-101 / 50-86 at 0.5,
      against 175-214 / 88-139): the head-top rectangle's figures below leave that ear out.
    So no value both clears the fox's wall and keeps ledges and ears: opt-in, no value recommended.
    Measured with the roof test (`fall_evidence`) on the fox, frames at 135 x 240, seeds 0 / 1 / 2
    (/work/s18/snow/foxsnow18.py, wall18.py): wall pixels (clear hit within 3 cm of its plane) with
    snow in views 37 / 39 1.2-1.8 / 1.6-2.4 % with the rings, 0.05-0.19 / 0.64-1.25 % at 0.5,
    0.00-0.14 / 0.16-0.36 % at 1.0 (the 3-10 cm band, where the flaps' own hits lie, with the plaque
    and the picture frame in it unmasked: 2.8-3.9 / 2.8-3.8, 0.7-1.3 / 1.2-1.7, 0.4-0.9 / 0.8-1.2 %;
    at 270 x 480, seed 0, 1.0: wall 0.02 / 0.42 %, band 0.85 / 1.09 %, 2-4x the mesh test's band
    0.41 / 0.28 %, the roof test's 2.95 / 3.08 %); head-top rectangle 14-15 / 3.5, 12-16 / 4-6, 9-11 / 5-7 %
    (mesh test 9.9 / 0.0, at 1.0 4.3 / 0.0). The street's and the roof box's straight-up harness
    (/work/s18/snow/expo.py) keep their bars; their roofs' front edges get whiter in frames.
    Costs 6-14 s a prepare on 300 k faces at `exposure_cells_per_sigma` 1. None: the rings."""
    exposure_cells_per_sigma: float = 1.0
    """The fast path's cells per Gaussian sigma of `exposure_sigma_radii`
    (`metric_face_normals`' cell_per_sigma; its converged reference sums every face at its own
    centroid). On the fox's faces at 0.5 radii the angle to the reference is p50 / p90 2.9 / 7.4
    deg at 1 and 1.1 / 2.9 at 2, and 0.93 / 0.27 % of faces flip their slope test, at 12 / 71 s
    (review snow-4, loaded). 0.5..4: under 0.5 cells miss faces and fall back to the rings (a
    quarter of a crumpled wall's at 0.25), and the time grows about as its cube (9.9 s at 4 on
    11 k faces; final read B4). On a voxel-grid field under `exposure_from` "auto" the field's
    normals win wherever they lie in these normals' hemisphere, so the Gaussian only fills in where
    the field is flat or turned (the manifest's `exposure.field_normals`; final read B3)."""
    exposure_from: str = "auto"
    """Which way the surfaces face where snow decides to lie (slope weight, the balls' normals,
    the painting). "auto": on a scene reconstructed as a voxel-grid field, the field ("field"),
    else the mesh ("mesh"). "mesh": the faces' normals, smoothed by `exposure_smoothing`.
    "field": -grad of the field's density blurred by a Gaussian of `field_normal_radii` x the
    largest metaball radius (`FieldAppearance.smoothed_normals`), at each face's centroid; where
    that is flat or out of the hemisphere of the face's smoothed mesh normal (the one "mesh"
    uses: a downward sheet under the fur's top, a floater), the mesh's (24.5 % of the fox's
    faces). Measured on /work/s10/fox/fox_final10 (the reviewer's /tmp/rev_q.py, rerun on this
    code): visible top third of the head and ears, n.up quartiles, view 37 mesh -0.19 / -0.01 /
    0.14, field -0.26 / 0.08 / 0.37; view 39 -0.14 / 0.00 / 0.18 and -0.19 / 0.14 / 0.57. Faces
    with slope weight > 0.5: the wall (within 3 cm of its fitted plane) 9.5 % mesh, 11.6 %
    field; fox and plaque 17.1 and 16.8 %: the gain is on the head's top only, and the wall
    gains too. Area with snow (with the field's fall test; /work/s11/snow/m3.py), fox and plaque
    / top third / wall: mesh normals 4.0 / 9.3 / 1.0 %, field normals 5.3 / 13.2 / 1.0 %."""
    underside_shading: str = "auto"
    """How the cover is shaded where it hangs below the surface its balls lie on (their
    kernel-weighted height under 0: balls at a thin piece's edge, a floater, an ear's rim, whose
    iso-surface closes under the support where no object hides it). "cover": by the cover's own
    normal there, facing down: Eq. 22's wrap is 0 away from a high sun and multiplies the sky
    light too, so it reads black (the fox's dark snow specks: of view 0's snow pixels under 0.25
    luminance, 2 in 3 were cover seen from below, n.up median -0.7, wrap 0; /work/s11/snowfix/
    darkwhy.py). "support": by the nearest ball's normal (the surface's: the snow it belongs
    to). "auto": "support" on a reconstruct run (a trained field's scene), "cover" on any other
    (the built-in street and splat scenes: unchanged; splats' fused proxies may well want it
    too, not measured). Snow pixels under 0.25 luminance (sRGB) on the fox, views 0 /
    21 / 37 / 39 at 360 x 640: "cover" 319 / 325 / 220 / 169, "support" 40 / 34 / 23 / 20 of the
    same 1987 / 1214 / 12002 / 16260 snow pixels (/work/s11/snowfix/dark.py; before the field's
    normals and fall test 100 / 80 / 79 / 71 of 1141 / 413 / 10288 / 15211)."""
    field_normal_radii: float = 0.5
    """The Gaussian's standard deviation of `exposure_from` "field", in largest-metaball radii
    (the scale the cover's balls lay snow at)."""
    wind_mps: tuple[float, float] = (0.0, 0.0)
    """Horizontal wind (x, y) in m/s; tilts the fall direction by atan(wind / fall speed)."""
    fall_speed_mps: float = 1.0
    """Terminal fall speed of snowflakes (about 1 m/s)."""
    fall_dir: tuple[float, float, float] | None = None
    """Direction snow falls along (any length, must point down); overrides wind and fall speed."""
    metaball_size_m: float | None = None
    """Radius R_0 of the largest metaballs, metres (flat open ground). None: the scene chooses, in
    `prepare` (`scene_sizes`): 0.5 m (`DEFAULT_METABALL_M`), or on a scene whose scale is assumed
    `METABALL_VIEW_DISTANCES` x its view distance; never under depth_m / 0.8."""
    nests: int = 3
    """N_n: nests of metaballs, radii R_0, R_0 q, R_0 q^2, ... (small ones on thin structures)."""
    nest_ratio: float = 0.5
    """q, the ratio of successive nests' radii."""
    c0: float = 2.0
    """Eq. 19 albedo (c + c0) / (1 + c0): how little the surface's greyscale c shows through."""
    beta_s: float = 0.75
    """Eq. 19 shadow term beta_s V_s + V_s0: the sunlit part."""
    v_s0: float = 0.35
    """Eq. 19 shadow term: the part that remains in shadow (sky light)."""
    gamma: float = 0.4
    """Eq. 22 wrap lighting (n.n_l + gamma) / (1 + gamma): light wrapping past the terminator."""
    color: tuple[float, float, float] = (0.93, 0.95, 0.98)
    """Linear RGB of the snow."""
    style: str = "winter"
    """Winter restyle target: a preset (winter) or the path of a style image."""
    style_strength: float = 0.5
    """0: scene colours unchanged; 1: full colour-statistics transfer to the style."""
    visibility_rays: int = 8
    """k: occlusion rays per sample toward the falling snow (jittered in a cone)."""
    visibility_cone_deg: float = 5.0
    """Half-angle of that cone: flakes flutter, so shelter edges are soft."""
    fall_clearance_m: float | None = None
    """The mesh test's (`fall_test`) rays (and the painting's) start this far from the surface, along their direction: an
    occluder closer than that lies inside the snow's own depth, buried by the layer, and is no roof
    to a flake landing on it. None: on a mesh extracted from a field, whose fur and disagreeing
    views leave sheets a few voxels above a surface, `fall_clearance_voxels` of its extraction
    voxel, at most the snow's depth (`depth_m`, as the scene chose it); 0 on an authored mesh (the
    exact test, as before: the built-in street unchanged). 0: the exact test. It was the snow's
    depth alone: on a mesh extracted at 2 cm voxels a ledge 10 cm above the ground roofed nothing
    at 15 cm of snow (now 3 cm). On a street extracted at the usual 0.22 m voxels the cap, the
    depth (0.15 m), still decides: the same as before, an occluder under 15 cm up ignored, which
    is below one voxel of that mesh (not measured on a reconstructed street: none was at hand). Measured on the quiet 15-minute fox (42 views fused; up-facing faces with
    fall visibility >= 0.5, 16 rays): off the wall 15.7 % exact, 21.2 % at its 1.1 cm depth,
    26.6 % at the 3.75 cm ball radius; their top third 36.8 / 48.4 / 58.7 %; up-facing faces on
    the wall (within 3 cm of its plane) 5.8 / 8.5 / 17.0 %."""
    fall_clearance_voxels: float = FALL_CLEARANCE_VOXELS
    """The default `fall_clearance_m` on an extracted mesh, in voxels of its extraction (the scale
    of the sheets it skips, not of the snow's depth), at most that depth. 0: the exact test there
    too. Measured on the re-extracted quiet fox (/work/s10/fox/fox_final10: voxel 0.50 cm, depth
    1.06 cm; up-facing faces with fall visibility >= 0.5, 16 rays; /work/s10/fox/m1_k.py), fox and
    plaque / their top third / the wall, at 0, 0.5, 1, 1.5, 2, 3 voxels (3: capped at the depth):
    17.9 / 41.8 / 7.1 %, 20.1 / 47.3 / 8.3, 21.9 / 51.3 / 9.2, 22.8 / 53.5 / 9.5, 23.5 / 55.1 /
    10.1, 23.7 / 55.5 / 10.2. 1.5 is the knee: the step to it opens 0.9 points of fox for 0.3 of
    wall, the next one 0.7 for 0.6. The wall's share rises with any clearance (the issue's "no snow
    on the wall" is not met by this knob)."""
    surface_roughness_voxels: float = 1.0
    """On a mesh extracted from a field (its appearance says `extracted_surface`), the rms noise
    of its surface, in voxels of its extraction (`voxel_m`): the ball placement
    (`geometry.sampling.nested_voxel_sampling`, its `roughness_m`) takes a layer of samples as
    planar when their rms distance to its fitted plane is within this, not only within 0.08 of
    the column's side. The field itself is bumpy at about a voxel (a fur's sheets, the views
    that disagree about them; marching cubes of it follows them); a layer refused for them
    drops to the next nest, whose balls are half the size and carry half the depth, so a
    reconstructed head got 94 % of its balls at the finest nest (8.9 mm balls carrying 2.7 mm
    of snow, half a voxel, under a pixel: the cover sank into the fur). Not used on authored
    meshes (the built-in street: unchanged), where facets are the shape. 0: the plain test on
    extracted meshes too. Measured on /work/s10/fox/fox_final10 (/work/s12/snow/why.py): at
    nest 0 (2.0 cm columns, tolerance 1.6 mm) the layers' rms quartiles are 0.15 / 1.7 / 3.3 mm
    (90 %: 5.2 mm; the voxel is 5.0 mm), and 1239 of 3160 layers fail on planarity alone."""
    min_depth_roughness: float = 4.0
    """Where the scene chooses the depth for an assumed scale (depth_m None), on a mesh extracted
    from a field: at least this many times its surface roughness (`surface_roughness_voxels` x
    the extraction voxel), the metaballs raised to hold it (depth <= 0.8 radius). A cover no
    deeper than the bumps it fills shows only where it clears them: on /work/s10/fox/fox_final10
    the assumed-scale depth, 1.06 cm (2.1 voxels), sat a median 4 mm above the fur's top and
    cleared it by over a pixel on 16 % of the head's up-facing columns (/work/s12/snow/height.py);
    views 0 / 21 / 37 / 39 had snow on 4.2 / 1.7 / 12.5 / 17.4 % of the head's top third
    (/work/s12/snow/m4.py). At 2 cm on the same 3.55 cm balls (depth 0.56 of them: lone balls
    cleared tau and showed as spheres) the wall rose from 0.9 / 0.7 / 4.7 / 2.9 % to 3.2 / 2.8 /
    17.1 / 13.7 %; with the balls raised to keep 0.3 (6.63 cm) and "amplitude" depths it is 0.88
    / 0.24 / 0.95 / 0.85 %, the top third 3.6 / 1.2 / 10.9 / 16.5 % (the defaults' figures:
    `depth_knee`). Only 2.1 and 4 voxels were tried. 0: the depth for the view distance alone.
    Not used on authored meshes, nor where the metres are known or depth_m given."""
    depth_by_weight: str = "auto"
    """How a ball's snow weight w (its layer's mean slope weight x fall visibility) sets the
    snow it carries. "amplitude": the ball's amplitude is w (supp. §1.2's partial shelter), so a
    layer holds no snow below w = tau / peak (0.69 at depths of 0.3 ball radii) and its full
    depth at 1: a step, and on a surface whose weights are noisy a speckle of patches and holes.
    "linear": the amplitude that makes the layer's depth w x its full depth
    (`physics.metaballs.amplitude_for_weight`): snow deepens with the flakes that land.
    "column": every ball's amplitude is 1 (the density is the surface's shape) and the cover's
    top lies at the balls' kernel-weighted mean weight x depth (once that buries
    `column_fill_roughness`: `snow_cover.column_top`) over their kernel-weighted surface
    (`snow_cover.column_height`): the per-point remap of the
    summed field that "linear"'s per-ball amplitudes cannot be (its knee's step, stacked weak
    layers adding up): continuous in w, overlapping layers average. Exact on a flat layer of any
    weight (the test); on a convex cap the balls' tangent planes tilt away and the top sits higher
    (a 0.15 m sphere, balls 0.2 m: 2.5 cm for 1.5 at w = 0.25; 0.3 m: +25 %: review LOW 9).
    "auto": "linear" on a mesh extracted from a field (its appearance says
    `extracted_surface`; `snow_cover.AUTO_EXTRACTED_DEPTH`), else "amplitude" (the built-in
    street and splat scenes: unchanged).
    Measured on /work/s10/fox/fox_final10 at the defaults (/work/s13/snow/m4.py, m4w.py; views
    0 / 21 / 37 / 39 at 270 x 480; snow pixels on the head's top third | the wall within 3 cm of
    its plane | of it, the vertical wall, exposure n.up < 0.7 | dark snow pixels, sRGB luminance
    < 0.25; 1 thread, loaded; frames /work/s13/snow/frames, tags base / col13f* at a184b95 / col13h2 at
    e6b1a6c, the foot-density gate):
    linear (auto)    6.0 / 2.1 / 16.4 / 23.9 %  |  1.17 / 0.75 / 2.47 / 1.41  |  0.61 / 0.30 / 1.73 / 0.99  |  42 / 43 / 35 / 52
    column, fill 2   8.5 / 2.8 / 19.6 / 27.7    |  1.76 / 1.43 / 7.62 / 7.75  |  1.10 / 0.82 / 3.47 / 3.08  |  84 / 118 / 16 / 46
    at a184b95 (D' + s gate):
    column, fill 0   7.9 / 2.8 / 19.3 / 27.6    |  1.99 / 1.56 / 8.26 / 9.73  |  1.29 / 0.89 / 3.97 / 3.89  |  73 / 67 / 10 / 21
    column, fill 1   7.9 / 2.7 / 19.2 / 27.5    |  1.88 / 1.48 / 8.01 / 9.31  |  1.19 / 0.82 / 3.72 / 3.52  |  67 / 75 / 14 / 30
    column, fill 2   7.7 / 2.6 / 18.6 / 26.9    |  1.64 / 1.34 / 6.85 / 7.09  |  0.97 / 0.74 / 3.08 / 2.51  |  38 / 64 / 7 / 12
    (fill 2 at e6b1a6c against linear: the head's top +42 / +33 / +20 / +16 %, the wall 1.5 / 1.9 /
    3.1 / 5.5x, the vertical wall 1.8 / 2.7 / 2.0 / 3.1x; the picture frame's ledges, n.up >= 0.7,
    13 / 17 / 40 / 39 % against 11 / 12 / 8 / 4 %. Before 0d5869b (flip gate, fill, edge envelope)
    they read 11.8 / 3.4 / 23.5 / 30.9 | 2.30 / 1.59 / 7.04 / 6.06 at fill 2: much of that gain was
    the flip's lenses and rims, review HIGH 1.) So "auto" stays "linear": "column" adds more to the
    wall than to the head."""
    column_fill_roughness: float = 2.0
    """Under "column" depths, the snow that fills the surface's bumps before it shows, in
    multiples of its rms roughness (`surface_roughness_voxels` x the extraction voxel; 0 on an
    authored mesh): the cover's top over the balls' mean surface is h = w x depth where h buries
    the bumps (h >= this; their tops lie about 2 rms above it), else 2 h - this
    (`snow_cover.column_top`: continuous, the full depth at w = 1), so a weight too small to fill
    the bumps (h < this / 2) leaves the top inside the object instead of a skin on its mean
    surface; painting starts at the same weight. 0: w x depth exactly. 0, 1 and 2 measured
    (`depth_by_weight`)."""
    depth_knee: float = 0.7
    """Under "linear" depths, the weight below which a ball's amplitude falls linearly to 0
    (`physics.metaballs.amplitude_for_weight`'s knee): overlapping low-weight layers (fur sheets,
    a noisy wall's bumps) otherwise each bring 0.69 of a full ball and sum to near-full snow.
    0: linear all the way down; 1: the same as "amplitude". Below the knee a lone layer holds
    nothing until w = knee (1 - rho^2)^4 / a(knee) (0.58 at 0.7, 0.46 at 0.5), then w x depth
    at the knee: a step again, lower than "amplitude"'s (0.69) and about as steep (0 -> 0.45 of
    the depth within 0.05 of w at 0.7; a per-ball amplitude cannot
    have both a depth continuous at w = 0 and no sum of overlapping weak layers: that would need
    the remap per column of the summed field). Measured on /work/s10/fox/fox_final10 at the
    defaults (depth 1.99 cm, balls 6.63 cm; /work/s12/snow/m4.py, views 0 / 21 / 37 / 39, snow
    pixels on the head's top third | on the wall, within 3 cm of its plane):
    base (main)     4.2 / 1.7 / 12.5 / 17.4 %  |  0.90 / 0.74 / 4.67 / 2.93 %
    knee 1 (a3)     3.6 / 1.2 / 10.9 / 16.5    |  0.88 / 0.24 / 0.95 / 0.85
    knee 0.7        6.0 / 2.1 / 16.4 / 23.9    |  1.17 / 0.75 / 2.47 / 1.41
    knee 0.5        7.1 / 2.3 / 17.6 / 24.8    |  1.36 / 1.12 / 3.20 / 2.06
    (0.7: the head's top gains 24-43 % over base, the wall from above halves, from the front it
    is 0.9 -> 1.2 % in view 0. Split by the hit face's exposure normal (/work/s12/snowfix/m4w.py),
    the vertical wall (n.up < 0.7) has 0.61 / 0.30 / 1.73 / 0.99 % at 0.7 against base's 0.65 /
    0.53 / 4.11 / 2.15 %; the rest is on up-facing parts within 3 cm of the wall (the picture
    frame's ledges: 10.7 / 12.4 / 8.3 / 4.2 % of them, base 5.1 / 6.4 / 9.0 / 8.3). knee 0 is not listed: before its flip was fixed it coated
    everything, after it not measured.)"""
    fall_test: str = "auto"
    """What the fall-visibility rays (cover and painting) ask whether a flake gets through.
    "auto": on a scene reconstructed as a voxel-grid field the field itself ("field"), on a
    hash field (its transmittance has no compiled pass) the mesh, or with `fall_evidence` the
    density its photos attest (the roof test), on any other (meshes, splats) the mesh ("mesh"). "mesh": Embree against the scene's triangles (with `fall_clearance_m`). "field":
    the field's transmittance along each ray (`field_transmittance_min`, `field_start_voxels`,
    `field_step_voxels`; a ConfigError on a scene without a field). The extracted mesh's fur is
    a stack of sheets facing down (on the fox: 85 % of up-facing faces blocked straight up);
    the field, which the mesh was extracted from, is the scene's own account of what is above a
    surface. Measured on /work/s10/fox/fox_final10, area share with snow (slope weight > 0.5
    and fall visibility >= 0.5 of 16 rays; regions: the wall = within 3 cm of its fitted plane,
    fox and plaque = the rest, its top third by height; /work/s11/snowfix/m3f.py and
    /work/s11/snow/m3.py), fox and plaque / top third / wall: with the field's normals
    (`exposure_from`, the default), mesh test (1.5-voxel clearance) 4.7 / 10.3 / 1.1 %, field
    test 5.3 / 13.2 / 1.0 %: more on the head's top, not more on the wall, hence the default;
    with the mesh's normals 3.8 / 7.7 / 0.6 % -> 4.0 / 9.3 / 1.0 % (there the wall rises; and
    by face count of up-facing faces 22.8 / 53.5 / 9.5 -> 25.1 / 67.8 / 15.3 %, m2.py). Cost on
    the fox: 4.3 s CPU against the mesh test's 2.4 s (727 k rays, loaded). The issue's "none
    on the wall" is not met by either. Its step is converged: 0.25 / 0.5 / 1 voxel give the
    same shares within 0.1 point."""
    field_transmittance_min: float = 0.5
    """The field test: a ray lets the flake through where the field's transmittance along it,
    from its start to the field's box, stays at least this. 1/2: the extraction puts the surface
    where a camera ray's transmittance crosses 1/2 (the median depth), so a flake is stopped by
    what the mesh would call a surface, read from the field rather than from the sheets."""
    field_start_voxels: float = 1.0
    """The field test's rays start this many of the field's voxels (`field_voxel_m`: a voxel
    grid's vertex spacing) along their direction past the surface: the trilinear support of the
    surface's own density, which the flake lands on, not under. 0: at the surface."""
    field_step_voxels: float = 0.5
    """The field test reads the density every this many field voxels (midpoint rule)."""
    fall_evidence: bool = False
    """Opt-in: under `fall_test` "auto", on a scene reconstructed as a hash field (no compiled
    pass of its transmittance), the fall rays ask the density its training photos attest (the
    roof test, `field.shelter`) instead of the extracted mesh: a flake is stopped by matter, and
    the matter the photos attest is density a training sightline reached (T >= `evidence_reach_t`)
    and none that crosses its surface (`evidence_cross_cos`) saw past by `evidence_past_m`, and
    (`evidence_enclosed`) what lies behind such skin only; haze every sightline passes, or that
    hides only behind such haze, is the fit's guess; within `evidence_near_m` of the surface the
    mesh is asked too. Built once when snow prepares (bake, normals, two passes of sightlines:
    15 s on the fox at one thread at load ~3, 30-90 s at load 7 in session 16, on top of the
    cover; the mesh test's whole prepare: 6 s; its stats in the manifest's `field_fall`). A run with no training
    cameras has no evidence: the mesh test, said in the manifest.
    Why opt-in (session 17, /work/s17/shelter/pub.py through `field_fall`: straight-up fall rays
    from the recon mesh's up-facing hits, 256 cells; mesh test -> session 16's rule -> this one,
    `evidence_cross_cos` 0.7 and `evidence_near_m` the skin's depth): against ground truth, the
    up-facing pixels the true geometry shelters (at the same training pixels) that fall open: a
    14-minute reconstruction of synthetic:box_under_roof (29 dB) 0.001 -> 0.469 -> 0.031 (truly
    open 0.976 -> 0.986 -> 0.985); a 7-minute reconstruction of the synthetic street (56 views)
    0.216 -> 0.216 -> 0.196 (truly open 0.986 -> 0.991 -> 0.991). On the fox (/work/s15/fox/run)
    the head top of view 37 0.26 -> 0.61 -> 0.44 open (views 0 / 21 / 37 / 39: 0.12 / 0.13 / 0.19
    / 0.17 -> 0.18 / 0.29 / 0.45 / 0.50 -> 0.09 / 0.12 / 0.26 / 0.27). The fox's wall is not bare:
    in the frames (/work/s17/shelter/foxsnow17.py, /work/s16/shelter/wall.py: pixels within 3 cm
    of its plane) snow on 0.15 / 0.28 % -> 3.1 / 3.9 % -> 1.55 / 2.04 % of it in views 37 / 39:
    up-facing bumps of the wall's extracted mesh, whose cone of fall rays the mesh's crumpled
    sheets stopped. A default may not make a capture worse.
    Voxel-grid fields keep their own field test (the evidence is not measured there)."""
    evidence_cells: int = 256
    """The roof test's baked cells along the field's box (`field.shelter.ShelterConfig.cells`)."""
    evidence_rays_per_cell: float = 1.0
    """Training rays per baked cell at each camera's median stop depth (the pixel stride)."""
    evidence_reach_t: float = 0.5
    """A training sightline reaches density while its transmittance is at least this (0.25
    measured on the street at 512 cells: truth-sheltered open 0.29 -> 0.31)."""
    evidence_past_m: float = 0.10
    """Metres (scene frame) past a cell a sightline must still have T >= `evidence_reach_t` to
    have seen past it. On a scene whose metres are assumed (`Scene.scale_is_assumed`) it is as sure
    as that guess; the manifest says which."""
    evidence_share: float = 0.0
    """A reached cell is skin where at most this share of the cameras that reach it see past it.
    Swept at 0 / 0.25 / 0.5 / 0.75 by re-thresholding the skin of a share-0 build (the enclosed pass
    kept at share 0, so a build at that share holds a few % more roof cells: final read X2; truth-
    sheltered pixels falling open; the fox's head top): box_under_roof 0.47 / 0.46 / 0.40 / 0.29,
    street 0.216 / 0.216 / 0.211 / 0.210, the fox's head top 0.61 / 0.57 / 0.55 / 0.49. None of
    these keeps the synthetic roof; 0 keeps the fox's head."""
    evidence_enclosed: bool = True
    """Whether unreached density hidden only behind attested skin counts (`ShelterConfig.enclosed`)."""
    evidence_cross_cos: float = 0.7
    """A training sightline's pass through a cell counts as seen past only where it crosses the
    cell's surface, |d . n| >= this (`ShelterConfig.cross_cos`, its measured sweep there); an
    edge-on sightline still counts as reaching it, so density seen only edge-on is roof (haze
    included: the likely reason the fox's head top falls 0.61 -> 0.50 open). 0: every pass
    (session 16's rule, which unroofed box_under_roof: 0.47 of its sheltered ground open, 0.031
    at 0.7)."""
    evidence_near_m: float | None = None
    """Within this many metres of the surface (from `fall_clearance_m`'s start) the roof test's
    fall rays also ask the scene's mesh: None, `evidence_past_m` (the skin's depth: density that
    close in front of a surface is attested skin whatever the cameras, and the mesh, extracted at
    half the bake's cell, resolves it finer: the wall's crumples that shelter their own up-facing
    bumps); 0: the roof grid alone (session 16). The haze the mesh test wrongly stopped flakes at
    lies 20-80 cm over the fox's head, beyond it. Shown on the fox only: not asked on the
    reconstructed street (its clearance, 0.15 m, is past 0.10 m; the manifest says so), no change
    on the roof box (0.031 either way)."""
    evidence_normal_blur: float = 1.0
    """The baked cells' normals for `evidence_cross_cos`: the bake's gradient blurred by this
    many cells (`ShelterConfig.normal_blur`)."""
    evidence_start_voxels: float = 2.0
    """The roof test's fall rays start this many of the field's voxels (`field_voxel_m`: a hash
    field's extraction voxel) past the surface: the density the surface's own camera rays crossed
    before T fell to 1/2 lies in front of the mesh, is reached and not seen past, and would roof
    its own fall ray. Measured on ground known open (the street, truth open, 540 k pixels): 0.76
    of it falls open at start 0, 0.99 at 1 and 2 voxels (22.6 cm); on the fox's head top 0.64 /
    0.69 / 0.71 / 0.72 at 0 / 2 / 4 / 8 voxels (0.41 cm each)."""
    far_m: float | None = None
    """Distance beyond which snow is painted instead of built; None: where depth_m < 1 pixel."""
    paint_in_region: bool = False
    """Whether the painting also covers scene hits inside the cover's region where the cover mesh
    does not show (the ray meets the scene before any cover: no ball layer there carried snow, or
    its cover lies under the surface, inside a fur's sheets). Inside the region the paint's fall
    visibility is the cover's own: the fraction of `visibility_rays` rays in the
    `visibility_cone_deg` cone (`snow_cover.fall_visibility`), not the one ray of the far rule,
    which painted sheltered edges and wall bumps (the review's snow-2: on the fox all the in-region
    wall paint came from the one ray). False: only beyond the region (`far_m`), as before. On a
    capture seen from about a metre (the fox) every surface lies inside the region, so False never
    paints there. Opt-in: measured on one reconstruct run (the fox) only, where it added more to
    the wall than to the head with the one-ray rule (session 14's review snow-2)."""
    export_mesh: str | None = None
    """Write the cover mesh here when prepared (.ply or .glb)."""

    def __post_init__(self) -> None:
        if self.depth_m is not None:
            check_positive("snow.depth_m", self.depth_m, allow_zero=True)
            check_finite("snow.depth_m", self.depth_m)
        if self.metaball_size_m is not None:
            check_positive("snow.metaball_size_m", self.metaball_size_m)
        if self.depth_m is not None and self.metaball_size_m is not None \
                and self.depth_m > MAX_DEPTH_PER_RADIUS * self.metaball_size_m:
            raise ConfigError(f"snow.depth_m: at most {MAX_DEPTH_PER_RADIUS} x metaball_size_m "
                              f"({MAX_DEPTH_PER_RADIUS * self.metaball_size_m:g} m); raise metaball_size_m")
        check_range("snow.max_slope_deg", self.max_slope_deg, 1.0, 89.0)
        if self.exposure_smoothing is not None:
            k = self.exposure_smoothing
            if isinstance(k, bool) or not isinstance(k, (int, float)) or int(k) != k or not 0 <= int(k) <= 256:
                raise ConfigError(f"snow.exposure_smoothing: must be none or an integer in 0..256, got {k!r}")
            set_frozen(self, "exposure_smoothing", int(k))
        check_range("snow.exposure_cells_per_sigma", self.exposure_cells_per_sigma, 0.5, 4.0)
        if self.exposure_sigma_radii is not None:
            check_positive("snow.exposure_sigma_radii", self.exposure_sigma_radii)
            check_finite("snow.exposure_sigma_radii", self.exposure_sigma_radii)
            if self.exposure_smoothing is not None:
                raise ConfigError("snow.exposure_sigma_radii: give it or exposure_smoothing, not both "
                                  "(the Gaussian over space replaces the rings)")
        if self.exposure_from not in ("auto", "field", "mesh"):
            raise ConfigError(f"snow.exposure_from: must be 'auto', 'field' or 'mesh', got {self.exposure_from!r}")
        check_positive("snow.field_normal_radii", self.field_normal_radii)
        check_finite("snow.field_normal_radii", self.field_normal_radii)
        set_frozen(self, "wind_mps", check_vector("snow.wind_mps", self.wind_mps, 2))
        check_positive("snow.fall_speed_mps", self.fall_speed_mps)
        if self.fall_dir is not None:
            d = np.asarray(check_vector("snow.fall_dir", self.fall_dir, 3))
            if not (np.linalg.norm(d) > 0 and d[2] < 0):
                raise ConfigError("snow.fall_dir: must point down (negative z)")
            set_frozen(self, "fall_dir", tuple(float(x) for x in d))
        if isinstance(self.nests, bool) or int(self.nests) != self.nests or not 1 <= int(self.nests) <= 6:
            raise ConfigError(f"snow.nests: must be an integer in 1..6, got {self.nests!r}")
        set_frozen(self, "nests", int(self.nests))
        check_range("snow.nest_ratio", self.nest_ratio, 0.2, 0.9)
        for f in ("c0", "beta_s", "v_s0", "gamma"):
            check_positive(f"snow.{f}", getattr(self, f), allow_zero=True)
        set_frozen(self, "color", check_color("snow.color", self.color))
        if self.style not in PRESETS and not Path(self.style).is_file():
            raise ConfigError(f"snow.style: not a preset ({', '.join(PRESETS)}) or an image file: {self.style!r}")
        check_range("snow.style_strength", self.style_strength, 0.0, 1.0)
        if isinstance(self.visibility_rays, bool) or int(self.visibility_rays) != self.visibility_rays \
                or not 1 <= int(self.visibility_rays) <= 4096:
            raise ConfigError(f"snow.visibility_rays: must be an integer in 1..4096, got {self.visibility_rays!r}")
        set_frozen(self, "visibility_rays", int(self.visibility_rays))
        check_range("snow.visibility_cone_deg", self.visibility_cone_deg, 0.0, 45.0)
        if self.fall_clearance_m is not None:
            check_positive("snow.fall_clearance_m", self.fall_clearance_m, allow_zero=True)
            check_finite("snow.fall_clearance_m", self.fall_clearance_m)
        check_positive("snow.fall_clearance_voxels", self.fall_clearance_voxels, allow_zero=True)
        check_positive("snow.min_depth_roughness", self.min_depth_roughness, allow_zero=True)
        check_finite("snow.min_depth_roughness", self.min_depth_roughness)
        check_positive("snow.surface_roughness_voxels", self.surface_roughness_voxels, allow_zero=True)
        check_finite("snow.surface_roughness_voxels", self.surface_roughness_voxels)
        check_finite("snow.fall_clearance_voxels", self.fall_clearance_voxels)
        if self.underside_shading not in ("auto", "support", "cover"):
            raise ConfigError(f"snow.underside_shading: must be 'auto', 'support' or 'cover', got {self.underside_shading!r}")
        check_range("snow.depth_knee", self.depth_knee, 0.0, 1.0)
        check_positive("snow.column_fill_roughness", self.column_fill_roughness, allow_zero=True)
        check_finite("snow.column_fill_roughness", self.column_fill_roughness)
        if self.depth_by_weight not in ("auto", "amplitude", "linear", "column"):
            raise ConfigError(f"snow.depth_by_weight: must be 'auto', 'amplitude', 'linear' or 'column', got {self.depth_by_weight!r}")
        if self.fall_test not in ("auto", "field", "mesh"):
            raise ConfigError(f"snow.fall_test: must be 'auto', 'field' or 'mesh', got {self.fall_test!r}")
        if self.fall_test == "field" and self.fall_clearance_m is not None:
            raise ConfigError("snow.fall_clearance_m: the mesh test's; with fall_test 'field' the rays start "
                              "field_start_voxels past the surface: give that, or fall_test 'mesh'")
        check_range("snow.field_transmittance_min", self.field_transmittance_min, 0.0, 1.0)
        check_positive("snow.field_start_voxels", self.field_start_voxels, allow_zero=True)
        check_finite("snow.field_start_voxels", self.field_start_voxels)
        check_range("snow.field_step_voxels", self.field_step_voxels, 0.01, 10.0)
        if not isinstance(self.fall_evidence, bool):
            raise ConfigError(f"snow.fall_evidence: must be true or false, got {self.fall_evidence!r}")
        if isinstance(self.evidence_cells, bool) or not isinstance(self.evidence_cells, (int, np.integer)) or self.evidence_cells < 2:
            raise ConfigError(f"snow.evidence_cells: must be an integer >= 2, got {self.evidence_cells!r}")
        check_positive("snow.evidence_rays_per_cell", self.evidence_rays_per_cell)
        check_range("snow.evidence_reach_t", self.evidence_reach_t, 0.0, 1.0)
        if self.evidence_reach_t <= 0:  # no sightline would stop: an empty roof, silently (final read X7)
            raise ConfigError(f"snow.evidence_reach_t: must be above 0, got {self.evidence_reach_t!r}")
        check_positive("snow.evidence_past_m", self.evidence_past_m, allow_zero=True)
        check_range("snow.evidence_share", self.evidence_share, 0.0, 1.0)
        if not isinstance(self.evidence_enclosed, bool):
            raise ConfigError(f"snow.evidence_enclosed: must be true or false, got {self.evidence_enclosed!r}")
        check_range("snow.evidence_cross_cos", self.evidence_cross_cos, 0.0, 1.0)
        check_positive("snow.evidence_normal_blur", self.evidence_normal_blur, allow_zero=True)
        if self.evidence_near_m is not None:
            check_positive("snow.evidence_near_m", self.evidence_near_m, allow_zero=True)
        check_positive("snow.evidence_start_voxels", self.evidence_start_voxels, allow_zero=True)
        check_finite("snow.evidence_start_voxels", self.evidence_start_voxels)
        if self.far_m is not None:
            check_positive("snow.far_m", self.far_m)
        if not isinstance(self.paint_in_region, bool):
            raise ConfigError(f"snow.paint_in_region: must be true or false, got {self.paint_in_region!r}")
        if self.export_mesh is not None:  # checked now, not after the cover has been built
            check_export_path("snow.export_mesh", self.export_mesh, (".ply", ".glb"))

    @property
    def no_snow(self) -> bool:
        """depth_m = 0 given: no snow at all (the frame is exactly the scene's)."""
        return self.depth_m == 0

    def scene_sizes(self, scene: SceneView) -> "SnowSizes":
        """The depth and metaball size for `scene`: what the config gives is kept. On a scene of
        known scale (or an assumed one whose cameras see no surface) what it leaves None is
        `DEFAULT_DEPTH_M` / `DEFAULT_METABALL_M` alone, and a depth over `MAX_DEPTH_PER_RADIUS` x
        the ball is a ConfigError, as for given values. On an assumed scale the ball is sized to
        the view distance (`METABALL_VIEW_DISTANCES`), the depth 0.3 of it (on an extracted mesh
        at least `min_depth_roughness` x its roughness, a chosen ball raised to keep the 0.3; a
        given one keeps its 0.3, `how` says so), and a ball chosen there is never under depth / 0.8."""
        assumed, dist = assumed_view_distance(scene)
        given_d, given_r = self.depth_m is not None, self.metaball_size_m is not None
        if given_d and given_r:
            return SnowSizes(float(self.depth_m), float(self.metaball_size_m), "as given")
        if dist is not None:
            r = float(self.metaball_size_m) if given_r else METABALL_VIEW_DISTANCES * float(dist)
            d = float(self.depth_m) if given_d else DEFAULT_DEPTH_M / DEFAULT_METABALL_M * r
            sr = 0.0 if given_d else surface_roughness(scene, self)
            rough = self.min_depth_roughness * sr
            dist_note = ""
            if rough > d and given_r:
                # a given ball keeps the design's depth / radius (0.3): over 0.44 one lone ball
                # clears tau and shows as its own sphere (not an error about a depth not given)
                dist_note = (f"; not raised to {self.min_depth_roughness:g} x the surface's roughness "
                             f"({sr:.3g} m: min_depth_roughness) on the given "
                             "metaball_size_m: raise it for more")
            elif rough > d:
                d = rough
                dist_note = (f"; raised to {self.min_depth_roughness:g} x the surface's roughness "
                             f"({sr:.3g} m: min_depth_roughness)")
                # the balls grow with it, keeping the design's 0.3
                r = max(r, d * DEFAULT_METABALL_M / DEFAULT_DEPTH_M)
            if not given_r:
                r = max(r, d / MAX_DEPTH_PER_RADIUS)
            why = (f"{METABALL_VIEW_DISTANCES:g} x the {dist:.3g} m its cameras see it from (the scene's metres are "
                   f"assumed, so the {DEFAULT_METABALL_M:g} m / {DEFAULT_DEPTH_M:g} m defaults mean nothing there){dist_note}")
        else:
            r = float(self.metaball_size_m) if given_r else DEFAULT_METABALL_M
            d = float(self.depth_m) if given_d else DEFAULT_DEPTH_M
            if d > MAX_DEPTH_PER_RADIUS * r:
                raise ConfigError(f"snow.depth_m: at most {MAX_DEPTH_PER_RADIUS} x metaball_size_m "
                                  f"({MAX_DEPTH_PER_RADIUS * r:g} m with metaball_size_m {r:g} m"
                                  f"{' given' if given_r else ', the default'}); "
                                  f"{'lower depth_m' if given_r else 'raise metaball_size_m'}")
            why = "the defaults on a scene of known scale" if not assumed else f"the defaults: {NO_SURFACE_TO_SIZE}"
        if given_d or given_r:
            why = f"{'depth_m' if given_d else 'metaball_size_m'} as given, the other from {why}"
        return SnowSizes(d, r, f"depth {d:.3g} m, metaballs {r:.3g} m: {why}; "
                               "give depth_m and metaball_size_m to choose")

    def images_read(self) -> tuple[str, ...]:
        """The style image, when the restyle uses one (`render.prepare` decodes it): not for
        snow of no depth, which is never restyled."""
        return (self.style,) if self.style not in PRESETS and self.style_strength > 0 and self.depth_m != 0 else ()

    def prepare(self, scene: SceneView, cameras: Sequence[Camera], *, seed: int = 0,
                images: Mapping[str, np.ndarray] | None = None) -> "SnowLayer":
        """images: {path: (H, W, 3) linear float32} holding `images_read()` (`render.prepare`
        passes them; prepared directly with a preset style, none are needed)."""
        return SnowLayer(self, scene, list(cameras), seed=seed, images=images)


def source_frame_path(path: Path) -> Path:
    """Where an exported mesh's copy in the source's own frame goes: NAME.source_frame.EXT."""
    return path.with_name(f"{path.stem}.source_frame{path.suffix}")


class Restyle:
    """The winter restyle of one scene: albedo a -> T(a) (Reinhard toward the style), applied to
    lit radiance as the ratio (T(a) + eps) / (a + eps). Per-face table for mesh appearances."""

    def __init__(self, scene, src: LabStats, dst: LabStats, strength: float):
        self.src, self.dst, self.strength = src, dst, float(strength)
        # An appearance whose "albedo" is its radiance queried at the mesh point (a radiance
        # field: at a noisy mesh that point may be empty space, one channel near 0) restyles
        # what the pixel shows instead: the ratio of a near-black channel of a point nobody
        # sees made green and red speckles (x10-x25 in one channel) on the real fox.
        self.from_shading = bool(getattr(scene.appearance, "albedo_is_radiance", False))
        self.face_ratio = None
        fa = getattr(scene.appearance, "face_albedo", None)
        if fa is not None and len(fa) == scene.n_faces:
            self.face_ratio = self.ratio_of(np.asarray(fa, np.float32))

    def albedo(self, albedo: np.ndarray) -> np.ndarray:
        return transfer(albedo, self.src, self.dst, self.strength)

    def ratio_of(self, albedo: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N, 3) float32: the plain path (also the per-face table's)."""
        return ((self.albedo(albedo) + RATIO_EPS) / (albedo + RATIO_EPS)).astype(np.float32)

    def ratio(self, tracer: RayQueries, hits: Hits, sel: np.ndarray, shaded: np.ndarray | None = None) -> np.ndarray:
        """Ratio (K, 3) at hits[sel] (hits on the scene's own faces); shaded (K, 3): their
        radiance as shaded, which a radiance appearance restyles (`from_shading`)."""
        if self.face_ratio is not None:
            return self.face_ratio[hits.face[sel]]
        if self.from_shading and shaded is not None:
            return self.ratio_of(np.clip(np.asarray(shaded, np.float32), 0.0, 1.0))
        return self.ratio_of(np.asarray(tracer.scene.appearance.albedo(hits.take(sel)), np.float32))


def style_stats(style: str, images: Mapping[str, np.ndarray] | None = None) -> LabStats:
    """A preset name, or the path of a style image decoded in images {path: (H, W, 3) linear
    float32} (`Snow.images_read`; `render.prepare` decodes it) -> its l-alpha-beta statistics."""
    if style in PRESETS:
        return PRESETS[style]
    if images is None or style not in images:
        raise ConfigError(f"snow.style: the style image {style!r} is decoded by render.prepare (gw.prepare, "
                          "simulate); preparing Snow directly, pass images={path: linear rgb}")
    return LabStats.of(np.asarray(images[style], np.float32))


def scene_stats(scene, rng: np.random.Generator) -> LabStats:
    """Area-weighted albedo statistics of the scene's surfaces (the transfer's source)."""
    from ...geometry.sampling import face_areas, sample_faces

    dens = STYLE_SAMPLES / max(float(face_areas(scene.vertices, scene.faces).sum()), 1e-9)
    smp = sample_faces(scene.vertices, scene.faces, scene.caster.face_normals, dens, rng=rng, min_per_face=0)
    hits = Hits(np.zeros(len(smp), np.float32), smp.face, smp.bary, smp.normals, smp.points)
    return LabStats.of(np.asarray(scene.appearance.albedo(hits), np.float32), smp.area)


class SnowLayer(WeatherLayer):
    """A scene's prepared snow: the cover mesh and its baked shading, the restyle, the painting."""

    def __init__(self, config: Snow, scene, cameras, *, seed: int = 0, images: Mapping[str, np.ndarray] | None = None):
        self.config = config
        self.name = config.name
        self.scene = scene
        self.cover: SnowCover | None = None
        self.restyle: Restyle | None = None
        self.note = ""
        sizes = config.scene_sizes(scene)
        depth, size, self.sizes = sizes.depth_m, sizes.radius_m, sizes.how  # how, for describe()
        if config.no_snow:
            self.config = replace(config, metaball_size_m=size)
            self.note = "depth_m = 0: no snow"
            return
        if assumed_view_distance(scene)[0] and (config.depth_m is None or config.metaball_size_m is None):
            print(f"geoweather: snow: {self.sizes}", file=sys.stderr, flush=True)
        config = self.config = replace(config, depth_m=depth, metaball_size_m=size)
        if scene.n_faces == 0:
            self._no_snow("the scene is empty")
            return
        rng = np.random.default_rng([seed, 4, 1])
        if config.style_strength > 0:
            self.restyle = Restyle(scene, scene_stats(scene, rng), style_stats(config.style, images), config.style_strength)
        albedo_fn = (lambda hits, a: self.restyle.albedo(a)) if self.restyle is not None else None
        self.exposure = exposure_normals(scene, config)
        """(F, 3) the normals by which snow lies on the scene's faces (`exposure_normals`)."""
        self.field_fall = field_fall(scene, config)
        """The fall test against the scene's trained field (`snow_cover.field_fall`); None: the mesh's."""
        self.fall_note = evidence_note(scene, config) if getattr(self.field_fall, "kind", None) != "evidence" else ""
        """Why a hash field's scene asks the mesh (`snow_cover.evidence_note`), for the manifest."""
        self.clearance = 0.0 if self.field_fall is not None else fall_clearance(scene, config)
        """Metres the mesh test's fall-visibility rays start from the surface (`snow_cover.fall_clearance`)."""
        if self.field_fall is not None and config.fall_clearance_m is not None and not getattr(self.field_fall, "asks_mesh", False):
            print(f"geoweather: snow: fall_clearance_m {config.fall_clearance_m:g} not used: fall_test 'auto' asks this "
                  f"scene's field (its start is {'evidence_start_voxels' if self.field_fall.kind == 'evidence' else 'field_start_voxels'}); "
                  "give fall_test 'mesh' to use it", file=sys.stderr, flush=True)
        self.cover = build_cover(scene, cameras, config, seed=seed, albedo_fn=albedo_fn, face_normals=self.exposure,
                                 clearance=self.clearance, field=self.field_fall)
        self._grey_at = VertexInterpolator(self.cover.vertex_grey[:, None], self.cover.faces, what="snow cover greyscale")
        self.up = np.asarray(scene.up, np.float32)
        self.sky_dir = (-fall_direction(config, self.up)).astype(np.float32)
        r0 = config.metaball_size_m
        s0 = r0 / RADIUS_PER_CELL
        self.cell_m = float(s0)
        """The cover's ball spacing: the cell by which the in-region paint's cone rotation is drawn (`cell_phase`)."""
        # the weight above which a flat layer shows snow: where painting starts ("column":
        # where its top clears the mean surface, `column_top`; else where the layer reaches tau)
        if self.cover.depth_by_weight == "column":
            self.w_cover = float(min(self.cover.fill_m / (2.0 * config.depth_m), 1.0))
        else:
            self.w_cover = float(self.cover.tau / flat_layer_field(0.0, radius=r0, area_per_ball=s0 * s0))
        # n.up below this has slope weight < W_MIN: sigmoid(a' (c - cos theta0)) < W_MIN
        self.cos_paint = float(np.cos(np.radians(config.max_slope_deg)) + np.log(W_MIN / (1 - W_MIN)) / SLOPE_SHARPNESS)
        self.paint_inside = bool(config.paint_in_region)
        """Whether the painting also covers the cover's region where the cover does not show (`Snow.paint_in_region`)."""
        if len(self.cover.faces) == 0 and not self._paints_anything():
            self._no_snow("no upward surface in view is open to the falling snow")
        # radiance at each triangle's corners (F, 3, 3): one gather per hit when shading
        self.corner_radiance = np.asarray(self.cover.vertex_radiance, np.float32)[self.cover.faces]  # float32: `_interpolate_corners`

    def _no_snow(self, why: str) -> None:
        self.note = f"no snow: {why}"
        warnings.warn(f"snow: {why}; no snow", stacklevel=3)

    def _paints_anything(self) -> bool:
        r = self.cover.region
        return r is not None and (self.paint_inside or not r.inside.all()) and self.w_cover < 1.0 and bool(
            (slope_weight(self.exposure, self.scene.up, self.config.max_slope_deg) >= W_MIN).any())

    # --- hooks ------------------------------------------------------------------------------
    def geometry(self) -> list[ExtraGeometry]:
        if self.cover is None or len(self.cover.faces) == 0:
            return []
        return [ExtraGeometry("snow", self.cover.vertices, self.cover.faces, SNOW, self.shade_cover, self.cover_albedo)]

    def shade_cover(self, tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
        """Baked Eq. 19 / 22 radiance, interpolated across each triangle. hits.face: local."""
        return _interpolate_corners(self.corner_radiance, hits)

    def cover_albedo(self, hits: Hits) -> np.ndarray:
        c = self._grey_at.at(hits.face, hits.bary)[:, 0]
        return snow_albedo(c, self.config.c0)[:, None] * np.asarray(self.config.color, np.float32)

    def shade_surface(self, tracer: RayQueries, origins: np.ndarray, dirs: np.ndarray, hits: Hits, labels: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        if self.cover is None:
            return rgb
        sel = self._scene_hits(hits, labels)
        if len(sel) == 0:
            return rgb
        rgb = rgb.copy()
        if self.restyle is not None and self.restyle.face_ratio is not None and rgb.dtype == np.float32:
            scale_rows_by_face(rgb, sel, np.ascontiguousarray(hits.face), self.restyle.face_ratio)  # rgb[sel] *= ratio
        elif self.restyle is not None:
            rgb[sel] *= self.restyle.ratio(tracer, hits, sel, rgb[sel])
        cand = self._paint_candidates(hits, sel)
        if len(cand):
            sub = hits.take(cand)
            alpha, paint = self.far_snow(tracer, sub)
            k = alpha > 0
            if paint is not None:
                rgb[cand[k]] = rgb[cand[k]] * (1 - alpha[k, None]) + paint * alpha[k, None]
        return rgb

    def apply_interface(self, ctx: FrameContext, buf) -> None:
        """Snow coverage of each pixel into buf.mask("snow"); painted snow labelled snow."""
        if self.cover is None:
            return
        m = buf.mask("snow")
        m[buf.labels == SNOW] = 1.0
        cand = self._paint_candidates(buf.hits, self._scene_hits(buf.hits, buf.labels))
        if len(cand):
            alpha = self.far_coverage(ctx.tracer, buf.hits.take(cand))
            m[cand] = np.maximum(m[cand], alpha)
            buf.labels[cand[alpha >= 0.5]] = SNOW

    def _scene_hits(self, hits: Hits, labels: np.ndarray) -> np.ndarray:
        """Indices of hits on the scene's own faces that are not snow, water or sky."""
        keep = (hits.face >= 0) & (hits.face < self.scene.n_faces)
        for lab in NOT_RESTYLED:
            keep &= labels != lab
        return np.flatnonzero(keep)

    def _paint_candidates(self, hits: Hits, sel: np.ndarray) -> np.ndarray:
        """Of sel, the hits facing up enough to hold snow (slope weight >= W_MIN) and outside
        the cover's region (or inside it too, with `paint_in_region`): where snow may be painted."""
        region = self.cover.region
        if region is None or len(sel) == 0:
            return sel[:0]
        c = self.exposure[hits.face[sel]] @ self.up
        sel = sel[c >= self.cos_paint]
        if len(sel) == 0 or self.paint_inside:
            # inside the region the hits in sel are those the cover does not hide (its own hits
            # are labelled snow and never reach here): painted by the same rule as beyond it
            return sel
        return sel[~region.contains(hits.point[sel])]

    def far_coverage(self, tracer: RayQueries, hits: Hits) -> np.ndarray:
        """Painted snow coverage alpha (N,) of scene hits: the cover's weight (slope x fall
        visibility: beyond the cover's region one ray along the fall direction; inside it, under
        `paint_in_region`, the cover's V_g with each hit's cell's cone rotation) ramped above
        w_cover. hits: candidates (`_paint_candidates`)."""
        w = slope_weight(self.exposure[hits.face], self.up, self.config.max_slope_deg)
        open_sky = np.zeros(len(hits), np.float32)
        # inside the region (under paint_in_region) the paint stands in for the cover: its
        # visibility is the cover's V_g (k rays in the cone against the scene's own caster, as the
        # cover's), not one ray; each hit's cone rotation is its cover cell's (`cell_phase`), so a
        # point's paint does not depend on the batch it is asked in (frame to frame, mask and
        # colour passes). Beyond the region: one ray along the fall direction.
        inside = self.cover.region.contains(hits.point) if self.paint_inside else np.zeros(len(hits), bool)
        beyond = np.flatnonzero(~inside)
        if len(beyond):
            pts, nrm = hits.point[beyond], hits.normal[beyond]
            d = np.broadcast_to(self.sky_dir, (len(beyond), 3))
            o = spawn_ray(pts, nrm, d)
            if self.field_fall is not None:
                open_sky[beyond] = ~self.field_fall.blocked(o, d)
            else:
                open_sky[beyond] = ~tracer.occluded(o + d * np.float32(self.clearance), d)
        if inside.any():
            cfg = self.config
            sub = hits.take(np.flatnonzero(inside))
            open_sky[inside] = fall_visibility(self.scene.caster, sub.point, sub.normal, self.sky_dir, k=cfg.visibility_rays,
                                               cone_rad=np.radians(cfg.visibility_cone_deg), rng=None,
                                               clearance_m=self.clearance, field=self.field_fall, phase=cell_phase(sub.point, self.cell_m))
        wc = w * open_sky
        return np.clip((wc - self.w_cover) / max(1.0 - self.w_cover, 1e-3) * PAINT_RAMP, 0.0, 1.0).astype(np.float32)

    def far_snow(self, tracer: RayQueries, hits: Hits) -> tuple[np.ndarray, np.ndarray | None]:
        """(alpha (N,), radiance (K, 3) of the painted snow where alpha > 0, or None)."""
        alpha = self.far_coverage(tracer, hits)
        k = np.flatnonzero(alpha > 0)
        if len(k) == 0:
            return alpha, None
        sub = hits.take(k)
        cfg = self.config
        sun = self.scene.sky.sun
        a = np.asarray(tracer.albedo(sub), np.float32)
        if self.restyle is not None:
            a = self.restyle.albedo(a)
        # Shaded by the normal that decided the coverage (`exposure`), not the hit's own: on a
        # splat the hit's is the splat's depth normal, which at a leaf or a car's edge faces
        # sideways while its proxy face holds snow (full cover, near-black paint: the specks).
        n = self.exposure[sub.face]
        d = np.broadcast_to(sun.dir, (len(k), 3))
        v = (~tracer.occluded(spawn_ray(sub.point, sub.normal, d), d)).astype(np.float32)
        rad = snow_radiance(greyscale(a), n, v, color=cfg.color, c0=cfg.c0, beta_s=cfg.beta_s, v_s0=cfg.v_s0,
                            gamma=cfg.gamma, sun_dir=sun.dir, sun_rgb=sun.irradiance, sky_rgb=sky_tint(self.scene.sky, n, self.up))
        return alpha, rad

    # --- outputs ----------------------------------------------------------------------------
    def exports(self) -> list[tuple[Path, bytes]]:
        """The cover mesh at `config.export_mesh`, if asked (`mesh_files`); render.prepare writes it.
        No snow (depth 0, nothing the snow reaches): nothing to export, as before the exports moved."""
        if not self.config.export_mesh or self.cover is None or len(self.cover.faces) == 0:
            return []
        return self.mesh_files(self.config.export_mesh)

    def mesh_files(self, path: str | Path) -> list[tuple[Path, bytes]]:
        """The cover mesh (vertex colours: sRGB of the baked radiance) encoded as .ply or .glb, in
        the scene frame; where the scene came from a file in another frame, also in that file's
        own coordinates beside it (`NAME.source_frame.ply`), to lay over the original.
        -> [(path, bytes)], for the caller to write (`render.prepare.write_files`: atomically)."""
        import trimesh

        from ...conventions import to_uint8_srgb

        path = Path(path)
        if self.cover is None or len(self.cover.faces) == 0:
            raise ConfigError(f"{path}: no snow cover to export ({self.note or 'empty cover'})")
        rgb = to_uint8_srgb(self.cover.vertex_radiance[None])[0]
        mesh = trimesh.Trimesh(self.cover.vertices, self.cover.faces, vertex_normals=self.cover.vertex_normals,
                               vertex_colors=np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1), process=False)
        kind = path.suffix.lower().lstrip(".")
        out = [(path, mesh.export(file_type=kind))]
        frame = getattr(self.scene, "frame", None)
        if frame is not None and not frame.is_identity:
            src = mesh.copy()
            src.vertices = frame.points_to_source(self.cover.vertices)
            src.vertex_normals = frame.dirs_to_source(self.cover.vertex_normals)
            out.append((source_frame_path(path), src.export(file_type=kind)))
        return out

    def describe(self) -> dict[str, Any]:
        if self.cover is None:
            return {"snow": self.note}
        out = {"snow": self.note or "cover", **self.cover.stats, "depth_m": self.config.depth_m,
               "metaball_size_m": self.config.metaball_size_m, "sizes": self.sizes,
               # None: not used (the field test); the roof test's mesh check starts there (final read B4)
               "fall_clearance_m": self.clearance if self.field_fall is None else
               (self.field_fall.clearance_m if getattr(self.field_fall, "asks_mesh", False) else None),
               "fall_test": "mesh" if self.field_fall is None else self.field_fall.kind}
        if self.field_fall is not None:
            out["field_fall"] = self.field_fall.describe()
        if self.fall_note:
            out["fall_evidence"] = self.fall_note
        out["w_cover"] = self.w_cover
        out["exposure"] = exposure_record(self.scene, self.config)
        if self.restyle is not None:
            out["style"] = {"source": self.restyle.src.__dict__, "target": self.restyle.dst.__dict__,
                            "strength": self.restyle.strength}
        return out


def _interpolate_corners(corners: np.ndarray, hits: Hits) -> np.ndarray:
    """Barycentric interpolation of per-corner values (F, 3, C) float32 at hits (local faces) ->
    (N, C) float32: one kernel pass (`_snow_kernels.interpolate_corners_kernel`; its definition
    `_reference.interpolate_corners`, bit for bit at float32). Corners of another dtype are
    refused: the kernel would cast them before the arithmetic, its definition after."""
    if corners.dtype != np.float32:
        raise TypeError(f"_interpolate_corners: corners must be float32 (the cover's corner radiance), got {corners.dtype}")
    out = np.empty((len(hits.face), corners.shape[2]), np.float32)
    interpolate_corners_kernel(np.ascontiguousarray(corners), np.ascontiguousarray(hits.face),
                               np.ascontiguousarray(hits.bary, np.float32), out)
    return out
