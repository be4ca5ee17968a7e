"""`experiments/sim_agreement.py`'s settings: its presets (the settings themselves are `gg.sim.agreement.Config`).

    python experiments/sim_agreement.py                       # CPU run: results/sim_agreement_cpu.{json,md}
    python experiments/sim_agreement.py --grasps ggcnn_plus --scenes-per-object 20 --out results/sim_agreement_net_cpu
    python experiments/sim_agreement.py --objects all --n-trials 2000 --out results/sim_agreement_gpu
"""

from __future__ import annotations

# The three runs of the module docstring; "cpu" (the default) is the plain command.
PRESETS = {
    "cpu": {},
    "net": {"grasps": "ggcnn_plus", "scenes_per_object": 20, "out": "results/sim_agreement_net_cpu"},
    "gpu": {"objects": "all", "n_trials": 2000, "out": "results/sim_agreement_gpu"},
}
