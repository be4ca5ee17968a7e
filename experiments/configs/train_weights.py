"""`experiments/train_weights.py`'s settings: its `Config` and `PRESETS`.

    python experiments/train_weights.py --preset cpu     # 2 CPU cores: 120 px crops
    python experiments/train_weights.py --preset gpu     # a GPU: GG-CNN+'s shipped campaign with 20 epochs
    python experiments/train_weights.py --preset ci      # a smoke run on runs/simgrasp_ci
    python experiments/train_weights.py --preset shipped_ggcnn --ship        # the shipped GG-CNN's campaign
    python experiments/train_weights.py --preset shipped_ggcnn_plus --ship   # the shipped GG-CNN+'s
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """One training campaign. Command: `python experiments/train_weights.py --preset cpu`.

    data: the engine folder (its validation objects are the validation set). out: work folder
        (checkpoints, histories).
    extra_data: more engine folders over the same objects and engine settings but another seed
        (`data_engine.py --preset full_seed1`); their training objects' images are added to the
        training set, their validation objects' left out.
    epochs, plus_epochs, scratch_epochs: epochs of GG-CNN, of GG-CNN+ grown from it or fine-tuned, of
        GG-CNN+ from scratch.
    batch_size, lr, crop, max_shift, loss, schedule: `gg.nets.verdict_train.run` settings
        (`gg.nets.verdict_train.training_maps` defines the losses "dense", "success_mean" and
        "masked"; which campaign made each shipped network is in gg/weights/MODEL_CARD.md).
    val_scenes: validation scenes simulated after every epoch (the first passes of the
        validation objects, each with its own random camera).
    models: which runs, in order ("ggcnn", "ggcnn_plus_net2net", "ggcnn_plus_scratch", "ggcnn_plus_tuned").
    tune_from: the weights "ggcnn_plus_tuned" starts from: a shipped network's name or a gg checkpoint path.
    mine_from, mine_k: "" = off; else a network (name or path, as tune_from) whose own top-mine_k grasps on
        the training images, run with its stored inference settings, are simulated (`gg.mining`, in
        out/mined, resumable) and join those images' candidates as labels.
    mine_dir: where the mined candidates are kept ("" = out/mined; a committed folder lets another campaign or
        machine reuse them). mine_weight: each mined verdict counts as this many candidates in the labels.
        mine_min_height_m: 0 = off; else only peaks at least this high above the table are mined (on the object).
    hard_repeat: 0 = off; else the training images whose mined top-1 grasp was not a success (it failed, or
        the network found no usable grasp) appear 1 + hard_repeat times in the training set (needs mine_from).
    ship_models: the networks `--ship` copies ("ggcnn", "ggcnn_plus").
    ggcnn_init: where GG-CNN starts: "scratch" (`gg.nets.init`) or "rss" (fine-tune the published
        RSS 2018 weights at rss_weights; "" = ../shared/weights/ggcnn_rss_epoch29.hdf5, BSD licence).
    ship_dead: let `--ship` write a run that found no grasp on any validation scene (a smoke run's
        weights; otherwise such a run is refused as dead).
    init_scheme: the random init of the runs from scratch (`gg.nets.arch.init`: "glorot", the original's
        Keras default, or "he").
    train_reference_m: 0 = train on the images as rendered (objects at every camera's scale);
        r > 0 = train at one object scale: every image resampled by its camera distance / r
        (`gg.nets.verdict_train.rescale_verdict_data`), and validated the way such a network
        runs (`gg.pipelines.planar_grasps` with scale = distance / r).
    """

    data: str = "data/simgrasp"
    extra_data: tuple[str, ...] = ()
    out: str = "runs/train_weights"
    epochs: int = 5
    plus_epochs: int = 2
    scratch_epochs: int = 5
    batch_size: int = 16
    lr: float = 1e-3
    crop: int = 120
    max_shift: int = 24
    loss: str = "success_mean"
    schedule: str = "cosine"
    val_scenes: int = 450
    seed: int = 0
    models: tuple[str, ...] = ("ggcnn", "ggcnn_plus_net2net", "ggcnn_plus_scratch")
    # which networks --ship writes (a network whose validated best is another campaign's stays as shipped)
    ship_models: tuple[str, ...] = ("ggcnn", "ggcnn_plus")
    ggcnn_init: str = "scratch"
    rss_weights: str = ""
    train_reference_m: float = 0.0
    init_scheme: str = "glorot"
    ship_dead: bool = False
    tune_from: str = ""
    mine_from: str = ""
    mine_k: int = 5
    mine_dir: str = ""
    mine_weight: int = 1
    mine_min_height_m: float = 0.0
    hard_repeat: int = 0


# the fine-tunes of a shipped GG-CNN+ on mined labels: 2 epochs at a third of its campaign's learning rate
TUNE = dict(loss="dense", lr=1e-4, plus_epochs=2, models=("ggcnn_plus_tuned",), ship_models=("ggcnn_plus",),
            train_reference_m=0.75)

PRESETS = {
    "cpu": dict(),
    # the shipped GG-CNN+'s campaign with 20 epochs (the best by validation success is kept); its 120 px
    # crops, since 168 px ones overfit on the CPU (session 19: training loss 1.03 -> 0.51 in 4 epochs,
    # validation success 82.4 -> 78.4 %, against the shipped run's 83.6 -> 87.6 % at epoch 2)
    "gpu": dict(out="runs/train_weights_gpu", loss="dense", lr=3e-4, scratch_epochs=20,
                models=("ggcnn_plus_scratch",), ship_models=("ggcnn_plus",), train_reference_m=0.75),
    # the campaigns of the shipped networks (gg/weights/MODEL_CARD.md): each ships one of them; both train
    # at one object scale (every image resampled as if seen from 0.75 m)
    "shipped_ggcnn": dict(out="runs/train_s16_ref75_rss_dense_lr1", ggcnn_init="rss", loss="dense", lr=1e-4,
                          epochs=4, models=("ggcnn",), ship_models=("ggcnn",), train_reference_m=0.75),
    "shipped_ggcnn_plus": dict(out="runs/train_s16_ref75_plus", loss="dense", lr=3e-4, scratch_epochs=4,
                               models=("ggcnn_plus_scratch",), ship_models=("ggcnn_plus",), train_reference_m=0.75),
    # the shipped GG-CNN+'s campaign on twice the scenes (data/simgrasp and data/simgrasp_seed1)
    "plus_2x": dict(out="runs/train_s20_plus_2x", loss="dense", lr=3e-4, scratch_epochs=4,
                    models=("ggcnn_plus_scratch",), ship_models=("ggcnn_plus",), train_reference_m=0.75,
                    extra_data=("data/simgrasp_seed1",)),
    # the other campaigns of the model card: the same RSS fine-tune with the success_mean loss at one scale,
    # and the two earlier shipped campaigns (images as rendered)
    "scaled_ggcnn_success_mean": dict(out="runs/train_s16_ref75_rss", ggcnn_init="rss", lr=2.5e-4, epochs=4,
                                      models=("ggcnn",), ship_models=("ggcnn",), train_reference_m=0.75),
    "s15_ggcnn": dict(out="runs/train_s15_rss", ggcnn_init="rss", lr=2.5e-4, epochs=4,
                      models=("ggcnn", "ggcnn_plus_net2net"), ship_models=("ggcnn",)),
    "s15_ggcnn_plus": dict(out="runs/train_s15_plus_lr3", loss="dense", lr=3e-4, scratch_epochs=4,
                           models=("ggcnn_plus_scratch",), ship_models=("ggcnn_plus",)),
    # on-policy labels: the shipped GG-CNN+'s own top-5 grasps on the training images, simulated, join their
    # candidates; the shipped GG-CNN+ is fine-tuned on them (TUNE)
    "plus_mined": dict(TUNE, out="runs/train_s24_plus_mined", tune_from="ggcnn_plus", mine_from="ggcnn_plus",
                       mine_dir="data/mined_ggcnn_plus"),
    # the same, each mined verdict counting as 8 candidates (an image has 64 engine candidates)
    "plus_mined_w8": dict(TUNE, out="runs/train_s24_plus_mined_w8", tune_from="ggcnn_plus", mine_from="ggcnn_plus",
                          mine_dir="data/mined_ggcnn_plus", mine_weight=8),
    # the same with on-object peaks only (>= 5 mm above the table) among the top 20: the first mining's slots 2-5
    # were nearly all on the bare table, where the labels are 0 already
    "plus_mined_onobject": dict(TUNE, out="runs/train_s24_plus_mined_onobject", tune_from="ggcnn_plus",
                                mine_from="ggcnn_plus", mine_k=20, mine_dir="data/mined_ggcnn_plus_onobject",
                                mine_min_height_m=0.005),
    # plus_mined, each training image whose mined top-1 was not a success (~15 %: the network's failures and
    # the images where it sees no grasp, e.g. objects a few mm thin) shown 4 times an epoch
    "plus_mined_hard": dict(TUNE, out="runs/train_s25_plus_mined_hard", tune_from="ggcnn_plus", mine_from="ggcnn_plus",
                            mine_dir="data/mined_ggcnn_plus", hard_repeat=3),
    # a second round from plus_mined_hard's network (its settings chosen by scale_select --preset mined stored in
    # runs/cand_s25/ggcnn_plus_mined_hard.msgpack): its own top-1 on the training images mined, its hard images
    # repeated, fine-tuned from it
    "plus_mined_hard_r2": dict(TUNE, out="runs/train_s25_plus_mined_hard_r2",
                               tune_from="runs/cand_s25/ggcnn_plus_mined_hard.msgpack",
                               mine_from="runs/cand_s25/ggcnn_plus_mined_hard.msgpack", mine_k=1,
                               mine_dir="data/mined_ggcnn_plus_hard", hard_repeat=3),
    "ci": dict(data="runs/simgrasp_ci", out="runs/train_weights_ci", epochs=1, plus_epochs=1, scratch_epochs=1,
               batch_size=1,
               crop=72, max_shift=6, val_scenes=4, models=("ggcnn", "ggcnn_plus_net2net"), ship_dead=True),
}
