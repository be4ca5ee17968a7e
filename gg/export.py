"""ONNX export of gg grasp networks (`gg export onnx`), through jax2onnx (the `gg[onnx]` extra).

The graph is the network: input `net_input` (B, H, W, 1) float32, the preprocessed depth (holes
filled, clip(d - mean(d), -1, 1): `gg.nets.postprocess.preprocess_depth`); outputs `quality`,
`cos2`, `sin2`, `width` (B, H, W) float32, the raw maps of `gg.nets.apply`. B is dynamic
(`batch=None`) or fixed; H and W are fixed at export, because jax2onnx cannot lower the strided
convolutions' output sizes for a symbolic H or W.

The post-processing (hole filling, smoothing, peaks) is not in the graph: with jax2onnx 0.17 the
Gaussian smoothing's edge-mode `jnp.pad` exports as a Concat whose declared shape disagrees with
its inputs (onnxruntime refuses to load it), and the hole filling's `lax.fori_loop`, whose body
closes over the hole mask, does not lower at all. Run it on the outputs with
`gg.nets.postprocess.smooth_maps` and `grasps_from_maps` (`postprocess_outputs`).

Transposed convolutions are exported in their plain `lax.conv_transpose` form
(`apply(..., subpixel=False)`): the sub-pixel form's `lax.pad` has no jax2onnx lowering for a
symbolic batch. Both forms give the same numbers to float rounding.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gg.io import write_bytes_atomic
from gg.types import GGError

ONNX_EXTRA = "pip install 'gg[onnx]' (jax2onnx, onnx, onnxruntime)"
NET_OUTPUTS = ("quality", "cos2", "sin2", "width")
PARITY_TOL = 1e-4


def _need(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise GGError(f"ONNX export needs {module} ({e}); {ONNX_EXTRA}") from None


def net_fn(arch, params):
    """The exported function: (B, H, W, 1) network input -> the four raw maps (B, H, W)."""
    from gg.nets.arch import apply

    return lambda x: tuple(apply(arch, params, x, subpixel=False))


def export_onnx(arch, params, path: str | Path, *, height: int = 300, width: int = 300, batch: int | None = None,
                opset: int = 17) -> Path:
    """Write an ONNX model of a gg network (module docstring: inputs, outputs, what is left out).

    Args:
      arch, params: the network. path: the .onnx file to write (atomically).
      height, width: input size, pixels (multiples of the network's stride, 12 for GG-CNN).
      batch: the batch size; None makes it dynamic. opset: ONNX opset.

    Returns:
      `path`.

    Raises:
      GGError: the `gg[onnx]` extra is missing, or jax2onnx cannot export the network.
    """
    to_onnx = _need("jax2onnx").to_onnx
    shapes = [("B" if batch is None else int(batch), int(height), int(width), 1)]
    try:
        model = to_onnx(net_fn(arch, params), shapes, model_name=f"gg_{arch.name or 'net'}", opset=opset,
                        input_names=["net_input"], output_names=list(NET_OUTPUTS))
    except Exception as e:  # jax2onnx raises many types for unsupported primitives or shapes
        detail = " ".join(str(e).split())[:300]
        raise GGError(f"jax2onnx could not export the network: {type(e).__name__}: {detail}") from None
    path = Path(path)
    write_bytes_atomic(path, model.SerializeToString())  # a unique temporary file, then os.replace
    return path


def sample_input(height: int, width: int, batch: int = 2) -> np.ndarray:
    """A deterministic (B, H, W, 1) network input: a 0.6 m table with a 5 cm box and 1 mm noise,
    preprocessed as `preprocess_depth` does (no holes)."""
    rng = np.random.default_rng(0)
    d = np.full((batch, height, width), 0.6, np.float32) + rng.normal(0, 1e-3, (batch, height, width)).astype(
        np.float32)
    for i in range(batch):
        r, c = height // 3 + 7 * i, width // 3 + 5 * i
        d[i, r:r + height // 4, c:c + width // 8] -= 0.05
    return np.clip(d - d.mean(axis=(1, 2), keepdims=True), -1.0, 1.0)[..., None]


@functools.lru_cache(maxsize=8)
def _session(path: str, mtime: float):
    ort = _need("onnxruntime")
    return ort.InferenceSession(path, providers=["CPUExecutionProvider"])


def run_onnx(path: str | Path, x: np.ndarray) -> list[np.ndarray]:
    """Run an exported model on the CPU with onnxruntime: (B, H, W, 1) -> the four maps (B, H, W)."""
    path = Path(path)
    s = _session(str(path.resolve()), path.stat().st_mtime)
    return s.run(None, {s.get_inputs()[0].name: np.asarray(x, np.float32)})


def parity(arch, params, path: str | Path, x: np.ndarray) -> float:
    """Max |onnxruntime - JAX| over the four maps for the network input `x` (B, H, W, 1)."""
    ref = [np.asarray(a) for a in jax.jit(net_fn(arch, params))(jnp.asarray(x, jnp.float32))]
    out = run_onnx(path, x)
    if [o.shape for o in out] != [r.shape for r in ref]:
        return float("inf")
    return max(float(np.max(np.abs(o.astype(np.float64) - r))) for o, r in zip(out, ref))


def postprocess_outputs(outputs, *, k: int = 1):
    """`gg.types.PixelGrasps` with (B, k) fields from the exported model's four (B, H, W) outputs:
    `gg.nets.postprocess.smooth_maps` and `grasps_from_maps` with their defaults (those of
    `predict_grasp`)."""
    from gg.nets.postprocess import grasps_from_maps, smooth_maps
    from gg.types import GraspMaps

    maps = GraspMaps(*(jnp.asarray(o, jnp.float32) for o in outputs))
    return jax.vmap(lambda m: grasps_from_maps(smooth_maps(m), k=k))(maps)
