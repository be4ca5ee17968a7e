"""The golden trials (tests/data/golden_trials.json, 12 MuJoCo C trials on 3 train objects) rerun
bit for bit: the same verdicts and stages, every recorded position equal.

Tolerance 0: MuJoCo C is deterministic on one machine and one mujoco build (the file records the
simulator digest it was made with). On another CPU or mujoco build, rerun
`python tests/data/make_golden_trials.py` only after checking the differences are rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from gg.sim import STAGE_NAMES, golden


@pytest.fixture(scope="module")
def gold():
    return golden.load()


@pytest.fixture(scope="module")
def rerun(gold):
    return golden.rerun(gold)


def test_golden_file_covers_successes_and_failures(gold):
    stages = np.asarray(gold["results"]["stage"])
    assert len(stages) == 12 and len(gold["objects"]) == 3
    assert (stages == 0).any() and len(set(stages.tolist()) - {0}) >= 2  # a success and two kinds of failure
    assert set(stages.tolist()) <= set(range(len(STAGE_NAMES)))


def test_golden_trials_rerun_bit_for_bit(gold, rerun):
    assert golden.compare(gold, rerun) == []
    np.testing.assert_array_equal(rerun["stage"], gold["results"]["stage"])
    np.testing.assert_array_equal(rerun["com_final"], np.asarray(gold["results"]["com_final"], np.float32))


def test_compare_reports_a_changed_position_and_stage(gold, rerun):
    moved = dict(rerun, com_lift=rerun["com_lift"] + np.float32(1e-7))
    assert [m.split(":")[0] for m in golden.compare(gold, moved)] == ["com_lift"]
    assert golden.compare(gold, moved, atol=1e-6) == []
    flipped = dict(rerun, stage=rerun["stage"][::-1].copy())
    assert [m.split(":")[0] for m in golden.compare(gold, flipped)] == ["stage"]
