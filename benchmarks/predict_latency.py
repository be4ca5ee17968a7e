"""Latency and throughput of `gg.predict_grasp` vs the original PyTorch + scipy/skimage pipeline.

Measures, on this machine:
  * the median latency of `predict_grasp` for one 300×300 depth image (k=1, default σ's);
  * its throughput (images/s) for batches 1, 2, 4, … up to --max-batch;
  * the same for a reference pipeline written the way the original is used: the PyTorch
    GG-CNN of dougsm/ggcnn `models/ggcnn.py` (Conv2d / ConvTranspose2d, padding and
    output_padding as there; weights copied from ours, so the maps are close but not
    identical: the PyTorch port pads differently from Keras), `post_process_output`
    (torch atan2, `skimage.filters.gaussian` σ 2 / 2 / 1) and
    `skimage.feature.peak_local_max(min_distance=20, threshold_abs=0.2, num_peaks=1)`,
    one image at a time after the batched network, as the original evaluation loop.

It prints a table with the machine and writes everything to --out as JSON.

    python benchmarks/predict_latency.py --out results/predict_latency_cpu.json          # CPU
    python benchmarks/predict_latency.py --max-batch 1024 --out predict_latency_gpu.json  # GPU

`--batch-table` instead measures, interleaved in one run, `predict_grasp`'s time per image at each of
`--table-batches` (shipped GG-CNN+ by default, `--model`), beside the same work on the whole batch at
once (preprocessing, network, smoothing, peaks, jitted without the input checks: what `predict_grasp`
did before it ran batches in chunks on the CPU) and the network alone on the whole batch:

    python benchmarks/predict_latency.py --batch-table --note "..." --out results/predict_batch_cpu.json

Without torch installed the JAX part still runs and the reference is reported as skipped.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
from pathlib import Path

# The reference's OpenMP threads sleep between its calls instead of spinning on the cores that the
# interleaved gg calls (and its own skimage post-processing) then need; both sides ran faster so.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import gg  # noqa: E402
from gg.nets import apply, load_pretrained  # noqa: E402
from gg.nets import postprocess as pp  # noqa: E402
from gg.nets.postprocess import predict_grasp  # noqa: E402
from gg.rundir import write_json  # noqa: E402
from gg.provenance import cpu_model, machine_info  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import (depth_images, load_params, make_reference, network_cost, time_calls,  # noqa: E402
                          time_interleaved, time_rounds)


# --------------------------------------------------------------------------- per-image time against batch size

def _whole_batch_fn(arch):
    """predict_grasp's work (default settings, k=1) on the whole batch in one vmapped step, jitted, no checks."""
    smooth, peaks = jax.vmap(pp.smooth_maps), jax.vmap(pp.grasps_from_maps)

    def run(params, depth):
        pre = pp._preprocess_batch(depth)
        return peaks(smooth(apply(arch, params, pre.net_input[..., None])))

    return jax.jit(run)


def batch_table(arch, params, images: np.ndarray, batches: list[int], *, rounds: int, min_call_s: float) -> dict:
    """ms per image of `predict_grasp` and of the whole-batch network at each batch size, interleaved.

    Every round calls each (variant, batch) in turn; a call is repeated until it has run
    `min_call_s` and its mean is the round's figure; the medians over rounds are returned with
    each batch's ratio to batch 1 (above 1: a batch costs more per image than one image).
    """
    params = jax.device_put(params)
    net = jax.jit(lambda p, x: apply(arch, p, x))
    whole = _whole_batch_fn(arch)
    fns = {}
    for b in batches:
        x = jax.device_put(jnp.asarray(images[0] if b == 1 else images[:b]))
        xb, xn = jax.device_put(jnp.asarray(images[:b])), jax.device_put(jnp.asarray(images[:b, :, :, None]))
        fns[("predict_grasp", b)] = lambda x=x: jax.block_until_ready(predict_grasp(arch, params, x))
        fns[("whole_batch_pipeline", b)] = lambda xb=xb: jax.block_until_ready(whole(params, xb))
        fns[("network_whole_batch", b)] = lambda xn=xn: jax.block_until_ready(net(params, xn))
    for fn in fns.values():
        fn()
        fn()
    times, reps = time_rounds(fns, rounds=rounds, chunk_s=min_call_s)
    times = {key: [t / key[1] for t in ts] for key, ts in times.items()}
    table = {}
    for (name, b), t in times.items():
        table.setdefault(name, {})[b] = {"ms_per_image": 1e3 * statistics.median(t), "rounds": len(t),
                                         "calls_per_round": reps[(name, b)]}
    for rows in table.values():
        for b in rows:
            rows[b]["vs_batch1"] = rows[b]["ms_per_image"] / rows[1]["ms_per_image"]
    return table


def run_batch_table(args) -> int:
    """The --batch-table mode: the per-image table for one model, printed and written to --out."""
    if args.weights:
        arch, params, weights = load_params(args.weights)
    else:
        arch, params = load_pretrained(args.model)
        weights = f"gg.nets.load_pretrained({args.model!r})"
    batches = sorted(set(args.table_batches) | {1})
    images = depth_images(max(batches), np.random.default_rng(0))
    table = batch_table(arch, params, images, batches, rounds=args.repeats, min_call_s=args.min_time)
    results = {"benchmark": "predict_batch", "machine": machine_info(), "note": args.note, "weights": weights,
               "arch": arch.name, "image": [300, 300], "jax_backend": jax.default_backend(), "table": table}
    print(f"machine: {results['machine']}; {args.note}")
    print(f"{weights}: ms per image (median of {args.repeats} interleaved rounds; ratio to batch 1)")
    for name, rows in table.items():
        print(f"  {name:<20} " + "  ".join(f"b{b} {r['ms_per_image']:.2f} ({r['vs_batch1']:.2f})"
                                             for b, r in rows.items()))
    if args.out:
        print(f"wrote {write_json(args.out, results, indent=2, newline=False)}")
    return 0


# --------------------------------------------------------------------------- main

def main(argv=None) -> int:
    on_cpu = jax.default_backend() == "cpu"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-batch", type=int, default=16 if on_cpu else 1024)
    ap.add_argument("--repeats", type=int, default=30, help="timed calls per point (at least)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds of timed calls per point (at least)")
    ap.add_argument("--weights", default=None, help="Keras HDF5 (default: ../shared/weights, else random)")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--batch-table", action="store_true", help="only the per-image time against batch size")
    ap.add_argument("--table-batches", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--model", default="ggcnn_plus", help="shipped weights for --batch-table (without --weights)")
    ap.add_argument("--note", default="", help="free text stored with --batch-table results (e.g. a shared CPU)")
    args = ap.parse_args(argv)
    if args.batch_table:
        return run_batch_table(args)

    arch, params, weights = load_params(args.weights)
    rng = np.random.default_rng(0)
    batches = [b for b in (2 ** i for i in range(11)) if b <= args.max_batch]
    images = depth_images(max(batches), rng)
    dev = jax.devices()[0]
    machine = {"cpu": cpu_model(), "cpu_count": os.cpu_count(), "jax_backend": jax.default_backend(),
               "jax_device": getattr(dev, "device_kind", str(dev)), "jax": jax.__version__,
               "python": sys.version.split()[0], "gg": getattr(gg, "__version__", "dev")}

    params_dev = jax.device_put(params)

    def jax_fn(x):
        return lambda: jax.block_until_ready(predict_grasp(arch, params_dev, x))

    one = jax.device_put(jnp.asarray(images[0]))
    t1 = time_calls(jax_fn(one), warmup=args.warmup, repeats=args.repeats, min_time_s=args.min_time)
    results = {"machine": machine, "weights": weights, "arch": arch.name,
               "jax": {"latency_ms": {"median": 1e3 * statistics.median(t1), "min": 1e3 * min(t1), "n": len(t1)},
                       "throughput": {}}}
    for b in batches:
        xb = jax.device_put(jnp.asarray(images[:b]))
        tb = time_calls(jax_fn(xb), warmup=2, repeats=max(3, args.repeats // max(1, b // 8)),
                        min_time_s=args.min_time)
        results["jax"]["throughput"][b] = {"median_s": statistics.median(tb), "images_per_s": b / statistics.median(tb)}

    # Network alone, both transposed-conv forms: gg.nets.apply (lax.conv_transpose, zero-dilated
    # input on XLA CPU) and postprocess.network (sub-pixel convs, used by predict_grasp).
    results["jax"]["network_only_ms"] = {}
    for name, fwd in (("apply_conv_transpose", functools.partial(apply, subpixel=False)), ("subpixel", apply)):
        f = jax.jit(lambda p, x, fwd=fwd: fwd(arch, p, x))
        for b in sorted({1, max(batches)}):
            xb = jax.device_put(jnp.asarray(images[:b, :, :, None]))
            tb = time_calls(lambda: jax.block_until_ready(f(params_dev, xb)), warmup=2,
                            repeats=max(3, args.repeats // 4), min_time_s=args.min_time / 2)
            results["jax"]["network_only_ms"][f"{name}/batch{b}"] = 1e3 * statistics.median(tb)

    # The fraction of the machine's FLOP rate reached: the network's FLOPs (by hand, as torch_compare's
    # roofline) against XLA's rate on a large square matmul on this machine, timed here.
    n = 2048
    a = jax.device_put(jnp.ones((n, n), jnp.float32))
    mm = jax.jit(lambda a: a @ a)
    tg = time_calls(lambda: jax.block_until_ready(mm(a)), warmup=2, repeats=10, min_time_s=args.min_time / 2)
    gemm = 2 * n ** 3 / statistics.median(tg)
    flops = network_cost(arch, 300, 300)["flops"]
    results["flops_per_image"] = flops
    results["gemm_gflops"] = gemm / 1e9
    results["fraction_of_gemm_rate"] = {
        "predict_grasp": flops / (results["jax"]["latency_ms"]["median"] / 1e3) / gemm,
        "network": flops / (results["jax"]["network_only_ms"]["subpixel/batch1"] / 1e3) / gemm}

    ref, ref_info = (None, "skipped: --no-reference") if args.no_reference else make_reference(params)
    results["reference"] = {"info": ref_info}
    if ref is not None:
        import torch

        # The reference gets its best thread count (on a busy machine OpenMP threads can be slower
        # than one), and its one-image calls alternate with ours so that load changes hit both.
        by_threads, ours = {}, []
        for n in sorted({1, torch.get_num_threads()}):
            torch.set_num_threads(n)
            timed = time_interleaved({"ref": lambda: ref(images[:1]), "gg": jax_fn(one)}, warmup=args.warmup,
                                     repeats=args.repeats, min_time_s=args.min_time)
            by_threads[n] = timed["ref"]
            ours += timed["gg"]
        best = min(by_threads, key=lambda n: statistics.median(by_threads[n]))
        torch.set_num_threads(best)
        tr = by_threads[best]
        results["reference"]["info"] = ref_info = (
            f"{ref_info.split(',')[0]}, {best} thread(s) (fastest of {sorted(by_threads)})")
        results["reference"]["latency_ms_by_threads"] = {n: 1e3 * statistics.median(t) for n, t in by_threads.items()}
        results["reference"]["latency_ms"] = {"median": 1e3 * statistics.median(tr), "min": 1e3 * min(tr), "n": len(tr)}
        results["jax"]["latency_ms_interleaved"] = {"median": 1e3 * statistics.median(ours), "n": len(ours)}
        results["reference"]["throughput"] = {}
        for b in batches:
            tb = time_calls(lambda: ref(images[:b]), warmup=1, repeats=max(3, args.repeats // max(1, b // 8)),
                            min_time_s=args.min_time)
            results["reference"]["throughput"][b] = {"median_s": statistics.median(tb),
                                                     "images_per_s": b / statistics.median(tb)}
        results["speedup_one_image"] = (results["reference"]["latency_ms"]["median"]
                                        / results["jax"]["latency_ms_interleaved"]["median"])

    print(f"machine: {machine['cpu']} ({machine['cpu_count']} CPUs); JAX {machine['jax']} on "
          f"{machine['jax_backend']}: {machine['jax_device']}")
    print(f"weights: {weights}; reference: {ref_info}")
    lat = results["jax"]["latency_ms"]
    line = f"one 300x300 image: gg {lat['median']:.2f} ms (median of {lat['n']})"
    if ref is not None:
        rl = results["reference"]["latency_ms"]
        il = results["jax"]["latency_ms_interleaved"]["median"]
        line += f"; interleaved with the reference: gg {il:.2f} ms, reference {rl['median']:.2f} ms -> " \
                f"{results['speedup_one_image']:.2f}x"
    print(line)
    print("network only (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in results["jax"]["network_only_ms"].items()))
    fr = results["fraction_of_gemm_rate"]
    print(f"{flops / 1e9:.2f} GFLOP an image; a 2048² matmul runs at {gemm / 1e9:.0f} GFLOP/s here: "
          f"predict_grasp reaches {100 * fr['predict_grasp']:.0f} % of it, "
          f"the network alone {100 * fr['network']:.0f} %")
    print(f"{'batch':>6} {'gg img/s':>12} {'ref img/s':>12} {'ratio':>7}")
    for b in batches:
        g = results["jax"]["throughput"][b]["images_per_s"]
        r = results["reference"].get("throughput", {}).get(b, {}).get("images_per_s")
        rs, ratio = ("-", "-") if r is None else (f"{r:.1f}", f"{g / r:.2f}")
        print(f"{b:>6} {g:>12.1f} {rs:>12} {ratio:>7}")

    if args.out:
        print(f"wrote {write_json(args.out, results, indent=2, newline=False)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
