"""`select_view_by_quality` and `grasp_6dof_views` (every view forced on one scene)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ortho_scenes import BOX, camera, render

from gg.nets.arch import Arch, Layer
from gg.ortho import (VIEW_NAMES, predict_grasp_6dof_batch, predict_grasp_6dof_views_batch,
                      select_view_by_quality)
from gg.ortho.pipeline import NO_GRASP, OK

SIZE = 200
# the toy network of test_pipeline.py: quality highest where the surface is nearest the virtual camera
TOY = Arch((Layer("conv", 1, 1),), head_kernel=1, name="toy")
PARAMS = {"layers": [{"kernel": -jnp.ones((1, 1, 1, 1)), "bias": jnp.full((1,), 0.5)}],
          "head": {"kernel": jnp.array([1.0, 0, 0, 0]).reshape(1, 1, 1, 4), "bias": jnp.array([-0.3, 1.0, 0.0, 0.2])}}


def test_select_view_by_quality_rule():
    inf = -jnp.inf
    ent = jnp.array([3.0, 1.0, 2.0])
    cases = [  # (quality, usable, view, scores)
        ([0.5, 0.9, 0.7], [True, True, True], 1, [0.5, 0.9, 0.7]),  # highest quality wins
        ([0.5, 0.9, 0.7], [True, False, True], 2, [0.5, inf, 0.7]),  # an unusable view never wins
        ([0.8, 0.8, 0.8], [True, True, True], 2, [0.8, 0.8, 0.8]),  # exact tie: top, then front
        ([0.8, 0.8, 0.1], [True, True, True], 0, [0.8, 0.8, 0.1]),
        ([0.8, 0.9, 0.7], [False, False, False], 0, [inf, inf, inf]),  # none usable: the entropy view
    ]
    for q, u, want, scores in cases:
        v, s = select_view_by_quality(jnp.array(q), jnp.array(u), ent)
        assert int(v) == want, (q, u)
        np.testing.assert_array_equal(np.asarray(s), np.asarray(scores, np.float32))


@pytest.fixture(scope="module")
def batch():
    k, ext30 = camera(30, size=SIZE)
    _, ext60 = camera(60, size=SIZE)
    depth = np.stack([render(k, ext30, SIZE, (BOX,)), render(k, ext60, SIZE, (BOX,)), render(k, ext60, SIZE, ())])
    return depth, k, np.stack([ext30, ext60, ext60])


def test_views_equal_forced_views_and_quality_rule_on_them(batch):
    depth, k, exts = batch
    key = jax.random.key(5)
    every = jax.device_get(predict_grasp_6dof_views_batch(TOY, PARAMS, depth, k, exts, key))
    assert every.grasp.position.shape == (3, 3, 3) and every.status.shape == (3, 3)
    for i, name in enumerate(VIEW_NAMES):
        forced = jax.device_get(predict_grasp_6dof_batch(TOY, PARAMS, depth, k, exts, key, view=name))
        np.testing.assert_array_equal(every.status[:, i], forced.status)
        np.testing.assert_array_equal(every.choice[:, i], forced.choice)
        np.testing.assert_allclose(every.grasp.position[:, i], forced.grasp.position, atol=1e-5)
        np.testing.assert_array_equal(every.view[:, i], i)
    usable = every.status == OK
    for s in range(2):  # the two scenes with a box
        assert usable[s].any()
        v, scores = select_view_by_quality(every.scores[s, 0], usable[s], every.entropy[s, 0])
        v = int(v)
        assert usable[s, v] and scores[v] == np.max(np.asarray(scores))
        # a view's score is the quality of its taken grasp, -inf where it has none
        g = every.grasps
        for i in range(3):
            want = float(g.quality[s, i, every.choice[s, i]]) if usable[s, i] else -np.inf
            assert float(every.scores[s, 0, i]) == pytest.approx(want)
    assert np.all(every.status[2] != OK) and np.all(every.status[2] != NO_GRASP)  # the empty scene's own failure
    assert np.all(np.isneginf(every.scores[2, 0]))
