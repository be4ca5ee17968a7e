"""MJX vs MuJoCo C: do both backends give the same grasp verdicts? (issue 3, validation)

Runs `n_trials` top-down grasps over random_urdfs test objects with both backends and reports
the fraction of identical verdicts (target >= 97 % on >= 200 trials) and every disagreement,
as JSON and Markdown (`<out>.json`, `<out>.md`) with the machine's CPU model and versions.

    python experiments/sim_agreement.py                       # CPU run: results/sim_agreement_cpu.{json,md}
    python experiments/sim_agreement.py --objects all --n-trials 2000 --out results/sim_agreement_gpu

`--objects` is a comma list of indices into the sorted test split, or "all" (the 100 test
objects, all four slot buckets). The CPU default takes the 2-piece
and 4-piece test objects (two MJX structures, 2 and 4 slots) because an 8-slot structure takes
~5 min to compile on 2 CPU cores; on a GPU use "all".

Grasps: for each scene, a top-down grasp aimed at the object's centre of mass (x, y) plus
uniform ±`offset` m, at the surface point found by a downward ray (MuJoCo C `mj_ray`), with a
uniform yaw and an opening uniform in [`min_width`, `max_width`]; a mix of successes and
failures of every kind, so that the agreement is not measured on easy cases only.
Physics overrides (`--timestep`, `--impratio`, ...) apply to scene generation and to both
backends; a negative value keeps the WorldSpec default.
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

from gg.sim import DEFAULT_GRIPPER, Grasp, GripperSpec, mjcf, objects, scenes, trials
from gg.provenance import cpu_model

# 2-piece (13, 46, 49, 95), 3-piece (17) and 4-piece (8, 14, 22, 25, 34) test objects
CPU_OBJECTS = "13,46,49,95,17,8,14,22,25,34"


@dataclasses.dataclass
class Config:
    """Settings of one agreement run (see the module docstring for the command)."""

    n_trials: int = 200
    objects: str = CPU_OBJECTS
    scenes_per_object: int = 5
    offset: float = 0.02
    min_width: float = 0.03
    max_width: float = 0.12
    seed: int = 0
    timestep: float = -1.0
    iterations: int = -1
    ls_iterations: int = -1
    impratio: float = -1.0
    max_geom_pairs: int = mjcf.DEFAULT_WORLD.max_geom_pairs  # MJX contact culls (WorldSpec); -1 disables
    max_contact_points: int = mjcf.DEFAULT_WORLD.max_contact_points
    max_batch: int = 0  # MJX trials per call, 0 = a whole bucket
    pad_spheres: str = ""  # gripper pads "ROWSxCOLS" ("0x0": flat box pads); "" keeps DEFAULT_GRIPPER's
    pad_protrusion: float = -1.0  # m; negative keeps DEFAULT_GRIPPER's
    pad_backstop: int = -1  # 1 / 0; negative keeps DEFAULT_GRIPPER's
    c_perturb: float = 1e-5  # m, std of the grasp-position noise of the C-vs-C noise-floor run
    out: str = "results/sim_agreement_cpu"


def world_of(cfg: Config) -> mjcf.WorldSpec:
    w = mjcf.DEFAULT_WORLD
    over = {
        k: getattr(cfg, k) for k in ("timestep", "iterations", "ls_iterations", "impratio") if getattr(cfg, k) >= 0
    }
    return dataclasses.replace(
        w, **over,
        max_geom_pairs=None if cfg.max_geom_pairs < 0 else cfg.max_geom_pairs,
        max_contact_points=None if cfg.max_contact_points < 0 else cfg.max_contact_points,
    )


def gripper_of(cfg: Config) -> GripperSpec:
    over = {}
    if cfg.pad_spheres:
        over["pad_spheres"] = tuple(int(v) for v in cfg.pad_spheres.lower().split("x"))
    if cfg.pad_protrusion >= 0:
        over["pad_protrusion"] = cfg.pad_protrusion
    if cfg.pad_backstop >= 0:
        over["pad_backstop"] = bool(cfg.pad_backstop)
    return dataclasses.replace(DEFAULT_GRIPPER, **over)


def load_test_objects(spec: str) -> list:
    if spec == "all":
        return objects.load_objects("test")
    return objects.load_objects("test", indices=[int(i) for i in spec.split(",")])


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


def _write(path: str, text: str) -> None:
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def markdown(out: dict) -> str:
    cfg = out["config"]
    lines = [
        "# MJX vs MuJoCo C grasp verdicts",
        "",
        f"Machine: {out['machine']['cpu']} ({out['machine']['cores']} cores), jax {out['machine']['jax']}, "
        f"mujoco {out['machine']['mujoco']}, MJX on {out['machine']['jax_devices']} "
        f"({'float64: JAX_ENABLE_X64=1' if out['machine'].get('x64') else 'float32'}).",
        f"Objects: test split {cfg['objects']} ({out['n_objects']} objects, MJX structures "
        f"{out['slots']} slots), {cfg['scenes_per_object']} scenes each, {cfg['n_trials']} top-down trials.",
        f"Physics: {json.dumps(out['world'])}",
        f"Gripper: {json.dumps(out['gripper'])}",
        "",
        f"**Verdict agreement: {out['n_agree']}/{cfg['n_trials']} = {100 * out['agreement']:.1f} %** "
        f"(stage agreement {100 * out['stage_agreement']:.1f} %).",
        "",
        f"Noise floor: MuJoCo C against itself with the grasp positions moved by N(0, {cfg['c_perturb']:g} m): "
        f"{100 * out['c_self_agreement']:.1f} % identical verdicts.",
        "",
        f"Object centre of mass after the lift, C vs MJX: median {1e3 * out['com_lift_diff_m']['median']:.1f} mm, "
        f"90th percentile {1e3 * out['com_lift_diff_m']['p90']:.1f} mm. Diverged (unstable) trials: "
        + ", ".join(f"{b} {n}" for b, n in out["unstable"].items()) + ".",
        "",
        "| backend | success | time (s) |",
        "|---|---|---|",
    ]
    for b in ("c", "mjx"):
        lines.append(f"| {b} | {100 * out[f'{b}/metrics']['sim/success']:.1f} % | {out[f'{b}/time_s']:.1f} |")
    lines += ["", "Stages (C rows, MJX columns):", "", "| C \\ MJX | " + " | ".join(trials.STAGE_NAMES) + " |",
              "|---" * (len(trials.STAGE_NAMES) + 1) + "|"]
    for i, name in enumerate(trials.STAGE_NAMES):
        lines.append(f"| {name} | " + " | ".join(str(v) for v in out["stage_confusion"][i]) + " |")
    lines += ["", f"Disagreements ({len(out['disagreements'])}):", ""]
    if out["disagreements"]:
        lines += ["| trial | object | scene | width (m) | C stage | MJX stage | C final COM | MJX final COM |",
                  "|---|---|---|---|---|---|---|---|"]
        for d in out["disagreements"]:
            lines.append(
                f"| {d['trial']} | {d['object']} | {d['scene']} | {d['width']:.3f} | {d['c_stage']} | "
                f"{d['mjx_stage']} | {d['c_final']} | {d['mjx_final']} |"
            )
    return "\n".join(lines) + "\n"


def main(cfg: Config) -> dict:
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.key(cfg.seed)
    world, gripper = world_of(cfg), gripper_of(cfg)
    objs = load_test_objects(cfg.objects)
    t0 = time.perf_counter()
    sc = scenes.make_scenes(objs, cfg.scenes_per_object, jax.random.fold_in(key, 0), world=world)
    t_scenes = time.perf_counter() - t0
    ids, grasps = top_down_grasps(sc, cfg.n_trials, rng, cfg)
    sub = scenes.Scenes(sc.objects, sc.object_index[ids], sc.position[ids], sc.quaternion[ids], sc.seed[ids], sc.settings)
    out = {
        "config": dataclasses.asdict(cfg),
        "machine": dict(
            cpu=cpu_model(), cores=os.cpu_count(), jax=jax.__version__, mujoco=mujoco.__version__,
            jax_devices=f"{jax.device_count()} x {jax.devices()[0].device_kind}",
            x64=bool(jax.config.jax_enable_x64),
        ),
        "world": world.to_dict(),
        "gripper": gripper.to_dict(),
        "n_objects": len(objs),
        "slots": sorted({trials._bucket(len(o.pieces)) for o in objs}),
        "scene_time_s": t_scenes,
    }
    res = {}
    for backend in ("c", "mjx"):
        n_log = len(trials.COMPILE_LOG)
        t0 = time.perf_counter()
        res[backend] = trials.run_trials(
            sub, grasps, jax.random.fold_in(key, 1), backend=backend, gripper=gripper, world=world,
            max_batch=cfg.max_batch or None,
        )
        out[f"{backend}/time_s"] = time.perf_counter() - t0
        out[f"{backend}/metrics"] = trials.stage_counts(res[backend])
        if backend == "mjx":
            out["mjx_compiles"] = [(dataclasses.asdict(s), t) for s, t in trials.COMPILE_LOG[n_log:]]
    c, x = res["c"], res["mjx"]
    # The noise floor: MuJoCo C against itself, grasp positions moved by ~c_perturb metres.
    nudged = Grasp(grasps.position + rng.normal(0.0, cfg.c_perturb, grasps.position.shape).astype(np.float32),
                   grasps.rotation, grasps.width)
    c2 = trials.run_trials(sub, nudged, jax.random.fold_in(key, 1), backend="c", gripper=gripper, world=world)
    out["c_self_agreement"] = float((c.success == c2.success).mean())
    same = c.success == x.success
    out["n_agree"] = int(same.sum())
    out["agreement"] = float(same.mean())
    out["stage_agreement"] = float((c.stage == x.stage).mean())
    conf = np.zeros((len(trials.STAGE_NAMES),) * 2, int)
    np.add.at(conf, (c.stage, x.stage), 1)
    out["stage_confusion"] = conf.tolist()
    lift_diff = np.linalg.norm(c.com_lift - x.com_lift, axis=1)  # NaN where a backend diverged
    out["com_lift_diff_m"] = dict(median=float(np.nanmedian(lift_diff)), p90=float(np.nanpercentile(lift_diff, 90)))
    out["unstable"] = {b: int(np.sum(r.stage == trials.STAGE_UNSTABLE)) for b, r in res.items()}
    out["disagreements"] = [
        dict(
            trial=int(i), object=sub.objects[sub.object_index[i]].name, scene=int(ids[i]),
            c_stage=trials.STAGE_NAMES[c.stage[i]], mjx_stage=trials.STAGE_NAMES[x.stage[i]],
            c_final=c.com_final[i].round(3).tolist(), mjx_final=x.com_final[i].round(3).tolist(),
            c_lift=c.com_lift[i].round(3).tolist(), mjx_lift=x.com_lift[i].round(3).tolist(),
            c_gap=float(c.finger_gap[i]), mjx_gap=float(x.finger_gap[i]), width=float(grasps.width[i]),
        )
        for i in np.nonzero(~same)[0]
    ]
    if cfg.out:
        _write(cfg.out + ".json", json.dumps(out, indent=1))
        _write(cfg.out + ".md", markdown(out))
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
