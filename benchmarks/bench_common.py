"""Helpers shared by the benchmark scripts (not a benchmark): timers, test images, the weights,
and the original PyTorch + skimage pipeline that the speed figures are ratios against."""

from __future__ import annotations

import math
import time

import jax
import numpy as np

from gg.nets import GGCNN, init, load_keras
from gg.geometry import intrinsics_from_fov
from gg.nets.weights import rss_weights_path, shared_dir

SHARED_WEIGHTS = shared_dir() / "weights"


def time_calls(fn, *, warmup: int, repeats: int, min_time_s: float = 0.0) -> list[float]:
    """Seconds per call of fn() (fn must block until its result is ready)."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start < min_time_s and len(times) < 100 * repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return times


def time_interleaved(fns: dict, *, warmup: int, repeats: int, min_time_s: float = 0.0) -> dict[str, list[float]]:
    """Like time_calls for several functions, called in turn so that they share the machine's state."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times, start = {name: [] for name in fns}, time.perf_counter()
    while len(times[next(iter(fns))]) < repeats or (time.perf_counter() - start < min_time_s
                                                    and len(times[next(iter(fns))]) < 100 * repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    return times


def depth_images(n: int, rng: np.random.Generator) -> np.ndarray:
    """n 300×300 depth images (metres): the reference-npz scenes if present, else synthetic."""
    ref = SHARED_WEIGHTS / "ggcnn_rss_reference.npz"
    if ref.is_file():
        base = np.load(ref)["depth_m"].astype(np.float32)
    else:
        yy, xx = np.mgrid[:300, :300]
        base = np.stack([0.7 - 0.05 * np.exp(-((yy - 150) ** 2 + (xx - 140) ** 2) / 800.0)]).astype(np.float32)
    idx = rng.integers(0, len(base), n)
    return base[idx] + rng.normal(0, 1e-3, (n, 300, 300)).astype(np.float32)


def load_params(weights: str | None):
    path = rss_weights_path(weights or "")
    if path.is_file():
        arch, params = load_keras(path)
        return arch, params, str(path)
    if weights:
        raise SystemExit(f"weights file not found: {path}")
    return GGCNN, init(jax.random.key(0), GGCNN), "random init (key 0)"


def make_reference(params, device: str = "cpu"):
    """The original pipeline in PyTorch + scipy/skimage, or None if torch is missing.

    The network runs on `device` (a torch device name); the post-processing on the CPU, one
    image at a time, as the original evaluation loop.
    """
    try:
        import torch
        import torch.nn as nn
        import torch.nn.functional as F
        from skimage.feature import peak_local_max
        from skimage.filters import gaussian
    except ImportError as e:
        return None, f"skipped: {e}"

    class GGCNNTorch(nn.Module):
        # dougsm/ggcnn models/ggcnn.py (PyTorch master), verbatim layer definitions.
        def __init__(self):
            super().__init__()
            self.conv1 = nn.Conv2d(1, 32, 9, stride=3, padding=3)
            self.conv2 = nn.Conv2d(32, 16, 5, stride=2, padding=2)
            self.conv3 = nn.Conv2d(16, 8, 3, stride=2, padding=1)
            self.convt1 = nn.ConvTranspose2d(8, 8, 3, stride=2, padding=1, output_padding=1)
            self.convt2 = nn.ConvTranspose2d(8, 16, 5, stride=2, padding=2, output_padding=1)
            self.convt3 = nn.ConvTranspose2d(16, 32, 9, stride=3, padding=3, output_padding=1)
            self.pos_output = nn.Conv2d(32, 1, kernel_size=2)
            self.cos_output = nn.Conv2d(32, 1, kernel_size=2)
            self.sin_output = nn.Conv2d(32, 1, kernel_size=2)
            self.width_output = nn.Conv2d(32, 1, kernel_size=2)

        def forward(self, x):
            x = F.relu(self.conv1(x))
            x = F.relu(self.conv2(x))
            x = F.relu(self.conv3(x))
            x = F.relu(self.convt1(x))
            x = F.relu(self.convt2(x))
            x = F.relu(self.convt3(x))
            return self.pos_output(x), self.cos_output(x), self.sin_output(x), self.width_output(x)

    net = GGCNNTorch().eval()
    mods = [net.conv1, net.conv2, net.conv3, net.convt1, net.convt2, net.convt3]
    with torch.no_grad():
        for m, p in zip(mods, params["layers"]):
            # Keras conv (k,k,in,out) and transposed conv (k,k,out,in) -> torch (out|in, in|out, k, k).
            m.weight.copy_(torch.from_numpy(np.asarray(p["kernel"]).transpose(3, 2, 0, 1).copy()))
            m.bias.copy_(torch.from_numpy(np.array(p["bias"])))
        hk, hb = np.asarray(params["head"]["kernel"]), np.asarray(params["head"]["bias"])
        for i, m in enumerate([net.pos_output, net.cos_output, net.sin_output, net.width_output]):
            m.weight.copy_(torch.from_numpy(hk[..., i:i + 1].transpose(3, 2, 0, 1).copy()))
            m.bias.copy_(torch.from_numpy(hb[i:i + 1].copy()))
    net = net.to(device)

    def post_process_output(q_img, cos_img, sin_img, width_img):
        # dougsm/ggcnn models/common.py
        q_img = q_img.cpu().numpy().squeeze()
        ang_img = (torch.atan2(sin_img, cos_img) / 2.0).cpu().numpy().squeeze()
        width_img = width_img.cpu().numpy().squeeze() * 150.0
        q_img = gaussian(q_img, 2.0, preserve_range=True)
        ang_img = gaussian(ang_img, 2.0, preserve_range=True)
        width_img = gaussian(width_img, 1.0, preserve_range=True)
        return q_img, ang_img, width_img

    def reference(depth_batch: np.ndarray):
        grasps = []
        with torch.no_grad():
            d = depth_batch - depth_batch.mean(axis=(1, 2), keepdims=True)
            x = torch.from_numpy(np.clip(d, -1, 1)[:, None].astype(np.float32)).to(device)
            pos, cos, sin, width = net(x)
            for i in range(len(depth_batch)):
                q, ang, w = post_process_output(pos[i], cos[i], sin[i], width[i])
                peaks = peak_local_max(q, min_distance=20, threshold_abs=0.2, num_peaks=1)
                grasps.append([(int(r), int(c), float(ang[r, c]), float(w[r, c])) for r, c in peaks])
        return grasps

    return reference, f"torch {torch.__version__} on {device}, {torch.get_num_threads()} threads"


def _calibrate(fn, target_s: float) -> int:
    t = time.perf_counter()
    fn()
    dt = time.perf_counter() - t
    return max(1, min(1000, int(target_s / max(dt, 1e-6))))


def time_rounds(fns: dict, *, rounds: int, chunk_s: float) -> tuple[dict, dict]:
    """({name: seconds per call in each of `rounds` rounds}, {name: calls per round}).

    A round calls every fn in turn, each n times in a row.

    n per function makes a chunk last about `chunk_s` (fast functions on a GPU would otherwise be
    timed one call at a time); every fn must block until its result is ready. Each fn has had its
    warm-up calls before.
    """
    n = {name: _calibrate(fn, chunk_s) for name, fn in fns.items()}
    out = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t = time.perf_counter()
            for _ in range(n[name]):
                fn()
            out[name].append((time.perf_counter() - t) / n[name])
    return out, n


def network_cost(arch, h: int, w: int) -> dict:
    """FLOPs (2 per multiply-add) and activation bytes of one image through `arch`, by hand.

    A conv costs H_out·W_out·k²·C_in·C_out multiply-adds; a strided transposed conv the same over
    its input pixels (each scatters k² taps; the zeros a dilated form multiplies are not counted);
    the heads H·W·hk²·C·4. `activation_bytes` is float32 input plus every layer's output written
    once and read once (what a network without fusion moves, weights aside).
    """
    flops, act, c = 0, 4 * h * w, 1
    for layer in arch.layers:
        if layer.kind == "conv":
            h, w = math.ceil(h / layer.stride), math.ceil(w / layer.stride)
            flops += 2 * h * w * layer.kernel ** 2 * c * layer.features
        elif layer.kind == "conv_transpose":
            flops += 2 * h * w * layer.kernel ** 2 * c * layer.features
            h, w = h * layer.stride, w * layer.stride
        else:
            raise SystemExit(f"network_cost: layer kind {layer.kind!r} is not counted here")
        c = layer.features
        act += 2 * 4 * h * w * c
    flops += 2 * h * w * arch.head_kernel ** 2 * c * 4
    act += 2 * 4 * h * w * 4
    return {"flops": flops, "activation_bytes": act}


def box_scene(size: int, elevation_deg: float = 60.0, distance: float = 1.5, fov_deg: float = 40.0):
    """Ray-cast a 12×6×6 cm box on the plane z = 0 (the tests' analytic scene): depth, intrinsics, extrinsics."""
    e = math.radians(elevation_deg)
    pos = distance * np.array([0.0, math.cos(e), math.sin(e)])
    fwd = -pos / np.linalg.norm(pos)
    right = np.array([-1.0, 0.0, 0.0])
    down = np.cross(fwd, right)
    ext = np.eye(4)
    ext[:3, :3], ext[:3, 3] = np.stack([right, down, fwd], 1), pos
    k = intrinsics_from_fov(size, size, fov_deg)
    f, c = k.fx, k.cx
    cols, rows = np.meshgrid(np.arange(size), np.arange(size))
    d = np.stack([(cols - c) / f, (rows - c) / f, np.ones((size, size))], -1) @ ext[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(-pos[2] / d[..., 2] > 0, -pos[2] / d[..., 2], np.inf)
        half, centre = np.array([0.06, 0.03, 0.03]), np.array([0.0, 0.0, 0.03])
        t1, t2 = (centre - half - pos) / d, (centre + half - pos) / d
        tmin, tmax = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
    t = np.where((tmin <= tmax) & (tmin > 0), np.minimum(t, tmin), t)
    return t.astype(np.float32), k, ext.astype(np.float32)
