"""The simulated-grasp-success heuristic: one batched run_trials per call, attribution, real tiny trials."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.nets import postprocess
from gg.nets.arch import NARROW, Arch, Layer, init
from gg.search.beam import START, SearchConfig, Trainer, beam_search, load_node
from gg.search.net2net import expansion_ops
from gg.search.sim_heuristic import make_sim_score_batch_fn, make_sim_score_fn
from gg.sim import Camera, make_scenes, objects
from gg.types import GGError

# Nadir camera 0.5 m above a 4 cm cube, 96 px (NARROW's strides 3·2·2 divide it):
# fx = 48 / tan(20°) = 131.9 px, so the cube's top (z ≈ 0.46 m from the camera) is ~11 px across.
CAMERA = Camera(distance_m=0.5, height=96, width=96)
FX = 48 / np.tan(np.radians(20))

# A hand-made "network": feature = relu(-10 · (d - mean d)) is positive only on the cube (nearer than the
# mean), quality = that feature (its peak: the top face's centre), cos 2θ = 1, sin 2θ = 0 (θ = 0: closing
# along image columns = world -x), width head = width_px / 150 everywhere.
HAND = Arch((Layer("conv", 1, 1),), head_kernel=1, name="hand")


def hand(width_px, quality_gain=1.0):
    return {"layers": [{"kernel": jnp.full((1, 1, 1, 1), -10.0), "bias": jnp.zeros(1)}],
            "head": {"kernel": jnp.array([quality_gain, 0.0, 0.0, 0.0]).reshape(1, 1, 1, 4),
                     "bias": jnp.array([0.0, 1.0, 0.0, width_px / 150.0])}}


def uniform_params(arch, seed):
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    return jax.tree.map(lambda s: jnp.asarray(rng.uniform(-0.3, 0.3, s.shape), jnp.float32), shapes)


@pytest.fixture(scope="module")
def scenes():
    cube = objects.make_box((0.02, 0.02, 0.02), name="cube")
    return make_scenes([cube], 2, jax.random.key(0), nthread=2)


class FakeTrials:
    """Stands in for run_trials: records each call; success is a fixed function of (scene seed, width)."""

    def __init__(self, verdict):
        self.calls = []
        self.verdict = verdict

    def __call__(self, scenes, grasps, key, *, backend):
        width = np.asarray(grasps.width)
        self.calls.append(types.SimpleNamespace(seed=np.asarray(scenes.seed).copy(), width=width.copy(),
                                                backend=backend, key=key))
        success = np.array([self.verdict(s, w) for s, w in zip(scenes.seed, width)], bool)
        return types.SimpleNamespace(success=success, stage=np.where(success, 0, 1))


def test_one_trial_batch_per_call_and_rates_go_to_the_right_candidates(scenes):
    s0, s1 = (int(s) for s in scenes.seed)
    need = {s0: 0.03, s1: 0.05}  # m: the fake grasp "works" when wider than the scene needs
    fake = FakeTrials(lambda seed, w: w > need[int(seed)])
    fn = make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(1), backend="c", run_trials_fn=fake)
    # widths at the cube top (~0.46 m): 18 px -> 0.063 m (both scenes), 6 px -> 0.021 m (none),
    # 12 px -> 0.042 m (scene s0 only); quality gain 0 gives a flat quality map: no peak, no grasp.
    models = [(HAND, hand(18.0)), (HAND, hand(12.0, quality_gain=0.0)), (HAND, hand(6.0)), (HAND, hand(12.0))]
    scores = fn(models)
    np.testing.assert_array_equal(scores, [1.0, 0.0, 0.0, 0.5])  # the no-grasp candidate counts as 0, not dropped
    (call,) = fake.calls  # ONE run_trials call for all candidates
    assert call.backend == "c"
    # the 3 candidates with grasps × 2 scenes, scenes repeated per candidate, in candidate order
    np.testing.assert_array_equal(call.seed, [s0, s1] * 3)
    # width_m = width_px · z / fx at the top face, z = 0.5 m - 2 cm (the camera aims at the cube's centre)
    widths = np.repeat([18.0, 6.0, 12.0], 2) * (0.5 - 0.02) / FX
    np.testing.assert_allclose(call.width, widths, rtol=0.01)
    # keyed and deterministic; the one-candidate form agrees with the batch
    np.testing.assert_array_equal(fn(models), scores)
    single = make_sim_score_fn(scenes, CAMERA, jax.random.key(1), backend="c", run_trials_fn=fake)
    assert [single(a, p) for a, p in models] == list(scores)
    assert fn([]).shape == (0,)


def test_repeated_architecture_does_not_recompile(scenes):
    fn = make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(0), run_trials_fn=FakeTrials(lambda s, w: True))
    fn([(HAND, hand(10.0))])
    n = postprocess._predict_grasp_jit._cache_size()
    fn([(HAND, hand(14.0)), (HAND, hand(20.0))])
    assert postprocess._predict_grasp_jit._cache_size() == n


def test_depth_noise_is_drawn_once_and_keyed(scenes):
    from gg.sim import DepthNoise

    def widths(key):
        fake = FakeTrials(lambda s, w: True)
        fn = make_sim_score_batch_fn(scenes, CAMERA, key, noise=DepthNoise(gp_sigma_m=0.01), run_trials_fn=fake)
        fn([(HAND, hand(12.0))])
        fn([(HAND, hand(12.0))])
        assert np.array_equal(fake.calls[0].width, fake.calls[1].width)  # the images are fixed
        return fake.calls[0].width

    # the width in metres reads the (noisy) depth at the grasp pixel
    assert np.array_equal(widths(jax.random.key(5)), widths(jax.random.key(5)))
    assert not np.array_equal(widths(jax.random.key(5)), widths(jax.random.key(6)))


def _train_fn(arch, params, opt_state, epochs, key):
    # 'training' nudges every parameter by key-seeded noise (widths then differ node to node)
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    leaves = [x + 0.01 * epochs * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
    return jax.tree.unflatten(tree, leaves), opt_state, []


def test_beam_level_is_one_batched_run(scenes, tmp_path):
    # a pseudo-random verdict of (scene, width), so scores differ from node to node
    fake = FakeTrials(lambda seed, w: int(w * 1e5 + 7 * int(seed)) % 3 == 0)
    fn = make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(2), backend="c", run_trials_fn=fake)
    # depth 1 keeps the test fast (every new architecture compiles predict_grasp once)
    cfg = SearchConfig(k=2, depth=1, epochs=1, lookahead=False, heuristic="sim", seed=0)
    res = beam_search(HAND, hand(12.0), Trainer(_train_fn), tmp_path, config=cfg, score_batch_fn=fn)
    nodes = res.nodes
    level1 = [i for i, n in nodes.items() if n.depth == 1]
    assert level1 == [f"s/{op.code}" for op in expansion_ops(HAND)] == ["s/w0", "s/d0"]
    # the start, then the level's children in ONE run_trials call with all their grasps (2 scenes each)
    assert [len(c.width) for c in fake.calls] == [2, 2 * len(level1)]
    # each node's score is what it gets when simulated alone: rates are attributed to the right node
    single = make_sim_score_fn(scenes, CAMERA, jax.random.key(2), backend="c", run_trials_fn=fake)
    alone = {i: single(nodes[i].arch, load_node(res, i).params) for i in [START] + level1}
    assert {i: nodes[i].score for i in alone} == alone
    assert len(set(alone.values())) > 1  # the check above is not vacuous
    assert res.path == (START, max(level1, key=lambda i: alone[i]))


def test_real_trials_c_backend(scenes):
    # -1: random NARROW nets have low quality maps; the hand-made ones peak on the cube either way
    kw = dict(backend="c", threshold=-1.0)
    fn = make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(3), **kw)
    models = [(HAND, hand(18.0)), (HAND, hand(0.0)), (NARROW, uniform_params(NARROW, 0))]
    scores = fn(models)
    assert scores.shape == (3,) and scores.dtype == np.float64 and np.all((0 <= scores) & (scores <= 1))
    # a 6 cm opening (+2 cm margin) across the 4 cm cube lifts it into the bin; a closed gripper
    # (0 + 2 cm margin) lands its fingertips on the top face
    assert scores[0] == 1.0 and scores[1] == 0.0
    np.testing.assert_array_equal(fn(models), scores)  # same key -> same scores
    single = make_sim_score_fn(scenes, CAMERA, jax.random.key(3), **kw)
    assert [single(a, p) for a, p in models[::-1]] == list(scores[::-1])


def test_validation_objects_are_held_out_train_objects():
    from gg.search.sim_heuristic import validation_objects
    from gg.sim.objects import random_urdfs_paths

    train = random_urdfs_paths("train")
    objs = validation_objects(2)
    # the last two of the sorted train split; no test-split object (folder name ending in 0)
    assert [o.source for o in objs] == train[-2:] and not any(o.name.endswith("0") for o in objs)
    with pytest.raises(GGError, match="validation objects"):
        validation_objects(0)


def test_bad_inputs_are_gg_errors(scenes):
    with pytest.raises(GGError, match="nadir"):
        make_sim_score_batch_fn(scenes, Camera(elevation_deg=60, height=96, width=96), jax.random.key(0))
    with pytest.raises(GGError, match="backend"):
        make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(0), backend="bullet")
    with pytest.raises(GGError, match="k >= 1"):
        make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(0), k=0)
    fn = make_sim_score_batch_fn(scenes, CAMERA, jax.random.key(0), run_trials_fn=FakeTrials(lambda s, w: True))
    with pytest.raises(GGError, match="params have 1 layers"):
        fn([(NARROW, hand(10.0))])


@pytest.mark.slow
def test_cli_search_with_sim_heuristic(scenes, tmp_path, capsys):
    import json

    from gg.nets.checkpoint import save_checkpoint
    from gg.data.h5 import write_dataset
    from gg.search.beam import load_search
    from gg.search.cli import search_main
    from gg.sim import save_scenes

    tiny = Arch((Layer("conv", 2, 3, 2), Layer("conv_transpose", 2, 3, 2)), head_kernel=1, name="tiny")
    depth = np.full((4, 48, 48), 0.6, np.float32)
    depth[:, 20:28, 18:30] = 0.55
    rects = np.tile(np.array([[[18, 21], [30, 21], [30, 27], [18, 27]]], np.float32), (4, 1, 1, 1))
    data = write_dataset(tmp_path / "d.h5", depth, rects, np.ones((4, 1), bool), meta={"source": "test"})
    weights = save_checkpoint(tmp_path / "w.msgpack", arch=tiny, params=uniform_params(tiny, 0))
    save_scenes(str(tmp_path / "val.h5"), scenes)
    argv = ["--weights", str(weights), "--data", str(data), "--out", str(tmp_path / "run"), "--k", "1",
            "--depth", "1", "--epochs", "0", "--no-lookahead", "--heuristic", "sim", "--val-fraction", "0.25",
            "--sim-scenes-file", str(tmp_path / "val.h5"), "--sim-backend", "c"]
    assert search_main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    res = load_search(tmp_path / "run")
    assert res.config.heuristic == "sim" and list(res.nodes) == ["s", "s/w0", "s/d0"]
    assert all(0.0 <= n.score <= 1.0 and "val/iou" in n.metrics for n in res.nodes.values())
    assert summary["best"] == res.path[-1]
    assert json.loads((tmp_path / "run" / "sim_heuristic.json").read_text())["n_scenes"] == 2
    # resuming with other sim settings is refused; the same settings resume
    assert search_main(argv[:-1] + ["mjx"]) == 2
    assert "other sim settings" in capsys.readouterr().err
    assert search_main(argv) == 0
    # training data that shows a validation object is refused
    data2 = write_dataset(tmp_path / "d2.h5", depth, rects, np.ones((4, 1), bool), meta={"source": "test"},
                          object_names=["cube", "", "", ""])
    assert search_main(argv[:2] + ["--data", str(data2), "--out", str(tmp_path / "run2")] + argv[6:]) == 2
    assert "validation objects ['cube']" in capsys.readouterr().err
