"""Grasp trials: open, teleport, approach, close, lift, carry to the bin, release, settle.

`run_trials` is the entry point: it checks its inputs and hands them to the runner of the
backend, built once per (backend, protocol, gripper, world) and kept in `RUNNERS`:

- the protocol (control table, summary, stages; the same numbers for every backend):
  gg.sim.protocol, whose names are re-exported here;
- "c": MuJoCo C through `mujoco.rollout` (gg.sim.c_runner.CRunner);
- "mjx": MJX's JAX implementation, batched and sharded over devices (gg.sim.mjx_runner.MjxRunner);
- "warp": MJX's Warp implementation, one compile per object (gg.sim.warp_runner.WarpRunner).

A trial is fully determined by the scene, the grasp and the seed; bit for bit on CPU, not on a
GPU (see run_trials).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np

from gg.sim.c_runner import CRunner
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.sim.mjcf import DEFAULT_WORLD, WorldSpec
from gg.sim.mjx_runner import MjxRunner, piece_bucket
from gg.sim.protocol import (DEFAULT_PROTOCOL, STAGE_BOUNCED_OUT, STAGE_COLLISION_APPROACH, STAGE_EMPTY_CLOSE,
                             STAGE_LOST_TRANSIT, STAGE_NAMES, STAGE_OK, STAGE_SLIPPED_LIFT, STAGE_UNSTABLE, Prepared,
                             Protocol, TrialResults, check_batch, check_trial_inputs, control_table, grasp_frame,
                             initial_qpos, mat_to_quat, phase_steps, record_index, stage_counts, summarize)
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D
from gg.sim.warp_runner import WarpRunner, warp_contacts_per_world

__all__ = [
    "BACKENDS", "DEFAULT_GRIPPER", "DEFAULT_PROTOCOL", "DEFAULT_WORLD", "RUNNERS", "STAGE_BOUNCED_OUT",
    "STAGE_COLLISION_APPROACH", "STAGE_EMPTY_CLOSE", "STAGE_LOST_TRANSIT", "STAGE_NAMES", "STAGE_OK",
    "STAGE_SLIPPED_LIFT", "STAGE_UNSTABLE", "Prepared", "Protocol", "Runners", "TrialResults", "check_backend",
    "compile_log", "control_table", "grasp_frame", "initial_qpos", "mat_to_quat", "phase_steps", "piece_bucket",
    "prepare", "record_index", "run_trials", "runner", "stage_counts", "summarize", "summarize_records",
    "warp_contacts_per_world",
]

BACKENDS = ("mjx", "warp", "c")  # run_trials' backends (see the module docstring)
_RUNNER_TYPES = {"c": CRunner, "mjx": MjxRunner, "warp": WarpRunner}


def check_backend(backend: str, what: str = "backend") -> str:
    """`backend` if it is one of BACKENDS, else a GGError naming `what` (a flag or argument name)."""
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise GGError(f"{what} must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
    return backend


class Runners:
    """The runners `run_trials` has built, one per (backend, protocol, gripper, world, deterministic).

    Each runner owns its models and compiled functions; keeping them here is what lets a second
    `run_trials` call reuse them. `clear()` drops them all (their compiles go with them).
    """

    def __init__(self):
        self._runners: dict = {}

    def get(self, backend: str, *, protocol: Protocol = DEFAULT_PROTOCOL, gripper: GripperSpec = DEFAULT_GRIPPER,
            world: WorldSpec = DEFAULT_WORLD, deterministic: bool = False):
        """The runner (CRunner, MjxRunner or WarpRunner) of `backend` for these constants, built on first use."""
        check_backend(backend)
        k = (backend, protocol, gripper, world, deterministic and backend == "mjx")
        if k not in self._runners:
            kw = {"deterministic": True} if k[-1] else {}
            self._runners[k] = _RUNNER_TYPES[backend](protocol, gripper, world, **kw)
        return self._runners[k]

    def compile_log(self) -> list:
        """(what, seconds) of every compile of every runner, runner by runner in the order they were built."""
        return [e for r in self._runners.values() for e in r.compile_log]

    def clear(self) -> None:
        self._runners.clear()


RUNNERS = Runners()


def runner(backend: str, *, protocol: Protocol = DEFAULT_PROTOCOL, gripper: GripperSpec = DEFAULT_GRIPPER,
           world: WorldSpec = DEFAULT_WORLD, deterministic: bool = False):
    """The runner `run_trials` uses for these arguments (RUNNERS.get): for a benchmark or an experiment
    that needs a backend's models, compiled functions or compile log."""
    return RUNNERS.get(backend, protocol=protocol, gripper=gripper, world=world, deterministic=deterministic)


def compile_log() -> list:
    """(what, seconds) of every MJX and Warp compile `run_trials` has made (RUNNERS.compile_log)."""
    return RUNNERS.compile_log()


def prepare(grasps: Grasp6D, key: jax.Array, *, protocol: Protocol = DEFAULT_PROTOCOL,
            gripper: GripperSpec = DEFAULT_GRIPPER, world: WorldSpec = DEFAULT_WORLD) -> Prepared:
    """The trials' set-up as run_trials makes it (grasp jitter, frames, control tables; gg.sim.protocol.Prepared)."""
    return runner("c", protocol=protocol, gripper=gripper, world=world).prepare_fn(grasps, key)


def summarize_records(records: np.ndarray, com_start: np.ndarray, tool: np.ndarray, *,
                      protocol: Protocol = DEFAULT_PROTOCOL, world: WorldSpec = DEFAULT_WORLD) -> TrialResults:
    """TrialResults of T recorded trials: records (T, N, 8) (see gg.sim.protocol.summarize), com_start
    (T, 3) and tool (T, 3) m, world frame."""
    return runner("c", protocol=protocol, world=world).summary_fn(records, com_start, tool)


def _check_args(backend, protocol, gripper, world, nthread, max_batch, devices, deterministic) -> None:
    check_backend(backend)
    for name, value, cls in (("protocol", protocol, Protocol), ("gripper", gripper, GripperSpec),
                             ("world", world, WorldSpec)):
        if not isinstance(value, cls):
            raise GGError(f"{name} must be a gg.sim {cls.__name__}, got {type(value).__name__}")
    check_batch(nthread, "nthread")
    check_batch(max_batch, "max_batch")
    if devices is not None and (isinstance(devices, (str, bytes)) or not isinstance(devices, Sequence)
                                or not len(devices)):
        raise GGError(f"devices must be a non-empty sequence of jax devices (e.g. jax.devices()[:1]) or None, "
                      f"got {devices!r}")
    if backend == "warp" and devices is not None and len(devices) > 1:
        raise GGError(f"backend='warp' runs on one device, got {len(devices)}; use backend='mjx' to split trials over devices")
    if deterministic and backend == "warp":
        raise GGError("deterministic=True is available for backend='mjx' (and 'c', deterministic anyway); "
                      "MuJoCo Warp's contact counters have no deterministic mode")


def run_trials(
    scenes: Scenes,
    grasps: Grasp6D,
    key: jax.Array,
    *,
    backend: str = "mjx",
    protocol: Protocol = DEFAULT_PROTOCOL,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
    nthread: int | None = None,
    max_batch: int | None = None,
    devices: Sequence | None = None,
    deterministic: bool = False,
) -> TrialResults:
    """Runs grasp i in scene i for every i and returns the verdicts.

    Args:
        scenes: S scenes (gg.sim.Scenes): object indices into scenes.objects, finite poses.
        grasps: Grasp6D with position (S, 3) m (the grasp point on the object surface the gripper
            centre line aims at), rotation (S, 3, 3) (column 2 = approach, column 0 = closing
            axis), width (S,) m in [0, gripper.max_opening]; world frame.
        key: PRNG key; trial i uses fold_in(key, i) (only if protocol.jitter > 0).
        backend: "mjx" (MJX's JAX implementation, batched), "warp" (MJX's Warp implementation,
            batched, one compile per object; needs `mujoco-mjx[warp]`, NVIDIA GPUs; also runs,
            slowly, on CPU) or "c" (MuJoCo C, threaded rollout).
        protocol, gripper, world: trial constants.
        nthread: C backend threads (default os.cpu_count()).
        max_batch: MJX and Warp trials per call (default all of a bucket at once).
        devices: MJX devices to split the trials over (default every device of every
            process: `jax.devices()`); the verdicts do not depend on them. Multi-host: call
            gg.parallel.initialize_distributed() first and pass the same inputs on every
            process; every process gets all results.
        deterministic: MJX only: compile with XLA's deterministic GPU ops
            (gg.sim.mjx_runner.DETERMINISTIC_OPTIONS), so that identical calls repeat on a GPU.

    Returns:
        TrialResults with (S,)-leading arrays. MuJoCo C, and MJX on CPU, repeat bit for bit. On
        a GPU neither MJX implementation does by default: atomic adds (XLA's scatters, MuJoCo
        Warp's contact counters) reorder float sums.

    Raises:
        GGError: bad scenes, grasps (NaN, not a rotation, wider than the gripper opens), batch
            sizes, devices or backend, each named with its fix.
    """
    _check_args(backend, protocol, gripper, world, nthread, max_batch, devices, deterministic)
    check_trial_inputs(scenes, grasps, gripper)
    r = runner(backend, protocol=protocol, gripper=gripper, world=world, deterministic=deterministic)
    if backend == "c":
        return r.run(scenes, grasps, key, nthread=nthread)
    if backend == "warp":
        return r.run(scenes, grasps, key, max_batch=max_batch)
    return r.run(scenes, grasps, key, devices=devices, max_batch=max_batch)
