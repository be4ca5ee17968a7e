"""The default weights: sim-validated data -> GG-CNN and GG-CNN+ -> simulated success -> gg/weights/ (issue 6).

Stages (each resumable: rerun the same command after an interruption and it continues):

1. Scenes. `--objects` train-split objects of pybullet's random_urdfs (evenly spaced over the 900),
   `--scenes-per-object` resting poses each (`gg.sim.make_scenes`, MuJoCo C), stored in
   `<out>/scenes_train.h5`; the test-split scenes of stage 4 go to `<out>/scenes_test.h5`.
2. Sim-validated dataset (`gg.sim.generate_dataset`): one nadir depth image per scene, `--candidates`
   antipodal top-down grasps sampled on it and run as batched trials (`--backend` c on the CPU, mjx
   on a GPU); the successful ones are the ground-truth rectangles of `<out>/dataset.h5`.
3. Training (`gg.nets.train.train`): GG-CNN, then GG-CNN+ grown from it by the thesis's Net2Net
   operators (`Config.plus_init`), on that dataset, 20 % of the images held out for the validation
   IoU after every epoch; the best-IoU epoch is shipped (the last one if the IoU never rises above 0).
   Images are 3× zoomed relative to the thesis camera (`Config.zoom`).
4. Simulated success on test-split objects with the top-down pipeline: nadir render ->
   `gg.predict_grasp` (top-1) -> `gg.sim.grasps_from_pixels` (top-down executor) -> `gg.sim.run_trials`.
   A scene where the network finds no grasp counts as a failure ("no_grasp").
5. Export: weights-only checkpoints `<weights-dir>/<model>.msgpack` (`gg.checkpoint.save_checkpoint`, no
   optimizer state) and `<weights-dir>/MODEL_CARD.md` with the data, seeds, epochs, validation IoU,
   simulated success (Wilson 95 % intervals), the command and the machine.

Presets (`--preset`; any flag given explicitly overrides the preset):
- "ci": a smoke test (2 objects, 1 scene each, 8 candidates, 1 epoch, 96 px images, small arch);
  writes its weights to `<out>/weights`, never to the package.
- "cpu": 150 train objects (149 load) × 2 scenes, 32 candidates, 14 epochs, batch 8: 30-40 minutes on 2
  shared CPU cores (2026-12-15, Intel Xeon, other jobs running: 36 min in all, dataset 5 min,
  60-65 s per epoch; results/make_weights_cpu.log), what made the shipped weights:

      python experiments/make_weights.py --preset cpu

- "gpu": the full run for the GPU machine (all 900 train objects × 5 scenes, 128 candidates, MJX
  trials, 40 epochs, batch 16):

      python experiments/make_weights.py --preset gpu

All writes are atomic (temporary file + os.replace), so an interrupted run leaves no half file.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import jax
import numpy as np

# Runs as a script from the repository root (python experiments/make_weights.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gg.checkpoint import load_checkpoint, save_checkpoint, write_bytes_atomic  # noqa: E402
from gg.provenance import simulator_digest  # noqa: E402
from gg.stats import wilson_interval  # noqa: E402
from gg.types import GGError  # noqa: E402

N_TRAIN_OBJECTS = 900
N_TEST_OBJECTS = 100
REFERENCE_SIZE = 300  # px; the thesis's 300×300, 40° camera
REFERENCE_FOV_DEG = 40.0


@dataclasses.dataclass(frozen=True)
class Config:
    """Settings of one weights run (see the module docstring for the stages).

    Command: `python experiments/make_weights.py --preset cpu` (or `ci`, or `gpu`).

    objects, scenes_per_object: train-split objects (evenly spaced over the 900) and scenes each.
    candidates: top-down candidate grasps simulated per training scene.
    epochs, batch_size, lr, augment, val_fraction: training (`gg.nets.train.TrainConfig`).
    models: names of the shipped models, each also its `gg.nets.ARCHS` architecture, unless
        `arch_override` names one architecture to use for all of them (the ci preset's tiny net).
    plus_init: how GG-CNN+ starts: "net2net" (the thesis's way, §5.2.1: the trained GG-CNN grown by
        deeper(3), deeper(4), wider(3), deeper(3) with `gg.search.net2net`, function-preserving, then
        trained on the same data for `epochs` more epochs) or "scratch" (random init). From scratch
        it stayed at validation IoU 0 for 14 epochs of the 2026-12-12 cpu-preset run (0/100
        simulated successes: no quality peak above 0.2), while GG-CNN left its plateau at epoch 6.
    backend: trial backend of stages 2 and 4 ("c" or "mjx").
    test_objects, test_scenes_per_object: test-split objects (evenly spaced over the 100) and
        scenes each for the simulated success of stage 4.
    image_size: camera image side, pixels.
    zoom: focal length (pixels) as a multiple of the thesis camera's (300 px, 40° at 1.5 m: 412 px);
        the field of view follows from it and `image_size`. At zoom 1 a random_urdfs object covers
        ~25 px and ~1 % of the label pixels are positive, and the network learnt a constant
        (quality 0.065 everywhere after 4 epochs of the cpu preset); at zoom 3 objects cover
        ~75 px, the scale of Cornell/Jacquard images and of the orthographic pipeline's views.
    seed: the run's seed; every stage's key is folded from it.
    out: work folder (scenes, dataset, training runs, evaluation results).
    weights_dir: where the shipped checkpoints and MODEL_CARD.md go ("" = `<out>/weights`).
    """

    preset: str = "cpu"
    objects: int = 150
    scenes_per_object: int = 2
    candidates: int = 32
    epochs: int = 14
    batch_size: int = 8
    lr: float = 1e-3
    augment: bool = True
    val_fraction: float = 0.2
    models: tuple[str, ...] = ("ggcnn", "ggcnn_plus")
    arch_override: str = ""
    plus_init: str = "net2net"
    backend: str = "c"
    test_objects: int = 50
    test_scenes_per_object: int = 2
    image_size: int = REFERENCE_SIZE
    zoom: float = 3.0
    seed: int = 0
    out: str = "runs/make_weights_cpu"
    weights_dir: str = "gg/weights"
    scenes_per_chunk: int = 16

    def camera(self):
        from gg.sim import Camera

        fov = 2.0 * math.degrees(math.atan(math.tan(math.radians(REFERENCE_FOV_DEG / 2))
                                           * self.image_size / REFERENCE_SIZE / self.zoom))
        return Camera(height=self.image_size, width=self.image_size, fov_y_deg=fov)

    def export_dir(self) -> Path:
        return Path(self.weights_dir) if self.weights_dir else Path(self.out) / "weights"


PRESETS = {
    "ci": dict(objects=2, scenes_per_object=1, candidates=8, epochs=1, batch_size=1, augment=False, val_fraction=0.5,
               arch_override="shallow", plus_init="scratch", test_objects=2, test_scenes_per_object=1, image_size=96,
               out="runs/make_weights_ci", weights_dir="", scenes_per_chunk=2),
    "cpu": dict(),
    "gpu": dict(objects=N_TRAIN_OBJECTS, scenes_per_object=5, candidates=128, epochs=40, batch_size=16,
                backend="mjx", test_objects=N_TEST_OBJECTS, test_scenes_per_object=5,
                out="runs/make_weights_gpu", scenes_per_chunk=64),
}


def make_config(preset: str, **overrides) -> Config:
    """The preset's Config with `overrides` (None values ignored) applied."""
    if preset not in PRESETS:
        raise GGError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    kw = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}}
    cfg = Config(preset=preset, **kw)
    from gg.sim import check_backend  # pylint: disable=import-outside-toplevel

    check_backend(cfg.backend, "--backend")
    for name in ("objects", "scenes_per_object", "candidates", "epochs", "batch_size", "test_objects",
                 "test_scenes_per_object"):
        if getattr(cfg, name) < 1:
            raise GGError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.image_size % 12:
        raise GGError(f"image_size must be a multiple of 12 (the GG-CNN family's stride), got {cfg.image_size}")
    return cfg


# ----------------------------------------------------------------------------- helpers

def spaced_indices(n: int, total: int) -> list[int]:
    """n indices evenly spaced over range(total) (all of them when n >= total)."""
    if n >= total:
        return list(range(total))
    return sorted(set(np.linspace(0, total - 1, n).round().astype(int).tolist()))


def write_json(path: Path, obj) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def read_json(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def machine() -> str:
    """The GPU name(s) from jax.devices(), else the CPU model from /proc/cpuinfo and the core count."""
    devs = jax.devices()
    if devs[0].platform != "cpu":
        kinds = sorted({d.device_kind for d in devs})
        return f"{len(devs)} × {', '.join(kinds)} ({devs[0].platform})"
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores (CPU, jax {jax.__version__})"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------- stages

def stage_scenes(cfg: Config, split: str, n_objects: int, n_scenes: int, key, path: Path):
    """Stage 1 (and the test scenes of stage 4): load objects, drop them, store the scenes."""
    from gg.sim import load_objects, load_scenes, make_scenes, scene_settings

    total = N_TRAIN_OBJECTS if split == "train" else N_TEST_OBJECTS
    indices = spaced_indices(n_objects, total)
    done = path.with_suffix(".done.json")
    want = {"split": split, "indices": indices, "settings": scene_settings(n_scenes, key)}
    if read_json(done) == want and path.is_file():
        scenes = load_scenes(str(path))
        log(f"scenes ({split}): {len(scenes)} scenes of {len(scenes.objects)} objects (stored)")
        return scenes
    t0 = time.perf_counter()
    objects = load_objects(split, indices=indices)
    log(f"scenes ({split}): loaded {len(objects)} objects in {time.perf_counter() - t0:.0f} s")
    path.parent.mkdir(parents=True, exist_ok=True)
    scenes = make_scenes(objects, n_scenes, key, backend="c", out=str(path))
    write_json(done, want)
    log(f"scenes ({split}): {len(scenes)} scenes in {time.perf_counter() - t0:.0f} s")
    return scenes


def stage_dataset(cfg: Config, scenes, key, path: Path) -> dict:
    """Stage 2: the sim-validated dataset; returns its summary (images, rectangles, trials)."""
    import h5py

    from gg.sim import generate_dataset

    runs_log = path.with_name("dataset_runs.json")
    runs = read_json(runs_log) or []
    t0 = time.perf_counter()
    res = generate_dataset(scenes, cfg.camera(), path, key, n_candidates=cfg.candidates, backend=cfg.backend,
                           scenes_per_chunk=cfg.scenes_per_chunk, progress=True)
    if res["data/scenes_run"]:
        runs.append({**res, "seconds": time.perf_counter() - t0})
        write_json(runs_log, runs)
    with h5py.File(path, "r") as f:
        valid = f["rect_valid"][()]
    trials = sum(r["data/trials"] for r in runs)
    successes = sum(round(r["sim/success"] * r["data/trials"]) for r in runs)
    summary = {"images": int(valid.shape[0]), "rects": int(valid.sum()),
               "images_with_rect": int(valid.any(axis=1).sum()), "trials": int(trials),
               "trial_success": successes / trials if trials else None,
               "seconds": sum(r["seconds"] for r in runs)}
    log(f"dataset: {summary}")
    return summary


def grow_plus(arch, params, key):
    """GG-CNN+ from GG-CNN by the thesis's Net2Net operators (`gg.search.net2net.grow_ggcnn_plus`)."""
    from gg.search.net2net import grow_ggcnn_plus

    return grow_ggcnn_plus(arch, params, key)


def _seed_run(tc, arch, params, init_meta: dict) -> None:
    """Start a `gg.nets.train.train` run from given params: write its epoch-0 resume point (same RNG
    derivation as `train`, so the validation split is the one every model of this run holds out)."""
    from gg.nets.train import LAST, make_optimizer

    last = Path(tc.out_dir) / LAST
    if last.is_file():
        return
    _, _, run_key = jax.random.split(jax.random.key(tc.seed), 3)
    meta = {"epoch": 0, "history": [], "best_val_iou": None,
            "rng_key": np.asarray(jax.random.key_data(run_key)).tolist(), "init": init_meta}
    save_checkpoint(last, arch=arch, params=params, opt_state=make_optimizer(tc.lr).init(params),
                    config=tc.to_dict(), meta=meta)


def stage_train(cfg: Config, data_path: Path, model: str, shipped: dict):
    """Stage 3: train one model (resumes); returns (checkpoint path to ship, final Checkpoint).

    `shipped` maps the models trained so far to their shipped checkpoints (GG-CNN+ grows from GG-CNN's).
    """
    from gg.nets.train import BEST, LAST, TrainConfig, train
    from gg.search.net2net import PLUS_OPS

    net2net = model == "ggcnn_plus" and cfg.plus_init == "net2net" and not cfg.arch_override
    if net2net and "ggcnn" not in shipped:
        raise GGError("plus_init='net2net' needs 'ggcnn' trained first (put it before 'ggcnn_plus' in models)")
    tc = TrainConfig(data=str(data_path), out_dir=str(Path(cfg.out) / f"train_{model}{'_net2net' if net2net else ''}"),
                     arch=cfg.arch_override or model, epochs=cfg.epochs, seed=cfg.seed, batch_size=cfg.batch_size,
                     lr=cfg.lr, augment=cfg.augment, val_fraction=cfg.val_fraction)
    if net2net:
        parent = load_checkpoint(shipped["ggcnn"])
        arch, params = grow_plus(parent.arch, parent.params, jax.random.fold_in(jax.random.key(cfg.seed), 99))
        _seed_run(tc, arch, params, {"from": str(shipped["ggcnn"]), "parent_epoch": parent.meta.get("epoch"),
                                     "ops": [list(o) for o in PLUS_OPS]})
    t0 = time.perf_counter()

    def progress(m):
        log(f"train {model}: " + json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()})
            + f" ({time.perf_counter() - t0:.0f} s)")

    ck = train(tc, callback=progress)
    best = Path(tc.out_dir) / BEST
    # The best-IoU epoch is shipped; with no hit at all (IoU 0 throughout) "best" would be epoch 1, so then
    # the last epoch is shipped instead.
    use_best = best.is_file() and (ck.meta.get("best_val_iou") or 0.0) > 0.0
    return (best if use_best else Path(tc.out_dir) / LAST), ck


def evaluate_top_down(arch, params, scenes, camera, key, *, backend: str) -> dict:
    """Stage 4: top-1 top-down grasp of each scene run in the simulator.

    Returns:
      {"sim/trials", "sim/successes", "sim/success", "sim/wilson95": [lo, hi],
       "sim/stage/<name>": count (incl. "no_grasp": scenes without a predicted grasp)}.
    """
    from gg.nets.postprocess import predict_grasp
    from gg.sim import STAGE_NAMES, grasps_from_pixels, render_depth, run_trials, scene_targets

    depth = render_depth(scenes, camera)
    g = predict_grasp(arch, params, depth, k=1)
    g = type(g)(*(np.asarray(x)[:, 0] for x in g))
    valid = np.asarray(g.valid, bool)
    n = len(scenes)
    stages = {name: 0 for name in STAGE_NAMES}
    stages["no_grasp"] = int(n - valid.sum())
    successes = 0
    if valid.any():
        sel = np.flatnonzero(valid)
        sub = scenes.take(sel)
        grasps = grasps_from_pixels(depth[sel], g.row[sel], g.col[sel], g.angle[sel], g.width_px[sel], camera,
                                    targets=scene_targets(sub, camera), mode="top_down")
        res = run_trials(sub, grasps, key, backend=backend)
        successes = int(np.sum(res.success))
        for i, name in enumerate(STAGE_NAMES):
            stages[name] = int(np.sum(np.asarray(res.stage) == i))
    lo, hi = wilson_interval(successes, n)
    out = {"sim/trials": n, "sim/successes": successes, "sim/success": successes / n, "sim/wilson95": [lo, hi]}
    out.update({f"sim/stage/{k}": v for k, v in stages.items()})
    return out


def stage_eval(cfg: Config, model: str, ckpt: Path, scenes, key) -> dict:
    path = Path(cfg.out) / f"eval_{model}.json"
    want = {"checkpoint_sha256": file_sha256(ckpt), "backend": cfg.backend, "scenes": len(scenes),
            "key": np.asarray(jax.random.key_data(key)).tolist(), "simulator": simulator_digest()}
    stored = read_json(path)
    if stored is not None and stored.get("settings") == want:
        log(f"eval {model}: {stored['metrics']} (stored)")
        return stored["metrics"]
    t0 = time.perf_counter()
    ck = load_checkpoint(ckpt)
    metrics = evaluate_top_down(ck.arch, ck.params, scenes, cfg.camera(), key, backend=cfg.backend)
    write_json(path, {"settings": want, "metrics": metrics})
    log(f"eval {model}: {metrics} ({time.perf_counter() - t0:.0f} s)")
    return metrics


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def model_card(cfg: Config, command: str, data: dict, train_objects: int, test_scenes, models: dict) -> str:
    """MODEL_CARD.md text from the stages' results (nothing in it is typed by hand)."""
    from gg.nets import count_params

    lines = [
        "# gg default weights: GG-CNN and GG-CNN+ trained on sim-validated grasps",
        "",
        "Made by `experiments/make_weights.py` (issue 6). Load them with `gg.nets.load_pretrained(name)`.",
        "",
        "## Command and machine",
        "",
        f"    {command}",
        "",
        f"- preset: `{cfg.preset}`; machine: {machine()}",
        f"- date (UTC): {time.strftime('%Y-%m-%d %H:%M', time.gmtime())}; jax {jax.__version__}",
        f"- config: `{json.dumps(dataclasses.asdict(cfg), sort_keys=True)}`",
        "",
        "## Training data (simulated, train split only)",
        "",
        f"- objects: {train_objects} of the 900 train-split objects of pybullet_data/random_urdfs "
        f"(folders not ending in 0), evenly spaced; {cfg.scenes_per_object} resting scene(s) each "
        "(`gg.sim.make_scenes`, MuJoCo C drop and settle)",
        f"- images: {data['images']} nadir depth images, {cfg.image_size}×{cfg.image_size} px, one per scene; "
        f"camera 1.5 m above the object, vertical field of view {cfg.camera().fov_y_deg:.2f}° ({cfg.zoom:g}× the "
        "focal length of the thesis's 300 px / 40° camera, so objects look as large as in Cornell images)",
        f"- candidates: {cfg.candidates} antipodal top-down grasps per image, run as simulated trials "
        f"(backend `{cfg.backend}`): {data['trials']} trials, "
        + (f"{_pct(data['trial_success'])} succeeded" if data["trial_success"] is not None else "success n/a"),
        f"- rectangles: {data['rects']} successful grasps stored as rectangles; "
        f"{data['images_with_rect']} of {data['images']} images have at least one",
        f"- validation: {cfg.val_fraction:.0%} of the images (seeded image-wise split), IoU > 0.25 and angle ≤ 30° of the top-1 grasp",
        "",
        "## Models",
        "",
        "| model | arch | params | epochs | batch | augment | seed | best val IoU (epoch) | final val IoU "
        "| shipped epoch | sim success, test objects | Wilson 95 % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in models.items():
        hist = m["history"]
        ious = [h.get("val/iou") for h in hist]
        best_i = int(np.argmax([-1 if v is None else v for v in ious])) if ious else 0
        best = f"{ious[best_i]:.3f} ({best_i + 1})" if ious and ious[best_i] is not None else "n/a"
        final = f"{ious[-1]:.3f}" if ious and ious[-1] is not None else "n/a"
        s = m["sim"]
        lo, hi = s["sim/wilson95"]
        lines.append(f"| `{name}` | {m['arch']} | {count_params(m['params'])} | {len(hist)} | {cfg.batch_size} | "
                     f"{cfg.augment} | {cfg.seed} | {best} | {final} | {m['shipped_epoch']} | "
                     f"{s['sim/successes']}/{s['sim/trials']} = "
                     f"{_pct(s['sim/success'])} | {_pct(lo)} – {_pct(hi)} |")
    if "ggcnn_plus" in models and cfg.plus_init == "net2net" and not cfg.arch_override:
        lines += ["", "`ggcnn_plus` starts from the shipped `ggcnn` grown to GG-CNN+ by the thesis's Net2Net operators "
                  "deeper(3), deeper(4), wider(3), deeper(3) (§5.2.1; `gg.search.net2net`, exact function, no noise) "
                  "and is then trained for its own epochs on the same data and split (in the 2026-12-12 cpu-preset run, "
                  "with the earlier flat-pad gripper, GG-CNN+ from random initialisation stayed at validation IoU 0 "
                  "for 14 epochs)."]
    n_test_objects = len(test_scenes.objects)
    from gg.sim import STAGE_NAMES

    stages = [*STAGE_NAMES, "no_grasp"]
    lines += [
        "",
        "## Simulated success on test objects",
        "",
        f"{len(test_scenes)} scenes: {n_test_objects} of the 100 test-split objects (random_urdfs folders ending "
        f"in 0, never seen in training) × {cfg.test_scenes_per_object} resting scene(s). Top-down pipeline: nadir "
        "depth -> `gg.predict_grasp` (top-1) -> `gg.sim.grasps_from_pixels(mode=\"top_down\")` -> "
        f"`gg.sim.run_trials` (backend `{cfg.backend}`); success = the object ends in the bin. A scene without "
        "a predicted grasp counts as a failure (`no_grasp`).",
        "",
        "| model | " + " | ".join(stages) + " |",
        "|---|" + "---|" * len(stages),
    ]
    for name, m in models.items():
        lines.append(f"| `{name}` | " + " | ".join(str(m["sim"][f"sim/stage/{k}"]) for k in stages) + " |")
    lines += [
        "",
        "## Per-epoch history",
        "",
    ]
    for name, m in models.items():
        lines.append(f"- `{name}`: " + "; ".join(
            f"{h['epoch']}: loss {h['train/loss']:.4f}" + (f", IoU {h['val/iou']:.3f}" if "val/iou" in h else "")
            for h in m["history"]))
    lines += [
        "",
        "## Caveats",
        "",
        "- Trained on simulated depth only (no sensor noise), one object per scene, our parallel-jaw gripper and "
        "trial protocol (`gg.sim.trials`); not the thesis's Cornell/Jacquard training, so the numbers are not "
        "comparable to its tables.",
        "- Validation IoU is measured against the simulator's successful candidates only: a predicted grasp "
        "that would work but was not among the sampled candidates counts as a miss.",
        "- Images are 3× zoomed relative to the thesis's 1.5 m / 40° camera (see the data section): planar "
        "pipelines should use a camera of that scale (`gg demo` does); the orthographic pipeline sets the "
        "object's scale in its synthetic views itself (padding 80 px).",
        "",
    ]
    return "\n".join(lines)


def stage_export(cfg: Config, command: str, data: dict, train_objects: int, test_scenes, results: dict) -> Path:
    """Stage 5: weights-only checkpoints and MODEL_CARD.md in `cfg.export_dir()`."""
    out = cfg.export_dir()
    models = {}
    for name, r in results.items():
        ck = load_checkpoint(r["ckpt"])
        hist = r["history"]
        meta = {"model": name, "made_by": "experiments/make_weights.py", "command": command, "preset": cfg.preset,
                "machine": machine(), "epochs": len(hist), "seed": cfg.seed,
                "best_val_iou": max((h.get("val/iou") or 0.0) for h in hist) if hist else None,
                "shipped_epoch": ck.meta.get("epoch"), "history": hist, "sim_test": r["sim"], "data": data,
                "dataset_sha256": file_sha256(Path(cfg.out) / "dataset.h5")}
        save_checkpoint(out / f"{name}.msgpack", arch=ck.arch, params=ck.params, config=ck.config, meta=meta)
        models[name] = {"arch": ck.arch.name or str(ck.arch), "params": ck.params, "history": hist, "sim": r["sim"],
                        "shipped_epoch": ck.meta.get("epoch")}
    card = model_card(cfg, command, data, train_objects, test_scenes, models)
    write_bytes_atomic(out / "MODEL_CARD.md", card.encode())
    log(f"export: {', '.join(str(out / f'{n}.msgpack') for n in models)} and {out / 'MODEL_CARD.md'}")
    return out


def run(cfg: Config, command: str) -> dict:
    """All five stages; returns {model: {"ckpt", "history", "sim"}} plus the data summary."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", {"config": dataclasses.asdict(cfg), "command": command})
    root = jax.random.key(cfg.seed)
    k_scenes, k_data, k_test_scenes, k_trials = (jax.random.fold_in(root, i) for i in range(4))
    t0 = time.perf_counter()
    scenes = stage_scenes(cfg, "train", cfg.objects, cfg.scenes_per_object, k_scenes, out / "scenes_train.h5")
    data = stage_dataset(cfg, scenes, k_data, out / "dataset.h5")
    test_scenes = stage_scenes(cfg, "test", cfg.test_objects, cfg.test_scenes_per_object, k_test_scenes,
                               out / "scenes_test.h5")
    results, shipped = {}, {}
    for i, model in enumerate(cfg.models):
        ckpt, ck = stage_train(cfg, out / "dataset.h5", model, shipped)
        shipped[model] = ckpt
        sim = stage_eval(cfg, model, ckpt, test_scenes, jax.random.fold_in(k_trials, i))
        results[model] = {"ckpt": ckpt, "history": ck.meta["history"], "sim": sim}
    stage_export(cfg, command, data, len(scenes.objects), test_scenes, results)
    log(f"done in {time.perf_counter() - t0:.0f} s")
    return {"data": data, "models": results}


def parse_args(argv: list[str] | None = None) -> Config:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=tuple(PRESETS), default="cpu")
    p.add_argument("--objects", type=int, help="train-split objects (of 900)")
    p.add_argument("--scenes-per-object", type=int)
    p.add_argument("--candidates", type=int, help="simulated candidate grasps per training image")
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--backend", help="trial backend (c: MuJoCo C on the CPU, mjx: MJX in JAX, warp: MJX's Warp implementation)")
    p.add_argument("--test-objects", type=int, help="test-split objects (of 100) for the simulated success")
    p.add_argument("--test-scenes-per-object", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--out", help="work folder (resumed when it holds a run)")
    p.add_argument("--weights-dir", help="where the .msgpack files and MODEL_CARD.md go")
    a = p.parse_args(argv)
    return make_config(a.preset, objects=a.objects, scenes_per_object=a.scenes_per_object, candidates=a.candidates,
                       epochs=a.epochs, batch_size=a.batch_size, backend=a.backend, test_objects=a.test_objects,
                       test_scenes_per_object=a.test_scenes_per_object, seed=a.seed, out=a.out,
                       weights_dir=a.weights_dir)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    cfg = parse_args(argv)
    command = "python experiments/make_weights.py " + " ".join(shlex.quote(a) for a in argv)
    run(cfg, command.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
