"""Stage 4 of the arm planner: joint-space detours around what the posture stages could not clear, and the fallback
to the swept posture when no detour is found.

Each colliding window ``[a, b]`` of the detour start (padded, widened until both ends are valid for the planner,
:mod:`planning.arm.windows`) is re-planned with an OMPL optimising planner in joint space from ``q_a`` to ``q_b``
(:mod:`planning.arm.ompl_detour`) and spliced in (:mod:`planning.arm.retime`).  With the planned tool orientations
(the full pose) the search keeps the tool near the window's orientations and each re-timed sample is turned to its
own (:mod:`planning.arm.pose`).  A detour that cannot be re-timed
within the joint limits (or smoothed clear of the margin) is planned again with the next seed; the last attempt is
bidirectional (``RRTConnect``, no objective).  Where the window has no valid end, is too short, or no search's
detour can be re-timed and smoothed, the window is planned in joints × time (:mod:`planning.arm.timed_detour`:
every state keeps the margin of its own time instead of the colliding samples' largest, the ends are the nearest
samples that keep their own margin, and each attempt widens the window and lowers the speed bound).  A window that
cannot be solved is a reason naming the obstacle, the arm shape and the time; its joints are left unchanged, never
replaced by a guess.
"""

from __future__ import annotations

import time

import numpy as np

from planning.arm.pose import hold_orientation
from planning.arm.problem import ArmProblem, ArmState
from planning.arm.retime import fit_window, pull_to_original, retime
from planning.arm.timed_detour import TimedSearch, local_spreads, solve_timed_detour, timed_window
from planning.arm.windows import WindowEnds, colliding_windows, collision_at

__all__ = ["detour_windows", "fall_back_to_sweep"]


def detour_windows(problem: ArmProblem, state: ArmState) -> ArmState:
    """Find the colliding windows of ``state.joints`` and detour around each in joint space: the time-free search
    first, the time-aware one (:func:`_timed_detour`) where its ends are blocked, the window is too short or no
    search's detour could be re-timed and smoothed."""
    opt, checker, arm = problem.options, problem.checker, problem.arm
    Q, report = state.joints, state.report
    assert report is not None
    bad = report.clearance < 0.0
    # a window end must be clear by the window's margin plus the planner's buffer (its own validity test)
    ends = WindowEnds(
        checker, Q, problem.spread, bad, float(opt.check.clearance) + opt.check.buffer + checker.resolution
    )
    windows = colliding_windows(bad, ends.ok, opt.detour.pad)
    state.planned = Q.copy()
    bounds = (arm.lower.copy(), arm.upper.copy())  # IK configurations may sit exactly on a limit
    state.detour_started = time.perf_counter()
    state.windows = []
    for i, (a, b) in enumerate(windows):
        where = collision_at(problem.t, report, checker.capsules.names, a, b)
        if not (ends.ok(a, [a, b]) and ends.ok(b, [a, b])):
            failure = f"{where}; no collision-free configuration before/after it to detour from"
            state.statuses.append("blocked ends")
        elif b - a < 4:
            failure = f"{where}; the colliding window is too short to re-plan"
            state.statuses.append("window too short")
        else:
            spliced, path, failure = _detour(problem, state, a, b, ends.spread_of([a, b]), bounds, where)
            if spliced is not None:
                state.planned = spliced
                state.paths.append(path)
                state.windows.append([a, b])
                continue
        low = state.windows[-1][1] + 1 if state.windows else 0
        high = windows[i + 1][0] - 1 if i + 1 < len(windows) else problem.t.size - 1
        timed, why = _timed_detour(problem, state, [a, b], bad, low, high, bounds)
        if timed is None:
            state.reasons.append(f"{failure}; {why}")
            state.windows.append([a, b])
            continue
        window, state.planned, path = timed
        state.paths.append(path)
        state.windows.append(window)
    return state


def _timed_detour(problem: ArmProblem, state: ArmState, w: list[int], bad: np.ndarray, low: int, high: int, bounds):
    """The time-aware search (:mod:`planning.arm.timed_detour`) for the colliding samples of window ``w``, its ends
    chosen by each sample's own margin within ``[low, high]`` and widened attempt by attempt
    (``DetourOptions.timed_attempts``); returns ``((window, spliced joints, joint path) or None, why not)``."""
    opt, check, checker, arm = problem.options.detour, problem.options.check, problem.checker, problem.arm
    Q, t, m, S, R = state.joints, problem.t, problem.margin, problem.spread, problem.rotations
    plan_margin = float(check.clearance) + check.buffer
    local = local_spreads(S)
    dt = float(np.median(np.diff(t)))
    tool_v, tool_a = (None, None) if problem.tool_limits is None else problem.tool_limits.arrays(3)[:2]

    def ok_end(k: int) -> bool:  # the search's own state test at the sample's time, plus the dense check's slack
        return checker.clearance_one(Q[k], plan_margin + checker.resolution, local[k]) > 0.0

    why = "the time-aware search found no window"
    for attempt, (widen, fraction) in enumerate(opt.timed_attempts):
        win = timed_window(bad, ok_end, w, low, high, int(opt.pad) + int(round(float(widen) / dt)))
        if win is None:
            why = "no sample around it keeps its own margin for the time-aware search to start from"
            break
        a, b = win
        if b - a < 4:
            continue
        search = TimedSearch(checker, t[a : b + 1], Q[a], Q[b], plan_margin, S[a : b + 1], bounds[0], bounds[1],
                             arm.velocity_limit, speed_fraction=float(fraction),
                             motion_resolution=max(checker.resolution, 2.0 * check.buffer),
                             rotations=None if R is None else R[a : b + 1], hold=opt.orientation_hold,
                             acceleration_limit=arm.acceleration_limit, tool_velocity=tool_v,
                             tool_acceleration=tool_a)  # fmt: skip
        target, status, outcome = solve_timed_detour(
            search, budget=opt.budget(), seed=int(problem.options.seed) + 7919 * attempt + 104729 * len(state.statuses)
        )
        state.statuses.append(f"time-aware [{t[a]:.2f}, {t[b]:.2f}] s at {fraction:g} of the velocity limits: {status}")
        state.iterations += outcome.iterations
        state.time_capped = state.time_capped or outcome.time_capped
        if target is None:
            why = (f"the time-aware search found no detour in [{t[a]:.2f}, {t[b]:.2f}] s within {fraction:g} of the "
                   f"joint velocity limits in {outcome.iterations} iterations ({outcome.stopped_by})")  # fmt: skip
            continue
        if R is not None:  # each sample's tool turned to the orientation planned for its time
            target = hold_orientation(arm, target, R[a : b + 1])
        pulled = pull_to_original(target, Q[a : b + 1], checker, plan_margin, S[a : b + 1])
        held = None if R is None else (R[a : b + 1], float(opt.orientation_tolerance))
        spliced, fit = fit_window(t, state.planned, a, b, pulled, checker, m, S, arm, problem.tool, held)
        if spliced is None:
            spliced, fit = fit_window(t, state.planned, a, b, target, checker, m, S, arm, problem.tool, held)
        if spliced is not None:  # the plan keeps its duration: the window around the collision is what grew
            hit = np.flatnonzero(bad[a : b + 1]) + a
            state.diagnostics.setdefault("arm_timed_detours", []).append(
                {"window_s": (float(t[a]), float(t[b])), "speed_fraction": float(fraction), "attempt": attempt,
                 "iterations": int(outcome.iterations),
                 "around_collision_s": (float(t[hit[0]] - t[a]), float(t[b] - t[hit[-1]]))}
            )  # fmt: skip
            return ([a, b], spliced, target), ""
        why = f"the time-aware detour in [{t[a]:.2f}, {t[b]:.2f}] s {fit}"
        state.statuses[-1] += f" ({fit})"
    return None, why


def _detour(problem: ArmProblem, state: ArmState, a: int, b: int, spread: np.ndarray, bounds, where: str):
    """Up to ``attempts`` searches for window ``[a, b]`` (seeds ``seed + 7919·attempt + 104729·searches so far``);
    returns ``(spliced joints or None, the OMPL path, why it failed)``."""
    from planning.arm.ompl_detour import solve_joint_detour

    opt, check, checker = problem.options.detour, problem.options.check, problem.checker
    Q, t, m, S = state.joints, problem.t, problem.margin, problem.spread
    R = None if problem.rotations is None else problem.rotations[a : b + 1]  # the full pose: held
    spliced, path, failure = None, None, ""
    for attempt in range(max(1, int(opt.attempts))):
        algo_name = "RRTConnect" if attempt == opt.attempts - 1 and opt.attempts > 1 else opt.planner
        path, status, outcome = solve_joint_detour(
            checker, Q[a], Q[b], float(check.clearance) + check.buffer, spread, bounds[0], bounds[1],
            problem.mean[a : b + 1], problem.covariance[a : b + 1], budget=opt.budget(), planner=algo_name,
            deviation_weight=opt.deviation_weight, regularisation=opt.regularisation,
            seed=int(problem.options.seed) + 7919 * attempt + 104729 * len(state.statuses),
            motion_resolution=max(checker.resolution, 2.0 * check.buffer), rotations=R, hold=opt.orientation_hold,
        )  # fmt: skip
        state.statuses.append(status)
        state.iterations += outcome.iterations
        state.time_capped = state.time_capped or outcome.time_capped
        if path is None:
            failure = (
                f"{where}; OMPL found no collision-free joint-space detour in {outcome.iterations} iterations "
                f"({outcome.stopped_by}, {status}); move the obstacle"
            )
            continue
        target = retime(path, Q[a : b + 1])
        if R is not None:  # each sample's tool turned to the orientation planned for its time
            target = hold_orientation(problem.arm, target, R)
        pulled = pull_to_original(target, Q[a : b + 1], checker, float(check.clearance) + check.buffer, S[a : b + 1])
        held = None if R is None else (R, float(opt.orientation_tolerance))
        spliced, why = fit_window(t, state.planned, a, b, pulled, checker, m, S, problem.arm, problem.tool, held)
        if spliced is None:  # the pulled path did not survive smoothing: the planner's own path
            spliced, why = fit_window(t, state.planned, a, b, target, checker, m, S, problem.arm, problem.tool, held)
        failure = f"{where}; the joint-space detour {why}"
        if spliced is not None:
            break
    return spliced, path, failure


def fall_back_to_sweep(problem: ArmProblem, state: ArmState) -> ArmState:
    """No joint-space detour, but the posture sweep is collision-free within the joint limits with the tool moved
    off its path where the bounds did not let it follow: the tool follows ``fk(joints)`` (scored again by the
    caller).  Otherwise, when every start posture tried has the first sample in the margin, that is the reason."""
    sweep, diag = state.sweep, state.diagnostics
    if state.reasons and sweep.report.collision_free and sweep.within_limits and sweep.smooth:
        state.planned, state.paths, state.windows, state.reasons = sweep.joints.copy(), [], [], []
        state.used_posture = True
        state.statuses.append(
            f"null-space posture instead (tool off its path by up to {1000 * sweep.tool_error:.1f} mm)"
        )
    if state.reasons:
        start = _start_blocked(state, problem)
        if start:
            state.reasons.insert(0, start)
            diag["arm_start_in_collision"] = True
    diag["time_arm_ompl"] = time.perf_counter() - state.detour_started
    diag["arm_ompl_status"] = "; ".join(state.statuses)
    diag["arm_ompl_iterations"] = state.iterations
    diag["arm_ompl_time_capped"] = state.time_capped
    t = problem.t
    diag["arm_windows"] = str([(float(t[a]), float(t[b])) for a, b in state.windows])
    return state


def _start_blocked(state: ArmState, problem: ArmProblem) -> str:
    """A reason when the first sample is inside an obstacle's margin for every start posture tried (the IK's, the
    null-space sweep's, which places sample 0 freely, and the posture optimisation's), else ``""``."""
    reports = (state.report_ik, state.sweep.report, state.posture.report)
    assert all(r is not None for r in reports)
    if not all(r.clearance[0] < 0.0 for r in reports):  # type: ignore[union-attr]
        return ""
    best = max(reports, key=lambda r: r.clearance[0])  # type: ignore[union-attr]
    return (
        f"the start configuration is inside the margin of obstacle {int(best.obstacle[0])} "
        f"({problem.checker.capsules.names[int(best.shape[0])]}, distance {best.distance[0]:.3f} m, short by "
        f"{-best.clearance[0]:.3f} m) in every start posture tried (IK, null-space sweep, posture optimisation) at "
        f"t = {problem.t[0]:.2f} s: the request is infeasible where it starts; move the obstacle or the start"
    )
