"""The Panda's whole-arm planner: the task-space pipeline of :func:`planning.plan` keeps the *tool point* clear of
the obstacles; the links, the hand and the fingers are only seen here.

One pass down explicit stages (:data:`planning.arm.pipeline.ARM_STAGES`), one typed state handed on
(:class:`~planning.arm.problem.ArmProblem` read by all, :class:`~planning.arm.problem.ArmState` passed along),
options grouped per stage (:class:`~planning.arm.problem.ArmOptions`):

    check_ik → sweep_nullspace → optimise_posture_stage → choose_detour_start → detour_windows
    → fall_back_to_sweep → finish  (→ continuous_joint_limits in refine_arm_trajectory)

Modules
-------
problem      options per stage, the problem (inputs, margins, checker), the state, the result
collision    capsules, batched FK, signed distances with each link's directional chance margin, dense checks
margin_kernels  numba kernels of that margin: the IK's deviation maps, each capsule's bound over its axis
rates        joint velocities and accelerations by finite differences, their limit excess
sweep        the null-space sweep (the IK re-solved sample by sample, clearance in the null space)
posture      the posture optimisation stage (:mod:`planning.arm_posture`) and the detours' start posture
windows      colliding windows and their valid ends
ompl_detour  one joint-space OMPL search (validity, dense motion validator, Mahalanobis objective)
timed_detour the time-aware search in joints × time where that one fails: each state keeps its own time's margin,
             motions forward in time within the velocity limits, a bidirectional RRT, corners blended within the
             acceleration limits, the window's ends searched by each sample's own margin and widened
pose         the tool's orientation held by a detour (the full pose): the search's test, the per-sample turn
retime       re-timing, pulling back, smoothing and checking a detour in its window
detour       the detour stage and the fallback to the swept posture
knots        the joint limits on the controller's spline (knot repair) and the dense check of it
pipeline     the stages in order; ``plan_arm_trajectory``, ``refine_arm_trajectory``
"""

from __future__ import annotations

from planning.arm.collision import (
    ArmCollisionChecker,
    Capsules,
    CollisionReport,
    bounding_spread,
    hand_tip_extent,
    panda_capsules,
    tool_point_clearance,
)
from planning.arm.knots import continuous_joint_limits
from planning.arm.pipeline import ARM_STAGES, plan_arm_trajectory, refine_arm_trajectory, run_arm_stages
from planning.arm.problem import (
    JOINT_PLANNERS,
    ArmOptions,
    ArmPlanResult,
    ArmProblem,
    ArmState,
    CheckOptions,
    DetourOptions,
    PostureOptions,
)
from planning.arm.rates import joint_limit_violations
from planning.arm.sweep import nullspace_clearance_sweep

__all__ = [
    "ARM_STAGES",
    "JOINT_PLANNERS",
    "ArmCollisionChecker",
    "ArmOptions",
    "ArmPlanResult",
    "ArmProblem",
    "ArmState",
    "Capsules",
    "CheckOptions",
    "CollisionReport",
    "DetourOptions",
    "PostureOptions",
    "bounding_spread",
    "continuous_joint_limits",
    "hand_tip_extent",
    "joint_limit_violations",
    "nullspace_clearance_sweep",
    "panda_capsules",
    "plan_arm_trajectory",
    "refine_arm_trajectory",
    "run_arm_stages",
    "tool_point_clearance",
]
