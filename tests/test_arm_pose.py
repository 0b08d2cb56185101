"""The tool's orientation held by the arm's joint-space detours (planning.arm.pose): the search's orientation test,
the per-sample turn to the planned orientation, and a pose-held detour around an obstacle on the wrist."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from _arm import WRIST_OBSTACLE
from scipy.linalg import null_space

from planning.arm import ArmCollisionChecker, refine_arm_trajectory
from planning.arm.pose import hold_orientation, near_orientations
from planning.orientation import angle_between_deg

SEED = 0


def _rz(deg: float) -> np.ndarray:
    return pin.exp3(np.array([0.0, 0.0, np.radians(deg)]))


def test_near_orientations_is_the_angle_to_the_closest_planned_rotation():
    """Rotations about one axis: the angle between Rz(a) and Rz(b) is |a − b|, the closest of the window's counts."""
    planned = np.array([_rz(10.0), _rz(20.0)])
    tol = np.radians(5.0)
    assert near_orientations(_rz(14.0), planned, tol)  # 4° from Rz(10°)
    assert near_orientations(_rz(24.5), planned, tol)  # 4.5° from Rz(20°)
    assert not near_orientations(_rz(4.0), planned, tol)  # 6° from the closest
    assert not near_orientations(_rz(26.0), planned, tol)
    assert near_orientations(_rz(4.0), planned, np.radians(6.5))


def test_hold_orientation_turns_the_tool_keeps_it_in_place_with_least_joint_motion(arm, sweep):
    """Each inner sample's tool turned 3° to the orientation asked of it: reached (≤ 1e-6 rad), the tool where it
    was (≤ 1e-6 m), the ends unchanged, and the joint change has almost nothing along the arm's self-motion (the
    null space of the tool Jacobian) — the least joint motion, not an arbitrary IK solution."""
    t, tool, joints = sweep
    Q = joints[::10]
    rng = np.random.default_rng(SEED)
    axes = rng.normal(size=(Q.shape[0], 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = np.array([pin.exp3(np.radians(3.0) * ax) @ arm.fk(q).rotation for ax, q in zip(axes, Q)])
    held = hold_orientation(arm, Q, R)
    np.testing.assert_array_equal(held[[0, -1]], Q[[0, -1]])
    for k in range(1, Q.shape[0] - 1):
        pose = arm.fk(held[k])
        assert np.linalg.norm(pin.log3(pose.rotation @ R[k].T)) <= 1e-6
        assert np.linalg.norm(pose.translation - arm.fk(Q[k]).translation) <= 1e-6
        delta = held[k] - Q[k]
        N = null_space(arm.jacobian(Q[k]))  # (7, 1): the self-motion
        assert np.linalg.norm(N.T @ delta) <= 0.05 * np.linalg.norm(delta)


def test_a_pose_held_detour_clears_the_wrist_and_keeps_the_orientation(arm, sweep):
    """With the tool's orientation planned (the full pose) the self-motion is 1-D and cannot clear the wrist: the
    joint-space detour goes around the obstacle with the tool within the 5° tolerance of its planned orientation at
    every sample, collision-free on an independent finer check."""
    t, tool, joints = sweep
    R = np.array([arm.fk(q).rotation for q in joints])
    cov = np.tile(1e-4 * np.eye(3), (t.size, 1, 1))
    res = refine_arm_trajectory(t, tool, joints, (WRIST_OBSTACLE,), reference_mean=tool, covariance=cov, seed=SEED,
                                rotations=R)  # fmt: skip
    assert res.success and res.detour_paths, res.reasons
    assert res.diagnostics["arm_status"] == "joint-space detour"
    err = angle_between_deg(np.array([arm.fk(q).rotation for q in res.joints]), R)
    assert err.max() <= 5.0
    fine = ArmCollisionChecker((WRIST_OBSTACLE,), resolution=0.002)
    assert fine.check_trajectory(res.joints, 0.01).collision_free
