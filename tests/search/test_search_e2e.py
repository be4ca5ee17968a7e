"""A tiny real search: gg.nets.train on a synthetic HDF5 dataset, through the CLI entry point."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.nets.checkpoint import save_checkpoint
from gg.data.h5 import write_dataset
from gg.nets.arch import Arch, Layer, init
from gg.search.beam import START, load_search
from gg.search.cli import search_main
from gg.search.report import search_table

TINY = Arch((Layer("conv", 4, 5, 2), Layer("conv_transpose", 4, 5, 2)), head_kernel=1, name="tiny")
SIZE = 48


def _boxes(rng, n):
    """n depth images (m): a 0.6 m table with one 0.05 m box, one grasp rectangle across it."""
    depth = np.full((n, SIZE, SIZE), 0.6, np.float32)
    rects = np.zeros((n, 1, 4, 2), np.float32)
    for i in range(n):
        r, c = rng.integers(16, 32, size=2)
        h, w = rng.integers(3, 6), rng.integers(6, 12)
        depth[i, r - h:r + h, c - w:c + w] = 0.55
        rects[i, 0] = [[r - h - 4, c - 3], [r + h + 4, c - 3], [r + h + 4, c + 3], [r - h - 4, c + 3]]
    return depth, rects, np.ones((n, 1), bool)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("search")
    data = write_dataset(d / "boxes.h5", *_boxes(np.random.default_rng(0), 8), meta={"source": "synthetic boxes"})
    rng = np.random.default_rng(1)
    shapes = jax.eval_shape(lambda: init(jax.random.key(0), TINY))
    params = jax.tree.map(lambda s: jnp.asarray(rng.uniform(-0.3, 0.3, s.shape), jnp.float32), shapes)
    weights = save_checkpoint(d / "tiny.msgpack", arch=TINY, params=params)
    return d, data, weights


@pytest.mark.slow
def test_tiny_search_end_to_end_and_resume(files, capsys):
    d, data, weights = files
    argv = ["--weights", str(weights), "--data", str(data), "--out", str(d / "run"), "--k", "2", "--depth", "2",
            "--epochs", "1", "--no-lookahead", "--heuristic", "loss", "--val-fraction", "0.25", "--seed", "5"]
    assert search_main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    res = load_search(d / "run")
    nodes = res.nodes
    # tree: start; level 1 = widen/deepen of the conv layer; level 2 = the children of both
    assert [i for i in nodes if nodes[i].depth == 1] == ["s/w0", "s/d0"]
    assert len(nodes) == 1 + 2 + 2 + 4  # s/w0 has one conv layer, s/d0 two
    assert all(np.isfinite(n.score) and "val/iou" in n.metrics for n in nodes.values())
    assert all(n.score == -n.metrics["val/loss"] for n in nodes.values())
    # the chosen path ends on the best leaf, by score
    leaves = [i for i in nodes if nodes[i].depth == 2]
    assert res.path[-1] == max(leaves, key=lambda i: nodes[i].score) == summary["best"]
    assert res.path[0] == START and nodes[res.path[-1]].parent == res.path[1]
    assert (d / "run" / "report.md").read_text().count("★") == 3 * 2  # path rows in both tables
    assert (d / "run" / "search.png").stat().st_size > 1000
    assert "| `s/w0` |" in search_table(res)
    # rerunning the finished search loads everything and trains nothing: same tree, same output
    before = (d / "run" / "index.json").read_text()
    assert search_main(argv) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == summary
    after = json.loads((d / "run" / "index.json").read_text())
    assert after["nodes"] == json.loads(before)["nodes"]


def test_cli_bad_input_is_one_line_error(files, capsys):
    d, data, weights = files
    assert search_main(["--data", str(d / "missing.h5"), "--out", str(d / "x"), "--weights", str(weights)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gg search: error:") and "missing.h5" in err and "\n" not in err
