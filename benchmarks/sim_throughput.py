"""Grasp-trial throughput: full trials per second vs batch size, MJX and MuJoCo C side by side.

    python benchmarks/sim_throughput.py --object box --batches 1,16,256,1024,4096,16384 \
        --c-max 1024 --out results/sim_throughput_box.json
    python benchmarks/sim_throughput.py --object test:0 --batches 1,256,4096,16384 --out ...

MJX runs on whatever `jax.devices()` gives; the C backend runs `mujoco.rollout` with
os.cpu_count() threads on the same machine. Each row is one full `run_trials` call (host set-up,
the simulation and the summary), timed after a first call that compiles; the compile time is
reported separately. Also reported: simulated steps per trial, contact slots per world (MJX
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
from gg.sim import Grasp6D, Scenes, colliders, mjcf, objects, scenes, trials


def _object(spec: str):
    if spec == "box":
        return objects.make_box((0.025, 0.02, 0.03))
    if spec.startswith("test:"):
        return objects.load_objects("test", indices=[int(spec[5:])])[0]
    raise SystemExit(f"--object must be box or test:<i>, got {spec}")


def _top_down(sc: Scenes, rng) -> Grasp6D:
    """A top-down grasp at each scene's centre of mass (x, y), at the surface (downward ray)."""
    m = mjcf.build_model(sc.objects[0], with_gripper=False)
    d = mujoco.MjData(m)
    pos, rot, width = [], [], []
    for i in range(len(sc)):
        d.qpos[:3], d.qpos[3:7] = sc.position[i], sc.quaternion[i]
        mujoco.mj_forward(m, d)
        xy = sc.position[i, :2]
        gid = np.zeros(1, np.int32)
        dist = mujoco.mj_ray(m, d, np.array([xy[0], xy[1], 1.0]), np.array([0, 0, -1.0]), None, 1, -1, gid)
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        z = np.array([0.0, 0.0, -1.0])
        rot.append(np.stack([x, np.cross(z, x), z], 1))
        pos.append([xy[0], xy[1], 1.0 - dist if dist >= 0 else 0.0])
        width.append(0.08)
    return Grasp6D(np.array(pos, np.float32), np.array(rot, np.float32), np.array(width, np.float32))


def top_down_set(obj, n_scenes: int = 8, world: mjcf.WorldSpec = mjcf.DEFAULT_WORLD) -> tuple[Scenes, Grasp6D]:
    """`n_scenes` resting scenes of `obj` (key 0) with a top-down grasp each (rng 0): every benchmark's trial set."""
    sc = scenes.make_scenes([obj], n_scenes, jax.random.key(0), world=world)
    return sc, _top_down(sc, np.random.default_rng(0))


def _tile(sc: Scenes, g: Grasp6D, n: int):
    idx = np.arange(n) % len(sc)
    return sc.take(idx), Grasp6D(g.position[idx], g.rotation[idx], g.width[idx])


WORLD_FLAGS = ("iterations", "ls_iterations", "solver", "max_contact_points", "cone")  # WorldSpec fields set by flags


def add_world_args(p: argparse.ArgumentParser) -> None:
    """The WORLD_FLAGS options (0 or empty keeps the WorldSpec default)."""
    p.add_argument("--iterations", type=int, default=0, help="solver iterations; 0 keeps the WorldSpec default")
    p.add_argument("--ls-iterations", type=int, default=0, help="line-search iterations; 0 keeps the WorldSpec default")
    p.add_argument("--solver", default="", help="Newton | CG; empty keeps the WorldSpec default")
    p.add_argument("--max-contact-points", type=int, default=0, help="MJX contact cap; 0 keeps the WorldSpec default")
    p.add_argument("--cone", default="", help="elliptic | pyramidal; empty keeps the WorldSpec default")


def world_from_args(a, world: mjcf.WorldSpec = mjcf.DEFAULT_WORLD) -> mjcf.WorldSpec:
    """`world` with the WORLD_FLAGS that `a` (parsed add_world_args options) sets."""
    for field in WORLD_FLAGS:
        if value := getattr(a, field):
            world = dataclasses.replace(world, **{field: value})
    return world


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

    obj = _object(a.object)
    world, protocol = mjcf.DEFAULT_WORLD, trials.DEFAULT_PROTOCOL
    if a.timestep > 0:
        world = dataclasses.replace(world, timestep=a.timestep)
    world = world_from_args(a, world)
    if a.close_time > 0:
        protocol = dataclasses.replace(protocol, close_time=a.close_time)
    sc, g = top_down_set(obj, world=world)
    batches = [b for b in map(int, a.batches.split(",")) if b <= a.max_batch]
    steps = int(sum(trials.phase_steps(protocol, world.timestep)))
    from mujoco.mjx._src import collision_driver  # pylint: disable=import-outside-toplevel

    batch_model = trials.runner("mjx", world=world).object_batch([obj], trials.piece_bucket(len(obj.pieces)))
    contact_slots = int(len(collision_driver.make_condim(batch_model.mj_models[0])))
    info = dict(
        object=obj.name, pieces=len(obj.pieces), iterations=world.iterations, ls_iterations=world.ls_iterations,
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
            s, gg_ = _tile(sc, g, b)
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
