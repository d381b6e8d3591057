"""A Scene from a `geoweather reconstruct` run: the extracted mesh for rays, the field for colour.

Embree answers every ray question against the mesh the field was extracted into (`mesh.ply` of
the run, with its semantic labels); the colour of a hit is the field's, from a short volume render
in a narrow band around the hit (`field.pipeline.render_band`) instead of marching the whole ray.
Weathers see an ordinary Scene: fog, flood, snow and rain work on it unchanged. The run's mesh
and cameras are brought into the scene frame (`Scene.frame`); the field stays in the run's own
coordinates, and `FieldAppearance` takes each ray back into them.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..config import ConfigError, check_positive
from ..field.extract import UNLABELLED_FACE, _compact, inside_box
from ..geometry.scene_frame import Estimate, SceneFrame
from ..rays import Hits, RayCaster
from .scene import Scene, camera_to_scene, depth_scale_of, source_frame
from ..field.background import check_background_options

MESH_NAME = "mesh.ply"
BACKGROUND_DEPTH_LEVEL = 0.8
"""`FieldAppearance.background_depth_level`'s default: where the shell's transmittance first
falls to 0.8 is a missed pixel's depth. Measured on the fox (/work/s12/foxlook/diag.py: views
0/21/37/39 at 135x240, the pixels whose ray leaves the box before the wall plane fitted as a
diagnostic): depth / the wall's distance, median 1.36/1.16/1.37/1.35 at the median crossing
(0.5), 1.02/0.91/0.96/1.01 at 0.8, 0.96/0.86/0.90/0.96 at 0.9 (farther levels pull it in front
of the wall); within 10 % of it 12/32/17/13 % of those pixels at 0.5, 58/40/49/75 % at 0.8. It
cannot mend pixels where the wall lies inside the box but the mesh has a hole (the shell starts
at the box exit, past the wall): their depth stays >= the exit (1.3-1.6x the wall, median)."""


@dataclass(frozen=True)
class BandConfig:
    """The narrow band a hit is shaded from."""

    half_width_m: float | None = None
    """Half the band's length along the ray, metres, around the mesh hit. None: two voxels of the
    run's extraction (`extract.json`), 0.25 m without one. The mesh lies within about a voxel of
    the field's surface (marching cubes on a voxel grid of a soft density), so a band narrower
    than that shades some hits from the wrong side of the surface."""
    n_samples: int = 8
    """Volume-rendering samples in the band."""
    fallback_opacity: float = 0.5
    """A hit whose band the field leaves more transparent than this lies off the field's surface
    (a sheet depth fusion left in front of it, seen from a view unlike the training views): that
    ray is volume-rendered whole instead. 0: never (the colour at the hit point where the band is
    empty)."""
    chunk: int = 1 << 15
    """Rays per field query (bounds memory)."""

    def __post_init__(self) -> None:
        if self.half_width_m is not None:
            check_positive("band.half_width_m", self.half_width_m)
        if int(self.n_samples) < 1:
            raise ConfigError(f"band.n_samples: must be >= 1, got {self.n_samples}")
        if not 0.0 <= self.fallback_opacity <= 1.0:
            raise ConfigError(f"band.fallback_opacity: must be in [0, 1], got {self.fallback_opacity}")


class FieldAppearance:
    """The Appearance protocol over a trained field: `shade` renders the band around each hit.

    The field's colour is radiance with the capture's lighting in it, so `shade` ignores the
    scene's sun and sky; `albedo` is the field's colour seen head-on (view along -normal), the
    closest thing it has to a surface colour.
    """

    albedo_is_radiance = True
    """`albedo` is the field's radiance queried at a mesh point, not a reflectance: a weather
    that restyles colours (the snow's winter look) works on the shaded pixel instead."""

    fused_sky = False
    """No fused kernel: the tracer shades through `shade` and answers misses with the sky, or
    with `shade_misses` where the run has an outer shell and `background` is "shell"."""

    extracted_surface = True
    """The mesh is extracted from the field (TSDF / marching cubes): its facets turn at the voxel
    scale, so what asks which way it faces (where snow lies: `Snow.exposure_smoothing`) reads
    normals smoothed over a neighbourhood."""

    def __init__(self, bundle, band: BandConfig = BandConfig(), frame: SceneFrame | None = None,
                 voxel_m: float | None = None, background: str = "shell", background_samples: int | None = None,
                 background_depth_level: float = BACKGROUND_DEPTH_LEVEL, shell_mesh: bool = False,
                 training_cameras: Sequence = ()):
        if band.half_width_m is None:  # no run to size it from (load_field_scene sizes it)
            band = replace(band, half_width_m=0.25)
        opts = check_background_options(background, background_samples, background_depth_level)
        for name in ("background", "background_depth_level"):  # None given: no default here (review small-3)
            if name not in opts:
                raise ConfigError(f"{name}: needed here (no default for a field appearance), got None")
        self.bundle = bundle
        self.band = band
        self.background = background if getattr(bundle, "has_shell", False) else "sky"
        """What a ray that misses the mesh shows (BACKGROUNDS): "shell" where the run has an outer
        shell, else "sky"."""
        self.background_samples = background_samples
        """Samples a missed ray takes through the shell; None: the count it was trained with
        (`render_outer`'s, the reference)."""
        self.background_depth_level = float(background_depth_level)
        """The shell's transmittance at which a missed ray's depth is read (`outer.shell_view`):
        0.5, its median crossing (the reference); BACKGROUND_DEPTH_LEVEL by default."""
        self.shell_mesh = bool(shell_mesh)
        """Whether the scene's mesh keeps the shell's extracted faces (`load_field_scene`)."""
        self.frame = SceneFrame() if frame is None else frame
        """The scene frame of the run: rays arrive in it and are taken back to the field's frame
        (the band's half width is in the field's units, like the extraction voxel it comes from)."""
        self.voxel_m = None if voxel_m is None else float(voxel_m) * self.frame.scale
        """The extraction's voxel (extract.json's voxel_m, given in the field's units) in scene
        metres: the scale of the mesh's artefacts (`Snow.fall_clearance_voxels`); None: unknown."""
        self.training_cameras = list(training_cameras)
        """The cameras the field was trained from, in the field's frame: the sightlines whose
        evidence says which density is a roof (`shelter`); [] where the run lists none."""
        self._shelters: dict = {}

    def _to_field(self, origins: np.ndarray, dirs: np.ndarray, t: np.ndarray | None = None):
        """Scene-frame rays -> the field's frame: origins (N, 3), unit dirs (N, 3), distances (N,)."""
        fr = self.frame
        if fr.is_identity:
            return origins, dirs, t
        o = fr.points_to_source(np.asarray(origins, np.float64).reshape(-1, 3)).astype(np.float32)
        d = fr.dirs_to_source(dirs).astype(np.float32)
        return o, d, None if t is None else (np.asarray(t, np.float64) / fr.scale).astype(np.float32)

    @torch.no_grad()
    def shade(self, tracer, origins: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
        from ..field.pipeline import render_band

        out = np.zeros((len(hits), 3), np.float32)
        idx = np.flatnonzero(hits.hit)  # misses: zeros (the tracer puts sky there), no queries
        if len(idx) == 0:
            return out
        o = np.broadcast_to(np.asarray(origins, np.float32), np.asarray(dirs).shape)
        o, dirs, t_hit = self._to_field(o[idx], np.asarray(dirs, np.float32)[idx], hits.t[idx])
        dev = self.bundle.aabb.device
        for s in range(0, len(idx), self.band.chunk):
            sel = slice(s, s + self.band.chunk)
            rgb, _ = render_band(
                self.bundle,
                torch.from_numpy(np.ascontiguousarray(o[sel], np.float32)).to(dev),
                torch.from_numpy(np.ascontiguousarray(dirs[sel], np.float32)).to(dev),
                torch.from_numpy(np.ascontiguousarray(t_hit[sel], np.float32)).to(dev),
                half_width_m=self.band.half_width_m,
                n_samples=self.band.n_samples,
                fallback_opacity=self.band.fallback_opacity,
            )
            out[idx[sel]] = rgb.cpu().numpy()
        return out

    @property
    def field_voxel_m(self) -> float | None:
        """The field's own resolution in scene metres: a voxel grid's current vertex spacing (a
        run whose budget ended before its last upsample is coarser than its `final_voxel_m`), else
        the extraction's voxel (`voxel_m`); None: neither known."""
        from ..field.voxel import VoxelField

        f = self.bundle.field
        return float(f.voxel_m) * self.frame.scale if isinstance(f, VoxelField) else self.voxel_m

    @property
    def fast_transmittance(self) -> bool:
        """Whether `transmittance` runs the compiled pass (a voxel grid on CPU with its `fast` on),
        not the torch reference (a hash field: every sample a network query, minutes for a snow
        cover's millions of rays; `Snow.fall_test` "auto" asks the mesh there)."""
        from ..field.render import has_fused_transmittance

        return has_fused_transmittance(self.bundle)

    @torch.no_grad()
    def transmittance(self, points: np.ndarray, dirs: np.ndarray, *, start_m: float, step_m: float,
                      t_stop: float = 0.0, fast: bool = True) -> np.ndarray:
        """(N,) float32 transmittance of the trained field along rays from scene points (N, 3) in
        unit directions (N, 3), from `start_m` along each ray to where it leaves the field's box, in
        steps of `step_m` (scene metres): what a flake falling along -dirs meets of the scene on
        its way to the points, read from the field instead of the extracted mesh (whose fur is a
        stack of sheets; `Snow.field_transmittance_min`). A ray stops once it falls under t_stop
        (below it only `< t_stop` is exact). fast: a voxel grid's compiled pass on CPU
        (`field.render.transmittance`); else, and for other fields, the reference
        (`render.transmittance_reference`)."""
        from ..field.render import transmittance

        n = len(points)
        if n == 0:
            return np.zeros(0, np.float32)
        o, d, _ = self._to_field(np.asarray(points, np.float32), np.asarray(dirs, np.float32))
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        s = self.frame.scale
        ot, dt = torch.from_numpy(np.ascontiguousarray(o, np.float32)), torch.from_numpy(np.ascontiguousarray(d, np.float32))
        start = torch.full((n,), float(start_m) / s, dtype=torch.float32)
        dev = self.bundle.aabb.device
        return transmittance(ot.to(dev), dt.to(dev), start.to(dev), self.bundle, step=float(step_m) / s, t_stop=t_stop, fused=fast)

    def shelter(self, *, past_m: float, progress: bool = True, **config) -> "Shelter | None":
        """The density the training photos attest (`field.shelter`: baked at `cells`, marched along
        every training camera's sightlines, roof where reached and not seen past `past_m` scene
        metres further; `config`: `ShelterConfig`'s fields), built once per setting and kept;
        None where the run has no training cameras (nothing attests any density: the caller falls
        back to the mesh)."""
        from ..field.shelter import ShelterConfig

        config = ShelterConfig(**config)
        if not self.training_cameras:
            return None
        key = (config, float(past_m))
        if key not in self._shelters:
            self._shelters[key] = Shelter.build(self, config, past_m, progress=progress)
        return self._shelters[key]

    def baked_density(self, cells: int) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The field's density on `cells` cubic cells along its box (`field.shelter.bake_density`):
        (sigma (nx, ny, nz) per field unit, the grid's corner lo (3,), the cell, field units; the
        seconds the bake took). Not kept: the roof `shelter` builds from it is (the bake would
        travel with a pickled scene: final read B7)."""
        import time

        from ..field.shelter import bake_density

        t0 = time.perf_counter()
        sigma, lo, voxel = bake_density(self.bundle, cells)
        return sigma, lo, voxel, time.perf_counter() - t0

    def smoothed_normals(self, points: np.ndarray, sigma_m: float) -> np.ndarray | None:
        """(N, 3) float32 unit normals at scene points (N, 3): -grad of the field's density blurred
        by a Gaussian of `sigma_m` scene metres (`blurred_density_normals`), the field's own account
        of which way its surface faces at that scale, in the scene frame; a zero vector where the
        blurred density is flat (no surface within reach). None: the field is not a voxel grid (no
        vertex grid to blur)."""
        from ..field.voxel import VoxelField

        f = self.bundle.field
        if not isinstance(f, VoxelField):
            return None
        fr = self.frame
        p = fr.points_to_source(np.asarray(points, np.float64).reshape(-1, 3))
        g = blurred_density_normals(voxel_density_grid(f), f.aabb.cpu().numpy().astype(np.float64), p, sigma_m / fr.scale)
        if fr.is_identity:
            return g.astype(np.float32)
        n = fr.points_to_scene(p + g) - fr.points_to_scene(p)  # the frame's rotation (its scale divided out below)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(norm > 0, n / np.maximum(norm, 1e-30), 0.0).astype(np.float32)

    def describe(self) -> dict:
        """What this appearance shows, for the run manifest: the background rays that miss the
        mesh show (as resolved: "sky" for a run without a shell whatever was asked), its samples
        and whether the shell's faces are geometry."""
        return {"kind": "field", "background": self.background, "background_samples": self.background_samples,
                "background_depth_level": self.background_depth_level, "shell_mesh": self.shell_mesh, "has_shell": bool(getattr(self.bundle, "has_shell", False))}

    @property
    def shade_misses(self):
        """The tracer's hook for rays that miss the mesh (`Tracer._misses`): `_shade_shell` with
        background "shell", None with "sky" (the tracer's sky alone, as before the hook)."""
        return self._shade_shell if self.background == "shell" else None

    @torch.no_grad()
    def _shade_shell(self, origins: np.ndarray, dirs: np.ndarray, sky: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What rays that miss the mesh see past the field's box, as the capture shows it: the
        outer shell (`field.outer.shell_view`, from where each ray leaves the box) composited
        over `sky` (M, 3), the frame's sky, so a clear frame shows the learned wall and an
        overcast one its own sky behind it; and where the shell's transmittance first falls to
        `background_depth_level` (M,), scene metres,
        inf where the shell leaves more than half the light through (the sky's depth): fog
        thickens with it and particles behind it are hidden. Appearance only, never geometry:
        no ray question (shadows, the flood's reflections' hits, where snow lands) sees it, so
        the flood's water is not stopped by it: where the wall is only the shell the water plane
        runs on past the wall toward the horizon (the fox's views 0 and 37, lower right); the
        box's own field along the ray is not added (the mesh is its surface, and it missed).
        origins, dirs: (M, 3) scene frame."""
        from ..field.extract import shell_start
        from ..field.outer import shell_view

        rgb = np.empty((len(dirs), 3), np.float32)
        dist = np.full(len(dirs), np.inf, np.float32)
        if len(dirs) == 0:
            return rgb, dist
        o = np.broadcast_to(np.asarray(origins, np.float32), np.asarray(dirs).shape)
        o, d, _ = self._to_field(np.array(o), np.asarray(dirs, np.float32))
        b, dev = self.bundle, self.bundle.aabb.device
        for s in range(0, len(d), self.band.chunk):
            sel = slice(s, s + self.band.chunk)
            ot = torch.from_numpy(np.ascontiguousarray(o[sel], np.float32)).to(dev)
            dt = torch.from_numpy(np.ascontiguousarray(d[sel], np.float32)).to(dev)
            c, t = shell_view(b.outer, ot, dt, b.field.view_code(dt), shell_start(b, ot, dt),
                              torch.from_numpy(np.ascontiguousarray(sky[sel], np.float32)).to(dev),
                              n_samples=self.background_samples, depth_level=self.background_depth_level)
            rgb[sel] = c.cpu().numpy()
            dist[sel] = t.cpu().numpy() * np.float32(self.frame.scale)
        return rgb, dist

    @torch.no_grad()
    def albedo(self, hits: Hits) -> np.ndarray:
        from ..field.extract import query_field

        out = np.zeros((len(hits), 3), np.float32)
        idx = np.flatnonzero(hits.hit)
        if len(idx):
            p, n, _ = self._to_field(hits.point[idx], hits.normal[idx])
            out[idx] = query_field(self.bundle.field, p, -n, self.band.chunk, lambda q: q.rgb).numpy()
        return out


class Shelter:
    """A trained field's roof density (`field.shelter.Evidence.roof`) asked from the scene frame:
    `transmittance` of scene rays through it. stats: the evidence's counts, the bake's and the
    sightlines' seconds, the seen-past distance in scene metres and in the field's units, and
    whether that rests on an assumed scale."""

    def __init__(self, appearance: "FieldAppearance", evidence, roof: np.ndarray, stats: dict):
        self.appearance = appearance
        self.evidence = evidence
        """The evidence's grid corner and cell (`lo`, `voxel`) and config; its counts and baked
        density are dropped once the roof is made (84 MB on the fox at 256 cells: a distributed
        run pickles the prepared layers to its workers; `field.shelter.build_evidence` keeps them)."""
        self.roof = roof
        self.stats = stats

    @classmethod
    def build(cls, appearance: "FieldAppearance", config, past_m: float, *, progress: bool = True) -> "Shelter":
        import time

        from tqdm import tqdm

        from ..field.shelter import build_evidence
        from ..geometry.scene_frame import ASSUMED_SCALES

        check_positive("evidence past_m", past_m, allow_zero=True)
        fr = appearance.frame
        cams = appearance.training_cameras
        bar = tqdm(total=len(cams) + 2, desc="snow: roof evidence", unit="step", delay=1.0, leave=False, disable=not progress)
        t0 = time.perf_counter()
        sigma, lo, voxel, bake_s = appearance.baked_density(config.cells)  # the bar: the bake, each camera, the second pass
        bar.update(1)
        ev = build_evidence(sigma, lo, voxel, cams, past=float(past_m) / fr.scale, config=config, progress=bar)
        bar.close()
        roof = ev.roof()
        ev = replace(ev, sigma=np.zeros((0, 0, 0), np.float32), reached=None, seen_past=None, hidden_attested=None,
                      hidden_unattested=None)
        assumed = fr.scale_est.method in ASSUMED_SCALES
        stats = {**ev.stats, "bake_s": bake_s, "cell_m": voxel * fr.scale, "past_m": float(past_m),
                 "past_scale": f"assumed ({fr.scale_est.method}): {past_m:g} m is {past_m / fr.scale:.4g} field units only as far "
                               "as that guess of the metres holds" if assumed else fr.scale_est.method,
                 "reach_t": config.reach_t, "share": config.share, "enclosed": config.enclosed, "rays_per_cell": config.rays_per_cell,
                 "cross_cos": config.cross_cos, "normal_blur": config.normal_blur}
        return cls(appearance, ev, roof, stats)

    def transmittance(self, points: np.ndarray, dirs: np.ndarray, *, start_m: float, t_min: float = 0.0) -> np.ndarray:
        """(N,) float64 transmittance of the roof density along scene rays from points (N, 3) in
        unit dirs (N, 3), from `start_m` (scene metres) along each to the grid's box; stopped
        under t_min (`field.shelter.fall_transmittance`)."""
        from ..field.shelter import fall_transmittance

        if len(points) == 0:
            return np.zeros(0)
        fr = self.appearance.frame
        o = fr.points_to_source(np.asarray(points, np.float64).reshape(-1, 3))
        d = fr.dirs_to_source(np.asarray(dirs, np.float64).reshape(-1, 3)).astype(np.float64)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        ev = self.evidence
        return fall_transmittance(self.roof, ev.lo, ev.voxel, o, d, start=float(start_m) / fr.scale, t_min=t_min)


def voxel_density_grid(f) -> np.ndarray:
    """A `voxel.VoxelField`'s density per unit length at its vertices, (nx, ny, nz) float64."""
    raw = f.density_grid.detach().cpu().numpy()[:, 0].astype(np.float64).reshape(f.shape)
    return np.logaddexp(0.0, raw + f.shift) / f.final_voxel_m  # softplus, as `VoxelField._activate`


def blurred_density_normals(sigma: np.ndarray, aabb: np.ndarray, points: np.ndarray, blur: float) -> np.ndarray:
    """-grad (G_blur * sigma) / |...| at points (N, 3): sigma (nx, ny, nz) a density on the vertex
    grid spanning aabb (2, 3), G a Gaussian of standard deviation `blur` (the same units),
    convolved on the grid (`scipy.ndimage.gaussian_filter`, 4 sigma, edges held), differentiated
    by central differences and read trilinearly. -> (N, 3) float64, zero rows where the blurred
    density is flat (gradient under 1e-9 of its largest). `blurred_density_normals_reference` is
    its definition (the convolution's gradient summed over vertices at each point)."""
    from scipy.ndimage import gaussian_filter

    from ..field.voxel import trilinear

    shape = np.asarray(sigma.shape)
    h = (aabb[1] - aabb[0]) / (shape - 1)
    b = gaussian_filter(sigma, sigma=blur / h, mode="nearest", truncate=4.0)
    g = np.stack(np.gradient(b, *h), -1).reshape(-1, 3)
    u = (np.asarray(points, np.float64) - aabb[0]) / h
    grad = trilinear(torch.from_numpy(u), torch.from_numpy(g), tuple(int(x) for x in shape)).numpy()
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    flat = norm[:, 0] <= 1e-9 * max(float(np.abs(g).max()), 1e-300)
    return np.where(flat[:, None], 0.0, -grad / np.maximum(norm, 1e-300))


def blurred_density_normals_reference(sigma: np.ndarray, aabb: np.ndarray, points: np.ndarray, blur: float) -> np.ndarray:
    """`blurred_density_normals` by its definition: the vertex densities as point masses (weight
    one cell), -grad of their Gaussian sum = sum_v (x - x_v) / blur^2 G(x - x_v) sigma_v over the
    vertices within 4 blur of each point, normalised. Slow (a loop over points): tests only."""
    shape = np.asarray(sigma.shape)
    h = (aabb[1] - aabb[0]) / (shape - 1)
    out = np.zeros((len(points), 3))
    reach = np.ceil(4.0 * blur / h).astype(int)
    for i, x in enumerate(np.asarray(points, np.float64)):
        c = np.round((x - aabb[0]) / h).astype(int)
        lo, hi = np.maximum(c - reach, 0), np.minimum(c + reach, shape - 1)
        axes = [np.arange(lo[a], hi[a] + 1) for a in range(3)]
        ii, jj, kk = np.meshgrid(*axes, indexing="ij")
        xv = aabb[0] + np.stack([ii, jj, kk], -1) * h
        r = x - xv
        w = np.exp(-0.5 * (r**2).sum(-1) / blur**2) * sigma[ii, jj, kk]
        n = (r * w[..., None]).reshape(-1, 3).sum(0)
        norm = np.linalg.norm(n)
        out[i] = n / norm if norm > 0 else 0.0
    return out


def load_field_scene(path: str | Path, *, backend: str = "auto", band: BandConfig = BandConfig(), up="auto",
                     metres_per_unit: float | None = None, scene_frame: bool = True, background: str = "shell",
                     background_samples: int | None = None, background_depth_level: float = BACKGROUND_DEPTH_LEVEL,
                     shell_mesh: bool = False, ground_from_points: bool = True) -> Scene:
    """The Scene of a reconstruct run folder (field.json, checkpoint.pt, mesh.ply), in the scene
    frame estimated from the run's cameras, mesh and its dataset's metric depth (`up`,
    `metres_per_unit` as `load_scene` takes them). scene_frame=False keeps the run's own
    coordinates (for measurements that compare the mesh with the field in its frame).
    background, background_samples, background_depth_level: what rays that miss the mesh show,
    and at what depth (`FieldAppearance`).
    shell_mesh: a run meshed with its outer shell's surface (`reconstruct --extract-outer`) keeps
    those faces as geometry (rays hit them, snow lands on them, the flood's rays see them); False
    leaves them out of the scene (the shell is shown as `background` instead). Either way the
    scene frame (up, ground, scale) is estimated from the box's surface alone: the shell's coarse
    sheets, up to several box sizes out, moved the fox's ground 0.2-0.5 units and its scale 2-3 %.
    ground_from_points: take up, z = 0 and the table from the support plane of the capture's own
    triangulated points where the run has one (`run_seen_support`; a COLMAP capture's points3D);
    False: from the mesh alone, as before they were kept (the reference it is measured against)."""
    from ..io.ply import read_mesh
    from ..field.train import load_run, run_has_semantics

    path = Path(path)
    bundle, info, _ = load_run(path)
    mesh_path = path / MESH_NAME
    if not mesh_path.is_file():
        raise ConfigError(f"{mesh_path}: no extracted mesh; run `geoweather reconstruct` to the end (or --extract-only)")
    mesh = read_mesh(mesh_path)
    if mesh.face_labels is None:
        raise ConfigError(f"{mesh_path}: mesh has no per-face label")
    labels = mesh.face_labels
    if not run_has_semantics(info):
        # An untrained semantic head labels at random: on the fox (no semantics) 50,548 faces of
        # the wall were "water" and 10,422 "snow", which the snow's restyle skips (unrestyled
        # patches all over the wall) and a frame counts as snow; road / terrain feed the ground fit.
        labels = np.full(len(mesh.faces), UNLABELLED_FACE, np.uint8)
    src_cams = _dataset_cameras(info)
    extract_info = _extract_info(path)
    voxel = _run_voxel(extract_info)
    if band.half_width_m is None:  # two voxels of the run's extraction; 0.25 m when it has none
        band = replace(band, half_width_m=0.25 if voxel is None else 2.0 * voxel)
    v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64)
    box = box_faces(v, f, bundle.aabb.cpu().numpy(), extract_info)
    fv, ff = (v, f) if box is None else _compact(v, f[box])
    frame = _run_frame(path, fv, ff, labels if box is None else labels[box], src_cams, info, up=up,
                       metres_per_unit=metres_per_unit, backend=backend,
                       seen=ground_from_points) if scene_frame else SceneFrame(up=_AS_IS, ground=_AS_IS, scale_est=_AS_IS)
    if box is not None and not shell_mesh:
        v, f, labels = fv, ff, labels[box]
    cams = [camera_to_scene(c, frame) for c in src_cams]
    vertices = frame.points_to_scene(np.asarray(v, np.float64)).astype(np.float32)

    def camera_path(n, width, height):
        if not cams:
            from .scene import orbit_cameras

            return orbit_cameras(np.stack([vertices.min(0), vertices.max(0)]), n, width=width, height=height)
        idx = np.linspace(0, len(cams) - 1, n).round().astype(int)
        return [cams[i].resized(width, height) for i in idx]

    appearance = FieldAppearance(bundle, band, frame, voxel_m=voxel, background=background,
                                 background_samples=background_samples, background_depth_level=background_depth_level,
                                 shell_mesh=box is not None and shell_mesh, training_cameras=training_cameras(info, src_cams))
    return Scene(
        name=str(path),
        vertices=vertices,
        faces=f,
        face_labels=labels,
        appearance=appearance,
        camera_path=camera_path,
        backend=backend,
        frame=frame,
    )


_AS_IS = Estimate("source", 1.0, "the run's own coordinates, as asked (scene_frame=False)")


def box_faces(vertices: np.ndarray, faces: np.ndarray, aabb, extract_info: dict) -> np.ndarray | None:
    """(F,) bool: the faces of the box's own surface in a run's mesh that also holds the outer
    shell's (extract.json has `outer_faces_clean`: `reconstruct --extract-outer`), by the rule
    the extraction drops the shell's faces with (`extract.inside_box`: the face's centre inside
    the field's box), the box grown by one extraction voxel (marching cubes and decimation put
    some of the box's own faces at its boundary a little past it); None for a mesh of the box
    alone."""
    if "outer_faces_clean" not in extract_info:
        return None
    margin = _run_voxel(extract_info) or 0.0
    aabb = np.asarray(aabb, np.float64).reshape(2, 3)
    return inside_box(vertices, faces, aabb + np.array([[-margin], [margin]]))


def dataset_depth_views(info: dict, *, n_cameras: int) -> list:
    """[(camera, metric z-depth (H, W))] of the run's dataset (field.json's `dataset`), or [] where
    it has none, moved, is no transforms.json one, or is no longer the one the run trained on: the
    run has a camera for each frame whose image exists (instant-ngp's captures list frames they do
    not ship), so that count, not the listed frames', must be `n_cameras`."""
    from ..io.dataset import depth_views, frames_with_images
    from ..io.transforms import parse_transforms
    from .sources import DEPTH_VIEWS

    try:  # the folder: a transforms.json or the split layout
        t = parse_transforms(Path(info["dataset"]))
        return depth_views(t, DEPTH_VIEWS) if len(frames_with_images(t)[0]) == n_cameras else []
    except ConfigError:  # the dataset moved or is not a transforms.json one: no depth to use
        return []


def _run_frame(path: Path, v: np.ndarray, faces: np.ndarray, labels, cams: list, info: dict, *, up, metres_per_unit,
               backend, seen: bool = True) -> SceneFrame:
    """The run's scene frame: up from its cameras and the floor below them (or, with `seen`, the
    support plane of its capture's own points, `run_seen_support`), scale from its dataset's metric
    depth against the extracted mesh where the dataset has depth."""
    caster = RayCaster(v, faces, backend=backend) if cams else None
    depth_scale = None
    if metres_per_unit is None and caster is not None and info.get("dataset"):
        views = dataset_depth_views(info, n_cameras=len(cams))
        depth_scale = depth_scale_of(caster, views) if views else None
    support = run_seen_support(info, cams, where=path / "field.json") if cams and seen else None
    return source_frame(v, faces, labels, cameras_c2w=np.array([c.c2w for c in cams]) if cams else None, up=up,
                        metres_per_unit=metres_per_unit, depth_scale=depth_scale, where=str(path), backend=backend,
                        caster=caster, seen_support=support)


def run_seen_support(info: dict, cams: list, *, where: Path | str = "field.json"):
    """The support plane of the run's capture's own triangulated points (`geometry.scene_frame.SeenPlane`)
    for its scene frame, or None where it has none: field.json's "sfm_support" (`sparse.support_record`,
    written at reconstruct time); for a run recorded before it was, its dataset's points3D read now
    (`sparse.dataset_support_record`) where the dataset is still there with the run's poses, said on
    stderr when it is not."""
    import sys

    from ..field.sparse import dataset_support_record, seen_plane

    record, source = info.get("sfm_support"), "field.json"
    if record is None:
        train = np.stack([c.c2w for c in training_cameras(info, cams)])
        record, why = dataset_support_record(info.get("dataset") or "", np.stack([c.c2w for c in cams]), train)
        if record is None:
            print(f"{where}: no sfm_support (a run from before it was kept), and {why}: the scene frame's ground "
                  "comes from the mesh", file=sys.stderr)
            return None
        source = f"the dataset's points3D ({info['dataset']}), read at load"
    return seen_plane(record, source=source, where=f"{where}: sfm_support")


def _extract_info(run: Path) -> dict:
    """The run's extract.json; {} when it has none (or an unreadable one)."""
    import json

    try:
        info = json.loads((run / "extract.json").read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _run_voxel(extract_info: dict) -> float | None:
    """The run's extraction voxel in the field's units (extract.json's voxel_m); None when it has none."""
    try:
        voxel = float(extract_info["voxel_m"])
    except (KeyError, TypeError, ValueError):
        return None
    return voxel if np.isfinite(voxel) and voxel > 0 else None


def training_cameras(info: dict, cameras: list) -> list:
    """The run's training cameras (field.json's `train` indices into its cameras; all of them where
    it lists none: a run from before the split was recorded trained on every camera). An index
    that is not one of its cameras is a one-line ConfigError naming field.json's `train`."""
    idx = info.get("train")
    if idx is None:
        return list(cameras)
    bad = [i for i in idx if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(cameras)]
    if bad:
        raise ConfigError(f"field.json: train: {bad[0]!r} is not one of its {len(cameras)} cameras")
    return [cameras[i] for i in idx]


def _dataset_cameras(info: dict) -> list:
    """The run's dataset cameras (field.json keeps them), for the default camera path."""
    from ..cameras import Camera

    return [Camera(**c) for c in info.get("cameras", [])]
