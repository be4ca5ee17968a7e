"""`experiments/model_card.py`'s settings: its `Config` and `PRESETS`.

    python experiments/model_card.py --train runs/train_s16_ref75_plus runs/train_s16_ref75_rss_dense_lr1
    python experiments/model_card.py                 # from the stored campaign summaries in results/weights
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """The model card. Command: `python experiments/model_card.py [--train RUN_FOLDER ...]`.

    data: the data engine's folder. train: training campaign folders whose summary and Fig 5.1 plot
    are copied into `results` first (none: the stored copies). headline: the headline JSON.
    weights_dir: the shipped checkpoints; the card is written beside them as MODEL_CARD.md (its
    links to results/ are relative to gg/weights). results: where campaign summaries and plots are kept.
    """

    data: str = "data/simgrasp"
    train: tuple[str, ...] = ()
    headline: str = "results/headline/headline.json"
    weights_dir: str = "gg/weights"
    results: str = "results/weights"


PRESETS = {"full": dict()}
