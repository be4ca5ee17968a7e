"""Checkpoints: architecture + params (+ optimizer state, config, metadata) in one msgpack file.

The file is `flax.serialization.msgpack_serialize` of the state dict

    {"format": "gg-checkpoint", "version": 1,
     "arch": <json of Arch.to_dict()>, "params": <state dict of params>,
     "opt_state": <state dict of the optax state> | None,
     "config": <json> | None, "meta": <json>, "members": M (an ensemble's; absent for one network)}

so it can be read without gg (msgpack + numpy). Net2Net changes shapes, so params are
always stored together with the architecture that gives them meaning: `load_checkpoint`
checks the params against the stored `Arch` and refuses params that do not fit it. The same
format, without the optimizer state, holds shipped default weights. An ensemble
(`gg.nets.ensemble`) is stored as its stacked params with its member count.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from gg.io import write_bytes_atomic
from gg.nets.arch import Arch, init
from gg.nets.ensemble import check_network
from gg.types import GGError, Params

FORMAT = "gg-checkpoint"
VERSION = 1


class Checkpoint(NamedTuple):
    """What `load_checkpoint` returns.

    arch: the architecture the params belong to.
    params: param pytree (jax arrays) that fits `arch` (stacked for an ensemble: `gg.nets.ensemble`).
    opt_state: the optax state restored against `optimizer.init(params)` when
        `load_checkpoint(..., optimizer=...)` was given one; otherwise the raw state dict
        (nested dicts of numpy arrays), or None when the file holds none.
    config: the dict that produced the checkpoint (e.g. a training config), or None.
    meta: free-form JSON-able metadata (epoch, history, RNG state, provenance); {} if none.
    """

    arch: Arch
    params: Params
    opt_state: Any
    config: dict | None
    meta: dict


def _to_json(x: Any) -> str:
    try:
        return json.dumps(x, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as e:
        raise GGError(f"checkpoint config / meta must be JSON-able (numbers, strings, lists, dicts, "
                      f"arrays): {e}") from None


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.generic, jax.Array)) and np.ndim(x) == 0:
        return np.asarray(x).item()
    if isinstance(x, (np.ndarray, jax.Array)):
        return np.asarray(x).tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot store {type(x).__name__} in checkpoint JSON")


def save_checkpoint(path: str | Path, *, arch: Arch, params: Params, opt_state: Any = None,
                    config: dict | None = None, meta: dict | None = None) -> Path:
    """Write a checkpoint atomically (temporary file + os.replace).

    Args:
      path: destination file (conventionally `*.msgpack`); parent folders are created.
      arch: the architecture of `params`.
      params: param pytree, or an ensemble's stacked params; checked against `arch` before writing.
      opt_state: optional optax state (any pytree of arrays) to resume training.
      config: optional JSON-able dict (the settings that produced this checkpoint).
      meta: optional JSON-able dict (epoch, history, RNG key data, provenance...).

    Returns:
      The path written.
    """
    m = check_network(arch, params)
    state = {
        "format": FORMAT,
        "version": VERSION,
        "arch": _to_json(arch.to_dict()),
        "params": serialization.to_state_dict(jax.device_get(params)),
        "opt_state": None if opt_state is None else serialization.to_state_dict(jax.device_get(opt_state)),
        "config": None if config is None else _to_json(config),
        "meta": _to_json(meta or {}),
    }
    if m:
        state["members"] = m
    path = Path(path)
    write_bytes_atomic(path, serialization.msgpack_serialize(state))
    return path


def load_checkpoint(path: str | Path, *, optimizer: Any = None) -> Checkpoint:
    """Read a checkpoint written by `save_checkpoint`.

    Args:
      path: the `.msgpack` file.
      optimizer: optional optax GradientTransformation; when given and the file holds an
        optimizer state, that state is restored against `optimizer.init(params)` (so it
        has optax's NamedTuple structure again). Without it the raw state dict is returned.

    Returns:
      Checkpoint(arch, params, opt_state, config, meta).

    Raises:
      GGError: missing or unreadable file, not a gg checkpoint, a missing, partial or invalid
        architecture entry, damaged JSON entries, params not fitting the stored architecture,
        or an optimizer state that does not fit `optimizer`.
    """
    path = Path(path)
    state = _read_state(path)
    arch = _stored_arch(path, state)
    params = _stored_params(path, state, arch)
    opt_state = state.get("opt_state")
    if opt_state is not None and optimizer is not None:
        try:
            opt_state = serialization.from_state_dict(optimizer.init(params), opt_state)
            opt_state = jax.tree.map(jnp.asarray, opt_state)
        except (KeyError, ValueError, TypeError, AttributeError) as e:
            raise GGError(f"{path}: optimizer state does not fit the given optimizer: {e}") from None
    config = _json_entry(path, state, "config", default=None)
    meta = _json_entry(path, state, "meta", default={})
    if config is not None and not isinstance(config, dict):
        raise GGError(f"{path}: 'config' must be a JSON object, got {type(config).__name__}; re-save the checkpoint")
    if not isinstance(meta, dict):
        raise GGError(f"{path}: 'meta' must be a JSON object, got {type(meta).__name__}; re-save the checkpoint")
    return Checkpoint(arch, params, opt_state, config, meta)


_NOT_OURS_FIX = ("the file is damaged or was not written by gg: download it again, or write it with "
                 "gg.nets.checkpoint.save_checkpoint(path, arch=..., params=...) (gg train writes these; "
                 "gg import-keras converts Keras .hdf5 weights)")


def _read_state(path: Path) -> dict:
    """The checkpoint's top-level dict, its format marker and version checked."""
    if not path.is_file():
        raise GGError(f"checkpoint not found: {path}")
    try:
        state = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # msgpack raises several unrelated types on garbage
        why = f"{type(e).__name__}: {str(e).rstrip('.')}"
        raise GGError(f"cannot read {path} as a gg checkpoint ({why}); {_NOT_OURS_FIX}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise GGError(f"{path} is not a gg checkpoint (no format={FORMAT!r} marker); {_NOT_OURS_FIX}")
    version = state.get("version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise GGError(f"{path}: checkpoint version must be an integer, got {version!r}; the file is damaged")
    if version > VERSION:
        raise GGError(f"{path} has checkpoint version {version}, this gg reads <= {VERSION}; upgrade gg")
    return state


def _json_entry(path: Path, state: dict, key: str, *, default: Any) -> Any:
    """`json.loads(state[key])`, `default` when the entry is absent or None."""
    raw = state.get(key)
    if raw is None:
        return default
    try:
        return json.loads(raw)
    except (TypeError, ValueError) as e:
        raise GGError(f"{path}: the {key!r} entry is not JSON ({e}); the file is damaged, re-save it") from None


def _stored_arch(path: Path, state: dict) -> Arch:
    if state.get("arch") is None:
        raise GGError(f"{path} has no 'arch' entry (params are meaningless without their architecture); "
                      "re-save it with gg.nets.checkpoint.save_checkpoint(path, arch=..., params=...)")
    d = _json_entry(path, state, "arch", default=None)
    try:
        return Arch.from_dict(d)
    except GGError as e:
        raise GGError(f"{path}: stored architecture is unusable: {e}") from None


def _stored_params(path: Path, state: dict, arch: Arch) -> Params:
    if not isinstance(state.get("params"), dict):
        raise GGError(f"{path} has no 'params' entry; re-save it with gg.nets.checkpoint.save_checkpoint")
    m = state.get("members", 0)
    if isinstance(m, bool) or not isinstance(m, int) or m < 0:
        raise GGError(f"{path}: 'members' must be an ensemble's member count, got {m!r}; the file is damaged")
    template = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    if m:
        template = jax.tree.map(lambda a: jax.ShapeDtypeStruct((m, *a.shape), a.dtype), template)
    try:
        params = serialization.from_state_dict(template, state["params"])
        params = jax.tree.map(jnp.asarray, params)
    except (KeyError, ValueError, TypeError, AttributeError) as e:
        raise GGError(f"{path}: params do not match the stored architecture {arch}: {e}") from None
    try:
        got = check_network(arch, params)
    except GGError as e:
        raise GGError(f"{path}: {e}") from None
    if got != m:
        raise GGError(f"{path}: the file says {m} ensemble members but its params hold {got}; the file is damaged")
    return params
