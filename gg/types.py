"""Shared types: one place for the names every part of gg passes around."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

PRNGKey = jax.Array
Params = Any  # a pytree: {"layers": [ {"kernel", "bias"} | {} ...], "head": {"kernel", "bias"}}


class GGError(ValueError):
    """Bad input to a public gg function: the message names the problem."""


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


class Grasps(NamedTuple):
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
