"""gg against PyTorch on one device, in one process: the GG-CNN reference, a strong PyTorch version, gg.

Three ways to go from a batch of 300×300 depth images to the top grasp of each, timed interleaved
(each round calls every variant in turn, so that load changes hit all of them):

  * `reference`: the original pipeline (`predict_latency.make_reference`): dougsm/ggcnn's PyTorch
    GG-CNN on the device, then the original CPU post-processing, image by image
    (`skimage.filters.gaussian`, `skimage.feature.peak_local_max`);
  * `torch_strong`: PyTorch at its best for the same work as gg: the network with Keras's 'same'
    padding (so that it computes gg's function), the four heads as one conv, channels-last,
    post-processing on the device (separable Gaussian as two 1-D convs with replicated borders,
    max-pool NMS, argmax), cudnn.benchmark, TF32, and torch.compile of the whole function;
  * `gg`: `gg.nets.postprocess.predict_grasp` (jitted, with its input checks), and `gg_core`, its
    jitted function alone.

Latency is batch 1; throughput is images/s at each --batches size. Every batch size also checks that
`torch_strong` and `gg` give the same top grasp (row and column within `--parity-px`, angle within
`--parity-rad` modulo π, same validity) on at least `--parity-min` of the images; the script exits 1
if not, so a table never compares different work. The roofline part gives FLOPs per image (by hand
from the layer shapes, and XLA's `cost_analysis` of gg's compiled function) and bytes per image
(XLA's estimate, and the activations an unfused network writes and reads).

    python benchmarks/torch_compare.py --out results/torch_compare_cpu.json          # CPU, batches 1 8
    python benchmarks/torch_compare.py --weights .gpu/ggcnn_rss_epoch29.hdf5 \\
        --batches 1 64 256 1024 --out $OUT/torch_compare.json                      # GPU (suite part `torch`)

Needs torch (`pip install -e ".[bench]"`), scipy and scikit-image; the device is CUDA when both torch
and jax see a GPU, else the CPU for both.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

# JAX preallocates 75 % of a GPU; torch in the same process needs room too. A fixed pool keeps JAX's
# allocator as it is in production (no on-demand growth), only smaller.
os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.45")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from gg.nets import GGCNN, apply, init, load_keras  # noqa: E402
from gg.image import gaussian_kernel1d  # noqa: E402
from gg.nets import postprocess as pp  # noqa: E402
from gg.provenance import machine_info  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import depth_images, make_reference, network_cost, time_rounds  # noqa: E402
from gg.nets.weights import rss_weights_path  # noqa: E402

SIGMAS = (2.0, 2.0, 1.0)  # quality, angle, width: the original post-processing's
MIN_DISTANCE, THRESHOLD = 20, 0.2


# --------------------------------------------------------------------------- FLOPs and bytes

def _same_pads(n: int, k: int, s: int) -> tuple[int, int]:
    # TensorFlow 'SAME' (Keras, lax.conv_general_dilated): output ceil(n/s), the odd pixel after.
    total = max((math.ceil(n / s) - 1) * s + k - n, 0)
    return total // 2, total - total // 2


def _transpose_crop(k: int, s: int) -> int:
    # Where lax.conv_transpose(SAME) starts inside the full (n-1)·s + k transposed-conv output
    # (gg.nets.subpixel._conv_transpose_pads: padding pad_a instead of k - 1 before).
    pad_a = k - 1 if s > k - 1 else math.ceil((k + s - 2) / 2)
    return k - 1 - pad_a


def xla_cost(arch, params, x) -> dict:
    """XLA's own estimate for gg's compiled `predict_grasp` on batch x: flops and bytes accessed."""
    lowered = pp._predict_grasp_jit.lower(arch, params, x, batched=True, k=1, sigmas=SIGMAS, mode="nearest",
                                          min_distance=MIN_DISTANCE, threshold=THRESHOLD, border=None, tta=False)
    cost = lowered.compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return {"flops": float(cost.get("flops", float("nan"))), "bytes_accessed": float(cost.get("bytes accessed",
                                                                                             float("nan")))}


# --------------------------------------------------------------------------- the strong PyTorch version

def make_torch_strong(params, device: str, *, compile_mode: str | None):
    """`fn(depth (B, H, W) float32 tensor on device) -> (B, 6) tensor` of row, col, angle, width_px, value, valid.

    The same function as gg's `predict_grasp(k=1)` on images without holes: clip(d - mean, -1, 1),
    GG-CNN with Keras 'same' padding, ½·atan2 then Gaussians σ 2 / 2 / 1 ('nearest' borders,
    truncate 4), peaks = pixels equal to their 41×41 window max, above the threshold, off the
    20-pixel border, not on a flat image; the first argmax; the angle wrapped to [-π/2, π/2).
    """
    import torch
    import torch.nn.functional as F

    dev = torch.device(device)
    layers = []
    for layer, p in zip(GGCNN.layers, params["layers"]):
        kern = torch.from_numpy(np.asarray(p["kernel"]).transpose(3, 2, 0, 1).copy()).to(dev)
        layers.append((layer, kern.contiguous(memory_format=torch.channels_last),
                       torch.from_numpy(np.array(p["bias"])).to(dev)))
    head_w = torch.from_numpy(np.asarray(params["head"]["kernel"]).transpose(3, 2, 0, 1).copy()).to(dev)
    head_w = head_w.contiguous(memory_format=torch.channels_last)
    head_b = torch.from_numpy(np.array(params["head"]["bias"])).to(dev)
    g2, g1 = (torch.from_numpy(gaussian_kernel1d(s).astype(np.float32)).to(dev) for s in SIGMAS[1:])

    def net(x):
        for layer, kern, bias in layers:
            k, s = layer.kernel, layer.stride
            if layer.kind == "conv":
                (t, b), (l, r) = _same_pads(x.shape[2], k, s), _same_pads(x.shape[3], k, s)
                x = F.conv2d(F.pad(x, (l, r, t, b)), kern, bias, stride=s)
            else:
                n0, n1 = x.shape[2] * s, x.shape[3] * s
                c = _transpose_crop(k, s)
                x = F.conv_transpose2d(x, kern, bias, stride=s)[:, :, c:c + n0, c:c + n1]
            x = F.relu(x)
        hk = GGCNN.head_kernel
        lo = (hk - 1) // 2
        return F.conv2d(F.pad(x, (lo, hk - 1 - lo, lo, hk - 1 - lo)), head_w, head_b)

    def blur(x, taps):
        # Separable Gaussian over (B, C, H, W), 'nearest' borders: one 1-D conv down, one across.
        r, c = (len(taps) - 1) // 2, x.shape[1]
        x = F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), taps.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)
        return F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), taps.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)

    def strong(depth):
        b, h, w = depth.shape
        d = depth - depth.mean(dim=(1, 2), keepdim=True)
        y = net(d.clamp(-1.0, 1.0)[:, None].contiguous(memory_format=torch.channels_last))
        qa = blur(torch.cat([y[:, :1], 0.5 * torch.atan2(y[:, 2:3], y[:, 1:2])], 1), g2)
        width = blur(y[:, 3:4] * pp.WIDTH_SCALE_PX, g1)
        q = qa[:, 0]
        peak = q == F.max_pool2d(q[:, None], 2 * MIN_DISTANCE + 1, stride=1, padding=MIN_DISTANCE)[:, 0]
        flat = peak.flatten(1).all(1)
        inside = torch.zeros(h, w, dtype=torch.bool, device=depth.device)
        inside[MIN_DISTANCE:h - MIN_DISTANCE, MIN_DISTANCE:w - MIN_DISTANCE] = True
        cand = peak & (q > THRESHOLD) & inside & ~flat[:, None, None]
        vals = torch.where(cand, q, torch.full_like(q, -math.inf)).flatten(1)
        i = torch.argmax(vals, 1)
        v = vals.gather(1, i[:, None])[:, 0]
        ok = v > -math.inf
        ang = qa[:, 1].flatten(1).gather(1, i[:, None])[:, 0]
        ang = torch.where(ang >= math.pi / 2, ang - math.pi, ang)
        wid = width[:, 0].flatten(1).gather(1, i[:, None])[:, 0]
        zero = torch.zeros_like(v)
        return torch.stack([torch.where(ok, (i // w).float(), zero), torch.where(ok, (i % w).float(), zero),
                            torch.where(ok, ang, zero), torch.where(ok, wid, zero), torch.where(ok, v, zero),
                            ok.float()], 1)

    fn = torch.compile(strong, mode=compile_mode, dynamic=False) if compile_mode else strong

    def call(depth):
        with torch.inference_mode():
            return fn(depth)

    return call, net


# --------------------------------------------------------------------------- timing and parity

def grasps_table(g) -> np.ndarray:
    """gg PixelGrasps with fields (B, 1) -> (B, 6) numpy rows of row, col, angle, width_px, value, valid."""
    return np.stack([np.asarray(a, np.float64)[:, 0] for a in (g.row, g.col, g.angle, g.width_px, g.quality,
                                                               g.valid)], 1)


def agreement(a: np.ndarray, b: np.ndarray, *, px: float, rad: float) -> dict:
    """Share of images whose top grasps agree: same validity and, where valid, row/col within px, angle mod π."""
    same_valid = (a[:, 5] > 0) == (b[:, 5] > 0)
    both = (a[:, 5] > 0) & (b[:, 5] > 0)
    dang = np.abs((a[:, 2] - b[:, 2] + np.pi / 2) % np.pi - np.pi / 2)
    close = (np.abs(a[:, 0] - b[:, 0]) <= px) & (np.abs(a[:, 1] - b[:, 1]) <= px) & (dang <= rad)
    ok = same_valid & (~both | close)
    return {"agree": float(ok.mean()), "n": int(len(ok)), "valid_a": int((a[:, 5] > 0).sum()),
            "valid_b": int((b[:, 5] > 0).sum()),
            "max_px": float(np.max(np.abs(a[both, :2] - b[both, :2]), initial=0.0)),
            "max_angle_rad": float(np.max(dang[both], initial=0.0))}


def _summary(times: list[float], batch: int, cost: dict) -> dict:
    m = statistics.median(times)
    ips = batch / m
    return {"median_s": m, "min_s": min(times), "rounds": len(times), "ms_per_image": 1e3 * m / batch,
            "images_per_s": ips, "gflop_per_s": ips * cost["flops"] / 1e9,
            "gb_per_s_activations": ips * cost["activation_bytes"] / 1e9}


# --------------------------------------------------------------------------- main

def _write(path: str | None, results: dict) -> None:
    if not path:
        return
    out = Path(path)
    from gg.io import write_bytes_atomic

    write_bytes_atomic(out, json.dumps(results, indent=2).encode())  # a temporary file of its own, then os.replace


def _devices(prefer_cpu: bool):
    import torch

    jdev = jax.devices()[0]
    on_gpu = not prefer_cpu and torch.cuda.is_available() and jdev.platform == "gpu"
    if not on_gpu:
        jdev = jax.devices("cpu")[0]
    return ("cuda" if on_gpu else "cpu"), jdev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=None, help="default 1 8 on CPU, 1 64 256 1024 on GPU")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved rounds per batch size")
    ap.add_argument("--chunk-s", type=float, default=0.05, help="seconds of calls per variant per round")
    ap.add_argument("--ref-max-batch", type=int, default=1024, help="largest batch the reference runs")
    ap.add_argument("--weights", default=None, help="Keras HDF5 (default ../shared/weights/..., else random init)")
    ap.add_argument("--compile-mode", default=None,
                    help="torch.compile mode (default reduce-overhead on CUDA, default on CPU; 'none' = eager)")
    ap.add_argument("--cpu", action="store_true", help="run on the CPU even when a GPU is there")
    ap.add_argument("--parity-px", type=float, default=1.0)
    ap.add_argument("--parity-rad", type=float, default=0.02)
    ap.add_argument("--parity-min", type=float, default=0.95)
    ap.add_argument("--note", default="", help="free text stored with the results (e.g. 'CPU shared with other jobs')")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    try:
        import torch
    except ImportError as e:
        raise SystemExit(f"torch_compare needs PyTorch ({e}); install it: pip install -e '.[bench]'") from None
    tdev, jdev = _devices(args.cpu)
    batches = args.batches or ([1, 8] if tdev == "cpu" else [1, 64, 256, 1024])
    if tdev == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        torch.set_float32_matmul_precision("high")
    mode = args.compile_mode or ("reduce-overhead" if tdev == "cuda" else "default")
    mode = None if mode == "none" else mode

    path = rss_weights_path(args.weights or "")
    if path.is_file():
        arch, params = load_keras(path)
        weights = str(path)
    elif args.weights:
        raise SystemExit(f"weights file not found: {path}")
    else:
        arch, params, weights = GGCNN, init(jax.random.key(0), GGCNN), "random init (key 0)"
    if arch != GGCNN:
        raise SystemExit(f"torch_compare ports GG-CNN only, {path} holds {arch.name or arch}")

    ref, ref_info = make_reference(params, device=tdev)
    if ref is None:
        raise SystemExit(f"the reference pipeline cannot run: {ref_info}")
    strong, strong_net = make_torch_strong(params, tdev, compile_mode=mode)
    images = depth_images(max(batches), np.random.default_rng(0))
    sync = torch.cuda.synchronize if tdev == "cuda" else (lambda: None)
    params_j = jax.device_put(params, jdev)

    # The strong network computes gg's function: check the raw maps once, on one image.
    x1 = np.clip(images[:1] - images[:1].mean(axis=(1, 2), keepdims=True), -1, 1)
    with torch.inference_mode():
        tmaps = strong_net(torch.from_numpy(x1[:, None]).to(tdev)).cpu().numpy()
    gmaps = apply(arch, params, jnp.asarray(x1[..., None]))
    net_diff = float(max(np.max(np.abs(tmaps[0, i] - np.asarray(m[0]))) for i, m in enumerate(gmaps)))

    cost = network_cost(arch, 300, 300)
    xb = jax.device_put(jnp.asarray(images[:max(batches)]), jdev)
    xla = xla_cost(arch, params_j, xb)
    cost_xla = {k: v / max(batches) for k, v in xla.items()}

    results = {"benchmark": "torch_compare", "machine": machine_info(), "note": args.note,
               "torch": torch.__version__, "torch_device": tdev,
               "torch_device_name": torch.cuda.get_device_name(0) if tdev == "cuda" else "cpu",
               "jax_device": str(jdev), "jax_device_kind": getattr(jdev, "device_kind", ""),
               "weights": weights, "compile_mode": mode or "eager", "reference": ref_info,
               "settings": {"tf32": tdev == "cuda", "cudnn_benchmark": tdev == "cuda", "channels_last": True,
                            "sigmas": SIGMAS, "min_distance": MIN_DISTANCE, "threshold": THRESHOLD},
               "strong_net_max_abs_diff_vs_gg": net_diff,
               "per_image": {"flops_by_hand": cost["flops"], "activation_bytes_by_hand": cost["activation_bytes"],
                             "xla_flops": cost_xla["flops"], "xla_bytes_accessed": cost_xla["bytes_accessed"],
                             "intensity_flop_per_byte_xla": cost_xla["flops"] / cost_xla["bytes_accessed"],
                             "xla_batch": max(batches)},
               "batches": {}}

    failed = []
    for b in batches:
        x_np = images[:b]
        x_t = torch.from_numpy(x_np).to(tdev)
        x_j = jax.device_put(jnp.asarray(x_np), jdev)

        def run_strong(x_t=x_t):
            out = strong(x_t)
            sync()
            return out

        def run_gg(x_j=x_j):
            return jax.block_until_ready(pp.predict_grasp(arch, params_j, x_j))

        def run_core(x_j=x_j):
            return jax.block_until_ready(pp._predict_grasp_jit(
                arch, params_j, x_j, batched=True, k=1, sigmas=SIGMAS, mode="nearest", min_distance=MIN_DISTANCE,
                threshold=THRESHOLD, border=None, tta=False))

        fns = {"torch_strong": run_strong, "gg": run_gg, "gg_core": run_core}
        if b <= args.ref_max_batch:
            fns = {"reference": lambda x_np=x_np: ref(x_np), **fns}
        t0 = time.perf_counter()
        for name, fn in fns.items():  # compiles (torch.compile, jit) and warms up; the reference compiles nothing
            for _ in range(1 if name == "reference" else 3):
                fn()
        warm_s = time.perf_counter() - t0

        ours = grasps_table(run_gg())
        theirs = run_strong().detach().cpu().numpy().astype(np.float64)
        par = agreement(theirs, ours, px=args.parity_px, rad=args.parity_rad)
        ref_rows = np.array([[*(g[0] if g else (0, 0, 0.0, 0.0)), 0.0, float(bool(g))] for g in ref(x_np)])
        ref_par = agreement(ref_rows, ours, px=args.parity_px, rad=args.parity_rad) if "reference" in fns else None
        if par["agree"] < args.parity_min:
            failed.append(f"batch {b}: torch_strong and gg agree on {par['agree']:.1%} < {args.parity_min:.0%}")

        times, _ = time_rounds(fns, rounds=args.rounds, chunk_s=args.chunk_s)
        results["batches"][b] = {"warmup_s": warm_s, "parity_strong_vs_gg": par, "parity_reference_vs_gg": ref_par,
                                 **{name: _summary(t, b, cost) for name, t in times.items()}}
        row = results["batches"][b]
        print(f"batch {b:>5}: " + ", ".join(f"{n} {row[n]['ms_per_image']:.3f} ms/img ({row[n]['images_per_s']:.0f}/s)"
                                            for n in fns) + f"; strong~gg {par['agree']:.0%}", flush=True)
        results["parity_ok"] = not failed
        _write(args.out, results)  # after every batch size: a run cut off by its timeout keeps what it measured

    print(f"machine: {results['machine']}; torch {torch.__version__} on {results['torch_device_name']}, "
          f"jax on {jdev}; compile mode {results['compile_mode']}; {args.note}")
    pi = results["per_image"]
    print(f"per image: {pi['flops_by_hand'] / 1e9:.3f} GFLOP (hand), {pi['xla_flops'] / 1e9:.3f} GFLOP and "
          f"{pi['xla_bytes_accessed'] / 1e6:.1f} MB (XLA, whole predict_grasp), "
          f"{pi['activation_bytes_by_hand'] / 1e6:.1f} MB activations unfused; strong net vs gg maps "
          f"max |diff| {net_diff:.2e}")
    for f in failed:
        print(f"PARITY FAILED: {f}")
    if args.out:
        print(f"wrote {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
