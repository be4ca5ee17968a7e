"""gg: grasp detection from depth images in JAX."""

from gg import nets
from gg.types import GGError, GraspMaps, Grasps

__all__ = ["GGError", "GraspMaps", "Grasps", "nets"]
