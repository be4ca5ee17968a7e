"""Ensembles: several trained networks of one architecture, run as one network.

An ensemble's params are its members' param pytrees stacked leaf by leaf along a new leading
axis (`stack`): every leaf has shape (M, *leaf shape of one member). Every inference entry point
that takes `params` (`gg.predict_grasp`, `predict_maps`, `gg.nets.scale`, `gg.pipelines`, the
orthographic pipeline) accepts such stacked params for its `arch` and averages the members' raw
maps (quality, cos 2θ, sin 2θ, width) before smoothing. That is the rule of test-time
augmentation (`gg.nets.tta`): the mean of cos 2θ and sin 2θ is a mean of angle vectors, so the
angle read from it is the members' circular mean. With `tta=True` each member runs its eight
passes. Members run one after another (`lax.map`): the peak memory of one member.

Whether params are stacked is read from their shapes (static under jit): `members(arch, params)`.
Training, Net2Net and export take one network (`unstack` gives the members back).

`average` is the other way to combine checkpoints: the leaf-wise mean of the params of several
checkpoints of one training run (stochastic weight averaging, Izmailov et al. 2018), one network
of the members' size and cost. It is meaningful only for checkpoints of one trajectory (one init,
later epochs), where the weights lie in one basin; networks trained from different inits do not
average into a working network (their units are permuted), so combine those with `stack`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from gg.nets.arch import Arch, apply, check_params
from gg.nets.tta import dihedral_mean
from gg.types import GGError, GraspMaps, Params

__all__ = ["MAX_MEMBERS", "average", "check_network", "forward", "members", "stack", "unstack"]

MAX_MEMBERS = 64
HEAD_KERNEL_RANK = 4  # (hk, hk, C, 4): the rank of one network's head kernel, whatever its arch


def stack(params_list) -> Params:
    """Stack the param pytrees of M networks of one architecture into an ensemble's params.

    Args:
      params_list: a non-empty list or tuple of param pytrees of one shape (same arch).

    Returns:
      The ensemble's params: each leaf (M, *leaf shape), float32.

    Raises:
      GGError: an empty list, more than `MAX_MEMBERS`, already stacked members, or members
        whose structure or shapes differ (they are not one architecture).
    """
    if not isinstance(params_list, (list, tuple)) or not params_list:
        raise GGError(f"an ensemble needs a non-empty list of param pytrees, got {type(params_list).__name__}")
    if len(params_list) > MAX_MEMBERS:
        raise GGError(f"an ensemble has at most {MAX_MEMBERS} members, got {len(params_list)}")
    first = jax.tree.structure(params_list[0])
    shapes = [_shape(a) for a in jax.tree.leaves(params_list[0])]
    if None in shapes:
        raise GGError("ensemble member 0 holds entries that are not arrays; pass param pytrees (gg.nets.init or "
                      "gg.nets.checkpoint.load_checkpoint(...).params)")
    for i, p in enumerate(params_list[1:], 1):
        if jax.tree.structure(p) != first or [_shape(a) for a in jax.tree.leaves(p)] != shapes:
            raise GGError(f"ensemble member {i} does not have member 0's structure and shapes: "
                          "every member must be a network of the same architecture")
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x, jnp.float32) for x in a]), *params_list)


def average(params_list) -> Params:
    """The leaf-wise mean of the param pytrees of M checkpoints of one architecture: one network.

    Args:
      params_list: a non-empty list or tuple of param pytrees of one shape (same arch), e.g. the
        epoch checkpoints of one training run.

    Returns:
      One network's params (each leaf the members' float32 mean).

    Raises:
      GGError: as `stack` (an empty list, too many, stacked or mismatched members).
    """
    return jax.tree.map(lambda a: jnp.mean(a, axis=0), stack(params_list))


def _shape(a) -> tuple | None:
    """The shape of an array-like leaf (numpy, JAX, ShapeDtypeStruct), None for anything else."""
    shape = getattr(a, "shape", None)
    return tuple(shape) if isinstance(shape, tuple) and getattr(a, "dtype", None) is not None else None


def members(arch: Arch, params: Params) -> int:
    """M for an ensemble of M stacked members, else 0: read from the head kernel's rank, 4 for one
    network of any arch ((hk, hk, C, 4)) and 5 stacked; 0 also for anything that is no param pytree
    (`check_network` says what is wrong with it). `arch` is not needed for the count."""
    del arch
    head = params.get("head") if isinstance(params, dict) else None
    shape = _shape(head.get("kernel")) if isinstance(head, dict) else None
    return int(shape[0]) if shape is not None and len(shape) == HEAD_KERNEL_RANK + 1 else 0


def check_network(arch: Arch, params: Params) -> int:
    """Check one network's params or an ensemble's (`check_params` on a member's shapes);
    return `members(arch, params)`.

    Raises:
      GGError: as `check_params`, for a member when stacked (every leaf must have M leading), or
        more than `MAX_MEMBERS` members.
    """
    m = members(arch, params)
    if not m:
        check_params(arch, params)
        return 0
    if m > MAX_MEMBERS:
        raise GGError(f"an ensemble has at most {MAX_MEMBERS} members, got {m}")
    shapes = [_shape(a) for a in jax.tree.leaves(params)]
    lead = {s[0] if s else None for s in shapes}
    if lead != {m}:
        raise GGError(f"ensemble params must have {m} members on every leaf's leading axis, got leading sizes "
                      f"{sorted(lead, key=str)}; build them with gg.nets.ensemble.stack")
    one = jax.tree.map(lambda a: jax.ShapeDtypeStruct(tuple(a.shape)[1:], a.dtype), params)
    try:
        check_params(arch, one)
    except GGError as e:
        raise GGError(f"ensemble member: {e}") from None
    return m


def unstack(arch: Arch, params: Params) -> list[Params]:
    """The member param pytrees of an ensemble (a one-element list for one network)."""
    m = check_network(arch, params)
    if not m:
        return [params]
    return [jax.tree.map(lambda a, i=i: a[i], params) for i in range(m)]


def forward(arch: Arch, params: Params, x: jax.Array, *, tta: bool = False) -> GraspMaps:
    """Raw maps of one network or the members' mean (module docstring); traceable.

    Args:
      arch: the architecture (static).
      params: one network's params or an ensemble's (stacked).
      x: (B, H, W, 1) float32 network input (preprocessed depth).
      tta: average each network over the eight grid symmetries too (`gg.nets.tta`).

    Returns:
      `GraspMaps` with fields (B, H', W') float32.
    """
    one = (lambda p: dihedral_mean(arch, p, x)) if tta else (lambda p: apply(arch, p, x))
    if not members(arch, params):
        return one(params)
    return GraspMaps(*(m.mean(0) for m in lax.map(one, params)))
