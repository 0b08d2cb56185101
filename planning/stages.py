"""The stages of :func:`planning.plan`, each a small function of one typed :class:`PlanState` that it returns enriched.

``plan()`` reads top to bottom as :data:`STAGES`::

    reject blocked ends ─▶ optimisation grid ─▶ detours (OMPL) ─▶ optimise (CasADi/OSQP QP, tightened)
      ─▶ limits (Ruckig certify) ─▶ orientation (the skill's, on the output) ─▶ check + score (planning.scoring)
      ─▶ arm (whole-arm check, null space, joints on the full pose, joint limits in continuous time)

A stage that finds the request infeasible calls :meth:`PlanState.reject` (reasons, the stage's name) and the
pipeline stops there; a produced trajectory that violates something carries on with the reasons attached.
What each stage computes and why is documented on the stage; the options it reads are the fields of
:class:`planning.executable.PlanOptions` named in its docstring.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.limits import certify_piecewise_cubic, enforce_limits
from planning.mpc import (
    DoubleIntegrator,
    MPCResult,
    TripleIntegrator,
    cartesian_tracking_problem,
    solve_trajectory,
)
from planning.ompl_budget import DETOUR_TIME_CAP, iterations_for
from planning.ompl_planner import (
    DetourProblem,
    blocked_windows,
    obstacles_to_payload,
    retime_detour,
    solve_detour,
    submit_detour,
)
from planning.reference import GROUND_TOLERANCE, PlanRequest, Reference, Sphere, ground_floor
from planning.risk import envelope, risk_per_sample, z_quantile
from planning.scoring import ARM_CLEARANCE, Score, score, tool_clearance

__all__ = ["Grid", "Sampled", "PlanState", "STAGES", "run_stages"]

#: margin (m) beyond the measured dip by which a repair round pushes the two grid points of a segment out
REPAIR_MARGIN = 0.005

#: height (m) above a UAV's ground that the optimiser keeps at its interior grid points (never above the learned
#: mean there): absorbs the QP's tolerance (~3e-4 m) and the segments the limits stage replaces by Ruckig
#: profiles, so a plan pressed onto the ground (under an obstacle) does not end 0.1 mm below it in the final check
GROUND_BUFFER = 0.005


@dataclass(frozen=True)
class Grid:
    """The optimisation grid: ``N`` uniform steps of ``dt`` covering the reference, and the reference on it."""

    t: np.ndarray
    dt: float
    N: int
    mean: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    phase: np.ndarray
    eps: np.ndarray
    iso: np.ndarray


@dataclass(frozen=True)
class Sampled:
    """A trajectory on the output time base."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclass
class PlanState:
    """Everything the stages pass along: the request, then what each stage adds.

    Attributes
    ----------
    ref, request, options
        The reference, the request, the :class:`planning.executable.PlanOptions`.
    clearance : float
        Deterministic clearance of the planned point (:func:`planning.scoring.tool_clearance`).
    eps : ndarray, shape (T,)
        Risk per reference sample.
    timings : dict
        Diagnostics (statuses, timings) collected by the stages.
    reasons : list of str
    rejected : bool
        A stage found the request infeasible; the pipeline stops.
    grid, linearisation, detours, solution, order, output, orientations, angular_velocity, scored, joints,
    joint_velocities
        Added by the stages, in that order (orientations (T, 4) and angular velocity (T, 3) on the output's
        samples for a skill with orientation).
    """

    ref: Reference
    request: PlanRequest
    options: Any
    clearance: float
    eps: np.ndarray
    timings: dict[str, Any]
    reasons: list[str] = field(default_factory=list)
    rejected: bool = False
    grid: Grid | None = None
    linearisation: np.ndarray | None = None
    detours: list[np.ndarray] = field(default_factory=list)
    solution: MPCResult | None = None
    order: int = 2
    output: Sampled | None = None
    scored: Score | None = None
    joints: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    orientations: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    checks_started: float = 0.0

    @classmethod
    def start(cls, ref: Reference, request: PlanRequest, options: Any, t_reference: float) -> PlanState:
        return cls(
            ref=ref,
            request=request,
            options=options,
            clearance=tool_clearance(request, options.clearance),  # the Panda's tool point keeps the hand's reach
            eps=risk_per_sample(request.risk, ref.phase, ref.t.size),
            timings={"time_reference": t_reference},
        )

    def reject(self, reasons: list[str], stage: str) -> PlanState:
        self.reasons.extend(reasons)
        self.rejected = True
        self.timings["stage"] = stage
        return self


def _interp(tq: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    flat = values.reshape(values.shape[0], -1)
    out = np.column_stack([np.interp(tq, t, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape((tq.size,) + values.shape[1:])


def _isotropic_margin(covariance: np.ndarray, eps: np.ndarray, clearance: float) -> np.ndarray:
    """``clearance + z_{1−ε}·√λ_max(Σ_k)`` per sample — the direction-free (largest) tightening."""
    lam = np.linalg.eigvalsh(covariance)[:, -1]
    return clearance + np.asarray(z_quantile(eps)) * np.sqrt(np.clip(lam, 0.0, None))


# ---------------------------------------------------------------------------------------------------- stages


def reject_blocked_ends(state: PlanState) -> PlanState:
    """Start or goal inside an obstacle's risk-inflated region (``clearance + z√λ_max(Σ)``) or outside the
    position limits: infeasible, nothing planned."""
    ref, request, d, T = state.ref, state.request, state.ref.n_dims, state.ref.t.size
    iso = _isotropic_margin(ref.covariance, state.eps, state.clearance)
    reasons = []
    for j, ob in enumerate(request.obstacles):
        for name, k in (("start", 0), ("goal", T - 1)):
            dist = float(ob.signed_distance(ref.mean[k][None])[0])
            if dist <= iso[k]:
                where = "inside" if dist < 0 else f"within the {iso[k]:.3g} safety margin of"
                reasons.append(
                    f"the {name} {np.round(ref.mean[k], 4).tolist()} lies {where} obstacle {j}; "
                    f"move the {name} or the obstacle, or raise the risk level"
                )
    if request.limits is not None:
        lo, hi = request.limits.position_bounds(d)
        for name, k in (("start", 0), ("goal", T - 1)):
            if np.any(ref.mean[k] < lo) or np.any(ref.mean[k] > hi):
                reasons.append(f"the {name} lies outside the position limits")
    ground = request.ground_height(d)
    if ground is not None:
        for name, k in (("start", 0), ("goal", T - 1)):
            if ref.mean[k][2] < ground - GROUND_TOLERANCE:
                reasons.append(f"the {name} lies {ground - ref.mean[k][2]:.3g} m below the ground (z = {ground:g} m); "
                               f"move the {name} up or lower PlanRequest.ground")  # fmt: skip
    return state.reject(reasons, "rejected") if reasons else state


def optimisation_grid(state: PlanState) -> PlanState:
    """The reference on a uniform grid of ``options.optimisation_dt`` covering the whole duration."""
    ref, T = state.ref, state.ref.t.size
    duration = float(ref.t[-1] - ref.t[0])
    N = max(2, int(np.ceil(duration / state.options.optimisation_dt - 1e-9)))
    dt = duration / N
    t = ref.t[0] + dt * np.arange(N + 1)
    cov = _interp(t, ref.t, ref.covariance)
    phase = ref.phase[np.clip(np.searchsorted(ref.t, t - 1e-9), 0, T - 1)]
    eps = risk_per_sample(state.request.risk, phase, N + 1)
    state.grid = Grid(
        t=t, dt=dt, N=N, mean=_interp(t, ref.t, ref.mean), velocity=_interp(t, ref.t, ref.velocity),
        covariance=cov, phase=phase, eps=eps, iso=_isotropic_margin(cov, eps, state.clearance),
    )  # fmt: skip
    state.linearisation = state.grid.mean.copy()
    return state


def _workspace(state: PlanState) -> tuple[np.ndarray, np.ndarray]:
    """OMPL's state space: the 3σ envelope, the obstacles, ``options.workspace_margin`` around, position limits."""
    ref, obstacles, margin = state.ref, state.request.obstacles, state.options.workspace_margin
    env = envelope(ref.mean, ref.covariance, 0.9973)
    lo = np.minimum(env.lower.min(axis=0), np.min([o.bounds()[0] for o in obstacles], axis=0)) - margin
    hi = np.maximum(env.upper.max(axis=0), np.max([o.bounds()[1] for o in obstacles], axis=0)) + margin
    if state.request.limits is not None:
        plo, phi = state.request.limits.position_bounds(ref.n_dims)
        lo, hi = np.maximum(lo, plo), np.minimum(hi, phi)
    floor = ground_floor(state.request.ground_height(ref.n_dims), ref.mean)
    if floor is not None:  # the detours search above the ground
        lo[2] = max(lo[2], floor)
    return lo, hi


def _detour_box(state: PlanState, a: int, b: int, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The state space of the detour of window ``[a, b]``: the workspace ``lo, hi`` (:func:`_workspace`) cut to
    the position limits and the ground as the optimiser has them (:func:`_tightened_position_bounds`: limits
    tightened by ``z_{1−ε}σ``, the ground untightened), the tightest over the window; always keeping both ends.

    The optimiser's obstacle half-spaces are linearised at the detour; a detour below the tightened bound (in
    the ``z_{1−ε}σ`` strip above a lower limit) gave a half-space and a bound that contradicted each other, and
    the QP was infeasible although passing under the obstacle was possible.
    """
    plo, phi = _tightened_position_bounds(state)
    if plo is None or phi is None:
        return lo, hi
    g = state.grid
    assert g is not None
    lo, hi = np.maximum(lo, plo[a : b + 1].max(axis=0)), np.minimum(hi, phi[a : b + 1].min(axis=0))
    return np.minimum(lo, np.minimum(g.mean[a], g.mean[b])), np.maximum(hi, np.maximum(g.mean[a], g.mean[b]))


def _max_travel(state: PlanState, a: int, b: int) -> np.ndarray | None:
    """Per-axis travel the velocity limit allows in window ``[a, b]``'s time, ``v_i·(t_b − t_a)`` (None without
    a finite velocity limit): longer detours are not accepted as stalled (``DetourProblem.max_travel``)."""
    g, limits = state.grid, state.request.limits
    assert g is not None
    if limits is None:
        return None
    v_max = limits.arrays(state.ref.n_dims)[0]
    return v_max * float(g.t[b] - g.t[a]) if np.all(np.isfinite(v_max)) else None


def _detour_bounds_text(state: PlanState, a: int, b: int, problem: DetourProblem) -> str:
    """Where the failed detour of window ``[a, b]`` was searched: what bounded it, in words."""
    g, request = state.grid, state.request
    assert g is not None
    kept = [f"the obstacles' clearance ({float(np.max(problem.margins)):.3g} m)"]
    floor = ground_floor(request.ground_height(state.ref.n_dims), g.mean)
    if floor is not None:
        kept.append(f"the ground (z ≥ {floor:g} m; PlanRequest.ground)")
    if request.limits is not None and (request.limits.position_lower is not None
                                       or request.limits.position_upper is not None):  # fmt: skip
        kept.append("the position limits (tightened by z_{1−ε}σ)")
    return (f"the detour of t = {g.t[a]:.2f}–{g.t[b]:.2f} s was searched keeping {', '.join(kept)}; "
            "there may be no way around that keeps all of them")  # fmt: skip


def plan_detours(state: PlanState) -> PlanState:
    """Stretches of the mean within the tightened margin of an obstacle, re-planned with OMPL and re-timed.

    Options: ``planner``, ``deviation_weight``, ``weights.regularisation``, ``ompl_max_iterations``,
    ``ompl_stall_iterations``, ``workspace_margin``, ``executor``; seeds from ``request.seed``.  The windows
    share ``request.planning_time`` as planner iterations (:func:`planning.ompl_budget.iterations_for`, at most
    ``ompl_max_iterations`` each); each search's wall-clock safety cap is
    :data:`planning.ompl_budget.DETOUR_TIME_CAP` (``ompl_time_capped`` when hit).
    """
    g, request, opt, obstacles = state.grid, state.request, state.options, list(state.request.obstacles)
    assert g is not None and state.linearisation is not None  # optimisation_grid ran
    if not obstacles:
        return state
    t1 = time.perf_counter()
    lo, hi = _workspace(state)
    resolution = max(1e-3, 0.002 * float(np.linalg.norm(hi - lo)))
    # windows whose ends are clear by the planner's own buffer (2·resolution, see solve_detour)
    margins = np.tile(g.iso + 3.0 * resolution, (len(obstacles), 1))
    windows = blocked_windows(g.mean, obstacles, margins, pad=1)
    if not windows:
        return state
    # The detour keeps the clearance of the samples it replaces that are actually near an obstacle (the same
    # margin blocked_windows cleared the window's ends by), not the widest envelope in the window.
    dist = np.array([o.signed_distance(g.mean) for o in obstacles])
    near = np.any(dist <= margins, axis=0)
    # the windows share request.planning_time as work, not as wall-clock time: the same budget in any process at
    # any load (the cap of each search, DETOUR_TIME_CAP, lies far above it and is reported when hit)
    iterations = iterations_for(request.planning_time, len(windows), opt.ompl_max_iterations)
    problems = []
    for a, b in windows:
        window_margin = float(g.iso[a : b + 1][near[a : b + 1]].max())
        # a window that ends at the start or the goal cannot widen: the (time-free) detour then keeps what that
        # end allows with the planner's own 2·resolution buffer — the end's own margin is smaller there — and the
        # time-aware optimisation and the final check enforce every sample's own tightened margin
        fixed = [k for k in (a, b) if k in (0, g.N)]
        if fixed:
            window_margin = min(window_margin, float(dist[:, fixed].min()) - 2.0 * resolution - 1e-6)
        w_lo, w_hi = _detour_box(state, a, b, lo, hi)
        problems.append(DetourProblem(
            start=g.mean[a], goal=g.mean[b], reference=g.mean[a : b + 1], covariance=g.covariance[a : b + 1],
            obstacles=obstacles_to_payload(obstacles), margins=np.full(len(obstacles), window_margin),
            lower=w_lo, upper=w_hi, planning_time=DETOUR_TIME_CAP, planner=opt.planner,
            deviation_weight=opt.deviation_weight, regularisation=opt.weights.regularisation,
            check_resolution=resolution, seed=request.seed + 7919 * len(problems), max_iterations=iterations,
            stall_iterations=opt.ompl_stall_iterations,
            max_travel=_max_travel(state, a, b),
        ))  # fmt: skip
    if opt.executor is not None:
        results = [f.result() for f in [submit_detour(opt.executor, p) for p in problems]]
    else:
        results = [solve_detour(p) for p in problems]
    state.timings["time_ompl"] = time.perf_counter() - t1
    state.timings["ompl_status"] = "; ".join(r.status for r in results)
    state.timings["ompl_iterations"] = int(sum(r.iterations for r in results))
    state.timings["ompl_iteration_budget"] = iterations  # of each window's search
    state.timings["ompl_time_capped"] = bool(any(r.time_capped for r in results))
    reasons = []
    for (a, b), res, pb in zip(windows, results, problems):
        if not res.success:
            reasons.extend(res.reasons or [f"OMPL failed: {res.status}"])
            reasons.append(_detour_bounds_text(state, a, b, pb))
            continue
        state.detours.append(res.path)
        state.linearisation[a : b + 1] = retime_detour(res.path, g.mean[a : b + 1])
    return state.reject(reasons, "ompl") if reasons else state


def _tightened_position_bounds(state: PlanState) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Position limits tightened by ``z_{1−ε}σ`` per axis (Eq. tighten_linear with ``a = ±e_i``), and the ground
    (``PlanRequest.ground``, untightened, :data:`GROUND_BUFFER` above it between the ends) on z for a UAV;
    ``None`` without either."""
    limits, g, d = state.request.limits, state.grid, state.ref.n_dims
    assert g is not None
    ground = ground_floor(state.request.ground_height(d), g.mean)
    has_limits = limits is not None and (limits.position_lower is not None or limits.position_upper is not None)
    if not has_limits and ground is None:
        return None, None
    lo_b, hi_b = limits.position_bounds(d) if has_limits and limits is not None else (np.full(d, -np.inf),) * 2
    if not has_limits:
        hi_b = np.full(d, np.inf)
    std = np.sqrt(np.clip(np.diagonal(g.covariance, axis1=1, axis2=2), 0.0, None))
    z = np.asarray(z_quantile(g.eps))[:, None]
    lo, hi = lo_b + z * std, hi_b - z * std
    if ground is not None:
        floor = np.full(g.t.size, ground)
        # inside the optimiser only, and never above the learned mean (a dwell on the ground stays on it)
        floor[1:-1] = np.maximum(ground, np.minimum(ground + GROUND_BUFFER, g.mean[1:-1, 2]))
        lo[:, 2] = np.maximum(lo[:, 2], floor)
    return lo, hi


def _obstacle_halfspaces(
    state: PlanState,
    lin: np.ndarray,
    extra: np.ndarray,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    chord_buffer: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Half-spaces of every obstacle linearised at ``lin``, tightened by ``z√(nᵀΣn)``, the clearance, the
    ``options.interpolation_buffer`` and (``chord_buffer``) the chord sagitta; never excluding ``lin`` moved
    into the optimiser's position bounds ``lower``/``upper`` (N + 1, d) — the point the optimiser can actually
    take.  (Keeping ``lin`` itself feasible was not enough: a linearisation point under the bound — on the
    ground where a repair round raised it, or a detour in the ``z_{1−ε}σ`` strip above a lower position limit —
    gave a half-space and a bound that excluded each other, and the QP was infeasible.)"""
    g, opt, clearance = state.grid, state.options, state.clearance
    assert g is not None
    # constraints hold at the grid points only: a chord c between two points outside a sphere of radius R dips
    # c²/(8R) towards it, so each stage gets that much extra clearance (chords of the current guess)
    step = np.linalg.norm(np.diff(lin, axis=0), axis=1)
    chord = np.maximum(np.concatenate([[0.0], step]), np.concatenate([step, [0.0]]))
    reachable = lin if lower is None or upper is None else np.clip(lin, lower, upper)
    G, h = [], []
    for j, ob in enumerate(state.request.obstacles):
        size = ob.radius if isinstance(ob, Sphere) else min(ob.half_extents)
        sag = chord**2 / (8.0 * size) if chord_buffer else 0.0 * chord
        n, off, _ = ob.halfspaces(lin, g.covariance, g.eps, clearance=clearance + opt.interpolation_buffer + 1.5 * sag)
        # the buffers never make the linearisation point itself infeasible (it satisfies the chance constraint:
        # OMPL's detour, then the previous solution); the final check has the last word
        _, exact, _ = ob.halfspaces(lin, g.covariance, g.eps, clearance=clearance)
        off = np.maximum(exact, np.minimum(off, np.einsum("ij,ij->i", n, reachable) - 1e-9))
        G.append(n)
        h.append(off + extra[j])
    return np.array(G), np.array(h)


def _sample_solution(result: MPCResult, t_opt: np.ndarray, t_query: np.ndarray, d: int, order: int):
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


def _dip_between_knots(state: PlanState, result: MPCResult) -> np.ndarray | None:
    """Extra clearance per obstacle and grid point where the sampled solution violates a tightened margin.

    ``None`` when the solution, sampled on the reference grid, keeps every chance constraint (with 1e-4 m to
    spare); otherwise (n_obstacles, N + 1) with, at both grid points of every offending segment, the largest
    violation inside it plus :data:`REPAIR_MARGIN`.
    """
    ref, g = state.ref, state.grid
    assert g is not None
    pos, _, _, seg = _sample_solution(result, g.t, ref.t, ref.n_dims, state.order)
    need = np.zeros((len(state.request.obstacles), g.t.size))
    for j, ob in enumerate(state.request.obstacles):
        n, off, _ = ob.halfspaces(pos, ref.covariance, state.eps, clearance=state.clearance)
        short = off + 1e-4 - np.einsum("ij,ij->i", n, pos)
        for i in np.nonzero(short > 0)[0]:
            k = seg[i]
            need[j, k] = max(need[j, k], short[i] + REPAIR_MARGIN)
            need[j, k + 1] = max(need[j, k + 1], short[i] + REPAIR_MARGIN)
    return need if np.any(need > 0) else None


def _ground_dip(state: PlanState, result: MPCResult, plo: np.ndarray | None) -> np.ndarray | None:
    """Raise of the ground bound per grid point where the exact solution dips below the floor between knots.

    ``None`` without a ground or when every reference-grid sample of the solution keeps it; otherwise (N + 1,)
    with the largest dip of each offending segment plus 1 mm at its two grid points (never at the start or the
    goal, which are the request's)."""
    ref, g = state.ref, state.grid
    assert g is not None
    floor = ground_floor(state.request.ground_height(ref.n_dims), g.mean)
    if floor is None or plo is None:
        return None
    pos, _, _, seg = _sample_solution(result, g.t, ref.t, ref.n_dims, state.order)
    short = floor - pos[:, 2]
    need = np.zeros(g.t.size)
    for i in np.nonzero(short > 1e-9)[0]:
        k = seg[i]
        need[k] = max(need[k], short[i] + 1e-3)
        need[k + 1] = max(need[k + 1], short[i] + 1e-3)
    need[0] = need[-1] = 0.0
    return need if np.any(need > 0) else None


def optimise(state: PlanState) -> PlanState:
    """The covariance-weighted tracking QP over the whole duration (:mod:`planning.mpc`).

    Tracks the *learned* mean; obstacle half-spaces linearised at the detour, re-linearised at the solution
    ``options.sqp_iterations`` times, then up to ``options.repair_iterations`` repair rounds where the exact
    solution dips into a margin (or below a UAV's ground, :func:`_ground_dip`) between grid points; limits
    scaled by ``options.limit_scale``; ends at rest.  A solve that fails with the chord-sagitta buffer is
    retried once without it, with two more repair rounds (``optimisation_chord_buffer`` in the diagnostics).
    Warm starts (primal and dual) come only from this plan's previous solve; qrqp is abandoned for the rest of
    the plan once it failed.  Options: ``solver``, ``weights``, ``limit_scale``, ``max_solver_violation``.
    """
    g, request, opt, d = state.grid, state.request, state.options, state.ref.n_dims
    assert g is not None and state.linearisation is not None
    t2 = time.perf_counter()
    obstacles, limits = list(request.obstacles), request.limits
    plo, phi = _tightened_position_bounds(state)
    if plo is not None and phi is not None and np.any(plo > phi):
        return state.reject(["the tightened position limits leave no room; widen them or raise the risk level"],
                            "rejected")  # fmt: skip
    jerk_limited = limits is not None and bool(np.all(np.isfinite(limits.arrays(d)[2])))
    state.order = order = 3 if jerk_limited else 2
    model = TripleIntegrator(d) if jerk_limited else DoubleIntegrator(d)
    x0 = np.concatenate([g.mean[0], np.zeros((order - 1) * d)])
    lin = state.linearisation
    result: MPCResult | None = None
    last_good: MPCResult | None = None
    n_linearisations = max(1, opt.sqp_iterations + (1 if obstacles else 0))
    extra = np.zeros((len(obstacles), g.N + 1))  # clearance added where the sampled solution dipped in
    solves = solved = repairs = 0
    try_qrqp = chord_buffer = True
    previous: MPCResult | None = None  # the last solved trajectory: this plan's only warm start
    while True:
        halfspaces = _obstacle_halfspaces(state, lin, extra, plo, phi, chord_buffer) if obstacles else None
        problem = cartesian_tracking_problem(
            x0, g.mean, g.covariance, g.dt, velocity=g.velocity, limits=limits, limit_scale=opt.limit_scale,
            halfspaces=halfspaces, position_lower=plo, position_upper=phi, weights=opt.weights,
            terminal_velocity_zero=True, order=order, terminal_position=g.mean[-1],
        )  # fmt: skip
        warm = None if previous is None else (previous.x, previous.u)
        duals = None if previous is None else previous.duals
        result = solve_trajectory(model, problem, g.dt, solver=opt.solver, warm_start=warm, warm_duals=duals,
                                  try_qrqp=try_qrqp)  # fmt: skip
        try_qrqp = try_qrqp and result.solver != "osqp"  # qrqp failed once: OSQP for the rest of this plan
        solves += 1
        if not result.success and obstacles and chord_buffer:
            # The chord buffer is a heuristic head start on the repair rounds: with a linearisation that moves
            # fast (a detour re-timed onto the grid: 0.8 m steps beside a box) it reached 0.6 m and, capped at
            # the linearisation point, pinned the plan to the detour's timing — infeasible under the limits.
            # Retry once without it; the repair rounds (two more of them) and the final check still hold every
            # margin.
            chord_buffer = False
            continue
        if not result.success and last_good is not None:
            result = last_good  # a repair round failed: keep the last solved trajectory (the check reports it)
            break
        if not result.success:
            break
        previous, solved = result, solved + 1
        if obstacles:
            lin = result.x[:, :d]
            if solved < n_linearisations:
                continue
        need = _dip_between_knots(state, result) if obstacles else None
        ground_need = _ground_dip(state, result, plo)
        if (need is None and ground_need is None) or repairs >= opt.repair_iterations + (0 if chord_buffer else 2):
            break
        last_good = result
        if need is not None:
            extra += need
        if ground_need is not None and plo is not None:
            plo = plo.copy()
            plo[:, 2] += ground_need
        repairs += 1
    timings = state.timings
    timings.update(optimisation_solves=solves, optimisation_repairs=repairs, optimisation_chord_buffer=chord_buffer,
                   time_optimisation=time.perf_counter() - t2, mpc_status=result.status, mpc_cost=result.cost,
                   mpc_max_violation=result.max_violation)  # fmt: skip
    state.solution = result
    if not result.success:
        binding = ["the limits (they may be too tight for the duration: raise them or increase duration_scale)"]
        if obstacles:
            binding.append("the obstacles' clearance")
        ground = ground_floor(request.ground_height(d), g.mean)
        if ground is not None:
            binding.append(f"the ground (z ≥ {ground:g} m; PlanRequest.ground)")
        return state.reject([f"trajectory optimisation failed ({result.solver}: {result.status}); no trajectory of "
                             f"this duration keeps {', '.join(binding)}"], "optimisation")  # fmt: skip
    if result.max_violation > opt.max_solver_violation:
        return state.reject([f"the optimiser's solution violates its constraints by {result.max_violation:.2e}; "
                             "the problem is ill-posed (check limits)"], "optimisation")  # fmt: skip
    return state


def _too_slow(state: PlanState, duration: float, nominal: float) -> None:
    state.timings["stretch"] = duration / nominal - 1.0
    if duration > nominal * (1.0 + state.options.duration_tolerance):
        state.reasons.append(
            f"the limits are too tight for the duration: the trajectory needs {duration:.3f} s "
            f"instead of {nominal:.3f} s; raise the limits or increase duration_scale"
        )


def apply_limits(state: PlanState) -> PlanState:
    """Velocity/acceleration/jerk limits made exact (``options.limit_stage``, see PlanOptions).

    ``"certified"`` with a jerk limit: the optimiser's piecewise cubic (knots re-integrated from the start with
    the solver's jerks, goal at rest exactly) is kept on every segment Ruckig certifies, the others replaced by
    Ruckig profiles; ``"ruckig"`` (or no jerk limit): chained Community-Ruckig segments through the optimiser's
    states; ``"optimiser"`` or no limits: exact sampling of the solution.
    """
    g, ref, opt, result, d = state.grid, state.ref, state.options, state.solution, state.ref.n_dims
    assert g is not None and result is not None
    limits, timings = state.request.limits, state.timings
    t3 = time.perf_counter()
    if limits is not None and opt.limit_stage == "certified" and state.order == 3:
        A_d, B_d = TripleIntegrator(d).matrices(g.dt)
        x_sim = np.empty_like(result.x)
        x_sim[0] = np.concatenate([g.mean[0], np.zeros(2 * d)])
        for k in range(g.N):
            x_sim[k + 1] = A_d @ x_sim[k] + B_d @ result.u[k]
        x_sim[-1] = np.concatenate([g.mean[-1], np.zeros(2 * d)])
        ct = certify_piecewise_cubic(g.t, x_sim[:, :d], x_sim[:, d : 2 * d], x_sim[:, 2 * d :], result.u, limits,
                                     dt=ref.dt)  # fmt: skip
        timings.update(knot_drift=float(np.abs(x_sim[:-1, :d] - result.x[:-1, :d]).max()),
                       time_limits=time.perf_counter() - t3, limits_status=ct.status,
                       certified_segments=int(ct.certified.sum()), replaced_segments=int((~ct.certified).sum()))
        if not ct.success:
            return state.reject(ct.reasons, "limits")
        state.output = Sampled(ct.t, ct.position, ct.velocity, ct.acceleration)
        _too_slow(state, ct.duration, ct.nominal_duration)
    elif limits is not None and opt.limit_stage in ("ruckig", "certified"):
        pos_o = result.x[:, :d].copy()
        pos_o[-1] = g.mean[-1]
        acc_opt = result.x[:, 2 * d :] if state.order == 3 else np.vstack([result.u, np.zeros((1, d))])
        lt = enforce_limits(g.t, pos_o, result.x[:, d : 2 * d], acc_opt, limits, stride=1, dt=ref.dt,
                            end_at_rest=True)  # fmt: skip
        timings.update(time_limits=time.perf_counter() - t3, limits_status=lt.status)
        if not lt.success:
            return state.reject(lt.reasons, "limits")
        state.output = Sampled(lt.t, lt.position, lt.velocity, lt.acceleration)
        _too_slow(state, lt.duration, lt.nominal_duration)
    else:
        t_out = ref.t.copy()
        position, velocity, acceleration, _ = _sample_solution(result, g.t, t_out, d, state.order)
        state.output = Sampled(t_out, position, velocity, acceleration)
        timings.update(time_limits=time.perf_counter() - t3, limits_status=(
            "exact sampling of the optimiser's solution" if limits is not None else "no limits: exact sampling"))
    return state


def orient(state: PlanState) -> PlanState:
    """The skill's (goal-conditioned) orientation on the output's samples and ``request.orientation_limits``
    checked on it (:mod:`planning.orientation`); nothing for a skill without orientation."""
    out, ref = state.output, state.ref
    assert out is not None
    if ref.orientations is None:
        if state.request.goal_orientation is not None:
            return state.reject(["goal_orientation needs a skill learned with orientations"], "rejected")
        return state
    from planning.orientation import orientation_limit_violations, orientation_on

    state.orientations, state.angular_velocity = orientation_on(out.t, ref.t, ref.orientations)
    state.reasons.extend(orientation_limit_violations(out.t, state.angular_velocity, state.request.orientation_limits))
    return state


def check_and_score(state: PlanState) -> PlanState:
    """:func:`planning.scoring.score` — the one scoring function, also behind ``/risk`` (``options.envelope_k``)."""
    out = state.output
    assert out is not None
    state.checks_started = time.perf_counter()
    state.scored = score(state.ref, state.request, out.t, out.position, out.velocity, out.acceleration,
                         clearance=state.options.clearance, envelope_k=state.options.envelope_k)  # fmt: skip
    state.reasons.extend(state.scored.reasons)
    return state


def arm(state: PlanState) -> PlanState:
    """``robot="panda"``: joints by IK; with obstacles the whole arm is checked and, where it collides, moved
    in the null space or around the obstacle in joint space (:func:`planning.arm.refine_arm_trajectory`);
    in every case the joint limits are made to hold on the spline the joint controller follows
    (:mod:`planning.joint_limits`: the knots repaired, or the plan infeasible); a changed tool path is scored
    again with the same function, whose reasons replace those of the path it left.  The arm's stages are bounded
    by work (QP rounds, planner and solver iterations) with their own wall-clock safety caps far above normal use
    (:data:`planning.arm.problem.SEARCH_TIME_CAP`, ``POSTURE_TIME_CAP``, :data:`planning.joint_limits.REPAIR_TIME_CAP`;
    ``arm_time_capped`` in the diagnostics when one was hit), not by ``request.planning_time``: the plan does
    not depend on the machine's load."""
    if state.request.robot != "panda":
        return state
    from planning.arm import refine_arm_trajectory
    from planning.joint_limits import JOINT_LIMIT_SCALE, JOINT_VELOCITY_SCALE, repair_joint_limits
    from robots.joint_spline import JointSpline
    from robots.kinematics import ArmKinematics

    out, scored, request, opt = state.output, state.scored, state.request, state.options
    assert out is not None and scored is not None
    # the reasons check_and_score gave the tool path just before: replaced below if the arm changes that path
    first_scored = len(state.reasons) - len(scored.reasons)
    assert state.reasons[first_scored:] == scored.reasons
    kin = ArmKinematics.panda()
    R = None
    if state.orientations is not None:  # the full pose: position and orientation tasks
        from scipy.spatial.transform import Rotation

        R = Rotation.from_quat(state.orientations).as_matrix()
    jt = kin.cartesian_to_joint(out.t, out.position, rotations=R)
    if not jt.success:
        # the IK's own joint-rate violations are not reasons: both branches below check the joint limits on the
        # joints the arm keeps (repaired, or the plan infeasible), which may no longer be these (a detour)
        state.reasons.extend(jt.reasons(rates=False))
    if request.obstacles:
        arm_plan = refine_arm_trajectory(  # the arm's own clearance: not the tool retries' widening
            out.t, out.position, jt.q, list(request.obstacles), clearance=opt.whole_arm_clearance + ARM_CLEARANCE,
            risk=scored.eps, reference_mean=scored.reference_mean, covariance=scored.covariance,
            velocity=out.velocity, acceleration=out.acceleration, planner=opt.planner,
            deviation_weight=opt.deviation_weight, seed=request.seed, tool_limits=request.limits, rotations=R,
            orientation_tolerance=float(np.radians(request.orientation_tolerance)),
        )  # fmt: skip
        state.timings.update(arm_plan.diagnostics)
        state.reasons.extend(arm_plan.reasons)
        state.joints, state.joint_velocities = arm_plan.joints, arm_plan.joint_velocities
        changed, P, V, A = arm_plan.changed, arm_plan.position, arm_plan.velocity, arm_plan.acceleration
    else:
        started = time.perf_counter()
        fix = repair_joint_limits(out.t, jt.q, out.position, kin, rotations=R)
        state.timings["time_arm_joint_limits"] = time.perf_counter() - started
        state.timings["arm_joint_limit_use_before"] = max(fix.before.velocity, fix.before.acceleration,
                                                          fix.before.jerk)  # fmt: skip
        state.timings["arm_joint_limit_use"] = max(fix.after.velocity, fix.after.acceleration, fix.after.jerk)
        state.timings["arm_joint_limit_repair"] = fix.status
        state.timings["arm_time_capped"] = fix.time_capped
        if not fix.success:
            broken = fix.before.reasons(JOINT_LIMIT_SCALE, velocity_scale=JOINT_VELOCITY_SCALE)
            state.reasons.extend(f"{r}; increase duration_scale" for r in broken)
        state.joints = fix.joints
        state.joint_velocities = JointSpline(out.t, fix.joints).knot_velocities()
        state.timings["arm_joint_limit_tool_shift_mm"] = 1000.0 * fix.tool_error
        # the tool stays the planned one (the repaired joints keep it within 0.5 mm)
        changed, P, V, A = False, out.position, out.velocity, out.acceleration
    if R is not None:  # the tool's orientation as the joints put it, against the planned one
        from planning.orientation import angle_between_deg

        err = angle_between_deg(np.array([kin.fk(q).rotation for q in state.joints]), R)
        k = int(np.argmax(err))
        state.timings["arm_orientation_error_deg"] = float(err[k])
        state.timings["arm_goal_orientation_error_deg"] = float(err[-1])
        if err[k] > request.orientation_tolerance:
            state.reasons.append(
                f"the arm turns the tool {err[k]:.1f}° away from the planned orientation at t = {out.t[k]:.2f} s "
                f"(tolerance {request.orientation_tolerance:g}°)"
            )
    if changed:  # the tool follows fk(joints) where the arm changed: score it again, instead of the path it left
        state.output = Sampled(out.t, P, V, A)
        rescored = score(state.ref, request, out.t, P, V, A, clearance=opt.clearance, envelope_k=opt.envelope_k)
        state.scored = rescored
        del state.reasons[first_scored : first_scored + len(scored.reasons)]
        state.reasons.extend(f"after the joint-space change: {r}" for r in rescored.reasons)
    return state


#: plan()'s stages, in order
STAGES: tuple[Callable[[PlanState], PlanState], ...] = (
    reject_blocked_ends,
    optimisation_grid,
    plan_detours,
    optimise,
    apply_limits,
    orient,
    check_and_score,
    arm,
)


def run_stages(state: PlanState) -> PlanState:
    """Run :data:`STAGES` on ``state`` until one rejects the request."""
    for stage in STAGES:
        state = stage(state)
        if state.rejected:
            break
    return state
