"""MJX vs MuJoCo C: do both backends give the same grasp verdicts? (issue 3, validation)

Runs `n_trials` top-down grasps over random_urdfs test objects with both backends and reports
the fraction of identical verdicts (target >= 97 % on >= 200 trials) and every disagreement.

    python experiments/sim_agreement.py --n-trials 200 --out results/sim_agreement.json

Grasps: for each scene, a top-down grasp aimed at the object's centre of mass (x, y) plus
uniform ±`offset` m, at the surface point found by a downward ray (MuJoCo C `mj_ray`), with a
uniform yaw and an opening uniform in [`min_width`, `max_width`]; a mix of successes and
failures of every kind, so that the agreement is not measured on easy cases only.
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

from gg.sim import Grasp, mjcf, objects, scenes, trials


@dataclasses.dataclass
class Config:
    n_trials: int = 200
    n_objects: int = 20
    scenes_per_object: int = 5
    offset: float = 0.02
    min_width: float = 0.03
    max_width: float = 0.12
    seed: int = 0
    max_geom_pairs: int = 3  # MJX contact culls (WorldSpec); -1 disables
    max_contact_points: int = 32
    out: str = "results/sim_agreement.json"


def top_down_grasps(sc, n, rng, cfg: Config) -> tuple[np.ndarray, Grasp]:
    """n top-down grasps on scenes drawn round-robin from `sc`; returns (scene ids, grasps)."""
    ids = np.arange(n) % len(sc)
    pos, rot, width = [], [], []
    models = {}
    for i in ids:
        o = int(sc.object_index[i])
        if o not in models:
            models[o] = mjcf.build_model(sc.objects[o], with_gripper=False)
        m = models[o]
        d = mujoco.MjData(m)
        d.qpos[:3], d.qpos[3:7] = sc.position[i], sc.quaternion[i]
        mujoco.mj_forward(m, d)
        xy = sc.position[i, :2] + rng.uniform(-cfg.offset, cfg.offset, 2)
        geomid = np.zeros(1, np.int32)
        dist = mujoco.mj_ray(m, d, np.array([xy[0], xy[1], 1.0]), np.array([0, 0, -1.0]), None, 1, -1, geomid)
        z = 1.0 - dist if dist >= 0 else 0.0
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        c, s = np.cos(yaw), np.sin(yaw)
        x_axis = np.array([c, s, 0.0])
        z_axis = np.array([0.0, 0.0, -1.0])
        rot.append(np.stack([x_axis, np.cross(z_axis, x_axis), z_axis], axis=1))
        pos.append([xy[0], xy[1], z])
        width.append(rng.uniform(cfg.min_width, cfg.max_width))
    g = Grasp(np.array(pos, np.float32), np.array(rot, np.float32), np.array(width, np.float32))
    return ids, g


def main(cfg: Config) -> dict:
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.key(cfg.seed)
    objs = objects.load_objects("test", max_objects=cfg.n_objects)
    t0 = time.perf_counter()
    sc = scenes.make_scenes(objs, cfg.scenes_per_object, jax.random.fold_in(key, 0))
    t_scenes = time.perf_counter() - t0
    ids, grasps = top_down_grasps(sc, cfg.n_trials, rng, cfg)
    sub = scenes.Scenes(sc.objects, sc.object_index[ids], sc.position[ids], sc.quaternion[ids], sc.seed[ids], sc.settings)
    out = {"config": dataclasses.asdict(cfg), "scene_time_s": t_scenes}
    world = dataclasses.replace(
        mjcf.DEFAULT_WORLD,
        max_geom_pairs=None if cfg.max_geom_pairs < 0 else cfg.max_geom_pairs,
        max_contact_points=None if cfg.max_contact_points < 0 else cfg.max_contact_points,
    )
    res = {}
    for backend in ("c", "mjx"):
        t0 = time.perf_counter()
        res[backend] = trials.run_trials(sub, grasps, jax.random.fold_in(key, 1), backend=backend, world=world)
        out[f"{backend}/time_s"] = time.perf_counter() - t0
        out[f"{backend}/metrics"] = trials.stage_counts(res[backend])
    c, x = res["c"], res["mjx"]
    same = c.success == x.success
    out["agreement"] = float(same.mean())
    out["stage_agreement"] = float((c.stage == x.stage).mean())
    out["mjx_compiles"] = [(dataclasses.asdict(s), t) for s, t in trials.COMPILE_LOG]
    out["disagreements"] = [
        dict(
            trial=int(i), object=sub.objects[sub.object_index[i]].name, scene=int(ids[i]),
            c_stage=trials.STAGE_NAMES[c.stage[i]], mjx_stage=trials.STAGE_NAMES[x.stage[i]],
            c_final=c.com_final[i].round(4).tolist(), mjx_final=x.com_final[i].round(4).tolist(),
            width=float(grasps.width[i]),
        )
        for i in np.nonzero(~same)[0]
    ]
    if cfg.out:
        os.makedirs(os.path.dirname(cfg.out) or ".", exist_ok=True)
        tmp = cfg.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(out, f, indent=1)
        os.replace(tmp, cfg.out)
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Config):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default)
    r = main(Config(**vars(p.parse_args())))
    print(json.dumps({k: v for k, v in r.items() if k != "disagreements"}, indent=1))
    print(f"agreement {r['agreement']:.3f} on {r['config']['n_trials']} trials; disagreements:")
    for d in r["disagreements"]:
        print(" ", d)
