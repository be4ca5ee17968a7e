"""`experiments/sim_divergence.py`'s settings: its `Config` (sim_agreement's settings plus the trials to examine).

    python experiments/sim_divergence.py --trials 22,61,89      # trials of sim_agreement's stress set
    python experiments/sim_divergence.py --grasps ggcnn_plus --scenes-per-object 20 --trials 0,1,2
"""

from __future__ import annotations

import dataclasses

from gg.sim import agreement as sa


@dataclasses.dataclass
class Config(sa.Config):
    """sim_agreement's trial set plus the trials to examine."""

    trials: str = "0,1,2"
    out: str = "results/sim_divergence_cpu"
