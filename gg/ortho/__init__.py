"""The orthographic pipeline (thesis §4.3): off-nadir depth -> canonical views -> 6-DoF grasp.

`predict_grasp_6dof` (one scene) and `predict_grasp_6dof_batch` (vmapped) are the jitted entry
points; `grasp_6dof` and `ortho_scene` are the same pipeline as traceable functions for one
scene, to compose under `jax.jit` / `jax.vmap` / `jax.grad`. Stages live in `geometry`, `plane`,
`segment`, `views` and `grasp`.
"""

from gg.ortho.grasp import Jaws
from gg.ortho.pipeline import (COLLISIONS, EMPTY_OBJECT, NO_DEPTH, NO_GRASP, NO_PLANE, OK, OUTSIDE_ROI, STATUS_NAMES,
                               OrthoResult, OrthoScene, OrthoSettings, check_status, grasp_6dof, grasp_6dof_views,
                               ortho_scene, predict_grasp_6dof, predict_grasp_6dof_batch,
                               predict_grasp_6dof_views_batch, select_view_by_quality, settings_record)
from gg.ortho.views import SHIPPED_PADDING, VIEW_NAMES

__all__ = ["COLLISIONS", "EMPTY_OBJECT", "NO_DEPTH", "NO_GRASP", "NO_PLANE", "OK", "OUTSIDE_ROI", "SHIPPED_PADDING",
           "STATUS_NAMES", "VIEW_NAMES", "Jaws", "OrthoResult", "OrthoScene", "OrthoSettings", "check_status",
           "grasp_6dof", "grasp_6dof_views", "ortho_scene", "predict_grasp_6dof", "predict_grasp_6dof_batch",
           "predict_grasp_6dof_views_batch", "select_view_by_quality", "settings_record"]
