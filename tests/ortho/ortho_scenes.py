"""Analytic test scenes: a pinhole camera ray-casting boxes and cylinders on the plane z = 0 (numpy).

World frame: z up, table z = 0, metres. Cameras follow the thesis (docs/original_code.md §6): distance
1.5 m from the target, elevation e, azimuth 90° (camera at target + d·(0, cos e, sin e)), 40°
vertical field of view, OpenCV camera frame (x right, y down, z forward), image right = world -x.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from gg.geometry import Intrinsics


class Box(NamedTuple):
    centre: tuple  # (x, y, z) metres
    half: tuple  # half extents along the box's own x, y, z
    yaw: float = 0.0  # radians about world z


class Cylinder(NamedTuple):
    centre_xy: tuple
    radius: float
    z0: float
    z1: float


def camera(elevation_deg: float, *, distance: float = 1.5, size: int = 200, fov_deg: float = 40.0,
           target=(0.0, 0.0, 0.0), azimuth_deg: float = 90.0):
    """(intrinsics, extrinsics (4, 4) camera-to-world float64)."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    target = np.asarray(target, float)
    pos = target + distance * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    fwd = (target - pos) / np.linalg.norm(target - pos)
    right = np.array([-math.sin(a), math.cos(a), 0.0])
    right = right - (right @ fwd) * fwd
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    ext = np.eye(4)
    ext[:3, :3] = np.stack([right, down, fwd], axis=1)
    ext[:3, 3] = pos
    f = (size / 2) / math.tan(math.radians(fov_deg) / 2)
    return Intrinsics(fx=f, fy=f, cx=(size - 1) / 2, cy=(size - 1) / 2), ext


def _hit_box(o, d, box: Box):
    c, s = math.cos(-box.yaw), math.sin(-box.yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    lo_ = (o - np.asarray(box.centre)) @ rz.T
    ld = d @ rz.T
    half = np.asarray(box.half)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - lo_) / ld
        t2 = (half - lo_) / ld
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmin <= tmax) & (tmax > 0)
    return np.where(hit, np.where(tmin > 0, tmin, tmax), np.inf)


def _hit_cylinder(o, d, cyl: Cylinder):
    ox, oy = o[..., 0] - cyl.centre_xy[0], o[..., 1] - cyl.centre_xy[1]
    dx, dy = d[..., 0], d[..., 1]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    cc = ox * ox + oy * oy - cyl.radius ** 2
    disc = b * b - 4 * a * cc
    t = np.full(d.shape[:-1], np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.maximum(disc, 0))
        for ts in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)):
            z = o[..., 2] + ts * d[..., 2]
            ok = (disc >= 0) & (ts > 0) & (z >= cyl.z0) & (z <= cyl.z1)
            t = np.where(ok, np.minimum(t, ts), t)
        for zc in (cyl.z0, cyl.z1):
            ts = (zc - o[..., 2]) / d[..., 2]
            x, y = ox + ts * dx, oy + ts * dy
            ok = (ts > 0) & (x * x + y * y <= cyl.radius ** 2)
            t = np.where(ok, np.minimum(t, ts), t)
    return t


def render(intrinsics, extrinsics, size: int, shapes=(), *, table: bool = True) -> np.ndarray:
    """(size, size) float32 z-depth, metres; inf where a ray hits nothing."""
    cols, rows = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    d_cam = np.stack([(cols - intrinsics.cx) / intrinsics.fx, (rows - intrinsics.cy) / intrinsics.fy,
                      np.ones_like(cols)], axis=-1)
    d = d_cam @ extrinsics[:3, :3].T  # z-depth = t because d_cam has z = 1
    o = np.broadcast_to(extrinsics[:3, 3], d.shape)
    t = np.full((size, size), np.inf)
    if table:
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = -o[..., 2] / d[..., 2]
        t = np.where(tp > 0, tp, t)
    for s in shapes:
        t = np.minimum(t, _hit_box(o, d, s) if isinstance(s, Box) else _hit_cylinder(o, d, s))
    return t.astype(np.float32)


BOX = Box(centre=(0.0, 0.0, 0.03), half=(0.06, 0.03, 0.03), yaw=0.0)  # 12 × 6 × 6 cm
CYLINDER = Cylinder(centre_xy=(0.0, 0.0), radius=0.03, z0=0.0, z1=0.10)


def scene(elevation_deg: float, shapes=(BOX,), *, size: int = 200, distance: float = 1.5, target=(0.0, 0.0, 0.0)):
    """(depth (size, size) float32, intrinsics, extrinsics (4, 4) float64)."""
    k, ext = camera(elevation_deg, distance=distance, size=size, target=target)
    return render(k, ext, size, shapes), k, ext
