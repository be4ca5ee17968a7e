"""gg.provenance: the simulator digest ignores documentation, not code."""

from gg.provenance import code_fingerprint, simulator_digest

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


def test_fingerprint_changes_with_code():
    assert code_fingerprint(CODE.replace("2 * x", "3 * x")) != code_fingerprint(CODE)
    assert code_fingerprint(CODE.replace('"""Doubles x."""', 'y = "Doubles x."')) != code_fingerprint(CODE)


def test_simulator_digest_covers_every_physics_module(tmp_path, monkeypatch):
    # A code change in any module that changes a trial's physics (colliders included) must change
    # the digest; a docstring edit must not.
    from gg import provenance

    files = provenance.simulator_files()
    assert {p.name for p in files} == {"gripper.py", "mjcf.py", "trials.py", "colliders.py"}
    copies = []
    for p in files:
        copies.append(tmp_path / p.name)
        copies[-1].write_text(p.read_text())
    monkeypatch.setattr(provenance, "simulator_files", lambda: copies)
    base = provenance.simulator_digest()
    assert len(base) == 64 and base == simulator_digest()  # the copies digest like the package
    for c in copies:
        original = c.read_text()
        c.write_text(original + "\n_PROBE = 1\n")
        assert provenance.simulator_digest() != base, c.name
        c.write_text('"""Edited docstring."""\n' + original.split('"""', 2)[2]
                     if original.startswith('"""') else original)
        if original.startswith('"""'):
            assert provenance.simulator_digest() == base, c.name
        c.write_text(original)
