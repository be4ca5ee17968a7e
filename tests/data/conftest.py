"""Fixture writers for files in the real Cornell formats, shared by the data tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

F, CX, CY = 525.0, 319.5, 239.5


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _write_pcd(path: Path, n: int = 400, seed: int = 0):
    """A Cornell-style PCD: points of a pinhole camera, expressed in a 'robot base' frame, in mm.

    Returns the (row, col) pixels written and their true z-depth (m) and base-frame points (mm).
    """
    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(480 * 640, n, replace=False))
    rows, cols = index // 640, index % 640
    z_mm = rng.uniform(550, 800, n)
    cam = np.stack([(cols - CX) / F * z_mm, (rows - CY) / F * z_mm, z_mm], 1)
    rot = _rot([1.0, 0.3, -0.2], 2.2)  # camera -> base
    base = cam @ rot.T + np.array([1200.0, -300.0, 650.0])
    lines = ["# .PCD v.7 - Point Cloud Data file format", "FIELDS x y z rgb index", "SIZE 4 4 4 4 4",
             "TYPE F F F F U", "COUNT 1 1 1 1 1", f"WIDTH {n}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0",
             f"POINTS {n}", "DATA ascii"]
    lines += [f"{x:.4f} {y:.4f} {z:.4f} 4.2108e+06 {i}" for (x, y, z), i in zip(base, index)]
    path.write_text("\n".join(lines) + "\n")
    return rows, cols, z_mm / 1000, base


CPOS = """253 319.7
309 324
307 350
251 345.7
NaN NaN
NaN NaN
NaN NaN
NaN NaN
300.5 200
340.5 200
340.5 230
300.5 230
"""




@pytest.fixture
def write_pcd():
    """`write_pcd(path, n=400, seed=0) -> (rows, cols, z_m, base_mm)`: a synthetic Cornell PCD file."""
    return _write_pcd


@pytest.fixture
def cpos_text():
    """A pcdXXXXcpos.txt body: two boxes with a NaN box between them."""
    return CPOS
