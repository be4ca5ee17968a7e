"""MJCF for grasp trials: ground, bin, mocap-driven two-jaw gripper and one object.

World (metres, z up): the ground plane z = 0; the object's scenes lie around the origin; a bin
of 1 × 1 m inner floor (the ground itself) with 0.2 m high, 1 cm thick box walls centred at
`WorldSpec.bin_center` (default 2 m from the origin along +x). The gripper (gg.sim.gripper) is
a free body driven by a mocap body through a weld constraint, gravity-compensated; its two
fingers are slide joints with force-limited position servos. The object is a free body with
one mesh geom per convex piece and an explicit inertial (mass, centre of mass at the body
origin, inertia of the union of pieces at uniform density).

Contact filtering (contype/conaffinity bits) keeps only the pairs that matter: object–palm,
object–finger pads (spheres, `gg.sim.gripper`), object–finger boxes (a backstop behind the
pads), object–ground, object–bin walls, and palm/fingers–ground (so a grasp cannot drive the
jaws through the floor). Gripper–bin and finger–finger pairs do not exist. Each object piece
therefore has 7 box partners (palm, 2 fingers, 4 walls; 4 contact slots each), 8 pad spheres
(1 slot each) and the ground.

MJX evaluates every candidate pair's contact slots every step, so two MJX-only culls are on by
default (MuJoCo C ignores both and uses its own broadphase): `max_geom_pairs = 8` keeps, per
piece and geom-type group, the 8 nearest partners by bounding-sphere distance. It must be at
least the number of pad spheres, since all 8 of a piece's sphere pairs form one group and an
off-centre grasp has one pad much nearer than the other (with 12 spheres and a cap of 6, the far
pad's spheres were culled); for the 7 boxes it is no cull. `max_contact_points = 32` keeps the
32 most penetrating contacts of a world for the solver (contacts with positive distance carry
no force anyway). Both change results only if more partners or contacts than that are really in
touch, which the MJX-vs-C agreement run checks.

Solver defaults: elliptic friction cone, impratio 1, Newton, implicitfast, dt = 2 ms,
4 iterations, 8 line-search iterations, condim 3, no margins (MJX rejects margins on mesh
pairs). A dummy material makes `mjx.ray` usable on the model. Why impratio 1: higher ratios made
the light (0.1 kg) random_urdfs objects unstable in both engines, at the price of a few mm of
creep of a held object; why dt = 2 ms (twice the steps of 4 ms): at 4 ms MJX and MuJoCo C gave
the same verdict too rarely. The drop tests and agreement figures behind both are in
docs/simulator.md ("Solver options", "The time step").

Pads and colliders. The finger pads are sphere grids (gg.sim.gripper) and the trials' MJX
models collide mesh pairs with gg.sim.colliders' replacements (checked against MuJoCo C in
tests/sim/test_colliders.py), both so that MJX computes MuJoCo C's contacts: with flat box
pads and MJX's own mesh colliders the engines disagreed on many verdicts. The measurements, and
the agreement of the engines now, are in docs/simulator.md ("The gripper", "MJX against
MuJoCo C: agreement", "Replacing MJX's mesh colliders").

Many objects in one compiled MJX program (one compile serving a library of objects). MJX-JAX keys
its collision functions on geom types and mesh ids, and reads each mesh's convex hull from
`Model._impl.mesh_convex[mesh_id]`, a `ConvexMesh` of jax arrays (vert (V, 3), face
(F, Fv, 3), face_normal (F, 3), edge (E, 2), edge_face_normal (E, 2, 3)) whose *shapes* are
static but whose *values* are ordinary traced arrays. So one program can serve many objects:
`make_object_batch` builds each object's model with the same number of piece slots P
(unused slots hold a 2 mm cube buried inside piece 0, which never touches anything), pads
every hull's arrays to common sizes by repeating the last vertex / face / edge (MJX's own
support, SAT and manifold code take the first maximum, so repeated entries change no result),
and stacks every model field that differs between objects (geom poses and sizes, masses,
inertias, invweights, mean inertia, hulls). `jax.vmap` over trials then takes those fields
with in_axes 0, as MuJoCo Playground's domain randomisation does. Fields that differ but are
static numpy (mesh_vert, mesh_face ... used only by ray casting, not by collision) keep the
template's values: do not ray-cast with a batched model. One compile per (P, V, F, Fv, E)
structure; `gg.sim.trials` buckets objects by piece count so that a library needs a handful
of compiles instead of one per object, at the price of padded contact slots.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import mujoco
import numpy as np

from gg.sim import colliders
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.sim.types import SimObject
from gg.types import GGError

# contype / conaffinity bits
_OBJ, _GRIP, _GROUND, _BIN = 1, 2, 4, 8
OBJECT_FRICTION = 0.5
GROUND_FRICTION = 0.5
_DUMMY_HALF = 0.001  # m, half size of the cube filling unused piece slots


@dataclasses.dataclass(frozen=True)
class WorldSpec:
    """Physics options and the static world.

    timestep: s. iterations / ls_iterations: solver iterations. cone: "elliptic" | "pyramidal".
    impratio: friction-to-normal impedance ratio. integrator: "implicitfast" | "Euler".
    bin_center: (x, y) of the bin, m. bin_half: half inner width, m. wall_height,
    wall_thickness: m. gravity: m/s², along -z.
    max_geom_pairs, max_contact_points: MJX-only contact culling (MuJoCo C ignores them and
    keeps its own broadphase); None disables. See the module docstring.
    warp_contacts: contact buffer per world of MJX's Warp implementation (run_trials
    backend "warp", which does not cull); None: 32 + 8 per object piece.
    """

    timestep: float = 0.002
    iterations: int = 4
    ls_iterations: int = 8
    cone: str = "elliptic"
    impratio: float = 1.0
    integrator: str = "implicitfast"
    solver: str = "Newton"
    bin_center: tuple[float, float] = (2.0, 0.0)
    bin_half: float = 0.5
    wall_height: float = 0.2
    wall_thickness: float = 0.01
    gravity: float = 9.81
    max_geom_pairs: int | None = 8
    max_contact_points: int | None = 32
    warp_contacts: int | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_WORLD = WorldSpec()


def _fmt(a) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(a))


def object_inertia(obj: SimObject) -> np.ndarray:
    """(3, 3) inertia tensor (kg m²) of `obj` about its body origin (the centre of mass).

    Uniform density over the union of pieces (overlaps counted twice), scaled to obj.mass.
    """
    import trimesh  # pylint: disable=import-outside-toplevel

    total, vol = np.zeros((3, 3)), 0.0
    for v, f in obj.pieces:
        m = trimesh.Trimesh(v.astype(np.float64), f, process=False)
        if m.volume < 0:
            m.invert()
        # trimesh: moment of inertia at the piece's own COM for unit density; shift to origin
        c = m.center_mass
        i_c = m.moment_inertia * 1.0  # density 1 -> mass = volume
        total += i_c + m.volume * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        vol += m.volume
    inertia = total * (obj.mass / vol)
    # keep it physically valid for flat pieces
    w, q = np.linalg.eigh(0.5 * (inertia + inertia.T))
    w = np.maximum(w, 1e-9)
    return (q * w) @ q.T


def _dummy_piece(obj: SimObject) -> tuple[np.ndarray, np.ndarray]:
    v0 = obj.pieces[0][0]
    c = v0.mean(0)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * _DUMMY_HALF
    faces = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32
    )
    return (corners + c).astype(np.float32), faces


def object_xml(obj: SimObject, n_slots: int | None = None) -> tuple[str, str]:
    """(asset xml, body xml) of the object body named "object" with one geom per piece.

    n_slots: number of piece geoms (>= len(obj.pieces)); extra slots hold the inert dummy
    cube. None: exactly the object's pieces.
    """
    pieces = list(obj.pieces)
    n_slots = len(pieces) if n_slots is None else n_slots
    if n_slots < len(pieces):
        raise GGError(f"object {obj.name} has {len(pieces)} pieces > {n_slots} slots")
    pieces += [_dummy_piece(obj)] * (n_slots - len(pieces))
    inertia = object_inertia(obj)
    assets, geoms = [], []
    for i, (v, f) in enumerate(pieces):
        assets.append(f'<mesh name="piece{i}" vertex="{_fmt(v)}" face="{" ".join(map(str, np.ravel(f)))}"/>')
        geoms.append(
            f'<geom name="piece{i}" type="mesh" mesh="piece{i}" contype="{_OBJ}" '
            f'conaffinity="{_GRIP | _GROUND | _BIN}" friction="{OBJECT_FRICTION} 0.005 0.0001" '
            f'material="object" rgba="0.3 0.5 0.9 1"/>'
        )
    full = f"{inertia[0, 0]:.9g} {inertia[1, 1]:.9g} {inertia[2, 2]:.9g} {inertia[0, 1]:.9g} {inertia[0, 2]:.9g} {inertia[1, 2]:.9g}"
    body = (
        '<body name="object" pos="0 0 0.5"><freejoint name="object"/>'
        f'<inertial pos="0 0 0" mass="{obj.mass:.9g}" fullinertia="{full}"/>' + "".join(geoms) + "</body>"
    )
    return "".join(assets), body


def gripper_xml(g: GripperSpec) -> str:
    L, t, w = g.finger_length, g.finger_thickness, g.finger_width
    def contact(affinity: int) -> str:  # the pads' and palm's contact attributes, colliding with `affinity`
        return (f'contype="{_GRIP}" conaffinity="{affinity}" friction="{g.pad_friction} 0.005 0.0001" '
                f'solref="{_fmt(g.pad_solref)}" solimp="{_fmt(g.pad_solimp)}"')

    palm_z = -L - 0.5 * g.palm_thickness
    r, centres = g.pad_sphere_centres()
    finger = contact(_OBJ | _GROUND if (not centres or g.pad_backstop) else _GROUND)
    sphere = contact(_OBJ) + ' density="0" material="gripper"'

    def pads(side: str, sign: float) -> str:
        return "".join(f'<geom name="pad_{side}{i}" type="sphere" size="{r:.9g}" pos="{_fmt((sign * x, y, z))}" {sphere}/>'
                       for i, (x, y, z) in enumerate(centres))

    return (
        '<body name="gripper" pos="0 0 1" gravcomp="1"><freejoint name="gripper"/>'
        f'<geom name="palm" type="box" size="{0.5 * g.palm_length} {0.5 * g.palm_width} {0.5 * g.palm_thickness}" '
        f'pos="0 0 {palm_z}" mass="{g.palm_mass}" {contact(_OBJ | _GROUND)} material="gripper"/>'
        f'<body name="finger_l" pos="{-0.5 * t} 0 0" gravcomp="1">'
        f'<joint name="finger_l" type="slide" axis="-1 0 0" range="0 {g.max_finger_q}" damping="{g.finger_damping}" armature="{g.finger_armature}"/>'
        f'<geom name="finger_l" type="box" size="{0.5 * t} {0.5 * w} {0.5 * L}" pos="0 0 {-0.5 * L}" '
        f'mass="{g.finger_mass}" {finger} material="gripper"/>{pads("l", 1.0)}</body>'
        f'<body name="finger_r" pos="{0.5 * t} 0 0" gravcomp="1">'
        f'<joint name="finger_r" type="slide" axis="1 0 0" range="0 {g.max_finger_q}" damping="{g.finger_damping}" armature="{g.finger_armature}"/>'
        f'<geom name="finger_r" type="box" size="{0.5 * t} {0.5 * w} {0.5 * L}" pos="0 0 {-0.5 * L}" '
        f'mass="{g.finger_mass}" {finger} material="gripper"/>{pads("r", -1.0)}</body>'
        "</body>"
    )


def model_xml(
    obj: SimObject | None,
    *,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
    n_slots: int | None = None,
    with_gripper: bool = True,
) -> str:
    """The MJCF text of the trial world (see the module docstring)."""
    bx, by = world.bin_center
    h, t, wh = world.bin_half, world.wall_thickness, world.wall_height
    wall = f'contype="{_BIN}" conaffinity="{_OBJ}" material="bin"'
    walls = (
        f'<geom name="wall_xp" type="box" size="{0.5 * t} {h + t} {0.5 * wh}" pos="{bx + h + 0.5 * t} {by} {0.5 * wh}" {wall}/>'
        f'<geom name="wall_xn" type="box" size="{0.5 * t} {h + t} {0.5 * wh}" pos="{bx - h - 0.5 * t} {by} {0.5 * wh}" {wall}/>'
        f'<geom name="wall_yp" type="box" size="{h} {0.5 * t} {0.5 * wh}" pos="{bx} {by + h + 0.5 * t} {0.5 * wh}" {wall}/>'
        f'<geom name="wall_yn" type="box" size="{h} {0.5 * t} {0.5 * wh}" pos="{bx} {by - h - 0.5 * t} {0.5 * wh}" {wall}/>'
    )
    obj_assets, obj_body = object_xml(obj, n_slots) if obj is not None else ("", "")
    grip, eq, act = "", "", ""
    if with_gripper:
        g = gripper
        grip = '<body name="target" mocap="true" pos="0 0 1"/>' + gripper_xml(g)
        eq = (
            '<equality><weld name="drive" body1="target" body2="gripper" relpose="0 0 0 1 0 0 0" '
            f'solref="{g.weld_solref[0]} {g.weld_solref[1]}"/></equality>'
        )
        act = (
            "<actuator>"
            f'<position name="finger_l" joint="finger_l" kp="{g.finger_kp}" ctrlrange="-0.05 {g.max_finger_q}" '
            f'forcerange="{-g.grip_force} {g.grip_force}"/>'
            f'<position name="finger_r" joint="finger_r" kp="{g.finger_kp}" ctrlrange="-0.05 {g.max_finger_q}" '
            f'forcerange="{-g.grip_force} {g.grip_force}"/>'
            "</actuator>"
        )
    n_spheres = 2 * len(gripper.pad_sphere_centres()[1]) if with_gripper else 0
    if world.max_geom_pairs is not None and world.max_geom_pairs < n_spheres:
        raise GGError(f"WorldSpec.max_geom_pairs = {world.max_geom_pairs} would cull some of the gripper's "
                      f"{n_spheres} pad spheres in MJX (one group per object piece); use at least {n_spheres}")
    custom = ""
    if world.max_geom_pairs is not None or world.max_contact_points is not None:
        custom = "<custom>"
        if world.max_geom_pairs is not None:
            custom += f'<numeric name="max_geom_pairs" data="{int(world.max_geom_pairs)}"/>'
        if world.max_contact_points is not None:
            custom += f'<numeric name="max_contact_points" data="{int(world.max_contact_points)}"/>'
        custom += "</custom>"
    return f"""<mujoco model="gg_trial">
<compiler angle="radian" autolimits="true"/>
{custom}
<option timestep="{world.timestep}" iterations="{world.iterations}" ls_iterations="{world.ls_iterations}"
 cone="{world.cone}" impratio="{world.impratio}" integrator="{world.integrator}" solver="{world.solver}"
 gravity="0 0 {-world.gravity}"/>
<asset>
<material name="ground" rgba="0.8 0.8 0.8 1"/><material name="bin" rgba="0.6 0.4 0.2 1"/>
<material name="gripper" rgba="0.2 0.2 0.2 1"/><material name="object" rgba="0.3 0.5 0.9 1"/>
{obj_assets}
</asset>
<worldbody>
<geom name="ground" type="plane" size="0 0 0.05" contype="{_GROUND}" conaffinity="{_OBJ | _GRIP}"
 friction="{GROUND_FRICTION} 0.005 0.0001" material="ground"/>
{walls}
{grip}
{obj_body}
</worldbody>
{eq}
{act}
</mujoco>"""


def build_model(
    obj: SimObject | None,
    *,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
    n_slots: int | None = None,
    with_gripper: bool = True,
) -> mujoco.MjModel:
    """Compiles the trial world for one object.

    Args:
        obj: the object (None: world and gripper only).
        gripper: gripper geometry and drive.
        world: physics options, bin placement.
        n_slots: number of piece geoms (padding for batched MJX models); None = no padding.
        with_gripper: False for scene generation (object, ground and bin only).

    Returns:
        mujoco.MjModel. Bodies "object", "gripper", "target" (mocap); joints "object",
        "gripper" (free), "finger_l", "finger_r"; actuators "finger_l", "finger_r".
    """
    try:
        return mujoco.MjModel.from_xml_string(
            model_xml(obj, gripper=gripper, world=world, n_slots=n_slots, with_gripper=with_gripper)
        )
    except ValueError as e:
        name = obj.name if obj is not None else "<none>"
        raise GGError(f"MuJoCo could not compile the model of object {name}: {e}") from e


# ----------------------------------------------------------------------------------------
# Batched MJX models: one compiled structure, per-object fields stacked along axis 0.


@dataclasses.dataclass(frozen=True)
class Structure:
    """Static shape of a padded object model: P piece slots, hull array sizes V, F, Fv, E."""

    n_slots: int
    n_vert: int
    n_face: int
    n_face_vert: int
    n_edge: int


# jax leaves that may differ but are not read by the JAX physics (MjModel size counters)
_UNBATCHED = ("._sizes",)


def _pad_rows(x: np.ndarray, n: int, axis: int = 0) -> np.ndarray:
    if x.shape[axis] > n:
        raise GGError(f"hull array has {x.shape[axis]} rows > {n}")
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, n - x.shape[axis])
    return np.pad(x, pad, mode="edge")


def _pad_convex(c, s: Structure):
    from mujoco.mjx._src.types import ConvexMesh  # pylint: disable=import-outside-toplevel

    face = _pad_rows(np.asarray(c.face), s.n_face_vert, axis=1)
    c = ConvexMesh(
        vert=_pad_rows(np.asarray(c.vert), s.n_vert),
        face=_pad_rows(face, s.n_face),
        face_normal=_pad_rows(np.asarray(c.face_normal), s.n_face),
        edge=_pad_rows(np.asarray(c.edge), s.n_edge),
        edge_face_normal=_pad_rows(np.asarray(c.edge_face_normal), s.n_edge),
    )
    return jax.tree_util.tree_map(jax.numpy.asarray, c)


def _convex_sizes(mx) -> tuple[int, int, int, int]:
    cs = mx._impl.mesh_convex
    return (
        max(c.vert.shape[0] for c in cs),
        max(c.face.shape[0] for c in cs),
        max(c.face.shape[1] for c in cs),
        max(c.edge.shape[0] for c in cs),
    )


class ObjectBatch:
    """One MJX model structure serving several objects.

    Attributes:
        structure: the padded Structure.
        model: the template mjx.Model (object 0's values).
        batched: {leaf index in jax.tree_util.tree_flatten(model): (n_objects, ...) array},
            the leaves that differ between objects, stacked along axis 0.
        mj_models: the per-object host models, unpadded (for the C backend).
    """

    def __init__(self, structure, model, batched, mj_models):
        self.structure = structure
        self.model = model
        self.batched = batched
        self.mj_models = mj_models

    def model_for(self, idx: jax.Array):
        """The mjx.Model of object `idx` (an int, or a traced int inside a vmapped function)."""
        leaves, treedef = jax.tree_util.tree_flatten(self.model)
        leaves = list(leaves)
        for i, stacked in self.batched.items():
            leaves[i] = stacked[idx]
        return jax.tree_util.tree_unflatten(treedef, leaves)


def make_object_batch(
    objects: Sequence[SimObject],
    *,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
    n_slots: int | None = None,
) -> ObjectBatch:
    """Builds one padded MJX model structure for `objects` (see the module docstring).

    Args:
        objects: the objects to serve (>= 1).
        gripper, world: as in build_model.
        n_slots: piece slots (default: the most pieces among `objects`).

    Returns:
        ObjectBatch.
    """
    if not objects:
        raise GGError("make_object_batch needs at least one object")
    p = n_slots or max(len(o.pieces) for o in objects)
    mj_padded = [build_model(o, gripper=gripper, world=world, n_slots=p) for o in objects]
    with jax.default_device(jax.devices("cpu")[0]):
        mxs = [colliders.put_model(m) for m in mj_padded]
    sizes = np.array([_convex_sizes(mx) for mx in mxs]).max(0)
    s = Structure(p, *map(int, sizes))
    padded = []
    for mx in mxs:
        convex = tuple(_pad_convex(c, s) for c in mx._impl.mesh_convex)
        padded.append(mx.tree_replace({"_impl.mesh_convex": convex}))
    flat = [jax.tree_util.tree_flatten(mx)[0] for mx in padded]
    paths = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(padded[0])[0]]
    treedef = jax.tree_util.tree_flatten(padded[0])[1]
    for f in flat[1:]:
        if len(f) != len(flat[0]):
            raise GGError("objects do not share one model structure")
    batched = {}
    for i, leaf0 in enumerate(flat[0]):
        if not isinstance(leaf0, jax.Array) or paths[i] in _UNBATCHED:
            continue  # static numpy / python leaves: mesh_* used by ray casting only
        vals = [np.asarray(f[i]) for f in flat]
        if any(v.shape != vals[0].shape for v in vals):
            raise GGError(f"model leaf {i} changes shape between objects")
        if any(not np.array_equal(v, vals[0]) for v in vals[1:]):
            batched[i] = jax.numpy.asarray(np.stack(vals))
    template = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) if isinstance(x, jax.Array) else x for x in flat[0]])
    mj_models = [build_model(o, gripper=gripper, world=world) for o in objects]
    return ObjectBatch(s, template, batched, mj_models)
