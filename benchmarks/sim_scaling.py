"""MJX grasp trials on 1, 2, 4, 8 devices: trials/s and efficiency vs linear (issue 7).

    python benchmarks/sim_scaling.py --object box --trials 16384 --out results/sim_scaling_box.json
    python benchmarks/sim_scaling.py --object test:13 --trials 8192 --weak   # N trials per device

Runs the same workload (`--trials` top-down trials of one object; with `--weak`, `--trials` per
device) through `run_trials(..., backend="mjx", devices=jax.devices()[:k])` for every k in
`--devices` that the machine has (sub-meshes of gg.parallel's 1-D batch mesh), times the best of
`--repeats` calls after a first, compiling one, and prints trials/s, speed-up over one device and
efficiency = speed-up / k (strong scaling) or per-device throughput ratio (weak scaling). It also
checks that every device count gives the one-device verdicts. Multi-host: run the same command on
every host with JAX's coordinator variables set (gg.parallel.initialize_distributed).
On CPU, try it with XLA_FLAGS=--xla_force_host_platform_device_count=4 (numbers are meaningless
there: the "devices" share the cores).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import mujoco
import numpy as np

from gg.io import write_bytes_atomic
from gg import parallel
from gg.sim import scenes, trials
from sim_sets import sim_object, tile, top_down_grasps  # noqa: E402  (same folder)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="box", help="box or test:<i>")
    p.add_argument("--trials", type=int, default=16384)
    p.add_argument("--devices", default="1,2,4,8")
    p.add_argument("--weak", action="store_true", help="--trials per device instead of in total")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", default="")
    a = p.parse_args()

    parallel.initialize_distributed()
    obj = sim_object(a.object)
    sc = scenes.make_scenes([obj], 8, jax.random.key(0))
    g = top_down_grasps(sc, np.random.default_rng(0))
    all_devices = jax.devices()
    counts = [k for k in map(int, a.devices.split(",")) if k <= len(all_devices)]
    info = dict(
        object=obj.name, pieces=len(obj.pieces), weak=a.weak, devices=[str(d) for d in all_devices],
        process_count=jax.process_count(), jax=jax.__version__, mujoco=mujoco.__version__,
        steps_per_trial=int(sum(trials.phase_steps(trials.DEFAULT_PROTOCOL, trials.DEFAULT_WORLD.timestep))),
    )
    rows, ref = [], None
    for k in counts:
        n = a.trials * (k if a.weak else 1)
        s, gg_ = tile(sc, g, n)
        devs = all_devices[:k]
        t0 = time.perf_counter()
        r = trials.run_trials(s, gg_, jax.random.key(1), backend="mjx", devices=devs)
        first = time.perf_counter() - t0
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            r = trials.run_trials(s, gg_, jax.random.key(1), backend="mjx", devices=devs)
            times.append(time.perf_counter() - t0)
        t = min(times)
        if ref is None:
            ref = r
        m = min(len(ref.success), len(r.success))
        same = bool(np.array_equal(ref.success[:m], r.success[:m]) and np.array_equal(ref.stage[:m], r.stage[:m]))
        rows.append(dict(devices=k, trials=n, seconds=t, trials_per_s=n / t, compile_s=max(0.0, first - t),
                         success=float(r.success.mean()), same_verdicts_as_1=same))
    base = rows[0]["trials_per_s"] if rows else 1.0
    for row in rows:
        row["speedup"] = row["trials_per_s"] / base
        row["efficiency"] = row["speedup"] / row["devices"]
        print(f"{row['devices']} devices, {row['trials']:>6} trials: {row['trials_per_s']:9.1f} trials/s  "
              f"speed-up {row['speedup']:5.2f}  efficiency {100 * row['efficiency']:5.1f} %  "
              f"compile {row['compile_s']:6.1f} s  success {row['success']:.2f}  "
              f"same verdicts {row['same_verdicts_as_1']}",
              flush=True)
    print(json.dumps(info, indent=1))
    if a.out:
        write_bytes_atomic(a.out, json.dumps(dict(info=info, rows=rows), indent=1).encode())


if __name__ == "__main__":
    main()
