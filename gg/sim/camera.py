"""Pinhole cameras of the simulator: intrinsics, poses, back-projection (OpenCV convention).

Frames. The world frame is the simulator's: z up, ground plane z = 0, metres. A camera frame is
OpenCV's: x to the image's right (increasing column), y down (increasing row), z forward along
the optical axis. `camera_pose` returns the camera-to-world transform T (4, 4): a point p_cam in
the camera frame is `T[:3, :3] @ p_cam + T[:3, 3]` in the world.

Pixels. Pixel (row, col) has its centre at image coordinates (u, v) = (col, row); the principal
point of the symmetric frustum is ((W - 1) / 2, (H - 1) / 2). Depth images are z-depth (distance
along the optical axis, the thesis's linearised OpenGL depth), not Euclidean range.

Placement (thesis §4.4, docs/original_code.md §6/§7): the camera sits `distance_m` away at
`elevation_deg` above the ground and `azimuth_deg` about world z, looking at a target point. With
the default azimuth 90° the camera is at target + d·(0, cos e, sin e), the thesis's
[0, cos(a)·1.5, sin(a)·1.5] when the object rests at the origin.

Orientation without a degenerate look-at. The image's right axis is the horizontal direction
r0 = (-sin az, cos az, 0) (made orthogonal to the viewing direction when the target is off the
orbit centre), so it is defined at every elevation including the nadir and the image turns
continuously as the elevation goes to 90°. For an oblique camera the image is upright (ground
far side at the top). For the nadir camera with the default azimuth 90°, image right is world -x
and image down is world +y. (The thesis's PyBullet look-at with up = +y instead flipped its
oblique images upside down, and at 90° its straight-in executor's reference direction was
arbitrary: docs/original_code.md §9.2 item 4b.)
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from gg.geometry import Intrinsics, depth_to_points, intrinsics_from_fov, project_points
from gg.types import GGError

__all__ = [
    "Camera", "Intrinsics", "intrinsics", "look_at", "camera_position", "camera_pose",
    "scene_targets", "camera_poses", "pixel_rays", "depth_to_points", "project_points",
    "quat_to_mat",
]


@dataclasses.dataclass(frozen=True)
class Camera:
    """A simulated pinhole depth camera (frozen and hashable, so it can be a static jit argument).

    elevation_deg: angle of the viewing direction above the ground plane; 90 = nadir (top-down).
    distance_m: distance from the camera centre to the look-at target, metres (thesis 1.5).
    fov_y_deg: vertical field of view, degrees (thesis 40).
    height, width: image size in pixels (thesis 300×300; 500×500 for the orthographic pipeline).
    azimuth_deg: direction (about world z, from +x) in which the camera sits, seen from the
        target; 90 puts it on the +y side, as in the thesis.
    target: "object" (look at each scene's object resting position, the body origin, as the
        thesis) or a fixed world point (x, y, z) in metres.
    near, far: clipping distances along the optical axis, metres. Surfaces outside [near, far]
        are not seen; pixels that see nothing read `far` (the thesis's OpenGL background).
    anchor: "target" places the camera at target + distance·direction (it orbits the target, so
        the elevation is exact); "origin" places it at the world origin + distance·direction and
        aims it at the target (the thesis's placement, exact only for an object at the origin).
    """

    elevation_deg: float = 90.0
    distance_m: float = 1.5
    fov_y_deg: float = 40.0
    height: int = 300
    width: int = 300
    azimuth_deg: float = 90.0
    target: str | tuple[float, float, float] = "object"
    near: float = 0.1
    far: float = 5.0
    anchor: str = "target"

    def __post_init__(self):
        if not isinstance(self.target, str):
            target = tuple(float(x) for x in np.asarray(self.target, dtype=float).ravel())
            if len(target) != 3 or not all(math.isfinite(x) for x in target):
                raise GGError(f"Camera.target must be 'object' or a finite (x, y, z) point, got {self.target!r}")
            object.__setattr__(self, "target", target)
        elif self.target != "object":
            raise GGError(f"Camera.target must be 'object' or a finite (x, y, z) point, got {self.target!r}")
        for name in ("height", "width"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise GGError(f"Camera.{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not 0.0 < self.fov_y_deg < 180.0:
            raise GGError(f"Camera.fov_y_deg must be in (0, 180) degrees, got {self.fov_y_deg!r}")
        if not self.distance_m > 0.0:
            raise GGError(f"Camera.distance_m must be > 0 metres, got {self.distance_m!r}")
        if not 0.0 < self.near < self.far:
            raise GGError(f"Camera needs 0 < near < far (metres), got near={self.near!r}, far={self.far!r}")
        if not -90.0 <= self.elevation_deg <= 90.0:
            raise GGError(f"Camera.elevation_deg must be in [-90, 90], got {self.elevation_deg!r}")
        if self.anchor not in ("target", "origin"):
            raise GGError(f"Camera.anchor must be 'target' or 'origin', got {self.anchor!r}")
        for name in ("elevation_deg", "distance_m", "fov_y_deg", "azimuth_deg", "near", "far"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return (self.height, self.width)


def intrinsics(camera: Camera) -> Intrinsics:
    """Pinhole intrinsics of `camera` (square pixels).

    fy = (H / 2) / tan(fov_y / 2): 412.1 px for 300 px and 40°, 686.9 px for 500 px (docs/original_code.md §7).
    """
    return intrinsics_from_fov(camera.height, camera.width, camera.fov_y_deg)


def _direction(camera: Camera) -> np.ndarray:
    e, a = math.radians(camera.elevation_deg), math.radians(camera.azimuth_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def _right_hint(camera: Camera) -> np.ndarray:
    a = math.radians(camera.azimuth_deg)
    return np.array([-math.sin(a), math.cos(a), 0.0])


def look_at(position: jax.Array, target: jax.Array, right_hint: jax.Array) -> jax.Array:
    """Camera-to-world rotation of a camera at `position` looking at `target`.

    Args:
      position, target: (3,) world frame, metres.
      right_hint: (3,) world direction the image's right axis should follow; made orthogonal to
        the viewing direction. It must not be parallel to it (the azimuth's horizontal direction
        never is for a camera that looks down at its target).

    Returns:
      (3, 3) rotation whose columns are the camera's x (right), y (down), z (forward) axes in
      the world frame.
    """
    z = target - position
    z = z / jnp.linalg.norm(z)
    x = right_hint - jnp.dot(right_hint, z) * z
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=1)


def camera_position(camera: Camera, target: jax.Array) -> jax.Array:
    """(3,) world position of the camera centre for the look-at `target` (3,), metres."""
    offset = camera.distance_m * jnp.asarray(_direction(camera), jnp.float32)
    if camera.anchor == "origin":
        return offset
    return jnp.asarray(target, jnp.float32) + offset


def camera_pose(camera: Camera, target: jax.Array | None = None) -> jax.Array:
    """Camera-to-world transform (4, 4) for one scene.

    Args:
      camera: the camera.
      target: (3,) world point the camera aims at (the scene's object position when
        `camera.target == "object"`); ignored for a camera with a fixed target.

    Returns:
      (4, 4) float32 homogeneous transform, OpenCV camera frame -> world frame, metres.
    """
    if camera.target == "object":
        if target is None:
            raise GGError("camera_pose needs a target point for a Camera with target='object'")
        target = jnp.asarray(target, jnp.float32)
    else:
        target = jnp.asarray(camera.target, jnp.float32)
    position = camera_position(camera, target)
    rotation = look_at(position, target, jnp.asarray(_right_hint(camera), jnp.float32))
    top = jnp.concatenate([rotation, position[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], jnp.float32)], axis=0)


def scene_targets(scenes, camera: Camera) -> np.ndarray:
    """(S, 3) float32 look-at targets of `camera` for each scene (world frame, metres).

    The object's resting position (its body origin) for target="object", else the fixed point.
    """
    n = len(scenes)
    if camera.target == "object":
        targets = np.asarray(scenes.position, np.float32).reshape(n, 3)
    else:
        targets = np.broadcast_to(np.asarray(camera.target, np.float32), (n, 3))
    if not np.all(np.isfinite(targets)):
        raise GGError("scene positions contain NaN or inf: cannot aim the camera")
    return np.array(targets)


def camera_poses(scenes, camera: Camera) -> np.ndarray:
    """(S, 4, 4) float32 camera-to-world transforms of `camera` in each scene."""
    targets = jnp.asarray(scene_targets(scenes, camera))
    return np.asarray(jax.vmap(lambda t: camera_pose(camera, t))(targets))


def pixel_rays(camera: Camera) -> jax.Array:
    """(H, W, 3) float32 camera-frame ray directions of the pixel centres, scaled to z = 1.

    A point at z-depth d seen by pixel (r, c) is `d * rays[r, c]` in the camera frame.
    """
    k = intrinsics(camera)
    cols = (jnp.arange(camera.width, dtype=jnp.float32) - k.cx) / k.fx
    rows = (jnp.arange(camera.height, dtype=jnp.float32) - k.cy) / k.fy
    x, y = jnp.meshgrid(cols, rows)
    return jnp.stack([x, y, jnp.ones_like(x)], axis=-1)


def quat_to_mat(quaternion: jax.Array) -> jax.Array:
    """(3, 3) rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    q = jnp.asarray(quaternion, jnp.float32)
    w, x, y, z = q / jnp.linalg.norm(q)
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
