"""The analytic fallback on training images (issue 18): where the network finds no grasp, does the sampler?

    python experiments/fallback_train.py        # data/simgrasp's training images, data/mined_ggcnn_plus

The shipped GG-CNN+'s own top-5 grasps on the data engine's training images were simulated once
(`gg.mining`, the folder `--mined`; its inference settings). This script takes the training images
where none of those five was usable (no peak above the threshold, or none whose gripper clears the
table), runs the non-learned baseline on them (`gg.sim.baselines`: the antipodal sampler's best
candidate under the analytic score, as the headline's analytic row) and simulates it, then runs the
same baseline on every training image. It reports, on the training images:
- the network's top-1 success (mined slot 0; an image without a grasp fails);
- the analytic baseline's success;
- the hybrid `gg.pipelines.with_fallback`: the network's grasp, and the baseline's where the network
  has none.
Training images only: the rule has no free parameter, and this is where it is judged before the test
table runs it once. Writes `--out` (JSON, with the command and the machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.rundir import RunDir
from gg.types import GGError, exits_on_error


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def analytic_trials(records, depth, rows, camera, key, *, n: int, batch: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """(found (M,), success (M,)) of the analytic baseline's grasp on the record rows `rows`."""
    from gg.pipelines import sim_success
    from gg.sim.baselines import analytic_choice, sample_image_candidates

    found, success = [], []
    for start in range(0, len(rows), batch):
        idx = rows[start:start + batch]
        k = jax.random.fold_in(key, start)
        cand = sample_image_candidates(depth[idx], records.pose[idx], camera, jax.random.fold_in(k, 1), n=n)
        grasp, f, _ = analytic_choice(depth[idx], records.pose[idx], camera, cand)
        m = sim_success(records.scenes.take(records.scene[idx]), type(grasp)(*(np.asarray(x)[:, 0] for x in grasp)),
                        np.asarray(f)[:, 0], jax.random.fold_in(k, 10))
        found.append(np.asarray(f)[:, 0])
        success.append(np.asarray(m["per_scene/success"], bool))
        log(f"analytic: {start + len(idx)}/{len(rows)} images, success {np.concatenate(success).mean():.4f}")
    return np.concatenate(found), np.concatenate(success)


def rate(x) -> dict:
    from gg.stats import wilson_interval

    x = np.asarray(x, bool)
    lo, hi = wilson_interval(int(x.sum()), len(x))
    return {"success": int(x.sum()), "n": len(x), "rate": round(float(x.mean()), 4),
            "ci95": [round(lo, 4), round(hi, 4)]}


@exits_on_error("fallback_train")
def main(argv=None) -> int:
    from gg.mining import load_mined
    from gg.sim.datagen import engine_set, split_rows
    from gg.pipelines import with_fallback

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="data/simgrasp")
    ap.add_argument("--mined", default="data/mined_ggcnn_plus")
    ap.add_argument("--depth-cache", default="runs/fallback_train/depth",
                    help="the re-rendered depth's cache (.npy/.sha), keyed by the records")
    ap.add_argument("--candidates", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-scenes", type=int, default=450)
    ap.add_argument("--out", default="results/fallback_train.json")
    args = ap.parse_args(argv)
    if args.candidates < 1:
        raise GGError(f"--candidates must be >= 1, got {args.candidates}")

    records, _, ecfg, depth, digest = engine_set(args.data, Path(args.depth_cache), log=log)
    rows, _ = split_rows(records, args.val_scenes)
    mined = load_mined(args.mined, len(records.scene), records_digest=digest)
    found_net = np.asarray(mined.valid)[rows].any(1)
    net_top1 = np.asarray(mined.success)[rows, 0] & np.asarray(mined.valid)[rows, 0]
    log(f"{len(rows)} training images; the network has no usable grasp on {int((~found_net).sum())}")
    key = jax.random.key(args.seed)
    found_a, success_a = analytic_trials(records, depth, rows, ecfg.camera(), key, n=args.candidates)
    hybrid, hybrid_found, from_fallback = with_fallback(net_top1, found_net, success_a, found_a)
    hybrid &= hybrid_found
    miss = ~found_net
    command = "python experiments/fallback_train.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = {**RunDir(Path(args.out).parent, command=command.strip()).provenance(),
           "data": args.data, "mined": args.mined, "images": len(rows),
           "network_no_grasp": int(miss.sum()),
           "network_top1": rate(net_top1), "analytic": rate(success_a & found_a),
           "hybrid": rate(hybrid), "fallback_used": int(from_fallback.sum()),
           "on_network_no_grasp": {"analytic": rate((success_a & found_a)[miss]) if miss.any() else None,
                                   "objects": sorted({records.scenes.objects[i].name for i in
                                                      records.scenes.object_index[records.scene[rows[miss]]]})}}
    write_bytes_atomic(Path(args.out), (json.dumps(out, indent=1) + "\n").encode())
    log(json.dumps({k: out[k] for k in ("network_no_grasp", "network_top1", "analytic", "hybrid")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
