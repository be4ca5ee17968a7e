"""Speed regressions without timing: a second call of a jitted entry point with the same shapes neither
traces nor compiles anything (issue 24, item 7).

The counter is `jax.log_compiles`: every trace ("Finished tracing ...") and every compile ("Compiling
...") of any jitted function, the entry point's own helpers (input checks, eval_shape) included, is one
log record. Each case first checks that the counter sees the first call's compilations (settings chosen
for this file only, so that no earlier test has compiled them), then that the second call, on other
values of the same shapes, adds none.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg import nets
from gg.nets import postprocess as pp
from gg.nets import train as T
from gg.nets.arch import Arch, Layer

sys.path.insert(0, str(Path(__file__).resolve().parent / "ortho"))
from ortho_scenes import BOX, scene  # noqa: E402

ARCH = nets.SHALLOW  # strides 2, 2: sizes divisible by 4
SIZE = 52  # an image size no other test uses, so that the first call here compiles


def _events(caplog, fn) -> tuple[int, int]:
    """(traces, compiles) that jax logs while fn() runs; fn must block on its results."""
    caplog.clear()
    with jax.log_compiles(True), caplog.at_level(logging.DEBUG):
        jax.block_until_ready(fn())
    msgs = [r.getMessage() for r in caplog.records]
    return sum(m.startswith("Finished tracing") for m in msgs), sum(m.startswith("Compiling ") for m in msgs)


def _assert_second_call_free(caplog, first, second):
    traces1, compiles1 = _events(caplog, first)
    assert compiles1 >= 1, "the counter saw no compilation on the first call: the check would be blind"
    traces2, compiles2 = _events(caplog, second)
    assert (traces2, compiles2) == (0, 0), (
        f"second call with the same shapes traced {traces2} and compiled {compiles2} times: "
        + "; ".join(r.getMessage()[:160] for r in caplog.records))


@pytest.fixture(scope="module")
def model():
    return ARCH, nets.init(jax.random.key(0), ARCH)


def _depths(seed: int, batch: int | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (SIZE, SIZE) if batch is None else (batch, SIZE, SIZE)
    return (0.6 + 0.02 * rng.random(shape)).astype(np.float32)


@pytest.mark.parametrize("batch", [None, 3, 7])  # 7: two concurrent calls of 4 on the CPU
@pytest.mark.parametrize("tta", [False, True])
def test_predict_grasp(model, caplog, batch, tta):
    arch, params = model
    d1, d2 = _depths(1, batch), _depths(2, batch)
    call = lambda d: pp.predict_grasp(arch, params, d, k=2, min_distance=4, tta=tta)  # noqa: E731
    _assert_second_call_free(caplog, lambda: call(d1), lambda: call(d2))


def test_predict_maps_and_find_grasps(model, caplog):
    arch, params = model
    d1, d2 = _depths(3, 2), _depths(4, 2)
    _assert_second_call_free(caplog, lambda: pp.predict_maps(arch, params, d1, sigma_quality=1.5),
                             lambda: pp.predict_maps(arch, params, d2, sigma_quality=1.5))
    m1 = pp.predict_maps(arch, params, d1, sigma_quality=1.5)
    m2 = pp.predict_maps(arch, params, d2, sigma_quality=1.5)
    _assert_second_call_free(caplog, lambda: pp.find_grasps(m1, k=3, min_distance=5),
                             lambda: pp.find_grasps(m2, k=3, min_distance=5))


def test_new_params_of_the_same_arch_reuse_the_compilation(model, caplog):
    arch, params = model
    other = nets.init(jax.random.key(9), arch)
    d = _depths(5)
    _assert_second_call_free(caplog, lambda: pp.predict_grasp(arch, params, d, k=4, min_distance=3),
                             lambda: pp.predict_grasp(arch, other, d, k=4, min_distance=3))


def test_predict_grasp_6dof(caplog):
    from gg.ortho import pipeline as P

    # A one-pixel network (tests/ortho/test_pipeline.py's TOY) keeps the compile small.
    toy = Arch((Layer("conv", 1, 1),), head_kernel=1, name="toy_no_recompile")
    params = {"layers": [{"kernel": -jnp.ones((1, 1, 1, 1)), "bias": jnp.full((1,), 0.5)}],
              "head": {"kernel": jnp.array([1.0, 0, 0, 0]).reshape(1, 1, 1, 4),
                       "bias": jnp.array([-0.3, 1.0, 0.0, 0.2])}}
    d, k, ext = scene(60, (BOX,), size=120)
    d2 = d + np.float32(1e-4)
    call = lambda d, key: P.predict_grasp_6dof(toy, params, d, k, ext, key)  # noqa: E731
    _assert_second_call_free(caplog, lambda: call(d, jax.random.key(0)), lambda: call(d2, jax.random.key(1)))


def test_train_step(caplog):
    tiny = Arch((Layer("conv", 3, 3, 2), Layer("conv_transpose", 3, 3, 2)), name="tiny_no_recompile")
    params = nets.init(jax.random.key(0), tiny)
    opt_state = T.make_optimizer().init(params)
    rng = np.random.default_rng(0)
    x1, x2 = (jnp.asarray(rng.normal(size=(2, 20, 20, 1)), jnp.float32) for _ in range(2))
    targets = nets.GraspMaps(*(jnp.asarray(rng.random((2, 20, 20)), jnp.float32) for _ in range(4)))
    state = {}

    def step(x):
        state["out"] = T.train_step(tiny, params, opt_state, x, targets)
        return state["out"]

    _assert_second_call_free(caplog, lambda: step(x1), lambda: step(x2))
    # The updated params and optimizer state (the next step's inputs) keep their shapes and types too.
    p1, s1, _ = state["out"]
    _assert_second_call_free(caplog, lambda: T.train_step(tiny, p1, s1, x1, targets, lr=2e-3),
                             lambda: T.train_step(tiny, p1, s1, x2, targets, lr=2e-3))


def test_convert_fill_holes(caplog):
    """`gg convert` fills every image: a second image of the same shape, other holes, compiles nothing."""
    from gg.data.convert import fill_holes

    def image(seed):
        d = _depths(seed)[:, : SIZE - 7].copy()  # (52, 45): a shape no other test fills
        d[np.random.default_rng(seed).random(d.shape) < 0.2] = np.nan if seed % 2 else 0.0
        return d

    d1, d2 = image(6), image(7)
    _assert_second_call_free(caplog, lambda: fill_holes(d1), lambda: fill_holes(d2))


@pytest.mark.slow
def test_run_trials_mjx(caplog):
    from gg.sim import Grasp6D, Scenes, objects, trials

    box = objects.make_box((0.021, 0.02, 0.03))  # a size no other test uses: its own compile
    scenes = Scenes([box], np.zeros(2, int), np.tile([0.0, 0.0, 0.03], (2, 1)), np.tile([1.0, 0, 0, 0], (2, 1)),
                    np.arange(2))
    down = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)
    grasps = lambda x: Grasp6D(np.array([[x, 0, 0.06], [0.15, 0, 0.06]], np.float32),  # noqa: E731
                             np.repeat(down[None], 2, 0), np.array([0.05, 0.05], np.float32))
    n = len(trials.compile_log())
    _assert_second_call_free(caplog, lambda: trials.run_trials(scenes, grasps(0.0), jax.random.key(0), backend="mjx"),
                             lambda: trials.run_trials(scenes, grasps(0.005), jax.random.key(1), backend="mjx"))
    assert len(trials.compile_log()) == n + 1  # the runner's own record: one compile for both calls
