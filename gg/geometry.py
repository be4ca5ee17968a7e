"""Camera and rigid-body geometry shared by nets, ortho and sim: intrinsics, back-projection,
projection, and transforms of points and directions (directions are only rotated).

Conventions (OpenCV): camera x right, y down, z forward; pixel (row, col) has its centre at
integer coordinates; depth images hold z-depth in metres (distance along the optical axis);
extrinsics are 4×4 camera-to-world transforms, `p_world = R p_cam + t`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


class Intrinsics(NamedTuple):
    """Pinhole intrinsics in pixels: col = fx·x/z + cx, row = fy·y/z + cy (OpenCV)."""

    fx: float
    fy: float
    cx: float
    cy: float


def intrinsics_from_fov(height: int, width: int, fov_y_deg: float) -> Intrinsics:
    """Square-pixel intrinsics from the vertical field of view.

    f = (height/2) / tan(fov_y/2) (412.1 px for 300 px and 40°, the thesis camera), principal
    point at the image centre (cx, cy) = ((width-1)/2, (height-1)/2) in pixel-centre coordinates.
    """
    f = (height / 2.0) / math.tan(math.radians(fov_y_deg) / 2.0)
    return Intrinsics(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)


def depth_to_points(depth: jax.Array, intrinsics: Intrinsics, extrinsics: jax.Array | None = None,
                    *, far: float | None = None) -> tuple[jax.Array, jax.Array]:
    """Back-project a z-depth image to a point cloud.

    Args:
      depth: (H, W) z-depth, metres.
      intrinsics: the camera's pinhole intrinsics, pixels.
      extrinsics: optional (4, 4) camera-to-world transform; without it the points stay in the
        camera frame.
      far: optional; pixels at or beyond it (the renderer's "saw nothing" value) are invalid.

    Returns:
      points: (H·W, 3) float32 metres, row-major pixel order, camera or world frame; invalid
        pixels hold 0 (camera frame) or the camera centre (world frame).
      valid: (H·W,) bool, depth finite, > 0 and (if `far` is given) < far.
    """
    depth = jnp.asarray(depth, jnp.float32)
    h, w = depth.shape
    fx, fy, cx, cy = intrinsics
    valid = jnp.isfinite(depth) & (depth > 0)
    if far is not None:
        valid = valid & (depth < far)
    z = jnp.where(valid, depth, 0.0)
    cols, rows = jnp.meshgrid(jnp.arange(w, dtype=jnp.float32), jnp.arange(h, dtype=jnp.float32))
    points = jnp.stack([(cols - cx) / fx * z, (rows - cy) / fy * z, z], axis=-1).reshape(-1, 3)
    if extrinsics is not None:
        extrinsics = jnp.asarray(extrinsics, jnp.float32)
        points = points @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    return points, valid.reshape(-1)


def project_points(points: jax.Array, intrinsics: Intrinsics,
                   extrinsics: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Project points to the image.

    Args:
      points: (N, 3) metres, world frame if `extrinsics` (camera-to-world, (4, 4)) is given,
        else camera frame.
      intrinsics: pinhole intrinsics, pixels.

    Returns:
      row, col: (N,) float32 sub-pixel image coordinates (pixel centres at integers).
      z: (N,) float32 z-depth, metres (<= 0 behind the camera).
    """
    points = jnp.asarray(points, jnp.float32)
    if extrinsics is not None:
        extrinsics = jnp.asarray(extrinsics, jnp.float32)
        points = (points - extrinsics[:3, 3]) @ extrinsics[:3, :3]
    fx, fy, cx, cy = intrinsics
    z = points[:, 2]
    return fy * points[:, 1] / z + cy, fx * points[:, 0] / z + cx, z


def make_transform(rotation: jax.Array, translation: jax.Array) -> jax.Array:
    """(3, 3) rotation and (3,) translation -> (4, 4) homogeneous transform."""
    top = jnp.concatenate([rotation, translation[:, None]], axis=1)
    bottom = jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype=top.dtype)
    return jnp.concatenate([top, bottom], axis=0)


def invert_transform(transform: jax.Array) -> jax.Array:
    """Inverse of a rigid (4, 4) transform (R^T, -R^T t)."""
    r, t = transform[:3, :3], transform[:3, 3]
    return make_transform(r.T, -r.T @ t)


def transform_points(transform: jax.Array, points: jax.Array) -> jax.Array:
    """Apply a (4, 4) transform to points (..., 3): rotate, then translate."""
    return points @ transform[:3, :3].T + transform[:3, 3]


def rotate_directions(transform: jax.Array, directions: jax.Array) -> jax.Array:
    """Apply only the rotation of a (4, 4) transform to directions (..., 3).

    Directions (approach, closing axis, normals) are never translated: the original code added the
    object centroid to them (docs/original_code.md §9.2.3), tilting every approach.
    """
    return directions @ transform[:3, :3].T


def dot_rows(x: jax.Array, m: jax.Array, *, group: int = 8) -> jax.Array:
    """x (N, K) @ m (K, J) -> (N, J) for a short K (a point cloud through a 3×3 map).

    XLA's CPU dot is slow for a contraction this short over many rows; as `group` rows at a time,
    (N/g, g·K) @ kron(I_g, m), the same products run in one well-shaped dot (the added terms are
    exact zeros), and round the same way jitted alone and under vmap (a multiply-add per column
    does not: XLA fuses it differently in the two, and a point near a threshold flips).
    """
    n, k = x.shape
    pad = (-n) % group
    xg = jnp.pad(x, ((0, pad), (0, 0))).reshape(-1, group * k)
    y = xg @ jnp.kron(jnp.eye(group, dtype=m.dtype), m)
    return y.reshape(-1, m.shape[1])[:n]


def normalize(v: jax.Array, eps: float = 1e-12) -> jax.Array:
    """v / |v| along the last axis (0 stays 0)."""
    n = jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    return v / jnp.maximum(n, eps)


# The default gripper's jaw boxes, metres (the thesis jaw size, docs/original_code.md §7): the defaults of
# gg.ortho's table check. gg.sim.gripper.DEFAULT_GRIPPER has the same finger_length / finger_thickness /
# finger_width (written out there, since its code is part of the simulator digest); tests/test_layers.py
# checks that they agree.
FINGER_LENGTH = 0.05
FINGER_THICKNESS = 0.01
FINGER_WIDTH = 0.02


def gripper_rotation(approach: jax.Array, closing: jax.Array) -> jax.Array:
    """(..., 3, 3) gripper orientation with columns (closing, approach × closing, approach).

    The rotation convention of `gg.types.Grasp6D`. approach and closing: (..., 3) unit and
    orthogonal (not checked: the callers orthonormalise).
    """
    return jnp.stack([closing, jnp.cross(approach, closing), approach], axis=-1)


def gripper_lowest_z(position: jax.Array, rotation: jax.Array, width_m: jax.Array, *, finger_length: float,
                     finger_thickness: float, finger_width: float, tip_depth: float = 0.0,
                     palm: tuple[float, float, float] | None = None) -> jax.Array:
    """Height (along z of the frame the pose is given in) of a two-jaw gripper's lowest point, metres.

    The grasp frame is `gg.types.Grasp6D`'s: rotation columns (closing axis, third axis, approach).
    Each jaw is a box of finger_thickness × finger_width × finger_length along those columns, its
    inner face width_m / 2 from the centre line and its tip `tip_depth` past `position` along the
    approach; `palm` = (length, width, thickness) adds the palm box right behind the fingers. The
    lowest point of a box of centre c and half extents e along unit axes a_i is c_z - Σ |a_i,z| e_i.

    Args:
      position: (..., 3) grasp point, m. rotation: (..., 3, 3). width_m: (...) opening, m.

    Returns:
      (...) float32, m.
    """
    r = jnp.asarray(rotation, jnp.float32)
    x_z, y_z, a_z = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    tip_z = jnp.asarray(position, jnp.float32)[..., 2] + tip_depth * a_z
    offset = 0.5 * jnp.asarray(width_m, jnp.float32) + 0.5 * finger_thickness
    spread = 0.5 * (jnp.abs(x_z) * finger_thickness + jnp.abs(y_z) * finger_width + jnp.abs(a_z) * finger_length)
    lowest = tip_z - 0.5 * finger_length * a_z - jnp.abs(offset * x_z) - spread
    if palm is not None:
        length, width, thickness = palm
        palm_z = tip_z - (finger_length + 0.5 * thickness) * a_z
        lowest = jnp.minimum(lowest, palm_z - 0.5 * (jnp.abs(x_z) * length + jnp.abs(y_z) * width
                                                     + jnp.abs(a_z) * thickness))
    return lowest
