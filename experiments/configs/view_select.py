"""`experiments/view_select.py`'s settings: its `Config` and `PRESETS`.

    python experiments/view_select.py --preset val    # validation objects: choose the free settings
    python experiments/view_select.py --preset full   # test objects, run once after val
    python experiments/view_select.py --preset ci     # a smoke run
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """The view-selection run. Command: `python experiments/view_select.py --preset full`.

    split: "test" (test-split objects) or "val" (validation objects of the train split); the
      scenes are settled here. objects, scenes_per_object: how many.
    top_margin: the quality+margin selector's margin (chosen on the val preset).
    top_margins: margins the report evaluates (the val run's choice is the best of these).
    selector_train: a val run's verdicts.npz the learned selector trains on ("" = none).
    chunk: scenes per cached cell (the resume unit).
    """

    split: str = "test"
    objects: int = 40
    scenes_per_object: int = 4
    elevations: tuple[float, ...] = (30.0, 45.0, 60.0, 90.0)
    models: tuple[str, ...] = ("ggcnn_plus", "ggcnn")
    distance_m: float = 1.5
    fov_y_deg: float = 40.0
    size: int = 500
    k: int = 5
    padding: int = 125  # orthographic views: px of 300 each side of the object, chosen on validation objects
    # by experiments/offnadir.py --split val (results/offnadir_padding_val; the thesis used 80)
    threshold: float = 0.2
    top_margin: float = 0.0
    top_margins: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)
    selector_train: str = "results/view_select/val/verdicts.npz"
    chunk: int = 25
    scenes_limit: int = 0  # report the first chunks covering this many scenes only (0: all)
    size_note: str = ""  # why the preset is smaller than the 1,000 trials a cell
    ortho_batch: int = 8
    seed: int = 0
    backend: str = "c"
    weights_dir: str = ""
    rss_weights: str = ""
    out: str = "results/view_select"


PRESETS = {
    # top_margin: the best of top_margins on the val preset (results/view_select/val); full: 1,000 scenes a cell
    "full": dict(top_margin=0.0, objects=100, scenes_per_object=10),
    "val": dict(split="val", objects=40, scenes_per_object=1, chunk=20, selector_train="",
                out="results/view_select/val"),
    "ci": dict(objects=2, scenes_per_object=1, elevations=(45.0,), models=("ggcnn",), chunk=1, ortho_batch=2,
               top_margins=(0.0, 0.1), selector_train="", out="runs/view_select_ci"),
}
