"""One joint-space OMPL search from ``q_a`` to ``q_b`` for the arm planner's detour stage.

- state validity: inside the joint limits and whole-arm collision-free by ``clearance + buffer`` plus the
  directional chance margin ``√(nᵀAS̄Aᵀn)`` of each shape (``A`` its motion per unit tool deviation,
  :mod:`planning.arm.collision`), with ``S̄ ⪰ z_k²Σ_k`` for every colliding sample of the window
  (:func:`planning.arm.collision.bounding_spread`; a state does not know its time, so the margin is the window's
  largest, taken over the samples being replaced as in the task-space planner);
- motion validity: a Python ``ob.MotionValidator`` that checks the whole straight joint motion in one
  vectorised batch with sub-steps bounded by the lever arms (so the planner's edges are really checked, not
  sampled at OMPL's fixed resolution);
- with the planned tool orientations of the window (the full pose): states and motions also keep the tool within
  ``hold`` of one of them (:func:`planning.arm.pose.near_orientations`; the detour stage then turns each sample
  to its own, :func:`planning.arm.pose.hold_orientation`);
- objective: ``∫ (1 + w_dev·δ(fk(q))) ds`` along the joint path (``ds`` in rad), with ``δ`` the Mahalanobis
  distance of the tool point to the nearest learned-mean sample of the window, so the arm stays close to the
  demonstrated behaviour (``ob.OptimizationObjective`` subclass overriding ``stateCost`` and ``motionCost``,
  trapezoidal rule).

OMPL is re-seeded before any object of a search is built and the search is bounded by a work budget
(:mod:`planning.ompl_budget`): the same input gives the same path in any process.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from planning.arm.collision import ArmCollisionChecker
from planning.ompl_budget import SolveOutcome, WorkBudget, reseed, set_endpoints
from planning.ompl_budget import solve as solve_with_budget
from planning.risk import regularised_precision

__all__ = ["solve_joint_detour"]


def solve_joint_detour(
    checker: ArmCollisionChecker,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    margin: float,
    spread: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tool_reference: np.ndarray,
    tool_covariance: np.ndarray,
    *,
    budget: WorkBudget,
    planner: str,
    deviation_weight: float,
    regularisation: float,
    seed: int,
    motion_resolution: float,
    rotations: np.ndarray | None = None,
    hold: float = np.radians(4.0),
) -> tuple[np.ndarray | None, str, SolveOutcome]:
    """OMPL detour in joint space; returns ``(path (n, nq) or None, status, outcome)``.

    ``RRTConnect`` (bidirectional, no objective) is the fallback when the optimising planners find nothing.
    ``rotations`` (K, 3, 3): the window's planned tool orientations, held within ``hold`` (rad) by every state
    and motion (``None``: the orientation is free).
    """
    from ompl import geometric as og
    from ompl import util as ou

    nq = checker.nq
    ou.setLogLevel(ou.LOG_ERROR)
    reseed(seed)  # before any OMPL object of this solve is constructed
    space = _joint_space(nq, lower, upper)
    ss = og.SimpleSetup(space)
    validator = _set_validity(ss, checker, margin, spread, lower, upper, motion_resolution, _held(rotations, hold))
    si = ss.getSpaceInformation()
    objective = _mahalanobis_objective(si, nq, tool_reference, tool_covariance, regularisation, deviation_weight)
    ss.setOptimizationObjective(objective)
    algo = getattr(og, planner)(si)
    if hasattr(algo, "setGoalBias"):
        algo.setGoalBias(0.2)
    ss.setPlanner(algo)
    set_endpoints(ss, space, np.asarray(q_start, dtype=float)[:nq], np.asarray(q_goal, dtype=float)[:nq])
    outcome = solve_with_budget(ss, algo, budget)
    del validator  # kept alive (a Python subclass) until the search is over
    if not ss.haveExactSolutionPath():
        return None, outcome.status, outcome
    states = np.array([s[0:nq] for s in ss.getSolutionPath().getStates()], dtype=float)
    return states, outcome.status, outcome


def _joint_space(nq: int, lower: np.ndarray, upper: np.ndarray):
    """``RealVectorStateSpace(nq)`` bounded by the joint limits."""
    from ompl import base as ob

    space = ob.RealVectorStateSpace(nq)
    bounds = ob.RealVectorBounds(nq)
    for i in range(nq):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    return space


def _held(rotations: np.ndarray | None, hold: float):
    """``q -> bool``: the tool within ``hold`` of one of the window's planned ``rotations`` (``None``: always)."""
    if rotations is None:
        return None
    from planning.arm.pose import near_orientations
    from robots.kinematics import ArmKinematics

    arm = ArmKinematics.panda()
    model, data, fid = arm.model, arm.model.createData(), arm.frame_id
    planned = np.asarray(rotations, dtype=float)

    def held(q) -> bool:
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        return near_orientations(np.asarray(data.oMf[fid].rotation), planned, float(hold))

    return held


def _set_validity(ss, checker: ArmCollisionChecker, margin, spread, lower, upper, motion_resolution: float,
                  held=None):  # fmt: skip
    """The state validity checker and the dense motion validator (returned: keep it alive); ``held(q)``: the
    orientation test of the full pose (optional)."""
    from ompl import base as ob

    nq = checker.nq
    lo_t, hi_t = tuple(lower.tolist()), tuple(upper.tolist())

    def is_valid(state) -> bool:
        x = state[0:nq]
        for i in range(nq):
            if x[i] < lo_t[i] or x[i] > hi_t[i]:
                return False
        if held is not None and not held(x):
            return False
        return bool(checker.clearance_one(x, margin, spread) > 0.0)  # a Python bool: nanobind refuses numpy's

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    lever = checker.capsules.lever

    class DenseMotionValidator(ob.MotionValidator):
        """Motions checked in one vectorised batch, sub-steps bounded by ``Σ_j ρ_j|Δq_j| ≤ motion_resolution``.

        No arm point is farther than ``motion_resolution / 2`` from a checked configuration's, so with
        ``motion_resolution ≤ 2·buffer`` an accepted motion keeps at least the un-buffered margin.
        """

        def checkMotion(self, s1, s2, *last_valid):  # noqa: N802 (OMPL's name)
            x1, x2 = np.array(s1[0:nq]), np.array(s2[0:nq])
            steps = max(1, int(np.ceil(float(np.abs(x2 - x1) @ lever) / motion_resolution)))
            frac = np.arange(1, steps + 1)[:, None] / steps
            dense = x1 + frac * (x2 - x1)
            if np.any(dense < lower - 1e-12) or np.any(dense > upper + 1e-12):
                return False
            if held is not None and not all(held(x) for x in dense):
                return False
            return bool(np.all(checker.clearance(dense, margin, spread) > 0.0))

    validator = DenseMotionValidator(si)
    si.setMotionValidator(validator)
    return validator


def _mahalanobis_objective(si, nq: int, tool_reference, tool_covariance, regularisation: float, weight: float):
    """``∫ (1 + w_dev δ(fk(q))) ds``: ``δ`` the Mahalanobis distance of the tool to the nearest learned-mean
    sample of the window (``(Σ + λI)⁻¹``)."""
    from ompl import base as ob

    from robots.kinematics import ArmKinematics

    arm = ArmKinematics.panda()
    model, data, fid = arm.model, arm.model.createData(), arm.frame_id
    precision = regularised_precision(tool_covariance, regularisation)
    chol_t = np.swapaxes(np.linalg.cholesky(precision), 1, 2)  # P_k = L_k L_kᵀ; whiten with L_kᵀ
    white_ref = np.einsum("kij,kj->ki", chol_t, tool_reference)
    w_dev = float(weight)

    def deviation(q: list[float]) -> float:
        pin.framesForwardKinematics(model, data, np.asarray(q))
        x = np.asarray(data.oMf[fid].translation)
        m2 = ((np.einsum("kij,j->ki", chol_t, x) - white_ref) ** 2).sum(axis=1)
        return float(np.sqrt(m2.min()))

    class JointMahalanobisObjective(ob.OptimizationObjective):
        """``∫ (1 + w_dev δ(fk(q))) ds`` over the joint path (trapezoidal) — stateCost and motionCost."""

        def stateCost(self, state):  # noqa: N802 (OMPL's name)
            return ob.Cost(w_dev * deviation(state[0:nq]))

        def motionCost(self, s1, s2):  # noqa: N802 (OMPL's name)
            x1, x2 = s1[0:nq], s2[0:nq]
            ds = float(np.linalg.norm(np.subtract(x2, x1)))
            return ob.Cost(ds * (1.0 + w_dev * 0.5 * (deviation(x1) + deviation(x2))))

    return JointMahalanobisObjective(si)
