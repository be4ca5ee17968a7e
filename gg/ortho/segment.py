"""Plane frame, ROI and table removal as masks, and the object frame (thesis §4.3.1).

Frames (all right-handed, metres):
- camera: OpenCV, x right, y down, z forward.
- plane: z = the table normal (up, towards the camera); x = the camera's x axis projected on the
  table; origin = where the optical axis meets the table (the point the camera aims at), so an
  ROI box around the origin follows the camera, whatever its elevation. (The original used the
  inlier centroid and PCA axes of the visible table patch; both depend on how much table the
  camera sees, and PCA leaves the axes' signs arbitrary.)
- object: z = the table normal, origin = the object centroid projected on the table (so z is the
  height above the table), x = the major horizontal PCA axis of the object points, y = z × x.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gg.geometry import dot_rows, make_transform, normalize
from gg.ortho.plane import CAMERA_AIM, Plane, weighted_pca

# the thesis's ROI extents, [-2, 2] x [-2, 2] x [-0.01, 2] m, centred on the aim point (the thesis
# centred it on the inlier centroid); chosen by ablation against a tighter box (docs/results.md §2c).
DEFAULT_ROI = (-2.0, 2.0, -2.0, 2.0, -0.01, 2.0)


class Segmentation(NamedTuple):
    """Which points belong to the object.

    object_mask: (N,) bool, valid, inside the ROI and more than `table_threshold` above the table.
    n_object: () int32, number of object points.
    n_outside: () int32, valid points above the table but outside the ROI.
    """

    object_mask: jax.Array
    n_object: jax.Array
    n_outside: jax.Array


def plane_to_camera(plane: Plane) -> jax.Array:
    """(4, 4) transform from the plane frame (see module docstring) to the camera frame.

    When the optical axis is within ~6° of parallel to the table, the aim point is far away or
    undefined; the origin falls back to the inlier centroid.
    """
    n = plane.normal
    aim = jnp.asarray(CAMERA_AIM, n.dtype)
    cos_aim = n @ aim
    hit = (n @ plane.centroid) / jnp.where(jnp.abs(cos_aim) > 0.1, cos_aim, -1.0) * aim
    origin = jnp.where(jnp.abs(cos_aim) > 0.1, hit, plane.centroid)
    cam_x, cam_y = jnp.eye(3, dtype=n.dtype)[0], jnp.eye(3, dtype=n.dtype)[1]
    px = cam_x - (cam_x @ n) * n
    py = cam_y - (cam_y @ n) * n
    x = normalize(jnp.where(jnp.linalg.norm(px) > 1e-3, px, py))
    y = jnp.cross(n, x)
    return make_transform(jnp.stack([x, y, n], axis=1), origin)


def segment_object(points_plane: jax.Array, valid: jax.Array, *, roi: tuple[float, ...] = DEFAULT_ROI,
                   table_threshold: float = 0.001) -> Segmentation:
    """ROI crop and table removal, as masks.

    The thesis removes the table with a second RANSAC at a 1 mm residual threshold; here a point
    is table when it is within `table_threshold` of the refit plane (the same test, without
    re-fitting a plane that the first fit already found).

    Args:
      points_plane: (N, 3) float32, metres, plane frame.
      valid: (N,) bool.
      roi: (xmin, xmax, ymin, ymax, zmin, zmax), metres, plane frame.
      table_threshold: metres; points at or below this height are table.

    Returns:
      Segmentation.
    """
    x, y, z = points_plane[:, 0], points_plane[:, 1], points_plane[:, 2]
    in_roi = ((x >= roi[0]) & (x <= roi[1]) & (y >= roi[2]) & (y <= roi[3]) & (z >= roi[4]) & (z <= roi[5]))
    above = valid & (z > table_threshold)
    obj = above & in_roi
    return Segmentation(object_mask=obj, n_object=jnp.sum(obj).astype(jnp.int32),
                        n_outside=jnp.sum(above & ~in_roi).astype(jnp.int32))


def _signed_major_axis(axis: jax.Array, aim_xy: jax.Array) -> jax.Array:
    # PCA leaves the sign free; fix it against the camera's horizontal aim, then against the plane
    # x and y axes when the camera looks straight down (aim_xy = 0).
    s = axis @ aim_xy
    s = jnp.where(jnp.abs(s) > 1e-6, s, axis[0])
    s = jnp.where(jnp.abs(s) > 1e-6, s, axis[1])
    return jnp.where(s < 0, -axis, axis)


def object_to_plane(points_plane: jax.Array, object_mask: jax.Array, aim_plane: jax.Array) -> jax.Array:
    """(4, 4) transform from the object frame (see module docstring) to the plane frame.

    x is the eigenvector of the largest eigenvalue of the 2×2 covariance of the object points
    projected on the table, signed so that it points away from the camera (x · aim ≥ 0; at a
    nadir camera, along the plane's +x, then +y); y = z × x.

    Args:
      points_plane: (N, 3) float32, metres, plane frame.
      object_mask: (N,) bool.
      aim_plane: (3,) the camera aim vector in the plane frame.
    """
    mean, _, evecs = weighted_pca(points_plane[:, :2], object_mask.astype(points_plane.dtype))
    x2 = _signed_major_axis(evecs[:, 1], aim_plane[:2])
    zero = jnp.zeros((), points_plane.dtype)
    x = jnp.stack([x2[0], x2[1], zero])
    y = jnp.stack([-x2[1], x2[0], zero])
    z = jnp.array([0.0, 0.0, 1.0], points_plane.dtype)
    origin = jnp.stack([mean[0], mean[1], zero])
    return make_transform(jnp.stack([x, y, z], axis=1), origin)


def to_frame(transform_to_parent: jax.Array, points_parent: jax.Array) -> jax.Array:
    """Express points (N, 3) given in a parent frame in the child frame of `transform_to_parent`."""
    r, t = transform_to_parent[:3, :3], transform_to_parent[:3, 3]
    return dot_rows(points_parent - t, r)

