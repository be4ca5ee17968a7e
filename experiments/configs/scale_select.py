"""`experiments/scale_select.py`'s settings: its `Config` and `PRESETS`.

    python experiments/scale_select.py --preset full     # 450 validation scenes × 2 cameras
    python experiments/scale_select.py --preset ci       # a smoke run
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """Command: `python experiments/scale_select.py --preset full`.

    data: the data engine folder whose validation scenes are used. scenes: at most this many.
    references_m: reference distances tried (0 = the image as it is).
    models: names of `gg.nets.weights.load_model` ("rss", or `<weights_dir>/<name>.msgpack`: one network
        or an ensemble, `gg.nets.ensemble`).
    paired_with: "" or one of models: every other model's chosen setting is compared with this one's,
        scene by scene (`gg.stats.paired_diff_ci`).
    """

    data: str = "data/simgrasp"
    scenes: int = 450
    cameras: tuple[tuple[str, float], ...] = (("thesis", 1.5), ("close", 0.5))
    references_m: tuple[float, ...] = (0.0, 0.75, 1.0, 1.25, 1.5)
    models: tuple[str, ...] = ("rss", "ggcnn", "ggcnn_plus")
    # (name, threshold, tta) of `predict_grasp`, tried at each model's chosen reference; the first
    # is the default the references are compared with
    variants: tuple[tuple[str, float, bool], ...] = (("default", 0.2, False), ("threshold 0", 0.0, False),
                                                     ("tta", 0.2, True), ("tta, threshold 0", 0.0, True))
    baseline: bool = True  # also simulate the analytic baseline on the same scenes
    ranked: tuple[str, ...] = ("ggcnn_plus",)  # and these networks ranking the same candidates
    candidates: int = 64  # the baseline's antipodal candidates per image
    weights_dir: str = ""
    rss_weights: str = ""  # "" = ../shared/weights/ggcnn_rss_epoch29.hdf5
    seed: int = 0
    paired_with: str = ""
    out: str = "results/scale"


PRESETS = {"full": dict(),
           # session 18: ensembles of the shipped GG-CNN+'s campaign run with seeds 0-2 and 0-3 (seed 4's run
           # died: constant maps) against its seed 0, on validation objects (runs/cand_s18: `gg ensemble`,
           # commands in gg/weights/MODEL_CARD.md)
           "ensemble": dict(models=("ggcnn_plus_s0", "ggcnn_plus_e3", "ggcnn_plus_e4"), references_m=(1.0,),
                            variants=(("default", 0.2, False), ("tta", 0.2, True)), baseline=False, ranked=(),
                            weights_dir="runs/cand_s18", paired_with="ggcnn_plus_s0", out="results/ensemble"),
           # session 20: the shipped GG-CNN+'s campaign on twice the scenes in as many steps (train_weights
           # --preset plus_2x --set scratch_epochs=2 --out runs/train_s20_plus_2x_e2; its best.msgpack copied to
           # runs/cand_s20/ggcnn_plus_2x.msgpack) against the shipped GG-CNN+ (copied there as
           # ggcnn_plus_shipped), on validation objects
           "data2x": dict(models=("ggcnn_plus_shipped", "ggcnn_plus_2x"), references_m=(0.75, 1.0),
                          variants=(("default", 0.2, False), ("tta", 0.2, True)), baseline=False, ranked=(),
                          weights_dir="runs/cand_s20", paired_with="ggcnn_plus_shipped", out="results/data2x"),
           # session 21: weight averages (`gg.nets.ensemble.average`) of the shipped GG-CNN+'s run's epoch
           # checkpoints 2-4 and 3-4 (runs/train_s16_ref75_plus; `gg ensemble --average`, copied to runs/cand_s21)
           # against the shipped GG-CNN+ (its epoch 2), on validation objects
           "swa": dict(models=("ggcnn_plus_shipped", "ggcnn_plus_avg234", "ggcnn_plus_avg34"), references_m=(1.0,),
                       variants=(("default", 0.2, False), ("tta", 0.2, True)), baseline=False, ranked=(),
                       weights_dir="runs/cand_s21", paired_with="ggcnn_plus_shipped", out="results/swa"),
           # session 24: the shipped GG-CNN+ fine-tuned on its own simulated top-5 grasps on the training images
           # (train_weights --preset plus_mined and plus_mined_w8; their best.msgpack copied to runs/cand_s24 as
           # ggcnn_plus_mined and ggcnn_plus_mined_w8) against the shipped GG-CNN+ (copied there as
           # ggcnn_plus_shipped), on validation objects; session 25: plus_mined_onobject (on-object peaks only)
           # and plus_mined_hard (hard images repeated) and its second round plus_mined_hard_r2, copied there as
           # ggcnn_plus_mined_onobject, ggcnn_plus_mined_hard and ggcnn_plus_mined_hard_r2
           "mined": dict(models=("ggcnn_plus_shipped", "ggcnn_plus_mined", "ggcnn_plus_mined_w8",
                                 "ggcnn_plus_mined_onobject", "ggcnn_plus_mined_hard", "ggcnn_plus_mined_hard_r2"),
                         references_m=(0.75, 1.0), variants=(("default", 0.2, False), ("tta", 0.2, True)),
                         baseline=False, ranked=(), weights_dir="runs/cand_s24", paired_with="ggcnn_plus_shipped",
                         out="results/mined"),
           # the same two at their chosen setting on a second validation set: the other resting poses and cameras
           # of the same validation objects (data/simgrasp_seed1; neither network trained on them)
           "mined_seed1": dict(data="data/simgrasp_seed1",
                               models=("ggcnn_plus_shipped", "ggcnn_plus_mined", "ggcnn_plus_mined_onobject",
                                       "ggcnn_plus_mined_hard", "ggcnn_plus_mined_hard_r2"),
                               references_m=(1.0,), variants=(("default", 0.2, False), ("tta", 0.2, True)),
                               baseline=False, ranked=(), weights_dir="runs/cand_s24",
                               paired_with="ggcnn_plus_shipped", out="results/mined_seed1"),
           "ci": dict(data="runs/simgrasp_ci", scenes=2, references_m=(0.0, 1.0), models=("ggcnn",),
                      variants=(("default", 0.2, False), ("tta", 0.2, True)), ranked=("ggcnn",),
                      out="runs/scale_ci")}
