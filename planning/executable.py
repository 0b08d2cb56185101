"""``plan(skill, request) -> ExecutableTrajectory``: the whole planning pipeline.

1. **Reference** — :func:`planning.reference.build_reference`: the request is validated and the Skill's
   conditioned, phase-timed mean and covariance are generated.
2. **Rejections** — start or goal inside an obstacle's risk-inflated region: infeasible, nothing planned.
3. **Detours** — stretches of the mean within ``clearance + z_{1−ε}√λ_max(Σ)`` of an obstacle are re-planned
   with OMPL (Mahalanobis-to-mean objective, :mod:`planning.ompl_planner`), in worker processes when an
   executor is given, and re-timed on the Skill's timing of the stretch.
4. **Optimisation** — the covariance-weighted tracking QP (:mod:`planning.mpc`) over the whole duration on a
   grid of ``optimisation_dt``: tracks the *learned* mean, obstacle half-spaces linearised at the detour (then
   re-linearised at the solution, ``sqp_iterations`` times) and tightened by ``z_{1−ε}√(nᵀΣn)``; velocity,
   acceleration and jerk limits (scaled by ``limit_scale``) as bounds; ends at rest.
5. **Limits** — :func:`planning.limits.certify_piecewise_cubic`: the optimiser's smooth piecewise-cubic
   solution is kept on every segment Ruckig certifies (within the limits, and Ruckig's time-optimal duration
   between the segment's end states fits in its time); segments that are not certified are replaced by
   Ruckig state-to-state profiles, stretched where needed (Community Ruckig, no waypoint capacity).  Without
   limits the solution is sampled exactly.
6. **Checks** — obstacles (tightened), velocity/acceleration/jerk (jerk by finite differences), position
   bounds, reachability for ``robot="panda"`` (``robots.kinematics``), and the risk summary.

An infeasible request yields ``feasible=False`` with reasons.  When no trajectory could be produced at all
(start/goal blocked, a solver failed) the arrays are empty (``T = 0``) — a failed solve is never replaced by a
guess; when one was produced but violates something (e.g. the limits stretched it beyond the asked duration),
it is returned together with the reasons.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ConfigurationError
from planning.limits import (
    Limits,
    certify_piecewise_cubic,
    enforce_limits,
)
from planning.mpc import (
    DoubleIntegrator,
    TrackingWeights,
    TripleIntegrator,
    cartesian_tracking_problem,
    solve_trajectory,
)
from planning.ompl_planner import (
    DetourProblem,
    blocked_windows,
    obstacles_to_payload,
    retime_detour,
    solve_detour,
    submit_detour,
)
from planning.reference import Box, PlanRequest, Reference, Sphere, build_reference, validate_request
from planning.risk import envelope, risk_per_sample, z_quantile
from planning.scoring import ARM_CLEARANCE, RiskSummary, _finite, score, score_trajectory, tool_clearance

__all__ = [
    "PlanOptions",
    "RiskSummary",
    "ExecutableTrajectory",
    "plan",
    "plan_reference",
    "plot_plan",
    "score_trajectory",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanOptions:
    """Tuning of :func:`plan` (defaults are what the tests and benchmark use).

    Attributes
    ----------
    optimisation_dt : float
        Grid of the trajectory optimisation (s); the output keeps the request's ``dt``.
    solver : str
        QP solver for :func:`planning.mpc.solve_trajectory`.
    weights : TrackingWeights
    limit_scale : float
        Fraction of the limits given to the optimiser (head-room for the Ruckig stage).
    clearance : float
        Deterministic distance added to every obstacle (beyond the chance-constraint margin).
    interpolation_buffer : float
        Extra distance used only inside the optimiser, absorbing the deviation of Ruckig's segments from the
        optimiser's grid points (on top of the chord sagitta ``1.5·c²/(8R)`` between grid points); the final
        check uses ``clearance`` alone.
    envelope_k : float
        Envelope width (σ) for the inside-envelope fraction and probability (2σ by default).
    planner : str
        OMPL planner (``InformedRRTstar``, ``RRTstar``, ``BITstar``).
    deviation_weight : float
        ``w_dev`` of the OMPL objective (``w_len = 1``).
    sqp_iterations : int
        Re-linearisations of the obstacle half-spaces at the previous solution.
    executor : concurrent.futures.Executor or None
        Process pool (:func:`planning.ompl_planner.detour_executor`) for OMPL; in-process when None.
    ompl_max_iterations : int
        Work budget of each task-space detour search (planner iterations; ``request.planning_time`` is only a
        wall-clock safety cap, see :mod:`planning.ompl_budget`).
    ompl_stall_iterations : int or None
        Early stop of the detour search: once a detour exists, OMPL stops when its cost has not improved by 2 %
        for this many iterations (``None`` always uses all of ``ompl_max_iterations``).  The optimiser
        re-shapes the detour anyway, so a near-optimal path is not needed.
    workspace_margin : float
        How far beyond the reference envelope, start, goal and obstacles the OMPL workspace extends.
    duration_tolerance : float
        Relative lengthening by the limits accepted as feasible (longer: "limits too tight for the duration").
    limit_stage : {"certified", "ruckig", "optimiser"}
        How the limits are made exact.  ``"certified"`` (default): the jerk-limited (triple-integrator)
        solution is sampled exactly — piecewise cubic, smooth jerk — on every optimiser segment that Ruckig
        certifies (the piece keeps the velocity/acceleration/jerk limits and Ruckig's time-optimal duration
        between its end states does not exceed its time); only segments that are not certified are replaced
        by Ruckig profiles, stretched where the limits demand it
        (:func:`planning.limits.certify_piecewise_cubic`).  Without a jerk limit on every axis (double
        integrator) it behaves like ``"ruckig"``.  ``"ruckig"`` chains Community-Ruckig segments through the
        optimiser's states (:func:`planning.limits.enforce_limits`); its duration-synchronised profiles run the
        jerk at ±j_max inside each segment (bang-bang, stepped velocities).  ``"optimiser"`` samples the
        solution without Ruckig.  All are checked against the limits by finite differences before being
        declared feasible.
    repair_iterations : int
        With obstacles: rounds of re-solving (warm-started) after the solution, sampled exactly on the output
        grid, dips into a tightened obstacle margin between two grid points (the half-spaces only hold at the
        grid points); both points of the offending segment get the dip plus 5 mm of extra clearance.  A failed
        repair round keeps the previous solution, which the final check then reports.
    max_solver_violation : float
        Largest constraint violation of the optimiser's (first-order, tolerance 1e-5) solution that is passed
        on; the final trajectory is re-checked against the exact limits and tightened obstacle margins anyway,
        and the optimiser works with ``interpolation_buffer`` of extra clearance.
    """

    optimisation_dt: float = 0.2
    solver: str = "auto"
    weights: TrackingWeights = field(default_factory=TrackingWeights)
    limit_scale: float = 0.9
    clearance: float = 0.0
    interpolation_buffer: float = 0.01
    envelope_k: float = 2.0
    planner: str = "BITstar"
    deviation_weight: float = 1.0
    sqp_iterations: int = 1
    executor: Executor | None = None
    ompl_max_iterations: int = 20000
    ompl_stall_iterations: int | None = 300
    workspace_margin: float = 0.5
    duration_tolerance: float = 0.01
    max_solver_violation: float = 1e-3
    repair_iterations: int = 2
    limit_stage: str = "certified"


def _array(a: np.ndarray | None) -> list | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError("trajectory contains non-finite values; cannot serialise")
    return arr.tolist()


@dataclass(frozen=True)
class ExecutableTrajectory:
    """The answer to a plan request.

    Attributes
    ----------
    t : ndarray, shape (T,)
    position, velocity, acceleration : ndarray, shape (T, d)
    std : ndarray, shape (T, d)
        Learned marginal standard deviation at each sample.
    covariance : ndarray, shape (T, d, d)
    phase : ndarray of int, shape (T,)
    joints, joint_velocities : ndarray, shape (T, nq) or None
        For ``robot="panda"``.
    risk : RiskSummary or None
    feasible : bool
    reasons : list of str
        Why not feasible (empty when feasible).
    robot : str or None
    obstacles : tuple
    reference_mean : ndarray, shape (T, d)
        The learned mean on the same time base.
    detour_paths : list of ndarray (n_i, d)
        OMPL detours that were used (empty when no obstacle blocked the mean).
    diagnostics : dict
        Solver statuses and timings per stage.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    std: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    joints: np.ndarray | None
    joint_velocities: np.ndarray | None
    risk: RiskSummary | None
    feasible: bool
    reasons: list[str]
    robot: str | None
    obstacles: tuple
    reference_mean: np.ndarray
    detour_paths: list[np.ndarray] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: lists of floats, no NaN (non-finite scalars become ``None``)."""
        diag = {}
        for k, v in self.diagnostics.items():
            if isinstance(v, float | int | np.floating | np.integer):
                diag[k] = _finite(v) if not isinstance(v, bool) else bool(v)
            elif isinstance(v, str | bool) or v is None:
                diag[k] = v
            else:
                diag[k] = str(v)
        return {
            "t": _array(self.t),
            "position": _array(self.position),
            "velocity": _array(self.velocity),
            "acceleration": _array(self.acceleration),
            "std": _array(self.std),
            "covariance": _array(self.covariance),
            "phase": [int(p) for p in self.phase],
            "joints": _array(self.joints),
            "joint_velocities": _array(self.joint_velocities),
            "risk": None if self.risk is None else self.risk.to_dict(),
            "feasible": bool(self.feasible),
            "reasons": list(self.reasons),
            "robot": self.robot,
            "obstacles": [o.to_dict() for o in self.obstacles],
            "reference_mean": _array(self.reference_mean),
            "detour_paths": [_array(p) for p in self.detour_paths],
            "diagnostics": diag,
        }


def _rejected(
    ref: Reference, request: PlanRequest, reasons: list[str], diagnostics: dict
) -> ExecutableTrajectory:
    d = ref.n_dims
    empty = np.zeros((0, d))
    return ExecutableTrajectory(
        t=np.zeros(0),
        position=empty,
        velocity=empty,
        acceleration=empty,
        std=empty,
        covariance=np.zeros((0, d, d)),
        phase=np.zeros(0, dtype=int),
        joints=None,
        joint_velocities=None,
        risk=None,
        feasible=False,
        reasons=reasons,
        robot=request.robot,
        obstacles=tuple(request.obstacles),
        reference_mean=empty,
        diagnostics=diagnostics,
    )


def _interp(tq: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    flat = values.reshape(values.shape[0], -1)
    out = np.column_stack([np.interp(tq, t, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape((tq.size,) + values.shape[1:])


def _sample_solution(result, t_opt: np.ndarray, t_query: np.ndarray, d: int, order: int):
    """Exact positions, velocities and accelerations of the optimiser's piecewise-polynomial solution."""
    N = t_opt.size - 1
    k = np.clip(np.searchsorted(t_opt, t_query, side="right") - 1, 0, N - 1)
    tau = (t_query - t_opt[k])[:, None]
    u = result.u[k]
    p0, v0 = result.x[k, :d], result.x[k, d : 2 * d]
    if order == 3:
        a0 = result.x[k, 2 * d :]
        position = p0 + v0 * tau + 0.5 * a0 * tau**2 + u * tau**3 / 6.0
        velocity = v0 + a0 * tau + 0.5 * u * tau**2
        acceleration = a0 + u * tau
    else:
        position = p0 + v0 * tau + 0.5 * u * tau**2
        velocity = v0 + u * tau
        acceleration = u.copy()
        acceleration[-1] = 0.0
    return position, velocity, acceleration, k


#: margin (m) beyond the measured dip by which a repair round pushes the two grid points of a segment out
REPAIR_MARGIN = 0.005


def _dip_between_knots(result, t_opt, ref, eps, obstacles, clearance: float, order: int) -> np.ndarray | None:
    """Extra clearance per obstacle and grid point where the sampled solution violates a tightened margin.

    Returns ``None`` when the solution, sampled on the reference grid, keeps every chance constraint (with
    1e-4 m to spare); otherwise an array (n_obstacles, N + 1) with, at both grid points of every offending
    segment, the largest violation inside it plus :data:`REPAIR_MARGIN`.
    """
    d = ref.n_dims
    pos, _, _, seg = _sample_solution(result, t_opt, ref.t, d, order)
    need = np.zeros((len(obstacles), t_opt.size))
    for j, ob in enumerate(obstacles):
        n, off, _ = ob.halfspaces(pos, ref.covariance, eps, clearance=clearance)
        short = off + 1e-4 - np.einsum("ij,ij->i", n, pos)
        for i in np.nonzero(short > 0)[0]:
            k = seg[i]
            need[j, k] = max(need[j, k], short[i] + REPAIR_MARGIN)
            need[j, k + 1] = max(need[j, k + 1], short[i] + REPAIR_MARGIN)
    return need if np.any(need > 0) else None


def _isotropic_margin(covariance: np.ndarray, eps: np.ndarray, clearance: float) -> np.ndarray:
    """``clearance + z_{1−ε}·√λ_max(Σ_k)`` per sample — the direction-free (largest) tightening."""
    lam = np.linalg.eigvalsh(covariance)[:, -1]
    return clearance + np.asarray(z_quantile(eps)) * np.sqrt(np.clip(lam, 0.0, None))


def plan(skill, request: PlanRequest, *, options: PlanOptions | None = None) -> ExecutableTrajectory:
    """Plan an executable trajectory from a learned Skill.

    Parameters
    ----------
    skill : core.skill.Skill
    request : PlanRequest
    options : PlanOptions, optional

    Returns
    -------
    ExecutableTrajectory

    Raises
    ------
    ConfigurationError
        The request is malformed (wrong dimensions, non-finite numbers, via-points out of range, ...).
    InfeasibleRequestError
        The Skill cannot be conditioned as asked.
    """
    t0 = time.perf_counter()
    ref = build_reference(skill, request)
    return plan_reference(ref, request, options=options, _t_reference=time.perf_counter() - t0)


def plan_reference(
    ref: Reference, request: PlanRequest, *, options: PlanOptions | None = None, _t_reference: float = 0.0
) -> ExecutableTrajectory:
    """:func:`plan` from an already generated :class:`Reference` (e.g. synthetic arrays).

    ``request.start``/``goal``/``via_points`` are ignored here (they shaped the reference); everything else
    (limits, obstacles, risk, robot, planning time) applies.
    """
    opt = PlanOptions() if options is None else options
    validate_request(
        PlanRequest(
            limits=request.limits,
            obstacles=request.obstacles,
            risk=request.risk,
            robot=request.robot,
            planning_time=request.planning_time,
            duration_scale=request.duration_scale,
            seed=request.seed,
        ),
        ref.n_dims,
    )
    if opt.limit_stage not in ("certified", "ruckig", "optimiser"):
        raise ConfigurationError(
            f"PlanOptions.limit_stage must be 'certified', 'ruckig' or 'optimiser', got {opt.limit_stage!r}"
        )
    if not (opt.optimisation_dt > 0 and opt.limit_scale > 0 and opt.limit_scale <= 1 and opt.clearance >= 0):
        raise ConfigurationError(
            "PlanOptions: optimisation_dt > 0, 0 < limit_scale <= 1, clearance >= 0 required"
        )
    timings: dict[str, Any] = {"time_reference": _t_reference}
    clearance = tool_clearance(request, opt.clearance)  # the Panda's tool point keeps the hand's reach too
    d, T = ref.n_dims, ref.t.size
    obstacles: list[Sphere | Box] = list(request.obstacles)
    eps = risk_per_sample(request.risk, ref.phase, T)
    limits = request.limits
    reasons: list[str] = []

    # -- 2. rejections: start or goal blocked
    iso = _isotropic_margin(ref.covariance, eps, clearance)
    for j, ob in enumerate(obstacles):
        for name, k in (("start", 0), ("goal", T - 1)):
            dist = float(ob.signed_distance(ref.mean[k][None])[0])
            if dist <= iso[k]:
                where = "inside" if dist < 0 else f"within the {iso[k]:.3g} safety margin of"
                reasons.append(
                    f"the {name} {np.round(ref.mean[k], 4).tolist()} lies {where} obstacle {j}; "
                    f"move the {name} or the obstacle, or raise the risk level"
                )
    if limits is not None:
        lo, hi = limits.position_bounds(d)
        for name, k in (("start", 0), ("goal", T - 1)):
            if np.any(ref.mean[k] < lo) or np.any(ref.mean[k] > hi):
                reasons.append(f"the {name} lies outside the position limits")
    if reasons:
        return _rejected(ref, request, reasons, {**timings, "stage": "rejected"})

    # -- optimisation grid (uniform, covering the whole duration)
    duration = float(ref.t[-1] - ref.t[0])
    N = max(2, int(np.ceil(duration / opt.optimisation_dt - 1e-9)))
    dt_opt = duration / N
    t_opt = ref.t[0] + dt_opt * np.arange(N + 1)
    mean_o = _interp(t_opt, ref.t, ref.mean)
    vel_o = _interp(t_opt, ref.t, ref.velocity)
    cov_o = _interp(t_opt, ref.t, ref.covariance)
    phase_o = ref.phase[np.clip(np.searchsorted(ref.t, t_opt - 1e-9), 0, T - 1)]
    eps_o = risk_per_sample(request.risk, phase_o, N + 1)
    iso_o = _isotropic_margin(cov_o, eps_o, clearance)

    # -- 3. detours
    lin = mean_o.copy()
    detours: list[np.ndarray] = []
    t1 = time.perf_counter()
    if obstacles:
        env = envelope(ref.mean, ref.covariance, 0.9973)
        lo = np.minimum(env.lower.min(axis=0), np.min([o.bounds()[0] for o in obstacles], axis=0))
        hi = np.maximum(env.upper.max(axis=0), np.max([o.bounds()[1] for o in obstacles], axis=0))
        lo, hi = lo - opt.workspace_margin, hi + opt.workspace_margin
        if limits is not None:
            plo, phi = limits.position_bounds(d)
            lo, hi = np.maximum(lo, plo), np.minimum(hi, phi)
        resolution = max(1e-3, 0.002 * float(np.linalg.norm(hi - lo)))
        # windows whose ends are clear by the planner's own buffer (2·resolution, see solve_detour)
        margins = np.tile(iso_o + 3.0 * resolution, (len(obstacles), 1))
        windows = blocked_windows(mean_o, obstacles, margins, pad=1)
        if windows:
            # The detour keeps the clearance of the samples it replaces that are actually near an obstacle (the
            # same margin blocked_windows cleared the window's ends by), not the widest envelope in the window.
            dist_o = np.array([o.signed_distance(mean_o) for o in obstacles])
            near = np.any(dist_o <= margins, axis=0)
            problems = []
            for a, b in windows:
                window_margin = float(iso_o[a : b + 1][near[a : b + 1]].max())
                # a window that ends at the start or the goal cannot widen: the (time-free) detour then keeps
                # what that end allows with the planner's own 2·resolution buffer — the end's own margin is
                # smaller there — and the time-aware optimisation and the final check enforce every sample's
                # own tightened margin (the detour is only where the optimisation is linearised)
                fixed = [k for k in (a, b) if k in (0, N)]
                if fixed:
                    window_margin = min(window_margin, float(dist_o[:, fixed].min()) - 2.0 * resolution - 1e-6)
                problems.append(
                    DetourProblem(
                        start=mean_o[a],
                        goal=mean_o[b],
                        reference=mean_o[a : b + 1],
                        covariance=cov_o[a : b + 1],
                        obstacles=obstacles_to_payload(obstacles),
                        margins=np.full(len(obstacles), window_margin),
                        lower=lo,
                        upper=hi,
                        planning_time=float(request.planning_time) / len(windows),
                        planner=opt.planner,
                        deviation_weight=opt.deviation_weight,
                        regularisation=opt.weights.regularisation,
                        check_resolution=resolution,
                        seed=request.seed + 7919 * len(problems),
                        max_iterations=opt.ompl_max_iterations,
                        stall_iterations=opt.ompl_stall_iterations,
                    )
                )
            if opt.executor is not None:
                results = [f.result() for f in [submit_detour(opt.executor, p) for p in problems]]
            else:
                results = [solve_detour(p) for p in problems]
            timings["time_ompl"] = time.perf_counter() - t1
            timings["ompl_status"] = "; ".join(r.status for r in results)
            timings["ompl_iterations"] = int(sum(r.iterations for r in results))
            timings["ompl_time_capped"] = bool(any(r.time_capped for r in results))
            for (a, b), res in zip(windows, results):
                if not res.success:
                    reasons.extend(res.reasons or [f"OMPL failed: {res.status}"])
                    continue
                detours.append(res.path)
                lin[a : b + 1] = retime_detour(res.path, mean_o[a : b + 1])
            if reasons:
                return _rejected(ref, request, reasons, {**timings, "stage": "ompl"})

    # -- 4. trajectory optimisation
    t2 = time.perf_counter()
    plo = phi = None
    if limits is not None and (limits.position_lower is not None or limits.position_upper is not None):
        lo_b, hi_b = limits.position_bounds(d)
        std_o = np.sqrt(np.clip(np.diagonal(cov_o, axis1=1, axis2=2), 0.0, None))
        z = np.asarray(z_quantile(eps_o))[:, None]
        plo, phi = lo_b + z * std_o, hi_b - z * std_o  # Eq. tighten_linear with a = ±e_i
        if np.any(plo > phi):
            return _rejected(
                ref,
                request,
                ["the tightened position limits leave no room; widen them or raise the risk level"],
                {**timings, "stage": "rejected"},
            )
    jerk_limited = limits is not None and np.all(np.isfinite(limits.arrays(d)[2]))
    order = 3 if jerk_limited else 2
    model = TripleIntegrator(d) if jerk_limited else DoubleIntegrator(d)
    x0 = np.concatenate([mean_o[0], np.zeros((order - 1) * d)])
    result = None
    n_linearisations = max(1, opt.sqp_iterations + (1 if obstacles else 0))
    extra = np.zeros((len(obstacles), N + 1))  # clearance added where the sampled solution dipped in
    solves = repairs = 0
    last_good = None
    try_qrqp = True
    while True:
        halfspaces = None
        if obstacles:
            # constraints hold at the grid points only: a chord c between two points outside a sphere of
            # radius R dips c²/(8R) towards it, so each stage gets that much extra clearance (chords of the
            # current guess)
            step = np.linalg.norm(np.diff(lin, axis=0), axis=1)
            chord = np.maximum(np.concatenate([[0.0], step]), np.concatenate([step, [0.0]]))
            G, h = [], []
            for ob in obstacles:
                size = ob.radius if isinstance(ob, Sphere) else min(ob.half_extents)
                sag = chord**2 / (8.0 * size)
                n, off, _ = ob.halfspaces(
                    lin, cov_o, eps_o, clearance=clearance + opt.interpolation_buffer + 1.5 * sag
                )
                # the buffers never make the linearisation point itself infeasible (it satisfies the chance
                # constraint: OMPL's detour, then the previous solution); the final check has the last word
                _, exact, _ = ob.halfspaces(lin, cov_o, eps_o, clearance=clearance)
                off = np.maximum(exact, np.minimum(off, np.einsum("ij,ij->i", n, lin) - 1e-9))
                off = off + extra[len(G)]
                G.append(n)
                h.append(off)
            halfspaces = (np.array(G), np.array(h))
        problem = cartesian_tracking_problem(
            x0,
            mean_o,
            cov_o,
            dt_opt,
            velocity=vel_o,
            limits=limits,
            limit_scale=opt.limit_scale,
            halfspaces=halfspaces,
            position_lower=plo,
            position_upper=phi,
            weights=opt.weights,
            terminal_velocity_zero=True,
            order=order,
            terminal_position=mean_o[-1],
        )
        warm = None if result is None else (result.x, result.u)
        duals = None if result is None else result.duals
        result = solve_trajectory(
            model, problem, dt_opt, solver=opt.solver, warm_start=warm, warm_duals=duals, try_qrqp=try_qrqp
        )
        try_qrqp = try_qrqp and result.solver != "osqp"  # qrqp failed once: OSQP for the rest of this plan
        solves += 1
        if not result.success and last_good is not None:
            # a repair round failed: keep the last solved trajectory (the final check reports its violation)
            result = last_good
            break
        if not result.success or not obstacles:
            break
        lin = result.x[:, :d]
        if solves < n_linearisations:
            continue
        # the half-spaces hold at the grid points only: sample the solution exactly on the output grid and,
        # where it dips into a tightened obstacle margin between two grid points, push both points out
        need = _dip_between_knots(result, t_opt, ref, eps, obstacles, clearance, order)
        if need is None or repairs >= opt.repair_iterations:
            break
        last_good = result
        extra += need
        repairs += 1
    timings["optimisation_solves"] = solves
    timings["optimisation_repairs"] = repairs
    timings["time_optimisation"] = time.perf_counter() - t2
    timings["mpc_status"] = result.status
    timings["mpc_cost"] = result.cost
    timings["mpc_max_violation"] = result.max_violation
    if not result.success:
        return _rejected(
            ref,
            request,
            [
                f"trajectory optimisation failed ({result.solver}: {result.status}); the "
                "limits may be too tight for the duration — raise them or increase "
                "duration_scale"
            ],
            {**timings, "stage": "optimisation"},
        )
    if result.max_violation > opt.max_solver_violation:
        return _rejected(
            ref,
            request,
            [
                f"the optimiser's solution violates its constraints by "
                f"{result.max_violation:.2e}; the problem is ill-posed (check limits)"
            ],
            {**timings, "stage": "optimisation"},
        )

    # -- 5. limits
    t3 = time.perf_counter()
    pos_o = result.x[:, :d].copy()
    pos_o[-1] = mean_o[-1]
    vel_opt = result.x[:, d : 2 * d]
    acc_opt = result.x[:, 2 * d :] if order == 3 else np.vstack([result.u, np.zeros((1, d))])
    if limits is not None and opt.limit_stage == "certified" and order == 3:
        # knots re-integrated from the start with the solver's jerks, so consecutive pieces join exactly (the
        # solver meets the dynamics only to its tolerance, ~1e-5), and the goal at rest exactly: the last piece,
        # which then no longer joins it, is replaced by a (tiny) Ruckig correction
        A_d, B_d = model.matrices(dt_opt)
        x_sim = np.empty_like(result.x)
        x_sim[0] = x0
        for k in range(N):
            x_sim[k + 1] = A_d @ x_sim[k] + B_d @ result.u[k]
        x_sim[-1] = np.concatenate([mean_o[-1], np.zeros(2 * d)])
        ct = certify_piecewise_cubic(
            t_opt, x_sim[:, :d], x_sim[:, d : 2 * d], x_sim[:, 2 * d :], result.u, limits, dt=ref.dt
        )
        timings["knot_drift"] = float(np.abs(x_sim[:-1, :d] - result.x[:-1, :d]).max())
        timings["time_limits"] = time.perf_counter() - t3
        timings["limits_status"] = ct.status
        timings["certified_segments"] = int(ct.certified.sum())
        timings["replaced_segments"] = int((~ct.certified).sum())
        if not ct.success:
            return _rejected(ref, request, ct.reasons, {**timings, "stage": "limits"})
        t_out, position, velocity, acceleration = ct.t, ct.position, ct.velocity, ct.acceleration
        timings["stretch"] = ct.duration / ct.nominal_duration - 1.0
        if ct.duration > ct.nominal_duration * (1.0 + opt.duration_tolerance):
            reasons.append(
                f"the limits are too tight for the duration: the trajectory needs {ct.duration:.3f} s "
                f"instead of {ct.nominal_duration:.3f} s; raise the limits or increase duration_scale"
            )
    elif limits is not None and opt.limit_stage in ("ruckig", "certified"):
        lt = enforce_limits(t_opt, pos_o, vel_opt, acc_opt, limits, stride=1, dt=ref.dt, end_at_rest=True)
        timings["time_limits"] = time.perf_counter() - t3
        timings["limits_status"] = lt.status
        if not lt.success:
            return _rejected(ref, request, lt.reasons, {**timings, "stage": "limits"})
        t_out, position, velocity, acceleration = lt.t, lt.position, lt.velocity, lt.acceleration
        timings["stretch"] = lt.duration / lt.nominal_duration - 1.0
        if lt.duration > lt.nominal_duration * (1.0 + opt.duration_tolerance):
            reasons.append(
                f"the limits are too tight for the duration: the trajectory needs {lt.duration:.3f} s "
                f"instead of {lt.nominal_duration:.3f} s; raise the limits or increase duration_scale"
            )
    else:
        # exact sampling of the optimiser's piecewise-polynomial solution (constant input per step)
        t_out = ref.t.copy()
        position, velocity, acceleration, _ = _sample_solution(result, t_opt, t_out, d, order)
        timings["time_limits"] = time.perf_counter() - t3
        timings["limits_status"] = (
            "exact sampling of the optimiser's solution"
            if limits is not None
            else "no limits: exact sampling"
        )

    # -- 6. checks and risk
    t4 = time.perf_counter()
    scored = score(ref, request, t_out, position, velocity, acceleration, clearance=opt.clearance,
                   envelope_k=opt.envelope_k)  # fmt: skip
    risk, cov, ref_mean = scored.risk, scored.covariance, scored.reference_mean
    phase, eps_out = scored.phase, scored.eps
    std = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    reasons.extend(scored.reasons)

    joints = joint_velocities = None
    if request.robot == "panda":
        from robots.kinematics import ArmKinematics

        arm = ArmKinematics.panda()
        jt = arm.cartesian_to_joint(t_out, position)
        joints, joint_velocities = jt.q, jt.velocity
        if not jt.success:
            reasons.extend(jt.reasons())
        if obstacles:  # the whole arm, not only the tool point (planning.arm_planning)
            from planning.arm_planning import refine_arm_trajectory

            arm_plan = refine_arm_trajectory(
                t_out, position, joints, obstacles, clearance=opt.clearance + ARM_CLEARANCE, risk=eps_out,
                reference_mean=ref_mean, covariance=cov, velocity=velocity, acceleration=acceleration,
                planning_time=request.planning_time, planner=opt.planner, deviation_weight=opt.deviation_weight,
                seed=request.seed,
            )  # fmt: skip
            timings.update(arm_plan.diagnostics)
            reasons.extend(arm_plan.reasons)
            joints, joint_velocities = arm_plan.joints, arm_plan.joint_velocities
            if arm_plan.changed:  # the tool follows fk(joints) in the detour windows: re-score it
                position, velocity, acceleration = arm_plan.position, arm_plan.velocity, arm_plan.acceleration
                rescored = score(ref, request, t_out, position, velocity, acceleration, clearance=opt.clearance,
                                 envelope_k=opt.envelope_k)  # fmt: skip
                risk = rescored.risk
                reasons.extend(f"after the joint-space change: {r}" for r in rescored.reasons)
    timings["time_checks"] = time.perf_counter() - t4
    timings["time_total"] = sum(v for k, v in timings.items() if k.startswith("time_") and k != "time_total")
    timings["stage"] = "done"
    timings["n_detours"] = len(detours)
    return ExecutableTrajectory(
        t=t_out,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        std=std,
        covariance=cov,
        phase=phase,
        joints=joints,
        joint_velocities=joint_velocities,
        risk=risk,
        feasible=not reasons,
        reasons=reasons,
        robot=request.robot,
        obstacles=tuple(obstacles),
        reference_mean=ref_mean,
        detour_paths=detours,
        diagnostics=timings,
    )


def plot_plan(
    trajectory: ExecutableTrajectory,
    *,
    limits: Limits | None = None,
    path: str | None = None,
    axes: Sequence[int] = (0, 1),
):
    """Figure of a plan: top view with the 2σ envelope, obstacles and detours; positions and speed over time.

    Parameters
    ----------
    trajectory : ExecutableTrajectory
    limits : Limits, optional
        Drawn on the speed panel.
    path : str, optional
        Save the figure there (PNG).
    axes : (int, int)
        Position axes of the top view.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    tr = trajectory
    fig, (ax0, ax1, ax2) = plt.subplots(1, 3, figsize=(15, 4.5))
    i, j = axes
    k = tr.risk.envelope_k if tr.risk is not None else 2.0
    if tr.t.size:
        for sgn in (-1, 1):
            ax0.plot(
                tr.reference_mean[:, i] + sgn * k * tr.std[:, i],
                tr.reference_mean[:, j] + sgn * k * tr.std[:, j],
                color="0.7",
                lw=0.8,
            )
        ax0.plot(tr.reference_mean[:, i], tr.reference_mean[:, j], "--", color="0.4", label="learned mean")
        ax0.plot(tr.position[:, i], tr.position[:, j], color="C0", lw=2, label="executable")
    for p in tr.detour_paths:
        ax0.plot(p[:, i], p[:, j], ":", color="C2", label="OMPL detour")
    for ob in tr.obstacles:
        if isinstance(ob, Sphere):
            ax0.add_patch(Circle((ob.center[i], ob.center[j]), ob.radius, color="C3", alpha=0.4))
        else:
            ax0.add_patch(
                Rectangle(
                    (ob.center[i] - ob.half_extents[i], ob.center[j] - ob.half_extents[j]),
                    2 * ob.half_extents[i],
                    2 * ob.half_extents[j],
                    color="C3",
                    alpha=0.4,
                )
            )
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.set_title(f"top view (feasible={tr.feasible})")
    ax0.legend(loc="best", fontsize=8)
    for a in range(tr.position.shape[1]):
        ax1.fill_between(
            tr.t,
            tr.reference_mean[:, a] - k * tr.std[:, a],
            tr.reference_mean[:, a] + k * tr.std[:, a],
            color=f"C{a}",
            alpha=0.15,
        )
        ax1.plot(tr.t, tr.position[:, a], color=f"C{a}", label=f"axis {a}")
    ax1.set_xlabel("t (s)")
    ax1.set_title(f"positions and {k:g}σ envelope")
    ax1.legend(fontsize=8)
    for a in range(tr.velocity.shape[1]):
        ax2.plot(tr.t, tr.velocity[:, a], color=f"C{a}", label=f"v{a}")
    if limits is not None and tr.t.size:
        vmax = limits.arrays(tr.velocity.shape[1])[0]
        for a, v in enumerate(vmax):
            if np.isfinite(v):
                ax2.axhline(v, color=f"C{a}", ls=":", lw=0.8)
                ax2.axhline(-v, color=f"C{a}", ls=":", lw=0.8)
    ax2.set_xlabel("t (s)")
    ax2.set_title("velocity and limits")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
