"""The layering of gg: no import cycle between its modules, the subpackages' dependencies as
docs/conventions.md ("Layers") states them, and the geometry-only parts (gg.ortho, gg.nets) do not
load the simulator.

The graph is read from the source text (ast), one node per module (gg.nets.arch, gg.cli, gg ...):

- `import gg.a.b` and `from gg.a.b import name` depend on the module gg.a.b; `from gg.a import b`
  on gg.a.b when that is a module (else on gg.a, whose `__init__` holds the name);
- relative imports are resolved against the importing module's package;
- imports inside functions count (lazy imports are real dependencies: a cycle through one fails
  at call time instead of import time), imports under `if TYPE_CHECKING:` do not (never run).

A unit is a subpackage (gg.nets, gg.sim ...) or a top-level module (gg.cli, gg.io ...).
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

# The layers as they are (docs/conventions.md, "Layers"). FOUNDATION: small modules that import
# only each other. LAYERS: each subpackage (and gg.pipelines) with exactly the other layers it
# imports, besides FOUNDATION; the order is gg.data < gg.nets < gg.ortho, gg.sim < gg.pipelines
# < gg.search. APPLICATIONS: entry points, which may import anything and which no layer imports.
FOUNDATION = {"gg.checks", "gg.config", "gg.geometry", "gg.image", "gg.io", "gg.parallel", "gg.progress",
              "gg.provenance", "gg.rundir", "gg.samples", "gg.stats", "gg.types"}
LAYERS = {
    "gg.data": set(),
    "gg.nets": {"gg.data"},  # gg.nets.train, verdict_train: datasets, labels, augmentation
    "gg.ortho": {"gg.nets"},
    "gg.sim": {"gg.data", "gg.nets"},  # gg.sim.dataset writes gg.data files; gg.sim.agreement (lazily) nets
    "gg.pipelines": {"gg.nets", "gg.ortho", "gg.sim"},
    "gg.search": {"gg.data", "gg.nets", "gg.pipelines", "gg.sim"},  # gg.search.sim_heuristic: gg.pipelines
    "gg.mining": {"gg.nets", "gg.pipelines", "gg.sim"},  # a network's own grasps, simulated
}
APPLICATIONS = {"gg", "gg.cli", "gg.demo", "gg.export", "gg.predict6d"}


def _unit(module: str) -> str:
    """gg.nets.arch -> gg.nets; gg.cli -> gg.cli; gg -> gg."""
    return ".".join(module.split(".")[:2])


def gg_sources(root: Path = ROOT) -> dict[str, tuple[str, str]]:
    """{module name: (path relative to root, source text)} of every module of gg under `root`."""
    out = {}
    for path in sorted((root / "gg").rglob("*.py")):
        rel = path.relative_to(root)
        out[".".join(rel.with_suffix("").parts).removesuffix(".__init__")] = (str(rel), path.read_text())
    return out


def _targets(module: str, is_package: bool, node: ast.AST, modules) -> list[str]:
    """The modules an import statement of `module` names (gg's or not), `from A import b` as A.b
    where that is one of `modules`."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:  # relative: from the package of `module`, level - 1 packages up
        package = module.split(".") if is_package else module.split(".")[:-1]
        package = package[:len(package) - node.level + 1]
        base = ".".join(package + ([node.module] if node.module else []))
    else:
        base = node.module
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def _is_type_checking(node: ast.AST) -> bool:
    t = getattr(node, "test", None)
    return isinstance(node, ast.If) and (getattr(t, "id", None) == "TYPE_CHECKING"
                                         or getattr(t, "attr", None) == "TYPE_CHECKING")


def module_imports(module: str, is_package: bool, tree: ast.AST, modules):
    """(target module, line, lazy) of every import in `module` that runs: at any depth, lazy when
    inside a function, none under `if TYPE_CHECKING:`."""
    def walk(node, lazy):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                for target in _targets(module, is_package, child, modules):
                    yield target, child.lineno, lazy
            elif _is_type_checking(child):
                yield from walk(ast.Module(body=child.orelse, type_ignores=[]), lazy)
            else:
                yield from walk(child, lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    yield from walk(tree, False)


def module_graph(sources: dict[str, tuple[str, str]]) -> dict[str, dict[str, list[str]]]:
    """{module: {gg module it imports: ["path:line", "path:line (lazy)" ...]}}; a name below a
    module (gg.sim.trials.run_trials) counts as that module."""
    edges: dict[str, dict[str, list[str]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for module, (rel, text) in sources.items():
        for target, line, lazy in module_imports(module, rel.endswith("__init__.py"), ast.parse(text), sources):
            if target != "gg" and not target.startswith("gg."):
                continue
            while target not in sources and "." in target:
                target = target.rsplit(".", 1)[0]
            where = f"{rel}:{line}" + (" (lazy)" if lazy else "")
            if target != module and where not in edges[module][target]:
                edges[module][target].append(where)
    return edges


def unit_graph(edges: dict[str, dict[str, list[str]]]) -> dict[str, dict[str, list[str]]]:
    """The same between units, without a unit's imports of itself."""
    units: dict[str, dict[str, list[str]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for a, targets in edges.items():
        for b, where in targets.items():
            if _unit(a) != _unit(b):
                units[_unit(a)][_unit(b)] += where
    return units


def cycles(edges) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), each sorted, in order."""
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
    return sorted(out)


def _cycle_report(edges, found) -> str:
    lines = []
    for comp in found:
        lines.append(" <-> ".join(comp))
        lines += [f"    {a} -> {b}: {edges[a][b][:4]}" for a in comp for b in sorted(edges.get(a, ())) if b in comp]
    return "\n".join(lines)


def layer_violations(units) -> list[str]:
    """Where the unit graph departs from FOUNDATION / LAYERS / APPLICATIONS."""
    out = []
    known = FOUNDATION | set(LAYERS) | APPLICATIONS
    for u in sorted(set(units) | {w for ws in units.values() for w in ws}):
        if u not in known:
            out.append(f"{u} is in no layer: add it to FOUNDATION, LAYERS or APPLICATIONS (and docs/conventions.md)")
    for a in sorted(units):
        for b in sorted(units[a]):
            where = units[a][b][:3]
            if b in APPLICATIONS and a not in APPLICATIONS:
                out.append(f"{a} imports the application {b}: {where}")
            elif a in FOUNDATION and b not in FOUNDATION:
                out.append(f"the foundation module {a} imports {b}: {where}")
            elif a in LAYERS and b in LAYERS and b not in LAYERS[a]:
                out.append(f"{a} imports {b}, which LAYERS does not allow it: {where}")
    for a, allowed in sorted(LAYERS.items()):
        for b in sorted(allowed - set(units.get(a, ()))):
            out.append(f"LAYERS lets {a} import {b}, which it no longer does: drop it here and in docs/conventions.md")
    return out


def test_import_resolution():
    sources = {
        "gg": ("gg/__init__.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from gg import c\n"),
        "gg.a": ("gg/a/__init__.py", "from . import x\nfrom .x import f\n"),
        "gg.a.x": ("gg/a/x.py", "from gg import b, c\nfrom ..b import y as _\n"
                                "def g():\n    from gg.a import name\n    import gg.c.deep.thing\n"),
        "gg.b": ("gg/b/__init__.py", ""),
        "gg.b.y": ("gg/b/y.py", "from gg import parallel\nfrom gg.c import Name\nimport numpy\n"),
        "gg.c": ("gg/c.py", ""),
        "gg.parallel": ("gg/parallel.py", "import gg.b.y as _\n"),
    }
    g = module_graph(sources)
    assert {a: sorted(b) for a, b in g.items()} == {
        "gg.a": ["gg.a.x"],  # `from . import x` and `from .x import f`
        "gg.a.x": ["gg.a", "gg.b", "gg.b.y", "gg.c"],  # gg.b, gg.c; ..b.y; lazy gg.a and gg.c.deep.thing
        "gg.b.y": ["gg.c", "gg.parallel"],  # `from gg import parallel` is gg.parallel, not gg
        "gg.parallel": ["gg.b.y"],
    }  # gg's TYPE_CHECKING import does not count
    assert g["gg.a.x"]["gg.a"] == ["gg/a/x.py:4 (lazy)"]
    assert cycles(g) == [["gg.a", "gg.a.x"], ["gg.b.y", "gg.parallel"]]  # inside a unit, too
    assert cycles(unit_graph(g)) == [["gg.b", "gg.parallel"]]


def test_cycle_finder_sees_a_cycle():
    ring = {"gg.a": {"gg.b"}, "gg.b": {"gg.c"}, "gg.c": {"gg.a"}, "gg.d": {"gg.a"}}
    assert cycles(ring) == [["gg.a", "gg.b", "gg.c"]]
    assert cycles({"gg.a": {"gg.b"}, "gg.b": set()}) == []


def test_no_import_cycle_between_modules():
    edges = module_graph(gg_sources())
    found = cycles(edges)
    assert not found, "import cycles between gg's modules:\n" + _cycle_report(edges, found)


def test_no_import_cycle_between_units():
    units = unit_graph(module_graph(gg_sources()))
    found = cycles(units)
    assert not found, "import cycles between gg's units:\n" + _cycle_report(units, found)


def test_layers_are_as_documented():
    bad = layer_violations(unit_graph(module_graph(gg_sources())))
    assert not bad, "\n".join(bad)
    doc = (ROOT / "docs" / "conventions.md").read_text()
    assert "## Layers" in doc
    for a, allowed in LAYERS.items():
        assert f"`{a}`" in doc, f"docs/conventions.md does not name {a}"


def test_checks_see_an_injected_cycle_and_an_unlisted_dependency():
    sources = gg_sources()
    rel, text = sources["gg.data.rect"]
    # a lazy import of the simulator by gg.data: the cycle gg.data.rect -> gg.sim.dataset -> gg.data.rect
    # (gg.data -> gg.sim -> gg.data between units), and a dependency that LAYERS does not allow
    sources["gg.data.rect"] = (rel, text + "\n\ndef _injected():\n    from gg.sim import dataset\n")
    edges = module_graph(sources)
    assert any({"gg.data", "gg.sim"} <= set(c) for c in cycles(unit_graph(edges)))
    assert any("gg.data imports gg.sim" in v for v in layer_violations(unit_graph(edges)))
    assert any({"gg.data.rect", "gg.sim.dataset"} <= set(c) for c in cycles(edges))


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
            for name, line, _ in module_imports(stem, False, tree, {}):
                assert name.split(".")[0] not in scripts, f"{folder}/{stem}.py:{line} imports the script {name}"
