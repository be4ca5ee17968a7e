"""Run-to-run repeatability of grasp trials: the same (scenes, grasps, key) twice per backend.

    python benchmarks/sim_repeatability.py --object test:13 --batch 2048 --backends warp,mjx
    python benchmarks/sim_repeatability.py --object test:13 --batch 64 --backends c,mjx,warp --out r.json
    python benchmarks/sim_repeatability.py --object test:13 --batch 2048 --backends mjx --deterministic

The scenes are sim_throughput's (8 resting scenes of the object, top-down grasps at the centre of
mass, tiled to --batch), with each grasp point moved by a fixed Gaussian offset (--jitter, m) so
that the batch holds hard trials, not 2,048 copies of 8. For each backend the batch runs twice:
printed are the fraction of trials whose verdict and stage repeat, the fraction whose COM
trajectory summary (`com_lift`) repeats bitwise, and each backend's verdict agreement with the
first one listed, and the two calls' wall times (the first compiles; the second is the cost to
compare with and without --deterministic, which Warp refuses). MuJoCo C and MJX on CPU repeat
bitwise (tests/sim check it); on a GPU, atomics in XLA's scatters and in MuJoCo Warp's collision
and constraint kernels reorder float sums.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.sim import trials
from sim_sets import sim_object, tile, top_down_set  # benchmarks/ is on sys.path when this script runs


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="test:13")
    p.add_argument("--batch", type=int, default=2048)
    p.add_argument("--jitter", type=float, default=0.004, help="m, std of the fixed grasp-point offsets")
    p.add_argument("--backends", default="warp,mjx")
    p.add_argument("--out", default="")
    p.add_argument("--deterministic", action="store_true",
                   help="run_trials(..., deterministic=True) (MJX: XLA's deterministic GPU ops; C: the same runner)")
    a = p.parse_args()
    backends = [trials.check_backend(b) for b in a.backends.split(",")]
    s, g = tile(*top_down_set(sim_object(a.object)), a.batch)
    offset = np.random.default_rng(1).normal(0, a.jitter, g.position.shape).astype(np.float32)
    g = g._replace(position=g.position + offset)
    rows, first = [], None
    for b in backends:
        r, seconds = [], []
        for _ in range(2):  # the first call compiles, the second is the steady-state time
            t0 = time.perf_counter()
            r.append(trials.run_trials(s, g, jax.random.key(1), backend=b, deterministic=a.deterministic))
            seconds.append(time.perf_counter() - t0)
        first = r[0] if first is None else first
        row = dict(
            backend=b, batch=a.batch, success=float(r[0].success.mean()),
            verdicts_repeat=float((r[0].success == r[1].success).mean()),
            stages_repeat=float((r[0].stage == r[1].stage).mean()),
            com_lift_bitwise=float((r[0].com_lift == r[1].com_lift).all(-1).mean()),
            verdicts_agree_with_first=float((r[0].success == first.success).mean()),
            deterministic=bool(a.deterministic), first_call_s=seconds[0], second_call_s=seconds[1],
        )
        rows.append(row)
        print(" ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
        if a.out:
            info = dict(object=a.object, jitter=a.jitter, devices=[str(d) for d in jax.devices()], jax=jax.__version__)
            write_bytes_atomic(a.out, json.dumps(dict(info=info, rows=rows), indent=1).encode())


if __name__ == "__main__":
    main()
