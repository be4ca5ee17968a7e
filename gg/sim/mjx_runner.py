"""MJX (JAX implementation) trials: one jitted `jax.vmap` over trials of a `lax.scan` over steps.

The trial axis is split over every local device (and host) with `jax.sharding` (gg.parallel's
1-D "batch" mesh, NamedSharding on the trial axis, the model replicated; batches that do not
divide the device count are padded with copies of the last trial, which are cut from the
result, so verdicts are those of a single-device run). Objects are bucketed by piece count
(`piece_bucket`: 1, 2, 4, 8 slots) and each bucket is one padded model structure
(gg.sim.mjcf.make_object_batch), so a library costs a handful of compiles.

One trial runs all on the device: its control table from the grasp, the scan over `mjx.step`
recording (N, 8) per step, and `summarize`; only verdicts and summaries come back to the host.

`MjxRunner` is built once per (protocol, gripper, world) and owns its padded models, their
device copies, its compiled functions and its compile log. Its models collide with
gg.sim.colliders' mesh colliders: the runner installs them into MJX's collision table
(`colliders.install`, process-wide and reversible) before it traces a trial.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gg import parallel
from gg.sim import colliders, mjcf
from gg.sim import protocol as P
from gg.sim.gripper import GripperSpec
from gg.sim.mjcf import WorldSpec
from gg.sim.types import Scenes
from gg.types import Grasp6D

# XLA options of `deterministic=True`: GPU scatters and reductions without atomics (ignored on CPU,
# which is deterministic anyway)
DETERMINISTIC_OPTIONS = {"xla_gpu_deterministic_ops": True}


def piece_bucket(n_pieces: int) -> int:
    """Piece slots of the padded structure an object of `n_pieces` convex pieces is simulated in."""
    for b in (1, 2, 4, 8):
        if n_pieces <= b:
            return b
    return n_pieces


def mjx_trial(m, d, rec_idx, qpos0, pos, rot, width, com_start, protocol: P.Protocol, gripper: GripperSpec,
              world: WorldSpec, *, warp: bool):
    """(summary dict, OR of the per-step Warp overflow flags, 0 unless `warp`) of one trial of MJX model `m`.

    Builds the trial's control table, scans `mjx.step` over it recording `qpos[rec_idx]`, and
    summarizes; the same for both MJX implementations (JAX, and Warp when `warp`). d: its MJX data.
    qpos0: (nq,) first state. pos (3,), rot (3, 3), width (): the grasp, world frame, m.
    com_start: (3,) object COM before the trial, m.
    """
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    controls = P.control_table(pos, rot, width, protocol=protocol, gripper=gripper, world=world).astype(qpos0.dtype)
    d = d.replace(qpos=qpos0, ctrl=controls[0, :2], mocap_pos=controls[0, None, 2:5], mocap_quat=controls[0, None, 5:9])

    def body(carry, c):
        d, overflow = carry
        d = mjx.step(m, d.replace(ctrl=c[:2], mocap_pos=c[None, 2:5], mocap_quat=c[None, 5:9]))
        if warp:
            overflow = overflow | jnp.max(d._impl.overflow)  # pylint: disable=protected-access
        return (d, overflow), d.qpos[rec_idx]

    (_, overflow), rec = jax.lax.scan(body, (d, jnp.int32(0)), controls)
    tool = P.grasp_frame(pos, rot, protocol)[0]
    return P.summarize(rec.astype(jnp.float32), com_start, tool, protocol=protocol, world=world), overflow


def pad_rows(rows: tuple, pad_to: int | None) -> tuple:
    """`rows` (arrays with one leading trial axis) padded to `pad_to` rows by repeating the last one."""
    t = len(rows[0])
    if pad_to is None or pad_to <= t:
        return rows
    return tuple(np.concatenate([x, np.repeat(x[-1:], pad_to - t, axis=0)]) for x in rows)


def _place(x, sharding: NamedSharding) -> jax.Array:
    """A global array of host value `x` laid out by `sharding` (any number of processes)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def chunked_run(sel: np.ndarray, prep: P.Prepared, max_batch: int | None, run_fn, out: dict, t: int) -> None:
    """run_fn(trial rows, their grasps, pad_to) over `sel` in `max_batch` chunks, written into `out`
    ({field: (t,)-leading array}); chunks of one selection share one padded shape."""
    step = max_batch or len(sel)
    for s in range(0, len(sel), step):
        part = sel[s:s + step]
        res = run_fn(part, Grasp6D(prep.position[part], prep.rotation[part], prep.width[part]),
                     step if len(sel) > step else None)
        for f, x in res.items():
            out.setdefault(f, np.zeros((t,) + x.shape[1:], x.dtype))[part] = x


class MjxRunner:
    """Grasp trials in MJX's JAX implementation for one (protocol, gripper, world).

    `run(scenes, grasps, key, devices=None, max_batch=None)` gives `TrialResults`;
    `object_batch(objects, n_slots)` the padded structure of some objects (built once);
    `results(...)` runs trials on one structure. `compile_log` lists (structure, seconds) of
    each compile (a new structure, device set or batch shape); `deterministic=True` compiles
    with DETERMINISTIC_OPTIONS.
    """

    def __init__(self, protocol: P.Protocol, gripper: GripperSpec, world: WorldSpec, *, deterministic: bool = False):
        self.protocol, self.gripper, self.world = protocol, gripper, world
        self.deterministic = deterministic
        self.prepare_fn = P.make_prepare_fn(protocol, gripper, world, controls=False)
        self.summary_fn = P.make_summary_fn(protocol, world)
        self.compile_log: list = []
        self._batches: dict = {}
        self._fns: dict = {}
        self._placed: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._compiled: set = set()

    def object_batch(self, objects, n_slots: int) -> mjcf.ObjectBatch:
        """gg.sim.mjcf.make_object_batch of `objects` with `n_slots` piece slots, built once per meshes and masses."""
        k = (tuple(o.mesh_hash for o in objects), tuple(o.mass for o in objects), n_slots)
        if k not in self._batches:
            self._batches[k] = mjcf.make_object_batch(objects, gripper=self.gripper, world=self.world, n_slots=n_slots)
        return self._batches[k]

    def _fn(self, batch: mjcf.ObjectBatch, mesh: Mesh):
        """(jitted vmapped trial of `batch`'s structure with its trial axis split over `mesh`, batched leaf ids,
        replicated sharding, row sharding), made once per structure and device set.

        The model leaves (shared and per-object stacked) are replicated on every device; the
        per-trial arrays (object index, first state, grasp, start COM) and the results are split
        along the trial axis, so each device simulates its own rows.
        """
        from mujoco import mjx  # pylint: disable=import-outside-toplevel

        key = (batch.structure, tuple(sorted(batch.batched)), tuple(d.id for d in mesh.devices.flat))
        if key in self._fns:
            return key, self._fns[key]
        protocol, gripper, world = self.protocol, self.gripper, self.world
        rec_idx = jnp.asarray(P.record_index(batch.mj_models[0]))
        leaves, treedef = jax.tree_util.tree_flatten(batch.model)
        batched_ids = tuple(sorted(batch.batched))

        def model_from(shared, stacked, idx):
            out = list(leaves)
            for j, x in zip(batched_ids, stacked):
                out[j] = x[idx]
            for j, x in shared.items():
                out[j] = x
            return jax.tree_util.tree_unflatten(treedef, out)

        def one(shared, stacked, idx, qpos0, pos, rot, width, com_start):
            m = model_from(shared, stacked, idx)
            return mjx_trial(m, mjx.make_data(m), rec_idx, qpos0, pos, rot, width, com_start, protocol, gripper, world,
                             warp=False)[0]

        rep = NamedSharding(mesh, PartitionSpec())
        row = NamedSharding(mesh, PartitionSpec(parallel.AXIS))
        fn = jax.jit(
            jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0, 0, 0)),
            in_shardings=(rep, rep, row, row, row, row, row, row),
            out_shardings=row,
            **({"compiler_options": DETERMINISTIC_OPTIONS} if self.deterministic else {}),
        )
        self._fns[key] = (fn, batched_ids, rep, row)
        return key, self._fns[key]

    def _placed_model(self, batch: mjcf.ObjectBatch, ids, rep: NamedSharding):
        """(shared leaves, stacked leaves) of `batch`, replicated over `rep`'s devices, placed once."""
        per_batch = self._placed.setdefault(batch, {})
        k = tuple(d.id for d in rep.mesh.devices.flat)
        if k not in per_batch:
            leaves = jax.tree_util.tree_flatten(batch.model)[0]
            shared = {i: _place(x, rep) for i, x in enumerate(leaves)
                      if isinstance(x, jax.Array) and i not in batch.batched}
            stacked = tuple(_place(batch.batched[i], rep) for i in ids)
            per_batch[k] = (shared, stacked)
        return per_batch[k]

    def results(self, batch: mjcf.ObjectBatch, obj_local: np.ndarray, qpos0: np.ndarray, grasps: Grasp6D,
                com_start: np.ndarray, *, devices: Sequence | None = None, pad_to: int | None = None) -> dict:
        """Runs trials in MJX on one padded structure, sharded over `devices`.

        Args:
            batch: the padded structure (`object_batch`).
            obj_local: (T,) int, index of each trial's object within `batch`.
            qpos0: (T, nq) first states. grasps: the trials' grasps (after any jitter), world frame.
            com_start: (T, 3) object COM before each trial, m.
            devices: devices to split the trial axis over (default every device of every
                process, gg.parallel.batch_mesh); the answer does not depend on them.
            pad_to: pad the trial axis to at least this many rows (so that chunks of one
                run share one compiled shape); padding rows repeat the last trial and are cut.

        Returns:
            dict of TrialResults fields, (T,)-leading numpy arrays.
        """
        colliders.install()  # before any trace: the models' hull arrays are read by gg's colliders
        mesh = parallel.batch_mesh(devices)
        fn_key, (fn, ids, rep, row) = self._fn(batch, mesh)
        shared, stacked = self._placed_model(batch, ids, rep)
        t = len(obj_local)
        real = jax.dtypes.canonicalize_dtype(np.float64)  # float32, or float64 under jax_enable_x64
        rows = (
            np.asarray(obj_local, np.int32), np.asarray(qpos0, real), *(np.asarray(x, np.float32) for x in grasps),
            np.asarray(com_start, np.float32),
        )
        rows, _ = parallel.pad_batch(pad_rows(rows, pad_to), mesh.devices.size)
        new = (fn_key, len(rows[0])) not in self._compiled
        self._compiled.add((fn_key, len(rows[0])))
        t0 = time.perf_counter()
        out = fn(shared, stacked, *(_place(x, row) for x in rows))
        if jax.process_count() > 1:
            out = multihost_utils.process_allgather(out, tiled=True)
        out = {f: np.asarray(x)[:t] for f, x in jax.block_until_ready(out).items()}
        if new:
            self.compile_log.append((batch.structure, time.perf_counter() - t0))
        return out

    def run(self, scenes: Scenes, grasps: Grasp6D, key, *, devices: Sequence | None = None,
            max_batch: int | None = None) -> P.TrialResults:
        """Grasp i in scene i for every i (inputs as gg.sim.trials.run_trials, already checked)."""
        t = len(scenes)
        prep = self.prepare_fn(grasps, key)
        obj_idx = np.asarray(scenes.object_index, np.int64)
        com_start = np.asarray(scenes.position, np.float32)
        buckets: dict[int, list[int]] = {}
        for o in sorted(set(obj_idx.tolist())):
            buckets.setdefault(piece_bucket(len(scenes.objects[o].pieces)), []).append(o)
        out: dict[str, np.ndarray] = {}
        for slots, objs in sorted(buckets.items()):
            batch = self.object_batch([scenes.objects[o] for o in objs], slots)
            local = {o: j for j, o in enumerate(objs)}

            def run_fn(part, g, pad, batch=batch, local=local):
                q0 = P.initial_qpos(batch.mj_models[0], scenes.position[part], scenes.quaternion[part], prep.pre[part],
                                    prep.quat[part], prep.q_open[part])
                return self.results(batch, np.array([local[o] for o in obj_idx[part]]), q0, g, com_start[part],
                                    devices=devices, pad_to=pad)

            chunked_run(np.nonzero(np.isin(obj_idx, objs))[0], prep, max_batch, run_fn, out, t)
        if not out:  # no trials
            return P.empty_results(self.protocol, self.world)
        return P.TrialResults(**{f: out[f] for f in P.TrialResults._fields})
