"""Sharded runs give the single-device answer (4 forced CPU devices, in a subprocess)."""

import subprocess
import sys
import textwrap

import numpy as np

from gg import parallel

SCRIPT = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax, jax.numpy as jnp, numpy as np
    from gg import parallel
    assert jax.device_count() == 4, jax.devices()

    def trial(x, key):  # a stand-in batched computation with per-item randomness
        noise = jax.vmap(lambda k: jax.random.normal(k, (3,)))(key)
        return {"y": jnp.tanh(x @ jnp.ones((3, 3))) + noise, "ok": x.sum(-1) > 0}

    x = np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32)  # 10 does not divide 4
    keys = parallel.split_keys(jax.random.key(0), 10)
    one = jax.jit(trial)(x, keys)
    four = parallel.sharded(trial)(x, keys)
    assert four["y"].shape == (10, 3)
    np.testing.assert_allclose(four["y"], np.asarray(one["y"]), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(four["ok"], np.asarray(one["ok"]))
    print("SHARDED_OK")
    """
)


def test_sharded_matches_single_device_on_four_cpu_devices():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert "SHARDED_OK" in out.stdout, out.stderr[-2000:]


def test_pad_batch_repeats_last_row():
    padded, n = parallel.pad_batch({"a": np.arange(5), "b": np.ones((5, 2))}, 4)
    assert n == 5
    np.testing.assert_array_equal(padded["a"], [0, 1, 2, 3, 4, 4, 4, 4])
    assert padded["b"].shape == (8, 2)
