"""Posed-image datasets: a transforms.json (nerfstudio or instant-ngp) or a COLMAP model.

The file formats are read by `io.transforms` and `io.colmap`; this module loads what they name:
images (held as 8/16-bit sRGB codes, linear float32 on access: `io.images.LinearImages`), optional
depth, semantics and masks, and undistorts distorted cameras once (`io.undistort`), all with one
line naming the file for every bad input. Frames whose image file is missing are skipped with one
warning line that counts them (instant-ngp's published captures list frames they do not ship).
`downscale=N` (or "auto": the longest side <= AUTO_LONGEST_SIDE px) shrinks images and intrinsics
together; undistorted and downscaled images are cached (`io.undistort.cached_png`).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..config import ConfigError
from ..conventions import LABELS
from . import colmap
from .images import JPEG_REDUCTIONS, LinearImages, decode_file, jpeg_size, read_srgb_alpha, read_srgb_codes
from .lfs import check_not_lfs_pointer
from .transforms import SPLIT_FILES, FrameEntry, Transforms, parse_transforms
from .undistort import Distortion, cache_key, cache_root, cached_png, undistorter

# Class id meaning "no label" in semantics images (uint8 PNGs cannot store -1).
UNLABELLED_PNG = 255
AUTO_LONGEST_SIDE = 1600
"""downscale="auto": the smallest power of two that brings the longest side to this (nerfstudio's)."""
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".JPG", ".PNG")


@dataclass(frozen=True)
class PosedImages:
    """N posed images with optional per-pixel depth, semantics and masks.

    images[i]: (H_i, W_i, 3) float32 linear RGB, made on access from the stored sRGB codes
    (`images.codes[i]`: (H_i, W_i, 3) uint8, uint16 for 16-bit files); depths[i]: (H_i, W_i)
    float32 z-depth in metres, +inf for sky, NaN where unknown; semantics[i]: (H_i, W_i) int16 class
    ids, -1 unlabelled; masks[i]: (H_i, W_i) bool, True = use the pixel. Each optional tuple is None
    when the dataset has none of it. Cameras are pinholes: distortion was removed at load.
    """

    cameras: tuple[Camera, ...]
    images: LinearImages
    paths: tuple[Path, ...]
    depths: tuple[np.ndarray, ...] | None = None
    semantics: tuple[np.ndarray, ...] | None = None
    masks: tuple[np.ndarray, ...] | None = None
    split: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Named subsets ('train', 'val', 'test') of image indices, when the dataset names them."""
    aabb: np.ndarray | None = None
    """(2, 3) world box of the scene, when the dataset gives one (instant-ngp: its aabb_scale)."""
    file_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    """(4, 4) similarity from the file's coordinates to the frame of `cameras` and `aabb`:
    instant-ngp's `scale * p + offset`, identity otherwise (`io.transforms`)."""
    source: Path | None = None
    """The dataset file or folder it was loaded from."""
    skipped: tuple[str, ...] = ()
    """file_path of every listed frame whose image file does not exist."""
    downscale: int = 1
    empty: tuple[np.ndarray, ...] | None = None
    """empty[i]: (H_i, W_i) bool, True where the image says nothing is there (an RGBA image's
    transparent pixels, read with alpha="empty"): rays the field must leave empty, whose colour
    is no measurement. None when no image has any."""
    alpha: str = "mask"
    """How transparent pixels were read (ALPHA_MODES): a run records it, and a resumed run keeps it."""
    points: np.ndarray | None = None
    """(N, 3) the capture's own triangulated points in the frame of `cameras` (a COLMAP model's
    points3D), None where it has none (instant-ngp's transforms.json)."""

    def __post_init__(self) -> None:
        if not isinstance(self.images, LinearImages):
            object.__setattr__(self, "images", LinearImages(_as_codes(im) for im in self.images))

    def __len__(self) -> int:
        return len(self.cameras)


def _as_codes(img: np.ndarray) -> np.ndarray:
    """Linear float images given directly (tests, synthetic data) are stored as 16-bit codes."""
    from ..conventions import linear_to_srgb

    if img.dtype in (np.uint8, np.uint16):
        return img
    return np.round(np.clip(linear_to_srgb(np.asarray(img, np.float32)), 0, 1) * 65535).astype(np.uint16)


# --- image files ---------------------------------------------------------------------------------
def _imread(path: Path, *, what: str) -> np.ndarray:
    return decode_file(path, what=what)


def read_rgb_linear(path: str | Path) -> np.ndarray:
    """An 8- or 16-bit sRGB image file -> (H, W, 3) float32 linear RGB (alpha dropped)."""
    from .images import read_rgb

    return read_rgb(path)


def _check_map(arr: np.ndarray, path: Path, what: str) -> np.ndarray:
    if arr.ndim == 3 and arr.shape[2] >= 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise ConfigError(f"{path}: {what} must be a 2-D (H, W) map, got shape {arr.shape}")
    return arr


def read_depth(path: Path, *, scale: float) -> np.ndarray:
    """z-depth in metres (H, W) float32: +inf where the file says sky (inf), NaN where unknown
    (0, negative or NaN in the file)."""
    if path.suffix == ".npy":
        if not path.is_file():
            raise ConfigError(f"{path}: no such depth file")
        check_not_lfs_pointer(path, "depth map")
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ConfigError(f"{path}: unreadable depth file ({e})") from None
        if not np.issubdtype(d.dtype, np.number) or np.issubdtype(d.dtype, np.complexfloating):
            raise ConfigError(f"{path}: depth must be real numbers, got dtype {d.dtype}")
        d = d.astype(np.float32)
    else:
        d = _imread(path, what="depth image").astype(np.float32) * scale
    d = _check_map(d, path, "depth")
    return np.where(np.isposinf(d) | (np.isfinite(d) & (d > 0)), d, np.nan).astype(np.float32)


def read_semantics(path: Path) -> np.ndarray:
    """Class ids (H, W) int16, -1 where unlabelled; ids beyond conventions.LABELS are refused.
    "background" (a field run's outer shell, as a dataset `gen` rendered from a field scene labels
    it) is no class a field's semantic head learns (`FIELD_CLASSES`): read as unlabelled."""
    if path.suffix == ".npy":
        if not path.is_file():
            raise ConfigError(f"{path}: no such semantics file")
        check_not_lfs_pointer(path, "semantic map")
        try:
            s = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ConfigError(f"{path}: unreadable semantics file ({e})") from None
        if not np.issubdtype(s.dtype, np.integer):
            raise ConfigError(f"{path}: semantics must be integer class ids, got dtype {s.dtype}")
        s = _check_map(s, path, "semantics").astype(np.int64)
    else:
        s = _check_map(_imread(path, what="semantics image"), path, "semantics").astype(np.int64)
        s = np.where(s == UNLABELLED_PNG, -1, s)
    n = max(LABELS.values()) + 1
    if s.size and s.max() >= n:
        raise ConfigError(f"{path}: class id {int(s.max())} is beyond the label table (0..{n - 1}, "
                          f"conventions.LABELS; {UNLABELLED_PNG} or negative = unlabelled)")
    return np.where((s < 0) | (s == LABELS["background"]), -1, s).astype(np.int16)


def read_mask(path: Path) -> np.ndarray:
    return _check_map(_imread(path, what="mask"), path, "mask") > 0


def _check_size(arr: np.ndarray, camera: Camera, path: Path, what: str) -> None:
    h, w = arr.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise ConfigError(f"{path}: {what} is {w}x{h} but the intrinsics say {camera.width}x{camera.height}")


# --- undistortion and downscaling -------------------------------------------------------------------
def downscale_factor(downscale: int | str, width: int, height: int) -> int:
    """An integer factor >= 1: `downscale` itself, or for "auto" the smallest power of two that
    brings max(width, height) to AUTO_LONGEST_SIDE or less."""
    if downscale == "auto":
        return 2 ** max(0, math.ceil(math.log2(max(width, height) / AUTO_LONGEST_SIDE)))
    if isinstance(downscale, bool) or not isinstance(downscale, (int, np.integer)) or downscale < 1:
        raise ConfigError(f"downscale: a whole number >= 1 or 'auto', got {downscale!r}")
    if downscale > 1 and min(width, height) / downscale < MIN_DOWNSCALED_SIDE_PX:
        most = max(1, min(width, height) // MIN_DOWNSCALED_SIDE_PX)
        raise ConfigError(f"downscale: {downscale} shrinks the {width}x{height} images under {MIN_DOWNSCALED_SIDE_PX} px "
                          f"a side; at most {most} here")
    return int(downscale)


MIN_DOWNSCALED_SIDE_PX = 2
"""A downscale that leaves images under 2 px a side (--downscale 1e9: 1 x 1) trains on nothing."""


def parse_downscale(text: str | int) -> int | str:
    """A --downscale value: 'auto' or a whole number >= 1."""
    if text == "auto":
        return text
    if isinstance(text, (int, np.integer)):
        if isinstance(text, bool) or text < 1:
            raise ConfigError(f"--downscale: a whole number >= 1 or 'auto', got {text!r}")
        return int(text)
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"--downscale: a whole number >= 1 or 'auto', got {text!r}") from None
    if n < 1:
        raise ConfigError(f"--downscale: a whole number >= 1 or 'auto', got {text!r}")
    return n


def _resize(img: np.ndarray, size: tuple[int, int], *, nearest: bool) -> np.ndarray:
    import cv2

    if (img.shape[1], img.shape[0]) == size:
        return img
    if img.dtype == bool:
        return cv2.resize(img.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _remap_nearest(undist, arr: np.ndarray) -> np.ndarray:
    import cv2

    src = arr.astype(np.uint8) if arr.dtype == bool else arr
    out = cv2.remap(src, undist.map_x, undist.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    return out > 0 if arr.dtype == bool else out


class _Geometry:
    """How one frame's pixels go from its file to the dataset: downscaling and undistortion.

    A photo whose size the factor divides (2, 4 or 8) is shrunk first, a JPEG by libjpeg as it
    decodes (`read_srgb_codes(reduce=)`), and undistorted at the small size with the shrunk
    intrinsics (the lens coefficients act on normalised coordinates, unchanged); otherwise it is
    undistorted whole and then shrunk by area averaging. Either way the camera describes the
    image it comes with."""

    def __init__(self, camera: Camera, distortion: Distortion | None, factor: int):
        self.factor = factor
        self.source = camera
        self.pre = factor if (factor in JPEG_REDUCTIONS and camera.width % factor == 0 and camera.height % factor == 0) else 1
        shot = camera.resized(camera.width // self.pre, camera.height // self.pre) if self.pre > 1 else camera
        self.undist = None if distortion is None else undistorter(shot, distortion)
        pinhole = shot if self.undist is None else self.undist.camera(camera.c2w)
        post = factor // self.pre
        self.size = (max(1, round(pinhole.width / post)), max(1, round(pinhole.height / post)))
        self.camera = pinhole.resized(*self.size) if post > 1 else pinhole
        self.params = {"K": [camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height],
                       "distortion": None if distortion is None else distortion.key(), "size": list(self.size),
                       "pre": self.pre}

    @property
    def identity(self) -> bool:
        return self.undist is None and self.factor == 1

    def read(self, path: Path) -> np.ndarray:
        """The photo's codes at the size the undistortion works at; a file whose size disagrees
        with the intrinsics is refused."""
        return self.read_with_alpha(path)[0]

    def read_with_alpha(self, path: Path) -> tuple[np.ndarray, np.ndarray | None]:
        """`read`'s codes and the file's alpha channel at its full size (None without one), from
        one decode."""
        if self.pre > 1:
            size = jpeg_size(path)
            if size is not None and size != (self.source.width, self.source.height):
                raise ConfigError(f"{path}: image is {size[0]}x{size[1]} but the intrinsics say "
                                  f"{self.source.width}x{self.source.height}")
        raw, alpha = read_srgb_alpha(path, reduce=self.pre)
        h, w = raw.shape[:2]
        if (w * self.pre, h * self.pre) != (self.source.width, self.source.height):
            raise ConfigError(f"{path}: image is {w * self.pre}x{h * self.pre} but the intrinsics say "
                              f"{self.source.width}x{self.source.height}")
        return raw, alpha

    def image(self, codes: np.ndarray) -> np.ndarray:
        if self.undist is not None:
            codes = self.undist.apply(codes)
        return _resize(codes, self.size, nearest=False)

    def per_pixel(self, arr: np.ndarray) -> np.ndarray:
        """Depth, labels, masks (given at the photo's full size): nearest samples, never a blend
        across an edge."""
        if self.pre > 1:
            arr = _resize(arr, (arr.shape[1] // self.pre, arr.shape[0] // self.pre), nearest=True)
        if self.undist is not None:
            arr = _remap_nearest(self.undist, arr)
        return _resize(arr, self.size, nearest=True)


# --- transforms.json --------------------------------------------------------------------------------
def _frame_file(root: Path, file_path: str) -> Path:
    """root / file_path, with Windows separators read as folders where the path as written is no
    file (colmap2nerf run on Windows writes 'images\\frame_00001.jpg')."""
    p = root / file_path
    if "\\" in file_path and not p.exists():
        return root / file_path.replace("\\", "/")
    return p


def _image_file(root: Path, file_path: str) -> Path | None:
    p = _frame_file(root, file_path)
    if p.is_file():
        return p
    if not p.suffix:  # instant-ngp's synthetic scenes name frames without an extension
        for ext in _IMAGE_SUFFIXES:
            if p.with_suffix(ext).is_file():
                return p.with_suffix(ext)
    return None


def _warn(message: str) -> None:
    print(f"geoweather: warning: {message}", file=sys.stderr, flush=True)


def png_header(path: Path) -> tuple[int, int, bool] | None:
    """(width, height, has alpha: colour type 4 or 6) from a PNG's IHDR; None where the file is no
    PNG (or unreadable). The one parse `image_size` and `png_has_alpha` share."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
    except OSError:
        return None
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[25] in (4, 6)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, from its header where it is a JPEG or PNG, else decoded."""
    size = jpeg_size(path)
    if size is None:
        png = png_header(path)
        size = None if png is None else png[:2]
    if size is None:
        src = read_srgb_codes(path)
        size = (src.shape[1], src.shape[0])
    return size


ALPHA_KEEP = 128
"""An RGBA image's pixels with alpha below this (of 255, or its 16-bit equivalent) are transparent:
what sits under them is no colour of the scene."""
ALPHA_MODES = ("empty", "mask")
"""What an RGBA image's transparent pixels are ("mask" by default: "empty" did not yet win its
A/B, see the session 14 captures report): "empty", space the capture says holds nothing (an
object cut out of its background, NeRF-synthetic's renders): trained as rays the field leaves
empty (`PosedImages.empty`); "mask", pixels nothing is known about: left out of training
(`PosedImages.masks`), as before F18, right where alpha marks what the photographer cut away
rather than empty space (a tripod, a person)."""


def png_has_alpha(path: Path) -> bool:
    """Whether a file is a PNG whose header says it carries alpha (colour type 4 or 6)."""
    png = png_header(path)
    return png is not None and png[2]


def opaque(alpha: np.ndarray | None) -> np.ndarray | None:
    """(H, W) bool, True where an alpha channel (uint8 or uint16) is at least ALPHA_KEEP of its
    range; None where there is no alpha or none of its pixels is transparent."""
    if alpha is None:
        return None
    keep = alpha >= (ALPHA_KEEP if alpha.dtype == np.uint8 else ALPHA_KEEP * 257)
    return None if keep.all() else keep


def frame_camera(root: Path, f: FrameEntry, size: tuple[int, int] | None = None) -> Camera:
    """The camera a frame states; where the file leaves w / h to the image (camera_angle_x only),
    the size from its image's header, else `size` (a per-pixel map's), else the file's error."""
    if f.width is None or f.height is None:
        img = None if f.file_path is None else _image_file(root, f.file_path)
        if img is not None:
            return f.camera(*image_size(img))
        if size is not None:
            return f.camera(*size)
    return f.camera()


def frames_with_images(t: Transforms) -> tuple[list[tuple[FrameEntry, Path]], list[str]]:
    """The frames of a parsed transforms.json whose image exists, with its file, in order (the
    frames `load_transforms` loads, and a run trained on it has cameras for), and the file_path of
    each frame without one."""
    root = t.path.parent
    frames, missing = [], []
    for f in t.frames:
        if f.file_path is None:
            raise ConfigError(f"{f.where}.file_path missing")
        img_path = _image_file(root, f.file_path)
        if img_path is None:
            missing.append(f.file_path)
        else:
            frames.append((f, img_path))
    return frames, missing


def depth_views(t: Transforms, n: int) -> list[tuple[Camera, np.ndarray]]:
    """Up to n (camera, z-depth in metres (H, W)) pairs, spread over the frames of a parsed
    transforms.json that have a depth file, read as `load_transforms` reads them (depth_file_path
    or depth_path, the file's depth scale, Windows separators); the camera sized to its map."""
    root = t.path.parent
    idx = [i for i, f in enumerate(t.frames) if f.depth_path]
    if not idx:
        return []
    views = []
    for k in np.unique(np.linspace(0, len(idx) - 1, min(n, len(idx))).round()):
        f = t.frames[idx[int(k)]]
        d = read_depth(_frame_file(root, f.depth_path), scale=t.depth_scale)
        cam = frame_camera(root, f, (d.shape[1], d.shape[0]))
        views.append((cam if d.shape == (cam.height, cam.width) else cam.resized(d.shape[1], d.shape[0]), d))
    return views


def _frame_codes(path: Path, geo: "_Geometry", cache_at: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A frame's RGB codes as the dataset holds them (undistorted, downscaled; cached where that
    saves work) and, for an RGBA PNG, where it is opaque at the file's size (`opaque`; None: all)."""
    if png_has_alpha(path):
        # One decode gives the colour and the alpha: no cache read besides it (the remap is
        # cheaper than decoding the cached copy) and no second decode for the alpha.
        raw, a = geo.read_with_alpha(path)
        return geo.image(raw), opaque(a)

    def make():
        return geo.image(geo.read(path))

    return (make() if geo.identity else cached_png(cache_at, cache_key(path, geo.params), make)), None


def _alpha_maps(alphas: list, cams: list, paths: list, masks: list | None, alpha: str):
    """(masks, empty) of a dataset from each image's opaque map (None: no transparent pixel),
    as `alpha` reads transparent pixels, with one warning line when any image has some."""
    if not any(a is not None for a in alphas):
        return masks, None
    first = next(p for p, a in zip(paths, alphas) if a is not None)
    n_alpha = sum(a is not None for a in alphas)
    said = ("trained as empty space" if alpha == "empty"
            else "left out of training as masks (alpha='empty' trains them as empty space)")
    _warn(f"{first}: {n_alpha} of {len(paths)} images have transparent pixels (alpha < {ALPHA_KEEP}); they are {said}")
    if alpha == "mask":
        given = masks or [np.ones((c.height, c.width), bool) for c in cams]
        return [m if a is None else m & a for m, a in zip(given, alphas)], None
    return masks, tuple(np.zeros((c.height, c.width), bool) if a is None else ~a for c, a in zip(cams, alphas))


def _check_alpha_mode(alpha: str) -> None:
    if alpha not in ALPHA_MODES:
        raise ConfigError(f"alpha: one of {', '.join(ALPHA_MODES)}, got {alpha!r}")


def load_transforms(path: str | Path, *, downscale: int | str = 1, cache: Path | None = None, alpha: str = "mask",
                    check_factor=None) -> PosedImages:
    """Load a transforms.json (or the folder holding one), nerfstudio or instant-ngp dialect.

    downscale: a whole factor or "auto"; cache: where undistorted / downscaled images go (default:
    beside the dataset if writable, else `io.undistort.cache_dir()`); alpha: what RGBA images'
    transparent pixels are (ALPHA_MODES); check_factor: called with the downscale factor once it
    is known, before any image is decoded (a resumed run refusing another factor)."""
    _check_alpha_mode(alpha)
    t = parse_transforms(path)
    root = t.path.parent
    frames, missing = frames_with_images(t)
    if not frames:
        raise ConfigError(f"{t.path}: none of the {len(t.frames)} frames' images exists (first: {root / missing[0]}); "
                          "the images must sit where file_path says, relative to transforms.json")
    if missing:
        _warn(f"{t.path}: {len(missing)} of {len(t.frames)} frames have no image and are skipped "
              f"(e.g. {missing[0]})")
    cache_at = cache if cache is not None else cache_root(root)
    cams, codes, paths, depths, sems, masks = [], [], [], [], [], []
    alphas: list[np.ndarray | None] = []
    factor = None
    for n, (f, img_path) in enumerate(frames):
        where = f.where
        cam = frame_camera(root, f)  # w / h from the image's header where the file leaves them
        if factor is None:
            factor = downscale_factor(downscale, cam.width, cam.height)
            if check_factor is not None:
                check_factor(factor)
        geo = _Geometry(cam, f.distortion, factor)

        rgb, keep = _frame_codes(img_path, geo, cache_at)
        cams.append(geo.camera)
        codes.append(rgb)
        paths.append(img_path)
        for key, reader, out, what in (
            (f.depth_path, lambda p: read_depth(p, scale=t.depth_scale), depths, "depth"),
            (f.semantics_path, read_semantics, sems, "semantics"),
            (f.mask_path, read_mask, masks, "mask"),
        ):
            name = {"depth": "depth_file_path", "semantics": "semantics_file_path", "mask": "mask_path"}[what]
            if key is not None:
                if n and not out:
                    raise ConfigError(f"{where}: has {name} though earlier frames do not")
                p = _frame_file(root, key)
                arr = reader(p)
                _check_size(arr, cam, p, what)
                out.append(geo.per_pixel(arr))
            elif out:
                raise ConfigError(f"{where}: has no {name} though earlier frames do")
        alphas.append(None if keep is None else geo.per_pixel(keep))
    _check_distinct_poses(cams, t.path)
    masks, empty = _alpha_maps(alphas, cams, paths, masks or None, alpha)
    index = {f.file_path: i for i, (f, _) in enumerate(frames)}
    listed = {f.file_path for f in t.frames}
    split = {}
    for name in ("train", "val", "test"):
        names = t.doc.get(f"{name}_filenames")
        if names is None:
            continue
        if not isinstance(names, list) or not all(isinstance(v, str) for v in names):
            raise ConfigError(f"{t.path}: {name}_filenames must be a list of file paths")
        for v in names:
            if v not in listed:
                raise ConfigError(f"{t.path}: {name}_filenames names {v!r}, which is no frame")
        split[name] = tuple(index[v] for v in names if v in index)
        if name == "train" and names and not split[name]:
            listed_in = t.path.name if t.path.name == SPLIT_FILES[0] else f"{t.path.name}'s train_filenames"
            raise ConfigError(f"{t.path}: none of the {len(names)} training images {listed_in} lists exists "
                              f"(first: {root / names[0]}); only other splits' images are here")
    return PosedImages(
        tuple(cams), LinearImages(codes), tuple(paths),
        tuple(depths) or None, tuple(sems) or None, tuple(masks or ()) or None,
        split, t.aabb, t.file_to_world, t.path, tuple(missing), factor or 1, empty, alpha,
    )


IMAGE_SEARCH_DEPTH = 3
IMAGE_SEARCH_MAX_FOLDERS = 2000
"""How deep, and through at most how many folders, under a COLMAP root a missing images folder is
looked for, to name it in the error."""


def _check_distinct_poses(cams: list[Camera], where) -> None:
    """Two or more cameras all at one pose see nothing in depth: nothing to reconstruct."""
    if len(cams) < 2:
        return
    ref = cams[0].c2w
    if all(np.allclose(c.c2w, ref, atol=1e-9) for c in cams[1:]):
        raise ConfigError(f"{where}: all {len(cams)} camera poses are identical; a reconstruction needs views "
                          "from different positions")


# --- COLMAP ----------------------------------------------------------------------------------------
def _find_image_folder(root: Path, name: str, depth: int = IMAGE_SEARCH_DEPTH) -> Path | None:
    """The first folder within `depth` levels under `root` holding the image `name` (a COLMAP
    project's undistorted copies sit in dense/0/images, say), for the error's hint."""
    level, visited = [root], 0
    for _ in range(depth):
        below = []
        for parent in level:
            try:  # an unreadable folder (another user's, lost+found) is not looked into
                below += [d for d in parent.iterdir() if d.is_dir()]
            except OSError:
                continue
        level = sorted(below)[:IMAGE_SEARCH_MAX_FOLDERS - visited]
        visited += len(level)
        for d in level:
            if (d / name).is_file():
                return d
        if visited >= IMAGE_SEARCH_MAX_FOLDERS:
            break
    return None


def load_colmap(root: str | Path, *, images: str = "images", downscale: int | str = 1, cache: Path | None = None,
                check_factor=None, alpha: str = "mask") -> PosedImages:
    """A COLMAP model under `root` (root, root/sparse/0 or root/sparse) with images in root/images;
    distorted camera models are undistorted, and RGBA images' transparent pixels read, as for
    transforms.json."""
    _check_alpha_mode(alpha)
    root = Path(root)
    model = colmap.read_model(root)
    present = [k for k, name in enumerate(model.names) if (root / images / name).is_file()]
    if not present:
        elsewhere = _find_image_folder(root, model.names[0])
        if elsewhere is None:
            hint = f"; COLMAP's images go in {root / images}"
        elif elsewhere.name == images and colmap.find_model(elsewhere.parent) is not None:
            hint = f"; they are in {elsewhere}: give {elsewhere.parent} as the dataset"
        else:
            hint = f"; found in {elsewhere}: if they are the originals (not undistorted copies), move them to {root / images}"
        raise ConfigError(f"{root / images}: none of the model's {len(model.names)} images exists "
                          f"(first: {model.names[0]}){hint}")
    missing = [model.names[k] for k in range(len(model.names)) if k not in set(present)]
    if missing:
        _warn(f"{root / images}: {len(missing)} of {len(model.names)} registered images are missing and skipped (e.g. {missing[0]})")
    cache_at = cache if cache is not None else cache_root(root)
    cams, codes, paths, alphas = [], [], [], []
    factor = None
    for k in present:
        cam, dist, p = model.cameras[k], model.distortions[k], root / images / model.names[k]
        if factor is None:
            factor = downscale_factor(downscale, cam.width, cam.height)
            if check_factor is not None:
                check_factor(factor)
        geo = _Geometry(cam, dist, factor)
        rgb, keep = _frame_codes(p, geo, cache_at)
        codes.append(rgb)
        cams.append(geo.camera)
        paths.append(p)
        alphas.append(None if keep is None else geo.per_pixel(keep))
    _check_distinct_poses(cams, root)
    masks, empty = _alpha_maps(alphas, cams, paths, None, alpha)
    return PosedImages(tuple(cams), LinearImages(codes), tuple(paths), masks=None if masks is None else tuple(masks),
                       source=root, skipped=tuple(missing), downscale=factor or 1, empty=empty, alpha=alpha,
                       points=model.points)


def load_dataset(path: str | Path, *, downscale: int | str = 1, cache: Path | None = None, alpha: str = "mask",
                 check_factor=None) -> PosedImages:
    """transforms.json (a file or a folder holding one, or transforms_{train,val,test}.json) or a
    COLMAP folder. alpha, check_factor: as `load_transforms`."""
    _check_alpha_mode(alpha)
    path = Path(path)
    if path.is_file() or (path / "transforms.json").is_file() or (path / SPLIT_FILES[0]).is_file():
        return replace(load_transforms(path, downscale=downscale, cache=cache, alpha=alpha, check_factor=check_factor),
                       source=path)
    if path.is_dir() and colmap.find_model(path) is not None:
        return load_colmap(path, downscale=downscale, cache=cache, check_factor=check_factor, alpha=alpha)
    raise ConfigError(f"{path}: no dataset (neither transforms.json, transforms_train.json nor a COLMAP model)")
