"""gg.provenance: the simulator digest ignores documentation, not code."""

from gg.provenance import code_fingerprint, simulator_digest

CODE = '''"""Module doc."""


def f(x):
    """Doubles x."""
    return 2 * x  # why: twice
'''


def test_fingerprint_ignores_docstrings_and_comments():
    edited = CODE.replace("Module doc.", "Another doc.").replace("Doubles x.", "x times two.").replace("# why: twice", "")
    assert code_fingerprint(edited) == code_fingerprint(CODE)
    # a function whose body is only a docstring keeps a body
    assert code_fingerprint('def g():\n    """Doc."""\n') == code_fingerprint("def g():\n    pass\n")


def test_fingerprint_changes_with_code():
    assert code_fingerprint(CODE.replace("2 * x", "3 * x")) != code_fingerprint(CODE)
    assert code_fingerprint(CODE.replace('"""Doubles x."""', 'y = "Doubles x."')) != code_fingerprint(CODE)


def test_simulator_digest_is_stable():
    assert simulator_digest() == simulator_digest() and len(simulator_digest()) == 64
