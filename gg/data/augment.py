"""Keyed data augmentation: rotation about the grasp centre, zoom, crop, on depth and rectangles.

The RSS2018 dataset generator (docs/original_code.md §2.1) rotates the depth image about the mean of
all ground-truth corners, crops 300 × 300 around that centre (clamped to the image), then zooms
in by a factor f ~ U(0.4, 1.0) (central fraction f of the crop resized back) and scales the boxes
by 1/f about the crop centre. Here the three steps are one inverse map, sampled once bilinearly
with edge padding, and the very same forward map moves the rectangle corners, so image and labels
stay consistent to float precision (the original rounds corners to int and zooms the image and
the boxes about centres half a pixel apart).

Forward map of a point p ([row, col], source image) to the output crop:
    q = z + (c + R(θ) (p - c) - t - z) / f,
c the rotation centre, R(θ) = [[cos θ, -sin θ], [sin θ, cos θ]] acting on (row, col) -- a
counter-clockwise rotation on screen, which adds θ to a rectangle's angle --, t the crop's
top-left corner and z = ((S - 1) / 2, (S - 1) / 2) the crop centre.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy import ndimage

from gg.types import GGError, PRNGKey

Rotation = Literal["uniform", "quarter", "none"]


class Augmented(NamedTuple):
    """One augmented example.

    depth: (S, S) float32, metres (same units as the input).
    rects: (R, 4, 2) float32 corners in the output crop, [row, col] pixels.
    rect_valid: (R,) bool, unchanged from the input.
    angle: () float32, the rotation applied, radians.
    zoom: () float32, the zoom factor f (the output shows the central fraction f of the crop).
    """

    depth: jax.Array
    rects: jax.Array
    rect_valid: jax.Array
    angle: jax.Array
    zoom: jax.Array


def _rotation(theta):
    co, si = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[co, -si], [si, co]])


def _sample_angle(key, rotation: Rotation):
    if rotation == "uniform":
        return jax.random.uniform(key, (), jnp.float32, -jnp.pi, jnp.pi)
    if rotation == "quarter":
        return jax.random.randint(key, (), 0, 4).astype(jnp.float32) * (jnp.pi / 2)
    if rotation == "none":
        return jnp.zeros((), jnp.float32)
    raise GGError(f"rotation must be 'uniform', 'quarter' or 'none', got {rotation!r}")


def augment(key: PRNGKey, depth: jax.Array, rects: jax.Array, rect_valid: jax.Array, *,
            out_size: int = 300, rotation: Rotation = "uniform",
            zoom_range: tuple[float, float] = (0.4, 1.0)) -> Augmented:
    """Random rotation about the grasp centre, crop to `out_size` and zoom, for one image.

    The rotation centre (and crop centre) is the mean of the valid rectangles' corners, or the
    image centre when there is none. The crop is clamped to lie inside the image when it fits.

    Args:
      key: PRNG key; the same key gives the same output.
      depth: (H, W) float depth, metres (holes filled: NaNs would spread under interpolation).
      rects: (R, 4, 2) float corners, [row, col] pixels.
      rect_valid: (R,) bool.
      out_size: static side S of the square output.
      rotation: "uniform" θ ~ U[-π, π) (RSS2018), "quarter" θ in {0, π/2, π, 3π/2} (PyTorch
        master), or "none".
      zoom_range: (lo, hi) of the uniform zoom factor f; (1.0, 1.0) disables zoom.

    Returns:
      `Augmented`.
    """
    depth = jnp.asarray(depth, jnp.float32)
    rects = jnp.asarray(rects, jnp.float32)
    rect_valid = jnp.asarray(rect_valid, bool)
    if depth.ndim != 2:
        raise GGError(f"depth must be (H, W), got shape {depth.shape}")
    if rects.ndim != 3 or rects.shape[1:] != (4, 2) or rect_valid.shape != rects.shape[:1]:
        raise GGError(f"rects must be (R, 4, 2) with rect_valid (R,), got {rects.shape} and {rect_valid.shape}")
    lo, hi = zoom_range
    if not 0 < lo <= hi:
        raise GGError(f"zoom_range must satisfy 0 < lo <= hi, got {zoom_range}")
    key_angle, key_zoom = jax.random.split(key)
    theta = _sample_angle(key_angle, rotation)
    f = jax.random.uniform(key_zoom, (), jnp.float32, lo, hi)

    h, w = depth.shape
    s = out_size
    weights = rect_valid.astype(jnp.float32)[:, None, None]
    n_corners = 4 * jnp.sum(rect_valid)
    image_centre = jnp.array([(h - 1) / 2, (w - 1) / 2], jnp.float32)
    centre = jnp.where(n_corners > 0, jnp.sum(rects * weights, axis=(0, 1)) / jnp.maximum(n_corners, 1),
                       image_centre)
    top_left = jnp.round(centre - s / 2)
    top_left = jnp.minimum(jnp.maximum(top_left, 0.0), jnp.array([h - s, w - s], jnp.float32))
    z = jnp.full((2,), (s - 1) / 2, jnp.float32)
    rot = _rotation(theta)

    # Inverse map for the image: output pixel q -> source pixel p.
    grid = jnp.stack(jnp.meshgrid(jnp.arange(s, dtype=jnp.float32), jnp.arange(s, dtype=jnp.float32),
                                  indexing="ij"), axis=-1)
    p_rot = z + (grid - z) * f + top_left
    p_src = centre + (p_rot - centre) @ rot  # row-vector form of R^T (p_rot - c)
    out = ndimage.map_coordinates(depth, [p_src[..., 0], p_src[..., 1]], order=1, mode="nearest")

    # Forward map for the corners: p -> q.
    q = z + (centre + (rects - centre) @ rot.T - top_left - z) / f
    return Augmented(depth=out, rects=q, rect_valid=rect_valid, angle=theta, zoom=f)


def augment_batch(key: PRNGKey, depth: jax.Array, rects: jax.Array, rect_valid: jax.Array, *,
                  out_size: int = 300, rotation: Rotation = "uniform",
                  zoom_range: tuple[float, float] = (0.4, 1.0)) -> Augmented:
    """`augment` over a batch, one key per image split from `key`.

    Args:
      depth: (B, H, W); rects: (B, R, 4, 2); rect_valid: (B, R). Other arguments as `augment`.

    Returns:
      `Augmented` with a leading batch axis B on every field.
    """
    depth = jnp.asarray(depth)
    if depth.ndim != 3:
        raise GGError(f"depth must be (B, H, W), got shape {depth.shape}")
    keys = jax.random.split(key, depth.shape[0])
    return jax.vmap(lambda k, d, r, v: augment(k, d, r, v, out_size=out_size, rotation=rotation,
                                               zoom_range=zoom_range))(keys, depth, rects, rect_valid)
