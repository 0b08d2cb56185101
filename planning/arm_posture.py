"""Whole-arm posture optimisation: the tool stays on its planned path, the links are moved clear (sequential QP).

The Panda has 7 joints; a tool position fixes 3 coordinates (a tool pose 6), so a 4-D (1-D) self-motion moves the
links without moving the tool.  :func:`planning.arm.nullspace_clearance_sweep` uses it greedily, sample
by sample, with a bounded step; when the clearance needs a large, early change of posture (the hand turned round
before it reaches the obstacle, the elbow raised seconds ahead) it is too late or stuck in a local optimum.
:func:`optimise_posture` instead solves for all samples of a window at once, TrajOpt-style:

``min_δ  ½‖D₂(Q + δ)‖² + ½μ‖Q + δ − Q⁰‖² + ρ Σ s``

subject to, at every free sample ``k`` (linearised at the current iterate ``Q``):

- the tool task ``J_k δ_k = −e_k`` (position, and the orientation ``log3(R(q)R*ᵀ)`` with the pose), within 0.1 mm;
- the whole-arm clearance ``c_{kgo}(Q_k) + ∇c_{kgo}·δ_k + s_{kgo} ≥ m_k + target``, ``s ≥ 0`` for every shape ``g`` and
  obstacle ``o`` nearer than ``target + band`` (``c`` the signed distance minus the directional chance margin
  ``√(nᵀAS_kAᵀn)`` of :class:`planning.arm.ArmCollisionChecker`, gradients by forward differences);
- joint positions inside the limits, finite-difference velocities inside ``velocity_scale``, accelerations and jerks
  inside ``rate_scale`` of the joint limits; once clear, a few polishing rounds bound the accelerations and jerks
  of the cubic spline through the knots (the controller's reference) to ``spline_scale`` of them instead;
- a trust region ``|δ| ≤ r``.

``D₂`` is the second-difference operator (smooth joint motion), ``Q⁰`` the initial posture, ``ρ`` the exact (L1)
penalty on the clearance slack.  After each QP step the tool is put back on its path exactly (a few damped
Gauss–Newton steps per sample).  The iteration stops when the window passes the dense check with its margins, or
when the clearance stalls; the caller checks the result densely again — nothing here is assumed.  The QP is OSQP
(sparse, in the self-motion coordinates); ``max_rounds`` and the stall test bound the work, ``time_cap`` is only a
wall-clock safety cap (reported).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from planning.joint_limits import check_joint_limits

__all__ = ["PostureResult", "optimise_posture"]


@dataclass(frozen=True)
class PostureResult:
    """Outcome of :func:`optimise_posture`.

    Attributes
    ----------
    joints : ndarray, shape (T, nq)
        The optimised joint trajectory (the input outside the window).
    clear : bool
        The window (and its three fixed neighbours each side) passes the dense check with the margins.
    min_clearance : float
        Smallest sample clearance beyond the margins (m), at the knots.
    tool_error : float
        Largest tool position error (m) from the planned path.
    orientation_error_deg : float
        Largest orientation error (deg) with ``rotations``, else 0.
    rounds : int
    status : str
    """

    joints: np.ndarray
    clear: bool
    min_clearance: float
    tool_error: float
    orientation_error_deg: float
    rounds: int
    status: str


def _difference(n: int, order: int) -> sp.csr_matrix:
    """Forward difference operator of ``order`` on ``n`` samples, (n − order, n)."""
    coeffs = {1: (-1.0, 1.0), 2: (1.0, -2.0, 1.0), 3: (-1.0, 3.0, -3.0, 1.0)}[order]
    m = n - order
    if m <= 0:
        return sp.csr_matrix((0, n))
    return sp.diags([np.full(m, c) for c in coeffs], list(range(order + 1)), shape=(m, n), format="csr")


def _project(arm, q: np.ndarray, p: np.ndarray, R: np.ndarray | None, lower, upper, steps: int = 6) -> np.ndarray:
    """Damped Gauss–Newton steps putting the tool of ``q`` on ``(p, R)`` within the bounds."""
    for _ in range(steps):
        e, J, err_p, err_r = arm._error(q, p, R, 1.0)
        if err_p <= 1e-7 and err_r <= 1e-7:
            break
        q = np.clip(q + arm._bounded_step(q, e, J, lower, upper, 1e-8), lower, upper)
    return q


def optimise_posture(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    checker,
    margin: np.ndarray,
    spread: np.ndarray,
    arm,
    *,
    window: tuple[int, int] | None = None,
    rotations: np.ndarray | None = None,
    target: float = 0.015,
    band: float = 0.03,
    rate_scale: float = 0.8,
    velocity_scale: float = 0.75,
    trust: float = 0.15,
    max_rounds: int = 20,
    time_cap: float = 300.0,
    smoothing: float = 1.0,
    regularisation: float = 1e-4,
    slack_weight: float = 10.0,
    position_margin: float = 2e-3,
    stall_rounds: int = 3,
    stall_gain: float = 1e-3,
    spline_rates: bool = True,
    spline_scale: float = 0.75,
    polish_rounds: int = 3,
) -> PostureResult:
    """Move the arm's posture clear of the obstacles with the tool kept on its path (see the module docstring).

    Parameters
    ----------
    t : ndarray, shape (T,)
        Uniformly spaced sample times (s).
    position : ndarray, shape (T, 3)
        Tool positions to keep.
    joints : ndarray, shape (T, nq)
        Initial joints (an IK solution of ``position``).
    checker : planning.arm.ArmCollisionChecker
    margin : ndarray, shape (T,)
        Deterministic clearance per sample (m).
    spread : ndarray, shape (T, 3, 3)
        ``z_k²Σ_k``: the directional chance margin.
    arm : robots.kinematics.ArmKinematics
    window : (int, int), optional
        Inclusive range of samples that may move (default: all).
    rotations : ndarray, shape (T, 3, 3), optional
        Tool orientations to keep too (the full pose: a 1-D self-motion).
    target, band : float
        Clearance (m) beyond the margins to reach; shapes within ``target + band`` are constrained.
    rate_scale, velocity_scale : float
        Fractions of the joint acceleration and jerk limits, and of the velocity limits, the finite differences
        may use (the spline through the knots overshoots its knots' velocities a little: 0.75 keeps it within
        85 % of the velocity limits).
    trust : float
        Trust-region radius (rad) of one round.
    max_rounds, time_cap : int, float
        Work bound: QP rounds, and a wall-clock safety cap (s) checked between rounds.
    stall_rounds, stall_gain : int, float
        Stop when the smallest knot clearance has not grown by ``stall_gain`` (m) in ``stall_rounds`` rounds.
    spline_rates, polish_rounds : bool, int
        Once clear, while the cubic spline through the knots (the controller's reference) uses more than 82 % of
        an acceleration or jerk limit, up to ``polish_rounds`` more rounds bound its accelerations and jerks to
        ``spline_scale`` of the limits instead of the finite differences (its knot accelerations ``M`` are
        extra QP variables tied to the knots by the spline's tridiagonal equations; finite differences let a
        zig-zag through: the spline's acceleration is up to 3x theirs).  A polish that loses the clearance is
        dropped.
    smoothing, regularisation, slack_weight : float
        Weights of ``‖D₂q‖²``, ``‖q − Q⁰‖²`` and of the L1 clearance slack.
    position_margin : float
        rad kept inside the joint position range.

    Returns
    -------
    PostureResult
    """
    started = time.perf_counter()
    Q0 = np.asarray(joints, dtype=float)
    cfg = _Settings(target, band, rate_scale, velocity_scale, trust, max_rounds, time_cap, smoothing, regularisation,
                    slack_weight, position_margin, stall_rounds, stall_gain, spline_rates, spline_scale,
                    polish_rounds)  # fmt: skip
    win = _window_operators(np.asarray(t, dtype=float), Q0, window, arm, cfg)
    if win is None:
        c = checker.clearance(Q0, margin, spread)
        return PostureResult(Q0.copy(), bool(c.min() >= target), float(c.min()), 0.0, 0.0, 0,
                             "not optimised (needs a window of ≥ 5 uniformly spaced samples)")  # fmt: skip
    R = None if rotations is None else np.asarray(rotations, dtype=float)
    ctx = _Context(np.asarray(t, dtype=float), np.asarray(position, dtype=float), Q0, R, checker, margin, spread, arm,
                   cfg, win)  # fmt: skip
    Q = Q0.copy()
    for k in win.free:  # start on the path exactly
        Q[k] = _project(arm, Q[k], ctx.P[k], ctx.rotation(k), arm.lower, arm.upper)
    run = _Run(Q)
    for run.rounds in range(1, max_rounds + polish_rounds + 1):
        c0, grad = _clearance_rows(ctx, run.Q)
        if _stop(ctx, run, started):
            break
        Qn = _qp_round(ctx, run, c0, grad)
        if Qn is None:
            break
        run.Q, run.status = Qn, "iteration limit"
    return _result(ctx, run)


@dataclass(frozen=True)
class _Settings:
    """The keyword options of :func:`optimise_posture`."""

    target: float
    band: float
    rate_scale: float
    velocity_scale: float
    trust: float
    max_rounds: int
    time_cap: float
    smoothing: float
    regularisation: float
    slack_weight: float
    position_margin: float
    stall_rounds: int
    stall_gain: float
    spline_rates: bool
    spline_scale: float
    polish_rounds: int


@dataclass(frozen=True)
class _Window:
    """The free samples, the extended range (up to three fixed neighbours each side), the difference operators on
    it (``D`` on the extended range, ``Df`` its columns of the free samples), the rate bounds per step and the
    fixed Hessian ``H₂``."""

    free: np.ndarray
    e_lo: int
    e_hi: int
    free_cols: np.ndarray
    D: dict
    Df: dict
    rates: dict
    H2: sp.csr_matrix
    dt: float

    @property
    def n(self) -> int:
        return int(self.free.size)

    @property
    def ext(self) -> np.ndarray:
        return np.arange(self.e_lo, self.e_hi + 1)


@dataclass(frozen=True)
class _Context:
    t: np.ndarray
    P: np.ndarray
    Q0: np.ndarray
    R: np.ndarray | None
    checker: Any
    margin: np.ndarray
    spread: np.ndarray
    arm: Any
    cfg: _Settings
    win: _Window

    def rotation(self, k: int) -> np.ndarray | None:
        return None if self.R is None else self.R[k]


@dataclass
class _Run:
    """The iteration's state: the knots, the status, whether clear, the spline polish and the clearance history."""

    Q: np.ndarray
    status: str = "no rounds"
    rounds: int = 0
    clear: bool = False
    use_spline: bool = False
    polished: int = 0
    Q_clear: np.ndarray | None = None
    history: list = dataclasses.field(default_factory=list)


def _window_operators(t: np.ndarray, Q0: np.ndarray, window, arm, cfg: _Settings) -> _Window | None:
    """The free window inside the run of uniform steps around its middle, and its operators (``None``: too short)."""
    T, nq = Q0.shape
    dt_all = np.diff(t)
    dt = float(np.median(dt_all)) if T > 1 else 0.0
    lo_w, hi_w = (0, T - 1) if window is None else (max(0, int(window[0])), min(T - 1, int(window[1])))
    # the difference operators need a uniform step: keep the window (and three neighbours) inside the run of
    # uniform steps around its middle (a planned trajectory may end on one short step)
    uniform = np.abs(dt_all - dt) <= 1e-6 * max(dt, 1e-9)
    mid = (lo_w + hi_w) // 2
    run_lo, run_hi = mid, mid
    while run_lo > 0 and uniform[run_lo - 1]:
        run_lo -= 1
    while run_hi < T - 1 and uniform[run_hi]:
        run_hi += 1
    lo_w = max(lo_w, run_lo + (3 if run_lo > 0 else 0))
    hi_w = min(hi_w, run_hi - (3 if run_hi < T - 1 else 0))
    if T < 5 or hi_w - lo_w < 4:
        return None
    free = np.arange(lo_w, hi_w + 1)
    n = free.size
    e_lo, e_hi = max(0, lo_w - 3), min(T - 1, hi_w + 3)
    E = e_hi - e_lo + 1
    free_cols = np.concatenate([np.arange(nq) + nq * (k - e_lo) for k in free])
    I_nq = sp.identity(nq, format="csr")
    D = {o: sp.kron(_difference(E, o), I_nq, format="csr") for o in (1, 2, 3)}
    Df = {o: D[o][:, free_cols] for o in D}
    rates = {1: arm.velocity_limit * dt, 2: arm.acceleration_limit * dt**2, 3: arm.jerk_limit * dt**3}
    # objective ½δᵀHδ + fᵀδ (+ ρΣs); H fixed
    H2 = (Df[2].T @ Df[2]) * cfg.smoothing + cfg.regularisation * sp.identity(n * nq)
    return _Window(free, e_lo, e_hi, free_cols, D, Df, rates, H2, dt)


def _clearance_rows(ctx: _Context, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clearance beyond ``margin + target`` (n, G, O) of every shape and obstacle at the free samples, and its
    forward-difference gradient (nq, n, G, O)."""
    h = 1e-5
    free, nq, checker = ctx.win.free, Q.shape[1], ctx.checker
    Qw = Q[free]
    batch = np.concatenate([Qw[None], Qw[None] + h * np.eye(nq)[:, None, :]], axis=0).reshape(-1, nq)
    sp_b = np.tile(ctx.spread[free], (nq + 1, 1, 1))
    G = checker.capsules.radius.size
    dist = checker.tightened(batch, sp_b).reshape(nq + 1, free.size, G, -1)
    dist = dist - (ctx.margin[free] + ctx.cfg.target)[None, :, None, None]
    c0 = dist[0]  # (n, G, O)
    return c0, (dist[1:] - c0[None]) / h


def _stop(ctx: _Context, run: _Run, started: float) -> bool:
    """Whether to stop before this round's QP: clear (after the spline polish), the polish lost the clearance, the
    time cap, or stalled; starts the spline polish once clear when the spline uses too much of a limit."""
    cfg, win, checker, Q = ctx.cfg, ctx.win, ctx.checker, run.Q
    c_knots = checker.clearance(Q, ctx.margin, ctx.spread)
    near_ext = slice(win.e_lo, win.e_hi + 1)
    clear_now = (run.rounds > 1 and c_knots[win.free].min() >= 0.0
                 and checker.check_trajectory(Q[near_ext], ctx.margin[near_ext], ctx.spread[near_ext]).collision_free)
    if clear_now:
        use = check_joint_limits(ctx.t, Q, ctx.arm)
        if cfg.spline_rates and run.polished < cfg.polish_rounds and max(use.acceleration, use.jerk) > 0.82:
            # clear: polish the spline's accelerations and jerks with the clearance rows kept
            run.use_spline, run.polished, run.Q_clear = True, run.polished + 1, Q.copy()
        else:
            run.clear = True
            run.status = "clear" if not run.polished else f"clear, spline polished in {run.polished} rounds"
            return True
    elif run.use_spline and run.Q_clear is not None:  # the polish lost the clearance: the last clear knots
        run.Q, run.clear, run.status = run.Q_clear, True, "clear (spline polish abandoned)"
        return True
    if time.perf_counter() - started > cfg.time_cap:
        run.status = f"time cap {cfg.time_cap:g} s reached"
        return True
    run.history.append(float(c_knots[win.free].min()))
    h = run.history
    stalled = len(h) > cfg.stall_rounds and h[-1] < h[-1 - cfg.stall_rounds] + cfg.stall_gain
    if stalled and not run.use_spline:
        run.status = f"stalled (clearance gained < {1000 * cfg.stall_gain:g} mm in {cfg.stall_rounds} rounds)"
        return True
    return False


def _self_motion(ctx: _Context, Q: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix, int]:
    """``δ_k = δ⁰_k + B_k z_k``: ``δ⁰`` the least-squares step onto the task (flattened), ``B`` the block-diagonal
    orthonormal bases of the task Jacobians' null spaces (the self-motion) and the number of ``z`` variables; the
    task is then met to first order by construction."""
    free, nq = ctx.win.free, Q.shape[1]
    d0 = np.empty((free.size, nq))
    basis = []
    for i, k in enumerate(free):
        e, J, _, _ = ctx.arm._error(Q[k], ctx.P[k], ctx.rotation(k), 1.0)
        _, sv, Vt = np.linalg.svd(J)
        rank = int(np.sum(sv > 1e-6 * sv[0]))
        d0[i] = -np.linalg.pinv(J, rcond=1e-6) @ e
        basis.append(Vt[rank:].T)
    nz = int(np.concatenate([[0], np.cumsum([Bk.shape[1] for Bk in basis])])[-1])
    return d0.reshape(-1), sp.block_diag(basis, format="csr"), nz


def _qp_round(ctx: _Context, run: _Run, c0: np.ndarray, grad: np.ndarray) -> np.ndarray | None:
    """One sequential-QP round: the step on the self-motion and the clearance slacks, applied and projected back
    onto the tool's path; ``None`` (and ``run.status`` says why) when OSQP gives no usable step."""
    import osqp

    cfg, win, Q = ctx.cfg, ctx.win, run.Q
    d0f, Bblk, nz = _self_motion(ctx, Q)
    A, l, u, m_rows, nM = _constraints(ctx, run, c0, grad, d0f, Bblk, nz)
    # ½δᵀH₂δ + fᵀδ with δ = δ⁰ + Bz
    q_ext, q_free = Q[win.ext].reshape(-1), Q[win.free].reshape(-1)
    f = cfg.smoothing * (win.Df[2].T @ (win.D[2] @ q_ext))
    f = f + cfg.regularisation * (q_free - ctx.Q0[win.free].reshape(-1))
    Hz = Bblk.T @ win.H2 @ Bblk
    fz = Bblk.T @ (f + win.H2 @ d0f)
    Hfull = sp.block_diag([Hz, cfg.slack_weight * sp.identity(m_rows), 1e-6 * sp.identity(nM)],
                          format="csc")  # strictly convex  # fmt: skip
    q_lin = np.concatenate([fz, np.full(m_rows, cfg.slack_weight), np.zeros(nM)])
    prob = osqp.OSQP()
    prob.setup(Hfull, q_lin, A, l, u, verbose=False, polishing=False, eps_abs=1e-3, eps_rel=1e-3,
               max_iter=2000)  # fmt: skip
    res = prob.solve(raise_error=False)
    if res.x is None or res.info.status not in ("solved", "solved inaccurate", "maximum iterations reached"):
        run.status = f"OSQP: {res.info.status}"
        return None
    z_sol = np.asarray(res.x[:nz])
    delta = (d0f + Bblk @ z_sol).reshape(win.n, -1)
    if not np.all(np.isfinite(z_sol)) or not np.all(np.isfinite(delta)):
        run.status = "OSQP: non-finite step"
        return None
    Qn = Q.copy()
    Qn[win.free] = np.clip(Q[win.free] + delta, ctx.arm.lower, ctx.arm.upper)
    for k in win.free:
        Qn[k] = _project(ctx.arm, Qn[k], ctx.P[k], ctx.rotation(k), ctx.arm.lower, ctx.arm.upper)
    return Qn


def _constraints(ctx: _Context, run: _Run, c0, grad, d0f, Bblk, nz: int):
    """The QP's rows over ``x = (z, s[, M])``: the rates, positions and trust region, the linearised clearance with
    its slacks ``s ≥ 0``, and with the spline polish the spline's knot accelerations ``M``; returns
    ``(A, l, u, number of slacks, number of M variables)``."""
    cfg, win, Q, arm = ctx.cfg, ctx.win, run.Q, ctx.arm
    nq, n = Q.shape[1], win.n
    near = np.argwhere(c0 < cfg.band)  # (m, 3): sample, shape, obstacle
    m_rows = near.shape[0]
    # one slack per clearance row
    rows_c = np.repeat(np.arange(m_rows), nq)
    cols_c = (near[:, 0][:, None] * nq + np.arange(nq)[None, :]).reshape(-1)
    vals_c = grad[:, near[:, 0], near[:, 1], near[:, 2]].T.reshape(-1)
    G_c = sp.csr_matrix((vals_c, (rows_c, cols_c)), shape=(m_rows, n * nq))
    A_clear = sp.hstack([G_c @ Bblk, sp.identity(m_rows, format="csr")], format="csr")
    l_clear = -c0[near[:, 0], near[:, 1], near[:, 2]] - G_c @ d0f
    # rates of the extended trajectory: D_o (q_ext + scatter δ) within the limits (an already-broken rate may
    # not get worse)
    q_ext, q_free = Q[win.ext].reshape(-1), Q[win.free].reshape(-1)
    blocks, lows, ups = [], [], []
    for o in (1,) if run.use_spline else (1, 2, 3):
        base = win.D[o] @ q_ext + win.Df[o] @ d0f
        lim = np.tile((cfg.velocity_scale if o == 1 else cfg.rate_scale) * win.rates[o], win.D[o].shape[0] // nq)
        blocks.append(win.Df[o] @ Bblk)
        lows.append(np.minimum(-lim - base, 0.0))
        ups.append(np.maximum(lim - base, 0.0))
    # positions and the trust region in one box on δ
    lower, upper = arm.lower + cfg.position_margin, arm.upper - cfg.position_margin
    blocks.append(Bblk)
    lows.append(np.minimum(np.maximum(np.tile(lower, n) - q_free, -cfg.trust) - d0f, 0.0))
    ups.append(np.maximum(np.minimum(np.tile(upper, n) - q_free, cfg.trust) - d0f, 0.0))
    A_z = sp.vstack(blocks, format="csr")
    nM = win.ext.size * nq if run.use_spline else 0
    A = sp.vstack([sp.hstack([A_z, sp.csr_matrix((A_z.shape[0], m_rows + nM))]),
                   sp.hstack([A_clear, sp.csr_matrix((m_rows, nM))]),
                   sp.hstack([sp.csr_matrix((m_rows, nz)), sp.identity(m_rows), sp.csr_matrix((m_rows, nM))])],
                  format="csc")  # fmt: skip
    l = np.concatenate(lows + [l_clear, np.zeros(m_rows)])
    u = np.concatenate(ups + [np.full(m_rows, np.inf), np.full(m_rows, np.inf)])
    if run.use_spline:
        rows, lo, hi = _spline_rows(ctx, q_ext, d0f, Bblk, nz, m_rows)
        A, l, u = sp.vstack([A, *rows], format="csc"), np.concatenate([l, *lo]), np.concatenate([u, *hi])
    return A, l, u, m_rows, nM


def _spline_rows(ctx: _Context, q_ext, d0f, Bblk, nz: int, m_rows: int):
    """The knot accelerations M of the cubic spline through the knots (what the controller follows):
    h²(M_{i−1} + 4M_i + M_{i+1})/6 = q_{i−1} − 2q_i + q_{i+1} at the inner knots of the extended range (the spline
    is global; its coupling to knots outside decays by 0.27 per knot, and the caller's exact check and repair see
    the rest); |M| and the jerks |ΔM|/h bounded on the free knots.  The variables are M·h²/6 (radians, like the
    knots: a well-scaled QP).  Returns the row blocks and their lower and upper bounds."""
    win, arm, cfg = ctx.win, ctx.arm, ctx.cfg
    nq, n, E, dt = ctx.Q0.shape[1], win.n, win.ext.size, win.dt
    I_nq = sp.identity(nq, format="csr")
    nM = E * nq
    Tm = sp.kron(sp.diags([np.full(E - 2, 1.0), np.full(E - 2, 4.0), np.full(E - 2, 1.0)], [0, 1, 2],
                          shape=(E - 2, E)), I_nq, format="csr")  # fmt: skip
    eq_base = win.D[2] @ q_ext + win.Df[2] @ d0f
    rows_eq = sp.hstack([-(win.Df[2] @ Bblk), sp.csr_matrix((Tm.shape[0], m_rows)), Tm], format="csr")
    sel = sp.identity(nM, format="csr")[win.free_cols]
    amax_rows = np.tile(cfg.spline_scale * arm.acceleration_limit * dt**2 / 6.0, n)
    rows_acc = sp.hstack([sp.csr_matrix((n * nq, nz + m_rows)), sel], format="csr")
    seg = sp.kron(_difference(n, 1), I_nq, format="csr") @ sel
    jmax_rows = np.tile(cfg.spline_scale * arm.jerk_limit * dt**3 / 6.0, n - 1)
    rows_jerk = sp.hstack([sp.csr_matrix((seg.shape[0], nz + m_rows)), seg], format="csr")
    return [rows_eq, rows_acc, rows_jerk], [eq_base, -amax_rows, -jmax_rows], [eq_base, amax_rows, jmax_rows]


def _result(ctx: _Context, run: _Run) -> PostureResult:
    """The knots (the last clear ones when the spline polish did not finish), checked, and the tool's errors."""
    Q, clear, status, checker, win = run.Q, run.clear, run.status, ctx.checker, ctx.win
    if run.use_spline and not clear and run.Q_clear is not None:
        Q, clear, status = run.Q_clear, True, "clear (spline polish unfinished)"
    c_knots = checker.clearance(Q, ctx.margin, ctx.spread)
    if not clear:
        ext = slice(win.e_lo, win.e_hi + 1)
        clear = checker.check_trajectory(Q[ext], ctx.margin[ext], ctx.spread[ext]).collision_free
    tool_err = float(np.linalg.norm(ctx.arm.tool_positions(Q) - ctx.P, axis=1).max())
    rot_err = 0.0
    if ctx.R is not None:
        rot_err = float(np.degrees(max(np.linalg.norm(pin.log3(ctx.arm.fk(q).rotation @ Rk.T))
                                       for q, Rk in zip(Q, ctx.R))))  # fmt: skip
    return PostureResult(Q, clear, float(c_knots.min()), tool_err, rot_err, run.rounds, status)
