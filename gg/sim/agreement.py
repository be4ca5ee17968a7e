"""The MJX-vs-MuJoCo-C agreement trial sets: their settings, scenes and grasps, and their checks.

Shared by experiments/sim_agreement.py (both engines end to end, and C against itself),
experiments/sim_divergence.py (one step of each from the same state) and
experiments/sim_pictures.py (frames of the same kind of grasp), so that every script runs the very
same trials for the same `Config`:

- scenes: `scenes_per_object` resting scenes of each `objects` test object, dropped with
  `fold_in(key(seed), 0)` under the run's physics (`world_of`);
- grasps (`grasps="random"`, the "stress set"): for each scene, round-robin, a top-down grasp
  aimed at the object's centre of mass (x, y) plus uniform ±`offset` m, at the surface point found
  by a downward ray (MuJoCo C `mj_ray`), with a uniform yaw in [-pi/2, pi/2) and an opening uniform
  in [`min_width`, `max_width`] m, drawn from `default_rng(seed)` in that order per trial; or
  (`grasps="ggcnn_plus" | "ggcnn"`) a shipped model's top-k grasps on each scene's nadir image,
  executed top-down;
- the trials run with `fold_in(key(seed), 1)` under `protocol_of` / `gripper_of` / `world_of`.

A None physics, gripper or protocol field keeps the WorldSpec / DEFAULT_GRIPPER /
DEFAULT_PROTOCOL value. `diverge` and `contact_counts` compare the two engines one step at a
time from the same state (experiments/sim_divergence.py). Not imported by `gg.sim` itself (it
pulls in the object set and, for network grasps, the nets).
"""

from __future__ import annotations

import dataclasses
import json
import sys

import jax
import mujoco
import numpy as np

from gg.io import write_bytes_atomic
from gg.sim import colliders, mjcf, objects, scenes, trials
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.types import GGError, Grasp6D

# 2-piece (13, 46, 49, 95), 3-piece (17) and 4-piece (8, 14, 22, 25, 34) test objects
CPU_OBJECTS = "13,46,49,95,17,8,14,22,25,34"


@dataclasses.dataclass
class Config:
    """Settings of one agreement trial set and run (experiments/sim_agreement.py's command line).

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
    """DEFAULT_WORLD with cfg's set physics fields; the two MJX culls are cfg's (None: no cull)."""
    over = {k: getattr(cfg, k) for k in ("timestep", "iterations", "ls_iterations", "impratio", "cone")
            if getattr(cfg, k) is not None}
    return dataclasses.replace(mjcf.DEFAULT_WORLD, **over, max_geom_pairs=cfg.max_geom_pairs,
                               max_contact_points=cfg.max_contact_points)


def protocol_of(cfg: Config) -> trials.Protocol:
    """DEFAULT_PROTOCOL with cfg's set close_time (s) and close_ramp (fraction of the close)."""
    over = {k: getattr(cfg, k) for k in ("close_time", "close_ramp") if getattr(cfg, k) is not None}
    return dataclasses.replace(trials.DEFAULT_PROTOCOL, **over)


def gripper_of(cfg: Config) -> GripperSpec:
    """DEFAULT_GRIPPER with cfg's set pad fields; a pad_spheres that is not "ROWSxCOLS" is a GGError."""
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
    """The test-split objects of `spec`: a comma list of indices into the sorted split, or "all"."""
    if spec == "all":
        return objects.load_objects("test")
    return objects.load_objects("test", indices=[int(i) for i in spec.split(",")])


def surface_height(sc, i: int, xy, models: dict) -> float:
    """World z (m) where a ray straight down from (x, y, 1 m) first meets scene i's object or the
    table; 0 when it meets nothing. `models` caches one MuJoCo model per object index."""
    o = int(sc.object_index[i])
    if o not in models:
        models[o] = mjcf.build_model(sc.objects[o], with_gripper=False)
    m = models[o]
    d = mujoco.MjData(m)
    d.qpos[:3], d.qpos[3:7] = sc.position[i], sc.quaternion[i]
    mujoco.mj_forward(m, d)
    dist = mujoco.mj_ray(m, d, np.array([xy[0], xy[1], 1.0]), np.array([0, 0, -1.0]), None, 1, -1,
                         np.zeros(1, np.int32))
    return 1.0 - dist if dist >= 0 else 0.0


def top_down_rotation(yaw: float) -> np.ndarray:
    """(3, 3) world rotation of a top-down grasp: closing axis x = (cos yaw, sin yaw, 0), approach
    z = (0, 0, -1), y = z × x (docs/conventions.md's columns)."""
    x_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    return np.stack([x_axis, np.cross(z_axis, x_axis), z_axis], axis=1)


def top_down_grasps(sc, n, rng, cfg: Config) -> tuple[np.ndarray, Grasp6D]:
    """n top-down grasps (the stress set of the module docstring) on scenes drawn round-robin from `sc`.

    Draws from `rng`, per grasp: the (x, y) offset, the yaw, the opening. Returns (scene ids (n,) int,
    Grasp6D of n: positions m in the world frame, rotations whose z axis points down, widths m).
    """
    ids = np.arange(n) % len(sc)
    pos, rot, width = [], [], []
    models = {}
    for i in ids:
        xy = sc.position[i, :2] + rng.uniform(-cfg.offset, cfg.offset, 2)
        z = surface_height(sc, int(i), xy, models)
        rot.append(top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2)))
        pos.append([xy[0], xy[1], z])
        width.append(rng.uniform(cfg.min_width, cfg.max_width))
    g = Grasp6D(np.array(pos, np.float32), np.array(rot, np.float32), np.array(width, np.float32))
    return ids, g


def network_grasps(sc, n, cfg: Config) -> tuple[np.ndarray, Grasp6D]:
    """The benchmark's own grasps: a shipped model's top-k top-down grasps on each scene's nadir
    image (the 0.5 m, 40° camera of the headline's close column, within the weights' training
    range), executed top-down; the first n of them, scene-major. Returns (scene ids (n,) int, Grasp6D of n).
    Fewer than n valid grasps is a SystemExit naming the flags to raise."""
    # the stored results/sim_agreement_*net* files were made with the earlier weights and their
    # 3x zoomed 1.5 m camera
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


def write_report(out: dict, stem: str, markdown_fn) -> None:
    """`<stem>.json` (out) and `<stem>.md` (markdown_fn(out)), each written atomically."""
    write_bytes_atomic(stem + ".json", json.dumps(out, indent=1).encode())
    write_bytes_atomic(stem + ".md", markdown_fn(out).encode())




# ------------------------------------------------ one step of each engine from the same state

KINDS = ("ground", "finger", "pad", "palm")
PHASES = ("approach", "close", "lift", "carry", "release", "settle")


def _kind(name: str) -> str | None:
    for k in KINDS:
        if name.startswith(k):
            return k
    return None


def contact_counts(names: list[str], pairs, dist) -> dict[str, int]:
    """Active contacts (dist < 0) of each kind of object pair; pairs: (C, 2) geom ids."""
    out = dict.fromkeys(KINDS, 0)
    for (a, b), d in zip(pairs, dist):
        if d >= 0:
            continue
        ka, kb = _kind(names[a]), _kind(names[b])
        k = ka if names[b].startswith("piece") else kb if names[a].startswith("piece") else None
        if k is not None:
            out[k] += 1
    return out


def diverge(m: mujoco.MjModel, qpos0: np.ndarray, controls: np.ndarray, ends: np.ndarray) -> dict:
    """One trial stepped in MuJoCo C, with one MJX step from C's state before every C step.

    m: a trial model (object, gripper, world) of `mjcf.build_model`; qpos0: (nq,) its initial state;
    controls: (S, 9) per step (`gg.sim.protocol.control_table`), the two finger targets, mocap
    position (3, m) and quaternion (4);
    ends: (6,) the cumulative step counts at the end of each of `PHASES`. Returns the largest and
    median one-step error of the object's velocity (max over its 6 dofs of |qvel_mjx - qvel_c|,
    m/s or rad/s) per phase, and per contact kind of `KINDS` the fraction of steps whose
    active-contact counts differ (`contact_counts`)."""
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    mx = colliders.put_model(m)  # as gg.sim.mjcf.make_object_batch builds the trials' models
    colliders.install()  # as the MJX trial runner steps them
    step = jax.jit(mjx.step)
    names = [m.geom(i).name for i in range(m.ngeom)]
    va = m.joint("object").dofadr[0]
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    err = np.zeros(len(controls))
    mismatch = {k: np.zeros(len(controls), bool) for k in KINDS}
    for k, c in enumerate(controls):
        d.ctrl[:], d.mocap_pos[0], d.mocap_quat[0] = c[:2], c[2:5], c[5:9]
        dx = step(mx, mjx.put_data(m, d))
        mujoco.mj_step(m, d)
        # both steps keep the contacts of their collision pass, made at the state before the step
        con = dx._impl.contact
        cx = contact_counts(names, np.stack([np.asarray(con.geom1), np.asarray(con.geom2)], 1), np.asarray(con.dist))
        cc = contact_counts(names, [(d.contact.geom1[j], d.contact.geom2[j]) for j in range(d.ncon)],
                            d.contact.dist[:d.ncon])
        for kind in KINDS:
            mismatch[kind][k] = cx[kind] != cc[kind]
        err[k] = np.abs(np.asarray(dx.qvel)[va:va + 6] - d.qvel[va:va + 6]).max()
    starts = np.r_[0, ends[:-1]]
    return dict(
        qvel_error_max={p: float(err[a:b].max()) for p, a, b in zip(PHASES, starts, ends)},
        qvel_error_median={p: float(np.median(err[a:b])) for p, a, b in zip(PHASES, starts, ends)},
        contact_mismatch={k: float(v.mean()) for k, v in mismatch.items()},
    )


