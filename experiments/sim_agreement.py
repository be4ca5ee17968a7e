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

Settings are the `Config` fields, parsed by `gg.config.parse_config`: `--preset cpu|net|gpu`,
`--set field=value` for any field, and `--field-name value` for every field (the flags of the
earlier parser; their old "negative keeps the default" values still mean that, see
`LEGACY_UNSET`).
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

from gg.sim import DEFAULT_GRIPPER, Grasp6D, GripperSpec, mjcf, objects, scenes, trials
from gg.io import write_bytes_atomic
from gg.provenance import cpu_model
from gg.types import GGError

# 2-piece (13, 46, 49, 95), 3-piece (17) and 4-piece (8, 14, 22, 25, 34) test objects
CPU_OBJECTS = "13,46,49,95,17,8,14,22,25,34"


@dataclasses.dataclass
class Config:
    """Settings of one agreement run (see the module docstring for the command).

    None in a physics, gripper or protocol field keeps the WorldSpec / DEFAULT_GRIPPER /
    DEFAULT_PROTOCOL value; `max_geom_pairs` / `max_contact_points` None disables that MJX
    contact cull (WorldSpec's meaning of None).
    """

    n_trials: int = 200
    grasps: str = "random"  # "random" (the stress set below) or a shipped model: "ggcnn_plus" | "ggcnn"
    grasps_per_scene: int = 1  # network grasps: the top-k peaks of each scene's nadir image (k > 1 often adds none)
    objects: str = CPU_OBJECTS  # comma list of test-split indices, or "all"
    scenes_per_object: int = 5
    offset: float = 0.02  # m, random grasps: uniform offset from the centre of mass in x and y
    min_width: float = 0.03  # m, random grasps: opening range
    max_width: float = 0.12
    seed: int = 0
    timestep: float | None = None  # s
    iterations: int | None = None
    ls_iterations: int | None = None
    impratio: float | None = None
    cone: str | None = None  # "elliptic" | "pyramidal"
    max_geom_pairs: int | None = mjcf.DEFAULT_WORLD.max_geom_pairs  # MJX contact culls (WorldSpec)
    max_contact_points: int | None = mjcf.DEFAULT_WORLD.max_contact_points
    max_batch: int | None = None  # MJX trials per call; None: a whole bucket
    mjx_impl: str = "jax"  # MJX's implementation: "jax" (run_trials backend "mjx") or "warp" (backend "warp")
    pad_spheres: str | None = None  # gripper pads "ROWSxCOLS" ("0x0": flat box pads)
    pad_protrusion: float | None = None  # m
    pad_backstop: bool | None = None
    close_time: float | None = None  # s, the trial protocol's close phase
    close_ramp: float | None = None  # fraction of the close over which the finger targets ramp
    c_perturb: str = "1e-6,1e-5,1e-4,1e-3"  # m, stds of the grasp-position noise of the C-vs-C noise-floor runs
    c_replicas: int = 5  # nudged C runs per std
    out: str = "results/sim_agreement_cpu"


# The three runs of the module docstring; "cpu" (the default) is the plain command.
PRESETS = {
    "cpu": {},
    "net": {"grasps": "ggcnn_plus", "scenes_per_object": 20, "out": "results/sim_agreement_net_cpu"},
    "gpu": {"objects": "all", "n_trials": 2000, "out": "results/sim_agreement_gpu"},
}

# The earlier parser's "keep the default" values, per flag: a flag given one of them is unset (None).
# For the culls the old -1 meant "disabled", which is None as well.
LEGACY_UNSET = {
    **{f: "negative" for f in ("timestep", "iterations", "ls_iterations", "impratio", "pad_protrusion",
                               "pad_backstop", "close_time", "close_ramp", "max_geom_pairs", "max_contact_points")},
    "cone": "empty", "pad_spheres": "empty", "max_batch": "zero",
}


def _is_legacy_unset(rule: str, text: str) -> bool:
    if rule == "empty":
        return text.strip() == ""
    try:
        v = float(text)
    except ValueError:
        return False
    return v < 0 if rule == "negative" else v == 0


def legacy_argv(argv: list[str]) -> list[str]:
    """`argv` with the old sentinel values of `LEGACY_UNSET`'s flags spelled "none" (unset)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        flag, eq, val = a.partition("=")
        field = flag[2:].replace("-", "_") if flag.startswith("--") else ""
        if field in LEGACY_UNSET:
            if eq:
                a = flag + "=none" if _is_legacy_unset(LEGACY_UNSET[field], val) else a
            elif i + 1 < len(argv) and _is_legacy_unset(LEGACY_UNSET[field], argv[i + 1]):
                out += [a, "none"]
                i += 2
                continue
        out.append(a)
        i += 1
    return out


def check(cfg: Config) -> Config:
    """`cfg` if its values are usable, else a GGError naming the field."""
    if cfg.mjx_impl not in ("jax", "warp"):
        raise GGError(f"mjx_impl must be jax or warp, got {cfg.mjx_impl!r}")
    for name in ("timestep", "impratio", "close_time", "pad_protrusion", "close_ramp"):
        v, positive = getattr(cfg, name), name in ("timestep", "impratio", "close_time")
        if v is not None and not (v > 0 if positive else v >= 0):
            raise GGError(f"{name} must be {'>' if positive else '>='} 0 or none (the default), got {v}")
    for name in ("iterations", "ls_iterations", "max_geom_pairs", "max_contact_points", "max_batch"):
        v = getattr(cfg, name)
        if v is not None and v < (1 if name == "max_batch" else 0):
            raise GGError(f"{name} must be >= {1 if name == 'max_batch' else 0} or none, got {v}")
    if cfg.n_trials < 1 or cfg.scenes_per_object < 1 or cfg.c_replicas < 0:
        raise GGError(f"need n_trials >= 1, scenes_per_object >= 1, c_replicas >= 0; got {cfg.n_trials}, "
                      f"{cfg.scenes_per_object}, {cfg.c_replicas}")
    return cfg


def parse_config(cls=Config, doc: str = __doc__, argv: list[str] | None = None, presets=None):
    """A `cls` config (Config or a script's subclass) from the command line, by `gg.config.parse_config`.

    Every field has its `--field-name` flag (an alias of `--set field=...`), so the earlier
    parser's command lines give the same settings; `legacy_argv` maps its sentinels.
    """
    from gg.config import parse_config as parse

    argv = legacy_argv(list(sys.argv[1:] if argv is None else argv))
    aliases = {f.name.replace("_", "-"): f.name for f in dataclasses.fields(cls)}
    cfg, _ = parse(cls, presets or {"default": {}}, argv, description=doc.splitlines()[0], aliases=aliases)
    return cfg


def world_of(cfg: Config) -> mjcf.WorldSpec:
    over = {k: getattr(cfg, k) for k in ("timestep", "iterations", "ls_iterations", "impratio", "cone")
            if getattr(cfg, k) is not None}
    return dataclasses.replace(mjcf.DEFAULT_WORLD, **over, max_geom_pairs=cfg.max_geom_pairs,
                               max_contact_points=cfg.max_contact_points)


def protocol_of(cfg: Config) -> trials.Protocol:
    over = {k: getattr(cfg, k) for k in ("close_time", "close_ramp") if getattr(cfg, k) is not None}
    return dataclasses.replace(trials.DEFAULT_PROTOCOL, **over)


def gripper_of(cfg: Config) -> GripperSpec:
    over = {}
    if cfg.pad_spheres is not None:
        try:
            over["pad_spheres"] = tuple(int(v) for v in cfg.pad_spheres.lower().split("x"))
        except ValueError:
            raise GGError(f"pad_spheres must be ROWSxCOLS, e.g. 3x2, got {cfg.pad_spheres!r}") from None
    if cfg.pad_protrusion is not None:
        over["pad_protrusion"] = cfg.pad_protrusion
    if cfg.pad_backstop is not None:
        over["pad_backstop"] = bool(cfg.pad_backstop)
    return dataclasses.replace(DEFAULT_GRIPPER, **over)


def load_test_objects(spec: str) -> list:
    if spec == "all":
        return objects.load_objects("test")
    return objects.load_objects("test", indices=[int(i) for i in spec.split(",")])


def top_down_grasps(sc, n, rng, cfg: Config) -> tuple[np.ndarray, Grasp6D]:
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
    g = Grasp6D(np.array(pos, np.float32), np.array(rot, np.float32), np.array(width, np.float32))
    return ids, g


def network_grasps(sc, n, cfg: Config) -> tuple[np.ndarray, Grasp6D]:
    """The benchmark's own grasps: a shipped model's top-k top-down grasps on each scene's nadir
    image (the 0.5 m, 40° camera of the headline's close column, within the weights' training
    range), executed top-down; the first n of them, scene-major. Returns (scene ids, grasps).
    The stored results/sim_agreement_*net* files were made with the earlier weights and their
    3× zoomed 1.5 m camera."""
    from gg.nets.postprocess import predict_grasp
    from gg.nets.pretrained import load_pretrained
    from gg.sim import Camera, grasps_from_pixels, render_depth, scene_targets

    camera = Camera(height=300, width=300, distance_m=0.5)
    arch, params = load_pretrained(cfg.grasps)
    depth = np.asarray(render_depth(sc, camera))
    g = predict_grasp(arch, params, depth, k=cfg.grasps_per_scene)
    ids, slot = np.nonzero(np.asarray(g.valid, bool))
    if len(ids) < n:
        raise SystemExit(f"{cfg.grasps} predicts {len(ids)} grasps on {len(sc)} scenes, fewer than --n-trials {n}: "
                         f"raise --grasps-per-scene or --scenes-per-object")
    ids, slot = ids[:n], slot[:n]
    pick = lambda a: np.asarray(a)[ids, slot]  # noqa: E731
    grasps = grasps_from_pixels(depth[ids], pick(g.row), pick(g.col), pick(g.angle), pick(g.width_px), camera,
                                targets=scene_targets(sc.take(ids), camera), mode="top_down")
    return ids, grasps


def trial_scenes(cfg: Config, key) -> scenes.Scenes:
    """The scenes the trials of cfg are drawn from (fold_in(key, 0) drops them)."""
    return scenes.make_scenes(load_test_objects(cfg.objects), cfg.scenes_per_object, jax.random.fold_in(key, 0),
                              world=world_of(cfg))


def trial_grasps(sc, rng, cfg: Config) -> tuple[np.ndarray, Grasp6D]:
    """The n_trials (scene ids, grasps) of cfg.grasps: the random stress set or a model's."""
    if cfg.grasps == "random":
        return top_down_grasps(sc, cfg.n_trials, rng, cfg)
    return network_grasps(sc, cfg.n_trials, cfg)


def c_noise_floor(sub, grasps: Grasp6D, success: np.ndarray, key, rng, cfg: Config, *, protocol, gripper,
                  world) -> dict:
    """MuJoCo C against itself: the trials rerun with the grasp positions moved by N(0, sigma)
    metres, cfg.c_replicas times for each sigma of cfg.c_perturb. Returns {sigma: (T,) int, how
    many of its reruns flipped each trial's verdict `success` (T,) bool}."""
    flips = {}
    for sigma in (float(v) for v in cfg.c_perturb.split(",")):
        flips[sigma] = np.zeros(len(success), int)
        for _ in range(cfg.c_replicas):
            noise = rng.normal(0.0, sigma, grasps.position.shape).astype(np.float32)
            nudged = Grasp6D(grasps.position + noise, grasps.rotation, grasps.width)
            rerun = trials.run_trials(sub, nudged, key, backend="c", protocol=protocol, gripper=gripper, world=world)
            flips[sigma] += rerun.success != success
    return flips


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


def write_report(out: dict, stem: str, markdown_fn) -> None:
    """`<stem>.json` (out) and `<stem>.md` (markdown_fn(out)), each written atomically."""
    write_bytes_atomic(stem + ".json", json.dumps(out, indent=1).encode())
    write_bytes_atomic(stem + ".md", markdown_fn(out).encode())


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
    for backend in ("c", "mjx"):
        name = "warp" if backend == "mjx" and cfg.mjx_impl == "warp" else backend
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
    c, x = res["c"], res["mjx"]
    same = c.success == x.success
    flips = c_noise_floor(sub, grasps, c.success, jax.random.fold_in(key, 1), rng, cfg, protocol=protocol,
                          gripper=gripper, world=world)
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
