"""Git LFS pointers: the ~130-byte text file a clone without `git lfs` leaves where a large file
(an image, a mesh, a splat, a COLMAP model) should be. Every reader refuses one by name, with the
fix, instead of 'not a ply file' or 'unreadable image'."""
from __future__ import annotations

from pathlib import Path

from ..config import ConfigError

LFS_MAGIC = b"version https://git-lfs.github.com/spec/"
MAX_POINTER_BYTES = 1024
"""The spec's pointers are under 200 bytes; anything larger is not one."""


def is_lfs_pointer(path: str | Path) -> bool:
    try:
        p = Path(path)
        if not p.is_file() or p.stat().st_size > MAX_POINTER_BYTES:
            return False
        with open(p, "rb") as f:
            return f.read(len(LFS_MAGIC)) == LFS_MAGIC
    except OSError:
        return False


def check_not_lfs_pointer(path: str | Path, what: str = "file") -> None:
    """ConfigError naming `path` when it is a Git LFS pointer rather than the `what` itself."""
    if is_lfs_pointer(path):
        raise ConfigError(f"{path}: a Git LFS pointer, not the {what} itself (the repository was cloned without "
                          "its LFS files); run `git lfs pull` in that repository, or get the file another way")
