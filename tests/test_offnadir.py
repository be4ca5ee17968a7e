"""experiments/offnadir.py on a tiny real configuration: 2 test objects × 1 scene, 60°, C backend.

The GG-CNN slot holds the published Keras GG-CNN; the GG-CNN+ slot holds a "blind" copy whose
quality head outputs -10 everywhere, so neither pipeline can find a peak above the threshold:
every one of its scenes must come out as a "no_grasp" failure, counted in n (the thesis's
evaluation dropped such scenes). Same architecture, so both slots share one compilation.
"""

from __future__ import annotations

import gg.ortho as ortho_status
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from gg.nets.checkpoint import save_checkpoint
from gg.nets import load_keras
from gg.pipelines import REASON_NO_PEAK, REASON_TABLE, SceneGrasps
from gg.sim import STAGE_NAMES, Grasp6D, camera_poses, hits_table
from helpers import load_script  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


offnadir = load_script("experiments/offnadir.py")
from configs.offnadir import ABLATION_OURS, ABLATIONS  # noqa: E402  (load_script put experiments/ on the path)


def test_summarize_row_reports_sim_success_verdicts():
    # 4 scenes: a success, a trial failure (slipped), two without a grasp (one orthographic status,
    # one "no peak"), whose "no_grasp" stages come from gg.pipelines.sim_success. n is 4.
    from gg.sim import Scenes
    from gg.sim.objects import make_box

    sc = Scenes([make_box()], np.zeros(4, int), np.zeros((4, 3)), np.tile([1.0, 0, 0, 0], (4, 1)), np.arange(4))
    zeros = Grasp6D(np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1)), np.zeros(4))
    sg = SceneGrasps(zeros, np.array([True, True, False, False]),
                     np.array(["", "", "no table plane found", REASON_NO_PEAK]), np.array([2, 0, 2, 1]))
    row = offnadir.summarize_row("ggcnn", "ortho", 60.0, sc, sg, np.array([True, False, False, False]),
                                 [STAGE_NAMES[0], "slipped_lift", "no_grasp", "no_grasp"])
    assert row["n"] == 4 and row["success"] == 1 and row["rate"] == 0.25
    assert row["stages"]["no_grasp"] == 2 and row["stages"]["slipped_lift"] == 1
    assert sum(row["stages"].values()) + row["success"] == 4
    assert row["no_grasp_reasons"] == {"no table plane found": 1, REASON_NO_PEAK: 1}
    # views count executed grasps only: top (index 2) 1 trial 1 success, front 1 trial 0 successes
    assert row["views"] == {"front": {"n": 1, "success": 0}, "side": {"n": 0, "success": 0},
                            "top": {"n": 1, "success": 1}}
    lo, hi = row["ci95"]
    assert 0 < lo < 0.25 < hi < 1


def test_work_files_refuse_other_settings(tmp_path):
    path = tmp_path / "work" / "trials" / "x.json"
    settings = dict(what="trials", knobs=dict(k=5, threshold=0.2), backend="c")
    assert offnadir.load_work_file(path, settings) is None
    offnadir.save_work_file(path, settings, dict(success=[True]))
    assert offnadir.load_work_file(path, settings)["success"] == [True]
    other = dict(settings, knobs=dict(k=3, threshold=0.2), backend="mjx")
    with pytest.raises(offnadir.GGError, match=r"other settings \(differ: backend, knobs\.k\)"):
        offnadir.load_work_file(path, other)
    path.write_text(path.read_text()[:40])  # not a work file (atomic writes never leave one torn)
    with pytest.raises(offnadir.GGError, match="not a readable offnadir work file"):
        offnadir.load_work_file(path, settings)


def test_bad_config():
    with pytest.raises(offnadir.GGError, match="unknown model"):
        offnadir.check_config(offnadir.Config(models=("resnet",)))
    with pytest.raises(offnadir.GGError, match="elevations"):
        offnadir.check_config(offnadir.Config(elevations=(0.0,)))
    with pytest.raises(offnadir.GGError, match="top_down"):
        offnadir.check_config(offnadir.Config(elevations=(60.0,), pipelines=("top_down",)))
    with pytest.raises(offnadir.GGError, match="weights file not found: /nonexistent/w.hdf5"):
        offnadir.load_model("ggcnn", "/nonexistent/w.hdf5")
    with pytest.raises(offnadir.GGError, match="unknown weights format '.py'"):
        offnadir.load_model("ggcnn", __file__)
    with pytest.raises(offnadir.GGError, match="split must be 'test' or 'val'"):
        offnadir.check_config(offnadir.Config(split="train"))
    with pytest.raises(offnadir.GGError, match="trial_chunk=0"):
        offnadir.check_config(offnadir.Config(trial_chunk=0))


def test_the_command_line_names_a_bad_setting_and_exits_2(capsys):
    assert offnadir.cli(["--set", "k=0"]) == 2  # refused by check_config before any work
    err = capsys.readouterr().err
    assert err.startswith("offnadir: error: k=0") and "Traceback" not in err


def test_ortho_overrides_and_ablation_presets():
    cfg = offnadir.Config(ortho='{"collision": "endpoints", "roi": [-2, 2, -2, 2, -0.01, 2]}', threshold=0.3)
    s = offnadir.ortho_settings(cfg)
    assert s.collision == "endpoints" and s.roi == (-2, 2, -2, 2, -0.01, 2) and s.threshold == 0.3
    assert offnadir.ortho_settings(offnadir.Config()) == offnadir.OrthoSettings(threshold=0.2)
    for bad, msg in (('{"bogus": 1}', "not OrthoSettings fields"), ('{"threshold": 0.5}', "threshold is its own"),
                     ("[1", "JSON object"), ('{"collision": "none"}', "collision must be one of"),
                     ('{"sigma_quality": -1}', "sigma_quality")):
        with pytest.raises(offnadir.GGError, match=msg):
            offnadir.check_config(offnadir.Config(ortho=bad))
    ours = offnadir.ortho_settings(offnadir.Config(ortho=json.dumps(ABLATION_OURS)))
    for name, over in ABLATIONS.items():
        cfg = offnadir.parse_args(["--preset", f"ablation_{name}"])
        assert cfg.split == "val" and cfg.out == f"results/ablation/{name}" and cfg.pipelines == ("ortho",)
        s = offnadir.ortho_settings(cfg)
        changed = {f.name for f in dataclasses.fields(s) if getattr(s, f.name) != getattr(ours, f.name)}
        assert changed == set(over), name  # each preset changes exactly its own deviation from ours
        assert offnadir.parse_args(offnadir._cli_args(cfg)) == cfg
    # a default orthographic row stores its settings as before the collision field, so old rows still load
    model = offnadir.Model(None, None, "x", "d")
    keys = lambda c: offnadir.prediction_settings(c, "sc", model._replace(arch=object()), "ortho", 60.0)[
        "knobs"]["settings"]
    assert "collision" not in keys(offnadir.Config(ortho='{"collision": "jaws"}'))  # as rows made before it
    assert keys(offnadir.Config())["collision"] == "endpoints"


def test_plot_draws_every_model_and_pipeline(tmp_path):
    rows = [dict(model=m, pipeline=p, elevation=e, rate=0.5, ci95=[0.4, 0.6])
            for m in offnadir.MODELS for p in offnadir.PIPELINES for e in (60.0, 90.0)]
    offnadir.plot(rows, tmp_path / "p.png", "title")
    assert (tmp_path / "p.png").stat().st_size > 5_000


def test_command_line_is_gg_config_and_round_trips():
    argv = ("--objects 100 --scenes-per-object 5 --elevations 30 60 90 --pipelines straight_in --clearance-check "
            "--backend c --out results/x").split()
    cfg = offnadir.parse_args(argv)
    assert cfg.elevations == (30.0, 60.0, 90.0) and cfg.pipelines == ("straight_in",) and cfg.clearance_check
    assert offnadir.parse_args(offnadir._cli_args(cfg)) == cfg
    assert offnadir.parse_args(["--set", "k=3"]).k == 3 and offnadir.parse_args([]) == offnadir.Config()
    with pytest.raises(offnadir.GGError, match="k must be an int"):
        offnadir.parse_args(["--k", "three"])


@pytest.mark.slow
def test_tiny_table(shared_weights, tmp_path):
    arch, params = load_keras(str(shared_weights / "ggcnn_rss_epoch29.hdf5"))
    blind = jax.tree.map(np.array, params)
    blind["head"]["kernel"][..., 0] = 0.0  # channel 0 = quality
    blind["head"]["bias"][0] = -10.0
    blind_path = save_checkpoint(tmp_path / "blind.msgpack", arch=arch, params=blind)
    out = tmp_path / "res" / "offnadir"
    cfg = offnadir.Config(objects=2, scenes_per_object=1, elevations=(60.0,), pipelines=("straight_in", "ortho"),
                          models=("ggcnn", "ggcnn_plus"),
                          backend="c", weights_ggcnn=str(shared_weights / "ggcnn_rss_epoch29.hdf5"),
                          weights_ggcnn_plus=str(blind_path), out=str(out), trial_chunk=1)
    summary = offnadir.main(cfg)

    rows = {r["key"]: r for r in summary["rows"]}
    assert set(rows) == {"ggcnn_straight_in_e60", "ggcnn_ortho_e60", "ggcnn_plus_straight_in_e60",
                         "ggcnn_plus_ortho_e60"}
    assert sorted(summary["computed"]) == sorted(rows)
    for r in rows.values():
        assert r["n"] == 2  # every scene counts
        assert r["success"] + sum(r["stages"].values()) == 2
        assert r["ci95"][0] <= r["rate"] <= r["ci95"][1]
    for key in ("ggcnn_plus_straight_in_e60", "ggcnn_plus_ortho_e60"):
        assert rows[key]["success"] == 0 and rows[key]["stages"]["no_grasp"] == 2
        # Wilson 0/2: hi = z²/(n + z²) = 3.8416/5.8416
        assert rows[key]["ci95"][1] == pytest.approx(3.8416 / 5.8416)
    assert rows["ggcnn_plus_straight_in_e60"]["no_grasp_reasons"] == {REASON_NO_PEAK: 2}
    assert rows["ggcnn_plus_ortho_e60"]["no_grasp_reasons"] == {ortho_status.STATUS_NAMES[ortho_status.NO_GRASP]: 2}

    md = out.with_suffix(".md").read_text()
    assert "git commit:" in md and "machine: CPU" in md and "command:" in md
    table = [line for line in md.splitlines() if line.startswith("| GG-CNN")]
    assert len(table) == 4
    for line in table:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == "60°" and cells[3] == "2"
    assert "GG-CNN+ | straight-in | 60° | 2 | 0 | 0.0 %" in md
    assert out.with_suffix(".png").stat().st_size > 1000
    per_scene = json.loads(out.with_suffix(".json").read_text())["per_scene"]
    assert [s["stage"] for s in per_scene["ggcnn_plus_ortho_e60"]] == ["no_grasp", "no_grasp"]

    # the optional table check only ever removes grasps, and the ones it keeps clear the table
    sc = offnadir.load_scenes(str(out.with_name("offnadir_work") / "scenes.h5"))
    planar, _ = offnadir.cameras(cfg, 60.0)
    depth = offnadir.render_depth(sc, planar)
    model = offnadir.load_model("ggcnn", cfg.weights_ggcnn)
    args = (model, "straight_in", depth, planar, camera_poses(sc, planar), jax.random.key(0))
    plain = offnadir.row_grasps(*args, cfg)
    checked = offnadir.row_grasps(*args, offnadir.dataclasses.replace(cfg, clearance_check=True))
    assert np.all(checked.found <= plain.found)
    kept = Grasp6D(*(np.asarray(x)[checked.found] for x in checked.grasp))
    assert not np.any(hits_table(kept))
    assert all(r in ("", REASON_TABLE, REASON_NO_PEAK) for r in checked.reason)

    # rerun: nothing recomputed, scenes reused, same numbers; a subset of the rows is a subset of the table
    work = out.with_name("offnadir_work")
    scenes_file = work / "scenes.h5"
    mtime = scenes_file.stat().st_mtime_ns
    again = offnadir.main(offnadir.dataclasses.replace(cfg, models=("ggcnn",)))
    assert again["computed"] == []
    assert scenes_file.stat().st_mtime_ns == mtime
    assert {r["key"]: r["success"] for r in again["rows"]} == {
        k: r["success"] for k, r in rows.items() if k.startswith("ggcnn_") and not k.startswith("ggcnn_plus")}

    # an interrupted run (predictions and one trial chunk stored): only the missing chunks run again
    assert sorted(p.stem for p in (work / "pred").glob("*.json")) == sorted(rows)
    chunks = sorted((work / "trials").glob("*.json"))
    assert len(chunks) == 2 * len(rows)  # 2 scenes per row, trial_chunk 1
    for f in chunks[1:]:
        f.unlink()

    def no_predicting(*a, **k):
        raise AssertionError("a stored prediction was made again")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(offnadir, "row_grasps", no_predicting)
        resumed = offnadir.main(cfg)
    assert sorted(resumed["computed"]) == sorted(rows)
    assert {r["key"]: (r["success"], r["stages"]) for r in resumed["rows"]} == {
        k: (r["success"], r["stages"]) for k, r in rows.items()}

    # state made with other settings is refused, not reused or overwritten
    with pytest.raises(offnadir.GGError, match=r"other settings \(differ: knobs\.k\)"):
        offnadir.main(offnadir.dataclasses.replace(cfg, k=3))
    with pytest.raises(offnadir.GGError, match="other settings"):
        offnadir.main(offnadir.dataclasses.replace(cfg, trial_chunk=2))
    with pytest.raises(offnadir.GGError, match="holds other scenes"):
        offnadir.main(offnadir.dataclasses.replace(cfg, objects=1))
    assert scenes_file.stat().st_mtime_ns == mtime


def _work_payloads(work: Path) -> dict:
    """Every prediction and trial-chunk file of a work folder, without its timings and dates."""
    out = {}
    for f in sorted(list((work / "pred").glob("*.json")) + list((work / "trials").glob("*.json"))):
        d = json.loads(f.read_text())
        out[f"{f.parent.name}/{f.name}"] = {k: v for k, v in d.items() if k not in ("times", "trials_s", "date")}
    return out


@pytest.mark.slow
def test_kill_9_mid_run_loses_no_finished_chunk(shared_weights, tmp_path):
    # A real SIGKILL at a random point after the first trial chunk landed; the rerun finishes the
    # table and every stored grasp and verdict is bit for bit that of the uninterrupted run.
    kw = dict(objects=5, scenes_per_object=1, elevations=(60.0,), models=("ggcnn",), pipelines=("straight_in",),
              backend="c", trial_chunk=1, weights_ggcnn=str(shared_weights / "ggcnn_rss_epoch29.hdf5"))
    full = tmp_path / "full" / "offnadir"
    reference = offnadir.main(offnadir.Config(**kw, out=str(full)))
    killed = tmp_path / "killed" / "offnadir"
    work = killed.with_name("offnadir_work")
    work.mkdir(parents=True)
    shutil.copy(full.with_name("offnadir_work") / "scenes.h5", work / "scenes.h5")  # the same drops, made once
    script = textwrap.dedent(f"""
        import importlib.util, sys
        sys.path.insert(0, {str(REPO / "experiments")!r})
        spec = importlib.util.spec_from_file_location("offnadir", {str(REPO / "experiments" / "offnadir.py")!r})
        mod = importlib.util.module_from_spec(spec)
        sys.modules["offnadir"] = mod
        spec.loader.exec_module(mod)
        mod.main(mod.Config(**{dict(kw, out=str(killed))!r}))
    """)
    log = tmp_path / "killed.log"
    with open(log, "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "JAX_PLATFORMS": "cpu"},
                                stdout=subprocess.DEVNULL, stderr=err)
    t0 = time.time()
    while not list((work / "trials").glob("*.json")) and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    time.sleep(float(np.random.default_rng().uniform(0, 0.1)))
    proc.send_signal(signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL, log.read_text()[-2000:]  # killed, not finished or crashed
    done_before = len(list((work / "trials").glob("*.json")))
    assert 1 <= done_before < 5
    resumed = offnadir.main(offnadir.Config(**kw, out=str(killed)))
    assert resumed["computed"] == ["ggcnn_straight_in_e60"]
    assert _work_payloads(work) == _work_payloads(full.with_name("offnadir_work"))
    strip = lambda summary: [{k: v for k, v in r.items() if k not in ("times", "date")}  # noqa: E731
                             for r in summary["rows"]]
    assert strip(resumed) == strip(reference)
    assert (json.loads(killed.with_suffix(".json").read_text())["per_scene"]
            == json.loads(full.with_suffix(".json").read_text())["per_scene"])
