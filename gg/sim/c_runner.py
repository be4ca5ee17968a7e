"""MuJoCo C trials: `mujoco.rollout`, threaded, one call per object with its own unpadded model.

`CRunner` is built once per (protocol, gripper, world) and owns what it builds: each object's
trial model (`model`), the rollout thread pools and the jitted set-up and summary functions.
Bit for bit repeatable (on one machine and one mujoco build).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from gg.sim import mjcf
from gg.sim import protocol as P
from gg.sim.gripper import GripperSpec
from gg.sim.mjcf import WorldSpec
from gg.sim.types import Scenes
from gg.types import Grasp6D


def rollout_records(mj_model: mujoco.MjModel, qpos0: np.ndarray, controls: np.ndarray, pool,
                    nthread: int) -> np.ndarray:
    """Runs trials of one object in MuJoCo C and returns their records.

    Args:
        mj_model: the object's trial model (gg.sim.mjcf.build_model).
        qpos0: (B, nq) first states. controls: (B, N, 9) control tables (gg.sim.protocol.control_table).
        pool: a `mujoco.rollout.Rollout` of `nthread` threads (one MjData each).

    Returns:
        (B, N, 8) float64 records (see gg.sim.protocol.summarize).
    """
    b, n = controls.shape[:2]
    data = mujoco.MjData(mj_model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((b, mujoco.mj_stateSize(mj_model, spec)))
    for i in range(b):
        mujoco.mj_resetData(mj_model, data)
        data.qpos[:] = qpos0[i]
        data.mocap_pos[0] = controls[i, 0, 2:5]  # overwritten by step 0's controls anyway
        data.mocap_quat[0] = controls[i, 0, 5:9]
        data.ctrl[:] = controls[i, 0, :2]
        mujoco.mj_getState(mj_model, data, states[i], spec)
    cspec = (
        mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    )
    datas = [mujoco.MjData(mj_model) for _ in range(max(1, nthread))]
    state, _ = pool.rollout(
        mj_model, datas, states, controls.astype(np.float64), control_spec=int(cspec), nstep=n
    )
    idx = P.record_index(mj_model) + 1  # FULLPHYSICS starts with time
    return state[:, :, idx]


class CRunner:
    """Grasp trials in MuJoCo C for one (protocol, gripper, world).

    `run(scenes, grasps, key, nthread=None)` gives `TrialResults`; `model(obj)` the object's trial
    model (built once); `prepare_fn` and `summary_fn` are the protocol's set-up and summary,
    jitted once for this runner. `compile_log` lists (what, seconds) of compiles; MuJoCo C compiles
    nothing, so it stays empty (the same attribute as the other runners').
    """

    def __init__(self, protocol: P.Protocol, gripper: GripperSpec, world: WorldSpec):
        self.protocol, self.gripper, self.world = protocol, gripper, world
        self.prepare_fn = P.make_prepare_fn(protocol, gripper, world, controls=True)
        self.summary_fn = P.make_summary_fn(protocol, world)
        self.compile_log: list = []
        self._models: dict = {}
        self._pools: dict = {}

    def model(self, obj) -> mujoco.MjModel:
        """The trial model (gg.sim.mjcf.build_model) of SimObject `obj`, built once per mesh and mass."""
        k = (obj.mesh_hash, obj.mass)
        if k not in self._models:
            self._models[k] = mjcf.build_model(obj, gripper=self.gripper, world=self.world)
        return self._models[k]

    def pool(self, nthread: int | None = None):
        """The `mujoco.rollout.Rollout` of `nthread` threads (default os.cpu_count()), made once."""
        from mujoco import rollout  # pylint: disable=import-outside-toplevel

        nthread = nthread or os.cpu_count() or 1
        if nthread not in self._pools:
            self._pools[nthread] = rollout.Rollout(nthread=nthread)
        return self._pools[nthread], nthread

    def records(self, mj_model: mujoco.MjModel, qpos0: np.ndarray, controls: np.ndarray,
                nthread: int | None = None) -> np.ndarray:
        """(B, N, 8) records of B trials of one object (see `rollout_records`), on `nthread` threads."""
        pool, nthread = self.pool(nthread)
        return rollout_records(mj_model, qpos0, controls, pool, nthread)

    def run(self, scenes: Scenes, grasps: Grasp6D, key, *, nthread: int | None = None) -> P.TrialResults:
        """Grasp i in scene i for every i (inputs as gg.sim.trials.run_trials, already checked)."""
        prep = self.prepare_fn(grasps, key)
        obj_idx = np.asarray(scenes.object_index, np.int64)
        records = np.zeros((len(scenes), prep.controls.shape[1], 8), np.float32)
        for o in sorted(set(obj_idx.tolist())):
            sel = np.nonzero(obj_idx == o)[0]
            m = self.model(scenes.objects[o])
            q0 = P.initial_qpos(m, scenes.position[sel], scenes.quaternion[sel], prep.pre[sel], prep.quat[sel],
                                prep.q_open[sel])
            records[sel] = self.records(m, q0, prep.controls[sel], nthread)
        return self.summary_fn(records, np.asarray(scenes.position, np.float32), prep.tool)

