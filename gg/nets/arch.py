"""Architectures as data, and the pure `init` / `apply` over plain param pytrees.

An `Arch` is a tuple of `Layer` specs plus the four linear heads. Params are
`{"layers": [layer_params, ...], "head": {"kernel", "bias"}}` where a conv layer holds
`kernel` (k, k, in, out) and `bias` (out,), a transposed conv holds `kernel`
(k, k, out, in) -- the Keras `Conv2DTranspose` layout -- and parameter-free layers
(max-pool, upsample) hold `{}`. The four heads (quality, cos 2θ, sin 2θ, width) are one
conv with 4 output channels in that order: the same function and parameter count as
four 1-channel convs, in one kernel call.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from typing import Literal

import jax
import jax.numpy as jnp
from jax import lax

from gg.nets.subpixel import conv_transpose_subpixel, fused_last_and_heads
from gg.types import GGError, GraspMaps, Params, PRNGKey

LayerKind = Literal["conv", "conv_transpose", "max_pool", "upsample"]
_DN = ("NHWC", "HWIO", "NHWC")
HEAD_NAMES = ("quality", "cos2", "sin2", "width")


@dataclasses.dataclass(frozen=True)
class Layer:
    """One hidden layer.

    kind: "conv" | "conv_transpose" (both ReLU), "max_pool" (window = stride = `stride`),
        "upsample" (bilinear, factor `stride`).
    features: output channels (ignored by max_pool/upsample, which keep channels).
    kernel, stride, dilation: square sizes in pixels.
    padding: "SAME" (TensorFlow semantics, as Keras) or "VALID".
    """

    kind: LayerKind
    features: int = 0
    kernel: int = 1
    stride: int = 1
    padding: Literal["SAME", "VALID"] = "SAME"
    dilation: int = 1

    @property
    def has_params(self) -> bool:
        return self.kind in ("conv", "conv_transpose")

    def __str__(self) -> str:
        if self.kind == "max_pool":
            return f"P{self.stride}"
        if self.kind == "upsample":
            return f"U{self.stride}"
        tag = "C" if self.kind == "conv" else "T"
        s = f"{tag}{self.kernel}x{self.kernel}x{self.features}"
        if self.stride != 1:
            s += f"s{self.stride}"
        if self.dilation != 1:
            s += f"d{self.dilation}"
        return s


@dataclasses.dataclass(frozen=True)
class Arch:
    """A grasp network: hidden layers then four linear heads of `head_kernel`."""

    layers: tuple[Layer, ...]
    head_kernel: int = 2
    head_padding: Literal["SAME", "VALID"] = "SAME"
    name: str = ""

    def __str__(self) -> str:
        return " ".join(str(l) for l in self.layers)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "Arch":
        """The inverse of `to_dict`: every field it writes is required except `name`.

        Raises:
          GGError: not a dict, missing or unknown keys, or values `check_arch` rejects.
        """
        _check_keys("architecture", d, _ARCH_FIELDS, optional=("name",))
        if not isinstance(d["layers"], (list, tuple)):
            raise GGError(f"architecture 'layers' must be a list of layer dicts, got {type(d['layers']).__name__}")
        layers = tuple(_layer_from_dict(i, l) for i, l in enumerate(d["layers"]))
        arch = Arch(layers=layers, head_kernel=d["head_kernel"], head_padding=d["head_padding"],
                    name=d.get("name", ""))
        check_arch(arch)
        return arch

    @property
    def out_channels(self) -> int:
        """Channels feeding the heads."""
        c = 1
        for l in self.layers:
            if l.has_params:
                c = l.features
        return c


_ARCH_FIELDS = ("layers", "head_kernel", "head_padding", "name")
_LAYER_FIELDS = ("kind", "features", "kernel", "stride", "padding", "dilation")
_KINDS = ("conv", "conv_transpose", "max_pool", "upsample")
_PADDINGS = ("SAME", "VALID")
# Generous caps: past them a layer is a corrupt file or a typo, and would exhaust memory.
_CAPS = {"features": 65536, "kernel": 255, "stride": 64, "dilation": 255}


def _check_keys(what: str, d, fields: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    if not isinstance(d, dict):
        raise GGError(f"{what} must be a dict as Arch.to_dict() writes it, got {type(d).__name__}")
    missing = [k for k in fields if k not in d and k not in optional]
    unknown = sorted(str(k) for k in d if k not in fields)
    if missing or unknown:
        raise GGError(f"{what} dict is incomplete or foreign (missing {missing}, unknown {unknown}); it needs "
                      f"{', '.join(fields)} as Arch.to_dict() writes them: re-save it with "
                      "gg.nets.checkpoint.save_checkpoint")


def _layer_from_dict(i: int, d) -> Layer:
    _check_keys(f"layer {i}", d, _LAYER_FIELDS)
    return Layer(**d)


def _positive_int(where: str, name: str, v, cap: int) -> None:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 1 <= v <= cap:
        raise GGError(f"{where}: {name} must be an integer in [1, {cap}], got {v!r}")


def _check_layer(i: int, l) -> None:
    where = f"layer {i}"
    if not isinstance(l, Layer):
        raise GGError(f"{where} must be a gg.nets.Layer, got {type(l).__name__}")
    if l.kind not in _KINDS:
        raise GGError(f"{where}: unknown kind {l.kind!r}; use one of {', '.join(_KINDS)}")
    if l.padding not in _PADDINGS:
        raise GGError(f"{where}: padding must be 'SAME' or 'VALID', got {l.padding!r}")
    for name in ("kernel", "stride", "dilation"):
        _positive_int(where, name, getattr(l, name), _CAPS[name])
    if l.has_params:
        _positive_int(where, "features", l.features, _CAPS["features"])
    elif isinstance(l.features, bool) or not isinstance(l.features, numbers.Integral):
        raise GGError(f"{where}: features must be an integer, got {l.features!r}")


def check_arch(arch) -> None:
    """Raise GGError naming the first field of `arch` that is not a valid (hashable) architecture.

    Checks: an `Arch` whose layers are a tuple of `Layer`; known kinds and paddings; kernel,
    stride, dilation (and features of conv layers) integers >= 1 under generous caps;
    head_kernel likewise; name a string.
    """
    if not isinstance(arch, Arch):
        raise GGError(f"arch must be a gg.nets.Arch, got {type(arch).__name__}")
    if not isinstance(arch.layers, tuple):
        raise GGError(f"Arch.layers must be a tuple of Layer, got {type(arch.layers).__name__}")
    for i, l in enumerate(arch.layers):
        _check_layer(i, l)
    _positive_int("head", "head_kernel", arch.head_kernel, _CAPS["kernel"])
    if arch.head_padding not in _PADDINGS:
        raise GGError(f"head_padding must be 'SAME' or 'VALID', got {arch.head_padding!r}")
    if not isinstance(arch.name, str):
        raise GGError(f"Arch.name must be a string, got {type(arch.name).__name__}")


def C(features: int, kernel: int, stride: int = 1, dilation: int = 1) -> Layer:
    return Layer("conv", features, kernel, stride, "SAME", dilation)


def T(features: int, kernel: int, stride: int = 1) -> Layer:
    return Layer("conv_transpose", features, kernel, stride, "SAME")


# GG-CNN, RSS 2018 (docs/original_code.md §1.1): Keras 'same' padding throughout, 2×2 linear heads.
GGCNN = Arch((C(32, 9, 3), C(16, 5, 2), C(8, 3, 2), T(8, 3, 2), T(16, 5, 2), T(32, 9, 3)), name="ggcnn")
# GG-CNN+ of the thesis (§5.2.1): deeper(3), deeper(4), wider(3), deeper(3) from GG-CNN.
GGCNN_PLUS = Arch((C(32, 9, 3), C(16, 5, 2), C(16, 3, 2), C(16, 3), C(8, 3), C(8, 3),
                   T(8, 3, 2), T(16, 5, 2), T(32, 9, 3)), name="ggcnn_plus")
# GG-CNN2 (IJRR 2019, dougsm/ggcnn models/ggcnn2.py at HEAD): bilinear-upsampling decoder, 1×1 heads.
GGCNN2 = Arch((C(16, 11), C(16, 5), Layer("max_pool", stride=2), C(16, 5), C(16, 5),
               Layer("max_pool", stride=2), C(32, 5, dilation=2), C(32, 5, dilation=4),
               Layer("upsample", stride=2), C(16, 3), Layer("upsample", stride=2), C(16, 3)),
              head_kernel=1, name="ggcnn2")
# The thesis's "narrow" start point (docs/original_code.md §1.3), GG-CNN strides.
NARROW = Arch((C(8, 9, 3), C(4, 5, 2), C(2, 3, 2), T(2, 3, 2), T(4, 5, 2), T(8, 9, 3)), name="narrow")
# "Shallow": C5x5x4 C3x3x2 T3x3x2 T5x5x4; the thesis does not give strides, we use 2 throughout.
SHALLOW = Arch((C(4, 5, 2), C(2, 3, 2), T(2, 3, 2), T(4, 5, 2)), name="shallow")

# "Big": a GR-ConvNet-size reference (Kumra et al. 2020, ~1.9 M parameters) for comparisons, not
# GR-ConvNet itself: its encoder and decoder shapes (9×9, two stride-2 4×4 convs to 128 channels,
# mirrored transposed convs), its five residual blocks as ten plain 3×3 convs, no batch norm.
BIG = Arch((C(32, 9), C(64, 4, 2), C(128, 4, 2), *(C(128, 3),) * 10, T(64, 4, 2), T(32, 4, 2), T(32, 9)), name="big")

ARCHS = {a.name: a for a in (GGCNN, GGCNN_PLUS, GGCNN2, NARROW, SHALLOW, BIG)}


def get_arch(name: str) -> Arch:
    """Look an architecture up by name (ggcnn, ggcnn_plus, ggcnn2, narrow, shallow, big)."""
    if not isinstance(name, str):
        raise GGError(f"architecture name must be a string (one of {', '.join(ARCHS)}), got {type(name).__name__}")
    try:
        return ARCHS[name]
    except KeyError:
        raise GGError(f"unknown architecture {name!r}; known: {', '.join(ARCHS)}") from None


def _kernel_shapes(arch: Arch, in_channels: int) -> list[tuple[tuple[int, ...], int, int] | None]:
    # (kernel shape, fan_in, fan_out) per layer (None: no params), then the head's.
    shapes, c = [], in_channels
    for l in arch.layers:
        if not l.has_params:
            shapes.append(None)
            continue
        shape = (l.kernel, l.kernel, c, l.features) if l.kind == "conv" else (l.kernel, l.kernel, l.features, c)
        shapes.append((shape, l.kernel * l.kernel * c, l.kernel * l.kernel * l.features))
        c = l.features
    hk = arch.head_kernel
    shapes.append(((hk, hk, c, 4), hk * hk * c, hk * hk))
    return shapes


INIT_SCHEMES = ("glorot", "he")


def init(key: PRNGKey, arch: Arch, in_channels: int = 1, *, scheme: str = "glorot") -> Params:
    """Uniform kernels and zero biases.

    scheme "glorot": Glorot-uniform, limit √(6 / (fan_in + fan_out)) (the Keras defaults of the
    original). "he": He-uniform for the ReLU layers, limit √(6 / fan_in) with fan_in the taps one
    output pixel sees (k²·C for a conv, k²·C / s² for a transposed conv of stride s), so that the
    activations keep their scale through deep stacks (Glorot shrinks them at every ReLU layer, and
    at a strided transposed conv by about s more: a deep stack's output starts orders of magnitude
    below its input's scale); the linear head keeps Glorot.

    All kernels come from one uniform draw (one small compiled op whatever the arch, which
    keeps creating many search candidates cheap), cut and scaled per layer.
    """
    if scheme not in INIT_SCHEMES:
        raise GGError(f"unknown init scheme {scheme!r}; use one of {', '.join(INIT_SCHEMES)}")
    shapes = _kernel_shapes(arch, in_channels)
    sizes = [math.prod(s[0]) if s else 0 for s in shapes]
    u = jax.random.uniform(key, (sum(sizes),), jnp.float32, -1.0, 1.0)
    kernels, offset = [], 0
    for s, n, layer in zip(shapes, sizes, (*arch.layers, None)):
        if s is None:
            kernels.append(None)
            continue
        shape, fan_in, fan_out = s
        if scheme == "he" and layer is not None:
            taps = fan_in / (layer.stride ** 2 if layer.kind == "conv_transpose" else 1)
            limit = math.sqrt(6.0 / taps)
        else:
            limit = math.sqrt(6.0 / (fan_in + fan_out))
        kernels.append(u[offset:offset + n].reshape(shape) * limit)
        offset += n
    layers = [{} if k is None else {"kernel": k, "bias": jnp.zeros((k.shape[-1] if l.kind == "conv" else k.shape[2],),
                                                                      jnp.float32)}
              for k, l in zip(kernels[:-1], arch.layers)]
    return {"layers": layers, "head": {"kernel": kernels[-1], "bias": jnp.zeros((4,), jnp.float32)}}


def count_params(params: Params) -> int:
    """Total number of scalars in a param pytree."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))


def layer_forward(layer: Layer, p: dict, x: jax.Array, *, subpixel: bool = True) -> jax.Array:
    """One hidden layer on x (B, H, W, C) float32, with its ReLU.

    subpixel: evaluate strided transposed convs as sub-pixel convs (`gg.nets.subpixel`;
        same numbers, ~9× fewer multiply-adds than XLA's zero-dilated `lax.conv_transpose`).
    """
    s = (layer.stride, layer.stride)
    if layer.kind == "conv_transpose" and layer.stride > 1 and subpixel:
        return jax.nn.relu(conv_transpose_subpixel(x, p["kernel"], layer.stride, layer.padding) + p["bias"])
    if layer.kind == "conv":
        y = lax.conv_general_dilated(x, p["kernel"], s, layer.padding,
                                     rhs_dilation=(layer.dilation, layer.dilation), dimension_numbers=_DN)
        return jax.nn.relu(y + p["bias"])
    if layer.kind == "conv_transpose":
        y = lax.conv_transpose(x, p["kernel"], s, layer.padding, dimension_numbers=_DN, transpose_kernel=True)
        return jax.nn.relu(y + p["bias"])
    if layer.kind == "max_pool":
        return lax.reduce_window(x, -jnp.inf, lax.max, (1, *s, 1), (1, *s, 1), "VALID")
    if layer.kind == "upsample":
        b, h, w, c = x.shape
        return jax.image.resize(x, (b, h * layer.stride, w * layer.stride, c), "bilinear")
    raise GGError(f"unknown layer kind {layer.kind!r}")


def features(arch: Arch, params: Params, x: jax.Array, *, subpixel: bool = True) -> jax.Array:
    """Hidden activations feeding the heads, (B, H', W', C)."""
    for layer, p in zip(arch.layers, params["layers"]):
        x = layer_forward(layer, p, x, subpixel=subpixel)
    return x


def heads(arch: Arch, head: dict, h: jax.Array) -> GraspMaps:
    y = lax.conv_general_dilated(h, head["kernel"], (1, 1), arch.head_padding, dimension_numbers=_DN)
    y = y + head["bias"]
    return GraspMaps(*(y[..., i] for i in range(4)))


def apply(arch: Arch, params: Params, x: jax.Array, *, subpixel: bool = True) -> GraspMaps:
    """Run the network.

    Args:
      arch: the architecture.
      params: its param pytree (from `init`, `load_keras` or a checkpoint).
      x: (B, H, W, 1) float32, the preprocessed network input (metres, mean-subtracted).
      subpixel: the fast evaluation of strided transposed convs (default); False runs plain
        `lax.conv_transpose` (the reference form; same outputs to float rounding).

    Returns:
      GraspMaps with each field (B, H, W) for the usual 'SAME' archs.
    """
    if x.ndim != 4:
        raise GGError(f"network input must be (B, H, W, C), got shape {tuple(x.shape)}")
    layers, last = arch.layers, (arch.layers[-1] if arch.layers else None)
    # Heads before the last strided transposed conv's interleave when that moves fewer channels.
    fuse = (subpixel and last is not None and last.kind == "conv_transpose" and last.stride > 1
            and 4 * arch.head_kernel ** 2 < last.features)
    if not fuse:
        return heads(arch, params["head"], features(arch, params, x, subpixel=subpixel))
    for layer, p in zip(layers[:-1], params["layers"][:-1]):
        x = layer_forward(layer, p, x)
    p = params["layers"][-1]
    return fused_last_and_heads(p["kernel"], p["bias"], last.stride, last.padding, params["head"],
                                arch.head_kernel, arch.head_padding, x)


@functools.lru_cache(maxsize=128)
def _template(arch: Arch, in_channels: int):
    """The ShapeDtypeStruct tree `init(key, arch, in_channels)` gives, and its leaf count."""
    want = jax.eval_shape(lambda: init(jax.random.key(0), arch, in_channels))
    return want, len(jax.tree_util.tree_leaves(want))


def _leaf_problem(x, shape: tuple[int, ...]) -> str | None:
    """Why x cannot be a kernel / bias of `shape` (None when it can)."""
    dtype = getattr(x, "dtype", None)
    got = tuple(getattr(x, "shape", ())) if dtype is not None else None
    if got != shape:
        return f"has shape {got}, expected {shape}" if dtype is not None else \
            f"is a {type(x).__name__}, expected a float array of shape {shape}"
    try:
        floating = jnp.issubdtype(dtype, jnp.floating)
    except TypeError:
        floating = False
    return None if floating else f"has dtype {dtype}, expected a float array"


def check_params(arch: Arch, params: Params, in_channels: int = 1) -> None:
    """Raise GGError naming the first layer whose params do not fit `arch` (or a bad `arch` itself).

    params must be `{"layers": [dict per layer], "head": {"kernel", "bias"}}` of float arrays
    with the shapes `init(key, arch, in_channels)` gives, and nothing else holding arrays.
    """
    check_arch(arch)
    if (not isinstance(params, dict) or not isinstance(params.get("layers"), (list, tuple))
            or not isinstance(params.get("head"), dict)):
        raise GGError(f"params must be a gg param pytree {{'layers': [...], 'head': {{...}}}}, got "
                      f"{type(params).__name__}; build it with gg.nets.init or load it with gg.nets.checkpoint")
    want, n_leaves = _template(arch, in_channels)
    if len(params["layers"]) != len(arch.layers):
        raise GGError(f"params have {len(params['layers'])} layers, arch {arch.name or arch} has "
                      f"{len(arch.layers)}; load the weights saved with this architecture")
    for i, (w, g) in enumerate(zip(want["layers"] + [want["head"]], list(params["layers"]) + [params["head"]])):
        where = "head" if i == len(arch.layers) else f"layer {i}"
        if not isinstance(g, dict):
            raise GGError(f"weights do not match the architecture: {where} params must be a dict, got "
                          f"{type(g).__name__}")
        for name in w:
            problem = _leaf_problem(g[name], tuple(w[name].shape)) if name in g else "is missing"
            if problem:
                raise GGError(f"weights do not match the architecture: {where} {name} {problem}")
    if len(jax.tree_util.tree_leaves(params)) != n_leaves:
        raise GGError("params hold entries besides each layer's kernel and bias; pass only the param pytree "
                      "(gg.nets.init or gg.nets.checkpoint.load_checkpoint(...).params)")
