"""Depth noise: keyed and reproducible, with the intended statistics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.sim.noise import DepthNoise, add_depth_noise
from gg.types import GGError


def test_noise_is_keyed_and_has_the_intended_statistics():
    depth = jnp.full((64, 64), 1.0)
    keys = jax.random.split(jax.random.key(0), 64)
    gamma_only = DepthNoise(gamma_shape=1000.0, gp_sigma_m=0.0)
    gamma_fn = jax.jit(jax.vmap(lambda k: add_depth_noise(k, depth, gamma_only)))
    noisy = np.asarray(gamma_fn(keys))
    factors = noisy[:, 0, 0]
    assert np.allclose(noisy, factors[:, None, None])  # one factor per image
    # Gamma(k, 1/k): mean 1, std 1/sqrt(1000) = 0.0316; 64 samples -> mean within ~4 sigma/8.
    assert abs(factors.mean() - 1.0) < 0.02 and 0.02 < factors.std() < 0.045
    np.testing.assert_array_equal(noisy, np.asarray(gamma_fn(keys)))  # same keys, same noise
    assert len(np.unique(factors)) == 64  # different keys, different noise

    gp = DepthNoise(gamma_shape=0.0, gp_sigma_m=0.005, gp_cell_px=8)
    field = np.asarray(jax.jit(jax.vmap(lambda k: add_depth_noise(k, depth, gp)))(keys)) - 1.0
    assert 0.002 < field.std() < 0.006
    # Correlated: neighbours agree far more than pixels 32 apart.
    near_corr = np.corrcoef(field[:, :, :-1].ravel(), field[:, :, 1:].ravel())[0, 1]
    far_corr = np.corrcoef(field[:, :, :-32].ravel(), field[:, :, 32:].ravel())[0, 1]
    assert near_corr > 0.9 and abs(far_corr) < 0.2


def test_dropout_and_background():
    depth = jnp.full((50, 50), 1.2).at[:10].set(5.0)  # top rows: background at far = 5
    noise = DepthNoise(gamma_shape=0.0, gp_sigma_m=0.0, dropout_p=0.2)
    out = np.asarray(add_depth_noise(jax.random.key(3), depth, noise, far=5.0))
    assert np.all(out[:10] == 5.0)
    dropped = (out[10:] == 0.0).mean()
    assert dropped == pytest.approx(0.2, abs=0.04)
    assert np.all((out[10:] == 0.0) | (out[10:] == np.float32(1.2)))
    with pytest.raises(GGError):
        DepthNoise(dropout_p=1.5)
    with pytest.raises(GGError, match="one"):
        add_depth_noise(jax.random.key(0), jnp.ones((2, 4, 4)))
