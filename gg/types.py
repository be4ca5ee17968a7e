"""Shared types: one place for the names every part of gg passes around."""

from __future__ import annotations

import functools
import sys
from typing import Any, NamedTuple

import jax

PRNGKey = jax.Array
Params = Any  # a pytree: {"layers": [ {"kernel", "bias"} | {} ...], "head": {"kernel", "bias"}}


class GGError(ValueError):
    """Bad input to a public gg function: the message names the problem."""


def exits_on_error(prog: str):
    """Decorator for a command's `main(argv=None) -> int | None`: a `GGError` becomes the one line
    `<prog>: error: <message>` on stderr and exit status 2 (argparse's status for bad usage), never
    a traceback; a main that returns None exits 0."""

    def wrap(main):
        @functools.wraps(main)
        def run(*args, **kwargs) -> int:
            try:
                code = main(*args, **kwargs)
            except GGError as e:
                print(f"{prog}: error: {e}", file=sys.stderr)
                return 2
            return 0 if code is None else int(code)
        return run
    return wrap


class GraspMaps(NamedTuple):
    """Per-pixel outputs of a grasp network, each (B, H, W) float32.

    quality: grasp quality in [0, 1] (unbounded raw regression output).
    cos2, sin2: cos(2θ), sin(2θ) of the grasp angle θ (image frame, radians).
    width: gripper opening as a fraction of 150 px.
    """

    quality: jax.Array
    cos2: jax.Array
    sin2: jax.Array
    width: jax.Array


class PixelGrasps(NamedTuple):
    """Top-k planar grasps in pixel space, each (..., k); invalid slots have valid=False.

    row, col: pixel coordinates (int32) of the grasp centre.
    angle: radians in [-π/2, π/2), image frame (counter-clockwise from the column axis,
        rows pointing down, as in the original GG-CNN code).
    width_px: gripper opening in pixels.
    quality: smoothed quality at the peak.
    valid: bool, False where fewer than k peaks exist.
    """

    row: jax.Array
    col: jax.Array
    angle: jax.Array
    width_px: jax.Array
    quality: jax.Array
    valid: jax.Array


class Grasp6D(NamedTuple):
    """6-DoF parallel-jaw grasps: the one grasp-pose type of gg (any leading shape (...)).

    position: (..., 3) metres, the point the gripper centre line aims at (on the visible surface).
    rotation: (..., 3, 3) gripper orientation in the same frame (world, or a camera's optical
        frame): column 0 the jaws' closing axis, column 2 the approach direction (gripper ->
        object), column 1 = column 2 × column 0 (right-handed; `gg.geometry.gripper_rotation`).
    width: (...) metres, the opening to grasp with.

    The frame is the caller's: `gg.nets.pose.pixel_to_pose` gives camera-frame grasps (world with
    extrinsics), the simulator and the pipelines world-frame ones (docs/conventions.md).
    """

    position: jax.Array
    rotation: jax.Array
    width: jax.Array

    @property
    def approach(self) -> jax.Array:
        """(..., 3) unit approach direction (rotation column 2)."""
        return self.rotation[..., :, 2]

    @property
    def closing(self) -> jax.Array:
        """(..., 3) unit closing axis (rotation column 0)."""
        return self.rotation[..., :, 0]
