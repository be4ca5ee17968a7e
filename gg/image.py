"""Generic 2-D image operations on JAX arrays, shared by gg.nets, gg.ortho and gg.data.

Filters with scipy.ndimage's semantics (`gaussian_filter`, `max_filter`), a vectorised `atan2`,
and the depth-hole mask and fill (`invalid_mask`, `fill_holes`). One place for them, below every
layer that uses them (inference preprocessing and smoothing, the orthographic views' dilation and
smoothing, dataset conversion), so that all of these compute alike; it imports only `gg.types`.
The filters and the fill take one (H, W) image (batch with `jax.vmap`), with static σ, radii and
modes; `atan2` and `invalid_mask` are elementwise.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from gg.types import GGError

FILL_SMOOTH_ITERATIONS = 16


# --------------------------------------------------------------------------- depth holes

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


# --------------------------------------------------------------------------- filters

Mode = Literal["nearest", "reflect", "mirror", "constant", "wrap"]  # scipy.ndimage border modes
PAD_MODE = {"nearest": "edge", "reflect": "symmetric", "mirror": "reflect", "constant": "constant",
            "wrap": "wrap"}  # scipy.ndimage mode -> numpy/jnp.pad mode


def gaussian_kernel1d(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """scipy.ndimage's 1-D Gaussian: radius int(truncate·σ + 0.5), normalised to sum 1."""
    radius = int(truncate * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    phi = np.exp(-0.5 / (float(sigma) ** 2) * x ** 2)
    return phi / phi.sum()


def gaussian_filter(img: jax.Array, sigma: float, *, mode: Mode = "nearest", truncate: float = 4.0) -> jax.Array:
    """`scipy.ndimage.gaussian_filter(img, sigma, mode=mode, truncate=truncate)` for (H, W) images.

    Separable, with scipy's kernel and border modes. The default mode 'nearest' is that of
    `skimage.filters.gaussian`, which the original post-processing calls. σ = 0 returns img.

    Args:
      img: (H, W) float32.
      sigma: standard deviation in pixels (Python float; static).
      mode: border mode, a key of `PAD_MODE` (static).
      truncate: kernel radius in σ, as scipy's (static).

    Returns:
      (H, W), the filtered image.

    Raises:
      GGError: σ < 0 or an unknown mode.
    """
    if sigma == 0:
        return img
    if sigma < 0:
        raise GGError(f"Gaussian sigma must be >= 0, got {sigma}")
    if mode not in PAD_MODE:
        raise GGError(f"unknown border mode {mode!r}; use one of {', '.join(PAD_MODE)}")
    weights = gaussian_kernel1d(sigma, truncate).astype(np.float32)
    r = (len(weights) - 1) // 2
    for axis in (0, 1):
        n = img.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        p = jnp.pad(img, pad, mode=PAD_MODE[mode])
        img = sum(float(wi) * lax.slice_in_dim(p, i, i + n, axis=axis) for i, wi in enumerate(weights))
    return img


def max_filter(img: jax.Array, radius: int) -> jax.Array:
    """Max over each pixel's (2r+1)² window clipped to the image, for (H, W) float images.

    Equal to scipy's `maximum_filter` with mode 'nearest' (replicated edge pixels are already
    inside the clipped window) and to a (2r+1)² `lax.reduce_window` max with -inf padding. Separable,
    with window maxima by doubling: ~log2(2r+1) max ops per axis instead of (2r+1)².

    Args:
      img: (H, W) float.
      radius: r, pixels (static).

    Returns:
      (H, W), img's dtype; -inf only where the whole window is -inf.
    """
    size = 2 * radius + 1
    for axis in (0, 1):
        n = img.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        p = jnp.pad(img, pad, constant_values=-jnp.inf)
        m, width = p, 1
        while 2 * width <= size:
            m = jnp.maximum(m, jnp.concatenate([lax.slice_in_dim(m, width, None, axis=axis),
                                                jnp.full_like(lax.slice_in_dim(m, 0, width, axis=axis),
                                                              -jnp.inf)], axis=axis))
            width *= 2
        # m[i] = max p[i : i + width] with size/2 < width <= size: two overlapping pieces.
        out = jnp.maximum(lax.slice_in_dim(m, 0, n, axis=axis),
                          lax.slice_in_dim(m, size - width, size - width + n, axis=axis))
        img = out
    return img


def atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """`jnp.arctan2(y, x)` elementwise, float32, as a polynomial that vectorises.

    XLA's CPU atan2 is a scalar libm call per element; this is Cephes' atanf (one reduction at
    tan(π/8), a degree-9 odd polynomial) over min(|x|, |y|) / max(|x|, |y|), then the octant.
    Within 3e-7 rad of the exact value, about XLA's own accuracy; signed zeros, infinities and
    NaN as IEEE atan2.
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi, lo = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    t = jnp.where(hi == lo, 1.0, lo / jnp.where(hi == 0, 1.0, hi))  # in [0, 1]; inf/inf -> 1
    t = jnp.where(hi == 0, 0.0, t)
    big = t > 0.41421356237309503  # tan(π/8)
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    r = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * u + u
    r = jnp.where(big, np.float32(np.pi / 4) + r, r)
    r = jnp.where(ay > ax, np.float32(np.pi / 2) - r, r)
    r = jnp.where(jnp.signbit(x), np.float32(np.pi) - r, r)
    r = jnp.where(jnp.isnan(x) | jnp.isnan(y), jnp.nan, r)
    return jnp.where(jnp.signbit(y), -r, r)
