"""The Panda's whole-arm planner under its earlier name: everything here lives in :mod:`planning.arm` (the stages,
the collision check, the joint-space detours); this module re-exports its public names so that
``from planning.arm_planning import ...`` keeps working."""

from __future__ import annotations

from planning.arm import (
    JOINT_PLANNERS,
    ArmCollisionChecker,
    ArmPlanResult,
    Capsules,
    CollisionReport,
    bounding_spread,
    continuous_joint_limits,
    hand_tip_extent,
    joint_limit_violations,
    nullspace_clearance_sweep,
    panda_capsules,
    plan_arm_trajectory,
    refine_arm_trajectory,
    tool_point_clearance,
)

__all__ = [
    "JOINT_PLANNERS",
    "ArmCollisionChecker",
    "ArmPlanResult",
    "Capsules",
    "CollisionReport",
    "bounding_spread",
    "continuous_joint_limits",
    "hand_tip_extent",
    "joint_limit_violations",
    "nullspace_clearance_sweep",
    "panda_capsules",
    "plan_arm_trajectory",
    "refine_arm_trajectory",
    "tool_point_clearance",
]
