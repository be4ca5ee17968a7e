"""MJX Warp-implementation trials (`mujoco-mjx[warp]`; written for NVIDIA GPUs, also runs on CPU).

The same jitted vmap of `gg.sim.mjx_runner.mjx_trial` as the JAX implementation, over one
object's own (unpadded, as for MuJoCo C) model per compile, on the default device, with MuJoCo
Warp's own collision detection (not gg.sim.colliders, so WorldSpec's MJX contact culls do not
apply). Its contact buffers are sized by `warp_contacts_per_world`, and a run in which a step
overflowed them raises.

`WarpRunner` is built once per (protocol, gripper, world) and owns its models, its compiled
functions and its compile log.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from gg.sim import colliders
from gg.sim import protocol as P
from gg.sim.c_runner import CRunner
from gg.sim.gripper import GripperSpec
from gg.sim.mjcf import WorldSpec
from gg.sim.mjx_runner import chunked_run, mjx_trial, pad_rows
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D

# MuJoCo Warp overflow bits that mean lost contacts or constraints (mujoco_warp OverflowType:
# NEFC, NJMAX_NNZ, BROADPHASE, NARROWPHASE, CCD, NVMAX, EPA_HORIZON); the solver's iteration
# caps (ITERATIONS, LS_ITERATIONS) are the protocol's settings, not overflows.
WARP_LOST = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 3) | (1 << 4) | (1 << 7) | (1 << 8)


def warp_contacts_per_world(n_pieces: int, world: WorldSpec) -> int:
    """Contact buffer of one Warp world: world.warp_contacts, else 8 per object piece (ground,
    bin) and 32 for the fingers (a held box in MuJoCo C has 8 pad-sphere and up to 8 finger-box
    contacts; this is twice that)."""
    return world.warp_contacts or 32 + 8 * n_pieces


def _warp_version() -> str:
    from importlib import metadata  # pylint: disable=import-outside-toplevel

    req = [r for r in metadata.requires("mujoco-mjx") or [] if r.startswith("warp-lang")]
    return req[0].split(";")[0].removeprefix("warp-lang") if req else "as mujoco-mjx requires"


class WarpRunner:
    """Grasp trials in MJX's Warp implementation for one (protocol, gripper, world).

    `run(scenes, grasps, key, max_batch=None)` gives `TrialResults`; `results(obj, ...)` runs
    trials of one object. `compile_log` lists (("warp", object name), seconds) of each compile.
    """

    def __init__(self, protocol: P.Protocol, gripper: GripperSpec, world: WorldSpec):
        self.protocol, self.gripper, self.world = protocol, gripper, world
        self.prepare_fn = P.make_prepare_fn(protocol, gripper, world, controls=False)
        self.compile_log: list = []
        self._c = CRunner(protocol, gripper, world)  # the objects' own MuJoCo C models
        self._fns: dict = {}
        self._compiled: set = set()

    def _fn(self, obj):
        """The jitted vmapped trial of one object (its own model, shared by every trial), made once."""
        from mujoco import mjx  # pylint: disable=import-outside-toplevel

        k = (obj.mesh_hash, obj.mass)
        if k in self._fns:
            return self._fns[k]
        protocol, gripper, world = self.protocol, self.gripper, self.world
        mjm = self._c.model(obj)
        try:
            m = colliders.mjx_put_model(mjm, impl="warp")
        except GGError:
            raise
        except Exception as e:  # MJX raises a bare error when warp-lang is missing or has another version
            raise GGError(
                "backend='warp' needs MJX's Warp implementation: pip install 'mujoco-mjx[warp]' "
                f"(warp-lang {_warp_version()}); MJX said: {e}"
            ) from e
        m = m.tree_replace({"opt._impl.warn_overflow": WARP_LOST})
        per_world = warp_contacts_per_world(len(obj.pieces), world)
        rec_idx = jnp.asarray(P.record_index(mjm))

        def fn(qpos0, pos, rot, width, com_start):
            # constraint rows: 3 per elliptic condim-3 contact, and 16 for the weld and the finger limits
            d0 = mjx.make_data(mjm, impl="warp", naconmax=per_world * len(qpos0), njmax=3 * per_world + 16)

            def one(q, p, r, w, c):
                return mjx_trial(m, d0, rec_idx, q, p, r, w, c, protocol, gripper, world, warp=True)

            return jax.vmap(one)(qpos0, pos, rot, width, com_start)

        self._fns[k] = jax.jit(fn)
        return self._fns[k]

    def results(self, obj, qpos0: np.ndarray, grasps: Grasp6D, com_start: np.ndarray, *,
                pad_to: int | None = None) -> dict:
        """Runs trials of one object in MJX's Warp implementation on the default device.

        Args:
            obj: the SimObject of every trial.
            qpos0: (T, nq) first states of the object's own model. grasps: the trials' grasps
                (after any jitter), world frame. com_start: (T, 3) object COM before each trial, m.
            pad_to: pad the trial axis to at least this many rows (one compiled shape for every
                chunk of a run); padding rows repeat the last trial and are cut.

        Returns:
            dict of TrialResults fields, (T,)-leading numpy arrays.
        """
        fn = self._fn(obj)
        t = len(qpos0)
        rows = pad_rows(tuple(np.asarray(x, np.float32) for x in (qpos0, *grasps, com_start)), pad_to)
        t0 = time.perf_counter()
        new = ((obj.mesh_hash, obj.mass), len(rows[0])) not in self._compiled
        self._compiled.add(((obj.mesh_hash, obj.mass), len(rows[0])))
        out, overflow = fn(*(jnp.asarray(x) for x in rows))
        lost = np.asarray(overflow)[:t] & WARP_LOST
        if lost.any():
            raise GGError(
                f"MuJoCo Warp dropped contacts or constraints (overflow bits {int(np.bitwise_or.reduce(lost)):#x}) "
                f"in {int(np.count_nonzero(lost))} of {len(lost)} trials of {obj.name}: its buffer of "
                f"{warp_contacts_per_world(len(obj.pieces), self.world)} contacts per world was too small; "
                "raise WorldSpec(warp_contacts=...)"
            )
        out = {f: np.asarray(x)[:t] for f, x in jax.block_until_ready(out).items()}
        if new:
            self.compile_log.append((("warp", obj.name), time.perf_counter() - t0))
        return out

    def run(self, scenes: Scenes, grasps: Grasp6D, key, *, max_batch: int | None = None) -> P.TrialResults:
        """Grasp i in scene i for every i (inputs as gg.sim.trials.run_trials, already checked)."""
        t = len(scenes)
        prep = self.prepare_fn(grasps, key)
        obj_idx = np.asarray(scenes.object_index, np.int64)
        com_start = np.asarray(scenes.position, np.float32)
        out: dict[str, np.ndarray] = {}
        for o in sorted(set(obj_idx.tolist())):
            obj = scenes.objects[o]
            m = self._c.model(obj)

            def run_fn(part, g, pad, obj=obj, m=m):
                q0 = P.initial_qpos(m, scenes.position[part], scenes.quaternion[part], prep.pre[part], prep.quat[part],
                                    prep.q_open[part])
                return self.results(obj, q0, g, com_start[part], pad_to=pad)

            chunked_run(np.nonzero(obj_idx == o)[0], prep, max_batch, run_fn, out, t)
        if not out:  # no trials
            return P.empty_results(self.protocol, self.world)
        return P.TrialResults(**{f: out[f] for f in P.TrialResults._fields})
