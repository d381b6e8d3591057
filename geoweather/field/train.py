"""Training a field on posed images: batches of rays, the ClimateNeRF losses, checkpoints, resume.

`train(dataset, out, config)` runs (or resumes) a run folder:
  field.json        what the run is (marker of a field run; box, config, split)
  checkpoint.pt     the latest state, written atomically every `checkpoint_every` steps
  metrics.jsonl     one line per log step: step, training seconds, loss terms, held-out PSNR
A progress bar shows the loss and the latest held-out PSNR. `cuda` is used when present.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..cameras import Camera
from ..config import ConfigError, check_positive
from ..conventions import LABELS, PIXEL_CENTER, linear_to_srgb
from ..io.atomic import atomic_write_text
from ..io.dataset import PosedImages, load_dataset
from . import losses as L
from .checkpoint import CHECKPOINT_NAME, CheckpointError, config_from_dict, config_to_dict, load_checkpoint, save_checkpoint
from .encoding import HashGridSpec
from .model import Background, FieldConfig, OccupancyConfig, OccupancyGrid, RadianceField
from .pipeline import FieldBundle, camera_rays, render_camera, render_rays
from .render import MarchConfig, resolve_march

RUN_MARKER = "field.json"
SKY = LABELS["sky"]


@dataclass(frozen=True)
class TrainConfig:
    """A training run. Sizes are for the 2-core CPU unless a preset says otherwise."""

    model: FieldConfig = field(default_factory=lambda: FieldConfig(grid=HashGridSpec(n_features=4, log2_table_size=18)))
    """The field's encoding and heads."""
    occupancy: OccupancyConfig = field(default_factory=lambda: OccupancyConfig(max_resolution=512))
    march: MarchConfig = field(default_factory=MarchConfig)
    losses: L.LossWeights = field(default_factory=lambda: L.LossWeights(depth=1e-2, depth_align=False, sightline=1e-2))
    """The paper's weights; depth (metric, squared metres) and the line of sight on, used where the
    dataset has depth. The line of sight at 1e-2, 400 steps on the street, same seed: held-out PSNR
    21.99 against 21.91 dB, Chamfer-L1 of the extracted mesh 0.250 against 0.262 m."""
    steps: int = 3000
    """Optimiser steps (the learning rate decays over them)."""
    rays_per_batch: int = 4096
    lr: float = 1e-2
    """Adam learning rate at step 0 (instant-NGP's)."""
    lr_final: float = 1e-3
    """Learning rate at the end of the schedule; exponential decay in between (`learning_rate`)."""
    max_minutes: float | None = None
    """Stop after this much training time (evaluation and checkpoints excluded). The schedule then
    ends at whichever comes first, the last step or the time: the rate decays with the larger
    fraction done, so a timed run anneals fully instead of stopping at a high rate."""
    holdout_every: int = 7
    """Without a split in the dataset, every k-th image is held out for evaluation."""
    eval_every: int = 250
    eval_views: int = 2
    """Held-out views rendered at each evaluation (in turn); all of them at the end."""
    checkpoint_every: int = 500
    occupancy_every: int = 16
    occupancy_cells: int = 1 << 17
    """Cells re-measured per occupancy update (random, jittered)."""
    normal_rays: int = 512
    """Rays of each batch whose samples get the normal loss (it needs d sigma / dx)."""
    seed_occupancy_from_depth: bool = True
    """With depth in the dataset, start the occupancy grid from the back-projected depth (plus one
    cell around it) and carve for good the cells seen in front of it (`carve_with_depth`),
    instead of all-occupied: the first steps then skip empty space already."""
    early_stop: float = 0.0
    """Samples behind this transmittance are not queried (`render_rays`); 0: no density pre-pass.
    With depth-carved occupancy it removed 2% of the samples on the street for a third more
    encoding work, so it is off by default."""
    color_space: str = "srgb"
    """Space of the colour MSE: 'srgb' (errors as the images show them) or 'linear'."""
    seed: int = 0
    device: str = "auto"
    """'auto' (cuda when present), 'cpu' or 'cuda'."""

    def __post_init__(self) -> None:
        for name in ("steps", "rays_per_batch", "holdout_every", "eval_every", "eval_views", "checkpoint_every",
                     "occupancy_every", "occupancy_cells"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"train.{name}: must be >= 1, got {getattr(self, name)}")
        check_positive("train.lr", self.lr)
        check_positive("train.lr_final", self.lr_final)
        if self.max_minutes is not None:
            check_positive("train.max_minutes", self.max_minutes)
        if self.color_space not in ("srgb", "linear"):
            raise ConfigError(f"train.color_space: 'srgb' or 'linear', got {self.color_space!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"train.device: 'auto', 'cpu' or 'cuda', got {self.device!r}")


PRESETS: dict[str, TrainConfig] = {
    "cpu": TrainConfig(eval_views=8),  # the street holds out 8 views: a consistent PSNR curve
    "gpu": TrainConfig(
        model=FieldConfig(grid=HashGridSpec(n_levels=16, n_features=4, log2_table_size=21, max_resolution=4096)),
        occupancy=OccupancyConfig(max_resolution=512),
        steps=20000,
        rays_per_batch=16384,
        eval_every=1000,
        checkpoint_every=2000,
        occupancy_cells=1 << 20,
        normal_rays=2048,
    ),
    # For the test-sized datasets (tens of pixels): a small grid, a short schedule.
    "tiny": TrainConfig(
        model=FieldConfig(
            grid=HashGridSpec(n_levels=8, n_features=4, log2_table_size=14, base_resolution=8, max_resolution=128),
            hidden=32,
        ),
        occupancy=OccupancyConfig(max_resolution=32),
        march=MarchConfig(step_min_m=0.02, cone_angle=1 / 128),
        steps=300,
        rays_per_batch=1024,
        eval_every=100,
        checkpoint_every=100,
        occupancy_cells=1 << 14,
        normal_rays=128,
    ),
}


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device: cuda asked for but not available")
    return torch.device(name)


# --- data ------------------------------------------------------------------------------------
def split_indices(ds: PosedImages, holdout_every: int) -> tuple[list[int], list[int]]:
    """(train, held-out) image indices: the dataset's split if it has one, else every k-th held out."""
    if "train" in ds.split:
        held = list(ds.split.get("test", ())) or list(ds.split.get("val", ()))
        return list(ds.split["train"]), held
    idx = list(range(len(ds)))
    if len(ds) < 2:
        return idx, []
    held = idx[::holdout_every]
    return [i for i in idx if i not in held], held


def scene_box(ds: PosedImages, train: list[int], *, margin: float = 0.03) -> np.ndarray:
    """(2, 3) world box for the field: the dataset's own, else the back-projected depth (0.05 and
    99.95 percentiles, against stray pixels), else the camera centres' box grown to twice its size.
    A margin of `margin` times the size is added on every side."""
    if ds.aabb is not None:
        return np.asarray(ds.aabb, np.float64)
    if ds.depths is not None:
        pts = []
        for i in train:
            cam = ds.cameras[i]
            o, d, cos = camera_rays(cam)
            z = torch.from_numpy(ds.depths[i].reshape(-1))
            ok = torch.isfinite(z)
            pts.append((o[ok] + d[ok] * (z[ok] / cos[ok])[:, None]).numpy())
        pts = np.concatenate(pts + [np.stack([ds.cameras[i].origin for i in train])])
        lo, hi = np.percentile(pts, 0.05, axis=0), np.percentile(pts, 99.95, axis=0)
    else:
        c = np.stack([ds.cameras[i].origin for i in train])
        lo, hi = c.min(0), c.max(0)
        size = np.maximum(hi - lo, 1.0)
        lo, hi = lo - size / 2, hi + size / 2
    size = hi - lo
    return np.stack([lo - margin * size, hi + margin * size])


def nearest_depth(ds: PosedImages, images: list[int]) -> float | None:
    """The smallest z-depth over the images' depth maps (None without depth)."""
    if ds.depths is None:
        return None
    finite = [d[np.isfinite(d)] for d in (ds.depths[i] for i in images)]
    values = [float(f.min()) for f in finite if f.size]
    return min(values) if values else None


@dataclass(frozen=True)
class RayBatch:
    """Rays of one batch, on the training device."""

    origins: torch.Tensor  # (B, 3)
    dirs: torch.Tensor  # (B, 3) unit
    rgb: torch.Tensor  # (B, 3) linear
    image: torch.Tensor  # (B,) int64, index into the training images (embedding id)
    labels: torch.Tensor | None  # (B,) int64, -1 unlabelled
    depth: torch.Tensor | None  # (B,) ray distance, NaN unknown


class RayBank:
    """Every training pixel, held compactly on the training device; rays are made per batch.

    Pixels are stored as the dataset's sRGB codes (uint8: 3 bytes a pixel, not the 12 of linear
    float32 plus 24 of a precomputed ray) and linearised through a lookup table per batch; a ray is
    rebuilt from its image's intrinsics and pose (as `camera_rays`: pixel centres at +0.5, unit
    directions). 50 photos of 1080x1920 take 0.31 GB here instead of 5.4 GB.
    """

    def __init__(self, ds: PosedImages, images: list[int], device):
        from ..io.images import srgb_lut

        codes = [ds.images.codes[i] for i in images]
        levels = 65536 if any(c.dtype == np.uint16 for c in codes) else 256
        self.lut = torch.from_numpy(srgb_lut(levels)).to(device)
        keep = [None if ds.masks is None else ds.masks[i].reshape(-1) for i in images]
        cams = [ds.cameras[i] for i in images]
        counts = [c.width * c.height if k is None else int(k.sum()) for c, k in zip(cams, keep)]
        self.offsets = torch.tensor(np.cumsum([0] + counts), dtype=torch.long, device=device)
        cat = lambda arrs: torch.from_numpy(np.concatenate(arrs)).to(device)  # noqa: E731
        # 16-bit codes are held as int32 (torch indexes no uint16); 8-bit ones among them scaled by 257.
        wide = lambda c: c.astype(np.int32) * (257 if c.dtype == np.uint8 else 1)  # noqa: E731
        self.codes = cat([(c if levels == 256 else wide(c)).reshape(-1, 3)[slice(None) if k is None else k]
                          for c, k in zip(codes, keep)])
        # Flat pixel index inside its image, only needed where masks drop pixels.
        self.pixel = None if ds.masks is None else cat([np.flatnonzero(k).astype(np.int32) for k in keep])
        self.intrinsics = torch.tensor([[c.fx, c.fy, c.cx, c.cy, c.width] for c in cams], dtype=torch.float64, device=device)
        self.rotation = torch.tensor(np.stack([c.c2w[:3, :3] for c in cams]), dtype=torch.float64, device=device)
        self.centre = torch.tensor(np.stack([c.c2w[:3, 3] for c in cams]), dtype=torch.float32, device=device)
        self.labels = None if ds.semantics is None else cat([
            (s.reshape(-1) if k is None else s.reshape(-1)[k]).astype(np.int16) for s, k in zip((ds.semantics[i] for i in images), keep)])
        self.depth = None
        if ds.depths is not None:  # ray distance = z-depth / cos(angle to the optical axis)
            parts = []
            for i, cam, k in zip(images, cams, keep):
                _, _, cos = camera_rays(cam)
                t = ds.depths[i].reshape(-1) / cos.numpy()
                parts.append(t if k is None else t[k])
            self.depth = cat(parts).float()

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _rays(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        img = torch.searchsorted(self.offsets, idx, right=True) - 1
        pix = idx - self.offsets[img] if self.pixel is None else self.pixel[idx].long()
        k = self.intrinsics[img]
        w = k[:, 4].long()
        u, v = (pix % w).double() + PIXEL_CENTER, (pix // w).double() + PIXEL_CENTER
        d = torch.stack([(u - k[:, 2]) / k[:, 0], (v - k[:, 3]) / k[:, 1], torch.ones_like(u)], -1)
        d = d / d.norm(dim=-1, keepdim=True)
        dirs = torch.einsum("nij,nj->ni", self.rotation[img], d).float()
        return self.centre[img], dirs, img

    def batch(self, idx: torch.Tensor) -> RayBatch:
        """The rays of pixels `idx` (B,) int64, colours in linear light."""
        origins, dirs, img = self._rays(idx)
        rgb = self.lut[self.codes[idx].long()]
        return RayBatch(origins, dirs, rgb, img, None if self.labels is None else self.labels[idx].long(),
                        None if self.depth is None else self.depth[idx])

    @property
    def origins(self) -> torch.Tensor:
        """(P, 3) every pixel's ray origin (materialised: for the occupancy seeding of small datasets)."""
        return self._rays(torch.arange(len(self), device=self.offsets.device))[0]

    @property
    def dirs(self) -> torch.Tensor:
        """(P, 3) every pixel's unit ray direction (materialised, as `origins`)."""
        return self._rays(torch.arange(len(self), device=self.offsets.device))[1]


def ray_bank(ds: PosedImages, images: list[int], device) -> RayBank:
    return RayBank(ds, images, device)


# --- one step ----------------------------------------------------------------------------------
def srgb_encode(x: torch.Tensor) -> torch.Tensor:
    """Linear -> sRGB in torch (differentiable; IEC 61966-2-1 as `conventions.linear_to_srgb`)."""
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp_min(0.0031308) ** (1 / 2.4) - 0.055)


def batch_loss(bundle: FieldBundle, batch: RayBank, config: TrainConfig, generator: torch.Generator) -> tuple[torch.Tensor, dict]:
    """The weighted sum of the losses on one batch of rays, and each term (floats) for the log."""
    w = config.losses
    r = render_rays(bundle, batch.origins, batch.dirs, image=batch.image, jitter=True, generator=generator,
                    early_stop=config.early_stop)
    if config.color_space == "srgb":
        color = L.color_mse(srgb_encode(r.rgb), srgb_encode(batch.rgb))
    else:
        color = L.color_mse(r.rgb, batch.rgb)
    terms = {"color": color}
    scale = bundle.scale
    has_samples = r.values is not None
    if w.semantic and batch.labels is not None and has_samples:
        prob = L.render_semantics(r.comp.weights, r.values.logits, r.samples, SKY)
        terms["semantic"] = L.semantic_ce(prob, batch.labels)
    if w.normal and has_samples:
        k = min(config.normal_rays, r.samples.n_rays)
        sel = r.samples.ray < k
        if sel.any():
            sub = r.samples.take(sel)
            target = bundle.field.density_normals(r.points[sel])
            terms["normal"] = L.normal_loss(r.comp.weights[sel], r.values.normals[sel], target, replace(sub, n_rays=k))
    if w.distortion and has_samples:
        terms["distortion"] = L.distortion_loss(r.comp.weights, r.samples.t0 / scale, r.samples.t1 / scale, r.samples)
    if w.sky and batch.labels is not None:
        terms["sky"] = L.sky_loss(r.depth / scale, batch.labels == SKY)
    if w.opacity:
        terms["opacity"] = L.opacity_entropy(r.opacity)
    if w.depth and batch.depth is not None:
        # In metres, unlike the other regularisers: it compares with a physical measurement.
        terms["depth"] = L.depth_loss(r.depth, batch.depth, align=w.depth_align)
    if w.sightline and batch.depth is not None and has_samples:
        given = batch.depth
        if w.depth_align:
            ok = torch.isfinite(given) & (given > 0)
            if ok.any():
                sc, sh = L.align_scale_shift(given[ok], r.depth[ok].detach())
                given = torch.where(ok, sc * given + sh, torch.full_like(given, float("nan")))  # unknown stays unknown
        terms["sightline"] = L.sightline_loss(r.comp.weights, r.samples, given, w.sightline_eps_m)
    total = sum(getattr(w, k) * v for k, v in terms.items())
    log = {k: float(v.detach()) for k, v in terms.items()}
    log["samples_per_ray"] = len(r.samples) / max(r.samples.n_rays, 1)
    return total, log


def heldout_psnr(bundle: FieldBundle, cameras: list[Camera], images: list[np.ndarray]) -> float:
    """PSNR (dB) of sRGB renders against the sRGB images, over all given views' pixels."""
    se, n = 0.0, 0
    was_training = bundle.field.training
    bundle.field.eval()  # no occupancy observations from evaluation renders
    try:
        for cam, img in zip(cameras, images):
            out = render_camera(bundle, cam)
            d = linear_to_srgb(out["rgb"]).astype(np.float64) - linear_to_srgb(img).astype(np.float64)
            se += float((d**2).sum())
            n += d.size
    finally:
        bundle.field.train(was_training)
    return -10.0 * math.log10(max(se / n, 1e-20))


def schedule_fraction(config: TrainConfig, step: int, train_s: float) -> float:
    """How much of the schedule is done, in [0, 1]: steps, or training time when it runs out first."""
    frac = step / max(config.steps, 1)
    if config.max_minutes is not None:
        frac = max(frac, train_s / (60.0 * config.max_minutes))
    return min(frac, 1.0)


def learning_rate(config: TrainConfig, step: int, train_s: float) -> float:
    """lr * (lr_final / lr) ** fraction done: exponential decay over the steps or the time budget."""
    return config.lr * (config.lr_final / config.lr) ** schedule_fraction(config, step, train_s)


# --- the run ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainResult:
    step: int
    train_seconds: float
    psnr_heldout: float | None
    history: list[dict]


def build_bundle(config: TrainConfig, aabb: np.ndarray, n_images: int) -> FieldBundle:
    return FieldBundle(
        RadianceField(config.model, aabb, n_images, seed=config.seed),
        Background(seed=config.seed + 1),
        OccupancyGrid(aabb, config.occupancy),
        resolve_march(config.march, aabb),
    )


def bundle_state(bundle: FieldBundle) -> dict:
    return {"field": bundle.field.state_dict(), "background": bundle.background.state_dict(),
            "occupancy": bundle.occupancy.state_dict()}


def load_run(run: str | Path, *, device: str = "auto") -> tuple[FieldBundle, dict, dict]:
    """The trained bundle of a run folder -> (bundle, run info from field.json, checkpoint)."""
    run = Path(run)
    info = read_run_info(run)
    config = run_config(info, run)
    dev = pick_device(device)
    ckpt = load_checkpoint(run / CHECKPOINT_NAME, map_location=dev)
    bundle = build_bundle(config, np.asarray(info["aabb"]), info["n_train"])
    bundle.field.load_state_dict(ckpt["field"])
    bundle.background.load_state_dict(ckpt["background"])
    bundle.occupancy.load_state_dict(ckpt["occupancy"])
    bundle.to(dev)
    for m in (bundle.field, bundle.background, bundle.occupancy):
        m.eval()
    return bundle, info, ckpt


def run_config(info: dict, run: Path) -> TrainConfig:
    """The TrainConfig a run was trained with (field.json's "config").

    Runs written before `FieldConfig.cubic_cells` existed stretched each axis of the box to the
    unit cube: a stored model config without the key means False, so those fields decode as
    they were trained."""
    d = json.loads(json.dumps(info["config"]))
    model = d.get("model")
    if isinstance(model, dict) and "cubic_cells" not in model:
        model["cubic_cells"] = False
    return config_from_dict(TrainConfig, d, where=str(Path(run) / RUN_MARKER))


def read_run_info(run: Path) -> dict:
    p = Path(run) / RUN_MARKER
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: not a field run (no {RUN_MARKER})") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{p}: unreadable ({e})") from None


def carve_unseen(occupancy: OccupancyGrid, cameras: list[Camera]) -> None:
    """Cells whose centre no training camera sees (outside every frustum) are empty for good.

    A cell counts as seen if any part of it could be: its centre is tested against frusta widened
    by the cell's half-diagonal projected at its depth.
    """
    res = occupancy.resolution
    lo, hi = occupancy.aabb[0].cpu(), occupancy.aabb[1].cpu()
    half = 0.5 * float(((hi - lo) / torch.tensor(res)).norm())
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r) for r in res], indexing="ij"), -1).reshape(-1, 3).float()
    centres = lo + (ijk + 0.5) / torch.tensor(res, dtype=torch.float32) * (hi - lo)
    seen = torch.zeros(len(centres), dtype=torch.bool)
    for cam in cameras:
        w2c = torch.from_numpy(cam.w2c).float()
        p = centres @ w2c[:3, :3].T + w2c[:3, 3]
        z = p[:, 2]
        zc = z.clamp_min(1e-6)
        pad = half * cam.fx / zc
        u = cam.fx * p[:, 0] / zc + cam.cx
        v = cam.fy * p[:, 1] / zc + cam.cy
        seen |= (z > -half) & (u > -pad) & (u < cam.width + pad) & (v > -pad) & (v < cam.height + pad)
    occupancy.carve(seen.reshape(res).to(occupancy.mask.device))


def carve_with_depth(occupancy: OccupancyGrid, cameras: list[Camera], depths: list[np.ndarray]) -> None:
    """Space carving: a cell whose centre a camera sees clearly in front of its depth is empty.

    depths: z-depth maps (H, W), NaN unknown, inf sky. The map is min-filtered over 3x3 pixels and a
    cell must lie more than its diagonal in front of it: thin things a pixel half covers, and
    cells a surface passes through, are kept. Cells holding back-projected depth points (the mask
    `seed_from_points` left) are never carved. Carving is for good (`OccupancyGrid.carve`).
    """
    import cv2

    res = occupancy.resolution
    lo, hi = occupancy.aabb[0].cpu(), occupancy.aabb[1].cpu()
    diag = float(((hi - lo) / torch.tensor(res)).norm())
    cand = torch.nonzero(occupancy.visible.cpu().reshape(-1))[:, 0]
    ijk = torch.stack(torch.unravel_index(cand, res), -1).float()
    centres = lo + (ijk + 0.5) / torch.tensor(res, dtype=torch.float32) * (hi - lo)
    free = torch.zeros(len(cand), dtype=torch.bool)
    for cam, depth in zip(cameras, depths):
        known = np.where(np.isnan(depth), -np.inf, depth).astype(np.float32)  # unknown: never carve
        near = torch.from_numpy(cv2.erode(known, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE))
        w2c = torch.from_numpy(cam.w2c).float()
        p = centres @ w2c[:3, :3].T + w2c[:3, 3]
        z = p[:, 2]
        u = cam.fx * p[:, 0] / z + cam.cx
        v = cam.fy * p[:, 1] / z + cam.cy
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        sel = torch.nonzero(inside)[:, 0]
        d = near[v[sel].long().clamp(0, cam.height - 1), u[sel].long().clamp(0, cam.width - 1)]
        free[sel[z[sel] + diag < d]] = True
    keep = torch.ones(res, dtype=torch.bool).reshape(-1)
    keep[cand[free]] = False
    # Cells holding depth points stay, whatever a view says.
    keep = keep.reshape(res) | occupancy.mask.cpu()
    occupancy.carve(keep.to(occupancy.mask.device))


def seed_occupancy(occupancy: OccupancyGrid, bank: RayBank, cameras: list[Camera], depths: list[np.ndarray]) -> None:
    """Occupancy from depth: cells holding back-projected depth points are occupied, the rest
    measured empty. When every training pixel has a depth (or is sky), every visible surface
    left a point, so only cells within one cell of a point can ever be occupied (the rest are
    carved for good: inside buildings is never sampled); with gaps in the depth, only what depth
    proves empty is carved (`carve_with_depth`)."""
    ok = torch.isfinite(bank.depth)
    occupancy.seed_from_points(bank.origins[ok] + bank.dirs[ok] * bank.depth[ok, None], dilate=0)
    if not torch.isnan(bank.depth).any():
        shell = torch.nn.functional.max_pool3d(occupancy.mask.float()[None, None], 3, stride=1, padding=1)[0, 0] > 0
        occupancy.carve(shell)
    else:
        carve_unseen(occupancy, cameras)
        carve_with_depth(occupancy, cameras, depths)


def train(
    dataset: str | Path | PosedImages,
    out: str | Path,
    config: TrainConfig = PRESETS["cpu"],
    *,
    resume: bool = True,
    progress: bool = True,
    steps: int | None = None,
    until_step: int | None = None,
) -> TrainResult:
    """Train (or resume) the field of `dataset` into run folder `out`.

    `steps` overrides the config's schedule length; `until_step` stops (with a checkpoint) at that
    step of the schedule, as an interruption would, so that a later call resumes from there.
    """
    from tqdm import tqdm

    t_setup = time.perf_counter()
    out = Path(out)
    ds = dataset if isinstance(dataset, PosedImages) else load_dataset(dataset)
    ckpt_path = out / CHECKPOINT_NAME
    resuming = resume and ckpt_path.exists()
    if resuming:
        info = read_run_info(out)
        config = run_config(info, out)
    if steps is not None:
        config = replace(config, steps=int(steps))
    dev = pick_device(config.device)
    train_idx, held_idx = split_indices(ds, config.holdout_every)
    if not train_idx:
        raise ConfigError("dataset: no training images")
    if resuming:
        aabb = np.asarray(info["aabb"])
        if info["train"] != train_idx:
            raise ConfigError(f"{out}: the checkpoint was trained on another split of the images")
    else:
        aabb = scene_box(ds, train_idx)
        focal = float(np.median([min(ds.cameras[i].fx, ds.cameras[i].fy) for i in train_idx]))
        config = replace(config, march=resolve_march(config.march, aabb, focal, nearest_depth(ds, train_idx)))
    bundle = build_bundle(config, aabb, len(train_idx)).to(dev)
    params = list(bundle.field.parameters()) + list(bundle.background.parameters())
    # fused: one kernel over each tensor instead of a dozen passes over the 13M-entry hash table.
    opt = torch.optim.Adam(params, lr=config.lr, betas=(0.9, 0.99), eps=1e-15, fused=True)
    gen = torch.Generator(device=dev).manual_seed(config.seed)
    step, train_s, history = 0, 0.0, []
    if resuming:
        ckpt = load_checkpoint(ckpt_path, map_location=dev)
        bundle.field.load_state_dict(ckpt["field"])
        bundle.background.load_state_dict(ckpt["background"])
        bundle.occupancy.load_state_dict(ckpt["occupancy"])
        opt.load_state_dict(ckpt["optimizer"])
        gen.set_state(ckpt["generator"])
        step, train_s, history = ckpt["step"], ckpt["train_seconds"], ckpt["history"]
    else:
        out.mkdir(parents=True, exist_ok=True)
        info = {
            "kind": "geoweather field run",
            "dataset": str(Path(dataset if ds.source is None else ds.source).resolve()) if not isinstance(dataset, PosedImages) or ds.source else "",
            "downscale": ds.downscale,
            "cameras": [c.to_dict() for c in ds.cameras],
            "aabb": np.asarray(aabb).tolist(),
            "train": train_idx,
            "heldout": held_idx,
            "n_train": len(train_idx),
            "config": config_to_dict(config),
            "labels": LABELS,
        }
    info["config"] = config_to_dict(config)  # `steps` may have been extended
    try:
        atomic_write_text(out / RUN_MARKER, json.dumps(info, indent=1))
    except OSError as e:
        raise CheckpointError(f"{out / RUN_MARKER}: could not write ({e.strerror or e})") from None
    bank = ray_bank(ds, train_idx, dev)
    if not resuming:
        train_cams = [ds.cameras[i] for i in train_idx]
        if bank.depth is not None and config.seed_occupancy_from_depth:
            seed_occupancy(bundle.occupancy, bank, train_cams, [ds.depths[i] for i in train_idx])
        else:
            carve_unseen(bundle.occupancy, train_cams)
    held_cams = [ds.cameras[i] for i in held_idx]
    held_imgs = [ds.images[i] for i in held_idx]

    def save():
        save_checkpoint(ckpt_path, {**bundle_state(bundle), "optimizer": opt.state_dict(), "generator": gen.get_state(),
                                    "step": step, "train_seconds": train_s, "history": history})

    # Setup (loading, rays, carving) counts as training time: it is part of getting the field.
    train_s += time.perf_counter() - t_setup
    last_psnr = next((h["psnr_heldout"] for h in reversed(history) if "psnr_heldout" in h), None)
    bar = tqdm(total=config.steps, initial=step, desc="reconstruct", unit="step", disable=not progress, dynamic_ncols=True)
    eval_turn = 0
    log_path = out / "metrics.jsonl"
    try:
        last_step = config.steps if until_step is None else min(config.steps, int(until_step))
        while step < last_step:
            if config.max_minutes is not None and train_s >= 60.0 * config.max_minutes:
                break
            t0 = time.perf_counter()
            if step % config.occupancy_every == 0 and step > 0:
                bundle.occupancy.update(bundle.field.density, n_cells=config.occupancy_cells, generator=gen)
            for g in opt.param_groups:
                g["lr"] = learning_rate(config, step, train_s)
            idx = torch.randint(0, len(bank), (config.rays_per_batch,), generator=gen, device=dev)
            loss, terms = batch_loss(bundle, bank.batch(idx), config, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            train_s += time.perf_counter() - t0
            row = {"step": step, "train_s": round(train_s, 3), "lr": opt.param_groups[0]["lr"], "loss": float(loss.detach()), **terms,
                   "occupied": float(bundle.occupancy.mask.float().mean())}
            final = step >= config.steps or (config.max_minutes is not None and train_s >= 60.0 * config.max_minutes)
            if held_cams and (step % config.eval_every == 0 or final):
                if final:
                    views = range(len(held_cams))
                else:
                    views = [(eval_turn + k) % len(held_cams) for k in range(min(config.eval_views, len(held_cams)))]
                    eval_turn += config.eval_views
                last_psnr = heldout_psnr(bundle, [held_cams[v] for v in views], [held_imgs[v] for v in views])
                row["psnr_heldout"] = last_psnr
                row["heldout_views"] = len(views)
            if step % 10 == 0 or "psnr_heldout" in row:
                history.append(row)
                with open(log_path, "a") as f:
                    f.write(json.dumps(row) + "\n")
            bar.update(1)
            bar.set_postfix(loss=f"{row['loss']:.4f}", psnr="-" if last_psnr is None else f"{last_psnr:.2f}", refresh=False)
            if step % config.checkpoint_every == 0:
                save()
        save()
    finally:
        bar.close()
    return TrainResult(step, train_s, last_psnr, history)


__all__ = ["PRESETS", "TrainConfig", "TrainResult", "load_run", "train"]
