"""The sim-validated grasp dataset (issue 18): every train-split object, randomised cameras, verdicts kept.

    python experiments/data_engine.py --preset full                # CPU, MuJoCo C, every core, resumable
    python experiments/data_engine.py --preset full --backend mjx  # the same records' GPU path
    python experiments/data_engine.py --preset full_seed1          # a second, independent set

The engine is `gg.sim.datagen.run_engine`; this script only picks the preset and the folder.
Rerun the same command after an interruption (kill -9 included): finished chunks are kept.
"""

from __future__ import annotations

import dataclasses
import sys
import time

from gg.sim.datagen import EngineConfig, run_engine
from gg.types import exits_on_error
from configs.data_engine import PRESETS

FOLDERS = {"full": "data/simgrasp", "full_seed1": "data/simgrasp_seed1", "ci": "runs/simgrasp_ci"}


@exits_on_error("data_engine")
def main(argv=None) -> int:
    from gg.config import parse_config

    def flags(p):
        p.add_argument("--out", help="dataset folder (default: data/simgrasp for full)")
        p.add_argument("--max-chunks", type=int, help="stop after this many new chunks")

    cfg, a = parse_config(EngineConfig, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"backend": "backend"}, extra=flags)
    t0 = time.perf_counter()
    res = run_engine(cfg, a.out or FOLDERS[a.preset], max_chunks=a.max_chunks,
                     log=lambda m: print(f"[{time.strftime('%H:%M:%S')}] {m}", flush=True))
    print(f"[{time.strftime('%H:%M:%S')}] {res} config={dataclasses.asdict(cfg)} "
          f"wall={time.perf_counter() - t0:.0f}s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
