"""gg.sim.agreement (the trial sets of experiments/sim_agreement.py and sim_divergence.py): its
C-only parts, on 2 test objects, and the two scripts' command lines."""

from __future__ import annotations

import dataclasses
import shlex

import jax
import numpy as np
import pytest

from gg.sim import DEFAULT_GRIPPER, mjcf, scenes, trials
from gg.sim import agreement as sa
from gg.types import GGError
from helpers import load_script  # noqa: E402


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
    assert sa.contact_counts(names, pairs, dist) == {"ground": 2, "finger": 1, "pad": 1, "palm": 1}


# ----------------------------------------------------------------------------- the command line

def _suite_strings():
    """AGREE_ARGS and WARP_AGREE_ARGS of tools/gpu/suite.py, the commands the GPU suite runs."""
    module = load_script("tools/gpu/suite.py", "gpu_suite_for_agreement")
    return module.AGREE_ARGS, module.WARP_AGREE_ARGS


# the scripts' command lines: their presets and configs on gg.sim.agreement's parser
AGREE = load_script("experiments/sim_agreement.py")
DIVERGE = load_script("experiments/sim_divergence.py")


def _parse(argv, cls=None):
    return sa.check(sa.parse_config(cls or sa.Config, AGREE.__doc__, argv, presets=AGREE.PRESETS))


def test_suite_command_lines_keep_their_settings():
    agree, warp = _suite_strings()
    for line, impl in ((agree, "jax"), (warp, "warp"), (agree + " --iterations 20", "jax")):
        script, *argv = shlex.split(line)
        assert script == "experiments/sim_agreement.py"
        cfg = _parse(argv)
        assert (cfg.mjx_impl, cfg.c_perturb, cfg.c_replicas) == (impl, "1e-5,1e-3", 2)
        assert (cfg.n_trials, cfg.objects, cfg.out) == (200, sa.CPU_OBJECTS, "results/sim_agreement_cpu")
        iterations = 20 if "--iterations 20" in line else mjcf.DEFAULT_WORLD.iterations
        assert sa.world_of(cfg) == dataclasses.replace(mjcf.DEFAULT_WORLD, iterations=iterations)
        assert sa.gripper_of(cfg) == DEFAULT_GRIPPER and sa.protocol_of(cfg) == trials.DEFAULT_PROTOCOL


def test_old_sentinel_flags_mean_what_they_meant():
    # The earlier parser: a negative physics / gripper / protocol value kept the default, -1 culls
    # disabled the cull (WorldSpec None), "" kept the cone and pads, max_batch 0 was a whole bucket.
    cfg = _parse(["--timestep", "-1", "--iterations=-1", "--close-time", "-1", "--pad-protrusion", "-1",
                  "--pad-backstop", "-1", "--cone", "", "--pad-spheres=", "--max-batch", "0"])
    assert sa.world_of(cfg) == mjcf.DEFAULT_WORLD and sa.gripper_of(cfg) == DEFAULT_GRIPPER
    assert sa.protocol_of(cfg) == trials.DEFAULT_PROTOCOL and cfg.max_batch is None
    cfg = _parse(["--max-geom-pairs", "-1", "--max-contact-points", "-1"])  # results/sim_agreement_variants "nocull"
    w = sa.world_of(cfg)
    assert w.max_geom_pairs is None and w.max_contact_points is None
    assert dataclasses.replace(w, max_geom_pairs=8, max_contact_points=32) == mjcf.DEFAULT_WORLD
    cfg = _parse(["--timestep", "0.004", "--close-time", "0.8", "--close-ramp", "0.6", "--pad-backstop", "0",
                  "--pad-spheres", "3x2"])
    assert sa.world_of(cfg).timestep == 0.004
    assert (sa.protocol_of(cfg).close_time, sa.protocol_of(cfg).close_ramp) == (0.8, 0.6)
    assert sa.gripper_of(cfg).pad_backstop is False and sa.gripper_of(cfg).pad_spheres == (3, 2)


def test_presets_set_overrides_and_bad_values():
    assert _parse(["--preset", "net"]).grasps == "ggcnn_plus" and _parse(["--preset", "net"]).scenes_per_object == 20
    assert _parse(["--preset", "gpu", "--n-trials", "50"]).n_trials == 50  # an alias wins over the preset
    assert _parse(["--set", "max_geom_pairs=none"]).max_geom_pairs is None
    assert sa.world_of(_parse(["--set", "impratio=10"])).impratio == 10
    with pytest.raises(GGError, match="timestep must be > 0"):
        _parse(["--set", "timestep=-1"])  # the sentinels are the old flags' only; a --set value means itself
    with pytest.raises(GGError, match="mjx_impl"):
        _parse(["--mjx-impl", "cuda"])
    with pytest.raises(GGError, match="iterations must be an int"):
        _parse(["--iterations", "many"])


def test_divergence_config_parses_through_the_same_flags():
    cfg = _parse(["--trials", "22,61", "--grasps", "ggcnn_plus", "--timestep", "-1"], cls=DIVERGE.Config)
    assert (cfg.trials, cfg.grasps, cfg.out) == ("22,61", "ggcnn_plus", "results/sim_divergence_cpu")
    assert sa.world_of(cfg) == mjcf.DEFAULT_WORLD


def test_no_experiment_script_imports_another():
    # Shared experiment logic lives in gg (gg.sim.agreement for these scripts), never in a script.
    import ast
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "experiments"
    scripts = {p.stem for p in folder.glob("*.py")}
    assert {"sim_agreement", "sim_divergence", "sim_pictures"} <= scripts
    bad = []
    for p in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            bad += [f"{p.name} imports {n}" for n in names if n.split(".")[0] in scripts]
    assert not bad, bad
