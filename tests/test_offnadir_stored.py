"""experiments/offnadir.py's stored verdicts still hold: a few stored scenes of the 1,000-scene tables,
rerun with today's code, give the stored grasps and verdicts again (issue 19's regression check).

For each case (a results file and one of its rows) the test takes a handful of the row's scenes
(successes and failures), from the run's own work folder (`<out>_work/scenes.h5`, `pred/`) where it
ran, else from the committed copies (`results/offnadir_scenes`, `results/offnadir_stored`), and

1. renders them and predicts the row's grasps again with the script's own row function
   (`row_grasps`, the row's stored `Config`): the same found/view/reason, grasps within GRASP_TOL;
2. runs the *stored* grasps through MuJoCo C: exactly the stored verdicts (success and stage);
   the simulator code is the stored run's (same digest), so this is bit for bit;
3. runs the *recomputed* grasps through MuJoCo C: the stored verdicts, except on trials that are
   chaotic in C itself: a recomputed grasp may differ from the stored one by float rounding
   (rotation entries ~1e-8 apart today, after changes to the prediction code since the runs),
   which flips such a trial. A disagreement counts as chaos only when nudging the stored grasp
   by N(0, 10 µm) (NUDGES reruns) flips the stored verdict too, as in
   experiments/sim_agreement.py's "robust trial" rule.

Skipped, with the reason, when the stored run cannot be compared: its files are absent, or its
simulator digest, weights, prediction settings or trial settings (protocol, gripper, world,
backend) are not today's. Then the stored table is stale, which a rerun of the script shows.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from gg.rundir import settings_diff
from helpers import REPO, load_script

offnadir = load_script("experiments/offnadir.py")

RESULTS = REPO / "results"
COMPACT_SCENES = RESULTS / "offnadir_scenes"  # the runs' 1,000 test scenes, committed (tools/store_scenes.py)
# the CASES rows' stored predictions and first trial chunk, copied from the work folders (git-ignored) so that
# the test runs on a fresh clone: results/offnadir_stored/<stem>/{pred/<row>.json, trials/<row>_s00000.json}
STORED = RESULTS / "offnadir_stored"
# (results file stem, row): a planar (straight-in), the orthographic and the top-down pipeline, each with
# another network, and a row made with the validated inference settings (image resampled, TTA)
CASES = [("offnadir_1000_pad125", "ggcnn_straight_in_e60"), ("offnadir_1000_pad125", "ggcnn_plus_ortho_e60"),
         ("offnadir_1000_pad125", "rss_top_down_e90"), ("offnadir_1000_validated", "ggcnn_straight_in_e30")]
# scenes taken besides: scene 4 of this row is a chaotic trial that today's grasp (rotation entries ~2e-8
# off the stored one) flips, which exercises the chaos rule of step 3
EXTRA = {("offnadir_1000_pad125", "ggcnn_straight_in_e60"): (4,)}
PER_KIND = 3  # successes and failures taken per row
STRIDE, OFFSET = 37, 3  # the candidate scenes: 3, 40, 77, ... (spread over the objects, 10 scenes each)
GRASP_TOL = dict(position=1e-4, rotation=1e-3, width=1e-4)  # m, matrix entries, m
NUDGES, NUDGE_SIGMA = 8, 1e-5  # reruns of a stored grasp with positions moved by N(0, 10 µm)


@functools.cache
def _stored(stem: str):
    """(summary, config, scenes) of a stored off-nadir run, or skips."""
    from gg.provenance import simulator_digest
    from gg.sim import load_scenes

    path, work = RESULTS / f"{stem}.json", RESULTS / f"{stem}_work"
    if not path.is_file():
        pytest.skip(f"{path.relative_to(REPO)} is absent")
    if not (work / "scenes.h5").is_file() and not (COMPACT_SCENES / "scenes.npz").is_file():
        pytest.skip(f"neither {work.relative_to(REPO)}/scenes.h5 nor {COMPACT_SCENES.relative_to(REPO)} is there")
    if not (work / "scenes.h5").is_file() and not (STORED / stem).is_dir():
        pytest.skip(f"neither {work.relative_to(REPO)} nor {(STORED / stem).relative_to(REPO)} is there")
    summary = json.loads(path.read_text())
    meta = summary["meta"]
    if meta["sim_digest"] != simulator_digest():
        pytest.skip(f"{path.name} was made by another simulator (digest {meta['sim_digest'][:12]}, today's "
                    f"{simulator_digest()[:12]}): its verdicts are not today's to compare; rerun the script")
    cfg = offnadir.check_config(offnadir.Config(**{k: tuple(v) if isinstance(v, list) else v
                                                   for k, v in meta["config"].items()}))
    if (work / "scenes.h5").is_file():  # the run's own work folder (git-ignored: only where it ran)
        return summary, cfg, load_scenes(str(work / "scenes.h5"))
    return summary, cfg, offnadir.compact_scenes(cfg, COMPACT_SCENES)


def _work(stem: str) -> Path:
    """The folder holding a run's pred/ and trials/: its work folder where it ran, else the committed copy."""
    work = RESULTS / f"{stem}_work"
    return work if (work / "scenes.h5").is_file() else STORED / stem


@functools.cache
def _model(name: str):
    path = str(offnadir.rss_weights_path()) if name == "rss" else ""
    if path and not Path(path).is_file():
        pytest.skip(f"the published GG-CNN weights ({path}) are absent")
    return offnadir.load_model(name, path)


def _pick(per_scene: list[dict], extra=()) -> np.ndarray:
    """PER_KIND successes and PER_KIND trial failures among the candidate scenes, and `extra`, in scene order."""
    cand = per_scene[OFFSET::STRIDE]
    ok = [s["scene"] for s in cand if s["success"]][:PER_KIND]
    bad = [s["scene"] for s in cand if not s["success"] and s["stage"] != "no_grasp"][:PER_KIND]
    return np.array(sorted(set(ok + bad + list(extra))))


def _verdicts(scenes, grasp, found, cfg, row):
    from gg.pipelines import sim_success

    m = sim_success(scenes, grasp, found, offnadir.trial_key(cfg, row, 0), backend=cfg.backend)
    return list(zip(m["per_scene/success"].tolist(), m["per_scene/stage"].tolist()))


def _take(grasp, idx):
    from gg.sim import Grasp6D

    return Grasp6D(*(np.asarray(x, np.float32)[idx] for x in grasp))


@pytest.mark.slow
@pytest.mark.parametrize(("stem", "row"), CASES)
def test_stored_offnadir_verdicts_hold(stem, row):
    from gg.sim import Grasp6D, camera_poses, render_depth

    summary, cfg, sc = _stored(stem)
    spec = next((s for s in offnadir.row_specs(cfg) if offnadir.row_key(*s) == row), None)
    assert spec is not None, f"{stem} has no row {row}"
    model_name, pipeline, elevation = spec
    stored_w = summary["meta"]["weights"][model_name]["digest"]
    model = _model(model_name)
    if model.digest != stored_w:
        pytest.skip(f"{stem}'s {model_name} weights ({stored_w[:12]}) are not today's ({model.digest[:12]})")
    work = _work(stem)
    pred = json.loads((work / "pred" / f"{row}.json").read_text())
    assert pred["settings"]["scenes"] == offnadir.scenes_digest(sc), f"{work}/scenes.h5 is not the row's scene set"
    inference = None
    if cfg.inference_from and pipeline != "ortho":
        inference = offnadir.validated_settings(REPO / cfg.inference_from, {model_name: model.params})[model_name]
    wanted = offnadir.jsonable_settings(offnadir.prediction_settings(cfg, pred["settings"]["scenes"], model,
                                                                     pipeline, elevation, inference))
    if differ := settings_diff(pred["settings"], wanted):
        pytest.skip(f"{row}'s prediction settings changed since {stem} was made ({', '.join(differ)})")
    trials = json.loads((work / "trials" / f"{row}_s00000.json").read_text())["settings"]
    stored_sg = offnadir.load_prediction(work / "pred" / f"{row}.json", pred["settings"])[0]
    today = offnadir.jsonable_settings(offnadir.trial_settings(cfg, pred["settings"], stored_sg, 0, cfg.trial_chunk))
    differ = settings_diff(trials, today)
    if changed := sorted({d.split(".")[0] for d in differ} & {"backend", "protocol", "gripper", "world", "sim"}):
        pytest.skip(f"{row}'s trials were run with other {', '.join(changed)} than today's")
    assert not differ, f"{work}/trials: the first chunk was not run on the stored grasps ({differ})"
    assert trials["protocol"]["jitter"] == 0, "a grasp jitter makes a trial's verdict depend on its chunk"

    per_scene = summary["per_scene"][row]
    idx = _pick(per_scene, EXTRA.get((stem, row), ()))
    assert len(idx) >= 4, f"{row}: too few scenes to pick from"
    sub = sc.take(idx)
    stored_verdicts = [(per_scene[i]["success"], per_scene[i]["stage"]) for i in idx]
    found = np.asarray(pred["found"], bool)[idx]
    stored_grasp = _take(pred["grasp"], idx)

    # 1. the same grasps from today's pipeline
    planar, ortho = offnadir.cameras(cfg, elevation)
    camera = ortho if pipeline == "ortho" else planar
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(cfg.seed), 1), int(round(elevation * 1000)))
    sg = offnadir.row_grasps(model, pipeline, render_depth(sub, camera), camera, camera_poses(sub, camera), key,
                             cfg, inference)
    assert sg.found.tolist() == found.tolist(), (row, idx)
    assert sg.view.tolist() == np.asarray(pred["view"])[idx].tolist(), (row, idx)
    assert sg.reason.tolist() == np.asarray(pred["reason"])[idx].tolist(), (row, idx)
    now_grasp = _take(sg.grasp, slice(None))
    for field, tol in GRASP_TOL.items():
        err = np.abs(getattr(now_grasp, field) - getattr(stored_grasp, field))[found]
        assert err.max(initial=0.0) <= tol, f"{row} scenes {idx.tolist()}: {field} off by {err.max():.3g} > {tol}"

    # 2. the stored grasps give the stored verdicts, bit for bit
    assert _verdicts(sub, stored_grasp, found, cfg, row) == stored_verdicts, (row, idx.tolist())

    # 3. today's grasps give them too, but where the trial is chaotic in MuJoCo C itself
    now = _verdicts(sub, now_grasp, found, cfg, row)
    rng = np.random.default_rng(0)
    for j in [j for j in range(len(idx)) if now[j] != stored_verdicts[j]]:
        one = sc.take(idx[[j] * NUDGES])
        g = _take(stored_grasp, [j] * NUDGES)
        nudged = Grasp6D(g.position + rng.normal(0, NUDGE_SIGMA, g.position.shape).astype(np.float32),
                         g.rotation, g.width)
        flips = sum(s != stored_verdicts[j][0] for s, _ in _verdicts(one, nudged, np.ones(NUDGES, bool), cfg, row))
        print(f"{row} scene {idx[j]}: {now[j]} today, {stored_verdicts[j]} stored; chaotic in C "
              f"({flips} of {NUDGES} nudged reruns of the stored grasp flip it)")
        assert flips, (f"{row} scene {idx[j]}: today's grasp gives {now[j]}, the stored run {stored_verdicts[j]}, "
                       f"and no nudge of the stored grasp by N(0, {NUDGE_SIGMA} m) flips it ({NUDGES} reruns): "
                       f"not the trial's chaos")


def test_case_rows_exist_in_their_configs():
    # cheap guard that CASES name real rows (the slow test would only fail on them one by one)
    for stem, row in CASES:
        path = RESULTS / f"{stem}.json"
        if not path.is_file():
            continue
        cfg = json.loads(path.read_text())["meta"]["config"]
        cfg = offnadir.Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
        assert row in {offnadir.row_key(*s) for s in offnadir.row_specs(offnadir.check_config(cfg))}, (stem, row)
        assert cfg.backend == "c", f"{stem}: only MuJoCo C verdicts are bit for bit"
