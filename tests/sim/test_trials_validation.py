"""run_trials refuses bad input with a GGError naming the problem and the fix (issue 23), and the
runners it builds are kept, reused and inspectable."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.sim import Scenes, THESIS_GRIPPER, mjx_runner, objects, trials
from gg.types import GGError
from test_trials import CASES, _box_scenes, _grasps

KEY = jax.random.key(0)


def _run(scenes, grasps, **kw):
    return trials.run_trials(scenes, grasps, KEY, **{"backend": "c", **kw})


def _with(scenes, **fields):
    return dataclasses.replace(scenes, **fields)


@pytest.mark.parametrize("backend", ["c", "mjx", "warp"])  # checked before any model is built or traced
def test_bad_scenes(backend):
    sc = _box_scenes(2)
    with pytest.raises(GGError, match=r"object_index must be integers in \[0, 1\)"):
        _run(_with(sc, object_index=np.array([0, 1])), CASES, backend=backend)
    with pytest.raises(GGError, match="object_index"):
        _run(_with(sc, object_index=np.array([0, -1])), CASES, backend=backend)
    with pytest.raises(GGError, match=r"scenes.position must be finite.*\[1\]"):
        _run(_with(sc, position=np.array([[0, 0, 0.03], [np.nan, 0, 0.03]])), CASES, backend=backend)
    with pytest.raises(GGError, match="scenes.quaternion must be finite"):
        _run(_with(sc, quaternion=np.array([[1.0, 0, 0, 0], [np.inf, 0, 0, 0]])), CASES, backend=backend)
    with pytest.raises(GGError, match="zero quaternion"):
        _run(_with(sc, quaternion=np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]])), CASES, backend=backend)
    with pytest.raises(GGError, match=r"position \(S, 3\)"):
        _run(_with(sc, position=np.zeros((2, 2))), CASES, backend=backend)


@pytest.mark.parametrize("backend", ["c", "mjx", "warp"])
def test_bad_grasps(backend):
    sc = _box_scenes(2)
    with pytest.raises(GGError, match="grasp position contains NaN"):
        _run(sc, CASES._replace(position=np.array([[0, 0, 0.06], [np.nan, 0, 0.06]], np.float32)), backend=backend)
    with pytest.raises(GGError, match="rotation contains NaN"):
        _run(sc, CASES._replace(rotation=np.full((2, 3, 3), np.nan, np.float32)), backend=backend)
    # a 5 m opening is refused, not clipped to the gripper's 0.14 m
    with pytest.raises(GGError, match="beyond the gripper's maximum opening 0.14 m; clip"):
        _run(sc, CASES._replace(width=np.array([0.05, 5.0], np.float32)), backend=backend)
    with pytest.raises(GGError, match=">= 0"):
        _run(sc, CASES._replace(width=np.array([0.05, -0.01], np.float32)), backend=backend)


def test_opening_limit_is_the_gripper_passed():
    sc = _box_scenes(1)
    wide = _grasps([[0.15, 0, 0.06]], [0.2])  # beside the box: an empty close, run fast in C
    with pytest.raises(GGError, match="maximum opening 0.14"):
        _run(sc, wide)
    assert _run(sc, wide, gripper=THESIS_GRIPPER).stage[0] == trials.STAGE_EMPTY_CLOSE  # opens to 0.30 m
    # a width at the limit, and one float32 rounding past it, are runnable
    at = np.float32(trials.DEFAULT_GRIPPER.max_opening)
    _run(sc, _grasps([[0.15, 0, 0.06]], [np.nextafter(at, np.float32(1))]))


@pytest.mark.parametrize("kw, match", [
    ({"backend": "gpu"}, "backend must be one of"),
    ({"backend": None}, "backend must be one of"),
    ({"nthread": 0}, "nthread must be a positive int"),
    ({"nthread": 1.5}, "nthread must be a positive int"),
    ({"max_batch": 0}, "max_batch must be a positive int"),
    ({"max_batch": -3, "backend": "mjx"}, "max_batch must be a positive int"),
    ({"max_batch": True, "backend": "mjx"}, "max_batch must be a positive int"),
    ({"devices": [], "backend": "mjx"}, "devices must be a non-empty sequence"),
    ({"devices": "cpu", "backend": "mjx"}, "devices must be a non-empty sequence"),
    ({"protocol": {"jitter": 0.0}}, "protocol must be a gg.sim Protocol"),
    ({"deterministic": True, "backend": "warp"}, "no deterministic mode"),
])
def test_bad_arguments(kw, match):
    with pytest.raises(GGError, match=match):
        _run(_box_scenes(2), CASES, **kw)


def test_no_trials_gives_empty_results():
    box = objects.make_box((0.025, 0.02, 0.03))
    sc = Scenes([box], np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, int))
    r = _run(sc, _grasps(np.zeros((0, 3)), np.zeros(0)))
    assert all(len(x) == 0 for x in r) and r.com_final.shape == (0, 3)


def test_runners_are_built_once_and_own_their_models():
    a = trials.runner("c")
    assert trials.runner("c") is a and trials.RUNNERS.get("c") is a
    other = trials.runner("c", protocol=dataclasses.replace(trials.DEFAULT_PROTOCOL, close_time=0.5))
    assert other is not a
    box = objects.make_box((0.025, 0.02, 0.03))
    assert a.model(box) is a.model(box) and other.model(box) is not a.model(box)
    assert a.compile_log == []  # MuJoCo C compiles nothing
    assert trials.runner("mjx", deterministic=True) is not trials.runner("mjx")
    assert trials.runner("c", deterministic=True) is a  # C is deterministic anyway: one runner


def test_public_prepare_and_summary_match_run_trials():
    sc = _box_scenes(2)
    r = _run(sc, CASES)
    prep = trials.prepare(CASES, KEY)
    assert prep.controls.shape == (2, int(sum(trials.phase_steps(trials.DEFAULT_PROTOCOL,
                                                                      trials.DEFAULT_WORLD.timestep))), 9)
    c = trials.runner("c")
    records = np.stack([c.records(c.model(sc.objects[0]), trials.initial_qpos(
        c.model(sc.objects[0]), sc.position[i], sc.quaternion[i], prep.pre[i], prep.quat[i], prep.q_open[i])[None],
        prep.controls[i:i + 1])[0] for i in range(2)])
    again = trials.summarize_records(records, np.asarray(sc.position, np.float32), prep.tool)
    for a, b in zip(r, again):
        np.testing.assert_array_equal(a, b)


def test_deterministic_option_is_accepted_by_xla_on_this_platform():
    # the MJX runner compiles with these options; XLA rejects unknown option names at compile time
    f = jax.jit(lambda i: jnp.zeros(3).at[i].add(1.0), compiler_options=mjx_runner.DETERMINISTIC_OPTIONS)
    np.testing.assert_array_equal(f(jnp.array([0, 2, 2])), [1.0, 0.0, 2.0])
    assert trials.runner("mjx", deterministic=True).deterministic


@pytest.mark.slow
def test_deterministic_mjx_runs_and_repeats():
    """A 1-trial MJX run compiled with deterministic=True gives the verdict of the default compile's
    backend-independent expectation (C) and repeats bit for bit (CPU compile: minutes)."""
    sc, g = _box_scenes(1), _grasps([[0, 0, 0.06]], [0.05])
    a = trials.run_trials(sc, g, KEY, backend="mjx", deterministic=True)
    b = trials.run_trials(sc, g, KEY, backend="mjx", deterministic=True)
    assert a.stage[0] == _run(sc, g).stage[0] == trials.STAGE_OK
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
