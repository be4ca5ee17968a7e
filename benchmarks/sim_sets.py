"""The trial sets shared by the simulator benchmarks (not a benchmark): an object by name, its
resting scenes with a top-down grasp each, and the world flags that change the simulation."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import numpy as np

from gg.sim import Grasp6D, Scenes, agreement, mjcf, objects, scenes


def sim_object(spec: str):
    """The object named by `spec`: "box" (5 × 4 × 6 cm) or "test:<i>" (the i-th test-split object)."""
    if spec == "box":
        return objects.make_box((0.025, 0.02, 0.03))
    if spec.startswith("test:"):
        return objects.load_objects("test", indices=[int(spec[5:])])[0]
    raise SystemExit(f"--object must be box or test:<i>, got {spec}")


def top_down_grasps(sc: Scenes, rng) -> Grasp6D:
    """A top-down grasp at each scene's centre of mass (x, y), at the surface (downward ray); the
    scenes may hold several objects (one model each)."""
    models = {}
    pos, rot, width = [], [], []
    for i in range(len(sc)):
        xy = sc.position[i, :2]
        z = agreement.surface_height(sc, i, xy, models)
        rot.append(agreement.top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2)))
        pos.append([xy[0], xy[1], z])
        width.append(0.08)
    return Grasp6D(np.array(pos, np.float32), np.array(rot, np.float32), np.array(width, np.float32))


def top_down_set(obj, n_scenes: int = 8, world: mjcf.WorldSpec = mjcf.DEFAULT_WORLD) -> tuple[Scenes, Grasp6D]:
    """`n_scenes` resting scenes of `obj` (key 0) with a top-down grasp each (rng 0): every benchmark's trial set."""
    sc = scenes.make_scenes([obj], n_scenes, jax.random.key(0), world=world)
    return sc, top_down_grasps(sc, np.random.default_rng(0))


def mixed_set(n_objects: int = 100) -> tuple[Scenes, Grasp6D]:
    """The headline's stored test scenes (`results/headline/scenes.npz`: 100 test objects × 10
    resting poses) of `n_objects` objects (evenly spaced), with a top-down grasp each: a batch that
    mixes objects, as the data engine's and the headline's batches do."""
    from gg.sim.datagen import spaced_indices, stored_scenes  # pylint: disable=import-outside-toplevel

    objs = objects.load_objects("test", indices=spaced_indices(100, len(objects.random_urdfs_paths("test"))))
    sc = stored_scenes(Path("results/headline"), objs, 10, jax.random.fold_in(jax.random.key(0), 1000))
    keep = np.asarray(spaced_indices(n_objects, len(objs)))
    sc = sc.take(np.flatnonzero(np.isin(np.asarray(sc.object_index), keep)))
    return sc, top_down_grasps(sc, np.random.default_rng(0))


def tile(sc: Scenes, g: Grasp6D, n: int):
    """The first n of (scenes, grasps) repeated cyclically."""
    idx = np.arange(n) % len(sc)
    return sc.take(idx), Grasp6D(g.position[idx], g.rotation[idx], g.width[idx])


WORLD_FLAGS = ("iterations", "ls_iterations", "solver", "max_contact_points", "cone")  # WorldSpec fields set by flags


def add_world_args(p: argparse.ArgumentParser) -> None:
    """The WORLD_FLAGS options (0 or empty keeps the WorldSpec default)."""
    p.add_argument("--iterations", type=int, default=0, help="solver iterations; 0 keeps the WorldSpec default")
    p.add_argument("--ls-iterations", type=int, default=0, help="line-search iterations; 0 keeps the WorldSpec default")
    p.add_argument("--solver", default="", help="Newton | CG; empty keeps the WorldSpec default")
    p.add_argument("--max-contact-points", type=int, default=0, help="MJX contact cap; 0 keeps the WorldSpec default")
    p.add_argument("--cone", default="", help="elliptic | pyramidal; empty keeps the WorldSpec default")


def world_from_args(a, world: mjcf.WorldSpec = mjcf.DEFAULT_WORLD) -> mjcf.WorldSpec:
    """`world` with the WORLD_FLAGS that `a` (parsed add_world_args options) sets."""
    for field in WORLD_FLAGS:
        if value := getattr(a, field):
            world = dataclasses.replace(world, **{field: value})
    return world
