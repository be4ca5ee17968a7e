"""CPU latency of the ONNX-exported network (onnxruntime) beside gg's JAX paths, interleaved.

Measured on this machine, for one 300×300 image (and batches up to --max-batch for the networks):

  * `onnxruntime`: the `gg export onnx` graph (the network alone) on onnxruntime's CPU provider;
  * `jax_net`: the same network in JAX (`gg.nets.apply`, jitted), the like-for-like comparison;
  * `predict_grasp`: gg's whole pipeline (hole filling, network, smoothing, peaks), k = 1.

The three are called in turn (`time_interleaved`), so that they share the machine's state. It
prints a table with the machine and, with --out, writes everything as JSON. Needs `gg[onnx]`.

    python benchmarks/onnx_latency.py --out results/onnx_latency_cpu.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import time_interleaved  # noqa: E402

from gg.export import export_onnx, run_onnx, sample_input  # noqa: E402
from gg.nets import apply, load_pretrained  # noqa: E402
from gg.nets.postprocess import predict_grasp  # noqa: E402
from gg.provenance import machine, machine_info  # noqa: E402


def _ms(times: list[float]) -> dict:
    t = sorted(times)
    return {"median_ms": 1e3 * statistics.median(t), "p90_ms": 1e3 * t[int(0.9 * (len(t) - 1))], "calls": len(t)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="ggcnn_plus", help="packaged model (ggcnn, ggcnn_plus)")
    ap.add_argument("--max-batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds of timed calls per point (at least)")
    ap.add_argument("--out", help="JSON results file")
    a = ap.parse_args(argv)

    arch, params = load_pretrained(a.weights)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(arch, params, Path(tmp) / "net.onnx")
        net = jax.jit(lambda x: apply(arch, params, x))
        rows = []
        batch = 1
        while batch <= a.max_batch:
            x = sample_input(300, 300, batch=batch)
            xj = jnp.asarray(x)
            depth = np.asarray(x[..., 0] + 0.6, np.float32)  # metres; only the shape and values' range matter
            fns = {"onnxruntime": lambda: run_onnx(path, x),
                   "jax_net": lambda: jax.block_until_ready(net(xj))}
            if batch == 1:
                fns["predict_grasp"] = lambda: jax.block_until_ready(predict_grasp(arch, params, depth[0]))
            times = time_interleaved(fns, warmup=a.warmup, repeats=a.repeats, min_time_s=a.min_time)
            rows.append({"batch": batch, **{name: _ms(t) for name, t in times.items()}})
            batch *= 2
    print(f"{a.weights}, 300x300, {machine()}")
    print(f"{'batch':>5} {'onnxruntime ms':>15} {'jax_net ms':>11} {'predict_grasp ms':>17}")
    for r in rows:
        pg = f"{r['predict_grasp']['median_ms']:17.2f}" if "predict_grasp" in r else f"{'':>17}"
        print(f"{r['batch']:>5} {r['onnxruntime']['median_ms']:15.2f} {r['jax_net']['median_ms']:11.2f} {pg}")
    if a.out:
        Path(a.out).write_text(json.dumps({"command": "python benchmarks/onnx_latency.py " + " ".join(
            argv if argv is not None else sys.argv[1:]), "weights": a.weights, "machine": machine_info(),
            "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
