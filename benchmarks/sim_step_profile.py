"""Where an MJX grasp-trial step spends its time: smooth dynamics, collision, constraints, solver.

    python benchmarks/sim_step_profile.py --object box --batch 4096 --out results/gpu/step_profile.json

One trial of sim_throughput.py's box batch is stepped in MuJoCo C into its lift (the fingers
closed on the object, so that the contacts and the solver are as busy as they get), and that
state is copied to `--batch` worlds. Each stage is then timed as a cumulative prefix of
`mjx.step`, vmapped over the worlds and scanned over `--steps` repeats (each repeat takes the
previous one's output, so XLA cannot hoist the work out of the loop):

    smooth      kinematics, com_pos, crb, factor_m
    collision   + the narrow phase (gg.sim.colliders, or MJX's own under GG_STOCK_MJX_COLLIDERS=1)
    constraint  + make_constraint, transmission (the rest of fwd_position)
    dynamics    + fwd_velocity, fwd_actuation, fwd_acceleration (everything but the solver)
    forward     + the constraint solver (the whole mjx.forward)
    step        + the integrator (the whole mjx.step)

A stage's own cost is its time minus the previous stage's. `--max-contact-points`, `--cone` and
`--iterations` change the world as in sim_throughput.py (`--ls-iterations` and `--solver` too);
`--stages forward,step` times only those (an own cost is then against the previous stage timed);
`JAX_DEFAULT_MATMUL_PRECISION=highest` turns TF32 dots off on GPUs (the info block records which
precision ran).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import sim_sets  # noqa: E402  (the same object and grasp as the throughput benchmark)

from gg.io import write_bytes_atomic  # noqa: E402
from gg.sim import colliders, trials  # noqa: E402


def _stages():
    from mujoco import mjx  # pylint: disable=import-outside-toplevel
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth  # pylint: disable=import-outside-toplevel

    def smooth_fn(m, d):
        for f in (smooth.kinematics, smooth.com_pos, smooth.crb, smooth.factor_m):
            d = f(m, d)
        return d

    def collision_fn(m, d):
        return collision_driver.collision(m, smooth_fn(m, d))

    def constraint_fn(m, d):
        return smooth.transmission(m, constraint.make_constraint(m, collision_fn(m, d)))

    def dynamics_fn(m, d):
        d = constraint_fn(m, d)
        for f in (forward.fwd_velocity, forward.fwd_actuation, forward.fwd_acceleration):
            d = f(m, d)
        return d

    return dict(smooth=smooth_fn, collision=collision_fn, constraint=constraint_fn, dynamics=dynamics_fn,
                forward=mjx.forward, step=mjx.step)


def held_state(obj, world, after_steps: int):
    """(object batch, mj_model, mj_data) of one top-down trial of `obj` stepped `after_steps` steps in MuJoCo C."""
    batch = trials.runner("mjx", world=world).object_batch([obj], trials.piece_bucket(len(obj.pieces)))
    mjm = batch.mj_models[0]
    sc, g = sim_sets.top_down_set(obj, 1, world)
    prep = trials.prepare(g, jax.random.key(1), world=world)
    c = prep.controls[0]
    d = mujoco.MjData(mjm)
    d.qpos[:] = trials.initial_qpos(mjm, sc.position[0], sc.quaternion[0], prep.pre[0], prep.quat[0], prep.q_open[0])
    for k in range(min(after_steps, len(c))):
        d.ctrl[:], d.mocap_pos[0], d.mocap_quat[0] = c[k, :2], c[k, 2:5], c[k, 5:9]
        mujoco.mj_step(mjm, d)
    return batch, mjm, d


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="box")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=20, help="scanned repeats per timing")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--after", type=float, default=1.3, help="s of the trial to step in C first (1.3: the lift)")
    sim_sets.add_world_args(p)
    p.add_argument("--stages", default="",
                   help="comma list of stages to time (default: all); own costs need the previous one")
    p.add_argument("--out", default="")
    a = p.parse_args()
    if a.batch < 1 or a.steps < 1:
        raise SystemExit("--batch and --steps must be positive")

    world = sim_sets.world_from_args(a)
    obj = sim_sets.sim_object(a.object)
    batch, mjm, d = held_state(obj, world, int(round(a.after / world.timestep)))
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    m = batch.model_for(0)
    real = jax.dtypes.canonicalize_dtype(np.float64)
    dx = mjx.make_data(m).replace(
        qpos=jnp.asarray(d.qpos, real), qvel=jnp.asarray(d.qvel, real), ctrl=jnp.asarray(d.ctrl, real),
        mocap_pos=jnp.asarray(d.mocap_pos, real), mocap_quat=jnp.asarray(d.mocap_quat, real),
    )
    dxb = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (a.batch,) + x.shape) if isinstance(x, jax.Array) else x, dx)
    info = dict(
        object=obj.name, batch=a.batch, steps=a.steps, after_s=a.after, c_contacts=int(d.ncon),
        iterations=world.iterations, ls_iterations=world.ls_iterations, solver=world.solver, cone=world.cone,
        max_contact_points=world.max_contact_points,
        matmul_precision=str(jax.config.jax_default_matmul_precision), devices=[str(x) for x in jax.devices()],
        mjx_colliders="stock" if colliders.using_stock() else "gg.sim.colliders", jax=jax.__version__,
        mujoco=mujoco.__version__,
    )
    stages = _stages()
    colliders.install()  # as the MJX trial runner does (a no-op under GG_STOCK_MJX_COLLIDERS=1)
    wanted = a.stages.split(",") if a.stages else list(stages)
    if unknown := set(wanted) - set(stages):
        raise SystemExit(f"unknown stages {sorted(unknown)}; choose from {list(stages)}")
    rows, prev = [], 0.0
    for name, fn in stages.items():
        if name not in wanted:
            continue
        def run(mm, dd, fn=fn):
            body = lambda c, _: (jax.vmap(lambda z: fn(mm, z))(c), None)  # noqa: E731
            return jax.lax.scan(body, dd, None, length=a.steps)[0]

        f = jax.jit(run)
        t0 = time.perf_counter()
        jax.block_until_ready(f(m, dxb))
        compile_s = time.perf_counter() - t0
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(m, dxb))
            times.append((time.perf_counter() - t0) / a.steps)
        t = min(times)
        rows.append(dict(stage=name, ms_per_step=1e3 * t, own_ms=1e3 * (t - prev), compile_s=compile_s,
                         world_steps_per_s=a.batch / t))
        prev = t
        print(f"{name:>10}: {1e3 * t:8.3f} ms/step  own {rows[-1]['own_ms']:8.3f} ms  "
              f"{a.batch / t:12.0f} world-steps/s  (compile {compile_s:5.1f} s)", flush=True)
        if a.out:
            write_bytes_atomic(a.out, json.dumps(dict(info=info, rows=rows), indent=1).encode())
    print(json.dumps(info, indent=1))


if __name__ == "__main__":
    main()
