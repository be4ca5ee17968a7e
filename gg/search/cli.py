"""`gg search`: grow a start model by Net2Net operators and beam search on an HDF5 dataset.

    gg search --start ggcnn [--weights ggcnn_rss_epoch29.hdf5] --data D.h5 --out runs/search \
        --k 3 --depth 5 --epochs 2 --retrain 8 --heuristic iou [--no-lookahead] [--expand-transpose]

    gg search ... --heuristic sim [--sim-objects 20 --sim-scenes 5 | --sim-scenes-file S.h5] \
        [--sim-backend mjx|c]

Rerunning the same command resumes an interrupted search; a rerun whose data (its content, not
its path), settings or search code differ is refused with the names of what differs, unless
`--allow-changed NAME,...` allows those names. Writes `index.json` (the tree),
one checkpoint per node, `report.md` (the table) and `search.png` (score vs depth).

Heuristic "sim" (simulated grasp success, `gg.search.sim_heuristic`): every new node of a beam
level predicts a top-down grasp on each validation scene's nadir depth image and all of them
run in one batched `run_trials` call. The validation scenes are held-out TRAIN-split objects
(the last --sim-objects of random_urdfs' train split, --sim-scenes drops each, generated once
into `<out>/sim_val_scenes.h5`), or the scenes of --sim-scenes-file; never the test split,
which is kept for the final evaluation. A --data file whose object names include a validation
object is refused. The camera is the thesis's nadir camera (1.5 m, 40° field of view) at the
dataset's image size. The sim settings are stored in `<out>/sim_heuristic.json`; a resume must
use the same.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from gg.io import strict_json, write_bytes_atomic
from gg.types import GGError, exits_on_error


def add_search_args(p: argparse.ArgumentParser) -> None:
    """The `gg search` arguments (the main CLI registers them)."""
    p.add_argument("--start", default="ggcnn", help="start architecture (gg.nets.ARCHS name); default ggcnn")
    p.add_argument("--weights", help="start weights (.msgpack checkpoint or Keras .hdf5); default: random init")
    p.add_argument("--data", required=True, help="HDF5 dataset (gg.data.h5 format)")
    p.add_argument("--out", required=True, help="search folder (resumed when it exists)")
    p.add_argument("--k", type=int, default=3, help="beam size (default 3)")
    p.add_argument("--depth", type=int, default=5, help="operators from the start model (default 5)")
    p.add_argument("--epochs", type=int, default=2, help="epochs after each operator, e (default 2)")
    p.add_argument("--retrain", type=int, default=0, help="epochs for each chosen model, r (default 0)")
    p.add_argument("--heuristic", choices=("iou", "loss", "sim"), default="iou",
                   help="validation IoU, validation loss, or simulated grasp success on held-out scenes")
    p.add_argument("--sim-objects", type=int, default=20,
                   help="sim: held-out validation objects, the last N of the train split (default 20)")
    p.add_argument("--sim-scenes", type=int, default=5, help="sim: scenes per validation object (default 5)")
    p.add_argument("--sim-scenes-file", help="sim: scenes HDF5 (gg.sim.save_scenes) to validate on instead")
    p.add_argument("--sim-backend", default="mjx",
                   help="sim: trial backend, mjx (batched MJX in JAX, default), warp (MJX's Warp implementation) "
                        "or c (MuJoCo C)")
    p.add_argument("--lookahead", action=argparse.BooleanOptionalAction, default=True,
                   help="beam search with lookahead (Listing 4.2; default) or a single pass (4.1)")
    p.add_argument("--expand-transpose", action="store_true", help="also expand transposed-conv layers")
    p.add_argument("--factor", type=float, default=2, help="widening factor (default 2)")
    p.add_argument("--noise", type=float, default=0.0, help="symmetry-breaking noise of widen (default 0)")
    p.add_argument("--opt-state", choices=("fresh", "map"), default="fresh",
                   help="children start a fresh RMSProp state (default) or map the parent's")
    p.add_argument("--val-fraction", type=float, default=0.2, help="image-wise validation split (default 0.2)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--allow-changed", default="", metavar="NAME,...",
                   help="resume although these settings differ from the stored search's (e.g. data,lr)")


def _split(n: int, val_fraction: float, seed: int):
    import jax
    import numpy as np

    if not 0 < val_fraction < 1:
        raise GGError(f"--val-fraction must be in (0, 1), got {val_fraction}")
    n_val = max(1, int(round(n * val_fraction)))
    if n - n_val < 1:
        raise GGError(f"dataset of {n} images is too small for a validation split of {val_fraction}")
    order = np.asarray(jax.random.permutation(jax.random.fold_in(jax.random.key(seed), 0x5EA7C4), n))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _sim_score_batch_fn(args: argparse.Namespace, out: Path, image_shape: tuple[int, int], object_names):
    """The "sim" heuristic of `gg search`: validation scenes, camera, stored settings (see the docstring)."""
    import jax
    import numpy as np

    from gg.io import write_bytes_atomic
    from gg.search.sim_heuristic import make_sim_score_batch_fn, validation_objects
    from gg.sim import Camera, load_scenes, make_scenes

    key = jax.random.fold_in(jax.random.key(args.seed), 0x5C0DE)
    k_scenes, k_score = jax.random.split(key)
    if args.sim_scenes_file:
        scenes = load_scenes(args.sim_scenes_file)
    else:
        if args.sim_scenes < 1:
            raise GGError(f"--sim-scenes must be >= 1, got {args.sim_scenes}")
        out.mkdir(parents=True, exist_ok=True)
        scenes = make_scenes(validation_objects(args.sim_objects), args.sim_scenes, k_scenes,
                             out=str(out / "sim_val_scenes.h5"))
    if len(scenes) == 0:
        raise GGError("no validation scenes for --heuristic sim")
    names = sorted({o.name for o in scenes.objects})
    overlap = sorted(set(names) & {str(n) for n in object_names})
    if overlap:
        raise GGError(f"the training data holds the sim validation objects {overlap[:5]}; "
                      "validate on other objects (--sim-objects / --sim-scenes-file)")
    camera = Camera(height=image_shape[0], width=image_shape[1])
    settings = {"backend": args.sim_backend, "scenes_file": args.sim_scenes_file,
                "objects": [o.mesh_hash or o.name for o in scenes.objects], "n_scenes": len(scenes),
                "scene_seeds": np.asarray(scenes.seed).tolist(), "camera": [camera.height, camera.width]}
    record = out / "sim_heuristic.json"
    if record.is_file() and json.loads(record.read_text()) != settings:
        raise GGError(f"{out} holds a search with other sim settings ({record}); use a new --out or the same")
    write_bytes_atomic(record, json.dumps(settings).encode())
    return make_sim_score_batch_fn(scenes, camera, k_score, backend=args.sim_backend)


def _node_bar(out: Path, *, enabled: bool):
    """A bar over the search's scored nodes (those of an interrupted run count as done) and the best score."""
    from gg.progress import make_bar
    from gg.search.beam import INDEX, load_search

    scores = []
    if (out / INDEX).is_file():
        try:
            scores = [n.score for n in load_search(out).nodes.values() if n.score is not None]
        except (GGError, ValueError, KeyError, TypeError):
            pass  # an unreadable index is beam_search's to report
    best = max(scores, default=-math.inf)
    bar = make_bar(enabled=enabled, desc="search", unit="node", initial=len(scores))
    if scores:
        bar.set_postfix(best=f"{best:.4g}", refresh=False)
    return bar, best


def run_search_cli(args: argparse.Namespace) -> int:
    """Run `gg search` from parsed arguments; prints one JSON line per node and a summary."""
    import jax

    from gg.data.h5 import read_dataset
    from gg.nets import get_arch, init
    from gg.nets.train import Data
    from gg.search.beam import SearchConfig, beam_search, make_trainer
    from gg.progress import emit
    from gg.rundir import tree_digest
    from gg.search.report import plot_search, search_table

    if args.weights:
        from gg.nets.weights import load_weights

        arch, params = load_weights(args.weights, None)
    else:
        arch = get_arch(args.start)
        params = init(jax.random.key(args.seed), arch)
    ds = read_dataset(args.data)
    tr, va = _split(ds.depth.shape[0], args.val_fraction, args.seed)
    train_d = Data(ds.depth[tr], ds.rects[tr], ds.rect_valid[tr])
    val_d = Data(ds.depth[va], ds.rects[va], ds.rect_valid[va])
    trainer = make_trainer(train_d, val_d, batch_size=args.batch_size, lr=args.lr,
                           keep_opt_state=args.opt_state == "map")
    settings = {"data": tree_digest((ds.depth, ds.rects, ds.rect_valid)), "lr": args.lr,
                "batch_size": args.batch_size, "val_fraction": args.val_fraction, "start_arch": arch.to_dict()}
    cfg = SearchConfig(k=args.k, depth=args.depth, epochs=args.epochs, retrain=args.retrain,
                       lookahead=args.lookahead, expand_transpose=args.expand_transpose, heuristic=args.heuristic,
                       factor=args.factor, noise=args.noise, opt_state=args.opt_state, seed=args.seed)

    out = Path(args.out)

    def progress(node):
        nonlocal best_score
        emit(strict_json({"node": node.id, "depth": node.depth, "score": node.score, "params": node.n_params,
                         "arch": str(node.arch)}))
        best_score = max(best_score, node.score)
        bar.set_postfix(depth=node.depth, best=f"{best_score:.4g}", refresh=False)
        bar.update(1)

    score_batch_fn = None
    if args.heuristic == "sim":
        score_batch_fn = _sim_score_batch_fn(args, out, tuple(ds.depth.shape[1:]), ds.object_names)
    bar, best_score = _node_bar(out, enabled=not args.no_progress)
    try:
        res = beam_search(arch, params, trainer, args.out, config=cfg, callback=progress,
                          score_batch_fn=score_batch_fn, settings=settings,
                          allow_changed=[n.strip() for n in args.allow_changed.split(",") if n.strip()])
    finally:
        bar.close()
    write_bytes_atomic(out / "report.md", (f"# Search {out.name}\n\nSettings: `{cfg}`\n\n## Chosen path\n\n"
                                           + search_table(res, chosen_only=True) + "\n## All nodes\n\n"
                                           + search_table(res)).encode())
    plot_search(res, out / "search.png")
    best = res.best
    print(strict_json({"out": str(out), "path": list(res.path), "best": best.id, "score": best.score,
                      "arch": str(best.arch), "params": best.n_params, "nodes": len(res.nodes)}))
    return 0


@exits_on_error("gg search")
def search_main(argv: list[str] | None = None) -> int:
    """Stand-alone entry: `python -m gg.search.cli ARGS` (the `gg search` command calls the same)."""
    p = argparse.ArgumentParser(prog="gg search", description=__doc__.splitlines()[0])
    add_search_args(p)
    return run_search_cli(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(search_main())
