"""The two-jaw gripper: geometry, contact and drive constants, in one place.

Frame. The gripper body frame has z = the approach direction (from the gripper towards the
object) and x = the jaws' closing axis, exactly the columns 2 and 0 of `Grasp6D.rotation`. Its
origin is the tool point: the centre of the two fingertip ends. The fingers occupy
z in [-finger_length, 0], the palm sits behind them, z in [-finger_length - palm_thickness,
-finger_length]. Each finger slides along x; its joint value q is the distance of its inner
(pad) face from the centre line, so the opening is 2 q.

Why not the thesis gripper as the default (docs/original_code.md §7). The PyBullet gripper has a
0.32 m palm, 0.05 × 0.01 × 0.02 m jaws and a 0.30 m maximum opening, driven by 1000 N
position servos, with jaw–object μ ≈ 0.5. Its 30 cm opening and 32 cm palm are large next to
the ~5–10 cm random_urdfs objects (a 32 cm palm collides with the ground on most side grasps),
and 1000 N on 0.1 kg objects makes any contact hold: glue rather than friction. The default
here is a parallel-jaw gripper of the Franka-hand / Robotiq-2F class:

- maximum opening 0.14 m (Robotiq 2F-140 opens 140 mm); palm 0.16 m along the closing axis
  (opening + two 1 cm fingers), 2 cm wide, 1 cm deep;
- fingers 5 cm long along the approach, 1 cm thick, pads 2 cm wide (thesis jaw size);
- jaw–object friction μ = 0.8 (rubber pad on plastic is 0.6–1.0); object–ground μ = 0.5;
  MuJoCo combines a pair's friction by the maximum, so objects carry 0.5 and pads 0.8;
- grip force limit 40 N per finger (Franka hand: 70 N continuous, Robotiq 2F-85: 20–235 N),
  a stiff position servo that saturates at that force, so a grasp holds only when friction
  at a sensible normal force carries the load;
- masses 0.4 kg palm, 0.05 kg per finger, gravity-compensated; the base follows a mocap body
  through a weld constraint (an ideal 6-DoF arm whose tracking yields on contact);
- finger joint armature 1 kg (the reflected inertia of a finger drive) and stiff pad contacts
  (solref 8 ms, solimp 0.95/0.99), which keep MuJoCo C stable with light fingers and a stiff
  servo and limit how far a 40 N grip presses the pads in (docs/simulator.md, "The gripper").

Sphere pads. Each finger's inner face carries a grid of small spheres (default 2 rows from the
fingertip × 2 across, radius 5 mm, standing 2 mm proud of the face) that are what touches the
object; the finger box behind them still collides with the object as a backstop for sharp
features between the spheres, and with the ground. Why: a sphere–convex pair is one closest
point in MuJoCo C and in MJX alike, whereas a flat box pad lying on a hull face gets a 4-point
face manifold from C's MultiCCD and a single point from MJX's box–convex SAT, so the two engines
saw different grips. 2 mm proud so that the pad face itself stays off the object under a 40 N
grip, which presses the spheres in. The measurements are in docs/simulator.md ("The gripper").
The grasp width a trial opens to is unchanged; the effective gap between the pads is 4 mm less
than the joint opening.

`THESIS_GRIPPER` keeps the thesis dimensions, friction and force for comparison.
"""

from __future__ import annotations

import dataclasses

from gg.geometry import FINGER_LENGTH, FINGER_THICKNESS, FINGER_WIDTH


@dataclasses.dataclass(frozen=True)
class GripperSpec:
    """Geometry (metres), masses (kg), friction and drive limits of the two-jaw gripper.

    max_opening: largest gap between the pads, m.
    finger_length: pad extent along the approach, m.
    finger_thickness: finger extent along the closing axis, m.
    finger_width: pad extent along the third axis (col 1 of the grasp rotation), m.
    palm_length: palm extent along the closing axis, m (>= max_opening + 2 thickness).
    palm_width: palm extent along the third axis, m.
    palm_thickness: palm extent along the approach, m.
    palm_mass, finger_mass: kg.
    pad_friction: sliding friction of the finger pads (and palm), dimensionless.
    grip_force: force limit of each finger's servo, N.
    finger_kp: finger servo stiffness, N/m (saturates at grip_force).
    finger_damping: finger joint damping, N s/m.
    finger_armature: finger joint armature (reflected drive inertia), kg.
    weld_solref: (timeconst s, dampratio) of the mocap weld that drives the base.
    pad_solref, pad_solimp: contact softness of the pads and palm (MuJoCo solref / solimp).
    pad_spheres: (rows along the approach, columns across the width) of sphere pads on each
        finger's inner face, (0, 0) for flat box pads; see the module docstring.
    pad_protrusion: how far the spheres stand proud of the finger's inner face, m.
    pad_backstop: with sphere pads, whether the finger box behind them also collides with the
        object (it always collides with the ground).
    """

    max_opening: float = 0.14
    finger_length: float = FINGER_LENGTH
    finger_thickness: float = FINGER_THICKNESS
    finger_width: float = FINGER_WIDTH
    palm_length: float = 0.16
    palm_width: float = 0.02
    palm_thickness: float = 0.01
    palm_mass: float = 0.4
    finger_mass: float = 0.05
    pad_friction: float = 0.8
    grip_force: float = 40.0
    finger_kp: float = 2000.0
    finger_damping: float = 20.0
    finger_armature: float = 1.0
    weld_solref: tuple[float, float] = (0.01, 1.0)
    pad_solref: tuple[float, float] = (0.008, 1.0)
    pad_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    pad_spheres: tuple[int, int] = (2, 2)
    pad_protrusion: float = 0.002
    pad_backstop: bool = True

    def pad_sphere_centres(self) -> tuple[float, "list[tuple[float, float, float]]"]:
        """(radius, centres) of the left finger's pad spheres in its body frame, m.

        A (rows, cols) grid of touching spheres of radius finger_width / (2 cols): rows from the
        fingertip back along the finger, columns across its width, each sphere standing
        `pad_protrusion` proud of the finger's inner face (body x = +finger_thickness / 2). The
        right finger's are the same with x negated. Empty when pad_spheres has a zero.
        """
        rows, cols = self.pad_spheres
        if rows <= 0 or cols <= 0:
            return 0.0, []
        r = 0.5 * self.finger_width / cols
        if 2 * r * rows > self.finger_length + 1e-12:
            raise ValueError(f"{rows} rows of {2e3 * r:.1f} mm spheres do not fit a {self.finger_length} m finger")
        x = 0.5 * self.finger_thickness + self.pad_protrusion - r
        return r, [(x, -0.5 * self.finger_width + r * (2 * j + 1), -r * (2 * i + 1))
                   for i in range(rows) for j in range(cols)]

    @property
    def max_finger_q(self) -> float:
        """Largest finger joint value (half the maximum opening), m."""
        return 0.5 * self.max_opening

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_GRIPPER = GripperSpec()

# docs/original_code.md §7: palm 0.32 × 0.01 × 0.02 m (0.01 along the approach), jaws
# 0.05 × 0.01 × 0.02 m, 0.30 m opening, 1000 N servos, μ ≈ 0.5, 1 kg links.
THESIS_GRIPPER = GripperSpec(
    max_opening=0.30,
    finger_length=0.05,
    finger_thickness=0.01,
    finger_width=0.02,
    palm_length=0.32,
    palm_width=0.02,
    palm_thickness=0.01,
    palm_mass=1.0,
    finger_mass=1.0,
    pad_friction=0.5,
    grip_force=1000.0,
    finger_kp=20000.0,
    finger_damping=200.0,
    pad_spheres=(0, 0),
)
