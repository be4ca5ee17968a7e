"""Grasp trials: the protocol's verdicts on hand-made cases, C vs MJX on a tiny batch."""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np
import pytest

from gg.sim import Grasp6D, Scenes, mjcf, objects, trials
from gg.types import GGError

# top-down: approach -z, closing axis +x, column 1 = column 2 x column 0 = -y
TOP_DOWN = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)


def _box_scenes(n):
    box = objects.make_box((0.025, 0.02, 0.03))  # 5 x 4 x 6 cm, rests at z = 0.03
    return Scenes([box], np.zeros(n, int), np.tile([0.0, 0.0, 0.03], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)),
                  np.arange(n))


def _grasps(points, widths):
    n = len(points)
    return Grasp6D(np.asarray(points, np.float32), np.repeat(TOP_DOWN[None], n, 0), np.asarray(widths, np.float32))


# trial 0: top-down on the box's top face across its 5 cm side; trial 1: 15 cm beside it
CASES = _grasps([[0, 0, 0.06], [0.15, 0, 0.06]], [0.05, 0.05])


@pytest.fixture(scope="module")
def c_results():
    return trials.run_trials(_box_scenes(2), CASES, jax.random.key(0), backend="c")


def test_top_down_box_grasp_succeeds(c_results):
    assert c_results.success[0] and c_results.stage[0] == trials.STAGE_OK
    # lifted 20 cm (COM from 3 cm to ~23 cm), then ends in the bin at (2, 0)
    assert c_results.com_lift[0, 2] - c_results.com_close[0, 2] > 0.18
    assert abs(c_results.com_final[0, 0] - 2.0) < 0.5
    # the pads stop on the 5 cm box (< 1 mm penetration each side at 40 N); finger_gap is the joint
    # opening, the pad spheres stand pad_protrusion proud of each finger face
    pads = c_results.finger_gap[0] - 2 * trials.DEFAULT_GRIPPER.pad_protrusion
    assert 0.048 < pads <= 0.0501


def test_grasp_beside_the_object_is_an_empty_close(c_results):
    assert not c_results.success[1] and c_results.stage[1] == trials.STAGE_EMPTY_CLOSE
    assert c_results.finger_gap[1] < 0.003
    # a scene with no grasp on it stays put
    np.testing.assert_allclose(c_results.com_final[1], c_results.com_start[1], atol=1e-3)


def test_too_narrow_grasp_holds_nothing():
    # 2 cm opening + 2 cm margin < 5 cm box: the fingertips land on the top face and stop there, the
    # fingers cannot close (gap > empty_gap), but the box never leaves its place: nothing was held
    r = trials.run_trials(_box_scenes(1), _grasps([[0, 0, 0.06]], [0.02]), jax.random.key(0), backend="c")
    assert not r.success[0] and r.stage[0] == trials.STAGE_EMPTY_CLOSE
    assert r.finger_gap[0] > trials.DEFAULT_PROTOCOL.empty_gap


def test_same_seed_same_verdicts(c_results):
    again = trials.run_trials(_box_scenes(2), CASES, jax.random.key(0), backend="c")
    for a, b in zip(c_results, again):
        np.testing.assert_array_equal(a, b)


def test_control_table_waypoints():
    p, w = trials.DEFAULT_PROTOCOL, trials.DEFAULT_WORLD
    c = np.asarray(
        trials.control_table(CASES.position[0], CASES.rotation[0], CASES.width[0], protocol=p,
                             gripper=trials.DEFAULT_GRIPPER, world=w)
    )
    n = trials.phase_steps(p, w.timestep)
    ends = np.cumsum(n)
    assert c.shape == (ends[-1], 9)
    # tool point 2 cm past the surface point along the approach (-z): z = 0.06 - 0.02
    np.testing.assert_allclose(c[ends[0] - 1, 2:5], [0, 0, 0.04], atol=1e-6)
    # fingers open to (width + margin) / 2 = (0.05 + 0.02) / 2 during the approach
    np.testing.assert_allclose(c[: ends[0], :2], 0.035, atol=1e-6)
    np.testing.assert_allclose(c[ends[2] - 1, 2:5], [0, 0, 0.24], atol=1e-6)  # lifted 20 cm
    np.testing.assert_allclose(c[-1, 2:5], [2.0, 0.0, 0.45], atol=1e-6)  # above the bin
    np.testing.assert_allclose(c[-1, :2], trials.DEFAULT_GRIPPER.max_finger_q)  # released
    np.testing.assert_allclose(c[:, 5:], np.tile([0, 1, 0, 0], (len(c), 1)), atol=1e-6)  # 180° about x


def test_initial_qpos_batched_equals_one_at_a_time():
    m = trials.runner("c").model(objects.make_box((0.025, 0.02, 0.03)))
    rng = np.random.default_rng(0)
    pos, quat, pre, gq = (rng.normal(size=(5, k)) for k in (3, 4, 3, 4))
    q_open = rng.uniform(0, 0.07, 5)
    batched = trials.initial_qpos(m, pos, quat, pre, gq, q_open)
    assert batched.shape == (5, m.nq)
    for i in range(5):
        np.testing.assert_array_equal(batched[i], trials.initial_qpos(m, pos[i], quat[i], pre[i], gq[i], q_open[i]))
    assert not np.array_equal(batched[0], batched[1])


def test_mat_to_quat_matches_mujoco():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        got = np.asarray(trials.mat_to_quat(m.reshape(3, 3).astype(np.float32)))
        np.testing.assert_allclose(got, q * np.sign(q[0]), atol=1e-5)


def test_bad_grasps():
    sc = _box_scenes(2)
    with pytest.raises(GGError, match="len\\(scenes\\)"):
        trials.run_trials(sc, _grasps([[0, 0, 0.06]], [0.05]), jax.random.key(0), backend="c")
    bad = CASES._replace(rotation=CASES.rotation * 2.0)
    with pytest.raises(GGError, match="orthonormal"):
        trials.run_trials(sc, bad, jax.random.key(0), backend="c")
    with pytest.raises(GGError, match="NaN"):
        trials.run_trials(sc, CASES._replace(width=np.array([np.nan, 0.05], np.float32)), jax.random.key(0),
                          backend="c")
    with pytest.raises(GGError, match="backend"):
        trials.run_trials(sc, CASES, jax.random.key(0), backend="gpu")


def six_box_trials():
    """6 top-down trials of the box: grasps that succeed, close empty, slip or are off-centre.

    Shared with test_sharded_trials.py: the same batch shape reuses one MJX compile.
    """
    sc = _box_scenes(6)
    yaw = np.array([0.0, 0.0, 0.0, 0.3, np.pi / 2, -0.2])
    rz = lambda a: np.array([[np.cos(a), np.sin(a), 0], [-np.sin(a), np.cos(a), 0], [0, 0, 1]])  # noqa: E731
    rot = np.stack([TOP_DOWN @ rz(a) for a in yaw])
    pos = np.array([[0, 0, 0.06], [0.15, 0, 0.06], [0, 0, 0.06], [0.01, 0.005, 0.06], [0, 0.01, 0.06], [0.02, 0, 0.06]])
    width = np.array([0.05, 0.05, 0.02, 0.07, 0.06, 0.08])
    return sc, Grasp6D(pos.astype(np.float32), rot.astype(np.float32), width.astype(np.float32))


@pytest.fixture(scope="module")
def six_c():
    return trials.run_trials(*six_box_trials(), jax.random.key(0), backend="c")


@pytest.fixture(scope="module")
def mjx_results():
    n_compiles = len(trials.compile_log())
    r = trials.run_trials(*six_box_trials(), jax.random.key(0), backend="mjx")
    assert len(trials.compile_log()) <= n_compiles + 1  # one structure, one shape: at most one compile
    return r


@pytest.mark.slow
def test_mjx_agrees_with_c(mjx_results, six_c):
    assert six_c.success.any() and not six_c.success.all()
    np.testing.assert_array_equal(mjx_results.success, six_c.success)
    np.testing.assert_array_equal(mjx_results.stage, six_c.stage)
    # before the drop the engines track each other to 0.5 mm, held or not (measured with the
    # MultiCCD box collider: 0.42 mm on trial 5; 0.15 mm with MJX's own colliders; the untouched
    # box of trial 1 creeps 0.18 mm in MJX), except trial 2, whose fingertips land on the box's
    # top face and push it about 1 mm apart (2.0 mm measured with dt = 2 ms and the 0.8 s close)
    tracked = np.array([0, 1, 3, 4, 5])
    # measured (AMD EPYC, jax 0.10.2 CPU; docs/test_tolerances.md): tracked com_lift 0.14 mm (0.18 mm on an
    # earlier session's machine), finger_gap 1.5e-6 m (trial 2: 2.9e-5 m; 2e-5 m earlier), approach
    # displacement 6.7e-5 m (7e-5 m earlier), tracked com_carry 0.13 mm (0.42 mm earlier); each tolerance
    # is <= 3x the largest value measured on any machine (float32 contact dynamics differ across CPUs)
    np.testing.assert_allclose(mjx_results.com_lift[tracked], six_c.com_lift[tracked], atol=5e-4)
    np.testing.assert_allclose(mjx_results.com_lift, six_c.com_lift, atol=3e-3)
    np.testing.assert_allclose(mjx_results.finger_gap[tracked], six_c.finger_gap[tracked], atol=4.5e-6)
    np.testing.assert_allclose(mjx_results.finger_gap, six_c.finger_gap, atol=8.7e-5)  # 3x the 2.9e-5 m of trial 2
    # the MJX summary is computed on the device, C's on the host: the same fields either way
    np.testing.assert_array_equal(mjx_results.com_start, six_c.com_start)
    # (the drop after the carry is chaotic: com_final is not compared)
    np.testing.assert_allclose(mjx_results.max_approach_displacement, six_c.max_approach_displacement, atol=2e-4)
    np.testing.assert_allclose(mjx_results.com_carry[tracked], six_c.com_carry[tracked], atol=1.2e-3)


@pytest.fixture(scope="module")
def warp_results():
    pytest.importorskip("warp", reason="backend='warp' needs MJX's Warp implementation: pip install 'mujoco-mjx[warp]'")
    return trials.run_trials(*six_box_trials(), jax.random.key(0), backend="warp")


@pytest.mark.slow
def test_warp_agrees_with_c(warp_results, six_c):
    np.testing.assert_array_equal(warp_results.success, six_c.success)
    np.testing.assert_array_equal(warp_results.stage, six_c.stage)
    # measured on CPU (AMD EPYC, warp 1.18.0; docs/test_tolerances.md): the held box of trial 0, the
    # untouched one of trial 1 and the pushed one of trial 2 end the lift within 1.04e-7 m of C (MJX-JAX:
    # 0.14 / 0.18 / 2.0 mm); trials 3-5, closing on the box off-centre, within 0.83 / 0.08 / 0.37 mm
    # (MJX-JAX: 0.10 / 0.13 / 0.42 mm); finger_gap within 3.67e-6 m (trial 3). Tolerances <= 3x those.
    np.testing.assert_allclose(warp_results.com_lift[:3], six_c.com_lift[:3], atol=3.2e-7)
    np.testing.assert_allclose(warp_results.com_lift, six_c.com_lift, atol=1.5e-3)
    np.testing.assert_allclose(warp_results.finger_gap, six_c.finger_gap, atol=1.1e-5)
    np.testing.assert_array_equal(warp_results.com_start, six_c.com_start)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mjx", "warp"])
def test_second_call_does_not_recompile(backend, request):
    first = request.getfixturevalue(f"{backend}_results")
    n_compiles = len(trials.compile_log())
    again = trials.run_trials(*six_box_trials(), jax.random.key(0), backend=backend)
    assert len(trials.compile_log()) == n_compiles
    for a, b in zip(again, first):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_warp_contact_overflow_is_an_error_not_lost_contacts(warp_results):
    tiny = dataclasses.replace(mjcf.DEFAULT_WORLD, warp_contacts=1)  # the held box needs 16
    with pytest.raises(GGError, match="warp_contacts"):
        trials.run_trials(_box_scenes(1), _grasps([[0, 0, 0.06]], [0.05]), jax.random.key(0),
                          backend="warp", world=tiny)


@pytest.mark.slow
def test_padded_hulls_collide_exactly_like_the_originals():
    """gg.sim.mjcf pads hull arrays by repeating rows; MJX's SAT must not see the difference."""
    import jax.numpy as jnp
    from mujoco.mjx._src import collision_convex, mesh
    from mujoco.mjx._src.collision_types import ConvexInfo, GeomInfo

    from gg.sim import mjcf

    obj = objects.load_objects("test", indices=[0])[0]
    m = mjcf.build_model(obj)
    hull = mesh.convex(m, 0)
    padded = mjcf._pad_convex(hull, mjcf.Structure(1, 40, 70, 16, 100))
    assert padded.vert.shape == (40, 3) and padded.face.shape == (70, 16, 3)
    size = jnp.array([0.005, 0.01, 0.025])  # a finger
    box = mesh.box(GeomInfo(jnp.zeros(3), jnp.eye(3), size[None]))
    box = box.replace(vert=box.vert[0], face=box.face[0], size=size)
    collide = jax.jit(collision_convex._convex_convex)
    rng = np.random.default_rng(0)
    for _ in range(4):
        q = rng.normal(size=4)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
        pos, mat = jnp.asarray(rng.normal(size=3) * 0.02), jnp.asarray(mat.reshape(3, 3))
        info = lambda c: ConvexInfo(pos, mat, jnp.zeros(3), c.vert, c.face, c.face_normal, c.edge, c.edge_face_normal)  # noqa: E731
        for a, b in zip(collide(info(hull), box), collide(info(padded), box)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_pad_spheres_stand_proud_of_the_fingers():
    """Each finger's pad is a grid of spheres whose inner points lie `pad_protrusion` past its face."""
    from gg.sim import DEFAULT_GRIPPER as g, THESIS_GRIPPER, mjcf

    m = mjcf.build_model(None)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rows, cols = g.pad_spheres
    for side, sign in (("l", -1.0), ("r", 1.0)):
        ids = [i for i in range(m.ngeom) if (m.geom(i).name or "").startswith(f"pad_{side}")]
        assert len(ids) == rows * cols
        finger = m.geom(f"finger_{side}").id
        face = d.geom_xpos[finger][0] - sign * 0.5 * g.finger_thickness  # inner face, x (gripper at identity)
        inner = d.geom_xpos[ids][:, 0] - sign * m.geom_size[ids, 0]
        np.testing.assert_allclose(inner, face - sign * g.pad_protrusion, atol=1e-7)
        assert all(m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_conaffinity[i] == 1 for i in ids)
        assert np.all(np.abs(d.geom_xpos[ids][:, 1]) <= 0.5 * g.finger_width - m.geom_size[ids, 0] + 1e-9)
    # flat box pads on request (the thesis gripper), and a grid that does not fit is refused
    m = mjcf.build_model(None, gripper=THESIS_GRIPPER)
    assert not any((m.geom(i).name or "").startswith("pad_") for i in range(m.ngeom))
    import dataclasses
    with pytest.raises(ValueError, match="do not fit"):
        dataclasses.replace(g, pad_spheres=(9, 2)).pad_sphere_centres()
    # MJX's per-group cull must keep every pad sphere (they form one group per object piece)
    with pytest.raises(GGError, match="would cull"):
        mjcf.build_model(None, world=dataclasses.replace(mjcf.DEFAULT_WORLD, max_geom_pairs=3))


def test_a_diverged_simulation_is_unstable_not_a_grasp_verdict():
    protocol, world = trials.DEFAULT_PROTOCOL, trials.DEFAULT_WORLD
    n = int(sum(trials.phase_steps(protocol, world.timestep)))
    record = np.zeros((n, 8), np.float32)
    record[:, :3] = [2.0, 0.0, 0.02]  # ends in the bin ...
    record[n // 2, 0] = np.nan  # ... after a NaN on the way
    out = trials.summarize(record, np.zeros(3, np.float32), np.zeros(3, np.float32), protocol=protocol, world=world)
    assert not bool(out["success"]) and int(out["stage"]) == trials.STAGE_UNSTABLE
    assert trials.STAGE_NAMES[trials.STAGE_UNSTABLE] == "unstable"
