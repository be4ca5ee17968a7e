"""Pixel grasps -> metric gripper poses for a pinhole camera.

Conventions (the same as `gg.sim.camera`):
  * Camera frame: OpenCV, x right (+column), y down (+row), z forward along the optical axis.
  * Pixel (row, col) has its centre at integer coordinates; it looks along the ray
    ((col - cx)/fx, (row - cy)/fy, 1). `depth_m` is z-depth (distance along the optical
    axis, as rendered by MuJoCo and most depth cameras), not the Euclidean range.
  * Grasp angle θ as in the original GG-CNN (`gg.types.PixelGrasps`): the jaws close along the
    image direction (Δcol, Δrow) = (cos θ, -sin θ), i.e. counter-clockwise from the
    column axis as seen in the image (rows pointing down).
  * extrinsics: (4, 4) camera-to-world transform T, p_world = T[:3, :3] p_cam + T[:3, 3].
  * Gripper frame (`gg.types.Grasp6D.rotation`, `pose_to_matrix`): x = closing (the jaws close along
    ±x), z = approach (gripper -> object), y = z × x; origin at the grasp point. A pose's
    (4, 4) matrix maps gripper coordinates into the pose's frame (camera optical frame, or
    world with extrinsics): p_frame = M[:3, :3] p_gripper + M[:3, 3].
  * Quaternions are (x, y, z, w), the order of ROS `geometry_msgs/Quaternion` and
    `scipy.spatial.transform.Rotation.as_quat`, unit norm, sign chosen with w ≥ 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gg.geometry import Intrinsics, gripper_rotation
from gg.image import fill_holes as _fill_holes, invalid_mask
from gg.types import Grasp6D


def _normalize(v: jax.Array) -> jax.Array:
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def pixel_to_pose(depth_m: jax.Array, row: jax.Array, col: jax.Array, angle: jax.Array, width_px: jax.Array,
                  intrinsics: Intrinsics, extrinsics: jax.Array | None = None) -> Grasp6D:
    """Turn one pixel grasp into a metric gripper pose (vmap for several).

    position = the pixel back-projected at its z-depth: x = (col-cx)·z/fx, y = (row-cy)·z/fy.
    approach = the unit camera ray through the pixel (towards the scene), so the gripper
    moves in along the line of sight, which keeps the visible surface point in front of it
    (for a pixel on the optical axis this is the camera z axis).
    closing = the image direction (cos θ, -sin θ) taken to the plane z = const
    ((cos θ)/fx, -(sin θ)/fy, 0), made orthogonal to approach; it projects back onto the
    same image direction.
    width = width_px measured in the plane z = const through the grasp point, as the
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
      `Grasp6D` with position (3,), rotation (3, 3) (columns closing, approach × closing,
      approach; `.approach` and `.closing` read them) and width () metres.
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
    return Grasp6D(position, gripper_rotation(approach, closing), opening_m)


def grasps_to_poses(depth_m: jax.Array, grasps, intrinsics: Intrinsics,
                    extrinsics: jax.Array | None = None, *, fill_holes: bool = True) -> Grasp6D:
    """`pixel_to_pose` for every slot of one image's `gg.types.PixelGrasps` (fields (k,)).

    Args:
      depth_m: (H, W) z-depth image in metres; NaN, inf and ≤ 0 pixels are holes.
      grasps: PixelGrasps with fields (k,); invalid slots give poses too (check grasps.valid).
      intrinsics: pixels, of the camera that took `depth_m` (the grasps' row/col are its pixels).
      extrinsics: optional (4, 4) camera-to-world; None gives poses in the camera optical frame.
      fill_holes: fill the holes first (`gg.image.fill_holes`, as the network's
        preprocessing does), so a grasp whose pixel is a hole still gets the depth of the
        surface around it instead of a NaN pose. False reads the raw pixels.

    Returns:
      `Grasp6D` with fields (k, 3) / (k, 3, 3) / (k,); all NaN only if every pixel is a hole.
    """
    depth_m = jnp.asarray(depth_m, jnp.float32)
    if fill_holes:  # an all-hole image fills with zeros, which pixel_to_pose turns into NaN
        depth_m = _fill_holes(depth_m, invalid_mask(depth_m))
    return jax.vmap(lambda r, c, a, w: pixel_to_pose(depth_m, r, c, a, w, intrinsics, extrinsics))(
        grasps.row, grasps.col, grasps.angle, grasps.width_px)


def pose_to_matrix(pose: Grasp6D) -> jax.Array:
    """(..., 4, 4) homogeneous transform of a gripper pose: [[R, p], [0, 0, 0, 1]].

    R = pose.rotation (columns closing, approach × closing, approach) and p =
    pose.position in metres; it maps gripper coordinates into the frame the pose is in (the
    camera optical frame, or world when the pose was made with extrinsics). A NaN pose gives
    a NaN matrix (bottom row still [0, 0, 0, 1]).

    Args:
      pose: `Grasp6D` with position (..., 3) and rotation (..., 3, 3).

    Returns:
      (..., 4, 4) float32.
    """
    r = jnp.asarray(pose.rotation)
    p = jnp.asarray(pose.position, r.dtype)
    top = jnp.concatenate([r, p[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], r.dtype), (*top.shape[:-2], 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def matrix_to_quaternion_xyzw(m: jax.Array) -> jax.Array:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method, stable near 180°).

    Args:
      m: (..., 3, 3) rotation, or (..., 4, 4) homogeneous transform (its upper-left 3×3 is used).
        Assumed orthonormal with det +1 (as `pixel_to_pose` makes).

    Returns:
      (..., 4) float32 (x, y, z, w) with w ≥ 0; NaN where m is NaN.
    """
    m = jnp.asarray(m, jnp.float32)[..., :3, :3]
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Four candidates, each exact when its leading component (4 q_i^2 below) is the largest.
    cands = jnp.stack([
        jnp.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),  # from x
        jnp.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),  # from y
        jnp.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),  # from z
        jnp.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),  # from w
    ], -2)  # (..., 4, 4): row i is 4 q_i · q
    lead = jnp.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], -1)
    i = jnp.argmax(jnp.nan_to_num(lead, nan=0.0), axis=-1)
    q = jnp.take_along_axis(cands, i[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., 3:] < 0, -q, q)


def quaternion_xyzw_to_matrix(q: jax.Array) -> jax.Array:
    """(..., 3, 3) rotation matrix of a quaternion (x, y, z, w) (normalised first).

    The inverse of `matrix_to_quaternion_xyzw` (q and -q give the same matrix).
    """
    q = jnp.asarray(q, jnp.float32)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
