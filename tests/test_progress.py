"""Progress bars of `gg train` and `gg search`: on stderr, only on a terminal, never in the JSON lines."""

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gg import cli
from gg.data.h5 import write_dataset
from gg.search.cli import search_main
from helpers import box_images

REPO = Path(__file__).resolve().parents[1]


class _Tty(io.StringIO):
    """A stderr that says it is a terminal, so that tqdm draws into it."""

    def isatty(self):
        return True


def _call(monkeypatch, fn, argv, *, tty: bool):
    out, err = io.StringIO(), (_Tty() if tty else io.StringIO())
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    rc = fn([str(a) for a in argv])
    monkeypatch.undo()
    return rc, out.getvalue(), err.getvalue()


def _json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines()]  # every stdout line is JSON


def _without(lines: list[dict], key: str) -> list[dict]:
    return [{k: v for k, v in d.items() if k != key} for d in lines]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("progress") / "d.h5"
    return write_dataset(path, *box_images(np.random.default_rng(2), 13), meta={"source": "test"})


def test_train_bar_on_a_terminal_only_and_json_unchanged(monkeypatch, tmp_path, data):
    args = ["train", "--data", data, "--arch", "shallow", "--epochs", 2]
    rc, out_bar, err_bar = _call(monkeypatch, cli.main, [*args, "--out", tmp_path / "a"], tty=True)
    assert rc == 0, err_bar
    # 13 images, val 0.2 -> 10 training images, batch 4 -> 2 steps an epoch
    assert "epoch 1/2" in err_bar and "epoch 2/2" in err_bar and "0/2 [" in err_bar and "step/s" in err_bar
    rc, out_quiet, err_quiet = _call(monkeypatch, cli.main, [*args, "--out", tmp_path / "b", "--no-progress"],
                                     tty=True)
    assert rc == 0 and err_quiet == ""
    rc, out_pipe, err_pipe = _call(monkeypatch, cli.main, [*args, "--out", tmp_path / "c"], tty=False)
    assert rc == 0 and err_pipe == ""  # not a terminal: no bar
    a, b, c = (_json_lines(o) for o in (out_bar, out_quiet, out_pipe))
    assert [d["epoch"] for d in a] == [1, 2, 2] and "val/iou" in a[0]
    assert _without(a, "out") == _without(b, "out") == _without(c, "out")


def test_search_bar_shows_nodes_depth_and_best_and_json_unchanged(monkeypatch, tmp_path, data):
    args = ["--start", "shallow", "--data", data, "--k", "1", "--depth", "1", "--epochs", "0",
            "--heuristic", "loss", "--no-lookahead"]
    rc, out_bar, err_bar = _call(monkeypatch, search_main, [*args, "--out", tmp_path / "a"], tty=True)
    assert rc == 0, err_bar
    lines = _json_lines(out_bar)
    nodes = [d for d in lines if "node" in d]
    best = max(d["score"] for d in nodes)
    # shallow has 2 conv layers, each widened or deepened: 4 children, plus the start node
    assert len(nodes) == 5 and f"{len(nodes)}node" in err_bar
    assert "depth=1" in err_bar and f"best={best:.4g}" in err_bar
    rc, out_quiet, err_quiet = _call(monkeypatch, search_main, [*args, "--out", tmp_path / "b", "--no-progress"],
                                     tty=True)
    assert rc == 0 and err_quiet == ""
    assert _without(_json_lines(out_quiet), "out") == _without(lines, "out")
    # a rerun of the finished search starts its bar at the nodes already done, with their best
    rc, out_again, err_again = _call(monkeypatch, search_main, [*args, "--out", tmp_path / "a"], tty=True)
    assert rc == 0 and f"{len(nodes)}node" in err_again and f"best={best:.4g}" in err_again
    assert _json_lines(out_again) == lines[-1:]


def test_train_piped_subprocess_gets_json_only(tmp_path, data):
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-m", "gg.cli", "train", "--data", str(data), "--arch", "shallow",
                        "--epochs", "1", "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert [d["epoch"] for d in _json_lines(r.stdout)] == [1, 1]
    assert "\r" not in r.stderr and "step" not in r.stderr
