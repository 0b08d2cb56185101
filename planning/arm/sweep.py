"""Stage 2 of the arm planner: the null-space sweep — the IK re-solved sample by sample, whole-arm clearance as a
secondary task in the Jacobian's null space (the tool stays on its path, the links move away).

:func:`nullspace_clearance_sweep` is the sweep itself; :func:`sweep_nullspace` the stage: it checks the swept
joints densely, against the joint limits (finite differences and the controller's spline) and the tool's path,
and ends the plan when they pass.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from planning.arm.collision import ArmCollisionChecker, CollisionReport
from planning.arm.problem import ArmPlanResult, ArmProblem, ArmState
from planning.arm.rates import joint_limit_violations, joint_velocities
from planning.joint_limits import check_joint_limits

__all__ = ["SweepOutcome", "nullspace_clearance_sweep", "sweep_nullspace"]


@dataclass(frozen=True)
class SweepOutcome:
    """The swept joints, their dense check, the tool's largest error (m; 1 mm per 0.5° with the pose) and
    whether they keep the joint limits (finite differences) and a spline the knot repair can fix (``smooth``)."""

    joints: np.ndarray
    report: CollisionReport
    tool_error: float
    within_limits: bool
    smooth: bool

    @property
    def usable(self) -> bool:
        """Within the limits, smooth, and the tool within 1 mm of its path."""
        return self.within_limits and self.smooth and self.tool_error <= 1e-3


def sweep_nullspace(problem: ArmProblem, state: ArmState) -> ArmState:
    """Sweep the posture along the path; done when the result is collision-free with the tool on its path."""
    t, P, arm, checker = problem.t, problem.position, problem.arm, problem.checker
    m, S, rotations, diag = problem.margin, problem.spread, problem.rotations, state.diagnostics
    t_ns = time.perf_counter()
    Q_ns = nullspace_clearance_sweep(t, P, state.joints, checker, m, S, arm,
                                     target=problem.options.check.buffer + checker.resolution,
                                     rotations=rotations)  # fmt: skip
    report_ns = checker.check_trajectory(Q_ns, m, S)
    diag["time_arm_nullspace"] = time.perf_counter() - t_ns
    diag["arm_min_clearance_nullspace"] = report_ns.min_clearance
    tool_err = float(np.linalg.norm(arm.tool_positions(Q_ns) - P, axis=1).max())
    if rotations is not None:  # an orientation error counts like 1 mm per 0.5°
        rot_err = float(np.degrees(np.max([np.linalg.norm(pin.log3(arm.fk(q).rotation @ Rk.T))
                                           for q, Rk in zip(Q_ns, rotations)])))  # fmt: skip
        diag["arm_nullspace_orientation_error_deg"] = rot_err
        tool_err = max(tool_err, 2e-3 * rot_err)
    diag["arm_nullspace_tool_error"] = tool_err
    ve, ae = joint_limit_violations(t, Q_ns, arm.velocity_limit, arm.acceleration_limit)
    ok_limits = ve <= 1e-6 and ae <= 1e-6 and arm.within_limits(Q_ns)
    diag["arm_nullspace_velocity_excess"], diag["arm_nullspace_acceleration_excess"] = ve, ae
    # the sample-by-sample sweep can leave a jerky self-motion that no knot repair brings within the joint limits
    # on the controller's spline (27x and 126x seen): past 1.5x the posture optimisation (smooth) is tried instead
    spline_use = check_joint_limits(t, Q_ns, arm)
    diag["arm_nullspace_spline_limit_use"] = max(spline_use.velocity, spline_use.acceleration, spline_use.jerk)
    state.sweep = SweepOutcome(Q_ns, report_ns, tool_err, bool(ok_limits),
                               diag["arm_nullspace_spline_limit_use"] <= 1.5)  # fmt: skip
    if report_ns.collision_free and state.sweep.usable:
        diag["arm_status"] = "null-space posture: collision-free with the tool on its path"
        P_fk = arm.tool_positions(Q_ns)
        V, A = problem.velocity, problem.acceleration
        qd = joint_velocities(t, Q_ns, np.zeros(Q_ns.shape[1]))
        state.result = ArmPlanResult(
            success=True, changed=True, joints=Q_ns, joint_velocities=qd,
            position=P_fk, velocity=np.gradient(P_fk, t, axis=0) if tool_err > 1e-4 else V,
            acceleration=A if tool_err <= 1e-4 else np.gradient(np.gradient(P_fk, t, axis=0), t, axis=0),
            windows=[], detour_paths=[], report=report_ns, reasons=[], diagnostics=diag,
        )  # fmt: skip
    return state


@dataclass(frozen=True)
class _Sweep:
    """The sweep's constants (see :func:`nullspace_clearance_sweep`)."""

    t: np.ndarray
    position: np.ndarray
    joints: np.ndarray
    checker: ArmCollisionChecker
    margin: np.ndarray
    spread: np.ndarray
    arm: Any
    rotations: np.ndarray | None
    vmax: np.ndarray
    amax: np.ndarray
    want: float
    brake: float
    posture_gain: float
    max_step: float
    ramp: float
    iterations: int
    damping: float

    def clearance_and_gradient(self, q: np.ndarray, k: int) -> tuple[float, np.ndarray]:
        """Clearance of sample ``k``'s configuration ``q`` and its forward-difference gradient (1e-5 rad)."""
        h = 1e-5
        batch = np.vstack([q, q + h * np.eye(q.size)])
        c = self.checker.clearance(batch, self.margin[k], self.spread[k])
        return float(c[0]), (c[1:] - c[0]) / h

    def rotation(self, k: int) -> np.ndarray | None:
        return None if self.rotations is None else self.rotations[k]


def nullspace_clearance_sweep(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    checker: ArmCollisionChecker,
    margin: np.ndarray,
    spread: np.ndarray,
    arm,
    *,
    target: float = 0.01,
    activation: float = 0.12,
    posture_gain: float = 0.05,
    max_step: float = 0.05,
    ramp: float = 0.3,
    iterations: int = 6,
    rate_scale: float = 0.9,
    acceleration_scale: float = 0.8,
    damping: float = 1e-6,
    rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Re-solve the IK sample by sample with whole-arm clearance as a secondary task in the Jacobian's null space.

    With ``rotations`` (T, 3, 3) the task is the full tool pose (position and the log3 orientation error, 1 m
    per rad, :meth:`robots.kinematics.ArmKinematics._error`): 6 task coordinates, a 1-D self-motion.

    The Panda has 7 joints and the tool position 3 coordinates: a 4-D self-motion moves the links without
    moving the tool.  Sample ``k`` starts from ``q_{k−1} + (Q_k − Q_{k−1})`` (the original increment) and
    takes ``iterations`` steps of

    ``Δq = −J⁺ e + N ∇c · α``,  ``N = I − J⁺J``,  ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹``,

    ``e`` the tool error, ``c(q)`` the whole-arm clearance of sample ``k`` (tightened by its own chance margin
    ``√(nᵀAS_kAᵀn)`` and ``margin_k``; gradient by forward differences, 1e-5 rad), and ``α`` chosen so that the
    linearised clearance reaches ``target + activation`` (capped at ``max_step`` rad per step) whenever ``c`` is below
    it; above it a weak pull ``posture_gain·N(Q_k − q)`` brings the arm back to the original posture; the task
    step is the bounded damped least-squares step of :mod:`robots.kinematics`, and a few task-only steps end
    each sample (the tool back on its path as far as the bounds allow).  The self-motion step is also capped
    by ``½·min(ā)·(t_end − t_k)·Δt`` so that the arm can come to rest with the tool at the goal.  Every
    step stays inside the joint position limits and the velocity/acceleration bounds of the previous step
    (never faster towards a joint limit than ``v² ≤ ā·distance`` allows to brake — half the deceleration, for
    the discrete steps;
    ``rate_scale`` of the velocity and ``acceleration_scale`` of the acceleration limits — head-room for the
    joint controller's transients in closed loop —, backward differences: the rule of
    :meth:`robots.kinematics.ArmKinematics.cartesian_to_joint`).  Sample 0 is solved without rate bounds (the
    arm is placed there).  The caller checks the result densely; nothing is assumed.

    Parameters
    ----------
    t : ndarray, shape (T,)
    position : ndarray, shape (T, 3)
        Tool positions to keep.
    joints : ndarray, shape (T, nq)
        The original IK solution (the posture to return to).
    checker : ArmCollisionChecker
    margin : ndarray, shape (T,)
        Deterministic clearance per sample (m).
    spread : ndarray, shape (T, 3, 3)
        ``z_k²Σ_k``.
    arm : robots.kinematics.ArmKinematics
    target, activation : float
        Clearance (m, beyond the margins) to reach, and the band above it in which the arm already moves away.
    posture_gain, max_step, ramp, iterations, rate_scale, acceleration_scale, damping : float
        ``max_step``: the self-motion (rad, max-norm) one sample may add; ``ramp``: how fast that budget may grow
        from one sample to the next, in units of ``min(ā)·Δt²``.

    Returns
    -------
    ndarray, shape (T, nq)
    """
    t = np.asarray(t, dtype=float)
    Q = np.asarray(joints, dtype=float)
    amax = acceleration_scale * arm.acceleration_limit
    cfg = _Sweep(t, position, Q, checker, margin, spread, arm, rotations, rate_scale * arm.velocity_limit, amax,
                 float(target) + float(activation), 0.5 * float(amax.min()), posture_gain, max_step, ramp,
                 iterations, damping)  # fmt: skip
    T, nq = Q.shape
    out = np.empty_like(Q)
    c_orig = checker.clearance(Q, margin, spread)
    qd_prev = np.zeros(nq)
    moved = 0.0  # self-motion (max-norm, rad) of the previous sample
    for k in range(T):
        on_original = k == 0 or bool(np.all(out[k - 1] == Q[k - 1]))
        if not (on_original and c_orig[k] >= cfg.want):
            q, moved = _sweep_sample(cfg, k, out, qd_prev, moved)
            if k > 0 and c_orig[k] >= cfg.want and float(np.abs(q - Q[k]).max()) < 1e-6:
                q = Q[k].copy()  # back on the original posture
            out[k] = q
        else:
            out[k] = Q[k]  # nothing near: the original IK solution, untouched
        if k > 0:
            qd_prev = (out[k] - out[k - 1]) / (t[k] - t[k - 1])
    return out


def _sample_box(cfg: _Sweep, k: int, out: np.ndarray, qd_prev: np.ndarray):
    """Start configuration, bounds and number of steps of sample ``k``: inside the joint range and the rate
    bounds of the previous step (never faster towards a joint limit than it can brake for)."""
    arm, t, Q = cfg.arm, cfg.t, cfg.joints
    if k == 0:
        return Q[0].copy(), arm.lower, arm.upper, 8 * cfg.iterations
    dt = t[k] - t[k - 1]
    vmax, amax = cfg.vmax, cfg.amax
    # never faster towards a joint limit than it can brake for at half its deceleration: v² ≤ ā·distance
    v_up = np.minimum(vmax, np.sqrt(amax * np.clip(arm.upper - out[k - 1], 0.0, None)))
    v_down = np.minimum(vmax, np.sqrt(amax * np.clip(out[k - 1] - arm.lower, 0.0, None)))
    lo = np.maximum(arm.lower, out[k - 1] + np.maximum(-v_down, qd_prev - amax * dt) * dt)
    hi = np.minimum(arm.upper, out[k - 1] + np.minimum(v_up, qd_prev + amax * dt) * dt)
    stuck = lo > hi  # that joint cannot brake in time: velocity bounds only, for that joint alone
    if stuck.any():
        lo[stuck] = np.maximum(arm.lower, out[k - 1] - vmax * dt)[stuck]
        hi[stuck] = np.minimum(arm.upper, out[k - 1] + vmax * dt)[stuck]
    return np.clip(out[k - 1] + (Q[k] - Q[k - 1]), lo, hi), lo, hi, cfg.iterations


def _sweep_sample(cfg: _Sweep, k: int, out: np.ndarray, qd_prev: np.ndarray, moved: float) -> tuple[np.ndarray, float]:
    """Sample ``k`` of the sweep: task and self-motion steps, then task-only steps; returns ``(q, self-motion)``."""
    t = cfg.t
    q, lo, hi, n_it = _sample_box(cfg, k, out, qd_prev)
    # the self-motion must be able to stop by the end (the tool does): its step shrinks with the time left
    dt_k = t[k] - t[k - 1] if k > 0 else 1.0
    cap = cfg.max_step if k == 0 else min(cfg.max_step, cfg.brake * (t[-1] - t[k]) * dt_k)
    # one self-motion budget per sample, growing by at most 0.3·min(ā)·Δt² from the previous sample's: the
    # self-motion accelerates gently and leaves the rest of the acceleration bounds to the tool
    budget = 8.0 * cap if k == 0 else min(cap, moved + cfg.ramp * float(cfg.amax.min()) * dt_k**2)
    moved_k = 0.0
    for _ in range(n_it):
        q, moved_k = _sweep_step(cfg, k, q, lo, hi, budget, moved_k)
    for _ in range(cfg.iterations):  # the tool back on its path within the step's bounds
        e, J, err, err_r = cfg.arm._error(q, cfg.position[k], cfg.rotation(k), 1.0)
        if err <= 1e-6 and err_r <= 1e-6:
            break
        q = np.clip(q + cfg.arm._bounded_step(q, e, J, lo, hi, cfg.damping), lo, hi)
    return q, moved_k


def _sweep_step(cfg: _Sweep, k: int, q, lo, hi, budget: float, moved_k: float) -> tuple[np.ndarray, float]:
    """One step ``Δq = −J⁺e + N∇c·α`` (or the weak pull back to the original posture when clear), the
    self-motion kept within what is left of the sample's ``budget``."""
    arm = cfg.arm
    e, J, _, _ = arm._error(q, cfg.position[k], cfg.rotation(k), 1.0)
    JJ = J @ J.T + cfg.damping * np.eye(J.shape[0])
    Jp = J.T @ np.linalg.solve(JJ, np.eye(J.shape[0]))
    N = np.eye(q.size) - Jp @ J
    dq = arm._bounded_step(q, e, J, lo, hi, cfg.damping)
    c, g = cfg.clearance_and_gradient(q, k)
    if c < cfg.want:
        ng = N @ g
        gain = float(g @ ng)
        if gain > 1e-12:
            alpha = (cfg.want - c) / gain
            step = alpha * ng
            size = float(np.abs(step).max())
            room = max(budget - moved_k, 0.0)
            if size > room:
                step, size = step * (room / size), room
            dq, moved_k = dq + step, moved_k + size
    elif c > cfg.want + 0.01:
        pull = cfg.posture_gain * (N @ (cfg.joints[k] - q))
        size = float(np.abs(pull).max())
        room = max(budget - moved_k, 0.0)
        if size > room:
            pull, size = pull * (room / size), room
        dq, moved_k = dq + pull, moved_k + size
    return np.clip(q + dq, lo, hi), moved_k
