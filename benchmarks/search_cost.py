"""Cost of the Net2Net beam search: wall time per node and per depth level, and the full search.

Runs a real search (gg.search.beam_search with gg.nets.train) from GG-CNN on a synthetic
dataset (default 1,000 images of 300×300: a table with one box, one grasp rectangle across it;
80/20 image-wise split) on whatever `jax.devices()` gives, for `--measure-depth` levels of a
single beam pass (the first levels of the first lookahead round), and times:

  * every node (operator + training `--epochs` epochs + validation IoU/loss + writing), split
    into the first node of an architecture (includes jit compilation) and the rest;
  * one training epoch of GG-CNN without compilation (second call), and compilation alone;
  * each depth level.

It then counts the nodes of the full search (lookahead, `--depth`, `--k`, conv layers only,
retrain `--retrain`) for the worst case in which every chosen node adds a conv layer (deepen
makes later nodes have more children) and extrapolates its time as
nodes × (measured seconds per node); the thesis setting is depth 5, k 3, e 2.

    python benchmarks/search_cost.py                       # 1,000 × 300×300, k 3, e 2, 2 levels
    python benchmarks/search_cost.py --n-images 64 --size 96 --measure-depth 1   # quick CPU check
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from gg.nets.arch import get_arch, init
from gg.nets.train import Data
from gg.search.beam import SearchConfig, beam_search, make_trainer
from gg.search.net2net import expansion_ops


def synthetic_boxes(n: int, size: int, seed: int) -> Data:
    """n depth images (metres): a 0.6 m table, one box 3–8 cm high, one rectangle across its short side."""
    rng = np.random.default_rng(seed)
    depth = np.full((n, size, size), 0.6, np.float32)
    rects = np.zeros((n, 1, 4, 2), np.float32)
    s = size / 300
    for i in range(n):
        r, c = rng.integers(int(100 * s), int(200 * s), size=2)
        h, w = int(rng.integers(8, 20) * s) + 1, int(rng.integers(20, 45) * s) + 1
        depth[i, r - h:r + h, c - w:c + w] -= rng.uniform(0.03, 0.08)
        o, j = h + int(10 * s) + 1, max(1, int(8 * s))
        rects[i, 0] = [[r - o, c - j], [r + o, c - j], [r + o, c + j], [r - o, c + j]]
    return Data(depth, rects, np.ones((n, 1), bool))


def count_lookahead_nodes(conv_layers: int, depth: int, k: int, retrain: int) -> int:
    """Nodes trained by the lookahead search when every node has the most children possible.

    Round r (1..depth) runs a beam pass of depth - r + 1 levels from a model at depth r - 1;
    a node at depth j has at most 2·(conv_layers + j) children (widen + deepen per conv layer,
    each deepen adding one). Level 1 has the root's children, each further level k nodes' children.
    No reuse across rounds is counted (with retrain > 0 there is none).
    """
    total = 0
    for r in range(1, depth + 1):
        root_depth = r - 1
        for level in range(1, depth - r + 2):
            parents = 1 if level == 1 else k
            total += parents * 2 * (conv_layers + root_depth + level - 1)
        total += 1 if retrain > 0 else 0
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-images", type=int, default=1000)
    ap.add_argument("--size", type=int, default=300, help="image side (px); a multiple of 12 for GG-CNN")
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--depth", type=int, default=5, help="depth of the extrapolated full search")
    ap.add_argument("--measure-depth", type=int, default=2, help="beam levels actually run and timed")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--retrain", type=int, default=8, help="retrain epochs of the extrapolated search")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--start", default="ggcnn")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args()

    dev = jax.devices()[0]
    data = synthetic_boxes(args.n_images, args.size, args.seed)
    n_val = args.n_images // 5
    train_d = jax.device_put(Data(data.depth[n_val:], data.rects[n_val:], data.rect_valid[n_val:]))
    val_d = jax.device_put(Data(data.depth[:n_val], data.rects[:n_val], data.rect_valid[:n_val]))
    trainer = make_trainer(train_d, val_d, batch_size=args.batch_size)
    arch = get_arch(args.start)
    params = init(jax.random.key(args.seed), arch)

    # One epoch of the start model: first call (compile + run), then a warm call.
    t0 = time.perf_counter()
    p1, _, _ = trainer.train_fn(arch, params, None, 1, jax.random.key(1))
    jax.block_until_ready(p1)
    t1 = time.perf_counter()
    p2, _, _ = trainer.train_fn(arch, params, None, 1, jax.random.key(2))
    jax.block_until_ready(p2)
    t2 = time.perf_counter()
    trainer.eval_fn(arch, p2)
    t3 = time.perf_counter()
    trainer.eval_fn(arch, p2)
    t4 = time.perf_counter()
    epoch_s, compile_train_s = t2 - t1, (t1 - t0) - (t2 - t1)
    eval_s, compile_eval_s = t4 - t3, (t3 - t2) - (t4 - t3)

    # A real search, timed per node and per level.
    stamps: list[tuple[str, int, float]] = []
    last = [time.perf_counter()]

    def on_node(node):
        now = time.perf_counter()
        stamps.append((node.id, node.depth, now - last[0]))
        last[0] = now

    cfg = SearchConfig(k=args.k, depth=args.measure_depth, epochs=args.epochs, lookahead=False, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        t_search = time.perf_counter()
        last[0] = t_search
        res = beam_search(arch, params, trainer, Path(tmp) / "search", config=cfg, callback=on_node)
        search_s = time.perf_counter() - t_search
    child_times = [s for i, d, s in stamps if d > 0]
    per_level = {d: sum(s for _, dd, s in stamps if dd == d) for d in range(1, args.measure_depth + 1)}
    per_node = statistics.mean(child_times)
    n_full = count_lookahead_nodes(len({o.layer for o in expansion_ops(arch)}), args.depth, args.k, args.retrain)
    retrain_nodes = args.depth if args.retrain > 0 else 0
    full_s = (n_full - retrain_nodes) * per_node + retrain_nodes * (args.retrain * epoch_s + eval_s)

    out = {
        "device": str(dev), "platform": dev.platform, "host": platform.node(), "jax": jax.__version__,
        "images": args.n_images, "size": args.size, "train_images": args.n_images - n_val, "k": args.k,
        "epochs": args.epochs, "batch_size": args.batch_size,
        "epoch_s_warm": epoch_s, "train_images_per_s": (args.n_images - n_val) / epoch_s,
        "compile_train_s": compile_train_s, "eval_s_warm": eval_s, "compile_eval_s": compile_eval_s,
        "measured_levels": args.measure_depth, "measured_nodes": len(child_times), "search_s": search_s,
        "node_s_mean": per_node, "node_s_median": statistics.median(child_times),
        "node_s_min": min(child_times), "node_s_max": max(child_times),
        "level_s": per_level, "best_path": list(res.path),
        "full_search": {"depth": args.depth, "k": args.k, "epochs": args.epochs, "retrain": args.retrain,
                        "lookahead": True, "nodes_upper_bound": n_full, "estimated_s": full_s,
                        "estimated_h": full_s / 3600},
    }
    print(f"device: {dev} ({dev.platform}), jax {jax.__version__}")
    print(f"dataset: {args.n_images} × {args.size}×{args.size} (train {args.n_images - n_val}), "
          f"batch {args.batch_size}")
    print(f"GG-CNN epoch (warm): {epoch_s:.2f} s = {out['train_images_per_s']:.0f} img/s; "
          f"compile {compile_train_s:.1f} s")
    print(f"validation (warm): {eval_s:.2f} s; compile {compile_eval_s:.1f} s")
    print(f"search: {len(child_times)} nodes in {args.measure_depth} levels, {search_s:.1f} s; per node mean "
          f"{per_node:.1f} s, median {out['node_s_median']:.1f} s (e={args.epochs}, incl. compile)")
    for d, s in per_level.items():
        print(f"  level {d}: {s:.1f} s ({sum(1 for _, dd, _ in stamps if dd == d)} nodes)")
    print(f"full lookahead search depth {args.depth}, k {args.k}, e {args.epochs}, r {args.retrain}: "
          f"≤ {n_full} nodes, ≈ {full_s / 3600:.2f} h")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
