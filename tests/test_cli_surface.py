"""The `gg` command's surface: --version, a light start-up (lazy imports), broken pipes."""

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gg
from gg import cli

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
HEAVY = ("jax", "jaxlib", "flax", "optax", "mujoco", "matplotlib", "scipy", "h5py")


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=300)


def _gg(args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gg.cli", *map(str, args)], text=True, env=ENV, timeout=300, **kw)


def test_version(capsys, monkeypatch):
    assert cli.main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out == f"gg {importlib.metadata.version('gg')}\n"
    # Without an installed distribution (e.g. a source checkout on sys.path), gg.__version__.
    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)
    monkeypatch.setattr(importlib.metadata, "version", missing)
    assert cli.version() == gg.__version__
    r = _gg(["--version"], capture_output=True)
    assert r.returncode == 0 and r.stdout.startswith("gg ") and r.stderr == ""


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["predict", "--help"], ["train", "--help"],
                                  ["import-keras", "--help"]])
def test_start_up_loads_no_heavy_module(argv):
    # `gg --help` must stay fast (< 0.5 s): neither jax nor flax (nor the simulator) may load.
    code = ("import sys\nfrom gg import cli\nrc = cli.main(%r)\n"
            "print('RESULT', rc, [m for m in %r if m in sys.modules])") % (argv, HEAVY)
    r = _python(code)
    line = [l for l in r.stdout.splitlines() if l.startswith("RESULT")][-1]
    assert line == "RESULT 0 []", (line, r.stderr)


def test_import_gg_is_lazy_and_keeps_its_names():
    code = """
import sys
import gg
assert not any(m in sys.modules for m in ("jax", "flax")), "import gg loaded jax"
from gg.types import GGError, GraspMaps, PixelGrasps
from gg.geometry import Intrinsics
from gg.nets.postprocess import find_grasps, predict_grasp, predict_maps
assert gg.GGError is GGError and gg.PixelGrasps is PixelGrasps and gg.GraspMaps is GraspMaps
assert gg.Intrinsics is Intrinsics
assert (gg.predict_grasp, gg.predict_maps, gg.find_grasps) == (predict_grasp, predict_maps, find_grasps)
assert gg.nets.GGCNN.name == "ggcnn" and gg.nets.load_pretrained is not None
assert set(gg.__all__) <= set(dir(gg)) and {"pipelines", "sim", "ortho", "search", "data"} <= set(dir(gg))
try:
    gg.no_such_name
except AttributeError as e:
    assert "no_such_name" in str(e)
else:
    raise AssertionError("gg.no_such_name did not raise")
print("OK")
"""
    r = _python(code)
    assert r.stdout.strip() == "OK", r.stderr


def test_every_lazy_name_resolves():
    # every name `import gg` offers (its lazy table, __all__, dir(gg)) must import; a module entry is
    # the module gg.<name> itself
    names = set(gg._LAZY) | set(gg.__all__) | set(dir(gg))
    broken = []
    for name in sorted(names):
        try:
            value = getattr(gg, name)
        except (ImportError, AttributeError) as e:
            broken.append(f"gg.{name}: {type(e).__name__}: {e}")
            continue
        module, attr = gg._LAZY.get(name, (None, ""))
        if attr is None and (module != f"gg.{name}" or value is not importlib.import_module(module)):
            broken.append(f"gg.{name} is {module}, not the module gg.{name}")
    assert set(gg.__all__) <= set(gg._LAZY) and not broken, broken


def test_checkpoint_imported_before_nets():
    # importing gg.nets.checkpoint before the rest of gg.nets must work too.
    r = _python("from gg.nets.checkpoint import load_checkpoint\nimport gg.search.beam, gg.nets.pretrained as p\n"
                "arch, params = p.load_pretrained('ggcnn')\nprint('OK')")
    assert r.stdout.strip() == "OK", r.stderr


def test_pipelines_is_lazy():
    r = _python("import sys, gg\nassert 'gg.pipelines' not in sys.modules\n"
                "assert callable(gg.pipelines.planar_grasps)\nprint('OK')")
    assert r.stdout.strip() == "OK", r.stderr


@pytest.fixture(scope="module")
def small_depth(tmp_path_factory):
    d = np.full((96, 96), 0.6, np.float32)
    d[30:66, 40:56] = 0.55
    path = tmp_path_factory.mktemp("small") / "d.npy"
    np.save(path, d)
    return path


def _closed_pipe_run(args) -> subprocess.CompletedProcess:
    read, write = os.pipe()
    os.close(read)  # every write to stdout now fails with EPIPE, as after `| head -c1` has exited
    try:
        return _gg(args, stdout=write, stderr=subprocess.PIPE)
    finally:
        os.close(write)


def test_broken_pipe_is_one_line_not_a_traceback(small_depth, tmp_path):
    for args in (["predict", small_depth, "--out", tmp_path / "o.png"], ["--version"]):
        r = _closed_pipe_run(args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, r.stderr
        assert len(lines) == 1 and lines[0].startswith("gg: error:") and "broken pipe" in lines[0], r.stderr
        assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr


class _ClosedStdout:
    def write(self, s):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        pass


def test_broken_pipe_in_process(capsys, monkeypatch, small_depth, tmp_path):
    monkeypatch.setattr(sys, "stdout", _ClosedStdout())
    assert cli.main(["predict", small_depth, "--out", tmp_path / "o.png"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gg: error:") and "broken pipe" in err[0]


def test_out_into_missing_folder_fails_before_any_work(capsys, small_depth, tmp_path):
    rc = cli.main(["predict", str(small_depth), "--out", str(tmp_path / "no" / "such" / "o.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0] == (f"gg: error: --out {tmp_path / 'no' / 'such' / 'o.png'}: folder {tmp_path / 'no' / 'such'} "
                      f"does not exist; create it first (mkdir -p {tmp_path / 'no' / 'such'})")
    assert not (tmp_path / "no").exists()


def test_subprocess_predict_json_is_strict(small_depth, tmp_path):
    # The output parses without NaN / Infinity even where a value could be missing.
    r = _gg(["predict", small_depth, "--fx", 100, "--fy", 100, "--cx", 47.5, "--cy", 47.5, "--scale-reference", 0,
             "--out", tmp_path / "o.png"], capture_output=True)
    assert r.returncode == 0, r.stderr

    def no_constant(name):
        raise AssertionError(f"invalid JSON constant {name}")
    out = json.loads(r.stdout, parse_constant=no_constant)
    assert out["grasps"] and out["grasps"][0]["frame"] == "camera_optical"
