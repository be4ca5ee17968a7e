"""experiments/results_page.py: the page is made from the result JSON, with the thesis's numbers and the gaps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helpers import load_script  # noqa: E402

page_mod = load_script("experiments/results_page.py")


def write(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def synthetic_results(root: Path) -> None:
    """Minimal files with the schemas of the real ones (headline, off-nadir, view selection, scale, agreement);
    no search run."""
    write(root / "headline/headline.json", {
        "command": "python experiments/headline.py --preset full", "machine": "CPU: test box", "date": "2030-01-02",
        "config": {"cameras": [["thesis", 1.5], ["close", 0.5]], "backend": "c"}, "n_scenes": 200,
        "cells": {
            "thesis/ggcnn_plus": {"model": "ggcnn_plus", "camera": "thesis", "distance_m": 1.5, "trials": 200,
                                  "successes": 123, "success": 0.615, "wilson95": [0.546, 0.680],
                                  "stages": {"ok": 123, "slipped_lift": 77}, "top5_mean_success": 0.25,
                                  "top1_minus_top5_mean": 0.365, "top1_minus_top5_ci95": [0.3, 0.43],
                                  "max_quality_median": 0.777, "share_max_quality_ge_0.8": 0.4},
            "close/ggcnn_plus": {"model": "ggcnn_plus", "camera": "close", "distance_m": 0.5, "trials": 200,
                                 "successes": 150, "success": 0.75, "wilson95": [0.686, 0.805],
                                 "stages": {"ok": 150, "empty_close": 50}},
        }})
    write(root / "headline/calibration.json",
          {"thesis/ggcnn_plus": {"quality": [0.1, 0.5, 0.55, 0.95], "success": [0, 1, 0, 1]}})
    write(root / "offnadir_cpu.json", {
        "meta": {"command": "python experiments/offnadir.py --out results/offnadir_cpu", "date": "2030-01-03",
                 "commit": "abc123", "machine": "CPU: test box", "n_scenes": 100, "objects": 20,
                 "scenes_per_object": 5, "distance_m": 1.5, "weights": {"ggcnn": {"digest": "f" * 64}}},
        "rows": [
            {"model": "ggcnn", "pipeline": "straight_in", "elevation": 60.0, "n": 100, "success": 17, "rate": 0.17,
             "ci95": [0.109, 0.255], "views": {}},
            {"model": "ggcnn", "pipeline": "ortho", "elevation": 30.0, "n": 100, "success": 31, "rate": 0.31,
             "ci95": [0.228, 0.406],
             "views": {"top": {"n": 20, "success": 10}, "front": {"n": 70, "success": 20}, "side": {"n": 10,
                                                                                                 "success": 1}}},
        ]})
    write(root / "view_select/view_select.json", {
        "command": "python experiments/view_select.py --preset full", "commit": "def456", "machine": "CPU: test box",
        "date": "2030-01-04", "split": "test", "scenes": "40 scenes", "n_scenes": 40, "weights": {},
        "config": {"distance_m": 1.5, "k": 5},
        "results": {"ggcnn_plus/45": {"model": "ggcnn_plus", "elevation": 45.0, "selectors": {
            "oracle": {"n": 40, "successes": 30, "rate": 0.75, "ci95": [0.6, 0.86], "share_of_oracle": 1.0},
            "entropy": {"n": 40, "successes": 22, "rate": 0.55, "ci95": [0.4, 0.69],
                        "share_of_oracle": 0.7333}}}}})
    write(root / "scale/scale_select.json", {
        "command": "python experiments/scale_select.py --preset full --ship", "machine": "CPU: test box",
        "date": "2030-01-05", "n_scenes": 90, "config": {"cameras": [["thesis", 1.5], ["close", 0.5]]},
        "cells": {"thesis/ggcnn/1.0/tta": {"sim/success": 0.811, "sim/wilson95": [0.72, 0.88]},
                  "close/ggcnn/1.0/tta": {"sim/success": 0.722, "sim/wilson95": [0.62, 0.80]}},
        "best": {"ggcnn": {"reference_m": 1.0, "variant": "tta", "threshold": 0.2, "tta": True, "params": "0" * 16,
                           "mean_success": {"0.0": 0.5, "1.0": 0.767},
                           "variant_mean_success": {"default": 0.7, "tta": 0.767}}}})
    write(root / "sim_agreement_cpu.json", {
        "config": {"n_trials": 200}, "machine": {"cpu": "test cpu", "cores": 2}, "n_agree": 191, "agreement": 0.955,
        "stage_agreement": 0.94, "n_robust": 150, "robust_agreement": 1.0, "c_self_agreement": {"1e-06": 0.99},
        "c/metrics": {"sim/success": 0.6}, "mjx/metrics": {"sim/success": 0.61}})


def make_page(tmp_path: Path, *extra: str) -> str:
    out = tmp_path / "docs" / "results.md"
    assert page_mod.main(["--preset", "ci", "--results", str(tmp_path / "results"), "--out", str(out), *extra]) == 0
    return out.read_text()


def test_page_has_the_json_numbers_the_thesis_numbers_and_the_gaps(tmp_path):
    synthetic_results(tmp_path / "results")
    text = make_page(tmp_path)
    # 1. headline: 123/200 against the thesis's GG-CNN+ 83.5 % (Table 5.2, 90°): 61.5 - 83.5 = -22.0 points
    assert "123/200 = 61.5 %" in text and "54.6 – 68.0 %" in text
    assert "| 83.5 % | -22.0 pts |" in text
    assert "150/200 = 75.0 %" in text and "slipped_lift 77" in text
    assert "+36.5 pts (30.0 – 43.0 %)" in text  # top-1 minus top-5
    assert "50.0 % (n=2)" in text  # calibration bin [0.4, 0.6): qualities 0.5 (success) and 0.55 (failure)
    assert "python experiments/headline.py --preset full" in text and "2030-01-02" in text
    # 2. off-nadir: straight-in GG-CNN 60° 17 % vs Table 5.2's 36.5 %: -19.5 points; ortho 30° 31 % vs 26 %: +5.0
    assert "17/100 = 17.0 %" in text and "| 36.5 % | -19.5 pts |" in text
    assert "31/100 = 31.0 %" in text and "| 26.0 % | +5.0 pts |" in text
    assert "70.0 % / 28.6 % (thesis 40.5 % / 4.0 %)" in text  # front view: 70 of 100 chosen, 20 of 70 succeeded
    assert "commit: abc123" in text
    # 3. view selection against Table 5.3: entropy 55 % vs 68 %: -13.0 points
    assert "22/40 = 55.0 %" in text and "| 68.0 % | 82.4 % | -13.0 pts |" in text
    # 4. scale selection: chosen reference and variant with its validation rates
    assert "| 1.0 m | tta | 0.2 | on | 81.1 % [72.0 – 88.0 %] | 72.2 % [62.0 – 80.0 %] | 76.7 % |" in text
    # 5. no search JSON: the not-run line; the agreement file: 191/200 with its Wilson interval
    assert "not run yet: `python experiments/search_runs.py --preset gpu --stage evaluate`" in text
    assert "191/200 = 95.5 %" in text and "91.7 – 97.6 %" in text
    assert "commit: not recorded" in text  # headline.json has no commit
    # the other agreement files are absent
    assert "`sim_agreement_net_cpu.json`: not run yet" in text


def test_missing_json_gives_the_not_run_line(tmp_path):
    synthetic_results(tmp_path / "results")
    (tmp_path / "results/headline/headline.json").unlink()
    (tmp_path / "results/offnadir_cpu.json").unlink()
    text = make_page(tmp_path)
    assert "not run yet: `python experiments/headline.py --preset full`" in text
    assert "not run yet: `python experiments/offnadir.py --objects 100" in text
    assert "123/200" not in text and "17/100" not in text
    assert "22/40 = 55.0 %" in text  # the other sections stay


def test_plots_are_written_next_to_the_page(tmp_path):
    synthetic_results(tmp_path / "results")
    text = make_page(tmp_path, "--set", "plots=true")
    for name in ("headline.png", "offnadir.png"):
        png = tmp_path / "docs" / "results" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](results/{name})" in text


def test_weights_line_flags_results_made_with_other_weights():
    shipped = {"ggcnn": {"a" * 16, "b" * 64}}
    assert "(the shipped weights)" in page_mod.weights_line({"ggcnn": "a" * 16}, shipped)
    assert "**not the shipped weights**" in page_mod.weights_line({"ggcnn": "c" * 16}, shipped)
    assert "shipped" not in page_mod.weights_line({"ggcnn": "c" * 16}, None)


def test_bad_inputs_are_refused(tmp_path, capsys):
    assert page_mod.main(["--results", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r.md")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "results").mkdir()
    (tmp_path / "results/offnadir_cpu.json").write_text("{broken")
    assert page_mod.main(["--preset", "ci", "--results", str(tmp_path / "results"),
                          "--out", str(tmp_path / "r.md")]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        page_mod.main(["--preset", "nope"])


def test_offnadir_1000_rows_once_and_each_padding_shown():
    def run(pad, rows):
        return {"meta": {"config": {"padding": pad}, "command": "c", "weights": {}},
                "rows": [dict(model="ggcnn_plus", pipeline=p, elevation=60.0, n=10, success=s, rate=s / 10,
                              ci95=[0.0, 1.0]) for p, s in rows]}
    a = run(80, [("straight_in", 1), ("ortho", 4)])
    b = run(125, [("straight_in", 1), ("ortho", 7)])
    c = run(125, [("straight_in", 9)])
    c["meta"]["inference"] = {"ggcnn_plus": {"scale_reference_m": 1.0, "threshold": 0.2, "tta": True}}
    text = "\n".join(page_mod.offnadir_1000_section([("offnadir_1000_pad125", b), ("offnadir_1000_validated", c),
                                                     ("offnadir_1000", a)], None))
    body = [line for line in text.splitlines() if line.startswith("| GG-CNN+")]
    assert len(body) == 4  # straight-in once with the defaults, once validated; both paddings' orthographic rows
    assert any("| orthographic | 60° | 80 | entropy | defaults | 4/10" in line for line in body)
    assert any("| orthographic | 60° | 125 | entropy | defaults | 7/10" in line for line in body)
    assert any("| straight-in | 60° | — | — | validated | 9/10" in line for line in body)
    assert sum("| straight-in | 60° | — | — | defaults | 1/10" in line for line in body) == 1
    assert "70.0 %" in text  # the thesis's GG-CNN+ orthographic 60° beside ours
    assert "earlier weights" not in text
    a["meta"]["weights"] = {"ggcnn_plus": {"digest": "old"}}
    b["meta"]["weights"] = {"ggcnn_plus": {"digest": "new"}}
    text = "\n".join(page_mod.offnadir_1000_section([("offnadir_1000_pad125", b), ("offnadir_1000", a)],
                                                    {"ggcnn_plus": {"new"}}))
    marked = [line for line in text.splitlines() if "earlier weights" in line and line.startswith("| GG-CNN+")]
    assert len(marked) == 1 and "| 80 |" in marked[0]
    assert "not run yet" in "\n".join(page_mod.offnadir_1000_section([("offnadir_1000", None)], None))


def test_pooled_candidates_take_each_models_chosen_setting_in_each_run():
    # Two scale_select runs; in the second the candidate's chosen variant is another one. The pooled Δ must
    # read each run's chosen cells (4 scene pairs per camera and run: 16 pairs in all).
    def run(best_variant, cand_cells):
        cfg = {"cameras": [["thesis", 1.5], ["close", 0.5]], "models": ["base", "cand"], "paired_with": "base",
               "variants": [["default", 0.2, False], ["tta", 0.2, True]]}
        cells = {}
        for cam in ("thesis", "close"):
            cells[f"{cam}/base/1.0"] = {"per_scene/success": [1, 0, 1, 0]}
            cells[f"{cam}/base/1.0/tta"] = {"per_scene/success": [1, 1, 0, 0]}
            for k, v in cand_cells.items():
                cells[f"{cam}/cand/1.0{k}"] = {"per_scene/success": v}
        best = {"base": {"reference_m": 1.0, "variant": "default"},
                "cand": {"reference_m": 1.0, "variant": best_variant}}
        return {"config": cfg, "cells": cells, "best": best}

    a = run("default", {"": [1, 1, 1, 0], "/tta": [0, 0, 0, 0]})  # +1 of 4 per camera at its chosen default
    b = run("tta", {"": [0, 0, 0, 0], "/tta": [1, 1, 1, 1]})      # +2 of 4 per camera at its chosen tta
    assert page_mod.chosen_per_scene(b, "cand") == [1] * 8
    lines = page_mod.pooled_section([a, b])
    row = next(line for line in lines if line.startswith("| cand"))
    assert "| 16 |" in row and row.split("|")[3].strip().startswith("+37.5")  # (2 + 4) / 16 pairs
    assert page_mod.pooled_section([a, None]) == []
