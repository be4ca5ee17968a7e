"""experiments/offnadir.py on a tiny real configuration: 2 test objects × 1 scene, 60°, C backend.

The GG-CNN slot holds the published Keras GG-CNN; the GG-CNN+ slot holds a "blind" copy whose
quality head outputs -10 everywhere, so neither pipeline can find a peak above the threshold:
every one of its scenes must come out as a "no_grasp" failure, counted in n (the thesis's
evaluation dropped such scenes). Same architecture, so both slots share one compilation.
"""

from __future__ import annotations

import gg.ortho as ortho_status
import importlib.util
import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from gg.checkpoint import save_checkpoint
from gg.nets import load_keras
from gg.sim import STAGE_NAMES, Grasp

REPO = Path(__file__).resolve().parents[1]


def _load_module():
    spec = importlib.util.spec_from_file_location("offnadir", REPO / "experiments" / "offnadir.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["offnadir"] = mod  # dataclasses look the module up by name
    spec.loader.exec_module(mod)
    return mod


offnadir = _load_module()


def test_summarize_row_counts_no_grasp_in_n():
    # 4 scenes: a success, a trial failure (slipped), two without a grasp (one orthographic status,
    # one "no peak"). n must be 4, not the 2 that reached the simulator.
    from gg.sim import Scenes
    from gg.sim.objects import make_box

    sc = Scenes([make_box()], np.zeros(4, int), np.zeros((4, 3)), np.tile([1.0, 0, 0, 0], (4, 1)), np.arange(4))
    zeros = Grasp(np.zeros((4, 3)), np.tile(np.eye(3), (4, 1, 1)), np.zeros(4))
    rg = offnadir.RowGrasps(zeros, np.array([True, True, False, False]), ["", "", "no table plane found",
                                                                           offnadir.REASON_NO_PEAK],
                            np.array([2, 0, 2, 1]))
    row = offnadir.summarize_row("ggcnn", "ortho", 60.0, sc, rg, np.array([True, False, True, True]),
                                 np.array([0, STAGE_NAMES.index("slipped_lift"), 0, 0]))
    assert row["n"] == 4 and row["success"] == 1 and row["rate"] == 0.25
    assert row["stages"]["no_grasp"] == 2 and row["stages"]["slipped_lift"] == 1
    assert sum(row["stages"].values()) + row["success"] == 4
    assert row["no_grasp_reasons"] == {"no table plane found": 1, offnadir.REASON_NO_PEAK: 1}
    # views count executed grasps only: top (index 2) 1 trial 1 success, front 1 trial 0 successes
    assert row["views"] == {"front": {"n": 1, "success": 0}, "side": {"n": 0, "success": 0},
                            "top": {"n": 1, "success": 1}}
    lo, hi = row["ci95"]
    assert 0 < lo < 0.25 < hi < 1


def test_pick_first():
    ok = np.array([[False, True, True], [False, False, False], [True, False, True]])
    choice, has = offnadir.pick_first(ok)
    np.testing.assert_array_equal(choice, [1, 0, 0])
    np.testing.assert_array_equal(has, [True, False, True])


def test_bad_config():
    with pytest.raises(offnadir.GGError, match="unknown model"):
        offnadir.check_config(offnadir.Config(models=("resnet",)))
    with pytest.raises(offnadir.GGError, match="elevations"):
        offnadir.check_config(offnadir.Config(elevations=(0.0,)))
    with pytest.raises(offnadir.GGError, match="top_down"):
        offnadir.check_config(offnadir.Config(elevations=(60.0,), pipelines=("top_down",)))
    with pytest.raises(offnadir.GGError, match="missing"):
        offnadir.load_model("ggcnn", "/nonexistent/w.hdf5")


@pytest.mark.slow
def test_tiny_table(shared_weights, tmp_path):
    arch, params = load_keras(str(shared_weights / "ggcnn_rss_epoch29.hdf5"))
    blind = jax.tree.map(np.array, params)
    blind["head"]["kernel"][..., 0] = 0.0  # channel 0 = quality
    blind["head"]["bias"][0] = -10.0
    blind_path = save_checkpoint(tmp_path / "blind.msgpack", arch=arch, params=blind)
    out = tmp_path / "res" / "offnadir"
    cfg = offnadir.Config(objects=2, scenes_per_object=1, elevations=(60.0,), pipelines=("straight_in", "ortho"),
                          backend="c", weights_ggcnn=str(shared_weights / "ggcnn_rss_epoch29.hdf5"),
                          weights_ggcnn_plus=str(blind_path), out=str(out))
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
    assert rows["ggcnn_plus_straight_in_e60"]["no_grasp_reasons"] == {offnadir.REASON_NO_PEAK: 2}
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
    kw = dict(camera=planar, targets=offnadir.scene_targets(sc, planar), mode="straight_in")
    plain = offnadir.planar_grasps(model, depth, cfg=cfg, **kw)
    checked = offnadir.planar_grasps(model, depth, cfg=offnadir.dataclasses.replace(cfg, clearance_check=True), **kw)
    assert np.all(checked.has_grasp <= plain.has_grasp)
    kept = Grasp(*(np.asarray(x)[checked.has_grasp] for x in checked.grasp))
    assert not np.any(offnadir.hits_table(kept))
    assert all(r in ("", offnadir.REASON_TABLE, offnadir.REASON_NO_PEAK) for r in checked.reason)

    # rerun: nothing recomputed, scenes reused, same numbers; a subset of the rows is a subset of the table
    scenes_file = out.with_name("offnadir_work") / "scenes.h5"
    mtime = scenes_file.stat().st_mtime_ns
    again = offnadir.main(offnadir.dataclasses.replace(cfg, models=("ggcnn",)))
    assert again["computed"] == []
    assert scenes_file.stat().st_mtime_ns == mtime
    assert {r["key"]: r["success"] for r in again["rows"]} == {
        k: r["success"] for k, r in rows.items() if k.startswith("ggcnn_") and not k.startswith("ggcnn_plus")}

    # an interrupted run (predictions stored, trials not): only the trials are run again
    work = out.with_name("offnadir_work")
    assert sorted(p.stem for p in (work / "pred").glob("*.json")) == sorted(rows)
    for f in (work / "rows").glob("*.json"):
        f.unlink()

    def no_predicting(*a, **k):
        raise AssertionError("a stored prediction was made again")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(offnadir, "planar_grasps", no_predicting)
        mp.setattr(offnadir, "ortho_grasps", no_predicting)
        resumed = offnadir.main(cfg)
    assert sorted(resumed["computed"]) == sorted(rows)
    assert {r["key"]: (r["success"], r["stages"]) for r in resumed["rows"]} == {
        k: (r["success"], r["stages"]) for k, r in rows.items()}
