"""The architecture search of issue 21 (thesis §4.2, Fig 5.2 and 5.5) on the sim-validated dataset.

    nice -n 19 python experiments/search_runs.py --preset cpu --variant ggcnn_iou    # 2 CPU cores
    nice -n 19 python experiments/search_runs.py --preset cpu --variant ggcnn_sim
    nice -n 19 python experiments/search_runs.py --preset cpu --stage evaluate       # test table + report
    python experiments/search_runs.py --preset gpu --variant ggcnn_iou               # the thesis's setting, a GPU
    python experiments/search_runs.py --preset ci --variant ggcnn_iou                # seconds

Stage `search` (default) runs one variant (`VARIANTS`: start model, heuristic, lookahead, retrain
on/off, transposed-conv expansion on/off) with `gg.search.beam_search` into
`<out>/<variant>/`. Children are trained on `gg.nets.verdict_train` crops of data/simgrasp's
training objects (`gg.search.verdict.make_verdict_trainer`); validation is by OBJECT (folders
ending in 5, `gg.sim.objects.is_validation_object`): the IoU heuristic scores the top-1 grasp on
held-out-object images, the sim heuristic simulates the top-1 usable grasp (of 5 peaks, table
check, as the headline) on held-out-object scenes seen by nadir cameras, every new node of a
beam level in one `sim_success` call per camera, at the inference scale
`scale_for_distance(distance, scale_reference_m)`.

Resumable: each node is written when trained (checkpoint, then the atomic index), so a kill -9
loses at most the node in flight (a level's pending simulation for the sim heuristic); rerun the
same command. `<out>/<variant>/identity.json` holds the dataset fingerprint, the heuristic, the
settings and the code version; a rerun with any of them changed is refused with a message naming
what differs.

Stage `evaluate` trains the best node on each finished variant's chosen path (best validation
score) `final_epochs` more epochs, likewise the start GG-CNN as a control, and scores them with the
shipped GG-CNN and GG-CNN+ on test scenes (the stored scenes of results/headline, the first
`test_scenes_per_object` of each of the 100 test objects), top-down, with Wilson intervals; plus
parameters and CPU latency (`predict_grasp`, one 300×300 image, interleaved). It writes
`<out>/search.md`, `search.json` and the tree and score-vs-depth plots.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.io import commit_tmp, unique_tmp, write_bytes_atomic
from gg.types import GGError, exits_on_error
from configs.search_runs import PRESETS, VARIANTS, Config, Variant

HEADLINE_SCENES = "results/headline"


# the code that decides a node: training, Net2Net, the search loop, inference, the trial pipeline
CODE = ("gg.search.beam", "gg.search.net2net", "gg.search.verdict", "gg.search.sim_heuristic", "gg.nets.arch",
        "gg.nets.train", "gg.nets.verdict_train", "gg.data.labels", "gg.nets.postprocess", "gg.nets.scale",
        "gg.pipelines", "gg.data.metrics")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def spaced(rows: np.ndarray, n: int) -> np.ndarray:
    """n rows evenly spaced over `rows` (all when n is 0 or at least len(rows))."""
    from gg.sim.datagen import spaced_indices

    rows = np.asarray(rows)
    if n <= 0 or n >= len(rows):
        return rows
    return rows[np.asarray(spaced_indices(n, len(rows)))]


class Dataset:
    """data/simgrasp split by object: training rows, IoU validation rows, sim validation scenes, depth."""

    def __init__(self, cfg: Config):
        from gg.sim.datagen import engine_config, load_records, manifest_digest, validation_scenes

        t0 = time.perf_counter()
        man, self.engine = engine_config(cfg.data)
        self.records = rec = load_records(cfg.data, config=(man, self.engine))
        scene_val = validation_scenes(rec.scenes)
        if scene_val.all() or not scene_val.any():  # a tiny set (ci): hold out the last object
            scene_val = rec.scenes.object_index == rec.scenes.object_index.max()
        row_val = scene_val[rec.scene]
        self.train_all = np.flatnonzero(~row_val)
        self.train_rows = spaced(self.train_all, cfg.train_images)
        self.val_rows = spaced(np.flatnonzero(row_val), cfg.val_images)
        self.val_scenes = spaced(np.flatnonzero(scene_val), cfg.val_scenes)
        self.fingerprint = {"manifest": manifest_digest(man),
                            "records": digest(rec.scene, rec.view, rec.row, rec.col, rec.angle, rec.width_px,
                                              rec.valid, rec.success),
                            "train_rows": digest(self.train_rows)}
        self._cache_dir = Path(cfg.cache)
        log(f"{len(rec.scene)} images of {len(rec.scenes.objects)} objects loaded in {time.perf_counter() - t0:.0f} s; "
            f"train {len(self.train_rows)} of {len(self.train_all)} images, IoU validation {len(self.val_rows)} "
            f"images, sim validation {len(self.val_scenes)} scenes (held-out objects)")

    def depth(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), H, W) z-depth of record rows, rendered once and cached by content."""
        from gg.sim.datagen import render_records

        rows = np.asarray(rows)
        path = self._cache_dir / f"depth_{self.fingerprint['records']}_{digest(rows)}.npy"
        if path.is_file():
            return np.load(path)
        rec = self.records
        sub = rec._replace(**{f: getattr(rec, f)[rows] for f in rec._fields if f != "scenes"})
        depth = render_records(sub, self.engine)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = unique_tmp(path)
        np.save(tmp, depth)
        commit_tmp(tmp, path)
        return depth

    def verdict_data(self, rows: np.ndarray):
        from gg.nets.verdict_train import make_verdict_data

        r = self.records
        return make_verdict_data(self.depth(rows), r.row[rows], r.col[rows], r.angle[rows], r.width_px[rows],
                                 r.valid[rows], r.success[rows])

    def iou_eval_fn(self):
        from gg.nets.verdict_train import candidate_corners
        from gg.search.verdict import make_iou_eval_fn

        r, rows = self.records, self.val_rows
        corners = candidate_corners(r.row[rows], r.col[rows], r.angle[rows], r.width_px[rows])
        return make_iou_eval_fn(self.depth(rows), corners, r.success[rows] & r.valid[rows])


def sim_score_batch_fn(cfg: Config, ds: Dataset):
    """Mean over `sim_distances` of the top-1 simulated success on the validation scenes."""
    from gg.nets.scale import scale_for_distance
    from gg.search.sim_heuristic import make_sim_score_batch_fn
    from gg.sim.camera import Camera

    scenes = ds.records.scenes.take(ds.val_scenes)
    fns = [make_sim_score_batch_fn(scenes, Camera(distance_m=d), jax.random.fold_in(jax.random.key(cfg.seed), i),
                                   backend=cfg.sim_backend, k=cfg.peaks, pick="first_usable", check_table=True,
                                   scale=scale_for_distance(d, cfg.scale_reference_m))
           for i, d in enumerate(cfg.sim_distances)]

    def score_batch_fn(models):
        t = time.perf_counter()
        scores = np.mean([fn(models) for fn in fns], axis=0)
        log(f"simulated {len(models)} candidates × {len(scenes)} scenes × {len(fns)} cameras in "
            f"{time.perf_counter() - t:.0f} s: {np.round(scores, 3).tolist()}")
        return scores

    return score_batch_fn


def identity(cfg: Config, ds: Dataset, variant: Variant) -> dict:
    from gg.provenance import simulator_digest
    from gg.search.verdict import code_version

    heuristic = {"name": variant.heuristic}
    if variant.heuristic == "iou":
        heuristic.update(val_images=cfg.val_images, val_rows=digest(ds.val_rows),
                         metric="top-1 grasp_match IoU>0.25, 30°")
    else:
        heuristic.update(val_scenes=cfg.val_scenes, scenes=digest(ds.val_scenes),
                         distances=list(cfg.sim_distances), peaks=cfg.peaks,
                         backend=cfg.sim_backend, scale_reference_m=cfg.scale_reference_m,
                         simulator=simulator_digest())
    settings = {f: getattr(cfg, f) for f in ("k", "depth", "epochs", "retrain", "train_images", "batch_size", "lr",
                                             "crop", "max_shift", "pretrain_epochs", "seed")}
    return {"dataset": ds.fingerprint, "heuristic": heuristic, "settings": settings,
            "variant": dataclasses.asdict(variant), "code": code_version(CODE)}


def resume_identity(folder: Path, ident: dict, allow_code_change: bool) -> dict:
    """`ident` as `check_identity` must see it in `folder`: with the stored "code_history" carried
    over and, when `allow_code_change` and the stored identity differs from `ident` in "code" alone,
    the stored code version appended to it (identity.json rewritten before the check; a difference
    in anything else is left for `check_identity` to refuse)."""
    path = folder / "identity.json"
    if not path.is_file():
        return ident
    try:
        stored = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return ident  # check_identity names the corrupt file
    history = list(stored.get("code_history", []))
    now = json.loads(json.dumps({**ident, **({"code_history": history} if history else {})}, sort_keys=True,
                                default=str))
    others = {k for k in set(stored) | set(now) if stored.get(k) != now.get(k)}
    if allow_code_change and others == {"code"}:
        now = {**now, "code_history": history + [stored["code"]]}
        write_bytes_atomic(path, (json.dumps(now, indent=1, sort_keys=True) + "\n").encode())
        log(f"{folder}: resuming under code version {now['code']} (stored {stored['code']}; allow_code_change)")
    return now


def start_model(cfg: Config, ds: Dataset, variant: Variant, trainer, folder: Path):
    """The search's start: the shipped GG-CNN, or narrow / shallow trained from scratch (cached)."""
    from gg.nets import get_arch, init
    from gg.nets.checkpoint import load_checkpoint, save_checkpoint
    from gg.nets.weights import load_model

    if variant.start == "ggcnn":
        return load_model("ggcnn")
    from gg.nets.arch import Arch, Layer

    archs = {"tiny": Arch((Layer("conv", 4, 5, 2), Layer("conv_transpose", 4, 5, 2)), head_kernel=1, name="tiny")}
    path = folder / "start.msgpack"
    if path.is_file():
        ck = load_checkpoint(path)
        return ck.arch, ck.params
    arch = archs.get(variant.start) or get_arch(variant.start)
    key = jax.random.fold_in(jax.random.key(cfg.seed), 0x57A27)
    params, _, hist = trainer.train_fn(arch, init(jax.random.fold_in(key, 0), arch), None, cfg.pretrain_epochs,
                                       jax.random.fold_in(key, 1))
    save_checkpoint(path, arch=arch, params=params, meta={"pretrain": hist})
    log(f"{variant.start}: trained from scratch for {cfg.pretrain_epochs} epochs: {hist}")
    return arch, params


def search(cfg: Config, command: str):
    from gg.provenance import machine
    from gg.rundir import git_commit
    from gg.search.beam import SearchConfig, beam_search
    from gg.search.report import plot_search, plot_tree, search_table
    from gg.search.verdict import check_identity, make_verdict_trainer

    if cfg.variant not in VARIANTS:
        raise GGError(f"unknown variant {cfg.variant!r}; one of {', '.join(VARIANTS)}")
    variant = VARIANTS[cfg.variant]
    folder = Path(cfg.out) / cfg.variant
    ds = Dataset(cfg)
    check_identity(folder, resume_identity(folder, identity(cfg, ds, variant), cfg.allow_code_change))
    eval_fn = ds.iou_eval_fn() if variant.heuristic == "iou" else None
    trainer = make_verdict_trainer(ds.verdict_data(ds.train_rows), batch_size=cfg.batch_size, lr=cfg.lr,
                                   crop=cfg.crop, max_shift=cfg.max_shift, eval_fn=eval_fn)
    arch, params = start_model(cfg, ds, variant, trainer, folder)
    score_batch_fn = sim_score_batch_fn(cfg, ds) if variant.heuristic == "sim" else None
    scfg = SearchConfig(k=cfg.k, depth=cfg.depth, epochs=cfg.epochs, retrain=cfg.retrain if variant.retrain else 0,
                        lookahead=variant.lookahead, expand_transpose=variant.transpose, heuristic=variant.heuristic,
                        seed=cfg.seed)
    wall_path = folder / "wall.json"
    sessions = json.loads(wall_path.read_text())["sessions"] if wall_path.is_file() else []
    t0 = time.perf_counter()
    session = {"started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "command": command,
               "commit": git_commit(), "machine": machine(), "seconds": 0.0, "nodes_scored": 0}

    def progress(node):
        session["seconds"] = time.perf_counter() - t0
        session["nodes_scored"] += 1
        write_bytes_atomic(wall_path, json.dumps({"sessions": sessions + [session]}, indent=1).encode())
        log(f"{cfg.variant}: node {node.id} depth {node.depth} score {node.score:.4f} params {node.n_params:,} "
            f"({session['seconds']:.0f} s)")

    res = beam_search(arch, params, trainer, folder, config=scfg, score_batch_fn=score_batch_fn, callback=progress,
                      allow_changed=("code",) if cfg.allow_code_change else ())
    session["seconds"] = time.perf_counter() - t0
    session["finished"] = True
    write_bytes_atomic(wall_path, json.dumps({"sessions": sessions + [session]}, indent=1).encode())
    write_bytes_atomic(folder / "tree.json", json.dumps(tree_json(res), indent=1).encode())
    write_bytes_atomic(folder / "report.md", (f"# Search {cfg.variant}\n\nSettings: `{scfg}`\n\n## Chosen path\n\n"
                                              + search_table(res, chosen_only=True) + "\n## All nodes\n\n"
                                              + search_table(res)).encode())
    plot_search(res, folder / "score_vs_depth.png", title=f"{cfg.variant}: k={cfg.k}, depth={cfg.depth}")
    plot_tree(res, folder / "tree.png", title=f"{cfg.variant} search tree")
    log(f"{cfg.variant}: done, {len(res.nodes)} nodes, best {best_on_path(res).id}, "
        f"{session['seconds']:.0f} s this session")
    return res


def tree_json(res) -> dict:
    return {"config": dataclasses.asdict(res.config), "path": list(res.path),
            "levels": [[list(lv) for lv in rd] for rd in res.levels],
            "nodes": [{"id": n.id, "parent": n.parent, "op": None if n.op is None else n.op.code, "kind": n.kind,
                       "depth": n.depth, "epochs": n.epochs, "params": n.n_params, "score": n.score,
                       "metrics": n.metrics, "arch": str(n.arch)} for n in res.nodes.values()]}


def best_on_path(res):
    """The chosen path's node with the best validation score (the last on ties); for an unfinished
    search (no path yet), the best of the nodes scored so far."""
    ids = res.path or list(res.nodes)
    nodes = [res.nodes[i] for i in ids if res.nodes[i].score is not None]
    if not nodes:
        raise GGError(f"the search in {res.out_dir} has no scored node yet")
    return max(reversed(nodes), key=lambda n: n.score)


# ----------------------------------------------------------------------------- evaluate

def test_scenes(cfg: Config):
    """The headline's stored test scenes (100 test objects × 10): the first `test_scenes_per_object` of
    each of `test_objects` objects."""
    from gg.sim.datagen import read_scenes, spaced_indices
    from gg.sim.objects import load_objects, random_urdfs_paths
    from gg.sim.scenes import scene_settings

    objects = load_objects("test", indices=spaced_indices(100, len(random_urdfs_paths("test"))))
    scenes = read_scenes(Path(HEADLINE_SCENES), objects,
                         scene_settings(10, jax.random.fold_in(jax.random.key(0), 1000)))
    if scenes is None:
        raise GGError(f"{HEADLINE_SCENES}/scenes.npz is missing or made with other settings; run "
                      "experiments/headline.py --preset full first")
    oi = np.asarray(scenes.object_index)
    rank = np.array([np.sum(oi[:i] == o) for i, o in enumerate(oi)])
    keep = np.unique(oi)[np.asarray(spaced_indices(min(cfg.test_objects, len(np.unique(oi))), len(np.unique(oi))))]
    return scenes.take(np.flatnonzero((rank < cfg.test_scenes_per_object) & np.isin(oi, keep)))


def evaluate(cfg: Config, command: str, preset: str, *, test: bool = True) -> dict:
    from gg.nets.arch import count_params
    from gg.nets.checkpoint import load_checkpoint, save_checkpoint
    from gg.nets.scale import scale_for_distance
    from gg.nets.weights import load_model
    from gg.pipelines import choose, planar_grasps, sim_success
    from gg.provenance import simulator_digest
    from gg.rundir import RunDir, tree_digest
    from gg.search.beam import load_search, load_node
    from gg.search.verdict import make_verdict_trainer
    from gg.sim.camera import Camera
    from gg.sim.datagen import render_nadir
    from gg.stats import wilson_interval

    run = RunDir(cfg.out, command=command)
    t0 = time.perf_counter()
    models = {"ggcnn": load_model("ggcnn"), "ggcnn_plus": load_model("ggcnn_plus")}
    searches, finals = {}, {}
    ds = None
    for v in cfg.evaluate:
        folder = Path(cfg.out) / v
        try:
            res = load_search(folder)
        except GGError:
            log(f"{v}: no search in {folder}; skipped")
            continue
        if not any(n.score is not None for n in res.nodes.values()):
            log(f"{v}: search in {folder} has no scored node yet; skipped")
            continue
        if not res.path and not cfg.partial and test:
            log(f"{v}: search in {folder} is not finished; skipped (--set partial=true evaluates its best node so far)")
            continue
        searches[v] = res
    sources = {f"{v}_best": (lambda r=r: load_node(r, best_on_path(r).id), best_on_path(r).id)
               for v, r in searches.items()} if test else {}
    if test:
        sources["ggcnn_control"] = (lambda: load_model("ggcnn"), "shipped ggcnn")
    for name, (get, node_id) in sources.items():
        path = Path(cfg.out) / "final" / f"{name}.msgpack"
        got = get()
        arch, params = (got.arch, got.params) if hasattr(got, "arch") else got
        want = {"from": name, "node": node_id, "source": tree_digest(params), "final_epochs": cfg.final_epochs,
                "final_images": cfg.final_images, "seed": cfg.seed}
        ck = load_checkpoint(path) if path.is_file() else None
        if ck is None or {k: ck.meta.get(k) for k in want} != want:
            if ds is None:
                ds = Dataset(cfg)
                trainer = make_verdict_trainer(ds.verdict_data(spaced(ds.train_all, cfg.final_images)),
                                               batch_size=cfg.batch_size, lr=cfg.lr, crop=cfg.crop,
                                               max_shift=cfg.max_shift)
            t = time.perf_counter()
            params, _, hist = trainer.train_fn(arch, params, None, cfg.final_epochs,
                                               jax.random.fold_in(jax.random.key(cfg.seed), 0xF1A1))
            save_checkpoint(path, arch=arch, params=params,
                            meta={**want, "final": hist, "seconds": time.perf_counter() - t})
            log(f"{name}: trained {cfg.final_epochs} more epochs in {time.perf_counter() - t:.0f} s: {hist}")
            ck = load_checkpoint(path)
        finals[name] = ck
        models[name] = (ck.arch, ck.params)
    cells = {}
    if not test:
        models = {}
    scenes = test_scenes(cfg) if test else None
    n = len(scenes) if test else 0
    log(f"{n} test scenes" if test else "report only: no final training, no test")
    sim = simulator_digest()
    scenes_id = digest(scenes.position, scenes.quaternion) if test else None
    for d in cfg.test_distances if test else ():
        camera = Camera(distance_m=d)
        depth, poses = None, None
        for name, (arch, params) in models.items():
            ident = {"model": name, "params": tree_digest(params), "arch": str(arch), "distance_m": d,
                     "scenes": scenes_id, "simulator": sim, "peaks": cfg.peaks, "ref": cfg.scale_reference_m,
                     "seed": cfg.seed}
            cell_name = f"test_cells/{name}_{d:g}m.json"
            cell = run.cached(cell_name, ident)
            if cell is None:
                if depth is None:
                    depth, poses = render_nadir(scenes, d, camera)
                r = planar_grasps(arch, params, depth, poses, camera, k=cfg.peaks,
                                  scale=scale_for_distance(d, cfg.scale_reference_m))
                g, found, _ = choose(r)
                m = sim_success(scenes, g, found, jax.random.fold_in(jax.random.key(cfg.seed), int(d * 100)),
                                backend="c")
                ok = int(m["sim/successes"])
                cell = run.store(cell_name, ident, {"successes": ok, "trials": n, "success": ok / n,
                                                    "wilson95": list(wilson_interval(ok, n)),
                                                    "per_scene": m["per_scene/success"].astype(int).tolist(),
                                                    "no_grasp": int(m["sim/stage/no_grasp"])})
                log(f"test {name} {d:g} m: {ok}/{n} = {ok / n:.3f}")
            cells[f"{name}/{d:g}"] = cell
    latency = latency_ms(models, scenes, cfg) if test else {}
    vs_control = against_control(cells, scenes.object_index, cfg) if test else {}
    out = {**run.provenance(), "preset": preset, "stage": "evaluate" if test else "report",
           "config": dataclasses.asdict(cfg), "seconds": time.perf_counter() - t0,
           "test_scenes": n, "cells": cells, "vs_control": vs_control, "latency_ms": latency,
           "params": {m: count_params(p) for m, (_, p) in models.items()},
           "arch": {m: str(a) for m, (a, _) in models.items()},
           "finals": {m: c.meta for m, c in finals.items()},
           "searches": {v: search_summary(cfg, v, r) for v, r in searches.items()}}
    for c in out["cells"].values():
        c.pop("per_scene", None)
    run.write_json("search.json", out)
    plot_depth(searches, Path(cfg.out) / "score_vs_depth.png")
    for v, r in searches.items():
        from gg.search.report import plot_tree

        plot_tree(r, Path(cfg.out) / f"tree_{v}.png", title=f"{v} search tree")
        write_bytes_atomic(Path(cfg.out) / v / "tree.json", json.dumps(tree_json(r), indent=1).encode())
    run.write_text("search.md", markdown(out))
    log(f"evaluate done in {time.perf_counter() - t0:.0f} s: {Path(cfg.out) / 'search.md'}")
    return out


def against_control(cells: dict, objects, cfg: Config) -> dict:
    """{"<model>/<distance>": Δ success against `ggcnn_control` on the same test scenes, with the scene-paired
    95 % interval and the one that resamples the test objects (`gg.stats.clustered_diff_ci`)}."""
    from gg.stats import paired_difference

    out = {}
    for key, c in cells.items():
        name, d = key.rsplit("/", 1)
        base = cells.get(f"ggcnn_control/{d}")
        if name == "ggcnn_control" or base is None or "per_scene" not in c or "per_scene" not in base:
            continue
        out[key] = paired_difference(c["per_scene"], base["per_scene"], objects, seed=cfg.seed)
    return out


def search_summary(cfg: Config, v: str, res) -> dict:
    wall = Path(cfg.out) / v / "wall.json"
    sessions = json.loads(wall.read_text())["sessions"] if wall.is_file() else []
    best = best_on_path(res)
    return {"variant": dataclasses.asdict(VARIANTS[v]), "search_config": dataclasses.asdict(res.config),
            "nodes": len(res.nodes), "finished": bool(res.path), "path": list(res.path), "best": best.id,
            "best_score": best.score,
            "best_arch": str(best.arch), "best_params": best.n_params,
            "path_scores": [[res.nodes[i].depth, res.nodes[i].score] for i in res.path],
            "scored_per_depth": {str(d): sorted((n.score for n in res.nodes.values() if n.depth == d
                                                 and n.score is not None), reverse=True)
                                 for d in sorted({n.depth for n in res.nodes.values()})},
            "wall_s": sum(s["seconds"] for s in sessions), "sessions": len(sessions),
            "machine": sessions[-1]["machine"] if sessions else None}


def latency_ms(models: dict, scenes, cfg: Config) -> dict:
    """Median ms of `predict_grasp` on one 300×300 image per model, the models interleaved in each round."""
    from gg.nets.postprocess import predict_grasp
    from gg.sim.datagen import render_nadir

    depth, _ = render_nadir(scenes.take(np.arange(1)), 1.5)
    img = np.asarray(depth[0], np.float32)
    for arch, params in models.values():  # compile
        jax.block_until_ready(predict_grasp(arch, params, img))
    times = {m: [] for m in models}
    for _ in range(cfg.latency_reps):
        for m, (arch, params) in models.items():
            t = time.perf_counter()
            jax.block_until_ready(predict_grasp(arch, params, img))
            times[m].append(1000 * (time.perf_counter() - t))
    return {m: {"median": float(np.median(t)), "p90": float(np.quantile(t, 0.9)), "reps": len(t)}
            for m, t in times.items()}


def plot_depth(searches: dict, path: Path) -> None:
    """Score of the chosen path against depth (an unfinished search, without a path: the best score at
    each depth so far), every scored node in grey, one panel per heuristic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heur = sorted({r.config.heuristic for r in searches.values()}) or ["iou"]
    fig, axes = plt.subplots(1, len(heur), figsize=(5 * len(heur), 3.8), squeeze=False)
    for ax, h in zip(axes[0], heur):
        for v, r in searches.items():
            if r.config.heuristic != h:
                continue
            allp = [(n.depth, n.score) for n in r.nodes.values() if n.score is not None and n.kind != "retrain"]
            pts = [(r.nodes[i].depth, r.nodes[i].score) for i in r.path if r.nodes[i].score is not None]
            label = v
            if not pts:  # unfinished: no chosen path yet
                best = {}
                for d, sc in allp:
                    best[d] = max(sc, best.get(d, sc))
                pts, label = sorted(best.items()), f"{v}: best at each depth (unfinished)"
            if pts:
                ax.plot(*zip(*pts), "o-", label=label)
            if allp:
                ax.scatter(*zip(*allp), s=8, c="0.6", zorder=1)
        ax.set_xlabel("depth (operators from the start model)")
        ax.set_ylabel({"iou": "validation IoU (held-out objects)",
                       "sim": "validation sim success (held-out objects)"}.get(h, h))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = unique_tmp(path)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    commit_tmp(tmp, path)


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(out: dict) -> str:
    cfg = out["config"]
    dists = cfg["test_distances"]
    lines = ["# Architecture search (issue 21): beam search on the sim-validated dataset", "",
             f"- command: `{out['command']}`; commit {out['commit']}",
             f"- machine: {out['machine']} (CPU shared with other jobs: timings are contended); date {out['date']}",
             f"- settings (preset {out['preset']}): start GG-CNN (shipped weights), k {cfg['k']}, "
             f"depth {cfg['depth']}, "
             f"e {cfg['epochs']} epoch, r {cfg['retrain']} epoch, {cfg['train_images']} training images (of the "
             f"training objects), {cfg['crop']} px crops, batch {cfg['batch_size']}; IoU heuristic on "
             f"{cfg['val_images']} held-out-object images; sim heuristic on {cfg['val_scenes']} held-out-object "
             f"scenes, nadir camera(s) {', '.join(f'{d:g} m' for d in cfg['sim_distances'])}, top-1 usable of "
             f"{cfg['peaks']} peaks, MuJoCo C",
             *([] if out["stage"] == "report" else [
             f"- evaluation: the best-scoring node of each chosen path trained {cfg['final_epochs']} more epochs on "
             f"{cfg['final_images']} training images; the control is the shipped GG-CNN trained the same way; "
             f"{out['test_scenes']} TEST scenes (the first {cfg['test_scenes_per_object']} of each of 100 test "
             "objects in results/headline/scenes.npz), top-down, top-1 usable of "
             f"{cfg['peaks']} peaks, inference scale distance / {cfg['scale_reference_m']:g} m; Wilson 95 % "
             "intervals"]),
             "- wall time: the search sessions' time after the dataset is loaded and rendered (`wall.json`)",
             "", "## Searches", "",
             "| variant | heuristic | lookahead | retrain | transpose | nodes | wall time | best node (val score) "
             "| params | architecture |", "|---|---|---|---|---|---|---|---|---|---|"]
    for v, s in out["searches"].items():
        var = s["variant"]
        lines.append(f"| {v} | {var['heuristic']} | {var['lookahead']} | {s['search_config']['retrain']} "
                     f"| {var['transpose']} | {s['nodes']}{'' if s['finished'] else ' (UNFINISHED)'} "
                     f"| {s['wall_s'] / 60:.0f} min "
                     f"| `{s['best']}` ({s['best_score']:.3f}) | {s['best_params']:,} | {s['best_arch']} |")
    lines += ["", "Chosen path (depth: validation score): " + "; ".join(
        f"{v}: " + ", ".join(f"{d}: {sc:.3f}" for d, sc in s["path_scores"]) for v, s in out["searches"].items()),
        "", "Validation scores per depth, every scored node (best first): " + "; ".join(
            f"{v}: " + ", ".join(f"depth {d}: " + "/".join(f"{x:.3f}" for x in sc) for d, sc in
                                 s["scored_per_depth"].items()) for v, s in out["searches"].items()),
        "", "## Test: top-down simulated success", "",
        *(["| model | params | CPU latency, median ms | " + " | ".join(f"{d:g} m: success | 95 % CI" for d in dists)
           + " |", "|---|---|---|" + "---|---|" * len(dists)] if out["params"] else
          ["Not run (`--stage report`: the searches are reported as they stand).", ""])]
    for m in out["params"]:
        row = [m, f"{out['params'][m]:,}", f"{out['latency_ms'][m]['median']:.1f}"]
        for d in dists:
            c = out["cells"][f"{m}/{d:g}"]
            row += [f"{c['successes']}/{c['trials']} = {pct(c['success'])}",
                    f"{pct(c['wilson95'][0])} – {pct(c['wilson95'][1])}"]
        lines.append("| " + " | ".join(row) + " |")
    if out.get("vs_control"):
        lines += ["", "Against the control on the same test scenes (Δ in points; the scene-paired 95 % interval and "
                  "the one that resamples the test objects, `gg.stats.clustered_diff_ci`):", "",
                  "| model | camera | Δ | scenes 95 % | objects 95 % |", "|---|---|---|---|---|"]
        for key, x in out["vs_control"].items():
            m, d = key.rsplit("/", 1)
            lines.append(f"| {m} | {d} m | {100 * x['diff']:+.1f} | {100 * x['paired95'][0]:+.1f} … "
                         f"{100 * x['paired95'][1]:+.1f} | {100 * x['objects95'][0]:+.1f} … "
                         f"{100 * x['objects95'][1]:+.1f} |")
    lines += ["", "Plots: `score_vs_depth.png` (chosen paths; grey: every candidate), `tree_<variant>.png`.", ""]
    missing = [v for v in VARIANTS if v not in out["searches"] and v != "ci_tiny"]
    lines += ["## Not run here", "",
              "Every run of the thesis's setting (preset `gpu`: depth 5, k 3, e 2, r 8, all training images, "
              "240 px crops, 450 validation images / scenes, both cameras; final training 10 epochs; the full "
              "1,000 test scenes at both cameras) needs a GPU and has not been made. Commands (each resumable):", "",
              "```"]
    lines += [f"python experiments/search_runs.py --preset gpu --variant {v}" for v in VARIANTS if v != "ci_tiny"]
    lines += ["python experiments/search_runs.py --preset gpu --stage evaluate", "```", "",
              "Variants not run at the reduced setting either: " + (", ".join(missing) if missing else "none") + ".",
              ""]
    return "\n".join(lines)


@exits_on_error("search_runs")
def main(argv=None) -> int:
    from gg.config import parse_config

    def flags(p):
        p.add_argument("--stage", choices=("search", "evaluate", "report"), default="search",
                       help="search one variant; evaluate the finished ones on test scenes; or only report the "
                            "searches as they stand (no training, no test)")

    args = list(argv if argv is not None else sys.argv[1:])
    cfg, a = parse_config(Config, PRESETS, args, description=__doc__.split("\n\n")[0],
                          aliases={"variant": "variant", "out": "out", "data": "data"}, extra=flags)
    command = "python experiments/search_runs.py " + " ".join(args)
    if a.stage == "search":
        search(cfg, command)
    else:
        evaluate(cfg, command, a.preset, test=a.stage == "evaluate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
