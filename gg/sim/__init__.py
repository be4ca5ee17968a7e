"""MuJoCo / MJX grasp benchmark: objects, scenes, cameras and depth, gripper trials, executors."""

from gg.sim.camera import Camera, camera_pose, camera_poses, intrinsics, scene_targets
from gg.sim.dataset import generate_dataset
from gg.sim.executors import grasp_from_pose, grasps_from_pixels, hits_table, table_clearance
from gg.sim.gripper import DEFAULT_GRIPPER, THESIS_GRIPPER, GripperSpec
from gg.sim.mjcf import DEFAULT_WORLD, WorldSpec
from gg.sim.noise import DepthNoise, add_depth_noise
from gg.sim.objects import load_objects
from gg.sim.render import render_depth
from gg.sim.scenes import DropSpec, load_scenes, make_scenes, save_scenes, scene_settings
from gg.sim.trials import (BACKENDS, STAGE_BOUNCED_OUT, STAGE_COLLISION_APPROACH, STAGE_EMPTY_CLOSE,
                           STAGE_LOST_TRANSIT, STAGE_NAMES, STAGE_OK, STAGE_SLIPPED_LIFT, STAGE_UNSTABLE, Protocol,
                           TrialResults, run_trials, check_backend, stage_counts)
from gg.sim.types import Scenes, SimObject
from gg.types import Grasp6D

__all__ = [
    "BACKENDS", "Camera", "DEFAULT_GRIPPER", "DEFAULT_WORLD", "DepthNoise", "DropSpec", "Grasp6D", "GripperSpec",
    "Protocol", "STAGE_BOUNCED_OUT", "STAGE_COLLISION_APPROACH", "STAGE_EMPTY_CLOSE", "STAGE_LOST_TRANSIT",
    "STAGE_NAMES", "STAGE_OK", "STAGE_SLIPPED_LIFT", "STAGE_UNSTABLE", "Scenes", "SimObject", "THESIS_GRIPPER",
    "TrialResults", "WorldSpec", "add_depth_noise", "camera_pose", "camera_poses", "check_backend", "generate_dataset",
    "grasp_from_pose", "grasps_from_pixels", "hits_table", "intrinsics", "load_objects", "load_scenes", "make_scenes",
    "render_depth", "run_trials", "save_scenes", "scene_settings", "scene_targets", "stage_counts", "table_clearance",
]
