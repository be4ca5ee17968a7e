"""Replacements for MJX's (JAX backend) narrow phase on mesh pairs, so that its contacts are MuJoCo C's.

Found by dumping both engines' contact lists from the same state (experiments/sim_divergence.py's
method; trials of experiments/sim_agreement.py's GG-CNN+ set, mujoco-mjx 3.17.0 vs MuJoCo 4.0.1):

- sphere–mesh (the finger pads). MJX's `_sphere_convex` takes the hull face of largest
  separation, projects the sphere centre onto its plane and, when the projection falls outside
  the polygon, moves it to the edge whose side plane is nearest; the sign is then guessed from
  the centroid. Near a hull vertex both steps can fail: a pad that C found 0.38 mm deep came
  back 25.8 mm deep with a normal 60° off, all through one carry, and spun the held object
  (one-step velocity error 2.7 rad/s). `sphere_convex_contact` is exact: an outside centre is
  nearest to a face interior or an edge, an inside one to the face plane it is least deep under.
- plane–mesh (object on the ground). MJX keeps the hull vertices within 1 mm of the deepest;
  C (`mjc_PlaneConvex`) keeps the deepest vertex and the other vertices of the hull polygon at
  it that faces the plane most squarely (a polygon of more than 4 pruned to 4 by a walk for the
  largest quadrilateral), at any depth. A tilted object therefore had 1-2 ground contacts in MJX
  where C had 3-4 (50 of 200 random placements differed; `plane_convex_contacts`: none).
- hull faces. MJX's `put_model` builds each hull's faces itself, merging triangles that trimesh
  calls coplanar (up to ~0.8° apart) and taking a face's normal from three of its vertices: on
  the decimated random_urdfs hulls faces ended up to 13 mm off their planes (random_urdfs/420),
  and every face-based contact off by as much. `put_model` here gives MJX MuJoCo C's own
  polygons and normals instead (`c_hull`; planar to 0.1 mm on these objects), which is also
  what C's plane contacts are chosen by.
- box–mesh (finger boxes, palm). MJX's `_sat_gaussmap` compares the best edge axis against the
  clipped face manifold's shallowest point rather than the face axis's depth, and falls back to
  an edge axis whenever the clipping finds no point: a finger 1.8 mm into a hull came back 4.1
  mm along a normal 16° off (34 of 300 random placements off in normal); and a single-point
  manifold fills all 4 slots with copies of one point, four springs where C has one.
  `box_convex_contacts` takes the exact least-overlap axis over box faces, hull faces and edge
  pairs, MJX's own polygon clipping for face contacts, and counts repeated points once.

`install()` puts the three colliders into MJX's collision table (`mujoco.mjx._src.collision_driver`, a
private module: tests/sim/test_colliders.py checks each against MuJoCo C, so that an MJX change
that breaks them fails loudly). It must run before the first MJX step is traced; `put_model`,
with which gg.sim.mjcf builds the trials' MJX models, calls it. Setting the
environment variable GG_STOCK_MJX_COLLIDERS=1 leaves MJX's own colliders and hull faces in place
(benchmarks/sim_throughput.py measures what the replacements cost that way).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

_DUP_TOL = 1e-6  # m: contact points closer than this are one point
_TIE = 1e-6  # m: depths closer than this are a tie between separating axes


def _closest_on_segments(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """(E, 3) closest points to p (3,) on the segments a -> b (E, 3); zero-length ones are a."""
    ab = b - a
    t = jnp.einsum("ei,ei->e", p - a, ab) / jnp.maximum(jnp.einsum("ei,ei->e", ab, ab), 1e-18)
    return a + jnp.clip(t, 0.0, 1.0)[:, None] * ab


def sphere_convex_contact(centre: jax.Array, radius: jax.Array, convex):
    """Contact of a sphere with a convex polytope, both in the polytope's frame.

    Args:
        centre: (3,) sphere centre, m. radius: () m.
        convex: MJX's hull arrays (ConvexInfo or ConvexMesh): vert (N, 3) m; face (F, V, 3),
            ccw polygons whose short rows repeat their last vertex; face_normal (F, 3), outward
            unit normals; edge (E, 2) vertex indices.

    Returns:
        dist: () signed distance between the surfaces, m (negative: penetration).
        pos: (3,) contact point, midway between the two surfaces.
        n: (3,) unit normal from the sphere towards the polytope.
    """
    face, normal = convex.face, convex.face_normal
    plane = jnp.einsum("fi,fi->f", centre - face[:, 0], normal)  # height above each face plane
    outside = jnp.any(plane > 0.0)
    # a face whose plane the centre is above and whose polygon holds its projection: nearest at the foot
    foot = centre[None] - plane[:, None] * normal
    a, b = face, jnp.roll(face, -1, axis=1)
    side = jnp.cross(b - a, normal[:, None])  # outward in-plane edge normals (zero for repeated vertices)
    over = (plane > 0.0) & jnp.all(jnp.einsum("fvi,fvi->fv", foot[:, None] - a, side) <= 0.0, axis=1)
    face_gap = jnp.where(over, plane, jnp.inf)
    # otherwise the nearest point of the hull lies on an edge
    edge_pts = _closest_on_segments(centre, convex.vert[convex.edge[:, 0]], convex.vert[convex.edge[:, 1]])
    edge_gap = jnp.sqrt(jnp.sum((edge_pts - centre) ** 2, axis=1))
    kf, ke = jnp.argmin(face_gap), jnp.argmin(edge_gap)
    on_face = face_gap[kf] <= edge_gap[ke]
    d_out = jnp.where(on_face, face_gap[kf], edge_gap[ke])
    p_out = jnp.where(on_face, foot[kf], edge_pts[ke])
    n_out = jnp.where(on_face, -normal[kf], (p_out - centre) / jnp.maximum(d_out, 1e-12))
    k_in = jnp.argmax(plane)  # inside: the face plane the centre is least deep under
    d = jnp.where(outside, d_out, plane[k_in])
    n = jnp.where(outside, n_out, -normal[k_in])
    surface = jnp.where(outside, p_out, foot[k_in])
    pos = 0.5 * (surface + centre + radius * n)
    return d - radius, pos, n


def _sphere_convex(sphere, convex):
    from mujoco.mjx._src import math as mjx_math  # pylint: disable=import-outside-toplevel

    centre = convex.mat.T @ (sphere.pos - convex.pos)
    dist, pos, n = sphere_convex_contact(centre, sphere.size[0], convex)
    return dist, convex.mat @ pos + convex.pos, mjx_math.make_frame(convex.mat @ n)


def dedupe_contacts(dist: jax.Array, pos: jax.Array) -> jax.Array:
    """dist (K,) with every contact that repeats an earlier one's point (pos (K, 3), m) set to 1 (inactive)."""
    close = jnp.sum((pos[:, None] - pos[None]) ** 2, axis=-1) < _DUP_TOL**2
    earlier = jnp.tril(close, k=-1) & (dist[None] < 0.0)
    return jnp.where(jnp.any(earlier, axis=1), jnp.ones_like(dist), dist)


def _pad_faces(face: jax.Array, n: int) -> jax.Array:
    return jnp.pad(face, ((0, 0), (0, n - face.shape[1]), (0, 0)), mode="edge") if face.shape[1] < n else face


# MJX's box corners are product((-1, 1), repeat=3) * size: bit 4 is x, 2 is y, 1 is z
_BOX_EDGES = np.array([[(i, i | b) for i in range(8) if not i & b] for b in (4, 2, 1)])  # (3, 4, 2)


def box_convex_contacts(box_vert: jax.Array, box_face: jax.Array, box_normal: jax.Array, hull):
    """Box–hull contacts by an exact separating-axis test, in the hull's frame.

    The axis of least overlap over the box's face normals, the hull's face normals and every
    cross product of a box edge direction with a hull edge is the contact normal and depth
    (what MuJoCo C's EPA finds for two polytopes). A face axis takes the manifold of the
    reference face (of the two shapes' faces most opposed along the normal, the one more
    parallel to it) clipped against the other (MJX's own clipping); an edge axis gives one
    point, midway between the closest points of the box edge and the hull edge.

    Args:
        box_vert: (8, 3) box corners in MJX's order, m. box_face: (6, 4, 3) ccw faces.
        box_normal: (6, 3) outward face normals.
        hull: MJX hull arrays: vert (N, 3), face (F, V, 3), face_normal (F, 3), edge (E, 2).

    Returns:
        dist: (4,) m, 1 in unused slots. pos: (4, 3) midway between the surfaces.
        n: (3,) unit normal from the box towards the hull.
    """
    from mujoco.mjx._src import collision_convex, math as mjx_math  # pylint: disable=import-outside-toplevel

    hv, he, nf = hull.vert, hull.edge, hull.face_normal.shape[0]
    dirs = box_vert[jnp.array([4, 2, 1])] - box_vert[0]
    dirs = dirs / jnp.linalg.norm(dirs, axis=1, keepdims=True)
    hdir = hv[he[:, 1]] - hv[he[:, 0]]
    cross = jnp.cross(dirs[:, None], hdir[None]).reshape(-1, 3)  # (3E, 3): box direction major
    size = jnp.linalg.norm(cross, axis=1)
    axes = jnp.concatenate([dirs, hull.face_normal, cross / jnp.maximum(size, 1e-12)[:, None]])
    valid = jnp.concatenate([jnp.ones(3 + nf, bool), size > 1e-6 * jnp.tile(jnp.linalg.norm(hdir, axis=1), 3)])
    pb, ph = box_vert @ axes.T, hv @ axes.T  # (8, A), (N, A)
    o_pos, o_neg = pb.max(0) - ph.min(0), ph.max(0) - pb.min(0)  # overlap with the hull along +axis / -axis
    overlap = jnp.where(valid, jnp.minimum(o_pos, o_neg), jnp.inf)
    # parallel faces give the same depth on a box axis, a hull face and the edge crosses in that
    # plane: prefer box faces, then hull faces, so that float rounding cannot flip the choice
    # (or fall to an edge axis and a single point)
    bias = jnp.concatenate([jnp.zeros(3), jnp.full(nf, _TIE), jnp.full(cross.shape[0], 2 * _TIE)])
    k = jnp.argmin(overlap + bias)
    depth = overlap[k]
    n = jnp.where(o_pos[k] <= o_neg[k], 1.0, -1.0) * axes[k]

    nv = max(box_face.shape[1], hull.face.shape[1])
    bf, hf = _pad_faces(box_face, nv), _pad_faces(hull.face, nv)
    ib, ih = jnp.argmax(box_normal @ n), jnp.argmin(hull.face_normal @ n)
    box_ref = box_normal[ib] @ n >= -(hull.face_normal[ih] @ n) - 1e-4  # parallel faces: the box face
    dist, pos, _ = collision_convex._create_contact_manifold(  # pylint: disable=protected-access
        jnp.where(box_ref, bf[ib], hf[ih]), jnp.where(box_ref, hf[ih], bf[ib]),
        jnp.where(box_ref, box_normal[ib], hull.face_normal[ih]), jnp.where(box_ref, hull.face_normal[ih], box_normal[ib]),
        -n)
    # the manifold's points lie on the reference face; MuJoCo's contact point is midway
    pos = pos + 0.5 * jnp.where(box_ref, 1.0, -1.0) * dist[:, None] * n
    dist = dedupe_contacts(dist, pos)
    # a clipping that found no point (faces barely overlapping): one contact between the supports
    support = 0.5 * (box_vert[jnp.argmax(box_vert @ n)] + hv[jnp.argmin(hv @ n)])
    empty = jnp.all(dist > 0)
    dist = jnp.where(empty, jnp.array([-depth, 1.0, 1.0, 1.0]), dist)
    pos = jnp.where(empty, jnp.tile(support, (4, 1)), pos)

    j = jnp.clip(k - 3 - nf, 0, 3 * he.shape[0] - 1)
    bi, hi = j // he.shape[0], j % he.shape[0]
    box_edges = box_vert[jnp.asarray(_BOX_EDGES)[bi]]  # (4, 2, 3) box edges along direction bi
    b0, b1 = box_edges[jnp.argmax(box_edges.sum(1) @ n)]  # the one furthest towards the hull
    p_box, p_hull = mjx_math.closest_segment_to_segment_points(b0, b1, hv[he[hi, 0]], hv[he[hi, 1]])
    on_edge = k >= 3 + nf
    dist = jnp.where(on_edge, jnp.array([-depth, 1.0, 1.0, 1.0]), dist)
    pos = jnp.where(on_edge, jnp.tile(0.5 * (p_box + p_hull), (4, 1)), pos)
    return jnp.where(depth < 0, jnp.ones(4), dist), pos, n


def _box_convex(box, hull):
    from mujoco.mjx._src import math as mjx_math  # pylint: disable=import-outside-toplevel

    rot = hull.mat.T @ box.mat
    shift = hull.mat.T @ (box.pos - hull.pos)
    dist, pos, n = box_convex_contacts(shift + box.vert @ rot.T, shift + box.face @ rot.T, box.face_normal @ rot.T, hull)
    return dist, hull.pos + pos @ hull.mat.T, jnp.stack([mjx_math.make_frame(hull.mat @ n)] * 4)


def _hull4(p: jax.Array, n: jax.Array, a: jax.Array) -> jax.Array:
    """Offsets (3,) from the anchor `a` of the polygon p[:n] (ccw) of the other three corners of the
    largest quadrilateral through p[a], found by MuJoCo C's own walk (hull4f in mjc_PlaneConvex)."""

    def area(b, c, d):  # quad (a, a+b, a+c, a+d), offsets mod n
        q = lambda j: p[(a + j) % n]  # noqa: E731
        return 0.5 * jnp.linalg.norm(jnp.cross(q(c) - q(0), q(d) - q(b)))

    def walk(state, which):  # advance corner `which` while the area grows
        def body(st):
            (b, c, d, m), _ = st
            nxt = [b, c, d]
            nxt[which] = nxt[which] + 1
            m_next = area(*nxt)
            grow = (m_next > m) & (nxt[which] < n)
            new = tuple(jnp.where(grow, x, y) for x, y in zip(nxt, (b, c, d)))
            return (new + (jnp.where(grow, m_next, m),), grow)

        return jax.lax.while_loop(lambda st: st[1], body, (state, True))[0]

    def outer_body(st):
        (b, c, d, m), _ = st
        d_next = d + 1
        m_next = area(b, c, d_next)
        grow = (m_next > m) & (d_next < n)
        state = (b, c, jnp.where(grow, d_next, d), jnp.where(grow, m_next, m))
        state = jax.lax.cond(grow, lambda s_: walk(walk(s_, 1), 0), lambda s_: s_, state)
        return state, grow

    one = jnp.asarray(1)
    start = (one, one + 1, one + 2, area(one, one + 1, one + 2))
    b, c, d, _ = jax.lax.cond(n > 4, lambda s_: jax.lax.while_loop(lambda st: st[1], outer_body, (s_, True))[0],
                              lambda s_: s_, start)
    return jnp.stack([b, c, d])


def plane_convex_contacts(height: jax.Array, vert: jax.Array, face: jax.Array, face_normal: jax.Array, up: jax.Array):
    """MuJoCo C's plane–mesh contacts (mjc_PlaneConvex), in the mesh's frame.

    The deepest vertex, plus the other vertices of the hull face at it that faces the plane
    most squarely (pruned to 4 points of large area), each kept if it is below the plane and
    below the mesh centre. MJX's own `plane_convex` instead keeps vertices within 1 mm of the
    deepest one, so a tilted object standing on an edge gets 1-2 contacts where C gives 3-4.

    Args:
        height: (N,) height of each hull vertex above the plane, m. vert: (N, 3), m.
        face: (F, V, 3) ccw polygons (short rows repeat their last vertex). face_normal: (F, 3).
        up: (3,) the plane normal in the mesh frame.

    Returns:
        (4,) indices into vert and (4,) bool, which of them are contacts.
    """
    k = jnp.argmin(height)
    v0 = vert[k]
    at_v0 = jnp.all(jnp.abs(face - v0) < 1e-9, axis=-1)  # (F, V)
    fi = jnp.argmin(jnp.where(jnp.any(at_v0, axis=1), face_normal @ up, jnp.inf))
    poly = face[fi]
    # the polygon's own vertices as indices into vert; its n real ones come first, then repeats
    idx = jnp.argmin(jnp.sum((poly[:, None] - vert[None]) ** 2, axis=-1), axis=1)  # (V,)
    n = jnp.sum(jnp.sum(jnp.tril(idx[:, None] == idx[None], k=-1), axis=1) == 0)
    a = jnp.argmax(idx == k)
    sel = _hull4(vert[idx], n, a)
    ok = jnp.arange(1, 4) < n  # a triangle has 2 more points, not 3
    sel = (a + sel) % n
    ids = idx[sel]
    ok = ok & (height[ids] <= 0.0) & (vert[ids] @ up <= 0.0)
    return jnp.concatenate([k[None], ids]), jnp.concatenate([jnp.array([True]), ok])


def _plane_convex(plane, convex):
    from mujoco.mjx._src import math as mjx_math  # pylint: disable=import-outside-toplevel

    up = convex.mat.T @ plane.mat[:, 2]
    height = (convex.vert - convex.mat.T @ (plane.pos - convex.pos)) @ up
    ids, ok = plane_convex_contacts(height, convex.vert, convex.face, convex.face_normal, up)
    dist = jnp.where(ok, height[ids], 1.0)
    pos = convex.pos + convex.vert[ids] @ convex.mat.T - 0.5 * dist[:, None] * plane.mat[:, 2]
    return dist, pos, jnp.stack([mjx_math.make_frame(plane.mat[:, 2])] * 4)


def c_hull(m, data_id: int):
    """MJX's hull arrays (mjx ConvexMesh) for mesh `data_id` of MjModel `m`, built from MuJoCo C's own polygons.

    MJX's `put_model` builds each hull's faces itself, merging adjacent triangles that trimesh
    calls coplanar (up to about 0.8° apart) and taking each face's normal from three of its
    vertices: on the decimated random_urdfs hulls that left faces up to 13 mm off their planes
    (random_urdfs/420), and every face-based contact off by as much. MuJoCo C keeps its own
    polygons (`mesh_poly*`, planar to 0.1 mm here, with their normals), and its plane–mesh
    contacts are chosen by them; using the same polygons in MJX makes the plane contacts C's and
    the face planes right. Vertices are the mesh's own (`mesh_vert`, already the hull's).
    """
    from mujoco.mjx._src import mesh  # pylint: disable=import-outside-toplevel
    from mujoco.mjx._src.types import ConvexMesh  # pylint: disable=import-outside-toplevel

    va, nv = int(m.mesh_vertadr[data_id]), int(m.mesh_vertnum[data_id])
    pa, npoly = int(m.mesh_polyadr[data_id]), int(m.mesh_polynum[data_id])
    if npoly == 0:
        raise ValueError(f"mesh {data_id} has no polygons")
    vert = np.asarray(m.mesh_vert[va:va + nv], np.float64)
    polys, normals = [], np.asarray(m.mesh_polynormal[pa:pa + npoly], np.float64)
    for k in range(pa, pa + npoly):
        adr, n = int(m.mesh_polyvertadr[k]), int(m.mesh_polyvertnum[k])
        ids = np.asarray(m.mesh_polyvert[adr:adr + n])
        p0 = vert[ids]
        if np.cross(p0[1] - p0[0], p0[-1] - p0[0]) @ normals[k - pa] < 0:  # MJX wants ccw about the normal
            ids = ids[::-1]
        polys.append(ids)
    width = max(len(i) for i in polys)
    face = np.stack([np.pad(i, (0, width - len(i)), mode="edge") for i in polys])
    edge, edge_face_normal = mesh._get_edge_normals(face, normals)  # pylint: disable=protected-access
    c = ConvexMesh(vert=vert, face=vert[face], face_normal=normals, edge=edge,
                   edge_face_normal=edge_face_normal)
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32 if x.dtype.kind == "f" else jnp.int32), c)


def put_model(m):
    """`mjx.put_model(m)` with every mesh's hull arrays from MuJoCo C's polygons (`c_hull`), and
    gg's colliders installed (`install`), which read those arrays."""
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    mx = mjx.put_model(m)
    if using_stock():
        return mx
    install()
    hulls = tuple(c_hull(m, i) for i in range(m.nmesh))
    return mx.tree_replace({"_impl.mesh_convex": hulls})


def using_stock() -> bool:
    """Whether GG_STOCK_MJX_COLLIDERS=1 asks for MJX's own colliders and hull faces (a benchmark baseline)."""
    return os.environ.get("GG_STOCK_MJX_COLLIDERS") == "1"


_INSTALLED: dict = {}  # (geom type, geom type) -> the collider put into MJX's table


def install() -> None:
    """Put gg's sphere–mesh, box–mesh and plane–mesh colliders into MJX's collision table (idempotent)."""
    if _INSTALLED or using_stock():
        return
    from mujoco.mjx._src import collision_driver  # pylint: disable=import-outside-toplevel
    from mujoco.mjx._src.collision_convex import collider  # pylint: disable=import-outside-toplevel
    from mujoco.mjx._src.types import GeomType  # pylint: disable=import-outside-toplevel

    _INSTALLED[(GeomType.SPHERE, GeomType.MESH)] = collider(ncon=1)(_sphere_convex)
    _INSTALLED[(GeomType.BOX, GeomType.MESH)] = collider(ncon=4)(_box_convex)
    _INSTALLED[(GeomType.PLANE, GeomType.MESH)] = collider(ncon=4)(_plane_convex)
    collision_driver._COLLISION_FUNC.update(_INSTALLED)  # pylint: disable=protected-access
