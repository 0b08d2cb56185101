"""The arm planner as stages (planning.arm): one pass down ARM_STAGES, options grouped per stage, the problem's
margins, clear errors, and the package's names."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import planning.arm as arm_pkg
import planning.arm.pipeline as pipeline
from core.errors import ConfigurationError
from planning.joint_limits import _Task
from planning.reference import Sphere


def _recorded(monkeypatch) -> list[str]:
    calls: list[str] = []

    def wrap(stage):
        def run(problem, state):
            calls.append(stage.__name__)
            return stage(problem, state)

        return run

    monkeypatch.setattr(pipeline, "ARM_STAGES", tuple(wrap(s) for s in pipeline.ARM_STAGES))
    return calls


def test_a_clear_arm_stops_at_the_first_stage(arm, sweep, monkeypatch):
    t, tool, joints = sweep
    calls = _recorded(monkeypatch)
    far = Sphere(center=(2.0, 2.0, 2.0), radius=0.1)
    res = pipeline.plan_arm_trajectory(t, tool, joints, (far,))
    assert calls == ["check_ik"]
    assert res.success and not res.changed and res.diagnostics["arm_status"] == "IK joint trajectory collision-free"
    np.testing.assert_array_equal(res.joints, joints)


def test_a_blocked_arm_goes_down_every_stage_once_in_order(arm, sweep, monkeypatch):
    """An obstacle engulfing the fixed base: no stage can clear it, so each runs once, in the order of
    ARM_STAGES, and the outcome is the same as without the recording."""
    t, tool, joints = sweep
    base = Sphere(center=(0.0, 0.0, 0.05), radius=0.05)
    plain = pipeline.plan_arm_trajectory(t, tool, joints, (base,))
    calls = _recorded(monkeypatch)
    res = pipeline.plan_arm_trajectory(t, tool, joints, (base,))
    assert calls == [s.__name__ for s in arm_pkg.ARM_STAGES]
    assert calls == ["check_ik", "sweep_nullspace", "optimise_posture_stage", "choose_detour_start",
                     "detour_windows", "fall_back_to_sweep", "finish"]  # fmt: skip
    assert not res.success and res.diagnostics["arm_status"] == "failed"
    for key in ("time_arm_check", "arm_min_clearance_nullspace", "arm_posture_status", "arm_ompl_status"):
        assert key in res.diagnostics, key
    np.testing.assert_array_equal(res.joints, plain.joints)
    assert res.reasons == plain.reasons


def test_a_capped_stage_is_reported_in_the_result(sweep, monkeypatch):
    """Whatever stage hit a wall-clock safety cap, the result's diagnostics say so (``arm_time_capped``)."""
    t, tool, joints = sweep
    base = Sphere(center=(0.0, 0.0, 0.05), radius=0.05)
    plain = pipeline.plan_arm_trajectory(t, tool, joints, (base,))
    assert plain.diagnostics["arm_time_capped"] is False

    def capped_detours(problem, state):
        state = arm_pkg.detour.detour_windows(problem, state)
        state.time_capped = True
        return state

    stages = tuple(capped_detours if s.__name__ == "detour_windows" else s for s in pipeline.ARM_STAGES)
    monkeypatch.setattr(pipeline, "ARM_STAGES", stages)
    res = pipeline.plan_arm_trajectory(t, tool, joints, (base,))
    assert res.diagnostics["arm_time_capped"] is True


def test_keywords_are_grouped_per_stage_and_the_margins_are_hand_worked(sweep):
    t, tool, joints = sweep
    T = t.size
    sigma = 0.02
    cov = np.tile(sigma**2 * np.eye(3), (T, 1, 1))
    problem = pipeline._problem(t, tool, joints, (), clearance=0.03, risk=0.05, covariance=cov, buffer=0.02,
                                resolution=0.004, posture_time=5.0, planner="RRTstar", max_iterations=10,
                                stall_iterations=None, attempts=2, planning_time=0.5, seed=3)  # fmt: skip
    o = problem.options
    assert (o.check.clearance, o.check.buffer, o.check.resolution) == (0.03, 0.02, 0.004)
    assert o.posture.time_cap == 5.0 and o.detour.planner == "RRTstar" and o.detour.attempts == 2 and o.seed == 3
    budget = o.detour.budget()
    assert (budget.max_iterations, budget.stall_iterations, budget.time_cap) == (10, None, 0.5)
    assert problem.checker.resolution == 0.004
    np.testing.assert_array_equal(problem.margin, np.full(T, 0.03))
    # S = z²Σ with z = Φ⁻¹(0.95) = 1.6448536…: the margin in any direction n is z·σ
    z = 1.6448536269514722
    np.testing.assert_allclose(problem.spread, np.tile((z * sigma) ** 2 * np.eye(3), (T, 1, 1)), rtol=1e-9)
    # the defaults: finite differences of the tool, the mean is the tool itself
    np.testing.assert_allclose(problem.velocity, np.gradient(tool, t, axis=0))
    np.testing.assert_array_equal(problem.mean, tool)


def test_bad_input_is_a_clear_error(sweep):
    t, tool, joints = sweep
    with pytest.raises(ConfigurationError, match="planner must be one of"):
        pipeline.plan_arm_trajectory(t, tool, joints, (), planner="PRM")
    with pytest.raises(ConfigurationError, match="need t"):
        pipeline.plan_arm_trajectory(t, tool[:-1], joints, ())
    with pytest.raises(ConfigurationError, match="3-D Sphere or Box"):
        pipeline.plan_arm_trajectory(t, tool, joints, (Sphere(center=(0.0, 0.0), radius=0.1),))
    with pytest.raises(TypeError):
        pipeline.plan_arm_trajectory(t, tool, joints, (), no_such_option=1)


def test_the_package_exports_what_it_lists_and_the_old_module_is_gone():
    for name in arm_pkg.__all__:
        assert getattr(arm_pkg, name) is not None, name
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("planning.arm_planning")


def test_the_repair_tool_rows_are_the_per_knot_jacobians_in_joint_major_order():
    """Variables δ are ordered joint-major (all knots of joint 0, then joint 1, …): row 3i + r of knot i has
    J_i[r, j] in column j·n + i (hand-worked for n = 2 knots, nq = 2 joints)."""
    J0 = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    J1 = np.array([[7.0, 8.0], [9.0, 10.0], [11.0, 12.0]])
    M = _Task._jacobian_rows([J0, J1], 2, 2).toarray()
    expected = np.array([
        [1.0, 0.0, 2.0, 0.0],
        [3.0, 0.0, 4.0, 0.0],
        [5.0, 0.0, 6.0, 0.0],
        [0.0, 7.0, 0.0, 8.0],
        [0.0, 9.0, 0.0, 10.0],
        [0.0, 11.0, 0.0, 12.0],
    ])  # fmt: skip
    np.testing.assert_array_equal(M, expected)
    # and so M @ δ is the stacked J_i δ_i
    delta = np.array([0.1, -0.2, 0.3, 0.4])  # joint 0: knots (0.1, −0.2), joint 1: knots (0.3, 0.4)
    np.testing.assert_allclose(M @ delta, np.concatenate([J0 @ [0.1, 0.3], J1 @ [-0.2, 0.4]]))


def _fake_result(success: bool, changed: bool, status: str, reason: str = "") -> arm_pkg.ArmPlanResult:
    z = np.zeros((2, 3))
    report = arm_pkg.CollisionReport(np.ones(2), np.ones(2), np.zeros(2, int), np.zeros(2, int), 2)
    return arm_pkg.ArmPlanResult(success, changed, np.zeros((2, 7)), np.zeros((2, 7)), z, z, z, [], [], report,
                                 [] if success else [reason], {"arm_status": status})  # fmt: skip


@pytest.mark.parametrize(
    ("first", "retried"),
    [
        (_fake_result(False, True, "joint-space detour", "joint 2 reaches 1.02x its acceleration limit"), True),
        (_fake_result(False, True, "posture optimisation", "obstacle 0 comes within the arm's margin"), True),
        (_fake_result(False, False, "failed", "no collision-free configuration"), False),  # the caller widens
        (_fake_result(False, False, "IK joint trajectory collision-free", "joint 1 reaches 1.1x"), False),
        (_fake_result(True, True, "joint-space detour"), False),
    ],
)
def test_only_a_spline_failure_of_a_changed_arm_plan_is_planned_again_with_the_wider_buffer(
    sweep, monkeypatch, first, retried
):
    t, tool, joints = sweep
    buffers: list[float] = []

    def refine(problem):
        buffers.append(problem.options.check.buffer)
        return first if len(buffers) == 1 else _fake_result(True, True, "posture optimisation")

    monkeypatch.setattr(pipeline, "_refine", refine)
    res = pipeline.refine_arm_trajectory(t, tool, joints, ())
    assert buffers == ([0.01, 0.02] if retried else [0.01])
    if retried:
        assert res.success and res.diagnostics["arm_buffer_retry"] == "0.02 m: planned"
    else:
        assert res is first
    buffers.clear()
    assert pipeline.refine_arm_trajectory(t, tool, joints, (), retry_buffer=None) is first


def test_a_failed_retry_keeps_the_first_result_and_says_why(sweep, monkeypatch):
    t, tool, joints = sweep
    first = _fake_result(False, True, "joint-space detour", "joint 2 reaches 1.02x its acceleration limit")
    again = _fake_result(False, True, "joint-space detour", "obstacle 0 comes within the arm's margin")
    calls = iter([first, again])
    monkeypatch.setattr(pipeline, "_refine", lambda problem: next(calls))
    res = pipeline.refine_arm_trajectory(t, tool, joints, (), retry_buffer=0.03)
    assert res is first and res.diagnostics["arm_buffer_retry"] == "0.03 m: obstacle 0 comes within the arm's margin"


def test_tool_clearance_retries_keep_the_arms_margin(sweep, monkeypatch):
    """plan()'s retries plan the tool farther from the obstacles when the whole arm found no way; the arm's own
    margin stays the first attempt's (widening it made the fixed base collide with the margin): an arm that
    cannot clear the obstacle engulfing its base goes through both retries, each with the same arm clearance."""
    import planning.arm
    from planning import PlanRequest
    from planning.executable import PlanOptions, plan_reference
    from planning.reference import reference_from_arrays
    from planning.scoring import ARM_CLEARANCE

    t, tool, _ = sweep
    seen: list[float] = []
    original = planning.arm.refine_arm_trajectory

    def recording(*args, clearance, **kw):
        seen.append(clearance)
        return original(*args, clearance=clearance, **kw)

    monkeypatch.setattr(planning.arm, "refine_arm_trajectory", recording)
    ref = reference_from_arrays(t, tool, np.tile(1e-4 * np.eye(3), (t.size, 1, 1)))
    base = Sphere(center=(0.0, 0.0, 0.05), radius=0.05)
    tr = plan_reference(ref, PlanRequest(obstacles=(base,), robot="panda"), options=PlanOptions(clearance=0.005))
    assert not tr.feasible and tr.diagnostics["arm_clearance_retry"] == 0.04
    assert seen == [0.005 + ARM_CLEARANCE] * 3
    with pytest.raises(ConfigurationError, match="arm_clearance"):
        plan_reference(ref, PlanRequest(robot="panda"), options=PlanOptions(arm_clearance=-0.01))
