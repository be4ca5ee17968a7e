"""gg: grasp detection from depth images in JAX.

Subpackages: `gg.nets` (GG-CNN family, training, weight import), `gg.data` (rectangles, IoU,
datasets), `gg.ortho` (orthographic 6-DoF pipeline), `gg.search` (Net2Net, beam search),
`gg.pipelines` (depth -> world grasp -> simulated verdict), `gg.sim` (MuJoCo/MJX grasp benchmark).

Every public name is imported on first use (PEP 562): `import gg` loads neither jax nor flax,
so the `gg` command starts fast; `gg.predict_grasp`, `gg.nets`, ... import their module when
first touched.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# name -> (module, attribute); attribute None: the module itself.
_LAZY: dict[str, tuple[str, str | None]] = {
    "GGError": ("gg.types", "GGError"),
    "GraspMaps": ("gg.types", "GraspMaps"),
    "Grasp6D": ("gg.types", "Grasp6D"),
    "PixelGrasps": ("gg.types", "PixelGrasps"),
    "Intrinsics": ("gg.geometry", "Intrinsics"),
    "find_grasps": ("gg.nets.postprocess", "find_grasps"),
    "predict_grasp": ("gg.nets.postprocess", "predict_grasp"),
    "predict_maps": ("gg.nets.postprocess", "predict_maps"),
    # the modules themselves, each gg.<name> (there is no gg.checkpoint: it is gg.nets.checkpoint)
    **{name: (f"gg.{name}", None) for name in (
        "cli", "data", "demo", "geometry", "nets", "ortho", "parallel", "pipelines", "provenance",
        "search", "sim", "stats", "types")},
}

# `from gg import *` names; the subpackages (gg.pipelines, gg.sim, ...) load on attribute access only.
__all__ = ["GGError", "Grasp6D", "GraspMaps", "PixelGrasps", "Intrinsics", "find_grasps", "nets", "predict_grasp",
           "predict_maps"]


def __getattr__(name: str):
    """Import a public name's module on first access and cache the value in this module."""
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'gg' has no attribute {name!r}") from None
    value = importlib.import_module(module)
    if attr is not None:
        value = getattr(value, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


if TYPE_CHECKING:  # static analysers and IDEs see the eager names
    from gg import nets, pipelines
    from gg.geometry import Intrinsics
    from gg.nets.postprocess import find_grasps, predict_grasp, predict_maps
    from gg.types import GGError, Grasp6D, GraspMaps, PixelGrasps
