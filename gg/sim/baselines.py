"""Non-learned baselines: the antipodal sampler's candidates, picked by a rule.

- `analytic_choice`: the candidate with the best analytic score
  `score = -‖c - centroid‖ / r - w / w_max`: grasp centres near the silhouette's centroid (c
  and the centroid in pixels, r = √(area / π) the silhouette's equivalent radius) and narrow
  openings (w, w_max the opening and the gripper's maximum, metres). Near the centroid the
  grasp lifts the object without a large torque about the jaw axis; a narrow opening closes
  on the object's thin side, where an antipodal pair is most tolerant of position error.
- `random_choice`: the first usable candidate (candidates are in random draw order).

Both pick among usable candidates only (`gg.sim.executors.usable`: the gripper clears the table).

Both are the candidates of `gg.sim.dataset.sample_candidates` (antipodal test on the depth
silhouette, friction cone of the gripper's pads), so the baselines differ only in the pick. They
are executed top-down (approach = world -z) or, off nadir, straight in along the optical axis,
where the chords lie in the image plane that the jaws close in. `silhouette_scores` is the score
alone, for candidates on any image (`gg.pipelines.ortho_analytic_grasps` uses it on the
orthographic top view).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from gg.sim.camera import Camera, intrinsics
from gg.sim.dataset import Candidates, _sample_batch
from gg.sim.executors import execute_pixels, usable
from gg.sim.gripper import DEFAULT_GRIPPER
from gg.types import Grasp6D

__all__ = ["sample_image_candidates", "analytic_scores", "silhouette_scores", "best_candidate", "analytic_choice",
           "random_choice"]


def sample_image_candidates(depth_m, poses, camera: Camera, key: jax.Array, *, n: int = 64) -> Candidates:
    """(S, n) antipodal top-down candidates on (S, H, W) depth seen from poses (S, 4, 4).

    Scene s uses fold_in(key, s).
    """
    depth_m = jnp.asarray(depth_m, jnp.float32)
    poses = jnp.asarray(poses, jnp.float32)
    k = intrinsics(camera)
    max_width = DEFAULT_GRIPPER.max_opening
    distance = float(np.min(np.asarray(poses)[:, 2, 3]))  # camera height above the ground: the nearest view
    max_steps = int(math.ceil(max_width * k.fx / (0.5 * max(distance, 0.2)))) + 2
    keys = jax.vmap(lambda s: jax.random.fold_in(key, s))(jnp.arange(depth_m.shape[0]))
    return _sample_batch(keys, depth_m, poses, camera=camera, n=n, max_width_m=float(max_width), max_steps=max_steps,
                         sampler="antipodal", friction=float(DEFAULT_GRIPPER.pad_friction), min_height_m=0.005,
                         margin_px=2.0, oversample=4)


@jax.jit
def _heights(depth, poses, fx, fy, cx, cy):
    def one(d, pose):
        h, w = d.shape
        rows, cols = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij")
        cam = jnp.stack([(cols - cx) / fx * d, (rows - cy) / fy * d, d], -1)
        return (cam @ pose[:3, :3].T)[..., 2] + pose[2, 3]  # world z of each pixel's surface point

    return jax.vmap(one)(depth, poses)


def analytic_scores(depth_m, poses, camera: Camera, cand: Candidates) -> np.ndarray:
    """(S, n) analytic scores of the candidates (module docstring); -inf for empty slots."""
    depth = np.asarray(depth_m, np.float32)
    k = intrinsics(camera)
    height = np.asarray(_heights(jnp.asarray(depth), jnp.asarray(poses, jnp.float32), k.fx, k.fy, k.cx, k.cy))
    mask = (height > 0.005) & (depth < camera.far)
    scores = np.full(np.asarray(cand.row).shape, -np.inf)
    for i in range(depth.shape[0]):
        r, c = np.asarray(cand.row[i]), np.asarray(cand.col[i])
        ri = np.clip(np.round(r).astype(int), 0, depth.shape[1] - 1)
        ci = np.clip(np.round(c).astype(int), 0, depth.shape[2] - 1)
        width_m = np.asarray(cand.width_px[i]) * depth[i][ri, ci] / k.fx
        scores[i] = silhouette_scores(mask[i], r, c, width_m, cand.valid[i])
    return scores


def silhouette_scores(mask, row, col, width_m, valid, *,
                      max_opening: float = DEFAULT_GRIPPER.max_opening) -> np.ndarray:
    """(n,) analytic scores (module docstring) of n candidates on one image's silhouette.

    Args:
      mask: (H, W) bool, the object's pixels. row, col: (n,) candidate centres, pixels.
      width_m: (n,) openings, metres. valid: (n,) bool, slots that hold a candidate.
      max_opening: the gripper's widest opening, metres.

    Returns:
      float64 scores, -inf for invalid slots and for every slot of an empty silhouette.
    """
    rows, cols = np.nonzero(np.asarray(mask, bool))
    row, col = np.asarray(row, np.float64), np.asarray(col, np.float64)
    if len(rows) == 0:
        return np.full(row.shape, -np.inf)
    centroid = np.array([rows.mean(), cols.mean()])
    radius = math.sqrt(len(rows) / math.pi)
    score = -np.hypot(row - centroid[0], col - centroid[1]) / radius - np.asarray(width_m) / max_opening
    return np.where(np.asarray(valid, bool), score, -np.inf)


def _all_grasps(depth_m, poses, camera, cand: Candidates, mode: str = "top_down"):
    grasp = execute_pixels(depth_m, poses, cand.row, cand.col, cand.angle, cand.width_px, camera, mode=mode)
    grasp = Grasp6D(*(np.asarray(x) for x in grasp))
    return grasp, usable(grasp, cand.valid)


def _pick(grasp: Grasp6D, ok: np.ndarray, pick: np.ndarray):
    s = np.arange(len(pick))
    return Grasp6D(*(np.asarray(x)[s, pick][:, None] for x in grasp)), ok[s, pick][:, None]


def best_candidate(depth_m, poses, camera: Camera, cand: Candidates, scores, *, mode: str = "top_down"):
    """(grasp (S, 1), found (S, 1), score (S, 1)): the usable candidate with the highest of the (S, n)
    `scores` in each image (usable: its gripper clears the table, `gg.sim.executors.usable`; ties: the
    earlier candidate); found is False where no candidate is usable. mode: how the pixel grasps are
    executed (`gg.sim.executors.execute_pixels`: "top_down", or "straight_in" along the optical axis)."""
    grasp, ok = _all_grasps(depth_m, poses, camera, cand, mode)
    scores = np.where(ok, np.asarray(scores, float), -np.inf)
    pick = np.argmax(scores, axis=1)
    g, found = _pick(grasp, ok, pick)
    return g, found, np.where(found, scores[np.arange(len(pick)), pick][:, None], 0.0)


def analytic_choice(depth_m, poses, camera: Camera, cand: Candidates, *, mode: str = "top_down"):
    """(grasp (S, 1), found (S, 1), score (S, 1)): the candidate of each image with the best analytic
    score (`best_candidate`, executed by `mode`)."""
    return best_candidate(depth_m, poses, camera, cand, analytic_scores(depth_m, poses, camera, cand), mode=mode)


def random_choice(depth_m, poses, camera: Camera, cand: Candidates):
    """(grasp (S, 1), found (S, 1), zeros (S, 1)): the first usable (randomly drawn) candidate."""
    grasp, ok = _all_grasps(depth_m, poses, camera, cand)
    pick = np.argmax(ok, axis=1)
    g, found = _pick(grasp, ok, pick)
    return g, found, np.zeros(found.shape)
