"""gg.provenance: the simulator digest ignores documentation, not code."""

import ast
from pathlib import Path

from gg.provenance import SIMULATOR_EXEMPT, SIMULATOR_MODULES, code_fingerprint, simulator_digest

SIM = Path(__file__).resolve().parents[1] / "gg" / "sim"

CODE = '''"""Module doc."""


def f(x):
    """Doubles x."""
    return 2 * x  # why: twice
'''


def test_fingerprint_ignores_docstrings_and_comments():
    edited = (CODE.replace("Module doc.", "Another doc.").replace("Doubles x.", "x times two.")
              .replace("# why: twice", ""))
    assert code_fingerprint(edited) == code_fingerprint(CODE)
    # a function whose body is only a docstring keeps a body
    assert code_fingerprint('def g():\n    """Doc."""\n') == code_fingerprint("def g():\n    pass\n")


def test_fingerprint_is_the_python_3_11_dump_on_every_python():
    # 3.12 added empty `type_params` to functions and classes and 3.13 hides empty fields; the
    # fingerprint (and so the simulator digest of stored results) must not depend on either.
    src = "def f(x):\n    'doc'\n    return x\nclass C:\n    pass\n"
    assert code_fingerprint(src) == (
        "Module(body=[FunctionDef(name='f', args=arguments(posonlyargs=[], args=[arg(arg='x')], kwonlyargs=[], "
        "kw_defaults=[], defaults=[]), body=[Return(value=Name(id='x', ctx=Load()))], decorator_list=[]), "
        "ClassDef(name='C', bases=[], keywords=[], body=[Pass()], decorator_list=[])], type_ignores=[])")


def test_fingerprint_changes_with_code():
    assert code_fingerprint(CODE.replace("2 * x", "3 * x")) != code_fingerprint(CODE)
    assert code_fingerprint(CODE.replace('"""Doubles x."""', 'y = "Doubles x."')) != code_fingerprint(CODE)


def test_simulator_digest_covers_every_physics_module(tmp_path, monkeypatch):
    # A code change in any module that changes a trial's physics (colliders included) must change
    # the digest; a docstring edit must not.
    from gg import provenance

    files = provenance.simulator_files()
    package = simulator_digest()  # of the package's own files, before the copies replace them
    assert {p.name for p in files} == {"gripper.py", "mjcf.py", "trials.py", "colliders.py", "protocol.py",
                                       "c_runner.py", "mjx_runner.py", "warp_runner.py"}
    copies = []
    for p in files:
        copies.append(tmp_path / p.name)
        copies[-1].write_text(p.read_text())
    monkeypatch.setattr(provenance, "simulator_files", lambda: copies)
    base = provenance.simulator_digest()
    assert len(base) == 64 and base == package  # the copies digest like the package: content, not paths
    for c in copies:
        original = c.read_text()
        c.write_text(original + "\n_PROBE = 1\n")
        assert provenance.simulator_digest() != base, c.name
        c.write_text('"""Edited docstring."""\n' + original.split('"""', 2)[2]
                     if original.startswith('"""') else original)
        if original.startswith('"""'):
            assert provenance.simulator_digest() == base, c.name
        c.write_text(original)


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at any depth (function-level imports included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _sim_modules(imports: set[str]) -> set[str]:
    return {m.split(".")[2] for m in imports if m.startswith("gg.sim.") and (SIM / f"{m.split('.')[2]}.py").is_file()}


def test_every_mujoco_module_is_digested_or_exempt():
    # A new gg.sim module that imports mujoco (directly or inside a function) either changes trials,
    # and must be in the digest, or is listed as exempt with its reason.
    users = {p.stem for p in SIM.glob("*.py") if any(m == "mujoco" or m.startswith("mujoco.") for m in _imports(p))}
    assert users, "no gg.sim module imports mujoco: the scan is broken"
    missing = users - set(SIMULATOR_MODULES) - set(SIMULATOR_EXEMPT)
    assert not missing, f"add {sorted(missing)} to gg.provenance.SIMULATOR_MODULES (or SIMULATOR_EXEMPT, with a reason)"


def test_everything_run_trials_imports_is_digested():
    # The closure of gg.sim modules reachable from trials.py: each is digested, or exempt.
    seen, todo = set(), ["trials"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += sorted(_sim_modules(_imports(SIM / f"{m}.py")))
    assert {"protocol", "c_runner", "mjx_runner", "warp_runner", "colliders"} <= seen
    missing = seen - set(SIMULATOR_MODULES) - set(SIMULATOR_EXEMPT)
    assert not missing, f"add {sorted(missing)} to gg.provenance.SIMULATOR_MODULES"
    assert set(SIMULATOR_MODULES) <= {p.stem for p in SIM.glob("*.py")}  # no stale names
