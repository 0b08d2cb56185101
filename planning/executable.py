"""``plan(skill, request) -> ExecutableTrajectory``: the request, the options, the answer — and the pipeline.

:func:`plan` builds the reference (:func:`planning.reference.build_reference`: the request validated, the
Skill's conditioned, phase-timed mean and covariance) and runs the stages of :mod:`planning.stages` on one
:class:`planning.stages.PlanState`, top to bottom, once:

1. **reject blocked ends** — start or goal inside an obstacle's risk-inflated region: infeasible, nothing planned;
2. **optimisation grid** — the reference on a uniform grid of ``optimisation_dt``;
3. **detours** — stretches of the mean within ``clearance + z_{1−ε}√λ_max(Σ)`` of an obstacle re-planned with
   OMPL (Mahalanobis-to-mean objective, seeded per request, iteration budgets) and re-timed;
4. **optimise** — the covariance-weighted tracking QP (:mod:`planning.mpc`): tracks the *learned* mean,
   obstacle half-spaces linearised at the detour and tightened by ``z_{1−ε}√(nᵀΣn)``, limits as bounds;
5. **limits** — Ruckig certifies the optimiser's piecewise cubic segment by segment (Community Ruckig);
6. **check + score** — :func:`planning.scoring.score`, the one scoring function (also behind ``/risk``);
7. **arm** — ``robot="panda"``: joints, whole-arm check, null-space posture or joint-space detour.

An infeasible request yields ``feasible=False`` with reasons.  When no trajectory could be produced at all
(start/goal blocked, a solver failed) the arrays are empty (``T = 0``) — a failed solve is never replaced by a
guess; when one was produced but violates something (e.g. the limits stretched it beyond the asked duration),
it is returned together with the reasons.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ConfigurationError
from planning.limits import Limits
from planning.mpc import TrackingWeights
from planning.reference import PlannableSkill, PlanRequest, Reference, Sphere, build_reference, validate_request
from planning.scoring import RiskSummary, _finite, score_trajectory
from planning.stages import PlanState, run_stages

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
    arm_clearance_retries : tuple of float
        ``robot="panda"``: when the whole-arm stage finds no collision-free way (the tool path is clear but the
        links are not), the plan is made again with the tool this much farther from the obstacles (m, added to
        ``clearance``), in turn; the diagnostics say which (``arm_clearance_retry``).  The arm's own margin
        stays that of the first attempt (``arm_clearance``): widening it too made the fixed base link or a link
        far from the tool collide with the margin where the learned covariance is wide (the hammer's sphere at
        21 % of the path; the pose-held demo request with the sphere 4 cm below the path).
    arm_clearance : float or None
        Deterministic clearance (m) of the whole arm beyond its chance margin, on top of
        :data:`planning.scoring.ARM_CLEARANCE`; ``None``: ``clearance``.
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
        Largest work budget of one task-space detour search (planner iterations); the budget itself comes from
        ``request.planning_time`` (:func:`planning.ompl_budget.iterations_for`: 10 000 iterations per second,
        shared by the blocked windows, at most this many each).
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
        repair round keeps the previous solution, which the final check then reports.  Default 4: on the hammer
        skill's Panda sphere benchmark two rounds left the tool 0.3–0.5 mm inside its margin at 16–17 % of the
        path, where the third round clears it.
    max_solver_violation : float
        Largest constraint violation of the optimiser's (first-order, tolerance 1e-5) solution that is passed
        on; the final trajectory is re-checked against the exact limits and tightened obstacle margins anyway,
        and the optimiser works with ``interpolation_buffer`` of extra clearance.
    """

    optimisation_dt: float = 0.2
    solver: str = "auto"
    arm_clearance_retries: tuple[float, ...] = (0.02, 0.04)
    arm_clearance: float | None = None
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
    repair_iterations: int = 4
    limit_stage: str = "certified"

    @property
    def whole_arm_clearance(self) -> float:
        """The deterministic clearance (m) of the whole arm: ``arm_clearance``, or ``clearance`` when that is None."""
        return self.clearance if self.arm_clearance is None else self.arm_clearance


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
    orientations : ndarray, shape (T, 4) or None
        Tool orientation ``[x, y, z, w]`` per sample (skills learned with orientations; goal-conditioned by
        ``PlanRequest.goal_orientation``).  Not in :meth:`to_dict`: the service adds the orientation fields
        itself (``service.compute.orientation_along``).
    angular_velocity : ndarray, shape (T, 3) or None
        World-frame, rad/s.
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
    orientations: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None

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


def plan(skill: PlannableSkill, request: PlanRequest, *, options: PlanOptions | None = None) -> ExecutableTrajectory:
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
            ground=request.ground,
            goal_orientation=request.goal_orientation,
            orientation_limits=request.orientation_limits,
            orientation_tolerance=request.orientation_tolerance,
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
    if opt.arm_clearance is not None and not opt.arm_clearance >= 0:
        raise ConfigurationError(f"PlanOptions.arm_clearance must be None or ≥ 0 m, got {opt.arm_clearance!r}")
    state = run_stages(PlanState.start(ref, request, opt, _t_reference))
    for extra in opt.arm_clearance_retries:
        if state.rejected or state.timings.get("arm_status") != "failed":
            break
        # the whole arm found no way around: plan the tool farther from the obstacles and try the arm again
        wider = dataclasses.replace(opt, clearance=opt.clearance + extra, arm_clearance=opt.whole_arm_clearance)
        retry = run_stages(PlanState.start(ref, request, wider, _t_reference))
        retry.timings["arm_clearance_retry"] = float(extra)
        state = retry
    if state.rejected:
        return _rejected(ref, request, state.reasons, state.timings)
    out, scored, timings = state.output, state.scored, state.timings
    assert out is not None and scored is not None  # the last stages ran
    timings["time_checks"] = time.perf_counter() - state.checks_started
    timings["time_total"] = sum(v for k, v in timings.items() if k.startswith("time_") and k != "time_total")
    timings["stage"] = "done"
    timings["n_detours"] = len(state.detours)
    cov = scored.covariance
    return ExecutableTrajectory(
        t=out.t,
        position=out.position,
        velocity=out.velocity,
        acceleration=out.acceleration,
        std=np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None)),
        covariance=cov,
        phase=scored.phase,
        joints=state.joints,
        joint_velocities=state.joint_velocities,
        risk=scored.risk,
        feasible=not state.reasons,
        reasons=state.reasons,
        robot=request.robot,
        obstacles=tuple(request.obstacles),
        reference_mean=scored.reference_mean,
        detour_paths=state.detours,
        diagnostics=timings,
        orientations=state.orientations,
        angular_velocity=state.angular_velocity,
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
