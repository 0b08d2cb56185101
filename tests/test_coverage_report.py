"""The coverage report: its pooling over folds and suites, and the README's coverage block generated from its JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.coverage_report import (
    BEGIN,
    CUT,
    END,
    _suite,
    cut_names,
    fold_standard_error,
    readme_block,
    summary,
    tasks_for,
)

ROOT = Path(__file__).resolve().parents[1]


def _run(name: str, folds: list[tuple[int, float, float]]) -> dict:
    return {"set": name, "target": "position", "primitive": "promp", "confidence": 0.9545,
            "per_axis": {"cross-validated": 0.0}, "joint": {"cross-validated": 0.0},
            "folds": [{"samples": n, "cross-validated": {"per_axis": a, "joint": j}} for n, a, j in folds]}


def test_summary_pools_folds_and_suites_by_samples():
    runs = [_run("simulator:0", [(100, 1.0, 0.5), (300, 0.9, 1.0)]), _run("simulator:1", [(600, 0.8, 0.0)]),
            _run("hammer", [(10, 0.7, 0.7)])]
    out = summary(runs, ["simulator:0", "simulator:1"], [])
    dev = out["simulator-dev/position/promp"]
    assert dev["sets"] == ["simulator:0", "simulator:1"]
    assert dev["per_axis"]["cross-validated"] == pytest.approx((100 * 1.0 + 300 * 0.9 + 600 * 0.8) / 1000)
    assert dev["joint"]["cross-validated"] == pytest.approx((100 * 0.5 + 300 * 1.0) / 1000)
    assert out["hammer/position/promp"]["per_axis"]["cross-validated"] == pytest.approx(0.7)
    assert "simulator-test/position/promp" not in out


def test_tasks_cover_positions_and_orientations_for_both_models():
    tasks = tasks_for(["hammer", "letters"])
    assert ("hammer", "orientation", "gmr") in tasks and ("letters", "position", "promp") in tasks
    assert not any(t[0] == "letters" and t[1] == "orientation" for t in tasks)  # the letters have no orientation
    assert len(tasks) == 6


def test_readme_coverage_figures_come_from_the_report_json():
    """The README's coverage block is generated (``python -m benchmarks.coverage_report --out docs/coverage.json
    --readme README.md``, or ``--from docs/coverage.json --readme README.md``): it must be the JSON's."""
    report = json.loads((ROOT / "docs" / "coverage.json").read_text())
    text = (ROOT / "README.md").read_text()
    assert BEGIN in text and END in text
    block = BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END
    assert block == readme_block(report)
    # what the block is about: every set, both models, positions and (except the letters) orientations
    for key in ("hammer/position/promp", "hammer/orientation/gmr", "letters/position/gmr",
                "simulator-test/position/promp", "simulator-test/orientation/promp"):
        acc = report["summary"][key]
        assert 0.0 <= acc["per_axis"][report["skill_calibration"]] <= 1.0
        assert 0.0 <= acc["joint"][report["skill_calibration"]] <= 1.0


def test_fold_standard_error_hand_worked():
    # equal weights: the usual s/√K — folds 1, 1, 0, 1 have mean 0.75 and s² = 0.25
    assert fold_standard_error(np.ones(4), np.array([1.0, 1.0, 0.0, 1.0])) == pytest.approx(0.5 / 2)
    # weights: p = (1·1 + 3·0)/4 = 0.25; SE² = 2/1 · (1·0.75² + 9·0.25²)/16 = 2 · 1.125/16
    assert fold_standard_error(np.array([1.0, 3.0]), np.array([1.0, 0.0])) == pytest.approx(np.sqrt(2 * 1.125 / 16))
    assert np.isnan(fold_standard_error(np.ones(1), np.ones(1)))
    assert fold_standard_error(np.array([5.0, 7.0, 9.0]), np.full(3, 0.96)) == pytest.approx(0.0)


def test_summary_groups_the_cuts_with_their_standard_error_and_per_set_figures():
    runs = [_run("simulator:0:0", [(100, 1.0, 1.0), (100, 1.0, 0.0)]), _run("simulator:0:4", [(200, 0.9, 1.0)])]
    for r, (a, j) in zip(runs, [(1.0, 0.5), (0.9, 1.0)], strict=True):
        r["per_axis"]["cross-validated"], r["joint"]["cross-validated"] = a, j
    out = summary(runs, [], [], ["simulator:0:0", "simulator:0:4"])
    acc = out["simulator-dev-6/position/promp"]
    assert acc["folds"] == 3 and acc["joint"]["cross-validated"] == pytest.approx(0.75)
    assert acc["se"]["joint"]["cross-validated"] == pytest.approx(
        fold_standard_error(np.array([100.0, 100.0, 200.0]), np.array([1.0, 0.0, 1.0])))
    assert acc["by_set"]["simulator:0:0"]["cross-validated"]["joint"] == 0.5
    assert "simulator-dev/position/promp" not in out


def test_dev_cuts_are_six_demonstrations_of_a_dev_suite():
    names = cut_names(0)
    assert names[0] == "simulator:0:0" and len(names) == 2
    full, n_full = _suite("simulator:0")
    for name in names:
        demos, n = _suite(name)
        start = int(name.split(":")[2])
        assert len(demos) == CUT and n == n_full
        expected = full[start : start + CUT]
        assert all(np.array_equal(a.positions, b.positions) for a, b in zip(demos, expected, strict=True))
    assert int(names[1].split(":")[2]) + CUT == len(full)  # the last six
    with pytest.raises(SystemExit):
        _suite(f"simulator:0:{len(full) - CUT + 1}")


def test_nominal_resolution_hand_worked_and_in_the_summary():
    from benchmarks.coverage_report import nominal_resolution

    q = 0.9545
    # K equal folds: the binomial √(q(1 − q)/K) — six demonstrations measure a joint figure to ± 8.5 %
    assert nominal_resolution(np.ones(6), q) == pytest.approx(np.sqrt(q * (1 - q) / 6))
    assert nominal_resolution(np.full(6, 250.0), q) == pytest.approx(0.0851, abs=5e-4)
    # weights: √(q(1 − q)·(1 + 9)) / 4
    assert nominal_resolution(np.array([1.0, 3.0]), q) == pytest.approx(np.sqrt(q * (1 - q) * 10) / 4)
    assert np.isnan(nominal_resolution(np.array([]), q))
    # every fold wholly inside: the fold standard error collapses, the resolution does not
    runs = [_run("simulator:5", [(100, 1.0, 1.0), (100, 1.0, 1.0), (200, 1.0, 1.0)])]
    acc = summary(runs, ["simulator:5"], [])["simulator-dev/position/promp"]
    assert acc["se"]["joint"]["cross-validated"] == pytest.approx(0.0)
    assert acc["resolution"] == pytest.approx(np.sqrt(q * (1 - q) * (2 * 100**2 + 200**2)) / 400)


def test_from_recomputes_the_summary_of_an_earlier_report(tmp_path):
    from benchmarks.coverage_report import main

    report = json.loads((ROOT / "docs" / "coverage.json").read_text())
    stale = dict(report, summary={})
    src, out = tmp_path / "old.json", tmp_path / "new.json"
    src.write_text(json.dumps(stale))
    assert main(["--from", str(src), "--out", str(out)]) == 0
    new = json.loads(out.read_text())
    expected = summary(report["runs"], [f"simulator:{s}" for s in report["dev_seeds"]],
                       [f"simulator:{s}" for s in report["test_seeds"]], report["dev_cuts"])
    assert new["summary"] == json.loads(json.dumps(expected))
    assert new["runs"] == report["runs"]
