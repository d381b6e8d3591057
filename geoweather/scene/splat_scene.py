"""A Scene from a 3D Gaussian Splat: the Gaussians colour the frame, a fused mesh answers rays.

* Primary pixels are the splat rasterized as its trainer renders it (`raster.splats`, 3DGS's
  forward pass), composited over the sky, with weather geometry (snow cover) depth-tested
  against the Gaussians: a Gaussian behind the snow's hit at a pixel is skipped there. The
  frame's depth is the splat's median depth (where T crosses 1/2), so fog, particles and the
  water's screen reuse see the splat's own surface.
* Embree needs triangles: the splat's median depth, rendered at many views (the training
  cameras of INRIA's `cameras.json` beside the .ply, else two rings of views around the
  Gaussians), is fused into a TSDF and its zero level extracted by marching cubes (the field's
  fusion, `tsdf`). Every ray question of a weather (fall-direction visibility, shelter, water
  reflection and refraction depth, shadows) is asked of that mesh.
* Secondary rays (reflections, refraction, anti-aliasing sub-rays) are coloured by colours
  baked onto the mesh's vertices from the same splat renders (linear radiance: the capture's
  lighting is in them, so neither sun nor sky light them again, as for a field scene), except
  the rays a water plane reflects: those take the splat's own colour from its render from the
  camera mirrored in the plane (`mirrored_view`, `scene.splat_mirror`; exact for calm water).
* The surface layers (wet films, snow on faces) of a primary pixel read the splat's own
  surface there (its median-depth point and the normal of its median-depth surface,
  `splat_surface_hits`), not the first proxy hit: a fuzzy capture's proxy is stacked sheets.

The scene frame: a splat has no metric scale and no fixed up. `splat_frame` estimates both as
for any other source (`geometry.scene_frame`, through `scene.source_frame`), from a coarse mesh
fused in the file's own frame: up from the training cameras (their mean up, refined by the floor
below them) or, without cameras, from the fused mesh's planes, and where no plane passes the
plane rule's own tests (`geometry.scene_frame.planes_up`) from the file's SfM frame: COLMAP's
-y (`SFM_UP`), a convention said as one on stderr; ground at the floor (else the
lowest surface); metres per unit from the cameras' height above that floor (1.6 m eye height),
else their distance to what they look at, else (a .ply alone) an assumed scene size. `up=` and
`metres_per_unit=` override, as for every source.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import ORBIT_SPEED_DEG_S, Camera, CameraPath, orbit_camera_path
from ..config import ConfigError, check_positive, check_range
from ..contracts import FrontLayer, ParticleLayer, ParticleSplats
from ..conventions import LABELS
from ..geometry.interpolation import VertexInterpolator
from ..geometry.normals import depth_normals, smooth_vertex_normals
from ..geometry.scene_frame import SFM_UP, SFM_UP_CONFIDENCE, SceneFrame, parse_up
from ..jit import numba
from ..rays import Hits
from .scene import Scene, camera_to_scene, source_frame

SKY = LABELS["sky"]
CAMERAS_JSON = "cameras.json"
OPAQUE = 0.5
"""A pixel (or view sample) whose splat alpha reaches this is the splat's surface."""
SURFACE_FROM = ("splat", "proxy")
LOD_PX_DEFAULT = 0.0
"""`SplatSceneConfig.lod_px`'s default: off (every Gaussian), because no setting that merges
anything met the bar a default approximation is held to here (>= 50 dB, < 1 % of pixels off by
> 1/255) on the clear frame. 1M street splats at 640x360, the splat bench's three views, one
process interleaved, 1 thread, load 6-10 (/work/s12/splat/lod_all.py, PYTHONPATH=WORKTREE):
lod_px 1 merges no cell (the street's splats: median largest standard deviation 10.5 cm, so
level 0's cells are 42 cm, under a pixel only past ~145 m); clear frames,
lod_px 2: 42.8 dB, max 0.49, 0.54 % > 1/255 (process CPU 0.90x: noise, the no-op lod_px 0.5 and 1 read
0.92-1.04x in the same runs), lod_px 3: 40.1 dB, 1.5 %, lod_px
4: 37.0 dB, 3.3 %: thin far structures (the footbridge, lamp posts) lose coverage against the sky,
where the moment-matched parent's soft profile is fainter than its stacked discs. All four at
once (fog hides the far street): lod_px 2 71.5 dB (0.92x CPU: noise), 3 64.5 dB 0.33 % (0.87x), 4 57.9 dB
1.0 % (0.78-0.87x), 8 44.9 dB 14 % (0.68x). The real capture (gs/point_cloud.ply, 320x180, 2
default views, clear and all four) is bit-identical at lod_px 3: none of its cells is that small."""


@dataclass(frozen=True)
class SplatSceneConfig:
    """How a splat becomes a Scene."""

    fusion_views: int = 32
    """Views around the scene when the splat has no `cameras.json`."""
    fusion_width: int = 192
    """Width of each fused depth render, pixels (height from the view's aspect)."""
    max_resolution: int = 128
    """TSDF voxels along the longest side of the fused box (when voxel_m is None)."""
    voxel_m: float | None = None
    """TSDF voxel edge in scene metres; None: from max_resolution."""
    trunc_voxels: float = 3.0
    """TSDF truncation, voxels."""
    bounds_quantile: float = 0.01
    """The fused box spans these quantiles of the Gaussians' means (floaters far out are left
    out), padded by 5%."""
    up: str | tuple[float, float, float] = "auto"
    """The source's up direction (`geometry.scene_frame.parse_up`: "+z", (x, y, z), ...), when
    known; "auto": estimated (`splat_frame`)."""
    metres_per_unit: float | None = None
    """Scale of the source, when known; None: estimated (`splat_frame`)."""
    normal_smoothing: int = 8
    """Passes of 1-ring averaging of the fused mesh's vertex normals that the surface layers read
    (`smooth_vertex_normals`; each pass reaches one more ring, about a voxel); 0: the area-weighted
    vertex normals alone. Where snow lies is decided apart from this: by face normals smoothed over
    `Snow.exposure_smoothing` rings (None on a splat proxy: `snow_cover.EXTRACTED_EXPOSURE_PASSES`,
    8, this default), so a changed normal_smoothing wants the same `Snow(exposure_smoothing=...)`."""
    frame_resolution: int = 64
    """TSDF voxels along the longest side of the coarse mesh the scene frame is estimated from
    (fused in the file's frame, before the scene's own fusion)."""
    frame_views: int = 16
    """Views of that coarse fusion (the training cameras, evenly picked, when there are more)."""
    surface_from: str = "splat"
    """What the surface layers (wet films, snow on faces) of a primary pixel read: "splat", the
    splat's own surface there (the point at its median depth, the normal of its median-depth
    surface over `surface_normal_window` of the frame's width, the point raised by the fused
    proxy's tolerance for the shelter test against the proxy); "proxy": the first hit on the
    fused mesh with its smoothed normals. A fuzzy capture's proxy is stacked sheets, and which
    one a pixel's ray hits first, and its facing, changes from pixel to pixel: the real
    capture's rain was 7.0 % isolated dark pixels with "proxy", 3.9 % with "splat"."""
    surface_normal_window: float = 1.0 / 64.0
    """The box the splat's surface normals are averaged over, as a fraction of the frame's width
    (5 px at 320, 10 at 640; at least 3 px); the real capture's speck share: 1 px 5.5 %, 3 px 4.6 %,
    5 px 3.9 %, 9 px 3.2 % (320 x 180)."""
    mirrored_reflections: bool = True
    """Rays calm water reflects take the splat's own colour from its render from the camera
    mirrored in the plane (`scene.splat_mirror`; exact there); False: the colours baked onto the
    fused mesh, as every other secondary ray. Wavy water keeps the baked colours either way: the
    mirrored view answered 56 % of its rays, at the baked colours' error (bench
    splat/reflection/waves/*), for a second splat render a frame (the flood asks only when calm)."""

    restyle_per_face: bool = False
    """False (the default, exact to the baked colours): the snow's winter restyle
    (`weather.snow.Restyle`) transfers each hit's own interpolated colour. True: it reads a
    per-face ratio table of the fused proxy (`SplatAppearance.face_albedo`: the baked colours at
    each face's centroid), as a mesh's does. Against the default, true buys 3-4 % of a frame
    for a max error of 0.15-0.30: 1M street splats, the bench's three views, one process
    interleaved (load 6-11): process CPU a frame 0.96x (all four), 0.97x (snow alone); PSNR
    62.8 / 53.8 dB, 1.1 / 5.4 % of pixels > 1/255, max 0.15 (/work/s11/splat/prof3.py, run with
    PYTHONPATH=WORKTREE; bench row `splat/street_640x360/snow_restyle_per_face`). The real
    capture (gs/point_cloud.ply, `Snow()`, 240x160, 2 default views): 39.4 dB, 14.7 % > 1/255,
    max 0.30. A per-vertex ratio table interpolated at hits was measured there too and missed
    the bar for a default (>= 50 dB and < 1 % > 1/255): 50.6 dB, 1.55 % > 1/255, max 0.32
    (/work/s11/splatfix/pervertex.py, `PYTHONPATH=WORKTREE python3 pervertex.py`)."""

    lod_px: float = LOD_PX_DEFAULT
    """The frames' level of detail (`raster.splat_lod`, `SplatSettings.lod_px`): a cell of
    Gaussians projecting under this many pixels is drawn as one moment-matched Gaussian. 0: every
    Gaussian (exact). The fusion always renders every Gaussian. See LOD_PX_DEFAULT for the figures."""

    def __post_init__(self) -> None:
        check_positive("splat.lod_px", self.lod_px, allow_zero=True)
        if not isinstance(self.restyle_per_face, (bool, np.bool_)):
            raise ConfigError(f"splat.restyle_per_face: must be true or false, got {self.restyle_per_face!r}")
        parse_up(self.up)  # one line naming `up` if it is not a direction
        if self.surface_from not in SURFACE_FROM:
            raise ConfigError(f"splat.surface_from: must be one of {', '.join(SURFACE_FROM)}, got {self.surface_from!r}")
        check_range("splat.surface_normal_window", self.surface_normal_window, 0.0, 0.5)
        if int(self.normal_smoothing) != self.normal_smoothing or self.normal_smoothing < 0:
            raise ConfigError(f"splat.normal_smoothing: must be an integer >= 0, got {self.normal_smoothing!r}")
        for name in ("fusion_views", "fusion_width", "max_resolution", "frame_resolution", "frame_views"):
            if int(getattr(self, name)) < 2:
                raise ConfigError(f"splat.{name}: must be >= 2, got {getattr(self, name)}")
        if self.voxel_m is not None:
            check_positive("splat.voxel_m", self.voxel_m)
        check_positive("splat.trunc_voxels", self.trunc_voxels)
        if self.metres_per_unit is not None:
            check_positive("splat.metres_per_unit", self.metres_per_unit)


@dataclass(frozen=True)
class PrimaryView:
    """What a camera's primary rays see, row-major (N = H W): rgb (N, 3) linear radiance,
    depth (N,) distance along the ray (inf: nothing), labels (N,) uint8."""

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    front: FrontLayer | None = None
    """The faint splat (0 < alpha < 1/2) in front of the pixels that show what lies behind it."""
    particles: ParticleLayer | None = None
    """The weather's particles, rasterized in the splat's own sort (`shade_primary(particles=)`):
    the layer to composite over the frame (rgb, depth and labels are those behind it)."""


class SplatAppearance:
    """The Appearance protocol (`contracts.Appearance`) over a splat and its fused mesh, plus
    `shade_primary`, which `render.tracer.Tracer.shade_primary` asks for a camera's primary
    rays (an appearance without it is shaded hit by hit, as before).

    model: `raster.splats.SplatModel` in the scene frame; vertex_colors (V, 3) float32 linear
    radiance baked from the splat onto the fused mesh's vertices; faces (F, 3) int64.
    """

    fused_sky = False  # shaded through `shade`; the tracer fills misses with the sky
    extracted_surface = True
    """The fused proxy is a TSDF's marching-cubes mesh, as a field's is: its facets turn at the
    voxel scale, so snow lies by its smoothed face normals (`Snow.exposure_smoothing` None ->
    `EXTRACTED_EXPOSURE_PASSES`), not each facet's. Measured on the street as 100k splats, the
    splat bench's three demo views (its weather rows record PSNR, `snow_share` and `specks`,
    `bench.splats.dark_specks`), without -> with: snow alone 10.54 -> 10.94 dB against the
    street-as-mesh, snow-labelled share 0.173 -> 0.221 (mesh 0.490), near-black specks 42 -> 21
    (7 once painted snow was shaded by the exposure normal too); all four 23.48 -> 23.37 dB
    (the same flag prepared three times: +-0.004 dB)."""

    def __init__(self, model, vertex_colors: np.ndarray, faces: np.ndarray, *, settings=None, frame: dict | None = None,
                 occlusion_tol_m: float = 0.0, vertex_normals: np.ndarray | None = None,
                 mirrored_reflections: bool = True, surface_from: str = "splat",
                 surface_normal_window: float = 1.0 / 64.0, restyle_per_face: bool = False):
        from ..raster.splats import SplatSettings

        self.model = model
        self.mirrored_reflections = bool(mirrored_reflections)
        """`mirrored_view` answers reflected rays from the mirrored render (False: the tracer as it is)."""
        self._mirror_memo: tuple | None = None
        self.occlusion_tol_m = float(occlusion_tol_m)
        """Weather geometry hides the Gaussians behind its hit minus this: the geometry sits on
        the fused mesh, which is within about a voxel of the splat's surface either way, so snow
        on it would otherwise let the Gaussians of the surface it covers show through where the
        mesh lies below them (measured on the street as splats at 0.31 m voxels: patches of bare
        road in a 10 cm cover). 1.5 fusion voxels by default (`splat_scene`)."""
        self.frame = dict(frame or {})
        """How the source came into the scene frame (transform, up, scale, fusion record)."""
        self.vertex_colors = np.ascontiguousarray(vertex_colors, np.float32)
        self.faces = np.ascontiguousarray(faces, np.int64)
        # the faces checked against the vertices once, here (`geometry.interpolation`)
        self._colors_at = VertexInterpolator(self.vertex_colors, self.faces, what="SplatAppearance.vertex_colors")
        self.vertex_normals = vertex_normals
        self.settings = SplatSettings() if settings is None else settings
        if surface_from not in SURFACE_FROM:  # any other string silently meant "proxy"
            raise ConfigError(f"SplatAppearance.surface_from: must be one of {', '.join(SURFACE_FROM)}, "
                              f"got {surface_from!r}")
        self.surface_from = surface_from
        """`SplatSceneConfig.surface_from`: what a primary pixel's surface layers read."""
        self.surface_normal_window = float(surface_normal_window)
        self.restyle_per_face = bool(restyle_per_face)
        """`SplatSceneConfig.restyle_per_face`: offer `face_albedo`, the snow restyle's per-face table."""
        self._face_albedo: np.ndarray | None = None

    @property
    def face_albedo(self) -> np.ndarray | None:
        """(F, 3) float32: the baked colours at each fused face's centroid, the per-face colour a
        weather that asks per face reads (the snow's winter restyle: its ratio table, looked up at
        a hit instead of a colour transfer at every hit), as a textured mesh's is its texture at
        the face's centroid (`scene.appearance`); None with restyle_per_face False (the restyle
        then transfers each hit's own interpolated colour: the reference)."""
        if not self.restyle_per_face:
            return None
        if self._face_albedo is None:
            n = len(self.faces)
            self._face_albedo = self._colors_at.at(np.arange(n), np.full((n, 2), 1.0 / 3.0, np.float32))
        return self._face_albedo

    @property
    def vertex_normals(self) -> np.ndarray | None:
        """(V, 3) float32 smoothed unit normals of the fused mesh (`surface_normals`); None: its facets'."""
        return None if self._normals_at is None else self._normals_at.values

    @vertex_normals.setter
    def vertex_normals(self, normals: np.ndarray | None) -> None:
        self._normals_at = (None if normals is None else
                            VertexInterpolator(np.ascontiguousarray(normals, np.float32), self.faces,
                                               what="SplatAppearance.vertex_normals"))

    def surface_normals(self, hits: Hits) -> Hits:
        """hits (on the fused mesh) with the smoothed vertex normals interpolated in their faces
        (`smooth_vertex_normals`) for the surface layers to read: the fused mesh's facets turn
        at the voxel scale (a wet film asks "does this face look up?" of each: on the real capture
        8.7% of the splat's pixels were a dark speck darker than its 3 x 3 median by > 0.03,
        7.0% with these). Without vertex_normals: the hits as they are."""
        if self.vertex_normals is None or len(hits) == 0:
            return hits
        normal = np.array(hits.normal, np.float32)  # weather geometry's faces keep theirs
        own = self._normals_at(hits.face, hits.bary, normal)
        n = normal[own]
        normal[own] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return Hits(hits.t, hits.face, hits.bary, normal, hits.point)

    def mirrored_view(self, tracer, camera: Camera, normal: np.ndarray, offset: float):
        """`contracts.MirroredAppearance`: the frame's ray queries (`tracer`) with the rays that leave
        the plane n.x = offset upward coloured by the splat rendered from `camera` mirrored in it,
        Gaussians above the plane only (`scene.splat_mirror.MirroredTracer`; the fused mesh's
        baked colours where that view does not see the ray's hit). The render is kept for the
        last (camera, plane) asked: a frame's anti-aliasing pass asks again with the same ones.
        mirrored_reflections False: `tracer` itself."""
        from .splat_mirror import MirroredTracer, mirrored_image

        if not self.mirrored_reflections:
            return tracer
        n = np.asarray(normal, np.float64)
        if float(np.asarray(camera.origin, np.float64) @ n) - float(offset) <= 0.0:
            return tracer  # a camera under (or on) the water: its mirror image is no reflection's viewpoint
        c = camera
        key = (np.asarray(c.c2w, np.float64).tobytes(), c.fx, c.fy, c.cx, c.cy, c.width, c.height,
               n.tobytes(), float(offset), self.settings)  # a change of settings renders it again

        def view():  # rendered on the first batch that has an upward ray, once per (camera, plane)
            memo = self._mirror_memo
            if memo is None or memo[0] != key:
                memo = (key, mirrored_image(self.model, camera, normal, offset, settings=self.settings,
                                            tol_m=max(self.occlusion_tol_m, 1e-3)))
                self._mirror_memo = memo
            return memo[1]

        return MirroredTracer(tracer, view, self.surface_normals, normal=n)

    def albedo(self, hits: Hits) -> np.ndarray:
        """The baked colour at each hit (barycentric in its face); the splat's colour is what
        it has for a surface colour. Misses: zeros."""
        out = np.zeros((len(hits), 3), np.float32)
        if len(hits):
            self._colors_at(hits.face, hits.bary, out)
        return out

    def shade(self, tracer, origins, dirs, hits: Hits) -> np.ndarray:
        """Secondary rays: the baked radiance (no sun or sky relighting: it is in the colours)."""
        return self.albedo(hits)

    joint_particles = True
    """The weather's particle Gaussians are rasterized in the splat's own pass, one depth order
    with its Gaussians (`shade_primary(particles=)`), not composited over the finished frame."""

    def render(self, camera: Camera, *, scene_depth: np.ndarray | None = None):
        """The splat alone in `camera` -> `raster.splats.SplatImage`."""
        from ..raster.splats import rasterize_splats

        return rasterize_splats(self.model, camera, scene_depth=scene_depth, settings=self.settings)

    def shade_primary(self, tracer, camera: Camera, origins: np.ndarray, dirs: np.ndarray, hits: Hits, *,
                      particles: list[ParticleSplats] | None = None) -> PrimaryView:
        """The frame's primary pixels from the rasterizer (see the module docstring).

        hits: the primary rays' hits on the tracer's mesh (scene + weather geometry), row-major
        over camera's pixels. Weather geometry in front of the splat occludes it (depth test);
        surface layers (wetness, snow on faces) change the splat's colour where the ray's hit is
        the scene's own mesh. particles: the weathers' particle Gaussians (rain, snowfall), sorted
        with the splat's and composited in the same pass (a drop between two splats lands between
        them), depth-tested against the weather geometry; the view's `particles` layer carries
        them, and rgb, depth and labels are the splat's behind them."""
        n_scene = tracer.scene.n_faces
        hit = hits.hit
        extra = hit & (hits.face >= n_scene)
        h, w = camera.height, camera.width
        sd = (np.where(extra, np.maximum(hits.t - self.occlusion_tol_m, 0.0), np.inf).astype(np.float32).reshape(h, w)
              if extra.any() else None)
        particle_layer = None
        if particles:
            img, own, particle_layer = self._render_joint(camera, sd, particles,
                                                          np.where(extra, hits.t, np.inf).astype(np.float32).reshape(h, w))
        else:
            img = self.render(camera, scene_depth=sd)
            own = img.alpha
        # a: the splat's share of the colour behind the particles (a drop behind a faint splat
        # takes it up); own: the splat's own alpha, which decides whether the splat is seen
        a = img.alpha.reshape(-1)
        own = own.reshape(-1)
        bg = np.empty((len(a), 3), np.float32)
        ex = np.flatnonzero(extra)
        rest = np.flatnonzero(~extra)
        if len(ex):
            bg[ex] = tracer.shade_hits(origins[ex], dirs[ex], hits.take(ex))
        if len(rest):
            bg[rest] = tracer.sky(dirs[rest])
        # 3DGS composites display-referred colours; the pixel's colour is decoded to linear
        # (exact where the splat is opaque, which is where it is seen).
        rgb, rgb_splat = over_background(img.linear_color().reshape(-1, 3), a, bg)
        labels = tracer.labels_of(hits)
        # surface layers (wet films, snow on faces) where the pixel shows the splat (opaque) on
        # the scene's own proxy, at the splat's own surface there (`splat_surface_hits`; or the
        # proxy's hit with its smoothed normals, `surface_normals`: surface_from "proxy")
        surf = np.flatnonzero(hit & ~extra & (own >= OPAQUE))
        if tracer.surface_layers and len(surf):
            if self.surface_from == "splat":  # the proxy's smoothed normals only where the splat gives none
                sub = splat_surface_hits(hits.take(surf), surf, origins, dirs, img.median_depth,
                                         window_px=max(3, round(self.surface_normal_window * w)),
                                         lift=self.occlusion_tol_m * np.asarray(tracer.scene.up, np.float32),
                                         fallback=self.surface_normals)
            else:
                sub = self.surface_normals(hits.take(surf))
            rgb[surf] = shade_surfaces(tracer, origins[surf], dirs[surf], sub, labels[surf], rgb[surf])
        med = img.median_depth.reshape(-1)
        # The splat's median depth where it is opaque; where it is not (alpha < 1/2: the pixel is
        # mostly what lies behind it), the weather geometry's hit, else nothing (the sky), as its
        # label says. The expected depth of a faint wisp there put fog on the whole pixel at the
        # wisp's distance: on the real capture, a sky-coloured outline of every translucent
        # Gaussian in the fogged sky.
        depth = np.where(np.isfinite(med), med, np.where(extra, hits.t, np.inf)).astype(np.float32)
        # a mesh hit the splat leaves transparent shows the sky (the fused mesh is a proxy)
        labels = np.where(~extra & (own < OPAQUE), np.uint8(SKY), labels).astype(np.uint8)
        # ... and its faint splat is a front layer at the splat's expected depth: the media fog
        # it there and the background at its own distance, so a wisp is not turned into fog
        ed = img.depth.reshape(-1)
        faint = np.flatnonzero((a > 0) & (own < OPAQUE) & ~np.isfinite(med) & np.isfinite(ed))
        front = None
        if len(faint):
            front = FrontLayer(faint, np.ascontiguousarray(rgb_splat[faint], np.float32),
                               a[faint].astype(np.float32), ed[faint].astype(np.float32))
        return PrimaryView(np.asarray(rgb, np.float32), depth, labels, front, particle_layer)

    def _render_joint(self, camera: Camera, splat_depth, particles: list[ParticleSplats], particle_depth: np.ndarray):
        """The splat and the particles in one sort (`raster.splats.rasterize_splats_with_particles`)
        -> (the splat's `SplatImage` behind the particles, its own alpha, their `ParticleLayer`)."""
        from ..raster.gaussians import Gaussians
        from ..raster.splats import rasterize_splats_with_particles

        cat = lambda name: np.concatenate([getattr(p, name) for p in particles])  # noqa: E731
        g = Gaussians.from_numpy(cat("positions"), cat("scales"), cat("quats"), cat("opacity"), cat("color"))
        j = rasterize_splats_with_particles(self.model, camera, g, scene_depth=splat_depth,
                                            particle_depth=particle_depth, settings=self.settings)
        return j.splat, j.own_alpha, ParticleLayer(j.layer.color, j.layer.alpha, j.layer.depth)


# --- the primary view's per-pixel glue: numba passes, numpy references beside them -----------------
def over_background(lin: np.ndarray, a: np.ndarray, bg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The splat's linear colour lin (N, 3) of alpha a (N,) over the background bg (N, 3), all
    float32 -> (rgb, rgb_splat) (N, 3) float32: rgb_splat = lin a, rgb = rgb_splat + (1 - a) bg.
    One parallel pass (numba; the numpy chain `over_background_reference` made four (N, 3)
    temporaries a frame); the same float32 operations, bit-identical (tested)."""
    lin, a, bg = (np.ascontiguousarray(x, np.float32) for x in (lin, a, bg))
    rgb, rgb_splat = np.empty_like(lin), np.empty_like(lin)
    _over_background_kernel(lin, a, bg, rgb, rgb_splat)
    return rgb, rgb_splat


@numba.njit(parallel=True, cache=True)
def _over_background_kernel(lin, a, bg, rgb, rgb_splat):
    """`over_background_reference` per pixel."""
    one = np.float32(1.0)
    for i in numba.prange(lin.shape[0]):
        for k in range(3):
            s = lin[i, k] * a[i]
            rgb_splat[i, k] = s
            rgb[i, k] = s + (one - a[i]) * bg[i, k]


def over_background_reference(lin: np.ndarray, a: np.ndarray, bg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`over_background` in numpy (the kernel's reference)."""
    rgb = lin * a[:, None]
    rgb_splat = rgb.copy()
    rgb += (1.0 - a[:, None]) * bg
    return rgb, rgb_splat


def median_points(origins: np.ndarray, dirs: np.ndarray, med: np.ndarray) -> np.ndarray:
    """The points origins + med dirs (N, 3) float32 at the splat's median depth med (N,) along
    each ray (origins (N, 3) or a broadcast view of one), zeros where med is not finite. float32
    input: one parallel pass (numba), bit-identical to `median_points_reference`; else the
    reference."""
    o = np.broadcast_to(origins, dirs.shape)
    if not all(np.asarray(x).dtype == np.float32 for x in (o, dirs, med)):
        return median_points_reference(origins, dirs, med)
    out = np.empty(dirs.shape, np.float32)
    _median_points_kernel(o, dirs, med, out)
    return out


@numba.njit(parallel=True, cache=True)
def _median_points_kernel(o, dirs, med, out):
    """`median_points_reference` per ray."""
    for i in numba.prange(dirs.shape[0]):
        m = med[i]
        fin = np.isfinite(m)
        for k in range(3):
            out[i, k] = o[i, k] + m * dirs[i, k] if fin else np.float32(0.0)


def median_points_reference(origins, dirs, med):
    """`median_points` in numpy (the kernel's reference)."""
    valid = np.isfinite(med)
    o = np.broadcast_to(origins, dirs.shape)
    return np.where(valid[:, None], o + np.where(valid, med, 0)[:, None] * dirs, 0).astype(np.float32)


def shade_surfaces(tracer, origins: np.ndarray, dirs: np.ndarray, hits: Hits, labels: np.ndarray,
                   rgb: np.ndarray) -> np.ndarray:
    """rgb (K, 3) of K rays' hits on the scene's own surface through every surface layer of
    `tracer` in turn (wet films, snow on faces: `WeatherLayer.shade_surface`) -> the new (K, 3).
    The splat's primary pixels and the mirrored view's answered rays (`splat_mirror`) both."""
    for layer in tracer.surface_layers:
        rgb = layer.shade_surface(tracer, origins, dirs, hits, labels, rgb)
    return rgb


def splat_surface_hits(hits: Hits, pixels: np.ndarray, origins: np.ndarray, dirs: np.ndarray, median_depth: np.ndarray,
                       *, window_px: int, lift, fallback=None) -> Hits:
    """hits (K,) of the frame's `pixels` (K,) (row-major ids into median_depth (H, W), the splat's
    median depth along each ray; origins, dirs (H W, 3)) placed on the splat's own surface:
    the point at its median depth raised by `lift` (3,) (the fused proxy's tolerance along up:
    the shelter map's first surface is the proxy's, within about that of the splat's), and the
    normal of the median-depth surface over window_px (`depth_normals`), toward the camera.
    Pixels without a median (or a normal) keep their proxy hit, through `fallback` (Hits ->
    Hits, the proxy's smoothed normals: `SplatAppearance.surface_normals`) when given, asked of
    those pixels only. Face and barycentrics stay the proxy's (its baked colour, its labels)."""
    h, w = median_depth.shape
    med = median_depth.reshape(-1)
    valid = np.isfinite(med)
    pts = median_points(origins, dirs, med)
    nrm = depth_normals(pts.reshape(h, w, 3), median_depth, pixels, window_px=window_px)
    d = dirs[pixels]
    nrm = np.where((np.einsum("ij,ij->i", nrm, d) > 0)[:, None], -nrm, nrm)
    ok = valid[pixels] & (np.abs(nrm).sum(1) > 0)
    rest = np.flatnonzero(~ok)
    if fallback is not None and len(rest):
        back = fallback(hits.take(rest))
        normal = hits.normal.copy()
        normal[rest] = back.normal
        hits = Hits(hits.t, hits.face, hits.bary, normal, hits.point)
    return Hits(hits.t, hits.face, hits.bary, np.where(ok[:, None], nrm, hits.normal).astype(np.float32),
                np.where(ok[:, None], pts[pixels] + np.asarray(lift, np.float32), hits.point).astype(np.float32))


# --- the scene frame --------------------------------------------------------------------------------
FRAME_FUSION_WIDTH = 128
"""Width of each depth render of the coarse fusion the scene frame is estimated from, pixels."""


def splat_frame(model, cameras: list[Camera], config: SplatSceneConfig, *, where: str = "splat",
                backend: str = "auto") -> SceneFrame:
    """The SceneFrame of a splat in its file's frame (`model`: a `SplatModel` with no transform;
    `cameras`: its training cameras in the same frame, may be empty).

    The Gaussians' median depth at up to `config.frame_views` views (the cameras, else two rings
    around the Gaussians' box) is fused into a coarse TSDF (`frame_resolution` voxels across, so
    the unknown unit does not matter) and `scene.source_frame` estimates up, ground and scale
    from that mesh and the cameras, exactly as for a mesh with cameras. A .ply alone has no
    metric cue at all: its size is assumed (`geometry.scene_frame.ASSUMED_SCENE_EXTENT_M`) and
    said so on stderr; `config.up` / `config.metres_per_unit` override."""
    box = fusion_box(model, config.bounds_quantile)
    voxel = float((box[1] - box[0]).max()) / config.frame_resolution
    if cameras:
        pick = np.unique(np.linspace(0, len(cameras) - 1, min(len(cameras), config.frame_views)).round().astype(int))
        views = [_fusion_size(cameras[i], FRAME_FUSION_WIDTH) for i in pick]
    else:
        views = views_around(box, config.frame_views, width=FRAME_FUSION_WIDTH, height=round(0.75 * FRAME_FUSION_WIDTH))
    fused = fuse_splat_mesh(model, views, box, voxel_m=voxel, trunc_m=config.trunc_voxels * voxel, bake=False)
    if len(fused.faces) == 0:
        raise ConfigError(f"{where}: the splat's fused depth gave no surface to estimate the scene frame from "
                          "(no opaque Gaussians seen by the views)")
    c2w = np.array([c.c2w for c in cameras]) if cameras else None
    # Without cameras, up is measured only by the fused mesh's planes; where they are unsure, the
    # file's SfM frame decides (COLMAP's -y, `SFM_UP`). Cameras measure it: no convention then.
    convention = None if cameras else (SFM_UP, SFM_UP_CONFIDENCE, "the file's -y: a 3DGS file keeps its SfM (COLMAP) "
                                                                    "world frame, whose up is -y for an upright first photo")
    return source_frame(fused.vertices, fused.faces, None, cameras_c2w=c2w, up=config.up,
                        metres_per_unit=config.metres_per_unit, where=where, backend=backend, unitless=True,
                        up_convention=convention)


def _fusion_size(cam: Camera, width: int) -> Camera:
    """cam resized to `width` pixels across, its aspect kept (at least 2 x 2)."""
    return cam.resized(width, max(2, round(width * cam.height / cam.width)))


# --- fused mesh -------------------------------------------------------------------------------------
def fusion_box(model, quantile: float) -> np.ndarray:
    """(2, 3) box over the [q, 1 - q] quantiles of the means, padded by 5% (at least 1 cm)."""
    if len(model) == 0:
        raise ConfigError("splat: no Gaussians")
    lo = np.quantile(model.means, quantile, axis=0)
    hi = np.quantile(model.means, 1 - quantile, axis=0)
    pad = np.maximum(0.05 * (hi - lo), 0.01)
    return np.stack([lo - pad, hi + pad])


def views_around(box: np.ndarray, n: int, *, width: int, height: int) -> list[Camera]:
    """n views on two rings around the box's centre, looking at it: 2/3 of them from 20 degrees
    up, the rest from 50, at 0.8 of the box's horizontal half-diagonal beyond it."""
    lo, hi = np.asarray(box, np.float64)
    centre = 0.5 * (lo + hi)
    r = 0.5 * float(np.linalg.norm((hi - lo)[:2])) * 1.8 + 1e-3
    cams = []
    n1 = max(1, (2 * n) // 3)
    for i in range(n):
        ring, k, m = (0, i, n1) if i < n1 else (1, i - n1, n - n1)
        elev = np.radians(20 if ring == 0 else 50)
        a = 2 * np.pi * (k + 0.5 * ring) / max(m, 1)
        eye = centre + r * np.array([np.cos(a) * np.cos(elev), np.sin(a) * np.cos(elev), np.sin(elev)])
        cams.append(Camera.look_at(eye, centre, width=width, height=height, fov_y_deg=50.0))
    return cams


def orbit_around(box: np.ndarray) -> CameraPath:
    """The default path of a splat without training cameras: the lower ring of `views_around`
    (20 degrees up, 0.9 of the box's horizontal diagonal out) as an orbit in time at the
    project's orbit speed (`cameras.ORBIT_SPEED_DEG_S`), so frames have a physical camera speed
    (the views themselves, as a list, were 34 m apart at 1/24 s on the real capture: 814 m/s of
    motion blur on rain)."""
    lo, hi = np.asarray(box, np.float64)
    centre = 0.5 * (lo + hi)
    r = 0.5 * float(np.linalg.norm((hi - lo)[:2])) * 1.8 + 1e-3
    elev = np.radians(20)
    return orbit_camera_path(centre, radius_m=r * np.cos(elev), height_m=r * np.sin(elev),
                             angular_speed_deg_s=ORBIT_SPEED_DEG_S, fov_y_deg=50.0)


@dataclass(frozen=True)
class FusedSplatMesh:
    """vertices (V, 3) float32, faces (F, 3) int64, vertex_colors (V, 3) linear, and the fusion's
    record: voxel_m, views, seen share of vertices."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    stats: dict


def fuse_splat_mesh(model, cameras: list[Camera], box: np.ndarray, *, voxel_m: float, trunc_m: float,
                    settings=None, bake: bool = True) -> FusedSplatMesh:
    """The splat's median depth at `cameras`, fused into a TSDF over `box`, marching cubes, and
    vertex colours baked from the same renders (bake=False: a neutral grey, for geometry only)."""
    from ..geometry.tsdf import fuse_depths, tsdf_mesh
    from ..raster.splats import SplatSettings, rasterize_splats, ray_norms

    settings = SplatSettings() if settings is None else settings
    renders = [rasterize_splats(model, cam, settings=settings) for cam in cameras]
    zdepths = [np.where(np.isfinite(r.median_depth), r.median_depth / ray_norms(c), np.inf).astype(np.float32)
               for r, c in zip(renders, cameras)]
    grid = fuse_depths(box, voxel_m, trunc_m, cameras, zdepths)
    v, f = tsdf_mesh(grid)
    if bake:
        colors, seen = bake_vertex_colors(v, cameras, renders, zdepths, tol_m=2.0 * voxel_m)
    else:
        colors, seen = np.full((len(v), 3), 0.5, np.float32), 0.0
    stats = {"voxel_m": float(voxel_m), "trunc_m": float(trunc_m), "views": len(cameras),
             "grid": list(grid.values.shape), "faces": int(len(f)), "vertices_seen": float(seen)}
    return FusedSplatMesh(v, f, colors, stats)


def bake_vertex_colors(vertices: np.ndarray, cameras: list[Camera], renders, zdepths, *, tol_m: float):
    """Mean linear colour of each vertex over the views whose splat render sees it (opaque
    there, its z within tol_m of the rendered median z). Unseen vertices take the mean seen
    colour. -> ((V, 3) float32, share of vertices seen)."""
    from ..raster.splats import unpremultiplied_linear

    v = np.asarray(vertices, np.float64)
    acc = np.zeros((len(v), 3))
    cnt = np.zeros(len(v))
    for cam, img, zd in zip(cameras, renders, zdepths):
        w2c = cam.w2c
        p = v @ w2c[:3, :3].T + w2c[:3, 3]
        z = p[:, 2]
        ok = z > 1e-6
        u = np.where(ok, cam.fx * p[:, 0] / np.where(ok, z, 1) + cam.cx, -1)
        vv = np.where(ok, cam.fy * p[:, 1] / np.where(ok, z, 1) + cam.cy, -1)
        px, py = np.floor(u).astype(np.int64), np.floor(vv).astype(np.int64)
        ok &= (px >= 0) & (py >= 0) & (px < cam.width) & (py < cam.height)
        idx = np.flatnonzero(ok)
        a = img.alpha[py[idx], px[idx]]
        vis = (a >= OPAQUE) & (np.abs(zd[py[idx], px[idx]] - z[idx]) <= tol_m)
        idx, a = idx[vis], a[vis]
        acc[idx] += unpremultiplied_linear(img.rgb[py[idx], px[idx]], a)
        cnt[idx] += 1
    seen = cnt > 0
    out = np.empty((len(v), 3), np.float32)
    mean = acc[seen].sum(0) / cnt[seen].sum() if seen.any() else np.full(3, 0.5)
    out[seen] = acc[seen] / cnt[seen, None]
    out[~seen] = mean
    return out, (float(seen.mean()) if len(v) else 0.0)


# --- loading ----------------------------------------------------------------------------------------
def load_splat_scene(path: str | Path, *, backend: str = "auto", config: SplatSceneConfig = SplatSceneConfig()) -> Scene:
    """The Scene of a 3DGS .ply (either layout; `io.splat`), with `cameras.json` beside it if any,
    brought into the scene frame (`splat_frame`: estimated, or as `config` gives it)."""
    from ..io.splat import read_inria_cameras, read_splat
    from ..raster.splats import SplatModel

    path = Path(path)
    data = read_splat(path)
    if len(data) == 0:
        raise ConfigError(f"{path}: a splat with no Gaussians")
    cam_file = path.parent / CAMERAS_JSON
    src_cams = read_inria_cameras(cam_file) if cam_file.is_file() else []
    frame = splat_frame(SplatModel.from_data(data), src_cams, config, where=str(path), backend=backend)
    model = SplatModel.from_data(data, frame.matrix)
    cams = [camera_to_scene(c, frame) for c in src_cams]
    scene = splat_scene(model, cams, name=str(path), config=config, backend=backend,
                        frame={"transform": frame.matrix.tolist(), "scene_frame": frame.to_dict()})
    scene.frame = frame
    return scene


def frame_settings(config: SplatSceneConfig):
    """The `raster.splats.SplatSettings` a splat scene's frames are rasterized with: the trainer's,
    with the config's level of detail."""
    from ..raster.splats import SplatSettings

    return SplatSettings(lod_px=float(config.lod_px))


def splat_scene(model, cameras: list[Camera], *, name: str, config: SplatSceneConfig = SplatSceneConfig(),
                backend: str = "auto", frame: dict | None = None) -> Scene:
    """A Scene from a `SplatModel` in the scene frame and its training cameras (may be empty:
    views around the Gaussians are fused instead)."""
    box = fusion_box(model, config.bounds_quantile)
    voxel = config.voxel_m or float((box[1] - box[0]).max()) / config.max_resolution
    if cameras:
        fusion = [_fusion_size(c, config.fusion_width) for c in cameras]
    else:
        fusion = views_around(box, config.fusion_views, width=config.fusion_width,
                              height=max(2, round(config.fusion_width * 0.75)))
    fused = fuse_splat_mesh(model, fusion, box, voxel_m=voxel, trunc_m=config.trunc_voxels * voxel)
    if len(fused.faces) == 0:
        raise ConfigError(f"{name}: the splat's fused depth gave no surface (no opaque Gaussians seen by the views)")

    def camera_path(n, width, height):  # a capture's camera list: n of them, spread over it
        idx = np.linspace(0, len(cameras) - 1, n).round().astype(int)
        return [cameras[i].resized(width, height) for i in idx]

    return Scene(
        name=name,
        vertices=fused.vertices,
        faces=fused.faces,
        face_labels=np.full(len(fused.faces), LABELS["building"], np.uint8),
        appearance=SplatAppearance(model, fused.vertex_colors, fused.faces, frame={
            **(frame or {}), "fusion": fused.stats, "fusion_cameras": CAMERAS_JSON if cameras else "views around"},
            occlusion_tol_m=1.5 * voxel,
            vertex_normals=smooth_vertex_normals(fused.vertices, fused.faces, config.normal_smoothing),
            mirrored_reflections=config.mirrored_reflections, surface_from=config.surface_from,
            restyle_per_face=config.restyle_per_face,
            surface_normal_window=config.surface_normal_window, settings=frame_settings(config)),
        camera_path=camera_path if cameras else orbit_around(box),
        backend=backend,
    )
