"""gg: grasp detection from depth images in JAX.

Subpackages: `gg.nets` (GG-CNN family, training, weight import), `gg.data` (rectangles, IoU,
datasets), `gg.ortho` (orthographic 6-DoF pipeline), `gg.search` (Net2Net, beam search),
`gg.sim` (MuJoCo/MJX grasp benchmark; imported on demand).
"""

from gg import nets
from gg.geometry import Intrinsics
from gg.nets.postprocess import find_grasps, predict_grasp, predict_maps
from gg.types import GGError, GraspMaps, Grasps

__version__ = "0.1.0"
__all__ = ["GGError", "GraspMaps", "Grasps", "Intrinsics", "find_grasps", "nets", "predict_grasp",
           "predict_maps"]
