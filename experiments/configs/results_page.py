"""`experiments/results_page.py`'s settings: its `Config` and `PRESETS`.

    python experiments/results_page.py                 # results/*.json -> docs/results.md + docs/results/*.png
    python experiments/results_page.py --preset ci     # the same into runs/results_page_ci/, no plots
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Config:
    """The results page. Command: `python experiments/results_page.py`."""

    results: str = "results"  # the folder of stored result JSON files
    out: str = "docs/results.md"  # the page; its plots go to the folder of the same name without .md
    plots: bool = True
    # compare the weights digests that a JSON recorded with the shipped weights' (gg.nets.load_pretrained),
    # so that a section made with earlier weights says so
    check_weights: bool = True


PRESETS = {
    "full": dict(),
    "ci": dict(out="runs/results_page_ci/results.md", plots=False, check_weights=False),
}
