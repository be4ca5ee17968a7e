"""The host-side cost of `predict_grasp`'s input checks: one fused call against two round trips.

    python benchmarks/predict_overhead.py [--size 48] [--rounds 400] [--out results/predict_overhead_cpu.json]
    python benchmarks/predict_overhead.py --size 300 --stages --out ...   # where the public call's time goes

`predict_grasp` computes the inputs' value report (params finite, depth units) inside its jitted
call and fetches it with the result: one dispatch and one host transfer. Before, the report was
its own jitted call and transfer, and the "has a valid pixel" flag a second fetch. This times
both ways interleaved, on a small image (where the host side dominates), with the shipped GG-CNN:
`fused` is the public `predict_grasp` (its Python checks included); `two round trips` is
`gg.checks.check_values` followed by the jitted core and the flag's fetch (without the Python
checks, so the difference is a lower bound on the saving).

`--stages` adds, interleaved with those two, the parts of the public call: `python_checks` (its
input checks on the host), `core` (the jitted call on a device-resident image, every output
waited for), `core_report` (the same, then the value report's fetch, as the public call does),
`core_host_input` (that from a numpy image: the host-to-device copy included) and `fused_device`
(the public call on a device-resident image).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from gg.checks import check_values
from gg.nets import postprocess as pp
from gg.nets.pretrained import load_pretrained
from gg.provenance import machine_info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=48)
    p.add_argument("--rounds", type=int, default=400)
    p.add_argument("--out", default="")
    p.add_argument("--note", default="", help="recorded with the result (e.g. what else ran on the machine)")
    p.add_argument("--stages", action="store_true", help="also time the public call's parts (module docstring)")
    p.add_argument("--weights", default="ggcnn", help="a packaged network: ggcnn or ggcnn_plus")
    a = p.parse_args()
    arch, params = load_pretrained(a.weights)
    x = np.full((a.size, a.size), 0.5, np.float32)
    x[a.size // 3:a.size // 2, a.size // 3:a.size // 2] = 0.45
    kw = dict(batched=False, k=1, sigmas=(2.0, 2.0, 1.0), mode="nearest", min_distance=20, threshold=0.2,
              border=None, tta=False)

    def two_round_trips():
        xj = jnp.asarray(x)
        check_values(params, xj, batched=False)
        g, ok, _ = pp._predict_grasp_jit(arch, params, xj, **kw)
        np.asarray(ok)
        return jax.block_until_ready(g)

    def fused():
        return jax.block_until_ready(pp.predict_grasp(arch, params, x))

    fns = {"two_round_trips": two_round_trips, "fused": fused}
    if a.stages:
        xd = jax.device_put(jnp.asarray(x))

        def python_checks():
            pp._check_inputs(arch, params, x)
            pp._check_sigmas(2.0, 2.0, 1.0, "nearest")
            pp._check_peaks(1, 20, 0.2, None, x.shape)
            pp._check_tta(False)

        def core():
            return jax.block_until_ready(pp._predict_grasp_jit(arch, params, xd, **kw))

        def core_report(xin=xd):
            g, ok, report = pp._predict_grasp_jit(arch, params, jnp.asarray(xin), **kw)
            jax.device_get((ok, report))
            return jax.block_until_ready(g)

        fns.update(python_checks=python_checks, core=core, core_report=core_report,
                   core_host_input=lambda: core_report(x),
                   fused_device=lambda: jax.block_until_ready(pp.predict_grasp(arch, params, xd)))
    times = {name: [] for name in fns}
    for f in fns.values():
        f()
    for _ in range(a.rounds):
        for name, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    out = {"benchmark": "predict_overhead", "note": a.note, "machine": machine_info(), "device": str(jax.devices()[0]),
           "weights": a.weights, "size": a.size, "rounds": a.rounds, "median_ms": ms,
           "ratio": ms["two_round_trips"] / ms["fused"]}
    print(f"{a.size}x{a.size}, {a.rounds} interleaved rounds on {out['device']}: two round trips "
          f"{ms['two_round_trips']:.3f} ms, fused {ms['fused']:.3f} ms ({out['ratio']:.2f}x)")
    if a.stages:
        print("  " + ", ".join(f"{k} {v:.3f} ms" for k, v in ms.items()))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
