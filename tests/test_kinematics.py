"""Tests of robots.kinematics: FK, Jacobians vs finite differences, IK round trips, Cartesian → joint."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from core.errors import ConfigurationError
from robots.kinematics import ArmKinematics, arm_model

SEED = 20261213


@pytest.fixture(scope="module", params=["panda", "ur5"])
def arm(request) -> ArmKinematics:
    return ArmKinematics(request.param)


def _random_q(arm: ArmKinematics, rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    return rng.uniform(arm.lower + margin, arm.upper - margin)


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def test_models_have_expected_structure():
    panda = ArmKinematics.panda()
    ur5 = ArmKinematics.ur5()
    assert panda.nq == 7 and panda.tool_frame == "panda_hand_tcp"
    assert ur5.nq == 6 and ur5.tool_frame == "tool0"
    np.testing.assert_allclose(panda.velocity_limit, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(panda.effort_limit, [87] * 4 + [12] * 3)
    # The model is shared per process, data per instance.
    assert arm_model("panda")[0] is panda.model
    assert ArmKinematics.panda().data is not panda.data


def test_panda_home_tool_position_matches_known_value():
    # Standard "ready" pose: the TCP sits ~0.307 m ahead and ~0.487 m up (flange 0.59 m minus 0.1034 m).
    panda = ArmKinematics.panda()
    p = panda.tool_position(panda.home)
    np.testing.assert_allclose(p, [0.3069, 0.0, 0.4869], atol=2e-3)
    # Hand points down at the ready pose.
    np.testing.assert_allclose(panda.fk(panda.home).rotation[:, 2], [0, 0, -1], atol=1e-5)


def test_fk_matches_chain_of_joint_placements(arm):
    # FK from the frame must equal the product of the joint placements times the frame's local placement.
    rng = np.random.default_rng(SEED)
    q = _random_q(arm, rng)
    data = arm.model.createData()
    pin.forwardKinematics(arm.model, data, q)
    frame = arm.model.frames[arm.frame_id]
    expected = data.oMi[frame.parentJoint] * frame.placement
    got = arm.fk(q)
    np.testing.assert_allclose(got.homogeneous, expected.homogeneous, atol=1e-12)


def test_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(SEED + 1)
    for _ in range(5):
        q = _random_q(arm, rng)
        J = arm.jacobian(q)
        eps = 1e-6
        R0 = arm.fk(q).rotation
        J_fd = np.zeros_like(J)
        for i in range(arm.nv):
            dq = np.zeros(arm.nv)
            dq[i] = eps
            plus = arm.fk(pin.integrate(arm.model, q, dq))
            minus = arm.fk(pin.integrate(arm.model, q, -dq))
            J_fd[:3, i] = (plus.translation - minus.translation) / (2 * eps)
            # World-frame angular velocity: log3(R(q+dq) R(q)^T) / dq.
            J_fd[3:, i] = (pin.log3(plus.rotation @ R0.T) - pin.log3(minus.rotation @ R0.T)) / (2 * eps)
        np.testing.assert_allclose(J, J_fd, atol=1e-6, err_msg=f"seed {SEED + 1}")


def test_jacobian_reference_frames_are_related_by_rotation(arm):
    rng = np.random.default_rng(SEED + 2)
    q = _random_q(arm, rng)
    R = arm.fk(q).rotation
    J_lwa = arm.jacobian(q)
    J_local = arm.jacobian(q, reference="local")
    np.testing.assert_allclose(J_lwa[:3], R @ J_local[:3], atol=1e-12)
    np.testing.assert_allclose(J_lwa[3:], R @ J_local[3:], atol=1e-12)
    with pytest.raises(ConfigurationError):
        arm.jacobian(q, reference="body")


def test_ik_round_trip_position_and_pose(arm):
    rng = np.random.default_rng(SEED + 3)
    for _ in range(6):
        q_true = _random_q(arm, rng, margin=0.2)
        pose = arm.fk(q_true)
        res = arm.ik(pose.translation)
        assert res.success, f"seed {SEED + 3}"
        assert arm.within_limits(res.q)
        np.testing.assert_allclose(arm.tool_position(res.q), pose.translation, atol=1e-4)
        full = arm.ik(pose.translation, pose.rotation)
        assert full.success
        got = arm.fk(full.q)
        assert np.linalg.norm(got.translation - pose.translation) < 1e-4
        assert np.linalg.norm(pin.log3(got.rotation @ pose.rotation.T)) < 1e-3


def test_ik_respects_joint_limits_when_target_needs_them():
    panda = ArmKinematics.panda()
    # Tight custom bounds around home: the solution must stay inside them even if the target asks for more.
    lower = panda.home - 0.05
    upper = panda.home + 0.05
    target = panda.tool_position(panda.home) + np.array([0.3, 0.3, 0.0])
    res = panda.ik(target, lower=lower, upper=upper, restarts=1)
    assert not res.success
    assert np.all(res.q >= lower - 1e-12) and np.all(res.q <= upper + 1e-12)
    # The best it can do is better than not moving.
    assert res.position_error < np.linalg.norm(target - panda.tool_position(panda.home))


def test_ik_reports_unreachable_target_distance():
    panda = ArmKinematics.panda()
    target = np.array([2.0, 0.0, 0.5])  # far outside the ~0.86 m reach
    res = panda.ik(target)
    assert not res.success
    # Reach of the Panda TCP is about 0.95-1.0 m from the shoulder (0, 0, 0.333).
    distance_from_shoulder = np.linalg.norm(target - [0, 0, 0.333])
    assert distance_from_shoulder - 1.1 < res.position_error < distance_from_shoulder - 0.8


def test_ik_rejects_bad_input():
    panda = ArmKinematics.panda()
    with pytest.raises(ConfigurationError):
        panda.ik([0.1, 0.2])
    with pytest.raises(ConfigurationError):
        panda.ik([np.nan, 0.0, 0.5])
    with pytest.raises(ConfigurationError):
        panda.fk(np.zeros(6))
    with pytest.raises(ConfigurationError):
        ArmKinematics("kuka")


def _circle_trajectory(panda: ArmKinematics, n: int = 150, duration: float = 3.0):
    t = np.linspace(0.0, duration, n)
    s = _min_jerk(t / duration)
    centre = panda.tool_position(panda.home)
    angle = 2 * np.pi * s
    offset = [0.12 * np.sin(angle), 0.12 * (1 - np.cos(angle)), 0.08 * np.sin(0.5 * angle)]
    P = centre + np.stack(offset, axis=1)
    return t, P


def test_cartesian_to_joint_tracks_within_1mm_and_respects_rate_limits():
    panda = ArmKinematics.panda()
    t, P = _circle_trajectory(panda)
    jt = panda.cartesian_to_joint(t, P)
    assert jt.success, jt.reasons()
    assert jt.max_tracking_error < 1e-3
    # The reported tool positions are FK of the joints, and they match the targets.
    np.testing.assert_allclose(panda.tool_positions(jt.q), jt.tool_position)
    assert np.max(np.linalg.norm(jt.tool_position - P, axis=1)) < 1e-3
    assert panda.within_limits(jt.q)
    assert np.all(np.abs(jt.velocity) <= panda.velocity_limit + 1e-9)
    assert np.all(np.abs(jt.acceleration) <= panda.acceleration_limit + 1e-6)
    # Continuity: no joint jumps (warm start keeps one IK branch).
    assert np.max(np.abs(np.diff(jt.q, axis=0))) < 0.1


def test_cartesian_to_joint_rate_limits_bind_and_are_reported():
    panda = ArmKinematics.panda()
    t, P = _circle_trajectory(panda, n=60, duration=0.6)  # 5x faster than above: beyond the arm's limits
    jt = panda.cartesian_to_joint(t, P, velocity_scale=0.3)
    assert not jt.success
    assert jt.reachability.all_reachable  # statically reachable, only too fast
    assert np.all(np.abs(jt.velocity) <= 0.3 * panda.velocity_limit + 1e-9)
    assert any("velocity/acceleration limits" in r for r in jt.reasons())


def test_cartesian_to_joint_reports_unreachable_samples():
    panda = ArmKinematics.panda()
    t, P = _circle_trajectory(panda, n=80)
    P = P.copy()
    P[40:45] += np.array([0.0, 0.0, 1.5])  # lift five samples far out of reach
    jt = panda.cartesian_to_joint(t, P)
    rep = jt.reachability
    np.testing.assert_array_equal(rep.unreachable_indices, np.arange(40, 45))
    assert np.all(rep.miss_distance[40:45] > 0.3)
    assert np.all(rep.miss_distance[rep.reachable] == 0)
    d = rep.to_dict()
    assert d["unreachable_indices"] == [40, 41, 42, 43, 44] and d["max_miss_distance"] > 0.3
    assert not jt.success and "out of the arm's reach" in jt.reasons()[0]
    # Samples before the excursion are still tracked within 1 mm.
    assert np.max(jt.tracking_error[:40]) < 1e-3


def test_reachability_on_ur5():
    ur5 = ArmKinematics.ur5()
    P = np.array([[0.4, 0.2, 0.3], [0.3, -0.3, 0.5], [3.0, 0.0, 0.0]])
    rep = ur5.reachability(P)
    np.testing.assert_array_equal(rep.reachable, [True, True, False])
    assert rep.miss_distance[2] > 1.5
    assert rep.fraction_reachable == pytest.approx(2 / 3)
