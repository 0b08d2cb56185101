"""The arm planner's typed state: options grouped per stage, the problem every stage reads, the state they pass on.

:func:`make_problem` validates the inputs once and puts them on one time base (the tool trajectory, the IK
joints, the learned mean and covariance, the chance-constraint spreads ``S_k = z_k²Σ_k`` and the deterministic
margins), with the whole-arm checker built for the obstacles.  :class:`ArmState` is what the stages of
:mod:`planning.arm.pipeline` hand on: the joints the next stage starts from, the dense check of them, what each
stage found, the reasons and diagnostics, and — once a stage has decided the outcome — the :class:`ArmPlanResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ConfigurationError
from planning.arm.collision import ArmCollisionChecker, CollisionReport
from planning.ompl_budget import WorkBudget

__all__ = [
    "JOINT_PLANNERS",
    "POSTURE_TIME_CAP",
    "SEARCH_TIME_CAP",
    "ArmOptions",
    "ArmPlanResult",
    "ArmProblem",
    "ArmState",
    "CheckOptions",
    "DetourOptions",
    "PostureOptions",
    "make_problem",
]

#: Planners accepted for the joint-space detour (PRM/PRM* hang with a Python objective, see STACK.md).
JOINT_PLANNERS = ("InformedRRTstar", "RRTstar", "BITstar", "RRTConnect")


@dataclass(frozen=True)
class CheckOptions:
    """The whole-arm check: ``clearance`` (m) every shape keeps beyond its chance margin, the extra ``buffer`` (m)
    the posture and detour stages aim for (room for smoothing), the dense check's ``resolution`` (m of arm-point
    motion)."""

    clearance: float = 0.01
    buffer: float = 0.01
    resolution: float = 0.005


#: Wall-clock safety caps (s) of the arm planner's stages, far above what their work budgets take (measured on a
#: shared 2-vCPU Intel Xeon, hammer-skill sphere benchmark: the posture optimisation up to 16 s, all joint-space
#: searches of a plan up to 1.3 s, the joint-limit repair up to 16 s).  The work is bounded by QP rounds, planner
#: iterations and solver iterations, so the plan does not depend on the machine's load; a cap only stops a stage
#: that would run away, and is then reported (``arm_time_capped``).
POSTURE_TIME_CAP = 300.0
SEARCH_TIME_CAP = 60.0


@dataclass(frozen=True)
class PostureOptions:
    """The posture optimisation: a wall-clock safety cap ``time_cap`` (s; the work is bounded by its QP rounds
    and start postures, :data:`POSTURE_TIME_CAP`) and the number of start postures tried (``starts``)."""

    time_cap: float = POSTURE_TIME_CAP
    starts: int = 3


@dataclass(frozen=True)
class DetourOptions:
    """The joint-space detours (see :func:`planning.arm.pipeline.plan_arm_trajectory` for each field;
    the full pose: ``orientation_hold``, rad within which a search keeps the tool of one of the window's planned
    orientations; ``orientation_tolerance``, rad within which the fitted window keeps it of each sample's;
    ``timed_attempts``, the time-aware search's tries where the time-free one fails, each ``(seconds the window is
    widened by on each side, fraction of the joint velocity limits)``, :mod:`planning.arm.timed_detour`)."""

    planner: str = "BITstar"
    deviation_weight: float = 1.0
    regularisation: float = 1e-4
    pad: int = 3
    max_iterations: int = 4000
    stall_iterations: int | None = 300
    attempts: int = 3
    planning_time: float = SEARCH_TIME_CAP
    orientation_hold: float = float(np.radians(6.0))
    orientation_tolerance: float = float(np.radians(5.0))
    timed_attempts: tuple[tuple[float, float], ...] = ((0.0, 0.5), (1.0, 0.4), (2.5, 0.3))

    def budget(self) -> WorkBudget:
        """The work budget of one OMPL search."""
        return WorkBudget(max_iterations=int(self.max_iterations), stall_iterations=self.stall_iterations,
                          time_cap=float(self.planning_time))  # fmt: skip


@dataclass(frozen=True)
class ArmOptions:
    """Options of the arm planner, one group per stage, and the seed of every random choice."""

    check: CheckOptions = CheckOptions()
    posture: PostureOptions = PostureOptions()
    detour: DetourOptions = DetourOptions()
    seed: int = 0


@dataclass(frozen=True)
class ArmProblem:
    """What every stage reads (never changed by a stage).

    Attributes
    ----------
    t : ndarray, shape (T,)
    position, velocity, acceleration : ndarray, shape (T, 3)
        The planned tool trajectory.
    joints : ndarray, shape (T, nq)
        The IK'd joints.
    mean : ndarray, shape (T, 3)
        Learned mean of the tool (the detours' deviation term).
    covariance, spread : ndarray, shape (T, 3, 3)
        Learned covariance (symmetrised) and ``S_k = z_k²Σ_k``.
    margin : ndarray, shape (T,)
        Deterministic clearance per sample (m).
    tool_limits : planning.limits.Limits or None
    rotations : ndarray, shape (T, 3, 3) or None
    checker : ArmCollisionChecker
    arm : robots.kinematics.ArmKinematics
    options : ArmOptions
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    joints: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    spread: np.ndarray
    margin: np.ndarray
    tool_limits: Any
    rotations: np.ndarray | None
    checker: ArmCollisionChecker
    arm: Any
    options: ArmOptions

    @property
    def tool(self) -> tuple:
        """``(P, V, A, limits)``: what a detour must keep of the tool's Cartesian limits."""
        return (self.position, self.velocity, self.acceleration, self.tool_limits)


@dataclass(frozen=True)
class ArmPlanResult:
    """Outcome of :func:`planning.arm.pipeline.refine_arm_trajectory`.

    Attributes
    ----------
    success : bool
        The returned joint trajectory is whole-arm collision-free (dense check, tightened margins) and within
        the joint position, velocity and acceleration limits.
    changed : bool
        A joint-space detour replaced part of the trajectory.
    joints, joint_velocities : ndarray, shape (T, nq)
    position, velocity, acceleration : ndarray, shape (T, 3)
        Tool trajectory: inside the detour windows ``fk(joints)`` and its finite differences, elsewhere the
        input unchanged.
    windows : list of (int, int)
        Re-planned sample windows (inclusive).
    detour_paths : list of ndarray (n_i, nq)
        OMPL joint paths (densified).
    report : CollisionReport
        Dense check of the returned joints.
    reasons : list of str
        Why not :attr:`success` (empty when successful).
    diagnostics : dict
        Timings (``time_arm_check``, ``time_arm_ompl``), statuses, clearances.
    """

    success: bool
    changed: bool
    joints: np.ndarray
    joint_velocities: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    windows: list[tuple[int, int]]
    detour_paths: list[np.ndarray]
    report: CollisionReport
    reasons: list[str] = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)


@dataclass
class ArmState:
    """What the stages pass on.

    Attributes
    ----------
    joints : ndarray, shape (T, nq)
        The joints the next stage starts from (the IK's, then the better posture).
    report : CollisionReport or None
        Dense check of :attr:`joints`.
    report_ik : CollisionReport or None
        Dense check of the IK joints.
    sweep, posture : object or None
        What the null-space sweep (:class:`planning.arm.sweep.SweepOutcome`) and the posture optimisation
        (:class:`planning.arm.posture.PostureOutcome`) found.
    used_posture : bool
        The detours start from (or the result is) a changed posture: the tool follows ``fk(joints)`` there.
    planned : ndarray, shape (T, nq) or None
        The joints with the detours spliced in.
    windows, paths, statuses, reasons : list
        Re-planned windows, their OMPL paths, every search's status, why the plan fails.
    iterations, time_capped, detour_started : int, bool, float
        OMPL iterations used; whether a wall-clock cap stopped a search; when the detour stage started
        (``time.perf_counter()``, for its timing).
    diagnostics : dict
    result : ArmPlanResult or None
        Set by the stage that decides the outcome; the later stages are skipped.
    """

    joints: np.ndarray
    report: CollisionReport | None = None
    report_ik: CollisionReport | None = None
    sweep: Any = None
    posture: Any = None
    used_posture: bool = False
    planned: np.ndarray | None = None
    windows: list = field(default_factory=list)
    paths: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    reasons: list = field(default_factory=list)
    iterations: int = 0
    time_capped: bool = False
    detour_started: float = 0.0
    diagnostics: dict = field(default_factory=dict)
    result: ArmPlanResult | None = None


def make_problem(
    t: np.ndarray,
    position: np.ndarray,
    joints: np.ndarray,
    obstacles,
    *,
    risk: float | np.ndarray,
    reference_mean: np.ndarray | None,
    covariance: np.ndarray | None,
    velocity: np.ndarray | None,
    acceleration: np.ndarray | None,
    tool_limits,
    rotations: np.ndarray | None,
    options: ArmOptions,
) -> ArmProblem:
    """Validate the inputs and put them on one time base (parameters as
    :func:`planning.arm.pipeline.plan_arm_trajectory`).

    Raises
    ------
    ConfigurationError
        An unknown planner, inconsistent shapes, or an obstacle that is not a 3-D sphere or box.
    """
    from planning.risk import z_quantile
    from robots.kinematics import ArmKinematics

    if options.detour.planner not in JOINT_PLANNERS:
        raise ConfigurationError(
            f"planner must be one of {JOINT_PLANNERS} (PRM/PRM* hang with a Python objective), "
            f"got {options.detour.planner!r}"
        )
    t = np.asarray(t, dtype=float).reshape(-1)
    P = np.asarray(position, dtype=float)
    Q = np.asarray(joints, dtype=float)
    T = t.size
    if P.shape != (T, 3) or Q.ndim != 2 or Q.shape[0] != T:
        raise ConfigurationError(f"need t (T,), position (T, 3), joints (T, nq); got {t.shape}, {P.shape}, {Q.shape}")
    z = np.broadcast_to(np.asarray(z_quantile(np.asarray(risk, dtype=float)), dtype=float), (T,))
    mean = P if reference_mean is None else np.asarray(reference_mean, dtype=float)
    cov = np.zeros((T, 3, 3)) if covariance is None else np.asarray(covariance, dtype=float)
    V = np.gradient(P, t, axis=0) if velocity is None else np.asarray(velocity, dtype=float)
    A = np.gradient(V, t, axis=0) if acceleration is None else np.asarray(acceleration, dtype=float)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    S = z[:, None, None] ** 2 * cov  # spread z_k²Σ_k: margin √(nᵀS_k n) in direction n
    m = np.full(T, float(options.check.clearance))
    arm = ArmKinematics.panda()
    # the chance margins follow the IK: with the pose it holds the tool's orientation while the position deviates
    checker = ArmCollisionChecker(obstacles, resolution=options.check.resolution,
                                  holds_orientation=rotations is not None)  # fmt: skip
    return ArmProblem(t, P, V, A, Q, mean, cov, S, m, tool_limits, rotations, checker, arm, options)
