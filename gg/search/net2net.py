"""Net2Net knowledge-transfer operators over (arch, params) (thesis §3.3.1; Chen et al. 2016).

`widen` replicates filters of one conv or transposed-conv layer and divides the next layer's
incoming weights by the replication counts; `deepen` inserts an identity layer after one. Both
return a child whose four output maps equal the parent's (to float rounding) on any input.

Kernel layouts (gg/nets/arch.py): conv (k, k, in, out), transposed conv (k, k, out, in) (Keras
layout, `lax.conv_transpose(..., transpose_kernel=True)`), head (k, k, C, 4). Max-pool and
bilinear upsample layers act per channel, so widening looks through them to the next layer
with weights (or to the head).

Optimizer state: the search starts each child with a fresh optimizer state by default. For
continuing a run, `map_opt_state` maps optax moment estimates (RMSProp/Adam `nu`, `mu`,
momentum `trace`) through the same index maps, scaled so that they equal the moments of the
child's own gradients: right after widening, the gradient of a replicated *incoming* weight is
the parent's divided by the replication count c (its outgoing weight was divided by c), and the
gradient of the next layer's replicated *outgoing* weight equals the parent's. So first moments
are divided by c, second moments by c², and RMSProp-normalised updates (a momentum `trace`
after `scale_by_rms`) are copied. Deepening leaves every old gradient unchanged (the identity
layer passes gradients where the ReLU is on, and they are zero elsewhere already); the new
layer's moments start at zero.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.nets.arch import Arch, Layer, init
from gg.types import GGError, Params, PRNGKey

HEAD = -1  # `WidenMap.next_layer` when the widened layer feeds the four heads


class Op(NamedTuple):
    """One Net2Net operator, as stored in the search tree.

    kind: "widen" or "deepen".
    layer: index into `arch.layers` (0-based; the thesis's Keras indices are 1-based).
    factor: widening factor (new filters = round(filters × factor)); 1 for deepen.
    """

    kind: Literal["widen", "deepen"]
    layer: int
    factor: float = 1

    @property
    def code(self) -> str:
        """Short name: "w2" (widen layer 2 by 2), "w2x3" (by 3), "d2" (deepen after layer 2)."""
        if self.kind == "deepen":
            return f"d{self.layer}"
        return f"w{self.layer}" if self.factor == 2 else f"w{self.layer}x{self.factor:g}"

    @staticmethod
    def from_code(code: str) -> "Op":
        if code.startswith("d"):
            return Op("deepen", int(code[1:]), 1)
        if code.startswith("w"):
            layer, _, factor = code[1:].partition("x")
            return Op("widen", int(layer), float(factor) if factor else 2)
        raise GGError(f"unknown operator code {code!r}")


class WidenMap(NamedTuple):
    """The index map of one widening.

    layer: the widened layer. next_layer: index of the next layer with weights, or HEAD.
    src: (n,) int, parent filter copied into each child filter (src[:m] = arange(m)).
    counts: (n,) float32, how many child filters copy src[j] (the divisor of its outgoing weights).
    """

    layer: int
    next_layer: int
    src: np.ndarray
    counts: np.ndarray


def _check_layer(arch: Arch, layer: int) -> Layer:
    if not isinstance(layer, (int, np.integer)) or not 0 <= layer < len(arch.layers):
        raise GGError(f"layer index {layer!r} out of range for an arch with {len(arch.layers)} layers")
    spec = arch.layers[layer]
    if not spec.has_params:
        raise GGError(f"layer {layer} is a {spec.kind} layer; only conv and conv_transpose layers can be expanded")
    return spec


def _next_weighted(arch: Arch, layer: int) -> int:
    for j in range(layer + 1, len(arch.layers)):
        if arch.layers[j].has_params:
            return j
    return HEAD


def _out_axis(spec: Layer) -> int:
    return 3 if spec.kind == "conv" else 2


def _in_axis(spec: Layer) -> int:
    return 2 if spec.kind == "conv" else 3


def widen_map(arch: Arch, layer: int, key: PRNGKey, *, factor: float = 2) -> WidenMap:
    """The random replication map `widen` uses for this key (for mapping optimizer state).

    The first m child filters are the parent's; the other n - m copy filters drawn uniformly
    with replacement (thesis §3.3.1), from the first half of `jax.random.split(key)`.
    """
    spec = _check_layer(arch, layer)
    m = spec.features
    n = int(round(m * factor))
    if n <= m:
        raise GGError(f"widening factor {factor} does not add filters to a layer of {m}")
    k_map, _ = jax.random.split(key)
    extra = np.asarray(jax.random.randint(k_map, (n - m,), 0, m))
    src = np.concatenate([np.arange(m), extra]).astype(np.int32)
    counts = np.bincount(src, minlength=m)[src].astype(np.float32)
    return WidenMap(layer, _next_weighted(arch, layer), src, counts)


def _widened_arch(arch: Arch, wm: WidenMap) -> Arch:
    layers = list(arch.layers)
    layers[wm.layer] = dataclasses.replace(layers[wm.layer], features=len(wm.src))
    return dataclasses.replace(arch, layers=tuple(layers), name="")


def _scale_along(x: jax.Array, axis: int, scale: np.ndarray) -> jax.Array:
    shape = [1] * x.ndim
    shape[axis] = -1
    return x * jnp.asarray(scale, x.dtype).reshape(shape)


def _widen_tree(arch: Arch, tree: Params, wm: WidenMap, in_scale: np.ndarray, out_scale: np.ndarray) -> Params:
    """Gather the widened layer's filters by `src` (times `in_scale`) and the next layer's
    incoming channels by `src` (times `out_scale`). `tree` has the params' structure."""
    spec = arch.layers[wm.layer]
    layers = list(tree["layers"])
    head = tree["head"]
    p = layers[wm.layer]
    ax = _out_axis(spec)
    layers[wm.layer] = {"kernel": _scale_along(jnp.take(p["kernel"], wm.src, axis=ax), ax, in_scale),
                        "bias": _scale_along(jnp.take(p["bias"], wm.src, axis=0), 0, in_scale)}
    if wm.next_layer == HEAD:
        head = dict(head, kernel=_scale_along(jnp.take(head["kernel"], wm.src, axis=2), 2, out_scale))
    else:
        q = layers[wm.next_layer]
        ax = _in_axis(arch.layers[wm.next_layer])
        layers[wm.next_layer] = dict(q, kernel=_scale_along(jnp.take(q["kernel"], wm.src, axis=ax), ax, out_scale))
    return {"layers": layers, "head": head}


def widen(arch: Arch, params: Params, layer: int, key: PRNGKey, *, factor: float = 2,
          noise: float = 0.0) -> tuple[Arch, Params]:
    """Net2WiderNet: grow a conv or transposed-conv layer to round(filters × factor) filters.

    New filters (kernel slice and bias) are copies of randomly chosen existing ones; the next
    layer with weights (conv, transposed conv or the heads, looking through max-pool/upsample)
    gets the same copies of its incoming weights, each divided by its replication count.

    Without noise the child computes exactly the parent's function, but replicas get identical
    gradients and never diverge. `noise` > 0 breaks the symmetry as in the Net2Net paper: the
    incoming kernel of each *new* filter gets N(0, (noise·σ)²) added, σ the std of the layer's
    kernel, so the function changes by O(noise). (Splitting the outgoing weights unequally keeps
    the function exact but does not break the symmetry under RMSProp, whose per-weight
    normalisation cancels the different gradient scales, so it is not offered.)

    Args:
      arch: parent architecture.
      params: parent params (see gg/nets/arch.py).
      layer: index into `arch.layers` of a conv or conv_transpose layer.
      key: PRNG key (replication map and noise).
      factor: > 1; the child layer has round(filters × factor) filters.
      noise: relative scale of the symmetry-breaking noise (0 = exact).

    Returns:
      (child arch, child params). The child arch has an empty name.
    """
    if not noise >= 0:
        raise GGError(f"noise must be >= 0, got {noise}")
    wm = widen_map(arch, layer, key, factor=factor)
    n = len(wm.src)
    child = _widen_tree(arch, params, wm, np.ones(n, np.float32), 1.0 / wm.counts)
    if noise > 0:
        _, k_noise = jax.random.split(key)
        spec = arch.layers[layer]
        kern = child["layers"][layer]["kernel"]
        ax = _out_axis(spec)
        m = spec.features
        is_new = np.arange(n) >= m
        eps = jax.random.normal(k_noise, kern.shape, kern.dtype) * (noise * jnp.std(params["layers"][layer]["kernel"]))
        kern = kern + _scale_along(eps, ax, is_new.astype(np.float32))
        child["layers"][layer] = dict(child["layers"][layer], kernel=kern)
    return _widened_arch(arch, wm), child


def _identity_layer(spec: Layer) -> Layer:
    return Layer(spec.kind, spec.features, spec.kernel, 1, "SAME", 1)


def deepen(arch: Arch, params: Params, layer: int) -> tuple[Arch, Params]:
    """Net2DeeperNet: insert an identity layer after `layer` (thesis Eq. 3.10).

    The new layer has the same kind (conv -> conv, conv_transpose -> conv_transpose), kernel
    and filters, stride 1, 'SAME' padding, no dilation, ReLU; its kernel is zero except the
    centre tap, which is the identity, and its bias is zero. Since its input is already ReLU'd,
    relu(I·x) = x and the function is preserved exactly. For a stride-1 'SAME' transposed conv
    with `transpose_kernel=True` the kernel is flipped and its in/out axes swapped, which maps
    a centred identity to itself, so it is exact there too.

    Even kernels have no centre tap; they are rejected with GGError (as in the thesis code).

    Args:
      arch: parent architecture.
      params: parent params.
      layer: index into `arch.layers` of a conv or conv_transpose layer with an odd kernel.

    Returns:
      (child arch, child params) with one more layer at index layer + 1; empty name.
    """
    spec = _check_layer(arch, layer)
    if spec.kernel % 2 == 0:
        raise GGError(f"cannot deepen after layer {layer}: kernel {spec.kernel} is even (no centre tap)")
    new = _identity_layer(spec)
    f, k, c = spec.features, spec.kernel, spec.kernel // 2
    dtype = params["layers"][layer]["kernel"].dtype
    kernel = jnp.zeros((k, k, f, f), dtype).at[c, c].set(jnp.eye(f, dtype=dtype))
    layers = list(params["layers"])
    layers.insert(layer + 1, {"kernel": kernel, "bias": jnp.zeros((f,), dtype)})
    child_arch = dataclasses.replace(arch, layers=arch.layers[:layer + 1] + (new,) + arch.layers[layer + 1:], name="")
    return child_arch, {"layers": layers, "head": params["head"]}


def apply_op(arch: Arch, params: Params, op: Op, key: PRNGKey | None = None, *,
             noise: float = 0.0) -> tuple[Arch, Params]:
    """Apply one `Op` (widen needs `key`)."""
    if op.kind == "widen":
        if key is None:
            raise GGError("widen needs a PRNG key")
        return widen(arch, params, op.layer, key, factor=op.factor, noise=noise)
    if op.kind == "deepen":
        return deepen(arch, params, op.layer)
    raise GGError(f"unknown operator kind {op.kind!r}")


def child_arch(arch: Arch, op: Op) -> Arch:
    """The architecture `apply_op` produces, without touching params."""
    spec = _check_layer(arch, op.layer)
    if op.kind == "widen":
        layers = list(arch.layers)
        n = int(round(spec.features * op.factor))
        if n <= spec.features:
            raise GGError(f"widening factor {op.factor} does not add filters to a layer of {spec.features}")
        layers[op.layer] = dataclasses.replace(spec, features=n)
        return dataclasses.replace(arch, layers=tuple(layers), name="")
    if op.kind == "deepen":
        if spec.kernel % 2 == 0:
            raise GGError(f"cannot deepen after layer {op.layer}: kernel {spec.kernel} is even (no centre tap)")
        return dataclasses.replace(arch, layers=arch.layers[:op.layer + 1] + (_identity_layer(spec),)
                                   + arch.layers[op.layer + 1:], name="")
    raise GGError(f"unknown operator kind {op.kind!r}")


def expansion_ops(arch: Arch, *, transpose: bool = False, factor: float = 2) -> list[Op]:
    """The children of a search node: for each expandable layer, widen then deepen (Listing 4.1).

    Expandable: conv layers, plus conv_transpose layers when `transpose`; deepen only where
    the kernel is odd.
    """
    kinds = ("conv", "conv_transpose") if transpose else ("conv",)
    ops = []
    for i, spec in enumerate(arch.layers):
        if spec.kind in kinds:
            ops.append(Op("widen", i, factor))
            if spec.kernel % 2 == 1:
                ops.append(Op("deepen", i, 1))
    return ops


# --- optimizer state -------------------------------------------------------------------------

# Power p of the replication count that divides a widened layer's incoming-weight moment:
# first moments scale like the gradient (1), second moments like its square (2).
_MOMENT_POWER = {"mu": 1, "nu": 2}
_NORMALISERS = ("ScaleByRmsState", "ScaleByRStdDevState", "ScaleByAdamState", "ScaleByBeliefState")


def _map_moment(arch: Arch, tree: Params, op: Op, wm: WidenMap | None, power: int) -> Params:
    if op.kind == "widen":
        n = len(wm.src)
        return _widen_tree(arch, tree, wm, wm.counts ** -float(power), np.ones(n, np.float32))
    spec = arch.layers[op.layer]
    layers = list(tree["layers"])
    ref = tree["layers"][op.layer]["kernel"]
    f, k = spec.features, spec.kernel
    layers.insert(op.layer + 1, {"kernel": jnp.zeros((k, k, f, f), ref.dtype), "bias": jnp.zeros((f,), ref.dtype)})
    return {"layers": layers, "head": tree["head"]}


def map_opt_state(arch: Arch, opt_state: Any, op: Op, key: PRNGKey | None = None) -> Any:
    """Map an optax optimizer state of the parent through the same transform as `apply_op`.

    Every sub-tree of `opt_state` with the params' structure is mapped: `nu` (second moments)
    with incoming weights divided by c², `mu` by c, momentum `trace` by c when it accumulates
    raw gradients and copied when it follows an RMS/Adam normaliser in the chain (optax
    `rmsprop(momentum=...)`), c being the replication count (see the module docstring). Other
    leaves (step counts) are kept. The new filters' noise of `widen(noise>0)` is ignored.

    Args:
      arch: the *parent* architecture.
      opt_state: the parent's optax state (e.g. `optax.rmsprop(1e-3).init(params)` after training).
      op: the operator applied.
      key: the key passed to `widen` (required for widen: it fixes the replication map).

    Returns:
      An optax state with the child's param shapes.
    """
    treedef = jax.tree_util.tree_structure(jax.eval_shape(lambda: init(jax.random.key(0), arch)))
    wm = None
    if op.kind == "widen":
        if key is None:
            raise GGError("mapping optimizer state through widen needs the key given to widen")
        wm = widen_map(arch, op.layer, key, factor=op.factor)
    elif op.kind == "deepen":
        child_arch(arch, op)
    else:
        raise GGError(f"unknown operator kind {op.kind!r}")

    def is_params(x) -> bool:
        return isinstance(x, dict) and jax.tree_util.tree_structure(x) == treedef

    def walk(state, normalised: bool):
        if is_params(state):
            raise GGError("optimizer state holds a params-shaped tree outside a named optax state")
        if hasattr(state, "_fields"):  # an optax NamedTuple state
            out = {}
            for name in state._fields:
                v = getattr(state, name)
                if is_params(v):
                    if name in _MOMENT_POWER:
                        power = _MOMENT_POWER[name]
                    elif name == "trace":
                        power = 0 if normalised else 1
                    else:
                        raise GGError(f"do not know how to map optimizer state field {type(state).__name__}.{name}")
                    out[name] = _map_moment(arch, v, op, wm, power)
                else:
                    out[name] = walk(v, normalised)
            return type(state)(**out)
        if isinstance(state, (tuple, list)):
            # an optax chain: states after a normaliser see normalised updates
            items, seen = [], normalised
            for s in state:
                items.append(walk(s, seen))
                seen = seen or type(s).__name__ in _NORMALISERS
            return type(state)(items)
        return state

    return walk(opt_state, False)


# GG-CNN -> GG-CNN+ (thesis §5.2.1, 1-based layers): deeper(3), deeper(4), wider(3), deeper(3).
PLUS_OPS = (("deepen", 2), ("deepen", 3), ("widen", 2), ("deepen", 2))


def grow_ggcnn_plus(arch: Arch, params: Params, key: PRNGKey) -> tuple[Arch, Params]:
    """GG-CNN+ from a GG-CNN by the thesis's four Net2Net operators (`PLUS_OPS`; exact function, no noise).

    Args:
      arch, params: a GG-CNN (`gg.nets.GGCNN`) and its params.
      key: PRNG key of the widening's unit choice (operator i uses `fold_in(key, i)`).

    Returns:
      (`gg.nets.GGCNN_PLUS`, params) computing the same function as the input.
    """
    from gg.nets import GGCNN_PLUS  # pylint: disable=import-outside-toplevel

    for i, (op, layer) in enumerate(PLUS_OPS):
        if op == "deepen":
            arch, params = deepen(arch, params, layer)
        else:
            arch, params = widen(arch, params, layer, jax.random.fold_in(key, i))
    if (arch.layers, arch.head_kernel) != (GGCNN_PLUS.layers, GGCNN_PLUS.head_kernel):
        raise GGError(f"Net2Net growth of {PLUS_OPS} gave {arch}, not GG-CNN+ (was the input a GG-CNN?)")
    return GGCNN_PLUS, params
