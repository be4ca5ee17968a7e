"""The pipeline's `view="quality"` option and `grasp_6dof_views` (every view forced on one scene)."""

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


def test_views_equal_forced_views_and_quality_picks_the_best_usable(batch):
    depth, k, exts = batch
    key = jax.random.key(5)
    every = jax.device_get(predict_grasp_6dof_views_batch(TOY, PARAMS, depth, k, exts, key))
    assert every.position.shape == (3, 3, 3) and every.status.shape == (3, 3)
    for i, name in enumerate(VIEW_NAMES):
        forced = jax.device_get(predict_grasp_6dof_batch(TOY, PARAMS, depth, k, exts, key, view=name))
        np.testing.assert_array_equal(every.status[:, i], forced.status)
        np.testing.assert_array_equal(every.choice[:, i], forced.choice)
        np.testing.assert_allclose(every.position[:, i], forced.position, atol=1e-5)
        np.testing.assert_array_equal(every.view[:, i], i)
    q = jax.device_get(predict_grasp_6dof_batch(TOY, PARAMS, depth, k, exts, key, view="quality"))
    usable = every.status == OK
    for s in range(2):  # the two scenes with a box
        assert usable[s].any()
        scores = np.where(usable[s], every.scores[s, 0], -np.inf)
        np.testing.assert_array_equal(q.scores[s], scores)
        v = int(q.view[s])
        assert usable[s, v] and scores[v] == scores.max()
        np.testing.assert_allclose(q.position[s], every.position[s, v], atol=1e-5)
        np.testing.assert_allclose(q.rotation[s], every.rotation[s, v], atol=1e-5)
        # the quality of a view's taken grasp is its peak at `choice`
        g = every.grasps
        assert scores[v] == pytest.approx(float(g.quality[s, v, every.choice[s, v]]))
    assert int(q.status[2]) not in (OK, NO_GRASP)  # the empty scene keeps its own failure
