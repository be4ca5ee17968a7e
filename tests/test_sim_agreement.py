"""experiments/sim_agreement.py and sim_divergence.py: their C-only parts, on 2 test objects."""

from __future__ import annotations

import dataclasses
import importlib
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from gg.sim import scenes, trials

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "experiments"))  # the scripts import each other as top-level modules
sa = importlib.import_module("sim_agreement")
sd = importlib.import_module("sim_divergence")


@pytest.fixture(scope="module")
def two_scenes():
    cfg = sa.Config(objects="13,8", scenes_per_object=1, n_trials=2)
    sc = scenes.make_scenes(sa.load_test_objects(cfg.objects), 1, jax.random.key(0), world=sa.world_of(cfg))
    return cfg, sc


def test_network_grasps_are_top_down_and_on_their_scenes(two_scenes):
    cfg, sc = two_scenes
    cfg = dataclasses.replace(cfg, grasps="ggcnn_plus")
    ids, g = sa.network_grasps(sc, 2, cfg)
    assert ids.tolist() == [0, 1]  # one top-1 grasp per scene, scene-major
    np.testing.assert_allclose(g.rotation[:, :, 2], [[0, 0, -1]] * 2, atol=1e-5)  # approach straight down
    # the grasp point lies within a few cm of the object it was predicted on, at most its height up
    assert np.all(np.linalg.norm(g.position[:, :2] - sc.position[:, :2], axis=1) < 0.08)
    assert np.all((g.width > 0) & (g.width < 0.2))
    with pytest.raises(SystemExit, match="fewer than --n-trials 3"):
        sa.network_grasps(sc, 3, cfg)


def test_c_noise_floor_without_noise_flips_nothing(two_scenes):
    # sigma 0 reruns the very same trials: MuJoCo C is deterministic, so no verdict may change.
    cfg, sc = two_scenes
    cfg = dataclasses.replace(cfg, c_perturb="0,0.05", c_replicas=2)
    ids, g = sa.top_down_grasps(sc, 2, np.random.default_rng(0), cfg)
    sub = sc.take(ids)
    key = jax.random.key(1)
    c = trials.run_trials(sub, g, key, backend="c", gripper=sa.gripper_of(cfg), world=sa.world_of(cfg))
    flips = sa.c_noise_floor(sub, g, c.success, key, np.random.default_rng(1), cfg, protocol=sa.protocol_of(cfg),
                             gripper=sa.gripper_of(cfg), world=sa.world_of(cfg))
    assert sorted(flips) == [0.0, 0.05]
    assert flips[0.0].tolist() == [0, 0]
    assert flips[0.05].shape == (2,) and flips[0.05].dtype.kind == "i"


def test_contact_counts_by_kind():
    names = ["ground", "palm", "finger_l", "pad_l0", "pad_r1", "piece0", "piece1"]
    pairs = [(0, 5), (0, 6), (5, 3), (4, 6), (2, 5), (1, 6), (2, 3), (0, 5)]
    dist = [-1e-3, -2e-4, -5e-4, 0.0, -1e-5, -3e-3, -1e-3, 2e-3]
    # active (dist < 0) object pairs: ground-piece0, ground-piece1, piece0-pad_l0, finger_l-piece0,
    # palm-piece1; pad_r1-piece1 touches at distance 0 (inactive), finger_l-pad_l0 is not an
    # object pair, and the last ground-piece0 pair is 2 mm apart.
    assert sd.contact_counts(names, pairs, dist) == {"ground": 2, "finger": 1, "pad": 1, "palm": 1}
