"""Joint limits in continuous time: check the spline the controller follows, and repair its knots when it breaks one.

The Panda's joint controller follows the C² cubic spline through the planned joint knots, at rest at both ends
(:class:`robots.joint_spline.JointSpline`).  Finite differences of the knots can be well inside the limits while
that spline is not (a joint braking hard against its position limit between two 10 Hz knots: the spline
overshoots and its acceleration peaks at twice the limit).  :func:`check_joint_limits` evaluates the spline's
exact extremes; :func:`repair_joint_limits` moves the knots as little as possible (least squares) so that the
spline keeps ``scale`` of the velocity, acceleration and jerk limits and the position range, with the tool kept
within ``tool_tolerance`` of its planned positions (and orientations, when given; the task Jacobian, linearised
and re-linearised — sequential QP, OSQP).  The spline is linear in the knots
(:func:`robots.joint_spline.spline_operators`), so the limits are linear constraints and the result is checked
exactly afterwards; collision is the caller's check.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from robots.joint_spline import JointSpline, LimitExcess, spline_operators

__all__ = [
    "JOINT_LIMIT_SCALE",
    "JOINT_VELOCITY_SCALE",
    "CLEAR_BAND",
    "CLEAR_TARGET",
    "REPAIR_TIME_CAP",
    "JointLimitRepair",
    "check_joint_limits",
    "repair_joint_limits",
]

#: fraction of the joint velocity/acceleration/jerk limits a plan may use on the interpolated spline: the rest is
#: head-room for the joint controller in closed loop (computed torque at 200 Hz, zero-order hold: the executed
#: acceleration overshoots the spline's by up to 8 % at its knots, measured on the README tour)
JOINT_LIMIT_SCALE = 0.85

#: the same for the joint velocities: the executed velocity integrates the acceleration's overshoot over one
#: 5 ms control step, so it needs far less head-room
JOINT_VELOCITY_SCALE = 0.95

#: wall-clock safety cap (s) of :func:`repair_joint_limits`: its work is bounded by QP rounds, OSQP iterations
#: and ``max_free`` (≤ 16 s measured on a 2-vCPU Intel Xeon, the hammer skill's sphere benchmark), so that a plan
#: does not depend on the machine's load; the cap only stops a repair that would run away (reported)
REPAIR_TIME_CAP = 300.0

#: with ``keep_clear``: points of the spline within this clearance (m) beyond their margin are constrained, to keep
#: at least ``CLEAR_TARGET`` (m; linearised, so a little more than the dense check's 0)
CLEAR_BAND = 5e-3
CLEAR_TARGET = 1e-3

#: rad the repair keeps inside the joint position range at the knots and quarter points (the spline's peak
#: between quarter points of a 0.1 s segment overshoots them by ā·(h/8)²/2 ≈ 0.5 mrad)
POSITION_MARGIN = 1e-3


def check_joint_limits(t: np.ndarray, Q: np.ndarray, arm) -> LimitExcess:
    """Exact limit use of the clamped-at-rest spline through ``(t, Q)`` for ``arm`` (an ``ArmKinematics``)."""
    return JointSpline(t, Q).limit_excess(
        arm.velocity_limit, arm.acceleration_limit, arm.jerk_limit, arm.lower, arm.upper
    )


@dataclass(frozen=True)
class JointLimitRepair:
    """Outcome of :func:`repair_joint_limits`.

    Attributes
    ----------
    success : bool
        The returned knots' spline is within ``scale`` of the limits and the tool within the tolerance.
    joints : ndarray, shape (T, nq)
        Repaired knots (the input when nothing needed repair or the repair failed).
    before, after : LimitExcess
    tool_error : float
        Largest tool displacement (m) from the planned positions.
    changed : bool
    status : str
    time_capped : bool
        The wall-clock safety cap, not the work bound, ended the repair (the result may then depend on the load).
    """

    success: bool
    joints: np.ndarray
    before: LimitExcess
    after: LimitExcess
    tool_error: float
    changed: bool
    status: str
    time_capped: bool = False


def _window(bad_segments: np.ndarray, T: int, pad: int) -> np.ndarray:
    free = np.zeros(T, dtype=bool)
    for s in np.flatnonzero(bad_segments):
        free[max(1, s - pad) : min(T - 1, s + pad + 2)] = True
    return free


def _bad_segments(t: np.ndarray, Q: np.ndarray, arm, scale: float, vscale: float) -> np.ndarray:
    """Segments (T−1,) where the spline exceeds ``scale`` of a limit or leaves the position range."""
    c = JointSpline(t, Q).coefficients
    h = np.diff(t)[:, None]
    c0, c1, c2 = c[0], c[1], c[2]
    acc = np.maximum(np.abs(2 * c1), np.abs(6 * c0 * h + 2 * c1)) / arm.acceleration_limit
    jerk = np.abs(6 * c0) / arm.jerk_limit
    taus = np.linspace(0.0, 1.0, 9)[:, None, None] * h
    vel = np.abs(3 * c0 * taus**2 + 2 * c1 * taus + c2).max(axis=0) / arm.velocity_limit
    pos = c0 * taus**3 + c1 * taus**2 + c2 * taus + c[3]
    out = (pos < arm.lower - 1e-9) | (pos > arm.upper + 1e-9)
    return np.any((acc > scale) | (jerk > scale) | (vel > vscale), axis=1) | np.any(out, axis=(0, 2))


def repair_joint_limits(
    t: np.ndarray,
    Q: np.ndarray,
    position: np.ndarray,
    arm,
    *,
    scale: float = JOINT_LIMIT_SCALE,
    velocity_scale: float = JOINT_VELOCITY_SCALE,
    tool_tolerance: float = 5e-4,
    pad: int = 12,
    iterations: int = 4,
    rotations: np.ndarray | None = None,
    orientation_tolerance: float = np.radians(0.5),
    repair: bool = True,
    max_free: int = 160,
    solver_iterations: int = 20000,
    time_cap: float = REPAIR_TIME_CAP,
    keep_clear: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> JointLimitRepair:
    """Move the knots least so that the spline through them keeps ``scale`` of the joint limits.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Knot times (s).
    Q : ndarray, shape (T, nq)
        Joint knots; the first and the last stay fixed (start and goal configurations).
    position : ndarray, shape (T, 3)
        Tool positions the knots must keep (within ``tool_tolerance``, m, per axis).
    arm : robots.kinematics.ArmKinematics
    scale, velocity_scale : float
        Fractions of the acceleration/jerk and of the velocity limits to keep; the repair aims 3 % below them.
    pad : int
        Knots freed on each side of an offending segment (the window grows by ``pad`` each unsuccessful round).
    iterations : int
        SQP rounds (re-linearising the tool Jacobian at the current knots).
    rotations : ndarray, shape (T, 3, 3), optional
        Planned tool orientations the knots must keep too, within ``orientation_tolerance`` (rad, per
        world axis of ``log3(R(q)R*ᵀ)``, linearised with the angular Jacobian).
    repair : bool
        False: only check (a knot set outside the limits is returned unchanged, ``success=False``).
    max_free, solver_iterations, time_cap : int, int, float
        Work bound: ``iterations`` QPs of at most ``solver_iterations`` OSQP iterations each (a repair of 29
        knots near the hammer's dwell took 14 125; with 4000 it failed), and the repair gives up once more than
        ``max_free`` knots would have to move (the spline operators are dense, so one QP grows with the square of
        that number).  ``time_cap`` (s, :data:`REPAIR_TIME_CAP`) is only a wall-clock safety cap checked between
        rounds, far above what that work takes; when it stops the repair the status says so and ``time_capped``
        is set.
    keep_clear : callable, optional
        ``keep_clear(configurations (n, nq), samples (n,)) -> clearance (n,)`` (m beyond each sample's margin,
        e.g. the whole-arm check): where the spline passes within :data:`CLEAR_BAND` of the margin — at the knots
        and at the quarter points of the segments, where it is linear in the knots — the repair keeps it
        :data:`CLEAR_TARGET` clear (a point with less keeps what it has, one inside the margin comes out),
        linearised by forward differences at the current knots (the caller checks the result densely).  Without
        it the repair does not know about obstacles.

    Returns
    -------
    JointLimitRepair
    """
    vscale = float(velocity_scale)
    t = np.asarray(t, dtype=float).reshape(-1)
    Q0 = np.asarray(Q, dtype=float)
    P = np.asarray(position, dtype=float)
    T, nq = Q0.shape
    before = check_joint_limits(t, Q0, arm)
    if before.within(scale, velocity_scale=vscale):
        return JointLimitRepair(True, Q0, before, before, 0.0, False, "within the limits")
    if T < 4 or not repair:
        why = "too few knots to repair" if repair else "not repaired (the arm plan failed already)"
        return JointLimitRepair(False, Q0, before, before, 0.0, False, why)
    target = 0.97 * scale
    task = _Task(arm, P, rotations, float(tool_tolerance), orientation_tolerance)
    rates = (0.97 * vscale * arm.velocity_limit, target * arm.acceleration_limit, target * arm.jerk_limit)
    ops = spline_operators(t)
    bounds = _Bounds(ops, *rates, arm.lower + POSITION_MARGIN, arm.upper - POSITION_MARGIN, pad)
    clear = None if keep_clear is None else _Clearance(keep_clear, ops["inner_position"])
    free = _window(_bad_segments(t, Q0, arm, scale, vscale), T, pad)
    Qc = Q0.copy()
    status = "no solution"
    capped = False
    started = time.perf_counter()
    for _ in range(iterations):
        n = int(free.sum())
        if n == 0:
            break
        if n > max_free:
            status = f"{n} knots would have to move (at most {max_free})"
            break
        if time.perf_counter() - started > time_cap:
            status, capped = f"time cap {time_cap:g} s reached", True
            break
        delta, status = _repair_round(Qc, Q0, free, bounds, task, int(solver_iterations), clear)
        if delta is None:
            grown = _window(np.convolve(free[:-1].astype(float), np.ones(3), mode="same") > 0, T, pad)
            if np.array_equal(grown | free, free):
                break
            free = grown | free
            continue
        Qc = Qc.copy()
        Qc[np.flatnonzero(free)] += delta
        after = check_joint_limits(t, Qc, arm)
        tool_err = float(np.abs(arm.tool_positions(Qc) - P).max())
        if after.within(scale, velocity_scale=vscale) and tool_err <= tool_tolerance * 1.5 and task.rotations_ok(Qc):
            return JointLimitRepair(True, Qc, before, after, tool_err, True, status)
        free = free | _window(_bad_segments(t, Qc, arm, scale, vscale), T, pad)
    after = check_joint_limits(t, Qc, arm)
    tool_err = float(np.abs(arm.tool_positions(Qc) - P).max())
    ok = after.within(scale, velocity_scale=vscale) and tool_err <= tool_tolerance * 1.5 and task.rotations_ok(Qc)
    return JointLimitRepair(ok, Qc if ok else Q0, before, after if ok else before, tool_err if ok else 0.0, ok,
                            status if ok else f"not repaired ({status}; tool off by {1000 * tool_err:.2f} mm)",
                            capped)  # fmt: skip


@dataclass(frozen=True)
class _Bounds:
    """The spline's limits as rows linear in the knots: the operators of :func:`robots.joint_spline.spline_operators`,
    the velocity, acceleration and jerk bounds per joint, the position range and the padding of the rows."""

    ops: dict
    vmax: np.ndarray
    amax: np.ndarray
    jmax: np.ndarray
    lo_q: np.ndarray
    hi_q: np.ndarray
    pad: int

    def rows(self, Qc: np.ndarray, free: np.ndarray):
        """Rows ``l ≤ A δ ≤ u`` of the spline's limits near the free knots, and the knots inside the range."""
        idx = np.flatnonzero(free)
        n, T, nq = idx.size, Qc.shape[0], Qc.shape[1]
        near = np.convolve(free.astype(float), np.ones(2 * self.pad + 1), mode="same") > 0
        rows = np.flatnonzero(near)
        seg = rows[rows < T - 1]
        inner = (3 * seg[:, None] + np.arange(3)).reshape(-1)
        # variables x = δ (n knots × nq joints, joint-major blocks), Q' = Qc + scatter(δ)
        blocks_A, lower_b, upper_b = [], [], []
        for j in range(nq):
            q = Qc[:, j]
            for name, sel, lo_j, hi_j in (
                ("velocity", rows, -self.vmax[j], self.vmax[j]),
                ("inner_velocity", inner, -self.vmax[j], self.vmax[j]),
                ("acceleration", rows, -self.amax[j], self.amax[j]),
                ("jerk", seg, -self.jmax[j], self.jmax[j]),
                ("inner_position", inner, self.lo_q[j], self.hi_q[j]),
            ):
                M = self.ops[name][sel]
                base = M @ q
                blocks_A.append(sp.hstack([sp.csr_matrix((sel.size, j * n)), M[:, idx],
                                           sp.csr_matrix((sel.size, (nq - 1 - j) * n))]))  # fmt: skip
                lower_b.append(lo_j - base)
                upper_b.append(hi_j - base)
        blocks_A.append(sp.identity(n * nq, format="csr"))  # knots inside the position range
        lower_b.append((self.lo_q[None, :] - Qc[idx]).T.reshape(-1))
        upper_b.append((self.hi_q[None, :] - Qc[idx]).T.reshape(-1))
        return blocks_A, lower_b, upper_b


@dataclass(frozen=True)
class _Task:
    """The tool the knots must keep: positions within ``tool_tolerance`` (m), orientations (optional) within
    ``orientation_tolerance`` (rad per axis of ``log3``), linearised at the current knots."""

    arm: Any
    position: np.ndarray
    rotations: np.ndarray | None
    tool_tolerance: float
    orientation_tolerance: float

    def rows(self, Qc: np.ndarray, idx: np.ndarray):
        """Rows ``l ≤ J δ ≤ u`` of the tool's position (and orientation) at the free knots ``idx``."""
        arm, n, nq = self.arm, idx.size, Qc.shape[1]
        blocks_A = [self._jacobian_rows([arm.jacobian(Qc[k])[:3] for k in idx], n, nq)]
        off = (arm.tool_positions(Qc[idx]) - self.position[idx]).reshape(-1)
        lower_b, upper_b = [-self.tool_tolerance - off], [self.tool_tolerance - off]
        if self.rotations is not None:
            Jw, e_rot = [], []
            for k in idx:
                Jw.append(arm.jacobian(Qc[k])[3:])
                e_rot.append(pin.log3(arm.fk(Qc[k]).rotation @ self.rotations[k].T))
            blocks_A.append(self._jacobian_rows(Jw, n, nq))
            e_all = np.concatenate(e_rot)
            lower_b.append(-self.orientation_tolerance - e_all)
            upper_b.append(self.orientation_tolerance - e_all)
        return blocks_A, lower_b, upper_b

    @staticmethod
    def _jacobian_rows(jacobians, n: int, nq: int) -> sp.csr_matrix:
        """The (3n, n·nq) block of per-knot 3-row Jacobians in the joint-major variable order."""
        rr: list[int] = []
        cc: list[int] = []
        vv: list[float] = []
        for i, J in enumerate(jacobians):
            for j in range(nq):
                rr.extend(3 * i + np.arange(3))
                cc.extend([j * n + i] * 3)
                vv.extend(J[:, j])
        return sp.csr_matrix((vv, (rr, cc)), shape=(3 * n, n * nq))

    def rotations_ok(self, Qn: np.ndarray) -> bool:
        """The orientations within 1.5 times the tolerance (exactly, not linearised)."""
        if self.rotations is None:
            return True
        arm = self.arm
        worst = max(float(np.abs(pin.log3(arm.fk(q).rotation @ R.T)).max()) for q, R in zip(Qn, self.rotations))
        return worst <= 1.5 * self.orientation_tolerance


@dataclass(frozen=True)
class _Clearance:
    """The arm's clearance kept where the spline is tight: ``fn(configurations, samples)`` and the spline's
    quarter-point operator (``inner_position`` of :func:`robots.joint_spline.spline_operators`)."""

    fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
    inner: sp.csr_matrix

    def rows(self, Qc: np.ndarray, free: np.ndarray):
        """Rows ``want − c ≤ (∇c ⊙ W) δ`` of the knots and quarter points within :data:`CLEAR_BAND` that the free
        knots move (``W`` their weights: the identity at the knots, the spline operator in between; ``want`` is
        :data:`CLEAR_TARGET`, or ``c`` where a point has less)."""
        T, nq = Qc.shape
        idx = np.flatnonzero(free)
        W = sp.vstack([sp.identity(T, format="csr"), self.inner], format="csr")
        samples = np.concatenate([np.arange(T), np.repeat(np.arange(1, T), 3)])  # a quarter point: its segment's end
        points = W @ Qc
        c0 = self.fn(points, samples)
        moved = np.asarray(abs(W[:, idx]).sum(axis=1)).reshape(-1) > 0
        sel = np.flatnonzero((c0 < CLEAR_BAND) & moved)
        if sel.size == 0:
            return [], [], []
        h = 1e-5  # rad: forward differences of a clearance in m (the arm's lever arms are ≤ 1 m)
        shifted = points[sel][:, None, :] + h * np.eye(nq)[None]
        c_shift = self.fn(shifted.reshape(-1, nq), np.repeat(samples[sel], nq)).reshape(sel.size, nq)
        grad = (c_shift - c0[sel][:, None]) / h
        Wsel = W[sel][:, idx]
        A = sp.hstack([sp.csr_matrix(Wsel.multiply(grad[:, j : j + 1])) for j in range(nq)], format="csr")
        # keep CLEAR_TARGET, or what a point has when it has less (next to the fixed ends it may not gain more);
        # a point inside the margin comes out by a fifth of the target
        want = np.where(c0[sel] >= 0.0, np.minimum(c0[sel], CLEAR_TARGET), 0.2 * CLEAR_TARGET)
        return [A], [want - c0[sel]], [np.full(sel.size, np.inf)]


def _repair_round(
    Qc: np.ndarray, Q0: np.ndarray, free: np.ndarray, bounds: _Bounds, task: _Task, max_iter: int,
    clear: _Clearance | None = None,
):  # fmt: skip
    """One QP: ``min ‖Qc + δ − Q0‖²`` over the free knots within the linear rows (at most ``max_iter`` OSQP
    iterations; the clearance rows of ``clear`` when given); returns ``(δ (n, nq), status)`` or
    ``(None, status)`` when OSQP has no solution."""
    import osqp

    idx = np.flatnonzero(free)
    n, nq = idx.size, Qc.shape[1]
    blocks_A, lower_b, upper_b = bounds.rows(Qc, free)
    task_A, task_l, task_u = task.rows(Qc, idx)
    clear_A, clear_l, clear_u = ([], [], []) if clear is None else clear.rows(Qc, free)
    A_all = sp.vstack(blocks_A + task_A + clear_A, format="csc")
    l_all = np.concatenate(lower_b + task_l + clear_l)
    u_all = np.concatenate(upper_b + task_u + clear_u)
    d0 = (Qc[idx] - Q0[idx]).T.reshape(-1)
    free_step = -d0  # the unconstrained minimiser: when it keeps every row it is the optimum, and OSQP (which
    # then prints "Polishing not needed" to stdout from C, even with verbose=False) is not called
    rows = A_all @ free_step
    if np.all(rows >= l_all) and np.all(rows <= u_all):
        return free_step.reshape(nq, n).T, "repaired"
    prob = osqp.OSQP()
    prob.setup(sp.identity(n * nq, format="csc"), d0, A_all, l_all, u_all, verbose=False, polishing=True,
               eps_abs=1e-5, eps_rel=1e-5, max_iter=max_iter)  # fmt: skip
    res = prob.solve(raise_error=False)
    if res.info.status not in ("solved", "solved inaccurate") or res.x is None:
        return None, f"OSQP: {res.info.status}"
    return res.x.reshape(nq, n).T, "repaired"
