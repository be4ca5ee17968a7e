"""`predict_grasp` (and the orthographic pipeline) at this checkout against another revision, side by side.

A speed change is a ratio measured in one run: this script checks the base revision out into a
temporary git worktree, then runs the same timing child in the base tree and in this one in
turn, `--rounds` times each (ABAB…, every child a fresh process that compiles, warms up, then
times), so that a change in the machine's load hits both. Each child times, on the shipped
weights (`gg.nets.load_pretrained`; a tree without them uses the published RSS weights):

  * one 300×300 image through `predict_grasp` (k=1, default σ's), from a device array;
  * a batch of `--batch` images, per image;
  * with --ortho, one 500×500 frame through `gg.ortho.predict_grasp_6dof`.
The inputs are made once, here (`bench_common.depth_images`, `bench_common.box_scene`), and read by
both trees' children, so that both time the same arrays.

    python benchmarks/predict_ab.py --base e3b9f02 --out results/predict_ab_cpu.json

The JSON holds every round's medians and, per figure, the median over rounds of base / this.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, statistics, sys, time
import numpy as np, jax, jax.numpy as jnp
import gg
from gg.nets import load_pretrained
inputs, reps, model = sys.argv[1], int(sys.argv[2]), sys.argv[3]
arch, params = load_pretrained(model)
data = np.load(inputs)
imgs = jnp.asarray(data["images"])
batch, one = imgs.shape[0], imgs[0]
def timed(fn, n):
    for _ in range(3):
        jax.block_until_ready(fn())
    ts = []
    for _ in range(n):
        t = time.perf_counter(); jax.block_until_ready(fn()); ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)
out = {"one_image_ms": timed(lambda: gg.predict_grasp(arch, params, one), reps),
       f"batch{batch}_ms_per_image": timed(lambda: gg.predict_grasp(arch, params, imgs), max(3, reps // batch)) / batch}
if "ortho_depth" in data:
    from gg.geometry import Intrinsics
    from gg.ortho import predict_grasp_6dof
    depth, intr, ext = data["ortho_depth"], Intrinsics(*map(float, data["ortho_intrinsics"])), data["ortho_extrinsics"]
    out["ortho_frame_ms"] = timed(lambda: predict_grasp_6dof(arch, params, depth, intr, ext, jax.random.key(0)),
                                  max(5, reps // 4))
print("RESULT " + json.dumps(out))
"""


def write_inputs(path: Path, args) -> None:
    """The inputs both trees time, made once here: `--batch` depth images (`bench_common.depth_images`)
    and, with --ortho, `bench_common.box_scene(500)`."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_common import box_scene, depth_images  # pylint: disable=import-outside-toplevel

    arrays = {"images": depth_images(args.batch, np.random.default_rng(0))}
    if args.ortho:
        depth, intr, ext = box_scene(500)
        arrays.update(ortho_depth=depth, ortho_intrinsics=np.asarray(tuple(intr), np.float64), ortho_extrinsics=ext)
    np.savez(path, **arrays)


def run_child(tree: Path, inputs: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-c", CHILD, str(inputs), str(args.repeats), args.model]
    res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    line = [l for l in res.stdout.splitlines() if l.startswith("RESULT ")]
    if res.returncode or not line:
        raise SystemExit(f"predict_ab: the child in {tree} failed:\n{res.stderr[-2000:]}")
    return json.loads(line[-1][len("RESULT "):])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the git revision to compare with (e.g. a commit or main)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=60, help="timed single-image calls per child")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--model", default="ggcnn", help="shipped weights (gg.nets.load_pretrained name)")
    ap.add_argument("--ortho", action="store_true", help="also time a 500×500 frame of predict_grasp_6dof")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from gg.provenance import machine_info

    rev = subprocess.run(["git", "rev-parse", "--verify", f"{args.base}^{{commit}}"], cwd=ROOT, capture_output=True,
                         text=True, check=False)
    if rev.returncode:
        raise SystemExit(f"predict_ab: {args.base!r} is not a revision of this repository")
    base_rev = rev.stdout.strip()
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    rounds: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="gg-ab-") as tmp:
        inputs = Path(tmp) / "inputs.npz"
        write_inputs(inputs, args)
        tree = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), base_rev], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            for r in range(args.rounds):
                rounds.append({"base": run_child(tree, inputs, args), "this": run_child(ROOT, inputs, args)})
                print(f"round {r + 1}: base {rounds[-1]['base']}  this {rounds[-1]['this']}", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False,
                           capture_output=True)
    keys = rounds[0]["this"].keys()
    summary = {k: {"base_ms": statistics.median(r["base"][k] for r in rounds),
                   "this_ms": statistics.median(r["this"][k] for r in rounds),
                   "speedup": statistics.median(r["base"][k] / r["this"][k] for r in rounds)} for k in keys}
    for k, v in summary.items():
        print(f"{k}: base {v['base_ms']:.2f} ms, this {v['this_ms']:.2f} ms -> {v['speedup']:.2f}x")
    result = {"benchmark": "predict_ab", "command": "python benchmarks/predict_ab.py " + " ".join(argv or sys.argv[1:]),
              "base": base_rev, "this": head + ("+changes" if dirty else ""), "model": args.model,
              "machine": machine_info(), "rounds": rounds, "summary": summary}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
