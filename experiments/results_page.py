"""One results page from the stored result JSON files (issue 20 item 4, issue 21 item 4).

    python experiments/results_page.py                 # results/*.json -> docs/results.md + docs/results/*.png
    python experiments/results_page.py --preset ci     # the same into runs/results_page_ci/, no plots

The page is made from the JSON that the experiment scripts wrote and nothing else: every
measured number on it is read from one of those files. The only numbers written here are the
thesis's published ones (`THESIS`, each with its table or figure) and peers' published ones
(`PEERS`, from ../shared/reference/ANCHORS.md), shown next to ours with the gap in points.
Each section names the experiment script and the command, machine, date and commit that its JSON
recorded ("not recorded" where the JSON holds none). A section whose JSON is missing is the line
"not run yet: <command>".

Sections: 1 top-down headline (results/headline), 2 off-nadir Tables 5.2 / 5.4
(results/offnadir_cpu.json, offnadir_clearance_cpu.json), 3 view selection, Table 5.3 extended
(results/view_select), 4 validation-chosen inference settings (results/scale), 5 architecture
search (results/search) and C-vs-MJX simulator agreement (results/sim_agreement_*.json), then
peers. Writes `<out>` and, unless plots=false, `<out without .md>/*.png`, each atomically.
"""

from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path

from gg.stats import paired_diff_ci
from gg.types import GGError, exits_on_error
from configs.offnadir import ABLATIONS
from configs.results_page import PRESETS, Config


# The thesis's published numbers (../shared/reference/thesis.txt, Chapter 5 "Results"; the text has
# no page numbers, so each entry cites its section / table / figure and the line of thesis.txt).
# Rates are fractions. None = the thesis has no readable number there (printed "—").
THESIS = {
    "topdown": {
        # §5.1 (l. 426) and Fig. 5.1 (l. 432): vanilla GG-CNN with the published (RSS 2018) weights,
        # top-down, 5 drops per object; "each successful event accounts for 0.5 %" (200 trials)
        "rss": 0.785,
        # Fig. 5.1 caption (l. 432): GG-CNN re-trained from a random init on Cornell, best epoch (32)
        "ggcnn": 0.82,
        # Table 5.2, 90° row (l. 513), "the same setup" as the baseline; §5.2.1 (l. 458) gives 82.5 %
        "ggcnn_plus": 0.835,
    },
    "topdown_trials": 200,  # §5.1 (l. 426): one success = 0.5 %
    # Table 5.2 "Straight-in Approach Evaluation Results" (l. 511-519): (model, elevation °) -> accuracy;
    # the thesis's GG-CNN row is the published weights
    "straight_in": {("ggcnn", 90): 0.785, ("ggcnn_plus", 90): 0.835, ("ggcnn", 60): 0.365,
                    ("ggcnn_plus", 60): 0.46, ("ggcnn", 30): 0.147, ("ggcnn_plus", 30): 0.243},
    # Table 5.4 "Orthographic Pipeline Evaluation Results" (l. 538-546), column Acc.; "orig." = GG-CNN,
    # "ours" = GG-CNN+
    "ortho": {("ggcnn", 90): 0.655, ("ggcnn_plus", 90): 0.725, ("ggcnn", 60): 0.595,
              ("ggcnn_plus", 60): 0.70, ("ggcnn", 30): 0.26, ("ggcnn_plus", 30): 0.345},
    # Table 5.4, per approach view: (share of scenes, success rate within the view); the GG-CNN+ rows
    # print no shares except the 90° zeros, and its 30° front share is illegible in the text ("49.070")
    "ortho_views": {
        ("ggcnn", 90): {"top": (1.0, 0.655), "front": (0.0, None), "side": (0.0, None)},
        ("ggcnn_plus", 90): {"top": (None, 0.725), "front": (0.0, None), "side": (0.0, None)},
        ("ggcnn", 60): {"top": (0.915, 0.634), "front": (0.06, 0.25), "side": (0.025, 0.0)},
        ("ggcnn_plus", 60): {"top": (None, 0.743), "front": (None, 0.25), "side": (None, 0.20)},
        ("ggcnn", 30): {"top": (0.47, 0.51), "front": (0.405, 0.04), "side": (0.035, 0.0)},
        ("ggcnn_plus", 30): {"top": (None, 0.606), "front": (None, 0.121), "side": (None, 0.0)},
    },
    # Table 5.3 "View Selection Evaluation Results" (l. 531-536): GG-CNN+, 45° camera, 5 drops per object;
    # "baseline" = grasp from all three views, a scene succeeds if one does (our oracle)
    "view_select": {"model": "ggcnn_plus", "elevation": 45.0,
                    "rates": {"oracle": 0.825, "entropy": 0.68, "mass": 0.665}},
    # §5.2.1 (l. 458): the best GG-CNN-started beam search (IoU heuristic, lookahead, e 2, r 8, depth 5,
    # beam 3) finds GG-CNN+ at depth 4, 82.5 % in simulation; §5.2.2 (l. 479-489): the best narrow-started
    # search reaches 71.5 % at depth 5 with 16,104 parameters
    "search": {"ggcnn": {"success": 0.825, "depth": 4, "params": None},
               "narrow": {"success": 0.715, "depth": 5, "params": 16104},
               # §5.2.1 (l. 450, 454) and Fig. 5.2 caption: depth limit 5, beam 3, e 2 epochs, r 8 epochs
               "setting": {"depth": 5, "beam": 3, "e": 2, "r": 8}},
}

# Peers' published numbers (../shared/reference/ANCHORS.md §1a; each row's source as ANCHORS.md names it).
# Other simulators, objects and grippers: context, not a like-for-like comparison.
PEERS = (
    # ANCHORS.md §1a, GG-CNN (RSS'18) row: [P] GGCNN-RSS §V-A, Table II (real robot, static household objects)
    ("GG-CNN (RSS 2018)", "real robot, household objects, top-down", "92 % (110/120)", "GG-CNN RSS 2018 paper §V-A"),
    # ANCHORS.md §1a, GR-ConvNet v2 row: [P] GRCv2 Table 7 (PyBullet UR5e + Robotiq 2F-140, YCB, 200 attempts)
    ("GG-CNN, Cornell-trained", "PyBullet, YCB objects, isolated", "79.0 %", "GR-ConvNet v2 paper Table 7"),
    ("GG-CNN, Jacquard-trained", "PyBullet, YCB objects, isolated", "85.5 %", "GR-ConvNet v2 paper Table 7"),
    ("GR-ConvNet v2, Cornell-trained", "PyBullet, YCB objects, isolated", "98.0 %", "GR-ConvNet v2 paper Table 7"),
    # ANCHORS.md §1a, GG-CNN2 [S] and GR-ConvNet [P] rows: Jacquard simulated grasp trial (SGT)
    ("GG-CNN2 (IJRR 2019)", "Jacquard SGT", "85.0 %", "GR-ConvNet v2 paper Table 5 [secondary]"),
    ("GR-ConvNet", "Jacquard SGT", "89.5 %", "GR-ConvNet v2 paper Table 5"),
)

MODELS = {"rss": "RSS 2018 weights (Cornell)", "ggcnn": "GG-CNN (ours)", "ggcnn_plus": "GG-CNN+ (ours)",
          "ggcnn_plus_ranked": "antipodal + GG-CNN+ score", "ggcnn_ranked": "antipodal + GG-CNN score",
          "rss_ranked": "antipodal + RSS score", "analytic": "antipodal + analytic score",
          "random": "random antipodal candidate", "narrow": "narrow", "shallow": "shallow"}
SELECTORS = {"oracle": "oracle (any view)", "entropy": "entropy", "mass": "observable mass", "top": "always top",
             "quality": "quality", "quality_margin": "quality + top margin", "learned": "learned (LR)"}
PIPELINES = {"straight_in": "straight-in", "ortho": "orthographic", "top_down": "top-down"}
NOT_RECORDED = "not recorded"

# (file under `results`, script, the command that makes it: printed when the file is missing)
SOURCES = {
    "headline": ("headline/headline.json", "experiments/headline.py", "python experiments/headline.py --preset full"),
    "calibration": ("headline/calibration.json", "experiments/headline.py",
                    "python experiments/headline.py --preset full"),
    "offnadir": ("offnadir_cpu.json", "experiments/offnadir.py",
                 "python experiments/offnadir.py --objects 100 --scenes-per-object 5 --elevations 30 60 90 "
                 "--backend c --out results/offnadir_cpu"),
    "clearance": ("offnadir_clearance_cpu.json", "experiments/offnadir.py",
                  "python experiments/offnadir.py --objects 100 --scenes-per-object 5 --elevations 30 60 90 "
                  "--pipelines straight_in --clearance-check --backend c --out results/offnadir_clearance_cpu"),
    "offnadir_1000": ("offnadir_1000.json", "experiments/offnadir.py",
                      "python experiments/offnadir.py --elevations 30 60 --pipelines straight_in ortho --backend c "
                      "--out results/offnadir_1000"),
    "offnadir_1000_pad125": ("offnadir_1000_pad125.json", "experiments/offnadir.py",
                             "python experiments/offnadir.py --backend c --padding 125 --out "
                             "results/offnadir_1000_pad125"),
    "offnadir_1000_pad120": ("offnadir_1000_pad120.json", "experiments/offnadir.py",
                             "python experiments/offnadir.py --backend c --pipelines ortho --out "
                             "results/offnadir_1000_pad120"),
    "offnadir_1000_top120": ("offnadir_1000_top120.json", "experiments/offnadir.py",
                             "python experiments/offnadir.py --backend c --elevations 30 45 60 90 --pipelines ortho "
                             "--view top --models ggcnn ggcnn_plus rss --out results/offnadir_1000_top120"),
    "offnadir_1000_top": ("offnadir_1000_top.json", "experiments/offnadir.py",
                          "python experiments/offnadir.py --backend c --elevations 30 60 --pipelines ortho --view top "
                          "--models ggcnn ggcnn_plus rss --out results/offnadir_1000_top"),
    "offnadir_1000_onobject": ("offnadir_1000_onobject.json", "experiments/offnadir.py",
                               "python experiments/offnadir.py --elevations 30 45 60 --pipelines straight_in --models "
                               "ggcnn_plus --backend c --min-height-mm 5 --k 20 --out results/offnadir_1000_onobject"),
    "offnadir_1000_validated": ("offnadir_1000_validated.json", "experiments/offnadir.py",
                                "python experiments/offnadir.py --backend c --elevations 30 60 --pipelines "
                                "straight_in --out results/offnadir_1000_validated "
                                "--set inference_from=results/scale/scale_select.json"),
    "view_select": ("view_select/view_select.json", "experiments/view_select.py",
                    "python experiments/view_select.py --preset full"),
    "scale": ("scale/scale_select.json", "experiments/scale_select.py",
              "python experiments/scale_select.py --preset full --ship"),
    "ensemble": ("ensemble/scale_select.json", "experiments/scale_select.py",
                 "python experiments/scale_select.py --preset ensemble"),
    "data2x": ("data2x/scale_select.json", "experiments/scale_select.py",
               "python experiments/scale_select.py --preset data2x"),
    "swa": ("swa/scale_select.json", "experiments/scale_select.py", "python experiments/scale_select.py --preset swa"),
    "mined": ("mined/scale_select.json", "experiments/scale_select.py",
              "python experiments/scale_select.py --preset mined"),
    "mined_seed1": ("mined_seed1/scale_select.json", "experiments/scale_select.py",
                    "python experiments/scale_select.py --preset mined_seed1"),
    "fallback_train": ("fallback_train.json", "experiments/fallback_train.py", "python experiments/fallback_train.py"),
    "rank_select": ("rank_select/rank_select.json", "experiments/rank_select.py", "python experiments/rank_select.py"),
    "search": ("search/search.json", "experiments/search_runs.py",
               "python experiments/search_runs.py --preset gpu --stage evaluate"),
    "search_cpu_thesis": ("search_cpu_thesis/search.json", "experiments/search_runs.py",
                          "python experiments/search_runs.py --preset cpu_thesis --stage evaluate --set partial=true "
                          "--set 'evaluate=[\"ggcnn_iou\"]'"),
    "search_gpu": ("search_gpu/search.json", "experiments/search_runs.py",
                   "python experiments/search_runs.py --preset gpu --stage report"),
}
AGREEMENT = (  # (file under `results`, what it compares, the command that makes it)
    ("sim_agreement_cpu.json", "MJX (JAX) vs C, stress-set grasps", "python experiments/sim_agreement.py"),
    ("sim_agreement_net_cpu.json", "MJX (JAX) vs C, GG-CNN+ grasps",
     "python experiments/sim_agreement.py --grasps ggcnn_plus --scenes-per-object 20 "
     "--out results/sim_agreement_net_cpu"),
    ("sim_agreement_warp_cpu.json", "MJX (Warp) vs C, stress-set grasps",
     "python experiments/sim_agreement.py --mjx-impl warp --out results/sim_agreement_warp_cpu"),
    ("sim_agreement_warp_net_cpu.json", "MJX (Warp) vs C, GG-CNN+ grasps",
     "python experiments/sim_agreement.py --mjx-impl warp --grasps ggcnn_plus --scenes-per-object 20 "
     "--out results/sim_agreement_warp_net_cpu"),
)


@exits_on_error("results_page")
def main(argv=None) -> int:
    from gg.config import parse_config

    cfg, _ = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"results": "results", "out": "out"})
    write_page(cfg)
    return 0


def write_page(cfg: Config) -> Path:
    """Read `cfg.results`, write the page (and its plots) atomically; returns the page's path."""
    from gg.rundir import RunDir

    out = Path(cfg.out)
    if out.suffix != ".md":
        raise GGError(f"out must name a .md file, got {cfg.out!r}")
    if not Path(cfg.results).is_dir():
        raise GGError(f"{cfg.results} (results) is not a folder of result JSON files")
    data = {name: load(Path(cfg.results) / rel) for name, (rel, _, _) in SOURCES.items()}
    plots = make_plots(data) if cfg.plots else {}
    plot_dir = out.with_suffix("")
    plot_links = {name: os.path.relpath(plot_dir / name, out.parent) for name in plots}
    shipped = shipped_weights() if cfg.check_weights else None
    text = markdown(cfg, data, plot_links, shipped)
    for name, png in plots.items():
        RunDir(plot_dir).write_bytes(name, png)
    RunDir(out.parent).write_text(out.name, text)
    print(f"wrote {out}" + (f" and {len(plots)} plots in {plot_dir}" if plots else ""))
    return out


def shipped_weights() -> dict[str, set[str]]:
    """{model: the shipped weights' digests in both forms the experiments record}: `gg.rundir.tree_digest`
    (view_select, scale_select) and the sha256 of the float32 leaves (offnadir.py's `params_digest`)."""
    import hashlib

    import jax
    import numpy as np

    from gg.nets import load_pretrained
    from gg.rundir import tree_digest

    out = {}
    for m in ("ggcnn", "ggcnn_plus"):
        try:
            _, params = load_pretrained(m)
        except GGError:
            continue
        h = hashlib.sha256()
        for leaf in jax.tree.leaves(params):
            h.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
        out[m] = {tree_digest(params), h.hexdigest()}
    return out


def not_shipped(model: str, digest, shipped: dict[str, set[str]] | None) -> bool:
    """Whether `digest` is known to be other weights than the shipped `model`'s (False when unknown:
    no `shipped` table, or a model gg does not ship, such as the RSS weights)."""
    return shipped is not None and model in shipped and digest not in shipped[model]


def weights_line(recorded: dict[str, str], shipped: dict[str, set[str]] | None) -> str:
    """"- weights: ..." naming each recorded digest and, when `shipped` is given, whether it is the shipped one."""
    if not recorded:
        return f"- weights digests: {NOT_RECORDED}"
    parts, stale = [], False
    for m, digest in recorded.items():
        text = f"{MODELS.get(m, m)} {str(digest)[:12]}"
        if shipped is not None and m in shipped:
            old = not_shipped(m, digest, shipped)
            stale |= old
            text += " (**not the shipped weights**)" if old else " (the shipped weights)"
        parts.append(text)
    return "- weights digests: " + ", ".join(parts) + (
        "; **these numbers are for weights other than the shipped ones: rerun the command for current ones**"
        if stale else "")


def load(path: Path) -> dict | None:
    """The JSON object at `path`, or None when the file is absent."""
    if not path.is_file():
        return None
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise GGError(f"{path} is not valid JSON ({e}); rerun the experiment that writes it") from None
    if not isinstance(obj, dict):
        raise GGError(f"{path} holds a {type(obj).__name__}, not a JSON object")
    return obj


# -- formatting ------------------------------------------------------------------------------------

def pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def ci(pair) -> str:
    return "—" if not pair else f"{100 * pair[0]:.1f} – {100 * pair[1]:.1f} %"


def gap(ours, thesis) -> str:
    """ours − thesis in percentage points, or "—" where either is missing."""
    return "—" if ours is None or thesis is None else f"{100 * (ours - thesis):+.1f} pts"


def delta_cell(a, b) -> str:
    """Mean(a - b) over paired per-scene verdicts and its 95 % interval, in points: "+1.2 (-0.3, +2.7)"."""
    lo, hi = paired_diff_ci(a, b)
    return f"{100 * (sum(a) - sum(b)) / len(a):+.1f} ({100 * lo:+.1f}, {100 * hi:+.1f})"


def rate_cell(k: int, n: int) -> str:
    return f"{k}/{n} = {pct(k / n) if n else '—'}"


def machine_text(m) -> str:
    if isinstance(m, dict):
        parts = [m.get("cpu", "?") + (f" ({m['cores']} cores)" if "cores" in m else "")]
        parts += [f"{k} {m[k]}" for k in ("jax", "mujoco", "jax_devices") if k in m]
        return "; ".join(parts)
    return str(m) if m else NOT_RECORDED


def provenance(d: dict, script: str, json_rel: str) -> str:
    """The lines naming where a section's numbers come from: the file, script, command, machine, date and
    commit as the JSON recorded them (top level, or its `meta`)."""
    meta = {**d.get("meta", {}), **{k: v for k, v in d.items() if k in ("command", "machine", "date", "commit")}}

    def field(k):
        return meta.get(k) or NOT_RECORDED

    command = backticked(meta.get("command"))
    return "\n".join([f"- source: `results/{json_rel}`, written by `{script}`; command: {command}",
                      f"- machine: {machine_text(meta.get('machine'))}; date: {field('date')}; "
                      f"commit: {field('commit')}"])


def backticked(command) -> str:
    return f"`{command}`" if command else NOT_RECORDED


def not_run(command: str) -> str:
    return f"not run yet: `{command}`"


def table(header: list[str], rows: list[list]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


# -- sections --------------------------------------------------------------------------------------

def headline_section(d: dict | None, calib: dict | None, plot: str | None, shipped) -> list[str]:
    rel, script, command = SOURCES["headline"]
    lines = ["## 1. Top-down headline (test objects)", ""]
    if d is None:
        return lines + [not_run(command), ""]
    cells = d.get("cells", {})
    cams = [c for c, _ in d.get("config", {}).get("cameras", [])] or sorted({c.split("/")[0] for c in cells})
    dist = {c: cells[k]["distance_m"] for k in cells for c in [k.split("/")[0]] if "distance_m" in cells[k]}
    models = list(dict.fromkeys(k.split("/", 1)[1] for k in cells))
    n_scenes = d.get("n_scenes", NOT_RECORDED)
    lines += [provenance(d, script, rel),
              f"- {n_scenes} scenes a cell, nadir camera(s): " + ", ".join(f"{c} {dist.get(c, '?')} m" for c in cams)
              + f"; simulator backend `{d.get('config', {}).get('backend', NOT_RECORDED)}`; every scene counts "
              "(no grasp = failure); intervals Wilson 95 %",
              weights_line(d.get("weights", {}), shipped),
              f"- thesis: §5.1 / Fig. 5.1 / Table 5.2 (90°), {THESIS['topdown_trials']} top-down trials; its camera "
              "setting is the `thesis` column; thesis GG-CNN = the published weights (our RSS row); its "
              f"{pct(THESIS['topdown']['ggcnn'])} for GG-CNN is a network re-trained on Cornell (Fig. 5.1); its "
              "GG-CNN+ came from its own beam search",
              ""]
    header = ["model"]
    for c in cams:
        header += [f"{c} camera ({dist.get(c, '?')} m): success", "95 % CI"]
        header += ["thesis", "gap"] if c == "thesis" else []
    rows = []
    for m in models:
        row = [MODELS.get(m, m)]
        for c in cams:
            cell = cells.get(f"{c}/{m}")
            if cell is None:
                row += ["—", "—"] + (["—", "—"] if c == "thesis" else [])
                continue
            row += [rate_cell(cell["successes"], cell["trials"]), ci(cell.get("wilson95"))]
            if c == "thesis":
                t = THESIS["topdown"].get(m)
                row += [pct(t), gap(cell["success"], t)]
        rows.append(row)
    lines += table(header, rows)
    if plot:
        lines += ["", f"![top-down success with 95 % intervals; thesis numbers as black marks]({plot})"]
    lines += ["", "Failure stages (top-1 grasp, counts of the cell's trials):", ""]
    lines += table(["model", "camera", "stages"],
                   [[MODELS.get(cell["model"], cell["model"]), cell["camera"],
                     ", ".join(f"{s} {n}" for s, n in sorted(cell.get("stages", {}).items(), key=lambda kv: -kv[1]))]
                    for cell in cells.values()])
    q = [cell for cell in cells.values() if "top5_mean_success" in cell or "max_quality_median" in cell]
    if q:
        k = d.get("config", {}).get("peaks", "k")
        lines += ["", f"Quality figures of the learned rows (top-1 against the mean of the {k} best peaks, a missing "
                  "peak counting as a failure; the predicted quality of the top-1):", ""]
        lines += table(["model", "camera", "top-1", f"mean of top-{k}", f"top-1 − top-{k} (95 % CI)", "median quality",
                        "quality ≥ 0.8"],
                       [[MODELS.get(c["model"], c["model"]), c["camera"], pct(c["success"]),
                         pct(c.get("top5_mean_success")),
                         (f"{100 * c['top1_minus_top5_mean']:+.1f} pts ({ci(c.get('top1_minus_top5_ci95'))})"
                          if "top1_minus_top5_mean" in c else "—"),
                         f"{c['max_quality_median']:.3f}" if "max_quality_median" in c else "—",
                         pct(c.get("share_max_quality_ge_0.8"))] for c in q])
    diffs = d.get("differences") or {}
    if diffs:
        lines += ["", "Ours against the RSS weights and the analytic baseline on the same scenes (Δ in points; "
                  "scene-paired 95 % interval, and the one that resamples the objects, `gg.stats.clustered_diff_ci`):",
                  ""]
        body = []
        for key, x in diffs.items():
            cam, pair = key.split("/", 1)
            m, other = pair.split(" - ")
            body.append([MODELS.get(m, m), MODELS.get(other, other), cam, f"{100 * x['diff']:+.1f}",
                         ci(x.get("paired95")), ci(x.get("objects95"))])
        lines += table(["ours", "other", "camera", "Δ", "scenes 95 %", "objects 95 %"], body)
    lines += [""] + calibration_lines(calib)
    return lines + [""]


CALIBRATION_EDGES = (float("-inf"), 0.2, 0.4, 0.6, 0.8, 0.9, 1.0, float("inf"))  # headline.py's bins


def calibration_bins(quality, success) -> list[tuple[str, int, float | None]]:
    """[(bin label, n, success rate or None)] of grasps binned by predicted quality (open ends)."""
    out = []
    for lo, hi in zip(CALIBRATION_EDGES[:-1], CALIBRATION_EDGES[1:]):
        sel = [bool(s) for q, s in zip(quality, success) if lo <= q < hi]
        label = (f"< {hi:.1f}" if lo == float("-inf") else f"≥ {lo:.1f}" if hi == float("inf")
                 else f"[{lo:.1f}, {hi:.1f})")
        out.append((label, len(sel), sum(sel) / len(sel) if sel else None))
    return out


def calibration_lines(calib: dict | None) -> list[str]:
    rel, _, command = SOURCES["calibration"]
    if calib is None:
        return [f"Calibration: `results/{rel}` {not_run(command)}"]
    names = sorted(calib)
    labels = [b[0] for b in calibration_bins([], [])]
    lines = [f"Calibration (`results/{rel}`: success rate per predicted-quality bin over every simulated peak, "
             "n grasps in the bin):", ""]
    rows = []
    for name in names:
        bins = calibration_bins(calib[name]["quality"], calib[name]["success"])
        cam, model = name.split("/", 1)
        rows.append([MODELS.get(model, model), cam] + [f"{pct(r)} (n={n})" if n else "—" for _, n, r in bins])
    return lines + table(["model", "camera"] + labels, rows)


def offnadir_section(d: dict | None, clearance: dict | None, plot: str | None, shipped) -> list[str]:
    rel, script, command = SOURCES["offnadir"]
    lines = ["## 2. Off-nadir grasping, Tables 5.2 and 5.4", ""]
    if d is None:
        return lines + [not_run(command), ""]
    meta = d.get("meta", {})
    rows = {(r["model"], r["pipeline"], float(r["elevation"])): r for r in d.get("rows", [])}
    lines += [provenance(d, script, rel),
              f"- {meta.get('n_scenes', NOT_RECORDED)} scenes ({meta.get('objects', '?')} test objects × "
              f"{meta.get('scenes_per_object', '?')} drops), camera {meta.get('distance_m', '?')} m from the object",
              weights_line({m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}, shipped),
              "- every scene counts (no grasp = failure); intervals Wilson 95 %; gap = ours − thesis; the thesis's "
              "GG-CNN is the published weights, ours is our GG-CNN of the digest above", ""]
    cl_rows, cl_rel = {}, SOURCES["clearance"][0]
    if clearance is not None:
        cl_rows = {(r["model"], r["pipeline"], float(r["elevation"])): r for r in clearance.get("rows", [])}
    lines += ["### Table 5.2: straight-in approach", ""]
    header = ["model", "elev.", "n", "success", "95 % CI", "thesis", "gap"]
    if cl_rows:
        header += ["with the table check: success", "95 % CI", "gap"]
    body = []
    for (m, p, e), r in sorted(rows.items(), key=lambda kv: (kv[0][0], kv[0][1], -kv[0][2])):
        if p != "straight_in":
            continue
        t = THESIS["straight_in"].get((m, int(e)))
        row = [MODELS.get(m, m), f"{e:g}°", r["n"], rate_cell(r["success"], r["n"]), ci(r.get("ci95")), pct(t),
               gap(r["rate"], t)]
        if cl_rows:
            c = cl_rows.get((m, p, e))
            row += ([rate_cell(c["success"], c["n"]), ci(c.get("ci95")), gap(c["rate"], t)] if c else ["—"] * 3)
        body.append(row)
    lines += table(header, body)
    if cl_rows:
        k = clearance.get("meta", {}).get("config", {}).get("k", "k")
        lines += ["", "The table-check columns: `results/" + cl_rel + f"` (the first of the {k} best peaks whose "
                  "gripper clears the table; a scene where none does is a no-grasp failure)."]
        lines += [provenance(clearance, script, cl_rel),
                  weights_line({m: w.get("digest", "?")
                                for m, w in clearance.get("meta", {}).get("weights", {}).items()}, shipped)]
    else:
        lines += ["", f"Table check variant: {not_run(SOURCES['clearance'][2])}"]
    top = [(k, r) for k, r in rows.items() if k[1] == "top_down"]
    if top:
        lines += ["", "Top-down baseline in the same run (thesis: Table 5.2, 90°): " + "; ".join(
            f"{MODELS.get(m, m)} {rate_cell(r['success'], r['n'])} ({ci(r.get('ci95'))}), thesis "
            f"{pct(THESIS['straight_in'].get((m, 90)))}, gap {gap(r['rate'], THESIS['straight_in'].get((m, 90)))}"
            for (m, _, _), r in sorted(top))]
    view = meta.get("config", {}).get("view", NOT_RECORDED)
    lines += ["", f"### Table 5.4: orthographic pipeline (view selection: {view})", ""]
    body = []
    views = ("top", "front", "side")
    for (m, p, e), r in sorted(rows.items(), key=lambda kv: (kv[0][0], -kv[0][2])):
        if p != "ortho":
            continue
        t = THESIS["ortho"].get((m, int(e)))
        tv = THESIS["ortho_views"].get((m, int(e)), {})
        row = [MODELS.get(m, m), f"{e:g}°", r["n"], rate_cell(r["success"], r["n"]), ci(r.get("ci95")), pct(t),
               gap(r["rate"], t)]
        for v in views:
            ov = r.get("views", {}).get(v, {})
            share = ov.get("n", 0) / r["n"] if r["n"] else None
            acc = ov["success"] / ov["n"] if ov.get("n") else None
            ts, ta = tv.get(v, (None, None))
            row.append(f"{pct(share)} / {pct(acc)} (thesis {pct(ts)} / {pct(ta)})")
        body.append(row)
    lines += table(["model", "elev.", "n", "success", "95 % CI", "thesis", "gap"]
                   + [f"{v}: share / success in view" for v in views], body)
    if plot:
        lines += ["", f"![off-nadir success vs elevation, 95 % intervals; thesis as open marks]({plot})"]
    return lines + [""]


def offnadir_1000_section(runs: list[tuple[str, dict | None]], shipped) -> list[str]:
    """Tables 5.2 and 5.4 on the shipped weights at 1,000 trials a cell: one row per file and row."""
    lines = ["## 2b. Off-nadir on the shipped weights, 1,000 trials a cell", ""]
    present = [(name, d) for name, d in runs if d is not None]
    if not present:
        return lines + [not_run(SOURCES[runs[0][0]][2]), ""]
    body, seen = [], set()
    for name, d in present:
        rel, script, _ = SOURCES[name]
        meta = d.get("meta", {})
        pad = meta.get("config", {}).get("padding", NOT_RECORDED)
        validated = bool(meta.get("inference"))
        view = meta.get("config", {}).get("view", "entropy")
        low = float(meta.get("config", {}).get("min_height_mm") or 0.0)
        peaks = f"; peaks ≥ {low:g} mm above the table, k {meta['config'].get('k')}" if low else ""
        digests = {m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}
        lines += [provenance(d, script, rel), weights_line(digests, shipped)]
        for r in sorted(d.get("rows", []), key=lambda r: (r["pipeline"], r["model"], -float(r["elevation"]))):
            key = (r["pipeline"], r["model"], float(r["elevation"]), validated and r["pipeline"] != "ortho",
                   peaks if r["pipeline"] != "ortho" else "")
            if r["pipeline"] != "ortho":
                if key in seen:
                    continue  # padding-independent rows (straight-in, top-down): once, from the first file
                seen.add(key)
            e = float(r["elevation"])
            t = THESIS.get(r["pipeline"], {}).get((r["model"], int(e)))
            stale = not_shipped(r["model"], digests.get(r["model"], "?"), shipped)
            body.append([MODELS.get(r["model"], r["model"]) + (" (**earlier weights**)" if stale else ""),
                         PIPELINES.get(r["pipeline"], r["pipeline"]),
                         f"{e:g}°", pad if r["pipeline"] == "ortho" else "—", view if r["pipeline"] == "ortho" else "—",
                         ("validated" if key[3] else "defaults") + key[4], rate_cell(r["success"], r["n"]),
                         ci(r.get("ci95")), pct(t), gap(r["rate"], t)])
    lines += ["- the orthographic views' padding (px of 300; the thesis's 80, or the padding chosen on validation "
              "objects, 125 until 2026-12-25 and 120 since, §2d: `results/padding_val/`); every scene counts (no grasp "
              "= failure); a file whose recorded command has no `--padding` ran with the default of its day (its "
              "padding column)",
              "- inference: `defaults` = predict_grasp's (no resampling, no TTA); `validated` = each network's "
              "settings chosen on validation objects (`results/scale/scale_select.json`: the image resampled by "
              "1.5 m / its reference distance, TTA), the way the headline runs them; `peaks ≥ 5 mm above the "
              "table, k 20` = the planar rows' first of 20 peaks whose grasp point is on an object "
              "(`--min-height-mm 5 --k 20`, chosen on validation objects for GG-CNN+: §2e)",
              "- view: the orthographic pipeline's view rule (`entropy`, the thesis's; `top`, always the top view, "
              "which ties the oracle on validation objects: `results/view_select/val/`)", ""]
    lines += table(["model", "pipeline", "elev.", "padding", "view", "inference", "success", "95 % CI", "thesis",
                    "gap"], body)
    return lines + [""]


STRAIGHT_IN_VAL = {  # file under results/straightin_val: (what the row changes, its offnadir flags)
    "base": ("defaults: the first of 5 peaks, executed as it is", ""),
    "clear5": ("the first of 5 peaks whose gripper clears the table", "--clearance-check"),
    "clear20": ("the first of 20 peaks whose gripper clears the table", "--clearance-check --k 20"),
    "mh5": ("the first of 5 peaks ≥ 5 mm above the table", "--min-height-mm 5"),
    "mh5k20": ("the first of 20 peaks ≥ 5 mm above the table", "--min-height-mm 5 --k 20"),
}


def straight_in_val_section(results: Path, shipped) -> list[str]:
    """Which peaks a planar network's straight-in row executes, chosen on validation objects."""
    lines = ["## 2e. Straight-in peaks on validation objects: why GG-CNN+ gets 0 % off nadir", ""]
    base = "python experiments/offnadir.py --split val --elevations 30 60 --pipelines straight_in --models " \
           "ggcnn_plus ggcnn --backend c"
    files = {n: load(results / "straightin_val" / f"{n}.json") for n in STRAIGHT_IN_VAL}
    if files["base"] is None:
        return lines + [not_run(f"{base} --out results/straightin_val/base"), ""]
    meta = files["base"].get("meta", {})
    digests = {m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}
    lines += [f"- command: `{base} FLAGS --out results/straightin_val/NAME` (NAME, FLAGS below)",
              provenance(files["base"], "experiments/offnadir.py", "straightin_val/base.json"),
              weights_line(digests, shipped),
              f"- {meta.get('n_scenes', NOT_RECORDED)} scenes of validation objects a cell (the padding study's "
              "scenes; never the test split), the oblique 300×300 image at the thesis camera (1.5 m, 40°), "
              "predict_grasp's defaults; every scene counts", ""]
    body = []
    for name, (what, flags) in STRAIGHT_IN_VAL.items():
        d = files[name]
        if d is None:
            body.append([f"`{name}`: {what}", f"`{flags}`" if flags else "—", "not run", "", "", ""])
            continue
        rows = {(r["model"], float(r["elevation"])): r for r in d.get("rows", [])}
        cells = []
        for m in ("ggcnn_plus", "ggcnn"):
            for e in (60.0, 30.0):
                r = rows.get((m, e))
                if r is None:
                    cells.append("—")
                    continue
                top = max(r.get("stages", {}).items(), key=lambda kv: kv[1], default=("?", 0))
                cells.append(f"{rate_cell(r['success'], r['n'])} (top failure: {top[0]} {top[1]})")
        body.append([f"`{name}`: {what}", f"`{flags}`" if flags else "—", *cells])
    lines += table(["peaks executed", "flags", "GG-CNN+ 60°", "GG-CNN+ 30°", "GG-CNN 60°", "GG-CNN 30°"], body)
    lines += ["", "Reading: GG-CNN+ (trained on near-nadir views) puts its best peaks on the bare table of an oblique "
              "image: executed as they are, every one closes on nothing (`empty_close`); none of its first 5 peaks "
              "is on an object (`mh5`: every scene `no_grasp`). Taking the first of 20 peaks that is on an object "
              "(`mh5k20`) recovers part of it at 60°; at 30° no peak of the 20 is. The table-clearance test "
              "(`clear*`), built for top-down grasps, refuses many oblique grasps that succeed (GG-CNN 60°). "
              "GG-CNN does not need the filter. So the off-nadir table (§2b) adds GG-CNN+ with `mh5k20` on the "
              "test objects, as a row of its own; the thesis's straight-in rows stay as they were run. The "
              "orthographic pipeline (§2b) is the way to use GG-CNN+ off nadir.", ""]
    return lines


def ortho_tta_section(results: Path, shipped) -> list[str]:
    """Test-time augmentation of the orthographic views (`OrthoSettings.tta`), on validation objects."""
    lines = ["## 2f. Test-time augmentation in the orthographic pipeline, on validation objects", ""]
    base = "python experiments/offnadir.py --split val --elevations 60 30 --pipelines ortho --models ggcnn_plus " \
           "--backend c --view top"
    off, on = (load(results / "ortho_tta_val" / f"{n}.json") for n in ("top_notta", "top_tta"))
    if off is None or on is None:
        return lines + [not_run(f"{base} --out results/ortho_tta_val/top_notta; {base} --ortho "
                                "'{\"tta\": true}' --out results/ortho_tta_val/top_tta"), ""]
    meta = off.get("meta", {})
    digests = {m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}
    lines += [provenance(off, "experiments/offnadir.py", "ortho_tta_val/top_notta.json"),
              provenance(on, "experiments/offnadir.py", "ortho_tta_val/top_tta.json"), weights_line(digests, shipped),
              f"- {meta.get('n_scenes', NOT_RECORDED)} scenes of validation objects a cell, the same scenes and "
              "trial keys in both files; view rule `top`; `tta` = each view's maps averaged over its eight flips "
              "and quarter turns; Δ = with − without, paired per scene. TTA stays off (it does not help here).", ""]
    rows_on = {r["key"]: r for r in on.get("rows", [])}
    body = []
    for r in sorted(off.get("rows", []), key=lambda r: -float(r["elevation"])):
        t = rows_on.get(r["key"])
        if t is None:
            continue
        a = [x["success"] for x in on.get("per_scene", {}).get(r["key"], [])]
        b = [x["success"] for x in off.get("per_scene", {}).get(r["key"], [])]
        body.append([MODELS.get(r["model"], r["model"]), f"{float(r['elevation']):g}°", rate_cell(r["success"], r["n"]),
                     rate_cell(t["success"], t["n"]), delta_cell(a, b) if a and len(a) == len(b) else "—"])
    lines += table(["model", "elev.", "without TTA", "with TTA", "Δ (95 % CI)"], body)
    return lines + [""]


def ablation_section(results: Path, shipped) -> list[str]:
    """Issue 20 item 3: each deviation from the thesis put back on its own, on validation objects."""
    lines = ["## 2c. Ablations: our deviations from the thesis's orthographic pipeline, one at a time", ""]
    files = {name: load(results / "ablation" / f"{name}.json") for name in ABLATIONS}
    command = "python experiments/offnadir.py --preset ablation_{" + ",".join(ABLATIONS) + "}"
    ours = files.get("ours")
    if ours is None:
        return lines + [not_run(command), ""]
    what = {"table_fill": "top view's background filled with the lowest object point (thesis) instead of the table",
            "roi": "the thesis code's ROI (±2 m, up to 2 m) instead of ±0.5 m, up to 1 m",
            "sigma": "post-processing σ quality 5, no angle smoothing (thesis code) instead of 2 / 2 / 1",
            "collision": "the thesis's table test on the grasp's end points instead of the jaw boxes on every view"}
    meta = ours.get("meta", {})
    digests = {m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}
    lines += [provenance(ours, "experiments/offnadir.py", "ablation/ours.json"), weights_line(digests, shipped),
              f"- {meta.get('n_scenes', NOT_RECORDED)} scenes of validation objects (train-split folders ending in 5; "
              "never the test split), orthographic pipeline (view rule "
              f"`{meta.get('config', {}).get('view', NOT_RECORDED)}`, padding "
              f"{meta.get('config', {}).get('padding', NOT_RECORDED)}) with the settings we deviated with "
              f"(`{meta.get('ortho') or NOT_RECORDED}`: `ABLATION_OURS` in experiments/configs/offnadir.py); each "
              "other file changes one of them back to the thesis's, on the same scenes and trial keys",
              "- Δ = thesis setting − ours, in points, with the 95 % interval of the paired per-scene difference; "
              "a deviation stays the default only where it helps (Δ < 0): the thesis's ROI and end-point table "
              "test are now `gg.ortho.OrthoSettings`' defaults, the table-filled top view and σ 2 / 2 / 1 stay", ""]
    base = {r["key"]: r for r in ours.get("rows", [])}
    base_scenes = ours.get("per_scene", {})
    body, missing = [], []
    for name in (n for n in ABLATIONS if n != "ours"):
        d = files[name]
        if d is None:
            cmd = f"python experiments/offnadir.py --preset ablation_{name}"
            missing.append(f"- {what.get(name, name)}: {not_run(cmd)}")
            continue
        per = d.get("per_scene", {})
        for r in sorted(d.get("rows", []), key=lambda r: (r["model"], float(r["elevation"]))):
            b = base.get(r["key"])
            if b is None:
                continue
            a_ok = [x["success"] for x in per.get(r["key"], [])]
            b_ok = [x["success"] for x in base_scenes.get(r["key"], [])]
            paired = bool(a_ok) and len(a_ok) == len(b_ok)
            body.append([what.get(name, name), MODELS.get(r["model"], r["model"]), f"{float(r['elevation']):g}°",
                         rate_cell(b["success"], b["n"]), rate_cell(r["success"], r["n"]),
                         delta_cell(a_ok, b_ok) if paired else "—"])
    lines += table(["thesis setting", "model", "elev.", "ours", "thesis setting", "Δ (95 % CI)"], body)
    return lines + ([""] + missing if missing else []) + [""]


PADDINGS = (80, 110, 120, 125, 130, 145)


def padding_section(results: Path, shipped) -> list[str]:
    """Issue 20: the orthographic pipeline's padding per network, on validation objects."""
    lines = ["## 2d. Padding of the orthographic views, per network, on validation objects", ""]
    command = ("python experiments/offnadir.py --split val --elevations 30 60 --pipelines ortho --models ggcnn_plus "
               "ggcnn --backend c --padding P --out results/padding_val/padP")
    files = {p: load(results / "padding_val" / f"pad{p}.json") for p in PADDINGS}
    first = next((d for d in files.values() if d is not None), None)
    if first is None:
        return lines + [not_run(command), ""]
    meta = first.get("meta", {})
    digests = {m: w.get("digest", "?") for m, w in meta.get("weights", {}).items()}
    lines += [f"- command: `{command}`, P = {', '.join(str(p) for p in PADDINGS)} (files "
              "`results/padding_val/padP.json`)",
              provenance(first, "experiments/offnadir.py",
                         f"padding_val/pad{next(p for p in PADDINGS if files[p])}.json"),
              weights_line(digests, shipped),
              f"- {meta.get('n_scenes', NOT_RECORDED)} scenes of validation objects a cell (never the test split), "
              "the orthographic pipeline's other defaults; the padding with the best mean of 30° and 60° is the "
              "default of both networks (`experiments/offnadir.py --padding`)", ""]
    keys = sorted({r["key"]: (r["model"], float(r["elevation"])) for d in files.values() if d
                   for r in d.get("rows", [])}.items(), key=lambda kv: (kv[1][0] != "ggcnn_plus", kv[1]))
    body = []
    for key, (model, elev) in keys:
        cells = []
        for p in PADDINGS:
            r = next((r for r in (files[p] or {}).get("rows", []) if r["key"] == key), None)
            cells.append(rate_cell(r["success"], r["n"]) if r else "—")
        body.append([MODELS.get(model, model), f"{elev:g}°", *cells])
    means = []
    for p in PADDINGS:  # the rule's figure: the mean rate over every model and elevation of the file
        rates = [r["success"] / r["n"] for r in (files[p] or {}).get("rows", []) if r.get("n")]
        means.append(f"{100 * sum(rates) / len(rates):.2f} %" if rates else "—")
    body.append(["mean of the rows", "", *means])
    lines += table(["model", "elev.", *(f"padding {p} px" for p in PADDINGS)], body)
    return lines + [""]


def view_select_section(d: dict | None, shipped) -> list[str]:
    rel, script, command = SOURCES["view_select"]
    lines = ["## 3. View selection, Table 5.3 extended", ""]
    if d is None:
        return lines + [not_run(command), ""]
    cfg = d.get("config", {})
    lines += [provenance(d, script, rel),
              f"- split `{d.get('split', NOT_RECORDED)}`: {d.get('scenes', NOT_RECORDED)}; {d.get('n_scenes', '?')} "
              f"scenes a cell; camera {cfg.get('distance_m', '?')} m, orthographic pipeline k = {cfg.get('k', '?')}",
              weights_line(d.get("weights", {}), shipped)]
    if cfg.get("size_note"):
        lines.append(f"- **reduced size** ({d.get('n_scenes', '?')} scenes a cell): {cfg['size_note']}")
    if "learned_selector" in d:
        lines.append(f"- learned selector trained on {d['learned_selector'].get('trained_on', NOT_RECORDED)}")
    lines += ["- each cell: rate [Wilson 95 %] (share of the oracle's rate)", ""]
    results = d.get("results", {})
    sel = [s for s in SELECTORS if any(s in r.get("selectors", {}) for r in results.values())]
    body = []
    for r in sorted(results.values(), key=lambda r: (r["model"], r["elevation"])):
        row = [MODELS.get(r["model"], r["model"]), f"{r['elevation']:g}°"]
        for s in sel:
            c = r["selectors"].get(s)
            row.append("—" if c is None
                       else f"{pct(c['rate'])} [{ci(c.get('ci95'))}] ({pct(c.get('share_of_oracle'))})")
        body.append(row)
    lines += table(["model", "elev."] + [SELECTORS[s] for s in sel], body)
    th = THESIS["view_select"]
    key = f"{th['model']}/{th['elevation']:g}"
    mine = results.get(key)
    lines += ["", f"Against the thesis's Table 5.3 ({MODELS[th['model']].split(' (')[0]}, {th['elevation']:g}° camera; "
              "thesis / its oracle is computed here from its two numbers):", ""]
    if mine is None:
        return lines + [f"no `{key}` cell in the JSON: no like-for-like comparison", ""]
    t_oracle = th["rates"]["oracle"]
    body = []
    for s in sel:
        c = mine["selectors"].get(s)
        t = th["rates"].get(s)
        body.append([SELECTORS[s], f"{c['successes']}/{c['n']} = {pct(c['rate'])}" if c else "—",
                     ci(c.get("ci95")) if c else "—", pct(c.get("share_of_oracle")) if c else "—", pct(t),
                     pct(t / t_oracle) if t is not None else "—", gap(c["rate"] if c else None, t)])
    lines += table(["selector", "ours", "95 % CI", "ours / oracle", "thesis", "thesis / its oracle", "gap"], body)
    return lines + [""]


def scale_section(d: dict | None, shipped) -> list[str]:
    rel, script, command = SOURCES["scale"]
    lines = ["## 4. Inference settings chosen on validation objects", ""]
    if d is None:
        return lines + [not_run(command), ""]
    cfg, cells, best = d.get("config", {}), d.get("cells", {}), d.get("best", {})
    cams = [c for c, _ in cfg.get("cameras", [])]
    lines += [provenance(d, script, rel),
              f"- {d.get('n_scenes', NOT_RECORDED)} validation scenes (train-split objects ending in 5) per camera: "
              + ", ".join(f"{c} {dist} m" for c, dist in cfg.get("cameras", []))
              + "; top-1 grasp; the choice maximises the mean over the cameras; the headline reads it",
              weights_line({m: b["params"] for m, b in best.items() if "params" in b}, shipped), ""]
    body = []
    for m, b in best.items():
        ref = b.get("reference_m")
        key = f"{m}/{float(ref)}" + ("" if b.get("variant", "default") == "default" else f"/{b['variant']}")
        rates = []
        for c in cams:
            cell = cells.get(f"{c}/{key}")
            rates.append(f"{pct(cell['sim/success'])} [{ci(cell.get('sim/wilson95'))}]" if cell else "—")
        ref_means = ", ".join(f"{'none' if float(k) == 0 else k + ' m'}: {pct(v)}"
                              for k, v in b.get("mean_success", {}).items())
        var_means = ", ".join(f"{k}: {pct(v)}" for k, v in b.get("variant_mean_success", {}).items())
        body.append([MODELS.get(m, m), f"{ref} m" if ref else "none", b.get("variant", "—"), b.get("threshold", "—"),
                     "on" if b.get("tta") else "off"] + rates
                    + [pct(b.get("variant_mean_success", {}).get(b.get("variant"))), ref_means, var_means])
    lines += table(["model", "reference distance", "variant", "threshold", "TTA"]
                   + [f"validation, {c} camera" for c in cams]
                   + ["validation mean", "mean per reference", "mean per variant (at the chosen reference)"], body)
    base = [k for k in cells if k.split("/")[1] in ("analytic",) or k.endswith("_ranked")]
    if base:
        lines += ["", "Baselines on the same validation scenes: " + "; ".join(
            f"{MODELS.get(k.split('/')[1], k.split('/')[1])} ({k.split('/')[0]} camera) {pct(cells[k]['sim/success'])} "
            f"[{ci(cells[k].get('sim/wilson95'))}]" for k in base)]
    lines += ["", "The thesis chose no inference settings on validation data: no thesis number (—)."]
    return lines + [""]


# Issue 18's candidates against the shipped GG-CNN+ on validation objects (scale_select presets with
# `paired_with`): source key -> (section title, what the candidates are)
CANDIDATES = {
    "ensemble": ("4b. Ensembles of GG-CNN+ runs, on validation objects",
                 "an ensemble's maps are its members' mean (`gg.nets.ensemble`)"),
    "data2x": ("4c. GG-CNN+ trained on twice the scenes, on validation objects",
               "`ggcnn_plus_2x`: the shipped campaign with `data/simgrasp_seed1` added, in the shipped run's steps "
               "(`train_weights --preset plus_2x --set scratch_epochs=2`)"),
    "swa": ("4d. Weight averages of the shipped GG-CNN+'s epochs, on validation objects",
            "`avgNNN`: the mean weights of those epoch checkpoints of the shipped run (`gg.nets.ensemble.average`); "
            "the shipped network is its epoch 2"),
    "mined": ("4e. GG-CNN+ fine-tuned on its own simulated grasps, on validation objects",
              "`ggcnn_plus_mined`: the shipped GG-CNN+ fine-tuned on the training images with its own top-5 grasps "
              "there, simulated, added to their candidates (`gg.mining`; `train_weights --preset plus_mined`)"),
    "mined_seed1": ("4e (ii). The same, on a second validation set (`data/simgrasp_seed1`'s validation scenes)",
                    "the other resting poses and cameras of the same validation objects; neither network trained on "
                    "them"),
}
# candidate sections whose paired differences are also pooled, scene pairs of every set and camera together
POOLED = {"mined_seed1": ("mined", "mined_seed1")}


def candidates_section(d: dict | None, shipped, source: str = "ensemble") -> list[str]:
    """Issue 18: candidate GG-CNN+ networks (`CANDIDATES[source]`) against one, on validation objects."""
    rel, script, command = SOURCES[source]
    title, what = CANDIDATES[source]
    lines = [f"## {title}", ""]
    if d is None:
        return lines + [not_run(command), ""]
    cfg, cells, best = d.get("config", {}), d.get("cells", {}), d.get("best", {})
    cams = [c for c, _ in cfg.get("cameras", [])]
    base = cfg.get("paired_with")
    lines += [provenance(d, script, rel),
              f"- {d.get('n_scenes', NOT_RECORDED)} validation scenes per camera; each model at its reference "
              f"distance, with and without TTA; {what}; "
              f"Δ: paired per scene against `{base}` at the same variant (`gg.stats.paired_diff_ci`)",
              weights_line({m: b["params"] for m, b in best.items() if "params" in b}, shipped), ""]
    body = []
    for m in cfg.get("models", []):
        ref = float(best.get(m, {}).get("reference_m", 0.0))
        for i, (v, _, _) in enumerate(cfg.get("variants", [])):
            key = f"{m}/{ref}" + ("" if i == 0 else f"/{v}")
            row = [m, v]
            for c in cams:
                a, b = cells.get(f"{c}/{key}"), cells.get(f"{c}/{key.replace(m, base, 1)}") if base else None
                rate = f"{pct(a['sim/success'])} [{ci(a.get('sim/wilson95'))}]" if a else "—"
                if a and b and m != base and "per_scene/success" in a and "per_scene/success" in b:
                    rate += f", Δ {delta_cell(a['per_scene/success'], b['per_scene/success'])}"
                row.append(rate)
            body.append(row)
    lines += table(["model", "variant"] + [f"validation, {c} camera" for c in cams], body)
    return lines + [""]


def chosen_per_scene(d: dict, model: str) -> list:
    """A scale_select run's per-scene verdicts of `model` at its chosen setting, every camera in turn."""
    b, cfg = d.get("best", {}).get(model, {}), d.get("config", {})
    first = next((v for v, _, _ in cfg.get("variants", [])), None)
    variant = b.get("variant", first)
    key = f"{model}/{float(b.get('reference_m', 0.0))}" + ("" if variant == first else f"/{variant}")
    out = []
    for c, _ in cfg.get("cameras", []):
        out += d.get("cells", {}).get(f"{c}/{key}", {}).get("per_scene/success", [])
    return out


def pooled_section(runs: list[dict | None]) -> list[str]:
    """Each candidate against the base model of these scale_select runs, every scene pair of every run and
    camera pooled, each model at its chosen setting of each run."""
    if any(d is None for d in runs):
        return []
    base = runs[0].get("config", {}).get("paired_with")
    models = [m for m in runs[0].get("config", {}).get("models", []) if m != base
              and all(m in d.get("config", {}).get("models", []) for d in runs)]
    body = []
    for m in models:
        a = sum((chosen_per_scene(d, m) for d in runs), [])
        b = sum((chosen_per_scene(d, base) for d in runs), [])
        if a and len(a) == len(b):
            body.append([m, f"{len(a)}", delta_cell(a, b)])
    if not body:
        return []
    return [f"Pooled: every scene pair of both validation sets and both cameras, each network at its chosen setting "
            f"in each set, against `{base}` (`gg.stats.paired_diff_ci`; scenes of one object are not independent, "
            "so the interval is optimistic):", ""] + table(["model", "scene pairs", "Δ (points, 95 %)"], body) + [""]


def sampler_section(fallback: dict | None, rank: dict | None) -> list[str]:
    """The network with the antipodal sampler: the analytic fallback on training images, and the
    analytic score's weight in the ranking, on validation images (stored verdicts)."""
    lines = ["## 4f. The network with the antipodal sampler: fallback and ranking, before the test table", ""]
    if fallback is None:
        lines += [not_run(SOURCES["fallback_train"][2]), ""]
    else:
        miss = fallback["on_network_no_grasp"]["analytic"]
        lines += [provenance(fallback, SOURCES["fallback_train"][1], SOURCES["fallback_train"][0]),
                  f"- the shipped GG-CNN+'s own top-5 grasps on the {fallback['images']} training images of "
                  f"`{fallback['data']}` (simulated once: `{fallback['mined']}`); it has no usable grasp on "
                  f"{fallback['network_no_grasp']}; the analytic baseline (as the headline's row) on every one", ""]
        lines += table(["rule (training images)", "success", "95 %"],
                       [[name, rate_cell(fallback[k]["success"], fallback[k]["n"]), ci(fallback[k]["ci95"])]
                        for name, k in (("GG-CNN+ top-1 (no grasp = failure)", "network_top1"),
                                        ("antipodal + analytic score", "analytic"),
                                        ("GG-CNN+, analytic where it finds none", "hybrid"))]
                       + ([["analytic, on the images where GG-CNN+ finds none", rate_cell(miss["success"], miss["n"]),
                            ci(miss["ci95"])]] if miss else []))
        lines.append("")
    if rank is None:
        lines += [not_run(SOURCES["rank_select"][2]), ""]
    else:
        sets = list(rank["sets"])
        lines += [provenance(rank, SOURCES["rank_select"][1], SOURCES["rank_select"][0]),
                  "- the sampler's stored candidates on the data engine's validation images ("
                  + ", ".join(f"`{f}`: {rank['sets'][f]['info']['images']}" for f in sets)
                  + f"), each pick scored by its stored verdict; score = {rank['network']}'s quality + w × analytic "
                  f"score; best (pooled): **{rank['best']}**", ""]
        lines += table(["score"] + [f"`{f}`" for f in sets] + ["pooled", "vs w=0 (95 %)", "vs analytic (95 %)"],
                       [[k] + [pct(rank["sets"][f]["rules"][k]["rate"]) for f in sets]
                        + [rate_cell(p["success"], p["n"])]
                        + [f"{100 * d['diff']:+.1f} ({100 * d['paired95'][0]:+.1f}, {100 * d['paired95'][1]:+.1f})"
                           for d in (p["vs_w0"], p["vs_analytic"])]
                        for k, p in rank["pooled"].items()])
        above = [k for k, p in rank["pooled"].items() if k != "w=0" and p["vs_w0"]["paired95"][0] > 0]
        lines += ["", "Rule (as for the fine-tunes): a weight replaces the network's ranking alone only if its pooled "
                  "interval against w=0 lies above 0: " + (", ".join(above) + " does." if above else
                                                          "none does, so the headline keeps w=0 (its ranked row).")]
        lines.append("")
    return lines


SEARCH_TITLES = {"search": "5a. Architecture search (beam search with Net2Net, thesis §5.2)",
                 "search_cpu_thesis": "5a (ii). Architecture search at the thesis's k, depth, e and r, on a CPU",
                 "search_gpu": "5a (iii). Architecture search at the thesis's full setting, on a GPU (as it stands)"}


def search_section(d: dict | None, results: Path, source: str = "search") -> list[str]:
    rel, script, command = SOURCES[source]
    lines = [f"## {SEARCH_TITLES[source]}", ""]
    if d is None:
        return lines + [not_run(command), ""]
    cfg = d.get("config", {})
    preset = d.get("preset", cfg.get("preset", NOT_RECORDED))
    n_train = "all" if cfg.get("train_images") == 0 else cfg.get("train_images", "?")
    lines += [provenance(d, script, rel),
              f"- preset `{preset}`, stage `{d.get('stage', NOT_RECORDED)}`: k {cfg.get('k', '?')}, depth "
              f"{cfg.get('depth', '?')}, e {cfg.get('epochs', '?')}, r {cfg.get('retrain', '?')}, "
              f"{n_train} training images, {cfg.get('val_scenes', '?')} validation scenes / "
              f"{cfg.get('val_images', '?')} images", ""]
    searches = d.get("searches", {})
    body = []
    for name, s in searches.items():
        depths = "; ".join(f"d{k}: " + "/".join(f"{v:.3f}" for v in vals) if vals else f"d{k}: —"
                           for k, vals in s.get("scored_per_depth", {}).items())
        body.append([name, s.get("variant", {}).get("heuristic", "?"), s.get("nodes", "?"),
                     "yes" if s.get("finished") else "**no**", f"`{s.get('best', '?')}`",
                     f"{s['best_score']:.3f}" if s.get("best_score") is not None else "—",
                     f"{s['best_params']:,}" if s.get("best_params") else "—", s.get("best_arch", "—"), depths,
                     f"{s['wall_s'] / 60:.0f} min" if s.get("wall_s") else "—"])
    lines += table(["variant", "heuristic", "nodes", "finished", "best node", "val score", "params", "architecture",
                    "val scores per depth", "wall"], body)
    for name, s in searches.items():
        if s.get("wall_s") and s.get("nodes"):
            lines += ["", f"- {name}: searched in {s.get('sessions', '?')} sessions, last on "
                          f"{s.get('machine') or NOT_RECORDED}; {s['wall_s'] / s['nodes']:.1f} s a node on average "
                          "(the sessions' time after loading the dataset, over every scored node)"]
    finals, test_cells = d.get("finals", {}), d.get("cells", {})
    lines += [""]
    if test_cells:
        lines += ["Test (top-down simulated success, test objects):", ""]
        lines += table(["cell", "success", "95 % CI"],
                       [[k, rate_cell(c["successes"], c["trials"]) if "trials" in c else pct(c.get("success")),
                         ci(c.get("wilson95"))] for k, c in test_cells.items()])
        lines += [""]
    ts = THESIS["search"]
    lines += [f"Thesis: GG-CNN-started search {pct(ts['ggcnn']['success'])} in simulation at depth "
              f"{ts['ggcnn']['depth']} (§5.2.1); narrow-started {pct(ts['narrow']['success'])} at depth "
              f"{ts['narrow']['depth']}, {ts['narrow']['params']:,} parameters (§5.2.2). Validation scores above "
              "are not those numbers' kind (held-out-object images or scenes, "
              f"{cfg.get('epochs', '?')}-epoch children): no gap is given.", ""]
    missing = []
    if preset != "gpu":
        st = ts["setting"]
        missing.append(f"the thesis's setting (preset `gpu`: depth {st['depth']}, beam {st['beam']}, e {st['e']}, "
                       f"r {st['r']}) was not run: "
                       f"`python experiments/search_runs.py --preset gpu --variant <variant>` for each variant, then "
                       f"`{command}`")
    unfinished = [n for n, s in searches.items() if not s.get("finished")]
    if unfinished:
        missing.append("unfinished searches (no chosen path yet: the same search command resumes them): "
                       + ", ".join(unfinished))
    if not test_cells:
        missing.append("no test-set numbers: the evaluate stage (final training of the chosen nodes, test scenes) "
                       "has not run" + ("" if finals else "; no final networks"))
    if missing:
        lines += ["**Missing:**", ""] + [f"- {m}" for m in missing]
    folder = Path(rel).parent
    pics = [p for p in ("score_vs_depth.png", *(f"tree_{n}.png" for n in searches))
            if (results / folder / p).is_file()]
    if pics:
        lines += ["", "Plots stored with the run: " + ", ".join(f"`results/{folder}/{p}`" for p in pics)]
    return lines + [""]


def agreement_section(results: Path) -> list[str]:
    from gg.stats import wilson_interval

    lines = ["## 5b. Simulator agreement: MJX against MuJoCo C", ""]
    found = [(rel, what, cmd, load(results / rel)) for rel, what, cmd in AGREEMENT]
    present = [f for f in found if f[3] is not None]
    if not present:
        return lines + [not_run(AGREEMENT[0][2]), ""]
    body, prov = [], []
    for rel, what, _, d in present:
        n = d.get("config", {}).get("n_trials")
        k = d.get("n_agree")
        lo_hi = wilson_interval(k, n) if isinstance(k, int) and isinstance(n, int) and n else None
        noise = d.get("c_self_agreement", {})
        noise_txt = ", ".join(f"σ {float(s):g} m: {pct(v)}" for s, v in noise.items()) or "—"
        c_s, m_s = d.get("c/metrics", {}).get("sim/success"), d.get("mjx/metrics", {}).get("sim/success")
        body.append([f"`{rel}`", what, rate_cell(k, n) if lo_hi else pct(d.get("agreement")), ci(lo_hi),
                     pct(d.get("stage_agreement")),
                     f"{pct(d.get('robust_agreement'))} of {d['n_robust']}" if "n_robust" in d else "—",
                     noise_txt, f"{pct(c_s)} / {pct(m_s)}"])
        prov.append(f"`{rel}`: command {backticked(d.get('command'))}; machine {machine_text(d.get('machine'))}; "
                    f"date {d.get('date') or NOT_RECORDED}; commit {d.get('commit') or NOT_RECORDED}")
    lines += ["Verdict agreement of the same grasps in both engines (Wilson 95 %); robust = the trials whose C verdict "
              "no nudge of the grasp flipped; noise floor = C against itself with the grasp nudged by N(0, σ).", ""]
    lines += table(["file", "comparison", "same verdict", "95 % CI", "same failure stage", "on robust trials",
                    "C self-agreement (noise floor)", "success C / MJX"], body)
    lines += ["", "Written by `experiments/sim_agreement.py`; as each file recorded:", ""]
    lines += [f"- {p}" for p in prov]
    absent = [(rel, cmd) for rel, _, cmd, d in found if d is None]
    lines += [f"- `{rel}`: {not_run(cmd)}" for rel, cmd in absent]
    return lines + ["", "The thesis made no engine comparison: no thesis number (—).", ""]


def peers_section() -> list[str]:
    lines = ["## Peers' published numbers", "",
             "From `../shared/reference/ANCHORS.md` §1a (each row's source as named there). Other simulators, "
             "objects, grippers and success rules than ours: context, not a like-for-like comparison.", ""]
    return lines + table(["method", "setting", "success", "source"], [list(p) for p in PEERS]) + [""]


def markdown(cfg: Config, data: dict, plots: dict[str, str], shipped: dict[str, set[str]] | None = None) -> str:
    """The page's Markdown from the loaded JSON (`data`: SOURCES name -> object or None; `plots`: file name ->
    link; `shipped`: `shipped_weights()`, or None for no weights check)."""
    results = Path(cfg.results)
    lines = ["# Results", "",
             "Generated by `python experiments/results_page.py` from the result JSON files under `results/`; do not "
             "edit by hand (rerun the experiment, then the page). Every measured number below is read from the JSON "
             "named in its section, with the command, machine, date and commit that JSON recorded. Thesis numbers: "
             "../shared/reference/thesis.txt, Chapter 5 (the script's `THESIS` cites the table of each). Rates are "
             "successes / trials with Wilson 95 % intervals; gap = ours − thesis in percentage points; — = no "
             "comparable number.", ""]
    lines += headline_section(data["headline"], data["calibration"], plots.get("headline.png"), shipped)
    lines += offnadir_section(data["offnadir"], data["clearance"], plots.get("offnadir.png"), shipped)
    lines += offnadir_1000_section([(n, data[n]) for n in ("offnadir_1000_pad120", "offnadir_1000_top120",
                                                           "offnadir_1000_pad125", "offnadir_1000_top",
                                                           "offnadir_1000_validated", "offnadir_1000_onobject",
                                                           "offnadir_1000")], shipped)
    lines += ablation_section(results, shipped)
    lines += padding_section(results, shipped)
    lines += straight_in_val_section(results, shipped)
    lines += ortho_tta_section(results, shipped)
    lines += view_select_section(data["view_select"], shipped)
    lines += scale_section(data["scale"], shipped)
    for source in CANDIDATES:
        lines += candidates_section(data[source], shipped, source)
        if source in POOLED:
            lines += pooled_section([data[x] for x in POOLED[source]])
    lines += sampler_section(data["fallback_train"], data["rank_select"])
    for source in SEARCH_TITLES:
        lines += search_section(data[source], results, source)
    lines += agreement_section(results)
    lines += peers_section()
    return "\n".join(lines).rstrip() + "\n"


# -- plots -----------------------------------------------------------------------------------------

def make_plots(data: dict) -> dict[str, bytes]:
    """{file name: PNG bytes} of the plots whose JSON is present."""
    import matplotlib

    matplotlib.use("Agg")
    out = {}
    if data["headline"] is not None:
        out["headline.png"] = headline_plot(data["headline"])
    if data["offnadir"] is not None:
        out["offnadir.png"] = offnadir_plot(data["offnadir"])
    return out


def png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()


def headline_plot(d: dict) -> bytes:
    import matplotlib.pyplot as plt

    cells = d.get("cells", {})
    cams = list(dict.fromkeys(k.split("/")[0] for k in cells))
    models = list(dict.fromkeys(k.split("/", 1)[1] for k in cells))
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    width = 0.8 / max(len(cams), 1)
    for i, cam in enumerate(cams):
        xs, ys, err = [], [], [[], []]
        for j, m in enumerate(models):
            c = cells.get(f"{cam}/{m}")
            if c is None:
                continue
            lo, hi = c.get("wilson95", (c["success"], c["success"]))
            xs.append(j + (i - (len(cams) - 1) / 2) * width)
            ys.append(c["success"])
            err[0].append(c["success"] - lo)
            err[1].append(hi - c["success"])
        ax.bar(xs, ys, width, yerr=err, capsize=2, label=f"{cam} camera")
    for j, m in enumerate(models):
        if THESIS["topdown"].get(m) is not None:
            ax.plot([j - 0.4, j + 0.4], [THESIS["topdown"][m]] * 2, "k-", lw=2,
                    label="thesis" if j == next(i for i, mm in enumerate(models) if mm in THESIS["topdown"]) else None)
    ax.set_xticks(range(len(models)), [MODELS.get(m, m).replace(" (", "\n(").replace(" + ", "\n+ ") for m in models],
                  fontsize=6)
    ax.set_ylim(0, 1)
    ax.set_ylabel("top-down success")
    ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    return png(fig)


def offnadir_plot(d: dict) -> bytes:
    import matplotlib.pyplot as plt

    rows = d.get("rows", [])
    fig, axes = plt.subplots(1, 2, figsize=(6.5, 2.8), sharey=True)
    for ax, pipe, key in zip(axes, ("straight_in", "ortho"), ("straight_in", "ortho")):
        for m, color in (("ggcnn", "C0"), ("ggcnn_plus", "C1")):
            sel = sorted((r for r in rows if r["model"] == m and r["pipeline"] == pipe), key=lambda r: r["elevation"])
            if sel:
                e = [r["elevation"] for r in sel]
                y = [r["rate"] for r in sel]
                err = [[r["rate"] - r["ci95"][0] for r in sel], [r["ci95"][1] - r["rate"] for r in sel]]
                ax.errorbar(e, y, yerr=err, color=color, marker="o", capsize=2, label=MODELS[m])
            th = sorted((el, v) for (mm, el), v in THESIS[key].items() if mm == m)
            ax.plot([t[0] for t in th], [t[1] for t in th], color=color, marker="o", mfc="none", ls=":",
                    label=f"thesis {MODELS[m].split(' (')[0]}")
        ax.set_title(PIPELINES[pipe], fontsize=8)
        ax.set_xlabel("camera elevation (°)")
        ax.set_xticks([30, 60, 90])
    axes[0].set_ylabel("success")
    axes[0].set_ylim(0, 1)
    axes[1].legend(fontsize=6)
    fig.tight_layout()
    return png(fig)


if __name__ == "__main__":
    sys.exit(main())
