"""Import of Keras HDF5 GG-CNN models (RSS 2018 and the thesis's Keras `Network`) with h5py only."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np

from gg.nets.arch import ARCHS, Arch, Layer
from gg.types import GGError, Params

_KIND = {"Conv2D": "conv", "Conv2DTranspose": "conv_transpose"}


def _weights(group: h5py.Group, name: str) -> tuple[np.ndarray, np.ndarray]:
    g = group[name]
    g = g[name] if name in g else g  # Keras 2 nests layer/layer/kernel:0
    arrays = {k.split(":")[0]: np.asarray(g[k]) for k in g.keys()}
    if "kernel" not in arrays or "bias" not in arrays:
        raise GGError(f"Keras layer {name!r} has no kernel/bias weights")
    return arrays["kernel"].astype(np.float32), arrays["bias"].astype(np.float32)


def load_keras(path: str | Path) -> tuple[Arch, Params]:
    """Read a Keras 2 HDF5 GG-CNN (e.g. the published `ggcnn_rss_epoch29.hdf5`).

    The model must be a chain of Conv2D / Conv2DTranspose layers (ReLU) from one
    1-channel input, ending in four 1-filter linear Conv2D heads that are the model's
    outputs in the order quality, cos 2θ, sin 2θ, width.

    Returns:
      (arch, params), ready for `gg.nets.apply`.
    """
    path = Path(path)
    if not path.is_file():
        raise GGError(f"Keras weights file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise GGError(f"cannot read {path} as HDF5: {e}") from None
    with f:
        if "model_config" not in f.attrs or "model_weights" not in f:
            raise GGError(f"{path} is not a full Keras model file (no model_config / model_weights)")
        cfg = json.loads(f.attrs["model_config"])["config"]
        by_name = {l["config"]["name"]: l for l in cfg["layers"]}
        outputs = [o[0] for o in cfg["output_layers"]]
        if len(outputs) != 4:
            raise GGError(f"expected 4 output heads, {path} has {len(outputs)}: {outputs}")
        feed = {by_name[o]["inbound_nodes"][0][0][0] for o in outputs}
        if len(feed) != 1:
            raise GGError(f"the four heads must share one input layer, got {sorted(feed)}")
        # Walk back from the heads' input to the model input.
        chain, name = [], feed.pop()
        while by_name[name]["class_name"] != "InputLayer":
            chain.append(name)
            name = by_name[name]["inbound_nodes"][0][0][0]
        chain.reverse()

        layers, params = [], []
        for name in chain:
            l = by_name[name]
            c = l["config"]
            if l["class_name"] not in _KIND:
                raise GGError(f"unsupported Keras layer {name!r} of class {l['class_name']}")
            if c.get("activation") != "relu":
                raise GGError(f"layer {name!r}: only ReLU hidden layers are supported, got {c.get('activation')}")
            k, s, d = c["kernel_size"][0], c["strides"][0], c.get("dilation_rate", [1])[0]
            layers.append(Layer(_KIND[l["class_name"]], int(c["filters"]), int(k), int(s),
                                c["padding"].upper(), int(d)))
            kernel, bias = _weights(f["model_weights"], name)
            params.append({"kernel": jnp.asarray(kernel), "bias": jnp.asarray(bias)})

        head_cfg = by_name[outputs[0]]["config"]
        hk = [_weights(f["model_weights"], o) for o in outputs]
        head = {"kernel": jnp.asarray(np.concatenate([k for k, _ in hk], axis=-1)),
                "bias": jnp.asarray(np.concatenate([b for _, b in hk]))}
    arch = Arch(tuple(layers), head_kernel=int(head_cfg["kernel_size"][0]),
                head_padding=head_cfg["padding"].upper(), name=path.stem)
    known = {dataclasses.replace(a, name=""): a for a in ARCHS.values()}
    arch = known.get(dataclasses.replace(arch, name=""), arch)
    return arch, {"layers": params, "head": head}
