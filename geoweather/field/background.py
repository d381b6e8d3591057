"""A reconstruction run's background options, what the rays that miss its mesh show, and their one
check (no torch here: `scene.sources` checks them before anything is read, `RunConfig` when a run
is configured, `FieldAppearance` and `outer.shell_view` where they are used)."""
from __future__ import annotations

import numpy as np

from ..config import ConfigError

BACKGROUNDS = ("shell", "sky")
"""What a reconstruction run's rays that miss its mesh may show (`FieldAppearance.background`):
"shell", the run's outer shell over the frame's sky (its depth the shell's); "sky", the sky alone."""

DEPTH_LEVELS = (0.5, 1.0)
"""The shell's transmittance at which a missed ray's depth is read lies in [0.5, 1)
(`outer.shell_view`): 0.5 is the median crossing (the reference); above it, where the shell
first takes that share of the light away."""


def check_depth_level(value, *, where: str = "background_depth_level") -> float:
    """`value` as a float in DEPTH_LEVELS' [lo, hi), or a one-line ConfigError naming `where`."""
    lo, hi = DEPTH_LEVELS
    try:
        level = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a number in [{lo}, {hi}), got {value!r}") from None
    if isinstance(value, (bool, np.bool_)) or not lo <= level < hi:  # NaN fails the range
        raise ConfigError(f"{where}: must be in [{lo}, {hi}), got {value!r}")
    return level


def check_background_options(background: str | None = None, background_samples: int | None = None,
                             background_depth_level: float | None = None) -> dict:
    """The options given (None: not given, left out), checked (one line naming the option):
    background one of BACKGROUNDS, background_samples an integer >= 1, background_depth_level
    in DEPTH_LEVELS (`check_depth_level`)."""
    opts: dict = {}
    if background is not None:
        if background not in BACKGROUNDS:
            raise ConfigError(f"background: one of {', '.join(BACKGROUNDS)}, got {background!r}")
        opts["background"] = background
    if background_samples is not None:
        if isinstance(background_samples, (bool, np.bool_)) or not isinstance(background_samples, (int, np.integer)) \
                or background_samples < 1:
            raise ConfigError(f"background_samples: an integer >= 1, got {background_samples!r}")
        opts["background_samples"] = int(background_samples)
    if background_depth_level is not None:
        opts["background_depth_level"] = check_depth_level(background_depth_level)
    return opts


__all__ = ["BACKGROUNDS", "DEPTH_LEVELS", "check_background_options", "check_depth_level"]
