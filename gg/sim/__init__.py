"""MuJoCo / MJX grasp benchmark: objects, scenes, cameras and depth, gripper trials."""

from gg.sim.types import Grasp, Scenes, SimObject

__all__ = ["Grasp", "Scenes", "SimObject"]
