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


def validated_settings(path: str | Path, params_of: dict[str, Params]) -> dict[str, InferenceSettings]:
    """Each network's `InferenceSettings` as chosen on validation objects by
    `experiments/scale_select.py` (the "best" entry of its JSON at `path`), for these params.

    Args:
      path: a scale_select JSON. params_of: {model name: its params}.

    Raises:
      GGError: the file is missing or unreadable, a network has no entry, or its entry was
        chosen for other params (`gg.rundir.tree_digest` differs).
    """
    import json  # pylint: disable=import-outside-toplevel

    from gg.rundir import tree_digest  # pylint: disable=import-outside-toplevel

    path = Path(path)
    try:
        best = json.loads(path.read_text()).get("best", {})
    except FileNotFoundError:
        raise GGError(f"{path} is missing: run experiments/scale_select.py --preset full first") from None
    except (OSError, ValueError, AttributeError) as e:
        raise GGError(f"{path} is not a scale_select JSON ({type(e).__name__}: {e})") from None
    out = {}
    for name, params in sorted(params_of.items()):
        if name not in best:
            raise GGError(f"{path} has no settings for {name}; rerun scale_select with it")
        if not isinstance(best[name], dict) or best[name].get("params") != tree_digest(params):
            raise GGError(f"{path} chose the settings of {name} for other weights; rerun scale_select on these")
        try:
            b = best[name]
            out[name] = InferenceSettings(scale_reference_m=float(b["reference_m"]) if b["reference_m"] else None,
                                          threshold=float(b["threshold"]), tta=bool(b["tta"]))
        except (KeyError, TypeError, ValueError) as e:
            raise GGError(f"{path}: the entry of {name} is incomplete ({type(e).__name__}: {e})") from None
    return out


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
    return checkpoint_settings(str(pretrained_path(name)))


@functools.lru_cache(maxsize=8)
def checkpoint_settings(path: str) -> InferenceSettings:
    """The `InferenceSettings` stored in the gg checkpoint at `path` (meta key "inference");
    `predict_grasp`'s defaults if none are stored."""
    got = (load_checkpoint(path).meta or {}).get("inference") or {}
    return InferenceSettings(**{k: got[k] for k in InferenceSettings._fields if k in got})
