"""Table 5.3, extended (issue 20 item 1): which canonical view to grasp from, at four elevations.

    python experiments/view_select.py --preset val    # validation objects: choose the free settings
    python experiments/view_select.py --preset full   # test objects, run once after val
    python experiments/view_select.py --preset ci     # a smoke run

For every scene, camera (1.5 m from the object, 40° fov, 500² px, thesis placement) at each
elevation and each network (shipped GG-CNN+ and GG-CNN), the orthographic pipeline is run with
every canonical view forced in turn (`gg.ortho.predict_grasp_6dof_views_batch`: one scene
geometry, the three views' grasps) and each view's grasp is simulated (MuJoCo C,
`gg.pipelines.sim_success`; a view without a usable grasp is a `no_grasp` failure). From that
verdict table each selector's success is read off per scene:

- oracle: any view succeeds (the thesis's "baseline"); entropy, mass (§4.3.3); always-top;
- quality: the view whose usable grasp (on the object, jaws clear of the table) the network
  rates highest (`gg.ortho.select_view_by_quality`);
- quality+margin: as quality, but the top view is kept unless another view's quality beats it
  by more than `top_margin` (the free setting, chosen on validation objects);
- learned: a logistic regression over per-view features (quality, usable, entropy and mass
  shares, view id) trained on the validation run's verdicts (train-split objects only) and
  scored on the run's scenes; the highest predicted success wins.

Scenes: `split="test"` drops `objects` test-split objects (random_urdfs folders ending in 0)
`scenes_per_object` times; `split="val"` drops validation objects (train-split folders ending
in 5, never the test split) the same way, with another key. Cells (one per model, elevation
and chunk of scenes) are cached in `<out>/cells/` (`gg.rundir.RunDir`), fingerprinted by the
scenes, the weights, the simulator and the settings: a rerun (after kill -9 too) redoes nothing
finished, and a cell made with other inputs is recomputed with a message naming what changed.
Writes `<out>/view_select.json`, `.md` and `.png`, and `<out>/verdicts.npz` (the per-scene,
per-view table the learned selector of a later run trains on).
"""

from __future__ import annotations

import dataclasses
import io
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.progress import emit, make_bar
from gg.types import GGError, exits_on_error
from configs.view_select import PRESETS, Config

VIEWS = ("front", "side", "top")
TOP = 2
SELECTORS = ("oracle", "entropy", "mass", "top", "quality", "quality_margin", "learned")
LABELS = {"oracle": "oracle (any view)", "entropy": "entropy", "mass": "mass", "top": "always top",
          "quality": "quality (new)", "quality_margin": "quality + top margin (new)",
          "learned": "learned (new, LR on val verdicts)"}
MODEL_LABELS = {"ggcnn": "GG-CNN", "ggcnn_plus": "GG-CNN+", "rss": "RSS weights"}
THESIS = {"elevation": 45.0, "model": "ggcnn_plus", "oracle": 0.825, "entropy": 0.68, "mass": 0.665}
CELL_FORMAT = 1


def log(msg: str) -> None:
    emit(f"[view_select {time.strftime('%H:%M:%S')}] {msg}")  # stdout, without tearing the progress bar


@exits_on_error("view_select")
def main(argv=None) -> int:
    from gg.config import parse_config

    cfg, _ = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"weights-dir": "weights_dir", "rss-weights": "rss_weights", "out": "out"})
    run(cfg, "python experiments/view_select.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    return 0


# ---------------------------------------------------------------------------------------------
# Selectors over a verdict table


def choose_views(table: dict, selector: str, *, top_margin: float = 0.0, weights=None) -> np.ndarray:
    """(S,) view index each selector takes, from a verdict table.

    table: "usable" (S, 3) bool, "quality" (S, 3) the quality of each view's grasp taken (-inf
      where not usable), "entropy" (S, 3), "mass" (S, 3), "success" (S, 3) bool (the oracle
      reads it: the first succeeding view, else top). weights: the learned selector's
      coefficients (`fit_selector`).
    """
    from gg.ortho import select_view_by_quality

    s = len(table["success"])
    if selector == "oracle":
        ok = np.asarray(table["success"], bool)
        return np.where(ok.any(1), np.argmax(ok, 1), TOP)
    if selector in ("entropy", "mass"):
        return np.argmax(np.asarray(table[selector]), 1)
    if selector == "top":
        return np.full(s, TOP)
    if selector == "quality":
        v, _ = jax.vmap(select_view_by_quality)(np.asarray(table["quality"], np.float32),
                                                 np.asarray(table["usable"], bool),
                                                 np.asarray(table["entropy"], np.float32))
        return np.asarray(v).astype(int)
    if selector == "quality_margin":
        base = choose_views(table, "quality")
        q = np.asarray(table["quality"], float)
        keep_top = np.asarray(table["usable"], bool)[:, TOP] & (q[:, TOP] + top_margin >= q.max(1))
        return np.where(keep_top, TOP, base)
    if selector == "learned":
        if weights is None:
            raise GGError("the learned selector needs weights (fit_selector on a val run's verdicts)")
        p = view_features(table) @ np.asarray(weights)
        return np.argmax(p.reshape(s, 3), 1)
    raise GGError(f"unknown selector {selector!r}; one of {', '.join(SELECTORS)}")


def view_features(table: dict) -> np.ndarray:
    """(S·3, F) features of each (scene, view): bias, usable, quality (0 where unusable), entropy and
    mass as shares of the scene's total, and a one-hot view id; rows are scene-major."""
    usable = np.asarray(table["usable"], bool)
    q = np.where(usable, np.asarray(table["quality"], float), 0.0)
    ent, mass = (np.asarray(table[k], float) for k in ("entropy", "mass"))
    share = lambda a: a / np.maximum(a.sum(1, keepdims=True), 1e-12)  # noqa: E731
    s = len(usable)
    onehot = np.tile(np.eye(3), (s, 1))
    cols = [np.ones(3 * s), usable.reshape(-1), q.reshape(-1), share(ent).reshape(-1), share(mass).reshape(-1)]
    return np.column_stack(cols + [onehot[:, i] for i in range(3)])


def fit_selector(table: dict, *, l2: float = 1.0, steps: int = 50) -> np.ndarray:
    """Logistic regression of a view's simulated success on `view_features` (Newton's method, L2
    penalty `l2` on every coefficient but the bias); returns the (F,) coefficients."""
    x = view_features(table)
    y = np.asarray(table["success"], float).reshape(-1)
    w = np.zeros(x.shape[1])
    pen = np.full(x.shape[1], l2)
    pen[0] = 0.0
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-np.clip(x @ w, -30, 30)))
        grad = x.T @ (p - y) + pen * w
        hess = (x * (p * (1 - p))[:, None]).T @ x + np.diag(pen + 1e-9)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w


def selector_summary(table: dict, views: np.ndarray) -> dict:
    """Success, Wilson 95 % CI, view shares, per-view accuracy and failure stages of one selector's
    (S,) choices over the table ("success" (S, 3) bool, "stage" (S, 3) names)."""
    from gg.stats import wilson_interval

    s = len(views)
    idx = np.arange(s)
    ok = np.asarray(table["success"], bool)[idx, views]
    stage = np.asarray(table["stage"]).astype(str)[idx, views]
    k = int(ok.sum())
    lo, hi = wilson_interval(k, s) if s else (0.0, 0.0)
    per_view = {}
    for v, name in enumerate(VIEWS):
        sel = views == v
        per_view[name] = {"share": float(sel.mean()) if s else 0.0, "n": int(sel.sum()),
                          "success": int(ok[sel].sum()),
                          "accuracy": float(ok[sel].mean()) if sel.any() else None}
    stages = {}
    for name in stage[~ok]:
        stages[name] = stages.get(name, 0) + 1
    return {"n": s, "successes": k, "rate": k / s if s else 0.0, "ci95": [lo, hi], "views": per_view,
            "failure_stages": dict(sorted(stages.items()))}


def evaluate(table: dict, *, top_margin: float, top_margins, weights=None) -> dict:
    """Every selector's summary and its share of the oracle's rate; the margins' sweep."""
    out = {}
    for name in SELECTORS:
        if name == "learned" and weights is None:
            continue
        out[name] = selector_summary(table, choose_views(table, name, top_margin=top_margin, weights=weights))
    oracle = out["oracle"]["rate"]
    for r in out.values():
        r["share_of_oracle"] = r["rate"] / oracle if oracle else None
    forced = {name: selector_summary(table, np.full(len(table["success"]), v)) for v, name in enumerate(VIEWS)}
    sweep = {f"{m:g}": selector_summary(table, choose_views(table, "quality_margin", top_margin=m))["rate"]
             for m in top_margins}
    return {"selectors": out, "forced": forced, "margin_sweep": sweep}


# ---------------------------------------------------------------------------------------------
# Scenes and cells


def scene_set(cfg: Config, out: Path):
    """(scenes, description) of the run's split."""
    from gg.sim.datagen import spaced_indices, stored_scenes
    from gg.sim.objects import is_validation_object, load_objects, random_urdfs_paths

    if cfg.split == "test":
        objects = load_objects("test", indices=spaced_indices(cfg.objects, len(random_urdfs_paths("test"))))
        scenes = stored_scenes(out, objects, cfg.scenes_per_object,
                               jax.random.fold_in(jax.random.key(cfg.seed), 1000), log=log)
        return scenes, (f"{len(scenes)} test scenes ({len(objects)} test-split objects evenly spaced over "
                        f"random_urdfs, folders ending in 0, × {cfg.scenes_per_object} drops)")
    if cfg.split != "val":
        raise GGError(f"split must be 'test' or 'val', got {cfg.split!r}")
    paths = random_urdfs_paths("train")
    val = [i for i, p in enumerate(paths) if is_validation_object(str(Path(p).parent))]
    objects = load_objects("train", indices=[val[i] for i in spaced_indices(cfg.objects, len(val))])
    scenes = stored_scenes(out, objects, cfg.scenes_per_object,
                           jax.random.fold_in(jax.random.key(cfg.seed), 2000), log=log)
    return scenes, (f"{len(scenes)} validation scenes ({len(objects)} train-split objects whose folder ends in 5, "
                    f"evenly spaced, × {cfg.scenes_per_object} drops)")


def _diff(a, b, prefix="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [prefix.rstrip(".")] if a != b else []


def cached_cell(run_dir, name: str, ident: dict) -> dict | None:
    """The cell's stored value if it was made with `ident`; None otherwise, with a message naming
    what differs when a stale cell is there (it is then recomputed and overwritten)."""
    value = run_dir.cached(name, ident)
    path = run_dir.path / name
    if value is None and path.is_file():
        try:
            stored = json.loads(path.read_text())["ident"]
            what = ", ".join(_diff(stored, json.loads(json.dumps(ident, default=str)))) or "its fingerprint"
        except (OSError, ValueError, KeyError, TypeError):
            what = "unreadable file"
        log(f"{name}: made with other inputs ({what}); recomputing it")
    return value


def cell_ident(cfg: Config, model_digest: str, scenes_digest: str, sim_digest: str, elevation: float,
               start: int, stop: int) -> dict:
    from gg.sim.gripper import DEFAULT_GRIPPER
    from gg.sim.trials import DEFAULT_PROTOCOL

    return {"format": CELL_FORMAT, "scenes": scenes_digest, "rows": [start, stop], "params": model_digest,
            "simulator": sim_digest, "backend": cfg.backend, "protocol": DEFAULT_PROTOCOL.to_dict(),
            "gripper": dataclasses.asdict(DEFAULT_GRIPPER), "seed": cfg.seed, "elevation": elevation,
            "camera": [cfg.distance_m, cfg.fov_y_deg, cfg.size], "k": cfg.k, "padding": cfg.padding,
            "ortho_batch": cfg.ortho_batch, "settings": _ortho_settings_dict(cfg)}


def _ortho_settings(cfg: Config):
    from gg.ortho import OrthoSettings
    from gg.pipelines import jaws_of

    return OrthoSettings(jaws=jaws_of(), threshold=cfg.threshold)


def _ortho_settings_dict(cfg: Config) -> dict:
    from gg.ortho import settings_record

    return json.loads(json.dumps(settings_record(_ortho_settings(cfg)), default=str))


def compute_cell(arch, params, scenes, depth, poses, camera, key, cfg: Config) -> dict:
    """One chunk of scenes: every view's grasp (S, 3) and its simulated verdict."""
    from gg.ortho import predict_grasp_6dof_views_batch
    from gg.pipelines import ortho_to_grasp, sim_success
    from gg.sim.camera import intrinsics
    from gg.types import Grasp6D

    n = len(scenes)
    size = min(cfg.ortho_batch, n)
    k_int = intrinsics(camera)
    settings = _ortho_settings(cfg)
    cols = {f: [] for f in ("usable", "quality", "entropy", "mass", "reason", "status")}
    grasps = []
    for i, start in enumerate(range(0, n, size)):
        idx = np.minimum(np.arange(start, start + size), n - 1)
        m = min(size, n - start)
        r = predict_grasp_6dof_views_batch(arch, params, depth[idx], k_int, poses[idx], jax.random.fold_in(key, i),
                                           k=cfg.k, padding=cfg.padding, settings=settings)
        r = jax.tree.map(lambda a, m=m: np.asarray(a)[:m], r)
        g, found, reason = ortho_to_grasp(r)
        grasps.append(g)
        cols["usable"].append(found)
        # scene-level fields are repeated along the view axis: read them from view 0
        cols["quality"].append(np.where(found, r.scores[:, 0], -np.inf))
        cols["entropy"].append(r.entropy[:, 0])
        cols["mass"].append(r.mass[:, 0])
        cols["reason"].append(reason)
        cols["status"].append(r.status)
    t = {f: np.concatenate(v) for f, v in cols.items()}
    grasp = Grasp6D(*(np.concatenate([g[f] for g in grasps]) for f in range(3)))
    success = np.zeros((n, 3), bool)
    stage = np.empty((n, 3), object)
    for v in range(3):
        res = sim_success(scenes, Grasp6D(*(np.asarray(x)[:, v] for x in grasp)), t["usable"][:, v],
                          jax.random.fold_in(jax.random.fold_in(key, 1 << 20), v), backend=cfg.backend)
        success[:, v] = res["per_scene/success"]
        stage[:, v] = res["per_scene/stage"]
    return {"usable": t["usable"].tolist(), "quality": [[None if not np.isfinite(x) else float(x) for x in row]
                                                        for row in t["quality"]],
            "entropy": t["entropy"].tolist(), "mass": t["mass"].tolist(), "reason": t["reason"].tolist(),
            "status": t["status"].astype(int).tolist(), "success": success.tolist(),
            "stage": stage.astype(str).tolist()}


def cell_table(cells: list[dict]) -> dict:
    """The verdict table (numpy, (S, 3) fields) of a list of cells."""
    t = {f: sum((c[f] for c in cells), []) for f in cells[0]}
    out = {f: np.asarray(t[f]) for f in ("usable", "entropy", "mass", "success", "status")}
    out["usable"] = out["usable"].astype(bool)
    out["success"] = out["success"].astype(bool)
    out["quality"] = np.asarray([[-np.inf if x is None else x for x in row] for row in t["quality"]], float)
    out["reason"] = np.asarray(t["reason"], str)
    out["stage"] = np.asarray(t["stage"], str)
    return out


# ---------------------------------------------------------------------------------------------
# Run


def run(cfg: Config, command: str) -> dict:
    from gg.nets.weights import load_model
    from gg.provenance import simulator_digest
    from gg.rundir import RunDir, tree_digest
    from gg.sim.camera import Camera, camera_poses
    from gg.sim.render import render_depth

    if cfg.chunk < 1 or cfg.ortho_batch < 1 or not cfg.elevations or not cfg.models:
        raise GGError("chunk and ortho_batch must be >= 1, and elevations and models non-empty")
    if any(not 0.0 < e <= 90.0 for e in cfg.elevations):
        raise GGError(f"elevations must be in (0, 90] degrees, got {cfg.elevations}")
    t0 = time.perf_counter()
    run_dir = RunDir(cfg.out, command=command)
    out = run_dir.path
    out.mkdir(parents=True, exist_ok=True)
    scenes, scene_text = scene_set(cfg, out)
    n = len(scenes)
    # canonical dtypes: settled scenes and the same scenes read back from scenes.npz digest alike
    scenes_digest = tree_digest((np.asarray(scenes.object_index, np.int64), np.asarray(scenes.position, np.float64),
                                 np.asarray(scenes.quaternion, np.float64)))
    log(f"{scene_text} ready ({time.perf_counter() - t0:.0f} s)")
    nets = {m: load_model(m, weights_dir=cfg.weights_dir, rss_path=cfg.rss_weights) for m in cfg.models}
    digests = {m: tree_digest(p) for m, (_, p) in nets.items()}
    sim_digest = simulator_digest()
    base = jax.random.key(cfg.seed)
    if cfg.scenes_limit:
        n = min(n, cfg.scenes_limit)
    cameras = {e: Camera(elevation_deg=e, distance_m=cfg.distance_m, fov_y_deg=cfg.fov_y_deg, height=cfg.size,
                         width=cfg.size) for e in cfg.elevations}
    cells, computed = {(m, e): [] for e in cfg.elevations for m in cfg.models}, 0
    bar = make_bar(enabled=True, desc="view_select cells", unit="cell",  # stderr, terminals only
                   total=len(range(0, n, cfg.chunk)) * len(cameras) * len(nets))
    # chunk-major, so that a run stopped early has the same scenes in every (model, elevation)
    for start in range(0, n, cfg.chunk):
        stop = min(start + cfg.chunk, len(scenes))
        idx = np.arange(start, stop)
        for e, camera in cameras.items():
            depth = poses = None
            for m, (arch, params) in nets.items():
                name = f"cells/{m}_e{e:g}_{start:05d}.json"
                ident = cell_ident(cfg, digests[m], scenes_digest, sim_digest, e, start, stop)
                cell = cached_cell(run_dir, name, ident)
                if cell is None:
                    t1 = time.perf_counter()
                    if depth is None:
                        part = scenes.take(idx)
                        depth, poses = render_depth(part, camera), camera_poses(part, camera)
                    key = jax.random.fold_in(jax.random.fold_in(base, int(round(e * 1000))), start)
                    cell = compute_cell(arch, params, scenes.take(idx), depth, poses, camera, key, cfg)
                    run_dir.store(name, ident, cell)
                    computed += 1
                    ok = np.asarray(cell["success"], bool)
                    log(f"{m} {e:g}°: scenes {start}-{stop - 1} in {time.perf_counter() - t1:.0f} s "
                        f"(views ok {ok.sum(0).tolist()}, any {int(ok.any(1).sum())}/{stop - start})")
                cells[(m, e)].append(cell)
                bar.set_postfix_str(f"{m} {e:g}° {start}-{stop - 1}", refresh=False)
                bar.update(1)
    bar.close()
    n = sum(len(c["success"]) for c in cells[next(iter(cells))])
    if n < len(scenes):
        scene_text = f"the first {n} of {scene_text}"
    tables = {k: cell_table(v) for k, v in cells.items()}
    weights, train_text = None, ""
    if cfg.selector_train:
        weights, train_text = train_learned(cfg.selector_train, scenes_digest if cfg.split == "val" else None)
    results = {}
    for (m, e), table in tables.items():
        results[f"{m}/{e:g}"] = {"model": m, "elevation": e,
                                 **evaluate(table, top_margin=cfg.top_margin, top_margins=cfg.top_margins,
                                            weights=weights),
                                 "no_grasp_reasons": _reasons(table)}
    margins = best_margin(results, cfg.top_margins)
    save_verdicts(out / "verdicts.npz", tables, scenes, run_dir)
    summary = {**run_dir.provenance(), "simulator": sim_digest, "split": cfg.split, "scenes": scene_text,
               "n_scenes": n, "weights": digests, "config": dataclasses.asdict(cfg), "learned_selector":
               {"trained_on": train_text, "coefficients": None if weights is None else weights.tolist()},
               "best_margin": margins, "thesis": THESIS, "results": results, "cells_computed": computed,
               "seconds": time.perf_counter() - t0}
    run_dir.write_json("view_select.json", summary)
    run_dir.write_text("view_select.md", markdown(summary))
    plot(summary, out / "view_select.png")
    log(f"done in {summary['seconds']:.0f} s ({computed} cells computed): {out / 'view_select.md'}")
    return summary


def _reasons(table: dict) -> dict:
    out = {}
    for v, name in enumerate(VIEWS):
        for r in table["reason"][:, v]:
            if r:
                out[f"{name}: {r}"] = out.get(f"{name}: {r}", 0) + 1
    return out


def best_margin(results: dict, margins) -> dict:
    """The margin with the best mean quality+margin rate over every (model, elevation) of the run
    (ties: the smallest margin)."""
    mean = {f"{m:g}": float(np.mean([r["margin_sweep"][f"{m:g}"] for r in results.values()])) for m in margins}
    best = max(margins, key=lambda m: (mean[f"{m:g}"], -m))
    return {"margin": best, "mean_rate": mean}


def save_verdicts(path: Path, tables: dict, scenes, run_dir) -> None:
    """The per-scene verdict tables of the run (what a later run's learned selector trains on)."""
    arrays = {}
    for (m, e), t in tables.items():
        for f in ("usable", "quality", "entropy", "mass", "success"):
            arrays[f"{m}/{e:g}/{f}"] = np.asarray(t[f])
    arrays["object_names"] = np.asarray([scenes.objects[int(i)].name for i in scenes.object_index])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    run_dir.write_bytes(path.name, buf.getvalue())


def train_learned(path: str, own_scenes_digest) -> tuple[np.ndarray, str]:
    """Fit the learned selector on every (model, elevation) table of a val run's verdicts.npz.

    Raises:
      GGError: the file is missing, or holds any object that is not a validation object of the
        train split (a selector trained on test objects would be scored on what it saw).
    """
    from gg.sim.objects import is_validation_object

    p = Path(path)
    if not p.is_file():
        raise GGError(f"{p} is missing: run the val preset first (it writes the verdicts the learned selector "
                      "trains on), or pass --set selector_train=")
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    names = arrays.pop("object_names")
    if not all(is_validation_object(str(n)) for n in names):
        raise GGError(f"{p} holds scenes of objects that are not train-split validation objects; the learned "
                      "selector trains on validation objects only")
    keys = sorted({k.rsplit("/", 1)[0] for k in arrays})
    tables = [{f: arrays[f"{k}/{f}"] for f in ("usable", "quality", "entropy", "mass", "success")} for k in keys]
    table = {f: np.concatenate([t[f] for t in tables]) for f in tables[0]}
    w = fit_selector(table)
    return w, (f"{p} ({len(table['success'])} scenes × 3 views of {len(set(names.tolist()))} validation "
               f"objects, tables {', '.join(keys)})")


# ---------------------------------------------------------------------------------------------
# Report


def best_selector(row: dict) -> tuple[str, float]:
    """(name, share of the oracle's rate) of the best non-oracle selector of a result row."""
    shares = {k: v["share_of_oracle"] or 0.0 for k, v in row["selectors"].items() if k != "oracle"}
    name = max(shares, key=lambda k: (shares[k], -SELECTORS.index(k)))
    return name, shares[name]


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def markdown(s: dict) -> str:
    cfg = s["config"]
    lines = ["# View selection (Table 5.3, extended)", "",
             f"- command: `{s['command']}`", f"- machine: {s['machine']}; date: {s['date']}; commit {s['commit']}",
             f"- simulator sha256 {s['simulator'][:12]} (MuJoCo C backend `{cfg['backend']}`)",
             f"- scenes: {s['scenes']}; camera {cfg['distance_m']} m from the object, {cfg['fov_y_deg']}° fov, "
             f"{cfg['size']}² px; orthographic pipeline k = {cfg['k']}, padding {cfg['padding']} px",
             "- weights: " + ", ".join(f"{MODEL_LABELS.get(m, m)} params {d}" for m, d in s["weights"].items()),
             f"- quality + top margin: margin {cfg['top_margin']:g} (config `top_margin`)",
             f"- learned selector: {s['learned_selector']['trained_on'] or 'not run (no selector_train)'}"]
    if s["split"] == "test" and s["n_scenes"] < 1000:
        lines.append(f"- **reduced size: {s['n_scenes']} scenes a cell, not the issue's 1,000**: "
                     f"{cfg['size_note'] or 'a smaller preset'}")
    lines += ["", "Every scene counts: a view without a usable grasp is a `no_grasp` failure. Rates with "
              "Wilson 95 % intervals; (·) the share of the oracle's rate.", ""]
    sel = [k for k in SELECTORS if any(k in r["selectors"] for r in s["results"].values())]
    lines += ["| model | elev. | n | " + " | ".join(LABELS[k] for k in sel) + " | best selector / oracle |",
              "|---|---|---|" + "---|" * (len(sel) + 1)]
    for r in s["results"].values():
        cells = []
        for k in sel:
            x = r["selectors"][k]
            share = "" if k == "oracle" else f" ({_pct(x['share_of_oracle'])})"
            cells.append(f"{_pct(x['rate'])} [{_pct(x['ci95'][0])}, {_pct(x['ci95'][1])}]{share}")
        name, best = best_selector(r)
        lines.append(f"| {MODEL_LABELS.get(r['model'], r['model'])} | {r['elevation']:g}° | "
                     f"{r['selectors']['oracle']['n']} | " + " | ".join(cells)
                     + f" | {LABELS[name]}: {_pct(best)}{' ≥ 90 %' if best >= 0.9 else ' < 90 %'} |")
    lines += [""]
    for m in dict.fromkeys(r["model"] for r in s["results"].values()):
        rs = [r for r in s["results"].values() if r["model"] == m]
        met = all(best_selector(r)[1] >= 0.9 for r in rs)
        lines.append(f"- Target for {MODEL_LABELS.get(m, m)} (the best selector ≥ 90 % of the oracle's rate at every "
                     f"elevation): **{'met' if met else 'not met'}** (point estimates; see the intervals)."
                     + "".join(f" {r['elevation']:g}°: {LABELS[best_selector(r)[0]]} {_pct(best_selector(r)[1])}."
                               for r in rs))
    lines += ["", f"Thesis Table 5.3 ({MODEL_LABELS[THESIS['model']]}, {THESIS['elevation']:g}° camera, 5 drops "
              f"per object): oracle {_pct(THESIS['oracle'])}, entropy {_pct(THESIS['entropy'])}, mass "
              f"{_pct(THESIS['mass'])}."]
    key = f"{THESIS['model']}/{THESIS['elevation']:g}"
    if key in s["results"]:
        r = s["results"][key]["selectors"]
        lines.append(f"Ours at the same setting: oracle {_pct(r['oracle']['rate'])}, entropy "
                     f"{_pct(r['entropy']['rate'])}, mass {_pct(r['mass']['rate'])}; gaps "
                     + ", ".join(f"{k} {100 * (r[k]['rate'] - THESIS[k]):+.1f} points"
                                 for k in ("oracle", "entropy", "mass")) + ".")
    lines += ["", "## Forced views (per-view accuracy over all scenes)", "",
              "| model | elev. | front | side | top |", "|---|---|---|---|---|"]
    for r in s["results"].values():
        lines.append(f"| {MODEL_LABELS.get(r['model'], r['model'])} | {r['elevation']:g}° | "
                     + " | ".join(_pct(r["forced"][v]["rate"]) for v in VIEWS) + " |")
    lines += ["", "## View shares and accuracy within the chosen view", "",
              "share front / side / top (success rate where chosen)", "",
              "| model | elev. | " + " | ".join(LABELS[k] for k in sel if k != "oracle") + " |",
              "|---|---|" + "---|" * (len(sel) - 1)]
    for r in s["results"].values():
        cells = []
        for k in sel:
            if k == "oracle":
                continue
            v = r["selectors"][k]["views"]
            cells.append(" / ".join(f"{_pct(v[n]['share'])} ({_pct(v[n]['accuracy'])})" for n in VIEWS))
        lines.append(f"| {MODEL_LABELS.get(r['model'], r['model'])} | {r['elevation']:g}° | " + " | ".join(cells)
                     + " |")
    lines += ["", "## Failure stages of each selector (counts)", ""]
    for r in s["results"].values():
        parts = [f"{k}: " + (", ".join(f"{st} {c}" for st, c in r["selectors"][k]["failure_stages"].items())
                             or "none") for k in sel]
        lines.append(f"- {MODEL_LABELS.get(r['model'], r['model'])} {r['elevation']:g}°: " + "; ".join(parts))
    lines += ["", "## No-grasp reasons per forced view (counts)", ""]
    for r in s["results"].values():
        lines.append(f"- {MODEL_LABELS.get(r['model'], r['model'])} {r['elevation']:g}°: "
                     + ("; ".join(f"{k} ({c})" for k, c in sorted(r["no_grasp_reasons"].items())) or "none"))
    bm = s["best_margin"]
    lines += ["", "## Top margin sweep (quality + top margin, mean rate over the run's cells)", "",
              ", ".join(f"{m}: {_pct(v)}" for m, v in bm["mean_rate"].items())
              + f"; best on this run: {bm['margin']:g}"
              + (" (this is the validation run: the margin to use on test)" if s["split"] == "val" else
                 " (test run: reported only, the margin used is the one chosen on validation)"), ""]
    return "\n".join(lines)


def plot(s: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(dict.fromkeys(r["model"] for r in s["results"].values()))
    fig, axes = plt.subplots(1, len(models), figsize=(5.2 * len(models), 4.2), squeeze=False)
    sel = [k for k in SELECTORS if any(k in r["selectors"] for r in s["results"].values())]
    for ax, m in zip(axes[0], models):
        rs = sorted((r for r in s["results"].values() if r["model"] == m), key=lambda r: r["elevation"])
        x = np.array([r["elevation"] for r in rs])
        for i, k in enumerate(sel):
            y = np.array([r["selectors"][k]["rate"] for r in rs])
            err = np.array([[r["selectors"][k]["rate"] - r["selectors"][k]["ci95"][0] for r in rs],
                            [r["selectors"][k]["ci95"][1] - r["selectors"][k]["rate"] for r in rs]])
            ax.errorbar(x + 0.8 * (i - (len(sel) - 1) / 2), 100 * y, yerr=100 * err, marker="o", capsize=2,
                        linestyle="--" if k == "oracle" else "-", label=LABELS[k])
        if m == THESIS["model"]:
            for k, mk in (("oracle", "*"), ("entropy", "x"), ("mass", "+")):
                ax.plot([THESIS["elevation"]], [100 * THESIS[k]], mk, color="k", markersize=9,
                        label=f"thesis {k}")
        ax.set_title(f"{MODEL_LABELS.get(m, m)}: {s['split']}, {s['n_scenes']} scenes a point", fontsize=9)
        ax.set_xlabel("camera elevation (°)")
        ax.set_ylabel("grasp success (%, Wilson 95 % CI)")
        ax.set_xticks(sorted(set(x.tolist())))
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    from gg.io import write_bytes_atomic

    write_bytes_atomic(path, buf.getvalue())


if __name__ == "__main__":
    sys.exit(main())
