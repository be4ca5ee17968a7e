"""Replacements for MJX's (JAX backend) narrow phase on mesh pairs, so that its contacts are MuJoCo C's.

MJX's own mesh colliders do not compute MuJoCo C's contacts (found by dumping both engines'
contact lists from the same state, experiments/sim_divergence.py's method; the cases and their
measurements are in docs/simulator.md, "Replacing MJX's mesh colliders"). Each replacement
follows C's rule, or is exact where C's answer is the exact one:

- sphere–mesh (the finger pads): `sphere_convex_contact`, the exact sphere–hull distance. A
  centre outside the hull is nearest to a face interior or an edge, one inside to the face
  plane it is least deep under. (MJX projects the centre onto the plane of the face of largest
  separation, moves it to an edge when it falls outside the polygon and guesses the sign from
  the centroid, which fails near hull vertices.)
- plane–mesh (object on the ground): `plane_convex_contacts`, C's `mjc_PlaneConvex`: the
  deepest hull vertex and the other vertices of the hull polygon at it that faces the plane most
  squarely (a polygon of more than 4 pruned to 4 by a walk for the largest quadrilateral), at
  any depth. (MJX keeps the hull vertices within 1 mm of the deepest.)
- hull faces: `put_model` here gives MJX MuJoCo C's own hull polygons and normals (`c_hull`),
  which are also what C's plane contacts are chosen by, instead of the faces MJX builds itself
  by merging triangles that trimesh calls coplanar (normals from three of their vertices).
- box–mesh (finger boxes, palm): `box_convex_contacts`, the exact least-overlap axis over box
  faces, hull faces and edge pairs, its supporting features, and then C's MultiCCD steps
  (`mjc_multicontact`): a box face and a hull polygon at the supporting features that face each
  other within ~5.1° give the polygon clipped by the face, along the *polygon's* normal
  (face-face), else edge-in-face, else one point. That face-face case is a finger pressing a
  slightly tilted facet, which carries much of a grasp's force. (MJX's `_sat_gaussmap` compares
  the best edge axis against the clipped manifold's shallowest point, falls back to an edge axis
  when the clipping finds no point, and fills all 4 slots of a one-point manifold with copies.)

Installing them patches MJX's collision table (`mujoco.mjx._src.collision_driver._COLLISION_FUNC`,
a private module: tests/sim/test_colliders.py checks each collider against MuJoCo C, so that an
MJX change that breaks them fails loudly). The table is process-wide and read when an MJX step
is traced, so the patch is explicit and reversible:

- `install()` puts the three colliders in (idempotent) and keeps the entries it replaced;
- `uninstall()` puts those entries back (idempotent), leaving MJX's table as it was;
- `installed()` is a context manager doing both around a block.

Functions already traced keep the colliders they were traced with. The MJX trial runner
(gg.sim.mjx_runner.MjxRunner) calls `install()` before it traces a trial; other code that steps
a `put_model` model with these hull arrays (benchmarks, experiments) installs them itself. Setting
the environment variable GG_STOCK_MJX_COLLIDERS=1 leaves MJX's own colliders and hull faces in
place (`install` does nothing; benchmarks/sim_throughput.py measures what the replacements cost).
"""

from __future__ import annotations

import contextlib
import os

import jax
import jax.numpy as jnp
import numpy as np

from gg.types import GGError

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


# MJX's box corners are product((-1, 1), repeat=3) * size: bit 4 is x, 2 is y, 1 is z
_BOX_EDGES = np.array([[(i, i | b) for i in range(8) if not i & b] for b in (4, 2, 1)])  # (3, 4, 2)


def _corner(sx: int, sy: int, sz: int) -> int:
    return 4 * (sx > 0) + 2 * (sy > 0) + (sz > 0)


# MuJoCo C's box faces (boxFace in engine_collision_gjk.c): +x, -x, +y, -y, +z, -z, each's corners
# clockwise about its outward normal, as MJX corner indices
_C_BOX_FACE = np.array([[_corner(*c) for c in f] for f in (
    ((1, 1, 1), (1, 1, -1), (1, -1, -1), (1, -1, 1)), ((-1, 1, -1), (-1, 1, 1), (-1, -1, 1), (-1, -1, -1)),
    ((-1, 1, -1), (1, 1, -1), (1, 1, 1), (-1, 1, 1)), ((-1, -1, 1), (1, -1, 1), (1, -1, -1), (-1, -1, -1)),
    ((-1, 1, 1), (1, 1, 1), (1, -1, 1), (-1, -1, 1)), ((1, 1, -1), (-1, 1, -1), (-1, -1, -1), (1, -1, -1)))])
_C_BOX_SIGN = np.array([1.0, -1.0] * 3)  # face f is on the sign _C_BOX_SIGN[f] side of axis f // 2
_AXIS_BIT = np.array([4, 2, 1])
# MultiCCD's tolerances in MuJoCo C (engine_collision_gjk.h): faces facing each other within
# ~5.1 degrees (cosine), an edge lying in a face within ~5.1 degrees (sine)
_FACE_TOL = 0.996
_EDGE_TOL = 0.0888
_IN_TOL = 1e-7  # m: a point this far outside a clipping side plane is still inside it


def _same_point(a: jax.Array, b: jax.Array) -> jax.Array:
    """Whether points a (..., 3) and b (..., 3) are the same (broadcast), m: hull arrays refer to
    vertices by their coordinates."""
    return jnp.all(jnp.abs(a - b) < 1e-9, axis=-1)


def _n_real(poly: jax.Array) -> jax.Array:
    """How many vertices the polygon row poly (V, 3) has: short rows repeat their last vertex."""
    same = jnp.all(jnp.abs(poly[:, None] - poly[None]) < 1e-12, axis=-1)
    return jnp.sum(jnp.argmax(same, axis=-1) == jnp.arange(poly.shape[0]))


def _compact(pts: jax.Array, keep: jax.Array, cap: int) -> tuple[jax.Array, jax.Array]:
    """The kept rows of pts (K, 3), in order, in a (cap, 3) array, and how many there are."""
    at = jnp.where(keep, jnp.cumsum(keep) - 1, cap)
    out = jnp.zeros((cap, 3), pts.dtype).at[at].set(pts, mode="drop")
    return out, jnp.minimum(jnp.sum(keep), cap)


def _clip_polygon(clip: jax.Array, n_clip: jax.Array, normal: jax.Array, subj: jax.Array, n_subj: jax.Array):
    """MuJoCo C's polygonClip (Sutherland-Hodgman): the polygon subj[:n_subj] clipped by the side
    planes of clip[:n_clip] (clockwise about `normal`, as C's faces are). Returns (cap, 3), count."""
    cap = subj.shape[0]
    poly, m = subj, n_subj
    for e in range(clip.shape[0]):
        a, b = clip[e], clip[(e + 1) % clip.shape[0]]
        b = jnp.where(e + 1 < n_clip, b, clip[0])
        pn = jnp.cross(b - a, normal)
        pn = pn / jnp.maximum(jnp.linalg.norm(pn), 1e-12)
        i = jnp.arange(cap)
        p, q = poly, poly[jnp.where(i + 1 < m, i + 1, 0)]
        in1, in2 = (p - a) @ pn > -_IN_TOL, (q - a) @ pn > -_IN_TOL
        valid = i < m
        tmp = (q - p) @ pn
        t = (pn @ a - p @ pn) / jnp.where(jnp.abs(tmp) > 1e-12, tmp, 1.0)
        cut = valid & (in1 != in2) & (jnp.abs(tmp) > 1e-12) & (t >= 0.0) & (t <= 1.0)
        pts = jnp.stack([p + t[:, None] * (q - p), q], axis=1).reshape(-1, 3)
        keep = jnp.stack([cut, valid & in2], axis=1).reshape(-1)
        new, m_new = _compact(pts, keep, cap)
        live = e < n_clip
        poly, m = jnp.where(live, new, poly), jnp.where(live, m_new, m)
    return poly, m


def _area4(h, a, b, c, d):
    return 0.5 * jnp.linalg.norm(jnp.cross(h[a] - h[c], h[b] - h[d]))


def _multiccd_hull4(h: jax.Array, n: jax.Array) -> jax.Array:
    """(4,) indices of a large-area quadrilateral in the polygon h[:n] (n > 4): MuJoCo C's hull4 walk
    of MultiCCD (engine_collision_gjk.c)."""

    def walk(st, which):
        def body(s):
            (a, q, m), _ = s
            nxt = q.at[which].set((q[which] + 1) % n)
            m_next = _area4(h, a, nxt[0], nxt[1], nxt[2])
            grow = m_next > m
            return (a, jnp.where(grow, nxt, q), jnp.where(grow, m_next, m)), grow

        return jax.lax.while_loop(lambda s: s[1], body, (st, True))[0]

    def d_body(s):  # advance d, and after each step c then b, while the area grows
        (a, q, m, res), _ = s
        nxt = q.at[2].set((q[2] + 1) % n)
        m_next = _area4(h, a, nxt[0], nxt[1], nxt[2])
        grow = m_next > m
        st = jax.lax.cond(grow, lambda z: walk(walk(z, 1), 0), lambda z: z, (a, jnp.where(grow, nxt, q), jnp.where(grow, m_next, m)))
        return (st[0], st[1], st[2], jnp.where(grow, jnp.concatenate([a[None], st[1]]), res)), grow

    def a_body(a, s):
        q, m, res = s
        st = jax.lax.while_loop(lambda z: z[1], d_body, ((a, q, m, res), True))[0]
        _, q, m, res = st
        b, c, d = q
        bump_b = b == a
        b = jnp.where(bump_b, (b + 1) % n, b)
        bump_c = bump_b & (c == b)
        c = jnp.where(bump_c, (c + 1) % n, c)
        d = jnp.where(bump_c & (d == c), (d + 1) % n, d)
        return jnp.stack([b, c, d]), m, res

    def run(_):
        q0, res0 = jnp.array([1, 2, 3]), jnp.array([0, 1, 2, 3])
        return jax.lax.fori_loop(0, n, a_body, (q0, _area4(h, 0, 1, 2, 3), res0))[2]

    return jax.lax.cond(n > 4, run, lambda _: jnp.array([0, 1, 2, 3]), None)


def _clip_contacts(clip, n_clip, normal, subj, n_subj, wit_dir, edge: jax.Array):
    """MuJoCo C's polygonClip end to end: clip, keep the points behind the clipping face, pick at
    most 4 (hull4; the two furthest apart when `edge`, a bool, says subj is an edge) and put each
    midway between the faces.

    Returns dist (4,) (1 where unused), pos (4, 3).
    """
    poly, m = _clip_polygon(clip, n_clip, normal, subj, n_subj)
    behind = ((poly - clip[0]) @ normal <= 0.0) & (jnp.arange(poly.shape[0]) < m)
    poly, m = _compact(poly, behind, poly.shape[0])
    i, j = jnp.triu_indices(poly.shape[0], 1)
    d2 = jnp.where((j < m), jnp.sum((poly[j] - poly[i]) ** 2, axis=1), -1.0)
    far = jnp.argmax(d2)
    pick_edge = jnp.array([i[far], j[far], 0, 0])
    sel = jnp.where(m > 4, _multiccd_hull4(poly, m), jnp.where(edge & (m > 2), pick_edge, jnp.arange(4)))
    count = jnp.where(m > 4, 4, jnp.where(edge & (m > 2), 2, jnp.minimum(m, 4)))
    v = poly[sel]
    w1 = v - ((v - clip[0]) @ normal)[:, None] * normal  # on the clipping face (witnessOnFace)
    dist = (w1 - v) @ wit_dir
    ok = jnp.arange(4) < count
    return jnp.where(ok, dist, 1.0), w1 - 0.5 * dist[:, None] * wit_dir


def box_convex_contacts(box_vert: jax.Array, hull):
    """Box–hull contacts as MuJoCo C makes them (EPA, then MultiCCD), in the hull's frame.

    The normal and depth: the axis of least overlap over the box's face normals, the hull's face
    normals and every cross product of a box edge direction with a hull edge (what C's EPA
    converges to for two polytopes). Its supporting features (a box face, edge or corner; a hull
    polygon, edge or vertex) then go through C's MultiCCD (`mjc_multicontact`): a box face and a
    hull polygon next to those features that face each other within ~5.1 degrees give a face-face
    manifold (the polygon clipped by the box face, normal the polygon's); failing that, a box edge
    lying in such a polygon, or a hull edge lying in such a box face (within ~5.1 degrees), gives
    that edge clipped by the face; otherwise one contact midway between the supports.

    Args:
        box_vert: (8, 3) box corners in MJX's order, m (the faces and normals follow from them).
        hull: MJX hull arrays: vert (N, 3), face (F, V, 3) ccw, face_normal (F, 3), edge (E, 2).

    Returns:
        dist: (4,) m, 1 in unused slots. pos: (4, 3) midway between the surfaces.
        n: (3,) unit normal from the box towards the hull.
    """
    from mujoco.mjx._src import math as mjx_math  # pylint: disable=import-outside-toplevel

    hv, he, hf, hn = hull.vert, hull.edge, hull.face, hull.face_normal
    nf, nvf = hn.shape[0], hf.shape[1]
    dirs = box_vert[jnp.array([4, 2, 1])] - box_vert[0]
    dirs = dirs / jnp.linalg.norm(dirs, axis=1, keepdims=True)
    hdir = hv[he[:, 1]] - hv[he[:, 0]]
    cross = jnp.cross(dirs[:, None], hdir[None]).reshape(-1, 3)  # (3E, 3): box direction major
    size = jnp.linalg.norm(cross, axis=1)
    axes = jnp.concatenate([dirs, hn, cross / jnp.maximum(size, 1e-12)[:, None]])
    valid = jnp.concatenate([jnp.ones(3 + nf, bool), size > 1e-6 * jnp.tile(jnp.linalg.norm(hdir, axis=1), 3)])
    pb, ph = box_vert @ axes.T, hv @ axes.T  # (8, A), (N, A)
    overlap = jnp.minimum(pb.max(0) - ph.min(0), ph.max(0) - pb.min(0))  # with the hull along +axis / -axis
    # parallel faces give the same depth on a box axis, a hull face and the edge crosses in that
    # plane: prefer box faces, then hull faces, so that float rounding cannot flip the choice
    bias = jnp.concatenate([jnp.zeros(3), jnp.full(nf, _TIE), jnp.full(cross.shape[0], 2 * _TIE)])
    k = jnp.argmin(jnp.where(valid, overlap, jnp.inf) + bias)
    # the chosen axis projected again: reading the depth and side out of `overlap` makes XLA write
    # out every (N, A) projection, which took 40 % of this function's time (vmapped, CPU)
    pbk, phk = box_vert @ axes[k], hv @ axes[k]
    o_pos, o_neg = pbk.max() - phk.min(), phk.max() - pbk.min()
    depth = jnp.minimum(o_pos, o_neg)
    n = jnp.where(o_pos <= o_neg, 1.0, -1.0) * axes[k]
    on_box, on_hull, on_edge = k < 3, (k >= 3) & (k < 3 + nf), k >= 3 + nf

    # the supporting features, as EPA ends on them: up to 3 corner / vertex indices and a dimension
    # (1 corner, 2 edge, 3 face)
    sign = box_vert @ n
    corner = jnp.argmax(sign)
    ax = jnp.clip(k, 0, 2)
    fb = 2 * ax + jnp.where(dirs[ax] @ n > 0, 0, 1)  # C's box face index of a box axis
    j = jnp.clip(k - 3 - nf, 0, cross.shape[0] - 1)
    be = jnp.asarray(_BOX_EDGES)[j // he.shape[0]]  # (4, 2) edges along the axis' box direction
    be = be[jnp.argmax(box_vert[be].sum(1) @ n)]
    box_sup = jnp.where(on_box, jnp.asarray(_C_BOX_FACE)[fb, :3], jnp.where(on_edge, be[jnp.array([0, 1, 1])], corner))
    box_dim = jnp.where(on_box, 3, jnp.where(on_edge, 2, 1))
    # the hull's supporting vertex, and the next lowest distinct one (its edge on an edge axis);
    # padded hulls repeat vertices
    h_low = hv @ n
    v0 = jnp.argmin(h_low)
    v1 = jnp.argmin(jnp.where(jnp.any(jnp.abs(hv - hv[v0]) > 1e-9, axis=1), h_low, jnp.inf))
    low = jnp.stack([v0, v1])
    fk = jnp.clip(k - 3, 0, nf - 1)
    pidx = jnp.argmax(_same_point(hf[fk][:, None], hv[None]), axis=-1)  # polygon fk's vertices
    hull_sup = jnp.where(on_hull, pidx[jnp.array([0, 1, 2])], jnp.where(on_edge, low[jnp.array([0, 1, 1])], low[0]))
    hull_dim = jnp.where(on_hull, 3, jnp.where(on_edge, 2, 1))
    at = _same_point(hf[:, :, None], hv[hull_sup][None, None])  # (F, V, 3): slot is support vertex

    # candidate face normals next to the features (boxNormals / meshNormals)
    bit = jnp.asarray(_AXIS_BIT)[jnp.arange(6) // 2]
    face_side = jnp.asarray(_C_BOX_SIGN)
    corner_side = jnp.where((box_sup[:, None] & bit[None]) > 0, 1.0, -1.0)  # (3, 6)
    box_cand = jnp.all(corner_side == face_side[None], axis=0)  # (6,) faces holding every support corner
    c_dir = dirs[jnp.arange(6) // 2] * face_side[:, None]  # (6, 3) C face normals
    poly_has = jnp.any(at, axis=1)  # (F, 3): polygon has support vertex
    hull_cand = jnp.where(on_hull, jnp.arange(nf) == fk, jnp.all(poly_has, axis=1))  # (F,)

    # face-face (alignedFaces): facing the contact, and most opposed within _FACE_TOL
    ok_b = box_cand & (c_dir @ n > _EDGE_TOL)
    ok_h = hull_cand & (hn @ n < -_EDGE_TOL)
    score = jnp.where(ok_b[:, None] & ok_h[None], c_dir @ hn.T, jnp.inf)  # (6, F)
    best = jnp.argmin(score)
    ffb, ffh = best // nf, best % nf
    face_face = score.reshape(-1)[best] < -_FACE_TOL

    cap = nvf + 4

    def c_poly(f):  # hull polygon f clockwise (C's order: our ccw row reversed), padded to cap
        nreal = _n_real(hf[f])
        s_ = jnp.arange(cap)
        return hf[f][jnp.where(s_ < nreal, nreal - 1 - s_, 0)], nreal

    def box_poly(f):
        return box_vert[jnp.asarray(_C_BOX_FACE)[f]]

    # edge-face (alignedFaceEdge): first face facing the contact with an edge in it within _EDGE_TOL
    def first_match(faces_ok, face_n, edges):  # faces (K,), (K, 3); edges (L, 3) unit (0 rows unused)
        hit = faces_ok[:, None] & (jnp.abs(face_n @ edges.T) < _EDGE_TOL) & (jnp.linalg.norm(edges, axis=1) > 0)[None]
        flat = jnp.argmax(hit.reshape(-1))
        return jnp.any(hit), flat // edges.shape[0], flat % edges.shape[0]

    def unit(v):
        return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-12)

    # box edges at its support: the edge itself, or the 3 at a corner
    b0 = box_vert[box_sup[0]]
    nbr = jnp.where(box_dim == 2, jnp.array([box_sup[1], box_sup[1], box_sup[1]]), box_sup[0] ^ jnp.asarray(_AXIS_BIT))
    b_end = box_vert[nbr]
    b_edges = unit(b_end - b0) * jnp.where((box_dim == 2) & (jnp.arange(3) > 0), 0.0, 1.0)[:, None]
    cond_a = (box_dim < 3) & jnp.any(hull_cand) & ((box_dim <= hull_dim) | ~jnp.any(box_cand))
    hit_a, fa, ea = first_match(hull_cand & (hn @ n < 0), hn, b_edges)
    # hull edges at its support: the edge itself, or one per polygon at the vertex (to the vertex before it)
    h0 = hv[hull_sup[0]]
    slot = jnp.argmax(at[:, :, 0], axis=1)  # (F,) where the vertex sits in each polygon
    prev = hf[jnp.arange(nf), jnp.where(slot > 0, slot - 1, nvf - 1)]  # the vertex before it (C's polyvert order)
    h_end = jnp.where(hull_dim == 2, jnp.broadcast_to(hv[hull_sup[1]], (nf, 3)), prev)
    h_on = jnp.where(hull_dim == 2, jnp.arange(nf) == 0, poly_has[:, 0])
    h_edges = unit(h_end - h0) * h_on[:, None]
    cond_b = ~cond_a & (hull_dim < 3)
    hit_b, fbb, eb = first_match(box_cand & (c_dir @ n > 0), c_dir, h_edges)

    # which of the three MultiCCD cases holds is known before any clipping, so one polygonClip runs
    # on the chosen case's arguments: clip polygon, its normal, subject polygon, witness direction
    use_a = ~face_face & cond_a & hit_a
    use_b = ~face_face & cond_b & hit_b
    clip_rows = max(nvf, 4)
    poly, n_poly = c_poly(jnp.where(use_a, fa, ffh))  # the hull polygon of the face-face or the A case
    face_b = jnp.where(face_face, ffb, fbb)
    clip = jnp.where(use_a, poly[:clip_rows], jnp.pad(box_poly(face_b), ((0, clip_rows - 4), (0, 0))))  # cap > clip_rows
    edge_a = jnp.zeros((cap, 3)).at[0].set(b0).at[1].set(b_end[ea])
    edge_b = jnp.zeros((cap, 3)).at[0].set(h0).at[1].set(h_end[eb])
    subj = jnp.where(face_face, poly, jnp.where(use_a, edge_a, edge_b))
    clip_n = jnp.where(use_a, hn[fa], c_dir[face_b])
    wit = jnp.where(face_face, hn[ffh], -clip_n)
    d_c, p_c = _clip_contacts(clip, jnp.where(use_a, n_poly, 4), clip_n, subj, jnp.where(face_face, n_poly, 2), wit, ~face_face)

    # one contact between the supports (what EPA alone gives)
    p_box, p_hull = mjx_math.closest_segment_to_segment_points(box_vert[be[0]], box_vert[be[1]], hv[low[0]], hv[low[1]])
    single = jnp.where(on_box, hv[low[0]] + 0.5 * depth * n, jnp.where(on_hull, box_vert[corner] - 0.5 * depth * n,
                                                                      0.5 * (p_box + p_hull)))
    d_1 = jnp.where(jnp.arange(4) == 0, -depth, 1.0)
    p_1 = jnp.tile(single, (4, 1))

    clipped = (face_face | use_a | use_b) & jnp.any(d_c <= 0.0)
    dist, pos = jnp.where(clipped, d_c, d_1), jnp.where(clipped, p_c, p_1)
    normal = jnp.where(clipped, jnp.where(face_face, -hn[ffh], jnp.where(use_a, -hn[fa], c_dir[fbb])), n)
    return jnp.where(depth < 0, jnp.ones(4), dist), pos, normal


def _box_convex(box, hull):
    from mujoco.mjx._src import math as mjx_math  # pylint: disable=import-outside-toplevel

    rot = hull.mat.T @ box.mat
    shift = hull.mat.T @ (box.pos - hull.pos)
    dist, pos, n = box_convex_contacts(shift + box.vert @ rot.T, hull)
    return dist, hull.pos + pos @ hull.mat.T, jnp.stack([mjx_math.make_frame(hull.mat @ n)] * 4)


def _hull4(p: jax.Array, n: jax.Array, a: jax.Array) -> jax.Array:
    """Offsets (3,) from the anchor `a` of the polygon p[:n] (ccw) of the other three corners of the
    largest quadrilateral through p[a], found by MuJoCo C's own walk (hull4f in mjc_PlaneConvex)."""

    def area(b, c, d):  # quad (a, a+b, a+c, a+d), offsets mod n
        return _area4(p, a, (a + b) % n, (a + c) % n, (a + d) % n)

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
    at_v0 = _same_point(face, v0)  # (F, V)
    fi = jnp.argmin(jnp.where(jnp.any(at_v0, axis=1), face_normal @ up, jnp.inf))
    poly = face[fi]
    # the polygon's own vertices as indices into vert; its n real ones come first, then repeats
    idx = jnp.argmin(jnp.sum((poly[:, None] - vert[None]) ** 2, axis=-1), axis=1)  # (V,)
    n = _n_real(poly)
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
    """`mjx.put_model(m)` with every mesh's hull arrays from MuJoCo C's polygons (`c_hull`), which
    gg's colliders read: step the model with them installed (`install` / `installed`)."""
    mx = mjx_put_model(m)
    if using_stock():
        return mx
    hulls = tuple(c_hull(m, i) for i in range(m.nmesh))
    return mx.tree_replace({"_impl.mesh_convex": hulls})


def mjx_put_model(m, **kwargs):
    """`mjx.put_model(m, **kwargs)`, with a clear error when the installed MJX cannot read this
    MuJoCo's model (mujoco-mjx 3.17.0 reads fields that MuJoCo 4.1.0 no longer has, e.g.
    `geom_solmix`, and fails with a bare AttributeError)."""
    import mujoco  # pylint: disable=import-outside-toplevel
    from importlib import metadata  # pylint: disable=import-outside-toplevel
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    try:
        return mjx.put_model(m, **kwargs)
    except AttributeError as e:
        raise GGError(
            f"mujoco-mjx {metadata.version('mujoco-mjx')} cannot read a MuJoCo {mujoco.__version__} model "
            f"({e}); install a matching pair, e.g. pip install 'mujoco<4.1' 'mujoco-mjx<4' "
            "(gg is tested with mujoco 4.0.1 and mujoco-mjx 3.17.0)"
        ) from e


def using_stock() -> bool:
    """Whether GG_STOCK_MJX_COLLIDERS=1 asks for MJX's own colliders and hull faces (a benchmark baseline)."""
    return os.environ.get("GG_STOCK_MJX_COLLIDERS") == "1"


_INSTALLED: dict = {}  # (geom type, geom type) -> gg's collider, while installed
_REPLACED: dict = {}  # (geom type, geom type) -> MJX's entry that install() replaced (absent: none was there)
_MISSING = object()


def _colliders() -> dict:
    """gg's three colliders, keyed by MJX geom-type pair (made once, so that each keeps its identity)."""
    if not _COLLIDERS:
        from mujoco.mjx._src.collision_convex import collider  # pylint: disable=import-outside-toplevel
        from mujoco.mjx._src.types import GeomType  # pylint: disable=import-outside-toplevel

        _COLLIDERS[(GeomType.SPHERE, GeomType.MESH)] = collider(ncon=1)(_sphere_convex)
        _COLLIDERS[(GeomType.BOX, GeomType.MESH)] = collider(ncon=4)(_box_convex)
        _COLLIDERS[(GeomType.PLANE, GeomType.MESH)] = collider(ncon=4)(_plane_convex)
    return _COLLIDERS


_COLLIDERS: dict = {}


def install() -> None:
    """Put gg's sphere–mesh, box–mesh and plane–mesh colliders into MJX's collision table.

    Idempotent; a no-op under GG_STOCK_MJX_COLLIDERS=1. Functions traced afterwards use them;
    `uninstall` restores the entries replaced here.
    """
    if _INSTALLED or using_stock():
        return
    from mujoco.mjx._src import collision_driver  # pylint: disable=import-outside-toplevel

    table = collision_driver._COLLISION_FUNC  # pylint: disable=protected-access
    ours = _colliders()
    _REPLACED.clear()
    _REPLACED.update({k: table.get(k, _MISSING) for k in ours})
    table.update(ours)
    _INSTALLED.update(ours)


def uninstall() -> None:
    """Put back the MJX collision-table entries `install` replaced (idempotent)."""
    if not _INSTALLED:
        return
    from mujoco.mjx._src import collision_driver  # pylint: disable=import-outside-toplevel

    table = collision_driver._COLLISION_FUNC  # pylint: disable=protected-access
    for k, old in _REPLACED.items():
        if old is _MISSING:
            table.pop(k, None)
        else:
            table[k] = old
    _REPLACED.clear()
    _INSTALLED.clear()


def is_installed() -> bool:
    """Whether gg's colliders are in MJX's collision table now."""
    return bool(_INSTALLED)


@contextlib.contextmanager
def installed():
    """`install()` for the block, then back to the table as it was before it (uninstalled only if it was not
    installed on entry)."""
    was = is_installed()
    install()
    try:
        yield
    finally:
        if not was:
            uninstall()
