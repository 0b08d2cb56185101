"""tools.demo_identity on folders written here: plan comparison (max |Δ|, timings left out), log scan, stage
verdicts, the table and the exit code — without running the demo."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from tools.demo_identity import Run, compare_plan_folders, compare_plans, main, report, scan_output, stage_problems


def _plan(rng: np.random.Generator, **changes) -> dict:
    t = np.linspace(0.0, 2.0, 5)
    plan = {
        "t": t.tolist(),
        "position": rng.normal(size=(5, 3)).tolist(),
        "covariance": np.tile(np.eye(3) * 1e-3, (5, 1, 1)).tolist(),
        "joints": None,
        "risk": {"max_mahalanobis": 1.5, "fraction_inside_envelope": 0.9},
        "feasible": True,
        "reasons": [],
        "obstacles": [{"type": "sphere", "center": [0.1, 0.2, 0.3], "radius": 0.05}],
        "diagnostics": {"time_ompl": 0.01, "time_total": 0.2, "ompl_iterations": 300.0, "mpc_status": "solved"},
    }
    plan.update(changes)
    return plan


def _write(folder: Path, plans: dict[str, dict], summary: dict | None = None, log: str = "") -> Run:
    folder.mkdir(parents=True)
    for name, plan in plans.items():
        (folder / f"plan_{name}.json").write_text(json.dumps(plan))
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return Run(int(folder.name.split("_")[1]), folder, 0, 1.0, log)


GOOD = {
    "execution": {
        "panda_hammer": {"feasible": True, "closed_loop": {"success": True, "collisions": 0, "reasons": []}},
        "uav": {"feasible": True, "closed_loop": {"success": True, "collisions": 0, "reasons": []}},
    },
    "service": {"exit_code": 0},
}


def test_identical_plans_compare_equal_and_timings_are_left_out() -> None:
    a = _plan(np.random.default_rng(0))
    b = json.loads(json.dumps(a))
    b["diagnostics"]["time_total"] = 9.0  # a timing: not compared
    c = compare_plans(a, b)
    assert c.max_abs == 0.0 and c.mismatches == []


def test_a_difference_is_measured_as_the_largest_absolute_one() -> None:
    a = _plan(np.random.default_rng(1))
    b = json.loads(json.dumps(a))
    b["position"][3][1] += 2e-6  # hand-worked: the largest |Δ| is 2e-6, at /position
    b["covariance"][0][0][0] += 5e-10  # below the tolerance
    c = compare_plans(a, b, tolerance=1e-9)
    assert math.isclose(c.max_abs, 2e-6, rel_tol=1e-6)
    assert len(c.mismatches) == 1 and c.mismatches[0].startswith("/position")
    assert compare_plans(a, b, tolerance=1e-5).mismatches == []  # 2e-6 is within 1e-5


def test_shapes_structure_and_non_numeric_values_must_match() -> None:
    rng = np.random.default_rng(2)
    a = _plan(rng)
    shorter = dict(a, t=a["t"][:-1])
    c = compare_plans(a, shorter)
    assert math.isinf(c.max_abs) and any(m.startswith("/t") for m in c.mismatches)
    other = dict(a, feasible=False, reasons=["obstacle 0: collides"])
    assert {m.split(" ")[0] for m in compare_plans(a, other).mismatches} == {"/feasible", "/reasons"}
    status = json.loads(json.dumps(a))
    status["diagnostics"]["mpc_status"] = "failed"
    assert [m.split(" ")[0] for m in compare_plans(a, status).mismatches] == ["/diagnostics/mpc_status"]
    nan = json.loads(json.dumps(a))
    nan["risk"]["max_mahalanobis"] = float("nan")
    assert math.isinf(compare_plans(a, nan).max_abs)  # NaN on one side only
    missing = {k: v for k, v in a.items() if k != "joints"}
    assert any("only in run 1" in m for m in compare_plans(a, missing).mismatches)


def test_folders_are_compared_file_by_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    plans = {"uav": _plan(rng), "panda_hammer": _plan(rng)}
    _write(tmp_path / "run_1", plans)
    moved = json.loads(json.dumps(plans))
    moved["uav"]["position"][0][0] += 0.25
    _write(tmp_path / "run_2", {"uav": moved["uav"]})  # panda plan missing
    out = compare_plan_folders(tmp_path / "run_1", tmp_path / "run_2")
    assert set(out) == {"plan_uav.json", "plan_panda_hammer.json"}
    assert math.isclose(out["plan_uav.json"].max_abs, 0.25)
    assert math.isinf(out["plan_panda_hammer.json"].max_abs)


def test_the_log_scan_finds_warnings_and_leak_messages() -> None:
    text = (
        "[4] planning\nWARNING planning.mpc: MPC solve failed at t=1.2\n"
        "nanobind: leaked 120 instances!\nnanobind: leaked type \"ompl._ompl.base.State\"\nall fine\n"
    )
    warnings, leaks = scan_output(text)
    assert warnings == ["WARNING planning.mpc: MPC solve failed at t=1.2"]
    assert len(leaks) == 2
    assert scan_output("done in 3 s; warnings: none\nno leakage of memory\n") == ([], [])


def test_stage_verdicts_from_the_summary() -> None:
    assert stage_problems(GOOD) == []
    bad = json.loads(json.dumps(GOOD))
    bad["execution"]["panda_hammer"]["closed_loop"]["collisions"] = 3
    bad["execution"]["uav"] = {"feasible": False, "reasons": ["obstacle 0 blocks the goal"]}
    bad["service"]["exit_code"] = 1
    problems = stage_problems(bad)
    assert len(problems) == 3
    assert any("3 collisions" in p for p in problems) and any("uav: infeasible" in p for p in problems)
    assert stage_problems({}) == ["summary.json has no planning stages"]


def test_the_report_passes_identical_quiet_runs_and_fails_on_any_difference(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    plans = {"uav": _plan(rng)}
    runs = [_write(tmp_path / f"run_{k}", plans, GOOD, log="[1] front-end\n") for k in (1, 2, 3)]
    lines, ok = report(runs, 1e-9)
    assert ok and lines[-1].startswith("verdict: identical") and len(lines) == 1 + 3 + 1
    moved = json.loads(json.dumps(plans))
    moved["uav"]["t"][2] += 1e-6
    noisy = _write(tmp_path / "run_4", moved, GOOD, log="WARNING something\n")
    lines, ok = report([*runs, noisy], 1e-9)
    assert not ok and lines[-1].startswith("verdict: FAILED")
    assert any("run 4: plan_uav.json differs from run 1 at /t" in ln for ln in lines)
    assert any("run 4: WARNING something" in ln for ln in lines)


def test_bad_arguments_are_a_usage_error() -> None:
    assert main(["--runs", "1"]) == 2
    assert main(["--runs", "two"]) == 2
