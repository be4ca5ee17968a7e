"""Test-time augmentation over the eight symmetries of the pixel grid (the dihedral group D4).

`dihedral_mean(arch, params, x)` runs the network on the input flipped left-right (or not) and
then turned by k quarter turns (k = 0..3), maps every output back to the input's frame and
averages the eight. A transform acts on the heads as on the label maps of
`gg.nets.verdict_train` (the training augmentation): quality and width are carried along
unchanged, a left-right flip negates sin 2θ, and a quarter turn adds 90° to θ, which negates
cos 2θ and sin 2θ. The mean of cos 2θ and sin 2θ is a mean of angle vectors, so the angle read
from it by `smooth_maps` (½·atan2) is the circular mean of the eight predictions.

The result is exactly equivariant: the averaged maps of a transformed image are the transformed
averaged maps of the image (up to float rounding). Cost: eight network passes, run in sequence
(the peak memory of one). Images need not
be square, but both sides must suit the network's strides (a quarter turn swaps them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from gg.nets.arch import Arch, apply
from gg.types import GraspMaps, Params

__all__ = ["dihedral_mean", "to_input_frame"]


def _forward(a: jax.Array, flip: bool, turns: int) -> jax.Array:
    """(B, H, W, ...) array -> flipped left-right (if flip), then turned `turns` quarter turns."""
    a = a[:, :, ::-1] if flip else a
    return jnp.rot90(a, turns, axes=(1, 2))


def _inverse(a: jax.Array, flip: bool, turns: int) -> jax.Array:
    """The inverse of `_forward` on (B, H', W') maps."""
    a = jnp.rot90(a, -turns, axes=(1, 2))
    return a[:, :, ::-1] if flip else a


def to_input_frame(maps: GraspMaps, flip: bool, turns: int) -> GraspMaps:
    """(B, H', W') maps of the transformed input (`_forward`) -> maps in the input's frame: the
    inverse pixel transform, and the heads' sign rule (module docstring)."""
    sign = -1.0 if turns % 2 else 1.0
    return GraspMaps(quality=_inverse(maps.quality, flip, turns),
                     cos2=sign * _inverse(maps.cos2, flip, turns),
                     sin2=(-sign if flip else sign) * _inverse(maps.sin2, flip, turns),
                     width=_inverse(maps.width, flip, turns))


def dihedral_mean(arch: Arch, params: Params, x: jax.Array) -> GraspMaps:
    """The network's maps averaged over the eight grid symmetries of its input.

    Args:
      arch, params: a GG-CNN-family network.
      x: (B, H, W, 1) float32 network input (preprocessed depth).

    Returns:
      `GraspMaps` with fields (B, H, W) float32 in the input's frame: the mean quality, cos 2θ,
      sin 2θ and width of the eight passes (module docstring).
    """
    total = None
    for turns_of in ((0, 2), (1, 3)):  # transforms of one output shape, run one after another (lax.map:
        group = [(flip, t) for t in turns_of for flip in (False, True)]  # the memory of one pass)
        outs = lax.map(lambda xi: apply(arch, params, xi), jnp.stack([_forward(x, f, t) for f, t in group]))
        for i, (flip, turns) in enumerate(group):
            back = to_input_frame(GraspMaps(*(m[i] for m in outs)), flip, turns)
            total = back if total is None else GraspMaps(*(t + b for t, b in zip(total, back)))
    return GraspMaps(*(t / 8.0 for t in total))
