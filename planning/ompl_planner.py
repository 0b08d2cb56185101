"""Detours around obstacles that block the learned tube: OMPL optimising planners with a Mahalanobis cost.

When an obstacle (inflated by its chance-constraint margin) intersects the learned mean, the blocked stretch
``[i0, i1]`` of the reference is re-planned in task space (joint space is possible with a caller-supplied
validity function) from ``μ_{i0}`` to ``μ_{i1}``:

- **validity**: outside every obstacle by its margin (``clearance + z_{1−ε}·√λ_max(Σ)`` over the stretch) and
  inside the workspace box (the state-space bounds);
- **objective**: ``∫ (w_len + w_dev·δ(x)) ds`` with ``δ(x) = min_k √((x − μ_k)ᵀ(Σ_k + λI)⁻¹(x − μ_k))`` the
  Mahalanobis distance to the nearest reference sample of the stretch — a state-cost integral implemented by
  subclassing ``ob.OptimizationObjective`` and overriding both ``stateCost`` and ``motionCost`` (trapezoidal
  rule), so the detour stays close to the demonstrated behaviour;
- **planner**: RRT*-family (``InformedRRTstar``, ``RRTstar``) or ``BITstar`` (``plan``'s default: it found
  exact detours most reliably within 0.05–0.3 s in our measurements); PRM/PRM* are refused
  (they hang with a Python objective, see STACK.md);
- **work budget**: planner iterations with a stall rule (:mod:`planning.ompl_budget`), which does not end the
  search on a detour too long to fly in the stretch's time (``DetourProblem.max_travel``);
- the found path is shortened by OMPL's cost-aware simplifier (seeded), then interpolated and **re-checked**
  densely (OMPL's motion checks are discrete);
- :func:`retime_detour` maps it onto the Skill's timing of the stretch (arc-length fractions), ready for the
  MPC.

OMPL's ``solve()`` holds the GIL for its whole duration: a service must call :func:`submit_detour` with a
process pool from :func:`detour_executor` (spawn context, module-level worker); tests call
:func:`solve_detour`
directly.  Both run the same code.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from core.errors import ConfigurationError
from planning.ompl_budget import WorkBudget, reseed, set_endpoints
from planning.ompl_budget import solve as solve_with_budget
from planning.reference import Box, Sphere, obstacle_from_dict
from planning.risk import regularised_precision

__all__ = [
    "DetourProblem",
    "DetourResult",
    "PLANNERS",
    "solve_detour",
    "submit_detour",
    "detour_executor",
    "blocked_windows",
    "retime_detour",
    "deviation_to_reference",
]

PLANNERS = ("InformedRRTstar", "RRTstar", "BITstar")


@dataclass(frozen=True)
class DetourProblem:
    """Everything a worker process needs (plain arrays and dicts: picklable under spawn).

    Attributes
    ----------
    start, goal : ndarray, shape (d,)
    reference : ndarray, shape (K, d)
        Reference samples of the blocked stretch (the learned mean).
    covariance : ndarray, shape (K, d, d)
    obstacles : tuple of dict
        ``Sphere.to_dict()`` / ``Box.to_dict()`` payloads.
    margins : ndarray, shape (n_obstacles,)
        Extra distance each obstacle must be kept at (its chance-constraint margin plus clearance).
    lower, upper : ndarray, shape (d,)
        Workspace bounds (the state space).
    planning_time : float
        Wall-clock safety cap (s) of the solve; the work itself is bounded by ``budget``.
    planner : str
        One of :data:`PLANNERS`.
    length_weight, deviation_weight : float
        ``w_len`` and ``w_dev`` of the objective.
    regularisation : float
        ``λ`` in the precision ``(Σ + λI)⁻¹``.
    check_resolution : float
        Spacing (in workspace units) of the dense re-check of the returned path.
    seed : int
        OMPL's seed, set before this solve (:func:`planning.ompl_budget.reseed`): the same problem and seed give
        the same detour in any process.
    max_iterations, stall_iterations : int, int or None
        Work budget (:class:`planning.ompl_budget.WorkBudget`): planner iterations, and the early stop once an
        exact detour exists and its cost has not improved by ``stall_improvement`` for ``stall_iterations``.
    stall_improvement : float
        Relative cost decrease that counts as an improvement.
    max_travel : ndarray, shape (d,), or None
        How far the robot can travel along each axis in the stretch's time (the velocity limit times the
        duration; ``None``: no limit).  A detour whose per-axis travel ``Σ|Δx_i|`` exceeds it cannot be flown
        in that time: the stall rule does not end the search on it (:func:`planning.ompl_budget.solve`'s
        ``acceptable``); the planner searches on, for the whole iteration budget if it must, and returns its best
        path either way.  (Around a 10 m wide wall the first detour often took its far end or its top — 10–14 m
        where 4 m do — and stalled there; the optimiser then could not fly it.)
    simplify : bool
        Shorten the found path with OMPL's cost-aware simplifier (vertex reduction, then partial shortcuts; its
        random draws come from the seeded generator): the first exact detour of a search stopped by the stall
        rule often wanders (measured: 4–14 m where 4 m do), and the optimiser linearises the obstacles at it.
        The simplified path is kept only when it passes the dense re-check and costs no more.
    """

    start: np.ndarray
    goal: np.ndarray
    reference: np.ndarray
    covariance: np.ndarray
    obstacles: tuple[dict, ...]
    margins: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    planning_time: float = 0.5
    planner: str = "InformedRRTstar"
    length_weight: float = 1.0
    deviation_weight: float = 1.0
    regularisation: float = 1e-4
    check_resolution: float = 0.01
    seed: int = 0
    max_iterations: int = 20000
    stall_iterations: int | None = None
    stall_improvement: float = 0.02
    max_travel: np.ndarray | None = None
    simplify: bool = True


@dataclass(frozen=True)
class DetourResult:
    """Outcome of :func:`solve_detour`.

    Attributes
    ----------
    success : bool
        An exact solution was found and its interpolated path passed the dense re-check.
    status : str
        OMPL's planner status, or what the re-check found.
    path : ndarray, shape (n, d)
        Densely interpolated path (empty on failure).
    cost : float
        Objective value of the path (``nan`` on failure).
    length : float
    solve_time : float
        Wall-clock seconds of ``solve`` (plus set-up).
    iterations : int
        Planner iterations used (the work budget's unit).
    planner : str
    mean_deviation : float
        Mean Mahalanobis distance ``δ`` along the path.
    reasons : list of str
    """

    success: bool
    status: str
    path: np.ndarray
    cost: float
    length: float
    solve_time: float
    iterations: int
    planner: str
    mean_deviation: float
    reasons: list[str] = field(default_factory=list)
    time_capped: bool = False


def _fast_deviation(reference: np.ndarray, precision: np.ndarray):
    """``δ`` for two points at a time, with whitening factors precomputed (``P_k = L_kL_kᵀ``)."""
    chol = np.linalg.cholesky(precision)  # (K, d, d)
    # (x − μ_k)ᵀ P_k (x − μ_k) = ‖L_kᵀ(x − μ_k)‖²; stack L_kᵀ as one (K·d, d) matrix
    lt = np.swapaxes(chol, 1, 2).reshape(-1, reference.shape[1])
    offsets = np.einsum("kij,kj->ki", np.swapaxes(chol, 1, 2), reference).reshape(-1)
    K, d = reference.shape

    def dev(points: np.ndarray) -> np.ndarray:
        white = points @ lt.T - offsets  # (n, K·d)
        m2 = (white.reshape(points.shape[0], K, d) ** 2).sum(axis=2)
        return np.sqrt(m2.min(axis=1))

    return dev


def deviation_to_reference(points: np.ndarray, reference: np.ndarray, precision: np.ndarray) -> np.ndarray:
    """``δ(x) = min_k √((x − μ_k)ᵀ P_k (x − μ_k))`` for each point.

    Parameters
    ----------
    points : ndarray, shape (n, d)
    reference : ndarray, shape (K, d)
    precision : ndarray, shape (K, d, d)

    Returns
    -------
    ndarray, shape (n,)
    """
    diff = np.atleast_2d(points)[:, None, :] - reference[None, :, :]
    m2 = np.einsum("nki,kij,nkj->nk", diff, precision, diff)
    return np.sqrt(np.clip(m2.min(axis=1), 0.0, None))


def _validator(obstacles: Sequence[Sphere | Box], margins: np.ndarray, lower: np.ndarray, upper: np.ndarray):
    spheres = [
        (np.asarray(o.center), o.radius + m) for o, m in zip(obstacles, margins) if isinstance(o, Sphere)
    ]
    boxes = [(o, m) for o, m in zip(obstacles, margins) if isinstance(o, Box)]

    def valid_points(points: np.ndarray) -> np.ndarray:
        points = np.atleast_2d(points)
        ok = np.all((points >= lower - 1e-12) & (points <= upper + 1e-12), axis=1)
        for c, r in spheres:
            ok &= np.linalg.norm(points - c, axis=1) > r
        for box, m in boxes:
            ok &= box.signed_distance(points) > m
        return ok

    return valid_points


def solve_detour(problem: DetourProblem) -> DetourResult:
    """Plan a detour in-process (the worker function of :func:`submit_detour`; module-level, spawn-safe).

    Parameters
    ----------
    problem : DetourProblem

    Returns
    -------
    DetourResult
        ``success=False`` with OMPL's status when no exact, valid path was found in time.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if problem.planner not in PLANNERS:
        raise ConfigurationError(
            f"planner must be one of {PLANNERS} (PRM/PRM* hang with a Python objective), "
            f"got {problem.planner!r}"
        )
    start = np.asarray(problem.start, dtype=float)
    goal = np.asarray(problem.goal, dtype=float)
    ref = np.asarray(problem.reference, dtype=float)
    d = start.size
    lower, upper = np.asarray(problem.lower, dtype=float), np.asarray(problem.upper, dtype=float)
    if goal.shape != (d,) or ref.ndim != 2 or ref.shape[1] != d or lower.shape != (d,) or upper.shape != (d,):
        raise ConfigurationError("detour start, goal, reference and bounds must share the dimension d")
    if np.any(lower >= upper):
        raise ConfigurationError("workspace lower bounds must be below the upper bounds")
    obstacles = [obstacle_from_dict(o) for o in problem.obstacles]
    margins = np.asarray(problem.margins, dtype=float)
    precision = regularised_precision(problem.covariance, problem.regularisation)
    valid_points = _validator(obstacles, margins, lower, upper)
    # the planner keeps an extra 2·resolution so the dense re-check of the straight segments passes
    plan_valid = _validator(obstacles, margins + 2.0 * problem.check_resolution, lower, upper)
    fail_reasons = []
    if not plan_valid(start)[0]:
        fail_reasons.append("the detour start lies inside an inflated obstacle or outside the workspace")
    if not plan_valid(goal)[0]:
        fail_reasons.append("the detour goal lies inside an inflated obstacle or outside the workspace")
    if fail_reasons:
        return DetourResult(
            False,
            "invalid start or goal",
            np.zeros((0, d)),
            float("nan"),
            float("nan"),
            0.0,
            0,
            problem.planner,
            float("nan"),
            fail_reasons,
        )

    ou.setLogLevel(ou.LOG_ERROR)
    reseed(problem.seed)  # before any OMPL object of this solve is constructed
    space = ob.RealVectorStateSpace(d)
    bounds = ob.RealVectorBounds(d)
    for i in range(d):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    # per-state callbacks in plain Python floats: numpy's per-call overhead dominates at this size
    sphere_list = [
        (tuple(o.center), (o.radius + m + 2.0 * problem.check_resolution) ** 2)
        for o, m in zip(obstacles, margins)
        if isinstance(o, Sphere)
    ]
    box_list = [
        (o, m + 2.0 * problem.check_resolution) for o, m in zip(obstacles, margins) if isinstance(o, Box)
    ]
    lo_t, hi_t = tuple(lower.tolist()), tuple(upper.tolist())

    def is_valid(state) -> bool:
        x = state[0:d]
        for i in range(d):
            if x[i] < lo_t[i] or x[i] > hi_t[i]:
                return False
        for c, r2 in sphere_list:
            acc = 0.0
            for i in range(d):
                acc += (x[i] - c[i]) ** 2
            if acc <= r2:
                return False
        for box, m in box_list:
            if box.signed_distance(np.asarray(x)[None])[0] <= m:
                return False
        return True

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    extent = float(np.linalg.norm(upper - lower))
    # motion checks every ~2 % of the extent: a chord c of an inflated sphere of radius R clips it by at most
    # c²/(8R), which the 2·resolution buffer absorbs; the returned path is re-checked densely anyway
    si.setStateValidityCheckingResolution(0.02)
    w_len, w_dev = float(problem.length_weight), float(problem.deviation_weight)

    fast_dev = _fast_deviation(ref, precision)

    class MahalanobisObjective(ob.OptimizationObjective):
        """``∫ (w_len + w_dev δ(x)) ds`` (trapezoidal) — overrides both stateCost and motionCost."""

        def stateCost(self, state):  # noqa: N802 (OMPL's name)
            return ob.Cost(float(w_dev * fast_dev(np.array([state[0:d]]))[0]))

        def motionCost(self, s1, s2):  # noqa: N802 (OMPL's name)
            pts = np.array([s1[0:d], s2[0:d]])
            dev = fast_dev(pts)
            return ob.Cost(float(np.linalg.norm(pts[1] - pts[0]) * (w_len + w_dev * 0.5 * (dev[0] + dev[1]))))

    objective = MahalanobisObjective(si)
    ss.setOptimizationObjective(objective)
    planner = getattr(og, problem.planner)(si)
    if hasattr(planner, "setRange"):
        planner.setRange(max(0.1 * extent, 2 * problem.check_resolution))
    if hasattr(planner, "setGoalBias"):
        planner.setGoalBias(0.2)
    ss.setPlanner(planner)
    set_endpoints(ss, space, np.asarray(start, dtype=float)[:d], np.asarray(goal, dtype=float)[:d])
    budget = WorkBudget(
        max_iterations=int(problem.max_iterations),
        stall_iterations=problem.stall_iterations,
        stall_improvement=float(problem.stall_improvement),
        time_cap=float(problem.planning_time),
    )
    acceptable = None
    if problem.max_travel is not None:
        max_travel = np.asarray(problem.max_travel, dtype=float)

        def acceptable() -> bool:
            states = np.array([s[0:d] for s in ss.getSolutionPath().getStates()], dtype=float)
            return bool(np.all(np.abs(np.diff(states, axis=0)).sum(axis=0) <= max_travel))

    outcome = solve_with_budget(ss, planner, budget, acceptable)
    solve_time, status = outcome.solve_time, outcome.status
    status_text = str(status)
    n_states = outcome.iterations
    capped = outcome.time_capped
    if not ss.haveExactSolutionPath():
        return DetourResult(
            False,
            status_text,
            np.zeros((0, d)),
            float("nan"),
            float("nan"),
            solve_time,
            n_states,
            problem.planner,
            float("nan"),
            [
                f"OMPL found no exact detour in {n_states} iterations ({outcome.stopped_by}, {status_text}); "
                "raise planning_time, shrink the obstacles or move the goal"
            ],
            capped,
        )
    path = ss.getSolutionPath()
    dense, ok, dev, cost, length = _dense_check(path, d, problem.check_resolution, valid_points, ref, precision,
                                                w_len, w_dev)  # fmt: skip
    if problem.simplify:
        shorter = og.PathGeometric(path)
        simplifier = og.PathSimplifier(si, ss.getProblemDefinition().getGoal(), objective)
        simplifier.reduceVertices(shorter)
        simplifier.partialShortcutPath(shorter)
        candidate = _dense_check(shorter, d, problem.check_resolution, valid_points, ref, precision, w_len, w_dev)
        if np.all(candidate[1]) and (not np.all(ok) or candidate[3] <= cost):
            dense, ok, dev, cost, length = candidate
    n_dense = dense.shape[0]
    if not np.all(ok):
        bad = int(np.sum(~ok))
        return DetourResult(
            False,
            f"{status_text}; dense re-check failed at {bad} of {n_dense} points",
            dense,
            cost,
            length,
            solve_time,
            n_states,
            problem.planner,
            float(dev.mean()),
            [f"the interpolated detour clips an inflated obstacle at {bad} points"],
            capped,
        )
    return DetourResult(
        True, status_text, dense, cost, length, solve_time, n_states, problem.planner, float(dev.mean()), [],
        capped,
    )


def _dense_check(path, d: int, resolution: float, valid_points, ref: np.ndarray, precision: np.ndarray,
                 w_len: float, w_dev: float):  # fmt: skip
    """The path interpolated every ``resolution``: ``(dense, valid per point, δ per point, cost, length)``."""
    states = np.array([s[0:d] for s in path.getStates()], dtype=float)
    seg = np.linalg.norm(np.diff(states, axis=0), axis=1)
    length = float(seg.sum())
    n_dense = max(2, int(np.ceil(length / resolution)) + 1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s_query = np.linspace(0.0, length, n_dense)
    dense = np.column_stack([np.interp(s_query, cum, states[:, i]) for i in range(d)])
    ok = valid_points(dense)
    dev = deviation_to_reference(dense, ref, precision)
    cost = float(np.sum(np.diff(s_query) * (w_len + w_dev * 0.5 * (dev[1:] + dev[:-1]))))
    return dense, ok, dev, cost, length


def detour_executor(max_workers: int = 1) -> ProcessPoolExecutor:
    """A process pool with the spawn start method for :func:`submit_detour` (shut it down when done)."""
    return ProcessPoolExecutor(max_workers=max_workers, mp_context=multiprocessing.get_context("spawn"))


def submit_detour(executor: ProcessPoolExecutor, problem: DetourProblem) -> Future:
    """Run :func:`solve_detour` in a worker process; returns a ``Future[DetourResult]``.

    The calling thread stays free (OMPL holds the GIL only in the worker).
    """
    return executor.submit(solve_detour, problem)


# ----------------------------------------------------------------------------------------------------------
# where to plan, and how to time the result


def blocked_windows(
    mean: np.ndarray,
    obstacles: Sequence[Sphere | Box],
    margins: np.ndarray,
    *,
    pad: int = 3,
) -> list[tuple[int, int]]:
    """Sample windows ``[i0, i1]`` of the reference that must be re-planned.

    A sample is blocked when it lies within ``margins[j, k]`` of obstacle ``j``; runs of blocked samples
    (merged when they touch or overlap after padding) are padded by ``pad`` samples and then widened until
    both ends are clear of every obstacle by the largest margin inside the window.

    Parameters
    ----------
    mean : ndarray, shape (T, d)
    obstacles : sequence of Sphere or Box
    margins : ndarray, shape (n_obstacles, T)
        Required clearance of each obstacle at each sample.
    pad : int

    Returns
    -------
    list of (int, int)
        Inclusive index windows, in time order; ends may be 0 or T − 1 when the start or goal is blocked.
    """
    T = mean.shape[0]
    if not obstacles:
        return []
    dist = np.array([o.signed_distance(mean) for o in obstacles])  # (n, T)
    blocked_each = dist <= margins
    blocked = np.any(blocked_each, axis=0)
    if not blocked.any():
        return []
    idx = np.nonzero(blocked)[0]
    runs: list[list[int]] = []
    for i in idx:
        if runs and i <= runs[-1][1] + 2 * pad + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    def clear(k: int, m: np.ndarray) -> bool:
        return bool(np.all(dist[:, k] > m))

    # An end must be clear by the largest margin of the blocked samples its window replaces (the detour planner
    # uses that one).  The margin belongs to the blocked runs, not to the whole window: taking the maximum over the
    # growing window would let a wide envelope elsewhere (a loose start, say) inflate the obstacle until no end is
    # ever clear.  When two windows merge, the merged one must clear the larger of their margins, so widening and
    # merging repeat until nothing changes (windows only grow, so this terminates).
    pending = [[max(0, a - pad), min(T - 1, b + pad), margins[:, a : b + 1].max(axis=1)] for a, b in runs]
    while True:
        for w in pending:
            while w[0] > 0 and not clear(w[0], w[2]):
                w[0] -= 1
            while w[1] < T - 1 and not clear(w[1], w[2]):
                w[1] += 1
        merged: list[list] = []
        for w in pending:
            if merged and w[0] <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], w[1])
                merged[-1][2] = np.maximum(merged[-1][2], w[2])
            else:
                merged.append(w)
        if len(merged) == len(pending):
            break
        pending = merged
    return [(int(a), int(b)) for a, b, _ in pending]


def retime_detour(path: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Place a detour path on the reference's timing of the same stretch.

    Sample ``k`` of the stretch goes to the path point at the same arc-length *fraction* as the reference has
    covered by sample ``k`` (uniform fractions when the reference barely moves), so the phase timing of the
    Skill is kept and the speed scales with the detour's extra length.

    Parameters
    ----------
    path : ndarray, shape (n, d)
    reference : ndarray, shape (K, d)
        The stretch of the learned mean being replaced (its first/last samples are the path's ends).

    Returns
    -------
    ndarray, shape (K, d)
    """
    path = np.asarray(path, dtype=float)
    reference = np.asarray(reference, dtype=float)
    K = reference.shape[0]
    ref_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(reference, axis=0), axis=1))])
    frac = ref_cum / ref_cum[-1] if ref_cum[-1] > 1e-9 else np.linspace(0.0, 1.0, K)
    path_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    if path_cum[-1] <= 1e-12:
        return np.repeat(path[:1], K, axis=0)
    s = frac * path_cum[-1]
    return np.column_stack([np.interp(s, path_cum, path[:, i]) for i in range(path.shape[1])])


def obstacles_to_payload(obstacles: Sequence[Sphere | Box | Mapping]) -> tuple[dict, ...]:
    """Obstacles as plain dicts for :class:`DetourProblem`."""
    return tuple(o.to_dict() if isinstance(o, Sphere | Box) else dict(o) for o in obstacles)
