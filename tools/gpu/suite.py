#!/usr/bin/env python3
"""The GPU suite as a table: each part is a list of steps (a command, its timeout, the files it writes) or of parts.

    python3 tools/gpu/suite.py PART              run one part (tools/gpu/gpu_suite.sh does the set-up, then this)
    python3 tools/gpu/suite.py PART --dry-run    print the part's commands as shell lines, run nothing
    python3 tools/gpu/suite.py --list            the parts, as the Markdown table of tools/gpu/README.md

Standard library only: on the GPU image gg's dependencies arrive as wheels, installed by the shell entry.
Output goes to $OUT (the device tool's output folder), else results/gpu/. Each step runs in its own process
group, which its timeout ends (SIGTERM, then SIGKILL 10 s later); a failed step is reported and the part goes on.
Paths are relative to the repository root, which the runner changes to first.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CALL_LIMIT_S = 600  # the device tool's limit on one command; a part flagged `one_call` must fit in it
KILL_GRACE_S = 10
W = ".gpu/ggcnn_rss_epoch29.hdf5"  # the published GG-CNN weights, carried in .gpu

# Output filters (grep -E patterns of the shell script this table replaces).
AGREE = "^agreement|Traceback|Error"
BATCH = "batch|Error|rror:"
MS = "ms/step|Error"
REPEAT = "backend|Error|rror:"


@dataclasses.dataclass(frozen=True)
class Step:
    """One command of a part. `{OUT}` in `argv`, `log` and `cwd` stands for the output folder.

    The printed output is the lines matching `keep` and not `drop`; with `tail`, only the last `tail` of them,
    once the step has ended. `log` receives the whole output; `counts` are substrings whose lines are counted
    after the step (a summary of a long log). `timeout_env`, when set in the environment, replaces `timeout_s`.
    """

    argv: tuple[str, ...]
    timeout_s: int
    outputs: tuple[str, ...] = ()  # files or folders written under $OUT, relative to it
    env: Mapping[str, str] = dataclasses.field(default_factory=dict)
    keep: str | None = None
    drop: str | None = None
    tail: int | None = None
    log: str | None = None
    counts: tuple[str, ...] = ()
    cwd: str | None = None
    timeout_env: str | None = None

    def timeout(self, environ: Mapping[str, str] = os.environ) -> int:
        """The step's timeout in seconds, after any override from the environment."""
        if self.timeout_env and environ.get(self.timeout_env):
            return int(environ[self.timeout_env])
        return self.timeout_s

    def shell(self, out: str) -> str:
        """The step as one bash line (what --dry-run prints); `out` replaces `{OUT}`."""
        sub = lambda s: s.replace("{OUT}", out)
        t = f"${{{self.timeout_env}:-{self.timeout_s}}}" if self.timeout_env else str(self.timeout_s)
        env = "".join(f"{k}={shlex.quote(v)} " for k, v in self.env.items())
        line = f"{env}timeout {t} {shlex.join(sub(a) for a in self.argv)}"
        filters = ([f"grep -E {shlex.quote(self.keep)}"] if self.keep else []) + (
            [f"grep -vE {shlex.quote(self.drop)}"] if self.drop else []) + ([f"tail -{self.tail}"] if self.tail else [])
        if self.log:
            log = shlex.quote(sub(self.log))
            line += f" >{log} 2>&1"
            if filters:
                line += f"; {filters[0]} {log}" + "".join(f" | {f}" for f in filters[1:])
        else:
            line = " | ".join([line + " 2>&1", *filters])
        for c in self.counts:
            line += f"; grep -cF {shlex.quote(c)} {shlex.quote(sub(self.log or ''))}"
        return f"(cd {shlex.quote(sub(self.cwd))} && {line})" if self.cwd else line


@dataclasses.dataclass(frozen=True)
class Part:
    """A named list of steps and other parts' names, run in order.

    `one_call`: whether the part is meant to fit one device call; its steps' timeouts then sum to under
    CALL_LIMIT_S (the test holds this). `wall` is the usual wall time, where it was measured.
    """

    name: str
    purpose: str
    items: tuple[Step | str, ...]
    one_call: bool = True
    wall: str = ""


def py(timeout_s: int, args: str, out: str | None = None, **kw) -> Step:
    """A `python3 SCRIPT ARGS` step; `out` (a name under $OUT) is appended as `--out {OUT}/out`."""
    argv = ("python3", *shlex.split(args)) + (("--out", "{OUT}/" + out) if out else ())
    kw.setdefault("outputs", (out,) if out else ())
    return Step(argv, timeout_s, **kw)


# The device tool returns at most 8 files of 16 MiB from $OUT: an archive comes back in pieces of PIECE_MIB.
PIECE_MIB = 12


def pack(name: str, what: str, timeout_s: int = 50, cwd: str | None = None, piece_mib: int = PIECE_MIB) -> Step:
    """`tar -cJ` of `what` (tar's arguments) split into {OUT}/`name`.00, .01, ... of `piece_mib` MiB each,
    so that a state larger than one returned file still comes back; `cat name.* > name` joins them."""
    line = f"set -o pipefail; tar -cJf - {what} | split -b {piece_mib}M -d - {{OUT}}/{name}."
    return Step(("bash", "-c", line), timeout_s, outputs=(f"{name}.",), cwd=cwd)


F32 = {"JAX_DEFAULT_MATMUL_PRECISION": "highest"}
STOCK = {"GG_STOCK_MJX_COLLIDERS": "1"}
DET = {"XLA_FLAGS": "--xla_gpu_deterministic_ops=true"}
PREDICT = f"benchmarks/predict_latency.py --max-batch 1024 --min-time 0.3 --repeats 10 --no-reference --weights {W}"
AGREE_ARGS = "experiments/sim_agreement.py --c-perturb 1e-5,1e-3 --c-replicas 2"
WARP_AGREE_ARGS = "experiments/sim_agreement.py --mjx-impl warp --c-perturb 1e-5,1e-3 --c-replicas 2"
SPEED_ARGS = "benchmarks/sim_throughput.py --batches 16384 --backends mjx --repeats 1"
PROFILE_ARGS = "benchmarks/sim_step_profile.py --object box --batch 16384 --steps 20"
REPEAT_ARGS = "benchmarks/sim_repeatability.py --object test:13 --batch 2048"
SOLVER_VARIANTS = ("", "--ls-iterations 4", "--iterations 2", "--ls-iterations 4 --iterations 2")  # ls 2: C never rests

PARTS: dict[str, Part] = {p.name: p for p in (
    Part("stage", "set-up only: installs the carried wheels into /tmp/site", (), wall="seconds"),
    Part("mini", "`predict_grasp` latency, orthographic pipeline, search cost", (
        py(110, PREDICT, "predict_gpu.json", tail=20),
        py(80, f"benchmarks/ortho_latency.py --weights {W} --batch 1 64 --repeats 10", "ortho_gpu.json", tail=12),
        py(85, "benchmarks/search_cost.py --measure-depth 1", "search_gpu.json", tail=12),
    ), wall="about 4.5 min"),
    # batch 1024 in its own process, JAX allocating on demand: with JAX's preallocation and the CUDA-graph
    # pools of torch.compile's smaller batches it ran out of the H200's memory (results/gpu_h200/README.md)
    Part("torch", "gg against the PyTorch reference (GPU net, CPU post-processing) and a strong PyTorch (GPU"
         " post-processing, cudnn.benchmark, TF32, torch.compile): batch 1, 64, 256 in one process, 1024 in a"
         " second; parity, FLOPs and bytes an image", (
        py(330, f"benchmarks/torch_compare.py --weights {W} --batches 1 64 256 --rounds 5",
           "torch_compare.json", tail=12),
        py(250, f"benchmarks/torch_compare.py --weights {W} --batches 1024 --rounds 5", "torch_compare_1024.json",
           tail=6, env={"XLA_PYTHON_CLIENT_PREALLOCATE": "false", "XLA_PYTHON_CLIENT_MEM_FRACTION": "0.5",
                        "PYTORCH_CUDA_ALLOC_CONF": "expandable_segments:True"}),
    )),
    Part("orthoprofile", "the orthographic pipeline's stages (plane fit, segmentation, views, network, peaks,"
         " clearance), interleaved, on the GPU and the host's CPU", (
        py(240, f"benchmarks/ortho_latency.py --profile --weights {W} --repeats 30", "ortho_profile_gpu.json",
           tail=30),
    )),
    Part("quick", "those of `mini` and the MJX box trial throughput", (
        py(110, PREDICT, "predict_gpu.json", tail=20),
        py(50, f"benchmarks/ortho_latency.py --weights {W} --batch 1 8 64 --repeats 20", "ortho_gpu.json", tail=12),
        py(110, "benchmarks/search_cost.py --measure-depth 1", "search_gpu.json", tail=12),
        py(90, "benchmarks/sim_throughput.py --object box --batches 256,4096 --c-max 256 --repeats 1",
           "sim_throughput_box.json", tail=12),
    ), wall="about 5.5 min"),
    Part("colliders", "`gg.sim.colliders` against MJX's own, and 4 against 20 solver iterations (box)", (
        py(150, "benchmarks/sim_throughput.py --object box --batches 4096,16384 --c-max 256 --repeats 1",
           "sim_throughput_box.json", tail=6),
        py(120, "benchmarks/sim_throughput.py --object box --batches 4096,16384 --backends mjx --repeats 1",
           "sim_throughput_box_stock.json", tail=4, env=STOCK),
        py(200, "benchmarks/sim_throughput.py --object box --batches 4096,16384 --c-max 256 --repeats 1"
           " --iterations 20", "sim_throughput_box_it20.json", tail=6),
    )),
    Part("simcore", "MJX trials/s and the JAX depth renderer", (
        py(260, "benchmarks/sim_throughput.py --object box --batches 256,4096,16384 --c-max 256 --repeats 1",
           "sim_throughput_box.json", tail=12),
        py(70, "benchmarks/render_throughput.py --batch 1 64 256 --scene-batch 256", "render_gpu.json", tail=12),
    ), wall="about 3 min"),
    Part("agree1", "MJX on the GPU against MuJoCo C on the host's cores (stress set, 200 trials): TF32 and float32"
         " dots", (
        py(240, AGREE_ARGS, "agree_stress_gpu_tf32", keep=AGREE),
        py(240, AGREE_ARGS, "agree_stress_gpu", keep=AGREE, env=F32),
    )),
    Part("agree2", "as `agree1` with 20 solver iterations (float32): stress set and GG-CNN+ grasps", (
        py(240, AGREE_ARGS + " --iterations 20", "agree_stress_gpu_it20", keep=AGREE, env=F32),
        py(240, AGREE_ARGS + " --grasps ggcnn_plus --scenes-per-object 20 --iterations 20", "agree_net_gpu_it20",
           keep=AGREE, env=F32),
    )),
    Part("headline", "the throughput target's figure: box, 16,384 trials, defaults (JAX implementation)", (
        py(150, "benchmarks/sim_throughput.py --object box --batches 16384 --backends mjx --repeats 1",
           "speed_box16k.json", keep="batch|Error"),
    ), wall="about 90 s"),
    Part("speed", "box and test:13, 16,384 trials: the defaults, and the contact cap, friction cone and time step as"
         " speed levers", (
        py(120, SPEED_ARGS + " --object box --batches 4096,16384", "speed_box.json", keep="batch"),
        py(90, SPEED_ARGS + " --object box --max-contact-points 16", "speed_box_mcp16.json", keep="batch"),
        py(90, SPEED_ARGS + " --object box --cone pyramidal --max-contact-points 16", "speed_box_pyr_mcp16.json",
           keep="batch"),
        py(90, SPEED_ARGS + " --object box --timestep 0.004 --close-time 0.3", "speed_box_dt4.json", keep="batch"),
        py(150, SPEED_ARGS + " --object test:13", "speed_test13.json", keep="batch"),
    )),
    Part("profile", "where a box step's time goes (16,384 worlds, float32, `benchmarks/sim_step_profile.py`): ours"
         " against MJX's colliders, and the contact cap", (
        py(200, PROFILE_ARGS, "profile_f32.json", keep=MS, env=F32),
        py(170, PROFILE_ARGS, "profile_f32_stock.json", keep=MS, env={**F32, **STOCK}),
        py(170, PROFILE_ARGS + " --max-contact-points 16", "profile_f32_mcp16.json", keep=MS, env=F32),
    )),
    Part("solver", "the cost of the solver's iteration settings (16,384 box worlds in the lift)", tuple(
        py(100, f"{PROFILE_ARGS} --stages dynamics,forward {v}",
           f"solver_{re.sub('[- ]', '', v) or 'defaults'}.json", keep=MS)
        for v in SOLVER_VARIANTS)),
    Part("warp", "`run_trials(backend=\"warp\")` on the box (its JAX baseline is `headline`, on the same held"
         " machine)", (
        py(400, "benchmarks/sim_throughput.py --object box --repeats 1 --batches 16384 --backends warp",
           "speed_box_warp.json", keep=BATCH, log="/tmp/warp.log", counts=("(cached)", "(compiled)")),
    )),
    Part("repeat", "run-to-run repeatability of Warp and JAX, and JAX with deterministic scatters (what they cost)", (
        py(120, REPEAT_ARGS + " --backends warp,mjx", "repeat_test13.json", keep=REPEAT),
        py(150, REPEAT_ARGS + " --backends mjx", "repeat_test13_det.json", keep=REPEAT, env=DET),
        py(170, "benchmarks/sim_throughput.py --object box --batches 16384 --backends mjx --repeats 1",
           "speed_box16k_det.json", keep=BATCH, env=DET),
    )),
    Part("sidebyside", "`warp`, `headline`, Warp and JAX on random_urdfs/130, then `repeat` (after `stage`, carrying"
         " .wpb and .gpu; most wanted first)", (
        "warp", "headline",
        py(170, "benchmarks/sim_throughput.py --object test:13 --batches 16384 --backends warp,mjx --repeats 1",
           "speed_test13_warp_mjx.json", keep=BATCH),
        "repeat",
    ), one_call=False, wall="about 8 min"),
    Part("agreewarp", "MJX's Warp implementation on the GPU against MuJoCo C (after `stage`, carrying .wpb and .gpu)", (
        py(280, WARP_AGREE_ARGS, "agree_stress_gpu_warp", keep=AGREE),
        py(280, WARP_AGREE_ARGS + " --grasps ggcnn_plus --scenes-per-object 20", "agree_net_gpu_warp", keep=AGREE),
    )),
    Part("nets", "the network set: predict_grasp, ortho, training speed, search cost, the sim heuristic's cost", (
        py(110, f"benchmarks/predict_latency.py --max-batch 1024 --weights {W}", "predict_gpu.json", tail=30),
        py(100, f"benchmarks/ortho_latency.py --weights {W} --batch 1 8 64 --repeats 30", "ortho_gpu.json", tail=15),
        py(60, "benchmarks/train_speed.py --images 256 --batch 4 32", "train_gpu.json", tail=6),
        py(170, "benchmarks/search_cost.py --measure-depth 1", "search_gpu.json", tail=15),
        py(200, "benchmarks/sim_heuristic_cost.py --objects 20 --scenes 5 --backend mjx", tail=8),
    ), one_call=False, wall="up to 10 min"),
    Part("sim", "the simulator set: the renderer, box and test:13 trial throughput", (
        py(100, "benchmarks/render_throughput.py --batch 1 16 64 256 1024 --scene-batch 256", "render_gpu.json",
           tail=15),
        py(240, "benchmarks/sim_throughput.py --object box --batches 1,256,1024,4096,16384 --c-max 1024",
           "sim_throughput_box.json", tail=20),
        py(240, "benchmarks/sim_throughput.py --object test:13 --batches 256,4096,16384 --c-max 1024",
           "sim_throughput_test13.json", tail=20),
    ), wall="up to 10 min"),
    Part("all", "`nets`, then `sim`", ("nets", "sim"), one_call=False),
    Part("mixed", "trials/s of a batch mixing the 100 test objects (the headline's scenes): the JAX implementation"
         " on the GPU, MuJoCo C on the host's cores, side by side; `predict_grasp`'s host overhead by stage", (
        py(400, "benchmarks/sim_throughput.py --object mixed:100 --batches 4000 --backends mjx --repeats 1",
           "mixed_mjx.json", keep=BATCH),
        py(90, "benchmarks/sim_throughput.py --object mixed:100 --batches 4000 --backends c --c-max 4000"
           " --repeats 1", "mixed_c.json", keep=BATCH),
        py(90, "benchmarks/predict_overhead.py --size 300 --stages --rounds 200 --weights ggcnn_plus",
           "predict_overhead_gpu.json", tail=3),
    )),
    Part("weights", "issue 18's weights: `train_weights --preset gpu`, resumable over calls on one held machine;"
         " tars the run folder", (
        py(540, "experiments/train_weights.py --preset gpu --ship --weights-dir runs/train_weights_gpu/shipped",
           timeout_env="GG_TRAIN_S", log="{OUT}/train_gpu.log", outputs=("train_gpu.log",), drop="step/s|it/s",
           tail=40),
        pack("train_gpu.tar.xz", "--exclude='epoch_*' --exclude='*.npy' --exclude='.*' .",
             cwd="runs/train_weights_gpu"),
    )),
    Part("search", "issue 21's search in the thesis's setting from GG-CNN, IoU heuristic (`search_runs.py --preset"
         " gpu`), resumable over calls on one held machine; tars the search folder (in pieces: `pack`)", (
        py(540, "experiments/search_runs.py --preset gpu --variant ggcnn_iou --set out=runs/search_gpu",
           timeout_env="GG_SEARCH_S", log="{OUT}/search_gpu.log", outputs=("search_gpu.log",), drop="step/s|it/s",
           tail=40),
        pack("search_gpu.tar.xz", "-C runs search_gpu"),
    )),
    Part("search_code_change", "part `search` resumed once after a change of the search's code that leaves its"
         " nodes' computation as it was (`--set allow_code_change=true`: the old code version is recorded in the"
         " search's identity.json and index); later calls use part `search`", (
        py(540, "experiments/search_runs.py --preset gpu --variant ggcnn_iou --set out=runs/search_gpu"
           " --set allow_code_change=true", timeout_env="GG_SEARCH_S", log="{OUT}/search_gpu.log",
           outputs=("search_gpu.log",), drop="step/s|it/s", tail=40),
        pack("search_gpu.tar.xz", "-C runs search_gpu"),
    )),
    Part("table", "the headline table with the GPU run's weights, MuJoCo C on the host's cores; tars the run folder", (
        py(540, "experiments/headline.py --preset full --weights-dir runs/train_weights_gpu/shipped"
           f" --rss-weights {W} --out runs/headline_gpu", timeout_env="GG_TABLE_S", log="{OUT}/headline_gpu.log",
           outputs=("headline_gpu.log",), tail=20),
        pack("headline_gpu.tar.xz", "-C runs headline_gpu"),
    )),
)}


def flatten(name: str, parts: Mapping[str, Part] = PARTS, _path: tuple[str, ...] = ()) -> list[tuple[str, Step]]:
    """The steps of part `name` in order, each with the name of the part that holds it.

    Raises:
      KeyError: a part names a part that does not exist.
      ValueError: parts name each other in a cycle.
    """
    if name in _path:
        raise ValueError(f"parts form a cycle: {' -> '.join((*_path, name))}")
    if name not in parts:
        raise KeyError(f"unknown part {name!r}" + (f" (named by {_path[-1]!r})" if _path else ""))
    steps = []
    for item in parts[name].items:
        steps += flatten(item, parts, (*_path, name)) if isinstance(item, str) else [(name, item)]
    return steps


def worst_case_s(name: str, parts: Mapping[str, Part] = PARTS) -> int:
    """The sum of the part's step timeouts (without overrides from the environment), seconds."""
    return sum(step.timeout_s for _, step in flatten(name, parts))


def markdown_table(parts: Mapping[str, Part] = PARTS) -> str:
    """The parts as a Markdown table: what each runs, its worst case (timeouts summed) and usual wall time."""
    rows = ["| part | what it runs | steps | worst case | wall time |", "|---|---|---|---|---|"]
    for p in parts.values():
        groups = []  # the items in order, a run of steps as "n steps"
        for key, run in itertools.groupby(p.items, key=lambda item: item if isinstance(item, str) else None):
            n = len(list(run))
            groups += [f"`{key}`"] * n if key else [f"{n} step" + "s" * (n > 1)]
        steps = " + ".join(groups)
        worst = worst_case_s(p.name, parts)
        fits = "" if p.one_call else ", **over one call**"
        rows.append(f"| `{p.name}` | {p.purpose} | {steps or '-'} | {worst} s{fits} | {p.wall} |")
    return "\n".join(rows)


def _kill(proc: subprocess.Popen, timed_out: threading.Event) -> None:
    timed_out.set()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(KILL_GRACE_S)
            return
        except subprocess.TimeoutExpired:
            pass


def run_step(step: Step, out: Path, write=None, environ: Mapping[str, str] = os.environ) -> int:
    """Runs one step with its timeout and filters; returns its exit status (124 when its timeout ended it).

    `write` receives the printed lines (default: sys.stdout.write).
    """
    write = write or sys.stdout.write
    sub = lambda s: s.replace("{OUT}", str(out))
    keep, drop = (re.compile(p) if p else None for p in (step.keep, step.drop))
    tail = collections.deque(maxlen=step.tail) if step.tail else None
    counts = dict.fromkeys(step.counts, 0)
    timeout = step.timeout(environ)
    log = None
    try:
        log = open(sub(step.log), "w") if step.log else None
        proc = subprocess.Popen([sub(a) for a in step.argv], cwd=sub(step.cwd) if step.cwd else None,
                                env={**environ, **step.env}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
    except OSError as e:
        if log:
            log.close()
        write(f"cannot start: {e}\n")
        return 127
    timed_out = threading.Event()
    timer = threading.Timer(timeout, _kill, (proc, timed_out))
    timer.start()
    try:
        for raw in proc.stdout:
            line = raw.decode(errors="replace")
            if log:
                log.write(line)
            for c in counts:
                counts[c] += c in line
            if (keep and not keep.search(line)) or (drop and drop.search(line)):
                continue
            if tail is None:
                write(line)
                sys.stdout.flush()
            else:
                tail.append(line)
        rc = proc.wait()
    finally:
        timer.cancel()
        if log:
            log.close()
    for line in tail or ():
        write(line)
    if counts:
        write("lines with " + ", ".join(f"{c}: {n}" for c, n in counts.items()) + "\n")
    return 124 if timed_out.is_set() else rc


def run_part(name: str, out: Path, *, dry_run: bool = False, parts: Mapping[str, Part] = PARTS,
             write=None) -> int:
    """Runs (or with `dry_run` prints) every step of part `name`; returns 1 if any step failed, else 0."""
    write = write or sys.stdout.write
    failed, last = [], None
    for i, (holder, step) in enumerate(flatten(name, parts)):
        if dry_run:
            write(("" if holder == last else f"# {holder}\n") + step.shell(str(out)) + "\n")
            last = holder
            continue
        write(f"[{holder} {i + 1}] $ {step.shell(str(out))}\n")
        sys.stdout.flush()
        t0 = time.monotonic()
        rc = run_step(step, out, write)
        status = "timed out" if rc == 124 else f"exit {rc}"
        write(f"[{holder} {i + 1}] {status} after {time.monotonic() - t0:.0f} s\n")
        if rc:
            failed.append(f"{holder} {i + 1} ({status})")
    if failed:
        write(f"[{name}] failed steps: {', '.join(failed)}\n")
    return 1 if failed else 0


def main(argv: Iterable[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("part", nargs="?", default="all", choices=list(PARTS), help="the part to run (default: all)")
    parser.add_argument("--list", action="store_true", help="print the parts as a Markdown table and exit")
    parser.add_argument("--dry-run", action="store_true", help="print the part's commands without running them")
    args = parser.parse_args(None if argv is None else list(argv))
    if args.list:
        print(markdown_table())
        return 0
    os.chdir(REPO)
    out = Path(os.environ.get("OUT") or "results/gpu").resolve()
    if not args.dry_run:
        out.mkdir(parents=True, exist_ok=True)
    return run_part(args.part, out, dry_run=args.dry_run)


if __name__ == "__main__":
    sys.exit(main())
