"""Executors: from a network's pixel grasp (or any 6-DoF pose) to a world-frame `gg.types.Grasp6D`.

Grasp frame (as `gg.types.Grasp6D`): column 0 = the jaws' closing axis, column 2 = the approach
direction (gripper -> object), column 1 = column 2 × column 0 (right-handed).

Image angle (as `gg.types.PixelGrasps`, the original GG-CNN code): θ is counter-clockwise from the
column axis as seen on screen, rows pointing down, so the closing direction in (col, row) is
(cos θ, -sin θ). In the OpenCV camera frame (x = col, y = row) that is the direction
(cos θ, -sin θ, 0).

Modes of `grasps_from_pixels`:
- "top_down" (nadir camera, the thesis's top-down baseline): approach = world -z; closing = the
  image direction of θ in the world, made horizontal (exact for the nadir camera, whose image
  plane is horizontal).
- "straight_in" (oblique camera, the thesis's straight-in baseline, docs/original_code.md §7): approach
  = the camera's optical axis (as the thesis; not the pixel's ray); closing = the image direction
  of θ in the world, which lies in the image plane and so is orthogonal to the approach. This
  fixes both bugs of docs/original_code.md §9.2 item 4: (a) the thesis rotated x0 = (z_y, -z_x, 0)
  ≈ -(image right) by +θ about the optical axis, which executes the mirrored angle -θ; (b) at 90°
  its reference direction was arbitrary. Here the closing axis projects back onto the image
  direction of θ at every elevation (tests/sim/test_executors.py checks it).

In both modes the position is the pixel back-projected at its depth (the visible surface point,
as the thesis) and the width is width_px · z / f metres (the opening seen at that depth).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gg.geometry import gripper_lowest_z, gripper_rotation
from gg.sim.camera import Camera, camera_pose, intrinsics
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.types import GGError, Grasp6D

__all__ = ["MODES", "grasp_from_pixel", "grasps_from_pixels", "execute_pixels", "usable", "grasp_from_pose",
           "table_clearance", "hits_table"]

MODES = ("top_down", "straight_in")


def _normalize(v: jax.Array) -> jax.Array:
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def grasp_from_pixel(depth_m: jax.Array, row: jax.Array, col: jax.Array, angle: jax.Array,
                     width_px: jax.Array, cam_to_world: jax.Array, *, camera: Camera,
                     mode: str = "top_down") -> Grasp6D:
    """One pixel grasp -> one 6-DoF grasp (traceable; vmap over scenes / grasps).

    Args:
      depth_m: (H, W) z-depth image of `camera`, metres.
      row, col: () pixel coordinates of the grasp centre (int, or float for sub-pixel; the
        depth is read at the nearest pixel).
      angle: () radians, image frame (module docstring).
      width_px: () gripper opening in pixels.
      cam_to_world: (4, 4) the camera's pose in this scene (`gg.sim.camera.camera_pose`).
      camera: the camera (static).
      mode: "top_down" or "straight_in" (static).

    Returns:
      `Grasp6D` with position (3,) metres (world), rotation (3, 3), width () metres.
    """
    k = intrinsics(camera)
    h, w = depth_m.shape
    row = jnp.asarray(row, jnp.float32)
    col = jnp.asarray(col, jnp.float32)
    r_i = jnp.clip(jnp.round(row).astype(jnp.int32), 0, h - 1)
    c_i = jnp.clip(jnp.round(col).astype(jnp.int32), 0, w - 1)
    z = depth_m[r_i, c_i].astype(jnp.float32)
    rot, origin = cam_to_world[:3, :3], cam_to_world[:3, 3]
    position = rot @ jnp.stack([(col - k.cx) / k.fx * z, (row - k.cy) / k.fy * z, z]) + origin
    closing = rot @ jnp.stack([jnp.cos(angle), -jnp.sin(angle), jnp.zeros_like(angle)]).astype(jnp.float32)
    if mode == "top_down":
        approach = jnp.array([0.0, 0.0, -1.0], jnp.float32)
        closing = _normalize(closing * jnp.array([1.0, 1.0, 0.0], jnp.float32))
    elif mode == "straight_in":
        approach = rot[:, 2]
    else:
        raise GGError(f"executor mode must be one of {MODES}, got {mode!r}")
    width_m = jnp.asarray(width_px, jnp.float32) * z / k.fx
    return Grasp6D(position=position, rotation=gripper_rotation(approach, closing), width=width_m)


@functools.partial(jax.jit, static_argnames=("camera", "mode"))
def _grasps_from_pixels(depth_m, row, col, angle, width_px, targets, *, camera, mode):
    poses = jax.vmap(lambda t: camera_pose(camera, t))(targets)
    return jax.vmap(functools.partial(grasp_from_pixel, camera=camera, mode=mode))(
        depth_m, row, col, angle, width_px, poses)


def grasps_from_pixels(depth_m: jax.Array, row: jax.Array, col: jax.Array, angle: jax.Array,
                       width_px: jax.Array, camera: Camera, *, targets: jax.Array | None = None,
                       mode: str = "top_down") -> Grasp6D:
    """The top-down / straight-in executor: T pixel grasps -> T world-frame 6-DoF grasps.

    Grasp i is read from depth image i (scene i); see the module docstring for the frames.

    Args:
      depth_m: (T, H, W) z-depth images of `camera`, metres (or (H, W) for one grasp).
      row, col: (T,) pixel coordinates of the grasp centres (int or float).
      angle: (T,) radians, image frame: closing direction (col, row) ∝ (cos θ, -sin θ).
      width_px: (T,) openings in pixels.
      camera: the camera that took the images.
      targets: (T, 3) world points the camera aimed at in each scene (metres; the scenes'
        object positions, `gg.sim.camera.scene_targets`); required when `camera.target` is
        "object", ignored otherwise.
      mode: "top_down" (approach = world -z) or "straight_in" (approach = the optical axis).

    Returns:
      `Grasp6D(position (T, 3), rotation (T, 3, 3), width (T,))`, world frame, metres
      (unbatched fields for a single (H, W) image).
    """
    if mode not in MODES:
        raise GGError(f"executor mode must be one of {MODES}, got {mode!r}")
    depth_m = jnp.asarray(depth_m, jnp.float32)
    single = depth_m.ndim == 2
    if single:
        depth_m = depth_m[None]
    if depth_m.ndim != 3 or depth_m.shape[1:] != camera.shape:
        raise GGError(f"depth_m must be (T, {camera.height}, {camera.width}) metres for this camera, "
                      f"got {tuple(depth_m.shape)}")
    n = depth_m.shape[0]
    args = []
    for name, value in (("row", row), ("col", col), ("angle", angle), ("width_px", width_px)):
        value = jnp.asarray(value, jnp.float32).reshape(-1)
        if value.shape != (n,):
            raise GGError(f"{name} must have one value per depth image ({n}), got shape {value.shape}")
        args.append(value)
    if camera.target == "object":
        if targets is None:
            raise GGError("grasps_from_pixels needs targets (T, 3) (the scenes' object positions) "
                          "for a Camera with target='object'")
        targets = jnp.asarray(targets, jnp.float32).reshape(-1, 3)
        if targets.shape != (n, 3):
            raise GGError(f"targets must be ({n}, 3) metres, got {targets.shape}")
    else:
        targets = jnp.broadcast_to(jnp.asarray(camera.target, jnp.float32), (n, 3))
    grasp = _grasps_from_pixels(depth_m, *args, targets, camera=camera, mode=mode)
    return jax.tree.map(lambda x: x[0], grasp) if single else grasp


@functools.partial(jax.jit, static_argnames=("camera", "mode"))
def _execute_pixels(depth_m, poses, row, col, angle, width_px, *, camera, mode):
    def scene(d, pose, r, c, a, w):
        return jax.vmap(lambda *x: grasp_from_pixel(d, *x, pose, camera=camera, mode=mode))(r, c, a, w)

    return jax.vmap(scene)(depth_m, poses, row, col, angle, width_px)


def execute_pixels(depth_m, poses, row, col, angle, width_px, camera: Camera, *, mode: str = "top_down") -> Grasp6D:
    """The executor for k pixel grasps on each of S images seen from known camera poses.

    Grasp (s, j) is read from image s; see the module docstring for the frames and modes.

    Args:
      depth_m: (S, H, W) z-depth images of `camera`, metres.
      poses: (S, 4, 4) camera-to-world transform of each image (OpenCV camera frame).
      row, col, angle, width_px: (S, k) (or (S,), taken as k = 1) pixel grasps, image frame:
        centre in pixels, angle in radians, opening in pixels.
      camera: the camera's intrinsics (its placement is not used: `poses` give it).
      mode: "top_down" (approach = world -z) or "straight_in" (approach = the optical axis).

    Returns:
      `Grasp6D(position (S, k, 3), rotation (S, k, 3, 3), width (S, k))`, world frame, metres.
    """
    if mode not in MODES:
        raise GGError(f"executor mode must be one of {MODES}, got {mode!r}")
    depth_m = jnp.asarray(depth_m, jnp.float32)
    poses = jnp.asarray(poses, jnp.float32)
    s = depth_m.shape[0] if depth_m.ndim else 0
    if depth_m.ndim != 3 or depth_m.shape[1:] != camera.shape or poses.shape != (s, 4, 4):
        raise GGError(f"execute_pixels needs depth (S, {camera.height}, {camera.width}) and poses (S, 4, 4), "
                      f"got {tuple(depth_m.shape)} and {tuple(poses.shape)}")
    fields = [jnp.asarray(a, jnp.float32).reshape(s, -1) for a in (row, col, angle, width_px)]
    if len({f.shape for f in fields}) != 1:
        raise GGError(f"row, col, angle and width_px must have one shape (S, k), got {[f.shape for f in fields]}")
    return _execute_pixels(depth_m, poses, *fields, camera=camera, mode=mode)


def grasp_from_pose(position: jax.Array, approach: jax.Array, closing: jax.Array, width_m: jax.Array) -> Grasp6D:
    """A 6-DoF grasp from a pose (the orthographic pipeline's output), any leading shape (...).

    Args:
      position: (..., 3) world point the gripper centre line aims at, metres.
      approach: (..., 3) approach direction (gripper -> object); normalised here.
      closing: (..., 3) closing axis; made orthogonal to the approach (Gram–Schmidt) and
        normalised. Its sign does not matter to a parallel-jaw gripper.
      width_m: (...) opening, metres.

    Returns:
      `Grasp6D` with rotation columns (closing, approach × closing, approach). A closing axis
      parallel to the approach gives NaN (checked here when the inputs are concrete).
    """
    position = jnp.asarray(position, jnp.float32)
    approach = jnp.asarray(approach, jnp.float32)
    closing = jnp.asarray(closing, jnp.float32)
    for name, v in (("position", position), ("approach", approach), ("closing", closing)):
        if v.shape[-1:] != (3,):
            raise GGError(f"{name} must be (..., 3), got {tuple(v.shape)}")
    a = _normalize(approach)
    c = closing - jnp.sum(closing * a, axis=-1, keepdims=True) * a
    try:
        norms = np.asarray(jnp.linalg.norm(c, axis=-1) / jnp.linalg.norm(closing, axis=-1))
        if not np.all(norms > 1e-6):
            raise GGError("grasp_from_pose: closing axis is zero or parallel to the approach")
        if not np.all(np.isfinite(np.asarray(a))):
            raise GGError("grasp_from_pose: approach is zero or not finite")
    except jax.errors.TracerArrayConversionError:
        pass  # traced: no value checks
    c = _normalize(c)
    return Grasp6D(position=position, rotation=gripper_rotation(a, c), width=jnp.asarray(width_m, jnp.float32))


def table_clearance(grasp: Grasp6D, *, gripper: GripperSpec = DEFAULT_GRIPPER, tip_depth: float = 0.0) -> jax.Array:
    """Height of the gripper's lowest point above the ground plane z = 0, metres (any leading shape).

    The gripper is placed at the grasp pose with its fingertips `tip_depth` metres past the grasp
    point along the approach, open to `grasp.width`. Its boxes (`gg.sim.gripper` frame): two
    fingers of finger_thickness × finger_width × finger_length (closing axis, column 1, approach)
    with their inner faces width/2 from the centre line, and the palm of palm_length × palm_width
    × palm_thickness right behind the fingers. The lowest point of a box of centre c and half
    extents e along unit axes a_i is c_z - Σ |a_i,z| e_i.

    tip_depth = 0 (the default) checks the jaws with their tips level with the grasp point: it
    rejects grasps whose closing axis puts a jaw or the palm into the table (the oblique-view
    failure the thesis meant to guard against, docs/original_code.md §9.2 item 4c) without rejecting
    every top-down grasp of a flat object, which the fingers reach by stopping on the table.

    Returns:
      (...) float32, metres; negative = the gripper would be in the ground.
    """
    g = gripper
    return gripper_lowest_z(grasp.position, grasp.rotation, grasp.width, finger_length=g.finger_length,
                            finger_thickness=g.finger_thickness, finger_width=g.finger_width, tip_depth=tip_depth,
                            palm=(g.palm_length, g.palm_width, g.palm_thickness))


def hits_table(grasp: Grasp6D, *, gripper: GripperSpec = DEFAULT_GRIPPER, tip_depth: float = 0.0,
               margin_m: float = 0.0) -> jax.Array:
    """(...) bool: the gripper at the grasp pose comes closer than `margin_m` to the ground plane
    (see `table_clearance` for the geometry and `tip_depth`)."""
    return table_clearance(grasp, gripper=gripper, tip_depth=tip_depth) < margin_m


def usable(grasp: Grasp6D, valid, *, check_table: bool = True, gripper: GripperSpec = DEFAULT_GRIPPER) -> np.ndarray:
    """(...) bool: `valid` slots whose pose is finite and (with `check_table`) whose gripper clears the table.

    Args:
      grasp: `Grasp6D` with (...)-leading fields, world frame.
      valid: (...) bool, e.g. the peaks above the quality threshold.
      check_table: also require `not gg.sim.executors.hits_table(grasp, gripper=gripper)`.
      gripper: the gripper whose boxes are checked.
    """
    pos, rot, width = (np.asarray(x) for x in grasp)
    finite = np.isfinite(pos).all(-1) & np.isfinite(rot).all((-2, -1)) & np.isfinite(width)
    ok = np.asarray(valid, bool) & finite
    if not check_table:
        return ok
    safe = Grasp6D(np.where(finite[..., None], pos, 0.0), np.where(finite[..., None, None], rot, np.eye(3)),
                 np.where(finite, width, 0.0))
    return ok & ~np.asarray(hits_table(safe, gripper=gripper))
