"""The Panda test scene shared by the arm-planning and posture tests: a joint-1 sweep and an obstacle on its wrist."""

from __future__ import annotations

import numpy as np

from planning.reference import Sphere
from robots.kinematics import ArmKinematics

# an obstacle on top of link 7 half way through the sweep: it touches the arm, never the tool path
WRIST_OBSTACLE = Sphere(center=(0.297, 0.022, 0.776), radius=0.03)


def joint_one_sweep(arm: ArmKinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint 1 swings the home configuration through 2.4 rad in 6 s: times, the tool path and its IK joints."""
    t = np.arange(0.0, 6.0 + 1e-9, 0.05)
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    qa, qb = arm.home.copy(), arm.home.copy()
    qa[0] -= 1.2
    qb[0] += 1.2
    tool = arm.tool_positions(qa + s[:, None] * (qb - qa))
    return t, tool, arm.cartesian_to_joint(t, tool).q


#: an obstacle under the wrist that the null-space sweep cannot clear but the posture optimisation can
LOW_WRIST_OBSTACLE = Sphere(center=(0.297, 0.022, 0.70), radius=0.05)


def arm_work(seed: int = 0) -> dict[str, np.ndarray]:
    """The arm planner's load-bounded work on the joint-1 sweep: the whole plan around :data:`LOW_WRIST_OBSTACLE`
    (null-space sweep, posture optimisation, knot repair), and one joint-space OMPL search around
    :data:`WRIST_OBSTACLE` across the window where the IK joints hit it, and the time-aware search across it with a
    margin growing in time.  Run in two processes and compared."""
    from planning.arm import ArmCollisionChecker, refine_arm_trajectory
    from planning.arm.ompl_detour import solve_joint_detour
    from planning.ompl_budget import WorkBudget

    arm = ArmKinematics.panda()
    t, tool, joints = joint_one_sweep(arm)
    cov = np.tile(1e-4 * np.eye(3), (t.size, 1, 1))
    res = refine_arm_trajectory(t, tool, joints, (LOW_WRIST_OBSTACLE,), reference_mean=tool, covariance=cov,
                                seed=seed)  # fmt: skip
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    bad = np.flatnonzero(checker.clearance(joints, 0.01) < 0.0)
    a, b = int(bad[0]) - 5, int(bad[-1]) + 5
    path, status, outcome = solve_joint_detour(
        checker, joints[a], joints[b], 0.02, np.zeros((3, 3)), arm.lower, arm.upper, tool[a : b + 1],
        cov[a : b + 1], budget=WorkBudget(max_iterations=2000, stall_iterations=300), planner="BITstar",
        deviation_weight=1.0, regularisation=1e-4, seed=seed, motion_resolution=0.02,
    )  # fmt: skip
    assert path is not None, status
    # the time-aware search (planning.arm.timed_detour) across the same window, its margin growing with time
    from planning.arm.timed_detour import TimedSearch, solve_timed_detour

    sigma = 0.002 + 0.02 * t / t[-1]
    spread = 1.6448536269514722**2 * sigma[:, None, None] ** 2 * np.eye(3)
    search = TimedSearch(checker, t[a : b + 1], joints[a], joints[b], 0.02, spread[a : b + 1], arm.lower,
                         arm.upper, arm.velocity_limit, acceleration_limit=arm.acceleration_limit)  # fmt: skip
    timed, status, timed_outcome = solve_timed_detour(search, budget=WorkBudget(max_iterations=2000), seed=seed)
    assert timed is not None, status
    return {
        "timed": timed, "timed_iterations": np.array(timed_outcome.iterations),
        "joints": res.joints, "position": res.position, "success": np.array(res.success),
        "status": np.array(res.diagnostics["arm_status"]), "capped": np.array(res.diagnostics["arm_time_capped"]),
        "path": path, "search_capped": np.array(outcome.time_capped), "iterations": np.array(outcome.iterations),
    }  # fmt: skip


def random_spreads_and_directions(seed: int, n_spreads: int, n_directions: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random chance-margin spreads S_k (n_spreads, 3, 3; symmetric positive semi-definite, ~1e-3 m²) and
    unit directions (n_directions, 3): what the spread-bound tests quantify ``nᵀ S n`` over."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n_spreads, 3, 3))
    S = A @ np.swapaxes(A, 1, 2) * 1e-3
    n = rng.normal(size=(n_directions, 3))
    return S, n / np.linalg.norm(n, axis=1, keepdims=True)
