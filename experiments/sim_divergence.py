"""Where MJX and MuJoCo C part ways: one step of each from the same state, along C's trajectory (issue 3).

    python experiments/sim_divergence.py --trials 22,61,89      # trials of sim_agreement's stress set
    python experiments/sim_divergence.py --grasps ggcnn_plus --scenes-per-object 20 --trials 0,1,2

A trial run end to end in two engines mixes their differences with the trial's own chaos (see the
noise floor of experiments/sim_agreement.py). This script removes the chaos: it steps MuJoCo C
through the trial and, before every C step, copies C's state into MJX (`mjx.put_data`) and takes
one MJX step from it, so both engines start each step from the same state. It reports

- the one-step error of the object's velocity (max |qvel_mjx - qvel_c| over its 6 dofs, m/s or
  rad/s) per trial phase, and
- how often the two engines' contact sets differ at that state, per kind of pair (object-ground,
  object-finger box, object-pad sphere, object-palm): a different number of active contacts
  (distance < 0) of that kind.

Same trial set and settings as experiments/sim_agreement.py (gg.sim.agreement.Config, same flags); the
trial indices are those of its report. MJX runs one unbatched step at a time: about 20 s per
trial on 2 CPU cores. Writes `<out>.json` and `<out>.md`.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import mujoco
import numpy as np

from gg.provenance import cpu_model
from gg.sim import agreement as sa
from gg.sim import mjcf, trials
from gg.sim.agreement import KINDS, PHASES, diverge
from configs.sim_divergence import Config


def markdown(out: dict) -> str:
    lines = [
        "# MJX vs MuJoCo C, one step from the same state",
        "",
        f"Machine: {out['machine']}. Trial set: experiments/sim_agreement.py with grasps "
        f"{out['config']['grasps']!r}; trials {out['config']['trials']}.",
        "",
        "Largest one-step error of the object's velocity per phase (m/s or rad/s; float32 MJX):",
        "",
        "| trial | object | " + " | ".join(PHASES) + " |",
        "|---" * (len(PHASES) + 2) + "|",
    ]
    for t in out["trials"]:
        lines.append(f"| {t['trial']} | {t['object']} | "
                     + " | ".join(f"{t['qvel_error_max'][p]:.2g}" for p in PHASES) + " |")
    lines += ["", "Steps at which the engines' active contact counts differ, per kind of object pair:", "",
              "| trial | " + " | ".join(KINDS) + " |", "|---" * (len(KINDS) + 1) + "|"]
    for t in out["trials"]:
        lines.append(f"| {t['trial']} | " + " | ".join(f"{100 * t['contact_mismatch'][k]:.0f} %" for k in KINDS) + " |")
    return "\n".join(lines) + "\n"


def main(cfg: Config) -> dict:
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.key(cfg.seed)
    world, gripper = sa.world_of(cfg), sa.gripper_of(cfg)
    sc = sa.trial_scenes(cfg, key)
    ids, grasps = sa.trial_grasps(sc, rng, cfg)
    protocol = sa.protocol_of(cfg)
    prep = trials.prepare(grasps, jax.random.fold_in(key, 1), protocol=protocol, gripper=gripper, world=world)
    ends = np.cumsum(trials.phase_steps(protocol, world.timestep))
    out = {"config": dataclasses.asdict(cfg), "machine": f"{cpu_model()} ({os.cpu_count()} cores), mujoco "
           f"{mujoco.__version__}, jax {jax.__version__}", "trials": []}
    for t in (int(v) for v in cfg.trials.split(",")):
        i = int(ids[t])
        obj = sc.objects[int(sc.object_index[i])]
        m = mjcf.build_model(obj, gripper=gripper, world=world)
        q0 = trials.initial_qpos(m, sc.position[i], sc.quaternion[i], prep.pre[t], prep.quat[t],
                                 prep.q_open[t])
        row = dict(trial=t, object=obj.name, **diverge(m, q0, prep.controls[t], ends))
        print(json.dumps(row), flush=True)
        out["trials"].append(row)
    if cfg.out:
        sa.write_report(out, cfg.out, markdown)
    return out


if __name__ == "__main__":
    main(sa.parse_config(Config, __doc__))
