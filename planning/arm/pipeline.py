"""The arm planner as one pass down its stages (:data:`ARM_STAGES`), and its entry points.

:func:`refine_arm_trajectory` (what :func:`planning.plan`'s ``arm`` stage calls) = :func:`plan_arm_trajectory`
then the joint limits on the controller's spline (:mod:`planning.arm.knots`).  :func:`plan_arm_trajectory` builds
the :class:`~planning.arm.problem.ArmProblem` once and hands an :class:`~planning.arm.problem.ArmState` down

1. :func:`check_ik` — the IK joints checked densely with the whole arm; collision-free: done;
2. :func:`~planning.arm.sweep.sweep_nullspace` — the null-space sweep, the tool on its path; clear: done;
3. :func:`~planning.arm.posture.optimise_posture_stage` — the posture QP (several start postures); clear: done;
4. :func:`~planning.arm.posture.choose_detour_start` — the detours start from the best usable posture;
5. :func:`~planning.arm.detour.detour_windows` — joint-space OMPL detours, re-timed and spliced in; where they
   fail, the time-aware search in joints × time (:mod:`planning.arm.timed_detour`) on a window widened as needed;
6. :func:`~planning.arm.detour.fall_back_to_sweep` — the swept posture when no detour was found; a start in
   collision named as such;
7. :func:`finish` — the final dense check and the tool trajectory ``fk(joints)`` where the joints changed.

A stage that decides the outcome sets ``state.result`` and the rest are skipped.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from planning.arm.detour import detour_windows, fall_back_to_sweep
from planning.arm.knots import continuous_joint_limits
from planning.arm.posture import choose_detour_start, optimise_posture_stage
from planning.arm.problem import (
    POSTURE_TIME_CAP,
    SEARCH_TIME_CAP,
    ArmOptions,
    ArmPlanResult,
    ArmProblem,
    ArmState,
    CheckOptions,
    DetourOptions,
    PostureOptions,
    make_problem,
)
from planning.arm.rates import joint_velocities
from planning.arm.sweep import sweep_nullspace
from planning.reference import Box, Sphere

__all__ = ["ARM_STAGES", "check_ik", "finish", "plan_arm_trajectory", "refine_arm_trajectory", "run_arm_stages"]


def check_ik(problem: ArmProblem, state: ArmState) -> ArmState:
    """Dense whole-arm check of the IK joints; done when they are collision-free."""
    t0 = time.perf_counter()
    state.report = state.report_ik = problem.checker.check_trajectory(state.joints, problem.margin, problem.spread)
    state.diagnostics["time_arm_check"] = time.perf_counter() - t0
    state.diagnostics["arm_min_clearance_ik"] = state.report.min_clearance
    if state.report.collision_free:
        Q = state.joints
        state.diagnostics["arm_status"] = "IK joint trajectory collision-free"
        state.result = ArmPlanResult(True, False, joints=Q, windows=[], detour_paths=[], report=state.report,
                                     diagnostics=state.diagnostics, position=problem.position,
                                     velocity=problem.velocity, acceleration=problem.acceleration,
                                     joint_velocities=joint_velocities(problem.t, Q, np.zeros(Q.shape[1])))  # fmt: skip
    return state


def finish(problem: ArmProblem, state: ArmState) -> ArmState:
    """The final dense check of the planned joints and the tool trajectory they give."""
    t, checker, diag, reasons = problem.t, problem.checker, state.diagnostics, state.reasons
    changed = bool(state.paths) or state.used_posture
    Q_new = state.planned
    assert Q_new is not None and state.report is not None
    final = checker.check_trajectory(Q_new, problem.margin, problem.spread) if changed else state.report
    diag["arm_min_clearance"] = final.min_clearance
    if not final.collision_free and not reasons:
        k = int(np.argmin(final.clearance))
        reasons.append(
            f"obstacle {int(final.obstacle[k])} collides with the arm "
            f"({checker.capsules.names[int(final.shape[k])]}) at t = {t[k]:.2f} s"
        )
    P_new, V_new, A_new = _tool_on_joints(problem, state) if changed else (
        problem.position.copy(), problem.velocity.copy(), problem.acceleration.copy())  # fmt: skip
    if reasons:
        diag["arm_status"] = "failed"
    elif state.paths:
        diag["arm_status"] = "joint-space detour"
    else:
        diag["arm_status"] = "null-space posture, tool following fk(joints)" if state.used_posture else "ok"
    state.result = ArmPlanResult(
        success=not reasons, changed=changed, joints=Q_new,
        joint_velocities=joint_velocities(t, Q_new, np.zeros(Q_new.shape[1])), position=P_new, velocity=V_new,
        acceleration=A_new, windows=[(int(a), int(b)) for a, b in state.windows], detour_paths=state.paths,
        report=final, reasons=reasons, diagnostics=diag,
    )  # fmt: skip
    return state


def _tool_on_joints(problem: ArmProblem, state: ArmState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tool ``fk(joints)`` where the posture or a detour moved it, its finite differences around there."""
    P, V, A, t, arm = problem.position, problem.velocity, problem.acceleration, problem.t, problem.arm
    Q, Q_new = state.joints, state.planned
    assert Q_new is not None
    P_new, V_new, A_new = P.copy(), V.copy(), A.copy()
    if state.used_posture:  # the tool follows fk(joints) wherever the posture sweep moved it measurably
        P_fk = arm.tool_positions(Q_new)
        off = np.linalg.norm(P_fk - P, axis=1) > 1e-4
        P_new[off] = P_fk[off]
    for a, b in state.windows:
        if np.allclose(Q_new[a : b + 1], Q[a : b + 1]):
            continue
        P_new[a : b + 1] = arm.tool_positions(Q_new[a : b + 1])
    V_fd = np.gradient(P_new, t, axis=0)
    A_fd = np.gradient(V_fd, t, axis=0)
    moved = np.any(np.abs(P_new - P) > 0, axis=1)
    grown = np.convolve(moved.astype(float), np.ones(5), mode="same") > 0
    V_new[grown], A_new[grown] = V_fd[grown], A_fd[grown]
    return P_new, V_new, A_new


#: The arm planner's stages, in order (each ``(problem, state) -> state``).
ARM_STAGES: tuple[Callable[[ArmProblem, ArmState], ArmState], ...] = (
    check_ik,
    sweep_nullspace,
    optimise_posture_stage,
    choose_detour_start,
    detour_windows,
    fall_back_to_sweep,
    finish,
)


def run_arm_stages(problem: ArmProblem) -> ArmPlanResult:
    """Run :data:`ARM_STAGES` from the IK joints until one decides the outcome."""
    state = ArmState(joints=problem.joints)
    for stage in ARM_STAGES:
        state = stage(problem, state)
        if state.result is not None:
            # a safety cap, not the work budget, stopped a search or the posture QP: reported (not reproducible)
            state.result.diagnostics["arm_time_capped"] = bool(
                state.time_capped or state.result.diagnostics.get("arm_posture_time_capped", False)
            )
            return state.result
    raise AssertionError("finish() always decides")  # pragma: no cover


def refine_arm_trajectory(
    t: np.ndarray, position: np.ndarray, joints: np.ndarray, obstacles, *, retry_buffer: float | None = 0.02, **kw
) -> ArmPlanResult:
    """:func:`plan_arm_trajectory`, then the joint limits made to hold in continuous time
    (:func:`planning.arm.knots.continuous_joint_limits`).

    When the sampled arm plan succeeds but the spline the controller follows fails (its limits cannot be repaired,
    or the repaired spline clips a margin between the knots), the arm is planned once more with the posture and
    detour stages aiming ``retry_buffer`` (m) beyond the margins instead of ``buffer`` (more room for the repair);
    the diagnostics say so (``arm_buffer_retry``: the buffer, and whether it planned).  ``None``: no retry.  (The
    IK joints, unchanged, do not depend on the buffer: no retry then.)  Other parameters as
    :func:`plan_arm_trajectory`."""
    res = _refine(_problem(t, position, joints, obstacles, **kw))
    buffer = float(kw.get("buffer", CheckOptions.buffer))
    sampled_failed = res.diagnostics.get("arm_status") == "failed"  # the caller widens the tool's clearance then
    if res.success or sampled_failed or not res.changed or retry_buffer is None or retry_buffer <= buffer:
        return res
    retry = _refine(_problem(t, position, joints, obstacles, **{**kw, "buffer": float(retry_buffer)}))
    if not retry.success:
        res.diagnostics["arm_buffer_retry"] = f"{float(retry_buffer):g} m: {retry.reasons[0]}"
        return res
    retry.diagnostics["arm_buffer_retry"] = f"{float(retry_buffer):g} m: planned"
    return retry


def _refine(problem: ArmProblem) -> ArmPlanResult:
    res = run_arm_stages(problem)
    return continuous_joint_limits(res, problem.t, problem.arm, problem.checker, problem.margin, problem.spread,
                                   rotations=problem.rotations)  # fmt: skip


def plan_arm_trajectory(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    obstacles: Sequence[Sphere | Box],
    **kw,
) -> ArmPlanResult:
    """Check a Panda joint trajectory against the obstacles with the whole arm; detour in joint space.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Sample times (s), strictly increasing.
    position : ndarray, shape (T, 3)
        The planned tool trajectory (returned unchanged outside detour windows).
    joints : ndarray, shape (T, 7)
        The IK'd joint trajectory.
    obstacles : sequence of Sphere or Box
    clearance : float
        Deterministic clearance (m) every shape keeps beyond its chance-constraint margin (absorbs the joint
        controller's tracking error); default 0.01.
    risk : float or ndarray, shape (T,)
        ``ε_k`` (default 0.05); the margin of a shape at sample ``k`` is ``clearance + z_{1−ε_k}·√(nᵀAΣ_kAᵀn)``,
        ``A`` its motion per unit tool deviation (:mod:`planning.arm.collision`: zero on the base).
    reference_mean : ndarray, shape (T, 3), optional
        Learned mean of the tool on the same time base (default: ``position``) — the OMPL deviation term.
    covariance : ndarray, shape (T, 3, 3), optional
        Learned covariance (default: zero — the deterministic clearance only).
    velocity, acceleration : ndarray, shape (T, 3), optional
        The planned tool velocity/acceleration (default: finite differences of ``position``); replaced by
        finite differences of ``fk(joints)`` around the detour windows.
    planning_time : float
        Wall-clock safety cap (s, default :data:`~planning.arm.problem.SEARCH_TIME_CAP`) of each OMPL search,
        reported when hit (``arm_ompl_time_capped``, ``arm_time_capped``); the work is bounded by
        ``max_iterations`` / ``stall_iterations`` (:class:`planning.ompl_budget.WorkBudget`).
    planner : {"BITstar", "InformedRRTstar", "RRTstar", "RRTConnect"}
    deviation_weight : float
        ``w_dev`` of the objective (``w_len = 1``; default 1).
    regularisation : float
        ``λ`` in ``(Σ + λI)⁻¹`` (default 1e-4).
    buffer : float
        Extra clearance (m, default 0.01) the planner keeps beyond the margin, so that the smoothing of the
        re-timed path has room; the final check uses the margin alone.
    resolution : float
        Dense-check resolution (m of arm-point motion, default 0.005).
    pad : int
        Samples added to each side of a colliding run before widening (default 3).
    seed : int
        OMPL seed (set before every search: the same input gives the same result in any process).
    max_iterations, stall_iterations : int, int or None
        Work budget of one joint-space search (planner iterations, default 4000; stop once a detour exists and its
        cost has not improved by 2 % for ``stall_iterations``, default 300).
    attempts : int
        Searches per window (default 3; seeds ``seed, seed + 1, …``; the last one with ``RRTConnect``) while the
        detour cannot be re-timed within the joint limits or smoothed clear of the margin.
    tool_limits : planning.limits.Limits, optional
        Cartesian limits the tool must keep where a joint-space detour moves it (a detour that breaks them is
        smoothed more or planned again, like one that breaks the joint limits).
    rotations : ndarray, shape (T, 3, 3), optional
        Planned tool orientations (the full pose): the null-space posture keeps them too (a 1-D self-motion
        instead of 4-D); a joint-space detour keeps the tool within ``orientation_hold`` of the window's planned
        orientations while it searches, then turns each sample to its own and keeps the fitted window within
        ``orientation_tolerance`` of it (:mod:`planning.arm.pose`); the caller checks the result's orientation.
    orientation_hold, orientation_tolerance : float
        rad (defaults 6° and 5°), see ``rotations``.
    posture_time : float
        Wall-clock safety cap (s, default :data:`~planning.arm.problem.POSTURE_TIME_CAP`) of the posture
        optimisation (:mod:`planning.arm_posture`; its work is bounded by its QP rounds and start postures),
        reported when hit (``arm_posture_time_capped``, ``arm_time_capped``).

    Returns
    -------
    ArmPlanResult
    """
    return run_arm_stages(_problem(t, position, joints, obstacles, **kw))


def _problem(
    t,
    position,
    joints,
    obstacles,
    *,
    clearance: float = 0.01,
    risk: float | np.ndarray = 0.05,
    reference_mean=None,
    covariance=None,
    velocity=None,
    acceleration=None,
    planning_time: float = SEARCH_TIME_CAP,
    planner: str = "BITstar",
    deviation_weight: float = 1.0,
    regularisation: float = 1e-4,
    buffer: float = 0.01,
    resolution: float = 0.005,
    pad: int = 3,
    seed: int = 0,
    max_iterations: int = 4000,
    stall_iterations: int | None = 300,
    attempts: int = 3,
    tool_limits=None,
    rotations=None,
    posture_time: float = POSTURE_TIME_CAP,
    orientation_hold: float = DetourOptions.orientation_hold,
    orientation_tolerance: float = DetourOptions.orientation_tolerance,
) -> ArmProblem:
    """The keywords of :func:`plan_arm_trajectory` grouped into :class:`ArmOptions`, and the problem."""
    options = ArmOptions(
        check=CheckOptions(clearance=clearance, buffer=buffer, resolution=resolution),
        posture=PostureOptions(time_cap=posture_time),
        detour=DetourOptions(planner=planner, deviation_weight=deviation_weight, regularisation=regularisation,
                             pad=pad, max_iterations=max_iterations, stall_iterations=stall_iterations,
                             attempts=attempts, planning_time=planning_time, orientation_hold=orientation_hold,
                             orientation_tolerance=orientation_tolerance),
        seed=seed,
    )  # fmt: skip
    return make_problem(t, position, joints, obstacles, risk=risk, reference_mean=reference_mean,
                        covariance=covariance, velocity=velocity, acceleration=acceleration,
                        tool_limits=tool_limits, rotations=rotations, options=options)  # fmt: skip
