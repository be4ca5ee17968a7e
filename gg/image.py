"""Image operations on depth maps shared by inference and dataset conversion: hole masks and hole filling.

Below both gg.nets (preprocessing for the network) and gg.data (filling stored training images),
so that both fill alike; it imports nothing from either.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

FILL_SMOOTH_ITERATIONS = 16


def _down2(x: jax.Array) -> jax.Array:
    h, w = x.shape
    x = jnp.pad(x, ((0, h % 2), (0, w % 2)))
    return x.reshape(x.shape[0] // 2, 2, x.shape[1] // 2, 2).sum(axis=(1, 3))


def fill_holes(depth_m: jax.Array, hole: jax.Array, *,
               smooth_iterations: int = FILL_SMOOTH_ITERATIONS) -> jax.Array:
    """Fill the masked pixels of one depth image, leaving the others untouched.

    Push-pull: valid pixels are averaged down an image pyramid (2×2 sums of value and
    count) to 1×1, then each hole takes the mean of the valid pixels of the finest
    pyramid cell around it that has any. This fills holes of any size with fixed shapes
    and ~4/3·H·W work. A fixed number of Jacobi iterations of the discrete Laplace
    equation (valid pixels held fixed) then smooths the blocky fill, like the
    Navier–Stokes `cv2.inpaint` of the original, which is also a diffusion.

    Args:
      depth_m: (H, W) float32, metres.
      hole: (H, W) bool, True where depth_m is to be replaced.
      smooth_iterations: Jacobi iterations after the pyramid fill.

    Returns:
      (H, W) float32; all zeros if every pixel is a hole.
    """
    weight = (~hole).astype(jnp.float32)
    value = jnp.where(hole, 0.0, depth_m).astype(jnp.float32)
    levels = []
    while max(value.shape) > 1:
        levels.append((value, weight))
        value, weight = _down2(value), _down2(weight)
    filled = value / jnp.maximum(weight, 1.0)
    for v, w in reversed(levels):
        up = jnp.repeat(jnp.repeat(filled, 2, axis=0), 2, axis=1)[: v.shape[0], : v.shape[1]]
        filled = jnp.where(w > 0, v / jnp.maximum(w, 1e-30), up)

    def jacobi(_, f):
        p = jnp.pad(f, 1, mode="edge")
        avg = 0.25 * (p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:])
        return jnp.where(hole, avg, f)

    return lax.fori_loop(0, smooth_iterations, jacobi, filled)


def invalid_mask(depth_m: jax.Array) -> jax.Array:
    """(…) bool: True where a depth value is a hole (NaN, ±inf, or ≤ 0 m, as sensors mark them)."""
    return ~(jnp.isfinite(depth_m) & (depth_m > 0))
