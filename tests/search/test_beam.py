"""Beam search with fake trainers: tree structure, trace-back, resume (kill -9 included), determinism,
batched scoring."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.nets.arch import Arch, Layer, init
from gg.search.beam import START, SearchConfig, Trainer, beam_search, load_node, load_search
from gg.search.net2net import child_arch, expansion_ops
from gg.types import GGError

TINY = Arch((Layer("conv", 2, 3, 2), Layer("conv_transpose", 2, 3, 2)), head_kernel=1, name="tiny")


def _params(arch, seed=0):
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    return jax.tree.map(lambda s: jnp.asarray(rng.uniform(-0.3, 0.3, s.shape), jnp.float32), shapes)


class FakeTrainer:
    """'Training' adds key-seeded noise; the 'IoU' is a pseudo-random function of the params."""

    def __init__(self, fail_after=None, delay=0.0):
        self.calls = []
        self.fail_after = fail_after
        self.delay = delay  # seconds per call: a subprocess search lasts long enough to be killed mid-node

    def train_fn(self, arch, params, opt_state, epochs, key):
        if self.fail_after is not None and len(self.calls) >= self.fail_after:
            raise KeyboardInterrupt("killed")
        time.sleep(self.delay)
        self.calls.append(epochs)
        rng = np.random.default_rng(np.asarray(jax.random.key_data(key)))
        params = jax.tree.map(lambda x: x + 0.01 * epochs * rng.normal(size=x.shape).astype(np.float32), params)
        return params, opt_state, [{"epoch": e + 1, "train/loss": 1.0 / (e + 1)} for e in range(epochs)]

    @staticmethod
    def eval_fn(arch, params):
        total = sum(float(np.abs(np.asarray(x)).sum()) for x in jax.tree.leaves(params))
        return {"val/iou": (total * 1000.0) % 1.0, "val/loss": total}

    def trainer(self):
        return Trainer(self.train_fn, self.eval_fn)


def _tree(result):
    return {i: (n.parent, n.op, n.arch, n.score, n.depth) for i, n in result.nodes.items()}


CFG = SearchConfig(k=2, depth=2, epochs=1, retrain=3, lookahead=False, expand_transpose=True, seed=3)


@pytest.fixture(scope="module")
def no_lookahead(tmp_path_factory):
    fake = FakeTrainer()
    return beam_search(TINY, _params(TINY), fake.trainer(), tmp_path_factory.mktemp("nl"), config=CFG), fake


def test_beam_tree_structure(no_lookahead):
    res, fake = no_lookahead
    nodes = res.nodes
    level1 = [i for i, n in nodes.items() if n.depth == 1 and n.kind == "child"]
    assert level1 == [f"s/{op.code}" for op in expansion_ops(TINY, transpose=True)]  # w0 d0 w1 d1
    (beam1, beam2), = res.levels
    assert len(beam1) == len(beam2) == 2
    # the beam is the top k of each level, best first
    assert list(beam1) == sorted(level1, key=lambda i: -nodes[i].score)[:2]
    level2 = [i for i, n in nodes.items() if n.depth == 2 and n.kind == "child"]
    assert {nodes[i].parent for i in level2} == set(beam1)
    assert list(beam2) == sorted(level2, key=lambda i: -nodes[i].score)[:2]
    for i in level1 + level2:  # every child is its parent's arch under its operator
        assert nodes[i].arch == child_arch(nodes[nodes[i].parent].arch, nodes[i].op)
        assert nodes[i].epochs == 1 and nodes[i].history[0]["epoch"] == 1
    # chosen path: start, then the best last-level leaf's ancestry, each retrained for 3 epochs
    leaf = beam2[0]
    assert res.path == (START, f"{nodes[leaf].parent}/r3", f"{leaf}/r3")
    assert nodes[res.path[-1]].kind == "retrain" and nodes[res.path[-1]].arch == nodes[leaf].arch
    assert len(fake.calls) == len(level1) + len(level2) + 2
    # params on disk fit their arch, and load_search reads the same tree back
    ck = load_node(res, leaf)
    assert ck.arch == nodes[leaf].arch
    assert _tree(load_search(res.out_dir)) == _tree(res) and load_search(res.out_dir).path == res.path


def test_same_seed_same_tree_other_seed_other_tree(tmp_path, no_lookahead):
    res, _ = no_lookahead
    again = beam_search(TINY, _params(TINY), FakeTrainer().trainer(), tmp_path / "a", config=CFG)
    assert _tree(again) == _tree(res) and again.path == res.path
    other = beam_search(TINY, _params(TINY), FakeTrainer().trainer(), tmp_path / "b",
                        config=SearchConfig(**{**CFG.__dict__, "seed": 4}))
    assert [n.score for n in other.nodes.values()] != [n.score for n in res.nodes.values()]


@pytest.mark.parametrize("lookahead", [False, True])
def test_killed_search_resumes_without_recomputing(tmp_path, lookahead):
    cfg = SearchConfig(k=2, depth=3, epochs=1, retrain=2, lookahead=lookahead, seed=1)
    full_fake = FakeTrainer()
    full = beam_search(TINY, _params(TINY), full_fake.trainer(), tmp_path / "full", config=cfg)
    n_calls = len(full_fake.calls)
    killed = FakeTrainer(fail_after=n_calls // 2)
    with pytest.raises(KeyboardInterrupt):
        beam_search(TINY, _params(TINY), killed.trainer(), tmp_path / "cut", config=cfg)
    partial = load_search(tmp_path / "cut")
    assert partial.path == () and 1 < len(partial.nodes) < len(full.nodes)
    resumed_fake = FakeTrainer()
    resumed = beam_search(TINY, _params(TINY), resumed_fake.trainer(), tmp_path / "cut", config=cfg)
    assert len(killed.calls) + len(resumed_fake.calls) == n_calls  # nothing trained twice
    assert _tree(resumed) == _tree(full) and resumed.path == full.path
    for i in full.path:
        a, b = load_node(full, i).params, load_node(resumed, i).params
        assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    with pytest.raises(GGError, match="other settings"):
        beam_search(TINY, _params(TINY), FakeTrainer().trainer(), tmp_path / "cut",
                    config=SearchConfig(**{**cfg.__dict__, "k": 3}))


def test_kill_9_mid_search_resumes_to_the_same_bits(tmp_path):
    # A search in a subprocess, killed by a real SIGKILL at a random point after its first node was
    # stored (mid-node, mid-checkpoint or mid-index write), then resumed: the same tree, path and
    # params bit for bit as an uninterrupted run, and no stored node trained again.
    cfg = SearchConfig(k=2, depth=3, epochs=1, retrain=2, lookahead=True, seed=1)
    full_fake = FakeTrainer()
    full = beam_search(TINY, _params(TINY), full_fake.trainer(), tmp_path / "full", config=cfg)
    n_calls, delay = len(full_fake.calls), 0.05
    out = tmp_path / "killed"
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
              "from test_beam import FakeTrainer, SearchConfig, TINY, _params, beam_search\n"
              f"beam_search(TINY, _params(TINY), FakeTrainer(delay={delay}).trainer(), {str(out)!r}, "
              f"config=SearchConfig(**{cfg.__dict__!r}))\n")
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "JAX_PLATFORMS": "cpu"},
                            stderr=subprocess.PIPE)
    try:
        t0 = time.monotonic()
        while not (out / "index.json").is_file() and proc.poll() is None and time.monotonic() - t0 < 120:
            time.sleep(0.01)
        time.sleep(float(np.random.default_rng().uniform(0, 0.6 * n_calls * delay)))
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]  # not finished, not crashed
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    stored = [n for n in json.loads((out / "index.json").read_text())["nodes"] if n["score"] is not None]
    resumed_fake = FakeTrainer()
    resumed = beam_search(TINY, _params(TINY), resumed_fake.trainer(), out, config=cfg)
    assert len(resumed_fake.calls) == n_calls - (len(stored) - 1)  # only the unstored nodes (not s) trained
    assert _tree(resumed) == _tree(full) and resumed.path == full.path and resumed.levels == full.levels
    for i in full.nodes:
        if full.nodes[i].file:
            a, b = load_node(full, i).params, load_node(resumed, i).params
            assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))), i


def test_lookahead_follows_the_best_leaf_and_ends_on_the_best_child(tmp_path):
    cfg = SearchConfig(k=3, depth=3, epochs=1, retrain=0, lookahead=True, expand_transpose=True, seed=0)
    fake = FakeTrainer()
    res = beam_search(TINY, _params(TINY), fake.trainer(), tmp_path, config=cfg)
    nodes = res.nodes
    assert len(res.path) == 4 and [len(r) for r in res.levels] == [3, 2, 1]
    for r, levels in enumerate(res.levels):
        root, chosen = res.path[r], res.path[r + 1]
        assert nodes[chosen].parent == root
        best_leaf = levels[-1][0]
        assert best_leaf == chosen or best_leaf.startswith(chosen + "/")  # chosen is on the best leaf's path
    # Last round (one level): the best child of the current model, by score.
    last_root = res.path[-2]
    kids = [i for i, n in nodes.items() if n.parent == last_root]
    assert res.path[-1] == max(kids, key=lambda i: nodes[i].score)
    # With retrain = 0 a round's root is a node of the previous round: its children are reused.
    assert len(fake.calls) == len(nodes) - 1


def _original_final_traceback(ranked_children):
    """docs/original_code.md §5.3: the thesis's `run()` at d = 1. nodes = [root] + top-k children,
    the loop starts at the root's index 0 and parents_idx[0] = -1 sends it to nodes[-1]."""
    nodes = [START] + list(ranked_children)
    parents_idx = [-1] + [0] * len(ranked_children)
    best_parent_idx = 0
    while parents_idx[best_parent_idx] != 0:
        best_parent_idx = parents_idx[best_parent_idx]
    return nodes[best_parent_idx]


def test_original_traceback_bug_returns_kth_child_ours_the_best(tmp_path):
    cfg = SearchConfig(k=3, depth=1, epochs=1, lookahead=True, expand_transpose=True, seed=2)
    res = beam_search(TINY, _params(TINY), FakeTrainer().trainer(), tmp_path, config=cfg)
    (beam,), = res.levels
    scores = [res.nodes[i].score for i in beam]
    assert scores == sorted(scores, reverse=True) and scores[0] > scores[-1]
    assert _original_final_traceback(beam) == beam[-1] != beam[0]  # the bug, reproduced
    assert res.path[-1] == beam[0] and res.nodes[beam[0]].score == max(scores)


def test_score_batch_fn_gets_each_level_in_one_call(tmp_path):
    calls = []

    def score_batch_fn(models):
        calls.append(len(models))
        return [float(sum(l.features ** 2 for l in a.layers)) + 0.001 * n for n, (a, _) in enumerate(models)]

    cfg = SearchConfig(k=2, depth=2, epochs=1, lookahead=False, heuristic="custom", seed=0)
    res = beam_search(TINY, _params(TINY), Trainer(FakeTrainer().train_fn), tmp_path, config=cfg,
                      score_batch_fn=score_batch_fn)
    n_children = len(expansion_ops(TINY))
    assert calls[0] == 1 and calls[1] == n_children  # start, then level 1 as one batch
    assert len(calls) == 3 and calls[2] == len(res.nodes) - 1 - n_children
    # the widest model wins under this heuristic
    assert res.nodes[res.path[-1]].arch.layers[0].features == 8


def test_bad_settings_are_gg_errors(tmp_path):
    t = FakeTrainer().trainer()
    with pytest.raises(GGError, match="k >= 1"):
        beam_search(TINY, _params(TINY), t, tmp_path, config=SearchConfig(k=0))
    with pytest.raises(GGError, match="score_fn"):
        beam_search(TINY, _params(TINY), t, tmp_path, config=SearchConfig(heuristic="custom"))
    with pytest.raises(GGError, match="optimizer"):
        beam_search(TINY, _params(TINY), t, tmp_path, config=SearchConfig(opt_state="map"))
    with pytest.raises(GGError, match="params have 1 layers"):
        beam_search(TINY, _params(Arch((Layer("conv", 3, 3, 2),))), t, tmp_path / "x")


def test_opt_state_map_hands_children_their_parents_mapped_state(tmp_path):
    import optax

    opt = optax.rmsprop(1e-3)
    fake, seen = FakeTrainer(), []

    def train_fn(arch, params, opt_state, epochs, key):
        seen.append(opt_state is not None)
        if opt_state is None:
            opt_state = opt.init(params)
        else:  # the mapped state has the child's shapes
            assert [x.shape for x in jax.tree.leaves(opt_state[0].nu)] == [x.shape for x in jax.tree.leaves(params)]
        params, _, hist = fake.train_fn(arch, params, None, epochs, key)
        nu = jax.tree.map(lambda x: jnp.full(x.shape, 0.5, x.dtype), params)
        return params, (opt_state[0]._replace(nu=nu),) + tuple(opt_state[1:]), hist

    cfg = SearchConfig(k=1, depth=2, epochs=1, retrain=1, lookahead=False, opt_state="map", seed=0)
    res = beam_search(TINY, _params(TINY), Trainer(train_fn, fake.eval_fn, opt), tmp_path, config=cfg)
    # start has no state -> level-1 children fresh; level-2 children and the retrainings continue a state
    n1 = len(expansion_ops(TINY))
    assert seen[:n1] == [False] * n1 and all(seen[n1:])
    ck = load_node(res, res.path[-1], optimizer=opt)
    assert float(jax.tree.leaves(ck.opt_state[0].nu)[0].mean()) == 0.5  # stored and restored
