"""An optional depth-sensor noise model for robustness studies (Dex-Net 2.0 / GIGA style).

Three independent effects on a z-depth image, in this order:
1. multiplicative Gamma noise, one factor per image: d · α with α ~ Gamma(k, 1/k) (mean 1,
   variance 1/k; Dex-Net 2.0 uses k = 1000, i.e. ~3 % standard deviation);
2. spatially correlated additive noise, a cheap stand-in for a Gaussian process: i.i.d.
   N(0, σ²) samples on a coarse grid (one per `gp_cell_px` pixels) upsampled bicubically to the
   image (Dex-Net 2.0 / GIGA: σ = 5 mm);
3. dropout: each pixel independently becomes `dropout_value` with probability `dropout_p`
   (0 as real sensors report missing depth; `gg.nets` treats 0, NaN and inf as holes).

Pixels that saw nothing (at or beyond `far`, when given) are left untouched.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from gg.types import GGError, PRNGKey

__all__ = ["DepthNoise", "DEX_NET", "add_depth_noise"]


@dataclasses.dataclass(frozen=True)
class DepthNoise:
    """Settings of `add_depth_noise` (frozen, hashable).

    gamma_shape: k of the multiplicative Gamma(k, 1/k) factor; 0 disables it.
    gp_sigma_m: standard deviation of the correlated additive noise, metres; 0 disables it.
    gp_cell_px: spacing of the coarse noise grid, pixels (the correlation length).
    dropout_p: probability that a pixel is dropped.
    dropout_value: value a dropped pixel reads (0, or NaN).
    """

    gamma_shape: float = 1000.0
    gp_sigma_m: float = 0.005
    gp_cell_px: int = 8
    dropout_p: float = 0.0
    dropout_value: float = 0.0

    def __post_init__(self):
        if self.gamma_shape < 0 or self.gp_sigma_m < 0 or not 0.0 <= self.dropout_p <= 1.0:
            raise GGError(f"DepthNoise needs gamma_shape >= 0, gp_sigma_m >= 0, 0 <= dropout_p <= 1, got {self}")
        if int(self.gp_cell_px) != self.gp_cell_px or self.gp_cell_px < 1:
            raise GGError(f"DepthNoise.gp_cell_px must be a positive integer, got {self.gp_cell_px!r}")


DEX_NET = DepthNoise()


def add_depth_noise(key: PRNGKey, depth_m: jax.Array, noise: DepthNoise = DEX_NET, *,
                    far: float | None = None) -> jax.Array:
    """Noisy copy of one z-depth image (vmap over images with split keys).

    Args:
      key: PRNG key (split once here into the three effects).
      depth_m: (H, W) float32 z-depth, metres.
      noise: the noise settings.
      far: optional; pixels at or beyond it (the renderer's background) stay unchanged.

    Returns:
      (H, W) float32 noisy depth, metres.
    """
    depth_m = jnp.asarray(depth_m, jnp.float32)
    if depth_m.ndim != 2:
        raise GGError(f"add_depth_noise takes one (H, W) image, got shape {tuple(depth_m.shape)}")
    h, w = depth_m.shape
    k_gamma, k_gp, k_drop = jax.random.split(key, 3)
    out = depth_m
    if noise.gamma_shape > 0:
        out = out * jax.random.gamma(k_gamma, noise.gamma_shape) / noise.gamma_shape
    if noise.gp_sigma_m > 0:
        gh, gw = -(-h // noise.gp_cell_px) + 1, -(-w // noise.gp_cell_px) + 1
        coarse = noise.gp_sigma_m * jax.random.normal(k_gp, (gh, gw), jnp.float32)
        out = out + jax.image.resize(coarse, (h, w), method="bicubic")
    if noise.dropout_p > 0:
        out = jnp.where(jax.random.bernoulli(k_drop, noise.dropout_p, (h, w)), noise.dropout_value, out)
    if far is not None:
        out = jnp.where(depth_m >= far, depth_m, out)
    return out.astype(jnp.float32)
