"""Image files of datasets: decoded once to 8- or 16-bit sRGB codes, linearised when used.

A dataset keeps its images as the codes the files hold (uint8, or uint16 for 16-bit PNGs): a
1080x1920 photo is 6 MB instead of the 25 MB of float32 linear RGB, so 50 of them fit in 0.3 GB.
`linearize` turns codes into linear float32 through a lookup table (exactly `srgb_to_linear` of
code / max), per image or per batch of pixels.

Decoding is strict: libjpeg reports a damaged JPEG ("Premature end of JPEG file", "Corrupt JPEG
data: ...") on stderr and OpenCV still returns the grey-filled picture; here that line becomes the
ConfigError instead of a warning above a silently wrong image.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..conventions import srgb_to_linear
from .lfs import check_not_lfs_pointer

# What libjpeg writes to stderr when it decodes a damaged stream (jerror.h: JWRN_JPEG_EOF,
# JWRN_EXTRANEOUS_DATA, JWRN_HIT_MARKER, JWRN_MUST_RESYNC and "Corrupt JPEG data" in general).
_LIBJPEG_DAMAGE = ("Corrupt JPEG data", "Premature end of JPEG file", "Invalid JPEG file structure", "JPEG datastream")


@lru_cache(maxsize=2)
def srgb_lut(levels: int) -> np.ndarray:
    """(levels,) float32: linear value of each sRGB code 0 .. levels-1."""
    return srgb_to_linear(np.arange(levels, dtype=np.float64) / (levels - 1))


def linearize(codes: np.ndarray) -> np.ndarray:
    """sRGB codes (..., 3) uint8 or uint16 -> (..., 3) float32 linear RGB in [0, 1]."""
    return srgb_lut(256 if codes.dtype == np.uint8 else 65536)[codes]


def _decode_capturing_stderr(data: np.ndarray, flags: int) -> tuple[np.ndarray | None, str]:
    """cv2.imdecode with file descriptor 2 redirected, so libjpeg's warnings can be read."""
    import cv2

    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as err:
        os.dup2(err.fileno(), 2)
        try:
            img = cv2.imdecode(data, flags)
        except cv2.error:
            img = None  # OpenCV's own refusal (a size over its limit): an unreadable image
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        return img, err.read().decode("utf-8", "replace").strip()


JPEG_REDUCTIONS = (2, 4, 8)
"""Factors libjpeg decodes at directly, by scaling the DCT (8x faster than decoding, then shrinking)."""


def _is_jpeg(data: np.ndarray) -> bool:
    return data[:2].tobytes() == b"\xff\xd8"


def jpeg_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a JPEG's header without decoding it; None if it is no JPEG."""
    with open(path, "rb") as f:
        head = f.read(2)
        if head != b"\xff\xd8":
            return None
        while True:
            marker = f.read(2)
            if len(marker) < 2 or marker[0] != 0xFF:
                return None
            if marker[1] in (0xD8, 0x01) or 0xD0 <= marker[1] <= 0xD7:
                continue
            length = int.from_bytes(f.read(2), "big")
            if 0xC0 <= marker[1] <= 0xCF and marker[1] not in (0xC4, 0xC8, 0xCC):  # SOFn
                seg = f.read(5)
                return (int.from_bytes(seg[3:5], "big"), int.from_bytes(seg[1:3], "big")) if len(seg) == 5 else None
            if length < 2:
                return None
            f.seek(length - 2, 1)


def decode_file(path: Path, *, what: str = "image", reduce: int = 1) -> np.ndarray:
    """Any image file OpenCV reads, unchanged (BGR(A) order, file dtype); damaged JPEGs refused.
    `reduce` (2, 4, 8; JPEG only) decodes at that fraction of the size, 8-bit colour."""
    import cv2

    if not path.is_file():
        raise ConfigError(f"{path}: no such {what}")
    try:
        data = np.frombuffer(path.read_bytes(), np.uint8)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read {what} ({e.strerror or e})") from None
    if data.size == 0:
        raise ConfigError(f"{path}: unreadable {what} (empty file)")
    check_not_lfs_pointer(path, what, data=data.data)
    if _is_jpeg(data):
        # IMREAD_REDUCED_* apply the EXIF orientation tag and IMREAD_UNCHANGED does not: ignore it
        # in both, so an image is the same picture (and the size its header and camera state) at any
        # reduction
        flags = {1: cv2.IMREAD_UNCHANGED, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                 8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]
        if reduce != 1:
            flags |= cv2.IMREAD_IGNORE_ORIENTATION
        img, log = _decode_capturing_stderr(data, flags)
        lines = [line for line in log.splitlines() if line.strip()]
        damage = next((line for line in lines if any(k in line for k in _LIBJPEG_DAMAGE)), None)
        if damage is None and img is None and lines:
            damage = lines[-1]
        if damage is not None:
            raise ConfigError(f"{path}: damaged JPEG {what} (libjpeg: {damage.strip()})")
    else:
        try:
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        except cv2.error as e:  # a header claiming 100000 x 100000 px trips OpenCV's size assertion
            raise ConfigError(f"{path}: unreadable {what} (OpenCV: {str(e).strip().splitlines()[-1][:160]})") from None
    if img is None:
        raise ConfigError(f"{path}: unreadable {what}")
    return img


def read_srgb_codes(path: str | Path, *, reduce: int = 1) -> np.ndarray:
    """An 8- or 16-bit image file -> (H, W, 3) RGB codes, uint8 or uint16 (alpha dropped, grey
    repeated). `reduce` in JPEG_REDUCTIONS: a JPEG is decoded at 1/reduce of its size by libjpeg
    (DCT scaling); other files are decoded whole and shrunk by area averaging."""
    return read_srgb_alpha(path, reduce=reduce)[0]


def read_srgb_alpha(path: str | Path, *, reduce: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
    """One decode of an image file -> (RGB codes as `read_srgb_codes` gives them, at 1/reduce;
    the alpha channel (H, W) at the file's own size, the file's dtype, or None where it has none).
    The alpha stays whole: it is a per-pixel map, shrunk as the dataset's other maps are."""
    import cv2

    path = Path(path)
    is_jpeg = reduce > 1 and jpeg_size(path) is not None
    img = decode_file(path, reduce=reduce if is_jpeg else 1)
    if img.dtype not in (np.uint8, np.uint16):
        raise ConfigError(f"{path}: unsupported image type {img.dtype} (8- or 16-bit expected)")
    if img.ndim != 2 and (img.ndim != 3 or img.shape[2] not in (2, 3, 4)):
        raise ConfigError(f"{path}: unsupported image layout {img.shape} (grey, RGB or RGBA expected)")
    alpha = img[..., -1].copy() if img.ndim == 3 and img.shape[2] in (2, 4) else None
    if img.ndim == 3 and img.shape[2] == 2:  # grey + alpha
        img = img[..., 0]
    if reduce > 1 and not is_jpeg:
        h, w = img.shape[:2]
        img = cv2.resize(img, (max(1, round(w / reduce)), max(1, round(h / reduce))), interpolation=cv2.INTER_AREA)
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=-1), alpha
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB), alpha


def read_rgb(path: str | Path) -> np.ndarray:
    """An 8/16-bit sRGB image -> (H, W, 3) linear float32 in [0, 1]."""
    return linearize(read_srgb_codes(path))


class LinearImages(Sequence):
    """Images held as sRGB codes; `images[i]` is (H_i, W_i, 3) float32 linear RGB, made on access.

    `codes[i]` is what is stored: (H_i, W_i, 3) uint8 (uint16 for 16-bit files). Code that samples
    pixels (the field's ray bank) reads `codes` and linearises per batch; code that wants a whole
    image in linear light indexes as before.
    """

    def __init__(self, codes: Sequence[np.ndarray]):
        self.codes: tuple[np.ndarray, ...] = tuple(codes)

    def __len__(self) -> int:
        return len(self.codes)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [linearize(c) for c in self.codes[i]]
        return linearize(self.codes[i])

    @property
    def nbytes(self) -> int:
        return sum(c.nbytes for c in self.codes)
