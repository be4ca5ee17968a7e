"""How to rank the sampler's candidates (issue 18), chosen on validation objects from stored verdicts.

    python experiments/rank_select.py      # GG-CNN+, data/simgrasp and data/simgrasp_seed1

The data engine simulated all 64 antipodal candidates of every image, so on its validation
images (objects whose folder number ends in 5, never trained on) any rule that picks one
candidate per image is scored by a lookup, without a new trial. The rule here is the headline's
`antipodal + <network> score` row with a weight on the analytic score
(`gg.pipelines.scored_candidates(analytic_weight=w)`): a candidate's score is the network's
smoothed quality at its centre plus w times its analytic score (`gg.sim.baselines`); w = 0 is the
network alone, "analytic" is the analytic score alone. Only candidates whose gripper clears the
table can be picked, as in the pipeline.

Each weight's top-1 success is reported per set and pooled, with scene-paired 95 % intervals
against w = 0 and against the analytic score; `best` is the weight with the highest pooled
success (ties: the smaller weight). Writes `<out>/rank_select.json` and `rank_select.md`, with the
command and the machine. Depth is re-rendered from the stored scenes and cached under `<out>`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gg.io import write_bytes_atomic
from gg.rundir import RunDir
from gg.types import GGError, exits_on_error

WEIGHTS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def validation_set(folder: str, cache_dir: Path):
    """(records restricted to the validation rows, their (M, H, W) depth, EngineConfig) of an engine folder;
    the depth is cached in `cache_dir` (`gg.sim.datagen.cached_depth`)."""
    from gg.sim.datagen import cached_depth, engine_config, load_records, records_digest, validation_mask

    man, ecfg = engine_config(folder)
    records = load_records(folder, config=(man, ecfg))
    rows = np.flatnonzero(validation_mask(records))
    if not len(rows):
        raise GGError(f"{folder} has no validation images (objects whose folder number ends in 5)")
    per_row = ("scene", "view", "pose", "row", "col", "angle", "width_px", "valid", "success", "stage")
    sub = records._replace(**{f: np.asarray(getattr(records, f))[rows] for f in per_row})
    depth = cached_depth(sub, ecfg, cache_dir / f"{Path(folder).name}_val_depth", records_digest(sub))
    return sub, depth, ecfg


def score_set(arch, params, how, records, depth, camera) -> dict:
    """({rule name: (M,) bool top-1 success}, {"images", "usable_candidates_mean", "picks_never_simulated"})."""
    from gg.nets.scale import scale_for_distance
    from gg.pipelines import candidate_quality, execute_pixels, ranking_scores, usable
    from gg.sim.baselines import analytic_scores
    from gg.sim.dataset import Candidates

    cand = Candidates(records.row, records.col, records.angle, records.width_px, records.valid)
    grasp = execute_pixels(depth, records.pose, cand.row, cand.col, cand.angle, cand.width_px, camera)
    ok = usable(grasp, records.valid)
    scale = scale_for_distance(records.view[:, 0], how.scale_reference_m) if how.scale_reference_m else None
    q = candidate_quality(arch, params, depth, cand, scale=scale, batch=16 if how.tta else 64, tta=how.tta)
    a = analytic_scores(depth, records.pose, camera, cand)
    out, not_run = {}, 0
    rules = [(f"w={w:g}", ranking_scores(q, a, w)) for w in WEIGHTS] + [("analytic", a)]
    for name, s in rules:
        s = np.where(ok & np.isfinite(s), s, -np.inf)
        pick = np.argmax(s, 1)
        found = np.isfinite(s).any(1)
        i = np.arange(len(pick))
        out[name] = found & np.asarray(records.success, bool)[i, pick]
        not_run += int((found & (np.asarray(records.stage)[i, pick] < 0)).sum())
    return out, {"images": len(pick), "usable_candidates_mean": float(ok.sum(1).mean()),
                 "picks_never_simulated": not_run}


@exits_on_error("rank_select")
def main(argv=None) -> int:
    from gg.nets.pretrained import inference_settings, load_pretrained
    from gg.rundir import tree_digest
    from gg.stats import paired_diff_ci, wilson_interval

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", nargs="+", default=["data/simgrasp", "data/simgrasp_seed1"])
    ap.add_argument("--network", default="ggcnn_plus", help="a shipped network (its inference settings)")
    ap.add_argument("--out", default="results/rank_select")
    ap.add_argument("--cache", default="runs/rank_select")
    args = ap.parse_args(argv)
    arch, params = load_pretrained(args.network)
    how = inference_settings(args.network)
    per_set, info = {}, {}
    for folder in args.data:
        records, depth, ecfg = validation_set(folder, Path(args.cache))
        per_set[folder], info[folder] = score_set(arch, params, how, records, depth, ecfg.camera())
        log(f"{folder}: " + ", ".join(f"{k} {v.mean():.4f}" for k, v in per_set[folder].items()))
    names = list(next(iter(per_set.values())))
    pooled = {k: np.concatenate([per_set[f][k] for f in args.data]) for k in names}

    def cell(x):
        lo, hi = wilson_interval(int(x.sum()), len(x))
        return {"success": int(x.sum()), "n": len(x), "rate": round(float(x.mean()), 4),
                "wilson95": [round(lo, 4), round(hi, 4)]}

    def diff(x, y):
        lo, hi = paired_diff_ci(x, y)
        return {"diff": round(float(x.mean() - y.mean()), 4), "paired95": [round(lo, 4), round(hi, 4)]}

    weights = [k for k in names if k != "analytic"]
    best = max(weights, key=lambda k: (pooled[k].mean(), -weights.index(k)))
    command = "python experiments/rank_select.py " + " ".join(argv if argv is not None else sys.argv[1:])
    result = {**RunDir(args.out, command=command.strip()).provenance(),
              "network": args.network, "params": tree_digest(params),
              "inference": {"scale_reference_m": how.scale_reference_m, "tta": how.tta},
              "sets": {f: {"info": info[f], "rules": {k: cell(v) for k, v in per_set[f].items()}} for f in args.data},
              "pooled": {k: {**cell(v), "vs_w0": diff(v, pooled["w=0"]), "vs_analytic": diff(v, pooled["analytic"])}
                         for k, v in pooled.items()},
              "best": best, "best_weight": float(best.split("=")[1])}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "rank_select.json", (json.dumps(result, indent=1) + "\n").encode())
    write_bytes_atomic(out / "rank_select.md", markdown(result).encode())
    log(f"best: {best} ({pooled[best].mean():.4f}); {out / 'rank_select.md'}")
    return 0


def markdown(result: dict) -> str:
    pct = lambda x: f"{100 * x:.1f} %"  # noqa: E731
    sets = list(result["sets"])
    lines = ["# Ranking the sampler's candidates: the analytic score's weight, on validation objects", "",
             f"- command: `{result['command']}`", f"- machine: {result['machine']}; date: {result['date']}; "
             f"commit: {result['commit']}",
             f"- network: {result['network']} (params {result['params']}), inference {result['inference']}",
             "- images: the data engine's validation images (" + ", ".join(
                 f"`{f}`: {result['sets'][f]['info']['images']}" for f in sets)
             + "); every candidate's stored verdict; the pick: the usable candidate with the best score",
             f"- best (highest pooled success, ties: the smaller weight): **{result['best']}**", "",
             "| score | " + " | ".join(f"`{f}`" for f in sets) + " | pooled | vs w=0 (paired 95 %) | "
             "vs analytic (paired 95 %) |", "|---|" + "---|" * (len(sets) + 3)]
    for k, p in result["pooled"].items():
        lines.append(f"| {k} | " + " | ".join(pct(result["sets"][f]["rules"][k]["rate"]) for f in sets)
                     + f" | {p['success']}/{p['n']} = {pct(p['rate'])} | "
                     + " | ".join(f"{100 * d['diff']:+.1f} ({100 * d['paired95'][0]:+.1f}, "
                                  f"{100 * d['paired95'][1]:+.1f})" for d in (p["vs_w0"], p["vs_analytic"])) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
