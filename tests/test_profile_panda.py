"""The Panda sphere benchmark's failure classes (benchmarks.profile_planning): each reason the planner gives
lands in its class, the start-in-collision reason before the collision it also names."""

from __future__ import annotations

from benchmarks.profile_planning import _print_panda, panda_failure_class


def test_failure_classes_of_the_planners_reasons():
    assert panda_failure_class(
        "the start configuration is inside the margin of obstacle 0 (panda_hand_0, distance 0.010 m, short by "
        "0.020 m) in every start posture tried (IK, null-space sweep, posture optimisation) at t = 0.00 s: the "
        "request is infeasible where it starts; move the obstacle or the start"
    ) == "start in collision"
    assert panda_failure_class(
        "obstacle 0 collides with the arm (panda_link4_0) at t = 4.15 s (distance 0.142 m, short of its tightened "
        "margin by 0.002 m); no collision-free configuration before/after it to detour from"
    ) == "arm collision"
    assert panda_failure_class(
        "joint 5 reaches 2.37x its acceleration limit at t = 4.60 s on the interpolation the controller follows "
        "(allowed 0.85x); increase duration_scale"
    ) == "joint limits"
    assert panda_failure_class("after the joint-space change: jerk on axis 0 reaches 21.92 > limit 20") == "tool limits"
    assert panda_failure_class(
        "29 reachable samples could not be followed within 1.0 mm under the joint velocity/acceleration limits"
    ) == "IK tracking"
    assert panda_failure_class("obstacle 0: the tightened clearance is violated by 0.000515 at t = 4.20 s") == (
        "tool clearance"
    )
    assert panda_failure_class(
        "after the joint-space change: obstacle 0: the tightened clearance is violated by 0.0003 at t = 4.30 s"
    ) == "tool clearance"
    assert panda_failure_class("something new") == "other"


def test_the_table_prints_both_rates(capsys):
    res = {"median_ms": 1000.0, "p95_ms": 2000.0, "success_rate": 0.9, "n_positions": 10, "start_in_collision": 1,
           "success_rate_excluding_start": 1.0, "routes": {"ok": 9, "failed": 1},
           "failure_classes": {"start in collision": 1}, "failures": ["sphere at 10% of the path [start ...]: x"]}
    assert _print_panda(res) == 0
    out = capsys.readouterr().out
    assert "feasible 90% of 10 sphere positions" in out
    assert "start in collision (infeasible by definition): 1; feasible among the others 100%" in out
    assert "failures: start in collision: 1" in out


def test_the_table_prints_cpu_time_and_load(capsys):
    res = {"median_ms": 1000.0, "p95_ms": 2000.0, "success_rate": 1.0, "n_positions": 2, "start_in_collision": 0,
           "success_rate_excluding_start": 1.0, "routes": {"ok": 2}, "failure_classes": {}, "failures": [],
           "cpu_median_ms": 812.5, "cpu_p95_ms": 1500.25, "load_1min": [0.5, 2.25]}
    assert _print_panda(res) == 0
    out = capsys.readouterr().out
    assert "CPU time (planning process): median 812.5 ms  p95 1500.2 ms" in out
    assert "1-minute load average 0.5 before, 2.2 after" in out


def test_the_readme_row_gives_seconds_and_cpu_time():
    """The README's Panda row (benchmarks.profile_readme): wall and CPU figures in seconds, two significant digits,
    and a missed 95 % goal marked missed."""
    import copy
    import json
    from pathlib import Path

    from benchmarks.profile_readme import table

    report = json.loads((Path(__file__).resolve().parents[1] / "docs" / "performance.json").read_text())
    pa = {"radius_m": 0.03, "n_positions": 100, "success_rate": 0.99, "median_ms": 10492.8, "p95_ms": 27307.9,
          "cpu_median_ms": 7422.4, "cpu_p95_ms": 19887.8}
    report["parts"]["planning"]["figures"]["panda_sphere"] = pa
    row = [r for r in table(report).splitlines() if r.startswith("| Panda hammer skill")]
    assert row == ["| Panda hammer skill, one 3.0 cm sphere at 100 positions along the path | – | ≥ 95 % feasible | "
                   "**99 % feasible**, median 10 s, p95 27 s (CPU 7.4 s, p95 20 s) |"]
    older = copy.deepcopy(pa)
    del older["cpu_median_ms"], older["cpu_p95_ms"]
    older["success_rate"] = 0.94
    report["parts"]["planning"]["figures"]["panda_sphere"] = older
    assert "| 94 % feasible — **missed**, median 10 s, p95 27 s |" in table(report)
