"""Strided transposed convolutions as sub-pixel convolutions (same numbers, ~9× less work).

XLA lowers `lax.conv_transpose` with stride s to a convolution over the input dilated by s
(mostly zeros). A stride-s transposed conv is instead s² stride-1 convs on the undilated
input, one per output phase, whose outputs interleave (depth-to-space). `gg.nets.apply`
uses this form for every strided transposed conv, and `fused_last_and_heads` also applies
the linear heads before interleaving when that is cheaper (on the CPU in row blocks of
im2col matmuls, whose intermediates stay in the caches).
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


def _phase_kernel(kernel: jax.Array, stride: int, padding: str) -> tuple[jax.Array, int, int, int]:
    # The sub-pixel kernel (L, L, C_in, s²·C_out) of a transposed conv, its tap offset emin and pads.
    k, s = kernel.shape[0], stride
    c_out = kernel.shape[2]
    kf = jnp.flip(kernel, (0, 1)).swapaxes(2, 3)  # HWIO (k, k, in, out), as lax flips and swaps
    kf = jnp.pad(kf, ((0, 1), (0, 1), (0, 0), (0, 0)))  # tap index k reads zeros
    pad_a, pad_b = _conv_transpose_pads(k, s, padding)
    idx, emin = _subpixel_tables(k, s, pad_a)
    L = idx.shape[0]
    sub = kf[idx[:, None, :, None], idx[None, :, None, :]]  # (L, L, s, s, in, out)
    return sub.transpose(0, 1, 4, 2, 3, 5).reshape(L, L, -1, s * s * c_out), emin, pad_a, pad_b


def _phase_geometry(shape: tuple[int, ...], k: int, s: int, pad_a: int,
                    pad_b: int) -> tuple[tuple[int, int], list[int]]:
    # Output size (H_out, W_out) of the transposed conv and its phase-grid size (Q, Q').
    outs = tuple((n - 1) * s + 1 + pad_a + pad_b - k + 1 for n in shape[1:3])
    return outs, [-(-o // s) for o in outs]


def _conv_transpose_phases(x: jax.Array, kernel: jax.Array, stride: int,
                           padding: str) -> tuple[jax.Array, tuple[int, int]]:
    # The s² output phases of a transposed conv, (B, Q, Q', s, s, C_out), and the output size.
    k, s = kernel.shape[0], stride
    b, h, w, _ = x.shape
    sub, emin, pad_a, pad_b = _phase_kernel(kernel, stride, padding)
    L = sub.shape[0]
    outs, qs = _phase_geometry(x.shape, k, s, pad_a, pad_b)
    xp = lax.pad(x, jnp.array(0, x.dtype), ((0, 0, 0), (-emin, qs[0] + L - 1 - h + emin, 0),
                                             (-emin, qs[1] + L - 1 - w + emin, 0), (0, 0, 0)))
    z = lax.conv_general_dilated(xp, sub, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    return z.reshape(b, qs[0], qs[1], s, s, kernel.shape[2]), outs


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


def _fused_whole(kernel, bias, stride, padding, head, head_kernel, head_padding, x) -> jax.Array:
    # (B, H', W', 4): the phases as one conv, the head taps interleaved over the whole image.
    z, outs = _conv_transpose_phases(x, kernel, stride, padding)
    z = jax.nn.relu(z + bias)
    hk = head_kernel
    taps = jnp.einsum("bqrstc,ijco->bqrstijo", z, head["kernel"])
    taps = _depth_to_space(taps, outs)  # (B, H, W, hk, hk, 4)
    if head_padding == "SAME":
        lo = (hk - 1) // 2
        taps = jnp.pad(taps, ((0, 0), (lo, hk - 1 - lo), (lo, hk - 1 - lo), (0, 0), (0, 0), (0, 0)))
    ho, wo = taps.shape[1] - hk + 1, taps.shape[2] - hk + 1
    return sum(taps[:, i:i + ho, j:j + wo, i, j] for i in range(hk) for j in range(hk)) + head["bias"]


# Phase-grid cells per row block of `_fused_row_blocks` (its working set then stays in the caches).
CELLS_PER_BLOCK = 5000


def _fused_row_blocks(kernel, bias, stride, padding, head, head_kernel, x) -> jax.Array:
    # (B, H', W', 4), as `_fused_whole` with SAME heads, in blocks of phase-grid rows (a `lax.map`):
    # each block is an im2col matmul, the bias and ReLU, the head taps' matmul and their shifted sum,
    # on its rows plus the halo rows the head kernel reaches; head taps of pixels outside the
    # output are zeroed, as the heads' zero padding. Equal to `_fused_whole` to float rounding.
    k, s = kernel.shape[0], stride
    b, h, w, c_in = x.shape
    c_out, hk = kernel.shape[2], head_kernel
    sub, emin, pad_a, pad_b = _phase_kernel(kernel, stride, padding)
    L = sub.shape[0]
    outs, qs = _phase_geometry(x.shape, k, s, pad_a, pad_b)
    lo, hi = (hk - 1) // 2, hk - 1 - (hk - 1) // 2
    e0, e1 = -(-lo // s), -(-hi // s)  # halo rows of phase cells above and below a block
    n_blocks = int(np.clip(round(b * qs[0] * qs[1] / CELLS_PER_BLOCK), 1, max(1, qs[0] // 8)))
    nb = -(-qs[0] // n_blocks)
    n_blocks = -(-qs[0] // nb)
    rows = nb + e0 + e1
    xp = lax.pad(x, jnp.array(0, x.dtype), ((0, 0, 0), (e0 - emin, n_blocks * nb + e1 + L - 1 - h + emin, 0),
                                             (-emin, qs[1] + L - 1 - w + emin, 0), (0, 0, 0)))
    w_sub = sub.reshape(L * L * c_in, s * s * c_out)
    b_sub = jnp.tile(bias, s * s)
    w_head = head["kernel"].transpose(2, 0, 1, 3).reshape(c_out, hk * hk * 4)

    def block(q0):
        xb = lax.dynamic_slice_in_dim(xp, q0, rows + L - 1, axis=1)
        cols = jnp.concatenate([xb[:, i:i + rows, j:j + qs[1]] for i in range(L) for j in range(L)], -1)
        z = jax.nn.relu(jnp.dot(cols.reshape(-1, L * L * c_in), w_sub) + b_sub)
        taps = jnp.dot(z.reshape(-1, c_out), w_head).reshape(b, rows, qs[1], s, s, hk, hk, 4)
        taps = jnp.swapaxes(taps, 2, 3).reshape(b, rows * s, qs[1] * s, hk, hk, 4)[:, :, :outs[1]]
        row = (q0 - e0) * s + jnp.arange(rows * s)
        taps = jnp.where(((row >= 0) & (row < outs[0]))[None, :, None, None, None, None], taps, 0.0)
        taps = jnp.pad(taps, ((0, 0), (0, 0), (lo, hi), (0, 0), (0, 0), (0, 0)))
        r0 = e0 * s - lo
        return sum(taps[:, r0 + i:r0 + i + nb * s, j:j + outs[1], i, j] for i in range(hk) for j in range(hk))

    y = lax.map(block, jnp.arange(n_blocks) * nb)  # (n_blocks, B, nb·s, W', 4)
    return jnp.swapaxes(y, 0, 1).reshape(b, n_blocks * nb * s, outs[1], 4)[:, :outs[0]] + head["bias"]


def fused_last_and_heads(kernel: jax.Array, bias: jax.Array, stride: int, padding: str, head: dict,
                         head_kernel: int, head_padding: str, x: jax.Array) -> GraspMaps:
    """The last strided transposed conv (ReLU) and the linear heads, without interleaving its C channels.

    The head conv is Σ_taps shift(h @ W_tap), and the per-pixel matmuls commute with the
    depth-to-space, so only hk²·4 channels are interleaved (16 instead of 32 for GG-CNN). On the
    CPU, with SAME heads, it runs in blocks of rows (`_fused_row_blocks`: matmuls whose
    intermediates stay in the caches); elsewhere over the whole image as one conv. Both give
    `heads(relu(conv_transpose(x) + bias))` to float rounding.

    Args:
      kernel, bias: the last layer's (k, k, C_out, C_in) kernel and (C_out,) bias; stride, padding its own.
      head: {"kernel": (hk, hk, C_out, 4), "bias": (4,)}; head_kernel hk; head_padding "SAME" or "VALID".
      x: (B, H, W, C_in) float32, the last layer's input.

    Returns:
      GraspMaps with fields (B, H', W').
    """
    args = (kernel, bias, stride, padding, head, head_kernel)
    whole = lambda x: _fused_whole(*args, head_padding, x)
    if head_padding != "SAME":
        y = whole(x)
    else:
        y = lax.platform_dependent(x, cpu=lambda x: _fused_row_blocks(*args, x), default=whole)
    return GraspMaps(*(y[..., i] for i in range(4)))
