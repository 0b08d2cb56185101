"""Stage 3 of the arm planner: the posture optimisation (:func:`planning.arm_posture.optimise_posture`) on the stretch
where the arm comes near the obstacles, from the IK joints and from other start postures; and the choice of the
posture the joint-space detours start from when it does not clear the arm by itself."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planning.arm.collision import CollisionReport
from planning.arm.problem import ArmPlanResult, ArmProblem, ArmState
from planning.arm.rates import joint_limit_violations, joint_velocities

__all__ = ["PostureOutcome", "choose_detour_start", "optimise_posture_stage", "posture_search"]


@dataclass(frozen=True)
class PostureOutcome:
    """Best posture found: ``success`` (collision-free and usable), ``usable`` (joint limits by finite differences,
    the tool within 1 mm and 0.5° of its pose), the joints, their dense check and the diagnostics."""

    success: bool
    usable: bool
    joints: np.ndarray
    report: CollisionReport
    diagnostics: dict


def optimise_posture_stage(problem: ArmProblem, state: ArmState) -> ArmState:
    """Optimise the posture; done when it clears the arm with the tool on its path."""
    posture = posture_search(problem, state.joints)
    state.posture = posture
    state.diagnostics.update(posture.diagnostics)
    if posture.success:
        state.diagnostics["arm_status"] = "posture optimisation: collision-free with the tool on its path"
        state.result = ArmPlanResult(
            success=True, changed=True, joints=posture.joints,
            joint_velocities=joint_velocities(problem.t, posture.joints, np.zeros(posture.joints.shape[1])),
            position=problem.position, velocity=problem.velocity, acceleration=problem.acceleration, windows=[],
            detour_paths=[], report=posture.report, reasons=[], diagnostics=state.diagnostics,
        )  # fmt: skip
    return state


def choose_detour_start(problem: ArmProblem, state: ArmState) -> ArmState:
    """The detours start from the posture (optimised, else swept) that clears the arm best, when it is usable and
    better than the IK's."""
    posture, sweep = state.posture, state.sweep
    assert state.report is not None
    if posture.usable and posture.report.min_clearance > state.report.min_clearance:
        state.joints, state.report, state.used_posture = posture.joints, posture.report, True
    if sweep.usable and sweep.report.min_clearance > state.report.min_clearance:
        state.joints, state.report, state.used_posture = sweep.joints, sweep.report, True
    return state


def posture_search(problem: ArmProblem, Q: np.ndarray) -> PostureOutcome:
    """:func:`planning.arm_posture.optimise_posture` on the stretch where the arm is within ``buffer`` of its
    margins (padded by 2 s), checked densely, within the joint position/velocity/acceleration limits (finite
    differences) and with the tool within 1 mm and 0.5° of its planned pose.

    The QP is local: when it stalls from the IK joints ``Q`` it is started again (up to ``starts`` in all) from
    the joints the IK gives from other start postures (IK seeds drawn from the seed; the tool followed within
    1 mm); the first collision-free result wins, else the one with the largest clearance."""
    seed, time_cap = int(problem.options.seed), problem.options.posture.time_cap
    started = time.perf_counter()
    rng = np.random.default_rng([seed, 4099])
    best: PostureOutcome | None = None
    tried: list[str] = []
    capped = False  # the wall-clock safety cap, not the QP rounds, ended the search (reported)
    starts = max(1, int(problem.options.posture.starts))
    for attempt in range(starts):
        if attempt > 0:
            other, why = _other_start(problem, rng, attempt)
            if other is None:
                tried.append(why)
                continue
            Q = other
        cand, status = _optimise_from(problem, Q, started, attempt)
        tried.append(status)
        capped = capped or status.startswith("time cap")
        if best is None or (cand.usable, cand.report.min_clearance) > (best.usable, best.report.min_clearance):
            best = cand
        if cand.success:
            break
        if time.perf_counter() - started > time_cap:
            capped = capped or attempt < starts - 1
            break
    assert best is not None  # attempt 0 always runs
    best.diagnostics["arm_posture_time_capped"] = capped
    best.diagnostics["arm_posture_status"] = "; ".join(tried)
    best.diagnostics["time_arm_posture"] = time.perf_counter() - started
    return best


def _other_start(problem: ArmProblem, rng: np.random.Generator, attempt: int) -> tuple[np.ndarray | None, str]:
    """The IK's joints along the tool path from a random start posture (or ``None`` and why not)."""
    arm, P, R, seed = problem.arm, problem.position, problem.rotations, int(problem.options.seed)
    first = arm.ik(P[0], None if R is None else R[0], q0=rng.uniform(arm.lower, arm.upper), restarts=2,
                   seed=seed + attempt)  # fmt: skip
    if not first.success:
        return None, "IK seed without a solution"
    jt = arm.cartesian_to_joint(problem.t, P, rotations=R, q0=first.q, seeds=0, seed=seed)
    if not jt.success:
        return None, "IK seed whose joints cannot follow the tool"
    return jt.q, ""


def _optimise_from(problem: ArmProblem, Q: np.ndarray, started: float, attempt: int) -> tuple[PostureOutcome, str]:
    """One posture optimisation from the joints ``Q``, on the window where the arm is near its margins."""
    from planning.arm_posture import optimise_posture

    t, checker, m, S, arm = problem.t, problem.checker, problem.margin, problem.spread, problem.arm
    buffer, time_cap = float(problem.options.check.buffer), problem.options.posture.time_cap
    pad = int(np.ceil(2.0 / float(np.median(np.diff(t)))))
    close = np.flatnonzero(checker.clearance(Q, m, S) < buffer + checker.resolution)
    if close.size == 0:
        close = np.flatnonzero(checker.check_trajectory(Q, m, S).clearance < 0.0)
    if close.size == 0:
        close = np.array([0, t.size - 1])
    window = (max(0, int(close.min()) - pad), min(t.size - 1, int(close.max()) + pad))
    po = optimise_posture(t, problem.position, Q, checker, m, S, arm, window=window, rotations=problem.rotations,
                          target=buffer + checker.resolution,
                          time_cap=max(1.0, time_cap - (time.perf_counter() - started)))  # fmt: skip
    report = checker.check_trajectory(po.joints, m, S)
    ve, ae = joint_limit_violations(t, po.joints, arm.velocity_limit, arm.acceleration_limit)
    usable = ve <= 1e-6 and ae <= 1e-6 and arm.within_limits(po.joints) and po.tool_error <= 1e-3
    usable = usable and po.orientation_error_deg <= 0.5
    cand = PostureOutcome(bool(usable and report.collision_free), bool(usable), po.joints, report, {
        "arm_posture_window": (float(t[window[0]]), float(t[window[1]])),
        "arm_min_clearance_posture": report.min_clearance,
        "arm_posture_tool_error": po.tool_error,
        "arm_posture_start": attempt,
    })  # fmt: skip
    return cand, f"{po.status} after {po.rounds} rounds"
