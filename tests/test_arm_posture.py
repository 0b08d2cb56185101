"""The whole-arm posture optimisation (planning.arm_posture): the tool stays, the links clear, limits and
determinism hold; its difference operators are hand-checked."""

from __future__ import annotations

import numpy as np
from _arm import WRIST_OBSTACLE

from planning.arm import ArmCollisionChecker, joint_limit_violations
from planning.arm_posture import _difference, optimise_posture
from planning.reference import Sphere


def test_difference_operators_by_hand():
    x = np.array([0.0, 1.0, 4.0, 9.0, 16.0])  # k²: first differences 2k+1, second 2, third 0
    np.testing.assert_allclose(_difference(5, 1) @ x, [1.0, 3.0, 5.0, 7.0])
    np.testing.assert_allclose(_difference(5, 2) @ x, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(_difference(5, 3) @ x, [0.0, 0.0])
    assert _difference(2, 3).shape == (0, 2)


def test_posture_clears_the_wrist_keeping_the_tool_the_limits_and_determinism(arm, sweep):
    t, tool, joints = sweep
    T = t.size
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    margin, spread = np.full(T, 0.01), np.zeros((T, 3, 3))
    before = checker.check_trajectory(joints, margin, spread)
    assert not before.collision_free
    res = optimise_posture(t, tool, joints, checker, margin, spread, arm, window=(10, T - 11), max_rounds=20)
    after = checker.check_trajectory(res.joints, margin, spread)
    assert res.clear and after.collision_free, res.status
    assert after.min_clearance > before.min_clearance
    # the tool on its path (the projection after each round), the samples outside the window untouched
    assert np.linalg.norm(arm.tool_positions(res.joints) - tool, axis=1).max() <= 1e-4
    assert res.tool_error <= 1e-4
    np.testing.assert_array_equal(res.joints[:10], joints[:10])
    np.testing.assert_array_equal(res.joints[T - 10 :], joints[T - 10 :])
    # within the position range and the joint velocity/acceleration limits (finite differences)
    assert arm.within_limits(res.joints)
    ve, ae = joint_limit_violations(t, res.joints, arm.velocity_limit, arm.acceleration_limit)
    assert ve <= 1e-6 and ae <= 1e-6
    again = optimise_posture(t, tool, joints, checker, margin, spread, arm, window=(10, T - 11), max_rounds=20)
    np.testing.assert_array_equal(again.joints, res.joints)


def test_posture_with_the_pose_held_keeps_the_orientation(arm, sweep):
    """With the tool's rotations the self-motion is 1-D: the orientation stays within 0.05° after the rounds."""
    t, tool, joints = sweep
    T = t.size
    R = np.array([arm.fk(q).rotation for q in joints])
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    margin, spread = np.full(T, 0.01), np.zeros((T, 3, 3))
    res = optimise_posture(t, tool, joints, checker, margin, spread, arm, window=(10, T - 11), rotations=R,
                           max_rounds=5)  # fmt: skip
    assert res.rounds >= 1
    assert res.orientation_error_deg <= 0.05 and res.tool_error <= 1e-4
    assert res.min_clearance >= checker.check_trajectory(joints, margin, spread).min_clearance - 1e-9


def test_a_window_too_short_is_returned_unchanged(arm, sweep):
    t, tool, joints = sweep
    T = t.size
    checker = ArmCollisionChecker((WRIST_OBSTACLE,))
    res = optimise_posture(t, tool, joints, checker, np.full(T, 0.01), np.zeros((T, 3, 3)), arm, window=(5, 7))
    assert res.rounds == 0 and not res.clear and "not optimised" in res.status
    np.testing.assert_array_equal(res.joints, joints)


def test_an_obstacle_on_the_hand_at_the_start_is_reported_as_a_start_in_collision(arm, sweep):
    """With the pose held the hand is fixed to the tool: a sphere through the hand at t = 0 cannot be avoided by
    any posture, and the planner says the request is infeasible where it starts (not a detour failure)."""
    from planning.arm import plan_arm_trajectory

    t, tool, joints = sweep
    R = np.array([arm.fk(q).rotation for q in joints])
    checker = ArmCollisionChecker(())
    a, b = checker.segments(joints[:1])
    g = checker.capsules.names.index("panda_hand_0")
    centre = 0.5 * (a[0, g] + b[0, g])
    res = plan_arm_trajectory(t, tool, joints, [Sphere(center=tuple(centre), radius=0.02)], rotations=R,
                              max_iterations=200, attempts=1)  # fmt: skip
    assert not res.success
    assert res.reasons[0].startswith("the start configuration is inside the margin of obstacle 0"), res.reasons
    assert res.diagnostics.get("arm_start_in_collision") is True
