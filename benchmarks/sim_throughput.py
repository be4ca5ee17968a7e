"""Grasp-trial throughput: full trials per second vs batch size, MJX and MuJoCo C side by side.

    python benchmarks/sim_throughput.py --object box --batches 1,16,256,1024,4096,16384 \
        --c-max 1024 --out results/sim_throughput_box.json
    python benchmarks/sim_throughput.py --object test:0 --batches 1,256,4096,16384 --out ...
    python benchmarks/sim_throughput.py --object mixed:100 --batches 1000,4000,16000 --c-max 4000 --out ...

MJX runs on whatever `jax.devices()` gives; the C backend runs `mujoco.rollout` with
os.cpu_count() threads on the same machine. Each row is one full `run_trials` call (host set-up,
the simulation and the summary), timed after a first call that compiles; the compile time is
reported separately. `mixed:N` is a batch over N test objects (the headline's stored scenes,
10 each, `sim_sets.mixed_set`) tiled to the batch size: the mix of the data engine and the headline.
Also reported: simulated steps per trial, contact slots per world (MJX
evaluates every slot every step) and the verdicts' success rate (a sanity check that the
batch did real grasps). `GG_STOCK_MJX_COLLIDERS=1 python benchmarks/sim_throughput.py ...` runs
MJX with its own mesh colliders instead of gg.sim.colliders' (the baseline of what they cost).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import mujoco
import numpy as np

from gg.io import write_bytes_atomic
from gg.sim import colliders, mjcf, trials
from sim_sets import add_world_args, mixed_set, sim_object, tile, top_down_set, world_from_args  # noqa: E402  (same folder)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="box")
    p.add_argument("--batches", default="1,16,256,1024,4096,16384")
    p.add_argument("--max-batch", type=int, default=16384)
    p.add_argument("--c-max", type=int, default=1024, help="largest batch for the C backend")
    p.add_argument("--backends", default="mjx,c")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--timestep", type=float, default=0.0, help="s; 0 keeps the WorldSpec default")
    p.add_argument("--close-time", type=float, default=0.0, help="s; 0 keeps the Protocol default")
    add_world_args(p)
    p.add_argument("--out", default="")
    a = p.parse_args()

    mixed = a.object.startswith("mixed:")
    if mixed:
        sc, g = mixed_set(int(a.object[6:]))
        obj = max(sc.objects, key=lambda o: len(o.pieces))  # the largest model structure of the mix
    else:
        obj = sim_object(a.object)
    world, protocol = mjcf.DEFAULT_WORLD, trials.DEFAULT_PROTOCOL
    if a.timestep > 0:
        world = dataclasses.replace(world, timestep=a.timestep)
    world = world_from_args(a, world)
    if a.close_time > 0:
        protocol = dataclasses.replace(protocol, close_time=a.close_time)
    if not mixed:
        sc, g = top_down_set(obj, world=world)
    batches = [b for b in map(int, a.batches.split(",")) if b <= a.max_batch]
    steps = int(sum(trials.phase_steps(protocol, world.timestep)))
    from mujoco.mjx._src import collision_driver  # pylint: disable=import-outside-toplevel

    batch_model = trials.runner("mjx", world=world).object_batch([obj], trials.piece_bucket(len(obj.pieces)))
    contact_slots = int(len(collision_driver.make_condim(batch_model.mj_models[0])))
    info = dict(
        object=a.object if mixed else obj.name, scenes=len(sc),
        objects_in_batch=len(np.unique(np.asarray(sc.object_index))), pieces=len(obj.pieces),
        iterations=world.iterations, ls_iterations=world.ls_iterations,
        solver=world.solver, cone=world.cone,
        max_contact_points=world.max_contact_points, matmul_precision=str(jax.config.jax_default_matmul_precision),
        slots=batch_model.structure.n_slots,
        structure=str(batch_model.structure), steps_per_trial=steps, sim_seconds=steps * world.timestep,
        contact_slots_per_world=contact_slots, devices=[str(d) for d in jax.devices()],
        cpu_count=os.cpu_count(), jax=jax.__version__, mujoco=mujoco.__version__,
        mjx_colliders="stock" if colliders.using_stock() else "gg.sim.colliders",
    )
    rows = []
    for backend in a.backends.split(","):
        for b in batches:
            if backend == "c" and b > a.c_max:
                continue
            s, gg_ = tile(sc, g, b)
            t0 = time.perf_counter()
            r = trials.run_trials(s, gg_, jax.random.key(1), backend=backend, protocol=protocol, world=world)
            first = time.perf_counter() - t0
            times = []
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                r = trials.run_trials(s, gg_, jax.random.key(1), backend=backend, protocol=protocol, world=world)
                times.append(time.perf_counter() - t0)
            t = min(times)
            row = dict(
                backend=backend, batch=b, seconds=t, trials_per_s=b / t, steps_per_s=b * steps / t,
                first_call_s=first, compile_s=max(0.0, first - t) if backend != "c" else 0.0,
                success=float(r.success.mean()),
                threads=os.cpu_count() if backend == "c" else None,
            )
            rows.append(row)
            print(
                f"{backend:>4} batch {b:>6}: {row['trials_per_s']:9.1f} trials/s "
                f"{row['steps_per_s']:11.0f} steps/s  compile {row['compile_s']:6.1f} s  success {row['success']:.2f}",
                flush=True,
            )
            if a.out:  # after every row, so that a run cut short keeps what it measured
                write_bytes_atomic(a.out, json.dumps(dict(info=info, rows=rows), indent=1).encode())
    print(json.dumps(info, indent=1))


if __name__ == "__main__":
    main()
