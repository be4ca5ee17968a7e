"""Data parallelism over all devices (and hosts) with `jax.sharding`.

A batched function `fn(*arrays) -> pytree` whose inputs and outputs all carry the same
leading batch axis (a vmapped grasp trial, a batch of candidate evaluations) is run with
that axis split over a 1-D device `Mesh`. Batches that do not divide the device count are
padded by repeating the last element, and the padding is cut from the result, so the
answer is the single-device answer for the same inputs.

Multi-host: call `initialize_distributed()` on every host first (it wraps
`jax.distributed.initialize`, reading the usual coordinator environment variables); every
process then passes the same global batch, each host feeds its own devices' rows, and the
result is gathered back to every process. The code path is the same on one device.
"""

from __future__ import annotations

import functools
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gg.types import GGError

AXIS = "batch"


def initialize_distributed(**kwargs) -> None:
    """Join a multi-host run when JAX's coordinator variables are set; a no-op otherwise."""
    if kwargs or os.environ.get("JAX_COORDINATOR_ADDRESS") or os.environ.get("COORDINATOR_ADDRESS"):
        jax.distributed.initialize(**kwargs)


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "batch" over `devices` (default: every device of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def _leading(tree) -> int:
    sizes = {int(np.shape(x)[0]) for x in jax.tree_util.tree_leaves(tree)}
    if len(sizes) != 1:
        raise GGError(f"sharded inputs must share one leading batch size, got {sorted(sizes)}")
    return sizes.pop()


def pad_batch(tree, multiple: int):
    """Pad every leaf's leading axis to a multiple of `multiple` by repeating its last row."""
    n = _leading(tree)
    extra = (-n) % multiple

    def pad(x):
        xp = jnp if isinstance(x, jax.Array) else np  # jax arrays (PRNG keys too) stay on device
        x = x if isinstance(x, jax.Array) else np.asarray(x)
        return x if extra == 0 else xp.concatenate([x, xp.repeat(x[-1:], extra, axis=0)])

    return jax.tree_util.tree_map(pad, tree), n


def _put(x, sharding: NamedSharding) -> jax.Array:
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):  # every host holds the same global batch
        data = np.asarray(jax.random.key_data(x))
        raw = jax.make_array_from_callback(data.shape, sharding, lambda idx: data[idx])
        return jax.random.wrap_key_data(raw, impl=jax.random.key_impl(x))
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def sharded(fn: Callable, *, mesh: Mesh | None = None, static_argnums: tuple[int, ...] = ()) -> Callable:
    """Wrap a batched `fn` so that its batch axis is split over `mesh` (default: all devices).

    Args:
      fn: pure function of array pytrees with a shared leading batch axis (positional
        arguments other than `static_argnums`); returns a pytree of arrays with that axis.
      mesh: 1-D mesh with axis "batch"; `batch_mesh()` if None.
      static_argnums: positions passed through unchanged (hashable config).

    Returns:
      A function with `fn`'s signature returning numpy arrays, jitted once per shape.
    """
    mesh = batch_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    row = NamedSharding(mesh, PartitionSpec(AXIS))
    jitted = jax.jit(fn, static_argnums=static_argnums, out_shardings=row)

    @functools.wraps(fn)
    def run(*args):
        dyn = [a for i, a in enumerate(args) if i not in static_argnums]
        padded, n = pad_batch(dyn, n_dev)
        placed = iter(jax.tree_util.tree_map(lambda x: _put(x, row), padded))
        call = [a if i in static_argnums else next(placed) for i, a in enumerate(args)]
        out = jitted(*call)
        if jax.process_count() > 1:
            out = multihost_utils.process_allgather(out, tiled=True)
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)

    return run


def split_keys(key: jax.Array, n: int) -> jax.Array:
    """Per-item keys that do not depend on how the batch is later split or padded."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))
