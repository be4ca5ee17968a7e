"""experiments/view_select.py: the selectors on a hand-made verdict table, the cell cache, and the ci preset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gg.rundir import RunDir
from gg.types import GGError
from helpers import load_script  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


vs = load_script("experiments/view_select.py")
INF = -np.inf


def hand_table():
    """Five scenes × (front, side, top)."""
    return {
        "usable": np.array([[1, 1, 1], [1, 0, 1], [0, 0, 1], [1, 1, 0], [0, 0, 0]], bool),
        "quality": np.array([[0.9, 0.5, 0.8], [0.6, INF, 0.7], [INF, INF, 0.3], [0.4, 0.95, INF], [INF, INF, INF]]),
        "entropy": np.array([[3, 1, 2], [1, 2, 3], [3, 2, 1], [1, 3, 2], [1, 2, 3]], float),
        "mass": np.array([[1, 2, 3], [3, 2, 1], [1, 3, 2], [2, 1, 3], [1, 2, 3]], float),
        "success": np.array([[0, 0, 1], [1, 0, 0], [0, 0, 1], [0, 1, 0], [0, 0, 0]], bool),
        "stage": np.array([["slipped_lift", "empty_close", "success"], ["success", "no_grasp", "lost_transit"],
                           ["no_grasp", "no_grasp", "success"], ["empty_close", "success", "no_grasp"],
                           ["no_grasp"] * 3]),
    }


def test_selectors_on_a_hand_made_table():
    t = hand_table()
    want = {"oracle": [2, 0, 2, 1, 2], "entropy": [0, 2, 0, 1, 2], "mass": [2, 0, 1, 2, 2], "top": [2] * 5,
            # quality: the best usable view; scene 4 has none -> its entropy view (top)
            "quality": [0, 2, 2, 1, 2]}
    for name, views in want.items():
        np.testing.assert_array_equal(vs.choose_views(t, name), views, err_msg=name)
    # margin 0.15: scene 0 keeps the top view (0.8 + 0.15 >= 0.9), scene 3's top is unusable
    np.testing.assert_array_equal(vs.choose_views(t, "quality_margin", top_margin=0.15), [2, 2, 2, 1, 2])
    np.testing.assert_array_equal(vs.choose_views(t, "quality_margin", top_margin=0.0), [0, 2, 2, 1, 2])
    ev = vs.evaluate(t, top_margin=0.15, top_margins=(0.0, 0.15))
    sel = ev["selectors"]
    # successes: oracle 4 (scenes 0-3), entropy 1 (scene 3), mass 2 (0, 1), top 2 (0, 2), quality 2 (2, 3)
    assert {k: sel[k]["successes"] for k in sel} == {"oracle": 4, "entropy": 1, "mass": 2, "top": 2, "quality": 2,
                                                     "quality_margin": 3}
    for k, r in sel.items():
        assert r["n"] == 5 and r["rate"] <= sel["oracle"]["rate"]
        assert r["share_of_oracle"] == pytest.approx(r["successes"] / 4)
        assert sum(v["share"] for v in r["views"].values()) == pytest.approx(1.0)
        assert sum(v["n"] for v in r["views"].values()) == 5
        assert sum(r["failure_stages"].values()) == 5 - r["successes"]
        assert r["ci95"][0] <= r["rate"] <= r["ci95"][1]
    assert sel["entropy"]["failure_stages"] == {"lost_transit": 1, "no_grasp": 2, "slipped_lift": 1}
    assert sel["quality"]["views"]["top"] == {"share": 0.6, "n": 3, "success": 1, "accuracy": pytest.approx(1 / 3)}
    assert ev["forced"]["top"]["successes"] == 2 and ev["forced"]["front"]["successes"] == 1
    assert ev["margin_sweep"] == {"0": 0.4, "0.15": 0.6}
    # Wilson 4/5: (0.8 + 1.92²/10 ± ...)/(1 + 3.8416/5); the rounded bounds of gg.stats
    lo, hi = sel["oracle"]["ci95"]
    assert lo == pytest.approx(0.3755, abs=1e-3) and hi == pytest.approx(0.9638, abs=1e-3)


def test_learned_selector_learns_a_view_rule():
    # success exactly where the view is usable and its quality is high: the fit must rank those first
    rng = np.random.default_rng(0)
    s = 300
    usable = rng.random((s, 3)) < 0.7
    q = np.where(usable, rng.random((s, 3)), INF)
    t = {"usable": usable, "quality": q, "entropy": rng.random((s, 3)), "mass": rng.random((s, 3)),
         "success": usable & (q > 0.5)}
    w = vs.fit_selector(t)
    assert np.all(np.isfinite(w))
    t["stage"] = np.where(t["success"], "success", "slipped_lift")
    learned = vs.selector_summary(t, vs.choose_views(t, "learned", weights=w))
    oracle = vs.selector_summary(t, vs.choose_views(t, "oracle"))
    assert learned["rate"] >= 0.95 * oracle["rate"]
    with pytest.raises(GGError, match="weights"):
        vs.choose_views(t, "learned")
    with pytest.raises(GGError, match="unknown selector"):
        vs.choose_views(t, "best")


def test_learned_selector_refuses_non_validation_objects(tmp_path):
    p = tmp_path / "verdicts.npz"
    t = hand_table()
    np.savez(p, object_names=np.array(["random_urdfs/010"] * 5),
             **{f"ggcnn/45/{f}": t[f] for f in ("usable", "quality", "entropy", "mass", "success")})
    with pytest.raises(GGError, match="not train-split validation objects"):
        vs.train_learned(str(p), None)
    with pytest.raises(GGError, match="run the val preset"):
        vs.train_learned(str(tmp_path / "none.npz"), None)
    np.savez(p, object_names=np.array(["random_urdfs/015"] * 5),
             **{f"ggcnn/45/{f}": t[f] for f in ("usable", "quality", "entropy", "mass", "success")})
    w, text = vs.train_learned(str(p), None)
    assert w.shape == (8,) and "5 scenes × 3 views of 1 validation objects" in text


def test_stale_cell_is_recomputed_with_a_message(tmp_path, capsys):
    run = RunDir(tmp_path)
    ident = {"params": "aa", "simulator": "s1", "rows": [0, 2]}
    assert vs.cached_cell(run, "cells/x.json", ident) is None
    assert capsys.readouterr().out == ""  # nothing there: no message
    run.store("cells/x.json", ident, {"success": [[True, False, False]]})
    assert vs.cached_cell(run, "cells/x.json", ident) == {"success": [[True, False, False]]}
    assert vs.cached_cell(run, "cells/x.json", {**ident, "simulator": "s2", "params": "bb"}) is None
    assert "made with other inputs (params, simulator); recomputing it" in capsys.readouterr().out
    (tmp_path / "cells" / "x.json").write_text("{")  # a torn file (atomic writes never leave one)
    assert vs.cached_cell(run, "cells/x.json", ident) is None
    assert "unreadable file" in capsys.readouterr().out


@pytest.mark.slow
def test_ci_preset_runs_and_resumes(tmp_path):
    out = tmp_path / "vs"
    assert vs.main(["--preset", "ci", "--out", str(out)]) == 0
    res = json.loads((out / "view_select.json").read_text())
    assert res["cells_computed"] == 2 and res["n_scenes"] == 2
    r = res["results"]["ggcnn/45"]
    sel = r["selectors"]
    assert set(sel) == {"oracle", "entropy", "mass", "top", "quality", "quality_margin"}
    for k, x in sel.items():
        assert x["n"] == 2 and x["successes"] <= sel["oracle"]["successes"]
        assert x["successes"] + sum(x["failure_stages"].values()) == 2  # every scene counts
    for name in ("view_select.md", "view_select.png", "verdicts.npz"):
        assert (out / name).is_file()
    # a rerun (as after kill -9 between cells) loads every cell and recomputes none
    assert vs.main(["--preset", "ci", "--out", str(out)]) == 0
    again = json.loads((out / "view_select.json").read_text())
    assert again["cells_computed"] == 0 and again["results"] == res["results"]
    assert vs.main(["--preset", "ci", "--out", str(out), "--set", "split=train"]) == 2  # bad split: refused
