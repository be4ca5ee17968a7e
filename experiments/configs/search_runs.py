"""`experiments/search_runs.py`'s settings: its `Config`, `PRESETS` and the search variants.

    python experiments/search_runs.py --preset cpu_all --variant narrow_sim          # every variant: cpu_all
    python experiments/search_runs.py --preset gpu --variant ggcnn_iou               # the thesis's setting, a GPU
    python experiments/search_runs.py --preset cpu_thesis --variant ggcnn_iou        # its k, depth, e, r on a CPU
    python experiments/search_runs.py --preset ci --variant ggcnn_iou                # seconds
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """One search campaign. Command: `python experiments/search_runs.py --preset cpu --variant ggcnn_iou`.

    data: the data-engine folder. out: results folder (one subfolder per variant). cache: rendered
        depth images, keyed by content (not results: tens of MB).
    variant: a `VARIANTS` name (stage search). evaluate: the variants the evaluate stage scores.
    k, depth, epochs, retrain: beam size, operators, epochs after each operator (e), epochs for
        each chosen node (r; used when the variant retrains).
    train_images: training images (evenly spaced over the training objects' rows; 0 = all).
    val_images: held-out-object images for the IoU heuristic. val_scenes: held-out-object
        scenes for the sim heuristic. sim_distances: nadir cameras of the sim heuristic, metres.
    scale_reference_m: inference scale reference (`gg.nets.scale.scale_for_distance`).
    peaks: peaks per image of the sim heuristic and the test (top-1 = the first usable).
    batch_size, lr, crop, max_shift: training (`gg.nets.verdict_train.train_epoch`).
    pretrain_epochs: training of a narrow / shallow start from scratch before its search.
    final_epochs, final_images: the evaluate stage's extra training of each best node (and of the
        GG-CNN control) on that many training images (0 = all).
    test_objects, test_scenes_per_object, test_distances: the test table (objects evenly spaced
        over the headline's 100). latency_reps: interleaved timings.
    partial: the evaluate stage also scores unfinished searches (their best node so far, marked).
    allow_code_change: resume a search whose stored code version (`CODE`'s digest) differs from
        today's, every other input being the same: an explicit override for a change that leaves the
        nodes' computation as it was (e.g. a refactor whose tests show the same outputs). The old
        versions are kept in identity.json's "code_history" and in the index's "changed_on_resume".
    """

    data: str = "data/simgrasp"
    out: str = "results/search"
    cache: str = "runs/search_cache"
    variant: str = "ggcnn_iou"
    evaluate: tuple[str, ...] = ("ggcnn_iou", "ggcnn_sim")
    k: int = 2
    depth: int = 2
    epochs: int = 1
    retrain: int = 0
    train_images: int = 96
    val_images: int = 60
    val_scenes: int = 60
    sim_distances: tuple[float, ...] = (1.5,)
    scale_reference_m: float = 1.0
    peaks: int = 5
    sim_backend: str = "c"
    batch_size: int = 16
    lr: float = 1e-3
    crop: int = 120
    max_shift: int = 24
    pretrain_epochs: int = 2
    final_epochs: int = 2
    final_images: int = 96
    test_objects: int = 100
    test_scenes_per_object: int = 2
    test_distances: tuple[float, ...] = (1.5,)
    latency_reps: int = 30
    partial: bool = False
    allow_code_change: bool = False
    seed: int = 0


PRESETS = {
    "cpu": dict(),
    "gpu": dict(k=3, depth=5, epochs=2, retrain=8, train_images=0, val_images=450, val_scenes=450,
                sim_distances=(1.5, 0.5), crop=240, max_shift=30, pretrain_epochs=10, final_epochs=10,
                final_images=0, test_scenes_per_object=10, test_distances=(1.5, 0.5), out="results/search_gpu",
                evaluate=tuple(["ggcnn_iou", "ggcnn_sim", "ggcnn_iou_nolookahead", "ggcnn_iou_noretrain",
                                "ggcnn_iou_transpose", "ggcnn_sim_nolookahead", "narrow_iou", "narrow_sim",
                                "shallow_iou", "shallow_sim"])),
    # every variant of Fig 5.2 and 5.5 at the cpu preset's search settings (the same folders), tested on the
    # headline's 1,000 scenes at both cameras
    "cpu_all": dict(test_scenes_per_object=10, test_distances=(1.5, 0.5),
                    evaluate=("ggcnn_iou", "ggcnn_sim", "ggcnn_iou_nolookahead", "ggcnn_sim_nolookahead",
                              "ggcnn_iou_noretrain", "ggcnn_iou_transpose", "narrow_iou", "narrow_sim",
                              "shallow_iou", "shallow_sim")),
    # the thesis's search settings (k 3, depth 5, e 2, r 8) on the CPU, with fewer images than the gpu preset
    # (480 training images, 120 px crops, 120 held-out-object images / scenes for the heuristics)
    "cpu_thesis": dict(k=3, depth=5, epochs=2, retrain=8, train_images=480, val_images=120, val_scenes=120,
                       final_epochs=4, final_images=480, test_scenes_per_object=10, test_distances=(1.5, 0.5),
                       out="results/search_cpu_thesis", evaluate=("ggcnn_iou", "ggcnn_sim")),
    "ci": dict(data="runs/search_ci_data", out="runs/search_ci", k=1, depth=1, epochs=1, retrain=1, train_images=3,
               val_images=1, val_scenes=1, batch_size=1, crop=72, max_shift=6, pretrain_epochs=1, final_epochs=1,
               final_images=3, test_objects=2, test_scenes_per_object=1, test_distances=(1.5,), latency_reps=2,
               evaluate=("ggcnn_iou",)),
}


@dataclasses.dataclass(frozen=True)
class Variant:
    """One search of Fig 5.2 / 5.5: start model, heuristic, lookahead, retrain on/off, transposed convs."""

    start: str = "ggcnn"
    heuristic: str = "iou"
    lookahead: bool = True
    retrain: bool = True
    transpose: bool = False


VARIANTS = {
    "ggcnn_iou": Variant(),
    "ggcnn_sim": Variant(heuristic="sim"),
    "ggcnn_iou_nolookahead": Variant(lookahead=False),
    "ggcnn_sim_nolookahead": Variant(heuristic="sim", lookahead=False),
    "ggcnn_iou_noretrain": Variant(retrain=False),
    "ggcnn_iou_transpose": Variant(transpose=True),
    "narrow_iou": Variant(start="narrow"),
    "narrow_sim": Variant(start="narrow", heuristic="sim"),
    "shallow_iou": Variant(start="shallow"),
    "shallow_sim": Variant(start="shallow", heuristic="sim"),
    "ci_tiny": Variant(start="tiny"),  # tests only: a 2-layer start, 2 children a node
}
