"""Last stage of the arm planner: the joint limits made to hold in continuous time.

The joint controller follows the C² spline through the knots (:mod:`robots.joint_spline`); where that spline
breaks ``JOINT_LIMIT_SCALE`` of a joint velocity/acceleration/jerk limit or leaves the position range, the knots
are repaired (:func:`planning.joint_limits.repair_joint_limits`, the tool kept within 0.5 mm) and the spline is
checked densely against the obstacles again; what cannot be repaired is a reason (the plan is infeasible).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from planning.arm.problem import ArmPlanResult
from planning.joint_limits import JOINT_LIMIT_SCALE, JOINT_VELOCITY_SCALE, repair_joint_limits
from robots.joint_spline import JointSpline

__all__ = ["continuous_joint_limits"]


def continuous_joint_limits(res: ArmPlanResult, t, arm, checker, m, S, rotations=None) -> ArmPlanResult:
    """Repair ``res.joints`` so the spline the controller follows keeps the joint limits; check it densely.

    Parameters
    ----------
    res : ArmPlanResult
        The arm plan (a failed one is checked and reported, not repaired).
    t : ndarray, shape (T,)
    arm : robots.kinematics.ArmKinematics
    checker : planning.arm.collision.ArmCollisionChecker
    m : ndarray, shape (T,)
        Deterministic clearance per sample (m).
    S : ndarray, shape (T, 3, 3)
        ``z_k²Σ_k``.
    rotations : ndarray, shape (T, 3, 3), optional
        The tool orientations the repair keeps.

    Returns
    -------
    ArmPlanResult
    """
    diag = dict(res.diagnostics)
    started = time.perf_counter()
    # an arm plan that already failed is infeasible whatever its limits: checked (reported), not repaired
    fix = repair_joint_limits(t, res.joints, res.position, arm, rotations=rotations, repair=not res.reasons)
    diag["time_arm_joint_limits"] = time.perf_counter() - started
    diag["arm_joint_limit_use_before"] = max(fix.before.velocity, fix.before.acceleration, fix.before.jerk)
    diag["arm_joint_limit_use"] = max(fix.after.velocity, fix.after.acceleration, fix.after.jerk)
    diag["arm_joint_limit_repair"] = fix.status
    capped = fix.time_capped
    reasons = list(res.reasons)
    if not fix.success and not res.reasons:
        broken = fix.before.reasons(JOINT_LIMIT_SCALE, velocity_scale=JOINT_VELOCITY_SCALE)
        reasons.extend(f"{r}; increase duration_scale" for r in broken)
    report = checker.check_trajectory(fix.joints, m, S, t=t)
    if not report.collision_free and res.success and fix.changed:
        fix, report, tight_capped = _repair_tighter(res, fix, report, t, arm, checker, m, S, rotations, diag)
        capped = capped or tight_capped
    # a wall-clock safety cap (not the work bounds) ended a search, the posture QP or the repair: reported
    diag["arm_time_capped"] = bool(diag.get("arm_time_capped", False) or capped)
    diag["arm_min_clearance"] = report.min_clearance
    if not report.collision_free and res.success:
        k = int(np.argmin(report.clearance))
        reasons.append(
            f"obstacle {int(report.obstacle[k])} comes within the arm's margin "
            f"({checker.capsules.names[int(report.shape[k])]}) at t = {t[k]:.2f} s on the interpolated joints"
            + (" after the joint-limit repair" if fix.changed else "")
        )
    # the repaired joints put the tool within the repair's 0.5 mm of the planned (scored) tool trajectory, which
    # stays the reference the controller is judged against; a 0.5 mm wiggle re-sampled at 20 Hz would only add
    # finite-difference jerk to the tool's limits check
    diag["arm_joint_limit_tool_shift_mm"] = 1000.0 * fix.tool_error
    return dataclasses.replace(
        res, success=not reasons, changed=res.changed, joints=fix.joints,
        joint_velocities=JointSpline(t, fix.joints).knot_velocities(), position=res.position,
        velocity=res.velocity, acceleration=res.acceleration, report=report, reasons=reasons, diagnostics=diag,
    )  # fmt: skip


def _repair_tighter(res, fix, report, t, arm, checker, m, S, rotations, diag):
    """The repair may move the tool 0.5 mm, and the arm with it, into the margin: once more at 0.2 mm, then, if
    the spline still clips a margin, once more with the arm's clearance as constraints where the spline is tight
    (``keep_clear``); returns the repair and dense check to keep, and whether a repair hit its wall-clock cap."""
    capped = False
    for label, kw in (("again at 0.2 mm", {"tool_tolerance": 2e-4}),
                      ("again keeping the arm clear", {"keep_clear": _arm_clearance(checker, m, S)})):  # fmt: skip
        tight = repair_joint_limits(t, res.joints, res.position, arm, rotations=rotations, **kw)
        capped = capped or tight.time_capped
        report_tight = checker.check_trajectory(tight.joints, m, S, t=t) if tight.success else report
        diag["arm_joint_limit_repair"] += f"; collided, {label}: {tight.status}"
        if tight.success and report_tight.collision_free:
            diag["arm_joint_limit_use"] = max(tight.after.velocity, tight.after.acceleration, tight.after.jerk)
            return tight, report_tight, capped
    return fix, report, capped


def _arm_clearance(checker, m, S):
    """``(configurations, samples) -> clearance`` beyond each sample's margin and the half resolution the dense
    check keeps (:meth:`~planning.arm.collision.ArmCollisionChecker.check_trajectory`), for ``keep_clear``."""
    return lambda Q, k: checker.clearance(Q, m[k] + 0.5 * checker.resolution, S[k])
