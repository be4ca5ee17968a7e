"""MJX vs MuJoCo C: do both backends give the same grasp verdicts? (issue 3, validation)

Runs `n_trials` top-down grasps over random_urdfs test objects with both backends and reports
the fraction of identical verdicts (target >= 97 % on >= 200 trials) and every disagreement,
as JSON and Markdown (`<out>.json`, `<out>.md`) with the machine's CPU model and versions.

    python experiments/sim_agreement.py                       # CPU run: results/sim_agreement_cpu.{json,md}
    python experiments/sim_agreement.py --grasps ggcnn_plus --scenes-per-object 20 --out results/sim_agreement_net_cpu
    python experiments/sim_agreement.py --objects all --n-trials 2000 --out results/sim_agreement_gpu

`--objects` is a comma list of indices into the sorted test split, or "all" (the 100 test
objects, all four slot buckets). The CPU default takes the 2-piece
and 4-piece test objects (two MJX structures, 2 and 4 slots) because an 8-slot structure takes
~5 min to compile on 2 CPU cores; on a GPU use "all".

Grasps: for each scene, a top-down grasp aimed at the object's centre of mass (x, y) plus
uniform ±`offset` m, at the surface point found by a downward ray (MuJoCo C `mj_ray`), with a
uniform yaw and an opening uniform in [`min_width`, `max_width`]; a mix of successes and
failures of every kind, so that the agreement is not measured on easy cases only (the "stress
set"). `--grasps ggcnn_plus` (or `ggcnn`) takes the benchmark's own grasps instead: the shipped
model's top-1 grasp on each scene's nadir image, executed top-down (`--scenes-per-object 20` gives
the 200 scenes).
The noise floor: the same trials in MuJoCo C with the grasp positions nudged by N(0, sigma) for
each sigma of `--c-perturb` (`--c-replicas` runs each) measure how chaotic the trial set itself
is; "robust" trials are those whose C verdict no nudge flipped, and the report gives MJX's
agreement on them apart (disagreements there are the engines', not the trials' chaos).
`--mjx-impl warp` compares MJX's Warp implementation (run_trials backend "warp", MuJoCo Warp's
own collision detection; needs `mujoco-mjx[warp]`) with C instead of its JAX implementation.
Physics overrides (`--timestep`, `--impratio`, ...) apply to scene generation and to both
backends; an unset one (None) keeps the WorldSpec / DEFAULT_GRIPPER / DEFAULT_PROTOCOL value.

Settings are the `gg.sim.agreement.Config` fields (that module states the trial set's rule),
parsed by `gg.config.parse_config`: `--preset cpu|net|gpu`, `--set field=value` for any field,
and `--field-name value` for every field (the flags of the earlier parser; their old "negative
keeps the default" values still mean that, see `gg.sim.agreement.LEGACY_UNSET`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time

import jax
import mujoco
import numpy as np

from gg.progress import make_bar
from gg.provenance import cpu_model
from gg.sim import trials
from gg.sim.agreement import (Config, c_noise_floor, check, gripper_of, parse_config, protocol_of, trial_grasps,
                              trial_scenes, world_of, write_report)
from gg.types import GGError
from configs.sim_agreement import PRESETS


def markdown(out: dict) -> str:
    cfg = out["config"]
    lines = [
        "# MJX vs MuJoCo C grasp verdicts",
        "",
        f"Machine: {out['machine']['cpu']} ({out['machine']['cores']} cores), jax {out['machine']['jax']}, "
        f"mujoco {out['machine']['mujoco']}, MJX ({cfg.get('mjx_impl', 'jax')} implementation) "
        f"on {out['machine']['jax_devices']} "
        f"({'float64: JAX_ENABLE_X64=1' if out['machine'].get('x64') else 'float32'}, "
        f"matmul precision {out['machine'].get('matmul_precision', 'None')}).",
        f"Objects: test split {cfg['objects']} ({out['n_objects']} objects, MJX structures "
        f"{out['slots']} slots), {cfg['scenes_per_object']} scenes each, {cfg['n_trials']} top-down trials.",
        f"Physics: {json.dumps(out['world'])}",
        f"Gripper: {json.dumps(out['gripper'])}",
        f"Protocol: {json.dumps(out['protocol'])}",
        "",
        f"**Verdict agreement: {out['n_agree']}/{cfg['n_trials']} = {100 * out['agreement']:.1f} %** "
        f"(stage agreement {100 * out['stage_agreement']:.1f} %).",
        "",
        f"Noise floor: MuJoCo C against itself with the grasp positions moved by N(0, sigma), "
        f"{cfg['c_replicas']} runs per sigma, identical verdicts: "
        + ", ".join(f"{s} m: {100 * a:.1f} %" for s, a in out["c_self_agreement"].items()) + ". "
        f"Robust trials (no nudge flipped their C verdict): {out['n_robust']}; "
        f"MJX agrees with C on {100 * out['robust_agreement']:.1f} % of them.",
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
        n_nudges = len(out["c_self_agreement"]) * cfg["c_replicas"]
        lines += [f"| trial | object | scene | width (m) | C stage | MJX stage | C nudges flipped (of {n_nudges}) "
                  "| C final COM | MJX final COM |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for d in out["disagreements"]:
            lines.append(
                f"| {d['trial']} | {d['object']} | {d['scene']} | {d['width']:.3f} | {d['c_stage']} | "
                f"{d['mjx_stage']} | {d['c_flips']} | {d['c_final']} | {d['mjx_final']} |"
            )
    return "\n".join(lines) + "\n"


def main(cfg: Config) -> dict:
    check(cfg)
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.key(cfg.seed)
    world, gripper, protocol = world_of(cfg), gripper_of(cfg), protocol_of(cfg)
    t0 = time.perf_counter()
    sc = trial_scenes(cfg, key)
    t_scenes = time.perf_counter() - t0
    objs = sc.objects
    ids, grasps = trial_grasps(sc, rng, cfg)
    sub = sc.take(ids)
    out = {
        "config": dataclasses.asdict(cfg),
        "machine": dict(
            cpu=cpu_model(), cores=os.cpu_count(), jax=jax.__version__, mujoco=mujoco.__version__,
            jax_devices=f"{jax.device_count()} x {jax.devices()[0].device_kind}",
            x64=bool(jax.config.jax_enable_x64),
            matmul_precision=str(jax.config.jax_default_matmul_precision),
        ),
        "world": world.to_dict(),
        "gripper": gripper.to_dict(),
        "protocol": protocol.to_dict(),
        "n_objects": len(objs),
        "slots": sorted({trials.piece_bucket(len(o.pieces)) for o in objs}),
        "scene_time_s": t_scenes,
    }
    res = {}
    # the three long runs: the trials in C, in MJX (or Warp), then C's noise floor
    bar = make_bar(enabled=True, desc="sim_agreement", unit="run", total=3)  # stderr, terminals only
    for backend in ("c", "mjx"):
        name = "warp" if backend == "mjx" and cfg.mjx_impl == "warp" else backend
        bar.set_postfix_str(f"{name} trials")
        log = trials.runner(name, protocol=protocol, gripper=gripper, world=world).compile_log
        n_log = len(log)
        t0 = time.perf_counter()
        res[backend] = trials.run_trials(
            sub, grasps, jax.random.fold_in(key, 1), backend=name,
            protocol=protocol, gripper=gripper, world=world, max_batch=cfg.max_batch,
        )
        out[f"{backend}/time_s"] = time.perf_counter() - t0
        out[f"{backend}/metrics"] = trials.stage_counts(res[backend])
        if backend == "mjx":
            out["mjx_compiles"] = [
                (dataclasses.asdict(s) if dataclasses.is_dataclass(s) else list(s), t)
                for s, t in log[n_log:]
            ]
        bar.update(1)
    c, x = res["c"], res["mjx"]
    same = c.success == x.success
    bar.set_postfix_str("C noise floor")
    flips = c_noise_floor(sub, grasps, c.success, jax.random.fold_in(key, 1), rng, cfg, protocol=protocol,
                          gripper=gripper, world=world)
    bar.update(1)
    bar.close()
    robust = np.all([f == 0 for f in flips.values()], axis=0)
    out["c_self_agreement"] = {f"{s:g}": float(1.0 - f.mean() / cfg.c_replicas) for s, f in flips.items()}
    out["n_robust"] = int(robust.sum())
    out["robust_agreement"] = float(same[robust].mean()) if robust.any() else float("nan")
    c_flips = np.sum(list(flips.values()), axis=0)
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
            c_flips=int(c_flips[i]),
        )
        for i in np.nonzero(~same)[0]
    ]
    if cfg.out:
        write_report(out, cfg.out, markdown)
    return out


if __name__ == "__main__":
    try:
        r = main(parse_config(Config, __doc__, presets=PRESETS))
    except GGError as e:
        sys.exit(f"sim_agreement: error: {e}")
    print(json.dumps({k: v for k, v in r.items() if k != "disagreements"}, indent=1))
    print(f"agreement {r['agreement']:.3f} on {r['config']['n_trials']} trials; disagreements:")
    for d in r["disagreements"]:
        print(" ", d)
