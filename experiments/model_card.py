"""gg/weights/MODEL_CARD.md from the runs' own outputs (nothing in it is typed by hand).

    python experiments/model_card.py --train runs/train_s16_ref75_plus runs/train_s16_ref75_rss_dense_lr1
    python experiments/model_card.py      # from the stored campaign summaries (results/weights)

Settings: `experiments/configs/model_card.py` (`gg.config`: `--set key=value`, or the flags above).

Reads the data engine's folder, each training campaign's `summary.json` (kept as
`results/weights/train_summary_<campaign>.json`, which is what a fresh clone reads when the run
folders are absent), the shipped checkpoints' meta and `results/headline/headline.json`; writes
the card and copies each campaign's Fig 5.1 plot to `results/weights/fig5_1_<campaign>.png`.
A shipped network is matched to the campaign run whose per-epoch history its meta carries.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from gg.io import write_bytes_atomic
from gg.nets.checkpoint import load_checkpoint
from gg.types import GGError, exits_on_error
from configs.model_card import PRESETS, Config


INIT_LABELS = {"scratch": "random init", "rss": "the RSS 2018 weights (fine-tuned)"}


def pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


@exits_on_error("model_card")
def main(argv=None) -> int:
    from gg.config import parse_config

    a, _ = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                        aliases={"data": "data", "train": "train", "headline": "headline",
                                 "weights-dir": "weights_dir", "results": "results"})
    from gg.sim.datagen import load_records

    res_dir = Path(a.results)
    res_dir.mkdir(parents=True, exist_ok=True)
    for folder in map(Path, a.train):
        if not (folder / "summary.json").is_file():
            raise GGError(f"{folder}/summary.json is missing (run experiments/train_weights.py first)")
        shutil.copyfile(folder / "summary.json", res_dir / f"train_summary_{folder.name}.json")
        if (folder / "fig5_1.png").is_file():
            shutil.copyfile(folder / "fig5_1.png", res_dir / f"fig5_1_{folder.name}.png")
    summaries = {q.stem.removeprefix("train_summary_"): json.loads(q.read_text())
                 for q in sorted(res_dir.glob("train_summary_*.json"), reverse=True)}
    if not summaries:
        raise GGError(f"no training summary in {res_dir} (pass --train RUN_FOLDER)")
    shipped_meta = {}
    for name in ("ggcnn", "ggcnn_plus"):
        path = Path(a.weights_dir) / f"{name}.msgpack"
        if path.is_file():
            shipped_meta[name] = load_checkpoint(path).meta or {}
    shipped = {}  # (campaign, run) -> shipped name: the run whose history the checkpoint carries
    for campaign, summ in summaries.items():
        for run, r in summ["models"].items():
            for name, meta in shipped_meta.items():
                if meta.get("run") == run and meta.get("history") == r["history"]:
                    shipped[(campaign, run)] = name
    head = json.loads(Path(a.headline).read_text())
    man = json.loads((Path(a.data) / "manifest.json").read_text())
    rec = load_records(a.data)
    ecfg = man["config"]
    n_img = len(rec.scene)
    n_obj = len(set(rec.scenes.object_index[rec.scene].tolist()))
    trials = int(rec.valid.sum())
    # the Data section describes the shipped GG-CNN+'s campaign (else the newest campaign)
    summary = next((summaries[c] for (c, _), name in shipped.items() if name == "ggcnn_plus"),
                   next(iter(summaries.values())))
    lines = [
        "# gg shipped weights: GG-CNN and GG-CNN+ trained on simulated grasp verdicts",
        "",
        "Load them with `gg.nets.load_pretrained(\"ggcnn\")` / `(\"ggcnn_plus\")`.",
        "",
        "## Data",
        "",
        f"- `{a.data}` (`experiments/data_engine.py --preset full`, `gg.sim.datagen`): {n_img} depth images of "
        f"{n_obj} train-split random_urdfs objects (folders not ending in 0), one resting scene each; the engine "
        f"had finished {n_img} of its {len(rec.scenes)} planned scenes ({ecfg['scenes_per_object']} per object, "
        "pass-major: the first pass covers every object).",
        f"- cameras: per scene, distance log-uniform in {ecfg['distance_m']} m (objects ~75 to ~25 px), elevation "
        f"uniform in {ecfg['elevation_deg']}°, azimuth uniform; {ecfg['image_size']} px, "
        f"{ecfg['fov_y_deg']}° vertical fov.",
        f"- candidates: {ecfg['candidates']} antipodal top-down grasps per image, each run as a MuJoCo C trial: "
        f"{trials} trials, {pct(rec.success.sum() / max(trials, 1))} succeeded. Failures are kept with their stage.",
        "- labels: the quality target of a pixel is the success rate of the candidates whose centre third covers it "
        "(`gg.data.labels.verdict_label_maps`); the angle and width targets depend on the campaign's loss (below).",
        f"- split by object: objects whose folder number ends in 5 are validation objects ({summary['val_scenes']} "
        f"validation scenes); {summary['train_images']} training images.",
        "",
        "## Training",
        "",
        "- command: `python experiments/train_weights.py --preset cpu --out <campaign> [--set key=value ...] --ship` "
        "with each campaign's settings below; the shipped networks' campaigns are presets: `--preset shipped_ggcnn "
        f"--ship` and `--preset shipped_ggcnn_plus --ship`. Run on the machine of the headline run below "
        f"({head['machine']}).",
        "- RMSProp, crops around the object with random shifts, flips and quarter turns (`gg.nets.verdict_train`); "
        "loss `dense`: every head on every pixel, angle and width of the covering candidates (successes first); "
        "`success_mean`: every head on every pixel, angle and width the mean of the successful covering candidates "
        "(background elsewhere); schedule `cosine`: the learning rate decays to a tenth over the run.",
        "- starts: GG-CNN from a random init or, with `--set ggcnn_init=rss`, from the published RSS 2018 weights "
        "(Cornell, BSD licence: `gg/weights/LICENSE-ggcnn-rss`), fine-tuned on our data; GG-CNN+ grown from the "
        "campaign's best GG-CNN by the thesis's four Net2Net operators, or from a random init.",
        "- one object scale (`--set train_reference_m=r`): every training image resampled by its camera distance / "
        "r (`gg.nets.verdict_train.rescale_verdict_data`), so that objects appear as from r metres, the way "
        "`gg.nets.scale` runs the network.",
        "- more data (`--set extra_data=[...]`, e.g. `--preset plus_2x`): the training objects' images of a second "
        "engine set over the same objects (`data/simgrasp_seed1`: `data_engine.py --preset full_seed1`, other "
        "resting poses, cameras and candidates) join the training set; validation stays on `data`'s validation "
        "objects. Marked `+ <folder>` in the table.",
        "- on-policy labels (`--set mine_from=NET`, e.g. `--preset plus_mined`): that network's own top-k grasps on "
        "the training images, run with its stored inference settings and simulated (`gg.mining`), join those "
        "images' candidates, so that its failed peaks get low quality targets; with `ggcnn_plus_tuned` the network "
        "is fine-tuned from `tune_from`; `--set mine_weight=w` counts each mined verdict as w candidates. Marked "
        "`+ NET's mined top-k [×w]` in the table.",
        "- after every epoch: validation IoU (top-1 against the successful candidates) and simulated top-down "
        "success of the top-1 grasp on the validation scenes (their own random cameras; default inference, or "
        "resampled as in training for a one-scale campaign). A campaign's candidate is its best epoch by that "
        "success; candidates of different campaigns are compared by their validation success at their own "
        "validated inference settings (`experiments/scale_select.py`, 450 validation scenes × 2 nadir cameras), "
        "and the better one ships.",
        "",
    ]
    for campaign in summaries:
        if (res_dir / f"fig5_1_{campaign}.png").is_file():
            lines += [f"![Fig 5.1, {campaign}: validation IoU and simulated success per epoch]"
                      f"(../../results/weights/fig5_1_{campaign}.png)", ""]
    lines += ["| campaign | loss, schedule, lr, batch, crop, seed | object scale | run | starts from | epochs "
              "| best epoch | val sim success (95 % CI) | val IoU | shipped as |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for campaign, summ in summaries.items():
        c = summ["config"]
        how = (f"{c.get('loss', 'dense')}, {c.get('schedule', 'constant')}, {c['lr']}, {c['batch_size']}, "
               f"{c['crop']} px ±{c['max_shift']}, seed {c.get('seed', 0)}"
               + ("" if c.get("init_scheme", "glorot") == "glorot" else f", {c['init_scheme']} init")
               + "".join(f", + {x}" for x in c.get("extra_data", ()))
               + (f", + {c['mine_from']}'s mined top-{c.get('mine_k', 5)}"
                  + (f" ×{c['mine_weight']}" if c.get("mine_weight", 1) != 1 else "") if c.get("mine_from") else ""))
        for run, r in summ["models"].items():
            b = r["best"]
            lo, hi = b["val/sim_wilson95"]
            start = {"ggcnn": INIT_LABELS[c.get("ggcnn_init", "scratch")],
                     "ggcnn_plus_net2net": "this campaign's best ggcnn, Net2Net",
                     "ggcnn_plus_tuned": f"{c.get('tune_from')} (fine-tuned)"}.get(run, "random init")
            ref = c.get("train_reference_m") or 0
            scale = f"distance / {ref:g} m" if ref else "as rendered"
            lines.append(f"| {campaign} | {how} | {scale} | {run} | {start} | {len(r['history'])} | "
                         f"{r['best_epoch']} | "
                         f"{pct(b['val/sim_success'])} ({pct(lo)} – {pct(hi)}) | {b['val/iou']:.3f} | "
                         f"{shipped.get((campaign, run), '–')} |")
    lines += ["", "Per epoch (loss, val IoU, val sim success):", ""]
    for campaign, summ in summaries.items():
        for run, r in summ["models"].items():
            lines.append(f"- {campaign} {run}: " + "; ".join(
                f"{h['epoch']}: {h['train/loss']:.4f}, {h['val/iou']:.3f}, {pct(h['val/sim_success'])}"
                for h in r["history"]))
    lines += ["", "## Simulated success on test objects (`results/headline/headline.md`)", "",
              f"`{head['command']}` on {head['machine']}, {head['date']}. {head['n_scenes']} scenes of test-split "
              "objects (never seen in training or validation), nadir cameras, MuJoCo C; a scene without a grasp "
              "counts as a failure.", "",
              "| model | camera | success | Wilson 95 % | median top-1 quality | top-1 quality ≥ 0.8 |",
              "|---|---|---|---|---|---|"]
    for key, c in head["cells"].items():
        cam, model = key.split("/")  # every row of the headline, the baselines included
        lines.append(f"| {model} | {cam} ({c['distance_m']} m) | {c['successes']}/{c['trials']} = "
                     f"{pct(c['success'])} | {pct(c['wilson95'][0])} – {pct(c['wilson95'][1])} | "
                     + (f"{c['max_quality_median']:.3f}" if "max_quality_median" in c else "–") + " | "
                     f"{pct(c.get('share_max_quality_ge_0.8'))} |")
    lines += ["", "## How to run them", "",
              "Each network has inference settings chosen on validation objects by `experiments/scale_select.py` "
              "(`results/scale/scale_select.md`) and stored in its checkpoint's meta; "
              "`gg.nets.inference_settings(name)` returns them and `gg demo` uses them:", ""]
    for name in ("ggcnn", "ggcnn_plus"):
        path = Path(a.weights_dir) / f"{name}.msgpack"
        inf = (load_checkpoint(path).meta or {}).get("inference") if path.is_file() else None
        if inf:
            ref = inf.get("scale_reference_m")
            lines.append(f"- {name}: " + (f"resample the image by camera distance / {ref:g} m (`gg.nets.scale`), "
                                          if ref else "the image as it is, ")
                         + f"quality threshold {inf['threshold']:g}, test-time augmentation "
                         f"{'on (`predict_grasp(..., tta=True)`, 8 network passes)' if inf['tta'] else 'off'}.")
    refs = dict(head["config"].get("scale_reference_m") or [])
    lines += ["", "The headline above ran each network so: scale " + (", ".join(
        f"{m} distance / {r:g} m" for m, r in refs.items()) or "none") + "; threshold " + (", ".join(
        f"{m} {t:g}" for m, t in head["config"].get("threshold") or []) or "0.2 for all") + "; TTA " + (
        ", ".join(head["config"].get("tta") or []) or "none") + "."]
    lines += [
        "", "## What the quality score means", "",
        "The quality head is trained (mean squared error, linear output) towards the success rate of the "
        "simulated candidates whose centre covers a pixel: the chance that a top-down grasp centred there, with the "
        "predicted angle and opening, lifts the object and carries it to the bin in our simulator. It is a "
        "regression, not a bounded probability: GG-CNN+ often predicts values above 1. The calibration plot below "
        "bins every simulated peak of the test scenes by its predicted quality; a calibrated score would lie on the "
        "diagonal. Read it as a ranking score (the headline's `antipodal + network score` rows measure how well it "
        "ranks the sampler's candidates against the analytic score), and threshold it with the measured table in "
        "`results/headline/headline.md`, not as a probability. It is not calibrated for real sensors or grippers.",
        "",
        "![calibration](../../results/headline/calibration.png)", "",
        "## Caveats", "",
        "- Simulated depth only (no sensor noise), one object per scene, our parallel-jaw gripper and trial protocol "
        "(`gg.sim.trials`).",
        *(["- The dataset of this card is the part of the full-scale engine run that had finished; see the data line."]
          if n_img < len(rec.scenes) else []),
        *fallback_caveat(head["cells"]),
        "",
    ]
    text = "\n".join(lines)
    write_bytes_atomic(Path(a.weights_dir) / "MODEL_CARD.md", text.encode())
    print(f"wrote {Path(a.weights_dir) / 'MODEL_CARD.md'} ({len(text)} bytes)")
    return 0


def fallback_caveat(cells: dict) -> list[str]:
    """The caveat line on scenes where GG-CNN+ finds no grasp, from the headline's cells (none if it lacks
    the `ggcnn_plus_fallback` row)."""
    cams = [k.split("/")[0] for k in cells if k.endswith("/ggcnn_plus_fallback") and k.replace(
        "_fallback", "") in cells]
    if not cams:
        return []
    parts = []
    for cam in cams:
        net, fb = cells[f"{cam}/ggcnn_plus"], cells[f"{cam}/ggcnn_plus_fallback"]
        parts.append(f"{cam} camera: no grasp on {net['stages'].get('no_grasp', 0)} of {net['trials']} scenes; "
                     f"{pct(net['success'])} alone, {pct(fb['success'])} with the fallback")
    return ["- GG-CNN+ finds no grasp on some scenes (no usable peak above the threshold; the training images where "
            "this happens and their objects: `results/fallback_train.json`): " + "; ".join(parts)
            + ". `gg.pipelines.with_fallback` gives those scenes the analytic "
            "baseline's grasp (`gg.sim.baselines`; the headline's `ggcnn_plus_fallback` row)."]


if __name__ == "__main__":
    sys.exit(main())
