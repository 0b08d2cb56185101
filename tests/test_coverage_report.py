"""The coverage report: its pooling over folds and suites, and the README's coverage block generated from its JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.coverage_report import BEGIN, END, readme_block, summary, tasks_for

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
