"""The layering of gg: no import cycle between its subpackages and top-level modules, and the
geometry-only parts (gg.ortho, gg.nets) do not load the simulator.

A unit is a subpackage (gg.nets, gg.sim ...) or a top-level module (gg.cli, gg.io ...); every
`import gg...` counts, lazy ones inside functions too, since they are cycles all the same.
"""

import ast
import collections
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gg.geometry import FINGER_LENGTH, FINGER_THICKNESS, FINGER_WIDTH

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def _unit(module: str) -> str:
    """gg.nets.arch -> gg.nets; gg.cli -> gg.cli; gg -> gg."""
    return ".".join(module.split(".")[:2])


def _imports(tree: ast.AST):
    """(module name, line) of every absolute import in a module, at any depth."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno


def import_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], list[str]]]:
    """Edges between gg's units and, for each edge, where the imports are (file:line)."""
    edges, where = collections.defaultdict(set), collections.defaultdict(list)
    for path in sorted((ROOT / "gg").rglob("*.py")):
        rel = path.relative_to(ROOT)
        module = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        for name, line in _imports(ast.parse(path.read_text())):
            if (name == "gg" or name.startswith("gg.")) and _unit(name) != _unit(module):
                edges[_unit(module)].add(_unit(name))
                where[(_unit(module), _unit(name))].append(f"{rel}:{line}")
    return edges, where


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one unit (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(set(edges) | {w for ws in edges.values() for w in ws}):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_sees_a_cycle():
    ring = {"gg.a": {"gg.b"}, "gg.b": {"gg.c"}, "gg.c": {"gg.a"}, "gg.d": {"gg.a"}}
    assert cycles(ring) == [["gg.a", "gg.b", "gg.c"]]
    assert cycles({"gg.a": {"gg.b"}, "gg.b": set()}) == []


def test_no_import_cycle_between_units():
    edges, where = import_graph()
    found = cycles(edges)
    report = []
    for comp in found:
        report.append(" <-> ".join(comp))
        report += [f"    {a} -> {b}: {where[(a, b)][:4]}" for a in comp for b in sorted(edges[a]) if b in comp]
    assert not found, "import cycles between gg's units:\n" + "\n".join(report)


@pytest.mark.parametrize("module", ["gg.ortho", "gg.nets"])
def test_does_not_load_mujoco(module):
    code = f"import sys, {module}; print('mujoco' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False", f"import {module} loads mujoco"


def test_jaw_defaults_match_the_simulator_gripper():
    # the numbers are written twice (gg.sim.gripper's code is part of the simulator digest)
    gripper = pytest.importorskip("gg.sim.gripper")
    g = gripper.DEFAULT_GRIPPER
    sizes = (g.finger_length, g.finger_thickness, g.finger_width)
    assert sizes == (FINGER_LENGTH, FINGER_THICKNESS, FINGER_WIDTH)


def test_no_experiment_or_benchmark_script_imports_another():
    """Scripts share code through gg (the library), experiments/configs and benchmarks/bench_common.py
    or sim_sets.py (helpers, not scripts), never by importing each other."""
    for folder, shared in (("experiments", set()), ("benchmarks", {"bench_common", "sim_sets"})):
        scripts = {p.stem for p in (ROOT / folder).glob("*.py")} - shared
        assert scripts, folder
        for stem in sorted(scripts):
            tree = ast.parse((ROOT / folder / f"{stem}.py").read_text())
            for name, line in _imports(tree):
                assert name.split(".")[0] not in scripts, f"{folder}/{stem}.py:{line} imports the script {name}"
