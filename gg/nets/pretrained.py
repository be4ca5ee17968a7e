"""The default weights shipped with gg: GG-CNN and GG-CNN+ trained on sim-validated grasps.

They are package data (`gg/weights/<name>.msgpack`, weights-only gg checkpoints) made by
`experiments/train_weights.py`; `gg/weights/MODEL_CARD.md` records their data, training and
simulated success.
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path
from typing import NamedTuple

from gg.nets.arch import Arch
from gg.nets.checkpoint import load_checkpoint
from gg.types import GGError, Params

PRETRAINED = ("ggcnn", "ggcnn_plus")


class InferenceSettings(NamedTuple):
    """How a shipped network is meant to be run, as chosen on validation objects.

    scale_reference_m: run top-down on images resampled by camera distance / this (`gg.nets.scale`);
      None: as they are. threshold: `predict_grasp`'s quality threshold. tta: its eight-fold
      test-time augmentation (`gg.nets.tta`).
    """

    scale_reference_m: float | None = None
    threshold: float = 0.2
    tta: bool = False


def pretrained_path(name: str = "ggcnn_plus") -> Path:
    """The packaged checkpoint file of `name` (it may not exist; `load_pretrained` checks).

    Raises:
      GGError: `name` is not one of `PRETRAINED`.
    """
    if name not in PRETRAINED:
        raise GGError(f"unknown pretrained model {name!r}; known: {', '.join(PRETRAINED)}")
    return Path(str(resources.files("gg") / "weights" / f"{name}.msgpack"))


@functools.lru_cache(maxsize=len(PRETRAINED))
def _load(path: str) -> tuple[Arch, Params]:
    ck = load_checkpoint(path)
    return ck.arch, ck.params


def load_pretrained(name: str = "ggcnn_plus") -> tuple[Arch, Params]:
    """(arch, params) of a default model shipped with gg.

    Args:
      name: "ggcnn" or "ggcnn_plus" (GG-CNN+, the thesis's searched network).

    Returns:
      (arch, params): the architecture value and its param pytree, ready for `gg.predict_grasp`
      or `gg.ortho.predict_grasp_6dof`. Read once per process (cached); do not mutate.

    Raises:
      GGError: unknown name, or the weights file is not in this installation (see
        `experiments/train_weights.py --ship` to make it).
    """
    path = pretrained_path(name)
    if not path.is_file():
        raise GGError(f"pretrained weights {name!r} are not installed ({path} missing); make them with "
                      f"`python experiments/train_weights.py --preset cpu --ship` or pass your own weights file")
    return _load(str(path))


def inference_settings(name: str = "ggcnn_plus") -> InferenceSettings:
    """The `InferenceSettings` stored with the shipped weights of `name` (meta key "inference",
    written by `experiments/scale_select.py --ship`); `predict_grasp`'s defaults if none are stored.

    Raises:
      GGError: as `load_pretrained`.
    """
    load_pretrained(name)  # the file exists
    return _settings(str(pretrained_path(name)))


@functools.lru_cache(maxsize=len(PRETRAINED))
def _settings(path: str) -> InferenceSettings:
    got = (load_checkpoint(path).meta or {}).get("inference") or {}
    return InferenceSettings(**{k: got[k] for k in InferenceSettings._fields if k in got})
