"""`experiments/headline.py`'s settings: its `Config` and `PRESETS`.

    python experiments/headline.py --preset full     # 100 test objects × 10 scenes, MuJoCo C
    python experiments/headline.py --preset ci       # a smoke run
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """The headline run. Command: `python experiments/headline.py --preset full`."""

    objects: int = 100
    scenes_per_object: int = 10
    cameras: tuple[tuple[str, float], ...] = (("thesis", 1.5), ("close", 0.5))
    models: tuple[str, ...] = ("rss", "ggcnn", "ggcnn_plus", "ggcnn_plus_ranked", "ggcnn_plus_fallback", "analytic",
                               "random")
    peaks: int = 5
    candidates: int = 64
    chunk: int = 250
    seed: int = 0
    backend: str = "c"
    out: str = "results/headline"
    weights_dir: str = ""  # "" = the packaged weights (gg.nets.load_pretrained)
    rss_weights: str = ""  # "" = ../shared/weights/ggcnn_rss_epoch29.hdf5
    # (model, reference distance m): run that network on images resampled by distance / reference
    # (gg.nets.scale), as chosen on validation objects by experiments/scale_select.py; others as they are
    scale_reference_m: tuple[tuple[str, float], ...] = ()
    # (model, quality threshold) where it is not predict_grasp's 0.2, and the models run with the
    # eight-fold test-time augmentation (gg.nets.tta); chosen by experiments/scale_select.py too
    threshold: tuple[tuple[str, float], ...] = ()
    tta: tuple[str, ...] = ()
    # or all three from the validation run that chose them (its "best" per network; refused if it
    # was made for other weights); "" = the fields above
    inference_from: str = "results/scale/scale_select.json"


PRESETS = {
    "full": dict(),
    "ci": dict(objects=3, scenes_per_object=1, models=("ggcnn", "analytic", "random"), peaks=2, chunk=2,
               out="runs/headline_ci", inference_from=""),
}
