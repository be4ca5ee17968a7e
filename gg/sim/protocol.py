"""The grasp-trial protocol, shared by every backend: constants, control table, summary, stages.

Pure functions of one trial (jnp, so that every backend uses the very same numbers; vmapped
and jitted by the runners in gg.sim.c_runner, gg.sim.mjx_runner and gg.sim.warp_runner).

One trial, fully determined by the scene, the grasp and the seed:

1. The object is at its stored scene pose, at rest. The gripper is teleported to the
   pre-grasp pose, `approach_distance` back along the approach from the grasp pose, with the
   fingers open to width + `width_margin` (capped at the gripper's maximum).
2. Approach (`approach_time`): the mocap target moves along the approach to the grasp pose.
   The grasp pose puts the tool point (centre of the fingertip ends) `depth` past the grasp
   surface point along the approach, so that the pads close around the part of the object the
   grasp points at. The gripper centre line passes through the grasp point (thesis).
3. Close (`close_time`): the finger servo targets ramp to `close_target` (past closed), so
   each finger squeezes with up to the grip force limit.
4. Lift `lift_height` straight up, then carry (`carry_time`) to above the bin centre at
   `carry_height`, keeping the orientation, on a smoothstep profile.
5. Release (fingers to fully open) and settle.

Success: the object's centre of mass ends strictly inside the bin's walls (|x - bx|, |y - by|
< bin_half) below the wall tops (the thesis's stated definition). A trial records, per step,
the object's centre of mass, the finger opening and the gripper position; `summarize` turns
that into the verdict and one stage:

- STAGE_OK: success.
- STAGE_EMPTY_CLOSE: nothing was held -- the fingers closed to < `empty_gap`, or through the
  close and the lift the object neither rose nor moved sideways by `untouched_tol` (the fingers
  were stopped by something else; pressing the object down does not count as holding it) --
  and the object did not move more than `approach_tol` during the approach.
- STAGE_COLLISION_APPROACH: the same empty close, but the approach had pushed the object more
  than `approach_tol` (the gripper knocked it away).
- STAGE_SLIPPED_LIFT: something was held but the object rose less than half the lift.
- STAGE_LOST_TRANSIT: lifted, but at the end of the carry the object was more than
  `transit_radius` from the tool point (dropped or swung out).
- STAGE_BOUNCED_OUT: carried to the bin but the centre of mass did not end inside it.
- STAGE_UNSTABLE: the simulation diverged (a non-finite position in the record); a failure of
  the simulator, not of the grasp, counted apart so that it is never read as one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.sim.gripper import GripperSpec
from gg.sim.mjcf import WorldSpec
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D

STAGE_OK = 0
STAGE_COLLISION_APPROACH = 1
STAGE_EMPTY_CLOSE = 2
STAGE_SLIPPED_LIFT = 3
STAGE_LOST_TRANSIT = 4
STAGE_BOUNCED_OUT = 5
STAGE_UNSTABLE = 6
STAGE_NAMES = ("ok", "collision_approach", "empty_close", "slipped_lift", "lost_transit", "bounced_out", "unstable")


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
    mj_model, obj_pos: np.ndarray, obj_quat: np.ndarray, pre: np.ndarray, quat: np.ndarray,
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


def record_index(mj_model) -> np.ndarray:
    """qpos indices a trial records per step in `mj_model` (a gg.sim.mjcf trial model): object
    position (3), fingers (2), gripper position (3)."""
    oa = mj_model.joint("object").qposadr[0]
    ga = mj_model.joint("gripper").qposadr[0]
    return np.array(
        [oa, oa + 1, oa + 2, mj_model.joint("finger_l").qposadr[0], mj_model.joint("finger_r").qposadr[0],
         ga, ga + 1, ga + 2]
    )


def opening(width, protocol: Protocol, gripper: GripperSpec):
    """Finger joint target (m, each finger) at the start of a trial: half of width + margin, capped at the gripper's."""
    return np.minimum(0.5 * width + 0.5 * protocol.width_margin, gripper.max_finger_q)


class Prepared(NamedTuple):
    """The host-side set-up of T trials (world frame, metres), shared by the backends.

    position: (T, 3) float32 grasp points after any jitter. rotation: (T, 3, 3). width: (T,).
    controls: (T, N, 9) float32 control tables (`control_table`), or None where the backend
        builds them on the device. tool, pre: (T, 3) grasp and pre-grasp tool points.
    quat: (T, 4) gripper quaternion (wxyz). q_open: (T,) finger opening at the start.
    """

    position: np.ndarray
    rotation: np.ndarray
    width: np.ndarray
    controls: np.ndarray | None
    tool: np.ndarray
    pre: np.ndarray
    quat: np.ndarray
    q_open: np.ndarray


def make_prepare_fn(protocol: Protocol, gripper: GripperSpec, world: WorldSpec, *,
                    controls: bool = True) -> Callable[[Grasp6D, jax.Array], Prepared]:
    """`prepare_fn(grasps, key) -> Prepared` for T trials: the grasp jitter (trial i draws from
    fold_in(key, i), only when protocol.jitter > 0), the grasp frames and, if `controls`, the
    control tables. The vmapped frame/table function is jitted once per returned function."""

    def one(p, r, w):
        tool, pre, quat = grasp_frame(p, r, protocol)
        c = control_table(p, r, w, protocol=protocol, gripper=gripper, world=world) if controls else None
        return c, tool, pre, quat

    frames = jax.jit(jax.vmap(one))

    def prepare_fn(grasps: Grasp6D, key: jax.Array) -> Prepared:
        pos = np.asarray(grasps.position, np.float32)
        rot = np.asarray(grasps.rotation, np.float32)
        width = np.asarray(grasps.width, np.float32)
        if protocol.jitter > 0:
            pos = pos + np.asarray(jax.vmap(
                lambda i: protocol.jitter * jax.random.normal(jax.random.fold_in(key, i), (3,)))(jnp.arange(len(pos))))
        table, tool, pre, quat = frames(pos, rot, width)
        table = np.asarray(table) if controls else None
        return Prepared(pos, rot, width, table, np.asarray(tool), np.asarray(pre), np.asarray(quat),
                        opening(width, protocol, gripper))

    return prepare_fn


def make_summary_fn(protocol: Protocol, world: WorldSpec) -> Callable[..., TrialResults]:
    """`summary_fn(records (T, N, 8), com_start (T, 3), tool (T, 3)) -> TrialResults`: `summarize`
    vmapped over trials and jitted once per returned function (numpy in, numpy out)."""
    fn = jax.jit(jax.vmap(lambda r, c, t: summarize(r, c, t, protocol=protocol, world=world)))

    def summary_fn(records, com_start, tool) -> TrialResults:
        out = fn(jnp.asarray(records, jnp.float32), jnp.asarray(com_start, jnp.float32), jnp.asarray(tool, jnp.float32))
        return TrialResults(**{f: np.asarray(out[f]) for f in TrialResults._fields})

    return summary_fn


def empty_results(protocol: Protocol, world: WorldSpec) -> TrialResults:
    """TrialResults of zero trials (every field with its dtype and trailing shape)."""
    n = int(sum(phase_steps(protocol, world.timestep)))
    return make_summary_fn(protocol, world)(np.zeros((0, n, 8), np.float32), np.zeros((0, 3), np.float32),
                                            np.zeros((0, 3), np.float32))


def stage_counts(results: TrialResults) -> dict:
    """{"sim/success": rate, "sim/stage/<name>": count} of a TrialResults."""
    out = {"sim/success": float(np.mean(results.success)) if len(results.success) else 0.0}
    for i, name in enumerate(STAGE_NAMES):
        out[f"sim/stage/{name}"] = int(np.sum(results.stage == i))
    return out


WIDTH_TOL_M = 1e-6  # a width this far past the gripper's maximum is float32 rounding of one computed at it


def check_trial_inputs(scenes: Scenes, grasps: Grasp6D, gripper: GripperSpec | None) -> None:
    """GGError, naming the problem and the fix, unless `scenes` and `grasps` describe T runnable trials.

    scenes: T scenes whose object_index (T,) are integers in [0, len(objects)), position (T, 3)
    finite metres and quaternion (T, 4) finite and non-zero. grasps: position (T, 3), rotation
    (T, 3, 3) orthonormal right-handed, width (T,) in [0, gripper.max_opening] metres (a wider
    grasp cannot be executed: the caller clips or rejects it, the trials never do it silently;
    gripper None checks only width >= 0).
    """
    t = len(scenes)
    idx, spos, squat = (np.asarray(x) for x in (scenes.object_index, scenes.position, scenes.quaternion))
    if idx.shape != (t,) or spos.shape != (t, 3) or squat.shape != (t, 4):
        raise GGError(f"scenes must have object_index (S,), position (S, 3), quaternion (S, 4) with S = {t}; "
                      f"got {idx.shape}, {spos.shape}, {squat.shape}: build them with gg.sim.make_scenes")
    if t and (idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= len(scenes.objects)):
        raise GGError(f"scenes.object_index must be integers in [0, {len(scenes.objects)}) (one per object of "
                      f"scenes.objects); got {idx.dtype} in [{idx.min()}, {idx.max()}]: index the scenes' own objects")
    for name, x in (("position", spos), ("quaternion", squat)):
        if x.dtype.kind not in "fiu" or not np.isfinite(x).all():
            bad = np.nonzero(~np.isfinite(np.asarray(x, np.float64)).all(-1))[0] if x.dtype.kind in "fiu" else []
            raise GGError(f"scenes.{name} must be finite numbers; scenes {[int(i) for i in bad[:5]]} are not: "
                          "drop those scenes or regenerate them with gg.sim.make_scenes")
    if t and (np.linalg.norm(np.asarray(squat, np.float64), axis=1) < 1e-6).any():
        raise GGError("scenes.quaternion has a zero quaternion (not a rotation); use (1, 0, 0, 0) for none")
    pos, rot, width = (np.asarray(x) for x in grasps)
    if pos.shape != (t, 3) or rot.shape != (t, 3, 3) or width.shape != (t,):
        raise GGError(
            f"grasps must be position (T,3), rotation (T,3,3), width (T,) with T = len(scenes) = {t}; "
            f"got {pos.shape}, {rot.shape}, {width.shape}"
        )
    for name, x in (("position", pos), ("rotation", rot), ("width", width)):
        if x.dtype.kind not in "fiu":
            raise GGError(f"grasp {name} must be numbers, got dtype {x.dtype}")
        if not np.isfinite(x).all():
            raise GGError(f"grasp {name} contains NaN or inf; drop those grasps (no grasp is not a trial)")
    if (width < 0).any():
        raise GGError("grasp width must be >= 0 m")
    if t and gripper is not None and width.max() > gripper.max_opening + WIDTH_TOL_M:
        raise GGError(f"grasp width {float(width.max()):.4g} m is beyond the gripper's maximum opening "
                      f"{gripper.max_opening:g} m; clip the widths to it (np.minimum(width, gripper.max_opening)) "
                      "or reject those grasps")
    err = np.abs(np.einsum("tij,tik->tjk", rot, rot) - np.eye(3)).max() if t else 0.0
    if err > 1e-3:
        raise GGError(f"grasp rotation is not orthonormal (max |R^T R - I| = {err:.3g})")
    if t and np.linalg.det(rot).min() < 0:
        raise GGError("grasp rotation must be right-handed (det = +1)")


def check_batch(value, what: str) -> None:
    """GGError unless `value` (a batch size or thread count named `what`) is None or an int >= 1."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
        raise GGError(f"{what} must be a positive int or None (the default), got {value!r}")
