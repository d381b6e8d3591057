"""The snow cover's room: its config and layer (`snow`) and the metaball cover built where snow
lands (`snow_cover`)."""
from .snow import Snow, SnowLayer

__all__ = ["Snow", "SnowLayer"]
