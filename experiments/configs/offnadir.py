"""`experiments/offnadir.py`'s settings: its `Config`, `PRESETS` and the model and pipeline names.

    python experiments/offnadir.py --backend c --out results/offnadir_1000    # MuJoCo C, every core
    python experiments/offnadir.py --backend mjx --out results/offnadir_1000  # MJX on a GPU
    python experiments/offnadir.py --preset ablation_collision               # one ablation (see ABLATIONS)
"""

from __future__ import annotations

import dataclasses
import json


MODELS = ("ggcnn", "ggcnn_plus", "rss", "analytic")  # analytic: the non-learned baseline (no weights)
PIPELINES = ("straight_in", "ortho", "top_down")


@dataclasses.dataclass(frozen=True)
class Config:
    """Settings of the off-nadir table. The defaults are the full table (1,000 trials a
    cell, 30/45/60/90°, GG-CNN, GG-CNN+ and the RSS weights, every pipeline):

        python experiments/offnadir.py --backend c --out results/offnadir_1000    # MuJoCo C, every core
        python experiments/offnadir.py --backend mjx --out results/offnadir_1000  # MJX on a GPU

    Weights: `gg.nets.load_pretrained(model)` for ggcnn and ggcnn_plus, and the published Keras
    file in ../shared/weights for rss, unless --weights-ggcnn / --weights-ggcnn-plus /
    --weights-rss give a Keras .hdf5 or a gg .msgpack checkpoint. "analytic" has none: the
    antipodal sampler's candidates picked by the analytic score (`gg.sim.baselines`), on the
    image itself for the planar pipelines (straight-in: executed along the optical axis) and on
    the orthographic top view for "ortho" (`gg.pipelines.ortho_analytic_grasps`).
    """

    objects: int = 100  # first N objects of the split
    split: str = "test"  # "test" (random_urdfs folders ending in 0) or "val" (ending in 5: choose settings there)
    scenes_per_object: int = 10
    elevations: tuple[float, ...] = (30.0, 45.0, 60.0, 90.0)  # degrees above the ground
    models: tuple[str, ...] = MODELS
    pipelines: tuple[str, ...] = PIPELINES  # top_down runs only at 90°
    backend: str = "auto"  # trials: "c" (MuJoCo C), "mjx", or "auto" (mjx on a GPU, else c)
    weights_ggcnn: str = ""
    weights_ggcnn_plus: str = ""
    weights_rss: str = ""  # "" = ../shared/weights/ggcnn_rss_epoch29.hdf5 (the published GG-CNN)
    out: str = "results/offnadir"  # writes <out>.md/.json/.png and <out>_work/
    seed: int = 0
    distance_m: float = 1.5  # camera to object (thesis)
    fov_y_deg: float = 40.0
    size_planar: int = 300  # straight-in and top-down images (thesis)
    size_ortho: int = 500  # orthographic pipeline input (thesis)
    k: int = 5  # peaks tried per scene (thesis n_attempts)
    candidates: int = 64  # the analytic baseline's antipodal candidates per scene (gg.sim.baselines)
    threshold: float = 0.2  # peak quality threshold (both pipelines)
    clearance_check: bool = False  # planar pipelines: skip peaks whose gripper hits the table
    min_height_mm: float = 0.0  # planar pipelines: > 0 skips peaks whose grasp point is lower above the table
    # (gg.pipelines.planar_grasps min_height_m: a peak on the bare table); 0 keeps every peak
    view: str = "entropy"  # orthographic view selection
    padding: int = 120  # orthographic views: px of 300 on each side of the object (chosen on validation objects:
    # results/padding_val, docs/results.md §2d; the thesis evaluation used 80, too large for the shipped weights)
    net_batch: int = 32  # images per predict_grasp call
    ortho_batch: int = 8  # scenes per predict_grasp_6dof_batch call
    trial_chunk: int = 100  # scenes of a row per run_trials call and per stored verdict file (resume unit)
    mjx_max_batch: int = 0  # run_trials(max_batch=...) for mjx (0: whole buckets)
    # planar rows (straight-in, top-down): "" = predict_grasp's defaults (threshold above); a scale_select JSON
    # (e.g. results/scale/scale_select.json) = each network's settings chosen on validation objects: the image
    # resampled by distance_m / its reference distance, its threshold and TTA (refused if chosen for other weights)
    inference_from: str = ""
    # orthographic rows: a JSON object of `gg.ortho.OrthoSettings` fields to override (ablations), e.g.
    # '{"collision": "endpoints"}' or '{"roi": [-2, 2, -2, 2, -0.01, 2]}'; "" = the defaults
    ortho: str = ""


# Our deviations from the thesis's orthographic pipeline, one at a time (issue 20): each preset runs the
# orthographic rows of GG-CNN+ and GG-CNN at 30° and 60° on the validation objects (train-split folders
# ending in 5: 100 objects × 10 drops) with the settings we deviated with (ABLATION_OURS, the defaults when
# the ablation ran) and that one setting put back to the thesis's (ABLATIONS); "ablation_ours" changes
# none. Outputs: results/ablation/<name>.{md,json,png}; the results page's ablation table reads them.
# Where the thesis's setting did as well or better, it is now the default (gg.ortho.OrthoSettings).
ABLATION_OURS = {"table_background": True, "roi": [-0.5, 0.5, -0.5, 0.5, -0.01, 1.0], "sigma_quality": 2.0,
                 "sigma_angle": 2.0, "sigma_width": 1.0, "collision": "jaws"}
ABLATIONS = {
    "ours": {},
    "table_fill": {"table_background": False},  # top view's background: the lowest object point
    "roi": {"roi": [-2.0, 2.0, -2.0, 2.0, -0.01, 2.0]},  # the thesis code's ROI, plane frame, metres
    "sigma": {"sigma_quality": 5.0, "sigma_angle": 0.0},  # the thesis code's σ 5 / – / 1 (width σ 1 as ours)
    "collision": {"collision": "endpoints"},  # the thesis's ground test on the grasp's end points
}
ABLATION_BASE = dict(split="val", elevations=(30.0, 60.0), pipelines=("ortho",), models=("ggcnn_plus", "ggcnn"),
                     backend="c")
PRESETS = {"full": {}} | {
    f"ablation_{name}": dict(ABLATION_BASE, out=f"results/ablation/{name}", ortho=json.dumps(ABLATION_OURS | over))
    for name, over in ABLATIONS.items()}
