"""`experiments/data_engine.py`'s settings: its presets (the settings themselves are `gg.sim.datagen.EngineConfig`).

    python experiments/data_engine.py --preset full                # CPU, MuJoCo C, every core, resumable
    python experiments/data_engine.py --preset full --backend mjx  # the same records' GPU path
    python experiments/data_engine.py --preset full_seed1          # a second set: data/simgrasp_seed1
"""

from __future__ import annotations

PRESETS = {
    # 900 train-split objects (899 load: object 168 is empty) × 5 scenes × 64 candidates.
    "full": dict(),
    # A second, independent set over the same objects (other resting poses, cameras, candidates and
    # trial keys): training may add its train-split rows (`train_weights --set extra_data=...`).
    "full_seed1": dict(seed=1),
    # A smoke run (CI): 4 objects, 1 scene each, 8 candidates, small images.
    "ci": dict(objects=4, scenes_per_object=1, candidates=8, block=2, image_size=96, fov_y_deg=60.0),
}
