"""A plan is a function of (skill, request, seed): repeated and shuffled in one process, and in a second process
while other processes keep both cores busy, the same request gives the same trajectory (≤ 1e-9, and bit-identical
where a tool-space search ran to its work budget); ``request.planning_time`` is shared by the detour windows as
planner iterations, never as wall-clock time."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import planning.ompl_planner as ompl_planner
from benchmarks.profile_planning import six_phase_demos
from core.errors import ConfigurationError
from core.skill import learn_skill
from planning import Limits, PlanRequest, Sphere, plan
from planning.ompl_budget import DETOUR_TIME_CAP, NOMINAL_ITERATION_RATE, iterations_for
from planning.reference import build_reference

SEED = 11


@pytest.fixture(scope="module")
def setup():
    skill = learn_skill(six_phase_demos(m=6, seed=SEED), n_phases=6, learn_weights=False, random_state=SEED)
    scale = 10.0 / float(np.sum(skill.phase_durations))
    base = dict(start=[0.0, 0.0, 0.0], goal=[6.2, 0.8, 0.2], duration_scale=scale, dt=0.02,
                limits=Limits(velocity=4.0, acceleration=8.0, jerk=80.0))  # fmt: skip
    ref = build_reference(skill, PlanRequest(**base))
    T = ref.t.size
    obstacles = (Sphere(ref.mean[int(0.35 * T)], 0.25), Sphere(ref.mean[int(0.7 * T)], 0.25))
    three = tuple(Sphere(ref.mean[int(f * T)], 0.25) for f in (0.1, 0.5, 0.9))
    requests = {
        "A": PlanRequest(**base, obstacles=obstacles, seed=0),
        "B": PlanRequest(**base, obstacles=obstacles[:1], seed=3),
        "C": PlanRequest(**base),
        # three windows sharing 0.2 s: 667 iterations each, and the first search (seed 3) uses all of them
        "D": PlanRequest(**base, obstacles=three, seed=3, planning_time=0.2),
    }
    return skill, requests


def _max_diff(a, b) -> float:
    if a.position.shape != b.position.shape:
        return float("inf")
    return float(
        max(
            np.abs(a.position - b.position).max(),
            np.abs(a.velocity - b.velocity).max(),
            np.abs(a.acceleration - b.acceleration).max(),
        )
    )


def test_same_request_twenty_times_in_shuffled_order(setup):
    skill, requests = setup
    first = plan(skill, requests["A"])
    assert first.feasible and first.detour_paths, first.reasons
    assert not first.diagnostics["ompl_time_capped"]
    order = ["A"] * 20 + ["B"] * 4 + ["C"] * 4
    np.random.default_rng(SEED).shuffle(order)
    worst = 0.0
    for name in order:
        tr = plan(skill, requests[name])
        if name == "A":
            worst = max(worst, _max_diff(tr, first))
            assert len(tr.detour_paths) == len(first.detour_paths)
            for p, q in zip(tr.detour_paths, first.detour_paths):
                np.testing.assert_array_equal(p, q)
    assert worst <= 1e-9, f"max |Δ| = {worst:.3g} between repeats of one request (seed {SEED})"


def test_the_seed_is_what_varies_the_detour(setup):
    skill, requests = setup
    a = plan(skill, requests["A"])
    b = plan(skill, PlanRequest(**{**requests["A"].__dict__, "seed": 1}))
    assert a.feasible and b.feasible
    assert any(p.shape != q.shape or not np.array_equal(p, q) for p, q in zip(a.detour_paths, b.detour_paths))


def test_planning_time_is_shared_as_iterations():
    assert NOMINAL_ITERATION_RATE == 10_000
    assert iterations_for(1.0, 1, 20000) == 10000
    assert iterations_for(0.2, 3, 20000) == 667  # ⌈2000 / 3⌉
    assert iterations_for(0.2, 2, 20000) == 1000
    assert iterations_for(0.07, 1, 20000) == 700  # 0.07 · 10⁴ = 700.0000000000001 in floating point
    assert iterations_for(3.0, 1, 20000) == 20000  # at most PlanOptions.ompl_max_iterations
    assert iterations_for(1e-6, 4, 20000) == 1
    for bad in ((0.0, 1, 10), (float("nan"), 1, 10), (1.0, 0, 10), (1.0, 1, 0)):
        with pytest.raises(ConfigurationError):
            iterations_for(*bad)


def test_a_tool_space_search_is_ended_by_its_work_budget(setup, monkeypatch):
    skill, requests = setup
    outcomes, caps = [], []
    real = ompl_planner.solve_with_budget

    def spy(setup_, planner, budget, acceptable=None):
        caps.append((budget.max_iterations, budget.time_cap))
        outcomes.append(real(setup_, planner, budget, acceptable))
        return outcomes[-1]

    monkeypatch.setattr(ompl_planner, "solve_with_budget", spy)
    tr = plan(skill, requests["D"])
    assert tr.feasible, tr.reasons
    # one search per window, each with its share of the 0.2 s and the far safety cap (not 0.2 / 3 s)
    assert caps == [(667, DETOUR_TIME_CAP)] * 3
    assert tr.diagnostics["ompl_iteration_budget"] == 667
    assert not tr.diagnostics["ompl_time_capped"]
    assert all(o.stopped_by in ("stall", "iterations") for o in outcomes)
    # the budget, not the clock, ended the first search: 668 evaluations of the termination condition
    assert outcomes[0].stopped_by == "iterations" and outcomes[0].iterations == 668
    assert tr.diagnostics["ompl_iterations"] == sum(o.iterations for o in outcomes)
    longer = plan(skill, dataclasses.replace(requests["D"], planning_time=0.4))
    assert longer.diagnostics["ompl_iteration_budget"] == 1334  # more planning time, a longer search


def test_second_process_under_cpu_load_gives_the_same_plan(setup, tmp_path):
    skill, requests = setup
    here = plan(skill, requests["A"])
    here_d = plan(skill, requests["D"])
    skill_path = tmp_path / "skill.json"
    skill_path.write_text(skill.to_json())
    out = tmp_path / "a.npz"
    child = textwrap.dedent(
        f"""
        import numpy as np
        from core.skill import Skill
        from planning import Limits, PlanRequest, Sphere, plan
        skill = Skill.from_json(open({str(skill_path)!r}).read())
        base = dict(start=[0.0, 0.0, 0.0], goal=[6.2, 0.8, 0.2], duration_scale={requests["A"].duration_scale!r},
                    dt=0.02, limits=Limits(velocity=4.0, acceleration=8.0, jerk=80.0))
        obstacles = tuple(Sphere(c, r) for c, r in {[(list(o.center), o.radius) for o in requests["A"].obstacles]!r})
        plan(skill, PlanRequest(**base))                                # other work first, in another order
        plan(skill, PlanRequest(**base, obstacles=obstacles[:1], seed=3))
        tr = plan(skill, PlanRequest(**base, obstacles=obstacles, seed=0))
        three = tuple(Sphere(c, r) for c, r in {[(list(o.center), o.radius) for o in requests["D"].obstacles]!r})
        d = plan(skill, PlanRequest(**base, obstacles=three, seed={requests["D"].seed!r}, planning_time=0.2))
        np.savez({str(out)!r}, position=tr.position, velocity=tr.velocity, acceleration=tr.acceleration,
                 d_position=d.position, d_velocity=d.velocity, d_acceleration=d.acceleration,
                 d_capped=d.diagnostics["ompl_time_capped"], *d.detour_paths)
        """
    )
    # both cores busy: the child shares them with two processes spinning
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        subprocess.run([sys.executable, "-c", child], check=True, timeout=300, capture_output=True)
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()
    there = np.load(out)
    assert there["position"].shape == here.position.shape
    for key in ("position", "velocity", "acceleration"):
        diff = float(np.abs(there[key] - getattr(here, key)).max())
        assert diff <= 1e-9, f"{key}: max |Δ| = {diff:.3g} between processes (seed {SEED})"
    # the request whose first search runs to its iteration budget: bit-identical, detour paths too
    assert not bool(there["d_capped"])
    for key in ("position", "velocity", "acceleration"):
        np.testing.assert_array_equal(there[f"d_{key}"], getattr(here_d, key))
    paths = [there[f"arr_{i}"] for i in range(len(here_d.detour_paths))]
    assert len(here_d.detour_paths) == 3 and f"arr_{len(paths)}" not in there.files
    for p, q in zip(paths, here_d.detour_paths):
        np.testing.assert_array_equal(p, q)
