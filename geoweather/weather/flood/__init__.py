"""The flood's room: its config and layer (`flood`), prepare's pure stages (`stages`), the water
surface and its optics (`water`), the water's anti-aliasing scores (`water_aa`), their numba
kernels (`_water_kernels`) and the kernels' numpy twins (`_reference`)."""
from .flood import Flood, FloodLayer

__all__ = ["Flood", "FloodLayer"]
