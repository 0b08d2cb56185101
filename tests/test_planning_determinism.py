"""A plan is a function of (skill, request, seed): repeated and shuffled in one process, and in a second process
while another process keeps the CPU busy, the same request gives the same trajectory (≤ 1e-9)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from benchmarks.profile_planning import six_phase_demos
from core.skill import learn_skill
from planning import Limits, PlanRequest, Sphere, plan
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
    requests = {
        "A": PlanRequest(**base, obstacles=obstacles, seed=0),
        "B": PlanRequest(**base, obstacles=obstacles[:1], seed=3),
        "C": PlanRequest(**base),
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


def test_second_process_under_cpu_load_gives_the_same_plan(setup, tmp_path):
    skill, requests = setup
    here = plan(skill, requests["A"])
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
        np.savez({str(out)!r}, position=tr.position, velocity=tr.velocity, acceleration=tr.acceleration)
        """
    )
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        subprocess.run([sys.executable, "-c", child], check=True, timeout=300, capture_output=True)
    finally:
        burner.kill()
        burner.wait()
    there = np.load(out)
    assert there["position"].shape == here.position.shape
    for key in ("position", "velocity", "acceleration"):
        diff = float(np.abs(there[key] - getattr(here, key)).max())
        assert diff <= 1e-9, f"{key}: max |Δ| = {diff:.3g} between processes (seed {SEED})"
