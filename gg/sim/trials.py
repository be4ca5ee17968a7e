"""Grasp trials: open, teleport, approach, close, lift, carry to the bin, release, settle.

Protocol (one trial, fully determined by the scene, the grasp and the seed; bit for bit on CPU,
not on a GPU: see run_trials):

1. The object is at its stored scene pose, at rest. The gripper is teleported to the
   pre-grasp pose, `approach_distance` (10 cm) back along the approach from the grasp pose,
   with the fingers open to width + `width_margin` (capped at the gripper's maximum).
2. Approach (`approach_time`): the mocap target moves along the approach to the grasp pose.
   The grasp pose puts the tool point (centre of the fingertip ends) `depth` (2 cm) past the
   grasp surface point along the approach, so 2 cm of the 5 cm pads overlap the object
   beyond the surface point; the pads then close around the part of the object the
   network pointed at. The gripper centre line passes through the grasp point (thesis).
3. Close (`close_time`): the finger servo targets ramp to `close_target` (past closed), so
   each finger squeezes with up to the grip force limit.
4. Lift `lift_height` (20 cm) straight up, then carry (`carry_time`) to above the bin centre
   at `carry_height`, keeping the orientation, on a smoothstep profile.
5. Release (fingers to fully open) and settle.
Success: the object's centre of mass ends strictly inside the bin's walls (|x - bx|, |y - by|
< bin_half) below the wall tops (the thesis's stated definition, not its 1.7 m radius).

Timing: 0.3 + 0.8 + 0.3 + 0.7 + 0.15 + 0.45 = 2.7 s = 1350 steps of 2 ms (the MJX prototype's
6 s trial of 3000 steps was the main cost). The close and the step make MJX and MuJoCo C agree
more often: with a 0.3 s close at 4 ms (550 steps) the two engines gave the same verdict on 86.5-92 %
of 200 trials, with this protocol on 90-98 % (gg.sim.mjcf's docstring,
experiments/sim_agreement.py). A 0.8 s close is also nearer a real parallel gripper's speed
(14 cm in about a second). Trials record, per step, the object's centre of mass, the
finger opening and the gripper position; `summarize` turns that into the verdict and stage
with the same code for both backends:

- STAGE_OK: success.
- STAGE_EMPTY_CLOSE: nothing was held -- the fingers closed to < `empty_gap` (nothing between
  them), or through the close and the lift the object neither rose nor moved sideways by
  `untouched_tol` (the fingers were stopped by something else, typically the table or the
  object's top face; pressing it down does not count as holding it) -- and the object did not
  move more than `approach_tol` during the approach.
- STAGE_COLLISION_APPROACH: the same empty close, but the approach had pushed the object
  more than `approach_tol` (the gripper knocked it away).
- STAGE_SLIPPED_LIFT: something was held but the object rose less than half the lift.
- STAGE_LOST_TRANSIT: lifted, but at the end of the carry the object was more than
  `transit_radius` from the tool point (dropped or swung out).
- STAGE_BOUNCED_OUT: carried to the bin but the centre of mass did not end inside it.
- STAGE_UNSTABLE: the simulation diverged (a non-finite position in the record); a failure
  of the simulator, not of the grasp, counted apart so that it is never read as one.

Backends. "mjx": one jitted `jax.vmap` over trials of a `lax.scan` over steps, its trial axis
split over every local device (and host) with `jax.sharding` (gg.parallel's 1-D "batch" mesh,
NamedSharding on the trial axis, the model replicated; batches that do not divide the device
count are padded with copies of the last trial, which are cut from the result, so verdicts
are those of a single-device run; issue 7); objects are bucketed by piece count (1, 2, 4,
8 slots) and each bucket is one padded model structure (gg.sim.mjcf.make_object_batch), so a library costs a
handful of compiles; compiled functions are cached per structure. "warp": the same jitted vmap
over MJX's Warp implementation (`mujoco-mjx[warp]`, written for NVIDIA GPUs, also runs on CPU),
one object's own model per compile, on the default device, with MuJoCo Warp's collision
detection (not gg.sim.colliders, so WorldSpec's MJX contact culls do not apply). "c": MuJoCo C through
`mujoco.rollout` (threaded, one call per object with its own unpadded model). Both backends
use the same `control_table` and `summarize`; the MJX trial runs them on the device, inside its
jitted function, so that only verdicts and summaries cross to the host.
"""

from __future__ import annotations

import dataclasses
import os
import time
import weakref
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gg import parallel
from gg.sim import colliders, mjcf
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.sim.mjcf import DEFAULT_WORLD, WorldSpec
from gg.sim.types import Grasp, Scenes
from gg.types import GGError

STAGE_OK = 0
STAGE_COLLISION_APPROACH = 1
STAGE_EMPTY_CLOSE = 2
STAGE_SLIPPED_LIFT = 3
STAGE_LOST_TRANSIT = 4
STAGE_BOUNCED_OUT = 5
STAGE_UNSTABLE = 6
STAGE_NAMES = ("ok", "collision_approach", "empty_close", "slipped_lift", "lost_transit", "bounced_out", "unstable")
BACKENDS = ("mjx", "warp", "c")  # run_trials' backends (see the module docstring)


def check_backend(backend: str, what: str = "backend") -> str:
    """`backend` if it is one of BACKENDS, else a GGError naming `what` (a flag or argument name)."""
    if backend not in BACKENDS:
        raise GGError(f"{what} must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
    return backend


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Trial protocol constants (metres, seconds); see the module docstring."""

    approach_distance: float = 0.10
    depth: float = 0.02
    width_margin: float = 0.02
    approach_time: float = 0.3
    close_time: float = 0.8
    lift_time: float = 0.3
    carry_time: float = 0.7
    release_time: float = 0.15
    settle_time: float = 0.45
    lift_height: float = 0.20
    carry_height: float = 0.45
    close_target: float = -0.02
    close_ramp: float = 0.6  # fraction of close_time over which the finger targets ramp
    empty_gap: float = 0.003
    approach_tol: float = 0.03
    untouched_tol: float = 0.01
    transit_radius: float = 0.15
    jitter: float = 0.0  # m, std of a seed-driven grasp position jitter (0: none)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_PROTOCOL = Protocol()


def phase_steps(protocol: Protocol, timestep: float) -> tuple[int, ...]:
    """Step counts of (approach, close, lift, carry, release, settle)."""
    times = (
        protocol.approach_time, protocol.close_time, protocol.lift_time,
        protocol.carry_time, protocol.release_time, protocol.settle_time,
    )
    return tuple(max(1, int(round(t / timestep))) for t in times)


class TrialResults(NamedTuple):
    """Per-trial verdicts and trajectory summary, world frame, metres.

    success: (T,) bool. stage: (T,) int, STAGE_* (STAGE_OK iff success).
    com_start, com_approach, com_close, com_lift, com_carry, com_final: (T, 3) object centre
        of mass at the start and at the end of approach, close, lift, carry and the trial.
    max_approach_displacement: (T,) largest |com - com_start| during the approach.
    finger_gap: (T,) finger joint opening at the end of the close (between the finger boxes' inner
        faces; the pad spheres stand GripperSpec.pad_protrusion proud of each), m.
    """

    success: np.ndarray
    stage: np.ndarray
    com_start: np.ndarray
    com_approach: np.ndarray
    com_close: np.ndarray
    com_lift: np.ndarray
    com_carry: np.ndarray
    com_final: np.ndarray
    max_approach_displacement: np.ndarray
    finger_gap: np.ndarray


# ----------------------------------------------------------------------------------------
# Controls (one trial; jnp so that both backends use the very same numbers).


def mat_to_quat(r: jax.Array) -> jax.Array:
    """(3, 3) rotation matrix -> (4,) unit quaternion (w, x, y, z)."""
    t = jnp.trace(r)
    cands = jnp.stack([
        jnp.array([1.0 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
        jnp.array([r[2, 1] - r[1, 2], 1.0 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
        jnp.array([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1.0 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]),
        jnp.array([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1.0 - r[0, 0] - r[1, 1] + r[2, 2]]),
    ])
    diag = jnp.array([t, r[0, 0], r[1, 1], r[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def _smooth(s):
    s = jnp.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def grasp_frame(position, rotation, protocol: Protocol):
    """(grasp tool point (3,), pre-grasp tool point (3,), quaternion (4,)) of one grasp."""
    approach = rotation[:, 2]
    tool = position + protocol.depth * approach
    pre = tool - protocol.approach_distance * approach
    return tool, pre, mat_to_quat(rotation)


def control_table(
    position: jax.Array,
    rotation: jax.Array,
    width: jax.Array,
    *,
    protocol: Protocol,
    gripper: GripperSpec,
    world: WorldSpec,
) -> jax.Array:
    """Per-step controls of one trial.

    Args:
        position: (3,) grasp point, m, world. rotation: (3, 3), columns closing / y / approach.
        width: () opening to grasp with, m.

    Returns:
        (N, 9) float32: finger_l target, finger_r target (m), mocap position (3, m),
        mocap quaternion (4, wxyz), for steps 0..N-1 (applied before each step).
    """
    n = phase_steps(protocol, world.timestep)
    ends = np.cumsum(n)
    total = int(ends[-1])
    k = jnp.arange(total, dtype=jnp.float32) + 1.0
    tool, pre, quat = grasp_frame(position, rotation, protocol)
    q_open = jnp.minimum(0.5 * width + 0.5 * protocol.width_margin, gripper.max_finger_q)

    s_app = _smooth(k / n[0])
    s_close = jnp.clip((k - ends[0]) / (protocol.close_ramp * n[1]), 0.0, 1.0)
    s_lift = _smooth((k - ends[1]) / n[2])
    s_carry = _smooth((k - ends[2]) / n[3])
    released = k > ends[3]

    lifted = tool + jnp.array([0.0, 0.0, protocol.lift_height])
    above_bin = jnp.array([world.bin_center[0], world.bin_center[1], jnp.maximum(protocol.carry_height, lifted[2])])
    pos = pre[None] + s_app[:, None] * (tool - pre)[None]
    pos = pos + s_lift[:, None] * (lifted - tool)[None]
    pos = pos + s_carry[:, None] * (above_bin - lifted)[None]

    finger = q_open + s_close * (protocol.close_target - q_open)
    finger = jnp.where(released, gripper.max_finger_q, finger)
    quats = jnp.broadcast_to(quat, (total, 4))
    return jnp.concatenate([finger[:, None], finger[:, None], pos, quats], axis=1).astype(jnp.float32)


def initial_qpos(
    mj_model: mujoco.MjModel, obj_pos: np.ndarray, obj_quat: np.ndarray, pre: np.ndarray, quat: np.ndarray,
    q_open: np.ndarray,
) -> np.ndarray:
    """qpos of a trial's first state: object at its scene pose, gripper teleported.

    Args:
        obj_pos: (..., 3) m and obj_quat (..., 4) wxyz, the object's scene pose, world frame.
        pre: (..., 3) m and quat (..., 4), the pre-grasp gripper pose. q_open: (...) m, finger opening.

    Returns:
        (..., nq) qpos, one row per leading index.
    """
    lead = np.shape(q_open)
    q = np.tile(mj_model.qpos0, lead + (1,))
    ga = mj_model.joint("gripper").qposadr[0]
    oa = mj_model.joint("object").qposadr[0]
    q[..., ga:ga + 3], q[..., ga + 3:ga + 7] = pre, quat
    q[..., mj_model.joint("finger_l").qposadr[0]] = q_open
    q[..., mj_model.joint("finger_r").qposadr[0]] = q_open
    q[..., oa:oa + 3], q[..., oa + 3:oa + 7] = obj_pos, obj_quat
    return q


def _record_index(mj_model: mujoco.MjModel) -> np.ndarray:
    """qpos indices recorded per step: object position (3), fingers (2), gripper position (3)."""
    oa = mj_model.joint("object").qposadr[0]
    ga = mj_model.joint("gripper").qposadr[0]
    return np.array(
        [oa, oa + 1, oa + 2, mj_model.joint("finger_l").qposadr[0], mj_model.joint("finger_r").qposadr[0],
         ga, ga + 1, ga + 2]
    )


def summarize(record: jax.Array, com_start: jax.Array, tool: jax.Array, *, protocol: Protocol, world: WorldSpec):
    """Verdict and trajectory summary of one trial from its per-step record.

    Args:
        record: (N, 8): object COM (3), finger_l, finger_r, gripper position (3) after each step.
        com_start: (3,) object COM before the trial.
        tool: (3,) grasp tool point (the gripper position at the end of the approach).

    Returns:
        dict of TrialResults fields for one trial.
    """
    n = phase_steps(protocol, world.timestep)
    ends = np.cumsum(n) - 1
    com = record[:, :3]
    gap = record[:, 3] + record[:, 4]
    at = lambda i: com[int(ends[i])]  # noqa: E731
    max_disp = jnp.max(jnp.linalg.norm(com[: n[0]] - com_start, axis=1))
    final = com[-1]
    bx, by = world.bin_center
    success = (
        (jnp.abs(final[0] - bx) < world.bin_half)
        & (jnp.abs(final[1] - by) < world.bin_half)
        & (final[2] < world.wall_height)
    )
    gap_close = gap[int(ends[1])]
    moved = com[: int(ends[2]) + 1] - com_start  # through the end of the lift
    untouched = (jnp.max(jnp.linalg.norm(moved[:, :2], axis=1)) < protocol.untouched_tol) & \
        (jnp.max(moved[:, 2]) < protocol.untouched_tol)
    empty = (gap_close < protocol.empty_gap) | untouched
    rise = at(2)[2] - at(1)[2]
    slipped = rise < 0.5 * protocol.lift_height
    grip_pos = record[int(ends[3]), 5:8]
    lost = jnp.linalg.norm(at(3) - grip_pos) > protocol.transit_radius
    diverged = ~jnp.all(jnp.isfinite(record))
    success = success & ~diverged
    stage = jnp.where(
        diverged, STAGE_UNSTABLE, jnp.where(
        success, STAGE_OK,
        jnp.where(
            empty, jnp.where(max_disp > protocol.approach_tol, STAGE_COLLISION_APPROACH, STAGE_EMPTY_CLOSE),
            jnp.where(slipped, STAGE_SLIPPED_LIFT, jnp.where(lost, STAGE_LOST_TRANSIT, STAGE_BOUNCED_OUT)),
        )),
    )
    return dict(
        success=success, stage=stage.astype(jnp.int32), com_start=com_start, com_approach=at(0),
        com_close=at(1), com_lift=at(2), com_carry=at(3), com_final=final,
        max_approach_displacement=max_disp, finger_gap=gap_close,
    )


# ----------------------------------------------------------------------------------------
# Trial set-up shared by the backends.


class _Prepared(NamedTuple):
    position: np.ndarray  # (T, 3) float32, the grasp points after any jitter
    rotation: np.ndarray  # (T, 3, 3)
    width: np.ndarray  # (T,)
    controls: np.ndarray | None  # (T, N, 9) float32 (None: left to the MJX trial function)
    tool: np.ndarray  # (T, 3)
    pre: np.ndarray  # (T, 3)
    quat: np.ndarray  # (T, 4)
    q_open: np.ndarray  # (T,)


def _prepare(grasps: Grasp, key, protocol, gripper, world, *, controls: bool = True) -> _Prepared:
    pos = np.asarray(grasps.position, np.float32)
    rot = np.asarray(grasps.rotation, np.float32)
    width = np.asarray(grasps.width, np.float32)
    if protocol.jitter > 0:
        pos = pos + np.asarray(jax.vmap(lambda i: protocol.jitter * jax.random.normal(jax.random.fold_in(key, i), (3,)))(jnp.arange(len(pos))))
    table, tool, pre, quat = _control_fn(protocol, gripper, world, controls)(pos, rot, width)
    q_open = np.minimum(0.5 * width + 0.5 * protocol.width_margin, gripper.max_finger_q)
    table = np.asarray(table) if controls else None
    return _Prepared(pos, rot, width, table, np.asarray(tool), np.asarray(pre), np.asarray(quat), q_open)


_CONTROL_FNS: dict = {}


def _control_fn(protocol, gripper, world, with_table: bool):
    k = (protocol, gripper, world, with_table)
    if k not in _CONTROL_FNS:

        def one(p, r, w):
            tool, pre, quat = grasp_frame(p, r, protocol)
            c = control_table(p, r, w, protocol=protocol, gripper=gripper, world=world) if with_table else None
            return c, tool, pre, quat

        _CONTROL_FNS[k] = jax.jit(jax.vmap(one))
    return _CONTROL_FNS[k]


_SUMMARY_FNS: dict = {}


def _summarize_batch(record, com_start, tool, protocol, world) -> TrialResults:
    k = (protocol, world)
    if k not in _SUMMARY_FNS:
        _SUMMARY_FNS[k] = jax.jit(jax.vmap(lambda r, c, t: summarize(r, c, t, protocol=protocol, world=world)))
    out = _SUMMARY_FNS[k](jnp.asarray(record, jnp.float32), jnp.asarray(com_start, jnp.float32), jnp.asarray(tool, jnp.float32))
    return TrialResults(**{f: np.asarray(out[f]) for f in TrialResults._fields})


def _check_inputs(scenes: Scenes, grasps: Grasp):
    t = len(scenes)
    pos, rot, width = (np.asarray(x) for x in grasps)
    if pos.shape != (t, 3) or rot.shape != (t, 3, 3) or width.shape != (t,):
        raise GGError(
            f"grasps must be position (T,3), rotation (T,3,3), width (T,) with T = len(scenes) = {t}; "
            f"got {pos.shape}, {rot.shape}, {width.shape}"
        )
    for name, x in (("position", pos), ("rotation", rot), ("width", width)):
        if not np.isfinite(x).all():
            raise GGError(f"grasp {name} contains NaN or inf")
    if (width < 0).any():
        raise GGError("grasp width must be >= 0 m")
    err = np.abs(np.einsum("tij,tik->tjk", rot, rot) - np.eye(3)).max() if t else 0.0
    if err > 1e-3:
        raise GGError(f"grasp rotation is not orthonormal (max |R^T R - I| = {err:.3g})")
    if t and np.linalg.det(rot).min() < 0:
        raise GGError("grasp rotation must be right-handed (det = +1)")


# ----------------------------------------------------------------------------------------
# C backend.

_ROLLOUTS: dict = {}


def _rollout_pool(nthread: int):
    from mujoco import rollout  # pylint: disable=import-outside-toplevel

    if nthread not in _ROLLOUTS:
        _ROLLOUTS[nthread] = rollout.Rollout(nthread=nthread)
    return _ROLLOUTS[nthread]


def rollout_records_c(mj_model, qpos0: np.ndarray, controls: np.ndarray, nthread: int | None = None) -> np.ndarray:
    """Runs trials of one object in MuJoCo C and returns their records.

    Args:
        mj_model: the object's trial model (build_model).
        qpos0: (B, nq) first states. controls: (B, N, 9) control tables.
        nthread: rollout threads (default os.cpu_count()).

    Returns:
        (B, N, 8) records (see summarize).
    """
    nthread = nthread or os.cpu_count() or 1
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
    pool = _rollout_pool(nthread)
    datas = [mujoco.MjData(mj_model) for _ in range(max(1, nthread))]
    state, _ = pool.rollout(
        mj_model, datas, states, controls.astype(np.float64), control_spec=int(cspec), nstep=n
    )
    idx = _record_index(mj_model) + 1  # FULLPHYSICS starts with time
    return state[:, :, idx]


# ----------------------------------------------------------------------------------------
# MJX backend.

_MJX_FNS: dict = {}
COMPILE_LOG: list = []  # (structure, seconds) of each MJX compile (new structure or batch shape)
_COMPILED: set = set()


def _trial(m, d, rec_idx, qpos0, pos, rot, width, com_start, protocol, gripper, world, *, warp: bool):
    """(summary dict, OR of the per-step Warp overflow flags, 0 unless `warp`) of one trial in MJX model `m` from data `d`.

    Builds the trial's control table, scans `mjx.step` over it recording `qpos[rec_idx]`, and
    summarizes; the same for both MJX implementations (JAX, and Warp when `warp`).
    """
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    controls = control_table(pos, rot, width, protocol=protocol, gripper=gripper, world=world).astype(qpos0.dtype)
    d = d.replace(qpos=qpos0, ctrl=controls[0, :2], mocap_pos=controls[0, None, 2:5], mocap_quat=controls[0, None, 5:9])

    def body(carry, c):
        d, overflow = carry
        d = mjx.step(m, d.replace(ctrl=c[:2], mocap_pos=c[None, 2:5], mocap_quat=c[None, 5:9]))
        if warp:
            overflow = overflow | jnp.max(d._impl.overflow)
        return (d, overflow), d.qpos[rec_idx]

    (_, overflow), rec = jax.lax.scan(body, (d, jnp.int32(0)), controls)
    tool = grasp_frame(pos, rot, protocol)[0]
    return summarize(rec.astype(jnp.float32), com_start, tool, protocol=protocol, world=world), overflow


def _mjx_fn(batch: mjcf.ObjectBatch, key, mesh: Mesh):
    """The jitted, vmapped trial of one padded structure, its batch axis split over `mesh`.

    One trial, all on the device: its control table from the grasp, the `lax.scan` over steps
    recording (N, 8) per step, and `summarize`; only the verdicts and summaries come back (at
    16,384 trials the control tables and the records are 0.8 and 0.7 GB, each of which went to
    the host and back when they were made outside). The model leaves (shared and per-object
    stacked) are replicated on every device; the per-trial arrays (object index, first state,
    grasp, start COM) and the results are split along the trial axis ("batch" of gg.parallel),
    so each device simulates its own rows. key: (protocol, gripper, world, ...) of the trials,
    and the compile-cache key.
    """
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    if key in _MJX_FNS:
        return _MJX_FNS[key]
    protocol, gripper, world = key[0]
    template = batch.model
    rec_idx = jnp.asarray(_record_index(batch.mj_models[0]))
    leaves, treedef = jax.tree_util.tree_flatten(template)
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
        return _trial(m, mjx.make_data(m), rec_idx, qpos0, pos, rot, width, com_start, protocol, gripper, world, warp=False)[0]

    rep = NamedSharding(mesh, PartitionSpec())
    row = NamedSharding(mesh, PartitionSpec(parallel.AXIS))
    fn = jax.jit(
        jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0, 0, 0)),
        in_shardings=(rep, rep, row, row, row, row, row, row),
        out_shardings=row,
    )
    _MJX_FNS[key] = (fn, batched_ids, rep, row)
    return _MJX_FNS[key]


def _pad_rows(rows: tuple, pad_to: int | None) -> tuple:
    """`rows` (arrays with one leading trial axis) padded to `pad_to` rows by repeating the last one."""
    t = len(rows[0])
    if pad_to is None or pad_to <= t:
        return rows
    return tuple(np.concatenate([x, np.repeat(x[-1:], pad_to - t, axis=0)]) for x in rows)


def _place(x, sharding: NamedSharding) -> jax.Array:
    """A global array of host value `x` laid out by `sharding` (any number of processes)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


_PLACED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _placed_model(batch: mjcf.ObjectBatch, ids, rep: NamedSharding):
    """(shared leaves, stacked leaves) of `batch`, replicated over `rep`'s devices, cached."""
    per_batch = _PLACED.setdefault(batch, {})
    k = tuple(d.id for d in rep.mesh.devices.flat)
    if k not in per_batch:
        leaves = jax.tree_util.tree_flatten(batch.model)[0]
        shared = {i: _place(x, rep) for i, x in enumerate(leaves) if isinstance(x, jax.Array) and i not in batch.batched}
        stacked = tuple(_place(batch.batched[i], rep) for i in ids)
        per_batch[k] = (shared, stacked)
    return per_batch[k]


def mjx_results(
    batch: mjcf.ObjectBatch, obj_local: np.ndarray, qpos0: np.ndarray, grasps: Grasp, com_start: np.ndarray, *,
    key, devices: Sequence | None = None, pad_to: int | None = None,
) -> dict:
    """Runs trials in MJX on one padded structure, sharded over `devices`.

    Args:
        batch: the padded structure (object_batch).
        obj_local: (T,) int, index of each trial's object within `batch`.
        qpos0: (T, nq) first states. grasps: the trials' grasps (after any jitter), world frame.
        com_start: (T, 3) object COM before each trial, m.
        key: hashable (protocol, gripper, world) of the trials (compile cache key).
        devices: devices to split the trial axis over (default every device of every
            process, gg.parallel.batch_mesh); the answer does not depend on them.
        pad_to: pad the trial axis to at least this many rows (so that chunks of one
            run share one compiled shape); padding rows repeat the last trial and are cut.

    Returns:
        dict of TrialResults fields, (T,)-leading numpy arrays.
    """
    mesh = parallel.batch_mesh(devices)
    n_dev = mesh.devices.size
    fn_key = (key, batch.structure, tuple(sorted(batch.batched)), tuple(d.id for d in mesh.devices.flat))
    fn, ids, rep, row = _mjx_fn(batch, fn_key, mesh)
    shared, stacked = _placed_model(batch, ids, rep)
    t = len(obj_local)
    real = jax.dtypes.canonicalize_dtype(np.float64)  # float32, or float64 under jax_enable_x64
    rows = (
        np.asarray(obj_local, np.int32), np.asarray(qpos0, real), *(np.asarray(x, np.float32) for x in grasps),
        np.asarray(com_start, np.float32),
    )
    rows, _ = parallel.pad_batch(_pad_rows(rows, pad_to), n_dev)
    new = (fn_key, len(rows[0])) not in _COMPILED
    _COMPILED.add((fn_key, len(rows[0])))
    t0 = time.perf_counter()
    out = fn(shared, stacked, *(_place(x, row) for x in rows))
    if jax.process_count() > 1:
        out = multihost_utils.process_allgather(out, tiled=True)
    out = {f: np.asarray(x)[:t] for f, x in jax.block_until_ready(out).items()}
    if new:
        COMPILE_LOG.append((batch.structure, time.perf_counter() - t0))
    return out


# MJX's Warp implementation ("warp" backend).

# MuJoCo Warp overflow bits that mean lost contacts or constraints (mujoco_warp OverflowType:
# NEFC, NJMAX_NNZ, BROADPHASE, NARROWPHASE, CCD, NVMAX, EPA_HORIZON); the solver's iteration
# caps (ITERATIONS, LS_ITERATIONS) are the protocol's settings, not overflows.
_WARP_LOST = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 3) | (1 << 4) | (1 << 7) | (1 << 8)
_WARP_FNS: dict = {}


def warp_contacts_per_world(n_pieces: int, world: WorldSpec) -> int:
    """Contact buffer of one Warp world: world.warp_contacts, else 8 per object piece (ground,
    bin) and 32 for the fingers (a held box in MuJoCo C has 8 pad-sphere and up to 8 finger-box
    contacts; this is twice that)."""
    return world.warp_contacts or 32 + 8 * n_pieces


def _warp_fn(obj, gripper, world, protocol):
    """The jitted vmapped trial of one object in MJX's Warp implementation, cached.

    The model is the object's own (unpadded, as for MuJoCo C) and shared by every trial, so
    one compile serves one object. MuJoCo Warp runs its own collision detection (not
    gg.sim.colliders, and without WorldSpec's MJX contact culls); its buffers are sized by
    warp_contacts_per_world, and a run in which a step overflowed them raises.
    """
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    k = (obj.mesh_hash, obj.mass, gripper, world, protocol)
    if k in _WARP_FNS:
        return _WARP_FNS[k]
    mjm = _c_model(obj, gripper, world)
    try:
        m = colliders.mjx_put_model(mjm, impl="warp")
    except GGError:
        raise
    except Exception as e:  # MJX raises a bare error when warp-lang is missing or has another version
        raise GGError(
            "backend='warp' needs MJX's Warp implementation: pip install 'mujoco-mjx[warp]' "
            f"(warp-lang {_warp_version()}); MJX said: {e}"
        ) from e
    m = m.tree_replace({"opt._impl.warn_overflow": _WARP_LOST})
    per_world = warp_contacts_per_world(len(obj.pieces), world)
    rec_idx = jnp.asarray(_record_index(mjm))

    def fn(qpos0, pos, rot, width, com_start):
        # constraint rows: 3 per elliptic condim-3 contact, and 16 for the weld and the finger limits
        d0 = mjx.make_data(mjm, impl="warp", naconmax=per_world * len(qpos0), njmax=3 * per_world + 16)

        def one(q, p, r, w, c):
            return _trial(m, d0, rec_idx, q, p, r, w, c, protocol, gripper, world, warp=True)

        return jax.vmap(one)(qpos0, pos, rot, width, com_start)

    _WARP_FNS[k] = jax.jit(fn)
    return _WARP_FNS[k]


def _warp_version() -> str:
    from importlib import metadata  # pylint: disable=import-outside-toplevel

    req = [r for r in metadata.requires("mujoco-mjx") or [] if r.startswith("warp-lang")]
    return req[0].split(";")[0].removeprefix("warp-lang") if req else "as mujoco-mjx requires"


def warp_results(
    obj, qpos0: np.ndarray, grasps: Grasp, com_start: np.ndarray, *, gripper, world, protocol, pad_to: int | None = None
) -> dict:
    """Runs trials of one object in MJX's Warp implementation on the default device.

    Args:
        obj: the SimObject of every trial.
        qpos0: (T, nq) first states of the object's own model. grasps: the trials' grasps
            (after any jitter), world frame. com_start: (T, 3) object COM before each trial, m.
        gripper, world, protocol: trial constants.
        pad_to: pad the trial axis to at least this many rows (one compiled shape for every
            chunk of a run); padding rows repeat the last trial and are cut.

    Returns:
        dict of TrialResults fields, (T,)-leading numpy arrays.
    """
    fn = _warp_fn(obj, gripper, world, protocol)
    t = len(qpos0)
    rows = _pad_rows(tuple(np.asarray(x, np.float32) for x in (qpos0, *grasps, com_start)), pad_to)
    t0 = time.perf_counter()
    new = (fn, len(rows[0])) not in _COMPILED
    _COMPILED.add((fn, len(rows[0])))
    out, overflow = fn(*(jnp.asarray(x) for x in rows))
    lost = np.asarray(overflow)[:t] & _WARP_LOST
    if lost.any():
        raise GGError(
            f"MuJoCo Warp dropped contacts or constraints (overflow bits {int(np.bitwise_or.reduce(lost)):#x}) "
            f"in {int(np.count_nonzero(lost))} of {len(lost)} trials of {obj.name}: its buffer of "
            f"{warp_contacts_per_world(len(obj.pieces), world)} contacts per world was too small; "
            "raise WorldSpec(warp_contacts=...)"
        )
    out = {f: np.asarray(x)[:t] for f, x in jax.block_until_ready(out).items()}
    if new:
        COMPILE_LOG.append((("warp", obj.name), time.perf_counter() - t0))
    return out


_C_MODELS: dict = {}


def _c_model(obj, gripper, world) -> mujoco.MjModel:
    k = (obj.mesh_hash, obj.mass, gripper, world)
    if k not in _C_MODELS:
        _C_MODELS[k] = mjcf.build_model(obj, gripper=gripper, world=world)
    return _C_MODELS[k]


def _bucket(n_pieces: int) -> int:
    for b in (1, 2, 4, 8):
        if n_pieces <= b:
            return b
    return n_pieces


_BATCHES: dict = {}


def object_batch(objects, gripper, world, n_slots) -> mjcf.ObjectBatch:
    """Cached make_object_batch keyed by the objects' mesh hashes."""
    k = (tuple(o.mesh_hash for o in objects), tuple(o.mass for o in objects), gripper, world, n_slots)
    if k not in _BATCHES:
        _BATCHES[k] = mjcf.make_object_batch(objects, gripper=gripper, world=world, n_slots=n_slots)
    return _BATCHES[k]


# ----------------------------------------------------------------------------------------
# Public entry point.


def run_trials(
    scenes: Scenes,
    grasps: Grasp,
    key: jax.Array,
    *,
    backend: str = "mjx",
    protocol: Protocol = DEFAULT_PROTOCOL,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
    nthread: int | None = None,
    max_batch: int | None = None,
    devices: Sequence | None = None,
) -> TrialResults:
    """Runs grasp i in scene i for every i and returns the verdicts.

    Args:
        scenes: S scenes (gg.sim.Scenes).
        grasps: Grasp with position (S, 3) m (the grasp point on the object surface the gripper
            centre line aims at), rotation (S, 3, 3) (column 2 = approach, column 0 = closing
            axis), width (S,) m; world frame.
        key: PRNG key; trial i uses fold_in(key, i) (only if protocol.jitter > 0).
        backend: "mjx" (MJX's JAX implementation, batched), "warp" (MJX's Warp implementation,
            batched, one compile per object; needs `mujoco-mjx[warp]`, NVIDIA GPUs; also runs,
            slowly, on CPU) or "c" (MuJoCo C, threaded rollout).
        protocol, gripper, world: trial constants.
        nthread: C backend threads (default os.cpu_count()).
        max_batch: MJX trials per call (default all of a bucket at once).
        devices: MJX devices to split the trials over (default every device of every
            process: `jax.devices()`); the verdicts do not depend on them. Multi-host: call
            gg.parallel.initialize_distributed() first and pass the same inputs on every
            process; every process gets all results.

    Returns:
        TrialResults with (S,)-leading arrays. MuJoCo C, and MJX on CPU, repeat bit for bit. On
        a GPU neither MJX implementation does: atomic adds (XLA's scatters, MuJoCo Warp's
        contact counters) reorder float sums, and identical calls differed on 0.1 % (Warp)
        and 0.6 % (JAX) of the verdicts of a 2,048-trial test-object batch on an H200
        (benchmarks/sim_repeatability.py, README).
    """
    check_backend(backend)
    if backend == "warp" and devices is not None and len(devices) > 1:
        raise GGError(f"backend='warp' runs on one device, got {len(devices)}; use backend='mjx' to split trials over devices")
    _check_inputs(scenes, grasps)
    t = len(scenes)
    prep = _prepare(grasps, key, protocol, gripper, world, controls=backend == "c")
    obj_idx = np.asarray(scenes.object_index, np.int64)
    used = sorted(set(obj_idx.tolist()))
    com_start = np.asarray(scenes.position, np.float32)

    def first_states(m, sel):
        return initial_qpos(m, scenes.position[sel], scenes.quaternion[sel], prep.pre[sel], prep.quat[sel], prep.q_open[sel])

    if backend == "c":
        records = np.zeros((t, prep.controls.shape[1], 8), np.float32)
        for o in used:
            sel = np.nonzero(obj_idx == o)[0]
            m = _c_model(scenes.objects[o], gripper, world)
            records[sel] = rollout_records_c(m, first_states(m, sel), prep.controls[sel], nthread)
        return _summarize_batch(records, com_start, prep.tool, protocol, world)

    out: dict[str, np.ndarray] = {}

    def chunked(sel, run_fn):  # run_fn(trial rows, their grasps, pad_to) over sel in max_batch chunks, into `out`
        step = max_batch or len(sel)
        for s in range(0, len(sel), step):
            part = sel[s:s + step]
            res = run_fn(part, Grasp(prep.position[part], prep.rotation[part], prep.width[part]),
                         step if len(sel) > step else None)
            for f, x in res.items():
                out.setdefault(f, np.zeros((t,) + x.shape[1:], x.dtype))[part] = x

    if backend == "warp":
        for o in used:
            m = _c_model(scenes.objects[o], gripper, world)
            chunked(np.nonzero(obj_idx == o)[0], lambda part, g, pad: warp_results(
                scenes.objects[o], first_states(m, part), g, com_start[part],
                gripper=gripper, world=world, protocol=protocol, pad_to=pad,
            ))
    else:
        buckets: dict[int, list[int]] = {}
        for o in used:
            buckets.setdefault(_bucket(len(scenes.objects[o].pieces)), []).append(o)
        for slots, objs in sorted(buckets.items()):
            batch = object_batch([scenes.objects[o] for o in objs], gripper, world, slots)
            local = {o: j for j, o in enumerate(objs)}
            chunked(np.nonzero(np.isin(obj_idx, objs))[0], lambda part, g, pad: mjx_results(
                batch, np.array([local[o] for o in obj_idx[part]]), first_states(batch.mj_models[0], part), g, com_start[part],
                key=(protocol, gripper, world), devices=devices, pad_to=pad,
            ))
    if not out:  # no trials
        return _summarize_batch(np.zeros((0, int(sum(phase_steps(protocol, world.timestep))), 8), np.float32),
                                com_start, prep.tool, protocol, world)
    return TrialResults(**{f: out[f] for f in TrialResults._fields})


def stage_counts(results: TrialResults) -> dict:
    """{"sim/success": rate, "sim/stage/<name>": count} of a TrialResults."""
    out = {"sim/success": float(np.mean(results.success)) if len(results.success) else 0.0}
    for i, name in enumerate(STAGE_NAMES):
        out[f"sim/stage/{name}"] = int(np.sum(results.stage == i))
    return out
