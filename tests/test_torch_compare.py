"""benchmarks/torch_compare.py on the CPU at tiny sizes: it runs, its strong PyTorch port computes gg's
function, the parity check holds, and the FLOP count is the hand-derived one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="torch_compare needs PyTorch: pip install -e '.[bench]'")
pytest.importorskip("skimage", reason="the reference post-processing needs scikit-image")

from gg.nets import GGCNN  # noqa: E402
from helpers import load_script  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "torch_compare.py"


def _load():
    return load_script(SCRIPT)


tc = _load()


def test_network_cost_by_hand():
    # GG-CNN on 300×300, 2 FLOPs per multiply-add: conv 9×9 1→32 on 100², 5×5 32→16 on 50², 3×3 16→8
    # on 25²; transposed 3×3 8→8 from 25², 5×5 8→16 from 50², 9×9 16→32 from 100²; heads 2×2 32→4 on 300².
    want = 2 * (100 * 100 * 81 * 32 + 50 * 50 * 25 * 32 * 16 + 25 * 25 * 9 * 16 * 8 + 25 * 25 * 9 * 8 * 8
                + 50 * 50 * 25 * 8 * 16 + 100 * 100 * 81 * 16 * 32 + 300 * 300 * 4 * 32 * 4)
    assert want == 1_055_600_000
    assert tc.network_cost(GGCNN, 300, 300)["flops"] == want


def test_agreement_counts_angles_modulo_pi():
    a = np.array([[10, 10, 1.5, 30, 0.5, 1], [20, 20, 0.1, 30, 0.5, 1], [0, 0, 0, 0, 0, 0]], float)
    b = a.copy()
    b[0, 2] = 1.5 - np.pi  # the same grasp
    b[1, 0] = 23  # 3 px away
    r = tc.agreement(a, b, px=1, rad=0.02)
    assert r["agree"] == pytest.approx(2 / 3) and r["max_px"] == 3


def test_runs_on_cpu_with_parity(tmp_path, shared_weights):
    out = tmp_path / "tc.json"
    rc = tc.main(["--cpu", "--batches", "1", "2", "--rounds", "1", "--chunk-s", "0", "--compile-mode", "none",
                  "--weights", str(shared_weights / "ggcnn_rss_epoch29.hdf5"), "--out", str(out)])
    r = json.loads(out.read_text())
    assert rc == 0 and r["parity_ok"] and r["torch_device"] == "cpu"
    assert r["strong_net_max_abs_diff_vs_gg"] < 1e-4  # the Keras-padded port is gg's network
    for b in ("1", "2"):
        row = r["batches"][b]
        assert row["parity_strong_vs_gg"]["agree"] == 1.0
        assert set(row) >= {"reference", "torch_strong", "gg", "gg_core"}
        assert all(row[v]["images_per_s"] > 0 for v in ("reference", "torch_strong", "gg", "gg_core"))
    assert r["per_image"]["xla_flops"] > 0 and r["per_image"]["xla_bytes_accessed"] > 0
