"""Pixel grasps -> metric gripper poses for a pinhole camera.

Conventions (the same as `gg.sim.camera`):
  * Camera frame: OpenCV, x right (+column), y down (+row), z forward along the optical axis.
  * Pixel (row, col) has its centre at integer coordinates; it looks along the ray
    ((col - cx)/fx, (row - cy)/fy, 1). `depth_m` is z-depth (distance along the optical
    axis, as rendered by MuJoCo and most depth cameras), not the Euclidean range.
  * Grasp angle θ as in the original GG-CNN (`gg.types.Grasps`): the jaws close along the
    image direction (Δcol, Δrow) = (cos θ, -sin θ), i.e. counter-clockwise from the
    column axis as seen in the image (rows pointing down).
  * extrinsics: (4, 4) camera-to-world transform T, p_world = T[:3, :3] p_cam + T[:3, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gg.geometry import Intrinsics


class GripperPose(NamedTuple):
    """A parallel-jaw gripper pose, in the camera frame or (with extrinsics) the world frame.

    position: (..., 3) metres, the grasp centre (the back-projected pixel on the surface).
    approach: (..., 3) unit, direction the gripper moves along to reach the object (camera -> point).
    closing: (..., 3) unit, orthogonal to approach, the direction the jaws close along.
    opening_m: (...) metres, jaw opening.
    """

    position: jax.Array
    approach: jax.Array
    closing: jax.Array
    opening_m: jax.Array


def _normalize(v: jax.Array) -> jax.Array:
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def pixel_to_pose(depth_m: jax.Array, row: jax.Array, col: jax.Array, angle: jax.Array, width_px: jax.Array,
                  intrinsics: Intrinsics, extrinsics: jax.Array | None = None) -> GripperPose:
    """Turn one pixel grasp into a metric gripper pose (vmap for several).

    position = the pixel back-projected at its z-depth: x = (col-cx)·z/fx, y = (row-cy)·z/fy.
    approach = the unit camera ray through the pixel (towards the scene), so the gripper
    moves in along the line of sight, which keeps the visible surface point in front of it
    (for a pixel on the optical axis this is the camera z axis).
    closing = the image direction (cos θ, -sin θ) taken to the plane z = const
    ((cos θ)/fx, -(sin θ)/fy, 0), made orthogonal to approach; it projects back onto the
    same image direction.
    opening_m = width_px measured in the plane z = const through the grasp point, as the
    original (`Camera.compute_grasp`): width_px·z/f for square pixels.

    Args:
      depth_m: (H, W) z-depth image in metres (read at the rounded pixel), or () the depth
        of the grasp pixel. A hole there (NaN, ≤ 0) gives a NaN pose: pass a filled image.
      row, col: () pixel coordinates (int or float).
      angle: () radians, θ above.
      width_px: () jaw opening in pixels.
      intrinsics: pixels.
      extrinsics: optional (4, 4) camera-to-world; None gives the pose in the camera frame.

    Returns:
      GripperPose with position/approach/closing (3,) and opening_m ().
    """
    depth_m = jnp.asarray(depth_m, jnp.float32)
    row = jnp.asarray(row, jnp.float32)
    col = jnp.asarray(col, jnp.float32)
    if depth_m.ndim == 2:
        h, w = depth_m.shape
        r = jnp.clip(jnp.round(row).astype(jnp.int32), 0, h - 1)
        c = jnp.clip(jnp.round(col).astype(jnp.int32), 0, w - 1)
        z = depth_m[r, c]
    else:
        z = depth_m
    z = jnp.where(z > 0, z, jnp.nan)
    fx, fy, cx, cy = intrinsics
    ray = jnp.stack([(col - cx) / fx, (row - cy) / fy, jnp.ones_like(col)])
    position = z * ray
    approach = _normalize(ray)
    plane_dir = jnp.stack([jnp.cos(angle) / fx, -jnp.sin(angle) / fy, jnp.zeros_like(angle)])
    closing = _normalize(plane_dir - jnp.dot(plane_dir, approach) * approach)
    opening_m = width_px * z * jnp.linalg.norm(plane_dir)
    if extrinsics is not None:
        t = jnp.asarray(extrinsics, jnp.float32)
        rot = t[:3, :3]
        position = rot @ position + t[:3, 3]
        approach, closing = rot @ approach, rot @ closing
    return GripperPose(position, approach, closing, opening_m)


def grasps_to_poses(depth_m: jax.Array, grasps, intrinsics: Intrinsics,
                    extrinsics: jax.Array | None = None) -> GripperPose:
    """`pixel_to_pose` for every slot of one image's `gg.types.Grasps` (fields (k,)).

    Args:
      depth_m: (H, W) z-depth image in metres.
      grasps: Grasps with fields (k,); invalid slots give poses too (check grasps.valid).

    Returns:
      GripperPose with fields (k, 3) / (k,).
    """
    return jax.vmap(lambda r, c, a, w: pixel_to_pose(depth_m, r, c, a, w, intrinsics, extrinsics))(
        grasps.row, grasps.col, grasps.angle, grasps.width_px)


def rotation_matrix(pose: GripperPose) -> jax.Array:
    """(..., 3, 3) gripper orientation with columns (closing, approach × closing, approach).

    The convention of `gg.sim.types.Grasp.rotation` (col 0 = closing axis, col 2 = approach),
    right-handed.
    """
    y = jnp.cross(pose.approach, pose.closing)
    return jnp.stack([pose.closing, y, pose.approach], axis=-1)
