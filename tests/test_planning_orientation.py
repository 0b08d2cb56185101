"""Full poses in planning and simulation: the skill's orientation on the plan, its limits, the Panda on the pose,
orientation errors in the MuJoCo report."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import ConfigurationError
from planning import Limits, PlanRequest
from planning.executable import plan_reference
from planning.orientation import angle_between_deg, angular_velocity, check_quaternion, orientation_on
from planning.reference import reference_from_arrays


def _turning_reference(robot_start=(0.45, 0.0, 0.45), turn=np.pi / 2, duration=4.0):
    """A short straight tool motion whose orientation turns by ``turn`` about z at a constant rate."""
    t = np.linspace(0.0, duration, 81)
    s = t / duration
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    mean = np.asarray(robot_start) + mj[:, None] * np.array([0.0, 0.1, 0.05])
    base = Rotation.from_euler("x", np.pi)  # tool pointing down
    quats = (Rotation.from_rotvec(np.outer(s * turn, [0.0, 0.0, 1.0])) * base).as_quat()
    cov = np.tile(np.eye(3) * 1e-6, (t.size, 1, 1))
    return reference_from_arrays(t, mean, cov, orientations=quats), quats


def test_angular_velocity_of_a_constant_turn_is_exact() -> None:
    t = np.linspace(0.0, 2.0, 21)
    q = Rotation.from_rotvec(np.outer(0.3 * t, [0.0, 1.0, 0.0])).as_quat()
    w = angular_velocity(t, q)
    assert np.allclose(w, [0.0, 0.3, 0.0], atol=1e-12)
    # resampled on a stretched time base (twice as long), without easing: half the rate, same end orientation
    q2, w2 = orientation_on(np.linspace(0.0, 4.0, 41), t, q, ease=0.0)
    assert np.allclose(w2, [0.0, 0.15, 0.0], atol=1e-9)
    assert angle_between_deg(q2[-1:], q[-1:])[0] < 1e-9
    # eased over 0.5 s of 4 s (e = 1/8): at rest at both ends, 1/(1 − e) of the rate in between, same ends
    t3 = np.linspace(0.0, 4.0, 401)
    q3, w3 = orientation_on(t3, t, q, ease=0.5)
    assert angle_between_deg(q3[[0, -1]], q[[0, -1]]).max() < 1e-9
    speed = np.linalg.norm(angular_velocity(t3, q3), axis=1)
    assert speed[0] < 5e-3 and speed[-1] < 5e-3  # one-sided differences of a rate ramping from 0
    assert speed[200] == pytest.approx(0.15 / (1 - 1 / 8), rel=1e-6)


def test_check_quaternion() -> None:
    assert np.allclose(check_quaternion([0, 0, 0, 2]), [0, 0, 0, 1])
    for bad in ([0, 0, 0, 0], [1, 2, 3], [0, 0, np.nan, 1], "abcd"):
        with pytest.raises(ConfigurationError):
            check_quaternion(bad)


def test_the_plan_carries_the_orientation_and_checks_its_limits() -> None:
    ref, quats = _turning_reference()
    out = plan_reference(ref, PlanRequest(limits=Limits(velocity=1.0, acceleration=4.0, jerk=40.0)))
    assert out.feasible, out.reasons
    assert out.orientations is not None and out.orientations.shape == (out.t.size, 4)
    assert angle_between_deg(out.orientations[-1:], quats[-1:])[0] < 1e-6
    # π/2 in 4 s, eased over 0.5 s at both ends: (π/8)/(1 − 1/8) rad/s about z in between, at rest at the ends
    assert np.abs(out.angular_velocity[:, 2]).max() == pytest.approx(np.pi / 8 / (1 - 1 / 8), rel=1e-3)
    assert np.abs(out.angular_velocity[[0, -1]]).max() < 0.05
    slow = Limits(velocity=0.4)
    limited = plan_reference(ref, PlanRequest(limits=Limits(velocity=1.0), orientation_limits=slow))
    assert not limited.feasible
    assert any("angular velocity about axis z" in r for r in limited.reasons), limited.reasons
    ok = plan_reference(ref, PlanRequest(limits=Limits(velocity=1.0), orientation_limits=Limits(velocity=0.5)))
    assert ok.feasible, ok.reasons
    with pytest.raises(ConfigurationError, match="goal_orientation"):
        plan_reference(ref, PlanRequest(goal_orientation=[0, 0, 0, 0]))
    with pytest.raises(ConfigurationError, match="orientation_tolerance"):
        plan_reference(ref, PlanRequest(orientation_tolerance=-1.0))


def test_the_panda_plans_and_tracks_the_full_pose_in_mujoco() -> None:
    from planning.closed_loop import check
    from robots.kinematics import ArmKinematics

    ref, quats = _turning_reference()
    out = plan_reference(ref, PlanRequest(robot="panda", limits=Limits(velocity=1.0, acceleration=4.0, jerk=40.0)))
    assert out.feasible, out.reasons
    assert out.diagnostics["arm_orientation_error_deg"] < 0.5
    arm = ArmKinematics.panda()
    R = np.array([arm.fk(q).rotation for q in out.joints])
    assert angle_between_deg(R, out.orientations).max() < 0.5
    report = check(out)
    assert report.success, report.reasons
    assert report.orientation_rmse_deg is not None and report.orientation_rmse_deg < 1.0
    assert report.goal_orientation_error_deg < 2.0 and report.goal_error < 0.01
    # the same joints judged against an orientation turned 10° further: the goal orientation is missed
    turned = (Rotation.from_euler("z", 10, degrees=True) * Rotation.from_quat(out.orientations)).as_quat()
    wrong = {"t": out.t, "position": out.position, "velocity": out.velocity, "std": out.std, "joints": out.joints,
             "joint_velocities": out.joint_velocities, "orientations": turned}  # fmt: skip
    bad = check(wrong, robot="panda")
    assert not bad.success and bad.goal_orientation_error_deg == pytest.approx(10.0, abs=1.0)
    assert any("goal orientation missed" in r for r in bad.reasons)
