"""Weights from a file: a gg `.msgpack` checkpoint or a Keras GG-CNN `.hdf5`/`.h5` model."""

from __future__ import annotations

import os
from pathlib import Path

from gg.nets.arch import Arch, get_arch
from gg.nets.checkpoint import load_checkpoint
from gg.nets.ensemble import check_network
from gg.nets.keras_import import load_keras
from gg.nets.pretrained import PRETRAINED
from gg.types import GGError, Params


RSS_FILE = "ggcnn_rss_epoch29.hdf5"  # the published GG-CNN (RSS 2018, Cornell; BSD licence)


def shared_dir() -> Path:
    """The folder of the shared reference files (the published weights are in its `weights/`):
    `$GG_SHARED` when set, else `shared/` beside the checkout that holds this package."""
    env = os.environ.get("GG_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"


def rss_weights_path(path: str | Path = "") -> Path:
    """The published RSS 2018 GG-CNN's Keras file: `path` when given, else `shared_dir()/weights/RSS_FILE`."""
    return Path(path) if str(path) else shared_dir() / "weights" / RSS_FILE


def load_keras_weights(path: str | Path) -> tuple[Arch, Params]:
    """(arch, params) of a Keras GG-CNN model file; GGError when it is not a GG-CNN chain."""
    try:
        return load_keras(path)
    except (KeyError, IndexError, TypeError) as e:  # an HDF5 file whose model config is not a GG-CNN chain
        raise GGError(f"{path} is not a Keras GG-CNN model file ({type(e).__name__}: {e})") from None


def load_weights(path: str | Path, arch_name: str | None = None) -> tuple[Arch, Params]:
    """(arch, params) from a gg `.msgpack` checkpoint or a Keras `.hdf5`/`.h5` file.

    Raises GGError when the file is missing or unreadable, or when `arch_name` is given and
    the weights do not fit that architecture.
    """
    path = Path(path)
    if not path.is_file():
        raise GGError(f"weights file not found: {path} (or give a packaged model name: {', '.join(PRETRAINED)})")
    suffix = path.suffix.lower()
    if suffix == ".msgpack":
        arch, params = load_checkpoint(path)[:2]
    elif suffix in (".hdf5", ".h5"):
        arch, params = load_keras_weights(path)
    else:
        raise GGError(f"{path}: unknown weights format {suffix!r}; give a gg checkpoint (.msgpack), a Keras GG-CNN "
                      f"(.hdf5/.h5) or a packaged model name ({', '.join(PRETRAINED)})")
    if arch_name is not None:
        want = get_arch(arch_name)
        check_network(want, params)
        if (want.layers, want.head_kernel, want.head_padding) != (arch.layers, arch.head_kernel, arch.head_padding):
            raise GGError(f"weights in {path} are for architecture {arch}, not {want.name} ({want})")
        arch = want
    return arch, params


def load_model(name: str, *, weights_dir: str | Path = "", rss_path: str | Path = "") -> tuple[Arch, Params]:
    """(arch, params) of a model row of the experiments.

    "rss": the published Keras GG-CNN at `rss_weights_path(rss_path)`; any other name:
    `<weights_dir>/<name>.msgpack` when `weights_dir` is given, else the packaged weights
    (`gg.nets.load_pretrained(name)`).
    """
    from gg.nets.pretrained import load_pretrained  # pylint: disable=import-outside-toplevel

    if name == "rss":
        path = rss_weights_path(rss_path)
        if not path.is_file():
            raise GGError(f"the RSS weights are not at {path}; put ../shared/weights next to the repo, set "
                          "GG_SHARED, give --rss-weights, or leave 'rss' out of the models")
        return load_keras(path)
    if weights_dir:
        ck = load_checkpoint(Path(weights_dir) / f"{name}.msgpack")
        return ck.arch, ck.params
    return load_pretrained(name)
