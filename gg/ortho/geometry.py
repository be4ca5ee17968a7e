"""Depth images to point clouds, and rigid transforms of points and directions.

Frames: the camera frame is OpenCV's (x right, y down, z forward, metres); extrinsics are
4×4 camera-to-world transforms, `p_world = R p_cam + t`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def depth_to_points(depth_m: jax.Array, intrinsics: Any) -> tuple[jax.Array, jax.Array]:
    """Un-project a z-depth image through a pinhole camera.

    Pixel (r, c) looks along the ray through ((c - cx) / fx, (r - cy) / fy, 1), so the pixel
    centre sits at integer (r, c), the convention of `gg.nets.pose.Intrinsics`.

    Args:
      depth_m: (H, W) float, z-depth in metres (distance along the optical axis, not range).
        NaN, ±inf and values <= 0 mark missing pixels.
      intrinsics: anything with fields fx, fy, cx, cy in pixels (`gg.nets.pose.Intrinsics`).

    Returns:
      points: (H*W, 3) float32, metres, camera frame; missing pixels hold 0.
      valid: (H*W,) bool.
    """
    h, w = depth_m.shape
    z = depth_m.astype(jnp.float32)
    valid = jnp.isfinite(z) & (z > 0)
    z = jnp.where(valid, z, 0.0)
    rows, cols = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                              indexing="ij")
    x = (cols - intrinsics.cx) / intrinsics.fx * z
    y = (rows - intrinsics.cy) / intrinsics.fy * z
    return jnp.stack([x, y, z], -1).reshape(h * w, 3), valid.reshape(h * w)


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
    object centroid to them (ORIGINAL_CODE.md §9.2.3), tilting every approach.
    """
    return directions @ transform[:3, :3].T


def normalize(v: jax.Array, eps: float = 1e-12) -> jax.Array:
    """v / |v| along the last axis (0 stays 0)."""
    n = jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    return v / jnp.maximum(n, eps)
