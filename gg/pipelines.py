"""One place for depth -> world grasp -> simulated verdict.

- `planar_grasps`: a planar network's top-k peaks on depth images, executed top-down (approach
  = world -z) or straight-in (approach = the optical axis) into world-frame 6-DoF grasps. The
  pipeline's grasp of an image is its best peak whose gripper clears the table and whose pose
  is finite (`choose`); an image where none does has no grasp.
- `sim_success`: runs the found grasps as trials and returns namespaced metrics. **A scene
  without a grasp counts as a failure** (stage `no_grasp`): it is never dropped.

Frames and units: depth is camera z-depth in metres; poses are (4, 4) camera-to-world
transforms (OpenCV camera frame); grasps are `gg.sim.Grasp` in the world frame, metres.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.sim.camera import Camera
from gg.sim.types import Grasp, Scenes
from gg.types import GGError, Grasps

__all__ = ["PlanarResult", "planar_grasps", "execute_pixels", "usable", "first_usable", "choose", "sim_success",
           "NO_GRASP"]

NO_GRASP = "no_grasp"


class PlanarResult(NamedTuple):
    """Planar pipeline output for S images and k peaks.

    pixels: `gg.types.Grasps` with (S, k) fields (image frame).
    grasp: `gg.sim.Grasp` with position (S, k, 3) m, rotation (S, k, 3, 3), width (S, k) m, world.
    found: (S, k) bool, usable slots: a peak above the threshold, a finite pose, and a gripper
      that clears the table (`gg.sim.executors.hits_table`).
    choice: (S,) int, the first usable slot (peaks are in quality order), -1 where none is.
    """

    pixels: Grasps
    grasp: Grasp
    found: np.ndarray
    choice: np.ndarray


def usable(grasp: Grasp, valid) -> np.ndarray:
    """(...) bool: `valid` slots whose pose is finite and whose gripper clears the table."""
    from gg.sim.executors import hits_table  # pylint: disable=import-outside-toplevel

    pos, rot, width = (np.asarray(x) for x in grasp)
    finite = np.isfinite(pos).all(-1) & np.isfinite(rot).all((-2, -1)) & np.isfinite(width)
    safe = Grasp(np.where(finite[..., None], pos, 0.0), np.where(finite[..., None, None], rot, np.eye(3)),
                 np.where(finite, width, 0.0))
    return np.asarray(valid, bool) & finite & ~np.asarray(hits_table(safe))


def first_usable(found) -> np.ndarray:
    """(S,) index of the first True slot of (S, k) `found`, -1 where there is none."""
    found = np.asarray(found, bool)
    return np.where(found.any(1), np.argmax(found, 1), -1)


def choose(result: PlanarResult) -> tuple[Grasp, np.ndarray, np.ndarray]:
    """The pipeline's grasp of each image: (Grasp with (S,) fields, found (S,), quality (S,))."""
    s = np.arange(len(result.choice))
    j = np.maximum(result.choice, 0)
    grasp = Grasp(*(np.asarray(x)[s, j] for x in result.grasp))
    found = result.choice >= 0
    return grasp, found, np.where(found, np.asarray(result.pixels.quality)[s, j], 0.0)


@functools.partial(jax.jit, static_argnames=("camera", "mode"))
def _execute(depth, poses, row, col, angle, width_px, *, camera, mode):
    from gg.sim.executors import grasp_from_pixel  # pylint: disable=import-outside-toplevel

    def scene(d, pose, r, c, a, w):
        return jax.vmap(lambda *x: grasp_from_pixel(d, *x, pose, camera=camera, mode=mode))(r, c, a, w)

    return jax.vmap(scene)(depth, poses, row, col, angle, width_px)


def execute_pixels(depth_m, poses, row, col, angle, width_px, camera: Camera, *, mode: str = "top_down") -> Grasp:
    """(S, k) pixel grasps on (S, H, W) depth seen from `poses` (S, 4, 4) -> world `Grasp` (S, k)."""
    depth_m = jnp.asarray(depth_m, jnp.float32)
    poses = jnp.asarray(poses, jnp.float32)
    s = depth_m.shape[0]
    if depth_m.ndim != 3 or depth_m.shape[1:] != camera.shape or poses.shape != (s, 4, 4):
        raise GGError(f"execute_pixels needs depth (S, {camera.height}, {camera.width}) and poses (S, 4, 4), "
                      f"got {tuple(depth_m.shape)} and {tuple(poses.shape)}")
    fields = [jnp.asarray(a, jnp.float32).reshape(s, -1) for a in (row, col, angle, width_px)]
    return _execute(depth_m, poses, *fields, camera=camera, mode=mode)


def planar_grasps(arch, params, depth_m, poses, camera: Camera, *, k: int = 1, mode: str = "top_down",
                  batch: int = 64, **predict_kw) -> PlanarResult:
    """Top-k planar grasps of a network on S images, as world-frame grasps.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (S, H, W) float32 z-depth, metres (holes filled by `predict_grasp`).
      poses: (S, 4, 4) camera-to-world transforms of the images.
      camera: the camera's intrinsics (`Camera`; its placement is not used).
      k: peaks per image. mode: "top_down" or "straight_in".
      batch: images per `predict_grasp` call (bounds memory; one compile per size).
      predict_kw: passed to `gg.nets.predict_grasp` (threshold, sigmas...).
    """
    from gg.nets.postprocess import predict_grasp  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim != 3:
        raise GGError(f"planar_grasps needs (S, H, W) depth, got shape {depth_m.shape}")
    s = depth_m.shape[0]
    parts = []
    for start in range(0, s, batch):
        idx = np.arange(start, min(start + batch, s))
        pad = np.concatenate([idx, np.full(min(batch, s) - len(idx), idx[-1])]) if s > batch else idx
        g = predict_grasp(arch, params, depth_m[pad], k=k, **predict_kw)
        parts.append(Grasps(*(np.asarray(x)[:len(idx)] for x in g)))
    pixels = Grasps(*(np.concatenate([p[i] for p in parts]) for i in range(len(Grasps._fields))))
    grasp = execute_pixels(depth_m, poses, pixels.row, pixels.col, pixels.angle, pixels.width_px, camera, mode=mode)
    grasp = Grasp(*(np.asarray(x) for x in grasp))
    found = usable(grasp, pixels.valid)
    return PlanarResult(pixels=pixels, grasp=grasp, found=found, choice=first_usable(found))


def sim_success(scenes: Scenes, grasp: Grasp, found, key: jax.Array, *, backend: str = "c",
                run_trials_fn=None) -> dict:
    """Simulate grasp i in scene i where `found[i]`; a scene without a grasp is a failure.

    Args:
      scenes: S scenes. grasp: `Grasp` with (S,)-leading fields, world frame.
      found: (S,) bool. key: trial key. backend: `run_trials` backend.

    Returns:
      {"sim/trials": S, "sim/successes", "sim/success", "sim/wilson95": [lo, hi],
       "sim/stage/<stage>": counts incl. "sim/stage/no_grasp"}, plus "success" (S,) bool and
      "stage" (S,) names under the keys "per_scene/success" and "per_scene/stage".
    """
    from gg.sim.trials import STAGE_NAMES, run_trials  # pylint: disable=import-outside-toplevel
    from gg.stats import wilson_interval  # pylint: disable=import-outside-toplevel

    run_trials_fn = run_trials_fn or run_trials
    found = np.asarray(found, bool).reshape(-1)
    n = len(scenes)
    if found.shape != (n,):
        raise GGError(f"found must be ({n},) for {n} scenes, got {found.shape}")
    success = np.zeros(n, bool)
    stage = np.array([NO_GRASP] * n, dtype=object)
    sel = np.flatnonzero(found)
    if len(sel):
        sub = Grasp(*(np.asarray(x)[sel] for x in grasp))
        res = run_trials_fn(scenes.take(sel), sub, key, backend=backend)
        success[sel] = np.asarray(res.success, bool)
        stage[sel] = [STAGE_NAMES[int(i)] for i in np.asarray(res.stage)]
    ok = int(success.sum())
    lo, hi = wilson_interval(ok, n) if n else (0.0, 0.0)
    out = {"sim/trials": n, "sim/successes": ok, "sim/success": ok / n if n else 0.0, "sim/wilson95": [lo, hi]}
    for name in (*STAGE_NAMES, NO_GRASP):
        out[f"sim/stage/{name}"] = int(np.sum(stage == name))
    out["per_scene/success"] = success
    out["per_scene/stage"] = stage.astype(str)
    return out
