"""Strided transposed convolutions as sub-pixel convolutions (same numbers, ~9× less work).

XLA lowers `lax.conv_transpose` with stride s to a convolution over the input dilated by s
(mostly zeros). A stride-s transposed conv is instead s² stride-1 convs on the undilated
input, one per output phase, whose outputs interleave (depth-to-space). `gg.nets.apply`
uses this form for every strided transposed conv, and `fused_last_and_heads` also applies
the linear heads before interleaving when that is cheaper.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from gg.types import GraspMaps

def _subpixel_tables(k: int, s: int, pad_a: int) -> tuple[np.ndarray, int]:
    """Per output phase r, which kernel taps touch which input offsets (one spatial dim).

    `lax.conv_transpose` computes y[o] = Σ_j kf[j]·xd[o + j - pad_a] with xd the input
    dilated by s. Only taps j ≡ pad_a - r (mod s) hit a real sample for o = s·q + r, at
    input index q + (r + j - pad_a)/s. Returns idx (L, s): idx[e, r] = the tap j used
    by phase r at input offset emin + e (k where none), and emin.
    """
    taps = {}
    for r in range(s):
        for j in range((pad_a - r) % s, k, s):
            taps[(r, (r + j - pad_a) // s)] = j
    offsets = [e for _, e in taps]
    emin, emax = min(offsets), max(offsets)
    idx = np.full((emax - emin + 1, s), k, np.int32)
    for (r, e), j in taps.items():
        idx[e - emin, r] = j
    return idx, emin


def _conv_transpose_pads(k: int, s: int, padding: str) -> tuple[int, int]:
    # jax._src.lax.convolution._conv_transpose_padding, restated (it is private).
    if padding == "SAME":
        pad_len = k + s - 2
        pad_a = k - 1 if s > k - 1 else int(math.ceil(pad_len / 2))
    else:
        pad_len = k + s - 2 + max(k - s, 0)
        pad_a = k - 1
    return pad_a, pad_len - pad_a


def _conv_transpose_phases(x: jax.Array, kernel: jax.Array, stride: int,
                           padding: str) -> tuple[jax.Array, tuple[int, int]]:
    # The s² output phases of a transposed conv, (B, Q, Q', s, s, C_out), and the output size.
    k, s = kernel.shape[0], stride
    b, h, w, _ = x.shape
    c_out = kernel.shape[2]
    kf = jnp.flip(kernel, (0, 1)).swapaxes(2, 3)  # HWIO (k, k, in, out), as lax flips and swaps
    kf = jnp.pad(kf, ((0, 1), (0, 1), (0, 0), (0, 0)))  # tap index k reads zeros
    pad_a, pad_b = _conv_transpose_pads(k, s, padding)
    idx, emin = _subpixel_tables(k, s, pad_a)
    L = idx.shape[0]
    sub = kf[idx[:, None, :, None], idx[None, :, None, :]]  # (L, L, s, s, in, out)
    sub = sub.transpose(0, 1, 4, 2, 3, 5).reshape(L, L, -1, s * s * c_out)
    outs = tuple((n - 1) * s + 1 + pad_a + pad_b - k + 1 for n in (h, w))
    qs = [-(-o // s) for o in outs]
    xp = lax.pad(x, jnp.array(0, x.dtype), ((0, 0, 0), (-emin, qs[0] + L - 1 - h + emin, 0),
                                             (-emin, qs[1] + L - 1 - w + emin, 0), (0, 0, 0)))
    z = lax.conv_general_dilated(xp, sub, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    return z.reshape(b, qs[0], qs[1], s, s, c_out), outs


def _depth_to_space(z: jax.Array, outs: tuple[int, int]) -> jax.Array:
    # (B, Q, Q', s, s, ...) phases -> (B, H_out, W_out, ...) image.
    b, q0, q1, s = z.shape[:4]
    z = jnp.swapaxes(z, 2, 3)
    return z.reshape(b, q0 * s, q1 * s, *z.shape[5:])[:, : outs[0], : outs[1]]


def conv_transpose_subpixel(x: jax.Array, kernel: jax.Array, stride: int, padding: str) -> jax.Array:
    """`lax.conv_transpose(x, kernel, (s, s), padding, transpose_kernel=True)` without zeros.

    A stride-s transposed conv is s² ordinary stride-1 convs on the undilated input, one
    per output phase, whose outputs interleave (depth-to-space). They are run as one conv
    with s²·out channels and a kernel of ≈k/s taps, so GG-CNN's last T9x9x32 s3 costs
    0.83 instead of 7.5 GFLOP per 300×300 image.

    Args:
      x: (B, H, W, C_in) float32.
      kernel: (k, k, C_out, C_in), the Keras `Conv2DTranspose` layout used by gg.nets.
      stride: s.
      padding: "SAME" or "VALID" (TensorFlow semantics, as `lax.conv_transpose`).

    Returns:
      (B, H_out, W_out, C_out), equal to the `lax.conv_transpose` result to float rounding.
    """
    z, outs = _conv_transpose_phases(x, kernel, stride, padding)
    return _depth_to_space(z, outs)


def fused_last_and_heads(kernel: jax.Array, bias: jax.Array, stride: int, padding: str, head: dict,
                         head_kernel: int, head_padding: str, x: jax.Array) -> GraspMaps:
    # Last strided transposed conv and the linear heads without interleaving its C channels:
    # the head conv is Σ_taps shift(h @ W_tap), and the per-pixel matmuls commute with the
    # depth-to-space, so only hk²·4 channels are interleaved (16 instead of 32 for GG-CNN).
    z, outs = _conv_transpose_phases(x, kernel, stride, padding)
    z = jax.nn.relu(z + bias)
    hk = head_kernel
    taps = jnp.einsum("bqrstc,ijco->bqrstijo", z, head["kernel"])
    taps = _depth_to_space(taps, outs)  # (B, H, W, hk, hk, 4)
    if head_padding == "SAME":
        lo = (hk - 1) // 2
        taps = jnp.pad(taps, ((0, 0), (lo, hk - 1 - lo), (lo, hk - 1 - lo), (0, 0), (0, 0), (0, 0)))
    ho, wo = taps.shape[1] - hk + 1, taps.shape[2] - hk + 1
    y = sum(taps[:, i:i + ho, j:j + wo, i, j] for i in range(hk) for j in range(hk)) + head["bias"]
    return GraspMaps(*(y[..., i] for i in range(4)))
