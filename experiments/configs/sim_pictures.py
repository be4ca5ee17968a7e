"""`experiments/sim_pictures.py`'s settings: its `Config`.

    MUJOCO_GL=egl python experiments/sim_pictures.py --objects 13,17,8 --out results/sim_pictures
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class Config:
    """Settings (see the module docstring for the command)."""

    objects: str = "13,17,8"
    scenes_per_object: int = 2
    depth_size: int = 160
    depth_backend: str = "mujoco"  # "jax" on a GPU
    frame_height: int = 240
    frame_width: int = 320
    gif_frames: int = 40
    seed: int = 0
    out: str = "results/sim_pictures"
