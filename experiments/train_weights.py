"""The shipped weights (issue 18): GG-CNN and GG-CNN+ trained on the data engine's verdicts.

    python experiments/train_weights.py --preset cpu     # 2 CPU cores: 120 px crops
    python experiments/train_weights.py --preset gpu     # a GPU: GG-CNN+'s shipped campaign with 20 epochs
    python experiments/train_weights.py --preset ci      # a smoke run on runs/simgrasp_ci
    python experiments/train_weights.py --preset shipped_ggcnn --ship        # the shipped GG-CNN's campaign
    python experiments/train_weights.py --preset shipped_ggcnn_plus --ship   # the shipped GG-CNN+'s

Stages, each resumable (rerun the same command after an interruption, kill -9 included):
1. Records of `--data` (a `gg.sim.datagen` folder), depth re-rendered. Objects whose folder number
   ends in 5 are the validation objects (held out from training: validation is by object).
1b. With `mine_from` set: that network's own top-k grasps on the training images, simulated
   (`gg.mining`), joined to the engine's candidates of those images as labels (out/mined).
2. GG-CNN from scratch; GG-CNN+ grown from the best GG-CNN by the thesis's Net2Net operators
   (`gg.search.net2net.grow_ggcnn_plus`); GG-CNN+ from scratch; GG-CNN+ fine-tuned from the
   weights `tune_from` (run "ggcnn_plus_tuned"). After every epoch: the validation
   IoU (top-1 grasp against the successful candidates) and the simulated top-down success of
   the top-1 grasp on the validation scenes (`gg.pipelines`). The epoch with the best simulated
   success is kept (`best.msgpack`).
3. `--ship` copies the winners to gg/weights/ (`gg.nets.load_pretrained`), with the history.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.io import commit_tmp, unique_tmp, write_bytes_atomic
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.sim.datagen import engine_set, split_rows
from gg.types import GGError, exits_on_error
from configs.train_weights import PRESETS, Config


ARCH_OF = {"ggcnn": "ggcnn", "ggcnn_plus_net2net": "ggcnn_plus", "ggcnn_plus_scratch": "ggcnn_plus",
           "ggcnn_plus_tuned": "ggcnn_plus"}
PLUS_RUNS = ("ggcnn_plus_net2net", "ggcnn_plus_scratch", "ggcnn_plus_tuned")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def network(spec: str):
    """(arch, params, `InferenceSettings`) of a shipped network's name ("ggcnn_plus") or a gg checkpoint path."""
    from gg.nets.pretrained import PRETRAINED, checkpoint_settings, inference_settings, load_pretrained

    if spec in PRETRAINED:
        return (*load_pretrained(spec), inference_settings(spec))
    ck = load_checkpoint(spec)
    return ck.arch, ck.params, checkpoint_settings(str(spec))


def mine(cfg: Config, records, depth, rows, camera, man: dict, digest: str, folder: Path):
    """(`gg.mining.Mined` aligned to the records, its identity): the top-k grasps of the network
    `cfg.mine_from` on the record rows `rows`, run as it is meant to run (its stored inference
    settings) and simulated; resumable in `folder`."""
    from gg.mining import MiningConfig, config_record, load_mined, run_mining
    from gg.rundir import tree_digest
    from gg.sim.datagen import manifest_digest

    arch, params, how = network(cfg.mine_from)
    mcfg = MiningConfig(k=cfg.mine_k, scale_reference_m=how.scale_reference_m or 0.0, threshold=how.threshold,
                        tta=how.tta, seed=cfg.seed, min_height_m=cfg.mine_min_height_m)
    log(f"mining {cfg.mine_from}'s top-{cfg.mine_k} grasps on {len(rows)} training images into {folder} ({mcfg})")
    res = run_mining(arch, params, records, depth, rows, camera, folder, cfg=mcfg, data_digest=manifest_digest(man),
                     records_digest=digest, log=log)
    log(f"mining: {res['done']}/{res['chunks']} chunks; this run {res['trials']} trials in {res['seconds']:.0f} s")
    mined = load_mined(folder, len(records.scene), records_digest=digest)
    log(f"mined: {int(mined.valid.sum())} trials, {int(mined.success.sum())} successes, top-1 success "
        f"{float(mined.success[rows, 0].mean()):.4f}")
    return mined, {"from": cfg.mine_from, "params": tree_digest(params), "config": config_record(mcfg)}


def repeat_hard(fields: dict, part: tuple, mined, repeat: int) -> tuple[dict, tuple, int]:
    """(fields, (depth, records, rows), n_hard) with each hard row repeated `repeat` more times: a
    training row is hard when its mined top-1 grasp (`mined` aligned to the records, slot 0) was
    not a success. fields: the candidate arrays aligned to the part's rows."""
    depth, records, rows = part
    hard = np.flatnonzero(~np.asarray(mined.success)[rows, 0])
    sel = np.concatenate([np.arange(len(rows)), np.repeat(hard, repeat)])
    return {k: np.asarray(v)[sel] for k, v in fields.items()}, (depth, records, rows[sel]), int(len(hard))


def make_evaluate(records, depth, val_rows, camera, key, scale=None):
    """evaluate_fn(arch, params, epoch) -> {"val/iou", "val/sim_success", ...} on the validation rows.

    scale: None, or (len(val_rows),) resampling factors the network runs at (`planar_grasps`)."""
    from gg.data.metrics import grasp_match_batch
    from gg.data.rect import grasps_to_corners
    from gg.nets.verdict_train import candidate_corners
    from gg.pipelines import planar_grasps, sim_success

    scenes = records.scenes.take(records.scene[val_rows])
    gt = candidate_corners(records.row[val_rows], records.col[val_rows], records.angle[val_rows],
                           records.width_px[val_rows])
    gt_ok = records.success[val_rows] & records.valid[val_rows]

    def evaluate(arch, params, epoch):
        res = planar_grasps(arch, params, depth[val_rows], records.pose[val_rows], camera, k=1, scale=scale)
        hit = np.asarray(grasp_match_batch(grasps_to_corners(res.pixels), gt, gt_ok, pred_valid=res.pixels.valid))
        sim = sim_success(scenes, type(res.grasp)(*(x[:, 0] for x in res.grasp)), res.found[:, 0],
                          jax.random.fold_in(key, epoch))
        q = np.asarray(res.pixels.quality)[:, 0]
        return {"val/iou": float(hit.mean()), "val/sim_success": sim["sim/success"],
                "val/sim_wilson95": sim["sim/wilson95"], "val/no_grasp": sim["sim/stage/no_grasp"],
                "val/max_quality_median": float(np.median(np.where(res.found[:, 0], q, 0.0)))}

    return evaluate


@exits_on_error("train_weights")
def main(argv=None) -> int:
    from gg.config import parse_config

    def flags(p):
        p.add_argument("--ship", action="store_true", help="copy the best epochs to --weights-dir")
        p.add_argument("--weights-dir", default="gg/weights", help="where --ship writes (default gg/weights)")

    cfg, a = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"data": "data", "out": "out"}, extra=flags)
    run(cfg, a.preset, ship_to=Path(a.weights_dir) if a.ship else None)
    return 0


def run(cfg: Config, preset: str, ship_to: Path | None) -> dict:
    from gg.nets import get_arch
    from gg.nets.weights import load_model, rss_weights_path
    from gg.rundir import tree_digest
    from gg.nets.verdict_train import BEST, make_verdict_data, run as train_run
    from gg.search.net2net import PLUS_OPS, grow_ggcnn_plus
    from gg.sim.datagen import manifest_digest

    if not (np.isfinite(cfg.train_reference_m) and cfg.train_reference_m >= 0):
        raise GGError(f"train_reference_m must be 0 (off) or a distance > 0 m, got {cfg.train_reference_m}")
    if cfg.ggcnn_init not in ("scratch", "rss"):
        raise GGError(f"ggcnn_init must be 'scratch' or 'rss', got {cfg.ggcnn_init!r}")
    from gg.nets.arch import INIT_SCHEMES
    if cfg.init_scheme not in INIT_SCHEMES:
        raise GGError(f"init_scheme must be one of {', '.join(INIT_SCHEMES)}, got {cfg.init_scheme!r}")
    unknown = sorted(set(cfg.models) - set(ARCH_OF))
    if unknown:
        raise GGError(f"models: unknown runs {unknown}; use {', '.join(ARCH_OF)}")
    if "ggcnn_plus_tuned" in cfg.models and not cfg.tune_from:
        raise GGError("ggcnn_plus_tuned fine-tunes the weights tune_from: set tune_from=ggcnn_plus or a path")
    for name in ("mine_k", "mine_weight"):
        v = getattr(cfg, name)
        if cfg.mine_from and (int(v) != v or v < 1):
            raise GGError(f"{name} must be an integer >= 1, got {v!r}")
    if int(cfg.hard_repeat) != cfg.hard_repeat or cfg.hard_repeat < 0 or (cfg.hard_repeat and not cfg.mine_from):
        raise GGError(f"hard_repeat must be an integer >= 0, and > 0 only with mine_from set (the hard images are "
                      f"those whose mined top-1 failed), got {cfg.hard_repeat!r} with mine_from={cfg.mine_from!r}")
    rss_path = rss_weights_path(cfg.rss_weights)
    if cfg.ggcnn_init == "rss" and "ggcnn" in cfg.models and not rss_path.is_file():
        raise GGError(f"ggcnn_init=rss needs the published weights at {rss_path}: put ../shared/weights beside "
                      "the repo or set rss_weights=PATH")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    records, man, ecfg, depth, digest = engine_set(cfg.data, out / "depth", log=log)
    camera = ecfg.camera()
    train_rows, val_rows = split_rows(records, cfg.val_scenes)
    parts = [(depth, records, train_rows)]
    extra = []
    for i, folder in enumerate(cfg.extra_data):
        r2, man2, ecfg2, depth2, digest2 = engine_set(folder, out / f"depth_extra{i}", log=log)
        if r2.scenes.objects and [o.name for o in r2.scenes.objects] != [o.name for o in records.scenes.objects]:
            raise GGError(f"extra_data {folder} covers other objects than {cfg.data}; make it with the same split")
        if dataclasses.replace(ecfg2, seed=ecfg.seed) != ecfg:
            raise GGError(f"extra_data {folder} was made with other engine settings than {cfg.data} "
                          "(only the seed may differ): its images would not match")
        parts.append((depth2, r2, split_rows(r2, 0)[0]))  # its training objects only: validation stays held out
        extra.append([manifest_digest(man2), digest2])
    fields = [{k: getattr(r, k)[rows] for k in ("row", "col", "angle", "width_px", "valid", "success")}
              for _, r, rows in parts]
    mined_ident = None
    if cfg.mine_from:
        from gg.mining import Mined, merge_candidates, no_candidates

        mined, mined_ident = mine(cfg, records, depth, train_rows, camera, man, digest,
                                  Path(cfg.mine_dir) if cfg.mine_dir else out / "mined")
        if cfg.mine_weight != 1:  # absent at 1, so that earlier runs still resume
            mined_ident["weight"] = cfg.mine_weight
        fields = [merge_candidates(f, Mined(*(a[rows] for a in mined)) if i == 0 else
                                   no_candidates(len(rows), mined.valid.shape[1]), weight=cfg.mine_weight)
                  for i, (f, (_, _, rows)) in enumerate(zip(fields, parts))]
        if cfg.hard_repeat:
            fields[0], parts[0], mined_ident["hard"] = repeat_hard(fields[0], parts[0], mined, cfg.hard_repeat)
            log(f"hard images: {mined_ident['hard']} of {len(train_rows)} (mined top-1 not a success), each "
                f"{1 + cfg.hard_repeat} times")
            mined_ident["hard_repeat"] = cfg.hard_repeat
    cat = lambda f: np.concatenate([f(d, r, rows) for d, r, rows in parts])
    data = make_verdict_data(cat(lambda d, r, rows: d[rows]), *(np.concatenate([f[k] for f in fields])
                             for k in ("row", "col", "angle", "width_px", "valid", "success")))
    train_distance = cat(lambda d, r, rows: r.view[rows, 0].astype(np.float64))
    n_train = int(data.x.shape[0])
    log(f"{n_train} training images ready in {time.perf_counter() - t0:.0f} s")
    val_scale = None
    if cfg.train_reference_m > 0:
        from gg.nets.verdict_train import rescale_verdict_data

        data = rescale_verdict_data(data, train_distance / cfg.train_reference_m, cfg.crop + 2 * cfg.max_shift)
        val_scale = records.view[val_rows, 0].astype(np.float64) / cfg.train_reference_m
        log(f"training at one object scale: images resampled by distance / {cfg.train_reference_m} m "
            f"({data.x.shape[1]} px windows)")
    log(f"train {n_train} images ({len(cfg.extra_data)} extra sets), validation {len(val_rows)} scenes of "
        "held-out objects")
    root = jax.random.key(cfg.seed)
    evaluate = make_evaluate(records, depth, val_rows, camera, jax.random.fold_in(root, 7), scale=val_scale)
    common = dict(seed=cfg.seed, batch_size=cfg.batch_size, lr=cfg.lr, crop=cfg.crop, max_shift=cfg.max_shift,
                  loss=cfg.loss, schedule=cfg.schedule,
                  evaluate_fn=evaluate, select="val/sim_success", progress=True,
                  log=lambda m: log(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                               for k, v in m.items()})))
    base = {"data": manifest_digest(man), "records": digest, "train_rows": n_train, "val_rows": len(val_rows)}
    if extra:  # absent without extra sets, so that earlier runs still resume
        base["extra_data"] = extra
    if cfg.train_reference_m > 0:  # absent when off, so that earlier runs still resume
        base["train_reference_m"] = cfg.train_reference_m
    if mined_ident:  # absent without mining, so that earlier runs still resume
        base["mined"] = mined_ident
    results = {}
    for model in cfg.models:
        folder = out / model
        if model == "ggcnn_plus_net2net":
            if "ggcnn" not in results:
                raise GGError("ggcnn_plus_net2net grows from ggcnn: list ggcnn first")
            parent = load_checkpoint(out / "ggcnn" / BEST)
            arch, init_params = grow_ggcnn_plus(parent.arch, parent.params, jax.random.fold_in(root, 99))
            settings = {**base, "init": {"from": "ggcnn best", "epoch": parent.meta["epoch"],
                                         "ops": [list(o) for o in PLUS_OPS]}}
            epochs = cfg.plus_epochs
        elif model == "ggcnn_plus_tuned":
            arch, init_params, _ = network(cfg.tune_from)
            settings = {**base, "init": {"from": cfg.tune_from, "params": tree_digest(init_params)}}
            epochs = cfg.plus_epochs
        elif model == "ggcnn" and cfg.ggcnn_init == "rss":
            arch, init_params = load_model("rss", rss_path=rss_path)
            settings = {**base, "init": {"from": "rss", "params": tree_digest(init_params)}}
            epochs = cfg.epochs
        else:
            arch, init_params = get_arch(ARCH_OF[model]), None
            settings = {**base, "init": "scratch"}
            epochs = cfg.epochs if model == "ggcnn" else cfg.scratch_epochs
        log(f"{model}: {epochs} epochs into {folder}")
        res = train_run(arch, data, folder, epochs=epochs, settings=settings, init_params=init_params,
                        init_scheme=cfg.init_scheme, **common)
        results[model] = res
        write_bytes_atomic(folder / "history.json", (json.dumps(res, indent=1) + "\n").encode())
        log(f"{model}: best epoch {res['best_epoch']}: {res['best']}")
        if dead(res, len(val_rows)):
            log(f"WARNING: {model} never found a grasp on a validation scene in {epochs} epochs: a dead network "
                "(no quality above the threshold anywhere, e.g. constant maps once its ReLUs went inactive); "
                "--ship refuses it unless ship_dead is set: rerun it with another seed")
    summary = {"preset": preset, "config": dataclasses.asdict(cfg), "models": results,
               "train_images": n_train, "val_scenes": len(val_rows)}
    write_bytes_atomic(out / "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
    plot_history(results, out / "fig5_1.png")
    if ship_to is not None:
        ship(cfg, results, ship_to, summary)
    log(f"done in {time.perf_counter() - t0:.0f} s")
    return summary


def plot_history(results: dict, path: Path) -> None:
    """The thesis's Fig 5.1 for our runs: validation IoU and simulated success per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    for name, res in results.items():
        ep = [h["epoch"] for h in res["history"]]
        axes[0].plot(ep, [h["val/iou"] for h in res["history"]], "o-", label=name)
        axes[1].plot(ep, [h["val/sim_success"] for h in res["history"]], "o-", label=name)
        axes[1].plot([res["best_epoch"]], [res["best"]["val/sim_success"]], "k*", ms=10)
    axes[0].set_title("validation IoU (held-out objects)", fontsize=9)
    axes[1].set_title("simulated top-down success, validation objects (* best epoch)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
    tmp = unique_tmp(path)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    commit_tmp(tmp, path)


def dead(res: dict, val_scenes: int) -> bool:
    """A run none of whose epochs found a grasp on any of its `val_scenes` validation scenes (no quality
    above the threshold anywhere: e.g. constant maps once every ReLU of a layer went inactive)."""
    return all(h.get("val/no_grasp", 0) >= val_scenes for h in res["history"])


def ship(cfg: Config, results: dict, to: Path, summary: dict) -> None:
    """gg/weights/ggcnn.msgpack and ggcnn_plus.msgpack: the best GG-CNN and the better GG-CNN+ run.

    Raises GGError instead of shipping a dead run (`dead`)."""
    from gg.nets.verdict_train import BEST

    plus_runs = [m for m in PLUS_RUNS if m in results]
    n_val = summary["val_scenes"]
    plus = [m for m in plus_runs if not dead(results[m], n_val)] or (plus_runs if cfg.ship_dead else [])
    dead_ggcnn = "ggcnn" in results and dead(results["ggcnn"], n_val) and not cfg.ship_dead
    for name, runs in (("ggcnn", ["ggcnn"] if dead_ggcnn else []), ("ggcnn_plus", [] if plus else plus_runs)):
        if name in cfg.ship_models and runs:
            raise GGError(f"{' and '.join(runs)} never found a grasp on a validation scene (a dead network); not "
                          f"shipping {name}: rerun the campaign with another seed (--set seed=N)")
    winner_plus = max(plus, key=lambda m: results[m]["best"]["val/sim_success"]) if plus else None
    unknown = sorted(set(cfg.ship_models) - {"ggcnn", "ggcnn_plus"})
    if unknown:
        raise GGError(f"ship_models: unknown networks {unknown}; use ggcnn and/or ggcnn_plus")
    for name, run_name in (("ggcnn", "ggcnn"), ("ggcnn_plus", winner_plus)):
        if run_name is None or name not in cfg.ship_models:
            continue
        ck = load_checkpoint(Path(cfg.out) / run_name / BEST)
        init = {"ggcnn": cfg.ggcnn_init, "ggcnn_plus_net2net": f"net2net from ggcnn ({cfg.ggcnn_init})",
                "ggcnn_plus_tuned": f"fine-tuned from {cfg.tune_from}"}
        meta = {"model": name, "run": run_name, "campaign": cfg.out, "loss": cfg.loss, "schedule": cfg.schedule,
                "init": init.get(run_name, "scratch"),
                "made_by": "experiments/train_weights.py",
                "best_epoch": results[run_name]["best_epoch"], "history": results[run_name]["history"],
                "select": "val/sim_success", "train_images": summary["train_images"],
                "train_reference_m": cfg.train_reference_m}
        if cfg.mine_from:
            meta["mined"] = {"from": cfg.mine_from, "k": cfg.mine_k, "weight": cfg.mine_weight,
                             **({"hard_repeat": cfg.hard_repeat} if cfg.hard_repeat else {})}
        if cfg.init_scheme != "glorot":
            meta["init_scheme"] = cfg.init_scheme
        save_checkpoint(to / f"{name}.msgpack", arch=ck.arch, params=ck.params, config=ck.config, meta=meta)
        log(f"shipped {run_name} epoch {meta['best_epoch']} as {to / (name + '.msgpack')}")


if __name__ == "__main__":
    sys.exit(main())
