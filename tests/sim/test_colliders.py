"""gg.sim.colliders: the sphere–mesh and box–mesh contacts that replace MJX's, checked against MuJoCo C."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gg.sim import colliders

RADIUS = 0.005  # m, a pad sphere


@pytest.fixture(autouse=True, scope="module")
def _gg_colliders():
    """MJX steps in this module use gg's colliders (as the MJX trial runner installs them)."""
    with colliders.installed():
        yield


RANDOM_HULL = np.random.default_rng(0).normal(size=(24, 3)) * [0.03, 0.02, 0.015]  # about 6 x 4 x 3 cm, m


def _mesh_model(vertices: np.ndarray, worldbody: str) -> mujoco.MjModel:
    """A model with the convex mesh "h" of `vertices` (N, 3) m, and `worldbody` (MJCF) using it."""
    xml = f"""<mujoco><asset><mesh name="h" vertex="{' '.join(map(str, vertices.ravel()))}"/></asset>
    <worldbody>{worldbody}</worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


@pytest.fixture(scope="module")
def hull_model():
    """The random hull, fixed, and a free 5 mm sphere."""
    return _mesh_model(RANDOM_HULL, f"""<geom name="hull" type="mesh" mesh="h"/>
    <body name="s" pos="0 0 0.1"><freejoint/><geom name="ball" type="sphere" size="{RADIUS}"/></body>""")


def _near_vertices(m, n, rng):
    """(n, 3) sphere centres, world frame: a random hull vertex plus up to 6 mm in a random direction
    (the vertex and edge regions where MJX's own sphere_convex went wrong)."""
    from mujoco.mjx._src import mesh

    vert = np.asarray(mesh.convex(m, 0).vert)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, m.geom_quat[0])
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return (vert[rng.integers(len(vert), size=n)] @ mat.reshape(3, 3).T + m.geom_pos[0]
            + u * rng.uniform(0, 0.006, (n, 1)))


def test_sphere_distance_matches_mujoco_c(hull_model):
    m, d = hull_model, mujoco.MjData(hull_model)
    hull = colliders.c_hull(m, 0)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, m.geom_quat[0])
    mat = mat.reshape(3, 3)
    contact = jax.jit(lambda c: colliders.sphere_convex_contact(c, RADIUS, hull))
    rng = np.random.default_rng(1)
    n_touch = 0
    for centre in _near_vertices(m, 400, rng):
        d.qpos[:3], d.qpos[3:] = centre, [1, 0, 0, 0]
        mujoco.mj_forward(m, d)
        fromto = np.zeros(6)
        want = mujoco.mj_geomDistance(m, d, 1, 0, 0.1, fromto)  # GJK / EPA, signed
        dist, pos, n = (np.asarray(x) for x in contact(jnp.asarray(mat.T @ (centre - m.geom_pos[0]))))
        # 0.1 mm: EPA's own error when the centre sits right at the hull surface (depth ~ radius)
        assert abs(float(dist) - want) < 1e-4, (centre, float(dist), want)
        if want < 0:
            n_touch += 1
            # MuJoCo C's contact: geom1 is the sphere (lower geom type), frame[:3] points from it to the hull
            c = d.contact[0]
            assert d.ncon == 1 and abs(c.dist - want) < 1e-9
            if want > -0.8 * RADIUS:  # the normal is ill-defined once the centre nears the surface
                np.testing.assert_allclose(mat @ n, c.frame[:3], atol=2e-2)
                np.testing.assert_allclose(mat @ pos + m.geom_pos[0], c.pos, atol=2e-4)
    assert 100 < n_touch < 400  # both sides of contact were sampled


def test_installed_sphere_mesh_contact_matches_c(hull_model):
    from mujoco import mjx

    m = hull_model
    mx, fwd = colliders.put_model(m), jax.jit(mjx.forward)
    d = mujoco.MjData(m)
    for centre in _near_vertices(m, 6, np.random.default_rng(2)):
        d.qpos[:3], d.qpos[3:] = centre, [1, 0, 0, 0]
        mujoco.mj_forward(m, d)
        con = fwd(mx, mjx.put_data(m, d))._impl.contact
        want = d.contact[0].dist if d.ncon else None
        got = float(np.asarray(con.dist)[0])
        if want is None:
            assert got > 0
        else:
            assert abs(got - want) < 1e-4


def _box_pose(kind: str, normals: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """(quaternion, unit direction to press along) of the box: random, or with its -x face within
    4 degrees of parallel to a random hull polygon (normals: the hull's polygon normals)."""
    if kind == "random":
        q, u = rng.normal(size=4), rng.normal(size=3)
        return q / np.linalg.norm(q), u / np.linalg.norm(u)
    nh = normals[rng.integers(len(normals))]
    axis = np.cross(nh, rng.normal(size=3))
    quat, mat = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), np.deg2rad(rng.uniform(0, 4)))
    mujoco.mju_quat2Mat(mat, quat)
    x = mat.reshape(3, 3) @ nh  # the box's -x face looks back at the polygon
    y = np.cross(x, rng.normal(size=3))
    y /= np.linalg.norm(y)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, np.cross(x, y)], 1).ravel())
    return quat, nh


@pytest.mark.parametrize("kind,min_same", [("random", 130), ("parallel", 115)])
def test_installed_box_mesh_contacts_match_c(kind, min_same):
    """A finger-sized box pressed 0.5-2 mm into the random hull, 150 times, from random poses or
    with a face nearly parallel (0-4 degrees) to a hull polygon, as a finger meets an object.
    MJX with gg's box collider finds MuJoCo C's depth (to 0.2 mm) and normal (to ~8 degrees)
    every time, and C's very contact points (to 0.2 mm) on most (measured: 138 random and 125
    near-parallel of 150). The rest are near-parallel edges where C's EPA ends on other supporting
    features than the exact separating axis, and MultiCCD finds an edge lying in a face (2 points)
    where gg finds one. Before gg followed C's MultiCCD (exact axis, then MJX's clipping of the
    most opposed faces, or one point on an edge axis) the points matched on 104 of the random
    poses and 92 of the near-parallel ones, missing one normal in each; MJX's own convex_convex missed
    the normal on 34 of 300 random poses and filled all 4 slots with copies of one point."""
    from mujoco import mjx

    m = _mesh_model(RANDOM_HULL, '<geom type="mesh" mesh="h"/>'
                    '<body><freejoint/><geom type="box" size="0.005 0.01 0.025"/></body>')
    d, mx, fwd = mujoco.MjData(m), colliders.put_model(m), jax.jit(mjx.forward)
    normals = m.mesh_polynormal[:m.mesh_polynum[0]]
    rng = np.random.default_rng(3)
    bad_depth = bad_normal = same = 0
    for _ in range(150):
        d.qpos[3:], u = _box_pose(kind, normals, rng)
        lo, hi = 0.0, 0.1  # bisect the distance along u at which the box first touches the hull
        for _ in range(30):
            d.qpos[:3] = u * 0.5 * (lo + hi)
            mujoco.mj_forward(m, d)
            lo, hi = (0.5 * (lo + hi), hi) if d.ncon else (lo, 0.5 * (lo + hi))
        d.qpos[:3] = u * (lo - rng.uniform(0.0005, 0.002))
        mujoco.mj_forward(m, d)
        assert d.ncon
        want = min(d.contact[j].dist for j in range(d.ncon))
        con = fwd(mx, mjx.put_data(m, d))._impl.contact
        dist, frame, pos = np.asarray(con.dist), np.asarray(con.frame), np.asarray(con.pos)
        bad_depth += abs(dist.min() - want) > 2e-4
        bad_normal += abs(frame[np.argmin(dist), 0] @ d.contact[0].frame[:3]) < 0.99
        if int((dist < 0).sum()) == d.ncon:
            c_pos = np.array([d.contact[j].pos for j in range(d.ncon)])
            same += np.linalg.norm(c_pos[:, None] - pos[dist < 0][None], axis=-1).min(1).max() < 2e-4
    assert bad_depth == 0 and bad_normal <= 1 and same >= min_same, (bad_depth, bad_normal, same)


def test_box_contacts_ignore_hull_padding():
    """gg.sim.mjcf pads every hull of a batch to one shape by repeating rows (vertices, faces, face
    slots, edges); the box collider must give the same contacts on the padded arrays."""
    from gg.sim import mjcf

    m = _mesh_model(RANDOM_HULL, '<geom type="mesh" mesh="h"/>')
    hull = colliders.c_hull(m, 0)
    padded = mjcf._pad_convex(hull, mjcf.Structure(1, hull.vert.shape[0] + 9, hull.face.shape[0] + 7,
                                                    hull.face.shape[1] + 5, hull.edge.shape[0] + 11))
    corners = np.array(list(itertools.product((-1, 1), repeat=3))) * [0.005, 0.01, 0.025]
    collide = jax.jit(colliders.box_convex_contacts)
    rng = np.random.default_rng(1)
    touching = 0
    for _ in range(300):
        q, mat = rng.normal(size=4), np.zeros(9)
        mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
        mat = mat.reshape(3, 3)
        vert = jnp.asarray(corners @ mat.T + rng.normal(size=3) * 0.02, jnp.float32)
        want, got = collide(vert, hull), collide(vert, padded)
        touching += bool((want[0] < 0).any())
        for a, b in zip(want, got):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-7)
    assert touching >= 100


def test_install_replaces_the_mesh_colliders():
    from mujoco.mjx._src import collision_driver
    from mujoco.mjx._src.types import GeomType

    colliders.install()
    colliders.install()  # idempotent
    table = collision_driver._COLLISION_FUNC
    for types, ncon in (((GeomType.SPHERE, GeomType.MESH), 1), ((GeomType.BOX, GeomType.MESH), 4),
                        ((GeomType.PLANE, GeomType.MESH), 4)):
        assert table[types] is colliders._INSTALLED[types] and table[types].ncon == ncon


OCTAGONAL_PRISM = np.array([[0.03 * np.cos(a), 0.03 * np.sin(a), z] for z in (-0.01, 0.01)
                            for a in np.arange(8) * np.pi / 4])  # 8-vertex faces: C prunes them to 4 points


@pytest.mark.parametrize("shape", ["random", "octagon"])
def test_installed_plane_mesh_contacts_match_c(shape):
    """Random orientations of a hull pressed 0-8 mm into the ground: MJX (with gg's plane
    collider) and MuJoCo C give the same contact depths: on all 200 for the random hull (MJX's own
    plane_convex, which keeps only vertices within 1 mm of the deepest, differed on 50), and on
    191 of 200 for the octagonal prism (stock MJX 106), whose 8-vertex faces C prunes to 4 points
    in a way gg's walk does not always reproduce."""
    from mujoco import mjx
    from mujoco.mjx._src import mesh

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(24, 3)) * [0.03, 0.02, 0.015] if shape == "random" else OCTAGONAL_PRISM  # RANDOM_HULL
    m = _mesh_model(pts, '<geom name="ground" type="plane" size="1 1 .1"/>'
                         '<body><freejoint/><geom type="mesh" mesh="h"/></body>')
    d, vert = mujoco.MjData(m), np.asarray(mesh.convex(m, 0).vert)
    mx, fwd = colliders.put_model(m), jax.jit(mjx.forward)
    n_multi = n_bad = 0
    for _ in range(200):
        q = rng.normal(size=4)
        d.qpos[:3], d.qpos[3:] = 0.0, q / np.linalg.norm(q)
        mujoco.mj_forward(m, d)
        lowest = (d.geom_xpos[1] + vert @ d.geom_xmat[1].reshape(3, 3).T)[:, 2].min()
        d.qpos[2] = -lowest - rng.uniform(0, 0.008)
        mujoco.mj_forward(m, d)
        want = np.sort([d.contact[j].dist for j in range(d.ncon)])
        got = np.asarray(fwd(mx, mjx.put_data(m, d))._impl.contact.dist)
        got = np.sort(got[got < 0])
        n_bad += not (len(got) == len(want) and np.allclose(got, want, atol=1e-5))
        n_multi += len(want) > 1
    assert n_bad <= (0 if shape == "random" else 10), n_bad
    assert n_multi > 50  # most placements have more than the deepest contact


def test_c_hull_faces_are_mujoco_c_polygons():
    """random_urdfs/420's piece 1: MJX's own face merge leaves a face 13 mm off its plane; the
    hull arrays from MuJoCo C's polygons are planar, and every face holds only hull vertices."""
    from mujoco.mjx._src import mesh

    from gg.sim import mjcf, objects

    obj = objects.load_objects("test", indices=[42])[0]
    assert obj.name == "random_urdfs/420"
    m = mjcf.build_model(obj)
    data_id = m.geom_dataid[m.geom("piece1").id]

    def off_plane(c):  # largest distance of a face's vertices from its plane, m
        return max(np.abs((f - f[0]) @ n).max() for f, n in zip(np.asarray(c.face), np.asarray(c.face_normal)))

    assert off_plane(mesh.convex(m, data_id)) > 5e-3
    hull = colliders.c_hull(m, data_id)
    assert off_plane(hull) < 1e-4
    assert hull.face.shape[0] == m.mesh_polynum[data_id]
    vert = np.asarray(hull.vert)
    for f in np.asarray(hull.face):
        assert np.min(np.linalg.norm(f[:, None] - vert[None], axis=-1), axis=1).max() < 1e-9
    # the outward normals: every vertex lies on or below every face plane
    heights = (vert[None] - np.asarray(hull.face)[:, :1]) @ np.asarray(hull.face_normal)[:, :, None]
    assert heights.max() < 1e-4


def test_mjx_put_model_names_a_mujoco_mjx_mismatch(hull_model, monkeypatch):
    """An MJX that reads a field this MuJoCo lacks (mujoco-mjx 3.17.0 on MuJoCo 4.1.0) gets a GGError naming both
    versions."""
    from mujoco import mjx

    from gg.types import GGError

    def put_model(m, **kwargs):
        raise AttributeError("'mujoco._structs.MjModel' object has no attribute 'geom_solmix'")

    monkeypatch.setattr(mjx, "put_model", put_model)
    with pytest.raises(GGError, match=rf"mujoco-mjx .* cannot read a MuJoCo {mujoco.__version__} model .*geom_solmix"):
        colliders.put_model(hull_model)
