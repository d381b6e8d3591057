"""Training a field on posed images: batches of rays, the ClimateNeRF losses, checkpoints, resume.

`train(dataset, out, config)` runs (or resumes) a run folder:
  field.json        what the run is (marker of a field run; box, config, split)
  checkpoint.pt     the latest state, written atomically every `checkpoint_every` steps
  metrics.jsonl     one line per log step: step, training seconds, loss terms, held-out PSNR
  reconstruct.json  setup / training / evaluation (/ extraction) seconds and held-out PSNR against time
Setup (with the occupancy carving, `carve.py`), training (its bar's ETA from the time budget) and
the final held-out evaluation (`evaluate.py`) each have a progress bar. `cuda` is used when present.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from ..cameras import Camera
from ..config import ConfigError, check_positive
from ..conventions import FIELD_CLASSES, LABELS, PIXEL_CENTER, linear_to_srgb
from ..io.atomic import atomic_write_text
from ..io.dataset import PosedImages, load_dataset
from . import losses as L
from .checkpoint import CHECKPOINT_NAME, CheckpointError, config_from_dict, config_to_dict, load_checkpoint, save_checkpoint
from .encoding import HashGridSpec
from .model import Background, FieldConfig, OccupancyConfig, OccupancyGrid, RadianceField
from .outer import OuterConfig, OuterField
from .pipeline import FieldBundle, camera_rays, median_depth, render_camera, render_rays
from .render import MarchConfig, resolve_march
from .sparse import support_record
from .support import FrustumSupport, frustum_support
from .voxel import GridAdam, VoxelConfig, VoxelField

if TYPE_CHECKING:
    from .sparse import SeenSupport

RUN_MARKER = "field.json"
SKY = LABELS["sky"]


@dataclass(frozen=True)
class TrainConfig:
    """A training run. Sizes are for the 2-core CPU unless a preset says otherwise."""

    field_model: str = "hash"
    """'hash': the hash-grid field (`model.RadianceField`, `model`); 'grid': the explicit voxel
    grid (`voxel.VoxelField`, `voxel`), optimised directly, coarse to fine."""
    model: FieldConfig = field(default_factory=lambda: FieldConfig(grid=HashGridSpec(n_features=4, log2_table_size=18)))
    """The hash field's encoding and heads."""
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    """The voxel-grid field (`field_model="grid"`); its occupancy grid has
    `voxel.occupancy_resolution` cells along the longest axis (`occupancy.max_resolution` is the
    hash field's)."""
    occupancy: OccupancyConfig = field(default_factory=lambda: OccupancyConfig(max_resolution=512))
    march: MarchConfig = field(default_factory=MarchConfig)
    outer: OuterConfig = field(default_factory=OuterConfig)
    """The contracted shell beyond the box (backgrounds at any distance); n_samples=0: off."""
    losses: L.LossWeights = field(default_factory=lambda: L.LossWeights(depth=1e-2, depth_align=False, sightline=1e-2))
    """The paper's weights; depth (metric, squared metres) and the line of sight on, used where the
    dataset has depth. The line of sight at 1e-2, 400 steps on the street, same seed: held-out PSNR
    21.99 against 21.91 dB, Chamfer-L1 of the extracted mesh 0.250 against 0.262 m."""
    steps: int | None = 3000
    """Optimiser steps (the learning rate decays over them); None: as many as `max_minutes` allows
    (`reconstruct --minutes` without --steps)."""
    rays_per_batch: int = 4096
    samples_per_batch: int | None = None
    """Most marched samples a step may evaluate; a batch whose rays would take more trains on its
    leading rays that fit (`render.rays_within_budget`, instant-NGP's constant-samples batches).
    While the occupancy grid is still mostly occupied (a capture without depth starts with every
    seen cell occupied: 1024 samples a ray on the fox) a step then costs what a step on an emptied
    grid costs, instead of hundreds of times more. None: no limit (every ray of the batch)."""
    lr: float = 1e-2
    """Adam learning rate at step 0 (instant-NGP's)."""
    lr_final: float = 1e-3
    """Learning rate at the end of the schedule; exponential decay in between (`learning_rate`)."""
    max_minutes: float | None = None
    """The training budget: stop after this much time spent in training steps (setup, held-out
    evaluation and checkpoints are timed apart). The schedule then ends at whichever comes first,
    the last step or the time: the rate decays with the larger fraction done, so a timed run
    anneals fully instead of stopping at a high rate."""
    min_steps: int = 200
    """Without held-out views, a run with fewer steps than this is too raw to extract a mesh from
    (`require_trained`); with them, what was learnt decides (`min_gain_db`)."""
    min_gain_db: float = 3.0
    """A run is extracted only when its held-out PSNR is at least this much above the best
    constant colour's (the held-out pixels' mean): the field has learnt more than the average
    colour. The same test for every model, whatever a step means for it."""
    holdout_every: int = 7
    """Without a split in the dataset, every k-th image is held out for evaluation."""
    eval_every: int = 250
    """Steps between held-out evaluations of a run without a time budget."""
    eval_points: int = 16
    """Held-out evaluations spread evenly over a time budget (PSNR against time)."""
    eval_rays: int = 8192
    """Pixels of an evaluation during training: a fixed random subset of the held-out views' pixels
    (the same every time, so the curve compares like with like)."""
    final_eval_rays: int = 1 << 17
    """Pixels of the final evaluation (all of them when the held-out views have fewer), fewer
    where the measured render rate would take it past `eval_share` of the budget."""
    eval_share: float = 0.05
    """Evaluations during training are skipped while they have taken more than this share of the
    training time; the final one is sized to this share of the budget: 10 % at most in all."""
    checkpoint_every: int = 500
    occupancy_every: int = 16
    occupancy_cells: int = 1 << 17
    """Cells re-measured per occupancy update (random, jittered)."""
    normal_rays: int = 512
    """Rays of each batch whose samples get the normal loss (it needs d sigma / dx); a batch cut
    by `samples_per_batch` gives it the same share of its rays."""
    seed_occupancy_from_depth: bool = True
    """With depth in the dataset, start the occupancy grid from the back-projected depth (plus one
    cell around it) and carve for good the cells seen in front of it (`carve_with_depth`),
    instead of all-occupied: the first steps then skip empty space already."""
    early_stop: float = 1e-4
    """Transmittance behind which samples are not queried in full (`render_rays`' density
    pre-pass, instant-NGP's early ray termination); 0: never."""
    early_stop_share: float = 0.35
    """The pre-pass costs about a third of a full query of every marched sample (density alone,
    no gradient), so it runs on a step only when the step before found at least this share of its
    samples behind `early_stop` (measured from its own transmittance: free). On the street with
    depth-carved occupancy 2% are, so it stays off; a capture without depth starts with the space
    behind its surfaces occupied, where most samples of a ray lie. 0: always, above 1: never."""
    sparse_box: bool = True
    """Without depth in the dataset, bound the field's box by the triangulated ORB matches of
    neighbouring views (`sparse.py`, `scene_box`) and start the march at half their nearest
    depth; False: the dataset's box (or the cameras'), as before."""
    support_box: bool = False
    """Without depth in the dataset, grow the box to hold the one support the cameras look down at
    in the dataset's own triangulated points (a COLMAP model's points3D; `sparse.seen_support_box`,
    `support_grown_box`: the plane under their look-at point, toward the cameras only, each face
    grown by at most `SparseConfig.support_max_growth` of the box): a table top's flood stands on
    its faces (review scale-10); setup carves the occupancy cells wholly under it (`carve.carve_under`).
    Opt-in (`reconstruct --support-box`): on the bible (tiny preset) the held-out PSNR rises (200
    steps 20.36 -> 20.88 dB, 2000 steps 18.66 -> 20.25 dB, one view); the scene frame's table comes
    from the same plane with or without it (field.json's `sfm_support`, `field_scene.run_seen_support`),
    not from the mesh (which gave the lowest surface at 200 steps, the book's cover at 2000). The
    log says why where nothing grows. False: the box as `sparse_box` makes it."""
    color_space: str = "srgb"
    """Space of the colour MSE: 'srgb' (errors as the images show them) or 'linear'."""
    seed: int = 0
    device: str = "auto"
    """'auto' (cuda when present), 'cpu' or 'cuda'."""

    def __post_init__(self) -> None:
        if self.samples_per_batch is not None and int(self.samples_per_batch) < 1:
            raise ConfigError(f"train.samples_per_batch: must be >= 1 or None, got {self.samples_per_batch}")
        for name in ("rays_per_batch", "holdout_every", "eval_every", "eval_points", "eval_rays", "final_eval_rays",
                     "checkpoint_every", "occupancy_every", "occupancy_cells", "min_steps"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"train.{name}: must be >= 1, got {getattr(self, name)}")
        if self.steps is None and self.max_minutes is None:
            raise ConfigError("train.steps: None (no step limit) needs a time budget (max_minutes)")
        if self.steps is not None and int(self.steps) < 1:
            raise ConfigError(f"train.steps: must be >= 1, got {self.steps}")
        if not 0 < self.eval_share <= 0.5:
            raise ConfigError(f"train.eval_share: must be in (0, 0.5], got {self.eval_share}")
        check_positive("train.lr", self.lr)
        check_positive("train.lr_final", self.lr_final)
        if self.max_minutes is not None:
            check_positive("train.max_minutes", self.max_minutes)
        if self.color_space not in ("srgb", "linear"):
            raise ConfigError(f"train.color_space: 'srgb' or 'linear', got {self.color_space!r}")
        if self.field_model not in ("hash", "grid"):
            raise ConfigError(f"train.field_model: 'hash' or 'grid', got {self.field_model!r}")
        check_positive("train.min_gain_db", self.min_gain_db, allow_zero=True)
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"train.device: 'auto', 'cpu' or 'cuda', got {self.device!r}")


CPU_FINEST = 512
"""The finest hash level along the box's longest side at the cpu preset (the default; "cpu-fine"
keeps the earlier 2048),
and the march's smallest step there (`MarchConfig.step_cells`): no step finer than the finest
cell, and no level finer than a cpu budget can train. The fox (box 2.90 field units, 0.8 m a
unit), 12 minutes at one thread, same seed: the fine march (box / 2048 = 1.4e-3 units, cone
1 / 695) spent the 2^17 samples a step at ~300 a ray, ~435 rays a step, 0.135 M rays in 346 steps;
its mesh has 20.8 units^2 of surface, 10 M cells of the finest level (2048), 77 for every ray
trained, while a level that gets one ray a cell in that budget has ~230 cells along the box (~390
with the rays the coarse march trains: 512 is the power of two above it and the occupancy grid's
largest resolution; 256 was not measured). At 512 (5.7e-3 units; the fox's occupancy cell is box / 376) the same samples were ~113 a
ray, ~1160 rays a step, 0.37 M rays in 361 steps, and the finest level has 0.64 M surface
cells, ~1.7 a ray. The level counts and features are cpu-fine's, so a sample costs the same.
The issue's 15-minute fox at two threads (session 15): 760 steps, 413 rays a step, 21.34 dB held
out, extraction 255 s at box / 2048 and 2048; 711 steps, 1190 rays a step, 23.17 dB, 161 s here,
with the mesh's snow fall-open share within 0.013 of it in each of four views."""

PRESETS: dict[str, TrainConfig] = {
    # The default: the finest level and the smallest step at CPU_FINEST (README: measured against
    # cpu-fine in session 15).
    "cpu": TrainConfig(
        model=FieldConfig(grid=HashGridSpec(n_features=4, log2_table_size=18, max_resolution=CPU_FINEST)),
        march=MarchConfig(step_cells=CPU_FINEST),
        samples_per_batch=1 << 17,
    ),
    # The cpu preset before session 15: instant-NGP's finest level (2048) and step (box / 2048),
    # for budgets of many more rays than minutes on two cores give.
    "cpu-fine": TrainConfig(samples_per_batch=1 << 17),
    "gpu": TrainConfig(
        model=FieldConfig(grid=HashGridSpec(n_levels=16, n_features=4, log2_table_size=21, max_resolution=4096)),
        occupancy=OccupancyConfig(max_resolution=512),
        steps=20000,
        rays_per_batch=16384,
        samples_per_batch=1 << 20,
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
        outer=OuterConfig(n_samples=8, grid=HashGridSpec(n_levels=4, n_features=2, log2_table_size=12, base_resolution=4,
                                                          max_resolution=32), hidden=16),
        steps=300,
        min_steps=20,
        rays_per_batch=1024,
        eval_every=100,
        checkpoint_every=100,
        occupancy_cells=1 << 14,
        normal_rays=128,
    ),
}


GRID_LR_FINAL = 0.3
"""The voxel grid's schedule ends at this share of its first rate (the hash field's at 0.1): an
explicit grid moves by the rate a step, and a loaded 8-minute fox run takes ~40 steps: with the
10x decay the grids' rate was 0.017 by step 30 and the training colour MSE 0.054, against 0.036
at a constant 0.1."""


def with_model(config: TrainConfig, name: str) -> TrainConfig:
    """`config` training the field `name` ('hash' or 'grid', `TrainConfig.field_model`); the grid
    with its own end of the learning-rate schedule (`GRID_LR_FINAL`)."""
    if name not in ("hash", "grid"):
        raise ConfigError(f"--model: 'hash' or 'grid', got {name!r}")
    if name == "grid" and config.field_model != "grid":
        config = replace(config, lr_final=config.lr * GRID_LR_FINAL)
    return replace(config, field_model=name)


def occupancy_due(step: int, every: int) -> bool:
    """Whether the occupancy grid is updated before `step`: every `every` steps, and sooner at
    the start (steps 1, 2, 4, 8, ... below `every`), where the grid is still full and every step
    pays for it."""
    if step <= 0:
        return False
    return step % every == 0 or (step < every and step & (step - 1) == 0)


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


def scene_box(ds: PosedImages, train: list[int], *, margin: float = 0.03, sparse: np.ndarray | None = None) -> np.ndarray:
    """(2, 3) world box for the field. With depth: the back-projected depth (0.05 and 99.95
    percentiles, against stray pixels). Without: the box of the triangulated sparse points
    `sparse` (`sparse.points_box`) within the dataset's own box when it has one (instant-ngp's
    `aabb_scale` cube is a bound that holds the cameras too), else the dataset's box, else the
    camera centres' box grown to twice its size. A margin of `margin` times the size is added on
    every side of a box estimated here (a box the dataset states is used as it is)."""
    if ds.depths is None:
        found = sparse_box(ds, sparse)
        if found is not None:
            return found
        if ds.aabb is not None:
            return np.asarray(ds.aabb, np.float64)
        c = np.stack([ds.cameras[i].origin for i in train])
        lo, hi = c.min(0), c.max(0)
        size = np.maximum(hi - lo, 1.0)
        lo, hi = lo - size / 2, hi + size / 2
    elif ds.aabb is not None:
        return np.asarray(ds.aabb, np.float64)
    else:
        pts = []
        for i in train:
            cam = ds.cameras[i]
            o, d, cos = camera_rays(cam)
            z = torch.from_numpy(ds.depths[i].reshape(-1))
            ok = torch.isfinite(z)
            pts.append((o[ok] + d[ok] * (z[ok] / cos[ok])[:, None]).numpy())
        pts = np.concatenate(pts + [np.stack([ds.cameras[i].origin for i in train])])
        lo, hi = np.percentile(pts, 0.05, axis=0), np.percentile(pts, 99.95, axis=0)
    size = hi - lo
    return np.stack([lo - margin * size, hi + margin * size])


def sparse_box(ds: PosedImages, sparse: np.ndarray | None) -> np.ndarray | None:
    """(2, 3) box of the triangulated points `sparse` (`sparse.points_box`) within the dataset's
    own box when it has one; None when there are too few points or the two boxes do not meet."""
    from .sparse import points_box

    found = None if sparse is None else points_box(sparse)
    if found is not None and ds.aabb is not None:
        given = np.asarray(ds.aabb, np.float64)
        lo, hi = np.maximum(found[0], given[0]), np.minimum(found[1], given[1])
        found = np.stack([lo, hi]) if (hi > lo).all() else None
    return found


class FieldBox(NamedTuple):
    """A new run's box (`field_box`)."""

    aabb: np.ndarray
    """(2, 3) the field's box."""
    march: MarchConfig
    """`config.march` resolved for it."""
    support: "SeenSupport | None"
    """The support the box grew to hold (`support_grown_box`), whose underside setup carves
    (`carve.carve_under`); None where there is none or the look-at point lies on it."""


def field_box(ds: PosedImages, train: list[int], config: "TrainConfig", *, progress: bool = False, log=None) -> FieldBox:
    """A new run's box and march. Without depth (and with `config.sparse_box`) the box comes from
    the triangulated sparse points and the march starts at half their nearest depth; with depth,
    from the depth maps; with `config.support_box`, grown to the support (`support_grown_box`)."""
    sparse, near = None, nearest_depth(ds, train)
    if ds.depths is None and config.sparse_box:
        from .sparse import nearest_point_depth, sparse_points

        cams = [ds.cameras[i] for i in train]
        with _bar(progress, total=len(cams), desc="setup: sparse points", unit="step") as sbar:
            sparse = sparse_points(cams, _codes(ds, train), progress=sbar)
        if sparse_box(ds, sparse) is not None:  # points too few to bound the box set no near bound either
            near = nearest_point_depth(cams, sparse)
    aabb = scene_box(ds, train, sparse=sparse)
    if sparse is not None:
        given = 'none' if ds.aabb is None else np.round(np.asarray(ds.aabb), 3).tolist()
        if sparse_box(ds, sparse) is not None:
            _say(log, f"scene box from {len(sparse)} triangulated points: {np.round(aabb[0], 3).tolist()} .. "
                      f"{np.round(aabb[1], 3).tolist()} (the dataset's: {given})")
        else:
            _say(log, f"scene box: {len(sparse)} triangulated points bound no box (too few, or outside the "
                      f"dataset's box {given}): using {'the dataset' if ds.aabb is not None else 'the camera centres'}'s box "
                      f"{np.round(aabb[0], 3).tolist()} .. {np.round(aabb[1], 3).tolist()}")
    support = None
    if config.support_box:
        aabb, support = support_grown_box(ds, train, aabb, log=log)
    focal = float(np.median([min(ds.cameras[i].fx, ds.cameras[i].fy) for i in train]))
    return FieldBox(aabb, resolve_march(config.march, aabb, focal, near), support)


def support_grown_box(ds: PosedImages, train: list[int], aabb: np.ndarray, *, config=None, log=None):
    """`aabb` (2, 3) grown to hold the support the training cameras look down at in the dataset's
    own points (`sparse.seen_support_box`), within the dataset's stated box (a bound: instant-ngp's
    cube), by at most `SparseConfig.support_max_growth` of its longest side on each face
    -> (box (2, 3), the support where the object stands on it, else None). Under a support the
    object stands on nothing is seen: on the axis nearest its normal the box ends where the
    support's does; a plane the look-at point lies on (perhaps the object's own top) never cuts
    the box. The log says what grew, what was cut, or why nothing did."""
    from .sparse import SparseConfig, seen_support_box

    config = SparseConfig() if config is None else config
    if ds.depths is not None:
        _say(log, "--support-box: the dataset has depth maps, which bound the box: not grown")
        return aabb, None
    seen = seen_support_box(ds.points, np.stack([ds.cameras[i].c2w for i in train]), config)
    if seen.box is None:
        _say(log, f"--support-box: box not grown: {seen.why}")
        return aabb, None
    support = seen.box
    if ds.aabb is not None:
        support = np.stack([np.maximum(support[0], ds.aabb[0]), np.minimum(support[1], ds.aabb[1])])
        if not (support[1] > support[0]).all():
            _say(log, f"--support-box: box not grown: the support ({seen.why}) lies outside the dataset's box")
            return aabb, None
    grown = np.stack([np.minimum(aabb[0], support[0]), np.maximum(aabb[1], support[1])])
    if seen.stood_on:  # the sparse box's margin under the table goes too
        a = int(np.argmax(np.abs(seen.normal)))
        if seen.normal[a] > 0:
            grown[0, a] = max(grown[0, a], support[0, a])
        else:
            grown[1, a] = min(grown[1, a], support[1, a])
    reach = config.support_max_growth * float((aabb[1] - aabb[0]).max())
    cap = np.stack([aabb[0] - reach, aabb[1] + reach])
    capped = bool(np.any(grown[0] < cap[0]) or np.any(grown[1] > cap[1]))
    grown = np.stack([np.maximum(grown[0], cap[0]), np.minimum(grown[1], cap[1])])
    box = lambda b: f"{np.round(b[0], 3).tolist()} .. {np.round(b[1], 3).tolist()}"  # noqa: E731
    kept = seen if seen.stood_on else None
    if np.array_equal(grown, aabb):
        _say(log, f"--support-box: the support the cameras look down at ({seen.why}) is inside the box already")
        return aabb, kept
    grew = bool(np.any(grown[0] < aabb[0]) or np.any(grown[1] > aabb[1]))
    cut = bool(np.any(grown[0] > aabb[0]) or np.any(grown[1] < aabb[1]))
    what = " and ".join(w for w, on in (("grown to hold the support", grew), ("ended under the support", cut)) if on)
    _say(log, f"scene box {what} the cameras look down at ({seen.why}): {box(grown)}")
    if capped:
        _say(log, f"--support-box: the support reaches {box(support)}, past {config.support_max_growth:g} of the "
                  f"box's longest side beyond it on some face: cut there (sparse.SparseConfig.support_max_growth)")
    return grown, kept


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
    empty: torch.Tensor | None = None  # (B,) bool, True: the image says nothing is there (its rgb is no colour)

    def head(self, n: int) -> "RayBatch":
        """The first n rays (all of them when n >= B)."""
        if n >= self.origins.shape[0]:
            return self
        cut = lambda t: None if t is None else t[:n]  # noqa: E731
        return RayBatch(*(cut(getattr(self, f)) for f in ("origins", "dirs", "rgb", "image", "labels", "depth", "empty")))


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
        if sum(counts) == 0:  # every training pixel masked out (or transparent, with --alpha mask)
            raise ConfigError(f"{ds.paths[images[0]].parent if images else 'dataset'}: no training pixel is left: every one is "
                              "masked out or transparent "
                              "(--alpha empty trains transparent pixels as empty space)")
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
        self.empty = None if ds.empty is None else cat([
            e.reshape(-1) if k is None else e.reshape(-1)[k] for e, k in zip((ds.empty[i] for i in images), keep)])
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
                        None if self.depth is None else self.depth[idx], None if self.empty is None else self.empty[idx])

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


def batch_loss(bundle: FieldBundle, batch: RayBank, config: TrainConfig, generator: torch.Generator, *,
               prepass: bool = False, support: FrustumSupport | None = None) -> tuple[torch.Tensor, dict]:
    """The weighted sum of the losses on one batch of rays, and each term (floats) for the log.

    prepass: cut the samples behind transmittance `config.early_stop` first (`render_rays`).
    The log's "behind" is the share of marched samples behind it (what decides the next step's
    pre-pass, `TrainConfig.early_stop_share`). support: the training cameras' frustum support
    (`near_camera_support`), needed by the near-camera term when it is on."""
    w = config.losses
    if w.near_camera and support is None:
        raise ConfigError("losses.near_camera: the term needs the training cameras' frustum support (near_camera_support)")
    r = render_rays(bundle, batch.origins, batch.dirs, image=batch.image, jitter=True, generator=generator,
                    early_stop=config.early_stop if prepass else 0.0, sample_budget=config.samples_per_batch)
    batch = batch.head(r.n_rays)  # the rays the sample budget kept
    rgb, target = r.rgb, batch.rgb
    if batch.empty is not None:  # an empty ray's rgb is no colour of the scene
        rgb, target = rgb[~batch.empty], target[~batch.empty]
    if len(rgb) == 0:  # a batch of empty rays alone: no colour term
        color = r.rgb.sum() * 0.0
    elif config.color_space == "srgb":
        color = L.color_mse(srgb_encode(rgb), srgb_encode(target))
    else:
        color = L.color_mse(rgb, target)
    terms = {"color": color}
    if w.empty and batch.empty is not None:
        terms["empty"] = L.empty_loss(r.optical_depth[batch.empty])
    scale = bundle.scale
    has_samples = r.values is not None
    if w.semantic and batch.labels is not None and has_samples:
        prob = L.render_semantics(r.comp.weights, r.values.logits, r.samples, SKY)
        terms["semantic"] = L.semantic_ce(prob, batch.labels)
    if w.normal and has_samples:
        # The same share of the rays under a sample budget (it costs a second encoding of them).
        k = min(config.normal_rays, r.samples.n_rays, math.ceil(config.normal_rays * r.n_rays / config.rays_per_batch))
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
    if w.near_camera and has_samples:
        surface = L.surface_distance(median_depth(r).detach())
        region = torch.zeros(len(r.samples), dtype=torch.bool, device=r.points.device)
        if surface is not None:  # an untrained field has no surface yet to be in front of
            at = support.at(r.points.detach())
            region = L.near_camera_region(at.share, at.nearest_m, surface, min_share=w.near_camera_share,
                                          ratio=w.near_camera_ratio)
        terms["near_camera"] = L.near_camera_loss(r.comp.weights, r.samples, region)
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
    if isinstance(bundle.field, VoxelField) and bundle.field.training:
        # The voxel grid's total variation, weighted inside; its gradient is applied at once.
        log["tv"] = bundle.field.tv_add_grad(generator)
    log["samples_per_ray"] = len(r.samples) / max(r.samples.n_rays, 1)
    log["rays"] = r.n_rays
    if r.marched > len(r.samples):
        log["behind"] = 1.0 - len(r.samples) / r.marched
    elif config.early_stop > 0 and len(r.samples):
        log["behind"] = float((r.comp.transmittance.detach() <= config.early_stop).float().mean())
    else:
        log["behind"] = 0.0
    return total, log


def near_camera_support(config: TrainConfig, cameras: list[Camera], aabb: np.ndarray, device=None) -> FrustumSupport | None:
    """The training cameras' frustum support over the box (`support.frustum_support`) when the
    run's near-camera term is on (`LossWeights.near_camera`), else None (nothing to compute)."""
    w = config.losses
    return frustum_support(cameras, aabb, cells=w.near_camera_cells, device=device) if w.near_camera else None


def alpha_record(ds: PosedImages) -> dict:
    """field.json's record of how a run reads transparent pixels: `alpha` (the mode, "empty" or
    "mask", `io.dataset.load_dataset`) and `empty_pixels` (how many of the dataset's are empty)."""
    return {"alpha": ds.alpha, "empty_pixels": 0 if ds.empty is None else int(sum(int(e.sum()) for e in ds.empty))}


def scored_pixels(ds: PosedImages, images: list[int]) -> list[np.ndarray | None] | None:
    """Per image None or (H, W) bool: the pixels whose colour is a measurement of the scene (in the
    mask, not empty), what the held-out PSNR is taken on; None where every pixel is."""
    masks, empty = ds.masks, ds.empty
    if masks is None and empty is None:
        return None
    out = []
    for i in images:
        k = None if masks is None else masks[i]
        if empty is not None:
            k = ~empty[i] if k is None else k & ~empty[i]
        out.append(k)
    return out


def heldout_scene_rays(ds: PosedImages, images: list[int], n: int, *, seed: int = 0):
    """`evaluate.heldout_rays` of n pixels of views `images` that show the scene (`scored_pixels`):
    what a held-out PSNR is taken on, in training and in the bench (`bench.field`)."""
    from .evaluate import heldout_rays

    return heldout_rays([ds.cameras[i] for i in images], _codes(ds, images), n, seed=seed, keep=scored_pixels(ds, images))


def heldout_empty_rays(ds: PosedImages, images: list[int], n: int, *, seed: int = 0):
    """`evaluate.heldout_rays` of n pixels of views `images` that the dataset says are empty (F18)
    and a given mask keeps (a pixel cut away by the mask is no measurement of the field's fog
    either), or None where there is none: no transparent pixel in the held-out views, whose fog
    would be the NaN of an empty mean."""
    from .evaluate import heldout_rays

    if ds.empty is None or not images:
        return None
    keep = [ds.empty[i] if ds.masks is None else ds.empty[i] & ds.masks[i] for i in images]
    if not any(k.any() for k in keep):
        return None
    return heldout_rays([ds.cameras[i] for i in images], _codes(ds, images), n, seed=seed, keep=keep)


def _codes(ds: PosedImages, images: list[int]) -> list[np.ndarray]:
    """The images' sRGB codes where the dataset keeps them (no linear copy), else its images."""
    codes = getattr(ds.images, "codes", ds.images)
    return [codes[i] for i in images]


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


@dataclass(frozen=True)
class Schedule:
    """Where the current learning-rate decay starts: step 0 at `lr` for a new run; where a resumed
    run stood when `--resume --minutes M` extended its budget (from the rate it had then, so the
    extension carries on annealing instead of jumping back to the first rate)."""

    step: int = 0
    train_s: float = 0.0
    lr: float | None = None
    """None: the config's `lr`."""


def schedule_fraction(config: TrainConfig, step: int, train_s: float, schedule: Schedule = Schedule()) -> float:
    """How much of the schedule is done, in [0, 1]: steps, or training time when it runs out first
    (both counted from where `schedule` starts)."""
    frac = 0.0
    if config.steps is not None:
        frac = (step - schedule.step) / max(config.steps - schedule.step, 1)
    if config.max_minutes is not None:
        frac = max(frac, (train_s - schedule.train_s) / max(60.0 * config.max_minutes - schedule.train_s, 1e-9))
    return min(max(frac, 0.0), 1.0)


def learning_rate(config: TrainConfig, step: int, train_s: float, schedule: Schedule = Schedule()) -> float:
    """lr0 * (lr_final / lr0) ** fraction done: exponential decay over the steps or the time budget,
    lr0 the rate where the schedule starts (`config.lr` for a new run)."""
    lr0 = config.lr if schedule.lr is None else schedule.lr
    return lr0 * (config.lr_final / lr0) ** schedule_fraction(config, step, train_s, schedule)


# --- the run ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainResult:
    step: int
    train_seconds: float
    """Time in training steps, this run's and the sessions' before it (the budget's clock)."""
    psnr_heldout: float | None
    history: list[dict]
    setup_seconds: float = 0.0
    """This session's setup: dataset, box, rays, occupancy carving."""
    eval_seconds: float = 0.0
    """This session's held-out evaluations, the final one included."""
    budget_minutes: float | None = None
    """The training budget the run ended with (None: steps only)."""
    finished: bool = False
    """The schedule's end was reached (last step or budget), not an interruption (`until_step`)."""


class UndertrainedError(ConfigError):
    """A run has too few steps to extract from: one line saying how to continue it."""


def constant_psnr(target_srgb: np.ndarray) -> float:
    """PSNR (dB) of the best constant colour (the mean) against sRGB pixels (N, 3): what a field
    that learnt nothing but the average colour scores."""
    t = np.asarray(target_srgb, np.float64).reshape(-1, 3)
    if not len(t):
        return float("nan")
    return -10.0 * math.log10(max(float(((t - t.mean(0)) ** 2).mean()), 1e-20))


def learnt(history: list[dict]) -> tuple[float | None, float | None]:
    """(held-out PSNR, the constant colour's PSNR on the same pixels) of the last evaluation in a
    run's history that has both; (None, None) when there is none."""
    for h in reversed(history):
        if "psnr_heldout" in h and "psnr_constant" in h:
            return float(h["psnr_heldout"]), float(h["psnr_constant"])
    return None, None


def require_trained(out: str | Path, step: int, config: TrainConfig, *, history: list[dict] = (),
                    dataset: str = "DATASET") -> None:
    """Refuse to go on from a field that has learnt too little to extract a mesh from: with a
    held-out evaluation in `history`, its PSNR must be `config.min_gain_db` above the mean
    colour's (`constant_psnr`); without one, at least `config.min_steps` steps. A field of 0
    steps is always refused."""
    again = (f"nothing extracted, the checkpoint is kept: continue with "
             f"`geoweather reconstruct {dataset} --out {out} --resume --minutes M`")
    psnr, base = learnt(list(history))
    if step > 0 and psnr is not None and math.isfinite(base):
        if psnr >= base + config.min_gain_db:
            return
        raise UndertrainedError(
            f"{out}: trained only {step} steps: held-out PSNR {psnr:.2f} dB, less than {config.min_gain_db:g} dB above "
            f"the mean colour's {base:.2f} dB (the field has learnt too little to extract a mesh from); {again}")
    if step < max(config.min_steps, 1):
        raise UndertrainedError(
            f"{out}: trained only {step} steps (at least {config.min_steps} are needed before a mesh is extracted "
            f"without a held-out evaluation); {again}")


def build_bundle(config: TrainConfig, aabb: np.ndarray, n_images: int) -> FieldBundle:
    if config.field_model == "grid":
        field_ = VoxelField(config.voxel, aabb, n_images, seed=config.seed)
        occupancy = replace(config.occupancy, max_resolution=config.voxel.occupancy_resolution)
    else:
        field_, occupancy = RadianceField(config.model, aabb, n_images, seed=config.seed), config.occupancy
    bundle = FieldBundle(
        field_,
        Background(seed=config.seed + 1),
        OccupancyGrid(aabb, occupancy),
        resolve_march(config.march, aabb),
        OuterField(config.outer, aabb, seed=config.seed + 2) if config.outer.n_samples > 0 else None,
    )
    sync_march(bundle)
    return bundle


def sync_march(bundle: FieldBundle) -> None:
    """A voxel field marches at `step_ratio` of its current voxel (it changes as the grid is
    upsampled); the hash field keeps its configured step."""
    f = bundle.field
    if isinstance(f, VoxelField):
        bundle.march = replace(bundle.march, step_min_m=f.config.step_ratio * f.voxel_m)


class GridOptimizer:
    """Adam for a voxel field's dense parameters (heads, embeddings, background, outer shell) and
    lazy Adam (`voxel.GridAdam`: only the vertices a step touched move) for its grids.

    The grids' rate is the run's times `voxel.grid_lr_scale` (the group's "lr_scale"). Their
    moments start afresh after an upsample (new tensors) and on resume: a checkpoint holds the
    dense part's state only (the grids' moments would triple a checkpoint of the final grid)."""

    def __init__(self, bundle: FieldBundle, config: TrainConfig):
        f = bundle.field
        others = [bundle.background] + ([bundle.outer] if bundle.outer is not None else [])
        dense = f.dense_parameters() + [p for m in others for p in m.parameters()]
        self.dense = torch.optim.Adam(dense, lr=config.lr, betas=(0.9, 0.99), eps=1e-15, fused=True)
        self.sparse = None
        self.reset_grid(f)

    def reset_grid(self, f: VoxelField) -> None:
        lr = self.dense.param_groups[0]["lr"]
        self.sparse = GridAdam(f, lr * f.config.grid_lr_scale)
        self.sparse.param_groups[0]["lr_scale"] = f.config.grid_lr_scale

    @property
    def param_groups(self) -> list[dict]:
        return self.dense.param_groups + self.sparse.param_groups

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.dense.zero_grad(set_to_none=set_to_none)
        self.sparse.zero_grad(set_to_none=set_to_none)

    def step(self) -> None:
        self.dense.step()
        self.sparse.step()

    def state_dict(self) -> dict:
        return {"dense": self.dense.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.dense.load_state_dict(state["dense"])


def make_optimizer(bundle: FieldBundle, config: TrainConfig):
    """The run's optimiser: fused Adam over every parameter (hash field), `GridOptimizer` (voxel)."""
    if isinstance(bundle.field, VoxelField):
        return GridOptimizer(bundle, config)
    # fused: one kernel over each tensor instead of a dozen passes over the 13M-entry hash table.
    return torch.optim.Adam(trainable(bundle), lr=config.lr, betas=(0.9, 0.99), eps=1e-15, fused=True)


def set_learning_rate(opt, lr: float) -> None:
    for g in opt.param_groups:
        g["lr"] = lr * g.get("lr_scale", 1.0)


def predicted_steps(config: TrainConfig, step: int, train_s: float) -> float:
    """The step the schedule is predicted to end at: `config.steps`, or where the time budget runs
    out at the rate the run has had so far (`step / train_s`), whichever is first; inf with
    neither known (no budget, or no step timed yet)."""
    ends = float("inf") if config.steps is None else float(config.steps)
    if config.max_minutes is not None and step > 0 and train_s > 0:
        ends = min(ends, step + (60.0 * config.max_minutes - train_s) * step / train_s)
    return ends


def prune_due(config: VoxelConfig, step: int, done: float, *, ends: float = float("inf"),
              started: bool = False) -> bool:
    """Whether a voxel field prunes before `step` with `done` of its schedule behind it (in
    [0, 1], `schedule_fraction`), its schedule predicted to end at step `ends`
    (`predicted_steps`): from `prune_from_step`; from `prune_from_share` of it (never before
    `prune_min_step`) only when `ends` comes before `prune_from_step`; always once the run has
    `started` pruning (a resumed, extended run keeps its occupancy moving)."""
    if started or step >= config.prune_from_step:
        return True
    return ends < config.prune_from_step and step >= config.prune_min_step and done >= config.prune_from_share


def update_occupancy(bundle: FieldBundle, config: TrainConfig, step: int, generator: torch.Generator, *,
                     done: float = 0.0, ends: float = float("inf"), started: bool = False) -> bool:
    """The occupancy update before `step`, `done` of the schedule behind it and its end predicted
    at step `ends`: the voxel field's exact bound (once `prune_due`; `started`: it has pruned
    before), or the hash field's sampled measurement. True when a voxel field pruned."""
    f = bundle.field
    if isinstance(f, VoxelField):
        if prune_due(f.config, step, done, ends=ends, started=started):
            bundle.occupancy.set_bound(f.occupancy_bound(bundle.occupancy.resolution), f.prune_threshold(), f.config.prune_keep)
            return True
        return False
    bundle.occupancy.update(f.density, n_cells=config.occupancy_cells, generator=generator)
    return False


def upsample_due(bundle: FieldBundle, opt, step: int) -> bool:
    """Move a voxel field to the stage `step` asks for (`voxel.upsample_at`); True when it moved
    (its optimiser's grid part, march step and occupancy are then brought along)."""
    f = bundle.field
    if not isinstance(f, VoxelField) or not f.upsample_to(f.stage_due(step)):
        return False
    if isinstance(opt, GridOptimizer):
        opt.reset_grid(f)
    sync_march(bundle)
    return True


def trainable(bundle: FieldBundle) -> list[torch.nn.Parameter]:
    """The parameters the optimiser moves, in a fixed order (the optimiser state follows it)."""
    mods = [bundle.field, bundle.background] + ([bundle.outer] if bundle.outer is not None else [])
    return [p for m in mods for p in m.parameters()]


def bundle_state(bundle: FieldBundle) -> dict:
    state = {"field": bundle.field.state_dict(), "background": bundle.background.state_dict(),
             "occupancy": bundle.occupancy.compact_state()}
    if bundle.outer is not None:
        state["outer"] = bundle.outer.state_dict()
    return state


def load_bundle_state(bundle: FieldBundle, ckpt: dict) -> None:
    bundle.field.load_state_dict(ckpt["field"])
    bundle.background.load_state_dict(ckpt["background"])
    bundle.occupancy.load_compact_state(ckpt["occupancy"])
    if bundle.outer is not None:
        bundle.outer.load_state_dict(ckpt["outer"])
    sync_march(bundle)  # a voxel field's grid may be at a later stage than when built


def load_run(run: str | Path, *, device: str = "auto") -> tuple[FieldBundle, dict, dict]:
    """The trained bundle of a run folder -> (bundle, run info from field.json, checkpoint)."""
    run = Path(run)
    info = read_run_info(run)
    config = run_config(info, run)
    dev = pick_device(device)
    ckpt = load_checkpoint(run / CHECKPOINT_NAME, map_location=dev)
    bundle = build_bundle(config, np.asarray(info["aabb"]), info["n_train"]).to(dev)
    load_bundle_state(bundle, ckpt)
    for m in (bundle.field, bundle.background, bundle.occupancy):
        m.eval()
    return bundle, info, ckpt


def run_config(info: dict, run: Path) -> TrainConfig:
    """The TrainConfig a run was trained with (field.json's "config"). Runs stored before the
    outer shell existed decode without one (`outer.n_samples` 0), as they were trained.

    Runs written before `FieldConfig.cubic_cells` existed stretched each axis of the box to the
    unit cube: a stored model config without the key means False, so those fields decode as
    they were trained."""
    d = json.loads(json.dumps(info["config"]))
    d.pop("eval_views", None)  # runs before the subsampled evaluation; no effect on the field
    d.setdefault("outer", {"n_samples": 0})  # runs before the outer shell had none
    d.setdefault("field_model", "hash")  # runs before the voxel field were all hash fields
    model = d.get("model")
    if isinstance(model, dict) and "cubic_cells" not in model:
        model["cubic_cells"] = False
    return config_from_dict(TrainConfig, d, where=str(Path(run) / RUN_MARKER))


def _run_has(info: dict, key: str, frame_keys: tuple[str, str]) -> bool:
    """field.json's flag `key`; for a run written before field.json had it, whether its
    dataset's transforms.json names files under either of `frame_keys` in any frame."""
    if key in info:
        return bool(info[key])
    from ..io.transforms import parse_transforms

    try:
        t = parse_transforms(Path(info.get("dataset") or ""))  # a transforms.json or the split layout
    except (ConfigError, OSError):
        return False
    return any(f.raw.get(frame_keys[0]) or f.raw.get(frame_keys[1]) for f in t.frames)


def run_has_semantics(info: dict) -> bool:
    """Whether the run trained its semantic head on labels (its dataset's semantics images): if not,
    the head's argmax is noise. field.json says so (`semantics`); a run written before it did: its
    transforms.json names semantics files."""
    return _run_has(info, "semantics", ("semantics_file_path", "semantics_path"))


def run_has_metric_depth(info: dict) -> bool:
    """Whether the run trained on metric depth (its dataset's depth maps, in metres, taken as ray
    distances: the field's unit is then the metre). field.json says so (`metric_depth`); a run
    written before it did: its transforms.json has depth files."""
    return _run_has(info, "metric_depth", ("depth_file_path", "depth_path"))


def read_run_info(run: Path) -> dict:
    p = Path(run) / RUN_MARKER
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: not a field run (no {RUN_MARKER})") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{p}: unreadable ({e})") from None


def warm_up(bundle: FieldBundle, bank: RayBank, config: TrainConfig, n_rays: int = 256, *,
            support: FrustumSupport | None = None) -> None:
    """One forward and backward pass on a few rays, thrown away, so that the kernels' compilation
    (numba, first calls into torch: tens of seconds on a loaded machine) is setup, not the first
    step of the budget. Evaluation mode, so the occupancy grid is not touched; its own generator,
    so the run's random stream is the same as without it; gradients discarded."""
    was_training = bundle.field.training
    bundle.field.eval()
    dev = bundle.aabb.device
    try:
        g = torch.Generator(device=dev).manual_seed(12345)
        idx = torch.randint(0, len(bank), (min(n_rays, len(bank)),), generator=g, device=dev)
        batch = bank.batch(idx)
        loss, _ = batch_loss(bundle, batch, config, g, support=support)
        loss.backward()
        with torch.no_grad():
            render_rays(bundle, batch.origins, batch.dirs)  # the evaluation's path too
    finally:
        for p in trainable(bundle):
            p.grad = None
        bundle.field.train(was_training)


def _bar(progress: bool, **kw):
    from tqdm import tqdm

    return tqdm(disable=not progress, dynamic_ncols=True, leave=True, **kw)


def _say(log, msg: str) -> None:
    if log is not None:
        log(msg)


def train(
    dataset: str | Path | PosedImages,
    out: str | Path,
    config: TrainConfig = PRESETS["cpu"],
    *,
    resume: bool = True,
    progress: bool = True,
    steps: int | None = None,
    until_step: int | None = None,
    extend_minutes: float | None = None,
    log=None,
    setup_started: float | None = None,
    loss_changes: dict | None = None,
) -> TrainResult:
    """Train (or resume) the field of `dataset` into run folder `out`.

    Three phases, each timed and with its progress bar: setup (dataset, box, rays, occupancy
    carving), training (the budget: `config.max_minutes` of time in steps, the bar's ETA from
    it), the final held-out evaluation. `steps` overrides the config's schedule length;
    `until_step` stops (with a checkpoint) at that step of the schedule, as an interruption would,
    so that a later call resumes from there. `extend_minutes`, on a resumed run, gives it that much
    more training time than it has had (the learning rate anneals on from where it stood). `log`:
    a callable for one-line messages (held-out PSNR against time, the extended budget), or None.
    `setup_started`: the `time.perf_counter()` at which the caller began setting up (loading the
    dataset it passes), counted into the setup time. `loss_changes`: fields of `LossWeights` to
    change from here on, on a resumed run too (`reconstruct --resume --near-camera W`: a term
    turned on for the rest of a run); field.json then records them.
    The run's timings and PSNR curve are written to `reconstruct.json` beside the checkpoint.
    """
    from .carve import carve_under, carve_unseen, seed_occupancy
    from .evaluate import empty_opacity, score

    t_setup = time.perf_counter() if setup_started is None else setup_started
    out = Path(out)
    ds = dataset if isinstance(dataset, PosedImages) else load_dataset(dataset)
    ckpt_path = out / CHECKPOINT_NAME
    resuming = resume and ckpt_path.exists()
    if resuming:
        info = read_run_info(out)
        config = run_config(info, out)
    if steps is not None:
        config = replace(config, steps=int(steps))
    if loss_changes:
        unknown = sorted(set(loss_changes) - {f.name for f in dataclass_fields(L.LossWeights)})
        if unknown:
            raise ConfigError(f"losses.{unknown[0]}: no such loss weight")
        config = replace(config, losses=replace(config.losses, **loss_changes))
    dev = pick_device(config.device)
    train_idx, held_idx = split_indices(ds, config.holdout_every)
    if not train_idx:
        raise ConfigError("dataset: no training images")
    if resuming:
        aabb, under = np.asarray(info["aabb"]), None  # the box, and the carving under its support, were set at its start
        if info["train"] != train_idx:
            raise ConfigError(f"{out}: the checkpoint was trained on another split of the images")
    else:
        aabb, march, under = field_box(ds, train_idx, config, progress=progress, log=log)
        config = replace(config, march=march)
    ckpt = load_checkpoint(ckpt_path, map_location=dev) if resuming else None
    step, train_s, history = (ckpt["step"], ckpt["train_seconds"], ckpt["history"]) if ckpt else (0, 0.0, [])
    prepass = bool(ckpt.get("prepass", False)) if ckpt else False  # the next step's early-termination pre-pass
    schedule = Schedule(**ckpt["schedule"]) if ckpt and "schedule" in ckpt else Schedule()
    pruned_from = ckpt.get("pruned_from") if ckpt else None  # the step a voxel field first pruned at
    if extend_minutes is not None:
        check_positive("--minutes", extend_minutes)
        if resuming:
            lr_now = learning_rate(config, step, train_s, schedule)
            old = config.max_minutes
            config = replace(config, max_minutes=train_s / 60.0 + float(extend_minutes), steps=None)
            schedule = Schedule(step=step, train_s=train_s, lr=lr_now)
            was = "no time budget" if old is None else f"a budget of {old:.1f} min"
            _say(log, f"resuming {out} at step {step} after {train_s / 60:.1f} min of training ({was}): "
                      f"budget extended by {float(extend_minutes):g} min to {config.max_minutes:.1f} min")
        else:
            config = replace(config, max_minutes=float(extend_minutes))
    elif resuming:
        _say(log, f"resuming {out} at step {step} after {train_s / 60:.1f} min of training")
    bundle = build_bundle(config, aabb, len(train_idx)).to(dev)
    gen = torch.Generator(device=dev).manual_seed(config.seed)
    if ckpt:
        load_bundle_state(bundle, ckpt)  # before the optimiser: a voxel grid is resized to its stage
    opt = make_optimizer(bundle, config)
    if ckpt:
        opt.load_state_dict(ckpt["optimizer"])
        gen.set_state(ckpt["generator"])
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
            "metric_depth": ds.depths is not None,
            "semantics": ds.semantics is not None,
            **alpha_record(ds),
            "config": config_to_dict(config),
            "labels": {k: v for k, v in LABELS.items() if v < FIELD_CLASSES},  # the head's classes
            # The support the training cameras look down at in the capture's own points, which the
            # scene frame takes for its ground (`field_scene.run_seen_support`), or why there is none.
            "sfm_support": support_record(ds.points, np.stack([ds.cameras[i].c2w for i in train_idx])),
        }
    info["config"] = config_to_dict(config)  # `steps` or the budget may have changed
    if "alpha" not in info:
        # A run from before F18 records no alpha: it goes on in the mode it is resumed with
        # (`reconstruct --resume --alpha empty`), and a later resume without --alpha must find
        # that mode here, not fall back to mask half-way.
        info.update(alpha_record(ds))
    try:
        atomic_write_text(out / RUN_MARKER, json.dumps(info, indent=1))
    except OSError as e:
        raise CheckpointError(f"{out / RUN_MARKER}: could not write ({e.strerror or e})") from None
    bank = ray_bank(ds, train_idx, dev)
    if not resuming:
        train_cams = [ds.cameras[i] for i in train_idx]
        with _bar(progress, total=len(train_cams), desc="setup: carving", unit="view") as bar:
            if bank.depth is not None and config.seed_occupancy_from_depth:
                seed_occupancy(bundle.occupancy, bank, train_cams, [ds.depths[i] for i in train_idx], progress=bar)
            else:
                carve_unseen(bundle.occupancy, train_cams, progress=bar)
            carved = None if under is None else carve_under(bundle.occupancy, under.plane.normal, under.plane.offset,
                                                           under.distance)
            bar.update(bar.total - bar.n)
        if carved is not None:  # after the bar, on a line of its own (review table-7)
            _say(log, f"setup: {carved} occupancy cells more than {under.distance:.3g} under the support carved "
                      f"(nothing under a table is seen)")
    final_rays = heldout_scene_rays(ds, held_idx, config.final_eval_rays, seed=config.seed)
    eval_rays = final_rays.head(config.eval_rays)
    # The held-out pixels the dataset says are empty (F18): how much fog the field leaves there.
    empty_rays = heldout_empty_rays(ds, held_idx, config.eval_rays, seed=config.seed)

    def save():
        save_checkpoint(ckpt_path, {**bundle_state(bundle), "optimizer": opt.state_dict(), "generator": gen.get_state(),
                                    "step": step, "train_seconds": train_s, "history": history, "prepass": prepass,
                                    "pruned_from": pruned_from, "schedule": {"step": schedule.step, "train_s": schedule.train_s, "lr": schedule.lr}})

    support = near_camera_support(config, [ds.cameras[i] for i in train_idx], aabb, dev)
    warm_up(bundle, bank, config, support=support)
    setup_s = time.perf_counter() - t_setup
    _say(log, f"setup {setup_s:.1f} s: {len(train_idx)} training views, {len(bank)} rays, occupancy grid "
              f"{'x'.join(map(str, bundle.occupancy.resolution))} ({float(bundle.occupancy.visible.float().mean()):.0%} seen)")
    budget_s = None if config.max_minutes is None else 60.0 * config.max_minutes
    last_psnr = next((h["psnr_heldout"] for h in reversed(history) if "psnr_heldout" in h), None)
    log_path = out / "metrics.jsonl"
    eval_s = 0.0
    eval_every_s = None if budget_s is None else budget_s / config.eval_points
    next_eval_s = None if eval_every_s is None else (math.floor(train_s / eval_every_s) + 1) * eval_every_s

    def out_of_budget() -> bool:
        return budget_s is not None and train_s >= budget_s

    def schedule_done() -> bool:
        return (config.steps is not None and step >= config.steps) or out_of_budget()

    evaluated = [0]  # rays of the last evaluation (it may stop early, `score`)
    fog = {}  # the last evaluation's held-out empty pixels: heldout_empty_opacity and _rays

    def evaluate(rays, bar=None, max_seconds=None) -> float:
        """The held-out PSNR on `rays`, and with empty pixels their fog (`fog`): both in eval_s
        and within max_seconds together (the fog gets what the PSNR left, at least one chunk),
        so eval_share bounds an RGBA run's evaluations too (review captures-6)."""
        nonlocal eval_s
        t = time.perf_counter()
        value, evaluated[0] = score(bundle, rays, progress=bar, max_seconds=max_seconds)
        fog.clear()
        if empty_rays is not None:
            left = None if max_seconds is None else max(max_seconds - (time.perf_counter() - t), 0.0)
            fog["heldout_empty_opacity"], fog["heldout_empty_rays"] = empty_opacity(bundle, empty_rays, max_seconds=left)
        eval_s += time.perf_counter() - t
        return value

    def log_row(row: dict) -> None:
        history.append(row)
        with open(log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    final_row = None
    if budget_s is not None:
        bar = _bar(progress, total=round(budget_s), initial=min(round(train_s), round(budget_s)), desc="train", unit="s",
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}{postfix}]")
    else:
        bar = _bar(progress, total=config.steps, initial=step, desc="train", unit="step")
    try:
        while not schedule_done() and (until_step is None or step < until_step):
            t0 = time.perf_counter()
            moved = upsample_due(bundle, opt, step)
            if moved or occupancy_due(step, config.occupancy_every):
                # An extension lowers `done` (a longer budget): `pruned_from` keeps a run that has
                # pruned pruning, so its occupancy does not freeze where the last prune left it.
                if update_occupancy(bundle, config, step, gen, done=schedule_fraction(config, step, train_s),
                                    ends=predicted_steps(config, step, train_s), started=pruned_from is not None):
                    pruned_from = step if pruned_from is None else pruned_from
                if moved and progress:
                    bar.write(f"{train_s / 60:6.2f} min  step {step:6d}  voxel grid -> {'x'.join(map(str, bundle.field.shape))}")
            set_learning_rate(opt, learning_rate(config, step, train_s, schedule))
            idx = torch.randint(0, len(bank), (config.rays_per_batch,), generator=gen, device=dev)
            loss, terms = batch_loss(bundle, bank.batch(idx), config, gen, prepass=prepass, support=support)
            prepass = config.early_stop > 0 and terms["behind"] >= config.early_stop_share
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            dt = time.perf_counter() - t0
            train_s += dt
            row = {"step": step, "train_s": round(train_s, 3), "lr": opt.param_groups[0]["lr"], "loss": float(loss.detach()), **terms,
                   "occupied": float(bundle.occupancy.mask.float().mean())}
            if isinstance(bundle.field, VoxelField):
                row["grid"] = list(bundle.field.shape)
            if budget_s is None:
                due = step % config.eval_every == 0
            else:
                due = train_s >= next_eval_s
                while next_eval_s <= train_s:
                    next_eval_s += eval_every_s
            # Evaluations during training stay under eval_share of the training time (the first
            # one always runs); the final one comes after the loop.
            if len(eval_rays) and due and not schedule_done() and (eval_s <= config.eval_share * train_s or last_psnr is None):
                last_psnr = evaluate(eval_rays, max_seconds=None if budget_s is None else config.eval_share * budget_s / config.eval_points)
                row["psnr_heldout"] = last_psnr
                row["heldout_rays"] = evaluated[0]
                row["psnr_constant"] = constant_psnr(eval_rays.target_srgb[: evaluated[0]])
                row.update(fog)
                if progress:
                    bar.write(f"{train_s / 60:6.2f} min  step {step:6d}  held-out PSNR {last_psnr:6.2f} dB ({evaluated[0]} px)")
            if schedule_done():
                final_row = row  # logged after the final evaluation, with its PSNR
            elif step % 10 == 0 or "psnr_heldout" in row:
                log_row(row)
            bar.update(min(dt, max(budget_s - bar.n, 0)) if budget_s is not None else 1)
            bar.set_postfix(step=step, loss=f"{row['loss']:.4f}", psnr="-" if last_psnr is None else f"{last_psnr:.2f}", refresh=False)
            if step % config.checkpoint_every == 0:
                save()
    finally:
        bar.close()
    finished = schedule_done()
    already = bool(history) and history[-1].get("final") and history[-1]["step"] == step  # a finished run run again
    if finished and len(final_rays) and not already:
        # The final evaluation: as many of the drawn pixels as keep it within eval_share of the
        # budget at the render rate measured so far.
        n = len(final_rays)
        rate = sum(h.get("heldout_rays", 0) for h in history if "psnr_heldout" in h) / eval_s if eval_s > 0 else None
        if budget_s is not None and rate:
            n = int(min(n, max(len(eval_rays), rate * config.eval_share * budget_s)))
        rays = final_rays.head(n)
        with _bar(progress, total=len(rays), desc="evaluate", unit="px") as ebar:
            last_psnr = evaluate(rays, ebar, max_seconds=None if budget_s is None else config.eval_share * budget_s)
        final_row = {**(final_row or {"step": step, "train_s": round(train_s, 3)}),
                     "psnr_heldout": last_psnr, "heldout_rays": evaluated[0], "final": True,
                     "psnr_constant": constant_psnr(rays.target_srgb[: evaluated[0]]), **fog}
        if fog:
            _say(log, f"held-out empty pixels: 1 - T = {fog['heldout_empty_opacity']:.3f} (0: clear, {fog['heldout_empty_rays']} px)")
        _say(log, f"{train_s / 60:6.2f} min  step {step:6d}  held-out PSNR {last_psnr:6.2f} dB ({evaluated[0]} px, final)")
    if final_row is not None:
        log_row(final_row)
    save()
    result = TrainResult(step, train_s, last_psnr, history, setup_s, eval_s, config.max_minutes, finished)
    write_report(out, result)
    return result


REPORT_NAME = "reconstruct.json"


def write_report(out: Path, result: TrainResult, **extra) -> dict:
    """`reconstruct.json`: this session's setup, evaluation (and, from the CLI, extraction)
    seconds, the run's training seconds and budget, and its held-out PSNR against training time
    (what the bench reads)."""
    curve = [{"train_s": h["train_s"], "step": h["step"], "psnr_heldout": h["psnr_heldout"], "rays": h.get("heldout_rays"),
              "psnr_constant": h.get("psnr_constant")}
             for h in result.history if "psnr_heldout" in h]
    report = {"setup_s": round(result.setup_seconds, 3), "train_s": round(result.train_seconds, 3),
              "eval_s": round(result.eval_seconds, 3), "budget_minutes": result.budget_minutes, "steps": result.step,
              "finished": result.finished, "psnr_heldout": result.psnr_heldout, "psnr_curve": curve, **extra}
    atomic_write_text(Path(out) / REPORT_NAME, json.dumps(report, indent=1))
    return report


__all__ = ["PRESETS", "TrainConfig", "TrainResult", "UndertrainedError", "constant_psnr", "load_run", "near_camera_support",
           "require_trained", "train", "with_model", "write_report"]
