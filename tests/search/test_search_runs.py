"""experiments/search_runs.py: a real search on a tiny data-engine folder, killed with SIGKILL and
resumed; a state from another dataset, heuristic, setting or code version is refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gg.search.verdict import check_identity, code_version
from gg.types import GGError

ROOT = Path(__file__).resolve().parents[2]
CI_DATA = ROOT / "runs" / "search_ci_data"


def test_identity_is_recorded_then_refused_naming_what_differs(tmp_path):
    ident = {"dataset": {"records": "aa"}, "heuristic": {"name": "iou"}, "settings": {"k": 2},
             "code": "c0"}
    assert check_identity(tmp_path, ident) == ident
    assert check_identity(tmp_path, dict(ident)) == ident  # the same inputs resume
    with pytest.raises(GGError, match=r"another dataset \(dataset: stored"):
        check_identity(tmp_path, {**ident, "dataset": {"records": "bb"}})
    with pytest.raises(GGError, match=r"another code, heuristic \("):
        check_identity(tmp_path, {**ident, "heuristic": {"name": "sim"}, "code": "c1"})
    with pytest.raises(GGError, match="settings"):
        check_identity(tmp_path, {**ident, "settings": {"k": 3}})
    assert json.loads((tmp_path / "identity.json").read_text()) == ident  # refusals never overwrite


def test_a_code_change_resumes_only_when_allowed_and_is_recorded(tmp_path):
    from helpers import load_script

    resume_identity = load_script("experiments/search_runs.py").resume_identity
    ident = {"dataset": {"records": "aa"}, "heuristic": {"name": "iou"}, "settings": {"k": 2}, "code": "c0"}
    check_identity(tmp_path, ident)
    new = {**ident, "code": "c1"}
    with pytest.raises(GGError, match="another code"):
        check_identity(tmp_path, resume_identity(tmp_path, new, False))
    with pytest.raises(GGError, match="another code, dataset"):  # the override covers the code alone
        check_identity(tmp_path, resume_identity(tmp_path, {**new, "dataset": {"records": "bb"}}, True))
    assert json.loads((tmp_path / "identity.json").read_text()) == ident
    stored = check_identity(tmp_path, resume_identity(tmp_path, new, True))
    assert stored == {**new, "code_history": ["c0"]}
    assert check_identity(tmp_path, resume_identity(tmp_path, new, False)) == stored  # later resumes: no flag
    with pytest.raises(GGError, match="another code"):  # back to the old code: refused again
        check_identity(tmp_path, resume_identity(tmp_path, ident, False))


def test_code_version_ignores_docstrings_and_names_missing_modules():
    assert code_version(["gg.search.beam"]) == code_version(["gg.search.beam"])
    assert code_version(["gg.search.beam"]) != code_version(["gg.search.net2net"])
    with pytest.raises(GGError, match="no module"):
        code_version(["gg.search.no_such_module"])


@pytest.fixture(scope="module")
def ci_data():
    """The ci data-engine folder (4 objects, 96 px; made once, resumable)."""
    from gg.sim.datagen import EngineConfig, run_engine

    cfg = EngineConfig(objects=4, scenes_per_object=1, candidates=8, block=2, image_size=96, fov_y_deg=60.0)
    run_engine(cfg, CI_DATA, progress=False, log=lambda m: None)
    return CI_DATA


def _cmd(out, *extra):
    return [sys.executable, str(ROOT / "experiments" / "search_runs.py"), "--preset", "ci", "--variant", "ci_tiny",
            "--data", str(CI_DATA), "--out", str(out), *extra]


def _nodes(folder):
    try:
        return json.loads((folder / "index.json").read_text())["nodes"]
    except (OSError, json.JSONDecodeError, KeyError):
        return []


@pytest.mark.slow
def test_search_killed_with_sigkill_resumes_and_refuses_other_settings(ci_data, tmp_path):
    folder = tmp_path / "ci_tiny"
    # 1. start, and SIGKILL at a random point after the start node and one child are stored (mid-node:
    # compiling or training the next child, or writing it)
    proc = subprocess.Popen(_cmd(tmp_path), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 1200  # generous: a contended 2-core machine compiles each arch slowly
        while len([n for n in _nodes(folder) if n["score"] is not None]) < 2 and proc.poll() is None:
            assert time.monotonic() < deadline, "the search stored no child in time"
            time.sleep(0.05)
        wait = float(np.random.default_rng().uniform(0.0, 1.5))  # a node takes several seconds here
        t0 = time.monotonic()
        while time.monotonic() - t0 < wait and proc.poll() is None:
            time.sleep(0.01)
        assert proc.poll() is None, f"finished or crashed within {wait:.2f} s: " + proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    before = {n["id"]: n for n in _nodes(folder)}
    assert "s" in before and len(before) >= 2
    assert not json.loads((folder / "index.json").read_text())["meta"].get("done")
    mtimes = {i: (folder / n["file"]).stat().st_mtime_ns for i, n in before.items()}
    # 2. the same command resumes: the stored nodes are loaded, not retrained
    done = subprocess.run(_cmd(tmp_path), cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-2000:]
    idx = json.loads((folder / "index.json").read_text())
    after = {n["id"]: n for n in idx["nodes"]}
    assert idx["meta"]["done"] and idx["meta"]["path"][0] == "s" and len(idx["meta"]["path"]) == 2
    # tiny has one conv layer: children w0 and d0, then the chosen one retrained 1 epoch
    assert {"s/w0", "s/d0"} <= set(after) and idx["meta"]["path"][1].endswith("/r1")
    for i, n in before.items():
        if n["score"] is not None:
            assert after[i] == n and (folder / n["file"]).stat().st_mtime_ns == mtimes[i], i
    sessions = json.loads((folder / "wall.json").read_text())["sessions"]
    assert sessions[-1]["finished"] and sessions[-1]["nodes_scored"] == len(after) - len(
        [n for n in before.values() if n["score"] is not None])
    assert np.isfinite([n["score"] for n in after.values()]).all()
    assert (folder / "tree.png").stat().st_size > 1000 and (folder / "tree.json").is_file()
    # 3. another setting on the same folder is refused, naming it
    bad = subprocess.run(_cmd(tmp_path, "--set", "epochs=2"), cwd=ROOT, capture_output=True, text=True,
                         timeout=1800)
    assert bad.returncode == 2
    assert "another settings" in bad.stderr and '"epochs": 2' in bad.stderr, bad.stderr[-1000:]


def test_against_control_pairs_each_model_with_the_control_per_camera():
    from helpers import load_script

    sr = load_script("experiments/search_runs.py")
    objects = np.repeat(np.arange(4), 5)
    ctrl = [1, 0, 1, 0, 1] * 4
    better = [1, 1, 1, 1, 1] * 4  # +2 of every object's 5 scenes: +40 points, on every object alike
    cells = {"ggcnn_control/1.5": {"per_scene": ctrl}, "found/1.5": {"per_scene": better},
             "found/0.5": {"per_scene": better}}  # no control at 0.5 m: nothing to compare
    got = sr.against_control(cells, objects, sr.Config())
    assert list(got) == ["found/1.5"]
    d = got["found/1.5"]
    assert d["diff"] == pytest.approx(0.4)
    assert d["objects95"] == pytest.approx([0.4, 0.4])  # every object the same difference
    assert d["paired95"][0] < 0.4 < d["paired95"][1]
