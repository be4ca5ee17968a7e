"""tools/gpu: the suite's table resolves, fits the device tool's limits where it says so, and the runner and
the shell entry work (no GPU: the commands are printed, or are tiny stand-ins)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tarfile
import sys
from pathlib import Path

import pytest
from helpers import load_script  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SUITE_PY = REPO / "tools" / "gpu" / "suite.py"
ENTRY_SH = REPO / "tools" / "gpu" / "gpu_suite.sh"


def _load_suite():
    return load_script(SUITE_PY, "gpu_suite")


suite = _load_suite()


@pytest.mark.parametrize("name", list(suite.PARTS))
def test_every_part_resolves_to_valid_steps(name):
    part = suite.PARTS[name]
    assert part.name == name and part.purpose
    for holder, step in suite.flatten(name):
        assert holder in suite.PARTS
        assert step.argv and step.timeout_s > 0
        # Every `{OUT}/x` the command names is listed as an output, and every output is named somewhere.
        named = {m for a in (*step.argv, step.log or "") for m in re.findall(r"\{OUT\}/(\S+)", a)}
        assert named <= set(step.outputs) | ({step.log.removeprefix("{OUT}/")} if step.log else set())
        for out in step.outputs:
            assert any(out in a for a in (*step.argv, step.log or "")), (name, out)
        for pattern in (step.keep, step.drop):
            if pattern:
                re.compile(pattern)


@pytest.mark.parametrize("name", list(suite.PARTS))
def test_one_call_parts_fit_the_device_limit(name):
    # A part flagged one_call must finish inside one device command even when every step runs to its timeout;
    # the others carry the "over one call" flag in the --list table instead.
    worst = suite.worst_case_s(name)
    row = next(line for line in suite.markdown_table().splitlines() if line.startswith(f"| `{name}` |"))
    if suite.PARTS[name].one_call:
        assert worst < suite.CALL_LIMIT_S, (name, worst)
        assert "over one call" not in row
    else:
        assert "over one call" in row


def test_composites_name_existing_parts_and_cycles_are_refused():
    names = {item for p in suite.PARTS.values() for item in p.items if isinstance(item, str)}
    assert names <= set(suite.PARTS)
    assert [h for h, _ in suite.flatten("all")][:1] == ["nets"]
    assert len(suite.flatten("all")) == len(suite.flatten("nets")) + len(suite.flatten("sim"))
    step = suite.Step(("true",), 1)
    loop = {"a": suite.Part("a", "x", (step, "b")), "b": suite.Part("b", "y", ("a",))}
    with pytest.raises(ValueError, match="cycle"):
        suite.flatten("a", loop)
    with pytest.raises(KeyError, match="nope"):
        suite.flatten("c", {"c": suite.Part("c", "z", ("nope",))})


def test_the_shell_script_steps_are_kept():
    # Spot checks against the shell script this table replaced: env, timeout override, generated names.
    (_, agree), = [s for s in suite.flatten("agree1") if "agree_stress_gpu" in s[1].outputs]
    assert agree.env == {"JAX_DEFAULT_MATMUL_PRECISION": "highest"} and agree.timeout_s == 240
    assert [s.outputs[0] for _, s in suite.flatten("solver")] == [
        "solver_defaults.json", "solver_lsiterations4.json", "solver_iterations2.json",
        "solver_lsiterations4iterations2.json"]
    (_, train), (_, tar) = suite.flatten("weights")
    assert train.timeout({}) == 540 and train.timeout({"GG_TRAIN_S": "30"}) == 30
    assert "tar -cJf - " in tar.argv[-1] and tar.cwd == "runs/train_weights_gpu"
    assert [h for h, _ in suite.flatten("sidebyside")] == ["warp", "headline", "sidebyside", *["repeat"] * 3]


@pytest.mark.parametrize("name", list(suite.PARTS))
def test_dry_run_prints_every_step(name, tmp_path, capsys):
    assert suite.run_part(name, tmp_path, dry_run=True) == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    steps = suite.flatten(name)
    assert len(printed) == len(steps)
    for line, (_, step) in zip(printed, steps):
        assert "{OUT}" not in line
        assert f"timeout ${{{step.timeout_env}:-{step.timeout_s}}}" in line if step.timeout_env else (
            f"timeout {step.timeout_s} " in line)
        for out in step.outputs:
            assert f"{tmp_path}/{out}" in line
    assert list(tmp_path.iterdir()) == []  # nothing ran


def test_cli_list_and_dry_run(tmp_path):
    listed = subprocess.run([sys.executable, str(SUITE_PY), "--list"], capture_output=True, text=True, check=True)
    assert listed.stdout.strip() == suite.markdown_table()
    dry = subprocess.run([sys.executable, str(SUITE_PY), "headline", "--dry-run"], capture_output=True, text=True,
                         check=True, env={"OUT": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert f"--out {tmp_path}/speed_box16k.json" in dry.stdout


def test_readme_table_is_current():
    readme = (REPO / "tools" / "gpu" / "README.md").read_text()
    assert suite.markdown_table() in readme, "regenerate with: python3 tools/gpu/suite.py --list"


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_shell_entry_parses_and_lists_without_set_up():
    subprocess.run(["bash", "-n", str(ENTRY_SH)], check=True)
    listed = subprocess.run(["bash", str(ENTRY_SH), "--list"], capture_output=True, text=True, check=True)
    assert listed.stdout.strip() == suite.markdown_table()


def test_runner_filters_and_timeouts_end_only_their_step(tmp_path):
    py = sys.executable
    slow = suite.Step((py, "-c", "import time; print('started', flush=True); time.sleep(30)"), 1)
    chatty = suite.Step((py, "-c", "for i in range(5): print('batch', i); print('noise')"), 20,
                        keep="batch", tail=2, log="{OUT}/chatty.log", outputs=("chatty.log",), counts=("noise",))
    failing = suite.Step((py, "-c", "import sys, os; print(os.environ['GG_X']); sys.exit(3)"), 20, env={"GG_X": "x1"})
    missing = suite.Step(("tar", "-cf", "{OUT}/x.tar", "."), 20, cwd="{OUT}/no_such_run")
    parts = {"t": suite.Part("t", "test", (slow, chatty, failing, missing))}
    lines = []
    rc = suite.run_part("t", tmp_path, parts=parts, write=lines.append)
    text = "".join(lines)
    assert rc == 1
    assert "[t 1] timed out" in text and "[t 2] exit 0" in text and "[t 3] exit 3" in text
    assert "batch 3\nbatch 4\n" in text and "batch 2" not in text  # keep, then the last 2
    assert "lines with noise: 5" in text and "x1" in text
    assert (tmp_path / "chatty.log").read_text().count("batch") == 5
    assert "[t 4] exit 127" in text and "cannot start" in text  # e.g. a run folder that is not there
    assert "failed steps: t 1 (timed out), t 3 (exit 3), t 4 (exit 127)" in text


def test_pack_splits_an_archive_into_returnable_pieces(tmp_path):
    # A state over one returned file's limit comes back as pieces that join into the archive.
    assert suite.PIECE_MIB < 16  # the device tool returns files of at most 16 MiB
    (tmp_path / "src").mkdir()
    payload = os.urandom(2_500_000)  # incompressible: 3 pieces of 1 MiB
    (tmp_path / "src" / "state.bin").write_bytes(payload)
    step = suite.pack("s.tar.xz", "src", cwd="{OUT}", piece_mib=1)
    assert suite.run_step(step, tmp_path, write=lambda _: None) == 0
    pieces = sorted(tmp_path.glob("s.tar.xz.*"))
    assert [p.name for p in pieces] == ["s.tar.xz.00", "s.tar.xz.01", "s.tar.xz.02"]
    assert all(p.stat().st_size <= 1 << 20 for p in pieces)
    joined = tmp_path / "joined.tar.xz"
    joined.write_bytes(b"".join(p.read_bytes() for p in pieces))
    with tarfile.open(joined) as tar:
        assert tar.extractfile("src/state.bin").read() == payload
