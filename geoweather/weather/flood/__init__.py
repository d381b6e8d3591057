"""The flood's room: its config and layer (`flood`), the water surface and its optics (`water`),
the adaptive anti-aliasing at the water (`water_aa`) and their numba kernels (`_water_kernels`)."""
from .flood import Flood, FloodLayer

__all__ = ["Flood", "FloodLayer"]
